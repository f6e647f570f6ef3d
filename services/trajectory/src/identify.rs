//! The modal masses of a flexible axis from what it recorded: least squares on the
//! centre-of-gravity balance of the paper's two-mass model.
//!
//! Adding the paper's Eq. 1 and 2 cancels the spring and the damper (internal forces):
//!
//! ```text
//! m1 x1'' + m2 x2'' = u(t)          for every t
//! ```
//!
//! Sampled at the controller's period `dt` with `u` held over each period (ZOH), the identity is
//! taken through a triangle kernel of half-width `dt` centred on sample k, which turns each term
//! into something the samples give exactly or to second order:
//! - `x1''` -> `(x1[k+1] - 2 x1[k] + x1[k-1]) / dt^2` (exact: the kernel is the second difference's);
//! - `x2''` (the accelerometer, sampled at k) -> `(a2[k-1] + 10 a2[k] + a2[k+1]) / 12`
//!   (Numerov's weights, O(dt^4): their response (5 + cos wdt) / 6 matches the kernel's
//!   sinc^2(wdt/2) within 0.04 % at the load mode of a stiff axis, wdt = 0.55, where the
//!   trapezoid's cos^2(wdt/2) is 5 % off and biased the masses by 2-3 %);
//! - `u` -> `(u[k-1] + u[k]) / 2` (exact for ZOH: half of the kernel lies in each period).
//!
//! A record whose accelerometer lags by whole samples, or whose force acts `d + f` periods after
//! its sample ([`Sampling`]), has its columns aligned first: `a2` read `accel_delay` samples
//! later, the force weighted `(1 - f)^2 / 2, 1/2 + f - f^2, f^2 / 2` over `u[k-d]`, `u[k-d-1]`,
//! `u[k-d-2]` (the kernel's integral over each delayed hold interval: still exact).
//!
//! A linear filter applied to every column keeps the identity, so the columns are then smoothed
//! alike by a centred moving average of `smooth` samples (noise of the twice-differentiated
//! encoder). The fit is the 2x2 normal equations; its 95 % intervals are 1.96 standard errors
//! from the residual variance (white residuals assumed, which the smoothing makes optimistic by
//! about its width: the intervals use the effective count `n / smooth`).
//!
//! Pure: no I/O, no clock. It must not decide what to do with a drift (the caller compares).

/// Least-squares estimate of (m1, m2), kg.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MassFit {
    pub m1: f64,
    pub m2: f64,
    /// Half-widths of the 95 % confidence intervals, kg.
    pub m1_ci95: f64,
    pub m2_ci95: f64,
    /// RMS of the force residual, N.
    pub residual_rms_n: f64,
    /// RMS of the force column fitted, N (the residual's scale).
    pub force_rms_n: f64,
    /// Rows used.
    pub rows: usize,
}

/// A fit whose residual is above this fraction of the force it explains is no estimate: the
/// record's force or timing is not the plant's (a drive that did not apply the command, samples
/// stamped off their instants), and the intervals, made from that residual as if it were noise,
/// do not hold.
pub const MAX_RESIDUAL_FRACTION: f64 = 0.25;

/// Why no estimate could be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IdentifyError {
    #[error("x1, a2 and u have {x1}, {a2} and {u} samples: they must be equal")]
    Lengths { x1: usize, a2: usize, u: usize },
    #[error("{rows} usable rows: at least {need} are needed")]
    TooFew { rows: usize, need: usize },
    #[error("sample {index} of {column} is not finite")]
    NonFinite { column: &'static str, index: usize },
    #[error("dt = {0} s: must be > 0 and finite")]
    Period(f64),
    #[error("force delay {0} s: must be >= 0 and finite")]
    ForceDelay(f64),
    #[error("smooth = {0}: must be odd and >= 1")]
    Smooth(usize),
    #[error("the move does not excite both masses apart (condition number {0:.3e} of the normal matrix)")]
    NotExcited(f64),
}

/// Rows at least, after the kernel and the smoothing trimmed the ends.
pub const MIN_ROWS: usize = 50;
/// Largest condition number of the normal matrix accepted.
pub const MAX_CONDITION: f64 = 1e10;

/// The balance's columns, one row per usable sample: `a1 m1 + a2 m2 = u`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct BalanceColumns {
    pub a1: Vec<f64>,
    pub a2: Vec<f64>,
    pub u: Vec<f64>,
}

