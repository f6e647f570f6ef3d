//! The launcher's side of fault injection: configuration faults before the run, and the
//! process-level faults during it (kill, freeze, restart a process; a CPU hog on the
//! controller's core; a rogue drive-command publisher; malformed and out-of-order supervisor
//! commands; the launcher killing itself).
//!
//! Timing: the injector watches the recorder's events for the first `plan_started`, writes its
//! time to `RUN_DIR/faults_t0` (the processes' injectors start from it) and fires each fault at
//! `t0 + at_s`. It declares the observation over [`SETTLE_S`] after the last fault ended; until
//! then a death it caused is not reported as the end of the run, so its consequences are
//! recorded. Everything it did goes to `RUN_DIR/faults_log.json`. It must not judge the
//! reactions (the `verdict` module does).

use crate::run::children::{self, ChildProcess, Role};
use crate::run::recorder::Recorder;
use flexaxis_rt::monotonic_ns;
use flexaxis_rt::process::ProcessArgs;
use ipc_types::faults::{write_start, Fault, FaultKind, FaultProcess, FaultSite, Scenario};
use ipc_types::messages::{
    DriveCommand, LawCode, MachineCommand, SupervisorCommand, SupervisorCommandKind,
};
use ipc_types::services;
use ipc_types::{Config, MoveMode, ProfileKind};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Observation after the last fault has ended, s.
pub const SETTLE_S: f64 = 1.2;
/// A fault expected to degrade acceleration feedback gets it asked for this long before its
/// onset, ns.
pub const ACCFB_LEAD_NS: u64 = 50_000_000;
/// Least time between two such requests, ns (the law switches within a cycle or two).
pub const ACCFB_REASK_NS: u64 = 5_000_000;
/// Longest wait for the first move to start, s.
pub const START_TIMEOUT_S: f64 = 20.0;
/// Name of the injector's log in the run folder.
pub const LOG_FILE: &str = "faults_log.json";
/// Name of the pid file the launcher writes before killing itself.
pub const PIDS_FILE: &str = "faults_pids.json";

/// Applies the configuration faults of `scenario` to `cfg` (the run's configuration check is
/// then expected to refuse it, or the planner for an infeasible plan).
pub fn apply_to_config(scenario: &Scenario, cfg: &mut Config) {
    for f in scenario.at_site(FaultSite::Configuration) {
        match f.kind {
            FaultKind::MoveOutsideStroke => cfg.motion.target = cfg.plant.stroke_max + f.magnitude,
            FaultKind::LimitNonPositive => cfg.motion.v_max = f.magnitude,
            FaultKind::LimitNan => cfg.motion.a_max = f64::NAN,
            FaultKind::InfeasiblePlan => {
                cfg.motion.mode = MoveMode::Load;
                cfg.motion.profile = ProfileKind::Scurve;
                cfg.motion.j_max = f.magnitude;
            }
            _ => {}
        }
    }
}

/// How the launcher sends raw supervisor commands (implemented by its supervisor port).
pub trait RawSupervisor {
    /// The next sequence number (consumed).
    fn next_seq(&mut self) -> u64;
    fn send_raw(&mut self, cmd: &SupervisorCommand) -> anyhow::Result<()>;
}

/// One line of `faults_log.json`.
#[derive(Debug, Clone, Serialize)]
pub struct LogEntry {
    /// Seconds since the epoch.
    pub t_s: f64,
    pub fault: String,
    pub action: String,
    pub result: String,
}

/// What the launcher's loop should do after a tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Progress {
    Running,
    /// The observation is over: end the run.
    Done,
}

struct Armed {
    fault: Fault,
    started: bool,
    ended: bool,
}

