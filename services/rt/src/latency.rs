//! Latency histograms in nanoseconds that the real-time loop can record into without
//! allocating, and the HdrHistogram interval log written outside the loop.
//!
//! The RT loop owns a [`LatencyHistogram`] created before the loop, records into it, and
//! periodically moves its contents into a preallocated histogram with
//! [`LatencyHistogram::take_interval`] for a non-RT thread to write with [`IntervalLog`].
//! This module must not decide budgets or raise events.

use hdrhistogram::serialization::interval_log::{IntervalLogWriterBuilder, Tag};
use hdrhistogram::serialization::V2Serializer;
use hdrhistogram::Histogram;
use serde::Serialize;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;
use std::time::{Duration, SystemTime};

/// Lowest trackable value, ns.
pub const LOW_NS: u64 = 1;
/// Highest trackable value, ns (1 s); larger values are recorded as 1 s and counted.
pub const HIGH_NS: u64 = 1_000_000_000;
/// Significant decimal digits kept (relative resolution 0.1 %).
pub const SIGFIG: u8 = 3;

/// A histogram with the fixed bounds above, as [`LatencyHistogram::take_interval`] expects.
pub fn new_histogram() -> Histogram<u64> {
    // The bounds are constants satisfying 1 <= low, 2 * low <= high, sigfig <= 5: cannot fail.
    Histogram::new_with_bounds(LOW_NS, HIGH_NS, SIGFIG).expect("constant valid bounds")
}

/// Percentiles of a histogram, ns.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Default)]
pub struct Percentiles {
    pub count: u64,
    pub min: u64,
    pub p50: u64,
    pub p99: u64,
    pub p999: u64,
    pub p9999: u64,
    pub max: u64,
    pub mean: f64,
    /// Values above [`HIGH_NS`], recorded as `HIGH_NS`.
    pub clamped: u64,
}

impl Percentiles {
    pub fn of(h: &Histogram<u64>, clamped: u64) -> Self {
        if h.is_empty() {
            return Self {
                clamped,
                ..Self::default()
            };
        }
        Self {
            count: h.len(),
            min: h.min(),
            p50: h.value_at_quantile(0.5),
            p99: h.value_at_quantile(0.99),
            p999: h.value_at_quantile(0.999),
            p9999: h.value_at_quantile(0.9999),
            max: h.max(),
            mean: h.mean(),
            clamped,
        }
    }
}

/// A nanosecond latency histogram whose `record` never allocates.
#[derive(Debug, Clone)]
pub struct LatencyHistogram {
    h: Histogram<u64>,
    clamped: u64,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self::new()
    }
}

impl LatencyHistogram {
    /// Allocates all buckets now (about 60 KiB), before any loop.
    pub fn new() -> Self {
        Self {
            h: new_histogram(),
            clamped: 0,
        }
    }

    /// Records one value, ns; values beyond [`HIGH_NS`] are clamped and counted, 0 counts as
    /// the lowest bucket. No allocation, no failure.
    #[inline]
    pub fn record(&mut self, ns: u64) {
        if ns > HIGH_NS {
            self.clamped += 1;
        }
        self.h.saturating_record(ns);
    }

    pub fn len(&self) -> u64 {
        self.h.len()
    }

    pub fn is_empty(&self) -> bool {
        self.h.is_empty()
    }

    /// Values recorded above [`HIGH_NS`].
    pub fn clamped(&self) -> u64 {
        self.clamped
    }

    pub fn summary(&self) -> Percentiles {
        Percentiles::of(&self.h, self.clamped)
    }

    pub fn histogram(&self) -> &Histogram<u64> {
        &self.h
    }

    /// Moves the recorded values into `into` (which is reset first; create it with
    /// [`new_histogram`]) and empties `self`. No allocation when `into` has the same bounds.
    /// Returns the number of values moved.
    pub fn take_interval(&mut self, into: &mut Histogram<u64>) -> u64 {
        into.reset();
        let n = self.h.len();
        // Same bounds on both sides, so `add` never resizes and cannot fail.
        let _ = into.add(&self.h);
        self.h.reset();
        n
    }

    /// Adds the values of `other` (e.g. a per-interval histogram into a whole-run one).
    pub fn absorb(&mut self, other: &Histogram<u64>) {
        let _ = self.h.add(other);
    }

    pub fn reset(&mut self) {
        self.h.reset();
        self.clamped = 0;
    }
}

/// Errors of the interval log.
#[derive(Debug, thiserror::Error)]
pub enum IntervalLogError {
    #[error("interval log {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("interval log {path}: histogram serialisation failed: {reason}")]
    Serialize { path: String, reason: String },
    #[error("interval log tag {tag:?} is invalid (no ',', ' ' or newline allowed)")]
    BadTag { tag: String },
}