/// How a record was sampled: what the kernel needs besides the samples.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sampling {
    /// Sample period, s.
    pub dt: f64,
    /// Columns' moving average, samples (odd).
    pub smooth: usize,
    /// The accelerometer's delay, whole samples: `a2[k]` is the load's acceleration at sample
    /// `k - accel_delay`.
    pub accel_delay: usize,
    /// Sensor-to-actuation latency of the force, s: `u[k]` acts over
    /// `[t_k + force_delay_s, t_(k+1) + force_delay_s)`.
    pub force_delay_s: f64,
}

impl Sampling {
    /// Samples taken and the force applied on the same grid, no sensor delay.
    pub fn aligned(dt: f64, smooth: usize) -> Self {
        Self {
            dt,
            smooth,
            accel_delay: 0,
            force_delay_s: 0.0,
        }
    }

    /// The triangle kernel's weights on `u[k - d]`, `u[k - d - 1]`, `u[k - d - 2]` for a force
    /// delayed by `d + f` periods: the kernel's integral over each delayed hold interval,
    /// `(1 - f)^2 / 2`, `1/2 + f - f^2`, `f^2 / 2` (sum 1; `f = 0` gives the aligned `1/2, 1/2`).
    fn force_weights(&self) -> (usize, [f64; 3]) {
        let periods = (self.force_delay_s / self.dt).max(0.0);
        let d = periods.floor();
        let f = periods - d;
        (
            d as usize,
            [(1.0 - f).powi(2) / 2.0, 0.5 + f - f * f, f * f / 2.0],
        )
    }
}

/// The kernel's columns of a record (see the module doc), smoothed by `smooth` (odd) samples.
pub fn balance_columns(
    x1: &[f64],
    a2: &[f64],
    u: &[f64],
    dt: f64,
    smooth: usize,
) -> Result<BalanceColumns, IdentifyError> {
    balance_columns_sampled(x1, a2, u, &Sampling::aligned(dt, smooth))
}

/// As [`balance_columns`], for a record sampled as `s` says (sensor and force delays).
pub fn balance_columns_sampled(
    x1: &[f64],
    a2: &[f64],
    u: &[f64],
    s: &Sampling,
) -> Result<BalanceColumns, IdentifyError> {
    let (dt, smooth) = (s.dt, s.smooth);
    if x1.len() != a2.len() || x1.len() != u.len() {
        return Err(IdentifyError::Lengths {
            x1: x1.len(),
            a2: a2.len(),
            u: u.len(),
        });
    }
    if !(dt.is_finite() && dt > 0.0) {
        return Err(IdentifyError::Period(dt));
    }
    if !(s.force_delay_s.is_finite() && s.force_delay_s >= 0.0) {
        return Err(IdentifyError::ForceDelay(s.force_delay_s));
    }
    if smooth == 0 || smooth % 2 == 0 {
        return Err(IdentifyError::Smooth(smooth));
    }
    for (column, v) in [("x1", x1), ("a2", a2), ("u", u)] {
        if let Some(index) = v.iter().position(|x| !x.is_finite()) {
            return Err(IdentifyError::NonFinite { column, index });
        }
    }
    let n = x1.len();
    let (du, w) = s.force_weights();
    let da = s.accel_delay;
    let mut raw = BalanceColumns::default();
    let first = (du + 2).max(1);
    for k in first..n.saturating_sub(1 + da) {
        raw.a1
            .push((x1[k + 1] - 2.0 * x1[k] + x1[k - 1]) / (dt * dt));
        raw.a2
            .push((a2[k - 1 + da] + 10.0 * a2[k + da] + a2[k + 1 + da]) / 12.0);
        raw.u
            .push(w[0] * u[k - du] + w[1] * u[k - du - 1] + w[2] * u[k - du - 2]);
    }
    let average = |v: &[f64]| -> Vec<f64> {
        if smooth == 1 {
            return v.to_vec();
        }
        v.windows(smooth)
            .map(|w| w.iter().sum::<f64>() / smooth as f64)
            .collect()
    };
    Ok(BalanceColumns {
        a1: average(&raw.a1),
        a2: average(&raw.a2),
        u: average(&raw.u),
    })
}

impl BalanceColumns {
    /// Appends another record's rows (each record went through the kernel on its own: no row
    /// spans the gap between two records).
    pub fn append(&mut self, other: BalanceColumns) {
        self.a1.extend(other.a1);
        self.a2.extend(other.a2);
        self.u.extend(other.u);
    }

