//! The launch file of a machine of several axes: `[[axis]]` tables and a `[move]` path, parsed
//! and validated into [`MachineParams`]; a file in the single-axis form ([`Config`]) is read as
//! a machine of one flexible axis named `x`.
//!
//! ```toml
//! [[axis]]
//! name = "x"
//! model = "flexible"          # or "rigid"
//! [axis.plant]                # flexible: the keys of [plant], plus stiffness_from (an axis
//! stiffness_from = "y"        #   name), stiffness_origin (y20, m), stiffness_offset (b, N/m)
//! [axis.controller]           # rigid: mass, viscous, force_limit, stroke_min, stroke_max
//! [axis.sensors]
//! [axis.limits]               # v_max, a_max, j_max of this axis alone (default: none)
//! [axis.drive]                # the axis's CiA 402 drive and [axis.sensors.ethercat] its
//!                             #   analog channels, with [io] backend = "ethercat": see
//!                             #   crate::ethercat
//!
//! [move]                      # the path's time law: profile, v_max, a_max, j_max, smooth_ms
//! mode = "load"               # every flexible axis, or a table by axis name
//! [move.start]
//! x = 0.0
//! [move.target]
//! x = 0.9
//! ```
//! Owns parsing and validation; an error names the axis, the key, the value and the limit. It
//! must not plan or simulate.

use crate::config::{
    check_stroke, finite, non_negative, out_of_range, positive, BudgetSection, ControllerSection,
    PlantSection, RuntimeSection, SensorsSection,
};
use crate::ethercat::{check_distinct_devices, AxisIo, DriveSection, IoParams, IoSection};
use crate::machine::{
    AxisLimits, AxisParams, AxisPlant, MachineParams, PathParams, RigidParams, StiffnessLaw,
    MAX_AXES,
};
use crate::params::{LawKind, MoveMode, ProfileKind};
use crate::{Config, ConfigError};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// Which model an `[[axis]]` is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum AxisModel {
    /// Two masses and a spring (Eq. 1-3): motor encoder, load accelerometer.
    #[default]
    Flexible,
    /// One rigid mass.
    Rigid,
}

/// `[axis.plant]` of a rigid axis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RigidPlantSection {
    /// Moving mass, kg. Default 120 (the paper gives none).
    pub mass: f64,
    /// Viscous friction, N s/m. Default 50.
    pub viscous: f64,
    /// Drive force limit, N. Default 5000.
    pub force_limit: f64,
    /// Stroke lower end, m. Default 0.
    pub stroke_min: f64,
    /// Stroke upper end, m. Default 0.5.
    pub stroke_max: f64,
}

impl Default for RigidPlantSection {
    fn default() -> Self {
        Self {
            mass: 120.0,
            viscous: 50.0,
            force_limit: 5000.0,
            stroke_min: 0.0,
            stroke_max: 0.5,
        }
    }
}

impl RigidPlantSection {
    pub fn params(&self) -> RigidParams {
        RigidParams {
            mass: self.mass,
            viscous: self.viscous,
            force_limit: self.force_limit,
            stroke_min: self.stroke_min,
            stroke_max: self.stroke_max,
        }
    }

    fn validate(&self) -> Result<(), ConfigError> {
        positive("plant.mass", self.mass)?;
        non_negative("plant.viscous", self.viscous)?;
        positive("plant.force_limit", self.force_limit)?;
        check_stroke(self.stroke_min, self.stroke_max)
    }
}

/// The keys of a flexible axis's plant table beyond `[plant]`'s: Eq. 3's coupling.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct CouplingKeys {
    /// Name of the axis whose load position y2 sets this axis's stiffness; absent: k(x2) with
    /// `alpha` (Eq. 7).
    pub stiffness_from: Option<String>,
    /// y20 of k = k0 + s (y2 - y20) + b, m. Default 0.
    pub stiffness_origin: f64,
    /// b of k = k0 + s (y2 - y20) + b, N/m. Default 0.
    pub stiffness_offset: f64,
}

