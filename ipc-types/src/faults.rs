//! Fault-injection scenarios: the TOML file format, its validation, and the time windows the
//! injectors query.
//!
//! A scenario is a list of `[[fault]]` tables: what (`kind`), when (`at_s`, seconds after the
//! first move starts), how long (`duration_s`, 0 = permanent) and how strong (`magnitude`, unit
//! per kind, see [`FaultKind::magnitude_unit`]), with the reaction the runtime is expected to
//! show (`expect`). The launcher writes the scenario to `RUN_DIR/faults.toml` for the processes
//! and, once the first move has started, its CLOCK_MONOTONIC time to `RUN_DIR/faults_t0`
//! ([`StartClock`] watches that file). This module owns the format and the schedule only; what a
//! fault does is the injector's (`flexaxis_io::faults`, the controller's process loop, the
//! launcher's `faults` module). Besides validation its only behaviour is [`StartClock`], a
//! polling thread shared by the processes so that none of them reads files in its loop.

use serde::{Deserialize, Serialize};
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;

/// Name of the scenario file in the run folder.
pub const FAULTS_FILE: &str = "faults.toml";
/// Name of the file holding the first move's start, CLOCK_MONOTONIC ns as decimal text.
pub const START_FILE: &str = "faults_t0";
/// Most faults in one scenario (injectors preallocate this many).
pub const MAX_FAULTS: usize = 32;
/// Latest `at_s` accepted, s.
pub const MAX_AT_S: f64 = 60.0;
/// Longest `duration_s` accepted, s.
pub const MAX_DURATION_S: f64 = 60.0;

/// What is injected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultKind {
    /// Accelerometer output frozen at its value at onset.
    AccelStuck,
    /// Accelerometer output reads 0 (signal lost without the drive noticing).
    AccelDropout,
    /// Accelerometer output at its rail, `magnitude` m/s^2 (sign of the true value).
    AccelSaturated,
    /// Accelerometer offset by `magnitude` m/s^2.
    AccelBias,
    /// Extra white noise of `magnitude` m/s^2 rms.
    AccelNoise,
    /// Accelerometer output NaN.
    AccelNan,
    /// Encoder count steps by `magnitude` m at onset (and stays offset).
    EncoderJump,
    /// Encoder count frozen at its value at onset.
    EncoderFrozen,
    /// Laser reports beyond its measuring range.
    LaserOutOfRange,
    /// Sensor frames not published.
    FramesDropped,
    /// Sensor frames published `magnitude` s late.
    FramesDelayed,
    /// Every sensor frame published twice (same sequence number).
    FramesRepeated,
    /// Extra `magnitude` s of sleep in every I/O wake-up.
    IoLatency,
    /// Extra uniform random [0, `magnitude`] s of sleep in every I/O wake-up.
    IoJitter,
    /// Extra `magnitude` s between the controller reading its inputs and computing.
    ControllerLatency,
    /// Extra uniform random [0, `magnitude`] s there.
    ControllerJitter,
    /// A busy thread on the controller's core (normal priority).
    CpuHog,
    KillIo,
    KillController,
    KillTrajectory,
    /// SIGSTOP, then SIGCONT after `duration_s`.
    FreezeIo,
    FreezeController,
    FreezeTrajectory,
    /// SIGKILL, reap, clean the dead node, start a new instance.
    RestartIo,
    RestartController,
    RestartTrajectory,
    /// The launcher SIGKILLs itself.
    KillLauncher,
    /// The configured move ends `magnitude` m beyond the stroke end.
    MoveOutsideStroke,
    /// `move.v_max` = `magnitude` (<= 0).
    LimitNonPositive,
    /// `move.a_max` = NaN.
    LimitNan,
    /// A plan the drive cannot follow (load reference on the plain 7-segment profile at
    /// `magnitude` m/s^3: the feed-forward force exceeds the force limit).
    InfeasiblePlan,
    /// A second process opens a drive-command publisher and tries to command `magnitude` N.
    SecondPublisher,
    /// A supervisor command with an unknown kind code and non-zero reserved bytes.
    MalformedRequest,
    /// A supervisor command whose sequence number is older than the last accepted one.
    OutOfOrderRequest,
}

/// Who injects a fault.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultSite {
    /// The I/O process (sensors, frames, its loop's timing).
    Io,
    /// The controller process (its loop's timing).
    Controller,
    /// The launcher during the run (processes, CPU hog, rogue publisher, requests).
    Launcher,
    /// The launcher before the run: the configuration handed to the runtime.
    Configuration,
}

