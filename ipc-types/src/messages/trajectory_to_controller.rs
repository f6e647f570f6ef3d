//! Trajectory process -> controller: plans, sent as [`PlanChunk`]s, and [`ControlRequest`]s.
//!
//! Owns the chunk and request layouts and their per-message validation. It must not assemble
//! plans (ordering and completeness of the chunks of one plan are the controller's job) nor
//! decide whether a request is allowed in the axis's current state.

use super::{
    check_flag, check_nonzero, check_range, check_reserved, check_seq, LawCode, Limits, Message,
    Reject,
};
use crate::params::MoveMode;
use iceoryx2::prelude::ZeroCopySend;

/// Reference samples per chunk.
pub const PLAN_CHUNK_LEN: usize = 64;
/// Longest plan, samples: 65.536 s at 1 kHz (the controller preallocates this many).
pub const PLAN_LEN_MAX: u32 = 65_536;

/// One reference sample at t = t0 + index * dt.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("flexaxis::RefPoint/1")]
pub struct RefPoint {
    /// Motor position reference x1_ref, m.
    pub x1: f64,
    /// Motor velocity reference x1'_ref, m/s.
    pub v1: f64,
    /// Motor acceleration reference x1''_ref, m/s^2.
    pub a1: f64,
    /// Load position reference x2_ref, m.
    pub x2: f64,
}

/// Whether the plan's profile is the motor's or the load's (wire code `u8`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum PlanMode {
    Motor = 0,
    Load = 1,
}

impl PlanMode {
    pub fn from_code(field: &'static str, v: u8) -> Result<Self, Reject> {
        match v {
            0 => Ok(PlanMode::Motor),
            1 => Ok(PlanMode::Load),
            _ => Err(Reject::BadEnum {
                field,
                value: v as u32,
            }),
        }
    }
}

impl From<MoveMode> for PlanMode {
    fn from(m: MoveMode) -> Self {
        match m {
            MoveMode::Motor => PlanMode::Motor,
            MoveMode::Load => PlanMode::Load,
        }
    }
}

impl From<PlanMode> for MoveMode {
    fn from(m: PlanMode) -> Self {
        match m {
            PlanMode::Motor => MoveMode::Motor,
            PlanMode::Load => MoveMode::Load,
        }
    }
}

/// Samples `first_index .. first_index + count` of plan `plan_id`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("flexaxis::PlanChunk/2")]
pub struct PlanChunk {
    /// Strictly increasing from 1 over all chunks of all plans.
    pub seq: u64,
    /// CLOCK_MONOTONIC ns when the chunk was produced.
    pub t_ns: u64,
    /// Sample period of the plan, s.
    pub dt: f64,
    /// Start position of the move, m.
    pub start: f64,
    /// Target position of the move, m.
    pub target: f64,
    /// Non-zero identifier of the plan.
    pub plan_id: u32,
    /// Index of `samples[0]` in the plan.
    pub first_index: u32,
    /// Valid samples in `samples`, 1 ..= [`PLAN_CHUNK_LEN`].
    pub count: u32,
    /// Samples in the whole plan, 1 ..= `Limits::plan_len_max`.
    pub total_len: u32,
    /// [`PlanMode`] code.
    pub mode: u8,
    /// 1 on the chunk holding the plan's last sample, else 0.
    pub last: u8,
    /// Index of the machine axis whose plan this is (0 for a single axis): the receiver
    /// refuses an index beyond its axes.
    pub axis: u8,
    /// Zero.
    pub _reserved: [u8; 5],
    /// `samples[..count]` are valid; the rest are ignored (writers zero them).
    pub samples: [RefPoint; PLAN_CHUNK_LEN],
}

impl Default for PlanChunk {
    fn default() -> Self {
        Self {
            seq: 0,
            t_ns: 0,
            dt: 0.0,
            start: 0.0,
            target: 0.0,
            plan_id: 0,
            first_index: 0,
            count: 0,
            total_len: 0,
            mode: 0,
            last: 0,
            axis: 0,
            _reserved: [0; 5],
            samples: [RefPoint::default(); PLAN_CHUNK_LEN],
        }
    }
}

