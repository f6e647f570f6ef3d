//! CANopen over EtherCAT: the mailbox SDO server and the object dictionary behind it
//! (ETG.1000.6 5.6, CiA 301 SDO protocol).
//!
//! Owns the object dictionary (entries by index and subindex with their data type, access
//! rights and the AL states that allow writes), the process-data layout that the current PDO
//! assignment and mapping give, and the SDO server that answers mailboxes: expedited, normal
//! and segmented transfers in both directions, complete access, abort codes and mailbox error
//! replies. It must not touch sync managers or registers (the ESC core hands it whole
//! mailboxes through [`MailboxHandler`] and tells it the AL state), nor know what a CiA 402
//! controlword means (the drive model reads and writes the dictionary through the typed API).

use crate::mailbox::MailboxHandler;
use crate::sii::{DeviceDescription, Pdo};
use std::collections::BTreeMap;
use thiserror::Error;

/// SDO abort codes (CiA 301 7.2.4.3.17, ETG.1000.6 Table 41) this server sends.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
#[repr(u32)]
pub enum AbortCode {
    #[error("toggle bit not alternated (0x05030000)")]
    ToggleBitNotAlternated = 0x0503_0000,
    #[error("client/server command specifier not valid or unknown (0x05040001)")]
    CommandSpecifierInvalid = 0x0504_0001,
    #[error("unsupported access to an object (0x06010000)")]
    UnsupportedAccess = 0x0601_0000,
    #[error("attempt to read a write-only object (0x06010001)")]
    WriteOnly = 0x0601_0001,
    #[error("attempt to write a read-only object (0x06010002)")]
    ReadOnly = 0x0601_0002,
    #[error("subindex cannot be written, subindex 0 must be 0 for write access (0x06010003)")]
    SubindexZeroNotZero = 0x0601_0003,
    #[error("complete access not supported for this object (0x06010004)")]
    CompleteAccessUnsupported = 0x0601_0004,
    #[error("object does not exist in the object dictionary (0x06020000)")]
    ObjectDoesNotExist = 0x0602_0000,
    #[error("object cannot be mapped to the PDO (0x06040041)")]
    CannotBeMapped = 0x0604_0041,
    #[error("data type does not match, length of service parameter does not match (0x06070010)")]
    LengthMismatch = 0x0607_0010,
    #[error("data type does not match, length of service parameter too high (0x06070012)")]
    TooLong = 0x0607_0012,
    #[error("data type does not match, length of service parameter too low (0x06070013)")]
    TooShort = 0x0607_0013,
    #[error("subindex does not exist (0x06090011)")]
    SubindexDoesNotExist = 0x0609_0011,
    #[error("value range of parameter exceeded (0x06090030)")]
    ValueRangeExceeded = 0x0609_0030,
    #[error("value of parameter written too high (0x06090031)")]
    ValueTooHigh = 0x0609_0031,
    #[error(
        "data cannot be transferred or stored because of the present device state (0x08000022)"
    )]
    NotInThisState = 0x0800_0022,
}

impl AbortCode {
    pub const ALL: [AbortCode; 16] = [
        Self::ToggleBitNotAlternated,
        Self::CommandSpecifierInvalid,
        Self::UnsupportedAccess,
        Self::WriteOnly,
        Self::ReadOnly,
        Self::SubindexZeroNotZero,
        Self::CompleteAccessUnsupported,
        Self::ObjectDoesNotExist,
        Self::CannotBeMapped,
        Self::LengthMismatch,
        Self::TooLong,
        Self::TooShort,
        Self::SubindexDoesNotExist,
        Self::ValueRangeExceeded,
        Self::ValueTooHigh,
        Self::NotInThisState,
    ];

    pub fn code(self) -> u32 {
        self as u32
    }

    pub fn from_code(code: u32) -> Option<Self> {
        Self::ALL.into_iter().find(|a| a.code() == code)
    }
}

/// Mailbox error detail codes (ETG.1000.4 Table 30) this server sends in a type-0 reply.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u16)]
pub enum MailboxErrorCode {
    Syntax = 0x0001,
    UnsupportedProtocol = 0x0002,
    InvalidChannel = 0x0003,
    ServiceNotSupported = 0x0004,
    InvalidHeader = 0x0005,
    SizeTooShort = 0x0006,
    NoMoreMemory = 0x0007,
    InvalidSize = 0x0008,
}

/// CoE basic data types (ETG.1000.6 Table 63) the dictionary stores.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DataType {
    Boolean,
    Integer8,
    Integer16,
    Integer32,
    Integer64,
    Unsigned8,
    Unsigned16,
    Unsigned32,
    Unsigned64,
    Real32,
    Real64,
    VisibleString,
    OctetString,
}

impl DataType {
    /// The data type's index in the dictionary (and code in the SII's PDO entries).
    pub fn code(self) -> u16 {
        match self {
            Self::Boolean => 0x0001,
            Self::Integer8 => 0x0002,
            Self::Integer16 => 0x0003,
            Self::Integer32 => 0x0004,
            Self::Unsigned8 => 0x0005,
            Self::Unsigned16 => 0x0006,
            Self::Unsigned32 => 0x0007,
            Self::Real32 => 0x0008,
            Self::VisibleString => 0x0009,
            Self::OctetString => 0x000A,
            Self::Real64 => 0x0011,
            Self::Integer64 => 0x0015,
            Self::Unsigned64 => 0x001B,
        }
    }

    /// Bytes on the SDO wire, `None` for the variable-length strings. A BOOLEAN travels as a
    /// byte in SDOs and as one bit in process data.
    pub fn fixed_len(self) -> Option<usize> {
        match self {
            Self::Boolean | Self::Integer8 | Self::Unsigned8 => Some(1),
            Self::Integer16 | Self::Unsigned16 => Some(2),
            Self::Integer32 | Self::Unsigned32 | Self::Real32 => Some(4),
            Self::Integer64 | Self::Unsigned64 | Self::Real64 => Some(8),
            Self::VisibleString | Self::OctetString => None,
        }
    }

    /// Bits when mapped into process data.
    pub fn bit_length(self) -> Option<u32> {
        match self {
            Self::Boolean => Some(1),
            other => other.fixed_len().map(|len| len as u32 * 8),
        }
    }
}

/// A Rust value the typed dictionary API reads and writes.
pub trait CoeValue: Sized {
    const DATA_TYPE: DataType;
    fn to_le_vec(&self) -> Vec<u8>;
    fn from_le_slice(bytes: &[u8]) -> Self;
}

macro_rules! coe_number {
    ($($t:ty => $dt:ident),* $(,)?) => {$(
        impl CoeValue for $t {
            const DATA_TYPE: DataType = DataType::$dt;
            fn to_le_vec(&self) -> Vec<u8> {
                self.to_le_bytes().to_vec()
            }
            fn from_le_slice(bytes: &[u8]) -> Self {
                const LEN: usize = std::mem::size_of::<$t>();
                let mut buf = [0u8; LEN];
                buf.copy_from_slice(&bytes[..LEN]);
                <$t>::from_le_bytes(buf)
            }
        }
    )*};
}

coe_number!(
    i8 => Integer8, i16 => Integer16, i32 => Integer32, i64 => Integer64,
    u8 => Unsigned8, u16 => Unsigned16, u32 => Unsigned32, u64 => Unsigned64,
    f32 => Real32, f64 => Real64,
);

