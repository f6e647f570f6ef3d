//! The virtual EtherCAT bus of a run: one emulated SubDevice per ring position the run's
//! `io.axes` name (a CiA 402 servo drive per axis, analog terminals for the accelerometers and
//! lasers), the simulated machine behind all of them on the bus's own clock, and the fault
//! switches of the fault campaign.
//!
//! Owns the order of one frame: the machine advances to the frame's time under the forces
//! decided at the last frame (or poll), the sensors are sampled and every device's inputs
//! written, the chain answers, then every drive acts on what the master wrote. A poll without
//! a frame does the same minus the answer, so a master that froze still sees its drives'
//! watchdogs stop the axes. It must not touch sockets or read clocks: frames are bytes and
//! time comes in as ns of a monotonic clock.

use flexaxis_cia402::{AnalogScaling, ScalingError, State};
use flexaxis_esc::frame::{self, DatagramMut, FrameError};
use flexaxis_esc::{Chain, SubDevice};
use flexaxis_io::backend::BackendError;
use flexaxis_io::io_loop::simulated_machine_backend;
use flexaxis_io::{DriveBackend, PlantState, SensorReading, SimulatedBackend};
use ipc_types::ethercat::{AnalogChannelSection, SubDeviceAddress};
use ipc_types::run::RunDescription;
use serde::{Deserialize, Serialize};

use crate::servo::{ServoCounters, ServoDrive, ServoParams};
use crate::shared_coe::DeviceBuildError;
use crate::terminal::{AnalogTerminal, ChannelSource, Signal, CHANNELS};

/// Why a run's bus could not be built.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    #[error(
        "axis `{axis}`: `{key}` = {name:?}: the virtual bus places SubDevices by ring \
         position; give `position` instead"
    )]
    NamedSubDevice {
        axis: String,
        key: &'static str,
        name: String,
    },
    #[error(
        "axis `{axis}`: `io.axes.drive` has no position: every axis needs its drive on the bus"
    )]
    NoDrive { axis: String },
    #[error(
        "ring position {position}: `{key}` of axis `{axis}` puts a {wanted} there, where axis \
         `{other_axis}` has a {existing}"
    )]
    PositionConflict {
        position: u16,
        axis: String,
        key: &'static str,
        wanted: &'static str,
        other_axis: String,
        existing: &'static str,
    },
    #[error(
        "ring positions must be contiguous from 0: nothing at {missing}, while the run names \
         position {highest}"
    )]
    PositionGap { missing: u16, highest: u16 },
    #[error(
        "axis `{axis}`: `{key}` = {channel}: the virtual analog terminal has channels 0..{CHANNELS}"
    )]
    ChannelOutOfRange {
        axis: String,
        key: &'static str,
        channel: u8,
    },
    #[error("axis `{axis}`: `{key}` is read by axis `{other_axis}` too")]
    ChannelTaken {
        axis: String,
        key: &'static str,
        other_axis: String,
    },
    #[error("axis `{axis}`: {source}")]
    Scaling { axis: String, source: ScalingError },
    #[error("the simulated machine: {0}")]
    Machine(#[from] BackendError),
    #[error(transparent)]
    Device(#[from] DeviceBuildError),
    #[error("axis {axis} does not exist: the bus has {axes} axes")]
    NoSuchAxis { axis: usize, axes: usize },
}

/// What the bus did with one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Disposition {
    /// Processed by the ring: send it back.
    Answer,
    /// Not answered, as a fault switch says.
    Dropped(DropReason),
    /// Refused untouched by the ring (not a valid EtherCAT frame).
    Malformed(FrameError),
}

/// Why a fault switch swallowed a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum DropReason {
    /// The cable is pulled: nothing reaches the devices.
    CablePulled,
    /// One of the frames [`VirtualBus::drop_next_frames`] asked to lose.
    Lost,
}

/// What the fault switches did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct FaultCounters {
    pub cable_pulls: u64,
    pub frames_dropped_cable_pulled: u64,
    pub frames_lost: u64,
    pub drive_faults_raised: u64,
    pub working_counters_corrupted: u64,
}

