//! The I/O loop: the drives of a machine's axes and their sensors on the drives' cycle grid,
//! without the process.
//!
//! Owns the loop's logic for a machine of N axes (1 ..= [`MAX_AXES`]; one axis is the
//! single-axis runtime, one mechanism for all N): on the absolute grid `epoch + j * Ts / ratio`
//! ([`Timing`]: the drives' own cycle, `runtime.drive_rate_hz`, `ratio = drive_rate_hz /
//! controller.rate_hz`) it drains and validates the [`MachineCommand`]s (one gate for the
//! container's sequence, each used slot against its own axis's [`Limits`]; a container with
//! one bad slot is rejected whole, nothing of it applied), runs every axis's drive state
//! machine ([`DriveLogic`]: its own watchdog, quick stop, brake and enable) and applies the
//! forces; every `ratio`-th sub-tick, at the sample instants `t_k = epoch + k * Ts`, it
//! samples every axis's sensors at the same t_k and publishes one [`MachineFrame`] (one seq
//! for all axes). A late wake-up's gap is integrated here: the drives' cycles the wake-up
//! slept through run at their own instants (`next_index`, [`Timing::index_at_or_before`]),
//! with the age of the command each drive holds recorded for the next frame. It keeps the
//! loop's counters and hands latency samples and [`IoEvent`]s to lock-free queues.
//!
//! It must not touch iceoryx2, files, the clock or the OS: every time comes in as an argument
//! (a [`Tick`], an instant in ns), commands and frames go through the [`CommandSource`] and
//! [`FrameSink`] traits, and the hardware through [`DriveBackend`]. The iceoryx2 ports, the
//! sleeping on the clock, the run folder, the RT set-up and the signals are the shell's,
//! [`crate::process`]; tests drive [`IoLoop::sub_tick`] with fakes. It must not compute control
//! either (the controller does) nor judge latencies (it measures and records them).
//!
//! The loop is generic over [`DriveBackend`]: [`crate::process::run`] uses the
//! [`SimulatedBackend`] of the machine ([`simulated_machine_backend`]); real hardware plugs in
//! by implementing the trait (apply the axes' forces, sample an axis's sensors, report a
//! drive's velocity) and handing it to [`IoLoop::for_machine`] or [`IoLoop::new`].
//!
//! Times in the plant are seconds since the epoch as f64. Two clocks meet here:
//! - The sample is taken at the SCHEDULED instant t_k, not at the (later) wake-up: on hardware
//!   the sensors are latched by the sample clock at t_k, and the wake-up latency of this
//!   process only delays the publication of what was latched. So the machine is integrated to
//!   t_k, every axis sampled, and only then run on to the wake-up instant.
//! - A command acts from the instant the drive sees it: the wake-up of the sub-tick that
//!   received it (or the command's own stamp if that is later, so causality holds). The
//!   machine runs to that instant under the old forces, then under the new ones: a late
//!   command is applied late, physically. The axes are advanced jointly (a coupled stiffness
//!   follows another axis's load within every integration step).
//!
//! Real-time discipline: everything is allocated before the loop (per-axis state in fixed
//! arrays of [`MAX_AXES`] or in Vecs sized in the constructor); the loop only receives,
//! computes, publishes, and pushes fixed-size records into lock-free queues (latency samples
//! to the [`LatencyRecorder`](flexaxis_rt::process::LatencyRecorder), [`IoEvent`]s to a logger
//! thread). No lock, no formatting.

use crate::backend::{BackendError, DriveBackend, SimulatedBackend};
use crate::drive_logic::{CommandOutcome, DriveLogic, DriveLogicParams, DriveState, Transition};
use crate::faults::{FrameAction, IoFaults};
use crate::machine::Machine;
use crate::plant::Drive;
use crate::sensors::{SensorReading, Sensors};
use flexaxis_rt::process::{LatencySample, MAX_METRICS};
use flexaxis_rt::EventQueue;
use ipc_types::config::RuntimeSection;
use ipc_types::machine::{MachineParams, MAX_AXES};
use ipc_types::machine_config::MachineConfig;
use ipc_types::messages::{Limits, MachineCommand, MachineFrame, RejectKind, SensorFrame, SeqGate};
use ipc_types::summary::{
    CommandCounts, DriveSummary, IoAxisSummary, IoSummary, PlantTruth, SensorChecks,
};
use ipc_types::Config;
use std::sync::Arc;

