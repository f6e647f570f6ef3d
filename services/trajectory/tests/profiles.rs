//! The S-curve and smooth profiles against closed forms and properties: default durations,
//! the four limit cases, limits, continuity, monotonicity, derivative consistency, exact ends,
//! the moving average, and time optimality against an exhaustive search on an integer grid.

use flexaxis_trajectory::scurve::KNOT_TOL;
use flexaxis_trajectory::{Kinematics, Limits, PlanError, Scurve, Smooth};
use proptest::prelude::*;
use std::collections::HashSet;

fn limits(v_max: f64, a_max: f64, j_max: f64) -> Limits {
    Limits {
        v_max,
        a_max,
        j_max,
    }
}

#[test]
fn default_moves_have_their_closed_form_durations() {
    // a_max reached, v_max not: v_p^2/a + v_p a/j = D, T = 2 (v_p / a + a / j).
    for (j, expected) in [(500.0, 0.956717), (50.0, 1.032050)] {
        let s = Scurve::plan(0.0, 0.9, limits(2.0, 4.0, j)).unwrap();
        let (a, d) = (4.0, 0.9);
        let vp = 0.5 * a * ((a * a / (j * j) + 4.0 * d / a).sqrt() - a / j);
        let t = 2.0 * (vp / a + a / j);
        println!(
            "J = {j}: duration {:.9} s, peak speed {:.6} m/s",
            s.duration(),
            s.peak_speed()
        );
        assert!((s.duration() - t).abs() < 1e-12, "{} vs {t}", s.duration());
        assert!((s.duration() - expected).abs() < 1e-6);
        assert!((s.peak_speed() - vp).abs() < 1e-12);
        let d = s.segment_durations();
        assert_eq!(d[3], 0.0, "no cruise");
        assert!((d[0] - a / j).abs() < 1e-15);
    }
}

#[test]
fn four_limit_cases_have_their_segment_times() {
    // (v, a, j, D) -> (tj, ta, tv), hand-computed with J = 1.
    let cases = [
        ((6.0, 2.0, 1.0, 36.0), (2.0, 1.0, 1.0)), // both limits reached
        ((10.0, 10.0, 1.0, 16.0), (2.0, 0.0, 0.0)), // neither: D = 2 j tj^3
        ((4.0, 10.0, 1.0, 24.0), (2.0, 0.0, 2.0)), // v_max only: v = j tj^2
        ((10.0, 1.0, 1.0, 12.0), (1.0, 2.0, 0.0)), // a_max only
    ];
    for ((v, a, j, d), (tj, ta, tv)) in cases {
        let s = Scurve::plan(0.0, d, limits(v, a, j)).unwrap();
        let got = s.segment_durations();
        let want = [tj, ta, tj, tv, tj, ta, tj];
        for (g, w) in got.iter().zip(want) {
            assert!(
                (g - w).abs() < 1e-12,
                "{v} {a} {j} {d}: {got:?} vs {want:?}"
            );
        }
    }
}

#[test]
fn zero_and_reversed_moves() {
    let l = limits(2.0, 4.0, 500.0);
    let z = Scurve::plan(0.3, 0.3, l).unwrap();
    assert_eq!(z.duration(), 0.0);
    assert_eq!(z.sample(0.0), Kinematics::rest(0.3));
    assert_eq!(z.sample(1.0), Kinematics::rest(0.3));
    let zs = Smooth::plan(0.3, 0.3, l, 0.02).unwrap();
    assert_eq!(
        (zs.duration(), zs.sample(0.01)),
        (0.0, Kinematics::rest(0.3))
    );

    let fwd = Scurve::plan(0.1, 0.8, l).unwrap();
    let back = Scurve::plan(0.8, 0.1, l).unwrap();
    assert_eq!(fwd.duration(), back.duration());
    for i in 0..=1000 {
        let t = fwd.duration() * i as f64 / 1000.0;
        let (f, b) = (fwd.sample(t), back.sample(t));
        assert!((f.p - 0.1 + b.p - 0.8).abs() < 1e-15, "mirror at {t}");
        assert_eq!((f.v, f.a, f.j), (-b.v, -b.a, -b.j));
    }
}

