//! The deterministic offline simulator: plant, sensors, velocity estimator, control law and plan
//! in one sampled loop, with no clock and no I/O.
//!
//! Timing convention (NOTES.md): at t_k the sensors are read and u_k is computed; u_k acts over
//! [t_k + L, t_(k+1) + L). Row k of the trace is the state at t_k, and `u` is u_k (saturated), the
//! force the drive applies after t_k (+ L). Same inputs, same trace, bit for bit: the only
//! randomness is the sensors' seeded generator.

use flexaxis_controller::laws::{Law, Measurement, Reference};
use flexaxis_controller::velocity::VelocityEstimator;
use flexaxis_io::plant::{Drive, Plant, PlantState};
use flexaxis_io::sensors::Sensors;
use flexaxis_trajectory::{Plan, PlanError};
use ipc_types::{ControllerParams, LawKind, MoveParams, PlantParams, SensorParams};
use std::collections::VecDeque;

/// Everything one simulated move needs.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct SimSpec {
    pub plant: PlantParams,
    pub sensors: SensorParams,
    pub controller: ControllerParams,
    pub motion: MoveParams,
    /// Sensor-to-actuation latency L, s.
    pub latency_s: f64,
    /// Time-varying latency on top of `latency_s`.
    pub jitter: Jitter,
    /// Length of the record from the move start, s.
    pub duration_s: f64,
}

/// A time-varying latency: command k acts `latency_s + delta_k` after its sample, delta_k in
/// [0, `amplitude_s`]; commands still take effect in order (the drive's FIFO).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Jitter {
    /// J, s (0: none).
    pub amplitude_s: f64,
    pub pattern: JitterPattern,
    /// Seed of the random pattern.
    pub seed: u64,
}

impl Jitter {
    /// No jitter.
    pub const NONE: Jitter = Jitter {
        amplitude_s: 0.0,
        pattern: JitterPattern::Random,
        seed: 0,
    };
}

/// How delta_k varies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum JitterPattern {
    /// Uniform in [0, J], independent per command (splitmix64 from the seed).
    Random,
    /// A square wave between 0 and J toggling twice per period of the loop's critical mode (the
    /// eigenvalue that leaves the unit circle just past the constant-delay margin of the
    /// simulated plant at its start position, `margin::critical_angle`): the delay pumps that
    /// mode as a parametric resonance. Chosen to destabilise: at the critical frequency itself
    /// (one toggle per half period) the loop decays even with J at 1.5 x the constant-delay
    /// margin, at twice it grows from 1.2 x (tests/offline_jitter.rs).
    Switching,
}

/// The delta_k source of a [`ClosedLoop`].
enum JitterSource {
    None,
    Random { amplitude_s: f64, state: u64 },
    Switching { amplitude_s: f64, angle: f64 },
}

impl JitterSource {
    fn next(&mut self, k: u64) -> f64 {
        match self {
            JitterSource::None => 0.0,
            JitterSource::Random { amplitude_s, state } => {
                // splitmix64
                *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
                let mut z = *state;
                z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
                z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
                z ^= z >> 31;
                *amplitude_s * ((z >> 11) as f64 / (1u64 << 53) as f64)
            }
            JitterSource::Switching { amplitude_s, angle } => {
                let phase = (k as f64 * *angle / std::f64::consts::TAU).fract();
                if phase < 0.5 {
                    *amplitude_s
                } else {
                    0.0
                }
            }
        }
    }
}

/// The switching pattern's angle, rad per sample, for `spec` started at load position `x0`: twice
/// the angle of the critical mode of the nominal plant's loop just past its constant-delay margin
/// (at `spec.latency_s` when that loop has no margin in [0, 0.1 s]), at most pi.
pub fn switching_angle(spec: &SimSpec, x0: f64) -> f64 {
    use flexaxis_controller::margin::{
        critical_angle, latency_limit, MarginQuery, Scenario, LATENCY_TOLERANCE_S,
    };
    let q = MarginQuery {
        plant: spec.plant,
        controller: spec.controller,
        sensors: spec.sensors,
        law: spec.controller.law,
    };
    let sc = Scenario {
        name: "simulated".into(),
        plant: spec.plant,
        x0,
    };
    let m = latency_limit(&q, std::slice::from_ref(&sc), 0.1);
    let at = match (m.latency_limit_s, m.beyond_range) {
        (Some(l), false) => l + LATENCY_TOLERANCE_S,
        _ => spec.latency_s,
    };
    (2.0 * critical_angle(&q, x0, at)).min(std::f64::consts::PI)
}

