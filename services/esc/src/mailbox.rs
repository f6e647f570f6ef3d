//! The seam between the ESC's mailbox sync managers and the protocols behind them.

use crate::al::AlState;

/// What answers a mailbox: the ESC hands over each complete mailbox the master wrote into the
/// mailbox-out sync manager (SM0), from its 6-byte mailbox header on, and queues the replies
/// it returns for the mailbox-in sync manager (SM1), each from its mailbox header on, in order.
pub trait MailboxHandler {
    fn on_mailbox(&mut self, request: &[u8]) -> Vec<Vec<u8>>;

    /// The device entered `state` (also called once with the current state when the handler
    /// is attached), for protocols whose answers depend on it, e.g. which SDO entries are
    /// writable.
    fn on_al_state(&mut self, _state: AlState) {}
}
