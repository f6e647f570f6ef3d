//! The supervisor's protocol without IPC: a fake link records what it sends, the test plays the
//! controller (replies, telemetry, events) and the launcher (commands) on a simulated clock.

use flexaxis_trajectory::supervisor::{
    Delivery, Link, Settings, Supervisor, START_LEAD_NS, START_TRIES,
};
use ipc_types::config::Config;
use ipc_types::messages::{
    AxisEvent, AxisState, ControlReply, ControlRequest, ControlRequestKind, EventKind, LawCode,
    Limits, PlanChunk, ReplyReason, SeqGate, SupervisorCommand, SupervisorCommandKind,
    SupervisorReply, Telemetry,
};
use ipc_types::{MoveMode, ProfileKind};

const TICK_NS: u64 = 2_000_000;

#[derive(Default)]
struct FakeLink {
    chunks: Vec<PlanChunk>,
    requests: Vec<(u64, ControlRequest)>,
    replies: Vec<SupervisorReply>,
    /// Refuse every other chunk send (a full plan buffer).
    flaky_chunks: bool,
    chunk_calls: u64,
    now: u64,
}

impl Link for FakeLink {
    fn send_chunk(&mut self, chunk: &PlanChunk) -> Delivery {
        self.chunk_calls += 1;
        if self.flaky_chunks && self.chunk_calls % 2 == 1 {
            return Delivery::Retry;
        }
        self.chunks.push(*chunk);
        Delivery::Delivered
    }
    fn send_request(&mut self, request: &ControlRequest) -> Delivery {
        self.requests.push((self.now, *request));
        Delivery::Delivered
    }
    fn send_reply(&mut self, reply: &SupervisorReply) -> Delivery {
        self.replies.push(*reply);
        Delivery::Delivered
    }
}

struct Harness {
    sup: Supervisor,
    link: FakeLink,
    now: u64,
    cmd_seq: u64,
    ctl_seq: u64,
    tel_seq: u64,
    ev_seq: u64,
    cycle: u64,
    answered: usize,
    /// Where the axis holds when enabled: the cycle's start unless a test says otherwise.
    hold_at: f64,
}

impl Harness {
    fn new(cfg: &Config) -> Self {
        Self {
            sup: Supervisor::new(Settings::from_config(cfg)),
            link: FakeLink::default(),
            now: 1_000_000_000,
            cmd_seq: 0,
            ctl_seq: 0,
            tel_seq: 0,
            ev_seq: 0,
            cycle: 0,
            answered: 0,
            hold_at: cfg.motion.start,
        }
    }

    fn tick(&mut self) {
        self.link.now = self.now;
        self.sup.tick(&mut self.link, self.now);
        self.now += TICK_NS;
    }

    fn command(&mut self, kind: SupervisorCommandKind) -> u64 {
        self.cmd_seq += 1;
        let id = 100 + self.cmd_seq;
        let c = SupervisorCommand::new(self.cmd_seq, self.now, id, kind);
        self.sup.on_command(&c, self.now);
        id
    }

    fn replies_to(&self, id: u64) -> Vec<SupervisorReply> {
        self.link
            .replies
            .iter()
            .filter(|r| r.request_id == id)
            .copied()
            .collect()
    }

    /// Answers every request not answered yet with `reason(kind)`; an accepted Enable is
    /// followed, as from a controller, by a telemetry record holding at `hold_at`.
    fn answer(&mut self, reason: impl Fn(ControlRequestKind) -> ReplyReason) {
        while self.answered < self.link.requests.len() {
            let (_, r) = self.link.requests[self.answered];
            self.answered += 1;
            self.ctl_seq += 1;
            let state = AxisState::Holding;
            let kind = r.kind().unwrap();
            let why = reason(kind);
            let reply = ControlReply::new(self.ctl_seq, self.now, r.request_id, why, state);
            self.sup.on_control_reply(&reply, self.now);
            if kind == ControlRequestKind::Enable && why == ReplyReason::Ok {
                let x = self.hold_at;
                self.telemetry(0, 0, x, AxisState::Holding);
            }
        }
    }

