//! `AxisController`'s cycle must not allocate: a counting global allocator over more than
//! 100 000 cycles of a realistic sequence (a frame every cycle, a 2000-sample plan re-sent and
//! played back and forth, budget checks every cycle, rejected frames, a degradation and its
//! reset, a controlled stop and its reset).
//!
//! Only the measuring thread counts, whatever other threads of the harness do.

use flexaxis_controller::axis::{AxisConfig, AxisController, CycleTiming};
use flexaxis_controller::budget::BudgetLimits;
use flexaxis_rt::alloc_count::{count, CountingAllocator};
use ipc_types::messages::{
    AxisState, ControlRequest, ControlRequestKind, DriveCommand, DriveStatus, EventKind, Limits,
    PlanChunk, RefPoint, SensorFrame, PLAN_CHUNK_LEN,
};
use ipc_types::{ControllerParams, LawKind, PlantParams, SensorParams};
use std::hint::black_box;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

const TS: u64 = 1_000_000;
const T0: u64 = 1_000_000_000;
const PLAN_LEN: usize = 2000;
const HOLD_CYCLES: u64 = 150;
const MOVES: usize = 48;
const A: f64 = 0.1;
const B: f64 = 0.3;

fn config() -> AxisConfig {
    let plant = PlantParams::default();
    AxisConfig {
        controller: ControllerParams::default(),
        sensors: SensorParams::default(),
        limits: Limits::from_plant(&plant),
        budget: BudgetLimits::from_margins(Some(2.7e-3), Some(13e-3), 2.0),
        stop_decel: 4.0,
        sensor_stale_ns: 2_000_000,
        max_stale_cycles: 5,
        plan_capacity: 20_000,
    }
}

/// Cubic rest-to-rest ramp from `x0` to `x1` over `PLAN_LEN` samples 1 ms apart.
fn ramp(x0: f64, x1: f64) -> Vec<RefPoint> {
    let tt = (PLAN_LEN - 1) as f64 * 1e-3;
    let d = x1 - x0;
    (0..PLAN_LEN)
        .map(|i| {
            let s = i as f64 * 1e-3 / tt;
            let x = x0 + d * (3.0 * s * s - 2.0 * s * s * s);
            RefPoint {
                x1: x,
                v1: d * 6.0 * s * (1.0 - s) / tt,
                a1: d * (6.0 - 12.0 * s) / (tt * tt),
                x2: x,
            }
        })
        .collect()
}

/// The chunks of a plan, `seq` left 0 (set when sent).
fn chunks(plan_id: u32, points: &[RefPoint]) -> Vec<PlanChunk> {
    let total = points.len();
    points
        .chunks(PLAN_CHUNK_LEN)
        .enumerate()
        .map(|(i, part)| {
            let first = i * PLAN_CHUNK_LEN;
            let mut c = PlanChunk {
                dt: 1e-3,
                start: points[0].x1,
                target: points[total - 1].x1,
                plan_id,
                first_index: first as u32,
                count: part.len() as u32,
                total_len: total as u32,
                last: u8::from(first + part.len() == total),
                ..PlanChunk::default()
            };
            c.samples[..part.len()].copy_from_slice(part);
            c
        })
        .collect()
}

/// What the scenario did, counted without allocating.
#[derive(Debug, Default, Clone, Copy)]
struct Tally {
    cycles: u64,
    commands: u64,
    plans_started: u64,
    plans_completed: u64,
    degraded: u64,
    stops: u64,
    resets: u64,
    rejected_frames: u64,
    refused: u64,
}

/// The simulated peers: an axis that follows the reference exactly, a drive that echoes the
/// commands, a trajectory side that sends plans and requests.
struct Scenario {
    ax: AxisController,
    k: u64,
    frame_seq: u64,
    chunk_seq: u64,
    request_seq: u64,
    applying: DriveCommand,
    x: f64,
    v: f64,
    a: f64,
    previous_woke: u64,
    tally: Tally,
}

impl Scenario {
    fn frame(&mut self) -> SensorFrame {
        self.frame_seq += 1;
        let mut f = SensorFrame {
            seq: self.frame_seq,
            t_ns: T0 + self.k * TS,
            x1: self.x,
            v1: self.v,
            a2: self.a,
            drive_status: DriveStatus::ENABLED,
            ..SensorFrame::default()
        };
        f.set_flags(true, false, false);
        if self.applying.seq != 0 {
            f.last_cmd_seq = self.applying.seq;
            f.last_cmd_t_ns = self.applying.t_ns;
            f.last_cmd_applied_ns = self.applying.t_ns + 50_000;
        }
        f
    }

