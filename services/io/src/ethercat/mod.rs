//! The EtherCAT backend of the I/O process: real servo drives (CiA 402, cyclic synchronous
//! torque) and analog input terminals, on a bus `ethercrab` masters.

pub mod session;
