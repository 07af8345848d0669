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
        // A full disk must not stop a flight process: the status is best
        // effort. Owner-only (0600): it names the link, the peers and the
        // counters of a flying vehicle.
        let written = owner_only_file(&tmp).and_then(|mut f| {
            use std::io::Write;
            f.write_all(text.as_bytes())
        });
        if written.is_ok() {
            let _ = std::fs::rename(&tmp, path);
        }
    }
}

/// Creates (or truncates) `path` for writing with mode 0600 (a new file;
/// an existing one keeps its mode, so a file made here stays owner-only).
pub fn owner_only_file(path: &Path) -> std::io::Result<std::fs::File> {
    use std::os::unix::fs::OpenOptionsExt;
    std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .mode(0o600)
        .open(path)
}

/// Reads a status file written by [`StatusFile`].
pub fn read_status(path: &Path) -> Option<serde_json::Value> {
    serde_json::from_str(&std::fs::read_to_string(path).ok()?).ok()
}

/// Logs `message` as an event of the process `role` ([`crate::logging`]:
/// start-up, warnings, events; never inside the 1 kHz cycle).
pub fn log(role: &str, message: &str) {
    tracing::info!(role, "{message}");
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    #[test]
    fn status_files_are_owner_only_and_read_back() {
        let dir = std::env::temp_dir().join(format!("quad-status-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("x.status.json");
        let mut f = StatusFile::new(Some(&path));
        f.write(1, &serde_json::json!({"role": "x", "n": 3}));
        let mode = std::fs::metadata(&path).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600, "{mode:o}");
        assert_eq!(read_status(&path).unwrap()["n"], 3);
        let _ = std::fs::remove_dir_all(dir);
    }
}
