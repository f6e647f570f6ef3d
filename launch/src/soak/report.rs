//! The soak folder's `soak.md`, `soak.json` and figures (`latency_over_time.png`,
//! `wake_distributions.png`), from the turns the soak module collected. It only presents:
//! the verdict is decided by [`super::verdict::judge`].

use super::cyclictest::{CyclictestStatus, TurnSpec};
use super::turns::{CyclictestTurn, RuntimeData, Stats};
use super::verdict::{BudgetLimit, Verdict};
use crate::latency_plot;
use crate::plots::{self, Panel, Series};
use anyhow::Context as _;
use hdrhistogram::Histogram;
use serde_json::json;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

/// Facts about the soak as a whole.
pub struct SoakInfo {
    pub verdict: Verdict,
    pub reasons: Vec<String>,
    pub requested_s: f64,
    pub turns: u32,
    pub turn_s: f64,
    pub wall_s: f64,
    pub load: Option<super::load::LoadKind>,
    pub load_command: Option<String>,
    pub law: &'static str,
    pub rate_hz: f64,
    pub spec: TurnSpec,
    pub cyclictest: CyclictestStatus,
    pub budget: BudgetLimit,
}

/// One row of the runtime/cyclictest comparison.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Ratio {
    pub runtime_ns: u64,
    pub cyclictest_ns: u64,
    /// runtime / cyclictest; None when cyclictest's value is 0.
    pub ratio: Option<f64>,
}

impl Ratio {
    pub fn new(runtime_ns: u64, cyclictest_ns: u64) -> Self {
        Self {
            runtime_ns,
            cyclictest_ns,
            ratio: (cyclictest_ns > 0).then(|| runtime_ns as f64 / cyclictest_ns as f64),
        }
    }
}

/// p50, p99, p99.9 and max of the runtime's wake-up latency against cyclictest's.
pub fn compare(runtime: &Stats, cyclictest: &Stats) -> BTreeMap<&'static str, Ratio> {
    BTreeMap::from([
        ("p50", Ratio::new(runtime.p50, cyclictest.p50)),
        ("p99", Ratio::new(runtime.p99, cyclictest.p99)),
        ("p999", Ratio::new(runtime.p999, cyclictest.p999)),
        ("max", Ratio::new(runtime.max, cyclictest.max)),
    ])
}

fn us(ns: u64) -> String {
    format!("{:.1}", ns as f64 / 1e3)
}

fn merged<'a>(hs: impl Iterator<Item = &'a Histogram<u64>>) -> Histogram<u64> {
    let mut total = flexaxis_rt::latency::new_histogram();
    for h in hs {
        let _ = total.add(h);
    }
    total
}

