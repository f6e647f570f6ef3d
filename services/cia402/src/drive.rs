//! The drive side of the CiA 402 state machine: what a drive does with the controlwords it
//! receives and its own events, and the statusword it answers with.
//!
//! Owns the transitions, the error code (0x603F), the quick stop option code (0x605A) and what
//! the power stage may do in each state ([`PowerStage`]). It must not integrate any motion: its
//! host (the virtual drive) brakes or applies torque as [`DriveStateMachine::power_stage`] says
//! and reports back with [`DriveEvent`]s (standstill reached, fault reaction done).
//!
//! # Transitions (IEC 61800-7-201, numbered as the standard)
//! | # | from | to | on |
//! | --- | --- | --- | --- |
//! | 0 | (power on) | Not ready to switch on | [`DriveStateMachine::new`] |
//! | 1 | Not ready to switch on | Switch on disabled | [`DriveEvent::InitDone`] |
//! | 2 | Switch on disabled | Ready to switch on | Shutdown |
//! | 3 | Ready to switch on | Switched on | Switch on |
//! | 3+4 | Ready to switch on | Operation enabled | Enable operation (switch on + enable) |
//! | 4 | Switched on | Operation enabled | Enable operation |
//! | 5 | Operation enabled | Switched on | Disable operation |
//! | 6 | Switched on | Ready to switch on | Shutdown |
//! | 7 | Ready to switch on | Switch on disabled | Disable voltage, Quick stop |
//! | 8 | Operation enabled | Ready to switch on | Shutdown |
//! | 9 | Operation enabled | Switch on disabled | Disable voltage |
//! | 10 | Switched on | Switch on disabled | Disable voltage, Quick stop |
//! | 11 | Operation enabled | Quick stop active | Quick stop |
//! | 12 | Quick stop active | Switch on disabled | Disable voltage; [`DriveEvent::Standstill`] with option code 1..=4 |
//! | 11+12 | Operation enabled | Switch on disabled | Quick stop with option code 0 (power stage off at once) |
//! | 13 | any but Fault reaction active, Fault | Fault reaction active | [`DriveEvent::FaultRaised`] |
//! | 14 | Fault reaction active | Fault | [`DriveEvent::FaultReactionDone`] |
//! | 15 | Fault | Switch on disabled | Fault reset (bit 7's rising edge), once the fault's cause is gone |
//! | 16 | Quick stop active | Operation enabled | Enable operation, with option code 5..=8 |
//!
//! Any other command leaves the state as it is (a drive ignores a command its state has no
//! transition for). A fault raised during Fault reaction active or Fault keeps the first error
//! code; a fault reset clears the error code.
//!
//! # Power stage by state
//! | state | [`PowerStage`] |
//! | --- | --- |
//! | Not ready, Switch on disabled, Ready to switch on, Switched on, Fault | Off |
//! | Operation enabled, mode 10 (cyclic synchronous torque) | Torque (target torque applied) |
//! | Operation enabled, no supported mode | ZeroTorque |
//! | Quick stop active, moving | Stop(ramp of the option code) |
//! | Quick stop active, at standstill (option code 5..=8) | Hold |
//! | Fault reaction active | FaultReaction (the host brakes, then reports done) |
//!
//! Statusword bit 4 (voltage enabled) is set in Ready to switch on, Switched on, Operation
//! enabled and Quick stop active: the states an enable-voltage command holds. Bit 9 (remote) is
//! set from construction (the controlword is in charge); bits 7 (warning), 10 (target reached)
//! and 11 (internal limit) are the host's ([`DriveStateMachine::set_flags`]); bit 12 is set in
//! Operation enabled with mode 10.

use crate::words::{statusword as sw, Command, State};

/// Modes of operation (0x6060) value of cyclic synchronous torque mode.
pub const MODE_CYCLIC_SYNC_TORQUE: i8 = 10;

/// Why a value was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum DriveError {
    #[error(
        "quick stop option code (0x605A) = {value}: must be in 0..=8 (the standard's codes; \
             manufacturer-specific codes are not emulated)"
    )]
    QuickStopOption { value: i16 },
    #[error(
        "modes of operation (0x6060) = {value}: must be 0 (no mode) or 10 (cyclic \
             synchronous torque), the only mode this drive runs"
    )]
    UnsupportedMode { value: i8 },
}