    fn telemetry(&mut self, plan_id: u32, index: u32, x: f64, state: AxisState) {
        self.tel_seq += 1;
        self.cycle += 1;
        let rec = Telemetry {
            seq: self.tel_seq,
            t_ns: self.now,
            cycle: self.cycle,
            x1: x,
            x1_ref: x,
            x2_ref: x,
            x2_true: x,
            truth_valid: 1,
            plan_id,
            plan_index: index,
            axis_state: state.code(),
            ..Telemetry::default()
        };
        self.sup.on_telemetry(&rec, self.now);
    }

    fn event(&mut self, kind: EventKind, value: f64) {
        self.ev_seq += 1;
        let ev = AxisEvent::new(self.ev_seq, self.now, self.cycle, kind, value, 0.0);
        self.sup.on_event(&ev, self.now);
    }

    fn requests_of(&self, code: u32) -> Vec<(u64, ControlRequest)> {
        self.link
            .requests
            .iter()
            .filter(|(_, r)| r.kind == code)
            .copied()
            .collect()
    }

    /// Ticks (answering with `reason`) until `cond` holds; at most `max_ticks`.
    fn run_until(
        &mut self,
        max_ticks: usize,
        reason: impl Fn(ControlRequestKind) -> ReplyReason + Copy,
        cond: impl Fn(&Self) -> bool,
    ) {
        for _ in 0..max_ticks {
            if cond(self) {
                return;
            }
            self.tick();
            self.answer(reason);
        }
        assert!(cond(self), "condition not reached in {max_ticks} ticks");
    }

    /// The samples of plan `plan_id` the link carried, reassembled (x1 only), checked complete.
    fn plan_x1(&self, plan_id: u32) -> Vec<f64> {
        let chunks: Vec<_> = self
            .link
            .chunks
            .iter()
            .filter(|c| c.plan_id == plan_id)
            .collect();
        let total = chunks[0].total_len as usize;
        let mut x = Vec::new();
        for c in &chunks {
            assert_eq!(c.first_index as usize, x.len());
            x.extend(c.valid_samples().iter().map(|s| s.x1));
        }
        assert_eq!(x.len(), total);
        assert!(chunks.last().unwrap().is_last());
        x
    }

    /// Plays plan `plan_id` like a controller: one telemetry record per 1 ms of the plan, and
    /// `hold_s` of holding after it.
    fn play(&mut self, plan_id: u32, hold_s: f64) {
        let x = self.plan_x1(plan_id);
        let hold = (hold_s * 1000.0) as usize;
        for k in 0..x.len() + hold {
            let i = k.min(x.len() - 1);
            let state = if k + 1 >= x.len() {
                AxisState::Holding
            } else {
                AxisState::Moving
            };
            self.telemetry(plan_id, i as u32, x[i], state);
            if k % 2 == 1 {
                self.tick();
                self.answer(|_| ReplyReason::Ok);
            }
        }
    }
}

fn ok(_: ControlRequestKind) -> ReplyReason {
    ReplyReason::Ok
}

