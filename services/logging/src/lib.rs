//! Structured logs of the flexaxis processes: the one `tracing` subscriber each process
//! installs at the start of its `main` ([`init`]).
//!
//! - Level filter: `FLEXAXIS_LOG`, else `RUST_LOG`, else `info` ([`choose_filter`]), in
//!   `tracing_subscriber::EnvFilter` syntax (`warn`, `info,flexaxis_io=debug`).
//! - A human-readable console on stderr (compact; colours only when stderr is a terminal):
//!   a child's stderr is its `RUN_DIR/<role>.log`.
//! - With a run folder, one JSON object per line in `RUN_DIR/<process>.log.jsonl`
//!   ([`json_line`] has the layout), through a non-blocking writer: the event is queued, a
//!   helper thread (started here, so before any real-time setup: it inherits neither pinning
//!   nor SCHED_FIFO) writes it; a full queue drops lines rather than blocking. The launcher,
//!   which learns its run folder late and may run several runs, opens it with
//!   [`log_to_run_dir`].
//!
//! Nothing here may be called from a real-time loop (formatting allocates), and nothing reads
//! these logs back: state changes travel as typed events and summary files.

pub mod json_line;

pub use json_line::JsonLines;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::OnceLock;
use tracing_appender::non_blocking::{NonBlockingBuilder, WorkerGuard};
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;
use tracing_subscriber::{reload, EnvFilter, Layer, Registry};

/// The variable read first for the level filter.
pub const FLEXAXIS_LOG: &str = "FLEXAXIS_LOG";
/// The variable read when [`FLEXAXIS_LOG`] is unset or empty.
pub const RUST_LOG: &str = "RUST_LOG";
/// The filter when neither variable is set.
pub const DEFAULT_FILTER: &str = "info";
/// `RUN_DIR/<process>` + this: the JSON-lines log.
pub const LOG_FILE_SUFFIX: &str = ".log.jsonl";
/// Longest process name (it names a file).
pub const MAX_PROCESS_NAME: usize = 32;

/// Where the level filter came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FilterSource {
    FlexaxisLog,
    RustLog,
    Default,
}

impl FilterSource {
    /// The variable's name, or `"default"`.
    pub fn name(self) -> &'static str {
        match self {
            FilterSource::FlexaxisLog => FLEXAXIS_LOG,
            FilterSource::RustLog => RUST_LOG,
            FilterSource::Default => "default",
        }
    }
}

/// The filter directives in force and where they came from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FilterChoice {
    pub source: FilterSource,
    pub directives: String,
}

/// `FLEXAXIS_LOG` over `RUST_LOG` over [`DEFAULT_FILTER`]; a variable that is empty (or only
/// blanks) counts as unset.
pub fn choose_filter(flexaxis_log: Option<&str>, rust_log: Option<&str>) -> FilterChoice {
    let given = |v: Option<&str>| v.map(str::trim).filter(|v| !v.is_empty()).map(String::from);
    if let Some(directives) = given(flexaxis_log) {
        FilterChoice {
            source: FilterSource::FlexaxisLog,
            directives,
        }
    } else if let Some(directives) = given(rust_log) {
        FilterChoice {
            source: FilterSource::RustLog,
            directives,
        }
    } else {
        FilterChoice {
            source: FilterSource::Default,
            directives: DEFAULT_FILTER.to_string(),
        }
    }
}

/// `run_dir/<process>.log.jsonl`.
pub fn log_file_path(run_dir: &Path, process: &str) -> PathBuf {
    run_dir.join(format!("{process}{LOG_FILE_SUFFIX}"))
}

/// Why logging could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    #[error("{variable} = `{value}` is not a log filter: {reason}")]
    Filter {
        variable: &'static str,
        value: String,
        reason: String,
    },
    #[error(
        "process name `{name}` cannot name a log file: 1 to {MAX_PROCESS_NAME} characters of a-z, 0-9, `-`, `_`"
    )]
    ProcessName { name: String },
    #[error("creating the log file {path}: {source}")]
    File {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("a log subscriber is already installed in this process: {0}")]
    AlreadyInstalled(String),
    #[error("the log subscriber is gone: {0}")]
    SubscriberGone(String),
}

type FileLayer = Box<dyn Layer<Registry> + Send + Sync>;

/// The process's file slot: empty until a run folder is given.
struct FileSlot {
    process: String,
    handle: reload::Handle<Option<FileLayer>, Registry>,
    /// Bumped by each [`log_to_run_dir`], so an older [`RunLog`] dropped late leaves a newer
    /// one's file in place.
    generation: AtomicU64,
}

static FILE_SLOT: OnceLock<FileSlot> = OnceLock::new();

/// Keeps the process's logging alive: hold it for the life of `main` (dropping it flushes the
/// JSON-lines file).
#[must_use = "dropping the guard closes the log file"]
pub struct LogGuard {
    filter: FilterChoice,
    run_log: Option<RunLog>,
}

impl LogGuard {
    /// The filter in force.
    pub fn filter(&self) -> &FilterChoice {
        &self.filter
    }

    /// The JSON-lines file, when a run folder was given.
    pub fn file(&self) -> Option<&Path> {
        self.run_log.as_ref().map(RunLog::path)
    }
}

