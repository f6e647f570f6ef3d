//! The vocabulary of the power drive system state machine: its states, the statusword that
//! shows them (0x6041), and the commands of the controlword (0x6040), with the bit masks of
//! IEC 61800-7-201 (CiA 402).
//!
//! Owns the encodings only; what a state or a command does lives in [`crate::drive`] (the drive
//! side) and [`crate::master`] (the master side). It must not hold state.
//!
//! # Statusword (0x6041)
//! | state | mask | value | bits 6 5 3 2 1 0 |
//! | --- | --- | --- | --- |
//! | Not ready to switch on | 0x004F | 0x0000 | 0 x 0 0 0 0 |
//! | Switch on disabled | 0x004F | 0x0040 | 1 x 0 0 0 0 |
//! | Ready to switch on | 0x006F | 0x0021 | 0 1 0 0 0 1 |
//! | Switched on | 0x006F | 0x0023 | 0 1 0 0 1 1 |
//! | Operation enabled | 0x006F | 0x0027 | 0 1 0 1 1 1 |
//! | Quick stop active | 0x006F | 0x0007 | 0 0 0 1 1 1 |
//! | Fault reaction active | 0x004F | 0x000F | 0 x 1 1 1 1 |
//! | Fault | 0x004F | 0x0008 | 0 x 1 0 0 0 |
//!
//! Bit 0 ready to switch on, 1 switched on, 2 operation enabled, 3 fault, 4 voltage enabled,
//! 5 quick stop (active LOW: 0 while a quick stop is active), 6 switch on disabled, 7 warning,
//! 9 remote, 10 target reached, 11 internal limit active, 12 (cyclic synchronous modes) the drive
//! follows the command value.
//!
//! # Controlword (0x6040)
//! | command | mask | value | bits 7 3 2 1 0 |
//! | --- | --- | --- | --- |
//! | Shutdown | 0x0087 | 0x0006 | 0 x 1 1 0 |
//! | Switch on | 0x008F | 0x0007 | 0 0 1 1 1 |
//! | Disable voltage | 0x0082 | 0x0000 | 0 x x 0 x |
//! | Quick stop | 0x0086 | 0x0002 | 0 x 0 1 x |
//! | Disable operation | 0x008F | 0x0007 | 0 0 1 1 1 |
//! | Enable operation | 0x008F | 0x000F | 0 1 1 1 1 |
//! | Fault reset | 0x0080 | edge 0 -> 1 | ^ x x x x |
//!
//! Bit 0 switch on, 1 enable voltage, 2 quick stop (active LOW), 3 enable operation, 7 fault
//! reset, 8 halt. Switch on and disable operation are the same bits: which one a controlword is
//! depends on the state it arrives in. With bit 7 = 0 the five masks partition every
//! controlword; with bit 7 held at 1 (after its edge) no command is given.

use std::fmt;

/// The states of the power drive system (IEC 61800-7-201, figure "state machine").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum State {
    NotReadyToSwitchOn,
    SwitchOnDisabled,
    ReadyToSwitchOn,
    SwitchedOn,
    OperationEnabled,
    QuickStopActive,
    FaultReactionActive,
    Fault,
}

impl State {
    /// Every state, in the order of the standard's figure.
    pub const ALL: [State; 8] = [
        State::NotReadyToSwitchOn,
        State::SwitchOnDisabled,
        State::ReadyToSwitchOn,
        State::SwitchedOn,
        State::OperationEnabled,
        State::QuickStopActive,
        State::FaultReactionActive,
        State::Fault,
    ];

    /// (mask, value) of the state's bits in the statusword.
    pub const fn statusword_pattern(self) -> (u16, u16) {
        match self {
            State::NotReadyToSwitchOn => (0x004F, 0x0000),
            State::SwitchOnDisabled => (0x004F, 0x0040),
            State::ReadyToSwitchOn => (0x006F, 0x0021),
            State::SwitchedOn => (0x006F, 0x0023),
            State::OperationEnabled => (0x006F, 0x0027),
            State::QuickStopActive => (0x006F, 0x0007),
            State::FaultReactionActive => (0x004F, 0x000F),
            State::Fault => (0x004F, 0x0008),
        }
    }