impl SimSpec {
    pub fn from_config(cfg: &ipc_types::Config) -> Self {
        Self {
            plant: cfg.plant.params(),
            sensors: cfg.sensors.params(),
            controller: cfg.controller.params(),
            motion: cfg.motion.params(),
            latency_s: 0.0,
            jitter: Jitter::NONE,
            duration_s: 4.5,
        }
    }

    /// The same run with another law.
    pub fn with_law(&self, law: LawKind) -> Self {
        let mut s = *self;
        s.controller.law = law;
        s
    }
}

/// Why a simulation did not run.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("the move cannot be planned: {0}")]
    Plan(PlanError),
    #[error("the machine model refused the machine: {0}")]
    Machine(String),
    #[error("invalid `{key}` = {value}: must be {limit}")]
    Invalid {
        key: &'static str,
        value: f64,
        limit: &'static str,
    },
}

impl From<PlanError> for SimError {
    fn from(e: PlanError) -> Self {
        SimError::Plan(e)
    }
}

/// Column-wise record of a run, in SI units; one entry per sample.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Trace {
    pub t: Vec<f64>,
    pub x1: Vec<f64>,
    pub v1: Vec<f64>,
    pub a1: Vec<f64>,
    pub x2: Vec<f64>,
    pub v2: Vec<f64>,
    pub a2: Vec<f64>,
    pub u: Vec<f64>,
    pub x1_ref: Vec<f64>,
    pub v1_ref: Vec<f64>,
    pub a1_ref: Vec<f64>,
    pub x2_ref: Vec<f64>,
}

/// Header of `trace.csv`; users' scripts depend on it.
pub const TRACE_HEADER: &str = "t,x1,v1,a1,x2,v2,a2,u,x1_ref,v1_ref,a1_ref,x2_ref";

impl Trace {
    pub(crate) fn with_capacity(n: usize) -> Self {
        let v = || Vec::with_capacity(n);
        Self {
            t: v(),
            x1: v(),
            v1: v(),
            a1: v(),
            x2: v(),
            v2: v(),
            a2: v(),
            u: v(),
            x1_ref: v(),
            v1_ref: v(),
            a1_ref: v(),
            x2_ref: v(),
        }
    }

    pub fn len(&self) -> usize {
        self.t.len()
    }

    /// Appends one sample and the reference it was computed from.
    pub(crate) fn push(&mut self, s: &Sample, r: &flexaxis_trajectory::RefSample) {
        self.t.push(s.t);
        self.x1.push(s.state.x1);
        self.v1.push(s.state.v1);
        self.a1.push(s.a1);
        self.x2.push(s.state.x2);
        self.v2.push(s.state.v2);
        self.a2.push(s.a2);
        self.u.push(s.u);
        self.x1_ref.push(r.x1);
        self.v1_ref.push(r.v1);
        self.a1_ref.push(r.a1);
        self.x2_ref.push(r.x2);
    }

    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }

    /// Row `k` in the column order of [`TRACE_HEADER`].
    pub fn row(&self, k: usize) -> [f64; 12] {
        [
            self.t[k],
            self.x1[k],
            self.v1[k],
            self.a1[k],
            self.x2[k],
            self.v2[k],
            self.a2[k],
            self.u[k],
            self.x1_ref[k],
            self.v1_ref[k],
            self.a1_ref[k],
            self.x2_ref[k],
        ]
    }

    /// CSV text with [`TRACE_HEADER`]; `{:e}`-free shortest round-trip formatting of f64.
    pub fn to_csv(&self) -> String {
        use std::fmt::Write;
        let mut s = String::with_capacity(self.len() * 200);
        s.push_str(TRACE_HEADER);
        s.push('\n');
        for k in 0..self.len() {
            let row = self.row(k);
            for (i, v) in row.iter().enumerate() {
                if i > 0 {
                    s.push(',');
                }
                write!(s, "{v}").expect("write to String");
            }
            s.push('\n');
        }
        s
    }

    pub fn metrics_view(&self) -> flexaxis_trajectory::metrics::TraceView<'_> {
        flexaxis_trajectory::metrics::TraceView {
            t: &self.t,
            x1: &self.x1,
            x2: &self.x2,
            x1_ref: &self.x1_ref,
            x2_ref: &self.x2_ref,
            u: &self.u,
            a1_ref: &self.a1_ref,
        }
    }
}

