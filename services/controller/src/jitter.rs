//! The jitter margin: the largest *time-varying* sensor-to-actuation latency the sampled loop
//! provably tolerates, beside the constant-delay margin of [`crate::margin`].
//!
//! Owns a sufficient small-gain bound on the closed loop that `margin` models (same plant, sensors,
//! laws and scenarios) and the search for the largest jitter interval every scenario survives. It
//! must not simulate anything: analysis, run before the loop starts. After Kao & Lincoln 2004 and
//! Cervin et al. 2004 ("The jitter margin"), written for the sampled loop with ZOH.
//!
//! # Model
//! Command u_m, computed at t_m = m Ts, nominally starts to act at t_m + Lc (Lc constant) and
//! actually at t_m + Lc + delta_m, |delta_m| <= J/2. Written as a sum of increments
//! Du_m = u_m - u_(m-1), the applied input is u(t) = sum_m Du_m 1[t >= t_m + Lc + delta_m], and it
//! differs from the nominal (constant-latency) one by
//!
//! ```text
//! e(t) = -sum_m Du_m 1[t in [t_m + Lc, t_m + Lc + delta_m)]     (delta_m >= 0)
//!        +sum_m Du_m 1[t in [t_m + Lc + delta_m, t_m + Lc)]     (delta_m < 0)
//! ```
//!
//! A drive that applies commands in order (FIFO: command m acts from T_m = max_(j<=m) (t_j + L_j))
//! and one that applies the latest command received (from T_m = min_(j>=m) (t_j + L_j)) are both
//! of this form, with an effective delta_m that is still in [-J/2, J/2].
//!
//! Over [t_n, t_(n+1)) the plant state then differs from the constant-latency loop's by
//!
//! ```text
//! w_n = int_(t_n)^(t_(n+1)) e^(A (t_(n+1) - tau)) B e(tau) dtau = sum_i G_i(delta_(n-d-i)) Du_(n-d-i)
//! G_i(delta) = -/+ int over [fTs, fTs + delta) (or [fTs + delta, fTs)) intersected with
//!              [i Ts, (i+1) Ts) of e^(A ((i+1) Ts - s)) B ds
//! ```
//!
//! with Lc = (d + f) Ts as in `margin` (s counts from t_(m+d); i < 0 for pieces before it). Every
//! piece is e^(A sa) int_0^len e^(A s) ds B by `margin::zoh`. Du -> w is a sum of delayed
//! time-varying gains, so (Young / triangle) its l2 gain, with any invertible diagonal weighting
//! T of the plant state, is at most gamma(J) = sum_i sup_delta |T G_i(delta)|. For the sampling
//! rates analysed every entry of e^(A s) B, 0 <= s <= Ts, is >= 0 (far below the modes'
//! periods), so |T G_i(delta)| grows with |delta| and its sup is at delta = +-J/2.
//!
//! The nominal loop z_(n+1) = M z_n (margin's matrix at latency Lc) with w added to its plant
//! rows (E) and the increment Du_n = (u_row - e_(u_(n-1))) z_n =: c_v z_n as output gives
//! H(z) = c_v (zI - M)^(-1) E T^(-1). Small gain: the loop is stable for *every* sequence of
//! delays in [Lc - J/2, Lc + J/2] if rho(M) < 1 and sup_(omega in [0, pi]) |H(e^(j omega))| *
//! gamma(J) < 1. H(1) is finite (Du = (1 - z^-1) u differences the rigid-body mode away).
//!
//! # Numerics
//! The interval [0, J] is centred: Lc = J/2 and |delta| <= J/2. H is evaluated through one real
//! Hessenberg reduction of M per loop (an O(n^2) solve per frequency) on a grid of
//! [`LOG_POINTS`] log-spaced points below 0.05 rad, [`LINEAR_POINTS`] linear ones to pi and the
//! angles of M's eigenvalues (+- multiples of their distance to the unit circle), then golden-
//! section refined around the [`PEAKS_REFINED`] largest grid peaks: the sup is evaluated
//! numerically. T = diag(1, tau, 1, tau) (positions 1, velocities tau) over
//! [`VELOCITY_WEIGHTS_S`]; any T gives a valid bound and the best one is taken per loop. The
//! centred condition is not monotone in J: the scan runs from 0 in steps of
//! max([`JITTER_GRID_STEP_S`], [`JITTER_GRID_RELATIVE`] J) and stops at the first failure, then
//! bisects; a failure between two grid points is not seen.

use crate::linalg;
use crate::margin::{
    assemble, max_over_scenarios, plant_matrices, rigid_plant_matrices, rigid_query, split_latency,
    zoh, MarginQuery, Scenario, MASS_FACTORS,
};
use ipc_types::{ControllerParams, LawKind, SensorParams};
use nalgebra::{Complex, DMatrix, DVector};
use serde::Serialize;