impl CoeValue for bool {
    const DATA_TYPE: DataType = DataType::Boolean;
    fn to_le_vec(&self) -> Vec<u8> {
        vec![u8::from(*self)]
    }
    fn from_le_slice(bytes: &[u8]) -> Self {
        bytes[0] & 0x01 != 0
    }
}

/// Who may read and write an entry over SDO. The device model always may, through
/// [`ObjectDictionary::set`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    ReadOnly,
    ReadWrite,
    WriteOnly,
}

/// The AL states of the EtherCAT state machine (ETG.1000.6 6.4.1); the ESC core tells the
/// server which one is current.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AlState {
    Init,
    PreOp,
    Bootstrap,
    SafeOp,
    Op,
}

impl AlState {
    /// The state from the low nibble of register 0x0130 (AL status).
    pub fn from_code(code: u8) -> Option<Self> {
        match code & 0x0F {
            1 => Some(Self::Init),
            2 => Some(Self::PreOp),
            3 => Some(Self::Bootstrap),
            4 => Some(Self::SafeOp),
            8 => Some(Self::Op),
            _ => None,
        }
    }

    fn bit(self) -> u8 {
        match self {
            Self::Init => 0x01,
            Self::PreOp => 0x02,
            Self::Bootstrap => 0x04,
            Self::SafeOp => 0x08,
            Self::Op => 0x10,
        }
    }
}

/// The AL states in which an entry may be written over SDO.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AlStates(u8);

impl AlStates {
    pub const PRE_OP: Self = Self(0x02);
    /// PRE-OP, SAFE-OP and OP: every state with a mailbox.
    pub const ANY_MAILBOX: Self = Self(0x02 | 0x08 | 0x10);

    pub fn contains(self, state: AlState) -> bool {
        self.0 & state.bit() != 0
    }
}

/// Which PDO direction may map an entry.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PdoDirection {
    /// RxPDO: outputs, master to device, SM2, assigned in 0x1C12, mapped in 0x1600..0x17FF.
    Rx,
    /// TxPDO: inputs, device to master, SM3, assigned in 0x1C13, mapped in 0x1A00..0x1BFF.
    Tx,
}

impl PdoDirection {
    pub fn assignment_index(self) -> u16 {
        match self {
            Self::Rx => 0x1C12,
            Self::Tx => 0x1C13,
        }
    }

    fn mapping_range(self) -> std::ops::RangeInclusive<u16> {
        match self {
            Self::Rx => 0x1600..=0x17FF,
            Self::Tx => 0x1A00..=0x1BFF,
        }
    }

    fn of_mapping(index: u16) -> Option<Self> {
        [Self::Rx, Self::Tx]
            .into_iter()
            .find(|d| d.mapping_range().contains(&index))
    }

    fn of_assignment(index: u16) -> Option<Self> {
        [Self::Rx, Self::Tx]
            .into_iter()
            .find(|d| d.assignment_index() == index)
    }
}

/// One (index, subindex) of the dictionary.
#[derive(Debug, Clone, PartialEq)]
pub struct Entry {
    data_type: DataType,
    access: Access,
    writable_in: AlStates,
    mappable: Option<PdoDirection>,
    value: Vec<u8>,
    /// Longest value a string entry takes.
    capacity: usize,
}

impl Entry {
    fn new(data_type: DataType, access: Access, value: Vec<u8>) -> Self {
        let capacity = value.len();
        Self {
            data_type,
            access,
            writable_in: AlStates::ANY_MAILBOX,
            mappable: None,
            value,
            capacity,
        }
    }

    pub fn read_only<T: CoeValue>(value: T) -> Self {
        Self::new(T::DATA_TYPE, Access::ReadOnly, value.to_le_vec())
    }

    pub fn read_write<T: CoeValue>(value: T) -> Self {
        Self::new(T::DATA_TYPE, Access::ReadWrite, value.to_le_vec())
    }

    pub fn write_only<T: CoeValue>(value: T) -> Self {
        Self::new(T::DATA_TYPE, Access::WriteOnly, value.to_le_vec())
    }

    /// A read-only VISIBLE_STRING.
    pub fn string(text: &str) -> Self {
        Self::new(
            DataType::VisibleString,
            Access::ReadOnly,
            text.as_bytes().to_vec(),
        )
    }

    /// A writable VISIBLE_STRING of at most `capacity` bytes.
    pub fn writable_string(text: &str, capacity: usize) -> Self {
        Self {
            capacity: capacity.max(text.len()),
            ..Self::new(
                DataType::VisibleString,
                Access::ReadWrite,
                text.as_bytes().to_vec(),
            )
        }
    }

    /// Writes allowed only in these AL states (the default: every state with a mailbox).
    pub fn writable_in(self, states: AlStates) -> Self {
        Self {
            writable_in: states,
            ..self
        }
    }

    /// May be mapped into PDOs of this direction.
    pub fn mappable(self, direction: PdoDirection) -> Self {
        Self {
            mappable: Some(direction),
            ..self
        }
    }

    pub fn data_type(&self) -> DataType {
        self.data_type
    }

    pub fn access(&self) -> Access {
        self.access
    }

    pub fn value(&self) -> &[u8] {
        &self.value
    }

    pub fn is_writable_in(&self, state: AlState) -> bool {
        self.access != Access::ReadOnly && self.writable_in.contains(state)
    }

    pub fn pdo_mappable(&self) -> Option<PdoDirection> {
        self.mappable
    }

    /// Checks `bytes` against the entry's length: exact for fixed types, at most the capacity
    /// for strings.
    fn check_len(&self, len: usize) -> Result<(), AbortCode> {
        match self.data_type.fixed_len() {
            Some(fixed) if len < fixed => Err(AbortCode::TooShort),
            Some(fixed) if len > fixed => Err(AbortCode::TooLong),
            None if len > self.capacity => Err(AbortCode::TooLong),
            _ => Ok(()),
        }
    }
}

/// CiA 301 object codes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ObjectCode {
    Variable,
    Array,
    Record,
}

/// An object: one entry at subindex 0 (a variable), or subindex 0 holding the highest
/// subindex in use (UNSIGNED8) and entries from 1 (an array or record).
#[derive(Debug, Clone, PartialEq)]
pub struct Object {
    name: String,
    code: ObjectCode,
    complete_access: bool,
    entries: BTreeMap<u8, Entry>,
}

impl Object {
    pub fn variable(name: &str, entry: Entry) -> Self {
        Self {
            name: name.to_owned(),
            code: ObjectCode::Variable,
            complete_access: false,
            entries: BTreeMap::from([(0, entry)]),
        }
    }

    /// A record of `entries` (subindex, entry); subindex 0 is read-only and holds the highest
    /// subindex.
    pub fn record(name: &str, entries: Vec<(u8, Entry)>) -> Self {
        let highest = entries.iter().map(|(sub, _)| *sub).max().unwrap_or(0);
        let mut map: BTreeMap<u8, Entry> = entries.into_iter().collect();
        map.insert(0, Entry::read_only(highest));
        Self {
            name: name.to_owned(),
            code: ObjectCode::Record,
            complete_access: true,
            entries: map,
        }
    }

