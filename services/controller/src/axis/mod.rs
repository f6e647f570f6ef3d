//! One controller cycle as pure logic: the axis state machine around the control law.
//!
//! [`AxisController`] owns the plan it plays, the law (with bumpless degradation), the velocity
//! estimator and the jitter budget. The process feeds it what it received (sensor frames, plan
//! chunks, requests) and the cycle's timing, and publishes what [`AxisController::cycle`] returns.
//! It never reads a clock, never blocks, and allocates only in `new`.
//!
//! States (wire `AxisState`): Idle (drive disabled) -> Holding (enabled, holding the reference)
//! -> Moving (playing a plan) -> Holding; Stopping (controlled stop ramp) -> Stopped (latched
//! until Reset) or Holding (after a Hold request); Fault (drive disabled, latched until Reset).
//! A broken jitter budget or an accelerometer fault degrades acceleration feedback to the
//! industrial loop (bumpless); a broken industrial budget, deadline misses or a plan that runs
//! dry make a controlled stop; a drive watchdog trip, an encoder fault or lost sensors are a
//! Fault. `AxisState::Degraded` is not used as a motion state: degradation shows in the law
//! field of commands and telemetry and in the `Degraded` event.
//!
//! The separable parts are submodules: `plan_buffer` (the plan chunks received and the plan's
//! sample of an instant), `stop_ramp` (the controlled stop on the clock), `plausibility` (the
//! stuck-accelerometer and frozen-encoder checks) and `outbox` (the cycle's events and replies).
//! Their public items are re-exported here.

mod outbox;
mod plan_buffer;
mod plausibility;
mod stop_ramp;

pub use outbox::{MAX_EVENTS_PER_CYCLE, MAX_REPLIES_PER_CYCLE};
pub use plausibility::{
    Plausibility, ACCEL_STUCK_CYCLES, ACCEL_STUCK_MIN_FORCE_STEP, ENCODER_FROZEN_CYCLES,
    ENCODER_FROZEN_MIN_REF_SPEED,
};

use crate::budget::{BudgetBreach, BudgetLimits, JitterBudget, Verdict};
use crate::laws::{BumplessSwitch, Measurement, Reference, DEFAULT_BUMPLESS_TIME_CONSTANT_S};
use crate::velocity::VelocityEstimator;
use ipc_types::messages::{
    AxisEvent, AxisState, ControlReply, ControlRequest, ControlRequestKind, DriveCommand,
    DriveStatus, EventKind, FaultFlags, LawCode, Limits, PlanChunk, RefPoint, ReplyReason,
    SensorFrame, SeqGate, Telemetry, PLAN_LEN_MAX,
};
use ipc_types::{ControllerParams, LawKind, SensorParams};
use outbox::Outbox;
use plan_buffer::{at_rest, PlanBuffer};
use stop_ramp::StopRamp;

/// Cycles the drive may take to report ENABLED after being commanded on.
pub const DRIVE_ENABLE_CYCLES: u32 = 20;
/// A plan must start within this distance of the held reference, m.
pub const PLAN_START_TOLERANCE: f64 = 1e-3;

/// What the controller needs to know, fixed for a run.
#[derive(Debug, Clone, Copy)]
pub struct AxisConfig {
    pub controller: ControllerParams,
    pub sensors: SensorParams,
    pub limits: Limits,
    pub budget: BudgetLimits,
    /// Deceleration of the controlled stop, m/s^2.
    pub stop_decel: f64,
    /// A frame older than this at use is stale, ns.
    pub sensor_stale_ns: u64,
    /// Stale cycles in a row that make a Fault.
    pub max_stale_cycles: u32,
    /// Capacity of each plan buffer, samples.
    pub plan_capacity: usize,
}

/// Stale frames for this fraction of the drive watchdog fault the axis.
pub const STALE_FRACTION_OF_WATCHDOG: f64 = 0.8;

impl AxisConfig {
    /// The controller's settings of a run: gains, sensors and stop from `cfg`, the stroke and
    /// force limits of its plant, and `budget` (usually [`crate::budget::resolve`]). A Fault
    /// follows [`STALE_FRACTION_OF_WATCHDOG`] of `watchdog_ms` of stale frames (at least 2
    /// cycles): the controller gives up, and tells the drive, before the drive's own watchdog
    /// (the backstop for a silent controller) would trip.
    pub fn from_config(cfg: &ipc_types::Config, budget: BudgetLimits) -> Self {
        let machine = ipc_types::machine_config::MachineConfig::from_single(cfg).machine;
        let run = ipc_types::run::AxisRun {
            limits: Limits::from_axis(&machine.axes[0].plant),
            budget,
        };
        Self::for_axis(&machine.axes[0], &run, &cfg.runtime)
    }

