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
//!
//! The command entry and the sequence of a soak are here; the parts are elsewhere:
//! [`schedule`](mod@schedule) (turn lengths and order), [`load`] (the background load),
//! [`cyclictest`] (finding and running it), [`turns`] (what each turn left, read from its
//! files), [`verdict`] (the judgement and the exit codes), [`hlog`] (the interval logs) and
//! [`report`] (`soak.md`, `soak.json`, the figures).

mod cyclictest;
pub mod hlog;
pub mod load;
mod report;
mod schedule;
mod turns;
mod verdict;

use crate::cli::SoakArgs;
use anyhow::Context;
use cyclictest::CyclictestStatus;
use hdrhistogram::Histogram;
use ipc_types::Config;
use load::{BackgroundLoad, LoadKind};
use schedule::{schedule, split_duration, TurnKind, DEFAULT_TURNS};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};
use turns::{file_name, read_budget, read_runtime_turn, CyclictestTurn, RuntimeData, Stats};
use verdict::{judge, EqualTime, Verdict};

/// What to soak.
#[derive(Debug, Clone)]
struct SoakRequest {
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
struct SoakOutcome {
    pub verdict: Verdict,
    pub reasons: Vec<String>,
    pub dir: PathBuf,
}

/// A new folder under `runs/` named by the time.
fn default_out_dir() -> PathBuf {
    crate::interrupt::new_run_dir("soak")
}

/// The `flexaxis soak` command.
pub fn command(args: SoakArgs) -> anyhow::Result<ExitCode> {
    let cfg = match (&args.launch, &args.overrides.config) {
        (Some(_), Some(_)) => {
            anyhow::bail!("give the launch file either as LAUNCH.toml or as --config, not both")
        }
        (Some(p), None) | (None, Some(p)) => crate::run::load_single_axis_launch(Some(p))?,
        (None, None) => crate::run::load_single_axis_launch(None)?,
    };
    let config = args.overrides.apply(cfg)?;
    let (config, timing) = if args.timing == crate::faults::host::TimingMode::Strict {
        (config, None)
    } else {
        let (profile, widened) = crate::faults::host::choose(args.timing, &config);
        tracing::info!(profile = %profile.describe(), "timing profile");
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
fn run(req: SoakRequest) -> anyhow::Result<SoakOutcome> {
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
        tracing::warn!(why = %why, "no cyclictest comparison");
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
            tracing::info!(command = %b.command, "background load");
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
        tracing::info!(
            number = n + 1,
            of = slots.len(),
            round = slot.round,
            kind = match slot.kind {
                TurnKind::Runtime => "runtime",
                TurnKind::Cyclictest => "cyclictest",
            },
            index = slot.index + 1,
            duration_s = turn.as_secs(),
            "soak turn"
        );
        match slot.kind {
            TurnKind::Runtime => {
                let out = dir.join(format!("runtime-turn-{}", slot.index + 1));
                let result = crate::run::run(crate::run::RunRequest {
                    config: req.config.into(),
                    cycles: None,
                    duration: Some(turn),
                    out: out.clone(),
                    status_line: req.status_line,
                    exe: req.exe.clone(),
                    timing: req.timing.clone(),
                    // A safe stop is reset and resumed within the turn, so the turn measures
                    // the whole of its time.
                    resume_after_stop: true,
                    io: crate::run::IoChoice::default(),
                    zenoh: None,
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
                tracing::info!(
                    index = slot.index + 1,
                    outcome = %data.turn.outcome,
                    wake_p50_ns = data.turn.wake.p50,
                    wake_p99_ns = data.turn.wake.p99,
                    wake_max_ns = data.turn.wake.max,
                    e2e_max_ns = data.turn.e2e.max,
                    budget_events = data.turn.budget_events,
                    "runtime turn done"
                );
                runtime.push(data);
            }
            TurnKind::Cyclictest => {
                let CyclictestStatus::Available(program) = &ct else {
                    continue;
                };
                let histfile = dir.join(format!("cyclictest-turn-{}.hist", slot.index + 1));
                let log = dir.join(format!("cyclictest-turn-{}.log", slot.index + 1));
                match cyclictest::run_turn(program, &spec, &histfile, &log) {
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
                        tracing::info!(
                            index = slot.index + 1,
                            wake_p50_ns = t.wake.p50,
                            wake_p99_ns = t.wake.p99,
                            max_us = h.max_us,
                            "cyclictest turn done"
                        );
                        cyclic.push((t, hdr));
                    }
                    Err(why) if crate::interrupt::requested() => {
                        tracing::warn!(why = %why, "cyclictest turn interrupted");
                    }
                    Err(why) => {
                        let why = format!(
                            "cyclictest turn {} failed, no further cyclictest turns: {why}",
                            slot.index + 1
                        );
                        tracing::warn!("{why}");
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
