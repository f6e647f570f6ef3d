//! The run description: everything the processes of one run need, resolved once by the
//! launcher (launch file, command-line overrides, each axis's limits and jitter budget) and
//! written to `RUN_DIR/`[`RUN_FILE`]; every child loads it instead of re-reading the launch file
//! and re-deriving what the launcher already decided.
//!
//! Owns the type, its consistency check and its file form (TOML, which keeps the infinite "no
//! limit" values that JSON cannot). It must not derive anything itself: the budgets come from the
//! controller crate's margin analysis, run by the launcher.

use crate::budget::BudgetLimits;
use crate::config::{Config, RuntimeSection};
use crate::ethercat::{IoBackend, IoParams};
use crate::machine::{MachineParams, MAX_AXES};
use crate::machine_config::MachineConfig;
use crate::messages::Limits;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The run description's file in the run folder.
pub const RUN_FILE: &str = "run.toml";

/// One run, resolved.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunDescription {
    /// Timing profile, watchdog, stop decelerations, the processes' CPUs and priorities, the
    /// work cycles.
    pub runtime: RuntimeSection,
    /// The axes (plants, sensors, laws, limits, move modes) and the path.
    pub machine: MachineParams,
    /// What the launcher resolved for each axis, in the order of `machine.axes`.
    pub axes: Vec<AxisRun>,
    /// The I/O backend (`[io]`) and each axis's EtherCAT drive and sensor channels, in the
    /// order of `machine.axes`.
    pub io: IoParams,
    /// The single-axis configuration of the run, when its launch file had that form.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub single: Option<Config>,
}

/// What the launcher resolved for one axis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AxisRun {
    /// The plausibility bounds its messages are validated against.
    pub limits: Limits,
    /// Its jitter budget (a rigid axis's acceleration-feedback budget is zero: it has no
    /// accelerometer loop to run).
    pub budget: BudgetLimits,
}

/// Why a run description was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RunDescriptionError {
    #[error("{path}: {message}")]
    Io { path: String, message: String },
    #[error("{path}: {message}")]
    Parse { path: String, message: String },
    #[error("run description: `{field}` = {value}: must be {limit}")]
    Invalid {
        field: &'static str,
        value: String,
        limit: String,
    },
}

impl RunDescription {
    /// The description of a resolved configuration with one budget per axis.
    pub fn new(cfg: &MachineConfig, budgets: &[BudgetLimits]) -> Result<Self, RunDescriptionError> {
        let d = Self {
            runtime: cfg.runtime,
            axes: cfg
                .machine
                .axes
                .iter()
                .zip(budgets)
                .map(|(a, &budget)| AxisRun {
                    limits: Limits::from_axis(&a.plant),
                    budget,
                })
                .collect(),
            machine: cfg.machine.clone(),
            io: cfg.io.clone(),
            single: cfg.single,
        };
        if budgets.len() != cfg.machine.axes.len() {
            return Err(RunDescriptionError::Invalid {
                field: "axes",
                value: format!("{} budgets", budgets.len()),
                limit: format!("one per axis ({})", cfg.machine.axes.len()),
            });
        }
        d.check()?;
        Ok(d)
    }

    /// Axes in the run.
    pub fn axis_count(&self) -> usize {
        self.machine.axes.len()
    }

    /// The controller's sample rate, Hz (one loop: every axis has the same).
    pub fn rate_hz(&self) -> f64 {
        self.machine.axes[0].controller.rate_hz
    }

    /// Every axis's limits, in axis order.
    pub fn limits(&self) -> Vec<Limits> {
        self.axes.iter().map(|a| a.limits).collect()
    }

    /// The axis names, in axis order.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.machine.axes.iter().map(|a| a.name.as_str())
    }

    /// The seed of the run's random sources (the first axis's sensor seed).
    pub fn seed(&self) -> u64 {
        self.machine.axes[0].sensors.seed
    }

    /// The consistency a child relies on: 1 ..= [`MAX_AXES`] axes, one entry per axis in
    /// `axes`, in the path and in `io.axes`, one sample rate; with the ethercat backend an
    /// interface and every axis's drive SubDevice.
    pub fn check(&self) -> Result<(), RunDescriptionError> {
        let n = self.machine.axes.len();
        let invalid = |field, value: String, limit: String| RunDescriptionError::Invalid {
            field,
            value,
            limit,
        };
        if n == 0 || n > MAX_AXES {
            return Err(invalid(
                "machine.axes",
                n.to_string(),
                format!("1 ..= {MAX_AXES}"),
            ));
        }
        if self.axes.len() != n {
            return Err(invalid(
                "axes",
                self.axes.len().to_string(),
                format!("one per axis ({n})"),
            ));
        }
        if self.machine.path.start.len() != n || self.machine.path.target.len() != n {
            return Err(invalid(
                "machine.path",
                format!(
                    "{} start, {} target positions",
                    self.machine.path.start.len(),
                    self.machine.path.target.len()
                ),
                format!("one per axis ({n})"),
            ));
        }
        if self.io.axes.len() != n {
            return Err(invalid(
                "io.axes",
                self.io.axes.len().to_string(),
                format!("one per axis ({n})"),
            ));
        }
        if self.io.backend == IoBackend::Ethercat {
            if self.io.interface().is_none() {
                return Err(invalid(
                    "io.ethercat.interface",
                    "missing".into(),
                    "given with the ethercat backend".into(),
                ));
            }
            if let Some(i) = self
                .io
                .axes
                .iter()
                .position(|a| a.drive.address().is_none())
            {
                return Err(invalid(
                    "io.axes.drive",
                    format!("no SubDevice ({})", self.machine.axes[i].name),
                    "a subdevice or position for every axis with the ethercat backend".into(),
                ));
            }
        }
        let rate = self.rate_hz();
        if let Some(a) = self
            .machine
            .axes
            .iter()
            .find(|a| a.controller.rate_hz != rate)
        {
            return Err(invalid(
                "machine.axes.controller.rate_hz",
                format!("{} ({})", a.controller.rate_hz, a.name),
                format!("the first axis's {rate} Hz"),
            ));
        }
        Ok(())
    }

    /// The file form.
    pub fn to_toml_string(&self) -> String {
        toml::to_string(self).expect("a run description always serializes")
    }

    /// Parses and checks the file form.
    pub fn from_toml_str(text: &str, path: &str) -> Result<Self, RunDescriptionError> {
        let d: Self = toml::from_str(text).map_err(|e| RunDescriptionError::Parse {
            path: path.to_string(),
            message: e.to_string(),
        })?;
        d.check()?;
        Ok(d)
    }

    /// Reads and checks `path`.
    pub fn load(path: &Path) -> Result<Self, RunDescriptionError> {
        let text = std::fs::read_to_string(path).map_err(|e| RunDescriptionError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// Writes `path`.
    pub fn save(&self, path: &Path) -> Result<(), RunDescriptionError> {
        std::fs::write(path, self.to_toml_string()).map_err(|e| RunDescriptionError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        })
    }
}
