//! `run.mcap`: the run as the tools robotics users open (Foxglove, Lichtblick, PlotJuggler),
//! written as the recorder receives it. JSON messages, a JSON schema per channel, zstd chunks.
//!
//! Channels (topic names are an interface: users' layouts and scripts depend on them):
//! - `/axis/<name>/state`: every telemetry record of that axis, with the fields of its
//!   `trace.csv` columns under the same names (`NaN` there is `null` here), plus `axis`, `seq`
//!   and `cycle`;
//! - `/axis/<name>/drive`: the drive status word decoded, on the axis's first record and on
//!   every change of the word;
//! - `/events`: every accepted event, as its `events.jsonl` line;
//! - `/latency/controller/<metric>`: per second of records, percentiles of the controller's
//!   latencies (one sample per control cycle: the worst over the axes, as the controller's own
//!   histograms take it);
//! - `/moves`: every axis's moves with their metrics, written at the end of the run from the
//!   moves files (the recorder does not see moves before), at the move's end.
//!
//! Metadata records: `run` (`run.toml`), `budget` (`budget.json`) and `time` (the clock
//! mapping). Log and publish time of a message = its CLOCK_MONOTONIC instant mapped to wall-clock
//! ns with one (monotonic, wall) pair read when the writer was created.
//!
//! It owns the file's layout; it must not decide what is accepted (the recorder validates) nor
//! keep a history: what it holds is one chunk (at most [`CHUNK_SIZE`] before compression), the
//! newest second's histograms, and the chunk index the MCAP library grows by one entry per
//! chunk.

use super::events::RecordedEvent;
use flexaxis_trajectory::supervisor::MoveEntry;
use ipc_types::json_forms::{object_schema, Json, StateMessage, EVENT_FIELDS, STATE_FIELDS};
use ipc_types::messages::{DriveStatus, EventKind, Telemetry};
use mcap::records::{MessageHeader, Metadata};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::io::{Seek, Write};

/// The file's name in the run folder.
pub const MCAP_FILE: &str = "run.mcap";
/// A chunk is closed (its compressed bytes complete on disk, readable) once its messages
/// hold this many bytes before compression, or at [`McapRecorder::flush`].
pub const CHUNK_SIZE: u64 = 4 << 20;
/// Bytes of an MCAP message record besides its data (opcode, length, header).
const MESSAGE_RECORD_OVERHEAD: u64 = 1 + 8 + 2 + 4 + 8 + 8;
/// Profile string of the file's header (no ROS profile: plain JSON).
const PROFILE: &str = "";
/// Histogram range of the latency windows, ns: a minute covers any stall a run survives.
const LATENCY_MAX_NS: u64 = 60_000_000_000;

/// The controller's latency metrics of a telemetry record, in the order of their channels.
pub const LATENCY_METRICS: [&str; 6] = [
    "wake_latency_ns",
    "compute_ns",
    "sensor_age_ns",
    "e2e_ns",
    "held_cmd_age_ns",
    "loop_latency_ns",
];

/// Why `run.mcap` could not be started.
#[derive(Debug, thiserror::Error)]
pub enum McapWriteError {
    #[error("run.mcap: {what}: {source}")]
    Mcap {
        what: &'static str,
        #[source]
        source: mcap::McapError,
    },
}

fn mcap_err(what: &'static str) -> impl FnOnce(mcap::McapError) -> McapWriteError {
    move |source| McapWriteError::Mcap { what, source }
}

/// CLOCK_MONOTONIC to wall clock, fixed at one instant: wall = `wall_ns` + (t - `monotonic_ns`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct TimeMapping {
    pub monotonic_ns: u64,
    /// CLOCK_REALTIME at `monotonic_ns`, ns since the Unix epoch.
    pub wall_ns: u64,
}

impl TimeMapping {
    /// Reads both clocks now (the monotonic reading is the midpoint of two around the wall
    /// clock's).
    pub fn now() -> Self {
        let before = flexaxis_rt::monotonic_ns();
        let wall = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        let after = flexaxis_rt::monotonic_ns();
        Self {
            monotonic_ns: before + (after - before) / 2,
            wall_ns: wall,
        }
    }

