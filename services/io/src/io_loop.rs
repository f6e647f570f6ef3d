//! The I/O loop: the drive and its sensors on the drive's cycle grid, without the process.
//!
//! Owns the loop's logic: on the absolute grid `epoch + j * Ts / ratio` ([`Timing`]: the
//! drive's own cycle, `runtime.drive_rate_hz`, `ratio = drive_rate_hz / controller.rate_hz`) it
//! drains and validates drive commands, runs the drive's state machine ([`DriveLogic`]) and
//! applies its force; every `ratio`-th sub-tick, at the sample instants `t_k = epoch + k * Ts`,
//! it samples the sensors and publishes a [`SensorFrame`]. A late wake-up's gap is integrated
//! here: the drive's cycles the wake-up slept through run at their own instants (`next_index`,
//! [`Timing::index_at_or_before`]), with the age of the command the drive holds recorded for
//! the next frame. It keeps the loop's counters and hands latency samples and [`IoEvent`]s to
//! lock-free queues.
//!
//! It must not touch iceoryx2, files, the clock or the OS: every time comes in as an argument
//! (a [`Tick`], an instant in ns), commands and frames go through the [`CommandSource`] and
//! [`FrameSink`] traits, and the hardware through [`DriveBackend`]. The iceoryx2 ports, the
//! sleeping on the clock, the run folder, the RT set-up and the signals are the shell's,
//! [`crate::process`]; tests drive [`IoLoop::sub_tick`] with fakes. It must not compute control
//! either (the controller does) nor judge latencies (it measures and records them).
//!
//! The loop is generic over [`DriveBackend`]: [`crate::process::run`] uses the
//! [`SimulatedBackend`] of the configuration ([`simulated_backend`]); real hardware plugs in by
//! implementing the trait (apply a force, sample the sensors, report the drive's velocity) and
//! handing it to [`IoLoop::new`].
//!
//! Times in the plant are seconds since the epoch as f64. Two clocks meet here:
//! - The sample is taken at the SCHEDULED instant t_k, not at the (later) wake-up: on hardware
//!   the sensors are latched by the sample clock at t_k, and the wake-up latency of this
//!   process only delays the publication of what was latched. So the plant is integrated to
//!   t_k, sampled, and only then run on to the wake-up instant.
//! - A command acts from the instant the drive sees it: the wake-up of the sub-tick that
//!   received it (or the command's own stamp if that is later, so causality holds). The plant
//!   runs to that instant under the old force, then under the new one: a late command is
//!   applied late, physically.
//!
//! Real-time discipline: everything is allocated before the loop; the loop only receives,
//! computes, publishes, and pushes fixed-size records into lock-free queues (latency samples
//! to the [`LatencyRecorder`](flexaxis_rt::process::LatencyRecorder), [`IoEvent`]s to a logger
//! thread). No lock, no formatting.

use crate::backend::{DriveBackend, SimulatedBackend};
use crate::drive_logic::{CommandOutcome, DriveLogic, DriveState, Transition};
use crate::faults::{FrameAction, IoFaults};
use crate::plant::{Drive, Plant};
use crate::sensors::Sensors;
use flexaxis_rt::process::{LatencySample, MAX_METRICS};
use flexaxis_rt::EventQueue;
use ipc_types::messages::{DriveCommand, Limits, RejectKind, SensorFrame, SeqGate};
use ipc_types::Config;
use serde_json::json;
use std::sync::Arc;

/// Most commands taken from the subscriber in one sub-tick: bounds the loop's work if a
/// publisher floods (the service buffers only 2; the rest waits for the next sub-tick).
pub(crate) const MAX_COMMANDS_PER_TICK: usize = 8;

/// Latency metrics the process records, in [`LatencySample::values`] order.
pub(crate) const LATENCY_METRICS: &[&str] = &["wake", "e2e"];

/// A port failed (iceoryx2 error); counted, never fatal inside the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PortError;

/// Where drive commands come from.
pub trait CommandSource {
    /// The next pending command, `None` when there is none. Must not block or allocate.
    fn next_command(&mut self) -> Result<Option<DriveCommand>, PortError>;
}

