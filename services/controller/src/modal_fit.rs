//! Identification of the load mode of one flexible axis at one stroke point: its stiffness k and
//! damping c from a closed-loop multisine experiment, and the straight line k(x) through the
//! stroke points.
//!
//! Owns the excitation ([`Multisine`]), the nonparametric frequency response of the loop from its
//! record ([`estimate_frf`]), the parametric response of the linear model of [`crate::margin`]
//! ([`model_frf`]), the fit of (k, c) to the first by the second ([`fit_stiffness`]) and the line
//! through the stroke points ([`fit_line`]). Pure: no I/O, no clock, no simulation of the
//! nonlinear plant. It must not run the experiment nor decide what to do with the result (the
//! caller runs the loop, records r and a2_mes, and compares).
//!
//! # Experiment
//! The axis holds position under its law while a periodic force r_k is added to the law's
//! command u_k at the same sample: u_k + r_k acts over [t_k, t_(k+1)) (ZOH, no latency). The
//! output is the accelerometer's load acceleration a2_mes (realistic sensors: delayed by
//! `accel_delay_samples` whole samples, plus white noise). r and y must hold whole periods of
//! the periodic steady state: the load mode is lightly damped (time constant 1 / (zeta w), about
//! 1-2 s), so the caller drops the first periods after the excitation starts.
//!
//! # Excitation
//! `r_k = A sum_i cos(2 pi l_i k / N + phi_i)` over every FFT bin l_i of the period N in the band,
//! Schroeder phases `phi_i = -pi i (i + 1) / L` (L lines; a crest factor near 1.7 instead of
//! sqrt(2 L) for equal phases), `A = rms sqrt(2 / L)`.
//!
//! Level: with the realistic accelerometer (0.05 m/s^2 RMS) and 8 periods of 4096 samples,
//! 20 N RMS over 2-30 Hz leaves 17 of the 114 lines above a coherence of 0.8 under acceleration
//! feedback (52 under the industrial loop) and k within about +-0.13 %; 100 N leaves 83 (112),
//! k within about +-0.02 % (the tests' plant, 95 % intervals).
//!
//! # Frequency response
//! Each of the P >= 4 periods is transformed without a window (the excitation is periodic: no
//! leakage). On each line, with R_p, Y_p the bins of period p:
//!
//! ```text
//! H = mean Y / R,   var H = sum_p |Y_p - mean Y|^2 / ((P - 1) P |R|^2),
//! gamma^2 = |mean Y_p R_p*|^2 / (mean |R_p|^2 mean |Y_p|^2)   (= |mean Y|^2 / mean |Y|^2)
//! ```
//!
//! # Model
//! [`crate::margin::closed_loop_matrix`] at latency 0 gives `z_(k+1) = M z_k` with the plant
//! [x1, v1, x2, v2] first and u_(k-1) at index 4. The added force enters like the law's:
//! `z_(k+1) = M z_k + N r_k`, N = Gamma = int_0^Ts e^(A s) ds B on the plant rows and 1 at
//! index 4 (the stored command includes r_k). The output is the true load acceleration
//! `a2 = (k (x1 - x2) + c (v1 - v2)) / m2` on the plant rows (row C), `D` samples late:
//!
//! ```text
//! H(e^(j w Ts)) = C (e^(j w Ts) I - M)^(-1) N e^(-j w D Ts)
//! ```
//!
//! # Fit
//! k (constant at the point: `k0 = k`, `stiffness_slope = 0`) and c, with the masses, the
//! controller and the sensors of the base query fixed, minimise
//! `chi2 = sum_i |H_i - H_model,i|^2 / (var_i / 2)` over the lines of coherence >= the option's
//! minimum (real and imaginary parts: two residuals of variance var / 2 each). Start: a scan of k
//! over [0.2, 5] x the base's k (log grid), refined by golden section, c from the base; then
//! Levenberg-Marquardt on (ln k, ln c) with a central-difference Jacobian. 95 % intervals:
//! `cov = (J^T W J)^(-1) max(1, chi2 / dof)`, dof = 2 L - 2, half-width `1.96 sqrt(cov)`
//! mapped back by the delta method (`k_ci95 = 1.96 k sd(ln k)`).
//!
//! # Line
//! `k = k0 + g x` by weighted least squares (weights 1 / sigma_i^2, sigma_i = ci_i / 1.96),
//! covariance scaled by max(1, chi2 / (n - 2)), half-widths 1.96 sd. With the residual scaling
//! and few points a Student t quantile (n - 2 dof: 12.7 for 3 points, 3.18 for 5) would be the
//! stricter choice; 1.96 is kept so the intervals read like the per-point ones, and is exact
//! when the per-point intervals are right (chi2 / dof <= 1 and no scaling).

use crate::margin::{closed_loop_matrix, MarginQuery};
use ipc_types::PlantParams;
use nalgebra::{DMatrix, DVector};
use realfft::num_complex::Complex64;
use realfft::RealFftPlanner;
use std::f64::consts::PI;

/// Shortest excitation period accepted, samples.
pub const MIN_PERIOD_SAMPLES: usize = 64;
/// Fewest whole periods [`estimate_frf`] accepts (the variance needs P - 1 >= 3).
pub const MIN_PERIODS: usize = 4;
/// Fewest lines [`fit_stiffness`] fits (two parameters, two residuals a line).
pub const MIN_FIT_LINES: usize = 3;
/// Fewest stroke points [`fit_line`] fits.
pub const MIN_LINE_POINTS: usize = 3;
/// Damping floor of the fit's start, as a damping ratio of the base's mode.
pub const DAMPING_FLOOR_RATIO: f64 = 1e-3;
/// Two-sided 95 % quantile of the normal distribution.
pub const Z95: f64 = 1.96;

/// Why no excitation, response or fit could be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FitError {
    #[error("{field} = {value}: must be {limit}")]
    Invalid {
        field: &'static str,
        value: f64,
        limit: &'static str,
    },
    #[error("multisine band [{f_lo_hz}, {f_hi_hz}] Hz holds no FFT line (resolution {resolution_hz} Hz)")]
    NoLine {
        f_lo_hz: f64,
        f_hi_hz: f64,
        resolution_hz: f64,
    },
    #[error("r and y have {r} and {y} samples: they must be equal")]
    Lengths { r: usize, y: usize },
    #[error("{samples} samples are not whole periods of {period_samples}")]
    NotWholePeriods {
        samples: usize,
        period_samples: usize,
    },
    #[error("{periods} periods: at least {min} are needed")]
    TooFewPeriods { periods: usize, min: usize },
    #[error("sample {index} of {signal} is not finite")]
    NonFinite { signal: &'static str, index: usize },
    #[error("r carries no excitation on the line at {freq_hz} Hz")]
    NotExcited { freq_hz: f64 },
    #[error("{lines} lines with coherence >= {min_coherence}: at least {min} are needed")]
    TooFewLines {
        lines: usize,
        min: usize,
        min_coherence: f64,
    },
    #[error("the response has {freq} frequencies, {h} values, {var} variances and {coherence} coherences: they must be equal")]
    FrfLengths {
        freq: usize,
        h: usize,
        var: usize,
        coherence: usize,
    },
    #[error("the fit's normal matrix is singular at k = {k} N/m, c = {c} N s/m")]
    Singular { k: f64, c: f64 },
    #[error("x, k and k_ci95 have {x}, {k} and {ci} values: they must be equal")]
    LineLengths { x: usize, k: usize, ci: usize },
    #[error("{points} stroke points: at least {min} are needed")]
    TooFewPoints { points: usize, min: usize },
    #[error("all stroke points are at x = {x} m: the gradient is not defined")]
    SamePoint { x: f64 },
}

