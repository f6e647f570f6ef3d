//! The supervisor of the trajectory process as pure logic: runs work cycles for the launcher,
//! streams their plans to the controller, starts each move on schedule and records the metrics
//! of every move. [`Supervisor`] is the protocol as a state machine fed with validated messages
//! and times, sending through a [`Link`]; `crate::process` is the shell that wires it to
//! iceoryx2 and polls it every [`LOOP_PERIOD`]. It has no clock, no IPC and no file of its own,
//! and must not compute a control law or touch the drive.
//!
//! The machine. The supervisor serves a machine of N axes (`Settings::machine`, from the run
//! description [`Settings::from_run`]; N = 1 for a single-axis configuration,
//! [`Settings::from_config`]) with one mechanism for every N: each move is the machine's
//! straight path planned for every axis at once ([`crate::path::PathPlan`]), the work cycle runs
//! it out (the path's start -> target) and back (the reversed path). For one axis these plans
//! are the single-axis `Plan`s of the move (bit for bit with the S-curve; the smooth profile's
//! back move within a few 1e-15 relative, `tests/work_cycle.rs`), so a single-axis run records
//! what it always did. Control requests and their replies are machine-wide (one `Enable`, one
//! `StartPlan{plan_id}` for every axis); plan chunks, telemetry and events name their axis.
//!
//! Protocol with the controller (one move at a time):
//! 1. `StartCycles` accepted: both plans of the cycle (out and back) are built first; an
//!    infeasible one refuses the command with the planner's text (`BadRequest`).
//! 2. `Enable`, waiting for its reply (`BadState`, i.e. no sensor frame yet, is retried every
//!    [`ENABLE_RETRY_NS`] up to [`ENABLE_TRIES`] times; any other refusal ends the run). Then
//!    the first telemetry record holding after the reply of each axis tells where that axis is
//!    (its `x1_ref`); once every axis has told, if any is farther than [`APPROACH_TOLERANCE`]
//!    from the cycle's start (a run resumed after a stop), one approach move along the straight
//!    line from the held positions to the start (same limits, profile and modes) runs first,
//!    recorded as direction `approach` and not counted as a cycle move.
//! 3. All chunks of the move's plan are streamed, every axis's (`axis = i`, one `plan_id` for
//!    the move, axis 0's chunks first, one `seq` sequence); a chunk the controller's buffer
//!    cannot take (`UnableToDeliver`, or no subscriber yet) is sent again, unchanged (same
//!    `seq`), on the next loop. The cycle origin is [`START_LEAD_NS`] after the first plan is
//!    delivered; move `n` is due at `origin + WorkCycle::offset_ns(n)`, or as soon as its plan
//!    is delivered if later.
//! 4. One `StartPlan{plan_id}` for the machine when due and every axis's chunks are
//!    delivered, waiting for its reply. `UnknownPlan` (the controller has not drained the last
//!    chunks yet) is retried after [`START_RETRY_NS`] up to [`START_TRIES`] times; any other
//!    refusal is logged, counted and ends the run.
//! 5. The move is over when the controller has reported its end on every axis. An axis has
//!    ended with a telemetry record of the plan at its last index or in `Holding`, or with its
//!    own `PlanCompleted` event (`AxisEvent::axis`); the axes may end by either. A record of
//!    the plan `Stopping`/`Stopped`/`Fault`, or a `ControlledStop`/`PlanRanDry`/`MachineStop`/
//!    `Fault` event, on any axis ends the run as a stop (the controller stops every axis along
//!    the path). The next plan is streamed only once the move is over (choice: the controller
//!    never holds two of our plans at once, so a refused or stopped move cannot leave a stale
//!    plan behind it; the ~1 s of hold between moves leaves ample time to stream one).
//!
//! Inputs. Telemetry is one record per axis per control cycle, all axes of a cycle with the
//! same `cycle`, numbered by one `seq` sequence over every axis (one gate). A record or event
//! whose `axis` is not one of the machine's (>= N) is rejected before the gate and counted
//! (`inputs_rejected` and `axis_out_of_range`); each other is validated against its axis's
//! [`Limits`] (`Settings::limits`); commands and control replies against the first axis's.
//!
//! Records. Each move has one entry per axis ([`Supervisor::axis_moves`]), the same index,
//! direction, plan id, length and times on every axis, and the axis's own start, target, mode,
//! peak force and metrics from its own telemetry ([`MoveRecorder`] of that axis; a rigid axis's
//! load metrics are those of its mass, see [`crate::work_cycle`]; laser metrics only from its
//! records with `laser_valid`). The first axis's entries are `moves.json`, in today's format;
//! axis `i > 0`'s are `moves_<name>.json` ([`moves_file_name`]). The process shell writes them.
//!
//! Replies to the supervisor: `StartCycles` is answered twice with its `request_id`, at once
//! (accepted, `cycles_done` 0) and when the run ends (`cycles_done` so far; accepted when the
//! cycles ran out or the supervisor's Stop/Hold/Shutdown ended them, refused with the
//! controller's reason or `Timeout` otherwise). The final reply comes after the last move's
//! records (every axis's) have closed, so the moves files are complete when it arrives. Stop and SetLaw are answered
//! with the controller's reply to the forwarded request; Hold while cycling (finish the current
//! move, then stop cycling; the controller holds at the end of every plan) is answered at once;
//! Hold while idle is forwarded. Shutdown stops a running cycle (Stop to the controller), answers
//! and exits 0. Reset (clear the controller's latched stop or fault) is forwarded and answered
//! with the controller's reply; refused (`Busy`) while cycling. Disable ends any cycling and is
//! forwarded: the controller takes the power stage off and the drive quick-stops. A command that
//! fails validation is refused (`BadRequest`) and counted; a stale or repeated `seq` (a
//! duplicate) is counted but not answered, so the first answer stands.

use crate::identify::{MassCheck, MassVerdict};
use crate::path::PathPlan;
use crate::work_cycle::{
    chunk_count, metrics_json, path_chunk, plan_path, CycleError, Direction, LaserMetrics,
    MassEstimate, MoveRecorder, MoveTiming, Pushed, WorkCycle, STANDARD_RECORD_S,
};
use ipc_types::config::{Config, RuntimeSection};
use ipc_types::machine::{AxisPlant, MachineParams, PathParams};
use ipc_types::machine_config::MachineConfig;
use ipc_types::messages::moves::{DRIFT_M1, DRIFT_M2};
use ipc_types::messages::{
    AxisEvent, AxisState, ControlReply, ControlRequest, ControlRequestKind, EventKind, Limits,
    PlanChunk, Reject, ReplyReason, SeqGate, SupervisorCommand, SupervisorCommandKind,
    SupervisorReply, Telemetry,
};
use ipc_types::run::RunDescription;
use serde::Serialize;
use std::collections::VecDeque;
use std::time::Duration;

