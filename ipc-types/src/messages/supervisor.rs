//! Launcher -> trajectory process and back: [`SupervisorCommand`] and [`SupervisorReply`].
//!
//! Owns the command and reply layouts and their validation. It must not decide how the
//! trajectory process executes a command.

use super::{
    check_flag, check_nonzero, check_reserved, check_seq, flag, LawCode, Limits, Message, Reject,
    ReplyReason,
};
use iceoryx2::prelude::ZeroCopySend;

/// A supervisor command, as typed data; [`SupervisorCommand`] is its wire form.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SupervisorCommandKind {
    /// Run `cycles` move cycles (out and back), 1 ..= u32::MAX.
    StartCycles { cycles: u32 },
    /// Controlled stop now.
    Stop,
    /// Finish the current move, then hold.
    Hold,
    /// Switch the tracking law before the next move.
    SetLaw { law: LawCode },
    /// Stop, then exit the trajectory process cleanly.
    Shutdown,
    /// Clear the controller's latched stop or fault (forwarded as its Reset); the next
    /// StartCycles enables the drive again.
    Reset,
    /// Take the power stage off now (forwarded as the controller's Disable): the drive makes
    /// its own quick stop to standstill, then removes torque and engages the brake.
    Disable,
}

impl SupervisorCommandKind {
    pub const START_CYCLES: u32 = 1;
    pub const STOP: u32 = 2;
    pub const HOLD: u32 = 3;
    pub const SET_LAW: u32 = 4;
    pub const SHUTDOWN: u32 = 5;
    pub const RESET: u32 = 6;
    pub const DISABLE: u32 = 7;

    pub fn code(self) -> u32 {
        match self {
            SupervisorCommandKind::StartCycles { .. } => Self::START_CYCLES,
            SupervisorCommandKind::Stop => Self::STOP,
            SupervisorCommandKind::Hold => Self::HOLD,
            SupervisorCommandKind::SetLaw { .. } => Self::SET_LAW,
            SupervisorCommandKind::Shutdown => Self::SHUTDOWN,
            SupervisorCommandKind::Reset => Self::RESET,
            SupervisorCommandKind::Disable => Self::DISABLE,
        }
    }
}

/// Wire form of a [`SupervisorCommandKind`] with its request id.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("flexaxis::SupervisorCommand/1")]
pub struct SupervisorCommand {
    /// Strictly increasing from 1.
    pub seq: u64,
    /// CLOCK_MONOTONIC ns when the command was made.
    pub t_ns: u64,
    /// Non-zero id the reply echoes.
    pub request_id: u64,
    /// Cycles of a StartCycles, else 0.
    pub cycles: u32,
    /// Kind code, `SupervisorCommandKind::START_CYCLES ..= DISABLE`.
    pub kind: u32,
    /// [`LawCode`] of a SetLaw, else 0.
    pub law: u8,
    /// Zero.
    pub _reserved: [u8; 7],
}

impl SupervisorCommand {
    pub fn new(seq: u64, t_ns: u64, request_id: u64, kind: SupervisorCommandKind) -> Self {
        let (cycles, law) = match kind {
            SupervisorCommandKind::StartCycles { cycles } => (cycles, 0),
            SupervisorCommandKind::SetLaw { law } => (0, law.code()),
            _ => (0, 0),
        };
        Self {
            seq,
            t_ns,
            request_id,
            cycles,
            kind: kind.code(),
            law,
            _reserved: [0; 7],
        }
    }

    pub fn kind(&self) -> Result<SupervisorCommandKind, Reject> {
        Ok(match self.kind {
            SupervisorCommandKind::START_CYCLES => {
                check_nonzero("cycles", self.cycles as u64)?;
                SupervisorCommandKind::StartCycles {
                    cycles: self.cycles,
                }
            }
            SupervisorCommandKind::STOP => SupervisorCommandKind::Stop,
            SupervisorCommandKind::HOLD => SupervisorCommandKind::Hold,
            SupervisorCommandKind::SET_LAW => {
                let law = LawCode::from_code("law", self.law)?;
                if law == LawCode::StopRamp {
                    return Err(Reject::BadEnum {
                        field: "law",
                        value: self.law as u32,
                    });
                }
                SupervisorCommandKind::SetLaw { law }
            }
            SupervisorCommandKind::SHUTDOWN => SupervisorCommandKind::Shutdown,
            SupervisorCommandKind::RESET => SupervisorCommandKind::Reset,
            SupervisorCommandKind::DISABLE => SupervisorCommandKind::Disable,
            v => {
                return Err(Reject::BadEnum {
                    field: "kind",
                    value: v,
                })
            }
        })
    }
}

unsafe impl Message for SupervisorCommand {
    const NAME: &'static str = "supervisor_command";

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
        if !matches!(kind, SupervisorCommandKind::StartCycles { .. }) && self.cycles != 0 {
            return Err(Reject::BadCount {
                field: "cycles",
                value: self.cycles as u64,
                limit: 0,
            });
        }
        if !matches!(kind, SupervisorCommandKind::SetLaw { .. }) && self.law != 0 {
            return Err(Reject::BadEnum {
                field: "law",
                value: self.law as u32,
            });
        }
        check_reserved("_reserved", &self._reserved)?;
        Ok(())
    }
}

/// The trajectory process's answer to one supervisor command.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("flexaxis::SupervisorReply/1")]
pub struct SupervisorReply {
    /// Strictly increasing from 1.
    pub seq: u64,
    /// CLOCK_MONOTONIC ns when the reply was made.
    pub t_ns: u64,
    /// `request_id` of the command answered.
    pub request_id: u64,
    /// Move cycles completed so far.
    pub cycles_done: u32,
    /// [`ReplyReason`] code.
    pub reason: u32,
    /// 1 accepted (exactly when `reason` is Ok), 0 refused.
    pub accepted: u8,
    /// Zero.
    pub _reserved: [u8; 7],
}

impl SupervisorReply {
    pub fn new(
        seq: u64,
        t_ns: u64,
        request_id: u64,
        reason: ReplyReason,
        cycles_done: u32,
    ) -> Self {
        Self {
            seq,
            t_ns,
            request_id,
            cycles_done,
            reason: reason.code(),
            accepted: flag(reason == ReplyReason::Ok),
            _reserved: [0; 7],
        }
    }

    pub fn reason(&self) -> Result<ReplyReason, Reject> {
        ReplyReason::from_code("reason", self.reason)
    }

    pub fn accepted(&self) -> bool {
        self.accepted == 1
    }
}

unsafe impl Message for SupervisorReply {
    const NAME: &'static str = "supervisor_reply";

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
        check_reserved("_reserved", &self._reserved)?;
        Ok(())
    }
}
