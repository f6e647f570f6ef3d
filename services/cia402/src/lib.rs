//! The CiA 402 drive profile (IEC 61800-7-201) as flexaxis drives it.
//!
//! Owns the power drive state machine (statusword from controlword on the drive side, the
//! controlword that walks a drive to Operation Enabled on the master side), the objects of
//! cyclic synchronous torque mode and their process-data layout, and the scaling between SI
//! units (N, m, m/s) and drive units (per mille of rated torque, counts). It must not know
//! EtherCAT frames, sockets or clocks: the master and the virtual drive both build on it.
