//! `flexaxis monitor`: a run seen from any computer through its Zenoh bridge.
//!
//! It connects to the endpoint given (nothing discovered: no scouting), finds the machine (the
//! one answering `flexaxis/*/status`, or `--machine`), then either sends one command
//! (`--stop`, `--start-cycles N`, `--hold`, `--set-law`) and exits with its answer, or shows the
//! run live: each axis's state, law, position and force, the controller's latency percentiles
//! against the budget, the newest events, and what the monitor itself measures of the
//! telemetry's delivery (records received, lost as sequence gaps, and, on the controller's own
//! host only, the delay from the record's instant to its arrival). `--record FILE.mcap` writes
//! what arrives as `run.mcap`'s channels (`/axis/<name>/state`, `/events`); `--json FILE` the
//! measured figures at the end.
//!
//! Commands go with `--user` (password from `--password-file` or `FLEXAXIS_ZENOH_PASSWORD`) to
//! the bridge's authenticated endpoint, which the status names; without a user they go on the
//! telemetry session, where the bridge refuses them (and logs and counts the refusal).

use anyhow::{anyhow, bail, Context as _};
use flexaxis_bridge::config::{check_endpoint, session_config, Auth, SessionSpec};
use flexaxis_bridge::keys::Keys;
use flexaxis_bridge::wire::{CommandReply, CommandRequest, Status};
use hdrhistogram::Histogram;
use ipc_types::json_forms::{
    object_schema, MoveDoneMessage, EVENT_FIELDS, MOVE_DONE_FIELDS, STATE_FIELDS,
};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, VecDeque};
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};
use zenoh::Wait;

/// Longest wait for a first connection, and for the status's answer.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(5);
/// Longest wait for a command's answer (the bridge waits up to its own 5 s for the launcher).
const COMMAND_ANSWER_TIMEOUT: Duration = Duration::from_secs(8);

/// `flexaxis monitor`.
#[derive(clap::Args, Debug, Clone)]
pub struct MonitorArgs {
    /// The bridge's endpoint, e.g. tcp/127.0.0.1:7447.
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: String,
    /// The machine's name (default: the one machine answering there).
    #[arg(long, value_name = "NAME")]
    pub machine: Option<String>,
    /// Record what arrives to this MCAP file.
    #[arg(long, value_name = "FILE.mcap")]
    pub record: Option<PathBuf>,
    /// Send a stop (the runtime ends its cycles with a controlled stop) and exit.
    #[arg(long, conflicts_with_all = ["start_cycles", "hold", "set_law"])]
    pub stop: bool,
    /// Ask for N work cycles and exit.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..),
          conflicts_with_all = ["hold", "set_law"])]
    pub start_cycles: Option<u32>,
    /// Ask to finish the current move, then hold, and exit.
    #[arg(long, conflicts_with = "set_law")]
    pub hold: bool,
    /// Ask for the law of the next move (accfb or industrial) and exit.
    #[arg(long, value_name = "LAW")]
    pub set_law: Option<String>,
    /// Zenoh user for commands (the bridge's users file has it).
    #[arg(long, value_name = "USER")]
    pub user: Option<String>,
    /// File holding the user's password (else FLEXAXIS_ZENOH_PASSWORD).
    #[arg(long, value_name = "FILE")]
    pub password_file: Option<PathBuf>,
    /// The authenticated command endpoint (default: the one the status names).
    #[arg(long, value_name = "ENDPOINT")]
    pub command_connect: Option<String>,
    /// Watch for this long, then exit (e.g. 10, 10s, 5m; default: until Ctrl-C).
    #[arg(long, value_name = "S", value_parser = crate::cli::parse_duration)]
    pub duration: Option<Duration>,
    /// Write the measured figures here at the end (JSON).
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// No live view (with --json or --record).
    #[arg(long)]
    pub quiet: bool,
}

fn zenoh_err(what: &'static str) -> impl FnOnce(zenoh::Error) -> anyhow::Error {
    move |e| anyhow!("{what}: {e}")
}