/// The scenario's launcher-side faults for one run.
pub struct Injector {
    armed: Vec<Armed>,
    run_dir: PathBuf,
    epoch_ns: u64,
    exe: PathBuf,
    args: ProcessArgs,
    icfg: iceoryx2::config::Config,
    controller_cpu: Option<usize>,
    t0_ns: Option<u64>,
    end_ns: u64,
    created: Instant,
    hog: Option<(Arc<AtomicBool>, std::thread::JoinHandle<u64>)>,
    killed: Vec<Role>,
    log: Vec<LogEntry>,
    /// When to ask for acceleration feedback, ns after t0 (a fault expected to degrade needs
    /// it at its onset; a host stall may have degraded the axis before), and whether it was.
    accfb_at_ns: Option<u64>,
    accfb_asked: bool,
    accfb_asked_at_ns: u64,
}

impl Injector {
    pub fn new(
        scenario: &Scenario,
        run_dir: &Path,
        exe: &Path,
        args: &ProcessArgs,
        icfg: &iceoryx2::config::Config,
        runtime: &ipc_types::config::RuntimeSection,
    ) -> Self {
        let last_end = scenario
            .faults
            .iter()
            .map(|f| f.at_s + f.duration_s)
            .fold(0.0, f64::max);
        Self {
            armed: scenario
                .at_site(FaultSite::Launcher)
                .map(|f| Armed {
                    fault: f.clone(),
                    started: false,
                    ended: false,
                })
                .collect(),
            run_dir: run_dir.to_path_buf(),
            epoch_ns: args.epoch_ns,
            exe: exe.to_path_buf(),
            args: args.clone(),
            icfg: icfg.clone(),
            controller_cpu: runtime.controller.cpu,
            t0_ns: None,
            end_ns: ((last_end + SETTLE_S) * 1e9) as u64,
            created: Instant::now(),
            hog: None,
            killed: Vec::new(),
            log: Vec::new(),
            accfb_at_ns: scenario
                .faults
                .iter()
                .filter(|f| f.expect == ipc_types::faults::Reaction::Degrade)
                .map(|f| f.start_ns().saturating_sub(ACCFB_LEAD_NS))
                .min(),
            accfb_asked: false,
            accfb_asked_at_ns: 0,
        }
    }

    fn note(&mut self, fault: &str, action: &str, result: String) {
        let t_s = monotonic_ns().saturating_sub(self.epoch_ns) as f64 * 1e-9;
        tracing::warn!(t_s, fault, action, result = %result, "FAULT");
        self.log.push(LogEntry {
            t_s,
            fault: fault.to_string(),
            action: action.to_string(),
            result,
        });
        self.write_log();
    }

    fn write_log(&self) {
        let v = serde_json::json!({
            "t0_s": self.t0_ns.map(|t| t.saturating_sub(self.epoch_ns) as f64 * 1e-9),
            // Where the observation ends and the launcher's own end-of-run stop may begin.
            "observed_until_s": self
                .t0_ns
                .map(|t| (t + self.end_ns).saturating_sub(self.epoch_ns) as f64 * 1e-9),
            "actions": self.log,
        });
        let _ = std::fs::write(
            self.run_dir.join(LOG_FILE),
            serde_json::to_string_pretty(&v).unwrap_or_default() + "\n",
        );
    }

    /// Whether a death of `role` was caused by this injector (and is observed, not reported).
    pub fn caused_death(&self, role: Role) -> bool {
        self.killed.contains(&role)
    }

