//! The stability analysis against independent references: a direct simulation of the sampled
//! loop built from the real law and estimator code, the free response of the closed-loop
//! matrix, and properties of the latency search.

use flexaxis_controller::margin::{
    closed_loop_matrix, latency_limit, scenarios, spectral_radius, MarginQuery, Scenario,
    LATENCY_GRID_STEP_S, LATENCY_TOLERANCE_S,
};
use flexaxis_controller::{Law, Measurement, Reference, VelocityEstimator};
use ipc_types::{ControllerParams, LawKind, PlantParams, SensorModel, SensorParams};
use nalgebra::DVector;
use std::collections::VecDeque;

fn query(law: LawKind, model: SensorModel) -> MarginQuery {
    MarginQuery {
        plant: PlantParams::default(),
        controller: ControllerParams::default(),
        sensors: SensorParams {
            model,
            ..SensorParams::default()
        },
        law,
    }
}

fn nominal_scenario() -> Vec<Scenario> {
    vec![Scenario {
        name: "nominal x0=0".into(),
        plant: PlantParams::default(),
        x0: 0.0,
    }]
}

/// Plant state [x1, v1, x2, v2] at t_0..t_steps of the loop of `q` run sample by sample with
/// the crate's `Law` and `VelocityEstimator`, the linearised plant (k = k(x0)) integrated by
/// RK4, u_k applied over [t_k + L, t_(k+1) + L).
fn simulate(q: &MarginQuery, x0: f64, latency: f64, p0: [f64; 4], steps: usize) -> Vec<[f64; 4]> {
    let ts = q.controller.period();
    let periods = latency / ts;
    let d = periods.floor() as usize;
    let f = periods - d as f64;
    let (m1, m2, c, k) = (q.plant.m1, q.plant.m2, q.plant.c, q.plant.stiffness(x0));
    let deriv = |p: [f64; 4], u: f64| {
        let spring = k * (p[2] - p[0]) + c * (p[3] - p[1]);
        [p[1], (spring + u) / m1, p[3], -spring / m2]
    };
    let rk4 = |p: [f64; 4], u: f64, h: f64| {
        let add = |a: [f64; 4], b: [f64; 4], s: f64| std::array::from_fn(|i| a[i] + s * b[i]);
        let k1 = deriv(p, u);
        let k2 = deriv(add(p, k1, h / 2.0), u);
        let k3 = deriv(add(p, k2, h / 2.0), u);
        let k4 = deriv(add(p, k3, h), u);
        std::array::from_fn(|i| p[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]))
    };
    let mut law = Law::new(q.law, &q.controller);
    let mut vel = VelocityEstimator::new(q.sensors.model, q.sensors.velocity_cutoff_hz, ts);
    vel.reset(p0[0]);
    let delay = match (q.sensors.model, q.law) {
        (SensorModel::Realistic, LawKind::Accfb) => q.sensors.accel_delay_samples as usize,
        _ => 0,
    };
    let mut acc: VecDeque<f64> = std::iter::repeat_n(0.0, delay).collect();
    let mut us: Vec<f64> = Vec::new();
    let u_at = |us: &Vec<f64>, j: isize| if j < 0 { 0.0 } else { us[j as usize] };
    let mut p = p0;
    let mut out = vec![p];
    for kk in 0..steps {
        let a2 = (k * (p[0] - p[2]) + c * (p[1] - p[3])) / m2;
        let a2_mes = if delay == 0 {
            a2
        } else {
            acc.push_back(a2);
            acc.pop_front().unwrap()
        };
        let m = Measurement {
            x1: p[0],
            v1: vel.update(p[0], p[1], true),
            a2: a2_mes,
        };
        us.push(law.step(&Reference::default(), &m));
        let kk = kk as isize;
        for (u, h) in [
            (u_at(&us, kk - d as isize - 1), f * ts),
            (u_at(&us, kk - d as isize), (1.0 - f) * ts),
        ] {
            let n = 40;
            for _ in 0..n {
                p = rk4(p, u, h / n as f64);
            }
        }
        out.push(p);
    }
    out
}