const COUPLING_KEYS: [&str; 3] = ["stiffness_from", "stiffness_origin", "stiffness_offset"];

/// `[axis.limits]`: the axis's own kinematic limits; a missing key is no limit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct LimitsSection {
    pub v_max: Option<f64>,
    pub a_max: Option<f64>,
    pub j_max: Option<f64>,
}

impl LimitsSection {
    fn params(&self) -> AxisLimits {
        AxisLimits {
            v_max: self.v_max.unwrap_or(f64::INFINITY),
            a_max: self.a_max.unwrap_or(f64::INFINITY),
            j_max: self.j_max.unwrap_or(f64::INFINITY),
        }
    }

    fn validate(&self) -> Result<(), ConfigError> {
        for (key, v) in [
            ("limits.v_max", self.v_max),
            ("limits.a_max", self.a_max),
            ("limits.j_max", self.j_max),
        ] {
            if let Some(v) = v {
                positive(key, v)?;
            }
        }
        Ok(())
    }
}

/// One `[[axis]]` table as written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AxisSection {
    pub name: String,
    #[serde(default)]
    pub model: AxisModel,
    /// Parsed by `model` (the keys differ).
    #[serde(default)]
    pub plant: toml::Table,
    #[serde(default)]
    pub sensors: SensorsSection,
    /// Absent: the flexible default (accfb), or for a rigid axis the PI of [`rigid_controller`].
    #[serde(default)]
    pub controller: Option<toml::Table>,
    #[serde(default)]
    pub limits: LimitsSection,
    /// `[axis.drive]`: its CiA 402 drive with the ethercat backend.
    #[serde(default)]
    pub drive: DriveSection,
}

/// The default controller of a rigid axis: the paper's "classical PI loop" as the industrial
/// law (rigid feed-forward m x''_ref, PD and integral) on the default 120 kg mass, closed at
/// about 10 Hz: kp = m w^2, kd = 1.4 m w with w = 2 pi 10, ki = 2e6 N/(m s) (Routh:
/// kd kp > m ki with a factor 20 to spare). The paper gives no gains for Y or Z.
pub fn rigid_controller(mass: f64) -> ControllerSection {
    let w = 2.0 * std::f64::consts::PI * 10.0;
    ControllerSection {
        law: LawKind::Industrial,
        m1: mass,
        m2: 0.0,
        kp: mass * w * w,
        kd: 1.4 * mass * w,
        ki: 2e6 * mass / 120.0,
        ..ControllerSection::default()
    }
}

/// `mode` of `[move]`: one for every flexible axis, or one per axis name.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum ModeSpec {
    All(MoveMode),
    PerAxis(BTreeMap<String, MoveMode>),
}

impl Default for ModeSpec {
    fn default() -> Self {
        ModeSpec::All(MoveMode::Motor)
    }
}

/// `[move]` of a machine file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PathSection {
    pub mode: ModeSpec,
    pub profile: ProfileKind,
    /// Start per axis name, m; every axis must have one.
    pub start: BTreeMap<String, f64>,
    /// Target per axis name, m; a missing axis stays at its start.
    pub target: BTreeMap<String, f64>,
    /// Path speed limit, m/s. Default 2.
    pub v_max: f64,
    /// Path acceleration limit, m/s^2. Default 4.
    pub a_max: f64,
    /// Path jerk limit, m/s^3. Default 500.
    pub j_max: f64,
    /// Moving-average length of the smooth profile, ms. Default 20.
    pub smooth_ms: f64,
}

impl Default for PathSection {
    fn default() -> Self {
        let m = crate::params::MoveParams::default();
        Self {
            mode: ModeSpec::default(),
            profile: m.profile,
            start: BTreeMap::new(),
            target: BTreeMap::new(),
            v_max: m.v_max,
            a_max: m.a_max,
            j_max: m.j_max,
            smooth_ms: m.smooth_ms,
        }
    }
}

