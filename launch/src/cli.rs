//! Command-line interface: options, configuration overrides, and the `sim` and `margin` commands.

use crate::machine_sim::{simulate_machine, MachineSpec, StopSpec};
use crate::sim::{simulate, SimSpec};
use crate::{machine_output, sim_output, table};
use anyhow::Context;
use clap::{Args, Parser, Subcommand, ValueEnum};
use flexaxis_controller::margin::{self, MarginQuery};
use ipc_types::machine_config::{AxisModel, LaunchFile, MachineConfig, MachineFile, ModeSpec};
use ipc_types::{Config, LawKind, MoveMode, ProfileKind, SensorModel};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser, Debug)]
#[command(
    name = "flexaxis",
    version,
    about = "Acceleration-feedback control runtime for a flexible robot axis"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Offline deterministic simulation of one move (or the paper's table with --table).
    Sim(SimArgs),
    /// Stability analysis: largest sensor-to-actuation latency each law tolerates.
    Margin(MarginArgs),
    /// Run the real-time runtime (I/O, controller, trajectory processes) on the simulated plant.
    Run(RunArgs),
    /// Jitter soak: the work cycle for a long time (optionally under load), in turns with
    /// cyclictest, ending with a verdict against the jitter budget (exit 3 on violation).
    Soak(SoakArgs),
    /// Fault campaign: inject each fault of the catalogue (or a scenario file) into a short run
    /// and judge the reaction against the expected one.
    Faults(FaultsArgs),
    /// The other end of the EtherCAT cable: emulate the launch file's drives (one CiA 402
    /// servo drive per axis) and analog terminals on INTERFACE, with the simulated machine
    /// behind them, until Ctrl-C. Needs root (a raw socket).
    VirtualDrive(VirtualDriveArgs),
    /// Watch a run from any computer through its Zenoh bridge (`flexaxis run --zenoh`): live
    /// state, latencies against the budget, events; optionally record them (MCAP) or send one
    /// authenticated command (--stop, --start-cycles N, --hold, --set-law).
    Monitor(crate::monitor::MonitorArgs),
    /// Identify the axis's modal model (m1, m2, k along the stroke, zeta0) from an excitation
    /// sequence on the simulated backend, or the masses of a recorded run (--from RUN_DIR);
    /// writes identified.toml, identify.json, figures and a report.
    Identify(crate::identify::command::IdentifyArgs),
    /// Internal: run one of the runtime's processes (started by `flexaxis run`).
    #[command(hide = true)]
    Proc {
        /// io, controller, trajectory or bridge.
        name: String,
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
}

#[derive(Args, Debug)]
pub struct RunArgs {
    /// Launch file (TOML: the configuration sections plus [runtime] and [budget]); default: the
    /// embedded one (realistic sensors, two work cycles).
    #[arg(value_name = "LAUNCH.toml")]
    pub launch: Option<PathBuf>,
    #[command(flatten)]
    pub overrides: ConfigArgs,
    /// Work cycles to run (out and back each), at least 1.
    #[arg(long, value_name = "N", conflicts_with = "duration",
          value_parser = clap::value_parser!(u32).range(1..))]
    pub cycles: Option<u32>,
    /// Run the work cycle for this long (e.g. 90, 90s, 5m, 24h), then stop.
    #[arg(long, value_name = "S", value_parser = parse_duration)]
    pub duration: Option<std::time::Duration>,
    /// Run folder: a new or empty folder (default: a new folder under runs/); a folder that
    /// holds anything is refused (exit 2).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// No live status line.
    #[arg(long = "quiet")]
    pub quiet: bool,
    /// Inject the faults of this scenario file (TOML `[[fault]]` tables; see the README's
    /// "Fault injection").
    #[arg(long, value_name = "FILE")]
    pub faults: Option<PathBuf>,
    /// Timing limits: `strict` (default) runs the launch file's; `auto` probes the host for 3 s
    /// and widens the limits a host stall trips (drive watchdog, stale frames, industrial
    /// maximum) when its worst wake-up exceeds a tenth of the watchdog, as `flexaxis faults`
    /// does; `tolerant` always widens. Acceleration feedback's budget is never widened.
    #[arg(long, value_enum, default_value = "strict")]
    pub timing: crate::faults::host::TimingMode,
    /// I/O backend, over the launch file's `[io] backend`: `sim` (the simulated machine) or
    /// `ethercat` (drives on an EtherCAT bus; needs root or CAP_NET_RAW).
    #[arg(long, value_enum)]
    pub backend: Option<BackendArg>,
    /// The EtherCAT interface, over `[io.ethercat] interface`.
    #[arg(long, value_name = "IF")]
    pub interface: Option<String>,
    /// Commission without the machine: as root, make a veth pair for the run, start the
    /// virtual drive (the launch file's drives and terminals, the simulated machine behind
    /// them) on one end and the runtime's master on the other; removed at the end.
    #[arg(long = "virtual")]
    pub virtual_drive: bool,
    /// Start the Zenoh bridge: telemetry, events and status under `flexaxis/<machine>/...`,
    /// and authenticated commands when `[zenoh] commands = true` (see the README's "Zenoh").
    /// `[zenoh]` in the launch file configures it (default: listen on tcp/127.0.0.1:7447, no
    /// scouting); `[zenoh] enabled = true` starts it without the flag.
    #[arg(long)]
    pub zenoh: bool,
    /// After a safe stop (a budget stop, a fault), reset the axis and resume the work cycles
    /// until --duration is over, as the soak's runtime turns do, instead of ending the run.
    #[arg(long, requires = "duration")]
    pub resume_after_stop: bool,
}

