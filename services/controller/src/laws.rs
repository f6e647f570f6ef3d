//! The two control laws of NOTES.md and the bumpless transfer between them.
//!
//! Owns the force computation `u = f(reference, measurement, law state)` at one sample instant.
//! It must not read sensors, clocks or configuration files, nor saturate the force: the runtime
//! saturates to the drive's limit and passes the force it really applied back to
//! [`BumplessSwitch::switch_to`]. No `step` allocates.

use ipc_types::{ControllerParams, LawKind};

/// Motor reference at one sample instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Reference {
    /// Position x1_ref, m.
    pub x1: f64,
    /// Velocity x1'_ref, m/s.
    pub v1: f64,
    /// Acceleration x1''_ref, m/s^2.
    pub a1: f64,
}

/// What the controller knows of the plant at one sample instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Measurement {
    /// Encoder position x1_mes, m.
    pub x1: f64,
    /// Estimated motor velocity x1'_mes, m/s (see [`crate::velocity`]).
    pub v1: f64,
    /// Accelerometer reading of the load x2''_mes, m/s^2.
    pub a2: f64,
}

/// Acceleration feedback, Eq. 5:
/// `u = m2h a2_mes + m1h a1_ref + k1 (v1_ref - v1_mes) + k2 (x1_ref - x1_mes)`.
///
/// Stateless: the positive feedback of the load acceleration cancels the spring and damper force
/// on the motor, and the PD places the rigid motor's poles.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AccelerationFeedback {
    /// Controller's motor modal mass, kg.
    pub m1h: f64,
    /// Controller's load modal mass, kg.
    pub m2h: f64,
    /// Velocity gain, N s/m.
    pub k1: f64,
    /// Position gain, N/m.
    pub k2: f64,
}

impl AccelerationFeedback {
    pub fn new(p: &ControllerParams) -> Self {
        Self {
            m1h: p.m1,
            m2h: p.m2,
            k1: p.k1,
            k2: p.k2,
        }
    }

    /// Force, N.
    #[inline]
    pub fn output(&self, r: &Reference, m: &Measurement) -> f64 {
        self.m2h * m.a2 + self.m1h * r.a1 + self.k1 * (r.v1 - m.v1) + self.k2 * (r.x1 - m.x1)
    }

    /// Force, N (the law has no state, so this equals [`Self::output`]).
    #[inline]
    pub fn step(&mut self, r: &Reference, m: &Measurement) -> f64 {
        self.output(r, m)
    }
}

/// The conventional loop of NOTES.md: PID on the encoder with rigid-body feed-forward,
/// `u = (m1h + m2h) a1_ref + kd (v1_ref - v1_mes) + kp e + ki I`, `e = x1_ref - x1_mes`.
///
/// The integral is forward Euler, `I_(k+1) = I_k + dt e_k`, `I_0 = 0`: the force at t_k uses
/// the integral of the errors before t_k, so it has no direct term in the current error beyond
/// `kp`. The stability analysis of [`crate::margin`] models exactly this recursion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IndustrialLoop {
    /// Position gain, N/m.
    pub kp: f64,
    /// Velocity gain, N s/m.
    pub kd: f64,
    /// Integral gain, N/(m s).
    pub ki: f64,
    /// Rigid-body feed-forward mass m1h + m2h, kg.
    pub mass_ff: f64,
    /// Integral of the position error, m s.
    pub integral: f64,
    /// Sample period, s.
    pub dt: f64,
}

impl IndustrialLoop {
    pub fn new(p: &ControllerParams) -> Self {
        Self {
            kp: p.kp,
            kd: p.kd,
            ki: p.ki,
            mass_ff: p.m1 + p.m2,
            integral: 0.0,
            dt: p.period(),
        }
    }

    /// Force, N, that [`Self::step`] would return for these inputs; changes nothing.
    #[inline]
    pub fn output(&self, r: &Reference, m: &Measurement) -> f64 {
        self.mass_ff * r.a1
            + self.kd * (r.v1 - m.v1)
            + self.kp * (r.x1 - m.x1)
            + self.ki * self.integral
    }

    /// Force, N; then advances the integral by one period.
    #[inline]
    pub fn step(&mut self, r: &Reference, m: &Measurement) -> f64 {
        let u = self.output(r, m);
        self.integral += self.dt * (r.x1 - m.x1);
        u
    }

    /// Clears the integral.
    pub fn reset(&mut self) {
        self.integral = 0.0;
    }
}

/// One of the two laws.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Law {
    Accfb(AccelerationFeedback),
    Industrial(IndustrialLoop),
}

impl Law {
    /// A law of `kind` with the gains of `p`, integral cleared.
    pub fn new(kind: LawKind, p: &ControllerParams) -> Self {
        match kind {
            LawKind::Accfb => Law::Accfb(AccelerationFeedback::new(p)),
            LawKind::Industrial => Law::Industrial(IndustrialLoop::new(p)),
        }
    }

