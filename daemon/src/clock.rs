//! The wall clock, passed in rather than read, so that what the supervisor names after the
//! time (a refused state file set aside as `active.json.refused-20231114T221320Z`) is
//! deterministic under test.

/// A source of the current time.
pub trait Clock: Send {
    /// Seconds since the Unix epoch.
    fn unix_seconds(&self) -> u64;
}

/// The system's realtime clock.
pub struct SystemClock;

impl Clock for SystemClock {
    fn unix_seconds(&self) -> u64 {
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs())
    }
}