    pub fn rows(&self) -> usize {
        self.u.len()
    }
}

/// Least squares of `a1 m1 + a2 m2 = u`; `smooth` is the smoothing the columns had (for the
/// intervals' effective count).
pub fn fit_masses(c: &BalanceColumns, smooth: usize) -> Result<MassFit, IdentifyError> {
    let rows = c.u.len();
    if rows < MIN_ROWS {
        return Err(IdentifyError::TooFew {
            rows,
            need: MIN_ROWS,
        });
    }
    let (mut s11, mut s12, mut s22, mut b1, mut b2) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for i in 0..rows {
        let (p, q, y) = (c.a1[i], c.a2[i], c.u[i]);
        s11 += p * p;
        s12 += p * q;
        s22 += q * q;
        b1 += p * y;
        b2 += q * y;
    }
    let det = s11 * s22 - s12 * s12;
    let trace = s11 + s22;
    // Condition number of the symmetric 2x2 matrix: ratio of its eigenvalues.
    let disc = ((s11 - s22).powi(2) + 4.0 * s12 * s12).sqrt();
    let (l_max, l_min) = ((trace + disc) / 2.0, (trace - disc) / 2.0);
    let condition = if l_min > 0.0 {
        l_max / l_min
    } else {
        f64::INFINITY
    };
    if !(det > 0.0) || condition > MAX_CONDITION {
        return Err(IdentifyError::NotExcited(condition));
    }
    let m1 = (s22 * b1 - s12 * b2) / det;
    let m2 = (s11 * b2 - s12 * b1) / det;
    let sse: f64 = (0..rows)
        .map(|i| (c.u[i] - m1 * c.a1[i] - m2 * c.a2[i]).powi(2))
        .sum();
    let dof = (rows - 2) as f64;
    let sigma2 = sse / dof;
    // Smoothing correlates neighbouring residuals: count rows / smooth independent ones.
    let inflation = smooth.max(1) as f64;
    let se = |diag: f64| (sigma2 * diag / det * inflation).sqrt();
    Ok(MassFit {
        m1,
        m2,
        m1_ci95: 1.96 * se(s22),
        m2_ci95: 1.96 * se(s11),
        residual_rms_n: (sse / rows as f64).sqrt(),
        force_rms_n: (c.u.iter().map(|u| u * u).sum::<f64>() / rows as f64).sqrt(),
        rows,
    })
}

/// Instrumental-variable least squares of `a1 m1 + a2 m2 = u` with the instruments `z1`, `z2`
/// (one value per row of `c`): `(Z^T X)^-1 Z^T u`. Sensor noise sits in the regressors and, fed
/// back by the law, in `u` too, which biases the plain least squares towards the controller's
/// masses; instruments built from an excitation the sensors never see (the identification's
/// multisine through the same kernel) are uncorrelated with that noise, so the estimate is
/// not biased by it. Intervals: `sigma^2 (Z^T X)^-1 Z^T Z (X^T Z)^-1`, inflated by `smooth`.
pub fn fit_masses_iv(
    c: &BalanceColumns,
    z1: &[f64],
    z2: &[f64],
    smooth: usize,
) -> Result<MassFit, IdentifyError> {
    let rows = c.u.len();
    if z1.len() != rows || z2.len() != rows {
        return Err(IdentifyError::Lengths {
            x1: rows,
            a2: z1.len(),
            u: z2.len(),
        });
    }
    if rows < MIN_ROWS {
        return Err(IdentifyError::TooFew {
            rows,
            need: MIN_ROWS,
        });
    }
    // A = Z^T X, b = Z^T u, G = Z^T Z.
    let (mut a, mut b, mut g) = ([[0.0f64; 2]; 2], [0.0f64; 2], [[0.0f64; 2]; 2]);
    for i in 0..rows {
        let z = [z1[i], z2[i]];
        let x = [c.a1[i], c.a2[i]];
        for r in 0..2 {
            for k in 0..2 {
                a[r][k] += z[r] * x[k];
                g[r][k] += z[r] * z[k];
            }
            b[r] += z[r] * c.u[i];
        }
    }
    let det = a[0][0] * a[1][1] - a[0][1] * a[1][0];
    let scale = (a[0][0].abs() + a[1][1].abs() + a[0][1].abs() + a[1][0].abs()).powi(2);
    if !(det.abs() > 1e-12 * scale) {
        return Err(IdentifyError::NotExcited(
            scale / det.abs().max(f64::MIN_POSITIVE),
        ));
    }
    let inv = [
        [a[1][1] / det, -a[0][1] / det],
        [-a[1][0] / det, a[0][0] / det],
    ];
    let m1 = inv[0][0] * b[0] + inv[0][1] * b[1];
    let m2 = inv[1][0] * b[0] + inv[1][1] * b[1];
    let sse: f64 = (0..rows)
        .map(|i| (c.u[i] - m1 * c.a1[i] - m2 * c.a2[i]).powi(2))
        .sum();
    let sigma2 = sse / (rows - 2) as f64 * smooth.max(1) as f64;
    // cov = sigma2 inv G inv^T
    let cov = |r: usize| {
        let mut v = 0.0;
        for p in 0..2 {
            for q in 0..2 {
                v += inv[r][p] * g[p][q] * inv[r][q];
            }
        }
        sigma2 * v
    };
    Ok(MassFit {
        m1,
        m2,
        m1_ci95: 1.96 * cov(0).sqrt(),
        m2_ci95: 1.96 * cov(1).sqrt(),
        residual_rms_n: (sse / rows as f64).sqrt(),
        force_rms_n: (c.u.iter().map(|u| u * u).sum::<f64>() / rows as f64).sqrt(),
        rows,
    })
}

