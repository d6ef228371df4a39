//! The messy simulator: each imperfection alone changes the samples the documented way, and
//! the pipeline still calibrates the Nico arm with all of them on.

use calib::pipeline::{calibrate, Options};
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sim::experiments::{stereo_data_with, Errors};
use sim::imperfections::{Backlash, Imperfections};
use sim::sampling::{Noise, Rig, Visibility};

/// The Nico arm seen by an exact tracker: what a sample's point is, is where the marker is.
fn tracker_rig() -> Rig {
    Rig { cameras: vec![], visibility: Visibility::Tracker, ..Rig::nico_stereo(Noise::none()) }
}

fn point_at(rig: &Rig, imperfections: &Imperfections, poses: &[Vec<f64>]) -> Vector3<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut arm = rig.sampler(imperfections);
    let last = poses.iter().map(|a| arm.observe(&mut rng, calib::samples::Tag::Random, a)).last();
    last.flatten().expect("a tracker sees everywhere").0.point.unwrap()
}

#[test]
fn backlash_lags_the_link_by_half_the_deadband_against_the_approach() {
    let rig = tracker_rig();
    let b = 0.02;
    let messy = Imperfections { backlash: Some(Backlash { deadband: vec![b; 4] }), ..Imperfections::none() };
    let target = rig.robot.home_angles();
    let chain_at = |theta: &[f64]| rig.robot.chain.end_effector(&rig.robot.readings(theta));
    for j in 0..4 {
        let (mut below, mut above) = (target.clone(), target.clone());
        below[j] -= 0.2;
        above[j] += 0.2;
        let from_below = point_at(&rig, &messy, &[below, target.clone()]);
        let from_above = point_at(&rig, &messy, &[above, target.clone()]);
        let (mut lagging, mut leading) = (target.clone(), target.clone());
        lagging[j] -= b / 2.0;
        leading[j] += b / 2.0;
        assert!((from_below - chain_at(&lagging)).norm() < 1e-9, "joint {j} from below");
        assert!((from_above - chain_at(&leading)).norm() < 1e-9, "joint {j} from above");
        let moved = (from_below - from_above).norm();
        assert!(moved > 0.3, "joint {j}: the two approaches {moved} mm apart");
        // Arriving without a history (the first pose) the link sits mid-deadband.
        assert!((point_at(&rig, &messy, std::slice::from_ref(&target)) - chain_at(&target)).norm() < 1e-9);
    }
}

#[test]
fn the_marker_offset_moves_the_point_by_the_offset_turned_into_the_last_frame() {
    let rig = tracker_rig();
    let offset = Vector3::new(3.0, -2.0, 5.0);
    let messy = Imperfections { marker_offset: Some(offset), ..Imperfections::none() };
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let (perfect, moved) = (rig.random(&mut rng.clone(), 20), rig.sampler(&messy).random(&mut rng, 20));
    for ((p, m), truth) in perfect.samples.iter().zip(&moved.samples).zip(&moved.truth) {
        assert_eq!(p.q, m.q, "the same poses");
        let last = rig.robot.chain.frames(&m.q).frames[4].rotation;
        let d = m.point.unwrap() - p.point.unwrap();
        assert!((d - last * offset).norm() < 1e-9, "{d:?}");
        assert!((truth - p.point.unwrap()).norm() < 1e-9, "the truth stays the tool point");
    }
}

#[test]
fn the_tracker_sees_the_arm_sagged_by_torque_over_stiffness() {
    use calib::kinematics::{Chain, Joint, Pose};
    use sim::imperfections::{Compliance, Gravity, STANDARD_GRAVITY};
    // Two links in a horizontal plane (axes along world z), stretched out along x, gravity
    // along −y: 2 kg at 0.1 m, 1 kg at 0.25 m and 0.5 kg at 0.3 m load the shoulder.
    let joint = |r| Joint { d: 0.0, r, alpha: 0.0, beta: 0.0, offset: 0.0, gear: 1.0 };
    let chain = Chain {
        base: Pose::identity(),
        joints: vec![joint(200.0), joint(0.0)],
        tool: Vector3::new(100.0, 0.0, 0.0),
        backlash: Vec::new(),
        compliance: Vec::new(),
        loads: None,
    };
    let robot = sim::robots::Robot { name: "horizontal".into(), chain, limits: vec![(-1.0, 1.0); 2] };
    let rig = Rig { robot, ..tracker_rig() };
    let compliance = Compliance {
        link_masses: vec![2.0, 1.0],
        tool_mass: 0.5,
        stiffness: vec![1000.0, 500.0],
        gravity: Gravity::World(-Vector3::y()),
    };
    let messy = Imperfections { compliance: Some(compliance), ..Imperfections::none() };
    let g = STANDARD_GRAVITY;
    let sag = [-g * (2.0 * 0.1 + 1.0 * 0.25 + 0.5 * 0.3) / 1000.0, -g * (1.0 * 0.05 + 0.5 * 0.1) / 500.0];
    let seen = point_at(&rig, &messy, &[vec![0.0, 0.0]]);
    assert!((seen - rig.robot.chain.end_effector(&sag)).norm() < 1e-9, "{seen:?}");
    assert!((seen - Vector3::new(300.0, 0.0, 0.0)).norm() > 1.0, "a visible sag: {seen:?}");
}

