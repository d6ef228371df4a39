//! The daemon's extended model end to end on the mock drivers, in virtual time (issue 14):
//! the simulated Nico arm with backlash and gravity sag (`sim::imperfections`), ODrive frames
//! at 1 kHz, stereo at 60 Hz. Configured with `backlash = true` and the arm's masses, the
//! daemon learns each sample's approach side from the encoder stream and fits the deadbands
//! and compliances with the rest; model 1 is compared with the oracle (the same extended
//! refinement started at the true arm, its true deadbands and compliances) on exactly the
//! samples the daemon fitted, and with the geometric model the same daemon fits unconfigured.

mod common;

use calib::kinematics::Loads;
use calib::model::Model;
use calib::pipeline::{CameraPrior, Options};
use calib::samples::Sample;
use common::{config_in, grip_scenario, rig, temp_state, START_NS};
use daemon::simulate::{mock_loop, Pace, Player};
use daemon::supervisor::Event;
use rand::SeedableRng;
use sim::experiments::{oracle_full_prior_from, Errors, HeavyTool, HEAVY_TOOL_KG, HEAVY_TOOL_POSES};
use sim::imperfections::{Backlash, Imperfections};

/// `loads` as the daemon's `[calibration]` keys.
fn masses_toml(loads: &Loads) -> String {
    let masses: Vec<String> = loads.link_masses.iter().map(f64::to_string).collect();
    let [x, y, z] = [loads.down.x, loads.down.y, loads.down.z];
    format!("link_masses_kg = [{}]\ngravity_down = [{x}, {y}, {z}]", masses.join(", "))
}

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
    let extended = format!("backlash = true\n{}", masses_toml(&loads));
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

/// A run of the grip protocol on the sagging arm with a heavy tool from the grip on; the
/// daemon learns compliance, and is told the tool's mass at the grip if `tell`.
struct Gripped {
    /// Model 1 with its covariance: what the adaptation starts from.
    before: calib::pipeline::Calibration,
    /// The first model the daemon promoted after the grip, and the samples it trained on (not
    /// told the mass and never promoted: the model it served at the end, and none).
    adapted: Model,
    training: Vec<Sample>,
    /// What it served at the end of the run.
    served: Model,
    /// Whether a promotion said its candidate was short of the accuracy before the change.
    flagged: bool,
}

/// The gripped tool (kg) and the poses the adaptation trains on (issue 14: ≤ 10), as in
/// `sim::experiments::heavy_tool`.
const HEAVY_KG: f64 = HEAVY_TOOL_KG;
const TOOL_POSES: usize = HEAVY_TOOL_POSES;

fn gripped(tag: &str, seed: u64, sagging: &Imperfections, masses: &str, tell: Option<f64>) -> Gripped {
    use sim::publish::RobotScenario;
    let rig = rig();
    let (scenario, grip) =
        RobotScenario::grip_protocol(&rig, seed, 15, 160, 40, sim::robots::tool_offset(100.0), START_NS);
    let scenario = scenario.with_imperfections(sagging.clone()).with_tool_mass(HEAVY_KG);
    let promotion = format!("[promotion]\ntrain_samples = {TOOL_POSES}\nholdout_samples = 4");
    let config =
        config_in(&temp_state(tag), &format!("[calibration]\narc_samples = 10\n{masses}\n{promotion}"));
    let mut l = mock_loop(&config, grip_scenario(seed, 0).1).unwrap();
    let mut p = Player::new(&config, START_NS, Pace::Virtual).unwrap();
    // The controller tells the mass as it grips: during the move to the first pose with the
    // tool.
    let at_grip = scenario.arrival_ns(grip) - 1;
    p.play(&mut l, &scenario, START_NS, at_grip, None, |_, _| {});
    let before = l.supervisor().active().expect("model 1 before the grip").clone();
    assert_eq!(before.version, 1);
    let mut last = before.version;
    if let Some(kg) = tell {
        let (status, version) = l.tool(0, kg, at_grip);
        assert_eq!((status, version), (shm_types::ToolStatus::Ok, 2), "the tool's mass taken");
        let weighed = &l.supervisor().active().expect("active").calibration.model.chain;
        assert_eq!(weighed.loads.as_ref().map(|l| l.tool_mass), Some(kg));
        last = version;
    }
    let mut adapted = None;
    p.play(&mut l, &scenario, at_grip, scenario.end_ns(), None, |l, events| {
        let promoted = events.iter().any(|e| matches!(e, Event::Activated { version } if *version > last));
        if adapted.is_none() && promoted {
            let a = l.supervisor().active().expect("promoted").clone();
            let f = a.fitted.expect("fitted on buffered samples");
            let entries = l.supervisor().buffer().entries();
            let training = entries
                .iter()
                .filter(|e| (f.first_seq..=f.last_seq).contains(&e.seq))
                .map(|e| e.sample.clone());
            adapted = Some((a.calibration.model, training.collect()));
        }
    });
    // Told the mass or not, the daemon must adapt: not told, its geometric model does not
    // regain the accuracy it had, but a candidate far better than model 1 is served.
    let (adapted, training) = adapted.expect("the daemon adapted after the grip");
    let served = l.supervisor().active().expect("a model").calibration.model.clone();
    std::fs::remove_dir_all(&config.state_dir).unwrap();
    let flagged = p.events.iter().any(|(_, e)| {
        matches!(e, Event::Transition { reason, .. } if reason.contains("short of the accuracy before the change"))
    });
    Gripped { before: before.calibration, adapted, training, served, flagged }
}

