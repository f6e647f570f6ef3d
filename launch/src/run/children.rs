//! Starting, watching and stopping the runtime's processes.
//!
//! Each process is the `flexaxis` executable itself run as `flexaxis proc NAME ARGS`, so the
//! launcher needs no other binary beside it. A child writes `READY` on stdout once set up; its
//! stderr (its human-readable log) goes to `RUN_DIR/NAME.log`, and it writes its JSON-lines
//! log `RUN_DIR/NAME.log.jsonl` itself. Children run in their own process group (a terminal's
//! Ctrl-C goes to the launcher alone) and take SIGINT/SIGTERM only from the launcher while it
//! lives (`flexaxis_rt::process::install_stop_handlers`); they get `PR_SET_PDEATHSIG` (they die
//! with the launcher) and are always reaped, so no dead child looks alive to iceoryx2.

use anyhow::{bail, Context};
use flexaxis_rt::process::ProcessArgs;
use std::io::{BufRead, BufReader};
use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// The three processes, in start order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    Io,
    Controller,
    Trajectory,
    /// The other end of the EtherCAT cable (`flexaxis run --virtual`), run as
    /// `flexaxis virtual-drive`, not as a `proc`.
    VirtualDrive,
    /// The Zenoh bridge (`flexaxis run --zenoh`), started after the others.
    Bridge,
}

impl Role {
    pub const START_ORDER: [Role; 3] = [Role::Io, Role::Controller, Role::Trajectory];

    pub fn name(self) -> &'static str {
        match self {
            Role::Io => "io",
            Role::Controller => "controller",
            Role::Trajectory => "trajectory",
            Role::VirtualDrive => "virtual-drive",
            Role::Bridge => "bridge",
        }
    }

    pub fn from_name(name: &str) -> Option<Role> {
        Self::START_ORDER
            .into_iter()
            .chain([Role::Bridge])
            .find(|r| r.name() == name)
    }

    /// Runs the process's main in this process (the hidden `flexaxis proc NAME` command).
    pub fn run(self, args: ProcessArgs) -> std::process::ExitCode {
        match self {
            Role::Io => flexaxis_io::process::run(args),
            Role::Controller => flexaxis_controller::process::run(args),
            Role::Trajectory => flexaxis_trajectory::process::run(args),
            Role::Bridge => flexaxis_bridge::process::run(args),
            Role::VirtualDrive => {
                tracing::error!("the virtual drive runs as `flexaxis virtual-drive`");
                std::process::ExitCode::from(2)
            }
        }
    }
}

/// A started child.
pub struct ChildProcess {
    pub role: Role,
    pub child: Child,
    pub exited: Option<ExitStatus>,
}

impl ChildProcess {
    pub fn pid(&self) -> i32 {
        self.child.id() as i32
    }

    /// Checks, without blocking, whether it has exited (and reaps it).
    pub fn poll(&mut self) -> Option<ExitStatus> {
        if self.exited.is_none() {
            if let Ok(Some(status)) = self.child.try_wait() {
                self.exited = Some(status);
            }
        }
        self.exited
    }

    pub fn signal(&self, sig: libc::c_int) {
        if self.exited.is_none() {
            // SAFETY: kill on our own unreaped child's pid, which cannot be reused before reaping.
            unsafe {
                libc::kill(self.pid(), sig);
            }
        }
    }

