//! The shared-memory messages of the runtime, one module per direction, and their validation.
//!
//! Every message is `#[repr(C)]`, `Copy`, fixed size, free of pointers and of implicit padding
//! (reserved bytes are explicit and written as zero), and carries `seq` (strictly increasing per
//! publisher, first value 1) and `t_ns` (CLOCK_MONOTONIC nanoseconds when it was produced).
//! Booleans travel as `u8` 0/1, enumerations as raw integer codes with checked conversion, flag
//! sets as `u32` bits. A receiver runs `validate` on every message before acting on it: a NaN,
//! an out-of-range value, an unknown code or a stale sequence number is a [`Reject`], counted in
//! [`RejectCounters`], never acted on. This module owns the wire format only; what a receiver
//! does with a valid message belongs to the service that receives it.

pub mod controller_events;
pub mod controller_telemetry;
pub mod controller_to_io;
pub mod controller_to_trajectory;
pub mod io_to_controller;
pub mod machine;
pub mod moves;
pub mod supervisor;
pub mod trajectory_to_controller;

pub use controller_events::{AxisEvent, EventKind};
pub use controller_telemetry::{AxisState, Telemetry};
pub use controller_to_io::DriveCommand;
pub use controller_to_trajectory::{ControlReply, ReplyReason};
pub use io_to_controller::{DriveStatus, FaultFlags, SensorFrame};
pub use machine::{MachineCommand, MachineFrame, MachineReject, MachineSample};
pub use moves::MoveDone;
pub use supervisor::{SupervisorCommand, SupervisorCommandKind, SupervisorReply};
pub use trajectory_to_controller::{
    ControlRequest, ControlRequestKind, PlanChunk, PlanMode, RefPoint, PLAN_CHUNK_LEN, PLAN_LEN_MAX,
};

use crate::params::{LawKind, PlantParams};

