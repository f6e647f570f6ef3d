//! The straight-line move of several axes at once (the paper's diagonal: x2 0 -> 0.9 m while
//! y2 0 -> 0.4 m), sampled per axis at the controller's period.
//!
//! Owns the one time law s(t) on the path length L and its projection on the axes, and the
//! per-axis references built from it. It must not know about IPC, files or the control law;
//! the single-axis mechanisms (inversion, driven load, sampling, force check) are those of
//! [`crate::plan`], fed with this axis's share of the path and its stiffness schedule.
//!
//! - Time law: a [`Profile`] from 0 to L within `PathParams::effective_limits` (the path's
//!   limits lowered so that axis i, which moves at |u_i| times the path's speed, acceleration
//!   and jerk, keeps its own), S-curve or smooth by `path.profile` / `smooth_ms`.
//! - Axis i, with u = (target - start) / L: the path component start_i + u_i s(t) and its
//!   derivatives u_i s', u_i s'', u_i s''', u_i s''''. It is the load reference of a flexible
//!   axis in load mode, otherwise the motor reference (and the load's target path).
//! - Rigid axis: x1_ref = x2_ref = the component, force m a.
//! - Flexible axis, motor mode: as `Plan` (the load driven by Eq. 2, force m1 a1 + m2 x2'').
//! - Flexible axis, load mode: the Eq. 6 inversion with the stiffness of its `StiffnessLaw` on
//!   the planned load positions of all axes at that instant. Coupled (Eq. 3):
//!   k(t) = k0 + s (y2_ref(t) - origin) + offset, k' = s y2'_ref(t), k'' = s y2''_ref(t), y2_ref
//!   the source axis's path component, so e'' = (m2 j2 - k' e - k e') / c; the undamped branch
//!   (c == 0) is the algebraic one of [`crate::inversion`] with the same k, k', k''.
//!   In motor mode the driven load sees the same coupled k, with its own integrated x2 in
//!   place of its planned one when an axis is coupled to itself.
//!
//! Along a straight line the Eq. 3 coupling to y2 = start_y + u_y s is the single-axis alpha
//! model of Eq. 7 with alpha = u_y / u_x (origin and offset shifting k0): a one-axis plan of the
//! X component with the X projection of the limits gives the same samples.

use crate::error::{finite, positive, PlanError};
use crate::inversion::{for_each_substep, Reference, StiffnessAt, StiffnessSchedule};
use crate::load::LOAD_MAX_SUBSTEP;
use crate::plan::{
    check_plant_constants, check_stiffness, last_index, sample_load_mode, sample_motor_mode, Peak,
    RefSample,
};
use crate::scurve::{Kinematics, Limits, Scurve};
use crate::smooth::{Profile, Smooth};
use ipc_types::machine::{
    AxisParams, AxisPlant, MachineParams, PathParams, StiffnessLaw, MAX_AXES,
};
use ipc_types::{MoveMode, PlantParams, ProfileKind};

/// Every axis of a machine sampled along one straight-line move.
#[derive(Debug, Clone, PartialEq)]
pub struct PathPlan {
    /// Sample period, s.
    pub dt: f64,
    /// The time law s(t), from 0 to `length`.
    pub profile: Profile,
    /// Path length L, m.
    pub length: f64,
    /// Unit direction u (all zeros for a zero-length path), per axis.
    pub direction: Vec<f64>,
    /// Axis names, as the machine's axes.
    pub names: Vec<String>,
    /// Start and target per axis, m.
    pub start: Vec<f64>,
    pub target: Vec<f64>,
    /// Reference mode per axis (`Motor` for a rigid axis).
    pub modes: Vec<MoveMode>,
    /// `samples[axis][k]` at t_k = k dt; all axes have `len()` samples, an axis that ended
    /// earlier holds its last one (at rest at its target, force 0).
    pub samples: Vec<Vec<RefSample>>,
    /// max |force_ff| over the move (continuous time), N, per axis.
    pub peak_force: Vec<f64>,
    /// Time of that peak, s, per axis.
    pub peak_force_t: Vec<f64>,
    /// End of each axis's reference, s (as `Plan::t_end`).
    pub axis_t_end: Vec<f64>,
    /// The latest of `axis_t_end`, s.
    pub t_end: f64,
}

