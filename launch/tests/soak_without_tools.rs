//! `flexaxis soak` when its tools are missing: without cyclictest it soaks the runtime alone
//! and the report says why there is no comparison; `--load` without stress-ng is refused before
//! anything starts, naming what to install. Bad turn splits are refused with the limit.

use serde_json::Value;
use std::process::Command;

fn flexaxis() -> Command {
    Command::new(env!("CARGO_BIN_EXE_flexaxis"))
}

#[test]
fn without_cyclictest_the_report_says_why() {
    let out = std::env::temp_dir().join(format!("flexaxis-soak-noct-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let result = flexaxis()
        .args([
            "soak",
            "--duration",
            "3s",
            "--quiet",
            "--cyclictest",
            "/nonexistent/bin/cyclictest",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&result.stderr);
    let code = result.status.code().unwrap();
    assert!(code == 0 || code == 3, "exit {code}:\n{stderr}");
    let doc: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("soak.json")).unwrap()).unwrap();
    assert_eq!(doc["exit_code"].as_i64(), Some(code as i64));
    // No cyclictest and no --turns: one runtime turn of the whole duration.
    assert_eq!(doc["turns"].as_u64(), Some(1));
    assert_eq!(doc["runtime_turns"].as_array().unwrap().len(), 1);
    assert_eq!(doc["cyclictest"]["ran"], Value::Bool(false));
    assert_eq!(doc["comparison"], Value::Null);
    let why = doc["cyclictest"]["reason"].as_str().unwrap();
    assert!(
        why.contains("not installed") && why.contains("rt-tests"),
        "{why}"
    );
    let md = std::fs::read_to_string(out.join("soak.md")).unwrap();
    assert!(md.contains("cyclictest could not run") && md.contains(why));
    assert!(stderr.contains("no cyclictest comparison"), "{stderr}");
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn load_without_stress_ng_is_refused() {
    let out = std::env::temp_dir().join(format!("flexaxis-soak-nostress-{}", std::process::id()));
    let result = flexaxis()
        .env("PATH", "/nonexistent")
        .args(["soak", "--duration", "4s", "--load", "cpu", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(result.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert!(
        stderr.contains("--load cpu needs stress-ng")
            && stderr.contains("apt-get install -y stress-ng"),
        "{stderr}"
    );
    assert!(!out.join("runtime-turn-1").exists(), "nothing may run");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn turns_too_short_are_refused_with_the_limit() {
    let result = flexaxis()
        .args(["soak", "--duration", "5s", "--turns", "3", "--out"])
        .arg(std::env::temp_dir().join("flexaxis-soak-never"))
        .output()
        .unwrap();
    assert_eq!(result.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert!(
        stderr.contains("1 s per turn") && stderr.contains("at least 2 s"),
        "{stderr}"
    );
}
