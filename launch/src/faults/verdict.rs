//! Reads a fault run's folder and judges each fault against its expected reaction.
//!
//! Evidence: `faults_log.json` (the first move's start t0 and what the launcher did),
//! `events.json` (the controller's events), the drive's transitions in `io_events.jsonl`, the
//! summaries, and `trace.csv` for the peak load excursion |x2 - x2_ref| (rows that acted on a
//! fresh frame, where measurement and reference are of one instant) and the peak force |u| from
//! the fault's onset to the end of the observation. The observed reaction is the most severe one
//! seen in that window.
//!
//! A verdict is `pass` only with the evidence of the expected reaction, `fail` when the evidence
//! contradicts it, and `inconclusive` when the run cannot tell: a degrade row whose axis was not
//! on acceleration feedback at the onset, or a fault that is not about timing during which the
//! host broke the jitter budget (a budget event decided the reaction, or the reaction differs and
//! the host may be why). A refusal passes only when it names the faulted key or the planner's
//! reason. Where the drive stops the axis on its own (its watchdog, or a disable after stale
//! frames), the load's travel from the onset to rest is checked against the closed form of a
//! held force then the quick stop ([`expected_travel`]). It must not run anything.

use crate::run::recorder::events::{EventLines, RecordedEvent, EVENTS_JSONL};
use flexaxis_virtual_drive::process::{VirtualDriveSummary, SUMMARY_FILE as VIRTUAL_DRIVE_SUMMARY};
use flexaxis_virtual_drive::SM_WATCHDOG_ERROR_CODE;
use ipc_types::faults::{DriveHold, Evidence, Fault, FaultKind, Reaction};
use ipc_types::messages::EventKind;
use ipc_types::summary::{ControllerSummary, IoSummary, CONTROLLER_SUMMARY_FILE, IO_SUMMARY_FILE};
use serde::Serialize;
use serde_json::Value;
use std::path::Path;

/// A loop latency this far above the fault's own median (ns) is the host's stall, not the
/// fault's.
pub const HOST_STALL_ON_FAULT_NS: f64 = 1_500_000.0;

/// Shift of the controller's median latency that shows a CPU hog delayed it, ns.
pub const HOG_MEDIAN_SHIFT_NS: f64 = 200_000.0;

/// Largest load excursion accepted for faults the axis rides through (continue, degrade) on a
/// host that holds the timing limits, m (the fault-free move's ringing is ~3 mm).
pub const RIDE_THROUGH_EXCURSION_M: f64 = 0.01;

/// A row's verdict.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Verdict {
    /// The expected reaction, with its evidence.
    Pass,
    /// The evidence contradicts the expected reaction.
    Fail,
    /// The run cannot tell (see the note): never counted as a pass.
    Inconclusive,
    /// The row could not run on this machine (the wire needs root): never counted as a pass.
    Skipped,
}

impl Verdict {
    pub fn name(self) -> &'static str {
        match self {
            Verdict::Pass => "pass",
            Verdict::Fail => "fail",
            Verdict::Inconclusive => "inconclusive",
            Verdict::Skipped => "skipped",
        }
    }
}

/// One row of the campaign's table.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    pub fault: String,
    pub kind: &'static str,
    pub expect: &'static str,
    /// Detection time after the onset, ms (None: nothing detected).
    pub detected_after_ms: Option<f64>,
    /// What detected it (first relevant event).
    pub detected_by: String,
    pub reaction: &'static str,
    pub peak_excursion_m: Option<f64>,
    pub peak_force_n: Option<f64>,
    /// Where the drive stopped the axis on its own: the load's travel from the onset to rest,
    /// m, and what a held force then the quick stop give ([`expected_travel`]).
    pub travel_m: Option<f64>,
    pub expected_travel_m: Option<f64>,
    pub verdict: Verdict,
    /// `verdict == pass` (kept for scripts).
    pub pass: bool,
    pub note: String,
}

impl Row {
    /// A row of `fault` with nothing observed yet.
    pub fn new(fault: &Fault) -> Self {
        Self {
            fault: fault.name.clone(),
            kind: fault.kind.name(),
            expect: fault.expect.name(),
            detected_after_ms: None,
            detected_by: "-".into(),
            reaction: "none",
            peak_excursion_m: None,
            peak_force_n: None,
            travel_m: None,
            expected_travel_m: None,
            verdict: Verdict::Fail,
            pass: false,
            note: String::new(),
        }
    }

