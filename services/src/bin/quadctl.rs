//! `quadctl`: fly, replay, calibrate, identify (see `quadctl --help`).
fn main() -> std::process::ExitCode {
    services::cli::main()
}
