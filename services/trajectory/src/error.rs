//! The one error type of the planner: which field, which value, which limit.
//!
//! Owns only the error vocabulary; it must not decide anything itself.

use ipc_types::{ConfigError, MoveMode};

/// Why a profile or a plan was refused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PlanError {
    /// A kinematic limit (or the sample period) is out of range.
    #[error("invalid {field} = {value}: must be {limit}")]
    InvalidLimit {
        field: &'static str,
        value: f64,
        limit: &'static str,
    },
    /// A start or target position is NaN or infinite.
    #[error("invalid {field} = {value}: must be finite")]
    NonFinite { field: &'static str, value: f64 },
    /// The move failed `ipc_types::config::validate_move`.
    #[error("invalid move: {0}")]
    InvalidMove(ConfigError),
    /// A plant parameter the plan needs is out of range.
    #[error("invalid plant {field} = {value}: must be {limit}")]
    InvalidPlant {
        field: &'static str,
        value: f64,
        limit: &'static str,
    },
    /// The feed-forward force of the plan exceeds the drive.
    #[error(
        "the {m}-reference plan needs a peak force of {peak:.0} N at t = {at_t:.4} s, beyond the \
         drive limit of {limit:.0} N: plan the smooth (jerk-continuous) profile or lower the jerk \
         limit",
        m = .mode.name()
    )]
    ForceLimit {
        /// Largest |m1 x1''_ref + m2 x2''|, N.
        peak: f64,
        /// The plant's force limit, N.
        limit: f64,
        /// Time of the peak from the move start, s.
        at_t: f64,
        mode: MoveMode,
    },
    /// The machine of a path plan is malformed (axis count, path vectors, names, indices).
    #[error("invalid machine: {0}")]
    InvalidMachine(String),
    /// A path position lies outside its axis's stroke.
    #[error("invalid {field} = {value}: must be inside the stroke [{min}, {max}] m")]
    OutOfStroke {
        field: &'static str,
        value: f64,
        min: f64,
        max: f64,
    },
    /// One axis of a path plan was refused: `error` says why.
    #[error("axis {axis}: {error}")]
    Axis {
        /// The axis's name.
        axis: String,
        error: Box<PlanError>,
    },
}

impl PlanError {
    /// This error, attributed to the axis named `axis`.
    pub fn on_axis(self, axis: &str) -> PlanError {
        PlanError::Axis {
            axis: axis.to_string(),
            error: Box::new(self),
        }
    }
}

/// `Ok` if `value` is finite and > 0, else `InvalidLimit` naming `field`.
pub(crate) fn positive(field: &'static str, value: f64) -> Result<(), PlanError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(PlanError::InvalidLimit {
            field,
            value,
            limit: "finite and > 0",
        })
    }
}

/// `Ok` if `value` is finite, else `NonFinite` naming `field`.
pub(crate) fn finite(field: &'static str, value: f64) -> Result<(), PlanError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(PlanError::NonFinite { field, value })
    }
}
