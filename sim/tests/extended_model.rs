//! The extended model (issue 14, item 5: backlash and compliance) on the messy simulator's
//! arms: as good as its oracle started at the true deadbands and compliances, the
//! deadbands learnt where joints reverse, and a parameter the data cannot see reported,
//! not guessed: a joint that never reverses, a joint gravity does not load.

use calib::kinematics::Loads;
use calib::model::Model;
use calib::pipeline::{adapt, calibrate, Options};
use calib::samples::approach_from_order;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sim::camera_quality::robots;
use sim::experiments::{heavy_tool, messy_arm, stereo_data_with, Errors, Scale};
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
        // Issue 14's must-show: the extended model within 1.1× its oracle, every arm.
        for r in &rows {
            assert!(r.refused.is_empty(), "{} {}: {:?}", robot.name, r.arm, r.refused);
            let (b, c) = (&r.extended.ours, &r.extended.oracle);
            assert!(
                b.px().mean <= 1.1 * c.px().mean && b.marker_mm().mean <= 1.1 * c.marker_mm().mean,
                "{} {}: extended {:.3} px {:.3} mm, oracle {:.3} px {:.3} mm",
                robot.name,
                r.arm,
                b.px().mean,
                b.marker_mm().mean,
                c.px().mean,
                c.marker_mm().mean
            );
        }
        let (perfect, backlash, compliance) = (row("perfect"), row("backlash"), row("compliance"));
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
        // On the perfect arm, the extra parameters cost next to nothing in pixels.
        assert!(perfect.extended.ours.px().mean <= 1.03 * perfect.run.ours.px().mean, "{}", robot.name);
        // A sagging arm: the geometric model pays in 3D, the extended one predicts the marker
        // as on the stiff arm (random-6's shoulder sags by up to 0.5°: 21 mm against 2 mm).
        let (a, b) = (&compliance.run.ours, &compliance.extended.ours);
        assert!(b.marker_mm().mean <= 1.3 * perfect.extended.ours.marker_mm().mean, "{}", robot.name);
        assert!(b.px().mean <= a.px().mean * 1.01, "{}", robot.name);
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

#[test]
fn a_joint_gravity_does_not_load_has_its_compliance_held_and_named() {
    let rig = Rig::nico_stereo(Noise::realistic());
    let (train, _, cams) = stereo_data_with(&rig, &Imperfections::none(), 2);
    // Gravity along joint 1's axis: no mass beyond it has a moment about that axis.
    let down = rig.robot.chain.base.rotation.column(2).into_owned();
    let loads = Loads { link_masses: vec![0.05, 0.2, 0.05, 0.15], tool_mass: 0.1, down };
    let opts = Options { compliance: Some(loads), ..Options::default() };
    let cal = calibrate(&train.samples, 4, Some(&cams.cameras), &opts).expect("calibrates");
    for stage in &cal.stages {
        assert_eq!(stage.held, ["joint1.compliance"], "{}", stage.name);
    }
    let i = cal.model.chain.compliance_index(0);
    assert!(cal.pinned[i] && cal.model.chain.compliance[0] == 0.0);
    // The stiff arm's other joints are found stiff: within a few σ of 0.
    let cov = cal.covariance.as_ref().expect("a covariance");
    for j in 1..4 {
        let k = cal.model.chain.compliance_index(j);
        let (c, sigma) = (cal.model.chain.compliance[j], cov[(k, k)].sqrt());
        assert!(!cal.pinned[k] && c.abs() < 4.0 * sigma, "joint {}: {c} ± {sigma} rad/(N·m)", j + 1);
    }
}

#[test]
fn masses_that_do_not_fit_the_arm_are_refused_by_name() {
    let rig = Rig::nico_stereo(Noise::realistic());
    let (train, _, cams) = stereo_data_with(&rig, &Imperfections::none(), 2);
    let down = nalgebra::Vector3::y();
    for (loads, reason) in [
        (Loads { link_masses: vec![0.1; 3], tool_mass: 0.0, down }, "link_masses: 3 masses for 4 joints"),
        (
            Loads { link_masses: vec![0.1, -0.1, 0.1, 0.1], tool_mass: 0.0, down },
            "link_masses[1]: must be a finite mass ≥ 0",
        ),
        (
            Loads { link_masses: vec![0.1; 4], tool_mass: f64::NAN, down },
            "tool_mass: must be a finite mass ≥ 0",
        ),
        (
            Loads { link_masses: vec![0.1; 4], tool_mass: 0.0, down: down * 9.81 },
            "down: must be a unit vector",
        ),
    ] {
        let opts = Options { compliance: Some(loads), ..Options::default() };
        let e = calibrate(&train.samples, 4, Some(&cams.cameras), &opts).expect_err(reason);
        assert!(e.to_string().contains(reason), "`{e}` should say `{reason}`");
    }
}