    /// An array of `elements` at subindex 1.., subindex 0 being `count` (entries past it
    /// exist but are not in use); `count_entry` gives subindex 0's access, so a writable array
    /// takes `Entry::read_write(count)`.
    pub fn array(name: &str, count_entry: Entry, elements: Vec<Entry>) -> Self {
        let mut map: BTreeMap<u8, Entry> = elements
            .into_iter()
            .enumerate()
            .map(|(i, e)| (i as u8 + 1, e))
            .collect();
        map.insert(0, count_entry);
        Self {
            name: name.to_owned(),
            code: ObjectCode::Array,
            complete_access: true,
            entries: map,
        }
    }

    /// Refuses complete access (abort 0x06010004), as for records with gaps and BOOLEANs.
    pub fn without_complete_access(self) -> Self {
        Self {
            complete_access: false,
            ..self
        }
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn code(&self) -> ObjectCode {
        self.code
    }

    pub fn entry(&self, subindex: u8) -> Option<&Entry> {
        self.entries.get(&subindex)
    }

    pub fn subindices(&self) -> impl Iterator<Item = u8> + '_ {
        self.entries.keys().copied()
    }

    fn count(&self) -> u8 {
        self.entries.get(&0).map_or(0, |e| e.value[0])
    }
}

/// Why the device model's access to the dictionary failed.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum ObjectError {
    #[error("object {index:#06x} does not exist")]
    NoObject { index: u16 },
    #[error("object {index:#06x} has no subindex {subindex}")]
    NoSubindex { index: u16, subindex: u8 },
    #[error("{index:#06x}:{subindex} is {stored:?}, accessed as {requested:?}")]
    TypeMismatch {
        index: u16,
        subindex: u8,
        stored: DataType,
        requested: DataType,
    },
    #[error("{index:#06x}:{subindex} holds at most {capacity} bytes, given {len}")]
    TooLong {
        index: u16,
        subindex: u8,
        capacity: usize,
        len: usize,
    },
    #[error("{assignment:#06x}:{subindex} assigns {pdo:#06x}, which is not a mapping object of that direction")]
    BadAssignment {
        assignment: u16,
        subindex: u8,
        pdo: u16,
    },
    #[error("{pdo:#06x}:{subindex} maps {mapping:#010x}, which is no {direction:?}-mappable entry of that bit length")]
    BadMapping {
        pdo: u16,
        subindex: u8,
        mapping: u32,
        direction: PdoDirection,
    },
}

/// An object mapped into process data, where it lies in the sync manager's buffer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MappedObject {
    pub pdo: u16,
    pub index: u16,
    pub subindex: u8,
    pub bit_offset: u32,
    pub bit_length: u8,
}

/// One direction's process data as the current assignment and mapping give it.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct ProcessDataLayout {
    /// All bits, padding included.
    pub bit_length: u32,
    /// The mapped objects in order, padding (index 0) left out.
    pub objects: Vec<MappedObject>,
}

impl ProcessDataLayout {
    /// Bytes the sync manager needs (SM2 for Rx, SM3 for Tx).
    pub fn byte_length(&self) -> usize {
        self.bit_length.div_ceil(8) as usize
    }

    pub fn find(&self, index: u16, subindex: u8) -> Option<&MappedObject> {
        self.objects
            .iter()
            .find(|o| o.index == index && o.subindex == subindex)
    }
}

/// The object dictionary: objects by index.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ObjectDictionary {
    objects: BTreeMap<u16, Object>,
}

impl ObjectDictionary {
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds or replaces the object at `index`.
    pub fn insert(&mut self, index: u16, object: Object) {
        self.objects.insert(index, object);
    }

    pub fn object(&self, index: u16) -> Option<&Object> {
        self.objects.get(&index)
    }

