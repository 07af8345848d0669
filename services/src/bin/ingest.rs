//! The ingest process (same as `quadctl process ingest`).
fn main() -> std::process::ExitCode {
    flight_processes::main_as("ingest")
}
