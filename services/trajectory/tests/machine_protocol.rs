//! The supervisor serving a machine of several axes, without IPC: the paper's robot of
//! `launch/robot.toml` (X flexible coupled to Y, Y and Z rigid), a fake link recording what is
//! sent, the test playing the controller (one telemetry record per axis per cycle, machine-wide
//! replies, per-axis events) on a simulated clock.

use flexaxis_trajectory::supervisor::{
    moves_file_name, Delivery, Link, MoveEntry, Settings, Supervisor, APPROACH_TOLERANCE,
};
use flexaxis_trajectory::work_cycle::{plan_path, WorkCycle};
use ipc_types::budget::BudgetLimits;
use ipc_types::machine::MachineParams;
use ipc_types::machine_config::MachineConfig;
use ipc_types::messages::{
    AxisEvent, AxisState, ControlReply, ControlRequest, ControlRequestKind, EventKind, Limits,
    PlanChunk, ReplyReason, SeqGate, SupervisorCommand, SupervisorCommandKind, SupervisorReply,
    Telemetry,
};
use ipc_types::run::RunDescription;
use std::path::Path;

const TICK_NS: u64 = 2_000_000;

fn robot() -> MachineConfig {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../launch/robot.toml");
    MachineConfig::load(&path).unwrap()
}

#[derive(Default)]
struct FakeLink {
    chunks: Vec<PlanChunk>,
    /// (time, chunks delivered before it, request).
    requests: Vec<(u64, usize, ControlRequest)>,
    replies: Vec<SupervisorReply>,
    /// Refuse every third chunk send once (a full plan buffer).
    flaky_chunks: bool,
    chunk_calls: u64,
    now: u64,
}