/// Most commands taken from the subscriber in one sub-tick: bounds the loop's work if a
/// publisher floods (the service buffers only 2; the rest waits for the next sub-tick).
pub(crate) const MAX_COMMANDS_PER_TICK: usize = 8;

/// Latency metrics the process records, in [`LatencySample::values`] order.
/// `bus_rtt`: the hardware's exchange round trip at the sample instant (EtherCAT; no value on
/// the simulated backend).
pub(crate) const LATENCY_METRICS: &[&str] = &["wake", "e2e", "bus_rtt"];

/// A port failed (iceoryx2 error); counted, never fatal inside the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PortError;

/// Where the machine's drive commands come from.
pub trait CommandSource {
    /// The next pending command container, `None` when there is none. Must not block or
    /// allocate.
    fn next_command(&mut self) -> Result<Option<MachineCommand>, PortError>;
}

/// Where the machine's sensor frames go.
pub trait FrameSink {
    /// Sends one frame of every axis. Must not block or allocate.
    fn publish(&mut self, frame: &MachineFrame) -> Result<(), PortError>;
}

/// The grid of the loop: sub-tick `j` at `epoch_ns + j * sub_period_ns`; every `ratio`-th one
/// is a sample instant.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Timing {
    pub epoch_ns: u64,
    pub sub_period_ns: u64,
    pub ratio: u64,
}

impl Timing {
    /// Sub-period `round(1e9 / drive_rate_hz)` ns and `ratio = drive_rate_hz / rate_hz`
    /// (an integer: the configuration check verifies it), `rate_hz` the controller's sample
    /// rate. Exact for the default 1 kHz / 4 kHz; for rates whose period is not a whole number
    /// of ns the grid rounds to the ns.
    pub fn new(runtime: &RuntimeSection, rate_hz: f64, epoch_ns: u64) -> Self {
        let ratio = (runtime.drive_rate_hz / rate_hz).round().max(1.0);
        Self {
            epoch_ns,
            sub_period_ns: (1e9 / runtime.drive_rate_hz).round().max(1.0) as u64,
            ratio: ratio as u64,
        }
    }

    /// [`Timing::new`] of a single-axis configuration.
    pub fn from_config(cfg: &Config, epoch_ns: u64) -> Self {
        Self::new(&cfg.runtime, cfg.controller.rate_hz, epoch_ns)
    }

    /// [`Timing::new`] of a machine (one controller loop: the first axis's rate is every axis's).
    pub fn for_machine(machine: &MachineParams, runtime: &RuntimeSection, epoch_ns: u64) -> Self {
        Self::new(runtime, machine.axes[0].controller.rate_hz, epoch_ns)
    }
    /// Instant of sub-tick `j`, ns.
    #[inline]
    pub fn at(&self, j: u64) -> u64 {
        self.epoch_ns + j * self.sub_period_ns
    }

    /// Sample period Ts, ns.
    pub fn sample_period_ns(&self) -> u64 {
        self.sub_period_ns * self.ratio
    }

    /// Seconds since the epoch (the plant's time axis).
    #[inline]
    pub fn secs(&self, t_ns: u64) -> f64 {
        t_ns.saturating_sub(self.epoch_ns) as f64 * 1e-9
    }

    /// Latest sub-tick at or before `t_ns` (0 before the epoch).
    #[inline]
    pub fn index_at_or_before(&self, t_ns: u64) -> u64 {
        t_ns.saturating_sub(self.epoch_ns) / self.sub_period_ns
    }

    /// First sub-tick strictly after `now_ns` (0 if the epoch is still ahead).
    pub fn first_index_after(&self, now_ns: u64) -> u64 {
        if now_ns < self.epoch_ns {
            0
        } else {
            (now_ns - self.epoch_ns) / self.sub_period_ns + 1
        }
    }
}

/// One wake-up of the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Tick {
    /// Grid index of the deadline slept until.
    pub index: u64,
    /// Grid points that passed after it before the wake-up (skipped sub-ticks).
    pub missed: u64,
    /// When the thread ran again, ns (>= the deadline).
    pub woke_ns: u64,
}

/// What the loop tells the logger thread.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IoEventKind {
    /// An axis's drive changed state.
    Drive(Transition),
    /// A command container failed validation, whole (value: its seq; axis: the slot that
    /// failed, None for the container itself).
    CommandRejected(RejectKind),
    /// A valid command was ignored by an axis's drive (value: its seq).
    CommandIgnored,
    /// Sub-ticks skipped by a late wake-up (value: how many).
    SubTicksMissed,
    /// A frame could not be published (value: its seq).
    PublishFailed,
    /// The command subscriber failed.
    ReceiveFailed,
    /// A command numbered from the start again after a watchdog time of silence: a new
    /// command stream (value: its seq).
    CommandStreamRestarted,
    /// The hardware gave nothing new at a sample instant: no frame.
    StaleSample,
    /// The loop woke a quarter period or more after a sample instant, on hardware that
    /// samples when asked: no frame (value: how late, ns).
    LateSample,
}

