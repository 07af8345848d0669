//! The sim process (same as `quadctl process sim`).
fn main() -> std::process::ExitCode {
    flight_processes::main_as("sim")
}
