//! The SII EEPROM image (ETG.1000.6 Table 16/17, ETG.2010): words, the identity area, and the
//! categories.
//!
//! Owns the image's layout in both directions: [`SiiImage::parse`] reads an image (a dump of a
//! real device or a generated one) into a [`DeviceDescription`], [`SiiImage::generate`] writes a
//! description into words with a correct checksum. It must not know how the ESC serves the
//! words over registers 0x0500..0x050F (that is the ESC core's) nor what the objects behind the
//! PDO entries mean (that is [`crate::coe`]'s).

use thiserror::Error;

/// Word address of the first category (ETG.1000.6 Table 17).
pub const FIRST_CATEGORY_WORD: u16 = 0x40;
/// Word address of the checksum over words 0..=6.
pub const CHECKSUM_WORD: u16 = 7;

const END_CATEGORY: u16 = 0xFFFF;
const GENERAL_LEN_BYTES: usize = 32;
const SYNC_MANAGER_LEN_BYTES: usize = 8;
const PDO_HEADER_LEN_BYTES: usize = 8;
const PDO_ENTRY_LEN_BYTES: usize = 8;

/// An SII EEPROM image: 16-bit words, little endian on the wire, word 0 first. Words past
/// the end read as 0xFFFF, as an erased EEPROM does.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SiiImage {
    words: Vec<u16>,
}

/// Why bytes are not an image or an image is not a description.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum SiiError {
    #[error("the image has {words} words, the identity area needs {needed}")]
    TooShortForIdentity { words: usize, needed: usize },
    #[error("hex text: {found:?} at byte {offset} is not a hex digit")]
    HexDigit { offset: usize, found: char },
    #[error("hex text has an odd number of digits ({digits})")]
    HexOddDigits { digits: usize },
    #[error(
        "category {category_type} at word {word:#06x} claims {len_words} words, past the image's \
         end at word {image_words:#06x}"
    )]
    CategoryOverrun {
        category_type: u16,
        word: u16,
        len_words: u16,
        image_words: usize,
    },
    #[error("{category} category at word {word:#06x}: {field} needs byte {needed}, the category has {len}")]
    CategoryTooShort {
        category: &'static str,
        word: u16,
        field: &'static str,
        needed: usize,
        len: usize,
    },
}

/// Why a description cannot be written as an image: a count or length beyond its field.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum SiiGenerateError {
    #[error("{field} is {value}, its field holds at most {max}")]
    TooMany {
        field: &'static str,
        value: usize,
        max: usize,
    },
}

/// Mailbox protocols (word 0x1C, ETG.1000.6 Table 18).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct MailboxProtocols(pub u16);

impl MailboxProtocols {
    pub const AOE: Self = Self(0x0001);
    pub const EOE: Self = Self(0x0002);
    pub const COE: Self = Self(0x0004);
    pub const FOE: Self = Self(0x0008);
    pub const SOE: Self = Self(0x0010);
    pub const VOE: Self = Self(0x0020);

    pub fn contains(self, other: Self) -> bool {
        self.0 & other.0 == other.0
    }
}

/// One mailbox's place in ESC memory, as the identity area gives it (receive = master to
/// device, SM0; send = device to master, SM1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct MailboxArea {
    pub receive_offset: u16,
    pub receive_size: u16,
    pub send_offset: u16,
    pub send_size: u16,
}

/// The identity area, words 0x00..0x3F, without the checksum (computed from words 0..=6).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Identity {
    /// Word 0, loaded into register 0x0140.
    pub pdi_control: u16,
    /// Word 1, loaded into register 0x0150.
    pub pdi_configuration: u16,
    /// Word 2, in units of 10 ns, loaded into register 0x0982.
    pub sync_impulse_length: u16,
    /// Word 3, loaded into register 0x0152.
    pub pdi_configuration_2: u16,
    /// Word 4, loaded into register 0x0012.
    pub station_alias: u16,
    pub vendor_id: u32,
    pub product_code: u32,
    pub revision: u32,
    pub serial: u32,
    /// Words 0x14..0x17.
    pub bootstrap_mailbox: MailboxArea,
    /// Words 0x18..0x1B.
    pub standard_mailbox: MailboxArea,
    pub mailbox_protocols: MailboxProtocols,
    /// Word 0x3E: the EEPROM's size in KiBit, minus one.
    pub eeprom_size: u16,
    /// Word 0x3F.
    pub version: u16,
}

impl Identity {
    pub fn eeprom_size_bytes(&self) -> usize {
        (usize::from(self.eeprom_size) + 1) * 128
    }
}

/// CoE details in the General category (ETG.2010 Table 5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CoeDetails(pub u8);

impl CoeDetails {
    pub const SDO: Self = Self(0x01);
    pub const SDO_INFO: Self = Self(0x02);
    pub const PDO_ASSIGN: Self = Self(0x04);
    pub const PDO_CONFIG: Self = Self(0x08);
    pub const STARTUP_UPLOAD: Self = Self(0x10);
    pub const COMPLETE_ACCESS: Self = Self(0x20);