/// Smallest spacing of the jitter grid scanned by [`jitter_limit`], s.
pub const JITTER_GRID_STEP_S: f64 = 100e-6;
/// Spacing of the jitter grid relative to J, where larger than [`JITTER_GRID_STEP_S`].
pub const JITTER_GRID_RELATIVE: f64 = 0.05;
/// Width of the final bisection interval of [`jitter_limit`], s.
pub const JITTER_TOLERANCE_S: f64 = 0.5e-6;
/// Velocity weights tau of T = diag(1, tau, 1, tau), s.
pub const VELOCITY_WEIGHTS_S: [f64; 13] = [
    1e-4, 1.78e-4, 3.16e-4, 5.62e-4, 1e-3, 1.78e-3, 3.16e-3, 5.62e-3, 1e-2, 1.78e-2, 3.16e-2,
    5.62e-2, 1e-1,
];
/// Log-spaced frequencies in [1e-4, 0.05] rad per sample (plus omega = 0).
pub const LOG_POINTS: usize = 24;
/// Linearly spaced frequencies in [0.05, pi] rad per sample.
pub const LINEAR_POINTS: usize = 128;
/// Grid peaks refined by golden section.
pub const PEAKS_REFINED: usize = 2;
const GOLDEN_ITERATIONS: usize = 16;

/// Result of [`jitter_limit`] for one law.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct JitterMargin {
    pub law: LawKind,
    /// Largest J, s, such that the bound proves every scenario stable for every latency sequence
    /// in [0, J'] for every J' in [0, J] on the grid; `None` if it fails already at J = 0 (an
    /// unstable loop).
    pub jitter_limit_s: Option<f64>,
    /// No failure up to the scanned maximum: the limit reported is that maximum.
    pub beyond_range: bool,
    /// The scenario with the largest small-gain product just past the limit.
    pub worst_scenario: String,
    /// (J s, worst sup |H| gamma over the scenarios; null: the nominal loop at J/2 is unstable)
    /// on the grid, up to and including the first failing point.
    pub table: Vec<(f64, f64)>,
}

/// The pieces (i, G_i(delta)) of one increment whose nominal start lies `f` Ts after t_(m+d) and
/// that acts `delta` s late (early if negative): G_i adds to w over [t_(m+d+i), t_(m+d+i+1)).
pub(crate) fn pieces(
    a: &DMatrix<f64>,
    b: &DVector<f64>,
    ts: f64,
    f: f64,
    delta: f64,
) -> Vec<(i64, DVector<f64>)> {
    let (lo, hi, sign) = if delta >= 0.0 {
        (f * ts, f * ts + delta, -1.0)
    } else {
        (f * ts + delta, f * ts, 1.0)
    };
    let mut out = Vec::new();
    if hi <= lo {
        return out;
    }
    let first = (lo / ts).floor() as i64;
    let last = (hi / ts).ceil() as i64 - 1;
    for i in first..=last {
        let s0 = lo.max(i as f64 * ts);
        let s1 = hi.min((i + 1) as f64 * ts);
        if s1 <= s0 {
            continue;
        }
        let (ea, _) = zoh(a, b, ((i + 1) as f64 * ts - s1).max(0.0));
        let (_, g) = zoh(a, b, s1 - s0);
        out.push((i, (ea * g) * sign));
    }
    out
}

/// Diagonal of T: 1 on positions (even indices), `tau` on velocities (odd).
fn weight(j: usize, tau: f64) -> f64 {
    if j % 2 == 1 {
        tau
    } else {
        1.0
    }
}

fn weighted_norm(g: &DVector<f64>, tau: f64) -> f64 {
    g.iter()
        .enumerate()
        .map(|(j, x)| (x * weight(j, tau)).powi(2))
        .sum::<f64>()
        .sqrt()
}

/// gamma(J) for each of [`VELOCITY_WEIGHTS_S`]: sum over i of the larger of |T G_i(+J/2)| and
/// |T G_i(-J/2)|.
fn gammas(a: &DMatrix<f64>, b: &DVector<f64>, ts: f64, f: f64, jitter_s: f64) -> Vec<f64> {
    let late = pieces(a, b, ts, f, 0.5 * jitter_s);
    let early = pieces(a, b, ts, f, -0.5 * jitter_s);
    VELOCITY_WEIGHTS_S
        .iter()
        .map(|&tau| {
            let mut by_i: Vec<(i64, f64)> = Vec::new();
            for (i, g) in late.iter().chain(early.iter()) {
                let n = weighted_norm(g, tau);
                match by_i.iter_mut().find(|(k, _)| k == i) {
                    Some((_, v)) => *v = v.max(n),
                    None => by_i.push((*i, n)),
                }
            }
            by_i.iter().map(|(_, v)| v).sum()
        })
        .collect()
}

