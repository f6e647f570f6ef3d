//! The Zenoh bridge: a run seen and supervised from another computer.
//!
//! A non-real-time process (`flexaxis proc bridge`, started by `flexaxis run --zenoh`) reads
//! the controller's telemetry and events over iceoryx2 with its own subscriber buffers and
//! publishes them under `flexaxis/<machine>/...` ([`keys`]), in the JSON forms `run.mcap` has
//! ([`ipc_types::json_forms`]); it answers `flexaxis/<machine>/status` ([`wire::Status`]) and,
//! when the launch file allows it, takes supervision commands from authenticated peers and
//! passes them to the launcher, which gives them to the trajectory supervisor as its own.
//!
//! It owns the `[zenoh]` section ([`config`]), the key names, the payloads ([`wire`]), the
//! latency window of the status ([`window`]) and the process ([`process`]). It must never slow
//! the real-time side (it only reads shared memory, and a slow network fills its own bounded
//! queue, whose overflow is dropped and counted), never talk to the controller, and never send
//! traffic to an address the launch file does not name (multicast scouting and gossip are off
//! unless turned on).

pub mod config;
pub mod keys;
pub mod process;
pub mod window;
pub mod wire;

pub use config::{ConfigError, ZenohSection};
