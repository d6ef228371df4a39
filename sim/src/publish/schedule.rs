//! Fixed-rate ticks on CLOCK_MONOTONIC, without drift: tick k is due at `start + k·period`.

use std::time::Duration;

use drivers::clock::monotonic_ns;

/// A fixed-rate schedule.
pub struct Schedule {
    start_ns: u64,
    period_ns: u64,
    next: u64,
    ticks: Option<u64>,
}

impl Schedule {
    /// `rate_hz` ticks per second starting now, `ticks` of them (`None`: forever).
    pub fn new(rate_hz: f64, ticks: Option<u64>) -> Self {
        assert!(rate_hz.is_finite() && rate_hz > 0.0, "rate must be positive, got {rate_hz}");
        Self { start_ns: monotonic_ns(), period_ns: (1e9 / rate_hz).round() as u64, next: 0, ticks }
    }

    /// Due time of tick 0, CLOCK_MONOTONIC ns.
    pub fn start_ns(&self) -> u64 {
        self.start_ns
    }

    /// Time between ticks, ns.
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// Sleeps until the next tick is due and returns its due time (`None` when all ticks are
    /// done). A late caller gets the missed ticks at once, so the stream keeps its rate.
    pub fn wait(&mut self) -> Option<u64> {
        if self.ticks.is_some_and(|n| self.next >= n) {
            return None;
        }
        let due = self.start_ns + self.next * self.period_ns;
        self.next += 1;
        let now = monotonic_ns();
        if due > now {
            std::thread::sleep(Duration::from_nanos(due - now));
        }
        Some(due)
    }
}