/// How a quick stop decelerates (0x605A codes 1/5, 2/6, 3/7, 4/8).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopRamp {
    SlowDown,
    QuickStop,
    CurrentLimit,
    VoltageLimit,
}

/// The quick stop option code (0x605A): what a quick stop does and where it ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QuickStopOption {
    /// Code 0: disable the drive function at once (power stage off, the axis coasts); the
    /// drive goes to Switch on disabled.
    DisableDrive,
    /// Codes 1..=4: brake with the ramp, then Switch on disabled.
    StopThenDisable(StopRamp),
    /// Codes 5..=8: brake with the ramp, then stay in Quick stop active holding standstill.
    StopThenHold(StopRamp),
}

impl QuickStopOption {
    /// The usual default of drives: code 2 (quick stop ramp, then Switch on disabled).
    pub const DEFAULT: QuickStopOption = QuickStopOption::StopThenDisable(StopRamp::QuickStop);

    pub fn from_code(value: i16) -> Result<Self, DriveError> {
        let ramp = |c: i16| match c {
            1 => StopRamp::SlowDown,
            2 => StopRamp::QuickStop,
            3 => StopRamp::CurrentLimit,
            _ => StopRamp::VoltageLimit,
        };
        match value {
            0 => Ok(QuickStopOption::DisableDrive),
            1..=4 => Ok(QuickStopOption::StopThenDisable(ramp(value))),
            5..=8 => Ok(QuickStopOption::StopThenHold(ramp(value - 4))),
            _ => Err(DriveError::QuickStopOption { value }),
        }
    }

    pub fn code(self) -> i16 {
        let ramp = |r| match r {
            StopRamp::SlowDown => 1,
            StopRamp::QuickStop => 2,
            StopRamp::CurrentLimit => 3,
            StopRamp::VoltageLimit => 4,
        };
        match self {
            QuickStopOption::DisableDrive => 0,
            QuickStopOption::StopThenDisable(r) => ramp(r),
            QuickStopOption::StopThenHold(r) => ramp(r) + 4,
        }
    }
}

/// What the power stage may do now.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PowerStage {
    /// No torque; the power stage is off.
    Off,
    /// Operation enabled in cyclic synchronous torque mode: apply the target torque.
    Torque,
    /// Operation enabled without a mode the drive runs: power stage on, no torque.
    ZeroTorque,
    /// Quick stop active: brake with this ramp, then report [`DriveEvent::Standstill`].
    Stop(StopRamp),
    /// Quick stop active at standstill (option codes 5..=8): hold zero speed.
    Hold,
    /// Fault reaction active: the drive's own reaction (braking), then
    /// [`DriveEvent::FaultReactionDone`].
    FaultReaction,
}

/// An event inside the drive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DriveEvent {
    /// The drive finished its initialisation (transition 1).
    InitDone,
    /// A fault occurred, with its error code for 0x603F (transition 13). Its cause is present
    /// until [`DriveEvent::FaultCauseGone`]: a fault reset does nothing before.
    FaultRaised { error_code: u16 },
    /// The cause of the fault is gone (a fault reset may now succeed).
    FaultCauseGone,
    /// The fault reaction finished (transition 14).
    FaultReactionDone,
    /// The axis reached standstill: ends a quick stop (transition 12 with option code 1..=4).
    Standstill,
}

/// A change of state: from, to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StateChange {
    pub from: State,
    pub to: State,
}

/// Host-owned statusword bits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct HostFlags {
    /// Bit 7.
    pub warning: bool,
    /// Bit 10.
    pub target_reached: bool,
    /// Bit 11: e.g. the target torque was clipped to the drive's limit.
    pub internal_limit: bool,
}

/// The drive-side state machine (see the module doc).
#[derive(Debug, Clone)]
pub struct DriveStateMachine {
    state: State,
    previous_controlword: u16,
    error_code: u16,
    fault_cause_present: bool,
    quick_stop_option: QuickStopOption,
    standstill: bool,
    mode: i8,
    flags: HostFlags,
}

impl DriveStateMachine {
    /// Transition 0: Not ready to switch on, no mode, no fault.
    pub fn new(quick_stop_option: QuickStopOption) -> Self {
        Self {
            state: State::NotReadyToSwitchOn,
            previous_controlword: 0,
            error_code: 0,
            fault_cause_present: false,
            quick_stop_option,
            standstill: false,
            mode: 0,
            flags: HostFlags::default(),
        }
    }