#[derive(Debug, Clone, Copy, Default)]
struct FaultSwitches {
    cable_pulled_until_ns: Option<u64>,
    frames_to_drop: u64,
    working_counters_to_corrupt: u64,
    counters: FaultCounters,
}

impl FaultSwitches {
    /// Whether the frame arriving at `now_ns` is swallowed, and why.
    fn swallow(&mut self, now_ns: u64) -> Option<DropReason> {
        if let Some(until) = self.cable_pulled_until_ns {
            if now_ns < until {
                self.counters.frames_dropped_cable_pulled += 1;
                return Some(DropReason::CablePulled);
            }
            self.cable_pulled_until_ns = None;
        }
        if self.frames_to_drop > 0 {
            self.frames_to_drop -= 1;
            self.counters.frames_lost += 1;
            return Some(DropReason::Lost);
        }
        None
    }
}

/// What sits at one ring position.
#[derive(Debug)]
enum Model {
    Servo { axis: usize, drive: ServoDrive },
    Terminal(AnalogTerminal),
}

/// What one ring position holds, for summaries and tests.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum DeviceRole {
    ServoDrive { axis: usize },
    AnalogTerminal,
}

/// One device's state at the end of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DeviceSummary {
    pub position: u16,
    #[serde(flatten)]
    pub role: DeviceRole,
    pub al_state: String,
    pub al_status_code: u16,
    pub watchdog_expiries: u64,
    pub mailbox_requests: u64,
    /// Drives only: the CiA 402 state, statusword and error code 0x603F.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cia402_state: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub statusword: Option<u16>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error_code: Option<u16>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub servo: Option<ServoCounters>,
}

/// The bus at the end of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BusSummary {
    /// The machine's own clock, s since the bus was built.
    pub machine_time_s: f64,
    pub frames: u64,
    pub datagrams: u64,
    pub malformed_frames: u64,
    pub faults: FaultCounters,
    pub devices: Vec<DeviceSummary>,
    /// Each axis's motor position x1 and velocity v1 and its load's position x2 at the end,
    /// m and m/s.
    pub axes: Vec<AxisEnd>,
    /// Every drive's CiA 402 state changes, in order (the first [`MAX_TRANSITIONS`]).
    pub transitions: Vec<DriveTransition>,
    /// State changes beyond [`MAX_TRANSITIONS`], counted only.
    pub transitions_dropped: u64,
}

/// One axis at the end of a run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AxisEnd {
    pub x1: f64,
    pub v1: f64,
    pub x2: f64,
}

/// State changes kept in a run's summary at most (a work cycle makes a handful per move).
pub const MAX_TRANSITIONS: usize = 1024;

/// A drive's CiA 402 state change (the standard's state names).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct DriveTransition {
    /// When the drive's firmware made it, CLOCK_MONOTONIC ns.
    pub at_ns: u64,
    pub axis: usize,
    pub from: String,
    pub to: String,
    /// 0x603F after the change.
    pub error_code: u16,
}

/// A state change as the firmware loop keeps it (no allocation there).
#[derive(Debug, Clone, Copy)]
struct Transition {
    at_ns: u64,
    axis: usize,
    from: State,
    to: State,
    error_code: u16,
}

impl From<Transition> for DriveTransition {
    fn from(t: Transition) -> Self {
        Self {
            at_ns: t.at_ns,
            axis: t.axis,
            from: t.from.name().to_string(),
            to: t.to.name().to_string(),
            error_code: t.error_code,
        }
    }
}

impl DriveTransition {
    /// The drive entered its fault reaction with `code` in 0x603F.
    pub fn is_fault_with(&self, code: u16) -> bool {
        self.to == State::FaultReactionActive.name() && self.error_code == code
    }

    /// The drive entered its fault reaction (any cause).
    pub fn is_fault(&self) -> bool {
        self.to == State::FaultReactionActive.name()
    }
}

