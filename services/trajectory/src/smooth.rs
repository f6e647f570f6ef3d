//! The jerk-continuous profile of NOTES ("jerk-continuous profile"): the S-curve passed
//! through a moving average of length Tm, and [`Profile`], the choice between the two.
//!
//! Owns the exact closed form of the averaged profile. It must not sample on a grid or know
//! about the plant.
//!
//! With p the S-curve and P its position's antiderivative (exact, see
//! [`Scurve::position_integral`]), p_s(t) = (1/Tm) * integral of p over [t - Tm, t]
//! = (P(t) - P(t - Tm)) / Tm, and each derivative is the difference quotient of the S-curve's
//! next lower one: v_s = (p(t) - p(t-Tm))/Tm, a_s = (v(t) - v(t-Tm))/Tm,
//! j_s = (a(t) - a(t-Tm))/Tm, snap_s = (j(t) - j(t-Tm))/Tm. So j_s is continuous (a is),
//! |v_s|, |a_s|, |j_s| stay within the S-curve's limits (averages of bounded signals), and
//! |snap_s| <= 2 J / Tm in general; it is J / Tm when no two S-curve segments of opposite jerk
//! lie within Tm of each other (true of the default moves, where ta >> Tm).

use crate::error::{positive, PlanError};
use crate::scurve::{Kinematics, Limits, Scurve, KNOT_TOL};
use ipc_types::{MoveParams, ProfileKind};

/// A smoothed S-curve: lasts Tm longer than its S-curve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Smooth {
    scurve: Scurve,
    tm: f64,
}

impl Smooth {
    /// Smooths `scurve` with a moving average of `tm` seconds (finite and > 0).
    pub fn new(scurve: Scurve, tm: f64) -> Result<Smooth, PlanError> {
        positive("smooth averaging time Tm (s)", tm)?;
        Ok(Smooth { scurve, tm })
    }

    /// Plans the S-curve within `limits` and smooths it over `tm` seconds.
    pub fn plan(start: f64, target: f64, limits: Limits, tm: f64) -> Result<Smooth, PlanError> {
        Smooth::new(Scurve::plan(start, target, limits)?, tm)
    }

    /// The S-curve's duration plus Tm (0 for a zero-distance move), s.
    pub fn duration(&self) -> f64 {
        if self.scurve.duration() == 0.0 {
            0.0
        } else {
            self.scurve.duration() + self.tm
        }
    }

    /// Moving-average length Tm, s.
    pub fn averaging_time(&self) -> f64 {
        self.tm
    }

    pub fn scurve(&self) -> &Scurve {
        &self.scurve
    }

    /// The S-curve's knots and the same shifted by Tm, s (sorted).
    pub fn knots(&self) -> [f64; 16] {
        let k = self.scurve.knots();
        let mut out = [0.0; 16];
        for i in 0..8 {
            out[i] = k[i];
            out[i + 8] = k[i] + self.tm;
        }
        out.sort_by(f64::total_cmp);
        out
    }

    /// The profile at `t`: at rest at the start before 0, at the target after the duration.
    pub fn sample(&self, t: f64) -> Kinematics {
        if t.is_nan() || t < -KNOT_TOL {
            return Kinematics::rest(self.scurve.start());
        }
        if t >= self.duration() - KNOT_TOL {
            return Kinematics::rest(self.scurve.target());
        }
        let tm = self.tm;
        let now = self.scurve.sample(t);
        let before = self.scurve.sample(t - tm);
        let mean = (self.scurve.position_integral(t) - self.scurve.position_integral(t - tm)) / tm;
        Kinematics {
            p: self.scurve.start() + mean,
            v: (now.p - before.p) / tm,
            a: (now.v - before.v) / tm,
            j: (now.a - before.a) / tm,
            snap: (now.j - before.j) / tm,
        }
    }
}

/// The planned profile of a move, either kind.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Profile {
    Scurve(Scurve),
    Smooth(Smooth),
}

impl Profile {
    /// Plans the profile of `m` (`smooth_ms` is in milliseconds). Does not check the stroke: see
    /// `ipc_types::config::validate_move`, which `Plan::build` runs first.
    pub fn from_move(m: &MoveParams) -> Result<Profile, PlanError> {
        let limits = Limits {
            v_max: m.v_max,
            a_max: m.a_max,
            j_max: m.j_max,
        };
        let scurve = Scurve::plan(m.start, m.target, limits)?;
        Ok(match m.profile {
            ProfileKind::Scurve => Profile::Scurve(scurve),
            ProfileKind::Smooth => {
                positive("smooth_ms", m.smooth_ms)?;
                Profile::Smooth(Smooth::new(scurve, m.smooth_ms * 1e-3)?)
            }
        })
    }

    pub fn kind(&self) -> ProfileKind {
        match self {
            Profile::Scurve(_) => ProfileKind::Scurve,
            Profile::Smooth(_) => ProfileKind::Smooth,
        }
    }

    pub fn duration(&self) -> f64 {
        match self {
            Profile::Scurve(s) => s.duration(),
            Profile::Smooth(s) => s.duration(),
        }
    }

    pub fn sample(&self, t: f64) -> Kinematics {
        match self {
            Profile::Scurve(s) => s.sample(t),
            Profile::Smooth(s) => s.sample(t),
        }
    }

    pub fn start(&self) -> f64 {
        self.scurve().start()
    }

    pub fn target(&self) -> f64 {
        self.scurve().target()
    }

    /// The underlying S-curve.
    pub fn scurve(&self) -> &Scurve {
        match self {
            Profile::Scurve(s) => s,
            Profile::Smooth(s) => s.scurve(),
        }
    }

    /// First knot strictly later than `t` (by more than `KNOT_TOL`), if any. The profile is a
    /// polynomial between consecutive knots, which lets integrators step across them exactly.
    pub fn next_knot_after(&self, t: f64) -> Option<f64> {
        let first_after = |ks: &[f64]| ks.iter().copied().find(|&k| k > t + KNOT_TOL);
        match self {
            Profile::Scurve(s) => first_after(&s.knots()),
            Profile::Smooth(s) => first_after(&s.knots()),
        }
    }
}