fn check(field: &'static str, value: f64, ok: bool, limit: &'static str) -> Result<(), FitError> {
    if ok && value.is_finite() {
        Ok(())
    } else {
        Err(FitError::Invalid {
            field,
            value,
            limit,
        })
    }
}

/// What [`Multisine::new`] builds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MultisineSpec {
    /// Period N, samples (>= [`MIN_PERIOD_SAMPLES`]).
    pub period_samples: usize,
    /// Sample rate, Hz.
    pub sample_rate_hz: f64,
    /// Band of the lines, Hz: 0 < f_lo < f_hi < Nyquist.
    pub f_lo_hz: f64,
    pub f_hi_hz: f64,
    /// RMS of the force, N.
    pub rms_n: f64,
}

impl Default for MultisineSpec {
    /// 4096 samples at 1 kHz, 2-30 Hz (the load mode is at 6-9 Hz), 20 N RMS.
    fn default() -> Self {
        Self {
            period_samples: 4096,
            sample_rate_hz: 1000.0,
            f_lo_hz: 2.0,
            f_hi_hz: 30.0,
            rms_n: 20.0,
        }
    }
}

/// A periodic Schroeder multisine (see the module doc), one period precomputed.
#[derive(Debug, Clone, PartialEq)]
pub struct Multisine {
    spec: MultisineSpec,
    lines: Vec<usize>,
    period: Vec<f64>,
    peak: f64,
}

impl Multisine {
    pub fn new(spec: MultisineSpec) -> Result<Self, FitError> {
        let n = spec.period_samples;
        if n < MIN_PERIOD_SAMPLES {
            return Err(FitError::Invalid {
                field: "multisine.period_samples",
                value: n as f64,
                limit: ">= 64",
            });
        }
        let fs = spec.sample_rate_hz;
        check("multisine.sample_rate_hz", fs, fs > 0.0, "> 0")?;
        let nyquist = fs / 2.0;
        let (lo, hi) = (spec.f_lo_hz, spec.f_hi_hz);
        check("multisine.f_lo_hz", lo, lo > 0.0, "> 0")?;
        check(
            "multisine.f_hi_hz",
            hi,
            hi < nyquist,
            "< the Nyquist frequency",
        )?;
        check("multisine.f_lo_hz", lo, lo < hi, "< f_hi_hz")?;
        check("multisine.rms_n", spec.rms_n, spec.rms_n > 0.0, "> 0")?;
        let df = fs / n as f64;
        let lines: Vec<usize> = (1..=(n - 1) / 2)
            .filter(|&l| (lo..=hi).contains(&(l as f64 * df)))
            .collect();
        if lines.is_empty() {
            return Err(FitError::NoLine {
                f_lo_hz: lo,
                f_hi_hz: hi,
                resolution_hz: df,
            });
        }
        let period = schroeder_period(n, &lines, spec.rms_n);
        let peak = period.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        Ok(Self {
            spec,
            lines,
            period,
            peak,
        })
    }

    /// The force at sample k, N (periodic in k).
    #[inline]
    pub fn value(&self, k: usize) -> f64 {
        self.period[k % self.period.len()]
    }

    /// One period, N.
    pub fn one_period(&self) -> &[f64] {
        &self.period
    }

    /// Largest |r_k|, N.
    pub fn peak(&self) -> f64 {
        self.peak
    }

    /// RMS, N (as requested).
    pub fn rms(&self) -> f64 {
        self.spec.rms_n
    }

    /// The excited FFT bins of one period, ascending.
    pub fn lines(&self) -> &[usize] {
        &self.lines
    }

    /// The frequencies of [`Self::lines`], Hz.
    pub fn freq_hz(&self) -> Vec<f64> {
        let df = self.spec.sample_rate_hz / self.spec.period_samples as f64;
        self.lines.iter().map(|&l| l as f64 * df).collect()
    }

    pub fn period_samples(&self) -> usize {
        self.spec.period_samples
    }

    pub fn spec(&self) -> &MultisineSpec {
        &self.spec
    }
}

/// One period of `A sum_i cos(2 pi l_i k / n + phi_i)` with Schroeder phases and RMS `rms`.
fn schroeder_period(n: usize, lines: &[usize], rms: f64) -> Vec<f64> {
    let count = lines.len() as f64;
    let amplitude = rms * (2.0 / count).sqrt();
    let phases: Vec<f64> = (0..lines.len())
        .map(|i| -PI * (i * (i + 1)) as f64 / count)
        .collect();
    (0..n)
        .map(|k| {
            let sum: f64 = lines
                .iter()
                .zip(&phases)
                .map(|(&l, &phi)| (2.0 * PI * ((l * k) % n) as f64 / n as f64 + phi).cos())
                .sum();
            amplitude * sum
        })
        .collect()
}

/// Frequency response measured on the lines of a multisine (see the module doc).
#[derive(Debug, Clone, PartialEq)]
pub struct Frf {
    /// Line frequencies, Hz.
    pub freq_hz: Vec<f64>,
    /// Y / R on each line, (m/s^2)/N.
    pub h: Vec<Complex64>,
    /// Variance of `h` (of the complex value: the sum of its real and imaginary parts').
    pub var: Vec<f64>,
    /// Coherence gamma^2, in [0, 1].
    pub coherence: Vec<f64>,
    /// Periods averaged.
    pub periods: usize,
}

/// Running sums of one line over the periods.
#[derive(Default, Clone)]
struct LineSums {
    y: Vec<Complex64>,
    r: Complex64,
    yr: Complex64,
    rr: f64,
    yy: f64,
}

/// The response of `y` to the excitation `r` of `ms`: both hold P >= 4 whole periods of the
/// steady state.
pub fn estimate_frf(ms: &Multisine, r: &[f64], y: &[f64]) -> Result<Frf, FitError> {
    let periods = whole_periods(ms.period_samples(), r, y)?;
    let n = ms.period_samples();
    let fft = RealFftPlanner::<f64>::new().plan_fft_forward(n);
    let mut input = fft.make_input_vec();
    let mut spec_r = fft.make_output_vec();
    let mut spec_y = fft.make_output_vec();
    let mut sums = vec![LineSums::default(); ms.lines().len()];
    for p in 0..periods {
        let span = p * n..(p + 1) * n;
        input.copy_from_slice(&r[span.clone()]);
        fft.process(&mut input, &mut spec_r)
            .expect("buffers from the plan");
        input.copy_from_slice(&y[span]);
        fft.process(&mut input, &mut spec_y)
            .expect("buffers from the plan");
        for (s, &l) in sums.iter_mut().zip(ms.lines()) {
            let (rl, yl) = (spec_r[l], spec_y[l]);
            s.y.push(yl);
            s.r += rl;
            s.yr += yl * rl.conj();
            s.rr += rl.norm_sqr();
            s.yy += yl.norm_sqr();
        }
    }
    let mut frf = Frf {
        freq_hz: ms.freq_hz(),
        h: Vec::with_capacity(sums.len()),
        var: Vec::with_capacity(sums.len()),
        coherence: Vec::with_capacity(sums.len()),
        periods,
    };
    for (s, &f) in sums.iter().zip(&frf.freq_hz) {
        let (h, var, coherence) = line_statistics(s, periods as f64);
        if !(h.re.is_finite() && h.im.is_finite()) {
            return Err(FitError::NotExcited { freq_hz: f });
        }
        frf.h.push(h);
        frf.var.push(var);
        frf.coherence.push(coherence);
    }
    Ok(frf)
}