    /// Fires what is due. Call every loop of the launcher, before looking at the children.
    pub fn tick(
        &mut self,
        procs: &mut [ChildProcess],
        supervisor: &mut dyn RawSupervisor,
        recorder: &Recorder,
    ) -> anyhow::Result<Progress> {
        let now = monotonic_ns();
        let t0 = match self.t0_ns {
            Some(t) => t,
            None => {
                let started = recorder
                    .first_event(ipc_types::messages::EventKind::PlanStarted)
                    .map(|e| self.epoch_ns + (e.t_s * 1e9) as u64);
                match started {
                    Some(t) => {
                        self.t0_ns = Some(t);
                        write_start(&self.run_dir, t)?;
                        self.write_log();
                        t
                    }
                    None => {
                        if self.created.elapsed().as_secs_f64() > START_TIMEOUT_S {
                            self.note("-", "wait for the first move", "never started".into());
                            return Ok(Progress::Done);
                        }
                        return Ok(Progress::Running);
                    }
                }
            }
        };
        let since = now.saturating_sub(t0);
        // Asked once at the lead, and again before the onset whenever the host's stalls have
        // degraded the axis meanwhile (the degrade to be seen is the fault's).
        let on_accfb = recorder
            .status()
            .last
            .is_some_and(|t| t.law == LawCode::Accfb as u8);
        let due = self.accfb_at_ns.is_some_and(|at| {
            since >= at
                && (!self.accfb_asked
                    || (since < at + ACCFB_LEAD_NS
                        && !on_accfb
                        && now.saturating_sub(self.accfb_asked_at_ns) >= ACCFB_REASK_NS))
        });
        if due {
            self.accfb_asked = true;
            self.accfb_asked_at_ns = now;
            let seq = supervisor.next_seq();
            let cmd = SupervisorCommand::new(
                seq,
                now,
                seq,
                SupervisorCommandKind::SetLaw {
                    law: LawCode::Accfb,
                },
            );
            let result = supervisor.send_raw(&cmd);
            self.note(
                "-",
                "SetLaw accfb before the onset (the degrade must be seen)",
                format!(
                    "{:.0} ms before the onset: {result:?}",
                    self.accfb_at_ns
                        .map_or(0.0, |at| (at + ACCFB_LEAD_NS).saturating_sub(since) as f64
                            * 1e-6)
                ),
            );
        }
        for i in 0..self.armed.len() {
            let (start, end, started, ended) = {
                let a = &self.armed[i];
                (a.fault.start_ns(), a.fault.end_ns(), a.started, a.ended)
            };
            if !started && since >= start {
                self.armed[i].started = true;
                let f = self.armed[i].fault.clone();
                self.begin(&f, procs, supervisor)?;
            }
            if started && !ended && since >= end {
                self.armed[i].ended = true;
                let f = self.armed[i].fault.clone();
                self.finish_fault(&f, procs);
            }
        }
        Ok(if since >= self.end_ns {
            Progress::Done
        } else {
            Progress::Running
        })
    }

    fn find(procs: &mut [ChildProcess], role: Role) -> Option<&mut ChildProcess> {
        procs.iter_mut().find(|p| p.role == role)
    }

    fn begin(
        &mut self,
        f: &Fault,
        procs: &mut [ChildProcess],
        supervisor: &mut dyn RawSupervisor,
    ) -> anyhow::Result<()> {
        use FaultKind::*;
        let name = f.name.as_str();
        match f.kind {
            KillIo | KillController | KillTrajectory => {
                let role = role_of(f.kind);
                if let Some(p) = Self::find(procs, role) {
                    p.signal(libc::SIGKILL);
                    self.killed.push(role);
                    self.note(name, "SIGKILL", format!("{} pid {}", role.name(), p.pid()));
                }
            }
            FreezeIo | FreezeController | FreezeTrajectory => {
                let role = role_of(f.kind);
                if let Some(p) = Self::find(procs, role) {
                    p.signal(libc::SIGSTOP);
                    self.note(name, "SIGSTOP", format!("{} pid {}", role.name(), p.pid()));
                }
            }
            RestartIo | RestartController | RestartTrajectory => {
                // Down for `duration_s` (0: started again at once), then started again.
                let role = role_of(f.kind);
                self.take_down(name, role, procs);
                if f.duration_s == 0.0 {
                    self.bring_up(name, role, procs);
                }
            }
            CpuHog => {
                let stop = Arc::new(AtomicBool::new(false));
                let s = stop.clone();
                let cpu = self.controller_cpu;
                let handle = std::thread::Builder::new()
                    .name("fault-cpu-hog".into())
                    .spawn(move || {
                        if let Some(c) = cpu {
                            pin_this_thread(c);
                        }
                        let mut spins = 0u64;
                        while !s.load(Ordering::Relaxed) {
                            spins = std::hint::black_box(spins.wrapping_add(1));
                        }
                        spins
                    })?;
                self.hog = Some((stop, handle));
                self.note(
                    name,
                    "busy thread",
                    format!("pinned to CPU {:?}, normal priority", self.controller_cpu),
                );
            }
            SecondPublisher => {
                let result = self.rogue_publisher(f.magnitude);
                self.note(name, "open a second drive-command publisher", result);
            }
            MalformedRequest => {
                let seq = supervisor.next_seq();
                let mut cmd =
                    SupervisorCommand::new(seq, monotonic_ns(), seq, SupervisorCommandKind::Stop);
                cmd.kind = 99;
                cmd._reserved[0] = 0xA5;
                cmd.law = LawCode::Industrial.code();
                let r = supervisor.send_raw(&cmd);
                self.note(
                    name,
                    "supervisor command kind 99, reserved bytes set",
                    format!("{:?}", r.map_err(|e| e.to_string())),
                );
            }
            OutOfOrderRequest => {
                let seq = supervisor.next_seq();
                // A Stop with a sequence number older than the accepted ones: a replayed or
                // reordered command must not act.
                let cmd =
                    SupervisorCommand::new(1, monotonic_ns(), seq, SupervisorCommandKind::Stop);
                let r = supervisor.send_raw(&cmd);
                self.note(
                    name,
                    "Stop with seq 1 (older than the last accepted)",
                    format!("{:?}", r.map_err(|e| e.to_string())),
                );
            }
            KillLauncher => {
                self.write_pids(procs)?;
                self.note(
                    name,
                    "SIGKILL to the launcher itself",
                    format!("pid {}", std::process::id()),
                );
                // SAFETY: kill on our own pid; nothing after this runs.
                unsafe {
                    libc::kill(libc::getpid(), libc::SIGKILL);
                }
            }
            _ => {}
        }
        Ok(())
    }

