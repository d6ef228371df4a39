//! A robot scenario a controller extends as it goes (closed loop): it holds the poses
//! driven so far, and the arm rests at the last one until the next is pushed. For every
//! instant before the last pose's departure it gives what the [`RobotScenario`] of the same
//! poses gives, so the encoder and camera publishers evaluating it on their own threads
//! agree while the controller decides where to go next.

use std::sync::{Arc, RwLock};

use rand::Rng;
use shm_types::{CalibrationNeeds, CameraDetections, NextPose};

use super::{RobotScenario, Scenario};

/// The scenario (see the module's documentation).
pub struct Driven {
    current: RwLock<Arc<RobotScenario>>,
    /// Pushes that came after the last pose's departure: the arm rested there another
    /// period before it moved (the pose repeated).
    late: RwLock<usize>,
}

impl Driven {
    /// Plays `first` (a scenario of the first pose, with whatever noise and imperfections
    /// the poses pushed after it are to have), the arm resting at its last pose until the
    /// next is pushed.
    pub fn new(first: RobotScenario) -> Self {
        Self { current: RwLock::new(Arc::new(first)), late: RwLock::new(0) }
    }

    /// The scenario of the poses so far.
    pub fn scenario(&self) -> Arc<RobotScenario> {
        self.current.read().expect("not poisoned").clone()
    }

    /// When the arm leaves the last pose pushed (monotonic ns), if the next comes in time.
    pub fn departure_ns(&self) -> u64 {
        self.scenario().end_ns()
    }

    /// Drives to `q` next, at the last pose's departure. A push at `now_ns` after it would
    /// rewrite the past the publishers have already played (the arm resting there), so the
    /// arm rests at the last pose as many more periods as it takes ([`Driven::late`]).
    pub fn push(&self, q: Vec<f64>, now_ns: u64) {
        let mut current = self.current.write().expect("not poisoned");
        let mut next = RobotScenario::clone(&current);
        let last = next.poses().last().expect("a pose").clone();
        while next.end_ns() <= now_ns {
            next = next.then(last.clone());
            *self.late.write().expect("not poisoned") += 1;
        }
        *current = Arc::new(next.then(q));
    }

    /// Periods the arm rested longer than asked because a push came late.
    pub fn late(&self) -> usize {
        *self.late.read().expect("not poisoned")
    }
}

impl Scenario for Driven {
    fn joints(&self) -> usize {
        self.scenario().joints()
    }
    fn cameras(&self) -> Vec<(u32, u32)> {
        self.scenario().cameras()
    }
    fn joints_at(&self, t_ns: u64, q: &mut [f64]) {
        self.scenario().joints_at(t_ns, q)
    }
    fn detections_at(&self, t_ns: u64, camera: usize, out: &mut CameraDetections) {
        self.scenario().detections_at(t_ns, camera, out)
    }
    fn stamp_ns(&self, t_ns: u64) -> u64 {
        self.scenario().stamp_ns(t_ns)
    }
    fn dropped(&self, t_ns: u64, camera: usize) -> bool {
        self.scenario().dropped(t_ns, camera)
    }
}

/// What a controller following `ecoself/needs` drives to next, with the kind of pose named:
/// home, an arc's pose or a proposed one as named; anywhere, and when nothing is named (the
/// daemon calibrating now), a pose drawn uniformly within `ranges`.
pub fn pose_for(
    needs: &CalibrationNeeds,
    home: &[f64],
    ranges: &[(f64, f64)],
    rng: &mut impl Rng,
) -> (Vec<f64>, Option<NextPose>) {
    let kind = NextPose::from_code(needs.next_kind);
    let q = match kind {
        Some(NextPose::Home) => home.to_vec(),
        Some(NextPose::Arc | NextPose::Proposed) => needs.next_q[..home.len()].to_vec(),
        _ => ranges.iter().map(|&(lo, hi)| rng.gen_range(lo..hi)).collect(),
    };
    (q, kind)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::imperfections::Imperfections;
    use crate::publish::Timing;
    use crate::sampling::{Noise, Rig};

    const MS: u64 = 1_000_000;

    #[test]
    fn plays_what_the_scenario_of_all_its_poses_plays_and_rests_longer_when_pushed_late() {
        let rig = Rig::nico_stereo(Noise::realistic());
        let timing = Timing { rest_ns: 300 * MS, move_ns: 200 * MS };
        let poses = [vec![0.0; 4], vec![0.2, 0.0, 0.0, 0.0], vec![0.2, -0.3, 0.1, 0.0]];
        let start = 1_000 * MS;
        // With every imperfection and shared rest noise: pushed poses keep them.
        let imperfect =
            |s: RobotScenario| s.with_imperfections(Imperfections::realistic()).with_rest_noise(0.8);
        let d = Driven::new(imperfect(RobotScenario::new(&rig, vec![poses[0].clone()], timing, start, 7)));
        let (mut a, mut b) = (vec![0.0; 4], vec![0.0; 4]);
        // Before its departure the arm rests at the last pose pushed.
        d.joints_at(d.departure_ns() + 100 * MS, &mut a);
        assert_eq!(a, poses[0]);
        for q in &poses[1..] {
            d.push(q.clone(), d.departure_ns() - MS);
        }
        assert_eq!(d.late(), 0);
        let all = imperfect(RobotScenario::new(&rig, poses.to_vec(), timing, start, 7));
        for t in (start..all.end_ns()).step_by(7 * MS as usize) {
            d.joints_at(t, &mut a);
            all.joints_at(t, &mut b);
            assert_eq!(a, b, "at {t}");
            for camera in 0..2 {
                let (mut x, mut y) = (CameraDetections::new(0, 0, t), CameraDetections::new(0, 0, t));
                d.detections_at(t, camera, &mut x);
                all.detections_at(t, camera, &mut y);
                let seen = |d: &CameraDetections| {
                    d.markers[..d.n_markers as usize].iter().map(|m| (m.u, m.v)).collect::<Vec<_>>()
                };
                assert_eq!(seen(&x), seen(&y), "camera {camera} at {t}");
            }
        }
        // Pushed 1.2 periods after the departure: the arm rests two more periods, then moves.
        let departed = d.departure_ns();
        d.push(vec![0.0, 0.3, 0.0, 0.0], departed + 600 * MS);
        assert_eq!(d.late(), 2);
        d.joints_at(departed + 900 * MS, &mut a);
        assert_eq!(a, poses[2], "still resting when pushed");
        d.joints_at(d.departure_ns() - MS, &mut a);
        assert_eq!(a, vec![0.0, 0.3, 0.0, 0.0]);
    }
}
