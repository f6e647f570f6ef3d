//! Sampled closed-loop stability of each law against the loop's latency: the number that
//! becomes the runtime's jitter budget.
//!
//! Owns the linear discrete-time model of plant + sensors + law about rest, its spectral radius,
//! and the search for the largest latency every scenario survives. It must not simulate the
//! nonlinear plant or time anything: it is analysis, run before the loop starts.
//!
//! # Model
//! Linearised about rest at load position x0, the plant of Eq. 1-2 has the constant stiffness
//! k = k(x0) (the term dk/dx2 (x2 - x1) vanishes at rest), state p = [x1, v1, x2, v2]:
//!
//! ```text
//! p' = A p + B u,  A = [[0, 1, 0, 0], [-k/m1, -c/m1, k/m1, c/m1], [0, 0, 0, 1],
//!                       [k/m2, c/m2, -k/m2, -c/m2]],  B = [0, 1/m1, 0, 0]^T
//! ```
//!
//! Latency L = d Ts + f Ts (d integer, 0 <= f < 1): u_k, computed at t_k, acts over
//! [t_k + L, t_(k+1) + L). Over [t_k, t_(k+1)) the plant sees u_(k-d-1) for f Ts, then u_(k-d):
//!
//! ```text
//! p_(k+1) = Phi p_k + Gamma1 u_(k-d-1) + Gamma0 u_(k-d)
//! Phi = e^(A Ts), Gamma0 = int_0^((1-f) Ts) e^(A s) ds B, Gamma1 = e^(A (1-f) Ts) int_0^(f Ts) e^(A s) ds B
//! ```
//!
//! (substitute sigma = t_(k+1) - tau in the convolution integral). Both come from
//! `expm([[A, B], [0, 0]] h) = [[e^(A h), int_0^h e^(A s) ds B], [0, 1]]` at h = (1-f) Ts and f Ts.
//! The state is augmented with u_(k-1) .. u_(k-d-1), with the sensors' states (realistic:
//! previous encoder sample, velocity filter output, accelerometer delay line) and with the
//! integral of the industrial loop when ki > 0. The law runs with reference 0 and the
//! controller's nominal masses while the plant may differ. The closed loop is stable iff the
//! spectral radius of the augmented matrix is below 1.

use crate::linalg;
use crate::velocity::low_pass_beta;
use ipc_types::{ControllerParams, LawKind, PlantParams, SensorModel, SensorParams};
use nalgebra::{DMatrix, DVector};
use serde::Serialize;

/// Spacing of the latency grid scanned by [`latency_limit`], s.
pub const LATENCY_GRID_STEP_S: f64 = 25e-6;
/// Width of the final bisection interval of [`latency_limit`], s.
pub const LATENCY_TOLERANCE_S: f64 = 0.1e-6;
/// Factors applied to the plant's masses m1 and m2 by [`scenarios`].
pub const MASS_FACTORS: [f64; 3] = [0.75, 1.0, 1.25];
/// Factors applied to the plant's stiffness (k0 and slope together) by [`scenarios`].
pub const STIFFNESS_FACTORS: [f64; 3] = [0.85, 1.0, 1.15];

/// One closed loop to analyse: the true plant, the controller (with its own nominal masses),
/// the sensor model and the law.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MarginQuery {
    pub plant: PlantParams,
    pub controller: ControllerParams,
    pub sensors: SensorParams,
    pub law: LawKind,
}

/// A plant (possibly with model errors) at one load position.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Scenario {
    pub name: String,
    pub plant: PlantParams,
    /// Load position of the linearisation, m.
    pub x0: f64,
}

/// Result of [`latency_limit`] for one law.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LawMargin {
    pub law: LawKind,
    /// Largest latency, s, for which every scenario is stable over all of [0, L]; `None` if some
    /// scenario is unstable already at 0.
    pub latency_limit_s: Option<f64>,
    /// True if no instability was found up to the scanned maximum: then the limit reported is
    /// that maximum and the true limit is larger.
    pub beyond_range: bool,
    /// Name of the scenario with the largest spectral radius just past the limit (at 0 if
    /// unstable there, at the maximum latency if `beyond_range`).
    pub worst_scenario: String,
    /// (latency s, worst spectral radius over the scenarios) on the grid, up to and including
    /// the first unstable point.
    pub table: Vec<(f64, f64)>,
}

