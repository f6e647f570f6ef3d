//! The seam between the ESC's mailbox sync managers and the protocols behind them.

use crate::al::AlState;
use crate::description::ProcessDataSm;

/// What answers a mailbox: the ESC hands over each complete mailbox the master wrote into the
/// mailbox-out sync manager (SM0), from its 6-byte mailbox header on, and queues the replies
/// it returns for the mailbox-in sync manager (SM1), each from its mailbox header on, in order.
pub trait MailboxHandler {
    fn on_mailbox(&mut self, request: &[u8]) -> Vec<Vec<u8>>;

    /// The device entered `state` (also called once with the current state when the handler
    /// is attached), for protocols whose answers depend on it, e.g. which SDO entries are
    /// writable.
    fn on_al_state(&mut self, _state: AlState) {}

    /// The process-data channels the protocol's configuration gives now (CoE: the PDO
    /// assignment 0x1C12/0x1C13 and its mappings), which the ESC checks on PRE-OP -> SAFE-OP
    /// instead of [`crate::description::EscDescription::process_data`]; `None` keeps those.
    fn process_data(&self) -> Option<Vec<ProcessDataSm>> {
        None
    }
}
