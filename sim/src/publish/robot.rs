//! The simulated robot as a [`Scenario`]: the arm steps through a pose list (the paper's CPA
//! home and arcs, then random poses) over time, resting at each pose and moving quickly
//! between them; a tool can be gripped from a given pose on. Cameras see the true
//! end-effector projected with the rig's pixel noise and outliers, drawn deterministically
//! from the seed, the time and the camera, so separate publisher processes agree. The cameras
//! can stamp their frames off the true capture instant by a constant (`with_stamp_offset`),
//! the error a camera-to-encoder latency estimate has to find. With
//! [`RobotScenario::with_imperfections`] the arm has backlash and compliance, the marker sits
//! off the tool point and is a disc seen obliquely, and the cameras jitter their stamps and
//! drop frames (`docs/simulator.md`).

use calib::camera::Camera;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use shm_types::{CameraDetections, Marker};

use super::Scenario;
use crate::imperfections::{Approach, Imperfections};
use crate::robots::{angles, Robot};
use crate::sampling::{Noise, Rig};

/// Salts of the random streams the imperfections draw from, apart from the pixel noise's so
/// that switching them on leaves the pixel noise as it was.
const JITTER_SALT: u64 = 0x6A09_E667_F3BC_C908;
/// The pixel noise's stream, as it was before the imperfections (no salt).
const PIXEL_SALT: u64 = 0;
const DROP_SALT: u64 = 0xBB67_AE85_84CA_A73B;
/// Salt of the pixel error a pose's frames share ([`RobotScenario::with_rest_noise`]).
const REST_SALT: u64 = 0x3C6E_F372_FE94_F82B;

/// How long the arm rests at a pose and takes to move to the next one.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Timing {
    pub rest_ns: u64,
    pub move_ns: u64,
}

impl Timing {
    /// 60 ms at rest (a few camera frames with the joints still), 40 ms moving: the end-effector
    /// crosses its workspace at up to metres per second, thousands of px/s, so a stamp error
    /// of a millisecond shows as pixels (latency is observable).
    pub const BRISK: Timing = Timing { rest_ns: 60_000_000, move_ns: 40_000_000 };

    fn period(&self) -> u64 {
        self.rest_ns + self.move_ns
    }
}

/// The scenario.
#[derive(Clone)]
pub struct RobotScenario {
    robot: Robot,
    tooled: Option<(usize, Robot)>,
    cameras: Vec<Camera>,
    /// From pose `.0` on, camera `.1` is `.2` (knocked).
    moved: Option<(usize, usize, Camera)>,
    noise: Noise,
    /// Motor readings of each pose, in order.
    poses: Vec<Vec<f64>>,
    timing: Timing,
    start_ns: u64,
    seed: u64,
    /// Frame stamp minus true capture instant (ns).
    stamp_offset_ns: i64,
    imperfections: Imperfections,
    /// `imperfections` while the robot holds the tool: the compliance with the tool's mass
    /// ([`RobotScenario::with_tool_mass`]).
    tooled_imperfections: Imperfections,
    /// The mass of the tool held from the grip on (kg).
    tool_mass_kg: f64,
    /// Per pose, each joint's backlash side on arrival there (see [`Approach`]); empty
    /// without backlash.
    sides: Vec<Vec<f64>>,
    /// The share of a frame's pixel noise variance that the frames of one pose share
    /// ([`RobotScenario::with_rest_noise`]).
    rest_share: f64,
}

impl RobotScenario {
    /// Plays `poses` (motor readings) on `rig`'s robot and cameras from `start_ns` on.
    pub fn new(rig: &Rig, poses: Vec<Vec<f64>>, timing: Timing, start_ns: u64, seed: u64) -> Self {
        assert!(!poses.is_empty(), "a scenario needs a pose");
        Self {
            robot: rig.robot.clone(),
            tooled: None,
            cameras: rig.cameras.clone(),
            moved: None,
            noise: rig.noise,
            poses,
            timing,
            start_ns,
            seed,
            stamp_offset_ns: 0,
            imperfections: Imperfections::none(),
            tooled_imperfections: Imperfections::none(),
            tool_mass_kg: 0.0,
            sides: Vec::new(),
            rest_share: 0.0,
        }
    }

