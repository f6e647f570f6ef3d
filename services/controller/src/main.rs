//! `flexaxis-controller`: the 1 kHz controller process (see `flexaxis_controller::process`),
//! its logs in `RUN_DIR/controller.log.jsonl`.

fn main() -> std::process::ExitCode {
    let args = match flexaxis_rt::process::ProcessArgs::parse(std::env::args().skip(1)) {
        Ok(args) => args,
        Err(e) => {
            eprintln!("flexaxis-controller: {e}");
            return std::process::ExitCode::from(2);
        }
    };
    let _log = match flexaxis_logging::init("controller", Some(&args.run_dir)) {
        Ok(guard) => guard,
        Err(e) => {
            eprintln!("flexaxis-controller: {e}");
            return std::process::ExitCode::from(2);
        }
    };
    flexaxis_controller::process::run(args)
}
