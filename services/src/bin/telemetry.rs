//! The telemetry process (same as `quadctl process telemetry`).
fn main() -> std::process::ExitCode {
    services::process::main_as("telemetry")
}