/// Poll period of the loop.
pub const LOOP_PERIOD: Duration = Duration::from_millis(2);
/// A request without reply after this long is answered `Timeout` by the requester, ns.
pub const REPLY_TIMEOUT_NS: u64 = 1_000_000_000;
/// A supervisor reply that cannot be delivered for this long is dropped (and counted), ns.
pub const REPLY_DELIVERY_NS: u64 = 1_000_000_000;
/// Cycle origin after the first plan is delivered, ns.
pub const START_LEAD_NS: u64 = 50_000_000;
/// Delay before a StartPlan refused with `UnknownPlan` is sent again, ns.
pub const START_RETRY_NS: u64 = 20_000_000;
/// StartPlan attempts per move.
pub const START_TRIES: u32 = 5;
/// Delay before an Enable refused with `BadState` is sent again, ns.
pub const ENABLE_RETRY_NS: u64 = 100_000_000;
/// Enable attempts per run (5 s at [`ENABLE_RETRY_NS`]).
pub const ENABLE_TRIES: u32 = 50;
/// Slack after a plan's duration before a move that never ends is abandoned (`Timeout`), ns.
pub const PLAY_SLACK_NS: u64 = 2_000_000_000;
/// Axes holding within this distance of the cycle's start (each axis) need no approach move,
/// m (the controller accepts a plan starting within 1 mm of its hold).
pub const APPROACH_TOLERANCE: f64 = 0.5e-3;
/// Slack after a record's length before it is closed without more telemetry, ns.
pub const RECORD_SLACK_NS: u64 = 1_000_000_000;

/// What became of one send.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Delivery {
    Delivered,
    /// Not taken now (a full buffer, no subscriber yet): send the same message again later.
    Retry,
    /// Broken port: the message is lost.
    Failed,
}

/// Where the supervisor's messages go.
pub trait Link {
    fn send_chunk(&mut self, chunk: &PlanChunk) -> Delivery;
    fn send_request(&mut self, request: &ControlRequest) -> Delivery;
    fn send_reply(&mut self, reply: &SupervisorReply) -> Delivery;
    /// A finished move, for whoever watches (the Zenoh bridge); a link without that channel
    /// takes it and drops it.
    fn send_move(&mut self, _done: &ipc_types::messages::MoveDone) -> Delivery {
        Delivery::Delivered
    }
}

/// Fixed inputs of the supervisor.
#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    /// The machine's axes, and its path: the outbound move of the work cycle.
    pub machine: MachineParams,
    /// Controller sample period, s (the plans' dt; one loop for every axis).
    pub dt: f64,
    /// Work cycle period, s.
    pub period_s: f64,
    /// Longest record of a move, s: the standard 4.5 s, cut to half a period so that a record
    /// never overlaps the next move.
    pub record_s: f64,
    /// Plausibility bounds per axis (as the machine's axes).
    pub limits: Vec<Limits>,
}

impl Settings {
    /// A machine at controller period `dt`, with the cycle period of `runtime` and each axis's
    /// [`Limits::from_axis`].
    pub fn from_machine(machine: MachineParams, dt: f64, runtime: &RuntimeSection) -> Self {
        let limits = machine
            .axes
            .iter()
            .map(|a| Limits::from_axis(&a.plant))
            .collect();
        Self {
            machine,
            dt,
            period_s: runtime.cycle_period_s,
            record_s: STANDARD_RECORD_S.min(0.5 * runtime.cycle_period_s),
            limits,
        }
    }

    /// The run description the launcher resolved (what the process loads): its machine, its
    /// runtime, and each axis's limits as the launcher decided them.
    pub fn from_run(run: &RunDescription) -> Self {
        let dt = run.machine.axes[0].controller.period();
        Self {
            limits: run.limits(),
            ..Self::from_machine(run.machine.clone(), dt, &run.runtime)
        }
    }

    /// A launch file resolved (either form).
    pub fn from_machine_config(mc: &MachineConfig) -> Self {
        let dt = mc.machine.axes[0].controller.period();
        Self::from_machine(mc.machine.clone(), dt, &mc.runtime)
    }

    /// A single-axis configuration: the machine of one axis `x` of
    /// [`MachineConfig::from_single`].
    pub fn from_config(cfg: &Config) -> Self {
        Self::from_machine_config(&MachineConfig::from_single(cfg))
    }

    pub fn axis_count(&self) -> usize {
        self.machine.axes.len()
    }
}

/// The file of axis `axis` (named `name`) in the run folder: `moves.json` for the first axis
/// (the single-axis file users' scripts read), `moves_<name>.json` for every other.
pub fn moves_file_name(axis: usize, name: &str) -> String {
    if axis == 0 {
        "moves.json".to_string()
    } else {
        format!("moves_{name}.json")
    }
}

/// The moves of a `moves.json` (or `moves_<name>.json`) file.
pub fn read_moves(path: &std::path::Path) -> Result<Vec<MoveEntry>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))
}

/// One element of `moves.json` (of `moves_<name>.json` for another axis: the same fields, of
/// that axis): written by the trajectory process, read back by the launcher's report
/// ([`read_moves`]).
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct MoveEntry {
    /// Position in the file (moves of every run of the process).
    pub index: usize,
    /// Move number within its run, from 0.
    pub run_move: u64,
    /// Work cycle number within its run, from 0.
    pub cycle: u64,
    pub direction: Direction,
    /// This axis's start and target, m.
    pub start: f64,
    pub target: f64,
    /// This axis's reference mode (`motor` for a rigid axis).
    pub mode: String,
    pub profile: String,
    /// The path's jerk limit, m/s^3 (the move's, for one axis).
    pub jerk: f64,
    /// 0 if no plan was made.
    pub plan_id: u32,
    /// Samples of the plan.
    pub plan_len: usize,
    /// Peak feed-forward force of this axis's plan, N.
    pub plan_peak_force: f64,
    /// CLOCK_MONOTONIC ns the move was due.
    pub scheduled_t_ns: Option<u64>,
    /// CLOCK_MONOTONIC ns the controller started it (its first telemetry record of the plan;
    /// the StartPlan reply before that record is seen).
    pub started_t_ns: Option<u64>,
    /// StartPlan sent after the due time by this much, s.
    pub late_s: Option<f64>,
    /// The controller reported the end of the plan.
    pub completed: bool,
    /// Metrics of NOTES from the record (truth for x2), keys as in NOTES.
    pub metrics: Option<serde_json::Map<String, serde_json::Value>>,
    /// Metrics from the verification laser alone.
    pub laser: Option<LaserMetrics>,
    /// The loop's timing during the record (stalls that explain a force peak).
    pub timing: Option<MoveTiming>,
    /// Telemetry records in the record.
    pub record_samples: usize,
    /// The drift watch: the modal masses estimated from the record, against the controller's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub masses: Option<crate::identify::MassCheck>,
    /// Why the record gave no mass estimate (a flexible axis's move).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub masses_error: Option<String>,
    /// Why the move did not run, if it did not.
    pub refused: Option<String>,
}

