//! The real `flexaxis-trajectory` binary in a fresh namespace: the test plays the controller
//! (takes plans and requests, answers them, publishes telemetry of perfect tracking) and the
//! launcher (StartCycles 1), and checks the process streams complete valid plans, starts them,
//! reports the finished cycle, writes `moves.json`, and exits 0 on SIGTERM leaving no files.

use flexaxis_rt::monotonic_ns;
use flexaxis_rt::process::ProcessArgs;
use ipc_types::config::Config;
use ipc_types::messages::{
    AxisState, ControlReply, ControlRequestKind, Limits, PlanChunk, RefPoint, ReplyReason, SeqGate,
    SupervisorCommand, SupervisorCommandKind, SupervisorReply, Telemetry,
};
use ipc_types::services::{self, NamespaceGuard};
use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Read};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// Generous bound for anything the child must do (a loaded 2-core machine).
const PATIENCE: Duration = Duration::from_secs(60);

/// Kills the child if the test fails before it exits by itself.
struct ChildGuard(Option<Child>);

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// A plan as the controller assembles it.
#[derive(Default)]
struct Assembly {
    total: usize,
    points: Vec<RefPoint>,
    complete: bool,
}

#[test]
fn the_binary_runs_a_cycle_against_a_fake_controller_and_stops_on_sigterm() {
    let ns = NamespaceGuard::new("traj_proc").unwrap();
    let run_dir = ns.root().with_file_name(format!("{}run", ns.namespace()));
    std::fs::create_dir_all(&run_dir).unwrap();
    let mut cfg = Config::default();
    cfg.runtime.trajectory.cpu = None;
    let cfg_path = run_dir.join("config.toml");
    std::fs::write(&cfg_path, cfg.to_toml_string()).unwrap();
    let limits = Limits::from_plant(&cfg.plant.params());

    {
        let node = services::create_node(ns.config(), "fake_controller").unwrap();
        let plan_svc = services::plan_service(&node).unwrap();
        let req_svc = services::control_request_service(&node).unwrap();
        let rep_svc = services::control_reply_service(&node).unwrap();
        let tel_svc = services::telemetry_service(&node).unwrap();
        let cmd_svc = services::supervisor_command_service(&node).unwrap();
        let sup_rep_svc = services::supervisor_reply_service(&node).unwrap();
        let plans = services::subscriber(&plan_svc).unwrap();
        let requests = services::subscriber(&req_svc).unwrap();
        let replies = services::publisher(&rep_svc).unwrap();
        let telemetry = services::publisher(&tel_svc).unwrap();
        let commands = services::publisher(&cmd_svc).unwrap();
        let sup_replies = services::subscriber(&sup_rep_svc).unwrap();

        let args = ProcessArgs {
            config: cfg_path.clone(),
            namespace: ns.namespace().to_string(),
            root: ns.root().to_path_buf(),
            run_dir: run_dir.clone(),
            epoch_ns: monotonic_ns(),
            parent_pid: None,
            budget: None,
            faults: None,
        };
        let mut child = Command::new(env!("CARGO_BIN_EXE_flexaxis-trajectory"))
            .args(args.to_args())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let stdout = child.stdout.take().unwrap();
        let mut stderr = child.stderr.take().unwrap();
        let pid = child.id() as i32;
        let mut guard = ChildGuard(Some(child));
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                let _ = tx.send(line);
            }
        });
        let err_thread = std::thread::spawn(move || {
            let mut s = String::new();
            let _ = stderr.read_to_string(&mut s);
            s
        });
        let ready = rx.recv_timeout(PATIENCE).expect("READY line");
        assert_eq!(ready, "READY");

        // The launcher's side.
        let start_id = 11;
        commands
            .send_copy(SupervisorCommand::new(
                1,
                monotonic_ns(),
                start_id,
                SupervisorCommandKind::StartCycles { cycles: 1 },
            ))
            .unwrap();

        // The controller's side, until the run's final reply.
        let mut plan_gate = SeqGate::new();
        let mut reply_gate = SeqGate::new();
        let mut request_gate = SeqGate::new();
        let mut assemblies: BTreeMap<u32, Assembly> = BTreeMap::new();
        let mut started: Vec<u32> = Vec::new();
        let mut kinds: Vec<u32> = Vec::new();
        let mut sup_answers: Vec<SupervisorReply> = Vec::new();
        let (mut ctl_seq, mut tel_seq, mut cycle) = (0u64, 0u64, 0u64);
        let mut playing: Option<(u32, usize)> = None;
        let mut hold_x = 0.0;
        let deadline = Instant::now() + PATIENCE;
        while sup_answers
            .iter()
            .filter(|r| r.request_id == start_id)
            .count()
            < 2
        {
            assert!(
                Instant::now() < deadline,
                "no final reply; got {sup_answers:?}"
            );
            while let Some(c) = plans.receive().unwrap() {
                let c: PlanChunk = *c;
                plan_gate.check(&c, &limits).expect("valid chunk");
                let a = assemblies.entry(c.plan_id).or_default();
                assert_eq!(c.first_index as usize, a.points.len(), "in order");
                a.total = c.total_len as usize;
                a.points.extend_from_slice(c.valid_samples());
                a.complete = c.is_last() && a.points.len() == a.total;
            }
            while let Some(r) = requests.receive().unwrap() {
                request_gate.check(&*r, &limits).expect("valid request");
                let kind = r.kind().unwrap();
                kinds.push(r.kind);
                if let ControlRequestKind::StartPlan { plan_id } = kind {
                    let a = &assemblies[&plan_id];
                    assert!(
                        a.complete,
                        "StartPlan {plan_id} before its plan was complete"
                    );
                    started.push(plan_id);
                    playing = Some((plan_id, 0));
                }
                ctl_seq += 1;
                let reply = ControlReply::new(
                    ctl_seq,
                    monotonic_ns(),
                    r.request_id,
                    ReplyReason::Ok,
                    AxisState::Holding,
                );
                reply_gate.check(&reply, &limits).unwrap();
                replies.send_copy(reply).unwrap();
            }
            while let Some(r) = sup_replies.receive().unwrap() {
                sup_answers.push(*r);
            }
            // Ten 1 ms records every loop: perfect tracking of the plan being played, then hold.
            for _ in 0..10 {
                let (plan_id, k) = playing.unwrap_or((0, 0));
                let (p, index, state) = match assemblies.get(&plan_id) {
                    Some(a) if playing.is_some() => {
                        let i = k.min(a.total - 1);
                        let state = if k + 1 >= a.total {
                            AxisState::Holding
                        } else {
                            AxisState::Moving
                        };
                        (a.points[i], i as u32, state)
                    }
                    _ => (
                        RefPoint {
                            x1: hold_x,
                            x2: hold_x,
                            ..RefPoint::default()
                        },
                        0,
                        AxisState::Holding,
                    ),
                };
                if let Some((id, k)) = playing.as_mut() {
                    *k += 1;
                    if *k > assemblies[id].total + 2000 {
                        hold_x = p.x1;
                        playing = None;
                    }
                }
                tel_seq += 1;
                cycle += 1;
                telemetry
                    .send_copy(Telemetry {
                        seq: tel_seq,
                        t_ns: monotonic_ns(),
                        cycle,
                        x1: p.x1,
                        x2_true: p.x2,
                        truth_valid: 1,
                        x1_ref: p.x1,
                        v1_ref: p.v1,
                        a1_ref: p.a1,
                        x2_ref: p.x2,
                        plan_id,
                        plan_index: index,
                        axis_state: state.code(),
                        ..Telemetry::default()
                    })
                    .unwrap();
            }
            std::thread::sleep(Duration::from_millis(5));
        }

        let first = sup_answers
            .iter()
            .find(|r| r.request_id == start_id)
            .unwrap();
        assert!(first.accepted() && first.cycles_done == 0);
        let last = sup_answers
            .iter()
            .rfind(|r| r.request_id == start_id)
            .unwrap();
        assert!(last.accepted(), "{last:?}");
        assert_eq!(last.cycles_done, 1);
        assert_eq!(
            kinds[0],
            ControlRequestKind::ENABLE,
            "Enable before the first move"
        );
        assert_eq!(started, vec![1, 2]);
        for (id, (from, to)) in [(1, (0.0, 0.9)), (2, (0.9, 0.0))] {
            let a = &assemblies[&id];
            assert!(a.complete);
            assert_eq!((a.points[0].x1, a.points[a.total - 1].x1), (from, to));
        }
        assert_eq!(plan_gate.gaps, 0);

        let moves: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(run_dir.join("moves.json")).unwrap())
                .unwrap();
        let moves = moves.as_array().unwrap();
        assert_eq!(moves.len(), 2);
        for m in moves {
            assert_eq!(m["completed"], serde_json::json!(true), "{m}");
            assert!(m["metrics"]["m_settle_0.2"].is_number(), "{m}");
            assert_eq!(m["metrics"]["e1_max"], serde_json::json!(0.0), "{m}");
            assert!(m["laser"]["laser_samples"].is_number(), "{m}");
            assert!(m["refused"].is_null());
        }

        // SIGTERM: exit 0 after writing the files.
        // SAFETY: kill with a pid of our own child that has not been reaped yet.
        assert_eq!(unsafe { libc::kill(pid, libc::SIGTERM) }, 0);
        let mut child = guard.0.take().unwrap();
        let deadline = Instant::now() + PATIENCE;
        let status = loop {
            if let Some(s) = child.try_wait().unwrap() {
                break s;
            }
            assert!(Instant::now() < deadline, "no exit after SIGTERM");
            std::thread::sleep(Duration::from_millis(10));
        };
        let err = err_thread.join().unwrap();
        println!("child stderr:\n{err}");
        assert!(status.success(), "exit {status:?}; stderr:\n{err}");
        assert!(err.contains("preflight"), "{err}");
        assert!(err.contains("move 1 back: m_settle_0.2"), "{err}");
        for f in [
            "moves.json",
            "trajectory_preflight.json",
            "trajectory_summary.json",
        ] {
            assert!(run_dir.join(f).is_file(), "{f} missing");
        }
        let summary: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(run_dir.join("trajectory_summary.json")).unwrap(),
        )
        .unwrap();
        assert_eq!(summary["cycles_done"], serde_json::json!(1));
        assert_eq!(
            summary["counters"]["commands_refused"],
            serde_json::json!(0)
        );
    }
    let left = services::remove_namespace(ns.config(), ns.namespace(), ns.root());
    assert!(left.is_empty(), "left behind: {left:?}");
    assert!(services::leftover_files(ns.namespace()).unwrap().is_empty());
    std::fs::remove_dir_all(&run_dir).unwrap();
}
