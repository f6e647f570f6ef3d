//! The structured logs of a real run: `flexaxis run` (one work cycle of the default robot) as
//! its own program, so each of its processes installs its logging as in use.
//!
//! Checked: every process (launcher, io, controller, trajectory) leaves `<process>.log.jsonl`
//! in the run folder, every line of which is one JSON object with `timestamp`, `level`,
//! `target`, its `process` and `fields.message`; the I/O process logs its start at INFO; its
//! stderr (`io.log`) is the human-readable console, not JSON. A second run with
//! `FLEXAXIS_LOG=warn` (and `RUST_LOG=info`, which it overrides) writes no INFO line anywhere.
//! Each run has its own iceoryx2 namespace (`flexaxis run` makes one). These checks hold
//! however the run ends (a host stall that stops the axis logs warnings, never fewer files), so
//! nothing here is skipped on a stalled host.

use flexaxis_tests::TempDir;
use serde_json::Value;
use std::path::Path;
use std::process::{Command, Stdio};

const PROCESSES: [&str; 4] = ["launcher", "io", "controller", "trajectory"];

/// Runs one work cycle into `dir` with the given `FLEXAXIS_LOG` / `RUST_LOG`; returns the
/// launcher's stderr.
fn run_with(dir: &Path, flexaxis_log: Option<&str>, rust_log: Option<&str>) -> String {
    let mut command = Command::new(env!("CARGO_BIN_EXE_flexaxis-under-test"));
    command
        .args([
            "run", "--cycles", "1", "--timing", "tolerant", "--quiet", "--out",
        ])
        .arg(dir)
        .env_remove("FLEXAXIS_LOG")
        .env_remove("RUST_LOG")
        .stdin(Stdio::null());
    if let Some(v) = flexaxis_log {
        command.env("FLEXAXIS_LOG", v);
    }
    if let Some(v) = rust_log {
        command.env("RUST_LOG", v);
    }
    let out = command.output().expect("start flexaxis run");
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(
        dir.join("report.md").is_file(),
        "the run wrote no report (exit {:?}); stderr:\n{stderr}",
        out.status.code()
    );
    stderr
}

/// The lines of `dir/<process>.log.jsonl`, each checked for the layout.
fn json_lines(dir: &Path, process: &str) -> Vec<Value> {
    let path = dir.join(format!("{process}.log.jsonl"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.lines()
        .map(|line| {
            let v: Value = serde_json::from_str(line)
                .unwrap_or_else(|e| panic!("{}: not JSON ({e}): {line}", path.display()));
            assert!(v["timestamp"].is_string(), "{line}");
            assert!(v["monotonic_ns"].is_u64(), "{line}");
            assert!(
                ["TRACE", "DEBUG", "INFO", "WARN", "ERROR"]
                    .contains(&v["level"].as_str().unwrap_or("")),
                "{line}"
            );
            assert!(v["target"].is_string(), "{line}");
            assert_eq!(v["process"], process, "{line}");
            assert!(v["fields"]["message"].is_string(), "{line}");
            v
        })
        .collect()
}

#[test]
fn every_process_logs_json_lines_in_the_run_folder_at_the_level_asked() {
    let tmp = TempDir::new("logs");

    let default = tmp.0.join("default");
    let stderr = run_with(&default, None, None);
    for process in PROCESSES {
        let lines = json_lines(&default, process);
        assert!(
            !lines.is_empty(),
            "{process}.log.jsonl is empty; stderr:\n{stderr}"
        );
    }
    let io = json_lines(&default, "io");
    let started = io
        .iter()
        .find(|v| v["fields"]["message"] == "started")
        .unwrap_or_else(|| panic!("the I/O process did not log its start: {io:?}"));
    assert_eq!(started["level"], "INFO");
    assert_eq!(started["target"], "flexaxis_io::process");
    assert!(started["fields"]["pid"].is_u64(), "{started}");
    let launcher = json_lines(&default, "launcher");
    assert!(
        launcher
            .iter()
            .any(|v| v["fields"]["message"] == "run ended" && v["fields"]["outcome"].is_string()),
        "the launcher logged no end of the run: {launcher:?}"
    );
    let console = std::fs::read_to_string(default.join("io.log")).unwrap();
    assert!(
        console
            .lines()
            .any(|l| l.contains(" INFO ") && l.contains("started")),
        "io.log has no human-readable start line:\n{console}"
    );
    assert!(
        console.lines().all(|l| !l.starts_with('{')),
        "io.log is the console, not JSON:\n{console}"
    );

    let quiet = tmp.0.join("warn");
    let stderr = run_with(&quiet, Some("warn"), Some("info"));
    for process in PROCESSES {
        for v in json_lines(&quiet, process) {
            assert!(
                v["level"] == "WARN" || v["level"] == "ERROR",
                "{process} wrote a line below WARN with FLEXAXIS_LOG=warn: {v}"
            );
        }
    }
    let console = std::fs::read_to_string(quiet.join("io.log")).unwrap();
    assert!(
        !console.contains(" INFO "),
        "io.log has INFO lines with FLEXAXIS_LOG=warn:\n{console}"
    );
    assert!(
        !stderr.contains(" INFO "),
        "the launcher's console has INFO lines with FLEXAXIS_LOG=warn:\n{stderr}"
    );
}
