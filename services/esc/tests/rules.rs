//! The ESC's rules one by one, through the wire as a master sees them: working counters per
//! command, auto-increment addressing, AL refusals with their codes, the SII read sequence,
//! FMMU bit mapping, the mailbox's full/empty handshake, the sync-manager watchdog on the
//! argument clock, distributed clocks, and refused frames.

use std::sync::{Arc, Mutex};

use flexaxis_esc::eeprom::configuration_checksum;
use flexaxis_esc::frame::{decode_frame, encode_frame, Command, Datagram};
use flexaxis_esc::sii::SiiImage;
use flexaxis_esc::{
    AlBehaviour, AlState, AlStatusCode, Chain, EscDescription, FrameError, MailboxHandler,
    ProcessDataDirection, ProcessDataSm, SubDevice,
};
use proptest::prelude::*;

const MASTER: [u8; 6] = [0x10; 6];
const BROADCAST: [u8; 6] = [0xFF; 6];
const MAILBOX_OUT: u16 = 0x1000;
const MAILBOX_IN: u16 = 0x1080;
const MAILBOX_LEN: u16 = 0x80;
const OUTPUTS: u16 = 0x1100;
const INPUTS: u16 = 0x1180;
const T0: u64 = 1_000_000_000;

/// A drive-like SII: no device emulation (word 0 bit 8 clear), a 128-byte standard mailbox.
fn drive_sii() -> SiiImage {
    let mut words = vec![0u16; 0x40];
    words[4] = 0x0000;
    words[0x18] = MAILBOX_OUT;
    words[0x19] = MAILBOX_LEN;
    words[0x1A] = MAILBOX_IN;
    words[0x1B] = MAILBOX_LEN;
    words[0x08] = 0x0002;
    words[0x0A] = 0x1234;
    words[0x0B] = 0x5678;
    words[7] = u16::from(configuration_checksum(&words));
    SiiImage::from_words(words)
}

fn drive_description() -> EscDescription {
    EscDescription {
        process_data: vec![
            ProcessDataSm {
                sm: 2,
                direction: ProcessDataDirection::Outputs,
                length: 4,
            },
            ProcessDataSm {
                sm: 3,
                direction: ProcessDataDirection::Inputs,
                length: 6,
            },
        ],
        ..EscDescription::default()
    }
}

fn drives(count: usize) -> Chain {
    Chain::new(
        (0..count)
            .map(|_| SubDevice::new(&drive_sii(), drive_description()).unwrap())
            .collect(),
    )
}

/// Sends one frame and returns the datagrams as they came back.
fn send(chain: &mut Chain, now_ns: u64, datagrams: Vec<Datagram>) -> Vec<Datagram> {
    let mut frame = encode_frame(BROADCAST, MASTER, &datagrams).unwrap();
    chain.process_frame(&mut frame, now_ns).unwrap();
    let decoded = decode_frame(&frame).unwrap();
    assert_eq!(decoded.source[0], MASTER[0] | 0x02, "returned source MAC");
    decoded.datagrams
}

fn one(chain: &mut Chain, now_ns: u64, datagram: Datagram) -> Datagram {
    send(chain, now_ns, vec![datagram]).remove(0)
}

fn fprd(station: u16, register: u16, len: usize) -> Datagram {
    Datagram::physical(Command::Fprd, 0, station, register, vec![0; len])
}

fn fpwr(station: u16, register: u16, data: &[u8]) -> Datagram {
    Datagram::physical(Command::Fpwr, 0, station, register, data.to_vec())
}

fn sm_registers(start: u16, len: u16, control: u8, enable: u8) -> Vec<u8> {
    let mut bytes = Vec::new();
    bytes.extend_from_slice(&start.to_le_bytes());
    bytes.extend_from_slice(&len.to_le_bytes());
    bytes.extend_from_slice(&[control, 0, enable, 0]);
    bytes
}

fn fmmu_registers(
    logical: u32,
    len: u16,
    bits: (u8, u8),
    physical: u16,
    physical_bit: u8,
    kind: u8,
) -> Vec<u8> {
    let mut bytes = Vec::new();
    bytes.extend_from_slice(&logical.to_le_bytes());
    bytes.extend_from_slice(&len.to_le_bytes());
    bytes.extend_from_slice(&[bits.0, bits.1]);
    bytes.extend_from_slice(&physical.to_le_bytes());
    bytes.extend_from_slice(&[physical_bit, kind, 1, 0, 0, 0]);
    bytes
}

