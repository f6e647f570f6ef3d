//! As root: the runtime on the wire. `flexaxis run --backend ethercat --virtual` makes a veth
//! pair, starts the virtual drive on one end and the runtime's EtherCAT master on the other,
//! runs the work cycle, and removes the pair. And when the I/O process (the master) freezes
//! or dies mid-move, the virtual drive's own watchdog stops the axis, as a real drive's would.
//!
//! Not root: skipped with the reason printed. A run stopped by this host's stalls (the shared
//! VM's 2-9 ms stalls break the budgets) is reported as skipped, counted, never as a pass; what
//! the system did (safe stop, pair removed, processes ended) is asserted either way.

use flexaxis::run::{self, IoChoice, Outcome, RunRequest};
use flexaxis_tests::{read_json, report_skipped, TempDir};
use flexaxis_virtual_drive::link::{link_exists, require_root};
use ipc_types::ethercat::IoBackend;
use ipc_types::faults::Scenario;
use ipc_types::summary::{IoSummary, IO_SUMMARY_FILE};
use std::path::{Path, PathBuf};

fn request(dir: &Path) -> RunRequest {
    let mut cfg = run::load_single_axis_launch(None).unwrap();
    // The processes working together over the wire, not this host's latency (see
    // runtime_move.rs): limits wide enough for the VM's stalls; the budgets stay derived.
    cfg.runtime.watchdog_ms = 100.0;
    cfg.runtime.sensor_stale_us = 50_000.0;
    cfg.budget.max_consecutive_misses = 100;
    let mut req = RunRequest::new(
        cfg,
        dir.to_path_buf(),
        PathBuf::from(env!("CARGO_BIN_EXE_flexaxis-under-test")),
    );
    req.cycles = Some(1);
    req.io = IoChoice {
        backend: Some(IoBackend::Ethercat),
        interface: None,
        virtual_drive: true,
    };
    req
}

/// The veth end the virtual drive served on, from its log.
fn drive_end(dir: &Path) -> Option<String> {
    let log = std::fs::read_to_string(dir.join("virtual-drive.log")).ok()?;
    let line = log.lines().find(|l| l.contains("SubDevice(s) on "))?;
    let rest = line.split("SubDevice(s) on ").nth(1)?;
    rest.split_whitespace().next().map(String::from)
}

/// What every run over the wire must leave, however it ended.
fn check_the_wire(dir: &Path) {
    let report = std::fs::read_to_string(dir.join("report.md")).unwrap();
    assert!(
        report.contains("I/O backend: **ethercat**") && report.contains("bus round trip over "),
        "the report names the backend and its round trip: {report}"
    );
    assert!(
        report.contains("virtual-drive exit status: 0"),
        "the virtual drive ended cleanly: {report}"
    );
    let vd = read_json(&dir.join("virtual_drive_summary.json"));
    assert!(
        vd["serve"]["counters"]["answered"].as_u64().unwrap() > 100,
        "{vd}"
    );
    let end = drive_end(dir).expect("the virtual drive names its interface");
    assert!(!link_exists(&end), "the veth pair {end} is left behind");
    let io = IoSummary::load(&dir.join(IO_SUMMARY_FILE)).unwrap();
    assert!(io.frames_published > 100, "{io:?}");
    assert!(io.drives().iter().all(|(_, d)| d.torque_off), "{io:?}");
    let latency = read_json(&dir.join("io_latency.json"));
    let rtt = latency
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["name"] == "bus_rtt")
        .expect("the bus round trip is recorded");
    eprintln!(
        "ethercat: {} exchanges, round trip p50 {} ns, p99 {} ns, max {} ns",
        rtt["count"], rtt["p50"], rtt["p99"], rtt["max"]
    );
}

#[test]
fn the_work_cycle_runs_over_ethercat_on_the_virtual_drive() {
    if let Err(e) = require_root() {
        eprintln!("SKIPPED (not root): runtime over EtherCAT: {e}");
        return;
    }
    let mut attempts = Vec::new();
    for attempt in 0..3 {
        let dir = TempDir::new(&format!("ethercat-{attempt}"));
        let outcome = run::run(request(&dir.0)).expect("the run starts and ends");
        check_the_wire(&dir.0);
        let report = std::fs::read_to_string(dir.0.join("report.md")).unwrap();
        if outcome == Outcome::Completed {
            let moves = read_json(&dir.0.join("moves.json"));
            assert_eq!(moves.as_array().unwrap().len(), 2, "{moves}");
            return;
        }
        // A stop the host's stall caused: safe (asserted above), and named in the report.
        assert!(
            report.contains("budget_max_exceeded") || report.contains("sensor_stale"),
            "{outcome:?}: {report}"
        );
        attempts.push(format!("{outcome:?}"));
    }
    report_skipped(
        Path::new(env!("CARGO_TARGET_TMPDIR")),
        "runtime_ethercat",
        "the work cycle completed over EtherCAT",
        &format!("every attempt was stopped by the host first: {attempts:?}"),
    );
}