/// A machine file as written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MachineFile {
    pub axis: Vec<AxisSection>,
    #[serde(default, rename = "move")]
    pub motion: PathSection,
    #[serde(default)]
    pub runtime: RuntimeSection,
    #[serde(default)]
    pub budget: BudgetSection,
    /// `[io]`: the I/O backend (default sim).
    #[serde(default)]
    pub io: IoSection,
}

/// A launch file resolved: the machine, and the run's sections.
#[derive(Debug, Clone, PartialEq)]
pub struct MachineConfig {
    pub machine: MachineParams,
    pub runtime: RuntimeSection,
    pub budget: BudgetSection,
    /// The I/O backend and each axis's EtherCAT devices (in the order of `machine.axes`).
    pub io: IoParams,
    /// The file in the single-axis form, if it was one (every single-axis command runs it as
    /// before).
    pub single: Option<Config>,
}

fn in_axis(name: &str, e: ConfigError) -> ConfigError {
    ConfigError::Axis {
        axis: name.to_string(),
        inner: Box::new(e),
    }
}

fn named(key: String, value: impl ToString, limit: impl ToString) -> ConfigError {
    ConfigError::Named {
        key,
        value: value.to_string(),
        limit: limit.to_string(),
    }
}

fn parse_error(e: impl ToString) -> ConfigError {
    ConfigError::Parse {
        message: e.to_string(),
    }
}

/// A launch file as written, in either form (parsed, not validated: command-line overrides
/// apply to it before [`LaunchFile::resolve`]).
// One value per process start, read once: the inline names that keep `Config` Copy make the
// single form larger than a machine file's Vec, which does not matter here.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum LaunchFile {
    Single(Config),
    Machine(MachineFile),
}

impl From<Config> for LaunchFile {
    fn from(cfg: Config) -> Self {
        LaunchFile::Single(cfg)
    }
}

impl LaunchFile {
    /// A file with `[[axis]]` tables is a machine file; any other, the single-axis form.
    ///
    /// A `[zenoh]` table is the Zenoh bridge's (`flexaxis-bridge` reads and checks it): it is
    /// set aside here.
    pub fn from_toml_str(text: &str) -> Result<Self, ConfigError> {
        let mut table: toml::Table = toml::from_str(text).map_err(parse_error)?;
        let without_bridge;
        let text = if table.remove("zenoh").is_some() {
            without_bridge = toml::to_string(&table).map_err(parse_error)?;
            without_bridge.as_str()
        } else {
            text
        };
        if table.contains_key("axis") {
            Ok(LaunchFile::Machine(
                toml::from_str(text).map_err(parse_error)?,
            ))
        } else {
            Ok(LaunchFile::Single(Config::from_toml_str(text)?))
        }
    }

    /// Validates and resolves.
    pub fn resolve(&self) -> Result<MachineConfig, ConfigError> {
        match self {
            LaunchFile::Single(cfg) => {
                cfg.validate()?;
                Ok(MachineConfig::from_single(cfg))
            }
            LaunchFile::Machine(file) => file.resolve(),
        }
    }

    /// `[io]`, for a command-line override (`--backend`) before [`LaunchFile::resolve`].
    pub fn io_mut(&mut self) -> &mut IoSection {
        match self {
            LaunchFile::Single(cfg) => &mut cfg.io,
            LaunchFile::Machine(file) => &mut file.io,
        }
    }
}

impl MachineConfig {
    /// Parses and validates either form.
    pub fn from_toml_str(text: &str) -> Result<Self, ConfigError> {
        LaunchFile::from_toml_str(text)?.resolve()
    }

