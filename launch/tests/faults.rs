//! The fault campaign end to end, on the real processes: `flexaxis faults --all --timing
//! tolerant` (one short run per catalogue entry, every fault kind, plus the launcher-kill
//! check), then every row of its `faults.json` is checked against the catalogue's expected
//! reaction. About 2 minutes on a 2-core machine.
//!
//! The tolerant timing profile is forced (not probed) so the test does not depend on how the
//! host happens to behave during the probe: it widens only the limits a host stall trips (see
//! `flexaxis::faults::host`). A failed row is run once more, by itself; it must not fail then.
//! A row the host spoiled in every attempt is `inconclusive`: allowed, never a pass, and printed
//! (straight to stderr, so a passing test shows it too) and counted in the test build's
//! `flexaxis-skipped-checks.txt`, which `.ci/run` prints. Nothing here asserts a duration.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;

fn exe() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_flexaxis"))
}

/// Keeps the run folders of the rows that failed on the first pass (the campaign folder is
/// removed when the test passes): under the test build's temporary folder, named by process
/// and row, printed. Best effort: a copy that fails loses only evidence.
fn keep_evidence(out: &Path, names: &[String]) {
    fn copy_dir(from: &Path, to: &Path) {
        let _ = std::fs::create_dir_all(to);
        for entry in std::fs::read_dir(from).into_iter().flatten().flatten() {
            let path = entry.path();
            let target = to.join(entry.file_name());
            match entry.file_type() {
                Ok(t) if t.is_dir() => copy_dir(&path, &target),
                Ok(t) if t.is_file() => {
                    let _ = std::fs::copy(&path, &target);
                }
                _ => {}
            }
        }
    }
    let keep = Path::new(env!("CARGO_TARGET_TMPDIR")).join("flexaxis-campaign-failures");
    for name in names {
        let to = keep.join(format!("{}-{name}", std::process::id()));
        copy_dir(&out.join(name), &to);
        eprintln!("kept the run folder of {name} in {}", to.display());
    }
}

/// Runs the campaign for `scenarios` (all when empty) into `out`; returns the rows.
fn campaign(out: &Path, scenarios: &[String]) -> Vec<serde_json::Value> {
    let _ = std::fs::remove_dir_all(out);
    let mut cmd = Command::new(exe());
    cmd.args(["faults", "--timing", "tolerant", "--attempts", "2", "--out"])
        .arg(out);
    if scenarios.is_empty() {
        cmd.arg("--all");
    }
    for s in scenarios {
        cmd.args(["--scenario", s]);
    }
    let status = cmd.status().expect("run flexaxis faults");
    let json: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("faults.json")).expect("faults.json written"),
    )
    .unwrap();
    let rows = json["rows"].as_array().unwrap().clone();
    let count = |v: &str| rows.iter().filter(|r| r["verdict"] == v).count() as u64;
    let (pass, fail, inconclusive, skipped) = (
        count("pass"),
        count("fail"),
        count("inconclusive"),
        count("skipped"),
    );
    assert_eq!(pass + fail + inconclusive + skipped, rows.len() as u64);
    assert_eq!(json["counts"]["pass"], pass);
    assert_eq!(json["counts"]["fail"], fail);
    assert_eq!(json["counts"]["inconclusive"], inconclusive);
    assert_eq!(json["counts"]["skipped"], skipped);
    // Only the rows over the wire may be skipped, and only without root.
    let root = unsafe { libc::geteuid() } == 0;
    for r in rows.iter().filter(|r| r["verdict"] == "skipped") {
        assert!(!root, "{} skipped as root: {}", r["fault"], r["note"]);
        assert!(
            r["note"].as_str().unwrap().contains("virtual drive"),
            "{}",
            r["note"]
        );
    }
    assert!(rows
        .iter()
        .all(|r| (r["pass"] == true) == (r["verdict"] == "pass")));
    let expected_code = if fail > 0 {
        1
    } else if inconclusive + skipped > 0 {
        3
    } else {
        0
    };
    assert_eq!(
        status.code(),
        Some(expected_code),
        "exit 0 when every row passes, 1 with a failed row, 3 with inconclusive ones"
    );
    let timing: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("timing.json")).unwrap()).unwrap();
    assert_eq!(timing["profile"], "tolerant");
    rows
}

fn with_verdict(rows: &[serde_json::Value], verdict: &str) -> Vec<String> {
    rows.iter()
        .filter(|r| r["verdict"] == verdict)
        .map(|r| r["fault"].as_str().unwrap().to_string())
        .collect()
}

/// A row the host spoiled in every attempt: reported, visibly and counted, never passed.
fn report_inconclusive(rows: &[serde_json::Value], names: &[String]) {
    let file = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("flexaxis-skipped-checks.txt");
    for r in rows.iter().filter(|r| {
        (r["verdict"] == "inconclusive" && names.iter().any(|n| r["fault"] == n.as_str()))
            || r["verdict"] == "skipped"
    }) {
        let why = if r["verdict"] == "skipped" {
            "not root"
        } else {
            "host stalled"
        };
        let line = format!(
            "SKIPPED ({why}): launch/tests/faults.rs: campaign row {}: {}: {}",
            r["fault"], r["verdict"], r["note"]
        );
        let _ = writeln!(std::io::stderr().lock(), "{line}");
        if let Ok(mut f) = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&file)
        {
            let _ = writeln!(f, "{line}");
        }
    }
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
    let mut inconclusive = with_verdict(&rows, "inconclusive");
    let mut final_rows = rows.clone();
    let first = with_verdict(&rows, "fail");
    if !first.is_empty() {
        eprintln!(
            "failed on the first pass, run again:\n{}",
            describe(&rows, &first)
        );
        keep_evidence(&out, &first);
        let again = campaign(&base.join("again"), &first);
        let still = with_verdict(&again, "fail");
        assert!(
            still.is_empty(),
            "faults that did not react as documented, twice:\n{}",
            describe(&again, &still)
        );
        inconclusive.extend(with_verdict(&again, "inconclusive"));
        final_rows.extend(again);
    }
    report_inconclusive(&final_rows, &inconclusive);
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
