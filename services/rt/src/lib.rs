//! Real-time plumbing shared by the flexaxis processes: absolute-deadline pacing on
//! CLOCK_MONOTONIC, CPU pinning, SCHED_FIFO, memory locking, the preflight report of what the
//! machine granted, allocation-free latency histograms and a lock-free event queue; and the
//! counting allocator the tests use to prove that a path does not allocate.
//!
//! No control logic lives here, and nothing here knows about messages or services: the
//! processes combine these pieces with `ipc-types`.

pub mod alloc_count;
pub mod clock;
pub mod events;
pub mod latency;
pub mod preflight;
pub mod process;
pub mod sched;

pub use clock::{monotonic_ns, sleep_until_ns, Periodic, WakeInfo};
pub use events::EventQueue;
pub use latency::{IntervalLog, LatencyHistogram, Percentiles};
pub use preflight::{PreemptModel, Preflight, RtSetup};
pub use sched::{CpuDmaLatency, RtError};
