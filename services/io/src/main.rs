//! `flexaxis-io`: the I/O process (see `flexaxis_io::process`). Parses the common process
//! arguments and runs; nothing else lives here.

use flexaxis_rt::process::ProcessArgs;
use std::process::ExitCode;

fn main() -> ExitCode {
    match ProcessArgs::parse(std::env::args().skip(1)) {
        Ok(args) => flexaxis_io::process::run(args),
        Err(e) => {
            eprintln!(
                "flexaxis-io: {e}\nusage: flexaxis-io --config FILE --namespace NS --root DIR \
                 --run-dir DIR --epoch-ns T [--parent-pid P]"
            );
            ExitCode::from(2)
        }
    }
}
