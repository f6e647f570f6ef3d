//! Scheduling and memory setup of a real-time thread: CPU pinning, SCHED_FIFO, mlockall,
//! stack prefaulting and the /dev/cpu_dma_latency request.
//!
//! Every function reports failure as an [`RtError`] and never panics; deciding whether a
//! failure is fatal, and reporting it loudly, is the caller's job (see `preflight`).

use std::fs::File;
use std::io::Write;

/// What could not be set up, with the OS error.
#[derive(Debug, thiserror::Error)]
pub enum RtError {
    #[error("CPU {cpu} is not available to this process (available: {available:?})")]
    NoSuchCpu { cpu: usize, available: Vec<usize> },
    #[error("pinning the thread to CPU {cpu} failed")]
    PinFailed { cpu: usize },
    #[error("SCHED_FIFO priority {priority} is outside {min}..={max}")]
    BadPriority { priority: i32, min: i32, max: i32 },
    #[error("sched_setscheduler(SCHED_FIFO, {priority}) failed: {source}")]
    Fifo {
        priority: i32,
        source: std::io::Error,
    },
    #[error("sched_setscheduler(SCHED_OTHER) failed: {source}")]
    Normal { source: std::io::Error },
    #[error("mlockall(MCL_CURRENT | MCL_FUTURE) failed: {source}")]
    Mlock { source: std::io::Error },
    #[error("cannot request {latency_us} us on /dev/cpu_dma_latency: {source}")]
    DmaLatency {
        latency_us: i32,
        source: std::io::Error,
    },
}

/// CPUs this process may run on.
pub fn available_cpus() -> Vec<usize> {
    core_affinity::get_core_ids()
        .unwrap_or_default()
        .into_iter()
        .map(|c| c.id)
        .collect()
}

/// Pins the calling thread to `cpu`.
pub fn pin_to_cpu(cpu: usize) -> Result<(), RtError> {
    let available = available_cpus();
    if !available.contains(&cpu) {
        return Err(RtError::NoSuchCpu { cpu, available });
    }
    if core_affinity::set_for_current(core_affinity::CoreId { id: cpu }) {
        Ok(())
    } else {
        Err(RtError::PinFailed { cpu })
    }
}

/// The CPU the calling thread runs on now.
pub fn current_cpu() -> Option<usize> {
    // SAFETY: no arguments; returns -1 on error.
    let c = unsafe { libc::sched_getcpu() };
    (c >= 0).then_some(c as usize)
}

/// Valid SCHED_FIFO priorities (1..=99 on Linux).
pub fn fifo_priority_range() -> (i32, i32) {
    // SAFETY: plain queries.
    unsafe {
        (
            libc::sched_get_priority_min(libc::SCHED_FIFO),
            libc::sched_get_priority_max(libc::SCHED_FIFO),
        )
    }
}

/// Gives the calling thread SCHED_FIFO at `priority` (pid 0 = the calling thread on Linux).
pub fn set_fifo(priority: i32) -> Result<(), RtError> {
    let (min, max) = fifo_priority_range();
    if priority < min || priority > max {
        return Err(RtError::BadPriority { priority, min, max });
    }
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: valid sched_param pointer.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(RtError::Fifo {
            priority,
            source: std::io::Error::last_os_error(),
        })
    }
}

/// Returns the calling thread to SCHED_OTHER (e.g. a helper thread spawned from an RT thread).
pub fn set_normal() -> Result<(), RtError> {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: valid sched_param pointer.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(RtError::Normal {
            source: std::io::Error::last_os_error(),
        })
    }
}

/// Whether the calling thread runs under SCHED_FIFO.
pub fn is_fifo() -> bool {
    // SAFETY: plain query of the calling thread.
    unsafe { libc::sched_getscheduler(0) == libc::SCHED_FIFO }
}

/// Locks all current and future pages of the process in RAM: no page fault in the loop.
pub fn lock_memory() -> Result<(), RtError> {
    // SAFETY: flags only.
    let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
    if rc == 0 {
        Ok(())
    } else {
        Err(RtError::Mlock {
            source: std::io::Error::last_os_error(),
        })
    }
}