/// The run's devices on one ring, the machine behind them.
#[derive(Debug)]
pub struct VirtualBus {
    chain: Chain,
    models: Vec<Model>,
    machine: SimulatedBackend,
    readings: Vec<SensorReading>,
    forces: Vec<f64>,
    epoch_ns: u64,
    faults: FaultSwitches,
    log: TransitionLog,
}

/// The drives' state changes as the firmware loop keeps them: preallocated, the first
/// [`MAX_TRANSITIONS`] kept, the rest counted.
#[derive(Debug)]
struct TransitionLog {
    kept: Vec<Transition>,
    dropped: u64,
}

impl TransitionLog {
    fn new() -> Self {
        Self {
            kept: Vec::with_capacity(MAX_TRANSITIONS),
            dropped: 0,
        }
    }

    /// Notes `drive`'s change from `before`, if it changed.
    fn note(&mut self, at_ns: u64, axis: usize, before: State, drive: &ServoDrive) {
        if drive.state() == before {
            return;
        }
        if self.kept.len() < MAX_TRANSITIONS {
            self.kept.push(Transition {
                at_ns,
                axis,
                from: before,
                to: drive.state(),
                error_code: drive.error_code(),
            });
        } else {
            self.dropped += 1;
        }
    }
}

/// The ring position a channel names.
fn channel_position(
    axis: &str,
    key: &'static str,
    channel: &AnalogChannelSection,
) -> Result<Option<u16>, BusError> {
    match channel.address() {
        Some(SubDeviceAddress::Position(p)) => Ok(Some(p)),
        Some(SubDeviceAddress::Name(name)) => Err(BusError::NamedSubDevice {
            axis: axis.to_string(),
            key,
            name: name.to_string(),
        }),
        None => Ok(None),
    }
}

#[derive(Debug)]
enum Planned {
    Servo { axis: usize },
    Terminal([Option<ChannelSource>; CHANNELS], [Option<usize>; CHANNELS]),
}

impl Planned {
    fn name(&self) -> &'static str {
        match self {
            Planned::Servo { .. } => "servo drive",
            Planned::Terminal(..) => "analog terminal",
        }
    }

    fn first_axis(&self) -> usize {
        match self {
            Planned::Servo { axis } => *axis,
            Planned::Terminal(_, axes) => axes.iter().flatten().copied().next().unwrap_or(0),
        }
    }
}

