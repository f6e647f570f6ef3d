//! The interval log is a standard HdrHistogram log: it parses back with hdrhistogram's own
//! reader and decodes to the histograms written.

use flexaxis_rt::latency::{new_histogram, IntervalLog, LatencyHistogram};
use hdrhistogram::serialization::interval_log::{IntervalLogIterator, LogEntry};
use hdrhistogram::serialization::Deserializer;
use std::time::Duration;

#[test]
fn written_intervals_read_back() {
    let dir = std::env::temp_dir().join(format!("flexaxis_rt_log_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("wake.hlog");
    let mut log = IntervalLog::create(&path, "flexaxis wake latency").unwrap();
    let mut live = LatencyHistogram::new();
    let mut interval = new_histogram();
    for k in 0..3u64 {
        for v in 1..=100u64 {
            live.record(v * 1000 * (k + 1));
        }
        live.take_interval(&mut interval);
        log.write(
            &interval,
            Duration::from_secs(k),
            Duration::from_secs(1),
            Some("wake"),
        )
        .unwrap();
    }
    assert!(log
        .write(&interval, Duration::ZERO, Duration::ZERO, Some("bad tag"))
        .is_err());
    log.flush().unwrap();
    drop(log);

    let bytes = std::fs::read(&path).unwrap();
    let text = String::from_utf8(bytes.clone()).unwrap();
    assert!(text.starts_with("#flexaxis wake latency\n"));
    assert!(text.contains("#[StartTime: "));
    let mut de = Deserializer::new();
    let mut maxima = Vec::new();
    for entry in IntervalLogIterator::new(&bytes) {
        if let LogEntry::Interval(h) = entry.unwrap() {
            assert_eq!(h.tag().unwrap().as_str(), "wake");
            use base64::Engine as _;
            let raw = base64::engine::general_purpose::STANDARD
                .decode(h.encoded_histogram())
                .unwrap();
            let back: hdrhistogram::Histogram<u64> =
                de.deserialize(&mut std::io::Cursor::new(raw)).unwrap();
            assert_eq!(back.len(), 100);
            maxima.push(back.max());
        }
    }
    assert_eq!(maxima.len(), 3);
    for (k, m) in maxima.iter().enumerate() {
        let exact = 100_000.0 * (k + 1) as f64;
        assert!((*m as f64 - exact).abs() / exact < 1e-3, "{m} vs {exact}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