impl PathPlan {
    /// Plans the straight move of `machine.path` for every axis and samples it at t_k = k dt
    /// until every axis has ended. Refuses a malformed machine or path, an invalid axis (the
    /// error names it, [`PlanError::Axis`]), and a plan whose peak force exceeds an axis's
    /// force limit ([`PlanError::Axis`] around [`PlanError::ForceLimit`]).
    pub fn build(machine: &MachineParams, dt: f64) -> Result<PathPlan, PlanError> {
        validate(machine, dt)?;
        let path = &machine.path;
        let length = path.length();
        let direction = path.direction();
        let limits = path.effective_limits(&machine.axes);
        positive("effective path v_max", limits.v_max)?;
        positive("effective path a_max", limits.a_max)?;
        positive("effective path j_max", limits.j_max)?;
        let scurve = Scurve::plan(
            0.0,
            length,
            Limits {
                v_max: limits.v_max,
                a_max: limits.a_max,
                j_max: limits.j_max,
            },
        )?;
        let profile = match path.profile {
            ProfileKind::Scurve => Profile::Scurve(scurve),
            ProfileKind::Smooth => Profile::Smooth(Smooth::new(scurve, path.smooth_ms * 1e-3)?),
        };

        let paths: Vec<AxisPath> = (0..machine.axes.len())
            .map(|i| AxisPath {
                profile: &profile,
                start: path.start[i],
                target: path.target[i],
                u: direction[i],
                length,
            })
            .collect();

        let n_axes = machine.axes.len();
        let (mut modes, mut all, mut peak_force, mut peak_force_t, mut axis_t_end) = (
            Vec::with_capacity(n_axes),
            Vec::with_capacity(n_axes),
            Vec::with_capacity(n_axes),
            Vec::with_capacity(n_axes),
            Vec::with_capacity(n_axes),
        );
        for (i, axis) in machine.axes.iter().enumerate() {
            let (mut samples, peak, t_end, mode) =
                plan_axis(&profile, &paths, i, axis, dt).map_err(|e| e.on_axis(&axis.name))?;
            if let Some(last) = samples.last_mut() {
                *last = RefSample::rest(path.target[i]);
            }
            let limit = axis.plant.force_limit();
            if peak.value > limit {
                return Err(PlanError::ForceLimit {
                    peak: peak.value,
                    limit,
                    at_t: peak.t,
                    mode,
                }
                .on_axis(&axis.name));
            }
            modes.push(mode);
            all.push(samples);
            peak_force.push(peak.value);
            peak_force_t.push(peak.t);
            axis_t_end.push(t_end);
        }
        drop(paths);
        let n = all.iter().map(Vec::len).max().unwrap_or(1);
        for s in &mut all {
            let last = *s.last().expect("every axis has its final sample");
            s.resize(n, last);
        }
        Ok(PathPlan {
            dt,
            profile,
            length,
            direction,
            names: machine.axes.iter().map(|a| a.name.clone()).collect(),
            start: path.start.clone(),
            target: path.target.clone(),
            modes,
            samples: all,
            peak_force,
            peak_force_t,
            t_end: axis_t_end.iter().copied().fold(0.0, f64::max),
            axis_t_end,
        })
    }

    /// Sample `k` of `axis`; beyond the end, the final sample (hold at the target at rest).
    ///
    /// # Panics
    /// If `axis >= axis_count()`.
    pub fn at(&self, axis: usize, k: usize) -> RefSample {
        let s = &self.samples[axis];
        s[k.min(s.len() - 1)]
    }

    /// The samples of `axis`.
    pub fn axis_samples(&self, axis: usize) -> &[RefSample] {
        &self.samples[axis]
    }

    /// Number of samples per axis (>= 1).
    pub fn len(&self) -> usize {
        self.samples.first().map_or(0, Vec::len)
    }

    /// Always false: a plan has at least its final sample.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn axis_count(&self) -> usize {
        self.samples.len()
    }

    /// The time law at t_k = k dt: `p` = s (m along the path), `v` = s', `a` = s'', `j` = s''',
    /// `snap` = s''''; at rest at L after its end.
    pub fn path_at(&self, k: usize) -> Kinematics {
        self.profile.sample(k as f64 * self.dt)
    }
}

/// One axis's share of the path: start + u s(t).
#[derive(Debug, Clone, Copy)]
struct AxisPath<'a> {
    profile: &'a Profile,
    start: f64,
    target: f64,
    u: f64,
    length: f64,
}