    fn finish_fault(&mut self, f: &Fault, procs: &mut [ChildProcess]) {
        use FaultKind::*;
        match f.kind {
            FreezeIo | FreezeController | FreezeTrajectory => {
                let role = role_of(f.kind);
                if let Some(p) = Self::find(procs, role) {
                    p.signal(libc::SIGCONT);
                    self.note(
                        &f.name,
                        "SIGCONT",
                        format!("{} pid {}", role.name(), p.pid()),
                    );
                }
            }
            RestartIo | RestartController | RestartTrajectory if f.duration_s > 0.0 => {
                self.bring_up(&f.name, role_of(f.kind), procs);
            }
            CpuHog => {
                if let Some((stop, h)) = self.hog.take() {
                    stop.store(true, Ordering::Relaxed);
                    let spins = h.join().unwrap_or(0);
                    self.note(&f.name, "hog stopped", format!("{spins} spins"));
                }
            }
            _ => {}
        }
    }

    /// Kills `role`, reaps it and cleans its node: its ports (one drive-command publisher)
    /// are freed for the process that replaces it. Its death is one this injector caused.
    fn take_down(&mut self, name: &str, role: Role, procs: &mut [ChildProcess]) {
        let Some(p) = Self::find(procs, role) else {
            return;
        };
        let old = p.pid();
        p.signal(libc::SIGKILL);
        let status = p.stop(Duration::from_millis(500));
        let cleaned = services::cleanup_dead_nodes(&self.icfg).unwrap_or(0);
        self.killed.push(role);
        self.note(
            name,
            "SIGKILL, reap, clean",
            format!(
                "{} pid {old} ({status}), {cleaned} dead node(s) cleaned",
                role.name()
            ),
        );
    }

    /// Starts `role` again in the slot of the process [`Self::take_down`] removed.
    fn bring_up(&mut self, name: &str, role: Role, procs: &mut [ChildProcess]) {
        let Some(i) = procs.iter().position(|p| p.role == role) else {
            return;
        };
        let started = Instant::now();
        match children::spawn(
            &self.exe,
            role,
            &self.args,
            &self.run_dir,
            Duration::from_secs(30),
        ) {
            Ok(p) => {
                let new = p.pid();
                procs[i] = p;
                self.killed.retain(|r| *r != role);
                self.note(
                    name,
                    "start again",
                    format!(
                        "{} new pid {new} ready after {:.0} ms",
                        role.name(),
                        started.elapsed().as_secs_f64() * 1e3
                    ),
                );
            }
            Err(e) => self.note(name, "restart", format!("FAILED: {e:#}")),
        }
    }

