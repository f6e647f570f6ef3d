//! The sampled reference the controller plays, and the drive-limit check of NOTES ("Load-
//! reference mode with a plain 7-segment profile ... must check the plan's force against the
//! drive's limit and refuse it with a clear error").
//!
//! Owns the sampling of a move at t_k = k dt and its feed-forward force. It must not know about
//! IPC, files or the control law.
//!
//! Feed-forward force: the sum of Eq. 1 and 2 gives u = m1 x1'' + m2 x2'' for perfect tracking,
//! with the plant's masses.
//! - Load mode: x2 = x2_ref is prescribed, x1_ref by inversion: u = m1 a1_ref + m2 a2_ref.
//! - Motor mode: x1 = x1_ref is prescribed and the load is not: x2'' comes from Eq. 2 integrated
//!   along x1_ref ([`DrivenLoad`]), u = m1 a1_ref + m2 x2''.
//!
//! The peak is taken over the integration substeps (<= 10 us, every knot included, with the
//! jerk after the knot), so it is the supremum of the continuous-time force, not only of the
//! samples.

use crate::error::{positive, PlanError};
use crate::inversion::{LoadInversion, Reference, StiffnessSchedule};
use crate::load::DrivenLoad;
use crate::scurve::{Kinematics, KNOT_TOL};
use crate::smooth::Profile;
use ipc_types::config::validate_move;
use ipc_types::{MoveMode, MoveParams, PlantParams};

/// In load mode the motor reference has ended when |e| = |x1_ref - x2_ref| is below this, m.
pub const DEFLECTION_END_TOL: f64 = 1e-12;

/// One sample of the reference: motor and load paths and the feed-forward force.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RefSample {
    pub x1: f64,
    pub v1: f64,
    pub a1: f64,
    pub x2: f64,
    pub v2: f64,
    pub a2: f64,
    /// Force for perfect tracking, m1 x1'' + m2 x2'', N.
    pub force_ff: f64,
}

impl RefSample {
    /// At rest at `x` (motor and load), force 0.
    pub fn rest(x: f64) -> Self {
        Self {
            x1: x,
            x2: x,
            ..Self::default()
        }
    }
}

/// A move sampled at the controller's period.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// Sample period, s.
    pub dt: f64,
    pub start: f64,
    pub target: f64,
    pub mode: MoveMode,
    /// The profile the plan samples (x1_ref in motor mode, x2_ref in load mode).
    pub profile: Profile,
    /// Samples at t_k = k dt, k = 0 .. len - 1; the last is the target at rest.
    pub samples: Vec<RefSample>,
    /// max |force_ff| over the move (continuous time), N.
    pub peak_force: f64,
    /// Time of that peak, s.
    pub peak_force_t: f64,
    /// End of the reference, s: the profile's duration in motor mode; in load mode the time at
    /// which |e| falls below [`DEFLECTION_END_TOL`] after the profile has ended (e decays as
    /// exp(-k t / c) once the load is at rest, a few ms).
    pub t_end: f64,
}

impl Plan {
    /// Samples the move at t_k = k dt from k = 0 until the first sample at or after `t_end`
    /// (that last sample is the target at rest, force 0). Refuses an invalid move or plant, and
    /// a plan whose peak force exceeds `plant.force_limit`.
    pub fn build(m: &MoveParams, plant: &PlantParams, dt: f64) -> Result<Plan, PlanError> {
        validate_move(m, plant).map_err(PlanError::InvalidMove)?;
        positive("dt", dt)?;
        check_plant(plant, m)?;
        let profile = Profile::from_move(m)?;
        let built = match m.mode {
            MoveMode::Motor => sample_motor_mode(&profile, &profile, plant, *plant, dt),
            MoveMode::Load => sample_load_mode(&profile, &profile, plant, *plant, dt)?,
        };
        let (mut samples, peak, t_end) = built;
        if let Some(last) = samples.last_mut() {
            *last = RefSample::rest(m.target);
        }
        if peak.value > plant.force_limit {
            return Err(PlanError::ForceLimit {
                peak: peak.value,
                limit: plant.force_limit,
                at_t: peak.t,
                mode: m.mode,
            });
        }
        Ok(Plan {
            dt,
            start: m.start,
            target: m.target,
            mode: m.mode,
            profile,
            samples,
            peak_force: peak.value,
            peak_force_t: peak.t,
            t_end,
        })
    }

    /// Sample `k`; beyond the end, the final sample (hold at the target at rest).
    pub fn at(&self, k: usize) -> RefSample {
        self.samples[k.min(self.samples.len() - 1)]
    }

    /// Number of samples (>= 1).
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    /// Always false: a plan has at least its final sample.
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }
}

fn check_plant(plant: &PlantParams, m: &MoveParams) -> Result<(), PlanError> {
    check_plant_constants(plant)?;
    // k is affine in x2 and every profile is monotone, so its ends bound k along the move.
    for x in [m.start, m.target] {
        check_stiffness(plant.stiffness(x))?;
    }
    Ok(())
}

/// Masses and force limit finite and > 0, damping finite and >= 0.
pub(crate) fn check_plant_constants(plant: &PlantParams) -> Result<(), PlanError> {
    let bad = |field, value, limit| {
        Err(PlanError::InvalidPlant {
            field,
            value,
            limit,
        })
    };
    for (field, value) in [
        ("m1", plant.m1),
        ("m2", plant.m2),
        ("force_limit", plant.force_limit),
    ] {
        if !(value.is_finite() && value > 0.0) {
            return bad(field, value, "finite and > 0");
        }
    }
    if !(plant.c.is_finite() && plant.c >= 0.0) {
        return bad("c", plant.c, "finite and >= 0");
    }
    Ok(())
}

