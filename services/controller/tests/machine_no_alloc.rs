//! `MachineController`'s cycle must not allocate: a counting global allocator over 30 000
//! cycles of the paper's three-axis robot (a sample of every axis each cycle, a plan per axis
//! started together, a budget stop of Y that stops the machine along the path, its reset, a
//! refused start, a frame with a bad slot, a chunk for no axis).
//!
//! Only the measuring thread counts, whatever other threads of the harness do.

use flexaxis_controller::axis::CycleTiming;
use flexaxis_controller::budget::BudgetLimits;
use flexaxis_controller::machine::MachineController;
use flexaxis_rt::alloc_count::{count, CountingAllocator};
use ipc_types::machine_config::MachineConfig;
use ipc_types::messages::{
    AxisState, ControlRequest, ControlRequestKind, DriveStatus, MachineFrame, PlanChunk, RefPoint,
    SensorFrame, PLAN_CHUNK_LEN,
};
use ipc_types::run::RunDescription;
use std::hint::black_box;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

const TS: u64 = 1_000_000;
const T0: u64 = 1_000_000_000;
const PLAN_LEN: usize = 1500;

fn ramp(a: f64, b: f64) -> Vec<RefPoint> {
    let tt = (PLAN_LEN - 1) as f64 * 1e-3;
    let d = b - a;
    (0..PLAN_LEN)
        .map(|i| {
            let s = i as f64 * 1e-3 / tt;
            let x = a + d * (3.0 * s * s - 2.0 * s * s * s);
            RefPoint {
                x1: x,
                v1: d * 6.0 * s * (1.0 - s) / tt,
                a1: d * (6.0 - 12.0 * s) / (tt * tt),
                x2: x,
            }
        })
        .collect()
}

#[test]
fn the_machine_cycle_does_not_allocate() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../launch/robot.toml");
    let cfg = MachineConfig::load(std::path::Path::new(path)).unwrap();
    let run = RunDescription::new(
        &cfg,
        &[BudgetLimits::from_margins(Some(2.7e-3), Some(13e-3), 2.0); 3],
    )
    .unwrap();
    let mut m = MachineController::from_run(&run);
    let start = run.machine.path.start.clone();
    let target = run.machine.path.target.clone();
    // Everything the loop will receive, built before counting.
    let mut chunk_seq = 0;
    let mut plans: Vec<Vec<PlanChunk>> = Vec::new();
    for (plan_id, (a, b)) in [(1u32, (&start, &target)), (2, (&target, &start))] {
        let mut chunks = Vec::new();
        for i in 0..3 {
            let points = ramp(a[i], b[i]);
            for (j, part) in points.chunks(PLAN_CHUNK_LEN).enumerate() {
                chunk_seq += 1;
                let first = j * PLAN_CHUNK_LEN;
                let mut c = PlanChunk {
                    seq: chunk_seq,
                    t_ns: T0,
                    dt: 1e-3,
                    start: a[i],
                    target: b[i],
                    plan_id,
                    first_index: first as u32,
                    count: part.len() as u32,
                    total_len: PLAN_LEN as u32,
                    last: u8::from(first + part.len() == PLAN_LEN),
                    axis: i as u8,
                    ..PlanChunk::default()
                };
                c.samples[..part.len()].copy_from_slice(part);
                chunks.push(c);
            }
        }
        plans.push(chunks);
    }
    let mut x = start.clone();
    let mut request_seq = 0;
    let mut request = |kind| {
        request_seq += 1;
        ControlRequest::new(request_seq, T0, request_seq, kind)
    };
    let requests = [
        request(ControlRequestKind::Enable),
        request(ControlRequestKind::StartPlan { plan_id: 1 }),
        request(ControlRequestKind::Reset),
        request(ControlRequestKind::StartPlan { plan_id: 2 }),
    ];
    let stray = PlanChunk {
        axis: 7,
        ..plans[0][0]
    };
    let (allocations, stopped) = count(|| {
        let mut stopped = 0u32;
        for k in 0..30_000u64 {
            let t = T0 + k * TS;
            let mut f = MachineFrame::empty(k + 1, t);
            for (i, &xi) in x.iter().enumerate() {
                let mut s = SensorFrame {
                    seq: k + 1,
                    t_ns: t,
                    x1: xi,
                    drive_status: DriveStatus::ENABLED,
                    held_cmd_age_ns: if k == 600 && i == 1 { 20_000_000 } else { 0 },
                    ..SensorFrame::default()
                };
                s.set_flags(true, false, false);
                if k == 9_000 && i == 2 {
                    s.x1 = f64::NAN;
                }
                f.axes[i] = s;
            }
            f.axis_count = 3;
            m.begin_cycle(t + 100_000);
            m.on_frame(&f);
            match k {
                10 => plans[0].iter().for_each(|c| m.on_chunk(c)),
                11 => m.on_request(&requests[0]),
                12 => m.on_request(&requests[1]),
                5_000 => m.on_request(&requests[2]),
                5_001 => plans[1].iter().for_each(|c| m.on_chunk(c)),
                5_002 => m.on_request(&requests[3]),
                9_001 => m.on_chunk(&stray),
                _ => {}
            }
            let out = m.cycle(&CycleTiming {
                sample_ns: t,
                scheduled_ns: t,
                woke_ns: t + 100_000,
                missed: 0,
                previous_woke_ns: t + 100_000 - TS,
                now_ns: t + 100_000,
            });
            for (xi, tel) in x.iter_mut().zip(out.telemetry) {
                if tel.fresh == 1 {
                    *xi = tel.x1_ref;
                }
            }
            black_box(out.command);
            if out.telemetry[0].axis_state == AxisState::Stopped.code() {
                stopped += 1;
            }
        }
        stopped
    });
    assert_eq!(allocations, 0, "the machine's cycle allocated");
    // The sequence did what it says: Y's breach stopped the moving machine on the path, the
    // reset made it hold there, and the plan back (from the target) was refused.
    assert!(stopped > 0, "the machine never stopped");
    assert!(x[0] > 0.01 && x[0] < 0.89, "stopped on the way: {x:?}");
    assert_eq!(m.counters().machine_stops, 1);
    assert_eq!(m.counters().chunks_rejected, 1);
    assert_eq!(m.counters().frames_rejected, 1);
    assert!(m.axes().iter().all(|a| a.state() == AxisState::Holding));
}