impl AxisPath<'_> {
    /// The component at path position `s` with its derivatives: evaluated from the nearer end
    /// (as `Scurve` does), so it is exactly the start at s = 0 and the target at s = L.
    fn component(&self, s: &Kinematics) -> Kinematics {
        let u = self.u;
        let p = if s.p > 0.5 * self.length {
            self.target - u * (self.length - s.p)
        } else {
            self.start + u * s.p
        };
        Kinematics {
            p,
            v: u * s.v,
            a: u * s.a,
            j: u * s.j,
            snap: u * s.snap,
        }
    }
}

impl Reference for AxisPath<'_> {
    fn sample(&self, t: f64) -> Kinematics {
        self.component(&self.profile.sample(t))
    }

    fn next_knot_after(&self, t: f64) -> Option<f64> {
        self.profile.next_knot_after(t)
    }
}

/// The stiffness of a flexible axis of the path: its law on the planned load positions.
#[derive(Debug, Clone, Copy)]
struct PathStiffness<'a> {
    paths: &'a [AxisPath<'a>],
    own: usize,
    plant: PlantParams,
    law: StiffnessLaw,
}

impl StiffnessSchedule for PathStiffness<'_> {
    fn at(&self, t: f64, own: &Kinematics) -> StiffnessAt {
        let Some(source) = self.law.source() else {
            // Eq. 7 on the axis's own load: the single-axis law, through the same code.
            return self.plant.at(t, own);
        };
        let src = if source == self.own {
            *own
        } else {
            self.paths[source].sample(t)
        };
        let n = self.paths.len();
        let (mut p, mut v, mut a) = ([0.0; MAX_AXES], [0.0; MAX_AXES], [0.0; MAX_AXES]);
        (p[source], v[source], a[source]) = (src.p, src.v, src.a);
        let law = &self.law;
        // k is affine in the load positions, so its rate law applied to the accelerations is
        // d2k/dt2.
        StiffnessAt {
            k: law.stiffness(&self.plant, own.p, &p[..n]),
            rate: law.stiffness_rate(&self.plant, own.v, &v[..n]),
            rate2: law.stiffness_rate(&self.plant, own.a, &a[..n]),
        }
    }
}

/// Samples of axis `i`, its peak force, its end and its mode.
fn plan_axis(
    profile: &Profile,
    paths: &[AxisPath],
    i: usize,
    axis: &AxisParams,
    dt: f64,
) -> Result<(Vec<RefSample>, Peak, f64, MoveMode), PlanError> {
    let reference = &paths[i];
    match axis.plant {
        AxisPlant::Rigid(r) => {
            let (s, p, t) = sample_rigid(profile, reference, r.mass, dt);
            Ok((s, p, t, MoveMode::Motor))
        }
        AxisPlant::Flexible { plant, stiffness } => {
            let sched = PathStiffness {
                paths,
                own: i,
                plant,
                law: stiffness,
            };
            let (s, p, t) = match axis.mode {
                MoveMode::Motor => sample_motor_mode(profile, reference, &plant, sched, dt),
                MoveMode::Load => sample_load_mode(profile, reference, &plant, sched, dt)?,
            };
            Ok((s, p, t, axis.mode))
        }
    }
}

/// A rigid axis: x1_ref = x2_ref = the component, force m a (peak over substeps of at most
/// `LOAD_MAX_SUBSTEP`, every knot included).
fn sample_rigid(
    profile: &Profile,
    reference: &AxisPath,
    mass: f64,
    dt: f64,
) -> (Vec<RefSample>, Peak, f64) {
    let t_end = profile.duration();
    let n = last_index(t_end, dt) + 1;
    let mut peak = Peak::default();
    peak.see(0.0, mass * reference.sample(0.0).a);
    for_each_substep(reference, 0.0, t_end, LOAD_MAX_SUBSTEP, |t| {
        peak.see(t, mass * reference.sample(t).a)
    });
    let samples = (0..n)
        .map(|k| {
            let r = reference.sample(k as f64 * dt);
            RefSample {
                x1: r.p,
                v1: r.v,
                a1: r.a,
                x2: r.p,
                v2: r.v,
                a2: r.a,
                force_ff: mass * r.a,
            }
        })
        .collect();
    (samples, peak, t_end)
}

