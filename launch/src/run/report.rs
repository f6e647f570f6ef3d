//! The run folder's `report.md` and figures, written from what the processes left there
//! (latency summaries, budget, preflights, moves) and what the recorder saw.

use super::recorder::{events, Recorded, RecorderSummary, SUMMARY_FILE};
use crate::plots::{self, Panel, Series};
use flexaxis_trajectory::supervisor::{moves_file_name, read_moves, MoveEntry};
use flexaxis_trajectory::work_cycle::Direction;
use flexaxis_virtual_drive::process::{VirtualDriveSummary, SUMMARY_FILE as VIRTUAL_DRIVE_SUMMARY};
use ipc_types::messages::AxisState;
use ipc_types::run::RunDescription;
use ipc_types::summary::{ControllerSummary, IoSummary, CONTROLLER_SUMMARY_FILE, IO_SUMMARY_FILE};
use serde_json::Value;
use std::fmt::Write as _;
use std::path::Path;
use std::time::Duration;

/// Facts about the run that only the launcher knows.
pub struct RunInfo {
    pub outcome: String,
    pub namespace: String,
    pub startup: Duration,
    pub duration: Duration,
    pub cycles_requested: u32,
    pub exits: Vec<(&'static str, String)>,
    pub stale_nodes_cleaned: usize,
    pub leftover_files: Vec<String>,
    /// The scenario's faults (`--faults`), empty without.
    pub faults: Vec<ipc_types::faults::Fault>,
    /// How the axis was brought to rest at the end.
    pub stop: super::stop::StopReport,
    /// The drive's final state from `io_summary.json`.
    pub drive: super::FinalDrives,
    /// Safe stops the run came back from.
    pub resumes: Vec<super::Resume>,
}

/// Rows of the report's event table (the rest is in the event files).
const EVENTS_SHOWN: usize = 200;

/// What a run failed to record, as counted by whoever lost it: the recorder's sequence gaps
/// (`recorder_summary.json`) and the processes' full queues (`controller_summary.json`,
/// `io_summary.json`, `*_latency.json`).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RecordLosses {
    /// Controller events never received (sequence gaps).
    pub event_gaps: u64,
    /// Telemetry records never received (sequence gaps).
    pub telemetry_lost: u64,
    /// Latency samples the controller's loop could not hand to its recorder.
    pub controller_latency_dropped: u64,
    /// The same for the I/O loop.
    pub io_latency_dropped: u64,
    /// Drive events (io.log) the I/O loop could not hand over.
    pub io_events_dropped: u64,
    /// Messages written to `run.mcap`, and those its writer could not write.
    pub mcap_messages: u64,
    pub mcap_unwritten: u64,
    /// Counts that could not be read (missing or unreadable file): unknown, not zero.
    pub unknown: Vec<String>,
}

impl RecordLosses {
    pub fn read(dir: &Path) -> Self {
        let mut unknown = Vec::new();
        let ctrl = ControllerSummary::load(&dir.join(CONTROLLER_SUMMARY_FILE))
            .map_err(|e| unknown.push(format!("{CONTROLLER_SUMMARY_FILE} ({e})")))
            .ok();
        let io = IoSummary::load(&dir.join(IO_SUMMARY_FILE))
            .map_err(|e| unknown.push(format!("{IO_SUMMARY_FILE} ({e})")))
            .ok();
        let recorder = RecorderSummary::load(dir)
            .map_err(|e| unknown.push(format!("{SUMMARY_FILE} ({e:#})")))
            .ok();
        let mut count = |file: &str, key: &str| -> u64 {
            let found = match read_json(&dir.join(file)) {
                // `*_latency.json`: one summary per metric, each with the queue's count.
                Some(Value::Array(list)) => list.iter().filter_map(|m| m[key].as_u64()).max(),
                Some(v) => v[key].as_u64(),
                None => None,
            };
            found.unwrap_or_else(|| {
                unknown.push(format!("{file} ({key})"));
                0
            })
        };
        // A process's summary and its `*_latency.json` count the same queue: the larger is
        // the later reading.
        let controller_latency_dropped = count("controller_latency.json", "dropped")
            .max(ctrl.map_or(0, |c| c.latency_samples_dropped));
        let io_latency_dropped =
            count("io_latency.json", "dropped").max(io.as_ref().map_or(0, |s| s.latency_dropped));
        Self {
            event_gaps: recorder.as_ref().map_or(0, |r| r.event_gaps),
            telemetry_lost: recorder.as_ref().map_or(0, |r| r.lost),
            controller_latency_dropped,
            io_latency_dropped,
            io_events_dropped: io.map_or(0, |s| s.events_dropped),
            mcap_messages: recorder.as_ref().map_or(0, |r| r.mcap.messages),
            mcap_unwritten: recorder.as_ref().map_or(0, |r| r.mcap.unwritten),
            unknown,
        }
    }

    pub fn latency_samples_dropped(&self) -> u64 {
        self.controller_latency_dropped + self.io_latency_dropped
    }

