//! The machine of several axes as one coupled plant: flexible axes of Eq. 1-2 and rigid ones,
//! integrated together because a flexible axis's stiffness may follow another axis's load
//! (Eq. 3: the X axis's k = k0 + s (y2 - y20) + b, with y2 the Y axis's load position).
//!
//! Owns the joint state, the equations of motion of every axis, their integration over an
//! interval with the forces held constant, and a holding brake per axis. The coupled stiffness
//! is evaluated at every RK4 stage of every sub-step from that stage's load positions, so the
//! Y axis's motion changes X's stiffness within a sample period. It must not know sensors,
//! clocks, drives or the control law: the caller says which forces act (already saturated) and
//! for how long. The I/O process's [`crate::backend::SimulatedBackend`] integrates every run on
//! it, one axis or several; [`crate::plant::Plant`] stays the one-axis plant of the offline
//! single-axis simulator, and a single flexible `OwnLoad` axis here follows the same trajectory
//! (bit for bit for the same intervals; `tests/backend.rs` checks the backend against it).

use crate::plant::{PlantState, MAX_SUBSTEP};
use ipc_types::machine::{AxisPlant, RigidParams, StiffnessLaw, MAX_AXES};
use ipc_types::PlantParams;

/// Why a machine cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MachineError {
    #[error("a machine of {count} axes: at most {max} axes (MAX_AXES)")]
    TooManyAxes { count: usize, max: usize },
    #[error("{axes} axes but {states} initial states (or positions): one per axis")]
    LengthMismatch { axes: usize, states: usize },
    #[error("axis {axis}: its stiffness is coupled to itself; use OwnLoad for its own load")]
    CoupledToItself { axis: usize },
    #[error(
        "axis {axis}: its stiffness is coupled to axis {coupled_to}, \
         but the machine has only {count} axes (0..{count})"
    )]
    CouplingOutOfRange {
        axis: usize,
        coupled_to: usize,
        count: usize,
    },
    #[error(
        "axis {axis} is rigid, its load is its motor: its initial state needs x1 == x2 and \
         v1 == v2, got x1 = {x1}, x2 = {x2}, v1 = {v1}, v2 = {v2}"
    )]
    RigidStateSplit {
        axis: usize,
        x1: f64,
        x2: f64,
        v1: f64,
        v2: f64,
    },
}

/// Fills the unused slots of the fixed-capacity arrays; never integrated.
const UNUSED_AXIS: AxisPlant = AxisPlant::Rigid(RigidParams {
    mass: 1.0,
    viscous: 0.0,
    force_limit: 0.0,
    stroke_min: 0.0,
    stroke_max: 0.0,
});

/// One axis's equations with the divisions by the masses taken out of the inner loop, as
/// `plant.rs` does (and in the same order of operations, so one `OwnLoad` axis matches `Plant`).
#[derive(Debug, Clone, Copy)]
enum Dynamics {
    Flexible {
        plant: PlantParams,
        law: StiffnessLaw,
        inv_m1: f64,
        inv_m2: f64,
    },
    Rigid {
        viscous: f64,
        inv_m: f64,
    },
}

impl Dynamics {
    fn of(axis: &AxisPlant) -> Self {
        match *axis {
            AxisPlant::Flexible { plant, stiffness } => Dynamics::Flexible {
                plant,
                law: stiffness,
                inv_m1: 1.0 / plant.m1,
                inv_m2: 1.0 / plant.m2,
            },
            AxisPlant::Rigid(r) => Dynamics::Rigid {
                viscous: r.viscous,
                inv_m: 1.0 / r.mass,
            },
        }
    }

    /// Time derivative of one axis's state; `loads` are all axes' load positions at this stage.
    #[inline]
    fn derivative(&self, s: &PlantState, u: f64, brake: f64, loads: &[f64]) -> PlantState {
        match self {
            Dynamics::Flexible {
                plant,
                law,
                inv_m1,
                inv_m2,
            } => {
                let k = law.stiffness(plant, s.x2, loads);
                // The spring and damper force on the load; the motor feels its opposite.
                let f = k * (s.x1 - s.x2) + plant.c * (s.v1 - s.v2);
                PlantState {
                    x1: s.v1,
                    v1: (u - f - brake * s.v1) * inv_m1,
                    x2: s.v2,
                    v2: f * inv_m2,
                }
            }
            Dynamics::Rigid { viscous, inv_m } => {
                // Same arithmetic on both sides, so x1 == x2 and v1 == v2 stay exact.
                let a = (u - viscous * s.v1 - brake * s.v1) * inv_m;
                PlantState {
                    x1: s.v1,
                    v1: a,
                    x2: s.v1,
                    v2: a,
                }
            }
        }
    }
}

