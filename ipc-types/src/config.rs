//! The one TOML configuration file: a section per part, defaults equal to NOTES.md, checked
//! before anything runs.
//!
//! Every key is optional; a missing key takes its default, an unknown key is an error. Values are
//! SI. [`Config::validate`] names the key, the value and the limit of the first bad value.

use crate::ethercat::{AxisIo, DriveSection, EthercatSensorsSection, IoSection};
use crate::params::*;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Why a configuration was refused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ConfigError {
    #[error("cannot read configuration {path}: {message}")]
    Io { path: String, message: String },
    #[error("configuration is not valid TOML or has an unknown key: {message}")]
    Parse { message: String },
    #[error("invalid `{key}` = {value}: must be {limit}")]
    OutOfRange {
        key: &'static str,
        value: String,
        limit: String,
    },
    /// A bad value inside one `[[axis]]` table (`inner` names the key within it).
    #[error("[[axis]] `{axis}`: {inner}")]
    Axis {
        axis: String,
        inner: Box<ConfigError>,
    },
    /// A key of a machine file whose name is built from axis names (`move.target.y`).
    #[error("invalid `{key}` = {value}: must be {limit}")]
    Named {
        key: String,
        value: String,
        limit: String,
    },
}

pub(crate) fn out_of_range(
    key: &'static str,
    value: impl ToString,
    limit: impl ToString,
) -> ConfigError {
    ConfigError::OutOfRange {
        key,
        value: value.to_string(),
        limit: limit.to_string(),
    }
}

pub(crate) fn positive(key: &'static str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(out_of_range(key, v, "finite and > 0"))
    }
}

pub(crate) fn non_negative(key: &'static str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(out_of_range(key, v, "finite and >= 0"))
    }
}

/// `plant.stroke_min` and `plant.stroke_max` finite, in that order.
pub(crate) fn check_stroke(min: f64, max: f64) -> Result<(), ConfigError> {
    finite("plant.stroke_min", min)?;
    finite("plant.stroke_max", max)?;
    if max <= min {
        return Err(out_of_range(
            "plant.stroke_max",
            max,
            format!("> plant.stroke_min = {min}"),
        ));
    }
    Ok(())
}

pub(crate) fn finite(key: &'static str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(out_of_range(key, v, "finite"))
    }
}

/// `[plant]`: the two-mass-spring model (Eq. 1-3, 7).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlantSection {
    /// Motor-side modal mass, kg. Default 350.
    pub m1: f64,
    /// Load-side modal mass, kg. Default 46.
    pub m2: f64,
    /// Stiffness at x2 = 0, N/m. Default 1.27e5.
    pub k0: f64,
    /// Stiffness slope s, N/m^2. Default -1.56e5.
    pub stiffness_slope: f64,
    /// y2/x2 of the diagonal move. Default 0.444.
    pub alpha: f64,
    /// Damping ratio at k0 with these masses; sets the constant damping c. Default 0.02.
    pub zeta0: f64,
    /// Drive force limit, N. Default 1e4.
    pub force_limit: f64,
    /// Stroke lower end, m. Default 0.
    pub stroke_min: f64,
    /// Stroke upper end, m. Default 1.0 (the X axis of the paper's robot).
    pub stroke_max: f64,
}

impl Default for PlantSection {
    fn default() -> Self {
        let p = PlantParams::default();
        Self {
            m1: p.m1,
            m2: p.m2,
            k0: p.k0,
            stiffness_slope: p.stiffness_slope,
            alpha: p.alpha,
            zeta0: NOMINAL_ZETA0,
            force_limit: p.force_limit,
            stroke_min: p.stroke_min,
            stroke_max: p.stroke_max,
        }
    }
}

impl PlantSection {
    pub fn params(&self) -> PlantParams {
        let meq = equivalent_mass(self.m1, self.m2);
        PlantParams {
            m1: self.m1,
            m2: self.m2,
            k0: self.k0,
            stiffness_slope: self.stiffness_slope,
            alpha: self.alpha,
            c: 2.0 * self.zeta0 * (self.k0 * meq).sqrt(),
            force_limit: self.force_limit,
            stroke_min: self.stroke_min,
            stroke_max: self.stroke_max,
        }
    }

