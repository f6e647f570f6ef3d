//! `flexaxis-virtual-drive --interface IF --config RUN.toml [--run-dir DIR]`: the run's
//! EtherCAT devices on a raw socket until SIGTERM or SIGINT (exit 0), then
//! `DIR/virtual_drive_summary.json` (and its logs in `DIR/virtual-drive.log.jsonl` when `DIR`
//! is given). The work is in [`flexaxis_virtual_drive::process`].

use clap::Parser;

fn main() -> std::process::ExitCode {
    let args = flexaxis_virtual_drive::process::Args::parse();
    let _log = match flexaxis_logging::init("virtual-drive", args.run_dir.as_deref()) {
        Ok(guard) => guard,
        Err(e) => {
            eprintln!("flexaxis-virtual-drive: {e}");
            return std::process::ExitCode::from(2);
        }
    };
    match flexaxis_virtual_drive::process::run(&args) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
