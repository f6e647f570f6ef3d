//! The run's recorder: a non-real-time thread of the launcher that subscribes to the controller's
//! telemetry and events and writes them to the run folder as they come: every record to
//! `trace.csv` (flushed every second) and every event to `events.jsonl` (flushed after every
//! batch, so a killed launcher leaves on disk every event it had received). [`Recorder::finish`]
//! adds `events.json` (read back from `events.jsonl`) and `recorder_summary.json`. The same
//! records and events go to `run.mcap` ([`mcap_writer`]), with the moves at the end.
//!
//! A machine of several axes: the controller publishes one record per axis per cycle (axis 0
//! first, all with one cycle number); a row of `trace.csv` is one cycle, the first axis's
//! columns as for one axis, then every other axis's as `<name>.<column>` (empty cells for an axis
//! whose record of that cycle was lost). Per axis the recorder keeps the figures' series, the
//! loop latency's histogram and, on a straight path, the motors' distance from its line.
//!
//! It never slows the controller: the telemetry service overwrites the oldest record when the
//! recorder falls behind, and every record or event lost is counted from the sequence gaps and
//! reported. It must not keep a history that grows with the run: the figures' series is
//! decimated ([`decimate::Decimator`]), events are counted with only the first ones kept
//! ([`events::EventSummary`]), and the live status is a copy of counters ([`Status`]).

pub mod decimate;
pub mod events;
pub mod mcap_writer;

use anyhow::Context;
use decimate::Decimator;
pub use events::RecordedEvent;
use events::{EventSummary, EventWriter};
use ipc_types::messages::{AxisEvent, AxisState, EventKind, Limits, SeqGate, Telemetry};
use ipc_types::run::RunDescription;
use ipc_types::services;
use mcap_writer::{McapCounts, McapRecorder, McapSetup, TimeMapping};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Header of the runtime's `trace.csv`: the offline simulator's columns, then what only the
/// runtime has. `x2`, `v2` are the simulated plant's truth; `a1` is not measured (NaN); `v1` is
/// the controller's estimate and `a2` the accelerometer.
pub const RUN_TRACE_HEADER: &str = "t,x1,v1,a1,x2,v2,a2,u,x1_ref,v1_ref,a1_ref,x2_ref,laser,laser_valid,law,axis_state,plan_id,plan_index,wake_latency_ns,compute_ns,period_ns,sensor_age_ns,e2e_ns,held_cmd_age_ns,loop_latency_ns,fresh,drive_status,sample_t";

/// Rows of the figures' series at most (6 MiB): a run of up to 131 s keeps every record, a 24 h
/// run one in 1024.
pub const SERIES_CAPACITY: usize = 131_072;
/// The recorder's counters, written by [`Recorder::finish`] beside the trace.
pub const SUMMARY_FILE: &str = "recorder_summary.json";

/// The recorder's counters and the newest record: what the status line and the launcher's
/// stop logic read while the run goes on, copied without the history.
#[derive(Debug, Default, Clone, Copy)]
pub struct Status {
    /// Telemetry records accepted.
    pub records: u64,
    /// Telemetry records lost (sequence gaps).
    pub lost: u64,
    /// Telemetry records and events that failed validation.
    pub rejected: u64,
    /// Events accepted.
    pub events: u64,
    /// Events lost (sequence gaps).
    pub event_gaps: u64,
    pub last: Option<Telemetry>,
}

/// What the recorder keeps of one axis: bounded whatever the run length.
#[derive(Debug, Clone)]
pub struct AxisRecord {
    pub name: String,
    /// (t, x1, x2, x1_ref, x2_ref, u) of the records, decimated, for the figures.
    pub series: Decimator<[f64; 6]>,
    /// The loop latency the budget checked (records that checked it), ns.
    pub loop_latency: hdrhistogram::Histogram<u64>,
    pub max_sensor_age_ns: u64,
    pub max_e2e_ns: u64,
    pub last: Option<Telemetry>,
}

impl AxisRecord {
    fn new(name: &str) -> Self {
        Self {
            name: name.to_string(),
            series: Decimator::new(SERIES_CAPACITY),
            loop_latency: hdrhistogram::Histogram::new_with_bounds(1, 60_000_000_000, 3)
                .expect("valid histogram bounds"),
            max_sensor_age_ns: 0,
            max_e2e_ns: 0,
            last: None,
        }
    }

    fn add(&mut self, t: &Telemetry, epoch_ns: u64) {
        let ts = (t.t_ns.saturating_sub(epoch_ns)) as f64 * 1e-9;
        let x2 = if t.truth_valid == 1 {
            t.x2_true
        } else {
            f64::NAN
        };
        self.series.push([ts, t.x1, x2, t.x1_ref, t.x2_ref, t.u]);
        self.max_sensor_age_ns = self.max_sensor_age_ns.max(t.sensor_age_ns);
        self.max_e2e_ns = self.max_e2e_ns.max(t.e2e_ns);
        if t.loop_latency_ns > 0 {
            self.loop_latency.saturating_record(t.loop_latency_ns);
        }
        self.last = Some(*t);
    }
}

/// The largest distance from the straight line of the path (start -> target), m: of the
/// motors as their encoders measure them, and of the loads as the simulated truth has them
/// (the tool's path; None without the truth).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct PathError {
    /// Cycles with every axis's record.
    pub rows: u64,
    /// Over the whole run.
    pub max_m: f64,
    pub max_at_s: f64,
    /// Over the cycles in which some axis was stopping (the machine's stop along the path).
    pub stopping_max_m: f64,
    pub stopping_rows: u64,
    pub load_max_m: Option<f64>,
    pub load_stopping_max_m: Option<f64>,
}

/// The line a path's motors should stay on.
#[derive(Debug, Clone)]
struct PathLine {
    start: Vec<f64>,
    direction: Vec<f64>,
}

impl PathLine {
    fn of(run: &RunDescription) -> Option<Self> {
        let p = &run.machine.path;
        (run.axis_count() > 1 && p.length() > 0.0).then(|| Self {
            start: p.start.clone(),
            direction: p.direction(),
        })
    }

    /// Distance of the motors `x` from the line, m.
    fn distance(&self, x: &[f64]) -> f64 {
        ipc_types::machine::distance_from_line(x, &self.start, &self.direction)
    }
}