    pub fn contains(self, other: Self) -> bool {
        self.0 & other.0 == other.0
    }
}

impl core::ops::BitOr for CoeDetails {
    type Output = Self;
    fn bitor(self, rhs: Self) -> Self {
        Self(self.0 | rhs.0)
    }
}

/// The General category (type 30, ETG.2010 Table 5). String indices are 1-based into
/// [`DeviceDescription::strings`], 0 meaning none.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct General {
    pub group_index: u8,
    pub image_index: u8,
    pub order_index: u8,
    pub name_index: u8,
    pub coe_details: CoeDetails,
    /// Bit 0: FoE supported.
    pub foe_details: u8,
    /// Bit 0: EoE supported.
    pub eoe_details: u8,
    pub soe_channels: u8,
    pub ds402_channels: u8,
    pub sysman_class: u8,
    /// Bit 0 enable SAFE-OP, bit 1 enable not-LRW, bit 2 mailbox data link layer, bit 3
    /// identification via AL status, bit 4 identification via PHY memory.
    pub flags: u8,
    /// Current drawn from the E-Bus in mA (negative: fed into it).
    pub current_on_ebus_ma: i16,
    /// One nibble per port: 0 unused, 1 MII, 2 reserved, 3 E-Bus, 4 fast hot connect.
    pub physical_ports: u16,
    pub physical_memory_address: u16,
}

impl General {
    pub fn foe_enabled(&self) -> bool {
        self.foe_details & 0x01 != 0
    }

    pub fn eoe_enabled(&self) -> bool {
        self.eoe_details & 0x01 != 0
    }
}

/// What an FMMU is for (FMMU category, type 40).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FmmuUsage {
    /// Written as 0x00; 0xFF reads as unused too.
    Unused,
    Outputs,
    Inputs,
    SyncManagerStatus,
    Reserved(u8),
}

impl FmmuUsage {
    fn from_byte(byte: u8) -> Self {
        match byte {
            0x00 | 0xFF => Self::Unused,
            0x01 => Self::Outputs,
            0x02 => Self::Inputs,
            0x03 => Self::SyncManagerStatus,
            other => Self::Reserved(other),
        }
    }

    fn to_byte(self) -> u8 {
        match self {
            Self::Unused => 0x00,
            Self::Outputs => 0x01,
            Self::Inputs => 0x02,
            Self::SyncManagerStatus => 0x03,
            Self::Reserved(other) => other,
        }
    }
}

/// What a sync manager is for (SyncManager category, type 41).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SyncManagerType {
    Unused,
    MailboxOut,
    MailboxIn,
    ProcessDataOut,
    ProcessDataIn,
    Other(u8),
}

impl SyncManagerType {
    fn from_byte(byte: u8) -> Self {
        match byte {
            0 => Self::Unused,
            1 => Self::MailboxOut,
            2 => Self::MailboxIn,
            3 => Self::ProcessDataOut,
            4 => Self::ProcessDataIn,
            other => Self::Other(other),
        }
    }

    fn to_byte(self) -> u8 {
        match self {
            Self::Unused => 0,
            Self::MailboxOut => 1,
            Self::MailboxIn => 2,
            Self::ProcessDataOut => 3,
            Self::ProcessDataIn => 4,
            Self::Other(other) => other,
        }
    }
}

/// One sync manager's default configuration: what the master writes to registers 0x0800+8n.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SyncManagerEntry {
    pub start_address: u16,
    pub length: u16,
    /// Register 0x0804+8n: mode (bits 0-1), direction (bits 2-3), interrupts, watchdog (bit 6).
    pub control: u8,
    /// Bit 0 enable, bit 1 fixed content, bit 2 virtual, bit 3 OP only.
    pub enable: u8,
    pub sm_type: SyncManagerType,
}

/// One entry of a PDO (ETG.2010 Table 9). Index 0 is padding of `bit_length` bits.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PdoEntry {
    pub index: u16,
    pub subindex: u8,
    pub name_index: u8,
    /// CoE data type (ETG.1000.6 Table 63), 0 for padding.
    pub data_type: u8,
    pub bit_length: u8,
    pub flags: u16,
}

/// A TxPDO or RxPDO (categories 50 and 51, ETG.2010 Table 8).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Pdo {
    pub index: u16,
    /// The sync manager it is assigned to by default (0xFF: none).
    pub sync_manager: u8,
    pub dc_sync: u8,
    pub name_index: u8,
    pub flags: u16,
    pub entries: Vec<PdoEntry>,
}

impl Pdo {
    pub fn bit_length(&self) -> u32 {
        self.entries.iter().map(|e| u32::from(e.bit_length)).sum()
    }
}

/// A category this module keeps as words: DC (type 60), device-specific, vendor-specific.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawCategory {
    pub category_type: u16,
    pub words: Vec<u16>,
}

