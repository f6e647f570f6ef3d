//! The master side of the CiA 402 state machine: given the statusword each cycle, the
//! controlword that walks a drive to the goal (Operation enabled, a quick stop, or voltage off).
//!
//! Owns the sequence and its bounds; it must not touch process data or clocks (the caller calls
//! [`Sequencer::step`] once per cycle with the statusword it received, and sends the returned
//! controlword in the same cycle's outputs).
//!
//! # Sequence to Operation enabled
//! | state seen | controlword sent | expected next state |
//! | --- | --- | --- |
//! | Not ready to switch on | 0x0000 (wait) | Switch on disabled (the drive's own init) |
//! | Switch on disabled | 0x0006 shutdown | Ready to switch on |
//! | Ready to switch on | 0x0007 switch on | Switched on |
//! | Switched on | 0x000F enable operation | Operation enabled |
//! | Operation enabled | 0x000F (goal reached) | - |
//! | Quick stop active | 0x000F enable operation | Operation enabled (code 5..=8), or the drive finishes its stop and goes to Switch on disabled (1..=4) |
//! | Fault reaction active | 0x0000 (wait) | Fault |
//! | Fault | 0x0080 (bit 7's rising edge), held; retried through 0x0000 every [`SequencerLimits::fault_reset_interval`] cycles | Switch on disabled |
//! | (no state: bad bits) | 0x0000 | - |
//!
//! Bounds: the drive may stay in one state (the goal aside) for at most
//! [`SequencerLimits::max_cycles_in_state`] cycles, and a fault may be reset at most
//! [`SequencerLimits::max_fault_resets`] times in one walk; beyond either, [`Sequencer::step`]
//! returns a [`SequencerError`] with the state it got stuck in.
//!
//! Once Operation enabled was reached, the sequencer never walks the drive back by itself: a
//! drive that leaves it (a fault, its own quick stop) is [`SequencerError::LeftGoal`], and a
//! fault is reset only when the goal is set again. A master whose controller froze must not
//! find its axis re-enabled after a transient fault before the controller has seen it.
//!
//! After an error, every cycle returns it until [`Sequencer::set_goal`] (which restarts the
//! bounds); the caller sends [`Sequencer::safe_controlword`] meanwhile: quick stop (an axis
//! still in Operation enabled brakes, the other states go to Switch on disabled), or disable
//! voltage under [`Goal::SwitchOff`].
//!
//! # Quick stop and switch off
//! [`Goal::QuickStop`] sends 0x0002 (from Operation enabled: Quick stop active, the drive
//! brakes); it is reached in Quick stop active or Switch on disabled (where a quick stop ends,
//! and where it sends the states other than Operation enabled). [`Goal::SwitchOff`] sends 0x0000
//! disable voltage, reached in Switch on disabled. A drive in Fault stays there under both (the
//! goal is reached: no torque).

use crate::words::{controlword as cw, State};

/// Where the sequencer walks the drive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Goal {
    /// Operation enabled: torque follows the target torque.
    OperationEnabled,
    /// A quick stop: brake as the drive's option code 0x605A says.
    QuickStop,
    /// Voltage off (disable voltage): no torque at once, the axis coasts.
    SwitchOff,
}

/// The sequencer's bounds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SequencerLimits {
    /// Cycles the drive may stay in one state other than the goal. Default 1000 (1 s at
    /// 1 kHz: a drive's initialisation or fault reaction takes a while).
    pub max_cycles_in_state: u32,
    /// Fault resets tried in one walk to the goal. Default 3.
    pub max_fault_resets: u32,
    /// Cycles between two fault resets while the drive stays in Fault (a reset is refused while
    /// the fault's cause is present). Default 100.
    pub fault_reset_interval: u32,
}

impl Default for SequencerLimits {
    fn default() -> Self {
        Self {
            max_cycles_in_state: 1000,
            max_fault_resets: 3,
            fault_reset_interval: 100,
        }
    }
}