/// What the report reads after the run; bounded whatever the run length.
#[derive(Debug, Clone)]
pub struct Recorded {
    pub status: Status,
    pub events: EventSummary,
    /// Every axis's record, in axis order (the first axis's is the single axis's).
    pub axes: Vec<AxisRecord>,
    /// On a path of several axes, the motors' distance from its line.
    pub path: Option<PathError>,
}

impl Default for Recorded {
    fn default() -> Self {
        Self {
            status: Status::default(),
            events: EventSummary::default(),
            axes: vec![AxisRecord::new("x")],
            path: None,
        }
    }
}

impl Recorded {
    fn for_run(run: &RunDescription) -> Self {
        Self {
            axes: run.names().map(AxisRecord::new).collect(),
            path: PathLine::of(run).map(|_| PathError::default()),
            ..Self::default()
        }
    }

    /// The first axis's figures' series.
    pub fn series(&self) -> &Decimator<[f64; 6]> {
        &self.axes[0].series
    }

    /// Highest sensor age over the axes, ns.
    pub fn max_sensor_age_ns(&self) -> u64 {
        self.axes
            .iter()
            .map(|a| a.max_sensor_age_ns)
            .max()
            .unwrap_or(0)
    }

    /// Highest end-to-end latency over the axes, ns.
    pub fn max_e2e_ns(&self) -> u64 {
        self.axes.iter().map(|a| a.max_e2e_ns).max().unwrap_or(0)
    }

    /// Takes one accepted record (the counters are the gates', set apart).
    pub fn add_record(&mut self, t: &Telemetry, epoch_ns: u64) {
        if let Some(a) = self.axes.get_mut(t.axis as usize) {
            a.add(t, epoch_ns);
        }
        if t.axis == 0 {
            self.status.last = Some(*t);
        }
    }

    /// `recorder_summary.json`.
    pub fn summary(&self) -> RecorderSummary {
        let s = &self.status;
        let series = self.series();
        RecorderSummary {
            records: s.records,
            lost: s.lost,
            rejected: s.rejected,
            events: s.events,
            event_gaps: s.event_gaps,
            events_by_kind: self.events.by_kind.clone(),
            events_file: events::EVENTS_JSONL.to_string(),
            events_in_memory: self.events.first().len() as u64,
            series_rows: series.len() as u64,
            series_stride: series.stride(),
            series_capacity: series.capacity() as u64,
            max_sensor_age_ns: self.max_sensor_age_ns(),
            max_e2e_ns: self.max_e2e_ns(),
            path_error: self.path,
            events_json: EventsJson::default(),
            mcap: McapCounts::default(),
        }
    }
}

/// `recorder_summary.json`: what the recorder received, lost and rejected, written by
/// [`Recorder::finish`] and read back by the report and the tests.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecorderSummary {
    /// Telemetry records accepted.
    pub records: u64,
    /// Telemetry records lost (sequence gaps).
    pub lost: u64,
    /// Telemetry records and events that failed validation.
    pub rejected: u64,
    pub events: u64,
    /// Controller events never received (sequence gaps).
    pub event_gaps: u64,
    pub events_by_kind: BTreeMap<String, u64>,
    pub events_file: String,
    pub events_in_memory: u64,
    pub series_rows: u64,
    pub series_stride: u64,
    pub series_capacity: u64,
    pub max_sensor_age_ns: u64,
    pub max_e2e_ns: u64,
    /// On a path of several axes, the distance from its line.
    pub path_error: Option<PathError>,
    pub events_json: EventsJson,
    /// `run.mcap`: messages written and those the writer could not write (`mcap.unwritten`).
    #[serde(default)]
    pub mcap: McapCounts,
}

/// How `events.json` was written from `events.jsonl`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EventsJson {
    pub written: u64,
    pub unreadable_lines: u64,
}

impl RecorderSummary {
    pub fn load(dir: &Path) -> anyhow::Result<Self> {
        let path = dir.join(SUMMARY_FILE);
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("reading {}", path.display()))?;
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
    }
}

/// The recorder thread's work without its subscribers: validates what arrives, writes it to
/// the trace and `events.jsonl`, and brings the shared [`Recorded`] up to date.
struct Intake<W: Write> {
    trace: BufWriter<W>,
    events: EventWriter,
    telemetry_gate: SeqGate,
    event_gate: SeqGate,
    epoch_ns: u64,
    names: Vec<String>,
    /// Per axis.
    limits: Vec<Limits>,
    line: Option<PathLine>,
    /// The records of the cycle being assembled into a row, per axis.
    row: Vec<Option<Telemetry>>,
    row_cycle: Option<u64>,
    batch: Vec<Telemetry>,
    new_events: Vec<RecordedEvent>,
    path: PathError,
    mcap: McapSlot,
    /// Finished moves from the trajectory supervisor (the drift watch's verdicts).
    move_gate: SeqGate,
    /// Per axis: the controller's (m1, m2, drift_warn) and its period, ns.
    drift_reference: Vec<(f64, f64, f64)>,
    period_ns: f64,
}

/// The file `run.mcap` is written to.
pub type McapFile = BufWriter<std::fs::File>;

/// `run.mcap` as the recorder writes it.
enum McapSlot {
    /// Not asked for (the intake's unit tests).
    Off,
    Writing(Box<McapRecorder<McapFile>>),
    /// The file could not be started: every message it would have had is counted unwritten.
    Failed(McapCounts),
}

impl McapSlot {
    /// `run.mcap` in `dir`, or why not.
    fn create(dir: &Path, setup: &McapSetup) -> Self {
        let path = dir.join(mcap_writer::MCAP_FILE);
        let started = std::fs::File::create(&path)
            .map_err(|e| format!("{}: {e}", path.display()))
            .and_then(|f| {
                McapRecorder::create(BufWriter::with_capacity(1 << 16, f), setup)
                    .map_err(|e| e.to_string())
            });
        match started {
            Ok(w) => Self::Writing(Box::new(w)),
            Err(e) => Self::Failed(McapCounts {
                file: mcap_writer::MCAP_FILE.to_string(),
                first_error: Some(e),
                ..McapCounts::default()
            }),
        }
    }

    fn record(&mut self, t: &Telemetry) {
        match self {
            Self::Off => {}
            Self::Writing(w) => w.record(t),
            Self::Failed(c) => c.unwritten += 1,
        }
    }

    fn event(&mut self, e: &RecordedEvent, t_ns: u64) {
        match self {
            Self::Off => {}
            Self::Writing(w) => w.event(e, t_ns),
            Self::Failed(c) => c.unwritten += 1,
        }
    }

