//! The sim process (same as `quadctl process sim`).
fn main() -> std::process::ExitCode {
    services::process::main_as("sim")
}