/// One event, stamped with CLOCK_MONOTONIC ns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct IoEvent {
    pub t_ns: u64,
    /// The axis it concerns (index into the machine's axes); None for the whole machine.
    pub axis: Option<usize>,
    pub kind: IoEventKind,
    pub value: u64,
}

/// Counts of the loop (each drive's own are in its [`DriveLogic::counters`], the command
/// containers' in the [`SeqGate`]); frames and commands are counted as containers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct IoCounters {
    pub sub_ticks: u64,
    pub missed_sub_ticks: u64,
    pub frames_published: u64,
    /// Sample instants passed during a late wake-up without a frame (only the latest one of a
    /// late wake-up is sampled).
    pub frames_missed: u64,
    pub publish_failures: u64,
    pub commands_received: u64,
    pub receive_failures: u64,
    /// New command streams accepted after the old one was silent for a watchdog time.
    pub command_stream_restarts: u64,
    /// Sample instants at which the hardware gave nothing new (e.g. a failed bus exchange):
    /// no frame was published.
    pub stale_samples: u64,
    /// Sample instants the loop woke too late for, on hardware that samples when asked: no
    /// frame was published.
    pub late_samples: u64,
}

/// One axis as the loop needs it: its name (as the machine's), its drive's state machine and
/// the limits its command slot is validated against.
#[derive(Debug, Clone)]
pub struct AxisDrive {
    pub name: String,
    pub drive: DriveLogic,
    pub limits: Limits,
}

/// Why a loop cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IoLoopError {
    #[error("a machine of {count} axes: 1 ..= {max} (MAX_AXES)")]
    AxisCount { count: usize, max: usize },
    #[error("a machine of {axes} axes but {given} {what} were given: one per axis")]
    Mismatch {
        axes: usize,
        given: usize,
        what: &'static str,
    },
}

/// A reading before the sensors are sampled (never published).
pub(crate) const NO_READING: SensorReading = SensorReading {
    x1: 0.0,
    v1: 0.0,
    v1_valid: false,
    a2: 0.0,
    laser: None,
};

/// The loop's state: backend, every axis's drive, the command gate, frame numbering, counters,
/// queues.
pub struct IoLoop<B: DriveBackend> {
    backend: B,
    /// Axes in use, 1 ..= MAX_AXES.
    n: usize,
    names: Vec<String>,
    drives: Vec<DriveLogic>,
    /// Per axis, what its command slot is validated against.
    limits: Vec<Limits>,
    gate: SeqGate,
    timing: Timing,
    frame_seq: u64,
    applied_force: [f64; MAX_AXES],
    /// Rejected containers by the slot that failed; `rejects_container` those whose header
    /// (or an unused slot) failed.
    rejects_by_axis: [u64; MAX_AXES],
    rejects_container: u64,
    counters: IoCounters,
    latency: Option<Arc<EventQueue<LatencySample>>>,
    events: Option<Arc<EventQueue<IoEvent>>>,
    /// Fault injection (none by default) and the drives' own sensor checks (always on).
    faults: IoFaults,
    /// Per axis, largest age of the held command seen at the drive's cycles since the last
    /// frame, ns.
    held_age_max_ns: [u64; MAX_AXES],
    /// First grid index not run yet.
    next_index: u64,
}

impl<B: DriveBackend> IoLoop<B> {
    /// A loop on `timing` for the axes of `backend`, one [`AxisDrive`] each, in axis order.
    /// The queues are optional (tests may leave them out); pushing into a full queue drops and
    /// counts. Allocates here only.
    pub fn new(
        backend: B,
        axes: Vec<AxisDrive>,
        timing: Timing,
        latency: Option<Arc<EventQueue<LatencySample>>>,
        events: Option<Arc<EventQueue<IoEvent>>>,
    ) -> Result<Self, IoLoopError> {
        let n = backend.axis_count();
        if n == 0 || n > MAX_AXES {
            return Err(IoLoopError::AxisCount {
                count: n,
                max: MAX_AXES,
            });
        }
        if axes.len() != n {
            return Err(IoLoopError::Mismatch {
                axes: n,
                given: axes.len(),
                what: "axis drives",
            });
        }
        let mut names = Vec::with_capacity(n);
        let mut drives = Vec::with_capacity(n);
        let mut limits = Vec::with_capacity(n);
        for a in axes {
            names.push(a.name);
            drives.push(a.drive);
            limits.push(a.limits);
        }
        Ok(Self {
            backend,
            n,
            names,
            drives,
            limits,
            gate: SeqGate::new(),
            timing,
            frame_seq: 0,
            applied_force: [0.0; MAX_AXES],
            rejects_by_axis: [0; MAX_AXES],
            rejects_container: 0,
            counters: IoCounters::default(),
            latency,
            events,
            faults: IoFaults::none(),
            held_age_max_ns: [0; MAX_AXES],
            next_index: 0,
        })
    }

