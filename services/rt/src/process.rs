//! Conventions every flexaxis process follows, so the launcher can start, watch and stop them the
//! same way: command-line arguments, the `READY` handshake, stop signals, dying with the parent,
//! and the latency recorder that runs beside the real-time loop.
//!
//! A process is started as `<program> --config FILE --namespace NS --root DIR --run-dir DIR
//! --epoch-ns T [--parent-pid P] [--faults FILE]`, `FILE` the run description the launcher
//! resolved (`run.toml`: every axis, its limits and budget). It prints its preflight on
//! stderr, then exactly one line `READY` on stdout once its ports exist and its real-time setup
//! is done. SIGTERM or SIGINT from the launcher (or any signal once the launcher is gone) asks it
//! to finish: it leaves its loop, writes its files and exits 0. While the launcher lives, a
//! SIGINT or SIGTERM from anyone else (a terminal's Ctrl-C to the process group, a service
//! manager signalling every process of the unit) is counted and ignored: only the launcher
//! stops the axis, in order.

use crate::latency::{new_histogram, IntervalLog, Percentiles};
use crate::EventQueue;
use hdrhistogram::Histogram;
use serde::Serialize;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicI32, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// Arguments common to every process.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ProcessArgs {
    /// The run description the launcher resolved (`run.toml`, `ipc_types::run`).
    pub config: PathBuf,
    /// The run's iceoryx2 namespace (prefix).
    pub namespace: String,
    /// The run's iceoryx2 root folder.
    pub root: PathBuf,
    /// Where the process writes its files (preflight, latency logs and summaries).
    pub run_dir: PathBuf,
    /// CLOCK_MONOTONIC ns of the run's time origin: sample instants are epoch + k * Ts.
    pub epoch_ns: u64,
    /// The launcher's pid: the process exits when it is gone.
    pub parent_pid: Option<i32>,
    /// A fault-injection scenario (`flexaxis run --faults`): injected only when given here,
    /// never because a file happens to be in the run folder.
    pub faults: Option<PathBuf>,
}

/// Why the arguments were refused.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum ArgsError {
    #[error("missing argument {0}")]
    Missing(&'static str),
    #[error("argument {flag} has no value")]
    NoValue { flag: String },
    #[error("invalid value `{value}` for {flag}: {reason}")]
    Invalid {
        flag: &'static str,
        value: String,
        reason: &'static str,
    },
    #[error("unknown argument `{0}`")]
    Unknown(String),
}

impl ProcessArgs {
    /// Parses `--flag value` pairs (no program name).
    pub fn parse<I: IntoIterator<Item = String>>(args: I) -> Result<Self, ArgsError> {
        let mut config = None;
        let mut namespace = None;
        let mut root = None;
        let mut run_dir = None;
        let mut epoch_ns = None;
        let mut parent_pid = None;
        let mut faults = None;
        let mut it = args.into_iter();
        while let Some(flag) = it.next() {
            let mut value = || {
                it.next()
                    .ok_or_else(|| ArgsError::NoValue { flag: flag.clone() })
            };
            match flag.as_str() {
                "--config" => config = Some(PathBuf::from(value()?)),
                "--namespace" => namespace = Some(value()?),
                "--root" => root = Some(PathBuf::from(value()?)),
                "--run-dir" => run_dir = Some(PathBuf::from(value()?)),
                "--faults" => faults = Some(PathBuf::from(value()?)),
                "--epoch-ns" => {
                    let v = value()?;
                    epoch_ns = Some(v.parse::<u64>().map_err(|_| ArgsError::Invalid {
                        flag: "--epoch-ns",
                        value: v.clone(),
                        reason: "not an unsigned integer",
                    })?);
                }
                "--parent-pid" => {
                    let v = value()?;
                    parent_pid = Some(v.parse::<i32>().map_err(|_| ArgsError::Invalid {
                        flag: "--parent-pid",
                        value: v.clone(),
                        reason: "not a pid",
                    })?);
                }
                _ => return Err(ArgsError::Unknown(flag)),
            }
        }
        Ok(Self {
            config: config.ok_or(ArgsError::Missing("--config"))?,
            namespace: namespace.ok_or(ArgsError::Missing("--namespace"))?,
            root: root.ok_or(ArgsError::Missing("--root"))?,
            run_dir: run_dir.ok_or(ArgsError::Missing("--run-dir"))?,
            epoch_ns: epoch_ns.ok_or(ArgsError::Missing("--epoch-ns"))?,
            parent_pid,
            faults,
        })
    }