impl PlanChunk {
    pub fn mode(&self) -> Result<PlanMode, Reject> {
        PlanMode::from_code("mode", self.mode)
    }

    pub fn is_last(&self) -> bool {
        self.last == 1
    }

    /// The valid samples (clamped to the array, so safe before validation too).
    pub fn valid_samples(&self) -> &[RefPoint] {
        &self.samples[..(self.count as usize).min(PLAN_CHUNK_LEN)]
    }
}

fn check_sample(index: u32, field: &'static str, v: f64, min: f64, max: f64) -> Result<(), Reject> {
    check_range(field, v, min, max).map_err(|e| match e {
        Reject::OutOfRange { value, limit, .. } => Reject::SampleOutOfRange {
            index,
            field,
            value,
            limit,
        },
        _ => Reject::SampleNonFinite { index, field },
    })
}

unsafe impl Message for PlanChunk {
    const NAME: &'static str = "plan_chunk";

    fn seq(&self) -> u64 {
        self.seq
    }

    fn t_ns(&self) -> u64 {
        self.t_ns
    }

    fn validate(&self, last_seq: u64, limits: &Limits) -> Result<(), Reject> {
        check_seq(self.seq, last_seq)?;
        check_nonzero("plan_id", self.plan_id as u64)?;
        self.mode()?;
        let last = check_flag("last", self.last)?;
        if self.count == 0 || self.count as usize > PLAN_CHUNK_LEN {
            return Err(Reject::BadCount {
                field: "count",
                value: self.count as u64,
                limit: PLAN_CHUNK_LEN as u64,
            });
        }
        if self.total_len == 0 || self.total_len > limits.plan_len_max {
            return Err(Reject::BadCount {
                field: "total_len",
                value: self.total_len as u64,
                limit: limits.plan_len_max as u64,
            });
        }
        let end = self.first_index as u64 + self.count as u64;
        if end > self.total_len as u64 {
            return Err(Reject::BadCount {
                field: "first_index",
                value: self.first_index as u64,
                limit: (self.total_len as u64).saturating_sub(self.count as u64),
            });
        }
        if last != (end == self.total_len as u64) {
            return Err(Reject::BadCount {
                field: "last",
                value: end,
                limit: self.total_len as u64,
            });
        }
        check_range("dt", self.dt, limits.plan_dt_min, limits.plan_dt_max)?;
        check_range(
            "start",
            self.start,
            limits.position_min,
            limits.position_max,
        )?;
        check_range(
            "target",
            self.target,
            limits.position_min,
            limits.position_max,
        )?;
        check_reserved("_reserved", &self._reserved)?;
        let (pmin, pmax) = (limits.position_min, limits.position_max);
        for (i, s) in self.valid_samples().iter().enumerate() {
            let i = i as u32;
            check_sample(i, "x1", s.x1, pmin, pmax)?;
            check_sample(i, "v1", s.v1, -limits.speed_max, limits.speed_max)?;
            check_sample(i, "a1", s.a1, -limits.accel_max, limits.accel_max)?;
            check_sample(i, "x2", s.x2, pmin, pmax)?;
        }
        Ok(())
    }
}

/// A request to the controller, as typed data; [`ControlRequest`] is its wire form.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ControlRequestKind {
    /// Run the fully received plan `plan_id` from its first sample.
    StartPlan { plan_id: u32 },
    /// Switch the tracking law (only when not moving).
    SetLaw { law: LawCode },
    /// Hold the current reference position.
    Hold,
    /// Controlled stop: ramp to standstill, then hold with the power stage enabled.
    Stop,
    /// Clear a latched fault or stop.
    Reset,
    /// Enable the power stage.
    Enable,
    /// Disable the power stage.
    Disable,
}

impl ControlRequestKind {
    pub const START_PLAN: u32 = 1;
    pub const SET_LAW: u32 = 2;
    pub const HOLD: u32 = 3;
    pub const STOP: u32 = 4;
    pub const RESET: u32 = 5;
    pub const ENABLE: u32 = 6;
    pub const DISABLE: u32 = 7;

