//! The EtherCAT backend of the I/O process: real servo drives (CiA 402, cyclic synchronous
//! torque) and analog input terminals, on a bus `ethercrab` masters.

pub mod backend;
pub mod session;

pub use backend::{BusCounters, EthercatBackend, EthercatBackendError};
