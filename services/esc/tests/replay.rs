//! Replays of real buses: every frame ethercrab sent in `../shared/ethercat/captures` goes
//! through an emulated chain built like the captured bus, and the answer must equal the frame
//! the real devices returned, datagram by datagram (command, index, address, data, WKC).
//!
//! Bytes that only the real devices' clocks decide are excluded by name (see [`EXCLUSIONS`])
//! and counted; everything else, including every working counter, must match.

use std::collections::BTreeMap;
use std::fs::File;

use flexaxis_esc::eeprom::configuration_checksum;
use flexaxis_esc::frame::{decode_frame, Command, Datagram};
use flexaxis_esc::sii::SiiImage;
use flexaxis_esc::AlState;
use flexaxis_esc::{
    AlBehaviour, Chain, DcUnit, EscDescription, EscIdentity, MailboxHandler, SubDevice,
};
use pcap_file::pcapng::{Block, PcapNgReader};

/// A register range whose read data the real device's clock decides.
struct Exclusion {
    register: u16,
    len: u16,
    reason: &'static str,
}

const EXCLUSIONS: [Exclusion; 4] = [
    Exclusion {
        register: 0x0900,
        len: 8,
        reason: "0x0900-0x0907 port 0/1 receive times: the real device's local clock",
    },
    Exclusion {
        register: 0x0910,
        len: 8,
        reason: "0x0910 system time: the real reference clock",
    },
    Exclusion {
        register: 0x0918,
        len: 8,
        reason: "0x0918 receive time of the processing unit: the real device's local clock",
    },
    Exclusion {
        register: 0x092C,
        len: 4,
        reason: "0x092C system time difference: the real clocks' drift",
    },
];

/// The capture's frames: (time of the master's frame in ns, master frame, returned frame).
fn read_capture(name: &str) -> Vec<(u64, Vec<u8>, Vec<u8>)> {
    let path = flexaxis_esc::reference::captures().join(name);
    let file = File::open(&path).unwrap_or_else(|error| panic!("{}: {error}", path.display()));
    let mut reader = PcapNgReader::new(file).expect("a pcapng file");
    let mut packets = Vec::new();
    while let Some(block) = reader.next_block() {
        if let Block::EnhancedPacket(packet) = block.expect("a readable block") {
            packets.push((packet.timestamp.as_nanos() as u64, packet.data.into_owned()));
        }
    }
    assert!(packets.len() % 2 == 0, "{name}: frames come in pairs");
    let first = packets.first().map(|(time, _)| *time).unwrap_or(0);
    packets
        .chunks(2)
        .map(|pair| {
            let (time, sent) = &pair[0];
            let (_, returned) = &pair[1];
            assert_eq!(sent[6] & 0x02, 0, "{name}: master frame first in each pair");
            // The emulator's clock starts 1 s before the first frame.
            (time - first + 1_000_000_000, sent.clone(), returned.clone())
        })
        .collect()
}

fn sii(name: &str) -> SiiImage {
    let path = flexaxis_esc::reference::eeproms().join(name);
    SiiImage::from_bytes(
        &std::fs::read(&path).unwrap_or_else(|error| panic!("{}: {error}", path.display())),
    )
}

/// The bus of the EK1100/EL2828/EL2889 captures. The SII images are the devices' own; the
/// identity registers follow the captured answers: FMMU and SM counts from which BWRs to
/// 0x0600-0x06F0 and 0x0800-0x0878 each device counted, features from FPRD 0x0008, DL status
/// bit 1 from FPRD 0x0110, 0x0502 bit 4 from FPRD 0x0502; the EL2828 never answers at
/// 0x0910-0x09FF (FPRD 0x0918 and FPWR 0x0920/0x0928/0x0981 have WKC 0), so it has receive
/// times only. The ESC types are not read one by one in the captures: BRD 0x0000 ORs them to
/// 0x13, which ET1100 (0x11) for the EK1100 and ET1200 (0x12) for the terminals give.
fn ek1100_el2828_el2889() -> Chain {
    let ek1100 = EscDescription {
        identity: EscIdentity {
            esc_type: 0x11,
            fmmu_count: 8,
            sync_manager_count: 8,
            features: 0x00FC,
            pdi_watchdog_reloaded: false,
            ..EscIdentity::default()
        },
        local_clock_origin_ns: 3_000_000_000_000,
        ..EscDescription::default()
    };
    let el2828 = EscDescription {
        identity: EscIdentity {
            esc_type: 0x12,
            fmmu_count: 3,
            sync_manager_count: 4,
            features: 0x01FC,
            dc: DcUnit::ReceiveTimesOnly,
            sii_control_fixed_bits: 0x0010,
            pdi_watchdog_reloaded: true,
            ..EscIdentity::default()
        },
        local_clock_origin_ns: 5_000_000_000_000,
        ..EscDescription::default()
    };
    let el2889 = EscDescription {
        identity: EscIdentity {
            esc_type: 0x12,
            fmmu_count: 3,
            sync_manager_count: 4,
            features: 0x00FC,
            pdi_watchdog_reloaded: true,
            ..EscIdentity::default()
        },
        local_clock_origin_ns: 7_000_000_000_000,
        ..EscDescription::default()
    };
    Chain::new(vec![
        SubDevice::new(&sii("ek1100.hex"), ek1100).unwrap(),
        SubDevice::new(&sii("el2828.hex"), el2828).unwrap(),
        SubDevice::new(&sii("el2889.hex"), el2889).unwrap(),
    ])
}