impl VirtualBus {
    /// The bus of `run` at monotonic time `now_ns` (the machine's time 0): every axis's drive
    /// at its `io.axes[i].drive.position`, a terminal wherever an accelerometer or laser
    /// channel points, the machine at rest at the path's start.
    pub fn from_run(run: &RunDescription, now_ns: u64) -> Result<Self, BusError> {
        let names: Vec<&str> = run.names().collect();
        let mut plan: Vec<Option<Planned>> = Vec::new();
        let place = |plan: &mut Vec<Option<Planned>>, position: u16| {
            let p = usize::from(position);
            if plan.len() <= p {
                plan.resize_with(p + 1, || None);
            }
        };
        for (axis, io) in run.io.axes.iter().enumerate() {
            let name = names[axis];
            let position = match io.drive.address() {
                Some(SubDeviceAddress::Position(p)) => p,
                Some(SubDeviceAddress::Name(n)) => {
                    return Err(BusError::NamedSubDevice {
                        axis: name.to_string(),
                        key: "drive.subdevice",
                        name: n.to_string(),
                    })
                }
                None => {
                    return Err(BusError::NoDrive {
                        axis: name.to_string(),
                    })
                }
            };
            place(&mut plan, position);
            let slot = &mut plan[usize::from(position)];
            if let Some(existing) = slot {
                return Err(BusError::PositionConflict {
                    position,
                    axis: name.to_string(),
                    key: "drive.position",
                    wanted: "servo drive",
                    other_axis: names[existing.first_axis()].to_string(),
                    existing: existing.name(),
                });
            }
            *slot = Some(Planned::Servo { axis });
        }
        for (axis, io) in run.io.axes.iter().enumerate() {
            let name = names[axis];
            for (key, channel_key, channel, signal) in [
                (
                    "sensors.ethercat.accelerometer.position",
                    "sensors.ethercat.accelerometer.channel",
                    io.sensors.accelerometer,
                    Signal::Acceleration,
                ),
                (
                    "sensors.ethercat.laser.position",
                    "sensors.ethercat.laser.channel",
                    io.sensors.laser,
                    Signal::Laser,
                ),
            ] {
                let Some(channel) = channel else { continue };
                let Some(position) = channel_position(name, key, &channel)? else {
                    continue;
                };
                let index = usize::from(channel.channel);
                if index >= CHANNELS {
                    return Err(BusError::ChannelOutOfRange {
                        axis: name.to_string(),
                        key: channel_key,
                        channel: channel.channel,
                    });
                }
                let scaling =
                    AnalogScaling::new(channel.scale, channel.offset).map_err(|source| {
                        BusError::Scaling {
                            axis: name.to_string(),
                            source,
                        }
                    })?;
                place(&mut plan, position);
                let slot = &mut plan[usize::from(position)];
                let planned =
                    slot.get_or_insert(Planned::Terminal([None; CHANNELS], [None; CHANNELS]));
                let Planned::Terminal(sources, axes) = planned else {
                    return Err(BusError::PositionConflict {
                        position,
                        axis: name.to_string(),
                        key,
                        wanted: "analog terminal",
                        other_axis: names[planned.first_axis()].to_string(),
                        existing: planned.name(),
                    });
                };
                if let Some(other) = axes[index] {
                    return Err(BusError::ChannelTaken {
                        axis: name.to_string(),
                        key: channel_key,
                        other_axis: names[other].to_string(),
                    });
                }
                sources[index] = Some(ChannelSource {
                    axis,
                    signal,
                    scaling,
                });
                axes[index] = Some(axis);
            }
        }
        if let Some(missing) = plan.iter().position(Option::is_none) {
            return Err(BusError::PositionGap {
                missing: missing as u16,
                highest: (plan.len() - 1) as u16,
            });
        }
        let mut models = Vec::with_capacity(plan.len());
        let mut devices: Vec<SubDevice> = Vec::with_capacity(plan.len());
        for planned in plan.into_iter().flatten() {
            match planned {
                Planned::Servo { axis } => {
                    let params = ServoParams::for_axis(
                        &run.io.axes[axis].drive,
                        &run.machine.axes[axis].plant,
                        &run.runtime,
                    )
                    .map_err(|source| BusError::Scaling {
                        axis: names[axis].to_string(),
                        source,
                    })?;
                    let (drive, device) = ServoDrive::new(params)?;
                    models.push(Model::Servo { axis, drive });
                    devices.push(device);
                }
                Planned::Terminal(sources, _) => {
                    let (terminal, device) = AnalogTerminal::new(sources)?;
                    models.push(Model::Terminal(terminal));
                    devices.push(device);
                }
            }
        }
        let mut machine = simulated_machine_backend(&run.machine, 0.0)?;
        let axes = machine.axis_count();
        for axis in 0..axes {
            machine.set_holding_brake(axis, true);
        }
        let mut readings = vec![
            SensorReading {
                x1: 0.0,
                v1: 0.0,
                v1_valid: false,
                a2: 0.0,
                laser: None,
            };
            axes
        ];
        machine.sample_all(0.0, &mut readings);
        Ok(Self {
            chain: Chain::new(devices),
            models,
            machine,
            readings,
            forces: vec![0.0; axes],
            epoch_ns: now_ns,
            faults: FaultSwitches::default(),
            log: TransitionLog::new(),
        })
    }

    /// The ring.
    pub fn chain(&self) -> &Chain {
        &self.chain
    }

    /// The SubDevice at `position`.
    pub fn device(&self, position: usize) -> Option<&SubDevice> {
        self.chain.devices().get(position)
    }

    pub fn roles(&self) -> Vec<DeviceRole> {
        self.models
            .iter()
            .map(|m| match m {
                Model::Servo { axis, .. } => DeviceRole::ServoDrive { axis: *axis },
                Model::Terminal(_) => DeviceRole::AnalogTerminal,
            })
            .collect()
    }

