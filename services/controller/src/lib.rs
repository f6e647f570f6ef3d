//! The control side of flexaxis as pure logic: the two control laws of NOTES.md with bumpless
//! transfer between them ([`laws`]), motor velocity estimation ([`velocity`]) and the sampled
//! closed-loop stability analysis that gives the runtime its latency budget ([`margin`]).
//!
//! It must not know IPC, files or clocks: the 1 kHz process shell feeds it samples and
//! publishes its forces; the offline simulator and the tests call the same code.

pub mod axis;
pub mod budget;
pub mod laws;
pub mod linalg;
pub mod margin;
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
