//! The SDO server at the byte level: each transfer type, each abort code from the situation
//! that causes it, mailbox errors and counters, and the flexaxis dictionaries against their
//! SII descriptions. Requests are built as ethercrab 0.7 builds them
//! (`mailbox/coe/services.rs`): a 6-byte mailbox header, the CoE header, the SDO command byte,
//! index, subindex and 4 data bytes, in a mailbox padded to the sync manager's length.

use flexaxis_esc::coe::*;
use flexaxis_esc::mailbox::MailboxHandler;
use flexaxis_esc::sii::{DeviceDescription, MAILBOX_SIZE};
use proptest::prelude::*;
use std::collections::BTreeMap;

const SDO_REQUEST: u8 = 0x20;

fn mailbox(counter: u8, mailbox_type: u8, body: &[u8]) -> Vec<u8> {
    let mut bytes = (body.len() as u16).to_le_bytes().to_vec();
    bytes.extend_from_slice(&[0, 0, 0, mailbox_type | counter << 4]);
    bytes.extend_from_slice(body);
    bytes
}

fn sdo(command: u8, index: u16, subindex: u8, data: [u8; 4], extra: &[u8]) -> Vec<u8> {
    let mut body = vec![0x00, SDO_REQUEST, command];
    body.extend_from_slice(&index.to_le_bytes());
    body.push(subindex);
    body.extend_from_slice(&data);
    body.extend_from_slice(extra);
    body
}

fn segment(command: u8, data: &[u8]) -> Vec<u8> {
    let mut body = vec![0x00, SDO_REQUEST, command];
    body.extend_from_slice(data);
    body.resize(body.len().max(10), 0);
    body
}

#[derive(Debug, PartialEq, Eq)]
enum Reply {
    Expedited {
        index: u16,
        subindex: u8,
        data: Vec<u8>,
    },
    Normal {
        index: u16,
        subindex: u8,
        size: u32,
        data: Vec<u8>,
    },
    UploadSegment {
        toggle: bool,
        last: bool,
        data: Vec<u8>,
    },
    Downloaded {
        index: u16,
        subindex: u8,
    },
    DownloadSegment {
        toggle: bool,
    },
    Abort {
        index: u16,
        subindex: u8,
        code: u32,
    },
    MailboxError {
        detail: u16,
    },
}

fn decode(reply: &[u8]) -> Reply {
    let len = usize::from(u16::from_le_bytes([reply[0], reply[1]]));
    assert_eq!(reply.len(), 6 + len, "the header's length is the reply's");
    let body = &reply[6..];
    if reply[5] & 0x0F == 0 {
        assert_eq!(
            (len, &body[..2]),
            (4, &[0x01, 0x00][..]),
            "mailbox error service"
        );
        return Reply::MailboxError {
            detail: u16::from_le_bytes([body[2], body[3]]),
        };
    }
    assert_eq!(reply[5] & 0x0F, 3, "CoE");
    assert!(
        len >= 10,
        "SDO replies are at least 10 bytes, this is {len}"
    );
    let command = body[2];
    let index = u16::from_le_bytes([body[3], body[4]]);
    let subindex = body[5];
    let word = u32::from_le_bytes([body[6], body[7], body[8], body[9]]);
    match (body[1] >> 4, command >> 5) {
        (2, 4) => Reply::Abort {
            index,
            subindex,
            code: word,
        },
        (3, 2) if command & 0x02 != 0 => {
            let n = 4 - usize::from(command >> 2 & 0x03);
            Reply::Expedited {
                index,
                subindex,
                data: body[6..6 + n].to_vec(),
            }
        }
        (3, 2) => Reply::Normal {
            index,
            subindex,
            size: word,
            data: body[10..].to_vec(),
        },
        (3, 3) => Reply::Downloaded { index, subindex },
        (3, 1) => Reply::DownloadSegment {
            toggle: command & 0x10 != 0,
        },
        (3, 0) => {
            let n = if len == 10 {
                7 - usize::from(command >> 1 & 0x07)
            } else {
                len - 3
            };
            Reply::UploadSegment {
                toggle: command & 0x10 != 0,
                last: command & 0x01 != 0,
                data: body[3..3 + n].to_vec(),
            }
        }
        other => panic!("unexpected service/command {other:?}"),
    }
}

/// A master's side of the mailbox: counts 1..=7 as ethercrab does, pads each request to the
/// mailbox's length.
struct Master {
    server: CoeServer,
    counter: u8,
    out_size: usize,
}

impl Master {
    fn new(dictionary: ObjectDictionary) -> Self {
        Self::with_mailboxes(dictionary, MAILBOX_SIZE, MAILBOX_SIZE)
    }

    fn with_mailboxes(dictionary: ObjectDictionary, out_size: u16, in_size: u16) -> Self {
        Self {
            server: CoeServer::new(dictionary, out_size, in_size),
            counter: 0,
            out_size: usize::from(out_size),
        }
    }

    fn raw(&mut self, body: &[u8]) -> Vec<Vec<u8>> {
        self.counter = if self.counter >= 7 {
            1
        } else {
            self.counter + 1
        };
        let mut request = mailbox(self.counter, 3, body);
        request.resize(request.len().max(self.out_size), 0);
        self.server.on_mailbox(&request)
    }

    fn send(&mut self, body: &[u8]) -> Reply {
        let replies = self.raw(body);
        assert_eq!(replies.len(), 1, "one reply per request");
        decode(&replies[0])
    }

    fn upload(&mut self, index: u16, subindex: u8) -> Reply {
        self.send(&sdo(0x40, index, subindex, [0; 4], &[]))
    }

    fn upload_complete(&mut self, index: u16, subindex: u8) -> Reply {
        self.send(&sdo(0x50, index, subindex, [0; 4], &[]))
    }

    fn download_expedited(&mut self, index: u16, subindex: u8, data: &[u8]) -> Reply {
        let mut word = [0u8; 4];
        word[..data.len()].copy_from_slice(data);
        let command = 0x23 | ((4 - data.len()) as u8) << 2;
        self.send(&sdo(command, index, subindex, word, &[]))
    }

    fn download_normal(
        &mut self,
        index: u16,
        subindex: u8,
        complete_access: bool,
        data: &[u8],
    ) -> Reply {
        let command = 0x21 | if complete_access { 0x10 } else { 0 };
        self.send(&sdo(
            command,
            index,
            subindex,
            (data.len() as u32).to_le_bytes(),
            data,
        ))
    }

