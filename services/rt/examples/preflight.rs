//! Prints the preflight report of this machine after applying the default real-time setup on
//! CPU 1 (or the last CPU) for a moment, then measures wake-up latency of a 1 kHz `Periodic`
//! loop for 2 s. A diagnostic, not a test: nothing is asserted.

use flexaxis_rt::sched;
use flexaxis_rt::{LatencyHistogram, Periodic, RtSetup};

fn main() {
    let cpu = *sched::available_cpus().last().unwrap_or(&0);
    let handle = std::thread::spawn(move || {
        let setup = RtSetup {
            cpu: Some(cpu),
            ..RtSetup::default()
        };
        let applied = setup.apply();
        print!("{}", applied.preflight.render());
        let mut wake = LatencyHistogram::new();
        let mut p = Periodic::new(1_000_000);
        for _ in 0..2000 {
            wake.record(p.wait().latency_ns());
        }
        let _ = sched::set_normal();
        let s = wake.summary();
        println!(
            "wake latency over {} periods: p50 {} ns, p99 {} ns, p99.9 {} ns, max {} ns, missed {}",
            s.count,
            s.p50,
            s.p99,
            s.p999,
            s.max,
            p.missed_total()
        );
    });
    let _ = handle.join();
}
