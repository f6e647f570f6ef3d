//! The real `flexaxis-io` binary in a fresh namespace, with this test as its controller: the
//! drive enables on commands, trips its watchdog when they stop, stays latched against
//! enable=1, is acknowledged by enable=0 and enables again; SIGTERM ends it with exit code 0,
//! its summary written and no iceoryx2 file left behind.
//!
//! Waits are bounded and generous (a loaded machine is slow, never wrong): nothing here asserts
//! a duration.

use flexaxis_rt::monotonic_ns;
use ipc_types::messages::{
    DriveCommand, DriveStatus, FaultFlags, LawCode, Limits, MachineCommand, MachineFrame,
    SensorFrame, SeqGate,
};
use ipc_types::services::{self, NamespaceGuard, Pub, Sub};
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

/// This test as the controller of the one-axis machine.
struct Controller {
    frames: Sub<MachineFrame>,
    commands: Pub<MachineCommand>,
    gate: SeqGate,
    limits: Vec<Limits>,
    last: Option<SensorFrame>,
    seq: u64,
}

impl Controller {
    fn send(&mut self, enable: bool) -> u64 {
        self.seq += 1;
        let (sensor_seq, sensor_t_ns) = self.last.map_or((0, 0), |f| (f.seq, f.t_ns));
        let t_ns = monotonic_ns();
        let mut cmd = MachineCommand::empty(self.seq, t_ns);
        cmd.axis_count = 1;
        cmd.axes[0] = DriveCommand::new(
            self.seq,
            t_ns,
            0.0,
            enable,
            LawCode::Accfb,
            sensor_seq,
            sensor_t_ns,
        );
        self.commands.send_copy(cmd).unwrap();
        self.seq
    }

    /// Receives frames (each must validate: fields in range, seq strictly increasing), sending
    /// a command with `send` about every millisecond if given, until `pred` holds for a frame
    /// or `timeout` passes. Returns that frame and every frame seen.
    fn run_until(
        &mut self,
        send: Option<bool>,
        timeout: Duration,
        mut pred: impl FnMut(&SensorFrame) -> bool,
    ) -> (Option<SensorFrame>, Vec<SensorFrame>) {
        let until = Instant::now() + timeout;
        let mut seen = Vec::new();
        while Instant::now() < until {
            if let Some(enable) = send {
                self.send(enable);
            }
            while let Some(s) = self.frames.receive().unwrap() {
                let m: MachineFrame = *s;
                if let Err(e) = self.gate.check_sample(&m, &self.limits) {
                    panic!("invalid frame {m:?}: {e}");
                }
                assert_eq!(m.axis_count, 1, "one axis");
                let f = m.axes[0];
                self.last = Some(f);
                seen.push(f);
                if pred(&f) {
                    return (Some(f), seen);
                }
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        (None, seen)
    }
}

fn status(f: &SensorFrame) -> DriveStatus {
    f.drive_status()
}

fn write_config(dir: &Path) -> PathBuf {
    let path = dir.join("config.toml");
    let text = format!("[runtime]\nwatchdog_ms = {WATCHDOG_MS}\n\n[runtime.io]\npriority = 0\n");
    let cfg = Config::from_toml_str(&text).unwrap();
    cfg.validate().unwrap();
    assert_eq!(cfg.runtime.io.cpu, None, "not pinned");
    std::fs::write(&path, cfg.to_toml_string()).unwrap();
    path
}

#[test]
fn watchdog_trips_latches_and_is_acknowledged() {
    let ns = NamespaceGuard::new("io_wd").unwrap();
    let run_dir = std::env::temp_dir().join(format!("flexaxis-io-test-{}", ns.namespace()));
    std::fs::create_dir_all(&run_dir).unwrap();
    let config = write_config(&run_dir);
    let stderr_log = run_dir.join("io_stderr.log");

    let child = Command::new(env!("CARGO_BIN_EXE_flexaxis-io"))
        .args(["--config", config.to_str().unwrap()])
        .args(["--namespace", ns.namespace()])
        .args(["--root", ns.root().to_str().unwrap()])
        .args(["--run-dir", run_dir.to_str().unwrap()])
        .args(["--epoch-ns", &monotonic_ns().to_string()])
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(&stderr_log).unwrap())
        .spawn()
        .unwrap();
    let mut guard = ChildGuard {
        child,
        stderr_log: stderr_log.clone(),
    };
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

    {
        let node = services::create_node(ns.config(), "test_controller").unwrap();
        let mut ctl = Controller {
            frames: services::subscriber(&services::sensor_service(&node).unwrap()).unwrap(),
            commands: services::publisher(&services::drive_command_service(&node).unwrap())
                .unwrap(),
            gate: SeqGate::new(),
            limits: vec![Limits::from_plant(&Config::default().plant.params())],
            last: None,
            seq: 0,
        };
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

    // SAFETY: kill with a pid of our own, not yet reaped child.
    assert_eq!(
        unsafe { libc::kill(guard.child.id() as libc::pid_t, libc::SIGTERM) },
        0
    );
    let exit = guard
        .wait_exit(Duration::from_secs(20))
        .expect("exits after SIGTERM");
    assert_eq!(exit.code(), Some(0), "exit code");

    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("io_summary.json")).unwrap())
            .unwrap();
    let n = |path: &[&str]| {
        path.iter()
            .fold(&summary, |v, k| &v[*k])
            .as_u64()
            .unwrap_or_else(|| panic!("{path:?} in {summary}"))
    };
    assert!(n(&["frames_published"]) > 0);
    assert_eq!(n(&["drive", "watchdog_trips"]), 1);
    assert_eq!(n(&["drive", "latch_clears"]), 1);
    assert!(
        n(&["commands", "ignored"]) >= 1,
        "the enable=1 commands reached the drive"
    );
    assert_eq!(n(&["commands", "rejected"]), 0);
    // The machine's view of the one axis: the same drive under its name.
    assert_eq!(
        summary["axes"]["x"]["drive"]["watchdog_trips"],
        summary["drive"]["watchdog_trips"]
    );
    assert_eq!(summary["axes"]["x"]["final_plant"], summary["final_plant"]);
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
    eprintln!("io_summary.json: {summary:#}\nio_latency.json: {latency}");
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