    /// The settings of one axis of a run: its gains and sensors, the limits and budget the
    /// launcher resolved for it, and the run's stop and staleness settings (see
    /// [`AxisConfig::from_config`]).
    pub fn for_axis(
        axis: &ipc_types::machine::AxisParams,
        run: &ipc_types::run::AxisRun,
        runtime: &ipc_types::config::RuntimeSection,
    ) -> Self {
        Self {
            controller: axis.controller,
            sensors: axis.sensors,
            limits: run.limits,
            budget: run.budget,
            stop_decel: runtime.stop_decel,
            sensor_stale_ns: (runtime.sensor_stale_us * 1e3) as u64,
            max_stale_cycles: ((STALE_FRACTION_OF_WATCHDOG
                * runtime.watchdog_ms
                * 1e-3
                * axis.controller.rate_hz) as u32)
                .max(2),
            plan_capacity: ipc_types::messages::PLAN_LEN_MAX as usize,
        }
    }
}

/// When this cycle ran.
#[derive(Debug, Clone, Copy, Default)]
pub struct CycleTiming {
    /// The sample instant t_k of the deadline this cycle serves, ns: the run's epoch + k Ts for
    /// the latest deadline that had passed when the loop woke (deadlines it skipped included).
    /// The plan and the stop ramp are evaluated on this clock, not by counting cycles.
    pub sample_ns: u64,
    /// The absolute deadline the loop slept until, ns.
    pub scheduled_ns: u64,
    /// When it woke, ns.
    pub woke_ns: u64,
    /// Deadlines skipped since the previous cycle.
    pub missed: u32,
    /// When the previous cycle woke, ns (0 for the first).
    pub previous_woke_ns: u64,
    /// Now, after receiving (the command's timestamp), ns.
    pub now_ns: u64,
}

/// What one cycle wants published.
pub struct CycleOutput<'a> {
    /// None when there is nothing to command yet (no frame) or the frame is stale.
    pub command: Option<DriveCommand>,
    pub telemetry: Telemetry,
    pub events: &'a [AxisEvent],
    pub replies: &'a [ControlReply],
}

/// The controller's per-cycle logic.
pub struct AxisController {
    cfg: AxisConfig,
    dt: f64,
    /// The sample period in ns, the one rounding of `dt` every ns computation uses.
    period_ns: u64,
    law: BumplessSwitch,
    configured_law: LawKind,
    velocity: VelocityEstimator,
    budget: JitterBudget,
    state: AxisState,
    enabled: bool,
    degraded: bool,
    /// The accelerometer's current fault episode has been reported.
    accel_fault_reported: bool,
    loading: PlanBuffer,
    active: PlanBuffer,
    /// Sample instant of the active plan's index 0, ns (0: fixed by the first cycle that
    /// plays it).
    plan_t0_ns: u64,
    /// Index of the plan sample used by the latest cycle.
    current_index: usize,
    hold: RefPoint,
    stop: StopRamp,
    /// A stop ramp began since [`AxisController::begin_cycle`].
    stop_began: bool,
    /// The reference speed when the axis last faulted, m/s: what its drive brakes from.
    fault_speed: f64,
    reference: RefPoint,
    /// Sample instant `reference` belongs to, ns (0: none yet).
    reference_t_ns: u64,
    frame: SensorFrame,
    have_frame: bool,
    used_frame_seq: u64,
    used_frame_t_ns: u64,
    stale_cycles: u32,
    not_enabled_cycles: u32,
    frame_gate: SeqGate,
    chunk_gate: SeqGate,
    request_gate: SeqGate,
    sent: [(u64, u64); 16],
    last_e2e_ns: u64,
    last_force: f64,
    last_v1: f64,
    cmd_seq: u64,
    telemetry_seq: u64,
    cycle: u64,
    deadline_misses: u32,
    outbox: Outbox,
    now_ns: u64,
    plausibility: Plausibility,
}