#[derive(Args, Debug)]
pub struct VirtualDriveArgs {
    /// The network interface to answer on (e.g. one end of a veth pair).
    #[arg(long, value_name = "IF")]
    pub interface: String,
    /// Launch file whose machine the bus carries (default: the embedded robot). Where it names
    /// no devices, the virtual bus is laid out as `flexaxis run --virtual` does: axis i's drive
    /// at position 2i, its analog terminal (accelerometer channel 0, laser channel 1) at 2i+1.
    #[arg(value_name = "LAUNCH.toml", conflicts_with = "run")]
    pub launch: Option<PathBuf>,
    /// Internal (`flexaxis run --virtual`): the run's resolved description instead.
    #[arg(long, value_name = "RUN.toml", hide = true)]
    pub run: Option<PathBuf>,
    /// Folder for `virtual_drive_summary.json` (default: none written).
    #[arg(long, value_name = "DIR")]
    pub run_dir: Option<PathBuf>,
    /// Internal: the launcher's pid; the virtual drive ends when it dies.
    #[arg(long, value_name = "PID", hide = true)]
    pub parent: Option<i32>,
    /// A fault scenario: its wire faults (cable_pulled, frames_lost, drive_fault,
    /// working_counter_error) are thrown at their onsets after the first move's start (the
    /// run folder's `faults_t0`, which needs --run-dir).
    #[arg(long, value_name = "FAULTS.toml", requires = "run_dir")]
    pub faults: Option<PathBuf>,
    /// Internal: the run's epoch, CLOCK_MONOTONIC ns; the summary's times count from it
    /// (default: the virtual drive's start).
    #[arg(long, value_name = "NS", hide = true)]
    pub epoch_ns: Option<u64>,
}

/// `--backend`.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum BackendArg {
    Sim,
    Ethercat,
}

impl From<BackendArg> for ipc_types::ethercat::IoBackend {
    fn from(b: BackendArg) -> Self {
        match b {
            BackendArg::Sim => ipc_types::ethercat::IoBackend::Sim,
            BackendArg::Ethercat => ipc_types::ethercat::IoBackend::Ethercat,
        }
    }
}

#[derive(Args, Debug)]
pub struct SoakArgs {
    /// Timing limits of the runtime turns, as for `run` (default `strict`).
    #[arg(long, value_enum, default_value = "strict")]
    pub timing: crate::faults::host::TimingMode,
    /// Launch file, as for `run` (default: the embedded one).
    #[arg(value_name = "LAUNCH.toml")]
    pub launch: Option<PathBuf>,
    #[command(flatten)]
    pub overrides: ConfigArgs,
    /// Total runtime time, split into equal turns of whole seconds (e.g. 60s, 24h).
    #[arg(long, value_name = "D", value_parser = parse_duration)]
    pub duration: std::time::Duration,
    /// Background load for the whole soak, by stress-ng (refused when stress-ng is missing).
    #[arg(long, value_enum)]
    pub load: Option<crate::soak::load::LoadKind>,
    /// Runtime turns, and as many cyclictest turns (default 3 with cyclictest, 1 without).
    #[arg(long, value_name = "N")]
    pub turns: Option<u32>,
    /// Soak folder (default: a new folder under runs/).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// The cyclictest program (a name on PATH or a path).
    #[arg(long, value_name = "PROG", default_value = "cyclictest")]
    pub cyclictest: PathBuf,
    /// No live status line during the runtime turns.
    #[arg(long = "quiet")]
    pub quiet: bool,
}

#[derive(Args, Debug)]
pub struct FaultsArgs {
    /// Launch file (default: the embedded one).
    #[arg(value_name = "LAUNCH.toml")]
    pub launch: Option<PathBuf>,
    /// Run this catalogue scenario (repeatable); see --list.
    #[arg(long, value_name = "NAME")]
    pub scenario: Vec<String>,
    /// Run every catalogue scenario.
    #[arg(long)]
    pub all: bool,
    /// Run the faults of this scenario file (all in one run).
    #[arg(long, value_name = "FILE")]
    pub file: Option<PathBuf>,
    /// List the catalogue and exit.
    #[arg(long)]
    pub list: bool,
    /// Campaign folder (default: a new folder under runs/).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Timing limits: `auto` probes the host and widens the limits a host stall trips (drive
    /// watchdog, stale frames, industrial maximum) when its worst wake-up in a short probe exceeds a tenth of the watchdog;
    /// `strict` keeps the launch file's; `tolerant` always widens.
    #[arg(long, value_enum, default_value = "auto")]
    pub timing: crate::faults::host::TimingMode,
    /// Runs of a scenario at most while the host leaves it inconclusive (1 ..= 10).
    #[arg(long, value_name = "N", default_value_t = crate::faults::campaign::DEFAULT_ATTEMPTS,
          value_parser = clap::value_parser!(u32).range(1..=10))]
    pub attempts: u32,
}

