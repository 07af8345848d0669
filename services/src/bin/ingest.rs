//! The ingest process (same as `quadctl process ingest`).
fn main() -> std::process::ExitCode {
    services::process::main_as("ingest")
}
