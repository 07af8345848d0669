//! Progress of the long commands (faults, compare, latency, calibration
//! recordings, …): on a terminal an `indicatif` bar on stderr with what
//! runs, elapsed time and an ETA; otherwise (CI, the journal, a pipe) one
//! plain line per step, so logs stay line-oriented. Lines other code prints
//! while a bar is shown go through [`line`], above the bar.

use std::io::IsTerminal;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// The bar on screen, so [`line`] can print above it.
static ACTIVE: Mutex<Option<ProgressBar>> = Mutex::new(None);

/// Whether progress is drawn as a bar: stderr is a terminal and `TERM` is
/// not `dumb`.
pub fn interactive() -> bool {
    std::io::stderr().is_terminal() && !std::env::var("TERM").is_ok_and(|t| t == "dumb")
}

/// Prints one line on stderr, above the bar if one is shown.
pub fn line(msg: &str) {
    let active = ACTIVE.lock().ok().and_then(|g| g.clone());
    match active {
        Some(bar) => bar.println(msg),
        None => eprintln!("{msg}"),
    }
}

/// `total` steps of one command.
pub struct Progress {
    what: String,
    total: u64,
    done: u64,
    step: String,
    start: Instant,
    bar: Option<ProgressBar>,
}

impl Progress {
    /// A bar (terminal) or plain lines (otherwise) for `what`.
    pub fn new(what: &str, total: usize) -> Self {
        Self::with_mode(what, total, interactive())
    }

    /// As [`Progress::new`], with the form chosen by the caller.
    pub fn with_mode(what: &str, total: usize, bar: bool) -> Self {
        let bar = bar.then(|| {
            let b = ProgressBar::with_draw_target(Some(total as u64), ProgressDrawTarget::stderr());
            let style = ProgressStyle::with_template(
                "{prefix} [{bar:30}] {pos}/{len} {msg} ({elapsed}, ETA {eta})",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> ");
            b.set_style(style);
            b.set_prefix(what.to_string());
            b.enable_steady_tick(Duration::from_millis(200));
            if let Ok(mut g) = ACTIVE.lock() {
                *g = Some(b.clone());
            }
            b
        });
        Self {
            what: what.to_string(),
            total: total as u64,
            done: 0,
            step: String::new(),
            start: Instant::now(),
            bar,
        }
    }

    /// Step `done + 1` of `total` starts: `name` says what runs.
    pub fn start(&mut self, name: &str) {
        self.step = name.to_string();
        match &self.bar {
            Some(b) => b.set_message(name.to_string()),
            None => eprintln!(
                "[{}] {}/{} {name} (elapsed {}{})",
                self.what,
                self.done + 1,
                self.total,
                fmt_s(self.start.elapsed()),
                self.eta()
                    .map_or(String::new(), |e| format!(", ETA {}", fmt_s(e)))
            ),
        }
    }

    /// The current step is done.
    pub fn finish_step(&mut self) {
        self.done += 1;
        if let Some(b) = &self.bar {
            b.inc(1);
        }
    }

    /// `n` of `total` done (a count, e.g. samples collected). The bar
    /// moves; plain mode prints nothing (the caller's own lines stay).
    pub fn set_position(&mut self, n: usize) {
        self.done = n as u64;
        if let Some(b) = &self.bar {
            b.set_position(n as u64);
        }
    }

    /// Whether a bar is drawn (else plain lines).
    pub fn is_bar(&self) -> bool {
        self.bar.is_some()
    }

    /// Remaining time from the mean step so far (None before the first).
    pub fn eta(&self) -> Option<Duration> {
        (self.done > 0).then(|| {
            self.start
                .elapsed()
                .mul_f64((self.total - self.done.min(self.total)) as f64 / self.done as f64)
        })
    }

    /// Clears the bar, or prints the closing plain line.
    pub fn finish(mut self) {
        self.close();
    }

    fn close(&mut self) {
        match self.bar.take() {
            Some(b) => {
                b.finish_and_clear();
                if let Ok(mut g) = ACTIVE.lock() {
                    *g = None;
                }
            }
            None if self.total > 0 => eprintln!(
                "[{}] {}/{} done in {}",
                self.what,
                self.done,
                self.total,
                fmt_s(self.start.elapsed())
            ),
            None => {}
        }
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        if let Some(b) = self.bar.take() {
            b.abandon();
            if let Ok(mut g) = ACTIVE.lock() {
                *g = None;
            }
        }
    }
}

fn fmt_s(d: Duration) -> String {
    let s = d.as_secs();
    if s >= 60 {
        format!("{}m{:02}s", s / 60, s % 60)
    } else {
        format!("{s}s")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eta_is_the_mean_step_times_what_is_left() {
        let mut p = Progress::with_mode("t", 4, false);
        assert!(p.eta().is_none());
        p.start("a");
        std::thread::sleep(Duration::from_millis(20));
        p.finish_step();
        let eta = p.eta().unwrap();
        // 1 of 4 done after ≥ 20 ms: ≥ 60 ms left
        assert!(eta >= Duration::from_millis(60), "{eta:?}");
        p.finish();
    }

    #[test]
    fn durations_print_in_minutes_past_one() {
        assert_eq!(fmt_s(Duration::from_secs(5)), "5s");
        assert_eq!(fmt_s(Duration::from_secs(125)), "2m05s");
    }
}
