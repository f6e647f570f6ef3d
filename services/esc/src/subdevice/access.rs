//! The master's access to one SubDevice's memory: which bytes exist and may be written, the
//! sync managers guarding their buffers (mailbox full/empty, channels the application keeps
//! closed), and the FMMUs' bit-wise copies.
//!
//! Owns the access rules only; what a written register makes the device do is in the parent.

use super::{PortTimes, SubDevice, Watchdog};
use crate::al::AlState;
use crate::description::AlBehaviour;
use crate::fmmu::Overlap;
use crate::frame::MAX_DATAGRAM_DATA_LEN;
use crate::registers::{self as reg, PRESENT, WRITABLE};
use crate::sync_manager::{SmDirection, SmMode, SyncManagerConfig};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Access {
    Read,
    Write,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum ReadInto {
    Replace,
    Or,
}

/// The enabled sync managers of one access, without allocating.
pub(super) struct Windows {
    entries: [(usize, SyncManagerConfig); 16],
    count: usize,
}

impl Windows {
    pub(super) fn find(&self, address: u32) -> Option<(usize, SyncManagerConfig)> {
        self.entries[..self.count]
            .iter()
            .find(|(_, config)| config.contains(address))
            .copied()
    }
}

impl SubDevice {
    pub(super) fn readable(&self, address: u32) -> bool {
        if address < u32::from(reg::PROCESS_RAM_START) {
            self.attributes.of(address as u16) & PRESENT != 0
        } else {
            (address as usize) < self.memory.len()
        }
    }

    pub(super) fn writable(&self, address: u32) -> bool {
        if address < u32::from(reg::PROCESS_RAM_START) {
            self.attributes.of(address as u16) & WRITABLE != 0
        } else {
            (address as usize) < self.memory.len()
        }
    }

    /// The PDI (firmware) keeps a channel closed until its state allows it.
    pub(super) fn pdi_disabled(&self, config: &SyncManagerConfig) -> bool {
        match self.al_behaviour {
            AlBehaviour::DeviceEmulation => false,
            AlBehaviour::Application { .. } => match config.mode() {
                SmMode::Mailbox => self.al.state == AlState::Init,
                _ => !matches!(self.al.state, AlState::SafeOp | AlState::Op),
            },
        }
    }

    pub(super) fn sm_allows(
        &self,
        index: usize,
        config: &SyncManagerConfig,
        access: Access,
    ) -> bool {
        if self.pdi_disabled(config) {
            return false;
        }
        let full = self.sync_managers[index].mailbox_full;
        match (config.mode(), config.direction(), access) {
            (SmMode::Mailbox, SmDirection::MasterWrites, Access::Write) => !full,
            (SmMode::Mailbox, SmDirection::MasterReads, Access::Read) => full,
            (SmMode::Buffered, SmDirection::MasterWrites, _) => true,
            (SmMode::Buffered, SmDirection::MasterReads, Access::Read) => true,
            _ => false,
        }
    }

    pub(super) fn windows(&self) -> Windows {
        let mut windows = Windows {
            entries: [(0, SyncManagerConfig::default()); 16],
            count: 0,
        };
        for index in 0..self.sync_managers.len() {
            let config = self.sm_config(index);
            if config.is_active() {
                windows.entries[windows.count] = (index, config);
                windows.count += 1;
            }
        }
        windows
    }

    /// Reads through the access rules; returns how many bytes were read.
    pub(super) fn ecat_read(
        &mut self,
        address: u32,
        out: &mut [u8],
        into: ReadInto,
        times: PortTimes,
    ) -> usize {
        if address < u32::from(reg::PROCESS_RAM_START) {
            self.refresh_registers(times.arrival_ns);
        }
        let windows = self.windows();
        let mut count = 0;
        let mut read_complete = 0u16;
        for (offset, byte) in out.iter_mut().enumerate() {
            let at = address + offset as u32;
            if !self.readable(at) {
                continue;
            }
            if let Some((index, config)) = windows.find(at) {
                if !self.sm_allows(index, &config, Access::Read) {
                    continue;
                }
                if at == config.last_address() {
                    read_complete |= 1 << index;
                }
            }
            let value = self.memory[at as usize];
            match into {
                ReadInto::Replace => *byte = value,
                ReadInto::Or => *byte |= value,
            }
            count += 1;
        }
        let al_status = u32::from(reg::AL_STATUS);
        if address <= al_status && al_status < address + out.len() as u32 {
            self.al_event = false;
        }
        for index in 0..self.sync_managers.len() {
            if read_complete & (1 << index) != 0 && self.sm_config(index).mode() == SmMode::Mailbox
            {
                self.sync_managers[index].complete_read();
            }
        }
        count
    }

    /// Writes through the access rules, then lets the written registers take effect; returns
    /// whether any byte was written.
    pub(super) fn ecat_write(&mut self, address: u32, data: &[u8], times: PortTimes) -> bool {
        if address < u32::from(reg::PROCESS_RAM_START) {
            self.refresh_registers(times.arrival_ns);
        }
        let windows = self.windows();
        let mut any = false;
        let mut registers_written: Option<(u32, u32)> = None;
        let mut write_complete = 0u16;
        for (offset, &byte) in data.iter().enumerate() {
            let at = address + offset as u32;
            if !self.writable(at) {
                continue;
            }
            if let Some((index, config)) = windows.find(at) {
                if !self.sm_allows(index, &config, Access::Write) {
                    continue;
                }
                if at == config.last_address() {
                    write_complete |= 1 << index;
                }
            }
            self.memory[at as usize] = byte;
            any = true;
            if at < u32::from(reg::PROCESS_RAM_START) {
                registers_written = Some(match registers_written {
                    Some((first, _)) => (first, at),
                    None => (at, at),
                });
            }
        }
        for index in 0..self.sync_managers.len() {
            if write_complete & (1 << index) != 0 {
                self.on_buffer_written(index, times.arrival_ns);
            }
        }
        if let Some((first, last)) = registers_written {
            self.on_registers_written(first, last, times);
        }
        any
    }

    pub(super) fn on_buffer_written(&mut self, index: usize, now_ns: u64) {
        let config = self.sm_config(index);
        match config.mode() {
            SmMode::Mailbox => {
                self.sync_managers[index].complete_write();
            }
            SmMode::Buffered => {
                let start = usize::from(config.start);
                let end = start + usize::from(config.length);
                let state = &mut self.sync_managers[index];
                state.committed.clear();
                state.committed.extend_from_slice(&self.memory[start..end]);
                state.written = true;
                if config.triggers_watchdog() {
                    self.watchdog = Watchdog {
                        last_trigger_ns: Some(now_ns),
                        expired: false,
                    };
                }
            }
            SmMode::Reserved => {}
        }
    }

    pub(super) fn fmmu_read(
        &mut self,
        overlap: Overlap,
        frame: &mut [u8],
        times: PortTimes,
    ) -> bool {
        let physical_byte = overlap.physical_bit / 8;
        if overlap.is_byte_aligned() {
            let start = overlap.frame_bit / 8;
            let end = start + overlap.bits / 8;
            return self.ecat_read(
                physical_byte,
                &mut frame[start..end],
                ReadInto::Replace,
                times,
            ) > 0;
        }
        let span = physical_span(overlap);
        let mut physical = [0u8; MAX_DATAGRAM_DATA_LEN + 1];
        if self.ecat_read(
            physical_byte,
            &mut physical[..span],
            ReadInto::Replace,
            times,
        ) == 0
        {
            return false;
        }
        let first_bit = (overlap.physical_bit % 8) as usize;
        for bit in 0..overlap.bits {
            let value = get_bit(&physical, first_bit + bit);
            set_bit(frame, overlap.frame_bit + bit, value);
        }
        true
    }

    pub(super) fn fmmu_write(&mut self, overlap: Overlap, frame: &[u8], times: PortTimes) -> bool {
        let physical_byte = overlap.physical_bit / 8;
        if overlap.is_byte_aligned() {
            let start = overlap.frame_bit / 8;
            let end = start + overlap.bits / 8;
            return self.ecat_write(physical_byte, &frame[start..end], times);
        }
        let span = physical_span(overlap);
        let mut physical = [0u8; MAX_DATAGRAM_DATA_LEN + 1];
        for (offset, byte) in physical[..span].iter_mut().enumerate() {
            *byte = self
                .memory
                .get(physical_byte as usize + offset)
                .copied()
                .unwrap_or(0);
        }
        let first_bit = (overlap.physical_bit % 8) as usize;
        for bit in 0..overlap.bits {
            set_bit(
                &mut physical,
                first_bit + bit,
                get_bit(frame, overlap.frame_bit + bit),
            );
        }
        self.ecat_write(physical_byte, &physical[..span], times)
    }
}

fn physical_span(overlap: Overlap) -> usize {
    let first = overlap.physical_bit as usize;
    let last = first + overlap.bits - 1;
    last / 8 - first / 8 + 1
}

fn get_bit(bytes: &[u8], bit: usize) -> bool {
    bytes[bit / 8] & (1 << (bit % 8)) != 0
}

fn set_bit(bytes: &mut [u8], bit: usize, value: bool) {
    if value {
        bytes[bit / 8] |= 1 << (bit % 8);
    } else {
        bytes[bit / 8] &= !(1 << (bit % 8));
    }
}
