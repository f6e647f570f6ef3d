//! The CiA 402 servo drive behind one emulated SubDevice: what a drive's firmware does between
//! two frames.
//!
//! Owns the drive's reading of its RxPDO (controlword, modes of operation, target torque) and
//! writing of its TxPDO (statusword, mode display, position, velocity and torque actual, error
//! code), always through the dictionary's current PDO layout (the master remaps in PRE-OP);
//! the state machine of `flexaxis-cia402` stepped from them; the force its power stage puts on
//! the axis, including the braking of a quick stop and of the fault reaction (the physics of
//! the simulated drive, `flexaxis_io::drive_logic`); and the command watchdog: the ESC's
//! outputs stop being valid while the drive is Operation enabled (its sync-manager watchdog
//! expired, or the master left OP) and the drive faults with [`SM_WATCHDOG_ERROR_CODE`]. It
//! must not integrate the machine or read a clock: the bus passes the motor's state in and
//! applies the force that comes out.

use flexaxis_cia402::drive::{
    DriveEvent, DriveStateMachine, HostFlags, PowerStage, QuickStopOption, StopRamp,
};
use flexaxis_cia402::objects::index;
use flexaxis_cia402::{DriveScaling, ScalingError, State};
use flexaxis_esc::coe::{CoeValue, ObjectDictionary, ObjectError, PdoDirection, ProcessDataLayout};
use flexaxis_esc::sii::DeviceDescription;
use flexaxis_esc::{AlState, SubDevice};
use flexaxis_io::drive_logic::STANDSTILL_SPEED;
use ipc_types::config::RuntimeSection;
use ipc_types::ethercat::DriveSection;
use ipc_types::machine::AxisPlant;
use serde::Serialize;

use crate::shared_coe::{generated_subdevice, DeviceBuildError, SharedCoe, INPUTS_SM, OUTPUTS_SM};

/// 0x603F after the sync-manager watchdog stopped the drive: CiA 301's emergency code for a
/// lost cyclic master (life guard / heartbeat error), the standard code closest to "no valid
/// outputs within the watchdog time". The ESC shows its own AL status code 0x001B beside it.
pub const SM_WATCHDOG_ERROR_CODE: u16 = 0x8130;

/// One drive's settings, SI units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServoParams {
    pub scaling: DriveScaling,
    /// Largest force the power stage applies, N (the axis plant's).
    pub force_limit: f64,
    /// Mass a stop decelerates, kg (m1 + m2, or the rigid mass).
    pub total_mass: f64,
    /// Deceleration of a quick stop and of the fault reaction, m/s^2.
    pub quick_stop_decel: f64,
}

impl ServoParams {
    /// The drive of one axis: its `[axis.drive]` scaling, its plant's mass and force limit, and
    /// `runtime.quick_stop_decel`.
    pub fn for_axis(
        drive: &DriveSection,
        plant: &AxisPlant,
        runtime: &RuntimeSection,
    ) -> Result<Self, ScalingError> {
        Ok(Self {
            scaling: DriveScaling::new(
                drive.force_constant,
                drive.counts_per_metre,
                drive.rated_torque,
            )?,
            force_limit: plant.force_limit(),
            total_mass: plant.total_mass(),
            quick_stop_decel: runtime.quick_stop_decel,
        })
    }
}

/// What the power stage does from now until the next step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PowerOutput {
    /// Force on the axis, N, within the force limit.
    pub force: f64,
    /// The motor's holding brake is engaged (no torque).
    pub holding_brake: bool,
}

/// What the drive did that the wire does not show.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, serde::Deserialize)]
pub struct ServoCounters {
    /// Faults raised because the outputs stopped being valid in Operation enabled.
    pub watchdog_faults: u64,
    /// Faults raised through [`ServoDrive::raise_fault`].
    pub injected_faults: u64,
    /// Quick stops and fault reactions that ran to standstill.
    pub stops_completed: u64,
    /// Steps whose target torque had to be clipped to the force limit.
    pub torque_limited: u64,
    /// Values of 0x6060 or 0x605A the drive refused (counted once per new value).
    pub refused_values: u64,
    /// Dictionary accesses that failed (an object missing or of another type).
    pub object_errors: u64,
}

/// The two layouts as the master's assignment gives them, fixed from SAFE-OP on.
#[derive(Debug, Clone)]
struct Layouts {
    rx: ProcessDataLayout,
    tx: ProcessDataLayout,
}

/// One CiA 402 servo drive in cyclic synchronous torque mode.
#[derive(Debug)]
pub struct ServoDrive {
    params: ServoParams,
    coe: SharedCoe,
    state_machine: DriveStateMachine,
    layouts: Option<Layouts>,
    /// Sign of the motor speed the stop in progress brakes (0: no stop running).
    braking: f64,
    watchdog_fault_present: bool,
    last_refused: Option<(u16, i16)>,
    output: PowerOutput,
    counters: ServoCounters,
}