/// Parses `90`, `90s`, `1.5m`, `2h` into a duration.
pub fn parse_duration(text: &str) -> Result<std::time::Duration, String> {
    let t = text.trim();
    let (num, unit) = match t.find(|c: char| c.is_ascii_alphabetic()) {
        Some(i) => (&t[..i], &t[i..]),
        None => (t, "s"),
    };
    let v: f64 = num
        .parse()
        .map_err(|_| format!("`{text}` is not a duration (examples: 90, 90s, 5m, 24h)"))?;
    let scale = match unit {
        "ms" => 1e-3,
        "s" => 1.0,
        "m" | "min" => 60.0,
        "h" => 3600.0,
        _ => {
            return Err(format!(
                "unknown unit `{unit}` in `{text}` (use ms, s, m or h)"
            ))
        }
    };
    let secs = v * scale;
    if !(secs.is_finite() && secs > 0.0 && secs <= 30.0 * 24.0 * 3600.0) {
        return Err(format!("duration `{text}` must be > 0 and at most 30 days"));
    }
    Ok(std::time::Duration::from_secs_f64(secs))
}

#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
pub enum LawArg {
    Accfb,
    Industrial,
}

impl From<LawArg> for LawKind {
    fn from(v: LawArg) -> Self {
        match v {
            LawArg::Accfb => LawKind::Accfb,
            LawArg::Industrial => LawKind::Industrial,
        }
    }
}

#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
pub enum ModeArg {
    Motor,
    Load,
}

#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
pub enum ProfileArg {
    Scurve,
    Smooth,
}

#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
pub enum SensorsArg {
    Ideal,
    Realistic,
}

impl From<SensorsArg> for SensorModel {
    fn from(v: SensorsArg) -> Self {
        match v {
            SensorsArg::Ideal => SensorModel::Ideal,
            SensorsArg::Realistic => SensorModel::Realistic,
        }
    }
}

/// Options shared by every command that reads the configuration; each overrides its file key.
#[derive(Args, Debug, Clone, Default)]
pub struct ConfigArgs {
    /// TOML configuration file (defaults are NOTES.md's).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Control law (`controller.law`).
    #[arg(long, value_enum)]
    pub controller: Option<LawArg>,
    /// Reference mode (`move.mode`).
    #[arg(long, value_enum)]
    pub mode: Option<ModeArg>,
    /// Jerk limit, m/s^3 (`move.j_max`).
    #[arg(long, value_name = "J")]
    pub jerk: Option<f64>,
    /// Profile shape (`move.profile`).
    #[arg(long, value_enum)]
    pub profile: Option<ProfileArg>,
    /// Moving-average length of the smooth profile, ms (`move.smooth_ms`).
    #[arg(long = "smooth-ms", value_name = "TM")]
    pub smooth_ms: Option<f64>,
    /// Sensor model (`sensors.model`).
    #[arg(long, value_enum)]
    pub sensors: Option<SensorsArg>,
    /// Noise seed (`sensors.seed`).
    #[arg(long, value_name = "N")]
    pub seed: Option<u64>,
}

impl ConfigArgs {
    /// The file (or defaults) with the command-line overrides applied, validated.
    pub fn load(&self) -> anyhow::Result<Config> {
        let cfg = match &self.config {
            Some(path) => {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("reading configuration {}", path.display()))?;
                Config::from_toml_str(&text)
                    .with_context(|| format!("in configuration {}", path.display()))?
            }
            None => Config::default(),
        };
        self.apply(cfg)
    }

    /// The launch file in either form (or the defaults) with the overrides applied, validated:
    /// a single-axis file as a machine of one axis `x`. On a machine file the law and the mode
    /// apply to its flexible axes, the profile and jerk to the path, the sensors to every axis.
    pub fn load_machine(&self) -> anyhow::Result<MachineConfig> {
        let Some(path) = &self.config else {
            return Ok(MachineConfig::from_single(&self.load()?));
        };
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading configuration {}", path.display()))?;
        let file = LaunchFile::from_toml_str(&text)
            .with_context(|| format!("in configuration {}", path.display()))?;
        match file {
            LaunchFile::Single(cfg) => Ok(MachineConfig::from_single(&self.apply(cfg)?)),
            LaunchFile::Machine(mut f) => {
                self.apply_to_machine(&mut f)?;
                f.resolve()
                    .with_context(|| format!("configuration {} refused", path.display()))
            }
        }
    }

    pub(crate) fn apply_to_machine(&self, f: &mut MachineFile) -> anyhow::Result<()> {
        let set = |t: &mut Option<toml::Table>, key: &str, v: toml::Value| {
            t.get_or_insert_with(toml::Table::new).insert(key.into(), v);
        };
        for a in &mut f.axis {
            if a.model == AxisModel::Flexible {
                if let Some(v) = self.controller {
                    set(&mut a.controller, "law", LawKind::from(v).name().into());
                }
            }
            if let Some(v) = self.sensors {
                a.sensors.model = v.into();
            }
            if let Some(v) = self.seed {
                a.sensors.seed = v;
            }
        }
        if let Some(v) = self.mode {
            f.motion.mode = ModeSpec::All(match v {
                ModeArg::Motor => MoveMode::Motor,
                ModeArg::Load => MoveMode::Load,
            });
        }
        if let Some(v) = self.jerk {
            f.motion.j_max = v;
        }
        if let Some(v) = self.profile {
            f.motion.profile = match v {
                ProfileArg::Scurve => ProfileKind::Scurve,
                ProfileArg::Smooth => ProfileKind::Smooth,
            };
        }
        if let Some(v) = self.smooth_ms {
            f.motion.smooth_ms = v;
        }
        Ok(())
    }

    /// `cfg` with the command-line overrides applied, validated.
    pub fn apply(&self, mut cfg: Config) -> anyhow::Result<Config> {
        if let Some(v) = self.controller {
            cfg.controller.law = v.into();
        }
        if let Some(v) = self.mode {
            cfg.motion.mode = match v {
                ModeArg::Motor => MoveMode::Motor,
                ModeArg::Load => MoveMode::Load,
            };
        }
        if let Some(v) = self.jerk {
            cfg.motion.j_max = v;
        }
        if let Some(v) = self.profile {
            cfg.motion.profile = match v {
                ProfileArg::Scurve => ProfileKind::Scurve,
                ProfileArg::Smooth => ProfileKind::Smooth,
            };
        }
        if let Some(v) = self.smooth_ms {
            cfg.motion.smooth_ms = v;
        }
        if let Some(v) = self.sensors {
            cfg.sensors.model = v.into();
        }
        if let Some(v) = self.seed {
            cfg.sensors.seed = v;
        }
        cfg.validate().context("configuration refused")?;
        Ok(cfg)
    }
}

