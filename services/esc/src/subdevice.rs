//! One emulated SubDevice: its register file and process RAM with the master's access rules,
//! the datagram commands as one device answers them, the AL state machine, the SII EEPROM
//! interface, sync managers with the mailbox, FMMUs, the sync-manager watchdog and the
//! distributed clock.
//!
//! Owns everything one ESC does with a datagram that passes it, and the process image the
//! device model behind it reads and writes between frames (the access rules are in
//! `subdevice/access.rs`, the firmware's AL, mailbox and watchdog rules in
//! `subdevice/application.rs`). It must not know about the other devices of the ring (the
//! [`crate::chain::Chain`] does) or read a clock (time comes in).

mod access;
mod application;

use std::collections::VecDeque;

use access::ReadInto;

use crate::al::{AlState, AlStatusCode, AL_ERROR_FLAG};
use crate::dc::{self, DcClock, Sync0};
use crate::description::{
    check_process_data, AlBehaviour, DcUnit, DescriptionError, EscDescription, ProcessDataSm,
};
use crate::eeprom::{Completion, EepromInterface};
use crate::fmmu::Fmmu;
use crate::frame::{Command, DatagramMut, MAX_DATAGRAM_DATA_LEN};
use crate::mailbox::MailboxHandler;
use crate::registers::{self as reg, RegisterAttributes};
use crate::sii::SiiImage;
use crate::sync_manager::{self, SmDirection, SmMode, SmState, SyncManagerConfig};

/// Reset contents of the receive-time registers of ports that never latched, as the captured
/// Beckhoff ESCs show them (0x0904 "hoff", 0x0908 zero, 0x090C "Verl").
const RECEIVE_TIME_RESET: [u8; 16] = *b"\0\0\0\0hoff\0\0\0\0Verl";
/// 0x0400 reset value: (2498 + 2) * 40 ns = 100 us per watchdog tick.
const WATCHDOG_DIVIDER_RESET: u16 = 0x09C2;
/// 0x0410 and 0x0420 reset value: 1000 ticks = 100 ms.
const WATCHDOG_TIME_RESET: u16 = 0x03E8;
const WATCHDOG_TICK_UNIT_NS: u64 = 40;
/// SII words of the standard mailbox (ETG.2010 Table 2): out offset, out size, in offset, in size.
const SII_STANDARD_MAILBOX: u32 = 0x18;
const SII_BOOTSTRAP_MAILBOX: u32 = 0x14;
const MAILBOX_HEADER_LEN: usize = 6;
/// DL control bit 24: answer FPxx datagrams addressed to the station alias.
const DL_CONTROL_ALIAS_ENABLE: u8 = 0x01;
const ECAT_EVENT_AL_STATUS: u16 = 1 << 3;

/// When a frame passed the device, in ns of the emulator's clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct PortTimes {
    /// The frame arrived at port 0 (from the master).
    pub(crate) arrival_ns: u64,
    /// The frame came back at port 1 from the devices behind; `None` for the last device.
    pub(crate) return_ns: Option<u64>,
}

/// Things that happened which the wire does not show, for the device model and the tests.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SubDeviceCounters {
    pub mailbox_requests: u64,
    /// Requests that found no handler and were dropped.
    pub mailbox_requests_unanswered: u64,
    pub mailbox_replies: u64,
    /// Replies longer than the mailbox-in sync manager, cut to its length.
    pub mailbox_replies_truncated: u64,
    pub watchdog_expiries: u64,
}

#[derive(Debug, Clone, Copy)]
struct AlRuntime {
    state: AlState,
    error: bool,
    code: AlStatusCode,
    /// Register 0x0130-0x0131 in device emulation: the AL control as written.
    mirrored: Option<[u8; 2]>,
    pending: Option<PendingAlRequest>,
}

#[derive(Debug, Clone, Copy)]
struct PendingAlRequest {
    control: u8,
    due_ns: u64,
}

#[derive(Debug, Clone, Copy, Default)]
struct Watchdog {
    last_trigger_ns: Option<u64>,
    expired: bool,
}

