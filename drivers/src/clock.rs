//! The daemon's one clock, CLOCK_MONOTONIC nanoseconds, and the conversion of kernel
//! CLOCK_REALTIME receive timestamps to it.
//!
//! SocketCAN's software receive timestamps (`SO_TIMESTAMPNS`) are CLOCK_REALTIME, which NTP
//! may step. They are converted at the driver edge by subtracting the realtime − monotonic
//! offset, measured when the socket is opened and re-measured every
//! [`RealtimeToMonotonic::REMEASURE_NS`] so a clock step is followed within that time.

/// CLOCK_MONOTONIC now, nanoseconds.
pub fn monotonic_ns() -> u64 {
    clock_ns(libc::CLOCK_MONOTONIC)
}

/// CLOCK_REALTIME now, nanoseconds since the Unix epoch.
pub fn realtime_ns() -> u64 {
    clock_ns(libc::CLOCK_REALTIME)
}

fn clock_ns(clock: libc::clockid_t) -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `ts` is a valid, writable timespec; both clocks exist on every Linux.
    let rc = unsafe { libc::clock_gettime(clock, &mut ts) };
    assert_eq!(rc, 0, "clock_gettime({clock}) failed");
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Converts CLOCK_REALTIME timestamps to CLOCK_MONOTONIC.
#[derive(Debug, Clone)]
pub struct RealtimeToMonotonic {
    /// realtime − monotonic, ns.
    offset_ns: i128,
    /// Monotonic time of the last measurement.
    measured_at_ns: u64,
    /// The last instant converted: the converted instants never go back.
    last_ns: u64,
}

impl RealtimeToMonotonic {
    /// How often the offset is re-measured, ns.
    pub const REMEASURE_NS: u64 = 1_000_000_000;

    /// Measures the current offset.
    pub fn new() -> Self {
        let (offset_ns, measured_at_ns) = Self::measure();
        Self { offset_ns, measured_at_ns, last_ns: 0 }
    }

    /// The offset as the midpoint of the tightest of a few monotonic–realtime–monotonic
    /// sandwiches, so a preemption between the two reads does not bias it.
    fn measure() -> (i128, u64) {
        let mut best: Option<(u64, i128, u64)> = None;
        for _ in 0..5 {
            let m0 = monotonic_ns();
            let r = realtime_ns();
            let m1 = monotonic_ns();
            let width = m1 - m0;
            let offset = i128::from(r) - i128::from(m0 + width / 2);
            if best.is_none_or(|(w, _, _)| width < w) {
                best = Some((width, offset, m1));
            }
        }
        let (_, offset, at) = best.expect("five measurements were taken");
        (offset, at)
    }

    /// Measures the offset now (a socket reopened after a fault), the converted instants
    /// still never going back.
    pub fn remeasure(&mut self) {
        (self.offset_ns, self.measured_at_ns) = Self::measure();
    }

    /// realtime − monotonic (ns) as last measured: what `ecoself record --from-candump` needs
    /// of the machine that logged (two plain clock reads can be a preemption apart).
    pub fn offset_ns(&self) -> i128 {
        self.offset_ns
    }

    /// Converts a CLOCK_REALTIME instant (ns since the epoch) to CLOCK_MONOTONIC ns,
    /// re-measuring the offset when it is older than [`Self::REMEASURE_NS`]. The instants
    /// come in the kernel's receive order, so the result never goes back: a re-measured
    /// offset moves by microseconds (more when the realtime clock is slewed or stepped), and
    /// two frames a few microseconds apart on either side of it came out in the wrong order
    /// (twice in 11,078 CAN frames of a recording made in the test VM, which its readers
    /// then refused as time going backwards).
    pub fn to_monotonic(&mut self, realtime_ns: u64) -> u64 {
        if monotonic_ns().saturating_sub(self.measured_at_ns) > Self::REMEASURE_NS {
            self.remeasure();
        }
        let converted = (i128::from(realtime_ns) - self.offset_ns).max(0) as u64;
        self.last_ns = self.last_ns.max(converted);
        self.last_ns
    }
}

impl Default for RealtimeToMonotonic {
    fn default() -> Self {
        Self::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn converts_realtime_now_to_monotonic_now() {
        let mut conv = RealtimeToMonotonic::new();
        let before = monotonic_ns();
        let converted = conv.to_monotonic(realtime_ns());
        let after = monotonic_ns();
        // Allow 1 ms for scheduling between the reads.
        assert!(
            converted + 1_000_000 >= before && converted <= after + 1_000_000,
            "{before} <= {converted} <= {after}"
        );
    }

    #[test]
    fn a_re_measured_offset_does_not_turn_time_back() {
        let mut conv = RealtimeToMonotonic::new();
        let t = realtime_ns();
        let first = conv.to_monotonic(t);
        // The next measurement finds realtime 7 µs further ahead of monotonic.
        conv.offset_ns += 7_000;
        assert_eq!(conv.to_monotonic(t + 2_000), first, "held, not 5 µs back");
        assert_eq!(conv.to_monotonic(t + 10_000), first + 3_000, "and on from the new offset");
    }

    #[test]
    fn keeps_differences_between_timestamps() {
        let mut conv = RealtimeToMonotonic::new();
        let t = realtime_ns();
        let first = conv.to_monotonic(t);
        assert_eq!(conv.to_monotonic(t + 5_000) - first, 5_000);
    }
}
