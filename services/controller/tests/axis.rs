//! The axis state machine of `axis/` driven cycle by cycle with synthetic inputs, the way the
//! controller process drives it: `begin_cycle`, the received frames, chunks and requests, then
//! `cycle`. Every output is also run through its wire validation (a rejected telemetry record or
//! command would be refused by its receiver), and the forces are checked against the laws'
//! closed forms where the inputs make them simple.

use flexaxis_controller::axis::{
    AxisConfig, AxisController, CycleTiming, DRIVE_ENABLE_CYCLES, MAX_EVENTS_PER_CYCLE,
};
use flexaxis_controller::budget::BudgetLimits;
use ipc_types::messages::{
    AxisEvent, AxisState, ControlReply, ControlRequest, ControlRequestKind, DriveCommand,
    DriveStatus, EventKind, FaultFlags, LawCode, Limits, Message, PlanChunk, RefPoint, ReplyReason,
    SensorFrame, SeqGate, Telemetry, PLAN_CHUNK_LEN,
};
use ipc_types::{ControllerParams, LawKind, PlantParams, SensorParams};
use proptest::prelude::*;

/// Sample instant of the first cycle, ns (far from 0 so ages never saturate).
const T0: u64 = 1_000_000_000;
/// Sample period, ns.
const TS: u64 = 1_000_000;
/// Age of a frame when the controller uses it, unless a test says otherwise, ns.
const AGE: u64 = 100_000;
/// The drive applies a command this long after the controller produced it, ns.
const APPLY_DELAY: u64 = 50_000;
/// Hold position the tests enable at, m.
const X0: f64 = 0.1;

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

/// The force limit the controller clamps to, N.
fn force_limit() -> f64 {
    PlantParams::default().force_limit
}

/// Cubic rest-to-rest ramp `x0 + d (3 s^2 - 2 s^3)`, `s = t / T`, over `n` samples 1 ms apart,
/// with its exact derivatives (x2 = x1: a motor-mode plan).
fn ramp(x0: f64, x_end: f64, n: usize) -> Vec<RefPoint> {
    let dt = 1e-3;
    let tt = (n - 1) as f64 * dt;
    let d = x_end - x0;
    (0..n)
        .map(|i| {
            let s = i as f64 * dt / tt;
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

/// What one cycle published, owned.
#[derive(Debug, Clone)]
struct Out {
    command: Option<DriveCommand>,
    telemetry: Telemetry,
    events: Vec<AxisEvent>,
    replies: Vec<ControlReply>,
}

impl Out {
    fn kinds(&self) -> Vec<EventKind> {
        self.events.iter().map(|e| e.kind().unwrap()).collect()
    }

    fn has(&self, k: EventKind) -> bool {
        self.kinds().contains(&k)
    }

    fn event(&self, k: EventKind) -> AxisEvent {
        *self
            .events
            .iter()
            .find(|e| e.kind() == Ok(k))
            .unwrap_or_else(|| panic!("no {k:?} in {:?}", self.kinds()))
    }

    /// The only reply of the cycle.
    fn reason(&self) -> ReplyReason {
        assert_eq!(self.replies.len(), 1, "replies {:?}", self.replies);
        self.replies[0].reason().unwrap()
    }

    fn state(&self) -> AxisState {
        self.telemetry.axis_state().unwrap()
    }

    fn law(&self) -> LawCode {
        self.telemetry.law().unwrap()
    }

    fn cmd(&self) -> DriveCommand {
        self.command.expect("a command this cycle")
    }

    fn u(&self) -> f64 {
        self.cmd().force
    }
}

/// What one cycle receives.
#[derive(Default)]
struct Feed {
    frames: Vec<SensorFrame>,
    chunks: Vec<PlanChunk>,
    requests: Vec<ControlRequest>,
    /// Frame age at use; `AGE` if None.
    age_ns: Option<u64>,
    missed: u32,
}

/// The controller with the process around it: sequence counters of its peers, the drive's echo
/// of the last command, and the receivers' validation of everything it publishes.
struct Rig {
    ax: AxisController,
    cfg: AxisConfig,
    /// Cycle index: the cycle's sample instant is T0 + k Ts.
    k: u64,
    frame_seq: u64,
    chunk_seq: u64,
    request_seq: u64,
    request_id: u64,
    /// Command the drive is applying (echoed in the next frame).
    applying: Option<DriveCommand>,
    previous_woke: u64,
    gates: [SeqGate; 4],
}

impl Rig {
    fn new(cfg: AxisConfig) -> Self {
        Self {
            ax: AxisController::new(cfg),
            cfg,
            k: 0,
            frame_seq: 0,
            chunk_seq: 0,
            request_seq: 0,
            request_id: 100,
            applying: None,
            previous_woke: 0,
            gates: [SeqGate::new(); 4],
        }
    }

    /// A rig enabled and holding at X0 after one cycle.
    fn holding(cfg: AxisConfig) -> Self {
        let mut r = Self::new(cfg);
        let f = r.frame(X0, 0.0, 0.0);
        let e = r.request(ControlRequestKind::Enable);
        let out = r.run(Feed {
            frames: vec![f],
            requests: vec![e],
            ..Feed::default()
        });
        assert_eq!(out.reason(), ReplyReason::Ok);
        assert_eq!(out.state(), AxisState::Holding);
        r
    }

    fn t(&self) -> u64 {
        T0 + self.k * TS
    }

    /// The next frame at this cycle's sample instant: drive enabled, ideal sensors (v1 valid),
    /// the drive's echo of the command it applies.
    fn frame(&mut self, x1: f64, v1: f64, a2: f64) -> SensorFrame {
        self.frame_seq += 1;
        let mut f = SensorFrame {
            seq: self.frame_seq,
            t_ns: self.t(),
            x1,
            v1,
            a2,
            drive_status: DriveStatus::ENABLED,
            ..SensorFrame::default()
        };
        f.set_flags(true, false, false);
        if let Some(c) = self.applying {
            f.last_cmd_seq = c.seq;
            f.last_cmd_t_ns = c.t_ns;
            f.last_cmd_applied_ns = c.t_ns + APPLY_DELAY;
            f.applied_force = if c.enabled() { c.force } else { 0.0 };
        }
        f
    }

    fn request(&mut self, kind: ControlRequestKind) -> ControlRequest {
        self.request_seq += 1;
        self.request_id += 1;
        ControlRequest::new(self.request_seq, self.t(), self.request_id, kind)
    }

    /// The chunks of plan `plan_id` holding `points`, sample period `dt`.
    fn chunks(&mut self, plan_id: u32, points: &[RefPoint], dt: f64) -> Vec<PlanChunk> {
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
                    dt,
                    start: points[0].x1,
                    target: points[total - 1].x1,
                    plan_id,
                    first_index: first as u32,
                    count: part.len() as u32,
                    total_len: total as u32,
                    mode: 0,
                    last: u8::from(first + part.len() == total),
                    ..PlanChunk::default()
                };
                c.samples[..part.len()].copy_from_slice(part);
                c
            })
            .collect()
    }

    fn run(&mut self, feed: Feed) -> Out {
        let t = self.t();
        let age = feed.age_ns.unwrap_or(AGE);
        let now = t + age;
        self.ax.begin_cycle(now);
        for f in &feed.frames {
            self.ax.on_frame(f);
        }
        for c in &feed.chunks {
            self.ax.on_chunk(c);
        }
        for r in &feed.requests {
            self.ax.on_request(r);
        }
        let timing = CycleTiming {
            // The rig's frames are sampled at the cycle's instant; `missed` only counts.
            sample_ns: t,
            scheduled_ns: t,
            woke_ns: now,
            missed: feed.missed,
            previous_woke_ns: self.previous_woke,
            now_ns: now,
        };
        let o = self.ax.cycle(&timing);
        let out = Out {
            command: o.command,
            telemetry: o.telemetry,
            events: o.events.to_vec(),
            replies: o.replies.to_vec(),
        };
        self.previous_woke = now;
        self.k += 1;
        let limits = self.cfg.limits;
        if let Some(c) = out.command {
            self.gates[0].check(&c, &limits).expect("command valid");
            self.applying = Some(c);
        }
        self.gates[1]
            .check(&out.telemetry, &limits)
            .expect("telemetry valid");
        for e in &out.events {
            self.gates[2].check(e, &limits).expect("event valid");
        }
        for r in &out.replies {
            self.gates[3].check(r, &limits).expect("reply valid");
        }
        assert!(out.events.len() <= MAX_EVENTS_PER_CYCLE);
        out
    }

    /// One cycle with one fresh frame.
    fn step(&mut self, x1: f64, v1: f64, a2: f64) -> Out {
        let f = self.frame(x1, v1, a2);
        self.run(Feed {
            frames: vec![f],
            ..Feed::default()
        })
    }

    /// One cycle with a fresh frame at `x1` (at rest) and one request.
    fn ask(&mut self, x1: f64, kind: ControlRequestKind) -> Out {
        let f = self.frame(x1, 0.0, 0.0);
        let r = self.request(kind);
        self.run(Feed {
            frames: vec![f],
            requests: vec![r],
            ..Feed::default()
        })
    }

    /// Sends the chunks of `points` as plan `plan_id` in one cycle (frame at `x1`, at rest).
    fn load(&mut self, plan_id: u32, points: &[RefPoint], x1: f64) -> Out {
        let chunks = self.chunks(plan_id, points, 1e-3);
        let f = self.frame(x1, 0.0, 0.0);
        self.run(Feed {
            frames: vec![f],
            chunks,
            ..Feed::default()
        })
    }
}

