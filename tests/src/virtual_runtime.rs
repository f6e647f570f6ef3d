//! A virtual runtime: the three processes' own logic on one simulated clock, deterministic and
//! free of the host's scheduler, for the tests that check what the runtime does when timing goes
//! wrong (`fault_reactions.rs`, `stall_physics.rs`).
//!
//! Every process runs the machine of a run description ([`VirtualRuntime::for_run`]); a
//! single-axis configuration is its machine of one axis ([`VirtualRuntime::new`]).
//!
//! [`VirtualRuntime`] composes the same pure logic the three processes run:
//! - the I/O process: `IoLoop` on the configuration's `SimulatedBackend` (wrapped to record the
//!   plant at every drive cycle) and `DriveLogic`, woken on its sub-tick grid as
//!   `flexaxis_io::process::run` does (`Periodic` semantics: a late wake-up skips the deadlines
//!   it passed, and the drive runs them by itself), with the injected I/O sleep of
//!   `IoLoop::injected_delay_ns` between the wake-up and the sub-tick, and the scenario's
//!   `IoFaults` (sensor and frame faults);
//! - the controller process: `MachineController` with the given budgets, woken at
//!   `epoch + k Ts + phase` as `flexaxis_controller::process` does: receive everything, sleep the
//!   injected controller latency/jitter (`DelaySchedule`), then compute and send;
//! - the trajectory process as a stub: it sends Enable, streams the plan (`work_cycle::plan_path`
//!   of the configured path, every axis's chunks) and sends StartPlan, then only waits, as the
//!   real one does while the controller plays the plan;
//! - the launcher's process faults: kill (the process runs no more), freeze (no step in
//!   `[onset, onset + duration)`, then it resumes late with whatever its channels hold; a host
//!   stall of one process is the same thing) and restart (kill, then a fresh instance with fresh
//!   subscribers after [`RESTART_GAP_NS`]; a new I/O process simulates a new plant at rest at
//!   `move.start`, as the real one does);
//! - the iceoryx2 channels as FIFOs of the services' subscriber buffers
//!   (`ipc_types::services`): sensor frames and drive commands keep the newest 2 (safe
//!   overflow drops the oldest), history 0 (a new subscriber sees only what comes after it).
//!
//! Every step of every process runs at an exact simulated instant, in time order; computing takes
//! no time. What it does not model: the scheduler (so no `cpu_hog`, no compute time), iceoryx2
//! itself, process boundaries (start-up, READY, node clean-up), the launcher's recorder.

use flexaxis_controller::axis::{AxisController, CycleTiming};
use flexaxis_controller::budget::BudgetLimits;
use flexaxis_controller::machine::MachineController;
use flexaxis_io::drive_logic::{DriveState, Transition};
use flexaxis_io::faults::IoFaults;
use flexaxis_io::io_loop::{
    simulated_machine_backend, CommandSource, FrameSink, IoEvent, IoEventKind, IoLoop, PortError,
    Tick, Timing,
};
use flexaxis_io::sensors::SensorReading;
use flexaxis_io::{DriveBackend, PlantState, SimulatedBackend};
use flexaxis_rt::EventQueue;
use flexaxis_trajectory::work_cycle::{path_chunk, plan_path};
use ipc_types::faults::{DelaySchedule, FaultKind, Scenario, StartClock};
use ipc_types::machine_config::MachineConfig;
use ipc_types::messages::{
    AxisState, ControlReply, ControlRequest, ControlRequestKind, EventKind, LawCode,
    MachineCommand, MachineFrame, PlanChunk, Telemetry,
};
use ipc_types::run::RunDescription;
use ipc_types::services::{self, ServiceSpec};
use ipc_types::{Config, LawKind};
use std::collections::VecDeque;
use std::sync::Arc;

/// The runtime's epoch (CLOCK_MONOTONIC ns of sample 0).
pub const EPOCH_NS: u64 = 1_000_000_000;
pub const MS: u64 = 1_000_000;
/// When the stub trajectory process sends Enable, the plan, and StartPlan (after the epoch).
pub const ENABLE_AT_NS: u64 = 5 * MS;
pub const STREAM_AT_NS: u64 = 10 * MS;
pub const START_AT_NS: u64 = 200 * MS;
pub const PLAN_ID: u32 = 1;
/// Time a restarted process is away: kill, reap, spawn, set-up until READY (the real launcher
/// takes tens to hundreds of ms); anything beyond the watchdog gives the same reaction.
pub const RESTART_GAP_NS: u64 = 100 * MS;