    /// A loop of one axis named `x` (the single-axis runtime's), validating its commands
    /// against `limits`.
    ///
    /// # Panics
    /// If `backend` does not drive exactly one axis.
    pub fn single(
        backend: B,
        drive: DriveLogic,
        limits: Limits,
        timing: Timing,
        latency: Option<Arc<EventQueue<LatencySample>>>,
        events: Option<Arc<EventQueue<IoEvent>>>,
    ) -> Self {
        let axes = vec![AxisDrive {
            name: "x".to_string(),
            drive,
            limits,
        }];
        Self::new(backend, axes, timing, latency, events).expect("a backend of one axis")
    }

    /// The loop of every axis of `machine` on `backend` (which must drive those axes, in that
    /// order): each axis's drive from `runtime` and its plant
    /// ([`DriveLogicParams::for_axis`]), its commands validated against `limits[i]` (e.g.
    /// [`machine_limits`]).
    pub fn for_machine(
        backend: B,
        machine: &MachineParams,
        runtime: &RuntimeSection,
        limits: &[Limits],
        timing: Timing,
        latency: Option<Arc<EventQueue<LatencySample>>>,
        events: Option<Arc<EventQueue<IoEvent>>>,
    ) -> Result<Self, IoLoopError> {
        if limits.len() != machine.axes.len() {
            return Err(IoLoopError::Mismatch {
                axes: machine.axes.len(),
                given: limits.len(),
                what: "axis limits",
            });
        }
        let axes = machine
            .axes
            .iter()
            .zip(limits)
            .map(|(a, l)| AxisDrive {
                name: a.name.clone(),
                drive: DriveLogic::new(DriveLogicParams::for_axis(runtime, &a.plant)),
                limits: *l,
            })
            .collect();
        Self::new(backend, axes, timing, latency, events)
    }

    /// Injects the faults of a scenario (fault injection only; see [`crate::faults`]).
    pub fn set_faults(&mut self, faults: IoFaults) {
        self.faults = faults;
    }

    pub fn faults(&self) -> &IoFaults {
        &self.faults
    }

    /// Every drive's own quick stop, for a shutdown (see [`DriveLogic::quick_stop`]).
    pub(crate) fn quick_stop_drives(&mut self, now_ns: u64) {
        for i in 0..self.n {
            if let Some(tr) = self.drives[i].quick_stop() {
                self.event(now_ns, Some(i), IoEventKind::Drive(tr), 0);
            }
        }
    }

    /// Extra sleep the injected I/O timing faults ask for at `now_ns`, ns (0 without them).
    pub fn injected_delay_ns(&mut self, now_ns: u64) -> u64 {
        self.faults.loop_delay_ns(now_ns)
    }

    pub fn backend(&self) -> &B {
        &self.backend
    }

    /// Number of axes.
    pub fn axis_count(&self) -> usize {
        self.n
    }

    /// The axes' names, in axis order.
    pub fn axis_names(&self) -> &[String] {
        &self.names
    }

    /// Axis `axis`'s drive (panics if out of range).
    pub fn drive(&self, axis: usize) -> &DriveLogic {
        &self.drives[axis]
    }

    pub fn drives(&self) -> &[DriveLogic] {
        &self.drives
    }

    /// Whether no axis's drive has torque on (each Disabled or latched TorqueOff).
    pub fn all_torque_off(&self) -> bool {
        self.drives.iter().all(|d| torque_off(d.state()))
    }

    pub fn gate(&self) -> &SeqGate {
        &self.gate
    }

    /// Rejected command containers whose failing slot was axis `axis`'s.
    pub fn rejects_of_axis(&self, axis: usize) -> u64 {
        self.rejects_by_axis[..self.n][axis]
    }

