//! The paper's robot (the embedded default launch file) through all three processes of the
//! runtime, in its own iceoryx2 namespace: one controller loop for X, Y and Z on the diagonal.
//!
//! Checks what the system did, never how fast. Whatever the host did: the run folder has every
//! axis's files (trace columns `<name>.<column>`, `moves_<name>.json`, per-axis figures and
//! report sections, `run.toml` of three axes, `budget.json` of every axis), every drive ends with
//! its power stage off, and nothing is left in shared memory. A run the host did not stall
//! keeps the motors within 0.5 mm of the straight line (a run whose X the host degraded to the
//! industrial loop is not held to it); a stalled one must have stopped safely
//! with its cause recorded, and the path check is reported as skipped, never passed silently.
//! A fault injected on Y stops every axis: Y faults, X and Z stop with it in the same cycle
//! (`machine_stop`). The physics of that stop is checked on the simulated clock by
//! `machine_runtime.rs`.

use flexaxis_tests::{read_json, report_skipped, TempDir};

use flexaxis::run::recorder::RecorderSummary;
use flexaxis::run::{self, Outcome, RunRequest};
use ipc_types::faults::{Fault, FaultKind, Reaction, Scenario};
use ipc_types::machine_config::LaunchFile;
use ipc_types::run::RunDescription;
use ipc_types::summary::{ControllerSummary, IoSummary, CONTROLLER_SUMMARY_FILE, IO_SUMMARY_FILE};
use serde_json::Value;
use std::path::{Path, PathBuf};

/// The embedded default (the robot) with the limits `runtime_move.rs` widens for the same
/// reason: this test is about the processes working together, not this host's latency.
fn robot() -> LaunchFile {
    let LaunchFile::Machine(mut f) = run::load_launch(None).unwrap() else {
        panic!("the embedded default launch file is the robot");
    };
    f.runtime.watchdog_ms = 100.0;
    f.runtime.sensor_stale_us = 50_000.0;
    f.budget.max_consecutive_misses = 100;
    LaunchFile::Machine(f)
}

fn run_once(dir: &Path, faults: Option<Scenario>) -> Outcome {
    let mut req = RunRequest::new(
        robot(),
        dir.to_path_buf(),
        PathBuf::from(env!("CARGO_BIN_EXE_flexaxis-under-test")),
    );
    req.cycles = Some(1);
    run::run_with_faults(req, faults).expect("the run starts and ends")
}

