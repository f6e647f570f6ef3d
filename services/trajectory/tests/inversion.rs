//! Load-reference inversion: Eq. 2 driven by the inverted motor reference reproduces the load
//! profile; RK4 converges; e' and e'' agree with differences of e; the undamped closed form.

use flexaxis_trajectory::inversion::{LoadInversion, MotorReference};
use flexaxis_trajectory::load::DrivenLoad;
use flexaxis_trajectory::{Kinematics, Profile};
use ipc_types::{MoveMode, MoveParams, PlantParams, ProfileKind};

fn load_move(profile: ProfileKind, j_max: f64) -> Profile {
    Profile::from_move(&MoveParams {
        mode: MoveMode::Load,
        profile,
        j_max,
        ..MoveParams::default()
    })
    .unwrap()
}

/// (t, load, motor) on the uniform grid t_i = i h up to `t_max`.
fn invert_on_grid(
    profile: &Profile,
    plant: &PlantParams,
    h: f64,
    t_max: f64,
) -> Vec<(f64, Kinematics, MotorReference)> {
    let mut inv = LoadInversion::new(profile, plant);
    let n = (t_max / h).ceil() as usize;
    let mut out = Vec::with_capacity(n + 1);
    out.push((0.0, inv.load(), inv.motor()));
    for i in 1..=n {
        let t = i as f64 * h;
        inv.advance_to(t, |_, _, _| {});
        out.push((t, inv.load(), inv.motor()));
    }
    out
}

/// Integrates Eq. 2, m2 x2'' = k(x2)(x1 - x2) + c(x1' - x2'), with its own RK4 of step 2h,
/// taking x1, x1' at stage times from the grid of step h; returns max |x2 - x2_ref|.
fn replay_eq2(plant: &PlantParams, grid: &[(f64, Kinematics, MotorReference)]) -> f64 {
    let acc = |m: &MotorReference, x: f64, v: f64| {
        (plant.stiffness(x) * (m.x1 - x) + plant.c * (m.v1 - v)) / plant.m2
    };
    let (mut x, mut v) = (grid[0].1.p, 0.0);
    let mut worst: f64 = 0.0;
    for i in (0..grid.len() - 2).step_by(2) {
        let h = grid[i + 2].0 - grid[i].0;
        let (m0, m1, m2) = (&grid[i].2, &grid[i + 1].2, &grid[i + 2].2);
        let (k1x, k1v) = (v, acc(m0, x, v));
        let (k2x, k2v) = (
            v + 0.5 * h * k1v,
            acc(m1, x + 0.5 * h * k1x, v + 0.5 * h * k1v),
        );
        let (k3x, k3v) = (
            v + 0.5 * h * k2v,
            acc(m1, x + 0.5 * h * k2x, v + 0.5 * h * k2v),
        );
        let (k4x, k4v) = (v + h * k3v, acc(m2, x + h * k3x, v + h * k3v));
        x += h / 6.0 * (k1x + 2.0 * (k2x + k3x) + k4x);
        v += h / 6.0 * (k1v + 2.0 * (k2v + k3v) + k4v);
        worst = worst.max((x - grid[i + 2].1.p).abs());
    }
    worst
}

#[test]
fn eq2_driven_by_the_inverted_motor_reference_follows_the_load_profile() {
    let plant = PlantParams::default();
    for (kind, j) in [(ProfileKind::Smooth, 500.0), (ProfileKind::Scurve, 50.0)] {
        let profile = load_move(kind, j);
        let grid = invert_on_grid(&profile, &plant, 5e-6, profile.duration() + 0.05);
        let worst = replay_eq2(&plant, &grid);
        println!("{} J={j}: max |x2 - x2_ref| = {worst:.3e} m", kind.name());
        assert!(worst < 1e-6, "{worst}");
        // The motor path really differs from the load path (the test is not vacuous).
        let max_e = grid.iter().map(|g| g.2.e.abs()).fold(0.0, f64::max);
        assert!(max_e > 1e-3, "{max_e}");
    }
}

