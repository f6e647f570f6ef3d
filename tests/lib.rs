//! Shared fixtures of the cross-crate tests.

#[path = "src/virtual_runtime.rs"]
pub mod virtual_runtime;

use std::io::Write;

/// File (in the test build's temporary folder) where every check skipped because the host
/// stalled is counted, one line each; `.ci/run` prints it after the tests.
pub const SKIPPED_FILE: &str = "flexaxis-skipped-checks.txt";

/// Reports a check `what` of test `test` as skipped, with `why`: written straight to the
/// process's stderr (the test harness captures only `eprintln!`, so this shows even for a test
/// that passes) and appended to [`SKIPPED_FILE`] under `tmp_dir`. Never a silent pass.
pub fn report_skipped(tmp_dir: &std::path::Path, test: &str, what: &str, why: &str) {
    let line = format!("SKIPPED (host stalled): {test}: {what}: {why}");
    let _ = writeln!(std::io::stderr().lock(), "{line}");
    if let Ok(mut f) = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(tmp_dir.join(SKIPPED_FILE))
    {
        let _ = writeln!(f, "{line}");
    }
}

/// A fresh, empty folder under the system's temporary folder, removed on drop (and so on a
/// failing test's unwinding too).
pub struct TempDir(pub std::path::PathBuf);

impl TempDir {
    /// `flexaxis-test-<tag>-<pid>`, emptied first.
    pub fn new(tag: &str) -> Self {
        let p = std::env::temp_dir().join(format!("flexaxis-test-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).unwrap();
        TempDir(p)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A run folder's JSON file; panics naming the file when it is missing or does not parse.
pub fn read_json(p: &std::path::Path) -> serde_json::Value {
    let text = std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}
