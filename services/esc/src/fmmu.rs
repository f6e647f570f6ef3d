//! Fieldbus memory management units (ETG.1000.4 6.6, registers 0x0600 + 16 n): the mapping of
//! a bit range of the 4 GiB logical address space onto the SubDevice's physical memory.
//!
//! Owns decoding an FMMU's 16 bytes and intersecting it with a logical datagram. It must not
//! access memory: the SubDevice moves the bytes through its own access rules.

/// One FMMU entry as the master configured it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Fmmu {
    pub logical_start: u32,
    pub length: u16,
    pub logical_start_bit: u8,
    pub logical_end_bit: u8,
    pub physical_start: u16,
    pub physical_start_bit: u8,
    pub read: bool,
    pub write: bool,
    pub enabled: bool,
}

/// A contiguous run of bits that a logical datagram and an FMMU share.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Overlap {
    /// Bit offset into the datagram's data.
    pub frame_bit: usize,
    /// Bit address in physical memory (byte address * 8 + bit).
    pub physical_bit: u32,
    pub bits: usize,
}

impl Overlap {
    /// The run is whole bytes on both sides.
    pub fn is_byte_aligned(&self) -> bool {
        self.frame_bit.is_multiple_of(8)
            && self.physical_bit.is_multiple_of(8)
            && self.bits.is_multiple_of(8)
    }
}

impl Fmmu {
    pub fn from_registers(bytes: &[u8; 16]) -> Self {
        Self {
            logical_start: u32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]),
            length: u16::from_le_bytes([bytes[4], bytes[5]]),
            logical_start_bit: bytes[6] & 0x07,
            logical_end_bit: bytes[7] & 0x07,
            physical_start: u16::from_le_bytes([bytes[8], bytes[9]]),
            physical_start_bit: bytes[10] & 0x07,
            read: bytes[11] & 0x01 != 0,
            write: bytes[11] & 0x02 != 0,
            enabled: bytes[12] & 0x01 != 0,
        }
    }

    /// The bits this FMMU maps of a datagram at logical `address` with `len` data bytes.
    pub fn overlap(&self, address: u32, len: usize) -> Option<Overlap> {
        if !self.enabled || self.length == 0 || len == 0 {
            return None;
        }
        let first = u64::from(self.logical_start) * 8 + u64::from(self.logical_start_bit);
        let last = (u64::from(self.logical_start) + u64::from(self.length) - 1) * 8
            + u64::from(self.logical_end_bit);
        if last < first {
            return None;
        }
        let frame_first = u64::from(address) * 8;
        let frame_last = frame_first + len as u64 * 8 - 1;
        let start = first.max(frame_first);
        let end = last.min(frame_last);
        if start > end {
            return None;
        }
        let physical_bit = u64::from(self.physical_start) * 8
            + u64::from(self.physical_start_bit)
            + (start - first);
        Some(Overlap {
            frame_bit: (start - frame_first) as usize,
            physical_bit: physical_bit.min(u64::from(u32::MAX)) as u32,
            bits: (end - start + 1) as usize,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn el2889_fmmu0() -> Fmmu {
        // FPWR 0x0600 in replay-ek1100-el2828-el2889: logical 1, 1 byte, bits 0-7, 0x0F00, write.
        Fmmu::from_registers(&[
            0x01, 0, 0, 0, 0x01, 0x00, 0x00, 0x07, 0x00, 0x0F, 0x00, 0x02, 0x01, 0, 0, 0,
        ])
    }

    #[test]
    fn decodes_the_captured_entry() {
        let fmmu = el2889_fmmu0();
        assert_eq!(fmmu.logical_start, 1);
        assert_eq!(fmmu.length, 1);
        assert_eq!((fmmu.logical_start_bit, fmmu.logical_end_bit), (0, 7));
        assert_eq!(fmmu.physical_start, 0x0F00);
        assert!(fmmu.write && !fmmu.read && fmmu.enabled);
    }

    #[test]
    fn byte_mapping_inside_a_longer_datagram() {
        let overlap = el2889_fmmu0().overlap(0, 3).unwrap();
        assert_eq!(
            overlap,
            Overlap {
                frame_bit: 8,
                physical_bit: 0x0F00 * 8,
                bits: 8
            }
        );
        assert!(overlap.is_byte_aligned());
        assert_eq!(el2889_fmmu0().overlap(2, 4), None);
        let disabled = Fmmu {
            enabled: false,
            ..el2889_fmmu0()
        };
        assert_eq!(disabled.overlap(0, 3), None);
    }

    #[test]
    fn bit_mapping_with_offsets() {
        // Logical bits 0x10.3 ..= 0x10.5 onto physical 0x1000.6 ..
        let fmmu = Fmmu {
            logical_start: 0x10,
            length: 1,
            logical_start_bit: 3,
            logical_end_bit: 5,
            physical_start: 0x1000,
            physical_start_bit: 6,
            read: true,
            write: false,
            enabled: true,
        };
        let overlap = fmmu.overlap(0x0F, 2).unwrap();
        assert_eq!(overlap.frame_bit, 8 + 3);
        assert_eq!(overlap.physical_bit, 0x1000 * 8 + 6);
        assert_eq!(overlap.bits, 3);
        assert!(!overlap.is_byte_aligned());
    }

    proptest! {
        #[test]
        fn the_overlap_stays_inside_both_ranges(
            logical_start in 0u32..64, length in 0u16..8, start_bit in 0u8..8, end_bit in 0u8..8,
            address in 0u32..64, len in 0usize..16,
        ) {
            let fmmu = Fmmu { logical_start, length, logical_start_bit: start_bit, logical_end_bit: end_bit,
                physical_start: 0x1000, physical_start_bit: 0, read: true, write: true, enabled: true };
            if let Some(overlap) = fmmu.overlap(address, len) {
                prop_assert!(overlap.bits > 0);
                prop_assert!(overlap.frame_bit + overlap.bits <= len * 8);
                let first = u64::from(logical_start) * 8 + u64::from(start_bit);
                let logical = u64::from(address) * 8 + overlap.frame_bit as u64;
                prop_assert!(logical >= first);
                prop_assert_eq!(u64::from(overlap.physical_bit), 0x1000 * 8 + (logical - first));
            }
        }
    }
}
