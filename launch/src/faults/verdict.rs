//! Reads a fault run's folder and judges each fault against its expected reaction.
//!
//! Evidence: `faults_log.json` (the first move's start t0 and what the launcher did),
//! `events.json` (the controller's events), the drive's transitions in `io.log`, the summaries,
//! and `trace.csv` for the peak load excursion |x2 - x2_ref| and the peak force |u| from the
//! fault's onset to the end of the observation. The observed reaction is the most severe one
//! seen in that window. Budget breaches on a host that is not real time happen without any
//! fault; for faults that are not about timing they are reported as "host stall" and not
//! counted as the fault's reaction. It must not run anything.

use ipc_types::faults::{Fault, FaultKind, Reaction};
use serde::Serialize;
use serde_json::Value;
use std::path::Path;

/// Shift of the controller's median latency that shows a CPU hog delayed it, ns.
pub const HOG_MEDIAN_SHIFT_NS: f64 = 200_000.0;

/// Largest load excursion accepted for faults the axis rides through (continue, degrade) on a
/// host that holds the timing limits, m (the fault-free move's ringing is ~3 mm).
pub const RIDE_THROUGH_EXCURSION_M: f64 = 0.01;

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
    pub pass: bool,
    pub note: String,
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

struct Event {
    t_s: f64,
    kind: String,
    value: f64,
    limit: f64,
}

fn events(dir: &Path) -> Vec<Event> {
    read_json(&dir.join("events.json"))
        .as_array()
        .map(|a| {
            a.iter()
                .map(|e| Event {
                    t_s: e["t_s"].as_f64().unwrap_or(f64::NAN),
                    kind: e["kind"].as_str().unwrap_or("").to_string(),
                    value: e["value"].as_f64().unwrap_or(0.0),
                    limit: e["limit"].as_f64().unwrap_or(f64::INFINITY),
                })
                .collect()
        })
        .unwrap_or_default()
}