/// Where sensor frames go.
pub trait FrameSink {
    /// Sends one frame. Must not block or allocate.
    fn publish(&mut self, frame: &SensorFrame) -> Result<(), PortError>;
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
    /// (an integer: `Config::validate` checks it). Exact for the default 1 kHz / 4 kHz; for
    /// rates whose period is not a whole number of ns the grid rounds to the ns.
    pub fn from_config(cfg: &Config, epoch_ns: u64) -> Self {
        let ratio = (cfg.runtime.drive_rate_hz / cfg.controller.rate_hz)
            .round()
            .max(1.0);
        Self {
            epoch_ns,
            sub_period_ns: (1e9 / cfg.runtime.drive_rate_hz).round().max(1.0) as u64,
            ratio: ratio as u64,
        }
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
    /// The drive changed state.
    Drive(Transition),
    /// A command failed validation (value: its seq).
    CommandRejected(RejectKind),
    /// A valid command was ignored by the drive (value: its seq).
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
}

/// One event, stamped with CLOCK_MONOTONIC ns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct IoEvent {
    pub t_ns: u64,
    pub kind: IoEventKind,
    pub value: u64,
}

/// Counts of the loop (the drive's own are in [`DriveLogic::counters`], the commands' in the
/// [`SeqGate`]).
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
}

/// The loop's state: backend, drive, command gate, frame numbering, counters, queues.
pub struct IoLoop<B: DriveBackend> {
    backend: B,
    drive: DriveLogic,
    gate: SeqGate,
    limits: Limits,
    timing: Timing,
    frame_seq: u64,
    applied_force: f64,
    counters: IoCounters,
    latency: Option<Arc<EventQueue<LatencySample>>>,
    events: Option<Arc<EventQueue<IoEvent>>>,
    /// Fault injection (none by default) and the drive's own sensor checks (always on).
    faults: IoFaults,
    /// Largest age of the held command seen at the drive's cycles since the last frame, ns.
    held_age_max_ns: u64,
    /// First grid index not run yet.
    next_index: u64,
}

impl<B: DriveBackend> IoLoop<B> {
    /// A loop on `timing`, validating commands against `limits`. The queues are optional
    /// (tests may leave them out); pushing into a full queue drops and counts.
    pub fn new(
        backend: B,
        drive: DriveLogic,
        limits: Limits,
        timing: Timing,
        latency: Option<Arc<EventQueue<LatencySample>>>,
        events: Option<Arc<EventQueue<IoEvent>>>,
    ) -> Self {
        Self {
            backend,
            drive,
            gate: SeqGate::new(),
            limits,
            timing,
            frame_seq: 0,
            applied_force: 0.0,
            counters: IoCounters::default(),
            latency,
            events,
            faults: IoFaults::none(),
            held_age_max_ns: 0,
            next_index: 0,
        }
    }

    /// Injects the faults of a scenario (fault injection only; see [`crate::faults`]).
    pub fn set_faults(&mut self, faults: IoFaults) {
        self.faults = faults;
    }

    pub fn faults(&self) -> &IoFaults {
        &self.faults
    }

    /// The drive's own quick stop, for a shutdown (see [`DriveLogic::quick_stop`]).
    pub(crate) fn quick_stop_drive(&mut self, now_ns: u64) {
        if let Some(tr) = self.drive.quick_stop() {
            self.event(now_ns, IoEventKind::Drive(tr), 0);
        }
    }

    /// Extra sleep the injected I/O timing faults ask for at `now_ns`, ns (0 without them).
    pub fn injected_delay_ns(&mut self, now_ns: u64) -> u64 {
        self.faults.loop_delay_ns(now_ns)
    }

    pub fn backend(&self) -> &B {
        &self.backend
    }

    pub fn drive(&self) -> &DriveLogic {
        &self.drive
    }

    pub fn gate(&self) -> &SeqGate {
        &self.gate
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
    fn event(&self, t_ns: u64, kind: IoEventKind, value: u64) {
        if let Some(q) = &self.events {
            q.push(IoEvent { t_ns, kind, value });
        }
    }

    /// The age of the command the drive holds at its cycle `t_ns`, before it takes new ones,
    /// into the maximum the next frame reports. Only an enabled drive applies the command it
    /// holds: disabled, torque off or braking on its own, no loop runs through it and a held
    /// command's age is no loop latency.
    #[inline]
    fn note_held_age(&mut self, t_ns: u64) {
        let cmd = self.drive.last_cmd();
        if cmd.sensor_seq != 0 && self.drive.state() == DriveState::Enabled {
            self.held_age_max_ns = self
                .held_age_max_ns
                .max(t_ns.saturating_sub(cmd.sensor_t_ns));
        }
    }

    /// One of the drive's own cycles at `t_ns` without new commands: watchdog, quick stop,
    /// brake, force.
    fn drive_cycle(&mut self, t_ns: u64) {
        let t = self.timing.secs(t_ns);
        let v1 = self.backend.motor_velocity(t).unwrap_or(f64::NAN);
        let (force, transition) = self.drive.update(t_ns, v1);
        if let Some(tr) = transition {
            self.event(t_ns, IoEventKind::Drive(tr), 0);
        }
        self.backend.apply_force_at(t, force);
        self.backend.set_holding_brake(matches!(
            self.drive.state(),
            DriveState::TorqueOff | DriveState::Disabled
        ));
        self.applied_force = force;
    }

    /// The loop body for one wake-up: the drive's cycles the wake-up came too late for, sample
    /// and publish if a sample instant passed, drain the commands, run the drive, apply its
    /// force, record the latencies. Does not allocate, block or format.
    ///
    /// A late wake-up (this process stalled) is not a stall of the drive: a servo drive is a
    /// device of its own and runs every cycle on time. The cycles of the gap run here, in
    /// order, at their own instants and without the commands that waited meanwhile in this
    /// process's buffer (a master that stalls delivers none): the drive holds its force, its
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
            self.event(tick.woke_ns, IoEventKind::SubTicksMissed, late);
        }