/// Everything an image says about a device.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct DeviceDescription {
    pub identity: Identity,
    /// The strings category; index `i` in the image is `strings[i - 1]`. A string ends at its
    /// first NUL; bytes that are not UTF-8 are read lossily.
    pub strings: Vec<String>,
    pub general: Option<General>,
    pub fmmus: Vec<FmmuUsage>,
    pub sync_managers: Vec<SyncManagerEntry>,
    pub tx_pdos: Vec<Pdo>,
    pub rx_pdos: Vec<Pdo>,
    /// The DC category (type 60), as words.
    pub distributed_clock: Option<Vec<u16>>,
    /// Categories other than the above, in image order (generated after the known ones).
    pub other_categories: Vec<RawCategory>,
}

impl DeviceDescription {
    /// The string at 1-based `index`, `None` for 0 or past the end.
    pub fn string(&self, index: u8) -> Option<&str> {
        let position = usize::from(index).checked_sub(1)?;
        self.strings.get(position).map(String::as_str)
    }

    /// The name from the General category's name index.
    pub fn name(&self) -> Option<&str> {
        self.string(self.general.as_ref()?.name_index)
    }
}

/// CRC-8 with polynomial 0x07 and initial value 0xFF, no reflection (ETG.1000.6 Table 16).
pub fn crc8(bytes: &[u8]) -> u8 {
    bytes.iter().fold(0xFF, |crc, &byte| {
        (0..8).fold(crc ^ byte, |crc, _| {
            if crc & 0x80 != 0 {
                (crc << 1) ^ 0x07
            } else {
                crc << 1
            }
        })
    })
}

impl SiiImage {
    pub fn from_words(words: Vec<u16>) -> Self {
        Self { words }
    }

    /// The image from raw bytes, little endian; an odd last byte is padded with 0xFF.
    pub fn from_bytes(bytes: &[u8]) -> Self {
        let words = bytes
            .chunks(2)
            .map(|c| u16::from_le_bytes([c[0], *c.get(1).unwrap_or(&0xFF)]))
            .collect();
        Self { words }
    }

    /// An image from a dump file's contents: hex text (digit pairs, whitespace, `0x` prefixes
    /// and commas ignored) when every byte is such text, raw bytes otherwise. The `.hex`
    /// dumps in the reference data are raw bytes despite their name.
    pub fn from_dump(contents: &[u8]) -> Result<Self, SiiError> {
        let is_text = !contents.is_empty()
            && contents.iter().all(|b| {
                b.is_ascii_hexdigit() || b.is_ascii_whitespace() || matches!(b, b',' | b'x' | b'X')
            });
        if !is_text {
            return Ok(Self::from_bytes(contents));
        }
        let text = String::from_utf8_lossy(contents)
            .replace("0x", " ")
            .replace("0X", " ");
        let mut digits = Vec::new();
        for (offset, c) in text.char_indices() {
            if c.is_ascii_whitespace() || c == ',' {
                continue;
            }
            let digit = c
                .to_digit(16)
                .ok_or(SiiError::HexDigit { offset, found: c })?;
            digits.push(digit as u8);
        }
        if digits.len() % 2 != 0 {
            return Err(SiiError::HexOddDigits {
                digits: digits.len(),
            });
        }
        let bytes: Vec<u8> = digits
            .chunks(2)
            .map(|pair| pair[0] << 4 | pair[1])
            .collect();
        Ok(Self::from_bytes(&bytes))
    }

    /// The word at word address `address`.
    pub fn word(&self, address: u16) -> u16 {
        self.words.get(address as usize).copied().unwrap_or(0xFFFF)
    }

    pub fn words(&self) -> &[u16] {
        &self.words
    }

    /// The image as bytes, little endian, as a `.bin` dump holds it.
    pub fn to_bytes(&self) -> Vec<u8> {
        self.words.iter().flat_map(|w| w.to_le_bytes()).collect()
    }

    /// The configured station alias (word 4), which the ESC loads into register 0x0012.
    pub fn station_alias(&self) -> u16 {
        self.word(4)
    }

    /// The checksum as stored: the low byte of word 7.
    pub fn stored_checksum(&self) -> u8 {
        self.word(CHECKSUM_WORD).to_le_bytes()[0]
    }

    /// The checksum over words 0..=6, as the ESC computes it when it loads the image.
    pub fn computed_checksum(&self) -> u8 {
        let bytes: Vec<u8> = (0..CHECKSUM_WORD)
            .flat_map(|a| self.word(a).to_le_bytes())
            .collect();
        crc8(&bytes)
    }

    pub fn checksum_matches(&self) -> bool {
        self.stored_checksum() == self.computed_checksum()
    }

    fn dword(&self, address: u16) -> u32 {
        u32::from(self.word(address)) | u32::from(self.word(address + 1)) << 16
    }

    fn mailbox_area(&self, first_word: u16) -> MailboxArea {
        MailboxArea {
            receive_offset: self.word(first_word),
            receive_size: self.word(first_word + 1),
            send_offset: self.word(first_word + 2),
            send_size: self.word(first_word + 3),
        }
    }