    /// `t_ns` (CLOCK_MONOTONIC) as wall-clock ns.
    pub fn wall(&self, t_ns: u64) -> u64 {
        let offset = t_ns as i128 - self.monotonic_ns as i128;
        (self.wall_ns as i128 + offset).clamp(0, u64::MAX as i128) as u64
    }
}

/// What the file is started with.
#[derive(Debug, Clone)]
pub struct McapSetup {
    /// The axis names, in axis order.
    pub axes: Vec<String>,
    /// The resolved run description (`run.toml`).
    pub run_toml: String,
    /// `budget.json`, if the run folder has it.
    pub budget_json: Option<String>,
    /// CLOCK_MONOTONIC ns of the run's t = 0 (the trace's `t` counts from it).
    pub run_epoch_ns: u64,
    pub time: TimeMapping,
}

/// What was written and what could not be: in `recorder_summary.json` under `mcap`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct McapCounts {
    pub file: String,
    /// Messages written (every channel), in chunks closed on disk.
    pub messages: u64,
    /// Messages the writer could not write (an I/O error loses the open chunk's; a file that
    /// could not be started, all): lost from `run.mcap`, still in `trace.csv` and
    /// `events.jsonl`.
    pub unwritten: u64,
    /// The first error, if any.
    pub first_error: Option<String>,
}

/// `/axis/<name>/drive`: the status word and its bits by name.
#[derive(Debug, Serialize)]
struct DriveMessage<'a> {
    axis: &'a str,
    t: f64,
    cycle: u64,
    word: u32,
    enabled: bool,
    watchdog_tripped: bool,
    quick_stopping: bool,
    torque_off: bool,
    saturated: bool,
    fault: bool,
}

const DRIVE_FIELDS: &[(&str, Json)] = &[
    ("axis", Json::String),
    ("t", Json::Number),
    ("cycle", Json::Integer),
    ("word", Json::Integer),
    ("enabled", Json::Boolean),
    ("watchdog_tripped", Json::Boolean),
    ("quick_stopping", Json::Boolean),
    ("torque_off", Json::Boolean),
    ("saturated", Json::Boolean),
    ("fault", Json::Boolean),
];

impl<'a> DriveMessage<'a> {
    fn of(axis: &'a str, t: &Telemetry, epoch_ns: u64) -> Self {
        let s = DriveStatus(t.drive_status);
        Self {
            axis,
            t: t.t_ns.saturating_sub(epoch_ns) as f64 * 1e-9,
            cycle: t.cycle,
            word: t.drive_status,
            enabled: s.contains(DriveStatus::ENABLED),
            watchdog_tripped: s.contains(DriveStatus::WATCHDOG_TRIPPED),
            quick_stopping: s.contains(DriveStatus::QUICK_STOPPING),
            torque_off: s.contains(DriveStatus::TORQUE_OFF),
            saturated: s.contains(DriveStatus::SATURATED),
            fault: s.contains(DriveStatus::FAULT),
        }
    }
}

/// `/latency/controller/<metric>`: one second of one metric.
#[derive(Debug, Serialize)]
struct LatencyMessage {
    metric: &'static str,
    /// The second, from the run's t = 0, s.
    window_start_s: f64,
    window_end_s: f64,
    /// Control cycles with a sample (`loop_latency_ns` only counts the cycles that checked
    /// it).
    count: u64,
    p50_ns: Option<u64>,
    p99_ns: Option<u64>,
    p999_ns: Option<u64>,
    max_ns: Option<u64>,
}

const LATENCY_FIELDS: &[(&str, Json)] = &[
    ("metric", Json::String),
    ("window_start_s", Json::Number),
    ("window_end_s", Json::Number),
    ("count", Json::Integer),
    ("p50_ns", Json::NullableInteger),
    ("p99_ns", Json::NullableInteger),
    ("p999_ns", Json::NullableInteger),
    ("max_ns", Json::NullableInteger),
];

/// `/moves`: one element of an axis's moves file, with its end.
#[derive(Debug, Serialize)]
struct MoveMessage<'a> {
    axis: &'a str,
    /// The move's end from the run's t = 0, s: its plan's `plan_completed` event, else the
    /// last record of the run.
    end_t_s: f64,
    /// `plan_completed` or `run_end`.
    end_from: &'static str,
    #[serde(flatten)]
    entry: &'a MoveEntry,
}

