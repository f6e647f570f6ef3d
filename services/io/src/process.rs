//! The I/O process `flexaxis-io`: the shell around [`crate::io_loop::IoLoop`]. It loads the
//! run description the launcher wrote (`--config RUN_DIR/run.toml`,
//! [`ipc_types::run::RunDescription`]: every axis of the run with its limits) and builds the
//! loop of every axis from it ([`IoLoop::for_machine`]), opens the iceoryx2 ports (the
//! [`CommandSource`] and [`FrameSink`] of the loop: one [`MachineCommand`] and one
//! [`MachineFrame`] per cycle for all axes), starts the latency recorder and the event logger,
//! applies the RT set-up and writes `io_preflight.json`, then sleeps on the runtime's clock
//! from one sub-tick of the grid to the next and hands each wake-up to [`IoLoop::sub_tick`].
//! On SIGTERM/SIGINT (or the parent's death) it lets every drive's own quick stop bring its
//! axis to rest and writes `io_summary.json`.
//!
//! It must not contain the loop's logic (the drive-cycle grid, the gap, sampling, counters:
//! [`crate::io_loop`]), nor physics or drive logic of its own.

use crate::ethercat::EthercatBackend;
use crate::faults::IoFaults;
use crate::hardware::Hardware;
use crate::io_loop::{
    simulated_machine_backend, CommandSource, FrameSink, IoEvent, IoEventKind, IoLoop, PortError,
    Tick, Timing, LATENCY_METRICS,
};
use anyhow::Context;
use flexaxis_rt::process::{
    announce_ready, install_stop_handlers, stop_requested, LatencyRecorder, ProcessArgs,
};
use flexaxis_rt::{monotonic_ns, EventQueue, Periodic, RtSetup};
use ipc_types::messages::{MachineCommand, MachineFrame, RejectKind};
use ipc_types::run::RunDescription;
use ipc_types::services::{self, Pub, Sub};
use std::path::Path;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

impl CommandSource for Sub<MachineCommand> {
    #[inline]
    fn next_command(&mut self) -> Result<Option<MachineCommand>, PortError> {
        match self.receive() {
            Ok(Some(sample)) => Ok(Some(*sample)),
            Ok(None) => Ok(None),
            Err(_) => Err(PortError),
        }
    }
}

impl FrameSink for Pub<MachineFrame> {
    #[inline]
    fn publish(&mut self, frame: &MachineFrame) -> Result<(), PortError> {
        let sample = self.loan_uninit().map_err(|_| PortError)?;
        sample
            .write_payload(*frame)
            .send()
            .map(|_| ())
            .map_err(|_| PortError)
    }
}