#[test]
fn one_cycle_runs_out_and_back_with_valid_plans_on_schedule() {
    let cfg = Config::default();
    let mut h = Harness::new(&cfg);
    let id = h.command(SupervisorCommandKind::StartCycles { cycles: 1 });
    h.tick();
    let first = h.replies_to(id);
    assert_eq!(first.len(), 1);
    assert!(first[0].accepted() && first[0].cycles_done == 0);
    // Enable first, and nothing streamed before its reply.
    let enable = h.requests_of(ControlRequestKind::ENABLE);
    assert_eq!(enable.len(), 1);
    assert!(h.link.chunks.is_empty());
    h.answer(ok);
    h.run_until(500, ok, |h| {
        !h.requests_of(ControlRequestKind::START_PLAN).is_empty()
    });

    // Every chunk passes the controller's validation, in one sequence.
    let limits = Limits::from_plant(&cfg.plant.params());
    let mut gate = SeqGate::new();
    for c in &h.link.chunks {
        gate.check(c, &limits).unwrap();
    }
    let x = h.plan_x1(1);
    assert_eq!((x[0], *x.last().unwrap()), (0.0, 0.9));
    let starts = h.requests_of(ControlRequestKind::START_PLAN);
    let (t_start1, r1) = starts[0];
    assert_eq!(r1.plan_id, 1);

    h.play(1, 0.2);
    // The back move's plan follows the end of the first one, and starts half a period after it.
    h.run_until(2000, ok, |h| {
        h.requests_of(ControlRequestKind::START_PLAN).len() == 2
    });
    let x = h.plan_x1(2);
    assert_eq!((x[0], *x.last().unwrap()), (0.9, 0.0));
    let (t_start2, r2) = h.requests_of(ControlRequestKind::START_PLAN)[1];
    assert_eq!(r2.plan_id, 2);
    let half = 1_500_000_000;
    assert!(t_start2 >= t_start1 + half, "back move early");
    assert!(t_start2 <= t_start1 + half + 2 * TICK_NS, "back move late");
    for c in h.link.chunks.iter().filter(|c| c.plan_id == 2) {
        gate.check(c, &limits).unwrap();
    }
    assert_eq!(gate.gaps, 0);

    h.play(2, 1.5);
    h.run_until(1000, ok, |h| h.replies_to(id).len() == 2);
    let last = h.replies_to(id)[1];
    assert!(last.accepted(), "{last:?}");
    assert_eq!(last.cycles_done, 1);
    assert!(!h.sup.is_cycling());

    // One axis: every chunk is axis 0's, and the only file is moves.json.
    assert!(h.link.chunks.iter().all(|c| c.axis == 0));
    let files: Vec<String> = h.sup.move_files().map(|(name, _)| name).collect();
    assert_eq!(files, ["moves.json"]);
    let moves = h.sup.moves();
    assert_eq!(moves.len(), 2);
    for (m, (start, target)) in moves.iter().zip([(0.0, 0.9), (0.9, 0.0)]) {
        assert_eq!((m.start, m.target), (start, target));
        assert!(m.completed && m.refused.is_none(), "{m:?}");
        let metrics = m.metrics.as_ref().expect("metrics written");
        // The fake controller tracks perfectly: the motor settles when the reference does.
        assert_eq!(metrics["e1_max"], serde_json::json!(0.0));
        assert!(metrics["m_settle_0.2"].is_number());
        assert!(m.record_samples > 0 && m.record_samples <= 1500);
        assert!(m.late_s.unwrap() < 0.01);
    }
    let c = h.sup.counters();
    assert_eq!((c.moves_started, c.moves_completed), (2, 2));
    assert_eq!((c.controller_refusals, c.commands_refused), (0, 0));
    assert_eq!(h.sup.cycles_done_total(), 1);
    // The origin is the lead after the first plan was delivered: StartPlan 1 at least that late.
    assert!(t_start1 >= 1_000_000_000 + START_LEAD_NS);
}

#[test]
fn a_full_plan_buffer_delays_chunks_but_loses_none() {
    let mut h = Harness::new(&Config::default());
    h.link.flaky_chunks = true;
    h.command(SupervisorCommandKind::StartCycles { cycles: 1 });
    h.tick();
    h.answer(ok);
    h.run_until(2000, ok, |h| {
        !h.requests_of(ControlRequestKind::START_PLAN).is_empty()
    });
    let x = h.plan_x1(1);
    let n = x.len().div_ceil(64) as u64;
    // Every chunk was refused once and sent again with the same sequence number.
    let seqs: Vec<u64> = h.link.chunks.iter().map(|c| c.seq).collect();
    assert_eq!(seqs, (1..=n).collect::<Vec<_>>());
    assert_eq!(h.sup.counters().chunk_retries, n);
}

