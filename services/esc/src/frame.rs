//! The EtherCAT frame on the wire (ETG.1000.4 5.3/5.4): Ethernet II with EtherType 0x88A4,
//! the 2-byte EtherCAT header, and the datagrams (DLPDUs) behind it.
//!
//! Owns the validation of untrusted bytes (a typed [`FrameError`] for anything malformed, never
//! a panic), an in-place view of each datagram for the chain to process, and an owned form
//! ([`Datagram`], [`encode_frame`], [`decode_frame`]) for tests and tools. It must not know what
//! a SubDevice does with a datagram.

use thiserror::Error;

pub const ETHERTYPE_ETHERCAT: u16 = 0x88A4;
pub const ETHERNET_HEADER_LEN: usize = 14;
pub const ETHERCAT_HEADER_LEN: usize = 2;
/// Command, index, address, length/flags and IRQ.
pub const DATAGRAM_HEADER_LEN: usize = 10;
pub const WKC_LEN: usize = 2;
/// The largest datagram data length the 11-bit length field can carry.
pub const MAX_DATAGRAM_DATA_LEN: usize = 0x07FF;
/// The smallest Ethernet frame without its FCS; shorter frames are padded on the wire.
pub const MIN_ETHERNET_FRAME_LEN: usize = 60;
/// EtherCAT header type 1: the frame carries DLPDUs (datagrams).
pub const ETHERCAT_TYPE_DLPDU: u8 = 1;

const LENGTH_MASK: u16 = 0x07FF;
const CIRCULATING_BIT: u16 = 1 << 14;
const MORE_BIT: u16 = 1 << 15;

/// Why a frame was refused. Offsets are byte offsets into the whole Ethernet frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum FrameError {
    #[error("frame of {len} bytes is shorter than the {min} bytes of Ethernet and EtherCAT headers plus one datagram")]
    TooShort { len: usize, min: usize },
    #[error("EtherType {found:#06x} is not EtherCAT ({expected:#06x})")]
    NotEthercat { found: u16, expected: u16 },
    #[error("EtherCAT header type {found} is not {expected} (DLPDU)")]
    UnsupportedType { found: u8, expected: u8 },
    #[error("EtherCAT header length {declared} exceeds the {available} bytes after the header")]
    HeaderLengthTooLong { declared: usize, available: usize },
    #[error("EtherCAT header length {declared} is shorter than one datagram ({min} bytes)")]
    HeaderLengthTooShort { declared: usize, min: usize },
    #[error("datagram at offset {offset}: length {data_len} plus header and WKC exceeds the {available} bytes left in the EtherCAT payload")]
    DatagramOverrun {
        offset: usize,
        data_len: usize,
        available: usize,
    },
    #[error("datagram at offset {offset} has unknown command {command}")]
    UnknownCommand { offset: usize, command: u8 },
    #[error("the last datagram at offset {offset} has its 'more datagrams' flag set")]
    MoreFlagOnLast { offset: usize },
}

/// The datagram commands of ETG.1000.4 Table 9.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Command {
    Nop = 0,
    Aprd = 1,
    Apwr = 2,
    Aprw = 3,
    Fprd = 4,
    Fpwr = 5,
    Fprw = 6,
    Brd = 7,
    Bwr = 8,
    Brw = 9,
    Lrd = 10,
    Lwr = 11,
    Lrw = 12,
    Armw = 13,
    Frmw = 14,
}

impl Command {
    pub fn from_u8(code: u8) -> Option<Self> {
        use Command::*;
        Some(match code {
            0 => Nop,
            1 => Aprd,
            2 => Apwr,
            3 => Aprw,
            4 => Fprd,
            5 => Fpwr,
            6 => Fprw,
            7 => Brd,
            8 => Bwr,
            9 => Brw,
            10 => Lrd,
            11 => Lwr,
            12 => Lrw,
            13 => Armw,
            14 => Frmw,
            _ => return None,
        })
    }

    /// Logical commands carry a 32-bit logical address instead of ADP/ADO.
    pub fn is_logical(self) -> bool {
        matches!(self, Command::Lrd | Command::Lwr | Command::Lrw)
    }
}