impl FaultKind {
    pub const ALL: [FaultKind; 34] = [
        FaultKind::AccelStuck,
        FaultKind::AccelDropout,
        FaultKind::AccelSaturated,
        FaultKind::AccelBias,
        FaultKind::AccelNoise,
        FaultKind::AccelNan,
        FaultKind::EncoderJump,
        FaultKind::EncoderFrozen,
        FaultKind::LaserOutOfRange,
        FaultKind::FramesDropped,
        FaultKind::FramesDelayed,
        FaultKind::FramesRepeated,
        FaultKind::IoLatency,
        FaultKind::IoJitter,
        FaultKind::ControllerLatency,
        FaultKind::ControllerJitter,
        FaultKind::CpuHog,
        FaultKind::KillIo,
        FaultKind::KillController,
        FaultKind::KillTrajectory,
        FaultKind::FreezeIo,
        FaultKind::FreezeController,
        FaultKind::FreezeTrajectory,
        FaultKind::RestartIo,
        FaultKind::RestartController,
        FaultKind::RestartTrajectory,
        FaultKind::KillLauncher,
        FaultKind::MoveOutsideStroke,
        FaultKind::LimitNonPositive,
        FaultKind::LimitNan,
        FaultKind::InfeasiblePlan,
        FaultKind::SecondPublisher,
        FaultKind::MalformedRequest,
        FaultKind::OutOfOrderRequest,
    ];

    /// The snake_case name used in files.
    pub fn name(self) -> &'static str {
        use FaultKind::*;
        match self {
            AccelStuck => "accel_stuck",
            AccelDropout => "accel_dropout",
            AccelSaturated => "accel_saturated",
            AccelBias => "accel_bias",
            AccelNoise => "accel_noise",
            AccelNan => "accel_nan",
            EncoderJump => "encoder_jump",
            EncoderFrozen => "encoder_frozen",
            LaserOutOfRange => "laser_out_of_range",
            FramesDropped => "frames_dropped",
            FramesDelayed => "frames_delayed",
            FramesRepeated => "frames_repeated",
            IoLatency => "io_latency",
            IoJitter => "io_jitter",
            ControllerLatency => "controller_latency",
            ControllerJitter => "controller_jitter",
            CpuHog => "cpu_hog",
            KillIo => "kill_io",
            KillController => "kill_controller",
            KillTrajectory => "kill_trajectory",
            FreezeIo => "freeze_io",
            FreezeController => "freeze_controller",
            FreezeTrajectory => "freeze_trajectory",
            RestartIo => "restart_io",
            RestartController => "restart_controller",
            RestartTrajectory => "restart_trajectory",
            KillLauncher => "kill_launcher",
            MoveOutsideStroke => "move_outside_stroke",
            LimitNonPositive => "limit_non_positive",
            LimitNan => "limit_nan",
            InfeasiblePlan => "infeasible_plan",
            SecondPublisher => "second_publisher",
            MalformedRequest => "malformed_request",
            OutOfOrderRequest => "out_of_order_request",
        }
    }

    pub fn site(self) -> FaultSite {
        use FaultKind::*;
        match self {
            AccelStuck | AccelDropout | AccelSaturated | AccelBias | AccelNoise | AccelNan
            | EncoderJump | EncoderFrozen | LaserOutOfRange | FramesDropped | FramesDelayed
            | FramesRepeated | IoLatency | IoJitter => FaultSite::Io,
            ControllerLatency | ControllerJitter => FaultSite::Controller,
            MoveOutsideStroke | LimitNonPositive | LimitNan | InfeasiblePlan => {
                FaultSite::Configuration
            }
            _ => FaultSite::Launcher,
        }
    }

    /// Unit of `magnitude`, or "-" when it is not used.
    pub fn magnitude_unit(self) -> &'static str {
        use FaultKind::*;
        match self {
            AccelSaturated | AccelBias | AccelNoise => "m/s^2",
            EncoderJump | MoveOutsideStroke => "m",
            FramesDelayed | IoLatency | IoJitter | ControllerLatency | ControllerJitter => "s",
            LimitNonPositive => "m/s",
            InfeasiblePlan => "m/s^3",
            SecondPublisher => "N",
            _ => "-",
        }
    }

    /// Whether the fault needs a window (`duration_s` > 0): a freeze must end, a burst of noise
    /// or of lost frames is a burst.
    fn needs_duration(self) -> bool {
        use FaultKind::*;
        matches!(
            self,
            FreezeIo | FreezeController | FreezeTrajectory | CpuHog | AccelNoise | FramesDropped
        )
    }

    /// The accepted range of `magnitude` and its wording for errors.
    fn magnitude_range(self) -> (f64, f64, &'static str) {
        use FaultKind::*;
        match self {
            AccelSaturated => (
                1.0,
                500.0,
                "in [1, 500] m/s^2 (the frame's plausible range)",
            ),
            AccelBias => (-100.0, 100.0, "in [-100, 100] m/s^2"),
            AccelNoise => (0.0, 100.0, "in (0, 100] m/s^2 rms"),
            EncoderJump => (-0.5, 0.5, "in [-0.5, 0.5] m, non-zero"),
            FramesDelayed | IoLatency | IoJitter | ControllerLatency | ControllerJitter => {
                (0.0, 0.1, "in (0, 0.1] s")
            }
            MoveOutsideStroke => (0.0, 10.0, "in (0, 10] m"),
            LimitNonPositive => (-10.0, 0.0, "in [-10, 0] m/s"),
            InfeasiblePlan => (1.0, 1e5, "in [1, 1e5] m/s^3"),
            SecondPublisher => (-1e5, 1e5, "in [-1e5, 1e5] N"),
            _ => (f64::NEG_INFINITY, f64::INFINITY, "finite (unused)"),
        }
    }
}