/// `s + h * d`, component-wise (d is a time derivative of the state).
#[inline]
fn offset(s: &PlantState, d: &PlantState, h: f64) -> PlantState {
    PlantState {
        x1: s.x1 + h * d.x1,
        v1: s.v1 + h * d.v1,
        x2: s.x2 + h * d.x2,
        v2: s.v2 + h * d.v2,
    }
}

type Joint = [PlantState; MAX_AXES];

/// The coupled machine: up to [`MAX_AXES`] axes, their joint state and their holding brakes.
/// Fixed capacity: neither building nor stepping allocates.
#[derive(Debug, Clone)]
pub struct Machine {
    count: usize,
    axes: [AxisPlant; MAX_AXES],
    dynamics: [Dynamics; MAX_AXES],
    states: Joint,
    /// Holding-brake friction on each motor, N s/m (0: released).
    brakes: [f64; MAX_AXES],
}

impl Machine {
    /// The machine of `axes` in the states `initial` (one per axis, SI), brakes released.
    ///
    /// Refuses more than [`MAX_AXES`] axes, a length mismatch, a coupled stiffness whose source
    /// is the axis itself or no axis of the machine, and a rigid axis whose state has x1 != x2
    /// or v1 != v2 (its load is its motor). Any axis, rigid or flexible, may be a source: its
    /// load position is its x2. Parameter values (masses > 0, stiffness > 0 over the stroke)
    /// are the configuration check's business.
    pub fn new(axes: &[AxisPlant], initial: &[PlantState]) -> Result<Machine, MachineError> {
        check_axes(axes, initial.len())?;
        for (i, (a, s)) in axes.iter().zip(initial).enumerate() {
            if !a.is_flexible() && (s.x1 != s.x2 || s.v1 != s.v2) {
                return Err(MachineError::RigidStateSplit {
                    axis: i,
                    x1: s.x1,
                    x2: s.x2,
                    v1: s.v1,
                    v2: s.v2,
                });
            }
        }
        let mut m = Machine {
            count: axes.len(),
            axes: [UNUSED_AXIS; MAX_AXES],
            dynamics: [Dynamics::of(&UNUSED_AXIS); MAX_AXES],
            states: [PlantState::default(); MAX_AXES],
            brakes: [0.0; MAX_AXES],
        };
        m.axes[..axes.len()].copy_from_slice(axes);
        for (d, a) in m.dynamics.iter_mut().zip(axes) {
            *d = Dynamics::of(a);
        }
        m.states[..initial.len()].copy_from_slice(initial);
        Ok(m)
    }

    /// Every axis at rest at its position (m): x1 = x2 (spring relaxed), velocities 0.
    pub fn at_rest(axes: &[AxisPlant], positions: &[f64]) -> Result<Machine, MachineError> {
        check_axes(axes, positions.len())?;
        let mut states = [PlantState::default(); MAX_AXES];
        for (s, &x) in states.iter_mut().zip(positions) {
            *s = PlantState {
                x1: x,
                v1: 0.0,
                x2: x,
                v2: 0.0,
            };
        }
        Machine::new(axes, &states[..positions.len()])
    }

    /// Number of axes.
    pub fn len(&self) -> usize {
        self.count
    }

    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    pub fn axes(&self) -> &[AxisPlant] {
        &self.axes[..self.count]
    }

    /// State of axis `i` (panics if out of range, as slice indexing).
    pub fn state(&self, i: usize) -> PlantState {
        self.states()[i]
    }

    pub fn states(&self) -> &[PlantState] {
        &self.states[..self.count]
    }

