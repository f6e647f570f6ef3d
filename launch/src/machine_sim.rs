//! The deterministic offline simulator of a machine of several axes: one coupled machine model
//! (`flexaxis_io::machine`), every axis's sensors, velocity estimator and law computed each
//! sample in one loop (as the real-time controller's one loop does), on the straight path of
//! `flexaxis_trajectory::path`.
//!
//! Timing is [`crate::sim`]'s: at t_k every axis is sampled and its u_k computed; the forces act
//! over [t_k + L, t_(k+1) + L), one latency for all axes (one loop, one drive bus). It must not
//! write files (`machine_output` does).

use crate::sim::{Sample, SimError, Trace};
use flexaxis_controller::laws::{Law, Measurement, Reference};
use flexaxis_controller::path_stop::PathStop;
use flexaxis_controller::velocity::VelocityEstimator;
use flexaxis_io::machine::Machine;
use flexaxis_io::plant::{Drive, PlantState};
use flexaxis_io::sensors::Sensors;
use flexaxis_trajectory::metrics::MoveMetrics;
use flexaxis_trajectory::path::PathPlan;
use ipc_types::machine::{MachineParams, MAX_AXES};
use std::collections::VecDeque;

/// Everything one simulated machine move needs.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct MachineSpec {
    pub machine: MachineParams,
    /// Sensor-to-actuation latency L, s.
    pub latency_s: f64,
    /// Length of the record from the move start, s.
    pub duration_s: f64,
    /// A controlled stop of every axis along the path during the move (what a fault, a budget
    /// stop or a drive watchdog on any axis triggers in the runtime).
    pub stop: Option<StopSpec>,
}

/// When the stop begins and how hard the path brakes.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct StopSpec {
    /// Seconds after the move start.
    pub at_s: f64,
    /// Path deceleration, m/s^2 (`runtime.stop_decel`); each axis also keeps its own a_max.
    pub decel: f64,
}

/// One axis's sensing and control.
struct AxisLoop {
    sensors: Sensors,
    velocity: VelocityEstimator,
    law: Law,
    drive: Drive,
}

/// The closed loop of every axis, advanced one sample at a time.
pub struct MachineLoop {
    pub machine: Machine,
    axes: Vec<AxisLoop>,
    dt: f64,
    latency: f64,
    /// Forces waiting to take effect: (time they start to act, force per axis).
    pending: VecDeque<(f64, [f64; MAX_AXES])>,
    acting: [f64; MAX_AXES],
    k: u64,
    pub saturated_samples: Vec<usize>,
}

impl MachineLoop {
    pub fn new(spec: &MachineSpec, initial: &[PlantState]) -> Result<Self, SimError> {
        if !(spec.latency_s.is_finite() && spec.latency_s >= 0.0 && spec.latency_s <= 0.1) {
            return Err(SimError::Invalid {
                key: "latency",
                value: spec.latency_s,
                limit: "finite, >= 0 and <= 100 ms",
            });
        }
        let m = &spec.machine;
        let plants: Vec<_> = m.axes.iter().map(|a| a.plant).collect();
        let machine =
            Machine::new(&plants, initial).map_err(|e| SimError::Machine(e.to_string()))?;
        let dt = m.axes[0].controller.period();
        let axes = m
            .axes
            .iter()
            .zip(initial)
            .zip(&m.path.target)
            .map(|((a, s), &target)| {
                let mut velocity =
                    VelocityEstimator::new(a.sensors.model, a.sensors.velocity_cutoff_hz, dt);
                velocity.reset(s.x1);
                AxisLoop {
                    sensors: Sensors::new(a.sensors, target),
                    velocity,
                    law: Law::new(a.controller.law, &a.controller),
                    drive: Drive::new(a.plant.force_limit()),
                }
            })
            .collect();
        Ok(Self {
            machine,
            axes,
            dt,
            latency: spec.latency_s,
            pending: VecDeque::with_capacity((spec.latency_s / dt).ceil() as usize + 2),
            acting: [0.0; MAX_AXES],
            k: 0,
            saturated_samples: vec![0; m.axes.len()],
        })
    }