    /// The paper's protocol played over time: CPA home and arcs (`per_joint` poses per
    /// joint), `random` random poses, then `tool_poses` random poses holding a tool `tool`
    /// (mm, in the last frame), from `start_ns` on; the poses drawn from `seed`. Returns the
    /// scenario and the index of the first pose with the tool.
    pub fn grip_protocol(
        rig: &Rig,
        seed: u64,
        per_joint: usize,
        random: usize,
        tool_poses: usize,
        tool: nalgebra::Vector3<f64>,
        start_ns: u64,
    ) -> (Self, usize) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut poses: Vec<Vec<f64>> =
            rig.cpa(&mut rng, per_joint, false).samples.into_iter().map(|s| s.q).collect();
        poses.extend(rig.random(&mut rng, random).samples.into_iter().map(|s| s.q));
        let grip = poses.len();
        poses.extend(rig.random(&mut rng, tool_poses).samples.into_iter().map(|s| s.q));
        let s = Self::new(rig, poses, Timing::BRISK, start_ns, seed)
            .with_tool_from(grip, rig.robot.with_tool(tool));
        (s, grip)
    }

    /// The same poses at another pace.
    pub fn with_timing(mut self, timing: Timing) -> Self {
        self.timing = timing;
        self
    }

    /// The cameras stamp a frame captured at `t` with `t + offset_ns` (a pipeline stamping at
    /// readout, a camera clock offset): a camera-to-encoder latency of `offset_ns`.
    pub fn with_stamp_offset(mut self, offset_ns: i64) -> Self {
        self.stamp_offset_ns = offset_ns;
        self
    }

    /// The arm, marker and cameras have `imperfections`. Backlash sides follow the pose
    /// sequence: during the move to pose k and at rest there, a joint rests on the side its
    /// motion towards pose k pushed it to (or its earlier side when it does not move).
    pub fn with_imperfections(mut self, imperfections: Imperfections) -> Self {
        self.imperfections = imperfections;
        self.find_sides();
        self.weigh();
        self
    }

    /// A share `share` (0–1) of each frame's pixel noise variance is drawn once per pose and
    /// camera, the rest per frame, so each frame's error is as large as before but the
    /// frames of one rest agree: a real detector sees one marker in one light at a rest, and
    /// its error there is mostly the same from frame to frame (without this every frame's
    /// error is independent, and a rest's mean pixel √n times less noisy than a frame).
    pub fn with_rest_noise(mut self, share: f64) -> Self {
        assert!((0.0..=1.0).contains(&share), "a share of the variance: {share}");
        self.rest_share = share;
        self
    }

    /// The tool held from the grip on (`with_tool_from`) weighs `kg`: with compliance, the
    /// arm sags under it too.
    pub fn with_tool_mass(mut self, kg: f64) -> Self {
        self.tool_mass_kg = kg;
        self.weigh();
        self
    }

    /// The same scenario with `q` driven to after its last pose, everything else kept (a
    /// closed-loop controller's next pose, `super::Driven`).
    pub fn then(&self, q: Vec<f64>) -> Self {
        let mut next = self.clone();
        next.poses.push(q);
        next.find_sides();
        next
    }

    /// The backlash sides of every pose (see [`RobotScenario::with_imperfections`]).
    fn find_sides(&mut self) {
        let chain = &self.robot.chain;
        let mut approach = Approach::default();
        self.sides = match self.imperfections.backlash {
            Some(_) => self.poses.iter().map(|q| approach.visit(&angles(chain, q)).to_vec()).collect(),
            None => Vec::new(),
        };
    }

    fn weigh(&mut self) {
        let mut tooled = self.imperfections.clone();
        if let Some(c) = &mut tooled.compliance {
            c.tool_mass = self.tool_mass_kg;
        }
        self.tooled_imperfections = tooled;
    }

    /// The imperfections at `t_ns`: with the tool's mass once it is held.
    fn imperfections_at(&self, t_ns: u64) -> &Imperfections {
        match &self.tooled {
            Some((from, _)) if self.pose_at(t_ns).0 >= *from => &self.tooled_imperfections,
            _ => &self.imperfections,
        }
    }

    /// The robot holds `tooled` (e.g. `robot.with_tool(..)`) from pose `from` on.
    pub fn with_tool_from(mut self, from: usize, tooled: Robot) -> Self {
        self.tooled = Some((from, tooled));
        self
    }

    /// Camera `camera` is `moved` from pose `from` on (a camera knocked out of place): its
    /// detections are projections through `moved`, the daemon still believes the old pose.
    pub fn with_camera_moved_from(mut self, from: usize, camera: usize, moved: Camera) -> Self {
        self.moved = Some((from, camera, moved));
        self
    }

    /// Index of the pose the arm is at or moving to at `t_ns`, and whether it is at rest.
    pub fn pose_at(&self, t_ns: u64) -> (usize, bool) {
        let t = t_ns.saturating_sub(self.start_ns);
        let k = (t / self.timing.period()) as usize;
        if k >= self.poses.len() {
            return (self.poses.len() - 1, true);
        }
        (k, k == 0 || t % self.timing.period() >= self.timing.move_ns)
    }

    /// The poses samples taken at `times_ns` (in time order) show, each once: how many poses
    /// a stretch of samples holds (a pose whose frames were all lost or refused is not
    /// among them).
    pub fn poses_seen(&self, times_ns: impl IntoIterator<Item = u64>) -> Vec<usize> {
        let mut poses: Vec<usize> = times_ns.into_iter().map(|t| self.pose_at(t).0).collect();
        poses.dedup();
        poses
    }

    /// The poses' motor readings, in the order visited.
    pub fn poses(&self) -> &[Vec<f64>] {
        &self.poses
    }

    /// When the arm arrives at pose `k` (monotonic ns).
    pub fn arrival_ns(&self, k: usize) -> u64 {
        self.start_ns + k as u64 * self.timing.period() + if k == 0 { 0 } else { self.timing.move_ns }
    }

    /// When the last pose's rest ends.
    pub fn end_ns(&self) -> u64 {
        self.start_ns + self.poses.len() as u64 * self.timing.period()
    }

    fn robot_at(&self, t_ns: u64) -> &Robot {
        match &self.tooled {
            Some((from, tooled)) if self.pose_at(t_ns).0 >= *from => tooled,
            _ => &self.robot,
        }
    }

    fn camera_at(&self, t_ns: u64, camera: usize) -> &Camera {
        match &self.moved {
            Some((from, c, moved)) if *c == camera && self.pose_at(t_ns).0 >= *from => moved,
            _ => &self.cameras[camera],
        }
    }
}