    /// Sets axis `i`'s state. For a rigid axis only the motor side counts: x2 and v2 are set to
    /// x1 and v1 (its load is its motor).
    pub fn set_state(&mut self, i: usize, s: PlantState) {
        let s = if self.axes()[i].is_flexible() {
            s
        } else {
            PlantState {
                x2: s.x1,
                v2: s.v1,
                ..s
            }
        };
        self.states[..self.count][i] = s;
    }

    /// Sets the holding-brake friction on axis `i`'s motor, N s/m (0, negative or NaN release it).
    pub fn set_brake(&mut self, i: usize, c: f64) {
        self.brakes[..self.count][i] = c.max(0.0);
    }

    pub fn brake(&self, i: usize) -> f64 {
        self.brakes[..self.count][i]
    }

    /// Current modal stiffness of axis `i`, N/m, from the current load positions; None for a
    /// rigid axis.
    pub fn stiffness(&self, i: usize) -> Option<f64> {
        let loads = self.loads(&self.states);
        match self.axes()[i] {
            AxisPlant::Flexible { plant, stiffness } => {
                Some(stiffness.stiffness(&plant, self.states[i].x2, &loads[..self.count]))
            }
            AxisPlant::Rigid(_) => None,
        }
    }

    /// (x1'', x2''), m/s^2, of every axis in the joint state `states` under `forces` (N), with
    /// the current brakes, into `out`. Flexible axis:
    ///     m1 x1'' = k (x2 - x1) + c (x2' - x1') + u - brake x1',
    ///     m2 x2'' = k (x1 - x2) + c (x1' - x2'),
    /// k by its law from `states`' load positions. Rigid axis: m x'' = u - viscous x' - brake x'
    /// (from its x1'; x1'' == x2''). Does not allocate.
    ///
    /// # Panics
    /// If `states`, `forces` or `out` is not one per axis.
    pub fn accelerations(&self, states: &[PlantState], forces: &[f64], out: &mut [(f64, f64)]) {
        let n = self.count;
        assert!(
            states.len() == n && forces.len() == n && out.len() == n,
            "accelerations of {n} axes: {} states, {} forces, {} outputs",
            states.len(),
            forces.len(),
            out.len()
        );
        let mut loads = [0.0; MAX_AXES];
        for (l, s) in loads.iter_mut().zip(states) {
            *l = s.x2;
        }
        for i in 0..n {
            let d = self.dynamics[i].derivative(&states[i], forces[i], self.brakes[i], &loads[..n]);
            out[i] = (d.v1, d.v2);
        }
    }

    /// Integrates the whole machine over `dt` (s) with `forces` (N, one per axis, already
    /// saturated) held constant, by classic RK4 of the joint state in `ceil(dt / MAX_SUBSTEP)`
    /// equal sub-steps (as [`crate::plant::Plant::advance`], with its rounding guard). `dt <= 0`
    /// or NaN leaves the state unchanged. Does not allocate.
    ///
    /// # Panics
    /// If `forces` is not one per axis.
    pub fn advance(&mut self, forces: &[f64], dt: f64) {
        if dt.is_nan() || dt <= 0.0 {
            return;
        }
        // The 1e-12 margin keeps dt = 1 ms at 10 sub-steps despite 1e-3 / 100e-6 rounding up.
        let n = ((dt / MAX_SUBSTEP) * (1.0 - 1e-12)).ceil().max(1.0);
        self.advance_in_steps(forces, dt, n as usize);
    }

    /// As [`Machine::advance`] with exactly `steps` equal RK4 sub-steps (0 is taken as 1); for
    /// convergence studies.
    pub fn advance_in_steps(&mut self, forces: &[f64], dt: f64, steps: usize) {
        assert!(
            forces.len() == self.count,
            "advance of {} axes with {} forces",
            self.count,
            forces.len()
        );
        if dt.is_nan() || dt <= 0.0 {
            return;
        }
        let mut u = [0.0; MAX_AXES];
        u[..self.count].copy_from_slice(forces);
        let steps = steps.max(1);
        let h = dt / steps as f64;
        for _ in 0..steps {
            self.rk4_step(&u, h);
        }
    }

