//! One controller loop for every axis of a machine, as pure logic: the [`AxisController`] of
//! each axis, run in the same cycle on the same sample instant, and what makes them one
//! machine.
//!
//! - **Frames** come as one [`MachineFrame`] per sample instant. Its container (count, one seq
//!   and instant, unused slots zero) and every axis's slot are checked before any axis takes its
//!   slot: a sample is taken by every axis or by none. A refused one is counted and reported by
//!   the axis it concerns (axis 0 for the container).
//! - **Plan chunks** go to the axis they name (`PlanChunk::axis`); a chunk naming no axis of the
//!   machine is refused and counted.
//! - **Requests** are the machine's: each goes to every axis, and the machine answers once
//!   (accepted if every axis accepted; else the first refusal's reason; the axis state of axis
//!   0). A StartPlan starts on every axis or on none: if any axis would refuse it
//!   ([`AxisController::start_check`]) every axis refuses it with that reason. A SetLaw changes
//!   the flexible axes' law; a rigid axis has no accelerometer loop and keeps its own.
//! - **Commands** leave as one [`MachineCommand`] with every axis's command, or not at all (a
//!   cycle in which only some axes command, e.g. one faulted axis telling its drive so during a
//!   stale frame, withdraws them: the others will fault on the staleness soon, and a silent
//!   drive trips its own watchdog meanwhile).
//! - **Stops are the machine's.** When any axis begins a controlled stop (a budget breach, a
//!   plan that ran dry) or faults (a drive watchdog, an encoder fault, stale sensors), every
//!   other axis that is moving or holding stops with it ([`EventKind::MachineStop`]), from its
//!   reference at the same sample instant, and every axis that began a stop in this cycle is
//!   given the deceleration that brings it to standstill at one common instant T
//!   ([`PathStop`]): each axis then follows x_i0 + v_i0 (t - t^2 / 2T), so the tool stays on the
//!   line it was moving along. T is the shortest that keeps the path's deceleration within
//!   `runtime.stop_decel` and each axis within its own a_max; when an axis faulted, its drive
//!   brakes on its own at `runtime.quick_stop_decel` from its speed (taken as its reference
//!   speed at the fault: the measurement may be what failed), which fixes T (the others follow
//!   it, within their limits or not: the path is what is kept).
//!
//! Telemetry (one record per axis per cycle, axis 0 first) and events are numbered by the
//! machine, one sequence per stream, so a receiver's gaps are losses whatever the axis.
//!
//! Allocates only in `new`; a cycle fills fixed storage. It must not read a clock, touch
//! iceoryx2 or judge latencies itself (each axis's budget does).

use crate::axis::{
    AxisConfig, AxisController, CycleTiming, MAX_EVENTS_PER_CYCLE, MAX_REPLIES_PER_CYCLE,
};
use crate::path_stop::PathStop;
use ipc_types::machine::MAX_AXES;
use ipc_types::messages::{
    AxisEvent, AxisState, ControlReply, ControlRequest, ControlRequestKind, DriveCommand, LawCode,
    MachineCommand, MachineFrame, MachineSample, Message, PlanChunk, ReplyReason, Telemetry,
};
use ipc_types::run::RunDescription;

/// What a machine's stops need to know besides each axis's own settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StopSettings {
    /// Deceleration of the path in a controlled stop, m/s^2 (`runtime.stop_decel`).
    pub path_decel: f64,
    /// Deceleration of a drive's own quick stop, m/s^2 (`runtime.quick_stop_decel`).
    pub quick_stop_decel: f64,
}

/// One axis of the loop: its settings and whether it is flexible.
#[derive(Debug, Clone, Copy)]
pub struct MachineAxis {
    pub config: AxisConfig,
    pub flexible: bool,
    /// The axis's own deceleration limit, m/s^2 (infinite: none but the path's).
    pub a_max: f64,
}

/// What one machine cycle wants published.
pub struct MachineOutput<'a> {
    /// Every axis's command, or None.
    pub command: Option<&'a MachineCommand>,
    /// One record per axis (`Telemetry::axis` set).
    pub telemetry: &'a [Telemetry],
    /// Every axis's events (`AxisEvent::axis` set).
    pub events: &'a [AxisEvent],
    /// The machine's answers.
    pub replies: &'a [ControlReply],
}

/// The machine's counters (each axis keeps its own in its gates).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MachineCounters {
    /// Frames refused whole (container or a slot).
    pub frames_rejected: u64,
    /// Chunks naming no axis of the machine.
    pub chunks_rejected: u64,
    /// Cycles whose commands were withdrawn because not every axis commanded.
    pub commands_withdrawn: u64,
    /// Stops of the whole machine along the path.
    pub machine_stops: u64,
}

