//! An emulated EtherCAT SubDevice Controller (ESC), as ETG.1000 describes it.
//!
//! Owns what a chain of SubDevices answers on the wire: the register file, the datagrams
//! with their addressing modes and working-counter rules, the AL state machine, the SII
//! EEPROM ([`sii`]), the mailbox with CoE SDO ([`coe`]), the FMMUs that map logical
//! addresses to process data, the sync-manager watchdog and the distributed-clock registers.
//! It must not open sockets or read clocks: frames come in as bytes, time as an argument, so
//! the same code answers a raw socket in the virtual drive and a byte buffer in the tests.

pub mod coe;
pub mod mailbox;
pub mod reference;
pub mod sii;

// The ESC core: the wire, one SubDevice's registers and rules, the ring.
pub mod al;
pub mod chain;
pub mod dc;
pub mod description;
pub mod eeprom;
pub mod fmmu;
pub mod frame;
pub mod registers;
pub mod subdevice;
pub mod sync_manager;

pub use al::{AlState, AlStatusCode};
pub use chain::{Chain, ChainStats};
pub use description::{
    AlBehaviour, DcUnit, DescriptionError, EscDescription, EscIdentity, ProcessDataDirection,
    ProcessDataSm, SiiReadSize, SiiTiming,
};
pub use frame::FrameError;
pub use mailbox::MailboxHandler;
pub use subdevice::{SubDevice, SubDeviceCounters};
