//! `cyclictest` (rt-tests) as the machine's own wake-up latency limit: finding it, the command
//! line of one turn (same CPU, priority and period as the controller), running that turn
//! (bounded, Ctrl-C passed on), and its histogram output turned into an HdrHistogram comparable
//! with the controller's `wake` latency.
//!
//! It must not start or judge the runtime; the soak module decides when a turn runs.

use hdrhistogram::Histogram;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Upper end of cyclictest's histogram, us (`-h`): later values are only counted as overflows.
pub const HISTOGRAM_US: u32 = 20_000;

/// A cyclictest that answered `--help`.
#[derive(Debug, Clone)]
pub struct Cyclictest {
    pub program: PathBuf,
    /// First line of `--help`, e.g. `cyclictest V 2.40`.
    pub version: String,
}

/// Looks `program` up (a path, or a name searched on PATH) and asks it for `--help`; Err says
/// why it cannot be used, in words for the report.
pub fn detect(program: &Path) -> Result<Cyclictest, String> {
    let resolved = if program.components().count() > 1 {
        program.is_file().then(|| program.to_path_buf())
    } else {
        std::env::var_os("PATH").and_then(|paths| {
            std::env::split_paths(&paths)
                .map(|d| d.join(program))
                .find(|p| p.is_file())
        })
    };
    let Some(path) = resolved else {
        return Err(format!(
            "`{}` is not installed (not found on PATH); install rt-tests (`apt-get install -y rt-tests`) for the comparison",
            program.display()
        ));
    };
    let out = std::process::Command::new(&path)
        .arg("--help")
        .stdin(std::process::Stdio::null())
        .output()
        .map_err(|e| format!("`{}` could not be started: {e}", path.display()))?;
    let text =
        String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    let version = text
        .lines()
        .find(|l| l.to_ascii_lowercase().contains("cyclictest"))
        .unwrap_or("cyclictest (unknown version)")
        .trim()
        .to_string();
    if !text.contains("--histfile") {
        return Err(format!(
            "`{}` ({version}) has no --histfile option; rt-tests >= 1.0 is needed",
            path.display()
        ));
    }
    Ok(Cyclictest {
        program: path,
        version,
    })
}

/// cyclictest as the soak sees it: usable, or why not.
#[derive(Debug, Clone)]
pub(super) enum CyclictestStatus {
    Available(Cyclictest),
    Unavailable(String),
}

/// What one cyclictest turn measures: the controller's CPU, priority and period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TurnSpec {
    /// CPU to pin the measuring thread to; None: not pinned (as the controller).
    pub cpu: Option<usize>,
    /// SCHED_FIFO priority; 0: the normal scheduler.
    pub priority: i32,
    pub period_us: u32,
    pub duration: Duration,
}

/// cyclictest's arguments for one turn: memory locked, quiet, one thread on the controller's
/// CPU, its priority and period, clock_nanosleep on absolute deadlines (the default since
/// rt-tests 2.0, which dropped `-n`), for `duration` (whole seconds), histogram to `histfile`.
pub fn args(spec: &TurnSpec, histfile: &Path) -> Vec<String> {
    let mut a = vec!["-m".to_string(), "-q".to_string()];
    if let Some(cpu) = spec.cpu {
        a.push("-a".into());
        a.push(cpu.to_string());
    }
    if spec.priority > 0 {
        a.push("-p".into());
        a.push(spec.priority.to_string());
    } else {
        a.push("--policy=other".into());
    }
    a.push("-i".into());
    a.push(spec.period_us.to_string());
    a.push("-D".into());
    a.push(spec.duration.as_secs().max(1).to_string());
    a.push("-h".into());
    a.push(HISTOGRAM_US.to_string());
    a.push(format!("--histfile={}", histfile.display()));
    a
}

/// cyclictest's histogram of one thread, in its own units (us).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct CyclictestHistogram {
    /// (latency in whole us, samples) for every non-empty bucket below the histogram limit.
    pub buckets: Vec<(u32, u64)>,
    /// All samples: those in the buckets and the overflows.
    pub total: u64,
    pub min_us: u64,
    pub max_us: u64,
    /// Samples at or above [`HISTOGRAM_US`]: their value is unknown except the largest (max).
    pub overflows: u64,
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum HistogramError {
    #[error("cyclictest histogram line {line}: `{text}` is neither `LATENCY COUNT` nor a `# key: value` summary")]
    BadLine { line: usize, text: String },
    #[error("cyclictest histogram has no `# Max Latencies` summary (the run did not finish)")]
    NoSummary,
    #[error(
        "cyclictest histogram: {field} = {value} disagrees with the buckets ({buckets} samples)"
    )]
    Inconsistent {
        field: &'static str,
        value: u64,
        buckets: u64,
    },
}

