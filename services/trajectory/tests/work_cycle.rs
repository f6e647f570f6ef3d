//! The work cycle as pure logic: plan chunking (the chunks reassemble to the plan and pass the
//! receiver's validation), the out/back sequence and its timing, the refusal of an infeasible
//! move, and the metrics of a move recorded from a synthetic telemetry stream.

use flexaxis_trajectory::metrics::{self, TraceView};
use flexaxis_trajectory::plan::Plan;
use flexaxis_trajectory::work_cycle::{
    chunk_count, chunks, laser_metrics, metrics_json, path_chunk, plan_move, CycleError, CycleMove,
    Direction, MoveRecorder, Pushed, WorkCycle,
};
use flexaxis_trajectory::PlanError;
use ipc_types::config::Config;
use ipc_types::machine_config::MachineConfig;
use ipc_types::messages::{AxisState, Limits, PlanMode, SeqGate, Telemetry, PLAN_CHUNK_LEN};
use ipc_types::{MoveMode, MoveParams, PlantParams, ProfileKind};
use proptest::prelude::*;

const DT: f64 = 1e-3;

fn mv(mode: MoveMode, profile: ProfileKind, start: f64, target: f64, j_max: f64) -> MoveParams {
    MoveParams {
        mode,
        profile,
        start,
        target,
        j_max,
        ..MoveParams::default()
    }
}

/// Streams `plan` through a receiver's gate and reassembles it; panics on any reject.
fn reassemble(plan: &Plan, plan_id: u32, first_seq: u64) -> Vec<[f64; 4]> {
    let limits = Limits::from_plant(&PlantParams::default());
    let mut gate = SeqGate {
        last_seq: first_seq - 1,
        ..SeqGate::new()
    };
    let mut out = Vec::new();
    let all: Vec<_> = chunks(plan, plan_id, first_seq, 77).collect();
    assert_eq!(all.len(), chunk_count(plan.len()));
    for (k, c) in all.iter().enumerate() {
        gate.check(c, &limits)
            .unwrap_or_else(|e| panic!("chunk {k} rejected: {e}"));
        assert_eq!(c.plan_id, plan_id);
        assert_eq!(c.first_index as usize, out.len(), "chunks in order, no gap");
        assert_eq!(c.total_len as usize, plan.len());
        assert_eq!(c.mode().unwrap(), PlanMode::from(plan.mode));
        assert_eq!(
            (c.dt, c.start, c.target),
            (plan.dt, plan.start, plan.target)
        );
        assert_eq!(c.is_last(), k + 1 == all.len());
        assert!(c.samples[c.count as usize..]
            .iter()
            .all(|s| *s == Default::default()));
        out.extend(c.valid_samples().iter().map(|s| [s.x1, s.v1, s.a1, s.x2]));
    }
    assert_eq!(gate.gaps, 0);
    out
}

fn samples_of(plan: &Plan) -> Vec<[f64; 4]> {
    plan.samples
        .iter()
        .map(|s| [s.x1, s.v1, s.a1, s.x2])
        .collect()
}

#[test]
fn chunks_of_the_paper_moves_reassemble_exactly_and_validate() {
    let plant = PlantParams::default();
    for m in [
        mv(MoveMode::Motor, ProfileKind::Scurve, 0.0, 0.9, 500.0),
        mv(MoveMode::Motor, ProfileKind::Scurve, 0.9, 0.0, 50.0),
        mv(MoveMode::Load, ProfileKind::Smooth, 0.0, 0.9, 500.0),
        mv(MoveMode::Load, ProfileKind::Smooth, 0.9, 0.0, 50.0),
    ] {
        let plan = plan_move(&m, &plant, DT).unwrap();
        assert_eq!(reassemble(&plan, 7, 1), samples_of(&plan), "{m:?}");
        // Sequence numbers continue from any point.
        assert_eq!(reassemble(&plan, 8, 1_000), samples_of(&plan));
    }
}

