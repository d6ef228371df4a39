//! At zero noise the estimator must recover the true model exactly, for the paper's arm and
//! for random robots with 3 to 7 joints including parallel and intersecting axes.

use calib::pipeline::{calibrate, Options};
use calib::samples::Sample;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sim::robots::{nico_arm, random_robot, AxisRelation, Robot};
use sim::sampling::{Dataset, Noise, Rig, Visibility};

fn rig(robot: Robot, visibility: Visibility) -> Rig {
    Rig { robot, cameras: sim::cameras::stereo_rig(), noise: Noise::none(), visibility }
}

/// Largest prediction error (mm) of `model` over `test` against the true positions.
fn max_error(model: &calib::model::Model, test: &Dataset) -> f64 {
    test.samples
        .iter()
        .zip(&test.truth)
        .map(|(s, x)| (model.predict_point(&s.q) - x).norm())
        .fold(0.0, f64::max)
}

fn train_and_test(rig: &Rig, seed: u64, per_joint: usize, random: usize) -> (Vec<Sample>, Dataset) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut train = rig.cpa(&mut rng, per_joint, false);
    train.extend(rig.random(&mut rng, random));
    (train.samples, rig.random(&mut rng, 100))
}

#[test]
fn random_robots_with_3_to_7_joints_are_recovered_exactly() {
    use AxisRelation::*;
    let layouts: [&[AxisRelation]; 10] = [
        &[General, General],
        &[Parallel, Intersecting],
        &[Intersecting, General, Parallel],
        &[General, Parallel, Parallel, Intersecting],
        &[Intersecting, Intersecting, General, General],
        &[General, General, Parallel, Intersecting, General],
        &[Parallel, Intersecting, General, Intersecting, Parallel, General],
        &[General, Parallel],
        &[NearlyParallel, Intersecting, NearlyParallel],
        &[Intersecting, NearlyParallel, NearlyParallel, General, Intersecting, NearlyParallel],
    ];
    for (seed, layout) in layouts.iter().enumerate() {
        for rep in 0..3u64 {
            let mut rng = ChaCha8Rng::seed_from_u64(1000 + 10 * seed as u64 + rep);
            let robot = random_robot(&mut rng, layout);
            let n = robot.chain.joint_count();
            let rig = rig(robot, Visibility::Tracker);
            let (train, test) = train_and_test(&rig, seed as u64 * 7 + rep, 4, 30);
            let cal = calibrate(&train, n, None, &Options::default())
                .unwrap_or_else(|e| panic!("layout {seed} rep {rep} ({n} joints): {e}"));
            let err = max_error(&cal.model, &test);
            assert!(err < 1e-6, "layout {seed} rep {rep} ({n} joints, {layout:?}): max error {err:e} mm");
        }
    }
}

#[test]
fn nico_arm_through_stereo_is_recovered_exactly() {
    let rig = rig(nico_arm(), Visibility::AllCameras);
    let (train, test) = train_and_test(&rig, 3, 15, 100);
    let cal = calibrate(&train, 4, Some(&rig.cameras), &Options::default()).unwrap();
    assert_eq!(cal.stages.len(), 2, "3D then full-model refinement");
    let err = max_error(&cal.model, &test);
    assert!(err < 1e-6, "max 3D error {err:e} mm");
    for (s, _) in test.samples.iter().zip(&test.truth) {
        for (pred, seen) in cal.model.predict_pixels(&s.q).iter().zip(&s.pixels) {
            let (p, o) = (pred.unwrap(), seen.unwrap());
            assert!((p - o).norm() < 1e-6, "pixel error {}", (p - o).norm());
        }
    }
}

#[test]
fn minimal_cpa_protocol_of_nine_points_suffices_without_noise() {
    // Home + 2 poses per joint is the paper's minimum; it determines the model exactly.
    let rig = rig(nico_arm(), Visibility::Tracker);
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let train = rig.cpa(&mut rng, 2, false);
    assert_eq!(train.len(), 9);
    let test = rig.random(&mut rng, 100);
    let cal = calibrate(&train.samples, 4, None, &Options::default()).unwrap();
    let err = max_error(&cal.model, &test);
    assert!(err < 1e-6, "max error {err:e} mm");
}

#[test]
fn chains_of_1_2_and_16_joints_are_recovered_exactly() {
    use AxisRelation::*;
    let cycle = [General, Intersecting, Parallel, NearlyParallel];
    for n in [1usize, 2, 16] {
        let relations: Vec<AxisRelation> = (0..n - 1).map(|k| cycle[k % cycle.len()]).collect();
        let mut rng = ChaCha8Rng::seed_from_u64(77 + n as u64);
        let mut robot = random_robot(&mut rng, &relations);
        // Long chains fold back on themselves; small ranges keep the arcs well separated.
        robot.limits.iter_mut().for_each(|l| *l = (-0.6, 0.6));
        let rig = rig(robot, Visibility::Tracker);
        let (train, test) = train_and_test(&rig, n as u64, 4, 20 * n);
        let cal =
            calibrate(&train, n, None, &Options::default()).unwrap_or_else(|e| panic!("{n} joints: {e}"));
        let err = max_error(&cal.model, &test);
        assert!(err < 1e-6, "{n} joints: max error {err:e} mm");
    }
}