/// The chunks of the run's path as plan [`PLAN_ID`], every axis's in axis order.
pub fn plan_chunks(run: &RunDescription) -> Vec<PlanChunk> {
    let dt = run.machine.axes[0].controller.period();
    let plan = plan_path(&run.machine, dt).expect("the configured path plans");
    let per_axis = plan.len().div_ceil(ipc_types::messages::PLAN_CHUNK_LEN);
    let mut seq = 0;
    let mut out = Vec::new();
    for axis in 0..run.axis_count() {
        for k in 0..per_axis {
            seq += 1;
            out.push(path_chunk(
                &plan,
                axis,
                PLAN_ID,
                k,
                seq,
                EPOCH_NS + STREAM_AT_NS,
            ));
        }
    }
    out
}

/// The one-axis run description of `cfg` with `budget`.
pub fn single_run(cfg: &Config, budget: BudgetLimits) -> RunDescription {
    RunDescription::new(&MachineConfig::from_single(cfg), &[budget])
        .expect("a valid single-axis configuration")
}

/// Controller period, ns.
pub fn period_ns(cfg: &Config) -> u64 {
    (1e9 / cfg.controller.rate_hz).round() as u64
}

/// Controller wake-up phase after the sample instant, ns.
pub fn phase_ns(cfg: &Config) -> u64 {
    (cfg.runtime.controller_phase_us * 1e3) as u64
}

/// The first move's start: the controller cycle that receives StartPlan.
pub fn move_start_ns(cfg: &Config) -> u64 {
    run_move_start_ns(&single_run(
        cfg,
        BudgetLimits::from_margins(None, None, 1.0),
    ))
}

fn run_period_ns(run: &RunDescription) -> u64 {
    (1e9 / run.rate_hz()).round() as u64
}

fn run_phase_ns(run: &RunDescription) -> u64 {
    (run.runtime.controller_phase_us * 1e3) as u64
}

/// [`move_start_ns`] of a run description.
pub fn run_move_start_ns(run: &RunDescription) -> u64 {
    let (period, phase) = (run_period_ns(run), run_phase_ns(run));
    EPOCH_NS + phase + (START_AT_NS - phase).div_ceil(period) * period
}

// ---- channels and clocks ----

/// One subscriber's buffer of an iceoryx2 service: with safe overflow a full buffer loses its
/// oldest sample; without, the send fails.
pub struct Channel<T> {
    buf: VecDeque<T>,
    capacity: usize,
    safe_overflow: bool,
    lost: u64,
}

impl<T> Channel<T> {
    pub fn new(spec: ServiceSpec) -> Self {
        Self {
            buf: VecDeque::with_capacity(spec.subscriber_max_buffer_size),
            capacity: spec.subscriber_max_buffer_size,
            safe_overflow: spec.safe_overflow,
            lost: 0,
        }
    }

    pub fn send(&mut self, x: T) -> bool {
        if self.buf.len() == self.capacity {
            if !self.safe_overflow {
                return false;
            }
            self.buf.pop_front();
            self.lost += 1;
        }
        self.buf.push_back(x);
        true
    }

    pub fn receive(&mut self) -> Option<T> {
        self.buf.pop_front()
    }
}

impl CommandSource for Channel<MachineCommand> {
    fn next_command(&mut self) -> Result<Option<MachineCommand>, PortError> {
        Ok(self.receive())
    }
}

impl FrameSink for Channel<MachineFrame> {
    fn publish(&mut self, frame: &MachineFrame) -> Result<(), PortError> {
        self.send(*frame);
        Ok(())
    }
}

#[derive(Debug, Clone, Copy)]
pub struct Wake {
    pub scheduled_ns: u64,
    pub woke_ns: u64,
    pub missed: u64,
}

/// `flexaxis_rt::Periodic` on the simulated clock: `wait(now)` is a wait that returns at `now`
/// (or at the deadline, if later).
struct Grid {
    next_ns: u64,
    period_ns: u64,
}