/// Why a received message was refused. Each variant names the offending field.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum Reject {
    /// A float field holds NaN or an infinity.
    #[error("{field} is not finite")]
    NonFinite { field: &'static str },
    /// A float field is outside its plausible range; `limit` is the bound it crossed.
    #[error("{field} = {value} is beyond its limit {limit}")]
    OutOfRange {
        field: &'static str,
        value: f64,
        limit: f64,
    },
    /// `seq` is older than the last accepted one.
    #[error("sequence {seq} is older than the last accepted {last}")]
    StaleSequence { seq: u64, last: u64 },
    /// `seq` equals the last accepted one (also: seq 0 before anything was accepted).
    #[error("sequence {seq} repeats the last accepted one")]
    RepeatedSequence { seq: u64 },
    /// An enumeration code or a 0/1 flag holds a value outside its set.
    #[error("{field} = {value} is not a known code")]
    BadEnum { field: &'static str, value: u32 },
    /// A flag set has bits no flag is defined for.
    #[error("{field} = {value:#x} has undefined bits {unknown:#x}")]
    BadFlags {
        field: &'static str,
        value: u32,
        unknown: u32,
    },
    /// A count, index or length is inconsistent; `limit` is the bound it broke.
    #[error("{field} = {value} is inconsistent with its limit {limit}")]
    BadCount {
        field: &'static str,
        value: u64,
        limit: u64,
    },
    /// An identifier that must be non-zero is zero.
    #[error("{field} must not be 0")]
    ZeroId { field: &'static str },
    /// A timestamp precedes the earlier event it follows from.
    #[error("{field} = {value} ns precedes {bound} ns it follows from")]
    NotCausal {
        field: &'static str,
        value: u64,
        bound: u64,
    },
    /// Reserved bytes are not zero (a writer of another layout version, or garbage).
    #[error("{field} is not zero")]
    ReservedNotZero { field: &'static str },
    /// A float in sample `index` of a plan chunk is not finite.
    #[error("sample {index}: {field} is not finite")]
    SampleNonFinite { index: u32, field: &'static str },
    /// A float in sample `index` of a plan chunk is beyond its limit.
    #[error("sample {index}: {field} = {value} is beyond its limit {limit}")]
    SampleOutOfRange {
        index: u32,
        field: &'static str,
        value: f64,
        limit: f64,
    },
}

/// The kind of a [`Reject`] without its data: the index of its counter.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum RejectKind {
    NonFinite = 0,
    OutOfRange,
    StaleSequence,
    RepeatedSequence,
    BadEnum,
    BadFlags,
    BadCount,
    ZeroId,
    NotCausal,
    ReservedNotZero,
    SampleNonFinite,
    SampleOutOfRange,
}

impl RejectKind {
    /// Number of kinds (length of the counter array).
    pub const COUNT: usize = 12;
    /// Every kind, in counter order.
    pub const ALL: [RejectKind; Self::COUNT] = [
        RejectKind::NonFinite,
        RejectKind::OutOfRange,
        RejectKind::StaleSequence,
        RejectKind::RepeatedSequence,
        RejectKind::BadEnum,
        RejectKind::BadFlags,
        RejectKind::BadCount,
        RejectKind::ZeroId,
        RejectKind::NotCausal,
        RejectKind::ReservedNotZero,
        RejectKind::SampleNonFinite,
        RejectKind::SampleOutOfRange,
    ];

    pub fn name(self) -> &'static str {
        match self {
            RejectKind::NonFinite => "non_finite",
            RejectKind::OutOfRange => "out_of_range",
            RejectKind::StaleSequence => "stale_sequence",
            RejectKind::RepeatedSequence => "repeated_sequence",
            RejectKind::BadEnum => "bad_enum",
            RejectKind::BadFlags => "bad_flags",
            RejectKind::BadCount => "bad_count",
            RejectKind::ZeroId => "zero_id",
            RejectKind::NotCausal => "not_causal",
            RejectKind::ReservedNotZero => "reserved_not_zero",
            RejectKind::SampleNonFinite => "sample_non_finite",
            RejectKind::SampleOutOfRange => "sample_out_of_range",
        }
    }
}

impl Reject {
    pub fn kind(&self) -> RejectKind {
        match self {
            Reject::NonFinite { .. } => RejectKind::NonFinite,
            Reject::OutOfRange { .. } => RejectKind::OutOfRange,
            Reject::StaleSequence { .. } => RejectKind::StaleSequence,
            Reject::RepeatedSequence { .. } => RejectKind::RepeatedSequence,
            Reject::BadEnum { .. } => RejectKind::BadEnum,
            Reject::BadFlags { .. } => RejectKind::BadFlags,
            Reject::BadCount { .. } => RejectKind::BadCount,
            Reject::ZeroId { .. } => RejectKind::ZeroId,
            Reject::NotCausal { .. } => RejectKind::NotCausal,
            Reject::ReservedNotZero { .. } => RejectKind::ReservedNotZero,
            Reject::SampleNonFinite { .. } => RejectKind::SampleNonFinite,
            Reject::SampleOutOfRange { .. } => RejectKind::SampleOutOfRange,
        }
    }
}

/// One counter per [`RejectKind`]; fixed storage, no allocation, safe in the hot loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RejectCounters {
    counts: [u64; RejectKind::COUNT],
}

impl RejectCounters {
    pub const fn new() -> Self {
        Self {
            counts: [0; RejectKind::COUNT],
        }
    }

    /// Counts one reject of the kind of `reject` (saturating).
    #[inline]
    pub fn record(&mut self, reject: &Reject) {
        let c = &mut self.counts[reject.kind() as usize];
        *c = c.saturating_add(1);
    }

    pub fn get(&self, kind: RejectKind) -> u64 {
        self.counts[kind as usize]
    }

    pub fn total(&self) -> u64 {
        self.counts.iter().fold(0u64, |a, &c| a.saturating_add(c))
    }

    /// (kind, count) for every kind, in counter order.
    pub fn iter(&self) -> impl Iterator<Item = (RejectKind, u64)> + '_ {
        RejectKind::ALL
            .iter()
            .map(|&k| (k, self.counts[k as usize]))
    }
}