    /// Events of either kind lost: the controller's (gaps) and the I/O's (dropped).
    pub fn events_lost(&self) -> u64 {
        self.event_gaps + self.io_events_dropped
    }

    pub fn is_complete(&self) -> bool {
        self.events_lost() == 0
            && self.telemetry_lost == 0
            && self.latency_samples_dropped() == 0
            && self.mcap_unwritten == 0
    }

    /// The report's line: each count, a non-zero one in bold.
    pub fn line(&self) -> String {
        let mark = |n: u64, what: &str| {
            if n == 0 {
                format!("{n} {what}")
            } else {
                format!("**{n} {what}**")
            }
        };
        let mut line = format!(
            "record: {} ({}, {}, {} (controller {}, io {}), {}; run.mcap: {} messages, {})",
            if self.is_complete() {
                "complete"
            } else {
                "**INCOMPLETE**"
            },
            mark(self.event_gaps, "event sequence gaps"),
            mark(self.telemetry_lost, "telemetry records lost"),
            mark(self.latency_samples_dropped(), "latency samples dropped"),
            self.controller_latency_dropped,
            self.io_latency_dropped,
            mark(self.io_events_dropped, "io events dropped"),
            self.mcap_messages,
            mark(self.mcap_unwritten, "unwritten")
        );
        if !self.unknown.is_empty() {
            line.push_str(&format!("; unknown: {}", self.unknown.join(", ")));
        }
        line
    }
}

/// Which I/O backend ran, and on EtherCAT the bus's round trip at the sample instants
/// (`bus_rtt` of `io_latency.json`), the master's lost exchanges and working-counter errors
/// (`io_summary.json`) and, on a virtual drive, what its fault switches swallowed.
fn backend_line(run: &RunDescription, io_lat: &Value, dir: &Path) -> String {
    if !run.io.section().is_ethercat() {
        return "- I/O backend: **sim** (the simulated machine inside the I/O process)".into();
    }
    let rtt = io_lat
        .as_array()
        .and_then(|l| l.iter().find(|m| m["name"] == "bus_rtt"));
    let figures = match rtt {
        Some(m) if m["count"].as_u64().unwrap_or(0) > 0 => format!(
            "bus round trip over {} exchanges: p50 {} us, p99 {} us, p99.9 {} us, max {} us",
            m["count"],
            us(&m["p50"]),
            us(&m["p99"]),
            us(&m["p999"]),
            us(&m["max"])
        ),
        _ => "bus round trip: **no exchange recorded**".into(),
    };
    let counts = match IoSummary::load(&dir.join(IO_SUMMARY_FILE)).map(|s| s.bus) {
        Ok(Some(b)) => format!(
            "; {} exchanges, {} lost (no answer after every resend), {} working-counter errors",
            b.exchanges, b.failed_exchanges, b.wkc_errors
        ),
        Ok(None) => "; bus counters: **not in io_summary.json**".into(),
        Err(e) => format!("; bus counters: **unknown** ({e})"),
    };
    let virtual_drive = match VirtualDriveSummary::load(&dir.join(VIRTUAL_DRIVE_SUMMARY)) {
        Ok(v) => format!(
            "; virtual drive: {} frames answered of {} received, fault switches: {} lost, {} while the cable was pulled, {} working counters corrupted, {} drive faults raised",
            v.serve.counters.answered,
            v.serve.counters.frames_received,
            v.bus.faults.frames_lost,
            v.bus.faults.frames_dropped_cable_pulled,
            v.bus.faults.working_counters_corrupted,
            v.bus.faults.drive_faults_raised
        ),
        Err(_) => String::new(),
    };
    format!(
        "- I/O backend: **ethercat** on `{}`; {figures}{counts}{virtual_drive}",
        run.io.interface().unwrap_or("?")
    )
}

fn read_json(path: &Path) -> Option<Value> {
    serde_json::from_str(&std::fs::read_to_string(path).ok()?).ok()
}

fn us(v: &Value) -> String {
    v.as_u64()
        .map_or("-".into(), |ns| format!("{:.1}", ns as f64 / 1e3))
}

fn opt_num(v: Option<&Value>, scale: f64, digits: usize) -> String {
    match v.and_then(Value::as_f64) {
        Some(x) => format!("{:.*}", digits, x * scale),
        None => "never".into(),
    }
}

/// The run folder's budget file.
pub const BUDGET_FILE: &str = "budget.json";

/// `budget.json`: the first axis's budget at the top level (the keys of a single axis's), and
/// with several axes every axis's under `"axes"` by name.
pub fn budget_json(run: &RunDescription) -> Value {
    let mut v = serde_json::to_value(run.axes[0].budget).expect("a budget serializes");
    if run.axis_count() > 1 {
        v["axes"] = run
            .names()
            .zip(&run.axes)
            .map(|(n, a)| {
                (
                    n.to_string(),
                    serde_json::to_value(a.budget).expect("a budget serializes"),
                )
            })
            .collect::<serde_json::Map<_, _>>()
            .into();
    }
    v
}