impl Grid {
    fn wait(&mut self, now_ns: u64) -> Wake {
        let scheduled_ns = self.next_ns;
        let woke_ns = now_ns.max(scheduled_ns);
        let missed = (woke_ns - scheduled_ns) / self.period_ns;
        self.next_ns = scheduled_ns + (missed + 1) * self.period_ns;
        Wake {
            scheduled_ns,
            woke_ns,
            missed,
        }
    }
}

// ---- the processes ----

/// The simulated backend, recording the true plant at every instant the drive acts on it (every
/// drive cycle, those of a stall included) and at every sample.
#[derive(Debug, Clone)]
pub struct RecordingBackend {
    inner: SimulatedBackend,
    /// (s since the epoch, the first axis's state), in time order.
    pub states: Vec<(f64, PlantState)>,
    /// With several axes: (s since the epoch, every axis's state), in time order.
    pub machine_states: Vec<(f64, Vec<PlantState>)>,
}

impl RecordingBackend {
    fn note(&mut self) {
        if let Some(s) = self.inner.truth(0) {
            let t = self.inner.time();
            if self.states.last().is_none_or(|(last, _)| t > *last) {
                self.states.push((t, s));
                let n = self.inner.axis_count();
                if n > 1 {
                    let all = (0..n).filter_map(|i| self.inner.truth(i)).collect();
                    self.machine_states.push((t, all));
                }
            }
        }
    }
}

impl DriveBackend for RecordingBackend {
    fn axis_count(&self) -> usize {
        self.inner.axis_count()
    }
    fn apply_forces(&mut self, forces: &[f64]) {
        self.inner.apply_forces(forces);
    }
    fn sample(&mut self, axis: usize, t: f64) -> SensorReading {
        let r = self.inner.sample(axis, t);
        self.note();
        r
    }
    fn truth(&self, axis: usize) -> Option<PlantState> {
        self.inner.truth(axis)
    }
    fn advance_to(&mut self, t: f64) {
        self.inner.advance_to(t);
    }
    fn apply_forces_at(&mut self, t: f64, forces: &[f64]) {
        self.inner.advance_to(t);
        self.note();
        self.inner.apply_forces(forces);
    }
    fn motor_velocity(&mut self, axis: usize, t: f64) -> Option<f64> {
        self.inner.motor_velocity(axis, t)
    }
    fn set_holding_brake(&mut self, axis: usize, engaged: bool) {
        self.inner.set_holding_brake(axis, engaged);
    }
}

struct IoProc {
    io: IoLoop<RecordingBackend>,
    events: Arc<EventQueue<IoEvent>>,
    grid: Grid,
    /// A sub-tick woken, waiting out its injected delay.
    pending: Option<Tick>,
    /// When the last step ended.
    free_ns: u64,
    /// Its own subscriber of the drive commands.
    commands: Channel<MachineCommand>,
}

impl IoProc {
    /// A fresh I/O process started at `now_ns`, as `flexaxis_io::process::run` starts.
    fn start(run: &RunDescription, scenario: &Scenario, clock: &StartClock, now_ns: u64) -> Self {
        let timing = Timing::for_machine(&run.machine, &run.runtime, EPOCH_NS);
        let first = if now_ns <= EPOCH_NS {
            0
        } else {
            timing.first_index_after(now_ns)
        };
        let backend = RecordingBackend {
            inner: simulated_machine_backend(&run.machine, timing.secs(timing.at(first)))
                .expect("a valid machine"),
            states: Vec::new(),
            machine_states: Vec::new(),
        };
        let events = Arc::new(EventQueue::new(1 << 16));
        let mut io = IoLoop::for_machine(
            backend,
            &run.machine,
            &run.runtime,
            &run.limits(),
            timing,
            None,
            Some(events.clone()),
        )
        .expect("a loop of every axis");
        let names: Vec<&str> = run.names().collect();
        io.set_faults(
            IoFaults::new(scenario, clock.clone(), run.seed(), &names)
                .expect("the scenario's axes exist"),
        );
        Self {
            io,
            events,
            grid: Grid {
                next_ns: timing.at(first),
                period_ns: timing.sub_period_ns,
            },
            pending: None,
            free_ns: now_ns,
            commands: Channel::new(services::DRIVE_COMMAND),
        }
    }

    fn next_ns(&self) -> u64 {
        match self.pending {
            Some(t) => t.woke_ns,
            None => self.free_ns.max(self.grid.next_ns),
        }
    }
}