impl AxisController {
    pub fn new(cfg: AxisConfig) -> Self {
        let dt = cfg.controller.period();
        let capacity = cfg.plan_capacity.clamp(1, PLAN_LEN_MAX as usize);
        Self {
            cfg,
            dt,
            period_ns: (dt * 1e9).round() as u64,
            law: BumplessSwitch::new(
                cfg.controller.law,
                &cfg.controller,
                DEFAULT_BUMPLESS_TIME_CONSTANT_S,
            ),
            configured_law: cfg.controller.law,
            velocity: VelocityEstimator::new(cfg.sensors.model, cfg.sensors.velocity_cutoff_hz, dt),
            budget: JitterBudget::new(cfg.budget),
            state: AxisState::Idle,
            enabled: false,
            degraded: false,
            accel_fault_reported: false,
            loading: PlanBuffer::new(capacity),
            active: PlanBuffer::new(capacity),
            plan_t0_ns: 0,
            current_index: 0,
            hold: RefPoint::default(),
            stop: StopRamp {
                x0: 0.0,
                v0: 0.0,
                t0_ns: 0,
                then_hold: false,
                decel: cfg.stop_decel,
            },
            stop_began: false,
            fault_speed: 0.0,
            reference: RefPoint::default(),
            reference_t_ns: 0,
            frame: SensorFrame::default(),
            have_frame: false,
            used_frame_seq: 0,
            used_frame_t_ns: 0,
            stale_cycles: 0,
            not_enabled_cycles: 0,
            frame_gate: SeqGate::new(),
            chunk_gate: SeqGate::new(),
            request_gate: SeqGate::new(),
            sent: [(0, 0); 16],
            last_e2e_ns: 0,
            last_force: 0.0,
            last_v1: 0.0,
            cmd_seq: 0,
            telemetry_seq: 0,
            cycle: 0,
            deadline_misses: 0,
            outbox: Outbox::new(),
            now_ns: 0,
            plausibility: Plausibility::new(),
        }
    }

    /// The events of the cycle so far (those of [`AxisController::cycle`] and of what the
    /// caller did after it, e.g. [`AxisController::join_stop`]).
    pub fn events(&self) -> &[AxisEvent] {
        self.outbox.events()
    }

    pub fn config(&self) -> &AxisConfig {
        &self.cfg
    }

    pub fn state(&self) -> AxisState {
        self.state
    }

    pub fn law(&self) -> LawKind {
        self.law.kind()
    }

    pub fn frame_gate(&self) -> &SeqGate {
        &self.frame_gate
    }

    pub fn chunk_gate(&self) -> &SeqGate {
        &self.chunk_gate
    }

    pub fn request_gate(&self) -> &SeqGate {
        &self.request_gate
    }

    pub fn events_dropped(&self) -> u64 {
        self.outbox.events_dropped()
    }

    fn event(&mut self, kind: EventKind, value: f64, limit: f64) {
        self.outbox
            .event(self.now_ns, self.cycle, kind, value, limit);
    }

    fn reply(&mut self, request_id: u64, reason: ReplyReason) {
        if reason != ReplyReason::Ok {
            self.event(EventKind::RequestRefused, reason.code() as f64, 0.0);
        }
        self.outbox
            .reply(self.now_ns, request_id, reason, self.state);
    }

    /// Clears the per-cycle outputs; call once before feeding a cycle's inputs.
    pub fn begin_cycle(&mut self, now_ns: u64) {
        self.outbox.clear();
        self.now_ns = now_ns;
        self.stop_began = false;
    }

    /// Whether a stop ramp began since [`AxisController::begin_cycle`] (a request, a budget
    /// breach, a plan that ran dry, or [`AxisController::join_stop`]).
    pub fn stop_began(&self) -> bool {
        self.stop_began
    }

    /// The stop ramp's start speed, m/s, while Stopping (None otherwise).
    pub fn stop_speed(&self) -> Option<f64> {
        (self.state == AxisState::Stopping).then_some(self.stop.v0)
    }

    /// The estimated motor velocity of the latest frame used, m/s.
    pub fn velocity_estimate(&self) -> f64 {
        self.last_v1
    }

    /// The reference speed the axis had when it last faulted, m/s: the speed its drive, told
    /// to take the power stage off, brakes from (the measured one may be what failed).
    pub fn speed_at_fault(&self) -> f64 {
        self.fault_speed
    }

    /// Another axis of the machine (index `cause_axis`) stopped or faulted: this one, if
    /// Moving or Holding, stops from its current reference too (a controlled stop, latched as
    /// Stopped unless `then_hold`). Its deceleration is the machine's to set
    /// ([`AxisController::retime_stop`]).
    pub fn join_stop(&mut self, then_hold: bool, cause_axis: usize) {
        self.begin_stop(then_hold, EventKind::MachineStop, cause_axis as f64, 0.0);
    }

    /// Sets the deceleration of the stop in progress, m/s^2 (> 0): a machine's stop along the
    /// path gives every axis the one that brings it to standstill at the common instant.
    pub fn retime_stop(&mut self, decel: f64) {
        if self.state == AxisState::Stopping && decel.is_finite() && decel > 0.0 {
            self.stop.decel = decel;
        }
    }