/// Why the walk to the goal stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum SequencerError {
    #[error(
        "drive stuck in {} (statusword {statusword:#06x}) for {cycles} cycles \
         (limit {limit}) while sending controlword {controlword:#06x}",
        state.map_or("no CiA 402 state", State::name)
    )]
    Stuck {
        /// The state it stayed in (`None`: its statusword shows no state).
        state: Option<State>,
        statusword: u16,
        cycles: u32,
        limit: u32,
        controlword: u16,
    },
    #[error("drive still in Fault after {resets} fault resets (limit {limit}): its cause stays")]
    FaultPersists { resets: u32, limit: u32 },
    #[error(
        "drive left Operation enabled for {} (statusword {statusword:#06x}); set the goal \
         again to walk it back",
        state.map_or("no CiA 402 state", State::name)
    )]
    LeftGoal {
        state: Option<State>,
        statusword: u16,
    },
}

/// What one cycle of the sequencer decided.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SequencerOutput {
    /// The controlword to send this cycle.
    pub controlword: u16,
    /// The state the statusword showed.
    pub state: Option<State>,
    /// The drive is in the goal's state.
    pub reached: bool,
}

/// The master's sequencer (see the module doc).
#[derive(Debug, Clone)]
pub struct Sequencer {
    goal: Goal,
    limits: SequencerLimits,
    last_state: Option<Option<State>>,
    cycles_in_state: u32,
    fault_resets: u32,
    cycles_since_reset: u32,
    last_controlword: u16,
    reached_once: bool,
    failed: Option<SequencerError>,
}

impl Sequencer {
    /// A sequencer with goal `goal`.
    pub fn new(goal: Goal, limits: SequencerLimits) -> Self {
        Self {
            goal,
            limits,
            last_state: None,
            cycles_in_state: 0,
            fault_resets: 0,
            cycles_since_reset: 0,
            last_controlword: cw::DISABLE_VOLTAGE,
            reached_once: false,
            failed: None,
        }
    }

    pub fn goal(&self) -> Goal {
        self.goal
    }

    /// A new goal; the bounds start again.
    pub fn set_goal(&mut self, goal: Goal) {
        self.goal = goal;
        self.cycles_in_state = 0;
        self.fault_resets = 0;
        self.last_state = None;
        self.reached_once = false;
        self.failed = None;
    }

    /// One cycle: the controlword for the statusword received. After an error, every cycle
    /// returns the same error until [`Sequencer::set_goal`]; send
    /// [`Sequencer::safe_controlword`] then.
    pub fn step(&mut self, statusword: u16) -> Result<SequencerOutput, SequencerError> {
        let state = State::from_statusword(statusword);
        self.cycles_since_reset = self.cycles_since_reset.saturating_add(1);
        if self.last_state == Some(state) {
            self.cycles_in_state = self.cycles_in_state.saturating_add(1);
        } else {
            self.last_state = Some(state);
            self.cycles_in_state = 1;
        }
        if let Some(e) = self.failed {
            self.last_controlword = self.safe_controlword();
            return Err(e);
        }
        let (controlword, reached) = self.decide(state);
        if self.reached_once && !reached && self.goal == Goal::OperationEnabled {
            return Err(self.fail(SequencerError::LeftGoal { state, statusword }));
        }
        self.reached_once |= reached;
        if !reached && self.cycles_in_state > self.limits.max_cycles_in_state {
            return Err(self.fail(SequencerError::Stuck {
                state,
                statusword,
                cycles: self.cycles_in_state,
                limit: self.limits.max_cycles_in_state,
                controlword,
            }));
        }
        if controlword & cw::FAULT_RESET != 0 && self.last_controlword & cw::FAULT_RESET == 0 {
            if self.fault_resets >= self.limits.max_fault_resets {
                return Err(self.fail(SequencerError::FaultPersists {
                    resets: self.fault_resets,
                    limit: self.limits.max_fault_resets,
                }));
            }
            self.fault_resets += 1;
            self.cycles_since_reset = 0;
            // A reset that works leaves Fault; one that does not gets the state's full bound.
            self.cycles_in_state = 0;
        }
        self.last_controlword = controlword;
        Ok(SequencerOutput {
            controlword,
            state,
            reached,
        })
    }