/// Plausibility bounds a receiver checks values against: physical bounds of the machine with a
/// margin, not the limits of a particular move (the planner and the laws enforce those).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Limits {
    /// Largest force magnitude a command, a telemetry record or a drive report may carry, N.
    pub force_limit: f64,
    /// Smallest plausible position of x1, x2 (stroke_min - margin), m.
    pub position_min: f64,
    /// Largest plausible position of x1, x2 (stroke_max + margin), m.
    pub position_max: f64,
    /// Largest plausible speed magnitude, m/s.
    pub speed_max: f64,
    /// Largest plausible acceleration magnitude (accelerometer range, reference accelerations), m/s^2.
    pub accel_max: f64,
    /// Longest plan accepted, samples (the controller preallocates this many).
    pub plan_len_max: u32,
    /// Smallest accepted plan sample period, s.
    pub plan_dt_min: f64,
    /// Largest accepted plan sample period, s.
    pub plan_dt_max: f64,
}

impl Limits {
    /// Distance beyond the stroke still accepted as a measurement or a reference, m.
    pub const POSITION_MARGIN: f64 = 0.05;
    /// Speed bound, m/s: five times the 2 m/s of the paper's moves.
    pub const SPEED_MAX: f64 = 10.0;
    /// Acceleration bound, m/s^2: above any reference the planner accepts and an
    /// accelerometer's +-50 g range.
    pub const ACCEL_MAX: f64 = 500.0;
    /// Relative tolerance on the force limit (a saturated value rounded in transit).
    pub const FORCE_TOLERANCE: f64 = 1e-9;

    /// Bounds for `plant`, with the margins above.
    pub fn from_plant(plant: &PlantParams) -> Self {
        Self {
            force_limit: plant.force_limit * (1.0 + Self::FORCE_TOLERANCE),
            position_min: plant.stroke_min - Self::POSITION_MARGIN,
            position_max: plant.stroke_max + Self::POSITION_MARGIN,
            speed_max: Self::SPEED_MAX,
            accel_max: Self::ACCEL_MAX,
            plan_len_max: PLAN_LEN_MAX,
            plan_dt_min: 1e-6,
            plan_dt_max: 1.0,
        }
    }
}

impl Limits {
    /// The limits of one axis of a machine: its force limit and stroke, flexible or rigid
    /// (the same margins as [`Limits::from_plant`]).
    pub fn from_axis(plant: &crate::machine::AxisPlant) -> Self {
        let (stroke_min, stroke_max) = plant.stroke();
        Self {
            force_limit: plant.force_limit() * (1.0 + Self::FORCE_TOLERANCE),
            position_min: stroke_min - Self::POSITION_MARGIN,
            position_max: stroke_max + Self::POSITION_MARGIN,
            ..Self::from_plant(&PlantParams::default())
        }
    }
}

impl Default for Limits {
    fn default() -> Self {
        Self::from_plant(&PlantParams::default())
    }
}

/// Which law a command or telemetry record says is running (wire code `u8`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum LawCode {
    /// Acceleration feedback, Eq. 5.
    Accfb = 0,
    /// The industrial PD loop.
    Industrial = 1,
    /// The controlled stop: a force ramp to standstill, no reference tracking.
    StopRamp = 2,
}

impl LawCode {
    pub fn from_code(field: &'static str, value: u8) -> Result<Self, Reject> {
        match value {
            0 => Ok(LawCode::Accfb),
            1 => Ok(LawCode::Industrial),
            2 => Ok(LawCode::StopRamp),
            _ => Err(Reject::BadEnum {
                field,
                value: value as u32,
            }),
        }
    }