/// Outcome of one simulated move.
#[derive(Debug, Clone)]
pub struct SimResult {
    pub spec: SimSpec,
    pub trace: Trace,
    pub plan_duration_s: f64,
    pub plan_peak_force: f64,
    /// Samples at which the command exceeded the drive's force limit and was saturated.
    pub saturated_samples: usize,
    /// The switching jitter pattern's frequency, Hz.
    pub jitter_switching_hz: Option<f64>,
}

impl SimResult {
    pub fn metrics(&self) -> flexaxis_trajectory::metrics::MoveMetrics {
        flexaxis_trajectory::metrics::compute(
            &self.trace.metrics_view(),
            self.spec.motion.target,
            0.0,
        )
    }
}

/// The closed loop, advanced one sample at a time; also used by tests that perturb the plant.
pub struct ClosedLoop {
    pub plant: Plant,
    sensors: Sensors,
    velocity: VelocityEstimator,
    law: Law,
    drive: Drive,
    dt: f64,
    latency: f64,
    jitter: JitterSource,
    /// The switching pattern's frequency, Hz.
    switching_hz: Option<f64>,
    /// Commands waiting to take effect: (time they start to act, force).
    pending: VecDeque<(f64, f64)>,
    /// Force acting on the plant now.
    acting: f64,
    /// Force added to the law's command (an identification's excitation), N.
    excitation: f64,
    k: u64,
    pub saturated_samples: usize,
}

/// One sample of the loop (of one axis): what the trace records.
#[derive(Debug, Clone, Copy, Default)]
pub struct Sample {
    pub t: f64,
    pub state: PlantState,
    pub a1: f64,
    pub a2: f64,
    pub u: f64,
    /// What the sensors read at t: encoder and accelerometer.
    pub x1_mes: f64,
    pub a2_mes: f64,
}

impl ClosedLoop {
    pub fn new(spec: &SimSpec, initial: PlantState) -> Result<Self, SimError> {
        if !(spec.latency_s.is_finite() && spec.latency_s >= 0.0 && spec.latency_s <= 0.1) {
            return Err(SimError::Invalid {
                key: "latency",
                value: spec.latency_s,
                limit: "finite, >= 0 and <= 100 ms",
            });
        }
        let j = spec.jitter.amplitude_s;
        if !(j.is_finite() && j >= 0.0 && j <= 0.1) {
            return Err(SimError::Invalid {
                key: "jitter",
                value: j,
                limit: "finite, >= 0 and <= 100 ms",
            });
        }
        let dt = spec.controller.period();
        let capacity = ((spec.latency_s + j) / dt).ceil() as usize + 2;
        let (jitter, switching_hz) = match spec.jitter.pattern {
            _ if j == 0.0 => (JitterSource::None, None),
            JitterPattern::Random => (
                JitterSource::Random {
                    amplitude_s: j,
                    state: spec.jitter.seed,
                },
                None,
            ),
            JitterPattern::Switching => {
                let angle = switching_angle(spec, initial.x2);
                (
                    JitterSource::Switching {
                        amplitude_s: j,
                        angle,
                    },
                    Some(angle / (std::f64::consts::TAU * dt)),
                )
            }
        };
        let mut velocity =
            VelocityEstimator::new(spec.sensors.model, spec.sensors.velocity_cutoff_hz, dt);
        velocity.reset(initial.x1);
        Ok(Self {
            plant: Plant::new(spec.plant, initial),
            sensors: Sensors::new(spec.sensors, spec.motion.target),
            velocity,
            law: Law::new(spec.controller.law, &spec.controller),
            drive: Drive::new(spec.plant.force_limit),
            dt,
            latency: spec.latency_s,
            jitter,
            switching_hz,
            pending: VecDeque::with_capacity(capacity),
            acting: 0.0,
            excitation: 0.0,
            k: 0,
            saturated_samples: 0,
        })
    }

