//! Distributed clocks (ETG.1000.4 6.8, registers 0x0900-0x09FF): the local clock on the
//! emulator's argument clock, the system time (local time + offset 0x0920), the drift
//! compensation a write to 0x0910 feeds, and the SYNC0 schedule.
//!
//! Owns the clock arithmetic. It must not read a clock: every function takes the time at which
//! the frame passed the device. The emulated clocks do not drift, so the compensation only
//! removes the residual offset the master left, slewing by a bounded step per write as the
//! ESC's control loop does, so that a reset write (zeros) cannot make the clock jump.

/// The largest correction one compensation write applies, in ns.
pub const MAX_SLEW_PER_WRITE_NS: i64 = 1_000;

/// Register 0x092C: bit 31 set when the local copy is smaller than the received time, the
/// magnitude in bits 0-30.
pub fn difference_register(difference_ns: i64) -> u32 {
    let magnitude = difference_ns.unsigned_abs().min(0x7FFF_FFFF) as u32;
    if difference_ns < 0 {
        0x8000_0000 | magnitude
    } else {
        magnitude
    }
}

/// The SYNC0 schedule the master activated (0x0981 bits 0 and 1, 0x0990, 0x09A0).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Sync0 {
    /// System time of the first pulse, in ns.
    pub start_time_ns: u64,
    /// 0: a single pulse.
    pub cycle_time_ns: u32,
}

impl Sync0 {
    /// The first pulse at or after `system_time_ns`; `None` once a single pulse has passed.
    pub fn next_pulse_at_or_after(&self, system_time_ns: u64) -> Option<u64> {
        if system_time_ns <= self.start_time_ns {
            return Some(self.start_time_ns);
        }
        if self.cycle_time_ns == 0 {
            return None;
        }
        let cycle = u64::from(self.cycle_time_ns);
        let cycles = (system_time_ns - self.start_time_ns).div_ceil(cycle);
        Some(self.start_time_ns + cycles * cycle)
    }
}

/// One device's clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct DcClock {
    origin_ns: u64,
    correction_ns: i64,
}

impl DcClock {
    pub(crate) fn new(origin_ns: u64) -> Self {
        Self {
            origin_ns,
            correction_ns: 0,
        }
    }

    /// The free-running local time at emulator time `now_ns`.
    pub(crate) fn local_time(&self, now_ns: u64) -> u64 {
        now_ns.wrapping_add(self.origin_ns)
    }

    /// Register 0x0910: the local copy of the system time.
    pub(crate) fn system_time(&self, now_ns: u64, offset: u64) -> u64 {
        self.local_time(now_ns)
            .wrapping_add(offset)
            .wrapping_add_signed(self.correction_ns)
    }

    /// A write of `received` to 0x0910 reached the device at `now_ns`; returns the difference
    /// (local copy minus received plus delay) and slews the clock toward the received time.
    pub(crate) fn compensate(
        &mut self,
        now_ns: u64,
        offset: u64,
        delay: u32,
        received: u64,
    ) -> i64 {
        let expected = received.wrapping_add(u64::from(delay));
        let difference = self.system_time(now_ns, offset).wrapping_sub(expected) as i64;
        self.correction_ns -= (difference / 2).clamp(-MAX_SLEW_PER_WRITE_NS, MAX_SLEW_PER_WRITE_NS);
        difference
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn system_time_is_local_time_plus_offset() {
        let clock = DcClock::new(5_000);
        assert_eq!(clock.local_time(1_000), 6_000);
        assert_eq!(clock.system_time(1_000, 10), 6_010);
        assert_eq!(clock.system_time(1_000, (-6_000i64) as u64), 0);
    }

    #[test]
    fn compensation_converges_and_is_bounded() {
        let mut clock = DcClock::new(0);
        let first = clock.compensate(1_000_000, 0, 100, 1_000_000 - 100 - 40);
        assert_eq!(first, 40);
        for step in 0..20 {
            clock.compensate(1_000_000 + step, 0, 100, 1_000_000 + step - 100);
        }
        let last = clock.compensate(2_000_000, 0, 100, 2_000_000 - 100);
        assert!(last.abs() <= 1, "difference {last}");
        let mut reset = DcClock::new(0);
        let jump = reset.compensate(1_000_000_000, 0, 0, 0);
        assert_eq!(jump, 1_000_000_000);
        assert_eq!(reset.system_time(1_000_000_000, 0), 1_000_000_000 - 1_000);
    }

    #[test]
    fn difference_register_sign_and_magnitude() {
        assert_eq!(difference_register(0xFD), 0xFD);
        assert_eq!(difference_register(-3), 0x8000_0003);
        assert_eq!(difference_register(i64::MAX), 0x7FFF_FFFF);
    }

    #[test]
    fn sync0_pulses_follow_the_cycle() {
        let sync0 = Sync0 {
            start_time_ns: 1_000,
            cycle_time_ns: 500,
        };
        assert_eq!(sync0.next_pulse_at_or_after(0), Some(1_000));
        assert_eq!(sync0.next_pulse_at_or_after(1_000), Some(1_000));
        assert_eq!(sync0.next_pulse_at_or_after(1_001), Some(1_500));
        let single = Sync0 {
            cycle_time_ns: 0,
            ..sync0
        };
        assert_eq!(single.next_pulse_at_or_after(1_001), None);
    }
}
