//! `flexaxis-controller`: the 1 kHz controller process (see `flexaxis_controller::process`).

fn main() -> std::process::ExitCode {
    match flexaxis_rt::process::ProcessArgs::parse(std::env::args().skip(1)) {
        Ok(args) => flexaxis_controller::process::run(args),
        Err(e) => {
            eprintln!("flexaxis-controller: {e}");
            std::process::ExitCode::from(2)
        }
    }
}
