//! The straight-line path of several axes: the axes stay on the line and end at the target at
//! rest; every axis keeps its own limits and the binding one is reached; a one-axis machine is
//! the single-axis plan; the paper's diagonal with Eq. 3 coupling is the alpha model; Eq. 2
//! holds along the inverted motor reference with a time-varying (coupled) stiffness; force and
//! input refusals name the axis.

use flexaxis_trajectory::{PathPlan, Plan, PlanError, Profile, RefSample};
use ipc_types::machine::{
    AxisLimits, AxisParams, AxisPlant, MachineParams, PathParams, RigidParams, StiffnessLaw,
};
use ipc_types::{ControllerParams, MoveMode, MoveParams, PlantParams, ProfileKind, SensorParams};
use proptest::prelude::*;

const DT: f64 = 1e-3;

fn wide_plant() -> PlantParams {
    PlantParams {
        stroke_min: -1.0,
        stroke_max: 1.0,
        ..PlantParams::default()
    }
}

fn flexible(name: &str, plant: PlantParams, law: StiffnessLaw, mode: MoveMode) -> AxisParams {
    AxisParams {
        name: name.into(),
        plant: AxisPlant::Flexible {
            plant,
            stiffness: law,
        },
        sensors: SensorParams::default(),
        controller: ControllerParams::default(),
        limits: AxisLimits::NONE,
        mode,
    }
}

fn rigid(name: &str, mass: f64) -> AxisParams {
    AxisParams {
        name: name.into(),
        plant: AxisPlant::Rigid(RigidParams {
            mass,
            viscous: 5.0,
            force_limit: 10_000.0,
            stroke_min: -1.0,
            stroke_max: 1.0,
        }),
        sensors: SensorParams::default(),
        controller: ControllerParams::default(),
        limits: AxisLimits::NONE,
        mode: MoveMode::Motor,
    }
}

fn path(profile: ProfileKind, start: &[f64], target: &[f64], j_max: f64) -> PathParams {
    PathParams {
        profile,
        start: start.to_vec(),
        target: target.to_vec(),
        v_max: 2.0,
        a_max: 4.0,
        j_max,
        smooth_ms: 20.0,
    }
}

fn jerk(plan: &PathPlan, axis: usize, k: usize) -> f64 {
    plan.direction[axis] * plan.path_at(k).j
}

fn max_over(plan: &PathPlan, f: impl Fn(usize) -> f64) -> f64 {
    (0..plan.len()).map(f).fold(0.0, f64::max)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    /// Test 1 (and the bound half of test 2): the load references stay on the line through
    /// start and target, end exactly at the target at rest, and no axis exceeds its limits.
    #[test]
    fn axes_stay_on_the_straight_line_and_end_at_the_target_at_rest(
        start in prop::collection::vec(-0.5f64..0.5, 3),
        delta in prop::collection::vec(-0.4f64..0.4, 3),
        three in any::<bool>(),
        hold_one in any::<bool>(),
        smooth in any::<bool>(),
        load_mode in any::<bool>(),
        vlim in 0.2f64..3.0,
        alim in 0.5f64..6.0,
        jlim in 20.0f64..800.0,
    ) {
        let n = if three { 3 } else { 2 };
        let mut target: Vec<f64> = start.iter().zip(&delta).map(|(s, d)| s + d).collect();
        if hold_one {
            target[n - 1] = start[n - 1]; // an axis that does not move (u = 0)
        }
        let (start, target) = (&start[..n], &target[..n]);
        let plant = PlantParams { force_limit: 1e7, ..wide_plant() };
        let mode = if load_mode { MoveMode::Load } else { MoveMode::Motor };
        let mut x = flexible("x", plant, StiffnessLaw::OwnLoad, mode);
        x.limits = AxisLimits { v_max: vlim, a_max: alim, j_max: jlim };
        let mut axes = vec![x, rigid("y", 80.0)];
        if n == 3 {
            axes.push(flexible(
                "z",
                plant,
                StiffnessLaw::Coupled { source: 1, origin: 0.1, offset: 2000.0 },
                MoveMode::Load,
            ));
        }
        for a in &mut axes {
            a.plant = match a.plant {
                AxisPlant::Rigid(r) => AxisPlant::Rigid(RigidParams { force_limit: 1e7, ..r }),
                p => p,
            };
        }
        let profile = if smooth { ProfileKind::Smooth } else { ProfileKind::Scurve };
        let machine = MachineParams { axes, path: path(profile, start, target, 500.0) };
        let plan = PathPlan::build(&machine, DT).unwrap();
        let u = &plan.direction;
        prop_assert_eq!(plan.axis_count(), n);
        let mut worst: f64 = 0.0;
        for k in 0..plan.len() {
            for i in 0..n {
                prop_assert_eq!(plan.axis_samples(i).len(), plan.len());
                for j in 0..i {
                    let (xi, xj) = (plan.at(i, k).x2 - start[i], plan.at(j, k).x2 - start[j]);
                    worst = worst.max((xi * u[j] - xj * u[i]).abs());
                }
            }
        }
        prop_assert!(worst <= 1e-12, "off the line by {worst:e}");
        for (i, &target_i) in target.iter().enumerate() {
            let last = plan.at(i, plan.len() - 1);
            prop_assert_eq!(last, RefSample::rest(target_i));
            prop_assert_eq!(plan.at(i, plan.len() + 10), last);
            let l = machine.axes[i].limits;
            let vmax = max_over(&plan, |k| plan.at(i, k).v2.abs());
            let amax = max_over(&plan, |k| plan.at(i, k).a2.abs());
            let jmax = max_over(&plan, |k| jerk(&plan, i, k).abs());
            prop_assert!(vmax <= l.v_max + 1e-9 && amax <= l.a_max + 1e-9 && jmax <= l.j_max + 1e-9);
        }
        // The path itself ends at L at rest.
        let end = plan.path_at(plan.len() - 1);
        prop_assert_eq!((end.p, end.v, end.a), (plan.length, 0.0, 0.0));
    }
}