    pub fn code(self) -> u8 {
        self as u8
    }

    /// The tracking law this code names, if it is one.
    pub fn law_kind(self) -> Option<LawKind> {
        match self {
            LawCode::Accfb => Some(LawKind::Accfb),
            LawCode::Industrial => Some(LawKind::Industrial),
            LawCode::StopRamp => None,
        }
    }
}

impl From<LawKind> for LawCode {
    fn from(k: LawKind) -> Self {
        match k {
            LawKind::Accfb => LawCode::Accfb,
            LawKind::Industrial => LawCode::Industrial,
        }
    }
}

/// Behaviour every message shares.
///
/// # Safety
/// Implementors must be `#[repr(C)]` structs made only of integers, floats and arrays or
/// `#[repr(C)]` structs of them, without implicit padding: every byte pattern of
/// `size_of::<Self>()` bytes is then a valid value and every byte of a value is initialised,
/// which [`Message::from_bytes`] and [`Message::as_bytes`] rely on.
pub unsafe trait Message: Copy + 'static {
    /// Short name for logs and reports.
    const NAME: &'static str;

    fn seq(&self) -> u64;
    fn t_ns(&self) -> u64;

    /// Checks every field; `last_seq` is the sequence number last accepted from this publisher
    /// (0 before the first). The caller advances its `last_seq` only on `Ok`.
    fn validate(&self, last_seq: u64, limits: &Limits) -> Result<(), Reject>;

    /// Copies exactly `size_of::<Self>()` bytes into a value; `None` on a length mismatch.
    fn from_bytes(bytes: &[u8]) -> Option<Self> {
        if bytes.len() != core::mem::size_of::<Self>() {
            return None;
        }
        let mut value = core::mem::MaybeUninit::<Self>::uninit();
        // SAFETY: the trait contract makes every byte pattern a valid `Self`; the length matches.
        unsafe {
            core::ptr::copy_nonoverlapping(
                bytes.as_ptr(),
                value.as_mut_ptr() as *mut u8,
                bytes.len(),
            );
            Some(value.assume_init())
        }
    }

    /// The value's bytes (no padding, so all initialised).
    fn as_bytes(&self) -> &[u8] {
        // SAFETY: the trait contract guarantees no uninitialised padding bytes.
        unsafe {
            core::slice::from_raw_parts(
                self as *const Self as *const u8,
                core::mem::size_of::<Self>(),
            )
        }
    }
}

/// Accepts messages from one publisher: validates, counts rejects, tracks `last_seq` and the
/// number of sequence numbers skipped (messages lost to overflow or never sent).
#[derive(Debug, Clone, Copy, Default)]
pub struct SeqGate {
    /// Last accepted sequence number, 0 before the first.
    pub last_seq: u64,
    /// Messages accepted.
    pub accepted: u64,
    /// Sequence numbers skipped between accepted messages.
    pub gaps: u64,
    pub rejects: RejectCounters,
}

impl SeqGate {
    pub const fn new() -> Self {
        Self {
            last_seq: 0,
            accepted: 0,
            gaps: 0,
            rejects: RejectCounters::new(),
        }
    }

    /// Validates `msg`; on success advances `last_seq` and counts gaps, on failure counts the
    /// reject and leaves `last_seq` unchanged. Does not allocate.
    #[inline]
    pub fn check<M: Message>(&mut self, msg: &M, limits: &Limits) -> Result<(), Reject> {
        match msg.validate(self.last_seq, limits) {
            Ok(()) => {
                self.accept(msg.seq());
                Ok(())
            }
            Err(e) => {
                self.rejects.record(&e);
                Err(e)
            }
        }
    }
}

