//! The objects of cyclic synchronous torque mode, the process data that carries them, and the
//! SDO writes that configure that process data.
//!
//! Owns the object indices and types, the RxPDO 0x1600 and TxPDO 0x1A00 layouts (packed,
//! little-endian, with encode/decode on byte slices that never allocate), their mapping entries
//! (`index << 16 | subindex << 8 | bit length`) and the PDO assignment (0x1C12/0x1C13). It must
//! not send anything: the master turns [`PDO_CONFIGURATION`] into SDO downloads, the virtual
//! drive answers them.
//!
//! # RxPDO 0x1600 (master -> drive), 6 bytes
//! | offset | object | type |
//! | --- | --- | --- |
//! | 0 | 0x6040:00 controlword | u16 |
//! | 2 | 0x6060:00 modes of operation | i8 |
//! | 3 | 0x6071:00 target torque, per mille of rated torque | i16 |
//! | 5 | pad | 8 bits |
//!
//! # TxPDO 0x1A00 (drive -> master), 16 bytes
//! | offset | object | type |
//! | --- | --- | --- |
//! | 0 | 0x6041:00 statusword | u16 |
//! | 2 | 0x6061:00 modes of operation display | i8 |
//! | 3 | pad | 8 bits |
//! | 4 | 0x6064:00 position actual value, counts | i32 |
//! | 8 | 0x606C:00 velocity actual value, counts/s | i32 |
//! | 12 | 0x6077:00 torque actual value, per mille of rated torque | i16 |
//! | 14 | 0x603F:00 error code | u16 |
//!
//! A gap is mapped as index 0, subindex 0 with its bit length (ETG.1000.6's gap entry).

/// Object indices (CiA 301 communication objects and CiA 402 drive objects).
pub mod index {
    /// u16: the last fault's error code.
    pub const ERROR_CODE: u16 = 0x603F;
    /// u16.
    pub const CONTROLWORD: u16 = 0x6040;
    /// u16.
    pub const STATUSWORD: u16 = 0x6041;
    /// i16: what a quick stop does (codes 0..=8).
    pub const QUICK_STOP_OPTION_CODE: u16 = 0x605A;
    /// i8: 10 is cyclic synchronous torque.
    pub const MODES_OF_OPERATION: u16 = 0x6060;
    /// i8.
    pub const MODES_OF_OPERATION_DISPLAY: u16 = 0x6061;
    /// i32, counts.
    pub const POSITION_ACTUAL_VALUE: u16 = 0x6064;
    /// i32, counts/s.
    pub const VELOCITY_ACTUAL_VALUE: u16 = 0x606C;
    /// i16, per mille of rated torque.
    pub const TARGET_TORQUE: u16 = 0x6071;
    /// u32, mN*m.
    pub const RATED_TORQUE: u16 = 0x6076;
    /// i16, per mille of rated torque.
    pub const TORQUE_ACTUAL_VALUE: u16 = 0x6077;
    /// The first receive PDO mapping (master -> drive).
    pub const RXPDO_MAPPING: u16 = 0x1600;
    /// The first transmit PDO mapping (drive -> master).
    pub const TXPDO_MAPPING: u16 = 0x1A00;
    /// Sync manager 2 (outputs) PDO assignment.
    pub const SM2_PDO_ASSIGN: u16 = 0x1C12;
    /// Sync manager 3 (inputs) PDO assignment.
    pub const SM3_PDO_ASSIGN: u16 = 0x1C13;
}

/// CoE basic data types of the objects here.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DataType {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
}

impl DataType {
    pub const fn bits(self) -> u8 {
        match self {
            DataType::I8 | DataType::U8 => 8,
            DataType::I16 | DataType::U16 => 16,
            DataType::I32 | DataType::U32 => 32,
        }
    }

    pub const fn bytes(self) -> usize {
        self.bits() as usize / 8
    }
}

/// Who may access an object by SDO.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    ReadOnly,
    ReadWrite,
}

/// One drive object of cyclic synchronous torque mode (subindex 0 each).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DriveObject {
    pub index: u16,
    pub data_type: DataType,
    pub access: Access,
    pub name: &'static str,
}

