//! The I/O side of flexaxis: the hardware the controller drives, and the I/O process.
//!
//! The pure logic owns the two-mass-spring plant (Eq. 1-3, 7) with its integration, the coupled
//! machine of several axes ([`machine`]), the drive's force limit and its own state machine with
//! the command watchdog ([`drive_logic`]), the sensor models (ideal and realistic), the
//! [`backend::DriveBackend`] seam where real hardware (a machine of one or more axes) plugs in,
//! and the I/O loop of every axis on the drives' cycle grid ([`io_loop`]); it knows no IPC, file or clock,
//! so the offline simulator and the tests use it as is. Only [`process`] (the `flexaxis-io`
//! process, the shell around [`io_loop::IoLoop`]) touches iceoryx2, the clock, the OS and the
//! run folder (whose record types, shared with the launcher's readers, are in [`records`]); it must not contain physics, drive or loop logic of its own.

pub mod backend;
pub mod drive_logic;
pub mod ethercat;
pub mod faults;
pub mod hardware;
pub mod io_loop;
pub mod machine;
pub mod plant;
pub mod process;
pub mod records;
pub mod sensors;

pub use backend::{DriveBackend, SimulatedBackend};
pub use machine::{Machine, MachineError};
pub use plant::{Drive, Plant, PlantState, Saturated, MAX_SUBSTEP};
pub use sensors::{Accelerometer, Encoder, Laser, SensorReading, Sensors};
