//! What a SubDevice is before it sees its first frame: the ESC's own identity registers
//! (0x0000-0x000F), the units it implements, the timing of its EEPROM and firmware, and the
//! process data its application expects.
//!
//! Owns the defaults of a typical ESC (ET1100-like) and their overrides. It must not hold
//! state that changes while frames are processed.

use thiserror::Error;

/// Why a description cannot be built into a SubDevice.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum DescriptionError {
    #[error("fmmu_count {value} exceeds {max}, the FMMU register block 0x0600-0x06FF")]
    TooManyFmmus { value: u8, max: u8 },
    #[error("sync_manager_count {value} exceeds {max}, the sync manager block 0x0800-0x087F")]
    TooManySyncManagers { value: u8, max: u8 },
    #[error("ram_size_kib {value} exceeds {max} KiB, the process RAM from 0x1000 to 0xFFFF")]
    RamTooLarge { value: u8, max: u8 },
    #[error("process data sync manager {sm} is not below sync_manager_count {count}")]
    ProcessDataSmOutOfRange { sm: u8, count: u8 },
}

/// How much of the distributed clock the ESC implements.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DcUnit {
    /// No DC registers at all (0x0900-0x09FF absent).
    None,
    /// Only the port receive-time latch 0x0900-0x090F, no system time (0x0910-0x09FF absent).
    ReceiveTimesOnly,
    /// Receive times, 64-bit system time, drift compensation and SYNC0/SYNC1.
    SystemTime64,
}

/// Bytes per SII read (register 0x0502 bit 6).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SiiReadSize {
    Bytes4,
    Bytes8,
}

impl SiiReadSize {
    pub fn bytes(self) -> usize {
        match self {
            SiiReadSize::Bytes4 => 4,
            SiiReadSize::Bytes8 => 8,
        }
    }
}

/// The ESC identity registers 0x0000-0x0009 and the units behind them.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EscIdentity {
    /// 0x0000, e.g. 0x11 ET1100, 0x12 ET1200.
    pub esc_type: u8,
    /// 0x0001.
    pub revision: u8,
    /// 0x0002-0x0003.
    pub build: u16,
    /// 0x0004, at most 16.
    pub fmmu_count: u8,
    /// 0x0005, at most 16.
    pub sync_manager_count: u8,
    /// 0x0006, process RAM in KiB from 0x1000 on, at most 60.
    pub ram_size_kib: u8,
    /// 0x0007, two bits per port: 0 not implemented, 1 not configured, 2 EBUS, 3 MII.
    pub port_descriptor: u8,
    /// 0x0008-0x0009, ETG.1000.4 Table 31 (bit 2 DC, bit 3 64-bit DC, bit 8 enhanced DC sync).
    pub features: u16,
    pub dc: DcUnit,
    /// Bytes per SII read, advertised in 0x0502 bit 6.
    pub sii_read_size: SiiReadSize,
    /// Further fixed bits the ESC shows in 0x0502-0x0503 besides the read size. The EL2828
    /// and EL3004 show bit 4, which no document explains (the EL3004 drops it once its
    /// firmware had the EEPROM, see `replay-ek1914-no-complete-access`); it has no function.
    pub sii_control_fixed_bits: u16,
    /// DL status bit 1: the PDI watchdog has been reloaded, i.e. a PDI application is running.
    pub pdi_watchdog_reloaded: bool,
}

impl Default for EscIdentity {
    /// An ET1100: 8 FMMUs, 8 sync managers, 8 KiB RAM, ports 0 and 1 EBUS, 64-bit DC.
    fn default() -> Self {
        Self {
            esc_type: 0x11,
            revision: 0x02,
            build: 0x0003,
            fmmu_count: 8,
            sync_manager_count: 8,
            ram_size_kib: 8,
            port_descriptor: 0x0A,
            features: 0x01FC,
            dc: DcUnit::SystemTime64,
            sii_read_size: SiiReadSize::Bytes8,
            sii_control_fixed_bits: 0,
            pdi_watchdog_reloaded: false,
        }
    }
}

