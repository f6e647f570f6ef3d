//! `flexaxis-trajectory`: the trajectory / supervisor process (see
//! `flexaxis_trajectory::process`). Parses the common process arguments and runs it.

use std::process::ExitCode;

fn main() -> ExitCode {
    match flexaxis_rt::process::ProcessArgs::parse(std::env::args().skip(1)) {
        Ok(args) => flexaxis_trajectory::process::run(args),
        Err(e) => {
            eprintln!("flexaxis-trajectory: {e}");
            eprintln!(
                "usage: flexaxis-trajectory --config FILE --namespace NS --root DIR --run-dir DIR \
                 --epoch-ns T [--parent-pid P]"
            );
            ExitCode::from(2)
        }
    }
}
