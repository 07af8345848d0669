//! The controller process (same as `quadctl process controller`).
fn main() -> std::process::ExitCode {
    flight_processes::main_as("controller")
}
