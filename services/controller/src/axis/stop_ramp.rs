//! The controlled stop as a reference: constant deceleration from where the reference was to
//! standstill, in closed form and played on the sample clock.
//!
//! Owns the ramp's start (position, speed, the sample instant they belong to) and what it ends
//! in; evaluating it allocates nothing and reads no clock (the instant is passed in). It must not
//! decide when to stop nor change the axis's state: the state machine starts a ramp, and on
//! standstill reads `then_hold` to go to Holding or the latched Stopped.

use ipc_types::messages::RefPoint;

/// The controlled stop as a function of time: from `(x0, v0)` at `t0_ns`, constant
/// deceleration to standstill.
#[derive(Clone, Copy)]
pub(super) struct StopRamp {
    pub(super) x0: f64,
    pub(super) v0: f64,
    /// Sample instant of `(x0, v0)`, ns (0: the ramp starts at the instant it is first played).
    pub(super) t0_ns: u64,
    /// Ends in Holding (a Hold request) instead of the latched Stopped.
    pub(super) then_hold: bool,
    /// Deceleration, m/s^2: the axis's own stop deceleration, or the one a machine's stop
    /// along the path gives it so that every axis reaches standstill at the same instant.
    pub(super) decel: f64,
}

impl StopRamp {
    /// (x, v, a) of a ramp of deceleration `decel` at `t` s after its start, and whether it
    /// has reached standstill: v = v0 - sign(v0) decel t until |v0| / decel, x its integral.
    fn at(&self, decel: f64, t: f64) -> (f64, f64, f64, bool) {
        let (x0, v0) = (self.x0, self.v0);
        if v0 == 0.0 {
            return (x0, 0.0, 0.0, true);
        }
        let a = -v0.signum() * decel;
        let t_end = v0.abs() / decel;
        if t >= t_end {
            (x0 + 0.5 * v0 * t_end, 0.0, 0.0, true)
        } else {
            let t = t.max(0.0);
            (x0 + v0 * t + 0.5 * a * t * t, v0 + a * t, a, false)
        }
    }

    /// The ramp's reference (motor and load) at sample instant `t_ns` (at its own
    /// deceleration), and whether it has
    /// reached standstill. The first instant played fixes the start instant if it is not known.
    pub(super) fn sample(&mut self, t_ns: u64) -> (RefPoint, bool) {
        let decel = self.decel;
        if self.t0_ns == 0 {
            self.t0_ns = t_ns;
        }
        let t = t_ns.saturating_sub(self.t0_ns) as f64 * 1e-9;
        let (x, v, a, done) = self.at(decel, t);
        (
            RefPoint {
                x1: x,
                v1: v,
                a1: a,
                x2: x,
            },
            done,
        )
    }
}