    pub fn indices(&self) -> impl Iterator<Item = u16> + '_ {
        self.objects.keys().copied()
    }

    fn entry(&self, index: u16, subindex: u8) -> Result<&Entry, ObjectError> {
        self.objects
            .get(&index)
            .ok_or(ObjectError::NoObject { index })?
            .entries
            .get(&subindex)
            .ok_or(ObjectError::NoSubindex { index, subindex })
    }

    fn entry_mut(&mut self, index: u16, subindex: u8) -> Result<&mut Entry, ObjectError> {
        self.objects
            .get_mut(&index)
            .ok_or(ObjectError::NoObject { index })?
            .entries
            .get_mut(&subindex)
            .ok_or(ObjectError::NoSubindex { index, subindex })
    }

    /// The entry's value as `T`, whose data type must be the entry's.
    pub fn get<T: CoeValue>(&self, index: u16, subindex: u8) -> Result<T, ObjectError> {
        let entry = self.entry(index, subindex)?;
        if entry.data_type != T::DATA_TYPE {
            return Err(ObjectError::TypeMismatch {
                index,
                subindex,
                stored: entry.data_type,
                requested: T::DATA_TYPE,
            });
        }
        Ok(T::from_le_slice(&entry.value))
    }

    /// Sets the entry's value as the device does, whatever its SDO access.
    pub fn set<T: CoeValue>(
        &mut self,
        index: u16,
        subindex: u8,
        value: T,
    ) -> Result<(), ObjectError> {
        let entry = self.entry_mut(index, subindex)?;
        if entry.data_type != T::DATA_TYPE {
            return Err(ObjectError::TypeMismatch {
                index,
                subindex,
                stored: entry.data_type,
                requested: T::DATA_TYPE,
            });
        }
        entry.value = value.to_le_vec();
        Ok(())
    }

    /// The entry's bytes (little endian; a string's text).
    pub fn bytes(&self, index: u16, subindex: u8) -> Result<&[u8], ObjectError> {
        Ok(&self.entry(index, subindex)?.value)
    }

    /// Sets a string entry's text as the device does.
    pub fn set_string(&mut self, index: u16, subindex: u8, text: &str) -> Result<(), ObjectError> {
        let entry = self.entry_mut(index, subindex)?;
        if entry.data_type.fixed_len().is_some() {
            return Err(ObjectError::TypeMismatch {
                index,
                subindex,
                stored: entry.data_type,
                requested: DataType::VisibleString,
            });
        }
        if text.len() > entry.capacity {
            return Err(ObjectError::TooLong {
                index,
                subindex,
                capacity: entry.capacity,
                len: text.len(),
            });
        }
        entry.value = text.as_bytes().to_vec();
        Ok(())
    }

    /// The process data of one direction from the current assignment (0x1C12/0x1C13) and
    /// mapping objects.
    pub fn process_data_layout(
        &self,
        direction: PdoDirection,
    ) -> Result<ProcessDataLayout, ObjectError> {
        let assignment = direction.assignment_index();
        let mut layout = ProcessDataLayout::default();
        for subindex in 1..=self.get::<u8>(assignment, 0)? {
            let pdo = self.get::<u16>(assignment, subindex)?;
            if !direction.mapping_range().contains(&pdo) || self.object(pdo).is_none() {
                return Err(ObjectError::BadAssignment {
                    assignment,
                    subindex,
                    pdo,
                });
            }
            for mapping_subindex in 1..=self.get::<u8>(pdo, 0)? {
                let mapping = self.get::<u32>(pdo, mapping_subindex)?;
                let (index, subindex, bit_length) = split_mapping(mapping);
                if !self.mapping_is_valid(direction, mapping) {
                    return Err(ObjectError::BadMapping {
                        pdo,
                        subindex: mapping_subindex,
                        mapping,
                        direction,
                    });
                }
                if index != 0 {
                    layout.objects.push(MappedObject {
                        pdo,
                        index,
                        subindex,
                        bit_offset: layout.bit_length,
                        bit_length,
                    });
                }
                layout.bit_length += u32::from(bit_length);
            }
        }
        Ok(layout)
    }

    /// Writes the mapped objects' values into a TxPDO buffer (SM3's), as `layout` places them.
    pub fn write_process_data(
        &self,
        layout: &ProcessDataLayout,
        buffer: &mut [u8],
    ) -> Result<(), ObjectError> {
        for object in &layout.objects {
            let value = self.bytes(object.index, object.subindex)?;
            copy_bits(
                value,
                0,
                buffer,
                object.bit_offset as usize,
                usize::from(object.bit_length),
            );
        }
        Ok(())
    }

    /// Reads the mapped objects' values out of an RxPDO buffer (SM2's), as `layout` places them.
    pub fn read_process_data(
        &mut self,
        layout: &ProcessDataLayout,
        buffer: &[u8],
    ) -> Result<(), ObjectError> {
        for object in &layout.objects {
            let entry = self.entry_mut(object.index, object.subindex)?;
            copy_bits(
                buffer,
                object.bit_offset as usize,
                &mut entry.value,
                0,
                usize::from(object.bit_length),
            );
        }
        Ok(())
    }

    fn mapping_is_valid(&self, direction: PdoDirection, mapping: u32) -> bool {
        let (index, subindex, bit_length) = split_mapping(mapping);
        if index == 0 {
            return bit_length > 0;
        }
        self.entry(index, subindex).is_ok_and(|entry| {
            entry.mappable == Some(direction)
                && entry.data_type.bit_length() == Some(u32::from(bit_length))
        })
    }

    fn assignment_is_valid(&self, direction: PdoDirection, pdo: u16) -> bool {
        direction.mapping_range().contains(&pdo) && self.objects.contains_key(&pdo)
    }

    /// An SDO upload: the entry's bytes, or with complete access all entries from
    /// `subindex` (0 or 1) to the count in subindex 0, subindex 0 itself padded to 16 bits.
    pub fn upload(
        &self,
        index: u16,
        subindex: u8,
        complete_access: bool,
    ) -> Result<Vec<u8>, AbortCode> {
        let object = self
            .objects
            .get(&index)
            .ok_or(AbortCode::ObjectDoesNotExist)?;
        if complete_access {
            let subindices = complete_access_subindices(object, subindex, object.count())?;
            let mut bytes = Vec::new();
            for sub in subindices {
                let entry = &object.entries[&sub];
                if entry.access == Access::WriteOnly {
                    return Err(AbortCode::WriteOnly);
                }
                bytes.extend_from_slice(&entry.value);
                if sub == 0 {
                    bytes.push(0);
                }
            }
            return Ok(bytes);
        }
        let entry = object
            .entries
            .get(&subindex)
            .ok_or(AbortCode::SubindexDoesNotExist)?;
        if entry.access == Access::WriteOnly {
            return Err(AbortCode::WriteOnly);
        }
        Ok(entry.value.clone())
    }

    /// Whether an SDO download to the entry (or object, with complete access) may start in
    /// `state`: it exists, is writable, and the state allows it.
    pub fn check_download(
        &self,
        index: u16,
        subindex: u8,
        complete_access: bool,
        state: AlState,
    ) -> Result<(), AbortCode> {
        let object = self
            .objects
            .get(&index)
            .ok_or(AbortCode::ObjectDoesNotExist)?;
        let subindices = if complete_access {
            complete_access_subindices(object, subindex, object.count())?
        } else {
            object
                .entries
                .get(&subindex)
                .ok_or(AbortCode::SubindexDoesNotExist)?;
            vec![subindex]
        };
        for sub in subindices {
            let entry = &object.entries[&sub];
            if entry.access == Access::ReadOnly {
                return Err(AbortCode::ReadOnly);
            }
            if !entry.writable_in.contains(state) {
                return Err(AbortCode::NotInThisState);
            }
        }
        Ok(())
    }

    /// An SDO download of `data` to the entry, or with complete access to the entries from
    /// `subindex` (0 or 1), subindex 0 taking 16 bits and giving the count of the rest.
    /// Nothing changes unless every entry takes its value.
    pub fn download(
        &mut self,
        index: u16,
        subindex: u8,
        complete_access: bool,
        data: &[u8],
        state: AlState,
    ) -> Result<(), AbortCode> {
        self.check_download(index, subindex, complete_access, state)?;
        let object = &self.objects[&index];
        let writes: Vec<(u8, Vec<u8>)> = if complete_access {
            let count = if subindex == 0 {
                *data.first().ok_or(AbortCode::LengthMismatch)?
            } else {
                object.count()
            };
            if count > object.entries.keys().copied().max().unwrap_or(0) {
                return Err(AbortCode::ValueTooHigh);
            }
            let mut position = 0;
            let mut writes = Vec::new();
            for sub in complete_access_subindices(object, subindex, count)? {
                let entry = &object.entries[&sub];
                let len = if sub == 0 {
                    2
                } else {
                    entry
                        .data_type
                        .fixed_len()
                        .ok_or(AbortCode::CompleteAccessUnsupported)?
                };
                let bytes = data
                    .get(position..position + len)
                    .ok_or(AbortCode::LengthMismatch)?;
                // Subindex 0 is an UNSIGNED8 padded to 16 bits.
                writes.push((sub, bytes[..len.min(entry.value.len())].to_vec()));
                position += len;
            }
            if position != data.len() {
                return Err(AbortCode::LengthMismatch);
            }
            writes
        } else {
            object.entries[&subindex].check_len(data.len())?;
            vec![(subindex, data.to_vec())]
        };
        let mut staged = self.objects[&index].clone();
        for (sub, bytes) in &writes {
            if !complete_access && *sub != 0 && is_pdo_configuration(index) && staged.count() != 0 {
                return Err(AbortCode::SubindexZeroNotZero);
            }
            staged.entries.get_mut(sub).expect("checked above").value = bytes.clone();
        }
        let written: Vec<u8> = writes.iter().map(|(sub, _)| *sub).collect();
        self.validate_pdo_configuration(index, &staged, &written)?;
        self.objects.insert(index, staged);
        Ok(())
    }

    /// A PDO assignment or mapping object may only count valid entries, and an entry written
    /// must be valid or 0 (cleared).
    fn validate_pdo_configuration(
        &self,
        index: u16,
        object: &Object,
        written: &[u8],
    ) -> Result<(), AbortCode> {
        let (direction, is_assignment) = match (
            PdoDirection::of_assignment(index),
            PdoDirection::of_mapping(index),
        ) {
            (Some(direction), _) => (direction, true),
            (None, Some(direction)) => (direction, false),
            (None, None) => return Ok(()),
        };
        let valid = |value: &[u8]| {
            if is_assignment {
                self.assignment_is_valid(direction, <u16 as CoeValue>::from_le_slice(value))
            } else {
                self.mapping_is_valid(direction, <u32 as CoeValue>::from_le_slice(value))
            }
        };
        let invalid_code = if is_assignment {
            AbortCode::ValueRangeExceeded
        } else {
            AbortCode::CannotBeMapped
        };
        let highest = object.entries.keys().copied().max().unwrap_or(0);
        if object.count() > highest {
            return Err(AbortCode::ValueTooHigh);
        }
        let written_entries = written.iter().copied().filter(|&sub| sub > 0);
        for sub in (1..=object.count()).chain(written_entries) {
            let value = &object.entries[&sub].value;
            let cleared = value.iter().all(|&b| b == 0) && sub > object.count();
            if !cleared && !valid(value) {
                return Err(invalid_code);
            }
        }
        Ok(())
    }
}

