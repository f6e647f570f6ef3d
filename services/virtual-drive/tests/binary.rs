//! The `flexaxis-virtual-drive` process: it names a run description it cannot load and exits
//! non-zero; as root it serves a run on a veth end until SIGTERM, exits 0 and writes its
//! summary (not root: skipped with the reason printed).

mod common;

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::robot_run;
use flexaxis_io::ethercat::session::{Session, SessionConfig, Transport};
use flexaxis_virtual_drive::link::{require_root, VethPair};
use flexaxis_virtual_drive::process::SUMMARY_FILE;

const BINARY: &str = env!("CARGO_BIN_EXE_flexaxis-virtual-drive");

/// A fresh folder under the system's temporary one, removed on drop.
struct TempDir(std::path::PathBuf);

impl TempDir {
    fn new(tag: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("fx-vdrive-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Self(dir)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

#[test]
fn a_run_description_it_cannot_load_is_named_and_the_exit_is_non_zero() {
    let out = Command::new(BINARY)
        .args(["--interface", "lo", "--config", "/nonexistent/fx/run.toml"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("/nonexistent/fx/run.toml"), "{stderr}");
}

#[test]
fn the_process_serves_until_sigterm_and_writes_its_summary() {
    if let Err(e) = require_root() {
        eprintln!("SKIPPED (not root): the virtual drive process over veth: {e}");
        return;
    }
    let pair = VethPair::create().unwrap();
    let dir = TempDir::new("binary");
    let config = dir.0.join("run.toml");
    robot_run(pair.master()).save(&config).unwrap();
    let mut child = Command::new(BINARY)
        .args(["--interface", pair.drive(), "--config"])
        .arg(&config)
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    // The process is up once a master finds its devices.
    let start = Instant::now();
    let session = loop {
        match Session::open(SessionConfig {
            interface: pair.master().to_string(),
            transport: Transport::RawSocket,
            watchdog: None,
            pdu_timeout: Duration::from_millis(50),
            pdu_retries: 2,
            setups: Vec::new(),
        }) {
            Ok(session) => break session,
            Err(e) if start.elapsed() < Duration::from_secs(10) => {
                eprintln!("not up yet: {e}");
                std::thread::sleep(Duration::from_millis(200));
            }
            Err(e) => {
                let _ = child.kill();
                panic!("the virtual drive never answered: {e}");
            }
        }
    };
    assert_eq!(session.subdevices().len(), 6);
    for _ in 0..10 {
        session.exchange().unwrap();
    }
    session.close().unwrap();
    // SAFETY: the pid of our own child, which has not been waited for yet.
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGTERM) }, 0);
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if start.elapsed() > Duration::from_secs(30) {
            let _ = child.kill();
            panic!("the virtual drive did not end on SIGTERM");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(status.success(), "{status}");
    let text = std::fs::read_to_string(dir.0.join(SUMMARY_FILE)).unwrap();
    let summary: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert!(summary["serve"]["counters"]["answered"].as_u64().unwrap() > 10);
    assert_eq!(summary["serve"]["interface"], pair.drive());
    let devices = summary["bus"]["devices"].as_array().unwrap();
    assert_eq!(devices.len(), 6);
    assert!(
        devices.iter().all(|d| d["al_state"] == "Init"),
        "{devices:?}"
    );
    assert_eq!(devices[2]["kind"], "servo_drive");
    assert_eq!(devices[2]["axis"], 1);
}
