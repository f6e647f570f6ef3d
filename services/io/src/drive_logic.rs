//! The servo drive's own state machine: enable, command watchdog, quick stop, latched torque off.
//!
//! Owns what a real drive does with the commands it receives, as pure logic: no IPC, no clock
//! reads (every time is passed in as CLOCK_MONOTONIC ns), no allocation. It must not validate
//! messages (the caller passes commands that passed [`ipc_types::messages::SeqGate::check`]) nor
//! integrate the plant (the caller applies the force it returns).
//!
//! # States
//! | state | force | status bits |
//! | --- | --- | --- |
//! | Disabled (initial) | 0 | TORQUE_OFF |
//! | Enabled | newest command's force | ENABLED |
//! | QuickStopping(Disable) | braking | QUICK_STOPPING |
//! | QuickStopping(Watchdog) | braking | QUICK_STOPPING, WATCHDOG_TRIPPED, FAULT |
//! | TorqueOff (latched) | 0 | TORQUE_OFF, WATCHDOG_TRIPPED, FAULT |
//!
//! SATURATED is added while the last force had to be clipped to the force limit. The fault word
//! holds COMMAND_TIMEOUT from the watchdog trip until the latch is acknowledged.
//!
//! The quick stop brakes at the configured deceleration of the whole axis: force
//! `-sign(v1) (m1 + m2) quick_stop_decel`, clipped to the force limit, until `|v1| <`
//! [`STANDSTILL_SPEED`]; it then ends in Disabled (stop asked by the controller) or TorqueOff
//! (watchdog). A quick stop always runs to standstill: enable=1 commands that arrive during it
//! are ignored, enable=0 commands are accepted without effect.
//!
//! # Protocol with the controller
//! - enable=1 while Disabled enables the drive, which applies that command's force at once.
//! - enable=0 while Enabled quick-stops to standstill, then Disabled (not a fault).
//! - Watchdog: while Enabled, if no valid command arrived for `watchdog_ns`, the drive trips:
//!   WATCHDOG_TRIPPED + QUICK_STOPPING, then TORQUE_OFF at standstill, with the fault
//!   COMMAND_TIMEOUT, LATCHED.
//! - While latched, enable=1 commands are IGNORED: a controller that froze and wakes up must not
//!   resume as if nothing happened. The controller, seeing WATCHDOG_TRIPPED, goes to its Fault
//!   state and sends enable=0 there: one enable=0 acknowledges the latch and the drive goes to
//!   Disabled. After a Reset the controller sends enable=1 again, which enables the drive.
//! - The drive's host may ask for its own quick stop ([`DriveLogic::quick_stop`], the I/O process
//!   shutting down): Enabled -> QuickStopping(Disable) -> Disabled at standstill, as if the
//!   controller had sent enable=0.

use ipc_types::config::RuntimeSection;
use ipc_types::machine::AxisPlant;
use ipc_types::messages::{DriveCommand, DriveStatus, FaultFlags};
use ipc_types::Config;

/// Motor speed below which a quick stop counts as finished, m/s.
pub const STANDSTILL_SPEED: f64 = 1e-3;

/// Why a quick stop runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopCause {
    /// The controller sent enable=0: ends in Disabled.
    Disable,
    /// The command watchdog expired: ends in the latched TorqueOff.
    Watchdog,
}

/// State of the drive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DriveState {
    Disabled,
    Enabled,
    QuickStopping(StopCause),
    /// Latched after a watchdog trip; cleared by an enable=0 command.
    TorqueOff,
}

impl DriveState {
    pub fn name(self) -> &'static str {
        match self {
            DriveState::Disabled => "disabled",
            DriveState::Enabled => "enabled",
            DriveState::QuickStopping(StopCause::Disable) => "quick_stopping",
            DriveState::QuickStopping(StopCause::Watchdog) => "quick_stopping_watchdog",
            DriveState::TorqueOff => "torque_off",
        }
    }
}