struct CtrlProc {
    machine: MachineController,
    grid: Grid,
    delay: DelaySchedule,
    clock: StartClock,
    /// A cycle that has received its inputs and waits out its injected delay until `.1`.
    pending: Option<(Wake, u64)>,
    previous_woke_ns: u64,
    free_ns: u64,
    frames: Channel<MachineFrame>,
    plan: Channel<PlanChunk>,
    requests: Channel<ControlRequest>,
}

impl CtrlProc {
    /// A fresh controller process started at `now_ns`, as `flexaxis_controller::process` starts.
    fn start(run: &RunDescription, scenario: &Scenario, clock: &StartClock, now_ns: u64) -> Self {
        let (period, phase) = (run_period_ns(run), run_phase_ns(run));
        let k = if now_ns < EPOCH_NS {
            0
        } else {
            (now_ns - EPOCH_NS) / period + 1
        };
        Self {
            machine: MachineController::from_run(run),
            grid: Grid {
                next_ns: EPOCH_NS + k * period + phase,
                period_ns: period,
            },
            delay: DelaySchedule::new(
                scenario,
                FaultKind::ControllerLatency,
                FaultKind::ControllerJitter,
                run.seed() ^ 0xc0,
            ),
            clock: clock.clone(),
            pending: None,
            previous_woke_ns: 0,
            free_ns: now_ns,
            frames: Channel::new(services::SENSOR),
            plan: Channel::new(services::PLAN),
            requests: Channel::new(services::CONTROL_REQUEST),
        }
    }

    fn next_ns(&self) -> u64 {
        match self.pending {
            Some((_, now)) => now,
            None => self.free_ns.max(self.grid.next_ns),
        }
    }
}

/// A process of the runtime.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    Io,
    Controller,
    Trajectory,
}

#[derive(Debug, Clone, Copy)]
enum Action {
    Kill(Role),
    Freeze(Role, u64),
    Spawn(Role),
}

enum Delivery {
    Request(ControlRequestKind),
    Plan,
}

/// What the drive did, at the instant it did it (its own cycle's, even inside a stall of the
/// I/O process).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DriveMark {
    Enabled,
    WatchdogTripped,
    LatchCleared,
    State(DriveState),
}

/// A controller event.
#[derive(Debug, Clone, Copy)]
pub struct Event {
    pub t_ns: u64,
    pub kind: EventKind,
    pub value: f64,
    /// The axis it happened on.
    pub axis: u8,
}

/// One controller cycle as recorded (the first axis's; every axis's records are in
/// [`Record::telemetry`]).
#[derive(Debug, Clone, Copy)]
pub struct Cycle {
    /// When it computed, ns.
    pub t_ns: u64,
    pub state: AxisState,
    pub law: LawKind,
    /// The load as the run's trace shows it: the truth of the frame the cycle acted on, m (None
    /// for a stale cycle, and once the I/O process, which owns the plant, died).
    pub x2: Option<f64>,
    pub x2_ref: f64,
    /// (enable, law) of the command sent, if any.
    pub command: Option<(bool, LawCode)>,
    /// Which controller instance ran it (0: the first; restarts count up).
    pub instance: u32,
    /// Its whole telemetry record.
    pub telemetry: Telemetry,
}

/// Everything the run did.
#[derive(Default)]
pub struct Record {
    pub events: Vec<Event>,
    pub replies: Vec<ControlReply>,
    pub drive: Vec<(u64, DriveMark)>,
    pub cycles: Vec<Cycle>,
    /// Every axis's telemetry record of every cycle, in publication order.
    pub telemetry: Vec<Telemetry>,
    /// What the drives did, per axis: (instant, axis, mark).
    pub drives: Vec<(u64, usize, DriveMark)>,
}

/// The three processes, their channels and the launcher's process faults on one simulated clock.
pub struct VirtualRuntime {
    run: RunDescription,
    chunks: Vec<PlanChunk>,
    scenario: Scenario,
    clock: StartClock,
    io: Option<IoProc>,
    ctrl: Option<CtrlProc>,
    ctrl_instance: u32,
    trajectory_alive: bool,
    /// When each process may run again (SIGSTOP until SIGCONT).
    frozen_until: [u64; 3],
    deliveries: VecDeque<(u64, Delivery)>,
    request_seq: u64,
    actions: VecDeque<(u64, Action)>,
    /// What the run did.
    pub rec: Record,
    /// The plant of every I/O process that has ended (a restart begins a new one).
    pub past_plants: Vec<Vec<(f64, PlantState)>>,
}

