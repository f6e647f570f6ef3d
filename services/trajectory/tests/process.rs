//! The real `flexaxis-trajectory` binary in a fresh namespace, given a run description
//! (`run.toml`): the test plays the controller (takes plans and requests, answers them once for
//! the machine, publishes one telemetry record of perfect tracking per axis per cycle) and the
//! launcher (StartCycles 1), and checks the process streams complete valid plans for every
//! axis, starts them, reports the finished cycle, writes every axis's moves file (`moves.json`
//! for the first, `moves_<name>.json` for the others), and exits 0 on SIGTERM leaving no files.
//! Once for a single-axis configuration, once for the robot of `launch/robot.toml`.

use flexaxis_rt::monotonic_ns;
use flexaxis_rt::process::ProcessArgs;
use ipc_types::budget::BudgetLimits;
use ipc_types::config::Config;
use ipc_types::machine_config::MachineConfig;
use ipc_types::messages::{
    AxisState, ControlReply, ControlRequestKind, Limits, PlanChunk, RefPoint, ReplyReason, SeqGate,
    SupervisorCommand, SupervisorCommandKind, SupervisorReply, Telemetry,
};
use ipc_types::run::{RunDescription, RUN_FILE};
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
    let mut cfg = Config::default();
    cfg.runtime.trajectory.cpu = None;
    let moves = run_binary("traj_proc", &MachineConfig::from_single(&cfg));
    assert_eq!(moves.len(), 1);
    assert_eq!(moves[0].0, "moves.json");
    for (m, (start, target)) in moves[0].1.iter().zip([(0.0, 0.9), (0.9, 0.0)]) {
        assert_eq!(
            (m["start"].as_f64(), m["target"].as_f64()),
            (Some(start), Some(target))
        );
        assert_eq!(m["mode"], serde_json::json!("motor"));
    }
}

#[test]
fn the_binary_runs_the_robot_and_writes_every_axis_moves() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../launch/robot.toml");
    let mut mc = MachineConfig::load(&path).unwrap();
    mc.runtime.trajectory.cpu = None;
    let moves = run_binary("traj_robot", &mc);
    let names: Vec<&str> = moves.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(names, ["moves.json", "moves_y.json", "moves_z.json"]);
    let ends = [
        [(0.0, 0.9), (0.9, 0.0)],
        [(0.0, 0.4), (0.4, 0.0)],
        [(0.315, 0.315); 2],
    ];
    for (axis, (name, moves)) in moves.iter().enumerate() {
        for (k, m) in moves.iter().enumerate() {
            let (start, target) = ends[axis][k];
            assert_eq!(m["start"].as_f64(), Some(start), "{name}");
            assert_eq!(m["target"].as_f64(), Some(target), "{name}");
            assert_eq!(m["plan_id"], serde_json::json!(k + 1), "{name}");
        }
    }
}

