//! The register map 0x0000-0x0FFF (ETG.1000.4 Table 31ff, ET1100 datasheet section II): the
//! addresses, and for each byte whether the ESC implements it and whether the master may
//! write it.
//!
//! Owns the access rules only; what a write to a register does is the SubDevice's business.

use crate::description::{DcUnit, EscIdentity};

pub const ESC_TYPE: u16 = 0x0000;
pub const FEATURES: u16 = 0x0008;
pub const CONFIGURED_STATION_ADDRESS: u16 = 0x0010;
pub const CONFIGURED_STATION_ALIAS: u16 = 0x0012;
pub const DL_CONTROL: u16 = 0x0100;
pub const DL_STATUS: u16 = 0x0110;
pub const AL_CONTROL: u16 = 0x0120;
pub const AL_STATUS: u16 = 0x0130;
pub const AL_STATUS_CODE: u16 = 0x0134;
pub const PDI_CONTROL: u16 = 0x0140;
pub const ESC_CONFIGURATION: u16 = 0x0141;
pub const PDI_CONFIGURATION: u16 = 0x0150;
pub const ECAT_EVENT_MASK: u16 = 0x0200;
pub const ECAT_EVENT_REQUEST: u16 = 0x0210;
pub const WATCHDOG_DIVIDER: u16 = 0x0400;
pub const PDI_WATCHDOG_TIME: u16 = 0x0410;
pub const SM_WATCHDOG_TIME: u16 = 0x0420;
pub const SM_WATCHDOG_STATUS: u16 = 0x0440;
pub const SM_WATCHDOG_COUNTER: u16 = 0x0442;
pub const PDI_WATCHDOG_COUNTER: u16 = 0x0443;
pub const SII_CONFIG: u16 = 0x0500;
pub const SII_PDI_ACCESS: u16 = 0x0501;
pub const SII_CONTROL: u16 = 0x0502;
pub const SII_ADDRESS: u16 = 0x0504;
pub const SII_DATA: u16 = 0x0508;
pub const FMMU_BASE: u16 = 0x0600;
pub const FMMU_LEN: u16 = 16;
pub const SM_BASE: u16 = 0x0800;
pub const SM_LEN: u16 = 8;
pub const DC_PORT0_RECEIVE_TIME: u16 = 0x0900;
pub const DC_SYSTEM_TIME: u16 = 0x0910;
pub const DC_RECEIVE_TIME_PROCESSING_UNIT: u16 = 0x0918;
pub const DC_SYSTEM_TIME_OFFSET: u16 = 0x0920;
pub const DC_SYSTEM_TIME_DELAY: u16 = 0x0928;
pub const DC_SYSTEM_TIME_DIFFERENCE: u16 = 0x092C;
pub const DC_CYCLIC_UNIT_CONTROL: u16 = 0x0980;
pub const DC_ACTIVATION: u16 = 0x0981;
pub const DC_SYNC0_STATUS: u16 = 0x098E;
pub const DC_SYNC0_START_TIME: u16 = 0x0990;
pub const DC_SYNC0_CYCLE_TIME: u16 = 0x09A0;
pub const DC_SYNC1_CYCLE_TIME: u16 = 0x09A4;
/// Process RAM starts here; everything below is registers.
pub const PROCESS_RAM_START: u16 = 0x1000;

pub(crate) const PRESENT: u8 = 1 << 0;
pub(crate) const WRITABLE: u8 = 1 << 1;

/// Per byte of 0x0000-0x0FFF: implemented, and writable by the master.
pub(crate) struct RegisterAttributes {
    attributes: Box<[u8; PROCESS_RAM_START as usize]>,
}