/// (H, var H, gamma^2) of one line from its sums over `p` periods.
fn line_statistics(s: &LineSums, p: f64) -> (Complex64, f64, f64) {
    let r = s.r / p;
    let y_mean = s.y.iter().sum::<Complex64>() / p;
    let scatter: f64 = s.y.iter().map(|y| (y - y_mean).norm_sqr()).sum();
    let h = y_mean / r;
    let var = scatter / ((p - 1.0) * p * r.norm_sqr());
    let power = (s.rr / p) * (s.yy / p);
    let coherence = if power > 0.0 {
        ((s.yr / p).norm_sqr() / power).min(1.0)
    } else {
        0.0
    };
    (h, var, coherence)
}

/// Number of whole periods in r and y, after checking lengths and values.
fn whole_periods(n: usize, r: &[f64], y: &[f64]) -> Result<usize, FitError> {
    if r.len() != y.len() {
        return Err(FitError::Lengths {
            r: r.len(),
            y: y.len(),
        });
    }
    if !r.len().is_multiple_of(n) {
        return Err(FitError::NotWholePeriods {
            samples: r.len(),
            period_samples: n,
        });
    }
    let periods = r.len() / n;
    if periods < MIN_PERIODS {
        return Err(FitError::TooFewPeriods {
            periods,
            min: MIN_PERIODS,
        });
    }
    for (signal, v) in [("r", r), ("y", y)] {
        if let Some(index) = v.iter().position(|x| !x.is_finite()) {
            return Err(FitError::NonFinite { signal, index });
        }
    }
    Ok(periods)
}

/// The linear closed loop of a query with the added force as input and the measured load
/// acceleration as output (see the module doc): `z_(k+1) = M z_k + N r_k`,
/// `y_k = C z_(k-D)`.
#[derive(Debug, Clone, PartialEq)]
pub struct ExcitedLoop {
    /// M: [`crate::margin::closed_loop_matrix`] at latency 0.
    pub m: DMatrix<f64>,
    /// N: where the added force enters.
    pub input: DVector<f64>,
    /// C: the true load acceleration over the state.
    pub output: DVector<f64>,
    /// D: the accelerometer's delay, samples (0 for ideal sensors).
    pub output_delay_samples: usize,
    /// Sample period Ts, s.
    pub period_s: f64,
}

impl ExcitedLoop {
    /// The loop of `q` linearised at load position `x0`.
    pub fn new(q: &MarginQuery, x0: f64) -> Self {
        let m = closed_loop_matrix(q, x0, 0.0);
        let n = m.nrows();
        let period_s = q.controller.period();
        let (a, b) = crate::margin::plant_matrices(&q.plant, x0);
        let (_, gamma) = crate::margin::zoh(&a, &b, period_s);
        let mut input = DVector::zeros(n);
        input.rows_mut(0, 4).copy_from(&gamma);
        input[4] = 1.0;
        let mut output = DVector::zeros(n);
        output.rows_mut(0, 4).copy_from(&a.row(3).transpose());
        let output_delay_samples = q.sensors.accel_lag_samples();
        Self {
            m,
            input,
            output,
            output_delay_samples,
            period_s,
        }
    }

    /// H(e^(j w Ts)) at `freq_hz`, (m/s^2)/N.
    pub fn response(&self, freq_hz: f64) -> Complex64 {
        let w_ts = 2.0 * PI * freq_hz * self.period_s;
        let z = Complex64::from_polar(1.0, w_ts);
        let n = self.m.nrows();
        let shifted = DMatrix::from_fn(n, n, |i, j| {
            let diagonal = if i == j { z } else { Complex64::new(0.0, 0.0) };
            diagonal - self.m[(i, j)]
        });
        let rhs = self.input.map(|x| Complex64::new(x, 0.0));
        let Some(x) = shifted.lu().solve(&rhs) else {
            return Complex64::new(f64::NAN, f64::NAN);
        };
        let c_x: Complex64 = self.output.iter().zip(x.iter()).map(|(c, x)| x * *c).sum();
        c_x * Complex64::from_polar(1.0, -w_ts * self.output_delay_samples as f64)
    }
}

/// The closed-loop response r -> a2_mes of `q` at `x0` on each frequency (see the module doc).
pub fn model_frf(q: &MarginQuery, x0: f64, freq_hz: &[f64]) -> Vec<Complex64> {
    let lp = ExcitedLoop::new(q, x0);
    freq_hz.iter().map(|&f| lp.response(f)).collect()
}

/// Settings of [`fit_stiffness`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitOptions {
    /// Lines of lower coherence are not used.
    pub min_coherence: f64,
    /// Points of the start's log scan of k.
    pub scan_points: usize,
    /// The scan covers [low, high] x the base's k.
    pub scan_low_factor: f64,
    pub scan_high_factor: f64,
    /// Levenberg-Marquardt iterations at most.
    pub max_iterations: usize,
    /// The standard deviation of a line is at least this fraction of |H| (noise-free records
    /// have var = 0).
    pub sigma_floor_rel: f64,
}

impl Default for FitOptions {
    fn default() -> Self {
        Self {
            min_coherence: 0.8,
            scan_points: 80,
            scan_low_factor: 0.2,
            scan_high_factor: 5.0,
            max_iterations: 100,
            sigma_floor_rel: 1e-6,
        }
    }
}

impl FitOptions {
    fn validate(&self) -> Result<(), FitError> {
        let c = self.min_coherence;
        check(
            "fit.min_coherence",
            c,
            (0.0..=1.0).contains(&c),
            "in [0, 1]",
        )?;
        let n = self.scan_points as f64;
        check("fit.scan_points", n, self.scan_points >= 2, ">= 2")?;
        let lo = self.scan_low_factor;
        check("fit.scan_low_factor", lo, lo > 0.0, "> 0")?;
        let hi = self.scan_high_factor;
        check("fit.scan_high_factor", hi, hi > lo, "> scan_low_factor")?;
        let it = self.max_iterations as f64;
        check("fit.max_iterations", it, self.max_iterations >= 1, ">= 1")?;
        let s = self.sigma_floor_rel;
        check("fit.sigma_floor_rel", s, s >= 0.0, ">= 0")
    }
}

/// The load mode fitted at one stroke point.
#[derive(Debug, Clone, PartialEq)]
pub struct StiffnessFit {
    /// Stiffness, N/m, and the half-width of its 95 % interval.
    pub k: f64,
    pub k_ci95: f64,
    /// Damping, N s/m, and the half-width of its 95 % interval.
    pub c: f64,
    pub c_ci95: f64,
    /// chi2 / (2 L - 2): about 1 when the model explains the data down to its noise.
    pub chi2_per_dof: f64,
    /// Lines L used (coherence >= the option's minimum).
    pub lines_used: usize,
    /// sqrt(k / m2) / 2 pi, Hz: the load mode on a motor held still.
    pub natural_frequency_hz: f64,
    /// Damping ratio of the two-mass mode, c / (2 sqrt(k meq)).
    pub damping_ratio: f64,
    /// sqrt(sum |H - H_model|^2 / sum |H|^2) over the lines used.
    pub residual_rel_rms: f64,
    /// Levenberg-Marquardt iterations run.
    pub iterations: usize,
    /// The model's response at the fit on every line of the measured response (for plots).
    pub model_h: Vec<Complex64>,
}

/// `base` with its plant's stiffness constant at `k` and its damping `c`.
pub fn query_with(base: &MarginQuery, k: f64, c: f64) -> MarginQuery {
    MarginQuery {
        plant: PlantParams {
            k0: k,
            stiffness_slope: 0.0,
            c,
            ..base.plant
        },
        ..*base
    }
}

/// The lines a fit uses and their weights.
struct Problem<'a> {
    base: &'a MarginQuery,
    x0: f64,
    freq_hz: Vec<f64>,
    h: Vec<Complex64>,
    /// Standard deviation of the real and of the imaginary part.
    sigma: Vec<f64>,
}