/// A standard HdrHistogram interval log (V2 encoding, readable by HistogramLogAnalyzer and
/// `hdrhistogram::serialization::interval_log::IntervalLogIterator`). Values are ns. Used
/// outside the real-time loop only: writing allocates and does I/O.
pub struct IntervalLog {
    out: BufWriter<File>,
    serializer: V2Serializer,
    path: String,
}

impl IntervalLog {
    /// Creates (truncates) `path` and writes the header: `comment`, StartTime and BaseTime =
    /// now, so interval timestamps are offsets from the log's creation.
    pub fn create(path: &Path, comment: &str) -> Result<Self, IntervalLogError> {
        let p = path.display().to_string();
        let io = |source| IntervalLogError::Io {
            path: p.clone(),
            source,
        };
        let file = File::create(path).map_err(io)?;
        let mut out = BufWriter::new(file);
        let mut serializer = V2Serializer::new();
        let now = SystemTime::now();
        IntervalLogWriterBuilder::new()
            .add_comment(comment)
            .add_comment("values in nanoseconds")
            .with_start_time(now)
            .with_base_time(now)
            .begin_log_with(&mut out, &mut serializer)
            .map_err(io)?;
        Ok(Self {
            out,
            serializer,
            path: p,
        })
    }

    /// Appends one interval: `start` is its offset from the log's creation.
    pub fn write(
        &mut self,
        h: &Histogram<u64>,
        start: Duration,
        duration: Duration,
        tag: Option<&str>,
    ) -> Result<(), IntervalLogError> {
        let tag = match tag {
            Some(t) => Some(Tag::new(t).ok_or_else(|| IntervalLogError::BadTag { tag: t.into() })?),
            None => None,
        };
        // A builder without headers writes nothing itself: it only wraps the open file.
        let mut w = IntervalLogWriterBuilder::new()
            .begin_log_with(&mut self.out, &mut self.serializer)
            .map_err(|source| IntervalLogError::Io {
                path: self.path.clone(),
                source,
            })?;
        w.write_histogram(h, start, duration, tag)
            .map_err(|e| IntervalLogError::Serialize {
                path: self.path.clone(),
                reason: format!("{e:?}"),
            })
    }

    pub fn flush(&mut self) -> Result<(), IntervalLogError> {
        self.out.flush().map_err(|source| IntervalLogError::Io {
            path: self.path.clone(),
            source,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_of_a_uniform_ramp() {
        let mut h = LatencyHistogram::new();
        for v in 1..=10_000u64 {
            h.record(v * 1000);
        }
        let s = h.summary();
        assert_eq!(s.count, 10_000);
        // 3 significant digits: each quantile within 0.1 % of the exact order statistic.
        let close = |got: u64, exact: f64| ((got as f64 - exact) / exact).abs() <= 1e-3;
        assert!(close(s.p50, 5_000_000.0), "{}", s.p50);
        assert!(close(s.p99, 9_900_000.0), "{}", s.p99);
        assert!(close(s.p999, 9_990_000.0), "{}", s.p999);
        assert!(close(s.max, 10_000_000.0), "{}", s.max);
        assert!(close(s.min, 1000.0), "{}", s.min);
        assert!((s.mean - 5_000_500.0).abs() / 5_000_500.0 < 1e-3);
        assert_eq!(s.clamped, 0);
    }

    #[test]
    fn out_of_range_values_are_clamped_and_counted() {
        let mut h = LatencyHistogram::new();
        h.record(0);
        h.record(5 * HIGH_NS);
        let s = h.summary();
        assert_eq!(s.count, 2);
        assert_eq!(s.clamped, 1);
        assert!(s.max >= HIGH_NS && s.max <= HIGH_NS + HIGH_NS / 500);
    }

    #[test]
    fn take_interval_moves_everything() {
        let mut h = LatencyHistogram::new();
        let mut into = new_histogram();
        for v in [10u64, 20, 30] {
            h.record(v);
        }
        assert_eq!(h.take_interval(&mut into), 3);
        assert!(h.is_empty());
        assert_eq!(into.len(), 3);
        assert_eq!(into.max(), 30);
        h.record(7);
        assert_eq!(h.take_interval(&mut into), 1);
        assert_eq!(into.len(), 1, "reset before adding");
    }

    #[test]
    fn empty_summary_is_zero() {
        assert_eq!(LatencyHistogram::new().summary(), Percentiles::default());
    }
}
