//! The bridge process (`flexaxis proc bridge`): shared memory in, Zenoh out.
//!
//! One loop every [`TICK`] on the normal scheduler: it drains the telemetry and event
//! subscribers (validated by sequence gates: rejected and lost records are counted), keeps the
//! status (last record per axis, latency windows, newest events), hands the JSON of what it
//! publishes to a publisher thread through a bounded queue (full: dropped and counted, so a slow
//! network never backs up into shared memory; Zenoh's own queue drops too, seen by subscribers
//! as sequence gaps), answers status queries, refuses commands on the
//! telemetry session, and passes commands of the authenticated session to the launcher
//! (`flexaxis/bridge/command`), answering each with the launcher's reply or a timeout. It reads
//! its section from `RUN_DIR/zenoh.toml` (written by the launcher) and writes
//! `RUN_DIR/bridge_summary.json` at the end.

use crate::config::ZenohSection;
use crate::keys::Keys;
use crate::window::LatencyWindow;
use crate::wire::{AxisStatus, BridgeCounts, CommandReply, CommandRequest, Status, STATUS_EVENTS};
use anyhow::{anyhow, Context as _};
use flexaxis_rt::monotonic_ns;
use flexaxis_rt::process::{announce_ready, install_stop_handlers, stop_requested, ProcessArgs};
use ipc_types::json_forms::{law_name, state_name, MoveDoneMessage, RecordedEvent, StateMessage};
use ipc_types::messages::{ReplyReason, SeqGate, SupervisorCommand, SupervisorReply, Telemetry};
use ipc_types::run::RunDescription;
use ipc_types::services;
use serde::Serialize;
use std::collections::{BTreeMap, VecDeque};
use std::process::ExitCode;
use std::time::{Duration, Instant};
use zenoh::query::Query;
use zenoh::Wait;

/// The section as the launcher resolved it, in the run folder.
pub const ZENOH_FILE: &str = "zenoh.toml";
/// What the bridge did, written at its end.
pub const SUMMARY_FILE: &str = "bridge_summary.json";
/// The loop's period.
pub const TICK: Duration = Duration::from_millis(1);
/// Longest wait for the launcher's answer to a command.
pub const COMMAND_TIMEOUT: Duration = Duration::from_secs(5);

/// The metrics of the status's latency windows, as the telemetry names them.
const METRICS: [&str; 5] = ["wake", "compute", "sensor_age", "e2e", "loop"];

fn metric_values(t: &Telemetry) -> [u64; 5] {
    [
        t.wake_latency_ns,
        t.compute_ns,
        t.sensor_age_ns,
        t.e2e_ns,
        t.loop_latency_ns,
    ]
}

/// What goes to the network: a key index ([`Outgoing::EVENTS`] or an axis) and its JSON.
struct Outgoing {
    key: usize,
    payload: Vec<u8>,
}

impl Outgoing {
    const EVENTS: usize = usize::MAX;
    const MOVES: usize = usize::MAX - 1;
}

/// The bridge's view of the run, for the status.
struct View {
    machine: String,
    run_dir: String,
    epoch_ns: u64,
    names: Vec<String>,
    budgets: Vec<(f64, f64)>,
    last: Vec<Option<Telemetry>>,
    windows: [LatencyWindow; 5],
    recent: VecDeque<RecordedEvent>,
    last_moves: Vec<Option<MoveDoneMessage>>,
    counts: BridgeCounts,
    commands_enabled: bool,
    command_endpoints: Vec<String>,
    telemetry_every: u32,
}