    pub fn state(&self) -> State {
        self.state
    }

    /// The error code object 0x603F (0: no fault).
    pub fn error_code(&self) -> u16 {
        self.error_code
    }

    pub fn quick_stop_option(&self) -> QuickStopOption {
        self.quick_stop_option
    }

    /// An SDO write of 0x605A.
    pub fn set_quick_stop_option(&mut self, code: i16) -> Result<(), DriveError> {
        self.quick_stop_option = QuickStopOption::from_code(code)?;
        Ok(())
    }

    /// Modes of operation display (0x6061).
    pub fn mode_display(&self) -> i8 {
        self.mode
    }

    /// Modes of operation (0x6060), from the process data or an SDO: 0 or 10.
    pub fn set_mode_of_operation(&mut self, mode: i8) -> Result<(), DriveError> {
        if mode != 0 && mode != MODE_CYCLIC_SYNC_TORQUE {
            return Err(DriveError::UnsupportedMode { value: mode });
        }
        self.mode = mode;
        Ok(())
    }

    pub fn set_flags(&mut self, flags: HostFlags) {
        self.flags = flags;
    }

    pub fn power_stage(&self) -> PowerStage {
        match self.state {
            State::OperationEnabled if self.mode == MODE_CYCLIC_SYNC_TORQUE => PowerStage::Torque,
            State::OperationEnabled => PowerStage::ZeroTorque,
            State::QuickStopActive if self.standstill => PowerStage::Hold,
            State::QuickStopActive => match self.quick_stop_option {
                QuickStopOption::StopThenDisable(r) | QuickStopOption::StopThenHold(r) => {
                    PowerStage::Stop(r)
                }
                // Code 0 never rests in Quick stop active (transition 11+12).
                QuickStopOption::DisableDrive => PowerStage::Off,
            },
            State::FaultReactionActive => PowerStage::FaultReaction,
            _ => PowerStage::Off,
        }
    }

    /// The statusword (0x6041): the state's bits and the others of the module doc.
    pub fn statusword(&self) -> u16 {
        let mut word = self.state.statusword_pattern().1 | sw::REMOTE;
        if matches!(
            self.state,
            State::ReadyToSwitchOn
                | State::SwitchedOn
                | State::OperationEnabled
                | State::QuickStopActive
        ) {
            word |= sw::VOLTAGE_ENABLED;
        }
        if self.power_stage() == PowerStage::Torque {
            word |= sw::FOLLOWS_COMMAND;
        }
        for (on, bit) in [
            (self.flags.warning, sw::WARNING),
            (self.flags.target_reached, sw::TARGET_REACHED),
            (self.flags.internal_limit, sw::INTERNAL_LIMIT_ACTIVE),
        ] {
            if on {
                word |= bit;
            }
        }
        word
    }

    /// Acts on one received controlword (0x6040); returns the change it caused.
    pub fn on_controlword(&mut self, controlword: u16) -> Option<StateChange> {
        let command = Command::decode(controlword, self.previous_controlword);
        self.previous_controlword = controlword;
        let to = self.next_on_command(command?)?;
        Some(self.go(to))
    }

    /// Acts on an internal event; returns the change it caused.
    pub fn on_event(&mut self, event: DriveEvent) -> Option<StateChange> {
        let to = match (self.state, event) {
            (State::NotReadyToSwitchOn, DriveEvent::InitDone) => State::SwitchOnDisabled,
            (State::FaultReactionActive | State::Fault, DriveEvent::FaultRaised { .. }) => {
                self.fault_cause_present = true;
                return None;
            }
            (_, DriveEvent::FaultRaised { error_code }) => {
                self.fault_cause_present = true;
                self.error_code = error_code;
                State::FaultReactionActive
            }
            (_, DriveEvent::FaultCauseGone) => {
                self.fault_cause_present = false;
                return None;
            }
            (State::FaultReactionActive, DriveEvent::FaultReactionDone) => State::Fault,
            (State::QuickStopActive, DriveEvent::Standstill) => match self.quick_stop_option {
                QuickStopOption::StopThenHold(_) => {
                    self.standstill = true;
                    return None;
                }
                _ => State::SwitchOnDisabled,
            },
            _ => return None,
        };
        Some(self.go(to))
    }