impl Problem<'_> {
    /// Weighted residuals at theta = (ln k, ln c): re and im of each line.
    fn residuals(&self, theta: [f64; 2]) -> Vec<f64> {
        let q = query_with(self.base, theta[0].exp(), theta[1].exp());
        let model = model_frf(&q, self.x0, &self.freq_hz);
        let mut out = Vec::with_capacity(2 * model.len());
        for ((h, m), s) in self.h.iter().zip(&model).zip(&self.sigma) {
            let e = h - m;
            out.push(e.re / s);
            out.push(e.im / s);
        }
        out
    }

    fn chi2(&self, theta: [f64; 2]) -> f64 {
        let c = self.residuals(theta).iter().map(|r| r * r).sum::<f64>();
        if c.is_nan() {
            f64::INFINITY
        } else {
            c
        }
    }

    /// Central-difference Jacobian of the weighted residuals, columns (ln k, ln c).
    fn jacobian(&self, theta: [f64; 2]) -> [Vec<f64>; 2] {
        const STEP: f64 = 1e-5;
        let column = |j: usize| {
            let (mut plus, mut minus) = (theta, theta);
            plus[j] += STEP;
            minus[j] -= STEP;
            let (rp, rm) = (self.residuals(plus), self.residuals(minus));
            rp.iter()
                .zip(&rm)
                .map(|(p, m)| (p - m) / (2.0 * STEP))
                .collect()
        };
        [column(0), column(1)]
    }
}

/// Fits k and c of the load mode at `x0` to `frf`, everything else from `base` (see the module
/// doc).
pub fn fit_stiffness(
    frf: &Frf,
    base: &MarginQuery,
    x0: f64,
    opts: &FitOptions,
) -> Result<StiffnessFit, FitError> {
    opts.validate()?;
    let k_base = base.plant.stiffness(x0);
    check("plant stiffness at x0", k_base, k_base > 0.0, "> 0")?;
    check("plant.m2", base.plant.m2, base.plant.m2 > 0.0, "> 0")?;
    let problem = select_lines(frf, base, x0, opts)?;
    let c_floor = DAMPING_FLOOR_RATIO * 2.0 * (k_base * base.plant.meq()).sqrt();
    let ln_c0 = base.plant.c.max(c_floor).ln();
    let ln_k0 = scan_stiffness(&problem, k_base.ln(), ln_c0, opts);
    let (theta, iterations) = levenberg_marquardt(&problem, [ln_k0, ln_c0], opts.max_iterations);
    summarise(&problem, frf, theta, iterations)
}

/// The lines of coherence >= the minimum, with sigma = sqrt(var / 2) floored.
fn select_lines<'a>(
    frf: &Frf,
    base: &'a MarginQuery,
    x0: f64,
    opts: &FitOptions,
) -> Result<Problem<'a>, FitError> {
    let n = frf.freq_hz.len();
    if frf.h.len() != n || frf.var.len() != n || frf.coherence.len() != n {
        return Err(FitError::FrfLengths {
            freq: n,
            h: frf.h.len(),
            var: frf.var.len(),
            coherence: frf.coherence.len(),
        });
    }
    let mut p = Problem {
        base,
        x0,
        freq_hz: Vec::new(),
        h: Vec::new(),
        sigma: Vec::new(),
    };
    for i in 0..frf.h.len() {
        let floor = opts.sigma_floor_rel * frf.h[i].norm();
        let sigma = (frf.var[i] / 2.0).sqrt().max(floor);
        if frf.coherence[i] >= opts.min_coherence && sigma > 0.0 && sigma.is_finite() {
            p.freq_hz.push(frf.freq_hz[i]);
            p.h.push(frf.h[i]);
            p.sigma.push(sigma);
        }
    }
    if p.h.len() < MIN_FIT_LINES {
        return Err(FitError::TooFewLines {
            lines: p.h.len(),
            min: MIN_FIT_LINES,
            min_coherence: opts.min_coherence,
        });
    }
    Ok(p)
}

/// ln k of the lowest chi2 on the log grid at damping e^ln_c, refined by golden section
/// between the best point's neighbours.
fn scan_stiffness(p: &Problem, ln_k_base: f64, ln_c: f64, opts: &FitOptions) -> f64 {
    let lo = ln_k_base + opts.scan_low_factor.ln();
    let step = (opts.scan_high_factor / opts.scan_low_factor).ln() / (opts.scan_points - 1) as f64;
    let cost = |ln_k: f64| p.chi2([ln_k, ln_c]);
    let best = (0..opts.scan_points)
        .map(|i| (cost(lo + i as f64 * step), i))
        .fold((f64::INFINITY, 0), |a, b| if b.0 < a.0 { b } else { a })
        .1;
    let centre = lo + best as f64 * step;
    golden_section(cost, centre - step, centre + step, 40)
}

/// The minimum of a unimodal `f` on [a, b] after `iterations` golden-section steps.
fn golden_section(f: impl Fn(f64) -> f64, mut a: f64, mut b: f64, iterations: usize) -> f64 {
    let ratio = (5f64.sqrt() - 1.0) / 2.0;
    let mut x1 = b - ratio * (b - a);
    let mut x2 = a + ratio * (b - a);
    let (mut f1, mut f2) = (f(x1), f(x2));
    for _ in 0..iterations {
        if f1 <= f2 {
            b = x2;
            x2 = x1;
            f2 = f1;
            x1 = b - ratio * (b - a);
            f1 = f(x1);
        } else {
            a = x1;
            x1 = x2;
            f1 = f2;
            x2 = a + ratio * (b - a);
            f2 = f(x2);
        }
    }
    if f1 <= f2 {
        x1
    } else {
        x2
    }
}

/// J^T J and J^T r of the two-column Jacobian `j` and the residuals `r`.
fn normal_equations(j: &[Vec<f64>; 2], r: &[f64]) -> ([[f64; 2]; 2], [f64; 2]) {
    let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
    let jtj = [
        [dot(&j[0], &j[0]), dot(&j[0], &j[1])],
        [dot(&j[1], &j[0]), dot(&j[1], &j[1])],
    ];
    (jtj, [dot(&j[0], r), dot(&j[1], r)])
}

/// Solves the 2x2 system a x = b; None if singular.
fn solve2(a: [[f64; 2]; 2], b: [f64; 2]) -> Option<[f64; 2]> {
    let det = a[0][0] * a[1][1] - a[0][1] * a[1][0];
    let scale = a[0][0].abs() * a[1][1].abs();
    if !(det.is_finite() && det.abs() > 1e-14 * scale && scale > 0.0) {
        return None;
    }
    Some([
        (b[0] * a[1][1] - a[0][1] * b[1]) / det,
        (a[0][0] * b[1] - a[1][0] * b[0]) / det,
    ])
}