#[test]
fn a_zero_length_move_is_one_chunk_of_one_sample() {
    let plan = plan_move(
        &mv(MoveMode::Motor, ProfileKind::Scurve, 0.3, 0.3, 500.0),
        &PlantParams::default(),
        DT,
    )
    .unwrap();
    assert_eq!(plan.len(), 1);
    let c: Vec<_> = chunks(&plan, 1, 1, 0).collect();
    assert_eq!((c.len(), c[0].count, c[0].last), (1, 1, 1));
    assert_eq!(reassemble(&plan, 1, 1), samples_of(&plan));
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    #[test]
    fn chunks_reassemble_any_move(
        start in 0.0f64..1.0,
        target in 0.0f64..1.0,
        j_max in 20.0f64..800.0,
        smooth in any::<bool>(),
        seq in 1u64..1_000_000,
    ) {
        let profile = if smooth { ProfileKind::Smooth } else { ProfileKind::Scurve };
        let m = mv(MoveMode::Motor, profile, start, target, j_max);
        let plan = plan_move(&m, &PlantParams::default(), DT).unwrap();
        let n = plan.len();
        prop_assert_eq!(chunk_count(n), n.div_ceil(PLAN_CHUNK_LEN));
        prop_assert_eq!(reassemble(&plan, 3, seq), samples_of(&plan));
    }
}

#[test]
fn the_cycle_goes_out_and_back_on_the_half_period_grid() {
    let out = MoveParams::default();
    let mut wc = WorkCycle::new(out, 3, 3.0).unwrap();
    assert_eq!(wc.total_moves(), Some(6));
    let mut seen = Vec::new();
    while let Some(s) = wc.next_scheduled() {
        seen.push(s);
    }
    assert_eq!(seen.len(), 6);
    assert!(wc.next_move().is_none(), "stays exhausted");
    for (i, s) in seen.iter().enumerate() {
        let i = i as u64;
        assert_eq!((s.index, s.cycle), (i, i / 2));
        let (dir, start, target) = match i % 2 {
            0 => (Direction::Out, out.start, out.target),
            _ => (Direction::Back, out.target, out.start),
        };
        assert_eq!(s.direction, dir);
        assert_eq!((s.params.start, s.params.target), (start, target));
        // Everything but the end points is the configured move.
        assert_eq!(
            MoveParams {
                start: out.start,
                target: out.target,
                ..s.params
            },
            out
        );
        assert!(
            (s.offset_s - 1.5 * i as f64).abs() < 1e-12,
            "{i}: {}",
            s.offset_s
        );
        assert_eq!(wc.offset_ns(i), 1_500_000_000 * i);
    }
    // Each move starts where the previous one ended.
    for w in seen.windows(2) {
        assert_eq!(w[1].params.start, w[0].params.target);
    }
}

#[test]
fn zero_cycles_runs_until_stopped_and_the_period_is_checked() {
    let mut wc = WorkCycle::from_config(&Config::default(), 0).unwrap();
    assert_eq!(wc.total_moves(), None);
    for i in 0..10_000u64 {
        let m = wc.next_move().expect("unbounded");
        let expected = [0.9, 0.0][(i % 2) as usize];
        assert_eq!(m.target, expected);
    }
    assert_eq!(wc.moves_issued(), 10_000);
    assert!((wc.offset_s(10_001) - (5_000.0 * 3.0 + 1.5)).abs() < 1e-9);
    for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let e = WorkCycle::new(MoveParams::default(), 1, bad).unwrap_err();
        assert!(
            matches!(e, CycleError::InvalidPeriod { .. }),
            "{bad}: {e:?}"
        );
        assert!(e.to_string().contains("runtime.cycle_period_s"), "{e}");
    }
}

#[test]
fn an_infeasible_move_is_refused_with_the_planner_text() {
    let plant = PlantParams::default();
    let out = mv(MoveMode::Load, ProfileKind::Scurve, 0.0, 0.9, 500.0);
    let wc = WorkCycle::new(out, 1, 3.0).unwrap();
    for index in [0, 1] {
        let e = wc.plan(index, &plant, DT).unwrap_err();
        let CycleError::Infeasible(inner) = &e else {
            panic!("expected Infeasible, got {e:?}");
        };
        assert!(matches!(inner, PlanError::ForceLimit { .. }), "{inner:?}");
        // The refusal text is the planner's, unchanged.
        let planner_text = Plan::build(&wc.params(index), &plant, DT)
            .unwrap_err()
            .to_string();
        assert_eq!(e.to_string(), planner_text);
        for part in ["drive limit", "10000 N", "smooth"] {
            assert!(
                planner_text.contains(part),
                "{part} missing: {planner_text}"
            );
        }
    }
    // The same cycle with the jerk-continuous profile is accepted.
    let ok = WorkCycle::new(
        MoveParams {
            profile: ProfileKind::Smooth,
            ..out
        },
        1,
        3.0,
    )
    .unwrap();
    ok.plan(0, &plant, DT).unwrap();
    ok.plan(1, &plant, DT).unwrap();
}

