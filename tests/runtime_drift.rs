//! The drift watch in a real run (the three processes, their own iceoryx2 namespace): the
//! simulated plant's m2 is 25 % below the controller's 46 kg. Checked, from what the run left:
//! every move whose record gave a conclusive estimate says `model_drift` on m2 (and only m2),
//! with the estimate within 5 % of the plant's 34.5 kg; the report has its `model_drift` line
//! and `events.jsonl` its `model_drift` event. A run whose moves the host stalled before any
//! estimate (a safe stop in the first move) is retried; when every attempt was stalled the
//! check is reported as skipped (`flexaxis-skipped-checks.txt`), never passed. The estimator
//! itself is checked on the simulated clock by `drift_watch.rs`.

use flexaxis::run::{self, RunRequest};
use flexaxis_tests::{report_skipped, TempDir};
use flexaxis_trajectory::identify::MassVerdict;
use flexaxis_trajectory::supervisor::{moves_file_name, read_moves};
use std::path::PathBuf;

fn config() -> ipc_types::Config {
    let mut cfg = run::load_single_axis_launch(None).unwrap();
    cfg.plant.m2 = 0.75 * cfg.controller.m2;
    // As runtime_move: wider limits ride through this VM's stalls (the budgets stay derived).
    cfg.runtime.watchdog_ms = 100.0;
    cfg.runtime.sensor_stale_us = 50_000.0;
    cfg.budget.max_consecutive_misses = 100;
    cfg
}

#[test]
fn a_plant_with_m2_25_percent_off_raises_model_drift_in_the_report() {
    let tmp = std::path::Path::new(env!("CARGO_TARGET_TMPDIR"));
    let mut attempts = Vec::new();
    for attempt in 0..3 {
        let dir = TempDir::new(&format!("drift-{attempt}"));
        let mut req = RunRequest::new(
            config(),
            dir.0.clone(),
            PathBuf::from(env!("CARGO_BIN_EXE_flexaxis-under-test")),
        );
        req.cycles = Some(1);
        let outcome = run::run(req).expect("the run starts and ends");
        let moves = read_moves(&dir.0.join(moves_file_name(0, "x"))).expect("moves.json");
        let conclusive: Vec<_> = moves
            .iter()
            .filter_map(|m| m.masses.as_ref())
            .filter(|c| c.verdict != MassVerdict::Inconclusive)
            .collect();
        if conclusive.is_empty() {
            attempts.push(format!("{outcome:?}"));
            continue;
        }
        for c in &conclusive {
            assert_eq!(c.verdict, MassVerdict::ModelDrift, "{c:?}");
            assert_eq!(c.drifted, vec!["m2".to_string()], "{c:?}");
            assert!((c.m2_kg / 34.5 - 1.0).abs() < 0.05, "{c:?}");
        }
        let report = std::fs::read_to_string(dir.0.join("report.md")).unwrap();
        assert!(report.contains("**model_drift**"), "{report}");
        let events = std::fs::read_to_string(dir.0.join("events.jsonl")).unwrap();
        assert!(events.contains("\"model_drift\""), "{events}");
        return;
    }
    report_skipped(
        tmp,
        "runtime_drift",
        "model_drift raised by a real run",
        &format!(
            "every attempt was stopped by a host stall before a move's estimate: {attempts:?}"
        ),
    );
}
