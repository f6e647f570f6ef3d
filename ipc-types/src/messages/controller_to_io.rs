//! Controller -> I/O process: the [`DriveCommand`] computed from one sensor frame.
//!
//! Owns the command layout and its validation. It must not decide what the drive does when
//! commands stop arriving (that is the drive watchdog in the I/O service).

use super::{
    check_abs, check_causal, check_flag, check_reserved, check_seq, flag, LawCode, Limits, Message,
    Reject,
};
use iceoryx2::prelude::ZeroCopySend;

/// The force to apply from now until the next command.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("flexaxis::DriveCommand/1")]
pub struct DriveCommand {
    /// Strictly increasing from 1.
    pub seq: u64,
    /// CLOCK_MONOTONIC ns when the controller produced the command.
    pub t_ns: u64,
    /// Force to apply, N; |force| <= the drive's force limit.
    pub force: f64,
    /// `seq` of the sensor frame the force was computed from.
    pub sensor_seq: u64,
    /// `t_ns` (sample instant) of that frame.
    pub sensor_t_ns: u64,
    /// 1: apply `force`; 0: disable the power stage.
    pub enable: u8,
    /// [`LawCode`] of the law that computed `force`.
    pub law: u8,
    /// Zero.
    pub _reserved: [u8; 6],
}

impl DriveCommand {
    pub fn new(
        seq: u64,
        t_ns: u64,
        force: f64,
        enable: bool,
        law: LawCode,
        sensor_seq: u64,
        sensor_t_ns: u64,
    ) -> Self {
        Self {
            seq,
            t_ns,
            force,
            sensor_seq,
            sensor_t_ns,
            enable: flag(enable),
            law: law.code(),
            _reserved: [0; 6],
        }
    }

    pub fn enabled(&self) -> bool {
        self.enable == 1
    }

    /// The law code; call after [`Message::validate`] succeeded, or handle the error.
    pub fn law(&self) -> Result<LawCode, Reject> {
        LawCode::from_code("law", self.law)
    }
}

unsafe impl Message for DriveCommand {
    const NAME: &'static str = "drive_command";

    fn seq(&self) -> u64 {
        self.seq
    }

    fn t_ns(&self) -> u64 {
        self.t_ns
    }

    fn validate(&self, last_seq: u64, limits: &Limits) -> Result<(), Reject> {
        check_seq(self.seq, last_seq)?;
        check_abs("force", self.force, limits.force_limit)?;
        check_flag("enable", self.enable)?;
        self.law()?;
        check_causal("t_ns", self.t_ns, self.sensor_t_ns)?;
        check_reserved("_reserved", &self._reserved)?;
        Ok(())
    }
}