    /// Whether a StartPlan of `plan_id` would be accepted now, and if not why: the check
    /// [`AxisController::on_request`] makes, without acting (a machine starts a plan on every
    /// axis or on none).
    pub fn start_check(&self, plan_id: u32) -> ReplyReason {
        match self.state {
            AxisState::Fault => return ReplyReason::Faulted,
            AxisState::Moving | AxisState::Stopping => return ReplyReason::Busy,
            AxisState::Holding => {}
            _ => return ReplyReason::BadState,
        }
        if self.loading.plan_id != plan_id || !self.loading.complete() {
            return ReplyReason::UnknownPlan;
        }
        let first = self.loading.first();
        if (self.loading.dt - self.dt).abs() > 1e-12
            || (first.x1 - self.hold.x1).abs() > PLAN_START_TOLERANCE
        {
            return ReplyReason::PlanInvalid;
        }
        ReplyReason::Ok
    }

    /// Refuses a valid `request` with `reason` without acting on it (the machine's answer
    /// when another axis cannot accept it); an invalid one is counted as by `on_request`.
    pub fn refuse(&mut self, request: &ControlRequest, reason: ReplyReason) {
        if self.request_gate.check(request, &self.cfg.limits).is_ok() {
            self.reply(request.request_id, reason);
        }
    }

    /// A frame the machine refused as a whole (its container was invalid): counted and
    /// reported here as this axis's rejected frame.
    pub fn on_rejected_frame(&mut self, reject: &ipc_types::messages::Reject) {
        self.frame_gate.rejects.record(reject);
        self.event(EventKind::SensorRejected, reject.kind() as u8 as f64, 0.0);
    }

    /// Takes back this cycle's command, not sent (the machine sends every axis's command or
    /// none): its number is used again by the next.
    pub fn withdraw_command(&mut self) {
        self.cmd_seq = self.cmd_seq.saturating_sub(1);
    }

    /// A received sensor frame: validated, counted, the newest valid one kept.
    pub fn on_frame(&mut self, frame: &SensorFrame) {
        match self.frame_gate.check(frame, &self.cfg.limits) {
            Ok(()) => self.keep_frame(frame),
            Err(reject) => self.event(EventKind::SensorRejected, reject.kind() as u8 as f64, 0.0),
        }
    }

    /// A frame the caller has validated against this axis's limits and gate (a machine's
    /// sample, checked whole before any axis takes its slot): counted and kept.
    pub(crate) fn on_validated_frame(&mut self, frame: &SensorFrame) {
        self.frame_gate.accept(frame.seq);
        self.keep_frame(frame);
    }

    fn keep_frame(&mut self, frame: &SensorFrame) {
        self.frame = *frame;
        self.have_frame = true;
    }

    /// A received plan chunk: validated and stored in the loading buffer.
    pub fn on_chunk(&mut self, chunk: &PlanChunk) {
        if self.chunk_gate.check(chunk, &self.cfg.limits).is_ok() {
            self.loading.accept(chunk);
        }
    }

    /// A received control request: validated, acted on, answered.
    pub fn on_request(&mut self, request: &ControlRequest) {
        if self.request_gate.check(request, &self.cfg.limits).is_err() {
            // Without a valid request_id there is no one to answer; it is counted.
            return;
        }
        let id = request.request_id;
        let kind = match request.kind() {
            Ok(k) => k,
            Err(_) => return self.reply(id, ReplyReason::BadRequest),
        };
        let reason = match kind {
            ControlRequestKind::Enable => self.request_enable(),
            ControlRequestKind::Disable => {
                self.request_disable();
                ReplyReason::Ok
            }
            ControlRequestKind::StartPlan { plan_id } => self.request_start(plan_id),
            ControlRequestKind::SetLaw { law } => match (self.state, law.law_kind()) {
                // Bumpless both ways, so a move may change law; a stop ramp may not.
                (AxisState::Stopping, _) => ReplyReason::BadState,
                (_, Some(kind)) => {
                    self.configured_law = kind;
                    self.switch_law(kind);
                    self.degraded = false;
                    ReplyReason::Ok
                }
                (_, None) => ReplyReason::BadRequest,
            },
            ControlRequestKind::Hold | ControlRequestKind::Stop => match self.state {
                AxisState::Moving | AxisState::Holding => {
                    self.begin_stop(
                        kind == ControlRequestKind::Hold,
                        EventKind::ControlledStop,
                        0.0,
                        0.0,
                    );
                    ReplyReason::Ok
                }
                AxisState::Stopping | AxisState::Stopped => ReplyReason::Ok,
                _ => ReplyReason::BadState,
            },
            ControlRequestKind::Reset => self.request_reset(),
        };
        self.reply(id, reason);
    }

    /// Takes the power stage off: from the next cycle every command says enable = 0, on which
    /// the drive quick-stops to standstill, removes torque and engages the brake. A fault stays
    /// latched.
    pub fn request_disable(&mut self) {
        self.enabled = false;
        if self.state != AxisState::Fault {
            self.state = AxisState::Idle;
        }
    }

