//! The trajectory process: the shell around [`crate::supervisor::Supervisor`]. It opens the
//! iceoryx2 ports, feeds the supervisor the validated messages and the time every
//! [`LOOP_PERIOD`] (a plain sleep: it is not real-time and never in the controller's path, on
//! the normal scheduler unless `runtime.trajectory.priority > 0`), delivers what it sends, and
//! writes the run folder's files: every axis's moves (`moves.json` for the first axis,
//! `moves_<name>.json` for each other, [`crate::supervisor::moves_file_name`]) and
//! `trajectory_summary.json`. Its configuration (`--config`) is the run description the
//! launcher resolved (`run.toml`, [`ipc_types::run::RunDescription`]). The protocol itself is
//! documented in [`crate::supervisor`].

use crate::supervisor::{Delivery, Link, Settings, Supervisor, LOOP_PERIOD};
use anyhow::Context as _;
use flexaxis_rt::process::{announce_ready, install_stop_handlers, stop_requested, ProcessArgs};
use flexaxis_rt::RtSetup;
use iceoryx2::port::SendError;
use ipc_types::messages::{ControlRequest, MoveDone, PlanChunk, SupervisorReply};
use ipc_types::run::RunDescription;
use ipc_types::services::{self, Pub};
use std::path::Path;
use std::process::ExitCode;

struct IpcLink {
    plan: Pub<PlanChunk>,
    request: Pub<ControlRequest>,
    reply: Pub<SupervisorReply>,
    moves: Pub<MoveDone>,
}

fn deliver<T: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + Copy + 'static>(
    p: &Pub<T>,
    v: &T,
) -> Delivery {
    match p.send_copy(*v) {
        Ok(0) => Delivery::Retry,
        Ok(_) => Delivery::Delivered,
        Err(SendError::UnableToDeliver | SendError::LoanError(_)) => Delivery::Retry,
        Err(_) => Delivery::Failed,
    }
}

impl Link for IpcLink {
    fn send_chunk(&mut self, chunk: &PlanChunk) -> Delivery {
        deliver(&self.plan, chunk)
    }
    fn send_request(&mut self, request: &ControlRequest) -> Delivery {
        deliver(&self.request, request)
    }
    fn send_reply(&mut self, reply: &SupervisorReply) -> Delivery {
        deliver(&self.reply, reply)
    }
    fn send_move(&mut self, done: &MoveDone) -> Delivery {
        deliver(&self.moves, done)
    }
}

/// Writes `text` to `path` through a temporary file and a rename, so a reader (or a kill)
/// never sees half a file.
fn write_atomic(path: &Path, text: &str) -> std::io::Result<()> {
    let tmp = path.with_extension("json.tmp");
    std::fs::write(&tmp, text)?;
    std::fs::rename(&tmp, path)
}

