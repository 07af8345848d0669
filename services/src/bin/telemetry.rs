//! The telemetry process (same as `quadctl process telemetry`).
fn main() -> std::process::ExitCode {
    flight_processes::main_as("telemetry")
}