#[derive(Args, Debug)]
pub struct SimArgs {
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Sensor-to-actuation latency, us.
    #[arg(long = "latency-us", value_name = "L", default_value_t = 0.0)]
    pub latency_us: f64,
    /// Time-varying latency on top of --latency-us, us: command k acts delta_k later, delta_k
    /// in [0, J], still in order (single-axis files only).
    #[arg(long = "jitter-us", value_name = "J", default_value_t = 0.0)]
    pub jitter_us: f64,
    /// How delta_k varies: `random` (seeded, uniform) or `switching` (0 and J in turn at the
    /// loop's critical frequency, the pattern chosen to destabilise).
    #[arg(long = "jitter-pattern", value_enum, default_value = "random")]
    pub jitter_pattern: JitterPatternArg,
    /// Seed of the random jitter pattern.
    #[arg(long = "jitter-seed", value_name = "N", default_value_t = 0)]
    pub jitter_seed: u64,
    /// Length of the record from the move start, s.
    #[arg(long, value_name = "S", default_value_t = 4.5)]
    pub duration: f64,
    /// Output folder.
    #[arg(long, value_name = "DIR", default_value = "runs/sim")]
    pub out: PathBuf,
    /// Run the paper's experiment matrix and robustness set instead of one move.
    #[arg(long)]
    pub table: bool,
    /// Do not also simulate the other law for the comparison overlay.
    #[arg(long = "no-compare")]
    pub no_compare: bool,
    /// Stop every axis along the path this many seconds after the move start, at
    /// `runtime.stop_decel` (what a fault on any axis does in the runtime); the metrics add the
    /// path error during the stop. Runs the machine simulator, also for a single-axis file.
    #[arg(long = "stop-at", value_name = "S")]
    pub stop_at: Option<f64>,
}

/// `--jitter-pattern`.
#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
pub enum JitterPatternArg {
    Random,
    Switching,
}

impl From<JitterPatternArg> for crate::sim::JitterPattern {
    fn from(v: JitterPatternArg) -> Self {
        match v {
            JitterPatternArg::Random => crate::sim::JitterPattern::Random,
            JitterPatternArg::Switching => crate::sim::JitterPattern::Switching,
        }
    }
}

#[derive(Args, Debug)]
pub struct MarginArgs {
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Largest latency examined, us (0 < L <= 1e6, one second).
    #[arg(long = "max-latency-us", default_value_t = 20000.0)]
    pub max_latency_us: f64,
    /// Linearisation points along the stroke (1 ..= 1000).
    #[arg(long = "stroke-points", default_value_t = 10)]
    pub stroke_points: usize,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
    /// Also the jitter margin of each law: the largest J such that every time-varying latency
    /// in [0, J] is proven stable (a small-gain bound), and which margin bounds the budget.
    #[arg(long)]
    pub jitter: bool,
}

/// The program's `main`: parse, start the logs, run, report errors with their context.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    let _log = match start_logs(&cli.command) {
        Ok(guard) => guard,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            tracing::error!("{e:#}");
            ExitCode::from(2)
        }
    }
}

/// The name the launcher's own log goes under: `RUN_DIR/launcher.log.jsonl`.
pub const LAUNCHER_LOG: &str = "launcher";

/// A `proc` child and the virtual drive log into their run folder from the start; every
/// other command (the launcher) on the console, each run's folder added once it is claimed
/// (`flexaxis_logging::log_to_run_dir`).
fn start_logs(command: &Command) -> Result<flexaxis_logging::LogGuard, flexaxis_logging::LogError> {
    use crate::run::children::Role;
    match command {
        Command::Proc { name, args } => {
            // A bad argument list is refused by `run`, on the console.
            let run_dir = flexaxis_rt::process::ProcessArgs::parse(args.iter().cloned())
                .ok()
                .map(|a| a.run_dir);
            let process = Role::from_name(name).map_or("proc", Role::name);
            flexaxis_logging::init(process, run_dir.as_deref())
        }
        Command::VirtualDrive(a) => {
            flexaxis_logging::init(Role::VirtualDrive.name(), a.run_dir.as_deref())
        }
        _ => flexaxis_logging::init(LAUNCHER_LOG, None),
    }
}

pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Sim(args) => run_sim(args),
        Command::Margin(args) => run_margin(args),
        Command::Run(args) => run_runtime(args),
        Command::Soak(args) => crate::soak::command(args),
        Command::Faults(args) => crate::faults::campaign::command(args),
        Command::VirtualDrive(args) => crate::virtual_drive::command(args),
        Command::Monitor(args) => crate::monitor::command(args),
        Command::Identify(args) => crate::identify::command::run(args),
        Command::Proc { name, args } => {
            let role = crate::run::children::Role::from_name(&name).ok_or_else(|| {
                anyhow::anyhow!("unknown process `{name}` (io, controller, trajectory, bridge)")
            })?;
            let args = flexaxis_rt::process::ProcessArgs::parse(args)?;
            Ok(role.run(args))
        }
    }
}