impl ServoDrive {
    /// The drive and its SubDevice (flexaxis's generated servo SII and dictionary, rated torque
    /// 0x6076 set from the scaling), in INIT, power stage off, holding brake engaged.
    pub fn new(params: ServoParams) -> Result<(Self, SubDevice), DeviceBuildError> {
        const DEVICE: &str = "servo drive";
        let mut dictionary = ObjectDictionary::flexaxis_servo_drive();
        let rated = params.scaling.rated_torque_mnm();
        dictionary
            .set(index::RATED_TORQUE, 0, rated)
            .map_err(|source| DeviceBuildError::Object {
                device: DEVICE,
                index: index::RATED_TORQUE,
                subindex: 0,
                source,
            })?;
        let (subdevice, coe) = generated_subdevice(
            DEVICE,
            &DeviceDescription::flexaxis_servo_drive(),
            dictionary,
        )?;
        let drive = Self {
            params,
            coe,
            state_machine: DriveStateMachine::new(QuickStopOption::DEFAULT),
            layouts: None,
            braking: 0.0,
            watchdog_fault_present: false,
            last_refused: None,
            output: PowerOutput {
                force: 0.0,
                holding_brake: true,
            },
            counters: ServoCounters::default(),
        };
        Ok((drive, subdevice))
    }

    pub fn params(&self) -> &ServoParams {
        &self.params
    }

    /// The dictionary the master reaches over SDO.
    pub fn coe(&self) -> &SharedCoe {
        &self.coe
    }

    pub fn state(&self) -> State {
        self.state_machine.state()
    }

    pub fn statusword(&self) -> u16 {
        self.state_machine.statusword()
    }

    /// 0x603F.
    pub fn error_code(&self) -> u16 {
        self.state_machine.error_code()
    }

    pub fn power_stage(&self) -> PowerStage {
        self.state_machine.power_stage()
    }

    /// What the last [`ServoDrive::step`] decided.
    pub fn output(&self) -> PowerOutput {
        self.output
    }

    pub fn counters(&self) -> ServoCounters {
        self.counters
    }

    /// A fault inside the drive (the fault campaign's drive fault): the fault reaction brakes
    /// the axis and the drive ends in Fault showing `error_code`. Its cause is gone at once, so
    /// the master's fault reset succeeds.
    pub fn raise_fault(&mut self, error_code: u16) {
        self.counters.injected_faults += 1;
        self.state_machine
            .on_event(DriveEvent::FaultRaised { error_code });
        self.state_machine.on_event(DriveEvent::FaultCauseGone);
    }

    /// Fills the TxPDO of `device` for the master's next read: motor position `x1` (m) and
    /// velocity `v1` (m/s), and the drive's own state. Nothing before SAFE-OP.
    pub fn write_inputs(&mut self, device: &mut SubDevice, x1: f64, v1: f64) {
        if !self.refresh_layouts(device.al_state()) {
            return;
        }
        let scaling = &self.params.scaling;
        let torque_actual = {
            let per_mille = (self.output.force / scaling.force_per_mille()).round();
            per_mille.clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16
        };
        let position = scaling.metres_to_position_actual(x1);
        let velocity = scaling.metres_per_second_to_velocity_actual(v1);
        let statusword = self.state_machine.statusword();
        let mode = self.state_machine.mode_display();
        let error_code = self.state_machine.error_code();
        let mut errors = 0;
        {
            let mut server = self.coe.lock();
            let dictionary = server.dictionary_mut();
            errors += set(dictionary, index::STATUSWORD, statusword);
            errors += set(dictionary, index::MODES_OF_OPERATION_DISPLAY, mode);
            errors += set(dictionary, index::POSITION_ACTUAL_VALUE, position);
            errors += set(dictionary, index::VELOCITY_ACTUAL_VALUE, velocity);
            errors += set(dictionary, index::TORQUE_ACTUAL_VALUE, torque_actual);
            errors += set(dictionary, index::ERROR_CODE, error_code);
            let layouts = self.layouts.as_ref().expect("refreshed above");
            if let Some(buffer) = device.inputs_mut(INPUTS_SM) {
                if buffer.len() >= layouts.tx.byte_length()
                    && dictionary.write_process_data(&layouts.tx, buffer).is_err()
                {
                    errors += 1;
                }
            }
        }
        self.counters.object_errors += errors;
    }