/// The EEPROM words a capture's own SII reads show for `station` (FPWR 0x0502 with the read
/// command, then the FPRD 0x0508 answer). Words the master never read are 0xFFFF, except the
/// ESC configuration area (words 0-7, never read by ethercrab): zeros with a valid checksum,
/// which is all the ESC needs of them here (its AL behaviour is given explicitly).
fn sii_from_capture(name: &str, station: u16) -> SiiImage {
    let mut words = vec![0xFFFFu16; 0x400];
    words[..8].fill(0);
    let mut pending = None;
    for (_, sent, returned) in read_capture(name) {
        let request = decode_frame(&sent).unwrap();
        let answer = decode_frame(&returned).unwrap();
        for (asked, answered) in request.datagrams.iter().zip(&answer.datagrams) {
            if asked.adp() != station {
                continue;
            }
            let is_read_command = asked.command == Command::Fpwr
                && asked.ado() == 0x0502
                && asked.data.len() >= 6
                && asked.data[1] & 0x01 != 0;
            if is_read_command {
                pending = Some(u32::from_le_bytes(asked.data[2..6].try_into().unwrap()) as usize);
            }
            if asked.command == Command::Fprd && asked.ado() == 0x0508 && answered.wkc == 1 {
                if let Some(address) = pending.take() {
                    for (offset, word) in answered.data.chunks(2).enumerate() {
                        if let Some(slot) = words.get_mut(address + offset) {
                            *slot = u16::from_le_bytes([word[0], word[1]]);
                        }
                    }
                }
            }
        }
    }
    words[7] = u16::from(configuration_checksum(&words));
    SiiImage::from_words(words)
}

/// The bus of the EK1914/EL3004 captures, both with firmware (AL requests answered by the
/// application). No SII images exist: the words are the capture's own SII answers
/// ([`sii_from_capture`]). Identity as for [`ek1100_el2828_el2889`]: features from FPRD 0x0008,
/// DL status bit 1 from FPRD 0x0110, 0x0502 bit 4 from FPRD 0x0502; neither answers at
/// 0x0910-0x09FF (BWR 0x0910 WKC 0) but both latch receive times (BWR 0x0900 WKC 2). BWRs to
/// 0x0630-0x0670 and 0x0820-0x0838 count one device: 8 FMMUs and SMs are given to the
/// EK1914, 3 and 4 to the EL3004 (the capture does not say which; the ET1200-class terminal
/// is the likelier). BRD 0x0000 ORs the ESC types to 0x13.
fn ek1914_el3004(name: &str) -> Chain {
    let firmware = Some(AlBehaviour::Application {
        response_delay_ns: 0,
    });
    let ek1914 = EscDescription {
        identity: EscIdentity {
            esc_type: 0x11,
            features: 0x00FC,
            dc: DcUnit::ReceiveTimesOnly,
            pdi_watchdog_reloaded: true,
            ..EscIdentity::default()
        },
        al_behaviour: firmware,
        local_clock_origin_ns: 11_000_000_000_000,
        ..EscDescription::default()
    };
    let el3004 = EscDescription {
        identity: EscIdentity {
            esc_type: 0x12,
            fmmu_count: 3,
            sync_manager_count: 4,
            features: 0x01FC,
            dc: DcUnit::ReceiveTimesOnly,
            sii_control_fixed_bits: 0x0010,
            pdi_watchdog_reloaded: true,
            ..EscIdentity::default()
        },
        al_behaviour: firmware,
        local_clock_origin_ns: 13_000_000_000_000,
        ..EscDescription::default()
    };
    Chain::new(vec![
        SubDevice::new(&sii_from_capture(name, 0x1000), ek1914).unwrap(),
        SubDevice::new(&sii_from_capture(name, 0x1001), el3004).unwrap(),
    ])
}

