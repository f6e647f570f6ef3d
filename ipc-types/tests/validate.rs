//! Validation at the receiver: garbage never panics and is rejected with a counted reason;
//! each field is accepted exactly inside its stated range.

use ipc_types::messages::*;
use ipc_types::PlantParams;
use proptest::prelude::*;

fn limits() -> Limits {
    Limits::from_plant(&PlantParams::default())
}

/// Floats of every class: NaN, infinities, subnormals, and dense ranges around the limits.
fn any_f64() -> impl Strategy<Value = f64> {
    prop_oneof![
        proptest::num::f64::ANY,
        -2.0f64..2.0,
        -20_000.0f64..20_000.0,
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(f64::NEG_INFINITY),
    ]
}

fn valid_frame() -> SensorFrame {
    let mut f = SensorFrame {
        seq: 5,
        t_ns: 2_000_000,
        x1: 0.3,
        v1: 1.0,
        a2: 2.0,
        laser: 0.9,
        applied_force: 500.0,
        last_cmd_seq: 4,
        last_cmd_t_ns: 1_000_000,
        last_cmd_applied_ns: 1_000_100,
        x2_true: 0.31,
        v2_true: 1.01,
        drive_status: DriveStatus::ENABLED,
        ..Default::default()
    };
    f.set_flags(true, true, true);
    f
}

fn valid_chunk() -> PlanChunk {
    let mut c = PlanChunk {
        seq: 3,
        t_ns: 10,
        dt: 1e-3,
        start: 0.0,
        target: 0.9,
        plan_id: 7,
        first_index: 64,
        count: 10,
        total_len: 74,
        mode: PlanMode::Load as u8,
        last: 1,
        ..Default::default()
    };
    for (i, s) in c.samples.iter_mut().take(10).enumerate() {
        *s = RefPoint {
            x1: 0.8 + 0.01 * i as f64,
            v1: 0.5,
            a1: -3.0,
            x2: 0.8 + 0.01 * i as f64,
        };
    }
    c
}

fn valid_telemetry() -> Telemetry {
    Telemetry {
        seq: 9,
        t_ns: 100,
        x1_ref: 0.5,
        u: -200.0,
        law: LawCode::Industrial.code(),
        axis_state: AxisState::Moving.code(),
        ..Default::default()
    }
}

/// Last accepted sequence number used with the valid messages above.
const LAST: u64 = 2;

#[test]
fn the_valid_examples_are_valid() {
    let l = limits();
    valid_frame().validate(LAST, &l).unwrap();
    valid_chunk().validate(LAST, &l).unwrap();
    valid_telemetry().validate(LAST, &l).unwrap();
    DriveCommand::new(3, 20, 100.0, true, LawCode::Accfb, 2, 10)
        .validate(LAST, &l)
        .unwrap();
    ControlRequest::new(3, 1, 1, ControlRequestKind::StartPlan { plan_id: 7 })
        .validate(LAST, &l)
        .unwrap();
    ControlReply::new(3, 1, 1, ReplyReason::Busy, AxisState::Moving)
        .validate(LAST, &l)
        .unwrap();
    AxisEvent::new(3, 1, 0, EventKind::PlanRanDry, 1.0, 0.0)
        .validate(LAST, &l)
        .unwrap();
    SupervisorCommand::new(3, 1, 9, SupervisorCommandKind::StartCycles { cycles: 4 })
        .validate(LAST, &l)
        .unwrap();
    SupervisorReply::new(3, 1, 9, ReplyReason::Ok, 0)
        .validate(LAST, &l)
        .unwrap();
}