impl Scenario for RobotScenario {
    fn joints(&self) -> usize {
        self.poses[0].len()
    }

    fn cameras(&self) -> Vec<(u32, u32)> {
        self.cameras.iter().map(|c| (c.width, c.height)).collect()
    }

    fn joints_at(&self, t_ns: u64, q: &mut [f64]) {
        let (k, resting) = self.pose_at(t_ns);
        if resting {
            q.copy_from_slice(&self.poses[k]);
            return;
        }
        let phase = (t_ns - self.start_ns) % self.timing.period();
        let s = phase as f64 / self.timing.move_ns as f64;
        let w = s * s * (3.0 - 2.0 * s);
        for ((q, a), b) in q.iter_mut().zip(&self.poses[k - 1]).zip(&self.poses[k]) {
            *q = a + (b - a) * w;
        }
    }

    /// Nothing for a dropped frame, so a caller that publishes every frame anyway (rather than
    /// skip those [`Scenario::dropped`] names) sees a frame in which nothing was detected.
    fn detections_at(&self, t_ns: u64, camera: usize, out: &mut CameraDetections) {
        if self.dropped(t_ns, camera) {
            return;
        }
        let mut q = vec![0.0; self.joints()];
        self.joints_at(t_ns, &mut q);
        let chain = &self.robot_at(t_ns).chain;
        let cam = self.camera_at(t_ns, camera);
        let imperfect = self.imperfections_at(t_ns);
        let x = if imperfect.changes_the_marker() {
            let angles = angles(chain, &q);
            let none = vec![0.0; angles.len()];
            let sides = self.sides.get(self.pose_at(t_ns).0).unwrap_or(&none);
            let (centre, normal) = imperfect.marker(chain, &angles, sides);
            imperfect.seen_from(&cam.centre(), &centre, normal)
        } else {
            chain.end_effector(&q)
        };
        let Some(p) = cam.project(&x).filter(|p| cam.in_image(p)) else { return };
        let mut rng = self.stream(PIXEL_SALT, t_ns, camera);
        let (mut u, mut v) = (p.x, p.y);
        if self.noise.pixel_px > 0.0 {
            let sigma = self.noise.pixel_px;
            let n = Normal::new(0.0, sigma * (1.0 - self.rest_share).sqrt()).expect("a sigma");
            u += n.sample(&mut rng);
            v += n.sample(&mut rng);
            if self.rest_share > 0.0 {
                let pose = self.pose_at(t_ns).0 as u64;
                let mut shared = self.stream(REST_SALT, pose.wrapping_mul(0xD1B5_4A32_D192_ED03), camera);
                let n = Normal::new(0.0, sigma * self.rest_share.sqrt()).expect("a sigma");
                u += n.sample(&mut shared);
                v += n.sample(&mut shared);
            }
        }
        if self.noise.outlier_rate > 0.0 && rng.gen_bool(self.noise.outlier_rate) {
            let b = self.noise.outlier_px;
            u += rng.gen_range(-b..b);
            v += rng.gen_range(-b..b);
        }
        let (w, h) = (f64::from(cam.width), f64::from(cam.height));
        out.push(Marker::new(0, u.clamp(0.0, w - 1.0), v.clamp(0.0, h - 1.0)));
    }