impl VirtualRuntime {
    /// The runtime of `cfg` with the jitter budget `budget` and `scenario`'s faults (the move
    /// starts at [`move_start_ns`], the faults' t0).
    pub fn new(cfg: &Config, budget: BudgetLimits, scenario: Scenario) -> Self {
        Self::for_run(&single_run(cfg, budget), scenario)
    }

    /// The runtime of the machine of `run` (every axis's budget in it) with `scenario`'s faults.
    pub fn for_run(run: &RunDescription, scenario: Scenario) -> Self {
        let t0 = run_move_start_ns(run);
        let clock = StartClock::fixed(t0);
        let mut actions = Vec::new();
        for f in &scenario.faults {
            let at = t0 + f.start_ns();
            match f.kind {
                FaultKind::KillIo => actions.push((at, Action::Kill(Role::Io))),
                FaultKind::KillController => actions.push((at, Action::Kill(Role::Controller))),
                FaultKind::KillTrajectory => actions.push((at, Action::Kill(Role::Trajectory))),
                FaultKind::FreezeIo => {
                    actions.push((at, Action::Freeze(Role::Io, t0 + f.end_ns())))
                }
                FaultKind::FreezeController => {
                    actions.push((at, Action::Freeze(Role::Controller, t0 + f.end_ns())))
                }
                FaultKind::FreezeTrajectory => {
                    actions.push((at, Action::Freeze(Role::Trajectory, t0 + f.end_ns())))
                }
                FaultKind::RestartIo
                | FaultKind::RestartController
                | FaultKind::RestartTrajectory => {
                    let role = match f.kind {
                        FaultKind::RestartIo => Role::Io,
                        FaultKind::RestartController => Role::Controller,
                        _ => Role::Trajectory,
                    };
                    actions.push((at, Action::Kill(role)));
                    actions.push((at + RESTART_GAP_NS, Action::Spawn(role)));
                }
                _ => {}
            }
        }
        actions.sort_by_key(|a| a.0);
        let chunks = plan_chunks(run);
        assert!(
            chunks.len() <= services::PLAN.subscriber_max_buffer_size,
            "the whole plan fits the plan service's buffer"
        );
        let deliveries = VecDeque::from(vec![
            (
                EPOCH_NS + ENABLE_AT_NS,
                Delivery::Request(ControlRequestKind::Enable),
            ),
            (EPOCH_NS + STREAM_AT_NS, Delivery::Plan),
            (
                EPOCH_NS + START_AT_NS,
                Delivery::Request(ControlRequestKind::StartPlan { plan_id: PLAN_ID }),
            ),
        ]);
        Self {
            run: run.clone(),
            chunks,
            io: Some(IoProc::start(run, &scenario, &clock, EPOCH_NS)),
            ctrl: Some(CtrlProc::start(run, &scenario, &clock, EPOCH_NS)),
            scenario,
            clock,
            ctrl_instance: 0,
            trajectory_alive: true,
            frozen_until: [0; 3],
            deliveries,
            request_seq: 0,
            actions: actions.into(),
            rec: Record::default(),
            past_plants: Vec::new(),
        }
    }

    /// A host stall of `role`: it runs no step in `[from_ns, until_ns)` and resumes late, as a
    /// frozen process does. Call before [`VirtualRuntime::run_until`] passes `from_ns`.
    pub fn stall(&mut self, role: Role, from_ns: u64, until_ns: u64) {
        let mut v: Vec<(u64, Action)> = self.actions.drain(..).collect();
        v.push((from_ns, Action::Freeze(role, until_ns)));
        v.sort_by_key(|a| a.0);
        self.actions = v.into();
    }

    /// The I/O process's loop, while it lives.
    pub fn io(&self) -> Option<&IoLoop<RecordingBackend>> {
        self.io.as_ref().map(|p| &p.io)
    }

    /// The controller's first axis, while it lives.
    pub fn axis(&self) -> Option<&AxisController> {
        self.ctrl.as_ref().map(|c| c.machine.axis(0))
    }

    /// The controller's loop of every axis, while it lives.
    pub fn machine(&self) -> Option<&MachineController> {
        self.ctrl.as_ref().map(|c| &c.machine)
    }