    fn next_on_command(&self, command: Command) -> Option<State> {
        use Command as C;
        use State as S;
        Some(match (self.state, command) {
            (S::SwitchOnDisabled, C::Shutdown) => S::ReadyToSwitchOn,
            (S::ReadyToSwitchOn, C::SwitchOn) => S::SwitchedOn,
            (S::ReadyToSwitchOn, C::EnableOperation) => S::OperationEnabled,
            (S::ReadyToSwitchOn, C::DisableVoltage | C::QuickStop) => S::SwitchOnDisabled,
            (S::SwitchedOn, C::EnableOperation) => S::OperationEnabled,
            (S::SwitchedOn, C::Shutdown) => S::ReadyToSwitchOn,
            (S::SwitchedOn, C::DisableVoltage | C::QuickStop) => S::SwitchOnDisabled,
            (S::OperationEnabled, C::SwitchOn) => S::SwitchedOn,
            (S::OperationEnabled, C::Shutdown) => S::ReadyToSwitchOn,
            (S::OperationEnabled, C::DisableVoltage) => S::SwitchOnDisabled,
            (S::OperationEnabled, C::QuickStop) => match self.quick_stop_option {
                QuickStopOption::DisableDrive => S::SwitchOnDisabled,
                _ => S::QuickStopActive,
            },
            (S::QuickStopActive, C::DisableVoltage) => S::SwitchOnDisabled,
            (S::QuickStopActive, C::EnableOperation)
                if matches!(self.quick_stop_option, QuickStopOption::StopThenHold(_)) =>
            {
                S::OperationEnabled
            }
            (S::Fault, C::FaultReset) if !self.fault_cause_present => S::SwitchOnDisabled,
            _ => return None,
        })
    }