/// Station addresses 0x1000 + position, as a master assigns them.
fn address_all(chain: &mut Chain, now_ns: u64) {
    for position in 0..chain.devices().len() as u16 {
        let station = 0x1000 + position;
        let reply = one(
            chain,
            now_ns,
            Datagram::physical(
                Command::Apwr,
                0,
                position.wrapping_neg(),
                0x0010,
                station.to_le_bytes().to_vec(),
            ),
        );
        assert_eq!(reply.wkc, 1);
    }
}

fn al_status(chain: &mut Chain, now_ns: u64, station: u16) -> (u16, u16) {
    let status = one(chain, now_ns, fprd(station, 0x0130, 6));
    (
        u16::from_le_bytes([status.data[0], status.data[1]]),
        u16::from_le_bytes([status.data[4], status.data[5]]),
    )
}

fn request_state(chain: &mut Chain, now_ns: u64, station: u16, control: u16) -> (u16, u16) {
    assert_eq!(
        one(chain, now_ns, fpwr(station, 0x0120, &control.to_le_bytes())).wkc,
        1
    );
    al_status(chain, now_ns, station)
}

fn configure_mailbox(chain: &mut Chain, now_ns: u64, station: u16) {
    let sm0 = sm_registers(MAILBOX_OUT, MAILBOX_LEN, 0x26, 1);
    let sm1 = sm_registers(MAILBOX_IN, MAILBOX_LEN, 0x22, 1);
    assert_eq!(
        one(chain, now_ns, fpwr(station, 0x0800, &[sm0, sm1].concat())).wkc,
        1
    );
}

fn configure_process_data(
    chain: &mut Chain,
    now_ns: u64,
    station: u16,
    output_len: u16,
    input_len: u16,
) {
    let sm2 = sm_registers(OUTPUTS, output_len, 0x64, 1);
    let sm3 = sm_registers(INPUTS, input_len, 0x20, 1);
    assert_eq!(
        one(chain, now_ns, fpwr(station, 0x0810, &[sm2, sm3].concat())).wkc,
        1
    );
}

/// One drive in OP with outputs at logical 0 (4 bytes) and inputs at logical 4 (6 bytes).
fn drive_in_op(now_ns: u64) -> Chain {
    let mut chain = drives(1);
    address_all(&mut chain, now_ns);
    configure_mailbox(&mut chain, now_ns, 0x1000);
    assert_eq!(request_state(&mut chain, now_ns, 0x1000, 0x02), (0x02, 0));
    configure_process_data(&mut chain, now_ns, 0x1000, 4, 6);
    let fmmus = [
        fmmu_registers(0, 4, (0, 7), OUTPUTS, 0, 0x02),
        fmmu_registers(4, 6, (0, 7), INPUTS, 0, 0x01),
    ]
    .concat();
    assert_eq!(one(&mut chain, now_ns, fpwr(0x1000, 0x0600, &fmmus)).wkc, 1);
    assert_eq!(request_state(&mut chain, now_ns, 0x1000, 0x04), (0x04, 0));
    assert_eq!(request_state(&mut chain, now_ns, 0x1000, 0x08), (0x08, 0));
    chain
}

#[test]
fn working_counter_per_command() {
    let mut chain = drives(3);
    address_all(&mut chain, T0);
    let station_write = |command| Datagram::physical(command, 0, 0x1001, 0x0010, vec![0x01, 0x10]);
    assert_eq!(one(&mut chain, T0, fprd(0x1001, 0x0130, 2)).wkc, 1);
    assert_eq!(one(&mut chain, T0, station_write(Command::Fpwr)).wkc, 1);
    assert_eq!(one(&mut chain, T0, station_write(Command::Fprw)).wkc, 3);
    assert_eq!(
        one(&mut chain, T0, fprd(0x2000, 0x0130, 2)).wkc,
        0,
        "nobody has 0x2000"
    );
    assert_eq!(
        one(&mut chain, T0, fprd(0x1001, 0x0E00, 2)).wkc,
        0,
        "0x0E00 is not implemented"
    );
    assert_eq!(
        one(&mut chain, T0, fpwr(0x1001, 0x0130, &[8, 0])).wkc,
        0,
        "AL status is read-only"
    );
    let aprd = Datagram::physical(Command::Aprd, 0, 0xFFFF, 0x0130, vec![0; 2]);
    assert_eq!(one(&mut chain, T0, aprd).wkc, 1);
    let aprw = Datagram::physical(Command::Aprw, 0, 0xFFFE, 0x0010, vec![0x02, 0x10]);
    assert_eq!(one(&mut chain, T0, aprw).wkc, 3);
    let brd = Datagram::physical(Command::Brd, 0, 0, 0x0130, vec![0; 2]);
    assert_eq!(one(&mut chain, T0, brd).wkc, 3);
    let bwr = Datagram::physical(Command::Bwr, 0, 0, 0x0400, vec![0xC2, 0x09]);
    assert_eq!(one(&mut chain, T0, bwr).wkc, 3);
    let brw = Datagram::physical(Command::Brw, 0, 0, 0x0400, vec![0xC2, 0x09]);
    assert_eq!(one(&mut chain, T0, brw).wkc, 9);
    let frmw = Datagram::physical(Command::Frmw, 0, 0x1000, 0x0910, vec![0; 8]);
    assert_eq!(one(&mut chain, T0, frmw).wkc, 3, "one reads, two write");
    let armw = Datagram::physical(Command::Armw, 0, 0, 0x0910, vec![0; 8]);
    assert_eq!(one(&mut chain, T0, armw).wkc, 3);
}