/// Every axis's moves file.
fn write_moves(run_dir: &Path, sup: &Supervisor) -> anyhow::Result<()> {
    for (name, moves) in sup.move_files() {
        let text = serde_json::to_string_pretty(moves)? + "\n";
        let path = run_dir.join(name);
        write_atomic(&path, &text).with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(())
}

fn write_summary(run_dir: &Path, sup: &Supervisor) -> anyhow::Result<()> {
    let mut gates = serde_json::Map::new();
    for (name, g) in sup.gates() {
        let rejects: serde_json::Map<String, serde_json::Value> = g
            .rejects
            .iter()
            .filter(|&(_, n)| n > 0)
            .map(|(k, n)| (k.name().to_string(), n.into()))
            .collect();
        gates.insert(
            name.into(),
            serde_json::json!({"accepted": g.accepted, "gaps": g.gaps, "rejects": rejects}),
        );
    }
    let v = serde_json::json!({
        "counters": sup.counters(),
        "cycles_done": sup.cycles_done_total(),
        "moves": sup.moves().len(),
        "inputs": gates,
    });
    let path = run_dir.join("trajectory_summary.json");
    write_atomic(&path, &(serde_json::to_string_pretty(&v)? + "\n"))
        .with_context(|| format!("cannot write {}", path.display()))
}

/// The trajectory process (see the module doc); exit 0 on SIGTERM/SIGINT or Shutdown, after
/// writing the moves files and `trajectory_summary.json`; 1 with a message on a setup error.
pub fn run(args: ProcessArgs) -> ExitCode {
    tracing::info!(
        pid = std::process::id(),
        namespace = %args.namespace,
        run_dir = %args.run_dir.display(),
        "started"
    );
    let code = match run_process(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{e:#}");
            ExitCode::from(1)
        }
    };
    if let Some(left) =
        services::clean_up_if_launcher_gone(args.parent_pid, &args.namespace, &args.root)
    {
        tracing::warn!(
            files = left.len(),
            "the launcher is gone; shared memory of the run left after clean-up"
        );
    }
    code
}

fn run_process(args: &ProcessArgs) -> anyhow::Result<()> {
    install_stop_handlers(args.parent_pid);
    let cfg = RunDescription::load(&args.config).context("loading the run description")?;
    services::create_private_dir(&args.run_dir)?;

    let section = cfg.runtime.trajectory;
    let applied = RtSetup {
        cpu: section.cpu,
        fifo_priority: (section.priority > 0).then_some(section.priority),
        lock_memory: false,
        dma_latency: false,
        prefault_stack_bytes: 0,
    }
    .apply();
    tracing::info!(
        priority = section.priority,
        preflight = %applied.preflight.render(),
        "real-time setup (not real-time by design)"
    );
    for w in &applied.preflight.warnings {
        tracing::warn!(warning = %w, "real-time setup");
    }
    let preflight_path = args.run_dir.join("trajectory_preflight.json");
    write_atomic(
        &preflight_path,
        &(serde_json::to_string_pretty(&applied.preflight)? + "\n"),
    )
    .with_context(|| format!("cannot write {}", preflight_path.display()))?;

    let icfg = services::run_config(&args.namespace, &args.root)?;
    let node = services::create_node(&icfg, "trajectory")?;
    let plan_svc = services::plan_service(&node)?;
    let request_svc = services::control_request_service(&node)?;
    let reply_svc = services::supervisor_reply_service(&node)?;
    let control_reply_svc = services::control_reply_service(&node)?;
    let telemetry_svc = services::telemetry_service(&node)?;
    let command_svc = services::supervisor_command_service(&node)?;
    let events_svc = services::events_service(&node)?;
    let mut link = IpcLink {
        plan: services::publisher(&plan_svc)?,
        request: services::publisher(&request_svc)?,
        reply: services::publisher(&reply_svc)?,
        moves: services::publisher(&services::moves_service(&node)?)?,
    };
    let control_replies = services::subscriber(&control_reply_svc)?;
    let telemetry = services::subscriber(&telemetry_svc)?;
    let commands = services::subscriber(&command_svc)?;
    let events = services::subscriber(&events_svc)?;

    let mut sup = Supervisor::new(Settings::from_run(&cfg));
    write_moves(&args.run_dir, &sup)?;
    announce_ready();

    let result = (|| -> anyhow::Result<()> {
        while !stop_requested() && !sup.exit_requested() {
            let now = flexaxis_rt::monotonic_ns();
            while let Some(s) = commands.receive().context("supervisor commands")? {
                sup.on_command(&s, now);
            }
            while let Some(s) = control_replies.receive().context("control replies")? {
                sup.on_control_reply(&s, now);
            }
            while let Some(s) = telemetry.receive().context("telemetry")? {
                sup.on_telemetry(&s, now);
            }
            while let Some(s) = events.receive().context("axis events")? {
                sup.on_event(&s, now);
            }
            sup.tick(&mut link, flexaxis_rt::monotonic_ns());
            if sup.take_moves_changed() {
                write_moves(&args.run_dir, &sup)?;
            }
            std::thread::sleep(LOOP_PERIOD);
        }
        Ok(())
    })();
    sup.finish();
    write_moves(&args.run_dir, &sup)?;
    write_summary(&args.run_dir, &sup)?;
    result
}