/// The reaction a fault should provoke, from least to most severe.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Reaction {
    /// Nothing changes for the axis (the fault may be counted).
    Continue,
    /// Acceleration feedback hands over to the industrial loop (bumpless).
    Degrade,
    /// The controller ramps the axis to standstill and latches Stopped.
    ControlledStop,
    /// The controller latches Fault and disables the drive, which brakes to standstill.
    Fault,
    /// The drive's own command watchdog trips: quick stop, torque off, latched.
    DriveQuickStop,
    /// The request or configuration is refused before anything acts on it.
    Refuse,
    /// The runtime's processes end (parent-death signal) and the next launcher removes the
    /// shared memory left behind.
    Shutdown,
}

impl Reaction {
    pub fn name(self) -> &'static str {
        match self {
            Reaction::Continue => "continue",
            Reaction::Degrade => "degrade",
            Reaction::ControlledStop => "controlled_stop",
            Reaction::Fault => "fault",
            Reaction::DriveQuickStop => "drive_quick_stop",
            Reaction::Refuse => "refuse",
            Reaction::Shutdown => "shutdown",
        }
    }
}

/// One `[[fault]]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Fault {
    /// Free text naming the fault in tables, unique in the scenario.
    pub name: String,
    pub kind: FaultKind,
    /// Onset, seconds after the first move starts (ignored by configuration faults).
    #[serde(default)]
    pub at_s: f64,
    /// Length of the window, s; 0 = until the end of the run.
    #[serde(default)]
    pub duration_s: f64,
    /// Strength, unit per kind ([`FaultKind::magnitude_unit`]); 0 when unused.
    #[serde(default)]
    pub magnitude: f64,
    /// The documented expected reaction.
    pub expect: Reaction,
}

impl Fault {
    /// Onset after the start, ns.
    pub fn start_ns(&self) -> u64 {
        (self.at_s * 1e9).round() as u64
    }

    /// End after the start, ns (`u64::MAX` when permanent).
    pub fn end_ns(&self) -> u64 {
        if self.duration_s == 0.0 {
            u64::MAX
        } else {
            self.start_ns()
                .saturating_add((self.duration_s * 1e9).round() as u64)
        }
    }

    /// Whether the fault is active `since_start_ns` after the first move started.
    #[inline]
    pub fn active(&self, since_start_ns: u64) -> bool {
        since_start_ns >= self.start_ns() && since_start_ns < self.end_ns()
    }
}

/// A scenario file.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    #[serde(default, rename = "fault")]
    pub faults: Vec<Fault>,
}

/// Why a scenario was refused, naming fault, field, value and what was expected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScenarioError {
    #[error("scenario file: {0}")]
    Parse(String),
    #[error("scenario has no [[fault]]")]
    Empty,
    #[error("scenario has {count} faults: at most {max}")]
    TooMany { count: usize, max: usize },
    #[error("fault[{index}] (`{name}`): `{field}` = {value}: must be {expected}")]
    Invalid {
        index: usize,
        name: String,
        field: &'static str,
        value: String,
        expected: String,
    },
}