/// H(e^(j omega)) = c_v (zI - M)^(-1) E through M = Q Hs Q^T: O(n^2) per frequency.
struct Response {
    n: usize,
    ps: usize,
    /// Hs, row-major.
    hs: Vec<f64>,
    /// c_v Q.
    a: Vec<f64>,
    /// Q^T E, row-major n x ps.
    bp: Vec<f64>,
}

impl Response {
    fn new(m: &DMatrix<f64>, ps: usize) -> Self {
        let n = m.nrows();
        let mut cv = m.row(ps).transpose();
        cv[ps] -= 1.0;
        let (q, h) = nalgebra::linalg::Hessenberg::new(m.clone()).unpack();
        let a = (cv.transpose() * &q).iter().copied().collect();
        let mut bp = vec![0.0; n * ps];
        for k in 0..n {
            for j in 0..ps {
                bp[k * ps + j] = q[(j, k)];
            }
        }
        let mut hs = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..n {
                hs[i * n + j] = h[(i, j)];
            }
        }
        Self { n, ps, hs, a, bp }
    }

    /// |H_j(e^(j omega))|^2 for each plant-state column j, into `out`.
    fn eval(&self, omega: f64, k: &mut Vec<Complex<f64>>, out: &mut [f64]) {
        let n = self.n;
        let z = Complex::from_polar(1.0, omega);
        k.clear();
        k.extend(self.hs.iter().map(|&h| Complex::new(-h, 0.0)));
        for i in 0..n {
            k[i * n + i] += z;
        }
        // LU of the upper Hessenberg K with adjacent-row pivoting: U = M_(n-2) .. M_0 K.
        let mut l = [Complex::new(0.0, 0.0); 64];
        let mut swapped = [false; 64];
        let mut lv = vec![];
        let mut sv = vec![];
        let (lbuf, sbuf): (&mut [Complex<f64>], &mut [bool]) = if n <= 64 {
            (&mut l[..n], &mut swapped[..n])
        } else {
            lv.resize(n, Complex::new(0.0, 0.0));
            sv.resize(n, false);
            (&mut lv[..], &mut sv[..])
        };
        for c in 0..n.saturating_sub(1) {
            if k[(c + 1) * n + c].norm_sqr() > k[c * n + c].norm_sqr() {
                for j in c..n {
                    k.swap(c * n + j, (c + 1) * n + j);
                }
                sbuf[c] = true;
            }
            let f = k[(c + 1) * n + c] / k[c * n + c];
            lbuf[c] = f;
            for j in c..n {
                let v = k[c * n + j];
                k[(c + 1) * n + j] -= f * v;
            }
        }
        // y U = a.
        let mut y = [Complex::new(0.0, 0.0); 64];
        let mut yv = vec![];
        let y: &mut [Complex<f64>] = if n <= 64 {
            &mut y[..n]
        } else {
            yv.resize(n, Complex::new(0.0, 0.0));
            &mut yv[..]
        };
        for j in 0..n {
            let mut s = Complex::new(self.a[j], 0.0);
            for i in 0..j {
                s -= y[i] * k[i * n + j];
            }
            y[j] = s / k[j * n + j];
        }
        // x = y M_(n-2) .. M_0, M_c = L_c P_c.
        for c in (0..n.saturating_sub(1)).rev() {
            let v = y[c + 1];
            y[c] -= lbuf[c] * v;
            if sbuf[c] {
                y.swap(c, c + 1);
            }
        }
        for (j, o) in out.iter_mut().enumerate().take(self.ps) {
            let mut s = Complex::new(0.0, 0.0);
            for kk in 0..n {
                s += y[kk] * self.bp[kk * self.ps + j];
            }
            *o = s.norm_sqr();
        }
    }
}