fn moves_table(s: &mut String, moves: &Result<Vec<MoveEntry>, String>) -> std::fmt::Result {
    writeln!(s, "| # | from | to | m_settle_0.2 [s] | l_settle_0.5 [s] | l_settle_0.2 [s] | res_amp [mm] | laser res_amp [mm] | e1_max [mm] | u_max [N] | longest loop latency [ms] | note |")?;
    writeln!(s, "|---|---|---|---|---|---|---|---|---|---|---|---|")?;
    let list = match moves {
        Ok(list) => list,
        Err(why) => {
            return writeln!(
                s,
                "| - | no moves from the trajectory process ({why}) | | | | | | | | | | |"
            )
        }
    };
    for m in list {
        let metric = |k: &str| m.metrics.as_ref().and_then(|x| x.get(k));
        let num = |v: Option<f64>, scale: f64, digits: usize| match v {
            Some(x) => format!("{:.*}", digits, x * scale),
            None => "never".into(),
        };
        writeln!(
            s,
            "| {}{} | {:.3} | {:.3} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            m.index,
            if m.direction == Direction::Approach {
                " (approach)"
            } else {
                ""
            },
            m.start,
            m.target,
            opt_num(metric("m_settle_0.2"), 1.0, 3),
            opt_num(metric("l_settle_0.5"), 1.0, 3),
            opt_num(metric("l_settle_0.2"), 1.0, 3),
            opt_num(metric("res_amp"), 1e3, 3),
            num(m.laser.and_then(|l| l.laser_res_amp), 1e3, 3),
            opt_num(metric("e1_max"), 1e3, 3),
            opt_num(metric("u_max"), 1.0, 0),
            num(m.timing.map(|t| t.loop_latency_max_s), 1e3, 2),
            m.refused.as_deref().unwrap_or("")
        )?;
    }
    Ok(())
}

/// The drift watch of one axis: the line that says whether its modal masses drifted, then
/// each move's estimates against the controller's values.
fn drift_section(
    s: &mut String,
    name: &str,
    controller: &ipc_types::ControllerParams,
    moves: &Result<Vec<MoveEntry>, String>,
) -> std::fmt::Result {
    use flexaxis_trajectory::identify::MassVerdict;
    let Ok(list) = moves else { return Ok(()) };
    let checked: Vec<(&MoveEntry, &flexaxis_trajectory::identify::MassCheck)> = list
        .iter()
        .filter_map(|m| m.masses.as_ref().map(|c| (m, c)))
        .collect();
    let failed = list.iter().filter(|m| m.masses_error.is_some()).count();
    if checked.is_empty() && failed == 0 {
        return Ok(());
    }
    let warn = controller.drift_warn;
    let drifted: Vec<_> = checked
        .iter()
        .filter(|(_, c)| c.verdict == MassVerdict::ModelDrift)
        .collect();
    let conclusive = checked
        .iter()
        .filter(|(_, c)| c.verdict != MassVerdict::Inconclusive)
        .count();
    writeln!(s, "\n### Drift watch, axis `{name}`\n")?;
    if let Some((m, c)) = drifted.first() {
        writeln!(
            s,
            "**model_drift**: {} of {} moves estimate a modal mass more than {:.0} % off the controller's (first: move {}, {}); the controller has m1 = {} kg, m2 = {} kg. Identify the axis (`flexaxis identify`) and update `[controller]`.\n",
            drifted.len(),
            checked.len(),
            warn * 1e2,
            m.index,
            c.drifted
                .iter()
                .map(|n| {
                    let (est, ci, d) = if n == "m1" {
                        (c.m1_kg, c.m1_ci95_kg, c.m1_departure)
                    } else {
                        (c.m2_kg, c.m2_ci95_kg, c.m2_departure)
                    };
                    format!("{n} = {est:.1} +- {ci:.1} kg, {:+.1} %", d * 1e2)
                })
                .collect::<Vec<_>>()
                .join(", "),
            controller.m1,
            controller.m2
        )?;
    } else if conclusive > 0 {
        writeln!(
            s,
            "No model drift: {conclusive} of {} moves estimate both modal masses within {:.0} % of the controller's ({failed} records gave no estimate).\n",
            checked.len(),
            warn * 1e2,
        )?;
    } else {
        writeln!(
            s,
            "Drift watch inconclusive: no move's estimate was precise enough to tell a {:.0} % departure ({} estimated, {failed} without an estimate).\n",
            warn * 1e2,
            checked.len()
        )?;
    }
    writeln!(
        s,
        "| # | m1 [kg] | m2 [kg] | m1 off [%] | m2 off [%] | rows | verdict |"
    )?;
    writeln!(s, "|---|---|---|---|---|---|---|")?;
    for m in list {
        match (&m.masses, &m.masses_error) {
            (Some(c), _) => writeln!(
                s,
                "| {} | {:.1} +- {:.1} | {:.1} +- {:.1} | {:+.1} | {:+.1} | {} | {} |",
                m.index,
                c.m1_kg,
                c.m1_ci95_kg,
                c.m2_kg,
                c.m2_ci95_kg,
                c.m1_departure * 1e2,
                c.m2_departure * 1e2,
                c.rows,
                match c.verdict {
                    MassVerdict::Ok => "ok",
                    MassVerdict::ModelDrift => "model_drift",
                    MassVerdict::Inconclusive => "inconclusive",
                }
            )?,
            (None, Some(e)) => {
                writeln!(s, "| {} | - | - | - | - | - | no estimate: {e} |", m.index)?
            }
            (None, None) => {}
        }
    }
    Ok(())
}