/// A change of state, returned so the caller can count or log it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transition {
    /// Disabled -> Enabled.
    Enabled,
    /// A quick stop started (Enabled -> QuickStopping).
    QuickStop(StopCause),
    /// The watchdog tripped: Enabled -> QuickStopping(Watchdog).
    WatchdogTripped,
    /// QuickStopping(Disable) reached standstill -> Disabled.
    Disabled,
    /// QuickStopping(Watchdog) reached standstill -> TorqueOff (latched).
    TorqueOff,
    /// The latch was acknowledged by enable=0: TorqueOff -> Disabled.
    LatchCleared,
}

impl Transition {
    /// Stable name (the I/O process's `io_events.jsonl`).
    pub fn name(self) -> &'static str {
        match self {
            Transition::Enabled => "enabled",
            Transition::QuickStop(StopCause::Disable) => "quick_stop",
            Transition::QuickStop(StopCause::Watchdog) => "quick_stop_watchdog",
            Transition::WatchdogTripped => "watchdog_tripped",
            Transition::Disabled => "disabled",
            Transition::TorqueOff => "torque_off",
            Transition::LatchCleared => "latch_cleared",
        }
    }
}

/// What the drive did with one command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CommandOutcome {
    /// Acted on (recorded as the last command), with the transition it caused, if any.
    Accepted(Option<Transition>),
    /// Ignored: enable=1 while latched or quick-stopping.
    Ignored,
}

/// The command the drive is acting on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LastCommand {
    /// Its `seq` (0: none yet).
    pub seq: u64,
    /// When the controller produced it (its `t_ns`), ns.
    pub t_ns: u64,
    /// `seq` of the sensor frame it was computed from (0: none).
    pub sensor_seq: u64,
    /// Sample instant of that frame, ns.
    pub sensor_t_ns: u64,
    /// When the drive started acting on it, ns.
    pub applied_ns: u64,
}

impl LastCommand {
    /// End-to-end latency, sample instant to force applied, ns: `applied_ns - sensor_t_ns`.
    /// `None` before the first command or for a command not computed from a frame.
    pub fn e2e_ns(&self) -> Option<u64> {
        (self.seq != 0 && self.sensor_seq != 0)
            .then(|| self.applied_ns.saturating_sub(self.sensor_t_ns))
    }
}

/// The drive's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveLogicParams {
    /// No valid command for this long while Enabled trips the watchdog, ns.
    pub watchdog_ns: u64,
    /// Deceleration of the quick stop, m/s^2.
    pub quick_stop_decel: f64,
    /// Mass the quick stop decelerates, m1 + m2, kg.
    pub total_mass: f64,
    /// Largest force the drive applies, N.
    pub force_limit: f64,
}

impl DriveLogicParams {
    /// From `[runtime] watchdog_ms, quick_stop_decel` and `[plant] m1, m2, force_limit`.
    pub fn from_config(cfg: &Config) -> Self {
        Self {
            watchdog_ns: (cfg.runtime.watchdog_ms * 1e6).round() as u64,
            quick_stop_decel: cfg.runtime.quick_stop_decel,
            total_mass: cfg.plant.m1 + cfg.plant.m2,
            force_limit: cfg.plant.force_limit,
        }
    }

    /// The drive of one machine axis: `[runtime] watchdog_ms, quick_stop_decel`, the axis's
    /// total moving mass (m1 + m2, or the rigid mass) and its force limit. For the axis of
    /// `MachineConfig::from_single(cfg)` this is [`DriveLogicParams::from_config`]`(cfg)`.
    pub fn for_axis(runtime: &RuntimeSection, axis: &AxisPlant) -> Self {
        Self {
            watchdog_ns: (runtime.watchdog_ms * 1e6).round() as u64,
            quick_stop_decel: runtime.quick_stop_decel,
            total_mass: axis.total_mass(),
            force_limit: axis.force_limit(),
        }
    }
}

/// Counts of what the drive did since it started.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DriveCounters {
    pub enables: u64,
    pub quick_stops: u64,
    pub watchdog_trips: u64,
    pub latch_clears: u64,
    /// Commands ignored (enable=1 while latched or quick-stopping).
    pub ignored: u64,
    /// Updates whose force had to be clipped to the force limit.
    pub saturations: u64,
}