    /// Reads, parses and validates a file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        Self::from_toml_str(&text)
    }

    /// A single-axis configuration as a machine of one flexible axis `x` (stiffness k(x2) with
    /// alpha, no limits of its own: the move's are the path's).
    pub fn from_single(cfg: &Config) -> Self {
        let m = cfg.motion.params();
        let axis = AxisParams {
            name: "x".to_string(),
            plant: AxisPlant::Flexible {
                plant: cfg.plant.params(),
                stiffness: StiffnessLaw::OwnLoad,
            },
            sensors: cfg.sensors.params(),
            controller: cfg.controller.params(),
            limits: AxisLimits::NONE,
            mode: m.mode,
        };
        Self {
            machine: MachineParams {
                axes: vec![axis],
                path: PathParams {
                    profile: m.profile,
                    start: vec![m.start],
                    target: vec![m.target],
                    v_max: m.v_max,
                    a_max: m.a_max,
                    j_max: m.j_max,
                    smooth_ms: m.smooth_ms,
                },
            },
            runtime: cfg.runtime,
            budget: cfg.budget,
            io: IoParams::new(cfg.io, vec![cfg.axis_io()]),
            single: Some(*cfg),
        }
    }

    /// The controller's sample rate, Hz (one loop: every axis has the same).
    pub fn rate_hz(&self) -> f64 {
        self.machine.axes[0].controller.rate_hz
    }
}

impl MachineFile {
    /// Validates every value and resolves names to indices.
    pub fn resolve(&self) -> Result<MachineConfig, ConfigError> {
        let n = self.axis.len();
        if n == 0 || n > MAX_AXES {
            return Err(named(
                "axis".into(),
                format!("{n} tables"),
                format!("1 to {MAX_AXES} [[axis]] tables"),
            ));
        }
        let names: Vec<&str> = self.axis.iter().map(|a| a.name.as_str()).collect();
        for (i, name) in names.iter().enumerate() {
            let valid = !name.is_empty()
                && name
                    .chars()
                    .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_');
            if !valid {
                return Err(named(
                    format!("axis[{i}].name"),
                    format!("{name:?}"),
                    "a non-empty name of a-z, 0-9 and _ (it prefixes trace columns)",
                ));
            }
            if names[..i].contains(name) {
                return Err(named(
                    format!("axis[{i}].name"),
                    format!("{name:?}"),
                    "unique among the axes",
                ));
            }
        }
        let mut axes = Vec::with_capacity(n);
        for a in &self.axis {
            axes.push(
                a.resolve(&names, &self.motion)
                    .map_err(|e| in_axis(&a.name, e))?,
            );
        }
        let rate = axes[0].controller.rate_hz;
        for a in &axes[1..] {
            if a.controller.rate_hz != rate {
                return Err(in_axis(
                    &a.name,
                    out_of_range(
                        "controller.rate_hz",
                        a.controller.rate_hz,
                        format!("the first axis's {rate} Hz: one loop computes every axis"),
                    ),
                ));
            }
        }
        let path = self.motion.resolve(&axes)?;
        let machine = MachineParams { axes, path };
        check_coupled_stiffness(&machine)?;
        self.runtime.validate(rate)?;
        if self.runtime.quick_stop_decel < self.motion.a_max {
            return Err(out_of_range(
                "runtime.quick_stop_decel",
                self.runtime.quick_stop_decel,
                format!(">= move.a_max = {} m/s^2", self.motion.a_max),
            ));
        }
        self.budget.validate()?;
        self.io.validate()?;
        let mut axis_io = Vec::with_capacity(n);
        for (a, resolved) in self.axis.iter().zip(&machine.axes) {
            let io = AxisIo {
                drive: a.drive,
                sensors: a.sensors.ethercat,
            };
            io.validate(
                &self.io,
                resolved.plant.force_limit(),
                resolved.plant.is_flexible(),
            )
            .map_err(|e| in_axis(&a.name, e))?;
            axis_io.push(io);
        }
        check_distinct_devices(&names, &axis_io)
            .map_err(|(i, key, value, limit)| in_axis(names[i], out_of_range(key, value, limit)))?;
        Ok(MachineConfig {
            machine,
            runtime: self.runtime,
            budget: self.budget,
            io: IoParams::new(self.io, axis_io),
            single: None,
        })
    }
}