/// An emulated SubDevice (ESC plus the behaviour of its firmware at the AL and mailbox).
pub struct SubDevice {
    description: EscDescription,
    al_behaviour: AlBehaviour,
    attributes: RegisterAttributes,
    memory: Vec<u8>,
    eeprom: EepromInterface,
    al: AlRuntime,
    sync_managers: Vec<SmState>,
    mailbox_handler: Option<Box<dyn MailboxHandler + Send>>,
    mailbox_replies: VecDeque<Vec<u8>>,
    last_mailbox_reply: Option<Vec<u8>>,
    clock: DcClock,
    watchdog: Watchdog,
    downstream_connected: bool,
    al_event: bool,
    counters: SubDeviceCounters,
}

impl core::fmt::Debug for SubDevice {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("SubDevice")
            .field("configured_address", &self.configured_address())
            .field("al_state", &self.al.state)
            .field("al_error", &self.al.error)
            .field("al_status_code", &self.al.code)
            .finish_non_exhaustive()
    }
}

impl SubDevice {
    /// A SubDevice in INIT as after power-on: the ESC loaded its configuration area (words 0-7,
    /// alias from word 4) from `sii` if its checksum is right.
    pub fn new(sii: &SiiImage, description: EscDescription) -> Result<Self, DescriptionError> {
        description.check()?;
        let identity = &description.identity;
        let ram_len = usize::from(identity.ram_size_kib) * 1024;
        let mut memory = vec![0u8; usize::from(reg::PROCESS_RAM_START) + ram_len];
        memory[0] = identity.esc_type;
        memory[1] = identity.revision;
        memory[2..4].copy_from_slice(&identity.build.to_le_bytes());
        memory[4] = identity.fmmu_count;
        memory[5] = identity.sync_manager_count;
        memory[6] = identity.ram_size_kib;
        memory[7] = identity.port_descriptor;
        memory[8..10].copy_from_slice(&identity.features.to_le_bytes());
        put_u16(&mut memory, reg::WATCHDOG_DIVIDER, WATCHDOG_DIVIDER_RESET);
        put_u16(&mut memory, reg::PDI_WATCHDOG_TIME, WATCHDOG_TIME_RESET);
        put_u16(&mut memory, reg::SM_WATCHDOG_TIME, WATCHDOG_TIME_RESET);
        if identity.dc != DcUnit::None {
            let start = usize::from(reg::DC_PORT0_RECEIVE_TIME);
            memory[start..start + 16].copy_from_slice(&RECEIVE_TIME_RESET);
        }
        let eeprom = EepromInterface::new(
            sii.words().to_vec(),
            description.sii_timing,
            identity.sii_read_size,
            identity.sii_control_fixed_bits,
        );
        let device_emulation = sii.word(0) & 0x0100 != 0;
        let al_behaviour = description.al_behaviour.unwrap_or(if device_emulation {
            AlBehaviour::DeviceEmulation
        } else {
            AlBehaviour::Application {
                response_delay_ns: 0,
            }
        });
        let mut device = Self {
            attributes: RegisterAttributes::for_identity(identity),
            sync_managers: vec![SmState::default(); usize::from(identity.sync_manager_count)],
            clock: DcClock::new(description.local_clock_origin_ns),
            al_behaviour,
            memory,
            eeprom,
            al: AlRuntime {
                state: AlState::Init,
                error: false,
                code: AlStatusCode::NO_ERROR,
                mirrored: None,
                pending: None,
            },
            mailbox_handler: None,
            mailbox_replies: VecDeque::new(),
            last_mailbox_reply: None,
            watchdog: Watchdog::default(),
            downstream_connected: false,
            al_event: false,
            counters: SubDeviceCounters::default(),
            description,
        };
        device.load_configuration_area();
        Ok(device)
    }

    /// The handler that answers the mailbox (e.g. the CoE SDO server).
    pub fn with_mailbox_handler(mut self, handler: Box<dyn MailboxHandler + Send>) -> Self {
        self.set_mailbox_handler(handler);
        self
    }

    pub fn set_mailbox_handler(&mut self, mut handler: Box<dyn MailboxHandler + Send>) {
        handler.on_al_state(self.al.state);
        self.mailbox_handler = Some(handler);
    }

