//! The leaf of the flexaxis workspace: plain data every other crate shares.
//!
//! Owns the physical parameter types (SI units throughout), the machine of several axes
//! ([`machine`]), the TOML configuration with its validation (one axis: [`config`]; a machine:
//! [`machine_config`]; the I/O backend and each axis's EtherCAT drive and sensor channels:
//! [`ethercat`]), the run description the launcher resolves once for its children
//! ([`run`], with the jitter budget's limits of [`budget`]), and the shared-memory message
//! types of the runtime. It must not contain
//! behaviour beyond construction, validation and unit conversion: the plant, the laws and the
//! planner live in the service crates that run them.

pub mod budget;
pub mod config;
pub mod ethercat;
pub mod faults;
pub mod identify;
pub mod json_forms;
pub mod machine;
pub mod machine_config;
pub mod messages;
pub mod params;
pub mod run;
pub mod services;
pub mod summary;

pub use config::{Config, ConfigError};
pub use params::*;