/// Test 2: x binds the speed, y the acceleration, z the jerk; each is reached.
#[test]
fn every_axis_keeps_its_own_limits_and_the_binding_one_is_reached() {
    for profile in [ProfileKind::Scurve, ProfileKind::Smooth] {
        let mut x = flexible("x", wide_plant(), StiffnessLaw::OwnLoad, MoveMode::Motor);
        x.limits.v_max = 0.6;
        let mut y = rigid("y", 120.0);
        y.limits.a_max = 0.8;
        let mut z = rigid("z", 40.0);
        // Low enough that the jerk ramps (a / j) outlast the smooth profile's 20 ms average.
        z.limits.j_max = 5.0;
        let machine = MachineParams {
            axes: vec![x, y, z],
            path: path(profile, &[0.0, 0.0, 0.0], &[0.9, 0.4, 0.2], 500.0),
        };
        let plan = PathPlan::build(&machine, DT).unwrap();
        let lim = machine.path.effective_limits(&machine.axes);
        let u = &plan.direction;
        println!(
            "{}: L = {:.6} m, u = {u:?}, effective v {:.6} a {:.6} j {:.6}, t_end {:.3} s",
            profile.name(),
            plan.length,
            lim.v_max,
            lim.a_max,
            lim.j_max,
            plan.t_end
        );
        for (i, axis) in machine.axes.iter().enumerate() {
            let vmax = max_over(&plan, |k| plan.at(i, k).v2.abs());
            let amax = max_over(&plan, |k| plan.at(i, k).a2.abs());
            let jmax = max_over(&plan, |k| jerk(&plan, i, k).abs());
            println!(
                "  {}: max |v| {vmax:.9} |a| {amax:.9} |j| {jmax:.9}",
                axis.name
            );
            let l = axis.limits;
            assert!(vmax <= l.v_max + 1e-9 && amax <= l.a_max + 1e-9 && jmax <= l.j_max + 1e-9);
            // The path's own limits, projected, hold too.
            assert!(vmax <= 2.0 * u[i].abs() + 1e-9 && amax <= 4.0 * u[i].abs() + 1e-9);
            // Motor and load references coincide outside load mode.
            for k in 0..plan.len() {
                let s = plan.at(i, k);
                assert_eq!((s.x1, s.v1, s.a1), (s.x2, s.v2, s.a2));
            }
        }
        let v_x = max_over(&plan, |k| plan.at(0, k).v2.abs());
        let a_y = max_over(&plan, |k| plan.at(1, k).a2.abs());
        let j_z = max_over(&plan, |k| jerk(&plan, 2, k).abs());
        assert!((v_x - 0.6).abs() < 1e-6, "x speed {v_x}");
        assert!((a_y - 0.8).abs() < 1e-6, "y acceleration {a_y}");
        assert!((j_z - 5.0).abs() < 1e-6, "z jerk {j_z}");
        // Rigid force is m a.
        for k in 0..plan.len() - 1 {
            let s = plan.at(1, k);
            assert_eq!(s.force_ff, 120.0 * s.a2);
        }
    }
}