const MOVE_FIELDS: &[(&str, Json)] = &[
    ("axis", Json::String),
    ("end_t_s", Json::Number),
    ("end_from", Json::String),
    ("index", Json::Integer),
    ("run_move", Json::Integer),
    ("cycle", Json::Integer),
    ("direction", Json::String),
    ("start", Json::Number),
    ("target", Json::Number),
    ("mode", Json::String),
    ("profile", Json::String),
    ("jerk", Json::Number),
    ("plan_id", Json::Integer),
    ("plan_len", Json::Integer),
    ("plan_peak_force", Json::Number),
    ("scheduled_t_ns", Json::NullableInteger),
    ("started_t_ns", Json::NullableInteger),
    ("late_s", Json::Number),
    ("completed", Json::Boolean),
    ("metrics", Json::Object),
    ("laser", Json::Object),
    ("timing", Json::Object),
    ("record_samples", Json::Integer),
    ("refused", Json::NullableString),
];

/// Every channel's topic and schema, for readers and tests: (topic, schema name, fields).
pub fn channel_layout(axes: &[String]) -> Vec<(String, String, Vec<String>)> {
    let names = |f: &[(&str, Json)]| f.iter().map(|(n, _)| n.to_string()).collect();
    let mut out = Vec::new();
    for a in axes {
        out.push((
            format!("/axis/{a}/state"),
            "AxisState".into(),
            names(STATE_FIELDS),
        ));
        out.push((
            format!("/axis/{a}/drive"),
            "DriveStatus".into(),
            names(DRIVE_FIELDS),
        ));
    }
    out.push(("/events".into(), "Event".into(), names(EVENT_FIELDS)));
    for m in LATENCY_METRICS {
        out.push((
            format!("/latency/controller/{m}"),
            "LatencyWindow".into(),
            names(LATENCY_FIELDS),
        ));
    }
    out.push(("/moves".into(), "Move".into(), names(MOVE_FIELDS)));
    out
}

/// A channel's id in the file.
#[derive(Debug, Clone, Copy)]
struct Channel(u16);

#[derive(Debug)]
struct AxisChannels {
    name: String,
    state: Channel,
    drive: Channel,
    last_drive_word: Option<u32>,
}

/// The worst of each metric over the axes' records of one control cycle.
#[derive(Debug, Clone, Copy)]
struct CycleLatency {
    cycle: u64,
    t_ns: u64,
    worst: [u64; 6],
    loop_checked: bool,
}

impl CycleLatency {
    fn of(t: &Telemetry) -> Self {
        Self {
            cycle: t.cycle,
            t_ns: t.t_ns,
            worst: [
                t.wake_latency_ns,
                t.compute_ns,
                t.sensor_age_ns,
                t.e2e_ns,
                t.held_cmd_age_ns,
                t.loop_latency_ns,
            ],
            loop_checked: t.loop_latency_ns > 0,
        }
    }

    fn merge(&mut self, t: &Telemetry) {
        let other = Self::of(t);
        for (w, o) in self.worst.iter_mut().zip(other.worst) {
            *w = (*w).max(o);
        }
        self.loop_checked |= other.loop_checked;
    }
}

/// The histograms of one second of cycles.
#[derive(Debug)]
struct LatencyWindow {
    second: Option<u64>,
    last_t_ns: u64,
    histograms: Vec<hdrhistogram::Histogram<u64>>,
}

/// The recorder's writer of `run.mcap`. Every write that fails is counted, never fatal: the
/// run and the other files go on.
pub struct McapRecorder<W: Write + Seek> {
    writer: mcap::Writer<W>,
    epoch_ns: u64,
    time: TimeMapping,
    axes: Vec<AxisChannels>,
    events: Channel,
    moves: Channel,
    latency: [Channel; 6],
    cycle: Option<CycleLatency>,
    window: LatencyWindow,
    /// (axis index, plan id) -> CLOCK_MONOTONIC ns of its `plan_completed` event: one entry
    /// per move, as the moves files have.
    plan_completed: BTreeMap<(usize, u32), u64>,
    last_t_ns: u64,
    /// By channel id: the sequence number of its next message (from 1, contiguous).
    next_seq: Vec<u32>,
    /// Messages and their record bytes in the open chunk: written once it closes.
    open_messages: u64,
    open_bytes: u64,
    buf: Vec<u8>,
    counts: McapCounts,
}