    /// An upload by whatever transfer the server picks, segments followed to the end.
    fn read(&mut self, index: u16, subindex: u8) -> Result<Vec<u8>, u32> {
        match self.upload(index, subindex) {
            Reply::Expedited { data, .. } => Ok(data),
            Reply::Normal { size, mut data, .. } => {
                let mut toggle = false;
                while data.len() < size as usize {
                    match self.send(&segment(0x60 | if toggle { 0x10 } else { 0 }, &[])) {
                        Reply::UploadSegment {
                            toggle: t,
                            last,
                            data: chunk,
                        } => {
                            assert_eq!(t, toggle);
                            data.extend_from_slice(&chunk);
                            assert_eq!(last, data.len() == size as usize);
                        }
                        other => panic!("{other:?}"),
                    }
                    toggle = !toggle;
                }
                Ok(data)
            }
            Reply::Abort { code, .. } => Err(code),
            other => panic!("{other:?}"),
        }
    }

    /// A download by the transfer ethercrab or SOEM would use: expedited up to 4 bytes,
    /// normal when it fits, segmented otherwise.
    fn write(
        &mut self,
        index: u16,
        subindex: u8,
        data: &[u8],
        mailbox_out_size: usize,
    ) -> Result<(), u32> {
        if (1..=4).contains(&data.len()) {
            return match self.download_expedited(index, subindex, data) {
                Reply::Downloaded { .. } => Ok(()),
                Reply::Abort { code, .. } => Err(code),
                other => panic!("{other:?}"),
            };
        }
        let first = data.len().min(mailbox_out_size - 16);
        let reply = self.send(&sdo(
            0x21,
            index,
            subindex,
            (data.len() as u32).to_le_bytes(),
            &data[..first],
        ));
        match reply {
            Reply::Downloaded { .. } => {}
            Reply::Abort { code, .. } => return Err(code),
            other => panic!("{other:?}"),
        }
        let mut sent = first;
        let mut toggle = false;
        while sent < data.len() {
            let end = data.len().min(sent + mailbox_out_size - 9);
            let last = end == data.len();
            let chunk = &data[sent..end];
            let unused = 7usize.saturating_sub(chunk.len()) as u8;
            let command = if toggle { 0x10 } else { 0 } | unused << 1 | u8::from(last);
            match self.send(&segment(command, chunk)) {
                Reply::DownloadSegment { toggle: t } => assert_eq!(t, toggle),
                Reply::Abort { code, .. } => return Err(code),
                other => panic!("{other:?}"),
            }
            sent = end;
            toggle = !toggle;
        }
        Ok(())
    }
}

fn servo() -> Master {
    Master::new(ObjectDictionary::flexaxis_servo_drive())
}

/// A dictionary with a writable string and a write-only entry, which the flexaxis devices have
/// no use for.
fn test_dictionary() -> ObjectDictionary {
    let mut dictionary = ObjectDictionary::flexaxis_servo_drive();
    dictionary.insert(
        0x2000,
        Object::variable("Label", Entry::writable_string("axis 1", 100)),
    );
    dictionary.insert(
        0x2001,
        Object::variable("Password", Entry::write_only(0u32)),
    );
    dictionary
}

#[test]
fn expedited_uploads_code_their_size_in_the_command_byte_as_the_el3004_does() {
    let mut master = servo();
    let request = mailbox(1, 3, &sdo(0x40, 0x1C13, 0, [0; 4], &[]));
    assert_eq!(
        request,
        [0x0a, 0x00, 0x00, 0x00, 0x00, 0x13, 0x00, 0x20, 0x40, 0x13, 0x1c, 0x00, 0, 0, 0, 0]
    );
    let replies = master.server.on_mailbox(&request);
    // 1 byte: 0x4f, as the EL3004 answers 0x1C13:0 in replay-ek1914-no-complete-access.
    assert_eq!(
        replies,
        [vec![
            0x0a, 0x00, 0x00, 0x00, 0x00, 0x13, 0x00, 0x30, 0x4f, 0x13, 0x1c, 0x00, 0x01, 0, 0, 0
        ]]
    );
    master.counter = 1;
    assert_eq!(
        master.upload(0x1C13, 1),
        Reply::Expedited {
            index: 0x1C13,
            subindex: 1,
            data: vec![0x00, 0x1A]
        }
    );
    let replies = master.raw(&sdo(0x40, 0x1A00, 1, [0; 4], &[]));
    assert_eq!(
        replies[0][8..16],
        [0x43, 0x00, 0x1a, 0x01, 0x10, 0x00, 0x41, 0x60]
    );
}

#[test]
fn expedited_download_is_answered_with_the_request_data_echoed_and_changes_the_value() {
    let mut master = servo();
    let replies = master.raw(&sdo(0x2b, 0x6040, 0, [0x0f, 0x00, 0x00, 0x00], &[]));
    assert_eq!(
        replies,
        [vec![
            0x0a, 0x00, 0x00, 0x00, 0x00, 0x13, 0x00, 0x30, 0x60, 0x40, 0x60, 0x00, 0x0f, 0x00,
            0x00, 0x00
        ]]
    );
    assert_eq!(
        master
            .server
            .dictionary()
            .get::<u16>(cia402::CONTROLWORD, 0),
        Ok(0x000F)
    );
    assert_eq!(
        master.download_expedited(cia402::MODES_OF_OPERATION, 0, &[cia402::MODE_CST as u8]),
        Reply::Downloaded {
            index: 0x6060,
            subindex: 0
        }
    );
    assert_eq!(
        master
            .server
            .dictionary()
            .get::<i8>(cia402::MODES_OF_OPERATION, 0),
        Ok(10)
    );
    assert_eq!(
        master.upload(0x6060, 0),
        Reply::Expedited {
            index: 0x6060,
            subindex: 0,
            data: vec![10]
        }
    );
}

#[test]
fn an_expedited_download_without_size_takes_the_entry_length() {
    let mut master = servo();
    assert_eq!(
        master.send(&sdo(0x22, 0x6071, 0, [0x34, 0x12, 0xAA, 0xAA], &[])),
        Reply::Downloaded {
            index: 0x6071,
            subindex: 0
        }
    );
    assert_eq!(
        master
            .server
            .dictionary()
            .get::<i16>(cia402::TARGET_TORQUE, 0),
        Ok(0x1234)
    );
}

#[test]
fn normal_upload_carries_the_complete_size_and_the_data_in_one_mailbox() {
    let mut master = servo();
    let name = b"flexaxis servo drive CST/CSP (CoE)";
    let replies = master.raw(&sdo(0x40, 0x1008, 0, [0; 4], &[]));
    let reply = &replies[0];
    assert_eq!(reply[..2], ((10 + name.len()) as u16).to_le_bytes());
    assert_eq!(reply[6..12], [0x00, 0x30, 0x41, 0x08, 0x10, 0x00]);
    assert_eq!(reply[12..16], (name.len() as u32).to_le_bytes());
    assert_eq!(&reply[16..], name);
}

