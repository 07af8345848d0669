//! What every process binary shares: its command line (`--config`, `--set`,
//! `--status-file`), configuration loading, and the status file the
//! supervisor and the tests read (JSON counters, rewritten at most once a
//! second, off the hot path).

use std::path::{Path, PathBuf};

use clap::Args;
use serde::Serialize;

use flight_settings::config::{Config, ConfigError};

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
    /// Estimator only: resume from this estimate (`t_us:q:bias:rate`, what
    /// the launcher hands a restarted estimator) instead of a cold start
    #[arg(long, value_name = "STATE", hide = true)]
    pub warm_start: Option<String>,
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
///
/// The file is written by a thread of its own at normal priority, on any
/// core: creating, writing and renaming a file can block in the file system
/// for milliseconds (a journal commit), and a stage at SCHED_FIFO on the
/// pipeline's core that did it inline read the IMU frame after its deadline
/// once a second or so (the latency report's "link late"). The stage thread
/// only serialises and hands the text over ([`maybe_write`](Self::maybe_write),
/// [`write_later`](Self::write_later): skipped while the previous one is
/// still being written); [`write`](Self::write) returns once the text is on
/// disk (start-up, exit).
pub struct StatusFile {
    path: Option<PathBuf>,
    last_write_ns: u64,
    writer: Option<StatusWriter>,
}

/// A text to write, and whether the writer says when it is done.
type StatusText = (String, bool);

struct StatusWriter {
    tx: Option<std::sync::mpsc::SyncSender<StatusText>>,
    done: std::sync::mpsc::Receiver<()>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl StatusFile {
    pub fn new(path: Option<&Path>) -> Self {
        let path = path.map(Path::to_path_buf);
        let writer = path.clone().and_then(|p| {
            let (tx, rx) = std::sync::mpsc::sync_channel::<StatusText>(1);
            let (done_tx, done) = std::sync::mpsc::channel();
            std::thread::Builder::new()
                .name("status-writer".into())
                .spawn(move || {
                    flight_runtime::rt::leave_real_time();
                    for (text, ack) in rx {
                        write_atomically(&p, &text);
                        if ack {
                            let _ = done_tx.send(());
                        }
                    }
                })
                .ok()
                .map(|thread| StatusWriter {
                    tx: Some(tx),
                    done,
                    thread: Some(thread),
                })
        });
        Self {
            path,
            last_write_ns: 0,
            writer,
        }
    }

    /// [`write_later`](Self::write_later) if a second has passed since the
    /// last write.
    pub fn maybe_write<T: Serialize>(&mut self, now_ns: u64, status: &T) {
        if self.due(now_ns) {
            self.write_later(now_ns, status);
        }
    }

    /// Whether [`maybe_write`](Self::maybe_write) would write now (a stage
    /// builds its status only then).
    pub fn due(&self, now_ns: u64) -> bool {
        now_ns.saturating_sub(self.last_write_ns) >= 1_000_000_000
    }

    /// Hands the status to the writer thread without waiting (skipped while
    /// the previous one is still being written).
    pub fn write_later<T: Serialize>(&mut self, now_ns: u64, status: &T) {
        self.last_write_ns = now_ns;
        let Some(text) = self.text(status) else {
            return;
        };
        match self.writer.as_ref().and_then(|w| w.tx.as_ref()) {
            Some(tx) => {
                let _ = tx.try_send((text, false));
            }
            None => self.write_here(&text),
        }
    }

    /// Writes now: returns once the text is on disk.
    pub fn write<T: Serialize>(&mut self, now_ns: u64, status: &T) {
        self.last_write_ns = now_ns;
        let Some(text) = self.text(status) else {
            return;
        };
        match &self.writer {
            Some(StatusWriter {
                tx: Some(tx), done, ..
            }) => {
                if tx.send((text, true)).is_ok() {
                    let _ = done.recv();
                }
            }
            _ => self.write_here(&text),
        }
    }

    fn text<T: Serialize>(&self, status: &T) -> Option<String> {
        self.path.as_ref()?;
        serde_json::to_string_pretty(status).ok()
    }

    fn write_here(&self, text: &str) {
        if let Some(p) = &self.path {
            write_atomically(p, text);
        }
    }
}

impl Drop for StatusFile {
    fn drop(&mut self) {
        if let Some(w) = &mut self.writer {
            drop(w.tx.take());
            if let Some(t) = w.thread.take() {
                let _ = t.join();
            }
        }
    }
}

/// `text` into `path` via a temporary file and rename. A full disk must not
/// stop a flight process: the status is best effort. Owner-only (0600): it
/// names the link, the peers and the counters of a flying vehicle.
fn write_atomically(path: &Path, text: &str) {
    let tmp = path.with_extension("json.tmp");
    let written = owner_only_file(&tmp).and_then(|mut f| {
        use std::io::Write;
        f.write_all(text.as_bytes())
    });
    if written.is_ok() {
        let _ = std::fs::rename(&tmp, path);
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

    #[test]
    fn a_status_handed_to_the_writer_is_on_disk_after_a_write_or_the_drop() {
        let dir = std::env::temp_dir().join(format!("quad-status-bg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("y.status.json");
        let mut f = StatusFile::new(Some(&path));
        for n in 0..50 {
            f.write_later(n, &serde_json::json!({ "n": n }));
        }
        // the final write comes after every pending one
        f.write(50, &serde_json::json!({ "n": 50 }));
        assert_eq!(read_status(&path).unwrap()["n"], 50);
        f.write_later(51, &serde_json::json!({ "n": 51 }));
        drop(f);
        assert_eq!(read_status(&path).unwrap()["n"], 51);
        let _ = std::fs::remove_dir_all(dir);
    }
}
