//! The logger process (same as `quadctl process logger`).
fn main() -> std::process::ExitCode {
    services::process::main_as("logger")
}