/// The drive's transitions from `io.log`: (t since the epoch in s, transition text).
fn drive_transitions(dir: &Path) -> Vec<(f64, String)> {
    let text = std::fs::read_to_string(dir.join("io.log")).unwrap_or_default();
    text.lines()
        .filter_map(|l| {
            let rest = l.strip_prefix("flexaxis-io: t = ")?;
            let (ms, what) = rest.split_once(" ms: drive ")?;
            Some((
                ms.trim().parse::<f64>().ok()? * 1e-3,
                what.trim().to_string(),
            ))
        })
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

    /// Column `column` of the first row at or after `t` s.
    fn at(&self, t: f64, column: &str) -> Option<String> {
        let (it, ic) = (self.col("t")?, self.col(column)?);
        self.rows
            .iter()
            .find(|r| Self::num(r, it).is_some_and(|ts| ts >= t))
            .and_then(|r| r.get(ic).cloned())
    }

    /// Peak |x2 - x2_ref| and |u| over `[from, to]` s.
    fn peaks(&self, from: f64, to: f64) -> (Option<f64>, Option<f64>) {
        let (Some(ix2), Some(iu), Some(ir)) = (self.col("x2"), self.col("u"), self.col("x2_ref"))
        else {
            return (None, None);
        };
        let (mut ex, mut force): (Option<f64>, Option<f64>) = (None, None);
        for r in self.rows_in(from, to) {
            if let (Some(x2), Some(x2_ref)) = (Self::num(r, ix2), Self::num(r, ir)) {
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

    /// Median latency the controller used over `[from, to]` s: max(sensor_age, e2e) of each
    /// row, ns.
    fn median_latency_ns(&self, from: f64, to: f64) -> Option<f64> {
        let (ia, ie) = (self.col("sensor_age_ns")?, self.col("e2e_ns")?);
        let mut values: Vec<f64> = self
            .rows_in(from, to)
            .map(|r| {
                Self::num(r, ia)
                    .unwrap_or(0.0)
                    .max(Self::num(r, ie).unwrap_or(0.0))
            })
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
}

/// Faults that make the controller's frames late or absent.
fn holds_frames_back(kind: FaultKind) -> bool {
    use FaultKind::*;
    matches!(
        kind,
        FramesDropped
            | FramesDelayed
            | IoLatency
            | IoJitter
            | ControllerLatency
            | ControllerJitter
            | KillIo
            | FreezeIo
            | RestartIo
    )
}

fn is_accelerometer(kind: FaultKind) -> bool {
    use FaultKind::*;
    matches!(kind, AccelStuck | AccelDropout | AccelSaturated | AccelNan)
}

/// Faults of a sensor's value (the frames keep coming on time).
fn is_sensor(kind: FaultKind) -> bool {
    use FaultKind::*;
    matches!(
        kind,
        AccelStuck
            | AccelDropout
            | AccelSaturated
            | AccelBias
            | AccelNoise
            | AccelNan
            | EncoderJump
            | EncoderFrozen
            | LaserOutOfRange
    )
}

/// Faults whose very effect is latency: budget breaches are their reaction.
fn is_timing(kind: FaultKind) -> bool {
    use FaultKind::*;
    matches!(
        kind,
        FramesDelayed
            | IoLatency
            | IoJitter
            | ControllerLatency
            | ControllerJitter
            | FreezeController
            | FreezeIo
            | RestartController
            | RestartIo
            | KillController
            | KillIo
    )
}

/// Event codes of budget causes (`EventKind` 1..=3).
fn budget_cause(code: f64) -> bool {
    (1.0..=3.0).contains(&code)
}

const DETECTING: [&str; 11] = [
    "sensor_stale",
    "sensor_rejected",
    "accel_fault",
    "encoder_fault",
    "drive_watchdog",
    "fault",
    "degraded",
    "controlled_stop",
    "budget_max_exceeded",
    "budget_percentile_exceeded",
    "deadline_misses",
];

/// Judges `fault` of the run in `dir`; `ride_through_m` bounds the load excursion of a fault
/// the axis rides through.
pub fn judge(dir: &Path, fault: &Fault, result: &RunResult, ride_through_m: f64) -> Row {
    let mut row = Row {
        fault: fault.name.clone(),
        kind: fault.kind.name(),
        expect: fault.expect.name(),
        detected_after_ms: None,
        detected_by: "-".into(),
        reaction: Reaction::Continue.name(),
        peak_excursion_m: None,
        peak_force_n: None,
        pass: false,
        note: String::new(),
    };
    let outcome = match result {
        RunResult::Refused { error } => {
            row.reaction = Reaction::Refuse.name();
            row.detected_after_ms = Some(0.0);
            row.detected_by = "configuration check".into();
            row.note = error.lines().last().unwrap_or("").to_string();
            row.pass = fault.expect == Reaction::Refuse;
            return row;
        }
        RunResult::Ended { outcome } => outcome,
    };
    let log = read_json(&dir.join(super::inject::LOG_FILE));
    let actions: Vec<(f64, String, String)> = log["actions"]
        .as_array()
        .map(|a| {
            a.iter()
                .map(|x| {
                    (
                        x["t_s"].as_f64().unwrap_or(f64::NAN),
                        x["action"].as_str().unwrap_or("").to_string(),
                        x["result"].as_str().unwrap_or("").to_string(),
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

    if fault.kind == FaultKind::InfeasiblePlan {
        let moves = std::fs::read_to_string(dir.join("moves.json")).unwrap_or_default();
        let refused = outcome.contains("refused") && refused_cmds > 0;
        row.reaction = if refused {
            Reaction::Refuse.name()
        } else {
            "ran"
        };
        row.detected_after_ms = refused.then_some(0.0);
        row.detected_by = "trajectory planner (StartCycles refused)".into();
        row.note = serde_json::from_str::<Value>(&moves)
            .ok()
            .and_then(|m| m.as_array()?.first()?["refused"].as_str().map(String::from))
            .unwrap_or_default();
        row.pass = refused && fault.expect == Reaction::Refuse;
        return row;
    }

    let Some(t0) = log["t0_s"].as_f64() else {
        row.reaction = "not injected";
        row.note = format!("the first move never started ({outcome})");
        return row;
    };
    let tf = t0 + fault.at_s;
    // A run whose axis had already stopped (a host stall before the onset) says nothing about
    // the fault.
    let trace = Trace::load(dir);
    if let Some(state) = trace.at(tf, "axis_state") {
        if matches!(state.as_str(), "fault" | "stopped" | "stopping" | "idle") {
            row.reaction = "not injected";
            row.note = format!("the axis was already {state} at the onset");
            return row;
        }
    }
    let mut t_end = tf + fault.duration_s + super::inject::SETTLE_S;
    let evs = events(dir);
    // A sensor fault leaves the frames flowing: a frame older than the stale limit during it
    // is the host stalling the I/O process. The window ends there (noted).
    if is_sensor(fault.kind) {
        if let Some(e) = evs.iter().find(|e| {
            e.t_s >= tf && e.t_s <= t_end && e.kind == "sensor_stale" && e.value > e.limit
        }) {
            row.note = format!(
                "host stall at {:.0} ms after the onset (frame {:.1} ms old): window cut there",
                (e.t_s - tf) * 1e3,
                e.value * 1e-6
            );
            t_end = e.t_s - 1e-6;
        }
    }
    let timing = is_timing(fault.kind);
    let mut host_stalls = 0;
    let mut counted = |e: &Event| -> bool {
        let budget = matches!(
            e.kind.as_str(),
            "budget_max_exceeded" | "budget_percentile_exceeded" | "deadline_misses"
        ) || (matches!(e.kind.as_str(), "degraded" | "controlled_stop")
            && budget_cause(e.value));
        if budget && !timing {
            host_stalls += 1;
            return false;
        }
        true
    };
    let window: Vec<&Event> = evs
        .iter()
        .filter(|e| e.t_s >= tf && e.t_s <= t_end)
        .filter(|e| counted(e))
        .collect();
    let drive = drive_transitions(dir);
    let trip = drive
        .iter()
        .find(|(t, what)| *t >= tf && *t <= t_end && what.contains("WatchdogTripped"))
        .map(|(t, _)| *t);

    let mut reaction = Reaction::Continue;
    let has = |k: &str| window.iter().any(|e| e.kind == k);
    if has("degraded") {
        reaction = Reaction::Degrade;
    }
    if has("controlled_stop") {
        reaction = Reaction::ControlledStop;
    }
    if has("fault") {
        reaction = Reaction::Fault;
    }
    if trip.is_some() {
        reaction = Reaction::DriveQuickStop;
    }
    // Detection: the first relevant event (or the drive's trip). A stale frame detects only
    // faults that hold frames back; for the others it is the host.
    let first = window
        .iter()
        .filter(|e| DETECTING.contains(&e.kind.as_str()))
        .filter(|e| e.kind != "sensor_stale" || holds_frames_back(fault.kind))
        .map(|e| (e.t_s, e.kind.clone()))
        .chain(trip.map(|t| (t, "drive watchdog".to_string())))
        .min_by(|a, b| a.0.total_cmp(&b.0));
    if let Some((t, what)) = first {
        row.detected_after_ms = Some((t - tf) * 1e3);
        row.detected_by = what;
    }

    // Refusals are seen in what the launcher's action returned and in the counters.
    match fault.kind {
        FaultKind::SecondPublisher => {
            let refused = actions.iter().any(|(_, _, r)| r.starts_with("refused"));
            if refused && reaction == Reaction::Continue {
                reaction = Reaction::Refuse;
                row.detected_after_ms = Some(0.0);
                row.detected_by = "iceoryx2 (max_publishers = 1)".into();
            }
            row.note = actions
                .iter()
                .map(|(_, _, r)| r.clone())
                .next()
                .unwrap_or_default();
        }
        FaultKind::MalformedRequest | FaultKind::OutOfOrderRequest => {
            if refused_cmds > 0 && reaction == Reaction::Continue {
                reaction = Reaction::Refuse;
                row.detected_by = "trajectory command gate".into();
                row.detected_after_ms = Some(0.0);
            }
            row.note = format!("{refused_cmds} supervisor command(s) refused");
        }
        _ => {}
    }
    // A hog that delayed the controller shows as a shift of its median latency (the host's
    // stalls, counted above as such, do not move the median).
    if fault.kind == FaultKind::CpuHog {
        if let Some((d, b)) = trace.median_latency_around(tf, fault) {
            if d - b > HOG_MEDIAN_SHIFT_NS && reaction == Reaction::Continue {
                reaction = Reaction::Degrade;
            }
            row.note = format!(
                "{} median latency {:.2} ms during the hog, {:.2} ms before",
                row.note,
                d * 1e-6,
                b * 1e-6
            );
        }
    }
    // Degraded before the onset (a host stall broke acceleration feedback's budget): the fault
    // cannot degrade the axis again. It passes if it was seen and ran on the industrial loop:
    // the accelerometer's fault reported, or the injected latency over accfb's maximum.
    let law_at_onset = trace.at(tf, "law");
    if fault.expect == Reaction::Degrade
        && reaction == Reaction::Continue
        && law_at_onset.as_deref() == Some("industrial")
    {
        let degraded_at = evs
            .iter()
            .find(|e| e.kind == "degraded" && e.t_s < tf)
            .map(|e| e.t_s);
        let before = degraded_at.map_or("before the onset".to_string(), |t| {
            format!("{:.0} ms before the onset", (tf - t) * 1e3)
        });
        let accfb_max_ns = read_json(&dir.join("budget.json"))["accfb"]["max_ns"].as_f64();
        let evidence = if is_accelerometer(fault.kind) {
            window.iter().find(|e| e.kind == "accel_fault").map(|e| {
                row.detected_after_ms = Some((e.t_s - tf) * 1e3);
                row.detected_by = "accel_fault".into();
                "accelerometer fault reported, never fed back".to_string()
            })
        } else if timing && fault.magnitude > 0.0 {
            // The injected latency shifts the median by about its magnitude (half of it for
            // jitter); the host's own stalls do not move the median.
            let accfb_max = accfb_max_ns.unwrap_or(f64::INFINITY);
            match trace.median_latency_around(tf, fault) {
                Some((d, b)) if d - b >= 0.25 * fault.magnitude * 1e9 => {
                    Some(format!(
                        "the injected latency was seen: median {:.2} ms during the fault, {:.2} ms before (accfb maximum {:.2} ms)",
                        d * 1e-6,
                        b * 1e-6,
                        accfb_max * 1e-6
                    ))
                }
                _ => None,
            }
        } else {
            None
        };
        match evidence {
            Some(what) => {
                reaction = Reaction::Degrade;
                row.note = format!(
                    "{} already on the industrial loop (degraded by the host {before}); {what}",
                    row.note
                );
            }
            None => {
                row.note = format!(
                    "{} already on the industrial loop (degraded by the host {before}); the fault left no trace",
                    row.note
                );
            }
        }
    }
    row.reaction = reaction.name();
    let (ex, force) = trace.peaks(tf, t_end);
    row.peak_excursion_m = ex;
    row.peak_force_n = force;
    let mut pass = reaction == fault.expect;
    if matches!(fault.expect, Reaction::Continue | Reaction::Degrade)
        && ex.is_some_and(|e| e > ride_through_m)
    {
        pass = false;
        row.note = format!("{} load excursion over {ride_through_m} m", row.note);
    }
    // The woken controller must never resume: it ends in Fault.
    if matches!(
        fault.kind,
        FaultKind::FreezeController | FaultKind::RestartController
    ) {
        let ctrl = read_json(&dir.join("controller_summary.json"));
        let state = ctrl["final_state"].as_str().unwrap_or("?").to_string();
        let ignored = read_json(&dir.join("io_summary.json"))["commands"]["ignored"]
            .as_u64()
            .unwrap_or(0);
        let resumed = drive
            .iter()
            .any(|(t, what)| *t > tf && what.contains("Enabled") && !what.contains("Quick"));
        if resumed {
            pass = false;
        }
        row.note = format!(
            "controller ended {state}; drive ignored {ignored} enable=1 command(s); re-enabled: {resumed}"
        );
    }
    if host_stalls > 0 {
        row.note = format!(
            "{} ({host_stalls} budget event(s) of the host not counted)",
            row.note
        )
        .trim()
        .to_string();
    }
    row.pass = pass;
    row
}