/// The drive state machine. See the module doc for states and protocol.
#[derive(Debug, Clone)]
pub struct DriveLogic {
    params: DriveLogicParams,
    state: DriveState,
    /// Force of the newest command acted on while Enabled, N (unclipped).
    commanded: f64,
    /// Instant of the newest valid command acted on, ns (the watchdog's reference).
    last_valid_ns: u64,
    last_cmd: LastCommand,
    last_force: f64,
    last_saturated: bool,
    faults: u32,
    counters: DriveCounters,
    /// Sign of the motor speed the quick stop in progress brakes (0: none, or not known yet).
    braking: f64,
}

impl DriveLogic {
    /// Disabled, no command, no fault.
    ///
    /// # Panics
    /// If `force_limit`, `total_mass` or `quick_stop_decel` is not finite and > 0, or
    /// `watchdog_ns` is 0 (`Config::validate` refuses these first).
    pub fn new(params: DriveLogicParams) -> Self {
        for (name, v) in [
            ("force_limit", params.force_limit),
            ("total_mass", params.total_mass),
            ("quick_stop_decel", params.quick_stop_decel),
        ] {
            assert!(
                v.is_finite() && v > 0.0,
                "drive {name} = {v}: must be finite and > 0"
            );
        }
        assert!(params.watchdog_ns > 0, "drive watchdog_ns = 0: must be > 0");
        Self {
            params,
            state: DriveState::Disabled,
            commanded: 0.0,
            last_valid_ns: 0,
            last_cmd: LastCommand::default(),
            last_force: 0.0,
            last_saturated: false,
            faults: 0,
            counters: DriveCounters::default(),
            braking: 0.0,
        }
    }

    pub fn params(&self) -> &DriveLogicParams {
        &self.params
    }

    pub fn state(&self) -> DriveState {
        self.state
    }

    pub fn last_cmd(&self) -> &LastCommand {
        &self.last_cmd
    }

    pub fn counters(&self) -> &DriveCounters {
        &self.counters
    }

    /// Force returned by the last [`DriveLogic::update`], N.
    pub fn last_force(&self) -> f64 {
        self.last_force
    }

    /// Acts on one VALIDATED command received at `now_ns`. Call for every valid command, oldest
    /// first, then [`DriveLogic::update`].
    pub fn on_command(&mut self, now_ns: u64, cmd: &DriveCommand) -> CommandOutcome {
        let enable = cmd.enabled();
        let transition = match (self.state, enable) {
            (DriveState::Disabled, true) => {
                self.state = DriveState::Enabled;
                self.counters.enables += 1;
                Some(Transition::Enabled)
            }
            (DriveState::Disabled, false) | (DriveState::Enabled, true) => None,
            (DriveState::Enabled, false) => {
                self.state = DriveState::QuickStopping(StopCause::Disable);
                self.counters.quick_stops += 1;
                Some(Transition::QuickStop(StopCause::Disable))
            }
            (DriveState::QuickStopping(_), false) => None,
            (DriveState::TorqueOff, false) => {
                self.state = DriveState::Disabled;
                self.faults &= !FaultFlags::COMMAND_TIMEOUT;
                self.counters.latch_clears += 1;
                Some(Transition::LatchCleared)
            }
            (DriveState::QuickStopping(_) | DriveState::TorqueOff, true) => {
                self.counters.ignored += 1;
                return CommandOutcome::Ignored;
            }
        };
        self.commanded = if enable { cmd.force } else { 0.0 };
        self.last_valid_ns = now_ns;
        self.last_cmd = LastCommand {
            seq: cmd.seq,
            t_ns: cmd.t_ns,
            sensor_seq: cmd.sensor_seq,
            sensor_t_ns: cmd.sensor_t_ns,
            applied_ns: now_ns,
        };
        CommandOutcome::Accepted(transition)
    }

