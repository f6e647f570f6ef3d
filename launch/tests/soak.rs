//! `flexaxis soak` end to end through the binary, as in CI: 30 s of the runtime in three turns
//! alternating with three cyclictest turns (when cyclictest is installed), under the CPU load
//! of stress-ng (when installed), with the timing profile the host probe picks (`--timing
//! auto`), about 1.5 minutes. The machine is shared and not real-time, so the verdict may go
//! either way; what is checked is that the report says what happened, that the exit code agrees
//! with it, and that every runtime turn covered its time (a safe stop is reset and resumed
//! within the turn), so the runtime and cyclictest are compared on equal time.

use serde_json::Value;
use std::path::Path;
use std::process::Command;

fn on_path(program: &str) -> bool {
    std::env::var_os("PATH")
        .is_some_and(|p| std::env::split_paths(&p).any(|d| d.join(program).is_file()))
}

#[test]
fn soak_of_half_a_minute_covers_its_time_and_writes_a_report_that_matches_its_exit_code() {
    const TURNS: usize = 3;
    let out = std::env::temp_dir().join(format!("flexaxis-soak-test-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let loaded = on_path("stress-ng");
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_flexaxis"));
    cmd.args([
        "soak",
        "--duration",
        "30s",
        "--turns",
        "3",
        "--timing",
        "auto",
        "--quiet",
        "--out",
    ])
    .arg(&out);
    if loaded {
        cmd.args(["--load", "cpu"]);
    }
    let result = cmd.output().expect("running flexaxis soak");
    let stderr = String::from_utf8_lossy(&result.stderr);
    let code = result.status.code().expect("exited, not killed");
    assert!(
        code == 0 || code == 3,
        "exit code {code}; stderr:\n{stderr}"
    );

    for f in [
        "soak.md",
        "soak.json",
        "latency_over_time.png",
        "wake_distributions.png",
        "runtime-turn-1/report.md",
        "runtime-turn-2/report.md",
        "runtime-turn-3/report.md",
        "runtime-turn-3/controller_wake.hlog",
    ] {
        assert!(out.join(f).is_file(), "{f} missing; stderr:\n{stderr}");
    }
    let doc: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("soak.json")).unwrap()).unwrap();
    let md = std::fs::read_to_string(out.join("soak.md")).unwrap();

    // Exit code, verdict and reasons agree.
    assert_eq!(doc["exit_code"].as_i64(), Some(code as i64));
    let reasons = doc["reasons"].as_array().unwrap();
    match doc["verdict"].as_str().unwrap() {
        "pass" => {
            assert_eq!(code, 0);
            assert!(reasons.is_empty());
            assert!(md.contains("**PASS"));
        }
        "violation" => {
            assert_eq!(code, 3);
            assert!(!reasons.is_empty());
            assert!(md.contains("**VIOLATION**"));
            for r in reasons {
                assert!(
                    md.contains(r.as_str().unwrap()),
                    "reason {r} not in soak.md"
                );
            }
        }
        v => panic!("unexpected verdict {v}"),
    }

    if loaded {
        assert_eq!(doc["load"]["kind"], "cpu", "{}", doc["load"]);
        assert!(doc["load"]["command"]
            .as_str()
            .is_some_and(|c| c.contains("stress-ng")));
    }

    // Every runtime turn, 10 s each, with controller samples of each, run to its end.
    let turns = doc["runtime_turns"].as_array().unwrap();
    assert_eq!(turns.len(), TURNS);
    assert_eq!(doc["turn_s"].as_f64(), Some(10.0));
    let stops: u64 = turns
        .iter()
        .map(|t| t["safe_stops"].as_u64().unwrap())
        .sum();
    assert_eq!(doc["safe_stops"]["count"].as_u64(), Some(stops));
    assert!(md.contains("## Safe stops and coverage"), "{md}");
    for (k, t) in turns.iter().enumerate() {
        assert_eq!(t["index"].as_u64(), Some(k as u64));
        assert_eq!(
            t["dir"].as_str(),
            Some(format!("runtime-turn-{}", k + 1).as_str())
        );
        // A safe stop is resumed within the turn: the turn runs to its end.
        assert_eq!(t["completed"], Value::Bool(true), "{t}");
        assert!(t["wake"]["count"].as_u64().unwrap() > 1000, "{t}");
        // Every stop resumed, but one the turn's end may have cut short.
        let (resumed, stops) = (
            t["time_to_resume_s"].as_array().unwrap().len() as u64,
            t["safe_stops"].as_u64().unwrap(),
        );
        assert!(resumed == stops || resumed + 1 == stops, "{t}");
        let w = &t["wake"];
        if w["count"].as_u64().unwrap() > 0 {
            assert!(w["p50"].as_u64() <= w["p99"].as_u64());
            assert!(w["p99"].as_u64() <= w["max"].as_u64());
        }
    }

    let ct = &doc["cyclictest"];
    if on_path("cyclictest") && ct["ran"] == Value::Bool(true) {
        let ct_turns = ct["turns"].as_array().unwrap();
        assert_eq!(ct_turns.len(), TURNS, "{ct}");
        // Order flipped every round: runtime, cyclictest | cyclictest, runtime | runtime, ...
        let start = |v: &Value| v["started_s"].as_f64().unwrap();
        for k in 0..TURNS {
            let (first, second) = if k % 2 == 0 {
                (&turns[k], &ct_turns[k])
            } else {
                (&ct_turns[k], &turns[k])
            };
            assert!(start(first) < start(second), "round {k}");
            if k + 1 < TURNS {
                assert!(start(second) < start(&turns[k + 1]).min(start(&ct_turns[k + 1])));
            }
        }
        for t in ct_turns {
            // 10 s at 1 ms: about 10000 wake-ups, fewer when the host stalls.
            let n = t["wake"]["count"].as_u64().unwrap();
            assert!(n > 1000 && n <= 10001, "{t}");
            assert!(out.join(t["histfile"].as_str().unwrap()).is_file());
        }
        let cmp = &doc["comparison"];
        for k in ["p50", "p99", "p999", "max"] {
            let r = &cmp[k];
            let (rt, c) = (
                r["runtime_ns"].as_f64().unwrap(),
                r["cyclictest_ns"].as_f64().unwrap(),
            );
            assert!(c > 0.0, "{k}: {r}");
            let ratio = r["ratio"].as_f64().unwrap();
            assert!(
                (ratio - rt / c).abs() <= 1e-9 * ratio.abs().max(1.0),
                "{k}: {r}"
            );
        }
        assert!(md.contains("| p99.9 |") && md.contains("cyclictest [us]"));
        // Equal time: the runtime's wake-ups within 10 % of cyclictest's.
        let ratio = doc["equal_time"]["ratio"].as_f64().unwrap();
        assert!((ratio - 1.0).abs() <= 0.1, "{}", doc["equal_time"]);
        assert!(ct["command"].as_str().unwrap().contains("--histfile="));
    } else {
        // Not installed, or it could not run here: the report says why.
        let why = ct["reason"]
            .as_str()
            .expect("a reason when cyclictest did not run");
        assert!(!why.is_empty());
        assert!(
            md.contains("cyclictest could not run") || md.contains(why),
            "{md}"
        );
    }
    assert_eq!(
        doc["runtime"]["e2e_max_ns"].as_u64(),
        turns
            .iter()
            .map(|t| t["e2e"]["max"].as_u64().unwrap())
            .max()
    );
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn help_lists_the_soak_options() {
    let out = Command::new(env!("CARGO_BIN_EXE_flexaxis"))
        .args(["soak", "--help"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    for opt in ["--duration", "--load", "--turns", "--out", "--cyclictest"] {
        assert!(text.contains(opt), "{opt} missing from:\n{text}");
    }
    assert!(Path::new(env!("CARGO_BIN_EXE_flexaxis")).is_file());
}