    /// Rejected command containers whose header (or an unused slot) failed.
    pub fn rejects_of_container(&self) -> u64 {
        self.rejects_container
    }

    pub fn counters(&self) -> &IoCounters {
        &self.counters
    }

    pub fn timing(&self) -> &Timing {
        &self.timing
    }

    /// Sequence number of the last frame published (0: none yet).
    pub fn frame_seq(&self) -> u64 {
        self.frame_seq
    }

    #[inline]
    fn event(&self, t_ns: u64, axis: Option<usize>, kind: IoEventKind, value: u64) {
        if let Some(q) = &self.events {
            q.push(IoEvent {
                t_ns,
                axis,
                kind,
                value,
            });
        }
    }

    /// The age of the command each drive holds at its cycle `t_ns`, before it takes new ones,
    /// into the maximum that axis's slot of the next frame reports. Only an enabled drive
    /// applies the command it holds: disabled, torque off or braking on its own, no loop runs
    /// through it and a held command's age is no loop latency.
    #[inline]
    fn note_held_age(&mut self, t_ns: u64) {
        for (d, age) in self.drives.iter().zip(&mut self.held_age_max_ns) {
            let cmd = d.last_cmd();
            if cmd.sensor_seq != 0 && d.state() == DriveState::Enabled {
                *age = (*age).max(t_ns.saturating_sub(cmd.sensor_t_ns));
            }
        }
    }

    /// One of the drives' own cycles at `t_ns` without new commands, every axis: watchdog,
    /// quick stop, brake, force. The machine runs to `t_ns` under the old forces, then every
    /// axis's new force acts.
    fn drive_cycle(&mut self, t_ns: u64) {
        let t = self.timing.secs(t_ns);
        let mut forces = [0.0; MAX_AXES];
        for (i, f) in forces.iter_mut().enumerate().take(self.n) {
            let v1 = self.backend.motor_velocity(i, t).unwrap_or(f64::NAN);
            let (force, transition) = self.drives[i].update(t_ns, v1);
            if let Some(tr) = transition {
                self.event(t_ns, Some(i), IoEventKind::Drive(tr), 0);
            }
            *f = force;
        }
        for i in 0..self.n {
            self.backend.drive_state(i, self.drives[i].state());
        }
        self.backend.apply_forces_at(t, &forces[..self.n]);
        for i in 0..self.n {
            self.backend
                .set_holding_brake(i, torque_off(self.drives[i].state()));
        }
        self.applied_force = forces;
    }

    /// The most recent instant any drive started acting on a command, ns.
    fn last_applied_ns(&self) -> u64 {
        self.drives
            .iter()
            .map(|d| d.last_cmd().applied_ns)
            .max()
            .unwrap_or(0)
    }

    /// The longest of the drives' watchdog times, ns.
    fn watchdog_ns(&self) -> u64 {
        self.drives
            .iter()
            .map(|d| d.params().watchdog_ns)
            .max()
            .unwrap_or(0)
    }