#[test]
fn knot_convention_and_rest_outside_the_move() {
    let s = Scurve::plan(0.0, 0.9, limits(2.0, 4.0, 500.0)).unwrap();
    let k = s.knots();
    assert_eq!(s.sample(-1.0), Kinematics::rest(0.0));
    assert_eq!(s.sample(-2e-9), Kinematics::rest(0.0));
    assert_eq!(
        s.sample(-0.5e-9).j,
        500.0,
        "within 1 ns of knot 0: its new jerk"
    );
    assert_eq!(s.sample(0.0).j, 500.0);
    assert_eq!(
        s.sample(k[1] - 0.5e-9).j,
        0.0,
        "within 1 ns before knot 1: the new jerk"
    );
    assert_eq!(s.sample(k[1] - 2e-9).j, 500.0);
    assert_eq!(s.sample(k[2]).j, -500.0);
    assert_eq!(s.sample(k[1] - 0.5e-9), s.sample(k[1]));
    assert_eq!(s.sample(s.duration() - 0.5e-9), Kinematics::rest(0.9));
    assert_eq!(s.sample(s.duration()), Kinematics::rest(0.9));
    assert_eq!(s.sample(s.duration() + 10.0), Kinematics::rest(0.9));
    assert_eq!(s.sample(s.duration() - 2e-9).j, 500.0);
    assert_eq!(s.sample(f64::NAN), Kinematics::rest(0.0));
}

#[test]
fn invalid_limits_name_field_value_and_limit() {
    let e = Scurve::plan(0.0, 1.0, limits(2.0, 4.0, 0.0)).unwrap_err();
    assert_eq!(
        e,
        PlanError::InvalidLimit {
            field: "j_max",
            value: 0.0,
            limit: "finite and > 0"
        }
    );
    assert_eq!(e.to_string(), "invalid j_max = 0: must be finite and > 0");
    let e = Scurve::plan(0.0, 1.0, limits(f64::NAN, 4.0, 1.0)).unwrap_err();
    assert!(matches!(e, PlanError::InvalidLimit { field: "v_max", .. }));
    let e = Scurve::plan(0.0, 1.0, limits(1.0, -4.0, 1.0)).unwrap_err();
    assert!(matches!(e, PlanError::InvalidLimit { field: "a_max", value, .. } if value == -4.0));
    let e = Scurve::plan(f64::INFINITY, 1.0, limits(1.0, 1.0, 1.0)).unwrap_err();
    assert!(matches!(e, PlanError::NonFinite { field: "start", .. }));
    let e = Scurve::plan(0.0, f64::NAN, limits(1.0, 1.0, 1.0)).unwrap_err();
    assert!(matches!(
        e,
        PlanError::NonFinite {
            field: "target",
            ..
        }
    ));
    let s = Scurve::plan(0.0, 1.0, limits(1.0, 1.0, 1.0)).unwrap();
    assert!(Smooth::new(s, 0.0).is_err() && Smooth::new(s, f64::NAN).is_err());
}