    pub(crate) fn validate(&self) -> Result<(), ConfigError> {
        positive("plant.m1", self.m1)?;
        positive("plant.m2", self.m2)?;
        positive("plant.k0", self.k0)?;
        finite("plant.stiffness_slope", self.stiffness_slope)?;
        finite("plant.alpha", self.alpha)?;
        non_negative("plant.zeta0", self.zeta0)?;
        positive("plant.force_limit", self.force_limit)?;
        check_stroke(self.stroke_min, self.stroke_max)?;
        let p = self.params();
        for x2 in [self.stroke_min, self.stroke_max] {
            let k = p.stiffness(x2);
            if k.is_nan() || k <= 0.0 {
                return Err(out_of_range(
                    "plant.stiffness_slope",
                    self.stiffness_slope,
                    format!(
                        "such that k(x2) > 0 over the stroke (k({x2} m) = {k:.6e} N/m with \
                         k0 = {:e}, alpha = {})",
                        self.k0, self.alpha
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// `[sensors]`: sensor models of NOTES.md.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorsSection {
    /// `ideal` or `realistic`. Default ideal.
    pub model: SensorModel,
    /// Encoder quantum, m. Default 1e-6.
    pub encoder_resolution: f64,
    /// Velocity low-pass cut-off, Hz. Default 200.
    pub velocity_cutoff_hz: f64,
    /// Accelerometer white noise, m/s^2 rms. Default 0.05.
    pub accel_noise_rms: f64,
    /// Accelerometer delay, samples. Default 1.
    pub accel_delay_samples: u32,
    /// Accelerometer bias, m/s^2. Default 0.
    pub accel_bias: f64,
    /// Laser measuring window around the target, m. Default 0.02.
    pub laser_window: f64,
    /// Noise seed. Default 1.
    pub seed: u64,
    /// `[sensors.ethercat]`: the analog channels of the accelerometer and laser with the
    /// ethercat backend. Default none.
    #[serde(skip_serializing_if = "EthercatSensorsSection::is_empty")]
    pub ethercat: EthercatSensorsSection,
}

impl Default for SensorsSection {
    fn default() -> Self {
        let s = SensorParams::default();
        Self {
            model: s.model,
            encoder_resolution: s.encoder_resolution,
            velocity_cutoff_hz: s.velocity_cutoff_hz,
            accel_noise_rms: s.accel_noise_rms,
            accel_delay_samples: s.accel_delay_samples,
            accel_bias: s.accel_bias,
            laser_window: s.laser_window,
            seed: s.seed,
            ethercat: EthercatSensorsSection::default(),
        }
    }
}

impl SensorsSection {
    pub fn params(&self) -> SensorParams {
        SensorParams {
            model: self.model,
            encoder_resolution: self.encoder_resolution,
            velocity_cutoff_hz: self.velocity_cutoff_hz,
            accel_noise_rms: self.accel_noise_rms,
            accel_delay_samples: self.accel_delay_samples,
            accel_bias: self.accel_bias,
            laser_window: self.laser_window,
            seed: self.seed,
        }
    }

    pub(crate) fn validate(&self, rate_hz: f64) -> Result<(), ConfigError> {
        positive("sensors.encoder_resolution", self.encoder_resolution)?;
        positive("sensors.velocity_cutoff_hz", self.velocity_cutoff_hz)?;
        if self.velocity_cutoff_hz >= rate_hz / 2.0 {
            return Err(out_of_range(
                "sensors.velocity_cutoff_hz",
                self.velocity_cutoff_hz,
                format!("below the Nyquist frequency {} Hz", rate_hz / 2.0),
            ));
        }
        non_negative("sensors.accel_noise_rms", self.accel_noise_rms)?;
        if self.accel_delay_samples > 100 {
            return Err(out_of_range(
                "sensors.accel_delay_samples",
                self.accel_delay_samples,
                "<= 100",
            ));
        }
        finite("sensors.accel_bias", self.accel_bias)?;
        positive("sensors.laser_window", self.laser_window)?;
        Ok(())
    }
}

/// `[controller]`: law and gains.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ControllerSection {
    /// `accfb` or `industrial`. Default accfb.
    pub law: LawKind,
    /// Sample rate, Hz. Default 1000.
    pub rate_hz: f64,
    /// Controller's m1h, kg. Default 350.
    pub m1: f64,
    /// Controller's m2h, kg. Default 46.
    pub m2: f64,
    /// Velocity gain of Eq. 5, N s/m. Default 2 m1h w, w = 2 pi 20.
    pub k1: f64,
    /// Position gain of Eq. 5, N/m. Default m1h w^2.
    pub k2: f64,
    /// Industrial position gain, N/m. Default 5.4e5.
    pub kp: f64,
    /// Industrial velocity gain, N s/m. Default 1.1e4.
    pub kd: f64,
    /// Industrial integral gain, N/(m s). Default 0.
    pub ki: f64,
    /// Drift watch: a move's estimate of m1 or m2 departing from the values above by more
    /// than this fraction raises `model_drift`. Default 0.1 (10 %).
    pub drift_warn: f64,
}

impl Default for ControllerSection {
    fn default() -> Self {
        let c = ControllerParams::default();
        Self {
            law: c.law,
            rate_hz: c.rate_hz,
            m1: c.m1,
            m2: c.m2,
            k1: c.k1,
            k2: c.k2,
            kp: c.kp,
            kd: c.kd,
            ki: c.ki,
            drift_warn: c.drift_warn,
        }
    }
}

impl ControllerSection {
    pub fn params(&self) -> ControllerParams {
        ControllerParams {
            law: self.law,
            rate_hz: self.rate_hz,
            m1: self.m1,
            m2: self.m2,
            k1: self.k1,
            k2: self.k2,
            kp: self.kp,
            kd: self.kd,
            ki: self.ki,
            drift_warn: self.drift_warn,
        }
    }

    pub(crate) fn validate(&self) -> Result<(), ConfigError> {
        positive("controller.rate_hz", self.rate_hz)?;
        if self.rate_hz > 20_000.0 {
            return Err(out_of_range("controller.rate_hz", self.rate_hz, "<= 20000"));
        }
        positive("controller.m1", self.m1)?;
        non_negative("controller.m2", self.m2)?;
        positive("controller.k1", self.k1)?;
        positive("controller.k2", self.k2)?;
        positive("controller.kp", self.kp)?;
        positive("controller.kd", self.kd)?;
        non_negative("controller.ki", self.ki)?;
        if !(self.drift_warn.is_finite() && self.drift_warn > 0.0 && self.drift_warn <= 1.0) {
            return Err(out_of_range(
                "controller.drift_warn",
                self.drift_warn,
                "a fraction in (0, 1], e.g. 0.1 for 10 %",
            ));
        }
        Ok(())
    }
}

/// `[move]`: the move to plan.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MoveSection {
    /// `motor` or `load`. Default motor.
    pub mode: MoveMode,
    /// `scurve` or `smooth`. Default scurve.
    pub profile: ProfileKind,
    /// Start, m. Default 0.
    pub start: f64,
    /// Target, m. Default 0.9.
    pub target: f64,
    /// Speed limit, m/s. Default 2.
    pub v_max: f64,
    /// Acceleration limit, m/s^2. Default 4.
    pub a_max: f64,
    /// Jerk limit, m/s^3. Default 500.
    pub j_max: f64,
    /// Moving-average length of the smooth profile, ms. Default 20.
    pub smooth_ms: f64,
}

impl Default for MoveSection {
    fn default() -> Self {
        let m = MoveParams::default();
        Self {
            mode: m.mode,
            profile: m.profile,
            start: m.start,
            target: m.target,
            v_max: m.v_max,
            a_max: m.a_max,
            j_max: m.j_max,
            smooth_ms: m.smooth_ms,
        }
    }
}

impl MoveSection {
    pub fn params(&self) -> MoveParams {
        MoveParams {
            mode: self.mode,
            profile: self.profile,
            start: self.start,
            target: self.target,
            v_max: self.v_max,
            a_max: self.a_max,
            j_max: self.j_max,
            smooth_ms: self.smooth_ms,
        }
    }
}

/// Checks a move against the stroke and its limits; used for the configured move and for every
/// move request the runtime receives.
pub fn validate_move(m: &MoveParams, plant: &PlantParams) -> Result<(), ConfigError> {
    let stroke = format!(
        "inside the stroke [{}, {}] m",
        plant.stroke_min, plant.stroke_max
    );
    for (key, x) in [("move.start", m.start), ("move.target", m.target)] {
        if !(x.is_finite() && x >= plant.stroke_min && x <= plant.stroke_max) {
            return Err(out_of_range(key, x, &stroke));
        }
    }
    positive("move.v_max", m.v_max)?;
    positive("move.a_max", m.a_max)?;
    positive("move.j_max", m.j_max)?;
    if m.profile == ProfileKind::Smooth {
        positive("move.smooth_ms", m.smooth_ms)?;
        if m.smooth_ms > 1000.0 {
            return Err(out_of_range("move.smooth_ms", m.smooth_ms, "<= 1000"));
        }
    } else {
        non_negative("move.smooth_ms", m.smooth_ms)?;
    }
    Ok(())
}

/// Placement and priority of one real-time process.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct ProcessSection {
    /// CPU to pin the process's loop to; absent: not pinned.
    pub cpu: Option<usize>,
    /// SCHED_FIFO priority 1..=99; 0 keeps the normal scheduler.
    pub priority: i32,
}

impl ProcessSection {
    fn validate(
        &self,
        key_priority: &'static str,
        key_cpu: &'static str,
    ) -> Result<(), ConfigError> {
        if !(0..=99).contains(&self.priority) {
            return Err(out_of_range(
                key_priority,
                self.priority,
                "in 0..=99 (0: not real-time)",
            ));
        }
        if let Some(cpu) = self.cpu {
            if cpu >= 1024 {
                return Err(out_of_range(key_cpu, cpu, "< 1024"));
            }
        }
        Ok(())
    }
}

/// `[runtime]`: the multi-process runtime (`flexaxis run`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RuntimeSection {
    /// Work cycles to run when neither `--cycles` nor `--duration` is given. Default 2.
    pub cycles: u32,
    /// Period of a work cycle (out to `move.target` and back to `move.start`), s. Default 3.
    pub cycle_period_s: f64,
    /// The drive's command watchdog: no valid command for this long and it quick-stops, ms. Default 5.
    pub watchdog_ms: f64,
    /// Deceleration of the drive's own quick stop, m/s^2. Default 10: from the move's 2 m/s it
    /// stops in 0.2 m (at 4 m/s^2 it took 0.5 m, more than the stroke leaves beyond the move);
    /// at least `move.a_max`, so a quick stop is never longer than the planned deceleration.
    pub quick_stop_decel: f64,
    /// Rate at which the drive polls for commands (its own cycle), Hz; a multiple of the
    /// controller rate. Default 4000.
    pub drive_rate_hz: f64,
    /// Phase of the controller's cycle after the sensor sample instant, us: room for the I/O
    /// process's wake-up jitter before the frame is used. Default 300.
    pub controller_phase_us: f64,
    /// Deceleration of the controller's controlled stop, m/s^2. Default 4.
    pub stop_decel: f64,
    /// Sensor frames older than this at use are stale and not acted on, us. Default 2000.
    pub sensor_stale_us: f64,
    /// The I/O process.
    pub io: ProcessSection,
    /// The 1 kHz controller.
    pub controller: ProcessSection,
    /// The trajectory / supervisor process (not real-time).
    pub trajectory: ProcessSection,
}

impl Default for RuntimeSection {
    fn default() -> Self {
        Self {
            cycles: 2,
            cycle_period_s: 3.0,
            watchdog_ms: 5.0,
            quick_stop_decel: 10.0,
            drive_rate_hz: 4000.0,
            controller_phase_us: 300.0,
            stop_decel: 4.0,
            sensor_stale_us: 2000.0,
            io: ProcessSection {
                cpu: Some(0),
                priority: 80,
            },
            controller: ProcessSection {
                cpu: Some(1),
                priority: 90,
            },
            trajectory: ProcessSection {
                cpu: Some(0),
                priority: 0,
            },
        }
    }
}

/// Longest drive command watchdog accepted, ms.
pub const MAX_WATCHDOG_MS: f64 = 1000.0;

impl RuntimeSection {
    pub(crate) fn validate(&self, rate_hz: f64) -> Result<(), ConfigError> {
        if self.cycles == 0 {
            return Err(out_of_range(
                "runtime.cycles",
                0.0,
                ">= 1 (a run with no work cycle moves nothing)".to_string(),
            ));
        }
        positive("runtime.cycle_period_s", self.cycle_period_s)?;
        positive("runtime.watchdog_ms", self.watchdog_ms)?;
        if self.watchdog_ms < 2.0 * 1e3 / rate_hz || self.watchdog_ms > MAX_WATCHDOG_MS {
            return Err(out_of_range(
                "runtime.watchdog_ms",
                self.watchdog_ms,
                format!(
                    "in [two controller periods ({} ms), {MAX_WATCHDOG_MS} ms]: a drive left longer without commands is not watched",
                    2.0 * 1e3 / rate_hz
                ),
            ));
        }
        positive("runtime.quick_stop_decel", self.quick_stop_decel)?;
        positive("runtime.drive_rate_hz", self.drive_rate_hz)?;
        let ratio = self.drive_rate_hz / rate_hz;
        if ratio < 1.0 || (ratio - ratio.round()).abs() > 1e-9 || ratio > 64.0 {
            return Err(out_of_range(
                "runtime.drive_rate_hz",
                self.drive_rate_hz,
                format!("a multiple (1..=64) of controller.rate_hz = {rate_hz}"),
            ));
        }
        non_negative("runtime.controller_phase_us", self.controller_phase_us)?;
        if self.controller_phase_us >= 1e6 / rate_hz {
            return Err(out_of_range(
                "runtime.controller_phase_us",
                self.controller_phase_us,
                format!("< one controller period ({} us)", 1e6 / rate_hz),
            ));
        }
        positive("runtime.stop_decel", self.stop_decel)?;
        positive("runtime.sensor_stale_us", self.sensor_stale_us)?;
        if self.sensor_stale_us > self.watchdog_ms * 1e3 {
            return Err(out_of_range(
                "runtime.sensor_stale_us",
                self.sensor_stale_us,
                format!(
                    "<= runtime.watchdog_ms ({} ms): a frame the drive's watchdog would outlive is stale",
                    self.watchdog_ms
                ),
            ));
        }
        self.io.validate("runtime.io.priority", "runtime.io.cpu")?;
        self.controller
            .validate("runtime.controller.priority", "runtime.controller.cpu")?;
        self.trajectory
            .validate("runtime.trajectory.priority", "runtime.trajectory.cpu")?;
        Ok(())
    }
}

/// `[budget]`: the jitter budget, derived from the stability margin unless overridden.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BudgetSection {
    /// Budget maximum = margin / safety_factor. Default 2.
    pub safety_factor: f64,
    /// Override of acceleration feedback's maximum latency, us.
    pub accfb_max_us: Option<f64>,
    /// Override of the industrial loop's maximum latency, us.
    pub industrial_max_us: Option<f64>,
    /// Percentile checked over the sliding window. Default 0.99.
    pub percentile: f64,
    /// Sliding window, cycles. Default 1000.
    pub window: u32,
    /// Deadline misses in a row that stop the axis. Default 3.
    pub max_consecutive_misses: u32,
}

impl Default for BudgetSection {
    fn default() -> Self {
        Self {
            safety_factor: 2.0,
            accfb_max_us: None,
            industrial_max_us: None,
            percentile: 0.99,
            window: 1000,
            max_consecutive_misses: 3,
        }
    }
}

impl BudgetSection {
    pub(crate) fn validate(&self) -> Result<(), ConfigError> {
        if !(self.safety_factor.is_finite() && self.safety_factor >= 1.0) {
            return Err(out_of_range(
                "budget.safety_factor",
                self.safety_factor,
                "finite and >= 1",
            ));
        }
        if let Some(v) = self.accfb_max_us {
            positive("budget.accfb_max_us", v)?;
        }
        if let Some(v) = self.industrial_max_us {
            positive("budget.industrial_max_us", v)?;
        }
        if !(self.percentile > 0.5 && self.percentile < 1.0) {
            return Err(out_of_range(
                "budget.percentile",
                self.percentile,
                "in (0.5, 1)",
            ));
        }
        if !(10..=100_000).contains(&self.window) {
            return Err(out_of_range("budget.window", self.window, "in 10..=100000"));
        }
        if self.max_consecutive_misses == 0 {
            return Err(out_of_range("budget.max_consecutive_misses", 0, ">= 1"));
        }
        Ok(())
    }
}

/// The whole configuration file.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    pub plant: PlantSection,
    pub sensors: SensorsSection,
    pub controller: ControllerSection,
    #[serde(rename = "move")]
    pub motion: MoveSection,
    pub runtime: RuntimeSection,
    pub budget: BudgetSection,
    /// `[io]`: the I/O backend (default sim).
    pub io: IoSection,
    /// `[drive]`: the axis's CiA 402 drive with the ethercat backend.
    pub drive: DriveSection,
    /// `[identify]`: the sequence of `flexaxis identify`.
    pub identify: crate::identify::IdentifySection,
}