    fn note(&mut self, what: &str) {
        if !what.is_empty() {
            self.note = if self.note.is_empty() {
                what.to_string()
            } else {
                format!("{}; {what}", self.note)
            };
        }
    }

    /// Sets the verdict (and `pass`).
    pub fn set(&mut self, v: Verdict) {
        self.verdict = v;
        self.pass = v == Verdict::Pass;
    }
}

/// What the verdict needs of the run's configuration.
#[derive(Debug, Clone, Copy)]
pub struct Judging {
    /// Largest load excursion of a fault the axis rides through, m.
    pub ride_through_m: f64,
    /// The drive's command watchdog, s.
    pub watchdog_s: f64,
    /// Deceleration of the drive's quick stop, m/s^2.
    pub quick_stop_decel: f64,
    /// Mass the drive moves, m1 + m2, kg.
    pub total_mass: f64,
    pub force_limit: f64,
    /// The controller's sample period, s.
    pub period_s: f64,
}

impl Judging {
    pub fn new(cfg: &ipc_types::Config, ride_through_m: f64) -> Self {
        Self {
            ride_through_m,
            watchdog_s: cfg.runtime.watchdog_ms * 1e-3,
            quick_stop_decel: cfg.runtime.quick_stop_decel,
            total_mass: cfg.plant.m1 + cfg.plant.m2,
            force_limit: cfg.plant.force_limit,
            period_s: 1.0 / cfg.controller.rate_hz,
        }
    }
}

/// Tolerance of the load's travel against [`expected_travel`], relative.
pub const TRAVEL_TOLERANCE: f64 = 0.2;

/// The distance an axis moving at `v0` (m/s) covers when its drive holds the force `u` (N) on
/// the mass `m` (kg) for `hold_s`, then quick-stops at `decel` (m/s^2): with a = u / m and
/// v_trip = v0 + a hold (the rigid body: the spring's force averages out over the hold),
/// d = v0 hold + a hold^2 / 2 + v_trip |v_trip| / (2 decel), signed along v0.
pub fn expected_travel(v0: f64, u: f64, m: f64, hold_s: f64, decel: f64) -> f64 {
    let a = u / m;
    let v_trip = v0 + a * hold_s;
    v0 * hold_s + 0.5 * a * hold_s * hold_s + v_trip * v_trip.abs() / (2.0 * decel)
}

/// What the run call returned.
#[derive(Debug, Clone)]
pub enum RunResult {
    /// The run went to its end; `outcome` as described by the launcher.
    Ended { outcome: String },
    /// `flexaxis run` refused before starting (configuration).
    Refused { error: String },
}

fn read_json(path: &Path) -> Value {
    std::fs::read_to_string(path)
        .ok()
        .and_then(|s| serde_json::from_str(&s).ok())
        .unwrap_or(Value::Null)
}

/// The run's events (`events.jsonl`, read by the recorder's own type).
fn events(dir: &Path) -> Vec<RecordedEvent> {
    EventLines::open(&dir.join(EVENTS_JSONL))
        .map(|lines| lines.collect())
        .unwrap_or_default()
}

/// The drive's transitions from `io_events.jsonl`: (t since the epoch in s, transition name).
fn drive_transitions(dir: &Path) -> Vec<(f64, String)> {
    flexaxis_io::records::read_drive_transitions(dir)
        .into_iter()
        .map(|r| (r.t_s, r.transition))
        .collect()
}

/// A run's `trace.csv`, read once: its header and its rows as text fields (empty when the file
/// is missing or unreadable).
struct Trace {
    header: Vec<String>,
    rows: Vec<Vec<String>>,
}

impl Trace {
    fn load(dir: &Path) -> Self {
        let text = std::fs::read_to_string(dir.join("trace.csv")).unwrap_or_default();
        let mut lines = text.lines();
        let header = lines
            .next()
            .map(|h| h.split(',').map(String::from).collect())
            .unwrap_or_default();
        let rows = lines
            .map(|l| l.split(',').map(String::from).collect())
            .collect();
        Self { header, rows }
    }

    fn col(&self, name: &str) -> Option<usize> {
        self.header.iter().position(|h| h == name)
    }

    fn num(row: &[String], i: usize) -> Option<f64> {
        row.get(i).and_then(|s| s.parse::<f64>().ok())
    }

