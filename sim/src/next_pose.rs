//! Proposed next poses against random ones (issue 14, item 2): after the CPA arcs, each
//! further pose is either drawn at random within the joint limits or chosen by
//! `calib::design::next_pose` among Halton candidates within the same limits, with the model
//! and covariance of a calibration on the data so far (refitted every [`REFIT_EVERY`]
//! poses; in between, the covariance takes in each new pose by `calib::design::add_pose`). Both are then calibrated from scratch at the same pose counts and compared on the
//! same held-out poses, beside the oracle (the same problem started from the true arm) on the
//! arcs and 200 random poses.

use crate::camera_quality::{given_cameras, Quality};
use crate::experiments::{oracle_full_prior, Errors};
use crate::robots::Robot;
use crate::sampling::{Dataset, Noise, Rig};
use calib::design::{add_pose, halton, next_pose, next_pose_for_points, workspace_sigma};
use calib::pipeline::{self, CameraPrior, Options};
use calib::samples::Tag;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Poses between the refits that give the proposals their model.
pub const REFIT_EVERY: usize = 5;
/// Candidate poses each proposal chooses from.
pub const CANDIDATES: usize = 400;
/// Detection noise the proposals assume (px).
const PIXEL_SIGMA: f64 = 0.5;

/// Pooled test errors at each pose count.
#[derive(Clone, Debug, Default)]
pub struct PolicyRun {
    /// Poses after the arcs.
    pub counts: Vec<usize>,
    pub random: Vec<Errors>,
    pub proposed: Vec<Errors>,
    /// Proposed for the 3D prediction ([`Aim::Points`]).
    pub proposed_3d: Vec<Errors>,
    /// Per pose count, each seed's `calib::design::workspace_sigma` of the random and the
    /// proposed calibration over the test poses (px).
    pub random_sigma: Vec<Vec<f64>>,
    pub proposed_sigma: Vec<Vec<f64>>,
    /// LM from the true arm and the given cameras, under the same prior, on the arcs and 200
    /// random poses.
    pub oracle_200: Errors,
    /// Every pose proposed, in DH angles, to check against the limits.
    pub proposed_angles: Vec<Vec<f64>>,
    /// Seeds where a calibration failed (the pose count and the policy with its reason).
    pub refused: Vec<(u64, usize, String)>,
}

/// Runs `robot` over `seeds` seeds: 10 CPA poses per joint, then up to the largest of
/// `counts` poses by each policy; typical Zhang cameras (`camera_quality`), realistic noise,
/// default options (the chessboard prior with its scale from the data), 100 test poses.
pub fn run(robot: &Robot, seeds: u64, counts: &[usize]) -> PolicyRun {
    let rig = Rig::stereo(robot.clone(), Noise::realistic());
    let n = robot.chain.joint_count();
    let most = counts.iter().copied().max().unwrap_or(0);
    let opts = options();
    let mut out = PolicyRun {
        counts: counts.to_vec(),
        random: vec![Errors::default(); counts.len()],
        proposed: vec![Errors::default(); counts.len()],
        proposed_3d: vec![Errors::default(); counts.len()],
        random_sigma: vec![Vec::new(); counts.len()],
        proposed_sigma: vec![Vec::new(); counts.len()],
        ..PolicyRun::default()
    };
    for seed in 0..seeds {
        let mut rng = ChaCha8Rng::seed_from_u64(50_000 + seed);
        let arcs = rig.cpa(&mut rng, 10, false);
        let test = rig.random(&mut rng, 100);
        let cams = given_cameras(&rig.cameras, Quality::Typical, &mut rng);
        let random = rig.random(&mut rng, 200);
        let mut oracle_data = arcs.samples.clone();
        oracle_data.extend(random.samples.iter().cloned());
        out.oracle_200.add(&oracle_full_prior(robot, &cams, &oracle_data, &opts), &test);

        let proposed =
            propose(&rig, &mut rng, &arcs, &cams, seed, most, Aim::Pixels, &mut out.proposed_angles);
        let proposed_3d =
            propose(&rig, &mut rng, &arcs, &cams, seed, most, Aim::Points, &mut out.proposed_angles);
        let fit = |extra: &[calib::samples::Sample]| {
            let data: Vec<_> = arcs.samples.iter().chain(extra).cloned().collect();
            pipeline::calibrate(&data, n, Some(&cams), &opts)
        };
        for (k, &count) in counts.iter().enumerate() {
            // A seed counts at a pose count only where every policy calibrated.
            let after = |d: &Dataset| d.samples[arcs.len()..arcs.len() + count].to_vec();
            match (fit(&random.samples[..count]), fit(&after(&proposed)), fit(&after(&proposed_3d))) {
                (Ok(r), Ok(p), Ok(p3)) => {
                    out.random[k].add(&r.model, &test);
                    out.proposed[k].add(&p.model, &test);
                    out.proposed_3d[k].add(&p3.model, &test);
                    let poses: Vec<Vec<f64>> = test.samples.iter().map(|s| s.q.clone()).collect();
                    let sigma = |c: &pipeline::Calibration| {
                        c.covariance
                            .as_ref()
                            .and_then(|cov| workspace_sigma(&c.model, cov, &poses))
                            .unwrap_or(f64::NAN)
                    };
                    out.random_sigma[k].push(sigma(&r));
                    out.proposed_sigma[k].push(sigma(&p));
                }
                (r, p, p3) => {
                    for (policy, e) in
                        [("random", r.err()), ("proposed", p.err()), ("a-optimal 3D", p3.err())]
                    {
                        if let Some(e) = e {
                            out.refused.push((seed, count, format!("{policy}: {e}")));
                        }
                    }
                }
            }
        }
    }
    out
}