fn reads_device_data(command: Command) -> bool {
    !matches!(
        command,
        Command::Nop | Command::Apwr | Command::Fpwr | Command::Bwr | Command::Lwr
    )
}

#[derive(Default)]
struct Outcome {
    compared: usize,
    with_exclusions: usize,
    reasons: BTreeMap<&'static str, usize>,
    mismatches: Vec<String>,
}

fn compare_datagram(frame: usize, expected: &Datagram, got: &Datagram, outcome: &mut Outcome) {
    outcome.compared += 1;
    let header = |d: &Datagram| {
        (
            d.command,
            d.index,
            d.address,
            d.data.len(),
            d.circulating,
            d.irq,
        )
    };
    if header(expected) != header(got) || expected.wkc != got.wkc {
        outcome.mismatches.push(format!(
            "frame {frame}: {:?} idx {} adp {:#06x} ado {:#06x}: header/WKC expected {:?} wkc {}, got {:?} wkc {}",
            expected.command,
            expected.index,
            expected.adp(),
            expected.ado(),
            header(expected),
            expected.wkc,
            header(got),
            got.wkc
        ));
    }
    let mut excluded_here = false;
    for (offset, (want, have)) in expected.data.iter().zip(&got.data).enumerate() {
        // Only where a device answered: a datagram nobody counted carries the master's bytes.
        let excluded = (!expected.command.is_logical()
            && reads_device_data(expected.command)
            && expected.wkc > 0)
            .then(|| u32::from(expected.ado()) + offset as u32)
            .and_then(|register| {
                EXCLUSIONS.iter().find(|exclusion| {
                    let start = u32::from(exclusion.register);
                    register >= start && register < start + u32::from(exclusion.len)
                })
            });
        if let Some(exclusion) = excluded {
            if !excluded_here {
                excluded_here = true;
                *outcome.reasons.entry(exclusion.reason).or_default() += 1;
            }
            continue;
        }
        if want != have {
            outcome.mismatches.push(format!(
                "frame {frame}: {:?} idx {} adp {:#06x} ado {:#06x}: data expected {:02x?}, got {:02x?} (first difference at byte {offset})",
                expected.command,
                expected.index,
                expected.adp(),
                expected.ado(),
                expected.data,
                got.data
            ));
            break;
        }
    }
    if excluded_here {
        outcome.with_exclusions += 1;
    }
}

/// How much of a capture to replay, and which firmware timing to forgive.
#[derive(Clone, Copy, Default)]
struct Plan {
    /// Stop before the first frame that writes a mailbox (the rest needs the CoE server).
    until_first_mailbox: bool,
    /// The devices run firmware that answers AL requests after its own reaction time; the
    /// emulated firmware answers at once.
    firmware_al_timing: bool,
    /// The mailboxes are answered by [`CapturedMailbox`] stand-ins, at once, where the real
    /// firmware took its time and left stale bytes behind its replies.
    mailbox_stand_in: bool,
    /// Forgive 0x0502 bit 4 where the real device dropped it and the emulated one shows it.
    sii_bit4_dropped: bool,
}

const SII_BIT4_DROPPED: &str =
    "0x0502 bit 4 (undocumented): the real EL3004 dropped it after its firmware had the EEPROM";

const MAILBOX_REPLY_TIMING: &str =
    "SM1 status polled while the real firmware prepared its reply (the stand-in answers at once)";
const MAILBOX_READ_ACKNOWLEDGED: &str =
    "SM1 status after the master's read: the real firmware took the read event (bit 1 cleared, by the EL3004 with the buffer opened, bit 7)";
const MAILBOX_STALE_BYTES: &str =
    "SM1 bytes past the mailbox's length: stale memory of the real device";

/// Stands in for the CoE server: answers each request with the reply the real device gave to
/// it in the capture, and records requests that differ from the captured ones.
struct CapturedMailbox {
    exchanges: std::collections::VecDeque<(Vec<u8>, Vec<u8>)>,
    unexpected: std::sync::Arc<std::sync::Mutex<Vec<String>>>,
}

