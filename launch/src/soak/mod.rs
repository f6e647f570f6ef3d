//! `flexaxis soak`: the runtime's work cycle for a long time, optionally under a background load,
//! in alternating turns with `cyclictest` on the same CPU, priority and period, so both see the
//! same machine; then a verdict against the jitter budget.
//!
//! Order of a soak: check the configuration; find cyclictest (or say why not); start the load
//! (once, for the whole soak); run the turns, round r being runtime then cyclictest when r is
//! even and the other way round when odd, each turn D / turns long; stop the load; read every
//! runtime turn's interval logs and events, every cyclictest histogram; write `soak.md`,
//! `soak.json` and the figures. A soak is a violation (exit 3) when any runtime turn exceeded
//! the budget maximum, degraded, stopped, faulted, lost part of its record or did not
//! complete. It runs the runtime only through [`crate::run::run`]; it adds no measurement of
//! its own beside cyclictest's.

pub mod cyclictest;
pub mod hlog;
pub mod load;
pub mod report;

use crate::cli::SoakArgs;
use anyhow::Context;
use hdrhistogram::Histogram;
use ipc_types::messages::EventKind;
use ipc_types::{Config, LawKind};
use load::{BackgroundLoad, LoadKind};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

/// Shortest turn: the runtime needs about a second to start and a work cycle to mean anything.
pub const MIN_TURN: Duration = Duration::from_secs(2);
/// Turns of each kind when cyclictest is present and `--turns` is not given.
pub const DEFAULT_TURNS: u32 = 3;
/// Event kinds that mean the budget was broken (what the controller does about a breach).
/// A `controlled_stop` counts only when something made it (its value is the cause's code).
pub const BUDGET_EVENTS: [&str; 3] = ["degraded", "controlled_stop", "fault"];
/// The name under which a `controlled_stop` that was requested (the end of every turn) is
/// counted, apart from the budget events.
pub const REQUESTED_STOP: &str = "controlled_stop_requested";
/// Exit code of a soak that broke the budget.
pub const EXIT_VIOLATION: u8 = 3;
/// Exit code of a soak stopped by Ctrl-C before its end (the conventional 128 + SIGINT).
pub const EXIT_INTERRUPTED: u8 = 130;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SoakError {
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
pub fn split_duration(total: Duration, turns: u32) -> Result<Duration, SoakError> {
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
pub enum TurnKind {
    Runtime,
    Cyclictest,
}

/// One slot of the schedule: round, kind, and the turn's index among its kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Slot {
    pub round: u32,
    pub kind: TurnKind,
    pub index: u32,
}

/// `turns` rounds; each round has a runtime turn and, with cyclictest, a cyclictest turn, the
/// runtime first in even rounds and second in odd ones, so neither always follows the other
/// (a slow drift of the host then weighs on both alike).
pub fn schedule(turns: u32, with_cyclictest: bool) -> Vec<Slot> {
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

/// Percentiles of one distribution, ns.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Default)]
pub struct Stats {
    pub count: u64,
    pub p50: u64,
    pub p90: u64,
    pub p99: u64,
    pub p999: u64,
    pub p9999: u64,
    pub max: u64,
}

impl Stats {
    pub fn of(h: &Histogram<u64>) -> Self {
        if h.is_empty() {
            return Self::default();
        }
        Self {
            count: h.len(),
            p50: h.value_at_quantile(0.5),
            p90: h.value_at_quantile(0.9),
            p99: h.value_at_quantile(0.99),
            p999: h.value_at_quantile(0.999),
            p9999: h.value_at_quantile(0.9999),
            max: h.max(),
        }
    }
}

/// What one runtime turn left, summarised.
#[derive(Debug, Clone, Serialize)]
pub struct RuntimeTurn {
    pub index: u32,
    pub round: u32,
    pub dir: String,
    pub outcome: String,
    pub completed: bool,
    /// Start of the turn from the start of the soak, s.
    pub started_s: f64,
    /// Wall time of the whole turn (start-up and shut-down included), s.
    pub wall_s: f64,
    pub wake: Stats,
    pub e2e: Stats,
    pub sensor_age: Stats,
    /// The loop latency the jitter budget checked (`controller_loop.hlog`).
    pub loop_latency: Stats,
    /// Safe stops the turn was reset and resumed from (`resumes.json`).
    pub safe_stops: u64,
    /// Time from each stop to the work cycles accepted again, s.
    pub time_to_resume_s: Vec<f64>,
    /// Events by kind (events.jsonl).
    pub events: BTreeMap<String, u64>,
    /// Events of [`BUDGET_EVENTS`] kinds.
    pub budget_events: u64,
    /// Controller events the recorder never received (sequence gaps).
    pub event_gaps: u64,
    /// Drive events the I/O process could not hand over (io.log).
    pub io_events_dropped: u64,
    /// Telemetry records the recorder never received (sequence gaps).
    pub telemetry_lost: u64,
    /// Latency samples the controller's and the I/O's loops could not hand over.
    pub latency_samples_dropped: u64,
    /// Problems reading the turn's files (missing log, cut-off interval).
    pub notes: Vec<String>,
}

/// One cyclictest turn.
#[derive(Debug, Clone, Serialize)]
pub struct CyclictestTurn {
    pub index: u32,
    pub round: u32,
    pub started_s: f64,
    pub wall_s: f64,
    pub histfile: String,
    pub wake: Stats,
    /// Samples beyond cyclictest's histogram (their values are lower bounds, see `to_hdr`).
    pub overflows: u64,
    /// cyclictest's own maximum, us.
    pub max_us: u64,
}

/// Runtime turn with its interval logs, for the merge and the figures.
pub struct RuntimeData {
    pub turn: RuntimeTurn,
    pub wake: hlog::IntervalLog,
    pub e2e: hlog::IntervalLog,
}

/// The verdict of a soak.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Verdict {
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
pub struct BudgetLimit {
    pub law: &'static str,
    pub max_ns: u64,
    pub percentile_ns: u64,
}

/// The verdict and its reasons from the turns: any runtime turn that did not complete, any
/// e2e or sensor age above the budget maximum, any budget event, any event, telemetry record
/// or latency sample lost (the record is incomplete), a load that ended early.
/// The runtime's wake-up samples must be within this fraction of cyclictest's, so both are
/// compared on equal time.
pub const EQUAL_TIME_TOLERANCE: f64 = 0.1;

/// Wake-up samples of both kinds over the soak, each turn taken over its first turn length.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EqualTime {
    pub runtime: u64,
    pub cyclictest: u64,
}

pub fn judge(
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
                .filter_map(|e| t.events.get(*e).map(|n| format!("{e} x{n}")))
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

/// cyclictest as the soak sees it: usable, or why not.
#[derive(Debug, Clone)]
pub enum CyclictestStatus {
    Available(cyclictest::Cyclictest),
    Unavailable(String),
}

/// What to soak.
#[derive(Debug, Clone)]
pub struct SoakRequest {
    pub config: Config,
    /// Total runtime time (the sum of the runtime turns).
    pub duration: Duration,
    /// Runtime turns (and as many cyclictest turns); None: [`DEFAULT_TURNS`] with cyclictest,
    /// one without.
    pub turns: Option<u32>,
    pub load: Option<LoadKind>,
    pub out: PathBuf,
    /// The cyclictest program (a name looked up on PATH, or a path).
    pub cyclictest: PathBuf,
    pub status_line: bool,
    /// The `flexaxis` executable (each runtime process is started from it).
    pub exe: PathBuf,
    /// The timing profile `config` was chosen with (`--timing`); None: strict.
    pub timing: Option<crate::faults::host::TimingProfile>,
}

/// How a soak ended, with where its report is.
#[derive(Debug, Clone)]
pub struct SoakOutcome {
    pub verdict: Verdict,
    pub reasons: Vec<String>,
    pub dir: PathBuf,
}

/// A new folder under `runs/` named by the time.
pub fn default_out_dir() -> PathBuf {
    crate::interrupt::new_run_dir("soak")
}

/// The `flexaxis soak` command.
pub fn command(args: SoakArgs) -> anyhow::Result<ExitCode> {
    let cfg = match (&args.launch, &args.overrides.config) {
        (Some(_), Some(_)) => {
            anyhow::bail!("give the launch file either as LAUNCH.toml or as --config, not both")
        }
        (Some(p), None) | (None, Some(p)) => crate::run::load_launch(Some(p))?,
        (None, None) => crate::run::load_launch(None)?,
    };
    let config = args.overrides.apply(cfg)?;
    let (config, timing) = if args.timing == crate::faults::host::TimingMode::Strict {
        (config, None)
    } else {
        let (profile, widened) = crate::faults::host::choose(args.timing, &config);
        eprintln!("flexaxis soak: {}", profile.describe());
        (widened, Some(profile))
    };
    let outcome = run(SoakRequest {
        config,
        timing,
        duration: args.duration,
        turns: args.turns,
        load: args.load,
        out: args.out.clone().unwrap_or_else(default_out_dir),
        cyclictest: args.cyclictest.clone(),
        // SAFETY: isatty has no preconditions.
        status_line: !args.quiet && unsafe { libc::isatty(2) } == 1,
        exe: std::env::current_exe().context("locating the flexaxis executable")?,
    })?;
    println!(
        "flexaxis soak: {} — {}",
        match outcome.verdict {
            Verdict::Pass => "PASS: the budget held in every runtime turn".to_string(),
            Verdict::Violation => format!("VIOLATION: {}", outcome.reasons.join("; ")),
            Verdict::Interrupted => "INTERRUPTED before the end".to_string(),
        },
        outcome.dir.join("soak.md").display()
    );
    Ok(ExitCode::from(outcome.verdict.exit_code()))
}

/// Runs the soak and writes its report.
pub fn run(req: SoakRequest) -> anyhow::Result<SoakOutcome> {
    req.config.validate().context("configuration refused")?;
    let mut ct = match cyclictest::detect(&req.cyclictest) {
        Ok(c) => CyclictestStatus::Available(c),
        Err(why) => CyclictestStatus::Unavailable(why),
    };
    let with_ct = matches!(ct, CyclictestStatus::Available(_));
    let turns = req.turns.unwrap_or(if with_ct { DEFAULT_TURNS } else { 1 });
    let turn = split_duration(req.duration, turns)?;
    // A soak folder belongs to one soak, as a run folder to one run.
    let dir = crate::run::claim_run_dir(&req.out)?;
    if let CyclictestStatus::Unavailable(why) = &ct {
        eprintln!("flexaxis soak: no cyclictest comparison: {why}");
    }
    let rate_hz = req.config.controller.rate_hz;
    let spec = cyclictest::TurnSpec {
        cpu: req.config.runtime.controller.cpu,
        priority: req.config.runtime.controller.priority,
        period_us: (1e6 / rate_hz).round() as u32,
        duration: turn,
    };

    crate::interrupt::clear();
    crate::interrupt::install();
    let mut background = match req.load {
        Some(kind) => {
            let b = BackgroundLoad::start(kind, &dir.join("stress-ng.log"), &std::env::temp_dir())?;
            eprintln!("flexaxis soak: background load: {}", b.command);
            Some(b)
        }
        None => None,
    };

    let soak_start = Instant::now();
    let slots = schedule(turns, with_ct);
    let mut runtime: Vec<RuntimeData> = Vec::new();
    let mut cyclic: Vec<(CyclictestTurn, Histogram<u64>)> = Vec::new();
    let mut interrupted = false;
    let mut load_problem = None;
    for (n, slot) in slots.iter().enumerate() {
        if crate::interrupt::requested() {
            interrupted = true;
            break;
        }
        if let Some(status) = background.as_mut().and_then(BackgroundLoad::poll) {
            load_problem = Some(format!(
                "the background load (stress-ng) ended early ({status}) before turn {}; see stress-ng.log",
                n + 1
            ));
        }
        if slot.kind == TurnKind::Cyclictest && !matches!(ct, CyclictestStatus::Available(_)) {
            continue;
        }
        let started = soak_start.elapsed();
        eprintln!(
            "flexaxis soak: turn {}/{} (round {}, {} {}), {} s ...",
            n + 1,
            slots.len(),
            slot.round,
            match slot.kind {
                TurnKind::Runtime => "runtime",
                TurnKind::Cyclictest => "cyclictest",
            },
            slot.index + 1,
            turn.as_secs()
        );
        match slot.kind {
            TurnKind::Runtime => {
                let out = dir.join(format!("runtime-turn-{}", slot.index + 1));
                let result = crate::run::run(crate::run::RunRequest {
                    config: req.config,
                    cycles: None,
                    duration: Some(turn),
                    out: out.clone(),
                    status_line: req.status_line,
                    exe: req.exe.clone(),
                    timing: req.timing.clone(),
                    // A safe stop is reset and resumed within the turn, so the turn measures
                    // the whole of its time.
                    resume_after_stop: true,
                });
                crate::interrupt::install();
                // A first turn that cannot start is a set-up problem: stop there. A later one
                // (a process not ready in time on a loaded host) is a failed turn of the soak,
                // which goes on, so a long soak keeps what it measured.
                let outcome = match result {
                    Ok(o) => o,
                    Err(e) if runtime.is_empty() => {
                        return Err(e.context(format!("runtime turn {}", slot.index + 1)))
                    }
                    Err(e) => {
                        crate::run::Outcome::ProcessDied(format!("the turn could not start: {e:#}"))
                    }
                };
                if outcome == crate::run::Outcome::Interrupted {
                    crate::interrupt::set();
                }
                let data = read_runtime_turn(
                    slot,
                    &out,
                    &outcome,
                    started.as_secs_f64(),
                    (soak_start.elapsed() - started).as_secs_f64(),
                );
                eprintln!(
                    "flexaxis soak: runtime turn {}: {}; wake p50 {:.1} us p99 {:.1} us max {:.1} us, e2e max {:.1} us, {} budget events",
                    slot.index + 1,
                    data.turn.outcome,
                    data.turn.wake.p50 as f64 / 1e3,
                    data.turn.wake.p99 as f64 / 1e3,
                    data.turn.wake.max as f64 / 1e3,
                    data.turn.e2e.max as f64 / 1e3,
                    data.turn.budget_events
                );
                runtime.push(data);
            }
            TurnKind::Cyclictest => {
                let CyclictestStatus::Available(program) = &ct else {
                    continue;
                };
                let histfile = dir.join(format!("cyclictest-turn-{}.hist", slot.index + 1));
                let log = dir.join(format!("cyclictest-turn-{}.log", slot.index + 1));
                match run_cyclictest(program, &spec, &histfile, &log) {
                    Ok(h) => {
                        let hdr = h.to_hdr();
                        let t = CyclictestTurn {
                            index: slot.index,
                            round: slot.round,
                            started_s: started.as_secs_f64(),
                            wall_s: (soak_start.elapsed() - started).as_secs_f64(),
                            histfile: file_name(&histfile),
                            wake: Stats::of(&hdr),
                            overflows: h.overflows,
                            max_us: h.max_us,
                        };
                        eprintln!(
                            "flexaxis soak: cyclictest turn {}: p50 {:.1} us p99 {:.1} us max {} us",
                            slot.index + 1,
                            t.wake.p50 as f64 / 1e3,
                            t.wake.p99 as f64 / 1e3,
                            h.max_us
                        );
                        cyclic.push((t, hdr));
                    }
                    Err(why) if crate::interrupt::requested() => {
                        eprintln!("flexaxis soak: cyclictest turn interrupted: {why}");
                    }
                    Err(why) => {
                        let why = format!(
                            "cyclictest turn {} failed, no further cyclictest turns: {why}",
                            slot.index + 1
                        );
                        eprintln!("flexaxis soak: {why}");
                        ct = CyclictestStatus::Unavailable(why);
                    }
                }
            }
        }
    }
    interrupted |= crate::interrupt::requested();
    let load_command = background.as_ref().map(|b| b.command.clone());
    if let Some(mut b) = background.take() {
        if let Some(status) = b.poll() {
            load_problem.get_or_insert(format!(
                "the background load (stress-ng) ended before the soak did ({status}); see stress-ng.log"
            ));
        }
        b.stop();
    }

    let budget = read_budget(&dir, &runtime, req.config.controller.law)?;
    let wake_samples = (!cyclic.is_empty()).then(|| EqualTime {
        runtime: runtime
            .iter()
            .map(|d| d.wake.merged_within(turn.as_secs_f64()).len())
            .sum(),
        cyclictest: cyclic.iter().map(|c| c.0.wake.count).sum(),
    });
    let (verdict, reasons) = judge(
        &runtime.iter().map(|d| d.turn.clone()).collect::<Vec<_>>(),
        &budget,
        interrupted,
        load_problem.as_deref(),
        wake_samples,
    );
    let info = report::SoakInfo {
        verdict,
        reasons: reasons.clone(),
        requested_s: req.duration.as_secs_f64(),
        turns,
        turn_s: turn.as_secs_f64(),
        wall_s: soak_start.elapsed().as_secs_f64(),
        load: req.load,
        load_command,
        law: req.config.controller.law.name(),
        rate_hz,
        spec,
        cyclictest: ct,
        budget,
    };
    report::write(&dir, &info, &runtime, &cyclic).context("writing the soak report")?;
    Ok(SoakOutcome {
        verdict,
        reasons,
        dir,
    })
}

fn file_name(p: &Path) -> String {
    p.file_name()
        .map_or_else(|| p.display().to_string(), |f| f.to_string_lossy().into())
}

/// Reads a finished runtime turn's interval logs, events and counts of what it lost.
fn read_runtime_turn(
    slot: &Slot,
    dir: &Path,
    outcome: &crate::run::Outcome,
    started_s: f64,
    wall_s: f64,
) -> RuntimeData {
    let mut notes = Vec::new();
    let mut log = |metric: &str| {
        let path = dir.join(format!("controller_{metric}.hlog"));
        match hlog::read(&path) {
            Ok(l) => {
                if l.unreadable > 0 {
                    notes.push(format!(
                        "{}: the last interval was cut off and is left out",
                        file_name(&path)
                    ));
                }
                l
            }
            Err(e) => {
                notes.push(e.to_string());
                hlog::IntervalLog {
                    intervals: Vec::new(),
                    unreadable: 0,
                }
            }
        }
    };
    let wake = log("wake");
    let e2e = log("e2e");
    let sensor_age = log("sensor_age");
    let loop_latency = log("loop");
    let resumes: Vec<crate::run::Resume> =
        std::fs::read_to_string(dir.join(crate::run::RESUMES_FILE))
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok())
            .unwrap_or_default();
    let mut events = BTreeMap::new();
    let jsonl = dir.join(crate::run::recorder::events::EVENTS_JSONL);
    match crate::run::recorder::events::EventLines::open(&jsonl) {
        Ok(mut lines) => {
            for e in lines.by_ref() {
                let mut kind = e.kind;
                // The stop the launcher asks for at the end of every turn is not a breach.
                if kind == EventKind::ControlledStop.name()
                    && e.value == EventKind::ControlledStop.code() as f64
                {
                    kind = REQUESTED_STOP.to_string();
                }
                *events.entry(kind).or_insert(0u64) += 1;
            }
            if lines.unreadable > 0 {
                notes.push(format!(
                    "{}: {} unreadable lines left out",
                    file_name(&jsonl),
                    lines.unreadable
                ));
            }
            if let Some(e) = lines.error {
                notes.push(format!("{}: read error: {e}", file_name(&jsonl)));
            }
        }
        Err(e) => notes.push(format!("{} missing or unreadable: {e}", file_name(&jsonl))),
    }
    let losses = crate::run::report::RecordLosses::read(dir);
    if !losses.unknown.is_empty() {
        notes.push(format!(
            "lost records not counted (unknown): {}",
            losses.unknown.join(", ")
        ));
    }
    let budget_events = BUDGET_EVENTS
        .iter()
        .map(|k| events.get(*k).copied().unwrap_or(0))
        .sum();
    let turn = RuntimeTurn {
        index: slot.index,
        round: slot.round,
        dir: file_name(dir),
        outcome: outcome.describe(),
        completed: *outcome == crate::run::Outcome::Completed,
        started_s,
        wall_s,
        wake: Stats::of(&wake.merged()),
        e2e: Stats::of(&e2e.merged()),
        sensor_age: Stats::of(&sensor_age.merged()),
        loop_latency: Stats::of(&loop_latency.merged()),
        safe_stops: resumes.len() as u64,
        time_to_resume_s: resumes.iter().filter_map(|r| r.time_to_resume_s).collect(),
        events,
        budget_events,
        event_gaps: losses.event_gaps,
        io_events_dropped: losses.io_events_dropped,
        telemetry_lost: losses.telemetry_lost,
        latency_samples_dropped: losses.latency_samples_dropped(),
        notes,
    };
    RuntimeData { turn, wake, e2e }
}

/// The budget of the configured law, from the first runtime turn's `budget.json`.
fn read_budget(dir: &Path, runtime: &[RuntimeData], law: LawKind) -> anyhow::Result<BudgetLimit> {
    let first = runtime
        .first()
        .map(|d| dir.join(&d.turn.dir).join("budget.json"))
        .context("no runtime turn ran, so there is no budget to judge against")?;
    let text =
        std::fs::read_to_string(&first).with_context(|| format!("reading {}", first.display()))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", first.display()))?;
    let get = |key: &str| {
        v[law.name()][key]
            .as_u64()
            .with_context(|| format!("{}: no {}.{key}", first.display(), law.name()))
    };
    Ok(BudgetLimit {
        law: law.name(),
        max_ns: get("max_ns")?,
        percentile_ns: get("percentile_ns")?,
    })
}

/// Runs one cyclictest turn and parses its histogram. Bounded: a cyclictest still running 30 s
/// after its duration is killed. Ctrl-C is passed on as SIGINT, on which cyclictest writes its
/// histogram and exits.
fn run_cyclictest(
    program: &cyclictest::Cyclictest,
    spec: &cyclictest::TurnSpec,
    histfile: &Path,
    log: &Path,
) -> Result<cyclictest::CyclictestHistogram, String> {
    use std::os::unix::process::CommandExt;
    let out = std::fs::File::create(log).map_err(|e| format!("creating {}: {e}", log.display()))?;
    let err = out.try_clone().map_err(|e| e.to_string())?;
    let args = cyclictest::args(spec, histfile);
    let mut cmd = std::process::Command::new(&program.program);
    cmd.args(&args)
        .stdin(std::process::Stdio::null())
        .stdout(out)
        .stderr(err);
    // SAFETY: prctl is async-signal-safe; the closure touches no memory of the parent.
    unsafe {
        cmd.pre_exec(|| {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL as libc::c_ulong);
            Ok(())
        });
    }
    let mut child = cmd
        .spawn()
        .map_err(|e| format!("starting {}: {e}", program.program.display()))?;
    let deadline = Instant::now() + spec.duration + Duration::from_secs(30);
    let mut signalled = false;
    let status = loop {
        match child.try_wait() {
            Ok(Some(s)) => break s,
            Ok(None) => {}
            Err(e) => return Err(format!("waiting for cyclictest: {e}")),
        }
        if crate::interrupt::requested() && !signalled {
            // SAFETY: our own child, not yet reaped.
            unsafe {
                libc::kill(child.id() as libc::pid_t, libc::SIGINT);
            }
            signalled = true;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            return Err(format!(
                "cyclictest did not finish within {} s of its {} s; killed",
                30,
                spec.duration.as_secs()
            ));
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let tail = || {
        std::fs::read_to_string(log)
            .unwrap_or_default()
            .lines()
            .rev()
            .take(3)
            .collect::<Vec<_>>()
            .join(" | ")
    };
    if !status.success() {
        return Err(format!(
            "`{} {}` exited with {status}: {}",
            program.program.display(),
            args.join(" "),
            tail()
        ));
    }
    let text = std::fs::read_to_string(histfile)
        .map_err(|e| format!("reading {}: {e}", histfile.display()))?;
    cyclictest::parse_histogram(&text).map_err(|e| e.to_string())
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
