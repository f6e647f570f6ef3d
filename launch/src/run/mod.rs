//! `flexaxis run`: the real-time runtime on its (simulated) hardware, from one command.
//!
//! Order of a run: check the configuration; derive the jitter budget from the stability margin;
//! create a fresh iceoryx2 namespace; start the recorder, then the I/O, controller and
//! trajectory processes, each waited for until ready; run the work cycles; supervise (exit
//! status and node liveness: a dead process stops the axis first, then ends the run with its
//! reason); stop motion first, then the processes in reverse order; remove the run's shared
//! memory; write the run folder (report, trace, latency logs, plots).

pub mod children;
pub mod recorder;
pub mod report;
pub mod stale;

use anyhow::Context;
use children::{ChildProcess, Role};
use flexaxis_rt::monotonic_ns;
use flexaxis_rt::process::ProcessArgs;
use ipc_types::messages::{
    AxisState, Limits, SeqGate, SupervisorCommand, SupervisorCommandKind, SupervisorReply,
};
use ipc_types::services::{self, Pub, Sub};
use ipc_types::Config;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

/// The launch file used when none is given: NOTES.md's defaults, realistic sensors.
pub const DEFAULT_LAUNCH: &str = include_str!("../../launch.toml");

/// How a run ended; the exit code tells scripts which.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Outcome {
    /// All requested cycles done (or the requested duration elapsed).
    Completed,
    /// Ctrl-C: motion stopped, processes stopped.
    Interrupted,
    /// A process died or became unresponsive; the axis was stopped.
    ProcessDied(String),
    /// The axis ended in a fault.
    AxisFault(String),
}

impl Outcome {
    pub fn exit_code(&self) -> ExitCode {
        match self {
            Outcome::Completed | Outcome::Interrupted => ExitCode::SUCCESS,
            Outcome::ProcessDied(_) => ExitCode::from(4),
            Outcome::AxisFault(_) => ExitCode::from(5),
        }
    }

    pub fn describe(&self) -> String {
        match self {
            Outcome::Completed => "completed".into(),
            Outcome::Interrupted => "interrupted by the user (Ctrl-C)".into(),
            Outcome::ProcessDied(s) => format!("a process died: {s}"),
            Outcome::AxisFault(s) => format!("axis fault: {s}"),
        }
    }
}

/// What to run.
#[derive(Debug, Clone)]
pub struct RunRequest {
    pub config: Config,
    /// Work cycles; None with `duration` None: the configuration's `runtime.cycles`.
    pub cycles: Option<u32>,
    pub duration: Option<Duration>,
    pub out: PathBuf,
    /// Print the live status line.
    pub status_line: bool,
    /// The program started as each process (`EXE proc NAME ...`): the running `flexaxis`.
    pub exe: PathBuf,
}

/// A new folder under `runs/` named by the time.
pub fn default_out_dir() -> PathBuf {
    crate::interrupt::new_run_dir("run")
}

struct Supervisor {
    command: Pub<SupervisorCommand>,
    reply: Sub<SupervisorReply>,
    gate: SeqGate,
    seq: u64,
    limits: Limits,
}

impl Supervisor {
    fn send(&mut self, kind: SupervisorCommandKind) -> anyhow::Result<u64> {
        self.seq += 1;
        let id = self.seq;
        let cmd = SupervisorCommand::new(self.seq, monotonic_ns(), id, kind);
        self.command.loan_uninit()?.write_payload(cmd).send()?;
        Ok(id)
    }

    fn replies(&mut self) -> anyhow::Result<Vec<SupervisorReply>> {
        let mut out = Vec::new();
        while let Some(s) = self.reply.receive()? {
            let r = *s.payload();
            if self.gate.check(&r, &self.limits).is_ok() {
                out.push(r);
            }
        }
        Ok(out)
    }
}

/// Runs the runtime and writes the run folder; returns how it ended.
pub fn run(req: RunRequest) -> anyhow::Result<Outcome> {
    run_with_faults(req, None)
}

