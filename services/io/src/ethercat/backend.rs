//! The machine's axes as CiA 402 drives (cyclic synchronous torque) and analog input
//! terminals on an EtherCAT bus, behind the [`DriveBackend`] interface.
//!
//! One exchange of the process image at every sample instant (`sample_all`: the inputs
//! latched by the bus for this frame, the outputs of the last command), and one more as soon
//! as a command changes what the drives must do (`apply_forces`), so a command acts when it
//! arrives, as on the simulated backend. The I/O loop's own drive logic stays the master-side
//! view of each drive: its state picks the drive's goal (enabled: Operation enabled with the
//! target torque; quick stopping: the drive's own quick stop; torque off or disabled: switched
//! off), and the CiA 402 sequencer walks the drive there one controlword per exchange.
//!
//! It must not allocate after [`EthercatBackend::open`] (fixed arrays per axis) and it must
//! not decide anything the drive logic decides: it maps and reports.

use super::session::{Session, SessionConfig, SessionError, SubDeviceSetup, Transport};
use crate::backend::DriveBackend;
use crate::drive_logic::DriveState;
use crate::plant::PlantState;
use crate::sensors::SensorReading;
use flexaxis_cia402::master::{Goal, Sequencer, SequencerLimits};
use flexaxis_cia402::objects::{index, RxPdo, SdoValue, SdoWrite, TxPdo, PDO_CONFIGURATION};
use flexaxis_cia402::scaling::{AnalogScaling, DriveScaling, PositionUnwrapper, ScalingError};
use flexaxis_cia402::MODE_CYCLIC_SYNC_TORQUE;
use ipc_types::ethercat::{AnalogChannelSection, IoParams, SubDeviceAddress};
use ipc_types::machine::MAX_AXES;
use ipc_types::messages::FaultFlags;
use ipc_types::run::RunDescription;
use ipc_types::SensorModel;
use std::time::Duration;

/// Bytes of one analog channel in a terminal's inputs: status u16, value i16 (EL31xx-like).
const TERMINAL_CHANNEL_BYTES: usize = 4;
/// A terminal channel's status bits that make its value no reading: underrange, overrange,
/// error.
const TERMINAL_STATUS_INVALID: u16 = 1 << 0 | 1 << 1 | 1 << 6;
/// Largest input image of one SubDevice the backend reads, bytes.
const MAX_INPUTS: usize = 64;

/// Why the EtherCAT backend could not start.
#[derive(Debug, thiserror::Error)]
pub enum EthercatBackendError {
    #[error("the run's io backend is not ethercat")]
    NotEthercat,
    #[error(transparent)]
    Session(#[from] SessionError),
    #[error("axis `{axis}`: {what} {address} is not on the bus (found: {found})")]
    NotOnBus {
        axis: String,
        what: &'static str,
        address: String,
        found: String,
    },
    #[error("axis `{axis}`: {source}")]
    Scaling { axis: String, source: ScalingError },
    #[error("axis `{axis}`: the drive's process image is {inputs} bytes in, {outputs} out; the CST PDOs need {need_in} and {need_out}")]
    Image {
        axis: String,
        inputs: usize,
        outputs: usize,
        need_in: usize,
        need_out: usize,
    },
}

/// One analog channel on the bus.
#[derive(Debug, Clone, Copy)]
struct Channel {
    position: usize,
    offset: usize,
    scaling: AnalogScaling,
}

/// One axis: its drive, its scaling and its sensors' channels.
#[derive(Debug, Clone)]
struct Axis {
    drive: usize,
    scaling: DriveScaling,
    unwrapper: PositionUnwrapper,
    /// Whether the drive's velocity actual is handed on as a measurement: as the axis's
    /// sensor model says (ideal: yes; realistic: the encoder gives position only and the
    /// controller estimates the velocity, as on the simulated backend).
    velocity_measured: bool,
    sequencer: Sequencer,
    accelerometer: Option<Channel>,
    laser: Option<Channel>,
    /// What goes out at the next exchange.
    out: RxPdo,
    /// What came in at the last exchange.
    input: Option<TxPdo>,
    /// The I/O loop's view of the drive.
    state: DriveState,
    /// The force of the target torque sent, N (after the per mille rounding).
    force: f64,
    /// The drive is in fault, or the sequencer gave up: the frame says DRIVE.
    fault: bool,
}

/// The bus's counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct BusCounters {
    pub exchanges: u64,
    pub failed_exchanges: u64,
    /// Exchanges whose working counter was not the group's expected one.
    pub wkc_errors: u64,
    /// The last exchange's round trip, ns.
    pub last_round_trip_ns: u64,
}

