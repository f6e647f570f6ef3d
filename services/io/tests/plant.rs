//! The plant against closed forms: energy, the free mode of Eq. 4, static deflection, rigid-body
//! motion, integration error; and the drive's limit.

use flexaxis_io::plant::{Drive, Plant, PlantState, MAX_SUBSTEP};
use ipc_types::PlantParams;
use proptest::prelude::*;
use std::f64::consts::PI;

fn constant_k() -> PlantParams {
    PlantParams {
        stiffness_slope: 0.0,
        ..PlantParams::default()
    }
}

fn max_position_diff(a: &PlantState, b: &PlantState) -> f64 {
    (a.x1 - b.x1).abs().max((a.x2 - b.x2).abs())
}

#[test]
fn energy_is_conserved_without_damping_force_or_stiffness_slope() {
    let params = PlantParams {
        c: 0.0,
        ..constant_k()
    };
    let mut plant = Plant::new(
        params,
        PlantState {
            x1: 0.101,
            v1: 0.3,
            x2: 0.1,
            v2: -0.5,
        },
    );
    let e0 = plant.energy();
    let mut worst = 0.0_f64;
    for _ in 0..10_000 {
        plant.advance(0.0, 1e-3);
        worst = worst.max((plant.energy() - e0).abs() / e0);
    }
    // Measured: 8.3e-12 over 10 s.
    eprintln!("energy relative drift over 10 s: {worst:.3e}");
    assert!(worst < 1e-9, "relative energy drift {worst:e}");
}

/// Zero crossings and successive maxima of e = x1 - x2 in free vibration from x2 ~ `x`.
struct FreeVibration {
    crossings: Vec<f64>,
    peaks: Vec<f64>,
}

fn free_vibration(params: PlantParams, x: f64, duration: f64) -> FreeVibration {
    let d = 1e-5;
    let m = params.m1 + params.m2;
    // Centre of mass at x and zero momentum, so only the mode moves and x2 stays within 1e-5 m.
    let mut plant = Plant::new(
        params,
        PlantState {
            x1: x + d * params.m2 / m,
            v1: 0.0,
            x2: x - d * params.m1 / m,
            v2: 0.0,
        },
    );
    let h = MAX_SUBSTEP;
    let n = (duration / h) as usize;
    let mut e = Vec::with_capacity(n + 1);
    e.push(d);
    for _ in 0..n {
        plant.advance(0.0, h);
        let s = plant.state();
        e.push(s.x1 - s.x2);
    }
    let mut crossings = Vec::new();
    let mut peaks = Vec::new();
    for i in 1..e.len() {
        if e[i - 1] > 0.0 && e[i] <= 0.0 || e[i - 1] < 0.0 && e[i] >= 0.0 {
            crossings.push(h * ((i - 1) as f64 + e[i - 1] / (e[i - 1] - e[i])));
        }
        if i + 1 < e.len() && e[i] > e[i - 1] && e[i] >= e[i + 1] {
            // Parabola through the three samples: its vertex value.
            let curvature = e[i + 1] - 2.0 * e[i] + e[i - 1];
            peaks.push(e[i] - (e[i + 1] - e[i - 1]).powi(2) / (8.0 * curvature));
        }
    }
    FreeVibration { crossings, peaks }
}

#[test]
fn free_vibration_matches_eq4_frequency_and_decay_along_the_stroke() {
    let params = PlantParams::default();
    for x in [0.0, 0.45, 0.9] {
        let wn = (params.stiffness(x) / params.meq()).sqrt();
        let zeta = params.damping_ratio(x);
        let wd = wn * (1.0 - zeta * zeta).sqrt();
        let fv = free_vibration(params, x, 2.0);

        let c = &fv.crossings;
        assert!(c.len() >= 20, "only {} zero crossings", c.len());
        let half_period = (c[c.len() - 1] - c[0]) / (c.len() - 1) as f64;
        let wd_measured = PI / half_period;
        let wd_err = (wd_measured - wd).abs() / wd;

        // The first sample is the initial maximum; use the maxima strictly after it.
        let p = &fv.peaks;
        let cycles = p.len() - 1;
        assert!(cycles >= 10, "only {} maxima", p.len());
        let delta = (p[0] / p[cycles]).ln() / cycles as f64;
        let zeta_measured = delta / (4.0 * PI * PI + delta * delta).sqrt();
        let zeta_err = (zeta_measured - zeta).abs() / zeta;

        eprintln!(
            "x2 = {x}: fd = {:.4} Hz, zeta = {zeta:.5}; relative errors wd {wd_err:.2e}, zeta {zeta_err:.2e}",
            wd / (2.0 * PI)
        );
        // Required < 0.5 %; measured 7e-8 (wd) and 1.2e-6 (zeta) at worst, so hold to 1e-5.
        assert!(wd_err < 1e-5, "x2 = {x}: wd error {wd_err:e}");
        assert!(zeta_err < 1e-5, "x2 = {x}: zeta error {zeta_err:e}");
    }
}