    pub fn kind(&self) -> LawKind {
        match self {
            Law::Accfb(_) => LawKind::Accfb,
            Law::Industrial(_) => LawKind::Industrial,
        }
    }

    /// Force, N, that [`Self::step`] would return for these inputs; changes nothing.
    #[inline]
    pub fn output(&self, r: &Reference, m: &Measurement) -> f64 {
        match self {
            Law::Accfb(l) => l.output(r, m),
            Law::Industrial(l) => l.output(r, m),
        }
    }

    /// Force, N; advances the law's state by one period.
    #[inline]
    pub fn step(&mut self, r: &Reference, m: &Measurement) -> f64 {
        match self {
            Law::Accfb(l) => l.step(r, m),
            Law::Industrial(l) => l.step(r, m),
        }
    }
}

/// Default time constant of the bumpless transfer's decaying offset, s.
pub const DEFAULT_BUMPLESS_TIME_CONSTANT_S: f64 = 0.050;

/// A law with bumpless transfer: when the runtime changes law mid-move (degrading acceleration
/// feedback to the industrial loop when the accelerometer fails, say), the force must not jump.
///
/// The output is `law(r, m) + u_offset`. [`Self::switch_to`] builds the new law (integral
/// cleared) and sets `u_offset = last_force - new_law(r, m)`, so the first step after the switch
/// with the same inputs returns exactly `last_force`. After each step the offset is multiplied by
/// `exp(-dt / tau)`: it is `u_offset_0 exp(-n dt / tau)` after n steps, a first-order decay of
/// time constant `tau` sampled exactly, below 1 % (e^-5 = 0.67 %) after 5 tau.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BumplessSwitch {
    params: ControllerParams,
    law: Law,
    offset: f64,
    decay: f64,
    time_constant_s: f64,
}

impl BumplessSwitch {
    /// Starts with `kind`, no offset; `time_constant_s` > 0 is the offset's decay time constant.
    ///
    /// # Panics
    /// If `time_constant_s` is not finite and positive (a programming error: it is a constant).
    pub fn new(kind: LawKind, p: &ControllerParams, time_constant_s: f64) -> Self {
        assert!(
            time_constant_s.is_finite() && time_constant_s > 0.0,
            "bumpless time constant {time_constant_s} s must be finite and > 0"
        );
        Self {
            params: *p,
            law: Law::new(kind, p),
            offset: 0.0,
            decay: (-p.period() / time_constant_s).exp(),
            time_constant_s,
        }
    }

    pub fn kind(&self) -> LawKind {
        self.law.kind()
    }

    pub fn law(&self) -> &Law {
        &self.law
    }

    /// Current additive offset, N.
    pub fn offset(&self) -> f64 {
        self.offset
    }

    /// Time constant of the offset's decay, s.
    pub fn time_constant_s(&self) -> f64 {
        self.time_constant_s
    }

    /// Force, N: the law's output plus the offset; then the offset decays by one period.
    #[inline]
    pub fn step(&mut self, r: &Reference, m: &Measurement) -> f64 {
        let u = self.law.step(r, m) + self.offset;
        self.offset *= self.decay;
        u
    }

    /// Replaces the law by a fresh one of `kind` whose first output for (`r`, `m`) is
    /// `last_force`, the force applied last (after saturation). `r` and `m` are the inputs the
    /// next [`Self::step`] will see; switching to the running kind re-initialises it the same way.
    pub fn switch_to(&mut self, kind: LawKind, last_force: f64, r: &Reference, m: &Measurement) {
        self.law = Law::new(kind, &self.params);
        self.offset = last_force - self.law.output(r, m);
    }