/// A move's mass estimate judged against the controller's values (the drift watch).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MassCheck {
    pub m1_kg: f64,
    pub m1_ci95_kg: f64,
    pub m2_kg: f64,
    pub m2_ci95_kg: f64,
    /// RMS of the balance's force residual, N.
    pub residual_rms_n: f64,
    pub rows: usize,
    /// Estimate / controller's value - 1.
    pub m1_departure: f64,
    pub m2_departure: f64,
    /// `ok`, `model_drift` (an estimate departs by more than `drift_warn` and its interval is
    /// narrower than `drift_warn`, so the departure is not noise) or `inconclusive` (an interval
    /// too wide to tell, or a residual above [`MAX_RESIDUAL_FRACTION`] of the force: the
    /// balance does not hold on that record).
    pub verdict: MassVerdict,
    /// The masses that drifted: `m1`, `m2`.
    pub drifted: Vec<String>,
}

/// What a move's estimate says of the controller's masses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MassVerdict {
    Ok,
    ModelDrift,
    Inconclusive,
}

impl MassCheck {
    /// `fit` against the controller's `m1`, `m2` with the warning threshold `drift_warn`
    /// (a fraction). A mass drifted when `|estimate / value - 1| > drift_warn` and its 95 %
    /// half-width is below `drift_warn * value`.
    pub fn judge(fit: &MassFit, m1: f64, m2: f64, drift_warn: f64) -> Self {
        let dep = |est: f64, value: f64| est / value - 1.0;
        let (d1, d2) = (dep(fit.m1, m1), dep(fit.m2, m2));
        let precise1 = fit.m1_ci95 < drift_warn * m1;
        let precise2 = fit.m2_ci95 < drift_warn * m2;
        let mut drifted = Vec::new();
        if d1.abs() > drift_warn && precise1 {
            drifted.push("m1".to_string());
        }
        if d2.abs() > drift_warn && precise2 {
            drifted.push("m2".to_string());
        }
        let consistent = fit.residual_rms_n <= MAX_RESIDUAL_FRACTION * fit.force_rms_n;
        if !consistent {
            drifted.clear();
        }
        let verdict = if !consistent {
            MassVerdict::Inconclusive
        } else if !drifted.is_empty() {
            MassVerdict::ModelDrift
        } else if precise1 && precise2 {
            MassVerdict::Ok
        } else {
            MassVerdict::Inconclusive
        };
        Self {
            m1_kg: fit.m1,
            m1_ci95_kg: fit.m1_ci95,
            m2_kg: fit.m2,
            m2_ci95_kg: fit.m2_ci95,
            residual_rms_n: fit.residual_rms_n,
            rows: fit.rows,
            m1_departure: d1,
            m2_departure: d2,
            verdict,
            drifted,
        }
    }