/// The machine's sections: every axis's law, budget and loop latency, and the path.
fn machine_sections(
    s: &mut String,
    dir: &Path,
    run: &RunDescription,
    rec: &Recorded,
) -> std::fmt::Result {
    writeln!(s, "\n## Axes\n")?;
    writeln!(s, "One controller loop computes every axis each cycle; each axis has the jitter budget of its own loop (a flexible axis's over the stiffness its coupled axis spans, a rigid axis's industrial loop on its mass). A stop of any axis stops every axis along the path.\n")?;
    writeln!(s, "| axis | model | law | mode | budget max accfb [us] | budget max industrial [us] | loop latency checked | p50 [us] | p99 [us] | max [us] | within its law's budget | final state |")?;
    writeln!(s, "|---|---|---|---|---|---|---|---|---|---|---|---|")?;
    for (i, (a, r)) in run.machine.axes.iter().zip(&run.axes).enumerate() {
        let rec_axis = rec.axes.get(i);
        let h = rec_axis.map(|x| &x.loop_latency);
        let q = |p: f64| {
            h.filter(|h| !h.is_empty()).map_or("-".to_string(), |h| {
                format!("{:.1}", h.value_at_quantile(p) as f64 / 1e3)
            })
        };
        let law_max = r.budget.for_law(a.controller.law).max_ns;
        let max = h.filter(|h| !h.is_empty()).map(|h| h.max());
        let state = rec_axis
            .and_then(|x| x.last)
            .and_then(|t| t.axis_state().ok())
            .map_or("?", AxisState::name);
        writeln!(
            s,
            "| {} | {} | {} | {} | {} | {:.1} | {} | {} | {} | {} | {} | {} |",
            a.name,
            if a.plant.is_flexible() {
                "flexible"
            } else {
                "rigid"
            },
            a.controller.law.name(),
            a.mode.name(),
            if a.plant.is_flexible() {
                format!("{:.1}", r.budget.accfb.max_ns as f64 / 1e3)
            } else {
                "- (no accelerometer loop)".to_string()
            },
            r.budget.industrial.max_ns as f64 / 1e3,
            h.map_or(0, |h| h.len()),
            q(0.5),
            q(0.99),
            max.map_or("-".to_string(), |m| format!("{:.1}", m as f64 / 1e3)),
            match max {
                None => "-",
                Some(m) if m <= law_max => "yes",
                Some(_) => "NO",
            },
            state
        )?;
    }
    if let Some(p) = rec.path {
        let path = &run.machine.path;
        writeln!(s, "\n## Path\n")?;
        writeln!(
            s,
            "Straight line from ({}) to ({}), {:.4} m. The motors' largest distance from it (encoders): **{:.4} mm** (t = {:.3} s) over {} cycles with every axis's record; during stops (some axis stopping, {} cycles): **{:.4} mm**. The loads' (the tool's; simulated truth): {} over the run, {} during stops. See `path.png`.",
            path.start.iter().map(|v| format!("{v}")).collect::<Vec<_>>().join(", "),
            path.target.iter().map(|v| format!("{v}")).collect::<Vec<_>>().join(", "),
            path.length(),
            p.max_m * 1e3,
            p.max_at_s,
            p.rows,
            p.stopping_rows,
            p.stopping_max_m * 1e3,
            p.load_max_m.map_or("not known".into(), |m| format!("**{:.4} mm**", m * 1e3)),
            p.load_stopping_max_m.map_or("-".into(), |m| format!("**{:.4} mm**", m * 1e3)),
        )?;
    }
    for (i, a) in run.machine.axes.iter().enumerate().skip(1) {
        writeln!(s, "\n## Moves of axis `{}`\n", a.name)?;
        moves_table(s, &read_moves(&dir.join(moves_file_name(i, &a.name))))?;
    }
    Ok(())
}