impl AxisSection {
    fn resolve(&self, names: &[&str], motion: &PathSection) -> Result<AxisParams, ConfigError> {
        let controller_table = |default: ControllerSection| -> Result<_, ConfigError> {
            let Some(t) = &self.controller else {
                return Ok(default);
            };
            // The keys given override the model's defaults.
            let mut base = toml::Table::try_from(default).map_err(parse_error)?;
            for (k, v) in t {
                base.insert(k.clone(), v.clone());
            }
            base.try_into::<ControllerSection>()
                .map_err(|e| parse_error(format!("[axis.controller] of `{}`: {e}", self.name)))
        };
        let (plant, controller) = match self.model {
            AxisModel::Flexible => {
                let mut rest = self.plant.clone();
                let mut coupling = toml::Table::new();
                for k in COUPLING_KEYS {
                    if let Some(v) = rest.remove(k) {
                        coupling.insert(k.to_string(), v);
                    }
                }
                let section: PlantSection = rest
                    .try_into()
                    .map_err(|e| parse_error(format!("[axis.plant] of `{}`: {e}", self.name)))?;
                let coupling: CouplingKeys = coupling
                    .try_into()
                    .map_err(|e| parse_error(format!("[axis.plant] of `{}`: {e}", self.name)))?;
                let stiffness = match &coupling.stiffness_from {
                    None => {
                        section.validate()?;
                        StiffnessLaw::OwnLoad
                    }
                    Some(from) => {
                        let source = names.iter().position(|n| n == from).ok_or_else(|| {
                            out_of_range(
                                "plant.stiffness_from",
                                format!("{from:?}"),
                                format!("the name of another axis ({})", names.join(", ")),
                            )
                        })?;
                        if names[source] == self.name {
                            return Err(out_of_range(
                                "plant.stiffness_from",
                                format!("{from:?}"),
                                "another axis than this one (without it, k follows x2 by alpha)",
                            ));
                        }
                        finite("plant.stiffness_origin", coupling.stiffness_origin)?;
                        finite("plant.stiffness_offset", coupling.stiffness_offset)?;
                        // k over the stroke is checked against the source axis's stroke once
                        // all axes are known; the rest as for a single axis, k by alpha aside.
                        PlantSection {
                            alpha: 0.0,
                            ..section
                        }
                        .validate()?;
                        StiffnessLaw::Coupled {
                            source,
                            origin: coupling.stiffness_origin,
                            offset: coupling.stiffness_offset,
                        }
                    }
                };
                let controller = controller_table(ControllerSection::default())?;
                (
                    AxisPlant::Flexible {
                        plant: section.params(),
                        stiffness,
                    },
                    controller,
                )
            }
            AxisModel::Rigid => {
                let section: RigidPlantSection =
                    self.plant.clone().try_into().map_err(|e| {
                        parse_error(format!("[axis.plant] of `{}`: {e}", self.name))
                    })?;
                section.validate()?;
                let controller = controller_table(rigid_controller(section.mass))?;
                if controller.law == LawKind::Accfb {
                    return Err(out_of_range(
                        "controller.law",
                        "accfb",
                        "industrial on a rigid axis (acceleration feedback needs a load \
                         accelerometer on a flexible axis)",
                    ));
                }
                (AxisPlant::Rigid(section.params()), controller)
            }
        };
        controller.validate()?;
        self.sensors.validate(controller.rate_hz)?;
        self.limits.validate()?;
        // One mode for all applies to the flexible axes; a rigid axis has no load of its own.
        let mode = match &motion.mode {
            ModeSpec::All(m) if plant.is_flexible() => *m,
            ModeSpec::All(_) => MoveMode::Motor,
            ModeSpec::PerAxis(map) => map.get(&self.name).copied().unwrap_or_default(),
        };
        if mode == MoveMode::Load && !plant.is_flexible() {
            return Err(named(
                format!("move.mode.{}", self.name),
                "load",
                "motor on a rigid axis (it has no load of its own)",
            ));
        }
        let mode = if plant.is_flexible() {
            mode
        } else {
            MoveMode::Motor
        };
        Ok(AxisParams {
            name: self.name.clone(),
            plant,
            sensors: self.sensors.params(),
            controller: controller.params(),
            limits: self.limits.params(),
            mode,
        })
    }
}