    /// The process data the application expects from the next PRE-OP -> SAFE-OP on, e.g.
    /// after the master assigned other PDOs over CoE.
    pub fn set_process_data(
        &mut self,
        process_data: Vec<ProcessDataSm>,
    ) -> Result<(), DescriptionError> {
        check_process_data(&process_data, self.description.identity.sync_manager_count)?;
        self.description.process_data = process_data;
        Ok(())
    }

    pub fn description(&self) -> &EscDescription {
        &self.description
    }

    pub fn al_behaviour(&self) -> AlBehaviour {
        self.al_behaviour
    }

    pub fn al_state(&self) -> AlState {
        self.al.state
    }

    /// AL status bit 4: an error is indicated and waits for the master's acknowledge.
    pub fn al_error(&self) -> bool {
        self.al.error
    }

    pub fn al_status_code(&self) -> AlStatusCode {
        self.al.code
    }

    /// The application signals an error (e.g. a drive fault): the device falls back to
    /// `state` if that is below its current state, indicates the error and shows `code`.
    pub fn raise_al_error(&mut self, state: AlState, code: AlStatusCode) {
        if self.al.state.is_above(state) {
            self.enter(state);
        }
        self.fail(self.al.state, code);
    }

    /// Register 0x0010.
    pub fn configured_address(&self) -> u16 {
        get_u16(&self.memory, reg::CONFIGURED_STATION_ADDRESS)
    }

    /// Register 0x0012.
    pub fn station_alias(&self) -> u16 {
        get_u16(&self.memory, reg::CONFIGURED_STATION_ALIAS)
    }

    /// The EEPROM contents, with the master's writes.
    pub fn eeprom_words(&self) -> &[u16] {
        self.eeprom.words()
    }

    /// The registers and process RAM as the master last left them (dynamic registers as of the
    /// last datagram).
    pub fn memory(&self) -> &[u8] {
        &self.memory
    }

    pub fn counters(&self) -> SubDeviceCounters {
        self.counters
    }

    pub fn sync_manager(&self, sm: u8) -> Option<SyncManagerConfig> {
        (sm < self.description.identity.sync_manager_count).then(|| self.sm_config(usize::from(sm)))
    }

    pub fn fmmu(&self, index: u8) -> Option<Fmmu> {
        (index < self.description.identity.fmmu_count).then(|| self.fmmu_config(usize::from(index)))
    }

    /// The last complete buffer the master wrote into output sync manager `sm` (RxPDO), as the
    /// application reads it; `None` if `sm` is not an enabled process-data output channel.
    pub fn outputs(&self, sm: u8) -> Option<&[u8]> {
        let index = usize::from(sm);
        let config = self.sync_manager(sm)?;
        let is_output = config.is_active()
            && config.mode() == SmMode::Buffered
            && config.direction() == SmDirection::MasterWrites;
        is_output.then(|| self.sync_managers[index].committed.as_slice())
    }

    /// The memory of input sync manager `sm` (TxPDO) for the application to fill between
    /// frames; `None` if `sm` is not an enabled process-data input channel.
    pub fn inputs_mut(&mut self, sm: u8) -> Option<&mut [u8]> {
        let config = self.sync_manager(sm)?;
        let is_input = config.is_active()
            && config.mode() == SmMode::Buffered
            && config.direction() == SmDirection::MasterReads;
        let start = usize::from(config.start);
        let end = start + usize::from(config.length);
        (is_input && end <= self.memory.len()).then(|| &mut self.memory[start..end])
    }

    /// The outputs may drive the process: OP, at least one complete output buffer since
    /// SAFE-OP (when the device has output channels), and the watchdog has not expired.
    pub fn outputs_valid(&self) -> bool {
        let output_channels = (0..self.sync_managers.len())
            .map(|index| self.sm_config(index))
            .enumerate()
            .filter(|(_, config)| {
                config.is_active()
                    && config.mode() == SmMode::Buffered
                    && config.direction() == SmDirection::MasterWrites
            })
            .map(|(index, _)| index);
        let mut any_channel = false;
        let mut all_written = true;
        for index in output_channels {
            any_channel = true;
            all_written &= self.sync_managers[index].written;
        }
        self.al.state == AlState::Op && !self.watchdog.expired && (!any_channel || all_written)
    }