pub fn write(
    dir: &Path,
    run: &RunDescription,
    info: &RunInfo,
    rec: &Recorded,
) -> anyhow::Result<()> {
    let budget = read_json(&dir.join(BUDGET_FILE)).unwrap_or(Value::Null);
    let ctrl_lat = read_json(&dir.join("controller_latency.json")).unwrap_or(Value::Null);
    let io_lat = read_json(&dir.join("io_latency.json")).unwrap_or(Value::Null);
    let moves = read_moves(&dir.join(moves_file_name(0, &run.machine.axes[0].name)));
    let mut s = String::new();
    let realtime: Vec<(String, bool, Vec<String>)> = ["io", "controller", "trajectory"]
        .iter()
        .filter_map(|name| {
            let p = read_json(&dir.join(format!("{name}_preflight.json")))?;
            let warnings = p["warnings"]
                .as_array()
                .map(|w| {
                    w.iter()
                        .filter_map(|x| x.as_str().map(String::from))
                        .collect()
                })
                .unwrap_or_default();
            let rt = p["preempt_model"] == Value::String("preempt_rt".into())
                && p["fifo_granted"] == Value::Bool(true)
                && p["mlock_granted"] == Value::Bool(true);
            Some((name.to_string(), rt, warnings))
        })
        .collect();
    let is_rt = !realtime.is_empty()
        && realtime
            .iter()
            .filter(|(n, ..)| n != "trajectory")
            .all(|(_, rt, _)| *rt);

    writeln!(s, "# flexaxis run report\n")?;
    writeln!(s, "- outcome: **{}**", info.outcome)?;
    if let Some(t) = read_json(&dir.join(crate::faults::host::PROFILE_FILE)) {
        writeln!(
            s,
            "- timing profile: **{}** ({}); drive watchdog {} ms, stale frames {} us",
            t["profile"].as_str().unwrap_or("?"),
            t["reason"].as_str().unwrap_or(""),
            t["watchdog_ms"],
            t["sensor_stale_us"]
        )?;
    }
    writeln!(
        s,
        "- real-time: **{}**",
        if is_rt {
            "yes (PREEMPT_RT kernel, SCHED_FIFO and mlockall granted)"
        } else {
            "NO — see the preflight warnings below; latency figures are those of a non-real-time host"
        }
    )?;
    writeln!(s, "{}", backend_line(run, &io_lat, dir))?;
    let first = &run.machine.axes[0];
    if run.axis_count() > 1 {
        writeln!(
            s,
            "- machine of {} axes: {}",
            run.axis_count(),
            run.machine
                .axes
                .iter()
                .map(|a| format!(
                    "`{}` {} {}",
                    a.name,
                    if a.plant.is_flexible() {
                        "flexible"
                    } else {
                        "rigid"
                    },
                    a.controller.law.name()
                ))
                .collect::<Vec<_>>()
                .join(", ")
        )?;
    }
    writeln!(
        s,
        "- law {}, {} reference, {} profile, J = {} m/s^3, {:?} sensors, {} cycles requested, cycle period {} s",
        first.controller.law.name(),
        first.mode.name(),
        run.machine.path.profile.name(),
        run.machine.path.j_max,
        first.sensors.model,
        if info.cycles_requested == u32::MAX { "until stopped".to_string() } else { info.cycles_requested.to_string() },
        run.runtime.cycle_period_s
    )?;
    writeln!(
        s,
        "- start-up {:.2} s, run {:.2} s, namespace `{}`",
        info.startup.as_secs_f64(),
        info.duration.as_secs_f64(),
        info.namespace
    )?;
    writeln!(
        s,
        "- telemetry: {} records recorded, {} lost (sequence gaps), {} rejected",
        rec.status.records, rec.status.lost, rec.status.rejected
    )?;
    if info.faults.is_empty() {
        writeln!(s, "- faults injected: none")?;
    } else {
        let list: Vec<String> = info
            .faults
            .iter()
            .map(|f| {
                format!(
                    "`{}` ({}, at {} s for {} s, magnitude {} {})",
                    f.name,
                    f.kind.name(),
                    f.at_s,
                    f.duration_s,
                    f.magnitude,
                    f.kind.magnitude_unit()
                )
            })
            .collect();
        writeln!(
            s,
            "- faults injected: **{}**: {}",
            info.faults.len(),
            list.join("; ")
        )?;
    }
    let yes = |b: bool| if b { "yes" } else { "**NO**" };
    writeln!(
        s,
        "- end of the run: motor at standstill {}, load at rest {}{}, drive power off {} (io_summary.json: drive `{}`, torque_off {}; seen in the stop sequence: {}), {:.2} s{}",
        yes(info.stop.standstill),
        yes(info.stop.load_at_rest),
        info.stop
            .last_v2
            .map_or(String::new(), |v| format!(" (last |v2| {:.1} mm/s)", v.abs() * 1e3)),
        yes(info.drive.torque_off == Some(true)),
        info.drive.state.as_deref().unwrap_or("?"),
        info.drive
            .torque_off
            .map_or("?".to_string(), |b| b.to_string()),
        if info.stop.torque_off { "yes" } else { "no" },
        info.stop.took_s,
        if info.stop.quick_stop_requested {
            "; a second interrupt asked for the drive's quick stop"
        } else {
            ""
        }
    )?;
    if !info.resumes.is_empty() {
        let times: Vec<String> = info
            .resumes
            .iter()
            .map(|r| {
                r.time_to_resume_s
                    .map_or("never".into(), |t| format!("{t:.2} s"))
            })
            .collect();
        writeln!(
            s,
            "- safe stops resumed: {} (time to resume: {}; see `resumes.json`)",
            info.resumes.len(),
            times.join(", ")
        )?;
    }
    writeln!(s, "- {}", RecordLosses::read(dir).line())?;
    writeln!(
        s,
        "- shared memory after the run: {}",
        if info.leftover_files.is_empty() {
            "nothing left".to_string()
        } else {
            format!(
                "{} files LEFT: {}",
                info.leftover_files.len(),
                info.leftover_files.join(", ")
            )
        }
    )?;
    writeln!(
        s,
        "- process exits: {}\n",
        info.exits
            .iter()
            .map(|(n, e)| format!("{n} {e}"))
            .collect::<Vec<_>>()
            .join(", ")
    )?;

    writeln!(s, "## Moves\n")?;
    moves_table(&mut s, &moves)?;
    for (i, a) in run.machine.axes.iter().enumerate() {
        if a.plant.is_flexible() {
            let axis_moves = if i == 0 {
                moves.clone()
            } else {
                read_moves(&dir.join(moves_file_name(i, &a.name)))
            };
            drift_section(&mut s, &a.name, &a.controller, &axis_moves)?;
        }
    }
    if run.axis_count() > 1 {
        machine_sections(&mut s, dir, run, rec)?;
    }

    writeln!(s, "\n## Latency against the jitter budget\n")?;
    let margin = |k: &str| {
        budget[k]
            .as_f64()
            .map_or("none (unstable at zero latency)".into(), |m| {
                format!("{:.1} us", m * 1e6)
            })
    };
    writeln!(
        s,
        "Budget = stability margin / safety factor {} (`flexaxis margin` for this configuration): acceleration feedback margin {}, \
         maximum {} us, p{} over {} cycles {} us; industrial margin {}, maximum {} us, percentile {} us; {} deadline misses in a row stop the axis.\n",
        budget["safety_factor"],
        margin("accfb_margin_s"),
        us(&budget["accfb"]["max_ns"]),
        budget["percentile"].as_f64().map_or(99.0, |p| p * 100.0),
        budget["window"],
        us(&budget["accfb"]["percentile_ns"]),
        margin("industrial_margin_s"),
        us(&budget["industrial"]["max_ns"]),
        us(&budget["industrial"]["percentile_ns"]),
        budget["max_consecutive_misses"]
    )?;
    writeln!(s, "The budget checks `loop`: every cycle the largest of the frame's age at use (`sensor_age`), the drive's end-to-end latency of the last command it applied (`e2e`) and the age of the command the drive held less one period (see the README's latency definitions).\n")?;
    writeln!(s, "| process | metric | samples | p50 [us] | p99 [us] | p99.9 [us] | p99.99 [us] | max [us] | budget max [us] | within |")?;
    writeln!(s, "|---|---|---|---|---|---|---|---|---|---|")?;
    let accfb_max = budget["accfb"]["max_ns"].as_u64().unwrap_or(0);
    for (process, summaries) in [("controller", &ctrl_lat), ("io", &io_lat)] {
        for m in summaries.as_array().into_iter().flatten() {
            let name = m["name"].as_str().unwrap_or("?");
            let checked = process == "controller" && name == "loop";
            let max = m["max"].as_u64().unwrap_or(0);
            writeln!(
                s,
                "| {process} | {name} | {} | {} | {} | {} | {} | {} | {} | {} |",
                m["count"],
                us(&m["p50"]),
                us(&m["p99"]),
                us(&m["p999"]),
                us(&m["p9999"]),
                us(&m["max"]),
                if checked {
                    format!("{:.1}", accfb_max as f64 / 1e3)
                } else {
                    "-".into()
                },
                if !checked {
                    "-"
                } else if max <= accfb_max {
                    "yes"
                } else {
                    "NO"
                }
            )?;
        }
    }

    writeln!(s, "\n## Events\n")?;
    if rec.events.total == 0 {
        writeln!(s, "None: no budget breach, degradation, stop or fault.")?;
    } else {
        let machine = run.axis_count() > 1;
        if machine {
            writeln!(s, "| t [s] | cycle | axis | event | value | limit |")?;
            writeln!(s, "|---|---|---|---|---|---|")?;
        } else {
            writeln!(s, "| t [s] | cycle | event | value | limit |")?;
            writeln!(s, "|---|---|---|---|---|")?;
        }
        let shown = &rec.events.first()[..rec.events.first().len().min(EVENTS_SHOWN)];
        for e in shown {
            let axis = if machine {
                format!(" {} |", e.axis)
            } else {
                String::new()
            };
            writeln!(
                s,
                "| {:.4} | {} |{axis} {} | {} | {} |",
                e.t_s,
                e.cycle,
                e.kind.name(),
                e.value,
                e.limit
            )?;
        }
        if rec.events.total > shown.len() as u64 {
            writeln!(
                s,
                "\n{} more events in {} (and {}).",
                rec.events.total - shown.len() as u64,
                events::EVENTS_JSONL,
                events::EVENTS_JSON
            )?;
        }
    }

    writeln!(s, "\n## Preflight\n")?;
    for (name, rt, warnings) in &realtime {
        writeln!(
            s,
            "- **{name}**: {}",
            if *rt { "real-time" } else { "not real-time" }
        )?;
        for w in warnings {
            writeln!(s, "  - WARNING: {w}")?;
        }
    }
    writeln!(s, "\nFull preflights: `*_preflight.json`; process logs: `io.log`, `controller.log`, `trajectory.log`.")?;
    writeln!(s, "\n## Files\n")?;
    writeln!(s, "- `trace.csv`: 1 kHz telemetry (offline simulator's columns, x2/v2 = simulated truth, a1 not measured, then laser, law, state, latencies in ns)")?;
    writeln!(
        s,
        "- `*.hlog`: HdrHistogram interval logs (one interval per second) per process and metric"
    )?;
    writeln!(s, "- `events.jsonl`: every event as it arrived, one JSON object a line (with its `seq`); `events.json`: the same as one array; `recorder_summary.json`: the recorder's counts")?;
    writeln!(s, "- `run.mcap`: the same telemetry, events, drive status, per-second controller latencies and moves for Foxglove, Lichtblick or PlotJuggler (JSON-schema channels; the run description, budget and time mapping as metadata)")?;
    writeln!(s, "- `positions.png`, `latency.png`: figures; `run.toml`: the run description every process loaded (axes, limits, budgets); `config.toml`: the resolved single-axis configuration; `budget.json`, `moves.json`")?;
    if run.axis_count() > 1 {
        writeln!(s, "- every axis but the first: `<name>_positions.png`, `moves_<name>.json`, trace columns `<name>.<column>`; `path.png`: the motors in the plane of the first two moving axes and their distance from the straight line")?;
    }
    std::fs::write(dir.join("report.md"), s)?;

    write_figures(dir, run, rec)?;
    for a in rec.axes.iter().skip(1) {
        write_positions(
            &dir.join(format!("{}_positions.png", a.name)),
            &a.series,
            &a.name,
        )?;
    }
    if rec.path.is_some() {
        write_path(dir, run, rec)?;
    }
    Ok(())
}