/// Where each state lives in the closed-loop state vector.
struct Layout {
    /// Whole periods of latency.
    d: usize,
    /// Index of u_(k-1); u_(k-1-j) is at `u0 + j`, j = 0..=d.
    u0: usize,
    /// Industrial integral of (x1_ref - x1), m s.
    integral: Option<usize>,
    /// Realistic velocity estimator: (previous encoder sample, filter output).
    velocity: Option<(usize, usize)>,
    /// Accelerometer delay line: a2_(k-1) at `acc0`, a2_(k-j) at `acc0 + j - 1`.
    acc0: usize,
    acc_len: usize,
    n: usize,
}

impl Layout {
    /// The layout for the law of `q` with `d` whole periods of latency, after a plant state of
    /// `plant_states` entries (x1 and v1 first).
    fn new(q: &MarginQuery, d: usize, plant_states: usize) -> Self {
        let u0 = plant_states;
        let mut n = u0 + d + 1;
        let integral = (q.law == LawKind::Industrial && q.controller.ki > 0.0).then(|| {
            n += 1;
            n - 1
        });
        let realistic = q.sensors.model == SensorModel::Realistic;
        let velocity = realistic.then(|| {
            n += 2;
            (n - 2, n - 1)
        });
        let acc_len = if realistic && q.law == LawKind::Accfb {
            q.sensors.accel_delay_samples as usize
        } else {
            0
        };
        let acc0 = n;
        n += acc_len;
        Self {
            d,
            u0,
            integral,
            velocity,
            acc0,
            acc_len,
            n,
        }
    }
}

/// Continuous plant linearised at rest at load position `x0`: (A, B).
pub(crate) fn plant_matrices(plant: &PlantParams, x0: f64) -> (DMatrix<f64>, DVector<f64>) {
    let k = plant.stiffness(x0);
    let (m1, m2, c) = (plant.m1, plant.m2, plant.c);
    #[rustfmt::skip]
    let a = DMatrix::from_row_slice(4, 4, &[
        0.0, 1.0, 0.0, 0.0,
        -k / m1, -c / m1, k / m1, c / m1,
        0.0, 0.0, 0.0, 1.0,
        k / m2, c / m2, -k / m2, -c / m2,
    ]);
    let b = DVector::from_column_slice(&[0.0, 1.0 / m1, 0.0, 0.0]);
    (a, b)
}

/// (e^(A h), int_0^h e^(A s) ds B) by the augmented-matrix exponential.
pub(crate) fn zoh(a: &DMatrix<f64>, b: &DVector<f64>, h: f64) -> (DMatrix<f64>, DVector<f64>) {
    let n = a.nrows();
    if h == 0.0 {
        return (DMatrix::identity(n, n), DVector::zeros(n));
    }
    let mut m = DMatrix::zeros(n + 1, n + 1);
    m.view_mut((0, 0), (n, n)).copy_from(&(a * h));
    m.view_mut((0, n), (n, 1)).copy_from(&(b * h));
    let e = linalg::expm(&m);
    (
        e.view((0, 0), (n, n)).into_owned(),
        e.column(n).rows(0, n).into_owned(),
    )
}

/// Splits a latency into whole periods d and the fraction f in [0, 1).
pub(crate) fn split_latency(latency_s: f64, ts: f64) -> (usize, f64) {
    let periods = latency_s / ts;
    let d = periods.floor();
    let f = periods - d;
    (d as usize, f.clamp(0.0, 1.0 - f64::EPSILON))
}