#[test]
fn out_of_order_malformed_and_duplicate_commands_are_refused_and_counted() {
    let mut h = Harness::new(&Config::default());
    let id = h.command(SupervisorCommandKind::StartCycles { cycles: 2 });
    let again = h.command(SupervisorCommandKind::StartCycles { cycles: 1 });
    h.tick();
    assert!(h.replies_to(id)[0].accepted());
    let r = h.replies_to(again);
    assert_eq!(r.len(), 1);
    assert_eq!(r[0].reason().unwrap(), ReplyReason::BadState);

    // A bad kind code.
    h.cmd_seq += 1;
    let mut bad = SupervisorCommand::new(h.cmd_seq, h.now, 555, SupervisorCommandKind::Stop);
    bad.kind = 99;
    h.sup.on_command(&bad, h.now);
    // The sequence number of an accepted command again: a duplicate, counted, not answered
    // (the first answer stands).
    let dup = SupervisorCommand::new(2, h.now, 556, SupervisorCommandKind::Stop);
    h.sup.on_command(&dup, h.now);
    h.tick();
    assert_eq!(
        h.replies_to(555)[0].reason().unwrap(),
        ReplyReason::BadRequest
    );
    assert!(h.replies_to(556).is_empty());
    assert_eq!(h.sup.counters().commands_refused, 3);
    assert!(h.sup.is_cycling(), "the running cycle is not disturbed");
}

#[test]
fn an_infeasible_cycle_is_refused_with_the_force_limit_text() {
    let mut cfg = Config::default();
    cfg.motion.mode = MoveMode::Load;
    cfg.motion.profile = ProfileKind::Scurve;
    cfg.motion.j_max = 500.0;
    let mut h = Harness::new(&cfg);
    let id = h.command(SupervisorCommandKind::StartCycles { cycles: 1 });
    h.tick();
    let r = h.replies_to(id);
    assert_eq!(r.len(), 1);
    assert_eq!(r[0].reason().unwrap(), ReplyReason::BadRequest);
    assert!(h.link.requests.is_empty() && h.link.chunks.is_empty());
    let m = &h.sup.moves()[0];
    let text = m.refused.as_deref().unwrap();
    assert!(
        text.contains("drive limit") && text.contains("load"),
        "{text}"
    );
    assert_eq!(h.sup.counters().commands_refused, 1);
}

#[test]
fn a_refused_start_ends_the_run_with_the_controller_reason() {
    let mut h = Harness::new(&Config::default());
    let id = h.command(SupervisorCommandKind::StartCycles { cycles: 3 });
    let refuse_start = |k: ControlRequestKind| match k {
        ControlRequestKind::StartPlan { .. } => ReplyReason::PlanInvalid,
        _ => ReplyReason::Ok,
    };
    h.run_until(2000, refuse_start, |h| h.replies_to(id).len() == 2);
    let last = h.replies_to(id)[1];
    assert_eq!(last.reason().unwrap(), ReplyReason::PlanInvalid);
    assert_eq!(last.cycles_done, 0);
    assert_eq!(h.requests_of(ControlRequestKind::START_PLAN).len(), 1);
    assert_eq!(h.sup.counters().controller_refusals, 1);
    let m = &h.sup.moves()[0];
    assert!(
        m.refused.as_deref().unwrap().contains("plan_invalid"),
        "{m:?}"
    );
}

#[test]
fn an_unknown_plan_is_retried_a_bounded_number_of_times() {
    let mut h = Harness::new(&Config::default());
    let id = h.command(SupervisorCommandKind::StartCycles { cycles: 1 });
    let unknown = |k: ControlRequestKind| match k {
        ControlRequestKind::StartPlan { .. } => ReplyReason::UnknownPlan,
        _ => ReplyReason::Ok,
    };
    h.run_until(5000, unknown, |h| h.replies_to(id).len() == 2);
    assert_eq!(
        h.requests_of(ControlRequestKind::START_PLAN).len(),
        START_TRIES as usize
    );
    assert_eq!(
        h.replies_to(id)[1].reason().unwrap(),
        ReplyReason::UnknownPlan
    );
}

#[test]
fn an_unanswered_enable_times_out() {
    let mut h = Harness::new(&Config::default());
    let id = h.command(SupervisorCommandKind::StartCycles { cycles: 1 });
    for _ in 0..1000 {
        h.tick();
    }
    let r = h.replies_to(id);
    assert_eq!(r.len(), 2);
    assert_eq!(r[1].reason().unwrap(), ReplyReason::Timeout);
    assert_eq!(h.sup.counters().request_timeouts, 1);
    assert!(h.link.chunks.is_empty());
}