/// Per field (x1, v1, a1, x2, v2, a2, force_ff): max |a - b| over the samples, relative to
/// the field's largest magnitude in `b` (or 1 if that is below 1).
fn sample_differences(a: &[RefSample], b: &[RefSample]) -> [f64; 7] {
    assert_eq!(a.len(), b.len(), "lengths");
    let fields = |s: &RefSample| [s.x1, s.v1, s.a1, s.x2, s.v2, s.a2, s.force_ff];
    let mut scale = [1.0f64; 7];
    for q in b {
        for (m, x) in scale.iter_mut().zip(fields(q)) {
            *m = m.max(x.abs());
        }
    }
    let mut worst = [0.0f64; 7];
    for (p, q) in a.iter().zip(b) {
        for (i, (x, y)) in fields(p).into_iter().zip(fields(q)).enumerate() {
            worst[i] = worst[i].max((x - y).abs() / scale[i]);
        }
    }
    worst
}

/// Test 3: a one-axis machine is the single-axis `Plan` of the equivalent move: bit-identical
/// from 0; from another start within the single-axis profile's own rounding (it works in
/// absolute positions, so the smooth profile's v = (p(t) - p(t - Tm)) / Tm cancels about
/// ulp(x) / Tm; the path's s(t) starts at 0).
#[test]
fn one_axis_machine_is_the_single_axis_plan() {
    let plant = PlantParams::default();
    for (start, target) in [(0.0, 0.9), (0.0, 0.35), (0.1, 0.85), (0.8, 0.2), (0.3, 0.3)] {
        for (mode, kind, j) in [
            (MoveMode::Motor, ProfileKind::Scurve, 500.0),
            (MoveMode::Motor, ProfileKind::Smooth, 500.0),
            (MoveMode::Load, ProfileKind::Scurve, 50.0),
            (MoveMode::Load, ProfileKind::Smooth, 500.0),
        ] {
            let m = MoveParams {
                mode,
                profile: kind,
                start,
                target,
                j_max: j,
                ..MoveParams::default()
            };
            let single = Plan::build(&m, &plant, DT).unwrap();
            let machine = MachineParams {
                axes: vec![flexible("x", plant, StiffnessLaw::OwnLoad, mode)],
                path: path(kind, &[start], &[target], j),
            };
            let multi = PathPlan::build(&machine, DT).unwrap();
            let what = format!("{start}->{target} {} {}", mode.name(), kind.name());
            let worst = sample_differences(multi.axis_samples(0), &single.samples);
            let bits = multi.axis_samples(0) == &single.samples[..];
            let w: Vec<String> = worst.iter().map(|d| format!("{d:.1e}")).collect();
            println!("{what}: bit-identical {bits}, relative differences {w:?}");
            if start == 0.0 {
                assert!(bits, "{what}");
                assert_eq!(multi.peak_force[0], single.peak_force);
            }
            // Positions within 1e-15 m; rates and force within 1e-13 of their largest values
            // (the force of a motor-mode plan carries m2 x2'' of the driven oscillator, which
            // amplifies a 1e-16 m difference in x1 by k / m2 and keeps it over the move).
            assert!(worst[0] <= 1e-15 && worst[3] <= 1e-15, "{what}: {worst:?}");
            assert!(worst.iter().all(|&d| d <= 1e-13), "{what}: {worst:?}");
            assert!((multi.peak_force[0] - single.peak_force).abs() <= 1e-13 * single.peak_force);
            assert_eq!(multi.peak_force_t[0], single.peak_force_t);
            assert_eq!(multi.t_end, single.t_end);
            if start == target {
                assert_eq!(multi.len(), 1);
                assert_eq!(multi.at(0, 0), RefSample::rest(start));
            }
        }
    }
}