#[test]
fn logical_working_counters_per_device_and_mapping() {
    let mut chain = drive_in_op(T0);
    let lrw = Datagram::logical(Command::Lrw, 0, 0, vec![1, 2, 3, 4, 0, 0, 0, 0, 0, 0]);
    assert_eq!(one(&mut chain, T0, lrw).wkc, 3, "read +1, write +2");
    let lwr = Datagram::logical(Command::Lwr, 0, 0, vec![1, 2, 3, 4]);
    assert_eq!(one(&mut chain, T0, lwr).wkc, 1);
    let lrd = Datagram::logical(Command::Lrd, 0, 0, vec![0; 10]);
    assert_eq!(one(&mut chain, T0, lrd).wkc, 1);
    let lrd_outputs_only = Datagram::logical(Command::Lrd, 0, 0, vec![0; 4]);
    assert_eq!(
        one(&mut chain, T0, lrd_outputs_only).wkc,
        0,
        "no read FMMU there"
    );
    let elsewhere = Datagram::logical(Command::Lrw, 0, 0x100, vec![0; 4]);
    assert_eq!(one(&mut chain, T0, elsewhere).wkc, 0);
}

#[test]
fn auto_increment_addresses_the_device_where_adp_reaches_zero() {
    let mut chain = drives(3);
    let reply = one(
        &mut chain,
        T0,
        Datagram::physical(Command::Apwr, 0, 0xFFFE, 0x0010, vec![0x34, 0x12]),
    );
    assert_eq!(reply.wkc, 1);
    assert_eq!(reply.adp(), 0x0001, "every device increments ADP");
    let addresses: Vec<u16> = chain
        .devices()
        .iter()
        .map(SubDevice::configured_address)
        .collect();
    assert_eq!(addresses, vec![0, 0, 0x1234]);
    let past_the_end = one(
        &mut chain,
        T0,
        Datagram::physical(Command::Aprd, 0, 0xFFFD, 0x0010, vec![0; 2]),
    );
    assert_eq!((past_the_end.wkc, past_the_end.adp()), (0, 0x0000));
    let brd = one(
        &mut chain,
        T0,
        Datagram::physical(Command::Brd, 0, 0, 0x0010, vec![0; 2]),
    );
    assert_eq!(
        (brd.adp(), brd.data.as_slice()),
        (3, &[0x34, 0x12][..]),
        "BRD ORs"
    );
}

#[test]
fn station_alias_answers_only_when_enabled() {
    let mut words = drive_sii().words().to_vec();
    words[4] = 0x0BAD;
    words[7] = u16::from(configuration_checksum(&words));
    let device = SubDevice::new(&SiiImage::from_words(words), drive_description()).unwrap();
    assert_eq!(device.station_alias(), 0x0BAD);
    let mut chain = Chain::new(vec![device]);
    assert_eq!(one(&mut chain, T0, fprd(0x0BAD, 0x0130, 2)).wkc, 0);
    let enable_alias = Datagram::physical(Command::Bwr, 0, 0, 0x0100, vec![0, 0, 0, 1]);
    assert_eq!(one(&mut chain, T0, enable_alias).wkc, 1);
    assert_eq!(one(&mut chain, T0, fprd(0x0BAD, 0x0130, 2)).wkc, 1);
}

