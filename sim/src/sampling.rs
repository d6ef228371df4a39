//! Sampling protocols (CPA home + arcs, random poses) and sensor noise, deterministic from
//! the caller's seeded RNG.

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
    /// True end-effector position of each sample.
    pub truth: Vec<Vector3<f64>>,
}

impl Dataset {
    pub fn extend(&mut self, other: Dataset) {
        self.samples.extend(other.samples);
        self.truth.extend(other.truth);
    }

    pub fn len(&self) -> usize {
        self.samples.len()
    }

    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// The first `n` samples.
    pub fn take(&self, n: usize) -> Dataset {
        Dataset { samples: self.samples[..n].to_vec(), truth: self.truth[..n].to_vec() }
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
        Rig {
            robot: crate::robots::nico_arm(),
            cameras: crate::cameras::stereo_rig(),
            noise,
            visibility: Visibility::AllCameras,
        }
    }

    /// Observes the robot at DH angles `angles`; `None` when the visibility rule fails.
    pub fn observe<R: Rng>(&self, rng: &mut R, tag: Tag, angles: &[f64]) -> Option<(Sample, Vector3<f64>)> {
        let q_true = self.robot.readings(angles);
        let x = self.robot.chain.end_effector(&q_true);
        let mut pixels = Vec::with_capacity(self.cameras.len());
        if self.visibility == Visibility::AllCameras {
            for cam in &self.cameras {
                let p = cam.project(&x).filter(|p| cam.in_image(p))?;
                pixels.push(Some(self.pixel_noise(rng, p)));
            }
        }
        let q = q_true.iter().map(|&q| quantise(q, self.noise.encoder_counts)).collect();
        let point = match self.visibility {
            Visibility::Tracker => Some(x + gaussian3(rng, self.noise.tracker_mm)),
            Visibility::AllCameras => None,
        };
        Some((Sample { tag, q, point, pixels }, x))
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

    /// CPA protocol (paper Algorithm 1): per joint, the home pose then `per_joint` poses of
    /// that joint alone, evenly spread from home to both ends of its range, alternating
    /// sides. Poses the rig cannot see are skipped, so a joint may get fewer;
    /// `home_each_arc` repeats the home pose before every arc.
    pub fn cpa<R: Rng>(&self, rng: &mut R, per_joint: usize, home_each_arc: bool) -> Dataset {
        let home = self.robot.home_angles();
        let mut out = Dataset::default();
        let per_side = per_joint.div_ceil(2);
        for j in 0..self.robot.limits.len() {
            if j == 0 || home_each_arc {
                out.push(self.observe(rng, Tag::Home, &home));
            }
            let (lo, hi) = self.robot.limits[j];
            let mut taken = 0;
            for k in 0..2 * per_side {
                if taken == per_joint {
                    break;
                }
                let f = (k / 2 + 1) as f64 / per_side as f64;
                let mut a = home.clone();
                a[j] = if k % 2 == 0 { home[j] + f * (hi - home[j]) } else { home[j] - f * (home[j] - lo) };
                if let Some(s) = self.observe(rng, Tag::Arc(j), &a) {
                    out.push(Some(s));
                    taken += 1;
                }
            }
        }
        out
    }

    /// `count` poses drawn uniformly within the joint ranges (invisible ones redrawn).
    pub fn random<R: Rng>(&self, rng: &mut R, count: usize) -> Dataset {
        let mut out = Dataset::default();
        while out.len() < count {
            let a: Vec<f64> = self.robot.limits.iter().map(|&(lo, hi)| rng.gen_range(lo..hi)).collect();
            out.push(self.observe(rng, Tag::Random, &a));
        }
        out
    }
}

impl Dataset {
    fn push(&mut self, s: Option<(Sample, Vector3<f64>)>) {
        if let Some((sample, x)) = s {
            self.samples.push(sample);
            self.truth.push(x);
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