/// [`run`] with a fault-injection scenario (`flexaxis run --faults`): its configuration faults
/// are applied before the configuration check, the scenario goes to `RUN_DIR/faults.toml` for
/// the processes, and the launcher's faults are fired during the run (see `crate::faults`).
pub fn run_with_faults(
    req: RunRequest,
    faults: Option<ipc_types::faults::Scenario>,
) -> anyhow::Result<Outcome> {
    let stale = stale::remove_stale_namespaces();
    if !stale.removed.is_empty() {
        eprintln!(
            "flexaxis run: removed {} stale namespace(s) of killed launchers",
            stale.removed.len()
        );
    }
    let mut cfg = req.config;
    if let Some(s) = &faults {
        crate::faults::inject::apply_to_config(s, &mut cfg);
    }
    cfg.validate().context("configuration refused")?;
    let out = req.out.clone();
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let out = out.canonicalize()?;
    crate::interrupt::install();

    eprintln!("flexaxis run: deriving the jitter budget from the stability margin ...");
    let budget = flexaxis_controller::budget::resolve(&cfg, 10);
    let mut resolved = cfg;
    resolved.budget.accfb_max_us = Some(budget.accfb.max_ns as f64 * 1e-3);
    resolved.budget.industrial_max_us = Some(budget.industrial.max_ns as f64 * 1e-3);
    if let Some(s) = &faults {
        std::fs::write(out.join(ipc_types::faults::FAULTS_FILE), s.to_toml_string())?;
    }
    let config_path = out.join("config.toml");
    std::fs::write(&config_path, resolved.to_toml_string())?;
    std::fs::write(
        out.join("budget.json"),
        serde_json::to_string_pretty(&budget)? + "\n",
    )?;

    let namespace = services::new_namespace("run");
    let root = services::default_run_root(&namespace);
    let guard = services::NamespaceGuard::with_root(namespace.clone(), root.clone())?;
    let icfg = guard.config().clone();
    let limits = Limits::from_plant(&cfg.plant.params());
    let epoch_ns = monotonic_ns();

    let node = services::create_node(&icfg, "launcher")?;
    let mut supervisor = Supervisor {
        command: services::publisher(&services::supervisor_command_service(&node)?)?,
        reply: services::subscriber(&services::supervisor_reply_service(&node)?)?,
        gate: SeqGate::new(),
        seq: 0,
        limits,
    };
    let recorder =
        recorder::Recorder::start(icfg.clone(), out.join("trace.csv"), epoch_ns, limits)?;

    let args = ProcessArgs {
        config: config_path,
        namespace: namespace.clone(),
        root: root.clone(),
        run_dir: out.clone(),
        epoch_ns,
        parent_pid: Some(std::process::id() as i32),
    };
    let started = Instant::now();
    let mut procs: Vec<ChildProcess> = Vec::new();
    for role in Role::START_ORDER {
        eprintln!("flexaxis run: starting {} ...", role.name());
        match children::spawn(&req.exe, role, &args, &out, Duration::from_secs(30)) {
            Ok(p) => procs.push(p),
            Err(e) => {
                stop_all(&mut procs);
                drop(recorder);
                drop(node);
                drop(guard);
                return Err(e);
            }
        }
    }
    let startup = started.elapsed();
    let mut injector = faults
        .as_ref()
        .map(|s| crate::faults::inject::Injector::new(s, &out, &req.exe, &args, &icfg, &cfg));

    let cycles = match (req.cycles, req.duration) {
        (Some(n), _) => n,
        (None, Some(_)) => u32::MAX,
        (None, None) => cfg.runtime.cycles,
    };
    let start_id = supervisor.send(SupervisorCommandKind::StartCycles {
        cycles: cycles.max(1),
    })?;
    let mut outcome = supervise(
        &mut supervisor,
        &mut procs,
        &recorder,
        start_id,
        cycles,
        req.duration,
        &cfg,
        req.status_line,
        injector.as_mut(),
        &icfg,
    )?;
    if let Some(i) = injector.as_mut() {
        i.close(&mut procs);
    }

    // Motion first: a controlled stop, bounded wait for standstill.
    if !matches!(outcome, Outcome::ProcessDied(_)) || procs.iter_mut().all(|p| p.poll().is_none()) {
        let _ = supervisor.send(SupervisorCommandKind::Stop);
        wait_for_standstill(&recorder, Duration::from_secs(3));
        let _ = supervisor.send(SupervisorCommandKind::Shutdown);
    }
    if let Some(t) = recorder.last() {
        if matches!(outcome, Outcome::Completed | Outcome::Interrupted)
            && AxisState::from_code("axis_state", t.axis_state) == Ok(AxisState::Fault)
        {
            outcome =
                Outcome::AxisFault("the controller reports a latched fault (see events)".into());
        }
    }
    // Then the processes, in reverse start order.
    let mut exits = Vec::new();
    for p in procs.iter_mut().rev() {
        let grace = if p.role == Role::Trajectory { 3 } else { 2 };
        let deadline = Instant::now() + Duration::from_secs(grace);
        while p.poll().is_none() && Instant::now() < deadline && p.role == Role::Trajectory {
            std::thread::sleep(Duration::from_millis(20));
        }
        let status = p.stop(Duration::from_secs(grace));
        exits.push((p.role.name(), status.to_string()));
    }
    drop(procs);
    let recorded = recorder.finish()?;
    if let Outcome::AxisFault(reason) = &mut outcome {
        if let Some(cause) = first_cause(&recorded.events.kept()) {
            reason.push_str(&format!("; first cause: {cause}"));
        }
    }
    drop(supervisor);
    drop(node);
    let cleaned = services::cleanup_dead_nodes(&icfg).unwrap_or(0);
    drop(guard);
    let leftovers = services::leftover_files_in(&namespace, &root);

    let info = report::RunInfo {
        outcome: outcome.describe(),
        namespace,
        startup,
        duration: started.elapsed(),
        cycles_requested: cycles,
        exits,
        stale_nodes_cleaned: cleaned,
        leftover_files: leftovers.iter().map(|p| p.display().to_string()).collect(),
    };
    report::write(&out, &cfg, &info, &recorded).context("writing the run report")?;
    eprintln!(
        "\nflexaxis run: {} — run folder {}",
        outcome.describe(),
        out.display()
    );
    Ok(outcome)
}

