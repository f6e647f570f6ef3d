//! The paper's work cycle as pure logic: the sequence of moves (out to the target, back to the
//! start, one cycle every `runtime.cycle_period_s`), their plans, the split of a plan into
//! [`PlanChunk`] messages, and the metrics of a played move from the controller's telemetry
//! ([`MoveRecorder`]).
//!
//! It must not do IPC, read clocks or write files: the trajectory process
//! (`crate::process`) feeds it messages and times and publishes what it returns.
//!
//! One schedule for every kind of move ([`WorkCycle`] over a [`CycleMove`]): the supervisor
//! runs a machine's straight path ([`PathParams`], planned by [`plan_path`] as a
//! [`PathPlan`], one chunk stream per axis by [`path_chunk`]), for one axis as for several;
//! the single-axis [`MoveParams`] with [`plan_move`] and [`chunks`] remain for callers that
//! play one axis without a machine (the cross-crate tests' virtual runtime).
//!
//! Rigid axis. It has no load of its own (its plan has x2 = x1), so its record takes the
//! measured motor position as its load position and the motor reference as the load reference:
//! `x2 = x1`, `x2_ref = x1_ref`, whatever the telemetry's truth fields hold. Its "load" metrics
//! (`l_*`, `res_*`, `e2_*`) are therefore those of the rigid mass itself (the residual motion
//! of the axis after its reference ended), and equal the motor ones.
//!
//! Laser metrics. A real installation has no "true" load position: the simulated truth
//! (`Telemetry::x2_true`) exists only because the I/O side simulates the plant. What it does
//! have is the verification laser, which sees the load only inside its window (20 mm by
//! default) around the target. [`LaserMetrics`] is therefore computed from the laser alone,
//! and is what a bench measurement of the residual vibration would report. On a machine each
//! axis's laser metrics come from its own records with `laser_valid` only: an axis without a
//! laser (or whose laser never saw it) has `laser_samples` 0 and `laser_res_amp` null.

use crate::error::PlanError;
use crate::metrics::{self, MoveMetrics, TraceView};
use crate::path::PathPlan;
use crate::plan::{Plan, RefSample};
use ipc_types::config::Config;
use ipc_types::machine::{MachineParams, PathParams};
use ipc_types::messages::{PlanChunk, PlanMode, RefPoint, Telemetry, PLAN_CHUNK_LEN, PLAN_LEN_MAX};
use ipc_types::{MoveMode, MoveParams, PlantParams};
use serde::Serialize;

/// The standard record of NOTES ("4.5 s from the move start"), s.
pub const STANDARD_RECORD_S: f64 = 4.5;

/// Why a work cycle or one of its moves was refused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CycleError {
    /// The planner refused the move; the text is the planner's.
    #[error("{0}")]
    Infeasible(#[from] PlanError),
    /// The plan has more samples than the controller holds.
    #[error("plan of {len} samples exceeds the controller's plan buffer of {limit} samples")]
    TooLong { len: usize, limit: u32 },
    /// The cycle period is not a positive finite time.
    #[error("invalid runtime.cycle_period_s = {value}: must be finite and > 0")]
    InvalidPeriod { value: f64 },
}

/// Plans one move at the controller's sample period `dt` and checks it fits the controller.
pub fn plan_move(m: &MoveParams, plant: &PlantParams, dt: f64) -> Result<Plan, CycleError> {
    let plan = Plan::build(m, plant, dt)?;
    if plan.len() > PLAN_LEN_MAX as usize {
        return Err(CycleError::TooLong {
            len: plan.len(),
            limit: PLAN_LEN_MAX,
        });
    }
    Ok(plan)
}

/// Plans the straight path of `machine` at the controller's sample period `dt` (every axis)
/// and checks it fits the controller.
pub fn plan_path(machine: &MachineParams, dt: f64) -> Result<PathPlan, CycleError> {
    let plan = PathPlan::build(machine, dt)?;
    if plan.len() > PLAN_LEN_MAX as usize {
        return Err(CycleError::TooLong {
            len: plan.len(),
            limit: PLAN_LEN_MAX,
        });
    }
    Ok(plan)
}

/// Number of chunks a plan of `len` samples needs.
pub fn chunk_count(len: usize) -> usize {
    len.div_ceil(PLAN_CHUNK_LEN)
}

