//! The control side of flexaxis: the two control laws of NOTES.md with bumpless transfer between
//! them ([`laws`]), motor velocity estimation ([`velocity`]), the sampled closed-loop stability
//! analysis ([`margin`]), the jitter budget derived from it ([`budget`]), the axis state
//! machine of one controller cycle ([`axis`]), the one loop of every axis of a machine
//! ([`machine`]), the stop of several axes along their path ([`path_stop`]) and the
//! identification of a flexible axis's load mode (stiffness and damping) from a closed-loop
//! multisine experiment ([`modal_fit`]).
//!
//! All of that is pure logic with no IPC, file or clock: the offline simulator and the tests call
//! the same code. Only [`process`] (the 1 kHz `flexaxis-controller` process) touches iceoryx2,
//! the clock and the scheduler; it must not contain control logic of its own.

pub mod axis;
pub mod budget;
pub mod jitter;
pub mod laws;
pub mod linalg;
pub mod machine;
pub mod margin;
pub mod modal_fit;
pub mod path_stop;
pub mod process;
pub mod velocity;

pub use laws::{
    AccelerationFeedback, BumplessSwitch, IndustrialLoop, Law, Measurement, Reference,
    DEFAULT_BUMPLESS_TIME_CONSTANT_S,
};
pub use margin::{
    closed_loop_matrix, latency_limit, scenarios, spectral_radius, LawMargin, MarginQuery, Scenario,
};
pub use velocity::VelocityEstimator;
