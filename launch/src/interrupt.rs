//! Ctrl-C and SIGTERM for the launcher's long-running commands (`run`, `soak`, `faults`): one
//! process-wide flag set by the signal handler and read by the supervising loops, and a count
//! (a second Ctrl-C during a stop asks for the drive's quick stop).

use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};

static INTERRUPTED: AtomicBool = AtomicBool::new(false);
static COUNT: AtomicU32 = AtomicU32::new(0);

extern "C" fn on_interrupt(_: libc::c_int) {
    INTERRUPTED.store(true, Ordering::SeqCst);
    COUNT.fetch_add(1, Ordering::SeqCst);
}

/// Ctrl-C / SIGTERM received since the program started.
pub fn count() -> u32 {
    COUNT.load(Ordering::SeqCst)
}

/// Installs the handler for SIGINT and SIGTERM (idempotent).
pub fn install() {
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
    unsafe {
        let h = on_interrupt as extern "C" fn(libc::c_int) as libc::sighandler_t;
        libc::signal(libc::SIGINT, h);
        libc::signal(libc::SIGTERM, h);
    }
}

/// True once Ctrl-C or SIGTERM arrived (or [`set`] was called).
pub fn requested() -> bool {
    INTERRUPTED.load(Ordering::SeqCst)
}

/// Asks the loops to stop as if interrupted.
pub fn set() {
    INTERRUPTED.store(true, Ordering::SeqCst);
}

/// Forgets an earlier interruption (a new command starts).
pub fn clear() {
    INTERRUPTED.store(false, Ordering::SeqCst);
}

/// A new folder `runs/<prefix>-<unix seconds>[-n]` that does not exist yet.
pub fn new_run_dir(prefix: &str) -> std::path::PathBuf {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let mut dir = std::path::PathBuf::from(format!("runs/{prefix}-{secs}"));
    let mut n = 1;
    while dir.exists() {
        dir = std::path::PathBuf::from(format!("runs/{prefix}-{secs}-{n}"));
        n += 1;
    }
    dir
}
