//! The two-mass-spring plant of Eq. 1-3 and 7, and the drive that feeds it a limited force.
//!
//! Owns the physics: the state, the equations of motion, their integration over an interval with
//! the force held constant, and the drive's force limit. It must not know sensors, clocks or the
//! control law: the caller says which force acts and for how long.

use ipc_types::PlantParams;

/// Largest RK4 sub-step, s: 10 sub-steps per 1 ms sample period. NOTES.md asks for an error well
/// below 1e-9 m over a move (its example: 20 sub-steps); 10 give 6e-16 m per period against a
/// 2000-step reference, a few ulp, so under 1e-11 m over a 4.5 s record, at half the cost.
pub const MAX_SUBSTEP: f64 = 100e-6;

/// Viscous friction of the motor's engaged holding brake, N s/m: it stops the motor side within
/// m1 / c = 7 ms and then holds it (the plant has no friction of its own, so without a brake an
/// axis left without torque coasts at its centre-of-mass speed forever).
pub const HOLDING_BRAKE: f64 = 5e4;

/// State of the plant, SI: positions in m, velocities in m/s.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PlantState {
    /// Motor-side position x1, m.
    pub x1: f64,
    /// Motor-side velocity x1', m/s.
    pub v1: f64,
    /// Load position x2, m.
    pub x2: f64,
    /// Load velocity x2', m/s.
    pub v2: f64,
}

impl PlantState {
    /// `self + h * d`, component-wise (d is a time derivative of the state).
    #[inline]
    fn offset(&self, d: &PlantState, h: f64) -> PlantState {
        PlantState {
            x1: self.x1 + h * d.x1,
            v1: self.v1 + h * d.v1,
            x2: self.x2 + h * d.x2,
            v2: self.v2 + h * d.v2,
        }
    }
}

/// The plant: parameters and current state.
#[derive(Debug, Clone)]
pub struct Plant {
    params: PlantParams,
    state: PlantState,
    /// Holding-brake friction on the motor, N s/m (0: released).
    brake: f64,
}

impl Plant {
    pub fn new(params: PlantParams, initial: PlantState) -> Self {
        Self {
            params,
            state: initial,
            brake: 0.0,
        }
    }

    /// At rest at `x`: x1 = x2 = x (spring relaxed), both velocities 0.
    pub fn at_rest(params: PlantParams, x: f64) -> Self {
        Self::new(
            params,
            PlantState {
                x1: x,
                v1: 0.0,
                x2: x,
                v2: 0.0,
            },
        )
    }

    pub fn params(&self) -> &PlantParams {
        &self.params
    }

    pub fn state(&self) -> PlantState {
        self.state
    }

    /// Sets the holding-brake friction on the motor, N s/m (0 releases it).
    pub fn set_brake(&mut self, c: f64) {
        self.brake = c.max(0.0);
    }

    pub fn set_state(&mut self, s: PlantState) {
        self.state = s;
    }

    /// (x1'', x2''), m/s^2, of Eq. 1 and 2 with the stiffness k(x2) of Eq. 7:
    /// m1 x1'' = k (x2 - x1) + c (x2' - x1') + u,  m2 x2'' = k (x1 - x2) + c (x1' - x2').
    #[inline]
    pub fn accelerations(params: &PlantParams, s: &PlantState, u: f64) -> (f64, f64) {
        // The spring and damper force on the load; the motor feels its opposite.
        let f = params.stiffness(s.x2) * (s.x1 - s.x2) + params.c * (s.v1 - s.v2);
        ((u - f) / params.m1, f / params.m2)
    }

    /// Integrates over `dt` (s) with the force `u` (N, already saturated) held constant, by
    /// classic RK4 in `ceil(dt / MAX_SUBSTEP)` equal sub-steps.
    ///
    /// Any `dt` works: the offline simulator calls `advance(u_prev, latency)` then
    /// `advance(u_k, Ts - latency)`. `dt <= 0` (or NaN) leaves the state unchanged: time does not
    /// run backwards. Does not allocate.
    ///
    /// Measured error (`tests/plant.rs`, `one_period_error_against_fine_integration`): one 1 ms
    /// step with 10 sub-steps differs from the same step with 2000 sub-steps by 6.1e-16 m
    /// (x1 and x2; a 1 mm deflection moving at 0.1 m/s relative, x2 = 0.45 m, u = 1e4 N), a few
    /// ulp of the positions: the truncation error is below rounding.
    pub fn advance(&mut self, u: f64, dt: f64) {
        if dt.is_nan() || dt <= 0.0 {
            return;
        }
        // The 1e-12 margin keeps dt = 1 ms at 10 sub-steps despite 1e-3 / 100e-6 rounding up.
        let n = ((dt / MAX_SUBSTEP) * (1.0 - 1e-12)).ceil().max(1.0);
        self.advance_in_steps(u, dt, n as usize);
    }

    /// As [`Plant::advance`] with exactly `steps` equal RK4 sub-steps (0 is taken as 1); for
    /// convergence studies.
    pub fn advance_in_steps(&mut self, u: f64, dt: f64, steps: usize) {
        if dt.is_nan() || dt <= 0.0 {
            return;
        }
        let steps = steps.max(1);
        let h = dt / steps as f64;
        let mut k = Coefficients::of(&self.params);
        k.brake = self.brake;
        for _ in 0..steps {
            self.state = rk4_step(&k, &self.state, u, h);
        }
    }