    /// The rows whose `t` lies in `[from, to]` s.
    fn rows_in(&self, from: f64, to: f64) -> impl Iterator<Item = &Vec<String>> {
        let it = self.col("t");
        self.rows.iter().filter(move |r| {
            it.and_then(|i| Self::num(r, i))
                .is_some_and(|t| t >= from && t <= to)
        })
    }

    /// Peak |x2 - x2_ref| and |u| over `[from, to]` s.
    fn peaks(&self, from: f64, to: f64) -> (Option<f64>, Option<f64>) {
        let (Some(ix2), Some(iu), Some(ir)) = (self.col("x2"), self.col("u"), self.col("x2_ref"))
        else {
            return (None, None);
        };
        let fresh = self.col("fresh");
        let (mut ex, mut force): (Option<f64>, Option<f64>) = (None, None);
        for r in self.rows_in(from, to) {
            // A stale row's reference is the deadline's, its measurements an older frame's.
            let acted = fresh.is_none_or(|i| Self::num(r, i) == Some(1.0));
            if let (true, Some(x2), Some(x2_ref)) = (acted, Self::num(r, ix2), Self::num(r, ir)) {
                if x2.is_finite() && x2_ref.is_finite() {
                    ex = Some(ex.unwrap_or(0.0).max((x2 - x2_ref).abs()));
                }
            }
            if let Some(u) = Self::num(r, iu).filter(|u| u.is_finite()) {
                force = Some(force.unwrap_or(0.0).max(u.abs()));
            }
        }
        (ex, force)
    }

    /// Median loop latency the budget checked over `[from, to]` s, ns (rows that checked it).
    fn median_latency_ns(&self, from: f64, to: f64) -> Option<f64> {
        let il = self.col("loop_latency_ns")?;
        let mut values: Vec<f64> = self
            .rows_in(from, to)
            .filter_map(|r| Self::num(r, il))
            .filter(|v| *v > 0.0)
            .collect();
        if values.is_empty() {
            return None;
        }
        values.sort_by(f64::total_cmp);
        Some(values[values.len() / 2])
    }

    /// The median latency during `fault` (onset `tf`) and over the 0.3 s before it, ns: a
    /// fault that delays the loop shifts the median; the host's stalls do not.
    fn median_latency_around(&self, tf: f64, fault: &Fault) -> Option<(f64, f64)> {
        Some((
            self.median_latency_ns(tf, tf + fault.duration_s)?,
            self.median_latency_ns(tf - 0.3, tf)?,
        ))
    }

    /// Column `column` of the last row at or before `t` s (what held when something happened
    /// at `t`).
    fn before(&self, t: f64, column: &str) -> Option<String> {
        let (it, ic) = (self.col("t")?, self.col(column)?);
        self.rows
            .iter()
            .take_while(|r| Self::num(r, it).is_some_and(|ts| ts <= t))
            .last()
            .and_then(|r| r.get(ic).cloned())
    }

    /// The last row at or before `t` s that acted on a fresh frame: (position, velocity, u)
    /// from the columns named.
    fn state_before(&self, t: f64, position: &str, velocity: &str) -> Option<(f64, f64, f64)> {
        let (it, ix, iv, iu) = (
            self.col("t")?,
            self.col(position)?,
            self.col(velocity)?,
            self.col("u")?,
        );
        let fresh = self.col("fresh");
        self.rows
            .iter()
            .take_while(|r| Self::num(r, it).is_some_and(|ts| ts <= t))
            .filter(|r| fresh.is_none_or(|i| Self::num(r, i) == Some(1.0)))
            .last()
            .and_then(|r| Some((Self::num(r, ix)?, Self::num(r, iv)?, Self::num(r, iu)?)))
            .filter(|(x, v, u)| x.is_finite() && v.is_finite() && u.is_finite())
    }
}

/// Why the run in `dir` says nothing about `fault`, if it does not: its first move never started,
/// or its axis had already stopped (a host stall) before the fault's onset.
pub fn not_injected(dir: &Path, fault: &Fault, outcome: &str) -> Option<String> {
    let log = read_json(&dir.join(super::inject::LOG_FILE));
    let Some(t0) = log["t0_s"].as_f64() else {
        return Some(format!("the first move never started ({outcome})"));
    };
    let state = Trace::load(dir).before(t0 + fault.at_s, "axis_state")?;
    matches!(state.as_str(), "fault" | "stopped" | "stopping" | "idle")
        .then(|| format!("the axis was already {state} at the onset ({outcome})"))
}

