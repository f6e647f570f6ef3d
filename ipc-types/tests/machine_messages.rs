//! The machine samples: layout pinned, at least 16 axes, one sequence number and sample instant
//! for every axis, each slot validated against its own axis's limits, the failing axis named.

use ipc_types::machine::MAX_AXES;
use ipc_types::messages::*;
use ipc_types::PlantParams;
use std::mem::{align_of, offset_of, size_of};

#[test]
fn layout() {
    const { assert!(MAX_AXES >= 16) };
    assert_eq!(
        (size_of::<MachineFrame>(), align_of::<MachineFrame>()),
        (24 + MAX_AXES * size_of::<SensorFrame>(), 8)
    );
    assert_eq!(offset_of!(MachineFrame, axes), 24);
    assert_eq!(
        (size_of::<MachineCommand>(), align_of::<MachineCommand>()),
        (24 + MAX_AXES * size_of::<DriveCommand>(), 8)
    );
    assert_eq!(offset_of!(MachineCommand, axes), 24);
}

fn limits(n: usize) -> Vec<Limits> {
    (0..n)
        .map(|i| {
            Limits::from_plant(&PlantParams {
                stroke_max: 0.5 + i as f64,
                ..PlantParams::default()
            })
        })
        .collect()
}

fn sample(n: usize, seq: u64) -> MachineFrame {
    let mut m = MachineFrame::empty(seq, 1_000 * seq);
    m.axis_count = n as u32;
    for (i, f) in m.axes[..n].iter_mut().enumerate() {
        f.seq = seq;
        f.t_ns = 1_000 * seq;
        f.x1 = 0.1 * i as f64;
    }
    m
}

#[test]
fn a_valid_sample_of_every_axis_passes() {
    for n in [1, 3, MAX_AXES] {
        let m = sample(n, 5);
        assert_eq!(m.validate(4, &limits(n)), Ok(()));
        assert_eq!(m.used().len(), n);
    }
}

#[test]
fn a_bad_slot_is_rejected_naming_its_axis() {
    let lim = limits(3);
    let reject = |m: &MachineFrame| m.validate(4, &lim).unwrap_err();
    // Axis 2's own limits: its stroke ends at 2.5 m, axis 0's at 0.5 m.
    let mut m = sample(3, 5);
    m.axes[2].x1 = 2.0;
    assert_eq!(m.validate(4, &lim), Ok(()));
    m.axes[0].x1 = 2.0;
    let e = reject(&m);
    assert_eq!(e.axis, Some(0));
    assert!(matches!(e.reject, Reject::OutOfRange { field: "x1", .. }));
    assert!(e.to_string().starts_with("axis 0: "), "{e}");
    // NaN in axis 1.
    let mut m = sample(3, 5);
    m.axes[1].a2 = f64::NAN;
    assert_eq!(reject(&m).axis, Some(1));
    // A slot of another instant.
    let mut m = sample(3, 5);
    m.axes[2].t_ns += 1;
    assert_eq!(reject(&m).axis, Some(2));
    // A stale header, a count that is not the machine's, a written unused slot.
    assert_eq!(sample(3, 4).validate(4, &lim).unwrap_err().axis, None);
    let mut m = sample(3, 5);
    m.axis_count = 2;
    assert!(matches!(
        reject(&m),
        MachineReject {
            axis: None,
            reject: Reject::BadCount {
                field: "axis_count",
                ..
            }
        }
    ));
    let mut m = sample(3, 5);
    m.axes[7].x1 = 1e-3;
    assert_eq!(reject(&m).axis, Some(7));
    let mut m = sample(3, 5);
    m.axis_count = 17;
    assert_eq!(reject(&m).axis, None);
}

#[test]
fn commands_are_checked_alike() {
    let lim = limits(2);
    let mut c = MachineCommand::empty(3, 3_000);
    c.axis_count = 2;
    for a in &mut c.axes[..2] {
        *a = DriveCommand {
            seq: 3,
            t_ns: 3_000,
            ..DriveCommand::default()
        };
    }
    let base = c;
    assert_eq!(c.validate(2, &lim), Ok(()));
    c.axes[1].force = f64::INFINITY;
    let e = c.validate(2, &lim).unwrap_err();
    assert_eq!(e.axis, Some(1), "{e}");
    assert!(matches!(
        e.reject,
        Reject::NonFinite { field: "force" } | Reject::OutOfRange { field: "force", .. }
    ));
    let mut c = base;
    c.axes[1].seq = 4;
    let e = c.validate(2, &lim).unwrap_err();
    assert_eq!(e.axis, Some(1), "{e}");
    assert_eq!(c.used().len(), 2);
}

#[test]
fn the_gate_takes_or_rejects_a_sample_whole() {
    let lim = limits(3);
    let mut gate = SeqGate::new();
    assert_eq!(gate.check_sample(&sample(3, 2), &lim), Ok(()));
    assert_eq!((gate.last_seq, gate.accepted, gate.gaps), (2, 1, 0));
    // One bad slot: the whole sample is rejected, counted once by kind, last_seq unchanged.
    let mut bad = sample(3, 5);
    bad.axes[1].x1 = f64::NAN;
    let e = gate.check_sample(&bad, &lim).unwrap_err();
    assert_eq!(e.axis, Some(1));
    assert_eq!(gate.rejects.get(RejectKind::NonFinite), 1);
    assert_eq!(gate.rejects.total(), 1);
    assert_eq!((gate.last_seq, gate.accepted), (2, 1));
    // A repeated container seq is the container's reject.
    let e = gate.check_sample(&sample(3, 2), &lim).unwrap_err();
    assert_eq!(e.axis, None);
    assert_eq!(gate.rejects.get(RejectKind::RepeatedSequence), 1);
    // Gaps count the container numbers skipped.
    assert_eq!(gate.check_sample(&sample(3, 6), &lim), Ok(()));
    assert_eq!((gate.last_seq, gate.accepted, gate.gaps), (6, 2, 3));
}

#[test]
fn limits_of_a_rigid_axis_follow_its_own_stroke_and_force() {
    use ipc_types::machine::{AxisPlant, RigidParams, StiffnessLaw};
    let plant = PlantParams::default();
    let flexible = AxisPlant::Flexible {
        plant,
        stiffness: StiffnessLaw::OwnLoad,
    };
    assert_eq!(Limits::from_axis(&flexible), Limits::from_plant(&plant));
    let rigid = AxisPlant::Rigid(RigidParams {
        mass: 20.0,
        viscous: 5.0,
        force_limit: 800.0,
        stroke_min: -0.2,
        stroke_max: 0.4,
    });
    let l = Limits::from_axis(&rigid);
    assert_eq!(l.force_limit, 800.0 * (1.0 + Limits::FORCE_TOLERANCE));
    assert_eq!(l.position_min, -0.2 - Limits::POSITION_MARGIN);
    assert_eq!(l.position_max, 0.4 + Limits::POSITION_MARGIN);
    let base = Limits::from_plant(&plant);
    assert_eq!(
        (l.speed_max, l.accel_max, l.plan_len_max),
        (base.speed_max, base.accel_max, base.plan_len_max)
    );
}