/// Telemetry of cycle `cycle` playing sample `k` of `plan` with perfect tracking; the load is
/// the reference plus `dx2`; laser inside `window` around the target.
fn record(plan: &Plan, plan_id: u32, cycle: u64, k: usize, dx2: f64, window: f64) -> Telemetry {
    let s = plan.at(k);
    let x2 = s.x2 + dx2;
    let in_window = (x2 - plan.target).abs() <= 0.5 * window;
    Telemetry {
        seq: cycle + 1,
        t_ns: 1_000_000_000 + cycle * 1_000_000,
        cycle,
        x1: s.x1,
        x2_true: x2,
        laser: if in_window { x2 } else { 0.0 },
        laser_valid: in_window as u8,
        truth_valid: 1,
        x1_ref: s.x1,
        v1_ref: s.v1,
        a1_ref: s.a1,
        x2_ref: s.x2,
        u: s.force_ff,
        plan_id,
        plan_index: k.min(plan.len() - 1) as u32,
        axis_state: if k + 1 >= plan.len() {
            AxisState::Holding.code()
        } else {
            AxisState::Moving.code()
        },
        ..Telemetry::default()
    }
}

/// The metrics of `plan` itself over `n` samples (the record of perfect tracking).
fn plan_metrics(plan: &Plan, n: usize, dx2: impl Fn(usize) -> f64) -> metrics::MoveMetrics {
    let s: Vec<_> = (0..n).map(|k| plan.at(k)).collect();
    let t: Vec<f64> = (0..n).map(|k| k as f64 * plan.dt).collect();
    let col = |f: &dyn Fn(usize) -> f64| (0..n).map(f).collect::<Vec<f64>>();
    let (x1, x2) = (col(&|k| s[k].x1), col(&|k| s[k].x2 + dx2(k)));
    let (x1r, x2r) = (col(&|k| s[k].x1), col(&|k| s[k].x2));
    let (u, a1) = (col(&|k| s[k].force_ff), col(&|k| s[k].a1));
    metrics::compute(
        &TraceView {
            t: &t,
            x1: &x1,
            x2: &x2,
            x1_ref: &x1r,
            x2_ref: &x2r,
            u: &u,
            a1_ref: &a1,
        },
        plan.target,
        0.0,
    )
}

#[test]
fn perfect_tracking_gives_the_plan_metrics() {
    let plant = PlantParams::default();
    let plan = plan_move(&MoveParams::default(), &plant, DT).unwrap();
    let record_s = 1.5;
    let mut rec = MoveRecorder::new(5, plan.target, DT, record_s);
    assert_eq!(rec.capacity(), 1500);
    // Holding before the move (plan 0, then an older plan): ignored.
    for c in 100..110 {
        let mut r = record(&plan, 4, c, 0, 0.0, 0.02);
        r.plan_id = if c < 105 { 0 } else { 4 };
        assert_eq!(rec.push(&r), Pushed::Ignored);
    }
    let c0 = 110u64;
    let mut closed_at = None;
    for k in 0..2000usize {
        match rec.push(&record(&plan, 5, c0 + k as u64, k, 0.0, 0.02)) {
            Pushed::Recorded => {}
            Pushed::Closed => {
                closed_at = Some(k);
                break;
            }
            Pushed::Ignored => panic!("sample {k} ignored"),
        }
    }
    assert_eq!(closed_at, Some(1499), "the record is full after 1.5 s");
    assert!(rec.is_closed());
    assert_eq!(rec.start_t_ns(), Some(1_000_000_000 + c0 * 1_000_000));
    let report = rec.report();
    assert_eq!(report.samples, 1500);
    let expected = plan_metrics(&plan, 1500, |_| 0.0);
    assert_eq!(report.metrics, expected);
    let m = report.metrics;
    assert_eq!((m.e1_max, m.e2_max), (Some(0.0), Some(0.0)));
    assert_eq!(m.res_amp, Some(0.0));
    let t_ref_end = m.t_ref_end.unwrap();
    assert!(
        (t_ref_end - plan.t_end).abs() <= DT + 1e-9,
        "{t_ref_end} vs {}",
        plan.t_end
    );
    let u_max = m.u_max.unwrap();
    assert!(u_max <= plan.peak_force + 1e-9 && u_max > 0.9 * plan.peak_force);
    // The laser sees the load at rest on the target after the reference ended.
    assert_eq!(report.laser.laser_res_amp, Some(0.0));
    let after = (0..1500)
        .filter(|&k| k as f64 * DT >= t_ref_end - 1e-9)
        .count();
    assert_eq!(report.laser.laser_samples, after);
    // JSON object with the NOTES key names.
    let json = metrics_json(&m);
    assert_eq!(json.len(), 30);
    assert_eq!(json["res_amp"], serde_json::json!(0.0));
    assert!(json.contains_key("m_settle_0.2") && json.contains_key("l_settle_0.5"));
    assert_eq!(json["res_pp_1s"], serde_json::Value::Null, "1.5 s record");
}