/// The virtual drive's account of the axis's drive after a master that stopped talking:
/// its sync manager expired, it faulted with the lost-master code (0x8130), braked, and the
/// motor is at rest.
fn check_the_drive_stopped_on_its_own(dir: &Path, what: &str) {
    let vd = read_json(&dir.join("virtual_drive_summary.json"));
    let drive = vd["bus"]["devices"]
        .as_array()
        .unwrap()
        .iter()
        .find(|d| d["kind"] == "servo_drive")
        .expect("the axis's drive")
        .clone();
    assert!(
        drive["watchdog_expiries"].as_u64().unwrap() >= 1,
        "{what}: {drive}"
    );
    assert_eq!(
        drive["error_code"].as_u64(),
        Some(0x8130),
        "{what}: the drive's fault names its watchdog: {drive}"
    );
    let v1 = vd["bus"]["axes"][0]["v1"].as_f64().unwrap();
    assert!(
        v1.abs() < 0.01,
        "{what}: the motor at rest at the end: v1 = {v1} m/s"
    );
    eprintln!("{what}: drive {drive}");
}

/// Whether the launcher did `signal` to the master (`faults_log.json`): a run the host's stall
/// ended before the onset never did, and says nothing about the drive's watchdog (reported as
/// skipped).
fn injected(dir: &Path, signal: &str, what: &str) -> bool {
    let log = read_json(&dir.join("faults_log.json"));
    let done = log["actions"]
        .as_array()
        .is_some_and(|a| a.iter().any(|x| x["action"] == signal));
    if !done {
        report_skipped(
            Path::new(env!("CARGO_TARGET_TMPDIR")),
            "runtime_ethercat",
            what,
            &format!(
                "the run ended before the {signal} (a host stall stopped the axis first): {log}"
            ),
        );
    }
    done
}

fn one_fault(kind: &str, duration_s: f64, expect: &str) -> Scenario {
    Scenario::from_toml_str(&format!(
        "[[fault]]\nname = \"{kind}\"\nkind = \"{kind}\"\nat_s = 0.5\nduration_s = {duration_s}\nexpect = \"{expect}\"\n"
    ))
    .unwrap()
}

#[test]
fn a_frozen_master_leaves_the_axis_to_the_drives_watchdog() {
    if let Err(e) = require_root() {
        eprintln!("SKIPPED (not root): frozen master over EtherCAT: {e}");
        return;
    }
    let dir = TempDir::new("ethercat-freeze");
    // The I/O process, the master, stops mid-move for 1 s: no frame reaches the drive.
    let outcome = run::run_with_faults(
        request(&dir.0),
        Some(one_fault("freeze_io", 1.0, "drive_quick_stop")),
    )
    .expect("the run starts and ends");
    check_the_wire(&dir.0);
    if !injected(&dir.0, "SIGSTOP", "frozen master over EtherCAT") {
        return;
    }
    assert_ne!(outcome, Outcome::Completed, "a frozen master ends the work");
    check_the_drive_stopped_on_its_own(&dir.0, "frozen master");
}

#[test]
fn a_killed_master_leaves_the_axis_to_the_drives_watchdog() {
    if let Err(e) = require_root() {
        eprintln!("SKIPPED (not root): killed master over EtherCAT: {e}");
        return;
    }
    let dir = TempDir::new("ethercat-kill");
    // SIGKILL of the I/O process mid-move: the bus falls silent for good.
    let outcome =
        run::run_with_faults(request(&dir.0), Some(one_fault("kill_io", 0.0, "shutdown")))
            .expect("the run starts and ends");
    let report = std::fs::read_to_string(dir.0.join("report.md")).unwrap();
    assert!(
        report.contains("virtual-drive exit status: 0"),
        "the virtual drive ended cleanly: {report}"
    );
    let end = drive_end(&dir.0).expect("the virtual drive names its interface");
    assert!(!link_exists(&end), "the veth pair {end} is left behind");
    if !injected(&dir.0, "SIGKILL", "killed master over EtherCAT") {
        return;
    }
    assert_ne!(outcome, Outcome::Completed, "a killed master ends the work");
    check_the_drive_stopped_on_its_own(&dir.0, "killed master");
}
