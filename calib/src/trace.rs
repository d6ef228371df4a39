//! A joint's encoder trace: time-ordered readings `(t_ns, q_rad)`, read between readings by
//! linear interpolation. One definition for the daemon's aligner (the joints at a capture
//! time) and the latency estimate (the joints at a capture time shifted by a candidate
//! latency), so both see the same joint motion.

/// The two readings around an instant `t`: `a.0 < t ≤ b.0`, or `a == b` when `t` is the time
/// of the first reading.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Segment {
    pub a: (u64, f64),
    pub b: (u64, f64),
}

impl Segment {
    /// The reading at `t` (inside the segment): exact at a reading, linear in between.
    pub fn value(&self, t: u64) -> f64 {
        let ((ta, qa), (tb, qb)) = (self.a, self.b);
        if t >= tb {
            qb
        } else if t <= ta {
            qa
        } else {
            qa + (qb - qa) * (t - ta) as f64 / (tb - ta) as f64
        }
    }

    /// Speed over the segment (per ns); 0 for a single reading.
    pub fn slope_per_ns(&self) -> f64 {
        let ((ta, qa), (tb, qb)) = (self.a, self.b);
        if tb > ta {
            (qb - qa) / (tb - ta) as f64
        } else {
            0.0
        }
    }

    /// Time between the two readings (ns).
    pub fn gap_ns(&self) -> u64 {
        self.b.0 - self.a.0
    }
}

/// Where an instant falls in a trace.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Bracket {
    /// Before the first reading.
    Before,
    /// After the last reading (or the trace is empty).
    After,
    Within(Segment),
}

/// The readings of `trace` (time-ordered) around `t`.
pub fn bracket(trace: &[(u64, f64)], t: u64) -> Bracket {
    let after = trace.partition_point(|&(ti, _)| ti < t);
    if after == trace.len() {
        Bracket::After
    } else if after > 0 {
        Bracket::Within(Segment { a: trace[after - 1], b: trace[after] })
    } else if trace[0].0 == t {
        Bracket::Within(Segment { a: trace[0], b: trace[0] })
    } else {
        Bracket::Before
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn brackets_interpolate_and_report_the_edges() {
        let trace = [(10, 1.0), (20, 3.0), (40, 3.0)];
        assert_eq!(bracket(&trace, 5), Bracket::Before);
        assert_eq!(bracket(&trace, 41), Bracket::After);
        assert_eq!(bracket(&[], 0), Bracket::After);
        let Bracket::Within(first) = bracket(&trace, 10) else { panic!() };
        assert_eq!((first.value(10), first.slope_per_ns(), first.gap_ns()), (1.0, 0.0, 0));
        let Bracket::Within(s) = bracket(&trace, 15) else { panic!() };
        assert_eq!((s.value(15), s.slope_per_ns(), s.gap_ns()), (2.0, 0.2, 10));
        let Bracket::Within(s) = bracket(&trace, 20) else { panic!() };
        assert_eq!(s.value(20), 3.0, "exact at a reading");
        assert_eq!(s.a, (10, 1.0), "the segment ending at the reading");
    }
}