    /// Axis `axis`'s drive.
    pub fn servo(&self, axis: usize) -> Option<&ServoDrive> {
        self.models.iter().find_map(|m| match m {
            Model::Servo { axis: a, drive } if *a == axis => Some(drive),
            _ => None,
        })
    }

    /// The analog terminal at ring position `position`.
    pub fn terminal(&self, position: usize) -> Option<&AnalogTerminal> {
        match self.models.get(position)? {
            Model::Terminal(t) => Some(t),
            Model::Servo { .. } => None,
        }
    }

    /// The machine's true state of `axis`.
    pub fn truth(&self, axis: usize) -> Option<PlantState> {
        (axis < self.machine.axis_count()).then(|| self.machine.machine().state(axis))
    }

    /// The sensor readings of the last frame, one per axis.
    pub fn readings(&self) -> &[SensorReading] {
        &self.readings
    }

    /// The machine's time, s since the bus was built.
    pub fn machine_time(&self) -> f64 {
        self.machine.time()
    }

    /// The force on each axis from the last step, N.
    pub fn forces(&self) -> &[f64] {
        &self.forces
    }

    fn secs(&self, now_ns: u64) -> f64 {
        now_ns.saturating_sub(self.epoch_ns) as f64 * 1e-9
    }

    /// One frame the master sent, arriving at `now_ns`, processed in place (not padded).
    pub fn process(&mut self, frame: &mut [u8], now_ns: u64) -> Disposition {
        let t = self.secs(now_ns);
        self.machine.advance_to(t);
        if let Some(reason) = self.faults.swallow(now_ns) {
            self.chain.poll(now_ns);
            self.step_drives(now_ns);
            return Disposition::Dropped(reason);
        }
        self.write_inputs(t);
        let result = self.chain.process_frame(frame, now_ns);
        self.step_drives(now_ns);
        match result {
            Err(error) => Disposition::Malformed(error),
            Ok(()) => {
                if self.faults.working_counters_to_corrupt > 0 {
                    self.faults.working_counters_to_corrupt -= 1;
                    self.faults.counters.working_counters_corrupted += 1;
                    corrupt_working_counters(frame);
                }
                Disposition::Answer
            }
        }
    }

    /// Time passes without a frame: the machine, the ESCs (watchdog, EEPROM, delayed AL
    /// requests, mailbox) and the drives' firmware.
    pub fn poll(&mut self, now_ns: u64) {
        self.machine.advance_to(self.secs(now_ns));
        self.chain.poll(now_ns);
        self.step_drives(now_ns);
    }

    fn write_inputs(&mut self, t: f64) {
        self.machine.sample_all(t, &mut self.readings);
        for (model, device) in self.models.iter_mut().zip(self.chain.devices_mut()) {
            match model {
                Model::Servo { axis, drive } => {
                    let v1 = self.machine.machine().state(*axis).v1;
                    drive.write_inputs(device, self.readings[*axis].x1, v1);
                }
                Model::Terminal(terminal) => terminal.write_inputs(device, &self.readings),
            }
        }
    }

    /// Every drive acts on the outputs and its motor's speed; the forces and brakes apply from
    /// `now_ns` on.
    fn step_drives(&mut self, now_ns: u64) {
        let t = self.secs(now_ns);
        for (model, device) in self.models.iter_mut().zip(self.chain.devices()) {
            if let Model::Servo { axis, drive } = model {
                let v1 = self.machine.motor_velocity(*axis, t).unwrap_or(f64::NAN);
                let before = drive.state();
                let output = drive.step(device, v1);
                self.log.note(now_ns, *axis, before, drive);
                self.forces[*axis] = output.force;
                self.machine.set_holding_brake(*axis, output.holding_brake);
            }
        }
        self.machine.apply_forces_at(t, &self.forces);
    }

    // The fault switches.

