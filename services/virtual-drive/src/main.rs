//! `flexaxis-virtual-drive --interface IF --config RUN.toml [--run-dir DIR]`: the run's
//! EtherCAT devices on a raw socket until SIGTERM or SIGINT (exit 0), then
//! `DIR/virtual_drive_summary.json`. The work is in [`flexaxis_virtual_drive::process`].

use clap::Parser;

fn main() -> std::process::ExitCode {
    let args = flexaxis_virtual_drive::process::Args::parse();
    match flexaxis_virtual_drive::process::run(&args) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("flexaxis-virtual-drive: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