#[test]
fn a_residual_vibration_inside_the_window_is_what_the_laser_and_the_truth_both_see() {
    let plant = PlantParams::default();
    let plan = plan_move(&MoveParams::default(), &plant, DT).unwrap();
    let end = (plan.t_end / DT).ceil() as usize;
    // 0.3 mm at 6.4 Hz, decaying, after the reference ended: inside the 20 mm window.
    let dx2 = |k: usize| {
        if k < end {
            0.0
        } else {
            let t = (k - end) as f64 * DT;
            3e-4 * (-0.5 * t).exp() * (2.0 * std::f64::consts::PI * 6.4 * t).sin()
        }
    };
    let mut rec = MoveRecorder::new(9, plan.target, DT, 3.0);
    for k in 0..3000usize {
        rec.push(&record(&plan, 9, k as u64, k, dx2(k), 0.02));
    }
    let report = rec.report();
    let expected = plan_metrics(&plan, 3000, dx2);
    assert_eq!(report.metrics, expected);
    let res_amp = report.metrics.res_amp.unwrap();
    assert!(res_amp > 2.5e-4 && res_amp <= 3e-4, "{res_amp}");
    assert_eq!(report.laser.laser_res_amp, Some(res_amp));

    // Without the simulated truth the load metrics are undefined, the laser ones are not.
    let mut blind = MoveRecorder::new(9, plan.target, DT, 3.0);
    for k in 0..3000usize {
        let mut r = record(&plan, 9, k as u64, k, dx2(k), 0.02);
        r.truth_valid = 0;
        r.x2_true = 0.0;
        blind.push(&r);
    }
    let b = blind.report();
    assert_eq!(b.metrics.l_settle_0_5, None);
    assert_eq!(b.metrics.m_settle_0_2, report.metrics.m_settle_0_2);
    assert_eq!(b.laser, report.laser);

    // A laser window narrower than the vibration loses the peaks: it reports less.
    let mut narrow = MoveRecorder::new(9, plan.target, DT, 3.0);
    for k in 0..3000usize {
        narrow.push(&record(&plan, 9, k as u64, k, dx2(k), 4e-4));
    }
    let n = narrow.report().laser;
    assert!(n.laser_res_amp.unwrap() <= 2e-4 && n.laser_samples < report.laser.laser_samples);
}