    /// The sync-manager watchdog expired and no complete output buffer has arrived since.
    pub fn watchdog_expired(&self) -> bool {
        self.watchdog.expired
    }

    /// The watchdog time from 0x0400 and 0x0420, in ns; 0 disables the watchdog.
    pub fn watchdog_time_ns(&self) -> u64 {
        let divider = u64::from(get_u16(&self.memory, reg::WATCHDOG_DIVIDER));
        let ticks = u64::from(get_u16(&self.memory, reg::SM_WATCHDOG_TIME));
        ticks * (divider + 2) * WATCHDOG_TICK_UNIT_NS
    }

    /// Register 0x0910 at `now_ns`; `None` without a system-time unit.
    pub fn system_time_ns(&self, now_ns: u64) -> Option<u64> {
        (self.description.identity.dc == DcUnit::SystemTime64)
            .then(|| self.clock.system_time(now_ns, self.dc_offset()))
    }

    /// The SYNC0 schedule when the master activated the cyclic unit and SYNC0 (0x0981 = 3).
    pub fn sync0(&self) -> Option<Sync0> {
        if self.description.identity.dc != DcUnit::SystemTime64 {
            return None;
        }
        let activation = self.memory[usize::from(reg::DC_ACTIVATION)];
        (activation & 0x03 == 0x03).then(|| Sync0 {
            start_time_ns: get_u64(&self.memory, reg::DC_SYNC0_START_TIME),
            cycle_time_ns: get_u32(&self.memory, reg::DC_SYNC0_CYCLE_TIME),
        })
    }

    pub(crate) fn set_downstream_connected(&mut self, connected: bool) {
        self.downstream_connected = connected;
    }

    /// What the device's firmware and EEPROM do while time passes without frames: finish an
    /// EEPROM command, act on a delayed AL request, let the watchdog expire, answer a mailbox.
    pub fn poll(&mut self, now_ns: u64) {
        match self.eeprom.poll(now_ns) {
            Some(Completion::Read(data)) => {
                let start = usize::from(reg::SII_DATA);
                let len = self.description.identity.sii_read_size.bytes();
                self.memory[start..start + len].copy_from_slice(&data[..len]);
            }
            Some(Completion::Reload) => self.load_configuration_area(),
            Some(Completion::Write) | None => {}
        }
        if let Some(pending) = self.al.pending {
            if now_ns >= pending.due_ns {
                self.al.pending = None;
                self.run_al_request(pending.control);
            }
        }
        self.check_watchdog(now_ns);
        self.service_mailbox();
    }

    /// One datagram passing this device: addressing, access, working counter, IRQ.
    pub(crate) fn process_datagram(&mut self, datagram: &mut DatagramMut, times: PortTimes) {
        let command = datagram.command();
        let adp = datagram.adp();
        match command {
            Command::Nop => {}
            Command::Aprd | Command::Apwr | Command::Aprw | Command::Armw => {
                datagram.set_adp(adp.wrapping_add(1));
                self.physical(command, adp == 0, datagram, times);
            }
            Command::Fprd | Command::Fpwr | Command::Fprw | Command::Frmw => {
                let addressed = self.answers_to(adp);
                self.physical(command, addressed, datagram, times);
            }
            Command::Brd | Command::Bwr | Command::Brw => {
                datagram.set_adp(adp.wrapping_add(1));
                self.physical(command, true, datagram, times);
            }
            Command::Lrd | Command::Lwr | Command::Lrw => self.logical(command, datagram, times),
        }
        let events = self.event_request() & get_u16(&self.memory, reg::ECAT_EVENT_MASK);
        datagram.set_irq(datagram.irq() | events);
    }

    fn answers_to(&self, adp: u16) -> bool {
        let alias_enabled =
            self.memory[usize::from(reg::DL_CONTROL) + 3] & DL_CONTROL_ALIAS_ENABLE != 0;
        adp == self.configured_address() || (alias_enabled && adp == self.station_alias())
    }

