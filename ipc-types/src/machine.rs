//! The machine of several axes, as plain data: what each axis is (a flexible two-mass axis of
//! Eq. 1-3 or a rigid one), where a flexible axis's stiffness comes from (Eq. 3: the load
//! position of another axis), and the straight path all axes move on together.
//!
//! It must not integrate, plan or control anything: the machine model lives in `flexaxis-io`,
//! the path planner in `flexaxis-trajectory`, the laws in `flexaxis-controller`.

use crate::params::{ControllerParams, MoveMode, PlantParams, ProfileKind, SensorParams};
use serde::{Deserialize, Serialize};

/// Most axes one machine description holds (the runtime's messages carry this many).
pub const MAX_AXES: usize = 16;

/// A rigid axis: one mass on viscous friction, driven by its motor (the paper's Y and Z axes,
/// which it does not model beyond "classical PI loop").
///
/// m x'' = u - viscous x'.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RigidParams {
    /// Moving mass, kg.
    pub mass: f64,
    /// Viscous friction, N s/m.
    pub viscous: f64,
    /// Largest force the drive can apply, N.
    pub force_limit: f64,
    /// Lower end of the stroke, m.
    pub stroke_min: f64,
    /// Upper end of the stroke, m.
    pub stroke_max: f64,
}

/// Where a flexible axis's modal stiffness comes from.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum StiffnessLaw {
    /// Eq. 7 along the diagonal: k = k0 + s alpha x2 of this axis's own load (`PlantParams`).
    OwnLoad,
    /// Eq. 3: k = k0 + s (y2 - origin) + offset, y2 the load position of axis `source`
    /// (an index into the machine's axes).
    Coupled {
        source: usize,
        /// y20, m.
        origin: f64,
        /// b, N/m.
        offset: f64,
    },
}

impl StiffnessLaw {
    /// Modal stiffness, N/m, with `own_x2` this axis's load position and `loads` every axis's
    /// load position (indexed as the machine's axes).
    #[inline]
    pub fn stiffness(&self, p: &PlantParams, own_x2: f64, loads: &[f64]) -> f64 {
        match *self {
            StiffnessLaw::OwnLoad => p.stiffness(own_x2),
            StiffnessLaw::Coupled {
                source,
                origin,
                offset,
            } => p.k0 + p.stiffness_slope * (loads[source] - origin) + offset,
        }
    }

    /// dk/dt, N/(m s), from the load velocities (`own_v2` and `load_speeds`, as above).
    #[inline]
    pub fn stiffness_rate(&self, p: &PlantParams, own_v2: f64, load_speeds: &[f64]) -> f64 {
        match *self {
            StiffnessLaw::OwnLoad => p.stiffness_gradient() * own_v2,
            StiffnessLaw::Coupled { source, .. } => p.stiffness_slope * load_speeds[source],
        }
    }

    /// The axis this stiffness follows, if another.
    pub fn source(&self) -> Option<usize> {
        match *self {
            StiffnessLaw::OwnLoad => None,
            StiffnessLaw::Coupled { source, .. } => Some(source),
        }
    }
}

/// What one axis is mechanically.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum AxisPlant {
    /// The two-mass-spring axis of Eq. 1-3, its stiffness by `stiffness`.
    Flexible {
        plant: PlantParams,
        stiffness: StiffnessLaw,
    },
    /// One rigid mass.
    Rigid(RigidParams),
}

impl AxisPlant {
    pub fn is_flexible(&self) -> bool {
        matches!(self, AxisPlant::Flexible { .. })
    }

    /// Total moving mass, kg (m1 + m2, or the rigid mass).
    pub fn total_mass(&self) -> f64 {
        match self {
            AxisPlant::Flexible { plant, .. } => plant.m1 + plant.m2,
            AxisPlant::Rigid(r) => r.mass,
        }
    }

    pub fn force_limit(&self) -> f64 {
        match self {
            AxisPlant::Flexible { plant, .. } => plant.force_limit,
            AxisPlant::Rigid(r) => r.force_limit,
        }
    }

    /// (stroke_min, stroke_max), m.
    pub fn stroke(&self) -> (f64, f64) {
        match self {
            AxisPlant::Flexible { plant, .. } => (plant.stroke_min, plant.stroke_max),
            AxisPlant::Rigid(r) => (r.stroke_min, r.stroke_max),
        }
    }
}

/// An axis's own kinematic limits (the path's time law never asks more of it).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AxisLimits {
    /// m/s.
    pub v_max: f64,
    /// m/s^2.
    pub a_max: f64,
    /// m/s^3.
    pub j_max: f64,
}

impl AxisLimits {
    /// No limit of its own: the path's govern.
    pub const NONE: AxisLimits = AxisLimits {
        v_max: f64::INFINITY,
        a_max: f64::INFINITY,
        j_max: f64::INFINITY,
    };
}