/// The frequency grid: 0, log-spaced, linear, and the eigenvalues' angles.
fn grid(poles: &[Complex<f64>]) -> Vec<f64> {
    let pi = std::f64::consts::PI;
    let mut w = Vec::with_capacity(1 + LOG_POINTS + LINEAR_POINTS + 7 * poles.len());
    w.push(0.0);
    let (l0, l1) = (1e-4f64.ln(), 0.05f64.ln());
    for i in 0..LOG_POINTS {
        w.push((l0 + (l1 - l0) * i as f64 / (LOG_POINTS - 1) as f64).exp());
    }
    for i in 1..=LINEAR_POINTS {
        w.push(0.05 + (pi - 0.05) * i as f64 / LINEAR_POINTS as f64);
    }
    for p in poles {
        let r = p.norm();
        if r < 0.3 {
            continue;
        }
        let theta = p.arg().abs();
        let dist = (1.0 - r).abs().max(1e-6);
        for s in [0.0, -0.5, 0.5, -1.0, 1.0, -2.0, 2.0] {
            w.push((theta + s * dist).clamp(0.0, pi));
        }
    }
    w.sort_by(|a, b| a.total_cmp(b));
    w.dedup();
    w
}

/// The small-gain product min over T of sup_omega |H T^-1| gamma_T for the loop of `q` on the
/// plant (a, b) (state x1, v1, ..), accelerometer row `a2`, latency in [0, `jitter_s`]; infinite
/// if the nominal loop at J/2 is unstable. Below 1: proven stable.
pub(crate) fn small_gain_of(
    q: &MarginQuery,
    a: &DMatrix<f64>,
    b: &DVector<f64>,
    a2: Option<&DVector<f64>>,
    jitter_s: f64,
) -> f64 {
    let lc = 0.5 * jitter_s;
    let ts = q.controller.period();
    let m = assemble(q, a, b, a2, lc);
    let poles = linalg::eigenvalues(&m);
    if poles.iter().any(|p| p.norm() >= 1.0) {
        return f64::INFINITY;
    }
    let ps = a.nrows();
    let (_, f) = split_latency(lc, ts);
    let gam = gammas(a, b, ts, f, jitter_s);
    if gam.iter().all(|&g| g == 0.0) {
        return 0.0;
    }
    let resp = Response::new(&m, ps);
    let omegas = grid(&poles);
    let mut work = Vec::with_capacity(m.len());
    let mut h = vec![0.0; ps];
    // |H T^-1|^2 = P + V / tau^2: P sums the position columns, V the velocity ones.
    let mut pv = |w: f64| {
        resp.eval(w, &mut work, &mut h);
        let (mut p, mut v) = (0.0, 0.0);
        for (j, x) in h.iter().enumerate() {
            if j % 2 == 1 {
                v += x;
            } else {
                p += x;
            }
        }
        (p, v)
    };
    let vals: Vec<(f64, f64)> = omegas.iter().map(|&w| pv(w)).collect();
    let sq = |(p, v): (f64, f64), tau: f64| p + v / (tau * tau);
    // Grid estimates (lower bounds of the sup) per weight, best first.
    let mut order: Vec<(f64, usize)> = VELOCITY_WEIGHTS_S
        .iter()
        .enumerate()
        .map(|(t, &tau)| {
            let peak = vals.iter().map(|&x| sq(x, tau)).fold(0.0, f64::max);
            (peak.sqrt() * gam[t], t)
        })
        .collect();
    order.sort_by(|x, y| x.0.total_cmp(&y.0));
    if order[0].0 >= 1.0 {
        // Fails already on the grid: refining can only raise the sup.
        return order[0].0;
    }
    let mut best = f64::INFINITY;
    for &(estimate, t) in &order {
        if estimate >= best {
            break;
        }
        let tau = VELOCITY_WEIGHTS_S[t];
        let w_at = |i: usize| sq(vals[i], tau);
        let mut peaks: Vec<(f64, usize)> = (0..omegas.len())
            .filter(|&i| {
                let v = w_at(i);
                (i == 0 || v >= w_at(i - 1)) && (i + 1 == omegas.len() || v >= w_at(i + 1))
            })
            .map(|i| (w_at(i), i))
            .collect();
        peaks.sort_by(|x, y| y.0.total_cmp(&x.0));
        let mut sup = peaks.first().map_or(0.0, |p| p.0);
        for &(_, i) in peaks.iter().take(PEAKS_REFINED) {
            let mut lo = omegas[i.saturating_sub(1)];
            let mut hi = omegas[(i + 1).min(omegas.len() - 1)];
            let g = 0.5 * (5f64.sqrt() - 1.0);
            let mut at = |w: f64| sq(pv(w), tau);
            let (mut c, mut d) = (hi - g * (hi - lo), lo + g * (hi - lo));
            let (mut fc, mut fd) = (at(c), at(d));
            for _ in 0..GOLDEN_ITERATIONS {
                if fc > fd {
                    hi = d;
                    d = c;
                    fd = fc;
                    c = hi - g * (hi - lo);
                    fc = at(c);
                } else {
                    lo = c;
                    c = d;
                    fc = fd;
                    d = lo + g * (hi - lo);
                    fd = at(d);
                }
                sup = sup.max(fc).max(fd);
            }
        }
        best = best.min(sup.sqrt() * gam[t]);
    }
    best
}

