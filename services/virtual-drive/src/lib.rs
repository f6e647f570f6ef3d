//! The virtual drive: what answers on the EtherCAT cable when the machine does not exist yet.
//!
//! Owns the wire side of commissioning without hardware: a raw Ethernet socket for EtherCAT
//! frames ([`raw_socket`]) and the veth pair a run puts between the master and the virtual
//! drive ([`link`]). It must not decide what a frame means (that is `flexaxis-esc`) or how a
//! drive behaves (that is `flexaxis-cia402`).

pub mod link;
pub mod raw_socket;