/// Every calibration's options here: the defaults, the chessboard prior with its scale from
/// the data.
fn options() -> Options {
    Options { camera_prior: Some(CameraPrior::Chessboard), ..Options::default() }
}

/// What a run of proposals makes more certain.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Aim {
    /// The candidates' own pixels: `calib::design::next_pose` (greedy D-optimal).
    Pixels,
    /// The end-effector's 3D position over the workspace: `calib::design::next_pose_for_points`
    /// (A-optimal) over [`REFERENCE`] Halton poses within the limits.
    Points,
}

/// Reference poses the 3D criterion averages over.
pub const REFERENCE: usize = 100;

/// The arcs and `most` poses after them, each proposed for `aim` from the model of a
/// calibration refitted every [`REFIT_EVERY`] poses (its covariance taking in each new pose
/// in between); a random pose where there is no model or no candidate in view, as a
/// controller would drive. Appends every pose driven, in DH angles, to `angles`.
#[allow(clippy::too_many_arguments)]
fn propose(
    rig: &Rig,
    rng: &mut ChaCha8Rng,
    arcs: &Dataset,
    cams: &[calib::camera::Camera],
    seed: u64,
    most: usize,
    aim: Aim,
    angles: &mut Vec<Vec<f64>>,
) -> Dataset {
    let robot = &rig.robot;
    let n = robot.chain.joint_count();
    let opts = options();
    let mut proposed = arcs.clone();
    let mut candidates = halton(&robot.limits, CANDIDATES, seed as usize * CANDIDATES);
    // Apart from every seed's candidates.
    let reference: Vec<Vec<f64>> =
        halton(&robot.limits, REFERENCE, 1 << 30).iter().map(|a| robot.readings(a)).collect();
    let (mut fit, mut fitted_on) = (None, None);
    while proposed.len() < arcs.len() + most {
        let due = fitted_on.is_none_or(|k| proposed.len() >= k + REFIT_EVERY || fit.is_none());
        if due && fitted_on != Some(proposed.len()) {
            fit = pipeline::calibrate(&proposed.samples, n, Some(cams), &opts).ok();
            fitted_on = Some(proposed.len());
        }
        let pick = fit.as_ref().and_then(|f: &pipeline::Calibration| {
            let readings: Vec<Vec<f64>> = candidates.iter().map(|a| robot.readings(a)).collect();
            let c = f.covariance.as_ref();
            match aim {
                Aim::Pixels => next_pose(&f.model, c, &readings, PIXEL_SIGMA),
                Aim::Points => next_pose_for_points(&f.model, c, &readings, &reference, PIXEL_SIGMA),
            }
        });
        let a = match pick {
            Some(i) => candidates.swap_remove(i),
            None => robot.limits.iter().map(|&(lo, hi)| rand::Rng::gen_range(rng, lo..hi)).collect(),
        };
        if let Some((s, x)) = rig.observe(rng, Tag::Random, &a) {
            // Until the next refit, the fit's covariance learns of the pose as the fit will.
            if let Some(pipeline::Calibration { model, covariance: Some(c), .. }) = fit.as_mut() {
                add_pose(model, c, &s.q, PIXEL_SIGMA);
            }
            angles.push(a);
            proposed.samples.push(s);
            proposed.truth.push(x);
            // A perfect arm: the marker is the end-effector.
            proposed.marker.push(x);
        }
    }
    proposed
}

/// The middle 40 % of each joint's range, as motor readings (lower, upper): the workspace
/// the end-to-end tests of the proposals configure (`calibration.arc_limits_rad`).
pub fn middle_ranges(robot: &Robot) -> Vec<(f64, f64)> {
    robot
        .limits
        .iter()
        .zip(&robot.chain.joints)
        .map(|(&(lo, hi), j)| {
            let (a, b) = (j.reading(lo + 0.3 * (hi - lo)), j.reading(hi - 0.3 * (hi - lo)));
            (a.min(b), a.max(b))
        })
        .collect()
}

/// A first model's errors and the oracle's (LM from the truth, the camera prior on, on the
/// `arcs` samples and 200 random poses) on 100 test poses, all drawn from the middle 40 % of
/// each joint's range ([`middle_ranges`]): the workspace the proposals and their σ cover.
pub fn against_the_oracle(
    rig: &Rig,
    cams: &[calib::camera::Camera],
    arcs: &[calib::samples::Sample],
    model: &calib::model::Model,
    rng: &mut ChaCha8Rng,
) -> (Errors, Errors) {
    use rand::Rng;
    let robot = &rig.robot;
    let within = |rng: &mut ChaCha8Rng, count: usize| {
        let mut d = Dataset::default();
        while d.len() < count {
            let a: Vec<f64> = robot
                .limits
                .iter()
                .map(|&(lo, hi)| rng.gen_range(lo + 0.3 * (hi - lo)..hi - 0.3 * (hi - lo)))
                .collect();
            if let Some((s, x)) = rig.observe(rng, Tag::Random, &a) {
                d.samples.push(s);
                d.truth.push(x);
            }
        }
        d
    };
    let test = within(rng, 100);
    let mut data = arcs.to_vec();
    data.extend(within(rng, 200).samples);
    let opts = Options { camera_prior: Some(CameraPrior::Chessboard), ..Options::default() };
    (Errors::of(model, &test), Errors::of(&oracle_full_prior(robot, cams, &data, &opts), &test))
}