    /// The loop body for one wake-up: the drives' cycles the wake-up came too late for, sample
    /// and publish if a sample instant passed, drain the command containers, run the drives,
    /// apply their forces, record the latencies. Does not allocate, block or format.
    ///
    /// A late wake-up (this process stalled) is not a stall of the drives: a servo drive is a
    /// device of its own and runs every cycle on time. The cycles of the gap run here, in
    /// order, at their own instants and without the commands that waited meanwhile in this
    /// process's buffer (a master that stalls delivers none): each drive holds its force, its
    /// watchdog trips when it is due and its quick stop brakes from that instant, as a real
    /// axis would. Only the latest sample instant of the gap is published (the frames of a
    /// stalled master are lost, counted in `frames_missed`).
    pub fn sub_tick<C, F>(&mut self, tick: Tick, commands: &mut C, frames: &mut F)
    where
        C: CommandSource + ?Sized,
        F: FrameSink + ?Sized,
    {
        let timing = self.timing;
        let scheduled = timing.at(tick.index);
        // The grid points this wake-up passed: from the first not run yet (a wake-up that ran
        // late, e.g. through an injected delay, may have run some already) to the latest at or
        // before the wake-up, whatever the sleeping loop thought it had missed.
        let first = tick.index.max(self.next_index);
        let last = (tick.index + tick.missed).max(timing.index_at_or_before(tick.woke_ns));
        self.counters.sub_ticks += 1;
        let late = last.saturating_sub(first);
        if late > 0 {
            self.counters.missed_sub_ticks += late;
            self.event(tick.woke_ns, None, IoEventKind::SubTicksMissed, late);
        }

        // Frames held back by an injected delay that are due now go first, in sampling order.
        while let Some(f) = self.faults.pop_due(tick.woke_ns) {
            self.publish_frame(&f, frames);
        }

        if first <= last {
            // The latest sample instant passed, if any. Sampling at its own instant, before the
            // drive cycles after it and the commands that arrived since, keeps the machine's
            // time at t_k.
            let sample_index = last - last % timing.ratio;
            let sampled = sample_index >= first;
            if sampled {
                let first_sample = first.div_ceil(timing.ratio) * timing.ratio;
                self.counters.frames_missed += (sample_index - first_sample) / timing.ratio;
            }
            for j in first..last {
                self.note_held_age(timing.at(j));
                if sampled && j == sample_index {
                    self.sample_and_publish(j, tick.woke_ns, frames);
                }
                // Drives without torque stay so without commands: while no axis has torque the
                // machine runs on lazily, to the next instant it is needed at.
                if !self.all_torque_off() {
                    self.drive_cycle(timing.at(j));
                }
            }
            self.note_held_age(tick.woke_ns.max(timing.at(last)));
            if sampled && sample_index == last {
                self.sample_and_publish(last, tick.woke_ns, frames);
            }
            self.next_index = last + 1;
        } else {
            self.note_held_age(tick.woke_ns);
        }

        let mut now = tick.woke_ns.max(timing.at(last));
        let mut seq_before = [0u64; MAX_AXES];
        for (s, d) in seq_before.iter_mut().zip(&self.drives) {
            *s = d.last_cmd().seq;
        }
        for _ in 0..MAX_COMMANDS_PER_TICK {
            match commands.next_command() {
                Ok(Some(cmd)) => {
                    self.counters.commands_received += 1;
                    // A command stream silent for a whole watchdog time is over (the watchdogs
                    // say so): a new one, e.g. a restarted controller numbering from 1 again,
                    // may begin. Without this it could not reach the drives until its numbers
                    // caught up with the old stream's.
                    if cmd.seq <= self.gate.last_seq
                        && now.saturating_sub(self.last_applied_ns()) > self.watchdog_ns()
                    {
                        self.gate.last_seq = 0;
                        self.counters.command_stream_restarts += 1;
                        self.event(now, None, IoEventKind::CommandStreamRestarted, cmd.seq);
                    }
                    match self.gate.check_sample(&cmd, &self.limits) {
                        Ok(()) => {
                            now = now.max(cmd.t_ns);
                            for i in 0..self.n {
                                match self.drives[i].on_command(now, &cmd.axes[i]) {
                                    CommandOutcome::Accepted(Some(tr)) => {
                                        self.event(now, Some(i), IoEventKind::Drive(tr), cmd.seq)
                                    }
                                    CommandOutcome::Accepted(None) => {}
                                    CommandOutcome::Ignored => self.event(
                                        now,
                                        Some(i),
                                        IoEventKind::CommandIgnored,
                                        cmd.seq,
                                    ),
                                }
                            }
                        }
                        Err(e) => {
                            // A slot beyond the machine's axes is the container's business.
                            let axis = e.axis.filter(|&a| a < self.n);
                            match axis {
                                Some(a) => self.rejects_by_axis[a] += 1,
                                None => self.rejects_container += 1,
                            }
                            self.event(
                                now,
                                axis,
                                IoEventKind::CommandRejected(e.reject.kind()),
                                cmd.seq,
                            )
                        }
                    }
                }
                Ok(None) => break,
                Err(PortError) => {
                    self.counters.receive_failures += 1;
                    self.event(now, None, IoEventKind::ReceiveFailed, 0);
                    break;
                }
            }
        }

        self.drive_cycle(now);

        if let Some(q) = &self.latency {
            let mut values = [u64::MAX; MAX_METRICS];
            values[0] = tick.woke_ns.saturating_sub(scheduled);
            // The first drive that took a new command this sub-tick (the axes of one container
            // are applied at one instant).
            if let Some(e2e) = self
                .drives
                .iter()
                .zip(&seq_before)
                .find(|(d, &s)| d.last_cmd().seq != s)
                .and_then(|(d, _)| d.last_cmd().e2e_ns())
            {
                values[1] = e2e;
            }
            if let Some(rtt) = self.backend.take_round_trip_ns() {
                values[2] = rtt;
            }
            q.push(LatencySample {
                t_ns: scheduled,
                values,
            });
        }
    }