/// Everything `build` needs before planning: counts, names, the path's limits and positions,
/// each axis's limits and plant, the stiffness along the move.
fn validate(machine: &MachineParams, dt: f64) -> Result<(), PlanError> {
    positive("dt", dt)?;
    let (axes, path) = (&machine.axes, &machine.path);
    let n = axes.len();
    let bad = |what: String| Err(PlanError::InvalidMachine(what));
    if n == 0 || n > MAX_AXES {
        return bad(format!("{n} axes: must be 1 to {MAX_AXES}"));
    }
    if path.start.len() != n || path.target.len() != n {
        return bad(format!(
            "path.start has {} and path.target {} positions for {n} axes",
            path.start.len(),
            path.target.len()
        ));
    }
    for (i, a) in axes.iter().enumerate() {
        if a.name.is_empty() || axes[..i].iter().any(|b| b.name == a.name) {
            return bad(format!("axis {i} name {:?} is empty or not unique", a.name));
        }
    }
    positive("path.v_max", path.v_max)?;
    positive("path.a_max", path.a_max)?;
    positive("path.j_max", path.j_max)?;
    if path.profile == ProfileKind::Smooth {
        positive("path.smooth_ms", path.smooth_ms)?;
        if path.smooth_ms > 1000.0 {
            return Err(PlanError::InvalidLimit {
                field: "path.smooth_ms",
                value: path.smooth_ms,
                limit: "<= 1000",
            });
        }
    }
    for x in path.start.iter().chain(&path.target) {
        finite("path position", *x)?;
    }
    // Every axis's positions and limits first: the stiffness checks read the other axes' ends.
    for (i, a) in axes.iter().enumerate() {
        validate_axis_move(a, i, path).map_err(|e| e.on_axis(&a.name))?;
    }
    for (i, a) in axes.iter().enumerate() {
        validate_axis_plant(a, i, machine).map_err(|e| e.on_axis(&a.name))?;
    }
    Ok(())
}

/// The axis's ends inside its stroke, its own limits > 0 (or infinite).
fn validate_axis_move(a: &AxisParams, i: usize, path: &PathParams) -> Result<(), PlanError> {
    let (lo, hi) = a.plant.stroke();
    for (field, x) in [
        ("path.start", path.start[i]),
        ("path.target", path.target[i]),
    ] {
        if !(x >= lo && x <= hi) {
            return Err(PlanError::OutOfStroke {
                field,
                value: x,
                min: lo,
                max: hi,
            });
        }
    }
    for (field, x) in [
        ("limits.v_max", a.limits.v_max),
        ("limits.a_max", a.limits.a_max),
        ("limits.j_max", a.limits.j_max),
    ] {
        // Infinite: no limit of its own.
        if x.is_nan() || x <= 0.0 {
            return Err(PlanError::InvalidLimit {
                field,
                value: x,
                limit: "> 0 (or infinite)",
            });
        }
    }
    Ok(())
}

/// The axis's plant, its mode, and (flexible) its stiffness source and sign along the move.
fn validate_axis_plant(a: &AxisParams, i: usize, machine: &MachineParams) -> Result<(), PlanError> {
    let path = &machine.path;
    match a.plant {
        AxisPlant::Rigid(r) => {
            for (field, value, limit) in [
                ("mass", r.mass, "finite and > 0"),
                ("force_limit", r.force_limit, "finite and > 0"),
                ("viscous", r.viscous, "finite and >= 0"),
            ] {
                let ok = value.is_finite() && (value > 0.0 || (field == "viscous" && value == 0.0));
                if !ok {
                    return Err(PlanError::InvalidPlant {
                        field,
                        value,
                        limit,
                    });
                }
            }
            if a.mode != MoveMode::Motor {
                return Err(PlanError::InvalidMachine(format!(
                    "a rigid axis has no load of its own: mode {} must be motor",
                    a.mode.name()
                )));
            }
        }
        AxisPlant::Flexible { plant, stiffness } => {
            check_plant_constants(&plant)?;
            if let Some(source) = stiffness.source() {
                if source >= machine.axes.len() {
                    return Err(PlanError::InvalidMachine(format!(
                        "stiffness source axis {source} out of range (0..{})",
                        machine.axes.len()
                    )));
                }
            }
            if let StiffnessLaw::Coupled { origin, offset, .. } = stiffness {
                finite("stiffness origin", origin)?;
                finite("stiffness offset", offset)?;
            }
            // k is affine in the load positions, which all move monotonically along the path:
            // its values at the path's ends bound it.
            for ends in [&path.start, &path.target] {
                check_stiffness(stiffness.stiffness(&plant, ends[i], ends))?;
            }
        }
    }
    Ok(())
}