/// [`small_gain_of`] for the flexible plant of `q` linearised at `x0`.
pub fn small_gain(q: &MarginQuery, x0: f64, jitter_s: f64) -> f64 {
    let (a, b) = plant_matrices(&q.plant, x0);
    let p = &q.plant;
    let k = p.stiffness(x0);
    let a2 = DVector::from_column_slice(&[k / p.m2, p.c / p.m2, -k / p.m2, -p.c / p.m2]);
    small_gain_of(q, &a, &b, Some(&a2), jitter_s)
}

/// Largest small-gain product over `scenarios` at `jitter_s` and the index of its scenario,
/// split over the machine's cores (deterministic: the maximum does not depend on the split).
/// Scenario `hint` is tried first: when it fails (>= 1) it is returned alone.
fn worst(q: &MarginQuery, scenarios: &[Scenario], jitter_s: f64, hint: usize) -> (f64, usize) {
    let at = |s: &Scenario| {
        let qs = MarginQuery {
            plant: s.plant,
            ..*q
        };
        small_gain(&qs, s.x0, jitter_s)
    };
    let first = at(&scenarios[hint]);
    if first >= 1.0 {
        return (first, hint);
    }
    max_over_scenarios(scenarios, |i, s| if i == hint { first } else { at(s) })
}

/// The scan of [`jitter_limit`] over `eval(J, hint) = (largest product, its scenario)`: from 0
/// in steps of max([`JITTER_GRID_STEP_S`], [`JITTER_GRID_RELATIVE`] J) to the first failure
/// (product >= 1), then bisection down to [`JITTER_TOLERANCE_S`].
fn scan(
    law: LawKind,
    max_jitter_s: f64,
    eval: impl Fn(f64, usize) -> (f64, usize),
    name: impl Fn(usize) -> String,
) -> JitterMargin {
    assert!(
        max_jitter_s.is_finite() && max_jitter_s >= 0.0,
        "max jitter {max_jitter_s} s must be finite and >= 0"
    );
    let (v0, mut hint) = eval(0.0, 0);
    let mut table = vec![(0.0, v0)];
    let margin = |limit: Option<f64>, beyond_range: bool, worst: usize, table| JitterMargin {
        law,
        jitter_limit_s: limit,
        beyond_range,
        worst_scenario: name(worst),
        table,
    };
    if v0 >= 1.0 {
        return margin(None, false, hint, table);
    }
    let mut lo = 0.0;
    loop {
        let next = lo + JITTER_GRID_STEP_S.max(JITTER_GRID_RELATIVE * lo);
        if next > max_jitter_s * (1.0 + 1e-12) {
            return margin(Some(lo), true, hint, table);
        }
        let (v, i) = eval(next, hint);
        table.push((next, v));
        hint = i;
        if v < 1.0 {
            lo = next;
            continue;
        }
        let mut hi = next;
        while hi - lo > JITTER_TOLERANCE_S {
            let mid = 0.5 * (lo + hi);
            let (v, i) = eval(mid, hint);
            if v < 1.0 {
                lo = mid;
            } else {
                hi = mid;
                hint = i;
            }
        }
        return margin(Some(lo), false, hint, table);
    }
}

/// The jitter margin of the law of `q` over `scenarios` (`q.plant` is not used): the largest J
/// on the scan for which the bound proves every scenario stable for every latency sequence in
/// [0, J], up to `max_jitter_s`.
///
/// # Panics
/// If `scenarios` is empty or `max_jitter_s` is negative or not finite.
pub fn jitter_limit(q: &MarginQuery, scenarios: &[Scenario], max_jitter_s: f64) -> JitterMargin {
    assert!(
        !scenarios.is_empty(),
        "jitter_limit needs at least one scenario"
    );
    scan(
        q.law,
        max_jitter_s,
        |j, hint| worst(q, scenarios, j, hint),
        |i| scenarios[i].name.clone(),
    )
}

