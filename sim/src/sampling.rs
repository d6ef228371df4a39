//! Sampling protocols (CPA home + arcs, random poses) and sensor noise, deterministic from
//! the caller's seeded RNG.

use crate::imperfections::{Approach, Imperfections};
use crate::robots::Robot;
use calib::camera::Camera;
use calib::samples::{Sample, Tag};
use nalgebra::{Point2, Vector3};
use rand::Rng;
use rand_distr::{Distribution, Normal};

/// Sensor noise.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Noise {
    /// 3D tracker standard deviation per axis (mm); Vicon-like ≈ 0.3.
    pub tracker_mm: f64,
    /// Pixel detection standard deviation (px).
    pub pixel_px: f64,
    /// Probability that a detection is a gross outlier.
    pub outlier_rate: f64,
    /// Magnitude bound of an outlier's error (px, uniform per axis).
    pub outlier_px: f64,
    /// Encoder counts per motor revolution (0 = exact readings).
    pub encoder_counts: u32,
}

impl Noise {
    /// No noise at all: for exact-recovery tests.
    pub fn none() -> Noise {
        Noise { tracker_mm: 0.0, pixel_px: 0.0, outlier_rate: 0.0, outlier_px: 0.0, encoder_counts: 0 }
    }

    /// The noise the experiments use (see `docs/results.md`).
    pub fn realistic() -> Noise {
        Noise { tracker_mm: 0.3, pixel_px: 0.5, outlier_rate: 0.01, outlier_px: 25.0, encoder_counts: 16384 }
    }
}

/// What a dataset must be seen by.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Visibility {
    /// A 3D tracker that sees everywhere; no pixels.
    Tracker,
    /// Every camera must see the end-effector inside its image (others are discarded).
    AllCameras,
}

/// A generated dataset with its ground truth.
#[derive(Clone, Debug, Default)]
pub struct Dataset {
    pub samples: Vec<Sample>,
    /// True end-effector position of each sample: the geometric DH model's at the commanded
    /// readings, also with imperfections (they move what the sensors see, not the truth).
    pub truth: Vec<Vector3<f64>>,
    /// Where the marker's centre really was (world mm): `truth` moved by every imperfection
    /// the marker has (backlash, compliance, its offset), so equal to it on a perfect arm.
    /// What a controller's tool point does, for comparing a model with the arm as it is.
    pub marker: Vec<Vector3<f64>>,
}

impl Dataset {
    pub fn extend(&mut self, other: Dataset) {
        self.samples.extend(other.samples);
        self.truth.extend(other.truth);
        self.marker.extend(other.marker);
    }

    pub fn len(&self) -> usize {
        self.samples.len()
    }

    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// The first `n` samples.
    pub fn take(&self, n: usize) -> Dataset {
        Dataset {
            samples: self.samples[..n].to_vec(),
            truth: self.truth[..n].to_vec(),
            // A dataset assembled by hand may carry no markers.
            marker: self.marker.iter().take(n).copied().collect(),
        }
    }
}

/// A robot observed by a tracker and/or cameras.
#[derive(Clone, Debug)]
pub struct Rig {
    pub robot: Robot,
    pub cameras: Vec<Camera>,
    pub noise: Noise,
    pub visibility: Visibility,
}

impl Rig {
    /// The paper's Nico arm seen by the stereo rig (`cameras::stereo_rig`), with `noise`:
    /// the setting of most experiments, tests and benchmarks.
    pub fn nico_stereo(noise: Noise) -> Rig {
        Rig::stereo(crate::robots::nico_arm(), noise)
    }

    /// `robot` seen by the stereo rig (`cameras::stereo_rig`), every camera needed.
    pub fn stereo(robot: Robot, noise: Noise) -> Rig {
        Rig { robot, cameras: crate::cameras::stereo_rig(), noise, visibility: Visibility::AllCameras }
    }

    /// Observes the robot at DH angles `angles`; `None` when the visibility rule fails.
    pub fn observe<R: Rng>(&self, rng: &mut R, tag: Tag, angles: &[f64]) -> Option<(Sample, Vector3<f64>)> {
        let none = Imperfections::none();
        self.sampler(&none).observe(rng, tag, angles)
    }

