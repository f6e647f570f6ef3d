//! A move through all three processes of the runtime, in its own iceoryx2 namespace.
//!
//! Checks what the system did, never how fast: the load reaches the target, the recorded trace
//! agrees with the offline simulator of the same move, the plan follows the sample clock, no
//! move reaches the drive's limit, the latency histograms hold samples, the run ends with the
//! axis at rest and the drive's power off, and nothing is left in shared memory. This shared
//! 2-core machine can stall a process for tens of milliseconds; if a run ends in a safe stop
//! because of such a stall, the test checks that the stop was safe and reported, and runs once
//! more for the physics checks. When every attempt was stalled, the physics checks are reported
//! as skipped (straight to stderr and counted in the test build's `flexaxis-skipped-checks.txt`,
//! which `.ci/run` prints), never passed silently; the same physics is checked on the simulated
//! clock, whatever the host, by `stall_physics.rs`.

use flexaxis_tests::{read_json, report_skipped, TempDir};

use flexaxis::run::{self, Outcome, RunRequest};
use flexaxis::sim::{simulate, SimSpec};
use ipc_types::summary::{IoSummary, IO_SUMMARY_FILE};
use ipc_types::{LawKind, SensorModel};
use std::path::{Path, PathBuf};

fn config() -> ipc_types::Config {
    let mut cfg = run::load_single_axis_launch(None).unwrap();
    // Ideal sensors make the runtime comparable to the offline simulator sample for sample.
    cfg.sensors.model = SensorModel::Ideal;
    // This test is about the processes working together, not about this host's latency: the
    // shared VM stalls both CPUs for 20 ms at times (cyclictest sees it too), which the real
    // budget rightly answers with a stop. Wider limits let the run go through such a stall.
    cfg.runtime.watchdog_ms = 100.0;
    cfg.runtime.sensor_stale_us = 50_000.0;
    // Both laws keep their derived budgets (a stall beyond acceleration feedback's hands over to
    // the industrial loop, which tolerates four times more); misses in a row are left to them.
    cfg.budget.max_consecutive_misses = 100;
    cfg
}

fn run_once(dir: &Path) -> Outcome {
    let mut req = RunRequest::new(
        config(),
        dir.to_path_buf(),
        PathBuf::from(env!("CARGO_BIN_EXE_flexaxis-under-test")),
    );
    req.cycles = Some(1);
    run::run(req).expect("the run starts and ends")
}

/// A run's `trace.csv`: its columns by name.
struct Trace {
    header: Vec<String>,
    rows: Vec<Vec<String>>,
}

impl Trace {
    fn load(dir: &Path) -> Self {
        let text = std::fs::read_to_string(dir.join("trace.csv")).unwrap();
        let mut lines = text.lines();
        let header = lines.next().unwrap().split(',').map(String::from).collect();
        let rows = lines
            .map(|l| l.split(',').map(String::from).collect())
            .collect();
        Self { header, rows }
    }

    fn index(&self, name: &str) -> usize {
        self.header.iter().position(|h| h == name).unwrap()
    }

    fn column(&self, name: &str) -> Vec<f64> {
        let i = self.index(name);
        self.rows
            .iter()
            .map(|r| r[i].parse::<f64>().unwrap_or(f64::NAN))
            .collect()
    }

    fn text(&self, name: &str) -> Vec<&str> {
        let i = self.index(name);
        self.rows.iter().map(|r| r[i].as_str()).collect()
    }
}

