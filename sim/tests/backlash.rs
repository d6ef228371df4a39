//! The extended model's backlash (issue 14, item 5) on the messy simulator's arms: learnt
//! where joints reverse, as good as its oracle started at the true deadbands, and reported,
//! not guessed, for a joint that never reverses.

use calib::pipeline::{calibrate, Options};
use calib::samples::approach_from_order;
use sim::camera_quality::robots;
use sim::experiments::{messy_arm, stereo_data_with, Scale};
use sim::imperfections::{Backlash, Imperfections};
use sim::sampling::{Noise, Rig};

#[test]
fn the_extended_model_learns_backlash_as_well_as_its_oracle() {
    for robot in robots() {
        let real = match robot.name == sim::robots::nico_arm().name {
            true => Imperfections::realistic(),
            false => Imperfections::realistic_for(&robot),
        };
        let rows = messy_arm(&robot, &real, Scale { seeds: 3 });
        let row = |arm: &str| rows.iter().find(|r| r.arm == arm).expect("an arm of the table");
        let (perfect, backlash) = (row("perfect"), row("backlash"));
        assert!(backlash.refused.is_empty(), "{}: {:?}", robot.name, backlash.refused);
        let (a, b, c) = (&backlash.run.ours, &backlash.extended.ours, &backlash.extended.oracle);
        println!(
            "{}: geometric {:.3} px {:.3} mm, extended {:.3} px {:.3} mm, oracle {:.3} px {:.3} mm",
            robot.name,
            a.px().mean,
            a.marker_mm().mean,
            b.px().mean,
            b.marker_mm().mean,
            c.px().mean,
            c.marker_mm().mean
        );
        assert!(b.px().mean <= 1.02 * c.px().mean && b.marker_mm().mean <= 1.05 * c.marker_mm().mean);
        // Backlash costs the geometric model; the extended one predicts as on the perfect arm.
        assert!(a.px().mean > 1.2 * b.px().mean, "{}: backlash should show in pixels", robot.name);
        assert!(b.px().mean <= 1.03 * perfect.run.ours.px().mean, "{}", robot.name);
        // On the perfect arm, the extra parameters cost next to nothing.
        assert!(perfect.extended.ours.px().mean <= 1.02 * perfect.run.ours.px().mean, "{}", robot.name);
    }
}

#[test]
fn the_learnt_deadbands_are_the_true_ones() {
    let rig = Rig::nico_stereo(Noise::realistic());
    let truth = Imperfections::realistic().backlash.expect("realistic backlash").deadband;
    let messy =
        Imperfections { backlash: Some(Backlash { deadband: truth.clone() }), ..Imperfections::none() };
    let opts = Options {
        camera_prior: Some(calib::pipeline::CameraPrior::Chessboard),
        backlash: true,
        ..Options::default()
    };
    for seed in 0..3 {
        let (train, _, cams) = stereo_data_with(&rig, &messy, seed);
        let cal = calibrate(&train.samples, 4, Some(&cams.cameras), &opts).expect("calibrates");
        let cov = cal.covariance.as_ref().expect("a covariance");
        for (j, (&b, &t)) in cal.model.chain.backlash.iter().zip(&truth).enumerate() {
            let i = cal.model.chain.backlash_index(j);
            let sigma = cov[(i, i)].sqrt();
            println!(
                "seed {seed} joint {}: {:.3}° ± {:.3}° (true {:.3}°)",
                j + 1,
                b.to_degrees(),
                sigma.to_degrees(),
                t.to_degrees()
            );
            assert!((b - t).abs() < 0.04f64.to_radians().max(4.0 * sigma), "seed {seed} joint {}", j + 1);
        }
    }
}

#[test]
fn a_joint_that_never_reverses_has_its_backlash_held_and_named() {
    let rig = Rig::nico_stereo(Noise::realistic());
    let (train, _, cams) = stereo_data_with(&rig, &Imperfections::realistic(), 1);
    // Joint 3 approaches every pose from below: its readings as the encoder stream shows.
    let mut samples = train.samples.clone();
    let approach = approach_from_order(&samples);
    for (s, a) in samples.iter_mut().zip(approach) {
        s.approach = a;
        s.approach[2] = 1;
    }
    let opts = Options { backlash: true, ..Options::default() };
    let cal = calibrate(&samples, 4, Some(&cams.cameras), &opts).expect("calibrates");
    for stage in &cal.stages {
        assert_eq!(stage.held, ["joint3.backlash"], "{}", stage.name);
    }
    let i = cal.model.chain.backlash_index(2);
    assert!(cal.pinned[i] && cal.model.chain.backlash[2] == 0.0);
    assert!((0..4).filter(|&j| j != 2).all(|j| !cal.pinned[cal.model.chain.backlash_index(j)]));
}
