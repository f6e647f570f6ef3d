//! Properties of the drive state machine over random command and time sequences: the force
//! stays within the limit, the status word is consistent, the watchdog trips exactly when a
//! command gap reaches `watchdog_ns`, and a tripped drive never enables before an enable=0.

use flexaxis_io::drive_logic::{
    CommandOutcome, DriveLogic, DriveLogicParams, DriveState, StopCause, Transition,
};
use ipc_types::messages::{DriveCommand, DriveStatus, FaultFlags, LawCode};
use proptest::prelude::*;

const WATCHDOG_NS: u64 = 5_000_000;
const LIMIT: f64 = 1e4;

#[derive(Debug, Clone)]
enum Op {
    /// A command `dt_ns` after the previous event.
    Cmd {
        dt_ns: u64,
        enable: bool,
        force: f64,
    },
    /// A drive cycle without command, `dt_ns` later, motor speed `v1`.
    Tick { dt_ns: u64, v1: f64 },
}

fn op() -> impl Strategy<Value = Op> {
    prop_oneof![
        (0u64..8_000_000, any::<bool>(), -2e4..2e4f64).prop_map(|(dt_ns, enable, force)| Op::Cmd {
            dt_ns,
            enable,
            force
        }),
        (0u64..8_000_000, prop_oneof![Just(0.0), -2.0..2.0f64])
            .prop_map(|(dt_ns, v1)| Op::Tick { dt_ns, v1 }),
    ]
}

fn params() -> DriveLogicParams {
    DriveLogicParams {
        watchdog_ns: WATCHDOG_NS,
        quick_stop_decel: 4.0,
        total_mass: 396.0,
        force_limit: LIMIT,
    }
}

proptest! {
    #[test]
    fn invariants_hold_over_random_sequences(ops in prop::collection::vec(op(), 1..200)) {
        let mut d = DriveLogic::new(params());
        let mut t = 1_000_000_000u64;
        let mut seq = 0u64;
        // Reference bookkeeping: last accepted command instant and force while enabled.
        let mut last_valid: Option<u64> = None;
        let mut force_cmd = 0.0;
        let mut latched = false;
        for op in ops {
            let v1 = match op {
                Op::Cmd { dt_ns, enable, force } => {
                    t += dt_ns;
                    seq += 1;
                    let was = d.state();
                    let c = DriveCommand::new(seq, t, force, enable, LawCode::Industrial, 0, 0);
                    // As in the process: the cycle's commands first, then its update.
                    let out = d.on_command(t, &c);
                    match (was, enable) {
                        (DriveState::TorqueOff, true) | (DriveState::QuickStopping(_), true) => {
                            prop_assert_eq!(out, CommandOutcome::Ignored);
                        }
                        (DriveState::TorqueOff, false) => {
                            prop_assert_eq!(out, CommandOutcome::Accepted(Some(Transition::LatchCleared)));
                            latched = false;
                        }
                        _ => prop_assert!(matches!(out, CommandOutcome::Accepted(_))),
                    }
                    if matches!(out, CommandOutcome::Accepted(_)) {
                        last_valid = Some(t);
                        force_cmd = force;
                        prop_assert_eq!(d.last_cmd().seq, seq);
                        prop_assert_eq!(d.last_cmd().applied_ns, t);
                    }
                    0.0
                }
                Op::Tick { dt_ns, v1 } => {
                    t += dt_ns;
                    v1
                }
            };
            let was = d.state();
            let predicted = d.force(t, v1);
            let (f, tr) = d.update(t, v1);
            prop_assert_eq!(f.to_bits(), predicted.to_bits(), "force() agrees with update()");
            prop_assert!(f.abs() <= LIMIT);

            // The watchdog trips exactly when an enabled drive's command gap reaches the limit.
            let expired = last_valid.is_some_and(|l| t - l >= WATCHDOG_NS);
            prop_assert_eq!(
                tr == Some(Transition::WatchdogTripped),
                was == DriveState::Enabled && expired
            );
            if tr == Some(Transition::WatchdogTripped) {
                latched = true;
            }
            if d.state() == DriveState::Enabled {
                prop_assert!(!latched);
                prop_assert_eq!(f, force_cmd.clamp(-LIMIT, LIMIT));
            }
            if let DriveState::QuickStopping(_) = d.state() {
                let expect = if v1.abs() < 1e-3 { 0.0 } else { -v1.signum() * 396.0 * 4.0 };
                prop_assert_eq!(f, expect);
            }

            // One of ENABLED, QUICK_STOPPING, TORQUE_OFF; the fault bits match the latch.
            let s = DriveStatus(d.status_bits());
            prop_assert_eq!(s.0 & !DriveStatus::DEFINED, 0);
            let exclusive = [DriveStatus::ENABLED, DriveStatus::QUICK_STOPPING, DriveStatus::TORQUE_OFF]
                .iter()
                .filter(|&&b| s.contains(b))
                .count();
            prop_assert_eq!(exclusive, 1);
            prop_assert_eq!(s.contains(DriveStatus::WATCHDOG_TRIPPED), latched);
            prop_assert_eq!(s.contains(DriveStatus::FAULT), latched);
            prop_assert_eq!(d.fault_bits() == FaultFlags::COMMAND_TIMEOUT, latched);
            prop_assert_eq!(
                latched,
                matches!(d.state(), DriveState::TorqueOff | DriveState::QuickStopping(StopCause::Watchdog))
            );
        }
    }
}
