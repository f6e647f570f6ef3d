//! Pins the wire layout of every message: a change of size, alignment or field offset must be
//! deliberate (and bump the `/N` version in the message's `type_name`).

use ipc_types::messages::*;
use std::mem::{align_of, offset_of, size_of};

#[test]
fn sizes_and_alignments() {
    assert_eq!(
        (size_of::<SensorFrame>(), align_of::<SensorFrame>()),
        (120, 8)
    );
    assert_eq!(
        (size_of::<DriveCommand>(), align_of::<DriveCommand>()),
        (48, 8)
    );
    assert_eq!((size_of::<RefPoint>(), align_of::<RefPoint>()), (32, 8));
    assert_eq!((size_of::<PlanChunk>(), align_of::<PlanChunk>()), (2112, 8));
    assert_eq!(
        (size_of::<ControlRequest>(), align_of::<ControlRequest>()),
        (40, 8)
    );
    assert_eq!(
        (size_of::<ControlReply>(), align_of::<ControlReply>()),
        (32, 8)
    );
    assert_eq!((size_of::<Telemetry>(), align_of::<Telemetry>()), (208, 8));
    assert_eq!((size_of::<AxisEvent>(), align_of::<AxisEvent>()), (48, 8));
    assert_eq!(
        (
            size_of::<SupervisorCommand>(),
            align_of::<SupervisorCommand>()
        ),
        (40, 8)
    );
    assert_eq!(
        (size_of::<SupervisorReply>(), align_of::<SupervisorReply>()),
        (40, 8)
    );
}

#[test]
fn every_message_starts_with_seq_then_t_ns() {
    macro_rules! head {
        ($($t:ty),*) => {$(
            assert_eq!(offset_of!($t, seq), 0, stringify!($t));
            assert_eq!(offset_of!($t, t_ns), 8, stringify!($t));
        )*};
    }
    head!(
        SensorFrame,
        DriveCommand,
        PlanChunk,
        ControlRequest,
        ControlReply,
        Telemetry,
        AxisEvent,
        SupervisorCommand,
        SupervisorReply
    );
}

#[test]
fn sensor_frame_offsets() {
    assert_eq!(offset_of!(SensorFrame, x1), 16);
    assert_eq!(offset_of!(SensorFrame, v1), 24);
    assert_eq!(offset_of!(SensorFrame, a2), 32);
    assert_eq!(offset_of!(SensorFrame, laser), 40);
    assert_eq!(offset_of!(SensorFrame, applied_force), 48);
    assert_eq!(offset_of!(SensorFrame, last_cmd_seq), 56);
    assert_eq!(offset_of!(SensorFrame, last_cmd_t_ns), 64);
    assert_eq!(offset_of!(SensorFrame, last_cmd_applied_ns), 72);
    assert_eq!(offset_of!(SensorFrame, x2_true), 80);
    assert_eq!(offset_of!(SensorFrame, v2_true), 88);
    assert_eq!(offset_of!(SensorFrame, held_cmd_age_ns), 96);
    assert_eq!(offset_of!(SensorFrame, drive_status), 104);
    assert_eq!(offset_of!(SensorFrame, fault), 108);
    assert_eq!(offset_of!(SensorFrame, v1_valid), 112);
    assert_eq!(offset_of!(SensorFrame, laser_valid), 113);
    assert_eq!(offset_of!(SensorFrame, truth_valid), 114);
    assert_eq!(offset_of!(SensorFrame, _reserved), 115);
}

#[test]
fn drive_command_offsets() {
    assert_eq!(offset_of!(DriveCommand, force), 16);
    assert_eq!(offset_of!(DriveCommand, sensor_seq), 24);
    assert_eq!(offset_of!(DriveCommand, sensor_t_ns), 32);
    assert_eq!(offset_of!(DriveCommand, enable), 40);
    assert_eq!(offset_of!(DriveCommand, law), 41);
    assert_eq!(offset_of!(DriveCommand, _reserved), 42);
}

#[test]
fn plan_offsets() {
    assert_eq!(offset_of!(RefPoint, x1), 0);
    assert_eq!(offset_of!(RefPoint, v1), 8);
    assert_eq!(offset_of!(RefPoint, a1), 16);
    assert_eq!(offset_of!(RefPoint, x2), 24);
    assert_eq!(offset_of!(PlanChunk, dt), 16);
    assert_eq!(offset_of!(PlanChunk, start), 24);
    assert_eq!(offset_of!(PlanChunk, target), 32);
    assert_eq!(offset_of!(PlanChunk, plan_id), 40);
    assert_eq!(offset_of!(PlanChunk, first_index), 44);
    assert_eq!(offset_of!(PlanChunk, count), 48);
    assert_eq!(offset_of!(PlanChunk, total_len), 52);
    assert_eq!(offset_of!(PlanChunk, mode), 56);
    assert_eq!(offset_of!(PlanChunk, last), 57);
    assert_eq!(offset_of!(PlanChunk, axis), 58);
    assert_eq!(offset_of!(PlanChunk, _reserved), 59);
    assert_eq!(offset_of!(PlanChunk, samples), 64);
    assert_eq!(PLAN_CHUNK_LEN, 64);
}