/// The closed-loop matrix M of `q` linearised at `x0`, with `latency_s` between sampling and
/// actuation: `z_(k+1) = M z_k`.
///
/// # Panics
/// If `latency_s` is negative or not finite.
pub fn closed_loop_matrix(q: &MarginQuery, x0: f64, latency_s: f64) -> DMatrix<f64> {
    let (a, b) = plant_matrices(&q.plant, x0);
    let p = &q.plant;
    let k = p.stiffness(x0);
    // True load acceleration (Eq. 2) as a row over the plant state; no direct u term.
    let a2 = DVector::from_column_slice(&[k / p.m2, p.c / p.m2, -k / p.m2, -p.c / p.m2]);
    assemble(q, &a, &b, Some(&a2), latency_s)
}

/// The closed loop of a linear plant `(a, b)` whose state starts with x1, v1, under the law,
/// controller and sensors of `q` (`q.plant` is not used), with `latency_s`; `a2` is the load
/// acceleration as a row over the plant state (None: the plant has no accelerometer loop, and
/// acceleration feedback cannot be analysed on it).
///
/// # Panics
/// If `latency_s` is negative or not finite, or `q.law` is acceleration feedback without `a2`.
pub(crate) fn assemble(
    q: &MarginQuery,
    a: &DMatrix<f64>,
    b: &DVector<f64>,
    a2: Option<&DVector<f64>>,
    latency_s: f64,
) -> DMatrix<f64> {
    assert!(
        latency_s.is_finite() && latency_s >= 0.0,
        "latency {latency_s} s must be finite and >= 0"
    );
    let ps = a.nrows();
    let ts = q.controller.period();
    let (d, f) = split_latency(latency_s, ts);
    let (e1, g1) = zoh(a, b, (1.0 - f) * ts);
    let (e2, g2) = zoh(a, b, f * ts);
    let phi = &e1 * &e2;
    let gamma0 = g1;
    let gamma1 = &e1 * g2;

    let lay = Layout::new(q, d, ps);
    let n = lay.n;
    let mut a2_row = DVector::zeros(n);
    if let Some(a2) = a2 {
        a2_row.rows_mut(0, ps).copy_from(a2);
    }

    let mut x1_row = DVector::zeros(n);
    x1_row[0] = 1.0;
    let mut v_row = DVector::zeros(n);
    match lay.velocity {
        None => v_row[1] = 1.0,
        Some((xprev, y)) => {
            // y_k = (1 - beta) y_(k-1) + beta (x1_k - x1_(k-1)) / Ts  (crate::velocity).
            let beta = low_pass_beta(q.sensors.velocity_cutoff_hz, ts);
            v_row[0] = beta / ts;
            v_row[xprev] = -beta / ts;
            v_row[y] = 1.0 - beta;
        }
    }
    let c = &q.controller;
    let u_row: DVector<f64> = match q.law {
        LawKind::Accfb => {
            assert!(
                a2.is_some(),
                "acceleration feedback needs a load accelerometer"
            );
            let a2_mes = if lay.acc_len == 0 {
                a2_row.clone()
            } else {
                let mut r = DVector::zeros(n);
                r[lay.acc0 + lay.acc_len - 1] = 1.0;
                r
            };
            a2_mes * c.m2 - &v_row * c.k1 - &x1_row * c.k2
        }
        LawKind::Industrial => {
            let mut r = -&v_row * c.kd - &x1_row * c.kp;
            if let Some(i) = lay.integral {
                r[i] = c.ki;
            }
            r
        }
    };

    let mut m = DMatrix::zeros(n, n);
    m.view_mut((0, 0), (ps, ps)).copy_from(&phi);
    for i in 0..ps {
        m[(i, lay.u0 + lay.d)] += gamma1[i];
        if lay.d == 0 {
            for j in 0..n {
                m[(i, j)] += gamma0[i] * u_row[j];
            }
        } else {
            m[(i, lay.u0 + lay.d - 1)] += gamma0[i];
        }
    }
    m.row_mut(lay.u0).copy_from(&u_row.transpose());
    for j in 1..=lay.d {
        m[(lay.u0 + j, lay.u0 + j - 1)] = 1.0;
    }
    if let Some(i) = lay.integral {
        // Forward Euler, as IndustrialLoop: I_(k+1) = I_k + Ts (0 - x1_k).
        m[(i, i)] = 1.0;
        m[(i, 0)] = -ts;
    }
    if let Some((xprev, y)) = lay.velocity {
        m[(xprev, 0)] = 1.0;
        m.row_mut(y).copy_from(&v_row.transpose());
    }
    if lay.acc_len > 0 {
        m.row_mut(lay.acc0).copy_from(&a2_row.transpose());
        for j in 1..lay.acc_len {
            m[(lay.acc0 + j, lay.acc0 + j - 1)] = 1.0;
        }
    }
    m
}

