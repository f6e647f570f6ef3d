//! The virtual drive: what answers on the EtherCAT cable when the machine does not exist yet.
//!
//! Owns the other end of the cable for commissioning without hardware: the device models
//! behind emulated SubDevices (a CiA 402 servo drive per axis, [`servo`]; analog input
//! terminals for the accelerometers and lasers, [`terminal`]; the CoE server they share with
//! the ESC, [`shared_coe`]), the run's bus with the simulated machine behind it and the fault
//! switches ([`bus`]) with the fault campaign's faults on them ([`faults`]), the wire server ([`server`]) on a raw Ethernet socket ([`raw_socket`]),
//! the veth pair a run puts between the master and the virtual drive ([`link`]), and the
//! process's shell ([`process`]). It must not decide what a frame means (that is
//! `flexaxis-esc`), how a drive's state machine behaves (`flexaxis-cia402`) or how the machine
//! moves (`flexaxis-io`).

pub mod bus;
pub mod faults;
pub mod link;
pub mod process;
pub mod raw_socket;
pub mod server;
pub mod servo;
pub mod shared_coe;
pub mod terminal;

pub use bus::{BusError, BusSummary, Disposition, DropReason, FaultCounters, VirtualBus};
pub use server::{serve, FrameEndpoint, ServeCounters, ServeOptions, ServeSummary};
pub use servo::{ServoDrive, ServoParams, SM_WATCHDOG_ERROR_CODE};
pub use terminal::AnalogTerminal;