#[test]
fn request_reply_offsets() {
    assert_eq!(offset_of!(ControlRequest, request_id), 16);
    assert_eq!(offset_of!(ControlRequest, plan_id), 24);
    assert_eq!(offset_of!(ControlRequest, kind), 28);
    assert_eq!(offset_of!(ControlRequest, law), 32);
    assert_eq!(offset_of!(ControlReply, request_id), 16);
    assert_eq!(offset_of!(ControlReply, reason), 24);
    assert_eq!(offset_of!(ControlReply, accepted), 28);
    assert_eq!(offset_of!(ControlReply, axis_state), 29);
    assert_eq!(offset_of!(SupervisorCommand, request_id), 16);
    assert_eq!(offset_of!(SupervisorCommand, cycles), 24);
    assert_eq!(offset_of!(SupervisorCommand, kind), 28);
    assert_eq!(offset_of!(SupervisorCommand, law), 32);
    assert_eq!(offset_of!(SupervisorReply, request_id), 16);
    assert_eq!(offset_of!(SupervisorReply, cycles_done), 24);
    assert_eq!(offset_of!(SupervisorReply, reason), 28);
    assert_eq!(offset_of!(SupervisorReply, accepted), 32);
}

#[test]
fn telemetry_and_event_offsets() {
    assert_eq!(offset_of!(Telemetry, cycle), 16);
    assert_eq!(offset_of!(Telemetry, x1), 24);
    assert_eq!(offset_of!(Telemetry, x2_true), 56);
    assert_eq!(offset_of!(Telemetry, x1_ref), 72);
    assert_eq!(offset_of!(Telemetry, u), 104);
    assert_eq!(offset_of!(Telemetry, wake_latency_ns), 112);
    assert_eq!(offset_of!(Telemetry, e2e_ns), 144);
    assert_eq!(offset_of!(Telemetry, held_cmd_age_ns), 152);
    assert_eq!(offset_of!(Telemetry, loop_latency_ns), 160);
    assert_eq!(offset_of!(Telemetry, sample_ns), 168);
    assert_eq!(offset_of!(Telemetry, plan_id), 176);
    assert_eq!(offset_of!(Telemetry, rejected_frames), 192);
    assert_eq!(offset_of!(Telemetry, drive_status), 196);
    assert_eq!(offset_of!(Telemetry, law), 200);
    assert_eq!(offset_of!(Telemetry, axis_state), 201);
    assert_eq!(offset_of!(Telemetry, laser_valid), 202);
    assert_eq!(offset_of!(Telemetry, truth_valid), 203);
    assert_eq!(offset_of!(Telemetry, fresh), 204);
    assert_eq!(offset_of!(Telemetry, axis), 205);
    assert_eq!(offset_of!(AxisEvent, cycle), 16);
    assert_eq!(offset_of!(AxisEvent, value), 24);
    assert_eq!(offset_of!(AxisEvent, limit), 32);
    assert_eq!(offset_of!(AxisEvent, kind), 40);
    assert_eq!(offset_of!(AxisEvent, axis), 44);
    assert_eq!(offset_of!(AxisEvent, _reserved), 45);
}

#[test]
fn type_names_are_pinned() {
    use iceoryx2::prelude::ZeroCopySend;
    // SAFETY: type_name is only read.
    unsafe {
        assert_eq!(SensorFrame::type_name(), "flexaxis::SensorFrame/2");
        assert_eq!(DriveCommand::type_name(), "flexaxis::DriveCommand/1");
        assert_eq!(PlanChunk::type_name(), "flexaxis::PlanChunk/2");
        assert_eq!(ControlRequest::type_name(), "flexaxis::ControlRequest/1");
        assert_eq!(ControlReply::type_name(), "flexaxis::ControlReply/1");
        assert_eq!(Telemetry::type_name(), "flexaxis::Telemetry/3");
        assert_eq!(AxisEvent::type_name(), "flexaxis::AxisEvent/2");
        assert_eq!(
            SupervisorCommand::type_name(),
            "flexaxis::SupervisorCommand/1"
        );
        assert_eq!(SupervisorReply::type_name(), "flexaxis::SupervisorReply/1");
    }
}

#[test]
fn an_event_kind_in_files_is_its_name() {
    use ipc_types::messages::EventKind;
    #[derive(serde::Serialize, serde::Deserialize, PartialEq, Debug)]
    struct Line {
        kind: EventKind,
    }
    for kind in EventKind::ALL {
        let text = toml::to_string(&Line { kind }).unwrap();
        assert_eq!(text.trim(), format!("kind = \"{}\"", kind.name()));
        assert_eq!(toml::from_str::<Line>(&text).unwrap(), Line { kind });
    }
}