    /// The larger departure of the masses that drifted (0 when none did).
    pub fn worst_departure(&self) -> f64 {
        let mut w: f64 = 0.0;
        for (name, d) in [("m1", self.m1_departure), ("m2", self.m2_departure)] {
            if self.drifted.iter().any(|n| n == name) && d.abs() > w.abs() {
                w = d;
            }
        }
        w
    }
}

/// [`balance_columns_sampled`] then [`fit_masses`].
pub fn identify_masses_sampled(
    x1: &[f64],
    a2: &[f64],
    u: &[f64],
    s: &Sampling,
) -> Result<MassFit, IdentifyError> {
    fit_masses(&balance_columns_sampled(x1, a2, u, s)?, s.smooth)
}

/// [`balance_columns`] then [`fit_masses`].
pub fn identify_masses(
    x1: &[f64],
    a2: &[f64],
    u: &[f64],
    dt: f64,
    smooth: usize,
) -> Result<MassFit, IdentifyError> {
    fit_masses(&balance_columns(x1, a2, u, dt, smooth)?, smooth)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_columns_give_the_masses_back() {
        // a1, a2 independent sinusoids; u from the balance itself.
        let (m1, m2) = (60.0, 45.0);
        let n = 500;
        let c = BalanceColumns {
            a1: (0..n).map(|i| (i as f64 * 0.07).sin()).collect(),
            a2: (0..n).map(|i| (i as f64 * 0.031).cos()).collect(),
            u: (0..n)
                .map(|i| m1 * (i as f64 * 0.07).sin() + m2 * (i as f64 * 0.031).cos())
                .collect(),
        };
        let f = fit_masses(&c, 1).unwrap();
        assert!(
            (f.m1 - m1).abs() < 1e-9 && (f.m2 - m2).abs() < 1e-9,
            "{f:?}"
        );
        assert!(f.residual_rms_n < 1e-9);
    }

    #[test]
    fn the_drift_verdict_needs_a_precise_estimate_that_explains_the_force() {
        let fit = |m1: f64, m2: f64, ci: f64, residual: f64| MassFit {
            m1,
            m2,
            m1_ci95: ci,
            m2_ci95: ci,
            residual_rms_n: residual,
            force_rms_n: 1000.0,
            rows: 1000,
        };
        let judge = |f: MassFit| MassCheck::judge(&f, 350.0, 46.0, 0.1);
        let drift = judge(fit(350.0, 34.5, 1.0, 10.0));
        assert_eq!(drift.verdict, MassVerdict::ModelDrift);
        assert_eq!(drift.drifted, vec!["m2".to_string()]);
        assert!((drift.worst_departure() + 0.25).abs() < 1e-12);
        assert_eq!(judge(fit(355.0, 47.0, 1.0, 10.0)).verdict, MassVerdict::Ok);
        // An interval as wide as the threshold cannot tell.
        assert_eq!(
            judge(fit(350.0, 34.5, 5.0, 10.0)).verdict,
            MassVerdict::Inconclusive
        );
        // A residual of 30 % of the force: the balance does not hold on that record.
        let spoiled = judge(fit(33.0, 230.0, 1.0, 300.0));
        assert_eq!(spoiled.verdict, MassVerdict::Inconclusive);
        assert!(spoiled.drifted.is_empty());
    }

    #[test]
    fn bad_records_are_refused_by_name() {
        let v = vec![0.0; 100];
        assert!(matches!(
            identify_masses(&v, &v[..99], &v, 1e-3, 1),
            Err(IdentifyError::Lengths { .. })
        ));
        assert_eq!(
            identify_masses(&v, &v, &v, 0.0, 1),
            Err(IdentifyError::Period(0.0))
        );
        assert_eq!(
            identify_masses(&v, &v, &v, 1e-3, 2),
            Err(IdentifyError::Smooth(2))
        );
        let mut nan = v.clone();
        nan[7] = f64::NAN;
        assert_eq!(
            identify_masses(&v, &nan, &v, 1e-3, 1),
            Err(IdentifyError::NonFinite {
                column: "a2",
                index: 7
            })
        );
        assert!(matches!(
            identify_masses(&v[..20], &v[..20], &v[..20], 1e-3, 1),
            Err(IdentifyError::TooFew { .. })
        ));
        // A record at rest excites nothing.
        assert!(matches!(
            identify_masses(&v, &v, &v, 1e-3, 1),
            Err(IdentifyError::NotExcited(_))
        ));
    }
}