fn is_pdo_configuration(index: u16) -> bool {
    PdoDirection::of_assignment(index).is_some() || PdoDirection::of_mapping(index).is_some()
}

/// The subindices a complete access from `subindex` covers when subindex 0 says `count`.
fn complete_access_subindices(
    object: &Object,
    subindex: u8,
    count: u8,
) -> Result<Vec<u8>, AbortCode> {
    if object.code == ObjectCode::Variable || !object.complete_access {
        return Err(AbortCode::CompleteAccessUnsupported);
    }
    if subindex > 1 {
        return Err(AbortCode::UnsupportedAccess);
    }
    let in_use = (1..=count).filter(|s| object.entries.contains_key(s));
    Ok(std::iter::once(0)
        .filter(|_| subindex == 0)
        .chain(in_use)
        .collect())
}

/// A PDO mapping entry: index, subindex and bit length of the mapped object.
pub fn mapping_entry(index: u16, subindex: u8, bit_length: u8) -> u32 {
    u32::from(index) << 16 | u32::from(subindex) << 8 | u32::from(bit_length)
}

fn split_mapping(mapping: u32) -> (u16, u8, u8) {
    ((mapping >> 16) as u16, (mapping >> 8) as u8, mapping as u8)
}

/// Copies `len` bits, LSB first within each byte as EtherCAT process data lays them out.
fn copy_bits(source: &[u8], source_bit: usize, target: &mut [u8], target_bit: usize, len: usize) {
    for bit in 0..len {
        let (s, t) = (source_bit + bit, target_bit + bit);
        let (Some(&byte), Some(out)) = (source.get(s / 8), target.get_mut(t / 8)) else {
            return;
        };
        let mask = 1 << (t % 8);
        if byte >> (s % 8) & 1 != 0 {
            *out |= mask;
        } else {
            *out &= !mask;
        }
    }
}

const MAILBOX_HEADER_LEN: usize = 6;
const MAILBOX_TYPE_ERROR: u8 = 0x00;
const MAILBOX_TYPE_COE: u8 = 0x03;
const COE_SERVICE_SDO_REQUEST: u8 = 0x02;
const COE_SERVICE_SDO_RESPONSE: u8 = 0x03;
/// CoE header, SDO command byte, index, subindex and 4 bytes of data or size.
const SDO_LEN: usize = 10;
/// Bytes of an initiate upload response before its data: mailbox header, CoE header,
/// command, index, subindex, complete size.
const NORMAL_UPLOAD_OVERHEAD: usize = MAILBOX_HEADER_LEN + SDO_LEN;
/// Bytes of a segment before its data: mailbox header, CoE header, command.
const SEGMENT_OVERHEAD: usize = MAILBOX_HEADER_LEN + 3;
/// A segment carries at least 7 bytes (padded), as CiA 301's CAN frames did.
const SEGMENT_MIN_DATA: usize = 7;

/// Client command specifiers (CiA 301 7.2.4.3), bits 5..7 of the SDO command byte.
mod ccs {
    pub const DOWNLOAD_SEGMENT: u8 = 0;
    pub const INITIATE_DOWNLOAD: u8 = 1;
    pub const INITIATE_UPLOAD: u8 = 2;
    pub const UPLOAD_SEGMENT: u8 = 3;
    pub const ABORT: u8 = 4;
}

/// Server command bytes.
mod scs {
    pub const UPLOAD_SEGMENT: u8 = 0x00;
    pub const DOWNLOAD_SEGMENT: u8 = 0x20;
    pub const INITIATE_UPLOAD: u8 = 0x40;
    pub const INITIATE_DOWNLOAD: u8 = 0x60;
    pub const ABORT: u8 = 0x80;
}

const SIZE_INDICATED: u8 = 0x01;
const EXPEDITED: u8 = 0x02;
const COMPLETE_ACCESS: u8 = 0x10;
const TOGGLE: u8 = 0x10;
const LAST_SEGMENT: u8 = 0x01;

#[derive(Debug, Clone, PartialEq)]
enum Transfer {
    Download {
        index: u16,
        subindex: u8,
        complete_access: bool,
        size: usize,
        data: Vec<u8>,
        toggle: bool,
    },
    Upload {
        index: u16,
        subindex: u8,
        data: Vec<u8>,
        sent: usize,
        toggle: bool,
    },
}

/// The SDO server: answers each CoE mailbox from the dictionary, in the AL state the ESC core
/// last gave it.
#[derive(Debug, Clone)]
pub struct CoeServer {
    dictionary: ObjectDictionary,
    al_state: AlState,
    mailbox_out_size: usize,
    mailbox_in_size: usize,
    reply_counter: u8,
    last_request_counter: u8,
    transfer: Option<Transfer>,
}

impl CoeServer {
    /// A server whose mailboxes are `mailbox_out_size` (SM0, master to device) and
    /// `mailbox_in_size` (SM1) bytes long, header included, as the SII's standard mailbox
    /// gives them. It starts in PRE-OP, the first state with a mailbox.
    pub fn new(dictionary: ObjectDictionary, mailbox_out_size: u16, mailbox_in_size: u16) -> Self {
        Self {
            dictionary,
            al_state: AlState::PreOp,
            mailbox_out_size: usize::from(mailbox_out_size),
            mailbox_in_size: usize::from(mailbox_in_size).max(NORMAL_UPLOAD_OVERHEAD + 1),
            reply_counter: 0,
            last_request_counter: 0,
            transfer: None,
        }
    }

    pub fn dictionary(&self) -> &ObjectDictionary {
        &self.dictionary
    }

    pub fn dictionary_mut(&mut self) -> &mut ObjectDictionary {
        &mut self.dictionary
    }

    pub fn al_state(&self) -> AlState {
        self.al_state
    }

    /// The ESC core reports each AL state change. Back in INIT the mailbox starts over:
    /// counters from the start and no transfer in progress, as after a mailbox reset.
    pub fn set_al_state(&mut self, state: AlState) {
        self.al_state = state;
        if state == AlState::Init {
            self.reply_counter = 0;
            self.last_request_counter = 0;
            self.transfer = None;
        }
    }

    /// The counter for the next reply: 1..=7, then 1 again (ETG.1000.4 5.6, 0 only before the
    /// first).
    fn next_counter(&mut self) -> u8 {
        self.reply_counter = if self.reply_counter >= 7 {
            1
        } else {
            self.reply_counter + 1
        };
        self.reply_counter
    }

    fn reply(&mut self, mailbox_type: u8, body: &[u8]) -> Vec<u8> {
        let counter = self.next_counter();
        let mut reply = Vec::with_capacity(MAILBOX_HEADER_LEN + body.len());
        reply.extend_from_slice(&(body.len() as u16).to_le_bytes());
        reply.extend_from_slice(&[0, 0, 0, mailbox_type | counter << 4]);
        reply.extend_from_slice(body);
        reply
    }

    fn mailbox_error(&mut self, code: MailboxErrorCode) -> Vec<u8> {
        let mut body = 0x0001u16.to_le_bytes().to_vec();
        body.extend_from_slice(&(code as u16).to_le_bytes());
        self.reply(MAILBOX_TYPE_ERROR, &body)
    }