    /// Samples every axis at sub-tick `j` (a sample instant) and publishes the frame.
    fn sample_and_publish<F: FrameSink + ?Sized>(&mut self, j: u64, woke_ns: u64, frames: &mut F) {
        let t_k = self.timing.at(j);
        let n = self.n;
        // Hardware that samples when asked (a bus exchange without distributed clocks)
        // sampled at the wake-up, not at t_k: a sample a quarter period late would be stamped
        // with an instant it was not taken at. It is not published (counted); the next one is
        // on time again.
        if self.backend.samples_when_called()
            && woke_ns.saturating_sub(t_k) > self.timing.sample_period_ns() / 4
        {
            self.counters.late_samples += 1;
            self.event(t_k, None, IoEventKind::LateSample, woke_ns - t_k);
            return;
        }
        let mut readings = [NO_READING; MAX_AXES];
        self.backend
            .sample_all(self.timing.secs(t_k), &mut readings[..n]);
        if !self.backend.fresh() {
            // Nothing new came from the hardware: no frame (the controller sees it stale).
            self.counters.stale_samples += 1;
            self.event(t_k, None, IoEventKind::StaleSample, 0);
            return;
        }
        self.frame_seq += 1;
        let mut frame = MachineFrame::empty(self.frame_seq, t_k);
        frame.axis_count = n as u32;
        for (i, reading) in readings.iter_mut().enumerate().take(n) {
            // Injected sensor faults, then the drive's own sensor checks (NaN, rail, encoder
            // step), each axis its own.
            let sensor_faults =
                self.faults.sense(i, t_k, reading) | self.backend.hardware_faults(i);
            let truth = self.backend.truth(i);
            let drive = &self.drives[i];
            let cmd = *drive.last_cmd();
            let mut f = SensorFrame {
                seq: self.frame_seq,
                t_ns: t_k,
                x1: reading.x1,
                v1: if reading.v1_valid { reading.v1 } else { 0.0 },
                a2: reading.a2,
                laser: reading.laser.unwrap_or(0.0),
                // The force acting at t_k: this sub-tick's commands come after the sample.
                applied_force: self.applied_force[i],
                last_cmd_seq: cmd.seq,
                last_cmd_t_ns: cmd.t_ns,
                last_cmd_applied_ns: cmd.applied_ns,
                x2_true: truth.map_or(0.0, |s| s.x2),
                v2_true: truth.map_or(0.0, |s| s.v2),
                held_cmd_age_ns: std::mem::take(&mut self.held_age_max_ns[i]),
                drive_status: drive.status_bits()
                    | if sensor_faults != 0 {
                        ipc_types::messages::DriveStatus::FAULT
                    } else {
                        0
                    },
                fault: drive.fault_bits() | sensor_faults,
                ..SensorFrame::default()
            };
            f.set_flags(reading.v1_valid, reading.laser.is_some(), truth.is_some());
            frame.axes[i] = f;
        }
        match self.faults.frame_action(t_k) {
            FrameAction::Publish => self.publish_frame(&frame, frames),
            FrameAction::Drop => {}
            FrameAction::DelayUntil(due) => {
                self.faults.hold(&frame, due);
            }
            FrameAction::Twice => {
                self.publish_frame(&frame, frames);
                self.publish_frame(&frame, frames);
            }
        }
    }

    fn publish_frame<F: FrameSink + ?Sized>(&mut self, frame: &MachineFrame, frames: &mut F) {
        let t_k = frame.t_ns;
        match frames.publish(frame) {
            Ok(()) => self.counters.frames_published += 1,
            Err(PortError) => {
                self.counters.publish_failures += 1;
                self.event(t_k, None, IoEventKind::PublishFailed, frame.seq);
            }
        }
    }

    /// Axis `i`'s drive, as the summary's `drive` object.
    fn drive_summary(&self, i: usize) -> DriveSummary {
        let drive = &self.drives[i];
        let d = drive.counters();
        DriveSummary {
            state: drive.state().name().to_string(),
            torque_off: torque_off(drive.state()),
            status_bits: drive.status_bits(),
            fault_bits: drive.fault_bits(),
            enables: d.enables,
            quick_stops: d.quick_stops,
            watchdog_trips: d.watchdog_trips,
            latch_clears: d.latch_clears,
            saturations: d.saturations,
            last_cmd_seq: drive.last_cmd().seq,
            applied_force: self.applied_force[i],
            ignored: d.ignored,
            rejected_slots: self.rejects_by_axis[i],
        }
    }