    fn flush(&mut self) {
        if let Self::Writing(w) = self {
            w.flush();
        }
    }

    /// Every axis's moves file of `dir` (written by the trajectory process, which has ended),
    /// then the file's end.
    fn finish(self, dir: &Path, names: &[String]) -> McapCounts {
        match self {
            Self::Off => McapCounts::default(),
            Self::Failed(c) => c,
            Self::Writing(mut w) => {
                for (i, name) in names.iter().enumerate() {
                    let file = dir.join(flexaxis_trajectory::supervisor::moves_file_name(i, name));
                    if let Ok(moves) = flexaxis_trajectory::supervisor::read_moves(&file) {
                        w.moves(name, &moves);
                    }
                }
                w.finish()
            }
        }
    }
}

pub(crate) use ipc_types::json_forms::{law_name, state_name};

/// The trace's header for `names` (the first axis's columns as they are, the others'
/// prefixed).
pub fn trace_header(names: &[String]) -> String {
    let mut h = RUN_TRACE_HEADER.to_string();
    for name in names.iter().skip(1) {
        for col in RUN_TRACE_HEADER.split(',').skip(1) {
            h.push_str(&format!(",{name}.{col}"));
        }
    }
    h
}

impl<W: Write> Intake<W> {
    fn new(
        trace: W,
        events: EventWriter,
        epoch_ns: u64,
        run: &RunDescription,
    ) -> std::io::Result<Self> {
        let names: Vec<String> = run.names().map(String::from).collect();
        let mut trace = BufWriter::with_capacity(1 << 20, trace);
        writeln!(trace, "{}", trace_header(&names))?;
        Ok(Self {
            trace,
            events,
            telemetry_gate: SeqGate::new(),
            event_gate: SeqGate::new(),
            epoch_ns,
            row: vec![None; names.len()],
            names,
            limits: run.limits(),
            line: PathLine::of(run),
            row_cycle: None,
            batch: Vec::new(),
            new_events: Vec::new(),
            path: PathError::default(),
            mcap: McapSlot::Off,
            move_gate: SeqGate::new(),
            drift_reference: run
                .machine
                .axes
                .iter()
                .map(|a| (a.controller.m1, a.controller.m2, a.controller.drift_warn))
                .collect(),
            period_ns: 1e9 / run.machine.axes[0].controller.rate_hz,
        })
    }

    /// A finished move: when the supervisor's drift watch found a modal mass off the
    /// controller's, a `model_drift` event (seq 0: not the controller's sequence) with the
    /// larger departure of the drifted masses as its value and `drift_warn` as its limit.
    fn move_done(&mut self, m: &ipc_types::messages::MoveDone) {
        use ipc_types::messages::moves::{DRIFT_M1, DRIFT_M2};
        let limits = self.limits[(m.axis as usize).min(self.limits.len() - 1)];
        if self.move_gate.check(m, &limits).is_err() || m.model_drift == 0 {
            return;
        }
        let Some(&(m1, m2, warn)) = self.drift_reference.get(m.axis as usize) else {
            return;
        };
        let mut value: f64 = 0.0;
        for (bit, est, reference) in [(DRIFT_M1, m.m1_est_kg, m1), (DRIFT_M2, m.m2_est_kg, m2)] {
            let d = est / reference - 1.0;
            if m.model_drift & bit != 0 && d.abs() > value.abs() {
                value = d;
            }
        }
        let since_ns = m.t_ns.saturating_sub(self.epoch_ns);
        let r = RecordedEvent {
            seq: 0,
            axis: self
                .names
                .get(m.axis as usize)
                .cloned()
                .unwrap_or_else(|| format!("axis{}", m.axis)),
            t_s: since_ns as f64 * 1e-9,
            cycle: (since_ns as f64 / self.period_ns) as u64,
            kind: EventKind::ModelDrift,
            value,
            limit: warn,
        };
        self.mcap.event(&r, m.t_ns);
        self.new_events.push(r);
    }

    fn telemetry(&mut self, t: &Telemetry) {
        let Some(limits) = self.limits.get(t.axis as usize) else {
            self.telemetry_gate
                .rejects
                .record(&ipc_types::messages::Reject::BadCount {
                    field: "axis",
                    value: t.axis as u64,
                    limit: self.limits.len() as u64,
                });
            return;
        };
        if self.telemetry_gate.check(t, limits).is_ok() {
            self.batch.push(*t);
        }
    }

    fn event(&mut self, e: &AxisEvent) {
        let limits = self.limits[(e.axis as usize).min(self.limits.len() - 1)];
        if self.event_gate.check(e, &limits).is_ok() {
            if let Some(r) = RecordedEvent::of(e, self.epoch_ns, &self.names) {
                self.mcap.event(&r, e.t_ns);
                self.new_events.push(r);
            }
        }
    }

    /// Writes the completed rows and the events (flushed); the newest cycle's row waits for
    /// the rest of its axes (see [`Intake::flush_trace`]).
    fn write(&mut self) -> std::io::Result<()> {
        for i in 0..self.batch.len() {
            let t = self.batch[i];
            self.mcap.record(&t);
            if self.row_cycle != Some(t.cycle) || self.row[t.axis as usize].is_some() {
                self.write_row()?;
                self.row_cycle = Some(t.cycle);
            }
            self.row[t.axis as usize] = Some(t);
            if self.row.iter().all(Option::is_some) {
                self.write_row()?;
            }
        }
        for e in &self.new_events {
            self.events.append(e)?;
        }
        if !self.new_events.is_empty() {
            self.events.flush()?;
        }
        Ok(())
    }