// ---- 1. enable ----

#[test]
fn no_command_before_a_frame_then_disabled_commands_while_idle() {
    let mut r = Rig::new(config());
    let out = r.run(Feed::default());
    assert!(out.command.is_none());
    assert!(out.events.is_empty(), "{:?}", out.kinds());
    assert_eq!(out.state(), AxisState::Idle);

    for i in 0..3 {
        let out = r.step(X0 + i as f64 * 1e-6, 0.0, 0.5);
        let c = out.cmd();
        assert!(!c.enabled());
        assert_eq!(c.force, 0.0);
        assert_eq!(c.sensor_seq, r.frame_seq);
        assert_eq!(c.sensor_t_ns, r.t() - TS);
        assert_eq!(out.state(), AxisState::Idle);
    }
}

#[test]
fn enable_before_any_frame_is_refused() {
    let mut r = Rig::new(config());
    let e = r.request(ControlRequestKind::Enable);
    let out = r.run(Feed {
        requests: vec![e],
        ..Feed::default()
    });
    assert_eq!(out.reason(), ReplyReason::BadState);
    assert_eq!(out.replies[0].request_id, r.request_id);
    assert!(!out.replies[0].accepted());
    assert!(out.has(EventKind::RequestRefused));
    assert_eq!(out.state(), AxisState::Idle);
    assert!(out.command.is_none());
}

#[test]
fn enable_holds_where_the_axis_is_with_the_law_of_eq5() {
    let mut r = Rig::new(config());
    r.step(X0, 0.0, 0.0);
    let x = X0 + 3e-4;
    let f = r.frame(x, 0.0, 0.0);
    let e = r.request(ControlRequestKind::Enable);
    let out = r.run(Feed {
        frames: vec![f],
        requests: vec![e],
        ..Feed::default()
    });
    assert_eq!(out.reason(), ReplyReason::Ok);
    assert_eq!(
        out.replies[0].axis_state,
        AxisState::Holding.code(),
        "the reply carries the state after the request"
    );
    assert_eq!(out.state(), AxisState::Holding);
    assert!(out.cmd().enabled());
    assert_eq!(out.telemetry.x1_ref, x);
    assert_eq!(out.law(), LawCode::Accfb);

    // Holding at x with x1 = x + e, v1, a2: u = m2h a2 + k1 (0 - v1) + k2 (x - x1) (Eq. 5).
    let p = ControllerParams::default();
    let (e1, v1, a2) = (2e-5, 1e-3, 0.7);
    let out = r.step(x + e1, v1, a2);
    let expected = p.m2 * a2 - p.k1 * v1 - p.k2 * e1;
    assert!(
        (out.u() - expected).abs() < 1e-9,
        "{} vs {expected}",
        out.u()
    );
    assert_eq!(out.telemetry.u, out.u());

    // The e2e latency is the drive's apply instant minus the sample instant of the frame the
    // command came from: age + apply delay.
    assert_eq!(out.telemetry.e2e_ns, AGE + APPLY_DELAY);
    assert_eq!(out.telemetry.sensor_age_ns, AGE);

    let out = r.ask(x, ControlRequestKind::Disable);
    assert_eq!(out.reason(), ReplyReason::Ok);
    assert_eq!(out.state(), AxisState::Idle);
    assert!(!out.cmd().enabled());
    assert_eq!(out.u(), 0.0);
}

#[test]
fn set_law_switches_when_holding_and_the_industrial_force_matches_its_closed_form() {
    let mut r = Rig::holding(config());
    let out = r.ask(
        X0,
        ControlRequestKind::SetLaw {
            law: LawCode::Industrial,
        },
    );
    assert_eq!(out.reason(), ReplyReason::Ok);
    assert!(out.has(EventKind::LawChanged));
    assert_eq!(out.law(), LawCode::Industrial);
    assert_eq!(r.ax.law(), LawKind::Industrial);
    // Let the bumpless offset (from u = 0 at rest, so 0) decay: it is 0 here, so the force is
    // u = kd (0 - v1) + kp (x_ref - x1), ki = 0 (NOTES.md, industrial loop).
    let p = ControllerParams::default();
    let (e1, v1) = (-4e-5, 2e-3);
    let out = r.step(X0 + e1, v1, 3.0);
    let expected = -p.kd * v1 - p.kp * e1;
    assert!(
        (out.u() - expected).abs() < 1e-6,
        "{} vs {expected}",
        out.u()
    );
    assert_eq!(out.cmd().law().unwrap(), LawCode::Industrial);
}

// ---- 2. plans ----

#[test]
fn a_plan_is_played_one_sample_per_cycle_and_ends_holding_its_last_point() {
    let mut r = Rig::holding(config());
    let plan = ramp(X0, X0 + 0.01, 200);
    let out = r.load(7, &plan, X0);
    assert_eq!(out.state(), AxisState::Holding);
    assert_eq!(r.ax.chunk_gate().accepted, 4);

    let f = r.frame(X0, 0.0, 0.0);
    let s = r.request(ControlRequestKind::StartPlan { plan_id: 7 });
    let out = r.run(Feed {
        frames: vec![f],
        requests: vec![s],
        ..Feed::default()
    });
    assert_eq!(out.reason(), ReplyReason::Ok);
    assert_eq!(out.event(EventKind::PlanStarted).value, 7.0);
    assert_eq!(out.state(), AxisState::Moving);
    assert_eq!(out.telemetry.plan_id, 7);
    let mut last = out;
    let mut outs = vec![last.clone()];
    for j in 1..plan.len() {
        // Perfect tracking: the axis is where the previous reference said.
        let p = plan[j - 1];
        last = r.step(p.x1, p.v1, p.a1);
        outs.push(last.clone());
    }
    for (j, (o, p)) in outs.iter().zip(&plan).enumerate() {
        let t = &o.telemetry;
        assert_eq!(
            (t.x1_ref, t.v1_ref, t.a1_ref, t.x2_ref),
            (p.x1, p.v1, p.a1, p.x2),
            "sample {j}"
        );
        let completed = j == plan.len() - 1;
        assert_eq!(o.has(EventKind::PlanCompleted), completed, "sample {j}");
        assert_eq!(
            o.state(),
            if completed {
                AxisState::Holding
            } else {
                AxisState::Moving
            }
        );
        assert!(o.cmd().enabled());
    }
    assert_eq!(last.event(EventKind::PlanCompleted).value, 7.0);

    // Then it holds the last point, at rest.
    let end = plan[plan.len() - 1];
    for _ in 0..5 {
        let o = r.step(end.x1, 0.0, 0.0);
        assert_eq!(o.state(), AxisState::Holding);
        assert_eq!(o.telemetry.x1_ref, end.x1);
        assert_eq!((o.telemetry.v1_ref, o.telemetry.a1_ref), (0.0, 0.0));
        assert!(o.u().abs() < 1e-9, "at rest on the reference: no force");
    }
}

/// Telemetry::plan_index is documented as "Index of the reference sample used".
#[test]
fn telemetry_plan_index_is_the_index_of_the_sample_used() {
    let mut r = Rig::holding(config());
    let plan = ramp(X0, X0 + 0.01, 100);
    r.load(3, &plan, X0);
    let out = r.ask(X0, ControlRequestKind::StartPlan { plan_id: 3 });
    assert_eq!(out.telemetry.x1_ref, plan[0].x1);
    assert_eq!(out.telemetry.plan_index, 0);
}