#[test]
fn normal_download_that_fits_one_mailbox() {
    let mut master = Master::new(test_dictionary());
    assert_eq!(
        master.download_normal(0x2000, 0, false, b"elbow joint"),
        Reply::Downloaded {
            index: 0x2000,
            subindex: 0
        }
    );
    assert_eq!(master.read(0x2000, 0), Ok(b"elbow joint".to_vec()));
    assert_eq!(
        master.download_normal(0x6040, 0, false, &7u32.to_le_bytes()),
        Reply::Abort {
            index: 0x6040,
            subindex: 0,
            code: 0x0607_0012
        }
    );
}

#[test]
fn segmented_upload_of_the_device_name_starts_in_the_first_reply_and_ends_with_the_last_bit() {
    let mut master = Master::with_mailboxes(ObjectDictionary::flexaxis_servo_drive(), 32, 32);
    let name = b"flexaxis servo drive CST/CSP (CoE)"; // 34 bytes
                                                      // A 32-byte mailbox holds 16 bytes after the upload response's headers ...
    assert_eq!(
        master.upload(0x1008, 0),
        Reply::Normal {
            index: 0x1008,
            subindex: 0,
            size: 34,
            data: name[..16].to_vec()
        }
    );
    // ... and 23 after a segment's: the remaining 18 fit one, the last.
    assert_eq!(
        master.send(&segment(0x60, &[])),
        Reply::UploadSegment {
            toggle: false,
            last: true,
            data: name[16..].to_vec()
        }
    );
    assert_eq!(
        master.send(&segment(0x70, &[])),
        Reply::Abort {
            index: 0,
            subindex: 0,
            code: 0x0504_0001
        },
        "nothing left"
    );
}

#[test]
fn segmented_upload_over_several_segments_reassembles_the_string() {
    let mut master = Master::with_mailboxes(test_dictionary(), 128, 20);
    let text = "a label long enough to need a few segments of eleven bytes each";
    master
        .server
        .dictionary_mut()
        .set_string(0x2000, 0, text)
        .expect("string entry");
    let replies = master.raw(&sdo(0x40, 0x2000, 0, [0; 4], &[]));
    assert_eq!(
        replies[0].len(),
        20,
        "the first reply fills the 20-byte mailbox"
    );
    let mut data = replies[0][16..].to_vec();
    let mut toggle = false;
    let mut segments = 0;
    loop {
        let replies = master.raw(&segment(0x60 | if toggle { 0x10 } else { 0 }, &[]));
        let reply = &replies[0];
        assert!(
            reply.len() <= 20 && reply.len() >= 16,
            "segment of {} bytes",
            reply.len()
        );
        let Reply::UploadSegment {
            toggle: t,
            last,
            data: chunk,
        } = decode(reply)
        else {
            panic!()
        };
        assert_eq!(t, toggle);
        data.extend_from_slice(&chunk);
        segments += 1;
        if last {
            break;
        }
        toggle = !toggle;
    }
    assert_eq!(String::from_utf8(data).expect("UTF-8"), text);
    assert_eq!(segments, (text.len() - 4).div_ceil(11));
    assert_eq!(
        master.upload(0x6041, 0),
        Reply::Expedited {
            index: 0x6041,
            subindex: 0,
            data: vec![0, 0]
        },
        "the transfer is over"
    );
}

#[test]
fn a_short_last_upload_segment_is_padded_to_seven_bytes_with_the_unused_count() {
    let mut master = Master::with_mailboxes(test_dictionary(), 128, 20);
    master
        .server
        .dictionary_mut()
        .set_string(0x2000, 0, "0123456789ABCDEF")
        .expect("string entry");
    assert_eq!(
        master.upload(0x2000, 0),
        Reply::Normal {
            index: 0x2000,
            subindex: 0,
            size: 20 - 4,
            data: b"0123".to_vec()
        }
    );
    let replies = master.raw(&segment(0x60, &[]));
    assert_eq!(
        replies[0][6..],
        [0x00, 0x30, 0x00, b'4', b'5', b'6', b'7', b'8', b'9', b'A', b'B', b'C', b'D', b'E']
    );
    let replies = master.raw(&segment(0x70, &[]));
    // "F" and 6 unused bytes: last, toggle, unused 6 << 1.
    assert_eq!(
        replies[0],
        [0x0a, 0x00, 0x00, 0x00, 0x00, 0x33, 0x00, 0x30, 0x1d, b'F', 0, 0, 0, 0, 0, 0]
    );
}

#[test]
fn segmented_download_with_toggles_stores_the_whole_string() {
    let mut master = Master::with_mailboxes(test_dictionary(), 24, 128);
    let text = b"a label longer than one 24-byte mailbox can carry at once";
    assert_eq!(master.write(0x2000, 0, text, 24), Ok(()));
    assert_eq!(master.server.dictionary().bytes(0x2000, 0), Ok(&text[..]));
}

#[test]
fn a_download_segment_of_seven_bytes_or_fewer_counts_its_unused_bytes() {
    let mut master = Master::new(test_dictionary());
    assert_eq!(
        master.send(&sdo(0x21, 0x2000, 0, 11u32.to_le_bytes(), b"ab")),
        Reply::Downloaded {
            index: 0x2000,
            subindex: 0
        }
    );
    assert_eq!(
        master.send(&segment(0x00, b"cdefghi")),
        Reply::DownloadSegment { toggle: false }
    );
    // 7 - 5 = 2 bytes in use, last segment, toggle set.
    assert_eq!(
        master.send(&segment(0x10 | 5 << 1 | 1, b"jk")),
        Reply::DownloadSegment { toggle: true }
    );
    assert_eq!(
        master.server.dictionary().bytes(0x2000, 0),
        Ok(&b"abcdefghijk"[..])
    );
}

#[test]
fn complete_access_upload_pads_subindex_0_to_16_bits_and_concatenates_the_entries() {
    let mut master = servo();
    let Reply::Normal {
        index,
        subindex,
        size,
        data,
    } = master.upload_complete(0x1018, 0)
    else {
        panic!()
    };
    assert_eq!((index, subindex, size), (0x1018, 0, 18));
    let mut expected = vec![4, 0];
    for value in [
        flexaxis_esc::sii::FLEXAXIS_VENDOR_ID,
        0x0402,
        0x0001_0000,
        0,
    ] {
        expected.extend_from_slice(&u32::to_le_bytes(value));
    }
    assert_eq!(data, expected);
    assert_eq!(
        master.upload_complete(0x1C12, 1),
        Reply::Expedited {
            index: 0x1C12,
            subindex: 1,
            data: vec![0x00, 0x16]
        }
    );
    let replies = master.raw(&sdo(0x50, 0x1C13, 0, [0; 4], &[]));
    assert_eq!(
        replies[0][8],
        0x40 | 0x10 | 0x03,
        "expedited, 4 bytes, complete access echoed"
    );
    assert_eq!(replies[0][12..16], [1, 0, 0x00, 0x1A]);
}

