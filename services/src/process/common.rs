//! What every process binary shares: its command line (`--config`, `--set`,
//! `--status-file`), configuration loading, and the status file the
//! supervisor and the tests read (JSON counters, rewritten at most once a
//! second, off the hot path).

use std::path::{Path, PathBuf};

use clap::Args;
use serde::Serialize;

use crate::config::{Config, ConfigError};

#[derive(Debug, Clone, Args)]
pub struct ProcessArgs {
    /// Configuration file [default: the built-in config/default.toml]
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override one key, e.g. --set controller.kind="pid" (repeatable)
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Write JSON counters here (about once a second and at exit)
    #[arg(long)]
    pub status_file: Option<PathBuf>,
}

impl ProcessArgs {
    pub fn load_config(&self) -> Result<Config, ConfigError> {
        let base = match &self.config {
            Some(p) => Config::load(p)?,
            None => Config::default_config(),
        };
        if self.overrides.is_empty() {
            Ok(base)
        } else {
            base.with_overrides(&self.overrides)
        }
    }
}

/// Writes a process's counters as JSON via a temporary file and rename, so a
/// reader never sees half a file.
pub struct StatusFile {
    path: Option<PathBuf>,
    last_write_ns: u64,
}

impl StatusFile {
    pub fn new(path: Option<&Path>) -> Self {
        Self {
            path: path.map(Path::to_path_buf),
            last_write_ns: 0,
        }
    }

    /// Writes if a second has passed since the last write.
    pub fn maybe_write<T: Serialize>(&mut self, now_ns: u64, status: &T) {
        if now_ns.saturating_sub(self.last_write_ns) >= 1_000_000_000 {
            self.write(now_ns, status);
        }
    }

    pub fn write<T: Serialize>(&mut self, now_ns: u64, status: &T) {
        self.last_write_ns = now_ns;
        let Some(path) = &self.path else { return };
        let Ok(text) = serde_json::to_string_pretty(status) else {
            return;
        };
        let tmp = path.with_extension("json.tmp");
        // A full disk must not stop a flight process: the status is best effort.
        if std::fs::write(&tmp, text).is_ok() {
            let _ = std::fs::rename(&tmp, path);
        }
    }
}

/// Reads a status file written by [`StatusFile`].
pub fn read_status(path: &Path) -> Option<serde_json::Value> {
    serde_json::from_str(&std::fs::read_to_string(path).ok()?).ok()
}

/// Prints `role: message` on stderr (process start-up, warnings, events:
/// never inside the 1 kHz cycle).
pub fn log(role: &str, message: &str) {
    eprintln!("[{role}] {message}");
}