    /// Samples every axis at t_k, computes its u_k from `references[i]`, and integrates the
    /// machine to t_(k+1); `out[i]` receives axis i's sample.
    pub fn step(&mut self, references: &[Reference], out: &mut [Sample]) {
        let n = self.axes.len();
        let t = self.k as f64 * self.dt;
        let states: [PlantState; MAX_AXES] = {
            let mut s = [PlantState::default(); MAX_AXES];
            s[..n].copy_from_slice(self.machine.states());
            s
        };
        let mut acc = [(0.0, 0.0); MAX_AXES];
        self.machine
            .accelerations(&states[..n], &self.acting[..n], &mut acc[..n]);
        let mut forces = [0.0; MAX_AXES];
        let mut measured = [(0.0, 0.0); MAX_AXES];
        for i in 0..n {
            let a = &mut self.axes[i];
            let reading = a.sensors.sample(&states[i], acc[i].1);
            measured[i] = (reading.x1, reading.a2);
            let v1 = a.velocity.update(reading.x1, reading.v1, reading.v1_valid);
            let command = a.law.step(
                &references[i],
                &Measurement {
                    x1: reading.x1,
                    v1,
                    a2: reading.a2,
                },
            );
            let applied = a.drive.saturate(command);
            if applied.saturated {
                self.saturated_samples[i] += 1;
            }
            forces[i] = applied.applied;
        }
        let t_next = t + self.dt;
        self.pending.push_back((t + self.latency, forces));

        // Integrate [t, t_next) piecewise between the instants pending commands take effect.
        let mut t_now = t;
        let mut at_tk = None;
        loop {
            while let Some(&(t_apply, f)) = self.pending.front() {
                if t_apply <= t_now + 1e-12 {
                    self.acting = f;
                    self.pending.pop_front();
                } else {
                    break;
                }
            }
            if at_tk.is_none() {
                let mut a = [(0.0, 0.0); MAX_AXES];
                self.machine
                    .accelerations(&states[..n], &self.acting[..n], &mut a[..n]);
                at_tk = Some(a);
            }
            let t_stop = match self.pending.front() {
                Some(&(t_apply, _)) if t_apply < t_next - 1e-12 => t_apply,
                _ => t_next,
            };
            self.machine.advance(&self.acting[..n], t_stop - t_now);
            t_now = t_stop;
            if t_now >= t_next - 1e-12 {
                break;
            }
        }
        self.k += 1;
        let a = at_tk.expect("set in the first pass");
        for i in 0..n {
            out[i] = Sample {
                t,
                state: states[i],
                a1: a[i].0,
                a2: a[i].1,
                u: forces[i],
                x1_mes: measured[i].0,
                a2_mes: measured[i].1,
            };
        }
    }
}

/// Outcome of one simulated machine move.
#[derive(Debug, Clone)]
pub struct MachineResult {
    pub spec: MachineSpec,
    /// One trace per axis, as the machine's axes.
    pub traces: Vec<Trace>,
    pub plan: PathPlan,
    pub saturated_samples: Vec<usize>,
}

/// Largest distance from the straight path, m, and when.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct PathError {
    /// Of the motor positions (x1 of every axis).
    pub motor_max: f64,
    pub motor_at_t: f64,
    /// Of the load positions (x2; a rigid axis's load is its motor).
    pub load_max: f64,
    pub load_at_t: f64,
}

pub use ipc_types::machine::distance_from_line;

impl MachineResult {
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.spec.machine.axes.iter().map(|a| a.name.as_str())
    }

    /// The move metrics of axis `i` (NOTES.md), target its path target.
    pub fn metrics(&self, i: usize) -> MoveMetrics {
        flexaxis_trajectory::metrics::compute(
            &self.traces[i].metrics_view(),
            self.spec.machine.path.target[i],
            0.0,
        )
    }

    /// How far the motors and the loads left the straight line over the record.
    pub fn path_error(&self) -> PathError {
        self.path_error_from(0.0)
    }

    /// As [`MachineResult::path_error`], over the record from `t0` s on.
    pub fn path_error_from(&self, t0: f64) -> PathError {
        let path = &self.spec.machine.path;
        let u = path.direction();
        let n = self.traces.len();
        let mut e = PathError {
            motor_max: 0.0,
            motor_at_t: 0.0,
            load_max: 0.0,
            load_at_t: 0.0,
        };
        let mut p = vec![0.0; n];
        for k in 0..self.traces[0].len() {
            let t = self.traces[0].t[k];
            if t < t0 {
                continue;
            }
            for (i, tr) in self.traces.iter().enumerate() {
                p[i] = tr.x1[k];
            }
            let d = distance_from_line(&p, &path.start, &u);
            if d > e.motor_max {
                (e.motor_max, e.motor_at_t) = (d, t);
            }
            for (i, tr) in self.traces.iter().enumerate() {
                p[i] = tr.x2[k];
            }
            let d = distance_from_line(&p, &path.start, &u);
            if d > e.load_max {
                (e.load_max, e.load_at_t) = (d, t);
            }
        }
        e
    }
}