impl View {
    fn status(&self) -> Status {
        let axes = self
            .names
            .iter()
            .zip(&self.last)
            .zip(&self.budgets)
            .map(|((name, last), (accfb, industrial))| {
                let mut a = AxisStatus {
                    name: name.clone(),
                    axis_state: "no record yet".into(),
                    budget_accfb_max_us: *accfb,
                    budget_industrial_max_us: *industrial,
                    ..AxisStatus::default()
                };
                if let Some(t) = last {
                    a.axis_state = state_name(t.axis_state).into();
                    a.law = law_name(t.law).into();
                    a.x1 = t.x1;
                    a.x2_ref = t.x2_ref;
                    a.u = t.u;
                    a.seq = t.seq;
                    a.t = t.t_ns.saturating_sub(self.epoch_ns) as f64 * 1e-9;
                }
                a
            })
            .collect();
        Status {
            machine: self.machine.clone(),
            run_dir: self.run_dir.clone(),
            run_epoch_ns: self.epoch_ns,
            now_ns: monotonic_ns(),
            axes,
            latency: METRICS
                .iter()
                .zip(&self.windows)
                .map(|(m, w)| (m.to_string(), w.figures()))
                .collect(),
            recent_events: self.recent.iter().cloned().collect(),
            last_moves: self.last_moves.iter().flatten().cloned().collect(),
            counts: self.counts,
            commands_enabled: self.commands_enabled,
            command_endpoints: self.command_endpoints.clone(),
            telemetry_every: self.telemetry_every,
        }
    }
}

/// A command passed to the launcher, waiting for its answer.
struct Pending {
    request_id: u64,
    query: Query,
    what: String,
    since: Instant,
}

/// The summary file.
#[derive(Serialize)]
struct Summary<'a> {
    machine: &'a str,
    listen: &'a [String],
    connect: &'a [String],
    command_listen: Option<&'a [String]>,
    multicast_scouting: bool,
    gossip: bool,
    telemetry_every: u32,
    queue: usize,
    counts: BridgeCounts,
    telemetry_rejected: u64,
    events_lost_ipc: u64,
    moves_lost_ipc: u64,
}

/// Runs the bridge until the launcher asks it to stop.
pub fn run(args: ProcessArgs) -> ExitCode {
    tracing::info!(pid = std::process::id(), run_dir = %args.run_dir.display(), "started");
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
            "the launcher is gone; shared memory left after clean-up"
        );
    }
    code
}

fn zenoh_err(what: &'static str) -> impl FnOnce(zenoh::Error) -> anyhow::Error {
    move |e| anyhow!("{what}: {e}")
}