/// `path.png`: the motors in the plane of the first two moving axes, with the straight line,
/// and their distance from it over time.
fn write_path(dir: &Path, run: &RunDescription, rec: &Recorded) -> anyhow::Result<()> {
    let path = &run.machine.path;
    let u = path.direction();
    let Some((a, b)) = path.plane() else {
        return Ok(());
    };
    let rows = rec.axes.iter().map(|x| x.series.len()).min().unwrap_or(0);
    let plane: Vec<(f64, f64)> = (0..rows)
        .map(|k| {
            (
                rec.axes[a].series.rows()[k][1],
                rec.axes[b].series.rows()[k][1],
            )
        })
        .collect();
    let mut p = vec![0.0; rec.axes.len()];
    let deviation: Vec<(f64, f64)> = (0..rows)
        .map(|k| {
            for (p, x) in p.iter_mut().zip(&rec.axes) {
                *p = x.series.rows()[k][1];
            }
            (
                rec.axes[0].series.rows()[k][0],
                ipc_types::machine::distance_from_line(&p, &path.start, &u) * 1e3,
            )
        })
        .collect();
    let names: Vec<&str> = run.names().collect();
    plots::write_png(
        &dir.join("path.png"),
        1200,
        480,
        &[
            Panel {
                title: format!("Motors in the {}-{} plane", names[a], names[b]),
                x_label: format!("{} x1 [m]", names[a]),
                y_label: format!("{} x1 [m]", names[b]),
                series: vec![
                    Series::new(
                        "straight path",
                        vec![
                            (path.start[a], path.start[b]),
                            (path.target[a], path.target[b]),
                        ],
                        plots::REFERENCE,
                        3,
                    ),
                    Series::new("motors (encoders)", plane, plots::ACCFB, 1),
                ],
                log_x: false,
                y_range: None,
            },
            Panel {
                title: "Distance of the motors from the straight line".into(),
                x_label: "t [s]".into(),
                y_label: "distance [mm]".into(),
                series: vec![Series::new("motors", deviation, plots::INDUSTRIAL, 1)],
                log_x: false,
                y_range: None,
            },
        ],
    )
}

