//! The plan the axis plays: the chunks of a plan as they arrive, and its sample at an instant of
//! the sample clock.
//!
//! Owns the fixed storage of one plan (allocated in `new`, reused for every plan) and how much of
//! it has been received; sampling picks the plan's sample of an instant on the sample grid, so
//! deadlines the loop skipped skip plan samples. Nothing here allocates after `new` or reads a
//! clock. It must not validate chunks (the caller passes chunks that passed
//! [`ipc_types::messages::SeqGate::check`]), change the axis's state or emit events: what a plan
//! that ends or runs dry leads to is the state machine's.

use ipc_types::messages::{PlanChunk, PlanMode, RefPoint};

/// A reference at rest at `x` (motor and load), m.
pub(super) fn at_rest(x: f64) -> RefPoint {
    RefPoint {
        x1: x,
        v1: 0.0,
        a1: 0.0,
        x2: x,
    }
}

/// The plan's sample of an instant (see [`PlanBuffer::sample_at`]).
pub(super) struct PlanSample {
    /// Index of the sample, at most the plan's last.
    pub(super) index: usize,
    pub(super) point: RefPoint,
    /// The instant is at or past the plan's last sample: the plan is done.
    pub(super) end: bool,
}

pub(super) struct PlanBuffer {
    points: Box<[RefPoint]>,
    pub(super) plan_id: u32,
    total: usize,
    received: usize,
    pub(super) dt: f64,
    target: f64,
    mode: PlanMode,
    broken: bool,
}

impl PlanBuffer {
    pub(super) fn new(capacity: usize) -> Self {
        Self {
            points: vec![RefPoint::default(); capacity].into_boxed_slice(),
            plan_id: 0,
            total: 0,
            received: 0,
            dt: 0.0,
            target: 0.0,
            mode: PlanMode::Motor,
            broken: false,
        }
    }

    pub(super) fn complete(&self) -> bool {
        self.plan_id != 0 && !self.broken && self.received == self.total
    }

    /// The plan's first sample (index 0).
    pub(super) fn first(&self) -> RefPoint {
        self.points[0]
    }

    /// Takes a validated chunk; a chunk of a new plan must start at index 0.
    pub(super) fn accept(&mut self, c: &PlanChunk) {
        // A new plan, or the same plan sent again from its start.
        if c.plan_id != self.plan_id || c.first_index == 0 {
            self.plan_id = c.plan_id;
            self.total = c.total_len as usize;
            self.received = 0;
            self.dt = c.dt;
            self.target = c.target;
            self.mode = c.mode().unwrap_or(PlanMode::Motor);
            self.broken = self.total > self.points.len();
        }
        let first = c.first_index as usize;
        let n = c.count as usize;
        if self.broken || first != self.received || first + n > self.points.len() {
            self.broken = true;
            return;
        }
        self.points[first..first + n].copy_from_slice(&c.samples[..n]);
        self.received += n;
    }

    /// The sample of the instant `since_ns` after index 0 on a grid of `period_ns` (the nearest
    /// sample, never one before `floor`, the index already played), clamped to the plan's last;
    /// `Err(index)` when that sample has not been received: the plan ran dry at `index`.
    pub(super) fn sample_at(
        &self,
        since_ns: u64,
        period_ns: u64,
        floor: usize,
    ) -> Result<PlanSample, usize> {
        let index = (((since_ns + period_ns / 2) / period_ns) as usize).max(floor);
        let last = self.total.saturating_sub(1);
        if index.min(last) < self.received {
            Ok(PlanSample {
                index: index.min(last),
                point: self.points[index.min(last)],
                end: index >= last,
            })
        } else {
            Err(index)
        }
    }
}