/// The drive objects this profile uses, as a drive's object dictionary holds them.
pub const DRIVE_OBJECTS: [DriveObject; 11] = {
    use Access::*;
    use DataType::*;
    const fn o(index: u16, data_type: DataType, access: Access, name: &'static str) -> DriveObject {
        DriveObject {
            index,
            data_type,
            access,
            name,
        }
    }
    [
        o(index::ERROR_CODE, U16, ReadOnly, "Error code"),
        o(index::CONTROLWORD, U16, ReadWrite, "Controlword"),
        o(index::STATUSWORD, U16, ReadOnly, "Statusword"),
        o(
            index::QUICK_STOP_OPTION_CODE,
            I16,
            ReadWrite,
            "Quick stop option code",
        ),
        o(
            index::MODES_OF_OPERATION,
            I8,
            ReadWrite,
            "Modes of operation",
        ),
        o(
            index::MODES_OF_OPERATION_DISPLAY,
            I8,
            ReadOnly,
            "Modes of operation display",
        ),
        o(
            index::POSITION_ACTUAL_VALUE,
            I32,
            ReadOnly,
            "Position actual value",
        ),
        o(
            index::VELOCITY_ACTUAL_VALUE,
            I32,
            ReadOnly,
            "Velocity actual value",
        ),
        o(index::TARGET_TORQUE, I16, ReadWrite, "Target torque"),
        o(index::RATED_TORQUE, U32, ReadOnly, "Rated torque"),
        o(
            index::TORQUE_ACTUAL_VALUE,
            I16,
            ReadOnly,
            "Torque actual value",
        ),
    ]
};

/// The object at `index`, if this profile uses it.
pub fn drive_object(index: u16) -> Option<&'static DriveObject> {
    DRIVE_OBJECTS.iter().find(|o| o.index == index)
}

/// A PDO mapping entry: `index << 16 | subindex << 8 | bit length`.
pub const fn mapping_entry(index: u16, subindex: u8, bits: u8) -> u32 {
    (index as u32) << 16 | (subindex as u32) << 8 | bits as u32
}

/// (index, subindex, bit length) of a mapping entry.
pub const fn split_mapping_entry(entry: u32) -> (u16, u8, u8) {
    ((entry >> 16) as u16, (entry >> 8) as u8, entry as u8)
}

/// The entries of RxPDO 0x1600, in order.
pub const RXPDO_ENTRIES: [u32; 4] = [
    mapping_entry(index::CONTROLWORD, 0, 16),
    mapping_entry(index::MODES_OF_OPERATION, 0, 8),
    mapping_entry(index::TARGET_TORQUE, 0, 16),
    mapping_entry(0, 0, 8),
];

/// The entries of TxPDO 0x1A00, in order.
pub const TXPDO_ENTRIES: [u32; 7] = [
    mapping_entry(index::STATUSWORD, 0, 16),
    mapping_entry(index::MODES_OF_OPERATION_DISPLAY, 0, 8),
    mapping_entry(0, 0, 8),
    mapping_entry(index::POSITION_ACTUAL_VALUE, 0, 32),
    mapping_entry(index::VELOCITY_ACTUAL_VALUE, 0, 32),
    mapping_entry(index::TORQUE_ACTUAL_VALUE, 0, 16),
    mapping_entry(index::ERROR_CODE, 0, 16),
];

/// A value an SDO download writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SdoValue {
    U8(u8),
    U16(u16),
    U32(u32),
}

/// One SDO download of the PDO configuration.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SdoWrite {
    pub index: u16,
    pub subindex: u8,
    pub value: SdoValue,
}

const fn write(index: u16, subindex: u8, value: SdoValue) -> SdoWrite {
    SdoWrite {
        index,
        subindex,
        value,
    }
}

/// The SDO downloads that configure the process data, in the order CoE requires: clear the
/// assignment, clear the mapping's count, write its entries, set the count, assign it, set the
/// assignment's count (for outputs 0x1C12/0x1600, then inputs 0x1C13/0x1A00). Written in
/// PRE-OP, before the master asks for SAFE-OP.
pub const PDO_CONFIGURATION: [SdoWrite; 21] = {
    use index::*;
    use SdoValue::*;
    let r = RXPDO_ENTRIES;
    let t = TXPDO_ENTRIES;
    [
        write(SM2_PDO_ASSIGN, 0, U8(0)),
        write(RXPDO_MAPPING, 0, U8(0)),
        write(RXPDO_MAPPING, 1, U32(r[0])),
        write(RXPDO_MAPPING, 2, U32(r[1])),
        write(RXPDO_MAPPING, 3, U32(r[2])),
        write(RXPDO_MAPPING, 4, U32(r[3])),
        write(RXPDO_MAPPING, 0, U8(r.len() as u8)),
        write(SM2_PDO_ASSIGN, 1, U16(RXPDO_MAPPING)),
        write(SM2_PDO_ASSIGN, 0, U8(1)),
        write(SM3_PDO_ASSIGN, 0, U8(0)),
        write(TXPDO_MAPPING, 0, U8(0)),
        write(TXPDO_MAPPING, 1, U32(t[0])),
        write(TXPDO_MAPPING, 2, U32(t[1])),
        write(TXPDO_MAPPING, 3, U32(t[2])),
        write(TXPDO_MAPPING, 4, U32(t[3])),
        write(TXPDO_MAPPING, 5, U32(t[4])),
        write(TXPDO_MAPPING, 6, U32(t[5])),
        write(TXPDO_MAPPING, 7, U32(t[6])),
        write(TXPDO_MAPPING, 0, U8(t.len() as u8)),
        write(SM3_PDO_ASSIGN, 1, U16(TXPDO_MAPPING)),
        write(SM3_PDO_ASSIGN, 0, U8(1)),
    ]
};