#[test]
fn al_refusals_carry_their_status_codes() {
    let mut chain = drives(1);
    address_all(&mut chain, T0);
    assert_eq!(al_status(&mut chain, T0, 0x1000), (0x01, 0));
    assert_eq!(
        request_state(&mut chain, T0, 0x1000, 0x04),
        (0x11, 0x0011),
        "INIT -> SAFE-OP"
    );
    assert_eq!(
        request_state(&mut chain, T0, 0x1000, 0x02),
        (0x11, 0x0011),
        "no ack: upward ignored"
    );
    assert_eq!(
        request_state(&mut chain, T0, 0x1000, 0x11),
        (0x01, 0),
        "acknowledged"
    );
    assert_eq!(
        request_state(&mut chain, T0, 0x1000, 0x15),
        (0x11, 0x0012),
        "unknown state 5"
    );
    assert_eq!(
        request_state(&mut chain, T0, 0x1000, 0x12),
        (0x11, 0x0016),
        "PRE-OP without mailbox"
    );
    assert_eq!(
        request_state(&mut chain, T0, 0x1000, 0x13),
        (0x11, 0x0013),
        "no bootstrap mailbox"
    );
    configure_mailbox(&mut chain, T0, 0x1000);
    assert_eq!(request_state(&mut chain, T0, 0x1000, 0x12), (0x02, 0));
    assert_eq!(
        request_state(&mut chain, T0, 0x1000, 0x08),
        (0x12, 0x0011),
        "PRE-OP -> OP"
    );
    assert_eq!(request_state(&mut chain, T0, 0x1000, 0x12), (0x02, 0));
    configure_process_data(&mut chain, T0, 0x1000, 2, 6);
    assert_eq!(
        request_state(&mut chain, T0, 0x1000, 0x04),
        (0x12, 0x001D),
        "outputs 2 bytes, 4 expected"
    );
    configure_process_data(&mut chain, T0, 0x1000, 4, 5);
    assert_eq!(
        request_state(&mut chain, T0, 0x1000, 0x14),
        (0x12, 0x001E),
        "inputs 5 bytes, 6 expected"
    );
    configure_process_data(&mut chain, T0, 0x1000, 4, 6);
    assert_eq!(request_state(&mut chain, T0, 0x1000, 0x14), (0x04, 0));
    assert_eq!(request_state(&mut chain, T0, 0x1000, 0x08), (0x08, 0));
    assert_eq!(chain.devices()[0].al_state(), AlState::Op);
    assert_eq!(
        request_state(&mut chain, T0, 0x1000, 0x01),
        (0x01, 0),
        "down to INIT from OP"
    );
}

#[test]
fn a_firmware_with_a_response_delay_answers_later() {
    let description = EscDescription {
        al_behaviour: Some(AlBehaviour::Application {
            response_delay_ns: 1_000_000,
        }),
        ..drive_description()
    };
    let mut chain = Chain::new(vec![SubDevice::new(&drive_sii(), description).unwrap()]);
    address_all(&mut chain, T0);
    configure_mailbox(&mut chain, T0, 0x1000);
    assert_eq!(request_state(&mut chain, T0, 0x1000, 0x02), (0x01, 0));
    assert_eq!(al_status(&mut chain, T0 + 999_999, 0x1000), (0x01, 0));
    assert_eq!(al_status(&mut chain, T0 + 1_000_000, 0x1000), (0x02, 0));
}

#[test]
fn device_emulation_mirrors_al_control() {
    let mut words = drive_sii().words().to_vec();
    words[0] = 0x0100;
    words[7] = u16::from(configuration_checksum(&words));
    let device = SubDevice::new(&SiiImage::from_words(words), EscDescription::default()).unwrap();
    assert_eq!(device.al_behaviour(), AlBehaviour::DeviceEmulation);
    let mut chain = Chain::new(vec![device]);
    address_all(&mut chain, T0);
    assert_eq!(request_state(&mut chain, T0, 0x1000, 0x11), (0x11, 0));
    assert_eq!(
        request_state(&mut chain, T0, 0x1000, 0x08),
        (0x08, 0),
        "no checks"
    );
}

#[test]
fn sii_read_sequence_through_the_registers() {
    let mut chain = drives(1);
    address_all(&mut chain, T0);
    assert_eq!(
        one(&mut chain, T0, fprd(0x1000, 0x0502, 2)).data,
        vec![0x40, 0x00]
    );
    let read_word_8 = [0x00, 0x01, 0x08, 0x00, 0x00, 0x00];
    assert_eq!(
        one(&mut chain, T0, fpwr(0x1000, 0x0502, &read_word_8)).wkc,
        1
    );
    let busy_for = EscDescription::default().sii_timing.read_busy_ns;
    assert_eq!(
        one(&mut chain, T0 + busy_for - 1, fprd(0x1000, 0x0502, 2)).data,
        vec![0x40, 0x81]
    );
    assert_eq!(
        one(&mut chain, T0 + busy_for, fprd(0x1000, 0x0502, 2)).data,
        vec![0x40, 0x00]
    );
    let data = one(&mut chain, T0 + busy_for, fprd(0x1000, 0x0508, 8));
    assert_eq!(
        data.data,
        vec![0x02, 0x00, 0x00, 0x00, 0x34, 0x12, 0x78, 0x56]
    );
    let write_without_enable = [0x00, 0x02, 0x04, 0x00, 0x00, 0x00];
    one(
        &mut chain,
        T0 + busy_for,
        fpwr(0x1000, 0x0502, &write_without_enable),
    );
    assert_eq!(
        one(&mut chain, T0 + busy_for, fprd(0x1000, 0x0502, 2)).data,
        vec![0x40, 0x40],
        "write error"
    );
}