/// Test 4: the paper's diagonal, X coupled to Y by Eq. 3, is the single-axis alpha model.
#[test]
fn diagonal_with_eq3_coupling_is_the_alpha_model() {
    let plant = PlantParams::default();
    let x = flexible(
        "x",
        plant,
        StiffnessLaw::Coupled {
            source: 1,
            origin: 0.0,
            offset: 0.0,
        },
        MoveMode::Load,
    );
    let machine = MachineParams {
        axes: vec![x, rigid("y", 120.0)],
        path: path(ProfileKind::Smooth, &[0.0, 0.0], &[0.9, 0.4], 500.0),
    };
    let plan = PathPlan::build(&machine, DT).unwrap();
    let l = plan.length;
    let ux = 0.9 / l;
    let single = Plan::build(
        &MoveParams {
            mode: MoveMode::Load,
            profile: ProfileKind::Smooth,
            start: 0.0,
            target: 0.9,
            v_max: 2.0 * ux,
            a_max: 4.0 * ux,
            j_max: 500.0 * ux,
            smooth_ms: 20.0,
        },
        &PlantParams {
            alpha: 0.4 / 0.9,
            ..plant
        },
        DT,
    )
    .unwrap();
    let n = plan.len().max(single.len());
    let (mut dx1, mut dx2, mut dv1, mut da1) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for k in 0..n {
        let (p, q) = (plan.at(0, k), single.at(k));
        dx1 = dx1.max((p.x1 - q.x1).abs());
        dx2 = dx2.max((p.x2 - q.x2).abs());
        dv1 = dv1.max((p.v1 - q.v1).abs());
        da1 = da1.max((p.a1 - q.a1).abs());
    }
    let max_e = (0..n)
        .map(|k| (plan.at(0, k).x1 - plan.at(0, k).x2).abs())
        .fold(0.0, f64::max);
    println!(
        "diagonal: L = {l:.6} m, {} vs {} samples, max |e| {max_e:.3e} m; |dx1| {dx1:.2e} m, \
         |dx2| {dx2:.2e} m, |dv1| {dv1:.2e} m/s, |da1| {da1:.2e} m/s^2; peak {:.1} vs {:.1} N",
        plan.len(),
        single.len(),
        plan.peak_force[0],
        single.peak_force
    );
    assert!(max_e > 1e-3, "the inversion is not vacuous: {max_e}");
    assert!(dx1 < 1e-9 && dx2 < 1e-9, "{dx1:e} {dx2:e}");
    assert!(dv1 < 1e-7 && da1 < 1e-5, "{dv1:e} {da1:e}");
    assert!((plan.peak_force[0] - single.peak_force).abs() < 1e-6 * single.peak_force);
    assert!((plan.t_end - single.t_end).abs() < 1e-9);
}

