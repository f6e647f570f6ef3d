//! The supervisory side of flexaxis as pure logic: the jerk-limited planner ([`scurve`],
//! [`smooth`]), the load-to-motor inversion of load-reference mode ([`inversion`]), the load's
//! response in motor-reference mode ([`load`]), the sampled reference with its drive-limit check
//! ([`plan`]) and the metrics of a move ([`metrics`]).
//!
//! Everything here is plain computation on `ipc_types` parameters: this crate must not know
//! about IPC, processes or files; the trajectory process and the offline simulator wrap it.

pub mod error;
pub mod inversion;
pub mod load;
pub mod metrics;
pub mod plan;
pub mod process;
pub mod scurve;
pub mod smooth;
pub mod work_cycle;

pub use error::PlanError;
pub use plan::{Plan, RefSample};
pub use scurve::{Kinematics, Limits, Scurve};
pub use smooth::{Profile, Smooth};
