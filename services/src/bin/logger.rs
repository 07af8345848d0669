//! The logger process (same as `quadctl process logger`).
fn main() -> std::process::ExitCode {
    flight_processes::main_as("logger")
}