    /// Starts `kind` afresh: integral cleared, no offset. For a power stage that is off, where
    /// there is no applied force to be continuous with.
    pub fn restart(&mut self, kind: LawKind) {
        self.law = Law::new(kind, &self.params);
        self.offset = 0.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> ControllerParams {
        ControllerParams {
            law: LawKind::Accfb,
            rate_hz: 1000.0,
            m1: 350.0,
            m2: 46.0,
            k1: 1000.0,
            k2: 20_000.0,
            kp: 5.0e5,
            kd: 1.0e4,
            ki: 2.0e6,
            drift_warn: ipc_types::params::DEFAULT_DRIFT_WARN,
        }
    }

    const R: Reference = Reference {
        x1: 0.1,
        v1: 0.2,
        a1: 0.3,
    };
    const M: Measurement = Measurement {
        x1: 0.09,
        v1: 0.25,
        a2: -0.4,
    };

    #[test]
    fn accfb_hand_computed() {
        // 46 * -0.4 + 350 * 0.3 + 1000 * (0.2 - 0.25) + 20000 * (0.1 - 0.09)
        //  = -18.4 + 105 - 50 + 200 = 236.6 N
        let mut l = AccelerationFeedback::new(&params());
        assert!((l.step(&R, &M) - 236.6).abs() < 1e-9);
        assert!((l.step(&R, &M) - 236.6).abs() < 1e-9, "stateless");
    }

    #[test]
    fn industrial_hand_computed_with_forward_euler_integral() {
        // step 0: 396 * 0.3 + 1e4 * (0.2 - 0.25) + 5e5 * 0.01 + 2e6 * 0
        //       = 118.8 - 500 + 5000 = 4618.8 N; then I = 1e-3 * 0.01 = 1e-5 m s
        // step 1: 4618.8 + 2e6 * 1e-5 = 4638.8 N; then I = 2e-5
        // step 2: 4658.8 N
        let mut l = IndustrialLoop::new(&params());
        assert!((l.step(&R, &M) - 4618.8).abs() < 1e-9);
        assert!((l.step(&R, &M) - 4638.8).abs() < 1e-9);
        assert!((l.output(&R, &M) - 4658.8).abs() < 1e-9);
        assert!((l.step(&R, &M) - 4658.8).abs() < 1e-9);
        l.reset();
        assert!((l.step(&R, &M) - 4618.8).abs() < 1e-9);
    }

    #[test]
    fn law_dispatches_and_reports_kind() {
        let p = params();
        let mut a = Law::new(LawKind::Accfb, &p);
        let mut i = Law::new(LawKind::Industrial, &p);
        assert_eq!(a.kind(), LawKind::Accfb);
        assert_eq!(i.kind(), LawKind::Industrial);
        assert!((a.step(&R, &M) - 236.6).abs() < 1e-9);
        assert!((i.step(&R, &M) - 4618.8).abs() < 1e-9);
    }

    #[test]
    fn zero_error_gives_feed_forward_only() {
        let p = params();
        let r = Reference {
            x1: 0.5,
            v1: 1.0,
            a1: 2.0,
        };
        let m = Measurement {
            x1: 0.5,
            v1: 1.0,
            a2: 0.0,
        };
        assert!((Law::new(LawKind::Accfb, &p).step(&r, &m) - 700.0).abs() < 1e-9);
        assert!((Law::new(LawKind::Industrial, &p).step(&r, &m) - 792.0).abs() < 1e-9);
    }

    #[test]
    fn switch_is_bumpless_and_offset_decays_below_one_percent_in_five_tau() {
        let p = params();
        let tau = DEFAULT_BUMPLESS_TIME_CONSTANT_S;
        let mut s = BumplessSwitch::new(LawKind::Accfb, &p, tau);
        let mut ind = IndustrialLoop::new(&p);
        let last = s.step(&R, &M);
        assert!((last - 236.6).abs() < 1e-9);
        s.switch_to(LawKind::Industrial, last, &R, &M);
        assert_eq!(s.kind(), LawKind::Industrial);
        let first = s.step(&R, &M);
        assert!((first - last).abs() < 1e-9, "first {first} vs last {last}");
        let offset0 = last - 4618.8;
        // Same inputs: the gap to the bare industrial law is the offset, decaying geometrically.
        assert!((first - ind.step(&R, &M) - offset0).abs() < 1e-9);
        let n_tau = (tau * p.rate_hz).round() as usize;
        for n in 1..=5 * n_tau {
            let gap = s.step(&R, &M) - ind.step(&R, &M);
            let expected = offset0 * (-(n as f64) / p.rate_hz / tau).exp();
            assert!((gap - expected).abs() < 1e-9 * offset0.abs(), "n {n}");
        }
        assert!(s.offset().abs() < 0.01 * offset0.abs());
        assert!(
            s.offset().abs() > 0.005 * offset0.abs(),
            "e^-5 = 0.0067, not faster"
        );
    }

    #[test]
    fn switch_uses_the_applied_force_not_the_computed_one() {
        let p = params();
        let mut s = BumplessSwitch::new(LawKind::Industrial, &p, 0.05);
        let _unsaturated = s.step(&R, &M);
        let saturated = 1000.0;
        s.switch_to(LawKind::Accfb, saturated, &R, &M);
        assert!((s.step(&R, &M) - saturated).abs() < 1e-9);
    }

    proptest::proptest! {
        #[test]
        fn switch_never_jumps(x in -1.0..1.0f64, v in -2.0..2.0f64, a in -5.0..5.0f64,
                              xm in -1.0..1.0f64, vm in -2.0..2.0f64, am in -50.0..50.0f64,
                              to_industrial in proptest::bool::ANY) {
            let p = params();
            let r = Reference { x1: x, v1: v, a1: a };
            let m = Measurement { x1: xm, v1: vm, a2: am };
            let (from, to) = if to_industrial {
                (LawKind::Accfb, LawKind::Industrial)
            } else {
                (LawKind::Industrial, LawKind::Accfb)
            };
            let mut s = BumplessSwitch::new(from, &p, 0.05);
            let last = s.step(&r, &m);
            s.switch_to(to, last, &r, &m);
            let first = s.step(&r, &m);
            proptest::prop_assert!((first - last).abs() <= 1e-9 * (1.0 + last.abs()));
        }
    }
}