/// Chunk `k` of `plan` (samples `k * PLAN_CHUNK_LEN ..`), with sequence number `seq`.
///
/// # Panics
/// If `k >= chunk_count(plan.len())`.
pub fn chunk(plan: &Plan, plan_id: u32, k: usize, seq: u64, t_ns: u64) -> PlanChunk {
    let axis = AxisStream {
        axis: 0,
        dt: plan.dt,
        start: plan.start,
        target: plan.target,
        mode: plan.mode,
        samples: &plan.samples,
    };
    axis.chunk(plan_id, k, seq, t_ns)
}

/// Chunk `k` of axis `axis` of `plan` (samples `k * PLAN_CHUNK_LEN ..` of that axis, the
/// chunk's `axis` field set to it), with sequence number `seq`. Every axis of a path has
/// `plan.len()` samples, so the same `chunk_count`.
///
/// # Panics
/// If `axis >= plan.axis_count()` or `k >= chunk_count(plan.len())`.
pub fn path_chunk(
    plan: &PathPlan,
    axis: usize,
    plan_id: u32,
    k: usize,
    seq: u64,
    t_ns: u64,
) -> PlanChunk {
    let stream = AxisStream {
        axis: u8::try_from(axis).expect("axis index fits a byte"),
        dt: plan.dt,
        start: plan.start[axis],
        target: plan.target[axis],
        mode: plan.modes[axis],
        samples: plan.axis_samples(axis),
    };
    stream.chunk(plan_id, k, seq, t_ns)
}

/// One axis's samples as the controller receives them.
struct AxisStream<'a> {
    axis: u8,
    dt: f64,
    start: f64,
    target: f64,
    mode: MoveMode,
    samples: &'a [RefSample],
}

impl AxisStream<'_> {
    fn chunk(&self, plan_id: u32, k: usize, seq: u64, t_ns: u64) -> PlanChunk {
        let len = self.samples.len();
        let first = k * PLAN_CHUNK_LEN;
        assert!(first < len, "chunk {k} of a plan of {len} samples");
        let end = (first + PLAN_CHUNK_LEN).min(len);
        let mut c = PlanChunk {
            seq,
            t_ns,
            dt: self.dt,
            start: self.start,
            target: self.target,
            plan_id,
            first_index: first as u32,
            count: (end - first) as u32,
            total_len: len as u32,
            mode: PlanMode::from(self.mode) as u8,
            last: u8::from(end == len),
            axis: self.axis,
            ..PlanChunk::default()
        };
        for (dst, s) in c.samples.iter_mut().zip(&self.samples[first..end]) {
            *dst = RefPoint {
                x1: s.x1,
                v1: s.v1,
                a1: s.a1,
                x2: s.x2,
            };
        }
        c
    }
}

/// Every chunk of `plan` in order, with sequence numbers `first_seq, first_seq + 1, ...`.
pub fn chunks(
    plan: &Plan,
    plan_id: u32,
    first_seq: u64,
    t_ns: u64,
) -> impl Iterator<Item = PlanChunk> + '_ {
    (0..chunk_count(plan.len())).map(move |k| chunk(plan, plan_id, k, first_seq + k as u64, t_ns))
}

/// A move a work cycle runs out and back.
pub trait CycleMove: Clone {
    /// The same move from its target back to its start.
    fn reversed(&self) -> Self;
}

impl CycleMove for MoveParams {
    fn reversed(&self) -> Self {
        MoveParams {
            start: self.target,
            target: self.start,
            ..*self
        }
    }
}

/// A machine's straight path: back along the same line, with the same limits and profile.
impl CycleMove for PathParams {
    fn reversed(&self) -> Self {
        PathParams {
            start: self.target.clone(),
            target: self.start.clone(),
            ..self.clone()
        }
    }
}

/// Which half of a work cycle a move is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Direction {
    /// `move.start -> move.target`, at the cycle's start.
    Out,
    /// `move.target -> move.start`, half a period later.
    Back,
    /// From where the axes hold to `move.start`, before the first cycle of a run that did not
    /// begin there (not part of the cycle).
    Approach,
}

impl Direction {
    /// Move `index` (from 0) of a work cycle: even out, odd back.
    pub fn of(index: u64) -> Self {
        match index % 2 {
            0 => Direction::Out,
            _ => Direction::Back,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Direction::Out => "out",
            Direction::Back => "back",
            Direction::Approach => "approach",
        }
    }
}

/// One move of the sequence, with when it is due.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScheduledMove<M = MoveParams> {
    /// Move number from 0.
    pub index: u64,
    /// Work cycle number from 0 (`index / 2`).
    pub cycle: u64,
    pub direction: Direction,
    pub params: M,
    /// Start time after the cycle origin, s.
    pub offset_s: f64,
}

