//! The side each joint approached its reading from, as the encoder stream shows it: the
//! sign of the joint's last motion (`calib::kinematics::Approach`: +1, −1, 0 unknown), what
//! a model with backlash needs per sample (`Chain::backlash`). Inferred from the order of
//! the samples instead (`calib::samples::approach_from_order`), it is wrong after every pose
//! the cameras missed and across a restart; the encoders see every motion.
//!
//! A motion counts once the reading has gone `reversal_rad` past the last extreme against
//! the current side (hysteresis), so encoder noise at rest never flips a side. The side of
//! a joint at an instant is that of the last reversal detected at or before it, so a sample
//! formed after the arm has moved on still gets the side it rested on.

use std::collections::VecDeque;

/// One joint's side and the reversals still needed.
#[derive(Clone, Debug, Default)]
struct Joint {
    /// The furthest reading in the direction of `side` since it was taken (or the first
    /// reading, while the side is unknown).
    extreme: Option<f64>,
    side: i8,
    /// (time, side from then on), time-ordered.
    reversals: VecDeque<(u64, i8)>,
    /// The side before the first kept reversal.
    before: i8,
}

impl Joint {
    fn add(&mut self, time_ns: u64, q: f64, reversal_rad: f64) {
        let Some(extreme) = self.extreme else {
            self.extreme = Some(q);
            return;
        };
        let moved = q - extreme;
        if f64::from(self.side) * moved > 0.0 {
            self.extreme = Some(q);
        } else if moved.abs() >= reversal_rad {
            self.side = if moved > 0.0 { 1 } else { -1 };
            self.extreme = Some(q);
            self.reversals.push_back((time_ns, self.side));
        }
    }

    fn at(&self, time_ns: u64) -> i8 {
        let k = self.reversals.partition_point(|&(t, _)| t <= time_ns);
        if k == 0 {
            self.before
        } else {
            self.reversals[k - 1].1
        }
    }

    fn forget_before(&mut self, time_ns: u64) {
        while self.reversals.front().is_some_and(|&(t, _)| t < time_ns) {
            self.before = self.reversals.pop_front().expect("front exists").1;
        }
    }
}

/// The sides of every joint (see the module's documentation).
#[derive(Clone, Debug)]
pub struct Sides {
    joints: Vec<Joint>,
    reversal_rad: f64,
}

impl Sides {
    pub fn new(joints: usize, reversal_rad: f64) -> Self {
        Self { joints: vec![Joint::default(); joints], reversal_rad }
    }

    /// A reading of `joint` (in time order per joint).
    pub fn add(&mut self, joint: usize, time_ns: u64, q: f64) {
        if let Some(j) = self.joints.get_mut(joint) {
            j.add(time_ns, q, self.reversal_rad);
        }
    }

    /// Each joint's side at `time_ns` (0 before its first motion).
    pub fn at(&self, time_ns: u64) -> Vec<i8> {
        self.joints.iter().map(|j| j.at(time_ns)).collect()
    }

    /// Drops the reversals no instant at or after `time_ns` needs.
    pub fn forget_before(&mut self, time_ns: u64) {
        self.joints.iter_mut().for_each(|j| j.forget_before(time_ns));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    /// ±0.5 mrad of encoder noise at rest, alternating by millisecond `k`.
    fn noise(k: u64) -> f64 {
        if k.is_multiple_of(2) {
            5e-4
        } else {
            -5e-4
        }
    }

    /// Joint 0 moves up by 0.1 rad, rests with 0.5 mrad of noise, moves down, rests.
    fn stream() -> Vec<(u64, f64)> {
        let mut out = Vec::new();
        for k in 0..100 {
            out.push((k * MS, 0.001 * k as f64));
        }
        for k in 100..300 {
            out.push((k * MS, 0.1 + noise(k)));
        }
        for k in 300..350 {
            out.push((k * MS, 0.1 - 0.002 * (k - 299) as f64));
        }
        for k in 350..500 {
            out.push((k * MS, 0.0 + noise(k)));
        }
        out
    }

    #[test]
    fn a_side_is_the_last_motions_and_noise_at_rest_does_not_flip_it() {
        let mut s = Sides::new(2, 2e-3);
        for (t, q) in stream() {
            s.add(0, t, q);
            s.add(1, t, 0.3 + noise(t / MS));
        }
        // Before any motion past the hysteresis: unknown.
        assert_eq!(s.at(0), [0, 0]);
        // Resting after moving up, at any instant of the rest; joint 1 never moved.
        for t in [150, 200, 299] {
            assert_eq!(s.at(t * MS), [1, 0], "at {t} ms");
        }
        // The move down is seen once it passes 2 mrad below the extreme (0.1005 at most).
        assert_eq!(s.at(299 * MS), [1, 0]);
        assert_eq!(s.at(302 * MS), [-1, 0]);
        for t in [360, 450, 499] {
            assert_eq!(s.at(t * MS), [-1, 0], "at {t} ms");
        }
        // An instant of the first rest asked after the arm moved on keeps its side.
        assert_eq!(s.at(250 * MS), [1, 0]);
    }

    #[test]
    fn forgotten_reversals_leave_the_side_they_set() {
        let mut s = Sides::new(1, 2e-3);
        for (t, q) in stream() {
            s.add(0, t, q);
        }
        s.forget_before(400 * MS);
        assert_eq!(s.at(450 * MS), [-1]);
        assert_eq!(s.joints[0].reversals.len(), 0, "both reversals were before 400 ms");
        // Out-of-range joints are ignored.
        s.add(5, 0, 1.0);
    }
}