/// Validates arbitrary bytes as `M`: must not panic; a reject is counted exactly once.
fn garbage<M: Message>(bytes: &[u8], last: u64) {
    let m = M::from_bytes(bytes).expect("length matches");
    let mut counters = RejectCounters::new();
    if let Err(e) = m.validate(last, &limits()) {
        counters.record(&e);
        assert_eq!(counters.total(), 1);
        assert_eq!(counters.get(e.kind()), 1);
        assert!(!e.to_string().is_empty());
    }
    assert_eq!(m.as_bytes(), bytes, "bytes round trip");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn arbitrary_bytes_never_panic(
        seed in proptest::collection::vec(any::<u8>(), 2112),
        last in any::<u64>(),
    ) {
        use std::mem::size_of;
        garbage::<SensorFrame>(&seed[..size_of::<SensorFrame>()], last);
        garbage::<DriveCommand>(&seed[..size_of::<DriveCommand>()], last);
        garbage::<PlanChunk>(&seed[..size_of::<PlanChunk>()], last);
        garbage::<ControlRequest>(&seed[..size_of::<ControlRequest>()], last);
        garbage::<ControlReply>(&seed[..size_of::<ControlReply>()], last);
        garbage::<Telemetry>(&seed[..size_of::<Telemetry>()], last);
        garbage::<AxisEvent>(&seed[..size_of::<AxisEvent>()], last);
        garbage::<SupervisorCommand>(&seed[..size_of::<SupervisorCommand>()], last);
        garbage::<SupervisorReply>(&seed[..size_of::<SupervisorReply>()], last);
    }

    #[test]
    fn sequence_accepted_iff_strictly_newer(seq in 0u64..10, last in 0u64..10) {
        let mut f = valid_frame();
        f.seq = seq;
        let r = f.validate(last, &limits());
        match r {
            Ok(()) => prop_assert!(seq > last),
            Err(Reject::RepeatedSequence { seq: s }) => prop_assert!(s == last && seq == last),
            Err(Reject::StaleSequence { seq: s, last: l }) => prop_assert!(s < l),
            Err(e) => prop_assert!(false, "unexpected {e}"),
        }
    }

    #[test]
    fn frame_float_fields_accepted_iff_in_range(field in 0usize..7, v in any_f64()) {
        let l = limits();
        let mut f = valid_frame();
        let inf = f64::INFINITY;
        let (name, lo, hi) = match field {
            0 => { f.x1 = v; ("x1", l.position_min, l.position_max) }
            1 => { f.v1 = v; ("v1", -l.speed_max, l.speed_max) }
            2 => { f.a2 = v; ("a2", -l.accel_max, l.accel_max) }
            3 => { f.laser = v; ("laser", l.position_min, l.position_max) }
            4 => { f.applied_force = v; ("applied_force", -l.force_limit, l.force_limit) }
            5 => { f.x2_true = v; ("x2_true", -inf, inf) }
            _ => { f.v2_true = v; ("v2_true", -inf, inf) }
        };
        let ok = v.is_finite() && lo <= v && v <= hi;
        let r = f.validate(LAST, &l);
        prop_assert_eq!(r.is_ok(), ok, "{} = {} gave {:?}", name, v, r);
        if let Err(e) = r {
            match e {
                Reject::NonFinite { field } => {
                    prop_assert!(!v.is_finite());
                    prop_assert_eq!(field, name);
                }
                Reject::OutOfRange { field, value, limit } => {
                    prop_assert_eq!(field, name);
                    prop_assert_eq!(value.to_bits(), v.to_bits());
                    prop_assert!((limit == lo && value < lo) || (limit == hi && value > hi));
                }
                other => prop_assert!(false, "unexpected {other}"),
            }
        }
    }

    #[test]
    fn invalid_flag_ignores_range_not_finiteness(v in any_f64()) {
        let l = limits();
        let mut f = valid_frame();
        f.set_flags(false, false, true);
        f.v1 = v;
        f.laser = v;
        prop_assert_eq!(f.validate(LAST, &l).is_ok(), v.is_finite());
    }

    #[test]
    fn frame_codes_accepted_iff_defined(which in 0usize..5, b in any::<u8>(), w in any::<u32>()) {
        let l = limits();
        let mut f = valid_frame();
        let ok = match which {
            0 => { f.v1_valid = b; b <= 1 }
            1 => { f.laser_valid = b; b <= 1 }
            2 => { f.truth_valid = b; b <= 1 }
            3 => { f.drive_status = w; w & !DriveStatus::DEFINED == 0 }
            _ => { f.fault = w; w & !FaultFlags::DEFINED == 0 }
        };
        prop_assert_eq!(f.validate(LAST, &l).is_ok(), ok);
    }

    #[test]
    fn command_force_and_codes(force in any_f64(), enable in any::<u8>(), law in any::<u8>()) {
        let l = limits();
        let mut c = DriveCommand::new(3, 20, 0.0, true, LawCode::Accfb, 2, 10);
        c.force = force;
        c.enable = enable;
        c.law = law;
        let ok = force.abs() <= l.force_limit && enable <= 1 && law <= 2;
        prop_assert_eq!(c.validate(LAST, &l).is_ok(), ok);
    }

    #[test]
    fn command_from_the_future_is_rejected(t in 0u64..100, sensor_t in 0u64..100) {
        let c = DriveCommand::new(3, t, 0.0, true, LawCode::Accfb, 2, sensor_t);
        let r = c.validate(LAST, &limits());
        prop_assert_eq!(r.is_ok(), t >= sensor_t);
        if let Err(e) = r { prop_assert_eq!(e.kind(), RejectKind::NotCausal); }
    }

    #[test]
    fn chunk_counts(first in 0u32..200, count in 0u32..80, total in 0u32..200, last in 0u8..3) {
        let l = limits();
        let mut c = valid_chunk();
        c.first_index = first;
        c.count = count;
        c.total_len = total;
        c.last = last;
        let end = first as u64 + count as u64;
        let ok = (1..=64).contains(&count)
            && total >= 1
            && end <= total as u64
            && last <= 1
            && (last == 1) == (end == total as u64);
        let r = c.validate(LAST, &l);
        prop_assert_eq!(r.is_ok(), ok, "{:?}", r);
    }

    #[test]
    fn chunk_samples_checked_only_below_count(index in 0usize..64, field in 0usize..4, v in any_f64()) {
        let l = limits();
        let mut c = valid_chunk();
        let s = &mut c.samples[index];
        let in_range = match field {
            0 => { s.x1 = v; v >= l.position_min && v <= l.position_max }
            1 => { s.v1 = v; v.abs() <= l.speed_max }
            2 => { s.a1 = v; v.abs() <= l.accel_max }
            _ => { s.x2 = v; v >= l.position_min && v <= l.position_max }
        };
        let r = c.validate(LAST, &l);
        let checked = index < c.count as usize;
        prop_assert_eq!(r.is_ok(), !checked || in_range);
        if let Err(e) = r {
            match e {
                Reject::SampleNonFinite { index: i, .. } => { prop_assert_eq!(i as usize, index); prop_assert!(!v.is_finite()); }
                Reject::SampleOutOfRange { index: i, value, .. } => { prop_assert_eq!(i as usize, index); prop_assert_eq!(value.to_bits(), v.to_bits()); }
                other => prop_assert!(false, "unexpected {other}"),
            }
        }
    }

    #[test]
    fn chunk_header_floats(which in 0usize..3, v in any_f64()) {
        let l = limits();
        let mut c = valid_chunk();
        let ok = match which {
            0 => { c.dt = v; v >= l.plan_dt_min && v <= l.plan_dt_max }
            1 => { c.start = v; v >= l.position_min && v <= l.position_max }
            _ => { c.target = v; v >= l.position_min && v <= l.position_max }
        };
        prop_assert_eq!(c.validate(LAST, &l).is_ok(), ok);
    }

    #[test]
    fn request_kind_codes(kind in 0u32..10, plan_id in 0u32..3, law in 0u8..4, request_id in 0u64..2) {
        let r = ControlRequest { seq: 3, t_ns: 1, request_id, plan_id, kind, law, ..Default::default() };
        let ok = request_id != 0 && match kind {
            ControlRequestKind::START_PLAN => plan_id != 0 && law == 0,
            ControlRequestKind::SET_LAW => plan_id == 0 && law <= 1,
            3..=7 => plan_id == 0 && law == 0,
            _ => false,
        };
        prop_assert_eq!(r.validate(LAST, &limits()).is_ok(), ok);
        if ok {
            let kind_back = r.kind().unwrap();
            prop_assert_eq!(ControlRequest::new(3, 1, request_id, kind_back), r);
        }
    }

    #[test]
    fn supervisor_kind_codes(kind in 0u32..10, cycles in 0u32..3, law in 0u8..4) {
        let c = SupervisorCommand { seq: 3, t_ns: 1, request_id: 1, cycles, kind, law, ..Default::default() };
        let ok = match kind {
            SupervisorCommandKind::START_CYCLES => cycles != 0 && law == 0,
            SupervisorCommandKind::SET_LAW => cycles == 0 && law <= 1,
            2 | 3 | 5 | 6 | 7 => cycles == 0 && law == 0,
            _ => false,
        };
        prop_assert_eq!(c.validate(LAST, &limits()).is_ok(), ok);
        if ok {
            prop_assert_eq!(SupervisorCommand::new(3, 1, 1, c.kind().unwrap()), c);
        }
    }

    #[test]
    fn replies_accepted_flag_matches_reason(reason in 0u32..10, accepted in 0u8..3, state in 0u8..9) {
        let r = ControlReply { seq: 3, t_ns: 1, request_id: 1, reason, accepted, axis_state: state, ..Default::default() };
        let ok = reason <= 7 && accepted <= 1 && (accepted == 1) == (reason == 0) && state <= 6;
        prop_assert_eq!(r.validate(LAST, &limits()).is_ok(), ok);
        let s = SupervisorReply { seq: 3, t_ns: 1, request_id: 1, reason, accepted, ..Default::default() };
        let ok = reason <= 7 && accepted <= 1 && (accepted == 1) == (reason == 0);
        prop_assert_eq!(s.validate(LAST, &limits()).is_ok(), ok);
    }

    #[test]
    fn event_codes_and_floats(kind in 0u32..25, v in any_f64()) {
        let e = AxisEvent { seq: 3, t_ns: 1, cycle: 0, value: v, limit: 1.0, kind, ..Default::default() };
        let ok = (1..=EventKind::ALL.len() as u32).contains(&kind) && v.is_finite();
        prop_assert_eq!(e.validate(LAST, &limits()).is_ok(), ok);
        if let Ok(k) = e.kind() { prop_assert_eq!(k.code(), kind); }
    }

    #[test]
    fn telemetry_fields(which in 0usize..4, v in any_f64(), law in any::<u8>(), state in any::<u8>()) {
        let l = limits();
        let mut t = valid_telemetry();
        let ok_v = match which {
            0 => { t.x1 = v; v.is_finite() }
            1 => { t.u = v; v.abs() <= l.force_limit }
            2 => { t.a1_ref = v; v.abs() <= l.accel_max }
            _ => { t.x2_ref = v; v >= l.position_min && v <= l.position_max }
        };
        t.law = law;
        t.axis_state = state;
        prop_assert_eq!(t.validate(LAST, &l).is_ok(), ok_v && law <= 2 && state <= 6);
    }

    #[test]
    fn reserved_bytes_must_be_zero(i in 0usize..5, b in 1u8..=255) {
        let mut f = valid_frame();
        f._reserved[i] = b;
        prop_assert_eq!(f.validate(LAST, &limits()), Err(Reject::ReservedNotZero { field: "_reserved" }));
    }

    #[test]
    fn gate_counts_gaps_and_rejects(seqs in proptest::collection::vec(0u64..50, 1..40)) {
        let l = limits();
        let mut gate = SeqGate::new();
        let (mut last, mut accepted, mut gaps, mut rejected) = (0u64, 0u64, 0u64, 0u64);
        for &s in &seqs {
            let mut f = valid_frame();
            f.seq = s;
            let r = gate.check(&f, &l);
            if s > last {
                prop_assert!(r.is_ok());
                if last != 0 { gaps += s - last - 1; }
                last = s;
                accepted += 1;
            } else {
                prop_assert!(r.is_err());
                rejected += 1;
            }
        }
        prop_assert_eq!(gate.last_seq, last);
        prop_assert_eq!(gate.accepted, accepted);
        prop_assert_eq!(gate.gaps, gaps);
        prop_assert_eq!(gate.rejects.total(), rejected);
        prop_assert_eq!(
            gate.rejects.get(RejectKind::StaleSequence) + gate.rejects.get(RejectKind::RepeatedSequence),
            rejected
        );
    }
}

