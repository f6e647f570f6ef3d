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
//!
//! What each kind is (name, magnitude unit and range, window, who injects it, how the verdict
//! classes it) is one table, [`KINDS`] (`faults/kinds.rs`), which validation, injectors,
//! catalogue and verdict read.

use serde::{Deserialize, Serialize};
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;

mod kinds;
pub use kinds::{
    DriveHold, Evidence, FaultKind, FaultProcess, FaultSite, KindSpec, LoopDelay, Magnitude, KINDS,
};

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
    /// The machine axis a sensor fault acts on, by name (`x`, `y`, ...); absent = the first
    /// axis. Faults of the whole sample (frames, loop timing) act on every axis whatever it
    /// says. Resolved against the machine's axis names by [`Scenario::axis_indices`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub axis: Option<String>,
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
            let spec = f.kind.spec();
            if spec.needs_duration && f.duration_s == 0.0 {
                return bad(
                    "duration_s",
                    "0".into(),
                    format!("> 0 for `{}` (it must end)", f.kind.name()),
                );
            }
            if let Some(axis) = &f.axis {
                if axis.trim().is_empty() {
                    return bad(
                        "axis",
                        format!("{axis:?}"),
                        "an axis name, non-empty".into(),
                    );
                }
            }
            if !spec.magnitude.accepts(f.magnitude) {
                return bad(
                    "magnitude",
                    f.magnitude.to_string(),
                    spec.magnitude.expected.to_string(),
                );
            }
        }
        Ok(())
    }

    /// The machine axis of every fault, as indices into `names` (the machine's axis names, in
    /// order), one per fault in file order: a fault without `axis` acts on axis 0. A name that
    /// is not an axis of the machine is refused naming the fault, the field `axis` and the
    /// valid names.
    pub fn axis_indices<S: AsRef<str>>(&self, names: &[S]) -> Result<Vec<usize>, ScenarioError> {
        self.faults
            .iter()
            .enumerate()
            .map(|(index, f)| match &f.axis {
                None => Ok(0),
                Some(axis) => names
                    .iter()
                    .position(|n| n.as_ref() == axis)
                    .ok_or_else(|| ScenarioError::Invalid {
                        index,
                        name: f.name.clone(),
                        field: "axis",
                        value: format!("{axis:?}"),
                        expected: format!(
                            "one of the machine's axes: {}",
                            names
                                .iter()
                                .map(|n| format!("{:?}", n.as_ref()))
                                .collect::<Vec<_>>()
                                .join(", ")
                        ),
                    }),
            })
            .collect()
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

    /// The loop delays of `site` in `scenario` (the kinds whose row has a
    /// [`KindSpec::loop_delay`] there).
    pub fn at_site(scenario: &Scenario, site: FaultSite, seed: u64) -> Self {
        let windows = scenario
            .at_site(site)
            .filter_map(|f| {
                let d = f.kind.spec().loop_delay?;
                Some((f.clone(), d == LoopDelay::Jitter))
            })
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
    fn axis_is_optional_and_absent_from_files_without_it() {
        let s = Scenario::from_toml_str(&one("accel_bias", "magnitude = 2.0")).unwrap();
        assert_eq!(s.faults[0].axis, None);
        // A file without `axis` serialises as before: no `axis` key appears.
        assert!(
            !s.to_toml_string().contains("axis"),
            "{}",
            s.to_toml_string()
        );
        let names = ["x", "y", "z"];
        assert_eq!(s.axis_indices(&names), Ok(vec![0]));

        let text = one("accel_bias", "magnitude = 2.0\naxis = \"z\"")
            + &one("frames_dropped", "duration_s = 0.1").replace("\"f\"", "\"g\"");
        let s = Scenario::from_toml_str(&text).unwrap();
        assert_eq!(s.faults[0].axis.as_deref(), Some("z"));
        assert_eq!(s.axis_indices(&names), Ok(vec![2, 0]));
        assert_eq!(Scenario::from_toml_str(&s.to_toml_string()).unwrap(), s);

        // An axis the machine does not have: the fault, the field and the valid names.
        let e = s.axis_indices(&["x", "y"]).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("fault[0] (`f`)")
                && msg.contains("`axis` = \"z\"")
                && msg.contains("\"x\", \"y\""),
            "{msg}"
        );
        let e = Scenario::from_toml_str(&one("accel_bias", "axis = \" \"")).unwrap_err();
        assert!(e.to_string().contains("`axis`"), "{e}");
    }

    #[test]
    fn every_kind_has_a_file_name_that_parses() {
        for k in FaultKind::ALL {
            let Magnitude {
                min: lo, max: hi, ..
            } = k.spec().magnitude;
            let m = if lo.is_finite() {
                (lo + hi) / 2.0 + if lo == 0.0 { 0.001 } else { 0.0 }
            } else {
                0.0
            };
            let m = if m == 0.0 && k == FaultKind::EncoderJump {
                0.01
            } else if k.spec().magnitude.integer {
                m.round()
            } else {
                m
            };
            let text = one(k.name(), &format!("duration_s = 0.1\nmagnitude = {m}"));
            let s = Scenario::from_toml_str(&text).unwrap_or_else(|e| panic!("{}: {e}", k.name()));
            assert_eq!(s.faults[0].kind, k);
        }
    }

    #[test]
    fn a_count_or_a_code_must_be_a_whole_number() {
        let e = Scenario::from_toml_str(&one("frames_lost", "magnitude = 1.5")).unwrap_err();
        assert!(
            e.to_string()
                .contains("`magnitude` = 1.5: must be a whole number in [1, 1000]"),
            "{e}"
        );
        let e = Scenario::from_toml_str(&one("drive_fault", "magnitude = 0")).unwrap_err();
        assert!(e.to_string().contains("`magnitude` = 0"), "{e}");
        assert!(Scenario::from_toml_str(&one("drive_fault", "magnitude = 8976")).is_ok());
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
    fn delay_schedule_at_a_site_takes_that_sites_loop_delays() {
        let text = "[[fault]]\nname = \"a\"\nkind = \"io_latency\"\nduration_s = 1.0\nmagnitude = 0.001\nexpect = \"degrade\"\n\
                    [[fault]]\nname = \"b\"\nkind = \"controller_jitter\"\nduration_s = 1.0\nmagnitude = 0.002\nexpect = \"degrade\"\n\
                    [[fault]]\nname = \"c\"\nkind = \"frames_delayed\"\nduration_s = 1.0\nmagnitude = 0.004\nexpect = \"degrade\"\n\
                    [[fault]]\nname = \"d\"\nkind = \"io_jitter\"\nduration_s = 1.0\nmagnitude = 0.003\nexpect = \"degrade\"\n";
        let s = Scenario::from_toml_str(text).unwrap();
        for (site, latency, jitter) in [
            (FaultSite::Io, FaultKind::IoLatency, FaultKind::IoJitter),
            (
                FaultSite::Controller,
                FaultKind::ControllerLatency,
                FaultKind::ControllerJitter,
            ),
        ] {
            let mut by_site = DelaySchedule::at_site(&s, site, 7);
            let mut by_kinds = DelaySchedule::new(&s, latency, jitter, 7);
            assert_eq!(by_site.windows.len(), by_kinds.windows.len());
            for i in 0..1000u64 {
                let t = Some(i * 1_000_000);
                assert_eq!(by_site.extra_ns(t), by_kinds.extra_ns(t));
            }
        }
        assert!(DelaySchedule::at_site(&s, FaultSite::Launcher, 7).is_empty());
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
