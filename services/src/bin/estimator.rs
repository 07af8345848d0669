//! The estimator process (same as `quadctl process estimator`).
fn main() -> std::process::ExitCode {
    services::process::main_as("estimator")
}
