//! The real `flexaxis-io` binary in a fresh namespace, started on a run description
//! (`run.toml`) as the launcher starts it, with this test as its controller: the drive enables
//! on commands, trips its watchdog when they stop, stays latched against enable=1, is
//! acknowledged by enable=0 and enables again; SIGTERM ends it with exit code 0, its summary
//! written and no iceoryx2 file left behind. And the three axes of `launch/robot.toml`: every
//! frame carries every axis, one axis disabled leaves the others enabled, and the summary and
//! the drive records name the axes.
//!
//! Waits are bounded and generous (a loaded machine is slow, never wrong): nothing here asserts
//! a duration.

use flexaxis_rt::monotonic_ns;
use ipc_types::budget::BudgetLimits;
use ipc_types::config::ProcessSection;
use ipc_types::machine_config::MachineConfig;
use ipc_types::messages::{
    DriveCommand, DriveStatus, FaultFlags, LawCode, Limits, MachineCommand, MachineFrame,
    SensorFrame, SeqGate,
};
use ipc_types::run::RunDescription;
use ipc_types::services::{self, NamespaceGuard, Pub, Sub};
use ipc_types::summary::IoSummary;
use ipc_types::Config;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// Long enough that a stalled test thread does not trip it by accident.
const WATCHDOG_MS: f64 = 500.0;

/// Kills and reaps the child whatever happens; shows its stderr if the test failed.
struct ChildGuard {
    child: Child,
    stderr_log: PathBuf,
}