/// The work cycle: move out at `k P`, back at `k P + P / 2`, for `cycles` cycles (0: until
/// stopped). `M` is what a move is: one axis's [`MoveParams`] or a machine's [`PathParams`].
#[derive(Debug, Clone, PartialEq)]
pub struct WorkCycle<M = MoveParams> {
    out: M,
    back: M,
    cycles: u32,
    period_s: f64,
    issued: u64,
}

impl WorkCycle<MoveParams> {
    /// The configured move and period, with `cycles` cycles.
    pub fn from_config(cfg: &Config, cycles: u32) -> Result<Self, CycleError> {
        Self::new(cfg.motion.params(), cycles, cfg.runtime.cycle_period_s)
    }

    /// Plans move `index` (see [`plan_move`]); an infeasible move is refused with the
    /// planner's error text.
    pub fn plan(&self, index: u64, plant: &PlantParams, dt: f64) -> Result<Plan, CycleError> {
        plan_move(&self.params(index), plant, dt)
    }
}

impl WorkCycle<PathParams> {
    /// Plans move `index` for every axis of `machine` (its axes; its own path is not used),
    /// see [`plan_path`].
    pub fn plan_path(
        &self,
        index: u64,
        machine: &MachineParams,
        dt: f64,
    ) -> Result<PathPlan, CycleError> {
        let m = MachineParams {
            axes: machine.axes.clone(),
            path: self.params(index),
        };
        plan_path(&m, dt)
    }
}

impl<M: CycleMove> WorkCycle<M> {
    /// `out` is the outbound move (its start and target); the return move swaps them.
    pub fn new(out: M, cycles: u32, period_s: f64) -> Result<Self, CycleError> {
        if !(period_s.is_finite() && period_s > 0.0) {
            return Err(CycleError::InvalidPeriod { value: period_s });
        }
        Ok(Self {
            back: out.reversed(),
            out,
            cycles,
            period_s,
            issued: 0,
        })
    }

    pub fn period_s(&self) -> f64 {
        self.period_s
    }

    /// Cycles asked for (0: unbounded).
    pub fn cycles(&self) -> u32 {
        self.cycles
    }

    /// Moves the sequence holds (`None`: unbounded).
    pub fn total_moves(&self) -> Option<u64> {
        (self.cycles > 0).then(|| 2 * self.cycles as u64)
    }

    /// Moves handed out so far.
    pub fn moves_issued(&self) -> u64 {
        self.issued
    }

    /// The parameters of move `index`, whether or not it is in the sequence.
    pub fn params(&self, index: u64) -> M {
        if Direction::of(index) == Direction::Back {
            self.back.clone()
        } else {
            self.out.clone()
        }
    }

    /// Start of move `index` after the cycle origin, s: `(index / 2) P + (index % 2) P / 2`.
    pub fn offset_s(&self, index: u64) -> f64 {
        (index / 2) as f64 * self.period_s + (index % 2) as f64 * 0.5 * self.period_s
    }

    /// [`offset_s`](Self::offset_s) in whole nanoseconds (rounded).
    pub fn offset_ns(&self, index: u64) -> u64 {
        (self.offset_s(index) * 1e9).round() as u64
    }

    /// Move `index` with its schedule.
    pub fn scheduled(&self, index: u64) -> ScheduledMove<M> {
        ScheduledMove {
            index,
            cycle: index / 2,
            direction: Direction::of(index),
            params: self.params(index),
            offset_s: self.offset_s(index),
        }
    }

    /// The next move with its schedule; `None` once the cycles are done.
    pub fn next_scheduled(&mut self) -> Option<ScheduledMove<M>> {
        if self.total_moves().is_some_and(|n| self.issued >= n) {
            return None;
        }
        let m = self.scheduled(self.issued);
        self.issued += 1;
        Some(m)
    }

    /// The next move; `None` once the cycles are done.
    pub fn next_move(&mut self) -> Option<M> {
        self.next_scheduled().map(|m| m.params)
    }
}

/// Metrics from the verification laser alone.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, serde::Deserialize)]
pub struct LaserMetrics {
    /// max |laser - target| over the valid laser samples at t >= t_ref_end, m; null without any.
    pub laser_res_amp: Option<f64>,
    /// Valid laser samples at t >= t_ref_end (the ones `laser_res_amp` is taken over).
    pub laser_samples: usize,
}