/// Why process data could not be encoded or decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum PdoError {
    #[error("{pdo:#06x} process data: buffer of {len} bytes, must be at least {needed}")]
    ShortBuffer { pdo: u16, len: usize, needed: usize },
}

fn check(pdo: u16, len: usize, needed: usize) -> Result<(), PdoError> {
    if len < needed {
        Err(PdoError::ShortBuffer { pdo, len, needed })
    } else {
        Ok(())
    }
}

fn u16_at(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}

fn i32_at(b: &[u8], at: usize) -> i32 {
    i32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

/// The outputs of RxPDO 0x1600.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RxPdo {
    pub controlword: u16,
    pub modes_of_operation: i8,
    /// Per mille of rated torque.
    pub target_torque: i16,
}

impl RxPdo {
    pub const SIZE: usize = 6;

    /// Writes the first [`RxPdo::SIZE`] bytes of `out` (the pad byte as 0).
    pub fn encode(&self, out: &mut [u8]) -> Result<(), PdoError> {
        check(index::RXPDO_MAPPING, out.len(), Self::SIZE)?;
        out[0..2].copy_from_slice(&self.controlword.to_le_bytes());
        out[2] = self.modes_of_operation as u8;
        out[3..5].copy_from_slice(&self.target_torque.to_le_bytes());
        out[5] = 0;
        Ok(())
    }

    pub fn decode(bytes: &[u8]) -> Result<Self, PdoError> {
        check(index::RXPDO_MAPPING, bytes.len(), Self::SIZE)?;
        Ok(Self {
            controlword: u16_at(bytes, 0),
            modes_of_operation: bytes[2] as i8,
            target_torque: u16_at(bytes, 3) as i16,
        })
    }
}

/// The inputs of TxPDO 0x1A00.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TxPdo {
    pub statusword: u16,
    pub modes_of_operation_display: i8,
    /// Counts.
    pub position_actual: i32,
    /// Counts/s.
    pub velocity_actual: i32,
    /// Per mille of rated torque.
    pub torque_actual: i16,
    pub error_code: u16,
}

impl TxPdo {
    pub const SIZE: usize = 16;

    /// Writes the first [`TxPdo::SIZE`] bytes of `out` (the pad byte as 0).
    pub fn encode(&self, out: &mut [u8]) -> Result<(), PdoError> {
        check(index::TXPDO_MAPPING, out.len(), Self::SIZE)?;
        out[0..2].copy_from_slice(&self.statusword.to_le_bytes());
        out[2] = self.modes_of_operation_display as u8;
        out[3] = 0;
        out[4..8].copy_from_slice(&self.position_actual.to_le_bytes());
        out[8..12].copy_from_slice(&self.velocity_actual.to_le_bytes());
        out[12..14].copy_from_slice(&self.torque_actual.to_le_bytes());
        out[14..16].copy_from_slice(&self.error_code.to_le_bytes());
        Ok(())
    }