#[test]
fn start_plan_refusals() {
    let mut r = Rig::holding(config());
    // Never sent.
    let out = r.ask(X0, ControlRequestKind::StartPlan { plan_id: 9 });
    assert_eq!(out.reason(), ReplyReason::UnknownPlan);
    assert!(out.has(EventKind::RequestRefused));
    assert_eq!(out.state(), AxisState::Holding);

    // Incomplete: 3 of its 4 chunks.
    let plan = ramp(X0, X0 + 0.01, 200);
    let mut chunks = r.chunks(1, &plan, 1e-3);
    chunks.pop();
    let f = r.frame(X0, 0.0, 0.0);
    r.run(Feed {
        frames: vec![f],
        chunks,
        ..Feed::default()
    });
    let out = r.ask(X0, ControlRequestKind::StartPlan { plan_id: 1 });
    assert_eq!(out.reason(), ReplyReason::UnknownPlan);

    // Complete, but another id.
    r.load(2, &plan, X0);
    let out = r.ask(X0, ControlRequestKind::StartPlan { plan_id: 3 });
    assert_eq!(out.reason(), ReplyReason::UnknownPlan);

    // Starts 5 mm from the hold point.
    let far = ramp(X0 + 5e-3, X0 + 0.02, 200);
    r.load(4, &far, X0);
    let out = r.ask(X0, ControlRequestKind::StartPlan { plan_id: 4 });
    assert_eq!(out.reason(), ReplyReason::PlanInvalid);
    assert_eq!(out.state(), AxisState::Holding);

    // Sampled at another period.
    let chunks = r.chunks(5, &plan, 2e-3);
    let f = r.frame(X0, 0.0, 0.0);
    r.run(Feed {
        frames: vec![f],
        chunks,
        ..Feed::default()
    });
    let out = r.ask(X0, ControlRequestKind::StartPlan { plan_id: 5 });
    assert_eq!(out.reason(), ReplyReason::PlanInvalid);

    // Longer than the plan buffer.
    let mut small = config();
    small.plan_capacity = 100;
    let mut r2 = Rig::holding(small);
    r2.load(6, &plan, X0);
    let out = r2.ask(X0, ControlRequestKind::StartPlan { plan_id: 6 });
    assert_eq!(out.reason(), ReplyReason::UnknownPlan);

    // Idle (not enabled): refused by state.
    let mut r3 = Rig::new(config());
    r3.load(8, &plan, X0);
    let out = r3.ask(X0, ControlRequestKind::StartPlan { plan_id: 8 });
    assert_eq!(out.reason(), ReplyReason::BadState);

    // Within tolerance it starts; a second start while moving is Busy; a law change while
    // moving is taken (bumpless), not while the stop ramp runs.
    r.load(10, &plan, X0);
    let out = r.ask(X0, ControlRequestKind::StartPlan { plan_id: 10 });
    assert_eq!(out.reason(), ReplyReason::Ok);
    r.load(11, &plan, X0);
    let out = r.ask(X0, ControlRequestKind::StartPlan { plan_id: 11 });
    assert_eq!(out.reason(), ReplyReason::Busy);
    assert_eq!(out.state(), AxisState::Moving);
    let out = r.ask(
        X0,
        ControlRequestKind::SetLaw {
            law: LawCode::Industrial,
        },
    );
    assert_eq!(out.reason(), ReplyReason::Ok);
    assert_eq!(r.ax.law(), LawKind::Industrial);
    let out = r.ask(X0, ControlRequestKind::Reset);
    assert_eq!(out.reason(), ReplyReason::BadState);
    assert_eq!(out.state(), AxisState::Moving);
    let out = r.ask(X0, ControlRequestKind::Stop);
    assert_eq!(out.state(), AxisState::Stopping);
    let out = r.ask(
        X0,
        ControlRequestKind::SetLaw {
            law: LawCode::Accfb,
        },
    );
    assert_eq!(out.reason(), ReplyReason::BadState);
    assert_eq!(r.ax.law(), LawKind::Industrial);
}

#[test]
fn a_plan_loaded_while_moving_starts_after_the_first_completes() {
    let mut r = Rig::holding(config());
    let a = ramp(X0, X0 + 0.01, 100);
    let b = ramp(X0 + 0.01, X0, 100);
    r.load(1, &a, X0);
    r.ask(X0, ControlRequestKind::StartPlan { plan_id: 1 });
    // Chunks of the next plan arrive during the move (double buffer).
    let o = r.load(2, &b, X0);
    assert_eq!(o.state(), AxisState::Moving);
    assert_eq!(o.telemetry.x1_ref, a[1].x1, "the active plan is untouched");
    let mut o = o;
    while o.state() == AxisState::Moving {
        o = r.step(o.telemetry.x1_ref, 0.0, 0.0);
    }
    assert_eq!(o.telemetry.x1_ref, a[99].x1);
    let o = r.ask(a[99].x1, ControlRequestKind::StartPlan { plan_id: 2 });
    assert_eq!(o.reason(), ReplyReason::Ok);
    assert_eq!(o.telemetry.x1_ref, b[0].x1);
}

// ---- 3. budget ----

/// Accfb max = 2.7 ms / 2 = 1.35 ms, industrial max = 13 ms / 2 = 6.5 ms.
const ACCFB_MAX_NS: u64 = 1_350_000;
const INDUSTRIAL_MAX_NS: u64 = 6_500_000;

#[test]
fn budget_limits_are_the_margins_over_the_safety_factor() {
    let b = config().budget;
    assert_eq!(b.accfb.max_ns, ACCFB_MAX_NS);
    assert_eq!(b.industrial.max_ns, INDUSTRIAL_MAX_NS);
}

#[test]
fn a_latency_over_the_accfb_maximum_degrades_bumplessly_while_holding() {
    let mut r = Rig::holding(config());
    // Same inputs every cycle: an offset, a load acceleration, at rest.
    let (x1, a2) = (X0 - 5e-5, 1.5);
    let mut u_before = 0.0;
    for _ in 0..20 {
        let o = r.step(x1, 0.0, a2);
        assert!(o.events.is_empty(), "{:?}", o.kinds());
        u_before = o.u();
    }
    let p = ControllerParams::default();
    assert!((u_before - (p.m2 * a2 + p.k2 * 5e-5)).abs() < 1e-9);

    let f = r.frame(x1, 0.0, a2);
    let o = r.run(Feed {
        frames: vec![f],
        age_ns: Some(1_500_000),
        ..Feed::default()
    });
    assert_eq!(
        o.kinds(),
        vec![
            EventKind::BudgetMaxExceeded,
            EventKind::LawChanged,
            EventKind::Degraded
        ]
    );
    let b = o.event(EventKind::BudgetMaxExceeded);
    assert_eq!((b.value, b.limit), (1_500_000.0, ACCFB_MAX_NS as f64));
    assert_eq!(
        o.event(EventKind::LawChanged).value,
        LawCode::Industrial.code() as f64
    );
    assert_eq!(
        o.event(EventKind::Degraded).value,
        EventKind::BudgetMaxExceeded.code() as f64
    );
    assert_eq!(r.ax.law(), LawKind::Industrial);
    assert_eq!(o.law(), LawCode::Industrial);
    assert_eq!(o.cmd().law().unwrap(), LawCode::Industrial);
    assert_eq!(
        o.state(),
        AxisState::Holding,
        "degradation is not a motion state"
    );
    // Bumpless: the first industrial force equals the last acceleration-feedback one.
    let u_after = o.u();
    assert!(
        (u_after - u_before).abs() < 1e-9 * force_limit(),
        "{u_before} -> {u_after}"
    );
    // The gap to the bare industrial law (kp e = -27 N here) closes smoothly: no step larger
    // than the offset decay per period (1 - e^(-1/50) = 2 %).
    let u_industrial = p.kp * 5e-5;
    let gap0 = u_before - u_industrial;
    let mut u_prev = u_after;
    for n in 1..=250 {
        let o = r.step(x1, 0.0, a2);
        assert!(!o.has(EventKind::BudgetMaxExceeded), "1.55 ms fits 6.5 ms");
        let du = (o.u() - u_prev).abs();
        assert!(du <= 0.021 * gap0.abs(), "cycle {n}: step {du}");
        let expected = u_industrial + gap0 * (-(n as f64) * 1e-3 / 0.05).exp();
        assert!((o.u() - expected).abs() < 1e-6 * gap0.abs(), "cycle {n}");
        u_prev = o.u();
    }
}