fn spec_from(args: &SimArgs) -> anyhow::Result<SimSpec> {
    let cfg = args.config.load()?;
    let mut spec = SimSpec::from_config(&cfg);
    spec.latency_s = args.latency_us * 1e-6;
    spec.jitter = crate::sim::Jitter {
        amplitude_s: args.jitter_us * 1e-6,
        pattern: args.jitter_pattern.into(),
        seed: args.jitter_seed,
    };
    spec.duration_s = args.duration;
    Ok(spec)
}

fn run_sim(args: SimArgs) -> anyhow::Result<ExitCode> {
    let machine = args.config.load_machine()?;
    if machine.single.is_none() || args.stop_at.is_some() {
        if args.jitter_us != 0.0 {
            anyhow::bail!(
                "invalid --jitter-us = {}: the machine simulator (a machine file or --stop-at) has one constant latency; --jitter-us is for single-axis files",
                args.jitter_us
            );
        }
        return run_machine_sim(&args, machine);
    }
    let spec = spec_from(&args)?;
    if args.table {
        let header = format!(
            "Diagonal move {} -> {} m, v_max {} m/s, a_max {} m/s^2, {} s records, latency {} us. \
             Load-reference rows use the jerk-continuous profile (Tm = {} ms); the plain \
             7-segment load profile is shown refused by the force check.",
            spec.motion.start,
            spec.motion.target,
            spec.motion.v_max,
            spec.motion.a_max,
            spec.duration_s,
            spec.latency_s * 1e6,
            spec.motion.smooth_ms,
        );
        return write_table(&args, &table::TableSpec::Single(spec), &header);
    }
    let main = simulate(&spec)?;
    let compare = if args.no_compare {
        None
    } else {
        let other = match spec.controller.law {
            LawKind::Accfb => LawKind::Industrial,
            LawKind::Industrial => LawKind::Accfb,
        };
        Some(simulate(&spec.with_law(other))?)
    };
    sim_output::write_run(&args.out, &main, compare.as_ref())?;
    let m = main.metrics();
    println!(
        "{} / {} reference / {} / J = {} m/s^3: m_settle_0.2 = {} s, l_settle_0.5 = {} s, res_amp = {} mm, u_max = {:.0} N{}",
        spec.controller.law.name(),
        spec.motion.mode.name(),
        spec.motion.profile.name(),
        spec.motion.j_max,
        fmt_opt(m.m_settle_0_2, 1.0),
        fmt_opt(m.l_settle_0_5, 1.0),
        fmt_opt(m.res_amp, 1e3),
        m.u_max.unwrap_or(f64::NAN),
        if main.saturated_samples > 0 {
            format!(" ({} samples saturated at the drive limit)", main.saturated_samples)
        } else {
            String::new()
        }
    );
    if spec.jitter.amplitude_s > 0.0 {
        println!(
            "latency {} us + {} jitter in [0, {}] us{}",
            spec.latency_s * 1e6,
            match spec.jitter.pattern {
                crate::sim::JitterPattern::Random => format!("random (seed {})", spec.jitter.seed),
                crate::sim::JitterPattern::Switching => "switching".into(),
            },
            spec.jitter.amplitude_s * 1e6,
            main.jitter_switching_hz
                .map_or(String::new(), |f| format!(" at {f:.2} Hz"))
        );
    }
    println!(
        "wrote {0}/trace.csv, {0}/metrics.json, {0}/positions.png, {0}/zoom.png, {0}/force.png",
        args.out.display()
    );
    Ok(ExitCode::SUCCESS)
}

/// `sim --table`: the paper's matrix and robustness set on `base`, to `table.md` and
/// `table.json`.
fn write_table(args: &SimArgs, base: &table::TableSpec, what: &str) -> anyhow::Result<ExitCode> {
    let started = std::time::Instant::now();
    let rows = table::run(base);
    let md = table::markdown(&rows);
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let text = format!(
        "# The paper's experiments, simulated\n\n{what}\n\
         The paper's rise time is read as m_settle_0.2, its near-steady load as l_settle_0.5.\n\n{md}"
    );
    std::fs::write(args.out.join("table.md"), &text)?;
    std::fs::write(
        args.out.join("table.json"),
        serde_json::to_string_pretty(&table::json(&rows))? + "\n",
    )?;
    println!("{text}");
    println!(
        "{} runs in {:.2} s; wrote {}/table.md and table.json",
        rows.len(),
        started.elapsed().as_secs_f64(),
        args.out.display()
    );
    Ok(ExitCode::SUCCESS)
}