#[test]
fn the_record_ends_when_the_next_move_starts_and_skips_repeats() {
    let plan = plan_move(&MoveParams::default(), &PlantParams::default(), DT).unwrap();
    let mut rec = MoveRecorder::new(2, plan.target, DT, 4.5);
    // Index 0 lost: the origin is still the cycle of sample 0.
    assert_eq!(
        rec.push(&record(&plan, 2, 53, 3, 0.0, 0.02)),
        Pushed::Recorded
    );
    assert_eq!(rec.start_t_ns(), Some(1_000_000_000 + 50 * 1_000_000));
    assert_eq!(
        rec.push(&record(&plan, 2, 53, 3, 0.0, 0.02)),
        Pushed::Ignored
    );
    assert_eq!(
        rec.push(&record(&plan, 2, 52, 2, 0.0, 0.02)),
        Pushed::Ignored
    );
    assert_eq!(
        rec.push(&record(&plan, 2, 54, 4, 0.0, 0.02)),
        Pushed::Recorded
    );
    // Holding with no plan keeps recording.
    let mut idle = record(&plan, 2, 55, 5, 0.0, 0.02);
    idle.plan_id = 0;
    assert_eq!(rec.push(&idle), Pushed::Recorded);
    assert_eq!(
        rec.push(&record(&plan, 3, 56, 0, 0.0, 0.02)),
        Pushed::Closed
    );
    assert_eq!(
        rec.push(&record(&plan, 2, 57, 7, 0.0, 0.02)),
        Pushed::Ignored
    );
    assert_eq!(rec.len(), 3);
    let r = rec.report();
    assert_eq!(r.samples, 3);
}

#[test]
fn laser_metrics_need_the_end_of_the_reference() {
    let t = [0.0, 0.1, 0.2, 0.3];
    let laser = [f64::NAN, 0.9001, f64::NAN, 0.8998];
    assert_eq!(laser_metrics(&t, &laser, 0.9, None).laser_samples, 0);
    let m = laser_metrics(&t, &laser, 0.9, Some(0.1));
    assert_eq!(m.laser_samples, 2);
    assert!((m.laser_res_amp.unwrap() - 2e-4).abs() < 1e-12);
    let m = laser_metrics(&t, &laser, 0.9, Some(0.25));
    assert_eq!(m.laser_samples, 1);
    assert!(laser_metrics(&t, &[f64::NAN; 4], 0.9, Some(0.0))
        .laser_res_amp
        .is_none());
}

/// The supervisor plans a single-axis configuration as the machine of one axis `x`
/// (`MachineConfig::from_single`, `PathPlan`): for the default configuration in motor and load
/// mode, out and back, its chunks are those of today's single-axis `Plan`, sample for sample
/// (bit for bit with the S-curve, and out from 0 with either profile; the smooth profile's
/// back move within 1e-12 of each field's largest value, 3e-15 measured: the single-axis
/// profile works in absolute positions, the path from 0, see `tests/path.rs`), with `axis = 0`
/// and the same peak force.
#[test]
fn a_one_axis_machine_cycle_streams_the_single_axis_plans() {
    for (mode, profile, j) in [
        (MoveMode::Motor, ProfileKind::Scurve, 500.0),
        (MoveMode::Motor, ProfileKind::Smooth, 500.0),
        (MoveMode::Load, ProfileKind::Smooth, 500.0),
        (MoveMode::Load, ProfileKind::Scurve, 50.0),
    ] {
        let mut cfg = Config::default();
        cfg.motion.mode = mode;
        cfg.motion.profile = profile;
        cfg.motion.j_max = j;
        let (plant, dt) = (cfg.plant.params(), cfg.controller.params().period());
        let single = WorkCycle::from_config(&cfg, 1).unwrap();
        let mc = MachineConfig::from_single(&cfg);
        let path = WorkCycle::new(mc.machine.path.clone(), 1, cfg.runtime.cycle_period_s).unwrap();
        for index in 0..2 {
            let what = format!("{} {} move {index}", mode.name(), profile.name());
            let p = single.plan(index, &plant, dt).unwrap();
            let q = path.plan_path(index, &mc.machine, dt).unwrap();
            assert_eq!(q.axis_count(), 1);
            let a: Vec<_> = chunks(&p, 7, 1, 5).collect();
            let b: Vec<_> = (0..chunk_count(q.len()))
                .map(|k| path_chunk(&q, 0, 7, k, 1 + k as u64, 5))
                .collect();
            assert_eq!(a.len(), b.len(), "{what}");
            let rel = (q.peak_force[0] - p.peak_force).abs() / p.peak_force;
            let mut worst = 0.0f64;
            let mut scale = [1.0f64; 4];
            for s in &p.samples {
                for (m, x) in scale.iter_mut().zip([s.x1, s.v1, s.a1, s.x2]) {
                    *m = m.max(x.abs());
                }
            }
            for (ca, cb) in a.iter().zip(&b) {
                assert_eq!(cb.axis, 0);
                let mut cb0 = *cb;
                cb0.samples = ca.samples;
                assert_eq!(*ca, cb0, "{what}: the chunk headers");
                for (sa, sb) in ca.valid_samples().iter().zip(cb.valid_samples()) {
                    let fa = [sa.x1, sa.v1, sa.a1, sa.x2];
                    let fb = [sb.x1, sb.v1, sb.a1, sb.x2];
                    for i in 0..4 {
                        worst = worst.max((fa[i] - fb[i]).abs() / scale[i]);
                    }
                }
            }
            println!(
                "{what}: chunks bit-identical {}, worst {worst:.1e}, peak {rel:.1e}",
                a == b
            );
            // The default S-curve (today's default configuration) both ways, any profile out.
            if index == 0 || profile == ProfileKind::Scurve {
                assert_eq!(a, b, "{what}");
                assert_eq!(q.peak_force[0], p.peak_force, "{what}");
            }
            assert!(worst <= 1e-12 && rel <= 1e-12, "{what}: {worst:e} {rel:e}");
            assert_eq!(
                (q.t_end, q.peak_force_t[0]),
                (p.t_end, p.peak_force_t),
                "{what}"
            );
        }
    }
}