/// Motor and load position against their references, and the force, of one axis (`name`: in
/// the titles, empty for the single axis).
fn write_positions(
    path: &Path,
    series: &crate::run::recorder::decimate::Decimator<[f64; 6]>,
    name: &str,
) -> anyhow::Result<()> {
    if series.is_empty() {
        return Ok(());
    }
    let col = |i: usize, scale: f64| -> Vec<(f64, f64)> {
        series.rows().iter().map(|r| (r[0], r[i] * scale)).collect()
    };
    let of = if name.is_empty() {
        String::new()
    } else {
        format!(" of axis `{name}`")
    };
    plots::write_png(
        path,
        1200,
        360,
        &[
            Panel {
                title: format!("Motor position{of} (runtime)"),
                x_label: "t [s]".into(),
                y_label: "x1 [m]".into(),
                series: vec![
                    Series::new("x1_ref", col(3, 1.0), plots::REFERENCE, 3),
                    Series::new("x1 (encoder)", col(1, 1.0), plots::ACCFB, 1),
                ],
                log_x: false,
                y_range: None,
            },
            Panel {
                title: format!("Load position{of} (simulated truth)"),
                x_label: "t [s]".into(),
                y_label: "x2 [m]".into(),
                series: vec![
                    Series::new("x2_ref", col(4, 1.0), plots::REFERENCE, 3),
                    Series::new("x2", col(2, 1.0), plots::ACCFB, 1),
                ],
                log_x: false,
                y_range: None,
            },
            Panel {
                title: format!("Motor force{of}"),
                x_label: "t [s]".into(),
                y_label: "u [kN]".into(),
                series: vec![Series::new("u", col(5, 1e-3), plots::INDUSTRIAL, 1)],
                log_x: false,
                y_range: None,
            },
        ],
    )
}