/// Runs the machine's move from rest at its start and records every axis.
pub fn simulate_machine(spec: &MachineSpec) -> Result<MachineResult, SimError> {
    if !(spec.duration_s.is_finite() && spec.duration_s > 0.0 && spec.duration_s <= 3600.0) {
        return Err(SimError::Invalid {
            key: "duration",
            value: spec.duration_s,
            limit: "finite, > 0 and <= 3600 s",
        });
    }
    let m = &spec.machine;
    let dt = m.axes[0].controller.period();
    let plan = PathPlan::build(m, dt)?;
    let samples = (spec.duration_s / dt).round() as usize + 1;
    let n = m.axes.len();
    let initial: Vec<PlantState> = m
        .path
        .start
        .iter()
        .map(|&x| PlantState {
            x1: x,
            v1: 0.0,
            x2: x,
            v2: 0.0,
        })
        .collect();
    if let Some(stop) = spec.stop {
        if !(stop.at_s.is_finite() && stop.at_s >= 0.0) {
            return Err(SimError::Invalid {
                key: "stop-at",
                value: stop.at_s,
                limit: "finite and >= 0 s",
            });
        }
        if !(stop.decel.is_finite() && stop.decel > 0.0) {
            return Err(SimError::Invalid {
                key: "runtime.stop_decel",
                value: stop.decel,
                limit: "finite and > 0",
            });
        }
    }
    let mut lp = MachineLoop::new(spec, &initial)?;
    let mut traces: Vec<Trace> = (0..n).map(|_| Trace::with_capacity(samples)).collect();
    let mut refs = vec![Reference::default(); n];
    let mut out = vec![Sample::default(); n];
    let a_max: Vec<f64> = m.axes.iter().map(|a| a.limits.a_max).collect();
    let stop_k = spec.stop.map(|s| (s.at_s / dt).round() as usize);
    let mut stopping: Option<PathStop> = None;
    let mut planned = vec![flexaxis_trajectory::RefSample::default(); n];
    for k in 0..samples {
        if stop_k == Some(k) {
            // From the references of this instant: the motors' stop, on one time law.
            let x0: Vec<f64> = (0..n).map(|i| plan.at(i, k).x1).collect();
            let v0: Vec<f64> = (0..n).map(|i| plan.at(i, k).v1).collect();
            let decel = spec.stop.map_or(f64::INFINITY, |s| s.decel);
            stopping = Some(PathStop::new(&x0, &v0, decel, &a_max));
        }
        for (i, p) in planned.iter_mut().enumerate() {
            *p = match (&stopping, stop_k) {
                (Some(stop), Some(k0)) => {
                    let s = stop.at(i, (k - k0) as f64 * dt);
                    flexaxis_trajectory::RefSample {
                        x1: s.x,
                        v1: s.v,
                        a1: s.a,
                        x2: s.x,
                        v2: s.v,
                        a2: s.a,
                        force_ff: 0.0,
                    }
                }
                _ => plan.at(i, k),
            };
        }
        for (r, p) in refs.iter_mut().zip(&planned) {
            *r = Reference {
                x1: p.x1,
                v1: p.v1,
                a1: p.a1,
            };
        }
        lp.step(&refs, &mut out);
        for ((tr, s), p) in traces.iter_mut().zip(&out).zip(&planned) {
            tr.push(s, p);
        }
    }
    Ok(MachineResult {
        spec: spec.clone(),
        traces,
        plan,
        saturated_samples: lp.saturated_samples,
    })
}