    /// CPA protocol (paper Algorithm 1): per joint, the home pose then `per_joint` poses of
    /// that joint alone, evenly spread from home to both ends of its range, alternating
    /// sides. Poses the rig cannot see are skipped, so a joint may get fewer;
    /// `home_each_arc` repeats the home pose before every arc.
    pub fn cpa<R: Rng>(&self, rng: &mut R, per_joint: usize, home_each_arc: bool) -> Dataset {
        let none = Imperfections::none();
        self.sampler(&none).cpa(rng, per_joint, home_each_arc)
    }

    /// `count` poses drawn uniformly within the joint ranges (invisible ones redrawn).
    pub fn random<R: Rng>(&self, rng: &mut R, count: usize) -> Dataset {
        let none = Imperfections::none();
        self.sampler(&none).random(rng, count)
    }

    /// This rig's arm with `imperfections`, starting at rest: its samples carry the arm's
    /// motion history from one pose to the next (backlash depends on it), so a protocol
    /// sampled in several parts (CPA, then random poses) goes through one sampler.
    pub fn sampler<'a>(&'a self, imperfections: &'a Imperfections) -> Sampler<'a> {
        Sampler { rig: self, imperfections, approach: Approach::default() }
    }

    fn pixel_noise<R: Rng>(&self, rng: &mut R, p: Point2<f64>) -> Point2<f64> {
        let mut out = p;
        if self.noise.pixel_px > 0.0 {
            let n = Normal::new(0.0, self.noise.pixel_px).unwrap();
            out += nalgebra::Vector2::new(n.sample(rng), n.sample(rng));
        }
        if self.noise.outlier_rate > 0.0 && rng.gen_bool(self.noise.outlier_rate) {
            let b = self.noise.outlier_px;
            out += nalgebra::Vector2::new(rng.gen_range(-b..b), rng.gen_range(-b..b));
        }
        out
    }
}

/// A rig's arm going through a sequence of poses with imperfections ([`Rig::sampler`]).
/// Every pose it is sent to counts as visited, seen or not: the rig only knows whether it
/// sees the marker once the arm is there.
#[derive(Clone, Debug)]
pub struct Sampler<'a> {
    rig: &'a Rig,
    imperfections: &'a Imperfections,
    approach: Approach,
}

impl Sampler<'_> {
    /// Moves the arm to DH angles `angles` and observes it; `None` when the visibility rule
    /// fails. The sample's readings are the commanded (encoder) ones, its truth the
    /// geometric DH model's end-effector there: the imperfections move only what the
    /// tracker and cameras see.
    pub fn observe<R: Rng>(
        &mut self,
        rng: &mut R,
        tag: Tag,
        angles: &[f64],
    ) -> Option<(Sample, Vector3<f64>)> {
        self.observe_marker(rng, tag, angles).map(|(s, x, _)| (s, x))
    }

    /// [`Sampler::observe`], with where the marker's centre really was.
    fn observe_marker<R: Rng>(
        &mut self,
        rng: &mut R,
        tag: Tag,
        angles: &[f64],
    ) -> Option<(Sample, Vector3<f64>, Vector3<f64>)> {
        let rig = self.rig;
        let imperfect = self.imperfections;
        let sides = self.approach.visit(angles);
        let q_true = rig.robot.readings(angles);
        let x = rig.robot.chain.end_effector(&q_true);
        let (seen, normal) = if imperfect.changes_the_marker() {
            imperfect.marker(&rig.robot.chain, angles, sides)
        } else {
            (x, None)
        };
        let mut pixels = Vec::with_capacity(rig.cameras.len());
        if rig.visibility == Visibility::AllCameras {
            for cam in &rig.cameras {
                let centre = imperfect.seen_from(&cam.centre(), &seen, normal);
                let p = cam.project(&centre).filter(|p| cam.in_image(p))?;
                pixels.push(Some(rig.pixel_noise(rng, p)));
            }
        }
        let q = q_true.iter().map(|&q| quantise(q, rig.noise.encoder_counts)).collect();
        let point = match rig.visibility {
            Visibility::Tracker => Some(seen + gaussian3(rng, rig.noise.tracker_mm)),
            Visibility::AllCameras => None,
        };
        // The side as the encoder stream shows it: the reading's direction, the angle's
        // times the gear's sign.
        let approach =
            sides.iter().zip(&rig.robot.chain.joints).map(|(s, j)| (s * j.gear.signum()) as i8).collect();
        Some((Sample { tag, q, point, pixels, approach, pixel_sigma: Vec::new() }, x, seen))
    }

    /// [`Rig::cpa`] with this sampler's arm.
    pub fn cpa<R: Rng>(&mut self, rng: &mut R, per_joint: usize, home_each_arc: bool) -> Dataset {
        let robot = &self.rig.robot;
        let home = robot.home_angles();
        let mut out = Dataset::default();
        let per_side = per_joint.div_ceil(2);
        for j in 0..robot.limits.len() {
            if j == 0 || home_each_arc {
                out.push(self.observe_marker(rng, Tag::Home, &home));
            }
            let (lo, hi) = robot.limits[j];
            let mut taken = 0;
            for k in 0..2 * per_side {
                if taken == per_joint {
                    break;
                }
                let f = (k / 2 + 1) as f64 / per_side as f64;
                let mut a = home.clone();
                a[j] = if k % 2 == 0 { home[j] + f * (hi - home[j]) } else { home[j] - f * (home[j] - lo) };
                if let Some(s) = self.observe_marker(rng, Tag::Arc(j), &a) {
                    out.push(Some(s));
                    taken += 1;
                }
            }
        }
        out
    }

    /// [`Rig::random`] with this sampler's arm.
    pub fn random<R: Rng>(&mut self, rng: &mut R, count: usize) -> Dataset {
        let mut out = Dataset::default();
        while out.len() < count {
            let a: Vec<f64> = self.rig.robot.limits.iter().map(|&(lo, hi)| rng.gen_range(lo..hi)).collect();
            out.push(self.observe_marker(rng, Tag::Random, &a));
        }
        out
    }
}