    /// The argument list [`ProcessArgs::parse`] reads back.
    pub fn to_args(&self) -> Vec<String> {
        let mut v = vec![
            "--config".into(),
            self.config.display().to_string(),
            "--namespace".into(),
            self.namespace.clone(),
            "--root".into(),
            self.root.display().to_string(),
            "--run-dir".into(),
            self.run_dir.display().to_string(),
            "--epoch-ns".into(),
            self.epoch_ns.to_string(),
        ];
        if let Some(p) = self.parent_pid {
            v.push("--parent-pid".into());
            v.push(p.to_string());
        }
        if let Some(p) = &self.faults {
            v.push("--faults".into());
            v.push(p.display().to_string());
        }
        v
    }
}

/// Tells the launcher the process is set up: one line `READY` on stdout.
pub fn announce_ready() {
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "READY");
    let _ = out.flush();
}

static STOP: AtomicBool = AtomicBool::new(false);
/// The launcher's pid (0: none given: every stop signal counts).
static LAUNCHER: AtomicI32 = AtomicI32::new(0);
static IGNORED_SIGNALS: AtomicU64 = AtomicU64::new(0);

extern "C" fn on_stop_signal(_: libc::c_int, info: *mut libc::siginfo_t, _: *mut libc::c_void) {
    let launcher = LAUNCHER.load(Ordering::SeqCst);
    // SAFETY: the kernel passes a valid siginfo to an SA_SIGINFO handler; si_pid and getppid
    // are async-signal-safe reads.
    let (sender, parent) = unsafe { ((*info).si_pid(), libc::getppid()) };
    // The parent-death signal comes from the dying launcher; after it, the parent is another.
    if launcher == 0 || sender == launcher || parent != launcher {
        STOP.store(true, Ordering::SeqCst);
    } else {
        IGNORED_SIGNALS.fetch_add(1, Ordering::SeqCst);
    }
}

/// Installs SIGTERM/SIGINT handlers that set the stop flag when the signal comes from the
/// launcher `parent_pid` (or when the launcher is gone), and asks the kernel to send SIGTERM
/// when the parent dies (`PR_SET_PDEATHSIG`). If the parent is already gone, stops at once.
pub fn install_stop_handlers(parent_pid: Option<i32>) {
    LAUNCHER.store(parent_pid.unwrap_or(0), Ordering::SeqCst);
    // SAFETY: the handler only reads the siginfo and stores to atomics (async-signal-safe);
    // the sigaction struct is fully initialised before use.
    unsafe {
        let mut sa: libc::sigaction = std::mem::zeroed();
        sa.sa_sigaction = on_stop_signal
            as extern "C" fn(libc::c_int, *mut libc::siginfo_t, *mut libc::c_void)
            as libc::sighandler_t;
        sa.sa_flags = libc::SA_SIGINFO | libc::SA_RESTART;
        libc::sigemptyset(&mut sa.sa_mask);
        libc::sigaction(libc::SIGTERM, &sa, std::ptr::null_mut());
        libc::sigaction(libc::SIGINT, &sa, std::ptr::null_mut());
        libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
    }
    if let Some(p) = parent_pid {
        // SAFETY: getppid has no preconditions.
        if unsafe { libc::getppid() } != p {
            STOP.store(true, Ordering::SeqCst);
        }
    }
}

/// SIGINT/SIGTERM from someone other than the launcher while it lived, ignored.
pub fn ignored_stop_signals() -> u64 {
    IGNORED_SIGNALS.load(Ordering::SeqCst)
}

/// True once a stop was asked for (signal or parent death). One atomic load: fine in the loop.
#[inline]
pub fn stop_requested() -> bool {
    STOP.load(Ordering::Relaxed)
}

