//! Physical and tuning parameters, in SI units, with the defaults of `shared/paper/NOTES.md`.

use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Nominal motor-side modal mass, kg (paper section 4.2).
pub const NOMINAL_M1: f64 = 350.0;
/// Nominal load-side modal mass, kg (paper section 4.2).
pub const NOMINAL_M2: f64 = 46.0;
/// Stiffness at x2 = 0, N/m (paper Eq. 7).
pub const NOMINAL_K0: f64 = 1.27e5;
/// Stiffness slope s of Eq. 7, N/m^2 (the paper's `a`, printed with the unit N).
pub const NOMINAL_STIFFNESS_SLOPE: f64 = -1.56e5;
/// Ratio y2 / x2 of the diagonal move (paper section 4.1).
pub const NOMINAL_ALPHA: f64 = 0.444;
/// Damping ratio at k0 (project default; the paper only says "quite underdamped").
pub const NOMINAL_ZETA0: f64 = 0.02;

/// Equivalent mass of the two-mass mode, Eq. 4: 1/Meq = 1/m1 + 1/m2.
pub fn equivalent_mass(m1: f64, m2: f64) -> f64 {
    m1 * m2 / (m1 + m2)
}

/// The two-mass-spring plant of Eq. 1-3 and 7.
///
/// `k(x2) = k0 + stiffness_slope * alpha * x2` (b = x20 = y20 = 0), constant damping `c`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlantParams {
    /// Motor-side modal mass, kg.
    pub m1: f64,
    /// Load-side modal mass, kg.
    pub m2: f64,
    /// Stiffness at x2 = 0, N/m.
    pub k0: f64,
    /// Slope s of the stiffness along the diagonal, N/m^2.
    pub stiffness_slope: f64,
    /// y2 / x2 of the diagonal move, dimensionless.
    pub alpha: f64,
    /// Modal viscous damping c, N s/m.
    pub c: f64,
    /// Largest force the drive can apply, N (saturated beyond).
    pub force_limit: f64,
    /// Lower end of the stroke of x, m.
    pub stroke_min: f64,
    /// Upper end of the stroke of x, m.
    pub stroke_max: f64,
}

impl PlantParams {
    /// Modal stiffness at load position `x2`, N/m (Eq. 7).
    #[inline]
    pub fn stiffness(&self, x2: f64) -> f64 {
        self.k0 + self.stiffness_slope * self.alpha * x2
    }

    /// dk/dx2, N/m^2.
    #[inline]
    pub fn stiffness_gradient(&self) -> f64 {
        self.stiffness_slope * self.alpha
    }

    /// Equivalent mass of the mode, kg (Eq. 4).
    pub fn meq(&self) -> f64 {
        equivalent_mass(self.m1, self.m2)
    }

    /// Undamped natural frequency of the mode at `x2`, Hz (Eq. 4).
    pub fn natural_frequency_hz(&self, x2: f64) -> f64 {
        (self.stiffness(x2) / self.meq()).sqrt() / (2.0 * PI)
    }

    /// Damping ratio of the mode at `x2` (Eq. 4).
    pub fn damping_ratio(&self, x2: f64) -> f64 {
        self.c / (2.0 * (self.stiffness(x2) * self.meq()).sqrt())
    }

    /// Smallest stiffness over the stroke, N/m (k is affine in x2).
    pub fn min_stiffness_over_stroke(&self) -> f64 {
        self.stiffness(self.stroke_min)
            .min(self.stiffness(self.stroke_max))
    }

    /// The same plant with masses and stiffness scaled (robustness studies); damping kept.
    pub fn scaled(&self, m1_factor: f64, m2_factor: f64, stiffness_factor: f64) -> Self {
        Self {
            m1: self.m1 * m1_factor,
            m2: self.m2 * m2_factor,
            k0: self.k0 * stiffness_factor,
            stiffness_slope: self.stiffness_slope * stiffness_factor,
            ..*self
        }
    }
}

impl Default for PlantParams {
    fn default() -> Self {
        let meq = equivalent_mass(NOMINAL_M1, NOMINAL_M2);
        Self {
            m1: NOMINAL_M1,
            m2: NOMINAL_M2,
            k0: NOMINAL_K0,
            stiffness_slope: NOMINAL_STIFFNESS_SLOPE,
            alpha: NOMINAL_ALPHA,
            c: 2.0 * NOMINAL_ZETA0 * (NOMINAL_K0 * meq).sqrt(),
            force_limit: 10_000.0,
            stroke_min: 0.0,
            stroke_max: 1.0,
        }
    }
}

/// Which sensor model the I/O side uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum SensorModel {
    /// True x1, x1' and x2'' sampled at t_k (the paper's simulation).
    #[default]
    Ideal,
    /// Quantised encoder, filtered difference velocity, delayed noisy accelerometer.
    Realistic,
}

/// Sensor models of NOTES.md.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SensorParams {
    /// Ideal or realistic.
    pub model: SensorModel,
    /// Encoder quantum, m (rounded to nearest).
    pub encoder_resolution: f64,
    /// Cut-off of the first-order low-pass on the differenced encoder velocity, Hz.
    pub velocity_cutoff_hz: f64,
    /// RMS of the accelerometer's white noise, m/s^2.
    pub accel_noise_rms: f64,
    /// Accelerometer delay, whole samples.
    pub accel_delay_samples: u32,
    /// Constant accelerometer bias, m/s^2.
    pub accel_bias: f64,
    /// Width of the laser's measuring window, centred on the move target, m.
    pub laser_window: f64,
    /// Seed of the noise generator.
    pub seed: u64,
}

