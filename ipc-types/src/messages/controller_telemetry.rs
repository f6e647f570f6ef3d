//! Controller -> recorder and supervisor: one [`Telemetry`] record per control cycle.
//!
//! Owns the record layout, the axis state codes and the record's validation. It must not
//! compute metrics (the trajectory crate does, from recorded telemetry).

use super::{
    check_abs, check_finite, check_flag, check_range, check_seq, LawCode, Limits, Message, Reject,
};
use iceoryx2::prelude::ZeroCopySend;

/// State of the axis state machine (wire code `u8`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum AxisState {
    /// Enabled, no plan, holding nothing in particular (power stage may be off).
    Idle = 0,
    /// Tracking a plan.
    Moving = 1,
    /// Holding the last reference position.
    Holding = 2,
    /// Running with a degraded budget or sensor (still controlling).
    Degraded = 3,
    /// Ramping to standstill.
    Stopping = 4,
    /// Stopped after a controlled stop; needs Reset.
    Stopped = 5,
    /// Latched fault, power stage off; needs Reset.
    Fault = 6,
}

impl AxisState {
    pub fn from_code(field: &'static str, v: u8) -> Result<Self, Reject> {
        Ok(match v {
            0 => AxisState::Idle,
            1 => AxisState::Moving,
            2 => AxisState::Holding,
            3 => AxisState::Degraded,
            4 => AxisState::Stopping,
            5 => AxisState::Stopped,
            6 => AxisState::Fault,
            _ => {
                return Err(Reject::BadEnum {
                    field,
                    value: v as u32,
                })
            }
        })
    }

    pub fn code(self) -> u8 {
        self as u8
    }

    pub fn name(self) -> &'static str {
        match self {
            AxisState::Idle => "idle",
            AxisState::Moving => "moving",
            AxisState::Holding => "holding",
            AxisState::Degraded => "degraded",
            AxisState::Stopping => "stopping",
            AxisState::Stopped => "stopped",
            AxisState::Fault => "fault",
        }
    }
}

/// What the controller measured, referenced, commanded and how long it took, in one cycle.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("flexaxis::Telemetry/3")]
pub struct Telemetry {
    /// Strictly increasing from 1.
    pub seq: u64,
    /// CLOCK_MONOTONIC ns when the record was produced (after the command was sent).
    pub t_ns: u64,
    /// Control cycle counter, from 0 at the loop start (counts missed periods too).
    pub cycle: u64,
    /// Measured motor position, m.
    pub x1: f64,
    /// Estimated motor velocity, m/s.
    pub v1_est: f64,
    /// Measured load acceleration, m/s^2.
    pub a2: f64,
    /// Laser load position, m (0 when `laser_valid` is 0).
    pub laser: f64,
    /// True load position copied from the frame when `truth_valid` (else 0), m.
    pub x2_true: f64,
    /// True load velocity copied from the frame when `truth_valid` (else 0), m/s.
    pub v2_true: f64,
    /// Motor position reference, m.
    pub x1_ref: f64,
    /// Motor velocity reference, m/s.
    pub v1_ref: f64,
    /// Motor acceleration reference, m/s^2.
    pub a1_ref: f64,
    /// Load position reference, m.
    pub x2_ref: f64,
    /// Commanded force, N.
    pub u: f64,
    /// Wake-up instant minus scheduled instant, ns.
    pub wake_latency_ns: u64,
    /// Time from wake-up to the command being sent, ns.
    pub compute_ns: u64,
    /// Time since the previous wake-up, ns.
    pub period_ns: u64,
    /// Wake-up instant minus the sensor frame's sample instant, ns.
    pub sensor_age_ns: u64,
    /// End-to-end latency of the last command the drive applied: applied minus the sample
    /// instant it was computed from, ns (as the drive reported it).
    pub e2e_ns: u64,
    /// The drive's held-command age of the frame used ([`super::SensorFrame::held_cmd_age_ns`]),
    /// ns.
    pub held_cmd_age_ns: u64,
    /// The loop latency the jitter budget checked this cycle, ns (0: not checked): the largest
    /// of the frame's age at use, `e2e_ns` and `held_cmd_age_ns` minus one sample period.
    pub loop_latency_ns: u64,
    /// CLOCK_MONOTONIC ns of the sample instant the reference belongs to: the frame's on a
    /// cycle that acted on a fresh frame, the deadline's otherwise (the plan is played on this
    /// clock).
    pub sample_ns: u64,
    /// Plan being tracked (0: none).
    pub plan_id: u32,
    /// Index of the reference sample used.
    pub plan_index: u32,
    /// Periods missed since the loop started.
    pub deadline_misses: u32,
    /// Events raised since the loop started.
    pub events: u32,
    /// Sensor frames rejected since the loop started.
    pub rejected_frames: u32,
    /// [`super::DriveStatus`] bits of the frame used.
    pub drive_status: u32,
    /// [`LawCode`] in use.
    pub law: u8,
    /// [`AxisState`] code.
    pub axis_state: u8,
    /// 1 if `laser` is valid.
    pub laser_valid: u8,
    /// 1 if `x2_true`, `v2_true` are valid.
    pub truth_valid: u8,
    /// 1 if this cycle acted on a fresh frame: the measurements and the reference belong to the
    /// same sample instant (0: a stale cycle; the reference is the deadline's, the measurements
    /// an older frame's).
    pub fresh: u8,
    /// Index of the machine axis this record is of (0 for a single axis): the controller
    /// publishes one record per axis per cycle.
    pub axis: u8,
}

impl Telemetry {
    pub fn law(&self) -> Result<LawCode, Reject> {
        LawCode::from_code("law", self.law)
    }

    pub fn axis_state(&self) -> Result<AxisState, Reject> {
        AxisState::from_code("axis_state", self.axis_state)
    }
}

unsafe impl Message for Telemetry {
    const NAME: &'static str = "telemetry";

    fn seq(&self) -> u64 {
        self.seq
    }

    fn t_ns(&self) -> u64 {
        self.t_ns
    }

    fn validate(&self, last_seq: u64, limits: &Limits) -> Result<(), Reject> {
        check_seq(self.seq, last_seq)?;
        // Measurements and estimates: the recorder must see a diverging axis, so only
        // finiteness is required of them.
        check_finite("x1", self.x1)?;
        check_finite("v1_est", self.v1_est)?;
        check_finite("a2", self.a2)?;
        check_finite("laser", self.laser)?;
        check_finite("x2_true", self.x2_true)?;
        check_finite("v2_true", self.v2_true)?;
        let (pmin, pmax) = (limits.position_min, limits.position_max);
        check_range("x1_ref", self.x1_ref, pmin, pmax)?;
        check_abs("v1_ref", self.v1_ref, limits.speed_max)?;
        check_abs("a1_ref", self.a1_ref, limits.accel_max)?;
        check_range("x2_ref", self.x2_ref, pmin, pmax)?;
        check_abs("u", self.u, limits.force_limit)?;
        self.law()?;
        self.axis_state()?;
        check_flag("laser_valid", self.laser_valid)?;
        check_flag("truth_valid", self.truth_valid)?;
        check_flag("fresh", self.fresh)?;
        super::check_bits(
            "drive_status",
            self.drive_status,
            super::DriveStatus::DEFINED,
        )?;
        Ok(())
    }
}