    /// Sensor frames the controller's subscriber buffer overwrote (safe overflow).
    pub fn frames_lost(&self) -> u64 {
        self.ctrl.as_ref().map_or(0, |c| c.frames.lost)
    }

    /// Drive commands the I/O process's subscriber buffer overwrote.
    pub fn commands_lost(&self) -> u64 {
        self.io.as_ref().map_or(0, |p| p.commands.lost)
    }

    /// The true plant of the live I/O process at every drive cycle and sample so far.
    pub fn plant_states(&self) -> &[(f64, PlantState)] {
        self.io
            .as_ref()
            .map_or(&[], |p| p.io.backend().states.as_slice())
    }

    fn thawed(&self, role: Role, t_ns: u64) -> u64 {
        t_ns.max(self.frozen_until[role as usize])
    }

    /// Runs every step due up to `end_ns`, in time order (on a tie: launcher, trajectory, I/O,
    /// controller).
    pub fn run_until(&mut self, end_ns: u64) {
        loop {
            let candidates = [
                self.actions.front().map(|a| a.0),
                self.deliveries
                    .front()
                    .filter(|_| self.trajectory_alive)
                    .map(|d| self.thawed(Role::Trajectory, d.0)),
                self.io.as_ref().map(|p| self.thawed(Role::Io, p.next_ns())),
                self.ctrl
                    .as_ref()
                    .map(|p| self.thawed(Role::Controller, p.next_ns())),
            ];
            let Some((which, t)) = candidates
                .iter()
                .enumerate()
                .filter_map(|(i, t)| t.map(|t| (i, t)))
                .min_by_key(|&(i, t)| (t, i))
            else {
                return;
            };
            if t > end_ns {
                return;
            }
            match which {
                0 => self.launcher_step(),
                1 => self.trajectory_step(t),
                2 => self.io_step(t),
                _ => self.controller_step(t),
            }
        }
    }

    fn end_io(&mut self) {
        if let Some(p) = self.io.take() {
            self.past_plants.push(p.io.backend().states.clone());
        }
    }

    fn launcher_step(&mut self) {
        let (t, action) = self.actions.pop_front().expect("an action is due");
        match action {
            Action::Kill(Role::Io) => self.end_io(),
            Action::Kill(Role::Controller) => self.ctrl = None,
            Action::Kill(Role::Trajectory) => self.trajectory_alive = false,
            Action::Freeze(role, until) => self.frozen_until[role as usize] = until,
            Action::Spawn(Role::Io) => {
                self.io = Some(IoProc::start(&self.run, &self.scenario, &self.clock, t))
            }
            Action::Spawn(Role::Controller) => {
                self.ctrl_instance += 1;
                self.ctrl = Some(CtrlProc::start(&self.run, &self.scenario, &self.clock, t));
            }
            // A new trajectory process waits for a supervisor command no one sends again.
            Action::Spawn(Role::Trajectory) => {}
        }
    }

    fn trajectory_step(&mut self, t_ns: u64) {
        let (_, d) = self.deliveries.pop_front().expect("a delivery is due");
        let Some(ctrl) = self.ctrl.as_mut() else {
            return;
        };
        match d {
            Delivery::Request(kind) => {
                self.request_seq += 1;
                let r = ControlRequest::new(self.request_seq, t_ns, self.request_seq, kind);
                assert!(ctrl.requests.send(r), "request buffer full");
            }
            Delivery::Plan => {
                for c in &self.chunks {
                    assert!(ctrl.plan.send(*c), "plan buffer full");
                }
            }
        }
    }