    /// The identity area (words 0x00..0x3F).
    pub fn identity(&self) -> Result<Identity, SiiError> {
        let needed = usize::from(FIRST_CATEGORY_WORD);
        if self.words.len() < needed {
            return Err(SiiError::TooShortForIdentity {
                words: self.words.len(),
                needed,
            });
        }
        Ok(Identity {
            pdi_control: self.word(0),
            pdi_configuration: self.word(1),
            sync_impulse_length: self.word(2),
            pdi_configuration_2: self.word(3),
            station_alias: self.word(4),
            vendor_id: self.dword(0x08),
            product_code: self.dword(0x0A),
            revision: self.dword(0x0C),
            serial: self.dword(0x0E),
            bootstrap_mailbox: self.mailbox_area(0x14),
            standard_mailbox: self.mailbox_area(0x18),
            mailbox_protocols: MailboxProtocols(self.word(0x1C)),
            eeprom_size: self.word(0x3E),
            version: self.word(0x3F),
        })
    }

    /// The categories from word 0x40 up to the end marker (or the image's end), each as
    /// its type and words.
    pub fn categories(&self) -> Result<Vec<RawCategory>, SiiError> {
        let mut categories = Vec::new();
        let mut address = usize::from(FIRST_CATEGORY_WORD);
        while address < self.words.len() {
            let category_type = self.words[address];
            if category_type == END_CATEGORY {
                break;
            }
            let len_words = self.word((address + 1) as u16);
            let body = address + 2;
            let end = body + usize::from(len_words);
            if end > self.words.len() {
                return Err(SiiError::CategoryOverrun {
                    category_type,
                    word: address as u16,
                    len_words,
                    image_words: self.words.len(),
                });
            }
            categories.push(RawCategory {
                category_type,
                words: self.words[body..end].to_vec(),
            });
            address = end;
        }
        Ok(categories)
    }

    /// The whole description: identity and categories.
    pub fn parse(&self) -> Result<DeviceDescription, SiiError> {
        let mut description = DeviceDescription {
            identity: self.identity()?,
            ..Default::default()
        };
        let mut word = FIRST_CATEGORY_WORD;
        for category in self.categories()? {
            let bytes: Vec<u8> = category
                .words
                .iter()
                .flat_map(|w| w.to_le_bytes())
                .collect();
            let reader = CategoryReader {
                bytes: &bytes,
                word,
                name: category_name(category.category_type),
            };
            match category.category_type {
                10 => description.strings.extend(reader.strings()?),
                30 => description.general = Some(reader.general()?),
                40 => description.fmmus.extend(parse_fmmus(&bytes)),
                41 => description.sync_managers.extend(reader.sync_managers()?),
                50 => description.tx_pdos.extend(reader.pdos()?),
                51 => description.rx_pdos.extend(reader.pdos()?),
                60 => description.distributed_clock = Some(category.words),
                _ => description.other_categories.push(category),
            }
            word += 2 + bytes.len() as u16 / 2;
        }
        Ok(description)
    }

    /// The image of a description: identity with its checksum, then strings, general, FMMU,
    /// sync managers, TxPDOs, RxPDOs, DC and the other categories, the end marker, and 0xFFFF
    /// up to the EEPROM size the identity declares.
    pub fn generate(description: &DeviceDescription) -> Result<SiiImage, SiiGenerateError> {
        let mut words = identity_words(&description.identity);
        let mut push = |category_type: u16, bytes: Vec<u8>| {
            let image = SiiImage::from_bytes(&bytes);
            words.push(category_type);
            words.push(image.words.len() as u16);
            words.extend(image.words);
        };
        if !description.strings.is_empty() {
            push(10, strings_bytes(&description.strings)?);
        }
        if let Some(general) = &description.general {
            push(30, general_bytes(general));
        }
        if !description.fmmus.is_empty() {
            let mut bytes: Vec<u8> = description.fmmus.iter().map(|u| u.to_byte()).collect();
            if bytes.len() & 1 == 1 {
                bytes.push(0xFF);
            }
            push(40, bytes);
        }
        if !description.sync_managers.is_empty() {
            push(41, sync_manager_bytes(&description.sync_managers));
        }
        if !description.tx_pdos.is_empty() {
            push(50, pdo_bytes(&description.tx_pdos)?);
        }
        if !description.rx_pdos.is_empty() {
            push(51, pdo_bytes(&description.rx_pdos)?);
        }
        if let Some(dc) = &description.distributed_clock {
            push(60, dc.iter().flat_map(|w| w.to_le_bytes()).collect());
        }
        for category in &description.other_categories {
            push(
                category.category_type,
                category
                    .words
                    .iter()
                    .flat_map(|w| w.to_le_bytes())
                    .collect(),
            );
        }
        let category_words = words.len();
        let max_category_words = usize::from(u16::MAX);
        if category_words > max_category_words {
            return Err(SiiGenerateError::TooMany {
                field: "image words",
                value: category_words,
                max: max_category_words,
            });
        }
        words.push(END_CATEGORY);
        let declared_words = description.identity.eeprom_size_bytes() / 2;
        if words.len() < declared_words {
            words.resize(declared_words, 0xFFFF);
        }
        Ok(SiiImage { words })
    }
}

