//! The fault campaign end to end, on the real processes: `flexaxis faults --all --timing
//! tolerant` (one short run per catalogue entry, every fault kind, plus the launcher-kill
//! check), then every row of its `faults.json` is checked against the catalogue's expected
//! reaction. About 2 minutes on a 2-core machine.
//!
//! The tolerant timing profile is forced (not probed) so the test does not depend on how the
//! host happens to behave during the probe: it widens only the limits a host stall trips (see
//! `flexaxis::faults::host`). A row the host spoiled (an I/O stall at the wrong moment) is run
//! once more, by itself; it must pass then. Nothing here asserts a duration.

use std::path::{Path, PathBuf};
use std::process::Command;

fn exe() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_flexaxis"))
}

/// Runs the campaign for `scenarios` (all when empty) into `out`; returns the rows.
fn campaign(out: &Path, scenarios: &[String]) -> Vec<serde_json::Value> {
    let _ = std::fs::remove_dir_all(out);
    let mut cmd = Command::new(exe());
    cmd.args(["faults", "--timing", "tolerant", "--out"])
        .arg(out);
    if scenarios.is_empty() {
        cmd.arg("--all");
    }
    for s in scenarios {
        cmd.args(["--scenario", s]);
    }
    let status = cmd.status().expect("run flexaxis faults");
    let rows: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("faults.json")).expect("faults.json written"),
    )
    .unwrap();
    let rows = rows.as_array().unwrap().clone();
    let all_pass = rows.iter().all(|r| r["pass"] == true);
    assert_eq!(
        status.success(),
        all_pass,
        "exit status 0 exactly when every verdict passes"
    );
    let timing: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("timing.json")).unwrap()).unwrap();
    assert_eq!(timing["profile"], "tolerant");
    rows
}

fn failed(rows: &[serde_json::Value]) -> Vec<String> {
    rows.iter()
        .filter(|r| r["pass"] != true)
        .map(|r| r["fault"].as_str().unwrap().to_string())
        .collect()
}

fn describe(rows: &[serde_json::Value], names: &[String]) -> String {
    rows.iter()
        .filter(|r| names.iter().any(|n| r["fault"] == n.as_str()))
        .map(|r| {
            format!(
                "{}: reaction {} (expected {}), note {}",
                r["fault"], r["reaction"], r["expect"], r["note"]
            )
        })
        .collect::<Vec<_>>()
        .join("\n")
}

#[test]
fn campaign_every_fault_kind_reacts_as_documented() {
    let base = std::env::temp_dir().join(format!("fx_faults_test_{}", std::process::id()));
    let out = base.join("all");
    let rows = campaign(&out, &[]);
    let catalogue = flexaxis::faults::catalogue::all_for_watchdog(
        flexaxis::faults::host::TOLERANT_WATCHDOG_MS * 1e-3,
    );
    assert_eq!(rows.len(), catalogue.len(), "one row per catalogue entry");
    let md = std::fs::read_to_string(out.join("faults.md")).unwrap();
    assert!(
        md.contains("Timing profile **tolerant**"),
        "the table says which limits ran"
    );
    for e in &catalogue {
        let row = rows
            .iter()
            .find(|r| r["fault"] == e.name())
            .unwrap_or_else(|| panic!("no row for {}", e.name()));
        assert_eq!(row["expect"], e.fault().expect.name());
        assert_eq!(row["kind"], e.fault().kind.name());
        assert!(
            md.contains(&format!("| {} |", e.name())),
            "{} in faults.md",
            e.name()
        );
    }
    let first = failed(&rows);
    if !first.is_empty() {
        eprintln!(
            "spoiled on the first pass, run again:\n{}",
            describe(&rows, &first)
        );
        let again = campaign(&base.join("again"), &first);
        let still = failed(&again);
        assert!(
            still.is_empty(),
            "faults that did not react as documented, twice:\n{}",
            describe(&again, &still)
        );
    }
    let _ = std::fs::remove_dir_all(&base);
}

#[test]
fn a_scenario_file_with_a_bad_field_is_refused_naming_it() {
    let dir = std::env::temp_dir().join(format!("fx_faults_bad_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("bad.toml");
    std::fs::write(
        &file,
        "[[fault]]\nname = \"x\"\nkind = \"io_latency\"\nat_s = 0.1\nmagnitude = 2.0\nexpect = \"degrade\"\n",
    )
    .unwrap();
    let out = Command::new(exe())
        .args(["run", "--quiet", "--faults"])
        .arg(&file)
        .arg("--out")
        .arg(dir.join("run"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("`magnitude` = 2"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