/// Runs `plan` (from X0) with perfect tracking until sample `at`; returns the output of the
/// cycle that used sample `at - 1`.
fn moving_until(r: &mut Rig, plan: &[RefPoint], at: usize) -> Out {
    r.load(1, plan, X0);
    let mut o = r.ask(X0, ControlRequestKind::StartPlan { plan_id: 1 });
    assert_eq!(o.reason(), ReplyReason::Ok);
    for p in &plan[1..at] {
        o = r.step(p.x1, p.v1, p.a1);
        assert!(o.events.is_empty(), "{:?}", o.kinds());
    }
    o
}

/// With perfect tracking mid-move, the accfb force is the feed-forward m1h a1 + m2h a2 and a
/// switch to the industrial loop with the same inputs must not change it.
#[test]
fn a_budget_degrade_mid_move_is_bumpless() {
    let mut r = Rig::holding(config());
    let plan = ramp(X0, X0 + 0.1, 400);
    let before = moving_until(&mut r, &plan, 200);
    let p = plan[200];
    let f = r.frame(p.x1, p.v1, p.a1);
    let o = r.run(Feed {
        frames: vec![f],
        age_ns: Some(1_500_000),
        ..Feed::default()
    });
    assert!(o.has(EventKind::Degraded));
    assert!(p.v1 > 0.3);
    // Consecutive accfb forces differ by m_tot da1 ~ 8 N here.
    let du = o.u() - before.u();
    assert!(du.abs() < 50.0, "{} -> {}: jump {du} N", before.u(), o.u());
}

#[test]
fn an_accelerometer_fault_mid_move_is_bumpless() {
    let mut r = Rig::holding(config());
    let plan = ramp(X0, X0 + 0.1, 400);
    let before = moving_until(&mut r, &plan, 200);
    let p = plan[200];
    let mut f = r.frame(p.x1, p.v1, p.a1);
    f.fault = FaultFlags::ACCELEROMETER;
    let o = r.run(Feed {
        frames: vec![f],
        ..Feed::default()
    });
    assert!(o.has(EventKind::AccelFault) && o.has(EventKind::Degraded));
    let du = o.u() - before.u();
    assert!(du.abs() < 50.0, "{} -> {}: jump {du} N", before.u(), o.u());
}

#[test]
fn a_latency_over_the_industrial_maximum_makes_a_controlled_stop() {
    let mut cfg = config();
    cfg.sensor_stale_ns = 20_000_000;
    let mut r = Rig::holding(cfg);
    // Degrade first (accfb never gets the industrial budget).
    let f = r.frame(X0, 0.0, 0.0);
    let o = r.run(Feed {
        frames: vec![f],
        age_ns: Some(2_000_000),
        ..Feed::default()
    });
    assert!(o.has(EventKind::Degraded));
    assert_eq!(r.ax.law(), LawKind::Industrial);
    // 2 ms is within the industrial budget: holding goes on.
    for _ in 0..5 {
        let o = r.step(X0, 0.0, 0.0);
        assert!(o.events.is_empty(), "{:?}", o.kinds());
    }

    let plan = ramp(X0, X0 + 0.1, 400);
    let moving = moving_until(&mut r, &plan, 200);
    let p = plan[200];
    let f = r.frame(p.x1, p.v1, p.a1);
    let o = r.run(Feed {
        frames: vec![f],
        age_ns: Some(7_000_000),
        ..Feed::default()
    });
    let kinds = o.kinds();
    assert_eq!(
        kinds,
        vec![EventKind::BudgetMaxExceeded, EventKind::ControlledStop],
        "an industrial breach is not a degradation"
    );
    assert_eq!(
        o.event(EventKind::ControlledStop).value,
        EventKind::BudgetMaxExceeded.code() as f64
    );
    assert_eq!(o.state(), AxisState::Stopping);
    assert_eq!(o.law(), LawCode::StopRamp);
    assert_eq!(o.cmd().law().unwrap(), LawCode::StopRamp);
    assert!(o.cmd().enabled());
    // The ramp: v from the reference at the breach down at 4 m/s^2.
    let v0 = o.telemetry.v1_ref;
    assert!(v0 > 0.3 && (v0 - p.v1).abs() < 1e-12);
    let _ = moving;
    let mut o = o;
    let mut n = 0;
    while o.state() == AxisState::Stopping {
        o = r.step(o.telemetry.x1_ref, o.telemetry.v1_ref, 0.0);
        if o.state() == AxisState::Stopping {
            assert_eq!(o.law(), LawCode::StopRamp);
        }
        n += 1;
        assert!(n < 1000);
    }
    assert_eq!(o.state(), AxisState::Stopped);
    assert_eq!(o.law(), LawCode::Industrial);
    assert_eq!(o.telemetry.v1_ref, 0.0);
    let expected = (v0 / (4.0 * 1e-3)).ceil() as usize;
    assert_eq!(n, expected, "cycles to rest = v0 / (decel Ts), rounded up");
}

// ---- 4. deadline misses ----

#[test]
fn three_missed_periods_in_a_row_stop_the_axis() {
    let mut r = Rig::holding(config());
    let plan = ramp(X0, X0 + 0.1, 400);
    moving_until(&mut r, &plan, 150);
    // Two periods missed, a cycle on time, two periods missed at once, on time: no stop.
    for (j, missed) in [1, 1, 0, 2, 0].into_iter().enumerate() {
        let p = plan[150 + j];
        let f = r.frame(p.x1, p.v1, p.a1);
        let o = r.run(Feed {
            frames: vec![f],
            missed,
            ..Feed::default()
        });
        assert_eq!(o.state(), AxisState::Moving, "cycle {j}");
        assert!(o.events.is_empty());
    }
    // One wake-up three periods late is three misses in a row.
    let p = plan[155];
    let f = r.frame(p.x1, p.v1, p.a1);
    let o = r.run(Feed {
        frames: vec![f],
        missed: 3,
        ..Feed::default()
    });
    assert_eq!(
        o.kinds(),
        vec![EventKind::DeadlineMisses, EventKind::ControlledStop]
    );
    assert_eq!(o.event(EventKind::DeadlineMisses).value, 3.0);
    assert_eq!(o.state(), AxisState::Stopping);
    assert_eq!(o.telemetry.deadline_misses, 7);
}

// ---- 5. stop and hold ----

/// Runs a stop requested with `kind` at sample 200 of the 0.1 m ramp; returns the telemetry of
/// the cycles from the request to the end of the ramp, and the final output.
fn stop_mid_move(r: &mut Rig, kind: ControlRequestKind) -> (Vec<Telemetry>, Out) {
    let plan = ramp(X0, X0 + 0.1, 400);
    let before = moving_until(r, &plan, 200);
    let mut tel = vec![before.telemetry];
    let p = plan[199];
    let f = r.frame(p.x1, p.v1, p.a1);
    let q = r.request(kind);
    let mut o = r.run(Feed {
        frames: vec![f],
        requests: vec![q],
        ..Feed::default()
    });
    assert_eq!(o.reason(), ReplyReason::Ok);
    assert!(o.has(EventKind::ControlledStop));
    tel.push(o.telemetry);
    while o.state() == AxisState::Stopping {
        let t = o.telemetry;
        o = r.step(t.x1_ref, t.v1_ref, 0.0);
        tel.push(o.telemetry);
        assert!(tel.len() < 1000);
    }
    (tel, o)
}

fn check_ramp(tel: &[Telemetry]) {
    let decel = 4.0;
    let dt = 1e-3;
    let v0 = tel[0].v1_ref;
    assert!(v0 > 0.3, "{v0}");
    for w in tel.windows(2) {
        let (a, b) = (&w[0], &w[1]);
        assert!(b.v1_ref <= a.v1_ref && b.v1_ref >= 0.0, "v monotone to 0");
        let dv = a.v1_ref - b.v1_ref;
        assert!(dv <= decel * dt + 1e-12, "decel at most 4 m/s^2: dv {dv}");
        let dx = b.x1_ref - a.x1_ref;
        if b.axis_state == AxisState::Stopping.code() {
            // Constant deceleration: the position is exactly the trapezoid of the speeds.
            assert!(
                (dx - 0.5 * (a.v1_ref + b.v1_ref) * dt).abs() < 1e-12,
                "dx {dx}"
            );
            assert_eq!(b.a1_ref, -decel);
            assert!((dv - decel * dt).abs() < 1e-12);
        } else {
            // The last step stops within the period: v^2 / (2 decel) from where it was.
            assert!(
                (dx - a.v1_ref * a.v1_ref / (2.0 * decel)).abs() < 1e-12,
                "last dx {dx}"
            );
        }
    }
    let last = tel[tel.len() - 1];
    assert_eq!(last.v1_ref, 0.0);
    // Distance to rest: v0^2 / (2 decel) from the last reference of the plan, exactly (the ramp
    // is played on the clock, in closed form).
    let d = last.x1_ref - tel[0].x1_ref;
    let d_cont = v0 * v0 / (2.0 * decel);
    assert!((d - d_cont).abs() < 1e-12, "{d} vs {d_cont}");
}