/// Asks the process's own loops to stop (e.g. on a fatal error in a helper thread).
pub fn request_stop() {
    STOP.store(true, Ordering::SeqCst);
}

/// One cycle's latencies, pushed by the real-time loop into the recorder's queue.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LatencySample {
    /// CLOCK_MONOTONIC ns of the cycle.
    pub t_ns: u64,
    /// One value per metric, ns; `u64::MAX` means "no value this cycle".
    pub values: [u64; MAX_METRICS],
}

/// Most metrics one process records.
pub const MAX_METRICS: usize = 6;

/// Summary of one metric, written to `<process>_latency.json`.
#[derive(Debug, Clone, Serialize)]
pub struct MetricSummary {
    pub name: &'static str,
    #[serde(flatten)]
    pub percentiles: Percentiles,
    /// (percentile in %, value ns) pairs for plotting the distribution.
    pub distribution: Vec<(f64, u64)>,
    /// Samples the real-time loop could not hand over (queue full).
    pub dropped: u64,
}

/// Percentiles at which the distribution is tabulated.
pub const DISTRIBUTION_PERCENTILES: [f64; 12] = [
    0.0, 10.0, 50.0, 90.0, 99.0, 99.9, 99.99, 99.999, 99.9999, 99.99999, 99.999999, 100.0,
];

/// The non-real-time side of a process's latency measurement: drains [`LatencySample`]s, keeps
/// one HdrHistogram per metric, writes a standard interval log per metric every second and a
/// JSON summary at the end.
pub struct LatencyRecorder {
    queue: Arc<EventQueue<LatencySample>>,
    done: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<std::io::Result<Vec<MetricSummary>>>>,
}

impl LatencyRecorder {
    /// Starts the recorder thread for `metrics` (names, at most [`MAX_METRICS`]); files go to
    /// `run_dir/<process>_<metric>.hlog` and `run_dir/<process>_latency.json`.
    pub fn start(
        process: &'static str,
        metrics: &'static [&'static str],
        run_dir: &Path,
    ) -> std::io::Result<Self> {
        assert!(
            metrics.len() <= MAX_METRICS,
            "at most {MAX_METRICS} metrics"
        );
        std::fs::create_dir_all(run_dir)?;
        let queue = Arc::new(EventQueue::new(16_384));
        let done = Arc::new(AtomicBool::new(false));
        let (q, d, dir) = (queue.clone(), done.clone(), run_dir.to_path_buf());
        let thread = std::thread::Builder::new()
            .name(format!("{process}-latency"))
            .spawn(move || record_loop(process, metrics, &dir, &q, &d))?;
        Ok(Self {
            queue,
            done,
            thread: Some(thread),
        })
    }

    /// The queue the real-time loop pushes into (never blocks, never allocates).
    pub fn queue(&self) -> Arc<EventQueue<LatencySample>> {
        self.queue.clone()
    }

    /// Drains what is left, writes the summary and returns it.
    pub fn finish(mut self) -> std::io::Result<Vec<MetricSummary>> {
        self.done.store(true, Ordering::SeqCst);
        match self.thread.take().map(|t| t.join()) {
            Some(Ok(r)) => r,
            Some(Err(_)) => Err(std::io::Error::other("latency recorder thread panicked")),
            None => Ok(Vec::new()),
        }
    }
}

