//! What the turns left: the summary of a runtime turn, read from its run folder (the
//! controller's interval logs, its events, the safe stops it resumed from, the records it lost),
//! the summary of a cyclictest turn, and the budget the first runtime turn wrote. It only
//! reads; the verdict is [`super::verdict`]'s and the report [`super::report`]'s.

use super::hlog;
use super::schedule::Slot;
use super::verdict::{BudgetLimit, BUDGET_EVENTS};
use anyhow::Context;
use hdrhistogram::Histogram;
use ipc_types::messages::EventKind;
use ipc_types::LawKind;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;

/// The name under which a `controlled_stop` that was requested (the end of every turn) is
/// counted, apart from the budget events.
pub(super) const REQUESTED_STOP: &str = "controlled_stop_requested";

/// Percentiles of one distribution, ns.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Default)]
pub(super) struct Stats {
    pub count: u64,
    pub p50: u64,
    pub p90: u64,
    pub p99: u64,
    pub p999: u64,
    pub p9999: u64,
    pub max: u64,
}

impl Stats {
    pub fn of(h: &Histogram<u64>) -> Self {
        if h.is_empty() {
            return Self::default();
        }
        Self {
            count: h.len(),
            p50: h.value_at_quantile(0.5),
            p90: h.value_at_quantile(0.9),
            p99: h.value_at_quantile(0.99),
            p999: h.value_at_quantile(0.999),
            p9999: h.value_at_quantile(0.9999),
            max: h.max(),
        }
    }
}

/// What one runtime turn left, summarised.
#[derive(Debug, Clone, Serialize)]
pub(super) struct RuntimeTurn {
    pub index: u32,
    pub round: u32,
    pub dir: String,
    pub outcome: String,
    pub completed: bool,
    /// Start of the turn from the start of the soak, s.
    pub started_s: f64,
    /// Wall time of the whole turn (start-up and shut-down included), s.
    pub wall_s: f64,
    pub wake: Stats,
    pub e2e: Stats,
    pub sensor_age: Stats,
    /// The loop latency the jitter budget checked (`controller_loop.hlog`).
    pub loop_latency: Stats,
    /// Safe stops the turn was reset and resumed from (`resumes.json`).
    pub safe_stops: u64,
    /// Time from each stop to the work cycles accepted again, s.
    pub time_to_resume_s: Vec<f64>,
    /// Events by kind (events.jsonl).
    pub events: BTreeMap<String, u64>,
    /// Events of [`BUDGET_EVENTS`] kinds.
    pub budget_events: u64,
    /// Controller events the recorder never received (sequence gaps).
    pub event_gaps: u64,
    /// Drive events the I/O process could not hand over (io.log).
    pub io_events_dropped: u64,
    /// Telemetry records the recorder never received (sequence gaps).
    pub telemetry_lost: u64,
    /// Latency samples the controller's and the I/O's loops could not hand over.
    pub latency_samples_dropped: u64,
    /// Problems reading the turn's files (missing log, cut-off interval).
    pub notes: Vec<String>,
}

/// One cyclictest turn.
#[derive(Debug, Clone, Serialize)]
pub(super) struct CyclictestTurn {
    pub index: u32,
    pub round: u32,
    pub started_s: f64,
    pub wall_s: f64,
    pub histfile: String,
    pub wake: Stats,
    /// Samples beyond cyclictest's histogram (their values are lower bounds, see `to_hdr`).
    pub overflows: u64,
    /// cyclictest's own maximum, us.
    pub max_us: u64,
}

/// Runtime turn with its interval logs, for the merge and the figures.
pub(super) struct RuntimeData {
    pub turn: RuntimeTurn,
    pub wake: hlog::IntervalLog,
    pub e2e: hlog::IntervalLog,
}

pub(super) fn file_name(p: &Path) -> String {
    p.file_name()
        .map_or_else(|| p.display().to_string(), |f| f.to_string_lossy().into())
}