        // Frames held back by an injected delay that are due now go first, in sampling order.
        while let Some(f) = self.faults.pop_due(tick.woke_ns) {
            self.publish_frame(&f, frames);
        }

        if first <= last {
            // The latest sample instant passed, if any. Sampling at its own instant, before the
            // drive cycles after it and the commands that arrived since, keeps the plant's time
            // at t_k.
            let sample_index = last - last % timing.ratio;
            let sampled = sample_index >= first;
            if sampled {
                let first_sample = first.div_ceil(timing.ratio) * timing.ratio;
                self.counters.frames_missed += (sample_index - first_sample) / timing.ratio;
            }
            for j in first..last {
                self.note_held_age(timing.at(j));
                if sampled && j == sample_index {
                    self.sample_and_publish(j, frames);
                }
                // A drive without torque stays so without commands: the plant then runs on
                // lazily, to the next instant it is needed at.
                if !matches!(
                    self.drive.state(),
                    DriveState::Disabled | DriveState::TorqueOff
                ) {
                    self.drive_cycle(timing.at(j));
                }
            }
            self.note_held_age(tick.woke_ns.max(timing.at(last)));
            if sampled && sample_index == last {
                self.sample_and_publish(last, frames);
            }
            self.next_index = last + 1;
        } else {
            self.note_held_age(tick.woke_ns);
        }

        let mut now = tick.woke_ns.max(timing.at(last));
        let seq_before = self.drive.last_cmd().seq;
        for _ in 0..MAX_COMMANDS_PER_TICK {
            match commands.next_command() {
                Ok(Some(cmd)) => {
                    self.counters.commands_received += 1;
                    // A command stream silent for a whole watchdog time is over (the watchdog
                    // says so): a new one, e.g. a restarted controller numbering from 1 again,
                    // may begin. Without this it could not reach the drive until its numbers
                    // caught up with the old stream's.
                    if cmd.seq <= self.gate.last_seq
                        && now.saturating_sub(self.drive.last_cmd().applied_ns)
                            > self.drive.params().watchdog_ns
                    {
                        self.gate.last_seq = 0;
                        self.counters.command_stream_restarts += 1;
                        self.event(now, IoEventKind::CommandStreamRestarted, cmd.seq);
                    }
                    match self.gate.check(&cmd, &self.limits) {
                        Ok(()) => {
                            now = now.max(cmd.t_ns);
                            match self.drive.on_command(now, &cmd) {
                                CommandOutcome::Accepted(Some(tr)) => {
                                    self.event(now, IoEventKind::Drive(tr), cmd.seq)
                                }
                                CommandOutcome::Accepted(None) => {}
                                CommandOutcome::Ignored => {
                                    self.event(now, IoEventKind::CommandIgnored, cmd.seq)
                                }
                            }
                        }
                        Err(e) => self.event(now, IoEventKind::CommandRejected(e.kind()), cmd.seq),
                    }
                }
                Ok(None) => break,
                Err(PortError) => {
                    self.counters.receive_failures += 1;
                    self.event(now, IoEventKind::ReceiveFailed, 0);
                    break;
                }
            }
        }

        self.drive_cycle(now);