#[test]
fn fmmu_maps_bits_with_offsets() {
    let mut chain = drive_in_op(T0);
    // Logical 0x20 bits 2..=4 onto physical 0x0F10 (general purpose outputs) bits 5..=7.
    let fmmu = fmmu_registers(0x20, 1, (2, 4), 0x0F10, 5, 0x03);
    assert_eq!(one(&mut chain, T0, fpwr(0x1000, 0x0620, &fmmu)).wkc, 1);
    let written = one(
        &mut chain,
        T0,
        Datagram::logical(Command::Lwr, 0, 0x20, vec![0b0001_0100]),
    );
    assert_eq!(written.wkc, 1);
    assert_eq!(chain.devices()[0].memory()[0x0F10], 0b1010_0000);
    let read = one(
        &mut chain,
        T0,
        Datagram::logical(Command::Lrd, 0, 0x1F, vec![0xFF, 0b1110_0011]),
    );
    assert_eq!(read.wkc, 1);
    assert_eq!(
        read.data,
        vec![0xFF, 0b1111_0111],
        "only bits 2..=4 of 0x20 replaced"
    );
}

#[test]
fn process_image_between_frames() {
    let mut chain = drive_in_op(T0);
    assert!(!chain.devices()[0].outputs_valid(), "no outputs yet");
    chain.devices_mut()[0]
        .inputs_mut(3)
        .unwrap()
        .copy_from_slice(&[9, 8, 7, 6, 5, 4]);
    let lrw = one(
        &mut chain,
        T0,
        Datagram::logical(Command::Lrw, 0, 0, vec![1, 2, 3, 4, 0, 0, 0, 0, 0, 0]),
    );
    assert_eq!(lrw.data, vec![1, 2, 3, 4, 9, 8, 7, 6, 5, 4]);
    let drive = &chain.devices()[0];
    assert_eq!(drive.outputs(2), Some(&[1, 2, 3, 4][..]));
    assert!(drive.outputs_valid());
    assert_eq!(drive.outputs(3), None, "SM3 is an input");
    assert!(
        chain.devices_mut()[0].inputs_mut(2).is_none(),
        "SM2 is an output"
    );
    let partial = one(
        &mut chain,
        T0,
        Datagram::logical(Command::Lwr, 0, 0, vec![5, 5]),
    );
    assert_eq!(partial.wkc, 1);
    assert_eq!(
        chain.devices()[0].outputs(2),
        Some(&[1, 2, 3, 4][..]),
        "an incomplete buffer is not seen"
    );
}

#[test]
fn process_data_channels_stay_closed_before_safe_op() {
    let mut chain = drives(1);
    address_all(&mut chain, T0);
    configure_mailbox(&mut chain, T0, 0x1000);
    request_state(&mut chain, T0, 0x1000, 0x02);
    configure_process_data(&mut chain, T0, 0x1000, 4, 6);
    assert_eq!(
        one(&mut chain, T0, fpwr(0x1000, OUTPUTS, &[1, 2, 3, 4])).wkc,
        0
    );
    assert_eq!(
        one(&mut chain, T0, fprd(0x1000, 0x0817, 1)).data,
        vec![0x01],
        "PDI deactivated SM2"
    );
    request_state(&mut chain, T0, 0x1000, 0x04);
    assert_eq!(
        one(&mut chain, T0, fpwr(0x1000, OUTPUTS, &[1, 2, 3, 4])).wkc,
        1
    );
}

/// Answers each request with its own bytes reversed, twice, and records what it got.
struct Echo(Arc<Mutex<Vec<Vec<u8>>>>);

impl MailboxHandler for Echo {
    fn on_mailbox(&mut self, request: &[u8]) -> Vec<Vec<u8>> {
        self.0.lock().unwrap().push(request.to_vec());
        let reversed: Vec<u8> = request.iter().rev().copied().collect();
        vec![reversed.clone(), reversed]
    }
}

fn mailbox_request(payload: &[u8]) -> Vec<u8> {
    let mut mailbox = vec![0u8; usize::from(MAILBOX_LEN)];
    mailbox[0..2].copy_from_slice(&(payload.len() as u16).to_le_bytes());
    mailbox[5] = 0x13;
    mailbox[6..6 + payload.len()].copy_from_slice(payload);
    mailbox
}

