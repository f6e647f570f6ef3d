//! The SII EEPROM image (ETG.1000.6 / ETG.2010): words, the identity area, and the categories.

/// An SII EEPROM image: 16-bit words, little endian on the wire, word 0 first. Words past
/// the end read as 0xFFFF, as an erased EEPROM does.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SiiImage {
    words: Vec<u16>,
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

    /// The word at word address `address`.
    pub fn word(&self, address: u16) -> u16 {
        self.words.get(address as usize).copied().unwrap_or(0xFFFF)
    }

    pub fn words(&self) -> &[u16] {
        &self.words
    }

    /// The configured station alias (word 4), which the ESC loads into register 0x0012.
    pub fn station_alias(&self) -> u16 {
        self.word(4)
    }
}