/// One axis of the machine, resolved.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AxisParams {
    /// Name, unique in the machine (`x`, `y`, `z`): trace columns are `<name>.<column>`.
    pub name: String,
    pub plant: AxisPlant,
    pub sensors: SensorParams,
    pub controller: ControllerParams,
    pub limits: AxisLimits,
    /// Reference mode of a flexible axis (a rigid axis is always `motor`: it has no load of
    /// its own).
    pub mode: MoveMode,
}

/// The straight-line move of every axis at once, rest to rest: one time law s(t) on the path
/// length, each axis at start + (target - start) s / L.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PathParams {
    pub profile: ProfileKind,
    /// Start, m, per axis (as the machine's axes).
    pub start: Vec<f64>,
    /// Target, m, per axis.
    pub target: Vec<f64>,
    /// Path speed limit, m/s.
    pub v_max: f64,
    /// Path acceleration limit, m/s^2.
    pub a_max: f64,
    /// Path jerk limit, m/s^3.
    pub j_max: f64,
    /// Moving-average length of the smooth profile, ms.
    pub smooth_ms: f64,
}

impl PathParams {
    /// Path length L, m (Euclidean over the axes).
    pub fn length(&self) -> f64 {
        self.start
            .iter()
            .zip(&self.target)
            .map(|(a, b)| (b - a) * (b - a))
            .sum::<f64>()
            .sqrt()
    }

    /// Unit direction (target - start) / L; all zeros for a path of length 0.
    pub fn direction(&self) -> Vec<f64> {
        let l = self.length();
        self.start
            .iter()
            .zip(&self.target)
            .map(|(a, b)| if l > 0.0 { (b - a) / l } else { 0.0 })
            .collect()
    }

    /// The path's limits lowered so that no axis exceeds its own: axis i moves at |u_i| times
    /// the path's speed, acceleration and jerk.
    /// The axes of the plane a path is drawn in: the first two moving axes (the first two
    /// axes, moving ones first, when fewer than two move); None with fewer than two axes.
    pub fn plane(&self) -> Option<(usize, usize)> {
        let u = self.direction();
        let mut order: Vec<usize> = (0..u.len()).filter(|&i| u[i] != 0.0).collect();
        order.extend((0..u.len()).filter(|&i| u[i] == 0.0));
        match order[..] {
            [a, b, ..] => Some((a, b)),
            _ => None,
        }
    }

    pub fn effective_limits(&self, axes: &[AxisParams]) -> AxisLimits {
        let mut l = AxisLimits {
            v_max: self.v_max,
            a_max: self.a_max,
            j_max: self.j_max,
        };
        for (u, a) in self.direction().iter().zip(axes) {
            let u = u.abs();
            if u > 0.0 {
                l.v_max = l.v_max.min(a.limits.v_max / u);
                l.a_max = l.a_max.min(a.limits.a_max / u);
                l.j_max = l.j_max.min(a.limits.j_max / u);
            }
        }
        l
    }
}

impl AxisParams {
    /// A single-axis plant whose k(x2) over its stroke spans exactly the stiffness this axis
    /// has in `machine` (what a margin analysis linearises over): its own plant for k by alpha;
    /// for Eq. 3, k0 + b - s y20 + s y over the stroke of the axis it follows. None for a
    /// rigid axis.
    pub fn stiffness_span_plant(&self, machine: &MachineParams) -> Option<PlantParams> {
        let AxisPlant::Flexible { plant, stiffness } = self.plant else {
            return None;
        };
        Some(match stiffness {
            StiffnessLaw::OwnLoad => plant,
            StiffnessLaw::Coupled {
                source,
                origin,
                offset,
            } => {
                let (lo, hi) = machine.axes[source].plant.stroke();
                PlantParams {
                    k0: plant.k0 + offset - plant.stiffness_slope * origin,
                    alpha: 1.0,
                    stroke_min: lo,
                    stroke_max: hi,
                    ..plant
                }
            }
        })
    }
}

/// The whole machine: its axes and the move they make.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MachineParams {
    pub axes: Vec<AxisParams>,
    pub path: PathParams,
}

impl MachineParams {
    /// Index of the axis named `name`.
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.axes.iter().position(|a| a.name == name)
    }
}

/// Distance of `p` from the line through `start` along the unit `u` (or from `start` when the
/// path has length 0).
pub fn distance_from_line(p: &[f64], start: &[f64], u: &[f64]) -> f64 {
    let along: f64 = p
        .iter()
        .zip(start)
        .zip(u)
        .map(|((p, s), u)| (p - s) * u)
        .sum();
    p.iter()
        .zip(start)
        .zip(u)
        .map(|((p, s), u)| {
            let d = p - s - along * u;
            d * d
        })
        .sum::<f64>()
        .sqrt()
}