#[test]
fn constant_force_settles_at_static_deflection_while_centre_of_mass_accelerates() {
    let params = constant_k();
    let f = 1000.0;
    let m = params.m1 + params.m2;
    let mut plant = Plant::at_rest(params, 0.0);
    let ts = 1e-3;
    let steps = 20_000;
    for _ in 0..steps {
        plant.advance(f, ts);
    }
    let t = steps as f64 * ts;
    let s = plant.state();
    // Relative coordinate: Meq e'' + c e' + k e = Meq u / m1, so e -> F m2 / ((m1 + m2) k).
    let e_static = f * params.m2 / (m * params.k0);
    let e_err = ((s.x1 - s.x2) - e_static).abs() / e_static;
    // Centre of mass: M xcm'' = u exactly.
    let xcm = (params.m1 * s.x1 + params.m2 * s.x2) / m;
    let xcm_exact = 0.5 * f / m * t * t;
    let xcm_err = (xcm - xcm_exact).abs() / xcm_exact;
    eprintln!("static deflection relative error {e_err:.2e}, centre of mass {xcm_err:.2e}");
    // The transient decays as exp(-zeta wn t) = 2e-10 after 20 s.
    assert!(e_err < 1e-8, "deflection error {e_err:e}");
    assert!(xcm_err < 1e-12, "centre of mass error {xcm_err:e}");
}

#[test]
fn equal_velocities_without_force_move_rigidly() {
    let x0 = 0.2;
    let v = 1.5;
    let mut plant = Plant::new(
        PlantParams::default(),
        PlantState {
            x1: x0,
            v1: v,
            x2: x0,
            v2: v,
        },
    );
    let mut worst = 0.0_f64;
    for k in 1..=1000 {
        plant.advance(0.0, 1e-3);
        let x = x0 + v * k as f64 * 1e-3;
        let s = plant.state();
        worst = worst.max(max_position_diff(
            &s,
            &PlantState {
                x1: x,
                v1: v,
                x2: x,
                v2: v,
            },
        ));
        assert_eq!(s.v1, v);
        assert_eq!(s.v2, v);
    }
    assert!(worst < 1e-12, "rigid motion error {worst:e} m");
}

#[test]
fn force_on_static_deflection_accelerates_uniformly_without_vibration() {
    let params = constant_k();
    let f = 2000.0;
    let m = params.m1 + params.m2;
    let a = f / m;
    let e = f * params.m2 / (m * params.k0);
    let v = 0.3;
    let mut plant = Plant::new(
        params,
        PlantState {
            x1: e,
            v1: v,
            x2: 0.0,
            v2: v,
        },
    );
    let mut worst = 0.0_f64;
    for k in 1..=2000 {
        plant.advance(f, 1e-3);
        let t = k as f64 * 1e-3;
        let x2 = v * t + 0.5 * a * t * t;
        let exact = PlantState {
            x1: e + x2,
            v1: v + a * t,
            x2,
            v2: v + a * t,
        };
        worst = worst.max(max_position_diff(&plant.state(), &exact));
    }
    eprintln!("uniform acceleration: worst position error {worst:.2e} m over 2 s");
    assert!(worst < 1e-9, "uniform acceleration error {worst:e} m");
}

#[test]
fn one_period_error_against_fine_integration() {
    let start = PlantState {
        x1: 0.451,
        v1: 1.1,
        x2: 0.45,
        v2: 1.0,
    };
    let mut coarse = Plant::new(PlantParams::default(), start);
    let mut fine = coarse.clone();
    coarse.advance(1e4, 1e-3);
    fine.advance_in_steps(1e4, 1e-3, 2000);
    let err = max_position_diff(&coarse.state(), &fine.state());
    eprintln!("1 ms step, 20 vs 2000 RK4 sub-steps: {err:.2e} m");
    eprintln!("integration error of one period: {err:e} m");
    assert!(err < 1e-12, "integration error {err:e} m per period");
}

