//! Why a command or a process failed. Bad input (usage, a file's content, the
//! configuration) exits with 2, a failure of the running system with 1. The
//! cause travels as the error's source, so nothing is flattened into a string
//! at the process boundary; [`CliError::report`] prints the whole chain.

use std::error::Error as StdError;
use std::process::ExitCode;

use flight_report::recording::InputError;
use flight_settings::config::ConfigError;

/// Any error of the running system (iceoryx2, a link, a file, the OS).
pub type BoxError = Box<dyn StdError + Send + Sync + 'static>;

#[derive(Debug, thiserror::Error)]
pub enum CliError {
    #[error("{0}")]
    Usage(String),
    #[error(transparent)]
    Input(#[from] InputError),
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The running system failed; the cause is the source (or the message
    /// itself, for a failure the stack detected).
    #[error(transparent)]
    Runtime(BoxError),
}

/// What was being done when `cause` failed: displays `what`, the cause is the
/// source.
#[derive(Debug, thiserror::Error)]
#[error("{what}")]
pub struct Failed {
    what: String,
    #[source]
    cause: BoxError,
}

impl CliError {
    /// A failure of the running system, exit 1.
    pub fn runtime(e: impl Into<BoxError>) -> Self {
        CliError::Runtime(e.into())
    }

    /// A failure of the running system while doing `what` (a path, a link,
    /// a step), exit 1; `cause` stays the source.
    pub fn context(what: impl Into<String>, cause: impl Into<BoxError>) -> Self {
        CliError::runtime(Box::new(Failed {
            what: what.into(),
            cause: cause.into(),
        }))
    }

    pub fn exit_code(&self) -> ExitCode {
        match self {
            CliError::Runtime(_) => ExitCode::from(1),
            _ => ExitCode::from(2),
        }
    }

    /// The message and its causes, `what: cause: cause`. A cause whose text
    /// the message already shows (errors that print their source themselves)
    /// is not repeated.
    pub fn report(&self) -> String {
        let mut text = self.to_string();
        let mut source = self.source();
        while let Some(cause) = source {
            let line = cause.to_string();
            if !text.contains(&line) {
                text.push_str(": ");
                text.push_str(&line);
            }
            source = cause.source();
        }
        text
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cause_stays_the_source_and_is_reported_once() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "no such file");
        let e = CliError::context("truth log /x.csv", io);
        assert_eq!(e.to_string(), "truth log /x.csv");
        let source = e.source().expect("the cause is kept");
        assert_eq!(source.to_string(), "no such file");
        assert!(source.downcast_ref::<std::io::Error>().is_some());
        assert_eq!(e.report(), "truth log /x.csv: no such file");
        assert_eq!(e.exit_code(), ExitCode::from(1));
        // a message that already names its cause is not repeated
        let plain = CliError::runtime("fault campaign: targets missed");
        assert_eq!(plain.report(), "fault campaign: targets missed");
    }
}