    /// The drive, in the latest frame, has its power stage off (torque off, not braking), or
    /// there is no frame at all.
    pub fn drive_off(&self) -> bool {
        let s = DriveStatus(self.frame.drive_status);
        !self.have_frame
            || (s.contains(DriveStatus::TORQUE_OFF) && !s.contains(DriveStatus::QUICK_STOPPING))
    }

    fn request_enable(&mut self) -> ReplyReason {
        match self.state {
            AxisState::Fault => ReplyReason::Faulted,
            _ if !self.have_frame => ReplyReason::BadState,
            AxisState::Idle => {
                self.enabled = true;
                // The power stage comes on: the law starts from where the axis is, with no
                // integral or transfer offset left from before.
                self.law.restart(self.law.kind());
                self.hold_here(self.frame.x1);
                self.state = AxisState::Holding;
                ReplyReason::Ok
            }
            _ => ReplyReason::Ok,
        }
    }

    fn request_start(&mut self, plan_id: u32) -> ReplyReason {
        let check = self.start_check(plan_id);
        if check != ReplyReason::Ok {
            return check;
        }
        std::mem::swap(&mut self.loading, &mut self.active);
        self.loading.plan_id = 0;
        self.plan_t0_ns = 0;
        self.current_index = 0;
        self.state = AxisState::Moving;
        self.event(EventKind::PlanStarted, plan_id as f64, 0.0);
        ReplyReason::Ok
    }

    fn request_reset(&mut self) -> ReplyReason {
        match self.state {
            AxisState::Stopped => {
                self.state = AxisState::Holding;
            }
            AxisState::Fault => {
                // The drive is disabled (it saw enable = 0 while faulted); Enable re-arms it.
                self.state = AxisState::Idle;
                self.enabled = false;
            }
            AxisState::Moving | AxisState::Stopping => return ReplyReason::BadState,
            _ => {}
        }
        if self.degraded || self.law.kind() != self.configured_law {
            self.switch_law(self.configured_law);
            self.degraded = false;
        }
        self.budget.reset_window();
        self.event(EventKind::Reset, 0.0, 0.0);
        ReplyReason::Ok
    }

    fn hold_here(&mut self, x: f64) {
        self.hold = at_rest(x);
        self.reference = self.hold;
        self.velocity.reset(x);
    }

    fn switch_law(&mut self, kind: LawKind) {
        if self.law.kind() == kind {
            return;
        }
        if !self.enabled {
            // No force is applied: nothing to be bumpless with (and the reference may be a
            // stale one, e.g. where a fault left it, far from the axis).
            self.law.restart(kind);
            self.budget.reset_window();
            self.event(
                EventKind::LawChanged,
                LawCode::from(kind).code() as f64,
                0.0,
            );
            return;
        }
        let r = Reference {
            x1: self.reference.x1,
            v1: self.reference.v1,
            a1: self.reference.a1,
        };
        let m = Measurement {
            x1: self.frame.x1,
            v1: self.last_v1,
            a2: self.frame.a2,
        };
        self.law.switch_to(kind, self.last_force, &r, &m);
        self.budget.reset_window();
        self.event(
            EventKind::LawChanged,
            LawCode::from(kind).code() as f64,
            0.0,
        );
    }

    fn degrade(&mut self, cause: EventKind, value: f64, limit: f64) {
        self.event(cause, value, limit);
        if self.law.kind() == LawKind::Accfb {
            self.switch_law(LawKind::Industrial);
            self.degraded = true;
            self.event(EventKind::Degraded, cause.code() as f64, 0.0);
        }
    }

    fn begin_stop(&mut self, then_hold: bool, cause: EventKind, value: f64, limit: f64) {
        if !matches!(self.state, AxisState::Moving | AxisState::Holding) {
            return;
        }
        // The ramp starts from the last reference, at the instant it belonged to: played on
        // the clock from there, a stop begun after a late cycle is where it would have been.
        self.stop = StopRamp {
            x0: self.reference.x1,
            v0: self.reference.v1,
            t0_ns: self.reference_t_ns,
            then_hold,
            decel: self.cfg.stop_decel,
        };
        self.stop_began = true;
        self.state = AxisState::Stopping;
        if cause != EventKind::ControlledStop {
            self.event(cause, value, limit);
        }
        self.event(EventKind::ControlledStop, cause.code() as f64, 0.0);
    }

    fn fault(&mut self, cause: EventKind, value: f64) {
        if self.state != AxisState::Fault {
            self.event(cause, value, 0.0);
            self.event(EventKind::Fault, value, 0.0);
            self.fault_speed = self.reference.v1;
        }
        self.state = AxisState::Fault;
        self.enabled = false;
        // Nothing is tracked any more: the reference shows where the axis was when it faulted.
        self.hold = at_rest(self.frame.x1);
        self.reference = self.hold;
    }