/// A stiffness the move reaches: finite and > 0 (NOTES "Keep k(x2) positive").
pub(crate) fn check_stiffness(k: f64) -> Result<(), PlanError> {
    if k.is_finite() && k > 0.0 {
        Ok(())
    } else {
        Err(PlanError::InvalidPlant {
            field: "stiffness k(x2) along the move",
            value: k,
            limit: "finite and > 0",
        })
    }
}

/// Largest |force| seen and when.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Peak {
    pub(crate) value: f64,
    pub(crate) t: f64,
}

impl Peak {
    pub(crate) fn see(&mut self, t: f64, force: f64) {
        // NaN counts as a violation.
        if force.is_nan() || force.abs() > self.value {
            self.value = if force.is_nan() {
                f64::INFINITY
            } else {
                force.abs()
            };
            self.t = t;
        }
    }
}

/// Index of the first sample at or after `t_end`.
pub(crate) fn last_index(t_end: f64, dt: f64) -> usize {
    ((t_end - KNOT_TOL) / dt).ceil().max(0.0) as usize
}

/// Motor mode: the motor follows `motor` (whose time law is `profile`: duration, kind), the
/// load responds with the stiffness `stiffness`; samples to the first at or after the
/// profile's end, the peak force over the substeps, and that end.
pub(crate) fn sample_motor_mode<R: Reference, S: StiffnessSchedule>(
    profile: &Profile,
    motor: &R,
    plant: &PlantParams,
    stiffness: S,
    dt: f64,
) -> (Vec<RefSample>, Peak, f64) {
    let (m1, m2) = (plant.m1, plant.m2);
    let t_end = profile.duration();
    let n = last_index(t_end, dt) + 1;
    let mut load = DrivenLoad::with_stiffness(motor, plant, stiffness);
    let mut peak = Peak::default();
    let mut samples = Vec::with_capacity(n);
    for k in 0..n {
        load.advance_to(k as f64 * dt, |t, motor, l| {
            peak.see(t, m1 * motor.a + m2 * l.a2)
        });
        let (motor, l) = (load.motor(), load.load());
        let force_ff = m1 * motor.a + m2 * l.a2;
        peak.see(load.time(), force_ff);
        samples.push(RefSample {
            x1: motor.p,
            v1: motor.v,
            a1: motor.a,
            x2: motor.p,
            v2: motor.v,
            a2: motor.a,
            force_ff,
        });
    }
    (samples, peak, t_end)
}

/// Load mode: the load follows `load_ref` (whose time law is `profile`), the motor reference by
/// inversion with the stiffness `stiffness`; samples until the deflection has decayed (see
/// [`Plan::t_end`]), the peak force over the substeps, and that end.
pub(crate) fn sample_load_mode<R: Reference, S: StiffnessSchedule>(
    profile: &Profile,
    load_ref: &R,
    plant: &PlantParams,
    stiffness: S,
    dt: f64,
) -> Result<(Vec<RefSample>, Peak, f64), PlanError> {
    let (m1, m2) = (plant.m1, plant.m2);
    let duration = profile.duration();
    if plant.c == 0.0 && matches!(profile, Profile::Scurve(_)) && duration > 0.0 {
        // Undamped inversion of a jerk-discontinuous profile: e' = m2 j2 / k jumps at t = 0,
        // so x1''_ref holds an impulse there.
        return Err(PlanError::ForceLimit {
            peak: f64::INFINITY,
            limit: plant.force_limit,
            at_t: 0.0,
            mode: MoveMode::Load,
        });
    }
    let force = |load: &Kinematics, a1: f64| m1 * a1 + m2 * load.a;
    let mut inv = LoadInversion::with_stiffness(load_ref, plant, stiffness);
    let mut peak = Peak::default();
    let mut samples = Vec::with_capacity(last_index(duration, dt) + 32);
    let mut t_end = (duration <= KNOT_TOL).then_some(duration.max(0.0));
    let mut k = 0usize;
    loop {
        let tk = k as f64 * dt;
        if t_end.is_none() && tk >= duration - KNOT_TOL {
            inv.advance_to(duration, |t, l, r| peak.see(t, force(l, r.a1)));
            // At rest at the target the ODE is c e' + k e = 0: e decays exponentially.
            let e = inv.motor().e.abs();
            let decay = if e > DEFLECTION_END_TOL {
                plant.c / inv.stiffness().k * (e / DEFLECTION_END_TOL).ln()
            } else {
                0.0
            };
            t_end = Some(duration + decay);
        }
        inv.advance_to(tk, |t, l, r| peak.see(t, force(l, r.a1)));
        let (l, r) = (inv.load(), inv.motor());
        peak.see(inv.time(), force(&l, r.a1));
        samples.push(RefSample {
            x1: r.x1,
            v1: r.v1,
            a1: r.a1,
            x2: l.p,
            v2: l.v,
            a2: l.a,
            force_ff: force(&l, r.a1),
        });
        if matches!(t_end, Some(te) if tk >= te - KNOT_TOL) {
            return Ok((samples, peak, t_end.unwrap_or(duration)));
        }
        k += 1;
    }
}