/// `sim` of a machine file: every axis in one loop on the straight path.
fn run_machine_sim(args: &SimArgs, machine: MachineConfig) -> anyhow::Result<ExitCode> {
    let spec = MachineSpec {
        machine: machine.machine,
        latency_s: args.latency_us * 1e-6,
        duration_s: args.duration,
        stop: args.stop_at.map(|at_s| StopSpec {
            at_s,
            decel: machine.runtime.stop_decel,
        }),
    };
    if args.table {
        let p = &spec.machine.path;
        let names: Vec<&str> = spec.machine.axes.iter().map(|a| a.name.as_str()).collect();
        let header = format!(
            "Machine of {} axes ({}), one straight path {:?} -> {:?} m ({:.4} m), path v_max {} \
             m/s, a_max {} m/s^2, {} s records, latency {} us. Each case sets the law, mode and \
             plant of the flexible axes, the jerk and profile of the path; the figures are the \
             first flexible axis's, and the path error is the motors' largest distance from the \
             line. Load-reference rows use the jerk-continuous profile (Tm = {} ms).",
            names.len(),
            names.join(", "),
            p.start,
            p.target,
            p.length(),
            p.v_max,
            p.a_max,
            spec.duration_s,
            spec.latency_s * 1e6,
            p.smooth_ms,
        );
        return write_table(args, &table::TableSpec::Machine(spec), &header);
    }
    let main = simulate_machine(&spec)?;
    let compare = if args.no_compare {
        None
    } else {
        let mut other = spec.clone();
        for a in &mut other.machine.axes {
            if a.plant.is_flexible() {
                a.controller.law = match a.controller.law {
                    LawKind::Accfb => LawKind::Industrial,
                    LawKind::Industrial => LawKind::Accfb,
                };
            }
        }
        Some(simulate_machine(&other)?)
    };
    machine_output::write_machine_run(&args.out, &main, compare.as_ref())?;
    for (i, a) in spec.machine.axes.iter().enumerate() {
        let m = main.metrics(i);
        println!(
            "axis {}: {} {} / {} reference: m_settle_0.2 = {} s, l_settle_0.5 = {} s, e1_max = {} mm, u_max = {:.0} N{}",
            a.name,
            if a.plant.is_flexible() { "flexible" } else { "rigid" },
            a.controller.law.name(),
            a.mode.name(),
            fmt_opt(m.m_settle_0_2, 1.0),
            fmt_opt(m.l_settle_0_5, 1.0),
            fmt_opt(m.e1_max, 1e3),
            m.u_max.unwrap_or(f64::NAN),
            if main.saturated_samples[i] > 0 {
                format!(" ({} samples saturated)", main.saturated_samples[i])
            } else {
                String::new()
            }
        );
    }
    let e = main.path_error();
    println!(
        "path {:.4} m in {:.3} s: largest distance from the straight line {:.4} mm (motors, t = {:.3} s), {:.4} mm (loads, t = {:.3} s)",
        main.plan.length,
        main.plan.t_end,
        e.motor_max * 1e3,
        e.motor_at_t,
        e.load_max * 1e3,
        e.load_at_t
    );
    if let Some(stop) = spec.stop {
        let e = main.path_error_from(stop.at_s);
        println!(
            "stop along the path at t = {} s ({} m/s^2): during it the motors stay within {:.4} mm of the line, the loads within {:.4} mm",
            stop.at_s,
            stop.decel,
            e.motor_max * 1e3,
            e.load_max * 1e3
        );
    }
    println!(
        "wrote {0}/trace.csv, {0}/metrics.json, {0}/path.png and <axis>_positions.png, <axis>_zoom.png, <axis>_force.png per axis",
        args.out.display()
    );
    Ok(ExitCode::SUCCESS)
}

fn fmt_opt(v: Option<f64>, scale: f64) -> String {
    v.map_or("never".into(), |x| format!("{:.3}", x * scale))
}

/// Largest `--max-latency-us` of `flexaxis margin`: a second is a thousand samples of delay,
/// far beyond any loop this analyses (and the state of the delayed loop grows with it).
pub const MAX_MARGIN_LATENCY_US: f64 = 1e6;
/// Most `--stroke-points` of `flexaxis margin` (27 model-error scenarios each).
pub const MAX_STROKE_POINTS: usize = 1000;