/// Counts of what went wrong or was done, written to `trajectory_summary.json`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct Counters {
    pub commands_accepted: u64,
    /// Supervisor commands refused (invalid, duplicate, out of order, infeasible).
    pub commands_refused: u64,
    /// Controller replies other than Ok (timeouts included).
    pub controller_refusals: u64,
    pub request_timeouts: u64,
    pub requests_lost: u64,
    pub chunks_sent: u64,
    /// Chunk sends the controller could not take at once (sent again later).
    pub chunk_retries: u64,
    pub replies_dropped: u64,
    pub moves_started: u64,
    pub moves_completed: u64,
    /// Telemetry records, replies and events that failed validation.
    pub inputs_rejected: u64,
    /// Telemetry records and events naming an axis the machine does not have (also counted in
    /// `inputs_rejected`).
    pub axis_out_of_range: u64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Purpose {
    Enable,
    StartPlan {
        plan_id: u32,
    },
    /// Answer supervisor command `command_id` with the controller's reason.
    Forward {
        command_id: u64,
    },
    /// The Stop of a Shutdown: answer `command_id`, then exit.
    ShutdownStop {
        command_id: u64,
    },
}

#[derive(Debug, Clone, Copy)]
struct Outstanding {
    request_id: u64,
    purpose: Purpose,
    deadline_ns: u64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    Enabling,
    EnableRetry {
        at_ns: u64,
    },
    /// Enabled at `since_ns`: waiting for a telemetry record of every axis that says where it
    /// holds (`Run::held`).
    Locating {
        since_ns: u64,
        deadline_ns: u64,
    },
    Streaming,
    Armed,
    Starting,
    Playing,
    /// No more moves: the run ends once the records have closed.
    Draining {
        reason: ReplyReason,
    },
}

#[derive(Debug, Clone)]
struct Active {
    /// The move to the cycle's start before the first cycle move (not counted, not scheduled).
    approach: bool,
    run_move: u64,
    entry: usize,
    plan_id: u32,
    plan: usize,
    /// Chunks per axis (every axis of a path has the same number of samples).
    n_chunks: usize,
    /// Next chunk to send over every axis's, axis-major: axis `j / n_chunks`, chunk
    /// `j % n_chunks`.
    next_chunk: usize,
    first_seq: u64,
    chunk_t_ns: u64,
    due_ns: Option<u64>,
    retry_at_ns: Option<u64>,
    start_tries: u32,
    accepted_t_ns: u64,
    play_deadline_ns: u64,
    /// Axes that have reported the end of the plan.
    ended: Vec<bool>,
}

#[derive(Debug)]
struct Run {
    command_id: u64,
    cycle: WorkCycle<PathParams>,
    /// Plans of the out (0) and back (1) moves, the same every cycle, and of the approach to
    /// the start (2) when the axes were elsewhere.
    plans: Vec<PathPlan>,
    /// Where each axis holds after Enable (`Phase::Locating`).
    held: Vec<Option<f64>>,
    phase: Phase,
    origin_ns: Option<u64>,
    moves_done: u64,
    hold: bool,
    enable_tries: u32,
    active: Option<Active>,
}

#[derive(Debug)]
struct OpenRecord {
    entry: usize,
    axis: usize,
    recorder: MoveRecorder,
    wall_deadline_ns: u64,
}

/// The supervisor's protocol state machine (see the module doc). Feed it validated-or-not
/// messages with `on_*` and call [`Supervisor::tick`] every loop.
#[derive(Debug)]
pub struct Supervisor {
    settings: Settings,
    run: Option<Run>,
    /// `moves[axis][index]`: every axis has an entry for every move.
    moves: Vec<Vec<MoveEntry>>,
    moves_changed: bool,
    records: Vec<OpenRecord>,
    outstanding: Vec<Outstanding>,
    pending_requests: VecDeque<ControlRequest>,
    pending_replies: VecDeque<(SupervisorReply, u64)>,
    /// Finished moves not yet sent, and the sequence number of the last made.
    pending_moves: VecDeque<ipc_types::messages::MoveDone>,
    move_seq: u64,
    command_gate: SeqGate,
    reply_gate: SeqGate,
    telemetry_gate: SeqGate,
    event_gate: SeqGate,
    counters: Counters,
    chunk_seq: u64,
    request_seq: u64,
    request_id: u64,
    reply_seq: u64,
    plan_id: u32,
    cycles_done_total: u64,
    shutting_down: bool,
    exit_when_flushed: bool,
}

fn reason_name(r: ReplyReason) -> &'static str {
    match r {
        ReplyReason::Ok => "ok",
        ReplyReason::BadState => "bad_state",
        ReplyReason::UnknownPlan => "unknown_plan",
        ReplyReason::PlanInvalid => "plan_invalid",
        ReplyReason::Busy => "busy",
        ReplyReason::Faulted => "faulted",
        ReplyReason::BadRequest => "bad_request",
        ReplyReason::Timeout => "timeout",
    }
}

impl Supervisor {
    pub fn new(settings: Settings) -> Self {
        Self {
            moves: vec![Vec::new(); settings.axis_count()],
            settings,
            run: None,
            moves_changed: false,
            records: Vec::new(),
            outstanding: Vec::new(),
            pending_requests: VecDeque::new(),
            pending_replies: VecDeque::new(),
            pending_moves: VecDeque::new(),
            move_seq: 0,
            command_gate: SeqGate::new(),
            reply_gate: SeqGate::new(),
            telemetry_gate: SeqGate::new(),
            event_gate: SeqGate::new(),
            counters: Counters::default(),
            chunk_seq: 0,
            request_seq: 0,
            request_id: 0,
            reply_seq: 0,
            plan_id: 0,
            cycles_done_total: 0,
            shutting_down: false,
            exit_when_flushed: false,
        }
    }

