//! With realistic noise, calibrating from nothing must reach what the same solver reaches
//! from the true parameters (the oracle): no local minimum, no premature stop, on the
//! paper's arm through stereo and on random robots with a tracker.

use calib::pipeline::{calibrate, Options};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sim::experiments::{self, Errors, Scale};
use sim::robots::{random_robot, AxisRelation};
use sim::sampling::{Noise, Rig, Visibility};

fn agree(name: &str, ours: &Errors, oracle: &Errors) {
    let (a, b) = (ours.mm().mean, oracle.mm().mean);
    assert!(a <= 1.05 * b + 0.01, "{name}: from scratch {a:.4} mm vs oracle {b:.4} mm");
    if !ours.px.is_empty() {
        let (a, b) = (ours.px().mean, oracle.px().mean);
        assert!(a <= 1.05 * b + 0.01, "{name}: from scratch {a:.4} px vs oracle {b:.4} px");
    }
}

#[test]
fn stereo_experiment_matches_the_oracle() {
    let run = experiments::stereo(Scale { seeds: 8 });
    agree("kinematic", &run.kinematic.ours, &run.kinematic.oracle);
    agree("full model", &run.full.ours, &run.full.oracle);
    agree("full model, chessboard prior", &run.full_with_prior.ours, &run.full_with_prior.oracle);
    agree("full model, own covariance", &run.full_with_own_prior.ours, &run.full_with_own_prior.oracle);
    agree("intrinsics pinned", &run.intrinsics_pinned.ours, &run.intrinsics_pinned.oracle);
    // And it beats the paper's final figures, 2.93 px and 2.29 mm, with the CLI's default
    // (the chessboard-grade prior; the calibration's own covariance as prior keeps only its
    // marginals and ends above 2.29 mm, open in architecture.md).
    assert!(run.full.ours.px().mean < 2.93, "2D {}", run.full.ours.px().mean);
    assert!(run.full_with_prior.ours.px().mean < 2.93, "2D {}", run.full_with_prior.ours.px().mean);
    assert!(run.full_with_prior.ours.mm().mean < 2.29, "3D {}", run.full_with_prior.ours.mm().mean);
}

#[test]
fn random_robots_with_tracker_match_the_oracle() {
    use AxisRelation::*;
    let layouts: [&[AxisRelation]; 5] = [
        &[General, Intersecting],
        &[Parallel, Intersecting, General],
        &[NearlyParallel, General, Intersecting, Parallel],
        &[Intersecting, General, NearlyParallel, General, Intersecting],
        &[General, Parallel, Intersecting, General, NearlyParallel, Intersecting],
    ];
    for (k, layout) in layouts.iter().enumerate() {
        for seed in 0..3u64 {
            let mut rng = ChaCha8Rng::seed_from_u64(500 + 10 * k as u64 + seed);
            let robot = random_robot(&mut rng, layout);
            let n = robot.chain.joint_count();
            let rig = Rig {
                robot: robot.clone(),
                cameras: vec![],
                noise: Noise::realistic(),
                visibility: Visibility::Tracker,
            };
            let mut train = rig.cpa(&mut rng, 10, true);
            train.extend(rig.random(&mut rng, 100));
            let test = rig.random(&mut rng, 100);
            let cal = calibrate(&train.samples, n, None, &Options::default())
                .unwrap_or_else(|e| panic!("{n} joints: {e}"));
            let opts = Options::default();
            let pins = robot.chain.gauge_pins(opts.cpa.parallel_tolerance);
            let data: Vec<_> = train
                .samples
                .iter()
                .map(|s| calib::refine::PointObservation {
                    reading: calib::refine::Reading::unapproached(s.q.clone()),
                    point: s.point.unwrap(),
                })
                .collect();
            let (oracle, _, _) =
                calib::pipeline::refine_points(&robot.chain, &data, &pins, opts.loss_3d, "oracle").unwrap();
            let (mut ours, mut best) = (Errors::default(), Errors::default());
            ours.add(&cal.model, &test);
            best.add(&calib::model::Model { chain: oracle, cameras: vec![] }, &test);
            agree(&format!("{n} joints {layout:?} seed {seed}"), &ours, &best);
        }
    }
}

/// The random 6-joint arm with three parallel axes (`camera_quality::robots`): in these
/// seeds CPA, through its elbow's short arc, estimated the truly parallel pair 11–16° off,
/// beyond the parallel tolerance, and plain DH put the common normal ~370 mm away, which the
/// full model refused as "joint3.d, joint4.d: the data moves them only together".
/// `calibrate` then tries Hayati's form for such a far normal, and each seed matches the
/// oracle.
#[test]
fn a_parallel_elbow_cpa_sees_off_parallel_still_calibrates() {
    let robot = sim::camera_quality::robots().remove(2);
    let rig = Rig::stereo(robot.clone(), Noise::realistic());
    let opts = Options { camera_prior: Some(calib::pipeline::CameraPrior::Chessboard), ..Options::default() };
    for seed in [2, 6, 14] {
        let (train, test, cameras) =
            experiments::stereo_data_with(&rig, &sim::imperfections::Imperfections::none(), seed);
        let cal = calibrate(&train.samples, 6, Some(&cameras.cameras), &opts)
            .unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        let oracle = experiments::oracle_full_prior(&robot, &cameras.cameras, &train.samples, &opts);
        agree(&format!("random-6 seed {seed}"), &Errors::of(&cal.model, &test), &Errors::of(&oracle, &test));
    }
}