#[test]
fn smooth_position_is_the_moving_average_of_the_scurve() {
    let s = Scurve::plan(0.2, 0.9, limits(2.0, 4.0, 500.0)).unwrap();
    let tm = 0.02;
    let sm = Smooth::new(s, tm).unwrap();
    assert!((sm.duration() - s.duration() - tm).abs() < 1e-15);
    // Composite Simpson over the window, split at the S-curve's knots (cubic pieces: exact up
    // to rounding).
    let average = |t: f64| {
        let (a, b) = (t - tm, t);
        let mut cuts: Vec<f64> = s
            .knots()
            .iter()
            .copied()
            .filter(|&k| k > a && k < b)
            .collect();
        cuts.insert(0, a);
        cuts.push(b);
        let mut sum = 0.0;
        for w in cuts.windows(2) {
            let (l, r) = (w[0], w[1]);
            let m = 0.5 * (l + r);
            // Interior samples only: the knot convention picks the right-hand piece at a knot.
            let e = 1e-7 * (r - l);
            let f = |x: f64| s.sample(x.clamp(l + e, r - e)).p;
            sum += (r - l) / 6.0 * (f(l) + 4.0 * f(m) + f(r));
        }
        sum / tm
    };
    for i in 0..=500 {
        let t = sm.duration() * i as f64 / 500.0 + 1e-4;
        let got = sm.sample(t).p;
        assert!(
            (got - average(t)).abs() < 1e-9,
            "t = {t}: {got} vs {}",
            average(t)
        );
    }
}

/// Time grid covering the profile densely, plus points just around each knot.
fn dense_times(duration: f64, knots: &[f64], n: usize) -> Vec<f64> {
    let mut ts: Vec<f64> = (0..=n)
        .map(|i| -0.01 * duration + 1.02 * duration * i as f64 / n as f64)
        .collect();
    for &k in knots {
        ts.extend([k - 1e-7, k, k + 1e-7]);
    }
    ts.sort_by(f64::total_cmp);
    ts
}

struct Bounds {
    v: f64,
    a: f64,
    j: f64,
    snap: f64,
}

/// Properties shared by both profiles.
fn check_profile(
    sample: impl Fn(f64) -> Kinematics,
    duration: f64,
    knots: &[f64],
    (start, target): (f64, f64),
    b: &Bounds,
    jerk_continuous: bool,
    mono_tol: f64,
) -> Result<(), TestCaseError> {
    let s = if target >= start { 1.0 } else { -1.0 };
    let tol = 1e-9;
    // Exact ends, at rest.
    let end = sample(duration);
    prop_assert!((end.p - target).abs() < 1e-12 && end.v == 0.0 && end.a == 0.0);
    prop_assert_eq!(sample(duration + 1.0), Kinematics::rest(target));
    let first = sample(0.0);
    prop_assert!((first.p - start).abs() < 1e-12 && first.v == 0.0 && first.a == 0.0);
    prop_assert_eq!(sample(-1.0), Kinematics::rest(start));

    let ts = dense_times(duration, knots, 3000);
    let mut prev = sample(ts[0]).p;
    // A sample within KNOT_TOL of a knot counts as at it (NOTES.md), so it may run on the
    // previous segment for up to KNOT_TOL past the knot: each bound holds up to the next
    // derivative's bound times KNOT_TOL (a 1 ns overrun at J = 1895 m/s^3 is 1.9e-6 m/s^2).
    let slack = |next: f64| {
        if next.is_finite() {
            next * KNOT_TOL
        } else {
            0.0
        }
    };
    for &t in &ts {
        let k = sample(t);
        prop_assert!(
            k.v.abs() <= b.v * (1.0 + tol) + slack(b.a),
            "v {} at {t}",
            k.v
        );
        prop_assert!(
            k.a.abs() <= b.a * (1.0 + tol) + slack(b.j),
            "a {} at {t}",
            k.a
        );
        prop_assert!(
            k.j.abs() <= b.j * (1.0 + tol) + slack(b.snap),
            "j {} at {t}",
            k.j
        );
        prop_assert!(
            k.snap.abs() <= b.snap * (1.0 + tol),
            "snap {} at {t}",
            k.snap
        );
        prop_assert!(s * k.v >= -1e-12, "speed against the move {} at {t}", k.v);
        prop_assert!(s * (k.p - prev) >= -mono_tol, "position backs up at {t}");
        prev = k.p;
    }
    // Continuity across every knot: over 2 delta the change is bounded by the next derivative.
    let d = 1e-7;
    for &kt in knots {
        let (l, r) = (sample(kt - d), sample(kt + d));
        let slack = 1e-10;
        prop_assert!(
            (r.p - l.p).abs() <= 2.0 * d * b.v + slack,
            "p jumps at {kt}"
        );
        prop_assert!(
            (r.v - l.v).abs() <= 2.0 * d * b.a + slack,
            "v jumps at {kt}"
        );
        prop_assert!(
            (r.a - l.a).abs() <= 2.0 * d * b.j + slack,
            "a jumps at {kt}"
        );
        if jerk_continuous {
            prop_assert!(
                (r.j - l.j).abs() <= 2.0 * d * b.snap + slack,
                "j jumps at {kt}"
            );
        }
    }
    // Derivatives consistent with the position: pieces are polynomials of degree <= 4, so
    // central differences are exact up to the next odd term (h^2/6 times the third derivative).
    let h = 1e-4;
    for i in 1..200 {
        let t = duration * i as f64 / 200.0;
        if knots.iter().any(|&k| (k - t).abs() <= h + 2.0 * KNOT_TOL) {
            continue;
        }
        let (l, c, r) = (sample(t - h), sample(t), sample(t + h));
        let v_fd = (r.p - l.p) / (2.0 * h) - c.j * h * h / 6.0;
        let a_fd = (r.v - l.v) / (2.0 * h) - c.snap * h * h / 6.0;
        let j_fd = (r.a - l.a) / (2.0 * h);
        let scale = 1e-9 + 1e-7 * (1.0 + duration);
        prop_assert!(
            (v_fd - c.v).abs() <= scale * b.v.max(1.0),
            "v' at {t}: {v_fd} vs {}",
            c.v
        );
        prop_assert!(
            (a_fd - c.a).abs() <= scale * b.a.max(1.0),
            "a' at {t}: {a_fd} vs {}",
            c.a
        );
        prop_assert!(
            (j_fd - c.j).abs() <= scale * b.j.max(1.0),
            "j' at {t}: {j_fd} vs {}",
            c.j
        );
    }
    Ok(())
}