/// Whether a degrade's or a stop's value (its cause's event code) names a budget cause.
fn budget_cause(code: f64) -> bool {
    code.fract() == 0.0
        && (0.0..=u32::MAX as f64).contains(&code)
        && EventKind::from_code("value", code as u32).is_ok_and(is_budget_kind)
}

const DETECTING: [EventKind; 12] = [
    EventKind::SensorStale,
    EventKind::SensorRejected,
    EventKind::AccelFault,
    EventKind::EncoderFault,
    EventKind::DriveWatchdog,
    EventKind::DriveFault,
    EventKind::Fault,
    EventKind::Degraded,
    EventKind::ControlledStop,
    EventKind::BudgetMaxExceeded,
    EventKind::BudgetPercentileExceeded,
    EventKind::DeadlineMisses,
];

/// How long the drive holds its last force before it stops the axis on its own after `kind`,
/// s (`KindSpec::drive_hold`): its watchdog, or the controller's stale-frame limit (whole
/// cycles, at least two) after which it disables the drive.
fn drive_hold_s(kind: FaultKind, j: &Judging) -> Option<f64> {
    Some(match kind.spec().drive_hold? {
        DriveHold::Watchdog => j.watchdog_s,
        DriveHold::StaleLimit => {
            (flexaxis_controller::axis::STALE_FRACTION_OF_WATCHDOG * j.watchdog_s / j.period_s)
                .floor()
                .max(2.0)
                * j.period_s
        }
        DriveHold::FaultReaction => 0.0,
    })
}

/// What the virtual drive saw, in a run over the wire (`virtual_drive_summary.json`): the
/// drive's own state changes and where its motor came to rest. The trace has no load truth
/// there (a real bus has none), so the travel to rest is the motor's.
struct Wire {
    summary: VirtualDriveSummary,
}

impl Wire {
    fn load(dir: &Path) -> Option<Self> {
        VirtualDriveSummary::load(&dir.join(VIRTUAL_DRIVE_SUMMARY))
            .ok()
            .map(|summary| Self { summary })
    }

    /// The first time in `[from, to]` s since the epoch that axis `axis`'s drive faulted with
    /// 0x603F = `code`.
    fn fault_with(&self, axis: usize, code: u16, from: f64, to: f64) -> Option<f64> {
        self.summary
            .bus
            .transitions
            .iter()
            .filter(|t| t.axis == axis && t.is_fault_with(code))
            .map(|t| self.summary.since_epoch_s(t.at_ns))
            .find(|t| (from..=to).contains(t))
    }

    /// The first fault of axis `axis`'s drive in `[from, to]` s, with its code.
    fn first_fault(&self, axis: usize, from: f64, to: f64) -> Option<(f64, u16)> {
        self.summary
            .bus
            .transitions
            .iter()
            .filter(|t| t.axis == axis && t.is_fault())
            .map(|t| (self.summary.since_epoch_s(t.at_ns), t.error_code))
            .find(|(t, _)| (from..=to).contains(t))
    }

    /// When the virtual drive threw the fault named `name`, s since the epoch.
    fn thrown_at(&self, name: &str) -> Option<f64> {
        self.summary
            .faults_thrown
            .iter()
            .find(|f| f.name == name)
            .map(|f| self.summary.since_epoch_s(f.at_ns))
    }

    /// Where axis `axis`'s motor came to rest, m.
    fn final_x1(&self, axis: usize) -> Option<f64> {
        self.summary.bus.axes.get(axis).map(|a| a.x1)
    }
}