    /// Pulls the cable at `now_ns` for `duration_ns`: frames arriving meanwhile reach no
    /// device and get no answer; the machine and the drives run on.
    pub fn pull_cable(&mut self, now_ns: u64, duration_ns: u64) {
        self.faults.cable_pulled_until_ns = Some(now_ns.saturating_add(duration_ns));
        self.faults.counters.cable_pulls += 1;
    }

    /// Whether the cable is pulled at `now_ns`.
    pub fn cable_pulled(&self, now_ns: u64) -> bool {
        self.faults
            .cable_pulled_until_ns
            .is_some_and(|until| now_ns < until)
    }

    /// Loses the next `n` frames (on top of any still to lose) on the way to the first device.
    pub fn drop_next_frames(&mut self, n: u64) {
        self.faults.frames_to_drop = self.faults.frames_to_drop.saturating_add(n);
    }

    /// Raises a fault in axis `axis`'s drive at `now_ns`: statusword fault bit, 0x603F = `error_code`,
    /// the fault reaction brakes the axis.
    pub fn raise_drive_fault(
        &mut self,
        axis: usize,
        error_code: u16,
        now_ns: u64,
    ) -> Result<(), BusError> {
        let axes = self.machine.axis_count();
        let drive = self
            .models
            .iter_mut()
            .find_map(|m| match m {
                Model::Servo { axis: a, drive } if *a == axis => Some(drive),
                _ => None,
            })
            .ok_or(BusError::NoSuchAxis { axis, axes })?;
        let before = drive.state();
        drive.raise_fault(error_code);
        self.log.note(now_ns, axis, before, drive);
        self.faults.counters.drive_faults_raised += 1;
        Ok(())
    }

    /// Adds one to every working counter of the next `n` answered frames: the master sees a
    /// count no intact ring gives.
    pub fn corrupt_next_working_counters(&mut self, n: u64) {
        self.faults.working_counters_to_corrupt =
            self.faults.working_counters_to_corrupt.saturating_add(n);
    }

    pub fn fault_counters(&self) -> FaultCounters {
        self.faults.counters
    }

    /// The bus as it stands.
    pub fn summary(&self) -> BusSummary {
        let stats = self.chain.stats();
        let devices = self
            .models
            .iter()
            .zip(self.chain.devices())
            .enumerate()
            .map(|(position, (model, device))| {
                let (role, drive) = match model {
                    Model::Servo { axis, drive } => {
                        (DeviceRole::ServoDrive { axis: *axis }, Some(drive))
                    }
                    Model::Terminal(_) => (DeviceRole::AnalogTerminal, None),
                };
                DeviceSummary {
                    position: position as u16,
                    role,
                    al_state: format!("{:?}", device.al_state()),
                    al_status_code: device.al_status_code().0,
                    watchdog_expiries: device.counters().watchdog_expiries,
                    mailbox_requests: device.counters().mailbox_requests,
                    cia402_state: drive.map(|d| State::name(d.state()).to_string()),
                    statusword: drive.map(ServoDrive::statusword),
                    error_code: drive.map(ServoDrive::error_code),
                    servo: drive.map(ServoDrive::counters),
                }
            })
            .collect();
        BusSummary {
            machine_time_s: self.machine.time(),
            frames: stats.frames,
            datagrams: stats.datagrams,
            malformed_frames: stats.malformed_frames,
            faults: self.faults.counters,
            devices,
            axes: (0..self.machine.axis_count())
                .map(|axis| {
                    let s = self.machine.machine().state(axis);
                    AxisEnd {
                        x1: s.x1,
                        v1: s.v1,
                        x2: s.x2,
                    }
                })
                .collect(),
            transitions: self.log.kept.iter().map(|&t| t.into()).collect(),
            transitions_dropped: self.log.dropped,
        }
    }
}

/// Adds one to the working counter of every datagram of a frame the ring accepted.
fn corrupt_working_counters(frame: &mut [u8]) {
    let mut offset = Some(frame::FIRST_DATAGRAM_OFFSET);
    while let Some(at) = offset {
        let (span, next) = frame::span_at(frame, at);
        DatagramMut::at(frame, span).add_wkc(1);
        offset = next;
    }
}