/// The controller of every axis, one cycle at a time.
pub struct MachineController {
    axes: Vec<AxisController>,
    flexible: Vec<bool>,
    a_max: Vec<f64>,
    stops: StopSettings,
    /// Sequence number of the last frame every axis took.
    frame_seq: u64,
    previous_state: [AxisState; MAX_AXES],
    command: MachineCommand,
    telemetry: Vec<Telemetry>,
    events: Vec<AxisEvent>,
    replies: Vec<ControlReply>,
    counters: MachineCounters,
    /// One sequence per stream for the whole machine (each axis numbers its own).
    telemetry_seq: u64,
    event_seq: u64,
}

impl MachineController {
    /// The loop of a run description's axes.
    pub fn from_run(run: &RunDescription) -> Self {
        let axes = run
            .machine
            .axes
            .iter()
            .zip(&run.axes)
            .map(|(a, r)| MachineAxis {
                config: AxisConfig::for_axis(a, r, &run.runtime),
                flexible: a.plant.is_flexible(),
                a_max: a.limits.a_max,
            })
            .collect::<Vec<_>>();
        Self::new(
            &axes,
            StopSettings {
                path_decel: run.runtime.stop_decel,
                quick_stop_decel: run.runtime.quick_stop_decel,
            },
        )
    }

    /// # Panics
    /// With no axis or more than [`MAX_AXES`] (a run description's check refuses those).
    pub fn new(axes: &[MachineAxis], stops: StopSettings) -> Self {
        let n = axes.len();
        assert!((1..=MAX_AXES).contains(&n), "{n} axes");
        Self {
            axes: axes.iter().map(|a| AxisController::new(a.config)).collect(),
            flexible: axes.iter().map(|a| a.flexible).collect(),
            a_max: axes.iter().map(|a| a.a_max).collect(),
            stops,
            frame_seq: 0,
            previous_state: [AxisState::Idle; MAX_AXES],
            command: MachineCommand::empty(0, 0),
            telemetry: Vec::with_capacity(n),
            events: Vec::with_capacity(n * (MAX_EVENTS_PER_CYCLE + 1)),
            replies: Vec::with_capacity(MAX_REPLIES_PER_CYCLE),
            counters: MachineCounters::default(),
            telemetry_seq: 0,
            event_seq: 0,
        }
    }

    pub fn len(&self) -> usize {
        self.axes.len()
    }

    pub fn is_empty(&self) -> bool {
        self.axes.is_empty()
    }

    pub fn axis(&self, i: usize) -> &AxisController {
        &self.axes[i]
    }

    pub fn axes(&self) -> &[AxisController] {
        &self.axes
    }

    pub fn counters(&self) -> &MachineCounters {
        &self.counters
    }

    /// Clears the per-cycle outputs; call once before feeding a cycle's inputs.
    pub fn begin_cycle(&mut self, now_ns: u64) {
        for a in &mut self.axes {
            a.begin_cycle(now_ns);
        }
    }

    /// A received sample of every axis's frame: taken by every axis, or refused and counted.
    pub fn on_frame(&mut self, frame: &MachineFrame) {
        let n = self.axes.len();
        if let Err(e) = frame.validate_container(self.frame_seq, n) {
            self.counters.frames_rejected += 1;
            self.axes[e.axis.unwrap_or(0).min(n - 1)].on_rejected_frame(&e.reject);
            return;
        }
        for (i, slot) in frame.used().iter().enumerate() {
            let a = &self.axes[i];
            if let Err(reject) = slot.validate(a.frame_gate().last_seq, &a.config().limits) {
                self.counters.frames_rejected += 1;
                self.axes[i].on_rejected_frame(&reject);
                return;
            }
        }
        for (a, slot) in self.axes.iter_mut().zip(frame.used()) {
            a.on_validated_frame(slot);
        }
        self.frame_seq = frame.seq;
    }

    /// A received plan chunk, for the axis it names.
    pub fn on_chunk(&mut self, chunk: &PlanChunk) {
        match self.axes.get_mut(chunk.axis as usize) {
            Some(a) => a.on_chunk(chunk),
            None => self.counters.chunks_rejected += 1,
        }
    }

    /// A received request, for the machine.
    pub fn on_request(&mut self, request: &ControlRequest) {
        match request.kind() {
            Ok(ControlRequestKind::StartPlan { plan_id }) => {
                let refusal = self
                    .axes
                    .iter()
                    .map(|a| a.start_check(plan_id))
                    .find(|&r| r != ReplyReason::Ok);
                match refusal {
                    None => self.axes.iter_mut().for_each(|a| a.on_request(request)),
                    Some(reason) => self.axes.iter_mut().for_each(|a| a.refuse(request, reason)),
                }
            }
            Ok(ControlRequestKind::SetLaw { .. }) => {
                for (a, &flexible) in self.axes.iter_mut().zip(&self.flexible) {
                    if flexible {
                        a.on_request(request);
                    } else {
                        a.refuse(request, ReplyReason::Ok);
                    }
                }
            }
            _ => self.axes.iter_mut().for_each(|a| a.on_request(request)),
        }
    }

    /// Takes every axis's power stage off (see [`AxisController::request_disable`]).
    pub fn request_disable(&mut self) {
        self.axes.iter_mut().for_each(|a| a.request_disable());
    }