impl MailboxHandler for CapturedMailbox {
    fn on_mailbox(&mut self, request: &[u8]) -> Vec<Vec<u8>> {
        let Some((expected, reply)) = self.exchanges.pop_front() else {
            self.unexpected
                .lock()
                .unwrap()
                .push(format!("no captured exchange left for {request:02x?}"));
            return Vec::new();
        };
        if request != expected.as_slice() {
            self.unexpected
                .lock()
                .unwrap()
                .push(format!("request {request:02x?}, captured {expected:02x?}"));
        }
        vec![reply]
    }
}

/// The mailbox exchanges of `station` in a capture: each complete SM0 write and the next
/// SM1 read, both from the mailbox header on, as long as the header says.
fn captured_mailbox(
    name: &str,
    station: u16,
    unexpected: std::sync::Arc<std::sync::Mutex<Vec<String>>>,
) -> CapturedMailbox {
    let mailbox = |data: &[u8]| {
        let len = 6 + usize::from(u16::from_le_bytes([data[0], data[1]]));
        data[..len.min(data.len())].to_vec()
    };
    let mut exchanges = std::collections::VecDeque::new();
    let mut waiting: Option<Vec<u8>> = None;
    let (mut mailbox_out, mut mailbox_in) = (None, None);
    for (_, sent, returned) in read_capture(name) {
        let request = decode_frame(&sent).unwrap();
        let answer = decode_frame(&returned).unwrap();
        for (asked, answered) in request.datagrams.iter().zip(&answer.datagrams) {
            if asked.adp() != station || answered.wkc != 1 {
                continue;
            }
            let sm_start = |data: &[u8]| u16::from_le_bytes([data[0], data[1]]);
            match (asked.command, asked.ado()) {
                (Command::Fpwr, 0x0800) if asked.data.len() >= 16 => {
                    mailbox_out = Some(sm_start(&asked.data));
                    mailbox_in = Some(sm_start(&asked.data[8..]));
                }
                (Command::Fpwr, 0x0800) => mailbox_out = Some(sm_start(&asked.data)),
                (Command::Fpwr, 0x0808) => mailbox_in = Some(sm_start(&asked.data)),
                (Command::Fpwr, ado) if Some(ado) == mailbox_out => {
                    waiting = Some(mailbox(&asked.data));
                }
                (Command::Fprd, ado) if Some(ado) == mailbox_in => {
                    if let Some(request) = waiting.take() {
                        exchanges.push_back((request, mailbox(&answered.data)));
                    }
                }
                _ => {}
            }
        }
    }
    CapturedMailbox {
        exchanges,
        unexpected,
    }
}

const FIRMWARE_AL_TIMING: &str =
    "0x0130 polled while the real firmware had not yet acted on the AL request (the emulated one acts at once)";

fn writes_a_mailbox(frame: &[Datagram]) -> bool {
    frame
        .iter()
        .any(|datagram| datagram.command == Command::Fpwr && datagram.ado() >= 0x1000)
}

fn replay(name: &str, chain: Chain) -> Chain {
    replay_with(name, chain, Plan::default())
}