    /// The row of the cycle assembled so far, if any: one line of the trace, and the path's
    /// distance when every axis is in it.
    fn write_row(&mut self) -> std::io::Result<()> {
        let Some(first) = self.row.iter().flatten().next().copied() else {
            return Ok(());
        };
        let ts = (first.t_ns.saturating_sub(self.epoch_ns)) as f64 * 1e-9;
        write!(self.trace, "{ts}")?;
        for r in &self.row {
            match r {
                Some(t) => write_fields(&mut self.trace, t, self.epoch_ns)?,
                None => {
                    for _ in RUN_TRACE_HEADER.split(',').skip(1) {
                        write!(self.trace, ",")?;
                    }
                }
            }
        }
        writeln!(self.trace)?;
        if let (Some(line), true) = (&self.line, self.row.iter().all(Option::is_some)) {
            let mut x = [0.0; ipc_types::machine::MAX_AXES];
            for (x, t) in x.iter_mut().zip(&self.row) {
                *x = t.map_or(f64::NAN, |t| t.x1);
            }
            let d = line.distance(&x[..self.row.len()]);
            let truth = self.row.iter().flatten().all(|t| t.truth_valid == 1);
            let load = truth.then(|| {
                for (x, t) in x.iter_mut().zip(&self.row) {
                    *x = t.map_or(f64::NAN, |t| t.x2_true);
                }
                line.distance(&x[..self.row.len()])
            });
            let p = &mut self.path;
            p.rows += 1;
            if d > p.max_m {
                p.max_m = d;
                p.max_at_s = ts;
            }
            let stopping = self
                .row
                .iter()
                .flatten()
                .any(|t| t.axis_state == AxisState::Stopping.code());
            let most = |m: Option<f64>, v: f64| Some(m.map_or(v, |m| m.max(v)));
            if let Some(l) = load {
                p.load_max_m = most(p.load_max_m, l);
            }
            if stopping {
                p.stopping_rows += 1;
                p.stopping_max_m = p.stopping_max_m.max(d);
                if let Some(l) = load {
                    p.load_stopping_max_m = most(p.load_stopping_max_m, l);
                }
            }
        }
        self.row.iter_mut().for_each(|r| *r = None);
        self.row_cycle = None;
        Ok(())
    }

    /// Moves the batch into `r` and copies the counters.
    fn apply(&mut self, r: &mut Recorded) {
        for t in self.batch.drain(..) {
            r.add_record(&t, self.epoch_ns);
        }
        for e in self.new_events.drain(..) {
            r.events.push(e);
        }
        let (t, e) = (&self.telemetry_gate, &self.event_gate);
        r.status.records = t.accepted;
        r.status.lost = t.gaps;
        r.status.rejected = t.rejects.total() + e.rejects.total();
        r.status.events = e.accepted;
        r.status.event_gaps = e.gaps;
        if r.path.is_some() {
            r.path = Some(self.path);
        }
    }

    fn flush_trace(&mut self) -> std::io::Result<()> {
        self.mcap.flush();
        self.trace.flush()
    }

    /// The last row, written even if an axis's record never came.
    fn finish_trace(&mut self) -> std::io::Result<()> {
        self.write_row()?;
        self.trace.flush()
    }
}

pub struct Recorder {
    shared: Arc<Mutex<Recorded>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<anyhow::Result<McapSlot>>>,
    dir: PathBuf,
    names: Vec<String>,
}

impl Recorder {
    /// Starts the thread and returns once its subscribers exist (so nothing published after
    /// this is missed). `events.jsonl`, `run.mcap` and the files of [`Recorder::finish`] go
    /// beside `trace_path`; `run.mcap` takes its metadata from `run` and the `budget.json`
    /// already there, and maps CLOCK_MONOTONIC to the wall clock as read now.
    pub fn start(
        cfg: iceoryx2::config::Config,
        trace_path: PathBuf,
        epoch_ns: u64,
        run: &RunDescription,
    ) -> anyhow::Result<Self> {
        let dir = trace_path
            .parent()
            .map_or_else(|| PathBuf::from("."), Path::to_path_buf);
        let events_path = dir.join(events::EVENTS_JSONL);
        let shared = Arc::new(Mutex::new(Recorded::for_run(run)));
        let names: Vec<String> = run.names().map(String::from).collect();
        let mcap_setup = McapSetup {
            axes: names.clone(),
            run_toml: run.to_toml_string(),
            budget_json: std::fs::read_to_string(dir.join("budget.json")).ok(),
            run_epoch_ns: epoch_ns,
            time: TimeMapping::now(),
        };
        let mcap_dir = dir.clone();
        let run = run.clone();
        let stop = Arc::new(AtomicBool::new(false));
        let (tx, rx) = std::sync::mpsc::channel::<Result<(), String>>();
        let (sh, st) = (shared.clone(), stop.clone());
        let thread = std::thread::Builder::new()
            .name("recorder".into())
            .spawn(move || {
                let setup = (|| -> anyhow::Result<_> {
                    let node = services::create_node(&cfg, "recorder")?;
                    let telemetry = services::subscriber(&services::telemetry_service(&node)?)?;
                    let events = services::subscriber(&services::events_service(&node)?)?;
                    let moves = services::subscriber(&services::moves_service(&node)?)?;
                    let file = std::fs::File::create(&trace_path)?;
                    let event_file = EventWriter::create(&events_path)?;
                    Ok((node, telemetry, events, moves, file, event_file))
                })();
                let (_node, telemetry, events, moves, file, event_file) = match setup {
                    Ok(v) => {
                        let _ = tx.send(Ok(()));
                        v
                    }
                    Err(e) => {
                        let _ = tx.send(Err(format!("{e:#}")));
                        return Err(e);
                    }
                };
                let mut intake = Intake::new(file, event_file, epoch_ns, &run)?;
                intake.mcap = McapSlot::create(&mcap_dir, &mcap_setup);
                let mut last_flush = Instant::now();
                loop {
                    let finishing = st.load(Ordering::SeqCst);
                    while let Some(s) = telemetry.receive()? {
                        intake.telemetry(s.payload());
                    }
                    while let Some(s) = events.receive()? {
                        intake.event(s.payload());
                    }
                    while let Some(s) = moves.receive()? {
                        intake.move_done(s.payload());
                    }
                    intake.write()?;
                    if finishing {
                        intake.finish_trace()?;
                    }
                    intake.apply(&mut sh.lock().expect("recorder state"));
                    if finishing {
                        break;
                    }
                    if last_flush.elapsed() > Duration::from_secs(1) {
                        intake.flush_trace()?;
                        last_flush = Instant::now();
                    }
                    std::thread::sleep(Duration::from_millis(10));
                }
                Ok(std::mem::replace(&mut intake.mcap, McapSlot::Off))
            })?;
        match rx.recv_timeout(Duration::from_secs(10)) {
            Ok(Ok(())) => {}
            Ok(Err(e)) => anyhow::bail!("recorder could not start: {e}"),
            Err(_) => anyhow::bail!("recorder did not start within 10 s"),
        }
        Ok(Self {
            shared,
            stop,
            thread: Some(thread),
            dir,
            names,
        })
    }