    fn breach_event(b: BudgetBreach) -> (EventKind, f64, f64) {
        match b {
            BudgetBreach::Max {
                latency_ns,
                limit_ns,
            } => (
                EventKind::BudgetMaxExceeded,
                latency_ns as f64,
                limit_ns as f64,
            ),
            BudgetBreach::Percentile {
                latency_ns,
                limit_ns,
            } => (
                EventKind::BudgetPercentileExceeded,
                latency_ns as f64,
                limit_ns as f64,
            ),
            BudgetBreach::DeadlineMisses { count, limit } => {
                (EventKind::DeadlineMisses, count as f64, limit as f64)
            }
        }
    }

    /// The reference at sample instant `t_ns`: the plan's sample of that instant (deadlines
    /// the loop skipped skip plan samples: the plan follows the clock, not the cycle count),
    /// the stop ramp at that instant, or the held position.
    fn next_reference(&mut self, t_ns: u64) -> RefPoint {
        let period_ns = self.period_ns;
        match self.state {
            AxisState::Moving => {
                if self.plan_t0_ns == 0 {
                    self.plan_t0_ns = t_ns;
                }
                let since = t_ns.saturating_sub(self.plan_t0_ns);
                match self.active.sample_at(since, period_ns, self.current_index) {
                    Ok(s) => {
                        let r = s.point;
                        self.current_index = s.index;
                        if s.end {
                            self.hold = RefPoint {
                                v1: 0.0,
                                a1: 0.0,
                                ..r
                            };
                            self.state = AxisState::Holding;
                            self.event(EventKind::PlanCompleted, self.active.plan_id as f64, 0.0);
                        }
                        self.reference = r;
                        self.reference_t_ns = t_ns;
                    }
                    Err(index) => {
                        self.begin_stop(false, EventKind::PlanRanDry, index as f64, 0.0);
                        return self.next_reference(t_ns);
                    }
                }
            }
            AxisState::Stopping => {
                let (r, done) = self.stop.sample(t_ns);
                self.reference = r;
                self.reference_t_ns = t_ns;
                if done {
                    self.hold = self.reference;
                    self.state = if self.stop.then_hold {
                        AxisState::Holding
                    } else {
                        AxisState::Stopped
                    };
                }
            }
            _ => {
                self.reference = self.hold;
                self.reference_t_ns = t_ns;
            }
        }
        self.reference
    }

    fn e2e_of_last_applied(&mut self) {
        let seq = self.frame.last_cmd_seq;
        if seq == 0 {
            return;
        }
        let (s, sensor_t) = self.sent[(seq % 16) as usize];
        if s == seq && self.frame.last_cmd_applied_ns >= sensor_t {
            self.last_e2e_ns = self.frame.last_cmd_applied_ns - sensor_t;
        }
    }

    /// The sensor plausibility checks the drive cannot make (see [`Plausibility`]): a frozen
    /// encoder count while the reference moves is an encoder fault (Fault); an accelerometer
    /// stuck at one value while the force on the axis changes is an accelerometer fault (degrade,
    /// never fed back; returned as the cycles it has been stuck). Runs on fresh frames only,
    /// after the reference of the cycle is known.
    fn plausibility_checks(&mut self, r: &RefPoint) -> Option<u32> {
        let moving = self.enabled && matches!(self.state, AxisState::Moving | AxisState::Stopping);
        let (encoder, accel) = self.plausibility.check(
            self.frame.x1,
            self.frame.a2,
            self.frame.applied_force,
            r,
            moving,
        );
        if let Some(cycles) = encoder {
            self.fault(EventKind::EncoderFault, cycles as f64);
        }
        accel
    }

    /// An accelerometer judged faulty (by the drive's flag or by plausibility) is never fed
    /// back: acceleration feedback hands over to the industrial loop. On the industrial loop
    /// already (degraded earlier, or configured so) the fault is still reported, once per
    /// episode, so that the run says the accelerometer failed.
    fn accel_fault(&mut self, value: f64, limit: f64) {
        if self.law.kind() == LawKind::Accfb {
            self.degrade(EventKind::AccelFault, value, limit);
        } else if !self.accel_fault_reported {
            self.event(EventKind::AccelFault, value, limit);
        }
        self.accel_fault_reported = true;
    }

    /// The next drive command, computed from the latest frame.
    fn next_command(&mut self, now_ns: u64, u: f64, enable: bool, code: LawCode) -> DriveCommand {
        self.cmd_seq += 1;
        self.sent[(self.cmd_seq % 16) as usize] = (self.cmd_seq, self.frame.t_ns);
        DriveCommand::new(
            self.cmd_seq,
            now_ns.max(self.frame.t_ns),
            u,
            enable,
            code,
            self.frame.seq,
            self.frame.t_ns,
        )
    }