/// Levenberg-Marquardt (Marquardt's diagonal scaling) on theta; returns the minimum found and
/// the iterations run.
fn levenberg_marquardt(
    p: &Problem,
    mut theta: [f64; 2],
    max_iterations: usize,
) -> ([f64; 2], usize) {
    const MAX_STEP: f64 = 0.5;
    let mut r = p.residuals(theta);
    let mut cost: f64 = r.iter().map(|x| x * x).sum();
    let mut lambda = 1e-3;
    for iteration in 1..=max_iterations {
        let (jtj, jtr) = normal_equations(&p.jacobian(theta), &r);
        let mut improved = None;
        while lambda < 1e12 {
            let damped = [
                [jtj[0][0] * (1.0 + lambda), jtj[0][1]],
                [jtj[1][0], jtj[1][1] * (1.0 + lambda)],
            ];
            let Some(step) = solve2(damped, [-jtr[0], -jtr[1]]) else {
                lambda *= 4.0;
                continue;
            };
            let scale = (MAX_STEP / step[0].abs().max(step[1].abs())).min(1.0);
            let next = [theta[0] + scale * step[0], theta[1] + scale * step[1]];
            let r_next = p.residuals(next);
            let cost_next: f64 = r_next.iter().map(|x| x * x).sum();
            if cost_next < cost {
                improved = Some((
                    next,
                    r_next,
                    cost_next,
                    scale * step[0].abs().max(step[1].abs()),
                ));
                lambda = (lambda / 3.0).max(1e-12);
                break;
            }
            lambda *= 4.0;
        }
        let Some((next, r_next, cost_next, step)) = improved else {
            return (theta, iteration);
        };
        let gain = cost - cost_next;
        theta = next;
        r = r_next;
        cost = cost_next;
        if step < 1e-10 || gain <= 1e-14 * cost {
            return (theta, iteration);
        }
    }
    (theta, max_iterations)
}

/// The fit's result at theta with its intervals.
fn summarise(
    p: &Problem,
    frf: &Frf,
    theta: [f64; 2],
    iterations: usize,
) -> Result<StiffnessFit, FitError> {
    let (k, c) = (theta[0].exp(), theta[1].exp());
    let r = p.residuals(theta);
    let chi2: f64 = r.iter().map(|x| x * x).sum();
    let dof = (r.len() - 2) as f64;
    let (jtj, _) = normal_equations(&p.jacobian(theta), &r);
    let det = jtj[0][0] * jtj[1][1] - jtj[0][1] * jtj[1][0];
    if !(det.is_finite() && det > 0.0) {
        return Err(FitError::Singular { k, c });
    }
    let scale = (chi2 / dof).max(1.0);
    let var_ln_k = jtj[1][1] / det * scale;
    let var_ln_c = jtj[0][0] / det * scale;
    let q = query_with(p.base, k, c);
    let model_h = model_frf(&q, p.x0, &frf.freq_hz);
    let fitted = model_frf(&q, p.x0, &p.freq_hz);
    let err: f64 =
        p.h.iter()
            .zip(&fitted)
            .map(|(h, m)| (h - m).norm_sqr())
            .sum();
    let power: f64 = p.h.iter().map(|h| h.norm_sqr()).sum();
    let plant = &q.plant;
    Ok(StiffnessFit {
        k,
        k_ci95: Z95 * k * var_ln_k.sqrt(),
        c,
        c_ci95: Z95 * c * var_ln_c.sqrt(),
        chi2_per_dof: chi2 / dof,
        lines_used: p.h.len(),
        natural_frequency_hz: (k / plant.m2).sqrt() / (2.0 * PI),
        damping_ratio: c / (2.0 * (k * plant.meq()).sqrt()),
        residual_rel_rms: (err / power).sqrt(),
        iterations,
        model_h,
    })
}

/// A straight line k = k0 + g x through the stroke points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LineFit {
    /// k at x = 0, N/m, and the half-width of its 95 % interval.
    pub k0: f64,
    pub k0_ci95: f64,
    /// dk/dx, N/m^2, and the half-width of its 95 % interval.
    pub gradient: f64,
    pub gradient_ci95: f64,
    /// chi2 / (n - 2).
    pub chi2_per_dof: f64,
}

/// Weighted least-squares line through (x_i, k_i) with 95 % half-widths `k_ci95` (see the
/// module doc).
pub fn fit_line(x: &[f64], k: &[f64], k_ci95: &[f64]) -> Result<LineFit, FitError> {
    check_line_inputs(x, k, k_ci95)?;
    let w: Vec<f64> = k_ci95.iter().map(|ci| (Z95 / ci).powi(2)).collect();
    let sum = |f: &dyn Fn(usize) -> f64| (0..x.len()).map(f).sum::<f64>();
    let s = sum(&|i| w[i]);
    let sx = sum(&|i| w[i] * x[i]);
    let sxx = sum(&|i| w[i] * x[i] * x[i]);
    let sy = sum(&|i| w[i] * k[i]);
    let sxy = sum(&|i| w[i] * x[i] * k[i]);
    let det = s * sxx - sx * sx;
    if det.is_nan() || det <= 1e-12 * s * sxx {
        return Err(FitError::SamePoint { x: x[0] });
    }
    let gradient = (s * sxy - sx * sy) / det;
    let k0 = (sxx * sy - sx * sxy) / det;
    let chi2 = sum(&|i| w[i] * (k[i] - k0 - gradient * x[i]).powi(2));
    let chi2_per_dof = chi2 / (x.len() - 2) as f64;
    let scale = chi2_per_dof.max(1.0);
    Ok(LineFit {
        k0,
        k0_ci95: Z95 * (sxx / det * scale).sqrt(),
        gradient,
        gradient_ci95: Z95 * (s / det * scale).sqrt(),
        chi2_per_dof,
    })
}

