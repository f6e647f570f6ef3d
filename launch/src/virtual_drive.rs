//! `flexaxis virtual-drive`: the launch file's drives and terminals answering on a network
//! interface, with the simulated machine behind them (the `flexaxis-virtual-drive` crate),
//! until Ctrl-C, SIGTERM or the launcher's death.
//!
//! Owns only the command: resolving what the bus carries (a launch file, or the run
//! description `flexaxis run --virtual` hands over), the signals, `READY` on stdout once it
//! serves (the launcher waits for it), and the summary file.

use crate::cli::VirtualDriveArgs;
use anyhow::Context;
use flexaxis_virtual_drive::faults::{FaultedBus, WireFaults};
use flexaxis_virtual_drive::process::{VirtualDriveSummary, SUMMARY_FILE};
use flexaxis_virtual_drive::server::monotonic_ns;
use flexaxis_virtual_drive::{serve, ServeOptions, VirtualBus};
use ipc_types::ethercat::{IoBackend, Name};
use ipc_types::run::RunDescription;
use std::io::Write;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;
use std::time::Duration;

/// Set when the server must stop (a signal, or the launcher gone).
static STOP: AtomicBool = AtomicBool::new(false);

pub fn command(args: VirtualDriveArgs) -> anyhow::Result<ExitCode> {
    if let Some(parent) = args.parent {
        // SAFETY: prctl with plain integers; then the parent may already be gone.
        unsafe { libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) };
        // SAFETY: getppid has no failure mode.
        if unsafe { libc::getppid() } != parent {
            anyhow::bail!("the launcher (pid {parent}) is gone");
        }
    }
    let run = match &args.run {
        Some(path) => RunDescription::load(path)
            .with_context(|| format!("loading the run description {}", path.display()))?,
        None => {
            let file = crate::run::load_launch(args.launch.as_deref())?;
            let mut machine = file.resolve().context("configuration refused")?;
            machine.io.backend = IoBackend::Ethercat;
            machine.io.ethercat.interface = Some(
                Name::new(&args.interface)
                    .map_err(|e| anyhow::anyhow!("invalid --interface: {e}"))?,
            );
            let centres = machine.machine.path.target.clone();
            machine.io.fill_virtual_bus(&centres);
            crate::run::describe(&machine)?
        }
    };
    let socket = flexaxis_virtual_drive::raw_socket::RawSocket::open(&args.interface)
        .with_context(|| format!("opening {}", args.interface))?;
    let started_ns = monotonic_ns();
    let bus = VirtualBus::from_run(&run, started_ns).context("building the virtual bus")?;
    // The scenario's start clock polls the run folder from its own thread, started before the
    // real-time setup so it inherits neither the pinning nor SCHED_FIFO.
    let faults = match (&args.faults, &args.run_dir) {
        (Some(path), Some(dir)) => {
            let scenario = ipc_types::faults::Scenario::load(path)
                .with_context(|| format!("fault scenario {}", path.display()))?;
            let clock = ipc_types::faults::StartClock::watch(dir)
                .context("starting the fault scenario's clock")?;
            let names: Vec<&str> = run.names().collect();
            let faults = WireFaults::new(&scenario, clock, &names)
                .with_context(|| format!("fault scenario {}", path.display()))?;
            (!faults.is_empty()).then_some(faults)
        }
        _ => None,
    };
    let axes = run.names().collect::<Vec<_>>().join(", ");
    tracing::info!(
        subdevices = bus.roles().len(),
        interface = %args.interface,
        axes = %axes,
        "{} SubDevice(s) on {} for the axes {axes}",
        bus.roles().len(),
        args.interface,
    );
    crate::interrupt::install();
    let watcher = std::thread::spawn(|| {
        while !crate::interrupt::requested() && !STOP.load(Ordering::SeqCst) {
            std::thread::sleep(Duration::from_millis(20));
        }
        STOP.store(true, Ordering::SeqCst);
    });
    // A drive answers when the frame passes it: the server runs on the I/O process's CPU one
    // priority above it (the I/O loop waits for the answer meanwhile), so the machine is
    // sampled when the frame arrives, not when a normal-priority process gets the CPU.
    let io = run.runtime.io;
    let rt = flexaxis_rt::RtSetup {
        cpu: io.cpu,
        fifo_priority: (io.priority > 0).then_some((io.priority + 1).min(98)),
        lock_memory: true,
        dma_latency: false,
        prefault_stack_bytes: 64 * 1024,
    }
    .apply();
    for w in &rt.preflight.warnings {
        tracing::warn!(warning = %w, "real-time setup");
    }
    println!("READY");
    let _ = std::io::stdout().flush();
    let endpoint = Mutex::new(FaultedBus { bus, faults });
    let served = serve(&endpoint, &socket, &STOP, &ServeOptions::default());
    STOP.store(true, Ordering::SeqCst);
    let _ = watcher.join();
    let FaultedBus { bus, faults } = endpoint.into_inner().unwrap_or_else(|p| p.into_inner());
    let summary = VirtualDriveSummary {
        epoch_ns: args.epoch_ns.unwrap_or(started_ns),
        serve: served.context("serving")?,
        bus: bus.summary(),
        faults_thrown: faults.map(|f| f.thrown().to_vec()).unwrap_or_default(),
    };
    tracing::info!(
        answered = summary.serve.counters.answered,
        received = summary.serve.counters.frames_received,
        "frames answered"
    );
    if let Some(dir) = &args.run_dir {
        let path = dir.join(SUMMARY_FILE);
        std::fs::write(&path, serde_json::to_string_pretty(&summary)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(ExitCode::SUCCESS)
}