fn identity_words(identity: &Identity) -> Vec<u16> {
    let mut words = vec![0u16; usize::from(FIRST_CATEGORY_WORD)];
    words[0] = identity.pdi_control;
    words[1] = identity.pdi_configuration;
    words[2] = identity.sync_impulse_length;
    words[3] = identity.pdi_configuration_2;
    words[4] = identity.station_alias;
    let checksum = SiiImage {
        words: words.clone(),
    }
    .computed_checksum();
    words[7] = u16::from(checksum);
    for (address, value) in [
        (0x08, identity.vendor_id),
        (0x0A, identity.product_code),
        (0x0C, identity.revision),
        (0x0E, identity.serial),
    ] {
        words[address] = value as u16;
        words[address + 1] = (value >> 16) as u16;
    }
    for (first, area) in [
        (0x14, identity.bootstrap_mailbox),
        (0x18, identity.standard_mailbox),
    ] {
        words[first..first + 4].copy_from_slice(&[
            area.receive_offset,
            area.receive_size,
            area.send_offset,
            area.send_size,
        ]);
    }
    words[0x1C] = identity.mailbox_protocols.0;
    words[0x3E] = identity.eeprom_size;
    words[0x3F] = identity.version;
    words
}

fn category_name(category_type: u16) -> &'static str {
    match category_type {
        10 => "strings",
        30 => "general",
        41 => "sync manager",
        50 => "TxPDO",
        51 => "RxPDO",
        _ => "other",
    }
}

struct CategoryReader<'a> {
    bytes: &'a [u8],
    word: u16,
    name: &'static str,
}

impl CategoryReader<'_> {
    fn slice(&self, start: usize, len: usize, field: &'static str) -> Result<&[u8], SiiError> {
        self.bytes
            .get(start..start + len)
            .ok_or(SiiError::CategoryTooShort {
                category: self.name,
                word: self.word,
                field,
                needed: start + len,
                len: self.bytes.len(),
            })
    }

    fn strings(&self) -> Result<Vec<String>, SiiError> {
        let Some((&count, _)) = self.bytes.split_first() else {
            return Ok(Vec::new());
        };
        let mut position = 1;
        let mut strings = Vec::with_capacity(usize::from(count));
        for _ in 0..count {
            let len = self.slice(position, 1, "string length")?[0];
            let text = self.slice(position + 1, usize::from(len), "string text")?;
            // Some images pad strings with NULs inside their length; the text ends at the first.
            let text = text.split(|&b| b == 0).next().unwrap_or_default();
            strings.push(String::from_utf8_lossy(text).into_owned());
            position += 1 + usize::from(len);
        }
        Ok(strings)
    }

    fn general(&self) -> Result<General, SiiError> {
        // Older images end the category after the physical memory address (byte 0x13).
        let b = self.slice(0, 0x14, "physical memory address")?;
        Ok(General {
            group_index: b[0],
            image_index: b[1],
            order_index: b[2],
            name_index: b[3],
            coe_details: CoeDetails(b[5]),
            foe_details: b[6],
            eoe_details: b[7],
            soe_channels: b[8],
            ds402_channels: b[9],
            sysman_class: b[10],
            flags: b[11],
            current_on_ebus_ma: i16::from_le_bytes([b[12], b[13]]),
            physical_ports: u16::from_le_bytes([b[0x10], b[0x11]]),
            physical_memory_address: u16::from_le_bytes([b[0x12], b[0x13]]),
        })
    }

    fn sync_managers(&self) -> Result<Vec<SyncManagerEntry>, SiiError> {
        (0..self.bytes.len() / SYNC_MANAGER_LEN_BYTES)
            .map(|n| {
                let b = self.slice(
                    n * SYNC_MANAGER_LEN_BYTES,
                    SYNC_MANAGER_LEN_BYTES,
                    "sync manager",
                )?;
                Ok(SyncManagerEntry {
                    start_address: u16::from_le_bytes([b[0], b[1]]),
                    length: u16::from_le_bytes([b[2], b[3]]),
                    control: b[4],
                    enable: b[6],
                    sm_type: SyncManagerType::from_byte(b[7]),
                })
            })
            .collect()
    }

    fn pdos(&self) -> Result<Vec<Pdo>, SiiError> {
        let mut pdos = Vec::new();
        let mut position = 0;
        while position + PDO_HEADER_LEN_BYTES <= self.bytes.len() {
            let h = self.slice(position, PDO_HEADER_LEN_BYTES, "PDO header")?;
            let entry_count = usize::from(h[2]);
            let mut pdo = Pdo {
                index: u16::from_le_bytes([h[0], h[1]]),
                sync_manager: h[3],
                dc_sync: h[4],
                name_index: h[5],
                flags: u16::from_le_bytes([h[6], h[7]]),
                entries: Vec::with_capacity(entry_count),
            };
            position += PDO_HEADER_LEN_BYTES;
            for _ in 0..entry_count {
                let e = self.slice(position, PDO_ENTRY_LEN_BYTES, "PDO entry")?;
                pdo.entries.push(PdoEntry {
                    index: u16::from_le_bytes([e[0], e[1]]),
                    subindex: e[2],
                    name_index: e[3],
                    data_type: e[4],
                    bit_length: e[5],
                    flags: u16::from_le_bytes([e[6], e[7]]),
                });
                position += PDO_ENTRY_LEN_BYTES;
            }
            pdos.push(pdo);
        }
        Ok(pdos)
    }
}

