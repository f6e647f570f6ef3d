//! The hot-path operations do not allocate: a counting global allocator (per thread, so the
//! test harness's own threads do not interfere) over many steady-state calls.

use flexaxis_rt::alloc_count::{count, CountingAllocator};
use flexaxis_rt::latency::{new_histogram, LatencyHistogram};
use flexaxis_rt::{EventQueue, Periodic};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

fn allocations_during(f: impl FnOnce()) -> u64 {
    count(f).0
}

#[test]
fn the_counter_counts() {
    // Guards against a test that cannot fail: a Vec push does allocate.
    assert!(allocations_during(|| std::hint::black_box(vec![1u8; 16]).clear()) >= 1);
}

#[test]
fn record_does_not_allocate() {
    let mut h = LatencyHistogram::new();
    let n = allocations_during(|| {
        for i in 0..100_000u64 {
            // Spread over the whole range, including 0 and beyond the top (clamped).
            h.record(i.wrapping_mul(2_654_435_761) % 3_000_000_000);
        }
    });
    assert_eq!(n, 0);
    assert_eq!(h.len(), 100_000);
}

#[test]
fn take_interval_does_not_allocate() {
    let mut h = LatencyHistogram::new();
    let mut into = new_histogram();
    let n = allocations_during(|| {
        for round in 0..100u64 {
            for i in 0..1000u64 {
                h.record(1 + i * 997 + round);
            }
            assert_eq!(h.take_interval(&mut into), 1000);
        }
    });
    assert_eq!(n, 0);
    assert_eq!(into.len(), 1000);
}

#[test]
fn event_push_and_drain_do_not_allocate() {
    let q = EventQueue::<(u64, f64)>::new(128);
    let mut sum = 0.0;
    let n = allocations_during(|| {
        for i in 0..100_000u64 {
            q.push((i, i as f64));
            if i % 100 == 0 {
                q.drain(|(_, v)| sum += v);
            }
        }
    });
    assert_eq!(n, 0);
    assert!(sum > 0.0);
}

#[test]
fn periodic_wait_does_not_allocate() {
    let mut p = Periodic::new(50_000);
    let n = allocations_during(|| {
        for _ in 0..200 {
            std::hint::black_box(p.wait());
        }
    });
    assert_eq!(n, 0);
}
