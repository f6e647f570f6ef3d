//! Helpers shared by the I/O loop's tests: command containers, fake ports, the robot machine.
#![allow(dead_code)]

use flexaxis_io::io_loop::{CommandSource, FrameSink, PortError};
use ipc_types::machine_config::MachineConfig;
use ipc_types::messages::{DriveCommand, MachineCommand, MachineFrame};
use std::collections::VecDeque;

/// The container of `slots` (one per axis), each slot stamped with the container's seq and
/// t_ns (the first slot's), as the controller sends it.
pub fn container(slots: &[DriveCommand]) -> MachineCommand {
    let (seq, t_ns) = (slots[0].seq, slots[0].t_ns);
    let mut m = MachineCommand::empty(seq, t_ns);
    m.axis_count = slots.len() as u32;
    for (s, c) in m.axes.iter_mut().zip(slots) {
        *s = DriveCommand { seq, t_ns, ..*c };
    }
    m
}

/// Command containers queued by the test.
#[derive(Default)]
pub struct Commands(pub VecDeque<MachineCommand>);

impl Commands {
    /// Queues the one-axis container of `cmd`.
    pub fn push_one(&mut self, cmd: DriveCommand) {
        self.0.push_back(container(&[cmd]));
    }
}

impl CommandSource for Commands {
    fn next_command(&mut self) -> Result<Option<MachineCommand>, PortError> {
        Ok(self.0.pop_front())
    }
}

/// Every frame published.
#[derive(Default)]
pub struct Frames(pub Vec<MachineFrame>);

impl FrameSink for Frames {
    fn publish(&mut self, frame: &MachineFrame) -> Result<(), PortError> {
        self.0.push(*frame);
        Ok(())
    }
}

/// The machine of `launch/robot.toml`: X flexible, its stiffness following Y's load (Eq. 3),
/// Y and Z rigid.
pub fn robot() -> MachineConfig {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../launch/robot.toml");
    MachineConfig::load(&path).unwrap()
}
