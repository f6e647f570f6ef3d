//! The 1 kHz controller process: a thin shell around [`MachineController`], the loop of every
//! axis of the run.
//!
//! Setup (not real-time): load the run description the launcher resolved (axes, limits, each
//! axis's jitter budget), open every port,
//! pin, lock memory, prefault the stack, hold `/dev/cpu_dma_latency`, switch to SCHED_FIFO, print
//! the preflight, announce `READY`. Loop (real-time): sleep to the next absolute deadline
//! (epoch + k Ts + phase, CLOCK_MONOTONIC), drain the subscribers without blocking, run one
//! cycle, publish command, replies, events and telemetry, hand the cycle's latencies to the
//! recorder thread through a lock-free queue. Nothing in the loop allocates, locks, formats or
//! makes a system call beyond the clock, the sleep and iceoryx2's shared-memory operations.

use crate::axis::CycleTiming;
use crate::machine::MachineController;
use anyhow::Context;
use flexaxis_rt::process::{
    announce_ready, install_stop_handlers, stop_requested, LatencyRecorder, LatencySample,
    ProcessArgs, MAX_METRICS,
};
use flexaxis_rt::{monotonic_ns, Periodic, RtSetup};
use ipc_types::messages::{
    AxisEvent, ControlReply, ControlRequest, MachineCommand, MachineFrame, PlanChunk, Telemetry,
};
use ipc_types::run::RunDescription;
use ipc_types::services::{self, Pub, Sub};
use ipc_types::summary::{ControllerAxisSummary, ControllerSummary, CONTROLLER_SUMMARY_FILE};
use std::process::ExitCode;

/// Latency metrics the controller records, in [`LatencySample::values`] order.
/// `loop` is what the jitter budget checks (see `AxisController`'s loop latency); with several
/// axes, `sensor_age`, `e2e` and `loop` are the largest over the axes (each axis's own are in
/// its telemetry).
pub const METRICS: [&str; 6] = ["wake", "compute", "period", "sensor_age", "e2e", "loop"];