#[test]
fn mailbox_full_and_empty_handshake() {
    let received = Arc::new(Mutex::new(Vec::new()));
    let device = SubDevice::new(&drive_sii(), drive_description())
        .unwrap()
        .with_mailbox_handler(Box::new(Echo(received.clone())));
    let mut chain = Chain::new(vec![device]);
    address_all(&mut chain, T0);
    configure_mailbox(&mut chain, T0, 0x1000);
    let request = mailbox_request(&[0xAA, 0xBB]);
    assert_eq!(
        one(&mut chain, T0, fpwr(0x1000, MAILBOX_OUT, &request)).wkc,
        0,
        "closed in INIT"
    );
    request_state(&mut chain, T0, 0x1000, 0x02);
    assert_eq!(
        one(&mut chain, T0, fprd(0x1000, 0x080D, 1)).data,
        vec![0x00],
        "SM1 empty"
    );
    assert_eq!(
        one(&mut chain, T0, fprd(0x1000, MAILBOX_IN, 128)).wkc,
        0,
        "empty mailbox: no WKC"
    );
    let both = send(
        &mut chain,
        T0,
        vec![
            fpwr(0x1000, MAILBOX_OUT, &request),
            fpwr(0x1000, MAILBOX_OUT, &request),
        ],
    );
    assert_eq!(
        (both[0].wkc, both[1].wkc),
        (1, 0),
        "the second write found the mailbox full"
    );
    assert_eq!(
        received.lock().unwrap().as_slice(),
        &[request[..8].to_vec()],
        "from the header on"
    );
    let expected_reply: Vec<u8> = request[..8].iter().rev().copied().chain([0; 120]).collect();
    assert_eq!(
        one(&mut chain, T0, fprd(0x1000, 0x0805, 1)).data,
        vec![0x02],
        "SM0 read by the firmware"
    );
    assert_eq!(
        one(&mut chain, T0, fprd(0x1000, 0x080D, 1)).data,
        vec![0x09],
        "SM1 written by the firmware, full"
    );
    let first = one(&mut chain, T0, fprd(0x1000, MAILBOX_IN, 128));
    assert_eq!((first.wkc, &first.data), (1, &expected_reply));
    let second = one(&mut chain, T0, fprd(0x1000, MAILBOX_IN, 128));
    assert_eq!(
        (second.wkc, &second.data),
        (1, &expected_reply),
        "the queued second reply"
    );
    assert_eq!(
        one(&mut chain, T0, fprd(0x1000, 0x080D, 1)).data,
        vec![0x02],
        "read by the master, empty"
    );
    let repeat = Datagram::physical(Command::Fpwr, 0, 0x1000, 0x080E, vec![0x03]);
    assert_eq!(one(&mut chain, T0, repeat).wkc, 1);
    assert_eq!(
        one(&mut chain, T0, fprd(0x1000, 0x080D, 3)).data,
        vec![0x09, 0x03, 0x02],
        "repeated, acked"
    );
    assert_eq!(
        one(&mut chain, T0, fprd(0x1000, MAILBOX_IN, 128)).data,
        expected_reply
    );
    assert_eq!(chain.devices()[0].counters().mailbox_replies, 2);
}

#[test]
fn watchdog_fires_after_its_time_and_not_before() {
    let mut chain = drive_in_op(T0);
    let watchdog = chain.devices()[0].watchdog_time_ns();
    assert_eq!(watchdog, 100_000_000, "reset values: 1000 x 100 us");
    let outputs = || Datagram::logical(Command::Lwr, 0, 0, vec![1, 2, 3, 4]);
    let written_at = T0 + 1_000;
    assert_eq!(one(&mut chain, written_at, outputs()).wkc, 1);
    chain.poll(written_at + watchdog);
    assert_eq!(chain.devices()[0].al_state(), AlState::Op);
    assert!(chain.devices()[0].outputs_valid());
    chain.poll(written_at + watchdog + 1);
    let drive = &chain.devices()[0];
    assert_eq!(drive.al_state(), AlState::SafeOp);
    assert!(drive.al_error());
    assert_eq!(drive.al_status_code(), AlStatusCode::SYNC_MANAGER_WATCHDOG);
    assert!(!drive.outputs_valid());
    let now = written_at + watchdog + 2;
    assert_eq!(al_status(&mut chain, now, 0x1000), (0x14, 0x001B));
    let status = one(&mut chain, now, fprd(0x1000, 0x0440, 3));
    assert_eq!(status.data, vec![0x00, 0x00, 0x01], "expired, counted once");
    assert_eq!(
        request_state(&mut chain, now, 0x1000, 0x18),
        (0x08, 0),
        "acknowledged back to OP"
    );
    assert!(!chain.devices()[0].outputs_valid(), "no fresh outputs yet");
    one(&mut chain, now, outputs());
    assert!(chain.devices()[0].outputs_valid());
}

