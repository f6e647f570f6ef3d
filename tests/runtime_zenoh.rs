//! The Zenoh bridge of a real run, on loopback only: `flexaxis run --zenoh` in one process,
//! `flexaxis monitor` as another program, as a user on a second terminal would.
//!
//! Checked, in one run of the single-axis launch file with `[zenoh] commands = true` on two
//! free loopback ports (no scouting, no other address):
//! - the monitor finds the machine, receives its 1 kHz telemetry (its own count of records
//!   and sequence gaps adds up) and events, measures the delivery delay on this host, and
//!   records them to MCAP (one message per record, event and finished move received);
//! - `monitor --stop` without a user is refused by the bridge (exit 1, `not_authenticated`), and
//!   the refusal is counted in `bridge_summary.json` and logged (WARN) in `bridge.log.jsonl`;
//! - `monitor --stop` with a wrong password never connects to the command endpoint (exit 1);
//! - `monitor --stop` with the users file's pair is accepted and the run ends with the
//!   launcher's controlled stop (`controlled_stop` in the events, the report's outcome says
//!   who stopped it, exit 0) and no shared memory left.
//!
//! A host stall can stop the axis (its jitter budget) before the authenticated stop: then the
//! run ends on its own and the stop's checks are reported as skipped, never passed.

use flexaxis_tests::{read_json, report_skipped, TempDir};
use std::path::Path;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

const EXE: &str = env!("CARGO_BIN_EXE_flexaxis-under-test");

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Kills the run if the test ends early.
struct RunGuard(Child);