impl<W: Write + Seek> McapRecorder<W> {
    /// Starts the file on `out`: header, schemas, channels and metadata.
    pub fn create(out: W, setup: &McapSetup) -> Result<Self, McapWriteError> {
        let options = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            // Chunks are closed here (`flush`), so that what a failed close loses is known.
            .chunk_size(None)
            .compression_threads(0)
            .profile(PROFILE)
            .library(concat!("flexaxis ", env!("CARGO_PKG_VERSION")));
        let mut writer = options.create(out).map_err(mcap_err("header"))?;
        let no_metadata = BTreeMap::new();
        let channel = |w: &mut mcap::Writer<W>, topic: &str, schema: u16| {
            w.add_channel(schema, topic, "json", &no_metadata)
                .map(Channel)
                .map_err(mcap_err("channel"))
        };
        let schema = |w: &mut mcap::Writer<W>, name: &str, fields: &[(&str, Json)]| {
            w.add_schema(name, "jsonschema", &object_schema(name, fields))
                .map_err(mcap_err("schema"))
        };
        let state_schema = schema(&mut writer, "AxisState", STATE_FIELDS)?;
        let drive_schema = schema(&mut writer, "DriveStatus", DRIVE_FIELDS)?;
        let event_schema = schema(&mut writer, "Event", EVENT_FIELDS)?;
        let latency_schema = schema(&mut writer, "LatencyWindow", LATENCY_FIELDS)?;
        let move_schema = schema(&mut writer, "Move", MOVE_FIELDS)?;
        let mut axes = Vec::with_capacity(setup.axes.len());
        for name in &setup.axes {
            axes.push(AxisChannels {
                name: name.clone(),
                state: channel(&mut writer, &format!("/axis/{name}/state"), state_schema)?,
                drive: channel(&mut writer, &format!("/axis/{name}/drive"), drive_schema)?,
                last_drive_word: None,
            });
        }
        let events = channel(&mut writer, "/events", event_schema)?;
        let mut latency = [Channel(0); 6];
        for (c, m) in latency.iter_mut().zip(LATENCY_METRICS) {
            *c = channel(
                &mut writer,
                &format!("/latency/controller/{m}"),
                latency_schema,
            )?;
        }
        let moves = channel(&mut writer, "/moves", move_schema)?;
        write_metadata(&mut writer, setup)?;
        let histogram =
            || hdrhistogram::Histogram::new_with_max(LATENCY_MAX_NS, 3).expect("valid bounds");
        Ok(Self {
            writer,
            epoch_ns: setup.run_epoch_ns,
            time: setup.time,
            axes,
            events,
            moves,
            latency,
            cycle: None,
            window: LatencyWindow {
                second: None,
                last_t_ns: 0,
                histograms: (0..LATENCY_METRICS.len()).map(|_| histogram()).collect(),
            },
            plan_completed: BTreeMap::new(),
            last_t_ns: 0,
            next_seq: vec![1; moves.0 as usize + 1],
            open_messages: 0,
            open_bytes: 0,
            buf: Vec::with_capacity(1024),
            counts: McapCounts {
                file: MCAP_FILE.to_string(),
                ..McapCounts::default()
            },
        })
    }

    /// One accepted telemetry record: its state, its drive status if it changed, and its
    /// latencies into the second's histograms.
    pub fn record(&mut self, t: &Telemetry) {
        let Some(axis) = self.axes.get(t.axis as usize) else {
            self.unwritten(1, "a record of an axis the run does not have");
            return;
        };
        self.last_t_ns = self.last_t_ns.max(t.t_ns);
        let (state, drive) = (axis.state, axis.drive);
        let drive_changed = axis.last_drive_word != Some(t.drive_status);
        self.buf.clear();
        let name = &self.axes[t.axis as usize].name;
        let encoded =
            serde_json::to_writer(&mut self.buf, &StateMessage::of(name, t, self.epoch_ns));
        self.write_buffered(encoded, state, t.t_ns);
        if drive_changed {
            self.buf.clear();
            let name = &self.axes[t.axis as usize].name;
            let encoded =
                serde_json::to_writer(&mut self.buf, &DriveMessage::of(name, t, self.epoch_ns));
            self.write_buffered(encoded, drive, t.t_ns);
            self.axes[t.axis as usize].last_drive_word = Some(t.drive_status);
        }
        self.cycle_latency(t);
    }

