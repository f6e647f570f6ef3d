//! I/O process -> controller: one [`SensorFrame`] per sample instant.
//!
//! Owns the frame layout, the drive status and fault flag sets, and the frame's validation. It
//! must not decide what the controller does with a stale or faulted frame.

use super::{
    check_abs, check_bits, check_causal, check_finite, check_flag, check_range, check_reserved,
    check_seq, flag, Limits, Message, Reject,
};
use iceoryx2::prelude::ZeroCopySend;

/// Drive status bits of [`SensorFrame::drive_status`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DriveStatus(pub u32);

impl DriveStatus {
    /// The power stage is enabled and applies the commanded force.
    pub const ENABLED: u32 = 1 << 0;
    /// No fresh command arrived in time: the drive stopped following commands.
    pub const WATCHDOG_TRIPPED: u32 = 1 << 1;
    /// The drive runs its own quick-stop ramp.
    pub const QUICK_STOPPING: u32 = 1 << 2;
    /// Safe torque off: no force is applied.
    pub const TORQUE_OFF: u32 = 1 << 3;
    /// The commanded force exceeded the force limit and was clipped.
    pub const SATURATED: u32 = 1 << 4;
    /// The drive reports a fault (see [`FaultFlags`]).
    pub const FAULT: u32 = 1 << 5;
    /// Every defined bit.
    pub const DEFINED: u32 = (1 << 6) - 1;

    pub fn contains(self, bit: u32) -> bool {
        self.0 & bit == bit
    }
}

/// Fault bits of [`SensorFrame::fault`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FaultFlags(pub u32);

impl FaultFlags {
    /// Encoder signal lost or implausible.
    pub const ENCODER: u32 = 1 << 0;
    /// Accelerometer signal lost or saturated.
    pub const ACCELEROMETER: u32 = 1 << 1;
    /// Laser sensor failed (not merely out of its window).
    pub const LASER: u32 = 1 << 2;
    /// Power stage fault (overcurrent, overtemperature).
    pub const DRIVE: u32 = 1 << 3;
    /// A stroke end switch was hit.
    pub const STROKE_LIMIT: u32 = 1 << 4;
    /// The drive's command watchdog expired.
    pub const COMMAND_TIMEOUT: u32 = 1 << 5;
    /// Every defined bit.
    pub const DEFINED: u32 = (1 << 6) - 1;

    pub fn contains(self, bit: u32) -> bool {
        self.0 & bit == bit
    }
}

/// What the sensors and the drive reported at one sample instant.
///
/// Writers put 0.0 in float fields whose `*_valid` flag is 0: every float must be finite.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("flexaxis::SensorFrame/2")]
pub struct SensorFrame {
    /// Strictly increasing from 1.
    pub seq: u64,
    /// CLOCK_MONOTONIC ns of the sample instant t_k.
    pub t_ns: u64,
    /// Motor position from the encoder, m.
    pub x1: f64,
    /// Motor (drive) velocity, m/s; meaningful only when `v1_valid` is 1.
    pub v1: f64,
    /// Load acceleration from the accelerometer, m/s^2.
    pub a2: f64,
    /// Load position from the laser, m; meaningful only when `laser_valid` is 1.
    pub laser: f64,
    /// Force the drive applies now, N (after saturation).
    pub applied_force: f64,
    /// `seq` of the command the drive is applying (0: none yet).
    pub last_cmd_seq: u64,
    /// When the controller produced that command (its `t_ns`), ns.
    pub last_cmd_t_ns: u64,
    /// When the drive started applying that command, ns.
    pub last_cmd_applied_ns: u64,
    /// True load position of the simulated plant, m. Verification only: NEVER used for control.
    pub x2_true: f64,
    /// True load velocity of the simulated plant, m/s. Verification only: NEVER used for control.
    pub v2_true: f64,
    /// Largest age of the command the drive was holding, seen at its own cycles since the
    /// previous frame (this sample instant included), before taking new commands, ns: the drive
    /// cycle's instant minus the sample instant the held command was computed from (0: no
    /// command held). In steady state it is one sample period plus the loop latency; a late
    /// controller makes it grow by its lateness, whatever the frames it reads.
    pub held_cmd_age_ns: u64,
    /// [`DriveStatus`] bits.
    pub drive_status: u32,
    /// [`FaultFlags`] bits.
    pub fault: u32,
    /// 1 if `v1` holds a velocity.
    pub v1_valid: u8,
    /// 1 if the load is inside the laser window and `laser` holds its position.
    pub laser_valid: u8,
    /// 1 if `x2_true`, `v2_true` hold the simulated truth (simulation only).
    pub truth_valid: u8,
    /// Zero.
    pub _reserved: [u8; 5],
}

