//! Deterministic replay of simulated streams through the supervisor (seeded data, and an
//! estimator waited for as soon as it has a job, i.e. one faster than the sample rate, so
//! sample counts do not depend on the machine). The paper's robot (`sim::robots::nico_arm`)
//! seen by the stereo rig with realistic noise, cameras imperfectly calibrated.

use std::path::PathBuf;
use std::time::Duration;

use calib::camera::Camera;
use calib::formats::json::{self, ModelFile};
use calib::model::Model;
use calib::pipeline::{self, Options};
use calib::samples::Sample;
use calib::samples::Tag;
use daemon::aligner::Aligned;
use daemon::arcs::Pose;
use daemon::config::Config;
use daemon::state::State;
use daemon::supervisor::{Event, Supervisor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sim::experiments::{oracle_full_prior, stereo_data, Errors};
use sim::next_pose::{against_the_oracle, middle_ranges};
use sim::robots::{nico_arm, tool_offset};
use sim::sampling::{Noise, Rig};

const SAMPLE_PERIOD_NS: u64 = 16_666_667;
/// The share of a frame's pixel noise variance the frames of a rest share in the
/// closed-loop tests (`RobotScenario::with_rest_noise`): most of it, as with a real detector
/// seeing one marker in one light (an assumption, not a measured figure).
const REST_SHARE: f64 = 0.8;

fn rig() -> Rig {
    Rig::nico_stereo(Noise::realistic())
}

fn state_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ecoself-replay-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// A configuration for 4 ODrive joints: `extra` sections first, then `calibration` lines
/// in the calibration section (with `arc_samples = 10` unless they set it).
fn config(dir: &std::path::Path, extra: &str, calibration: &str) -> Config {
    config_for(4, dir, extra, calibration)
}

/// `config` for `n` joints.
fn config_for(n: u32, dir: &std::path::Path, extra: &str, calibration: &str) -> Config {
    let joints = (1..=n)
        .map(|n| format!("[[can.joints]]\nprotocol = \"odrive\"\nnode_id = {n}\n"))
        .collect::<String>();
    let arcs = if calibration.contains("arc_samples") { "" } else { "arc_samples = 10\n" };
    let text = format!(
        "state_dir = {dir:?}\ncameras_file = \"unused.json\"\n{extra}\n[calibration]\n{arcs}{calibration}\n[can]\ninterface = \"vcan0\"\n{joints}"
    );
    Config::parse(&text, std::path::Path::new("replay.toml")).unwrap()
}

/// Feeds samples one by one, remembering every sample by its sequence number.
struct Replay {
    sup: Supervisor,
    fed: Vec<Sample>,
    events: Vec<(usize, Event)>,
}

impl Replay {
    fn open(config: &Config, cameras: Vec<Camera>) -> Replay {
        Replay::open_from(config, cameras, None)
    }

    /// Opens with a configured nominal model (the daemon's `nominal_model`).
    fn open_from(config: &Config, cameras: Vec<Camera>, nominal: Option<ModelFile>) -> Replay {
        let mut sup = Supervisor::open(config, cameras, nominal).unwrap();
        let events = sup.take_events().into_iter().map(|e| (0, e)).collect();
        Replay { sup, fed: Vec::new(), events }
    }

    fn feed(&mut self, s: &Sample) {
        let time_ns = 1_000_000_000 + self.fed.len() as u64 * SAMPLE_PERIOD_NS;
        self.sup.on_sample(Aligned {
            time_ns,
            q: s.q.clone(),
            pixels: s.pixels.clone(),
            approach: s.approach.clone(),
            pixel_sigma: s.pixel_sigma.clone(),
        });
        if self.sup.estimating() {
            self.sup.wait_estimator(Duration::from_secs(120));
        }
        self.fed.push(s.clone());
        let at = self.fed.len();
        self.events.extend(self.sup.take_events().into_iter().map(|e| (at, e)));
    }

    /// (samples fed when it happened, event) of the events matching `f` after `from` samples.
    fn find(&self, from: usize, f: impl Fn(&Event) -> bool) -> Option<&(usize, Event)> {
        self.events.iter().find(|(at, e)| *at > from && f(e))
    }
}

/// Calibrates from scratch on seed `seed`'s stereo training set; returns the replay and the
/// test set.
fn calibrated(tag: &str, seed: u64, extra: &str) -> (Replay, sim::sampling::Dataset, Config) {
    let rig = rig();
    let (train, test, calibration) = stereo_data(&rig, seed);
    let config = config(&state_dir(tag), extra, "");
    let mut r = Replay::open(&config, calibration.cameras);
    for s in &train.samples {
        r.feed(s);
    }
    assert_eq!(r.sup.active().map(|a| a.version), Some(1), "{:?}", r.events);
    (r, test, config)
}

#[test]
fn calibrates_from_scratch_within_the_oracle() {
    let rig = rig();
    let (train, _, _) = stereo_data(&rig, 0);
    let (r, test, config) = calibrated("scratch", 0, "");
    let cams = stereo_data(&rig, 0).2.cameras;
    // The stream's arcs were found by the daemon itself: its tags are the protocol's.
    let tags: Vec<_> = r.sup.buffer().entries().iter().map(|e| e.sample.tag).collect();
    let truth: Vec<_> = train.samples.iter().map(|s| s.tag).collect();
    assert_eq!(tags, truth);
    assert!(matches!(r.sup.state(), State::Calibrated));
    let ours = Errors::of(&r.sup.active().unwrap().calibration.model, &test);
    let opts = Options { camera_prior: Some(pipeline::CameraPrior::Chessboard), ..Options::default() };
    let oracle = Errors::of(&oracle_full_prior(&rig.robot, &cams, &train.samples, &opts), &test);
    ours.assert_within(&oracle, 1.2, "from scratch");
    std::fs::remove_dir_all(&config.state_dir).unwrap();
}

#[test]
fn a_controller_that_drives_the_requested_poses_gets_a_calibration_as_good_as_the_oracle() {
    // The controller knows nothing of CPA: it drives whatever `next_pose` asks for, and a
    // random pose when any will do. Arcs span the middle 40 % of each joint's range (motor
    // readings), where the rig sees the end-effector.
    let rig = rig();
    let robot = &rig.robot;
    let home = robot.readings(&robot.home_angles());
    let limits: Vec<String> = robot
        .limits
        .iter()
        .zip(&robot.chain.joints)
        .map(|(&(lo, hi), j)| {
            let (a, b) = (j.reading(lo + 0.3 * (hi - lo)), j.reading(hi - 0.3 * (hi - lo)));
            format!("[{}, {}]", a.min(b), a.max(b))
        })
        .collect();
    let calibration = format!("home_q = {home:?}\narc_limits_rad = [{}]", limits.join(", "));
    let config = config(&state_dir("driven"), "", &calibration);
    let cams = stereo_data(&rig, 3).2.cameras;
    let mut r = Replay::open(&config, cams.clone());
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let angles = |q: &[f64]| q.iter().zip(&robot.chain.joints).map(|(q, j)| j.angle(*q)).collect::<Vec<_>>();
    let mut requested = Vec::new();
    while r.sup.active().is_none() && r.fed.len() < 400 {
        let pose = r.sup.next_pose();
        let s = match &pose {
            Pose::Home(Some(q)) | Pose::Arc { q, .. } => rig.observe(&mut rng, Tag::Random, &angles(q)),
            Pose::Anywhere => rig.random(&mut rng, 1).samples.pop().map(|s| (s, Default::default())),
            Pose::Home(None) | Pose::Nothing | Pose::Proposed { .. } => {
                panic!("{pose:?} with home configured, no model and no target σ")
            }
        };
        let (s, _) = s.unwrap_or_else(|| panic!("the rig cannot see the requested {pose:?}"));
        requested.push(pose);
        r.feed(&s);
    }
    let n = r.fed.len();
    assert_eq!(r.sup.active().map(|a| a.version), Some(1), "not calibrated after {n} poses");
    // Every request was useful: home once, 10 per arc, 100 elsewhere, nothing more.
    assert_eq!(n, 1 + 4 * 10 + 100, "{requested:?}");
    assert!(matches!(requested[0], Pose::Home(_)));
    let per_joint: Vec<usize> = (0..4)
        .map(|j| requested.iter().filter(|p| matches!(p, Pose::Arc { joint, .. } if *joint == j)).count())
        .collect();
    assert_eq!(per_joint, vec![10; 4]);
    let test = rig.random(&mut rng, 100);
    let ours = Errors::of(&r.sup.active().unwrap().calibration.model, &test);
    let opts = Options { camera_prior: Some(pipeline::CameraPrior::Chessboard), ..Options::default() };
    let oracle = Errors::of(&oracle_full_prior(&rig.robot, &cams, &r.fed, &opts), &test);
    ours.assert_within(&oracle, 1.2, "driven");
    std::fs::remove_dir_all(&config.state_dir).unwrap();
}

/// An arm resting for 8 samples a pose (fresh detection noise, the same readings): its rests
/// are one pose's evidence each for the monitor, so 400 unchanged poses raise no alarm, and a
/// gripped tool is alarmed after the CUSUM's delay in poses (5), not in samples, which each
/// sample counted on its own would give in the grip's first pose.
#[test]
fn a_rest_is_one_poses_evidence() {
    let (mut r, _, config) = calibrated("rests", 2, "");
    let rig = rig();
    let mut rng = ChaCha8Rng::seed_from_u64(78);
    let per_pose = 8;
    let rest = |r: &mut Replay, rig: &Rig, rng: &mut ChaCha8Rng| loop {
        let angles: Vec<f64> = rig.robot.limits.iter().map(|&(lo, hi)| rng.gen_range(lo..hi)).collect();
        if rig.observe(rng, Tag::Random, &angles).is_none() {
            continue;
        }
        for _ in 0..per_pose {
            r.feed(&rig.observe(rng, Tag::Random, &angles).expect("seen once, seen again").0);
        }
        return;
    };
    for _ in 0..400 {
        rest(&mut r, &rig, &mut rng);
    }
    assert!(r.find(0, |e| matches!(e, Event::Alarm { .. })).is_none(), "false alarm: {:?}", r.events);
    let tooled = Rig { robot: rig.robot.with_tool(tool_offset(100.0)), ..rig.clone() };
    let grip = r.fed.len();
    for _ in 0..10 {
        rest(&mut r, &tooled, &mut rng);
    }
    let (alarm_at, _) = r.find(grip, |e| matches!(e, Event::Alarm { .. })).expect("drift detected");
    let pose = (alarm_at - grip).div_ceil(per_pose);
    let delay = calib::drift::CusumConfig::for_false_alarm_interval(config.drift.false_alarm_interval)
        .detection_delay();
    println!("alarm after {} samples, at the grip's pose {pose} (delay {delay})", alarm_at - grip);
    assert!((delay - 1..=delay).contains(&pose), "alarm at the grip's pose {pose}");
    std::fs::remove_dir_all(&config.state_dir).unwrap();
}

#[test]
fn a_tool_grip_is_detected_adapted_and_promoted() {
    let (mut r, _, config) = calibrated("tool", 1, "");
    let rig = rig();
    let mut rng = ChaCha8Rng::seed_from_u64(77);
    for s in rig.random(&mut rng, 300).samples {
        r.feed(&s);
    }
    assert!(r.find(0, |e| matches!(e, Event::Alarm { .. })).is_none(), "false alarm: {:?}", r.events);
    let tooled = Rig { robot: rig.robot.with_tool(tool_offset(100.0)), ..rig.clone() };
    let grip = r.fed.len();
    for s in tooled.random(&mut rng, 40).samples {
        r.feed(&s);
        if r.sup.active().unwrap().version == 2 {
            break;
        }
    }
    let (alarm_at, _) = r.find(grip, |e| matches!(e, Event::Alarm { .. })).expect("drift detected");
    let (promoted_at, _) = r.find(grip, |e| matches!(e, Event::Activated { version: 2 })).expect("promoted");
    println!("alarm after {} samples, promoted after {}", alarm_at - grip, promoted_at - grip);
    assert!(alarm_at - grip <= 10, "alarm after {} samples", alarm_at - grip);
    assert!(promoted_at - grip <= 30, "promoted after {} samples", promoted_at - grip);
    // The published delay counts from the estimated change point: the grip (or within a
    // sample or two of it, whose pixels happen to agree with either robot).
    let alarms = r.sup.alarms();
    let delay = alarms.last_delay;
    assert_eq!(alarms.count, 1);
    // Sequence numbers count from 0: sample k (1-based count k) has seq k − 1.
    assert_eq!(alarms.last_seq + 1, *alarm_at as u64);
    assert!(
        delay.abs_diff((alarm_at - grip + 1) as u64) <= 2,
        "delay {delay}, alarm at +{}",
        alarm_at - grip
    );
    let active = r.sup.active().unwrap();
    assert_eq!((active.version, active.parent), (2, 1));
    assert_eq!(r.sup.previous().unwrap().version, 1);

    // Within 1.2× of the same adaptation started from the truth on the same samples.
    let f = active.fitted.unwrap();
    let used = &r.fed[f.first_seq as usize..=f.last_seq as usize];
    let truth = Model { chain: tooled.robot.chain.clone(), cameras: tooled.cameras.clone() };
    let v1 = r.sup.previous().unwrap().calibration.clone();
    let oracle = pipeline::adapt(&truth, v1.covariance.as_ref(), used, &Options::default()).unwrap();
    let test = tooled.random(&mut rng, 100);
    let ours = Errors::of(&active.calibration.model, &test);
    let best = Errors::of(&oracle.model, &test);
    let before = Errors::of(&v1.model, &test);
    println!(
        "tool: before {:.2} px, adapted {} ({} samples)",
        before.px().mean,
        ours.versus(&best),
        used.len()
    );
    assert!(ours.px().mean <= 1.2 * best.px().mean, "{} vs {}", ours.px(), best.px());
    // In 3D the oracle, started from the true cameras, knows more than the daemon can: the
    // adapted model inherits model 1's camera error, and the tool point learnt from the ~20
    // samples since the grip adds its own (mostly along the cameras' depth). What the grip
    // must not cost is the model: the adapted model with the tool stays within twice model
    // 1's 3D error without it (measured 1.9× with chessboard-calibrated cameras, where
    // model 1 is good to about 1.3 mm).
    let bare = Errors::of(&v1.model, &rig.random(&mut rng, 100));
    println!("3D: model 1 without the tool {:.3} mm", bare.mm().mean);
    assert!(ours.mm().mean <= 2.0 * bare.mm().mean, "{} vs {}", ours.mm(), bare.mm());
    std::fs::remove_dir_all(&config.state_dir).unwrap();
}

#[test]
fn a_tool_gripped_while_the_daemon_adapts_to_an_earlier_change_is_its_own_change() {
    // A small tool (20 mm) raises the first alarm; the big one (100 mm) is gripped just as
    // the samples for that alarm's adaptation are in, so its candidate (the small tool)
    // meets only big-tool samples in its held-out set. Trained on both, a candidate fits
    // neither; the daemon must find the second change and adapt on it alone.
    let (mut r, _, config) = calibrated("second-change", 1, "");
    let rig = rig();
    let small = Rig { robot: rig.robot.with_tool(tool_offset(20.0)), ..rig.clone() };
    let big = Rig { robot: rig.robot.with_tool(tool_offset(100.0)), ..rig.clone() };
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let first = r.fed.len();
    let mut small_samples = small.random(&mut rng, 200).samples.into_iter();
    let first_change = loop {
        r.feed(&small_samples.next().expect("the small tool raises an alarm"));
        if let Some((_, Event::Alarm { change_seq, .. })) =
            r.find(first, |e| matches!(e, Event::Alarm { .. }))
        {
            break *change_seq as usize;
        }
    };
    while r.fed.len() - first_change < config.promotion.train_samples {
        r.feed(&small_samples.next().unwrap());
    }
    let grip = r.fed.len();
    for s in big.random(&mut rng, 80).samples {
        r.feed(&s);
        if r.sup.active().unwrap().version == 2 {
            break;
        }
    }
    let alarms: Vec<(usize, u64)> = r
        .events
        .iter()
        .filter_map(|(at, e)| match e {
            Event::Alarm { change_seq, .. } if *at > first => Some((*at, *change_seq)),
            _ => None,
        })
        .collect();
    println!("alarms (samples fed, change point): {alarms:?}; the grip at sample {grip}");
    assert_eq!(alarms.len(), 2, "{:?}", r.events);
    let (second_at, second_change) = alarms[1];
    assert!(second_change.abs_diff(grip as u64) <= 1, "second change at {second_change}, grip at {grip}");
    // Found as soon as the first candidate met the held-out big-tool samples.
    assert_eq!(second_at, grip + config.promotion.holdout_samples);
    let active = r.sup.active().unwrap();
    assert_eq!(
        (active.version, active.parent),
        (2, 1),
        "{:?}",
        &r.events[r.events.len().saturating_sub(6)..]
    );
    let f = active.fitted.unwrap();
    assert!(f.first_seq as usize + 1 >= grip, "model 2 trained from sample {} (grip {grip})", f.first_seq);

    // Within 1.2× of the same adaptation started from the truth on the same samples.
    let used = &r.fed[f.first_seq as usize..=f.last_seq as usize];
    let truth = Model { chain: big.robot.chain.clone(), cameras: big.cameras.clone() };
    let v1 = r.sup.previous().unwrap().calibration.clone();
    let oracle = pipeline::adapt(&truth, v1.covariance.as_ref(), used, &Options::default()).unwrap();
    let test = big.random(&mut rng, 100);
    let ours = Errors::of(&active.calibration.model, &test);
    let best = Errors::of(&oracle.model, &test);
    println!("big tool: adapted {} ({} samples)", ours.versus(&best), used.len());
    assert!(ours.px().mean <= 1.2 * best.px().mean, "{} vs {}", ours.px(), best.px());
    std::fs::remove_dir_all(&config.state_dir).unwrap();
}

#[test]
fn no_false_alarm_in_ten_thousand_samples_of_an_unchanged_robot() {
    let (mut r, _, config) = calibrated("steady", 2, "");
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let from = r.fed.len();
    for s in rig().random(&mut rng, 10_000).samples {
        r.feed(&s);
    }
    assert_eq!(r.fed.len() - from, 10_000);
    assert!(r.find(from, |e| matches!(e, Event::Alarm { .. })).is_none(), "{:?}", r.find(from, |_| true));
    assert_eq!(r.sup.state(), State::Monitoring);
    assert_eq!(r.sup.active().unwrap().version, 1);
    assert!(r.sup.buffer().len() <= config.buffer.capacity);
    std::fs::remove_dir_all(&config.state_dir).unwrap();
}

#[test]
fn a_candidate_worse_on_the_held_out_samples_is_never_promoted() {
    // A tool gripped and released again: the adaptation trains on tool samples, but the
    // held-out recent samples are of the bare arm, which the active model still fits.
    let (mut r, _, config) = calibrated("worse", 3, "");
    let rig = rig();
    let tooled = Rig { robot: rig.robot.with_tool(tool_offset(100.0)), ..rig.clone() };
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let grip = r.fed.len();
    let mut tool = tooled.random(&mut rng, 100).samples.into_iter();
    let change_seq = loop {
        r.feed(&tool.next().unwrap());
        if let Some((_, Event::Alarm { change_seq, .. })) = r.find(grip, |e| matches!(e, Event::Alarm { .. }))
        {
            break *change_seq as usize;
        }
    };
    while r.fed.len() - change_seq < config.promotion.train_samples {
        r.feed(&tool.next().unwrap());
    }
    let release = r.fed.len();
    for s in rig.random(&mut rng, config.promotion.holdout_samples).samples {
        r.feed(&s);
    }
    // The candidate (the tool) misses every held-out sample: set aside as a later change,
    // the release, where the adaptation starts again.
    let later = r.find(release, |e| matches!(e, Event::Alarm { .. }));
    assert!(
        matches!(later, Some((_, Event::Alarm { change_seq, .. })) if *change_seq == release as u64),
        "{:?}",
        &r.events[r.events.len().saturating_sub(6)..]
    );
    assert!(r.find(grip, |e| matches!(e, Event::Activated { .. })).is_none());
    assert_eq!(r.sup.active().unwrap().version, 1);
    assert!(r.sup.previous().is_none());
    let on_disk = calib::formats::json::parse_model(
        &std::fs::read_to_string(config.state_dir.join("active.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(on_disk.version, 1);
    std::fs::remove_dir_all(&config.state_dir).unwrap();
}

#[test]
fn approval_holds_the_candidate_then_rollback_restores_the_previous_model() {
    let (mut r, _, config) = calibrated("approve", 4, "");
    let mut config = config;
    config.promotion.require_approval = true;
    // Reopen with approval required: resumes model 1 and the buffer.
    r.sup.persist_buffer().unwrap();
    let buffered = r.sup.buffer().len();
    drop(r);
    let cams = stereo_data(&rig(), 4).2.cameras;
    let mut r = Replay::open(&config, cams.clone());
    assert_eq!(r.sup.active().unwrap().version, 1);
    assert_eq!(r.sup.buffer().len(), buffered);
    assert_eq!(r.sup.state(), State::Monitoring);

    let tooled = Rig { robot: nico_arm().with_tool(tool_offset(100.0)), ..rig() };
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for s in tooled.random(&mut rng, 40).samples {
        r.feed(&s);
        if r.sup.candidate().is_some() {
            break;
        }
    }
    let held = r.sup.candidate().expect("a candidate is held").version;
    assert_eq!(held, 2);
    assert_eq!(r.sup.active().unwrap().version, 1, "not promoted without approval");
    assert!(config.state_dir.join("candidate.json").exists());
    // A restart keeps the held candidate.
    drop(r);
    let mut r = Replay::open(&config, cams);
    assert_eq!(r.sup.candidate().map(|c| c.version), Some(2));
    assert_eq!(r.sup.state(), State::Adapting);

    let stale = r.sup.approve(1).unwrap_err().to_string();
    assert!(stale.contains("expected model 1") && stale.contains("candidate is model 2"), "{stale}");
    assert_eq!(r.sup.active().unwrap().version, 1, "a mismatched approval changes nothing");
    assert_eq!(r.sup.approve(2).unwrap(), 2);
    assert_eq!(r.sup.active().unwrap().version, 2);
    assert!(!config.state_dir.join("candidate.json").exists());
    assert!(matches!(r.sup.approve(0), Err(daemon::supervisor::CommandError::NoCandidate)));
    let v1 = r.sup.previous().unwrap().calibration.model.clone();
    assert!(r.sup.rollback(1).is_err(), "model 2 is active, not 1");
    assert_eq!(r.sup.rollback(0).unwrap(), 3);
    let a = r.sup.active().unwrap();
    assert_eq!((a.version, a.parent), (3, 1));
    assert_eq!(a.calibration.model.chain, v1.chain);
    assert_eq!(r.sup.previous().unwrap().version, 2);
    drop(r);
    let store = daemon::persist::StateDir::open(&config.state_dir).unwrap().load();
    assert_eq!(store.active.unwrap().version, 3);
    assert_eq!(store.previous.unwrap().version, 2);
    std::fs::remove_dir_all(&config.state_dir).unwrap();
}

/// A robot that arrives with a URDF: the UR5e-like arm of `sim::ur5e` (Universal Robots'
/// published DH table in ur_description's style), imported as `ecoself import-urdf` does,
/// (without `--tolerances`) is the daemon's nominal model. The real arm is that nominal
/// perturbed by `calib::nominal::Tolerances::default()` (σ 1 mm lengths, 2 mrad angles,
/// 5 mrad encoder zeros); the cameras are exact and pinned: the
/// daemon monitors, finds the nominal wrong, calibrates to the real arm, monitors it without
/// alarms, and adapts after a tool grip.
#[test]
fn a_daemon_started_from_an_imported_urdf_calibrates_monitors_and_adapts() {
    let nominal_robot = sim::ur5e::robot();
    let cameras = sim::ur5e::stereo_rig(&nominal_robot);
    // What `ecoself import-urdf --cameras` writes, read back as the daemon reads `nominal_model`.
    let imported = calib::formats::urdf::import::read(&sim::ur5e::urdf(), "world", "marker").unwrap();
    let model = Model { chain: imported.chain, cameras: cameras.clone() };
    let pinned = model.gauge_pins(calib::cpa::CpaOptions::default().parallel_tolerance);
    let cal = pipeline::Calibration { model, stages: vec![], covariance: None, pinned };
    let nominal = json::parse_model(&json::write_model(&cal, 0, 0)).unwrap();
    assert_eq!(nominal.calibration.model.chain, nominal_robot.chain);

    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let tol = calib::nominal::Tolerances::default();
    let mut truth = nominal_robot.clone();
    let chain = &truth.chain;
    let pins = chain.gauge_pins(calib::cpa::CpaOptions::default().parallel_tolerance);
    let delta: Vec<f64> = (0..chain.dim())
        .map(|i| {
            let name = chain.parameter_name(i);
            let field = name.rsplit('.').next().unwrap();
            // The tolerances the nominal model states (gears exact).
            let sigma = match field {
                "rx" | "ry" | "rz" | "alpha" | "beta" => tol.angle_rad,
                "tx" | "ty" | "tz" | "d" | "r" | "x" | "y" | "z" => tol.length_mm,
                "offset" => tol.offset_rad * chain.joints[(i - 6) / 6].gear.abs(),
                _ => 0.0,
            };
            if pins[i] {
                0.0
            } else {
                // Uniform with standard deviation `sigma`.
                rng.gen_range(-1.0..1.0) * sigma * 3f64.sqrt()
            }
        })
        .collect();
    truth.chain.retract(&delta);
    let rig = Rig {
        robot: truth.clone(),
        cameras: cameras.clone(),
        noise: Noise::realistic(),
        visibility: sim::sampling::Visibility::AllCameras,
    };
    let test = rig.random(&mut rng, 200);
    let nominal_errors = Errors::of(&nominal.calibration.model, &test);

    // The cameras are calibrated (given exactly here): the daemon holds them.
    let config = config_for(6, &state_dir("ur5e"), "", "pins = [\"cameras\"]");
    let mut r = Replay::open_from(&config, cameras.clone(), Some(nominal));
    assert_eq!(r.sup.state(), State::Monitoring, "monitoring the nominal model from the start");
    for s in rig.random(&mut rng, 400).samples {
        r.feed(&s);
        if r.sup.active().unwrap().version >= 1 && r.sup.state() == State::Monitoring {
            break;
        }
    }
    let (alarm_at, _) =
        r.find(0, |e| matches!(e, Event::Alarm { .. })).expect("the nominal model's error is detected");
    let (calibrated_at, _) = r
        .find(0, |e| matches!(e, Event::Activated { version: 1 }))
        .expect("a model of the real arm is promoted");
    let calibrated = Errors::of(&r.sup.active().unwrap().calibration.model, &test);
    // The floor: the real arm's own model on the same noisy test pixels.
    let floor = Errors::of(&Model { chain: truth.chain.clone(), cameras: cameras.clone() }, &test);
    println!(
        "ur5e: nominal {:.3} px / {:.3} mm; alarm after {alarm_at} samples, model 1 after {calibrated_at}: \
         {:.3} px / {:.3} mm; the real arm's own model {:.3} px",
        nominal_errors.px().mean,
        nominal_errors.mm().mean,
        calibrated.px().mean,
        calibrated.mm().mean,
        floor.px().mean
    );
    // Model 1 removes most of the nominal model's excess error over the floor, in pixels
    // and in 3D.
    let excess = |e: &Errors| e.px().mean - floor.px().mean;
    assert!(
        excess(&calibrated) < 0.5 * excess(&nominal_errors),
        "{} vs nominal {}",
        calibrated.px(),
        nominal_errors.px()
    );
    assert!(
        calibrated.mm().mean < 0.75 * nominal_errors.mm().mean,
        "{} vs nominal {}",
        calibrated.mm(),
        nominal_errors.mm()
    );

    // Monitoring the real arm: no alarm.
    let from = r.fed.len();
    for s in rig.random(&mut rng, 300).samples {
        r.feed(&s);
    }
    let settled = r.sup.active().unwrap().version;
    assert!(
        r.find(from + 50, |e| matches!(e, Event::Alarm { .. })).is_none(),
        "false alarm: {:?}",
        &r.events[r.events.len().saturating_sub(5)..]
    );
    assert_eq!(r.sup.state(), State::Monitoring);

    // A tool grip is detected and adapted to.
    let tooled = Rig { robot: truth.with_tool(tool_offset(100.0)), ..rig.clone() };
    let grip = r.fed.len();
    for s in tooled.random(&mut rng, 60).samples {
        r.feed(&s);
        if r.sup.active().unwrap().version > settled {
            break;
        }
    }
    let (tool_alarm, _) = r.find(grip, |e| matches!(e, Event::Alarm { .. })).expect("the grip is detected");
    let (adapted_at, _) =
        r.find(grip, |e| matches!(e, Event::Activated { .. })).expect("adapted to the tool");
    let tool_test = tooled.random(&mut rng, 200);
    let adapted = Errors::of(&r.sup.active().unwrap().calibration.model, &tool_test);
    let before = Errors::of(&r.sup.previous().unwrap().calibration.model, &tool_test);
    println!(
        "ur5e tool: alarm after {} samples, adapted after {}: {:.3} px / {:.3} mm (unadapted {:.2} px)",
        tool_alarm - grip,
        adapted_at - grip,
        adapted.px().mean,
        adapted.mm().mean,
        before.px().mean
    );
    assert!(tool_alarm - grip <= 10, "alarm after {} samples", tool_alarm - grip);
    assert!(adapted.px().mean < 0.2 * before.px().mean, "{} vs unadapted {}", adapted.px(), before.px());
    std::fs::remove_dir_all(&config.state_dir).unwrap();
}

/// Issue 14, item 2: with `target_sigma_px`, a controller that drives what `next_pose` asks
/// for gets proposed poses after the arcs (inside the configured ranges), and model 1 as soon
/// as its own predicted pixel σ meets the target, from at most 60 poses (`random_samples`
/// caps the rest): 5 poses per arc, a 0.3 px target. Over 4 seeds, pooled, about as good
/// in pixels as the oracle on the arcs and 200 random poses of that workspace.
#[test]
fn proposed_poses_give_a_first_model_from_at_most_60_poses() {
    let rig = rig();
    let runs = [3, 11, 12, 13].map(|seed| {
        let cams = stereo_data(&rig, seed).2.cameras;
        first_model_from_proposed_poses("proposed", &rig, cams, 5, 0.3, seed)
    });
    assert_pooled_within_the_oracle("nico", runs);
}

/// The same on a 6-joint arm with three parallel axes (`sim::camera_quality::robots`), its
/// cameras as typically calibrated: 4 poses per arc (25 poses with home) leave 35 for
/// proposals, a 0.4 px target.
#[test]
fn proposed_poses_give_a_first_model_from_at_most_60_poses_on_six_joints() {
    let robot = sim::camera_quality::robots().pop().expect("the 6-joint arm");
    assert_eq!(robot.chain.joint_count(), 6);
    let rig = Rig::stereo(robot, Noise::realistic());
    let runs = [7, 11, 12, 13].map(|seed| {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let cams =
            sim::camera_quality::given_cameras(&rig.cameras, sim::camera_quality::Quality::Typical, &mut rng);
        first_model_from_proposed_poses("proposed6", &rig, cams, 4, 0.4, seed)
    });
    assert_pooled_within_the_oracle("6 joints", runs);
}

/// One seed's first model and its oracle's errors, and whether the target (not the count)
/// made it.
struct FirstModel {
    ours: Errors,
    oracle: Errors,
    by_target: bool,
}

/// Pooled over the seeds: pixels within 1.1× the oracle's, and most seeds by the target. 3D
/// is printed, not asserted: over these seeds 0.4–3× the oracle's per seed, the given
/// cameras' focal error, which pixels barely observe (docs/daemon.md).
fn assert_pooled_within_the_oracle<const N: usize>(robot: &str, runs: [FirstModel; N]) {
    let (mut ours, mut oracle) = (Errors::default(), Errors::default());
    let by_target = runs.iter().filter(|r| r.by_target).count();
    for r in runs {
        ours.append(r.ours);
        oracle.append(r.oracle);
    }
    println!("{robot}, pooled over {N} seeds: {}; {by_target} by the target", ours.versus(&oracle));
    assert!(ours.px().mean <= 1.1 * oracle.px().mean, "{}", ours.versus(&oracle));
    assert!(2 * by_target > N, "{by_target} of {N} by the target");
}

/// Drives `rig` as a controller would that knows only `next_pose` (arcs of `arc_samples`
/// poses over the middle 40 % of each joint's range, then the proposals), until model 1;
/// asserts it came from at most 60 poses, all proposals within the ranges; returns its
/// errors and the oracle's on 100 test poses of that workspace.
fn first_model_from_proposed_poses(
    tag: &str,
    rig: &Rig,
    cams: Vec<Camera>,
    arc_samples: usize,
    target: f64,
    seed: u64,
) -> FirstModel {
    let robot = &rig.robot;
    let n = robot.chain.joint_count();
    let (ranges, config) = proposing_config(&format!("{tag}-{seed}"), robot, arc_samples, target);
    let arcs = 1 + n * arc_samples;
    let mut r = Replay::open(&config, cams.clone());
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let angles = |q: &[f64]| q.iter().zip(&robot.chain.joints).map(|(q, j)| j.angle(*q)).collect::<Vec<_>>();
    let (mut proposed, mut unseen) = (0, 0);
    while r.sup.active().is_none() && r.fed.len() < 400 {
        let pose = r.sup.next_pose();
        let s = match &pose {
            Pose::Home(Some(q)) | Pose::Arc { q, .. } => rig.observe(&mut rng, Tag::Random, &angles(q)),
            Pose::Proposed { q } => {
                proposed += 1;
                for (x, (lo, hi)) in q.iter().zip(&ranges) {
                    assert!(lo <= x && x <= hi, "proposed {q:?} outside {ranges:?}");
                }
                rig.observe(&mut rng, Tag::Random, &angles(q))
            }
            Pose::Anywhere => rig.random(&mut rng, 1).samples.pop().map(|s| (s, Default::default())),
            Pose::Home(None) | Pose::Nothing => panic!("{pose:?} with home configured and no model"),
        };
        match s {
            Some((s, _)) => r.feed(&s),
            None => unseen += 1,
        }
    }
    let fed = r.fed.len();
    let why = r.events.iter().find_map(|(_, e)| match e {
        Event::Transition { to: State::Calibrated, reason, .. } => Some(reason.clone()),
        _ => None,
    });
    println!("{tag} seed {seed}: model 1 after {fed} poses ({proposed} proposed, {unseen} not seen by the rig): {why:?}");
    assert_eq!(r.sup.active().map(|a| a.version), Some(1), "not calibrated after {fed} poses");
    let model = &r.sup.active().unwrap().calibration.model;
    let (ours, oracle) = against_the_oracle(rig, &cams, &r.fed[..arcs], model, &mut rng);
    println!("{tag} seed {seed}: {}", ours.versus(&oracle));
    assert!(proposed > 0, "proposals after the arcs");
    // Provisional fits are not estimation failures, whether or not one failed.
    assert_eq!(r.sup.faults().estimation_failures, 0);
    assert!(!r.events.iter().any(|(_, e)| matches!(e, Event::EstimationFailed { .. })));
    assert!(fed <= 60, "at most 60 poses: {fed}");
    std::fs::remove_dir_all(&config.state_dir).unwrap();
    FirstModel { ours, oracle, by_target: why.is_some_and(|w| w.contains("predicted pixel σ")) }
}

/// The middle 40 % of each joint's range (`sim::next_pose::middle_ranges`), and a configuration for `robot`
/// with its home configured, arcs of `arc_samples` poses within those ranges, proposals
/// after them until the predicted pixel σ meets `target`, and at most 60 poses in all.
fn proposing_config(
    tag: &str,
    robot: &sim::robots::Robot,
    arc_samples: usize,
    target: f64,
) -> (Vec<(f64, f64)>, Config) {
    let n = robot.chain.joint_count();
    let home = robot.readings(&robot.home_angles());
    let ranges = middle_ranges(robot);
    let limits: Vec<String> = ranges.iter().map(|(a, b)| format!("[{a}, {b}]")).collect();
    let calibration = format!(
        "home_q = {home:?}\narc_limits_rad = [{}]\ntarget_sigma_px = {target}\narc_samples = {arc_samples}\nrandom_samples = {}",
        limits.join(", "),
        60 - (1 + n * arc_samples)
    );
    (ranges, config_for(n as u32, &state_dir(tag), "", &calibration))
}

/// Issue 14 end to end in the daemon's loop: a controller that holds each pose 300 ms and,
/// as it leaves, drives to the pose the needs name (`DaemonLoop::needs`, what
/// `ecoself/needs` publishes), its joints through the CAN decoder and its camera frames
/// through the detection validator, the aligner and the pose grouper, in virtual time. It
/// waits for no acknowledgment, so the pose it leaves is not yet a sample (a pose ends
/// once the arm has moved on): the needs count the pose being held (`PoseGrouper::seeing`),
/// or each arc target and each proposal would be asked for twice. Model 1 from at most 60
/// poses on every seed, each pose exactly one sample, never sent back to the pose it held,
/// every proposal within the ranges; pooled over 4 seeds within 1.1× the oracle in pixels
/// (as `proposed_poses_give_a_first_model_from_at_most_60_poses`, which feeds the
/// supervisor samples directly).
#[test]
fn a_controller_following_the_needs_as_it_leaves_each_pose_gets_model_1_from_at_most_60_poses() {
    let rig = rig();
    let runs =
        [3, 11, 12, 13].map(|seed| follow_the_needs(&rig, stereo_data(&rig, seed).2.cameras, 5, 0.3, seed));
    assert_followed_within_the_oracle("nico", runs);
}

/// The same on the 6-joint arm with three parallel axes, its cameras as typically
/// calibrated, 4 poses per arc and a 0.4 px target (as
/// `proposed_poses_give_a_first_model_from_at_most_60_poses_on_six_joints`).
#[test]
fn a_controller_following_the_needs_gets_model_1_from_at_most_60_poses_on_six_joints() {
    let robot = sim::camera_quality::robots().pop().expect("the 6-joint arm");
    let rig = Rig::stereo(robot, Noise::realistic());
    let runs = [7, 11, 12, 13].map(|seed| {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let cams =
            sim::camera_quality::given_cameras(&rig.cameras, sim::camera_quality::Quality::Typical, &mut rng);
        follow_the_needs(&rig, cams, 4, 0.25, seed)
    });
    assert_followed_within_the_oracle("6 joints", runs);
}

/// Pooled over the seeds: pixels within 1.1× the oracle's, and most seeds by the target.
fn assert_followed_within_the_oracle<const N: usize>(robot: &str, runs: [(Errors, Errors, bool); N]) {
    let (mut ours, mut oracle, mut by_target) = (Errors::default(), Errors::default(), 0);
    for (o, r, target) in runs {
        ours.append(o);
        oracle.append(r);
        by_target += usize::from(target);
    }
    println!(
        "{robot} following the needs, pooled over {N} seeds: {}; {by_target} by the target",
        ours.versus(&oracle)
    );
    assert!(ours.px().mean <= 1.1 * oracle.px().mean, "{}", ours.versus(&oracle));
    assert!(2 * by_target > N, "{by_target} of {N} by the target");
}

/// One seed of the tests above, arcs of `arc_samples` poses and a `target` (px): model 1's
/// errors and the oracle's, and whether the target (not the count) made it.
fn follow_the_needs(
    rig: &Rig,
    cams: Vec<Camera>,
    arc_samples: usize,
    target: f64,
    seed: u64,
) -> (Errors, Errors, bool) {
    use daemon::simulate::{mock_loop, Pace, Player};
    use shm_types::NextPose;
    use sim::publish::{RobotScenario, Timing};
    let robot = &rig.robot;
    let n = robot.chain.joint_count();
    let (ranges, config) = proposing_config(&format!("follow-{n}-{seed}"), robot, arc_samples, target);
    let home = robot.readings(&robot.home_angles());
    let start = 1_000_000_000;
    let mut l = mock_loop(&config, cams.clone()).unwrap();
    let mut p = Player::new(&config, start, Pace::Virtual).unwrap();
    let timing = Timing { rest_ns: 300_000_000, move_ns: 200_000_000 };
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut s = RobotScenario::new(rig, vec![home.clone()], timing, start, seed).with_rest_noise(REST_SHARE);
    let mut t = start;
    let mut proposed = 0;
    loop {
        p.play(&mut l, &s, t, s.end_ns(), None, |_, _| {});
        t = s.end_ns();
        let poses = s.poses().len();
        if l.supervisor().active().is_some() || poses >= 80 {
            break;
        }
        // Leaving the last pose: every pose before it is a sample, it is not yet.
        let held = s.poses().last().unwrap().clone();
        assert_eq!(l.supervisor().samples_total(), poses as u64 - 1, "seed {seed}: one sample a pose");
        let needs = l.needs();
        let (next, kind) = sim::publish::pose_for(&needs, &home, &ranges, &mut rng);
        match kind {
            Some(NextPose::Proposed) => {
                proposed += 1;
                let inside = next.iter().zip(&ranges).all(|(x, (lo, hi))| lo <= x && x <= hi);
                assert!(inside, "seed {seed}: proposed {next:?} outside {ranges:?}");
            }
            Some(NextPose::Home | NextPose::Arc | NextPose::Anywhere) => {}
            other => panic!("seed {seed}: {other:?} with no model after {poses} poses"),
        }
        assert!(
            next.iter().zip(&held).any(|(a, b)| (a - b).abs() > 1e-3),
            "seed {seed}: sent back to the pose held, {held:?} ({:?})",
            NextPose::from_code(needs.next_kind)
        );
        s = s.then(next);
    }
    let poses = s.poses().len();
    let active =
        l.supervisor().active().unwrap_or_else(|| panic!("seed {seed}: no model 1 after {poses} poses"));
    let fitted = active.fitted.expect("fitted on buffered samples").count;
    let why = p.events.iter().find_map(|(_, e)| match e {
        Event::Transition { to: State::Calibrated, reason, .. } => Some(reason.clone()),
        _ => None,
    });
    println!("follow seed {seed}: model 1 on {fitted} poses ({poses} driven, {proposed} proposed): {why:?}");
    assert!(fitted <= 60 && proposed > 0, "seed {seed}: {fitted} poses, {proposed} proposed");
    let entries = l.supervisor().buffer().entries();
    let arcs: Vec<Sample> = entries
        .iter()
        .filter(|e| matches!(e.sample.tag, Tag::Home | Tag::Arc(_)))
        .map(|e| e.sample.clone())
        .collect();
    assert_eq!(
        arcs.len(),
        1 + n * arc_samples,
        "seed {seed}: home and {arc_samples} poses an arc, each once"
    );
    let (ours, oracle) = against_the_oracle(rig, &cams, &arcs, &active.calibration.model, &mut rng);
    println!("follow seed {seed}: {}", ours.versus(&oracle));
    std::fs::remove_dir_all(&config.state_dir).unwrap();
    (ours, oracle, why.is_some_and(|w| w.contains("predicted pixel σ")))
}
