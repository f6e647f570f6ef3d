//! `run.mcap` read by a second, independent MCAP implementation: the Python `mcap` package
//! (`launch/tests/mcap_check.py`) opens a file the recorder's writer made from a synthetic
//! stream of two axes and checks its channels, the message count of each (the counts this test
//! sent, not the writer's), contiguous sequence numbers and every message against its schema's
//! required fields.
//!
//! Without `python3` or its `mcap` package the check cannot run: it says `SKIPPED:` with the
//! reason, straight to stderr (shown even for a passing test), and passes nothing else.

use flexaxis::run::recorder::mcap_writer::{channel_layout, McapRecorder, McapSetup, TimeMapping};
use flexaxis::run::recorder::RecordedEvent;
use ipc_types::messages::{DriveStatus, EventKind, Telemetry};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;

const EPOCH: u64 = 5_000_000_000;
const SCRIPT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/mcap_check.py");

/// Exit code of the script when the package is missing.
const PACKAGE_MISSING: i32 = 3;

fn skipped(why: &str) {
    let _ = writeln!(
        std::io::stderr().lock(),
        "SKIPPED: launch/tests/mcap_python.rs: the independent MCAP reader: {why}"
    );
}

struct Folder(PathBuf);

impl Drop for Folder {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Writes `path` from a stream of `cycles` cycles of axes x and y, with a drive status change
/// and two events; returns the message count of every channel, as sent.
fn write_stream(path: &Path, cycles: u64) -> BTreeMap<String, u64> {
    let axes = vec!["x".to_string(), "y".to_string()];
    let setup = McapSetup {
        axes: axes.clone(),
        run_toml: "[runtime]\n".into(),
        budget_json: Some("{}".into()),
        run_epoch_ns: EPOCH,
        time: TimeMapping::now(),
    };
    let file = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut w = McapRecorder::create(file, &setup).unwrap();
    for cycle in 1..=cycles {
        for axis in 0..2u8 {
            w.record(&Telemetry {
                seq: 2 * cycle + axis as u64,
                t_ns: EPOCH + cycle * 1_000_000,
                sample_ns: EPOCH + cycle * 1_000_000,
                cycle,
                axis,
                x1: cycle as f64 * 1e-5,
                wake_latency_ns: 5_000 + cycle % 300,
                loop_latency_ns: 400_000,
                drive_status: if cycle < 1200 {
                    DriveStatus::ENABLED
                } else {
                    DriveStatus::TORQUE_OFF
                },
                ..Telemetry::default()
            });
        }
        if cycle % 500 == 0 {
            w.flush();
        }
    }
    for (seq, kind) in [(1, EventKind::PlanStarted), (2, EventKind::MachineStop)] {
        let e = RecordedEvent {
            seq,
            axis: "y".into(),
            t_s: seq as f64,
            cycle: seq,
            kind,
            value: 1.0,
            limit: f64::NAN,
        };
        w.event(&e, EPOCH + seq * 1_000_000_000);
    }
    let counts = w.finish();
    assert_eq!(counts.unwritten, 0, "{counts:?}");
    let seconds = cycles / 1000 + 1;
    let mut expected: BTreeMap<String, u64> = channel_layout(&axes)
        .into_iter()
        .map(|(topic, _, _)| {
            let n = match topic.as_str() {
                t if t.ends_with("/state") => cycles,
                t if t.ends_with("/drive") => 2,
                "/events" => 2,
                "/moves" => 0,
                _ => seconds,
            };
            (topic, n)
        })
        .collect();
    expected.retain(|_, n| *n > 0);
    expected
}

#[test]
fn the_python_mcap_reader_opens_run_mcap_with_every_channel_and_count() {
    let dir =
        Folder(std::env::temp_dir().join(format!("flexaxis-mcap-python-{}", std::process::id())));
    let _ = std::fs::remove_dir_all(&dir.0);
    std::fs::create_dir_all(&dir.0).unwrap();
    let file = dir.0.join("run.mcap");
    let sent = write_stream(&file, 2500);

    let mut channels: BTreeMap<String, u64> = sent.clone();
    // A channel without messages is declared all the same.
    channels.entry("/moves".into()).or_insert(0);
    let expect = dir.0.join("expect.json");
    std::fs::write(
        &expect,
        serde_json::to_string(&serde_json::json!({ "channels": channels })).unwrap(),
    )
    .unwrap();

    let output = match Command::new("python3")
        .arg(SCRIPT)
        .arg(&file)
        .arg("--expect")
        .arg(&expect)
        .output()
    {
        Ok(o) => o,
        Err(e) => return skipped(&format!("python3 could not be run: {e}")),
    };
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    if output.status.code() == Some(PACKAGE_MISSING) && stdout.starts_with("SKIPPED:") {
        return skipped(stdout.trim());
    }
    assert!(
        output.status.success(),
        "the Python reader failed ({}):\n{stdout}\n{stderr}",
        output.status
    );
    let read: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    for (topic, n) in &sent {
        assert_eq!(read["counts"][topic].as_u64(), Some(*n), "{topic}: {read}");
    }
    assert_eq!(
        read["metadata"],
        serde_json::json!(["budget", "run", "time"])
    );
}