    pub fn decode(bytes: &[u8]) -> Result<Self, PdoError> {
        check(index::TXPDO_MAPPING, bytes.len(), Self::SIZE)?;
        Ok(Self {
            statusword: u16_at(bytes, 0),
            modes_of_operation_display: bytes[2] as i8,
            position_actual: i32_at(bytes, 4),
            velocity_actual: i32_at(bytes, 8),
            torque_actual: u16_at(bytes, 12) as i16,
            error_code: u16_at(bytes, 14),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn mapped_bits(entries: &[u32]) -> usize {
        entries
            .iter()
            .map(|&e| split_mapping_entry(e).2 as usize)
            .sum()
    }

    #[test]
    fn the_mappings_add_up_to_the_pdo_sizes_and_name_the_objects_types() {
        assert_eq!(mapped_bits(&RXPDO_ENTRIES), RxPdo::SIZE * 8);
        assert_eq!(mapped_bits(&TXPDO_ENTRIES), TxPdo::SIZE * 8);
        for e in RXPDO_ENTRIES.iter().chain(&TXPDO_ENTRIES) {
            let (index, sub, bits) = split_mapping_entry(*e);
            assert_eq!(sub, 0);
            if index == 0 {
                assert_eq!(bits, 8, "a pad byte");
                continue;
            }
            let o = drive_object(index).unwrap_or_else(|| panic!("{index:#06x} is an object"));
            assert_eq!(o.data_type.bits(), bits, "{}", o.name);
        }
        assert_eq!(RXPDO_ENTRIES[0], 0x6040_0010);
        assert_eq!(TXPDO_ENTRIES[3], 0x6064_0020);
        assert_eq!(split_mapping_entry(0x6071_0010), (0x6071, 0, 16));
    }

    #[test]
    fn the_configuration_writes_each_mapping_between_clearing_and_setting_its_count() {
        let all = PDO_CONFIGURATION;
        for (pdo, assign, entries) in [
            (
                index::RXPDO_MAPPING,
                index::SM2_PDO_ASSIGN,
                &RXPDO_ENTRIES[..],
            ),
            (
                index::TXPDO_MAPPING,
                index::SM3_PDO_ASSIGN,
                &TXPDO_ENTRIES[..],
            ),
        ] {
            let of = |i: u16| all.iter().enumerate().filter(move |(_, w)| w.index == i);
            let mapping: Vec<_> = of(pdo).collect();
            assert_eq!(mapping.first().unwrap().1.value, SdoValue::U8(0));
            assert_eq!(
                mapping.last().unwrap().1.value,
                SdoValue::U8(entries.len() as u8)
            );
            let written: Vec<u32> = mapping
                .iter()
                .filter_map(|(_, w)| match w.value {
                    SdoValue::U32(e) => Some(e),
                    _ => None,
                })
                .collect();
            assert_eq!(written, entries);
            let assignment: Vec<_> = of(assign).collect();
            assert_eq!(assignment.len(), 3);
            assert_eq!(assignment[0].1.value, SdoValue::U8(0));
            assert!(assignment[0].0 < mapping[0].0, "assignment cleared first");
            assert_eq!(assignment[1].1.value, SdoValue::U16(pdo));
            assert_eq!(assignment[2].1.value, SdoValue::U8(1));
            assert!(
                assignment[1].0 > mapping.last().unwrap().0,
                "assigned once mapped"
            );
        }
    }

    #[test]
    fn encodings_are_little_endian_at_the_tables_offsets() {
        let mut b = [0xAAu8; RxPdo::SIZE];
        RxPdo {
            controlword: 0x000F,
            modes_of_operation: 10,
            target_torque: -2,
        }
        .encode(&mut b)
        .unwrap();
        assert_eq!(b, [0x0F, 0x00, 0x0A, 0xFE, 0xFF, 0x00]);
        let mut b = [0xAAu8; TxPdo::SIZE];
        TxPdo {
            statusword: 0x1637,
            modes_of_operation_display: 10,
            position_actual: 0x0102_0304,
            velocity_actual: -1,
            torque_actual: 0x0506,
            error_code: 0x7500,
        }
        .encode(&mut b)
        .unwrap();
        assert_eq!(
            b,
            [
                0x37, 0x16, 0x0A, 0x00, 0x04, 0x03, 0x02, 0x01, 0xFF, 0xFF, 0xFF, 0xFF, 0x06, 0x05,
                0x00, 0x75
            ]
        );
    }

    #[test]
    fn short_buffers_are_refused_naming_the_pdo_and_size() {
        let e = RxPdo::decode(&[0; 5]).unwrap_err();
        assert_eq!(
            e,
            PdoError::ShortBuffer {
                pdo: 0x1600,
                len: 5,
                needed: 6
            }
        );
        assert!(e.to_string().contains("0x1600"), "{e}");
        assert!(TxPdo::default().encode(&mut [0; 15]).is_err());
        assert!(TxPdo::decode(&[0; 15]).is_err());
        assert!(RxPdo::default().encode(&mut [0; 5]).is_err());
    }

    proptest! {
        #[test]
        fn rx_pdo_round_trips(controlword in any::<u16>(), mode in any::<i8>(), torque in any::<i16>()) {
            let p = RxPdo { controlword, modes_of_operation: mode, target_torque: torque };
            let mut b = [0u8; 8];
            p.encode(&mut b).unwrap();
            prop_assert_eq!(RxPdo::decode(&b).unwrap(), p);
        }

        #[test]
        fn tx_pdo_round_trips(sw in any::<u16>(), mode in any::<i8>(), pos in any::<i32>(),
                              vel in any::<i32>(), torque in any::<i16>(), code in any::<u16>()) {
            let p = TxPdo { statusword: sw, modes_of_operation_display: mode, position_actual: pos,
                            velocity_actual: vel, torque_actual: torque, error_code: code };
            let mut b = [0u8; TxPdo::SIZE];
            p.encode(&mut b).unwrap();
            prop_assert_eq!(TxPdo::decode(&b).unwrap(), p);
        }
    }
}
