//! Eq. 2 integrated forward: the load's response when the motor follows a prescribed path
//! exactly (motor-reference mode), which gives the load acceleration the plan's feed-forward
//! force needs.
//!
//! Owns only that integration (RK4 on (x2, x2'), substeps of at most
//! [`LOAD_MAX_SUBSTEP`] split at profile knots, the motor path sampled
//! analytically at every stage). It must not know about the controller or the sampling grid.
//!
//! ```text
//! m2 x2'' = k(x2) (x1 - x2) + c (x1' - x2')
//! ```

use crate::inversion::{for_each_substep, Reference, StiffnessSchedule};

/// Substep of the driven-load integration, s. Eq. 2 driven by the motor is an oscillator of at
/// most 9 Hz with 2-3 % damping, not stiff (unlike the inversion ODE, time constant c/k): RK4 at
/// 100 us has a local error of order (w h)^5 / 120 ~ 1e-13 relative, and the substeps are still
/// split at every profile knot, where the force peaks.
pub const LOAD_MAX_SUBSTEP: f64 = 100e-6;
use crate::scurve::Kinematics;
use crate::smooth::Profile;
use ipc_types::PlantParams;

/// The load driven by a motor that follows `R` exactly, from rest at the motor's start, with
/// the stiffness `S` (by default the plant's own law k(x2) of the integrated load position).
#[derive(Debug, Clone)]
pub struct DrivenLoad<'a, R: Reference = Profile, S: StiffnessSchedule = PlantParams> {
    profile: &'a R,
    plant: PlantParams,
    stiffness: S,
    t: f64,
    x2: f64,
    v2: f64,
    motor: Kinematics,
}

/// State of the load at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LoadState {
    pub x2: f64,
    pub v2: f64,
    pub a2: f64,
}

impl<'a> DrivenLoad<'a> {
    pub fn new(profile: &'a Profile, plant: &PlantParams) -> Self {
        Self::with_stiffness(profile, plant, *plant)
    }
}

impl<'a, R: Reference, S: StiffnessSchedule> DrivenLoad<'a, R, S> {
    /// The load driven along `motor`, the stiffness from `stiffness` evaluated on the
    /// integrated load position (`plant` gives m2 and c).
    pub fn with_stiffness(motor: &'a R, plant: &PlantParams, stiffness: S) -> Self {
        let m0 = motor.sample(0.0);
        Self {
            profile: motor,
            plant: *plant,
            stiffness,
            t: 0.0,
            x2: m0.p,
            v2: 0.0,
            motor: m0,
        }
    }

    pub fn time(&self) -> f64 {
        self.t
    }

    /// The motor path at the current time.
    pub fn motor(&self) -> Kinematics {
        self.motor
    }

    /// The load at the current time.
    pub fn load(&self) -> LoadState {
        LoadState {
            x2: self.x2,
            v2: self.v2,
            a2: self.accel(self.t, &self.motor, self.x2, self.v2),
        }
    }

    /// Integrates to `t_next`, calling `visit(t, motor, load)` at the end of every substep.
    pub fn advance_to(&mut self, t_next: f64, mut visit: impl FnMut(f64, &Kinematics, &LoadState)) {
        let profile = self.profile;
        let (mut t, mut x, mut v, mut motor) = (self.t, self.x2, self.v2, self.motor);
        let this = &*self;
        for_each_substep(profile, t, t_next, LOAD_MAX_SUBSTEP, |tb| {
            let h = tb - t;
            let tm = t + 0.5 * h;
            let mid = profile.sample(tm);
            let end = profile.sample(tb);
            let (k1x, k1v) = (v, this.accel(t, &motor, x, v));
            let (x_b, v_b) = (x + 0.5 * h * k1x, v + 0.5 * h * k1v);
            let (k2x, k2v) = (v_b, this.accel(tm, &mid, x_b, v_b));
            let (x_c, v_c) = (x + 0.5 * h * k2x, v + 0.5 * h * k2v);
            let (k3x, k3v) = (v_c, this.accel(tm, &mid, x_c, v_c));
            let (x_d, v_d) = (x + h * k3x, v + h * k3v);
            let (k4x, k4v) = (v_d, this.accel(tb, &end, x_d, v_d));
            x += h / 6.0 * (k1x + 2.0 * (k2x + k3x) + k4x);
            v += h / 6.0 * (k1v + 2.0 * (k2v + k3v) + k4v);
            t = tb;
            motor = end;
            let load = LoadState {
                x2: x,
                v2: v,
                a2: this.accel(t, &motor, x, v),
            };
            visit(t, &motor, &load);
        });
        (self.t, self.x2, self.v2, self.motor) = (t, x, v, motor);
    }

    /// x2'' from Eq. 2.
    fn accel(&self, t: f64, motor: &Kinematics, x2: f64, v2: f64) -> f64 {
        let own = Kinematics {
            p: x2,
            v: v2,
            ..Kinematics::default()
        };
        let k = self.stiffness.at(t, &own).k;
        (k * (motor.p - x2) + self.plant.c * (motor.v - v2)) / self.plant.m2
    }
}