/// Longest host stall (the VM stalls both CPUs 2-9 ms) the master rides through by resending,
/// in the bring-up and in the cycle.
pub const RIDE_THROUGH_STALL: Duration = Duration::from_millis(10);

/// How long the master waits for a frame before it resends it: one controller period (within
/// 0.5-20 ms). A lost cyclic frame then costs one period, its sample comes one cycle late, as
/// a real master's would; the timeout cannot be longer for the cyclic frame than for the
/// bring-up, because ethercrab has one timeout for both.
pub fn cyclic_pdu_timeout(rate_hz: f64) -> Duration {
    Duration::from_secs_f64(1.0 / rate_hz)
        .clamp(Duration::from_micros(500), Duration::from_millis(20))
}

/// Resends of a frame before the exchange fails: enough to cover [`RIDE_THROUGH_STALL`].
pub fn pdu_resends(rate_hz: f64) -> usize {
    let timeout = cyclic_pdu_timeout(rate_hz).as_secs_f64();
    (RIDE_THROUGH_STALL.as_secs_f64() / timeout).ceil() as usize
}

/// The EtherCAT backend. See the module doc.
pub struct EthercatBackend {
    session: Session,
    axes: Vec<Axis>,
    expected_wkc: Option<u16>,
    last_wkc: Option<u16>,
    fresh: bool,
    /// The round trip of the last sample's exchange, until the loop takes it.
    sample_round_trip_ns: Option<u64>,
    counters: BusCounters,
}

impl EthercatBackend {
    /// Opens the bus of `run.io` (its interface), configures every drive (modes of operation
    /// 10, the CST PDOs by SDO, the sync-manager watchdog of `runtime.watchdog_ms`), checks
    /// each drive's rated torque 0x6076 against the configuration, and goes to OP.
    pub fn open(run: &RunDescription) -> Result<Self, EthercatBackendError> {
        Self::open_on(run, Transport::RawSocket)
    }

