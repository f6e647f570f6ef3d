//! Replays of real buses: every frame ethercrab sent in `/work/shared/ethercat/captures` goes
//! through an emulated chain built like the captured bus, and the answer must equal the frame
//! the real devices returned, datagram by datagram (command, index, address, data, WKC).
//!
//! Bytes that only the real devices' clocks decide are excluded by name (see [`EXCLUSIONS`])
//! and counted; everything else, including every working counter, must match.

use std::collections::BTreeMap;
use std::fs::File;

use flexaxis_esc::frame::{decode_frame, Command, Datagram};
use flexaxis_esc::sii::SiiImage;
use flexaxis_esc::{Chain, DcUnit, DeviceDescription, EscIdentity, SubDevice};
use pcap_file::pcapng::{Block, PcapNgReader};

const CAPTURES: &str = "/work/shared/ethercat/captures";
const EEPROMS: &str = "/work/shared/ethercat/eeprom";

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
    let path = format!("{CAPTURES}/{name}");
    let file = File::open(&path).unwrap_or_else(|error| panic!("{path}: {error}"));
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
    let path = format!("{EEPROMS}/{name}");
    SiiImage::from_bytes(&std::fs::read(&path).unwrap_or_else(|error| panic!("{path}: {error}")))
}

/// The bus of the EK1100/EL2828/EL2889 captures. The SII images are the devices' own; the
/// identity registers follow the captured answers: FMMU and SM counts from which BWRs to
/// 0x0600-0x06F0 and 0x0800-0x0878 each device counted, features from FPRD 0x0008, DL status
/// bit 1 from FPRD 0x0110, 0x0502 bit 4 from FPRD 0x0502; the EL2828 never answers at
/// 0x0910-0x09FF (FPRD 0x0918 and FPWR 0x0920/0x0928/0x0981 have WKC 0), so it has receive
/// times only. The ESC types are not read one by one in the captures: BRD 0x0000 ORs them to
/// 0x13, which ET1100 (0x11) for the EK1100 and ET1200 (0x12) for the terminals give.
fn ek1100_el2828_el2889() -> Chain {
    let ek1100 = DeviceDescription {
        identity: EscIdentity {
            esc_type: 0x11,
            fmmu_count: 8,
            sync_manager_count: 8,
            features: 0x00FC,
            pdi_watchdog_reloaded: false,
            ..EscIdentity::default()
        },
        local_clock_origin_ns: 3_000_000_000_000,
        ..DeviceDescription::default()
    };
    let el2828 = DeviceDescription {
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
        ..DeviceDescription::default()
    };
    let el2889 = DeviceDescription {
        identity: EscIdentity {
            esc_type: 0x12,
            fmmu_count: 3,
            sync_manager_count: 4,
            features: 0x00FC,
            pdi_watchdog_reloaded: true,
            ..EscIdentity::default()
        },
        local_clock_origin_ns: 7_000_000_000_000,
        ..DeviceDescription::default()
    };
    Chain::new(vec![
        SubDevice::new(&sii("ek1100.hex"), ek1100).unwrap(),
        SubDevice::new(&sii("el2828.hex"), el2828).unwrap(),
        SubDevice::new(&sii("el2889.hex"), el2889).unwrap(),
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
        let excluded = (!expected.command.is_logical() && reads_device_data(expected.command))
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

fn replay(name: &str, mut chain: Chain) -> Chain {
    let mut outcome = Outcome::default();
    for (frame, (now_ns, sent, returned)) in read_capture(name).into_iter().enumerate() {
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
            compare_datagram(frame * 2, want, have, &mut outcome);
        }
    }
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