#[test]
fn complete_access_download_rewrites_an_assignment_at_once() {
    let mut master = servo();
    assert_eq!(
        master.download_normal(0x1C12, 0, true, &[0, 0]),
        Reply::Downloaded {
            index: 0x1C12,
            subindex: 0
        }
    );
    assert_eq!(master.server.dictionary().get::<u8>(0x1C12, 0), Ok(0));
    assert_eq!(
        master.download_normal(0x1C12, 0, true, &[1, 0, 0x00, 0x16]),
        Reply::Downloaded {
            index: 0x1C12,
            subindex: 0
        }
    );
    assert_eq!(
        master
            .server
            .dictionary()
            .process_data_layout(PdoDirection::Rx)
            .map(|l| l.bit_length),
        Ok(48)
    );
    let mapping = [3u8, 0]
        .into_iter()
        .chain(mapping_entry(0x6040, 0, 16).to_le_bytes())
        .chain(mapping_entry(0x6060, 0, 8).to_le_bytes())
        .chain(mapping_entry(0, 0, 8).to_le_bytes())
        .collect::<Vec<u8>>();
    assert_eq!(
        master.download_normal(0x1600, 0, true, &mapping),
        Reply::Downloaded {
            index: 0x1600,
            subindex: 0
        }
    );
    assert_eq!(
        master
            .server
            .dictionary()
            .process_data_layout(PdoDirection::Rx)
            .map(|l| l.bit_length),
        Ok(32)
    );
}

#[test]
fn every_abort_code_comes_from_the_situation_that_causes_it() {
    let mut seen = Vec::new();
    let mut check = |reply: Reply, index: u16, subindex: u8, expected: AbortCode| {
        assert_eq!(
            reply,
            Reply::Abort {
                index,
                subindex,
                code: expected.code()
            },
            "{expected}"
        );
        seen.push(expected);
    };
    let mut master = Master::new(test_dictionary());
    check(
        master.upload(0x2100, 0),
        0x2100,
        0,
        AbortCode::ObjectDoesNotExist,
    );
    check(
        master.upload(0x1018, 7),
        0x1018,
        7,
        AbortCode::SubindexDoesNotExist,
    );
    check(
        master.download_expedited(0x6040, 0, &[1, 2, 3, 4]),
        0x6040,
        0,
        AbortCode::TooLong,
    );
    check(
        master.download_expedited(0x6040, 0, &[1]),
        0x6040,
        0,
        AbortCode::TooShort,
    );
    check(
        master.download_normal(0x1C12, 0, true, &[1, 0, 0x00]),
        0x1C12,
        0,
        AbortCode::LengthMismatch,
    );
    check(
        master.download_expedited(0x6041, 0, &[1, 0]),
        0x6041,
        0,
        AbortCode::ReadOnly,
    );
    check(master.upload(0x2001, 0), 0x2001, 0, AbortCode::WriteOnly);
    check(
        master.send(&sdo(0xA0, 0x6040, 0, [0; 4], &[])),
        0x6040,
        0,
        AbortCode::CommandSpecifierInvalid,
    );
    check(
        master.send(&segment(0x60, &[])),
        0,
        0,
        AbortCode::CommandSpecifierInvalid,
    );
    check(
        master.download_expedited(0x1C12, 1, &[0x00, 0x16]),
        0x1C12,
        1,
        AbortCode::SubindexZeroNotZero,
    );
    check(
        master.upload_complete(0x6040, 0),
        0x6040,
        0,
        AbortCode::CompleteAccessUnsupported,
    );
    check(
        master.upload_complete(0x1C32, 0),
        0x1C32,
        0,
        AbortCode::CompleteAccessUnsupported,
    );
    check(
        master.upload_complete(0x1018, 2),
        0x1018,
        2,
        AbortCode::UnsupportedAccess,
    );
    check(
        master.download_expedited(0x1C12, 0, &[2]),
        0x1C12,
        0,
        AbortCode::ValueTooHigh,
    );
    assert_eq!(
        master.download_expedited(0x1C12, 0, &[0]),
        Reply::Downloaded {
            index: 0x1C12,
            subindex: 0
        }
    );
    check(
        master.download_expedited(0x1C12, 1, &[0x00, 0x1A]),
        0x1C12,
        1,
        AbortCode::ValueRangeExceeded,
    );
    assert_eq!(
        master.download_expedited(0x1600, 0, &[0]),
        Reply::Downloaded {
            index: 0x1600,
            subindex: 0
        }
    );
    let statusword = mapping_entry(0x6041, 0, 16).to_le_bytes();
    check(
        master.download_expedited(0x1600, 1, &statusword),
        0x1600,
        1,
        AbortCode::CannotBeMapped,
    );
    let controlword_as_8_bits = mapping_entry(0x6040, 0, 8).to_le_bytes();
    check(
        master.download_expedited(0x1600, 1, &controlword_as_8_bits),
        0x1600,
        1,
        AbortCode::CannotBeMapped,
    );

    master.server.set_al_state(AlState::SafeOp);
    check(
        master.download_expedited(0x1C12, 0, &[1]),
        0x1C12,
        0,
        AbortCode::NotInThisState,
    );
    assert_eq!(
        master.download_expedited(0x6040, 0, &[0x06, 0]),
        Reply::Downloaded {
            index: 0x6040,
            subindex: 0
        },
        "process objects stay writable"
    );

    let mut small = Master::with_mailboxes(test_dictionary(), 128, 20);
    small
        .server
        .dictionary_mut()
        .set_string(0x2000, 0, "long enough for segments")
        .expect("string");
    assert!(matches!(small.upload(0x2000, 0), Reply::Normal { .. }));
    check(
        small.send(&segment(0x70, &[])),
        0x2000,
        0,
        AbortCode::ToggleBitNotAlternated,
    );
    check(
        small.send(&segment(0x60, &[])),
        0,
        0,
        AbortCode::CommandSpecifierInvalid,
    );

    let mut download = Master::new(test_dictionary());
    assert_eq!(
        download.send(&sdo(0x21, 0x2000, 0, 20u32.to_le_bytes(), b"abc")),
        Reply::Downloaded {
            index: 0x2000,
            subindex: 0
        }
    );
    check(
        download.send(&segment(0x10, b"defghij")),
        0x2000,
        0,
        AbortCode::ToggleBitNotAlternated,
    );
    assert_eq!(
        download.send(&sdo(0x21, 0x2000, 0, 12u32.to_le_bytes(), b"abc")),
        Reply::Downloaded {
            index: 0x2000,
            subindex: 0
        }
    );
    check(
        download.send(&segment(0x01, b"defghij")),
        0x2000,
        0,
        AbortCode::LengthMismatch,
    );
    check(
        download.send(&sdo(0x21, 0x2000, 0, 200u32.to_le_bytes(), b"abc")),
        0x2000,
        0,
        AbortCode::TooLong,
    );

    for code in AbortCode::ALL {
        assert!(seen.contains(&code), "{code} is never caused");
        assert_eq!(AbortCode::from_code(code.code()), Some(code));
    }
}