    /// One accepted event; `t_ns` is its CLOCK_MONOTONIC instant.
    pub fn event(&mut self, e: &RecordedEvent, t_ns: u64) {
        let axis = self.axes.iter().position(|a| a.name == e.axis);
        if let (EventKind::PlanCompleted, Some(axis)) = (e.kind, axis) {
            // The event's value is the plan id.
            if (0.0..=u32::MAX as f64).contains(&e.value) {
                self.plan_completed.insert((axis, e.value as u32), t_ns);
            }
        }
        self.buf.clear();
        let encoded = serde_json::to_writer(&mut self.buf, e);
        self.write_buffered(encoded, self.events, t_ns);
    }

    /// An axis's moves (the moves file's entries), each at its end.
    pub fn moves(&mut self, axis: &str, entries: &[MoveEntry]) {
        let index = self.axes.iter().position(|a| a.name == axis);
        for entry in entries {
            let completed = index
                .and_then(|i| self.plan_completed.get(&(i, entry.plan_id)))
                .copied()
                .filter(|_| entry.plan_id != 0);
            let (end_ns, end_from) = match completed {
                Some(t) => (t, "plan_completed"),
                None => (self.last_t_ns.max(self.epoch_ns), "run_end"),
            };
            let message = MoveMessage {
                axis,
                end_t_s: end_ns.saturating_sub(self.epoch_ns) as f64 * 1e-9,
                end_from,
                entry,
            };
            self.buf.clear();
            let encoded = serde_json::to_writer(&mut self.buf, &message);
            self.write_buffered(encoded, self.moves, end_ns);
        }
    }

    /// Closes the open chunk: from here a killed launcher leaves everything written so far
    /// readable.
    pub fn flush(&mut self) {
        let closed = self.writer.flush();
        self.chunk_closed(closed.map_err(|e| format!("closing a chunk: {e}")));
    }

    pub fn counts(&self) -> &McapCounts {
        &self.counts
    }

    /// The last latency window, then the summary section and footer.
    pub fn finish(mut self) -> McapCounts {
        self.commit_cycle();
        self.emit_window();
        let finished = self.writer.finish().map(|_| ());
        self.chunk_closed(finished.map_err(|e| format!("finishing: {e}")));
        std::mem::take(&mut self.counts)
    }

    fn cycle_latency(&mut self, t: &Telemetry) {
        match &mut self.cycle {
            Some(c) if c.cycle == t.cycle => c.merge(t),
            _ => {
                self.commit_cycle();
                self.cycle = Some(CycleLatency::of(t));
            }
        }
    }

    /// The finished cycle's worst latencies into the histograms of its second (emitting the
    /// previous second's first if this is a new one).
    fn commit_cycle(&mut self) {
        let Some(c) = self.cycle.take() else {
            return;
        };
        let second = c.t_ns.saturating_sub(self.epoch_ns) / 1_000_000_000;
        if self.window.second.is_some_and(|s| s != second) {
            self.emit_window();
        }
        self.window.second = Some(second);
        self.window.last_t_ns = self.window.last_t_ns.max(c.t_ns);
        for (i, (h, v)) in self.window.histograms.iter_mut().zip(c.worst).enumerate() {
            let unchecked_loop = LATENCY_METRICS[i] == "loop_latency_ns" && !c.loop_checked;
            if !unchecked_loop {
                h.saturating_record(v);
            }
        }
    }

    /// One message per metric for the window's second, then an empty window.
    fn emit_window(&mut self) {
        let Some(second) = self.window.second.take() else {
            return;
        };
        let at = self.window.last_t_ns;
        for (i, metric) in LATENCY_METRICS.into_iter().enumerate() {
            let h = &self.window.histograms[i];
            let some = |v: u64| (!h.is_empty()).then_some(v);
            let message = LatencyMessage {
                metric,
                window_start_s: second as f64,
                window_end_s: (second + 1) as f64,
                count: h.len(),
                p50_ns: some(h.value_at_quantile(0.5)),
                p99_ns: some(h.value_at_quantile(0.99)),
                p999_ns: some(h.value_at_quantile(0.999)),
                max_ns: some(h.max()),
            };
            self.buf.clear();
            let encoded = serde_json::to_writer(&mut self.buf, &message);
            self.write_buffered(encoded, self.latency[i], at);
            self.window.histograms[i].reset();
        }
        self.window.last_t_ns = 0;
    }