fn move_strategy() -> impl Strategy<Value = (f64, f64, Limits)> {
    (
        -0.5f64..0.5,
        -4.0f64..0.0,
        any::<bool>(),
        0.05f64..3.0,
        0.1f64..10.0,
        1.0f64..2000.0,
    )
        .prop_map(|(start, log_d, neg, v, a, j)| {
            let d = 10f64.powf(log_d) * if neg { -1.0 } else { 1.0 };
            (start, start + d, limits(v, a, j))
        })
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 128,
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    #[test]
    fn scurve_properties((start, target, l) in move_strategy()) {
        let s = Scurve::plan(start, target, l).unwrap();
        let b = Bounds { v: l.v_max, a: l.a_max, j: l.j_max, snap: 0.0 };
        check_profile(|t| s.sample(t), s.duration(), &s.knots(), (start, target), &b, false, 1e-12)?;
        // Jerk piecewise constant in {-J, 0, J} inside segments.
        for i in 0..7 {
            let (k0, k1) = (s.knots()[i], s.knots()[i + 1]);
            if k1 - k0 > 4e-9 {
                let j = s.sample(0.5 * (k0 + k1)).j;
                prop_assert!(j == 0.0 || j.abs() == l.j_max);
                prop_assert_eq!(s.sample(k0 + 2e-9).j, j);
                prop_assert_eq!(s.sample(k1 - 2e-9).j, j);
            }
        }
    }

    #[test]
    fn smooth_properties((start, target, l) in move_strategy(), tm in 0.005f64..0.05) {
        let sm = Smooth::plan(start, target, l, tm).unwrap();
        let b = Bounds { v: l.v_max, a: l.a_max, j: l.j_max, snap: 2.0 * l.j_max / tm };
        check_profile(|t| sm.sample(t), sm.duration(), &sm.knots(), (start, target), &b, true, 1e-10)?;
    }
}