    /// The drive's own quick stop, asked by its host: from Enabled, brake to standstill and end
    /// in Disabled (torque off, brake engaged). Any other state is left as it is (a quick stop
    /// already runs, or there is no torque to take off).
    pub fn quick_stop(&mut self) -> Option<Transition> {
        if self.state != DriveState::Enabled {
            return None;
        }
        self.state = DriveState::QuickStopping(StopCause::Disable);
        self.counters.quick_stops += 1;
        Some(Transition::QuickStop(StopCause::Disable))
    }

    /// The state that holds at `now_ns` with motor speed `v1` (m/s): at most one transition
    /// from the current state (a drive decides once per cycle).
    fn next_state(&self, now_ns: u64, v1: f64) -> (DriveState, Option<Transition>) {
        match self.state {
            DriveState::Enabled
                if now_ns.saturating_sub(self.last_valid_ns) >= self.params.watchdog_ns =>
            {
                (
                    DriveState::QuickStopping(StopCause::Watchdog),
                    Some(Transition::WatchdogTripped),
                )
            }
            DriveState::QuickStopping(cause) if self.stopped(v1) => match cause {
                StopCause::Disable => (DriveState::Disabled, Some(Transition::Disabled)),
                StopCause::Watchdog => (DriveState::TorqueOff, Some(Transition::TorqueOff)),
            },
            s => (s, None),
        }
    }

    /// The force of `state` before the force limit, N.
    fn raw_force(&self, state: DriveState, v1: f64) -> f64 {
        match state {
            DriveState::Disabled | DriveState::TorqueOff => 0.0,
            DriveState::Enabled => self.commanded,
            DriveState::QuickStopping(_) if self.stopped(v1) => 0.0,
            DriveState::QuickStopping(_) => {
                -v1.signum() * self.params.total_mass * self.params.quick_stop_decel
            }
        }
    }

    /// `f` clipped to the force limit; NaN gives 0 (a drive that cannot read its setpoint
    /// stops pushing). The flag says whether it was changed.
    fn clip(&self, f: f64) -> (f64, bool) {
        let lim = self.params.force_limit;
        if f.is_nan() {
            (0.0, true)
        } else if f.abs() > lim {
            (lim.copysign(f), true)
        } else {
            (f, false)
        }
    }

    /// The force to apply at `now_ns` with motor speed `v1` (m/s), N, within the force limit:
    /// what [`DriveLogic::update`] would return, without changing anything. An unknown `v1`
    /// (NaN) counts as standstill.
    pub fn force(&self, now_ns: u64, v1: f64) -> f64 {
        let (state, _) = self.next_state(now_ns, v1);
        self.clip(self.raw_force(state, v1)).0
    }

    /// Advances the state machine to `now_ns` (watchdog, end of a quick stop) and returns the
    /// force to apply from now on, N, with the transition taken, if any. Call once per drive
    /// cycle after the cycle's commands.
    pub fn update(&mut self, now_ns: u64, v1: f64) -> (f64, Option<Transition>) {
        let (state, transition) = self.next_state(now_ns, v1);
        self.state = state;
        self.braking = match state {
            DriveState::QuickStopping(_) if self.braking == 0.0 && v1.is_finite() => v1.signum(),
            DriveState::QuickStopping(_) => self.braking,
            _ => 0.0,
        };
        if transition == Some(Transition::WatchdogTripped) {
            self.faults |= FaultFlags::COMMAND_TIMEOUT;
            self.counters.watchdog_trips += 1;
            self.counters.quick_stops += 1;
        }
        let (force, saturated) = self.clip(self.raw_force(state, v1));
        self.last_force = force;
        self.last_saturated = saturated;
        self.counters.saturations += u64::from(saturated);
        (force, transition)
    }

    /// [`DriveStatus`] bits of the current state (see the module doc).
    pub fn status_bits(&self) -> u32 {
        let state_bits = match self.state {
            DriveState::Disabled => DriveStatus::TORQUE_OFF,
            DriveState::Enabled => DriveStatus::ENABLED,
            DriveState::QuickStopping(StopCause::Disable) => DriveStatus::QUICK_STOPPING,
            DriveState::QuickStopping(StopCause::Watchdog) => {
                DriveStatus::QUICK_STOPPING | DriveStatus::WATCHDOG_TRIPPED | DriveStatus::FAULT
            }
            DriveState::TorqueOff => {
                DriveStatus::TORQUE_OFF | DriveStatus::WATCHDOG_TRIPPED | DriveStatus::FAULT
            }
        };
        let sat = if self.last_saturated {
            DriveStatus::SATURATED
        } else {
            0
        };
        state_bits | sat
    }