    /// Adds `force` (N) to the law's command from the next step on, before the drive's
    /// saturation: an identification's excitation.
    pub fn set_excitation(&mut self, force: f64) {
        self.excitation = force;
    }

    /// The switching pattern's frequency, Hz (None for other patterns or no jitter).
    pub fn switching_hz(&self) -> Option<f64> {
        self.switching_hz
    }

    /// Samples at t_k, computes u_k from `reference`, and integrates the plant to t_(k+1).
    pub fn step(&mut self, reference: &Reference) -> Sample {
        let t = self.k as f64 * self.dt;
        let state = self.plant.state();
        let p = *self.plant.params();
        let (_, a2_true) = Plant::accelerations(&p, &state, self.acting);
        let reading = self.sensors.sample(&state, a2_true);
        let v1 = self
            .velocity
            .update(reading.x1, reading.v1, reading.v1_valid);
        let measurement = Measurement {
            x1: reading.x1,
            v1,
            a2: reading.a2,
        };
        let command = self.law.step(reference, &measurement) + self.excitation;
        let applied = self.drive.saturate(command);
        if applied.saturated {
            self.saturated_samples += 1;
        }
        let t_next = t + self.dt;
        // In order: a command that would act before an older one waits behind it (FIFO).
        let delta = self.jitter.next(self.k);
        self.pending
            .push_back((t + self.latency + delta, applied.applied));

        // Integrate [t, t_next) piecewise between the instants pending commands take effect.
        let mut t_now = t;
        let mut a_at_tk = None;
        loop {
            while let Some(&(t_apply, force)) = self.pending.front() {
                if t_apply <= t_now + 1e-12 {
                    self.acting = force;
                    self.pending.pop_front();
                } else {
                    break;
                }
            }
            if a_at_tk.is_none() {
                a_at_tk = Some(Plant::accelerations(&p, &state, self.acting));
            }
            let t_stop = match self.pending.front() {
                Some(&(t_apply, _)) if t_apply < t_next - 1e-12 => t_apply,
                _ => t_next,
            };
            self.plant.advance(self.acting, t_stop - t_now);
            t_now = t_stop;
            if t_now >= t_next - 1e-12 {
                break;
            }
        }
        self.k += 1;
        let (a1, a2) = a_at_tk.expect("set in the first pass");
        Sample {
            t,
            state,
            a1,
            a2,
            u: applied.applied,
            x1_mes: reading.x1,
            a2_mes: reading.a2,
        }
    }
}

/// Runs one move from rest at its start and records the trace.
pub fn simulate(spec: &SimSpec) -> Result<SimResult, SimError> {
    if !(spec.duration_s.is_finite() && spec.duration_s > 0.0 && spec.duration_s <= 3600.0) {
        return Err(SimError::Invalid {
            key: "duration",
            value: spec.duration_s,
            limit: "finite, > 0 and <= 3600 s",
        });
    }
    let dt = spec.controller.period();
    let plan = Plan::build(&spec.motion, &spec.plant, dt)?;
    let samples = (spec.duration_s / dt).round() as usize + 1;
    let mut trace = Trace::with_capacity(samples);
    let start = spec.motion.start;
    let initial = PlantState {
        x1: start,
        v1: 0.0,
        x2: start,
        v2: 0.0,
    };
    let mut closed_loop = ClosedLoop::new(spec, initial)?;
    for k in 0..samples {
        let r = plan.at(k);
        let reference = Reference {
            x1: r.x1,
            v1: r.v1,
            a1: r.a1,
        };
        let s = closed_loop.step(&reference);
        trace.push(&s, &r);
    }
    Ok(SimResult {
        spec: *spec,
        trace,
        plan_duration_s: plan.t_end,
        plan_peak_force: plan.peak_force,
        saturated_samples: closed_loop.saturated_samples,
        jitter_switching_hz: closed_loop.switching_hz(),
    })
}
