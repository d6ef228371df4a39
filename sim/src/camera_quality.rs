//! How the full-model refinement fares when the cameras it is handed are as imperfect as a
//! real calibration: exact, a typical Zhang result, or poor (issue 9). Each case is run with
//! the default options (the chessboard-grade camera prior, its scale estimated from the
//! data), with the prior at its stated scale, and with no prior, beside the oracle: the same
//! data, LM started from the true arm and the true cameras with the cameras free.

use crate::cameras::{chessboard_calibration, stereo_rig};
use crate::experiments::{oracle_full, Errors};
use crate::robots::{nico_arm, random_robot, AxisRelation, Robot};
use crate::sampling::{Dataset, Noise, Rig};
use calib::camera::Camera;
use calib::pipeline::{self, CameraPrior, Options, PriorScale};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// How far the given cameras are from the truth.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Quality {
    /// The true cameras.
    Exact,
    /// A decent Zhang calibration as real ones are: focal lengths 0.6 % off, principal
    /// point 3 px off, distortion and extrinsics as a 20-view board leaves them.
    Typical,
    /// A poor one: focal lengths 2 % off, principal point 10 px off, three times the
    /// board's distortion error.
    Poor,
}

impl Quality {
    pub const ALL: [Quality; 3] = [Quality::Exact, Quality::Typical, Quality::Poor];

    pub fn label(self) -> &'static str {
        match self {
            Quality::Exact => "exact",
            Quality::Typical => "typical Zhang (0.6 % focal, 3 px principal point)",
            Quality::Poor => "poor (2 % focal, 10 px principal point)",
        }
    }

    /// `(focal error fraction, principal point error px, distortion error factor)`.
    fn errors(self) -> (f64, f64, f64) {
        match self {
            Quality::Exact => (0.0, 0.0, 0.0),
            Quality::Typical => (0.006, 3.0, 1.0),
            Quality::Poor => (0.02, 10.0, 3.0),
        }
    }
}

/// The cameras a robot is handed: `truth` with `quality`'s focal and principal point errors
/// (random signs and direction), and the distortion and camera-2 pose errors that a
/// 20-view chessboard calibration actually made (scaled by the quality's factor).
pub fn given_cameras<R: Rng>(truth: &[Camera], quality: Quality, rng: &mut R) -> Vec<Camera> {
    if quality == Quality::Exact {
        return truth.to_vec();
    }
    let (focal, principal, distortion) = quality.errors();
    let board = chessboard_calibration(truth, rng).cameras;
    truth
        .iter()
        .zip(&board)
        .map(|(t, b)| {
            let mut c = b.clone();
            let (i, ti, bi) = (&mut c.intrinsics, &t.intrinsics, &b.intrinsics);
            let sign = if rng.gen_bool(0.5) { 1.0 } else { -1.0 };
            // Zhang's fx and fy err together; their ratio is far better determined.
            let scale = 1.0 + sign * focal * rng.gen_range(0.8..1.2);
            i.fx = ti.fx * scale;
            i.fy = ti.fy * scale * (1.0 + rng.gen_range(-0.1..0.1) * focal);
            let angle = rng.gen_range(0.0..std::f64::consts::TAU);
            i.cx = ti.cx + principal * angle.cos();
            i.cy = ti.cy + principal * angle.sin();
            i.k1 = ti.k1 + distortion * (bi.k1 - ti.k1);
            i.k2 = ti.k2 + distortion * (bi.k2 - ti.k2);
            c
        })
        .collect()
}

/// The robots of the comparison: the paper's Nico arm and two random arms of 5 and 6 joints (the second with three parallel axes, as a UR arm)
/// (the first of a fixed seed sequence whose home pose both cameras see, as CPA needs).
pub fn robots() -> Vec<Robot> {
    use AxisRelation::*;
    let layouts: [&[AxisRelation]; 2] = [
        &[General, Parallel, Intersecting, General],
        &[Intersecting, Parallel, Parallel, Intersecting, Intersecting],
    ];
    let cameras = stereo_rig();
    let seen = |robot: &Robot| {
        let x = robot.chain.end_effector(&robot.readings(&robot.home_angles()));
        cameras.iter().all(|c| c.project(&x).is_some_and(|p| c.in_image(&p)))
    };
    let random = layouts.iter().map(|layout| {
        (900..)
            .map(|seed| random_robot(&mut ChaCha8Rng::seed_from_u64(seed), layout))
            .find(|r| seen(r))
            .expect("some seed's home pose is in view")
    });
    std::iter::once(nico_arm()).chain(random).collect()
}

/// The pooled test errors of one case, over the seeds every variant could calibrate.
#[derive(Clone, Debug, Default)]
pub struct QualityRun {
    /// Default options: chessboard prior, scale estimated from the data.
    pub default: Errors,
    /// The chessboard prior at its stated scale.
    pub stated_prior: Errors,
    pub no_prior: Errors,
    /// LM from the truth, cameras free.
    pub oracle: Errors,
    /// The estimated prior scales (σ multipliers, `pipeline::PRIOR_GROUPS`) of each seed.
    pub scales: Vec<[f64; 5]>,
    /// Seeds some variant refused, with the reason (the same data then count for none).
    pub refused: Vec<(u64, String)>,
}

/// Runs `robot` with cameras of `quality` over `seeds` seeds: 10 CPA poses per joint and
/// 100 random training poses, 100 random test poses, realistic noise.
pub fn run(robot: &Robot, quality: Quality, seeds: u64) -> QualityRun {
    let rig = Rig::stereo(robot.clone(), Noise::realistic());
    let n = robot.chain.joint_count();
    let mut out = QualityRun::default();
    for seed in 0..seeds {
        let mut rng = ChaCha8Rng::seed_from_u64(40_000 + seed);
        let mut train: Dataset = rig.cpa(&mut rng, 10, false);
        train.extend(rig.random(&mut rng, 100));
        let test = rig.random(&mut rng, 100);
        let cams = given_cameras(&rig.cameras, quality, &mut rng);
        let fit = |prior: bool, prior_scale: PriorScale| {
            let opts = Options {
                camera_prior: prior.then_some(CameraPrior::Chessboard),
                prior_scale,
                ..Options::default()
            };
            pipeline::calibrate(&train.samples, n, Some(&cams), &opts)
        };
        let fits =
            (fit(true, PriorScale::Estimated), fit(true, PriorScale::Stated), fit(false, PriorScale::Stated));
        match fits {
            (Ok(default), Ok(stated), Ok(free)) => {
                out.default.add(&default.model, &test);
                out.stated_prior.add(&stated.model, &test);
                out.no_prior.add(&free.model, &test);
                out.oracle.add(&oracle_full(robot, &rig.cameras, &train.samples, &[]), &test);
                let prior = default.stages.last().and_then(|s| s.prior);
                out.scales.push(prior.map_or([f64::NAN; 5], |f| f.scale));
            }
            (a, b, c) => {
                let reason = [a.err(), b.err(), c.err()].into_iter().flatten().next().expect("one failed");
                out.refused.push((seed, reason.to_string()));
            }
        }
    }
    out
}