/// Reads a finished runtime turn's interval logs, events and counts of what it lost.
pub(super) fn read_runtime_turn(
    slot: &Slot,
    dir: &Path,
    outcome: &crate::run::Outcome,
    started_s: f64,
    wall_s: f64,
) -> RuntimeData {
    let mut notes = Vec::new();
    let mut log = |metric: &str| {
        let path = dir.join(format!("controller_{metric}.hlog"));
        match hlog::read(&path) {
            Ok(l) => {
                if l.unreadable > 0 {
                    notes.push(format!(
                        "{}: the last interval was cut off and is left out",
                        file_name(&path)
                    ));
                }
                l
            }
            Err(e) => {
                notes.push(e.to_string());
                hlog::IntervalLog {
                    intervals: Vec::new(),
                    unreadable: 0,
                }
            }
        }
    };
    let wake = log("wake");
    let e2e = log("e2e");
    let sensor_age = log("sensor_age");
    let loop_latency = log("loop");
    let resumes: Vec<crate::run::Resume> =
        std::fs::read_to_string(dir.join(crate::run::RESUMES_FILE))
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok())
            .unwrap_or_default();
    let mut events = BTreeMap::new();
    let jsonl = dir.join(crate::run::recorder::events::EVENTS_JSONL);
    match crate::run::recorder::events::EventLines::open(&jsonl) {
        Ok(mut lines) => {
            for e in lines.by_ref() {
                // The stop the launcher asks for at the end of every turn is not a breach.
                let kind = if e.kind == EventKind::ControlledStop
                    && e.value == EventKind::ControlledStop.code() as f64
                {
                    REQUESTED_STOP
                } else {
                    e.kind.name()
                };
                *events.entry(kind.to_string()).or_insert(0u64) += 1;
            }
            if lines.unreadable > 0 {
                notes.push(format!(
                    "{}: {} unreadable lines left out",
                    file_name(&jsonl),
                    lines.unreadable
                ));
            }
            if let Some(e) = lines.error {
                notes.push(format!("{}: read error: {e}", file_name(&jsonl)));
            }
        }
        Err(e) => notes.push(format!("{} missing or unreadable: {e}", file_name(&jsonl))),
    }
    let losses = crate::run::report::RecordLosses::read(dir);
    if !losses.unknown.is_empty() {
        notes.push(format!(
            "lost records not counted (unknown): {}",
            losses.unknown.join(", ")
        ));
    }
    let budget_events = BUDGET_EVENTS
        .iter()
        .map(|k| events.get(k.name()).copied().unwrap_or(0))
        .sum();
    let turn = RuntimeTurn {
        index: slot.index,
        round: slot.round,
        dir: file_name(dir),
        outcome: outcome.describe(),
        completed: *outcome == crate::run::Outcome::Completed,
        started_s,
        wall_s,
        wake: Stats::of(&wake.merged()),
        e2e: Stats::of(&e2e.merged()),
        sensor_age: Stats::of(&sensor_age.merged()),
        loop_latency: Stats::of(&loop_latency.merged()),
        safe_stops: resumes.len() as u64,
        time_to_resume_s: resumes.iter().filter_map(|r| r.time_to_resume_s).collect(),
        events,
        budget_events,
        event_gaps: losses.event_gaps,
        io_events_dropped: losses.io_events_dropped,
        telemetry_lost: losses.telemetry_lost,
        latency_samples_dropped: losses.latency_samples_dropped(),
        notes,
    };
    RuntimeData { turn, wake, e2e }
}

/// The budget of the configured law, from the first runtime turn's `budget.json`.
pub(super) fn read_budget(
    dir: &Path,
    runtime: &[RuntimeData],
    law: LawKind,
) -> anyhow::Result<BudgetLimit> {
    let first = runtime
        .first()
        .map(|d| dir.join(&d.turn.dir).join("budget.json"))
        .context("no runtime turn ran, so there is no budget to judge against")?;
    let text =
        std::fs::read_to_string(&first).with_context(|| format!("reading {}", first.display()))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", first.display()))?;
    let get = |key: &str| {
        v[law.name()][key]
            .as_u64()
            .with_context(|| format!("{}: no {}.{key}", first.display(), law.name()))
    };
    Ok(BudgetLimit {
        law: law.name(),
        max_ns: get("max_ns")?,
        percentile_ns: get("percentile_ns")?,
    })
}