/// Where a datagram's 10-byte header, data and working counter sit in a validated frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DatagramSpan {
    pub offset: usize,
    pub data_len: usize,
}

impl DatagramSpan {
    pub fn data_range(&self) -> core::ops::Range<usize> {
        let start = self.offset + DATAGRAM_HEADER_LEN;
        start..start + self.data_len
    }

    pub fn end(&self) -> usize {
        self.offset + DATAGRAM_HEADER_LEN + self.data_len + WKC_LEN
    }
}

/// Checks a whole frame and returns the number of datagrams in it. Everything the chain later
/// indexes is inside the bounds this proves.
pub fn validate(frame: &[u8]) -> Result<usize, FrameError> {
    let min = ETHERNET_HEADER_LEN + ETHERCAT_HEADER_LEN + DATAGRAM_HEADER_LEN + WKC_LEN;
    if frame.len() < min {
        return Err(FrameError::TooShort {
            len: frame.len(),
            min,
        });
    }
    let ethertype = u16::from_be_bytes([frame[12], frame[13]]);
    if ethertype != ETHERTYPE_ETHERCAT {
        return Err(FrameError::NotEthercat {
            found: ethertype,
            expected: ETHERTYPE_ETHERCAT,
        });
    }
    let header = u16::from_le_bytes([frame[14], frame[15]]);
    let frame_type = (header >> 12) as u8;
    if frame_type != ETHERCAT_TYPE_DLPDU {
        return Err(FrameError::UnsupportedType {
            found: frame_type,
            expected: ETHERCAT_TYPE_DLPDU,
        });
    }
    let declared = (header & LENGTH_MASK) as usize;
    let payload_start = ETHERNET_HEADER_LEN + ETHERCAT_HEADER_LEN;
    let available = frame.len() - payload_start;
    if declared > available {
        return Err(FrameError::HeaderLengthTooLong {
            declared,
            available,
        });
    }
    if declared < DATAGRAM_HEADER_LEN + WKC_LEN {
        return Err(FrameError::HeaderLengthTooShort {
            declared,
            min: DATAGRAM_HEADER_LEN + WKC_LEN,
        });
    }
    let payload_end = payload_start + declared;
    let mut offset = payload_start;
    let mut count = 0;
    loop {
        if payload_end - offset < DATAGRAM_HEADER_LEN + WKC_LEN {
            return Err(FrameError::DatagramOverrun {
                offset,
                data_len: 0,
                available: payload_end - offset,
            });
        }
        let command = frame[offset];
        if Command::from_u8(command).is_none() {
            return Err(FrameError::UnknownCommand { offset, command });
        }
        let length_field = u16::from_le_bytes([frame[offset + 6], frame[offset + 7]]);
        let data_len = (length_field & LENGTH_MASK) as usize;
        let span = DatagramSpan { offset, data_len };
        if span.end() > payload_end {
            return Err(FrameError::DatagramOverrun {
                offset,
                data_len,
                available: payload_end - offset,
            });
        }
        count += 1;
        let more = length_field & MORE_BIT != 0;
        offset = span.end();
        if !more {
            break;
        }
        if offset == payload_end {
            return Err(FrameError::MoreFlagOnLast {
                offset: span.offset,
            });
        }
    }
    Ok(count)
}

/// The first datagram's offset in a frame.
pub const FIRST_DATAGRAM_OFFSET: usize = ETHERNET_HEADER_LEN + ETHERCAT_HEADER_LEN;

/// The span of the datagram at `offset` of a frame [`validate`] accepted, and the offset of
/// the next datagram if its "more" flag says there is one.
pub fn span_at(frame: &[u8], offset: usize) -> (DatagramSpan, Option<usize>) {
    let length_field = u16::from_le_bytes([frame[offset + 6], frame[offset + 7]]);
    let span = DatagramSpan {
        offset,
        data_len: (length_field & LENGTH_MASK) as usize,
    };
    let next = (length_field & MORE_BIT != 0).then_some(span.end());
    (span, next)
}

/// The spans of a frame [`validate`] accepted, in order, without allocating.
pub fn spans(frame: &[u8]) -> impl Iterator<Item = DatagramSpan> + '_ {
    let mut offset = Some(FIRST_DATAGRAM_OFFSET);
    core::iter::from_fn(move || {
        let (span, next) = span_at(frame, offset?);
        offset = next;
        Some(span)
    })
}