    /// Writes `self.buf` (if it was encoded) to `channel`, at `t_ns` (CLOCK_MONOTONIC).
    fn write_buffered(&mut self, encoded: serde_json::Result<()>, channel: Channel, t_ns: u64) {
        if let Err(e) = encoded {
            self.unwritten(1, &format!("encoding: {e}"));
            return;
        }
        let time = self.time.wall(t_ns);
        let header = MessageHeader {
            channel_id: channel.0,
            sequence: self.next_seq[channel.0 as usize],
            log_time: time,
            publish_time: time,
        };
        match self.writer.write_to_known_channel(&header, &self.buf) {
            Ok(()) => {
                self.next_seq[channel.0 as usize] += 1;
                self.open_messages += 1;
                self.open_bytes += self.buf.len() as u64 + MESSAGE_RECORD_OVERHEAD;
                if self.open_bytes >= CHUNK_SIZE {
                    self.flush();
                }
            }
            Err(e) => {
                // The open chunk is lost with this message.
                self.chunk_closed(Err(format!("message: {e}")));
                self.unwritten(1, "");
            }
        }
    }

    /// The open chunk's messages counted written, or unwritten if it could not be closed.
    fn chunk_closed(&mut self, closed: Result<(), String>) {
        let open = std::mem::take(&mut self.open_messages);
        self.open_bytes = 0;
        match closed {
            Ok(()) => self.counts.messages += open,
            Err(why) => self.unwritten(open, &why),
        }
    }

    fn unwritten(&mut self, n: u64, why: &str) {
        self.counts.unwritten += n;
        self.note_error(why);
    }

    fn note_error(&mut self, why: &str) {
        if self.counts.first_error.is_none() && !why.is_empty() {
            self.counts.first_error = Some(why.to_string());
        }
    }
}

