//! The verdict of a soak: [`judge`] weighs the runtime turns' summaries against the budget
//! maximum of the configured law, the record's completeness, the background load and the
//! runtime's and cyclictest's wake-ups on equal time; and the exit code of each verdict. Pure:
//! it reads no file (the turns are read by [`super::turns`]) and presents nothing (that is
//! [`super::report`]).

use super::turns::RuntimeTurn;
use ipc_types::messages::EventKind;
use serde::Serialize;

/// Event kinds that mean the budget was broken (what the controller does about a breach).
/// A `controlled_stop` counts only when something made it (its value is the cause's code).
pub(super) const BUDGET_EVENTS: [EventKind; 3] = [
    EventKind::Degraded,
    EventKind::ControlledStop,
    EventKind::Fault,
];
/// Exit code of a soak that broke the budget.
pub(super) const EXIT_VIOLATION: u8 = 3;
/// Exit code of a soak stopped by Ctrl-C before its end (the conventional 128 + SIGINT).
pub(super) const EXIT_INTERRUPTED: u8 = 130;

/// The verdict of a soak.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub(super) enum Verdict {
    Pass,
    Violation,
    Interrupted,
}

impl Verdict {
    pub fn exit_code(self) -> u8 {
        match self {
            Verdict::Pass => 0,
            Verdict::Violation => EXIT_VIOLATION,
            Verdict::Interrupted => EXIT_INTERRUPTED,
        }
    }
}

/// The budget a soak is judged against: the maximum of the configured law.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub(super) struct BudgetLimit {
    pub law: &'static str,
    pub max_ns: u64,
    pub percentile_ns: u64,
}

/// The runtime's wake-up samples must be within this fraction of cyclictest's, so both are
/// compared on equal time.
pub(super) const EQUAL_TIME_TOLERANCE: f64 = 0.1;

/// Wake-up samples of both kinds over the soak, each turn taken over its first turn length.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct EqualTime {
    pub runtime: u64,
    pub cyclictest: u64,
}

/// The verdict and its reasons from the turns: any runtime turn that did not complete, any loop
/// latency (what the budget checks) above the budget maximum, any budget event, any event,
/// telemetry record or latency sample lost (the record is incomplete), a load that ended early.
pub(super) fn judge(
    turns: &[RuntimeTurn],
    budget: &BudgetLimit,
    interrupted: bool,
    load_problem: Option<&str>,
    wake_samples: Option<EqualTime>,
) -> (Verdict, Vec<String>) {
    let mut reasons = Vec::new();
    let us = |ns: u64| ns as f64 / 1e3;
    for t in turns {
        let k = t.index + 1;
        if !t.completed {
            reasons.push(format!("runtime turn {k} ended early: {}", t.outcome));
        }
        if t.wake.count == 0 {
            reasons.push(format!(
                "runtime turn {k} recorded no controller latency samples"
            ));
        }
        for (name, s) in [("loop latency", &t.loop_latency)] {
            if s.max > budget.max_ns {
                reasons.push(format!(
                    "runtime turn {k}: {name} max {:.1} us > budget maximum {:.1} us ({})",
                    us(s.max),
                    us(budget.max_ns),
                    budget.law
                ));
            }
        }
        let events_lost = t.event_gaps + t.io_events_dropped;
        if events_lost > 0 || t.latency_samples_dropped > 0 || t.telemetry_lost > 0 {
            reasons.push(format!(
                "runtime turn {k} lost {events_lost} events / {} latency samples{}: the record is incomplete",
                t.latency_samples_dropped,
                if t.telemetry_lost > 0 {
                    format!(" / {} telemetry records", t.telemetry_lost)
                } else {
                    String::new()
                }
            ));
        }
        if t.budget_events > 0 {
            let list: Vec<String> = BUDGET_EVENTS
                .iter()
                .filter_map(|e| t.events.get(e.name()).map(|n| format!("{} x{n}", e.name())))
                .collect();
            reasons.push(format!(
                "runtime turn {k}: {} budget events ({})",
                t.budget_events,
                list.join(", ")
            ));
        }
    }
    if let Some(p) = load_problem {
        reasons.push(p.to_string());
    }
    if let Some(EqualTime {
        runtime: rt,
        cyclictest: ct,
    }) = wake_samples.filter(|e| e.cyclictest > 0)
    {
        let ratio = rt as f64 / ct as f64;
        if (ratio - 1.0).abs() > EQUAL_TIME_TOLERANCE && !interrupted {
            reasons.push(format!(
                "the runtime turns recorded {rt} wake-ups against cyclictest's {ct} ({:.0} %): not compared on equal time",
                ratio * 100.0
            ));
        }
    }
    let verdict = if interrupted {
        Verdict::Interrupted
    } else if reasons.is_empty() {
        Verdict::Pass
    } else {
        Verdict::Violation
    };
    (verdict, reasons)
}

#[cfg(test)]
mod tests {
    use super::super::turns::Stats;
    use super::*;
    use std::collections::BTreeMap;