/// The first move's compared window (1.4 s from its start): the law if it stayed the same
/// throughout (a law changed by the budget mid-move follows no offline path), and the largest
/// loop latency in it, s.
fn first_move_window(dir: &Path) -> (Option<LawKind>, f64) {
    let trace = Trace::load(dir);
    let plan_id = trace.column("plan_id");
    let plan_index = trace.column("plan_index");
    let latency = trace.column("loop_latency_ns");
    let law_col = trace.text("law");
    let Some(start) = (0..plan_id.len()).find(|&i| plan_id[i] == 1.0 && plan_index[i] == 0.0)
    else {
        return (None, f64::INFINITY);
    };
    let end = (start + 1400).min(law_col.len());
    let first = law_col[start];
    let same = law_col[start..end].iter().all(|l| *l == first);
    let law = match (same, first) {
        (true, "accfb") => Some(LawKind::Accfb),
        (true, "industrial") => Some(LawKind::Industrial),
        _ => None,
    };
    let worst = latency[start..end]
        .iter()
        .copied()
        .filter(|v| v.is_finite())
        .fold(0.0f64, f64::max)
        * 1e-9;
    (law, worst)
}

#[test]
fn a_work_cycle_through_three_processes() {
    let mut attempts = Vec::new();
    let mut completed = None;
    let mut stalled = None;
    for attempt in 0..3 {
        let dir = TempDir::new(&format!("runtime-{attempt}"));
        let outcome = run_once(&dir.0);
        let report = std::fs::read_to_string(dir.0.join("report.md")).unwrap();
        // Whatever happened, the run folder is complete and shared memory is clean.
        assert!(
            report.contains("shared memory after the run: nothing left"),
            "{report}"
        );
        for f in [
            "trace.csv",
            "events.json",
            "budget.json",
            "controller_latency.json",
            "io_latency.json",
        ] {
            assert!(dir.0.join(f).exists(), "{f} missing");
        }
        check_what_the_system_did(&dir.0);
        if outcome == Outcome::Completed {
            // The offline path of the law that ran, when one law ran the whole compared window
            // (a host stall beyond acceleration feedback's budget hands the axis over to the
            // industrial loop mid-move, and then neither offline path is its own) and the host
            // did not stall it beyond 2 ms.
            let (law, worst) = first_move_window(&dir.0);
            if let (Some(law), true) = (law, worst < 2e-3) {
                completed = Some((dir, law));
                break;
            }
            // Completed, but the host stalled the loop: keep it in case no attempt runs clean,
            // and try again for the strict physics checks.
            attempts.push(format!(
                "completed with a {:.1} ms stall{}",
                worst * 1e3,
                if law.is_none() {
                    ", the law changed during the move"
                } else {
                    ""
                }
            ));
            stalled = Some((dir, LawKind::Accfb));
            continue;
        }
        // A stall of the machine: the axis must have been stopped safely and the cause recorded.
        let events = read_json(&dir.0.join("events.json"));
        let kinds: Vec<&str> = events
            .as_array()
            .unwrap()
            .iter()
            .filter_map(|e| e["kind"].as_str())
            .collect();
        assert!(
            kinds.iter().any(|k| matches!(
                *k,
                "sensor_stale"
                    | "drive_watchdog"
                    | "deadline_misses"
                    | "budget_max_exceeded"
                    | "budget_percentile_exceeded"
            )),
            "run ended with {outcome:?} without a timing event: {kinds:?}"
        );
        assert!(
            kinds
                .iter()
                .any(|k| matches!(*k, "fault" | "controlled_stop" | "degraded")),
            "no safe reaction recorded: {kinds:?}"
        );
        attempts.push(format!("{outcome:?}: {kinds:?}"));
    }
    let strict = completed.is_some();
    let (dir, law) = completed
        .or(stalled)
        .unwrap_or_else(|| panic!("no run completed: {attempts:?}"));
    let d = &dir.0;
    let tmp = Path::new(env!("CARGO_TARGET_TMPDIR"));
    if !strict {
        report_skipped(
            tmp,
            "runtime_move",
            "settling, residual vibration and path against the offline simulator",
            &format!("every attempt saw a host stall while moving: {attempts:?}"),
        );
    }

    // The load reaches the target of each move (simulated truth and the laser agree).
    let moves = read_json(&d.join("moves.json"));
    let moves = moves.as_array().unwrap();
    assert_eq!(moves.len(), 2, "out and back");
    for m in moves {
        let metrics = &m["metrics"];
        let reach = metrics["l_reach_1"].as_f64();
        assert!(reach.is_some(), "load never within 1 mm of the target: {m}");
        if strict {
            assert!(reach.unwrap() < 1.5, "load reached the target late: {m}");
            let res = metrics["res_amp"].as_f64().unwrap();
            assert!(res < 5e-3, "residual vibration {res} m");
        }
    }

    // The histograms hold samples.
    for (file, metric) in [
        ("controller_latency.json", "wake"),
        ("controller_latency.json", "e2e"),
        ("io_latency.json", "wake"),
    ] {
        let v = read_json(&d.join(file));
        let m = v
            .as_array()
            .unwrap()
            .iter()
            .find(|m| m["name"] == metric)
            .unwrap();
        assert!(m["count"].as_u64().unwrap() > 1000, "{file} {metric}: {m}");
    }
    for hlog in ["controller_wake.hlog", "io_wake.hlog"] {
        let text = std::fs::read_to_string(d.join(hlog)).unwrap();
        assert!(
            text.lines()
                .filter(|l| !l.starts_with('#') && !l.starts_with('"'))
                .count()
                >= 2,
            "{hlog}"
        );
    }

    // The recorded trace agrees with the offline simulator of the same move.
    let trace = Trace::load(d);
    let plan_id = trace.column("plan_id");
    let plan_index = trace.column("plan_index");
    let x1 = trace.column("x1");
    let x2 = trace.column("x2");
    let e2e = trace.column("e2e_ns");
    let start = (0..plan_id.len())
        .find(|&i| plan_id[i] == 1.0 && plan_index[i] == 0.0)
        .expect("move 1 starts");
    let mut e2e_move: Vec<f64> = e2e[start..start + 1000]
        .iter()
        .copied()
        .filter(|v| *v > 0.0)
        .collect();
    e2e_move.sort_by(f64::total_cmp);
    let median_latency = e2e_move[e2e_move.len() / 2] * 1e-9;

    // Path agreement is only meaningful when the host let the loop run on time during the move.
    let worst_e2e = e2e[start..start + 1000]
        .iter()
        .copied()
        .fold(0.0f64, f64::max)
        * 1e-9;
    let cfg = config();
    let mut spec = SimSpec::from_config(&cfg).with_law(law);
    spec.latency_s = median_latency;
    spec.duration_s = 1.4;
    let sim = simulate(&spec).unwrap();
    // Each fresh row's measurement is of its own sample instant: compare it with the offline
    // sample of that instant (rows a stalled loop never produced are simply absent).
    let sample_t = trace.column("sample_t");
    let fresh = trace.column("fresh");
    let s0 = sample_t[start];
    let (mut dx1, mut dx2, mut n) = (0.0f64, 0.0f64, 0usize);
    let (mut end1, mut end2) = (f64::NAN, f64::NAN);
    for r in start..sample_t.len() {
        let k = ((sample_t[r] - s0) * 1e3).round();
        if fresh[r] != 1.0 || k < 0.0 || k as usize >= sim.trace.len() {
            continue;
        }
        let k = k as usize;
        n += 1;
        let (e1, e2) = (
            (x1[r] - sim.trace.x1[k]).abs(),
            (x2[r] - sim.trace.x2[k]).abs(),
        );
        dx1 = dx1.max(e1);
        dx2 = dx2.max(e2);
        (end1, end2) = (e1, e2);
    }
    eprintln!(
        "runtime vs offline {} ({n} samples, offline latency {:.0} us): max |dx1| {:.3} mm, max |dx2| {:.3} mm, at 1.4 s |dx1| {:.4} mm |dx2| {:.4} mm",
        law.name(),
        median_latency * 1e6,
        dx1 * 1e3,
        dx2 * 1e3,
        end1 * 1e3,
        end2 * 1e3
    );
    // Stated tolerance: the runtime's latency varies from cycle to cycle and a frame can be lost,
    // so the paths differ by at most a few millimetres while moving at up to 1.9 m/s (1 ms of
    // lag is 1.9 mm) and by well under a millimetre once both have arrived.
    if strict && worst_e2e < 2e-3 {
        assert!(
            dx1 < 5e-3 && dx2 < 5e-3,
            "trace differs from the offline simulation: {dx1} m, {dx2} m"
        );
    } else if strict {
        report_skipped(
            tmp,
            "runtime_move",
            "path against the offline simulator",
            &format!(
                "the host stalled the loop by {:.1} ms during the move",
                worst_e2e * 1e3
            ),
        );
    }
    if strict {
        assert!(
            end1 < 1e-3 && end2 < 5e-3,
            "final positions differ: {end1} m, {end2} m"
        );
    }
}