/// The FMMU category's bytes; an odd count is padded with 0xFF, which is dropped again here.
fn parse_fmmus(bytes: &[u8]) -> Vec<FmmuUsage> {
    let used = match bytes.last() {
        Some(0xFF) => &bytes[..bytes.len() - 1],
        _ => bytes,
    };
    used.iter().map(|&b| FmmuUsage::from_byte(b)).collect()
}

fn strings_bytes(strings: &[String]) -> Result<Vec<u8>, SiiGenerateError> {
    let max = usize::from(u8::MAX);
    if strings.len() > max {
        return Err(SiiGenerateError::TooMany {
            field: "strings",
            value: strings.len(),
            max,
        });
    }
    let mut bytes = vec![strings.len() as u8];
    for string in strings {
        if string.len() > max {
            return Err(SiiGenerateError::TooMany {
                field: "string bytes",
                value: string.len(),
                max,
            });
        }
        bytes.push(string.len() as u8);
        bytes.extend_from_slice(string.as_bytes());
    }
    Ok(bytes)
}

fn general_bytes(general: &General) -> Vec<u8> {
    let mut b = vec![0u8; GENERAL_LEN_BYTES];
    b[..4].copy_from_slice(&[
        general.group_index,
        general.image_index,
        general.order_index,
        general.name_index,
    ]);
    b[5..12].copy_from_slice(&[
        general.coe_details.0,
        general.foe_details,
        general.eoe_details,
        general.soe_channels,
        general.ds402_channels,
        general.sysman_class,
        general.flags,
    ]);
    b[12..14].copy_from_slice(&general.current_on_ebus_ma.to_le_bytes());
    // Byte 0x0E repeats the group index for compatibility (ETG.2010 Table 5).
    b[0x0E] = general.group_index;
    b[0x10..0x12].copy_from_slice(&general.physical_ports.to_le_bytes());
    b[0x12..0x14].copy_from_slice(&general.physical_memory_address.to_le_bytes());
    b
}

fn sync_manager_bytes(sync_managers: &[SyncManagerEntry]) -> Vec<u8> {
    sync_managers
        .iter()
        .flat_map(|sm| {
            let [start_lo, start_hi] = sm.start_address.to_le_bytes();
            let [len_lo, len_hi] = sm.length.to_le_bytes();
            [
                start_lo,
                start_hi,
                len_lo,
                len_hi,
                sm.control,
                0,
                sm.enable,
                sm.sm_type.to_byte(),
            ]
        })
        .collect()
}

fn pdo_bytes(pdos: &[Pdo]) -> Result<Vec<u8>, SiiGenerateError> {
    let mut bytes = Vec::new();
    for pdo in pdos {
        let max = usize::from(u8::MAX);
        if pdo.entries.len() > max {
            return Err(SiiGenerateError::TooMany {
                field: "PDO entries",
                value: pdo.entries.len(),
                max,
            });
        }
        bytes.extend_from_slice(&pdo.index.to_le_bytes());
        bytes.extend_from_slice(&[
            pdo.entries.len() as u8,
            pdo.sync_manager,
            pdo.dc_sync,
            pdo.name_index,
        ]);
        bytes.extend_from_slice(&pdo.flags.to_le_bytes());
        for entry in &pdo.entries {
            bytes.extend_from_slice(&entry.index.to_le_bytes());
            bytes.extend_from_slice(&[
                entry.subindex,
                entry.name_index,
                entry.data_type,
                entry.bit_length,
            ]);
            bytes.extend_from_slice(&entry.flags.to_le_bytes());
        }
    }
    Ok(bytes)
}

/// CoE data type codes of the entries flexaxis's devices map (ETG.1000.6 Table 63).
pub mod data_type_code {
    pub const INTEGER8: u8 = 0x02;
    pub const INTEGER16: u8 = 0x03;
    pub const INTEGER32: u8 = 0x04;
    pub const UNSIGNED16: u8 = 0x06;
}