#[test]
fn rk4_converges_the_deflection_to_well_below_a_nanometre() {
    let plant = PlantParams::default();
    for (kind, j) in [(ProfileKind::Smooth, 500.0), (ProfileKind::Scurve, 500.0)] {
        let profile = load_move(kind, j);
        let (mut coarse, mut fine) = (
            LoadInversion::new(&profile, &plant),
            LoadInversion::new(&profile, &plant).with_max_substep(2.5e-6),
        );
        let mut worst: f64 = 0.0;
        for k in 1..=1100 {
            let t = k as f64 * 1e-3;
            coarse.advance_to(t, |_, _, _| {});
            fine.advance_to(t, |_, _, _| {});
            worst = worst.max((coarse.motor().e - fine.motor().e).abs());
        }
        println!(
            "{} J={j}: |e(10 us) - e(2.5 us)| <= {worst:.3e} m",
            kind.name()
        );
        assert!(worst < 1e-12, "{worst}");
    }
}

#[test]
fn deflection_rates_match_differences_of_the_deflection() {
    for c in [PlantParams::default().c, 0.0] {
        let plant = PlantParams {
            c,
            ..PlantParams::default()
        };
        let profile = load_move(ProfileKind::Smooth, 500.0);
        let h = 1e-5;
        let grid = invert_on_grid(&profile, &plant, h, profile.duration());
        let knots = match &profile {
            Profile::Smooth(s) => s.knots(),
            Profile::Scurve(_) => unreachable!(),
        };
        let mut worst = (0.0f64, 0.0f64);
        for w in grid.windows(3) {
            let (l, m, r) = (&w[0].2, &w[1].2, &w[2].2);
            if knots.iter().any(|&k| (k - w[1].0).abs() < 2.5 * h) {
                continue;
            }
            let de = (r.e - l.e) / (2.0 * h) - m.e_dot;
            let dde = (r.e_dot - l.e_dot) / (2.0 * h) - m.e_ddot;
            worst = (worst.0.max(de.abs()), worst.1.max(dde.abs()));
        }
        println!(
            "c = {c}: max |de/dt - e'| = {:.2e} m/s, |de'/dt - e''| = {:.2e} m/s^2",
            worst.0, worst.1
        );
        // O(h^2) central-difference error of signals of size ~0.1 m/s and ~20 m/s^2.
        assert!(worst.0 < 1e-6 && worst.1 < 1e-3, "{worst:?}");
        if c == 0.0 {
            for (_, load, m) in &grid {
                let e = plant.m2 * load.a / plant.stiffness(load.p);
                assert!((m.e - e).abs() < 1e-15);
            }
        }
    }
}

#[test]
fn initial_deflection_is_zero_and_the_first_knot_jumps_by_m2_j_over_c() {
    let plant = PlantParams::default();
    let profile = load_move(ProfileKind::Scurve, 500.0);
    let inv = LoadInversion::new(&profile, &plant);
    let m = inv.motor();
    assert_eq!((m.e, m.e_dot, m.x1, m.v1), (0.0, 0.0, 0.0, 0.0));
    assert!((m.e_ddot - plant.m2 * 500.0 / plant.c).abs() < 1e-9);
    assert_eq!(m.a1, m.e_ddot);
}

#[test]
fn driven_load_lags_and_oscillates_about_the_motor() {
    // Motor mode: the load follows x1 through the spring; during the constant-acceleration
    // phase its mean lag is the quasi-static m2 a / k.
    let plant = PlantParams::default();
    let profile = Profile::from_move(&MoveParams::default()).unwrap();
    let mut load = DrivenLoad::new(&profile, &plant);
    let (t0, t1) = (0.2, 0.4);
    load.advance_to(t0, |_, _, _| {});
    let (mut sum, mut n) = (0.0, 0usize);
    load.advance_to(t1, |_, motor, l| {
        sum += motor.p - l.x2;
        n += 1;
    });
    let mean_lag = sum / n as f64;
    let x_mid = profile.sample(0.3).p;
    let quasi_static = plant.m2 * 4.0 / plant.stiffness(x_mid);
    println!("mean lag {mean_lag:.4e} m, quasi-static {quasi_static:.4e} m");
    assert!((mean_lag - quasi_static).abs() < 0.3 * quasi_static);
    // Energy-free check of Eq. 2 itself: the load's acceleration is the spring-damper force.
    let l = load.load();
    let m = load.motor();
    let f = plant.stiffness(l.x2) * (m.p - l.x2) + plant.c * (m.v - l.v2);
    assert!((l.a2 * plant.m2 - f).abs() < 1e-9);
}