    /// The controlword to send once the sequencer gave up: quick stop, or disable voltage
    /// under [`Goal::SwitchOff`].
    pub fn safe_controlword(&self) -> u16 {
        match self.goal {
            Goal::SwitchOff => cw::DISABLE_VOLTAGE,
            Goal::OperationEnabled | Goal::QuickStop => cw::QUICK_STOP_COMMAND,
        }
    }

    fn fail(&mut self, e: SequencerError) -> SequencerError {
        self.failed = Some(e);
        self.last_controlword = self.safe_controlword();
        e
    }

    fn decide(&self, state: Option<State>) -> (u16, bool) {
        use State as S;
        let Some(state) = state else {
            return (cw::DISABLE_VOLTAGE, false);
        };
        match self.goal {
            Goal::OperationEnabled => match state {
                S::NotReadyToSwitchOn | S::FaultReactionActive => (cw::DISABLE_VOLTAGE, false),
                S::SwitchOnDisabled => (cw::SHUTDOWN, false),
                S::ReadyToSwitchOn => (cw::SWITCH_ON_COMMAND, false),
                S::SwitchedOn | S::QuickStopActive => (cw::ENABLE_OPERATION_COMMAND, false),
                S::OperationEnabled => (cw::ENABLE_OPERATION_COMMAND, true),
                S::Fault => (self.fault_reset_half(), false),
            },
            Goal::QuickStop => (
                cw::QUICK_STOP_COMMAND,
                matches!(state, S::QuickStopActive | S::SwitchOnDisabled | S::Fault),
            ),
            Goal::SwitchOff => (
                cw::DISABLE_VOLTAGE,
                matches!(state, S::SwitchOnDisabled | S::Fault),
            ),
        }
    }

