//! The I/O side of flexaxis: the simulated hardware as pure logic.
//!
//! Owns the two-mass-spring plant (Eq. 1-3, 7) with its integration, the drive's force limit,
//! the sensor models (ideal and realistic) and the [`backend::DriveBackend`] seam where real
//! hardware would plug in. It must not know IPC, configuration files or the control law: the I/O
//! process and the offline simulator wrap it.

pub mod backend;
pub mod drive_logic;
pub mod plant;
pub mod process;
pub mod sensors;

pub use backend::{DriveBackend, SimulatedBackend};
pub use plant::{Drive, Plant, PlantState, Saturated, MAX_SUBSTEP};
pub use sensors::{Accelerometer, Encoder, Laser, SensorReading, Sensors};