/// The closed loop of a rigid axis (mass m, viscous friction c_v, state [x1, v1]:
/// m x1'' = u - c_v x1') under the industrial law of `controller`, with `latency_s`.
pub fn rigid_closed_loop_matrix(
    rigid: &ipc_types::machine::RigidParams,
    controller: &ControllerParams,
    sensors: &SensorParams,
    latency_s: f64,
) -> DMatrix<f64> {
    let (a, b) = rigid_plant_matrices(rigid);
    assemble(&rigid_query(controller, sensors), &a, &b, None, latency_s)
}

/// Continuous rigid axis [x1, v1]: (A, B) of m x1'' = u - c_v x1'.
pub(crate) fn rigid_plant_matrices(
    rigid: &ipc_types::machine::RigidParams,
) -> (DMatrix<f64>, DVector<f64>) {
    let (m, c) = (rigid.mass, rigid.viscous);
    let a = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 0.0, -c / m]);
    let b = DVector::from_column_slice(&[0.0, 1.0 / m]);
    (a, b)
}

/// The query `assemble` takes for a rigid axis's industrial loop (its plant is not used).
pub(crate) fn rigid_query(controller: &ControllerParams, sensors: &SensorParams) -> MarginQuery {
    MarginQuery {
        plant: PlantParams::default(),
        controller: *controller,
        sensors: *sensors,
        law: LawKind::Industrial,
    }
}

/// [`latency_limit`] of a rigid axis's industrial loop over its mass x {0.75, 1, 1.25}
/// ([`MASS_FACTORS`]; a rigid axis has no stiffness and no stroke dependence).
pub fn rigid_latency_limit(
    rigid: &ipc_types::machine::RigidParams,
    controller: &ControllerParams,
    sensors: &SensorParams,
    max_latency_s: f64,
) -> LawMargin {
    let worst = |latency_s: f64| {
        MASS_FACTORS
            .iter()
            .map(|&f| {
                let r = ipc_types::machine::RigidParams {
                    mass: rigid.mass * f,
                    ..*rigid
                };
                let rho = linalg::spectral_radius(&rigid_closed_loop_matrix(
                    &r, controller, sensors, latency_s,
                ));
                (rho, format!("rigid mass x{f}"))
            })
            .fold((f64::NEG_INFINITY, String::new()), |a, b| {
                if b.0 > a.0 {
                    b
                } else {
                    a
                }
            })
    };
    scan(LawKind::Industrial, max_latency_s, worst)
}

/// The angle, rad per sample in [0, pi], of the eigenvalue of largest modulus of the closed loop
/// of `q` at `x0` with `latency_s`: just past [`latency_limit`], the mode that crosses the unit
/// circle (the loop's critical frequency is angle / (2 pi Ts)).
pub fn critical_angle(q: &MarginQuery, x0: f64, latency_s: f64) -> f64 {
    linalg::eigenvalues(&closed_loop_matrix(q, x0, latency_s))
        .into_iter()
        .max_by(|a, b| a.norm().total_cmp(&b.norm()))
        .map_or(0.0, |z| z.arg().abs())
}

/// Spectral radius of the closed loop of `q` at `x0` with `latency_s`: stable iff < 1.
pub fn spectral_radius(q: &MarginQuery, x0: f64, latency_s: f64) -> f64 {
    linalg::spectral_radius(&closed_loop_matrix(q, x0, latency_s))
}