/// `events.jsonl`: every event with the axis it happened on.
fn events(dir: &Path) -> Vec<Value> {
    std::fs::read_to_string(dir.join("events.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// What every run must leave, whatever the host did.
fn check_the_run_folder(dir: &Path) {
    let report = std::fs::read_to_string(dir.join("report.md")).unwrap();
    assert!(
        report.contains("shared memory after the run: nothing left"),
        "{report}"
    );
    for section in [
        "## Axes",
        "## Path",
        "## Moves of axis `y`",
        "## Moves of axis `z`",
    ] {
        assert!(
            report.contains(section),
            "{section} missing from the report"
        );
    }
    for f in [
        "trace.csv",
        "moves.json",
        "moves_y.json",
        "moves_z.json",
        "positions.png",
        "y_positions.png",
        "z_positions.png",
        "path.png",
    ] {
        assert!(dir.join(f).exists(), "{f} missing");
    }
    let run = RunDescription::load(&dir.join(ipc_types::run::RUN_FILE)).unwrap();
    assert_eq!(run.names().collect::<Vec<_>>(), ["x", "y", "z"]);
    let budget = read_json(&dir.join("budget.json"));
    assert_eq!(budget["axes"].as_object().unwrap().len(), 3);
    assert_eq!(
        budget["accfb"], budget["axes"]["x"]["accfb"],
        "top level = first axis"
    );
    let text = std::fs::read_to_string(dir.join("trace.csv")).unwrap();
    let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    for c in ["x1", "y.x1", "z.x1", "y.axis_state", "z.loop_latency_ns"] {
        assert!(header.contains(&c), "trace column {c} missing");
    }
    // Every drive ends with its power stage off.
    let io = IoSummary::load(&dir.join(IO_SUMMARY_FILE)).unwrap();
    let names: Vec<&str> = io.drives().into_iter().map(|(n, _)| n).collect();
    assert_eq!(names, ["x", "y", "z"]);
    for (name, drive) in io.drives() {
        assert!(drive.torque_off, "drive {name}: {drive:?}");
    }
}

#[test]
fn the_default_launch_moves_the_robot_on_the_diagonal() {
    let mut attempts = Vec::new();
    for attempt in 0..3 {
        let dir = TempDir::new(&format!("robot-{attempt}"));
        let outcome = run_once(&dir.0, None);
        check_the_run_folder(&dir.0);
        let summary = RecorderSummary::load(&dir.0).unwrap();
        let path = summary.path_error.expect("a path's error on a machine run");
        let worst_loop = read_json(&dir.0.join("controller_latency.json"))
            .as_array()
            .unwrap()
            .iter()
            .find(|m| m["name"] == "loop")
            .and_then(|m| m["max"].as_u64())
            .unwrap_or(u64::MAX);
        let degraded = events(&dir.0).iter().any(|e| e["kind"] == "degraded");
        if outcome == Outcome::Completed {
            for f in ["moves.json", "moves_y.json", "moves_z.json"] {
                assert_eq!(
                    read_json(&dir.0.join(f)).as_array().unwrap().len(),
                    2,
                    "{f}"
                );
            }
            let max = path.max_m;
            // A host stall beyond acceleration feedback's budget hands X to the industrial
            // loop, whose path is not the one the bound is for.
            if !degraded {
                assert!(max < 0.5e-3, "motors {} mm off the line", max * 1e3);
                eprintln!("robot: motors within {:.4} mm of the line", max * 1e3);
                return;
            }
            attempts.push(format!(
                "completed, X degraded by a {:.1} ms loop latency (motors within {:.3} mm)",
                worst_loop as f64 * 1e-6,
                max * 1e3
            ));
            continue;
        }
        // A stall of the machine: every axis stopped safely and the cause was recorded.
        let kinds: Vec<String> = events(&dir.0)
            .iter()
            .filter_map(|e| e["kind"].as_str().map(String::from))
            .collect();
        assert!(
            kinds.iter().any(|k| matches!(
                k.as_str(),
                "sensor_stale"
                    | "drive_watchdog"
                    | "deadline_misses"
                    | "budget_max_exceeded"
                    | "budget_percentile_exceeded"
            )),
            "run ended with {outcome:?} without a timing event: {kinds:?}"
        );
        attempts.push(format!("{outcome:?}: {kinds:?}"));
    }
    report_skipped(
        Path::new(env!("CARGO_TARGET_TMPDIR")),
        "runtime_machine",
        "the motors within 0.5 mm of the straight line",
        &format!("every attempt saw a host stall: {attempts:?}"),
    );
}

#[test]
fn a_fault_on_y_stops_every_axis() {
    let scenario = Scenario {
        faults: vec![Fault {
            name: "y encoder jump".into(),
            kind: FaultKind::EncoderJump,
            at_s: 0.3,
            duration_s: 0.0,
            magnitude: 0.05,
            expect: Reaction::Fault,
            axis: Some("y".into()),
        }],
    };
    let mut attempts = Vec::new();
    for attempt in 0..3 {
        let dir = TempDir::new(&format!("robot-fault-{attempt}"));
        let outcome = run_once(&dir.0, Some(scenario.clone()));
        check_the_run_folder(&dir.0);
        assert!(
            matches!(outcome, Outcome::AxisFault(_)),
            "a fault on Y ends the run in a fault: {outcome:?}"
        );
        let ev = events(&dir.0);
        let of = |kind: &str, axis: &str| {
            ev.iter()
                .find(|e| e["kind"] == kind && e["axis"] == axis)
                .and_then(|e| e["cycle"].as_u64())
        };
        let Some(fault_cycle) = of("encoder_fault", "y") else {
            // The host stopped the machine before the fault's onset.
            let stopped = ev.iter().any(|e| e["kind"] == "controlled_stop");
            assert!(stopped, "neither Y's fault nor a stop: {ev:?}");
            attempts.push(format!("stopped before the onset: {outcome:?}"));
            continue;
        };
        let stops_before = ev.iter().any(|e| {
            e["kind"] == "controlled_stop" && e["cycle"].as_u64().is_some_and(|c| c < fault_cycle)
        });
        if stops_before {
            attempts.push("a host stall stopped the machine before Y's fault".into());
            continue;
        }
        assert_eq!(of("machine_stop", "x"), Some(fault_cycle), "{ev:?}");
        assert_eq!(of("machine_stop", "z"), Some(fault_cycle), "{ev:?}");
        let ctl = ControllerSummary::load(&dir.0.join(CONTROLLER_SUMMARY_FILE)).unwrap();
        assert_eq!(ctl.axes["y"].final_state, "fault");
        assert!(ctl.machine_stops >= 1);
        let report = std::fs::read_to_string(dir.0.join("report.md")).unwrap();
        assert!(report.contains("on axis `y`"), "the outcome names Y");
        return;
    }
    report_skipped(
        Path::new(env!("CARGO_TARGET_TMPDIR")),
        "runtime_machine",
        "X and Z stopping in the cycle of Y's fault",
        &format!("every attempt was stopped by the host first: {attempts:?}"),
    );
}