#[test]
fn from_bytes_refuses_wrong_length() {
    assert!(SensorFrame::from_bytes(&[0u8; 119]).is_none());
    assert!(SensorFrame::from_bytes(&[0u8; 121]).is_none());
    assert_eq!(
        SensorFrame::from_bytes(&[0u8; 120]),
        Some(SensorFrame::default())
    );
}

#[test]
fn zeroed_messages_are_rejected() {
    // Zeroed shared memory is never mistaken for a message: seq 0 is never newer.
    let l = limits();
    assert!(SensorFrame::default().validate(0, &l).is_err());
    assert!(PlanChunk::default().validate(0, &l).is_err());
    assert!(ControlRequest::default().validate(0, &l).is_err());
    assert!(AxisEvent::default().validate(0, &l).is_err());
}

#[test]
fn counters_index_every_kind() {
    let mut c = RejectCounters::new();
    let samples = [
        Reject::NonFinite { field: "a" },
        Reject::OutOfRange {
            field: "a",
            value: 2.0,
            limit: 1.0,
        },
        Reject::StaleSequence { seq: 1, last: 2 },
        Reject::RepeatedSequence { seq: 1 },
        Reject::BadEnum {
            field: "a",
            value: 9,
        },
        Reject::BadFlags {
            field: "a",
            value: 9,
            unknown: 8,
        },
        Reject::BadCount {
            field: "a",
            value: 9,
            limit: 1,
        },
        Reject::ZeroId { field: "a" },
        Reject::NotCausal {
            field: "a",
            value: 1,
            bound: 2,
        },
        Reject::ReservedNotZero { field: "a" },
        Reject::SampleNonFinite {
            index: 1,
            field: "a",
        },
        Reject::SampleOutOfRange {
            index: 1,
            field: "a",
            value: 2.0,
            limit: 1.0,
        },
    ];
    assert_eq!(samples.len(), RejectKind::COUNT);
    for (i, r) in samples.iter().enumerate() {
        for _ in 0..=i {
            c.record(r);
        }
        assert_eq!(r.kind(), RejectKind::ALL[i]);
    }
    for (i, (kind, n)) in c.iter().enumerate() {
        assert_eq!(kind, RejectKind::ALL[i]);
        assert_eq!(n, i as u64 + 1);
    }
    assert_eq!(c.total(), (1..=12).sum::<u64>());
}

