//! The SII EEPROM interface of the ESC (registers 0x0500-0x050F, ETG.1000.4 6.4, ET1100
//! datasheet 2.45): the EEPROM chip's words, read/write/reload commands with their busy
//! times on the argument clock, and the error bits.
//!
//! Owns the command state machine and the EEPROM contents. It must not touch the register
//! file: the SubDevice copies the status and data registers in and out.

use crate::description::{SiiReadSize, SiiTiming};

pub(crate) const CONTROL_WRITE_ENABLE: u16 = 1 << 0;
const STATUS_READ_SIZE_8: u16 = 1 << 6;
const COMMAND_READ: u16 = 1 << 8;
const COMMAND_WRITE: u16 = 1 << 9;
const COMMAND_RELOAD: u16 = 1 << 10;
const COMMAND_MASK: u16 = COMMAND_READ | COMMAND_WRITE | COMMAND_RELOAD;
pub(crate) const STATUS_CHECKSUM_ERROR: u16 = 1 << 11;
const STATUS_COMMAND_ERROR: u16 = 1 << 13;
const STATUS_WRITE_ERROR: u16 = 1 << 14;
const STATUS_BUSY: u16 = 1 << 15;

/// A command that finished since the last poll, for the SubDevice to apply.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Completion {
    /// The data register holds the words read.
    Read([u8; 8]),
    Write,
    /// Words 0-7 were read again into the ESC configuration.
    Reload,
}

#[derive(Debug, Clone, Copy)]
struct Pending {
    command: u16,
    word_address: u32,
    write_word: u16,
    done_at_ns: u64,
}

pub(crate) struct EepromInterface {
    words: Vec<u16>,
    timing: SiiTiming,
    read_size: SiiReadSize,
    fixed_bits: u16,
    errors: u16,
    pending: Option<Pending>,
    write_cycle_until_ns: u64,
}

/// CRC-8 (x^8 + x^2 + x + 1, initial 0xFF) over words 0-6, stored in the low byte of word 7.
pub fn configuration_checksum(words: &[u16]) -> u8 {
    let mut crc = 0xFFu8;
    for word in (0..7).map(|address| words.get(address).copied().unwrap_or(0xFFFF)) {
        for byte in word.to_le_bytes() {
            crc ^= byte;
            for _ in 0..8 {
                crc = if crc & 0x80 != 0 {
                    (crc << 1) ^ 0x07
                } else {
                    crc << 1
                };
            }
        }
    }
    crc
}

impl EepromInterface {
    pub(crate) fn new(
        words: Vec<u16>,
        timing: SiiTiming,
        read_size: SiiReadSize,
        fixed_bits: u16,
    ) -> Self {
        let mut interface = Self {
            words,
            timing,
            read_size,
            fixed_bits,
            errors: 0,
            pending: None,
            write_cycle_until_ns: 0,
        };
        interface.check_configuration();
        interface
    }

    fn check_configuration(&mut self) {
        if configuration_checksum(&self.words) as u16 == self.word(7) & 0x00FF {
            self.errors &= !STATUS_CHECKSUM_ERROR;
        } else {
            self.errors |= STATUS_CHECKSUM_ERROR;
        }
    }

    pub(crate) fn word(&self, address: u32) -> u16 {
        self.words.get(address as usize).copied().unwrap_or(0xFFFF)
    }

    pub(crate) fn words(&self) -> &[u16] {
        &self.words
    }

    pub(crate) fn checksum_ok(&self) -> bool {
        self.errors & STATUS_CHECKSUM_ERROR == 0
    }

    /// Register 0x0502-0x0503 as the master reads it at `now_ns`.
    pub(crate) fn control_status(&self, now_ns: u64) -> u16 {
        let size = match self.read_size {
            SiiReadSize::Bytes4 => 0,
            SiiReadSize::Bytes8 => STATUS_READ_SIZE_8,
        };
        let busy = match self.pending {
            Some(pending) if now_ns < pending.done_at_ns => pending.command | STATUS_BUSY,
            _ => 0,
        };
        self.fixed_bits | size | busy | self.errors
    }

    /// Finishes the pending command if its time has come.
    pub(crate) fn poll(&mut self, now_ns: u64) -> Option<Completion> {
        let pending = self
            .pending
            .filter(|pending| now_ns >= pending.done_at_ns)?;
        self.pending = None;
        Some(match pending.command {
            COMMAND_READ => {
                let mut data = [0; 8];
                let words = self.read_size.bytes() / 2;
                for (offset, chunk) in data.chunks_mut(2).take(words).enumerate() {
                    chunk.copy_from_slice(
                        &self
                            .word(pending.word_address + offset as u32)
                            .to_le_bytes(),
                    );
                }
                Completion::Read(data)
            }
            COMMAND_WRITE => {
                self.words[pending.word_address as usize] = pending.write_word;
                self.write_cycle_until_ns = pending
                    .done_at_ns
                    .saturating_add(self.timing.write_cycle_ns);
                Completion::Write
            }
            _ => {
                self.check_configuration();
                Completion::Reload
            }
        })
    }

