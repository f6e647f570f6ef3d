//! The time-optimal 7-segment jerk-limited rest-to-rest profile (NOTES "The move of the
//! experiments": jerk-limited bang-bang, trapezoidal acceleration).
//!
//! Owns the closed-form segment times and the analytic evaluation of the profile and of its
//! position's antiderivative (which the smooth profile needs). It must not sample on a grid,
//! integrate anything numerically or know about the plant.
//!
//! Segments, in the direction of the move: jerk +J, 0, -J (acceleration phase), 0 (cruise),
//! -J, 0, +J (deceleration phase); durations `[tj, ta, tj, tv, tj, ta, tj]`. With
//! `v_p` the peak speed, the acceleration phase lasts `2 tj + ta` and covers `v_p (2 tj + ta) / 2`.
//! Time optimality: the phase from rest to `v_p` is fastest with the acceleration at its limit
//! as long as possible, and the cruise at `v_max` as long as possible; the four cases are
//! (a_max reached?, v_max reached?).
//!
//! Knot convention (NOTES): at a switching instant the new jerk applies; a time within
//! [`KNOT_TOL`] of a knot counts as at it.

use crate::error::{finite, positive, PlanError};

/// A time within this of a knot is at the knot, s (NOTES "profile knots").
pub const KNOT_TOL: f64 = 1e-9;

/// Position and its derivatives at one instant (m, m/s, m/s^2, m/s^3, m/s^4).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Kinematics {
    pub p: f64,
    pub v: f64,
    pub a: f64,
    pub j: f64,
    /// Snap; 0 for the S-curve (its jerk is piecewise constant), defined for the smooth profile.
    pub snap: f64,
}

impl Kinematics {
    /// At rest at `p`.
    pub fn rest(p: f64) -> Self {
        Self {
            p,
            ..Self::default()
        }
    }
}

/// Kinematic limits of a move (all finite and > 0).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Speed limit, m/s.
    pub v_max: f64,
    /// Acceleration limit, m/s^2.
    pub a_max: f64,
    /// Jerk limit, m/s^3.
    pub j_max: f64,
}

/// State at a knot in the move's own frame: distance from the start along the move, speed,
/// acceleration, and the antiderivative of the distance (m s).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct KnotState {
    q: f64,
    v: f64,
    a: f64,
    integral: f64,
}

/// A planned S-curve; all segment data precomputed by [`Scurve::plan`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scurve {
    start: f64,
    target: f64,
    /// Unsigned distance |target - start|, m.
    distance: f64,
    /// +1 or -1: direction of the move (+1 for a zero move).
    sign: f64,
    durations: [f64; 7],
    knots: [f64; 8],
    /// Jerk of each segment in the move's frame, m/s^3.
    jerks: [f64; 7],
    states: [KnotState; 8],
}

impl Scurve {
    /// Plans the fastest rest-to-rest move from `start` to `target` within `limits`.
    pub fn plan(start: f64, target: f64, limits: Limits) -> Result<Scurve, PlanError> {
        finite("start", start)?;
        finite("target", target)?;
        positive("v_max", limits.v_max)?;
        positive("a_max", limits.a_max)?;
        positive("j_max", limits.j_max)?;
        let Limits {
            v_max: vm,
            a_max: am,
            j_max: jm,
        } = limits;
        let distance = (target - start).abs();
        let sign = if target < start { -1.0 } else { 1.0 };

        let (tj, ta, tv) = if distance == 0.0 {
            (0.0, 0.0, 0.0)
        } else {
            // Acceleration phase from rest to speed v: a_max is reached iff v >= a_max^2 / j_max.
            let phase = |v: f64| {
                if v * jm >= am * am {
                    (am / jm, v / am - am / jm)
                } else {
                    ((v / jm).sqrt(), 0.0)
                }
            };
            let (tj_v, ta_v) = phase(vm);
            // Distance of acceleration + deceleration phases at peak speed v: v (2 tj + ta).
            let d_full = vm * (2.0 * tj_v + ta_v);
            if d_full <= distance {
                (tj_v, ta_v, (distance - d_full) / vm)
            } else if distance <= 2.0 * am * am * am / (jm * jm) {
                // Neither limit reached: v_p = j tj^2 and D = 2 v_p tj = 2 j tj^3.
                ((distance / (2.0 * jm)).cbrt(), 0.0, 0.0)
            } else {
                // a_max reached, v_max not: v_p = a (ta + tj) with tj = a/j and
                // D = v_p (2 tj + ta) = a (ta + tj)(ta + 2 tj), i.e. ta^2 + 3 tj ta + 2 tj^2 - D/a = 0;
                // its positive root written without cancellation.
                let tj = am / jm;
                let c = distance / am - 2.0 * tj * tj;
                let ta = 2.0 * c / (3.0 * tj + (tj * tj + 4.0 * distance / am).sqrt());
                (tj, ta.max(0.0), 0.0)
            }
        };

        let durations = [tj, ta, tj, tv, tj, ta, tj];
        let jerks = [jm, 0.0, -jm, 0.0, -jm, 0.0, jm];
        let mut knots = [0.0; 8];
        let mut states = [KnotState::default(); 8];
        for i in 0..7 {
            knots[i + 1] = knots[i] + durations[i];
            states[i + 1] = advance(states[i], jerks[i], durations[i]);
        }
        // The last segment is evaluated backwards from the target (see `local`), so the end
        // state is exact; propagation error appears only as a ~1e-16 m step at knot 6.
        states[7].q = distance;
        states[7].v = 0.0;
        states[7].a = 0.0;
        Ok(Scurve {
            start,
            target,
            distance,
            sign,
            durations,
            knots,
            jerks,
            states,
        })
    }

