//! What the tests share: the robot's run on the virtual bus, and a master built by hand from
//! the esc crate's frame codec (station addresses, mailbox and process-data sync managers,
//! FMMUs, AL requests, one LRW per cycle), so the bus is tested without a socket.

#![allow(dead_code)]

use flexaxis_esc::coe::PdoDirection;
use flexaxis_esc::frame::{decode_frame, encode_frame, Command, Datagram};
use flexaxis_esc::sii::DeviceDescription;
use flexaxis_virtual_drive::bus::{DeviceRole, Disposition};
use flexaxis_virtual_drive::VirtualBus;
use ipc_types::budget::BudgetLimits;
use ipc_types::ethercat::{IoBackend, Name};
use ipc_types::machine_config::MachineConfig;
use ipc_types::run::RunDescription;

pub const MS: u64 = 1_000_000;
/// The bus's clock at its construction in the tests.
pub const T0: u64 = 1_000 * MS;

/// `launch/robot.toml` with the ethercat backend on `interface` and the default virtual bus.
pub fn robot_run(interface: &str) -> RunDescription {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../launch/robot.toml");
    let mut m = MachineConfig::load(&path).expect("launch/robot.toml");
    m.io.backend = IoBackend::Ethercat;
    m.io.ethercat.interface = Some(Name::new(interface).unwrap());
    let centres = m.machine.path.target.clone();
    m.io.fill_virtual_bus(&centres);
    let budgets =
        vec![BudgetLimits::from_margins(Some(2.7e-3), Some(13e-3), 2.0); m.machine.axes.len()];
    RunDescription::new(&m, &budgets).expect("the robot's run")
}

/// Where one device's process data sits in the hand master's logical image.
#[derive(Debug, Clone, Copy)]
pub struct Image {
    pub outputs_at: usize,
    pub outputs_len: usize,
    pub inputs_at: usize,
    pub inputs_len: usize,
}

/// A master that builds every frame itself.
pub struct HandMaster {
    pub now_ns: u64,
    pub images: Vec<Image>,
    pub image_len: usize,
}

pub fn station(position: usize) -> u16 {
    0x1000 + position as u16
}

fn sm_registers(start: u16, length: u16, control: u8) -> Vec<u8> {
    let mut bytes = start.to_le_bytes().to_vec();
    bytes.extend_from_slice(&length.to_le_bytes());
    bytes.extend_from_slice(&[control, 0, 1, 0]);
    bytes
}

fn fmmu(logical: usize, len: usize, physical: u16, kind: u8) -> Vec<u8> {
    let mut bytes = (logical as u32).to_le_bytes().to_vec();
    bytes.extend_from_slice(&(len as u16).to_le_bytes());
    bytes.extend_from_slice(&[0, 7]);
    bytes.extend_from_slice(&physical.to_le_bytes());
    bytes.extend_from_slice(&[0, kind, 1, 0, 0, 0]);
    bytes
}

impl HandMaster {
    pub fn new() -> Self {
        Self {
            now_ns: T0,
            images: Vec::new(),
            image_len: 0,
        }
    }

    /// One datagram in its own frame at the master's time; the ring's answer.
    pub fn one(&self, bus: &mut VirtualBus, datagram: Datagram) -> (Disposition, Datagram) {
        let mut frame = encode_frame([0xFF; 6], [0x10; 6], &[datagram]).unwrap();
        let disposition = bus.process(&mut frame, self.now_ns);
        (
            disposition,
            decode_frame(&frame).unwrap().datagrams.remove(0),
        )
    }

    fn write(&self, bus: &mut VirtualBus, position: usize, register: u16, data: Vec<u8>) {
        let d = Datagram::physical(Command::Fpwr, 0, station(position), register, data);
        let (_, answer) = self.one(bus, d);
        assert_eq!(answer.wkc, 1, "FPWR {register:#06x} to position {position}");
    }

    pub fn read(
        &self,
        bus: &mut VirtualBus,
        position: usize,
        register: u16,
        len: usize,
    ) -> Vec<u8> {
        let d = Datagram::physical(Command::Fprd, 0, station(position), register, vec![0; len]);
        let (_, answer) = self.one(bus, d);
        assert_eq!(
            answer.wkc, 1,
            "FPRD {register:#06x} from position {position}"
        );
        answer.data
    }

