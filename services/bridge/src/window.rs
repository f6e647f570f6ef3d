//! The newest latency samples of each metric, for the status's percentiles: a fixed ring per
//! metric, sorted only when asked.

use crate::wire::LatencyFigures;

/// Samples kept per metric (one second at 1 kHz).
pub const WINDOW: usize = 1000;

/// A ring of the newest [`WINDOW`] samples, ns.
#[derive(Debug, Clone)]
pub struct LatencyWindow {
    ring: Vec<u64>,
    next: usize,
    total: u64,
}

impl Default for LatencyWindow {
    fn default() -> Self {
        Self {
            ring: Vec::with_capacity(WINDOW),
            next: 0,
            total: 0,
        }
    }
}

impl LatencyWindow {
    pub fn push(&mut self, ns: u64) {
        if self.ring.len() < WINDOW {
            self.ring.push(ns);
        } else {
            self.ring[self.next] = ns;
        }
        self.next = (self.next + 1) % WINDOW;
        self.total += 1;
    }

    /// Nearest-rank percentiles of the samples held (`samples` counts all ever pushed).
    pub fn figures(&self) -> LatencyFigures {
        if self.ring.is_empty() {
            return LatencyFigures::default();
        }
        let mut v = self.ring.clone();
        v.sort_unstable();
        let rank = |q: f64| v[((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1];
        LatencyFigures {
            samples: self.total,
            p50_us: rank(0.5) as f64 * 1e-3,
            p99_us: rank(0.99) as f64 * 1e-3,
            max_us: *v.last().unwrap() as f64 * 1e-3,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn percentiles_of_a_known_set() {
        let mut w = LatencyWindow::default();
        for i in 1..=100u64 {
            w.push(i * 1000);
        }
        let f = w.figures();
        assert_eq!(
            (f.samples, f.p50_us, f.p99_us, f.max_us),
            (100, 50.0, 99.0, 100.0)
        );
    }

    proptest! {
        #[test]
        fn only_the_newest_window_counts(xs in proptest::collection::vec(0u64..10_000_000, 1..3000)) {
            let mut w = LatencyWindow::default();
            for &x in &xs { w.push(x); }
            let newest = &xs[xs.len().saturating_sub(WINDOW)..];
            let f = w.figures();
            prop_assert_eq!(f.samples, xs.len() as u64);
            prop_assert_eq!(f.max_us, *newest.iter().max().unwrap() as f64 * 1e-3);
            prop_assert!(f.p50_us <= f.p99_us && f.p99_us <= f.max_us);
        }
    }
}