impl RegisterAttributes {
    pub(crate) fn for_identity(identity: &EscIdentity) -> Self {
        let mut map = Self {
            attributes: Box::new([0; PROCESS_RAM_START as usize]),
        };
        map.read_only(ESC_TYPE, 10);
        map.writable(CONFIGURED_STATION_ADDRESS, 2);
        map.read_only(CONFIGURED_STATION_ALIAS, 2);
        map.writable(0x0020, 2);
        map.writable(0x0030, 2);
        map.writable(0x0040, 1);
        map.read_only(0x0041, 1);
        map.writable(DL_CONTROL, 4);
        map.writable(0x0108, 2);
        map.read_only(DL_STATUS, 2);
        map.writable(AL_CONTROL, 2);
        map.read_only(AL_STATUS, 2);
        map.read_only(AL_STATUS_CODE, 2);
        map.writable(0x0138, 2);
        map.read_only(PDI_CONTROL, 2);
        map.read_only(0x014E, 2);
        map.read_only(PDI_CONFIGURATION, 4);
        map.writable(ECAT_EVENT_MASK, 2);
        map.read_only(0x0204, 4);
        map.read_only(ECAT_EVENT_REQUEST, 2);
        map.read_only(0x0220, 4);
        map.writable(0x0300, 14);
        map.writable(0x0310, 4);
        map.writable(WATCHDOG_DIVIDER, 2);
        map.writable(PDI_WATCHDOG_TIME, 2);
        map.writable(SM_WATCHDOG_TIME, 2);
        map.read_only(SM_WATCHDOG_STATUS, 2);
        map.writable(SM_WATCHDOG_COUNTER, 2);
        map.writable(SII_CONFIG, 1);
        map.read_only(SII_PDI_ACCESS, 1);
        map.writable(SII_CONTROL, 14);
        for fmmu in 0..u16::from(identity.fmmu_count) {
            map.writable(FMMU_BASE + fmmu * FMMU_LEN, FMMU_LEN);
        }
        for sm in 0..u16::from(identity.sync_manager_count) {
            let base = SM_BASE + sm * SM_LEN;
            map.writable(base, 5);
            map.read_only(base + 5, 1);
            map.writable(base + 6, 1);
            map.read_only(base + 7, 1);
        }
        if identity.dc != DcUnit::None {
            map.writable(DC_PORT0_RECEIVE_TIME, 4);
            map.read_only(0x0904, 12);
        }
        if identity.dc == DcUnit::SystemTime64 {
            map.writable(DC_SYSTEM_TIME, 8);
            map.read_only(DC_RECEIVE_TIME_PROCESSING_UNIT, 8);
            map.writable(DC_SYSTEM_TIME_OFFSET, 8);
            map.writable(DC_SYSTEM_TIME_DELAY, 4);
            map.read_only(DC_SYSTEM_TIME_DIFFERENCE, 4);
            map.writable(0x0930, 6);
            map.writable(DC_CYCLIC_UNIT_CONTROL, 2);
            map.read_only(0x0982, 3);
            map.read_only(DC_SYNC0_STATUS, 2);
            map.writable(DC_SYNC0_START_TIME, 8);
            map.read_only(0x0998, 8);
            map.writable(DC_SYNC0_CYCLE_TIME, 8);
            map.writable(0x09A8, 2);
            map.read_only(0x09AE, 2);
            map.read_only(0x09B0, 32);
        }
        map.writable(0x0F00, 4);
        map.writable(0x0F10, 8);
        map.read_only(0x0F18, 8);
        map.writable(0x0F80, 0x80);
        map
    }

    fn set(&mut self, start: u16, len: u16, attributes: u8) {
        for address in start..start + len {
            self.attributes[address as usize] = attributes;
        }
    }

    fn read_only(&mut self, start: u16, len: u16) {
        self.set(start, len, PRESENT);
    }

    fn writable(&mut self, start: u16, len: u16) {
        self.set(start, len, PRESENT | WRITABLE);
    }

    /// The attributes of a register byte; 0 for addresses at or above the process RAM.
    pub(crate) fn of(&self, address: u16) -> u8 {
        self.attributes.get(address as usize).copied().unwrap_or(0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_and_units_decide_which_registers_exist() {
        let et1200_like = EscIdentity {
            fmmu_count: 3,
            sync_manager_count: 4,
            dc: DcUnit::ReceiveTimesOnly,
            ..EscIdentity::default()
        };
        let map = RegisterAttributes::for_identity(&et1200_like);
        assert_eq!(map.of(0x0620), PRESENT | WRITABLE);
        assert_eq!(map.of(0x0630), 0);
        assert_eq!(map.of(0x0818), PRESENT | WRITABLE);
        assert_eq!(map.of(0x081D), PRESENT);
        assert_eq!(map.of(0x0820), 0);
        assert_eq!(map.of(0x0900), PRESENT | WRITABLE);
        assert_eq!(map.of(0x0910), 0);
        let full = RegisterAttributes::for_identity(&EscIdentity::default());
        assert_eq!(full.of(DC_SYSTEM_TIME_DIFFERENCE), PRESENT);
        assert_eq!(full.of(AL_STATUS), PRESENT);
        assert_eq!(full.of(0x1000), 0);
    }
}
