//! `flexaxis-io`: the I/O process (see `flexaxis_io::process`). Parses the common process
//! arguments, starts the logs (`RUN_DIR/io.log.jsonl`) and runs; nothing else lives here.

use flexaxis_rt::process::ProcessArgs;
use std::process::ExitCode;

fn main() -> ExitCode {
    let args = match ProcessArgs::parse(std::env::args().skip(1)) {
        Ok(args) => args,
        Err(e) => {
            eprintln!(
                "flexaxis-io: {e}\nusage: flexaxis-io --config FILE --namespace NS --root DIR \
                 --run-dir DIR --epoch-ns T [--parent-pid P]"
            );
            return ExitCode::from(2);
        }
    };
    let _log = match flexaxis_logging::init("io", Some(&args.run_dir)) {
        Ok(guard) => guard,
        Err(e) => {
            eprintln!("flexaxis-io: {e}");
            return ExitCode::from(2);
        }
    };
    flexaxis_io::process::run(args)
}