    /// The first axis's moves (`moves.json`).
    pub fn moves(&self) -> &[MoveEntry] {
        &self.moves[0]
    }

    /// Axis `axis`'s moves (its file, [`Supervisor::move_files`]).
    ///
    /// # Panics
    /// If `axis >= settings().axis_count()`.
    pub fn axis_moves(&self, axis: usize) -> &[MoveEntry] {
        &self.moves[axis]
    }

    /// Every axis's file name in the run folder with its moves, first axis first.
    pub fn move_files(&self) -> impl Iterator<Item = (String, &[MoveEntry])> + '_ {
        self.settings
            .machine
            .axes
            .iter()
            .zip(&self.moves)
            .enumerate()
            .map(|(i, (a, m))| (moves_file_name(i, &a.name), m.as_slice()))
    }

    pub fn settings(&self) -> &Settings {
        &self.settings
    }

    /// True once since the last call if `moves()` changed.
    pub fn take_moves_changed(&mut self) -> bool {
        std::mem::take(&mut self.moves_changed)
    }

    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    /// Work cycles completed over every run.
    pub fn cycles_done_total(&self) -> u64 {
        self.cycles_done_total
    }

    pub fn is_cycling(&self) -> bool {
        self.run.is_some()
    }

    /// A Shutdown was handled and its answer delivered (or dropped): the process may exit.
    pub fn exit_requested(&self) -> bool {
        self.exit_when_flushed
            && self.run.is_none()
            && self.pending_replies.is_empty()
            && !self
                .outstanding
                .iter()
                .any(|o| matches!(o.purpose, Purpose::ShutdownStop { .. }))
    }

    /// Input gates, for the summary: (name, gate).
    pub fn gates(&self) -> [(&'static str, &SeqGate); 4] {
        [
            ("supervisor_command", &self.command_gate),
            ("control_reply", &self.reply_gate),
            ("telemetry", &self.telemetry_gate),
            ("axis_event", &self.event_gate),
        ]
    }

    /// Closes every open record (their metrics cover what was recorded): the process ends.
    pub fn finish(&mut self) {
        while let Some(r) = self.records.pop() {
            let closed = r.recorder.start_t_ns().unwrap_or(0);
            self.finalize(r, closed);
        }
    }

    // ---- inputs ----

    pub fn on_command(&mut self, cmd: &SupervisorCommand, now_ns: u64) {
        let checked = self
            .command_gate
            .check(cmd, &self.settings.limits[0])
            .and_then(|()| cmd.kind());
        let kind = match checked {
            Ok(k) => k,
            Err(e @ (Reject::StaleSequence { .. } | Reject::RepeatedSequence { .. })) => {
                self.counters.commands_refused += 1;
                tracing::info!(error = %e, "supervisor command ignored (duplicate)");
                return;
            }
            Err(e) => {
                self.counters.commands_refused += 1;
                tracing::warn!(error = %e, "supervisor command refused");
                if cmd.request_id != 0 {
                    self.reply(cmd.request_id, ReplyReason::BadRequest, now_ns);
                }
                return;
            }
        };
        let id = cmd.request_id;
        match kind {
            SupervisorCommandKind::StartCycles { cycles } => {
                if self.run.is_some() || self.shutting_down {
                    self.counters.commands_refused += 1;
                    tracing::warn!("StartCycles refused: a run is already in progress");
                    self.reply(id, ReplyReason::BadState, now_ns);
                    return;
                }
                match self.prepare_run(id, cycles) {
                    Ok(run) => {
                        self.counters.commands_accepted += 1;
                        self.run = Some(run);
                        self.reply(id, ReplyReason::Ok, now_ns);
                        self.request(ControlRequestKind::Enable, Purpose::Enable, now_ns);
                    }
                    Err((index, e)) => {
                        self.counters.commands_refused += 1;
                        tracing::warn!(index, error = %e, "StartCycles refused: a move is refused");
                        let out = self.settings.machine.path.clone();
                        let cycle = WorkCycle::new(out.clone(), cycles, 1.0);
                        let params = cycle.map_or(out, |c| c.params(index));
                        let entry = self.new_entry(index, &params, None, 0, Direction::of(index));
                        let why = e.to_string();
                        self.each_entry(entry, |m| m.refused = Some(why.clone()));
                        self.reply(id, ReplyReason::BadRequest, now_ns);
                    }
                }
            }
            SupervisorCommandKind::Stop => {
                self.counters.commands_accepted += 1;
                if self.run.is_some() {
                    tracing::info!("Stop: controlled stop, cycling ends");
                    self.abort(ReplyReason::Ok, "stopped by the supervisor");
                }
                self.request(
                    ControlRequestKind::Stop,
                    Purpose::Forward { command_id: id },
                    now_ns,
                );
            }
            SupervisorCommandKind::Hold => {
                self.counters.commands_accepted += 1;
                if let Some(run) = self.run.as_mut() {
                    run.hold = true;
                    let done = run.moves_done;
                    tracing::info!("Hold: cycling ends after the current move");
                    self.reply_cycles(id, ReplyReason::Ok, done, now_ns);
                } else {
                    self.request(
                        ControlRequestKind::Hold,
                        Purpose::Forward { command_id: id },
                        now_ns,
                    );
                }
            }
            SupervisorCommandKind::SetLaw { law } => {
                self.counters.commands_accepted += 1;
                self.request(
                    ControlRequestKind::SetLaw { law },
                    Purpose::Forward { command_id: id },
                    now_ns,
                );
            }
            SupervisorCommandKind::Reset => {
                if self.run.is_some() {
                    self.counters.commands_refused += 1;
                    tracing::warn!("Reset refused: the cycles are running");
                    self.reply(id, ReplyReason::Busy, now_ns);
                    return;
                }
                self.counters.commands_accepted += 1;
                self.request(
                    ControlRequestKind::Reset,
                    Purpose::Forward { command_id: id },
                    now_ns,
                );
            }
            SupervisorCommandKind::Disable => {
                self.counters.commands_accepted += 1;
                if self.run.is_some() {
                    tracing::info!("Disable: power stage off, cycling ends");
                    self.abort(ReplyReason::Ok, "disabled by the supervisor");
                }
                self.request(
                    ControlRequestKind::Disable,
                    Purpose::Forward { command_id: id },
                    now_ns,
                );
            }
            SupervisorCommandKind::Shutdown => {
                self.counters.commands_accepted += 1;
                self.shutting_down = true;
                self.exit_when_flushed = true;
                if self.run.is_some() {
                    self.abort(ReplyReason::Ok, "stopped by a shutdown");
                    self.finish();
                    self.request(
                        ControlRequestKind::Stop,
                        Purpose::ShutdownStop { command_id: id },
                        now_ns,
                    );
                } else {
                    self.reply(id, ReplyReason::Ok, now_ns);
                }
            }
        }
    }

    pub fn on_control_reply(&mut self, reply: &ControlReply, now_ns: u64) {
        if let Err(e) = self.reply_gate.check(reply, &self.settings.limits[0]) {
            self.counters.inputs_rejected += 1;
            tracing::warn!(error = %e, "control reply rejected");
            return;
        }
        let Some(pos) = self
            .outstanding
            .iter()
            .position(|o| o.request_id == reply.request_id)
        else {
            return; // answered already (timed out) or not ours
        };
        let o = self.outstanding.remove(pos);
        let reason = reply.reason().unwrap_or(ReplyReason::BadRequest);
        self.resolve(o, reason, reply.t_ns, now_ns);
    }

    pub fn on_telemetry(&mut self, rec: &Telemetry, now_ns: u64) {
        let axis = rec.axis as usize;
        let Some(limits) = self.axis_limits(axis) else {
            return;
        };
        if self.telemetry_gate.check(rec, &limits).is_err() {
            self.counters.inputs_rejected += 1;
            return;
        }
        let mut i = 0;
        while i < self.records.len() {
            if self.records[i].recorder.push(rec) == Pushed::Closed {
                let r = self.records.swap_remove(i);
                self.finalize(r, rec.t_ns);
            } else {
                i += 1;
            }
        }
        let Some(run) = self.run.as_ref() else {
            return;
        };
        if let Phase::Locating { since_ns, .. } = run.phase {
            if rec.t_ns >= since_ns && rec.axis_state() == Ok(AxisState::Holding) {
                let run = self.run.as_mut().expect("a run");
                run.held[axis].get_or_insert(rec.x1_ref);
                if let Some(held) = run.held.iter().copied().collect::<Option<Vec<f64>>>() {
                    self.located(&held, now_ns);
                }
            }
            return;
        }
        let Some(a) = run.active.as_ref() else {
            return;
        };
        if run.phase != Phase::Playing || rec.plan_id != a.plan_id || rec.t_ns < a.accepted_t_ns {
            return;
        }
        let total = run.plans[a.plan].len() as u64;
        match rec.axis_state() {
            Ok(AxisState::Holding) => self.axis_ended(axis, now_ns),
            Ok(AxisState::Stopping | AxisState::Stopped) => {
                self.abort(ReplyReason::BadState, "the controller stopped the move")
            }
            Ok(AxisState::Fault) => self.abort(ReplyReason::Faulted, "the controller faulted"),
            _ if rec.plan_index as u64 + 1 >= total => self.axis_ended(axis, now_ns),
            _ => {}
        }
    }

    /// The limits of machine axis `axis`; `None` (the input rejected and counted) if the
    /// machine has no such axis.
    fn axis_limits(&mut self, axis: usize) -> Option<Limits> {
        let l = self.settings.limits.get(axis).copied();
        if l.is_none() {
            self.counters.inputs_rejected += 1;
            self.counters.axis_out_of_range += 1;
        }
        l
    }

    pub fn on_event(&mut self, ev: &AxisEvent, now_ns: u64) {
        let axis = ev.axis as usize;
        let Some(limits) = self.axis_limits(axis) else {
            return;
        };
        if self.event_gate.check(ev, &limits).is_err() {
            self.counters.inputs_rejected += 1;
            return;
        }
        let Ok(kind) = ev.kind() else { return };
        let Some(run) = self.run.as_ref() else {
            return;
        };
        let playing = run.phase == Phase::Playing;
        let ours = run
            .active
            .as_ref()
            .is_some_and(|a| ev.value == a.plan_id as f64);
        match kind {
            EventKind::PlanCompleted if playing && ours => self.axis_ended(axis, now_ns),
            EventKind::Fault if playing => {
                self.abort(ReplyReason::Faulted, "the controller faulted")
            }
            EventKind::ControlledStop | EventKind::PlanRanDry | EventKind::MachineStop
                if playing =>
            {
                self.abort(ReplyReason::BadState, "the controller stopped the move")
            }
            _ => {}
        }
    }

    // ---- the loop ----

    /// Sends what is due, handles timeouts and advances the run.
    pub fn tick(&mut self, link: &mut dyn Link, now_ns: u64) {
        while let Some(r) = self.pending_requests.front() {
            match link.send_request(r) {
                Delivery::Delivered => {
                    self.pending_requests.pop_front();
                }
                Delivery::Retry => break,
                Delivery::Failed => {
                    // Its outstanding entry times out and is answered Timeout.
                    self.counters.requests_lost += 1;
                    self.pending_requests.pop_front();
                }
            }
        }
        while let Some((r, deadline)) = self.pending_replies.front() {
            match link.send_reply(r) {
                Delivery::Delivered => {
                    self.pending_replies.pop_front();
                }
                Delivery::Retry if now_ns < *deadline => break,
                _ => {
                    self.counters.replies_dropped += 1;
                    self.pending_replies.pop_front();
                }
            }
        }
        while let Some(m) = self.pending_moves.front() {
            match link.send_move(m) {
                Delivery::Retry => break,
                _ => {
                    self.pending_moves.pop_front();
                }
            }
        }
        let mut i = 0;
        while i < self.outstanding.len() {
            if now_ns >= self.outstanding[i].deadline_ns {
                let o = self.outstanding.remove(i);
                self.counters.request_timeouts += 1;
                self.pending_requests
                    .retain(|r| r.request_id != o.request_id);
                self.resolve(o, ReplyReason::Timeout, now_ns, now_ns);
            } else {
                i += 1;
            }
        }
        let mut i = 0;
        while i < self.records.len() {
            if now_ns >= self.records[i].wall_deadline_ns {
                let r = self.records.swap_remove(i);
                self.finalize(r, now_ns);
            } else {
                i += 1;
            }
        }
        self.advance(link, now_ns);
    }

    fn advance(&mut self, link: &mut dyn Link, now_ns: u64) {
        let Some(run) = self.run.as_mut() else {
            return;
        };
        match run.phase {
            Phase::EnableRetry { at_ns } if now_ns >= at_ns => {
                run.phase = Phase::Enabling;
                self.request(ControlRequestKind::Enable, Purpose::Enable, now_ns);
            }
            Phase::Locating { deadline_ns, .. } if now_ns >= deadline_ns => {
                tracing::error!("no telemetry after Enable: where the axis is is unknown");
                self.abort(ReplyReason::Timeout, "no telemetry after Enable");
            }
            Phase::Streaming => {
                let Some(a) = run.active.as_mut() else {
                    return;
                };
                let plan = &run.plans[a.plan];
                let total = a.n_chunks * plan.axis_count();
                while a.next_chunk < total {
                    let seq = a.first_seq + a.next_chunk as u64;
                    let (axis, k) = (a.next_chunk / a.n_chunks, a.next_chunk % a.n_chunks);
                    let c = path_chunk(plan, axis, a.plan_id, k, seq, a.chunk_t_ns);
                    self.chunk_seq = self.chunk_seq.max(seq);
                    match link.send_chunk(&c) {
                        Delivery::Delivered => {
                            self.counters.chunks_sent += 1;
                            a.next_chunk += 1;
                        }
                        Delivery::Retry => {
                            self.counters.chunk_retries += 1;
                            break;
                        }
                        Delivery::Failed => {
                            tracing::error!("plan port broken, cycling ends");
                            self.abort(ReplyReason::Timeout, "the plan could not be sent");
                            return;
                        }
                    }
                }
                if a.next_chunk == total {
                    a.due_ns = Some(if a.approach {
                        now_ns + START_LEAD_NS
                    } else {
                        let origin = *run.origin_ns.get_or_insert(now_ns + START_LEAD_NS);
                        origin + run.cycle.offset_ns(a.run_move)
                    });
                    run.phase = Phase::Armed;
                    let (entry, due) = (a.entry, a.due_ns);
                    self.each_entry(entry, |m| m.scheduled_t_ns = due);
                }
            }
            Phase::Armed => {
                let Some(a) = run.active.as_mut() else {
                    return;
                };
                let due = a.due_ns.unwrap_or(now_ns);
                if now_ns < due.max(a.retry_at_ns.unwrap_or(0)) {
                    return;
                }
                a.start_tries += 1;
                run.phase = Phase::Starting;
                let (plan_id, entry) = (a.plan_id, a.entry);
                if a.start_tries == 1 {
                    let late = now_ns.saturating_sub(due) as f64 * 1e-9;
                    self.each_entry(entry, |m| m.late_s = Some(late));
                }
                self.request(
                    ControlRequestKind::StartPlan { plan_id },
                    Purpose::StartPlan { plan_id },
                    now_ns,
                );
            }
            Phase::Playing
                if run
                    .active
                    .as_ref()
                    .is_some_and(|a| now_ns >= a.play_deadline_ns) =>
            {
                tracing::error!("the controller never reported the end of the move");
                self.abort(ReplyReason::Timeout, "the move never ended");
            }
            Phase::Draining { reason } if self.records.is_empty() => {
                let (id, done) = (run.command_id, run.moves_done);
                self.run = None;
                tracing::info!(
                    reason = reason_name(reason),
                    cycles_done = done / 2,
                    "run ended"
                );
                self.reply_cycles(id, reason, done, now_ns);
            }
            _ => {}
        }
    }

    // ---- run control ----

    fn prepare_run(&self, command_id: u64, cycles: u32) -> Result<Run, (u64, CycleError)> {
        let s = &self.settings;
        let cycle =
            WorkCycle::new(s.machine.path.clone(), cycles, s.period_s).map_err(|e| (0, e))?;
        let out = cycle.plan_path(0, &s.machine, s.dt).map_err(|e| (0, e))?;
        let back = cycle.plan_path(1, &s.machine, s.dt).map_err(|e| (1, e))?;
        Ok(Run {
            command_id,
            cycle,
            plans: vec![out, back],
            held: vec![None; s.axis_count()],
            phase: Phase::Enabling,
            origin_ns: None,
            moves_done: 0,
            hold: false,
            enable_tries: 1,
            active: None,
        })
    }

    /// Applies `f` to move `entry` of every axis (the fields every axis shares).
    fn each_entry(&mut self, entry: usize, mut f: impl FnMut(&mut MoveEntry)) {
        for axis in &mut self.moves {
            f(&mut axis[entry]);
        }
        self.moves_changed = true;
    }

    /// A new move entry on every axis for the move along `path`; `plan` is (samples, peak
    /// force per axis) of its plan, if one was made.
    fn new_entry(
        &mut self,
        run_move: u64,
        path: &PathParams,
        plan: Option<(usize, &[f64])>,
        plan_id: u32,
        direction: Direction,
    ) -> usize {
        let index = self.moves[0].len();
        for (i, (axis, moves)) in self
            .settings
            .machine
            .axes
            .iter()
            .zip(&mut self.moves)
            .enumerate()
        {
            moves.push(MoveEntry {
                index,
                run_move,
                cycle: run_move / 2,
                direction,
                start: path.start[i],
                target: path.target[i],
                mode: axis.mode.name().to_string(),
                profile: path.profile.name().to_string(),
                jerk: path.j_max,
                plan_id,
                plan_len: plan.map_or(0, |p| p.0),
                plan_peak_force: plan.map_or(0.0, |p| p.1[i]),
                scheduled_t_ns: None,
                started_t_ns: None,
                late_s: None,
                completed: false,
                metrics: None,
                laser: None,
                timing: None,
                record_samples: 0,
                masses: None,
                masses_error: None,
                refused: None,
            });
        }
        self.moves_changed = true;
        index
    }

    /// Every axis holds, at `held` (m, per axis): the cycles begin, after an approach move to
    /// their start if any axis is not there.
    fn located(&mut self, held: &[f64], now_ns: u64) {
        let Some(run) = self.run.as_mut() else {
            return;
        };
        let out = run.cycle.params(0);
        let away = held
            .iter()
            .zip(&out.start)
            .any(|(x, s)| (x - s).abs() > APPROACH_TOLERANCE);
        if !away {
            return self.next_move(now_ns);
        }
        let path = PathParams {
            start: held.to_vec(),
            target: out.start.clone(),
            ..out
        };
        // An axis may have stopped a little beyond its stroke (the drive's quick stop ran on):
        // the way back in starts from where it is, within the measurement margin.
        let mut machine = MachineParams {
            axes: self.settings.machine.axes.clone(),
            path: path.clone(),
        };
        for a in &mut machine.axes {
            match &mut a.plant {
                AxisPlant::Flexible { plant, .. } => {
                    plant.stroke_min -= Limits::POSITION_MARGIN;
                    plant.stroke_max += Limits::POSITION_MARGIN;
                }
                AxisPlant::Rigid(r) => {
                    r.stroke_min -= Limits::POSITION_MARGIN;
                    r.stroke_max += Limits::POSITION_MARGIN;
                }
            }
        }
        let text = |x: &[f64]| {
            let v: Vec<String> = x.iter().map(|x| format!("{x:.4}")).collect();
            v.join(", ")
        };
        let (from, to) = (text(held), text(&path.target));
        let plan = match plan_path(&machine, self.settings.dt) {
            Ok(p) => p,
            Err(e) => {
                tracing::warn!(from_m = %from, to_m = %to, error = %e, "the approach move is refused");
                let done = run.moves_done;
                let entry = self.new_entry(done, &path, None, 0, Direction::Approach);
                let why = format!("approach: {e}");
                self.each_entry(entry, |m| m.refused = Some(why.clone()));
                return self.abort(ReplyReason::BadRequest, "approach move refused");
            }
        };
        tracing::info!(
            from_m = %from,
            to_m = %to,
            "the axes hold away from the start: approach move first"
        );
        let len = plan.len();
        let done = run.moves_done;
        self.plan_id = self.plan_id.wrapping_add(1).max(1);
        let plan_id = self.plan_id;
        let summary = Some((len, plan.peak_force.as_slice()));
        let entry = self.new_entry(done, &path, summary, plan_id, Direction::Approach);
        let run = self.run.as_mut().expect("a run");
        run.plans.truncate(2);
        run.plans.push(plan);
        self.stream(true, done, entry, plan_id, 2, len, now_ns);
    }

    /// Starts streaming plan `plan` of the run as the active move.
    #[allow(clippy::too_many_arguments)]
    fn stream(
        &mut self,
        approach: bool,
        run_move: u64,
        entry: usize,
        plan_id: u32,
        plan: usize,
        len: usize,
        now_ns: u64,
    ) {
        let first_seq = self.chunk_seq + 1;
        let n_axes = self.settings.axis_count();
        let Some(run) = self.run.as_mut() else {
            return;
        };
        run.active = Some(Active {
            approach,
            run_move,
            entry,
            plan_id,
            plan,
            n_chunks: chunk_count(len),
            next_chunk: 0,
            first_seq,
            chunk_t_ns: now_ns,
            due_ns: None,
            retry_at_ns: None,
            start_tries: 0,
            accepted_t_ns: 0,
            play_deadline_ns: u64::MAX,
            ended: vec![false; n_axes],
        });
        run.phase = Phase::Streaming;
    }

    /// Takes the next move of the run and starts streaming it; drains the run if none is left.
    fn next_move(&mut self, now_ns: u64) {
        let Some(run) = self.run.as_mut() else {
            return;
        };
        let next = if run.hold {
            None
        } else {
            run.cycle.next_scheduled()
        };
        let Some(m) = next else {
            run.phase = Phase::Draining {
                reason: ReplyReason::Ok,
            };
            return;
        };
        self.plan_id = self.plan_id.wrapping_add(1).max(1);
        let plan_id = self.plan_id;
        let plan_idx = (m.index % 2) as usize;
        let plan = &run.plans[plan_idx];
        let (len, peaks) = (plan.len(), plan.peak_force.clone());
        let entry = self.new_entry(
            m.index,
            &m.params,
            Some((len, &peaks)),
            plan_id,
            m.direction,
        );
        self.stream(false, m.index, entry, plan_id, plan_idx, len, now_ns);
    }

    /// Axis `axis` has reported the end of the playing plan: the move is over once every axis
    /// has.
    fn axis_ended(&mut self, axis: usize, now_ns: u64) {
        let Some(a) = self.run.as_mut().and_then(|r| r.active.as_mut()) else {
            return;
        };
        a.ended[axis] = true;
        if a.ended.iter().all(|&e| e) {
            self.move_completed(now_ns);
        }
    }

    fn move_completed(&mut self, now_ns: u64) {
        let Some(run) = self.run.as_mut() else {
            return;
        };
        let Some(a) = run.active.take() else {
            return;
        };
        if !a.approach {
            run.moves_done += 1;
            if run.moves_done % 2 == 0 {
                self.cycles_done_total += 1;
            }
        }
        self.counters.moves_completed += 1;
        self.each_entry(a.entry, |m| m.completed = true);
        self.next_move(now_ns);
    }

    /// Ends the run's cycling: what is recorded is kept, the run answers `reason` once its
    /// records have closed.
    fn abort(&mut self, reason: ReplyReason, why: &str) {
        let Some(run) = self.run.as_mut() else {
            return;
        };
        let active = run.active.take();
        if !matches!(run.phase, Phase::Draining { .. }) {
            run.phase = Phase::Draining { reason };
        }
        if let Some(a) = active {
            if self.moves[0][a.entry].started_t_ns.is_none() {
                self.each_entry(a.entry, |e| {
                    e.refused.get_or_insert_with(|| why.to_string());
                });
                self.records.retain(|r| r.entry != a.entry);
            }
            self.moves_changed = true;
        }
    }

    /// Handles the answer (or timeout) of one controller request.
    fn resolve(&mut self, o: Outstanding, reason: ReplyReason, reply_t_ns: u64, now_ns: u64) {
        if reason != ReplyReason::Ok {
            self.counters.controller_refusals += 1;
            tracing::warn!(
                purpose = ?o.purpose,
                request = o.request_id,
                reason = reason_name(reason),
                "controller refused a request"
            );
        }
        match o.purpose {
            Purpose::Enable => {
                let Some(run) = self.run.as_mut() else {
                    return;
                };
                if run.phase != Phase::Enabling {
                    return;
                }
                match reason {
                    ReplyReason::Ok => {
                        run.held.iter_mut().for_each(|h| *h = None);
                        run.phase = Phase::Locating {
                            since_ns: reply_t_ns,
                            deadline_ns: now_ns + REPLY_TIMEOUT_NS,
                        };
                    }
                    ReplyReason::BadState if run.enable_tries < ENABLE_TRIES => {
                        run.enable_tries += 1;
                        run.phase = Phase::EnableRetry {
                            at_ns: now_ns + ENABLE_RETRY_NS,
                        };
                    }
                    r => self.abort(r, "the controller refused Enable"),
                }
            }
            Purpose::StartPlan { plan_id } => {
                let Some(run) = self.run.as_mut() else {
                    return;
                };
                let Some(a) = run.active.as_mut().filter(|a| a.plan_id == plan_id) else {
                    return;
                };
                if run.phase != Phase::Starting {
                    return;
                }
                match reason {
                    ReplyReason::Ok => {
                        a.accepted_t_ns = reply_t_ns;
                        let duration_ns =
                            (run.plans[a.plan].len() as f64 * self.settings.dt * 1e9) as u64;
                        a.play_deadline_ns = now_ns + duration_ns + PLAY_SLACK_NS;
                        run.phase = Phase::Playing;
                        let entry = a.entry;
                        self.counters.moves_started += 1;
                        self.each_entry(entry, |e| e.started_t_ns = Some(reply_t_ns));
                        let s = &self.settings;
                        let wall_deadline_ns = now_ns + (s.record_s * 1e9) as u64 + RECORD_SLACK_NS;
                        for (i, axis) in s.machine.axes.iter().enumerate() {
                            let accel_delay = axis.sensors.accel_lag_samples();
                            let recorder = MoveRecorder::for_axis(
                                plan_id,
                                i as u8,
                                !axis.plant.is_flexible(),
                                self.moves[i][entry].target,
                                s.dt,
                                s.record_s,
                            )
                            .watch_masses(accel_delay);
                            self.records.push(OpenRecord {
                                entry,
                                axis: i,
                                recorder,
                                wall_deadline_ns,
                            });
                        }
                    }
                    ReplyReason::UnknownPlan if a.start_tries < START_TRIES => {
                        a.retry_at_ns = Some(now_ns + START_RETRY_NS);
                        run.phase = Phase::Armed;
                    }
                    r => {
                        let entry = a.entry;
                        let why = format!("StartPlan: {}", reason_name(r));
                        self.each_entry(entry, |e| e.refused = Some(why.clone()));
                        self.abort(r, "StartPlan refused");
                    }
                }
            }
            Purpose::Forward { command_id } => {
                self.reply(command_id, reason, now_ns);
            }
            Purpose::ShutdownStop { command_id } => {
                // The process exits either way; the controller's answer is only logged.
                self.reply(command_id, ReplyReason::Ok, now_ns);
            }
        }
    }

    /// Closes a move's record at `closed_ns` (CLOCK_MONOTONIC): its moves-file entry gets the
    /// metrics, and a [`ipc_types::messages::MoveDone`] is queued.
    fn finalize(&mut self, r: OpenRecord, closed_ns: u64) {
        let report = r.recorder.report();
        let name = &self.settings.machine.axes[r.axis].name;
        let e = &mut self.moves[r.axis][r.entry];
        if let Some(t) = r.recorder.start_t_ns() {
            e.started_t_ns = Some(t);
        }
        let m = &report.metrics;
        tracing::info!(
            axis = %name,
            index = e.index,
            direction = e.direction.name(),
            m_settle_0_2_s = m.m_settle_0_2,
            l_settle_0_5_s = m.l_settle_0_5,
            res_amp_m = m.res_amp,
            u_max_n = m.u_max,
            samples = report.samples,
            "move done"
        );
        let controller = &self.settings.machine.axes[r.axis].controller;
        let check = match &report.masses {
            MassEstimate::Fit(f) => Some(MassCheck::judge(
                f,
                controller.m1,
                controller.m2,
                controller.drift_warn,
            )),
            MassEstimate::Failed(err) => {
                e.masses_error = Some(err.to_string());
                None
            }
            MassEstimate::NotWatched => None,
        };
        let mut drift_bits = 0u8;
        if let Some(c) = &check {
            for d in &c.drifted {
                drift_bits |= if d == "m1" { DRIFT_M1 } else { DRIFT_M2 };
            }
            if c.verdict == MassVerdict::ModelDrift {
                tracing::warn!(
                    axis = %name,
                    index = e.index,
                    m1_kg = c.m1_kg,
                    m1_controller_kg = controller.m1,
                    m2_kg = c.m2_kg,
                    m2_controller_kg = controller.m2,
                    drift_warn = controller.drift_warn,
                    "model drift: a modal mass estimated from the move departs from the controller's"
                );
            }
        }
        let est = |v: Option<f64>| v.unwrap_or(f64::NAN);
        self.move_seq += 1;
        let metric = |v: Option<f64>| v.unwrap_or(f64::NAN);
        self.pending_moves.push_back(ipc_types::messages::MoveDone {
            seq: self.move_seq,
            t_ns: closed_ns,
            index: e.index as u64,
            cycle: e.cycle,
            start: e.start,
            target: e.target,
            m_settle_0_2_s: metric(m.m_settle_0_2),
            l_settle_0_5_s: metric(m.l_settle_0_5),
            res_amp_m: metric(m.res_amp),
            e1_max_m: metric(m.e1_max),
            u_max_n: metric(m.u_max),
            plan_id: e.plan_id,
            samples: report.samples.min(u32::MAX as usize) as u32,
            axis: r.axis as u8,
            direction: match e.direction {
                Direction::Out => 0,
                Direction::Back => 1,
                Direction::Approach => 2,
            },
            completed: u8::from(e.completed),
            m1_est_kg: est(check.as_ref().map(|c| c.m1_kg)),
            m2_est_kg: est(check.as_ref().map(|c| c.m2_kg)),
            m1_ci95_kg: est(check.as_ref().map(|c| c.m1_ci95_kg)),
            m2_ci95_kg: est(check.as_ref().map(|c| c.m2_ci95_kg)),
            model_drift: drift_bits,
            _reserved: [0; 4],
        });
        e.masses = check;
        e.metrics = Some(metrics_json(m));
        e.laser = Some(report.laser);
        e.timing = Some(report.timing);
        e.record_samples = report.samples;
        self.moves_changed = true;
    }

    // ---- sending ----

    fn request(&mut self, kind: ControlRequestKind, purpose: Purpose, now_ns: u64) {
        self.request_seq += 1;
        self.request_id += 1;
        let r = ControlRequest::new(self.request_seq, now_ns, self.request_id, kind);
        self.pending_requests.push_back(r);
        self.outstanding.push(Outstanding {
            request_id: self.request_id,
            purpose,
            deadline_ns: now_ns + REPLY_TIMEOUT_NS,
        });
    }

    fn reply(&mut self, request_id: u64, reason: ReplyReason, now_ns: u64) {
        let done = self.run.as_ref().map_or(0, |r| r.moves_done);
        self.reply_cycles(request_id, reason, done, now_ns);
    }

    fn reply_cycles(&mut self, request_id: u64, reason: ReplyReason, moves_done: u64, now_ns: u64) {
        self.reply_seq += 1;
        let cycles = (moves_done / 2).min(u32::MAX as u64) as u32;
        let r = SupervisorReply::new(self.reply_seq, now_ns, request_id, reason, cycles);
        self.pending_replies
            .push_back((r, now_ns + REPLY_DELIVERY_NS));
    }
}
