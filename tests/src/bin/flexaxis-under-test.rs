//! The `flexaxis` program built inside the test crate, so the multi-process tests can start the
//! runtime's processes (`flexaxis-under-test proc NAME ...`) from `CARGO_BIN_EXE_*`.

fn main() -> std::process::ExitCode {
    flexaxis::cli::main()
}
