//! The machine's one loop (`machine.rs`) driven cycle by cycle with synthetic frames of the
//! paper's robot (X flexible, Y rigid PI, Z rigid holding): a sample is taken by every axis or
//! none, a plan starts on every axis or none, requests are answered once, and a stop of one
//! axis stops every axis along the path, all reaching standstill at the same instant on the
//! straight line.

use flexaxis_controller::axis::CycleTiming;
use flexaxis_controller::budget::BudgetLimits;
use flexaxis_controller::machine::MachineController;
use ipc_types::machine_config::MachineConfig;
use ipc_types::messages::{
    AxisState, ControlReply, ControlRequest, ControlRequestKind, DriveStatus, EventKind,
    MachineCommand, MachineFrame, MachineSample, PlanChunk, RefPoint, ReplyReason, SensorFrame,
    Telemetry, PLAN_CHUNK_LEN,
};
use ipc_types::run::RunDescription;

const T0: u64 = 1_000_000_000;
const TS: u64 = 1_000_000;
const AGE: u64 = 100_000;

fn robot() -> RunDescription {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../launch/robot.toml");
    let cfg = MachineConfig::load(std::path::Path::new(path)).unwrap();
    let budgets = vec![BudgetLimits::from_margins(Some(2.7e-3), Some(13e-3), 2.0); 3];
    RunDescription::new(&cfg, &budgets).unwrap()
}

struct Out {
    command: Option<MachineCommand>,
    telemetry: Vec<Telemetry>,
    events: Vec<(u8, EventKind)>,
    replies: Vec<ControlReply>,
}

struct Rig {
    m: MachineController,
    n: usize,
    k: u64,
    frame_seq: u64,
    chunk_seq: u64,
    request_seq: u64,
    /// Where each axis is (perfect tracking: the last reference).
    x: Vec<f64>,
    v: Vec<f64>,
    last_cmd: Option<MachineCommand>,
    /// Held-command age per axis for the next frame, ns.
    held_age: Vec<u64>,
    telemetry_seq: u64,
}

impl Rig {
    fn new(run: &RunDescription) -> Self {
        let n = run.axis_count();
        Self {
            m: MachineController::from_run(run),
            n,
            k: 0,
            frame_seq: 0,
            chunk_seq: 0,
            request_seq: 0,
            x: run.machine.path.start.clone(),
            v: vec![0.0; n],
            last_cmd: None,
            held_age: vec![0; n],
            telemetry_seq: 0,
        }
    }

    fn t(&self) -> u64 {
        T0 + self.k * TS
    }

    fn frame(&mut self) -> MachineFrame {
        self.frame_seq += 1;
        let mut m = MachineFrame::empty(self.frame_seq, self.t());
        for i in 0..self.n {
            let mut f = SensorFrame {
                seq: self.frame_seq,
                t_ns: self.t(),
                x1: self.x[i],
                v1: self.v[i],
                drive_status: DriveStatus::ENABLED,
                held_cmd_age_ns: self.held_age[i],
                ..SensorFrame::default()
            };
            f.set_flags(true, false, false);
            if let Some(c) = self.last_cmd {
                f.last_cmd_seq = c.axes[i].seq;
                f.last_cmd_t_ns = c.axes[i].t_ns;
                f.last_cmd_applied_ns = c.axes[i].t_ns + 50_000;
            }
            m.axes[i] = f;
        }
        m.axis_count = self.n as u32;
        m
    }

    fn request(&mut self, kind: ControlRequestKind) -> ControlRequest {
        self.request_seq += 1;
        ControlRequest::new(self.request_seq, self.t(), 500 + self.request_seq, kind)
    }