#[test]
fn matrix_model_matches_a_simulation_of_the_real_laws() {
    let mut cases = vec![
        (query(LawKind::Accfb, SensorModel::Ideal), 0.0, 0.0),
        (query(LawKind::Accfb, SensorModel::Ideal), 0.3, 0.6e-3),
        (query(LawKind::Accfb, SensorModel::Realistic), 0.0, 1.3e-3),
        (query(LawKind::Industrial, SensorModel::Ideal), 0.9, 2.7e-3),
        (
            query(LawKind::Industrial, SensorModel::Realistic),
            0.5,
            0.25e-3,
        ),
    ];
    let mut two_late = query(LawKind::Accfb, SensorModel::Realistic);
    two_late.sensors.accel_delay_samples = 2;
    two_late.plant = PlantParams::default().scaled(0.75, 1.25, 0.85);
    cases.push((two_late, 0.7, 0.4e-3));
    let mut integral = query(LawKind::Industrial, SensorModel::Realistic);
    integral.controller.ki = 2e6;
    integral.plant = PlantParams::default().scaled(1.25, 0.75, 1.15);
    cases.push((integral, 0.2, 1.0e-3));

    // x1(0) = 0 so that the estimator's reset(x1(0)) is the zero initial state of the matrix.
    let p0 = [0.0, 0.01, 1e-3, -0.02];
    let steps = 1500;
    for (q, x0, lat) in cases {
        let sim = simulate(&q, x0, lat, p0, steps);
        let m = closed_loop_matrix(&q, x0, lat);
        let mut z = DVector::zeros(m.nrows());
        for i in 0..4 {
            z[i] = p0[i];
        }
        let mut worst: f64 = 0.0;
        for s in &sim {
            for i in 0..4 {
                let scale = if i % 2 == 0 { 1e-3 } else { 0.02 };
                worst = worst.max((z[i] - s[i]).abs() / scale);
            }
            z = &m * z;
        }
        assert!(
            worst < 1e-8,
            "{:?} {:?} x0 {x0} L {lat}: relative gap {worst:e}",
            q.law,
            q.sensors.model
        );
    }
}

#[test]
fn accfb_on_the_nominal_plant_is_stable_without_latency() {
    for x0 in [0.0, 0.5, 1.0] {
        let rho = spectral_radius(&query(LawKind::Accfb, SensorModel::Ideal), x0, 0.0);
        assert!(rho < 1.0, "x0 {x0}: rho {rho}");
        // Its slowest mode is the load's own: exp(-zeta w Ts) with the plant's damping, since
        // the acceleration feedback decouples the motor from the load and nothing damps it.
        let p = PlantParams::default();
        let w = (p.stiffness(x0) / p.m2).sqrt();
        let zeta = p.c / (2.0 * (p.stiffness(x0) * p.m2).sqrt());
        let expected = (-zeta * w * 1e-3).exp();
        assert!(
            (rho - expected).abs() < 2e-5,
            "x0 {x0}: {rho} vs {expected}"
        );
    }
}

#[test]
fn without_position_feedback_the_rigid_mode_stays_at_one() {
    for model in [SensorModel::Ideal, SensorModel::Realistic] {
        let mut q = query(LawKind::Accfb, model);
        q.controller.k2 = 0.0;
        let m = closed_loop_matrix(&q, 0.4, 0.3e-3);
        let nearest = m
            .complex_eigenvalues()
            .iter()
            .map(|z| (z - nalgebra::Complex::new(1.0, 0.0)).norm())
            .fold(f64::INFINITY, f64::min);
        assert!(
            nearest < 1e-9,
            "{model:?}: nearest eigenvalue to 1 at {nearest:e}"
        );
    }
}

