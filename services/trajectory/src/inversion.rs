//! Load-reference mode (NOTES "Two reference modes", Eq. 6 corrected): the motor reference
//! that makes the load follow a planned profile exactly, by inverting Eq. 2.
//!
//! Owns the integration of  c e' + k(x2_ref) e = m2 x2''_ref,  e(0) = 0,  e = x1 - x2, and the
//! motor reference x1 = x2_ref + e, x1' = x2'_ref + e', x1'' = x2''_ref + e'' with
//! ```text
//! e'  = (m2 a2 - k e) / c
//! e'' = (m2 j2 - k' e - k e') / c          (time derivative of the ODE, k' = dk/dt)
//! ```
//! It must not sample the plan on the controller's grid or check forces: `plan` does.
//!
//! The load reference is any [`Reference`] (a [`Profile`], or one axis's share of a path) and
//! the stiffness any [`StiffnessSchedule`], a function of time and of the axis's own load
//! reference giving k, dk/dt and d2k/dt2: a single axis uses its plant's Eq. 7, k(x2_ref) with
//! dk/dt = (dk/dx2) v2 (the impl for [`PlantParams`]); an axis of a path whose stiffness follows
//! another axis (Eq. 3) uses that axis's planned load position (`path`).
//!
//! Numerics. The ODE is stiff for its time scale (c/k is 0.7 to 1.4 ms with the defaults), so
//! it is integrated with classical RK4 at substeps of at most [`MAX_SUBSTEP`] = 10 us, with the
//! substep grid split at every profile knot so that the forcing is a polynomial inside each
//! substep; the profile is sampled analytically at every stage. With h lambda <= 0.014
//! (lambda = k/c) the global error is about (h lambda)^4 / 120 * |e|, below 1e-12 m for the
//! default plant (|e| <= m2 a_max / k ~ 2e-3 m); the tests check it against a halved step.
//!
//! Undamped plant (c == 0): the ODE degenerates to the algebraic relation e = m2 a2 / k(x2),
//! differentiated in closed form with g = 1/k:
//! ```text
//! e' = m2 (j2 g + a2 g'),  e'' = m2 (snap2 g + 2 j2 g' + a2 g''),
//! g' = -k' / k^2,          g'' = -k'' / k^2 + 2 k'^2 / k^3       (k' = dk/dt, k'' = d2k/dt2)
//! ```
//! This needs a jerk-continuous load profile: with the S-curve, e' jumps and e'' holds impulses
//! at the knots (`plan` refuses that case).

use crate::scurve::{Kinematics, KNOT_TOL};
use crate::smooth::Profile;
use ipc_types::PlantParams;

/// Largest integration substep, s.
pub const MAX_SUBSTEP: f64 = 10e-6;

/// The motor reference and the deflection e = x1 - x2 at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MotorReference {
    pub x1: f64,
    pub v1: f64,
    pub a1: f64,
    /// Deflection e = x1_ref - x2_ref, m.
    pub e: f64,
    pub e_dot: f64,
    pub e_ddot: f64,
}

/// A planned path of one axis: sampled analytically at any time, a polynomial between
/// consecutive knots (which the integrators step across exactly).
pub trait Reference {
    /// Position and derivatives at `t` from the move start (at rest outside the move).
    fn sample(&self, t: f64) -> Kinematics;
    /// First knot strictly later than `t` (by more than `KNOT_TOL`), if any.
    fn next_knot_after(&self, t: f64) -> Option<f64>;
}

impl Reference for Profile {
    fn sample(&self, t: f64) -> Kinematics {
        Profile::sample(self, t)
    }

    fn next_knot_after(&self, t: f64) -> Option<f64> {
        Profile::next_knot_after(self, t)
    }
}

/// Modal stiffness and its time derivatives at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StiffnessAt {
    /// k, N/m.
    pub k: f64,
    /// dk/dt, N/(m s).
    pub rate: f64,
    /// d2k/dt2, N/(m s^2) (only the undamped inversion needs it).
    pub rate2: f64,
}

/// The stiffness an axis sees along its move, as a function of time.
pub trait StiffnessSchedule {
    /// k, dk/dt, d2k/dt2 at `t`, with `own` this axis's load (position, velocity,
    /// acceleration) at `t`: the load reference in the inversion, the integrated load state in
    /// [`crate::load::DrivenLoad`] (which uses `k` only, and passes `own.a = 0`).
    fn at(&self, t: f64, own: &Kinematics) -> StiffnessAt;
}

/// A single axis's own law (Eq. 7): k(x2), dk/dt = (dk/dx2) x2', d2k/dt2 = (dk/dx2) x2''.
impl StiffnessSchedule for PlantParams {
    #[inline]
    fn at(&self, _t: f64, own: &Kinematics) -> StiffnessAt {
        let kp = self.stiffness_gradient();
        StiffnessAt {
            k: PlantParams::stiffness(self, own.p),
            rate: kp * own.v,
            rate2: kp * own.a,
        }
    }
}

/// The inversion, advanced along the load reference `R` from t = 0, with the stiffness `S`.
#[derive(Debug, Clone)]
pub struct LoadInversion<'a, R: Reference = Profile, S: StiffnessSchedule = PlantParams> {
    reference: &'a R,
    plant: PlantParams,
    stiffness: S,
    max_substep: f64,
    t: f64,
    e: f64,
    load: Kinematics,
}