    /// Chunks of one plan for axis `axis`.
    fn chunks(&mut self, axis: u8, plan_id: u32, points: &[RefPoint]) -> Vec<PlanChunk> {
        let total = points.len();
        points
            .chunks(PLAN_CHUNK_LEN)
            .enumerate()
            .map(|(i, part)| {
                self.chunk_seq += 1;
                let first = i * PLAN_CHUNK_LEN;
                let mut c = PlanChunk {
                    seq: self.chunk_seq,
                    t_ns: self.t(),
                    dt: 1e-3,
                    start: points[0].x1,
                    target: points[total - 1].x1,
                    plan_id,
                    first_index: first as u32,
                    count: part.len() as u32,
                    total_len: total as u32,
                    last: u8::from(first + part.len() == total),
                    axis,
                    ..PlanChunk::default()
                };
                c.samples[..part.len()].copy_from_slice(part);
                c
            })
            .collect()
    }

    fn run(
        &mut self,
        frame: Option<MachineFrame>,
        chunks: &[PlanChunk],
        requests: &[ControlRequest],
    ) -> Out {
        let t = self.t();
        let now = t + AGE;
        self.m.begin_cycle(now);
        if let Some(f) = frame {
            self.m.on_frame(&f);
        }
        for c in chunks {
            self.m.on_chunk(c);
        }
        for r in requests {
            self.m.on_request(r);
        }
        let out = self.m.cycle(&CycleTiming {
            sample_ns: t,
            scheduled_ns: t,
            woke_ns: now,
            missed: 0,
            previous_woke_ns: now.saturating_sub(TS),
            now_ns: now,
        });
        let out = Out {
            command: out.command.copied(),
            telemetry: out.telemetry.to_vec(),
            events: out
                .events
                .iter()
                .map(|e| (e.axis, e.kind().unwrap()))
                .collect(),
            replies: out.replies.to_vec(),
        };
        if let Some(c) = out.command {
            c.validate(
                self.last_cmd.map_or(0, |p| p.seq),
                &vec![self.m.axis(0).config().limits; self.n],
            )
            .unwrap_or_else(|e| panic!("the machine's command is valid: {e}"));
            self.last_cmd = Some(c);
        }
        for (i, t) in out.telemetry.iter().enumerate() {
            assert_eq!(t.axis as usize, i);
            assert_eq!(
                t.seq,
                self.telemetry_seq + 1,
                "one telemetry sequence for the machine"
            );
            self.telemetry_seq = t.seq;
            if t.fresh == 1 {
                self.x[i] = t.x1_ref;
                self.v[i] = t.v1_ref;
            }
        }
        self.k += 1;
        out
    }

    fn step(&mut self) -> Out {
        let f = self.frame();
        self.run(Some(f), &[], &[])
    }

    fn ask(&mut self, kind: ControlRequestKind) -> Out {
        let f = self.frame();
        let r = self.request(kind);
        self.run(Some(f), &[], &[r])
    }

    fn states(out: &Out) -> Vec<AxisState> {
        out.telemetry
            .iter()
            .map(|t| t.axis_state().unwrap())
            .collect()
    }
}

