//! A counting global allocator for the tests that prove a real-time path allocates nothing.
//!
//! A test binary installs it with
//! `#[global_allocator] static GLOBAL: CountingAllocator = CountingAllocator;` and measures a
//! closure with [`count`]. Counts are per thread, so the test harness's own threads (which may
//! allocate while they wait on a slow test) never show up in the measured thread's count. It
//! forwards every call to the system allocator; no process of the runtime installs it.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

fn note_allocation() {
    // `try_with`: an allocation during this thread's teardown is not counted, not a panic.
    let _ = ALLOCATIONS.try_with(|n| n.set(n.get() + 1));
}

/// The system allocator, counting allocations (alloc, alloc_zeroed, realloc) per thread.
pub struct CountingAllocator;

// SAFETY: every call is forwarded unchanged to `System`; the bookkeeping touches only a
// const-initialised thread-local `Cell`, which itself never allocates.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note_allocation();
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note_allocation();
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note_allocation();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// Allocations made on this thread so far (0 unless [`CountingAllocator`] is installed).
pub fn allocations_on_this_thread() -> u64 {
    ALLOCATIONS.with(|n| n.get())
}

/// Allocations `f` made on this thread, and its result.
pub fn count<T>(f: impl FnOnce() -> T) -> (u64, T) {
    let before = allocations_on_this_thread();
    let out = f();
    (allocations_on_this_thread() - before, out)
}