/// `stroke_points` load positions evenly spaced over [stroke_min, stroke_max] (both ends
/// included; one point is stroke_min) times the 27 model errors m1 x {0.75, 1, 1.25},
/// m2 x {0.75, 1, 1.25}, stiffness x {0.85, 1, 1.15} of [`PlantParams::scaled`].
pub fn scenarios(nominal: &PlantParams, stroke_points: usize) -> Vec<Scenario> {
    let mut out = Vec::with_capacity(stroke_points * 27);
    for i in 0..stroke_points {
        let x0 = if stroke_points == 1 {
            nominal.stroke_min
        } else {
            let t = i as f64 / (stroke_points - 1) as f64;
            nominal.stroke_min + t * (nominal.stroke_max - nominal.stroke_min)
        };
        for f1 in MASS_FACTORS {
            for f2 in MASS_FACTORS {
                for fk in STIFFNESS_FACTORS {
                    out.push(Scenario {
                        name: format!("x0={x0:.3} m m1x{f1} m2x{f2} kx{fk}"),
                        plant: nominal.scaled(f1, f2, fk),
                        x0,
                    });
                }
            }
        }
    }
    out
}

/// Largest spectral radius over `scenarios` at `latency_s`, and the index of its scenario.
///
/// Scenarios are split over the machine's cores; the maximum does not depend on the split, so
/// the result is deterministic.
fn worst(q: &MarginQuery, scenarios: &[Scenario], latency_s: f64) -> (f64, usize) {
    max_over_scenarios(scenarios, |_, s| {
        let qs = MarginQuery {
            plant: s.plant,
            ..*q
        };
        spectral_radius(&qs, s.x0, latency_s)
    })
}

/// The largest `value(index, scenario)` over `scenarios` and its index (the first on a tie),
/// split over the machine's cores: the result does not depend on the split.
pub(crate) fn max_over_scenarios(
    scenarios: &[Scenario],
    value: impl Fn(usize, &Scenario) -> f64 + Sync,
) -> (f64, usize) {
    let one = |offset: usize, part: &[Scenario]| {
        part.iter()
            .enumerate()
            .map(|(i, s)| (value(offset + i, s), offset + i))
            .fold((f64::NEG_INFINITY, 0), |a, b| if b.0 > a.0 { b } else { a })
    };
    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(8);
    if threads < 2 || scenarios.len() < 16 {
        return one(0, scenarios);
    }
    let chunk = scenarios.len().div_ceil(threads);
    let one = &one;
    std::thread::scope(|scope| {
        let handles: Vec<_> = scenarios
            .chunks(chunk)
            .enumerate()
            .map(|(k, part)| scope.spawn(move || one(k * chunk, part)))
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("margin worker panicked"))
            .fold((f64::NEG_INFINITY, 0), |a, b| {
                if b.0 > a.0 || (b.0 == a.0 && b.1 < a.1) {
                    b
                } else {
                    a
                }
            })
    })
}

/// Largest latency L such that every scenario is stable for every latency in [0, L], for the
/// law, controller and sensors of `q` (`q.plant` is not used: each scenario brings its own).
///
/// Scans 0, 25 us, 50 us, .. up to `max_latency_s` and stops at the first grid point where the
/// worst spectral radius is >= 1, then bisects between it and the previous point down to 0.1 us.
/// An instability that appears and vanishes between two grid points is not seen.
///
/// # Panics
/// If `scenarios` is empty or `max_latency_s` is negative or not finite.
pub fn latency_limit(q: &MarginQuery, scenarios: &[Scenario], max_latency_s: f64) -> LawMargin {
    assert!(
        !scenarios.is_empty(),
        "latency_limit needs at least one scenario"
    );
    scan(q.law, max_latency_s, |lat| {
        let (rho, idx) = worst(q, scenarios, lat);
        (rho, scenarios[idx].name.clone())
    })
}

