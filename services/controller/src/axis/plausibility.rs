//! Sensor plausibility: the checks of the two signals the drive cannot judge by itself, a stuck
//! accelerometer and a frozen encoder count (added with fault injection).
//!
//! Owns the counts of bit-identical values and the accelerometer's latch, as pure logic: no
//! allocation, no clock reads, one call per fresh frame. It must not fault or degrade the axis
//! nor emit events: [`Plausibility::check`] returns how long each signal has looked implausible,
//! and the axis state machine decides what that means.

use ipc_types::messages::RefPoint;

/// Cycles of a bit-identical accelerometer value, each with a changed force on the axis, that
/// make it "stuck": a change of the net force changes the acceleration of any body it drives
/// (for a rigid axis a2 = F / (m1 + m2); through the spring it reaches the load within the
/// cycle's resolution), so a value that ignores 20 force changes is not a measurement.
pub const ACCEL_STUCK_CYCLES: u32 = 20;
/// Change of the applied force between two frames that counts as a change, N (well above the
/// rounding of a value that did not change).
pub const ACCEL_STUCK_MIN_FORCE_STEP: f64 = 1.0;
/// Cycles of a bit-identical encoder count, while the reference moves, that make it "frozen".
pub const ENCODER_FROZEN_CYCLES: u32 = 10;
/// Reference speed above which the count must change every cycle, m/s: 0.01 m/s is 10 quanta
/// of the 1 um encoder per 1 ms sample.
pub const ENCODER_FROZEN_MIN_REF_SPEED: f64 = 0.01;

/// Plausibility of the two signals the drive cannot judge by itself: a stuck (or silent, i.e.
/// stuck at 0) accelerometer and a frozen encoder count look like valid readings, frame by frame.
/// Counts only while the axis is commanded to move and the reference says the signal must
/// change; a change of value clears the count (and the accelerometer's latch).
#[derive(Debug, Clone, Copy)]
pub struct Plausibility {
    last_force: f64,
    last_a2: u64,
    same_a2: u32,
    accel_latched: bool,
    last_x1: u64,
    same_x1: u32,
}

impl Default for Plausibility {
    fn default() -> Self {
        Self::new()
    }
}

impl Plausibility {
    pub const fn new() -> Self {
        Self {
            last_force: f64::NAN,
            last_a2: u64::MAX,
            same_a2: 0,
            accel_latched: false,
            last_x1: u64::MAX,
            same_x1: 0,
        }
    }

    /// One fresh frame's `x1`, `a2` and applied force (N) against the cycle's reference `r`;
    /// `moving`: the axis is commanded to move. Returns (encoder frozen for N cycles,
    /// accelerometer stuck for N cycles).
    pub fn check(
        &mut self,
        x1: f64,
        a2: f64,
        force: f64,
        r: &RefPoint,
        moving: bool,
    ) -> (Option<u32>, Option<u32>) {
        let (x1b, a2b) = (x1.to_bits(), a2.to_bits());
        let force_changed = (force - self.last_force).abs() > ACCEL_STUCK_MIN_FORCE_STEP;
        self.last_force = force;
        if a2b != self.last_a2 {
            self.same_a2 = 0;
            self.accel_latched = false;
        } else if moving && force_changed {
            self.same_a2 = self.same_a2.saturating_add(1);
        }
        if x1b != self.last_x1 {
            self.same_x1 = 0;
        } else if moving && r.v1.abs() > ENCODER_FROZEN_MIN_REF_SPEED {
            self.same_x1 = self.same_x1.saturating_add(1);
        }
        self.last_a2 = a2b;
        self.last_x1 = x1b;
        if self.same_a2 >= ACCEL_STUCK_CYCLES {
            self.accel_latched = true;
        }
        (
            (self.same_x1 >= ENCODER_FROZEN_CYCLES).then_some(self.same_x1),
            self.accel_latched.then_some(self.same_a2),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn r(v1: f64, a1: f64) -> RefPoint {
        RefPoint {
            x1: 0.0,
            v1,
            a1,
            x2: 0.0,
        }
    }

    #[test]
    fn stuck_accelerometer_needs_n_identical_cycles_while_the_force_changes() {
        let mut p = Plausibility::new();
        for k in 0..ACCEL_STUCK_CYCLES {
            let f = 100.0 * k as f64;
            assert_eq!(
                p.check(k as f64 * 1e-3, 1.25, f, &r(1.0, 4.0), true).1,
                None,
                "cycle {k}"
            );
        }
        assert_eq!(
            p.check(0.5, 1.25, 1e4, &r(1.0, 4.0), true).1,
            Some(ACCEL_STUCK_CYCLES)
        );
        // Latched while the value stays, cleared by a change of value.
        assert!(p.check(0.6, 1.25, 1e4, &r(1.0, 0.0), true).1.is_some());
        assert_eq!(p.check(0.7, 1.26, 0.0, &r(1.0, 4.0), true).1, None);
    }

    #[test]
    fn constant_acceleration_under_constant_force_is_plausible() {
        // A rigid axis under a constant force accelerates constantly: a2 may repeat.
        let mut p = Plausibility::new();
        for k in 0..10_000 {
            assert_eq!(
                p.check(k as f64 * 1e-3, 4.0, 1584.0, &r(1.0, 4.0), true),
                (None, None)
            );
        }
    }

    #[test]
    fn a_still_axis_never_looks_implausible() {
        let (mut p, mut q) = (Plausibility::new(), Plausibility::new());
        for k in 0..10_000 {
            // Commanded to move but at rest under a steady force: both signals constant.
            assert_eq!(p.check(0.1, 0.0, 0.0, &r(0.0, 0.0), true), (None, None));
            // Not commanded to move: nothing is judged, whatever the force does.
            let f = 5.0 * (k % 2) as f64;
            assert_eq!(q.check(0.1, 0.0, f, &r(1.0, 4.0), false), (None, None));
        }
    }

    #[test]
    fn frozen_count_while_the_reference_moves_is_an_encoder_fault() {
        let mut p = Plausibility::new();
        for k in 0..ENCODER_FROZEN_CYCLES {
            assert_eq!(p.check(0.2, k as f64, 0.0, &r(0.5, 0.0), true).0, None);
        }
        assert_eq!(
            p.check(0.2, 99.0, 0.0, &r(0.5, 0.0), true).0,
            Some(ENCODER_FROZEN_CYCLES)
        );
        // Below the speed threshold the count may legitimately stand still.
        let mut q = Plausibility::new();
        for k in 0..1000 {
            assert_eq!(q.check(0.2, k as f64, 0.0, &r(0.005, 0.0), true).0, None);
        }
    }

    #[test]
    fn a_varying_signal_is_never_flagged() {
        let mut p = Plausibility::new();
        for k in 0..100_000u64 {
            let x = k as f64 * 1e-6;
            let (e, a) = p.check(
                x,
                (k % 7) as f64,
                100.0 * (k % 3) as f64,
                &r(2.0, 4.0),
                true,
            );
            assert_eq!((e, a), (None, None));
        }
    }
}