    fn go(&mut self, to: State) -> StateChange {
        let from = self.state;
        if from == State::Fault && to == State::SwitchOnDisabled {
            self.error_code = 0;
        }
        if to == State::QuickStopActive {
            self.standstill = false;
        }
        self.state = to;
        StateChange { from, to }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::words::controlword as cw;
    use State as S;

    /// A drive driven into `state` through the standard's transitions, option code `option`.
    pub(crate) fn drive_in(state: State, option: QuickStopOption) -> DriveStateMachine {
        let mut d = DriveStateMachine::new(option);
        d.set_mode_of_operation(MODE_CYCLIC_SYNC_TORQUE).unwrap();
        let walk: &[u16] = match state {
            S::NotReadyToSwitchOn => {
                return d;
            }
            S::SwitchOnDisabled => &[],
            S::ReadyToSwitchOn => &[cw::SHUTDOWN],
            S::SwitchedOn => &[cw::SHUTDOWN, cw::SWITCH_ON_COMMAND],
            S::OperationEnabled => &[
                cw::SHUTDOWN,
                cw::SWITCH_ON_COMMAND,
                cw::ENABLE_OPERATION_COMMAND,
            ],
            S::QuickStopActive => &[
                cw::SHUTDOWN,
                cw::SWITCH_ON_COMMAND,
                cw::ENABLE_OPERATION_COMMAND,
                cw::QUICK_STOP_COMMAND,
            ],
            S::FaultReactionActive | S::Fault => &[],
        };
        d.on_event(DriveEvent::InitDone);
        for &w in walk {
            d.on_controlword(w);
        }
        if matches!(state, S::FaultReactionActive | S::Fault) {
            d.on_event(DriveEvent::FaultRaised { error_code: 0x5530 });
            d.on_event(DriveEvent::FaultCauseGone);
            if state == S::Fault {
                d.on_event(DriveEvent::FaultReactionDone);
            }
        }
        assert_eq!(d.state(), state);
        d
    }

    enum Input {
        Word(u16),
        Event(DriveEvent),
    }
    use Input::{Event, Word};

    fn apply(d: &mut DriveStateMachine, input: &Input) -> Option<StateChange> {
        match *input {
            Word(w) => d.on_controlword(w),
            Event(e) => d.on_event(e),
        }
    }

    const HOLD: QuickStopOption = QuickStopOption::StopThenHold(StopRamp::QuickStop);
    const DISABLE: QuickStopOption = QuickStopOption::DEFAULT;

    #[test]
    fn every_transition_of_the_standards_table() {
        let fault = Event(DriveEvent::FaultRaised { error_code: 0x2310 });
        let cases: Vec<(&str, State, QuickStopOption, Input, State)> = vec![
            (
                "1",
                S::NotReadyToSwitchOn,
                DISABLE,
                Event(DriveEvent::InitDone),
                S::SwitchOnDisabled,
            ),
            (
                "2",
                S::SwitchOnDisabled,
                DISABLE,
                Word(cw::SHUTDOWN),
                S::ReadyToSwitchOn,
            ),
            (
                "3",
                S::ReadyToSwitchOn,
                DISABLE,
                Word(cw::SWITCH_ON_COMMAND),
                S::SwitchedOn,
            ),
            (
                "3+4",
                S::ReadyToSwitchOn,
                DISABLE,
                Word(cw::ENABLE_OPERATION_COMMAND),
                S::OperationEnabled,
            ),
            (
                "4",
                S::SwitchedOn,
                DISABLE,
                Word(cw::ENABLE_OPERATION_COMMAND),
                S::OperationEnabled,
            ),
            (
                "5",
                S::OperationEnabled,
                DISABLE,
                Word(cw::DISABLE_OPERATION),
                S::SwitchedOn,
            ),
            (
                "6",
                S::SwitchedOn,
                DISABLE,
                Word(cw::SHUTDOWN),
                S::ReadyToSwitchOn,
            ),
            (
                "7 dv",
                S::ReadyToSwitchOn,
                DISABLE,
                Word(cw::DISABLE_VOLTAGE),
                S::SwitchOnDisabled,
            ),
            (
                "7 qs",
                S::ReadyToSwitchOn,
                DISABLE,
                Word(cw::QUICK_STOP_COMMAND),
                S::SwitchOnDisabled,
            ),
            (
                "8",
                S::OperationEnabled,
                DISABLE,
                Word(cw::SHUTDOWN),
                S::ReadyToSwitchOn,
            ),
            (
                "9",
                S::OperationEnabled,
                DISABLE,
                Word(cw::DISABLE_VOLTAGE),
                S::SwitchOnDisabled,
            ),
            (
                "10 dv",
                S::SwitchedOn,
                DISABLE,
                Word(cw::DISABLE_VOLTAGE),
                S::SwitchOnDisabled,
            ),
            (
                "10 qs",
                S::SwitchedOn,
                DISABLE,
                Word(cw::QUICK_STOP_COMMAND),
                S::SwitchOnDisabled,
            ),
            (
                "11",
                S::OperationEnabled,
                DISABLE,
                Word(cw::QUICK_STOP_COMMAND),
                S::QuickStopActive,
            ),
            (
                "11 hold",
                S::OperationEnabled,
                HOLD,
                Word(cw::QUICK_STOP_COMMAND),
                S::QuickStopActive,
            ),
            (
                "11+12 code 0",
                S::OperationEnabled,
                QuickStopOption::DisableDrive,
                Word(cw::QUICK_STOP_COMMAND),
                S::SwitchOnDisabled,
            ),
            (
                "12 dv",
                S::QuickStopActive,
                DISABLE,
                Word(cw::DISABLE_VOLTAGE),
                S::SwitchOnDisabled,
            ),
            (
                "12 dv hold",
                S::QuickStopActive,
                HOLD,
                Word(cw::DISABLE_VOLTAGE),
                S::SwitchOnDisabled,
            ),
            (
                "12 standstill",
                S::QuickStopActive,
                DISABLE,
                Event(DriveEvent::Standstill),
                S::SwitchOnDisabled,
            ),
            (
                "13 from not ready",
                S::NotReadyToSwitchOn,
                DISABLE,
                fault,
                S::FaultReactionActive,
            ),
            (
                "13 from sod",
                S::SwitchOnDisabled,
                DISABLE,
                Event(DriveEvent::FaultRaised { error_code: 1 }),
                S::FaultReactionActive,
            ),
            (
                "13 from rtso",
                S::ReadyToSwitchOn,
                DISABLE,
                Event(DriveEvent::FaultRaised { error_code: 1 }),
                S::FaultReactionActive,
            ),
            (
                "13 from so",
                S::SwitchedOn,
                DISABLE,
                Event(DriveEvent::FaultRaised { error_code: 1 }),
                S::FaultReactionActive,
            ),
            (
                "13 from oe",
                S::OperationEnabled,
                DISABLE,
                Event(DriveEvent::FaultRaised { error_code: 1 }),
                S::FaultReactionActive,
            ),
            (
                "13 from qsa",
                S::QuickStopActive,
                DISABLE,
                Event(DriveEvent::FaultRaised { error_code: 1 }),
                S::FaultReactionActive,
            ),
            (
                "14",
                S::FaultReactionActive,
                DISABLE,
                Event(DriveEvent::FaultReactionDone),
                S::Fault,
            ),
            (
                "15",
                S::Fault,
                DISABLE,
                Word(cw::FAULT_RESET_COMMAND),
                S::SwitchOnDisabled,
            ),
            (
                "16",
                S::QuickStopActive,
                HOLD,
                Word(cw::ENABLE_OPERATION_COMMAND),
                S::OperationEnabled,
            ),
        ];
        for (name, from, option, input, to) in cases {
            let mut d = drive_in(from, option);
            let change = apply(&mut d, &input);
            assert_eq!(change, Some(StateChange { from, to }), "transition {name}");
            assert_eq!(d.state(), to, "transition {name}");
            assert_eq!(
                S::from_statusword(d.statusword()),
                Some(to),
                "transition {name}"
            );
        }
    }

    #[test]
    fn a_command_without_a_transition_leaves_the_state() {
        let words = [
            cw::SHUTDOWN,
            cw::SWITCH_ON_COMMAND,
            cw::DISABLE_VOLTAGE,
            cw::QUICK_STOP_COMMAND,
            cw::ENABLE_OPERATION_COMMAND,
            cw::FAULT_RESET_COMMAND,
        ];
        let allowed = |s: State, w: u16, option: QuickStopOption| -> bool {
            match s {
                S::NotReadyToSwitchOn | S::FaultReactionActive => false,
                S::SwitchOnDisabled => w == cw::SHUTDOWN,
                S::ReadyToSwitchOn => w != cw::SHUTDOWN && w != cw::FAULT_RESET_COMMAND,
                S::SwitchedOn => w != cw::SWITCH_ON_COMMAND && w != cw::FAULT_RESET_COMMAND,
                S::OperationEnabled => {
                    w != cw::ENABLE_OPERATION_COMMAND && w != cw::FAULT_RESET_COMMAND
                }
                S::QuickStopActive => {
                    w == cw::DISABLE_VOLTAGE
                        || (w == cw::ENABLE_OPERATION_COMMAND && option == HOLD)
                }
                S::Fault => w == cw::FAULT_RESET_COMMAND,
            }
        };
        for option in [DISABLE, HOLD] {
            for s in S::ALL {
                for w in words {
                    let mut d = drive_in(s, option);
                    let change = d.on_controlword(w);
                    assert_eq!(
                        change.is_some(),
                        allowed(s, w, option),
                        "{s} on {w:#06x} ({option:?}): {change:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn events_outside_their_state_are_ignored() {
        for s in S::ALL {
            for e in [
                DriveEvent::InitDone,
                DriveEvent::FaultReactionDone,
                DriveEvent::Standstill,
            ] {
                let applies = matches!(
                    (s, e),
                    (S::NotReadyToSwitchOn, DriveEvent::InitDone)
                        | (S::FaultReactionActive, DriveEvent::FaultReactionDone)
                        | (S::QuickStopActive, DriveEvent::Standstill)
                );
                let mut d = drive_in(s, DISABLE);
                assert_eq!(d.on_event(e).is_some(), applies, "{s} on {e:?}");
            }
        }
    }

    #[test]
    fn a_fault_reset_waits_for_the_cause_to_go_and_needs_a_new_edge() {
        let mut d = drive_in(S::OperationEnabled, DISABLE);
        d.on_event(DriveEvent::FaultRaised { error_code: 0x7500 });
        d.on_event(DriveEvent::FaultRaised { error_code: 0x1234 });
        assert_eq!(d.error_code(), 0x7500, "the first fault's code is kept");
        d.on_event(DriveEvent::FaultReactionDone);
        assert_eq!(d.on_controlword(0x0000), None);
        assert_eq!(
            d.on_controlword(cw::FAULT_RESET_COMMAND),
            None,
            "cause present"
        );
        d.on_event(DriveEvent::FaultCauseGone);
        assert_eq!(
            d.on_controlword(cw::FAULT_RESET_COMMAND),
            None,
            "no new edge"
        );
        assert_eq!(d.state(), S::Fault);
        assert_ne!(d.statusword() & sw::FAULT, 0);
        d.on_controlword(0x0000);
        assert_eq!(
            d.on_controlword(cw::FAULT_RESET_COMMAND),
            Some(StateChange {
                from: S::Fault,
                to: S::SwitchOnDisabled
            })
        );
        assert_eq!(d.error_code(), 0);
        assert_eq!(d.statusword() & sw::FAULT, 0);
    }

    #[test]
    fn torque_only_in_operation_enabled_and_the_stop_as_the_option_code_says() {
        for s in S::ALL {
            let d = drive_in(s, DISABLE);
            let expected = match s {
                S::OperationEnabled => PowerStage::Torque,
                S::QuickStopActive => PowerStage::Stop(StopRamp::QuickStop),
                S::FaultReactionActive => PowerStage::FaultReaction,
                _ => PowerStage::Off,
            };
            assert_eq!(d.power_stage(), expected, "{s}");
        }
        let mut d = drive_in(S::QuickStopActive, HOLD);
        assert_eq!(d.power_stage(), PowerStage::Stop(StopRamp::QuickStop));
        assert_eq!(d.on_event(DriveEvent::Standstill), None);
        assert_eq!(d.power_stage(), PowerStage::Hold);
        assert_eq!(d.state(), S::QuickStopActive);
        d.on_controlword(cw::ENABLE_OPERATION_COMMAND);
        assert_eq!(d.power_stage(), PowerStage::Torque);
        d.on_controlword(cw::QUICK_STOP_COMMAND);
        assert_eq!(
            d.power_stage(),
            PowerStage::Stop(StopRamp::QuickStop),
            "a new stop brakes"
        );

        let mut d = drive_in(S::OperationEnabled, DISABLE);
        d.set_mode_of_operation(0).unwrap();
        assert_eq!(d.power_stage(), PowerStage::ZeroTorque);
        assert_eq!(d.statusword() & sw::FOLLOWS_COMMAND, 0);
        assert_eq!(
            d.set_mode_of_operation(8),
            Err(DriveError::UnsupportedMode { value: 8 })
        );
    }

    #[test]
    fn statusword_carries_voltage_remote_and_the_hosts_bits() {
        for s in S::ALL {
            let d = drive_in(s, DISABLE);
            let word = d.statusword();
            let voltage = matches!(
                s,
                S::ReadyToSwitchOn | S::SwitchedOn | S::OperationEnabled | S::QuickStopActive
            );
            assert_eq!(word & sw::VOLTAGE_ENABLED != 0, voltage, "{s}");
            assert_ne!(word & sw::REMOTE, 0, "{s}");
            assert_eq!(
                word & sw::QUICK_STOP != 0,
                matches!(s, S::ReadyToSwitchOn | S::SwitchedOn | S::OperationEnabled),
                "{s}"
            );
        }
        let mut d = drive_in(S::OperationEnabled, DISABLE);
        assert_eq!(
            d.statusword(),
            0x0027 | sw::VOLTAGE_ENABLED | sw::REMOTE | sw::FOLLOWS_COMMAND
        );
        d.set_flags(HostFlags {
            warning: true,
            target_reached: true,
            internal_limit: true,
        });
        let word = d.statusword();
        for bit in [sw::WARNING, sw::TARGET_REACHED, sw::INTERNAL_LIMIT_ACTIVE] {
            assert_ne!(word & bit, 0, "{bit:#x}");
        }
        assert_eq!(S::from_statusword(word), Some(S::OperationEnabled));
    }

    #[test]
    fn quick_stop_option_codes_round_trip_and_reserved_codes_are_refused() {
        for code in 0..=8 {
            assert_eq!(QuickStopOption::from_code(code).unwrap().code(), code);
        }
        for code in [-1, 9, 100, i16::MIN] {
            assert_eq!(
                QuickStopOption::from_code(code),
                Err(DriveError::QuickStopOption { value: code })
            );
        }
        assert_eq!(QuickStopOption::DEFAULT.code(), 2);
        let mut d = DriveStateMachine::new(QuickStopOption::DEFAULT);
        assert!(d.set_quick_stop_option(9).is_err());
        assert_eq!(d.quick_stop_option(), QuickStopOption::DEFAULT);
        d.set_quick_stop_option(6).unwrap();
        assert_eq!(d.quick_stop_option(), HOLD);
    }
}
