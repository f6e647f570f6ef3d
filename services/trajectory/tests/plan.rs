//! The sampled plan: the expected feasibility of the paper's moves in each mode, the closed-form
//! peak of the load-mode S-curve, and the shape of the sample sequence.

use flexaxis_trajectory::plan::{Plan, DEFLECTION_END_TOL};
use flexaxis_trajectory::{PlanError, Profile};
use ipc_types::{MoveMode, MoveParams, PlantParams, ProfileKind};

const DT: f64 = 1e-3;

fn mv(mode: MoveMode, profile: ProfileKind, j_max: f64) -> MoveParams {
    MoveParams {
        mode,
        profile,
        j_max,
        ..MoveParams::default()
    }
}

fn build(mode: MoveMode, profile: ProfileKind, j_max: f64) -> Result<Plan, PlanError> {
    Plan::build(&mv(mode, profile, j_max), &PlantParams::default(), DT)
}

#[test]
fn load_mode_scurve_at_high_jerk_is_refused_with_the_closed_form_peak() {
    let plant = PlantParams::default();
    let err = build(MoveMode::Load, ProfileKind::Scurve, 500.0).unwrap_err();
    let PlanError::ForceLimit {
        peak,
        limit,
        at_t,
        mode,
    } = err
    else {
        panic!("expected ForceLimit, got {err:?}");
    };
    // At t = 0: a2 = e = e' = 0 and e'' jumps to m2 J / c, so u = m1 m2 J / c.
    let expected = plant.m1 * plant.m2 * 500.0 / plant.c;
    println!("load scurve J=500: peak {peak:.1} N at {at_t} s (closed form {expected:.1} N)");
    assert!(
        (peak - expected).abs() < 1e-6 * expected,
        "{peak} vs {expected}"
    );
    assert!(peak > 2.0 * limit, "NOTES: tens of kN, got {peak}");
    assert_eq!(
        (limit, at_t, mode),
        (plant.force_limit, 0.0, MoveMode::Load)
    );
    let msg = build(MoveMode::Load, ProfileKind::Scurve, 500.0)
        .unwrap_err()
        .to_string();
    for part in ["88566", "10000", "t = 0.0000 s", "smooth", "jerk", "load"] {
        assert!(msg.contains(part), "{part} missing from: {msg}");
    }
}

#[test]
fn the_feasible_moves_of_the_paper_are_accepted_and_report_their_peaks() {
    let cases = [
        (MoveMode::Motor, ProfileKind::Scurve, 500.0),
        (MoveMode::Motor, ProfileKind::Scurve, 50.0),
        (MoveMode::Motor, ProfileKind::Smooth, 500.0),
        (MoveMode::Load, ProfileKind::Smooth, 500.0),
        (MoveMode::Load, ProfileKind::Smooth, 50.0),
        (MoveMode::Load, ProfileKind::Scurve, 50.0),
    ];
    let plant = PlantParams::default();
    for (mode, profile, j) in cases {
        let plan =
            build(mode, profile, j).unwrap_or_else(|e| panic!("{mode:?} {profile:?} {j}: {e}"));
        println!(
            "{} {} J={j}: profile {:.6} s, t_end {:.6} s, {} samples, peak {:.1} N at {:.4} s",
            mode.name(),
            profile.name(),
            plan.profile.duration(),
            plan.t_end,
            plan.len(),
            plan.peak_force,
            plan.peak_force_t
        );
        assert!(plan.peak_force <= plant.force_limit);
        // Rigid-body lower bound: at constant acceleration the force is at least near (m1+m2) a.
        assert!(
            plan.peak_force > 0.9 * (plant.m1 + plant.m2) * 4.0,
            "{}",
            plan.peak_force
        );
        let max_sample = plan
            .samples
            .iter()
            .map(|s| s.force_ff.abs())
            .fold(0.0, f64::max);
        assert!(
            max_sample <= plan.peak_force + 1e-9,
            "samples are part of the peak search"
        );
    }
}

#[test]
fn plan_ends_with_one_sample_at_rest_at_the_target_and_holds_it() {
    for (mode, profile) in [
        (MoveMode::Motor, ProfileKind::Scurve),
        (MoveMode::Load, ProfileKind::Smooth),
    ] {
        let m = mv(mode, profile, 500.0);
        let plan = Plan::build(&m, &PlantParams::default(), DT).unwrap();
        let n = plan.len();
        assert_eq!(n, ((plan.t_end - 1e-9) / DT).ceil() as usize + 1);
        assert!((n - 1) as f64 * DT >= plan.t_end - 1e-9);
        assert!((n - 2) as f64 * DT < plan.t_end);
        let last = plan.at(n - 1);
        assert_eq!(last.x1, m.target);
        assert_eq!(last.x2, m.target);
        assert_eq!(
            (last.v1, last.a1, last.v2, last.a2, last.force_ff),
            (0.0, 0.0, 0.0, 0.0, 0.0)
        );
        assert_eq!(plan.at(n + 1000), last);
        let first = plan.at(0);
        assert_eq!(
            (first.x1, first.x2, first.v1, first.v2),
            (m.start, m.start, 0.0, 0.0)
        );
        assert!(!plan.is_empty());
    }
}

