//! `[identify]`: the identification sequence of `flexaxis identify` (stroke points, the
//! multisine's band and force, how long it runs) and, for the simulated backend only, the
//! machine it simulates when that differs from the model in `[plant]` (to validate the
//! identification against a known truth). Plain data and its checks: the sequence itself is
//! the launcher's, the estimators are the trajectory and controller crates'.

use crate::config::{out_of_range, positive, ConfigError, PlantSection};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IdentifySection {
    /// Stroke points excited, evenly spaced from `stroke_min + margin` to
    /// `stroke_max - margin`. Default 5.
    pub points: u32,
    /// Distance of the first and last point from the stroke's ends, m. Default 0.05.
    pub margin: f64,
    /// The multisine's band, Hz. Default 2 to 30.
    pub f_lo_hz: f64,
    pub f_hi_hz: f64,
    /// The multisine's RMS force, added to the law's command, N. Default 800 (below it, the
    /// encoder's quantisation of the small motor motion biases m1 beyond its interval).
    pub rms_n: f64,
    /// One period of the multisine, samples (the frequency resolution is rate / this).
    /// Default 4096.
    pub period_samples: u32,
    /// Periods averaged per point, after one period that lets the transient decay.
    /// Default 4.
    pub periods: u32,
    /// Rest at each point before the excitation, s. Default 1.
    pub settle_s: f64,
    /// The simulated backend's machine when it is not `[plant]` (the truth to identify;
    /// `[plant]` stays the model the controller and planner believe). Default: `[plant]`.
    pub sim_plant: Option<PlantSection>,
}

impl Default for IdentifySection {
    fn default() -> Self {
        Self {
            points: 5,
            margin: 0.05,
            f_lo_hz: 2.0,
            f_hi_hz: 30.0,
            rms_n: 800.0,
            period_samples: 4096,
            periods: 4,
            settle_s: 1.0,
            sim_plant: None,
        }
    }
}

/// Crest factor assumed of the multisine when its peak is checked against the drive: a
/// Schroeder-phased multisine stays below it.
pub const CREST_FACTOR_LIMIT: f64 = 2.5;

impl IdentifySection {
    /// Refuses the first value outside its limits; `rate_hz` and `plant` are the loop's.
    pub fn validate(&self, rate_hz: f64, plant: &PlantSection) -> Result<(), ConfigError> {
        if !(3..=50).contains(&self.points) {
            return Err(out_of_range("identify.points", self.points, "in 3..=50"));
        }
        let stroke = plant.stroke_max - plant.stroke_min;
        if !(self.margin.is_finite() && self.margin >= 0.0 && 2.0 * self.margin < stroke) {
            return Err(out_of_range(
                "identify.margin",
                self.margin,
                format!(">= 0 and < half the stroke ({} m)", stroke / 2.0),
            ));
        }
        positive("identify.f_lo_hz", self.f_lo_hz)?;
        if !(self.f_hi_hz.is_finite()
            && self.f_hi_hz > self.f_lo_hz
            && self.f_hi_hz < rate_hz / 2.0)
        {
            return Err(out_of_range(
                "identify.f_hi_hz",
                self.f_hi_hz,
                format!(
                    "> identify.f_lo_hz and < half the rate ({} Hz)",
                    rate_hz / 2.0
                ),
            ));
        }
        positive("identify.rms_n", self.rms_n)?;
        if CREST_FACTOR_LIMIT * self.rms_n > 0.5 * plant.force_limit {
            return Err(out_of_range(
                "identify.rms_n",
                self.rms_n,
                format!(
                    "<= half the drive's force limit / crest factor {CREST_FACTOR_LIMIT} = {} N (the law needs the rest)",
                    0.5 * plant.force_limit / CREST_FACTOR_LIMIT
                ),
            ));
        }
        if !(256..=65_536).contains(&self.period_samples) {
            return Err(out_of_range(
                "identify.period_samples",
                self.period_samples,
                "in 256..=65536",
            ));
        }
        if self.f_lo_hz < rate_hz / self.period_samples as f64 {
            return Err(out_of_range(
                "identify.f_lo_hz",
                self.f_lo_hz,
                format!(
                    ">= the resolution rate / period_samples = {} Hz",
                    rate_hz / self.period_samples as f64
                ),
            ));
        }
        if !(4..=64).contains(&self.periods) {
            return Err(out_of_range("identify.periods", self.periods, "in 4..=64"));
        }
        if !(self.settle_s.is_finite() && (0.0..=60.0).contains(&self.settle_s)) {
            return Err(out_of_range(
                "identify.settle_s",
                self.settle_s,
                "in [0, 60] s",
            ));
        }
        if let Some(p) = &self.sim_plant {
            p.validate()?;
            if p.stroke_min != plant.stroke_min || p.stroke_max != plant.stroke_max {
                return Err(out_of_range(
                    "identify.sim_plant.stroke_min",
                    p.stroke_min,
                    "the stroke of [plant] (the machine and its model share the stroke)",
                ));
            }
        }
        Ok(())
    }

    /// The stroke points, m.
    pub fn stroke_points(&self, plant: &PlantSection) -> Vec<f64> {
        let (a, b) = (
            plant.stroke_min + self.margin,
            plant.stroke_max - self.margin,
        );
        let n = self.points.max(2) as usize;
        (0..n)
            .map(|i| a + (b - a) * i as f64 / (n - 1) as f64)
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_pass_and_each_bad_value_is_named() {
        let plant = PlantSection::default();
        assert_eq!(IdentifySection::default().validate(1000.0, &plant), Ok(()));
        let bad = [
            (
                IdentifySection {
                    points: 2,
                    ..Default::default()
                },
                "identify.points",
            ),
            (
                IdentifySection {
                    margin: 0.6,
                    ..Default::default()
                },
                "identify.margin",
            ),
            (
                IdentifySection {
                    f_hi_hz: 600.0,
                    ..Default::default()
                },
                "identify.f_hi_hz",
            ),
            (
                IdentifySection {
                    f_lo_hz: 0.1,
                    ..Default::default()
                },
                "identify.f_lo_hz",
            ),
            (
                IdentifySection {
                    rms_n: 3000.0,
                    ..Default::default()
                },
                "identify.rms_n",
            ),
            (
                IdentifySection {
                    periods: 2,
                    ..Default::default()
                },
                "identify.periods",
            ),
            (
                IdentifySection {
                    period_samples: 100,
                    ..Default::default()
                },
                "identify.period_samples",
            ),
            (
                IdentifySection {
                    settle_s: -1.0,
                    ..Default::default()
                },
                "identify.settle_s",
            ),
            (
                IdentifySection {
                    sim_plant: Some(PlantSection {
                        stroke_max: 1.1,
                        ..plant
                    }),
                    ..Default::default()
                },
                "identify.sim_plant.stroke_min",
            ),
        ];
        for (section, key) in bad {
            let e = section.validate(1000.0, &plant).unwrap_err().to_string();
            assert!(e.contains(key), "{key}: {e}");
        }
        let points = IdentifySection::default().stroke_points(&plant);
        assert_eq!(points.len(), 5);
        assert!((points[0] - 0.05).abs() < 1e-12 && (points[4] - 0.95).abs() < 1e-12);
    }
}