/// Cubic rest-to-rest ramp from `a` to `b` over `n` samples 1 ms apart (x2 = x1).
fn ramp(a: f64, b: f64, n: usize) -> Vec<RefPoint> {
    let tt = (n - 1) as f64 * 1e-3;
    let d = b - a;
    (0..n)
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

/// The robot enabled and holding at the path's start, with the diagonal loaded as plan 7.
fn loaded(run: &RunDescription, n_samples: usize) -> Rig {
    let mut r = Rig::new(run);
    let out = r.ask(ControlRequestKind::Enable);
    assert_eq!(out.replies.len(), 1, "one answer for the machine");
    assert_eq!(out.replies[0].reason().unwrap(), ReplyReason::Ok);
    assert_eq!(Rig::states(&out), vec![AxisState::Holding; 3]);
    let (s, e) = (
        run.machine.path.start.clone(),
        run.machine.path.target.clone(),
    );
    let mut chunks = Vec::new();
    for i in 0..3 {
        chunks.extend(r.chunks(i as u8, 7, &ramp(s[i], e[i], n_samples)));
    }
    let f = r.frame();
    r.run(Some(f), &chunks, &[]);
    r
}

#[test]
fn one_request_one_answer_and_every_axis_commands_in_one_sample() {
    let run = robot();
    let mut r = Rig::new(&run);
    // No frame yet: Enable is refused once for the machine.
    let req = r.request(ControlRequestKind::Enable);
    let out = r.run(None, &[], &[req]);
    assert_eq!(out.replies.len(), 1);
    assert_eq!(out.replies[0].reason().unwrap(), ReplyReason::BadState);
    assert!(out.command.is_none());
    let out = r.ask(ControlRequestKind::Enable);
    assert_eq!(out.replies[0].reason().unwrap(), ReplyReason::Ok);
    let c = out.command.expect("every axis commanded");
    assert_eq!(c.axis_count, 3);
    assert!(c.used().iter().all(|s| s.seq == c.seq && s.enabled()));
    // Z holds at 0.315 under its own loop.
    assert_eq!(out.telemetry[2].x1_ref, 0.315);
}

#[test]
fn a_plan_starts_on_every_axis_or_on_none() {
    let run = robot();
    let mut r = Rig::new(&run);
    r.ask(ControlRequestKind::Enable);
    // Only X and Y receive their plan: Z has none, so nobody moves.
    let mut chunks = r.chunks(0, 3, &ramp(0.0, 0.9, 400));
    chunks.extend(r.chunks(1, 3, &ramp(0.0, 0.4, 400)));
    let f = r.frame();
    r.run(Some(f), &chunks, &[]);
    let out = r.ask(ControlRequestKind::StartPlan { plan_id: 3 });
    assert_eq!(out.replies.len(), 1);
    assert_eq!(out.replies[0].reason().unwrap(), ReplyReason::UnknownPlan);
    assert_eq!(Rig::states(&out), vec![AxisState::Holding; 3]);
    // Z's plan arrives: the retried start moves all three together.
    let chunks = r.chunks(2, 3, &ramp(0.315, 0.315, 400));
    let f = r.frame();
    r.run(Some(f), &chunks, &[]);
    let out = r.ask(ControlRequestKind::StartPlan { plan_id: 3 });
    assert_eq!(out.replies[0].reason().unwrap(), ReplyReason::Ok);
    assert_eq!(Rig::states(&out), vec![AxisState::Moving; 3]);
}

#[test]
fn a_chunk_for_no_axis_and_a_frame_with_one_bad_slot_are_refused_whole() {
    let run = robot();
    let mut r = Rig::new(&run);
    r.ask(ControlRequestKind::Enable);
    let chunks = r.chunks(3, 9, &ramp(0.0, 0.1, 10));
    let f = r.frame();
    r.run(Some(f), &chunks, &[]);
    assert_eq!(r.m.counters().chunks_rejected, 1);
    let before: Vec<u64> = r.m.axes().iter().map(|a| a.frame_gate().accepted).collect();
    let mut f = r.frame();
    f.axes[1].x1 = f64::NAN;
    let out = r.run(Some(f), &[], &[]);
    assert_eq!(r.m.counters().frames_rejected, 1);
    let after: Vec<u64> = r.m.axes().iter().map(|a| a.frame_gate().accepted).collect();
    assert_eq!(before, after, "no axis took the sample");
    assert!(
        out.events.contains(&(1, EventKind::SensorRejected)),
        "{:?}",
        out.events
    );
    // Another sample with the container's seq on one slot only.
    let mut f = r.frame();
    f.axes[2].seq += 1;
    r.run(Some(f), &[], &[]);
    assert_eq!(r.m.counters().frames_rejected, 2);
}

#[test]
fn a_budget_stop_on_y_stops_x_and_z_along_the_path_at_one_instant() {
    let run = robot();
    let mut r = loaded(&run, 1500);
    let out = r.ask(ControlRequestKind::StartPlan { plan_id: 7 });
    assert_eq!(out.replies[0].reason().unwrap(), ReplyReason::Ok);
    for _ in 0..600 {
        r.step();
    }
    // Y's drive reports a 20 ms old command: beyond the industrial loop's maximum (6.5 ms).
    r.held_age[1] = 20_000_000;
    let out = r.step();
    r.held_age[1] = 0;
    assert!(
        out.events.contains(&(1, EventKind::BudgetMaxExceeded)),
        "{:?}",
        out.events
    );
    assert!(
        out.events.contains(&(0, EventKind::MachineStop)),
        "{:?}",
        out.events
    );
    assert!(
        out.events.contains(&(2, EventKind::MachineStop)),
        "{:?}",
        out.events
    );
    assert_eq!(Rig::states(&out), vec![AxisState::Stopping; 3]);
    let (x0, y0) = (out.telemetry[0].x1_ref, out.telemetry[1].x1_ref);
    let (vx, vy) = (out.telemetry[0].v1_ref, out.telemetry[1].v1_ref);
    assert!(
        vx > 0.5 && vy > 0.2,
        "moving fast along the diagonal: {vx} {vy}"
    );
    assert!(
        (vy / vx - 0.4 / 0.9).abs() < 1e-9,
        "on the diagonal: {vx} {vy}"
    );
    let mut stopped_at = [None; 3];
    for k in 0..2000 {
        let out = r.step();
        let (x, y) = (out.telemetry[0].x1_ref, out.telemetry[1].x1_ref);
        // On the line through (x0, y0) along the diagonal.
        let off_line = ((x - x0) * 0.4 - (y - y0) * 0.9).abs() / (0.9f64.hypot(0.4));
        assert!(off_line < 1e-9, "cycle {k}: {off_line} m off the line");
        assert_eq!(out.telemetry[2].x1_ref, 0.315, "Z holds");
        for (i, s) in Rig::states(&out).into_iter().enumerate() {
            if s == AxisState::Stopped && stopped_at[i].is_none() {
                stopped_at[i] = Some(k);
            }
        }
        if stopped_at.iter().all(|s| s.is_some()) {
            break;
        }
    }
    assert_eq!(
        stopped_at[0], stopped_at[1],
        "X and Y reach standstill together"
    );
    // The path's deceleration was the runtime's stop deceleration.
    let speed = vx.hypot(vy);
    let t_stop = stopped_at[0].unwrap() as f64 * 1e-3;
    let expected = speed / run.runtime.stop_decel;
    assert!(
        (t_stop - expected).abs() < 2e-3,
        "stop took {t_stop} s, expected {expected} s"
    );
    assert_eq!(r.m.counters().machine_stops, 1);
}

#[test]
fn a_fault_on_y_stops_x_in_the_time_of_y_s_quick_stop() {
    let run = robot();
    let mut r = loaded(&run, 1500);
    r.ask(ControlRequestKind::StartPlan { plan_id: 7 });
    for _ in 0..600 {
        r.step();
    }
    // Y's drive trips its watchdog: Y faults (its drive brakes on its own).
    let mut f = r.frame();
    f.axes[1].drive_status = DriveStatus::WATCHDOG_TRIPPED | DriveStatus::TORQUE_OFF;
    let out = r.run(Some(f), &[], &[]);
    let states = Rig::states(&out);
    assert_eq!(states[1], AxisState::Fault);
    assert_eq!(states[0], AxisState::Stopping);
    assert!(
        out.events.contains(&(0, EventKind::MachineStop)),
        "{:?}",
        out.events
    );
    // X decelerates so as to reach standstill when Y's drive does: |v_y| / quick_stop_decel.
    let vy = r.m.axis(1).speed_at_fault();
    let expected = vy.abs() / run.runtime.quick_stop_decel;
    let mut k = 0;
    while Rig::states(&r.step())[0] == AxisState::Stopping {
        k += 1;
        assert!(k < 5000);
    }
    let t_stop = k as f64 * 1e-3;
    assert!(
        vy > 0.2 && (t_stop - expected).abs() < 2e-3,
        "X stopped in {t_stop} s, Y's quick stop takes {expected} s"
    );
}