    fn plant_summary(&self, i: usize) -> Option<PlantTruth> {
        self.backend.truth(i).map(|s| PlantTruth {
            x1: s.x1,
            v1: s.v1,
            x2: s.x2,
            v2: s.v2,
        })
    }

    /// Every counter and the final state, for `io_summary.json` ([`IoSummary`]: the top level
    /// is the first axis's, `axes` every axis's), with the stop signals the process ignored
    /// (the shell's count, see `flexaxis_rt::process::ignored_stop_signals`).
    pub fn summary(&self, ignored_stop_signals: u64) -> IoSummary {
        let c = &self.counters;
        let rejected_by_kind = self
            .gate
            .rejects
            .iter()
            .filter(|(_, n)| *n > 0)
            .map(|(k, n)| (k.name().to_string(), n))
            .collect();
        let rejected_by_axis = (0..self.n)
            .filter(|&i| self.rejects_by_axis[i] > 0)
            .map(|i| (self.names[i].clone(), self.rejects_by_axis[i]))
            .collect();
        let axes = (0..self.n)
            .map(|i| {
                let checks = self.faults.checks(i);
                let axis = IoAxisSummary {
                    drive: self.drive_summary(i),
                    final_plant: self.plant_summary(i),
                    sensor_checks: SensorChecks {
                        accel_flagged: checks.accel_flagged,
                        encoder_flagged: checks.encoder_flagged,
                    },
                };
                (self.names[i].clone(), axis)
            })
            .collect();
        IoSummary {
            sub_ticks: c.sub_ticks,
            missed_sub_ticks: c.missed_sub_ticks,
            frames_published: c.frames_published,
            frames_missed: c.frames_missed,
            publish_failures: c.publish_failures,
            stale_samples: c.stale_samples,
            late_samples: c.late_samples,
            commands: CommandCounts {
                received: c.commands_received,
                accepted: self.gate.accepted,
                rejected: self.gate.rejects.total(),
                rejected_by_kind,
                rejected_by_axis,
                rejected_container: self.rejects_container,
                seq_gaps: self.gate.gaps,
                ignored: self.drives[0].counters().ignored,
                receive_failures: c.receive_failures,
                stream_restarts: c.command_stream_restarts,
            },
            drive: self.drive_summary(0),
            final_plant: self.plant_summary(0),
            axes,
            faults: self.faults.summary(),
            events_dropped: self.events.as_ref().map_or(0, |q| q.dropped()),
            ignored_stop_signals,
            latency_dropped: self.latency.as_ref().map_or(0, |q| q.dropped()),
            bus: self.backend.bus_counts(),
        }
    }
}

/// No torque: Disabled, or the latched TorqueOff of a watchdog trip (holding brake engaged).
#[inline]
fn torque_off(state: DriveState) -> bool {
    matches!(state, DriveState::Disabled | DriveState::TorqueOff)
}

/// Every axis's command limits ([`Limits::from_axis`]), in axis order.
pub fn machine_limits(machine: &MachineParams) -> Vec<Limits> {
    machine
        .axes
        .iter()
        .map(|a| Limits::from_axis(&a.plant))
        .collect()
}

/// The simulated machine of `machine`: every axis at rest at its `path.start`, its sensors
/// with the laser window centred on its `path.target`, its drive of its force limit, starting
/// at `t0` (s).
pub fn simulated_machine_backend(
    machine: &MachineParams,
    t0: f64,
) -> Result<SimulatedBackend, BackendError> {
    let plants: Vec<_> = machine.axes.iter().map(|a| a.plant).collect();
    let m = Machine::at_rest(&plants, &machine.path.start)?;
    let sensors = machine
        .axes
        .iter()
        .zip(&machine.path.target)
        .map(|(a, &target)| Sensors::new(a.sensors, target))
        .collect();
    let drives = machine
        .axes
        .iter()
        .map(|a| Drive::new(a.plant.force_limit()))
        .collect();
    SimulatedBackend::new(m, sensors, drives, t0)
}

/// The default backend of a single-axis configuration: [`simulated_machine_backend`] of its
/// one-axis machine (`MachineConfig::from_single`): the plant of `cfg` at rest at
/// `move.start`, its sensors with the laser window centred on `move.target`, the drive of
/// `plant.force_limit`, starting at `t0` (s).
pub fn simulated_backend(cfg: &Config, t0: f64) -> SimulatedBackend {
    simulated_machine_backend(&MachineConfig::from_single(cfg).machine, t0)
        .expect("a single-axis configuration is a machine of one axis")
}