    /// Bit 7 rises, stays high for the interval, falls for one cycle, and rises again.
    fn fault_reset_half(&self) -> u16 {
        let high = self.last_controlword & cw::FAULT_RESET != 0;
        if !high || self.cycles_since_reset < self.limits.fault_reset_interval {
            cw::FAULT_RESET_COMMAND
        } else {
            cw::DISABLE_VOLTAGE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drive::{
        DriveEvent, DriveStateMachine, QuickStopOption, StopRamp, MODE_CYCLIC_SYNC_TORQUE,
    };
    use crate::words::Command;
    use proptest::prelude::*;

    /// The drive side's host: finishes initialisation, quick stops and fault reactions after
    /// `delay` cycles each, and removes a fault's cause after `cause_cycles`.
    struct Bench {
        drive: DriveStateMachine,
        delay: u32,
        cause_cycles: Option<u32>,
        in_state: u32,
        since_fault: u32,
    }

    impl Bench {
        fn new(drive: DriveStateMachine, delay: u32, cause_cycles: Option<u32>) -> Self {
            Self {
                drive,
                delay,
                cause_cycles,
                in_state: 0,
                since_fault: 0,
            }
        }

        fn cycle(&mut self, seq: &mut Sequencer) -> Result<SequencerOutput, SequencerError> {
            let out = seq.step(self.drive.statusword());
            let word = out.map_or_else(|_| seq.safe_controlword(), |o| o.controlword);
            if self.drive.on_controlword(word).is_some() {
                self.in_state = 0;
            }
            let before = self.drive.state();
            self.in_state += 1;
            self.since_fault += 1;
            if self.in_state >= self.delay {
                let event = match self.drive.state() {
                    State::NotReadyToSwitchOn => Some(DriveEvent::InitDone),
                    State::FaultReactionActive => Some(DriveEvent::FaultReactionDone),
                    State::QuickStopActive => Some(DriveEvent::Standstill),
                    _ => None,
                };
                if let Some(e) = event {
                    self.drive.on_event(e);
                }
            }
            if self.cause_cycles.is_some_and(|c| self.since_fault >= c) {
                self.drive.on_event(DriveEvent::FaultCauseGone);
            }
            if self.drive.state() != before {
                self.in_state = 0;
            }
            out
        }

        fn fault(&mut self, error_code: u16) {
            self.drive.on_event(DriveEvent::FaultRaised { error_code });
            self.since_fault = 0;
            self.in_state = 0;
        }
    }

    fn run_to_goal(
        bench: &mut Bench,
        seq: &mut Sequencer,
        cycles: u32,
    ) -> Result<u32, SequencerError> {
        for n in 0..cycles {
            if bench.cycle(seq)?.reached {
                return Ok(n);
            }
        }
        panic!(
            "goal {:?} not reached in {cycles} cycles: {}",
            seq.goal(),
            bench.drive.state()
        );
    }

    #[test]
    fn from_power_on_the_drive_is_walked_through_each_state_in_order() {
        let mut d = DriveStateMachine::new(QuickStopOption::DEFAULT);
        d.set_mode_of_operation(MODE_CYCLIC_SYNC_TORQUE).unwrap();
        let mut bench = Bench::new(d, 3, None);
        let mut seq = Sequencer::new(Goal::OperationEnabled, SequencerLimits::default());
        let mut seen = vec![bench.drive.state()];
        for _ in 0..20 {
            bench.cycle(&mut seq).unwrap();
            if seen.last() != Some(&bench.drive.state()) {
                seen.push(bench.drive.state());
            }
        }
        assert_eq!(
            seen,
            [
                State::NotReadyToSwitchOn,
                State::SwitchOnDisabled,
                State::ReadyToSwitchOn,
                State::SwitchedOn,
                State::OperationEnabled
            ]
        );
        let out = bench.cycle(&mut seq).unwrap();
        assert!(out.reached);
        assert_eq!(out.controlword, 0x000F);
    }

    #[test]
    fn a_fault_is_reset_with_a_rising_edge_of_bit_7() {
        let mut d = DriveStateMachine::new(QuickStopOption::DEFAULT);
        d.on_event(DriveEvent::InitDone);
        let mut bench = Bench::new(d, 1, Some(0));
        bench.fault(0x3210);
        let mut seq = Sequencer::new(Goal::OperationEnabled, SequencerLimits::default());
        let mut words = Vec::new();
        while bench.drive.state() != State::SwitchOnDisabled {
            words.push(bench.cycle(&mut seq).unwrap().controlword);
        }
        assert_eq!(words.last(), Some(&cw::FAULT_RESET_COMMAND));
        let before = words[words.len() - 2];
        assert_eq!(before & cw::FAULT_RESET, 0, "{words:x?}");
        assert_eq!(bench.drive.error_code(), 0);
    }

    #[test]
    fn a_fault_after_operation_enabled_is_reported_not_reset() {
        let mut d = DriveStateMachine::new(QuickStopOption::DEFAULT);
        d.set_mode_of_operation(MODE_CYCLIC_SYNC_TORQUE).unwrap();
        let mut bench = Bench::new(d, 1, Some(0));
        let mut seq = Sequencer::new(Goal::OperationEnabled, SequencerLimits::default());
        run_to_goal(&mut bench, &mut seq, 20).unwrap();
        bench.fault(0x8611);
        let e = bench.cycle(&mut seq).unwrap_err();
        assert_eq!(
            e,
            SequencerError::LeftGoal {
                state: Some(State::FaultReactionActive),
                statusword: 0x000F | crate::words::statusword::REMOTE,
            }
        );
        assert!(e.to_string().contains("Fault reaction active"), "{e}");
        for _ in 0..50 {
            assert_eq!(bench.cycle(&mut seq), Err(e));
        }
        assert_eq!(
            bench.drive.state(),
            State::Fault,
            "no reset without a new goal"
        );
        assert_eq!(bench.drive.error_code(), 0x8611);
        seq.set_goal(Goal::OperationEnabled);
        run_to_goal(&mut bench, &mut seq, 20).unwrap();
        assert_eq!(bench.drive.error_code(), 0);
    }

    #[test]
    fn a_fault_that_stays_ends_in_a_typed_error_after_the_reset_limit() {
        let mut d = DriveStateMachine::new(QuickStopOption::DEFAULT);
        d.on_event(DriveEvent::InitDone);
        let mut bench = Bench::new(d, 1, None);
        bench.fault(0x5114);
        let limits = SequencerLimits {
            max_cycles_in_state: 50,
            max_fault_resets: 3,
            fault_reset_interval: 5,
        };
        let mut seq = Sequencer::new(Goal::OperationEnabled, limits);
        let mut resets = 0;
        let mut previous = 0u16;
        let err = loop {
            match bench.cycle(&mut seq) {
                Ok(out) => {
                    if Command::decode(out.controlword, previous) == Some(Command::FaultReset) {
                        resets += 1;
                    }
                    previous = out.controlword;
                }
                Err(e) => break e,
            }
        };
        assert_eq!(
            err,
            SequencerError::FaultPersists {
                resets: 3,
                limit: 3
            }
        );
        assert_eq!(resets, 3);
        assert_eq!(
            seq.step(bench.drive.statusword()),
            Err(err),
            "the error stays"
        );
        seq.set_goal(Goal::OperationEnabled);
        assert!(
            seq.step(bench.drive.statusword()).is_ok(),
            "a new goal starts again"
        );
    }

    #[test]
    fn a_drive_that_never_leaves_a_state_is_reported_with_that_state() {
        // Never finishes its initialisation.
        let d = DriveStateMachine::new(QuickStopOption::DEFAULT);
        let mut seq = Sequencer::new(
            Goal::OperationEnabled,
            SequencerLimits {
                max_cycles_in_state: 10,
                ..SequencerLimits::default()
            },
        );
        let mut result = Ok(());
        for _ in 0..11 {
            result = seq.step(d.statusword()).map(|_| ());
        }
        let e = result.unwrap_err();
        assert_eq!(
            e,
            SequencerError::Stuck {
                state: Some(State::NotReadyToSwitchOn),
                statusword: d.statusword(),
                cycles: 11,
                limit: 10,
                controlword: 0,
            }
        );
        assert!(e.to_string().contains("Not ready to switch on"), "{e}");
        // A statusword of no state is refused the same way.
        let mut seq = Sequencer::new(
            Goal::OperationEnabled,
            SequencerLimits {
                max_cycles_in_state: 2,
                ..SequencerLimits::default()
            },
        );
        assert_eq!(seq.step(0x0001).unwrap().controlword, cw::DISABLE_VOLTAGE);
        seq.step(0x0001).unwrap();
        assert!(matches!(
            seq.step(0x0001),
            Err(SequencerError::Stuck {
                state: None,
                statusword: 1,
                ..
            })
        ));
    }

    #[test]
    fn quick_stop_and_switch_off_goals() {
        for (option, end) in [
            (QuickStopOption::DEFAULT, State::SwitchOnDisabled),
            (
                QuickStopOption::StopThenHold(StopRamp::QuickStop),
                State::QuickStopActive,
            ),
        ] {
            let mut d = DriveStateMachine::new(option);
            d.set_mode_of_operation(MODE_CYCLIC_SYNC_TORQUE).unwrap();
            let mut bench = Bench::new(d, 2, None);
            let mut seq = Sequencer::new(Goal::OperationEnabled, SequencerLimits::default());
            run_to_goal(&mut bench, &mut seq, 50).unwrap();
            seq.set_goal(Goal::QuickStop);
            let out = bench.cycle(&mut seq).unwrap();
            assert_eq!(out.controlword, cw::QUICK_STOP_COMMAND);
            assert_eq!(bench.drive.state(), State::QuickStopActive);
            for _ in 0..5 {
                bench.cycle(&mut seq).unwrap();
            }
            assert_eq!(bench.drive.state(), end, "{option:?}");
            // Back up: with code 2 from Switch on disabled, with code 6 by transition 16.
            seq.set_goal(Goal::OperationEnabled);
            run_to_goal(&mut bench, &mut seq, 50).unwrap();
            seq.set_goal(Goal::SwitchOff);
            run_to_goal(&mut bench, &mut seq, 5).unwrap();
            assert_eq!(bench.drive.state(), State::SwitchOnDisabled);
        }
    }

    fn any_state_input() -> impl Strategy<Value = (u16, u8, u16)> {
        (any::<u16>(), 0u8..6, any::<u16>())
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

        /// From any state a random history leaves the drive in, with faults raised during the
        /// walk, the sequencer reaches Operation enabled within its bounds.
        #[test]
        fn the_sequencer_brings_the_drive_from_any_state_to_operation_enabled(
            history in prop::collection::vec(any_state_input(), 0..40),
            option in 0i16..=8,
            delay in 1u32..20,
            cause_cycles in 0u32..30,
            faults in prop::collection::vec((0u32..60, any::<u16>()), 0..3),
        ) {
            let mut d = DriveStateMachine::new(QuickStopOption::from_code(option).unwrap());
            d.set_mode_of_operation(MODE_CYCLIC_SYNC_TORQUE).unwrap();
            for (word, event, code) in history {
                match event {
                    0 => { d.on_controlword(word); }
                    1 => { d.on_event(DriveEvent::InitDone); }
                    2 => { d.on_event(DriveEvent::FaultRaised { error_code: code }); }
                    3 => { d.on_event(DriveEvent::FaultReactionDone); }
                    4 => { d.on_event(DriveEvent::Standstill); }
                    _ => { d.on_event(DriveEvent::FaultCauseGone); }
                }
            }
            let start = d.state();
            let mut bench = Bench::new(d, delay, Some(cause_cycles));
            let mut seq = Sequencer::new(Goal::OperationEnabled, SequencerLimits {
                max_cycles_in_state: 2 * (delay + cause_cycles) + 30,
                // Resets refused while a cause stays, one more for a bit 7 the history left high.
                max_fault_resets: (faults.len() as u32 + 1) * (cause_cycles / 10 + 3),
                fault_reset_interval: 10,
            });
            let mut reached_at = None;
            let last_fault = faults.iter().map(|f| f.0).max().unwrap_or(0);
            for n in 0..(last_fault + 400) {
                for &(at, code) in &faults {
                    if at == n {
                        bench.fault(code);
                    }
                }
                match bench.cycle(&mut seq) {
                    Ok(out) => {
                        if n > last_fault && out.reached {
                            reached_at = Some(n);
                            break;
                        }
                    }
                    // A fault after Operation enabled: the I/O process sets the goal again.
                    Err(SequencerError::LeftGoal {
                        state: Some(State::FaultReactionActive | State::Fault),
                        ..
                    }) => seq.set_goal(Goal::OperationEnabled),
                    Err(e) => prop_assert!(false, "from {start}: {e} at cycle {n}"),
                }
            }
            prop_assert!(reached_at.is_some(), "from {start}: ended in {}", bench.drive.state());
            prop_assert_eq!(bench.drive.state(), State::OperationEnabled);
        }

        /// Every controlword the sequencer sends is one of the standard's commands, and in every
        /// state it is one the standard gives a transition for, or a wait.
        #[test]
        fn the_sequencer_sends_only_the_standards_commands(sw in any::<u16>()) {
            for goal in [Goal::OperationEnabled, Goal::QuickStop, Goal::SwitchOff] {
                let mut seq = Sequencer::new(goal, SequencerLimits::default());
                let out = seq.step(sw).unwrap();
                prop_assert!([0x0000u16, 0x0002, 0x0006, 0x0007, 0x000F, 0x0080].contains(&out.controlword));
            }
        }
    }
}