    /// The state a statusword shows; `None` for a bit pattern no state has (a drive that
    /// answers one is broken or not a CiA 402 drive).
    pub fn from_statusword(statusword: u16) -> Option<State> {
        State::ALL.into_iter().find(|s| {
            let (mask, value) = s.statusword_pattern();
            statusword & mask == value
        })
    }

    /// Stable name, as the standard writes it.
    pub const fn name(self) -> &'static str {
        match self {
            State::NotReadyToSwitchOn => "Not ready to switch on",
            State::SwitchOnDisabled => "Switch on disabled",
            State::ReadyToSwitchOn => "Ready to switch on",
            State::SwitchedOn => "Switched on",
            State::OperationEnabled => "Operation enabled",
            State::QuickStopActive => "Quick stop active",
            State::FaultReactionActive => "Fault reaction active",
            State::Fault => "Fault",
        }
    }
}

impl fmt::Display for State {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Bits of the statusword (0x6041).
pub mod statusword {
    pub const READY_TO_SWITCH_ON: u16 = 1 << 0;
    pub const SWITCHED_ON: u16 = 1 << 1;
    pub const OPERATION_ENABLED: u16 = 1 << 2;
    pub const FAULT: u16 = 1 << 3;
    pub const VOLTAGE_ENABLED: u16 = 1 << 4;
    /// Active low: 0 while a quick stop is active.
    pub const QUICK_STOP: u16 = 1 << 5;
    pub const SWITCH_ON_DISABLED: u16 = 1 << 6;
    pub const WARNING: u16 = 1 << 7;
    pub const REMOTE: u16 = 1 << 9;
    pub const TARGET_REACHED: u16 = 1 << 10;
    pub const INTERNAL_LIMIT_ACTIVE: u16 = 1 << 11;
    /// Cyclic synchronous modes: the drive follows the command value (target torque used).
    pub const FOLLOWS_COMMAND: u16 = 1 << 12;
}

/// Bits and command values of the controlword (0x6040).
pub mod controlword {
    pub const SWITCH_ON: u16 = 1 << 0;
    pub const ENABLE_VOLTAGE: u16 = 1 << 1;
    /// Active low: 0 commands a quick stop.
    pub const QUICK_STOP: u16 = 1 << 2;
    pub const ENABLE_OPERATION: u16 = 1 << 3;
    /// Acts on its 0 -> 1 edge.
    pub const FAULT_RESET: u16 = 1 << 7;
    pub const HALT: u16 = 1 << 8;

    /// Shutdown: to Ready to switch on.
    pub const SHUTDOWN: u16 = 0x0006;
    /// Switch on: Ready to switch on -> Switched on.
    pub const SWITCH_ON_COMMAND: u16 = 0x0007;
    /// Disable operation: Operation enabled -> Switched on (the same bits as switch on).
    pub const DISABLE_OPERATION: u16 = 0x0007;
    /// Enable operation: to Operation enabled.
    pub const ENABLE_OPERATION_COMMAND: u16 = 0x000F;
    /// Disable voltage: to Switch on disabled, power stage off at once.
    pub const DISABLE_VOLTAGE: u16 = 0x0000;
    /// Quick stop: Operation enabled -> Quick stop active (elsewhere: Switch on disabled).
    pub const QUICK_STOP_COMMAND: u16 = 0x0002;
    /// The high half of the fault reset edge (sent after a controlword with bit 7 clear).
    pub const FAULT_RESET_COMMAND: u16 = 0x0080;
}

/// A command the controlword gives, decoded with the masks of the module's table.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Command {
    Shutdown,
    /// Switch on, or disable operation: the same bits (0x07), meaning by state.
    SwitchOn,
    DisableVoltage,
    QuickStop,
    EnableOperation,
    /// The 0 -> 1 edge of bit 7.
    FaultReset,
}

impl Command {
    /// The command of `controlword` given the previous controlword the drive received (bit 7's
    /// edge needs it); `None` while bit 7 stays high (no command until it falls).
    pub fn decode(controlword: u16, previous: u16) -> Option<Command> {
        use self::controlword as cw;
        let reset_high = controlword & cw::FAULT_RESET != 0;
        if reset_high {
            return (previous & cw::FAULT_RESET == 0).then_some(Command::FaultReset);
        }
        Some(if controlword & 0x0082 == 0x0000 {
            Command::DisableVoltage
        } else if controlword & 0x0086 == 0x0002 {
            Command::QuickStop
        } else if controlword & 0x0087 == 0x0006 {
            Command::Shutdown
        } else if controlword & 0x008F == 0x0007 {
            Command::SwitchOn
        } else {
            debug_assert_eq!(controlword & 0x008F, 0x000F);
            Command::EnableOperation
        })
    }

