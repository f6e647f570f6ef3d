//! The `flexaxis` program's library: the offline simulator, the paper's table, the figures, and the
//! command implementations the binary dispatches to.
//!
//! It composes the service libraries (plant and sensors from `flexaxis-io`, laws and margins from
//! `flexaxis-controller`, plans and metrics from `flexaxis-trajectory`); it adds no physics or
//! control of its own.

pub mod cli;
pub mod faults;
pub mod identify;
pub mod interrupt;
pub mod latency_plot;
pub mod machine_output;
pub mod machine_sim;
pub mod monitor;
pub mod plots;
pub mod run;
pub mod sim;
pub mod sim_output;
pub mod soak;
pub mod table;
pub mod virtual_drive;