    pub fn code(self) -> u32 {
        match self {
            ControlRequestKind::StartPlan { .. } => Self::START_PLAN,
            ControlRequestKind::SetLaw { .. } => Self::SET_LAW,
            ControlRequestKind::Hold => Self::HOLD,
            ControlRequestKind::Stop => Self::STOP,
            ControlRequestKind::Reset => Self::RESET,
            ControlRequestKind::Enable => Self::ENABLE,
            ControlRequestKind::Disable => Self::DISABLE,
        }
    }
}

/// Wire form of a [`ControlRequestKind`] with its request id.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("flexaxis::ControlRequest/1")]
pub struct ControlRequest {
    /// Strictly increasing from 1.
    pub seq: u64,
    /// CLOCK_MONOTONIC ns when the request was made.
    pub t_ns: u64,
    /// Non-zero id the reply echoes.
    pub request_id: u64,
    /// Plan of a StartPlan, else 0.
    pub plan_id: u32,
    /// Kind code, `ControlRequestKind::START_PLAN ..= DISABLE`.
    pub kind: u32,
    /// [`LawCode`] of a SetLaw (Accfb or Industrial), else 0.
    pub law: u8,
    /// Zero.
    pub _reserved: [u8; 7],
}

impl ControlRequest {
    pub fn new(seq: u64, t_ns: u64, request_id: u64, kind: ControlRequestKind) -> Self {
        let (plan_id, law) = match kind {
            ControlRequestKind::StartPlan { plan_id } => (plan_id, 0),
            ControlRequestKind::SetLaw { law } => (0, law.code()),
            _ => (0, 0),
        };
        Self {
            seq,
            t_ns,
            request_id,
            plan_id,
            kind: kind.code(),
            law,
            _reserved: [0; 7],
        }
    }

    /// Decodes the kind and its fields.
    pub fn kind(&self) -> Result<ControlRequestKind, Reject> {
        Ok(match self.kind {
            ControlRequestKind::START_PLAN => {
                check_nonzero("plan_id", self.plan_id as u64)?;
                ControlRequestKind::StartPlan {
                    plan_id: self.plan_id,
                }
            }
            ControlRequestKind::SET_LAW => {
                let law = LawCode::from_code("law", self.law)?;
                if law == LawCode::StopRamp {
                    // The stop ramp is entered by Stop, never selected as a law.
                    return Err(Reject::BadEnum {
                        field: "law",
                        value: self.law as u32,
                    });
                }
                ControlRequestKind::SetLaw { law }
            }
            ControlRequestKind::HOLD => ControlRequestKind::Hold,
            ControlRequestKind::STOP => ControlRequestKind::Stop,
            ControlRequestKind::RESET => ControlRequestKind::Reset,
            ControlRequestKind::ENABLE => ControlRequestKind::Enable,
            ControlRequestKind::DISABLE => ControlRequestKind::Disable,
            v => {
                return Err(Reject::BadEnum {
                    field: "kind",
                    value: v,
                })
            }
        })
    }
}

unsafe impl Message for ControlRequest {
    const NAME: &'static str = "control_request";

    fn seq(&self) -> u64 {
        self.seq
    }

    fn t_ns(&self) -> u64 {
        self.t_ns
    }

    fn validate(&self, last_seq: u64, _limits: &Limits) -> Result<(), Reject> {
        check_seq(self.seq, last_seq)?;
        check_nonzero("request_id", self.request_id)?;
        let kind = self.kind()?;
        // Fields a kind does not use must be zero, so a garbled kind code cannot smuggle them.
        if !matches!(kind, ControlRequestKind::StartPlan { .. }) && self.plan_id != 0 {
            return Err(Reject::BadCount {
                field: "plan_id",
                value: self.plan_id as u64,
                limit: 0,
            });
        }
        if !matches!(kind, ControlRequestKind::SetLaw { .. }) && self.law != 0 {
            return Err(Reject::BadEnum {
                field: "law",
                value: self.law as u32,
            });
        }
        check_reserved("_reserved", &self._reserved)?;
        Ok(())
    }
}