/// The loop's timing over one move's record: what explains a force peak the plan does not.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, serde::Deserialize)]
pub struct MoveTiming {
    /// Largest loop latency the jitter budget checked, s (a controller or I/O stall reads as
    /// about its length).
    pub loop_latency_max_s: f64,
    /// Latest controller wake-up, s.
    pub wake_latency_max_s: f64,
    /// Control periods skipped within the record (telemetry cycles that never ran).
    pub missed_periods: u64,
}

/// Everything computed from one move's record.
#[derive(Debug, Clone, PartialEq)]
pub struct MoveReport {
    pub metrics: MoveMetrics,
    pub laser: LaserMetrics,
    pub timing: MoveTiming,
    /// Telemetry records in the record.
    pub samples: usize,
    /// The modal masses from the record (the drift watch).
    pub masses: MassEstimate,
}

/// The drift watch's estimate of a move's modal masses.
#[derive(Debug, Clone, PartialEq)]
pub enum MassEstimate {
    /// Not asked for (a rigid axis, or [`MoveRecorder::watch_masses`] not called).
    NotWatched,
    Fit(crate::identify::MassFit),
    /// The record could not give one (too short, not excited, a gap in every stretch).
    Failed(crate::identify::IdentifyError),
}

/// The drift watch's columns' moving average, samples (15 ms at 1 kHz: the twice-differenced
/// encoder's quantisation noise; `tests/offline_identify.rs`).
pub const MASS_SMOOTH: usize = 15;
/// Consecutive records whose sample instants are this close to one period apart (relative)
/// form one stretch of the kernel; a lost record or a stalled sample starts a new stretch.
pub const MASS_SAMPLE_TOLERANCE: f64 = 0.1;

/// The metrics as a JSON object with the NOTES key names (`m_settle_0.2`, ...); null where a
/// metric is undefined.
pub fn metrics_json(m: &MoveMetrics) -> serde_json::Map<String, serde_json::Value> {
    m.entries()
        .into_iter()
        .map(|(k, v)| {
            (
                k,
                v.map_or(serde_json::Value::Null, serde_json::Value::from),
            )
        })
        .collect()
}

/// What [`MoveRecorder::push`] did with a record.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pushed {
    /// Not part of this move (before its start, a repeat, or after the record closed).
    Ignored,
    /// Added to the record.
    Recorded,
    /// The record is complete (length reached or the next move started); this record was not
    /// added unless it filled the last slot.
    Closed,
}

/// Collects the telemetry of one move, from its start until the next move starts or the record
/// length is reached, and computes its metrics.
///
/// The move starts at the first record of plan `plan_id`; its time origin is that record's
/// cycle minus its `plan_index` (so a record lost before it does not shift the origin), and a
/// record's time is `(cycle - origin) dt`: the controller's sample grid, not the jittery
/// `t_ns` of publication. `x2` is `x2_true` where `truth_valid`, else NaN (never inside a band);
/// the laser is kept only where `laser_valid`. It takes only the records of its axis
/// (`Telemetry::axis`); a rigid axis's record has x2 = x1 and x2_ref = x1_ref (module doc).
#[derive(Debug, Clone)]
pub struct MoveRecorder {
    plan_id: u32,
    axis: u8,
    rigid: bool,
    target: f64,
    dt: f64,
    capacity: usize,
    origin_cycle: Option<u64>,
    start_t_ns: Option<u64>,
    last_cycle: Option<u64>,
    closed: bool,
    t: Vec<f64>,
    x1: Vec<f64>,
    x2: Vec<f64>,
    x1_ref: Vec<f64>,
    x2_ref: Vec<f64>,
    u: Vec<f64>,
    a1_ref: Vec<f64>,
    laser: Vec<f64>,
    a2: Vec<f64>,
    sample_ns: Vec<u64>,
    e2e_ns: Vec<u64>,
    /// The axis was controlling normally (moving or holding): the commanded force is the one
    /// applied, a period after its sample. A stop ramps and ends with the power stage off, and a
    /// degraded axis is answering late frames or commands: not used.
    controlling: Vec<bool>,
    /// The accelerometer's delay, samples, when the drift watch estimates the masses.
    mass_watch: Option<usize>,
    timing: MoveTiming,
}

impl MoveRecorder {
    /// A record of at most `record_s` seconds of plan `plan_id` towards `target`, sampled at
    /// `dt`, of axis 0 (a single flexible axis).
    pub fn new(plan_id: u32, target: f64, dt: f64, record_s: f64) -> Self {
        Self::for_axis(plan_id, 0, false, target, dt, record_s)
    }