/// The case proptest found (CI, 2026-12-15): a 0.3 mm move whose acceleration just reaches
/// a_max at a high jerk; a sample within KNOT_TOL past the knot overruns a_max by J * 1 ns.
#[test]
fn a_sample_just_past_a_knot_stays_within_the_knot_slack() {
    let l = Limits {
        v_max: 0.05,
        a_max: 6.353168744221102,
        j_max: 1894.6774264185344,
    };
    let (start, target) = (0.0, 0.00030277491611226424);
    let s = Scurve::plan(start, target, l).unwrap();
    let b = Bounds {
        v: l.v_max,
        a: l.a_max,
        j: l.j_max,
        snap: 0.0,
    };
    check_profile(
        |t| s.sample(t),
        s.duration(),
        &s.knots(),
        (start, target),
        &b,
        false,
        1e-12,
    )
    .unwrap();
    // The overrun is the knot convention's, not the plan's: at most J * KNOT_TOL.
    let peak = (0..=20_000)
        .map(|i| s.sample(s.duration() * i as f64 / 20_000.0).a.abs())
        .chain(
            s.knots()
                .iter()
                .map(|&k| s.sample(k + 0.999 * KNOT_TOL).a.abs()),
        )
        .fold(0.0, f64::max);
    assert!(peak <= l.a_max + l.j_max * KNOT_TOL, "{peak}");
}

/// Shortest rest-to-rest move to `d` with jerk in {-1, 0, 1} held over unit steps, |a| <= a,
/// |v| <= v, found by breadth-first search over every such jerk sequence (states deduplicated).
/// State in integers: (6 p, 2 v, a) is integral on this grid. Speed is checked at step ends
/// only, which is exact: within a step a is integral at both ends and moves by at most 1, so v
/// has no interior extremum.
fn grid_minimum_steps(d: i64, v: i64, a: i64, max_steps: usize) -> Option<usize> {
    let goal = (6 * d, 0i64, 0i64);
    let mut layer: HashSet<(i64, i64, i64)> = HashSet::from([(0, 0, 0)]);
    for n in 1..=max_steps {
        let mut next = HashSet::with_capacity(layer.len() * 3);
        for &(p6, v2, acc) in &layer {
            for j in -1..=1 {
                let a1 = acc + j;
                let v21 = v2 + 2 * acc + j;
                let p61 = p6 + 3 * v2 + 3 * acc + j;
                if a1.abs() <= a && v21.abs() <= 2 * v {
                    next.insert((p61, v21, a1));
                }
            }
        }
        if next.contains(&goal) {
            return Some(n);
        }
        layer = next;
    }
    None
}

#[test]
fn duration_is_minimal_against_exhaustive_grid_search() {
    // Cases whose optimal switching times are integers: the planner's duration must equal the
    // grid optimum (no bang-bang-zero sequence on the grid is shorter). Others: the planner must
    // never be slower than the best grid sequence.
    let exact = [
        (36, 6, 2, 11),
        (16, 10, 10, 8),
        (24, 4, 10, 10),
        (12, 10, 1, 8),
    ];
    for (d, v, a, t) in exact {
        let s = Scurve::plan(0.0, d as f64, limits(v as f64, a as f64, 1.0)).unwrap();
        assert!(
            (s.duration() - t as f64).abs() < 1e-9,
            "{d} {v} {a}: {}",
            s.duration()
        );
        assert_eq!(
            grid_minimum_steps(d, v, a, t + 1),
            Some(t),
            "grid optimum for {d} {v} {a}"
        );
    }
    for d in [1, 3, 5, 7, 10, 13, 17, 22, 30] {
        for (v, a) in [(3, 2), (2, 1), (5, 3)] {
            let s = Scurve::plan(0.0, d as f64, limits(v as f64, a as f64, 1.0)).unwrap();
            let n = grid_minimum_steps(d, v, a, 40).expect("grid search finds a move");
            assert!(
                s.duration() <= n as f64 + 1e-9,
                "{d} {v} {a}: {} > {n}",
                s.duration()
            );
        }
    }
}