#[test]
fn compliance_and_the_disc_bias_are_small_systematic_errors_on_the_nico_arm() {
    let stereo = Rig::nico_stereo(Noise::none());
    let real = Imperfections::realistic();
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let poses = stereo.random(&mut rng.clone(), 50);
    // Gravity sags the hand by millimetres, not centimetres, at the realistic stiffness.
    let c = real.compliance.clone().unwrap();
    let worst = poses
        .samples
        .iter()
        .flat_map(|s| c.deflection(&stereo.robot.chain, &s.q))
        .fold(0.0f64, |a, d| a.max(d.abs()));
    println!("largest compliance deflection {:.3}°", worst.to_degrees());
    assert!(worst > 0.05f64.to_radians() && worst < 2f64.to_radians(), "{}°", worst.to_degrees());
    // The disc alone moves the detections by a fraction of a pixel, never zero everywhere.
    let disc = Imperfections { disc: real.disc, ..Imperfections::none() };
    let biased = stereo.sampler(&disc).random(&mut rng, 50);
    let shifts: Vec<f64> = poses
        .samples
        .iter()
        .zip(&biased.samples)
        .flat_map(|(p, b)| p.pixels.iter().zip(&b.pixels).map(|(p, b)| (p.unwrap() - b.unwrap()).norm()))
        .collect();
    let largest = shifts.iter().fold(0.0f64, |a, &s| a.max(s));
    println!("largest disc centre bias {largest:.3} px");
    assert!(largest > 0.01 && largest < 2.0, "{largest} px");
}

/// Calibrates the Nico arm from the stereo experiment's data (60 CPA + 100 random poses,
/// chessboard-calibrated cameras) of a perfect arm, of one with each effect alone and of one
/// with all four (`experiments::messy_arms`), three ways (kinematic learning; the full model without a camera
/// prior; under the cameras' own calibration covariance), and prints the mean test errors:
/// pixels against the (messy) detections, 3D against the geometric DH truth. Asserted: every
/// calibration converges, every figure is finite, and the two well-posed variants stay
/// within loose bounds (the unprioritised full model stretches depth even on a perfect arm,
/// `docs/results.md`, and more on a messy one; it is reported, not bounded).
#[test]
fn the_pipeline_still_calibrates_a_messy_nico_arm() {
    use calib::pipeline::CameraPrior;
    let rig = Rig::nico_stereo(Noise::realistic());
    let arms = sim::experiments::messy_arms(&Imperfections::realistic());
    println!("| seed | arm | kinematic px | mm | full model px | mm | own prior px | mm |");
    println!("|---|---|---|---|---|---|---|---|");
    for seed in [1u64, 2] {
        for (name, imperfections) in &arms {
            let (train, test, calibration) = stereo_data_with(&rig, imperfections, seed);
            let cams = &calibration.cameras;
            let own = CameraPrior::from_stereo(&calibration.report, cams).expect("calibration covariance");
            let variants = [
                ("kinematic", Options { full_model: false, ..Options::default() }, true),
                ("full model", Options::default(), false),
                ("own prior", Options { camera_prior: Some(own), ..Options::default() }, true),
            ];
            let mut row = format!("| {seed} | {name} |");
            for (variant, opts, bounded) in variants {
                let cal = calibrate(&train.samples, 4, Some(cams), &opts)
                    .unwrap_or_else(|e| panic!("{name}, {variant}, seed {seed}: {e}"));
                let e = Errors::of(&cal.model, &test);
                let (px, mm) = (e.px().mean, e.mm().mean);
                row += &format!(" {px:.3} | {mm:.3} |");
                assert!(px.is_finite() && mm.is_finite(), "{name}, {variant}: {px} px {mm} mm");
                if bounded {
                    assert!(px < 10.0 && mm < 50.0, "{name}, {variant}, seed {seed}: {px} px {mm} mm");
                }
            }
            println!("{row}");
        }
    }
}

