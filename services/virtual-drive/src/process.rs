//! The `flexaxis-virtual-drive` process: load the run description, build its bus, serve it on
//! the interface until SIGTERM or SIGINT, write the summary.
//!
//! Owns the arguments, the signal handlers (they only set a flag the server looks at), the
//! clock the bus starts on and the summary file. It must not contain device or wire logic.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;

use anyhow::Context;
use ipc_types::run::RunDescription;
use serde::{Deserialize, Serialize};

use crate::bus::{BusSummary, VirtualBus};
use crate::faults::ThrownFault;
use crate::raw_socket::RawSocket;
use crate::server::{monotonic_ns, serve, ServeOptions, ServeSummary};

/// The summary's file name in the run folder.
pub const SUMMARY_FILE: &str = "virtual_drive_summary.json";

/// The command line.
#[derive(Debug, Clone, clap::Parser)]
#[command(
    name = "flexaxis-virtual-drive",
    about = "The run's EtherCAT drives and terminals on a raw socket, the simulated machine behind them"
)]
pub struct Args {
    /// Network interface to answer on (raw socket: root or CAP_NET_RAW).
    #[arg(long)]
    pub interface: String,
    /// The run description (RUN_DIR/run.toml).
    #[arg(long)]
    pub config: PathBuf,
    /// Where the summary goes. Default: the run description's folder.
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
}

/// What the process writes at its end.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VirtualDriveSummary {
    /// The time the summary's CLOCK_MONOTONIC times are read against: the run's epoch when
    /// the launcher gave it, else the process's start, ns.
    pub epoch_ns: u64,
    pub serve: ServeSummary,
    pub bus: BusSummary,
    /// The fault scenario's wire faults it threw, in order.
    pub faults_thrown: Vec<ThrownFault>,
}

impl VirtualDriveSummary {
    /// Reads `path` (a run folder's [`SUMMARY_FILE`]).
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
    }

    /// `at_ns` as seconds since [`Self::epoch_ns`].
    pub fn since_epoch_s(&self, at_ns: u64) -> f64 {
        (at_ns as f64 - self.epoch_ns as f64) * 1e-9
    }
}

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_stop_signal(_: libc::c_int) {
    STOP.store(true, Ordering::Relaxed);
}

fn install_stop_handlers() -> anyhow::Result<()> {
    for signal in [libc::SIGTERM, libc::SIGINT] {
        // SAFETY: a zeroed sigaction with a handler that only stores an atomic, which is
        // async-signal-safe; no SA_RESTART, so a wait returns early and the flag is seen.
        let r = unsafe {
            let mut action: libc::sigaction = std::mem::zeroed();
            action.sa_sigaction = on_stop_signal as extern "C" fn(libc::c_int) as usize;
            libc::sigemptyset(&mut action.sa_mask);
            libc::sigaction(signal, &action, std::ptr::null_mut())
        };
        if r != 0 {
            return Err(std::io::Error::last_os_error()).context("installing the signal handlers");
        }
    }
    Ok(())
}

/// Serves the run of `args` until a stop signal; writes the summary.
pub fn run(args: &Args) -> anyhow::Result<()> {
    let run = RunDescription::load(&args.config)?;
    let epoch_ns = monotonic_ns();
    let bus = VirtualBus::from_run(&run, epoch_ns)
        .with_context(|| format!("building the bus of {}", args.config.display()))?;
    let socket = RawSocket::open(&args.interface)?;
    install_stop_handlers()?;
    let bus = Mutex::new(bus);
    let serve = serve(&bus, &socket, &STOP, &ServeOptions::default())?;
    let bus = bus
        .into_inner()
        .unwrap_or_else(|poisoned| poisoned.into_inner());
    let summary = VirtualDriveSummary {
        epoch_ns,
        serve,
        bus: bus.summary(),
        faults_thrown: Vec::new(),
    };
    let dir = match &args.run_dir {
        Some(dir) => dir.clone(),
        None => args
            .config
            .parent()
            .map_or_else(|| PathBuf::from("."), Path::to_path_buf),
    };
    let path = dir.join(SUMMARY_FILE);
    let text = serde_json::to_string_pretty(&summary).expect("the summary serializes");
    std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}
