//! The simulated backend: sampling at irregular times, late commands acting late, truth and
//! sensor consistency; the backend of one axis (the coupled machine of one `OwnLoad` axis)
//! against the single-axis `Plant`, and a machine of three axes advanced jointly.

use flexaxis_io::backend::{DriveBackend, SimulatedBackend};
use flexaxis_io::plant::{Drive, Plant, PlantState};
use flexaxis_io::sensors::Sensors;
use ipc_types::{PlantParams, SensorParams};

fn backend(start: PlantState) -> SimulatedBackend {
    let params = PlantParams::default();
    SimulatedBackend::single(
        params,
        start,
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
    b.apply_forces_at(0.0, &[1500.0]);
    for t in [0.0, 1.3e-4, 9.7e-4, 9.7e-4, 2.2e-3, 3.01e-3] {
        b.sample(0, t);
    }
    b.apply_forces_at(3.5e-3, &[-800.0]);
    for t in [3.5e-3, 3.6e-3, 5.123e-3, 7.0e-3] {
        b.sample(0, t);
    }

    let mut reference = Plant::new(PlantParams::default(), start());
    reference.advance(1500.0, 3.5e-3);
    reference.advance(-800.0, 7.0e-3 - 3.5e-3);

    let err = max_diff(&b.truth(0).unwrap(), &reference.state());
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
        b.sample(0, t);
        b.apply_forces_at(t + latency, &[u]);
        reference.advance(u_prev, latency);
        reference.advance(u, ts - latency);
        u_prev = u;
    }
    b.sample(0, forces.len() as f64 * ts);
    let err = max_diff(&b.truth(0).unwrap(), &reference.state());
    assert!(err < 1e-12, "{err:e} m");

    // And the latency matters: applying each force at t_k gives a different state.
    let mut on_time = backend(start());
    for (k, &u) in forces.iter().enumerate() {
        on_time.apply_forces_at(k as f64 * ts, &[u]);
    }
    on_time.sample(0, forces.len() as f64 * ts);
    assert!(max_diff(&on_time.truth(0).unwrap(), &b.truth(0).unwrap()) > 1e-9);
}

#[test]
fn ideal_reading_is_the_true_state_and_load_acceleration() {
    let mut b = backend(start());
    b.apply_forces(&[2500.0]);
    let r = b.sample(0, 2e-3);
    let s = b.truth(0).unwrap();
    // Exactly the acceleration of the machine the backend integrates...
    let mut acc = [(0.0, 0.0)];
    b.machine().accelerations(&[s], &[2500.0], &mut acc);
    assert_eq!((r.x1, r.v1, r.a2), (s.x1, s.v1, acc[0].1));
    assert!(r.v1_valid);
    // ...which is the single-axis plant's up to rounding (the machine multiplies by 1/m2
    // where `Plant::accelerations` divides by m2: at most an ulp or two).
    let (_, a2) = Plant::accelerations(&PlantParams::default(), &s, 2500.0);
    assert!(
        (r.a2 - a2).abs() <= 4.0 * f64::EPSILON * a2.abs(),
        "{} vs {a2}",
        r.a2
    );
}

#[test]
fn backend_limits_force_and_never_runs_backwards() {
    let mut b = backend(start());
    b.apply_forces(&[1e9]);
    assert_eq!(b.force(0), PlantParams::default().force_limit);
    assert_eq!(b.drive(0).saturations(), 1);
    b.sample(0, 1e-3);
    let s = b.truth(0).unwrap();
    b.sample(0, 0.5e-3);
    assert_eq!(b.truth(0).unwrap(), s);
    assert_eq!(b.time(), 1e-3);
}

/// The machine of `launch/robot.toml`: X flexible with its stiffness following Y's load
/// (Eq. 3), Y and Z rigid.
fn robot() -> ipc_types::machine_config::MachineConfig {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../launch/robot.toml");
    ipc_types::machine_config::MachineConfig::load(&path).unwrap()
}