#[test]
fn stop_while_playing_stops_the_controller_and_ends_cycling() {
    let mut h = Harness::new(&Config::default());
    let id = h.command(SupervisorCommandKind::StartCycles { cycles: 2 });
    h.run_until(2000, ok, |h| {
        !h.requests_of(ControlRequestKind::START_PLAN).is_empty()
    });
    h.tick();
    h.answer(ok);
    h.telemetry(1, 0, 0.0, AxisState::Moving);
    let stop = h.command(SupervisorCommandKind::Stop);
    h.run_until(2000, ok, |h| h.replies_to(id).len() == 2);
    assert_eq!(h.requests_of(ControlRequestKind::STOP).len(), 1);
    assert!(h.replies_to(stop)[0].accepted());
    let last = h.replies_to(id)[1];
    assert!(last.accepted() && last.cycles_done == 0, "{last:?}");
    assert_eq!(h.requests_of(ControlRequestKind::START_PLAN).len(), 1);
    assert!(!h.sup.moves()[0].completed);
    assert!(
        h.sup.moves()[0].metrics.is_some(),
        "the partial record is kept"
    );
}

#[test]
fn a_fault_event_ends_the_run_as_faulted() {
    let mut h = Harness::new(&Config::default());
    let id = h.command(SupervisorCommandKind::StartCycles { cycles: 1 });
    h.run_until(2000, ok, |h| {
        !h.requests_of(ControlRequestKind::START_PLAN).is_empty()
    });
    h.tick();
    h.answer(ok);
    h.event(EventKind::Fault, 1.0);
    h.run_until(2000, ok, |h| h.replies_to(id).len() == 2);
    assert_eq!(h.replies_to(id)[1].reason().unwrap(), ReplyReason::Faulted);
}

#[test]
fn set_law_and_idle_hold_are_forwarded_and_answered_with_the_controller_reason() {
    let mut h = Harness::new(&Config::default());
    let law = h.command(SupervisorCommandKind::SetLaw {
        law: LawCode::Industrial,
    });
    let hold = h.command(SupervisorCommandKind::Hold);
    h.tick();
    let sent = h.requests_of(ControlRequestKind::SET_LAW);
    assert_eq!(sent[0].1.law, LawCode::Industrial.code());
    h.answer(|k| match k {
        ControlRequestKind::Hold => ReplyReason::BadState,
        _ => ReplyReason::Ok,
    });
    h.tick();
    assert!(h.replies_to(law)[0].accepted());
    assert_eq!(
        h.replies_to(hold)[0].reason().unwrap(),
        ReplyReason::BadState
    );
}

#[test]
fn hold_while_cycling_finishes_the_move_then_ends() {
    let mut h = Harness::new(&Config::default());
    let id = h.command(SupervisorCommandKind::StartCycles { cycles: 5 });
    h.run_until(2000, ok, |h| {
        !h.requests_of(ControlRequestKind::START_PLAN).is_empty()
    });
    h.tick();
    h.answer(ok);
    let hold = h.command(SupervisorCommandKind::Hold);
    h.tick();
    assert!(h.replies_to(hold)[0].accepted());
    assert!(
        h.requests_of(ControlRequestKind::HOLD).is_empty(),
        "not forwarded"
    );
    h.play(1, 1.5);
    h.run_until(2000, ok, |h| h.replies_to(id).len() == 2);
    assert!(h.sup.moves()[0].completed);
    assert_eq!(h.sup.moves().len(), 1, "no further move");
    assert_eq!(h.requests_of(ControlRequestKind::START_PLAN).len(), 1);
}

#[test]
fn shutdown_stops_a_running_cycle_and_asks_to_exit() {
    let mut h = Harness::new(&Config::default());
    let id = h.command(SupervisorCommandKind::StartCycles { cycles: 1 });
    h.run_until(2000, ok, |h| {
        !h.requests_of(ControlRequestKind::START_PLAN).is_empty()
    });
    let down = h.command(SupervisorCommandKind::Shutdown);
    assert!(!h.sup.exit_requested());
    h.run_until(2000, ok, |h| h.sup.exit_requested());
    assert_eq!(h.requests_of(ControlRequestKind::STOP).len(), 1);
    assert!(h.replies_to(down)[0].accepted());
    assert_eq!(h.replies_to(id).len(), 2);
    // Nothing new is accepted afterwards.
    let late = h.command(SupervisorCommandKind::StartCycles { cycles: 1 });
    h.tick();
    assert_eq!(
        h.replies_to(late)[0].reason().unwrap(),
        ReplyReason::BadState
    );
}

