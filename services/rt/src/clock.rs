//! CLOCK_MONOTONIC time in nanoseconds and absolute-deadline periodic waits.
//!
//! Owns the pacing policy of every periodic loop. It must not measure or judge latencies
//! (callers record [`WakeInfo`] in their own histograms).

/// Nanoseconds of CLOCK_MONOTONIC (the clock every message timestamp uses).
#[inline]
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: valid out-pointer; CLOCK_MONOTONIC always exists on Linux, so this cannot fail.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleeps until CLOCK_MONOTONIC reaches `t_ns` (`clock_nanosleep` with `TIMER_ABSTIME`,
/// resumed after signals). Returns at once if `t_ns` has passed. An absolute deadline does not
/// drift the way a relative sleep of "period minus elapsed" does.
pub fn sleep_until_ns(t_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (t_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (t_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: valid timespec with tv_nsec < 1e9; the remainder pointer may be null with
        // TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        // clock_nanosleep returns the error number instead of setting errno.
        if rc != libc::EINTR {
            return;
        }
    }
}

/// One wake-up of a [`Periodic`] loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WakeInfo {
    /// The deadline slept until, ns (on the grid `start + k * period`).
    pub scheduled_ns: u64,
    /// When the thread actually ran again, ns (>= `scheduled_ns`).
    pub woke_ns: u64,
    /// Whole periods that elapsed between `scheduled_ns` and `woke_ns`: deadlines skipped.
    pub missed: u32,
}

impl WakeInfo {
    /// Wake-up latency, ns.
    pub fn latency_ns(&self) -> u64 {
        self.woke_ns.saturating_sub(self.scheduled_ns)
    }
}

/// A periodic schedule on the absolute grid `start + k * period`.
///
/// Missed-period policy: if a wake-up comes one or more whole periods late, the deadlines that
/// have already passed are skipped (counted in [`WakeInfo::missed`] and [`Periodic::missed_total`]),
/// never run in a burst to catch up, and the grid is kept: the next deadline is the first grid
/// point after the wake-up. A loop therefore never runs two cycles back to back because it
/// was late once, and its cycle index `k` (see [`Periodic::cycle`]) still maps to time.
#[derive(Debug, Clone)]
pub struct Periodic {
    next_ns: u64,
    period_ns: u64,
    cycle: u64,
    missed_total: u64,
}

impl Periodic {
    /// First deadline one period from now. `period_ns` must be > 0 (clamped to 1).
    pub fn new(period_ns: u64) -> Self {
        let period_ns = period_ns.max(1);
        Self::starting_at(monotonic_ns() + period_ns, period_ns)
    }

    /// First deadline at `start_ns` (e.g. a start time shared by several processes).
    pub fn starting_at(start_ns: u64, period_ns: u64) -> Self {
        Self {
            next_ns: start_ns,
            period_ns: period_ns.max(1),
            cycle: 0,
            missed_total: 0,
        }
    }

    /// Sleeps until the next deadline and advances the schedule. Does not allocate.
    pub fn wait(&mut self) -> WakeInfo {
        let scheduled_ns = self.next_ns;
        sleep_until_ns(scheduled_ns);
        let woke_ns = monotonic_ns().max(scheduled_ns);
        let late_periods = (woke_ns - scheduled_ns) / self.period_ns;
        let missed = late_periods.min(u32::MAX as u64) as u32;
        self.missed_total += late_periods;
        self.cycle += 1 + late_periods;
        self.next_ns = scheduled_ns + (late_periods + 1) * self.period_ns;
        WakeInfo {
            scheduled_ns,
            woke_ns,
            missed,
        }
    }

    /// The deadline the next [`Periodic::wait`] sleeps until, ns.
    pub fn next_deadline_ns(&self) -> u64 {
        self.next_ns
    }

    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// Grid index of the next deadline (0 before the first wait); counts skipped periods.
    pub fn cycle(&self) -> u64 {
        self.cycle
    }

    /// Deadlines skipped since the start.
    pub fn missed_total(&self) -> u64 {
        self.missed_total
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_never_goes_back() {
        let mut last = monotonic_ns();
        for _ in 0..10_000 {
            let now = monotonic_ns();
            assert!(now >= last);
            last = now;
        }
    }

    #[test]
    fn sleep_until_reaches_the_deadline() {
        let target = monotonic_ns() + 200_000;
        sleep_until_ns(target);
        assert!(monotonic_ns() >= target);
        // A past deadline returns at once and is harmless.
        sleep_until_ns(0);
    }

    #[test]
    fn periodic_keeps_the_grid() {
        let period = 500_000;
        let start = monotonic_ns() + period;
        let mut p = Periodic::starting_at(start, period);
        let mut prev: Option<WakeInfo> = None;
        let mut skipped = 0u64;
        for _ in 0..200 {
            let w = p.wait();
            assert!(w.woke_ns >= w.scheduled_ns);
            assert_eq!((w.scheduled_ns - start) % period, 0, "on the grid");
            assert_eq!(w.missed as u64, (w.woke_ns - w.scheduled_ns) / period);
            if let Some(q) = prev {
                // Consecutive deadlines are one period apart plus the periods skipped.
                assert_eq!(
                    w.scheduled_ns - q.scheduled_ns,
                    period * (1 + q.missed as u64)
                );
            }
            assert!(p.next_deadline_ns() > w.woke_ns);
            skipped += w.missed as u64;
            prev = Some(w);
        }
        assert_eq!(p.missed_total(), skipped);
        assert_eq!(p.cycle(), 200 + skipped);
    }

    #[test]
    fn a_late_start_skips_instead_of_bursting() {
        let period = 1_000_000;
        // Start 10.5 periods in the past: the first wait returns at once, ten deadlines missed.
        let start = monotonic_ns() - 10 * period - period / 2;
        let mut p = Periodic::starting_at(start, period);
        let w = p.wait();
        assert_eq!(w.scheduled_ns, start);
        assert!(w.missed >= 10);
        assert_eq!(p.next_deadline_ns(), start + (w.missed as u64 + 1) * period);
        assert!(p.next_deadline_ns() > w.woke_ns);
    }
}