/// Parses cyclictest's `--histfile` output for one thread: lines `LATENCY_US COUNT`, then
/// `# Total:`, `# Min Latencies:`, `# Avg Latencies:`, `# Max Latencies:`, `# Histogram
/// Overflows:`. Several threads (one column each) are merged: counts summed, min and max of all.
pub fn parse_histogram(text: &str) -> Result<CyclictestHistogram, HistogramError> {
    let mut h = CyclictestHistogram::default();
    let mut saw_max = false;
    let mut saw_total = false;
    for (n, raw) in text.lines().enumerate() {
        let line = raw.trim();
        if line.is_empty() {
            continue;
        }
        if let Some(rest) = line.strip_prefix('#') {
            let Some((key, value)) = rest.split_once(':') else {
                continue; // `# Histogram`
            };
            // One number per thread.
            let values: Option<Vec<u64>> = value
                .split_whitespace()
                .map(|v| v.parse::<u64>().ok())
                .collect();
            let values = values.filter(|v| !v.is_empty());
            match (key.trim(), values) {
                ("Total", Some(v)) => {
                    h.total = v.iter().sum();
                    saw_total = true;
                }
                ("Min Latencies", Some(v)) => h.min_us = v.into_iter().min().unwrap_or(0),
                ("Max Latencies", Some(v)) => {
                    h.max_us = v.into_iter().max().unwrap_or(0);
                    saw_max = true;
                }
                ("Histogram Overflows", Some(v)) => h.overflows = v.iter().sum(),
                // Avg, "Histogram Overflow at cycle number", "Thread N: ..." lists.
                _ => {}
            }
            continue;
        }
        let mut cols = line.split_whitespace().map(str::parse::<u64>);
        let bad = || HistogramError::BadLine {
            line: n + 1,
            text: raw.to_string(),
        };
        let latency = match cols.next() {
            Some(Ok(v)) if v <= u32::MAX as u64 => v as u32,
            _ => return Err(bad()),
        };
        let mut count = 0u64;
        let mut columns = 0;
        for c in cols {
            count += c.map_err(|_| bad())?;
            columns += 1;
        }
        if columns == 0 {
            return Err(bad());
        }
        if count > 0 {
            h.buckets.push((latency, count));
        }
    }
    if !saw_max {
        return Err(HistogramError::NoSummary);
    }
    // cyclictest's `Total` counts the samples in the buckets only, not the overflows.
    let in_buckets: u64 = h.buckets.iter().map(|b| b.1).sum();
    if saw_total && in_buckets != h.total {
        return Err(HistogramError::Inconsistent {
            field: "Total",
            value: h.total,
            buckets: in_buckets,
        });
    }
    h.total = in_buckets + h.overflows;
    Ok(h)
}

impl CyclictestHistogram {
    /// The same samples in ns. cyclictest truncates to whole us, so bucket `L` holds latencies
    /// in [L, L+1) us and is recorded at its middle, L us + 500 ns; the maximum likewise. Each
    /// overflow is recorded at the histogram limit except one at the reported maximum: a lower
    /// bound for the tail between them, exact for the maximum.
    pub fn to_hdr(&self) -> Histogram<u64> {
        let mut out = flexaxis_rt::latency::new_histogram();
        let ns = |us: u64| (us * 1000 + 500).min(flexaxis_rt::latency::HIGH_NS);
        for &(lat, count) in &self.buckets {
            out.saturating_record_n(ns(lat as u64), count);
        }
        if self.overflows > 0 {
            out.saturating_record_n(ns(HISTOGRAM_US as u64), self.overflows - 1);
            out.saturating_record(ns(self.max_us.max(HISTOGRAM_US as u64)));
        }
        out
    }
}