    /// The loop latency the budget checks for the frame in hand at `now_ns`, on the scale the
    /// margin analysis uses (a command's age when it starts to act): the largest of the frame's
    /// age at use, the end-to-end latency the drive reported for the last command it applied,
    /// and the age of the command the drive held (which in steady state is one period older
    /// than its latency, so one period is taken off). A controller that woke late reads the
    /// time the drive held a stale force; a late I/O process, the age of its frames.
    fn loop_latency_ns(&self, now_ns: u64) -> u64 {
        let period_ns = self.period_ns;
        let age = now_ns.saturating_sub(self.frame.t_ns);
        let held = self.frame.held_cmd_age_ns.saturating_sub(period_ns);
        age.max(self.last_e2e_ns).max(held)
    }

    /// Whether the loop the jitter budget guards is closed: the axis under a law and the drive,
    /// by its newest frame, enabled (applying our forces). Before the drive follows an enable,
    /// or once it brakes on its own, no force of ours acts: a late cycle then risks nothing.
    fn loop_closed(&self) -> bool {
        matches!(
            self.state,
            AxisState::Moving | AxisState::Holding | AxisState::Stopping
        ) && self.have_frame
            && DriveStatus(self.frame.drive_status).contains(DriveStatus::ENABLED)
    }

    /// Acts on a budget verdict: a breach degrades acceleration feedback or stops the axis.
    fn on_budget(&mut self, verdict: Verdict) {
        match verdict {
            Verdict::Ok => {}
            Verdict::Degrade(b) => {
                let (k, v, l) = Self::breach_event(b);
                self.degrade(k, v, l);
            }
            Verdict::Stop(b) => {
                let (k, v, l) = Self::breach_event(b);
                if self.state != AxisState::Stopping {
                    self.begin_stop(false, k, v, l);
                }
            }
        }
    }

    /// Runs the cycle on the inputs fed since [`AxisController::begin_cycle`].
    pub fn cycle(&mut self, timing: &CycleTiming) -> CycleOutput<'_> {
        // The cycle number counts skipped periods: it is the sample grid's index, as time.
        self.cycle += 1 + timing.missed as u64;
        self.now_ns = timing.now_ns;
        self.deadline_misses = self.deadline_misses.saturating_add(timing.missed);
        let supervised = self.loop_closed();
        // Deadlines skipped count one by one, on every cycle, fresh frame or not: a 50 ms
        // stall is 50 misses in a row.
        if supervised {
            let v = self.budget.on_cycle(timing.missed);
            self.on_budget(v);
        }
        let fresh = self.have_frame && self.frame.seq != self.used_frame_seq;
        let age_ns = if self.have_frame {
            timing.now_ns.saturating_sub(self.frame.t_ns)
        } else {
            0
        };
        let mut command = None;
        let mut u = self.last_force;
        let mut checked_latency_ns = 0;
        let mut acted = false;

