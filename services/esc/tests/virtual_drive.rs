//! The ESC core with the CoE server behind its mailbox, as the virtual drive will run them: the
//! flexaxis servo drive's generated SII image and object dictionary, taken through the wire to
//! PRE-OP, an SDO upload answered through SM0/SM1, then SAFE-OP and OP with the process data
//! the dictionary's PDO assignment gives, and cyclic LRW between the master and the device model.

use std::sync::{Arc, Mutex};

use flexaxis_esc::coe::{CoeServer, ObjectDictionary, PdoDirection};
use flexaxis_esc::frame::{decode_frame, encode_frame, Command, Datagram};
use flexaxis_esc::sii::{self, SiiImage};
use flexaxis_esc::{
    AlState, Chain, EscDescription, MailboxHandler, ProcessDataDirection, ProcessDataSm, SubDevice,
};

const T0: u64 = 1_000_000_000;
const STATION: u16 = 0x1000;

/// The server shared with the test, told every AL state change as the seam promises.
struct SharedCoe(Arc<Mutex<CoeServer>>);

impl MailboxHandler for SharedCoe {
    fn on_mailbox(&mut self, request: &[u8]) -> Vec<Vec<u8>> {
        self.0.lock().unwrap().on_mailbox(request)
    }

    fn on_al_state(&mut self, state: AlState) {
        self.0.lock().unwrap().set_al_state(state);
    }

    fn process_data(&self) -> Option<Vec<ProcessDataSm>> {
        let server = self.0.lock().unwrap();
        let length = |direction| {
            let layout = server.dictionary().process_data_layout(direction).ok()?;
            u16::try_from(layout.byte_length()).ok()
        };
        Some(vec![
            ProcessDataSm {
                sm: 2,
                direction: ProcessDataDirection::Outputs,
                length: length(PdoDirection::Rx)?,
            },
            ProcessDataSm {
                sm: 3,
                direction: ProcessDataDirection::Inputs,
                length: length(PdoDirection::Tx)?,
            },
        ])
    }
}

fn one(chain: &mut Chain, now_ns: u64, datagram: Datagram) -> Datagram {
    let mut frame = encode_frame([0xFF; 6], [0x10; 6], &[datagram]).unwrap();
    chain.process_frame(&mut frame, now_ns).unwrap();
    decode_frame(&frame).unwrap().datagrams.remove(0)
}

fn fpwr(register: u16, data: Vec<u8>) -> Datagram {
    Datagram::physical(Command::Fpwr, 0, STATION, register, data)
}

fn fprd(register: u16, len: usize) -> Datagram {
    Datagram::physical(Command::Fprd, 0, STATION, register, vec![0; len])
}

fn request_state(chain: &mut Chain, state: u8) -> Vec<u8> {
    assert_eq!(one(chain, T0, fpwr(0x0120, vec![state, 0])).wkc, 1);
    one(chain, T0, fprd(0x0130, 6)).data
}

fn sm_registers(start: u16, length: u16, control: u8) -> Vec<u8> {
    let mut bytes = start.to_le_bytes().to_vec();
    bytes.extend_from_slice(&length.to_le_bytes());
    bytes.extend_from_slice(&[control, 0, 1, 0]);
    bytes
}