    fn physical(
        &mut self,
        command: Command,
        addressed: bool,
        datagram: &mut DatagramMut,
        times: PortTimes,
    ) {
        let ado = u32::from(datagram.ado());
        let len = datagram.data.len();
        let increment = match command {
            Command::Aprd | Command::Fprd if addressed => {
                u16::from(self.ecat_read(ado, datagram.data, ReadInto::Replace, times) > 0)
            }
            Command::Apwr | Command::Fpwr | Command::Bwr if addressed => {
                u16::from(self.ecat_write(ado, datagram.data, times))
            }
            Command::Aprw | Command::Fprw if addressed => {
                let mut incoming = [0u8; MAX_DATAGRAM_DATA_LEN];
                incoming[..len].copy_from_slice(datagram.data);
                let read = self.ecat_read(ado, datagram.data, ReadInto::Replace, times) > 0;
                let written = self.ecat_write(ado, &incoming[..len], times);
                u16::from(read) + 2 * u16::from(written)
            }
            Command::Brd => u16::from(self.ecat_read(ado, datagram.data, ReadInto::Or, times) > 0),
            Command::Brw => {
                let mut previous = [0u8; MAX_DATAGRAM_DATA_LEN];
                let read = self.ecat_read(ado, &mut previous[..len], ReadInto::Replace, times) > 0;
                let written = self.ecat_write(ado, datagram.data, times);
                for (byte, old) in datagram.data.iter_mut().zip(&previous[..len]) {
                    *byte |= old;
                }
                u16::from(read) + 2 * u16::from(written)
            }
            // The addressed device reads, every other one writes what the frame carries.
            Command::Armw | Command::Frmw if addressed => {
                u16::from(self.ecat_read(ado, datagram.data, ReadInto::Replace, times) > 0)
            }
            Command::Armw | Command::Frmw => u16::from(self.ecat_write(ado, datagram.data, times)),
            _ => 0,
        };
        datagram.add_wkc(increment);
    }

    fn logical(&mut self, command: Command, datagram: &mut DatagramMut, times: PortTimes) {
        let address = datagram.logical_address();
        let len = datagram.data.len();
        let mut incoming = [0u8; MAX_DATAGRAM_DATA_LEN];
        incoming[..len].copy_from_slice(datagram.data);
        let mut read = false;
        let mut written = false;
        let reads = matches!(command, Command::Lrd | Command::Lrw);
        let writes = matches!(command, Command::Lwr | Command::Lrw);
        for index in 0..usize::from(self.description.identity.fmmu_count) {
            let fmmu = self.fmmu_config(index);
            if !(reads && fmmu.read) {
                continue;
            }
            if let Some(overlap) = fmmu.overlap(address, len) {
                read |= self.fmmu_read(overlap, datagram.data, times);
            }
        }
        for index in 0..usize::from(self.description.identity.fmmu_count) {
            let fmmu = self.fmmu_config(index);
            if !(writes && fmmu.write) {
                continue;
            }
            if let Some(overlap) = fmmu.overlap(address, len) {
                written |= self.fmmu_write(overlap, &incoming[..len], times);
            }
        }
        let write_increment = if command == Command::Lrw { 2 } else { 1 };
        datagram.add_wkc(u16::from(read) + write_increment * u16::from(written));
    }