pub fn write(
    dir: &Path,
    info: &SoakInfo,
    runtime: &[RuntimeData],
    cyclic: &[(CyclictestTurn, Histogram<u64>)],
) -> anyhow::Result<()> {
    // Each runtime turn's first `turn_s` seconds (its start-up and its work cycles; not the
    // stop at its end): the same time as a cyclictest turn.
    let mut rt_wake_h = flexaxis_rt::latency::new_histogram();
    for d in runtime {
        let _ = rt_wake_h.add(d.wake.merged_within(info.turn_s));
    }
    let rt_e2e_h = merged(
        runtime
            .iter()
            .flat_map(|d| d.e2e.intervals.iter().map(|i| &i.histogram)),
    );
    let ct_h = merged(cyclic.iter().map(|c| &c.1));
    let rt_wake = Stats::of(&rt_wake_h);
    let rt_e2e = Stats::of(&rt_e2e_h);
    let ct_wake = Stats::of(&ct_h);
    let comparison = (!cyclic.is_empty()).then(|| compare(&rt_wake, &ct_wake));
    let ct_reason = match &info.cyclictest {
        CyclictestStatus::Unavailable(why) => Some(why.clone()),
        CyclictestStatus::Available(_) if cyclic.is_empty() => {
            Some("no cyclictest turn completed (the soak was interrupted first)".to_string())
        }
        CyclictestStatus::Available(_) => None,
    };
    let (ct_program, ct_version) = match &info.cyclictest {
        CyclictestStatus::Available(c) => (
            Some(c.program.display().to_string()),
            Some(c.version.clone()),
        ),
        CyclictestStatus::Unavailable(_) => (None, None),
    };
    let ct_command = ct_program.as_ref().map(|p| {
        format!(
            "{p} {}",
            super::cyclictest::args(&info.spec, Path::new("cyclictest-turn-K.hist")).join(" ")
        )
    });
    let mut events: BTreeMap<String, u64> = BTreeMap::new();
    for d in runtime {
        for (k, n) in &d.turn.events {
            *events.entry(k.clone()).or_insert(0) += n;
        }
    }
    let max_of = |f: fn(&RuntimeData) -> u64| runtime.iter().map(f).max().unwrap_or(0);
    // Safe stops resumed within the turns, per hour of runtime, and how long each took.
    let stops: u64 = runtime.iter().map(|d| d.turn.safe_stops).sum();
    let resume_times: Vec<f64> = runtime
        .iter()
        .flat_map(|d| d.turn.time_to_resume_s.iter().copied())
        .collect();
    let runtime_s = info.turn_s * runtime.len() as f64;
    let stops_per_hour = (runtime_s > 0.0).then(|| stops as f64 * 3600.0 / runtime_s);
    let resume_mean = (!resume_times.is_empty())
        .then(|| resume_times.iter().sum::<f64>() / resume_times.len() as f64);
    let resume_max = resume_times.iter().copied().reduce(f64::max);
    let equal_time = (!cyclic.is_empty() && ct_wake.count > 0)
        .then(|| rt_wake.count as f64 / ct_wake.count as f64);
    let e2e_max = max_of(|d| d.turn.e2e.max);
    let age_max = max_of(|d| d.turn.sensor_age.max);

    let doc = json!({
        "verdict": info.verdict,
        "exit_code": info.verdict.exit_code(),
        "reasons": info.reasons,
        "requested_s": info.requested_s,
        "turns": info.turns,
        "turn_s": info.turn_s,
        "wall_s": info.wall_s,
        "load": info.load.map(|k| json!({"kind": k, "command": info.load_command})),
        "law": info.law,
        "rate_hz": info.rate_hz,
        "controller": {
            "cpu": info.spec.cpu,
            "priority": info.spec.priority,
            "period_us": info.spec.period_us,
        },
        "budget": info.budget,
        "runtime_turns": runtime.iter().map(|d| &d.turn).collect::<Vec<_>>(),
        "runtime": {
            "wake": rt_wake,
            "e2e": rt_e2e,
            "e2e_max_ns": e2e_max,
            "sensor_age_max_ns": age_max,
        },
        "cyclictest": {
            "ran": !cyclic.is_empty(),
            "reason": ct_reason,
            "program": ct_program,
            "version": ct_version,
            "command": ct_command,
            "turns": cyclic.iter().map(|c| &c.0).collect::<Vec<_>>(),
            "wake": (!cyclic.is_empty()).then_some(ct_wake),
        },
        "comparison": comparison,
        "safe_stops": {
            "count": stops,
            "per_hour": stops_per_hour,
            "time_to_resume_s": { "mean": resume_mean, "max": resume_max },
        },
        "equal_time": {
            "runtime_wake_samples": rt_wake.count,
            "cyclictest_wake_samples": (!cyclic.is_empty()).then_some(ct_wake.count),
            "ratio": equal_time,
        },
        "events": events,
    });
    std::fs::write(
        dir.join("soak.json"),
        serde_json::to_string_pretty(&doc)? + "\n",
    )?;

    let mut s = String::new();
    writeln!(s, "# flexaxis soak report\n")?;
    writeln!(
        s,
        "- verdict: **{}** (exit code {})",
        match info.verdict {
            Verdict::Pass => "PASS — the jitter budget held in every runtime turn",
            Verdict::Violation => "VIOLATION",
            Verdict::Interrupted => "INTERRUPTED (incomplete soak)",
        },
        info.verdict.exit_code()
    )?;
    for r in &info.reasons {
        writeln!(s, "  - {r}")?;
    }
    writeln!(
        s,
        "- {} s requested: {} runtime turns of {} s{}, wall time {:.0} s",
        info.requested_s,
        info.turns,
        info.turn_s,
        if cyclic.is_empty() && ct_reason.is_some() {
            String::new()
        } else {
            format!(
                ", alternating with {} cyclictest turns of {} s",
                info.turns, info.turn_s
            )
        },
        info.wall_s
    )?;
    writeln!(
        s,
        "- background load: {}",
        match (&info.load, &info.load_command) {
            (Some(k), Some(c)) => format!("{} (`{c}`), started once for the whole soak", k.name()),
            _ => "none".into(),
        }
    )?;
    writeln!(
        s,
        "- law {}, {} Hz; controller CPU {}, priority {}; budget ({}) maximum {} us on e2e and sensor age, p99 limit {} us (checked by the controller)",
        info.law,
        info.rate_hz,
        info.spec.cpu.map_or("not pinned".into(), |c| c.to_string()),
        info.spec.priority,
        info.budget.law,
        us(info.budget.max_ns),
        us(info.budget.percentile_ns)
    )?;
    writeln!(
        s,
        "- over all runtime turns: e2e max {} us, sensor age max {} us, controller wake max {} us\n",
        us(e2e_max),
        us(age_max),
        us(rt_wake.max)
    )?;

    writeln!(s, "## Turns, in the order they ran\n")?;
    writeln!(s, "| # | round | kind | start [s] | wall [s] | samples | wake p50 [us] | p99 [us] | p99.9 [us] | max [us] | e2e max [us] | sensor age max [us] | budget events | lost events / latency / telemetry | outcome |")?;
    writeln!(
        s,
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
    )?;
    // What the turn's record misses, in bold when anything (the verdict lists it too).
    let lost = |t: &super::turns::RuntimeTurn| {
        let cell = format!(
            "{} / {} / {}",
            t.event_gaps + t.io_events_dropped,
            t.latency_samples_dropped,
            t.telemetry_lost
        );
        if t.event_gaps + t.io_events_dropped + t.latency_samples_dropped + t.telemetry_lost > 0 {
            format!("**{cell}**")
        } else {
            cell
        }
    };
    let mut rows: Vec<(f64, String)> = Vec::new();
    for d in runtime {
        let t = &d.turn;
        rows.push((
            t.started_s,
            format!(
                "| {} | {} | runtime ([{}]({}/report.md)) | {:.0} | {:.1} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                t.index + 1,
                t.round,
                t.dir,
                t.dir,
                t.started_s,
                t.wall_s,
                t.wake.count,
                us(t.wake.p50),
                us(t.wake.p99),
                us(t.wake.p999),
                us(t.wake.max),
                us(t.e2e.max),
                us(t.sensor_age.max),
                t.budget_events,
                lost(t),
                if t.safe_stops > 0 {
                    format!("{}, {} safe stops resumed", t.outcome, t.safe_stops)
                } else {
                    t.outcome.clone()
                }
            ),
        ));
    }
    for (t, _) in cyclic {
        rows.push((
            t.started_s,
            format!(
                "| {} | {} | cyclictest | {:.0} | {:.1} | {} | {} | {} | {} | {} | - | - | - | - | {} overflows |",
                t.index + 1,
                t.round,
                t.started_s,
                t.wall_s,
                t.wake.count,
                us(t.wake.p50),
                us(t.wake.p99),
                us(t.wake.p999),
                us(t.wake.max),
                t.overflows
            ),
        ));
    }
    rows.sort_by(|a, b| a.0.total_cmp(&b.0));
    for (_, r) in rows {
        writeln!(s, "{r}")?;
    }
    for d in runtime {
        for n in &d.turn.notes {
            writeln!(s, "\nNote, runtime turn {}: {n}", d.turn.index + 1)?;
        }
    }

    writeln!(s, "\n## Safe stops and coverage\n")?;
    writeln!(
        s,
        "- safe stops (a budget stop or a fault, reset and resumed within the turn): {stops}{}{}",
        stops_per_hour.map_or(String::new(), |p| format!(", {p:.0} per hour of runtime")),
        match (resume_mean, resume_max) {
            (Some(m), Some(x)) => format!(", time to resume mean {m:.2} s, max {x:.2} s"),
            _ => String::new(),
        }
    )?;
    match equal_time {
        Some(r) => writeln!(
            s,
            "- equal time: the runtime's controller woke {} times, cyclictest {} times ({:.1} %; the verdict asks for 100 +- {:.0} %)",
            rt_wake.count,
            ct_wake.count,
            r * 100.0,
            super::verdict::EQUAL_TIME_TOLERANCE * 100.0
        )?,
        None => writeln!(
            s,
            "- equal time: no cyclictest samples to compare the runtime's {} wake-ups with",
            rt_wake.count
        )?,
    }

    writeln!(
        s,
        "\n## Wake-up latency: the runtime's loop against the machine's own limit\n"
    )?;
    match &comparison {
        Some(_) => {
            writeln!(
                s,
                "Controller wake-up latency (deadline to wake-up, the first turn length of every runtime turn merged, {} samples) against \
                 cyclictest's ({} samples, {}: one thread, same CPU, priority and period {} us, \
                 `{}`). Ratio = runtime / cyclictest: 1 means the runtime's loop wakes as well as the machine allows.\n",
                rt_wake.count,
                ct_wake.count,
                ct_version.as_deref().unwrap_or("cyclictest"),
                info.spec.period_us,
                ct_command.as_deref().unwrap_or("")
            )?;
            // Both kinds get the same time by construction, unless runtime turns ended early.
            if (rt_wake.count as f64) < 0.8 * ct_wake.count as f64 {
                writeln!(
                    s,
                    "**Unequal time:** the runtime turns recorded {} wake-ups against cyclictest's {} (runtime turns that ended early, see the turns above): the runtime's side covers less of the soak, so its tails are less likely to include the host's worst stalls.\n",
                    rt_wake.count, ct_wake.count
                )?;
            }
            writeln!(s, "| percentile | runtime [us] | cyclictest [us] | ratio |")?;
            writeln!(s, "|---|---|---|---|")?;
            let rows = [
                ("p50", rt_wake.p50, ct_wake.p50),
                ("p90", rt_wake.p90, ct_wake.p90),
                ("p99", rt_wake.p99, ct_wake.p99),
                ("p99.9", rt_wake.p999, ct_wake.p999),
                ("p99.99", rt_wake.p9999, ct_wake.p9999),
                ("max", rt_wake.max, ct_wake.max),
            ];
            for (name, r, c) in rows {
                let ratio = Ratio::new(r, c)
                    .ratio
                    .map_or("-".into(), |x| format!("{x:.2}"));
                writeln!(s, "| {name} | {} | {} | {ratio} |", us(r), us(c))?;
            }
            writeln!(
                s,
                "\ncyclictest counts whole microseconds (each bucket is placed at its middle, +0.5 us); \
                 its samples beyond {} us are overflows, placed at that limit except the largest at \
                 its reported maximum. On a shared VM a few host stalls decide the tails of any \
                 single turn: compare the per-turn maxima above before reading much into a ratio of maxima.",
                super::cyclictest::HISTOGRAM_US
            )?;
            if let Some(why) = &ct_reason {
                writeln!(s, "\nLater cyclictest turns did not run: {why}")?;
            }
        }
        None => {
            writeln!(
                s,
                "**cyclictest could not run: {}.** Only the runtime's distribution is given \
                 (controller wake p50 {} us, p99 {} us, p99.9 {} us, max {} us).",
                ct_reason.as_deref().unwrap_or("unknown reason"),
                us(rt_wake.p50),
                us(rt_wake.p99),
                us(rt_wake.p999),
                us(rt_wake.max)
            )?;
        }
    }

    writeln!(s, "\n## Events, all runtime turns\n")?;
    if events.is_empty() {
        writeln!(s, "None.")?;
    } else {
        writeln!(s, "| event | count | breaks the budget |")?;
        writeln!(s, "|---|---|---|")?;
        for (k, n) in &events {
            writeln!(
                s,
                "| {k} | {n} | {} |",
                if super::verdict::BUDGET_EVENTS
                    .iter()
                    .any(|e| e.name() == k.as_str())
                {
                    "yes"
                } else {
                    "-"
                }
            )?;
        }
        writeln!(
            s,
            "\nEach turn's events with their times: `runtime-turn-K/events.json` (or `events.jsonl`, one a line)."
        )?;
    }
    writeln!(s, "\n## Files\n")?;
    writeln!(s, "- `latency_over_time.png`: p50, p99 and max of the controller wake-up and e2e latency per 1 s interval (runtime turns end to end), budget maximum")?;
    writeln!(s, "- `wake_distributions.png`: runtime and cyclictest wake-up latency against 1/(1-percentile), log axes, with each law's budget")?;
    writeln!(s, "- `runtime-turn-K/`: each runtime turn's full run folder (report.md, *.hlog, events.json, ...)")?;
    writeln!(s, "- `cyclictest-turn-K.hist` / `.log`: cyclictest's histogram and output; `stress-ng.log`: the load's output; `soak.json`: all of the above for machines")?;
    std::fs::write(dir.join("soak.md"), s)?;

    write_figures(dir, info, runtime, &rt_wake_h, &ct_h)
}