/// A mutable view of one datagram inside a validated frame.
pub struct DatagramMut<'a> {
    header: &'a mut [u8],
    pub data: &'a mut [u8],
    wkc: &'a mut [u8],
}

impl<'a> DatagramMut<'a> {
    /// The datagram at `span` of a frame [`validate`] accepted.
    pub fn at(frame: &'a mut [u8], span: DatagramSpan) -> Self {
        let region = &mut frame[span.offset..span.end()];
        let (header, rest) = region.split_at_mut(DATAGRAM_HEADER_LEN);
        let (data, wkc) = rest.split_at_mut(span.data_len);
        Self { header, data, wkc }
    }

    pub fn command(&self) -> Command {
        Command::from_u8(self.header[0]).unwrap_or(Command::Nop)
    }

    pub fn index(&self) -> u8 {
        self.header[1]
    }

    /// ADP: the auto-increment position or the configured address.
    pub fn adp(&self) -> u16 {
        u16::from_le_bytes([self.header[2], self.header[3]])
    }

    pub fn set_adp(&mut self, adp: u16) {
        self.header[2..4].copy_from_slice(&adp.to_le_bytes());
    }

    /// ADO: the register or memory address inside the SubDevice.
    pub fn ado(&self) -> u16 {
        u16::from_le_bytes([self.header[4], self.header[5]])
    }

    pub fn logical_address(&self) -> u32 {
        u32::from_le_bytes([
            self.header[2],
            self.header[3],
            self.header[4],
            self.header[5],
        ])
    }

    pub fn irq(&self) -> u16 {
        u16::from_le_bytes([self.header[8], self.header[9]])
    }

    pub fn set_irq(&mut self, irq: u16) {
        self.header[8..10].copy_from_slice(&irq.to_le_bytes());
    }

    pub fn wkc(&self) -> u16 {
        u16::from_le_bytes([self.wkc[0], self.wkc[1]])
    }

    pub fn add_wkc(&mut self, increment: u16) {
        let wkc = self.wkc().wrapping_add(increment);
        self.wkc.copy_from_slice(&wkc.to_le_bytes());
    }
}

/// A datagram as an owned value, for building and inspecting frames.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Datagram {
    pub command: Command,
    pub index: u8,
    /// ADP in the low 16 bits and ADO in the high 16 bits, or the logical address.
    pub address: u32,
    pub circulating: bool,
    pub irq: u16,
    pub data: Vec<u8>,
    pub wkc: u16,
}

impl Datagram {
    /// A datagram with physical addressing (ADP, ADO) and a working counter of 0.
    pub fn physical(command: Command, index: u8, adp: u16, ado: u16, data: Vec<u8>) -> Self {
        Self {
            command,
            index,
            address: u32::from(adp) | (u32::from(ado) << 16),
            circulating: false,
            irq: 0,
            data,
            wkc: 0,
        }
    }

    /// A datagram with a logical address and a working counter of 0.
    pub fn logical(command: Command, index: u8, address: u32, data: Vec<u8>) -> Self {
        Self {
            command,
            index,
            address,
            circulating: false,
            irq: 0,
            data,
            wkc: 0,
        }
    }

    pub fn adp(&self) -> u16 {
        self.address as u16
    }

    pub fn ado(&self) -> u16 {
        (self.address >> 16) as u16
    }
}

/// The Ethernet addresses and datagrams of a frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DecodedFrame {
    pub destination: [u8; 6],
    pub source: [u8; 6],
    pub datagrams: Vec<Datagram>,
}

/// Why [`encode_frame`] could not build a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum EncodeError {
    #[error("a frame needs at least one datagram")]
    NoDatagrams,
    #[error(
        "datagram {index_in_frame} carries {len} bytes, more than the {max} the length field holds"
    )]
    DatagramTooLong {
        index_in_frame: usize,
        len: usize,
        max: usize,
    },
    #[error(
        "the datagrams take {len} bytes, more than the {max} the EtherCAT header length holds"
    )]
    PayloadTooLong { len: usize, max: usize },
}

