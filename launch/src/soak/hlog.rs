//! Reading the HdrHistogram interval logs (`*.hlog`) a run leaves: one histogram per second of
//! a metric, decoded into [`Interval`]s for the percentile-over-time plot and merged into one
//! distribution per metric.
//!
//! It only reads; it must not judge latencies against the budget.

use hdrhistogram::serialization::interval_log::{IntervalLogIterator, LogEntry};
use hdrhistogram::serialization::Deserializer;
use hdrhistogram::Histogram;
use std::path::Path;

/// One interval of a log: where it starts (from the log's creation) and its values, ns.
#[derive(Debug, Clone)]
pub struct Interval {
    pub start_s: f64,
    pub duration_s: f64,
    pub histogram: Histogram<u64>,
}

/// What could be read from one log.
#[derive(Debug, Clone)]
pub struct IntervalLog {
    pub intervals: Vec<Interval>,
    /// A last line cut short (the process was killed while writing) or an undecodable
    /// histogram: reading stops there and the count says so.
    pub unreadable: usize,
}

impl IntervalLog {
    /// Every interval added into one histogram with the runtime's bounds.
    pub fn merged(&self) -> Histogram<u64> {
        self.merged_within(f64::INFINITY)
    }

    /// The intervals that start within the first `seconds` of the log, merged (a turn's
    /// samples on the same length of time as another kind of turn).
    pub fn merged_within(&self, seconds: f64) -> Histogram<u64> {
        let mut total = flexaxis_rt::latency::new_histogram();
        for i in self.intervals.iter().filter(|i| i.start_s < seconds) {
            // Values were recorded with the same bounds (1 ns .. 1 s), so `add` cannot overflow.
            let _ = total.add(&i.histogram);
        }
        total
    }
}

#[derive(Debug, thiserror::Error)]
pub enum HlogError {
    #[error("reading interval log {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
}

/// Reads `path`; a missing or truncated tail is counted in [`IntervalLog::unreadable`].
pub fn read(path: &Path) -> Result<IntervalLog, HlogError> {
    let bytes = std::fs::read(path).map_err(|source| HlogError::Io {
        path: path.display().to_string(),
        source,
    })?;
    Ok(parse(&bytes))
}

/// Parses the text of an interval log.
pub fn parse(bytes: &[u8]) -> IntervalLog {
    let mut intervals = Vec::new();
    let mut unreadable = 0;
    let mut deserializer = Deserializer::new();
    for entry in IntervalLogIterator::new(bytes) {
        let Ok(entry) = entry else {
            unreadable += 1;
            break;
        };
        let LogEntry::Interval(h) = entry else {
            continue;
        };
        let decoded = decode_base64(h.encoded_histogram()).and_then(|raw| {
            deserializer
                .deserialize::<u64, _>(&mut std::io::Cursor::new(raw))
                .ok()
        });
        match decoded {
            Some(histogram) => intervals.push(Interval {
                start_s: h.start_timestamp().as_secs_f64(),
                duration_s: h.duration().as_secs_f64(),
                histogram,
            }),
            None => {
                unreadable += 1;
                break;
            }
        }
    }
    IntervalLog {
        intervals,
        unreadable,
    }
}

/// Standard base64 (RFC 4648 alphabet, `=` padding optional), as the interval log format
/// encodes its histograms. None on any other character or an impossible length.
pub fn decode_base64(text: &str) -> Option<Vec<u8>> {
    fn value(c: u8) -> Option<u32> {
        Some(match c {
            b'A'..=b'Z' => c - b'A',
            b'a'..=b'z' => c - b'a' + 26,
            b'0'..=b'9' => c - b'0' + 52,
            b'+' => 62,
            b'/' => 63,
            _ => return None,
        } as u32)
    }
    let body = text.trim_end_matches('=').as_bytes();
    if body.len() % 4 == 1 {
        return None;
    }
    let mut out = Vec::with_capacity(body.len() * 3 / 4);
    for chunk in body.chunks(4) {
        let mut acc = 0u32;
        for (i, &c) in chunk.iter().enumerate() {
            acc |= value(c)? << (18 - 6 * i);
        }
        // A chunk of n characters carries n - 1 whole bytes (n = 2, 3, 4).
        for i in 0..chunk.len() - 1 {
            out.push((acc >> (16 - 8 * i)) as u8);
        }
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use flexaxis_rt::latency::IntervalLog as Writer;
    use proptest::prelude::*;
    use std::time::Duration;

    fn encode_base64(bytes: &[u8]) -> String {
        const A: &[u8] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
        let mut s = String::new();
        for chunk in bytes.chunks(3) {
            let mut acc = 0u32;
            for (i, &b) in chunk.iter().enumerate() {
                acc |= (b as u32) << (16 - 8 * i);
            }
            for i in 0..4 {
                if i <= chunk.len() {
                    s.push(A[((acc >> (18 - 6 * i)) & 63) as usize] as char);
                } else {
                    s.push('=');
                }
            }
        }
        s
    }

    proptest! {
        #[test]
        fn base64_round_trips(bytes in proptest::collection::vec(any::<u8>(), 0..200)) {
            prop_assert_eq!(decode_base64(&encode_base64(&bytes)), Some(bytes));
        }
    }

    #[test]
    fn base64_known_vectors_and_refusals() {
        // RFC 4648 section 10.
        assert_eq!(decode_base64("Zm9vYmFy").unwrap(), b"foobar");
        assert_eq!(decode_base64("Zm9vYg==").unwrap(), b"foob");
        assert_eq!(decode_base64("Zm8=").unwrap(), b"fo");
        assert_eq!(decode_base64("Zg").unwrap(), b"f");
        assert_eq!(decode_base64("Zm9v!mFy"), None);
        assert_eq!(decode_base64("Zm9vY"), None);
    }

    #[test]
    fn reads_back_what_the_runtime_writes() {
        let dir = std::env::temp_dir().join(format!("flexaxis-hlog-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("x_wake.hlog");
        let mut w = Writer::create(&path, "test").unwrap();
        let mut expected = flexaxis_rt::latency::new_histogram();
        for k in 0..3u64 {
            let mut h = flexaxis_rt::latency::new_histogram();
            for v in 1..=100u64 {
                h.record(v * 1000 * (k + 1)).unwrap();
            }
            expected.add(&h).unwrap();
            w.write(
                &h,
                Duration::from_secs(k),
                Duration::from_secs(1),
                Some("wake"),
            )
            .unwrap();
        }
        w.flush().unwrap();
        drop(w);
        let log = read(&path).unwrap();
        assert_eq!(log.unreadable, 0);
        assert_eq!(log.intervals.len(), 3);
        for (k, i) in log.intervals.iter().enumerate() {
            assert!((i.start_s - k as f64).abs() < 1e-3);
            assert!((i.duration_s - 1.0).abs() < 1e-3);
            assert_eq!(i.histogram.len(), 100);
            assert_eq!(
                i.histogram.max(),
                expected.highest_equivalent(100_000 * (k as u64 + 1))
            );
        }
        let m = log.merged();
        assert_eq!(m.len(), 300);
        assert_eq!(m.value_at_quantile(0.5), expected.value_at_quantile(0.5));

        // A log cut in the middle of its last line keeps the complete intervals.
        let text = std::fs::read(&path).unwrap();
        let cut = parse(&text[..text.len() - 20]);
        assert_eq!(cut.intervals.len(), 2);
        assert_eq!(cut.unreadable, 1);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