        if let Some(q) = &self.latency {
            let mut values = [u64::MAX; MAX_METRICS];
            values[0] = tick.woke_ns.saturating_sub(scheduled);
            let cmd = self.drive.last_cmd();
            if cmd.seq != seq_before {
                if let Some(e2e) = cmd.e2e_ns() {
                    values[1] = e2e;
                }
            }
            q.push(LatencySample {
                t_ns: scheduled,
                values,
            });
        }
    }

    /// Samples at sub-tick `j` (a sample instant) and publishes the frame.
    fn sample_and_publish<F: FrameSink + ?Sized>(&mut self, j: u64, frames: &mut F) {
        let t_k = self.timing.at(j);
        let mut reading = self.backend.sample(self.timing.secs(t_k));
        // Injected sensor faults, then the drive's own sensor checks (NaN, rail, encoder step).
        let sensor_faults = self.faults.sense(t_k, &mut reading);
        let truth = self.backend.truth();
        let cmd = *self.drive.last_cmd();
        self.frame_seq += 1;
        let mut frame = SensorFrame {
            seq: self.frame_seq,
            t_ns: t_k,
            x1: reading.x1,
            v1: if reading.v1_valid { reading.v1 } else { 0.0 },
            a2: reading.a2,
            laser: reading.laser.unwrap_or(0.0),
            // The force acting at t_k: this sub-tick's commands come after the sample.
            applied_force: self.applied_force,
            last_cmd_seq: cmd.seq,
            last_cmd_t_ns: cmd.t_ns,
            last_cmd_applied_ns: cmd.applied_ns,
            x2_true: truth.map_or(0.0, |s| s.x2),
            v2_true: truth.map_or(0.0, |s| s.v2),
            held_cmd_age_ns: std::mem::take(&mut self.held_age_max_ns),
            drive_status: self.drive.status_bits()
                | if sensor_faults != 0 {
                    ipc_types::messages::DriveStatus::FAULT
                } else {
                    0
                },
            fault: self.drive.fault_bits() | sensor_faults,
            ..SensorFrame::default()
        };
        frame.set_flags(reading.v1_valid, reading.laser.is_some(), truth.is_some());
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

    fn publish_frame<F: FrameSink + ?Sized>(&mut self, frame: &SensorFrame, frames: &mut F) {
        let t_k = frame.t_ns;
        match frames.publish(frame) {
            Ok(()) => self.counters.frames_published += 1,
            Err(PortError) => {
                self.counters.publish_failures += 1;
                self.event(t_k, IoEventKind::PublishFailed, frame.seq);
            }
        }
    }

    /// Every counter and the final state, for `io_summary.json`, with the stop signals the
    /// process ignored (the shell's count, see `flexaxis_rt::process::ignored_stop_signals`).
    pub fn summary(&self, ignored_stop_signals: u64) -> serde_json::Value {
        let c = &self.counters;
        let d = self.drive.counters();
        let rejected: serde_json::Map<String, serde_json::Value> = self
            .gate
            .rejects
            .iter()
            .filter(|(_, n)| *n > 0)
            .map(|(k, n)| (k.name().to_string(), json!(n)))
            .collect();
        let plant = self
            .backend
            .truth()
            .map(|s| json!({ "x1": s.x1, "v1": s.v1, "x2": s.x2, "v2": s.v2 }));
        json!({
            "sub_ticks": c.sub_ticks,
            "missed_sub_ticks": c.missed_sub_ticks,
            "frames_published": c.frames_published,
            "frames_missed": c.frames_missed,
            "publish_failures": c.publish_failures,
            "commands": {
                "received": c.commands_received,
                "accepted": self.gate.accepted,
                "rejected": self.gate.rejects.total(),
                "rejected_by_kind": rejected,
                "seq_gaps": self.gate.gaps,
                "ignored": d.ignored,
                "receive_failures": c.receive_failures,
                "stream_restarts": c.command_stream_restarts,
            },
            "drive": {
                "state": self.drive.state().name(),
                // One key for every way a run ends: no torque (disabled, or the latched torque
                // off of a watchdog trip) and the holding brake engaged.
                "torque_off": matches!(
                    self.drive.state(),
                    DriveState::Disabled | DriveState::TorqueOff
                ),
                "status_bits": self.drive.status_bits(),
                "fault_bits": self.drive.fault_bits(),
                "enables": d.enables,
                "quick_stops": d.quick_stops,
                "watchdog_trips": d.watchdog_trips,
                "latch_clears": d.latch_clears,
                "saturations": d.saturations,
                "last_cmd_seq": self.drive.last_cmd().seq,
                "applied_force": self.applied_force,
            },
            "final_plant": plant,
            "faults": self.faults.summary(),
            "events_dropped": self.events.as_ref().map_or(0, |q| q.dropped()),
            "ignored_stop_signals": ignored_stop_signals,
            "latency_dropped": self.latency.as_ref().map_or(0, |q| q.dropped()),
        })
    }
}

/// The default backend: the plant of `cfg` at rest at `move.start`, its sensors with the laser
/// window centred on `move.target`, the drive of `plant.force_limit`, starting at `t0` (s).
pub fn simulated_backend(cfg: &Config, t0: f64) -> SimulatedBackend {
    let params = cfg.plant.params();
    SimulatedBackend::new(
        Plant::at_rest(params, cfg.motion.start),
        Sensors::new(cfg.sensors.params(), cfg.motion.target),
        Drive::from_params(&params),
        t0,
    )
}