impl<'a> LoadInversion<'a> {
    /// Starts at t = 0 with e = 0 (the move starts at rest), the stiffness of `plant`'s own law.
    /// `plant.c` must be >= 0.
    pub fn new(profile: &'a Profile, plant: &PlantParams) -> Self {
        Self::with_stiffness(profile, plant, *plant)
    }
}

impl<'a, R: Reference, S: StiffnessSchedule> LoadInversion<'a, R, S> {
    /// Starts at t = 0 with e = 0 along `reference`, the stiffness from `stiffness` (`plant`
    /// gives m2 and c; its own stiffness law is not used). `plant.c` must be >= 0.
    pub fn with_stiffness(reference: &'a R, plant: &PlantParams, stiffness: S) -> Self {
        Self {
            reference,
            plant: *plant,
            stiffness,
            max_substep: MAX_SUBSTEP,
            t: 0.0,
            e: 0.0,
            load: reference.sample(0.0),
        }
    }

    /// Uses substeps of at most `h` seconds instead of [`MAX_SUBSTEP`] (for convergence checks).
    ///
    /// # Panics
    /// If `h` is not finite and > 0.
    pub fn with_max_substep(mut self, h: f64) -> Self {
        assert!(
            h.is_finite() && h > 0.0,
            "substep {h} s must be finite and > 0"
        );
        self.max_substep = h;
        self
    }

    /// Current time, s.
    pub fn time(&self) -> f64 {
        self.t
    }

    /// The load reference at the current time.
    pub fn load(&self) -> Kinematics {
        self.load
    }

    /// The stiffness at the current time.
    pub fn stiffness(&self) -> StiffnessAt {
        self.stiffness.at(self.t, &self.load)
    }

    /// The motor reference at the current time.
    pub fn motor(&self) -> MotorReference {
        motor_reference(&self.plant, &self.stiffness(), &self.load, self.e)
    }

    /// Integrates to `t_next` (>= the current time), calling `visit(t, load, motor)` at the end
    /// of every substep; reference knots are substep ends.
    pub fn advance_to(
        &mut self,
        t_next: f64,
        mut visit: impl FnMut(f64, &Kinematics, &MotorReference),
    ) {
        let (reference, plant, sched) = (self.reference, self.plant, &self.stiffness);
        let damped = plant.c > 0.0;
        let rate = |t: f64, load: &Kinematics, e: f64| {
            (plant.m2 * load.a - sched.at(t, load).k * e) / plant.c
        };
        let mut t = self.t;
        let mut e = self.e;
        let mut load = self.load;
        for_each_substep(reference, t, t_next, self.max_substep, |tb| {
            let h = tb - t;
            let end = reference.sample(tb);
            if damped {
                let tm = t + 0.5 * h;
                let mid = reference.sample(tm);
                let k1 = rate(t, &load, e);
                let k2 = rate(tm, &mid, e + 0.5 * h * k1);
                let k3 = rate(tm, &mid, e + 0.5 * h * k2);
                let k4 = rate(tb, &end, e + h * k3);
                e += h / 6.0 * (k1 + 2.0 * (k2 + k3) + k4);
            }
            t = tb;
            load = end;
            let k = sched.at(t, &load);
            visit(t, &load, &motor_reference(&plant, &k, &load, e));
        });
        self.t = t;
        self.e = e;
        self.load = load;
    }
}

/// Motor reference from the load reference, the stiffness there and the deflection state
/// (ignored when c == 0).
fn motor_reference(
    plant: &PlantParams,
    stiffness: &StiffnessAt,
    load: &Kinematics,
    e_state: f64,
) -> MotorReference {
    let StiffnessAt {
        k,
        rate: k1,
        rate2: k2,
    } = *stiffness;
    let m2 = plant.m2;
    let (e, e_dot, e_ddot) = if plant.c > 0.0 {
        let c = plant.c;
        let e_dot = (m2 * load.a - k * e_state) / c;
        let e_ddot = (m2 * load.j - k1 * e_state - k * e_dot) / c;
        (e_state, e_dot, e_ddot)
    } else {
        let g = 1.0 / k;
        let g1 = -k1 * g * g;
        let g2 = -k2 * g * g + 2.0 * k1 * k1 * g * g * g;
        (
            m2 * load.a * g,
            m2 * (load.j * g + load.a * g1),
            m2 * (load.snap * g + 2.0 * load.j * g1 + load.a * g2),
        )
    };
    MotorReference {
        x1: load.p + e,
        v1: load.v + e_dot,
        a1: load.a + e_ddot,
        e,
        e_dot,
        e_ddot,
    }
}

/// Calls `step(t_b)` for the end of each substep of [t0, t1]: substeps of at most `h_max`,
/// split at the reference's knots so that each lies inside one polynomial piece. The last end
/// is exactly `t1`; nothing happens if t1 <= t0 + KNOT_TOL.
pub(crate) fn for_each_substep<R: Reference + ?Sized>(
    reference: &R,
    t0: f64,
    t1: f64,
    h_max: f64,
    mut step: impl FnMut(f64),
) {
    let mut a = t0;
    while a < t1 - KNOT_TOL {
        let mut b = reference.next_knot_after(a).map_or(t1, |k| k.min(t1));
        if t1 - b <= KNOT_TOL {
            b = t1;
        }
        let n = ((b - a) / h_max).ceil().max(1.0) as usize;
        let h = (b - a) / n as f64;
        for i in 1..n {
            step(a + i as f64 * h);
        }
        step(b);
        a = b;
    }
}
