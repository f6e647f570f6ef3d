//! `flexaxis run`: the real-time runtime on its (simulated) hardware, from one command.
//!
//! Order of a run: check the configuration and the run folder (a new or empty one: a run folder
//! belongs to one run); derive the jitter budget from the stability margin; create a fresh
//! iceoryx2 namespace; start the recorder, then the I/O, controller and trajectory processes
//! (each in its own process group, so a terminal's Ctrl-C reaches only the launcher), each
//! waited for until ready; run the work cycles; supervise (exit status and node liveness: a dead
//! process ends the run with its reason); however the run ends, bring the axis to rest and the
//! drive's power off ([`stop`]), then stop the processes in reverse order; remove the run's
//! shared memory; write the run folder (report, trace, latency logs, plots).

pub mod children;
pub mod recorder;
pub mod remote;
pub mod report;
pub mod stale;
pub mod stop;

use crate::faults::host::TimingProfile;
use anyhow::Context;
use children::{ChildProcess, Role};
use flexaxis_rt::monotonic_ns;
use flexaxis_rt::process::ProcessArgs;
use ipc_types::ethercat::IoBackend;
use ipc_types::machine_config::LaunchFile;
use ipc_types::messages::{
    AxisState, EventKind, Limits, ReplyReason, SeqGate, SupervisorCommand, SupervisorCommandKind,
    SupervisorReply,
};
use ipc_types::run::RunDescription;
use ipc_types::services::{self, Pub, Sub};
use ipc_types::summary::{IoSummary, IO_SUMMARY_FILE};
use ipc_types::Config;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

/// The launch file `run` uses when none is given: the paper's three-axis robot (X flexible
/// under acceleration feedback, its stiffness following Y; Y rigid under PI; Z rigid holding),
/// on the diagonal work cycle.
pub const DEFAULT_LAUNCH: &str = include_str!("../../robot.toml");
/// The launch file of the commands that run one axis (`soak`, `faults`) when none is given:
/// NOTES.md's defaults, realistic sensors.
pub const DEFAULT_SINGLE_AXIS_LAUNCH: &str = include_str!("../../launch.toml");

/// How a run ended; the exit code tells scripts which.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Outcome {
    /// All requested cycles done (or the requested duration elapsed).
    Completed,
    /// Ctrl-C / SIGTERM: the axis stopped, the drive's power off, the processes stopped.
    Interrupted,
    /// A process died or became unresponsive.
    ProcessDied(String),
    /// The axis ended in a fault (or did not reach a safe state).
    AxisFault(String),
    /// An authenticated remote supervisor (the Zenoh bridge) asked for the stop.
    RemoteStop,
}

impl Outcome {
    pub fn exit_code(&self) -> ExitCode {
        match self {
            Outcome::Completed | Outcome::Interrupted | Outcome::RemoteStop => ExitCode::SUCCESS,
            Outcome::ProcessDied(_) => ExitCode::from(4),
            Outcome::AxisFault(_) => ExitCode::from(5),
        }
    }

    pub fn describe(&self) -> String {
        match self {
            Outcome::Completed => "completed".into(),
            Outcome::Interrupted => {
                "interrupted by the user (Ctrl-C or SIGTERM), axis stopped, drive off".into()
            }
            Outcome::RemoteStop => {
                "stopped by a remote supervisor (authenticated Zenoh command), axis stopped, drive off"
                    .into()
            }
            Outcome::ProcessDied(s) => format!("a process died: {s}"),
            Outcome::AxisFault(s) => format!("axis fault: {s}"),
        }
    }
}

/// What to run.
#[derive(Debug, Clone)]
pub struct RunRequest {
    /// The launch file, either form (a machine of several axes or one axis), not yet
    /// validated: fault injection may change it first.
    pub config: LaunchFile,
    /// Work cycles; None with `duration` None: the configuration's `runtime.cycles`.
    pub cycles: Option<u32>,
    pub duration: Option<Duration>,
    /// The run folder: created, or an existing empty one.
    pub out: PathBuf,
    /// Print the live status line.
    pub status_line: bool,
    /// The program started as each process (`EXE proc NAME ...`): the running `flexaxis`.
    pub exe: PathBuf,
    /// The timing profile `config` was chosen with (`--timing`), for `timing.json` and the
    /// report; None: the launch file's limits as they are.
    pub timing: Option<TimingProfile>,
    /// After a safe stop (a budget stop, a fault), reset the axis and resume the work cycles
    /// until the duration is over (the soak's runtime turns), instead of ending the run.
    pub resume_after_stop: bool,
    /// The I/O backend chosen on the command line, over the launch file's `[io]`.
    pub io: IoChoice,
    /// Start the Zenoh bridge with this section (`flexaxis run --zenoh`, `[zenoh]`).
    pub zenoh: Option<flexaxis_bridge::ZenohSection>,
}

