//! Every axis of a machine in one sample: the I/O process's frames and the controller's commands
//! for up to [`MAX_AXES`] axes, one sample per cycle on one service each way.
//!
//! Why not a service per axis: `cargo bench -p flexaxis --bench axes` measured 16 axes' frames
//! at 0.39 us per cycle (p50; p99 0.45 us) as one sample of 16 frames, and 4.92 us (p99 5.23 us)
//! as 16 services of one frame: a fixed-capacity sample of every axis costs a twelfth, and one
//! sequence number orders the whole machine's sample instant.
//!
//! Owns the layout and the validation of the container: the axis count, one sequence number
//! and one sample instant for all axes, unused slots all zero; each used slot is validated as
//! the single-axis message it holds, against its own axis's limits. It must not decide what a
//! receiver does with a rejected sample.

use super::{check_reserved, check_seq, DriveCommand, Limits, Message, Reject, SensorFrame};
use crate::machine::MAX_AXES;
use iceoryx2::prelude::ZeroCopySend;

/// Why a machine sample was rejected: the container (`axis` None) or one axis's slot.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("{}: {reject}", match axis { Some(a) => format!("axis {a}"), None => "machine sample".to_string() })]
pub struct MachineReject {
    pub axis: Option<usize>,
    pub reject: Reject,
}

fn on_axis(axis: usize) -> impl Fn(Reject) -> MachineReject {
    move |reject| MachineReject {
        axis: Some(axis),
        reject,
    }
}

fn header(reject: Reject) -> MachineReject {
    MachineReject { axis: None, reject }
}

fn bytes_of<T: Copy>(v: &T) -> &[u8] {
    // SAFETY: the message types are `repr(C)`, `Copy`, without padding (their layout tests pin
    // it), so every byte of them is initialised.
    unsafe { core::slice::from_raw_parts((v as *const T).cast::<u8>(), core::mem::size_of::<T>()) }
}

/// The container fields every machine sample starts with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Header {
    pub seq: u64,
    pub t_ns: u64,
    pub axis_count: u32,
    pub reserved: u32,
}

/// A sample of one single-axis message per axis: its container checks and accessors.
pub trait MachineSample {
    type Slot: Message;

    fn header(&self) -> Header;
    fn slots(&self) -> &[Self::Slot; MAX_AXES];

    /// The used slots.
    fn used(&self) -> &[Self::Slot] {
        &self.slots()[..(self.header().axis_count as usize).min(MAX_AXES)]
    }

    /// Checks the container alone: the count (`axes` in use), one seq and t_ns for every used
    /// slot, unused slots zero; `last_seq` as in [`Message::validate`]. The used slots' own
    /// contents are not looked at.
    fn validate_container(&self, last_seq: u64, axes: usize) -> Result<(), MachineReject> {
        let h = self.header();
        if h.reserved != 0 {
            return Err(header(Reject::ReservedNotZero { field: "reserved" }));
        }
        check_seq(h.seq, last_seq).map_err(header)?;
        let n = h.axis_count as usize;
        if n == 0 || n > MAX_AXES || n != axes {
            return Err(header(Reject::BadCount {
                field: "axis_count",
                value: h.axis_count as u64,
                limit: axes.min(MAX_AXES) as u64,
            }));
        }
        let slots = self.slots();
        for (i, slot) in slots[..n].iter().enumerate() {
            if slot.seq() != h.seq {
                return Err(on_axis(i)(Reject::BadCount {
                    field: "seq",
                    value: slot.seq(),
                    limit: h.seq,
                }));
            }
            if slot.t_ns() != h.t_ns {
                return Err(on_axis(i)(Reject::BadCount {
                    field: "t_ns",
                    value: slot.t_ns(),
                    limit: h.t_ns,
                }));
            }
        }
        for (i, slot) in slots.iter().enumerate().skip(n) {
            check_reserved("unused axis slot", bytes_of(slot)).map_err(on_axis(i))?;
        }
        Ok(())
    }

    /// Checks the container ([`MachineSample::validate_container`]) and every used slot
    /// against its axis's `limits`; `last_seq` as in [`Message::validate`].
    fn validate(&self, last_seq: u64, limits: &[Limits]) -> Result<(), MachineReject> {
        self.validate_container(last_seq, limits.len())?;
        for (i, (slot, lim)) in self.used().iter().zip(limits).enumerate() {
            slot.validate(last_seq, lim).map_err(on_axis(i))?;
        }
        Ok(())
    }
}

/// Every axis's sensor frame of one sample instant, I/O -> controller.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("flexaxis::MachineFrame/1")]
pub struct MachineFrame {
    /// Strictly increasing from 1; every used slot carries the same.
    pub seq: u64,
    /// CLOCK_MONOTONIC ns of the sample instant; every used slot carries the same.
    pub t_ns: u64,
    /// Axes in use, 1 ..= [`MAX_AXES`], as the machine's axes.
    pub axis_count: u32,
    pub reserved: u32,
    pub axes: [SensorFrame; MAX_AXES],
}

impl MachineFrame {
    /// An empty sample (no axis in use yet): fill `axes[..n]` and set `axis_count`.
    pub fn empty(seq: u64, t_ns: u64) -> Self {
        Self {
            seq,
            t_ns,
            axis_count: 0,
            reserved: 0,
            axes: [SensorFrame::default(); MAX_AXES],
        }
    }
}

impl MachineSample for MachineFrame {
    type Slot = SensorFrame;

    fn header(&self) -> Header {
        Header {
            seq: self.seq,
            t_ns: self.t_ns,
            axis_count: self.axis_count,
            reserved: self.reserved,
        }
    }

    fn slots(&self) -> &[SensorFrame; MAX_AXES] {
        &self.axes
    }
}

/// Every axis's drive command of one cycle, controller -> I/O.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("flexaxis::MachineCommand/1")]
pub struct MachineCommand {
    /// Strictly increasing from 1; every used slot carries the same.
    pub seq: u64,
    /// CLOCK_MONOTONIC ns when it was computed; every used slot carries the same.
    pub t_ns: u64,
    pub axis_count: u32,
    pub reserved: u32,
    pub axes: [DriveCommand; MAX_AXES],
}

impl MachineCommand {
    /// An empty sample (no axis in use yet): fill `axes[..n]` and set `axis_count`.
    pub fn empty(seq: u64, t_ns: u64) -> Self {
        Self {
            seq,
            t_ns,
            axis_count: 0,
            reserved: 0,
            axes: [DriveCommand::default(); MAX_AXES],
        }
    }
}

impl MachineSample for MachineCommand {
    type Slot = DriveCommand;

    fn header(&self) -> Header {
        Header {
            seq: self.seq,
            t_ns: self.t_ns,
            axis_count: self.axis_count,
            reserved: self.reserved,
        }
    }

    fn slots(&self) -> &[DriveCommand; MAX_AXES] {
        &self.axes
    }
}