fn replay_with(name: &str, mut chain: Chain, plan: Plan) -> Chain {
    let mut outcome = Outcome::default();
    // Per station: the AL state the capture showed last, and the one requested since.
    let mut al_seen: BTreeMap<u16, u8> = BTreeMap::new();
    let mut al_requested: BTreeMap<u16, (u8, u8)> = BTreeMap::new();
    let mut frames = 0;
    for (frame, (now_ns, sent, returned)) in read_capture(name).into_iter().enumerate() {
        let request = decode_frame(&sent).expect("the captured request decodes");
        if plan.until_first_mailbox && writes_a_mailbox(&request.datagrams) {
            break;
        }
        frames += 1;
        let mut answer = sent.clone();
        chain
            .process_frame(&mut answer, now_ns)
            .unwrap_or_else(|error| panic!("{name} frame {frame}: {error}"));
        let expected = decode_frame(&returned).expect("the captured answer decodes");
        let got = decode_frame(&answer).expect("our answer decodes");
        if (expected.destination, expected.source) != (got.destination, got.source) {
            outcome.mismatches.push(format!(
                "frame {frame}: Ethernet addresses expected {:02x?} {:02x?}, got {:02x?} {:02x?}",
                expected.destination, expected.source, got.destination, got.source
            ));
        }
        assert_eq!(expected.datagrams.len(), got.datagrams.len());
        for (want, have) in expected.datagrams.iter().zip(&got.datagrams) {
            let station = want.adp();
            let is_al_status_read =
                want.command == Command::Fprd && want.ado() == 0x0130 && want.wkc == 1;
            if plan.firmware_al_timing && is_al_status_read && want.data != have.data {
                let transitional = al_requested.get(&station).is_some_and(|&(from, to)| {
                    want.data[0] & 0x0F == from && have.data[0] & 0x0F == to
                });
                if transitional {
                    outcome.compared += 1;
                    outcome.with_exclusions += 1;
                    *outcome.reasons.entry(FIRMWARE_AL_TIMING).or_default() += 1;
                    continue;
                }
            }
            if is_al_status_read {
                al_seen.insert(station, want.data[0] & 0x0F);
            }
            if want.command == Command::Fpwr && want.ado() == 0x0120 {
                let from = al_seen.get(&station).copied().unwrap_or(0x01);
                al_requested.insert(station, (from, want.data[0] & 0x0F));
            }
            let sii_bit4_only = want.command == Command::Fprd
                && want.ado() == 0x0502
                && want.data.len() == 2
                && want.data[0] | 0x10 == have.data[0]
                && want.data[1] == have.data[1]
                && want.data[0] != have.data[0];
            if plan.sii_bit4_dropped && sii_bit4_only {
                outcome.compared += 1;
                outcome.with_exclusions += 1;
                *outcome.reasons.entry(SII_BIT4_DROPPED).or_default() += 1;
                continue;
            }
            let mailbox_in = chain
                .devices()
                .iter()
                .find(|device| device.configured_address() == station)
                .and_then(|device| device.sync_manager(1))
                .filter(|_| {
                    plan.mailbox_stand_in && want.command == Command::Fprd && want.wkc == 1
                });
            if let Some(mailbox_in) = mailbox_in {
                if want.ado() == 0x080D && want.data != have.data {
                    let reason = match (want.data[0], have.data[0]) {
                        (real, ours) if real & 0x08 == 0 && ours & 0x08 != 0 => {
                            Some(MAILBOX_REPLY_TIMING)
                        }
                        (0x80 | 0x00, 0x02) => Some(MAILBOX_READ_ACKNOWLEDGED),
                        _ => None,
                    };
                    if let Some(reason) = reason {
                        outcome.compared += 1;
                        outcome.with_exclusions += 1;
                        *outcome.reasons.entry(reason).or_default() += 1;
                        continue;
                    }
                }
                if want.ado() == mailbox_in.start && want.data.len() >= 6 {
                    let len = 6 + usize::from(u16::from_le_bytes([want.data[0], want.data[1]]));
                    if len < want.data.len() {
                        let cut = |datagram: &Datagram| Datagram {
                            data: datagram.data[..len].to_vec(),
                            ..datagram.clone()
                        };
                        *outcome.reasons.entry(MAILBOX_STALE_BYTES).or_default() += 1;
                        outcome.with_exclusions += 1;
                        compare_datagram(frame * 2, &cut(want), &cut(have), &mut outcome);
                        continue;
                    }
                }
            }
            compare_datagram(frame * 2, want, have, &mut outcome);
        }
    }
    println!("{name}: replayed {frames} frames");
    let reasons: Vec<String> = outcome
        .reasons
        .iter()
        .map(|(reason, count)| format!("{reason}: {count}"))
        .collect();
    println!(
        "{name}: compared {} datagrams, excluded {} ({})",
        outcome.compared,
        outcome.with_exclusions,
        reasons.join("; ")
    );
    let shown: Vec<&String> = outcome.mismatches.iter().take(25).collect();
    assert!(
        outcome.mismatches.is_empty(),
        "{name}: {} mismatches, the first:\n{}",
        outcome.mismatches.len(),
        shown
            .iter()
            .map(|s| s.as_str())
            .collect::<Vec<_>>()
            .join("\n")
    );
    assert_eq!(chain.stats().malformed_frames, 0);
    chain
}

#[test]
fn ek1100_el2828_el2889_init_groups_op_and_cyclic_lrw() {
    let chain = replay("replay-ek1100-el2828-el2889.pcapng", ek1100_el2828_el2889());
    assert!(chain.devices()[2].outputs(0).is_some());
}