/// Test 5: Eq. 2 and its time derivative hold along the plan with the coupled, time-varying
/// stiffness of a source axis moving the other way (non-zero origin and offset), damped and
/// undamped; and the motor reference's rates are the time derivatives of its positions.
#[test]
fn eq2_holds_along_the_inverted_reference_with_a_coupled_stiffness() {
    let (origin, offset) = (0.3, -5000.0);
    let dt = 1e-4;
    for c in [PlantParams::default().c, 0.0] {
        let plant = PlantParams { c, ..wide_plant() };
        let law = StiffnessLaw::Coupled {
            source: 1,
            origin,
            offset,
        };
        let machine = MachineParams {
            axes: vec![flexible("x", plant, law, MoveMode::Load), rigid("y", 120.0)],
            path: path(ProfileKind::Smooth, &[0.05, 0.6], &[0.85, 0.1], 50.0),
        };
        let plan = PathPlan::build(&machine, dt).unwrap();
        let (m2, s) = (plant.m2, plant.stiffness_slope);
        let ux = plan.direction[0];
        let k_at = |k: usize| plant.k0 + s * (plan.at(1, k).x2 - origin) + offset;
        let a_max = max_over(&plan, |k| plan.at(0, k).a2.abs());
        let j_max = max_over(&plan, |k| jerk(&plan, 0, k).abs());
        let (mut r0, mut r1, mut fd_v, mut fd_a, mut rate_term) = (0.0f64, 0.0f64, 0.0, 0.0, 0.0);
        let knots: Vec<f64> = match &plan.profile {
            Profile::Smooth(p) => p.knots().to_vec(),
            Profile::Scurve(_) => unreachable!(),
        };
        for k in 1..plan.len() - 1 {
            let (x, y) = (plan.at(0, k), plan.at(1, k));
            let (e, e1, e2) = (x.x1 - x.x2, x.v1 - x.v2, x.a1 - x.a2);
            let (kk, k1) = (k_at(k), s * y.v2);
            // Eq. 2 with x = x_ref: m2 x2'' = k (x1 - x2) + c (x1' - x2').
            r0 = r0.max((m2 * x.a2 - kk * e - c * e1).abs());
            // Its time derivative: m2 x2''' = k' e + k e' + c e''.
            r1 = r1.max((m2 * ux * plan.path_at(k).j - k1 * e - kk * e1 - c * e2).abs());
            rate_term = f64::max(rate_term, (k1 * e).abs());
            // Central differences of the sampled reference, away from the profile's knots
            // (where e has a transient of time constant c / k).
            let t = k as f64 * dt;
            if knots.iter().all(|&kn| t - kn > 0.01 || kn - t > 0.002) {
                let (p, q) = (plan.at(0, k - 1), plan.at(0, k + 1));
                fd_v = f64::max(fd_v, ((q.x1 - p.x1) / (2.0 * dt) - x.v1).abs());
                fd_a = f64::max(fd_a, ((q.v1 - p.v1) / (2.0 * dt) - x.a1).abs());
            }
        }
        let scale = m2 * a_max;
        println!(
            "c = {c:.2}: |Eq. 2 residual| {r0:.2e} N ({:.1e} of m2 a_max = {scale:.1} N), \
             |d/dt residual| {r1:.2e} N/s (m2 j_max = {:.1}), max |k' e| {rate_term:.1} N/s; \
             central differences: |dx1/dt - v1| {fd_v:.2e} m/s, |dv1/dt - a1| {fd_a:.2e} m/s^2",
            r0 / scale,
            m2 * j_max
        );
        assert!(r0 < 1e-6 && r0 < 1e-9 * scale, "{r0:e}");
        assert!(r1 < 1e-6 * m2 * j_max, "{r1:e}");
        // k' e is not negligible: a wrong or missing k' would show in the differences.
        let k_rate_in_a1 = if c > 0.0 {
            rate_term / c
        } else {
            f64::INFINITY
        };
        assert!(k_rate_in_a1 > 0.1, "{k_rate_in_a1}");
        assert!(fd_v < 1e-6 && fd_a < 1e-3, "{fd_v:e} {fd_a:e}");
        // The reference ends at rest on the target.
        let last = plan.at(0, plan.len() - 1);
        assert_eq!(last, RefSample::rest(0.85));
    }
}

fn axis_of(e: &PlanError) -> (&str, &PlanError) {
    match e {
        PlanError::Axis { axis, error } => (axis, error),
        other => panic!("expected an axis error, got {other:?}"),
    }
}