fn write_figures(dir: &Path, run: &RunDescription, rec: &Recorded) -> anyhow::Result<()> {
    write_positions(&dir.join("positions.png"), rec.series(), "")?;
    let curves = crate::latency_plot::run_distributions(dir)?;
    if !curves.is_empty() {
        let budgets = run
            .names()
            .zip(&run.axes)
            .map(|(axis, a)| crate::latency_plot::AxisBudget {
                axis: axis.to_string(),
                limits: a.budget,
            })
            .collect();
        crate::latency_plot::write_png(
            &dir.join("latency.png"),
            (1100, 620),
            &crate::latency_plot::DistributionFigure {
                title: "Latency distributions (*.hlog) against the jitter budget".into(),
                curves,
                budgets,
            },
        )?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn losses_from_the_run_folder() {
        let dir = std::env::temp_dir().join(format!("flexaxis-losses-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let put = |f: &str, v: Value| std::fs::write(dir.join(f), v.to_string()).unwrap();
        let recorder = |lost, event_gaps| {
            let s = RecorderSummary {
                lost,
                event_gaps,
                ..RecorderSummary::default()
            };
            put(SUMMARY_FILE, serde_json::to_value(s).unwrap());
        };
        recorder(0, 0);
        let ctrl = |dropped| ControllerSummary {
            latency_samples_dropped: dropped,
            ..ControllerSummary::default()
        };
        let io = |latency_dropped, events_dropped| IoSummary {
            latency_dropped,
            events_dropped,
            ..IoSummary::default()
        };
        ctrl(0).save(&dir.join(CONTROLLER_SUMMARY_FILE)).unwrap();
        put(
            "controller_latency.json",
            serde_json::json!([{"name": "wake", "dropped": 0}]),
        );
        io(0, 0).save(&dir.join(IO_SUMMARY_FILE)).unwrap();
        put(
            "io_latency.json",
            serde_json::json!([{"name": "wake", "dropped": 0}]),
        );
        let clean = RecordLosses::read(&dir);
        assert!(clean.is_complete() && clean.unknown.is_empty(), "{clean:?}");
        assert!(clean
            .line()
            .starts_with("record: complete (0 event sequence gaps"));
        assert!(!clean.line().contains("**"));

        recorder(4, 3);
        // Both count the controller's one queue: the later, larger reading wins, not the sum.
        ctrl(5).save(&dir.join(CONTROLLER_SUMMARY_FILE)).unwrap();
        put(
            "controller_latency.json",
            serde_json::json!([{"name": "wake", "dropped": 7}, {"name": "e2e", "dropped": 7}]),
        );
        io(2, 1).save(&dir.join(IO_SUMMARY_FILE)).unwrap();
        std::fs::remove_file(dir.join("io_latency.json")).unwrap();
        let l = RecordLosses::read(&dir);
        assert_eq!(
            (
                l.event_gaps,
                l.telemetry_lost,
                l.latency_samples_dropped(),
                l.events_lost()
            ),
            (3, 4, 9, 4)
        );
        assert!(!l.is_complete());
        let line = l.line();
        assert!(line.contains("**INCOMPLETE**"), "{line}");
        assert!(line.contains("**3 event sequence gaps**"), "{line}");
        assert!(
            line.contains("**9 latency samples dropped** (controller 7, io 2)"),
            "{line}"
        );
        assert!(
            line.contains("unknown: io_latency.json (dropped)"),
            "{line}"
        );
        // A summary that cannot be read leaves its counts unknown, named with the reason.
        std::fs::write(dir.join(IO_SUMMARY_FILE), "{\"latency_dropped\": 2}").unwrap();
        let l = RecordLosses::read(&dir);
        assert!(
            l.unknown
                .iter()
                .any(|u| u.starts_with("io_summary.json (") && u.contains("missing field")),
            "{:?}",
            l.unknown
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
