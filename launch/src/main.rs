//! `flexaxis`: one command-line program for the offline simulator, the stability margins and the
//! real-time runtime.

use clap::Parser;

fn main() -> std::process::ExitCode {
    let cli = flexaxis::cli::Cli::parse();
    match flexaxis::cli::run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::from(2)
        }
    }
}