#[test]
fn stop_ramps_down_at_the_stop_deceleration_and_latches() {
    let mut r = Rig::holding(config());
    let (tel, o) = stop_mid_move(&mut r, ControlRequestKind::Stop);
    check_ramp(&tel);
    assert_eq!(o.state(), AxisState::Stopped);
    let x_stop = o.telemetry.x1_ref;
    for _ in 0..3 {
        let o = r.step(x_stop, 0.0, 0.0);
        assert_eq!(o.state(), AxisState::Stopped);
        assert_eq!(o.telemetry.x1_ref, x_stop);
        assert!(
            o.cmd().enabled(),
            "a stopped axis holds with the power stage on"
        );
    }
    let plan = ramp(x_stop, X0, 300);
    r.load(2, &plan, x_stop);
    let o = r.ask(x_stop, ControlRequestKind::StartPlan { plan_id: 2 });
    assert_eq!(o.reason(), ReplyReason::BadState, "latched until Reset");
    let o = r.ask(x_stop, ControlRequestKind::Stop);
    assert_eq!(o.reason(), ReplyReason::Ok);
    assert_eq!(o.state(), AxisState::Stopped);
    let o = r.ask(x_stop, ControlRequestKind::Reset);
    assert_eq!(o.reason(), ReplyReason::Ok);
    assert!(o.has(EventKind::Reset));
    assert_eq!(o.state(), AxisState::Holding);
    let o = r.ask(x_stop, ControlRequestKind::StartPlan { plan_id: 2 });
    assert_eq!(o.reason(), ReplyReason::Ok);
    assert_eq!(o.state(), AxisState::Moving);
}

#[test]
fn hold_ramps_down_the_same_way_and_ends_holding() {
    let mut r = Rig::holding(config());
    let (tel, o) = stop_mid_move(&mut r, ControlRequestKind::Hold);
    check_ramp(&tel);
    assert_eq!(o.state(), AxisState::Holding);
    let x = o.telemetry.x1_ref;
    let plan = ramp(x, X0, 300);
    r.load(2, &plan, x);
    let o = r.ask(x, ControlRequestKind::StartPlan { plan_id: 2 });
    assert_eq!(o.reason(), ReplyReason::Ok, "Holding is not latched");
}

#[test]
fn stop_while_holding_stops_in_one_cycle_and_stop_when_idle_is_refused() {
    let mut r = Rig::holding(config());
    let o = r.ask(X0, ControlRequestKind::Stop);
    assert_eq!(o.reason(), ReplyReason::Ok);
    assert_eq!(o.state(), AxisState::Stopped);
    assert_eq!(o.telemetry.x1_ref, X0);
    let mut idle = Rig::new(config());
    idle.step(X0, 0.0, 0.0);
    let o = idle.ask(X0, ControlRequestKind::Stop);
    assert_eq!(o.reason(), ReplyReason::BadState);
}

// ---- 6. drive and sensor faults ----

#[test]
fn a_drive_watchdog_trip_faults_until_reset_and_enable() {
    let mut r = Rig::holding(config());
    r.step(X0, 0.0, 0.0);
    let mut f = r.frame(X0, 0.0, 0.0);
    f.drive_status = DriveStatus::WATCHDOG_TRIPPED;
    let o = r.run(Feed {
        frames: vec![f],
        ..Feed::default()
    });
    assert_eq!(o.kinds(), vec![EventKind::DriveWatchdog, EventKind::Fault]);
    assert_eq!(o.state(), AxisState::Fault);
    assert!(!o.cmd().enabled());
    assert_eq!(o.u(), 0.0);
    for _ in 0..3 {
        let o = r.step(X0, 0.0, 0.0);
        assert_eq!(o.state(), AxisState::Fault);
        assert!(!o.cmd().enabled());
        assert!(o.events.is_empty(), "the fault is reported once");
    }
    let o = r.ask(X0, ControlRequestKind::Enable);
    assert_eq!(o.reason(), ReplyReason::Faulted);
    assert!(!o.cmd().enabled());
    let plan = ramp(X0, X0 + 0.01, 100);
    r.load(1, &plan, X0);
    let o = r.ask(X0, ControlRequestKind::StartPlan { plan_id: 1 });
    assert_eq!(o.reason(), ReplyReason::Faulted);
    let o = r.ask(X0, ControlRequestKind::Hold);
    assert_eq!(o.reason(), ReplyReason::BadState);
    let o = r.ask(X0, ControlRequestKind::Reset);
    assert_eq!(o.reason(), ReplyReason::Ok);
    assert_eq!(o.state(), AxisState::Idle);
    assert!(!o.cmd().enabled(), "Reset alone does not re-arm the drive");
    let o = r.ask(X0, ControlRequestKind::Enable);
    assert_eq!(o.reason(), ReplyReason::Ok);
    assert_eq!(o.state(), AxisState::Holding);
    assert!(o.cmd().enabled());
}

#[test]
fn a_drive_that_stays_off_while_commanded_on_faults_but_not_at_idle() {
    let mut r = Rig::new(config());
    let mut f = r.frame(X0, 0.0, 0.0);
    f.drive_status = DriveStatus::TORQUE_OFF | DriveStatus::WATCHDOG_TRIPPED;
    let o = r.run(Feed {
        frames: vec![f],
        ..Feed::default()
    });
    assert_eq!(o.state(), AxisState::Idle);
    assert!(o.events.is_empty());

    let off = |r: &mut Rig| {
        let mut f = r.frame(X0, 0.0, 0.0);
        f.drive_status = DriveStatus::TORQUE_OFF;
        r.run(Feed {
            frames: vec![f],
            ..Feed::default()
        })
    };
    // Slow to come on, but within the allowance: no fault, and the count starts again.
    let mut r = Rig::holding(config());
    for _ in 0..2 {
        for _ in 0..DRIVE_ENABLE_CYCLES {
            let o = off(&mut r);
            assert_eq!(o.state(), AxisState::Holding);
        }
        r.step(X0, 0.0, 0.0);
    }
    // One cycle more than allowed: the drive is not obeying.
    for i in 1..=DRIVE_ENABLE_CYCLES + 1 {
        let o = off(&mut r);
        if i <= DRIVE_ENABLE_CYCLES {
            assert_eq!(o.state(), AxisState::Holding, "cycle {i}");
        } else {
            assert_eq!(o.kinds(), vec![EventKind::DriveWatchdog, EventKind::Fault]);
            assert_eq!(o.state(), AxisState::Fault);
            assert!(!o.cmd().enabled());
        }
    }
}

#[test]
fn an_encoder_fault_faults_the_axis() {
    let mut r = Rig::holding(config());
    let plan = ramp(X0, X0 + 0.1, 400);
    moving_until(&mut r, &plan, 100);
    let mut f = r.frame(plan[100].x1, plan[100].v1, 0.0);
    f.fault = FaultFlags::ENCODER;
    let o = r.run(Feed {
        frames: vec![f],
        ..Feed::default()
    });
    assert_eq!(o.kinds(), vec![EventKind::EncoderFault, EventKind::Fault]);
    assert_eq!(o.event(EventKind::Fault).value, FaultFlags::ENCODER as f64);
    assert_eq!(o.state(), AxisState::Fault);
    assert!(!o.cmd().enabled());
    let o = r.ask(X0, ControlRequestKind::Reset);
    assert_eq!(o.state(), AxisState::Idle);
}

