//! Motor velocity estimation (NOTES.md, sensors): the drive's velocity when the ideal sensor
//! model provides a valid one, otherwise the backward difference of the encoder through a
//! first-order low-pass `y += beta (raw - y)`, `beta = 1 - exp(-2 pi fc dt)`.
//!
//! Owns only the estimator's recursion; it must not quantise, add noise or know where the
//! samples come from. `update` does not allocate.

use ipc_types::SensorModel;
use std::f64::consts::PI;

/// Difference-and-filter velocity estimator.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VelocityEstimator {
    model: SensorModel,
    beta: f64,
    dt: f64,
    x_prev: f64,
    y: f64,
    primed: bool,
}

/// Filter coefficient of the first-order low-pass: the discrete pole `1 - beta = exp(-2 pi fc dt)`
/// is the continuous pole `-2 pi fc` mapped exactly (impulse invariance).
pub fn low_pass_beta(cutoff_hz: f64, dt: f64) -> f64 {
    1.0 - (-2.0 * PI * cutoff_hz * dt).exp()
}

impl VelocityEstimator {
    /// `cutoff_hz` and `dt` (s) are validated by the configuration (0 < fc < Nyquist).
    pub fn new(model: SensorModel, cutoff_hz: f64, dt: f64) -> Self {
        Self {
            model,
            beta: low_pass_beta(cutoff_hz, dt),
            dt,
            x_prev: 0.0,
            y: 0.0,
            primed: false,
        }
    }

    /// The filter coefficient beta.
    pub fn beta(&self) -> f64 {
        self.beta
    }

    /// Velocity estimate, m/s, from the encoder sample `x1_mes` (m) and the drive's velocity
    /// `v1_drive` (m/s, used only by the ideal model and only when `v1_valid`).
    ///
    /// The first sample after [`Self::new`] returns 0 and stores `x1_mes`. While the drive
    /// velocity is used, the filter is kept at it (`y = v1_drive`, `x_prev = x1_mes`) so that a
    /// fall-back to the difference starts from the last good value instead of from 0.
    #[inline]
    pub fn update(&mut self, x1_mes: f64, v1_drive: f64, v1_valid: bool) -> f64 {
        self.update_after(x1_mes, v1_drive, v1_valid, 1)
    }

    /// [`Self::update`] for a sample `periods` sample periods after the previous one (the
    /// runtime can lose a frame): the difference is divided by the real interval, and the
    /// filter advances as it would have over the missing samples with the same raw velocity.
    #[inline]
    pub fn update_after(
        &mut self,
        x1_mes: f64,
        v1_drive: f64,
        v1_valid: bool,
        periods: u32,
    ) -> f64 {
        if self.model == SensorModel::Ideal && v1_valid {
            self.x_prev = x1_mes;
            self.y = v1_drive;
            self.primed = true;
            return v1_drive;
        }
        if !self.primed {
            self.x_prev = x1_mes;
            self.y = 0.0;
            self.primed = true;
            return 0.0;
        }
        let n = periods.max(1);
        let raw = (x1_mes - self.x_prev) / (self.dt * n as f64);
        self.x_prev = x1_mes;
        for _ in 0..n.min(64) {
            self.y += self.beta * (raw - self.y);
        }
        self.y
    }