#[test]
fn rho_is_continuous_across_whole_periods() {
    for law in [LawKind::Accfb, LawKind::Industrial] {
        let q = query(law, SensorModel::Realistic);
        for d in 1..=4 {
            let l = d as f64 * 1e-3;
            let below = spectral_radius(&q, 0.0, l - 1e-9);
            let above = spectral_radius(&q, 0.0, l + 1e-9);
            assert!(
                (below - above).abs() < 1e-7,
                "{law:?} at {l}: {below} vs {above}"
            );
        }
    }
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(64))]
    #[test]
    fn rho_changes_little_for_a_small_latency_change(lat in 0.0..6e-3f64, x0 in 0.0..1.0f64,
                                                     industrial in proptest::bool::ANY) {
        let law = if industrial { LawKind::Industrial } else { LawKind::Accfb };
        let q = query(law, SensorModel::Ideal);
        let a = spectral_radius(&q, x0, lat);
        let b = spectral_radius(&q, x0, lat + 1e-7);
        proptest::prop_assert!((a - b).abs() < 1e-4, "{} vs {}", a, b);
    }
}

/// ln ||M^n z|| / n over the second half of `n` steps from a pseudo-random state.
fn empirical_log_rate(q: &MarginQuery, lat: f64, n: usize) -> (f64, f64) {
    let m = closed_loop_matrix(q, 0.0, lat);
    let mut seed: u64 = 0x9E37_79B9_7F4A_7C15;
    let mut z = DVector::from_fn(m.nrows(), |_, _| {
        seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
        (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    });
    let n0 = z.norm();
    let mut mid = 0.0;
    for i in 0..n {
        z = &m * z;
        if i + 1 == n / 2 {
            mid = z.norm();
        }
    }
    let end = z.norm();
    (end / n0, (end.ln() - mid.ln()) / (n - n / 2) as f64)
}

#[test]
fn free_response_decays_below_and_grows_above_the_limit() {
    for law in [LawKind::Accfb, LawKind::Industrial] {
        let q = query(law, SensorModel::Ideal);
        let lim = latency_limit(&q, &nominal_scenario(), 0.03);
        let l = lim.latency_limit_s.expect("stable at 0");
        assert!(!lim.beyond_range, "{law:?}");
        for (factor, stable) in [(0.9, true), (1.1, false)] {
            let rho = spectral_radius(&q, 0.0, factor * l);
            assert_eq!(rho < 1.0, stable, "{law:?} at {factor} x limit: rho {rho}");
            let n = ((25.0 / rho.ln().abs()).ceil() as usize).clamp(1000, 400_000);
            let (ratio, rate) = empirical_log_rate(&q, factor * l, n);
            if stable {
                assert!(
                    ratio < 1e-3,
                    "{law:?} {factor}: norm ratio {ratio:e} after {n}"
                );
            } else {
                assert!(
                    ratio > 1e3,
                    "{law:?} {factor}: norm ratio {ratio:e} after {n}"
                );
            }
            let expected = rho.ln();
            assert!(
                (rate - expected).abs() < 0.1 * expected.abs(),
                "{law:?} {factor}: rate {rate:e} vs ln rho {expected:e}"
            );
        }
    }
}

#[test]
fn worst_rho_increases_through_the_limit() {
    for law in [LawKind::Accfb, LawKind::Industrial] {
        let q = query(law, SensorModel::Ideal);
        let l = latency_limit(&q, &nominal_scenario(), 0.03)
            .latency_limit_s
            .unwrap();
        let rhos: Vec<f64> = (0..=20)
            .map(|i| spectral_radius(&q, 0.0, l * (0.97 + 0.003 * i as f64)))
            .collect();
        assert!(rhos.windows(2).all(|w| w[1] > w[0]), "{law:?}: {rhos:?}");
        assert!(rhos[0] < 1.0 && rhos[20] > 1.0);
    }
}

#[test]
fn limit_is_bracketed_to_the_tolerance() {
    let q = query(LawKind::Accfb, SensorModel::Realistic);
    let sc = nominal_scenario();
    let m = latency_limit(&q, &sc, 0.01);
    let l = m.latency_limit_s.unwrap();
    assert!(spectral_radius(&q, 0.0, l) < 1.0);
    assert!(spectral_radius(&q, 0.0, l + LATENCY_TOLERANCE_S) >= 1.0);
    // The table stops at the first unstable grid point, just past the limit.
    let (last, rho_last) = *m.table.last().unwrap();
    let (prev, rho_prev) = m.table[m.table.len() - 2];
    assert!(rho_last >= 1.0 && rho_prev < 1.0);
    assert!(prev <= l && l < last && last - prev < LATENCY_GRID_STEP_S * 1.0001);
    assert!(m.table.iter().all(|&(_, r)| r.is_finite()));
    assert_eq!(m.worst_scenario, "nominal x0=0");
}

#[test]
fn unstable_at_zero_gives_no_limit_and_the_range_end_is_flagged() {
    let mut q = query(LawKind::Accfb, SensorModel::Ideal);
    q.controller.k2 = -1e5;
    let m = latency_limit(&q, &nominal_scenario(), 0.005);
    assert_eq!(m.latency_limit_s, None);
    assert_eq!(m.table.len(), 1);
    assert!(m.table[0].1 > 1.0);

    let q = query(LawKind::Industrial, SensorModel::Ideal);
    let m = latency_limit(&q, &nominal_scenario(), 1e-3);
    assert!(m.beyond_range);
    assert!((m.latency_limit_s.unwrap() - 1e-3).abs() < 1e-12);
    assert_eq!(m.table.len(), 41);
}

#[test]
fn scenarios_span_the_stroke_and_the_model_errors() {
    let p = PlantParams::default();
    let sc = scenarios(&p, 10);
    assert_eq!(sc.len(), 270);
    assert_eq!(sc.first().unwrap().x0, p.stroke_min);
    assert!((sc.last().unwrap().x0 - p.stroke_max).abs() < 1e-12);
    let mut names: Vec<&str> = sc.iter().map(|s| s.name.as_str()).collect();
    names.sort();
    names.dedup();
    assert_eq!(names.len(), 270);
    assert!(sc.iter().any(|s| s.plant == p));
    for s in &sc {
        for (v, nominal) in [(s.plant.m1, p.m1), (s.plant.m2, p.m2)] {
            assert!([0.75, 1.0, 1.25]
                .iter()
                .any(|f| (v - f * nominal).abs() < 1e-9));
        }
        let fk = s.plant.k0 / p.k0;
        assert!([0.85, 1.0, 1.15].iter().any(|f| (fk - f).abs() < 1e-12));
        assert!((s.plant.stiffness_slope / p.stiffness_slope - fk).abs() < 1e-12);
        assert_eq!(s.plant.c, p.c);
    }
    assert_eq!(scenarios(&p, 1).len(), 27);
}

/// The physics the analysis must reproduce: the acceleration feedback, whose stiff 20 Hz PD and
/// cancellation of the spring force both rely on fresh samples, tolerates less latency than the
/// softer industrial loop; realistic sensors (filtered velocity, late accelerometer) take some
/// of the budget.
#[test]
fn acceleration_feedback_tolerates_less_latency_than_the_industrial_loop() {
    let sc = scenarios(&PlantParams::default(), 2);
    let limit = |law, model| {
        latency_limit(&query(law, model), &sc, 0.02)
            .latency_limit_s
            .unwrap()
    };
    let accfb = limit(LawKind::Accfb, SensorModel::Ideal);
    let accfb_real = limit(LawKind::Accfb, SensorModel::Realistic);
    let industrial = limit(LawKind::Industrial, SensorModel::Ideal);
    assert!(
        accfb > 1e-3,
        "one sample of latency must be affordable: {accfb}"
    );
    assert!(accfb_real < accfb, "{accfb_real} vs {accfb}");
    assert!(2.0 * accfb < industrial, "{accfb} vs {industrial}");
}

#[test]
fn margin_report_serialises() {
    let q = query(LawKind::Accfb, SensorModel::Ideal);
    let m = latency_limit(&q, &nominal_scenario(), 1e-4);
    let v: serde_json::Value = serde_json::to_value(&m).unwrap();
    assert_eq!(v["law"], "accfb");
    assert!(v["latency_limit_s"].is_number());
    assert_eq!(v["beyond_range"], true);
    assert_eq!(v["table"][0][0], 0.0);
    assert!(serde_json::to_string(&q)
        .unwrap()
        .contains("\"law\":\"accfb\""));
}