/// Builds an Ethernet II frame carrying `datagrams`, unpadded.
pub fn encode_frame(
    destination: [u8; 6],
    source: [u8; 6],
    datagrams: &[Datagram],
) -> Result<Vec<u8>, EncodeError> {
    if datagrams.is_empty() {
        return Err(EncodeError::NoDatagrams);
    }
    let mut payload_len = 0;
    for (index_in_frame, datagram) in datagrams.iter().enumerate() {
        if datagram.data.len() > MAX_DATAGRAM_DATA_LEN {
            return Err(EncodeError::DatagramTooLong {
                index_in_frame,
                len: datagram.data.len(),
                max: MAX_DATAGRAM_DATA_LEN,
            });
        }
        payload_len += DATAGRAM_HEADER_LEN + datagram.data.len() + WKC_LEN;
    }
    if payload_len > LENGTH_MASK as usize {
        return Err(EncodeError::PayloadTooLong {
            len: payload_len,
            max: LENGTH_MASK as usize,
        });
    }
    let mut frame = Vec::with_capacity(ETHERNET_HEADER_LEN + ETHERCAT_HEADER_LEN + payload_len);
    frame.extend_from_slice(&destination);
    frame.extend_from_slice(&source);
    frame.extend_from_slice(&ETHERTYPE_ETHERCAT.to_be_bytes());
    let header = payload_len as u16 | (u16::from(ETHERCAT_TYPE_DLPDU) << 12);
    frame.extend_from_slice(&header.to_le_bytes());
    for (position, datagram) in datagrams.iter().enumerate() {
        let more = position + 1 < datagrams.len();
        let mut length_field = datagram.data.len() as u16;
        if datagram.circulating {
            length_field |= CIRCULATING_BIT;
        }
        if more {
            length_field |= MORE_BIT;
        }
        frame.push(datagram.command as u8);
        frame.push(datagram.index);
        frame.extend_from_slice(&datagram.address.to_le_bytes());
        frame.extend_from_slice(&length_field.to_le_bytes());
        frame.extend_from_slice(&datagram.irq.to_le_bytes());
        frame.extend_from_slice(&datagram.data);
        frame.extend_from_slice(&datagram.wkc.to_le_bytes());
    }
    Ok(frame)
}

/// Parses a frame into owned datagrams (trailing padding after the EtherCAT payload ignored).
pub fn decode_frame(frame: &[u8]) -> Result<DecodedFrame, FrameError> {
    validate(frame)?;
    let datagrams = spans(frame)
        .map(|span| {
            let header = &frame[span.offset..span.offset + DATAGRAM_HEADER_LEN];
            let length_field = u16::from_le_bytes([header[6], header[7]]);
            let wkc_at = span.data_range().end;
            Datagram {
                command: Command::from_u8(header[0]).unwrap_or(Command::Nop),
                index: header[1],
                address: u32::from_le_bytes([header[2], header[3], header[4], header[5]]),
                circulating: length_field & CIRCULATING_BIT != 0,
                irq: u16::from_le_bytes([header[8], header[9]]),
                data: frame[span.data_range()].to_vec(),
                wkc: u16::from_le_bytes([frame[wkc_at], frame[wkc_at + 1]]),
            }
        })
        .collect();
    let mut destination = [0; 6];
    let mut source = [0; 6];
    destination.copy_from_slice(&frame[0..6]);
    source.copy_from_slice(&frame[6..12]);
    Ok(DecodedFrame {
        destination,
        source,
        datagrams,
    })
}