/// `Dataset::marker` is where the marker really was: the end-effector itself on a perfect
/// arm, the offset turned into the last frame away from it with a marker offset, and moved
/// by the sag under compliance.
#[test]
fn a_datasets_marker_is_the_truth_moved_by_the_markers_imperfections() {
    let rig = Rig::nico_stereo(Noise::none());
    let real = Imperfections::realistic();
    let offset = real.marker_offset.unwrap();
    let data = |imperfections: &Imperfections| {
        rig.sampler(imperfections).random(&mut ChaCha8Rng::seed_from_u64(3), 30)
    };
    let perfect = data(&Imperfections::none());
    assert_eq!(perfect.marker, perfect.truth);
    let moved = data(&Imperfections { marker_offset: Some(offset), ..Imperfections::none() });
    assert_eq!(moved.marker.len(), moved.samples.len());
    for (m, x) in moved.marker.iter().zip(&moved.truth) {
        assert!(((m - x).norm() - offset.norm()).abs() < 1e-9, "{} vs {}", (m - x).norm(), offset.norm());
    }
    let sagged = data(&Imperfections { compliance: real.compliance.clone(), ..Imperfections::none() });
    let sag: Vec<f64> = sagged.marker.iter().zip(&sagged.truth).map(|(m, x)| (m - x).norm()).collect();
    assert!(sag.iter().all(|&d| d > 0.0) && sag.iter().all(|&d| d < 20.0), "{sag:?}");
}

/// `realistic_for` sizes another arm's compliance by Nico's: on Nico its mass rule gives
/// the hand-set masses within 0.03 kg, and on every arm of the comparison no joint sags
/// more than the design sag (checked on poses other than the ones it was sized on) nor is
/// softer than Nico's servos; every other effect is `realistic()`'s.
#[test]
fn realistic_for_sizes_each_arms_compliance_to_nicos_sag() {
    use rand::Rng;
    let nico = Imperfections::realistic();
    let hand_set = nico.compliance.as_ref().unwrap();
    for robot in sim::camera_quality::robots() {
        let m = Imperfections::realistic_for(&robot);
        let c = m.compliance.as_ref().unwrap();
        let n = robot.chain.joint_count();
        assert_eq!((c.link_masses.len(), c.stiffness.len()), (n, n));
        if robot.name == "nico-arm" {
            for (a, b) in c.link_masses.iter().zip(&hand_set.link_masses) {
                assert!((a - b).abs() <= 0.03, "{:?} against {:?}", c.link_masses, hand_set.link_masses);
            }
        }
        let mut rng = ChaCha8Rng::seed_from_u64(77);
        let mut worst = vec![0.0f64; n];
        for _ in 0..2000 {
            let angles: Vec<f64> = robot.limits.iter().map(|&(lo, hi)| rng.gen_range(lo..hi)).collect();
            for (w, d) in worst.iter_mut().zip(c.deflection(&robot.chain, &robot.readings(&angles))) {
                *w = w.max(d.abs());
            }
        }
        let design = sim::imperfections::SAG_DESIGN_RAD;
        assert!(
            worst.iter().all(|w| *w <= 1.05 * design),
            "{}: sag {worst:?} rad, stiffness {:?}",
            robot.name,
            c.stiffness
        );
        assert!(c.stiffness.iter().all(|k| *k >= 50.0), "{}: {:?}", robot.name, c.stiffness);
        assert!(
            worst.iter().any(|w| *w > 0.5 * design),
            "{}: some joint carries the arm: {worst:?}",
            robot.name
        );
        println!(
            "{}: masses {:.3?} kg, stiffness {:.0?} N·m/rad, worst sag {:.2?}°",
            robot.name,
            c.link_masses,
            c.stiffness,
            worst.iter().map(|w| w.to_degrees()).collect::<Vec<_>>()
        );
        assert_eq!(
            Imperfections { compliance: None, backlash: None, ..m.clone() },
            Imperfections { compliance: None, backlash: None, ..nico.clone() }
        );
        assert!(m
            .backlash
            .unwrap()
            .deadband
            .iter()
            .all(|b| *b == nico.backlash.as_ref().unwrap().deadband[0]));
    }
}
