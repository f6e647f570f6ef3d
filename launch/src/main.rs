//! `flexaxis`: one command-line program for the offline simulator, the stability margins and the
//! real-time runtime.

fn main() -> std::process::ExitCode {
    flexaxis::cli::main()
}
