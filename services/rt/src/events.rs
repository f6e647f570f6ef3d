//! A bounded lock-free queue of small `Copy` records from the real-time loop to a non-RT
//! logger thread.
//!
//! Pushing never allocates or blocks: when the queue is full the record is dropped and
//! counted. This module must not format, log or publish the records.

use crossbeam::queue::ArrayQueue;
use std::sync::atomic::{AtomicU64, Ordering};

/// Single- or multi-producer, single- or multi-consumer; share it with an `Arc`.
#[derive(Debug)]
pub struct EventQueue<T> {
    queue: ArrayQueue<T>,
    dropped: AtomicU64,
    pushed: AtomicU64,
}

impl<T: Copy> EventQueue<T> {
    /// Allocates room for `capacity` records now (at least 1).
    pub fn new(capacity: usize) -> Self {
        Self {
            queue: ArrayQueue::new(capacity.max(1)),
            dropped: AtomicU64::new(0),
            pushed: AtomicU64::new(0),
        }
    }

    /// Enqueues `record`; returns false (and counts it) if the queue was full.
    #[inline]
    pub fn push(&self, record: T) -> bool {
        match self.queue.push(record) {
            Ok(()) => {
                self.pushed.fetch_add(1, Ordering::Relaxed);
                true
            }
            Err(_) => {
                self.dropped.fetch_add(1, Ordering::Relaxed);
                false
            }
        }
    }

    /// Calls `f` on every queued record, oldest first, until the queue is empty; returns how
    /// many were drained. Records pushed meanwhile may be drained too.
    pub fn drain(&self, mut f: impl FnMut(T)) -> usize {
        let mut n = 0;
        while let Some(r) = self.queue.pop() {
            f(r);
            n += 1;
        }
        n
    }

    pub fn pop(&self) -> Option<T> {
        self.queue.pop()
    }

    /// Records dropped because the queue was full, since creation.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// Returns the dropped count and resets it (for a logger reporting drops per interval).
    pub fn take_dropped(&self) -> u64 {
        self.dropped.swap(0, Ordering::Relaxed)
    }

    /// Records accepted since creation.
    pub fn pushed(&self) -> u64 {
        self.pushed.load(Ordering::Relaxed)
    }

    pub fn len(&self) -> usize {
        self.queue.len()
    }

    pub fn is_empty(&self) -> bool {
        self.queue.is_empty()
    }

    pub fn capacity(&self) -> usize {
        self.queue.capacity()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    #[test]
    fn full_queue_drops_and_counts() {
        let q = EventQueue::new(4);
        for i in 0..10u32 {
            assert_eq!(q.push(i), i < 4);
        }
        assert_eq!(q.dropped(), 6);
        assert_eq!(q.pushed(), 4);
        let mut got = Vec::new();
        assert_eq!(q.drain(|r| got.push(r)), 4);
        assert_eq!(got, vec![0, 1, 2, 3], "oldest first, newest dropped");
        assert_eq!(q.take_dropped(), 6);
        assert_eq!(q.dropped(), 0);
    }

    #[test]
    fn producer_and_consumer_threads_lose_nothing_but_the_counted() {
        let q = Arc::new(EventQueue::new(64));
        let producer = {
            let q = Arc::clone(&q);
            std::thread::spawn(move || {
                for i in 0..100_000u64 {
                    q.push(i);
                }
            })
        };
        let mut received = 0u64;
        let mut last: Option<u64> = None;
        while !producer.is_finished() || !q.is_empty() {
            q.drain(|r| {
                assert!(last.is_none_or(|l| r > l), "in order");
                last = Some(r);
                received += 1;
            });
        }
        producer.join().unwrap();
        q.drain(|_| received += 1);
        assert_eq!(received + q.dropped(), 100_000);
        assert_eq!(q.pushed(), received);
    }
}