#[test]
fn advance_splits_into_sub_steps_of_at_most_100_us() {
    let start = PlantState {
        x1: 0.101,
        v1: 0.2,
        x2: 0.1,
        v2: 0.0,
    };
    for (dt, steps) in [
        (1e-3, 10),
        (1.23e-3, 13),
        (0.3e-3, 3),
        (1e-6, 1),
        (0.73e-3, 8),
    ] {
        let mut a = Plant::new(PlantParams::default(), start);
        let mut b = a.clone();
        a.advance(500.0, dt);
        b.advance_in_steps(500.0, dt, steps);
        assert_eq!(a.state(), b.state(), "dt = {dt}");
    }
    let mut p = Plant::new(PlantParams::default(), start);
    p.advance(500.0, 0.0);
    assert_eq!(p.state(), start);
    p.advance(500.0, -1e-3);
    assert_eq!(p.state(), start);
}

#[test]
fn drive_clamps_flags_and_counts() {
    let mut drive = Drive::new(100.0);
    let cases = [
        (50.0, 50.0, false),
        (-100.0, -100.0, false),
        (100.0, 100.0, false),
        (100.5, 100.0, true),
        (-1e9, -100.0, true),
        (f64::INFINITY, 100.0, true),
        (f64::NEG_INFINITY, -100.0, true),
        (f64::NAN, 0.0, true),
    ];
    for (u, applied, saturated) in cases {
        let s = drive.command(u);
        assert_eq!(s.applied, applied, "u = {u}");
        assert_eq!(s.saturated, saturated, "u = {u}");
    }
    assert_eq!(drive.saturations(), 5);
    assert_eq!(drive.saturate(1e6).applied, 100.0);
    assert_eq!(drive.saturations(), 5, "saturate() does not count");
}

fn any_state() -> impl Strategy<Value = PlantState> {
    (-0.1..1.1f64, -3.0..3.0f64, -0.01..0.01f64, -0.5..0.5f64).prop_map(|(x2, v2, e, de)| {
        PlantState {
            x1: x2 + e,
            v1: v2 + de,
            x2,
            v2,
        }
    })
}

proptest! {
    #[test]
    fn momentum_rate_equals_force(s in any_state(), u in -2e4..2e4f64) {
        let p = PlantParams::default();
        let (a1, a2) = Plant::accelerations(&p, &s, u);
        let f = (p.stiffness(s.x2) * (s.x1 - s.x2)).abs() + (p.c * (s.v1 - s.v2)).abs();
        let tol = 8.0 * f64::EPSILON * (u.abs() + f);
        prop_assert!((p.m1 * a1 + p.m2 * a2 - u).abs() <= tol);
    }

    #[test]
    fn integration_changes_momentum_by_impulse(s in any_state(), u in -2e4..2e4f64, dt in 0.0..2e-3f64) {
        // RK4 is linear in the derivative, so the linear invariant d(m1 v1 + m2 v2)/dt = u holds
        // per step up to rounding.
        let mut plant = Plant::new(PlantParams::default(), s);
        let p0 = plant.momentum();
        plant.advance(u, dt);
        let err = (plant.momentum() - p0 - u * dt).abs();
        prop_assert!(err <= 1e-12 * (p0.abs() + (u * dt).abs() + 1.0), "momentum error {err:e}");
    }

    #[test]
    fn drive_never_exceeds_its_limit(u in prop::num::f64::ANY, limit in 1.0..1e5f64) {
        let s = Drive::new(limit).saturate(u);
        prop_assert!(s.applied.abs() <= limit);
        if u.abs() <= limit {
            prop_assert_eq!(s.applied, u);
            prop_assert!(!s.saturated);
        } else {
            prop_assert!(s.saturated);
        }
    }
}

#[test]
fn an_engaged_holding_brake_brings_both_masses_to_rest() {
    // Torque off with the load still swinging: without a brake the pair coasts at its
    // centre-of-mass speed (no friction in the model); the brake dissipates it.
    let p = PlantParams::default();
    let swinging = PlantState {
        x1: 0.5,
        v1: 0.0,
        x2: 0.505,
        v2: 0.3,
    };
    let mut free = Plant::new(p, swinging);
    free.advance(0.0, 2.0);
    let coast = free.momentum() / (p.m1 + p.m2);
    assert!(
        coast.abs() > 0.03,
        "without a brake it coasts at {coast} m/s"
    );
    let mut braked = Plant::new(p, swinging);
    braked.set_brake(flexaxis_io::plant::HOLDING_BRAKE);
    braked.advance(0.0, 3.0);
    let s = braked.state();
    // The motor is held; the load rings down against it with its own damping only.
    assert!(s.v1.abs() < 1e-4 && s.v2.abs() < 5e-3, "{s:?}");
    assert!(
        (s.x1 - 0.5).abs() < 0.01,
        "held near where it stopped: {s:?}"
    );
}