/// Pads a frame with zeros to the Ethernet minimum, as the wire does for short frames.
pub fn pad_to_minimum(frame: &mut Vec<u8>) {
    if frame.len() < MIN_ETHERNET_FRAME_LEN {
        frame.resize(MIN_ETHERNET_FRAME_LEN, 0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const DST: [u8; 6] = [0xFF; 6];
    const SRC: [u8; 6] = [0x10; 6];

    #[test]
    fn a_captured_brd_frame_decodes() {
        let frame = [
            0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x88, 0xa4,
            0x0d, 0x10, 0x07, 0x00, 0x00, 0x00, 0x00, 0x00, 0x01, 0x00, 0x00, 0x00, 0x00, 0x00,
            0x00,
        ];
        let decoded = decode_frame(&frame).unwrap();
        assert_eq!(decoded.datagrams.len(), 1);
        let datagram = &decoded.datagrams[0];
        assert_eq!(datagram.command, Command::Brd);
        assert_eq!((datagram.adp(), datagram.ado()), (0, 0));
        assert_eq!(datagram.data, vec![0]);
        assert_eq!(datagram.wkc, 0);
    }

    #[test]
    fn malformed_frames_are_refused_with_their_reason() {
        let good = encode_frame(
            DST,
            SRC,
            &[Datagram::physical(
                Command::Fprd,
                1,
                0x1000,
                0x130,
                vec![0; 2],
            )],
        )
        .unwrap();
        assert!(matches!(
            validate(&good[..20]),
            Err(FrameError::TooShort { len: 20, .. })
        ));
        let mut wrong_type = good.clone();
        wrong_type[12] = 0x08;
        wrong_type[13] = 0x00;
        assert_eq!(
            validate(&wrong_type),
            Err(FrameError::NotEthercat {
                found: 0x0800,
                expected: ETHERTYPE_ETHERCAT
            })
        );
        let mut long_header = good.clone();
        long_header[14] = 0xFF;
        assert!(matches!(
            validate(&long_header),
            Err(FrameError::HeaderLengthTooLong { .. })
        ));
        let mut bad_command = good.clone();
        bad_command[16] = 15;
        assert_eq!(
            validate(&bad_command),
            Err(FrameError::UnknownCommand {
                offset: 16,
                command: 15
            })
        );
        let mut long_datagram = good.clone();
        long_datagram[22] = 3;
        assert!(matches!(
            validate(&long_datagram),
            Err(FrameError::DatagramOverrun { offset: 16, .. })
        ));
        let mut more_on_last = good.clone();
        more_on_last[23] |= 0x80;
        assert_eq!(
            validate(&more_on_last),
            Err(FrameError::MoreFlagOnLast { offset: 16 })
        );
        let mut mailbox_type = good;
        mailbox_type[15] = 0x50;
        assert!(matches!(
            validate(&mailbox_type),
            Err(FrameError::UnsupportedType { found: 5, .. })
        ));
    }

    fn arbitrary_datagram() -> impl Strategy<Value = Datagram> {
        (
            0u8..=14,
            any::<u8>(),
            any::<u32>(),
            any::<bool>(),
            any::<u16>(),
            proptest::collection::vec(any::<u8>(), 0..64),
            any::<u16>(),
        )
            .prop_map(
                |(command, index, address, circulating, irq, data, wkc)| Datagram {
                    command: Command::from_u8(command).unwrap(),
                    index,
                    address,
                    circulating,
                    irq,
                    data,
                    wkc,
                },
            )
    }

    proptest! {
        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..200)) {
            let _ = validate(&bytes);
            let _ = decode_frame(&bytes);
        }

        #[test]
        fn arbitrary_payload_behind_a_valid_header_never_panics(
            payload in proptest::collection::vec(any::<u8>(), 0..120),
            length in 0u16..0x800,
        ) {
            let mut frame = Vec::from(DST);
            frame.extend_from_slice(&SRC);
            frame.extend_from_slice(&ETHERTYPE_ETHERCAT.to_be_bytes());
            frame.extend_from_slice(&(length | 0x1000).to_le_bytes());
            frame.extend_from_slice(&payload);
            if let Ok(count) = validate(&frame) {
                prop_assert_eq!(spans(&frame).count(), count);
                prop_assert!(spans(&frame).all(|span| span.end() <= frame.len()));
            }
        }

        #[test]
        fn encode_then_decode_is_identity(
            datagrams in proptest::collection::vec(arbitrary_datagram(), 1..6),
            pad in any::<bool>(),
        ) {
            let mut frame = encode_frame(DST, SRC, &datagrams).unwrap();
            if pad {
                pad_to_minimum(&mut frame);
            }
            let decoded = decode_frame(&frame).unwrap();
            prop_assert_eq!(decoded.destination, DST);
            prop_assert_eq!(decoded.source, SRC);
            prop_assert_eq!(decoded.datagrams, datagrams);
        }
    }
}