    fn rogue_publisher(&self, force: f64) -> String {
        let node = match services::create_node(&self.icfg, "rogue") {
            Ok(n) => n,
            Err(e) => return format!("refused: {e}"),
        };
        let service = match services::drive_command_service(&node) {
            Ok(s) => s,
            Err(e) => return format!("refused: {e}"),
        };
        match services::publisher(&service) {
            Err(e) => format!("refused: {e}"),
            Ok(p) => {
                let t = monotonic_ns();
                let mut cmd = MachineCommand::empty(1, t);
                cmd.axes[0] = DriveCommand::new(1, t, force, true, LawCode::Industrial, 0, 0);
                cmd.axis_count = 1;
                let sent = p
                    .loan_uninit()
                    .map(|s| s.write_payload(cmd).send().is_ok())
                    .unwrap_or(false);
                format!("ACCEPTED (a second publisher exists; command sent: {sent})")
            }
        }
    }

    fn write_pids(&self, procs: &[ChildProcess]) -> anyhow::Result<()> {
        let pids: Vec<_> = procs
            .iter()
            .map(|p| {
                serde_json::json!({
                    "role": p.role.name(),
                    "pid": p.pid(),
                    "start_time": process_start_time(p.pid()),
                })
            })
            .collect();
        let v = serde_json::json!({
            "launcher_pid": std::process::id(),
            "namespace": self.args.namespace,
            "root": self.args.root,
            "children": pids,
        });
        let tmp = self.run_dir.join(format!("{PIDS_FILE}.tmp"));
        std::fs::write(&tmp, serde_json::to_string_pretty(&v)? + "\n")?;
        std::fs::rename(tmp, self.run_dir.join(PIDS_FILE))?;
        Ok(())
    }

    /// Resumes frozen children and stops the hog (the run ends early; a process taken down
    /// for a restart stays down), then writes the log.
    pub fn close(&mut self, procs: &mut [ChildProcess]) {
        use FaultKind::*;
        for i in 0..self.armed.len() {
            if self.armed[i].started && !self.armed[i].ended {
                self.armed[i].ended = true;
                let f = self.armed[i].fault.clone();
                if !matches!(f.kind, RestartIo | RestartController | RestartTrajectory) {
                    self.finish_fault(&f, procs);
                }
            }
        }
        self.write_log();
    }
}

/// The process a kill, freeze or restart acts on (its row of the kinds table).
fn role_of(kind: FaultKind) -> Role {
    match kind.spec().process {
        Some(FaultProcess::Io) => Role::Io,
        Some(FaultProcess::Controller) => Role::Controller,
        Some(FaultProcess::Trajectory) => Role::Trajectory,
        None => unreachable!("`{}` acts on no process", kind.name()),
    }
}

fn pin_this_thread(cpu: usize) {
    // SAFETY: a zeroed cpu_set_t is valid; CPU_SET bounds-checks in libc's macro; pid 0 is this
    // thread.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
    }
}

/// Field 22 of `/proc/PID/stat` (start time in clock ticks): with the pid it names one process
/// even if the pid is reused later.
pub fn process_start_time(pid: i32) -> Option<u64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name (field 2) is in parentheses and may contain spaces: split after it.
    let rest = &stat[stat.rfind(')')? + 2..];
    rest.split_whitespace().nth(19)?.parse().ok()
}

/// Whether process `pid` started at `start_time` still exists (and is not a zombie).
pub fn process_alive(pid: i32, start_time: Option<u64>) -> bool {
    let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
        return false;
    };
    let Some(close) = stat.rfind(')') else {
        return false;
    };
    let state = stat[close + 2..].chars().next().unwrap_or('?');
    state != 'Z' && state != 'X' && (start_time.is_none() || process_start_time(pid) == start_time)
}