fn record_loop(
    process: &'static str,
    metrics: &'static [&'static str],
    dir: &Path,
    queue: &EventQueue<LatencySample>,
    done: &AtomicBool,
) -> std::io::Result<Vec<MetricSummary>> {
    let mut totals: Vec<Histogram<u64>> = metrics.iter().map(|_| new_histogram()).collect();
    let mut intervals: Vec<Histogram<u64>> = metrics.iter().map(|_| new_histogram()).collect();
    let mut logs = Vec::new();
    for m in metrics {
        let path = dir.join(format!("{process}_{m}.hlog"));
        logs.push(
            IntervalLog::create(&path, &format!("flexaxis {process} {m} latency, ns"))
                .map_err(|e| std::io::Error::other(e.to_string()))?,
        );
    }
    let start = std::time::Instant::now();
    let mut interval_start = Duration::ZERO;
    let mut last_flush = std::time::Instant::now();
    loop {
        let finishing = done.load(Ordering::SeqCst);
        queue.drain(|s: LatencySample| {
            for (i, &v) in s.values.iter().take(metrics.len()).enumerate() {
                if v != u64::MAX {
                    let v = v.clamp(1, 1_000_000_000);
                    let _ = totals[i].record(v);
                    let _ = intervals[i].record(v);
                }
            }
        });
        if finishing || last_flush.elapsed() >= Duration::from_secs(1) {
            let now = start.elapsed();
            for (i, log) in logs.iter_mut().enumerate() {
                if !intervals[i].is_empty() {
                    log.write(
                        &intervals[i],
                        interval_start,
                        now - interval_start,
                        Some(metrics[i]),
                    )
                    .map_err(|e| std::io::Error::other(e.to_string()))?;
                    intervals[i].reset();
                }
                log.flush()
                    .map_err(|e| std::io::Error::other(e.to_string()))?;
            }
            interval_start = now;
            last_flush = std::time::Instant::now();
        }
        if finishing {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let dropped = queue.dropped();
    let summaries: Vec<MetricSummary> = metrics
        .iter()
        .zip(&totals)
        .map(|(name, h)| MetricSummary {
            name,
            percentiles: Percentiles::of(h, 0),
            distribution: DISTRIBUTION_PERCENTILES
                .iter()
                .map(|&p| {
                    (
                        p,
                        if h.is_empty() {
                            0
                        } else {
                            h.value_at_quantile(p / 100.0)
                        },
                    )
                })
                .collect(),
            dropped,
        })
        .collect();
    let path = dir.join(format!("{process}_latency.json"));
    let text = serde_json::to_string_pretty(&summaries).map_err(std::io::Error::other)?;
    std::fs::write(path, text + "\n")?;
    Ok(summaries)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn args_round_trip_and_errors_name_the_flag() {
        let a = ProcessArgs {
            config: "/tmp/c.toml".into(),
            namespace: "fx_x_".into(),
            root: "/tmp/r".into(),
            run_dir: "/tmp/d".into(),
            epoch_ns: 42,
            parent_pid: Some(7),
            faults: Some("/tmp/d/faults.toml".into()),
        };
        assert_eq!(ProcessArgs::parse(a.to_args()).unwrap(), a);
        let e = ProcessArgs::parse(["--config".to_string()]).unwrap_err();
        assert!(e.to_string().contains("--config"), "{e}");
        let e = ProcessArgs::parse(["--bogus".to_string(), "1".into()]).unwrap_err();
        assert_eq!(e, ArgsError::Unknown("--bogus".into()));
        let mut args = a.to_args();
        args[9] = "soon".into();
        let e = ProcessArgs::parse(args).unwrap_err();
        assert!(
            e.to_string().contains("--epoch-ns") && e.to_string().contains("soon"),
            "{e}"
        );
    }

    #[test]
    fn recorder_writes_logs_and_summary() {
        let dir = std::env::temp_dir().join(format!("flexaxis-rt-rec-{}", std::process::id()));
        let rec = LatencyRecorder::start("unit", &["wake", "compute"], &dir).unwrap();
        let q = rec.queue();
        for i in 1..=1000u64 {
            let mut s = LatencySample {
                t_ns: i,
                values: [u64::MAX; MAX_METRICS],
            };
            s.values[0] = i * 1000;
            if i % 2 == 0 {
                s.values[1] = 500;
            }
            assert!(q.push(s));
        }
        let summaries = rec.finish().unwrap();
        assert_eq!(summaries[0].percentiles.count, 1000);
        assert_eq!(summaries[1].percentiles.count, 500);
        assert!(summaries[0].percentiles.max >= 999_000);
        assert!(dir.join("unit_wake.hlog").exists());
        let json = std::fs::read_to_string(dir.join("unit_latency.json")).unwrap();
        assert!(json.contains("\"compute\""), "{json}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