        if self.have_frame && (!fresh || age_ns > self.cfg.sensor_stale_ns) {
            self.stale_cycles += 1;
            if self.stale_cycles == 1 {
                self.event(
                    EventKind::SensorStale,
                    age_ns as f64,
                    self.cfg.sensor_stale_ns as f64,
                );
            }
            if self.stale_cycles >= self.cfg.max_stale_cycles
                && !matches!(self.state, AxisState::Idle | AxisState::Fault)
            {
                self.fault(EventKind::SensorStale, age_ns as f64);
            }
            // The plan plays on the clock whether or not this cycle could act on it.
            self.next_reference(timing.sample_ns);
            if self.state == AxisState::Fault {
                // A controller that has given up keeps telling the drive so, fresh frames or
                // not: a drive frozen meanwhile reads a disable when it wakes, not a silence
                // that trips its watchdog.
                u = 0.0;
                self.last_force = 0.0;
                let code = LawCode::from(self.law.kind());
                command = Some(self.next_command(timing.now_ns, 0.0, false, code));
            }
        } else if self.have_frame {
            acted = true;
            self.stale_cycles = 0;
            self.used_frame_seq = self.frame.seq;
            self.e2e_of_last_applied();
            let status = DriveStatus(self.frame.drive_status);
            let faults = FaultFlags(self.frame.fault);
            let running = !matches!(self.state, AxisState::Idle | AxisState::Fault);
            // The drive follows an enable within a few of its cycles; one that stays off while
            // commanded on, or that reports its watchdog, has stopped obeying us.
            if running && !status.contains(DriveStatus::ENABLED) {
                self.not_enabled_cycles += 1;
            } else {
                self.not_enabled_cycles = 0;
            }
            if running
                && (status.contains(DriveStatus::WATCHDOG_TRIPPED)
                    || self.not_enabled_cycles > DRIVE_ENABLE_CYCLES)
            {
                self.fault(EventKind::DriveWatchdog, self.frame.drive_status as f64);
            }
            if faults.contains(FaultFlags::ENCODER) && running {
                self.fault(EventKind::EncoderFault, self.frame.fault as f64);
            }
            if faults.contains(FaultFlags::DRIVE) && running {
                self.fault(EventKind::DriveFault, self.frame.fault as f64);
            }

            // Frames can be lost: difference over the real sample interval.
            let period_ns = self.period_ns;
            let periods = if self.used_frame_t_ns == 0 {
                1
            } else {
                ((self.frame.t_ns.saturating_sub(self.used_frame_t_ns) + period_ns / 2) / period_ns)
                    .clamp(1, u32::MAX as u64) as u32
            };
            self.used_frame_t_ns = self.frame.t_ns;
            let v1 = self.velocity.update_after(
                self.frame.x1,
                self.frame.v1,
                self.frame.v1_valid(),
                periods,
            );
            self.last_v1 = v1;
            // Idle, nothing is tracked: the reference shows where the axis is.
            if self.state == AxisState::Idle {
                self.hold = at_rest(self.frame.x1);
            }
            // The reference of the instant the measurement was sampled: error and feedback
            // compare like with like even when the frame is a sample late.
            let r = self.next_reference(self.frame.t_ns);
            let stuck = self.plausibility_checks(&r);
            // An accelerometer fault is never fed back: hand over before this cycle's law step.
            match (faults.contains(FaultFlags::ACCELEROMETER), stuck) {
                (true, _) => self.accel_fault(self.frame.fault as f64, 0.0),
                (false, Some(cycles)) => self.accel_fault(cycles as f64, ACCEL_STUCK_CYCLES as f64),
                (false, None) => self.accel_fault_reported = false,
            }
            if self.loop_closed() {
                checked_latency_ns = self.loop_latency_ns(timing.now_ns);
                let v = self.budget.check(checked_latency_ns, self.law.kind());
                self.on_budget(v);
            }
            let enable = self.enabled && self.state != AxisState::Fault;
            u = if enable {
                let reference = Reference {
                    x1: r.x1,
                    v1: r.v1,
                    a1: r.a1,
                };
                let m = Measurement {
                    x1: self.frame.x1,
                    v1,
                    a2: self.frame.a2,
                };
                let limit = self.cfg.limits.force_limit / (1.0 + Limits::FORCE_TOLERANCE);
                let raw = self.law.step(&reference, &m);
                if raw.is_finite() {
                    raw.clamp(-limit, limit)
                } else {
                    0.0
                }
            } else {
                0.0
            };
            self.last_force = u;
            let code = if self.state == AxisState::Stopping {
                LawCode::StopRamp
            } else {
                LawCode::from(self.law.kind())
            };
            command = Some(self.next_command(timing.now_ns, u, enable, code));
        }

        self.outbox.report_dropped(self.now_ns, self.cycle);
        self.telemetry_seq += 1;
        let f = &self.frame;
        let telemetry = Telemetry {
            seq: self.telemetry_seq,
            t_ns: timing.now_ns,
            cycle: self.cycle,
            x1: f.x1,
            v1_est: self.last_v1,
            a2: f.a2,
            laser: f.laser,
            x2_true: f.x2_true,
            v2_true: f.v2_true,
            x1_ref: self.reference.x1,
            v1_ref: self.reference.v1,
            a1_ref: self.reference.a1,
            x2_ref: self.reference.x2,
            u,
            wake_latency_ns: timing.woke_ns.saturating_sub(timing.scheduled_ns),
            compute_ns: 0,
            period_ns: if timing.previous_woke_ns == 0 {
                0
            } else {
                timing.woke_ns.saturating_sub(timing.previous_woke_ns)
            },
            sensor_age_ns: age_ns,
            e2e_ns: self.last_e2e_ns,
            held_cmd_age_ns: f.held_cmd_age_ns,
            loop_latency_ns: checked_latency_ns,
            sample_ns: self.reference_t_ns,
            plan_id: self.active.plan_id,
            plan_index: self.current_index as u32,
            deadline_misses: self.deadline_misses,
            events: self.outbox.events_total(),
            rejected_frames: self.frame_gate.rejects.total().min(u32::MAX as u64) as u32,
            drive_status: f.drive_status,
            law: if self.state == AxisState::Stopping {
                LawCode::StopRamp.code()
            } else {
                LawCode::from(self.law.kind()).code()
            },
            axis_state: self.state.code(),
            laser_valid: f.laser_valid,
            truth_valid: f.truth_valid,
            fresh: u8::from(acted),
            axis: 0,
        };
        CycleOutput {
            command,
            telemetry,
            events: self.outbox.events(),
            replies: self.outbox.replies(),
        }
    }
}