/// The `run`, `budget` and `time` metadata records.
fn write_metadata<W: Write + Seek>(
    w: &mut mcap::Writer<W>,
    setup: &McapSetup,
) -> Result<(), McapWriteError> {
    let record = |name: &str, pairs: &[(&str, String)]| Metadata {
        name: name.to_string(),
        metadata: pairs
            .iter()
            .map(|(k, v)| (k.to_string(), v.clone()))
            .collect(),
    };
    let run = record(
        "run",
        &[
            ("run.toml", setup.run_toml.clone()),
            ("axes", setup.axes.join(",")),
        ],
    );
    let budget = record(
        "budget",
        &[(
            "budget.json",
            setup.budget_json.clone().unwrap_or_else(|| "null".into()),
        )],
    );
    let time = record(
        "time",
        &[
            ("clock", "CLOCK_MONOTONIC".into()),
            (
                "mapping",
                "log_time = publish_time = wall_epoch_ns + (t_monotonic_ns - monotonic_epoch_ns)"
                    .into(),
            ),
            ("monotonic_epoch_ns", setup.time.monotonic_ns.to_string()),
            ("wall_epoch_ns", setup.time.wall_ns.to_string()),
            ("run_epoch_monotonic_ns", setup.run_epoch_ns.to_string()),
            (
                "run_epoch_wall_ns",
                setup.time.wall(setup.run_epoch_ns).to_string(),
            ),
        ],
    );
    for m in [run, budget, time] {
        w.write_metadata(&m).map_err(mcap_err("metadata"))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Cursor;

    const EPOCH: u64 = 1_000_000_000;

    fn setup() -> McapSetup {
        McapSetup {
            axes: vec!["x".into()],
            run_toml: "[runtime]\n".into(),
            budget_json: None,
            run_epoch_ns: EPOCH,
            time: TimeMapping {
                monotonic_ns: EPOCH,
                wall_ns: 1_700_000_000_000_000_000,
            },
        }
    }

    fn record(cycle: u64) -> Telemetry {
        Telemetry {
            seq: cycle,
            cycle,
            t_ns: EPOCH + cycle * 1_000_000,
            x1: cycle as f64 * 1e-6,
            wake_latency_ns: 10_000 + cycle % 977,
            ..Telemetry::default()
        }
    }

    /// Messages a reader gets from `bytes` before the first record it cannot read.
    fn readable(bytes: &[u8]) -> u64 {
        mcap::MessageStream::new(bytes)
            .unwrap()
            .take_while(Result::is_ok)
            .count() as u64
    }

    #[test]
    fn a_killed_writer_leaves_every_closed_chunk_readable() {
        let path =
            std::env::temp_dir().join(format!("flexaxis-mcap-killed-{}.mcap", std::process::id()));
        let file = std::io::BufWriter::new(std::fs::File::create(&path).unwrap());
        let mut w = McapRecorder::create(file, &setup()).unwrap();
        for cycle in 1..=1500 {
            w.record(&record(cycle));
        }
        w.flush();
        let closed = w.counts().messages;
        // Records in the open chunk: a launcher killed now loses them, and only them.
        for cycle in 1501..=1800 {
            w.record(&record(cycle));
        }
        let on_disk = std::fs::read(&path).unwrap();
        // 1500 states, the drive's first status, one latency window per metric of second 0.
        assert_eq!(closed, 1500 + 1 + 6);
        assert_eq!(readable(&on_disk), closed);
        let done = w.finish();
        assert_eq!((done.messages, done.unwritten), (1800 + 1 + 6 * 2, 0));
        assert_eq!(readable(&std::fs::read(&path).unwrap()), done.messages);
        std::fs::remove_file(&path).unwrap();
    }

    /// A file that takes `room` bytes, then fails every write; the test keeps its bytes.
    struct FullDisk {
        bytes: std::rc::Rc<std::cell::RefCell<Cursor<Vec<u8>>>>,
        room: usize,
    }

    impl Write for FullDisk {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            let mut bytes = self.bytes.borrow_mut();
            let left = self.room.saturating_sub(bytes.position() as usize);
            if left == 0 {
                return Err(std::io::Error::other("disk full"));
            }
            bytes.write(&buf[..buf.len().min(left)])
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    impl Seek for FullDisk {
        fn seek(&mut self, pos: std::io::SeekFrom) -> std::io::Result<u64> {
            self.bytes.borrow_mut().seek(pos)
        }
    }

    #[test]
    fn what_a_full_disk_refuses_is_counted_and_what_it_took_stays_readable() {
        let bytes = std::rc::Rc::new(std::cell::RefCell::new(Cursor::new(Vec::new())));
        let disk = FullDisk {
            bytes: bytes.clone(),
            room: 60_000,
        };
        let mut w = McapRecorder::create(disk, &setup()).unwrap();
        let records = 20_000u64;
        for cycle in 1..=records {
            w.record(&record(cycle));
            if cycle % 1000 == 0 {
                w.flush();
            }
        }
        let before_finish = w.counts().clone();
        assert!(before_finish.unwritten > 0, "{before_finish:?}");
        let done = w.finish();
        assert!(done.first_error.is_some(), "{done:?}");
        // The states, the drive's first status, a window per second and metric (20 s: 21).
        let attempted = records + 1 + 6 * (records / 1000 + 1);
        assert_eq!(done.messages + done.unwritten, attempted, "{done:?}");
        assert!(done.messages > 1000, "{done:?}");
        assert_eq!(readable(bytes.borrow().get_ref()), done.messages);
    }

    #[test]
    fn a_window_is_one_second_of_cycles_with_their_worst_over_the_axes() {
        let mut s = setup();
        s.axes = vec!["x".into(), "y".into()];
        let mut w = McapRecorder::create(Cursor::new(Vec::new()), &s).unwrap();
        for cycle in 1..=1999 {
            for axis in 0..2u8 {
                w.record(&Telemetry {
                    axis,
                    seq: 2 * cycle + axis as u64,
                    // Y's age is the worse in even cycles.
                    sensor_age_ns: 100_000
                        + if (cycle % 2 == 0) == (axis == 1) {
                            1000
                        } else {
                            0
                        },
                    ..record(cycle)
                });
            }
        }
        w.commit_cycle();
        let h = &w.window.histograms[2];
        // Second 1: cycles 1000..=1999, every one at its worst.
        assert_eq!(h.len(), 1000);
        assert!(h.equivalent(h.min(), 101_000) && h.equivalent(h.max(), 101_000));
        assert_eq!(w.window.second, Some(1));
    }
}