    fn sdo_reply(&mut self, command: u8, index: u16, subindex: u8, data: &[u8]) -> Vec<u8> {
        let mut body = vec![0x00, COE_SERVICE_SDO_RESPONSE << 4, command];
        body.extend_from_slice(&index.to_le_bytes());
        body.push(subindex);
        body.extend_from_slice(data);
        self.reply(MAILBOX_TYPE_COE, &body)
    }

    /// An abort travels as an SDO request (ETG.1000.6 Table 40).
    fn abort(&mut self, index: u16, subindex: u8, code: AbortCode) -> Vec<u8> {
        self.transfer = None;
        let mut body = vec![0x00, COE_SERVICE_SDO_REQUEST << 4, scs::ABORT];
        body.extend_from_slice(&index.to_le_bytes());
        body.push(subindex);
        body.extend_from_slice(&code.code().to_le_bytes());
        self.reply(MAILBOX_TYPE_COE, &body)
    }

    fn segment_reply(&mut self, command: u8, data: &[u8]) -> Vec<u8> {
        let unused = SEGMENT_MIN_DATA.saturating_sub(data.len());
        let mut body = vec![
            0x00,
            COE_SERVICE_SDO_RESPONSE << 4,
            command | (unused as u8) << 1,
        ];
        body.extend_from_slice(data);
        body.resize(3 + data.len().max(SEGMENT_MIN_DATA), 0);
        self.reply(MAILBOX_TYPE_COE, &body)
    }

    fn on_sdo(&mut self, sdo: &[u8]) -> Vec<u8> {
        let command = sdo[2];
        let index = u16::from_le_bytes([sdo[3], sdo[4]]);
        let subindex = sdo[5];
        let complete_access = command & COMPLETE_ACCESS != 0;
        match command >> 5 {
            ccs::INITIATE_DOWNLOAD => self.initiate_download(sdo, index, subindex, complete_access),
            ccs::DOWNLOAD_SEGMENT => self.download_segment(sdo),
            ccs::INITIATE_UPLOAD => self.initiate_upload(index, subindex, complete_access),
            ccs::UPLOAD_SEGMENT => self.upload_segment(command),
            ccs::ABORT => {
                self.transfer = None;
                Vec::new()
            }
            _ => self.abort(index, subindex, AbortCode::CommandSpecifierInvalid),
        }
    }

    fn initiate_download(
        &mut self,
        sdo: &[u8],
        index: u16,
        subindex: u8,
        complete_access: bool,
    ) -> Vec<u8> {
        self.transfer = None;
        let command = sdo[2];
        // The reply keeps the request's 4 data bytes in its reserved field, as the EL3004 and
        // EK1914 in the reference captures do.
        let echoed = sdo[6..10].to_vec();
        if let Err(code) =
            self.dictionary
                .check_download(index, subindex, complete_access, self.al_state)
        {
            return self.abort(index, subindex, code);
        }
        if command & EXPEDITED != 0 {
            let len = if command & SIZE_INDICATED != 0 {
                4 - usize::from(command >> 2 & 0x03)
            } else {
                let entry = self
                    .dictionary
                    .object(index)
                    .and_then(|o| o.entry(subindex));
                entry
                    .and_then(|e| e.data_type.fixed_len())
                    .map_or(4, |len| len.min(4))
            };
            let result = self.dictionary.download(
                index,
                subindex,
                complete_access,
                &sdo[6..6 + len],
                self.al_state,
            );
            return match result {
                Ok(()) => self.sdo_reply(scs::INITIATE_DOWNLOAD, index, subindex, &echoed),
                Err(code) => self.abort(index, subindex, code),
            };
        }
        let in_frame = &sdo[SDO_LEN..];
        let size = if command & SIZE_INDICATED != 0 {
            u32::from_le_bytes([sdo[6], sdo[7], sdo[8], sdo[9]]) as usize
        } else {
            in_frame.len()
        };
        if !complete_access {
            if let Some(Err(code)) = self
                .dictionary
                .object(index)
                .and_then(|o| o.entry(subindex))
                .map(|e| e.check_len(size))
            {
                return self.abort(index, subindex, code);
            }
        }
        if size <= in_frame.len() {
            return match self.dictionary.download(
                index,
                subindex,
                complete_access,
                &in_frame[..size],
                self.al_state,
            ) {
                Ok(()) => self.sdo_reply(scs::INITIATE_DOWNLOAD, index, subindex, &echoed),
                Err(code) => self.abort(index, subindex, code),
            };
        }
        if size > usize::from(u16::MAX) {
            return self.abort(index, subindex, AbortCode::TooLong);
        }
        self.transfer = Some(Transfer::Download {
            index,
            subindex,
            complete_access,
            size,
            data: in_frame.to_vec(),
            toggle: false,
        });
        self.sdo_reply(scs::INITIATE_DOWNLOAD, index, subindex, &echoed)
    }

    fn download_segment(&mut self, sdo: &[u8]) -> Vec<u8> {
        let command = sdo[2];
        let Some(Transfer::Download {
            index,
            subindex,
            complete_access,
            size,
            mut data,
            toggle,
        }) = self.transfer.take()
        else {
            return self.abort(0, 0, AbortCode::CommandSpecifierInvalid);
        };
        if (command & TOGGLE != 0) != toggle {
            return self.abort(index, subindex, AbortCode::ToggleBitNotAlternated);
        }
        let segment = &sdo[3..];
        let len = if segment.len() == SEGMENT_MIN_DATA {
            SEGMENT_MIN_DATA - usize::from(command >> 1 & 0x07)
        } else {
            segment.len()
        };
        data.extend_from_slice(&segment[..len]);
        if data.len() > size {
            return self.abort(index, subindex, AbortCode::TooLong);
        }
        let reply_command = scs::DOWNLOAD_SEGMENT | if toggle { TOGGLE } else { 0 };
        if command & LAST_SEGMENT == 0 {
            self.transfer = Some(Transfer::Download {
                index,
                subindex,
                complete_access,
                size,
                data,
                toggle: !toggle,
            });
            return self.segment_reply(reply_command, &[]);
        }
        if data.len() != size {
            return self.abort(index, subindex, AbortCode::LengthMismatch);
        }
        match self
            .dictionary
            .download(index, subindex, complete_access, &data, self.al_state)
        {
            Ok(()) => self.segment_reply(reply_command, &[]),
            Err(code) => self.abort(index, subindex, code),
        }
    }

    fn initiate_upload(&mut self, index: u16, subindex: u8, complete_access: bool) -> Vec<u8> {
        self.transfer = None;
        let data = match self.dictionary.upload(index, subindex, complete_access) {
            Ok(data) => data,
            Err(code) => return self.abort(index, subindex, code),
        };
        let access_flag = if complete_access { COMPLETE_ACCESS } else { 0 };
        if (1..=4).contains(&data.len()) {
            let unused = (4 - data.len()) as u8;
            let command =
                scs::INITIATE_UPLOAD | access_flag | unused << 2 | EXPEDITED | SIZE_INDICATED;
            let mut padded = data;
            padded.resize(4, 0);
            return self.sdo_reply(command, index, subindex, &padded);
        }
        // Data that does not fit starts in this reply and goes on in segments (ETG.1000.6
        // 5.6.2.4.2), as SOEM reads it.
        let first = data
            .len()
            .min(self.mailbox_in_size - NORMAL_UPLOAD_OVERHEAD);
        let mut body = (data.len() as u32).to_le_bytes().to_vec();
        body.extend_from_slice(&data[..first]);
        if first < data.len() {
            self.transfer = Some(Transfer::Upload {
                index,
                subindex,
                data,
                sent: first,
                toggle: false,
            });
        }
        self.sdo_reply(
            scs::INITIATE_UPLOAD | access_flag | SIZE_INDICATED,
            index,
            subindex,
            &body,
        )
    }