/// Entry point of `flexaxis-controller` (and of `flexaxis proc controller`).
pub fn run(args: ProcessArgs) -> ExitCode {
    tracing::info!(
        pid = std::process::id(),
        namespace = %args.namespace,
        run_dir = %args.run_dir.display(),
        "started"
    );
    install_stop_handlers(args.parent_pid);
    let code = match run_inner(&args) {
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

/// The ports of the loop, created on the loop's thread.
struct Ports {
    sensor: Sub<MachineFrame>,
    plan: Sub<PlanChunk>,
    request: Sub<ControlRequest>,
    command: Pub<MachineCommand>,
    reply: Pub<ControlReply>,
    events: Pub<AxisEvent>,
    telemetry: Pub<Telemetry>,
}

fn run_inner(args: &ProcessArgs) -> anyhow::Result<()> {
    let run = RunDescription::load(&args.config).context("loading the run description")?;
    let mut axis = MachineController::from_run(&run);

    let icfg = services::run_config(&args.namespace, &args.root)?;
    let node = services::create_node(&icfg, "controller")?;
    let ports = Ports {
        sensor: services::subscriber(&services::sensor_service(&node)?)?,
        plan: services::subscriber(&services::plan_service(&node)?)?,
        request: services::subscriber(&services::control_request_service(&node)?)?,
        command: services::publisher(&services::drive_command_service(&node)?)?,
        reply: services::publisher(&services::control_reply_service(&node)?)?,
        events: services::publisher(&services::events_service(&node)?)?,
        telemetry: services::publisher(&services::telemetry_service(&node)?)?,
    };
    let recorder = LatencyRecorder::start("controller", &METRICS, &args.run_dir)
        .context("starting the latency recorder")?;
    let latency_queue = recorder.queue();
    // FAULT INJECTION (only with a scenario given, by `flexaxis run --faults`): extra latency
    // or jitter between reading the inputs and computing, so the frame ages and the command
    // leaves late, as with a slow or preempted computation.
    let mut injected = if let Some(faults_path) = &args.faults {
        let scenario = ipc_types::faults::Scenario::load(faults_path)?;
        let schedule = ipc_types::faults::DelaySchedule::at_site(
            &scenario,
            ipc_types::faults::FaultSite::Controller,
            run.seed() ^ 0xc0,
        );
        (!schedule.is_empty()).then(|| {
            tracing::warn!("FAULT INJECTION: controller latency/jitter");
            ipc_types::faults::StartClock::watch(&args.run_dir).map(|c| (c, schedule))
        })
    } else {
        None
    }
    .transpose()?;

    let rt = &run.runtime.controller;
    let applied = RtSetup {
        cpu: rt.cpu,
        fifo_priority: (rt.priority > 0).then_some(rt.priority),
        lock_memory: true,
        dma_latency: true,
        prefault_stack_bytes: 512 * 1024,
    }
    .apply();
    tracing::info!(preflight = %applied.preflight.render(), "real-time setup");
    for w in &applied.preflight.warnings {
        tracing::warn!(warning = %w, "real-time setup");
    }
    std::fs::write(
        args.run_dir.join("controller_preflight.json"),
        serde_json::to_string_pretty(&applied.preflight)? + "\n",
    )?;
    announce_ready();

    let period_ns = (1e9 / run.rate_hz()).round() as u64;
    let phase_ns = (run.runtime.controller_phase_us * 1e3) as u64;
    let now = monotonic_ns();
    let k = now.saturating_sub(args.epoch_ns) / period_ns + 1;
    let mut periodic = Periodic::starting_at(args.epoch_ns + k * period_ns + phase_ns, period_ns);
    let mut counters = ControllerSummary::default();
    let mut previous_woke = 0u64;

    let clock = LoopClock {
        epoch_ns: args.epoch_ns,
        period_ns,
        phase_ns,
    };
    // Asked to stop, the controller takes the power stage off before it goes silent: the
    // drive brakes to standstill on an enable = 0 instead of tripping its watchdog.
    let mut disabling_since: Option<u64> = None;
    loop {
        if stop_requested() && disabling_since.is_none() {
            axis.request_disable();
            disabling_since = Some(monotonic_ns());
        }
        if let Some(t) = disabling_since {
            if axis.drive_off() || monotonic_ns().saturating_sub(t) > DISABLE_WAIT_NS {
                break;
            }
        }
        let wake = periodic.wait();
        let CycleRecord {
            commanded,
            telemetry_delivered: telemetry_ok,
            compute_ns,
            telemetry,
        } = cycle(
            &mut axis,
            &ports,
            &clock,
            wake,
            previous_woke,
            injected.as_mut(),
        )
        .context("controller cycle")?;
        counters.commands += commanded as u64;
        previous_woke = wake.woke_ns;
        counters.cycles += 1;
        counters.missed_deadlines += wake.missed as u64;
        if !telemetry_ok {
            counters.telemetry_not_delivered += 1;
        }
        let mut values = [u64::MAX; MAX_METRICS];
        values[0] = wake.woke_ns - wake.scheduled_ns;
        values[1] = compute_ns;
        if telemetry.period_ns > 0 {
            values[2] = telemetry.period_ns;
        }
        if telemetry.sensor_age_ns > 0 {
            values[3] = telemetry.sensor_age_ns;
        }
        if telemetry.e2e_ns > 0 {
            values[4] = telemetry.e2e_ns;
        }
        if telemetry.loop_latency_ns > 0 {
            values[5] = telemetry.loop_latency_ns;
        }
        latency_queue.push(LatencySample {
            t_ns: wake.woke_ns,
            values,
        });
    }

    let first = axis.axis(0);
    counters.frames_accepted = first.frame_gate().accepted;
    counters.frames_rejected = axis
        .axes()
        .iter()
        .map(|a| a.frame_gate().rejects.total())
        .sum();
    counters.frame_gaps = first.frame_gate().gaps;
    counters.chunks_rejected = axis.counters().chunks_rejected
        + axis
            .axes()
            .iter()
            .map(|a| a.chunk_gate().rejects.total())
            .sum::<u64>();
    counters.requests_rejected = first.request_gate().rejects.total();
    counters.commands_withdrawn = axis.counters().commands_withdrawn;
    counters.machine_stops = axis.counters().machine_stops;
    for (a, name) in axis.axes().iter().zip(run.names()) {
        counters.axes.insert(
            name.to_string(),
            ControllerAxisSummary {
                final_state: a.state().name().to_string(),
                final_law: a.law().name().to_string(),
                frames_rejected: a.frame_gate().rejects.total(),
                chunks_rejected: a.chunk_gate().rejects.total(),
            },
        );
    }
    counters.latency_samples_dropped = latency_queue.dropped();
    counters.ignored_stop_signals = flexaxis_rt::process::ignored_stop_signals();
    counters.final_state = axis.axis(0).state().name().to_string();
    counters.final_law = axis.axis(0).law().name().to_string();
    drop(applied);
    let summaries = recorder.finish().context("writing latency logs")?;
    counters
        .save(&args.run_dir.join(CONTROLLER_SUMMARY_FILE))
        .context("writing the controller summary")?;
    tracing::info!(
        cycles = counters.cycles,
        missed_deadlines = counters.missed_deadlines,
        frames_rejected = counters.frames_rejected,
        wake_p99_ns = summaries.first().map_or(0, |s| s.percentiles.p99),
        "controller counters"
    );
    Ok(())
}

/// How long a stopping controller waits for the drive to report its power stage off, ns (a
/// quick stop from 2 m/s at the default 10 m/s^2 takes 0.2 s).
const DISABLE_WAIT_NS: u64 = 1_000_000_000;

/// The loop's grid: deadline k at `epoch + k period + phase` serves the sample instant
/// `epoch + k period`.
struct LoopClock {
    epoch_ns: u64,
    period_ns: u64,
    phase_ns: u64,
}

impl LoopClock {
    /// The sample instant of the latest deadline passed at a wake-up (skipped ones included).
    fn sample_ns(&self, wake: &flexaxis_rt::WakeInfo) -> u64 {
        let deadline = wake.scheduled_ns + wake.missed as u64 * self.period_ns;
        let k = deadline.saturating_sub(self.epoch_ns + self.phase_ns) / self.period_ns;
        self.epoch_ns + k * self.period_ns
    }
}

/// What one cycle did, for the loop's counters and latency record.
struct CycleRecord {
    commanded: bool,
    telemetry_delivered: bool,
    compute_ns: u64,
    /// The first axis's record, with `sensor_age_ns`, `e2e_ns` and `loop_latency_ns` the
    /// largest over the axes.
    telemetry: Telemetry,
}

/// One real-time cycle: receive everything pending, compute, publish.
fn cycle(
    axis: &mut MachineController,
    ports: &Ports,
    clock: &LoopClock,
    wake: flexaxis_rt::WakeInfo,
    previous_woke_ns: u64,
    injected: Option<&mut (
        ipc_types::faults::StartClock,
        ipc_types::faults::DelaySchedule,
    )>,
) -> anyhow::Result<CycleRecord> {
    axis.begin_cycle(wake.woke_ns);
    while let Some(s) = ports.sensor.receive()? {
        axis.on_frame(s.payload());
    }
    while let Some(s) = ports.plan.receive()? {
        axis.on_chunk(s.payload());
    }
    while let Some(s) = ports.request.receive()? {
        axis.on_request(s.payload());
    }
    if let Some((clock, schedule)) = injected {
        let extra = schedule.extra_ns(clock.since_start(wake.woke_ns));
        if extra > 0 {
            flexaxis_rt::sleep_until_ns(monotonic_ns() + extra);
        }
    }
    let timing = CycleTiming {
        sample_ns: clock.sample_ns(&wake),
        scheduled_ns: wake.scheduled_ns,
        woke_ns: wake.woke_ns,
        missed: wake.missed,
        previous_woke_ns,
        now_ns: monotonic_ns(),
    };
    let out = axis.cycle(&timing);
    let commanded = out.command.is_some();
    if let Some(cmd) = out.command {
        ports.command.loan_uninit()?.write_payload(*cmd).send()?;
    }
    for r in out.replies {
        ports.reply.loan_uninit()?.write_payload(*r).send()?;
    }
    for e in out.events {
        ports.events.loan_uninit()?.write_payload(*e).send()?;
    }
    let compute_ns = monotonic_ns().saturating_sub(wake.woke_ns);
    let mut delivered = true;
    let mut worst = out.telemetry[0];
    for t in out.telemetry {
        let record = Telemetry { compute_ns, ..*t };
        delivered &= ports
            .telemetry
            .loan_uninit()?
            .write_payload(record)
            .send()
            .is_ok();
        worst.sensor_age_ns = worst.sensor_age_ns.max(t.sensor_age_ns);
        worst.e2e_ns = worst.e2e_ns.max(t.e2e_ns);
        worst.loop_latency_ns = worst.loop_latency_ns.max(t.loop_latency_ns);
    }
    worst.compute_ns = compute_ns;
    Ok(CycleRecord {
        commanded,
        telemetry_delivered: delivered,
        compute_ns,
        telemetry: worst,
    })
}