    /// Mechanical energy, J: the sum over flexible axes of
    /// 1/2 m1 v1^2 + 1/2 m2 v2^2 + 1/2 k (x1 - x2)^2, with k at the current load positions, and
    /// over rigid ones of 1/2 m v^2.
    ///
    /// Conserved only with constant stiffnesses, no damping, brake or force. Without damping,
    /// brake and rigid friction its rate is sum u v1 + 1/2 (dk/dt) (x1 - x2)^2: a varying
    /// stiffness does work (`tests/machine.rs` checks this balance).
    pub fn energy(&self) -> f64 {
        let loads = self.loads(&self.states);
        let mut e = 0.0;
        for (a, s) in self.axes().iter().zip(self.states()) {
            e += match a {
                AxisPlant::Flexible { plant, stiffness } => {
                    let d = s.x1 - s.x2;
                    let k = stiffness.stiffness(plant, s.x2, &loads[..self.count]);
                    0.5 * plant.m1 * s.v1 * s.v1 + 0.5 * plant.m2 * s.v2 * s.v2 + 0.5 * k * d * d
                }
                AxisPlant::Rigid(r) => 0.5 * r.mass * s.v1 * s.v1,
            };
        }
        e
    }

    fn loads(&self, states: &Joint) -> [f64; MAX_AXES] {
        let mut loads = [0.0; MAX_AXES];
        for (l, s) in loads.iter_mut().zip(&states[..self.count]) {
            *l = s.x2;
        }
        loads
    }

    /// Derivatives of the joint state `s`, every stiffness from `s`'s own load positions.
    #[inline]
    fn derivatives(&self, s: &Joint, u: &[f64; MAX_AXES], out: &mut Joint) {
        let n = self.count;
        let loads = self.loads(s);
        for i in 0..n {
            out[i] = self.dynamics[i].derivative(&s[i], u[i], self.brakes[i], &loads[..n]);
        }
    }

    fn rk4_step(&mut self, u: &[f64; MAX_AXES], h: f64) {
        let n = self.count;
        let s = self.states;
        let mut d1 = [PlantState::default(); MAX_AXES];
        let mut d2 = d1;
        let mut d3 = d1;
        let mut d4 = d1;
        let mut stage = s;
        self.derivatives(&s, u, &mut d1);
        for i in 0..n {
            stage[i] = offset(&s[i], &d1[i], 0.5 * h);
        }
        self.derivatives(&stage, u, &mut d2);
        for i in 0..n {
            stage[i] = offset(&s[i], &d2[i], 0.5 * h);
        }
        self.derivatives(&stage, u, &mut d3);
        for i in 0..n {
            stage[i] = offset(&s[i], &d3[i], h);
        }
        self.derivatives(&stage, u, &mut d4);
        let w = h / 6.0;
        for i in 0..n {
            let (s, d1, d2, d3, d4) = (&s[i], &d1[i], &d2[i], &d3[i], &d4[i]);
            self.states[i] = PlantState {
                x1: s.x1 + w * (d1.x1 + 2.0 * d2.x1 + 2.0 * d3.x1 + d4.x1),
                v1: s.v1 + w * (d1.v1 + 2.0 * d2.v1 + 2.0 * d3.v1 + d4.v1),
                x2: s.x2 + w * (d1.x2 + 2.0 * d2.x2 + 2.0 * d3.x2 + d4.x2),
                v2: s.v2 + w * (d1.v2 + 2.0 * d2.v2 + 2.0 * d3.v2 + d4.v2),
            };
        }
    }
}

/// The checks that need only the axes and how many states come with them.
fn check_axes(axes: &[AxisPlant], states: usize) -> Result<(), MachineError> {
    if axes.len() > MAX_AXES {
        return Err(MachineError::TooManyAxes {
            count: axes.len(),
            max: MAX_AXES,
        });
    }
    if states != axes.len() {
        return Err(MachineError::LengthMismatch {
            axes: axes.len(),
            states,
        });
    }
    for (i, a) in axes.iter().enumerate() {
        if let AxisPlant::Flexible { stiffness, .. } = a {
            match stiffness.source() {
                Some(j) if j == i => return Err(MachineError::CoupledToItself { axis: i }),
                Some(j) if j >= axes.len() => {
                    return Err(MachineError::CouplingOutOfRange {
                        axis: i,
                        coupled_to: j,
                        count: axes.len(),
                    })
                }
                _ => {}
            }
        }
    }
    Ok(())
}