    fn clean_turn(index: u32) -> RuntimeTurn {
        let stats = Stats {
            count: 1000,
            p50: 20_000,
            p90: 30_000,
            p99: 90_000,
            p999: 200_000,
            p9999: 300_000,
            max: 400_000,
        };
        RuntimeTurn {
            index,
            round: index,
            dir: format!("runtime-turn-{}", index + 1),
            outcome: "completed".into(),
            completed: true,
            started_s: 0.0,
            wall_s: 10.0,
            wake: stats,
            e2e: stats,
            sensor_age: stats,
            loop_latency: stats,
            safe_stops: 0,
            time_to_resume_s: Vec::new(),
            events: BTreeMap::from([("sensor_stale".to_string(), 4)]),
            budget_events: 0,
            event_gaps: 0,
            io_events_dropped: 0,
            telemetry_lost: 0,
            latency_samples_dropped: 0,
            notes: Vec::new(),
        }
    }

    const BUDGET: BudgetLimit = BudgetLimit {
        law: "accfb",
        max_ns: 1_346_191,
        percentile_ns: 673_095,
    };

    #[test]
    fn verdict_of_clean_and_broken_soaks() {
        let clean = [clean_turn(0), clean_turn(1)];
        assert_eq!(
            judge(&clean, &BUDGET, false, None, None),
            (Verdict::Pass, vec![])
        );

        let mut over = clean.clone();
        over[1].loop_latency.max = BUDGET.max_ns + 1;
        let (v, r) = judge(&over, &BUDGET, false, None, None);
        assert_eq!(v, Verdict::Violation);
        assert_eq!(r.len(), 1);
        assert!(
            r[0].contains("turn 2") && r[0].contains("loop latency"),
            "{r:?}"
        );

        // Exactly at the maximum is within the budget (the controller breaches on >).
        let mut at = clean.clone();
        at[0].loop_latency.max = BUDGET.max_ns;
        assert_eq!(judge(&at, &BUDGET, false, None, None).0, Verdict::Pass);

        let mut degraded = clean.clone();
        degraded[0].events.insert("degraded".into(), 1);
        degraded[0].events.insert("controlled_stop".into(), 1);
        degraded[0].budget_events = 2;
        let (v, r) = judge(&degraded, &BUDGET, false, None, None);
        assert_eq!(v, Verdict::Violation);
        assert!(r[0].contains("degraded x1, controlled_stop x1"), "{r:?}");

        let mut died = clean.clone();
        died[0].completed = false;
        died[0].wake.count = 0;
        assert_eq!(judge(&died, &BUDGET, false, None, None).1.len(), 2);

        assert_eq!(
            judge(&clean, &BUDGET, false, Some("load ended"), None).0,
            Verdict::Violation
        );
        assert_eq!(
            judge(&over, &BUDGET, true, None, None).0,
            Verdict::Interrupted
        );
    }

    #[test]
    fn verdict_of_an_incomplete_record() {
        let clean = [clean_turn(0), clean_turn(1), clean_turn(2)];
        let mut lost = clean.clone();
        lost[0].event_gaps = 2;
        lost[0].io_events_dropped = 1;
        lost[1].latency_samples_dropped = 40;
        lost[2].telemetry_lost = 5;
        let (v, r) = judge(&lost, &BUDGET, false, None, None);
        assert_eq!(v, Verdict::Violation);
        assert_eq!(
            r,
            [
                "runtime turn 1 lost 3 events / 0 latency samples: the record is incomplete",
                "runtime turn 2 lost 0 events / 40 latency samples: the record is incomplete",
                "runtime turn 3 lost 0 events / 0 latency samples / 5 telemetry records: the record is incomplete",
            ]
        );
        // Counted once per turn, beside its other reasons.
        let mut both = clean.clone();
        both[1].event_gaps = 1;
        both[1].loop_latency.max = BUDGET.max_ns + 1;
        let (_, r) = judge(&both, &BUDGET, false, None, None);
        assert_eq!(r.len(), 2, "{r:?}");
        assert!(r.iter().all(|x| x.starts_with("runtime turn 2")), "{r:?}");
    }

    #[test]
    fn the_runtime_and_cyclictest_are_compared_on_equal_time() {
        // Two turns of 1000 wake-ups against 2100 of cyclictest: 95 %, within 10 %.
        let turns = [clean_turn(0), clean_turn(1)];
        assert_eq!(
            judge(
                &turns,
                &BUDGET,
                false,
                None,
                Some(EqualTime {
                    runtime: 2000,
                    cyclictest: 2100
                })
            )
            .0,
            Verdict::Pass
        );
        // A runtime that stopped early covers 2000 of 3000: refused as unequal time.
        let (v, r) = judge(
            &turns,
            &BUDGET,
            false,
            None,
            Some(EqualTime {
                runtime: 2000,
                cyclictest: 3000,
            }),
        );
        assert_eq!(v, Verdict::Violation);
        assert!(r[0].contains("not compared on equal time"), "{r:?}");
    }

    #[test]
    fn exit_codes() {
        assert_eq!(Verdict::Pass.exit_code(), 0);
        assert_eq!(Verdict::Violation.exit_code(), 3);
        assert_eq!(Verdict::Interrupted.exit_code(), 130);
    }
}