#[test]
fn motor_mode_samples_the_profile_for_both_paths() {
    let m = mv(MoveMode::Motor, ProfileKind::Scurve, 50.0);
    let plan = Plan::build(&m, &PlantParams::default(), DT).unwrap();
    let profile = Profile::from_move(&m).unwrap();
    assert_eq!(plan.t_end, profile.duration());
    for k in 0..plan.len() - 1 {
        let s = plan.at(k);
        let p = profile.sample(k as f64 * DT);
        assert_eq!((s.x1, s.v1, s.a1), (p.p, p.v, p.a), "k = {k}");
        assert_eq!((s.x2, s.v2, s.a2), (p.p, p.v, p.a), "k = {k}");
    }
}

#[test]
fn load_mode_motor_reference_leads_and_returns_to_the_load_path() {
    let m = mv(MoveMode::Load, ProfileKind::Smooth, 500.0);
    let plant = PlantParams::default();
    let plan = Plan::build(&m, &plant, DT).unwrap();
    let profile = Profile::from_move(&m).unwrap();
    // The motor reference ends a few time constants c/k after the profile.
    let tau = plant.c / plant.stiffness(m.target);
    assert!(plan.t_end > profile.duration() && plan.t_end < profile.duration() + 40.0 * tau);
    let mut max_e: f64 = 0.0;
    for k in 0..plan.len() {
        let s = plan.at(k);
        let p = profile.sample(k as f64 * DT);
        if k + 1 < plan.len() {
            assert_eq!((s.x2, s.v2, s.a2), (p.p, p.v, p.a), "k = {k}");
        }
        max_e = max_e.max((s.x1 - s.x2).abs());
        assert!((s.force_ff - (plant.m1 * s.a1 + plant.m2 * s.a2)).abs() < 1e-9);
    }
    // Quasi-static deflection m2 a / k at the peak acceleration bounds e.
    let bound = plant.m2 * m.a_max / plant.min_stiffness_over_stroke();
    println!("load smooth J=500: max |e| = {max_e:.3e} m (m2 a_max / k_min = {bound:.3e})");
    assert!(max_e > 0.5 * plant.m2 * m.a_max / plant.k0 && max_e <= bound * 1.01);
    let before_last = plan.at(plan.len() - 2);
    assert!((before_last.x1 - m.target).abs() < 1e3 * DEFLECTION_END_TOL);
}

#[test]
fn negative_and_zero_moves_plan() {
    let plant = PlantParams::default();
    let m = MoveParams {
        mode: MoveMode::Load,
        profile: ProfileKind::Smooth,
        start: 0.9,
        target: 0.1,
        ..MoveParams::default()
    };
    let plan = Plan::build(&m, &plant, DT).unwrap();
    assert_eq!(plan.at(usize::MAX).x1, 0.1);
    assert!(plan.samples.windows(2).all(|w| w[1].x2 <= w[0].x2));
    let zero = MoveParams {
        start: 0.4,
        target: 0.4,
        ..MoveParams::default()
    };
    let plan = Plan::build(&zero, &plant, DT).unwrap();
    assert_eq!((plan.len(), plan.t_end, plan.peak_force), (1, 0.0, 0.0));
    assert_eq!(plan.at(3).x1, 0.4);
}

#[test]
fn invalid_inputs_are_refused_naming_field_and_limit() {
    let plant = PlantParams::default();
    let out = MoveParams {
        target: 1.5,
        ..MoveParams::default()
    };
    let e = Plan::build(&out, &plant, DT).unwrap_err();
    assert!(matches!(e, PlanError::InvalidMove(_)), "{e:?}");
    assert!(
        e.to_string().contains("move.target") && e.to_string().contains("1.5"),
        "{e}"
    );
    let e = Plan::build(&MoveParams::default(), &plant, 0.0).unwrap_err();
    assert_eq!(
        e,
        PlanError::InvalidLimit {
            field: "dt",
            value: 0.0,
            limit: "finite and > 0"
        }
    );
    let bad_plant = PlantParams { c: -1.0, ..plant };
    let e = Plan::build(&MoveParams::default(), &bad_plant, DT).unwrap_err();
    assert!(
        matches!(e, PlanError::InvalidPlant { field: "c", .. }),
        "{e:?}"
    );
}

#[test]
fn undamped_plant_inverts_the_smooth_profile_and_refuses_the_scurve() {
    let plant = PlantParams {
        c: 0.0,
        ..PlantParams::default()
    };
    let smooth = mv(MoveMode::Load, ProfileKind::Smooth, 500.0);
    let plan = Plan::build(&smooth, &plant, DT).unwrap();
    assert_eq!(plan.t_end, Profile::from_move(&smooth).unwrap().duration());
    for s in &plan.samples {
        let e = plant.m2 * s.a2 / plant.stiffness(s.x2);
        assert!((s.x1 - s.x2 - e).abs() < 1e-15);
    }
    let e = Plan::build(&mv(MoveMode::Load, ProfileKind::Scurve, 50.0), &plant, DT).unwrap_err();
    assert!(
        matches!(e, PlanError::ForceLimit { peak, .. } if peak.is_infinite()),
        "{e:?}"
    );
}