    /// One step of the firmware after a frame (or a poll without one), the motor at velocity
    /// `v1` (m/s): the master's outputs if they are valid, else the watchdog; the state
    /// machine; the force from now on.
    pub fn step(&mut self, device: &SubDevice, v1: f64) -> PowerOutput {
        if self.state_machine.state() == State::NotReadyToSwitchOn {
            self.state_machine.on_event(DriveEvent::InitDone);
        }
        self.refresh_layouts(device.al_state());
        let outputs_valid = device.outputs_valid();
        let commands = self.read_commands(device, outputs_valid);
        self.apply_settings(commands.mode, commands.quick_stop_option);
        if outputs_valid {
            if self.watchdog_fault_present {
                self.watchdog_fault_present = false;
                self.state_machine.on_event(DriveEvent::FaultCauseGone);
            }
            self.state_machine.on_controlword(commands.controlword);
        } else if matches!(
            self.state_machine.power_stage(),
            PowerStage::Torque | PowerStage::ZeroTorque
        ) {
            self.counters.watchdog_faults += 1;
            self.watchdog_fault_present = true;
            self.state_machine.on_event(DriveEvent::FaultRaised {
                error_code: SM_WATCHDOG_ERROR_CODE,
            });
        }
        self.output = self.power(commands.target_torque, v1);
        self.output
    }

    /// The force of the power stage's state, ending a stop that reached standstill.
    fn power(&mut self, target_torque: i16, v1: f64) -> PowerOutput {
        let stage = self.state_machine.power_stage();
        let decel = match stage {
            PowerStage::Stop(StopRamp::CurrentLimit) => {
                Some(self.params.force_limit / self.params.total_mass)
            }
            PowerStage::Stop(_) | PowerStage::FaultReaction => Some(self.params.quick_stop_decel),
            _ => None,
        };
        let Some(decel) = decel else {
            self.braking = 0.0;
            return self.steady_power(stage, target_torque);
        };
        match self.braking_force(v1, decel) {
            Some(force) => PowerOutput {
                force,
                holding_brake: false,
            },
            None => {
                self.counters.stops_completed += 1;
                let event = if stage == PowerStage::FaultReaction {
                    DriveEvent::FaultReactionDone
                } else {
                    DriveEvent::Standstill
                };
                self.state_machine.on_event(event);
                let stage = self.state_machine.power_stage();
                self.steady_power(stage, target_torque)
            }
        }
    }

    /// The force of a power stage that does not brake.
    fn steady_power(&mut self, stage: PowerStage, target_torque: i16) -> PowerOutput {
        let (force, limited) = match stage {
            PowerStage::Torque => {
                let force = self.params.scaling.per_mille_to_force(target_torque);
                let limit = self.params.force_limit;
                (force.clamp(-limit, limit), force.abs() > limit)
            }
            _ => (0.0, false),
        };
        self.counters.torque_limited += u64::from(limited);
        self.state_machine.set_flags(HostFlags {
            internal_limit: limited,
            ..HostFlags::default()
        });
        PowerOutput {
            force,
            holding_brake: matches!(stage, PowerStage::Off | PowerStage::Hold),
        }
    }

    /// The braking force of a stop at `decel` with the motor at `v1`, or `None` at standstill:
    /// the simulated drive's rule (`flexaxis_io::drive_logic`): `-sign(v1) m decel` within the
    /// force limit, until the speed is below [`STANDSTILL_SPEED`] or changes its sign.
    fn braking_force(&mut self, v1: f64, decel: f64) -> Option<f64> {
        let at_standstill = v1.is_nan() || v1.abs() < STANDSTILL_SPEED;
        if self.braking == 0.0 && !at_standstill {
            self.braking = v1.signum();
        }
        if at_standstill || self.braking * v1 < 0.0 {
            self.braking = 0.0;
            return None;
        }
        let limit = self.params.force_limit;
        Some((-self.braking * self.params.total_mass * decel).clamp(-limit, limit))
    }

    /// Keeps the layouts from SAFE-OP on (the assignment cannot change there); `false` while
    /// there are none (before SAFE-OP, or a mapping the dictionary cannot lay out).
    fn refresh_layouts(&mut self, al_state: AlState) -> bool {
        if !matches!(al_state, AlState::SafeOp | AlState::Op) {
            self.layouts = None;
            return false;
        }
        if self.layouts.is_none() {
            let server = self.coe.lock();
            let dictionary = server.dictionary();
            let layout = |direction| dictionary.process_data_layout(direction);
            match (layout(PdoDirection::Rx), layout(PdoDirection::Tx)) {
                (Ok(rx), Ok(tx)) => self.layouts = Some(Layouts { rx, tx }),
                _ => self.counters.object_errors += 1,
            }
        }
        self.layouts.is_some()
    }