    /// Declares the axis at rest at `x1` (m): the filter output is cleared and `x1` becomes the
    /// previous sample, so the next update differences against it (0 if the encoder still
    /// reads `x1`).
    pub fn reset(&mut self, x1: f64) {
        self.x_prev = x1;
        self.y = 0.0;
        self.primed = true;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 1e-3;

    #[test]
    fn a_lost_sample_does_not_double_the_velocity() {
        let mut e = VelocityEstimator::new(SensorModel::Realistic, 200.0, DT);
        let mut x = 0.0;
        e.update(x, 0.0, false);
        for _ in 0..200 {
            x += 1.5 * DT;
            e.update(x, 0.0, false);
        }
        x += 2.0 * 1.5 * DT;
        let v = e.update_after(x, 0.0, false, 2);
        assert!((v - 1.5).abs() < 1e-9, "{v}");
        // Treating the same sample as one period later would have read about 3 m/s.
        let mut f = e;
        x += 2.0 * 1.5 * DT;
        assert!(f.update(x, 0.0, false) > 2.0);
    }

    #[test]
    fn ideal_valid_returns_the_drive_velocity() {
        let mut e = VelocityEstimator::new(SensorModel::Ideal, 200.0, DT);
        assert_eq!(e.update(0.3, 1.25, true), 1.25);
        assert_eq!(e.update(0.7, -0.5, true), -0.5);
    }

    #[test]
    fn realistic_ignores_the_drive_velocity() {
        let mut e = VelocityEstimator::new(SensorModel::Realistic, 200.0, DT);
        assert_eq!(e.update(0.3, 1.25, true), 0.0, "first sample primes");
        let beta = e.beta();
        let v = e.update(0.3 + 1e-3, 1.25, true);
        assert!((v - beta * 1.0).abs() < 1e-12, "{v}");
    }

    #[test]
    fn ideal_falls_back_from_the_last_drive_velocity() {
        let mut e = VelocityEstimator::new(SensorModel::Ideal, 200.0, DT);
        e.update(0.0, 2.0, true);
        // Moving at 2 m/s: difference 2 m/s, filter already at 2.
        let v = e.update(2.0 * DT, 0.0, false);
        assert!((v - 2.0).abs() < 1e-12, "{v}");
    }

    #[test]
    fn beta_matches_the_notes() {
        // 1 - exp(-2 pi 200 1e-3) = 1 - exp(-1.256637) = 0.715390
        let b = low_pass_beta(200.0, DT);
        assert!((b - 0.715_390).abs() < 1e-6, "{b}");
    }

    #[test]
    fn step_response_is_one_minus_pole_power() {
        // Encoder ramp at v from n = 0: every raw difference is exactly v, so the filter sees a
        // step and y_n = v (1 - (1 - beta)^n).
        let v = 0.8;
        let mut e = VelocityEstimator::new(SensorModel::Realistic, 200.0, DT);
        let beta = e.beta();
        assert_eq!(e.update(0.0, 0.0, false), 0.0);
        for n in 1..=30 {
            let y = e.update(v * DT * n as f64, 0.0, false);
            let expected = v * (1.0 - (1.0 - beta).powi(n));
            assert!((y - expected).abs() < 1e-12, "n {n}: {y} vs {expected}");
        }
    }

    #[test]
    fn reset_restarts_at_rest() {
        let mut e = VelocityEstimator::new(SensorModel::Realistic, 200.0, DT);
        e.update(0.0, 0.0, false);
        e.update(0.01, 0.0, false);
        e.reset(0.5);
        assert_eq!(e.update(0.5, 0.0, false), 0.0);
        let y = e.update(0.5 + 1e-3, 0.0, false);
        assert!((y - e.beta()).abs() < 1e-12);
    }

    /// Steady-state gain of the filter on a sinusoidal raw velocity, measured by projecting
    /// the output on sin and cos over many samples.
    fn measured_gain(cutoff_hz: f64, f: f64) -> f64 {
        let w = 2.0 * PI * f;
        let mut e = VelocityEstimator::new(SensorModel::Realistic, cutoff_hz, DT);
        // x_n = dt sum_{i <= n} sin(w i dt): its backward difference is exactly sin(w n dt).
        let mut x = 0.0;
        e.update(x, 0.0, false);
        let skip = 2000;
        let n = 200_000;
        let (mut s, mut c) = (0.0, 0.0);
        for i in 1..=skip + n {
            let t = i as f64 * DT;
            x += DT * (w * t).sin();
            let y = e.update(x, 0.0, false);
            if i > skip {
                s += y * (w * t).sin();
                c += y * (w * t).cos();
            }
        }
        2.0 * (s * s + c * c).sqrt() / n as f64
    }

    /// |beta / (1 - (1 - beta) e^(-j theta))|, theta = 2 pi f dt.
    fn discrete_gain(beta: f64, f: f64) -> f64 {
        let a = 1.0 - beta;
        let th = 2.0 * PI * f * DT;
        beta / (1.0 - 2.0 * a * th.cos() + a * a).sqrt()
    }

    /// Frequency where the discrete gain is 1/sqrt(2): cos theta = (1 + a^2 - 2 beta^2) / (2 a).
    fn minus_3db_hz(beta: f64) -> f64 {
        let a = 1.0 - beta;
        ((1.0 + a * a - 2.0 * beta * beta) / (2.0 * a)).acos() / (2.0 * PI * DT)
    }

    #[test]
    fn frequency_response_matches_the_discrete_gain() {
        for (fc, f) in [(200.0, 50.0), (200.0, 200.0), (200.0, 233.9), (10.0, 10.0)] {
            let beta = low_pass_beta(fc, DT);
            let g = measured_gain(fc, f);
            let expected = discrete_gain(beta, f);
            assert!(
                (g - expected).abs() < 2e-3,
                "fc {fc} f {f}: {g} vs {expected}"
            );
        }
    }

    #[test]
    fn minus_3db_point_is_near_the_cutoff() {
        // 200 Hz at 1 kHz is close to Nyquist: the exact -3 dB point of the discrete filter is
        // 233.9 Hz (gain at 200 Hz is 0.752, -2.5 dB). Far below Nyquist it tends to fc.
        let f200 = minus_3db_hz(low_pass_beta(200.0, DT));
        assert!((f200 - 233.9).abs() < 0.1, "{f200}");
        let g = measured_gain(200.0, f200);
        assert!((g - std::f64::consts::FRAC_1_SQRT_2).abs() < 2e-3, "{g}");
        let f10 = minus_3db_hz(low_pass_beta(10.0, DT));
        assert!((f10 / 10.0 - 1.0).abs() < 0.01, "{f10}");
    }

    proptest::proptest! {
        #[test]
        fn steady_ramp_converges_to_the_slope(v in -3.0..3.0f64, x0 in -1.0..1.0f64,
                                              fc in 5.0..400.0f64) {
            let mut e = VelocityEstimator::new(SensorModel::Realistic, fc, DT);
            let mut y = 0.0;
            for n in 0..2000 {
                y = e.update(x0 + v * DT * n as f64, 0.0, false);
            }
            // After 2000 samples the transient (1 - beta)^1999 is below 1e-10 for fc >= 5 Hz.
            proptest::prop_assert!((y - v).abs() < 1e-8, "{} vs {}", y, v);
        }
    }
}
