//! Publish/subscribe through real iceoryx2 services. Every test runs in its own namespace and
//! run folder, cleaned by a `NamespaceGuard` even when the test fails.

use iceoryx2::port::publisher::PublisherCreateError;
use iceoryx2::port::SendError;
use ipc_types::messages::{
    DriveCommand, LawCode, Limits, MachineCommand, MachineFrame, MachineSample, PlanChunk,
    RefPoint, SensorFrame, SeqGate, Telemetry, PLAN_CHUNK_LEN,
};
use ipc_types::services::{self, NamespaceGuard, ServiceError};

fn axis_frame(seq: u64, x1: f64) -> SensorFrame {
    let mut f = SensorFrame {
        seq,
        t_ns: 1_000 + seq,
        x1,
        v1: 0.5,
        a2: -1.5,
        applied_force: 120.0,
        ..Default::default()
    };
    f.set_flags(true, false, false);
    f
}

/// A sample of three axes.
fn frame(seq: u64) -> MachineFrame {
    let mut m = MachineFrame::empty(seq, 1_000 + seq);
    for (i, x1) in [0.25, 0.1, 0.315].into_iter().enumerate() {
        m.axes[i] = axis_frame(seq, x1);
    }
    m.axis_count = 3;
    m
}

#[test]
fn sensor_frame_round_trip() {
    let ns = NamespaceGuard::new("roundtrip").unwrap();
    {
        let io = services::create_node(ns.config(), "io").unwrap();
        let ctl = services::create_node(ns.config(), "controller").unwrap();
        let pub_svc = services::sensor_service(&io).unwrap();
        let sub_svc = services::sensor_service(&ctl).unwrap();
        let publisher = services::publisher(&pub_svc).unwrap();
        let subscriber = services::subscriber(&sub_svc).unwrap();

        let sent = frame(1);
        let delivered = publisher
            .loan_uninit()
            .unwrap()
            .write_payload(sent)
            .send()
            .unwrap();
        assert_eq!(delivered, 1);

        let sample = subscriber.receive().unwrap().expect("one frame");
        let got: MachineFrame = *sample;
        assert_eq!(got, sent);
        got.validate(0, &[Limits::default(); 3]).unwrap();
        assert_eq!(got.used().len(), 3);
        assert_eq!(got.axes[2].x1, 0.315);
        let mut gate = SeqGate::new();
        gate.check(&got.axes[0], &Limits::default()).unwrap();
        assert_eq!(gate.last_seq, 1);
        drop(sample);
        assert!(subscriber.receive().unwrap().is_none());
    }
    assert_eq!(
        services::remove_namespace(ns.config(), ns.namespace(), ns.root()),
        Vec::<std::path::PathBuf>::new()
    );
}

#[test]
fn second_drive_command_publisher_is_refused() {
    let ns = NamespaceGuard::new("onepub").unwrap();
    {
        let a = services::create_node(ns.config(), "controller").unwrap();
        let b = services::create_node(ns.config(), "rogue").unwrap();
        let svc_a = services::drive_command_service(&a).unwrap();
        let svc_b = services::drive_command_service(&b).unwrap();
        let first = services::publisher(&svc_a).unwrap();
        match services::publisher(&svc_b) {
            Err(ServiceError::Publisher { service, source }) => {
                assert_eq!(source, PublisherCreateError::ExceedsMaxSupportedPublishers);
                assert_eq!(service, services::DRIVE_COMMAND.name);
            }
            other => panic!("second publisher not refused: {other:?}"),
        }
        // The first one still works.
        let mut cmd = MachineCommand::empty(1, 10);
        cmd.axes[0] = DriveCommand::new(1, 10, 5.0, true, LawCode::Accfb, 1, 5);
        cmd.axis_count = 1;
        first.send_copy(cmd).unwrap();
    }
    assert!(services::remove_namespace(ns.config(), ns.namespace(), ns.root()).is_empty());
}