#[test]
fn a_failed_download_leaves_the_value_as_it_was() {
    let mut master = servo();
    master
        .server
        .dictionary_mut()
        .set(cia402::CONTROLWORD, 0, 0x1234u16)
        .expect("controlword");
    assert!(matches!(
        master.download_expedited(0x6040, 0, &[1, 2, 3, 4]),
        Reply::Abort { .. }
    ));
    assert!(matches!(
        master.download_normal(0x1C12, 0, true, &[1, 0, 0x00, 0x1A]),
        Reply::Abort { .. }
    ));
    assert_eq!(
        master
            .server
            .dictionary()
            .get::<u16>(cia402::CONTROLWORD, 0),
        Ok(0x1234)
    );
    assert_eq!(master.server.dictionary().get::<u16>(0x1C12, 1), Ok(0x1600));
}

#[test]
fn invalid_mailboxes_get_a_mailbox_error_reply() {
    let mut server = CoeServer::new(
        ObjectDictionary::flexaxis_servo_drive(),
        MAILBOX_SIZE,
        MAILBOX_SIZE,
    );
    let error = |replies: Vec<Vec<u8>>| {
        assert_eq!(replies.len(), 1);
        assert_eq!(
            replies[0][2..6],
            [0, 0, 0, (replies[0][5] & 0xF0)],
            "type 0, counted"
        );
        decode(&replies[0])
    };
    assert_eq!(
        error(server.on_mailbox(&[0x0a, 0x00, 0x00])),
        Reply::MailboxError { detail: 0x0006 }
    );
    assert_eq!(
        error(server.on_mailbox(&mailbox(1, 3, &[0; 10])[..12])),
        Reply::MailboxError { detail: 0x0008 }
    );
    assert_eq!(
        error(server.on_mailbox(&mailbox(2, 2, &[0; 10]))),
        Reply::MailboxError { detail: 0x0002 },
        "EoE"
    );
    assert_eq!(
        error(server.on_mailbox(&mailbox(3, 3, &[0x00]))),
        Reply::MailboxError { detail: 0x0006 }
    );
    let sdo_info = [0x00, 0x80, 0x01, 0x00, 0x00, 0x00, 0x01, 0x00];
    assert_eq!(
        error(server.on_mailbox(&mailbox(4, 3, &sdo_info))),
        Reply::MailboxError { detail: 0x0004 },
        "SDO information"
    );
    assert_eq!(
        error(server.on_mailbox(&mailbox(5, 3, &[0x00, 0x20, 0x40, 0x00]))),
        Reply::MailboxError { detail: 0x0006 }
    );
    let mut on_channel_1 = mailbox(6, 3, &sdo(0x40, 0x1000, 0, [0; 4], &[]));
    on_channel_1[4] = 0x01;
    assert_eq!(
        error(server.on_mailbox(&on_channel_1)),
        Reply::MailboxError { detail: 0x0003 }
    );
    let too_long = mailbox(7, 3, &[0; 130]);
    assert_eq!(
        error(server.on_mailbox(&too_long)),
        Reply::MailboxError { detail: 0x0008 }
    );
}

#[test]
fn reply_counters_run_1_to_7_and_wrap_to_1_and_init_starts_them_over() {
    let mut master = servo();
    let counters: Vec<u8> = (0..9)
        .map(|_| master.raw(&sdo(0x40, 0x1000, 0, [0; 4], &[]))[0][5] >> 4)
        .collect();
    assert_eq!(counters, [1, 2, 3, 4, 5, 6, 7, 1, 2]);
    master.server.set_al_state(AlState::Init);
    master.server.set_al_state(AlState::PreOp);
    assert_eq!(master.raw(&sdo(0x40, 0x1000, 0, [0; 4], &[]))[0][5] >> 4, 1);
}

#[test]
fn a_mailbox_repeated_with_the_same_counter_is_not_executed_twice() {
    let mut server = CoeServer::new(test_dictionary(), MAILBOX_SIZE, MAILBOX_SIZE);
    let request = mailbox(3, 3, &sdo(0x40, 0x1000, 0, [0; 4], &[]));
    assert_eq!(server.on_mailbox(&request).len(), 1);
    assert_eq!(server.on_mailbox(&request), Vec::<Vec<u8>>::new());
    let uncounted = mailbox(0, 3, &sdo(0x40, 0x1000, 0, [0; 4], &[]));
    assert_eq!(server.on_mailbox(&uncounted).len(), 1);
    assert_eq!(
        server.on_mailbox(&uncounted).len(),
        1,
        "counter 0 is never a repeat"
    );
}

#[test]
fn an_abort_from_the_master_ends_the_transfer_without_a_reply() {
    let mut master = Master::with_mailboxes(test_dictionary(), 128, 20);
    master
        .server
        .dictionary_mut()
        .set_string(0x2000, 0, "long enough for segments")
        .expect("string");
    assert!(matches!(master.upload(0x2000, 0), Reply::Normal { .. }));
    assert_eq!(
        master.raw(&sdo(0x80, 0x2000, 0, 0x0800_0000u32.to_le_bytes(), &[])),
        Vec::<Vec<u8>>::new()
    );
    assert_eq!(
        master.send(&segment(0x60, &[])),
        Reply::Abort {
            index: 0,
            subindex: 0,
            code: 0x0504_0001
        }
    );
}