/// Both laws' budget from the first runtime turn's `budget.json` (None without a runtime turn).
fn budget_limits(
    dir: &Path,
    runtime: &[RuntimeData],
) -> anyhow::Result<Option<ipc_types::budget::BudgetLimits>> {
    let Some(first) = runtime.first() else {
        return Ok(None);
    };
    let path = dir.join(&first.turn.dir).join("budget.json");
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let limits = serde_json::from_str(&text)
        .with_context(|| format!("parsing {} as the budget of both laws", path.display()))?;
    Ok(Some(limits))
}

fn write_figures(
    dir: &Path,
    info: &SoakInfo,
    runtime: &[RuntimeData],
    rt_wake: &Histogram<u64>,
    ct: &Histogram<u64>,
) -> anyhow::Result<()> {
    // Runtime time: the turns end to end, each turn's intervals at their offset in its log.
    let over_time = |pick: fn(&RuntimeData) -> &super::hlog::IntervalLog| {
        let mut p50 = Vec::new();
        let mut p99 = Vec::new();
        let mut max = Vec::new();
        let mut offset = 0.0;
        for d in runtime {
            let mut end: f64 = 0.0;
            for i in &pick(d).intervals {
                if i.histogram.is_empty() {
                    continue;
                }
                let t = offset + i.start_s + i.duration_s;
                let v = |q: f64| i.histogram.value_at_quantile(q) as f64 / 1e3;
                p50.push((t, v(0.5)));
                p99.push((t, v(0.99)));
                max.push((t, i.histogram.max() as f64 / 1e3));
                end = end.max(i.start_s + i.duration_s);
            }
            offset += end;
        }
        (p50, p99, max)
    };
    let (w50, w99, wmax) = over_time(|d| &d.wake);
    let (e50, e99, emax) = over_time(|d| &d.e2e);
    let t_end = emax.iter().chain(&wmax).map(|p| p.0).fold(1.0, f64::max);
    let budget_us = info.budget.max_ns as f64 / 1e3;
    let boundaries = if runtime.len() > 1 {
        format!(", {} turns end to end", runtime.len())
    } else {
        String::new()
    };
    plots::write_png(
        &dir.join("latency_over_time.png"),
        1200,
        380,
        &[
            Panel {
                title: format!("Controller wake-up latency per 1 s interval{boundaries}"),
                x_label: "runtime time [s]".into(),
                y_label: "latency [us]".into(),
                series: vec![
                    Series::new("max", wmax, plots::INDUSTRIAL, 1),
                    Series::new("p99", w99, plots::ACCFB, 2),
                    Series::new("p50", w50, plots::REFERENCE, 2),
                ],
                log_x: false,
                y_range: None,
            },
            Panel {
                title: format!(
                    "Sensor-to-force (e2e) latency per 1 s interval, budget maximum {budget_us:.0} us ({})",
                    info.budget.law
                ),
                x_label: "runtime time [s]".into(),
                y_label: "latency [us]".into(),
                series: vec![
                    Series::new("max", emax, plots::INDUSTRIAL, 1),
                    Series::new("p99", e99, plots::ACCFB, 2),
                    Series::new("p50", e50, plots::REFERENCE, 2),
                    Series::new(
                        "budget maximum",
                        vec![(0.0, budget_us), (t_end, budget_us)],
                        plots::LIMIT,
                        2,
                    ),
                ],
                log_x: false,
                y_range: None,
            },
        ],
    )?;
    let mut curves = vec![latency_plot::Distribution {
        label: format!("runtime controller wake-up ({} samples)", rt_wake.len()),
        histogram: rt_wake.clone(),
        // Apart from the laws' colours, which the budget lines use.
        color: plots::REFERENCE,
        width: 2,
    }];
    if !ct.is_empty() {
        curves.push(latency_plot::Distribution {
            label: format!(
                "cyclictest, same CPU, priority, period ({} samples)",
                ct.len()
            ),
            histogram: ct.clone(),
            color: plotters::style::RGBColor(255, 127, 14),
            width: 2,
        });
    }
    latency_plot::write_png(
        &dir.join("wake_distributions.png"),
        (1100, 620),
        &latency_plot::DistributionFigure {
            title: "Wake-up latency distributions against the jitter budget".into(),
            curves,
            budgets: budget_limits(dir, runtime)?
                .map(|limits| latency_plot::AxisBudget {
                    axis: String::new(),
                    limits,
                })
                .into_iter()
                .collect(),
        },
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ratios_are_runtime_over_cyclictest() {
        let r = Stats {
            count: 10,
            p50: 30,
            p99: 200,
            p999: 500,
            max: 900,
            ..Stats::default()
        };
        let c = Stats {
            count: 10,
            p50: 10,
            p99: 100,
            p999: 0,
            max: 300,
            ..Stats::default()
        };
        let m = compare(&r, &c);
        assert_eq!(m["p50"].ratio, Some(3.0));
        assert_eq!(m["p99"].ratio, Some(2.0));
        assert_eq!(m["p999"].ratio, None, "no ratio to a zero");
        assert_eq!(m["max"].ratio, Some(3.0));
        assert_eq!(m.len(), 4);
    }
}