/// The back move of a machine's path is the path reversed: the same limits and profile, start
/// and target swapped on every axis; a single move likewise.
#[test]
fn the_back_move_is_the_reversed_path() {
    let mc = MachineConfig::from_single(&Config::default());
    let mut path = mc.machine.path.clone();
    path.start = vec![0.1, 0.2, 0.3];
    path.target = vec![0.4, 0.0, 0.3];
    let wc = WorkCycle::new(path.clone(), 2, 3.0).unwrap();
    assert_eq!(wc.params(0), path);
    let back = wc.params(3);
    assert_eq!((&back.start, &back.target), (&path.target, &path.start));
    assert_eq!(
        (back.v_max, back.j_max, back.profile),
        (path.v_max, path.j_max, path.profile)
    );
    assert_eq!(back.reversed(), path);
    let m = MoveParams::default();
    assert_eq!(m.reversed().reversed(), m);
    assert_eq!(
        (m.reversed().start, m.reversed().target),
        (m.target, m.start)
    );
}

/// A recorder takes its own axis's records only; a rigid axis's load is its motor.
#[test]
fn a_recorder_takes_its_axis_only_and_a_rigid_load_is_its_motor() {
    let rec = |axis: u8, cycle: u64, x: f64| Telemetry {
        seq: cycle * 4 + axis as u64,
        cycle,
        x1: x,
        x1_ref: x,
        x2_ref: 123.0,
        x2_true: 99.0,
        truth_valid: 1,
        plan_id: 3,
        plan_index: cycle as u32,
        axis,
        axis_state: AxisState::Moving.code(),
        ..Telemetry::default()
    };
    let mut rigid = MoveRecorder::for_axis(3, 1, true, 0.5, DT, 1.0);
    let mut flexible = MoveRecorder::for_axis(3, 0, false, 0.5, DT, 1.0);
    assert_eq!(rigid.axis(), 1);
    for c in 0..300 {
        let x = (c as f64 * 0.002).min(0.5);
        for axis in 0..3 {
            let r = rec(axis, c, if axis == 1 { x } else { 7.0 });
            let want = |mine: bool| {
                if mine {
                    Pushed::Recorded
                } else {
                    Pushed::Ignored
                }
            };
            assert_eq!(rigid.push(&r), want(axis == 1));
            assert_eq!(flexible.push(&r), want(axis == 0));
        }
    }
    assert_eq!((rigid.len(), flexible.len()), (300, 300));
    let m = rigid.report().metrics;
    // x2 = x1 and x2_ref = x1_ref: the truth fields are not read.
    assert_eq!(m.e2_max, Some(0.0));
    assert_eq!(m.l_settle_0_2, m.m_settle_0_2);
    assert!(m.l_settle_0_2.is_some());
    // The flexible axis reads its truth (99 m, far from its x2_ref).
    assert!(flexible.report().metrics.e2_max.unwrap() > 1.0);
}