#[test]
fn the_servo_process_data_follows_the_assignment_and_mapping() {
    let dictionary = ObjectDictionary::flexaxis_servo_drive();
    let rx = dictionary
        .process_data_layout(PdoDirection::Rx)
        .expect("Rx layout");
    let offsets: Vec<_> = rx
        .objects
        .iter()
        .map(|o| (o.index, o.bit_offset, o.bit_length))
        .collect();
    assert_eq!(
        offsets,
        [(0x6040, 0, 16), (0x6060, 16, 8), (0x6071, 32, 16)]
    );
    assert_eq!((rx.bit_length, rx.byte_length()), (48, 6));
    let tx = dictionary
        .process_data_layout(PdoDirection::Tx)
        .expect("Tx layout");
    let offsets: Vec<_> = tx.objects.iter().map(|o| (o.index, o.bit_offset)).collect();
    assert_eq!(
        offsets,
        [
            (0x6041, 0),
            (0x6061, 16),
            (0x6064, 32),
            (0x606C, 64),
            (0x6077, 96),
            (0x603F, 112)
        ]
    );
    assert_eq!(tx.byte_length(), 16);
    assert_eq!(tx.find(0x6064, 0).map(|o| o.pdo), Some(0x1A00));
}

#[test]
fn process_data_moves_between_the_buffers_and_the_dictionary() {
    let mut dictionary = ObjectDictionary::flexaxis_servo_drive();
    let rx = dictionary
        .process_data_layout(PdoDirection::Rx)
        .expect("Rx layout");
    dictionary
        .read_process_data(&rx, &[0x0f, 0x00, 0x0a, 0xEE, 0x18, 0xfc])
        .expect("outputs");
    assert_eq!(dictionary.get::<u16>(cia402::CONTROLWORD, 0), Ok(0x000F));
    assert_eq!(
        dictionary.get::<i8>(cia402::MODES_OF_OPERATION, 0),
        Ok(cia402::MODE_CST)
    );
    assert_eq!(dictionary.get::<i16>(cia402::TARGET_TORQUE, 0), Ok(-1000));

    dictionary
        .set(cia402::STATUSWORD, 0, 0x1237u16)
        .expect("statusword");
    dictionary
        .set(cia402::MODES_OF_OPERATION_DISPLAY, 0, cia402::MODE_CST)
        .expect("mode display");
    dictionary
        .set(cia402::POSITION_ACTUAL_VALUE, 0, -2i32)
        .expect("position");
    dictionary
        .set(cia402::VELOCITY_ACTUAL_VALUE, 0, 0x0102_0304i32)
        .expect("velocity");
    dictionary
        .set(cia402::TORQUE_ACTUAL_VALUE, 0, 500i16)
        .expect("torque");
    dictionary
        .set(cia402::ERROR_CODE, 0, 0x8611u16)
        .expect("error code");
    let tx = dictionary
        .process_data_layout(PdoDirection::Tx)
        .expect("Tx layout");
    let mut buffer = [0xAAu8; 16];
    dictionary
        .write_process_data(&tx, &mut buffer)
        .expect("inputs");
    assert_eq!(
        buffer,
        [
            0x37, 0x12, 0x0a, 0xAA, 0xfe, 0xff, 0xff, 0xff, 0x04, 0x03, 0x02, 0x01, 0xf4, 0x01,
            0x11, 0x86
        ]
    );
}

#[test]
fn bit_sized_entries_are_packed_at_their_bit_offsets() {
    let mut dictionary = ObjectDictionary::flexaxis_servo_drive();
    dictionary.insert(
        0x2100,
        Object::variable("Flag", Entry::read_write(false).mappable(PdoDirection::Rx)),
    );
    dictionary.set(0x1600, 0, 0u8).expect("count");
    dictionary
        .set(0x1600, 1, mapping_entry(0, 0, 3))
        .expect("gap");
    dictionary
        .set(0x1600, 2, mapping_entry(0x2100, 0, 1))
        .expect("flag");
    dictionary.set(0x1600, 0, 2u8).expect("count");
    let rx = dictionary
        .process_data_layout(PdoDirection::Rx)
        .expect("layout");
    assert_eq!((rx.bit_length, rx.objects[0].bit_offset), (4, 3));
    dictionary
        .read_process_data(&rx, &[0b0000_1000])
        .expect("outputs");
    assert_eq!(dictionary.get::<bool>(0x2100, 0), Ok(true));
    dictionary
        .read_process_data(&rx, &[0b1111_0111])
        .expect("outputs");
    assert_eq!(dictionary.get::<bool>(0x2100, 0), Ok(false));
}

#[test]
fn the_typed_api_refuses_the_wrong_type_and_missing_entries() {
    let mut dictionary = ObjectDictionary::flexaxis_servo_drive();
    assert_eq!(
        dictionary.get::<i16>(cia402::CONTROLWORD, 0),
        Err(ObjectError::TypeMismatch {
            index: 0x6040,
            subindex: 0,
            stored: DataType::Unsigned16,
            requested: DataType::Integer16
        })
    );
    assert_eq!(
        dictionary.set(0x6000, 0, 1u8),
        Err(ObjectError::NoObject { index: 0x6000 })
    );
    assert_eq!(
        dictionary.get::<u32>(0x1018, 9),
        Err(ObjectError::NoSubindex {
            index: 0x1018,
            subindex: 9
        })
    );
    assert_eq!(
        dictionary.set_string(0x1008, 0, &"x".repeat(80)),
        Err(ObjectError::TooLong {
            index: 0x1008,
            subindex: 0,
            capacity: 34,
            len: 80
        })
    );
}

#[test]
fn remapping_in_pre_op_changes_the_layout_the_esc_checks_sm2_against() {
    let mut master = servo();
    assert_eq!(
        master.download_expedited(0x1C12, 0, &[0]),
        Reply::Downloaded {
            index: 0x1C12,
            subindex: 0
        }
    );
    assert_eq!(
        master.download_expedited(0x1600, 0, &[0]),
        Reply::Downloaded {
            index: 0x1600,
            subindex: 0
        }
    );
    for (sub, mapping) in [
        (1, mapping_entry(0x6040, 0, 16)),
        (2, mapping_entry(0x607A, 0, 32)),
    ] {
        assert_eq!(
            master.download_expedited(0x1600, sub, &mapping.to_le_bytes()),
            Reply::Downloaded {
                index: 0x1600,
                subindex: sub
            }
        );
    }
    assert_eq!(
        master.download_expedited(0x1600, 0, &[2]),
        Reply::Downloaded {
            index: 0x1600,
            subindex: 0
        }
    );
    assert_eq!(
        master.download_expedited(0x1C12, 0, &[1]),
        Reply::Downloaded {
            index: 0x1C12,
            subindex: 0
        }
    );
    let rx = master
        .server
        .dictionary()
        .process_data_layout(PdoDirection::Rx)
        .expect("layout");
    assert_eq!(rx.byte_length(), 6);
    assert_eq!(
        rx.find(cia402::TARGET_POSITION, 0).map(|o| o.bit_offset),
        Some(16)
    );
}