    /// The constant offset plus, with stamp errors, a Gaussian jitter drawn from the seed and
    /// the instant: one per capture instant, shared by the cameras (`stamp_ns` is asked per
    /// instant, not per camera: a common trigger stamped once).
    fn stamp_ns(&self, t_ns: u64) -> u64 {
        let jitter = match self.imperfections.stamps {
            Some(s) if s.jitter_ns > 0.0 => {
                let mut rng = self.stream(JITTER_SALT, t_ns, 0);
                Normal::new(0.0, s.jitter_ns).expect("positive sigma").sample(&mut rng).round() as i64
            }
            _ => 0,
        };
        t_ns.saturating_add_signed(self.stamp_offset_ns.saturating_add(jitter))
    }

    fn dropped(&self, t_ns: u64, camera: usize) -> bool {
        match self.imperfections.stamps {
            Some(s) if s.drop_rate > 0.0 => self.stream(DROP_SALT, t_ns, camera).gen_bool(s.drop_rate),
            _ => false,
        }
    }
}

impl RobotScenario {
    /// A random stream of this scenario's seed for the instant `t_ns` and `camera`, apart
    /// from the others by `salt`.
    fn stream(&self, salt: u64, t_ns: u64, camera: usize) -> ChaCha8Rng {
        ChaCha8Rng::seed_from_u64(self.seed ^ salt ^ t_ns.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ camera as u64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robots::tool_offset;

    fn rig() -> Rig {
        Rig::nico_stereo(Noise::none())
    }

    #[test]
    fn with_rest_noise_the_frames_of_a_rest_share_that_share_of_their_error() {
        let noisy = Rig::nico_stereo(Noise { pixel_px: 0.5, ..Noise::none() });
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let poses: Vec<Vec<f64>> = noisy.random(&mut rng, 300).samples.into_iter().map(|s| s.q).collect();
        let timing = Timing { rest_ns: 500_000_000, move_ns: 100_000_000 };
        let exact = RobotScenario::new(&rig(), poses.clone(), timing, 0, 9);
        for share in [0.0, 0.8] {
            let s = RobotScenario::new(&noisy, poses.clone(), timing, 0, 9).with_rest_noise(share);
            let (mut within, mut means, mut n) = (0.0, 0.0, 0.0);
            for k in 1..poses.len() {
                let errors: Vec<f64> = (0..10)
                    .filter_map(|f| {
                        let t = s.arrival_ns(k) + f * 40_000_000;
                        let (mut a, mut b) = (CameraDetections::new(0, 0, t), CameraDetections::new(0, 0, t));
                        s.detections_at(t, 0, &mut a);
                        exact.detections_at(t, 0, &mut b);
                        (a.n_markers == 1 && b.n_markers == 1).then(|| a.markers[0].u - b.markers[0].u)
                    })
                    .collect();
                if errors.len() == 10 {
                    let mean = errors.iter().sum::<f64>() / 10.0;
                    within += errors.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / 9.0;
                    means += mean * mean;
                    n += 1.0;
                }
            }
            let (within, means) = (within / n, means / n);
            let (w, m) = (0.25 * (1.0 - share), 0.25 * share + 0.25 * (1.0 - share) / 10.0);
            assert!((within / w - 1.0).abs() < 0.15, "share {share}: within {within} against {w}");
            assert!((means / m - 1.0).abs() < 0.25, "share {share}: means {means} against {m}");
        }
    }

    #[test]
    fn rests_at_each_pose_and_moves_between_them() {
        let r = rig();
        let poses = vec![r.robot.readings(&r.robot.home_angles()), r.robot.readings(&[0.3, 0.2, 0.1, 0.4])];
        let s = RobotScenario::new(&r, poses.clone(), Timing::BRISK, 1000, 1);
        let mut q = vec![0.0; 4];
        s.joints_at(1000, &mut q);
        assert_eq!(q, poses[0]);
        let mid = 1000 + Timing::BRISK.period() + Timing::BRISK.move_ns / 2;
        assert_eq!(s.pose_at(mid), (1, false));
        s.joints_at(mid, &mut q);
        for j in 0..4 {
            assert!((q[j] - 0.5 * (poses[0][j] + poses[1][j])).abs() < 1e-12);
        }
        s.joints_at(s.arrival_ns(1), &mut q);
        assert_eq!(q, poses[1]);
        assert_eq!(s.pose_at(s.end_ns() + 5), (1, true));
        // Three samples of pose 0, none of the move, two of pose 1: two poses seen.
        let times = [1000, 1001, 1002, s.arrival_ns(1), s.arrival_ns(1) + 1];
        assert_eq!(s.poses_seen(times), vec![0, 1]);
        assert_eq!(s.poses_seen([1000, s.arrival_ns(1)]), vec![0, 1]);
        assert!(s.poses_seen([]).is_empty());
    }

    #[test]
    fn detections_are_the_projected_end_effector_and_see_the_tool() {
        let r = rig();
        let home = r.robot.readings(&r.robot.home_angles());
        let tooled = r.robot.with_tool(tool_offset(100.0));
        let s = RobotScenario::new(&r, vec![home.clone(), home.clone()], Timing::BRISK, 0, 1)
            .with_tool_from(1, tooled.clone());
        let mut d = CameraDetections::new(0, 0, 0);
        s.detections_at(10, 0, &mut d);
        let want = r.cameras[0].project(&r.robot.chain.end_effector(&home)).unwrap();
        let m = d.markers().unwrap()[0];
        assert!((m.u - want.x).abs() < 1e-9 && (m.v - want.y).abs() < 1e-9);
        let mut d = CameraDetections::new(0, 1, 0);
        s.detections_at(s.arrival_ns(1), 0, &mut d);
        let want = r.cameras[0].project(&tooled.chain.end_effector(&home)).unwrap();
        assert!((d.markers().unwrap()[0].u - want.x).abs() < 1e-9);
    }

    #[test]
    fn cameras_stamp_with_the_configured_offset() {
        let r = rig();
        let home = r.robot.readings(&r.robot.home_angles());
        let s = RobotScenario::new(&r, vec![home], Timing::BRISK, 0, 1);
        assert_eq!(s.stamp_ns(1_000), 1_000);
        let late = s.with_stamp_offset(30_000_000);
        assert_eq!(late.stamp_ns(1_000), 30_001_000);
        assert_eq!(late.with_stamp_offset(-5_000).stamp_ns(1_000), 0, "saturates at 0");
    }

    #[test]
    fn dropped_frames_come_at_the_configured_rate() {
        use crate::imperfections::StampErrors;
        let r = rig();
        let home = r.robot.readings(&r.robot.home_angles());
        let stamps = StampErrors { jitter_ns: 0.0, drop_rate: 0.05 };
        let imperfect = Imperfections { stamps: Some(stamps), ..Imperfections::none() };
        let s = RobotScenario::new(&r, vec![home], Timing::BRISK, 0, 3).with_imperfections(imperfect);
        let n = 20_000u64;
        let mut dropped = 0;
        for k in 0..n / 2 {
            for camera in 0..2 {
                let t = k * 33_333_333;
                let mut d = CameraDetections::new(camera as u32, k, 0);
                s.detections_at(t, camera, &mut d);
                if s.dropped(t, camera) {
                    dropped += 1;
                    assert_eq!(d.n_markers, 0, "a dropped frame shows nothing");
                } else {
                    assert_eq!(d.n_markers, 1);
                }
            }
        }
        // Binomial: mean n·p = 1000, SD √(n·p·(1−p)) ≈ 30.8; ±5 SD.
        let sd = (n as f64 * 0.05 * 0.95).sqrt();
        assert!((dropped as f64 - 1000.0).abs() < 5.0 * sd, "{dropped} of {n} dropped");
        let perfect =
            RobotScenario::new(&r, vec![r.robot.readings(&r.robot.home_angles())], Timing::BRISK, 0, 3);
        assert!((0..1000).all(|k| !perfect.dropped(k * 1_000_000, 0)), "none drops none");
    }

    #[test]
    fn stamps_jitter_around_the_offset_with_the_configured_spread() {
        use crate::imperfections::StampErrors;
        let r = rig();
        let home = r.robot.readings(&r.robot.home_angles());
        let stamps = StampErrors { jitter_ns: 1.0e6, drop_rate: 0.0 };
        let imperfect = Imperfections { stamps: Some(stamps), ..Imperfections::none() };
        let s = RobotScenario::new(&r, vec![home], Timing::BRISK, 0, 3)
            .with_stamp_offset(5_000_000)
            .with_imperfections(imperfect);
        let t0 = 1_000_000_000u64;
        let errors: Vec<f64> = (0..4000u64)
            .map(|k| s.stamp_ns(t0 + k * 10_000_000) as f64 - (t0 + k * 10_000_000 + 5_000_000) as f64)
            .collect();
        let mean = errors.iter().sum::<f64>() / errors.len() as f64;
        let sd = (errors.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / (errors.len() - 1) as f64).sqrt();
        // Standard error of the mean 1e6/√4000 ≈ 16 µs; of the SD ≈ 11 µs.
        assert!(mean.abs() < 80_000.0, "mean {mean} ns");
        assert!((sd - 1.0e6).abs() < 60_000.0, "SD {sd} ns");
        assert_eq!(s.stamp_ns(t0), s.stamp_ns(t0), "deterministic in the instant");
    }

    #[test]
    fn the_streamed_marker_has_the_batch_rigs_imperfections() {
        // A joint approached from below sits b/2 short of its reading, in the stream as in
        // the batch sampler.
        let r = Rig { visibility: crate::sampling::Visibility::AllCameras, ..rig() };
        let home = r.robot.home_angles();
        let mut below = home.clone();
        below[1] -= 0.2;
        let poses = vec![r.robot.readings(&below), r.robot.readings(&home)];
        let b = 0.02;
        let imperfect = Imperfections {
            backlash: Some(crate::imperfections::Backlash { deadband: vec![b; 4] }),
            ..Imperfections::none()
        };
        let s = RobotScenario::new(&r, poses, Timing::BRISK, 0, 1).with_imperfections(imperfect);
        let mut d = CameraDetections::new(0, 0, 0);
        s.detections_at(s.arrival_ns(1), 0, &mut d);
        let mut lagging = home.clone();
        lagging[1] -= b / 2.0;
        let want = r.cameras[0].project(&r.robot.chain.end_effector(&r.robot.readings(&lagging))).unwrap();
        let m = d.markers().unwrap()[0];
        assert!((m.u - want.x).abs() < 1e-6 && (m.v - want.y).abs() < 1e-6, "{m:?} vs {want:?}");
    }
}