    /// The master's commands: the RxPDO copied into the dictionary when the outputs are valid,
    /// then the objects as they stand (an object not mapped keeps its SDO-written value).
    fn read_commands(&mut self, device: &SubDevice, outputs_valid: bool) -> Commands {
        let mut server = self.coe.lock();
        let dictionary = server.dictionary_mut();
        let mut errors = 0;
        if outputs_valid {
            if let (Some(layouts), Some(outputs)) = (&self.layouts, device.outputs(OUTPUTS_SM)) {
                if outputs.len() < layouts.rx.byte_length()
                    || dictionary.read_process_data(&layouts.rx, outputs).is_err()
                {
                    errors += 1;
                }
            }
        }
        let dictionary = &*dictionary;
        let commands = Commands {
            controlword: get(dictionary, index::CONTROLWORD, 0, &mut errors),
            mode: get(dictionary, index::MODES_OF_OPERATION, 0, &mut errors),
            target_torque: get(dictionary, index::TARGET_TORQUE, 0, &mut errors),
            quick_stop_option: get(
                dictionary,
                index::QUICK_STOP_OPTION_CODE,
                QuickStopOption::DEFAULT.code(),
                &mut errors,
            ),
        };
        drop(server);
        self.counters.object_errors += errors;
        commands
    }

    /// Modes of operation and the quick stop option code as the master last wrote them; a
    /// value the drive cannot run is refused (counted once) and the previous one kept.
    fn apply_settings(&mut self, mode: i8, quick_stop_option: i16) {
        let mode_refused = self.state_machine.set_mode_of_operation(mode).is_err();
        let option_refused = self
            .state_machine
            .set_quick_stop_option(quick_stop_option)
            .is_err();
        let refused = (mode_refused || option_refused).then_some((
            if mode_refused {
                index::MODES_OF_OPERATION
            } else {
                index::QUICK_STOP_OPTION_CODE
            },
            if mode_refused {
                i16::from(mode)
            } else {
                quick_stop_option
            },
        ));
        if refused.is_some() && refused != self.last_refused {
            self.counters.refused_values += 1;
        }
        self.last_refused = refused;
    }
}

#[derive(Debug, Clone, Copy)]
struct Commands {
    controlword: u16,
    mode: i8,
    target_torque: i16,
    quick_stop_option: i16,
}

fn set<T: CoeValue>(dictionary: &mut ObjectDictionary, index: u16, value: T) -> u64 {
    u64::from(dictionary.set(index, 0, value).is_err())
}

/// Subindex 0 of `index`, or `default` (counted in `errors`) if the dictionary lacks it.
fn get<T: CoeValue>(dictionary: &ObjectDictionary, index: u16, default: T, errors: &mut u64) -> T {
    dictionary.get(index, 0).unwrap_or_else(|_: ObjectError| {
        *errors += 1;
        default
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn drive() -> ServoDrive {
        let params = ServoParams {
            scaling: DriveScaling::new(250.0, 1e6, 40.0).unwrap(),
            force_limit: 1e4,
            total_mass: 396.0,
            quick_stop_decel: 10.0,
        };
        ServoDrive::new(params).unwrap().0
    }

    #[test]
    fn the_rated_torque_is_the_scaling_s_and_the_drive_starts_braked() {
        let d = drive();
        let rated: u32 = d
            .coe()
            .lock()
            .dictionary()
            .get(index::RATED_TORQUE, 0)
            .unwrap();
        assert_eq!(rated, 40_000);
        assert_eq!(d.state(), State::NotReadyToSwitchOn);
        assert!(d.output().holding_brake);
    }

    #[test]
    fn braking_pushes_against_the_speed_and_ends_at_its_sign_change() {
        let mut d = drive();
        assert_eq!(d.braking_force(0.5, 10.0), Some(-3960.0));
        assert_eq!(d.braking_force(0.1, 10.0), Some(-3960.0));
        assert_eq!(d.braking_force(-0.002, 10.0), None, "through zero");
        assert_eq!(d.braking_force(-0.5, 10.0), Some(3960.0), "a new stop");
        assert_eq!(
            d.braking_force(-0.0005, 10.0),
            None,
            "below standstill speed"
        );
        assert_eq!(
            d.braking_force(f64::NAN, 10.0),
            None,
            "unknown speed: standstill"
        );
        assert_eq!(
            d.braking_force(1.0, 100.0),
            Some(-1e4),
            "within the force limit"
        );
    }

    proptest! {
        #[test]
        fn the_brake_force_never_exceeds_the_limit_nor_pushes_along_the_speed(
            v in -5.0f64..5.0, decel in 0.1f64..100.0,
        ) {
            let mut d = drive();
            if let Some(f) = d.braking_force(v, decel) {
                prop_assert!(f.abs() <= 1e4);
                prop_assert!(f * v < 0.0);
            }
        }
    }
}