impl Dataset {
    fn push(&mut self, s: Option<(Sample, Vector3<f64>, Vector3<f64>)>) {
        if let Some((sample, x, marker)) = s {
            self.samples.push(sample);
            self.truth.push(x);
            self.marker.push(marker);
        }
    }
}

fn gaussian3<R: Rng>(rng: &mut R, sigma: f64) -> Vector3<f64> {
    if sigma <= 0.0 {
        return Vector3::zeros();
    }
    let n = Normal::new(0.0, sigma).unwrap();
    Vector3::new(n.sample(rng), n.sample(rng), n.sample(rng))
}

/// Encoder quantisation to `counts` per motor revolution.
fn quantise(q: f64, counts: u32) -> f64 {
    if counts == 0 {
        return q;
    }
    let step = std::f64::consts::TAU / f64::from(counts);
    (q / step).round() * step
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// FNV-1a over the bits of every number in `data`.
    fn fingerprint(data: &Dataset) -> u64 {
        let mut h = 0xcbf2_9ce4_8422_2325u64;
        let mut eat = |x: f64| {
            for b in x.to_bits().to_le_bytes() {
                h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
            }
        };
        for (s, x) in data.samples.iter().zip(&data.truth) {
            s.q.iter().for_each(|&q| eat(q));
            s.point.iter().for_each(|p| p.iter().for_each(|&c| eat(c)));
            s.pixels.iter().flatten().for_each(|p| p.iter().for_each(|&c| eat(c)));
            x.iter().for_each(|&c| eat(c));
        }
        h
    }

    fn protocol(rig: &Rig, seed: u64) -> Dataset {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut d = rig.cpa(&mut rng, 10, true);
        d.extend(rig.random(&mut rng, 60));
        d
    }

    /// The datasets these seeds gave before the imperfections existed: the perfect arm's
    /// samples must not change by a bit (seeded tests and recorded fixtures depend on them).
    #[test]
    fn the_perfect_arm_reproduces_the_recorded_datasets_bit_for_bit() {
        let stereo = Rig::nico_stereo(Noise::realistic());
        let tracker = Rig { cameras: vec![], visibility: Visibility::Tracker, ..stereo.clone() };
        let got = [fingerprint(&protocol(&stereo, 11)), fingerprint(&protocol(&tracker, 12))];
        assert_eq!(got, [0x98a4_1266_d9af_7964, 0x68c3_1725_f376_5ef8], "{got:#x?}");
    }
}
