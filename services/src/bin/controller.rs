//! The controller process (same as `quadctl process controller`).
fn main() -> std::process::ExitCode {
    services::process::main_as("controller")
}