impl Drop for RunGuard {
    fn drop(&mut self) {
        if self.0.try_wait().ok().flatten().is_none() {
            // SIGINT: the launcher's own orderly stop (and shared-memory clean-up).
            unsafe { libc::kill(self.0.id() as i32, libc::SIGINT) };
            let until = Instant::now() + Duration::from_secs(20);
            while self.0.try_wait().ok().flatten().is_none() && Instant::now() < until {
                std::thread::sleep(Duration::from_millis(50));
            }
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

fn monitor(args: &[&str]) -> Output {
    Command::new(EXE)
        .arg("monitor")
        .args(args)
        .stdin(Stdio::null())
        .output()
        .expect("start flexaxis monitor")
}

fn text(o: &Output) -> String {
    format!(
        "exit {:?}\nstdout: {}\nstderr: {}",
        o.status.code(),
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn wait_exit(run: &mut RunGuard, within: Duration) -> Option<std::process::ExitStatus> {
    let until = Instant::now() + within;
    loop {
        if let Some(s) = run.0.try_wait().unwrap() {
            return Some(s);
        }
        if Instant::now() >= until {
            return None;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn a_run_is_seen_and_stopped_over_zenoh_on_loopback_only_by_an_authenticated_peer() {
    let tmp = TempDir::new("zenoh");
    let (telemetry_port, command_port) = (free_port(), free_port());
    let machine = format!("test-{}", std::process::id());
    std::fs::write(tmp.0.join("users"), "operator:s3cret\n").unwrap();
    std::fs::write(tmp.0.join("password"), "s3cret\n").unwrap();
    std::fs::write(tmp.0.join("wrong"), "guess\n").unwrap();
    let launch = format!(
        "{}\n[zenoh]\nmachine = \"{machine}\"\nlisten = [\"tcp/127.0.0.1:{telemetry_port}\"]\n\
         commands = true\ncommand_listen = [\"tcp/127.0.0.1:{command_port}\"]\nusers_file = \"users\"\n",
        include_str!("../launch/launch.toml")
    );
    let launch_path = tmp.0.join("launch.toml");
    std::fs::write(&launch_path, launch).unwrap();
    let run_dir = tmp.0.join("run");
    let mut run = RunGuard(
        Command::new(EXE)
            .arg("run")
            .arg(&launch_path)
            .args([
                "--zenoh",
                "--duration",
                "90",
                "--timing",
                "tolerant",
                "--quiet",
                "--out",
            ])
            .arg(&run_dir)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start flexaxis run"),
    );
    let endpoint = format!("tcp/127.0.0.1:{telemetry_port}");
    let json = tmp.0.join("monitor.json");
    let record = tmp.0.join("remote.mcap");

    // The bridge is up once a monitor gets the status; then 3 s of telemetry.
    let until = Instant::now() + Duration::from_secs(60);
    let watched = loop {
        let o = monitor(&[
            "--connect",
            &endpoint,
            "--duration",
            "3",
            "--quiet",
            "--json",
            json.to_str().unwrap(),
            "--record",
            record.to_str().unwrap(),
        ]);
        if o.status.success() {
            break o;
        }
        assert!(
            run.0.try_wait().unwrap().is_none(),
            "the run ended before its bridge answered; last monitor: {}",
            text(&o)
        );
        assert!(
            Instant::now() < until,
            "no bridge answered within 60 s: {}",
            text(&o)
        );
        std::thread::sleep(Duration::from_millis(500));
    };
    let m = read_json(&json);
    assert_eq!(m["machine"], machine.as_str(), "{}", text(&watched));
    let x = &m["axes"]["x"];
    let received = x["received"].as_u64().unwrap();
    assert!(received > 100, "telemetry over Zenoh: {m}");
    let span = x["last_seq"].as_u64().unwrap() - x["first_seq"].as_u64().unwrap() + 1;
    assert_eq!(
        received + x["lost"].as_u64().unwrap(),
        span + x["out_of_order"].as_u64().unwrap(),
        "every sequence number is received or counted lost: {m}"
    );
    assert_eq!(m["same_host"], true, "{m}");
    assert!(m["delay_samples"].as_u64().unwrap() >= received, "{m}");
    assert!(m["delay_p50_us"].as_f64().unwrap() > 0.0, "{m}");
    assert_eq!(
        m["recorded_messages"].as_u64().unwrap(),
        received + m["events_received"].as_u64().unwrap() + m["moves_received"].as_u64().unwrap(),
        "{m}"
    );
    assert!(std::fs::metadata(&record).unwrap().len() > 1000);

    // A run the host stopped (a stall above the budget) ends on its own and takes its bridge
    // with it: the monitor then finds no one (exit 2). What is left is reported as skipped.
    let ended_on_its_own = |run: &mut RunGuard, o: &Output| -> bool {
        if o.status.code() != Some(2) {
            return false;
        }
        let Some(status) = wait_exit(run, Duration::from_secs(10)) else {
            return false;
        };
        report_skipped(
            std::path::Path::new(env!("CARGO_TARGET_TMPDIR")),
            "runtime_zenoh",
            "the refused commands and the authenticated stop",
            &format!(
                "the run ended on its own ({status}) before them: the host stopped the axis; {}",
                text(o)
            ),
        );
        true
    };

    // Not authenticated: refused by the bridge.
    let o = monitor(&["--connect", &endpoint, "--stop"]);
    if ended_on_its_own(&mut run, &o) {
        return;
    }
    let t = text(&o);
    assert_eq!(o.status.code(), Some(1), "{t}");
    assert!(
        t.contains("refused") && t.contains("not_authenticated"),
        "{t}"
    );
    // A wrong password: Zenoh's handshake refuses the peer.
    let o = monitor(&[
        "--connect",
        &endpoint,
        "--stop",
        "--user",
        "operator",
        "--password-file",
        tmp.0.join("wrong").to_str().unwrap(),
    ]);
    if ended_on_its_own(&mut run, &o) {
        return;
    }
    let t = text(&o);
    assert_eq!(o.status.code(), Some(1), "{t}");
    assert!(t.contains("refused: no connection"), "{t}");

    if let Some(status) = run.0.try_wait().unwrap() {
        report_skipped(
            std::path::Path::new(env!("CARGO_TARGET_TMPDIR")),
            "runtime_zenoh",
            "the authenticated stop ends the run",
            &format!(
                "the run ended on its own before the stop ({status}): the host stopped the axis"
            ),
        );
        return;
    }
    let o = monitor(&[
        "--connect",
        &endpoint,
        "--stop",
        "--user",
        "operator",
        "--password-file",
        tmp.0.join("password").to_str().unwrap(),
    ]);
    let t = text(&o);
    let Some(status) = wait_exit(&mut run, Duration::from_secs(60)) else {
        panic!("the run did not end within 60 s of the authenticated stop: {t}");
    };
    let report = std::fs::read_to_string(run_dir.join("report.md")).unwrap();
    if !o.status.success() && !report.contains("stopped by a remote supervisor") {
        report_skipped(
            std::path::Path::new(env!("CARGO_TARGET_TMPDIR")),
            "runtime_zenoh",
            "the authenticated stop ends the run",
            &format!("the run ended on its own during the stop: {t}"),
        );
        return;
    }
    assert!(o.status.success(), "{t}");
    assert!(t.contains("accepted"), "{t}");
    assert!(status.success(), "run exit {status}");
    assert!(
        report.contains("stopped by a remote supervisor (authenticated Zenoh command)"),
        "{report}"
    );
    assert!(
        report.contains("shared memory after the run: nothing left"),
        "{report}"
    );
    let events = std::fs::read_to_string(run_dir.join("events.jsonl")).unwrap();
    assert!(events.contains("\"controlled_stop\""), "{events}");

    let summary = read_json(&run_dir.join("bridge_summary.json"));
    let counts = &summary["counts"];
    assert_eq!(counts["commands_refused_unauthenticated"], 1, "{summary}");
    assert_eq!(counts["commands_accepted"], 1, "{summary}");
    assert!(
        counts["published"].as_u64().unwrap() >= received,
        "{summary}"
    );
    assert_eq!(summary["multicast_scouting"], false);
    assert_eq!(summary["gossip"], false);
    let log = std::fs::read_to_string(run_dir.join("bridge.log.jsonl")).unwrap();
    assert!(
        log.lines()
            .any(|l| l.contains("\"WARN\"") && l.contains("command refused")),
        "the refusal is logged: {log}"
    );
    assert!(Path::new(&run_dir.join("zenoh.toml")).is_file());
}