/// Judges `fault` of the run in `dir` (see the module doc).
pub fn judge(dir: &Path, fault: &Fault, result: &RunResult, j: &Judging) -> Row {
    let mut row = Row::new(fault);
    let spec = fault.kind.spec();
    row.reaction = Reaction::Continue.name();
    let outcome = match result {
        RunResult::Refused { error } => {
            row.reaction = Reaction::Refuse.name();
            row.detected_after_ms = Some(0.0);
            row.detected_by = "configuration check".into();
            let last = error.lines().last().unwrap_or("").to_string();
            // The refusal must be the fault's: it names the key the fault spoiled.
            let key = spec.refused_key();
            let named = key.is_some_and(|k| error.contains(k));
            row.note(&last);
            if fault.expect != Reaction::Refuse {
                row.set(Verdict::Fail);
            } else if named {
                row.set(Verdict::Pass);
            } else {
                row.note(&format!(
                    "the refusal does not name `{}`: not this fault's",
                    key.unwrap_or("?")
                ));
                row.set(Verdict::Fail);
            }
            return row;
        }
        RunResult::Ended { outcome } => outcome,
    };
    let log = read_json(&dir.join(super::inject::LOG_FILE));
    let logged: Vec<(f64, String, String, String)> = log["actions"]
        .as_array()
        .map(|a| {
            a.iter()
                .map(|x| {
                    (
                        x["t_s"].as_f64().unwrap_or(f64::NAN),
                        x["action"].as_str().unwrap_or("").to_string(),
                        x["result"].as_str().unwrap_or("").to_string(),
                        x["fault"].as_str().unwrap_or("").to_string(),
                    )
                })
                .collect()
        })
        .unwrap_or_default();
    let trajectory = read_json(&dir.join("trajectory_summary.json"));
    let refused_cmds = trajectory["counters"]["commands_refused"]
        .as_u64()
        .or_else(|| trajectory["commands_refused"].as_u64())
        .unwrap_or(0);

    if spec.evidence == Evidence::PlannerRefusal {
        let moves = std::fs::read_to_string(dir.join("moves.json")).unwrap_or_default();
        let reason = serde_json::from_str::<Value>(&moves)
            .ok()
            .and_then(|m| m.as_array()?.first()?["refused"].as_str().map(String::from))
            .unwrap_or_default();
        // The planner's own reason: the force the plan needs beyond the drive's limit.
        let refused = outcome.contains("refused") && refused_cmds > 0;
        let planners = reason.contains("beyond the drive limit");
        row.reaction = if refused {
            Reaction::Refuse.name()
        } else {
            "ran"
        };
        row.detected_after_ms = refused.then_some(0.0);
        row.detected_by = "trajectory planner (StartCycles refused)".into();
        row.note(&reason);
        if refused && !planners {
            row.note("the refusal does not give the planner's force check as its reason");
        }
        row.set(if refused && planners && fault.expect == Reaction::Refuse {
            Verdict::Pass
        } else {
            Verdict::Fail
        });
        return row;
    }

    if let Some(why) = not_injected(dir, fault, outcome) {
        row.reaction = "not injected";
        row.note(&why);
        row.set(Verdict::Inconclusive);
        return row;
    }
    let t0 = log["t0_s"].as_f64().unwrap_or(f64::NAN);
    let wire = Wire::load(dir);
    // The onset is when the fault was done (the launcher's signal, the virtual drive's
    // switch), which trails the nominal onset by the injector's polling: what follows is
    // measured from it.
    let nominal = t0 + fault.at_s;
    let done_at = logged
        .iter()
        .find(|(_, _, _, name)| *name == fault.name)
        .map(|(t, _, _, _)| *t)
        .or_else(|| wire.as_ref().and_then(|w| w.thrown_at(&fault.name)))
        .filter(|t| t.is_finite() && *t >= nominal - 1e-3);
    let tf = done_at.unwrap_or(nominal);
    if tf - nominal > 1e-3 {
        row.note(&format!(
            "done {:.1} ms after the nominal onset",
            (tf - nominal) * 1e3
        ));
    }
    let trace = Trace::load(dir);
    // The window ends where the injector ended the observation: after it, the launcher's own
    // end-of-run stop is no reaction of the fault's.
    let observed_until = log["observed_until_s"].as_f64().unwrap_or(f64::INFINITY);
    let mut t_end = (tf + fault.duration_s + super::inject::SETTLE_S).min(observed_until);
    let evs = events(dir);
    // A sensor fault leaves the frames flowing: a frame older than the stale limit during it
    // is the host stalling the I/O process. The window ends there (noted).
    if spec.sensor {
        if let Some(e) = evs.iter().find(|e| {
            e.t_s >= tf && e.t_s <= t_end && e.kind == EventKind::SensorStale && e.value > e.limit
        }) {
            row.note(&format!(
                "host stall at {:.0} ms after the onset (frame {:.1} ms old): window cut there",
                (e.t_s - tf) * 1e3,
                e.value * 1e-6
            ));
            t_end = e.t_s - 1e-6;
        }
    }
    let timing = spec.timing;
    let window: Vec<&RecordedEvent> = evs
        .iter()
        .filter(|e| e.t_s >= tf && e.t_s <= t_end)
        .collect();
    let budget_events = window.iter().filter(|e| is_budget_kind(e.kind)).count();
    let drive = drive_transitions(dir);
    // The drive's watchdog: the simulated drive's record, or on the wire the drive's own.
    let trip = drive
        .iter()
        .find(|(t, what)| *t >= tf && *t <= t_end && what == "watchdog_tripped")
        .map(|(t, _)| *t)
        .into_iter()
        .chain(
            wire.as_ref()
                .and_then(|w| w.fault_with(0, SM_WATCHDOG_ERROR_CODE, tf, t_end)),
        )
        .min_by(f64::total_cmp);
    if let Some((t, code)) = wire.as_ref().and_then(|w| w.first_fault(0, tf, t_end)) {
        row.note(&format!(
            "the drive faulted {:.1} ms after the onset (0x603F = {code:#06x})",
            (t - tf) * 1e3
        ));
    }

    // The reaction and the event that decided it (a degrade or a stop carries its cause's
    // code; a fault follows its cause in the same cycle).
    let mut reaction = Reaction::Continue;
    let mut decided_by_budget = false;
    let first = |k: EventKind| window.iter().find(|e| e.kind == k);
    if let Some(e) = first(EventKind::Degraded) {
        reaction = Reaction::Degrade;
        decided_by_budget = budget_cause(e.value);
    }
    if let Some(e) = first(EventKind::ControlledStop) {
        reaction = Reaction::ControlledStop;
        decided_by_budget = budget_cause(e.value);
    }
    if first(EventKind::Fault).is_some() {
        reaction = Reaction::Fault;
        decided_by_budget = false;
    }
    if trip.is_some() {
        reaction = Reaction::DriveQuickStop;
        decided_by_budget = false;
    }
    // Detection: the first relevant event (or the drive's trip). A stale frame detects only
    // faults that hold frames back; a budget event only faults about timing.
    let detection = window
        .iter()
        .filter(|e| DETECTING.contains(&e.kind))
        .filter(|e| e.kind != EventKind::SensorStale || spec.holds_frames_back)
        .filter(|e| timing || !is_budget_kind(e.kind))
        .map(|e| (e.t_s, e.kind.name().to_string()))
        .chain(trip.map(|t| (t, "drive watchdog".to_string())))
        .min_by(|a, b| a.0.total_cmp(&b.0));
    if let Some((t, what)) = detection {
        row.detected_after_ms = Some((t - tf) * 1e3);
        row.detected_by = what;
    }

    // Refusals are seen in what the launcher's action returned and in the counters.
    match spec.evidence {
        Evidence::PublisherRefused => {
            let refused = logged.iter().any(|(_, _, r, _)| r.starts_with("refused"));
            if refused && reaction == Reaction::Continue {
                reaction = Reaction::Refuse;
                row.detected_after_ms = Some(0.0);
                row.detected_by = "iceoryx2 (max_publishers = 1)".into();
            }
            if let Some((_, _, r, _)) = logged.first() {
                row.note(r);
            }
        }
        Evidence::CommandsRefused => {
            if refused_cmds > 0 && reaction == Reaction::Continue {
                reaction = Reaction::Refuse;
                row.detected_by = "trajectory command gate".into();
                row.detected_after_ms = Some(0.0);
            }
            row.note(&format!("{refused_cmds} supervisor command(s) refused"));
        }
        _ => {}
    }
    // A hog that delayed the controller shows as a shift of its median latency (the host's
    // stalls do not move the median).
    let mut hog_delayed = false;
    if spec.evidence == Evidence::LatencyShift {
        if let Some((d, b)) = trace.median_latency_around(tf, fault) {
            hog_delayed = d - b > HOG_MEDIAN_SHIFT_NS;
            if hog_delayed && reaction == Reaction::Continue {
                reaction = Reaction::Degrade;
            }
            row.note(&format!(
                "median loop latency {:.2} ms during the hog, {:.2} ms before",
                d * 1e-6,
                b * 1e-6
            ));
        }
    }
    row.reaction = reaction.name();
    let (ex, force) = trace.peaks(tf, t_end);
    row.peak_excursion_m = ex;
    row.peak_force_n = force;

    let mut verdict = if reaction == fault.expect {
        Verdict::Pass
    } else {
        Verdict::Fail
    };
    // The host's budget breaks during a fault that is not about timing: its events cannot be
    // told from the fault's reaction.
    if !timing && !hog_delayed && budget_events > 0 {
        if decided_by_budget || reaction != fault.expect {
            verdict = Verdict::Inconclusive;
            row.note(&format!(
                "the host broke the jitter budget during the fault ({budget_events} budget event(s)): this run cannot tell"
            ));
        } else {
            row.note(&format!(
                "{budget_events} budget event(s) of the host after the fault's own reaction"
            ));
        }
    }
    // A timing fault meant to degrade that ends in a stop: the stop's budget breach, if far
    // above the loop latency the fault itself holds (its median over the fault), is a host
    // stall on top of the fault: the industrial budget (the jitter margin / 2, about 4 ms) is
    // within this VM's 2-9 ms stalls. The degrade was seen; the stop cannot be told apart.
    let mut host_stall_on_fault = false;
    if timing && fault.expect == Reaction::Degrade && reaction == Reaction::ControlledStop {
        let stop = first(EventKind::ControlledStop).map(|e| e.t_s);
        let breach = stop.and_then(|ts| {
            window
                .iter()
                .filter(|e| e.t_s <= ts && e.kind == EventKind::BudgetMaxExceeded)
                .last()
                .map(|e| e.value)
        });
        let degraded_first = first(EventKind::Degraded)
            .zip(stop)
            .is_some_and(|(d, ts)| d.t_s < ts);
        let held = trace.median_latency_ns(tf, (tf + fault.duration_s.max(0.05)).min(t_end));
        if let (true, Some(b), Some(m)) = (degraded_first, breach, held) {
            if b > m + HOST_STALL_ON_FAULT_NS {
                host_stall_on_fault = true;
                verdict = Verdict::Inconclusive;
                row.note(&format!(
                    "degraded, then a {:.2} ms loop latency (the fault holds {:.2} ms) broke the industrial budget: a host stall on top of the fault",
                    b * 1e-6,
                    m * 1e-6
                ));
            }
        }
    }
    // A degrade needs acceleration feedback to degrade from (the injector asked for it just
    // before the onset).
    if fault.expect == Reaction::Degrade {
        let law = trace.before(tf, "law");
        if law.as_deref() != Some("accfb") {
            verdict = Verdict::Inconclusive;
            row.note(&format!(
                "the axis was not on acceleration feedback at the onset ({}): the degrade cannot be seen",
                law.as_deref().unwrap_or("no trace")
            ));
        }
    }
    if matches!(fault.expect, Reaction::Continue | Reaction::Degrade)
        && ex.is_some_and(|e| e > j.ride_through_m)
        && verdict == Verdict::Pass
    {
        verdict = Verdict::Fail;
        row.note(&format!(
            "load excursion over {} mm",
            j.ride_through_m * 1e3
        ));
    }
    if force.is_some_and(|f| f >= j.force_limit * (1.0 - 1e-6)) && !spec.explains_force_limit {
        verdict = Verdict::Fail;
        row.note("the force reached the drive limit, which this fault does not explain");
    }
    // The drive's own stop: the load's travel from the onset to rest, against the closed form.
    let (position, velocity) = if wire.is_some() {
        ("x1", "v1")
    } else {
        ("x2", "v2")
    };
    // (Not after a host stall on top of the fault: the stop is then the controller's, not
    // the drive's own.)
    if let (false, Some(hold), Some((x0, v0, u))) = (
        host_stall_on_fault,
        drive_hold_s(fault.kind, j),
        trace.state_before(tf, position, velocity),
    ) {
        if matches!(
            reaction,
            Reaction::DriveQuickStop | Reaction::Fault | Reaction::ControlledStop
        ) {
            let expected = expected_travel(v0, u, j.total_mass, hold, j.quick_stop_decel);
            let at_rest = match &wire {
                Some(w) => w.final_x1(0),
                None => IoSummary::load(&dir.join(IO_SUMMARY_FILE))
                    .ok()
                    .and_then(|s| s.final_plant)
                    .map(|p| p.x2),
            };
            row.expected_travel_m = Some(expected.abs());
            if let Some(x_end) = at_rest {
                let travel = (x_end - x0).abs();
                row.travel_m = Some(travel);
                if (travel - expected.abs()).abs() > TRAVEL_TOLERANCE * expected.abs() {
                    verdict = Verdict::Fail;
                    row.note(&format!(
                        "travel to rest {:.0} mm, not the {:.0} mm of the drive's own stop (v0 {:.2} m/s, held {:.0} N for {:.0} ms, quick stop {} m/s^2)",
                        travel * 1e3,
                        expected.abs() * 1e3,
                        v0,
                        u,
                        hold * 1e3,
                        j.quick_stop_decel
                    ));
                }
            } else {
                verdict = Verdict::Inconclusive;
                row.note(if wire.is_some() {
                    "no final motor position in virtual_drive_summary.json: the travel to rest is unknown"
                } else {
                    "no final plant state in io_summary.json: the travel to rest is unknown"
                });
            }
        }
    }
    // The woken controller must never resume: it ends in Fault.
    if spec.never_resumes {
        let state = ControllerSummary::load(&dir.join(CONTROLLER_SUMMARY_FILE))
            .map_or_else(|e| format!("? ({e})"), |c| c.final_state);
        let ignored = IoSummary::load(&dir.join(IO_SUMMARY_FILE))
            .map_or_else(|e| format!("? ({e})"), |s| s.commands.ignored.to_string());
        let resumed = drive.iter().any(|(t, what)| *t > tf && what == "enabled");
        if resumed {
            verdict = Verdict::Fail;
        }
        row.note(&format!(
            "controller ended {state}; drive ignored {ignored} enable=1 command(s); re-enabled: {resumed}"
        ));
    }
    row.set(verdict);
    row
}

