//! The actuator process (same as `quadctl process actuator`).
fn main() -> std::process::ExitCode {
    services::process::main_as("actuator")
}