/// flexaxis's vendor ID. Not registered with the ETG: the IDs the ETG hands out are small
/// sequential numbers (Beckhoff 0x2, Kollmorgen 0x6A, HBM 0x11D), and this one, spelling
/// "FLEXAXIS" as far as hex allows, lies far above them, so no master mistakes an emulated
/// device for a real vendor's.
pub const FLEXAXIS_VENDOR_ID: u32 = 0x0F1E_A815;
/// The servo drive's product code: CiA 402.
pub const FLEXAXIS_SERVO_PRODUCT_CODE: u32 = 0x0000_0402;
/// The analog input terminal's product code: two channels, like an EL3102.
pub const FLEXAXIS_ANALOG_PRODUCT_CODE: u32 = 0x0000_3102;

/// Where both flexaxis devices put their mailboxes and process data, and how large.
pub const MAILBOX_OUT_START: u16 = 0x1000;
pub const MAILBOX_IN_START: u16 = 0x1080;
pub const MAILBOX_SIZE: u16 = 128;
pub const PROCESS_DATA_OUT_START: u16 = 0x1100;
pub const PROCESS_DATA_IN_START: u16 = 0x1180;

#[derive(Default)]
struct StringTable(Vec<String>);

impl StringTable {
    fn add(&mut self, text: &str) -> u8 {
        self.0.push(text.to_owned());
        self.0.len() as u8
    }
}

struct EntrySpec {
    index: u16,
    subindex: u8,
    name: &'static str,
    data_type: u8,
    bit_length: u8,
}

const PADDING_BYTE: EntrySpec = EntrySpec {
    index: 0,
    subindex: 0,
    name: "",
    data_type: 0,
    bit_length: 8,
};

fn pdo(
    strings: &mut StringTable,
    index: u16,
    sync_manager: u8,
    name: &str,
    entries: &[EntrySpec],
) -> Pdo {
    Pdo {
        index,
        sync_manager,
        dc_sync: 0,
        name_index: strings.add(name),
        flags: 0,
        entries: entries
            .iter()
            .map(|e| PdoEntry {
                index: e.index,
                subindex: e.subindex,
                name_index: if e.name.is_empty() {
                    0
                } else {
                    strings.add(e.name)
                },
                data_type: e.data_type,
                bit_length: e.bit_length,
                flags: 0,
            })
            .collect(),
    }
}

fn mailbox_device_identity(product_code: u32) -> Identity {
    let mailbox = MailboxArea {
        receive_offset: MAILBOX_OUT_START,
        receive_size: MAILBOX_SIZE,
        send_offset: MAILBOX_IN_START,
        send_size: MAILBOX_SIZE,
    };
    Identity {
        // SPI process data interface, as a microcontroller behind the ESC would use.
        pdi_control: 0x0005,
        vendor_id: FLEXAXIS_VENDOR_ID,
        product_code,
        revision: 0x0001_0000,
        bootstrap_mailbox: mailbox,
        standard_mailbox: mailbox,
        mailbox_protocols: MailboxProtocols::COE,
        // 2 KiB, like the reference devices.
        eeprom_size: 0x000F,
        version: 1,
        ..Identity::default()
    }
}

fn sync_managers(out_length: u16, in_length: u16) -> Vec<SyncManagerEntry> {
    let enabled_if = |length: u16| u8::from(length > 0);
    vec![
        SyncManagerEntry {
            start_address: MAILBOX_OUT_START,
            length: MAILBOX_SIZE,
            control: 0x26,
            enable: 1,
            sm_type: SyncManagerType::MailboxOut,
        },
        SyncManagerEntry {
            start_address: MAILBOX_IN_START,
            length: MAILBOX_SIZE,
            control: 0x22,
            enable: 1,
            sm_type: SyncManagerType::MailboxIn,
        },
        SyncManagerEntry {
            start_address: PROCESS_DATA_OUT_START,
            length: out_length,
            control: 0x64,
            enable: enabled_if(out_length),
            sm_type: SyncManagerType::ProcessDataOut,
        },
        SyncManagerEntry {
            start_address: PROCESS_DATA_IN_START,
            length: in_length,
            control: 0x20,
            enable: enabled_if(in_length),
            sm_type: SyncManagerType::ProcessDataIn,
        },
    ]
}

fn pdo_bytes_of(pdos: &[Pdo]) -> u16 {
    pdos.iter().map(Pdo::bit_length).sum::<u32>().div_ceil(8) as u16
}

