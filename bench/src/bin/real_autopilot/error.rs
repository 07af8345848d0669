//! Why the harness stopped: bad arguments (exit 2), a flight that could not
//! be flown (exit 1), or an interrupt (exit 130).

#[derive(Debug)]
pub enum HarnessError {
    /// Bad arguments or files: exit 2.
    Usage(String),
    /// The flight could not be flown: exit 1.
    Harness(String),
    /// Ctrl-C / SIGTERM: exit 130.
    Interrupted,
}

impl std::fmt::Display for HarnessError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            HarnessError::Usage(s) | HarnessError::Harness(s) => f.write_str(s),
            HarnessError::Interrupted => f.write_str("interrupted"),
        }
    }
}
