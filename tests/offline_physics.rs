//! Closed-loop properties of the offline simulator with ideal sensors and zero latency, with
//! generous bounds: measured values are stated next to each bound.

use flexaxis::sim::{simulate, ClosedLoop, SimSpec};
use flexaxis_controller::Reference;
use flexaxis_io::PlantState;
use flexaxis_trajectory::PlanError;
use ipc_types::{Config, LawKind, MoveMode, ProfileKind, SensorModel};

/// NOTES.md's default move (0 -> 0.9 m, 2 m/s, 4 m/s^2, J = 500 m/s^3, 4.5 s record), ideal
/// sensors, zero latency, with this law, mode and profile.
fn spec(law: LawKind, mode: MoveMode, profile: ProfileKind) -> SimSpec {
    let mut s = SimSpec::from_config(&Config::default());
    assert_eq!(s.sensors.model, SensorModel::Ideal);
    assert_eq!(s.latency_s, 0.0);
    s.controller.law = law;
    s.motion.mode = mode;
    s.motion.profile = profile;
    s
}

#[test]
fn accfb_tracks_the_motor_reference() {
    let r = simulate(&spec(LawKind::Accfb, MoveMode::Motor, ProfileKind::Scurve)).unwrap();
    let m = r.metrics();
    let e1 = m.e1_max.unwrap();
    eprintln!("accfb motor mode, J = 500: e1_max = {:.3} um", e1 * 1e6);
    // Measured 10.4 um (the rigidised motor follows its 20 Hz PD; the error comes from the jerk
    // steps of the 7-segment profile). Bound 3x that; the industrial loop's is 468 um.
    assert!(e1 < 30e-6, "e1_max = {e1:e} m");
    assert_eq!(r.saturated_samples, 0);
}

#[test]
fn accfb_load_mode_with_the_smooth_profile_puts_the_load_on_target() {
    let r = simulate(&spec(LawKind::Accfb, MoveMode::Load, ProfileKind::Smooth)).unwrap();
    let m = r.metrics();
    let res_amp = m.res_amp.unwrap();
    let end = r.trace.len() - 1;
    let x2_end = r.trace.x2[end];
    eprintln!(
        "accfb load mode, smooth, J = 500: res_amp = {:.3} um, x2(4.5 s) - D = {:.3e} m",
        res_amp * 1e6,
        x2_end - 0.9
    );
    // Measured res_amp 3.9 um; the brief's bound is 0.05 mm (the paper's best case is 0.2 mm).
    assert!(res_amp < 0.05e-3, "res_amp = {res_amp:e} m");
    assert!((x2_end - 0.9).abs() < 1e-6, "x2 ends at {x2_end}");
    assert_eq!(r.saturated_samples, 0);
}

#[test]
fn industrial_loop_has_no_steady_state_error() {
    let r = simulate(&spec(
        LawKind::Industrial,
        MoveMode::Motor,
        ProfileKind::Scurve,
    ))
    .unwrap();
    let end = r.trace.len() - 1;
    let (e1, e2) = (r.trace.x1[end] - 0.9, r.trace.x2[end] - 0.9);
    eprintln!("industrial at 4.5 s: x1 - D = {e1:.3e} m, x2 - D = {e2:.3e} m");
    // Measured 5.8e-11 m and 2.0e-10 m: no integrator is needed, nothing pushes at rest.
    assert!(
        e1.abs() < 1e-6 && e2.abs() < 1e-6,
        "x1 - D = {e1:e}, x2 - D = {e2:e}"
    );
}

#[test]
fn holding_at_rest_applies_no_force_and_nothing_moves() {
    for law in [LawKind::Accfb, LawKind::Industrial] {
        let mut s = spec(law, MoveMode::Motor, ProfileKind::Scurve);
        s.motion.start = 0.45;
        s.motion.target = 0.45;
        let r = simulate(&s).unwrap();
        let u = r.trace.u.iter().fold(0.0f64, |a, u| a.max(u.abs()));
        let moved = (0..r.trace.len())
            .map(|k| {
                (r.trace.x1[k] - 0.45)
                    .abs()
                    .max((r.trace.x2[k] - 0.45).abs())
            })
            .fold(0.0f64, f64::max);
        eprintln!("{law:?} hold at 0.45 m: max |u| = {u:e} N, max displacement = {moved:e} m");
        assert!(u < 1e-9, "{law:?}: force {u} N at rest");
        assert!(moved < 1e-12, "{law:?}: moved {moved} m at rest");
    }
}

#[test]
fn a_move_beyond_the_drive_is_refused_by_the_planner() {
    let mut s = spec(LawKind::Accfb, MoveMode::Motor, ProfileKind::Scurve);
    s.motion.a_max = 40.0;
    s.motion.j_max = 5000.0;
    match simulate(&s) {
        // The feed-forward alone, (m1 + m2) 40 m/s^2 = 15.8 kN plus the load's swing, is beyond
        // 10 kN: the plan is refused before anything runs (measured peak 17.1 kN).
        Err(flexaxis::sim::SimError::Plan(PlanError::ForceLimit { peak, limit, .. })) => {
            eprintln!("a_max 40, J 5000: refused, peak {peak:.0} N > limit {limit:.0} N");
            assert!(peak > limit && limit == s.plant.force_limit);
        }
        Err(e) => panic!("refused for another reason: {e}"),
        // Had the planner let it through, the drive must still clamp it.
        Ok(r) => {
            let u = r.trace.u.iter().fold(0.0f64, |a, u| a.max(u.abs()));
            assert!(u <= s.plant.force_limit, "|u| = {u} N");
        }
    }
}

#[test]
fn the_drive_clamps_a_saturating_step_and_the_loop_still_settles() {
    // A 30 mm reference step asks for k2 * 0.03 = 166 kN (accfb) and kp * 0.03 = 16 kN
    // (industrial) at once: the drive clamps both to 10 kN.
    for law in [LawKind::Accfb, LawKind::Industrial] {
        let s = spec(law, MoveMode::Motor, ProfileKind::Scurve);
        let limit = s.plant.force_limit;
        let mut lp = ClosedLoop::new(
            &s,
            PlantState {
                x1: 0.45,
                v1: 0.0,
                x2: 0.45,
                v2: 0.0,
            },
        )
        .unwrap();
        let step = Reference {
            x1: 0.48,
            v1: 0.0,
            a1: 0.0,
        };
        let mut u_max = 0.0f64;
        let mut last = None;
        for _ in 0..4000 {
            let sample = lp.step(&step);
            u_max = u_max.max(sample.u.abs());
            last = Some(sample.state);
        }
        let end = last.unwrap();
        eprintln!(
            "{law:?} 30 mm step: {} samples saturated, max |u| = {u_max:.1} N, after 4 s \
             x1 - ref = {:.3e} m, x2 - ref = {:.3e} m",
            lp.saturated_samples,
            end.x1 - 0.48,
            end.x2 - 0.48
        );
        assert!(
            lp.saturated_samples > 0,
            "{law:?}: the step did not saturate"
        );
        assert!(u_max <= limit, "{law:?}: |u| = {u_max} N beyond {limit} N");
        assert!(
            // accfb leaves the load mode its own damping (zeta ~0.02, ~1 s time constant):
            // measured |x2 - ref| 0.51 mm at 4 s for accfb, 4e-12 m for industrial.
            (end.x1 - 0.48).abs() < 1e-5 && (end.x2 - 0.48).abs() < 2e-3,
            "{law:?}: did not settle after saturating: {end:?}"
        );
    }
}
