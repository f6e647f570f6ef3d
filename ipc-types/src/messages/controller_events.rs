//! Controller -> recorder: rare [`AxisEvent`]s (budget overruns, degradations, stops, faults).
//!
//! Owns the event layout, the event kind codes and their validation. It must not decide when an
//! event is raised (the controller's supervision does).

use super::{check_finite, check_reserved, check_seq, Limits, Message, Reject};
use iceoryx2::prelude::ZeroCopySend;

/// What happened (wire code `u32`; 0 is not an event, so zeroed memory is rejected). In files
/// (serde) an event kind is its [`EventKind::name`].
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "snake_case")]
#[repr(u32)]
pub enum EventKind {
    /// One cycle's compute time exceeded the budget's maximum; value/limit in ns.
    BudgetMaxExceeded = 1,
    /// A running percentile of the compute time exceeded its budget; value/limit in ns.
    BudgetPercentileExceeded = 2,
    /// Missed periods; value = missed in a row, limit = allowed.
    DeadlineMisses = 3,
    /// The axis entered the Degraded state; value = cause code of the entering event.
    Degraded = 4,
    /// A controlled stop started; value = cause code.
    ControlledStop = 5,
    /// The plan ended without the next chunk (index beyond the received samples).
    PlanRanDry = 6,
    /// Sensor frame older than allowed; value/limit = age in ns.
    SensorStale = 7,
    /// A sensor frame failed validation; value = reject kind index.
    SensorRejected = 8,
    /// The drive reports its command watchdog tripped.
    DriveWatchdog = 9,
    /// Encoder fault reported.
    EncoderFault = 10,
    /// Accelerometer fault reported; acceleration feedback cannot run.
    AccelFault = 11,
    /// A plan was accepted; value = plan id.
    PlanStarted = 12,
    /// A plan's last sample was reached; value = plan id.
    PlanCompleted = 13,
    /// The tracking law changed; value = new law code.
    LawChanged = 14,
    /// A latched fault; value = fault flags.
    Fault = 15,
    /// Reset after a stop or fault.
    Reset = 16,
    /// A control request was refused; value = reason code.
    RequestRefused = 17,
    /// Events were dropped because the event queue was full; value = dropped count.
    EventsDropped = 18,
    /// Another axis of the machine stopped or faulted, so this one stops with it along the
    /// path; value = index of that axis.
    MachineStop = 19,
    /// The drive reports a fault of its own (its power stage; on EtherCAT the statusword's
    /// fault bit with 0x603F); value = fault flags.
    DriveFault = 20,
    /// The supervisor's drift watch: a move's estimate of a modal mass departs from the
    /// controller's by more than `controller.drift_warn`; value = the relative departure,
    /// limit = `drift_warn`. Raised by the trajectory supervisor (through the move it closed),
    /// not by the controller: recorded with seq 0.
    ModelDrift = 21,
}

impl EventKind {
    pub const ALL: [EventKind; 21] = [
        EventKind::BudgetMaxExceeded,
        EventKind::BudgetPercentileExceeded,
        EventKind::DeadlineMisses,
        EventKind::Degraded,
        EventKind::ControlledStop,
        EventKind::PlanRanDry,
        EventKind::SensorStale,
        EventKind::SensorRejected,
        EventKind::DriveWatchdog,
        EventKind::EncoderFault,
        EventKind::AccelFault,
        EventKind::PlanStarted,
        EventKind::PlanCompleted,
        EventKind::LawChanged,
        EventKind::Fault,
        EventKind::Reset,
        EventKind::RequestRefused,
        EventKind::EventsDropped,
        EventKind::MachineStop,
        EventKind::DriveFault,
        EventKind::ModelDrift,
    ];

    pub fn from_code(field: &'static str, v: u32) -> Result<Self, Reject> {
        if (1..=Self::ALL.len() as u32).contains(&v) {
            Ok(Self::ALL[v as usize - 1])
        } else {
            Err(Reject::BadEnum { field, value: v })
        }
    }

    pub fn code(self) -> u32 {
        self as u32
    }

    pub fn name(self) -> &'static str {
        match self {
            EventKind::BudgetMaxExceeded => "budget_max_exceeded",
            EventKind::BudgetPercentileExceeded => "budget_percentile_exceeded",
            EventKind::DeadlineMisses => "deadline_misses",
            EventKind::Degraded => "degraded",
            EventKind::ControlledStop => "controlled_stop",
            EventKind::PlanRanDry => "plan_ran_dry",
            EventKind::SensorStale => "sensor_stale",
            EventKind::SensorRejected => "sensor_rejected",
            EventKind::DriveWatchdog => "drive_watchdog",
            EventKind::EncoderFault => "encoder_fault",
            EventKind::AccelFault => "accel_fault",
            EventKind::PlanStarted => "plan_started",
            EventKind::PlanCompleted => "plan_completed",
            EventKind::LawChanged => "law_changed",
            EventKind::Fault => "fault",
            EventKind::Reset => "reset",
            EventKind::RequestRefused => "request_refused",
            EventKind::EventsDropped => "events_dropped",
            EventKind::MachineStop => "machine_stop",
            EventKind::DriveFault => "drive_fault",
            EventKind::ModelDrift => "model_drift",
        }
    }
}

/// One event, with the value that triggered it and the limit it was compared with.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("flexaxis::AxisEvent/2")]
pub struct AxisEvent {
    /// Strictly increasing from 1.
    pub seq: u64,
    /// CLOCK_MONOTONIC ns when the event happened.
    pub t_ns: u64,
    /// Control cycle of the event.
    pub cycle: u64,
    /// Observed value (unit per kind).
    pub value: f64,
    /// Limit it was compared with (unit per kind; 0 if none).
    pub limit: f64,
    /// [`EventKind`] code.
    pub kind: u32,
    /// Index of the machine axis it happened on (0 for a single axis).
    pub axis: u8,
    /// Zero.
    pub _reserved: [u8; 3],
}

impl AxisEvent {
    pub fn new(seq: u64, t_ns: u64, cycle: u64, kind: EventKind, value: f64, limit: f64) -> Self {
        Self {
            seq,
            t_ns,
            cycle,
            value,
            limit,
            kind: kind.code(),
            axis: 0,
            _reserved: [0; 3],
        }
    }

    pub fn kind(&self) -> Result<EventKind, Reject> {
        EventKind::from_code("kind", self.kind)
    }
}

unsafe impl Message for AxisEvent {
    const NAME: &'static str = "axis_event";

    fn seq(&self) -> u64 {
        self.seq
    }

    fn t_ns(&self) -> u64 {
        self.t_ns
    }

    fn validate(&self, last_seq: u64, _limits: &Limits) -> Result<(), Reject> {
        check_seq(self.seq, last_seq)?;
        self.kind()?;
        check_finite("value", self.value)?;
        check_finite("limit", self.limit)?;
        check_reserved("_reserved", &self._reserved)?;
        Ok(())
    }
}