impl ChildGuard {
    fn wait_exit(&mut self, timeout: Duration) -> Option<ExitStatus> {
        let until = Instant::now() + timeout;
        while Instant::now() < until {
            if let Some(s) = self.child.try_wait().unwrap() {
                return Some(s);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        None
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if self.child.try_wait().ok().flatten().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
        if std::thread::panicking() {
            let log = std::fs::read_to_string(&self.stderr_log).unwrap_or_default();
            eprintln!("---- flexaxis-io stderr ----\n{log}");
        }
    }
}

/// This test as the controller of the machine (one frame and one command container per
/// cycle for all its axes).
struct Controller {
    frames: Sub<MachineFrame>,
    commands: Pub<MachineCommand>,
    gate: SeqGate,
    limits: Vec<Limits>,
    last: Option<MachineFrame>,
    seq: u64,
}

impl Controller {
    fn new(node: &services::IpcNode, limits: Vec<Limits>) -> Self {
        Controller {
            frames: services::subscriber(&services::sensor_service(node).unwrap()).unwrap(),
            commands: services::publisher(&services::drive_command_service(node).unwrap()).unwrap(),
            gate: SeqGate::new(),
            limits,
            last: None,
            seq: 0,
        }
    }

    /// One container: force 0 on every axis, `enable(axis)`.
    fn send_each(&mut self, enable: &dyn Fn(usize) -> bool) -> u64 {
        self.seq += 1;
        let t_ns = monotonic_ns();
        let n = self.limits.len();
        let mut cmd = MachineCommand::empty(self.seq, t_ns);
        cmd.axis_count = n as u32;
        for i in 0..n {
            let (sensor_seq, sensor_t_ns) = self
                .last
                .map_or((0, 0), |m| (m.axes[i].seq, m.axes[i].t_ns));
            cmd.axes[i] = DriveCommand::new(
                self.seq,
                t_ns,
                0.0,
                enable(i),
                LawCode::Accfb,
                sensor_seq,
                sensor_t_ns,
            );
        }
        self.commands.send_copy(cmd).unwrap();
        self.seq
    }

    /// Receives frames (each must validate: every axis's fields in range, one seq strictly
    /// increasing), sending a container with `send` about every millisecond if given, until
    /// `pred` holds for a frame or `timeout` passes. Returns that frame and every frame seen.
    fn run_until_machine(
        &mut self,
        send: Option<&dyn Fn(usize) -> bool>,
        timeout: Duration,
        mut pred: impl FnMut(&MachineFrame) -> bool,
    ) -> (Option<MachineFrame>, Vec<MachineFrame>) {
        let until = Instant::now() + timeout;
        let mut seen = Vec::new();
        while Instant::now() < until {
            if let Some(enable) = send {
                self.send_each(enable);
            }
            while let Some(s) = self.frames.receive().unwrap() {
                let m: MachineFrame = *s;
                if let Err(e) = self.gate.check_sample(&m, &self.limits) {
                    panic!("invalid frame {m:?}: {e}");
                }
                self.last = Some(m);
                seen.push(m);
                if pred(&m) {
                    return (Some(m), seen);
                }
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        (None, seen)
    }

    /// [`Controller::run_until_machine`] on the first axis's frame, the same enable for all.
    fn run_until(
        &mut self,
        send: Option<bool>,
        timeout: Duration,
        mut pred: impl FnMut(&SensorFrame) -> bool,
    ) -> (Option<SensorFrame>, Vec<SensorFrame>) {
        let (f, seen) = match send {
            Some(e) => self.run_until_machine(Some(&move |_| e), timeout, |m| pred(&m.axes[0])),
            None => self.run_until_machine(None, timeout, |m| pred(&m.axes[0])),
        };
        (
            f.map(|m| m.axes[0]),
            seen.iter().map(|m| m.axes[0]).collect(),
        )
    }
}

fn status(f: &SensorFrame) -> DriveStatus {
    f.drive_status()
}

/// The run description of `cfg` in `dir` (as the launcher writes it), the I/O process
/// unpinned at normal priority with a long watchdog.
fn write_run(dir: &Path, mut cfg: MachineConfig) -> (PathBuf, RunDescription) {
    cfg.runtime.watchdog_ms = WATCHDOG_MS;
    cfg.runtime.io = ProcessSection {
        cpu: None,
        priority: 0,
    };
    let budgets: Vec<_> = cfg
        .machine
        .axes
        .iter()
        .map(|_| BudgetLimits::from_margins(Some(2.7e-3), Some(13e-3), 2.0))
        .collect();
    let run = RunDescription::new(&cfg, &budgets).unwrap();
    let path = dir.join(ipc_types::run::RUN_FILE);
    run.save(&path).unwrap();
    (path, run)
}

/// The single-axis configuration's run.
fn single_run(dir: &Path) -> (PathBuf, RunDescription) {
    let cfg = Config::from_toml_str("[runtime.io]\npriority = 0\n").unwrap();
    cfg.validate().unwrap();
    assert_eq!(cfg.runtime.io.cpu, None, "not pinned");
    write_run(dir, MachineConfig::from_single(&cfg))
}

/// Starts `flexaxis-io` on the run description `run_path` and waits for READY.
fn start(ns: &NamespaceGuard, run_dir: &Path, run_path: &Path) -> ChildGuard {
    let stderr_log = run_dir.join("io_stderr.log");
    let child = Command::new(env!("CARGO_BIN_EXE_flexaxis-io"))
        .args(["--config", run_path.to_str().unwrap()])
        .args(["--namespace", ns.namespace()])
        .args(["--root", ns.root().to_str().unwrap()])
        .args(["--run-dir", run_dir.to_str().unwrap()])
        .args(["--epoch-ns", &monotonic_ns().to_string()])
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(&stderr_log).unwrap())
        .spawn()
        .unwrap();
    let mut guard = ChildGuard { child, stderr_log };
    let stdout = guard.child.stdout.take().unwrap();
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let ready = rx.recv_timeout(Duration::from_secs(20));
    assert_eq!(ready.as_deref(), Ok("READY"), "READY on stdout");
    guard
}

/// SIGTERM, exit 0, and the summary it wrote.
fn stop(guard: &mut ChildGuard, run_dir: &Path) -> IoSummary {
    // SAFETY: kill with a pid of our own, not yet reaped child.
    assert_eq!(
        unsafe { libc::kill(guard.child.id() as libc::pid_t, libc::SIGTERM) },
        0
    );
    let exit = guard
        .wait_exit(Duration::from_secs(20))
        .expect("exits after SIGTERM");
    assert_eq!(exit.code(), Some(0), "exit code");
    IoSummary::load(&run_dir.join(ipc_types::summary::IO_SUMMARY_FILE)).unwrap()
}

#[test]
fn watchdog_trips_latches_and_is_acknowledged() {
    let ns = NamespaceGuard::new("io_wd").unwrap();
    let run_dir = std::env::temp_dir().join(format!("flexaxis-io-test-{}", ns.namespace()));
    std::fs::create_dir_all(&run_dir).unwrap();
    let (run_path, run) = single_run(&run_dir);
    let mut guard = start(&ns, &run_dir, &run_path);
    let stderr_log = guard.stderr_log.clone();

    {
        let node = services::create_node(ns.config(), "test_controller").unwrap();
        assert_eq!(
            run.limits(),
            vec![Limits::from_plant(&Config::default().plant.params())]
        );
        let mut ctl = Controller::new(&node, run.limits());
        let long = Duration::from_secs(10);
        let bound = Duration::from_secs(2) + Duration::from_secs_f64(WATCHDOG_MS * 1e-3);

        // 1. Enabled commands with force 0: the drive follows them.
        let (f, seen) = ctl.run_until(Some(true), long, |f| {
            status(f).contains(DriveStatus::ENABLED) && f.last_cmd_seq > 0
        });
        let f = f.expect("an ENABLED frame");
        assert_eq!(f.applied_force, 0.0);
        assert!(seen.windows(2).all(|w| w[1].seq > w[0].seq));
        let (_, seen) = ctl.run_until(Some(true), Duration::from_millis(200), |_| false);
        assert!(!seen.is_empty(), "frames keep coming");
        assert!(
            seen.iter()
                .all(|f| status(f).contains(DriveStatus::ENABLED)),
            "stays enabled while commanded"
        );

        // 2. Silence: the watchdog trips, then torque off, latched.
        let (f, _) = ctl.run_until(None, bound, |f| {
            status(f).contains(DriveStatus::WATCHDOG_TRIPPED)
        });
        let f = f.expect("WATCHDOG_TRIPPED within the bound");
        assert!(!status(&f).contains(DriveStatus::ENABLED));
        assert!(f.fault().contains(FaultFlags::COMMAND_TIMEOUT));
        let (f, _) = ctl.run_until(None, bound, |f| {
            status(f).contains(DriveStatus::TORQUE_OFF | DriveStatus::WATCHDOG_TRIPPED)
        });
        assert!(f.is_some(), "TORQUE_OFF after the trip");

        // 3. The controller wakes up and sends enable=1: ignored, still latched.
        let (_, seen) = ctl.run_until(Some(true), Duration::from_millis(150), |_| false);
        assert!(!seen.is_empty());
        for f in &seen {
            let s = status(f);
            assert!(
                s.contains(DriveStatus::TORQUE_OFF | DriveStatus::WATCHDOG_TRIPPED)
                    && !s.contains(DriveStatus::ENABLED),
                "latched drive must ignore enable=1: {f:?}"
            );
        }

        // 4. enable=0 acknowledges: Disabled, fault cleared.
        let (f, _) = ctl.run_until(Some(false), bound, |f| {
            let s = status(f);
            s.contains(DriveStatus::TORQUE_OFF) && !s.contains(DriveStatus::WATCHDOG_TRIPPED)
        });
        let f = f.expect("Disabled after enable=0");
        assert_eq!(f.fault, 0);

        // 5. enable=1 enables again.
        let (f, _) = ctl.run_until(Some(true), bound, |f| {
            status(f).contains(DriveStatus::ENABLED)
        });
        assert!(f.is_some(), "ENABLED again after the acknowledgement");
        assert_eq!(ctl.gate.rejects.total(), 0, "every frame valid");
    }

    let summary = stop(&mut guard, &run_dir);
    assert!(summary.frames_published > 0);
    assert_eq!(summary.drive.watchdog_trips, 1);
    assert_eq!(summary.drive.latch_clears, 1);
    assert!(
        summary.commands.ignored >= 1,
        "the enable=1 commands reached the drive"
    );
    assert_eq!(summary.commands.rejected, 0);
    // The machine's view of the one axis: the same drive under its name.
    assert_eq!(summary.axes["x"].drive, summary.drive);
    assert_eq!(summary.axes["x"].final_plant, summary.final_plant);
    // The drive's transitions, each naming its axis.
    let records = flexaxis_io::records::read_drive_transitions(&run_dir);
    let names: Vec<&str> = records.iter().map(|r| r.transition.as_str()).collect();
    assert!(
        names.contains(&"watchdog_tripped") && names.contains(&"latch_cleared"),
        "{names:?}"
    );
    assert!(records.iter().all(|r| r.axis == "x"), "{records:?}");
    assert!(run_dir.join("io_preflight.json").exists());
    let latency = std::fs::read_to_string(run_dir.join("io_latency.json")).unwrap();
    eprintln!("io_summary.json: {summary:#?}\nio_latency.json: {latency}");
    eprintln!(
        "---- flexaxis-io stderr ----\n{}",
        std::fs::read_to_string(&stderr_log).unwrap_or_default()
    );

    drop(guard);
    assert_eq!(
        services::remove_namespace(ns.config(), ns.namespace(), ns.root()),
        Vec::<PathBuf>::new(),
        "files left by the namespace"
    );
    std::fs::remove_dir_all(&run_dir).unwrap();
}

#[test]
fn a_machine_run_serves_every_axis_with_its_own_drive() {
    let ns = NamespaceGuard::new("io_m3").unwrap();
    let run_dir = std::env::temp_dir().join(format!("flexaxis-io-test-{}", ns.namespace()));
    std::fs::create_dir_all(&run_dir).unwrap();
    let robot =
        MachineConfig::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../../launch/robot.toml"))
            .unwrap();
    let (run_path, run) = write_run(&run_dir, robot);
    assert_eq!(run.axis_count(), 3);
    let mut guard = start(&ns, &run_dir, &run_path);
    const Y: usize = 1;
    {
        let node = services::create_node(ns.config(), "test_controller").unwrap();
        let mut ctl = Controller::new(&node, run.limits());
        let long = Duration::from_secs(10);
        let enabled =
            |m: &MachineFrame, i: usize| m.axes[i].drive_status().contains(DriveStatus::ENABLED);

        // Every axis enabled; each frame holds the three at one instant (validated against each
        // axis's own limits by the controller's gate).
        let (m, seen) =
            ctl.run_until_machine(Some(&|_| true), long, |m| (0..3).all(|i| enabled(m, i)));
        let m = m.expect("every axis ENABLED");
        assert_eq!(m.axis_count, 3);
        assert!(seen.iter().all(|f| f.axis_count == 3));

        // Y alone disabled: Y's drive goes to torque off, X and Z stay enabled.
        let not_y = |i: usize| i != Y;
        let (m, _) = ctl.run_until_machine(Some(&not_y), long, |m| {
            m.axes[Y].drive_status().contains(DriveStatus::TORQUE_OFF)
        });
        let m = m.expect("Y disabled");
        assert!(enabled(&m, 0) && enabled(&m, 2), "{m:?}");
        let (_, seen) = ctl.run_until_machine(Some(&not_y), Duration::from_millis(100), |_| false);
        assert!(!seen.is_empty());
        assert!(seen
            .iter()
            .all(|m| enabled(m, 0) && !enabled(m, Y) && enabled(m, 2)));
        assert_eq!(ctl.gate.rejects.total(), 0, "every frame valid");
    }
    let summary = stop(&mut guard, &run_dir);
    // Shut down with X and Z enabled: their drives' own quick stops ended them in Disabled.
    for name in ["x", "y", "z"] {
        assert_eq!(
            summary.axes[name].drive.state, "disabled",
            "{name}: {summary:#?}"
        );
        assert_eq!(summary.axes[name].drive.watchdog_trips, 0);
    }
    assert_eq!(summary.axes["y"].drive.quick_stops, 1);
    assert_eq!(summary.drive, summary.axes["x"].drive);
    assert_eq!(summary.commands.rejected, 0);
    let records = flexaxis_io::records::read_drive_transitions(&run_dir);
    let of = |axis: &str| {
        records
            .iter()
            .filter(|r| r.axis == axis)
            .map(|r| r.transition.as_str())
            .collect::<Vec<_>>()
    };
    assert_eq!(
        of("y"),
        ["enabled", "quick_stop", "disabled"],
        "{records:?}"
    );
    assert_eq!(
        of("x"),
        ["enabled", "quick_stop", "disabled"],
        "{records:?}"
    );
    assert_eq!(
        of("z"),
        ["enabled", "quick_stop", "disabled"],
        "{records:?}"
    );

    drop(guard);
    assert_eq!(
        services::remove_namespace(ns.config(), ns.namespace(), ns.root()),
        Vec::<PathBuf>::new(),
        "files left by the namespace"
    );
    std::fs::remove_dir_all(&run_dir).unwrap();
}