    /// Every drive has its power stage off (or reports nothing).
    pub fn drive_off(&self) -> bool {
        self.axes.iter().all(|a| a.drive_off())
    }

    /// Runs every axis's cycle on the inputs fed since [`MachineController::begin_cycle`],
    /// then the machine's stop.
    pub fn cycle(&mut self, timing: &CycleTiming) -> MachineOutput<'_> {
        let n = self.axes.len();
        self.telemetry.clear();
        self.events.clear();
        self.replies.clear();
        let mut commands = [None::<DriveCommand>; MAX_AXES];
        for (i, a) in self.axes.iter_mut().enumerate() {
            let out = a.cycle(timing);
            commands[i] = out.command;
            self.telemetry_seq += 1;
            self.telemetry.push(Telemetry {
                seq: self.telemetry_seq,
                axis: i as u8,
                ..out.telemetry
            });
            for (j, r) in out.replies.iter().enumerate() {
                if i == 0 {
                    if self.replies.len() < self.replies.capacity() {
                        self.replies.push(*r);
                    }
                } else if let Some(m) = self.replies.get_mut(j) {
                    if m.accepted == 1 && r.accepted == 0 {
                        m.accepted = 0;
                        m.reason = r.reason;
                    }
                }
            }
        }
        self.machine_stop();
        // After the machine's stop: the events of the axes that joined it, and the state it
        // left every axis in.
        for (i, (a, t)) in self.axes.iter().zip(&mut self.telemetry).enumerate() {
            for e in a.events() {
                if self.events.len() < self.events.capacity() {
                    self.event_seq += 1;
                    self.events.push(AxisEvent {
                        seq: self.event_seq,
                        axis: i as u8,
                        ..*e
                    });
                }
            }
            t.axis_state = a.state().code();
            if a.state() == AxisState::Stopping {
                t.law = LawCode::StopRamp.code();
            }
        }

        let commanded = commands[..n].iter().filter(|c| c.is_some()).count();
        let command = if commanded == n {
            let first = commands[0].expect("every axis commanded");
            let mut m = MachineCommand::empty(first.seq, first.t_ns);
            for (slot, c) in m.axes.iter_mut().zip(&commands[..n]) {
                *slot = DriveCommand {
                    seq: first.seq,
                    t_ns: first.t_ns,
                    ..c.expect("every axis commanded")
                };
            }
            m.axis_count = n as u32;
            self.command = m;
            Some(&self.command)
        } else {
            if commanded > 0 {
                self.counters.commands_withdrawn += 1;
                for (a, c) in self.axes.iter_mut().zip(&commands[..n]) {
                    if c.is_some() {
                        a.withdraw_command();
                    }
                }
            }
            None
        };
        for (p, a) in self.previous_state.iter_mut().zip(&self.axes) {
            *p = a.state();
        }
        MachineOutput {
            command,
            telemetry: &self.telemetry,
            events: &self.events,
            replies: &self.replies,
        }
    }

    /// Every axis stops when one does, along the path, all at one instant (module doc).
    fn machine_stop(&mut self) {
        let n = self.axes.len();
        let newly_faulted = |i: usize, a: &AxisController, prev: &[AxisState; MAX_AXES]| {
            a.state() == AxisState::Fault && prev[i] != AxisState::Fault
        };
        let cause = (0..n).find(|&i| {
            self.axes[i].stop_began() || newly_faulted(i, &self.axes[i], &self.previous_state)
        });
        let Some(cause) = cause else { return };
        let others_moving = self
            .axes
            .iter()
            .any(|a| matches!(a.state(), AxisState::Moving | AxisState::Holding));
        if others_moving {
            self.counters.machine_stops += 1;
        }
        for a in &mut self.axes {
            if matches!(a.state(), AxisState::Moving | AxisState::Holding) {
                a.join_stop(false, cause);
            }
        }
        // One instant of standstill for every axis that began its stop in this cycle.
        let x0 = [0.0; MAX_AXES];
        let mut v0 = [0.0; MAX_AXES];
        let mut a_max = [f64::INFINITY; MAX_AXES];
        let mut forced: f64 = 0.0;
        let mut m = 0;
        for (i, a) in self.axes.iter().enumerate() {
            if a.stop_began() {
                if let Some(v) = a.stop_speed() {
                    v0[m] = v;
                    a_max[m] = self.a_max[i];
                    m += 1;
                }
            } else if newly_faulted(i, a, &self.previous_state) {
                forced = forced.max(a.speed_at_fault().abs() / self.stops.quick_stop_decel);
            }
        }
        if m == 0 {
            return;
        }
        let duration = if forced > 0.0 {
            forced
        } else {
            PathStop::new(&x0[..m], &v0[..m], self.stops.path_decel, &a_max[..m]).duration()
        };
        if duration > 0.0 {
            for a in &mut self.axes {
                if a.stop_began() {
                    if let Some(v) = a.stop_speed() {
                        a.retime_stop(v.abs() / duration);
                    }
                }
            }
        }
    }
}