fn run_margin(args: MarginArgs) -> anyhow::Result<ExitCode> {
    let machine = args.config.load_machine()?;
    if !(args.max_latency_us.is_finite()
        && args.max_latency_us > 0.0
        && args.max_latency_us <= MAX_MARGIN_LATENCY_US)
    {
        anyhow::bail!(
            "invalid --max-latency-us = {}: must be > 0 and at most {MAX_MARGIN_LATENCY_US} (one second)",
            args.max_latency_us
        );
    }
    if !(1..=MAX_STROKE_POINTS).contains(&args.stroke_points) {
        anyhow::bail!(
            "invalid --stroke-points = {}: must be in 1 ..= {MAX_STROKE_POINTS}",
            args.stroke_points
        );
    }
    // Each flexible axis over the stiffness range it sees in the machine (for Eq. 3, the
    // stroke of the axis it follows).
    let m = &machine.machine;
    let analyses: Vec<AxisMargin> = m
        .axes
        .iter()
        .filter_map(|a| {
            let plant = a.stiffness_span_plant(m)?;
            let scenarios = margin::scenarios(&plant, args.stroke_points);
            let results = [LawKind::Accfb, LawKind::Industrial]
                .into_iter()
                .map(|law| {
                    let q = MarginQuery {
                        plant,
                        controller: a.controller,
                        sensors: a.sensors,
                        law,
                    };
                    margin::latency_limit(&q, &scenarios, args.max_latency_us * 1e-6)
                })
                .collect::<Vec<_>>();
            // The bound never exceeds the constant-delay margin: searched up to it.
            let jitter = args.jitter.then(|| {
                results
                    .iter()
                    .map(|r: &margin::LawMargin| {
                        let q = MarginQuery {
                            plant,
                            controller: a.controller,
                            sensors: a.sensors,
                            law: r.law,
                        };
                        let max = r.latency_limit_s.unwrap_or(0.0);
                        flexaxis_controller::jitter::jitter_limit(&q, &scenarios, max)
                    })
                    .collect()
            });
            Some(AxisMargin {
                axis: a,
                plant,
                scenarios: scenarios.len(),
                results,
                jitter,
            })
        })
        .collect();
    if analyses.is_empty() {
        anyhow::bail!("the machine has no flexible axis: nothing for the margin analysis");
    }
    let single = machine.single.is_some();
    let budgets = analyses
        .iter()
        .map(|a| {
            let margins_of = |law: LawKind| {
                let constant = a
                    .results
                    .iter()
                    .find(|r| r.law == law)
                    .and_then(|r| r.latency_limit_s);
                let jitter = a.jitter.as_ref().and_then(|js| {
                    js.iter()
                        .find(|j| j.law == law)
                        .and_then(|j| j.jitter_limit_s)
                });
                [constant, jitter]
            };
            flexaxis_controller::budget::from_margins_and_section(
                margins_of(LawKind::Accfb),
                margins_of(LawKind::Industrial),
                &machine.budget,
            )
            .with_context(|| format!("the jitter budget of axis `{}`", a.axis.name))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    if args.json {
        let one = |(a, b): (&AxisMargin, &ipc_types::budget::BudgetLimits)| {
            let laws: Vec<serde_json::Value> = a
                .results
                .iter()
                .map(|r| {
                    let mut v = serde_json::to_value(r).expect("a margin serialises");
                    if let (Some(js), Some(o)) = (&a.jitter, v.as_object_mut()) {
                        if let Some(j) = js.iter().find(|j| j.law == r.law) {
                            o.insert("jitter_limit_s".into(), serde_json::json!(j.jitter_limit_s));
                            o.insert(
                                "jitter_beyond_range".into(),
                                serde_json::json!(j.beyond_range),
                            );
                            o.insert(
                                "jitter_worst_scenario".into(),
                                serde_json::json!(j.worst_scenario),
                            );
                            o.insert("jitter_table".into(), serde_json::json!(j.table));
                        }
                        let (bound, which) = b.bound_of(r.law);
                        o.insert("budget_bound".into(), serde_json::json!(which));
                        o.insert("budget_margin_s".into(), serde_json::json!(bound));
                        o.insert(
                            "budget_max_us".into(),
                            serde_json::json!(b.for_law(r.law).max_ns as f64 * 1e-3),
                        );
                    }
                    v
                })
                .collect();
            serde_json::json!({
                "sensors": a.axis.sensors.model,
                "rate_hz": a.axis.controller.rate_hz,
                "scenarios": a.scenarios,
                "stiffness_range": [a.plant.min_stiffness_over_stroke(),
                    a.plant.stiffness(a.plant.stroke_min).max(a.plant.stiffness(a.plant.stroke_max))],
                "laws": laws,
            })
        };
        let v = if single {
            one((&analyses[0], &budgets[0]))
        } else {
            serde_json::Value::Object(
                [(
                    "axes".to_string(),
                    serde_json::Value::Object(
                        analyses
                            .iter()
                            .zip(&budgets)
                            .map(|(a, b)| (a.axis.name.clone(), one((a, b))))
                            .collect(),
                    ),
                )]
                .into_iter()
                .collect(),
            )
        };
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(ExitCode::SUCCESS);
    }
    for (a, b) in analyses.iter().zip(&budgets) {
        if !single {
            let k = |x: f64| a.plant.stiffness(x);
            println!(
                "Axis `{}`: k from {:.4e} to {:.4e} N/m over [{}, {}] m{}.",
                a.axis.name,
                k(a.plant.stroke_min),
                k(a.plant.stroke_max),
                a.plant.stroke_min,
                a.plant.stroke_max,
                match &a.axis.plant {
                    ipc_types::machine::AxisPlant::Flexible {
                        stiffness: ipc_types::machine::StiffnessLaw::Coupled { source, .. },
                        ..
                    } => format!(" of `{}` (Eq. 3)", m.axes[*source].name),
                    _ => " of its own load".to_string(),
                }
            );
        }
        print_margin(a, args.stroke_points);
        let bound = |law: LawKind| b.bound_of(law).1.name();
        if a.jitter.is_some() {
            println!(
                "Jitter budget{} (the smaller margin / safety factor {}): accfb {:.1} us ({}), industrial {:.1} us ({}).",
                if single { String::new() } else { format!(" of axis `{}`", a.axis.name) },
                machine.budget.safety_factor,
                b.accfb.max_ns as f64 * 1e-3,
                bound(LawKind::Accfb),
                b.industrial.max_ns as f64 * 1e-3,
                bound(LawKind::Industrial),
            );
        } else if !single {
            println!(
                "Jitter budget of axis `{}` from the constant-delay margin / safety factor {} alone (the run's also takes the jitter margin: see --jitter): accfb {:.1} us, industrial {:.1} us.",
                a.axis.name,
                machine.budget.safety_factor,
                b.accfb.max_ns as f64 * 1e-3,
                b.industrial.max_ns as f64 * 1e-3
            );
        }
        if !single {
            println!();
        }
    }
    // The rigid axes' PI loops: on their mass, over the mass errors.
    for a in &m.axes {
        if let ipc_types::machine::AxisPlant::Rigid(r) = &a.plant {
            let lm = margin::rigid_latency_limit(
                r,
                &a.controller,
                &a.sensors,
                args.max_latency_us * 1e-6,
            );
            let i = m.index_of(&a.name).expect("an axis of the machine");
            let b = flexaxis_controller::budget::resolve_axis(m, i, &machine.budget, 1)
                .with_context(|| format!("the jitter budget of axis `{}`", a.name))?;
            println!(
                "Axis `{}` (rigid, {} kg, industrial loop, mass x 0.75 / 1 / 1.25): stable up to a latency of {}{}; jitter budget {:.1} us ({} bound; no acceleration feedback).",
                a.name,
                r.mass,
                lm.latency_limit_s
                    .map_or("none (unstable at zero latency)".into(), |l| format!(
                        "{:.1} us{}",
                        l * 1e6,
                        if lm.beyond_range { " (or more)" } else { "" }
                    )),
                b.industrial_jitter_margin_s.map_or(String::new(), |j| format!(
                    ", every time-varying latency in [0, {:.1} us] (jitter margin)",
                    j * 1e6
                )),
                b.industrial.max_ns as f64 * 1e-3,
                b.industrial_bound.name(),
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// The margin analysis of one flexible axis.
struct AxisMargin<'a> {
    axis: &'a ipc_types::machine::AxisParams,
    /// The single-axis plant spanning its stiffness.
    plant: ipc_types::PlantParams,
    scenarios: usize,
    results: Vec<margin::LawMargin>,
    /// `--jitter`: the jitter margin of each law, in the order of `results`.
    jitter: Option<Vec<flexaxis_controller::jitter::JitterMargin>>,
}

fn print_margin(a: &AxisMargin, stroke_points: usize) {
    let results = &a.results;
    println!(
        "Sampled closed loop at {} Hz, {:?} sensors, {} scenarios ({} stroke points x masses +-25 % x stiffness +-15 %).",
        a.axis.controller.rate_hz,
        a.axis.sensors.model,
        a.scenarios,
        stroke_points
    );
    for r in results {
        match r.latency_limit_s {
            Some(l) => println!(
                "  {:<10} stable for every scenario up to a latency of {:.1} us (worst scenario: {})",
                r.law.name(),
                l * 1e6,
                r.worst_scenario
            ),
            None => println!(
                "  {:<10} UNSTABLE already at zero latency (worst scenario: {})",
                r.law.name(),
                r.worst_scenario
            ),
        }
        let Some(j) = a
            .jitter
            .as_ref()
            .and_then(|js| js.iter().find(|j| j.law == r.law))
        else {
            continue;
        };
        match (j.jitter_limit_s, r.latency_limit_s) {
            (Some(jl), Some(l)) => println!(
                "  {:<10} proven stable for every time-varying latency in [0, J] up to J = {:.1} us ({:.2} x the constant-delay margin; worst scenario: {})",
                "",
                jl * 1e6,
                jl / l,
                j.worst_scenario
            ),
            _ => println!("  {:<10} no jitter margin (unstable at zero latency)", ""),
        }
    }
    println!("\nWorst-case spectral radius against latency:");
    println!(
        "| latency [us] | {} |",
        results
            .iter()
            .map(|r| r.law.name())
            .collect::<Vec<_>>()
            .join(" | ")
    );
    println!("|---|{}", "---|".repeat(results.len()));
    let rows = results.iter().map(|r| r.table.len()).min().unwrap_or(0);
    let stride = (rows / 20).max(1);
    for i in (0..rows).step_by(stride) {
        let lat = results[0].table[i].0;
        let cells: Vec<String> = results
            .iter()
            .map(|r| format!("{:.5}", r.table[i].1))
            .collect();
        println!("| {:.0} | {} |", lat * 1e6, cells.join(" | "));
    }
}

fn run_runtime(args: RunArgs) -> anyhow::Result<ExitCode> {
    let path = match (&args.launch, &args.overrides.config) {
        (Some(_), Some(_)) => {
            anyhow::bail!("give the launch file either as LAUNCH.toml or as --config, not both")
        }
        (Some(p), None) | (None, Some(p)) => Some(p.as_path()),
        (None, None) => None,
    };
    let file = match crate::run::load_launch(path)? {
        LaunchFile::Single(cfg) => LaunchFile::Single(args.overrides.apply(cfg)?),
        LaunchFile::Machine(mut f) => {
            args.overrides.apply_to_machine(&mut f)?;
            f.resolve().context("configuration refused")?;
            LaunchFile::Machine(f)
        }
    };
    let zenoh = crate::run::zenoh_section(path, args.zenoh)?;
    let out = args.out.clone().unwrap_or_else(crate::run::default_out_dir);
    let (cfg, timing) = if args.timing == crate::faults::host::TimingMode::Strict {
        (file, None)
    } else {
        let (profile, widened) = crate::faults::host::choose_for_launch(args.timing, &file)?;
        tracing::info!(profile = %profile.describe(), "timing profile");
        (widened, Some(profile))
    };
    let faults = match &args.faults {
        Some(p) => Some(
            ipc_types::faults::Scenario::load(p)
                .with_context(|| format!("fault scenario {}", p.display()))?,
        ),
        None => None,
    };
    let outcome = crate::run::run_with_faults(
        crate::run::RunRequest {
            config: cfg,
            cycles: args.cycles,
            duration: args.duration,
            out,
            // SAFETY: isatty has no preconditions.
            status_line: !args.quiet && unsafe { libc::isatty(2) } == 1,
            exe: std::env::current_exe().context("locating the flexaxis executable")?,
            timing,
            resume_after_stop: args.resume_after_stop,
            io: crate::run::IoChoice {
                backend: args.backend.map(Into::into),
                interface: args.interface.clone(),
                virtual_drive: args.virtual_drive,
            },
            zenoh,
        },
        faults,
    )?;
    Ok(outcome.exit_code())
}