    /// As [`MoveRecorder::new`], of machine axis `axis`; `rigid` for an axis without a load of
    /// its own.
    pub fn for_axis(
        plan_id: u32,
        axis: u8,
        rigid: bool,
        target: f64,
        dt: f64,
        record_s: f64,
    ) -> Self {
        let capacity = ((record_s / dt).round().max(1.0)) as usize;
        let v = || Vec::with_capacity(capacity);
        Self {
            plan_id,
            axis,
            rigid,
            target,
            dt,
            capacity,
            origin_cycle: None,
            start_t_ns: None,
            last_cycle: None,
            closed: false,
            t: v(),
            x1: v(),
            x2: v(),
            x1_ref: v(),
            x2_ref: v(),
            u: v(),
            a1_ref: v(),
            laser: v(),
            a2: v(),
            sample_ns: Vec::with_capacity(capacity),
            e2e_ns: Vec::with_capacity(capacity),
            controlling: Vec::with_capacity(capacity),
            mass_watch: None,
            timing: MoveTiming::default(),
        }
    }

    /// Also estimates the modal masses from the record ([`MoveReport::masses`]), with the
    /// accelerometer `accel_delay` samples late. Ignored for a rigid axis.
    pub fn watch_masses(mut self, accel_delay: usize) -> Self {
        if !self.rigid {
            self.mass_watch = Some(accel_delay);
        }
        self
    }

    pub fn plan_id(&self) -> u32 {
        self.plan_id
    }

    /// The machine axis recorded.
    pub fn axis(&self) -> u8 {
        self.axis
    }