impl Scenario {
    /// Parses and validates a scenario file's text.
    pub fn from_toml_str(text: &str) -> Result<Self, ScenarioError> {
        let s: Scenario = toml::from_str(text).map_err(|e| ScenarioError::Parse(e.to_string()))?;
        s.validate()?;
        Ok(s)
    }

    /// Reads, parses and validates `path`.
    pub fn load(path: &Path) -> Result<Self, ScenarioError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| ScenarioError::Parse(format!("reading {}: {e}", path.display())))?;
        Self::from_toml_str(&text)
    }

    pub fn to_toml_string(&self) -> String {
        toml::to_string(self).expect("a scenario always serialises")
    }

    /// Checks every field of every fault.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        if self.faults.is_empty() {
            return Err(ScenarioError::Empty);
        }
        if self.faults.len() > MAX_FAULTS {
            return Err(ScenarioError::TooMany {
                count: self.faults.len(),
                max: MAX_FAULTS,
            });
        }
        for (index, f) in self.faults.iter().enumerate() {
            let bad = |field: &'static str, value: String, expected: String| {
                Err(ScenarioError::Invalid {
                    index,
                    name: f.name.clone(),
                    field,
                    value,
                    expected,
                })
            };
            if f.name.trim().is_empty() {
                return bad("name", format!("{:?}", f.name), "non-empty".into());
            }
            if self.faults[..index].iter().any(|g| g.name == f.name) {
                return bad(
                    "name",
                    format!("{:?}", f.name),
                    "unique in the scenario".into(),
                );
            }
            if !(f.at_s.is_finite() && (0.0..=MAX_AT_S).contains(&f.at_s)) {
                return bad("at_s", f.at_s.to_string(), format!("in [0, {MAX_AT_S}] s"));
            }
            if !(f.duration_s.is_finite() && (0.0..=MAX_DURATION_S).contains(&f.duration_s)) {
                return bad(
                    "duration_s",
                    f.duration_s.to_string(),
                    format!("in [0, {MAX_DURATION_S}] s (0 = permanent)"),
                );
            }
            if f.kind.needs_duration() && f.duration_s == 0.0 {
                return bad(
                    "duration_s",
                    "0".into(),
                    format!("> 0 for `{}` (it must end)", f.kind.name()),
                );
            }
            let (lo, hi, wording) = f.kind.magnitude_range();
            let zero_excluded = matches!(
                f.kind,
                FaultKind::AccelNoise
                    | FaultKind::EncoderJump
                    | FaultKind::FramesDelayed
                    | FaultKind::IoLatency
                    | FaultKind::IoJitter
                    | FaultKind::ControllerLatency
                    | FaultKind::ControllerJitter
                    | FaultKind::MoveOutsideStroke
            );
            let m = f.magnitude;
            if !(m.is_finite() && m >= lo && m <= hi) || (zero_excluded && m == 0.0) {
                return bad("magnitude", m.to_string(), wording.to_string());
            }
        }
        Ok(())
    }

    /// The faults injected at `site`.
    pub fn at_site(&self, site: FaultSite) -> impl Iterator<Item = &Fault> {
        self.faults.iter().filter(move |f| f.kind.site() == site)
    }
}

/// The first move's start as the processes see it: 0 until the launcher has written
/// `RUN_DIR/faults_t0`, then that CLOCK_MONOTONIC time in ns. A non-real-time thread polls the
/// file every 2 ms; the loop reads one atomic.
#[derive(Debug, Clone)]
pub struct StartClock {
    t0: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
}

impl StartClock {
    /// A clock that is already started at `t0_ns` (tests; 0 = never).
    pub fn fixed(t0_ns: u64) -> Self {
        Self {
            t0: Arc::new(AtomicU64::new(t0_ns)),
            stop: Arc::new(AtomicBool::new(true)),
        }
    }