/// `flexaxis run --backend B --interface IF --virtual`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct IoChoice {
    /// `--backend`: replaces `[io] backend`.
    pub backend: Option<IoBackend>,
    /// `--interface`: replaces `[io.ethercat] interface`.
    pub interface: Option<String>,
    /// `--virtual`: a veth pair made for the run, the virtual drive on one end and the
    /// master on the other (the interface is the pair's); needs root.
    pub virtual_drive: bool,
}

impl RunRequest {
    /// `config` into `out`, the configuration's cycles, no status line, strict timing, no
    /// resume.
    pub fn new(config: impl Into<LaunchFile>, out: PathBuf, exe: PathBuf) -> Self {
        Self {
            config: config.into(),
            cycles: None,
            duration: None,
            out,
            status_line: false,
            exe,
            timing: None,
            resume_after_stop: false,
            io: IoChoice::default(),
            zenoh: None,
        }
    }
}

/// A safe stop the run came back from (`resume_after_stop`), for `resumes.json` and the report.
#[derive(Debug, Clone, Serialize, serde::Deserialize)]
pub struct Resume {
    /// When the work cycles ended (the supervisor's final reply), s after the epoch.
    pub stopped_at_s: f64,
    /// The supervisor's reason (`bad_state`: stopped, `faulted`, `timeout`).
    pub reason: String,
    /// When the new work cycles were accepted, s after the epoch (None: never).
    pub resumed_at_s: Option<f64>,
    /// The controller's stop (`controlled_stop` or `fault` event) the cycles ended on, and the
    /// first move started after the resume (`plan_started`), s after the epoch.
    pub stop_event_s: Option<f64>,
    pub moving_again_s: Option<f64>,
    /// `moving_again_s - stop_event_s`: the axis's time out of work.
    pub time_to_resume_s: Option<f64>,
}

/// Fills each resume's stop event and first move after it from the run's events.
fn time_resumes(resumes: &mut [Resume], events_file: &Path) {
    let Ok(lines) = recorder::events::EventLines::open(events_file) else {
        return;
    };
    let events: Vec<(f64, EventKind)> = lines.map(|e| (e.t_s, e.kind)).collect();
    for r in resumes.iter_mut() {
        r.stop_event_s = events
            .iter()
            .filter(|(t, k)| {
                *t <= r.stopped_at_s && matches!(k, EventKind::ControlledStop | EventKind::Fault)
            })
            .map(|(t, _)| *t)
            .next_back();
        r.moving_again_s = r.resumed_at_s.and_then(|from| {
            events
                .iter()
                .find(|(t, k)| *t >= from && *k == EventKind::PlanStarted)
                .map(|(t, _)| *t)
        });
        r.time_to_resume_s = match (r.stop_event_s, r.moving_again_s) {
            (Some(a), Some(b)) => Some(b - a),
            _ => None,
        };
    }
}

/// The file of a run's resumes.
pub const RESUMES_FILE: &str = "resumes.json";

/// A new folder under `runs/` named by the time.
pub fn default_out_dir() -> PathBuf {
    crate::interrupt::new_run_dir("run")
}