#[test]
fn a_drive_fault_faults_the_axis_and_a_held_axis_too() {
    // Moving: the drive's own fault (its power stage, an EtherCAT drive's fault bit) latches
    // Fault and disables it.
    let mut r = Rig::holding(config());
    let plan = ramp(X0, X0 + 0.1, 400);
    moving_until(&mut r, &plan, 100);
    let mut f = r.frame(plan[100].x1, plan[100].v1, 0.0);
    f.fault = FaultFlags::DRIVE;
    let o = r.run(Feed {
        frames: vec![f],
        ..Feed::default()
    });
    assert_eq!(o.kinds(), vec![EventKind::DriveFault, EventKind::Fault]);
    assert_eq!(o.event(EventKind::Fault).value, FaultFlags::DRIVE as f64);
    assert_eq!(o.state(), AxisState::Fault);
    assert!(!o.cmd().enabled());
    // Holding still: the same.
    let mut r = Rig::holding(config());
    let mut f = r.frame(X0, 0.0, 0.0);
    f.fault = FaultFlags::DRIVE;
    let o = r.run(Feed {
        frames: vec![f],
        ..Feed::default()
    });
    assert_eq!(o.kinds(), vec![EventKind::DriveFault, EventKind::Fault]);
    assert!(!o.cmd().enabled());
}

/// Holding at X0, then a frame with the accelerometer fault flag.
fn degraded_by_accel_fault(cfg: AxisConfig) -> (Rig, Out) {
    let mut r = Rig::holding(cfg);
    for _ in 0..3 {
        r.step(X0, 0.0, 0.0);
    }
    let mut f = r.frame(X0, 0.0, 0.0);
    f.fault = FaultFlags::ACCELEROMETER;
    let o = r.run(Feed {
        frames: vec![f],
        ..Feed::default()
    });
    (r, o)
}

#[test]
fn an_accelerometer_fault_degrades_accfb_and_the_acceleration_is_never_fed_back() {
    let (mut r, o) = degraded_by_accel_fault(config());
    assert_eq!(
        o.kinds(),
        vec![
            EventKind::AccelFault,
            EventKind::LawChanged,
            EventKind::Degraded
        ]
    );
    assert_eq!(
        o.event(EventKind::Degraded).value,
        EventKind::AccelFault.code() as f64
    );
    assert_eq!(o.state(), AxisState::Holding);
    assert_eq!(r.ax.law(), LawKind::Industrial);

    // Two copies with the same history from here on, one fed a wild acceleration: identical
    // forces.
    let (mut quiet, _) = degraded_by_accel_fault(config());
    for i in 0..50 {
        let x = X0 + 1e-5 * (i as f64 * 0.3).sin();
        let mut fa = r.frame(x, 0.0, 200.0 * (i as f64).cos());
        fa.fault = FaultFlags::ACCELEROMETER;
        let mut fq = quiet.frame(x, 0.0, 0.0);
        fq.fault = FaultFlags::ACCELEROMETER;
        let oa = r.run(Feed {
            frames: vec![fa],
            ..Feed::default()
        });
        let oq = quiet.run(Feed {
            frames: vec![fq],
            ..Feed::default()
        });
        assert_eq!(oa.u(), oq.u(), "cycle {i}");
        assert!(oa.u() != 0.0 || i == 0, "the position error does act");
        assert!(oa.events.is_empty(), "one degradation, reported once");
    }
    // Industrial configured: an accelerometer fault changes no law, and is still reported.
    let mut ind = config();
    ind.controller.law = LawKind::Industrial;
    let (r, o) = degraded_by_accel_fault(ind);
    assert_eq!(
        o.kinds(),
        vec![EventKind::AccelFault],
        "reported, nothing switched"
    );
    assert_eq!(r.ax.law(), LawKind::Industrial);
}

#[test]
fn an_accelerometer_fault_on_the_industrial_loop_is_reported_once_per_episode() {
    // Degraded first by a late frame (the budget), then the accelerometer fails.
    let mut r = Rig::holding(config());
    let f = r.frame(X0, 0.0, 0.0);
    r.run(Feed {
        frames: vec![f],
        age_ns: Some(1_500_000),
        ..Feed::default()
    });
    assert_eq!(r.ax.law(), LawKind::Industrial);
    let faulty = |r: &mut Rig| {
        let mut f = r.frame(X0, 0.0, 0.0);
        f.fault = FaultFlags::ACCELEROMETER;
        r.run(Feed {
            frames: vec![f],
            ..Feed::default()
        })
    };
    let o = faulty(&mut r);
    assert_eq!(o.kinds(), vec![EventKind::AccelFault]);
    for _ in 0..20 {
        assert!(faulty(&mut r).events.is_empty(), "one report per episode");
    }
    // A healthy frame ends the episode; the next fault is a new one.
    let o = r.step(X0, 0.0, 0.0);
    assert!(o.events.is_empty(), "{:?}", o.kinds());
    assert_eq!(faulty(&mut r).kinds(), vec![EventKind::AccelFault]);
    assert_eq!(
        r.ax.law(),
        LawKind::Industrial,
        "never back to acceleration feedback"
    );
    assert_eq!(r.ax.state(), AxisState::Holding);
}

#[test]
fn reset_restores_the_configured_law_after_a_degradation() {
    let mut r = Rig::holding(config());
    let f = r.frame(X0, 0.0, 0.0);
    r.run(Feed {
        frames: vec![f],
        age_ns: Some(1_500_000),
        ..Feed::default()
    });
    assert_eq!(r.ax.law(), LawKind::Industrial);
    // The next frame still reports the slow command's e2e latency: let it pass first.
    r.step(X0, 0.0, 0.0);
    let o = r.ask(X0, ControlRequestKind::Reset);
    assert_eq!(o.reason(), ReplyReason::Ok);
    assert!(o.has(EventKind::LawChanged) && o.has(EventKind::Reset));
    assert_eq!(
        o.event(EventKind::LawChanged).value,
        LawCode::Accfb.code() as f64
    );
    assert_eq!(r.ax.law(), LawKind::Accfb);
    assert_eq!(o.state(), AxisState::Holding);
}

// ---- 7. invalid inputs ----

#[test]
fn invalid_frames_chunks_and_requests_are_counted_and_never_acted_on() {
    let mut r = Rig::holding(config());
    let base = r.step(X0, 0.0, 0.0);
    let good_seq = r.frame_seq;

    // A NaN acceleration carrying a watchdog trip: rejected, so no fault.
    let mut f = r.frame(X0, 0.0, f64::NAN);
    f.drive_status = DriveStatus::WATCHDOG_TRIPPED;
    let o = r.run(Feed {
        frames: vec![f],
        ..Feed::default()
    });
    assert_eq!(r.ax.frame_gate().rejects.total(), 1);
    assert_eq!(o.telemetry.rejected_frames, 1);
    assert!(o.has(EventKind::SensorRejected));
    assert_eq!(o.state(), AxisState::Holding);
    assert!(
        o.command.is_none(),
        "no new valid frame: nothing to compute from"
    );
    assert_eq!(r.ax.frame_gate().last_seq, good_seq);

    // A repeat of the last accepted frame, then an out-of-stroke one.
    let mut rep = r.frame(X0, 0.0, 0.0);
    rep.seq = good_seq;
    let far = r.frame(5.0, 0.0, 0.0);
    let o = r.run(Feed {
        frames: vec![rep, far],
        ..Feed::default()
    });
    assert_eq!(r.ax.frame_gate().rejects.total(), 3);
    assert_eq!(
        o.kinds()
            .iter()
            .filter(|&&k| k == EventKind::SensorRejected)
            .count(),
        2
    );
    assert_eq!(o.state(), AxisState::Holding);

    // A chunk with count 0, one with count 65: the plan they belong to never completes.
    let plan = ramp(X0, X0 + 0.01, 64);
    let mut chunks = r.chunks(1, &plan, 1e-3);
    let mut zero = chunks[0];
    zero.count = 0;
    let mut big = chunks[0];
    big.count = PLAN_CHUNK_LEN as u32 + 1;
    big.seq += 1;
    chunks.clear();
    let f = r.frame(X0, 0.0, 0.0);
    r.run(Feed {
        frames: vec![f],
        chunks: vec![zero, big],
        ..Feed::default()
    });
    assert_eq!(r.ax.chunk_gate().rejects.total(), 2);
    assert_eq!(r.ax.chunk_gate().accepted, 0);
    let o = r.ask(X0, ControlRequestKind::StartPlan { plan_id: 1 });
    assert_eq!(o.reason(), ReplyReason::UnknownPlan);

    // A request of kind 99: counted, unanswered, nothing changes.
    let mut q = r.request(ControlRequestKind::Stop);
    q.kind = 99;
    let f = r.frame(X0, 0.0, 0.0);
    let o = r.run(Feed {
        frames: vec![f],
        requests: vec![q],
        ..Feed::default()
    });
    assert_eq!(r.ax.request_gate().rejects.total(), 1);
    assert!(o.replies.is_empty());
    assert_eq!(o.state(), AxisState::Holding);
    // A Stop whose plan_id is smuggled in: also refused by validation.
    let mut q = r.request(ControlRequestKind::Stop);
    q.plan_id = 3;
    let f = r.frame(X0, 0.0, 0.0);
    let o = r.run(Feed {
        frames: vec![f],
        requests: vec![q],
        ..Feed::default()
    });
    assert_eq!(r.ax.request_gate().rejects.total(), 2);
    assert_eq!(o.state(), AxisState::Holding);

    // Valid traffic still flows afterwards.
    let o = r.step(X0, 0.0, 0.0);
    assert!(o.cmd().enabled());
    assert_eq!(o.cmd().sensor_seq, r.frame_seq);
    assert_eq!(o.telemetry.x1_ref, base.telemetry.x1_ref);
}