fn run_process(args: &ProcessArgs) -> anyhow::Result<()> {
    install_stop_handlers(args.parent_pid);
    let run = RunDescription::load(&args.config).context("loading the run description")?;
    let section_path = args.run_dir.join(ZENOH_FILE);
    let text = std::fs::read_to_string(&section_path)
        .with_context(|| format!("reading {}", section_path.display()))?;
    let section: ZenohSection =
        toml::from_str(&text).with_context(|| format!("parsing {}", section_path.display()))?;
    section.validate()?;
    let names: Vec<String> = run.names().map(String::from).collect();
    let keys = Keys::new(&section.machine);

    let icfg = services::run_config(&args.namespace, &args.root)?;
    let node = services::create_node(&icfg, "bridge")?;
    let telemetry = services::subscriber(&services::telemetry_service(&node)?)?;
    let events = services::subscriber(&services::events_service(&node)?)?;
    let moves = services::subscriber(&services::moves_service(&node)?)?;
    let command_out = services::publisher(&services::bridge_command_service(&node)?)?;
    let replies = services::subscriber(&services::bridge_reply_service(&node)?)?;

    let session = zenoh::open(section.telemetry_session()?)
        .wait()
        .map_err(zenoh_err("opening the telemetry session"))?;
    let status_queries = session
        .declare_queryable(keys.status())
        .wait()
        .map_err(zenoh_err("declaring the status queryable"))?;
    let unauthenticated = session
        .declare_queryable(keys.command())
        .wait()
        .map_err(zenoh_err("declaring the command queryable"))?;
    let command_session = if section.commands {
        let s = zenoh::open(section.command_session()?)
            .wait()
            .map_err(zenoh_err("opening the authenticated command session"))?;
        let q = s
            .declare_queryable(keys.command())
            .wait()
            .map_err(zenoh_err("declaring the authenticated command queryable"))?;
        Some((s, q))
    } else {
        None
    };

    let (tx, rx) = crossbeam::channel::bounded::<Outgoing>(section.queue);
    let publisher = {
        let session = session.clone();
        let state_keys: Vec<String> = names.iter().map(|n| keys.state(n)).collect();
        let others = [
            (Outgoing::EVENTS, keys.events()),
            (Outgoing::MOVES, keys.moves()),
        ];
        std::thread::Builder::new()
            .name("zenoh-publisher".into())
            .spawn(move || publish_loop(&session, &state_keys, &others, &rx))?
    };
    tracing::info!(
        machine = %section.machine,
        listen = ?section.listen,
        connect = ?section.connect,
        commands = section.commands,
        command_listen = ?section.command_listen,
        "bridge on the network"
    );
    announce_ready();

    let mut view = View {
        machine: section.machine.clone(),
        run_dir: args.run_dir.display().to_string(),
        epoch_ns: args.epoch_ns,
        names: names.clone(),
        budgets: run
            .axes
            .iter()
            .map(|a| {
                (
                    a.budget.accfb.max_ns as f64 * 1e-3,
                    a.budget.industrial.max_ns as f64 * 1e-3,
                )
            })
            .collect(),
        last: vec![None; names.len()],
        windows: Default::default(),
        recent: VecDeque::with_capacity(STATUS_EVENTS + 1),
        last_moves: vec![None; names.len()],
        counts: BridgeCounts::default(),
        commands_enabled: section.commands,
        command_endpoints: if section.commands {
            section.command_listen.clone()
        } else {
            Vec::new()
        },
        telemetry_every: section.telemetry_every,
    };
    let mut telemetry_gate = SeqGate::new();
    let mut event_gate = SeqGate::new();
    let mut reply_gate = SeqGate::new();
    let mut move_gate = SeqGate::new();
    let mut since_published = vec![0u32; names.len()];
    let mut pending: Vec<Pending> = Vec::new();
    let mut command_seq = 0u64;
    let limits = run.axes[0].limits;

    while !stop_requested() {
        let enqueue = |view: &mut View, key: usize, payload: Vec<u8>| match tx
            .try_send(Outgoing { key, payload })
        {
            Ok(()) => {}
            Err(_) => view.counts.dropped_queue_full += 1,
        };
        while let Some(s) = telemetry.receive()? {
            let t = *s.payload();
            let axis = t.axis as usize;
            let Some(axis_limits) = run.axes.get(axis).map(|a| a.limits) else {
                continue;
            };
            let gaps_before = telemetry_gate.gaps;
            if telemetry_gate.check(&t, &axis_limits).is_err() {
                continue;
            }
            view.counts.records_read += 1;
            view.counts.records_lost_ipc += telemetry_gate.gaps - gaps_before;
            for (w, v) in view.windows.iter_mut().zip(metric_values(&t)) {
                if v > 0 {
                    w.push(v);
                }
            }
            view.last[axis] = Some(t);
            since_published[axis] += 1;
            if since_published[axis] < section.telemetry_every {
                view.counts.records_decimated += 1;
                continue;
            }
            since_published[axis] = 0;
            // The payload moves to the publisher thread: one allocation per record, off the
            // real-time side.
            if let Ok(payload) =
                serde_json::to_vec(&StateMessage::of(&names[axis], &t, args.epoch_ns))
            {
                enqueue(&mut view, axis, payload);
            }
        }
        while let Some(s) = events.receive()? {
            let e = *s.payload();
            if event_gate.check(&e, &limits).is_err() {
                continue;
            }
            let Some(r) = RecordedEvent::of(&e, args.epoch_ns, &names) else {
                continue;
            };
            view.counts.events_read += 1;
            if let Ok(payload) = serde_json::to_vec(&r) {
                enqueue(&mut view, Outgoing::EVENTS, payload);
            }
            if view.recent.len() == STATUS_EVENTS {
                view.recent.pop_front();
            }
            view.recent.push_back(r);
        }
        while let Some(s) = moves.receive()? {
            let m = *s.payload();
            if move_gate.check(&m, &limits).is_err() || m.axis as usize >= names.len() {
                continue;
            }
            view.counts.moves_read += 1;
            let message = MoveDoneMessage::of(&m, args.epoch_ns, &names);
            if let Ok(payload) = serde_json::to_vec(&message) {
                enqueue(&mut view, Outgoing::MOVES, payload);
            }
            view.last_moves[m.axis as usize] = Some(message);
        }
        while let Ok(Some(q)) = status_queries.try_recv() {
            view.counts.status_queries += 1;
            let payload = serde_json::to_vec(&view.status())?;
            if let Err(e) = q.reply(keys.status(), payload).wait() {
                tracing::warn!("could not answer a status query: {e}");
            }
        }
        while let Ok(Some(q)) = unauthenticated.try_recv() {
            view.counts.commands_refused_unauthenticated += 1;
            let what = q
                .payload()
                .map(|p| String::from_utf8_lossy(&p.to_bytes()).into_owned())
                .unwrap_or_default();
            tracing::warn!(
                command = %what,
                "command refused: it came on the telemetry session, not the authenticated one"
            );
            let reply = CommandReply::refused(
                if section.commands {
                    "not_authenticated"
                } else {
                    "commands_disabled"
                },
                if section.commands {
                    format!(
                        "commands are taken only from authenticated peers on {:?} (Zenoh user/password)",
                        section.command_listen
                    )
                } else {
                    "this machine takes no remote commands ([zenoh] commands = false)".to_string()
                },
            );
            let _ = q.reply(keys.command(), reply.to_json()).wait();
        }
        if let Some((_, authenticated)) = &command_session {
            while let Ok(Some(q)) = authenticated.try_recv() {
                let payload = q
                    .payload()
                    .map(|p| p.to_bytes().into_owned())
                    .unwrap_or_default();
                match CommandRequest::parse(&payload).and_then(|c| c.kind()) {
                    Err(e) => {
                        view.counts.commands_refused_malformed += 1;
                        tracing::warn!(error = %e, "authenticated command refused: malformed");
                        let _ = q
                            .reply(
                                keys.command(),
                                CommandReply::refused("malformed", e.to_string()).to_json(),
                            )
                            .wait();
                    }
                    Ok(kind) => {
                        command_seq += 1;
                        let cmd =
                            SupervisorCommand::new(command_seq, monotonic_ns(), command_seq, kind);
                        let what = format!("{kind:?}");
                        match command_out.send_copy(cmd) {
                            Ok(_) => {
                                tracing::info!(command = %what, id = command_seq, "authenticated command passed to the launcher");
                                pending.push(Pending {
                                    request_id: command_seq,
                                    query: q,
                                    what,
                                    since: Instant::now(),
                                });
                            }
                            Err(e) => {
                                view.counts.commands_refused_by_runtime += 1;
                                let _ = q
                                    .reply(
                                        keys.command(),
                                        CommandReply::refused(
                                            "unreachable",
                                            format!("the launcher did not take it: {e:?}"),
                                        )
                                        .to_json(),
                                    )
                                    .wait();
                            }
                        }
                    }
                }
            }
        }
        while let Some(s) = replies.receive()? {
            let r: SupervisorReply = *s.payload();
            if reply_gate.check(&r, &limits).is_err() {
                continue;
            }
            if let Some(i) = pending.iter().position(|p| p.request_id == r.request_id) {
                let p = pending.swap_remove(i);
                let reason = r.reason().unwrap_or(ReplyReason::BadRequest);
                let reply = CommandReply {
                    accepted: r.accepted == 1,
                    reason: format!("{reason:?}").to_lowercase(),
                    detail: format!("{} answered by the runtime", p.what),
                };
                if reply.accepted {
                    view.counts.commands_accepted += 1;
                } else {
                    view.counts.commands_refused_by_runtime += 1;
                }
                tracing::info!(command = %p.what, accepted = reply.accepted, reason = %reply.reason, "command answered");
                let _ = p.query.reply(keys.command(), reply.to_json()).wait();
            }
        }
        let (late, waiting): (Vec<_>, Vec<_>) = pending
            .drain(..)
            .partition(|p| p.since.elapsed() >= COMMAND_TIMEOUT);
        pending = waiting;
        for p in late {
            view.counts.commands_refused_by_runtime += 1;
            tracing::warn!(command = %p.what, "command not answered in time");
            let _ = p
                .query
                .reply(
                    keys.command(),
                    CommandReply::refused(
                        "timeout",
                        format!("no answer within {COMMAND_TIMEOUT:?}"),
                    )
                    .to_json(),
                )
                .wait();
        }
        std::thread::sleep(TICK);
    }

    drop(tx);
    let publish = publisher.join().unwrap_or_default();
    view.counts.published = publish.published;
    view.counts.put_errors = publish.errors;
    let summary = Summary {
        machine: &section.machine,
        listen: &section.listen,
        connect: &section.connect,
        command_listen: section
            .commands
            .then_some(section.command_listen.as_slice()),
        multicast_scouting: section.multicast_scouting,
        gossip: section.gossip,
        telemetry_every: section.telemetry_every,
        queue: section.queue,
        counts: view.counts,
        telemetry_rejected: telemetry_gate.rejects.total(),
        events_lost_ipc: event_gate.gaps,
        moves_lost_ipc: move_gate.gaps,
    };
    std::fs::write(
        args.run_dir.join(SUMMARY_FILE),
        serde_json::to_string_pretty(&summary)? + "\n",
    )?;
    tracing::info!(
        published = view.counts.published,
        dropped = view.counts.dropped_queue_full,
        lost_ipc = view.counts.records_lost_ipc,
        "bridge stopped"
    );
    drop(command_session);
    session
        .close()
        .wait()
        .map_err(zenoh_err("closing the session"))?;
    Ok(())
}