/// What every run must show, stalled or not: the plan followed the sample clock (within each
/// move, the plan index and the time of the row at most one sample apart), no move reached the
/// drive's limit without a stall long enough to explain it, and the run ended with the axis at
/// rest and the drive's power off.
fn check_what_the_system_did(d: &Path) {
    let trace = Trace::load(d);
    let t = trace.column("t");
    let sample_t = trace.column("sample_t");
    let plan_id = trace.column("plan_id");
    let plan_index = trace.column("plan_index");
    let state = trace.text("axis_state");
    let mut start: Option<(f64, f64, f64, f64)> = None;
    let mut worst_against_t = 0.0f64;
    for k in 0..state.len() {
        if state[k] != "moving" {
            start = None;
            continue;
        }
        match start {
            Some((id, t0, s0, i0)) if id == plan_id[k] => {
                // The plan index is the sample clock's, exactly (skipped deadlines skip plan
                // samples) ...
                let off = (sample_t[k] - s0) * 1e3 - (plan_index[k] - i0);
                assert!(
                    off.abs() < 1e-3,
                    "row {k}: plan index {} at sample instant {} s, {off} samples off the sample clock",
                    plan_index[k],
                    sample_t[k]
                );
                // ... and the row's time follows it within a sample (the loop's own latency).
                worst_against_t =
                    worst_against_t.max(((t[k] - t0) * 1e3 - (plan_index[k] - i0)).abs());
                let age = (t[k] - sample_t[k]) - (t0 - s0);
                assert!(
                    ((t[k] - t0) * 1e3 - (plan_index[k] - i0)).abs() <= 1.0 + age.abs() * 1e3,
                    "row {k}: plan index {} at t = {} s",
                    plan_index[k],
                    t[k]
                );
            }
            _ => start = Some((plan_id[k], t[k], sample_t[k], plan_index[k])),
        }
    }
    eprintln!("plan index against the row's time: at most {worst_against_t:.2} samples apart");
    let moves = read_json(&d.join("moves.json"));
    let force_limit = config().plant.force_limit;
    for m in moves.as_array().unwrap() {
        let u_max = m["metrics"]["u_max"].as_f64().unwrap_or(0.0);
        let stall = m["timing"]["loop_latency_max_s"].as_f64().unwrap_or(0.0);
        // The stall physics (stall_physics.rs) keeps a 9 ms stall under 4 kN.
        assert!(
            u_max < 0.999 * force_limit || stall > 0.02,
            "move {} reached the drive limit ({u_max} N) with a longest loop latency of {stall} s",
            m["index"]
        );
    }
    let report = std::fs::read_to_string(d.join("report.md")).unwrap();
    assert!(
        report.contains("motor at standstill yes") && report.contains("drive power off yes"),
        "the run must end at rest with the drive off: {report}"
    );
    let io = IoSummary::load(&d.join(IO_SUMMARY_FILE)).unwrap();
    assert!(io.drives().iter().all(|(_, d)| d.torque_off), "{io:?}");
    assert!(report.contains("faults injected: none"), "{report}");
}