impl PathSection {
    fn resolve(&self, axes: &[AxisParams]) -> Result<PathParams, ConfigError> {
        if let ModeSpec::PerAxis(map) = &self.mode {
            if let Some(k) = map.keys().find(|k| !axes.iter().any(|a| &a.name == *k)) {
                return Err(named(format!("move.mode.{k}"), "?", "the name of an axis"));
            }
        }
        for (table, map) in [("start", &self.start), ("target", &self.target)] {
            if let Some(k) = map.keys().find(|k| !axes.iter().any(|a| &a.name == *k)) {
                return Err(named(
                    format!("move.{table}.{k}"),
                    map[k],
                    "the position of a named axis",
                ));
            }
        }
        let mut start = Vec::with_capacity(axes.len());
        let mut target = Vec::with_capacity(axes.len());
        for a in axes {
            let (lo, hi) = a.plant.stroke();
            let s = *self.start.get(&a.name).ok_or_else(|| {
                named(
                    format!("move.start.{}", a.name),
                    "missing",
                    "given for every axis",
                )
            })?;
            let t = self.target.get(&a.name).copied().unwrap_or(s);
            for (table, x) in [("start", s), ("target", t)] {
                if !(x.is_finite() && x >= lo && x <= hi) {
                    return Err(named(
                        format!("move.{table}.{}", a.name),
                        x,
                        format!("inside the stroke [{lo}, {hi}] m of axis `{}`", a.name),
                    ));
                }
            }
            start.push(s);
            target.push(t);
        }
        positive("move.v_max", self.v_max)?;
        positive("move.a_max", self.a_max)?;
        positive("move.j_max", self.j_max)?;
        if self.profile == ProfileKind::Smooth {
            positive("move.smooth_ms", self.smooth_ms)?;
            if self.smooth_ms > 1000.0 {
                return Err(out_of_range("move.smooth_ms", self.smooth_ms, "<= 1000"));
            }
        } else {
            non_negative("move.smooth_ms", self.smooth_ms)?;
        }
        Ok(PathParams {
            profile: self.profile,
            start,
            target,
            v_max: self.v_max,
            a_max: self.a_max,
            j_max: self.j_max,
            smooth_ms: self.smooth_ms,
        })
    }
}

/// A coupled stiffness must stay positive over the stroke of the axis it follows.
fn check_coupled_stiffness(m: &MachineParams) -> Result<(), ConfigError> {
    for a in &m.axes {
        let AxisPlant::Flexible {
            plant,
            stiffness: law @ StiffnessLaw::Coupled { source, .. },
        } = &a.plant
        else {
            continue;
        };
        let (lo, hi) = m.axes[*source].plant.stroke();
        for y in [lo, hi] {
            let mut loads = [0.0; MAX_AXES];
            loads[*source] = y;
            let k = law.stiffness(plant, 0.0, &loads);
            if !(k.is_finite() && k > 0.0) {
                return Err(in_axis(
                    &a.name,
                    out_of_range(
                        "plant.stiffness_slope",
                        plant.stiffness_slope,
                        format!(
                            "such that k = k0 + s (y2 - y20) + b > 0 over the stroke of `{}` \
                             (k({y} m) = {k:.6e} N/m)",
                            m.axes[*source].name
                        ),
                    ),
                ));
            }
        }
    }
    Ok(())
}