#[test]
fn watchdog_time_follows_divider_and_time_registers() {
    let mut chain = drive_in_op(T0);
    let divider = 98u16; // (98 + 2) * 40 ns = 4 us per tick
    one(&mut chain, T0, fpwr(0x1000, 0x0400, &divider.to_le_bytes()));
    one(&mut chain, T0, fpwr(0x1000, 0x0420, &250u16.to_le_bytes()));
    assert_eq!(chain.devices()[0].watchdog_time_ns(), 1_000_000);
    one(
        &mut chain,
        T0,
        Datagram::logical(Command::Lwr, 0, 0, vec![0; 4]),
    );
    chain.poll(T0 + 1_000_000);
    assert_eq!(chain.devices()[0].al_state(), AlState::Op);
    chain.poll(T0 + 1_000_001);
    assert_eq!(chain.devices()[0].al_state(), AlState::SafeOp);
}

#[test]
fn dc_receive_times_and_drift_compensation() {
    let mut chain = drives(3).with_hop_delay_ns(100);
    address_all(&mut chain, T0);
    let latch = Datagram::physical(Command::Bwr, 0, 0, 0x0900, vec![0; 4]);
    assert_eq!(one(&mut chain, T0, latch).wkc, 3);
    let times: Vec<(u32, u32, u64)> = (0..3)
        .map(|position| {
            let ports = one(&mut chain, T0, fprd(0x1000 + position, 0x0900, 8)).data;
            let unit = one(&mut chain, T0, fprd(0x1000 + position, 0x0918, 8)).data;
            (
                u32::from_le_bytes(ports[0..4].try_into().unwrap()),
                u32::from_le_bytes(ports[4..8].try_into().unwrap()),
                u64::from_le_bytes(unit.try_into().unwrap()),
            )
        })
        .collect();
    assert_eq!(
        times[0].1 - times[0].0,
        400,
        "port 1 sees the frame back after 2 x 2 hops"
    );
    assert_eq!(times[1].1 - times[1].0, 200);
    assert_eq!(
        times[2].1,
        u32::from_le_bytes(*b"hoff"),
        "last device: port 1 never latched"
    );
    assert_eq!(times[0].2 as u32, times[0].0);
    let frmw = Datagram::physical(Command::Frmw, 0, 0x1000, 0x0910, vec![0; 8]);
    for cycle in 0..200u64 {
        one(&mut chain, T0 + cycle * 1_000_000, frmw.clone());
    }
    let difference = one(&mut chain, T0, fprd(0x1002, 0x092C, 4)).data;
    let magnitude = u32::from_le_bytes(difference.try_into().unwrap()) & 0x7FFF_FFFF;
    assert!(
        magnitude <= 200,
        "|difference| {magnitude} ns after 200 compensation writes, 2 hops"
    );
}

#[test]
fn malformed_frames_are_refused_and_counted() {
    let mut chain = drives(1);
    let mut frame = encode_frame(BROADCAST, MASTER, &[fprd(0x1000, 0x0130, 2)]).unwrap();
    frame[12] = 0x08;
    let untouched = frame.clone();
    assert!(matches!(
        chain.process_frame(&mut frame, T0),
        Err(FrameError::NotEthercat { found: 0x08a4, .. })
    ));
    assert_eq!(frame, untouched);
    assert_eq!(chain.stats().malformed_frames, 1);
    assert_eq!(chain.stats().frames, 0);
}

