//! The simulated backend: sampling at irregular times, late commands acting late, truth and
//! sensor consistency.

use flexaxis_io::backend::{DriveBackend, SimulatedBackend};
use flexaxis_io::plant::{Drive, Plant, PlantState};
use flexaxis_io::sensors::Sensors;
use ipc_types::{PlantParams, SensorParams};

fn backend(start: PlantState) -> SimulatedBackend {
    let params = PlantParams::default();
    SimulatedBackend::new(
        Plant::new(params, start),
        Sensors::new(SensorParams::default(), 0.9),
        Drive::from_params(&params),
        0.0,
    )
}

fn start() -> PlantState {
    PlantState {
        x1: 0.3005,
        v1: 0.4,
        x2: 0.3,
        v2: 0.35,
    }
}

fn max_diff(a: &PlantState, b: &PlantState) -> f64 {
    (a.x1 - b.x1).abs().max((a.x2 - b.x2).abs())
}

#[test]
fn irregular_sampling_integrates_like_one_advance_per_force() {
    let mut b = backend(start());
    b.apply_force_at(0.0, 1500.0);
    for t in [0.0, 1.3e-4, 9.7e-4, 9.7e-4, 2.2e-3, 3.01e-3] {
        b.sample(t);
    }
    b.apply_force_at(3.5e-3, -800.0);
    for t in [3.5e-3, 3.6e-3, 5.123e-3, 7.0e-3] {
        b.sample(t);
    }

    let mut reference = Plant::new(PlantParams::default(), start());
    reference.advance(1500.0, 3.5e-3);
    reference.advance(-800.0, 7.0e-3 - 3.5e-3);

    let err = max_diff(&b.truth().unwrap(), &reference.state());
    eprintln!("irregular sampling vs one advance per force: {err:.2e} m");
    assert!(err < 1e-12, "{err:e} m");
    assert_eq!(b.time(), 7.0e-3);
}

#[test]
fn late_command_acts_late_as_in_the_offline_convention() {
    // At t_k: sample, compute u_k, which arrives `latency` later; u_{k-1} acts until then.
    let ts = 1e-3;
    let latency = 2.5e-4;
    let forces = [0.0, 3000.0, 3000.0, -2000.0, 500.0, 0.0];
    let mut b = backend(start());
    let mut reference = Plant::new(PlantParams::default(), start());
    let mut u_prev = 0.0;
    for (k, &u) in forces.iter().enumerate() {
        let t = k as f64 * ts;
        b.sample(t);
        b.apply_force_at(t + latency, u);
        reference.advance(u_prev, latency);
        reference.advance(u, ts - latency);
        u_prev = u;
    }
    b.sample(forces.len() as f64 * ts);
    let err = max_diff(&b.truth().unwrap(), &reference.state());
    assert!(err < 1e-12, "{err:e} m");

    // And the latency matters: applying each force at t_k gives a different state.
    let mut on_time = backend(start());
    for (k, &u) in forces.iter().enumerate() {
        on_time.apply_force_at(k as f64 * ts, u);
    }
    on_time.sample(forces.len() as f64 * ts);
    assert!(max_diff(&on_time.truth().unwrap(), &b.truth().unwrap()) > 1e-9);
}

#[test]
fn ideal_reading_is_the_true_state_and_load_acceleration() {
    let mut b = backend(start());
    b.apply_force(2500.0);
    let r = b.sample(2e-3);
    let s = b.truth().unwrap();
    let (_, a2) = Plant::accelerations(&PlantParams::default(), &s, 2500.0);
    assert_eq!((r.x1, r.v1, r.a2), (s.x1, s.v1, a2));
    assert!(r.v1_valid);
}

#[test]
fn backend_limits_force_and_never_runs_backwards() {
    let mut b = backend(start());
    b.apply_force(1e9);
    assert_eq!(b.force(), PlantParams::default().force_limit);
    assert_eq!(b.drive().saturations(), 1);
    b.sample(1e-3);
    let s = b.truth().unwrap();
    b.sample(0.5e-3);
    assert_eq!(b.truth().unwrap(), s);
    assert_eq!(b.time(), 1e-3);
}