    fn upload_segment(&mut self, command: u8) -> Vec<u8> {
        let Some(Transfer::Upload {
            index,
            subindex,
            data,
            sent,
            toggle,
        }) = self.transfer.take()
        else {
            return self.abort(0, 0, AbortCode::CommandSpecifierInvalid);
        };
        if (command & TOGGLE != 0) != toggle {
            return self.abort(index, subindex, AbortCode::ToggleBitNotAlternated);
        }
        let end = data
            .len()
            .min(sent + self.mailbox_in_size - SEGMENT_OVERHEAD);
        let last = end == data.len();
        let reply_command = scs::UPLOAD_SEGMENT
            | if toggle { TOGGLE } else { 0 }
            | if last { LAST_SEGMENT } else { 0 };
        let reply = self.segment_reply(reply_command, &data[sent..end]);
        if !last {
            self.transfer = Some(Transfer::Upload {
                index,
                subindex,
                data,
                sent: end,
                toggle: !toggle,
            });
        }
        reply
    }
}

impl MailboxHandler for CoeServer {
    fn on_al_state(&mut self, state: AlState) {
        self.set_al_state(state);
    }

    fn on_mailbox(&mut self, request: &[u8]) -> Vec<Vec<u8>> {
        let Some(header) = request.get(..MAILBOX_HEADER_LEN) else {
            return vec![self.mailbox_error(MailboxErrorCode::SizeTooShort)];
        };
        let len = usize::from(u16::from_le_bytes([header[0], header[1]]));
        let Some(body) = request.get(MAILBOX_HEADER_LEN..MAILBOX_HEADER_LEN + len) else {
            return vec![self.mailbox_error(MailboxErrorCode::InvalidSize)];
        };
        if self.mailbox_out_size > 0 && MAILBOX_HEADER_LEN + len > self.mailbox_out_size {
            return vec![self.mailbox_error(MailboxErrorCode::InvalidSize)];
        }
        if header[4] & 0x3F != 0 {
            return vec![self.mailbox_error(MailboxErrorCode::InvalidChannel)];
        }
        // A repeated counter is the master writing the same mailbox again (ETG.1000.4 5.6).
        let counter = header[5] >> 4 & 0x07;
        if counter != 0 && counter == self.last_request_counter {
            return Vec::new();
        }
        self.last_request_counter = counter;
        if header[5] & 0x0F != MAILBOX_TYPE_COE {
            return vec![self.mailbox_error(MailboxErrorCode::UnsupportedProtocol)];
        }
        if body.len() < 2 {
            return vec![self.mailbox_error(MailboxErrorCode::SizeTooShort)];
        }
        if body[1] >> 4 != COE_SERVICE_SDO_REQUEST {
            return vec![self.mailbox_error(MailboxErrorCode::ServiceNotSupported)];
        }
        if body.len() < SDO_LEN {
            return vec![self.mailbox_error(MailboxErrorCode::SizeTooShort)];
        }
        let reply = self.on_sdo(body);
        if reply.is_empty() {
            Vec::new()
        } else {
            vec![reply]
        }
    }
}

/// The CiA 402 objects of flexaxis's servo drive: the profile's own indices
/// (`flexaxis_cia402::objects::index`) and the few the dictionary adds.
pub mod cia402 {
    pub use flexaxis_cia402::objects::index::*;
    pub const TARGET_POSITION: u16 = 0x607A;
    pub const SUPPORTED_DRIVE_MODES: u16 = 0x6502;

    /// Modes of operation (0x6060/0x6061).
    pub const MODE_CSP: i8 = 8;
    pub const MODE_CSV: i8 = 9;
    pub const MODE_CST: i8 = flexaxis_cia402::MODE_CYCLIC_SYNC_TORQUE;
}

/// The analog terminal's channels: a record each, status at subindex 1, value at 2.
pub mod analog {
    pub const ACCELEROMETER: u16 = 0x6000;
    pub const LASER: u16 = 0x6010;
    pub const STATUS: u8 = 1;
    pub const VALUE: u8 = 2;
}

/// Mapping objects hold this many entries when the master may reconfigure them.
const CONFIGURABLE_MAPPING_ENTRIES: usize = 8;

fn mapping_object(pdo: &Pdo, writable: bool) -> Object {
    let mut mappings: Vec<u32> = pdo
        .entries
        .iter()
        .map(|e| mapping_entry(e.index, e.subindex, e.bit_length))
        .collect();
    let count = mappings.len() as u8;
    let entry = |value: u32| {
        if writable {
            Entry::read_write(value).writable_in(AlStates::PRE_OP)
        } else {
            Entry::read_only(value)
        }
    };
    if writable {
        mappings.resize(mappings.len().max(CONFIGURABLE_MAPPING_ENTRIES), 0);
    }
    let direction = if PdoDirection::of_mapping(pdo.index) == Some(PdoDirection::Rx) {
        "RxPDO"
    } else {
        "TxPDO"
    };
    let count_entry = if writable {
        Entry::read_write(count).writable_in(AlStates::PRE_OP)
    } else {
        Entry::read_only(count)
    };
    Object::array(
        &format!("{direction} mapping {:#06x}", pdo.index),
        count_entry,
        mappings.into_iter().map(entry).collect(),
    )
}

fn assignment_object(pdos: &[Pdo], sync_manager: u8, writable: bool) -> Object {
    let assigned: Vec<u16> = pdos
        .iter()
        .filter(|p| p.sync_manager == sync_manager)
        .map(|p| p.index)
        .collect();
    let others = pdos
        .iter()
        .filter(|p| p.sync_manager != sync_manager)
        .map(|p| p.index);
    let count = assigned.len() as u8;
    let all: Vec<u16> = assigned.into_iter().chain(others).collect();
    let (count_entry, entry): (Entry, fn(u16) -> Entry) = if writable {
        (
            Entry::read_write(count).writable_in(AlStates::PRE_OP),
            |pdo| Entry::read_write(pdo).writable_in(AlStates::PRE_OP),
        )
    } else {
        (Entry::read_only(count), Entry::read_only)
    };
    Object::array(
        &format!("SM{sync_manager} PDO assignment"),
        count_entry,
        all.into_iter().map(entry).collect(),
    )
}

/// 0x1C32/0x1C33 as a master reads them (ETG.1020 21.1): free run by default, DC SYNC0 and
/// SM-synchronous supported.
fn sync_manager_parameter(name: &str, cycle_time_ns: u32) -> Object {
    Object::record(
        name,
        vec![
            (0x01, Entry::read_write(0u16).writable_in(AlStates::PRE_OP)),
            (
                0x02,
                Entry::read_write(cycle_time_ns).writable_in(AlStates::PRE_OP),
            ),
            (0x03, Entry::read_only(0u32)),
            (0x04, Entry::read_only(0x0007u16)),
            (0x05, Entry::read_only(125_000u32)),
            (0x06, Entry::read_only(0u32)),
            (0x08, Entry::read_write(0u16)),
            (0x09, Entry::read_only(0u32)),
            (
                0x0A,
                Entry::read_write(cycle_time_ns).writable_in(AlStates::PRE_OP),
            ),
            (0x0B, Entry::read_only(0u16)),
            (0x0C, Entry::read_only(0u16)),
            (0x20, Entry::read_only(false)),
        ],
    )
    .without_complete_access()
}