#[test]
fn the_one_axis_machine_of_a_single_axis_config_is_the_plant() {
    // The backend the I/O process builds for a single-axis file against today's `Plant`, under
    // a force sequence with late commands, saturation and the holding brake.
    let cfg = ipc_types::Config::default();
    let mut b = flexaxis_io::io_loop::simulated_backend(&cfg, 0.0);
    let params = cfg.plant.params();
    let mut plant = Plant::at_rest(params, cfg.motion.start);
    let (ts, latency) = (1e-3, 3.1e-4);
    let mut u_prev = 0.0;
    let mut worst: f64 = 0.0;
    for k in 0..2000 {
        let t = k as f64 * ts;
        let u = if k < 1500 {
            // Up to twice the force limit: the drive clips, for both.
            2.0 * params.force_limit * ((k as f64) * 0.2).sin()
        } else {
            0.0
        };
        let brake = k >= 1500;
        let r = b.sample(0, t);
        // Both at t_k here.
        worst = worst.max(max_diff(&b.truth(0).unwrap(), &plant.state()));
        assert!(
            r.x1.is_finite() && plant.state().x1.abs() < 1.0,
            "k {k}: {:?}",
            plant.state()
        );
        let (_, a2) = Plant::accelerations(&params, &plant.state(), u_prev);
        assert!(
            (r.a2 - a2).abs() < 1e-9 * (1.0 + a2.abs()),
            "k {k}: {} vs {a2}",
            r.a2
        );
        b.apply_forces_at(t + latency, &[u]);
        b.set_holding_brake(0, brake);
        plant.advance(u_prev, latency);
        let applied = u.clamp(-params.force_limit, params.force_limit);
        plant.set_brake(if brake {
            flexaxis_io::plant::HOLDING_BRAKE
        } else {
            0.0
        });
        plant.advance(applied, ts - latency);
        u_prev = applied;
    }
    b.sample(0, 2000.0 * ts);
    worst = worst.max(max_diff(&b.truth(0).unwrap(), &plant.state()));
    eprintln!("one-axis machine vs plant over 2 s: {worst:.2e} m");
    assert!(worst < 1e-12, "{worst:e} m");
    assert!(b.drive(0).saturations() > 0, "the sequence must saturate");
}

#[test]
fn a_machine_of_three_axes_is_advanced_jointly_with_its_coupled_stiffness() {
    use flexaxis_io::Machine;
    let m = robot().machine;
    let mut b = flexaxis_io::io_loop::simulated_machine_backend(&m, 0.0).unwrap();
    assert_eq!(b.axis_count(), 3);
    let plants: Vec<_> = m.axes.iter().map(|a| a.plant).collect();
    let mut reference = Machine::at_rest(&plants, &m.path.start).unwrap();
    let k_start = b.machine().stiffness(0).unwrap();
    // Y pushed along its stroke while X and Z hold: X's stiffness follows Y's load.
    let forces = [0.0, 600.0, 0.0];
    let ts = 1e-3;
    for k in 0..400 {
        b.apply_forces_at(k as f64 * ts + 2e-4, &forces);
        let mut out = [flexaxis_io::SensorReading {
            x1: f64::NAN,
            v1: 0.0,
            v1_valid: false,
            a2: f64::NAN,
            laser: None,
        }; 3];
        b.sample_all((k + 1) as f64 * ts, &mut out);
        for (i, r) in out.iter().enumerate() {
            assert!(r.x1.is_finite() && r.a2.is_finite(), "axis {i} sampled");
        }
    }
    reference.advance(&[0.0; 3], 2e-4);
    for k in 0..400 {
        let dt = if k == 399 { ts - 2e-4 } else { ts };
        reference.advance(&forces, dt);
    }
    for i in 0..3 {
        let d = max_diff(&b.truth(i).unwrap(), &reference.state(i));
        assert!(d < 1e-9, "axis {i}: {d:e} m");
    }
    let y = b.truth(1).unwrap();
    assert!(y.x2 > m.path.start[1] + 0.1, "Y moved: {y:?}");
    // Rigid axes: the encoder reads the mass itself (x1 == x2).
    assert_eq!(y.x1, y.x2);
    let ipc_types::machine::AxisPlant::Flexible { plant, .. } = m.axes[0].plant else {
        panic!("X is flexible")
    };
    let k_now = b.machine().stiffness(0).unwrap();
    let expected = plant.stiffness_slope * (y.x2 - m.path.start[1]);
    assert!(
        ((k_now - k_start) - expected).abs() < 1e-6 * expected.abs(),
        "X's stiffness moved by {} N/m, Y's load by {} m: expected {expected}",
        k_now - k_start,
        y.x2
    );
    // X's own load did not move: the change is Y's.
    assert!(b.truth(0).unwrap().x2.abs() < 1e-9);
}