fn arbitrary_datagram() -> impl Strategy<Value = Datagram> {
    (
        0u8..=14,
        any::<u16>(),
        prop_oneof![0u16..0x1200, any::<u16>()],
        proptest::collection::vec(any::<u8>(), 0..80),
    )
        .prop_map(|(command, adp, ado, data)| {
            Datagram::physical(Command::from_u8(command).unwrap(), 0, adp, ado, data)
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    #[test]
    fn arbitrary_bytes_never_panic_the_chain(bytes in proptest::collection::vec(any::<u8>(), 0..120)) {
        let mut chain = drives(2);
        let mut frame = bytes;
        let _ = chain.process_frame(&mut frame, T0);
    }

    #[test]
    fn arbitrary_datagrams_never_panic_a_configured_chain(
        frames in proptest::collection::vec(proptest::collection::vec(arbitrary_datagram(), 1..4), 1..12),
    ) {
        let mut chain = drive_in_op(T0);
        for (step, datagrams) in frames.into_iter().enumerate() {
            let mut frame = encode_frame(BROADCAST, MASTER, &datagrams).unwrap();
            chain.process_frame(&mut frame, T0 + step as u64 * 1_000_000).unwrap();
            prop_assert_eq!(decode_frame(&frame).unwrap().datagrams.len(), datagrams.len());
        }
    }
}

#[test]
fn eeprom_write_and_reload_load_a_new_alias() {
    let mut chain = drives(1);
    address_all(&mut chain, T0);
    let timing = EscDescription::default().sii_timing;
    let mut now = T0;
    let write_word = |chain: &mut Chain, now: &mut u64, address: u8, word: u16| {
        one(chain, *now, fpwr(0x1000, 0x0508, &word.to_le_bytes()));
        one(
            chain,
            *now,
            fpwr(0x1000, 0x0502, &[0x01, 0x02, address, 0, 0, 0]),
        );
        *now += timing.write_busy_ns + timing.write_cycle_ns;
        let status = one(chain, *now, fprd(0x1000, 0x0502, 2)).data;
        assert_eq!(status, vec![0x40, 0x00], "word {address} written");
    };
    let mut words = drive_sii().words().to_vec();
    words[4] = 0xABCD;
    let checksum = u16::from(configuration_checksum(&words));
    write_word(&mut chain, &mut now, 4, 0xABCD);
    write_word(&mut chain, &mut now, 7, checksum);
    assert_eq!(chain.devices()[0].eeprom_words()[4], 0xABCD);
    assert_eq!(
        chain.devices()[0].station_alias(),
        0,
        "the alias loads at reload only"
    );
    one(&mut chain, now, fpwr(0x1000, 0x0502, &[0x00, 0x04]));
    now += timing.read_busy_ns;
    assert_eq!(
        one(&mut chain, now, fprd(0x1000, 0x0502, 2)).data,
        vec![0x40, 0x00]
    );
    assert_eq!(chain.devices()[0].station_alias(), 0xABCD);
    assert_eq!(
        one(&mut chain, now, fprd(0x1000, 0x0012, 2)).data,
        vec![0xCD, 0xAB]
    );
}

#[test]
fn a_bad_configuration_checksum_shows_and_loads_no_alias() {
    let mut words = drive_sii().words().to_vec();
    words[4] = 0x0BAD;
    let device = SubDevice::new(&SiiImage::from_words(words), drive_description()).unwrap();
    assert_eq!(device.station_alias(), 0);
    let mut chain = Chain::new(vec![device]);
    let status = one(
        &mut chain,
        T0,
        Datagram::physical(Command::Aprd, 0, 0, 0x0502, vec![0; 2]),
    );
    assert_eq!(status.data, vec![0x40, 0x08], "checksum error bit 11");
}

#[test]
fn masked_ecat_events_reach_the_irq_field() {
    let mut chain = drives(1);
    address_all(&mut chain, T0);
    configure_mailbox(&mut chain, T0, 0x1000);
    assert_eq!(
        one(&mut chain, T0, fprd(0x1000, 0x0130, 2)).irq,
        0,
        "nothing masked in"
    );
    one(
        &mut chain,
        T0,
        fpwr(0x1000, 0x0200, &0x0008u16.to_le_bytes()),
    );
    let request = one(&mut chain, T0, fpwr(0x1000, 0x0120, &[0x02, 0]));
    assert_eq!(request.irq, 0x0008, "AL status changed");
    let read = one(&mut chain, T0, fprd(0x1000, 0x0130, 2));
    assert_eq!(read.data, vec![0x02, 0]);
    assert_eq!(
        one(&mut chain, T0, fprd(0x1000, 0x0210, 2)).data,
        vec![0, 0],
        "cleared by the read"
    );
}

#[test]
fn the_device_model_changes_its_process_data_and_raises_errors() {
    let mut chain = drives(1);
    address_all(&mut chain, T0);
    configure_mailbox(&mut chain, T0, 0x1000);
    request_state(&mut chain, T0, 0x1000, 0x02);
    let outputs_8 = vec![ProcessDataSm {
        sm: 2,
        direction: ProcessDataDirection::Outputs,
        length: 8,
    }];
    chain.devices_mut()[0].set_process_data(outputs_8).unwrap();
    configure_process_data(&mut chain, T0, 0x1000, 4, 6);
    assert_eq!(request_state(&mut chain, T0, 0x1000, 0x04), (0x12, 0x001D));
    configure_process_data(&mut chain, T0, 0x1000, 8, 0);
    assert_eq!(request_state(&mut chain, T0, 0x1000, 0x14), (0x04, 0));
    let out_of_range = vec![ProcessDataSm {
        sm: 9,
        direction: ProcessDataDirection::Inputs,
        length: 1,
    }];
    assert!(chain.devices_mut()[0]
        .set_process_data(out_of_range)
        .is_err());
    chain.devices_mut()[0].raise_al_error(AlState::PreOp, AlStatusCode::UNSPECIFIED_ERROR);
    assert_eq!(al_status(&mut chain, T0, 0x1000), (0x12, 0x0001));
}