    fn on_registers_written(&mut self, first: u32, last: u32, times: PortTimes) {
        let touches = |start: u16, len: u16| {
            let start = u32::from(start);
            first < start + u32::from(len) && start <= last
        };
        if touches(reg::AL_CONTROL, 2) {
            self.al_control_written(times.arrival_ns);
        }
        if touches(reg::SM_WATCHDOG_COUNTER, 1) {
            self.memory[usize::from(reg::SM_WATCHDOG_COUNTER)] = 0;
        }
        if touches(reg::PDI_WATCHDOG_COUNTER, 1) {
            self.memory[usize::from(reg::PDI_WATCHDOG_COUNTER)] = 0;
        }
        if touches(0x0300, 0x14) {
            self.memory[0x0300..0x0314].fill(0);
        }
        if touches(reg::SII_CONTROL, 2) {
            let control = get_u16(&self.memory, reg::SII_CONTROL);
            let address = get_u32(&self.memory, reg::SII_ADDRESS);
            let data = get_u16(&self.memory, reg::SII_DATA);
            self.eeprom
                .command(times.arrival_ns, control, address, data);
        }
        for index in 0..self.sync_managers.len() {
            if touches(reg::SM_BASE + index as u16 * reg::SM_LEN, reg::SM_LEN) {
                self.sm_registers_written(index);
            }
        }
        if touches(reg::DC_PORT0_RECEIVE_TIME, 4) {
            self.latch_receive_times(times);
        }
        if self.description.identity.dc == DcUnit::SystemTime64 && touches(reg::DC_SYSTEM_TIME, 8) {
            let received = get_u64(&self.memory, reg::DC_SYSTEM_TIME);
            let delay = get_u32(&self.memory, reg::DC_SYSTEM_TIME_DELAY);
            let offset = self.dc_offset();
            let difference = self
                .clock
                .compensate(times.arrival_ns, offset, delay, received);
            put_u32(
                &mut self.memory,
                reg::DC_SYSTEM_TIME_DIFFERENCE,
                dc::difference_register(difference),
            );
        }
    }

    fn latch_receive_times(&mut self, times: PortTimes) {
        let arrival = self.clock.local_time(times.arrival_ns);
        put_u32(&mut self.memory, reg::DC_PORT0_RECEIVE_TIME, arrival as u32);
        if let Some(return_ns) = times.return_ns {
            put_u32(
                &mut self.memory,
                reg::DC_PORT0_RECEIVE_TIME + 4,
                self.clock.local_time(return_ns) as u32,
            );
        }
        if self.description.identity.dc == DcUnit::SystemTime64 {
            put_u64(
                &mut self.memory,
                reg::DC_RECEIVE_TIME_PROCESSING_UNIT,
                arrival,
            );
        }
    }

    fn sm_registers_written(&mut self, index: usize) {
        let config = self.sm_config(index);
        let state = &mut self.sync_managers[index];
        let resized = usize::from(config.length) != state.committed.len() && !state.written;
        if config.enabled != state.was_enabled || resized {
            state.was_enabled = config.enabled;
            state.reset_mailbox();
            state.written = false;
            state.committed.clear();
            state.committed.resize(usize::from(config.length), 0);
        }
        if config.repeat != state.repeat_seen {
            state.repeat_seen = config.repeat;
            let is_mailbox_in =
                config.mode() == SmMode::Mailbox && config.direction() == SmDirection::MasterReads;
            if is_mailbox_in && config.is_active() {
                if let Some(reply) = self.last_mailbox_reply.take() {
                    self.load_mailbox_reply(index, &reply);
                    self.last_mailbox_reply = Some(reply);
                }
                self.sync_managers[index].repeat_ack = config.repeat;
            }
        }
    }

    /// Words 0-7 of the EEPROM into the registers they configure, as at power-on or reload.
    fn load_configuration_area(&mut self) {
        if !self.eeprom.checksum_ok() {
            return;
        }
        let words: [u16; 5] = core::array::from_fn(|address| self.eeprom.word(address as u32));
        put_u16(&mut self.memory, reg::PDI_CONTROL, words[0]);
        put_u16(&mut self.memory, reg::PDI_CONFIGURATION, words[1]);
        put_u16(&mut self.memory, 0x0982, words[2]);
        put_u16(&mut self.memory, reg::PDI_CONFIGURATION + 2, words[3]);
        put_u16(&mut self.memory, reg::CONFIGURED_STATION_ALIAS, words[4]);
    }

    fn dc_offset(&self) -> u64 {
        get_u64(&self.memory, reg::DC_SYSTEM_TIME_OFFSET)
    }

    fn event_request(&self) -> u16 {
        let mut events = if self.al_event {
            ECAT_EVENT_AL_STATUS
        } else {
            0
        };
        for index in 0..self.sync_managers.len().min(8) {
            if self.sync_managers[index].mailbox_full {
                events |= 1 << (4 + index);
            }
        }
        events
    }