impl ObjectDictionary {
    /// The communication objects an SII description implies: device type 0x1000, name
    /// 0x1008, versions 0x1009/0x100A, identity 0x1018, SM communication types 0x1C00, the
    /// PDO mappings of every PDO it lists, the assignments 0x1C12/0x1C13 (the PDOs the SII
    /// puts on SM2/SM3 assigned, the others listed after the count), and 0x1C32/0x1C33. The
    /// mappings and assignments are writable in PRE-OP when the General category's CoE
    /// details allow PDO configuration and assignment.
    pub fn from_description(description: &DeviceDescription, device_type: u32) -> Self {
        let identity = &description.identity;
        let coe_details = description
            .general
            .as_ref()
            .map(|g| g.coe_details)
            .unwrap_or_default();
        let mut dictionary = Self::new();
        dictionary.insert(
            0x1000,
            Object::variable("Device type", Entry::read_only(device_type)),
        );
        dictionary.insert(
            0x1008,
            Object::variable(
                "Device name",
                Entry::string(description.name().unwrap_or_default()),
            ),
        );
        dictionary.insert(
            0x1009,
            Object::variable(
                "Hardware version",
                Entry::string(&format!("{}", identity.revision >> 16)),
            ),
        );
        dictionary.insert(
            0x100A,
            Object::variable("Software version", Entry::string(env!("CARGO_PKG_VERSION"))),
        );
        dictionary.insert(
            0x1018,
            Object::record(
                "Identity",
                vec![
                    (1, Entry::read_only(identity.vendor_id)),
                    (2, Entry::read_only(identity.product_code)),
                    (3, Entry::read_only(identity.revision)),
                    (4, Entry::read_only(identity.serial)),
                ],
            ),
        );
        let sm_types: Vec<Entry> = description
            .sync_managers
            .iter()
            .map(|sm| {
                Entry::read_only(match sm.sm_type {
                    crate::sii::SyncManagerType::Unused => 0u8,
                    crate::sii::SyncManagerType::MailboxOut => 1,
                    crate::sii::SyncManagerType::MailboxIn => 2,
                    crate::sii::SyncManagerType::ProcessDataOut => 3,
                    crate::sii::SyncManagerType::ProcessDataIn => 4,
                    crate::sii::SyncManagerType::Other(other) => other,
                })
            })
            .collect();
        dictionary.insert(
            0x1C00,
            Object::array(
                "Sync manager type",
                Entry::read_only(sm_types.len() as u8),
                sm_types,
            ),
        );
        let configurable = coe_details.contains(crate::sii::CoeDetails::PDO_CONFIG);
        for pdo in description.rx_pdos.iter().chain(&description.tx_pdos) {
            dictionary.insert(pdo.index, mapping_object(pdo, configurable));
        }
        let assignable = coe_details.contains(crate::sii::CoeDetails::PDO_ASSIGN);
        dictionary.insert(
            0x1C12,
            assignment_object(
                &description.rx_pdos,
                2,
                assignable && !description.rx_pdos.is_empty(),
            ),
        );
        dictionary.insert(
            0x1C13,
            assignment_object(
                &description.tx_pdos,
                3,
                assignable && !description.tx_pdos.is_empty(),
            ),
        );
        const DEFAULT_CYCLE_TIME_NS: u32 = 1_000_000;
        if !description.rx_pdos.is_empty() {
            dictionary.insert(
                0x1C32,
                sync_manager_parameter("SM output parameter", DEFAULT_CYCLE_TIME_NS),
            );
        }
        dictionary.insert(
            0x1C33,
            sync_manager_parameter("SM input parameter", DEFAULT_CYCLE_TIME_NS),
        );
        dictionary
    }

    /// flexaxis's servo drive: the communication objects of
    /// [`DeviceDescription::flexaxis_servo_drive`] and its CiA 402 objects ([`cia402`]).
    pub fn flexaxis_servo_drive() -> Self {
        use cia402::*;
        use PdoDirection::{Rx, Tx};
        // CiA 402 device type: profile 402, servo drive.
        let mut dictionary =
            Self::from_description(&DeviceDescription::flexaxis_servo_drive(), 0x0002_0192);
        let objects = [
            (
                ERROR_CODE,
                "Error code",
                Entry::read_only(0u16).mappable(Tx),
            ),
            (
                CONTROLWORD,
                "Controlword",
                Entry::read_write(0u16).mappable(Rx),
            ),
            (
                STATUSWORD,
                "Statusword",
                Entry::read_only(0u16).mappable(Tx),
            ),
            // 2: slow down on the quick stop ramp, then switch on disabled.
            (
                QUICK_STOP_OPTION_CODE,
                "Quick stop option code",
                Entry::read_write(2i16),
            ),
            (
                MODES_OF_OPERATION,
                "Modes of operation",
                Entry::read_write(0i8).mappable(Rx),
            ),
            (
                MODES_OF_OPERATION_DISPLAY,
                "Modes of operation display",
                Entry::read_only(0i8).mappable(Tx),
            ),
            (
                POSITION_ACTUAL_VALUE,
                "Position actual value",
                Entry::read_only(0i32).mappable(Tx),
            ),
            (
                VELOCITY_ACTUAL_VALUE,
                "Velocity actual value",
                Entry::read_only(0i32).mappable(Tx),
            ),
            (
                TARGET_TORQUE,
                "Target torque",
                Entry::read_write(0i16).mappable(Rx),
            ),
            (
                RATED_TORQUE,
                "Rated torque",
                Entry::read_write(1_000u32).writable_in(AlStates::PRE_OP),
            ),
            (
                TORQUE_ACTUAL_VALUE,
                "Torque actual value",
                Entry::read_only(0i16).mappable(Tx),
            ),
            (
                TARGET_POSITION,
                "Target position",
                Entry::read_write(0i32).mappable(Rx),
            ),
            // Bits 7 (CSP) and 9 (CST).
            (
                SUPPORTED_DRIVE_MODES,
                "Supported drive modes",
                Entry::read_only(0x0000_0280u32),
            ),
        ];
        for (index, name, entry) in objects {
            dictionary.insert(index, Object::variable(name, entry));
        }
        dictionary
    }

    /// flexaxis's analog terminal: the communication objects of
    /// [`DeviceDescription::flexaxis_analog_terminal`] and a record per channel ([`analog`]).
    pub fn flexaxis_analog_terminal() -> Self {
        use analog::*;
        // CiA 401 device type with analog inputs (bit 18).
        let mut dictionary =
            Self::from_description(&DeviceDescription::flexaxis_analog_terminal(), 0x0004_0191);
        for (index, name) in [
            (ACCELEROMETER, "AI inputs accelerometer"),
            (LASER, "AI inputs laser"),
        ] {
            let channel = Object::record(
                name,
                vec![
                    (STATUS, Entry::read_only(0u16).mappable(PdoDirection::Tx)),
                    (VALUE, Entry::read_only(0i16).mappable(PdoDirection::Tx)),
                ],
            );
            dictionary.insert(index, channel);
        }
        dictionary
    }
}