#[test]
fn the_dictionaries_match_their_sii_descriptions() {
    for (dictionary, description) in [
        (
            ObjectDictionary::flexaxis_servo_drive(),
            DeviceDescription::flexaxis_servo_drive(),
        ),
        (
            ObjectDictionary::flexaxis_analog_terminal(),
            DeviceDescription::flexaxis_analog_terminal(),
        ),
    ] {
        let identity = &description.identity;
        for (sub, value) in [
            (1, identity.vendor_id),
            (2, identity.product_code),
            (3, identity.revision),
            (4, identity.serial),
        ] {
            assert_eq!(dictionary.get::<u32>(0x1018, sub), Ok(value));
        }
        assert_eq!(
            dictionary
                .bytes(0x1008, 0)
                .map(|b| String::from_utf8_lossy(b).into_owned())
                .ok()
                .as_deref(),
            description.name()
        );
        for (direction, pdos, sm) in [
            (PdoDirection::Rx, &description.rx_pdos, 2),
            (PdoDirection::Tx, &description.tx_pdos, 3),
        ] {
            let layout = dictionary.process_data_layout(direction).expect("layout");
            assert_eq!(
                layout.byte_length(),
                usize::from(description.sync_managers[sm].length),
                "SM{sm}"
            );
            for entry in pdos
                .iter()
                .flat_map(|p| &p.entries)
                .filter(|e| e.index != 0)
            {
                let object = dictionary.object(entry.index).expect("mapped object");
                let stored = object.entry(entry.subindex).expect("mapped entry");
                assert_eq!(
                    stored.data_type().code(),
                    u16::from(entry.data_type),
                    "{:#06x}",
                    entry.index
                );
                assert_eq!(stored.pdo_mappable(), Some(direction));
            }
        }
        let sm_types: Vec<u8> = (1..=4)
            .map(|sub| dictionary.get::<u8>(0x1C00, sub).expect("SM type"))
            .collect();
        assert_eq!(sm_types, [1, 2, 3, 4]);
    }
}

/// ethercrab 0.7 reads only what fits one mailbox (it drops the data of the first reply of a
/// segmented upload) and writes only expedited: every object of both dictionaries must be
/// within that.
#[test]
fn ethercrab_can_read_and_write_every_object_of_both_dictionaries() {
    for dictionary in [
        ObjectDictionary::flexaxis_servo_drive(),
        ObjectDictionary::flexaxis_analog_terminal(),
    ] {
        let mut master = Master::new(dictionary.clone());
        for index in dictionary.indices() {
            let object = dictionary.object(index).expect("listed");
            for sub in object.subindices() {
                let entry = object.entry(sub).expect("listed");
                match master.upload(index, sub) {
                    Reply::Expedited { data, .. } => assert!(data.len() <= 4),
                    Reply::Normal { size, data, .. } => assert_eq!(
                        size as usize,
                        data.len(),
                        "{index:#06x}:{sub} in one mailbox"
                    ),
                    other => panic!("{index:#06x}:{sub}: {other:?}"),
                }
                if entry.is_writable_in(AlState::PreOp) {
                    let len = entry.value().len();
                    assert!(
                        (1..=4).contains(&len),
                        "{index:#06x}:{sub} needs more than an expedited download"
                    );
                }
            }
        }
    }
}

fn writable_entries(dictionary: &ObjectDictionary) -> Vec<(u16, u8, usize)> {
    let pdo_configuration =
        |index: u16| matches!(index, 0x1600..=0x17FF | 0x1A00..=0x1BFF | 0x1C12 | 0x1C13);
    dictionary
        .indices()
        .filter(|&index| !pdo_configuration(index))
        .flat_map(|index| {
            let object = dictionary.object(index).expect("listed");
            object
                .subindices()
                .filter(|&sub| {
                    object.entry(sub).is_some_and(|e| {
                        e.is_writable_in(AlState::PreOp) && e.access() == Access::ReadWrite
                    })
                })
                .map(|sub| (index, sub, object.entry(sub).expect("listed").value().len()))
                .collect::<Vec<_>>()
        })
        .collect()
}

proptest! {
    #[test]
    fn download_then_upload_returns_the_same_bytes_for_every_writable_object(
        terminal in any::<bool>(),
        choice in any::<prop::sample::Index>(),
        value in prop::collection::vec(any::<u8>(), 1..100),
        mailbox_size in 20u16..=128,
    ) {
        let dictionary = if terminal { ObjectDictionary::flexaxis_analog_terminal() } else { test_dictionary() };
        let (index, sub, len) = *choice.get(&writable_entries(&dictionary));
        let data = if index == 0x2000 { value } else { value.iter().copied().cycle().take(len).collect() };
        let mut master = Master::with_mailboxes(dictionary, mailbox_size, mailbox_size);
        prop_assert_eq!(master.write(index, sub, &data, usize::from(mailbox_size)), Ok(()));
        prop_assert_eq!(master.read(index, sub), Ok(data));
    }

    #[test]
    fn a_pdo_assignment_round_trips_through_complete_access(count in 0u8..=2) {
        let mut master = Master::new(ObjectDictionary::flexaxis_analog_terminal());
        let mut data = vec![count, 0];
        for pdo in [0x1A01u16, 0x1A00].iter().take(usize::from(count)) {
            data.extend_from_slice(&pdo.to_le_bytes());
        }
        prop_assert_eq!(master.download_normal(0x1C13, 0, true, &data), Reply::Downloaded { index: 0x1C13, subindex: 0 });
        let uploaded = match master.upload_complete(0x1C13, 0) {
            Reply::Expedited { data, .. } | Reply::Normal { data, .. } => data,
            other => panic!("{other:?}"),
        };
        prop_assert_eq!(uploaded, data);
        let layout = master.server.dictionary().process_data_layout(PdoDirection::Tx).expect("layout");
        prop_assert_eq!(layout.byte_length(), 4 * usize::from(count));
    }
}

/// The mailbox traffic of one SubDevice in a capture: what the master wrote into SM0 and what
/// the device answered from SM1, in order, each from its mailbox header on.
#[derive(Debug)]
enum Captured {
    Request(Vec<u8>),
    Reply(Vec<u8>),
}

const FPRD: u8 = 0x04;
const FPWR: u8 = 0x05;