    /// [`EthercatBackend::open`] over `transport` (e.g. the virtual bus in this process).
    pub fn open_on(
        run: &RunDescription,
        transport: Transport,
    ) -> Result<Self, EthercatBackendError> {
        let io: &IoParams = &run.io;
        let interface = io.interface().ok_or(EthercatBackendError::NotEthercat)?;
        if !io.section().is_ethercat() {
            return Err(EthercatBackendError::NotEthercat);
        }
        let names: Vec<&str> = run.names().collect();
        let watchdog = Duration::from_secs_f64(run.runtime.watchdog_ms * 1e-3);
        // Drives addressed by position are configured before OP; a name is resolved after the
        // bus is up, so those drives need a position to be configured (validated below).
        let mut setups = Vec::new();
        for a in &io.axes {
            if let Some(SubDeviceAddress::Position(p)) = a.drive.address() {
                let mut writes = vec![SdoWrite {
                    index: index::MODES_OF_OPERATION,
                    subindex: 0,
                    value: SdoValue::U8(MODE_CYCLIC_SYNC_TORQUE as u8),
                }];
                writes.extend_from_slice(&PDO_CONFIGURATION);
                setups.push(SubDeviceSetup {
                    position: p as usize,
                    writes,
                    reads: vec![(index::RATED_TORQUE, 0)],
                });
            }
        }
        let session = Session::open(SessionConfig {
            interface: interface.to_string(),
            transport,
            pdu_timeout: cyclic_pdu_timeout(run.rate_hz()),
            pdu_retries: pdu_resends(run.rate_hz()),
            watchdog: Some(watchdog),
            setups,
        })?;
        let found = session.subdevices().to_vec();
        let list = || {
            found
                .iter()
                .map(|s| format!("{} {}", s.position, s.name))
                .collect::<Vec<_>>()
                .join(", ")
        };
        let locate = |axis: &str, what: &'static str, address: SubDeviceAddress| {
            found
                .iter()
                .find(|s| match address {
                    SubDeviceAddress::Position(p) => s.position == p as usize,
                    SubDeviceAddress::Name(n) => s.name == n.as_str(),
                })
                .map(|s| s.position)
                .ok_or_else(|| EthercatBackendError::NotOnBus {
                    axis: axis.to_string(),
                    what,
                    address: address.to_string(),
                    found: list(),
                })
        };
        let mut axes = Vec::new();
        for ((a, &name), params) in io.axes.iter().zip(&names).zip(&run.machine.axes) {
            let scaling_err = |source| EthercatBackendError::Scaling {
                axis: name.to_string(),
                source,
            };
            let address = a.drive.address().ok_or(EthercatBackendError::NotOnBus {
                axis: name.to_string(),
                what: "drive",
                address: "(none)".into(),
                found: list(),
            })?;
            let drive = locate(name, "drive", address)?;
            let sub = &found[drive];
            if sub.inputs < TxPdo::SIZE || sub.outputs < RxPdo::SIZE {
                return Err(EthercatBackendError::Image {
                    axis: name.to_string(),
                    inputs: sub.inputs,
                    outputs: sub.outputs,
                    need_in: TxPdo::SIZE,
                    need_out: RxPdo::SIZE,
                });
            }
            let scaling = DriveScaling::new(
                a.drive.force_constant,
                a.drive.counts_per_metre,
                a.drive.rated_torque,
            )
            .map_err(scaling_err)?;
            if let Some(&(_, _, mnm)) = sub
                .read_back
                .iter()
                .find(|(i, s, _)| *i == index::RATED_TORQUE && *s == 0)
            {
                scaling.check_rated_torque(mnm).map_err(scaling_err)?;
            }
            let channel =
                |c: &Option<AnalogChannelSection>, what| -> Result<_, EthercatBackendError> {
                    let Some(c) = c else { return Ok(None) };
                    let address = c.address().ok_or(EthercatBackendError::NotOnBus {
                        axis: name.to_string(),
                        what,
                        address: "(none)".into(),
                        found: list(),
                    })?;
                    Ok(Some(Channel {
                        position: locate(name, what, address)?,
                        offset: c.channel as usize * TERMINAL_CHANNEL_BYTES + 2,
                        scaling: AnalogScaling::new(c.scale, c.offset).map_err(scaling_err)?,
                    }))
                };
            axes.push(Axis {
                drive,
                scaling,
                unwrapper: PositionUnwrapper::new(),
                velocity_measured: params.sensors.model == SensorModel::Ideal,
                sequencer: Sequencer::new(Goal::SwitchOff, SequencerLimits::default()),
                accelerometer: channel(&a.sensors.accelerometer, "accelerometer terminal")?,
                laser: channel(&a.sensors.laser, "laser terminal")?,
                out: RxPdo {
                    controlword: 0,
                    modes_of_operation: MODE_CYCLIC_SYNC_TORQUE,
                    target_torque: 0,
                },
                input: None,
                state: DriveState::Disabled,
                force: 0.0,
                fault: false,
            });
        }
        let mut backend = Self {
            session,
            axes,
            expected_wkc: None,
            last_wkc: None,
            fresh: false,
            sample_round_trip_ns: None,
            counters: BusCounters::default(),
        };
        // The first exchange in OP reads every input once and sets the expected working
        // counter (every SubDevice answering).
        backend.exchange();
        backend.expected_wkc = backend.last_wkc;
        Ok(backend)
    }

    pub fn counters(&self) -> BusCounters {
        self.counters
    }

    pub fn session(&self) -> &Session {
        &self.session
    }

    /// Writes every axis's outputs, exchanges once, reads every axis's inputs and steps its
    /// sequencer (the controlword goes out at the next exchange).
    fn exchange(&mut self) {
        let mut bytes = [0u8; RxPdo::SIZE];
        for a in &self.axes {
            if a.out.encode(&mut bytes).is_ok() {
                self.session.write_outputs(a.drive, &bytes);
            }
        }
        self.counters.exchanges += 1;
        match self.session.exchange() {
            Ok(x) => {
                self.counters.last_round_trip_ns = x.round_trip_ns;
                self.last_wkc = Some(x.working_counter);
                let wkc_ok = self.expected_wkc.is_none_or(|w| w == x.working_counter);
                if !wkc_ok {
                    self.counters.wkc_errors += 1;
                }
                self.fresh = wkc_ok;
            }
            Err(_) => {
                self.counters.failed_exchanges += 1;
                self.fresh = false;
            }
        }
        if !self.fresh {
            return;
        }
        let mut buf = [0u8; MAX_INPUTS];
        for a in &mut self.axes {
            let n = self.session.read_inputs(a.drive, &mut buf);
            let Ok(input) = TxPdo::decode(&buf[..n]) else {
                a.input = None;
                continue;
            };
            a.input = Some(input);
            a.unwrapper.update(input.position_actual);
            match a.sequencer.step(input.statusword) {
                Ok(o) => {
                    a.out.controlword = o.controlword;
                    a.fault = false;
                }
                Err(_) => {
                    a.out.controlword = a.sequencer.safe_controlword();
                    a.fault = true;
                }
            }
        }
    }

    /// Channel `c`'s reading: `None` when the terminal flags it (status bit 0 underrange,
    /// 1 overrange, 6 error: EL31xx-like), or the channel is absent.
    fn analog(&self, c: Option<Channel>) -> Option<f64> {
        let c = c?;
        let mut buf = [0u8; MAX_INPUTS];
        let n = self.session.read_inputs(c.position, &mut buf);
        let start = c.offset - 2;
        let bytes = buf
            .get(start..start + TERMINAL_CHANNEL_BYTES)
            .filter(|_| start + TERMINAL_CHANNEL_BYTES <= n)?;
        let status = u16::from_le_bytes([bytes[0], bytes[1]]);
        if status & TERMINAL_STATUS_INVALID != 0 {
            return None;
        }
        Some(c.scaling.value(i16::from_le_bytes([bytes[2], bytes[3]])))
    }
}