    fn request_state(&self, bus: &mut VirtualBus, position: usize, state: u8) {
        self.write(bus, position, 0x0120, vec![state, 0]);
        let status = self.read(bus, position, 0x0130, 6);
        assert_eq!(
            status[0], state,
            "AL status of position {position}: {status:?}"
        );
    }

    /// Station addresses, mailboxes, PRE-OP; process data from the dictionaries' current
    /// assignment; SAFE-OP; OP. `watchdog_ticks`: 0x0420 in 100 us ticks.
    pub fn bring_to_op(&mut self, bus: &mut VirtualBus, watchdog_ticks: u16) {
        let roles = bus.roles();
        for position in 0..roles.len() {
            let d = Datagram::physical(
                Command::Apwr,
                0,
                0u16.wrapping_sub(position as u16),
                0x0010,
                station(position).to_le_bytes().to_vec(),
            );
            assert_eq!(self.one(bus, d).1.wkc, 1);
        }
        self.images.clear();
        self.image_len = 0;
        for (position, role) in roles.iter().enumerate() {
            let description = match role {
                DeviceRole::ServoDrive { .. } => DeviceDescription::flexaxis_servo_drive(),
                DeviceRole::AnalogTerminal => DeviceDescription::flexaxis_analog_terminal(),
            };
            let sms = &description.sync_managers;
            let mailboxes = [
                sm_registers(sms[0].start_address, sms[0].length, sms[0].control),
                sm_registers(sms[1].start_address, sms[1].length, sms[1].control),
            ]
            .concat();
            self.write(bus, position, 0x0800, mailboxes);
            self.write(bus, position, 0x0420, watchdog_ticks.to_le_bytes().to_vec());
            self.request_state(bus, position, 0x02);
            let (outputs_len, inputs_len) = {
                let coe = match role {
                    DeviceRole::ServoDrive { axis } => bus.servo(*axis).unwrap().coe().clone(),
                    DeviceRole::AnalogTerminal => bus.terminal(position).unwrap().coe().clone(),
                };
                let server = coe.lock();
                let len = |d| {
                    server
                        .dictionary()
                        .process_data_layout(d)
                        .unwrap()
                        .byte_length()
                };
                (len(PdoDirection::Rx), len(PdoDirection::Tx))
            };
            let image = Image {
                outputs_at: self.image_len,
                outputs_len,
                inputs_at: self.image_len + outputs_len,
                inputs_len,
            };
            self.image_len += outputs_len + inputs_len;
            let mut fmmus = Vec::new();
            if outputs_len > 0 {
                self.write(
                    bus,
                    position,
                    0x0810,
                    sm_registers(sms[2].start_address, outputs_len as u16, sms[2].control),
                );
                fmmus.extend(fmmu(
                    image.outputs_at,
                    outputs_len,
                    sms[2].start_address,
                    0x02,
                ));
            }
            self.write(
                bus,
                position,
                0x0818,
                sm_registers(sms[3].start_address, inputs_len as u16, sms[3].control),
            );
            fmmus.extend(fmmu(
                image.inputs_at,
                inputs_len,
                sms[3].start_address,
                0x01,
            ));
            self.write(bus, position, 0x0600, fmmus);
            self.images.push(image);
            self.request_state(bus, position, 0x04);
        }
        for position in 0..roles.len() {
            self.request_state(bus, position, 0x08);
        }
    }

    /// One cycle: an LRW of the whole image with `outputs[i]` for device `i` (empty: zeros);
    /// the inputs each device answered, and the working counter.
    pub fn cycle(
        &self,
        bus: &mut VirtualBus,
        outputs: &[Vec<u8>],
    ) -> (Disposition, Vec<Vec<u8>>, u16) {
        let mut image = vec![0u8; self.image_len];
        for (i, data) in outputs.iter().enumerate() {
            let at = self.images[i].outputs_at;
            image[at..at + data.len()].copy_from_slice(data);
        }
        let (disposition, answer) = self.one(bus, Datagram::logical(Command::Lrw, 0, 0, image));
        let inputs = self
            .images
            .iter()
            .map(|i| answer.data[i.inputs_at..i.inputs_at + i.inputs_len].to_vec())
            .collect();
        (disposition, inputs, answer.wkc)
    }

    /// The working counter an intact ring gives the cycle's LRW: 3 per device with outputs
    /// and inputs, 1 per device with inputs only.
    pub fn expected_wkc(&self) -> u16 {
        self.images
            .iter()
            .map(|i| if i.outputs_len > 0 { 3 } else { 1 })
            .sum()
    }
}