    /// [`FaultFlags`] bits: COMMAND_TIMEOUT from a watchdog trip until the latch is cleared.
    pub fn fault_bits(&self) -> u32 {
        self.faults
    }
}

impl DriveLogic {
    /// Whether the quick stop in progress has brought the motor to standstill: its speed below
    /// [`STANDSTILL_SPEED`], or through zero (a braking force steps the speed by
    /// `quick_stop_decel` times the drive's cycle, which may be wider than the standstill
    /// window: a drive detects zero speed by its sign change, and stops braking there instead
    /// of pushing back and forth around it).
    #[inline]
    fn stopped(&self, v1: f64) -> bool {
        at_standstill(v1) || self.braking * v1 < 0.0
    }
}

#[inline]
fn at_standstill(v1: f64) -> bool {
    // An unknown speed (NaN) counts as standstill, so the drive ends in torque off rather
    // than braking blind.
    v1.is_nan() || v1.abs() < STANDSTILL_SPEED
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::messages::LawCode;

    const MS: u64 = 1_000_000;

    fn params() -> DriveLogicParams {
        DriveLogicParams {
            watchdog_ns: 5 * MS,
            quick_stop_decel: 4.0,
            total_mass: 396.0,
            force_limit: 1e4,
        }
    }

    #[test]
    fn the_drive_of_a_machine_axis_is_the_single_axis_drive_for_one_axis() {
        let cfg = Config::default();
        let m = ipc_types::machine_config::MachineConfig::from_single(&cfg);
        assert_eq!(
            DriveLogicParams::for_axis(&cfg.runtime, &m.machine.axes[0].plant),
            DriveLogicParams::from_config(&cfg)
        );
        let rigid = AxisPlant::Rigid(ipc_types::machine::RigidParams {
            mass: 42.0,
            viscous: 1.0,
            force_limit: 900.0,
            stroke_min: 0.0,
            stroke_max: 0.5,
        });
        let p = DriveLogicParams::for_axis(&cfg.runtime, &rigid);
        assert_eq!((p.total_mass, p.force_limit), (42.0, 900.0));
    }

    fn cmd(seq: u64, t_ns: u64, force: f64, enable: bool) -> DriveCommand {
        DriveCommand::new(
            seq,
            t_ns,
            force,
            enable,
            LawCode::Accfb,
            seq,
            t_ns.saturating_sub(100_000),
        )
    }

    fn enabled_at(t: u64, force: f64) -> DriveLogic {
        let mut d = DriveLogic::new(params());
        assert_eq!(
            d.on_command(t, &cmd(1, t, force, true)),
            CommandOutcome::Accepted(Some(Transition::Enabled))
        );
        assert_eq!(d.update(t, 0.0), (force, None));
        d
    }

    #[test]
    fn starts_disabled_with_torque_off_and_no_force() {
        let mut d = DriveLogic::new(params());
        assert_eq!(d.state(), DriveState::Disabled);
        assert_eq!(d.status_bits(), DriveStatus::TORQUE_OFF);
        assert_eq!(d.fault_bits(), 0);
        assert_eq!(d.last_cmd().seq, 0);
        assert_eq!(d.last_cmd().e2e_ns(), None);
        // Disabled never trips, however long it waits.
        assert_eq!(d.update(1_000 * MS, 0.5), (0.0, None));
        assert_eq!(d.state(), DriveState::Disabled);
    }

    #[test]
    fn enable_applies_the_commands_force_and_records_it() {
        let mut d = enabled_at(10 * MS, 250.0);
        assert_eq!(d.state(), DriveState::Enabled);
        assert_eq!(d.status_bits(), DriveStatus::ENABLED);
        let last = *d.last_cmd();
        assert_eq!(
            (last.seq, last.t_ns, last.applied_ns),
            (1, 10 * MS, 10 * MS)
        );
        assert_eq!(last.e2e_ns(), Some(100_000));
        // A later command while enabled changes the force only.
        let c = cmd(2, 11 * MS, -300.0, true);
        assert_eq!(
            d.on_command(11 * MS + 7, &c),
            CommandOutcome::Accepted(None)
        );
        assert_eq!(d.update(11 * MS + 7, 0.0).0, -300.0);
        assert_eq!(d.last_cmd().applied_ns, 11 * MS + 7);
        assert_eq!(
            d.last_cmd().e2e_ns(),
            Some(11 * MS + 7 - (11 * MS - 100_000))
        );
    }

    #[test]
    fn disable_while_disabled_is_accepted_without_effect() {
        let mut d = DriveLogic::new(params());
        assert_eq!(
            d.on_command(5, &cmd(1, 5, 0.0, false)),
            CommandOutcome::Accepted(None)
        );
        assert_eq!(d.state(), DriveState::Disabled);
        assert_eq!(d.last_cmd().seq, 1);
    }

    #[test]
    fn watchdog_trips_after_watchdog_ms_without_commands_and_not_before() {
        let t0 = 100 * MS;
        let mut d = enabled_at(t0, 50.0);
        // Commands every 1 ms keep it alive well past one watchdog period.
        let mut t = t0;
        for seq in 2..20 {
            t += MS;
            d.on_command(t, &cmd(seq, t, 50.0, true));
            assert_eq!(d.update(t, 0.0), (50.0, None));
        }
        // Then silence: the last valid command was at t.
        let deadline = t + params().watchdog_ns;
        assert_eq!(d.force(deadline - 1, 0.0), 50.0);
        assert_eq!(d.update(deadline - 1, 0.0), (50.0, None));
        assert_eq!(d.state(), DriveState::Enabled);
        assert_eq!(d.fault_bits(), 0);
        let (_, tr) = d.update(deadline, 0.2);
        assert_eq!(tr, Some(Transition::WatchdogTripped));
        assert_eq!(d.state(), DriveState::QuickStopping(StopCause::Watchdog));
        let s = DriveStatus(d.status_bits());
        assert!(s.contains(DriveStatus::WATCHDOG_TRIPPED | DriveStatus::QUICK_STOPPING));
        assert!(s.contains(DriveStatus::FAULT) && !s.contains(DriveStatus::ENABLED));
        assert_eq!(d.fault_bits(), FaultFlags::COMMAND_TIMEOUT);
        assert_eq!(d.counters().watchdog_trips, 1);
        // At standstill the stop ends in the latched torque off.
        assert_eq!(
            d.update(deadline + MS, 0.0),
            (0.0, Some(Transition::TorqueOff))
        );
        assert_eq!(d.state(), DriveState::TorqueOff);
        let s = DriveStatus(d.status_bits());
        assert!(s.contains(DriveStatus::TORQUE_OFF | DriveStatus::WATCHDOG_TRIPPED));
        assert_eq!(d.fault_bits(), FaultFlags::COMMAND_TIMEOUT);
    }

    #[test]
    fn latched_drive_ignores_enable_until_enable_zero() {
        let mut d = enabled_at(0, 10.0);
        d.update(5 * MS, 0.0);
        d.update(6 * MS, 0.0);
        assert_eq!(d.state(), DriveState::TorqueOff);
        // The frozen controller wakes up and carries on: ignored, every time.
        for seq in 2..10 {
            let t = (5 + seq) * MS;
            assert_eq!(
                d.on_command(t, &cmd(seq, t, 500.0, true)),
                CommandOutcome::Ignored
            );
            assert_eq!(d.update(t, 0.0), (0.0, None));
            assert_eq!(d.state(), DriveState::TorqueOff);
        }
        assert_eq!(d.counters().ignored, 8);
        assert_eq!(d.last_cmd().seq, 1, "ignored commands are not acted on");
        // enable=0 acknowledges: Disabled, fault cleared.
        let t = 20 * MS;
        assert_eq!(
            d.on_command(t, &cmd(10, t, 0.0, false)),
            CommandOutcome::Accepted(Some(Transition::LatchCleared))
        );
        d.update(t, 0.0);
        assert_eq!(d.state(), DriveState::Disabled);
        assert_eq!(d.fault_bits(), 0);
        assert_eq!(d.status_bits(), DriveStatus::TORQUE_OFF);
        // Then enable=1 enables again.
        let t = 21 * MS;
        assert_eq!(
            d.on_command(t, &cmd(11, t, 42.0, true)),
            CommandOutcome::Accepted(Some(Transition::Enabled))
        );
        assert_eq!(d.update(t, 0.0), (42.0, None));
        assert_eq!(d.status_bits(), DriveStatus::ENABLED);
        // And the watchdog is armed again from that command.
        assert_eq!(
            d.update(t + 5 * MS, 0.0).1,
            Some(Transition::WatchdogTripped)
        );
    }

    #[test]
    fn disable_quick_stops_then_disables_without_fault() {
        let mut d = enabled_at(0, 100.0);
        assert_eq!(
            d.on_command(MS, &cmd(2, MS, 0.0, false)),
            CommandOutcome::Accepted(Some(Transition::QuickStop(StopCause::Disable)))
        );
        let (f, tr) = d.update(MS, 1.0);
        assert_eq!(tr, None);
        assert_eq!(f, -396.0 * 4.0);
        assert_eq!(d.status_bits(), DriveStatus::QUICK_STOPPING);
        // enable=1 during the stop is ignored; enable=0 accepted without effect.
        assert_eq!(
            d.on_command(2 * MS, &cmd(3, 2 * MS, 9.0, true)),
            CommandOutcome::Ignored
        );
        assert_eq!(
            d.on_command(2 * MS, &cmd(4, 2 * MS, 0.0, false)),
            CommandOutcome::Accepted(None)
        );
        // No watchdog during a quick stop, however long it takes.
        assert_eq!(d.update(100 * MS, 0.5).0, -396.0 * 4.0);
        assert_eq!(d.update(101 * MS, 0.0), (0.0, Some(Transition::Disabled)));
        assert_eq!(d.state(), DriveState::Disabled);
        assert_eq!(d.fault_bits(), 0);
        assert_eq!(d.counters().quick_stops, 1);
        assert_eq!(d.counters().watchdog_trips, 0);
    }

    #[test]
    fn quick_stop_force_is_clipped_and_flagged_saturated() {
        let mut p = params();
        p.quick_stop_decel = 50.0; // 396 * 50 = 19800 N > 1e4 N
        let mut d = DriveLogic::new(p);
        d.on_command(0, &cmd(1, 0, 0.0, true));
        d.update(0, 0.0);
        d.on_command(1, &cmd(2, 1, 0.0, false));
        assert_eq!(d.force(1, 2.0), -1e4);
        assert_eq!(d.update(1, 2.0).0, -1e4);
        assert!(DriveStatus(d.status_bits()).contains(DriveStatus::SATURATED));
        assert_eq!(d.counters().saturations, 1);
        // The flag follows the last force only.
        assert_eq!(d.update(2, 1.0).0, -1e4);
        assert_eq!(d.update(3, 0.0).0, 0.0);
        assert!(!DriveStatus(d.status_bits()).contains(DriveStatus::SATURATED));
    }

    #[test]
    fn a_quick_stop_ends_where_the_speed_goes_through_zero() {
        // A braking step wider than the standstill window: +1.2 mm/s, then -1.3 mm/s. The stop
        // ends at the sign change instead of braking back and forth around zero.
        let mut d = enabled_at(0, 100.0);
        d.on_command(MS, &cmd(2, MS, 0.0, false));
        assert_eq!(d.update(MS, 0.5).0, -396.0 * 4.0);
        assert_eq!(d.update(2 * MS, 1.2e-3).0, -396.0 * 4.0);
        assert_eq!(d.update(3 * MS, -1.3e-3), (0.0, Some(Transition::Disabled)));
        // Braking a negative speed: a positive one ends it the same way.
        let mut d = enabled_at(0, 100.0);
        d.on_command(MS, &cmd(2, MS, 0.0, false));
        assert_eq!(d.update(MS, -0.5).0, 396.0 * 4.0);
        assert_eq!(d.update(2 * MS, 2e-3), (0.0, Some(Transition::Disabled)));
    }

    #[test]
    fn out_of_limit_and_nan_forces_are_clipped() {
        for (commanded, applied) in [(2e4, 1e4), (-3e4, -1e4), (f64::NAN, 0.0)] {
            let mut d = DriveLogic::new(params());
            d.on_command(0, &cmd(1, 0, commanded, true));
            assert_eq!(d.force(0, 0.0), applied);
            assert_eq!(d.update(0, 0.0).0, applied);
            assert_eq!(d.last_force(), applied);
            assert!(DriveStatus(d.status_bits()).contains(DriveStatus::SATURATED));
        }
    }

    /// A rigid mass M = m1 + m2 braked by the quick stop: it reaches |v| < 1e-3 m/s, the
    /// force never exceeds the limit, and the stopping distance is v0^2 / (2 a) up to one
    /// cycle's travel (closed form of constant deceleration a).
    #[test]
    fn quick_stop_brakes_a_rigid_mass_to_standstill_within_the_limit() {
        let p = params();
        let dt_ns = 250_000u64;
        let dt = dt_ns as f64 * 1e-9;
        for v0 in [2.0, -1.3, 0.4, 1e-2] {
            let mut d = enabled_at(0, 0.0);
            d.on_command(dt_ns, &cmd(2, dt_ns, 0.0, false));
            let (mut x, mut v) = (0.0f64, v0);
            let mut t = dt_ns;
            let mut steps = 0;
            loop {
                let (f, tr) = d.update(t, v);
                assert!(f.abs() <= p.force_limit);
                if tr == Some(Transition::Disabled) {
                    break;
                }
                // Exact integration of the rigid mass over one cycle with f held.
                let a = f / p.total_mass;
                x += v * dt + 0.5 * a * dt * dt;
                v += a * dt;
                t += dt_ns;
                steps += 1;
                assert!(steps < 1_000_000, "no standstill from v0 = {v0}");
            }
            assert!(v.abs() < STANDSTILL_SPEED, "v0 = {v0}: v = {v}");
            assert_eq!(d.state(), DriveState::Disabled);
            let a = p.quick_stop_decel;
            let expected = v0 * v0.abs() / (2.0 * a);
            let tol = v0.abs() * dt + a * dt * dt;
            assert!(
                (x - expected).abs() <= tol,
                "v0 = {v0}: x = {x}, expected {expected}"
            );
        }
    }

    #[test]
    fn the_hosts_quick_stop_brakes_then_disables() {
        let mut d = enabled_at(0, 100.0);
        assert_eq!(
            d.quick_stop(),
            Some(Transition::QuickStop(StopCause::Disable))
        );
        assert_eq!(d.update(MS, 1.0).0, -396.0 * 4.0);
        // enable=1 during it is ignored, as during any quick stop.
        assert_eq!(
            d.on_command(2 * MS, &cmd(2, 2 * MS, 9.0, true)),
            CommandOutcome::Ignored
        );
        assert_eq!(d.update(3 * MS, 0.0), (0.0, Some(Transition::Disabled)));
        assert_eq!(d.fault_bits(), 0);
        // Nothing to stop any more.
        assert_eq!(d.quick_stop(), None);
        assert_eq!(d.state(), DriveState::Disabled);
    }

    #[test]
    fn force_is_pure_and_agrees_with_update() {
        let mut d = enabled_at(0, 77.0);
        let before = d.clone();
        let f = d.force(6 * MS, 0.3);
        assert_eq!(d.state(), before.state(), "force() changes nothing");
        assert_eq!(d.update(6 * MS, 0.3).0, f);
        assert_eq!(f, -396.0 * 4.0);
    }
}