impl DriveBackend for EthercatBackend {
    fn axis_count(&self) -> usize {
        self.axes.len()
    }

    /// The target torques of `forces`; exchanged at once if a drive's target changed, so the
    /// command acts now. A drive not in the enabled state gets no torque target (its own quick
    /// stop or its switched-off state act instead).
    fn apply_forces(&mut self, forces: &[f64]) {
        let mut changed = false;
        for (a, &f) in self.axes.iter_mut().zip(forces) {
            let target = if a.state == DriveState::Enabled {
                a.scaling.force_to_target_torque(f).per_mille
            } else {
                0
            };
            changed |= target != a.out.target_torque;
            a.out.target_torque = target;
            a.force = a.scaling.per_mille_to_force(target);
        }
        if changed {
            self.exchange();
        }
    }

    fn sample(&mut self, axis: usize, t: f64) -> SensorReading {
        let mut out = [crate::io_loop::NO_READING; MAX_AXES];
        self.sample_all(t, &mut out);
        out[axis]
    }

    /// One exchange at the sample instant: the inputs the bus latched for this frame.
    fn sample_all(&mut self, _t: f64, out: &mut [SensorReading]) {
        self.exchange();
        self.sample_round_trip_ns = self.fresh.then_some(self.counters.last_round_trip_ns);
        for (i, r) in out.iter_mut().enumerate().take(self.axes.len()) {
            let a = &self.axes[i];
            let (x1, v1) = match (a.input, a.unwrapper.counts()) {
                (Some(input), Some(counts)) => (
                    a.scaling.counts_to_metres(counts),
                    Some(
                        a.scaling
                            .counts_per_second_to_metres_per_second(input.velocity_actual),
                    ),
                ),
                _ => (0.0, None),
            };
            let v1 = v1.filter(|_| a.velocity_measured);
            *r = SensorReading {
                x1,
                v1: v1.unwrap_or(0.0),
                v1_valid: v1.is_some(),
                // A flagged accelerometer reads NaN: the drive's own sensor checks flag it.
                a2: match a.accelerometer {
                    Some(_) => self.analog(a.accelerometer).unwrap_or(f64::NAN),
                    None => 0.0,
                },
                laser: self.analog(a.laser),
            };
        }
    }

    /// A real bus has no truth.
    fn truth(&self, _axis: usize) -> Option<PlantState> {
        None
    }

    /// The drive's velocity actual (0x606C) of the last exchange.
    fn motor_velocity(&mut self, axis: usize, _t: f64) -> Option<f64> {
        let a = &self.axes[axis];
        a.input.map(|i| {
            a.scaling
                .counts_per_second_to_metres_per_second(i.velocity_actual)
        })
    }

    fn drive_state(&mut self, axis: usize, state: DriveState) {
        let a = &mut self.axes[axis];
        if a.state == state {
            return;
        }
        a.state = state;
        let goal = match state {
            DriveState::Enabled => Goal::OperationEnabled,
            DriveState::QuickStopping(_) => Goal::QuickStop,
            DriveState::Disabled | DriveState::TorqueOff => Goal::SwitchOff,
        };
        if a.sequencer.goal() != goal {
            a.sequencer.set_goal(goal);
        }
    }

    fn hardware_faults(&self, axis: usize) -> u32 {
        let a = &self.axes[axis];
        let drive_fault = a.fault || a.input.is_some_and(|i| i.error_code != 0);
        if drive_fault {
            FaultFlags::DRIVE
        } else {
            0
        }
    }

    fn fresh(&self) -> bool {
        self.fresh
    }

    fn take_round_trip_ns(&mut self) -> Option<u64> {
        self.sample_round_trip_ns.take()
    }

    /// The drives are not synchronised to a sync pulse: the inputs are what the bus saw
    /// when the exchange went out.
    fn samples_when_called(&self) -> bool {
        true
    }

    fn bus_counts(&self) -> Option<ipc_types::summary::BusCounts> {
        let c = self.counters;
        Some(ipc_types::summary::BusCounts {
            exchanges: c.exchanges,
            failed_exchanges: c.failed_exchanges,
            wkc_errors: c.wkc_errors,
        })
    }
}
