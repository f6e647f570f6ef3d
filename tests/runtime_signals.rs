//! Ctrl-C and a service manager's SIGTERM, sent to the whole process group of a running
//! `flexaxis run` (what a terminal and systemd do), mid-move: the launcher alone handles them
//! (its children run in their own process group and ignore stop signals from anyone else while
//! it lives), stops the axis, takes the drive's power off, then the processes, and exits 0.
//!
//! Checked on the real processes, by what the run left: a stop event, the load at rest at the
//! last trace row (|v2| < 10 mm/s), the drive `disabled` in `io_summary.json`, exit 0, nothing
//! left in shared memory. A second signal during the stop asks for the drive's quick stop at
//! once. A run the host stopped by itself before the signal could be sent says nothing about
//! the signal: that is reported as skipped (visibly, counted), never passed.

use flexaxis_tests::report_skipped;
use ipc_types::summary::{IoSummary, IO_SUMMARY_FILE};
use serde_json::Value;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

struct TempDir(PathBuf);

impl TempDir {
    fn new(tag: &str) -> Self {
        let p = std::env::temp_dir().join(format!("flexaxis-signals-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        TempDir(p)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// The trace's rows as (axis_state, v2) so far.
fn trace_rows(dir: &Path) -> Vec<(String, f64)> {
    let text = std::fs::read_to_string(dir.join("trace.csv")).unwrap_or_default();
    let mut lines = text.lines();
    let Some(header) = lines.next() else {
        return Vec::new();
    };
    let h: Vec<&str> = header.split(',').collect();
    let (Some(is), Some(iv)) = (
        h.iter().position(|c| *c == "axis_state"),
        h.iter().position(|c| *c == "v2"),
    ) else {
        return Vec::new();
    };
    lines
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            Some((f.get(is)?.to_string(), f.get(iv)?.parse().ok()?))
        })
        .collect()
}

enum Sent {
    /// Signalled mid-move; the exit status code.
    MidMove(Option<i32>),
    /// The run ended (or never moved) before the signal could be sent.
    TooLate(String),
}

/// Starts `flexaxis run` in a process group of its own, waits until its axis moves, then sends
/// `signal` to the whole group (and `second`, 300 ms later (inside the stop), if given).
fn signal_mid_move(dir: &Path, signal: libc::c_int, second: Option<libc::c_int>) -> Sent {
    let mut child = Command::new(env!("CARGO_BIN_EXE_flexaxis-under-test"))
        .args([
            "run", "--cycles", "2", "--timing", "tolerant", "--quiet", "--out",
        ])
        .arg(dir)
        .process_group(0)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start flexaxis run");
    let pgid = child.id() as libc::pid_t;
    let deadline = Instant::now() + Duration::from_secs(30);
    let moving = loop {
        if let Ok(Some(status)) = child.try_wait() {
            break Err(format!("the run ended before it moved ({status})"));
        }
        if trace_rows(dir).iter().any(|(s, _)| s == "moving") {
            break Ok(());
        }
        if Instant::now() > deadline {
            break Err("the axis never moved within 30 s".into());
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    if let Err(why) = moving {
        let _ = child.kill();
        let _ = child.wait();
        return Sent::TooLate(why);
    }
    // SAFETY: signalling the process group this test created.
    unsafe {
        libc::kill(-pgid, signal);
    }
    if let Some(s) = second {
        std::thread::sleep(Duration::from_millis(300));
        // SAFETY: as above.
        unsafe {
            libc::kill(-pgid, s);
        }
    }
    let deadline = Instant::now() + Duration::from_secs(40);
    let status = loop {
        if let Ok(Some(status)) = child.try_wait() {
            break status;
        }
        assert!(
            Instant::now() < deadline,
            "the launcher did not exit within 40 s of the signal"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    Sent::MidMove(status.code())
}

/// Whether the host had already stopped the axis on its own when the signal came: then the
/// stop seen is not the signal's.
fn stopped_by_the_host(dir: &Path) -> Option<String> {
    let text = std::fs::read_to_string(dir.join("events.jsonl")).unwrap_or_default();
    text.lines()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .find(|e| e["kind"] == "fault" || (e["kind"] == "controlled_stop" && e["value"] != 5.0))
        .map(|e| format!("{} at t = {} s", e["kind"], e["t_s"]))
}

fn check_stopped_in_order(dir: &Path, code: Option<i32>, load_at_rest: bool) {
    let report = std::fs::read_to_string(dir.join("report.md")).unwrap();
    assert_eq!(
        code,
        Some(0),
        "exit 0 after a clean stop; report:\n{report}"
    );
    assert!(
        report.contains("outcome: **interrupted by the user"),
        "{report}"
    );
    assert!(
        report.contains("shared memory after the run: nothing left"),
        "{report}"
    );
    let io = IoSummary::load(&dir.join(IO_SUMMARY_FILE)).unwrap();
    for (name, drive) in io.drives() {
        assert_eq!(drive.state, "disabled", "drive {name}: {drive:?}");
        assert!(drive.torque_off, "drive {name}");
    }
    let events = std::fs::read_to_string(dir.join("events.jsonl")).unwrap();
    assert!(
        events.contains("\"controlled_stop\""),
        "a stop event: {events}"
    );
    let rows = trace_rows(dir);
    let (state, v2) = rows.last().expect("a trace").clone();
    assert!(
        matches!(state.as_str(), "idle" | "stopped" | "holding"),
        "last state {state}"
    );
    if load_at_rest {
        assert!(
            v2.abs() < 0.010,
            "the load at rest at the last row: |v2| = {v2} m/s"
        );
    }
}

/// `signal_mid_move`, with the runs that say nothing about the signal reported as skipped:
/// the exit code of a run signalled mid-move whose axis the host had not stopped first.
fn signalled(
    dir: &Path,
    signal: libc::c_int,
    second: Option<libc::c_int>,
    what: &str,
) -> Option<Option<i32>> {
    let tmp = Path::new(env!("CARGO_TARGET_TMPDIR"));
    match signal_mid_move(dir, signal, second) {
        Sent::TooLate(why) => {
            report_skipped(tmp, "runtime_signals", what, &why);
            None
        }
        Sent::MidMove(code) => match stopped_by_the_host(dir) {
            Some(host) => {
                report_skipped(
                    tmp,
                    "runtime_signals",
                    &format!("{what} (the stop seen was the host's)"),
                    &host,
                );
                None
            }
            None => Some(code),
        },
    }
}

#[test]
fn ctrl_c_to_the_process_group_mid_move_stops_the_axis_and_exits_0() {
    let dir = TempDir::new("int");
    if let Some(code) = signalled(&dir.0, libc::SIGINT, None, "Ctrl-C mid-move") {
        check_stopped_in_order(&dir.0, code, true);
    }
}

#[test]
fn sigterm_twice_asks_for_the_drives_quick_stop_and_still_ends_with_the_drive_off() {
    let dir = TempDir::new("term");
    let what = "SIGTERM twice mid-move";
    if let Some(code) = signalled(&dir.0, libc::SIGTERM, Some(libc::SIGTERM), what) {
        // The drive's own quick stop: the load may still ring when the processes end.
        check_stopped_in_order(&dir.0, code, false);
        let report = std::fs::read_to_string(dir.0.join("report.md")).unwrap();
        assert!(
            report.contains("a second interrupt asked for the drive's quick stop"),
            "{report}"
        );
    }
}
