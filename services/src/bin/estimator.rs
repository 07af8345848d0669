//! The estimator process (same as `quadctl process estimator`).
fn main() -> std::process::ExitCode {
    flight_processes::main_as("estimator")
}