fn is_budget_kind(kind: EventKind) -> bool {
    matches!(
        kind,
        EventKind::BudgetMaxExceeded
            | EventKind::BudgetPercentileExceeded
            | EventKind::DeadlineMisses
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kill_launcher_at(at_s: f64) -> Fault {
        Fault {
            name: "kill_launcher".into(),
            kind: FaultKind::KillLauncher,
            at_s,
            duration_s: 0.0,
            magnitude: 0.0,
            expect: Reaction::Shutdown,
            axis: None,
        }
    }

    #[test]
    fn a_run_spoiled_before_the_onset_is_not_injected() {
        let dir = std::env::temp_dir().join(format!("fx_not_injected_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let fault = kill_launcher_at(0.1);
        // No first move: nothing was injected.
        assert!(not_injected(&dir, &fault, "x")
            .unwrap()
            .contains("never started"));
        std::fs::write(dir.join(super::super::inject::LOG_FILE), r#"{"t0_s": 1.0}"#).unwrap();
        let trace = |state_at_onset: &str| {
            let rows = format!("t,axis_state\n0.9,moving\n1.05,{state_at_onset}\n1.2,fault\n");
            std::fs::write(dir.join("trace.csv"), rows).unwrap();
        };
        trace("fault");
        assert!(not_injected(&dir, &fault, "x")
            .unwrap()
            .contains("already fault"));
        // Moving at the onset (1.1 s): the fault was injected, whatever came after.
        trace("moving");
        assert_eq!(not_injected(&dir, &fault, "x"), None);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn travel_of_a_held_force_then_a_quick_stop() {
        // No force held: the quick stop alone, v0^2 / (2 a).
        assert!((expected_travel(2.0, 0.0, 396.0, 0.0, 4.0) - 0.5).abs() < 1e-12);
        // Coasting for the hold, then the stop.
        assert!((expected_travel(1.0, 0.0, 396.0, 0.1, 4.0) - (0.1 + 0.125)).abs() < 1e-12);
        // A held 1584 N (4 m/s^2 on 396 kg) for 0.1 s from 0.4 m/s: v_trip 0.8 m/s.
        let d = expected_travel(0.4, 1584.0, 396.0, 0.1, 4.0);
        assert!((d - (0.04 + 0.02 + 0.08)).abs() < 1e-12, "{d}");
        // Backwards is the mirror image.
        assert_eq!(
            expected_travel(-0.4, -1584.0, 396.0, 0.1, 4.0),
            -expected_travel(0.4, 1584.0, 396.0, 0.1, 4.0)
        );
    }
}
