//! The CiA 402 drive profile (IEC 61800-7-201) as flexaxis drives it.
//!
//! Owns the power drive state machine (statusword from controlword on the drive side,
//! [`drive`]; the controlword that walks a drive to Operation enabled on the master side,
//! [`master`]; their shared encodings, [`words`]), the objects of cyclic synchronous torque mode
//! and their process-data layout ([`objects`]), and the scaling between SI units (N, m, m/s)
//! and drive units (per mille of rated torque, counts) ([`scaling`]). It must not know EtherCAT
//! frames, sockets or clocks: the master and the virtual drive both build on it, and everything
//! here runs in a cycle without allocating.

pub mod drive;
pub mod master;
pub mod objects;
pub mod scaling;
pub mod words;

pub use drive::{
    DriveError, DriveEvent, DriveStateMachine, HostFlags, PowerStage, QuickStopOption, StateChange,
    StopRamp, MODE_CYCLIC_SYNC_TORQUE,
};
pub use master::{Goal, Sequencer, SequencerError, SequencerLimits, SequencerOutput};
pub use objects::{PdoError, RxPdo, TxPdo};
pub use scaling::{
    AnalogScaling, DriveScaling, PositionUnwrapper, Saturation, ScalingError, TargetTorque,
};
pub use words::{Command, State};
