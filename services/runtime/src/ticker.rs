//! Periodic loops on absolute deadlines, like embassy's `Ticker`: the k-th
//! tick is due at `start + k·period`, so a late wake-up does not shift every
//! later one (no drift). Sleeping uses `clock_nanosleep(TIMER_ABSTIME)`.

use ipc_types::monotonic_ns;

pub struct Ticker {
    period_ns: u64,
    next_ns: u64,
    /// Ticks skipped because the loop fell a whole period or more behind.
    pub missed: u64,
}

impl Ticker {
    pub fn new(period_ns: u64) -> Self {
        Self::starting_at(period_ns, monotonic_ns() + period_ns)
    }

    pub fn starting_at(period_ns: u64, first_ns: u64) -> Self {
        Self {
            period_ns: period_ns.max(1),
            next_ns: first_ns,
            missed: 0,
        }
    }

    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// When the next tick is due.
    pub fn next_ns(&self) -> u64 {
        self.next_ns
    }

    /// Sleeps until the next deadline and returns it. If the loop is more than
    /// a period late, the missed ticks are counted and skipped.
    pub fn wait(&mut self) -> u64 {
        let due = self.next_ns;
        sleep_until(due);
        self.advance(monotonic_ns());
        due
    }

    /// Moves to the next deadline after `now_ns` (counting skipped ticks).
    pub fn advance(&mut self, now_ns: u64) {
        self.next_ns += self.period_ns;
        if now_ns >= self.next_ns {
            let behind = (now_ns - self.next_ns) / self.period_ns + 1;
            self.missed += behind;
            self.next_ns += behind * self.period_ns;
        }
    }
}

/// Sleeps until `CLOCK_MONOTONIC` reaches `deadline_ns` (returns early on a signal).
pub fn sleep_until(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: a valid timespec; the remainder pointer may be null with TIMER_ABSTIME.
    unsafe {
        libc::clock_nanosleep(
            libc::CLOCK_MONOTONIC,
            libc::TIMER_ABSTIME,
            &ts,
            core::ptr::null_mut(),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deadlines_are_absolute() {
        let mut t = Ticker::starting_at(1_000, 10_000);
        t.advance(10_500);
        assert_eq!(t.next_ns(), 11_000);
        // woke 3.5 periods late: three ticks skipped, schedule stays on the grid
        t.advance(14_500);
        assert_eq!(t.next_ns(), 15_000);
        assert_eq!(t.missed, 3);
    }

    #[test]
    fn wait_sleeps_to_the_deadline() {
        let mut t = Ticker::new(2_000_000);
        let due = t.wait();
        assert!(monotonic_ns() >= due);
        let due2 = t.wait();
        // The next deadline on the grid: one period later, or a whole
        // number of them when a late wake-up (a stall) skipped some.
        assert!(
            due2 > due && (due2 - due) % 2_000_000 == 0,
            "{due} → {due2}"
        );
        // (and the second wait may itself have woken late)
        assert!(t.missed >= (due2 - due) / 2_000_000 - 1);
    }
}