    /// The master wrote `control` (0x0502) with `word_address` (0x0504) and `data` (0x0508)
    /// in place. A command while busy is ignored, as the ESC does.
    pub(crate) fn command(&mut self, now_ns: u64, control: u16, word_address: u32, data: u16) {
        if self.pending.is_some() {
            return;
        }
        self.errors &= !(STATUS_COMMAND_ERROR | STATUS_WRITE_ERROR);
        let command = control & COMMAND_MASK;
        if command == 0 {
            return;
        }
        if command.count_ones() > 1 {
            self.errors |= STATUS_COMMAND_ERROR;
            return;
        }
        if command == COMMAND_WRITE && control & CONTROL_WRITE_ENABLE == 0 {
            self.errors |= STATUS_WRITE_ERROR;
            return;
        }
        // The image is the whole chip: a word beyond it does not acknowledge its address.
        if command == COMMAND_WRITE && word_address as usize >= self.words.len() {
            self.errors |= STATUS_COMMAND_ERROR;
            return;
        }
        let cycle_left = self.write_cycle_until_ns.saturating_sub(now_ns);
        if cycle_left > self.timing.acknowledge_wait_ns {
            self.errors |= STATUS_COMMAND_ERROR;
            return;
        }
        let busy = match command {
            COMMAND_WRITE => self.timing.write_busy_ns,
            _ => self.timing.read_busy_ns,
        };
        self.pending = Some(Pending {
            command,
            word_address,
            write_word: data,
            done_at_ns: now_ns.saturating_add(cycle_left).saturating_add(busy),
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn interface() -> EepromInterface {
        let mut words = vec![0u16; 64];
        words[0] = 0x0D00;
        words[7] = 0x0046;
        words[8] = 0x0002;
        words[9] = 0x0000;
        words[10] = 0x2C52;
        words[11] = 0x044C;
        EepromInterface::new(words, SiiTiming::default(), SiiReadSize::Bytes8, 0)
    }

    #[test]
    fn the_ek1100_configuration_checksum_is_0x46() {
        let interface = interface();
        assert!(interface.checksum_ok());
        assert_eq!(interface.control_status(0), 0x0040);
    }

    #[test]
    fn a_read_is_busy_for_its_time_then_delivers_eight_bytes() {
        let mut interface = interface();
        interface.command(1_000, COMMAND_READ, 8, 0);
        assert_eq!(interface.control_status(1_000), 0x8140);
        let busy_end = 1_000 + SiiTiming::default().read_busy_ns;
        assert_eq!(interface.poll(busy_end - 1), None);
        assert_eq!(interface.control_status(busy_end - 1), 0x8140);
        assert_eq!(
            interface.poll(busy_end),
            Some(Completion::Read([0x02, 0, 0, 0, 0x52, 0x2C, 0x4C, 0x04]))
        );
        assert_eq!(interface.control_status(busy_end), 0x0040);
    }

    #[test]
    fn four_byte_devices_deliver_two_words() {
        let mut interface = EepromInterface::new(
            vec![1, 2, 3, 4],
            SiiTiming::default(),
            SiiReadSize::Bytes4,
            0x0010,
        );
        assert_eq!(interface.control_status(0) & 0x0050, 0x0010);
        interface.command(0, COMMAND_READ, 1, 0);
        assert_eq!(
            interface.poll(u64::MAX),
            Some(Completion::Read([2, 0, 3, 0, 0, 0, 0, 0]))
        );
    }

    #[test]
    fn writes_need_write_enable_and_wait_for_the_write_cycle() {
        let mut interface = interface();
        interface.command(0, COMMAND_WRITE, 4, 0xABCD);
        assert_eq!(
            interface.control_status(0) & STATUS_WRITE_ERROR,
            STATUS_WRITE_ERROR
        );
        interface.command(0, COMMAND_WRITE | CONTROL_WRITE_ENABLE, 4, 0xABCD);
        assert_eq!(interface.control_status(0) & STATUS_WRITE_ERROR, 0);
        let timing = SiiTiming::default();
        assert_eq!(
            interface.poll(timing.write_busy_ns),
            Some(Completion::Write)
        );
        assert_eq!(interface.word(4), 0xABCD);
        let cycle_end = timing.write_busy_ns + timing.write_cycle_ns;
        let early = cycle_end - timing.acknowledge_wait_ns - 1;
        interface.command(early, COMMAND_WRITE | CONTROL_WRITE_ENABLE, 7, 0x0052);
        assert_eq!(interface.control_status(early), 0x2040);
        let late = cycle_end - timing.acknowledge_wait_ns;
        interface.command(late, COMMAND_WRITE | CONTROL_WRITE_ENABLE, 7, 0x0052);
        assert_eq!(interface.control_status(late), 0x8240);
        assert_eq!(interface.poll(cycle_end + timing.write_busy_ns - 1), None);
        assert_eq!(
            interface.poll(cycle_end + timing.write_busy_ns),
            Some(Completion::Write)
        );
        assert_eq!(interface.word(7), 0x0052);
    }

    #[test]
    fn two_commands_at_once_are_a_command_error_and_busy_ignores_commands() {
        let mut interface = interface();
        interface.command(0, COMMAND_READ | COMMAND_RELOAD, 0, 0);
        assert_eq!(interface.control_status(0), 0x2040);
        interface.command(0, COMMAND_READ, 0, 0);
        assert_eq!(interface.control_status(0), 0x8140);
        interface.command(1, COMMAND_RELOAD, 0, 0);
        assert_eq!(interface.control_status(1), 0x8140);
    }
}