impl Default for SensorFrame {
    fn default() -> Self {
        Self {
            seq: 0,
            t_ns: 0,
            x1: 0.0,
            v1: 0.0,
            a2: 0.0,
            laser: 0.0,
            applied_force: 0.0,
            last_cmd_seq: 0,
            last_cmd_t_ns: 0,
            last_cmd_applied_ns: 0,
            x2_true: 0.0,
            v2_true: 0.0,
            held_cmd_age_ns: 0,
            drive_status: 0,
            fault: 0,
            v1_valid: 0,
            laser_valid: 0,
            truth_valid: 0,
            _reserved: [0; 5],
        }
    }
}

impl SensorFrame {
    pub fn drive_status(&self) -> DriveStatus {
        DriveStatus(self.drive_status)
    }

    pub fn fault(&self) -> FaultFlags {
        FaultFlags(self.fault)
    }

    pub fn v1_valid(&self) -> bool {
        self.v1_valid == 1
    }

    pub fn laser_valid(&self) -> bool {
        self.laser_valid == 1
    }

    pub fn truth_valid(&self) -> bool {
        self.truth_valid == 1
    }

    pub fn set_flags(&mut self, v1_valid: bool, laser_valid: bool, truth_valid: bool) {
        self.v1_valid = flag(v1_valid);
        self.laser_valid = flag(laser_valid);
        self.truth_valid = flag(truth_valid);
    }
}

unsafe impl Message for SensorFrame {
    const NAME: &'static str = "sensor_frame";

    fn seq(&self) -> u64 {
        self.seq
    }

    fn t_ns(&self) -> u64 {
        self.t_ns
    }

    fn validate(&self, last_seq: u64, limits: &Limits) -> Result<(), Reject> {
        check_seq(self.seq, last_seq)?;
        check_range("x1", self.x1, limits.position_min, limits.position_max)?;
        let v1_valid = check_flag("v1_valid", self.v1_valid)?;
        if v1_valid {
            check_abs("v1", self.v1, limits.speed_max)?;
        } else {
            check_finite("v1", self.v1)?;
        }
        check_abs("a2", self.a2, limits.accel_max)?;
        let laser_valid = check_flag("laser_valid", self.laser_valid)?;
        if laser_valid {
            check_range(
                "laser",
                self.laser,
                limits.position_min,
                limits.position_max,
            )?;
        } else {
            check_finite("laser", self.laser)?;
        }
        check_abs("applied_force", self.applied_force, limits.force_limit)?;
        check_flag("truth_valid", self.truth_valid)?;
        // Truth is a simulated state: an unstable closed loop may legitimately leave the
        // stroke, so only finiteness is required.
        check_finite("x2_true", self.x2_true)?;
        check_finite("v2_true", self.v2_true)?;
        check_bits("drive_status", self.drive_status, DriveStatus::DEFINED)?;
        check_bits("fault", self.fault, FaultFlags::DEFINED)?;
        if self.last_cmd_seq != 0 {
            check_causal(
                "last_cmd_applied_ns",
                self.last_cmd_applied_ns,
                self.last_cmd_t_ns,
            )?;
        }
        check_reserved("_reserved", &self._reserved)?;
        Ok(())
    }
}