/// The non-RT thread that turns [`IoEvent`]s into log events (drive transitions one
/// by one, the frequent kinds (rejects, ignored commands, misses) as counts per interval) and
/// the drives' transitions into typed records naming their axis, one JSON object a line, in
/// `RUN_DIR/`[`IO_EVENTS_FILE`] (flushed every interval), which tools read instead of the log.
struct EventLogger {
    done: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl EventLogger {
    const INTERVAL: Duration = Duration::from_millis(100);

    fn start(
        queue: Arc<EventQueue<IoEvent>>,
        epoch_ns: u64,
        axis_names: Vec<String>,
        run_dir: &Path,
    ) -> std::io::Result<Self> {
        let done = Arc::new(AtomicBool::new(false));
        let d = done.clone();
        let mut file =
            std::io::BufWriter::new(std::fs::File::create(run_dir.join(IO_EVENTS_FILE))?);
        let thread = std::thread::Builder::new()
            .name("io-events".into())
            .spawn(move || loop {
                let finishing = d.load(Ordering::SeqCst);
                log_events(&queue, epoch_ns, &axis_names, &mut file);
                let _ = std::io::Write::flush(&mut file);
                if finishing {
                    break;
                }
                std::thread::sleep(Self::INTERVAL);
            })?;
        Ok(Self {
            done,
            thread: Some(thread),
        })
    }

    fn finish(mut self) {
        self.done.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

pub use crate::records::IO_EVENTS_FILE;

fn log_events(
    queue: &EventQueue<IoEvent>,
    epoch_ns: u64,
    axis_names: &[String],
    file: &mut impl std::io::Write,
) {
    let mut rejected = [0u64; RejectKind::COUNT];
    let (mut ignored, mut missed, mut publish, mut receive, mut stale, mut late) =
        (0u64, 0u64, 0u64, 0u64, 0u64, 0u64);
    queue.drain(|e| match e.kind {
        IoEventKind::Drive(tr) => {
            let t_s = e.t_ns.saturating_sub(epoch_ns) as f64 * 1e-9;
            let axis = e
                .axis
                .and_then(|i| axis_names.get(i))
                .map_or("?", String::as_str);
            tracing::info!(t_s, axis, transition = tr.name(), "drive transition");
            let record = crate::records::DriveTransitionRecord::new(t_s, axis, tr.name(), e.value);
            if let Ok(line) = serde_json::to_string(&record) {
                let _ = writeln!(file, "{line}");
            }
        }
        IoEventKind::CommandRejected(k) => rejected[k as usize] += 1,
        IoEventKind::CommandIgnored => ignored += 1,
        IoEventKind::SubTicksMissed => missed += e.value,
        IoEventKind::PublishFailed => publish += 1,
        IoEventKind::ReceiveFailed => receive += 1,
        IoEventKind::StaleSample => stale += 1,
        IoEventKind::LateSample => late += 1,
        IoEventKind::CommandStreamRestarted => tracing::warn!(
            t_s = e.t_ns.saturating_sub(epoch_ns) as f64 * 1e-9,
            seq = e.value,
            "a new command stream starts (the old one was silent for a watchdog time)"
        ),
    });
    for k in RejectKind::ALL {
        if rejected[k as usize] > 0 {
            tracing::warn!(
                count = rejected[k as usize],
                reason = k.name(),
                "commands rejected"
            );
        }
    }
    for (n, what) in [
        (ignored, "commands ignored by the latched or stopping drive"),
        (missed, "sub-ticks missed"),
        (publish, "frames not published"),
        (receive, "command receive failures"),
        (
            stale,
            "sample instants without fresh hardware inputs (no frame)",
        ),
    ] {
        if n > 0 {
            tracing::warn!(count = n, "{what}");
        }
    }
    let dropped = queue.take_dropped();
    if dropped > 0 {
        tracing::warn!(count = dropped, "events dropped (queue full)");
    }
}

/// Longest quick stop the process waits for on its way out, ns (2 m/s at 4 m/s^2 is 0.5 s).
const SHUTDOWN_STOP_NS: u64 = 3_000_000_000;

/// Runs the I/O process until SIGTERM/SIGINT (or the parent's death): exit 0 after writing
/// `io_preflight.json`, `io_latency.json`, `io_*.hlog` and `io_summary.json` in the run
/// folder; exit 1 with a message on a setup error. Makes no assumption about argv[0].
pub fn run(args: ProcessArgs) -> ExitCode {
    tracing::info!(
        pid = std::process::id(),
        namespace = %args.namespace,
        run_dir = %args.run_dir.display(),
        "started"
    );
    install_stop_handlers(args.parent_pid);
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
    // The run as the launcher resolved it (every axis's machine, limits and budget).
    let run = RunDescription::load(&args.config).context("loading the run description")?;
    let names: Vec<String> = run.names().map(str::to_string).collect();
    let limits = run.limits();
    services::create_private_dir(&args.run_dir)?;
    let timing = Timing::for_machine(&run.machine, &run.runtime, args.epoch_ns);

    // Ports first, on this thread (the loop's): they are not Send.
    let ipc = services::run_config(&args.namespace, &args.root)?;
    let node = services::create_node(&ipc, "io")?;
    let sensor_service = services::sensor_service(&node)?;
    let command_service = services::drive_command_service(&node)?;
    let mut frames = services::publisher(&sensor_service)?;
    let mut commands = services::subscriber(&command_service)?;

    // Helper threads before the RT setup, so they inherit neither the pinning nor SCHED_FIFO.
    let recorder = LatencyRecorder::start("io", LATENCY_METRICS, &args.run_dir)
        .context("starting the latency recorder")?;
    let events = Arc::new(EventQueue::new(4096));
    // Fault injection: only a scenario given on the command line (by `flexaxis run --faults`).
    let faults = if let Some(faults_path) = &args.faults {
        let scenario = ipc_types::faults::Scenario::load(faults_path)?;
        let clock = ipc_types::faults::StartClock::watch(&args.run_dir)?;
        tracing::warn!(
            faults = scenario.faults.len(),
            scenario = %faults_path.display(),
            "FAULT INJECTION"
        );
        IoFaults::new(&scenario, clock, run.seed(), &names)
            .with_context(|| format!("fault scenario {}", faults_path.display()))?
    } else {
        IoFaults::none()
    };
    let logger = EventLogger::start(events.clone(), args.epoch_ns, names.clone(), &args.run_dir)
        .context("starting the event logger")?;

    let io_section = run.runtime.io;
    let priority = io_section.priority;
    let rt = RtSetup {
        cpu: io_section.cpu,
        fifo_priority: (priority > 0).then_some(priority),
        lock_memory: true,
        dma_latency: true,
        prefault_stack_bytes: 256 * 1024,
    }
    .apply();
    // A normal-priority thread's timed sleeps are slackened by 50 us by default (SCHED_FIFO
    // ones are not): ask for 1 ns so an unprivileged run wakes on time too.
    // SAFETY: PR_SET_TIMERSLACK takes a plain integer and affects only this thread.
    let slack_ok = unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong) } == 0;
    if !slack_ok {
        tracing::warn!("PR_SET_TIMERSLACK refused: wake-ups may be up to 50 us late");
    }
    tracing::info!(preflight = %rt.preflight.render(), "real-time setup");
    for w in &rt.preflight.warnings {
        tracing::warn!(warning = %w, "real-time setup");
    }
    write_json(
        &args.run_dir.join("io_preflight.json"),
        &serde_json::to_value(&rt.preflight)?,
    )?;

    let first = timing.first_index_after(monotonic_ns());
    let backend = if run.io.section().is_ethercat() {
        tracing::info!(
            interface = run.io.interface().unwrap_or("?"),
            "EtherCAT: bringing the bus to OP"
        );
        let bus = EthercatBackend::open(&run).context("the EtherCAT backend")?;
        for s in bus.session().subdevices() {
            tracing::info!(
                position = s.position,
                name = %s.name,
                vendor = format_args!("{:#x}", s.vendor_id),
                product = format_args!("{:#x}", s.product_id),
                inputs_bytes = s.inputs,
                outputs_bytes = s.outputs,
                "SubDevice"
            );
        }
        Hardware::Ethercat(bus)
    } else {
        Hardware::Simulated(
            simulated_machine_backend(&run.machine, timing.secs(timing.at(first)))
                .context("building the simulated machine")?,
        )
    };
    // The bus may have taken seconds to come up: the grid starts after it.
    let first = timing.first_index_after(monotonic_ns());
    let mut io = IoLoop::for_machine(
        backend,
        &run.machine,
        &run.runtime,
        &limits,
        timing,
        Some(recorder.queue()),
        Some(events),
    )
    .context("building the I/O loop")?;
    io.set_faults(faults);
    // The first deadline may have passed during the set-up: Periodic skips to the grid.
    let mut periodic = Periodic::starting_at(timing.at(first), timing.sub_period_ns);
    announce_ready();

    // Asked to stop while a drive still has torque on (the controller did not take it off):
    // the drives' own quick stops, then exit at standstill (bounded).
    let mut shutdown_deadline: Option<u64> = None;
    loop {
        if stop_requested() {
            let now = monotonic_ns();
            let deadline = *shutdown_deadline.get_or_insert_with(|| {
                io.quick_stop_drives(now);
                now + SHUTDOWN_STOP_NS
            });
            if io.all_torque_off() || now > deadline {
                break;
            }
        }
        let w = periodic.wait();
        // Injected I/O latency or jitter: the loop acts as if it had woken this much later.
        let extra = io.injected_delay_ns(w.woke_ns);
        let woke_ns = if extra > 0 {
            flexaxis_rt::sleep_until_ns(w.woke_ns + extra);
            monotonic_ns()
        } else {
            w.woke_ns
        };
        let tick = Tick {
            index: timing.index_at_or_before(w.scheduled_ns),
            missed: u64::from(w.missed),
            woke_ns,
        };
        io.sub_tick(tick, &mut commands, &mut frames);
    }
    drop(rt.dma_guard);

    let summary = io.summary(flexaxis_rt::process::ignored_stop_signals());
    summary
        .save(&args.run_dir.join(ipc_types::summary::IO_SUMMARY_FILE))
        .context("writing the I/O summary")?;
    logger.finish();
    let latency = recorder.finish().context("writing the latency summary")?;
    let c = io.counters();
    tracing::info!(
        frames_published = c.frames_published,
        frames_missed = c.frames_missed,
        commands_accepted = io.gate().accepted,
        commands_rejected = io.gate().rejects.total(),
        sub_ticks_missed = c.missed_sub_ticks,
        "I/O counters"
    );
    for (name, drive) in names.iter().zip(io.drives()) {
        let d = drive.counters();
        tracing::info!(
            axis = %name,
            ignored = d.ignored,
            watchdog_trips = d.watchdog_trips,
            quick_stops = d.quick_stops,
            saturations = d.saturations,
            state = drive.state().name(),
            "drive counters"
        );
    }
    for m in &latency {
        let p = &m.percentiles;
        tracing::info!(
            metric = m.name,
            count = p.count,
            p50_ns = p.p50,
            p99_ns = p.p99,
            p999_ns = p.p999,
            max_ns = p.max,
            "latency"
        );
    }
    Ok(())
}

fn write_json(path: &Path, value: &serde_json::Value) -> anyhow::Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    std::fs::write(path, text + "\n").with_context(|| format!("writing {}", path.display()))
}
