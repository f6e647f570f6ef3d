//! The supervisory side of flexaxis as pure logic: the jerk-limited planner ([`scurve`],
//! [`smooth`]), the load-to-motor inversion of load-reference mode ([`inversion`]), the load's
//! response in motor-reference mode ([`load`]), the sampled reference with its drive-limit check
//! ([`plan`]), the straight-line move of several axes ([`path`]) and the metrics of a move ([`metrics`]).
//!
//! These, and the work-cycle sequencing and plan chunking of [`work_cycle`], are plain
//! computation on `ipc_types` parameters with no IPC, clock or file, as is the supervisor's
//! protocol for a machine of one or several axes ([`supervisor`]). Only [`process`] (the
//! `flexaxis-trajectory` process) talks iceoryx2 and writes the run folder; it must not plan or
//! measure anything itself.

pub mod error;
pub mod identify;
pub mod inversion;
pub mod load;
pub mod metrics;
pub mod path;
pub mod plan;
pub mod process;
pub mod scurve;
pub mod smooth;
pub mod supervisor;
pub mod work_cycle;

pub use error::PlanError;
pub use path::PathPlan;
pub use plan::{Plan, RefSample};
pub use scurve::{Kinematics, Limits, Scurve};
pub use smooth::{Profile, Smooth};