    /// Most records kept.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Records kept so far.
    pub fn len(&self) -> usize {
        self.t.len()
    }

    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }

    pub fn is_closed(&self) -> bool {
        self.closed
    }

    /// CLOCK_MONOTONIC ns of the move start (the start record's `t_ns`, moved back by its
    /// `plan_index` periods); `None` before the plan was seen.
    pub fn start_t_ns(&self) -> Option<u64> {
        self.start_t_ns
    }

    /// Ends the record now (run stopped, process ending).
    pub fn close(&mut self) {
        self.closed = true;
    }

    /// Offers one validated telemetry record.
    pub fn push(&mut self, rec: &Telemetry) -> Pushed {
        if self.closed || rec.axis != self.axis {
            return Pushed::Ignored;
        }
        let origin = match self.origin_cycle {
            Some(o) => o,
            None if rec.plan_id == self.plan_id => {
                let o = rec.cycle.saturating_sub(rec.plan_index as u64);
                let back_ns = (rec.plan_index as f64 * self.dt * 1e9).round() as u64;
                self.origin_cycle = Some(o);
                self.start_t_ns = Some(rec.t_ns.saturating_sub(back_ns));
                o
            }
            None => return Pushed::Ignored,
        };
        if rec.plan_id != 0 && rec.plan_id != self.plan_id {
            self.closed = true;
            return Pushed::Closed;
        }
        if rec.cycle < origin || self.last_cycle.is_some_and(|c| rec.cycle <= c) {
            return Pushed::Ignored;
        }
        let k = rec.cycle - origin;
        if k >= self.capacity as u64 {
            self.closed = true;
            return Pushed::Closed;
        }
        if let Some(c) = self.last_cycle {
            self.timing.missed_periods += rec.cycle - c - 1;
        }
        let tm = &mut self.timing;
        tm.loop_latency_max_s = tm.loop_latency_max_s.max(rec.loop_latency_ns as f64 * 1e-9);
        tm.wake_latency_max_s = tm.wake_latency_max_s.max(rec.wake_latency_ns as f64 * 1e-9);
        self.last_cycle = Some(rec.cycle);
        self.t.push(k as f64 * self.dt);
        self.x1.push(rec.x1);
        self.x2.push(if self.rigid {
            rec.x1
        } else if rec.truth_valid == 1 {
            rec.x2_true
        } else {
            f64::NAN
        });
        self.x1_ref.push(rec.x1_ref);
        self.x2_ref
            .push(if self.rigid { rec.x1_ref } else { rec.x2_ref });
        self.u.push(rec.u);
        self.a1_ref.push(rec.a1_ref);
        self.laser.push(if rec.laser_valid == 1 {
            rec.laser
        } else {
            f64::NAN
        });
        self.a2.push(rec.a2);
        self.sample_ns.push(rec.sample_ns);
        self.e2e_ns.push(rec.e2e_ns);
        self.controlling.push(matches!(
            ipc_types::messages::AxisState::from_code("axis_state", rec.axis_state),
            Ok(ipc_types::messages::AxisState::Moving | ipc_types::messages::AxisState::Holding)
        ));
        if k + 1 >= self.capacity as u64 {
            self.closed = true;
            return Pushed::Closed;
        }
        Pushed::Recorded
    }

    /// The metrics of what was recorded (all null for an empty record).
    pub fn report(&self) -> MoveReport {
        let view = TraceView {
            t: &self.t,
            x1: &self.x1,
            x2: &self.x2,
            x1_ref: &self.x1_ref,
            x2_ref: &self.x2_ref,
            u: &self.u,
            a1_ref: &self.a1_ref,
        };
        let m = metrics::compute(&view, self.target, 0.0);
        let laser = laser_metrics(&self.t, &self.laser, self.target, m.t_ref_end);
        MoveReport {
            metrics: m,
            laser,
            timing: self.timing,
            samples: self.len(),
            masses: self.masses(),
        }
    }

    /// Least squares of the centre-of-gravity balance over the record's regular stretches
    /// (consecutive cycles, sample instants one period apart, the axis moving or holding, the
    /// drive's end-to-end latency within half a period of its median), the force delayed by
    /// that median.
    fn masses(&self) -> MassEstimate {
        use crate::identify::{balance_columns_sampled, fit_masses, BalanceColumns, Sampling};
        let Some(accel_delay) = self.mass_watch else {
            return MassEstimate::NotWatched;
        };
        let mut e2e: Vec<u64> = self.e2e_ns.iter().copied().filter(|&e| e > 0).collect();
        e2e.sort_unstable();
        let force_delay_s = e2e.get(e2e.len() / 2).map_or(0.0, |&e| e as f64 * 1e-9);
        let sampling = Sampling {
            dt: self.dt,
            smooth: MASS_SMOOTH,
            accel_delay,
            force_delay_s,
        };
        let dt_ns = self.dt * 1e9;
        // A force applied later or earlier than the median (a late frame, a held command) is
        // not where the kernel puts it.
        let aligned =
            |i: usize| (self.e2e_ns[i] as f64 * 1e-9 - force_delay_s).abs() <= 0.5 * self.dt;
        let regular = |i: usize| {
            if !(self.controlling[i] && self.controlling[i - 1] && aligned(i) && aligned(i - 1)) {
                return false;
            }
            let step_k = ((self.t[i] - self.t[i - 1]) / self.dt).round();
            let step_ns = self.sample_ns[i] as f64 - self.sample_ns[i - 1] as f64;
            step_k == 1.0 && (step_ns - dt_ns).abs() <= MASS_SAMPLE_TOLERANCE * dt_ns
        };
        let min_stretch = 4 * MASS_SMOOTH;
        let mut columns = BalanceColumns::default();
        let mut first_error = None;
        let mut start = 0;
        for end in 1..=self.t.len() {
            if end < self.t.len() && regular(end) {
                continue;
            }
            if end - start >= min_stretch && self.controlling[start] && aligned(start) {
                let r = start..end;
                match balance_columns_sampled(
                    &self.x1[r.clone()],
                    &self.a2[r.clone()],
                    &self.u[r],
                    &sampling,
                ) {
                    Ok(c) => columns.append(c),
                    Err(e) => {
                        first_error.get_or_insert(e);
                    }
                }
            }
            start = end;
        }
        match fit_masses(&columns, MASS_SMOOTH) {
            Ok(f) => MassEstimate::Fit(f),
            Err(e) => MassEstimate::Failed(first_error.unwrap_or(e)),
        }
    }
}

/// Laser metrics over samples at `t >= t_ref_end` (none if `t_ref_end` is `None`); NaN marks
/// an invalid laser sample.
pub fn laser_metrics(
    t: &[f64],
    laser: &[f64],
    target: f64,
    t_ref_end: Option<f64>,
) -> LaserMetrics {
    let Some(tr) = t_ref_end else {
        return LaserMetrics::default();
    };
    let mut out = LaserMetrics::default();
    for (_, &l) in t
        .iter()
        .zip(laser)
        .filter(|&(&ti, &l)| ti >= tr - 1e-9 && !l.is_nan())
    {
        let d = (l - target).abs();
        out.laser_res_amp = Some(out.laser_res_amp.map_or(d, |m: f64| m.max(d)));
        out.laser_samples += 1;
    }
    out
}