#[test]
fn nothing_left_after_everything_is_dropped() {
    let ns = NamespaceGuard::new("leftover").unwrap();
    {
        let node = services::create_node(ns.config(), "all").unwrap();
        let other = services::create_node(ns.config(), "all_again").unwrap();
        // Every service, opened twice from two nodes with the same settings.
        let s1 = services::sensor_service(&node).unwrap();
        let _ = services::sensor_service(&other).unwrap();
        let _p = services::publisher(&s1).unwrap();
        let _s = services::subscriber(&s1).unwrap();
        let _ = services::drive_command_service(&node).unwrap();
        let _ = services::drive_command_service(&other).unwrap();
        let _ = services::plan_service(&node).unwrap();
        let _ = services::plan_service(&other).unwrap();
        let _ = services::control_request_service(&node).unwrap();
        let _ = services::control_request_service(&other).unwrap();
        let _ = services::control_reply_service(&node).unwrap();
        let _ = services::control_reply_service(&other).unwrap();
        let _ = services::telemetry_service(&node).unwrap();
        let _ = services::telemetry_service(&other).unwrap();
        let _ = services::events_service(&node).unwrap();
        let _ = services::events_service(&other).unwrap();
        let _ = services::supervisor_command_service(&node).unwrap();
        let _ = services::supervisor_command_service(&other).unwrap();
        let _ = services::supervisor_reply_service(&node).unwrap();
        let _ = services::supervisor_reply_service(&other).unwrap();
        assert!(!ns.leftover_files().is_empty(), "a live run has files");
        assert_eq!(services::alive_nodes(ns.config()).unwrap(), 2);
    }
    let left = services::remove_namespace(ns.config(), ns.namespace(), ns.root());
    assert!(left.is_empty(), "left behind: {left:?}");
    assert!(services::leftover_files(ns.namespace()).unwrap().is_empty());
    assert!(!ns.root().exists(), "run folder removed");
}

fn chunk(seq: u64) -> PlanChunk {
    let mut c = PlanChunk {
        seq,
        t_ns: seq,
        dt: 1e-3,
        start: 0.0,
        target: 0.9,
        plan_id: 1,
        first_index: 0,
        count: PLAN_CHUNK_LEN as u32,
        total_len: PLAN_CHUNK_LEN as u32,
        mode: 0,
        last: 1,
        ..Default::default()
    };
    c.samples = [RefPoint {
        x1: 0.1,
        v1: 0.0,
        a1: 0.0,
        x2: 0.1,
    }; PLAN_CHUNK_LEN];
    c
}

#[test]
fn full_plan_buffer_fails_without_blocking_and_loses_nothing() {
    let ns = NamespaceGuard::new("plan").unwrap();
    {
        let node = services::create_node(ns.config(), "plan").unwrap();
        let svc = services::plan_service(&node).unwrap();
        let publisher = services::publisher(&svc).unwrap();
        let subscriber = services::subscriber(&svc).unwrap();
        let capacity = services::PLAN.subscriber_max_buffer_size as u64;
        for seq in 1..=capacity {
            assert_eq!(publisher.send_copy(chunk(seq)).unwrap(), 1);
        }
        // The buffer is full: the next send returns an error instead of spinning.
        assert_eq!(
            publisher.send_copy(chunk(capacity + 1)),
            Err(SendError::UnableToDeliver)
        );
        let limits = Limits::default();
        let mut gate = SeqGate::new();
        while let Some(s) = subscriber.receive().unwrap() {
            gate.check(&*s, &limits).unwrap();
        }
        assert_eq!(gate.accepted, capacity);
        assert_eq!(gate.gaps, 0);
        // Room again: the refused chunk can be resent.
        assert_eq!(publisher.send_copy(chunk(capacity + 1)).unwrap(), 1);
    }
    assert!(services::remove_namespace(ns.config(), ns.namespace(), ns.root()).is_empty());
}