/// The scan and bisection of [`latency_limit`] over `worst(latency) = (largest spectral
/// radius, name of its scenario)`.
///
/// # Panics
/// If `max_latency_s` is negative or not finite.
fn scan(law: LawKind, max_latency_s: f64, worst: impl Fn(f64) -> (f64, String)) -> LawMargin {
    scan_with(
        law,
        max_latency_s,
        LATENCY_GRID_STEP_S,
        LATENCY_TOLERANCE_S,
        worst,
    )
}

/// [`scan`] with its grid step and bisection tolerance, s: the first grid point where
/// `worst(x).0 >= 1`, then bisection down to `tolerance_s`.
pub(crate) fn scan_with(
    law: LawKind,
    max_latency_s: f64,
    step_s: f64,
    tolerance_s: f64,
    worst: impl Fn(f64) -> (f64, String),
) -> LawMargin {
    assert!(
        max_latency_s.is_finite() && max_latency_s >= 0.0,
        "max latency {max_latency_s} s must be finite and >= 0"
    );
    let steps = (max_latency_s / step_s + 1e-9).floor() as usize;
    let mut table = Vec::with_capacity(steps + 1);
    for i in 0..=steps {
        let lat = i as f64 * step_s;
        let (rho, name) = worst(lat);
        table.push((lat, rho));
        if rho < 1.0 {
            continue;
        }
        if i == 0 {
            return LawMargin {
                law,
                latency_limit_s: None,
                beyond_range: false,
                worst_scenario: name,
                table,
            };
        }
        let (mut lo, mut hi, mut hi_name) = (lat - step_s, lat, name);
        while hi - lo > tolerance_s {
            let mid = 0.5 * (lo + hi);
            let (rho_mid, name_mid) = worst(mid);
            if rho_mid < 1.0 {
                lo = mid;
            } else {
                hi = mid;
                hi_name = name_mid;
            }
        }
        return LawMargin {
            law,
            latency_limit_s: Some(lo),
            beyond_range: false,
            worst_scenario: hi_name,
            table,
        };
    }
    let lat = steps as f64 * step_s;
    LawMargin {
        law,
        latency_limit_s: Some(lat),
        beyond_range: true,
        worst_scenario: worst(lat).1,
        table,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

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

    proptest! {
        #[test]
        fn split_gammas_sum_to_the_full_period_zoh(f in 0.0..1.0f64, x0 in 0.0..1.0f64) {
            // Whatever the split, a constant input over the whole period gives the plain ZOH:
            // Gamma0 + Gamma1 = int_0^Ts e^(A s) ds B, and e^(A (1-f) Ts) e^(A f Ts) = e^(A Ts).
            let ts = 1e-3;
            let (a, b) = plant_matrices(&PlantParams::default(), x0);
            let (phi, g) = zoh(&a, &b, ts);
            let (e1, g0) = zoh(&a, &b, (1.0 - f) * ts);
            let (e2, g2) = zoh(&a, &b, f * ts);
            let g1 = &e1 * g2;
            let dphi = (&e1 * &e2 - &phi).amax();
            let dg = (&g0 + &g1 - &g).amax();
            prop_assert!(dphi < 1e-14, "{}", dphi);
            prop_assert!(dg < 1e-12 * g.amax(), "{} vs {}", dg, g.amax());
        }

        #[test]
        fn latency_split_reassembles(lat in 0.0..0.02f64) {
            let (d, f) = split_latency(lat, 1e-3);
            prop_assert!((0.0..1.0).contains(&f));
            prop_assert!(((d as f64 + f) * 1e-3 - lat).abs() < 1e-15);
        }
    }

    #[test]
    fn rigid_mode_of_the_open_loop_plant_has_the_closed_form() {
        // Rigid-body part of the ZOH: with the spring cut (k = 0, c = 0) the motor is a double
        // integrator: Phi = [[1, Ts], [0, 1]], Gamma = [Ts^2 / (2 m1), Ts / m1].
        let p = PlantParams {
            k0: 0.0,
            stiffness_slope: 0.0,
            c: 0.0,
            ..PlantParams::default()
        };
        let ts = 1e-3;
        let (a, b) = plant_matrices(&p, 0.3);
        let (phi, g) = zoh(&a, &b, ts);
        assert!((phi[(0, 1)] - ts).abs() < 1e-18 && (phi[(0, 0)] - 1.0).abs() < 1e-15);
        assert!((g[0] - ts * ts / (2.0 * p.m1)).abs() < 1e-20);
        assert!((g[1] - ts / p.m1).abs() < 1e-18);
    }

    #[test]
    fn rigid_loop_without_latency_is_the_zoh_double_integrator_under_pd() {
        // c_v = 0, ideal sensors, no integral, no latency: M = Phi - Gamma [kp, kd] with
        // Phi = [[1, T], [0, 1]], Gamma = [T^2 / 2m, T / m].
        let r = ipc_types::machine::RigidParams {
            mass: 120.0,
            viscous: 0.0,
            force_limit: 5e3,
            stroke_min: 0.0,
            stroke_max: 0.5,
        };
        let c = ControllerParams {
            law: LawKind::Industrial,
            kp: 4.7e5,
            kd: 1.05e4,
            ki: 0.0,
            ..ControllerParams::default()
        };
        let s = SensorParams {
            model: SensorModel::Ideal,
            ..SensorParams::default()
        };
        let m = rigid_closed_loop_matrix(&r, &c, &s, 0.0);
        let t = c.period();
        let g = [t * t / (2.0 * r.mass), t / r.mass];
        // State [x1, v1, u_(k-1)]: u_(k-1) does not act at zero latency.
        assert_eq!(m.nrows(), 3);
        let expected = [
            [1.0 - g[0] * c.kp, t - g[0] * c.kd],
            [-g[1] * c.kp, 1.0 - g[1] * c.kd],
        ];
        for i in 0..2 {
            for j in 0..2 {
                assert!(
                    (m[(i, j)] - expected[i][j]).abs() < 1e-12,
                    "M[{i},{j}] = {}",
                    m[(i, j)]
                );
            }
        }
    }

    #[test]
    fn the_rigid_pi_loop_has_a_finite_latency_margin_that_shrinks_with_mass_error() {
        let r = ipc_types::machine::RigidParams {
            mass: 120.0,
            viscous: 50.0,
            force_limit: 5e3,
            stroke_min: 0.0,
            stroke_max: 0.5,
        };
        let section = ipc_types::machine_config::rigid_controller(r.mass);
        let c = section.params();
        let s = SensorParams::default();
        let m = rigid_latency_limit(&r, &c, &s, 0.05);
        let limit = m.latency_limit_s.expect("stable at zero latency");
        assert!(!m.beyond_range && limit > 1e-3 && limit < 0.05, "{limit}");
        // The nominal mass alone survives at least as much latency as the worst mass error.
        let nominal = (0..)
            .map(|i| i as f64 * 25e-6)
            .take_while(|&l| {
                linalg::spectral_radius(&rigid_closed_loop_matrix(&r, &c, &s, l)) < 1.0
            })
            .last()
            .unwrap();
        assert!(nominal + 25e-6 >= limit, "nominal {nominal} vs {limit}");
    }

    #[test]
    fn state_sizes_follow_the_layout() {
        // plant 4 + u history d+1 (+ integral) (+ 2 velocity) (+ accel delay)
        let q = query(LawKind::Accfb, SensorModel::Ideal);
        assert_eq!(closed_loop_matrix(&q, 0.0, 0.0).nrows(), 5);
        assert_eq!(closed_loop_matrix(&q, 0.0, 2.5e-3).nrows(), 7);
        let q = query(LawKind::Accfb, SensorModel::Realistic);
        assert_eq!(closed_loop_matrix(&q, 0.0, 0.0).nrows(), 8);
        let mut q = query(LawKind::Industrial, SensorModel::Realistic);
        assert_eq!(closed_loop_matrix(&q, 0.0, 0.0).nrows(), 7);
        q.controller.ki = 1e5;
        assert_eq!(closed_loop_matrix(&q, 0.0, 1e-3).nrows(), 9);
    }
}