/// Test 6: force-limit refusals (flexible and rigid) and invalid input name the axis.
#[test]
fn refusals_name_the_axis() {
    let plant = PlantParams::default();
    let coupled = StiffnessLaw::Coupled {
        source: 1,
        origin: 0.0,
        offset: 0.0,
    };
    // Load mode on the plain S-curve at J = 500: e'' jumps by m2 J u / c at t = 0.
    let machine = MachineParams {
        axes: vec![
            flexible("x", plant, coupled, MoveMode::Load),
            rigid("y", 120.0),
        ],
        path: path(ProfileKind::Scurve, &[0.0, 0.0], &[0.9, 0.4], 500.0),
    };
    let err = PathPlan::build(&machine, DT).unwrap_err();
    let (axis, inner) = axis_of(&err);
    assert_eq!(axis, "x");
    let PlanError::ForceLimit {
        peak, limit, mode, ..
    } = *inner
    else {
        panic!("{inner:?}");
    };
    let ux = 0.9 / machine.path.length();
    let expected = plant.m1 * plant.m2 * 500.0 * ux / plant.c;
    println!("{err}");
    assert!(
        (peak - expected).abs() < 1e-6 * expected,
        "{peak} vs {expected}"
    );
    assert_eq!((limit, mode), (plant.force_limit, MoveMode::Load));
    assert!(err
        .to_string()
        .starts_with("axis x: the load-reference plan"));

    // A rigid axis whose drive cannot give m a.
    let mut m2 = machine.clone();
    m2.path.profile = ProfileKind::Smooth;
    if let AxisPlant::Rigid(r) = &mut m2.axes[1].plant {
        r.force_limit = 100.0;
    }
    let err = PathPlan::build(&m2, DT).unwrap_err();
    let (axis, inner) = axis_of(&err);
    assert_eq!(axis, "y");
    let uy = 0.4 / machine.path.length();
    assert!(
        matches!(*inner, PlanError::ForceLimit { peak, limit, .. }
            if limit == 100.0 && (peak - 120.0 * 4.0 * uy).abs() < 1e-6),
        "{inner:?}"
    );
    println!("{err}");

    // Invalid input.
    let mut bad = m2.clone();
    bad.path.target[1] = 1.5;
    let err = PathPlan::build(&bad, DT).unwrap_err();
    println!("{err}");
    assert!(matches!(
        axis_of(&err),
        ("y", PlanError::OutOfStroke { .. })
    ));

    let mut bad = m2.clone();
    bad.axes[0].plant = AxisPlant::Flexible {
        plant,
        stiffness: StiffnessLaw::Coupled {
            source: 5,
            origin: 0.0,
            offset: 0.0,
        },
    };
    let err = PathPlan::build(&bad, DT).unwrap_err();
    println!("{err}");
    assert!(matches!(axis_of(&err), ("x", PlanError::InvalidMachine(_))));

    let mut bad = m2.clone();
    bad.axes[0].plant = AxisPlant::Flexible {
        plant,
        stiffness: StiffnessLaw::Coupled {
            source: 1,
            origin: 0.0,
            offset: -2e5,
        },
    };
    let err = PathPlan::build(&bad, DT).unwrap_err();
    println!("{err}");
    assert!(matches!(
        axis_of(&err),
        ("x", PlanError::InvalidPlant { .. })
    ));

    let mut bad = m2.clone();
    bad.axes[1].mode = MoveMode::Load;
    let err = PathPlan::build(&bad, DT).unwrap_err();
    println!("{err}");
    assert_eq!(axis_of(&err).0, "y");

    let mut bad = m2.clone();
    bad.axes[1].limits.a_max = 0.0;
    assert_eq!(axis_of(&PathPlan::build(&bad, DT).unwrap_err()).0, "y");

    let mut bad = m2.clone();
    bad.path.start.pop();
    let err = PathPlan::build(&bad, DT).unwrap_err();
    println!("{err}");
    assert!(matches!(err, PlanError::InvalidMachine(_)));

    let mut bad = m2.clone();
    bad.axes[1].name = "x".into();
    assert!(matches!(
        PathPlan::build(&bad, DT),
        Err(PlanError::InvalidMachine(_))
    ));
    assert!(matches!(
        PathPlan::build(&m2, 0.0),
        Err(PlanError::InvalidLimit { field: "dt", .. })
    ));
}

/// A zero-length path is one rest sample per axis.
#[test]
fn zero_length_path_is_one_rest_sample_per_axis() {
    let machine = MachineParams {
        axes: vec![
            flexible(
                "x",
                PlantParams::default(),
                StiffnessLaw::OwnLoad,
                MoveMode::Load,
            ),
            rigid("y", 120.0),
        ],
        path: path(ProfileKind::Smooth, &[0.2, 0.3], &[0.2, 0.3], 500.0),
    };
    let plan = PathPlan::build(&machine, DT).unwrap();
    assert_eq!((plan.len(), plan.axis_count(), plan.t_end), (1, 2, 0.0));
    assert_eq!(plan.direction, vec![0.0, 0.0]);
    assert_eq!(plan.at(0, 0), RefSample::rest(0.2));
    assert_eq!(plan.at(1, 7), RefSample::rest(0.3));
}