#[test]
fn a_heavy_tool_bends_the_adapted_arm_as_its_mass_says() {
    // Issue 14: after a grip of a heavy tool (several mm of sag), the adapted model from
    // ≤ 10 poses within 1.2× its oracle; 20 seeds, the figures of docs/results.md.
    let run = heavy_tool(Scale { seeds: 20 });
    let (ours, oracle, unweighed) = (&run.weighed.ours, &run.weighed.oracle, &run.unweighed);
    println!(
        "before the grip {:.3} px {:.3} mm; with the tool's mass {:.3} px {:.3} mm; without {:.3} px {:.3} mm; oracle {:.3} px {:.3} mm; per seed px / oracle ≤ {:.2}",
        run.before.px().mean,
        run.before.marker_mm().mean,
        ours.px().mean,
        ours.marker_mm().mean,
        unweighed.px().mean,
        unweighed.marker_mm().mean,
        oracle.px().mean,
        oracle.marker_mm().mean,
        run.px_ratios.iter().copied().fold(0.0, f64::max)
    );
    assert!(ours.px().mean <= 1.2 * oracle.px().mean, "pixels against the oracle's");
    // In 3D the oracle knows the true cameras and arm, which the first calibration does not:
    // what the adaptation must not do is lose more than that calibration's own error.
    assert!(ours.marker_mm().mean <= 1.25 * run.before.marker_mm().mean, "3D against the first model's");
    // Without the mass the geometry absorbs the sag and pays for it.
    assert!(ours.marker_mm().mean < 0.7 * unweighed.marker_mm().mean, "3D without the mass");
    assert!(ours.px().mean < 0.5 * unweighed.px().mean, "pixels without the mass");

    let rig = Rig::nico_stereo(Noise::realistic());
    let sagging =
        Imperfections { compliance: Imperfections::realistic().compliance, ..Imperfections::none() };
    // A tool mass needs compliances to bend.
    let (train, _, cams) = stereo_data_with(&rig, &sagging, 0);
    let stiff = calibrate(&train.samples, 4, Some(&cams.cameras), &Options::default()).expect("calibrates");
    let o = Options { tool_mass: Some(0.4), ..Options::default() };
    let e = adapt(&stiff.model, None, &train.samples, &o).expect_err("no compliance");
    assert!(e.to_string().contains("bends only a model with compliance"), "{e}");
}

/// With a 3D tracker and no cameras the compliances are learnt in the 3D refinement, their
/// torques taken from CPA's chain (no full model follows to refit them): a tracker places
/// the axes well enough that this equals the oracle started at the true compliances.
#[test]
fn a_tracker_alone_learns_the_sag_as_well_as_its_oracle() {
    use calib::refine::{PointObservation, Reading};
    use sim::sampling::Visibility;
    let rig = Rig { visibility: Visibility::Tracker, ..Rig::nico_stereo(Noise::realistic()) };
    let compliance = Imperfections::realistic().compliance.expect("realistic compliance");
    let sagging = Imperfections { compliance: Some(compliance.clone()), ..Imperfections::none() };
    let loads = compliance.loads(&rig.robot.chain);
    let opts = Options { compliance: Some(loads.clone()), ..Options::default() };
    let truth = sagging.true_chain(&rig.robot.chain, false, Some(loads));
    let (mut ours, mut geometric, mut oracle) = (Errors::default(), Errors::default(), Errors::default());
    for seed in 0..10 {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut arm = rig.sampler(&sagging);
        let mut train = arm.cpa(&mut rng, 15, true);
        train.extend(arm.random(&mut rng, 100));
        let test = arm.random(&mut rng, 100);
        let extended = calibrate(&train.samples, 4, None, &opts).expect("calibrates");
        let plain = calibrate(&train.samples, 4, None, &Options::default()).expect("calibrates");
        let points = calib::pipeline::measured_points(&train.samples, None);
        let observed: Vec<PointObservation> = train
            .samples
            .iter()
            .zip(&points)
            .filter_map(|(s, p)| {
                let point = (*p)?;
                Some(PointObservation { reading: Reading::unapproached(s.q.clone()), point })
            })
            .collect();
        let pins = truth.gauge_pins(opts.cpa.parallel_tolerance);
        let (best, _, _) =
            calib::pipeline::refine_points(&truth, &observed, &pins, opts.loss_3d, "oracle").expect("fits");
        ours.append(Errors::of(&extended.model, &test));
        geometric.append(Errors::of(&plain.model, &test));
        oracle.append(Errors::of(&Model { chain: best, cameras: Vec::new() }, &test));
    }
    let (b, a, c) = (ours.marker_mm().mean, geometric.marker_mm().mean, oracle.marker_mm().mean);
    println!("tracker, 10 seeds: extended {b:.3} mm, geometric {a:.3} mm, oracle {c:.3} mm");
    assert!(b <= 1.1 * c, "extended {b:.3} mm against the oracle's {c:.3}");
    assert!(b < 0.6 * a, "extended {b:.3} mm against the geometric model's {a:.3}");
}