#[test]
fn events_beyond_the_per_cycle_capacity_are_counted_and_reported_next_cycle() {
    let mut r = Rig::holding(config());
    let frames: Vec<SensorFrame> = (0..MAX_EVENTS_PER_CYCLE + 3)
        .map(|_| r.frame(f64::NAN, 0.0, 0.0))
        .collect();
    let o = r.run(Feed {
        frames,
        ..Feed::default()
    });
    assert_eq!(o.events.len(), MAX_EVENTS_PER_CYCLE);
    // The stale event of this cycle is one more dropped.
    assert_eq!(r.ax.events_dropped(), 4);
    let o = r.step(X0, 0.0, 0.0);
    let e = o.event(EventKind::EventsDropped);
    assert_eq!(e.value, 4.0);
    assert_eq!(r.ax.events_dropped(), 0);
    assert_eq!(o.telemetry.events as usize, MAX_EVENTS_PER_CYCLE + 4 + 1);
}

// ---- 8. stale frames ----

#[test]
fn a_repeated_frame_gives_no_command_and_one_stale_event() {
    let mut r = Rig::holding(config());
    let f = r.frame(X0, 0.0, 0.0);
    r.run(Feed {
        frames: vec![f],
        ..Feed::default()
    });
    let o = r.run(Feed {
        frames: vec![f],
        ..Feed::default()
    });
    assert!(o.command.is_none());
    assert!(o.has(EventKind::SensorStale));
    assert!(o.has(EventKind::SensorRejected));
    assert_eq!(o.state(), AxisState::Holding);
    // No frame at all next cycle: still stale, not reported again.
    let o = r.run(Feed::default());
    assert!(o.command.is_none());
    assert!(o.events.is_empty(), "{:?}", o.kinds());
    // A fresh frame ends it.
    let o = r.step(X0, 0.0, 0.0);
    assert!(o.cmd().enabled());
    assert!(o.events.is_empty());
}

#[test]
fn an_old_frame_is_stale() {
    let mut r = Rig::holding(config());
    let f = r.frame(X0, 0.0, 0.0);
    let o = r.run(Feed {
        frames: vec![f],
        age_ns: Some(2_000_001),
        ..Feed::default()
    });
    assert!(o.command.is_none());
    let e = o.event(EventKind::SensorStale);
    assert_eq!((e.value, e.limit), (2_000_001.0, 2_000_000.0));
}

#[test]
fn five_stale_cycles_in_a_row_fault_a_running_axis() {
    let mut r = Rig::holding(config());
    // Four stale cycles, then a fresh frame: the count starts again.
    for _ in 0..4 {
        let o = r.run(Feed::default());
        assert_eq!(o.state(), AxisState::Holding);
    }
    r.step(X0, 0.0, 0.0);
    for i in 1..=5 {
        let o = r.run(Feed::default());
        if i < 5 {
            assert!(o.command.is_none(), "no command from a stale frame");
            assert_eq!(o.state(), AxisState::Holding, "stale cycle {i}");
        } else {
            assert!(o.has(EventKind::Fault), "{:?}", o.kinds());
            assert_eq!(o.state(), AxisState::Fault);
            // Having given up, it tells the drive at once, frames or not.
            assert!(!o.cmd().enabled() && o.cmd().force == 0.0);
        }
    }
    let o = r.run(Feed::default());
    assert!(
        !o.cmd().enabled(),
        "and keeps telling it while no frame comes"
    );
    let o = r.step(X0, 0.0, 0.0);
    assert!(!o.cmd().enabled());
    assert_eq!(o.state(), AxisState::Fault);

    // While idle, lost frames are no fault (nothing is driven).
    let mut idle = Rig::new(config());
    idle.step(X0, 0.0, 0.0);
    for _ in 0..20 {
        let o = idle.run(Feed::default());
        assert_eq!(o.state(), AxisState::Idle);
    }
}

// ---- properties over random traffic ----

#[derive(Debug, Clone)]
enum Op {
    Frame {
        x1: f64,
        v1: f64,
        a2: f64,
        status: u32,
        fault: u32,
        age_us: u64,
        missed: u32,
    },
    Nothing,
    Request(u32, u8),
    Plan(u32),
    NanFrame,
}

