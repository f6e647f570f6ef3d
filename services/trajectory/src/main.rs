//! `flexaxis-trajectory`: the trajectory / supervisor process (see
//! `flexaxis_trajectory::process`). Parses the common process arguments, starts the logs
//! (`RUN_DIR/trajectory.log.jsonl`) and runs it.

use std::process::ExitCode;

fn main() -> ExitCode {
    let args = match flexaxis_rt::process::ProcessArgs::parse(std::env::args().skip(1)) {
        Ok(args) => args,
        Err(e) => {
            eprintln!("flexaxis-trajectory: {e}");
            eprintln!(
                "usage: flexaxis-trajectory --config FILE --namespace NS --root DIR --run-dir DIR \
                 --epoch-ns T [--parent-pid P]"
            );
            return ExitCode::from(2);
        }
    };
    let _log = match flexaxis_logging::init("trajectory", Some(&args.run_dir)) {
        Ok(guard) => guard,
        Err(e) => {
            eprintln!("flexaxis-trajectory: {e}");
            return ExitCode::from(2);
        }
    };
    flexaxis_trajectory::process::run(args)
}