#[derive(Default)]
struct PublishCounts {
    published: u64,
    errors: u64,
}

/// The publisher thread. Zenoh's congestion control is `Drop`: a put never waits for a slow or
/// departing peer (with `Block`, a peer that went away held the next peer's handshake for
/// seconds); what Zenoh's own queue drops a subscriber sees as sequence gaps, and what this
/// thread cannot keep up with is dropped and counted in front of it.
fn publish_loop(
    session: &zenoh::Session,
    state_keys: &[String],
    others: &[(usize, String)],
    rx: &crossbeam::channel::Receiver<Outgoing>,
) -> PublishCounts {
    let mut counts = PublishCounts::default();
    let declare = |k: &str| {
        session
            .declare_publisher(k.to_string())
            .congestion_control(zenoh::qos::CongestionControl::Drop)
            .wait()
    };
    let by_key: BTreeMap<usize, zenoh::Result<zenoh::pubsub::Publisher<'static>>> = state_keys
        .iter()
        .enumerate()
        .map(|(i, k)| (i, declare(k)))
        .chain(others.iter().map(|(i, k)| (*i, declare(k))))
        .collect();
    while let Ok(m) = rx.recv() {
        match by_key.get(&m.key) {
            Some(Ok(p)) => match p.put(m.payload).wait() {
                Ok(()) => counts.published += 1,
                Err(_) => counts.errors += 1,
            },
            _ => counts.errors += 1,
        }
    }
    counts
}