/// Cycles started where the axis is not at their start (a run resumed after a stop) begin with
/// an approach move to the start, recorded as such and not counted as a cycle move.
#[test]
fn cycles_started_away_from_the_start_approach_it_first() {
    let cfg = Config::default();
    let mut h = Harness::new(&cfg);
    h.hold_at = 0.35;
    let id = h.command(SupervisorCommandKind::StartCycles { cycles: 1 });
    h.tick();
    h.answer(ok);
    h.run_until(500, ok, |h| {
        !h.requests_of(ControlRequestKind::START_PLAN).is_empty()
    });
    let x = h.plan_x1(1);
    assert_eq!((x[0], *x.last().unwrap()), (0.35, cfg.motion.start));
    assert_eq!(h.sup.moves()[0].direction.name(), "approach");
    h.play(1, 0.2);
    // Then the cycle's own moves, on their schedule from then on.
    h.run_until(2000, ok, |h| {
        h.requests_of(ControlRequestKind::START_PLAN).len() == 2
    });
    let x = h.plan_x1(2);
    assert_eq!(
        (x[0], *x.last().unwrap()),
        (cfg.motion.start, cfg.motion.target)
    );
    h.play(2, 0.2);
    h.run_until(4000, ok, |h| {
        h.requests_of(ControlRequestKind::START_PLAN).len() == 3
    });
    h.play(3, 1.5);
    h.run_until(1000, ok, |h| h.replies_to(id).len() == 2);
    let last = h.replies_to(id)[1];
    assert!(last.accepted());
    assert_eq!(last.cycles_done, 1, "the approach is not a cycle move");
    let dirs: Vec<&str> = h.sup.moves().iter().map(|m| m.direction.name()).collect();
    assert_eq!(dirs, ["approach", "out", "back"]);
}

/// Reset is forwarded and answered with the controller's reply, refused while cycling; Disable
/// ends cycling and is forwarded.
#[test]
fn reset_and_disable_are_forwarded() {
    let mut h = Harness::new(&Config::default());
    let r = h.command(SupervisorCommandKind::Reset);
    h.tick();
    assert_eq!(h.requests_of(ControlRequestKind::RESET).len(), 1);
    h.answer(ok);
    h.tick();
    assert!(h.replies_to(r)[0].accepted());

    let id = h.command(SupervisorCommandKind::StartCycles { cycles: 3 });
    h.tick();
    h.answer(ok);
    let refused = h.command(SupervisorCommandKind::Reset);
    h.tick();
    assert_eq!(
        h.replies_to(refused)[0].reason().unwrap(),
        ReplyReason::Busy
    );
    assert!(h.sup.is_cycling());
    let off = h.command(SupervisorCommandKind::Disable);
    h.run_until(2000, ok, |h| {
        h.replies_to(id).len() == 2 && !h.replies_to(off).is_empty()
    });
    assert_eq!(h.requests_of(ControlRequestKind::DISABLE).len(), 1);
    assert!(h.replies_to(off)[0].accepted());
    assert!(
        h.replies_to(id)[1].accepted(),
        "cycling ended by the supervisor"
    );
    assert!(!h.sup.is_cycling());
}

/// An axis the drive's quick stop left a little beyond the stroke is brought back in: the
/// approach starts where it is, within the measurement margin.
#[test]
fn an_approach_may_start_just_beyond_the_stroke() {
    let cfg = Config::default();
    let mut h = Harness::new(&cfg);
    h.hold_at = cfg.plant.stroke_min - 0.004;
    h.command(SupervisorCommandKind::StartCycles { cycles: 1 });
    h.tick();
    h.answer(ok);
    h.run_until(500, ok, |h| {
        !h.requests_of(ControlRequestKind::START_PLAN).is_empty()
    });
    let x = h.plan_x1(1);
    assert_eq!((x[0], *x.last().unwrap()), (h.hold_at, cfg.motion.start));
    assert!(h.sup.moves()[0].refused.is_none());
}