    /// SIGTERM, wait up to `grace`, then SIGKILL; always reaps.
    pub fn stop(&mut self, grace: Duration) -> ExitStatus {
        if let Some(s) = self.poll() {
            return s;
        }
        self.signal(libc::SIGTERM);
        let deadline = Instant::now() + grace;
        while Instant::now() < deadline {
            if let Some(s) = self.poll() {
                return s;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let _ = self.child.kill();
        let status = self.child.wait().expect("wait on a killed child");
        self.exited = Some(status);
        status
    }
}

impl Drop for ChildProcess {
    fn drop(&mut self) {
        if self.poll().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Starts `role` and waits (bounded) for its `READY` line.
/// `exe` is a program with the `proc` subcommand (normally the running `flexaxis` itself).
pub fn spawn(
    exe: &Path,
    role: Role,
    args: &ProcessArgs,
    run_dir: &Path,
    ready_timeout: Duration,
) -> anyhow::Result<ChildProcess> {
    let mut argv = vec!["proc".to_string(), role.name().to_string()];
    argv.extend(args.to_args());
    spawn_argv(exe, role, &argv, run_dir, ready_timeout)
}

/// `flexaxis virtual-drive --interface IF --run RUN.toml --run-dir DIR --parent PID`, ready
/// once it serves on `interface`.
pub fn spawn_virtual_drive(
    exe: &Path,
    drive: &VirtualDriveSpawn,
    ready_timeout: Duration,
) -> anyhow::Result<ChildProcess> {
    let mut argv = vec![
        "virtual-drive".to_string(),
        "--interface".into(),
        drive.interface.into(),
        "--run".into(),
        drive.run_file.display().to_string(),
        "--run-dir".into(),
        drive.run_dir.display().to_string(),
        "--parent".into(),
        std::process::id().to_string(),
        "--epoch-ns".into(),
        drive.epoch_ns.to_string(),
    ];
    if let Some(f) = drive.faults {
        argv.extend(["--faults".to_string(), f.display().to_string()]);
    }
    spawn_argv(exe, Role::VirtualDrive, &argv, drive.run_dir, ready_timeout)
}

/// What the launcher hands the virtual drive of a run.
#[derive(Debug, Clone, Copy)]
pub struct VirtualDriveSpawn<'a> {
    /// The veth end it answers on.
    pub interface: &'a str,
    /// The run description (`run.toml`).
    pub run_file: &'a Path,
    pub run_dir: &'a Path,
    /// The fault scenario, whose wire faults it throws.
    pub faults: Option<&'a Path>,
    /// The run's epoch, CLOCK_MONOTONIC ns (its summary's times are since then).
    pub epoch_ns: u64,
}

fn spawn_argv(
    exe: &Path,
    role: Role,
    argv: &[String],
    run_dir: &Path,
    ready_timeout: Duration,
) -> anyhow::Result<ChildProcess> {
    let log_path = run_dir.join(format!("{}.log", role.name()));
    let log = std::fs::File::create(&log_path)
        .with_context(|| format!("creating {}", log_path.display()))?;
    // Its own process group: a terminal's Ctrl-C (SIGINT to the foreground group) reaches the
    // launcher only, which stops the axis in order before it stops the processes.
    let mut child = Command::new(exe)
        .process_group(0)
        .args(argv)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::from(log))
        .spawn()
        .with_context(|| format!("starting the {} process", role.name()))?;
    let stdout = child.stdout.take().expect("piped stdout");
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let mut lines = BufReader::new(stdout).lines();
        let ready = lines
            .by_ref()
            .any(|l| l.map(|l| l.trim() == "READY").unwrap_or(false));
        let _ = tx.send(ready);
        // Keep draining so the child never blocks on a full pipe.
        for _ in lines {}
    });
    let mut process = ChildProcess {
        role,
        child,
        exited: None,
    };
    let deadline = Instant::now() + ready_timeout;
    loop {
        match rx.recv_timeout(Duration::from_millis(50)) {
            Ok(true) => return Ok(process),
            Ok(false) | Err(mpsc::RecvTimeoutError::Disconnected) => {
                let status = process.stop(Duration::from_millis(500));
                bail!(
                    "the {} process exited before it was ready ({status}); see {}",
                    role.name(),
                    log_path.display()
                );
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {
                if let Some(status) = process.poll() {
                    bail!(
                        "the {} process exited before it was ready ({status}); see {}",
                        role.name(),
                        log_path.display()
                    );
                }
                if Instant::now() > deadline {
                    process.stop(Duration::from_millis(500));
                    bail!(
                        "the {} process was not ready within {:?}; see {}",
                        role.name(),
                        ready_timeout,
                        log_path.display()
                    );
                }
            }
        }
    }
}