    /// The canonical controlword of the command (fault reset: its high half, bit 7 alone).
    pub const fn controlword(self) -> u16 {
        use self::controlword as cw;
        match self {
            Command::Shutdown => cw::SHUTDOWN,
            Command::SwitchOn => cw::SWITCH_ON_COMMAND,
            Command::DisableVoltage => cw::DISABLE_VOLTAGE,
            Command::QuickStop => cw::QUICK_STOP_COMMAND,
            Command::EnableOperation => cw::ENABLE_OPERATION_COMMAND,
            Command::FaultReset => cw::FAULT_RESET_COMMAND,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn every_state_pattern_decodes_to_its_state_with_any_other_bits() {
        for s in State::ALL {
            let (mask, value) = s.statusword_pattern();
            assert_eq!(State::from_statusword(value), Some(s), "{s}");
            assert_eq!(State::from_statusword(value | !mask), Some(s), "{s}");
        }
    }

    #[test]
    fn bit_patterns_of_no_state_are_refused() {
        // Ready to switch on without its quick stop bit, fault with operation enabled only...
        for sw in [0x0001, 0x0003, 0x0021 | 0x0040, 0x000C, 0x0002] {
            assert_eq!(State::from_statusword(sw), None, "{sw:#06x}");
        }
    }

    #[test]
    fn the_canonical_controlwords_decode_to_their_commands() {
        for c in [
            Command::Shutdown,
            Command::SwitchOn,
            Command::DisableVoltage,
            Command::QuickStop,
            Command::EnableOperation,
        ] {
            assert_eq!(Command::decode(c.controlword(), 0), Some(c), "{c:?}");
        }
        assert_eq!(
            Command::decode(controlword::FAULT_RESET_COMMAND, 0x000F),
            Some(Command::FaultReset)
        );
    }

    #[test]
    fn fault_reset_acts_on_the_rising_edge_only() {
        assert_eq!(Command::decode(0x0080, 0x0000), Some(Command::FaultReset));
        assert_eq!(Command::decode(0x0080, 0x0080), None);
        assert_eq!(Command::decode(0x008F, 0x0080), None);
        assert_eq!(
            Command::decode(0x000F, 0x0080),
            Some(Command::EnableOperation)
        );
    }

    #[test]
    fn the_standards_dont_care_bits_do_not_change_the_command() {
        // Shutdown 0 x 1 1 0, disable voltage 0 x x 0 x, quick stop 0 x 0 1 x.
        assert_eq!(Command::decode(0x000E, 0), Some(Command::Shutdown));
        for cw in [0x0001, 0x0004, 0x0005, 0x0008, 0x000D] {
            assert_eq!(
                Command::decode(cw, 0),
                Some(Command::DisableVoltage),
                "{cw:#x}"
            );
        }
        for cw in [0x0003, 0x000A, 0x000B] {
            assert_eq!(Command::decode(cw, 0), Some(Command::QuickStop), "{cw:#x}");
        }
        // Halt and the mode-specific bits are not part of the state machine's commands.
        assert_eq!(
            Command::decode(0x010F | 0x0070, 0),
            Some(Command::EnableOperation)
        );
    }

    proptest! {
        #[test]
        fn a_controlword_without_bit_7_matches_exactly_one_command_mask(cw in any::<u16>()) {
            let cw = cw & !controlword::FAULT_RESET;
            let matches = [(0x0087u16, 0x0006u16), (0x008F, 0x0007), (0x0082, 0x0000),
                (0x0086, 0x0002), (0x008F, 0x000F)]
                .iter()
                .filter(|(m, v)| cw & m == *v)
                .count();
            prop_assert_eq!(matches, 1);
            prop_assert!(Command::decode(cw, 0).is_some());
        }

        #[test]
        fn at_most_one_state_matches_a_statusword(sw in any::<u16>()) {
            let n = State::ALL.iter().filter(|s| {
                let (m, v) = s.statusword_pattern();
                sw & m == v
            }).count();
            prop_assert!(n <= 1);
        }
    }
}