impl Config {
    /// Parses TOML text; does not validate.
    pub fn from_toml_str(text: &str) -> Result<Self, ConfigError> {
        toml::from_str(text).map_err(|e| ConfigError::Parse {
            message: e.to_string(),
        })
    }

    /// Reads, parses and validates a file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        let cfg = Self::from_toml_str(&text)?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Refuses the first value outside its limits, naming key, value and limit.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.plant.validate()?;
        self.controller.validate()?;
        self.sensors.validate(self.controller.rate_hz)?;
        validate_move(&self.motion.params(), &self.plant.params())?;
        self.runtime.validate(self.controller.rate_hz)?;
        // The drive's own stop, from any speed of the move, must be no longer than the move's
        // planned deceleration: else a trip near the end of a move runs past its target, and
        // maybe out of the stroke.
        if self.runtime.quick_stop_decel < self.motion.a_max {
            return Err(out_of_range(
                "runtime.quick_stop_decel",
                self.runtime.quick_stop_decel,
                format!(">= move.a_max = {} m/s^2", self.motion.a_max),
            ));
        }
        self.budget.validate()?;
        self.io.validate()?;
        self.identify
            .validate(self.controller.rate_hz, &self.plant)?;
        self.axis_io()
            .validate(&self.io, self.plant.force_limit, true)
    }

    /// The axis's EtherCAT devices: `[drive]` and `[sensors.ethercat]`.
    pub fn axis_io(&self) -> AxisIo {
        AxisIo {
            drive: self.drive,
            sensors: self.sensors.ethercat,
        }
    }

    pub fn to_toml_string(&self) -> String {
        toml::to_string_pretty(self).expect("config serialises")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate_and_match_notes() {
        let c = Config::default();
        c.validate().unwrap();
        let p = c.plant.params();
        assert!((p.c - 90.89).abs() < 0.01, "c = {}", p.c);
        assert!((p.natural_frequency_hz(0.0) - 8.89).abs() < 0.02);
        assert!((p.natural_frequency_hz(0.9) - 6.35).abs() < 0.01);
        let k = c.controller.params();
        let w = 2.0 * std::f64::consts::PI * 20.0;
        assert!((k.k2 - 350.0 * w * w).abs() < 1e-6);
        assert!((k.k1 - 700.0 * w).abs() < 1e-9);
    }

    #[test]
    fn empty_file_is_the_default_and_round_trips() {
        assert_eq!(Config::from_toml_str("").unwrap(), Config::default());
        let text = Config::default().to_toml_string();
        assert_eq!(Config::from_toml_str(&text).unwrap(), Config::default());
    }

    #[test]
    fn unknown_key_is_refused_with_its_name() {
        let e = Config::from_toml_str("[plant]\nmass1 = 3\n").unwrap_err();
        assert!(e.to_string().contains("mass1"), "{e}");
        let e = Config::from_toml_str("[plants]\n").unwrap_err();
        assert!(e.to_string().contains("plants"), "{e}");
    }

    fn refused(toml_text: &str, key: &str) {
        let c = Config::from_toml_str(toml_text).unwrap();
        match c.validate() {
            Err(ConfigError::OutOfRange { key: k, .. }) => assert_eq!(k, key, "{toml_text}"),
            other => panic!("{toml_text}: expected {key} refused, got {other:?}"),
        }
    }

    #[test]
    fn bad_values_are_refused_naming_the_key() {
        refused("[plant]\nm1 = -350.0\n", "plant.m1");
        refused("[plant]\nm2 = nan\n", "plant.m2");
        refused(
            "[plant]\nstiffness_slope = -3.0e5\n",
            "plant.stiffness_slope",
        );
        refused("[move]\ntarget = 1.5\n", "move.target");
        refused("[move]\nj_max = 0.0\n", "move.j_max");
        refused("[move]\na_max = -1.0\n", "move.a_max");
        refused("[move]\nv_max = nan\n", "move.v_max");
        refused("[controller]\nrate_hz = 0.0\n", "controller.rate_hz");
        refused(
            "[sensors]\nvelocity_cutoff_hz = 600.0\n",
            "sensors.velocity_cutoff_hz",
        );
        refused(
            "[move]\nprofile = \"smooth\"\nsmooth_ms = 0.0\n",
            "move.smooth_ms",
        );
        refused(
            "[runtime]\ndrive_rate_hz = 1500.0\n",
            "runtime.drive_rate_hz",
        );
        refused(
            "[runtime.controller]\npriority = 120\n",
            "runtime.controller.priority",
        );
        refused("[budget]\nsafety_factor = 0.5\n", "budget.safety_factor");
        refused("[controller]\ndrift_warn = 10\n", "controller.drift_warn");
        refused("[identify]\nrms_n = 2500\n", "identify.rms_n");
        refused("[runtime]\nwatchdog_ms = 0.5\n", "runtime.watchdog_ms");
        refused("[runtime]\nwatchdog_ms = 1500.0\n", "runtime.watchdog_ms");
        refused("[runtime]\ncycles = 0\n", "runtime.cycles");
        refused(
            "[runtime]\nquick_stop_decel = 3.0\n",
            "runtime.quick_stop_decel",
        );
        refused(
            "[runtime]\nwatchdog_ms = 5.0\nsensor_stale_us = 6000.0\n",
            "runtime.sensor_stale_us",
        );
    }

    #[test]
    fn message_names_key_value_and_limit() {
        let c = Config::from_toml_str("[plant]\nm1 = -2.5\n").unwrap();
        let msg = c.validate().unwrap_err().to_string();
        assert!(
            msg.contains("plant.m1") && msg.contains("-2.5") && msg.contains("> 0"),
            "{msg}"
        );
    }
}