/// Runs the binary on `mc` for one cycle against the fake controller; every axis's moves file
/// (name, its moves), each checked: two completed moves with metrics.
fn run_binary(tag: &str, mc: &MachineConfig) -> Vec<(String, Vec<serde_json::Value>)> {
    let ns = NamespaceGuard::new(tag).unwrap();
    let run_dir = ns.root().with_file_name(format!("{}run", ns.namespace()));
    std::fs::create_dir_all(&run_dir).unwrap();
    let n = mc.machine.axes.len();
    let budgets = vec![BudgetLimits::from_margins(Some(2.7e-3), Some(13e-3), 2.0); n];
    let run = RunDescription::new(mc, &budgets).unwrap();
    let cfg_path = run_dir.join(RUN_FILE);
    run.save(&cfg_path).unwrap();
    let limits: Vec<Limits> = run.limits();
    let names: Vec<String> = run.names().map(str::to_string).collect();
    let mut files = Vec::new();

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
        // Keyed by (plan id, axis).
        let mut assemblies: BTreeMap<(u32, u8), Assembly> = BTreeMap::new();
        let mut started: Vec<u32> = Vec::new();
        let mut kinds: Vec<u32> = Vec::new();
        let mut sup_answers: Vec<SupervisorReply> = Vec::new();
        let (mut ctl_seq, mut tel_seq, mut cycle) = (0u64, 0u64, 0u64);
        let mut playing: Option<(u32, usize)> = None;
        let mut hold_x = mc.machine.path.start.clone();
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
                plan_gate
                    .check(&c, &limits[c.axis as usize])
                    .expect("valid chunk");
                let a = assemblies.entry((c.plan_id, c.axis)).or_default();
                assert_eq!(c.first_index as usize, a.points.len(), "in order");
                a.total = c.total_len as usize;
                a.points.extend_from_slice(c.valid_samples());
                a.complete = c.is_last() && a.points.len() == a.total;
            }
            while let Some(r) = requests.receive().unwrap() {
                request_gate.check(&*r, &limits[0]).expect("valid request");
                let kind = r.kind().unwrap();
                kinds.push(r.kind);
                if let ControlRequestKind::StartPlan { plan_id } = kind {
                    for axis in 0..n as u8 {
                        let a = &assemblies[&(plan_id, axis)];
                        assert!(
                            a.complete,
                            "StartPlan {plan_id} before axis {axis}'s plan was complete"
                        );
                    }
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
                reply_gate.check(&reply, &limits[0]).unwrap();
                replies.send_copy(reply).unwrap();
            }
            while let Some(r) = sup_replies.receive().unwrap() {
                sup_answers.push(*r);
            }
            // Ten 1 ms cycles every loop, a record per axis: perfect tracking of the plan being
            // played, then hold.
            for _ in 0..10 {
                let (plan_id, k) = playing.unwrap_or((0, 0));
                cycle += 1;
                let mut last = Vec::new();
                for (axis, &held) in hold_x.iter().enumerate() {
                    let (p, index, state) = match assemblies.get(&(plan_id, axis as u8)) {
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
                                x1: held,
                                x2: held,
                                ..RefPoint::default()
                            },
                            0,
                            AxisState::Holding,
                        ),
                    };
                    last.push(p.x1);
                    tel_seq += 1;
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
                            axis: axis as u8,
                            ..Telemetry::default()
                        })
                        .unwrap();
                }
                if let Some((id, k)) = playing.as_mut() {
                    *k += 1;
                    if *k > assemblies[&(*id, 0)].total + 2000 {
                        hold_x = last;
                        playing = None;
                    }
                }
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
        let path = &mc.machine.path;
        for axis in 0..n {
            let (a, b) = (path.start[axis], path.target[axis]);
            for (id, (from, to)) in [(1, (a, b)), (2, (b, a))] {
                let a = &assemblies[&(id, axis as u8)];
                assert!(a.complete);
                assert_eq!((a.points[0].x1, a.points[a.total - 1].x1), (from, to));
            }
        }
        assert_eq!(
            assemblies.len(),
            2 * n,
            "one plan id per move for every axis"
        );
        assert_eq!(plan_gate.gaps, 0);

        for (axis, name) in names.iter().enumerate() {
            let file = if axis == 0 {
                "moves.json".to_string()
            } else {
                format!("moves_{name}.json")
            };
            let text = std::fs::read_to_string(run_dir.join(&file)).unwrap();
            let moves: serde_json::Value = serde_json::from_str(&text).unwrap();
            let moves = moves.as_array().unwrap().clone();
            assert_eq!(moves.len(), 2, "{file}");
            // The file reads back as the type it was written from (the launcher's report
            // reads it so).
            let typed = flexaxis_trajectory::supervisor::read_moves(&run_dir.join(&file))
                .unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(typed.len(), 2, "{file}");
            assert!(typed.iter().all(|m| m.completed), "{file}");
            assert_eq!(
                serde_json::to_value(&typed).unwrap(),
                serde_json::Value::Array(moves.clone()),
                "{file}: written and read by the same type"
            );
            for m in &moves {
                assert_eq!(m["completed"], serde_json::json!(true), "{file}: {m}");
                assert!(m["metrics"]["m_settle_0.2"].is_number(), "{file}: {m}");
                assert_eq!(
                    m["metrics"]["e1_max"],
                    serde_json::json!(0.0),
                    "{file}: {m}"
                );
                assert!(m["laser"]["laser_samples"].is_number(), "{file}: {m}");
                assert!(m["refused"].is_null());
            }
            files.push((file, moves));
        }
        // No other axis file.
        let extra: Vec<_> = std::fs::read_dir(&run_dir)
            .unwrap()
            .filter_map(|e| e.ok()?.file_name().into_string().ok())
            .filter(|f| f.starts_with("moves") && !files.iter().any(|(n, _)| n == f))
            .collect();
        assert!(extra.is_empty(), "{extra:?}");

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
        // Each move's metrics are logged as fields (its JSON-lines log, flushed at exit).
        let log = std::fs::read_to_string(run_dir.join("trajectory.log.jsonl")).unwrap();
        let move_back_logged = log
            .lines()
            .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
            .any(|v| {
                let f = &v["fields"];
                f["message"] == "move done"
                    && f["index"] == 1
                    && f["direction"] == "back"
                    && f["m_settle_0_2_s"].is_number()
            });
        assert!(move_back_logged, "{log}");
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
    files
}
