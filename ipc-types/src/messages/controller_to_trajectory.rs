//! Controller -> trajectory process: the [`ControlReply`] to each [`ControlRequest`].
//!
//! Owns the reply layout, the reason codes and their validation. It must not decide which
//! requests are accepted (the controller's state machine does).
//!
//! [`ControlRequest`]: super::ControlRequest

use super::{
    check_flag, check_nonzero, check_reserved, check_seq, flag, AxisState, Limits, Message, Reject,
};
use iceoryx2::prelude::ZeroCopySend;

/// Why a request was accepted or refused (wire code `u32`, shared by supervisor replies).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum ReplyReason {
    /// Accepted.
    Ok = 0,
    /// Not allowed in the current state (e.g. SetLaw while moving).
    BadState = 1,
    /// The plan named by StartPlan was not (completely) received.
    UnknownPlan = 2,
    /// The plan was received but is inconsistent (gaps, wrong dt, start far from the axis).
    PlanInvalid = 3,
    /// A move is running.
    Busy = 4,
    /// A latched fault must be reset first.
    Faulted = 5,
    /// The request itself failed validation.
    BadRequest = 6,
    /// The peer did not answer in time (set by the requester, never sent by the controller).
    Timeout = 7,
}

impl ReplyReason {
    pub fn from_code(field: &'static str, v: u32) -> Result<Self, Reject> {
        Ok(match v {
            0 => ReplyReason::Ok,
            1 => ReplyReason::BadState,
            2 => ReplyReason::UnknownPlan,
            3 => ReplyReason::PlanInvalid,
            4 => ReplyReason::Busy,
            5 => ReplyReason::Faulted,
            6 => ReplyReason::BadRequest,
            7 => ReplyReason::Timeout,
            _ => return Err(Reject::BadEnum { field, value: v }),
        })
    }

    pub fn code(self) -> u32 {
        self as u32
    }
}

/// The answer to one control request; `accepted` is 1 exactly when `reason` is Ok.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("flexaxis::ControlReply/1")]
pub struct ControlReply {
    /// Strictly increasing from 1.
    pub seq: u64,
    /// CLOCK_MONOTONIC ns when the reply was made.
    pub t_ns: u64,
    /// `request_id` of the request answered.
    pub request_id: u64,
    /// [`ReplyReason`] code.
    pub reason: u32,
    /// 1 accepted, 0 refused.
    pub accepted: u8,
    /// [`AxisState`] code after handling the request.
    pub axis_state: u8,
    /// Zero.
    pub _reserved: [u8; 2],
}

impl ControlReply {
    pub fn new(
        seq: u64,
        t_ns: u64,
        request_id: u64,
        reason: ReplyReason,
        state: AxisState,
    ) -> Self {
        Self {
            seq,
            t_ns,
            request_id,
            reason: reason.code(),
            accepted: flag(reason == ReplyReason::Ok),
            axis_state: state.code(),
            _reserved: [0; 2],
        }
    }

    pub fn reason(&self) -> Result<ReplyReason, Reject> {
        ReplyReason::from_code("reason", self.reason)
    }

    pub fn accepted(&self) -> bool {
        self.accepted == 1
    }
}

unsafe impl Message for ControlReply {
    const NAME: &'static str = "control_reply";

    fn seq(&self) -> u64 {
        self.seq
    }

    fn t_ns(&self) -> u64 {
        self.t_ns
    }

    fn validate(&self, last_seq: u64, _limits: &Limits) -> Result<(), Reject> {
        check_seq(self.seq, last_seq)?;
        check_nonzero("request_id", self.request_id)?;
        let reason = self.reason()?;
        let accepted = check_flag("accepted", self.accepted)?;
        if accepted != (reason == ReplyReason::Ok) {
            return Err(Reject::BadEnum {
                field: "accepted",
                value: self.accepted as u32,
            });
        }
        AxisState::from_code("axis_state", self.axis_state)?;
        check_reserved("_reserved", &self._reserved)?;
        Ok(())
    }
}