    /// Starts the watcher thread on `run_dir/faults_t0`. Call before any real-time setup so the
    /// thread inherits neither pinning nor SCHED_FIFO.
    pub fn watch(run_dir: &Path) -> std::io::Result<Self> {
        let clock = Self {
            t0: Arc::new(AtomicU64::new(0)),
            stop: Arc::new(AtomicBool::new(false)),
        };
        let (t0, stop) = (clock.t0.clone(), clock.stop.clone());
        let path = run_dir.join(START_FILE);
        std::thread::Builder::new()
            .name("faults-t0".into())
            .spawn(move || {
                while !stop.load(Ordering::Relaxed) {
                    if let Some(v) = std::fs::read_to_string(&path)
                        .ok()
                        .and_then(|s| s.trim().parse::<u64>().ok())
                    {
                        t0.store(v, Ordering::SeqCst);
                        return;
                    }
                    std::thread::sleep(std::time::Duration::from_millis(2));
                }
            })?;
        Ok(clock)
    }

    /// The start, ns (0: not yet).
    #[inline]
    pub fn t0_ns(&self) -> u64 {
        self.t0.load(Ordering::Relaxed)
    }

    /// Time since the start at `now_ns`, `None` before it.
    #[inline]
    pub fn since_start(&self, now_ns: u64) -> Option<u64> {
        let t0 = self.t0_ns();
        (t0 != 0 && now_ns >= t0).then(|| now_ns - t0)
    }
}

impl Drop for StartClock {
    fn drop(&mut self) {
        if Arc::strong_count(&self.stop) == 1 {
            self.stop.store(true, Ordering::Relaxed);
        }
    }
}

/// Writes `t0_ns` to `run_dir/faults_t0` atomically (temporary file, then rename).
pub fn write_start(run_dir: &Path, t0_ns: u64) -> std::io::Result<()> {
    let tmp = run_dir.join(format!("{START_FILE}.tmp"));
    std::fs::write(&tmp, format!("{t0_ns}\n"))?;
    std::fs::rename(tmp, run_dir.join(START_FILE))
}

/// Extra sleep of the timing faults of one site, for the loop: constant latency or uniform
/// jitter while a fault's window is open. Deterministic (xorshift64* seeded once), no
/// allocation after [`DelaySchedule::new`].
#[derive(Debug, Clone)]
pub struct DelaySchedule {
    windows: Vec<(Fault, bool)>,
    state: u64,
}

impl DelaySchedule {
    /// The `latency` and `jitter` kinds of `scenario` (e.g. IoLatency / IoJitter).
    pub fn new(scenario: &Scenario, latency: FaultKind, jitter: FaultKind, seed: u64) -> Self {
        let windows = scenario
            .faults
            .iter()
            .filter(|f| f.kind == latency || f.kind == jitter)
            .map(|f| (f.clone(), f.kind == jitter))
            .collect();
        Self {
            windows,
            state: seed | 1,
        }
    }

    pub fn is_empty(&self) -> bool {
        self.windows.is_empty()
    }

