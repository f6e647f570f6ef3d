//! The soak's plan of turns: how long each turn is (`--duration` split into whole seconds, as
//! cyclictest counts) and in which order the runtime and cyclictest take theirs, alternating
//! round by round. Pure: it starts nothing and reads nothing.

use serde::Serialize;
use std::time::Duration;

/// Shortest turn: the runtime needs about a second to start and a work cycle to mean anything.
pub(super) const MIN_TURN: Duration = Duration::from_secs(2);
/// Turns of each kind when cyclictest is present and `--turns` is not given.
pub(super) const DEFAULT_TURNS: u32 = 3;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub(super) enum SoakError {
    #[error("invalid --turns = {turns}: must be >= 1")]
    NoTurns { turns: u32 },
    #[error("--duration {total_s} s in {turns} turns gives {turn_s} s per turn: each turn must be at least {min_s} s (whole seconds, as cyclictest counts)")]
    TurnTooShort {
        total_s: f64,
        turns: u32,
        turn_s: u64,
        min_s: u64,
    },
}

/// The length of each turn: `total / turns`, rounded down to whole seconds (cyclictest's `-D`
/// counts whole seconds, and both kinds of turn must be equally long).
pub(super) fn split_duration(total: Duration, turns: u32) -> Result<Duration, SoakError> {
    if turns == 0 {
        return Err(SoakError::NoTurns { turns });
    }
    let turn_s = total.as_secs() / turns as u64;
    if turn_s < MIN_TURN.as_secs() {
        return Err(SoakError::TurnTooShort {
            total_s: total.as_secs_f64(),
            turns,
            turn_s,
            min_s: MIN_TURN.as_secs(),
        });
    }
    Ok(Duration::from_secs(turn_s))
}

/// Which program runs in a turn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub(super) enum TurnKind {
    Runtime,
    Cyclictest,
}

/// One slot of the schedule: round, kind, and the turn's index among its kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct Slot {
    pub round: u32,
    pub kind: TurnKind,
    pub index: u32,
}

/// `turns` rounds; each round has a runtime turn and, with cyclictest, a cyclictest turn, the
/// runtime first in even rounds and second in odd ones, so neither always follows the other
/// (a slow drift of the host then weighs on both alike).
pub(super) fn schedule(turns: u32, with_cyclictest: bool) -> Vec<Slot> {
    let mut v = Vec::new();
    for round in 0..turns {
        let rt = Slot {
            round,
            kind: TurnKind::Runtime,
            index: round,
        };
        if !with_cyclictest {
            v.push(rt);
            continue;
        }
        let ct = Slot {
            kind: TurnKind::Cyclictest,
            ..rt
        };
        if round % 2 == 0 {
            v.extend([rt, ct]);
        } else {
            v.extend([ct, rt]);
        }
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn duration_split_examples() {
        let s = |t: u64, n| split_duration(Duration::from_secs(t), n);
        assert_eq!(s(60, 3), Ok(Duration::from_secs(20)));
        assert_eq!(s(12, 2), Ok(Duration::from_secs(6)));
        assert_eq!(s(86_400, 24), Ok(Duration::from_secs(3600)));
        // Rounded down: the soak never runs longer than asked.
        assert_eq!(s(61, 3), Ok(Duration::from_secs(20)));
        assert_eq!(
            s(3, 2),
            Err(SoakError::TurnTooShort {
                total_s: 3.0,
                turns: 2,
                turn_s: 1,
                min_s: 2
            })
        );
        assert_eq!(s(60, 0), Err(SoakError::NoTurns { turns: 0 }));
    }

    proptest! {
        #[test]
        fn split_turns_fill_at_most_the_duration(total_ms in 1u64..400_000_000, turns in 1u32..100) {
            let total = Duration::from_millis(total_ms);
            match split_duration(total, turns) {
                Ok(t) => {
                    prop_assert!(t >= MIN_TURN);
                    prop_assert_eq!(t.subsec_nanos(), 0);
                    prop_assert!(t * turns <= total);
                    // Less than one second per turn is lost to the rounding.
                    prop_assert!(total < (t + Duration::from_secs(1)) * turns);
                }
                Err(_) => prop_assert!(total.as_secs() / (turns as u64) < MIN_TURN.as_secs()),
            }
        }

        #[test]
        fn schedule_alternates_and_balances(turns in 1u32..40) {
            let s = schedule(turns, true);
            prop_assert_eq!(s.len(), 2 * turns as usize);
            for (r, pair) in s.chunks(2).enumerate() {
                prop_assert!(pair.iter().all(|p| p.round == r as u32 && p.index == r as u32));
                let first = if r % 2 == 0 { TurnKind::Runtime } else { TurnKind::Cyclictest };
                prop_assert_eq!(pair[0].kind, first);
                prop_assert!(pair[0].kind != pair[1].kind);
            }
            let alone = schedule(turns, false);
            prop_assert_eq!(alone.len(), turns as usize);
            prop_assert!(alone.iter().all(|p| p.kind == TurnKind::Runtime));
        }
    }
}