fn check_line_inputs(x: &[f64], k: &[f64], k_ci95: &[f64]) -> Result<(), FitError> {
    if x.len() != k.len() || x.len() != k_ci95.len() {
        return Err(FitError::LineLengths {
            x: x.len(),
            k: k.len(),
            ci: k_ci95.len(),
        });
    }
    if x.len() < MIN_LINE_POINTS {
        return Err(FitError::TooFewPoints {
            points: x.len(),
            min: MIN_LINE_POINTS,
        });
    }
    for i in 0..x.len() {
        check("line x", x[i], true, "finite")?;
        check("line k", k[i], true, "finite")?;
        check("line k_ci95", k_ci95[i], k_ci95[i] > 0.0, "> 0")?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::laws::{Law, Measurement, Reference};
    use crate::velocity::VelocityEstimator;
    use ipc_types::{ControllerParams, LawKind, SensorParams};
    use proptest::prelude::*;

    /// Small deterministic generator: SplitMix64 and Box-Muller.
    struct Gauss(u64);

    impl Gauss {
        fn uniform(&mut self) -> f64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^= z >> 31;
            ((z >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        }

        fn normal(&mut self) -> f64 {
            let (u1, u2) = (self.uniform(), self.uniform());
            (-2.0 * u1.ln()).sqrt() * (2.0 * PI * u2).cos()
        }
    }

    fn realistic() -> SensorParams {
        SensorParams {
            model: ipc_types::SensorModel::Realistic,
            ..SensorParams::default()
        }
    }

    fn query(law: LawKind, plant: PlantParams, sensors: SensorParams) -> MarginQuery {
        MarginQuery {
            plant,
            controller: ControllerParams {
                law,
                ..ControllerParams::default()
            },
            sensors,
            law,
        }
    }

    /// The plant of the fit tests: constant stiffness k, damping ratio zeta of the mode.
    fn plant(m1: f64, m2: f64, k: f64, zeta: f64) -> PlantParams {
        let p = PlantParams {
            m1,
            m2,
            k0: k,
            stiffness_slope: 0.0,
            ..PlantParams::default()
        };
        PlantParams {
            c: 2.0 * zeta * (k * p.meq()).sqrt(),
            ..p
        }
    }

    fn multisine(period_samples: usize, rms_n: f64) -> Multisine {
        Multisine::new(MultisineSpec {
            period_samples,
            rms_n,
            ..MultisineSpec::default()
        })
        .unwrap()
    }

    fn rel(a: Complex64, b: Complex64) -> f64 {
        (a - b).norm() / b.norm()
    }

    fn matvec(m: &[f64], n: usize, z: &[f64], out: &mut [f64]) {
        for (i, o) in out.iter_mut().enumerate() {
            *o = m[i * n..(i + 1) * n]
                .iter()
                .zip(z)
                .map(|(a, b)| a * b)
                .sum();
        }
    }

    /// Noise on the accelerometer: its RMS, its seed and the gain with which the law feeds it
    /// back into the force (m2h for acceleration feedback, 0 for the industrial loop).
    struct Noise {
        rms: f64,
        seed: u64,
        feedback: f64,
    }

    /// `periods` whole periods of (r, y) of the linear loop `lp` driven by `ms`, from its
    /// periodic steady state (so no transient), plus `noise` (one period of warm-up for it).
    fn simulate(
        lp: &ExcitedLoop,
        ms: &Multisine,
        periods: usize,
        noise: Option<Noise>,
    ) -> (Vec<f64>, Vec<f64>) {
        let n = lp.m.nrows();
        let len = ms.period_samples();
        let m: Vec<f64> = (0..n * n).map(|i| lp.m[(i / n, i % n)]).collect();
        let step = |z: &[f64], force: f64, out: &mut [f64]| {
            matvec(&m, n, z, out);
            for (o, b) in out.iter_mut().zip(lp.input.iter()) {
                *o += b * force;
            }
        };
        // z_ss = (I - M^N)^-1 z_N(0): the state after a period from rest, made periodic.
        let (mut z, mut next) = (vec![0.0; n], vec![0.0; n]);
        for k in 0..len {
            step(&z, ms.value(k), &mut next);
            std::mem::swap(&mut z, &mut next);
        }
        let mut m_n = DMatrix::<f64>::identity(n, n);
        for _ in 0..len {
            m_n = &lp.m * m_n;
        }
        let periodic = (DMatrix::identity(n, n) - m_n)
            .lu()
            .solve(&DVector::from_column_slice(&z))
            .unwrap();
        let mut z: Vec<f64> = periodic.iter().copied().collect();
        let d = lp.output_delay_samples;
        let warm = if noise.is_some() { len } else { 0 };
        let mut gauss = noise.as_ref().map(|n| Gauss(n.seed));
        let mut history = vec![0.0; d + 1];
        let (mut r, mut y) = (Vec::new(), Vec::new());
        for k in 0..warm + periods * len {
            history.rotate_right(1);
            history[0] = lp.output.iter().zip(&z).map(|(c, x)| c * x).sum();
            let a2 = history[d];
            let e = match (&noise, gauss.as_mut()) {
                (Some(nz), Some(g)) => nz.rms * g.normal(),
                _ => 0.0,
            };
            let feedback = noise.as_ref().map_or(0.0, |nz| nz.feedback);
            step(&z, ms.value(k) + feedback * e, &mut next);
            std::mem::swap(&mut z, &mut next);
            if k >= warm {
                r.push(ms.value(k));
                y.push(a2 + e);
            }
        }
        if warm == 0 {
            // The first d outputs are of the periodic past: the same as the last period's.
            for i in 0..d {
                y[i] = y[(periods - 1) * len + i];
            }
        }
        (r, y)
    }

    #[test]
    fn multisine_is_periodic_with_energy_only_on_its_lines_and_the_requested_rms() {
        let ms = multisine(4096, 25.0);
        let n = ms.period_samples();
        assert!(ms.lines().len() > 100, "{} lines", ms.lines().len());
        let f = ms.freq_hz();
        assert!(f[0] >= 2.0 && *f.last().unwrap() <= 30.0);
        for k in [0, 17, 4095, 10_000] {
            assert_eq!(ms.value(k), ms.value(k + n));
        }
        let p = ms.one_period();
        let rms = (p.iter().map(|x| x * x).sum::<f64>() / n as f64).sqrt();
        assert!((rms - 25.0).abs() < 1e-9 * 25.0, "rms {rms}");
        let crest = ms.peak() / rms;
        assert!(crest < 2.5, "crest factor {crest}");
        let fft = RealFftPlanner::<f64>::new().plan_fft_forward(n);
        let mut input = p.to_vec();
        let mut spectrum = fft.make_output_vec();
        fft.process(&mut input, &mut spectrum).unwrap();
        let line_amplitude = 25.0 * (2.0 / ms.lines().len() as f64).sqrt() * n as f64 / 2.0;
        for (l, x) in spectrum.iter().enumerate() {
            if ms.lines().contains(&l) {
                assert!((x.norm() - line_amplitude).abs() < 1e-9 * line_amplitude);
            } else {
                assert!(x.norm() < 1e-9 * line_amplitude, "bin {l}: {}", x.norm());
            }
        }
        eprintln!(
            "multisine: {} lines {:.3}-{:.3} Hz, crest factor {crest:.3}",
            ms.lines().len(),
            f[0],
            f.last().unwrap()
        );
    }

    #[test]
    fn multisine_refuses_what_it_cannot_build() {
        let ok = MultisineSpec::default();
        let bad = |s: MultisineSpec| Multisine::new(s).unwrap_err();
        let invalid = |e: FitError| match e {
            FitError::Invalid { field, .. } => field,
            other => panic!("{other}"),
        };
        let s = MultisineSpec {
            period_samples: 32,
            ..ok
        };
        assert_eq!(invalid(bad(s)), "multisine.period_samples");
        let s = MultisineSpec { f_lo_hz: 0.0, ..ok };
        assert_eq!(invalid(bad(s)), "multisine.f_lo_hz");
        let s = MultisineSpec {
            f_hi_hz: 500.0,
            ..ok
        };
        assert_eq!(invalid(bad(s)), "multisine.f_hi_hz");
        let s = MultisineSpec {
            f_lo_hz: 30.0,
            f_hi_hz: 20.0,
            ..ok
        };
        assert_eq!(invalid(bad(s)), "multisine.f_lo_hz");
        let s = MultisineSpec { rms_n: 0.0, ..ok };
        assert_eq!(invalid(bad(s)), "multisine.rms_n");
        let s = MultisineSpec {
            f_lo_hz: 2.01,
            f_hi_hz: 2.02,
            ..ok
        };
        assert!(matches!(bad(s), FitError::NoLine { .. }));
        let e = bad(MultisineSpec { rms_n: -1.0, ..ok });
        assert!(e.to_string().contains("multisine.rms_n = -1"), "{e}");
    }

    /// y = B(q^-1) / A(q^-1) r with a lightly damped resonance (poles at radius 0.99), and its
    /// response on the unit circle.
    const FILTER_B: [f64; 3] = [0.3, -0.1, 0.05];
    const FILTER_A: [f64; 3] = [1.0, -1.96 * 0.99, 0.99 * 0.99];

    fn filter(r: &[f64]) -> Vec<f64> {
        let mut y = vec![0.0; r.len()];
        for k in 0..r.len() {
            let mut acc = 0.0;
            for (i, b) in FILTER_B.iter().enumerate() {
                if k >= i {
                    acc += b * r[k - i];
                }
            }
            for (i, a) in FILTER_A.iter().enumerate().skip(1) {
                if k >= i {
                    acc -= a * y[k - i];
                }
            }
            y[k] = acc;
        }
        y
    }

    fn filter_response(w: f64) -> Complex64 {
        let poly = |c: &[f64]| -> Complex64 {
            c.iter()
                .enumerate()
                .map(|(i, &x)| Complex64::from_polar(x, -w * i as f64))
                .sum()
        };
        poly(&FILTER_B) / poly(&FILTER_A)
    }

    /// r and the filtered y over `periods` periods after a first one dropped.
    fn filtered_record(ms: &Multisine, periods: usize) -> (Vec<f64>, Vec<f64>) {
        let n = ms.period_samples();
        let r: Vec<f64> = (0..(periods + 1) * n).map(|k| ms.value(k)).collect();
        let y = filter(&r);
        (r[n..].to_vec(), y[n..].to_vec())
    }

    #[test]
    fn estimate_frf_recovers_an_exact_filter_with_unit_coherence() {
        let ms = multisine(4096, 10.0);
        let (r, y) = filtered_record(&ms, 4);
        let frf = estimate_frf(&ms, &r, &y).unwrap();
        assert_eq!(frf.periods, 4);
        let mut worst: f64 = 0.0;
        for (i, &l) in ms.lines().iter().enumerate() {
            let exact = filter_response(2.0 * PI * l as f64 / 4096.0);
            worst = worst.max(rel(frf.h[i], exact));
            assert!(
                (frf.coherence[i] - 1.0).abs() < 1e-12,
                "{}",
                frf.coherence[i]
            );
        }
        assert!(worst < 1e-9, "worst relative error {worst:.3e}");
    }

    #[test]
    fn estimate_frf_refuses_records_it_cannot_average() {
        let ms = multisine(64, 1.0);
        let ms = Multisine::new(MultisineSpec {
            f_lo_hz: 20.0,
            f_hi_hz: 200.0,
            ..*ms.spec()
        })
        .unwrap();
        let r = vec![0.0; 64 * 4];
        assert_eq!(
            estimate_frf(&ms, &r, &r[1..]),
            Err(FitError::Lengths { r: 256, y: 255 })
        );
        assert_eq!(
            estimate_frf(&ms, &r[1..], &r[1..]),
            Err(FitError::NotWholePeriods {
                samples: 255,
                period_samples: 64
            })
        );
        assert_eq!(
            estimate_frf(&ms, &r[64..], &r[64..]),
            Err(FitError::TooFewPeriods { periods: 3, min: 4 })
        );
        let mut y = r.clone();
        y[70] = f64::NAN;
        assert_eq!(
            estimate_frf(&ms, &r, &y),
            Err(FitError::NonFinite {
                signal: "y",
                index: 70
            })
        );
        assert!(matches!(
            estimate_frf(&ms, &r, &r),
            Err(FitError::NotExcited { .. })
        ));
    }

    #[test]
    fn the_variance_estimate_matches_the_scatter_over_seeds() {
        let ms = multisine(1024, 10.0);
        let (r, y) = filtered_record(&ms, 4);
        let (seeds, sigma) = (200, 0.5);
        let (mut scatter, mut estimated) = (0.0, 0.0);
        for seed in 0..seeds {
            let mut g = Gauss(seed);
            let noisy: Vec<f64> = y.iter().map(|v| v + sigma * g.normal()).collect();
            let frf = estimate_frf(&ms, &r, &noisy).unwrap();
            for (i, &l) in ms.lines().iter().enumerate() {
                let exact = filter_response(2.0 * PI * l as f64 / 1024.0);
                scatter += (frf.h[i] - exact).norm_sqr();
                estimated += frf.var[i];
            }
        }
        let ratio = scatter / estimated;
        eprintln!("observed / estimated variance of H: {ratio:.3}");
        assert!((1.0 / 1.5..1.5).contains(&ratio), "{ratio}");
    }

    /// The loop of `q` driven by a step of `force` from rest, simulated with the crate's law,
    /// velocity estimator and an RK4 plant (40 substeps a sample): the measured a2 of each
    /// sample.
    fn direct_step_response(q: &MarginQuery, force: f64, samples: usize) -> Vec<f64> {
        let ts = q.controller.period();
        let (a, b) = crate::margin::plant_matrices(&q.plant, 0.0);
        let deriv = |p: &DVector<f64>, u: f64| &a * p + &b * u;
        let mut law = Law::new(q.law, &q.controller);
        let mut velocity =
            VelocityEstimator::new(q.sensors.model, q.sensors.velocity_cutoff_hz, ts);
        let delay = q.sensors.accel_lag_samples();
        let mut line = vec![0.0; delay + 1];
        let mut p = DVector::zeros(4);
        let mut out = Vec::with_capacity(samples);
        for _ in 0..samples {
            line.rotate_right(1);
            line[0] = a.row(3).dot(&p.transpose());
            let m = Measurement {
                x1: p[0],
                v1: velocity.update(p[0], p[1], true),
                a2: line[delay],
            };
            out.push(m.a2);
            let u = law.step(&Reference::default(), &m) + force;
            let h = ts / 40.0;
            for _ in 0..40 {
                let k1 = deriv(&p, u);
                let k2 = deriv(&(&p + &k1 * (h / 2.0)), u);
                let k3 = deriv(&(&p + &k2 * (h / 2.0)), u);
                let k4 = deriv(&(&p + &k3 * h), u);
                p += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
            }
        }
        out
    }

    /// The same step response from z_(k+1) = M z_k + N r_k, y_k = C z_(k-D).
    fn model_step_response(lp: &ExcitedLoop, force: f64, samples: usize) -> Vec<f64> {
        let n = lp.m.nrows();
        let mut z = DVector::zeros(n);
        let mut outputs = Vec::with_capacity(samples);
        for _ in 0..samples {
            outputs.push(lp.output.dot(&z));
            z = &lp.m * z + &lp.input * force;
        }
        let d = lp.output_delay_samples;
        (0..samples)
            .map(|k| if k >= d { outputs[k - d] } else { 0.0 })
            .collect()
    }

    #[test]
    fn the_input_vector_reproduces_a_direct_simulation_of_the_loop() {
        let industrial_pi = ControllerParams {
            ki: 2e5,
            ..ControllerParams::default()
        };
        for law in [LawKind::Accfb, LawKind::Industrial] {
            for sensors in [SensorParams::default(), realistic()] {
                for controller in [ControllerParams::default(), industrial_pi] {
                    let truth = plant(380.0, 52.0, 1.1e5, 0.03);
                    let q = MarginQuery {
                        controller: ControllerParams { law, ..controller },
                        ..query(law, truth, sensors)
                    };
                    let lp = ExcitedLoop::new(&q, 0.0);
                    let direct = direct_step_response(&q, 50.0, 1500);
                    let model = model_step_response(&lp, 50.0, 1500);
                    let scale = direct.iter().fold(0.0f64, |m, x| m.max(x.abs()));
                    let err = direct
                        .iter()
                        .zip(&model)
                        .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
                    assert!(scale > 1e-3, "{law:?}: no response");
                    assert!(
                        err < 1e-9 * scale,
                        "{law:?} {:?}: {err:.3e} of {scale:.3e}",
                        sensors.model
                    );
                }
            }
        }
    }

    #[test]
    fn model_frf_equals_the_response_estimated_from_a_simulation() {
        let ms = multisine(4096, 20.0);
        for law in [LawKind::Accfb, LawKind::Industrial] {
            for sensors in [SensorParams::default(), realistic()] {
                let q = query(law, plant(330.0, 40.0, 1.5e5, 0.02), sensors);
                let lp = ExcitedLoop::new(&q, 0.0);
                let (r, y) = simulate(&lp, &ms, 4, None);
                let frf = estimate_frf(&ms, &r, &y).unwrap();
                let model = model_frf(&q, 0.0, &frf.freq_hz);
                let worst = frf
                    .h
                    .iter()
                    .zip(&model)
                    .map(|(h, m)| rel(*h, *m))
                    .fold(0.0, f64::max);
                assert!(worst < 1e-6, "{law:?} {:?}: {worst:.3e}", sensors.model);
            }
        }
    }

    /// The estimated response of the loop of `q` to the default multisine over `periods`.
    fn measured(q: &MarginQuery, ms: &Multisine, periods: usize, noise: Option<Noise>) -> Frf {
        let lp = ExcitedLoop::new(q, 0.0);
        let (r, y) = simulate(&lp, ms, periods, noise);
        estimate_frf(ms, &r, &y).unwrap()
    }

    /// The controller's view: default masses and stiffness of the nominal plant, the true
    /// masses (the identified ones) in the plant.
    fn base_for(truth: &PlantParams, law: LawKind) -> MarginQuery {
        let nominal = PlantParams::default();
        query(
            law,
            PlantParams {
                m1: truth.m1,
                m2: truth.m2,
                ..nominal
            },
            realistic(),
        )
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]
        #[test]
        fn noise_free_fit_recovers_k_and_c(
            k_factor in 0.5..2.0f64,
            zeta in 0.01..0.05f64,
            m1 in 300.0..420.0f64,
            m2 in 35.0..60.0f64,
            accfb in any::<bool>(),
        ) {
            let law = if accfb { LawKind::Accfb } else { LawKind::Industrial };
            let truth = plant(m1, m2, k_factor * 1.27e5, zeta);
            let q = query(law, truth, realistic());
            prop_assume!(crate::margin::spectral_radius(&q, 0.0, 0.0) < 1.0);
            let ms = multisine(4096, 20.0);
            let frf = measured(&q, &ms, 4, None);
            let base = base_for(&truth, law);
            let fit = fit_stiffness(&frf, &base, 0.3, &FitOptions::default()).unwrap();
            let dk = (fit.k / truth.k0 - 1.0).abs();
            let dc = (fit.c / truth.c - 1.0).abs();
            prop_assert!(dk < 1e-3, "k {} vs {}: {:.2e}", fit.k, truth.k0, dk);
            prop_assert!(dc < 1e-2, "c {} vs {}: {:.2e}", fit.c, truth.c, dc);
        }
    }

    /// Over 200 seeds (20 N) the intervals covered k in 187 and c in 188 fits under acceleration
    /// feedback, 189 and 193 under the industrial loop; rms of the z-scores 0.98-1.05.
    #[test]
    fn noisy_fits_fall_inside_their_intervals() {
        let ms = multisine(4096, 20.0);
        let truth = plant(372.0, 41.0, 0.8 * 1.27e5, 0.025);
        for law in [LawKind::Accfb, LawKind::Industrial] {
            let q = query(law, truth, realistic());
            let base = base_for(&truth, law);
            let feedback = if law == LawKind::Accfb {
                q.controller.m2
            } else {
                0.0
            };
            let (mut k_in, mut c_in) = (0, 0);
            for seed in 0..20 {
                let noise = Noise {
                    rms: q.sensors.accel_noise_rms,
                    seed,
                    feedback,
                };
                let frf = measured(&q, &ms, 8, Some(noise));
                let fit = fit_stiffness(&frf, &base, 0.3, &FitOptions::default()).unwrap();
                k_in += usize::from((fit.k - truth.k0).abs() <= fit.k_ci95);
                c_in += usize::from((fit.c - truth.c).abs() <= fit.c_ci95);
                if seed == 0 {
                    eprintln!(
                        "{law:?}: k {:.1} +- {:.1} (true {:.1}), c {:.2} +- {:.2} (true {:.2}), \
                         chi2/dof {:.3}, {} lines, {:.3} Hz, residual {:.2e}, {} iterations",
                        fit.k,
                        fit.k_ci95,
                        truth.k0,
                        fit.c,
                        fit.c_ci95,
                        truth.c,
                        fit.chi2_per_dof,
                        fit.lines_used,
                        fit.natural_frequency_hz,
                        fit.residual_rel_rms,
                        fit.iterations
                    );
                }
            }
            eprintln!("{law:?}: k inside its interval {k_in}/20, c {c_in}/20");
            assert!(
                k_in >= 17 && c_in >= 17,
                "{law:?}: k {k_in}/20, c {c_in}/20"
            );
        }
    }

    #[test]
    fn fit_stiffness_refuses_too_few_coherent_lines() {
        let ms = multisine(4096, 20.0);
        let truth = plant(350.0, 46.0, 1.27e5, 0.02);
        let q = query(LawKind::Accfb, truth, realistic());
        let mut frf = measured(&q, &ms, 4, None);
        frf.coherence.iter_mut().skip(2).for_each(|c| *c = 0.5);
        let e = fit_stiffness(&frf, &q, 0.0, &FitOptions::default()).unwrap_err();
        assert_eq!(
            e,
            FitError::TooFewLines {
                lines: 2,
                min: 3,
                min_coherence: 0.8
            }
        );
        let mut short = frf.clone();
        short.var.pop();
        assert!(matches!(
            fit_stiffness(&short, &q, 0.0, &FitOptions::default()),
            Err(FitError::FrfLengths { var: 113, .. })
        ));
        let opts = FitOptions {
            min_coherence: 1.5,
            ..FitOptions::default()
        };
        assert!(fit_stiffness(&frf, &q, 0.0, &opts)
            .unwrap_err()
            .to_string()
            .contains("fit.min_coherence"));
    }

    #[test]
    fn fit_line_is_exact_on_a_line_and_refuses_bad_input() {
        let x = [0.0, 0.25, 0.5, 0.75, 1.0];
        let k: Vec<f64> = x.iter().map(|x| 1.27e5 - 6.9e4 * x).collect();
        let ci = [800.0, 500.0, 900.0, 700.0, 600.0];
        let line = fit_line(&x, &k, &ci).unwrap();
        assert!((line.k0 - 1.27e5).abs() < 1e-9 * 1.27e5);
        assert!((line.gradient + 6.9e4).abs() < 1e-9 * 6.9e4);
        assert!(line.chi2_per_dof < 1e-20 && line.k0_ci95 > 0.0 && line.gradient_ci95 > 0.0);
        assert_eq!(
            fit_line(&x[..2], &k[..2], &ci[..2]),
            Err(FitError::TooFewPoints { points: 2, min: 3 })
        );
        assert_eq!(
            fit_line(&x, &k[..4], &ci),
            Err(FitError::LineLengths { x: 5, k: 4, ci: 5 })
        );
        assert!(matches!(
            fit_line(&[0.5; 3], &k[..3], &ci[..3]),
            Err(FitError::SamePoint { .. })
        ));
        let mut bad = ci;
        bad[1] = 0.0;
        assert!(fit_line(&x, &k, &bad)
            .unwrap_err()
            .to_string()
            .contains("k_ci95 = 0"));
    }

    #[test]
    fn fit_line_intervals_cover_the_true_line_under_noise() {
        let x = [0.0, 0.2, 0.4, 0.6, 0.8, 1.0];
        let sigma = [600.0, 400.0, 900.0, 500.0, 700.0, 800.0];
        let ci: Vec<f64> = sigma.iter().map(|s| Z95 * s).collect();
        let (k0, g) = (1.27e5, -6.9e4);
        let trials = 400;
        let (mut k0_in, mut g_in) = (0, 0);
        for seed in 0..trials {
            let mut gauss = Gauss(1000 + seed);
            let k: Vec<f64> = x
                .iter()
                .zip(&sigma)
                .map(|(x, s)| k0 + g * x + s * gauss.normal())
                .collect();
            let line = fit_line(&x, &k, &ci).unwrap();
            k0_in += usize::from((line.k0 - k0).abs() <= line.k0_ci95);
            g_in += usize::from((line.gradient - g).abs() <= line.gradient_ci95);
        }
        let (k0_rate, g_rate) = (k0_in as f64 / trials as f64, g_in as f64 / trials as f64);
        eprintln!("line coverage: k0 {k0_rate:.3}, gradient {g_rate:.3}");
        assert!(k0_rate >= 0.93 && g_rate >= 0.93, "{k0_rate} {g_rate}");
    }
}
