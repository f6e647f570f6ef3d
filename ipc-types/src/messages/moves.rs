//! Trajectory -> bridge (and any tool): one message per finished move of an axis, with the
//! metrics the moves file has for it (the file stays the full record).

use super::{check_finite, check_flag, check_reserved, check_seq, Limits, Message, Reject};
use iceoryx2::prelude::ZeroCopySend;

/// A move's record closed: where it went and how it settled. A metric the move never reached
/// (never settled) is NaN.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("flexaxis::MoveDone/2")]
pub struct MoveDone {
    /// Strictly increasing from 1.
    pub seq: u64,
    /// CLOCK_MONOTONIC ns when the move's record closed.
    pub t_ns: u64,
    /// Position in the axis's moves file.
    pub index: u64,
    /// Work cycle within its run, from 0.
    pub cycle: u64,
    /// This axis's start and target, m.
    pub start: f64,
    pub target: f64,
    /// Motor settled within 0.2 mm, s after the reference's end (NaN: never).
    pub m_settle_0_2_s: f64,
    /// Load settled within 0.5 mm, s after the reference's end (NaN: never).
    pub l_settle_0_5_s: f64,
    /// Residual vibration amplitude of the load, m (NaN: not measured).
    pub res_amp_m: f64,
    /// Largest motor tracking error, m.
    pub e1_max_m: f64,
    /// Largest commanded force, N.
    pub u_max_n: f64,
    /// The drift watch's estimates of the modal masses from this move's record, kg, and the
    /// half-widths of their 95 % intervals (NaN: not estimated; the moves file says why).
    pub m1_est_kg: f64,
    pub m2_est_kg: f64,
    pub m1_ci95_kg: f64,
    pub m2_ci95_kg: f64,
    pub plan_id: u32,
    /// Telemetry records of the move.
    pub samples: u32,
    /// Index of the machine axis.
    pub axis: u8,
    /// 0 out, 1 back, 2 approach.
    pub direction: u8,
    /// 1 when the controller reported the end of the plan.
    pub completed: u8,
    /// [`DRIFT_M1`] | [`DRIFT_M2`]: which estimate departs from the controller's value by
    /// more than `controller.drift_warn` (0: none, or not estimated).
    pub model_drift: u8,
    /// Zero.
    pub _reserved: [u8; 4],
}

/// [`MoveDone::model_drift`] bit: the m1 estimate drifted.
pub const DRIFT_M1: u8 = 1;
/// [`MoveDone::model_drift`] bit: the m2 estimate drifted.
pub const DRIFT_M2: u8 = 2;

impl MoveDone {
    /// The direction's name as the moves file writes it.
    pub fn direction_name(&self) -> &'static str {
        match self.direction {
            0 => "out",
            1 => "back",
            _ => "approach",
        }
    }
}

/// NaN (not reached) or a finite value >= 0.
fn check_metric(field: &'static str, v: f64) -> Result<(), Reject> {
    if v.is_nan() {
        return Ok(());
    }
    check_finite(field, v)?;
    if v < 0.0 {
        return Err(Reject::OutOfRange {
            field,
            value: v,
            limit: 0.0,
        });
    }
    Ok(())
}

unsafe impl Message for MoveDone {
    const NAME: &'static str = "move_done";

    fn seq(&self) -> u64 {
        self.seq
    }

    fn t_ns(&self) -> u64 {
        self.t_ns
    }

    fn validate(&self, last_seq: u64, _limits: &Limits) -> Result<(), Reject> {
        check_seq(self.seq, last_seq)?;
        check_finite("start", self.start)?;
        check_finite("target", self.target)?;
        check_metric("m_settle_0_2_s", self.m_settle_0_2_s)?;
        check_metric("l_settle_0_5_s", self.l_settle_0_5_s)?;
        check_metric("res_amp_m", self.res_amp_m)?;
        check_metric("e1_max_m", self.e1_max_m)?;
        check_metric("u_max_n", self.u_max_n)?;
        check_metric("m1_est_kg", self.m1_est_kg)?;
        check_metric("m2_est_kg", self.m2_est_kg)?;
        check_metric("m1_ci95_kg", self.m1_ci95_kg)?;
        check_metric("m2_ci95_kg", self.m2_ci95_kg)?;
        if self.model_drift & !(DRIFT_M1 | DRIFT_M2) != 0 {
            return Err(Reject::BadEnum {
                field: "model_drift",
                value: self.model_drift as u32,
            });
        }
        if self.direction > 2 {
            return Err(Reject::BadEnum {
                field: "direction",
                value: self.direction as u32,
            });
        }
        check_flag("completed", self.completed)?;
        check_reserved("_reserved", &self._reserved)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ok() -> MoveDone {
        MoveDone {
            seq: 1,
            t_ns: 5,
            start: 0.0,
            target: 0.9,
            m_settle_0_2_s: 0.3,
            l_settle_0_5_s: f64::NAN,
            res_amp_m: 0.002,
            e1_max_m: 0.006,
            u_max_n: 1900.0,
            completed: 1,
            ..MoveDone::default()
        }
    }

    #[test]
    fn a_move_validates_and_bad_fields_are_named() {
        let limits = Limits::default();
        assert_eq!(ok().validate(0, &limits), Ok(()));
        let bad = [
            (
                MoveDone {
                    start: f64::NAN,
                    ..ok()
                },
                "start",
            ),
            (
                MoveDone {
                    u_max_n: -1.0,
                    ..ok()
                },
                "u_max_n",
            ),
            (
                MoveDone {
                    res_amp_m: f64::INFINITY,
                    ..ok()
                },
                "res_amp_m",
            ),
            (
                MoveDone {
                    direction: 3,
                    ..ok()
                },
                "direction",
            ),
            (
                MoveDone {
                    completed: 2,
                    ..ok()
                },
                "completed",
            ),
            (
                MoveDone {
                    _reserved: [1, 0, 0, 0],
                    ..ok()
                },
                "_reserved",
            ),
        ];
        for (m, field) in bad {
            let e = m.validate(0, &limits).unwrap_err();
            assert!(e.to_string().contains(field), "{field}: {e}");
        }
        assert!(ok().validate(1, &limits).is_err(), "a repeated seq");
    }
}