    /// The counters and the newest record, now.
    pub fn status(&self) -> Status {
        self.shared.lock().expect("recorder state").status
    }

    /// The first axis's newest record.
    pub fn last(&self) -> Option<Telemetry> {
        self.status().last
    }

    /// Every axis's newest record (an axis without one yet is left out).
    pub fn last_of_every_axis(&self) -> Vec<Telemetry> {
        self.shared
            .lock()
            .expect("recorder state")
            .axes
            .iter()
            .filter_map(|a| a.last)
            .collect()
    }

    /// The first event of `kind` received so far.
    pub fn first_event(&self, kind: EventKind) -> Option<RecordedEvent> {
        self.shared
            .lock()
            .expect("recorder state")
            .events
            .first_of(kind)
            .cloned()
    }

    /// Drains what is left, flushes and closes the trace and `events.jsonl`, writes the moves
    /// files' moves to `run.mcap` and ends it, then writes `events.json` from `events.jsonl`
    /// and `recorder_summary.json`.
    pub fn finish(mut self) -> anyhow::Result<Recorded> {
        self.stop.store(true, Ordering::SeqCst);
        let mut mcap = McapCounts::default();
        if let Some(t) = self.thread.take() {
            let slot = t
                .join()
                .map_err(|_| anyhow::anyhow!("recorder thread panicked"))??;
            mcap = slot.finish(&self.dir, &self.names);
        }
        let recorded = std::mem::take(&mut *self.shared.lock().expect("recorder state"));
        let (jsonl, json) = (
            self.dir.join(events::EVENTS_JSONL),
            self.dir.join(events::EVENTS_JSON),
        );
        let (written, unreadable) = events::write_json_array(&jsonl, &json).map_err(|e| {
            anyhow::anyhow!("writing {} from {}: {e}", json.display(), jsonl.display())
        })?;
        let mut summary = recorded.summary();
        summary.events_json = EventsJson {
            written,
            unreadable_lines: unreadable,
        };
        summary.mcap = mcap;
        std::fs::write(
            self.dir.join(SUMMARY_FILE),
            serde_json::to_string_pretty(&summary)? + "\n",
        )?;
        Ok(recorded)
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// One axis's columns of a row (every column of the header but `t`), each after a comma.
fn write_fields(out: &mut impl Write, t: &Telemetry, epoch_ns: u64) -> std::io::Result<()> {
    let (x2, v2) = if t.truth_valid == 1 {
        (t.x2_true, t.v2_true)
    } else {
        (f64::NAN, f64::NAN)
    };
    let (law, state) = (law_name(t.law), state_name(t.axis_state));
    write!(
        out,
        ",{},{},NaN,{x2},{v2},{},{},{},{},{},{},{},{},{law},{state},{},{},{},{},{},{},{},{},{},{},{},{}",
        t.x1,
        t.v1_est,
        t.a2,
        t.u,
        t.x1_ref,
        t.v1_ref,
        t.a1_ref,
        t.x2_ref,
        if t.laser_valid == 1 {
            t.laser
        } else {
            f64::NAN
        },
        t.laser_valid,
        t.plan_id,
        t.plan_index,
        t.wake_latency_ns,
        t.compute_ns,
        t.period_ns,
        t.sensor_age_ns,
        t.e2e_ns,
        t.held_cmd_age_ns,
        t.loop_latency_ns,
        t.fresh,
        t.drive_status,
        t.sample_ns.saturating_sub(epoch_ns) as f64 * 1e-9
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::messages::{DriveStatus, LawCode};

    const LIMITS: Limits = Limits {
        force_limit: 10_000.0,
        position_min: -0.1,
        position_max: 1.1,
        speed_max: 10.0,
        accel_max: 100.0,
        plan_len_max: 100_000,
        plan_dt_min: 1e-4,
        plan_dt_max: 1e-2,
    };
    const EPOCH: u64 = 1_000_000_000;

    fn record(seq: u64) -> Telemetry {
        Telemetry {
            seq,
            t_ns: EPOCH + seq * 1_000_000,
            x1: seq as f64 * 1e-4,
            truth_valid: 1,
            x2_true: 0.5,
            sensor_age_ns: 300_000 + seq,
            e2e_ns: 500_000,
            ..Telemetry::default()
        }
    }

    fn event(seq: u64, kind: EventKind) -> AxisEvent {
        AxisEvent::new(seq, EPOCH + seq * 1_000_000, seq, kind, 1.0, 0.0)
    }

    fn budget() -> ipc_types::budget::BudgetLimits {
        ipc_types::budget::BudgetLimits::from_margins(Some(2.7e-3), Some(13e-3), 2.0)
    }

    /// One axis with the test's limits.
    fn single_run() -> RunDescription {
        let cfg =
            ipc_types::machine_config::MachineConfig::from_single(&ipc_types::Config::default());
        let mut d = RunDescription::new(&cfg, &[budget()]).unwrap();
        d.axes[0].limits = LIMITS;
        d
    }

    fn robot_run() -> RunDescription {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/robot.toml");
        let cfg = ipc_types::machine_config::MachineConfig::load(Path::new(path)).unwrap();
        RunDescription::new(&cfg, &[budget(); 3]).unwrap()
    }

    #[test]
    fn a_machine_cycle_is_one_row_and_the_path_error_is_measured_from_the_line() {
        let run = robot_run();
        let dir =
            std::env::temp_dir().join(format!("flexaxis-recorder-machine-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut intake = Intake::new(
            Vec::new(),
            EventWriter::create(&dir.join(events::EVENTS_JSONL)).unwrap(),
            EPOCH,
            &run,
        )
        .unwrap();
        let mut r = Recorded::for_run(&run);
        let mut seq = 0;
        // Cycles 1..=4 on the diagonal x = 0.9 s, y = 0.4 s; in cycle 3 Y is 1 mm off it and
        // stopping; Y's record of cycle 2 is lost.
        for cycle in 1..=4u64 {
            let s = cycle as f64 * 0.1;
            for axis in 0..3u8 {
                seq += 1;
                if cycle == 2 && axis == 1 {
                    continue;
                }
                let x1 = match axis {
                    0 => 0.9 * s,
                    1 => 0.4 * s + if cycle == 3 { 1e-3 } else { 0.0 },
                    _ => 0.315,
                };
                intake.telemetry(&Telemetry {
                    seq,
                    t_ns: EPOCH + cycle * 1_000_000,
                    cycle,
                    axis,
                    x1,
                    axis_state: if cycle == 3 && axis == 1 {
                        AxisState::Stopping.code()
                    } else {
                        AxisState::Moving.code()
                    },
                    ..Telemetry::default()
                });
            }
        }
        let mut e = event(1, EventKind::MachineStop);
        e.axis = 2;
        intake.event(&e);
        intake.write().unwrap();
        intake.finish_trace().unwrap();
        intake.apply(&mut r);
        let trace = String::from_utf8(intake.trace.get_ref().clone()).unwrap();
        let lines: Vec<&str> = trace.lines().collect();
        let header: Vec<&str> = lines[0].split(',').collect();
        let width = RUN_TRACE_HEADER.split(',').count();
        assert_eq!(header.len(), 1 + 3 * (width - 1));
        assert!(lines[0].starts_with(RUN_TRACE_HEADER));
        assert_eq!(header[width], "y.x1");
        assert_eq!(*header.last().unwrap(), "z.sample_t");
        assert_eq!(lines.len(), 5, "one row per cycle");
        for l in &lines[1..] {
            assert_eq!(l.split(',').count(), header.len(), "{l}");
        }
        // Cycle 2's Y cells are empty, its X and Z cells are there.
        let row2: Vec<&str> = lines[2].split(',').collect();
        assert_eq!(row2[width], "");
        assert_eq!(row2[2 * width - 1], "0.315");
        let p = r.path.unwrap();
        assert_eq!((p.rows, p.stopping_rows), (3, 1));
        let u = run.machine.path.direction();
        let expected = ipc_types::machine::distance_from_line(
            &[0.27, 0.121, 0.315],
            &run.machine.path.start,
            &u,
        );
        assert!(
            (p.max_m - expected).abs() < 1e-12 && expected > 0.8e-3,
            "{p:?}"
        );
        assert_eq!(p.stopping_max_m, p.max_m);
        assert_eq!(p.max_at_s, 3e-3);
        assert_eq!(r.status.records, 11);
        assert_eq!(r.status.lost, 1);
        assert_eq!(r.axes[2].last.unwrap().x1, 0.315);
        assert_eq!(r.events.first()[0].axis, "z");
        assert_eq!(r.events.first()[0].kind, EventKind::MachineStop);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// The moves file of a run's first axis: plan 1 completed, plan 2 refused.
    const MOVES_JSON: &str = r#"[
      {"index": 0, "run_move": 0, "cycle": 0, "direction": "out", "start": 0.0, "target": 0.9,
       "mode": "motor", "profile": "scurve", "jerk": 500.0, "plan_id": 1, "plan_len": 1800,
       "plan_peak_force": 1200.0, "scheduled_t_ns": 1000000000, "started_t_ns": 1001000000,
       "late_s": 0.0, "completed": true, "metrics": {"m_settle_0.2": 0.9}, "laser": null,
       "timing": null, "record_samples": 1800, "refused": null},
      {"index": 1, "run_move": 1, "cycle": 0, "direction": "back", "start": 0.9, "target": 0.0,
       "mode": "motor", "profile": "scurve", "jerk": 500.0, "plan_id": 0, "plan_len": 0,
       "plan_peak_force": 0.0, "scheduled_t_ns": null, "started_t_ns": null, "late_s": null,
       "completed": false, "metrics": null, "laser": null, "timing": null,
       "record_samples": 0, "refused": "stopped"}
    ]"#;

    /// A csv cell and the same field of a state message hold the same value.
    fn same_value(cell: &str, v: &serde_json::Value) -> bool {
        match v {
            serde_json::Value::Null => cell == "NaN",
            serde_json::Value::String(s) => s == cell,
            serde_json::Value::Number(n) if n.is_u64() => cell.parse::<u64>().ok() == n.as_u64(),
            serde_json::Value::Number(n) => {
                cell.parse::<f64>().map(f64::to_bits).ok() == n.as_f64().map(f64::to_bits)
            }
            _ => false,
        }
    }

    #[test]
    fn run_mcap_holds_every_accepted_record_and_event_as_the_trace_and_events_jsonl_have_them() {
        use mcap_writer::{channel_layout, MCAP_FILE};
        let run = robot_run();
        let names: Vec<String> = run.names().map(String::from).collect();
        let dir =
            std::env::temp_dir().join(format!("flexaxis-recorder-mcap-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("moves.json"), MOVES_JSON).unwrap();
        let setup = McapSetup {
            axes: names.clone(),
            run_toml: run.to_toml_string(),
            budget_json: Some("{\"x\": {\"accfb_max_ns\": 2700000}}".into()),
            run_epoch_ns: EPOCH,
            time: TimeMapping {
                monotonic_ns: EPOCH / 2,
                wall_ns: 1_800_000_000_000_000_000,
            },
        };
        let jsonl = dir.join(events::EVENTS_JSONL);
        let mut intake = Intake::new(
            Vec::new(),
            EventWriter::create(&jsonl).unwrap(),
            EPOCH,
            &run,
        )
        .unwrap();
        intake.mcap = McapSlot::create(&dir, &setup);
        let mut r = Recorded::for_run(&run);
        // 2.5 s of 1 kHz cycles of three axes; Y's record of cycle 700 lost, a NaN record of Z
        // rejected in cycle 800; the drives' torque off from cycle 1500.
        let cycles = 2500u64;
        let (mut seq, mut accepted) = (0u64, [0u64; 3]);
        // Per second: the worst over the axes of each cycle's wake latency, as sent.
        let mut wake: BTreeMap<u64, Vec<u64>> = BTreeMap::new();
        let mut checked_loops: BTreeMap<u64, u64> = BTreeMap::new();
        for cycle in 1..=cycles {
            let mut worst_wake = None;
            for axis in 0..3u8 {
                seq += 1;
                if cycle == 700 && axis == 1 {
                    continue;
                }
                let phase = cycle as f64 * 1e-3 + axis as f64;
                let t = Telemetry {
                    seq,
                    t_ns: EPOCH + cycle * 1_000_000,
                    sample_ns: EPOCH + cycle * 1_000_000 - 250_000,
                    cycle,
                    axis,
                    x1: if cycle == 800 && axis == 2 {
                        f64::NAN
                    } else {
                        0.3 * phase.sin()
                    },
                    v1_est: phase.cos() / 3.0,
                    a2: -phase.sin() * 1e-7,
                    u: 1234.5678 * phase.cos(),
                    x1_ref: 0.25 + 0.05 * phase.sin(),
                    v1_ref: 0.1,
                    a1_ref: -0.2,
                    x2_ref: 0.249,
                    truth_valid: (cycle % 3 != 0) as u8,
                    x2_true: 0.3 * phase.sin() - 1e-5,
                    v2_true: 0.01,
                    laser_valid: (cycle % 5 == 0) as u8,
                    laser: 0.31,
                    law: if axis == 0 {
                        LawCode::Accfb.code()
                    } else {
                        LawCode::Industrial.code()
                    },
                    axis_state: AxisState::Moving.code(),
                    plan_id: 1,
                    plan_index: cycle as u32,
                    wake_latency_ns: 1_000 + (cycle * 7919 + axis as u64 * 131) % 90_000,
                    compute_ns: 20_000 + axis as u64,
                    period_ns: 1_000_000,
                    sensor_age_ns: 300_000,
                    e2e_ns: 600_000,
                    held_cmd_age_ns: 0,
                    loop_latency_ns: if cycle % 2 == 1 { 700_000 } else { 0 },
                    fresh: 1,
                    drive_status: DriveStatus::ENABLED
                        | if cycle >= 1500 {
                            DriveStatus::TORQUE_OFF
                        } else {
                            0
                        },
                    ..Telemetry::default()
                };
                intake.telemetry(&t);
                if t.x1.is_nan() {
                    continue;
                }
                accepted[axis as usize] += 1;
                let w = worst_wake.get_or_insert(0);
                *w = t.wake_latency_ns.max(*w);
            }
            let second = cycle / 1000;
            wake.entry(second).or_default().push(worst_wake.unwrap());
            *checked_loops.entry(second).or_default() += cycle % 2;
            if cycle == 2000 {
                intake.event(&event(1, EventKind::PlanStarted));
                let mut done = event(2, EventKind::PlanCompleted);
                done.t_ns = EPOCH + 2_000_000_000;
                intake.event(&done);
                intake.event(&event(2, EventKind::PlanCompleted));
            }
            if cycle % 100 == 0 {
                intake.write().unwrap();
                intake.apply(&mut r);
                intake.flush_trace().unwrap();
            }
        }
        intake.write().unwrap();
        intake.finish_trace().unwrap();
        intake.apply(&mut r);
        let slot = std::mem::replace(&mut intake.mcap, McapSlot::Off);
        let counts = slot.finish(&dir, &names);
        // Y's record and, as a gap after it, Z's NaN record.
        assert_eq!(r.status.lost, 2);
        assert_eq!(
            r.status.rejected, 2,
            "the NaN record and the repeated event"
        );

        let bytes = std::fs::read(dir.join(MCAP_FILE)).unwrap();
        let mut by_topic: BTreeMap<String, Vec<(u32, u64, serde_json::Value)>> = BTreeMap::new();
        let mut schemas: BTreeMap<String, serde_json::Value> = BTreeMap::new();
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let m = m.unwrap();
            let schema = m.channel.schema.as_ref().unwrap();
            assert_eq!(
                (
                    m.channel.message_encoding.as_str(),
                    schema.encoding.as_str()
                ),
                ("json", "jsonschema")
            );
            assert_eq!(m.log_time, m.publish_time);
            schemas
                .entry(m.channel.topic.clone())
                .or_insert_with(|| serde_json::from_slice(&schema.data).unwrap());
            let value: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            by_topic
                .entry(m.channel.topic.clone())
                .or_default()
                .push((m.sequence, m.log_time, value));
        }
        let layout = channel_layout(&names);
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        let mut declared: Vec<String> =
            summary.channels.values().map(|c| c.topic.clone()).collect();
        declared.sort();
        let mut expected_topics: Vec<String> = layout.iter().map(|(t, _, _)| t.clone()).collect();
        expected_topics.sort();
        assert_eq!(declared, expected_topics);
        assert_eq!(
            by_topic.keys().cloned().collect::<Vec<_>>(),
            expected_topics,
            "every channel has messages"
        );
        let total: usize = by_topic.values().map(Vec::len).sum();
        assert_eq!((counts.messages, counts.unwritten), (total as u64, 0));
        for (topic, msgs) in &by_topic {
            let seqs: Vec<u32> = msgs.iter().map(|m| m.0).collect();
            assert_eq!(seqs, (1..=msgs.len() as u32).collect::<Vec<_>>(), "{topic}");
            let (_, _, fields) = layout.iter().find(|(t, _, _)| t == topic).unwrap();
            let required: Vec<String> =
                serde_json::from_value(schemas[topic]["required"].clone()).unwrap();
            assert_eq!(&required, fields, "{topic}");
            for (_, _, v) in msgs {
                let mut keys: Vec<&String> = v.as_object().unwrap().keys().collect();
                let mut want: Vec<&String> = fields.iter().collect();
                keys.sort();
                want.sort();
                assert_eq!(keys, want, "{topic}");
            }
        }

        // The state messages are the trace's rows, value for value.
        let trace = String::from_utf8(intake.trace.get_ref().clone()).unwrap();
        let mut lines = trace.lines();
        let header: Vec<&str> = lines.next().unwrap().split(',').collect();
        let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
        assert_eq!(rows.len(), cycles as usize);
        let columns: Vec<&str> = RUN_TRACE_HEADER.split(',').collect();
        for (a, name) in names.iter().enumerate() {
            let states = &by_topic[&format!("/axis/{name}/state")];
            assert_eq!(states.len() as u64, accepted[a], "{name}");
            let cell_of = |row: &Vec<&str>, col: &str| -> String {
                let key = if a == 0 || col == "t" {
                    col.to_string()
                } else {
                    format!("{name}.{col}")
                };
                row[header.iter().position(|h| *h == key).unwrap()].to_string()
            };
            let with_axis: Vec<&Vec<&str>> = rows
                .iter()
                .filter(|row| !cell_of(row, "x1").is_empty())
                .collect();
            assert_eq!(with_axis.len(), states.len(), "{name}");
            for (row, (_, log_time, v)) in with_axis.iter().zip(states) {
                for col in &columns {
                    assert!(
                        same_value(&cell_of(row, col), &v[*col]),
                        "{name}.{col}: {} vs {}",
                        cell_of(row, col),
                        v[*col]
                    );
                }
                let t_ns = EPOCH + v["cycle"].as_u64().unwrap() * 1_000_000;
                assert_eq!(*log_time, setup.time.wall(t_ns));
                assert_eq!(v["axis"], name.as_str());
            }
            // The drive: the first record's status, then its change at cycle 1500.
            let drive = &by_topic[&format!("/axis/{name}/drive")];
            let cycles_of: Vec<u64> = drive
                .iter()
                .map(|d| d.2["cycle"].as_u64().unwrap())
                .collect();
            assert_eq!(cycles_of, [1, 1500], "{name}");
            assert_eq!(drive[1].2["torque_off"], true);
            assert_eq!(drive[1].2["enabled"], true);
            assert_eq!(drive[0].2["torque_off"], false);
            assert_eq!(
                drive[1].2["word"],
                DriveStatus::ENABLED | DriveStatus::TORQUE_OFF
            );
        }

        // Events: the lines of events.jsonl.
        let on_disk: Vec<serde_json::Value> = std::fs::read_to_string(&jsonl)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        let in_mcap: Vec<serde_json::Value> =
            by_topic["/events"].iter().map(|m| m.2.clone()).collect();
        assert_eq!(in_mcap, on_disk);
        assert_eq!(in_mcap.len(), 2);

        // Latency: one window per second and metric, the cycles' worst over the axes.
        let wake_windows = &by_topic["/latency/controller/wake_latency_ns"];
        assert_eq!(wake_windows.len(), wake.len());
        for ((second, values), (_, _, v)) in wake.iter().zip(wake_windows) {
            assert_eq!(v["window_start_s"].as_f64(), Some(*second as f64));
            assert_eq!(v["count"].as_u64(), Some(values.len() as u64));
            let max = *values.iter().max().unwrap() as f64;
            let got = v["max_ns"].as_f64().unwrap();
            assert!((got - max).abs() <= max * 1e-3, "{got} vs {max}");
            let p50 = v["p50_ns"].as_f64().unwrap();
            assert!(p50 < got && v["p99_ns"].as_f64().unwrap() <= got);
        }
        let loops = &by_topic["/latency/controller/loop_latency_ns"];
        let counted: Vec<u64> = loops
            .iter()
            .map(|m| m.2["count"].as_u64().unwrap())
            .collect();
        assert_eq!(counted, checked_loops.values().copied().collect::<Vec<_>>());

        // Moves: at their plan's end, or the run's.
        let moves = &by_topic["/moves"];
        assert_eq!(moves.len(), 2);
        assert_eq!(
            (
                moves[0].2["end_from"].as_str(),
                moves[0].2["end_t_s"].as_f64()
            ),
            (Some("plan_completed"), Some(2.0))
        );
        assert_eq!(moves[0].1, setup.time.wall(EPOCH + 2_000_000_000));
        assert_eq!(moves[0].2["metrics"]["m_settle_0.2"], 0.9);
        assert_eq!(moves[1].2["end_from"], "run_end");
        assert_eq!(moves[1].2["refused"], "stopped");

        // Metadata: the run description, the budget, the clocks.
        let mut metadata = BTreeMap::new();
        for index in &summary.metadata_indexes {
            let m = mcap::read::metadata(&bytes, index).unwrap();
            metadata.insert(m.name, m.metadata);
        }
        let back = RunDescription::from_toml_str(&metadata["run"]["run.toml"], "run.mcap").unwrap();
        assert_eq!(back, run);
        assert_eq!(
            metadata["budget"]["budget.json"],
            setup.budget_json.clone().unwrap()
        );
        assert_eq!(
            metadata["time"]["monotonic_epoch_ns"],
            setup.time.monotonic_ns.to_string()
        );
        assert_eq!(
            metadata["time"]["wall_epoch_ns"],
            setup.time.wall_ns.to_string()
        );
        assert_eq!(
            metadata["time"]["run_epoch_wall_ns"],
            (setup.time.wall_ns + EPOCH / 2).to_string()
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn counts_gaps_rejects_and_writes_what_it_accepts() {
        let dir =
            std::env::temp_dir().join(format!("flexaxis-recorder-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let jsonl = dir.join(events::EVENTS_JSONL);
        let mut intake = Intake::new(
            Vec::new(),
            EventWriter::create(&jsonl).unwrap(),
            EPOCH,
            &single_run(),
        )
        .unwrap();
        let mut r = Recorded::default();
        // Records 3 and 4 lost; a repeated 5 and a NaN record rejected.
        for seq in [1, 2, 5, 5, 6] {
            intake.telemetry(&record(seq));
        }
        intake.telemetry(&Telemetry {
            x1: f64::NAN,
            ..record(7)
        });
        // Events 2 and 3 lost.
        intake.event(&event(1, EventKind::PlanStarted));
        intake.event(&event(4, EventKind::SensorStale));
        intake.write().unwrap();
        intake.apply(&mut r);
        intake.event(&event(5, EventKind::Degraded));
        intake.write().unwrap();
        intake.apply(&mut r);

        let s = r.status;
        assert_eq!((s.records, s.lost, s.rejected), (4, 2, 2));
        assert_eq!((s.events, s.event_gaps), (3, 2));
        assert_eq!(s.last.map(|t| t.seq), Some(6));
        assert_eq!(r.series().len(), 4);
        assert_eq!(r.series().rows()[0][0], 1e-3);
        assert_eq!(r.max_sensor_age_ns(), 300_006);
        assert_eq!(r.events.total, 3);
        assert_eq!(
            r.events.first_of(EventKind::Degraded).map(|e| e.seq),
            Some(5)
        );

        // Every event is on disk as soon as its batch is written (no flush at the end needed).
        let on_disk: Vec<u64> = events::EventLines::open(&jsonl)
            .unwrap()
            .map(|e| e.seq)
            .collect();
        assert_eq!(on_disk, [1, 4, 5]);
        intake.flush_trace().unwrap();
        let trace = String::from_utf8(intake.trace.get_ref().clone()).unwrap();
        let lines: Vec<&str> = trace.lines().collect();
        assert_eq!(lines[0], RUN_TRACE_HEADER);
        assert_eq!(lines.len(), 5);
        assert!(lines[3].starts_with("0.005,0.0005,"), "{}", lines[3]);

        let summary = r.summary();
        assert_eq!(summary.lost, 2);
        assert_eq!(summary.event_gaps, 2);
        assert_eq!(summary.events_by_kind["sensor_stale"], 1);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