/// Mailbox datagrams of the frames the devices returned (those with a working counter):
/// FPWR to SM0 at 0x1000 and FPRD from SM1, per configured station address.
fn captured_mailboxes(file: &str) -> BTreeMap<u16, (usize, usize, Vec<Captured>)> {
    let path = flexaxis_esc::reference::captures().join(file);
    let mut reader =
        pcap_file::pcapng::PcapNgReader::new(std::fs::File::open(&path).expect("capture"))
            .expect("pcapng");
    let mut stations: BTreeMap<u16, (usize, usize, Vec<Captured>)> = BTreeMap::new();
    while let Some(block) = reader.next_block() {
        let pcap_file::pcapng::Block::EnhancedPacket(packet) = block.expect("block") else {
            continue;
        };
        let frame = &packet.data;
        if frame.len() < 16 || frame[12..14] != [0x88, 0xA4] {
            continue;
        }
        let mut position = 16;
        loop {
            let header = &frame[position..position + 10];
            let (command, station, register) = (
                header[0],
                u16::from_le_bytes([header[2], header[3]]),
                u16::from_le_bytes([header[4], header[5]]),
            );
            let flags = u16::from_le_bytes([header[6], header[7]]);
            let len = usize::from(flags & 0x07FF);
            let data = &frame[position + 10..position + 10 + len];
            let working_counter =
                u16::from_le_bytes([frame[position + 10 + len], frame[position + 11 + len]]);
            let mailbox_len = data
                .get(..2)
                .map(|l| 6 + usize::from(u16::from_le_bytes([l[0], l[1]])));
            if working_counter == 1 && register >= 0x1000 && mailbox_len.is_some_and(|l| l <= len) {
                let mailbox = data[..mailbox_len.expect("checked")].to_vec();
                let (out_size, in_size, events) =
                    stations.entry(station).or_insert((0, 0, Vec::new()));
                match command {
                    FPWR if register == 0x1000 => {
                        *out_size = len;
                        events.push(Captured::Request(mailbox));
                    }
                    FPRD => {
                        *in_size = len;
                        events.push(Captured::Reply(mailbox));
                    }
                    _ => {}
                }
            }
            position += 12 + len;
            if flags & 0x8000 == 0 {
                break;
            }
        }
    }
    stations
}

/// The objects a captured device showed: each (index, subindex) it was read or written at,
/// with the first value seen, and an (empty) mapping object for each PDO an assignment names.
fn dictionary_seen_in(events: &[Captured]) -> ObjectDictionary {
    let mut values: BTreeMap<(u16, u8), Vec<u8>> = BTreeMap::new();
    let mut last_request: Option<(u16, u8)> = None;
    for event in events {
        match event {
            Captured::Request(request) => {
                let (command, index, subindex) = (
                    request[8],
                    u16::from_le_bytes([request[9], request[10]]),
                    request[11],
                );
                last_request = Some((index, subindex));
                if command >> 5 == 1 && command & 0x02 != 0 {
                    let n = 4 - usize::from(command >> 2 & 0x03);
                    values
                        .entry((index, subindex))
                        .or_insert_with(|| request[12..12 + n].to_vec());
                }
            }
            Captured::Reply(reply) => {
                let key = last_request.expect("a reply follows a request");
                match decode(reply) {
                    Reply::Expedited { data, .. } | Reply::Normal { data, .. } => {
                        values.entry(key).or_insert(data);
                    }
                    other => assert!(matches!(other, Reply::Downloaded { .. }), "{other:?}"),
                }
            }
        }
    }
    let entry = |value: &[u8]| match value.len() {
        1 => Entry::read_write(value[0]).writable_in(AlStates::PRE_OP),
        2 => Entry::read_write(u16::from_le_bytes([value[0], value[1]]))
            .writable_in(AlStates::PRE_OP),
        4 => Entry::read_write(u32::from_le_bytes([value[0], value[1], value[2], value[3]]))
            .writable_in(AlStates::PRE_OP),
        _ => Entry::writable_string(&String::from_utf8_lossy(value), value.len()),
    };
    let mut dictionary = ObjectDictionary::new();
    let indices: std::collections::BTreeSet<u16> = values.keys().map(|(index, _)| *index).collect();
    for index in indices {
        let subs: BTreeMap<u8, &Vec<u8>> = values
            .iter()
            .filter(|((i, _), _)| *i == index)
            .map(|((_, s), v)| (*s, v))
            .collect();
        let highest = subs.keys().copied().max().expect("seen");
        if highest == 0 {
            dictionary.insert(index, Object::variable("seen", entry(subs[&0])));
            continue;
        }
        let count = subs.get(&0).map_or(highest, |v| v[0]);
        let elements: Vec<Entry> = (1..=highest)
            .map(|s| subs.get(&s).map_or(Entry::read_write(0u32), |v| entry(v)))
            .collect();
        if matches!(index, 0x1C12 | 0x1C13) {
            for element in &elements {
                let pdo = u16::from_le_bytes([element.value()[0], element.value()[1]]);
                if dictionary.object(pdo).is_none() {
                    dictionary.insert(
                        pdo,
                        Object::array("seen mapping", Entry::read_only(0u8), Vec::new()),
                    );
                }
            }
        }
        dictionary.insert(
            index,
            Object::array(
                "seen",
                Entry::read_write(count).writable_in(AlStates::PRE_OP),
                elements,
            ),
        );
    }
    dictionary
}

/// Replays a capture's mailbox exchanges: each request into a server holding what the device
/// showed, each of its replies against the device's, byte for byte (header, counter, command,
/// echoed data, length).
fn replay(file: &str) -> usize {
    let mut compared = 0;
    for (station, (out_size, in_size, events)) in captured_mailboxes(file) {
        let dictionary = dictionary_seen_in(&events);
        let mut server = CoeServer::new(dictionary, out_size as u16, in_size as u16);
        let mut pending = std::collections::VecDeque::new();
        for event in &events {
            match event {
                Captured::Request(request) => pending.extend(server.on_mailbox(request)),
                Captured::Reply(reply) => {
                    let ours = pending.pop_front().unwrap_or_else(|| {
                        panic!("{file} station {station:#06x}: no reply for {reply:02x?}")
                    });
                    assert_eq!(
                        &ours, reply,
                        "{file} station {station:#06x}, exchange {compared}"
                    );
                    compared += 1;
                }
            }
        }
        assert!(
            pending.is_empty(),
            "{file} station {station:#06x}: replies the device did not send: {pending:02x?}"
        );
    }
    compared
}

#[test]
fn the_ek1914_segmented_upload_capture_replays_byte_for_byte() {
    assert_eq!(replay("replay-ek1914-segmented-upload.pcapng"), 1);
}

#[test]
fn the_ek1914_el3004_mailbox_capture_replays_byte_for_byte() {
    assert_eq!(replay("replay-ek1914-el3004-mailbox.pcapng"), 3);
}

#[test]
fn the_el3004_configure_capture_replays_byte_for_byte() {
    assert_eq!(replay("replay-ek1914-el3004-configure.pcapng"), 12);
}

#[test]
fn the_no_complete_access_capture_replays_byte_for_byte() {
    assert_eq!(replay("replay-ek1914-no-complete-access.pcapng"), 84);
}