/// Runs one cyclictest turn and parses its histogram. Bounded: a cyclictest still running 30 s
/// after its duration is killed. Ctrl-C is passed on as SIGINT, on which cyclictest writes its
/// histogram and exits.
pub(super) fn run_turn(
    program: &Cyclictest,
    spec: &TurnSpec,
    histfile: &Path,
    log: &Path,
) -> Result<CyclictestHistogram, String> {
    use std::os::unix::process::CommandExt;
    let out = std::fs::File::create(log).map_err(|e| format!("creating {}: {e}", log.display()))?;
    let err = out.try_clone().map_err(|e| e.to_string())?;
    let args = args(spec, histfile);
    let mut cmd = std::process::Command::new(&program.program);
    cmd.args(&args)
        .stdin(std::process::Stdio::null())
        .stdout(out)
        .stderr(err);
    // SAFETY: prctl is async-signal-safe; the closure touches no memory of the parent.
    unsafe {
        cmd.pre_exec(|| {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL as libc::c_ulong);
            Ok(())
        });
    }
    let mut child = cmd
        .spawn()
        .map_err(|e| format!("starting {}: {e}", program.program.display()))?;
    let deadline = Instant::now() + spec.duration + Duration::from_secs(30);
    let mut signalled = false;
    let status = loop {
        match child.try_wait() {
            Ok(Some(s)) => break s,
            Ok(None) => {}
            Err(e) => return Err(format!("waiting for cyclictest: {e}")),
        }
        if crate::interrupt::requested() && !signalled {
            // SAFETY: our own child, not yet reaped.
            unsafe {
                libc::kill(child.id() as libc::pid_t, libc::SIGINT);
            }
            signalled = true;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            return Err(format!(
                "cyclictest did not finish within {} s of its {} s; killed",
                30,
                spec.duration.as_secs()
            ));
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let tail = || {
        std::fs::read_to_string(log)
            .unwrap_or_default()
            .lines()
            .rev()
            .take(3)
            .collect::<Vec<_>>()
            .join(" | ")
    };
    if !status.success() {
        return Err(format!(
            "`{} {}` exited with {status}: {}",
            program.program.display(),
            args.join(" "),
            tail()
        ));
    }
    let text = std::fs::read_to_string(histfile)
        .map_err(|e| format!("reading {}: {e}", histfile.display()))?;
    parse_histogram(&text).map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The head and tail of a real `cyclictest -m -q -a 1 -p 90 -i 1000 -D 2 -h 20000
    /// --histfile=F` file of rt-tests 2.40 on this VM (the zero buckets in between removed,
    /// which the parser skips anyway) and its overflow lines as written by a later turn that had
    /// 7 (the bucket counts add up to `Total`, the overflows come on top).
    const SAMPLE: &str = "# Histogram
000000 000000
000004 000002
000005 000020
000006 000054
000010 000154
000022 000003
000221 000001
019999 000000
# Total: 000000234
# Min Latencies: 00004
# Avg Latencies: 00012
# Max Latencies: 25000
# Histogram Overflows: 00002
# Histogram Overflow at cycle number:
# Thread 0: 01234 01500
";

    #[test]
    fn parses_buckets_summary_and_overflows() {
        let h = parse_histogram(SAMPLE).unwrap();
        assert_eq!(
            h.buckets,
            vec![(4, 2), (5, 20), (6, 54), (10, 154), (22, 3), (221, 1)]
        );
        assert_eq!(h.total, 234 + 2);
        assert_eq!(h.min_us, 4);
        assert_eq!(h.max_us, 25_000);
        assert_eq!(h.overflows, 2);
        let hdr = h.to_hdr();
        assert_eq!(hdr.len(), 236);
        // Median of 236: 2 + 20 + 54 = 76 < 118 <= 230, so bucket 10 us, recorded at 10.5 us.
        assert_eq!(hdr.value_at_quantile(0.5), hdr.highest_equivalent(10_500));
        assert_eq!(hdr.max(), hdr.highest_equivalent(25_000_500));
        assert_eq!(hdr.min(), hdr.lowest_equivalent(4_500));
        // The first overflow sits at the histogram limit, below the exact maximum.
        assert_eq!(
            hdr.count_between(20_000_000, 20_001_000) + hdr.count_between(25_000_000, 25_001_000),
            2
        );
    }

    #[test]
    fn refuses_what_is_not_a_finished_histogram() {
        assert_eq!(
            parse_histogram("000004 000002\n"),
            Err(HistogramError::NoSummary)
        );
        assert!(matches!(
            parse_histogram("000004 two\n# Max Latencies: 4\n"),
            Err(HistogramError::BadLine { line: 1, .. })
        ));
        assert!(matches!(
            parse_histogram("000004\n# Max Latencies: 4\n"),
            Err(HistogramError::BadLine { line: 1, .. })
        ));
        assert_eq!(
            parse_histogram("000004 000002\n# Total: 000000003\n# Max Latencies: 4\n"),
            Err(HistogramError::Inconsistent {
                field: "Total",
                value: 3,
                buckets: 2
            })
        );
    }

    #[test]
    fn columns_of_several_threads_are_merged() {
        let h = parse_histogram(
            "000003 000001 000002\n# Total: 000000001 000000002\n# Max Latencies: 00003 00003\n",
        )
        .unwrap();
        assert_eq!(h.buckets, vec![(3, 3)]);
        assert_eq!(h.total, 3);
        assert_eq!(h.max_us, 3);
    }

    #[test]
    fn command_line_of_a_turn() {
        let spec = TurnSpec {
            cpu: Some(1),
            priority: 90,
            period_us: 1000,
            duration: Duration::from_secs(20),
        };
        assert_eq!(
            args(&spec, Path::new("/r/h.txt")).join(" "),
            "-m -q -a 1 -p 90 -i 1000 -D 20 -h 20000 --histfile=/r/h.txt"
        );
        let spec = TurnSpec {
            cpu: None,
            priority: 0,
            ..spec
        };
        assert_eq!(
            args(&spec, Path::new("h")).join(" "),
            "-m -q --policy=other -i 1000 -D 20 -h 20000 --histfile=h"
        );
    }

    #[test]
    fn a_missing_program_says_so() {
        let e = detect(Path::new("/nonexistent/dir/cyclictest")).unwrap_err();
        assert!(e.contains("not installed"), "{e}");
    }
}
