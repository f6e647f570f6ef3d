//! Fault injection: `flexaxis run --faults FILE` and the `flexaxis faults` campaign.
//!
//! [`catalogue`] holds one built-in scenario per fault kind with its expected reaction,
//! [`inject`] the launcher's injector (configuration and process-level faults; the sensor,
//! frame and timing faults are injected inside the I/O and controller processes from
//! `RUN_DIR/faults.toml`), [`verdict`] judges a run folder, [`campaign`] runs scenarios one
//! run each and writes the table, [`host`] picks the timing limits the campaign can hold on
//! this host. The scenario format is `ipc_types::faults`, what each kind is (name, magnitude,
//! who injects it, how the verdict classes it) its table `ipc_types::faults::KINDS`.

pub mod campaign;
pub mod catalogue;
pub mod host;
pub mod inject;
pub mod verdict;