#[test]
fn telemetry_overflow_keeps_newest_and_gaps_count_the_loss() {
    let ns = NamespaceGuard::new("telemetry").unwrap();
    {
        let node = services::create_node(ns.config(), "telemetry").unwrap();
        let svc = services::telemetry_service(&node).unwrap();
        let publisher = services::publisher(&svc).unwrap();
        let subscriber = services::subscriber(&svc).unwrap();
        let record = |seq: u64| Telemetry {
            seq,
            t_ns: seq,
            cycle: seq - 1,
            ..Default::default()
        };
        let limits = Limits::default();
        let mut gate = SeqGate::new();
        publisher.send_copy(record(1)).unwrap();
        let first = subscriber.receive().unwrap().unwrap();
        gate.check(&*first, &limits).unwrap();
        drop(first);

        let buffer = services::TELEMETRY.subscriber_max_buffer_size as u64;
        let last = 1 + buffer + 500;
        for seq in 2..=last {
            // Never blocks: safe overflow overwrites the oldest.
            publisher.send_copy(record(seq)).unwrap();
        }
        let mut received = 0;
        while let Some(s) = subscriber.receive().unwrap() {
            gate.check(&*s, &limits).unwrap();
            received += 1;
        }
        assert_eq!(received, buffer);
        assert_eq!(gate.last_seq, last);
        assert_eq!(gate.gaps, 500, "lost records show as sequence gaps");
    }
    assert!(services::remove_namespace(ns.config(), ns.namespace(), ns.root()).is_empty());
}

const CHILD_ENV: &str = "FLEXAXIS_DEAD_NODE_NAMESPACE";

/// Run only as the child of `dead_node_is_cleaned_up`: creates a node with ports and exits
/// without running destructors, leaving a dead node behind.
#[test]
#[ignore = "helper process of dead_node_is_cleaned_up"]
fn child_leaves_dead_node() {
    let Ok(namespace) = std::env::var(CHILD_ENV) else {
        return;
    };
    let root = std::path::PathBuf::from(std::env::var(format!("{CHILD_ENV}_ROOT")).unwrap());
    let cfg = services::run_config(&namespace, &root).unwrap();
    let node = services::create_node(&cfg, "doomed").unwrap();
    let svc = services::sensor_service(&node).unwrap();
    let publisher = services::publisher(&svc).unwrap();
    publisher.send_copy(frame(1)).unwrap();
    std::process::exit(0);
}

#[test]
fn dead_node_is_cleaned_up() {
    let ns = NamespaceGuard::new("dead").unwrap();
    let status = std::process::Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "child_leaves_dead_node",
            "--ignored",
            "--nocapture",
        ])
        .env(CHILD_ENV, ns.namespace())
        .env(format!("{CHILD_ENV}_ROOT"), ns.root())
        .status()
        .unwrap();
    assert!(status.success());
    assert!(!ns.leftover_files().is_empty(), "the dead child left files");
    assert_eq!(services::alive_nodes(ns.config()).unwrap(), 0);
    assert_eq!(services::cleanup_dead_nodes(ns.config()).unwrap(), 1);
    assert_eq!(services::cleanup_dead_nodes(ns.config()).unwrap(), 0);
    // The slot of the dead publisher is free again.
    {
        let node = services::create_node(ns.config(), "successor").unwrap();
        let svc = services::sensor_service(&node).unwrap();
        let _publisher = services::publisher(&svc).unwrap();
    }
    let left = services::remove_namespace(ns.config(), ns.namespace(), ns.root());
    assert!(left.is_empty(), "left behind: {left:?}");
}

#[test]
fn run_config_rejects_bad_namespace_and_root() {
    let root = services::default_run_root("fx_ok_").unwrap();
    assert!(matches!(
        services::run_config("bad/prefix", &root),
        Err(ServiceError::InvalidNamespace { .. })
    ));
    assert!(matches!(
        services::run_config("fx_ok_", std::path::Path::new("relative/dir")),
        Err(ServiceError::InvalidRoot { .. })
    ));
    let cfg = services::run_config("fx_ok_", &root).unwrap();
    assert_eq!(cfg.global.prefix.as_str(), "fx_ok_");
    assert_eq!(cfg.global.root_path().as_str(), root.to_str().unwrap());
}

#[test]
fn namespaces_are_unique() {
    let a = services::new_namespace("t/x y");
    let b = services::new_namespace("t/x y");
    assert_ne!(a, b);
    assert!(a.starts_with("fx_txy_"));
    assert!(a.ends_with('_'));
    services::run_config(&a, &services::default_run_root(&a).unwrap()).unwrap();
}