#[allow(clippy::too_many_arguments)]
fn supervise(
    supervisor: &mut Supervisor,
    procs: &mut [ChildProcess],
    recorder: &recorder::Recorder,
    start_id: u64,
    cycles: u32,
    duration: Option<Duration>,
    cfg: &Config,
    status_line: bool,
    mut injector: Option<&mut crate::faults::inject::Injector>,
    icfg: &iceoryx2::config::Config,
) -> anyhow::Result<Outcome> {
    let started = Instant::now();
    let mut last_liveness = Instant::now();
    let mut last_status = Instant::now() - Duration::from_secs(10);
    let mut cycles_done = 0u32;
    let expected_s = cycles as f64 * cfg.runtime.cycle_period_s;
    loop {
        if crate::interrupt::requested() {
            return Ok(Outcome::Interrupted);
        }
        // Fault injection: fire what is due; a death it caused is observed until it is done.
        let mut injection_done = false;
        if let Some(inj) = injector.as_deref_mut() {
            injection_done =
                inj.tick(procs, supervisor, recorder)? == crate::faults::inject::Progress::Done;
        }
        for p in procs.iter_mut() {
            if let Some(status) = p.poll() {
                if !injection_done && injector.as_deref().is_some_and(|i| i.caused_death(p.role)) {
                    continue;
                }
                return Ok(Outcome::ProcessDied(format!(
                    "{} exited ({status})",
                    p.role.name()
                )));
            }
        }
        if injection_done {
            return Ok(Outcome::Completed);
        }
        // iceoryx2's own view: a node whose process is gone (an exit the children's status
        // has not shown, or a process that is not our child) is a dead peer.
        if injector.is_none() && last_liveness.elapsed() >= Duration::from_secs(1) {
            last_liveness = Instant::now();
            if let Ok(dead) = services::cleanup_dead_nodes(icfg) {
                if dead > 0 {
                    return Ok(Outcome::ProcessDied(format!(
                        "iceoryx2 reports {dead} dead node(s) in the run's namespace"
                    )));
                }
            }
        }
        for r in supervisor.replies()? {
            if r.request_id == start_id {
                cycles_done = r.cycles_done;
                if r.accepted == 0 {
                    return Ok(Outcome::AxisFault(format!(
                        "the work cycles were refused or ended early (reason code {}, {} cycles done)",
                        r.reason, r.cycles_done
                    )));
                }
                if r.cycles_done >= cycles {
                    return Ok(Outcome::Completed);
                }
            }
        }
        if let Some(d) = duration {
            if started.elapsed() >= d {
                return Ok(Outcome::Completed);
            }
        }
        if status_line && last_status.elapsed() >= Duration::from_millis(500) {
            last_status = Instant::now();
            let r = recorder.status();
            let progress = match duration {
                Some(d) => format!(
                    "{:.1}/{:.0} s",
                    started.elapsed().as_secs_f64(),
                    d.as_secs_f64()
                ),
                None => format!(
                    "cycle {}/{} ({:.0} s of ~{:.0} s)",
                    cycles_done,
                    cycles,
                    started.elapsed().as_secs_f64(),
                    expected_s
                ),
            };
            if let Some(t) = r.last {
                let state = AxisState::from_code("s", t.axis_state).map_or("?", AxisState::name);
                let law = match t.law {
                    0 => "accfb",
                    1 => "industrial",
                    _ => "stop",
                };
                eprint!(
                    "\r{progress} | {state:<8} {law:<10} x1 {:+.4} m x2 {:+.4} m u {:+7.0} N | sensor age {:4} us e2e {:4} us | {} records, {} lost, {} events ({} lost)   ",
                    t.x1,
                    t.x2_true,
                    t.u,
                    t.sensor_age_ns / 1000,
                    t.e2e_ns / 1000,
                    r.records,
                    r.lost,
                    r.events,
                    r.event_gaps
                );
            } else {
                eprint!("\r{progress} | waiting for telemetry ...");
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

impl crate::faults::inject::RawSupervisor for Supervisor {
    fn next_seq(&mut self) -> u64 {
        self.seq += 1;
        self.seq
    }

    fn send_raw(&mut self, cmd: &SupervisorCommand) -> anyhow::Result<()> {
        self.command.loan_uninit()?.write_payload(*cmd).send()?;
        Ok(())
    }
}

/// What made the axis stop or fault first (or, without a stop, degrade): the first cause
/// event recorded in the cycle of that reaction.
fn first_cause(events: &[recorder::RecordedEvent]) -> Option<String> {
    const REACTIONS: [&str; 5] = [
        "law_changed",
        "degraded",
        "controlled_stop",
        "fault",
        "request_refused",
    ];
    let reaction = events
        .iter()
        .find(|e| e.kind == "controlled_stop" || e.kind == "fault")
        .or_else(|| events.iter().find(|e| e.kind == "degraded"))?;
    let cause = events
        .iter()
        .find(|c| c.cycle == reaction.cycle && !REACTIONS.contains(&c.kind.as_str()))
        .unwrap_or(reaction);
    Some(format!(
        "{} then {} at t = {:.3} s (value {}, limit {})",
        cause.kind, reaction.kind, cause.t_s, cause.value, cause.limit
    ))
}

fn wait_for_standstill(recorder: &recorder::Recorder, timeout: Duration) {
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        if let Some(t) = recorder.last() {
            let state = AxisState::from_code("s", t.axis_state);
            if matches!(
                state,
                Ok(AxisState::Stopped | AxisState::Holding | AxisState::Idle | AxisState::Fault)
            ) && t.v1_ref == 0.0
            {
                return;
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn stop_all(procs: &mut [ChildProcess]) {
    for p in procs.iter_mut().rev() {
        p.stop(Duration::from_secs(2));
    }
}

/// Parses a launch file (or the embedded default) and validates it.
pub fn load_launch(path: Option<&Path>) -> anyhow::Result<Config> {
    let (text, what) = match path {
        Some(p) => (
            std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?,
            p.display().to_string(),
        ),
        None => (
            DEFAULT_LAUNCH.to_string(),
            "the embedded default launch file".to_string(),
        ),
    };
    let cfg = Config::from_toml_str(&text).with_context(|| format!("in {what}"))?;
    cfg.validate().with_context(|| format!("in {what}"))?;
    Ok(cfg)
}