#[test]
fn the_servo_drive_answers_sdo_and_runs_process_data() {
    let description = sii::DeviceDescription::flexaxis_servo_drive();
    let image = SiiImage::generate(&description).unwrap();
    let dictionary = ObjectDictionary::flexaxis_servo_drive();
    let device_type: u32 = dictionary.get(0x1000, 0).unwrap();
    let outputs_len = dictionary
        .process_data_layout(PdoDirection::Rx)
        .unwrap()
        .byte_length();
    let inputs_len = dictionary
        .process_data_layout(PdoDirection::Tx)
        .unwrap()
        .byte_length();
    let server = Arc::new(Mutex::new(CoeServer::new(
        dictionary,
        sii::MAILBOX_SIZE,
        sii::MAILBOX_SIZE,
    )));
    // No process data in the description: the dictionary's PDO assignment decides.
    let esc = EscDescription::default();
    let drive = SubDevice::new(&image, esc)
        .unwrap()
        .with_mailbox_handler(Box::new(SharedCoe(server.clone())));
    assert_eq!(
        server.lock().unwrap().al_state(),
        flexaxis_esc::coe::AlState::Init
    );
    let mut chain = Chain::new(vec![drive]);
    let address = Datagram::physical(Command::Apwr, 0, 0, 0x0010, STATION.to_le_bytes().to_vec());
    assert_eq!(one(&mut chain, T0, address).wkc, 1);

    // Mailbox sync managers as the SII describes them, then PRE-OP.
    let sms = &description.sync_managers;
    let mailboxes = [
        sm_registers(sms[0].start_address, sms[0].length, sms[0].control),
        sm_registers(sms[1].start_address, sms[1].length, sms[1].control),
    ]
    .concat();
    assert_eq!(one(&mut chain, T0, fpwr(0x0800, mailboxes)).wkc, 1);
    assert_eq!(request_state(&mut chain, 0x02), vec![0x02, 0, 0, 0, 0, 0]);
    assert_eq!(
        server.lock().unwrap().al_state(),
        flexaxis_esc::coe::AlState::PreOp
    );

    // SDO upload of 0x1000:00 (device type), expedited.
    let mut request = vec![10, 0, 0, 0, 0, 0x13];
    request.extend_from_slice(&[0x00, 0x20, 0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0]);
    request.resize(usize::from(sii::MAILBOX_SIZE), 0);
    assert_eq!(
        one(&mut chain, T0, fpwr(sms[0].start_address, request)).wkc,
        1
    );
    assert_eq!(
        one(&mut chain, T0, fprd(0x080D, 1)).data,
        vec![0x09],
        "reply waiting"
    );
    let reply = one(
        &mut chain,
        T0,
        fprd(sms[1].start_address, usize::from(sii::MAILBOX_SIZE)),
    );
    assert_eq!(reply.wkc, 1);
    assert_eq!(reply.data[5] & 0x0F, 0x03, "a CoE mailbox");
    assert_eq!(&reply.data[6..8], &[0x00, 0x30], "an SDO response");
    assert_eq!(reply.data[8], 0x43, "expedited upload, 4 bytes");
    assert_eq!(&reply.data[9..12], &[0x00, 0x10, 0x00], "of 0x1000:00");
    assert_eq!(reply.data[12..16], device_type.to_le_bytes());

    // Process data: SM2/SM3 with the dictionary's lengths, FMMUs at logical 0 and after it.
    let process_data = [
        sm_registers(sms[2].start_address, outputs_len as u16, sms[2].control),
        sm_registers(sms[3].start_address, inputs_len as u16, sms[3].control),
    ]
    .concat();
    assert_eq!(one(&mut chain, T0, fpwr(0x0810, process_data)).wkc, 1);
    let fmmu = |logical: u32, len: usize, physical: u16, kind: u8| {
        let mut bytes = logical.to_le_bytes().to_vec();
        bytes.extend_from_slice(&(len as u16).to_le_bytes());
        bytes.extend_from_slice(&[0, 7]);
        bytes.extend_from_slice(&physical.to_le_bytes());
        bytes.extend_from_slice(&[0, kind, 1, 0, 0, 0]);
        bytes
    };
    let fmmus = [
        fmmu(0, outputs_len, sms[2].start_address, 0x02),
        fmmu(outputs_len as u32, inputs_len, sms[3].start_address, 0x01),
    ]
    .concat();
    assert_eq!(one(&mut chain, T0, fpwr(0x0600, fmmus)).wkc, 1);
    let short_outputs = sm_registers(sms[2].start_address, outputs_len as u16 - 1, sms[2].control);
    assert_eq!(one(&mut chain, T0, fpwr(0x0810, short_outputs)).wkc, 1);
    assert_eq!(
        request_state(&mut chain, 0x04),
        vec![0x12, 0, 0, 0, 0x1D, 0],
        "0x001D"
    );
    let outputs_sm = sm_registers(sms[2].start_address, outputs_len as u16, sms[2].control);
    assert_eq!(one(&mut chain, T0, fpwr(0x0810, outputs_sm)).wkc, 1);
    assert_eq!(request_state(&mut chain, 0x14), vec![0x04, 0, 0, 0, 0, 0]);
    assert_eq!(request_state(&mut chain, 0x08), vec![0x08, 0, 0, 0, 0, 0]);
    assert_eq!(
        server.lock().unwrap().al_state(),
        flexaxis_esc::coe::AlState::Op
    );

    // One cycle: the master's outputs reach the device model, its inputs reach the master.
    let inputs: Vec<u8> = (0..inputs_len as u8)
        .map(|byte| byte.wrapping_mul(3))
        .collect();
    chain.devices_mut()[0]
        .inputs_mut(3)
        .unwrap()
        .copy_from_slice(&inputs);
    let outputs: Vec<u8> = (0..outputs_len as u8).map(|byte| byte + 1).collect();
    let mut image = outputs.clone();
    image.resize(outputs_len + inputs_len, 0);
    let lrw = one(&mut chain, T0, Datagram::logical(Command::Lrw, 0, 0, image));
    assert_eq!(lrw.wkc, 3);
    assert_eq!(&lrw.data[outputs_len..], inputs.as_slice());
    let drive = &chain.devices()[0];
    assert_eq!(drive.outputs(2), Some(outputs.as_slice()));
    assert!(drive.outputs_valid());
    assert_eq!(drive.al_state(), AlState::Op);
}