/// A session that only connects to `endpoints` (no listener, no scouting).
fn open_session(endpoints: &[String], auth: Auth) -> anyhow::Result<zenoh::Session> {
    for e in endpoints {
        check_endpoint("--connect", e, false)?;
    }
    let cfg = session_config(&SessionSpec {
        mode: "peer",
        listen: &[],
        connect: endpoints,
        multicast: false,
        gossip: false,
        auth,
    })?;
    zenoh::open(cfg)
        .wait()
        .map_err(zenoh_err("opening the Zenoh session"))
}

/// Waits until the session has a peer or router (a refused handshake never gets one).
fn wait_connected(session: &zenoh::Session, within: Duration) -> bool {
    let until = Instant::now() + within;
    while Instant::now() < until {
        let info = session.info();
        if info.peers_zid().wait().next().is_some() || info.routers_zid().wait().next().is_some() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    false
}

/// The status of `machine` (or of the one machine answering).
fn query_status(session: &zenoh::Session, machine: Option<&str>) -> anyhow::Result<Status> {
    let key = match machine {
        Some(m) => Keys::new(m).status(),
        None => Keys::any_status(),
    };
    let replies = session
        .get(key.clone())
        .timeout(CONNECT_TIMEOUT)
        .wait()
        .map_err(zenoh_err("asking for the status"))?;
    let mut found: Vec<Status> = Vec::new();
    while let Ok(reply) = replies.recv() {
        if let Ok(sample) = reply.result() {
            let bytes = sample.payload().to_bytes();
            match serde_json::from_slice::<Status>(&bytes) {
                Ok(s) => found.push(s),
                Err(e) => tracing::warn!("an unreadable status on {}: {e}", sample.key_expr()),
            }
        }
    }
    match found.len() {
        0 => bail!("no status answered {key} within {CONNECT_TIMEOUT:?}"),
        1 => Ok(found.remove(0)),
        _ => bail!(
            "several machines answer there ({}): choose one with --machine",
            found
                .iter()
                .map(|s| s.machine.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

fn requested_command(args: &MonitorArgs) -> Option<CommandRequest> {
    if args.stop {
        Some(CommandRequest::Stop)
    } else if let Some(cycles) = args.start_cycles {
        Some(CommandRequest::StartCycles { cycles })
    } else if args.hold {
        Some(CommandRequest::Hold)
    } else {
        args.set_law
            .as_ref()
            .map(|law| CommandRequest::SetLaw { law: law.clone() })
    }
}

fn password(args: &MonitorArgs) -> anyhow::Result<String> {
    let p = match &args.password_file {
        Some(f) => std::fs::read_to_string(f)
            .with_context(|| format!("reading --password-file {}", f.display()))?,
        None => std::env::var("FLEXAXIS_ZENOH_PASSWORD").map_err(|_| {
            anyhow!("--user needs a password: --password-file FILE or FLEXAXIS_ZENOH_PASSWORD")
        })?,
    };
    let p = p.trim_end_matches(['\n', '\r']).to_string();
    if p.is_empty() {
        bail!("the password is empty");
    }
    Ok(p)
}

/// Sends `request` and prints the answer; exit 0 when accepted, 1 when refused or unanswered.
fn send_command(
    args: &MonitorArgs,
    telemetry: &zenoh::Session,
    status: &Status,
    request: &CommandRequest,
) -> anyhow::Result<ExitCode> {
    let keys = Keys::new(&status.machine);
    let payload = serde_json::to_vec(request)?;
    let authenticated;
    let session = match &args.user {
        None => telemetry,
        Some(user) => {
            let endpoints = match &args.command_connect {
                Some(e) => vec![e.clone()],
                None if status.command_endpoints.is_empty() => bail!(
                    "machine {} takes no remote commands ([zenoh] commands = false)",
                    status.machine
                ),
                None => status.command_endpoints.clone(),
            };
            let password = password(args)?;
            authenticated = open_session(
                &endpoints,
                Auth::User {
                    user,
                    password: &password,
                },
            )?;
            if !wait_connected(&authenticated, CONNECT_TIMEOUT) {
                eprintln!(
                    "refused: no connection to the command endpoint {endpoints:?} within {CONNECT_TIMEOUT:?} (user/password not accepted, or unreachable)"
                );
                return Ok(ExitCode::from(1));
            }
            &authenticated
        }
    };
    let replies = session
        .get(keys.command())
        .payload(payload)
        .timeout(COMMAND_ANSWER_TIMEOUT)
        .wait()
        .map_err(zenoh_err("sending the command"))?;
    let answer = match replies.recv() {
        Ok(reply) => match reply.result() {
            Ok(sample) => serde_json::from_slice::<CommandReply>(&sample.payload().to_bytes())
                .context("an unreadable answer")?,
            Err(e) => CommandReply::refused(
                "error",
                String::from_utf8_lossy(&e.payload().to_bytes()).into_owned(),
            ),
        },
        Err(_) => CommandReply::refused("no_answer", "no answer to the command"),
    };
    let what = serde_json::to_string(request)?;
    if answer.accepted {
        println!("accepted: {what} ({}: {})", answer.reason, answer.detail);
        Ok(ExitCode::SUCCESS)
    } else {
        eprintln!("refused: {what}: {} ({})", answer.reason, answer.detail);
        Ok(ExitCode::from(1))
    }
}

/// The fields of a state message the view uses.
#[derive(Debug, Clone, Deserialize)]
struct StateView {
    axis: String,
    seq: u64,
    t: f64,
    x1: Option<f64>,
    x2_ref: Option<f64>,
    u: Option<f64>,
    law: String,
    axis_state: String,
}

/// What the monitor measured of one axis's telemetry.
#[derive(Debug, Clone, Default, Serialize)]
pub struct AxisDelivery {
    pub received: u64,
    pub first_seq: u64,
    pub last_seq: u64,
    /// Sequence numbers never received between the first and the last.
    pub lost: u64,
    /// Arrived after a later one (counted apart, not as lost).
    pub out_of_order: u64,
}

/// `--json`: what the monitor measured.
#[derive(Debug, Clone, Default, Serialize)]
pub struct MonitorSummary {
    pub machine: String,
    /// The run's t = 0 (CLOCK_MONOTONIC ns of the controller's host), from its status.
    pub run_epoch_ns: u64,
    pub endpoint: String,
    pub seconds: f64,
    pub telemetry_every: u32,
    pub axes: BTreeMap<String, AxisDelivery>,
    pub events_received: u64,
    pub moves_received: u64,
    /// From the record's instant (the controller's CLOCK_MONOTONIC) to its arrival here, us:
    /// only meaningful on the controller's own host (`same_host`).
    pub same_host: bool,
    pub delay_samples: u64,
    pub delay_p50_us: Option<f64>,
    pub delay_p99_us: Option<f64>,
    pub delay_max_us: Option<f64>,
    pub recorded: Option<String>,
    pub recorded_messages: u64,
}

/// Which channel a message goes to.
#[derive(Debug, Clone, Copy)]
enum Recorded<'a> {
    State(&'a str),
    Event,
    Move,
}

/// A remote recording: `run.mcap`'s state and event channels as they arrive, and `/moves` with
/// the bridge's finished-move messages.
struct RemoteRecording {
    writer: mcap::Writer<std::io::BufWriter<std::fs::File>>,
    state_schema: u16,
    channels: BTreeMap<String, (u16, u32)>,
    events: (u16, u32),
    moves: (u16, u32),
    messages: u64,
}

impl RemoteRecording {
    fn create(path: &Path, status: &Status) -> anyhow::Result<Self> {
        let file =
            std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
        let mut writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .profile("")
            .library(concat!("flexaxis monitor ", env!("CARGO_PKG_VERSION")))
            .create(std::io::BufWriter::new(file))?;
        let state_schema = writer.add_schema(
            "AxisState",
            "jsonschema",
            &object_schema("AxisState", STATE_FIELDS),
        )?;
        let event_schema =
            writer.add_schema("Event", "jsonschema", &object_schema("Event", EVENT_FIELDS))?;
        let events = writer.add_channel(event_schema, "/events", "json", &BTreeMap::new())?;
        let move_schema = writer.add_schema(
            "MoveDone",
            "jsonschema",
            &object_schema("MoveDone", MOVE_DONE_FIELDS),
        )?;
        let moves = writer.add_channel(move_schema, "/moves", "json", &BTreeMap::new())?;
        writer.write_metadata(&mcap::records::Metadata {
            name: "remote".into(),
            metadata: BTreeMap::from([
                ("machine".to_string(), status.machine.clone()),
                ("run_dir".to_string(), status.run_dir.clone()),
                (
                    "time".to_string(),
                    "log and publish time: this computer's wall clock at arrival, ns".to_string(),
                ),
            ]),
        })?;
        Ok(Self {
            writer,
            state_schema,
            channels: BTreeMap::new(),
            events: (events, 1),
            moves: (moves, 1),
            messages: 0,
        })
    }

    fn write(&mut self, channel: Recorded, payload: &[u8]) -> anyhow::Result<()> {
        let (id, seq) = match channel {
            Recorded::Event => &mut self.events,
            Recorded::Move => &mut self.moves,
            Recorded::State(a) => {
                if !self.channels.contains_key(a) {
                    let id = self.writer.add_channel(
                        self.state_schema,
                        &format!("/axis/{a}/state"),
                        "json",
                        &BTreeMap::new(),
                    )?;
                    self.channels.insert(a.to_string(), (id, 1));
                }
                self.channels.get_mut(a).expect("just added")
            }
        };
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        self.writer.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: *id,
                sequence: *seq,
                log_time: now,
                publish_time: now,
            },
            payload,
        )?;
        *seq += 1;
        self.messages += 1;
        Ok(())
    }

    fn finish(mut self) -> anyhow::Result<u64> {
        self.writer.finish()?;
        Ok(self.messages)
    }
}

/// Whether this host is the controller's: its CLOCK_MONOTONIC is the one the records carry
/// (the status's `now_ns` within a second of our clock around the query; another host's
/// CLOCK_MONOTONIC counts from its own boot and is almost never that close).
fn same_host(status: &Status, asked_at_ns: u64, answered_at_ns: u64) -> bool {
    status.now_ns >= asked_at_ns.saturating_sub(1_000_000_000)
        && status.now_ns <= answered_at_ns + 1_000_000_000
}

/// Runs `flexaxis monitor`.
pub fn command(args: MonitorArgs) -> anyhow::Result<ExitCode> {
    if let Some(m) = &args.machine {
        if !flexaxis_bridge::keys::valid_chunk(m) {
            bail!("--machine {m:?}: 1 to 64 of A-Z a-z 0-9 - _ . (one chunk of a key)");
        }
    }
    let session = open_session(std::slice::from_ref(&args.connect), Auth::None)?;
    if !wait_connected(&session, CONNECT_TIMEOUT) {
        bail!(
            "no connection to {} within {CONNECT_TIMEOUT:?} (is `flexaxis run --zenoh` running there?)",
            args.connect
        );
    }
    let asked = flexaxis_rt::monotonic_ns();
    let status = query_status(&session, args.machine.as_deref())?;
    let answered = flexaxis_rt::monotonic_ns();
    if let Some(request) = requested_command(&args) {
        return send_command(&args, &session, &status, &request);
    }
    let local = same_host(&status, asked, answered);
    crate::interrupt::install();
    let keys = Keys::new(&status.machine);
    let states = session
        .declare_subscriber(keys.all_states())
        .with(zenoh::handlers::FifoChannel::new(16384))
        .wait()
        .map_err(zenoh_err("subscribing to the telemetry"))?;
    let events = session
        .declare_subscriber(keys.events())
        .with(zenoh::handlers::FifoChannel::new(1024))
        .wait()
        .map_err(zenoh_err("subscribing to the events"))?;
    let moves = session
        .declare_subscriber(keys.moves())
        .with(zenoh::handlers::FifoChannel::new(256))
        .wait()
        .map_err(zenoh_err("subscribing to the moves"))?;
    let mut last_moves: BTreeMap<String, MoveDoneMessage> = BTreeMap::new();
    let mut recording = match &args.record {
        Some(p) => Some(RemoteRecording::create(p, &status)?),
        None => None,
    };
    let mut summary = MonitorSummary {
        machine: status.machine.clone(),
        run_epoch_ns: status.run_epoch_ns,
        endpoint: args.connect.clone(),
        telemetry_every: status.telemetry_every,
        same_host: local,
        ..MonitorSummary::default()
    };
    let mut delay = Histogram::<u64>::new_with_max(60_000_000_000, 3).expect("valid bounds");
    let mut latest: BTreeMap<String, StateView> = BTreeMap::new();
    let mut recent: VecDeque<String> = VecDeque::new();
    let mut status = status;
    let started = Instant::now();
    let mut last_draw = Instant::now() - Duration::from_secs(1);
    let mut last_status = Instant::now();
    let tty = unsafe { libc::isatty(1) } == 1;
    loop {
        if crate::interrupt::requested() || args.duration.is_some_and(|d| started.elapsed() >= d) {
            break;
        }
        let mut idle = true;
        while let Ok(Some(sample)) = states.try_recv() {
            idle = false;
            let now = flexaxis_rt::monotonic_ns();
            let bytes = sample.payload().to_bytes();
            let Ok(s) = serde_json::from_slice::<StateView>(&bytes) else {
                continue;
            };
            let d = summary.axes.entry(s.axis.clone()).or_default();
            if d.received == 0 {
                d.first_seq = s.seq;
                d.last_seq = s.seq;
            } else if s.seq > d.last_seq {
                let step = status.telemetry_every.max(1) as u64;
                d.lost += (s.seq - d.last_seq).saturating_sub(step) / step;
                d.last_seq = s.seq;
            } else {
                d.out_of_order += 1;
            }
            d.received += 1;
            if local {
                let at = status.run_epoch_ns + (s.t * 1e9) as u64;
                let _ = delay.record(now.saturating_sub(at));
            }
            if let Some(r) = recording.as_mut() {
                r.write(Recorded::State(&s.axis), &bytes)?;
            }
            latest.insert(s.axis.clone(), s);
        }
        while let Ok(Some(sample)) = events.try_recv() {
            idle = false;
            let bytes = sample.payload().to_bytes();
            summary.events_received += 1;
            if let Ok(e) = serde_json::from_slice::<ipc_types::json_forms::RecordedEvent>(&bytes) {
                if recent.len() == 8 {
                    recent.pop_front();
                }
                recent.push_back(format!(
                    "{:>9.3} s  {:<3} {:<24} value {} limit {}",
                    e.t_s,
                    e.axis,
                    e.kind.name(),
                    e.value,
                    e.limit
                ));
            }
            if let Some(r) = recording.as_mut() {
                r.write(Recorded::Event, &bytes)?;
            }
        }
        while let Ok(Some(sample)) = moves.try_recv() {
            idle = false;
            let bytes = sample.payload().to_bytes();
            summary.moves_received += 1;
            if let Ok(m) = serde_json::from_slice::<MoveDoneMessage>(&bytes) {
                last_moves.insert(m.axis.clone(), m);
            }
            if let Some(r) = recording.as_mut() {
                r.write(Recorded::Move, &bytes)?;
            }
        }
        if last_status.elapsed() >= Duration::from_secs(1) {
            last_status = Instant::now();
            if let Ok(s) = query_status(&session, Some(&status.machine)) {
                status = s;
            }
        }
        if !args.quiet && last_draw.elapsed() >= Duration::from_millis(500) {
            last_draw = Instant::now();
            draw(
                tty,
                &View {
                    status: &status,
                    latest: &latest,
                    last_moves: &last_moves,
                    recent: &recent,
                    summary: &summary,
                    delay: &delay,
                },
            );
        }
        if idle {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    summary.seconds = started.elapsed().as_secs_f64();
    if !delay.is_empty() {
        summary.delay_samples = delay.len();
        summary.delay_p50_us = Some(delay.value_at_quantile(0.5) as f64 * 1e-3);
        summary.delay_p99_us = Some(delay.value_at_quantile(0.99) as f64 * 1e-3);
        summary.delay_max_us = Some(delay.max() as f64 * 1e-3);
    }
    if let Some(r) = recording.take() {
        summary.recorded_messages = r.finish()?;
        summary.recorded = args.record.as_ref().map(|p| p.display().to_string());
    }
    if let Some(p) = &args.json {
        std::fs::write(p, serde_json::to_string_pretty(&summary)? + "\n")
            .with_context(|| format!("writing {}", p.display()))?;
    }
    let received: u64 = summary.axes.values().map(|a| a.received).sum();
    let lost: u64 = summary.axes.values().map(|a| a.lost).sum();
    eprintln!(
        "monitor: {received} records and {} events from {} in {:.1} s, {lost} lost{}",
        summary.events_received,
        summary.machine,
        summary.seconds,
        match (summary.delay_p50_us, summary.delay_p99_us) {
            (Some(a), Some(b)) => format!(", delivery delay p50 {a:.0} us, p99 {b:.0} us"),
            _ => String::new(),
        }
    );
    Ok(ExitCode::SUCCESS)
}

/// What the live view shows.
struct View<'a> {
    status: &'a Status,
    latest: &'a BTreeMap<String, StateView>,
    last_moves: &'a BTreeMap<String, MoveDoneMessage>,
    recent: &'a VecDeque<String>,
    summary: &'a MonitorSummary,
    delay: &'a Histogram<u64>,
}

fn draw(tty: bool, v: &View) {
    let View {
        status,
        latest,
        last_moves,
        recent,
        summary,
        delay,
    } = *v;
    let mut out = String::new();
    if tty {
        out.push_str("\x1b[2J\x1b[H");
    }
    out.push_str(&format!(
        "flexaxis monitor: machine {} ({}), run {}\n",
        status.machine, summary.endpoint, status.run_dir
    ));
    for a in &status.axes {
        let live = latest.get(&a.name);
        let num = |v: Option<f64>, scale: f64| {
            v.map_or("-".to_string(), |v| format!("{:>9.2}", v * scale))
        };
        out.push_str(&format!(
            "  axis {:<3} {:<12} law {:<10} t {:>8.2} s  x1 {} mm  x2_ref {} mm  u {} N  budget max accfb {:.0} us / industrial {:.0} us\n",
            a.name,
            live.map_or(a.axis_state.as_str(), |s| s.axis_state.as_str()),
            live.map_or(a.law.as_str(), |s| s.law.as_str()),
            live.map_or(a.t, |s| s.t),
            num(live.and_then(|s| s.x1), 1e3),
            num(live.and_then(|s| s.x2_ref), 1e3),
            num(live.and_then(|s| s.u), 1.0),
            a.budget_accfb_max_us,
            a.budget_industrial_max_us
        ));
    }
    out.push_str("  controller latency (newest 1000 records): ");
    for (m, f) in &status.latency {
        out.push_str(&format!(
            "{m} p50 {:.0} p99 {:.0} max {:.0} us; ",
            f.p50_us, f.p99_us, f.max_us
        ));
    }
    out.push('\n');
    let received: u64 = summary.axes.values().map(|a| a.received).sum();
    let lost: u64 = summary.axes.values().map(|a| a.lost).sum();
    out.push_str(&format!(
        "  here: {received} records, {lost} lost, {} events{}; bridge: {} published, {} dropped (queue full), {} lost in shared memory, {} commands refused\n",
        summary.events_received,
        if delay.is_empty() {
            String::new()
        } else {
            format!(
                ", delivery delay p50 {:.0} us p99 {:.0} us",
                delay.value_at_quantile(0.5) as f64 * 1e-3,
                delay.value_at_quantile(0.99) as f64 * 1e-3
            )
        },
        status.counts.published,
        status.counts.dropped_queue_full,
        status.counts.records_lost_ipc,
        status.counts.commands_refused_unauthenticated
            + status.counts.commands_refused_malformed
            + status.counts.commands_refused_by_runtime
    ));
    for m in last_moves.values() {
        let mm =
            |x: Option<f64>, k: f64| x.map_or("never".to_string(), |x| format!("{:.3}", x * k));
        out.push_str(&format!(
            "  last move {:<3} #{} {} {:.3} -> {:.3} m: load settled (0.5 mm) {} s, motor (0.2 mm) {} s, residual {} mm, u_max {} N\n",
            m.axis, m.index, m.direction, m.start, m.target,
            mm(m.l_settle_0_5_s, 1.0), mm(m.m_settle_0_2_s, 1.0), mm(m.res_amp_m, 1e3), mm(m.u_max_n, 1.0)
        ));
    }
    out.push_str("  events:\n");
    for e in recent {
        out.push_str(&format!("    {e}\n"));
    }
    let mut stdout = std::io::stdout().lock();
    let _ = stdout.write_all(out.as_bytes());
    let _ = stdout.flush();
}