impl Link for FakeLink {
    fn send_chunk(&mut self, chunk: &PlanChunk) -> Delivery {
        self.chunk_calls += 1;
        if self.flaky_chunks && self.chunk_calls % 3 == 1 {
            return Delivery::Retry;
        }
        self.chunks.push(*chunk);
        Delivery::Delivered
    }
    fn send_request(&mut self, request: &ControlRequest) -> Delivery {
        self.requests.push((self.now, self.chunks.len(), *request));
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
    n: usize,
    now: u64,
    cmd_seq: u64,
    ctl_seq: u64,
    tel_seq: u64,
    ev_seq: u64,
    cycle: u64,
    answered: usize,
    /// Where each axis holds when enabled.
    hold_at: Vec<f64>,
    /// The axis whose reply state a reply carries: every axis's state is the same here.
    state: AxisState,
}

impl Harness {
    fn new(mc: &MachineConfig) -> Self {
        let settings = Settings::from_machine_config(mc);
        Self {
            n: settings.axis_count(),
            hold_at: mc.machine.path.start.clone(),
            sup: Supervisor::new(settings),
            link: FakeLink::default(),
            now: 1_000_000_000,
            cmd_seq: 0,
            ctl_seq: 0,
            tel_seq: 0,
            ev_seq: 0,
            cycle: 0,
            answered: 0,
            state: AxisState::Holding,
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

    fn requests_of(&self, code: u32) -> Vec<(u64, usize, ControlRequest)> {
        self.link
            .requests
            .iter()
            .filter(|(_, _, r)| r.kind == code)
            .copied()
            .collect()
    }

    /// Answers every request not answered yet, once for the machine; an accepted Enable is
    /// followed by one holding record per axis at `hold_at`.
    fn answer(&mut self) {
        while self.answered < self.link.requests.len() {
            let (_, _, r) = self.link.requests[self.answered];
            self.answered += 1;
            self.ctl_seq += 1;
            let kind = r.kind().unwrap();
            let reply = ControlReply::new(
                self.ctl_seq,
                self.now,
                r.request_id,
                ReplyReason::Ok,
                self.state,
            );
            self.sup.on_control_reply(&reply, self.now);
            if kind == ControlRequestKind::Enable {
                let x = self.hold_at.clone();
                let states = vec![AxisState::Holding; self.n];
                self.cycle_records(0, &vec![0; self.n], &x, &states);
            }
        }
    }

    fn record(&self, axis: usize, plan_id: u32, index: u32, x: f64, state: AxisState) -> Telemetry {
        Telemetry {
            seq: self.tel_seq,
            t_ns: self.now,
            cycle: self.cycle,
            x1: x,
            x1_ref: x,
            x2_ref: x,
            // The truth of a rigid axis is not its load: the supervisor must not read it.
            x2_true: if axis == 0 { x } else { -7.0 },
            truth_valid: u8::from(axis == 0),
            plan_id,
            plan_index: index,
            axis_state: state.code(),
            axis: axis as u8,
            ..Telemetry::default()
        }
    }

    /// One control cycle: a record per axis, all with the same `cycle`.
    fn cycle_records(&mut self, plan_id: u32, index: &[u32], x: &[f64], states: &[AxisState]) {
        self.cycle += 1;
        for axis in 0..self.n {
            self.tel_seq += 1;
            let mut rec = self.record(axis, plan_id, index[axis], x[axis], states[axis]);
            // The verification laser sees the X load near its target only.
            if axis == 0 && (x[0] - 0.9).abs() < 0.01 {
                rec.laser = x[0];
                rec.laser_valid = 1;
            }
            self.sup.on_telemetry(&rec, self.now);
        }
    }

    fn event(&mut self, axis: u8, kind: EventKind, value: f64) {
        self.ev_seq += 1;
        let mut ev = AxisEvent::new(self.ev_seq, self.now, self.cycle, kind, value, 0.0);
        ev.axis = axis;
        self.sup.on_event(&ev, self.now);
    }

    fn run_until(&mut self, max_ticks: usize, cond: impl Fn(&Self) -> bool) {
        for _ in 0..max_ticks {
            if cond(self) {
                return;
            }
            self.tick();
            self.answer();
        }
        assert!(cond(self), "condition not reached in {max_ticks} ticks");
    }

    fn starts(&self) -> usize {
        self.requests_of(ControlRequestKind::START_PLAN).len()
    }

    /// Axis `axis`'s samples of plan `plan_id` as the link carried them (x1), checked
    /// complete and in order.
    fn plan_x1(&self, plan_id: u32, axis: u8) -> Vec<f64> {
        let chunks: Vec<_> = self
            .link
            .chunks
            .iter()
            .filter(|c| c.plan_id == plan_id && c.axis == axis)
            .collect();
        assert!(
            !chunks.is_empty(),
            "no chunk of plan {plan_id} for axis {axis}"
        );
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

    /// Plays plan `plan_id` on every axis in lockstep: one cycle of records per 1 ms, each axis
    /// holding from its last sample on, then `hold_s` of holding. An axis in `late` keeps
    /// reporting `Moving` (short of its last index) until `release` is called.
    fn play(&mut self, plan_id: u32, hold_s: f64, late: Option<usize>) {
        let xs: Vec<Vec<f64>> = (0..self.n)
            .map(|a| self.plan_x1(plan_id, a as u8))
            .collect();
        let len = xs[0].len();
        let hold = (hold_s * 1000.0) as usize;
        for k in 0..len + hold {
            let i = k.min(len - 1);
            let mut index = vec![i as u32; self.n];
            let mut states = vec![
                if k + 1 >= len {
                    AxisState::Holding
                } else {
                    AxisState::Moving
                };
                self.n
            ];
            if let Some(a) = late {
                index[a] = (len - 2) as u32;
                states[a] = AxisState::Moving;
            }
            let x: Vec<f64> = xs.iter().map(|v| v[i]).collect();
            self.cycle_records(plan_id, &index, &x, &states);
            if k % 2 == 1 {
                self.tick();
                self.answer();
            }
        }
    }
}

fn robot_files(h: &Harness) -> Vec<(String, Vec<MoveEntry>)> {
    h.sup
        .move_files()
        .map(|(name, m)| (name, m.to_vec()))
        .collect()
}

/// The robot's work cycle: every axis's chunks under one plan id, one StartPlan per move once
/// all are delivered, the move ending when every axis has reported its end, a record per axis.
#[test]
fn the_robot_runs_its_cycle_with_one_plan_id_and_one_start_per_move() {
    let mc = robot();
    let mut h = Harness::new(&mc);
    assert_eq!(h.n, 3);
    h.link.flaky_chunks = true;
    let id = h.command(SupervisorCommandKind::StartCycles { cycles: 1 });
    h.tick();
    assert!(h.replies_to(id)[0].accepted());
    h.answer();
    h.run_until(2000, |h| h.starts() == 1);

    // Every axis's chunks of plan 1, one sequence, each valid for its own axis.
    let limits: Vec<Limits> = mc
        .machine
        .axes
        .iter()
        .map(|a| Limits::from_axis(&a.plant))
        .collect();
    let mut gate = SeqGate::new();
    for c in &h.link.chunks {
        assert_eq!(c.plan_id, 1);
        gate.check(c, &limits[c.axis as usize]).unwrap();
    }
    assert_eq!(gate.gaps, 0);
    let (_, delivered, start) = h.requests_of(ControlRequestKind::START_PLAN)[0];
    assert_eq!(start.plan_id, 1);
    assert_eq!(
        delivered,
        h.link.chunks.len(),
        "StartPlan after every chunk"
    );
    assert!(h.sup.counters().chunk_retries > 0);
    let plan = plan_path(&mc.machine, 1e-3).unwrap();
    for (axis, (from, to)) in [(0.0, 0.9), (0.0, 0.4), (0.315, 0.315)]
        .into_iter()
        .enumerate()
    {
        let x = h.plan_x1(1, axis as u8);
        assert_eq!((x[0], *x.last().unwrap()), (from, to), "axis {axis}");
        let want: Vec<f64> = plan.axis_samples(axis).iter().map(|s| s.x1).collect();
        assert_eq!(x, want, "axis {axis} streams its own plan");
    }
    assert!(h.plan_x1(1, 2).iter().all(|&z| z == 0.315), "Z holds");

    // X and Y end, Z does not yet: the move is not over, nothing new is streamed.
    h.play(1, 0.3, Some(2));
    for _ in 0..200 {
        h.tick();
        h.answer();
    }
    assert!(!h.sup.moves()[0].completed);
    assert!(h.link.chunks.iter().all(|c| c.plan_id == 1));
    // Z's PlanCompleted event ends it.
    h.event(2, EventKind::PlanCompleted, 1.0);
    assert!(h.sup.moves()[0].completed);
    h.run_until(2000, |h| h.starts() == 2);
    for (axis, (from, to)) in [(0.9, 0.0), (0.4, 0.0), (0.315, 0.315)]
        .into_iter()
        .enumerate()
    {
        let x = h.plan_x1(2, axis as u8);
        assert_eq!((x[0], *x.last().unwrap()), (from, to), "axis {axis}");
    }
    assert_eq!(
        h.requests_of(ControlRequestKind::START_PLAN)[1].2.plan_id,
        2
    );
    h.play(2, 1.5, None);
    h.run_until(1000, |h| h.replies_to(id).len() == 2);
    let last = h.replies_to(id)[1];
    assert!(last.accepted() && last.cycles_done == 1, "{last:?}");
    assert_eq!(h.starts(), 2, "one StartPlan per move for the machine");

    let files = robot_files(&h);
    let names: Vec<&str> = files.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(names, ["moves.json", "moves_y.json", "moves_z.json"]);
    let ends = [
        [(0.0, 0.9), (0.9, 0.0)],
        [(0.0, 0.4), (0.4, 0.0)],
        [(0.315, 0.315); 2],
    ];
    for (axis, (name, moves)) in files.iter().enumerate() {
        assert_eq!(moves.len(), 2, "{name}");
        for (k, m) in moves.iter().enumerate() {
            assert_eq!((m.start, m.target), ends[axis][k], "{name} {k}");
            assert_eq!(m.plan_id, k as u32 + 1);
            assert_eq!(m.mode, "motor");
            assert_eq!(
                m.plan_len, files[0].1[k].plan_len,
                "one length for every axis"
            );
            assert_eq!(m.scheduled_t_ns, files[0].1[k].scheduled_t_ns);
            assert!(m.completed && m.refused.is_none(), "{name} {m:?}");
            let metrics = m.metrics.as_ref().unwrap();
            assert_eq!(metrics["e1_max"], serde_json::json!(0.0), "{name}");
            assert!(m.record_samples > 1000, "{name}: {}", m.record_samples);
            let laser = m.laser.unwrap();
            if axis == 0 && k == 0 {
                assert!(laser.laser_samples > 0 && laser.laser_res_amp.is_some());
            } else if axis > 0 {
                assert_eq!(
                    (laser.laser_samples, laser.laser_res_amp),
                    (0, None),
                    "{name}"
                );
            }
        }
    }
    // Each axis's peak force from its own plan.
    assert_eq!(files[0].1[0].plan_peak_force, plan.peak_force[0]);
    assert_eq!(files[1].1[0].plan_peak_force, plan.peak_force[1]);
    assert_eq!(files[2].1[0].plan_peak_force, 0.0, "Z does not move");
    // A rigid axis's load is its mass: its load metrics are its motor metrics, whatever the
    // truth fields hold.
    let y = files[1].1[0].metrics.as_ref().unwrap();
    assert!(y["l_settle_0.2"].is_number());
    assert_eq!(y["l_settle_0.2"], y["m_settle_0.2"]);
    assert_eq!(y["e2_max"], serde_json::json!(0.0));
    let c = h.sup.counters();
    assert_eq!((c.moves_started, c.moves_completed), (2, 2));
    assert_eq!((c.inputs_rejected, c.axis_out_of_range), (0, 0));
    assert_eq!(moves_file_name(0, "x"), "moves.json");
}

/// Every axis must report its end; the end of one is not the end of the move, whichever way
/// each reports it.
#[test]
fn a_move_ends_only_when_every_axis_has_ended() {
    let mc = robot();
    let mut h = Harness::new(&mc);
    h.command(SupervisorCommandKind::StartCycles { cycles: 1 });
    h.tick();
    h.answer();
    h.run_until(2000, |h| h.starts() == 1);
    h.tick();
    h.answer();
    // X by its PlanCompleted event, Y by a record at its last index; Z still moving.
    let len = h.plan_x1(1, 0).len() as u32;
    h.event(0, EventKind::PlanCompleted, 1.0);
    h.cycle_records(
        1,
        &[10, len - 1, 10],
        &[0.01, 0.4, 0.315],
        &[AxisState::Moving; 3],
    );
    // Another plan's completion, and an axis's second report, change nothing.
    h.event(2, EventKind::PlanCompleted, 9.0);
    h.event(0, EventKind::PlanCompleted, 1.0);
    assert!(!h.sup.moves()[0].completed);
    h.cycle_records(
        1,
        &[len - 1, len - 1, len - 1],
        &[0.9, 0.4, 0.315],
        &[AxisState::Holding; 3],
    );
    assert!(h.sup.axis_moves(2)[0].completed);
}

/// Enabled away from the cycle's start: one approach along the straight line from the held
/// positions, on every axis, recorded as `approach` in every file; none when every axis is
/// within the tolerance.
#[test]
fn an_axis_away_from_the_start_brings_one_approach_move_for_the_machine() {
    let mc = robot();
    let mut h = Harness::new(&mc);
    h.hold_at = vec![0.2, 0.1, 0.3];
    let id = h.command(SupervisorCommandKind::StartCycles { cycles: 1 });
    h.tick();
    h.answer();
    h.run_until(2000, |h| h.starts() == 1);
    for (axis, (from, to)) in [(0.2, 0.0), (0.1, 0.0), (0.3, 0.315)]
        .into_iter()
        .enumerate()
    {
        let x = h.plan_x1(1, axis as u8);
        assert_eq!((x[0], *x.last().unwrap()), (from, to), "axis {axis}");
    }
    // On the straight line: every axis the same fraction of its way at every sample.
    let xs: Vec<Vec<f64>> = (0..3).map(|a| h.plan_x1(1, a)).collect();
    for k in (0..xs[0].len()).step_by(97) {
        let fx = (xs[0][k] - 0.2) / -0.2;
        let fy = (xs[1][k] - 0.1) / -0.1;
        let fz = (xs[2][k] - 0.3) / 0.015;
        assert!(
            (fx - fy).abs() < 1e-9 && (fx - fz).abs() < 1e-9,
            "sample {k}"
        );
    }
    h.play(1, 0.2, None);
    h.run_until(2000, |h| h.starts() == 2);
    h.play(2, 0.2, None);
    h.run_until(4000, |h| h.starts() == 3);
    h.play(3, 1.5, None);
    h.run_until(1000, |h| h.replies_to(id).len() == 2);
    assert_eq!(
        h.replies_to(id)[1].cycles_done,
        1,
        "the approach is not a cycle move"
    );
    for (name, moves) in robot_files(&h) {
        let dirs: Vec<&str> = moves.iter().map(|m| m.direction.name()).collect();
        assert_eq!(dirs, ["approach", "out", "back"], "{name}");
        assert!(moves.iter().all(|m| m.completed), "{name}");
    }
    assert_eq!(h.sup.axis_moves(2)[0].start, 0.3);

    // Within the tolerance on every axis: straight to the cycle.
    let mut h = Harness::new(&mc);
    h.hold_at = vec![0.4 * APPROACH_TOLERANCE, -0.4 * APPROACH_TOLERANCE, 0.315];
    h.command(SupervisorCommandKind::StartCycles { cycles: 1 });
    h.tick();
    h.answer();
    h.run_until(2000, |h| h.starts() == 1);
    assert_eq!(h.sup.moves()[0].direction.name(), "out");
}

/// The approach waits for every axis's position: holding records of only some axes do not
/// start it.
#[test]
fn locating_waits_for_every_axis() {
    let mc = robot();
    let mut h = Harness::new(&mc);
    h.n = 2; // the fake controller reports X and Y only
    h.command(SupervisorCommandKind::StartCycles { cycles: 1 });
    h.tick();
    h.answer();
    for _ in 0..100 {
        h.tick();
    }
    assert!(h.link.chunks.is_empty(), "streamed without Z's position");
    h.n = 3;
    h.cycle_records(0, &[0; 3], &[0.0, 0.0, 0.315], &[AxisState::Holding; 3]);
    h.run_until(2000, |h| h.starts() == 1);
}

/// A record or an event naming an axis the machine does not have is rejected and counted, and
/// changes nothing.
#[test]
fn a_record_of_an_axis_beyond_the_machine_is_rejected_and_counted() {
    let mc = robot();
    let mut h = Harness::new(&mc);
    h.command(SupervisorCommandKind::StartCycles { cycles: 1 });
    h.tick();
    // A holding record of axis 3 right after Enable: not a position of the machine.
    h.answered = h.link.requests.len();
    let (_, _, enable) = h.link.requests[0];
    h.ctl_seq += 1;
    let reply = ControlReply::new(
        h.ctl_seq,
        h.now,
        enable.request_id,
        ReplyReason::Ok,
        AxisState::Holding,
    );
    h.sup.on_control_reply(&reply, h.now);
    h.tel_seq += 1;
    let bad = h.record(3, 0, 0, 0.0, AxisState::Holding);
    h.sup.on_telemetry(&bad, h.now);
    h.event(7, EventKind::Fault, 1.0);
    let c = *h.sup.counters();
    assert_eq!((c.inputs_rejected, c.axis_out_of_range), (2, 2));
    assert!(h.sup.is_cycling(), "the fault of no axis ends nothing");
    // The real axes' records still count, the sequence goes on.
    h.cycle_records(0, &[0; 3], &[0.0, 0.0, 0.315], &[AxisState::Holding; 3]);
    h.run_until(2000, |h| h.starts() == 1);
    assert_eq!(h.sup.counters().inputs_rejected, 2);
    let gate = h.sup.gates()[2].1;
    assert_eq!(gate.accepted, 3);
}

/// A stop on one axis: the controller stops the machine and reports every axis Stopping then
/// Stopped; the run ends as today's stop does (refused `BadState`, no cycle done, the partial
/// records of every axis kept).
#[test]
fn a_stop_on_one_axis_ends_the_run_like_a_single_axis_stop() {
    let mc = robot();
    let mut h = Harness::new(&mc);
    let id = h.command(SupervisorCommandKind::StartCycles { cycles: 2 });
    h.tick();
    h.answer();
    h.run_until(2000, |h| h.starts() == 1);
    h.tick();
    h.answer();
    for k in 0..50u32 {
        h.cycle_records(1, &[k; 3], &[0.0, 0.0, 0.315], &[AxisState::Moving; 3]);
    }
    // Y's budget trips: it stops first, the others follow in the same cycle.
    h.cycle_records(
        1,
        &[50; 3],
        &[0.0, 0.0, 0.315],
        &[AxisState::Moving, AxisState::Stopping, AxisState::Moving],
    );
    h.state = AxisState::Stopping;
    for k in 51..80u32 {
        h.cycle_records(1, &[k; 3], &[0.0, 0.0, 0.315], &[AxisState::Stopping; 3]);
    }
    h.cycle_records(1, &[80; 3], &[0.0, 0.0, 0.315], &[AxisState::Stopped; 3]);
    h.run_until(2000, |h| h.replies_to(id).len() == 2);
    let last = h.replies_to(id)[1];
    assert_eq!(last.reason().unwrap(), ReplyReason::BadState);
    assert_eq!(last.cycles_done, 0);
    assert_eq!(h.starts(), 1);
    for (name, moves) in robot_files(&h) {
        assert_eq!(moves.len(), 1, "{name}");
        assert!(!moves[0].completed, "{name}");
        assert!(
            moves[0].metrics.is_some(),
            "{name}: the partial record is kept"
        );
        assert!(moves[0].record_samples >= 50, "{name}");
    }
    assert!(!h.sup.is_cycling());
}

/// The settings of a machine: each axis's plausibility bounds, the controller's period, the
/// work cycle's paths out and back.
#[test]
fn settings_of_the_robot() {
    let mc = robot();
    let s = Settings::from_machine_config(&mc);
    assert_eq!(s.dt, 1e-3);
    assert_eq!(s.period_s, 3.0);
    assert_eq!(s.record_s, 1.5);
    assert_eq!(s.limits.len(), 3);
    for (l, a) in s.limits.iter().zip(&mc.machine.axes) {
        assert_eq!(*l, Limits::from_axis(&a.plant));
    }
    assert!(s.limits[1].force_limit < 5001.0);
    assert!((s.limits[1].position_max - 0.55).abs() < 1e-12);
    let cycle = WorkCycle::new(s.machine.path.clone(), 1, s.period_s).unwrap();
    let back = cycle.plan_path(1, &s.machine, s.dt).unwrap();
    let reversed = MachineParams {
        axes: mc.machine.axes.clone(),
        path: ipc_types::machine::PathParams {
            start: mc.machine.path.target.clone(),
            target: mc.machine.path.start.clone(),
            ..mc.machine.path.clone()
        },
    };
    assert_eq!(back, plan_path(&reversed, s.dt).unwrap());
}

/// The settings of the run description are those of its machine, with the limits the launcher
/// put in it.
#[test]
fn settings_from_the_run_description() {
    let mc = robot();
    let budgets = vec![BudgetLimits::from_margins(Some(2.7e-3), Some(13e-3), 2.0); 3];
    let mut run = RunDescription::new(&mc, &budgets).unwrap();
    assert_eq!(Settings::from_run(&run), Settings::from_machine_config(&mc));
    run.axes[2].limits.position_max = 0.4;
    let s = Settings::from_run(&run);
    assert_eq!(
        s.limits[2].position_max, 0.4,
        "the launcher's limits, not re-derived"
    );
    assert_eq!(s.machine, mc.machine);
}

/// A `MachineStop` event (another axis stopped, this one follows along the path) ends the run
/// as a stop.
#[test]
fn a_machine_stop_event_ends_the_run_as_a_stop() {
    let mc = robot();
    let mut h = Harness::new(&mc);
    let id = h.command(SupervisorCommandKind::StartCycles { cycles: 1 });
    h.tick();
    h.answer();
    h.run_until(2000, |h| h.starts() == 1);
    h.tick();
    h.answer();
    h.cycle_records(1, &[0; 3], &[0.0, 0.0, 0.315], &[AxisState::Moving; 3]);
    h.event(0, EventKind::MachineStop, 1.0);
    h.run_until(2000, |h| h.replies_to(id).len() == 2);
    assert_eq!(h.replies_to(id)[1].reason().unwrap(), ReplyReason::BadState);
    assert!(!h.sup.moves()[0].completed);
}