    /// Mechanical energy, J: 1/2 m1 v1^2 + 1/2 m2 v2^2 + 1/2 k(x2) (x1 - x2)^2, with k taken at
    /// the current x2.
    ///
    /// This is the conserved energy only for a constant stiffness (`stiffness_slope = 0`), c = 0
    /// and u = 0. When k varies with x2 the spring force does not derive from this potential,
    /// and the value is then only an indication.
    pub fn energy(&self) -> f64 {
        let p = &self.params;
        let s = &self.state;
        let e = s.x1 - s.x2;
        0.5 * p.m1 * s.v1 * s.v1 + 0.5 * p.m2 * s.v2 * s.v2 + 0.5 * p.stiffness(s.x2) * e * e
    }

    /// Total momentum m1 x1' + m2 x2', kg m/s; its rate is u (Eq. 1 + Eq. 2).
    pub fn momentum(&self) -> f64 {
        self.params.m1 * self.state.v1 + self.params.m2 * self.state.v2
    }
}

/// Eq. 1-2 with the divisions by the masses taken out of the inner loop (a division costs as
/// much as the rest of a derivative evaluation; this halves the simulator's time).
struct Coefficients {
    k0: f64,
    dk_dx2: f64,
    c: f64,
    inv_m1: f64,
    inv_m2: f64,
    brake: f64,
}

impl Coefficients {
    fn of(p: &PlantParams) -> Self {
        Self {
            k0: p.k0,
            dk_dx2: p.stiffness_gradient(),
            c: p.c,
            inv_m1: 1.0 / p.m1,
            inv_m2: 1.0 / p.m2,
            brake: 0.0,
        }
    }
}

#[inline]
fn derivative(p: &Coefficients, s: &PlantState, u: f64) -> PlantState {
    let f = (p.k0 + p.dk_dx2 * s.x2) * (s.x1 - s.x2) + p.c * (s.v1 - s.v2);
    let (a1, a2) = ((u - f - p.brake * s.v1) * p.inv_m1, f * p.inv_m2);
    PlantState {
        x1: s.v1,
        v1: a1,
        x2: s.v2,
        v2: a2,
    }
}

#[inline]
fn rk4_step(p: &Coefficients, s: &PlantState, u: f64, h: f64) -> PlantState {
    let d1 = derivative(p, s, u);
    let d2 = derivative(p, &s.offset(&d1, 0.5 * h), u);
    let d3 = derivative(p, &s.offset(&d2, 0.5 * h), u);
    let d4 = derivative(p, &s.offset(&d3, h), u);
    let w = h / 6.0;
    PlantState {
        x1: s.x1 + w * (d1.x1 + 2.0 * d2.x1 + 2.0 * d3.x1 + d4.x1),
        v1: s.v1 + w * (d1.v1 + 2.0 * d2.v1 + 2.0 * d3.v1 + d4.v1),
        x2: s.x2 + w * (d1.x2 + 2.0 * d2.x2 + 2.0 * d3.x2 + d4.x2),
        v2: s.v2 + w * (d1.v2 + 2.0 * d2.v2 + 2.0 * d3.v2 + d4.v2),
    }
}

/// The force the drive actually applies for a commanded one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Saturated {
    /// Applied force, N, within [-force_limit, force_limit].
    pub applied: f64,
    /// True when the command was outside the limit or was NaN.
    pub saturated: bool,
}

/// The drive: clamps the commanded force to its limit and counts how often it had to.
#[derive(Debug, Clone)]
pub struct Drive {
    force_limit: f64,
    saturations: u64,
}

impl Drive {
    /// A drive limited to `force_limit` N.
    ///
    /// # Panics
    /// If `force_limit` is not finite and > 0 (the configuration check refuses it first).
    pub fn new(force_limit: f64) -> Self {
        assert!(
            force_limit.is_finite() && force_limit > 0.0,
            "drive force_limit = {force_limit}: must be finite and > 0"
        );
        Self {
            force_limit,
            saturations: 0,
        }
    }

    /// The drive of `params.force_limit`.
    pub fn from_params(params: &PlantParams) -> Self {
        Self::new(params.force_limit)
    }

    pub fn force_limit(&self) -> f64 {
        self.force_limit
    }

    /// Clamps `u` to [-force_limit, force_limit]; `|u| == force_limit` is not flagged.
    ///
    /// NaN applies 0 N and is flagged: a drive that cannot interpret its command stops pushing.
    /// Infinities clamp to the limit of their sign.
    pub fn saturate(&self, u: f64) -> Saturated {
        if u.is_nan() {
            Saturated {
                applied: 0.0,
                saturated: true,
            }
        } else if u.abs() > self.force_limit {
            Saturated {
                applied: self.force_limit.copysign(u),
                saturated: true,
            }
        } else {
            Saturated {
                applied: u,
                saturated: false,
            }
        }
    }

    /// [`Drive::saturate`], counting the flagged commands.
    pub fn command(&mut self, u: f64) -> Saturated {
        let s = self.saturate(u);
        self.saturations += u64::from(s.saturated);
        s
    }

    /// Commands flagged by [`Drive::command`] so far.
    pub fn saturations(&self) -> u64 {
        self.saturations
    }
}