/// Creates the run folder `dir` (0700), or accepts an existing empty one; refuses a folder that
/// holds anything: an earlier run's files (its `faults.toml`, its trace) must never mix with
/// this run's.
pub fn claim_run_dir(dir: &Path) -> anyhow::Result<PathBuf> {
    if let Ok(mut entries) = std::fs::read_dir(dir) {
        if entries.next().is_some() {
            anyhow::bail!(
                "run folder {} is not empty: a run folder belongs to one run (give a new or empty --out)",
                dir.display()
            );
        }
    }
    services::create_private_dir(dir).with_context(|| format!("creating {}", dir.display()))?;
    Ok(dir.canonicalize()?)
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

impl stop::SendCommand for Supervisor {
    fn send(&mut self, kind: SupervisorCommandKind) -> anyhow::Result<u64> {
        Supervisor::send(self, kind)
    }
}

/// Runs the runtime and writes the run folder; returns how it ended.
pub fn run(req: RunRequest) -> anyhow::Result<Outcome> {
    run_with_faults(req, None)
}

/// [`run`] with a fault-injection scenario (`flexaxis run --faults`): its configuration faults
/// are applied before the configuration check, the scenario goes to `RUN_DIR/faults.toml` and
/// to the processes as their `--faults` argument, and the launcher's faults are fired during
/// the run (see `crate::faults`).
pub fn run_with_faults(
    req: RunRequest,
    faults: Option<ipc_types::faults::Scenario>,
) -> anyhow::Result<Outcome> {
    let stale = stale::remove_stale_namespaces()?;
    if !stale.removed.is_empty() {
        tracing::warn!(
            namespaces = stale.removed.len(),
            "removed stale namespaces of killed launchers"
        );
    }
    let mut file = req.config;
    if let Some(s) = &faults {
        match &mut file {
            LaunchFile::Single(cfg) => crate::faults::inject::apply_to_config(s, cfg),
            LaunchFile::Machine(_) => {
                if let Some(f) = s
                    .at_site(ipc_types::faults::FaultSite::Configuration)
                    .next()
                {
                    anyhow::bail!(
                        "fault `{}` ({}) changes a single-axis configuration: give it a single-axis file",
                        f.name,
                        f.kind.name()
                    );
                }
            }
        }
    }
    let mut machine = file.resolve().context("configuration refused")?;
    // Before anything moves: the pair for a virtual drive, and the backend the run uses.
    let pair = choose_io(&req.io, &mut machine)?;
    if let Some(f) = faults
        .as_ref()
        .and_then(|s| s.at_site(ipc_types::faults::FaultSite::VirtualDrive).next())
    {
        if pair.is_none() {
            anyhow::bail!(
                "fault `{}` ({}) is thrown by the virtual drive at the other end of the cable: run with --backend ethercat --virtual",
                f.name,
                f.kind.name()
            );
        }
    }
    let cycles = match (req.cycles, req.duration) {
        (Some(0), _) => anyhow::bail!("invalid --cycles = 0: must be >= 1"),
        (Some(n), _) => n,
        (None, Some(_)) => u32::MAX,
        (None, None) => machine.runtime.cycles,
    };
    tracing::info!("deriving each axis's jitter budget from its stability margin");
    let run = describe(&machine)?;
    let budgets: Vec<_> = run.axes.iter().map(|a| a.budget).collect();
    let out = claim_run_dir(&req.out)?;
    let _run_log = flexaxis_logging::log_to_run_dir(&out)?;
    tracing::info!(
        run_dir = %out.display(),
        axes = run.axes.len(),
        cycles,
        "run folder claimed"
    );
    crate::interrupt::install();

    let faults_path = out.join(ipc_types::faults::FAULTS_FILE);
    if let Some(s) = &faults {
        std::fs::write(&faults_path, s.to_toml_string())?;
    }
    if let Some(t) = &req.timing {
        std::fs::write(
            out.join(crate::faults::host::PROFILE_FILE),
            serde_json::to_string_pretty(t)? + "\n",
        )?;
    }
    let run_path = out.join(ipc_types::run::RUN_FILE);
    run.save(&run_path)?;
    if let Some(cfg) = &run.single {
        // The single-axis form as the user knows it, with the budget it was given.
        let mut resolved = *cfg;
        resolved.budget.accfb_max_us = Some(budgets[0].accfb.max_ns as f64 * 1e-3);
        resolved.budget.industrial_max_us = Some(budgets[0].industrial.max_ns as f64 * 1e-3);
        std::fs::write(out.join("config.toml"), resolved.to_toml_string())?;
    }
    std::fs::write(
        out.join(report::BUDGET_FILE),
        serde_json::to_string_pretty(&report::budget_json(&run))? + "\n",
    )?;

    let namespace = services::new_namespace("run");
    let root = services::default_run_root(&namespace)?;
    let guard = services::NamespaceGuard::with_root(namespace.clone(), root.clone())?;
    let icfg = guard.config().clone();
    let limits = run.axes[0].limits;
    let epoch_ns = monotonic_ns();

    let node = services::create_node(&icfg, "launcher")?;
    let mut supervisor = Supervisor {
        command: services::publisher(&services::supervisor_command_service(&node)?)?,
        reply: services::subscriber(&services::supervisor_reply_service(&node)?)?,
        gate: SeqGate::new(),
        seq: 0,
        limits,
    };
    let recorder = recorder::Recorder::start(icfg.clone(), out.join("trace.csv"), epoch_ns, &run)?;
    let mut remote = match &req.zenoh {
        Some(section) => {
            std::fs::write(
                out.join(flexaxis_bridge::process::ZENOH_FILE),
                toml::to_string(section)?,
            )?;
            Some(remote::RemoteLink::open(&node, limits)?)
        }
        None => None,
    };

    let args = ProcessArgs {
        config: run_path,
        namespace: namespace.clone(),
        root: root.clone(),
        run_dir: out.clone(),
        epoch_ns,
        parent_pid: Some(std::process::id() as i32),
        faults: faults.as_ref().map(|_| faults_path.clone()),
    };
    let started = Instant::now();
    // The other end of the cable first: the master's bring-up needs it answering.
    let mut virtual_drive = match &pair {
        Some(pair) => {
            tracing::info!(
                drive = pair.drive(),
                master = pair.master(),
                "starting the virtual drive"
            );
            Some(children::spawn_virtual_drive(
                &req.exe,
                &children::VirtualDriveSpawn {
                    interface: pair.drive(),
                    run_file: &args.config,
                    run_dir: &out,
                    faults: args.faults.as_deref(),
                    epoch_ns,
                },
                Duration::from_secs(10),
            )?)
        }
        None => None,
    };
    let mut procs: Vec<ChildProcess> = Vec::new();
    // The bridge last: it only reads what the others publish.
    let roles = Role::START_ORDER
        .into_iter()
        .chain(req.zenoh.is_some().then_some(Role::Bridge));
    for role in roles {
        tracing::info!(role = role.name(), "starting");
        match children::spawn(&req.exe, role, &args, &out, Duration::from_secs(30)) {
            Ok(p) => procs.push(p),
            Err(e) => {
                stop_all(&mut procs);
                if let Some(v) = virtual_drive.as_mut() {
                    v.stop(Duration::from_secs(3));
                }
                drop(recorder);
                drop(remote);
                drop(node);
                drop(guard);
                return Err(e.context(format!("starting the {} process", role.name())));
            }
        }
    }
    let startup = started.elapsed();
    let mut injector = faults.as_ref().map(|s| {
        crate::faults::inject::Injector::new(s, &out, &req.exe, &args, &icfg, &run.runtime)
    });

    let mut watch = Watch {
        supervisor: &mut supervisor,
        procs: &mut procs,
        recorder: &recorder,
        injector: injector.as_mut(),
        remote: remote.as_mut(),
        icfg: &icfg,
        epoch_ns,
        resumes: Vec::new(),
    };
    let plan = WorkPlan {
        cycles,
        duration: req.duration,
        expected_s: cycles as f64 * run.runtime.cycle_period_s,
        status_line: req.status_line,
        resume_after_stop: req.resume_after_stop,
    };
    let mut outcome = watch.supervise(&plan)?;
    let mut resumes = std::mem::take(&mut watch.resumes);
    if let Some(i) = injector.as_mut() {
        i.close(&mut procs);
    }

    // However the run ended: the axis at rest and the drive's power off, then the processes.
    let interrupts_at_stop = crate::interrupt::count();
    let stopped = stop::stop_axis(
        &mut supervisor,
        &recorder,
        &crate::interrupt::count,
        interrupts_at_stop,
    );
    let _ = supervisor.send(SupervisorCommandKind::Shutdown);
    // A run that resumes after stops ends its time in whatever stop it is in.
    let resuming = req.resume_after_stop && !resumes.is_empty();
    let faulted = recorder
        .last_of_every_axis()
        .iter()
        .any(|t| AxisState::from_code("axis_state", t.axis_state) == Ok(AxisState::Fault));
    if matches!(outcome, Outcome::Completed | Outcome::Interrupted) && !resuming && faulted {
        outcome = Outcome::AxisFault("the controller reports a latched fault (see events)".into());
    }
    // Then the processes, in reverse start order.
    let mut exits = Vec::new();
    for p in procs.iter_mut().rev() {
        let grace = match p.role {
            Role::Trajectory => 3,
            Role::Controller => 3,
            Role::Io | Role::VirtualDrive => 5,
            Role::Bridge => 3,
        };
        let deadline = Instant::now() + Duration::from_secs(grace);
        while p.poll().is_none() && Instant::now() < deadline && p.role == Role::Trajectory {
            std::thread::sleep(Duration::from_millis(20));
        }
        let status = p.stop(Duration::from_secs(grace));
        exits.push((p.role.name(), status.to_string()));
    }
    drop(procs);
    if let Some(v) = virtual_drive.as_mut() {
        let status = v.stop(Duration::from_secs(3));
        exits.push(("virtual-drive", status.to_string()));
    }
    drop(pair);
    let recorded = recorder.finish()?;
    let drive = read_final_drives(&out);
    if outcome == Outcome::Interrupted && drive.torque_off != Some(true) {
        outcome = Outcome::AxisFault(format!(
            "interrupted, but the drive did not confirm its power stage off (io_summary.json: {})",
            drive.state.as_deref().unwrap_or("missing")
        ));
    }
    if let Outcome::AxisFault(reason) = &mut outcome {
        if let Some(cause) = first_cause(&recorded.events.kept()) {
            reason.push_str(&format!("; first cause: {cause}"));
        }
    }
    drop(remote);
    drop(supervisor);
    drop(node);
    let cleaned = services::cleanup_dead_nodes(&icfg).unwrap_or(0);
    drop(guard);
    let leftovers = services::leftover_files_in(&namespace, &root);
    time_resumes(&mut resumes, &out.join(recorder::events::EVENTS_JSONL));
    std::fs::write(
        out.join(RESUMES_FILE),
        serde_json::to_string_pretty(&resumes)? + "\n",
    )?;

    let info = report::RunInfo {
        outcome: outcome.describe(),
        namespace,
        startup,
        duration: started.elapsed(),
        cycles_requested: cycles,
        exits,
        stale_nodes_cleaned: cleaned,
        leftover_files: leftovers.iter().map(|p| p.display().to_string()).collect(),
        faults: faults.map(|s| s.faults).unwrap_or_default(),
        stop: stopped,
        drive,
        resumes,
    };
    report::write(&out, &run, &info, &recorded).context("writing the run report")?;
    if req.status_line {
        // Ends the live status line before the log line.
        eprintln!();
    }
    tracing::info!(
        outcome = %outcome.describe(),
        run_dir = %out.display(),
        "run ended"
    );
    Ok(outcome)
}

/// The drives' final state as the I/O process wrote it (`io_summary.json`): `None` when the
/// file could not be read.
#[derive(Debug, Clone, Default, Serialize)]
pub struct FinalDrives {
    /// The one drive's state, or for a machine every drive's as `name: state, ...`.
    pub state: Option<String>,
    /// Every drive's power stage off.
    pub torque_off: Option<bool>,
}

fn read_final_drives(dir: &Path) -> FinalDrives {
    let Ok(summary) = IoSummary::load(&dir.join(IO_SUMMARY_FILE)) else {
        return FinalDrives::default();
    };
    let drives = summary.drives();
    let state = if drives.len() == 1 {
        drives[0].1.state.clone()
    } else {
        drives
            .iter()
            .map(|(n, d)| format!("{n}: {}", d.state))
            .collect::<Vec<_>>()
            .join(", ")
    };
    FinalDrives {
        state: Some(state),
        torque_off: Some(drives.iter().all(|(_, d)| d.torque_off)),
    }
}

/// The run description of a resolved configuration: every axis's jitter budget derived from
/// its stability margin, the limits, the I/O.
pub fn describe(
    machine: &ipc_types::machine_config::MachineConfig,
) -> anyhow::Result<RunDescription> {
    let budgets = (0..machine.machine.axes.len())
        .map(|i| {
            flexaxis_controller::budget::resolve_axis(&machine.machine, i, &machine.budget, 10)
                .with_context(|| {
                    format!(
                        "configuration refused: the jitter budget of axis `{}`",
                        machine.machine.axes[i].name
                    )
                })
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    RunDescription::new(machine, &budgets).context("configuration refused")
}

/// Applies `--backend`, `--interface` and `--virtual` to the resolved configuration; with
/// `--virtual`, makes the veth pair (root only) and lays out the virtual bus where the launch
/// file names no devices. Refuses an EtherCAT run that cannot open a raw socket.
fn choose_io(
    choice: &IoChoice,
    machine: &mut ipc_types::machine_config::MachineConfig,
) -> anyhow::Result<Option<flexaxis_virtual_drive::link::VethPair>> {
    if let Some(b) = choice.backend {
        machine.io.backend = b;
    }
    if choice.virtual_drive && !machine.io.section().is_ethercat() {
        anyhow::bail!("--virtual is the other end of an EtherCAT cable: give --backend ethercat (or [io] backend = \"ethercat\")");
    }
    if let Some(name) = &choice.interface {
        machine.io.ethercat.interface = Some(
            ipc_types::ethercat::Name::new(name)
                .map_err(|e| anyhow::anyhow!("invalid --interface {name:?}: {e}"))?,
        );
    }
    if !machine.io.section().is_ethercat() {
        return Ok(None);
    }
    flexaxis_virtual_drive::link::require_root().map_err(|e| {
        anyhow::anyhow!(
            "the EtherCAT backend opens a raw socket: {e} (or grant the binary CAP_NET_RAW)"
        )
    })?;
    let pair = if choice.virtual_drive {
        let pair = flexaxis_virtual_drive::link::VethPair::create()
            .context("creating the veth pair for the virtual drive")?;
        machine.io.ethercat.interface =
            Some(ipc_types::ethercat::Name::new(pair.master()).expect("a veth name is short"));
        let centres = machine.machine.path.target.clone();
        machine.io.fill_virtual_bus(&centres);
        Some(pair)
    } else {
        None
    };
    machine
        .io
        .section()
        .validate()
        .context("configuration refused")?;
    Ok(pair)
}

/// What the work of a run is.
struct WorkPlan {
    cycles: u32,
    duration: Option<Duration>,
    expected_s: f64,
    status_line: bool,
    resume_after_stop: bool,
}

/// Coming back from a safe stop: wait for the axis at rest, Reset, StartCycles again.
#[derive(Debug, Clone, Copy)]
enum Resuming {
    WaitRest { until: Instant },
    WaitReset { id: u64, until: Instant },
}

/// What the launcher watches while the work cycles run.
struct Watch<'a> {
    supervisor: &'a mut Supervisor,
    procs: &'a mut [ChildProcess],
    recorder: &'a recorder::Recorder,
    injector: Option<&'a mut crate::faults::inject::Injector>,
    remote: Option<&'a mut remote::RemoteLink>,
    icfg: &'a iceoryx2::config::Config,
    epoch_ns: u64,
    resumes: Vec<Resume>,
}

impl Watch<'_> {
    fn since_epoch_s(&self) -> f64 {
        monotonic_ns().saturating_sub(self.epoch_ns) as f64 * 1e-9
    }

    fn supervise(&mut self, plan: &WorkPlan) -> anyhow::Result<Outcome> {
        let started = Instant::now();
        let mut start_id = self.supervisor.send(SupervisorCommandKind::StartCycles {
            cycles: plan.cycles,
        })?;
        let mut cycles_before = 0u32;
        let mut last_liveness = Instant::now();
        let mut last_status = Instant::now() - Duration::from_secs(10);
        let mut cycles_done = 0u32;
        let mut resuming: Option<Resuming> = None;
        let mut target_cycles = plan.cycles;
        loop {
            if crate::interrupt::requested() {
                return Ok(Outcome::Interrupted);
            }
            // Fault injection: fire what is due; a death it caused is observed until it is done.
            let mut injection_done = false;
            if let Some(inj) = self.injector.as_deref_mut() {
                injection_done = inj.tick(self.procs, self.supervisor, self.recorder)?
                    == crate::faults::inject::Progress::Done;
            }
            for p in self.procs.iter_mut() {
                if let Some(status) = p.poll() {
                    if !injection_done
                        && self
                            .injector
                            .as_deref()
                            .is_some_and(|i| i.caused_death(p.role))
                    {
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
            if self.injector.is_none() && last_liveness.elapsed() >= Duration::from_secs(1) {
                last_liveness = Instant::now();
                if let Ok(dead) = services::cleanup_dead_nodes(self.icfg) {
                    if dead > 0 {
                        return Ok(Outcome::ProcessDied(format!(
                            "iceoryx2 reports {dead} dead node(s) in the run's namespace"
                        )));
                    }
                }
            }
            let time_left = plan.duration.is_none_or(|d| started.elapsed() < d);
            if let Some(link) = self.remote.as_deref_mut() {
                for action in link.take()? {
                    match action {
                        remote::RemoteAction::Stop => return Ok(Outcome::RemoteStop),
                        remote::RemoteAction::Forward { bridge_id, kind } => {
                            let id = self.supervisor.send(kind)?;
                            link.forwarded(id, bridge_id, kind);
                        }
                    }
                }
            }
            for r in self.supervisor.replies()? {
                let relayed = match self.remote.as_deref_mut() {
                    Some(link) => link.relay(&r)?,
                    None => None,
                };
                if let Some(SupervisorCommandKind::StartCycles { cycles }) = relayed {
                    // Accepted: these are the cycles the run now waits for.
                    if r.accepted == 1 {
                        start_id = r.request_id;
                        cycles_before = cycles_done;
                        target_cycles = cycles_done.saturating_add(cycles);
                    }
                    continue;
                }
                if r.request_id == start_id {
                    cycles_done = cycles_before + r.cycles_done;
                    if r.accepted == 0 {
                        let reason = r.reason().unwrap_or(ReplyReason::BadRequest);
                        // A stop or fault during motion (not a refused plan) is resumed.
                        let resumable = matches!(
                            reason,
                            ReplyReason::BadState | ReplyReason::Faulted | ReplyReason::Timeout
                        );
                        if plan.resume_after_stop && resumable && time_left {
                            if plan.status_line {
                                eprintln!();
                            }
                            tracing::warn!(
                                reason = reason_name(reason),
                                "the axis stopped: resuming"
                            );
                            self.resumes.push(Resume {
                                stopped_at_s: self.since_epoch_s(),
                                reason: reason_name(reason).into(),
                                resumed_at_s: None,
                                stop_event_s: None,
                                moving_again_s: None,
                                time_to_resume_s: None,
                            });
                            cycles_before = cycles_done;
                            resuming = Some(Resuming::WaitRest {
                                until: Instant::now() + stop::LOAD_REST_TIMEOUT,
                            });
                            continue;
                        }
                        return Ok(Outcome::AxisFault(format!(
                            "the work cycles were refused or ended early (reason {}, {} cycles done)",
                            reason_name(reason),
                            cycles_done
                        )));
                    }
                    if cycles_done >= target_cycles {
                        return Ok(Outcome::Completed);
                    }
                } else if let Some(Resuming::WaitReset { id, .. }) = resuming {
                    if r.request_id == id {
                        if r.accepted == 0 {
                            return Ok(Outcome::AxisFault(
                                "the axis could not be reset after a stop".into(),
                            ));
                        }
                        start_id = self.supervisor.send(SupervisorCommandKind::StartCycles {
                            cycles: target_cycles.saturating_sub(cycles_before).max(1),
                        })?;
                        let now = self.since_epoch_s();
                        if let Some(last) = self.resumes.last_mut() {
                            last.resumed_at_s = Some(now);
                        }
                        resuming = None;
                    }
                }
            }
            if let Some(Resuming::WaitRest { until }) = resuming {
                let at_rest = self.recorder.last().is_some_and(|t| {
                    matches!(
                        t.axis_state(),
                        Ok(AxisState::Stopped | AxisState::Fault | AxisState::Idle)
                    ) && t.v1_est.abs() < stop::MOTOR_STANDSTILL_SPEED
                });
                if at_rest || Instant::now() >= until {
                    let id = self.supervisor.send(SupervisorCommandKind::Reset)?;
                    resuming = Some(Resuming::WaitReset {
                        id,
                        until: Instant::now() + Duration::from_secs(3),
                    });
                }
            }
            if let Some(Resuming::WaitReset { until, .. }) = resuming {
                if Instant::now() >= until {
                    return Ok(Outcome::AxisFault(
                        "the reset after a stop was not answered".into(),
                    ));
                }
            }
            if !time_left {
                return Ok(Outcome::Completed);
            }
            if plan.status_line && last_status.elapsed() >= Duration::from_millis(500) {
                last_status = Instant::now();
                self.status_line(plan, started, cycles_done);
            }
            // A fault is injected on this loop's tick: a fine one puts it near its onset.
            std::thread::sleep(if self.injector.is_some() {
                Duration::from_millis(2)
            } else {
                Duration::from_millis(20)
            });
        }
    }

    fn status_line(&self, plan: &WorkPlan, started: Instant, cycles_done: u32) {
        let r = self.recorder.status();
        let progress = match plan.duration {
            Some(d) => format!(
                "{:.1}/{:.0} s",
                started.elapsed().as_secs_f64(),
                d.as_secs_f64()
            ),
            None => format!(
                "cycle {}/{} ({:.0} s of ~{:.0} s)",
                cycles_done,
                plan.cycles,
                started.elapsed().as_secs_f64(),
                plan.expected_s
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
                "\r{progress} | {state:<8} {law:<10} x1 {:+.4} m x2 {:+.4} m u {:+7.0} N | loop latency {:4} us | {} records, {} lost, {} events ({} lost), {} resumes   ",
                t.x1,
                t.x2_true,
                t.u,
                t.loop_latency_ns / 1000,
                r.records,
                r.lost,
                r.events,
                r.event_gaps,
                self.resumes.len()
            );
        } else {
            eprint!("\r{progress} | waiting for telemetry ...");
        }
    }
}

fn reason_name(r: ReplyReason) -> &'static str {
    match r {
        ReplyReason::Ok => "ok",
        ReplyReason::BadState => "bad_state (the controller stopped the move)",
        ReplyReason::UnknownPlan => "unknown_plan",
        ReplyReason::PlanInvalid => "plan_invalid",
        ReplyReason::Busy => "busy",
        ReplyReason::Faulted => "faulted",
        ReplyReason::BadRequest => "bad_request (refused)",
        ReplyReason::Timeout => "timeout",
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
    const REACTIONS: [EventKind; 6] = [
        EventKind::LawChanged,
        EventKind::Degraded,
        EventKind::ControlledStop,
        EventKind::Fault,
        EventKind::RequestRefused,
        // The other axes stopping with the one that caused it.
        EventKind::MachineStop,
    ];
    let reaction = events
        .iter()
        .find(|e| matches!(e.kind, EventKind::ControlledStop | EventKind::Fault))
        .or_else(|| events.iter().find(|e| e.kind == EventKind::Degraded))?;
    let cause = events
        .iter()
        .find(|c| c.cycle == reaction.cycle && !REACTIONS.contains(&c.kind))
        .unwrap_or(reaction);
    Some(format!(
        "{} then {} on axis `{}` at t = {:.3} s (value {}, limit {})",
        cause.kind.name(),
        reaction.kind.name(),
        cause.axis,
        cause.t_s,
        cause.value,
        cause.limit
    ))
}

fn stop_all(procs: &mut [ChildProcess]) {
    for p in procs.iter_mut().rev() {
        p.stop(Duration::from_secs(2));
    }
}

/// Parses a launch file (or the embedded default) and validates it: a single-axis file or a
/// machine of several axes.
pub fn load_launch(path: Option<&Path>) -> anyhow::Result<LaunchFile> {
    parse_launch(path, DEFAULT_LAUNCH)
}

fn parse_launch(path: Option<&Path>, default: &str) -> anyhow::Result<LaunchFile> {
    let (text, what) = match path {
        Some(p) => (
            std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?,
            p.display().to_string(),
        ),
        None => (
            default.to_string(),
            "the embedded default launch file".to_string(),
        ),
    };
    let file = LaunchFile::from_toml_str(&text).with_context(|| format!("in {what}"))?;
    file.resolve().with_context(|| format!("in {what}"))?;
    Ok(file)
}

/// The bridge's `[zenoh]` section of the launch file (its defaults if it has none), when the
/// bridge is to run: `--zenoh` or `[zenoh] enabled = true`. Checked here, before anything moves.
pub fn zenoh_section(
    path: Option<&Path>,
    flag: bool,
) -> anyhow::Result<Option<flexaxis_bridge::ZenohSection>> {
    let text = match path {
        Some(p) => {
            std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?
        }
        None => DEFAULT_LAUNCH.to_string(),
    };
    let mut section = flexaxis_bridge::ZenohSection::from_launch_text(&text)
        .context("configuration refused")?
        .unwrap_or_default();
    if !(flag || section.enabled) {
        return Ok(None);
    }
    if let Some(dir) = path.and_then(Path::parent) {
        section.resolve_paths(dir);
    }
    section.validate().context("configuration refused")?;
    Ok(Some(section))
}

/// [`load_launch`] for the commands that run one axis (`soak`, the fault campaign; their
/// default is [`DEFAULT_SINGLE_AXIS_LAUNCH`]): a machine file is refused, naming its axes.
pub fn load_single_axis_launch(path: Option<&Path>) -> anyhow::Result<Config> {
    match parse_launch(path, DEFAULT_SINGLE_AXIS_LAUNCH)? {
        LaunchFile::Single(cfg) => Ok(cfg),
        LaunchFile::Machine(file) => anyhow::bail!(
            "{} describes a machine of {} axes ([[axis]] tables): this command runs one axis \
             so far; `flexaxis run` runs the machine, `flexaxis sim` and `flexaxis margin` \
             analyse it",
            path.map_or("the launch file".to_string(), |p| p.display().to_string()),
            file.axis.len()
        ),
    }
}