    fn dl_status(&self) -> u16 {
        let mut status = 0x0001;
        if self.description.identity.pdi_watchdog_reloaded {
            status |= 0x0002;
        }
        for port in 0..4u16 {
            let connected = match port {
                0 => true,
                1 => self.downstream_connected,
                _ => false,
            };
            if connected {
                status |= 1 << (4 + port);
                status |= 1 << (9 + 2 * port);
            } else {
                status |= 1 << (8 + 2 * port);
            }
        }
        status
    }

    /// The registers whose value the ESC computes, as the master reads them at `now_ns`.
    fn refresh_registers(&mut self, now_ns: u64) {
        let dl_status = self.dl_status();
        put_u16(&mut self.memory, reg::DL_STATUS, dl_status);
        let al_status = match self.al.mirrored {
            Some(mirrored) if self.al_behaviour == AlBehaviour::DeviceEmulation => mirrored,
            _ => {
                let flag = if self.al.error { AL_ERROR_FLAG } else { 0 };
                [self.al.state.code() | flag, 0]
            }
        };
        let at = usize::from(reg::AL_STATUS);
        self.memory[at..at + 2].copy_from_slice(&al_status);
        put_u16(&mut self.memory, reg::AL_STATUS_CODE, self.al.code.0);
        let events = self.event_request();
        put_u16(&mut self.memory, reg::ECAT_EVENT_REQUEST, events);
        put_u16(
            &mut self.memory,
            reg::SM_WATCHDOG_STATUS,
            u16::from(!self.watchdog.expired),
        );
        put_u16(
            &mut self.memory,
            reg::SII_CONTROL,
            self.eeprom.control_status(now_ns),
        );
        for index in 0..self.sync_managers.len() {
            let config = self.sm_config(index);
            let state = &self.sync_managers[index];
            let base = usize::from(reg::SM_BASE) + index * usize::from(reg::SM_LEN);
            self.memory[base + 5] = sync_manager::status_register(&config, state);
            let pdi_control = u8::from(config.enabled && self.pdi_disabled(&config))
                | (u8::from(state.repeat_ack) << 1);
            self.memory[base + 7] = pdi_control;
        }
        if self.description.identity.dc == DcUnit::SystemTime64 {
            let system_time = self.clock.system_time(now_ns, self.dc_offset());
            put_u64(&mut self.memory, reg::DC_SYSTEM_TIME, system_time);
        }
    }

    fn sm_config(&self, index: usize) -> SyncManagerConfig {
        let base = usize::from(reg::SM_BASE) + index * usize::from(reg::SM_LEN);
        let mut bytes = [0u8; 8];
        bytes.copy_from_slice(&self.memory[base..base + 8]);
        SyncManagerConfig::from_registers(&bytes)
    }

    fn fmmu_config(&self, index: usize) -> Fmmu {
        let base = usize::from(reg::FMMU_BASE) + index * usize::from(reg::FMMU_LEN);
        let mut bytes = [0u8; 16];
        bytes.copy_from_slice(&self.memory[base..base + 16]);
        Fmmu::from_registers(&bytes)
    }
}

fn get_u16(memory: &[u8], address: u16) -> u16 {
    let at = usize::from(address);
    u16::from_le_bytes([memory[at], memory[at + 1]])
}

fn get_u32(memory: &[u8], address: u16) -> u32 {
    let at = usize::from(address);
    u32::from_le_bytes([memory[at], memory[at + 1], memory[at + 2], memory[at + 3]])
}

fn get_u64(memory: &[u8], address: u16) -> u64 {
    let at = usize::from(address);
    let mut bytes = [0u8; 8];
    bytes.copy_from_slice(&memory[at..at + 8]);
    u64::from_le_bytes(bytes)
}

fn put_u16(memory: &mut [u8], address: u16, value: u16) {
    let at = usize::from(address);
    memory[at..at + 2].copy_from_slice(&value.to_le_bytes());
}

fn put_u32(memory: &mut [u8], address: u16, value: u32) {
    let at = usize::from(address);
    memory[at..at + 4].copy_from_slice(&value.to_le_bytes());
}

fn put_u64(memory: &mut [u8], address: u16, value: u64) {
    let at = usize::from(address);
    memory[at..at + 8].copy_from_slice(&value.to_le_bytes());
}
