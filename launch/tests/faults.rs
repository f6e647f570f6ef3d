//! The fault campaign end to end: `flexaxis faults --all` once (one short run per fault kind,
//! plus the launcher-kill check), then every row of its `faults.json` is checked against the
//! catalogue's expected reaction. Runs about 4-6 minutes on a 2-core machine.
//!
//! No timing is asserted beyond the generous bound of the launcher-kill check (children gone
//! within 10 s, inside the campaign).

use std::path::PathBuf;
use std::process::Command;

fn exe() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_flexaxis"))
}

#[test]
#[ignore = "the whole campaign takes 5-16 minutes and fails on a loaded host (issue 4 is open): \
            cargo test -p flexaxis --test faults -- --ignored"]
fn campaign_every_fault_kind_reacts_as_documented() {
    let out = std::env::temp_dir().join(format!("fx_faults_test_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let status = Command::new(exe())
        .args(["faults", "--all", "--out"])
        .arg(&out)
        .status()
        .expect("run flexaxis faults");
    let rows: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("faults.json")).expect("faults.json written"),
    )
    .unwrap();
    let rows = rows.as_array().unwrap();
    let md = std::fs::read_to_string(out.join("faults.md")).unwrap();
    let catalogue = flexaxis::faults::catalogue::all();
    assert_eq!(rows.len(), catalogue.len(), "one row per catalogue entry");
    let mut failures = Vec::new();
    for e in &catalogue {
        let row = rows
            .iter()
            .find(|r| r["fault"] == e.name())
            .unwrap_or_else(|| panic!("no row for {}", e.name()));
        assert_eq!(row["expect"], e.fault().expect.name());
        assert!(
            md.contains(&format!("| {} |", e.name())),
            "{} in faults.md",
            e.name()
        );
        if row["pass"] != true || row["reaction"] != e.fault().expect.name() {
            failures.push(format!(
                "{}: reaction {} (expected {}), note {}",
                e.name(),
                row["reaction"],
                e.fault().expect.name(),
                row["note"]
            ));
        }
    }
    assert!(
        failures.is_empty(),
        "faults that did not react as documented:\n{}",
        failures.join("\n")
    );
    assert!(
        status.success(),
        "all verdicts pass, so the exit status is 0"
    );
    let _ = std::fs::remove_dir_all(&out);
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