/// Installs the process's subscriber: the filter of [`choose_filter`] over the environment, the
/// console on stderr and, with `run_dir`, `run_dir/<process>.log.jsonl`. Once per process.
pub fn init(process: &str, run_dir: Option<&Path>) -> Result<LogGuard, LogError> {
    check_process_name(process)?;
    let filter = choose_filter(
        std::env::var(FLEXAXIS_LOG).ok().as_deref(),
        std::env::var(RUST_LOG).ok().as_deref(),
    );
    let env_filter = EnvFilter::builder()
        .parse(&filter.directives)
        .map_err(|e| LogError::Filter {
            variable: filter.source.name(),
            value: filter.directives.clone(),
            reason: e.to_string(),
        })?;
    let (slot, handle) = reload::Layer::new(None::<FileLayer>);
    let console = tracing_subscriber::fmt::layer()
        .compact()
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()));
    tracing_subscriber::registry()
        .with(slot)
        .with(env_filter)
        .with(console)
        .try_init()
        .map_err(|e| LogError::AlreadyInstalled(e.to_string()))?;
    FILE_SLOT
        .set(FileSlot {
            process: process.to_string(),
            handle,
            generation: AtomicU64::new(0),
        })
        .map_err(|_| LogError::AlreadyInstalled("the file slot is taken".into()))?;
    let run_log = match run_dir {
        Some(dir) => log_to_run_dir(dir)?,
        None => None,
    };
    Ok(LogGuard { filter, run_log })
}

fn check_process_name(name: &str) -> Result<(), LogError> {
    let ok = !name.is_empty()
        && name.len() <= MAX_PROCESS_NAME
        && name
            .bytes()
            .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-' || b == b'_');
    if ok {
        Ok(())
    } else {
        Err(LogError::ProcessName {
            name: name.to_string(),
        })
    }
}

/// The JSON-lines file of one run folder, written while this lives; dropping it stops the
/// writing and flushes what is queued.
#[must_use = "dropping the run log closes its file"]
pub struct RunLog {
    path: PathBuf,
    generation: u64,
    worker: Option<WorkerGuard>,
}

impl RunLog {
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for RunLog {
    fn drop(&mut self) {
        if let Some(slot) = FILE_SLOT.get() {
            if slot.generation.load(Ordering::SeqCst) == self.generation {
                let _ = slot.handle.reload(None);
            }
        }
        // Joins the writer thread once the queued lines are written.
        drop(self.worker.take());
    }
}

/// From now on (until the returned [`RunLog`] is dropped) the process's events also go to
/// `run_dir/<process>.log.jsonl`, replacing the file of an earlier call. `None` when [`init`]
/// was not called in this process (a library run in-process by a test): nothing is logged,
/// so no file is made.
pub fn log_to_run_dir(run_dir: &Path) -> Result<Option<RunLog>, LogError> {
    let Some(slot) = FILE_SLOT.get() else {
        return Ok(None);
    };
    let path = log_file_path(run_dir, &slot.process);
    let file = std::fs::File::create(&path).map_err(|source| LogError::File {
        path: path.clone(),
        source,
    })?;
    let (writer, worker) = NonBlockingBuilder::default()
        .lossy(true)
        .thread_name("flexaxis-log")
        .finish(file);
    let layer: FileLayer = tracing_subscriber::fmt::layer()
        .event_format(JsonLines::new(&slot.process))
        .with_ansi(false)
        .with_writer(writer)
        .boxed();
    let generation = slot.generation.fetch_add(1, Ordering::SeqCst) + 1;
    slot.handle
        .reload(Some(layer))
        .map_err(|e| LogError::SubscriberGone(e.to_string()))?;
    Ok(Some(RunLog {
        path,
        generation,
        worker: Some(worker),
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flexaxis_log_wins_over_rust_log_which_wins_over_the_default() {
        let both = choose_filter(Some("warn"), Some("debug"));
        assert_eq!(both.source, FilterSource::FlexaxisLog);
        assert_eq!(both.directives, "warn");
        let rust = choose_filter(None, Some("flexaxis_io=debug"));
        assert_eq!(rust.source, FilterSource::RustLog);
        assert_eq!(rust.directives, "flexaxis_io=debug");
        let none = choose_filter(None, None);
        assert_eq!(none.source, FilterSource::Default);
        assert_eq!(none.directives, DEFAULT_FILTER);
    }

    #[test]
    fn an_empty_variable_counts_as_unset() {
        assert_eq!(
            choose_filter(Some("  "), Some("error")).source,
            FilterSource::RustLog
        );
        assert_eq!(
            choose_filter(Some(""), Some("")).source,
            FilterSource::Default
        );
        assert_eq!(choose_filter(Some(" warn "), None).directives, "warn");
    }

    #[test]
    fn a_process_name_must_name_a_file() {
        assert!(check_process_name("virtual-drive").is_ok());
        assert!(check_process_name("io").is_ok());
        for bad in ["", "../io", "IO", "a b", &"x".repeat(MAX_PROCESS_NAME + 1)] {
            let e = check_process_name(bad).unwrap_err();
            assert!(e.to_string().contains(&format!("`{bad}`")), "{e}");
        }
    }

    #[test]
    fn the_file_is_named_after_the_process() {
        assert_eq!(
            log_file_path(Path::new("/runs/r1"), "io"),
            PathBuf::from("/runs/r1/io.log.jsonl")
        );
    }
}