fn op() -> impl Strategy<Value = Op> {
    prop_oneof![
        6 => (
            0.05..0.25f64,
            -0.5..0.5f64,
            -20.0..20.0f64,
            prop_oneof![8 => Just(DriveStatus::ENABLED), 1 => 0u32..64],
            prop_oneof![8 => Just(0u32), 1 => 0u32..64],
            prop_oneof![8 => 0u64..1000, 1 => 0u64..10_000],
            prop_oneof![8 => Just(0u32), 1 => 0u32..3],
        )
            .prop_map(|(x1, v1, a2, status, fault, age_us, missed)| Op::Frame {
                x1,
                v1,
                a2,
                status,
                fault,
                age_us,
                missed
            }),
        1 => Just(Op::Nothing),
        2 => (1u32..=8, 0u8..3).prop_map(|(k, l)| Op::Request(k, l)),
        1 => (1u32..4).prop_map(Op::Plan),
        1 => Just(Op::NanFrame),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// Whatever arrives: every output is a valid wire message (the rig checks), the force is
    /// within the drive's limit, the power stage is off unless the axis runs, a command is sent
    /// exactly when a fresh frame was used, every valid request is answered once.
    #[test]
    fn random_traffic_keeps_the_invariants(ops in proptest::collection::vec(op(), 1..400)) {
        let mut r = Rig::new(config());
        for op in ops {
            let mut feed = Feed::default();
            let mut fresh = false;
            let mut asked = 0;
            match op {
                Op::Frame { x1, v1, a2, status, fault, age_us, missed } => {
                    let mut f = r.frame(x1, v1, a2);
                    f.drive_status = status;
                    f.fault = fault;
                    feed.frames.push(f);
                    feed.age_ns = Some(age_us * 1000);
                    feed.missed = missed;
                    fresh = age_us * 1000 <= 2_000_000;
                }
                Op::Nothing => {}
                Op::Request(kind, law) => {
                    let mut q = r.request(ControlRequestKind::Hold);
                    q.kind = kind;
                    if kind == ControlRequestKind::SET_LAW {
                        q.law = law;
                    }
                    if kind == ControlRequestKind::START_PLAN {
                        q.plan_id = 1 + (law as u32 % 3);
                    }
                    asked = q.kind().is_ok() as usize;
                    feed.requests.push(q);
                }
                Op::Plan(id) => {
                    // Sometimes from the hold point, sometimes far from it.
                    let far = r.ax.frame_gate().last_seq.is_multiple_of(2);
                    let x0 = if far { 0.2 } else { X0 };
                    let pts = ramp(x0, x0 + 0.01, 130);
                    feed.chunks = r.chunks(id, &pts, 1e-3);
                }
                Op::NanFrame => {
                    feed.frames.push(r.frame(f64::NAN, 0.0, 0.0));
                }
            }
            // Time only moves forward: a late frame leaves the clock late (the age of the
            // next cycle's frames is at least what the clock ran ahead).
            let behind = r.previous_woke.saturating_sub(r.t());
            let age = feed.age_ns.unwrap_or(AGE).max(behind);
            feed.age_ns = Some(age);
            fresh = fresh && age <= 2_000_000;
            let o = r.run(feed);
            prop_assert_eq!(o.replies.len(), asked);
            // A command from every fresh frame; a faulted axis disables the drive every cycle.
            prop_assert_eq!(o.command.is_some(), fresh || o.state() == AxisState::Fault);
            let state = o.state();
            if let Some(c) = o.command {
                prop_assert!(c.force.abs() <= force_limit() * (1.0 + 1e-12));
                if matches!(state, AxisState::Idle | AxisState::Fault) {
                    prop_assert!(!c.enabled());
                    prop_assert_eq!(c.force, 0.0);
                } else {
                    prop_assert!(c.enabled());
                }
                let law = c.law().unwrap();
                prop_assert_eq!(law == LawCode::StopRamp, state == AxisState::Stopping);
            }
            prop_assert_eq!(r.ax.state(), state);
            prop_assert!(state != AxisState::Degraded, "not used as a motion state");
        }
    }
}

#[test]
fn the_rig_rejects_an_invalid_output() {
    // The validation the rig relies on does refuse a bad record (so the checks above can fail).
    let limits = Limits::from_plant(&PlantParams::default());
    let t = Telemetry {
        seq: 1,
        x1_ref: 5.0,
        ..Telemetry::default()
    };
    assert!(t.validate(0, &limits).is_err());
    let c = DriveCommand::new(1, 10, 2.0 * force_limit(), true, LawCode::Accfb, 1, 10);
    assert!(c.validate(0, &limits).is_err());
}

/// An event's `limit` is the bound its value was compared with; the degrade path reports it,
/// the stop path must too.
#[test]
fn a_stopping_budget_breach_reports_its_limit() {
    let mut cfg = config();
    cfg.sensor_stale_ns = 20_000_000;
    cfg.controller.law = LawKind::Industrial;
    let mut r = Rig::holding(cfg);
    let f = r.frame(X0, 0.0, 0.0);
    let o = r.run(Feed {
        frames: vec![f],
        age_ns: Some(7_000_000),
        ..Feed::default()
    });
    let b = o.event(EventKind::BudgetMaxExceeded);
    assert_eq!((b.value, b.limit), (7_000_000.0, INDUSTRIAL_MAX_NS as f64));

    let mut r2 = Rig::holding(config());
    let mut last = None;
    for _ in 0..3 {
        let f = r2.frame(X0, 0.0, 0.0);
        last = Some(r2.run(Feed {
            frames: vec![f],
            missed: 1,
            ..Feed::default()
        }));
    }
    let e = last.unwrap().event(EventKind::DeadlineMisses);
    assert_eq!((e.value, e.limit), (3.0, 3.0));
}

// ---- the plan follows the clock ----

/// A cycle that comes late (deadlines skipped) plays the plan's sample of its own sample
/// instant: the skipped samples are skipped, the plan is not shifted back in time.
#[test]
fn a_late_cycle_plays_the_plan_at_its_own_sample_instant() {
    let mut r = Rig::holding(config());
    let plan = ramp(X0, X0 + 0.1, 400);
    let o = moving_until(&mut r, &plan, 50);
    assert_eq!(o.telemetry.plan_index, 49);
    // Four deadlines pass without a cycle (a 4 ms stall), then one runs.
    r.k += 4;
    let p = plan[53];
    let o = r.step(p.x1, p.v1, p.a1);
    assert_eq!(o.telemetry.plan_index, 54, "the sample of this instant");
    assert_eq!(o.telemetry.x1_ref, plan[54].x1);
    assert_eq!(o.telemetry.sample_ns, T0 + (r.k - 1) * TS);
    let p = plan[54];
    let o = r.step(p.x1, p.v1, p.a1);
    assert_eq!(o.telemetry.plan_index, 55);
    assert_eq!(o.state(), AxisState::Moving);
}

/// The stop ramp is played on the same clock: after a late cycle it is where its constant
/// deceleration has brought it since it began.
#[test]
fn the_stop_ramp_follows_the_clock_through_a_late_cycle() {
    let mut r = Rig::holding(config());
    let plan = ramp(X0, X0 + 0.1, 400);
    let before = moving_until(&mut r, &plan, 200);
    let (x0, v0) = (before.telemetry.x1_ref, before.telemetry.v1_ref);
    let p = plan[199];
    let f = r.frame(p.x1, p.v1, p.a1);
    let q = r.request(ControlRequestKind::Stop);
    let o = r.run(Feed {
        frames: vec![f],
        requests: vec![q],
        ..Feed::default()
    });
    assert_eq!(o.state(), AxisState::Stopping);
    // Three deadlines skipped: this cycle is 5 periods after the ramp's origin.
    r.k += 3;
    let o = r.step(p.x1, 0.0, 0.0);
    let (decel, t) = (4.0, 5e-3);
    assert!((o.telemetry.v1_ref - (v0 - decel * t)).abs() < 1e-12);
    let x = x0 + v0 * t - 0.5 * decel * t * t;
    assert!(
        (o.telemetry.x1_ref - x).abs() < 1e-12,
        "{} vs {x}",
        o.telemetry.x1_ref
    );
}

/// The drive's held-command age, less one period, is a loop latency the budget checks: a
/// controller that woke late to a fresh frame is caught by it.
#[test]
fn a_held_command_older_than_the_budget_degrades_accfb() {
    let mut r = Rig::holding(config());
    let mut f = r.frame(X0, 0.0, 0.0);
    // The drive held the last command 3.5 ms past its sample: 2.5 ms of loop latency.
    f.held_cmd_age_ns = 3_500_000;
    let o = r.run(Feed {
        frames: vec![f],
        ..Feed::default()
    });
    let b = o.event(EventKind::BudgetMaxExceeded);
    assert_eq!((b.value, b.limit), (2_500_000.0, ACCFB_MAX_NS as f64));
    assert!(o.has(EventKind::Degraded));
    assert_eq!(o.telemetry.loop_latency_ns, 2_500_000);
    // One period of held age is the steady state: no latency beyond the frame's age.
    let mut f = r.frame(X0, 0.0, 0.0);
    f.held_cmd_age_ns = TS + 200;
    let o = r.run(Feed {
        frames: vec![f],
        ..Feed::default()
    });
    assert_eq!(
        o.telemetry.loop_latency_ns,
        AGE.max(o.telemetry.e2e_ns).max(200)
    );
}

/// The budget guards the loop through an enabled drive only: a late frame while the drive has
/// not yet followed the enable (no force of ours acts) is no breach; the same frame once the
/// drive reports enabled is.
#[test]
fn latency_before_the_drive_is_enabled_is_not_a_breach() {
    let mut r = Rig::holding(config());
    let late = |r: &mut Rig, status| {
        let mut f = r.frame(X0, 0.0, 0.0);
        f.drive_status = status;
        f.held_cmd_age_ns = 9_000_000;
        r.run(Feed {
            frames: vec![f],
            ..Feed::default()
        })
    };
    let o = late(&mut r, DriveStatus::TORQUE_OFF);
    assert!(!o.has(EventKind::BudgetMaxExceeded));
    assert_eq!(o.telemetry.loop_latency_ns, 0, "not checked");
    assert_eq!(o.state(), AxisState::Holding);
    let o = late(&mut r, DriveStatus::ENABLED);
    assert_eq!(o.event(EventKind::BudgetMaxExceeded).value, 8_000_000.0);
}

/// A reset after a fault far from where the axis stopped (the drive's quick stop ran on after
/// the fault) must not carry a transfer offset from the stale reference into the next enable.
#[test]
fn re_enabling_after_a_fault_commands_no_force_from_the_old_reference() {
    let mut r = Rig::holding(config());
    let plan = ramp(X0, X0 + 0.1, 400);
    moving_until(&mut r, &plan, 100);
    // Degraded, then an encoder fault: Fault, holding its reference where it faulted.
    let mut f = r.frame(X0, 0.0, 0.0);
    f.fault = ipc_types::messages::FaultFlags::ACCELEROMETER;
    r.run(Feed {
        frames: vec![f],
        ..Feed::default()
    });
    let mut f = r.frame(X0, 0.0, 0.0);
    f.fault = ipc_types::messages::FaultFlags::ENCODER;
    let o = r.run(Feed {
        frames: vec![f],
        ..Feed::default()
    });
    assert_eq!(o.state(), AxisState::Fault);
    // The drive stopped the axis 0.4 m further on.
    let far = X0 + 0.4;
    let o = r.ask(far, ControlRequestKind::Reset);
    assert_eq!(o.state(), AxisState::Idle);
    let o = r.ask(far, ControlRequestKind::Enable);
    assert_eq!(o.state(), AxisState::Holding);
    for _ in 0..20 {
        let o = r.step(far, 0.0, 0.0);
        assert!(o.u().abs() < 1.0, "holding where it is: u = {} N", o.u());
    }
}