    fn io_step(&mut self, t_ns: u64) {
        let Some(p) = self.io.as_mut() else { return };
        let tick = match p.pending.take() {
            Some(tick) => Tick {
                // Frozen during its injected sleep: it runs when it runs.
                woke_ns: tick.woke_ns.max(t_ns),
                ..tick
            },
            None => {
                let w = p.grid.wait(t_ns);
                // As `flexaxis_io::process::run`: the injected delay is slept after the wake-up.
                let extra = p.io.injected_delay_ns(w.woke_ns);
                let timing = *p.io.timing();
                let tick = Tick {
                    index: (w.scheduled_ns - timing.epoch_ns) / timing.sub_period_ns,
                    missed: w.missed,
                    woke_ns: w.woke_ns + extra,
                };
                if extra > 0 {
                    p.pending = Some(tick);
                    return;
                }
                tick
            }
        };
        let before: Vec<DriveState> = p.io.drives().iter().map(|d| d.state()).collect();
        let mut no_subscriber = Channel::new(services::SENSOR);
        let frames = match self.ctrl.as_mut() {
            Some(c) => &mut c.frames,
            None => &mut no_subscriber,
        };
        p.io.sub_tick(tick, &mut p.commands, frames);
        p.free_ns = tick.woke_ns;
        let rec = &mut self.rec;
        p.events.drain(|e| {
            let mark = match e.kind {
                IoEventKind::Drive(Transition::Enabled) => Some(DriveMark::Enabled),
                IoEventKind::Drive(Transition::WatchdogTripped) => Some(DriveMark::WatchdogTripped),
                IoEventKind::Drive(Transition::LatchCleared) => Some(DriveMark::LatchCleared),
                _ => None,
            };
            if let Some(m) = mark {
                let axis = e.axis.unwrap_or(0);
                if axis == 0 {
                    rec.drive.push((e.t_ns, m));
                }
                rec.drives.push((e.t_ns, axis, m));
            }
        });
        for (i, (d, b)) in p.io.drives().iter().zip(before).enumerate() {
            if d.state() != b {
                if i == 0 {
                    self.rec
                        .drive
                        .push((tick.woke_ns, DriveMark::State(d.state())));
                }
                self.rec
                    .drives
                    .push((tick.woke_ns, i, DriveMark::State(d.state())));
            }
        }
    }

    fn controller_step(&mut self, t_ns: u64) {
        let Some(c) = self.ctrl.as_mut() else { return };
        let (wake, now_ns) = match c.pending.take() {
            Some((wake, now)) => (wake, now.max(t_ns)),
            None => {
                // As `flexaxis_controller::process::cycle`: receive, then the injected delay.
                let wake = c.grid.wait(t_ns);
                c.machine.begin_cycle(wake.woke_ns);
                while let Some(f) = c.frames.receive() {
                    c.machine.on_frame(&f);
                }
                while let Some(chunk) = c.plan.receive() {
                    c.machine.on_chunk(&chunk);
                }
                while let Some(r) = c.requests.receive() {
                    c.machine.on_request(&r);
                }
                let extra = c.delay.extra_ns(c.clock.since_start(wake.woke_ns));
                if extra > 0 {
                    c.pending = Some((wake, wake.woke_ns + extra));
                    return;
                }
                (wake, wake.woke_ns)
            }
        };
        let (period, phase) = (run_period_ns(&self.run), run_phase_ns(&self.run));
        let deadline = wake.scheduled_ns + wake.missed * period;
        let timing = CycleTiming {
            sample_ns: EPOCH_NS + (deadline - EPOCH_NS - phase) / period * period,
            scheduled_ns: wake.scheduled_ns,
            woke_ns: wake.woke_ns,
            missed: wake.missed.min(u32::MAX as u64) as u32,
            previous_woke_ns: c.previous_woke_ns,
            now_ns,
        };
        c.previous_woke_ns = wake.woke_ns;
        c.free_ns = now_ns;
        let out = c.machine.cycle(&timing);
        let command = out.command.map(|cmd| {
            (
                cmd.axes[0].enabled(),
                cmd.axes[0].law().expect("a valid law code"),
            )
        });
        if let (Some(cmd), Some(io)) = (out.command, self.io.as_mut()) {
            io.commands.send(*cmd);
        }
        self.rec.events.extend(out.events.iter().map(|e| Event {
            t_ns: e.t_ns,
            kind: e.kind().expect("a valid event kind"),
            value: e.value,
            axis: e.axis,
        }));
        self.rec.replies.extend_from_slice(out.replies);
        self.rec.telemetry.extend_from_slice(out.telemetry);
        let telemetry = out.telemetry[0];
        // Only a cycle that acted on a fresh frame has measurement and reference of one instant.
        let x2 = self
            .io
            .as_ref()
            .filter(|_| telemetry.truth_valid == 1 && telemetry.fresh == 1)
            .map(|_| telemetry.x2_true);
        let first = c.machine.axis(0);
        self.rec.cycles.push(Cycle {
            t_ns: now_ns,
            state: first.state(),
            law: first.law(),
            x2,
            x2_ref: telemetry.x2_ref,
            command,
            instance: self.ctrl_instance,
            telemetry,
        });
    }
}
