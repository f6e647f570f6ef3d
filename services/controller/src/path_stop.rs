//! The controlled stop of several axes at once, along the path they were on: every axis
//! decelerates at a constant rate from its reference (x_i0, v_i0) so that all reach standstill
//! at the same instant T. Then
//!
//! ```text
//! x_i(t) = x_i0 + v_i0 (t - t^2 / (2 T)),   v_i(t) = v_i0 (1 - t / T),   t in [0, T]
//! ```
//! is one time law g(t) = t - t^2 / (2 T) times each axis's velocity: the tool moves on the
//! straight line through x0 along v0, which on a straight path is the path itself. T is the
//! shortest stop that keeps the path's speed |v0| decelerating at no more than `decel` and every
//! axis at no more than its own limit: T = max(|v0| / decel, max_i |v_i0| / a_max_i).
//!
//! With one axis it is the single axis's constant-deceleration ramp. Pure arithmetic on the
//! given numbers: no clock (t is seconds since the stop began), no allocation after `new`
//! (fixed capacity [`MAX_AXES`]).

use ipc_types::machine::MAX_AXES;

/// A synchronised stop of up to [`MAX_AXES`] axes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathStop {
    n: usize,
    x0: [f64; MAX_AXES],
    v0: [f64; MAX_AXES],
    /// Common stop duration T, s (0: already at rest).
    duration: f64,
}

/// One axis's stop reference at an instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StopSample {
    pub x: f64,
    pub v: f64,
    pub a: f64,
}

impl PathStop {
    /// The stop from positions `x0` and velocities `v0` (m, m/s), the path deceleration
    /// `decel` and each axis's own deceleration limit `a_max` (m/s^2; infinite: none).
    ///
    /// # Panics
    /// If the slices differ in length or hold more than [`MAX_AXES`] axes, or `decel` is not
    /// finite and > 0: a configuration check refuses those before anything moves.
    pub fn new(x0: &[f64], v0: &[f64], decel: f64, a_max: &[f64]) -> Self {
        let n = x0.len();
        assert!(n <= MAX_AXES && v0.len() == n && a_max.len() == n);
        assert!(
            decel.is_finite() && decel > 0.0,
            "stop deceleration {decel}"
        );
        let speed = v0.iter().map(|v| v * v).sum::<f64>().sqrt();
        let duration = v0
            .iter()
            .zip(a_max)
            .map(|(v, a)| v.abs() / a)
            .fold(speed / decel, f64::max);
        let mut s = Self {
            n,
            x0: [0.0; MAX_AXES],
            v0: [0.0; MAX_AXES],
            duration,
        };
        s.x0[..n].copy_from_slice(x0);
        s.v0[..n].copy_from_slice(v0);
        s
    }

    /// T, s.
    pub fn duration(&self) -> f64 {
        self.duration
    }

    pub fn len(&self) -> usize {
        self.n
    }

    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// Where the stop ends, axis `i`: x_i0 + v_i0 T / 2.
    pub fn end(&self, i: usize) -> f64 {
        self.x0[i] + 0.5 * self.v0[i] * self.duration
    }

    /// Axis `i` at `t` s after the stop began (at rest at its end from T on).
    pub fn at(&self, i: usize, t: f64) -> StopSample {
        let big_t = self.duration;
        if big_t <= 0.0 || t >= big_t {
            return StopSample {
                x: self.end(i),
                v: 0.0,
                a: 0.0,
            };
        }
        let t = t.max(0.0);
        let v0 = self.v0[i];
        StopSample {
            x: self.x0[i] + v0 * (t - t * t / (2.0 * big_t)),
            v: v0 * (1.0 - t / big_t),
            a: -v0 / big_t,
        }
    }

    /// Whether every axis is at rest at `t`.
    pub fn done(&self, t: f64) -> bool {
        t >= self.duration
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_axis_is_the_constant_deceleration_ramp() {
        let s = PathStop::new(&[0.3], &[-1.2], 4.0, &[f64::INFINITY]);
        assert!((s.duration() - 0.3).abs() < 1e-15);
        let p = s.at(0, 0.1);
        assert!((p.x - (0.3 - 0.12 + 0.5 * 4.0 * 0.01)).abs() < 1e-15);
        assert!((p.v - (-1.2 + 0.4)).abs() < 1e-15);
        assert_eq!(p.a, 4.0);
        assert!((s.end(0) - (0.3 - 1.2 * 1.2 / 8.0)).abs() < 1e-15);
        assert_eq!(s.at(0, 1.0).v, 0.0);
    }

    #[test]
    fn an_axis_limit_lengthens_the_common_stop() {
        // Path speed 1 m/s at 4 m/s^2 would take 0.25 s; Y at 0.6 m/s may brake at 1 m/s^2.
        let s = PathStop::new(&[0.0, 0.0], &[0.8, 0.6], 4.0, &[10.0, 1.0]);
        assert!((s.duration() - 0.6).abs() < 1e-15);
        assert!((s.at(1, 0.0).a.abs() - 1.0).abs() < 1e-15);
        assert!(s.at(0, 0.0).a.abs() < 4.0);
    }

    #[test]
    fn every_axis_stays_on_the_line_and_stops_together() {
        let (x0, v0) = ([0.2, 0.1, 0.315], [1.8, 0.8, 0.0]);
        let s = PathStop::new(&x0, &v0, 4.0, &[f64::INFINITY; 3]);
        for k in 0..=100 {
            let t = s.duration() * k as f64 / 100.0;
            let (px, py, pz) = (s.at(0, t), s.at(1, t), s.at(2, t));
            // (x - x0) v0_y == (y - y0) v0_x: on the line through x0 along v0.
            assert!(((px.x - x0[0]) * v0[1] - (py.x - x0[1]) * v0[0]).abs() < 1e-15);
            assert_eq!(pz.x, 0.315);
            // The path's deceleration is the limit: |a| = |v0| / T = decel.
            let a = (px.a * px.a + py.a * py.a).sqrt();
            assert!((a - 4.0).abs() < 1e-12 || s.done(t));
        }
        assert!(s.done(s.duration()));
        assert_eq!(s.at(0, s.duration()).v, 0.0);
        assert_eq!(s.at(1, s.duration()).v, 0.0);
    }

    #[test]
    fn at_rest_it_holds() {
        let s = PathStop::new(&[0.5, 0.2], &[0.0, 0.0], 4.0, &[1.0, 1.0]);
        assert_eq!(s.duration(), 0.0);
        assert_eq!(
            s.at(0, 0.0),
            StopSample {
                x: 0.5,
                v: 0.0,
                a: 0.0
            }
        );
    }
}