    /// One cycle: an optional bad frame first, the good frame, the chunks, the request.
    fn cycle(
        &mut self,
        bad_frame: bool,
        chunks: &[PlanChunk],
        request: Option<ControlRequestKind>,
        age_ns: u64,
    ) -> AxisState {
        let t = T0 + self.k * TS;
        let now = t + age_ns;
        self.ax.begin_cycle(now);
        if bad_frame {
            let mut f = self.frame();
            f.a2 = f64::NAN;
            self.ax.on_frame(&f);
        }
        let f = self.frame();
        self.ax.on_frame(&f);
        for c in chunks {
            self.chunk_seq += 1;
            let mut c = *c;
            c.seq = self.chunk_seq;
            self.ax.on_chunk(&c);
        }
        if let Some(kind) = request {
            self.request_seq += 1;
            let q = ControlRequest::new(self.request_seq, t, 1000 + self.request_seq, kind);
            self.ax.on_request(&q);
        }
        let timing = CycleTiming {
            sample_ns: t,
            scheduled_ns: t,
            woke_ns: now,
            missed: 0,
            previous_woke_ns: self.previous_woke,
            now_ns: now,
        };
        let out = self.ax.cycle(&timing);
        self.tally.cycles += 1;
        for e in out.events {
            match e.kind() {
                Ok(EventKind::PlanStarted) => self.tally.plans_started += 1,
                Ok(EventKind::PlanCompleted) => self.tally.plans_completed += 1,
                Ok(EventKind::Degraded) => self.tally.degraded += 1,
                Ok(EventKind::ControlledStop) => self.tally.stops += 1,
                Ok(EventKind::Reset) => self.tally.resets += 1,
                Ok(EventKind::SensorRejected) => self.tally.rejected_frames += 1,
                Ok(EventKind::RequestRefused) => self.tally.refused += 1,
                _ => {}
            }
        }
        if let Some(c) = out.command {
            self.tally.commands += 1;
            self.applying = c;
        }
        // The axis follows the reference exactly.
        let tel = out.telemetry;
        self.x = tel.x1_ref;
        self.v = tel.v1_ref;
        self.a = tel.a1_ref;
        black_box(&tel);
        self.previous_woke = now;
        self.k += 1;
        self.ax.state()
    }

    /// Holds for `HOLD_CYCLES` with chunks of the next plan sent 4 per cycle, some rejected
    /// frames, and on `degrade` a late frame followed by a Reset.
    fn hold_and_load(&mut self, plan: &[PlanChunk], degrade: bool) {
        let mut sent = 0;
        for i in 0..HOLD_CYCLES {
            let n = (plan.len() - sent).min(4);
            let part = &plan[sent..sent + n];
            sent += n;
            let late = degrade && i == 60;
            let request = (degrade && i == 62).then_some(ControlRequestKind::Reset);
            let state = self.cycle(
                i % 37 == 5,
                part,
                request,
                if late { 1_500_000 } else { 100_000 },
            );
            assert_eq!(state, AxisState::Holding);
        }
        assert_eq!(sent, plan.len());
    }

    /// Starts `plan_id` and runs it to completion; on `stop` stops it midway, resets, and
    /// leaves the axis where it stopped.
    fn play(&mut self, plan_id: u32, stop: bool) {
        let state = self.cycle(
            false,
            &[],
            Some(ControlRequestKind::StartPlan { plan_id }),
            100_000,
        );
        assert_eq!(state, AxisState::Moving);
        let mut n = 1;
        loop {
            let request = (stop && n == PLAN_LEN / 2).then_some(ControlRequestKind::Stop);
            match self.cycle(n % 101 == 7, &[], request, 100_000) {
                AxisState::Moving | AxisState::Stopping => {}
                AxisState::Holding => break,
                AxisState::Stopped => {
                    let s = self.cycle(false, &[], Some(ControlRequestKind::Reset), 100_000);
                    assert_eq!(s, AxisState::Holding);
                    break;
                }
                other => panic!("unexpected {other:?} at {n}"),
            }
            n += 1;
            assert!(n < 3 * PLAN_LEN);
        }
    }
}

#[test]
fn a_hundred_thousand_cycles_of_moves_faults_and_resets_do_not_allocate() {
    let (boxed, _) = count(|| black_box(Box::new(7u64)));
    assert!(boxed >= 1, "the counter sees a Box");

    let forward = chunks(1, &ramp(A, B));
    let backward = chunks(2, &ramp(B, A));
    let mut s = Scenario {
        ax: AxisController::new(config()),
        k: 0,
        frame_seq: 0,
        chunk_seq: 0,
        request_seq: 0,
        applying: DriveCommand::default(),
        x: A,
        v: 0.0,
        a: 0.0,
        previous_woke: 0,
        tally: Tally::default(),
    };
    // Warm-up: enable, one full move each way.
    s.cycle(false, &[], Some(ControlRequestKind::Enable), 100_000);
    s.hold_and_load(&forward, false);
    s.play(1, false);
    s.hold_and_load(&backward, false);
    s.play(2, false);
    assert_eq!(s.tally.plans_completed, 2);
    let warm = s.tally;

    let (allocations, ()) = count(|| {
        for m in 0..MOVES {
            let (plan, id) = if m % 2 == 0 {
                (&forward, 1)
            } else {
                (&backward, 2)
            };
            s.hold_and_load(plan, m % 8 == 3);
            // A stop midway leaves the axis off the plan's end: the rest of the run would
            // start far from the plans, so it is the last move.
            s.play(id, m == MOVES - 1);
        }
    });
    let t = s.tally;
    let cycles = t.cycles - warm.cycles;
    assert!(cycles >= 100_000, "{cycles} cycles");
    assert_eq!(
        allocations, 0,
        "{allocations} allocations in {cycles} cycles"
    );

    // The scenario did what it says.
    assert_eq!(t.plans_started - warm.plans_started, MOVES as u64);
    assert_eq!(t.plans_completed - warm.plans_completed, MOVES as u64 - 1);
    assert_eq!(t.degraded, (MOVES / 8) as u64);
    assert!(
        t.resets > t.degraded,
        "a reset after each degradation and the stop"
    );
    assert_eq!(t.stops, 1);
    assert!(t.rejected_frames > 1000, "{}", t.rejected_frames);
    assert_eq!(t.refused, 0);
    assert_eq!(t.commands, t.cycles, "a fresh frame every cycle");
    assert_eq!(s.ax.law(), LawKind::Accfb);
}