impl DeviceDescription {
    /// flexaxis's servo drive: CiA 402 over CoE, cyclic synchronous torque process data
    /// (RxPDO 0x1600 on SM2, TxPDO 0x1A00 on SM3), each padded so 16- and 32-bit objects lie on
    /// word boundaries.
    pub fn flexaxis_servo_drive() -> Self {
        use data_type_code::*;
        let mut strings = StringTable::default();
        let order_index = strings.add("FA-S402");
        let group_index = strings.add("Drives");
        let name_index = strings.add("flexaxis servo drive CST/CSP (CoE)");
        let rx_pdo = pdo(
            &mut strings,
            0x1600,
            2,
            "Outputs",
            &[
                EntrySpec {
                    index: 0x6040,
                    subindex: 0,
                    name: "Controlword",
                    data_type: UNSIGNED16,
                    bit_length: 16,
                },
                EntrySpec {
                    index: 0x6060,
                    subindex: 0,
                    name: "Modes of operation",
                    data_type: INTEGER8,
                    bit_length: 8,
                },
                PADDING_BYTE,
                EntrySpec {
                    index: 0x6071,
                    subindex: 0,
                    name: "Target torque",
                    data_type: INTEGER16,
                    bit_length: 16,
                },
            ],
        );
        let tx_pdo = pdo(
            &mut strings,
            0x1A00,
            3,
            "Inputs",
            &[
                EntrySpec {
                    index: 0x6041,
                    subindex: 0,
                    name: "Statusword",
                    data_type: UNSIGNED16,
                    bit_length: 16,
                },
                EntrySpec {
                    index: 0x6061,
                    subindex: 0,
                    name: "Modes of operation display",
                    data_type: INTEGER8,
                    bit_length: 8,
                },
                PADDING_BYTE,
                EntrySpec {
                    index: 0x6064,
                    subindex: 0,
                    name: "Position actual value",
                    data_type: INTEGER32,
                    bit_length: 32,
                },
                EntrySpec {
                    index: 0x606C,
                    subindex: 0,
                    name: "Velocity actual value",
                    data_type: INTEGER32,
                    bit_length: 32,
                },
                EntrySpec {
                    index: 0x6077,
                    subindex: 0,
                    name: "Torque actual value",
                    data_type: INTEGER16,
                    bit_length: 16,
                },
                EntrySpec {
                    index: 0x603F,
                    subindex: 0,
                    name: "Error code",
                    data_type: UNSIGNED16,
                    bit_length: 16,
                },
            ],
        );
        let (rx_pdos, tx_pdos) = (vec![rx_pdo], vec![tx_pdo]);
        Self {
            identity: mailbox_device_identity(FLEXAXIS_SERVO_PRODUCT_CODE),
            general: Some(General {
                group_index,
                order_index,
                name_index,
                coe_details: CoeDetails::SDO
                    | CoeDetails::PDO_ASSIGN
                    | CoeDetails::PDO_CONFIG
                    | CoeDetails::COMPLETE_ACCESS,
                ds402_channels: 1,
                physical_ports: 0x0011,
                ..General::default()
            }),
            fmmus: vec![
                FmmuUsage::Outputs,
                FmmuUsage::Inputs,
                FmmuUsage::SyncManagerStatus,
            ],
            sync_managers: sync_managers(pdo_bytes_of(&rx_pdos), pdo_bytes_of(&tx_pdos)),
            strings: strings.0,
            rx_pdos,
            tx_pdos,
            ..Self::default()
        }
    }

    /// flexaxis's analog input terminal: two 16-bit channels (accelerometer on 0x6000, laser
    /// distance on 0x6010), each a status word and a value in its own TxPDO (0x1A00, 0x1A01)
    /// on SM3, as an EL3102 has them; no outputs.
    pub fn flexaxis_analog_terminal() -> Self {
        use data_type_code::*;
        let mut strings = StringTable::default();
        let order_index = strings.add("FA-AI2");
        let group_index = strings.add("AnaIn");
        let name_index = strings.add("flexaxis 2-channel analog input (accelerometer, laser)");
        let tx_pdos = vec![
            pdo(
                &mut strings,
                0x1A00,
                3,
                "AI Accelerometer",
                &[
                    EntrySpec {
                        index: 0x6000,
                        subindex: 1,
                        name: "Status",
                        data_type: UNSIGNED16,
                        bit_length: 16,
                    },
                    EntrySpec {
                        index: 0x6000,
                        subindex: 2,
                        name: "Value",
                        data_type: INTEGER16,
                        bit_length: 16,
                    },
                ],
            ),
            pdo(
                &mut strings,
                0x1A01,
                3,
                "AI Laser",
                &[
                    EntrySpec {
                        index: 0x6010,
                        subindex: 1,
                        name: "Status",
                        data_type: UNSIGNED16,
                        bit_length: 16,
                    },
                    EntrySpec {
                        index: 0x6010,
                        subindex: 2,
                        name: "Value",
                        data_type: INTEGER16,
                        bit_length: 16,
                    },
                ],
            ),
        ];
        Self {
            identity: mailbox_device_identity(FLEXAXIS_ANALOG_PRODUCT_CODE),
            general: Some(General {
                group_index,
                order_index,
                name_index,
                coe_details: CoeDetails::SDO | CoeDetails::PDO_ASSIGN | CoeDetails::COMPLETE_ACCESS,
                physical_ports: 0x0011,
                ..General::default()
            }),
            fmmus: vec![FmmuUsage::Inputs, FmmuUsage::SyncManagerStatus],
            sync_managers: sync_managers(0, pdo_bytes_of(&tx_pdos)),
            strings: strings.0,
            tx_pdos,
            ..Self::default()
        }
    }
}