    /// Total duration, s (0 for a zero-distance move).
    pub fn duration(&self) -> f64 {
        self.knots[7]
    }

    /// Knot times from 0 to the duration, s.
    pub fn knots(&self) -> [f64; 8] {
        self.knots
    }

    /// Segment durations `[tj, ta, tj, tv, tj, ta, tj]`, s.
    pub fn segment_durations(&self) -> [f64; 7] {
        self.durations
    }

    pub fn start(&self) -> f64 {
        self.start
    }

    pub fn target(&self) -> f64 {
        self.target
    }

    /// +1 for a move towards larger positions (or a zero move), -1 otherwise.
    pub fn sign(&self) -> f64 {
        self.sign
    }

    /// Peak speed reached, m/s (unsigned).
    pub fn peak_speed(&self) -> f64 {
        self.states[3].v
    }

    /// The profile at time `t` from the move start: at rest at the start before 0, at rest at
    /// the target after the duration. No allocation, at most 8 comparisons.
    pub fn sample(&self, t: f64) -> Kinematics {
        if t.is_nan() || t < -KNOT_TOL {
            return Kinematics::rest(self.start);
        }
        if t >= self.duration() - KNOT_TOL {
            return Kinematics::rest(self.target);
        }
        let (q, v, a, j) = self.local(t);
        let s = self.sign;
        let p = if q > 0.5 * self.distance {
            self.target - s * (self.distance - q)
        } else {
            self.start + s * q
        };
        Kinematics {
            p,
            v: s * v,
            a: s * a,
            j: s * j,
            snap: 0.0,
        }
    }

    /// Antiderivative of `sample(t).p - start`, with value 0 at t <= 0, m s. Exact (closed form).
    pub fn position_integral(&self, t: f64) -> f64 {
        self.sign * self.local_integral(t)
    }

    /// Segment index and time into it, with the knot convention; requires 0 <= t < duration.
    fn locate(&self, t: f64) -> (usize, f64) {
        let mut i = 6;
        while i > 0 && t < self.knots[i] - KNOT_TOL {
            i -= 1;
        }
        let tau = t - self.knots[i];
        (i, if tau <= KNOT_TOL { 0.0 } else { tau })
    }

    /// (distance along the move, speed, acceleration, jerk) in the move's frame, for
    /// -KNOT_TOL <= t < duration - KNOT_TOL.
    fn local(&self, t: f64) -> (f64, f64, f64, f64) {
        let (i, tau) = self.locate(t);
        let jm = self.jerks[6];
        if i == 6 {
            // Last segment from its end (rest at the target): r = time left.
            let r = (self.duration() - t).max(0.0);
            return (
                self.distance - jm * r * r * r / 6.0,
                0.5 * jm * r * r,
                -jm * r,
                jm,
            );
        }
        let s = self.states[i];
        let j = self.jerks[i];
        (
            s.q + tau * (s.v + tau * (s.a / 2.0 + tau * j / 6.0)),
            s.v + tau * (s.a + tau * j / 2.0),
            s.a + tau * j,
            j,
        )
    }

    fn local_integral(&self, t: f64) -> f64 {
        if t.is_nan() || t < -KNOT_TOL || self.distance == 0.0 {
            return 0.0;
        }
        let t_end = self.duration();
        if t >= t_end - KNOT_TOL {
            return self.states[7].integral + self.distance * (t - t_end).max(0.0);
        }
        let (i, tau) = self.locate(t);
        if i == 6 {
            let r = (t_end - t).max(0.0);
            let jm = self.jerks[6];
            // Integral over [t, t_end] of D - j (t_end - s)^3 / 6 is D r - j r^4 / 24.
            return self.states[7].integral - (self.distance * r - jm * r * r * r * r / 24.0);
        }
        let s = self.states[i];
        let j = self.jerks[i];
        s.integral + tau * (s.q + tau * (s.v / 2.0 + tau * (s.a / 6.0 + tau * j / 24.0)))
    }
}

/// Exact polynomial advance of a knot state over `d` seconds at constant jerk `j`.
fn advance(s: KnotState, j: f64, d: f64) -> KnotState {
    KnotState {
        q: s.q + d * (s.v + d * (s.a / 2.0 + d * j / 6.0)),
        v: s.v + d * (s.a + d * j / 2.0),
        a: s.a + d * j,
        integral: s.integral + d * (s.q + d * (s.v / 2.0 + d * (s.a / 6.0 + d * j / 24.0))),
    }
}
