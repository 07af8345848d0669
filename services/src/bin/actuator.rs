//! The actuator process (same as `quadctl process actuator`).
fn main() -> std::process::ExitCode {
    flight_processes::main_as("actuator")
}