#[test]
fn ek1100_alias_written_into_the_eeprom() {
    let chain = replay("replay-ek1100-alias-address.pcapng", ek1100_el2828_el2889());
    let ek1100 = &chain.devices()[0];
    assert_eq!(
        ek1100.eeprom_words()[4],
        0x0000,
        "the capture writes 0xABCD, then 0 back"
    );
}

#[test]
fn dc_static_sync_and_sync0() {
    let chain = replay("replay-dc.pcapng", ek1100_el2828_el2889());
    let ek1100 = &chain.devices()[0];
    let sync0 = ek1100.sync0().expect("SYNC0 activated on the EK1100");
    assert_eq!(sync0.cycle_time_ns, 5_000_000);
}

#[test]
fn issue_255_init() {
    replay("replay-issue-255.pcapng", ek1100_el2828_el2889());
}

const UNTIL_FIRST_MAILBOX: Plan = Plan {
    until_first_mailbox: true,
    firmware_al_timing: true,
    mailbox_stand_in: false,
    sii_bit4_dropped: false,
};

/// Init, SII, DC receive times and INIT -> PRE-OP with the mailbox check of both devices; the
/// SDO configuration after it needs the CoE server.
#[test]
fn ek1914_el3004_configure_until_the_first_mailbox() {
    let name = "replay-ek1914-el3004-configure.pcapng";
    let chain = replay_with(name, ek1914_el3004(name), UNTIL_FIRST_MAILBOX);
    assert!(chain
        .devices()
        .iter()
        .all(|device| device.al_state() == AlState::PreOp));
}

/// The whole capture, with the CoE answers taken from the capture itself: this checks the
/// ESC's mailbox handshake (SM0 full, SM1 full and empty, WKCs, status bits) against the
/// real devices, not the CoE server, which is `coe.rs`'s to answer.
fn replay_with_captured_mailboxes(name: &str) -> Chain {
    replay_with_captured_mailboxes_and(name, false)
}

fn replay_with_captured_mailboxes_and(name: &str, sii_bit4_dropped: bool) -> Chain {
    let unexpected = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
    let mut chain = ek1914_el3004(name);
    for (position, device) in chain.devices_mut().iter_mut().enumerate() {
        let station = 0x1000 + position as u16;
        device.set_mailbox_handler(Box::new(captured_mailbox(
            name,
            station,
            unexpected.clone(),
        )));
    }
    let plan = Plan {
        firmware_al_timing: true,
        mailbox_stand_in: true,
        sii_bit4_dropped,
        ..Plan::default()
    };
    let chain = replay_with(name, chain, plan);
    let unexpected = unexpected.lock().unwrap();
    assert!(unexpected.is_empty(), "{name}: {unexpected:?}");
    chain
}

#[test]
fn ek1914_el3004_configure_with_captured_mailboxes() {
    let chain = replay_with_captured_mailboxes("replay-ek1914-el3004-configure.pcapng");
    assert!(chain.devices()[1].counters().mailbox_requests > 0);
}

#[test]
fn ek1914_el3004_mailbox_until_the_first_mailbox() {
    let name = "replay-ek1914-el3004-mailbox.pcapng";
    replay_with(name, ek1914_el3004(name), UNTIL_FIRST_MAILBOX);
}

#[test]
fn ek1914_segmented_upload_until_the_first_mailbox() {
    let name = "replay-ek1914-segmented-upload.pcapng";
    replay_with(name, ek1914_el3004(name), UNTIL_FIRST_MAILBOX);
}

#[test]
fn ek1914_no_complete_access_until_the_first_mailbox() {
    let name = "replay-ek1914-no-complete-access.pcapng";
    replay_with(name, ek1914_el3004(name), UNTIL_FIRST_MAILBOX);
}

#[test]
fn ek1914_el3004_mailbox_with_captured_mailboxes() {
    replay_with_captured_mailboxes("replay-ek1914-el3004-mailbox.pcapng");
}

#[test]
fn ek1914_segmented_upload_with_captured_mailboxes() {
    replay_with_captured_mailboxes("replay-ek1914-segmented-upload.pcapng");
}

#[test]
fn ek1914_no_complete_access_with_captured_mailboxes() {
    replay_with_captured_mailboxes_and("replay-ek1914-no-complete-access.pcapng", true);
}