/// [`jitter_limit`] of a rigid axis's industrial loop over its mass x {0.75, 1, 1.25}, as
/// [`crate::margin::rigid_latency_limit`]; T = diag(1, tau).
pub fn rigid_jitter_limit(
    rigid: &ipc_types::machine::RigidParams,
    controller: &ControllerParams,
    sensors: &SensorParams,
    max_jitter_s: f64,
) -> JitterMargin {
    let q = rigid_query(controller, sensors);
    scan(
        LawKind::Industrial,
        max_jitter_s,
        |j, _| {
            MASS_FACTORS
                .iter()
                .enumerate()
                .map(|(i, &f)| {
                    let r = ipc_types::machine::RigidParams {
                        mass: rigid.mass * f,
                        ..*rigid
                    };
                    let (a, b) = rigid_plant_matrices(&r);
                    (small_gain_of(&q, &a, &b, None, j), i)
                })
                .fold((f64::NEG_INFINITY, 0), |a, b| if b.0 > a.0 { b } else { a })
        },
        |i| format!("rigid mass x{}", MASS_FACTORS[i]),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::margin::{closed_loop_matrix, latency_limit, scenarios, Scenario};
    use ipc_types::{PlantParams, SensorModel};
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

    /// min over T of the sup over a dense uniform grid (20000 points plus the log part): what
    /// the coarse grid with refinement must reach.
    fn dense_product(q: &MarginQuery, x0: f64, jitter_s: f64) -> f64 {
        let (a, b) = plant_matrices(&q.plant, x0);
        let p = &q.plant;
        let k = p.stiffness(x0);
        let a2 = DVector::from_column_slice(&[k / p.m2, p.c / p.m2, -k / p.m2, -p.c / p.m2]);
        let m = assemble(q, &a, &b, Some(&a2), 0.5 * jitter_s);
        let (_, f) = split_latency(0.5 * jitter_s, q.controller.period());
        let gam = gammas(&a, &b, q.controller.period(), f, jitter_s);
        let resp = Response::new(&m, 4);
        let mut work = vec![];
        let mut h = [0.0; 4];
        let omegas: Vec<f64> = (0..200)
            .map(|i| 1e-5 * (1e4f64).powf(i as f64 / 199.0))
            .chain((0..=20000).map(|i| std::f64::consts::PI * i as f64 / 20000.0))
            .collect();
        let vals: Vec<[f64; 4]> = omegas
            .iter()
            .map(|&w| {
                resp.eval(w, &mut work, &mut h);
                h
            })
            .collect();
        VELOCITY_WEIGHTS_S
            .iter()
            .zip(&gam)
            .map(|(&tau, g)| {
                vals.iter()
                    .map(|h| (h[0] + h[2] + (h[1] + h[3]) / (tau * tau)).sqrt())
                    .fold(0.0, f64::max)
                    * g
            })
            .fold(f64::INFINITY, f64::min)
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn pieces_of_a_whole_period_sum_to_the_zoh_integral(
            f in 0.0..1.0f64, x0 in 0.0..1.0f64, late in any::<bool>()
        ) {
            // An increment shifted by a whole period changes the input by -Du (late) or +Du
            // (early) over one period: its pieces add up to -+ int_0^Ts e^(A s) ds B.
            let ts = 1e-3;
            let (a, b) = plant_matrices(&PlantParams::default(), x0);
            let (_, g) = zoh(&a, &b, ts);
            let delta = if late { ts } else { -ts };
            let p = pieces(&a, &b, ts, f, delta);
            prop_assert!(p.len() <= 2);
            let sum = p.iter().fold(DVector::zeros(4), |s, (_, v)| s + v);
            let expected = if late { -&g } else { g.clone() };
            let err = (&sum - &expected).amax();
            prop_assert!(err < 1e-12 * g.amax(), "{} vs {}", err, g.amax());
        }

        #[test]
        fn every_entry_of_the_zoh_kernel_is_nonnegative_over_a_period(
            x0 in 0.0..1.0f64, s in 0.0..1.0f64, f1 in 0.75..1.25f64, fk in 0.85..1.15f64
        ) {
            // What makes |T G_i(delta)| grow with |delta| (its sup is at +-J/2).
            let p = PlantParams::default().scaled(f1, 1.0, fk);
            let (a, b) = plant_matrices(&p, x0);
            let (e, _) = zoh(&a, &b, s * 1e-3);
            let v = e * b;
            prop_assert!(v.iter().all(|&x| x >= 0.0), "{:?}", v);
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(8))]

        #[test]
        fn jitter_margin_never_exceeds_the_constant_delay_margin(
            f1 in 0.6..1.4f64, f2 in 0.6..1.4f64, fk in 0.7..1.3f64, x0 in 0.0..1.0f64,
            accfb in any::<bool>(), realistic in any::<bool>()
        ) {
            let law = if accfb { LawKind::Accfb } else { LawKind::Industrial };
            let model = if realistic { SensorModel::Realistic } else { SensorModel::Ideal };
            let q = query(law, model);
            let sc = [Scenario {
                name: "random".into(),
                plant: PlantParams::default().scaled(f1, f2, fk),
                x0,
            }];
            let constant = latency_limit(&q, &sc, 0.05);
            let jitter = jitter_limit(&q, &sc, 0.05);
            match (constant.latency_limit_s, jitter.jitter_limit_s) {
                (Some(c), Some(j)) => {
                    // A constant latency in [0, J] is one of the sequences the bound covers.
                    prop_assert!(j <= c + 1e-6, "jitter {} > constant {}", j, c);
                    prop_assert!(j > 0.0);
                    let qs = MarginQuery { plant: sc[0].plant, ..q };
                    for i in 0..=20 {
                        let l = j * i as f64 / 20.0;
                        prop_assert!(crate::margin::spectral_radius(&qs, x0, l) < 1.0, "{}", l);
                    }
                }
                (None, j) => prop_assert!(j.is_none()),
                (Some(_), None) => prop_assert!(false, "stable at zero latency, no jitter margin"),
            }
        }

        #[test]
        fn at_vanishing_jitter_the_bound_holds_whenever_the_loop_is_stable(
            f1 in 0.3..2.0f64, f2 in 0.3..2.0f64, fk in 0.5..1.5f64, x0 in 0.0..1.0f64,
            accfb in any::<bool>(), realistic in any::<bool>(), kscale in 0.2..3.0f64
        ) {
            let law = if accfb { LawKind::Accfb } else { LawKind::Industrial };
            let model = if realistic { SensorModel::Realistic } else { SensorModel::Ideal };
            let mut q = query(law, model);
            q.plant = PlantParams::default().scaled(f1, f2, fk);
            q.controller.k1 *= kscale;
            q.controller.kd *= kscale;
            let rho = crate::margin::spectral_radius(&q, x0, 0.0);
            let v = small_gain(&q, x0, 1e-9);
            if rho < 1.0 {
                prop_assert!(v < 1e-3, "rho {} but product {}", rho, v);
                prop_assert_eq!(small_gain(&q, x0, 0.0), 0.0);
            } else {
                prop_assert!(v.is_infinite());
            }
        }
    }

    #[test]
    fn the_coarse_grid_finds_the_dense_grids_sup() {
        for (law, model, x0, j) in [
            (LawKind::Accfb, SensorModel::Ideal, 0.0, 1.8e-3),
            (LawKind::Accfb, SensorModel::Realistic, 0.9, 1.2e-3),
            (LawKind::Industrial, SensorModel::Ideal, 0.0, 8.5e-3),
            (LawKind::Industrial, SensorModel::Realistic, 0.45, 4e-3),
        ] {
            let mut q = query(law, model);
            q.plant = PlantParams::default().scaled(0.75, 1.25, 1.15);
            let coarse = small_gain(&q, x0, j);
            let dense = dense_product(&q, x0, j);
            eprintln!("{law:?} {model:?} J {j}: coarse {coarse} dense {dense}");
            assert!(
                coarse >= dense * (1.0 - 1e-4),
                "coarse {coarse} < dense {dense}"
            );
        }
    }

    #[test]
    fn rigid_pd_loop_matches_the_hand_computation() {
        // Double integrator m x'' = u under PD (ideal sensors, no integral), J = 0.4 ms: Lc =
        // 0.2 ms (d = 0, f = 0.2), so p_(n+1) = Phi p_n + Gamma0 u_n + Gamma1 u_(n-1) + w_n and
        // H(z) = -(1 - 1/z) K (zI - Phi + (Gamma0 + Gamma1 / z) K)^-1.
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
        let (t, m, f, j) = (c.period(), r.mass, 0.2, 0.4e-3);
        let q = rigid_query(&c, &s);
        let (a, b) = rigid_plant_matrices(&r);
        // Pieces: late by 0.2 ms covers [0.2, 0.4) ms of period 0, early [0, 0.2) ms.
        let late = pieces(&a, &b, t, f, 0.5 * j);
        let early = pieces(&a, &b, t, f, -0.5 * j);
        let kernel = |s0: f64, s1: f64| [(s1 * s1 - s0 * s0) / (2.0 * m), (s1 - s0) / m];
        let gl = kernel(0.6e-3, 0.8e-3);
        let ge = kernel(0.8e-3, 1.0e-3);
        assert_eq!((late.len(), early.len()), (1, 1));
        assert_eq!((late[0].0, early[0].0), (0, 0));
        for i in 0..2 {
            assert!((late[0].1[i] + gl[i]).abs() < 1e-12 * gl[i].abs());
            assert!((early[0].1[i] - ge[i]).abs() < 1e-12 * ge[i].abs());
        }
        let gam = gammas(&a, &b, t, f, j);
        for (tau, g) in VELOCITY_WEIGHTS_S.iter().zip(&gam) {
            let n = |v: [f64; 2]| (v[0] * v[0] + (tau * v[1]).powi(2)).sqrt();
            assert!((g - n(gl).max(n(ge))).abs() < 1e-12 * g);
        }
        // H by hand against the Hessenberg solve.
        let mm = crate::margin::rigid_closed_loop_matrix(&r, &c, &s, 0.5 * j);
        let resp = Response::new(&mm, 2);
        let g0 = [((1.0 - f) * t).powi(2) / (2.0 * m), (1.0 - f) * t / m];
        let g1 = [
            (f * t).powi(2) / (2.0 * m) + (1.0 - f) * t * f * t / m,
            f * t / m,
        ];
        let kk = [c.kp, c.kd];
        let mut work = vec![];
        let mut out = [0.0; 2];
        // The response's scale, for an absolute tolerance where it vanishes (at omega = 0).
        let mut scale: f64 = 0.0;
        for w in [0.3, 1.0, 2.5, std::f64::consts::PI] {
            resp.eval(w, &mut work, &mut out);
            scale = scale.max(out[0]).max(out[1]);
        }
        for w in [0.0, 1e-3, 0.05, 0.3, 1.0, 2.5, std::f64::consts::PI] {
            let z = Complex::from_polar(1.0, w);
            let gz = [g0[0] + g1[0] / z, g0[1] + g1[1] / z];
            // K_m = zI - Phi + gz K.
            let k00 = z - 1.0 + gz[0] * kk[0];
            let k01 = -t + gz[0] * kk[1];
            let k10 = gz[1] * kk[0];
            let k11 = z - 1.0 + gz[1] * kk[1];
            let det = k00 * k11 - k01 * k10;
            let inv = [[k11 / det, -k01 / det], [-k10 / det, k00 / det]];
            let pre = -(1.0 - 1.0 / z);
            let h = [
                pre * (kk[0] * inv[0][0] + kk[1] * inv[1][0]),
                pre * (kk[0] * inv[0][1] + kk[1] * inv[1][1]),
            ];
            resp.eval(w, &mut work, &mut out);
            for i in 0..2 {
                let want = h[i].norm_sqr();
                assert!(
                    (out[i] - want).abs() <= 1e-9 * want + 1e-12 * scale,
                    "omega {w} column {i}: {} vs {want}",
                    out[i]
                );
            }
        }
        let v = small_gain_of(&q, &a, &b, None, j);
        assert!(v > 0.0 && v < 1.0, "{v}");
    }

    #[test]
    fn rigid_jitter_margin_is_below_its_constant_delay_margin() {
        let r = ipc_types::machine::RigidParams {
            mass: 120.0,
            viscous: 50.0,
            force_limit: 5e3,
            stroke_min: 0.0,
            stroke_max: 0.5,
        };
        let c = ipc_types::machine_config::rigid_controller(r.mass).params();
        let s = SensorParams::default();
        let constant = crate::margin::rigid_latency_limit(&r, &c, &s, 0.05)
            .latency_limit_s
            .unwrap();
        let jitter = rigid_jitter_limit(&r, &c, &s, 0.05).jitter_limit_s.unwrap();
        eprintln!("rigid: constant {constant} s, jitter {jitter} s");
        assert!(jitter > 0.2 * constant && jitter <= constant + 1e-6);
    }

    #[test]
    #[ignore = "timing, run with --ignored --nocapture in release"]
    fn timing_of_one_jitter_limit() {
        let q = query(LawKind::Accfb, SensorModel::Ideal);
        let t = std::time::Instant::now();
        let v = small_gain(&q, 0.3, 1e-3);
        eprintln!("one small gain {:?}: {v}", t.elapsed());
        let sc = scenarios(&q.plant, 10);
        let t = std::time::Instant::now();
        let m = jitter_limit(&q, &sc, 0.02);
        eprintln!(
            "accfb jitter {:?} in {:?} ({})",
            m.jitter_limit_s,
            t.elapsed(),
            m.worst_scenario
        );
        let q = query(LawKind::Industrial, SensorModel::Ideal);
        let t = std::time::Instant::now();
        let m = jitter_limit(&q, &sc, 0.05);
        eprintln!(
            "industrial jitter {:?} in {:?} ({})",
            m.jitter_limit_s,
            t.elapsed(),
            m.worst_scenario
        );
        for law in [LawKind::Accfb, LawKind::Industrial] {
            let q = query(law, SensorModel::Ideal);
            let t = std::time::Instant::now();
            let m = latency_limit(&q, &sc, 0.05);
            eprintln!(
                "{law:?} constant {:?} in {:?}",
                m.latency_limit_s,
                t.elapsed()
            );
        }
        let _ = closed_loop_matrix(&q, 0.0, 0.0);
    }
}