    fn uniform(&mut self) -> f64 {
        // xorshift64* (Vigna 2016): ample for a test stimulus.
        self.state ^= self.state >> 12;
        self.state ^= self.state << 25;
        self.state ^= self.state >> 27;
        let x = self.state.wrapping_mul(0x2545_F491_4F6C_DD1D);
        (x >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Extra sleep now, ns (0 outside every window or before the start).
    #[inline]
    pub fn extra_ns(&mut self, since_start_ns: Option<u64>) -> u64 {
        let Some(t) = since_start_ns else { return 0 };
        let mut total = 0.0;
        for i in 0..self.windows.len() {
            let (active, magnitude, jitter) = {
                let (f, j) = &self.windows[i];
                (f.active(t), f.magnitude, *j)
            };
            if active {
                total += if jitter {
                    magnitude * self.uniform()
                } else {
                    magnitude
                };
            }
        }
        (total * 1e9) as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn one(kind: &str, extra: &str) -> String {
        format!("[[fault]]\nname = \"f\"\nkind = \"{kind}\"\nexpect = \"degrade\"\n{extra}\n")
    }

    #[test]
    fn parses_and_round_trips() {
        let s = Scenario::from_toml_str(&one(
            "accel_bias",
            "at_s = 0.2\nduration_s = 0.5\nmagnitude = 2.0",
        ))
        .unwrap();
        assert_eq!(s.faults[0].kind, FaultKind::AccelBias);
        assert_eq!(s.faults[0].expect, Reaction::Degrade);
        let again = Scenario::from_toml_str(&s.to_toml_string()).unwrap();
        assert_eq!(s, again);
    }

    #[test]
    fn every_kind_has_a_file_name_that_parses() {
        for k in FaultKind::ALL {
            let m = match k.magnitude_range() {
                (lo, hi, _) if lo.is_finite() => {
                    (lo + hi) / 2.0 + if lo == 0.0 { 0.001 } else { 0.0 }
                }
                _ => 0.0,
            };
            let m = if m == 0.0 && k == FaultKind::EncoderJump {
                0.01
            } else {
                m
            };
            let text = one(k.name(), &format!("duration_s = 0.1\nmagnitude = {m}"));
            let s = Scenario::from_toml_str(&text).unwrap_or_else(|e| panic!("{}: {e}", k.name()));
            assert_eq!(s.faults[0].kind, k);
        }
    }

    #[test]
    fn errors_name_the_field() {
        let e = Scenario::from_toml_str(&one("accel_bias", "at_s = -1")).unwrap_err();
        assert!(e.to_string().contains("`at_s` = -1"), "{e}");
        let e = Scenario::from_toml_str(&one("freeze_io", "")).unwrap_err();
        assert!(e.to_string().contains("`duration_s` = 0"), "{e}");
        let e = Scenario::from_toml_str(&one("io_latency", "magnitude = 0.5")).unwrap_err();
        assert!(e.to_string().contains("`magnitude` = 0.5"), "{e}");
        let e = Scenario::from_toml_str(&one("io_latency", "magnitude = nan")).unwrap_err();
        assert!(e.to_string().contains("`magnitude` = NaN"), "{e}");
        let e = Scenario::from_toml_str(&one("no_such_kind", "")).unwrap_err();
        assert!(matches!(e, ScenarioError::Parse(_)), "{e}");
        let e = Scenario::from_toml_str(&one("accel_bias", "colour = 1")).unwrap_err();
        assert!(e.to_string().contains("colour"), "{e}");
        assert_eq!(
            Scenario::from_toml_str("").unwrap_err(),
            ScenarioError::Empty
        );
        let two = one("accel_nan", "") + &one("accel_nan", "");
        let e = Scenario::from_toml_str(&two).unwrap_err();
        assert!(e.to_string().contains("unique"), "{e}");
    }

    #[test]
    fn windows_open_and_close() {
        let s = Scenario::from_toml_str(&one("accel_nan", "at_s = 0.1\nduration_s = 0.2")).unwrap();
        let f = &s.faults[0];
        assert!(!f.active(99_999_999));
        assert!(f.active(100_000_000));
        assert!(f.active(299_999_999));
        assert!(!f.active(300_000_000));
        let p = Scenario::from_toml_str(&one("accel_nan", "at_s = 0.1")).unwrap();
        assert!(p.faults[0].active(u64::MAX - 1));
    }

    #[test]
    fn delay_schedule_latency_is_constant_and_jitter_bounded() {
        let text = "[[fault]]\nname = \"a\"\nkind = \"io_latency\"\nat_s = 0.0\nduration_s = 1.0\nmagnitude = 0.001\nexpect = \"degrade\"\n\
                    [[fault]]\nname = \"b\"\nkind = \"io_jitter\"\nat_s = 2.0\nduration_s = 1.0\nmagnitude = 0.002\nexpect = \"degrade\"\n";
        let s = Scenario::from_toml_str(text).unwrap();
        let mut d = DelaySchedule::new(&s, FaultKind::IoLatency, FaultKind::IoJitter, 7);
        assert_eq!(d.extra_ns(None), 0);
        assert_eq!(d.extra_ns(Some(500_000_000)), 1_000_000);
        assert_eq!(d.extra_ns(Some(1_500_000_000)), 0);
        let mut seen_max = 0;
        for i in 0..10_000u64 {
            let x = d.extra_ns(Some(2_000_000_000 + i));
            assert!(x <= 2_000_000);
            seen_max = seen_max.max(x);
        }
        assert!(seen_max > 1_900_000, "jitter spans its range: {seen_max}");
    }

    #[test]
    fn start_clock_reads_the_file() {
        let dir = std::env::temp_dir().join(format!("fx_t0_test_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let c = StartClock::watch(&dir).unwrap();
        assert_eq!(c.since_start(10), None);
        write_start(&dir, 1234).unwrap();
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
        while c.t0_ns() == 0 && std::time::Instant::now() < deadline {
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        assert_eq!(c.t0_ns(), 1234);
        assert_eq!(c.since_start(2000), Some(766));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