#[test]
fn law_and_mode_conversions() {
    use ipc_types::{LawKind, MoveMode};
    assert_eq!(
        LawCode::from(LawKind::Accfb).law_kind(),
        Some(LawKind::Accfb)
    );
    assert_eq!(
        LawCode::from(LawKind::Industrial).law_kind(),
        Some(LawKind::Industrial)
    );
    assert_eq!(LawCode::StopRamp.law_kind(), None);
    assert_eq!(
        MoveMode::from(PlanMode::from(MoveMode::Load)),
        MoveMode::Load
    );
    assert_eq!(
        MoveMode::from(PlanMode::from(MoveMode::Motor)),
        MoveMode::Motor
    );
}

/// An axis's bounds: a flexible axis's are its plant's; a rigid axis's its own force limit and
/// stroke with the same margins, and the same speed, acceleration and plan bounds.
#[test]
fn limits_of_a_machine_axis() {
    use ipc_types::machine::{AxisPlant, RigidParams, StiffnessLaw};
    let plant = PlantParams::default();
    let flexible = AxisPlant::Flexible {
        plant,
        stiffness: StiffnessLaw::OwnLoad,
    };
    assert_eq!(Limits::from_axis(&flexible), Limits::from_plant(&plant));
    let rigid = AxisPlant::Rigid(RigidParams {
        mass: 120.0,
        viscous: 50.0,
        force_limit: 5000.0,
        stroke_min: -0.1,
        stroke_max: 0.5,
    });
    let l = Limits::from_axis(&rigid);
    assert_eq!(l.force_limit, 5000.0 * (1.0 + Limits::FORCE_TOLERANCE));
    assert_eq!(l.position_min, -0.1 - Limits::POSITION_MARGIN);
    assert_eq!(l.position_max, 0.5 + Limits::POSITION_MARGIN);
    let p = Limits::from_plant(&plant);
    assert_eq!((l.speed_max, l.accel_max), (p.speed_max, p.accel_max));
    assert_eq!(
        (l.plan_len_max, l.plan_dt_min, l.plan_dt_max),
        (p.plan_len_max, p.plan_dt_min, p.plan_dt_max)
    );
    // A telemetry record beyond the rigid stroke is refused by it, not by the flexible bounds.
    let mut t = Telemetry {
        seq: 1,
        x1_ref: 0.56,
        x2_ref: 0.56,
        ..Telemetry::default()
    };
    assert!(t.validate(0, &l).is_err());
    t.x1_ref = 0.54;
    t.x2_ref = 0.54;
    assert!(t.validate(0, &l).is_ok());
}