impl SensorParams {
    /// Samples the accelerometer's reading lags the load (`accel_delay_samples` of the
    /// realistic model; the ideal one has none).
    pub fn accel_lag_samples(&self) -> usize {
        match self.model {
            SensorModel::Realistic => self.accel_delay_samples as usize,
            SensorModel::Ideal => 0,
        }
    }
}

impl Default for SensorParams {
    fn default() -> Self {
        Self {
            model: SensorModel::Ideal,
            encoder_resolution: 1e-6,
            velocity_cutoff_hz: 200.0,
            accel_noise_rms: 0.05,
            accel_delay_samples: 1,
            accel_bias: 0.0,
            laser_window: 0.020,
            seed: 1,
        }
    }
}

/// Which control law runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum LawKind {
    /// Acceleration feedback of Eq. 5.
    #[default]
    Accfb,
    /// The conventional PD loop with rigid-body feed-forward.
    Industrial,
}

impl LawKind {
    pub fn name(self) -> &'static str {
        match self {
            LawKind::Accfb => "accfb",
            LawKind::Industrial => "industrial",
        }
    }
}

/// Gains of both laws and the sample rate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ControllerParams {
    /// Law in use.
    pub law: LawKind,
    /// Sample rate, Hz.
    pub rate_hz: f64,
    /// Controller's motor modal mass m1h, kg.
    pub m1: f64,
    /// Controller's load modal mass m2h, kg.
    pub m2: f64,
    /// Velocity gain of Eq. 5, N s/m.
    pub k1: f64,
    /// Position gain of Eq. 5, N/m.
    pub k2: f64,
    /// Industrial loop position gain, N/m.
    pub kp: f64,
    /// Industrial loop velocity gain, N s/m.
    pub kd: f64,
    /// Industrial loop integral gain, N/(m s); 0 disables the integrator.
    pub ki: f64,
    /// Relative departure of a mass estimated from a move (m1 or m2 against the values above)
    /// beyond which the supervisor's drift watch raises `model_drift`, e.g. 0.1. Not used by
    /// the laws.
    #[serde(default = "default_drift_warn")]
    pub drift_warn: f64,
}

/// Default of [`ControllerParams::drift_warn`]: 10 %.
pub const DEFAULT_DRIFT_WARN: f64 = 0.10;

fn default_drift_warn() -> f64 {
    DEFAULT_DRIFT_WARN
}

impl ControllerParams {
    /// Sample period, s.
    pub fn period(&self) -> f64 {
        1.0 / self.rate_hz
    }
}

/// Critically damped PD on a rigid mass: k2 = m w^2, k1 = 2 m w (NOTES.md).
pub fn critically_damped_gains(mass: f64, frequency_hz: f64) -> (f64, f64) {
    let w = 2.0 * PI * frequency_hz;
    (2.0 * mass * w, mass * w * w)
}

impl Default for ControllerParams {
    fn default() -> Self {
        let (k1, k2) = critically_damped_gains(NOMINAL_M1, 20.0);
        Self {
            law: LawKind::Accfb,
            rate_hz: 1000.0,
            m1: NOMINAL_M1,
            m2: NOMINAL_M2,
            k1,
            k2,
            kp: 5.4e5,
            kd: 1.1e4,
            ki: 0.0,
            drift_warn: DEFAULT_DRIFT_WARN,
        }
    }
}

/// Whether the planned profile is the motor's or the load's.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum MoveMode {
    /// x1_ref is the profile (x2_ref is the same profile).
    #[default]
    Motor,
    /// x2_ref is the profile; x1_ref by inversion of Eq. 2.
    Load,
}

impl MoveMode {
    pub fn name(self) -> &'static str {
        match self {
            MoveMode::Motor => "motor",
            MoveMode::Load => "load",
        }
    }
}

/// Shape of the planned profile.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum ProfileKind {
    /// Time-optimal 7-segment jerk-limited profile (piecewise-constant jerk).
    #[default]
    Scurve,
    /// The S-curve through a moving average of length Tm (continuous jerk).
    Smooth,
}

impl ProfileKind {
    pub fn name(self) -> &'static str {
        match self {
            ProfileKind::Scurve => "scurve",
            ProfileKind::Smooth => "smooth",
        }
    }
}

/// A rest-to-rest move.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MoveParams {
    pub mode: MoveMode,
    pub profile: ProfileKind,
    /// Start position, m.
    pub start: f64,
    /// Target position, m.
    pub target: f64,
    /// Speed limit, m/s.
    pub v_max: f64,
    /// Acceleration limit, m/s^2.
    pub a_max: f64,
    /// Jerk limit, m/s^3.
    pub j_max: f64,
    /// Moving-average length of the smooth profile, ms.
    pub smooth_ms: f64,
}

impl Default for MoveParams {
    fn default() -> Self {
        Self {
            mode: MoveMode::Motor,
            profile: ProfileKind::Scurve,
            start: 0.0,
            target: 0.9,
            v_max: 2.0,
            a_max: 4.0,
            j_max: 500.0,
            smooth_ms: 20.0,
        }
    }
}