impl SeqGate {
    /// Counts an accepted message of sequence number `seq` (> `last_seq`), validated by the
    /// caller: advances `last_seq` and counts the gap before it. Before the first accepted
    /// message nothing was expected: a late subscriber does not count the publisher's earlier
    /// messages as lost.
    #[inline]
    pub fn accept(&mut self, seq: u64) {
        if self.last_seq != 0 {
            self.gaps = self.gaps.saturating_add(seq - self.last_seq - 1);
        }
        self.last_seq = seq;
        self.accepted += 1;
    }

    /// Validates a machine sample (its container and every used slot, against `limits`, one
    /// per axis, see [`MachineSample::validate`]) as [`SeqGate::check`] does a single message:
    /// on success advances `last_seq` to the container's seq and counts gaps; on failure counts
    /// the reject by kind (once for the whole sample) and leaves `last_seq` unchanged. A sample
    /// is accepted or rejected whole. Does not allocate.
    #[inline]
    pub fn check_sample<S: MachineSample>(
        &mut self,
        sample: &S,
        limits: &[Limits],
    ) -> Result<(), MachineReject> {
        match sample.validate(self.last_seq, limits) {
            Ok(()) => {
                self.accept(sample.header().seq);
                Ok(())
            }
            Err(e) => {
                self.rejects.record(&e.reject);
                Err(e)
            }
        }
    }
}

// ---- field checks shared by the message modules ----

/// `seq` must be strictly greater than `last` (so 0 is never accepted).
#[inline]
pub(crate) fn check_seq(seq: u64, last: u64) -> Result<(), Reject> {
    if seq == last {
        Err(Reject::RepeatedSequence { seq })
    } else if seq < last {
        Err(Reject::StaleSequence { seq, last })
    } else {
        Ok(())
    }
}

#[inline]
pub(crate) fn check_finite(field: &'static str, v: f64) -> Result<(), Reject> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(Reject::NonFinite { field })
    }
}

/// Finite and within `[min, max]`.
#[inline]
pub(crate) fn check_range(field: &'static str, v: f64, min: f64, max: f64) -> Result<(), Reject> {
    check_finite(field, v)?;
    if v < min {
        Err(Reject::OutOfRange {
            field,
            value: v,
            limit: min,
        })
    } else if v > max {
        Err(Reject::OutOfRange {
            field,
            value: v,
            limit: max,
        })
    } else {
        Ok(())
    }
}

/// Finite and `|v| <= max`.
#[inline]
pub(crate) fn check_abs(field: &'static str, v: f64, max: f64) -> Result<(), Reject> {
    check_range(field, v, -max, max)
}

/// A 0/1 flag.
#[inline]
pub(crate) fn check_flag(field: &'static str, v: u8) -> Result<bool, Reject> {
    match v {
        0 => Ok(false),
        1 => Ok(true),
        _ => Err(Reject::BadEnum {
            field,
            value: v as u32,
        }),
    }
}

#[inline]
pub(crate) fn check_bits(field: &'static str, v: u32, defined: u32) -> Result<(), Reject> {
    let unknown = v & !defined;
    if unknown == 0 {
        Ok(())
    } else {
        Err(Reject::BadFlags {
            field,
            value: v,
            unknown,
        })
    }
}

#[inline]
pub(crate) fn check_reserved(field: &'static str, bytes: &[u8]) -> Result<(), Reject> {
    if bytes.iter().all(|&b| b == 0) {
        Ok(())
    } else {
        Err(Reject::ReservedNotZero { field })
    }
}

#[inline]
pub(crate) fn check_nonzero(field: &'static str, v: u64) -> Result<(), Reject> {
    if v == 0 {
        Err(Reject::ZeroId { field })
    } else {
        Ok(())
    }
}

/// `later >= earlier`.
#[inline]
pub(crate) fn check_causal(field: &'static str, later: u64, earlier: u64) -> Result<(), Reject> {
    if later < earlier {
        Err(Reject::NotCausal {
            field,
            value: later,
            bound: earlier,
        })
    } else {
        Ok(())
    }
}

#[inline]
pub(crate) fn flag(b: bool) -> u8 {
    b as u8
}