/// How long the EEPROM behind the SII interface takes, in ns of the emulator's clock. The
/// defaults fit every capture in `/work/shared/ethercat/captures` (a read is busy for more than
/// 682 us and less than 702 us there; the write timing fits the two EEPROM write sequences of
/// `replay-ek1100-alias-address`, where the EEPROM refuses commands during its write cycle).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SiiTiming {
    /// Busy time of a read command. Default 690 us.
    pub read_busy_ns: u64,
    /// Busy time of the transfer of a write command. Default 200 us.
    pub write_busy_ns: u64,
    /// The EEPROM's internal write cycle after the transfer of a write, during which it does
    /// not answer. Default 3.85 ms.
    pub write_cycle_ns: u64,
    /// A command issued while the internal write cycle has at most this long left waits for it
    /// (busy); one issued earlier fails with a command error. Default 600 us.
    pub acknowledge_wait_ns: u64,
}

impl Default for SiiTiming {
    fn default() -> Self {
        Self {
            read_busy_ns: 690_000,
            write_busy_ns: 200_000,
            write_cycle_ns: 3_850_000,
            acknowledge_wait_ns: 600_000,
        }
    }
}

/// Who answers the AL control register.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AlBehaviour {
    /// ESC device emulation (0x0141 bit 0, set by SII word 0): the AL status mirrors the AL
    /// control register, with no checks, as a coupler or a simple I/O terminal does.
    DeviceEmulation,
    /// A PDI application (the firmware) checks each request and answers after
    /// `response_delay_ns`, refusing with an AL status code where ETG.1000.6 says so.
    Application { response_delay_ns: u64 },
}

/// The direction of a process-data sync manager, seen from the master.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ProcessDataDirection {
    /// RxPDO: the master writes, the device reads.
    Outputs,
    /// TxPDO: the device writes, the master reads.
    Inputs,
}

/// A process-data sync manager the application expects in SAFE-OP and OP.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ProcessDataSm {
    pub sm: u8,
    pub direction: ProcessDataDirection,
    /// The length the master must configure, in bytes.
    pub length: u16,
}

/// Everything a SubDevice is built from besides its SII image: the ESC and the behaviour of
/// the firmware behind it (not to be confused with [`crate::sii::DeviceDescription`], the
/// parsed contents of an SII image).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct EscDescription {
    pub identity: EscIdentity,
    pub sii_timing: SiiTiming,
    /// `None`: decided by the SII image (word 0 bit 8, ESC configuration "device emulation").
    pub al_behaviour: Option<AlBehaviour>,
    /// Checked on PRE-OP -> SAFE-OP in [`AlBehaviour::Application`] unless the mailbox
    /// handler gives its own ([`crate::mailbox::MailboxHandler::process_data`]); empty: none
    /// expected.
    pub process_data: Vec<ProcessDataSm>,
    /// The local clock's reading at emulator time 0, in ns: real devices power up at
    /// different times, so their local clocks differ.
    pub local_clock_origin_ns: u64,
}

impl EscDescription {
    pub(crate) fn check(&self) -> Result<(), DescriptionError> {
        let identity = &self.identity;
        if identity.fmmu_count > 16 {
            return Err(DescriptionError::TooManyFmmus {
                value: identity.fmmu_count,
                max: 16,
            });
        }
        if identity.sync_manager_count > 16 {
            return Err(DescriptionError::TooManySyncManagers {
                value: identity.sync_manager_count,
                max: 16,
            });
        }
        if identity.ram_size_kib > 60 {
            return Err(DescriptionError::RamTooLarge {
                value: identity.ram_size_kib,
                max: 60,
            });
        }
        check_process_data(&self.process_data, identity.sync_manager_count)
    }
}

pub(crate) fn check_process_data(
    process_data: &[ProcessDataSm],
    sync_manager_count: u8,
) -> Result<(), DescriptionError> {
    match process_data.iter().find(|pd| pd.sm >= sync_manager_count) {
        Some(pd) => Err(DescriptionError::ProcessDataSmOutOfRange {
            sm: pd.sm,
            count: sync_manager_count,
        }),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limits_are_refused_naming_the_field() {
        let mut description = EscDescription::default();
        assert_eq!(description.check(), Ok(()));
        description.identity.fmmu_count = 17;
        assert_eq!(
            description.check(),
            Err(DescriptionError::TooManyFmmus { value: 17, max: 16 })
        );
        description.identity.fmmu_count = 3;
        description.process_data.push(ProcessDataSm {
            sm: 8,
            direction: ProcessDataDirection::Outputs,
            length: 2,
        });
        assert_eq!(
            description.check(),
            Err(DescriptionError::ProcessDataSmOutOfRange { sm: 8, count: 8 })
        );
    }
}