/// Issue 14: after a grip of a heavy tool (0.4 kg 100 mm out: about 10 mm of sag at the
/// tool), the daemon told the tool's mass (`ecoself tool --mass`) adapts from 10 poses to
/// within 1.2× the oracle in pixels: the same adaptation started at the true tooled arm,
/// its true compliances and the true cameras, as `sim::experiments::heavy_tool`'s.
#[test]
fn told_a_heavy_tools_mass_the_daemon_adapts_from_ten_poses_as_well_as_the_oracle() {
    let HeavyTool { rig, sagging, tooled, heavy, truth, opts } = HeavyTool::nico();
    let masses = masses_toml(opts.compliance.as_ref().expect("the arm's masses"));
    let (mut ours, mut oracle, mut untold) = (Errors::default(), Errors::default(), Errors::default());
    let mut before = Errors::default();
    for seed in 0..3u64 {
        let told = gripped(&format!("heavy-told-{seed}"), 400 + seed, &sagging, &masses, Some(HEAVY_KG));
        let not = gripped(&format!("heavy-untold-{seed}"), 400 + seed, &sagging, &masses, None);
        assert!(told.training.len() <= TOOL_POSES, "{} training poses", told.training.len());
        let best = calib::pipeline::adapt(&truth, told.before.covariance.as_ref(), &told.training, &opts)
            .expect("the oracle adapts");
        let rng = |k: u64| rand_chacha::ChaCha8Rng::seed_from_u64(k + seed);
        let test = tooled.sampler(&heavy).random(&mut rng(3000), 100);
        // Model 1 on the arm without the tool: the 3D error the adaptation inherits.
        let bare = rig.sampler(&sagging).random(&mut rng(5000), 100);
        let first = Errors::of(&told.before.model, &bare);
        let (e, o, u) = (
            Errors::of(&told.adapted, &test),
            Errors::of(&best.model, &test),
            Errors::of(&not.adapted, &test),
        );
        let (served, served_untold) = (Errors::of(&told.served, &test), Errors::of(&not.served, &test));
        println!(
            "seed {seed}: served at the end: told {:.3} px, not told {:.3} px",
            served.px().mean,
            served_untold.px().mean
        );
        println!(
            "seed {seed}: model 1 {:.3} px {:.3} mm; adapted on {} poses: told the mass {:.3} px {:.3} mm, oracle {:.3} px {:.3} mm, not told {:.3} px {:.3} mm (on {} poses)",
            first.px().mean,
            first.marker_mm().mean,
            told.training.len(),
            e.px().mean,
            e.marker_mm().mean,
            o.px().mean,
            o.marker_mm().mean,
            u.px().mean,
            u.marker_mm().mean,
            not.training.len()
        );
        // Not told, the geometric model cannot regain its accuracy, but what it serves is far
        // better than model 1 on the tooled arm, and the promotion says it fell short.
        let unadapted = Errors::of(&told.before.model, &test).px().mean;
        assert!(
            served_untold.px().mean < 0.25 * unadapted && not.flagged && !told.flagged,
            "seed {seed}: not told, served {:.3} px against model 1's {unadapted:.3} px (flagged {}, told flagged {})",
            served_untold.px().mean,
            not.flagged,
            told.flagged
        );
        before.append(first);
        ours.append(e);
        oracle.append(o);
        untold.append(u);
    }
    let (b, c, a) = (ours.px().mean, oracle.px().mean, untold.px().mean);
    let (b3, f3, a3) = (ours.marker_mm().mean, before.marker_mm().mean, untold.marker_mm().mean);
    println!("3 seeds: told {b:.3} px {b3:.3} mm, oracle {c:.3} px, not told {a:.3} px {a3:.3} mm, model 1 {f3:.3} mm");
    assert!(b <= 1.2 * c, "adapted {b:.3} px against the oracle's {c:.3}");
    assert!(b < 0.7 * a, "told the mass {b:.3} px against not told {a:.3}");
    // In 3D the oracle knows the true cameras and arm; the adaptation keeps model 1 (its
    // prior) and must not lose more than model 1's own error.
    assert!(b3 <= 1.25 * f3, "adapted {b3:.3} mm against model 1's {f3:.3} mm");
}
