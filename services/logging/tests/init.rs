//! The installed subscriber, end to end in one process (a process installs it once, so this is
//! one test): a bad filter is refused naming its variable, `FLEXAXIS_LOG` is the one in force
//! over `RUST_LOG`, events at its level reach the run folder's JSON lines and those below do
//! not, and a second run folder takes over from the first.

use flexaxis_logging::{init, log_file_path, log_to_run_dir, FilterSource, LogError};
use serde_json::Value;
use std::path::{Path, PathBuf};

struct TempDir(PathBuf);

impl TempDir {
    fn new(tag: &str) -> Self {
        let p = std::env::temp_dir().join(format!("flexaxis-logging-{tag}-{}", std::process::id()));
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

fn messages(dir: &Path) -> Vec<(String, String)> {
    let text = std::fs::read_to_string(log_file_path(dir, "probe")).unwrap();
    text.lines()
        .map(|l| {
            let v: Value = serde_json::from_str(l).unwrap_or_else(|e| panic!("{l}: {e}"));
            assert_eq!(v["process"], "probe", "{l}");
            (
                v["level"].as_str().unwrap().to_string(),
                v["fields"]["message"].as_str().unwrap().to_string(),
            )
        })
        .collect()
}

#[test]
fn the_process_subscriber_filters_and_writes_json_lines_per_run_folder() {
    let (first, second) = (TempDir::new("first"), TempDir::new("second"));
    std::env::set_var("RUST_LOG", "trace");
    std::env::set_var("FLEXAXIS_LOG", "flexaxis_io=loud");
    match init("probe", Some(&first.0)) {
        Err(LogError::Filter { variable, .. }) => assert_eq!(variable, "FLEXAXIS_LOG"),
        Err(e) => panic!("{e}"),
        Ok(_) => panic!("a filter with level `loud` was accepted"),
    }
    std::env::set_var("FLEXAXIS_LOG", "info");
    let guard = init("probe", Some(&first.0)).unwrap();
    assert_eq!(guard.filter().source, FilterSource::FlexaxisLog);
    assert!(matches!(
        init("probe", None),
        Err(LogError::AlreadyInstalled(_))
    ));
    tracing::info!(axis = "x", "into the first");
    tracing::debug!("below the filter");
    let run = log_to_run_dir(&second.0)
        .unwrap()
        .expect("a subscriber is installed");
    tracing::warn!("into the second");
    drop(run);
    tracing::error!("after the second closed");
    drop(guard);

    assert_eq!(
        messages(&first.0),
        [("INFO".to_string(), "into the first".to_string())]
    );
    assert_eq!(
        messages(&second.0),
        [("WARN".to_string(), "into the second".to_string())]
    );
}
