//! Sync managers (ETG.1000.4 6.7, registers 0x0800 + 8 n): decoding a channel's 8 bytes, and
//! the per-channel state the ESC keeps besides its registers (mailbox full, the output buffer
//! the application sees, the repeat handshake).
//!
//! Owns the rules of one channel. It must not access memory or know the AL state.

/// A sync manager channel as the master configured it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SyncManagerConfig {
    pub start: u16,
    pub length: u16,
    /// Register 0x0804: mode (bits 0-1), direction (bits 2-3), interrupts, watchdog (bit 6).
    pub control: u8,
    /// Register 0x0806 bit 0.
    pub enabled: bool,
    /// Register 0x0806 bit 1, toggled by the master to ask for the last mailbox again.
    pub repeat: bool,
}

/// How a channel buffers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SmMode {
    /// Three-buffer process data (control bits 0-1 = 0).
    Buffered,
    /// One-buffer mailbox (control bits 0-1 = 2).
    Mailbox,
    /// Control bits 0-1 = 1 or 3, reserved.
    Reserved,
}

/// Who writes the channel's memory.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SmDirection {
    /// The master reads, the application writes (inputs, mailbox in).
    MasterReads,
    /// The master writes, the application reads (outputs, mailbox out).
    MasterWrites,
    /// Control bits 2-3 = 2 or 3, reserved.
    Reserved,
}

impl SyncManagerConfig {
    pub fn from_registers(bytes: &[u8; 8]) -> Self {
        Self {
            start: u16::from_le_bytes([bytes[0], bytes[1]]),
            length: u16::from_le_bytes([bytes[2], bytes[3]]),
            control: bytes[4],
            enabled: bytes[6] & 0x01 != 0,
            repeat: bytes[6] & 0x02 != 0,
        }
    }

    pub fn mode(&self) -> SmMode {
        match self.control & 0x03 {
            0 => SmMode::Buffered,
            2 => SmMode::Mailbox,
            _ => SmMode::Reserved,
        }
    }

    pub fn direction(&self) -> SmDirection {
        match (self.control >> 2) & 0x03 {
            0 => SmDirection::MasterReads,
            1 => SmDirection::MasterWrites,
            _ => SmDirection::Reserved,
        }
    }

    /// A complete write of this channel retriggers the sync-manager watchdog.
    pub fn triggers_watchdog(&self) -> bool {
        self.control & 0x40 != 0
    }

    /// Enabled with a length: the channel guards its memory.
    pub fn is_active(&self) -> bool {
        self.enabled && self.length > 0
    }

    pub fn contains(&self, address: u32) -> bool {
        let start = u32::from(self.start);
        address >= start && address < start + u32::from(self.length)
    }

    pub fn last_address(&self) -> u32 {
        u32::from(self.start) + u32::from(self.length).saturating_sub(1)
    }
}

/// What the ESC remembers of a channel beyond its registers.
#[derive(Debug, Clone, Default)]
pub(crate) struct SmState {
    /// Mailbox: a complete mailbox waits for its reader.
    pub(crate) mailbox_full: bool,
    /// Status bit 0: the buffer was completely written (and not read since).
    pub(crate) write_event: bool,
    /// Status bit 1: the buffer was completely read (and not written since).
    pub(crate) read_event: bool,
    /// Buffered, master writes: the last complete buffer, as the application sees it.
    pub(crate) committed: Vec<u8>,
    /// A complete buffer has arrived since the application entered SAFE-OP.
    pub(crate) written: bool,
    pub(crate) was_enabled: bool,
    pub(crate) repeat_seen: bool,
    /// Register 0x0807 bit 1: the application answered the last repeat request.
    pub(crate) repeat_ack: bool,
}

impl SmState {
    /// The writer (master or application) finished the buffer.
    pub(crate) fn complete_write(&mut self) {
        self.mailbox_full = true;
        self.write_event = true;
        self.read_event = false;
    }

    /// The reader (master or application) finished the buffer.
    pub(crate) fn complete_read(&mut self) {
        self.mailbox_full = false;
        self.read_event = true;
        self.write_event = false;
    }

    /// Disabled, or the application went back to INIT: nothing waits, no events.
    pub(crate) fn reset_mailbox(&mut self) {
        self.mailbox_full = false;
        self.write_event = false;
        self.read_event = false;
    }
}

/// Register 0x0805 (status) from the channel's state: bit 0 written, bit 1 read, bit 3
/// mailbox full (ET1100 datasheet, SyncManager status). The bits of the buffers in use
/// (6, 7) only show while an access is under way, which never spans frames here.
pub(crate) fn status_register(config: &SyncManagerConfig, state: &SmState) -> u8 {
    let full = config.mode() == SmMode::Mailbox && state.mailbox_full;
    u8::from(state.write_event) | (u8::from(state.read_event) << 1) | (u8::from(full) << 3)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decodes_the_captured_process_data_channel() {
        // FPWR 0x0800 000f010044000100 in replay-ek1100-el2828-el2889.
        let config =
            SyncManagerConfig::from_registers(&[0x00, 0x0F, 0x01, 0x00, 0x44, 0x00, 0x01, 0x00]);
        assert_eq!(config.start, 0x0F00);
        assert_eq!(config.length, 1);
        assert_eq!(config.mode(), SmMode::Buffered);
        assert_eq!(config.direction(), SmDirection::MasterWrites);
        assert!(config.triggers_watchdog());
        assert!(config.is_active());
        assert!(config.contains(0x0F00) && !config.contains(0x0F01));
    }

    #[test]
    fn mailbox_channels_and_their_status() {
        let mailbox_out =
            SyncManagerConfig::from_registers(&[0x00, 0x10, 0x80, 0x00, 0x26, 0x00, 0x01, 0x00]);
        assert_eq!(mailbox_out.mode(), SmMode::Mailbox);
        assert_eq!(mailbox_out.direction(), SmDirection::MasterWrites);
        assert_eq!(mailbox_out.last_address(), 0x107F);
        // The EL3004 in replay-ek1914-el3004-configure: SM0 0x09 once the master wrote it,
        // 0x02 once the firmware read it; SM1 0x09 once the firmware wrote a reply.
        let mut state = SmState::default();
        assert_eq!(status_register(&mailbox_out, &state), 0x00);
        state.complete_write();
        assert_eq!(status_register(&mailbox_out, &state), 0x09);
        state.complete_read();
        assert_eq!(status_register(&mailbox_out, &state), 0x02);
        let mailbox_in =
            SyncManagerConfig::from_registers(&[0x80, 0x10, 0x80, 0x00, 0x22, 0x00, 0x01, 0x00]);
        assert_eq!(mailbox_in.direction(), SmDirection::MasterReads);
        state.complete_write();
        assert_eq!(status_register(&mailbox_in, &state), 0x09);
    }
}
