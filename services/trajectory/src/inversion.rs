//! Load-reference mode (NOTES "Two reference modes", Eq. 6 corrected): the motor reference
//! that makes the load follow a planned profile exactly, by inverting Eq. 2.
//!
//! Owns the integration of  c e' + k(x2_ref) e = m2 x2''_ref,  e(0) = 0,  e = x1 - x2, and the
//! motor reference x1 = x2_ref + e, x1' = x2'_ref + e', x1'' = x2''_ref + e'' with
//! ```text
//! e'  = (m2 a2 - k e) / c
//! e'' = (m2 j2 - k' v2 e - k e') / c        (time derivative of the ODE, k' = dk/dx2)
//! ```
//! It must not sample the plan on the controller's grid or check forces: `plan` does.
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
//! g' = -k' v2 / k^2,       g'' = -k' a2 / k^2 + 2 k'^2 v2^2 / k^3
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

/// The inversion, advanced along the profile from t = 0.
#[derive(Debug, Clone)]
pub struct LoadInversion<'a> {
    profile: &'a Profile,
    plant: PlantParams,
    max_substep: f64,
    t: f64,
    e: f64,
    load: Kinematics,
}

impl<'a> LoadInversion<'a> {
    /// Starts at t = 0 with e = 0 (the move starts at rest). `plant.c` must be >= 0.
    pub fn new(profile: &'a Profile, plant: &PlantParams) -> Self {
        Self {
            profile,
            plant: *plant,
            max_substep: MAX_SUBSTEP,
            t: 0.0,
            e: 0.0,
            load: profile.sample(0.0),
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

    /// The load reference (the profile) at the current time.
    pub fn load(&self) -> Kinematics {
        self.load
    }

    /// The motor reference at the current time.
    pub fn motor(&self) -> MotorReference {
        motor_reference(&self.plant, &self.load, self.e)
    }

    /// Integrates to `t_next` (>= the current time), calling `visit(t, load, motor)` at the end
    /// of every substep; profile knots are substep ends.
    pub fn advance_to(
        &mut self,
        t_next: f64,
        mut visit: impl FnMut(f64, &Kinematics, &MotorReference),
    ) {
        let (profile, plant) = (self.profile, self.plant);
        let damped = plant.c > 0.0;
        let rate =
            |load: &Kinematics, e: f64| (plant.m2 * load.a - plant.stiffness(load.p) * e) / plant.c;
        let mut t = self.t;
        let mut e = self.e;
        let mut load = self.load;
        for_each_substep(profile, t, t_next, self.max_substep, |tb| {
            let h = tb - t;
            let end = profile.sample(tb);
            if damped {
                let mid = profile.sample(t + 0.5 * h);
                let k1 = rate(&load, e);
                let k2 = rate(&mid, e + 0.5 * h * k1);
                let k3 = rate(&mid, e + 0.5 * h * k2);
                let k4 = rate(&end, e + h * k3);
                e += h / 6.0 * (k1 + 2.0 * (k2 + k3) + k4);
            }
            t = tb;
            load = end;
            visit(t, &load, &motor_reference(&plant, &load, e));
        });
        self.t = t;
        self.e = e;
        self.load = load;
    }
}

/// Motor reference from the load reference and the deflection state (ignored when c == 0).
fn motor_reference(plant: &PlantParams, load: &Kinematics, e_state: f64) -> MotorReference {
    let k = plant.stiffness(load.p);
    let kp = plant.stiffness_gradient();
    let m2 = plant.m2;
    let (e, e_dot, e_ddot) = if plant.c > 0.0 {
        let c = plant.c;
        let e_dot = (m2 * load.a - k * e_state) / c;
        let e_ddot = (m2 * load.j - kp * load.v * e_state - k * e_dot) / c;
        (e_state, e_dot, e_ddot)
    } else {
        let g = 1.0 / k;
        let g1 = -kp * load.v * g * g;
        let g2 = -kp * load.a * g * g + 2.0 * kp * kp * load.v * load.v * g * g * g;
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
/// split at the profile's knots so that each lies inside one polynomial piece. The last end is
/// exactly `t1`; nothing happens if t1 <= t0 + KNOT_TOL.
pub(crate) fn for_each_substep(
    profile: &Profile,
    t0: f64,
    t1: f64,
    h_max: f64,
    mut step: impl FnMut(f64),
) {
    let mut a = t0;
    while a < t1 - KNOT_TOL {
        let mut b = profile.next_knot_after(a).map_or(t1, |k| k.min(t1));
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
