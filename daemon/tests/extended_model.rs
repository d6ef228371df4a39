//! The daemon's extended model end to end on the mock drivers, in virtual time (issue 14):
//! the simulated Nico arm with backlash and gravity sag (`sim::imperfections`), ODrive frames
//! at 1 kHz, stereo at 60 Hz. Configured with `backlash = true` and the arm's masses, the
//! daemon learns each sample's approach side from the encoder stream and fits the deadbands
//! and compliances with the rest; model 1 is compared with the oracle (the same extended
//! refinement started at the true arm, its true deadbands and compliances) on exactly the
//! samples the daemon fitted, and with the geometric model the same daemon fits unconfigured.

mod common;

use calib::model::Model;
use calib::pipeline::{CameraPrior, Options};
use calib::samples::Sample;
use common::{config_in, grip_scenario, rig, temp_state, START_NS};
use daemon::simulate::{mock_loop, Pace, Player};
use daemon::supervisor::Event;
use rand::SeedableRng;
use sim::experiments::{oracle_full_prior_from, Errors};
use sim::imperfections::{Backlash, Imperfections};

/// Model 1 of one run and the samples it was fitted on.
fn model1(tag: &str, seed: u64, imperfections: &Imperfections, calibration: &str) -> (Model, Vec<Sample>) {
    let (scenario, cameras, _) = grip_scenario(seed, 0);
    let scenario = scenario.with_imperfections(imperfections.clone());
    let config = config_in(&temp_state(tag), &format!("[calibration]\narc_samples = 10\n{calibration}"));
    let mut l = mock_loop(&config, cameras).unwrap();
    let mut p = Player::new(&config, START_NS, Pace::Virtual).unwrap();
    let mut first = None;
    p.play(&mut l, &scenario, START_NS, scenario.end_ns(), None, |l, events| {
        if first.is_none() && events.iter().any(|e| matches!(e, Event::Activated { version: 1 })) {
            let a = l.supervisor().active().expect("activated");
            let samples = l.supervisor().buffer().entries().iter().map(|e| e.sample.clone()).collect();
            first = Some((a.calibration.model.clone(), samples));
        }
    });
    std::fs::remove_dir_all(&config.state_dir).unwrap();
    first.expect("model 1")
}

#[test]
fn configured_with_backlash_and_masses_the_daemon_learns_both_as_well_as_the_oracle() {
    let rig = rig();
    let real = Imperfections::realistic();
    let compliance = real.compliance.clone().expect("realistic compliance");
    let messy = Imperfections {
        backlash: Some(Backlash { deadband: vec![0.33f64.to_radians(); 4] }),
        compliance: Some(compliance.clone()),
        ..Imperfections::none()
    };
    let loads = compliance.loads(&rig.robot.chain);
    let [x, y, z] = [loads.down.x, loads.down.y, loads.down.z];
    let masses: Vec<String> = loads.link_masses.iter().map(f64::to_string).collect();
    let extended =
        format!("backlash = true\nlink_masses_kg = [{}]\ngravity_down = [{x}, {y}, {z}]", masses.join(", "));
    let opts = Options {
        camera_prior: Some(CameraPrior::Chessboard),
        backlash: true,
        compliance: Some(loads.clone()),
        ..Options::default()
    };
    let truth = messy.true_chain(&rig.robot.chain, true, Some(loads));
    for seed in 0..3u64 {
        let (ours, samples) = model1(&format!("extended-{seed}"), 300 + seed, &messy, &extended);
        let (geometric, _) = model1(&format!("geometric-{seed}"), 300 + seed, &messy, "");
        // The sides came from the encoder stream: every joint was seen approached from both.
        for j in 0..4 {
            let sides: Vec<i8> = samples.iter().map(|s| s.approach[j]).collect();
            assert!(sides.contains(&1) && sides.contains(&-1), "joint {j}: {sides:?}");
        }
        let cameras = grip_scenario(300 + seed, 0).1;
        let oracle = oracle_full_prior_from(&truth, &cameras, &samples, &opts);
        let test = rig.sampler(&messy).random(&mut rand_chacha::ChaCha8Rng::seed_from_u64(2000 + seed), 100);
        let (e, o, g) = (Errors::of(&ours, &test), Errors::of(&oracle, &test), Errors::of(&geometric, &test));
        let deadbands: Vec<String> =
            ours.chain.backlash.iter().map(|b| format!("{:.2}°", b.to_degrees())).collect();
        println!(
            "seed {seed}: {} samples; marker: extended {:.3} px {:.3} mm, oracle {:.3} px {:.3} mm, geometric {:.3} px {:.3} mm; deadbands {deadbands:?}",
            samples.len(),
            e.px().mean,
            e.marker_mm().mean,
            o.px().mean,
            o.marker_mm().mean,
            g.px().mean,
            g.marker_mm().mean
        );
        assert!(e.px().mean <= 1.1 * o.px().mean, "pixels against the oracle's");
        assert!(e.marker_mm().mean <= 1.1 * o.marker_mm().mean, "3D against the oracle's");
        assert!(e.px().mean < 0.8 * g.px().mean, "the geometric model pays for backlash in pixels");
        assert!(ours.chain.compliance.iter().any(|&c| c > 0.0), "a sag learnt: {:?}", ours.chain.compliance);
    }
}