/// Undoes [`lock_memory`].
pub fn unlock_memory() {
    // SAFETY: no arguments; cannot fail in a way that matters.
    unsafe { libc::munlockall() };
}

const STACK_PAGE: usize = 4096;

#[inline(never)]
fn touch_stack(pages: usize) {
    let mut page = [0u8; STACK_PAGE];
    std::hint::black_box(&mut page);
    if pages > 1 {
        touch_stack(pages - 1);
    }
    std::hint::black_box(&page);
}

/// Touches `bytes` of stack below the caller so those pages are mapped (and, after
/// [`lock_memory`], locked) before the loop. Call it at the loop's start, well within the
/// thread's stack size.
pub fn prefault_stack(bytes: usize) {
    touch_stack(bytes.div_ceil(STACK_PAGE).max(1));
}

/// Holds /dev/cpu_dma_latency open with a latency request, as cyclictest does: while open, the
/// CPUs stay out of deep idle states. The request ends when the guard drops.
#[derive(Debug)]
pub struct CpuDmaLatency {
    _file: File,
    latency_us: i32,
}

impl CpuDmaLatency {
    pub const PATH: &'static str = "/dev/cpu_dma_latency";

    /// Requests at most `latency_us` µs of wake-up latency (0: stay in C0).
    pub fn request(latency_us: i32) -> Result<Self, RtError> {
        let err = |source| RtError::DmaLatency { latency_us, source };
        let mut file = std::fs::OpenOptions::new()
            .write(true)
            .open(Self::PATH)
            .map_err(err)?;
        // The kernel reads a binary 32-bit value.
        file.write_all(&latency_us.to_ne_bytes()).map_err(err)?;
        Ok(Self {
            _file: file,
            latency_us,
        })
    }

    pub fn latency_us(&self) -> i32 {
        self.latency_us
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_priority_is_refused_before_the_syscall() {
        let (min, max) = fifo_priority_range();
        assert!(matches!(
            set_fifo(min - 1),
            Err(RtError::BadPriority { .. })
        ));
        assert!(matches!(
            set_fifo(max + 1),
            Err(RtError::BadPriority { .. })
        ));
    }

    #[test]
    fn fifo_is_granted_or_reported() {
        // On a helper thread, so the test harness never runs under SCHED_FIFO.
        std::thread::spawn(|| match set_fifo(1) {
            Ok(()) => {
                assert!(is_fifo());
                set_normal().unwrap();
                assert!(!is_fifo());
            }
            Err(e) => {
                assert!(matches!(e, RtError::Fifo { priority: 1, .. }));
                assert!(!is_fifo());
            }
        })
        .join()
        .unwrap();
    }

    #[test]
    fn pinning() {
        let cpus = available_cpus();
        assert!(!cpus.is_empty());
        let cpu = *cpus.last().unwrap();
        std::thread::spawn(move || {
            pin_to_cpu(cpu).unwrap();
            assert_eq!(current_cpu(), Some(cpu));
        })
        .join()
        .unwrap();
        match pin_to_cpu(100_000) {
            Err(RtError::NoSuchCpu { cpu, available }) => {
                assert_eq!(cpu, 100_000);
                assert_eq!(available, cpus);
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn prefault_runs() {
        prefault_stack(256 * 1024);
        prefault_stack(0);
    }

    #[test]
    fn dma_latency_is_granted_or_reported() {
        match CpuDmaLatency::request(0) {
            Ok(g) => assert_eq!(g.latency_us(), 0),
            Err(e) => assert!(matches!(e, RtError::DmaLatency { latency_us: 0, .. })),
        }
    }
}

#[cfg(test)]
mod memory_tests {
    use super::*;

    #[test]
    fn mlock_is_granted_or_reported() {
        match lock_memory() {
            Ok(()) => unlock_memory(),
            Err(e) => assert!(matches!(e, RtError::Mlock { .. })),
        }
    }
}
