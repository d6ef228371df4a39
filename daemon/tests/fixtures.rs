//! The recorded fixtures under `tests/data/`: live runs of the service in the test VM (the
//! simulated Nico arm on a kernel vcan interface and the camera process over iceoryx2,
//! recorded by `ecoself record`; `tests/data/make-fixtures.sh`), replayed here with the
//! configuration each carries, no VM needed. Each must reproduce the models the live daemon
//! published (1e-9) with no skipped message, and show what the run is about:
//!
//! - `first-calibration`: model 1 from scratch within 1.2× of the oracle (LM from the truth
//!   on the same samples) in pixels; the faults mid-way (500 malformed detections, 200
//!   malformed CAN frames, the camera process killed and restarted a second later) counted
//!   exactly, with sampling going on after them and no alarm; frames taken while the arm
//!   moved refused;
//! - `tool-grip`: no alarm before the grip, the alarm within the CUSUM's delay of 5 poses
//!   of it, model 2 promoted on at most 30 samples, holding a tool about 100 mm long;
//! - `camera-knocked`: camera 2 turned by 0.7°: the alarm within 5 poses, model 2
//!   promoted on at most 30 with camera 2 turned by the knock (within 0.1°) and camera 1's
//!   pose unchanged, its first stage naming the change.
//!
//! The first is also replayed twice to the same bits. The scenarios' arguments are beside
//! the recordings (`*.scenario`), so the grip or knock is placed in the sample sequence.

mod common;

use std::path::{Path, PathBuf};

use calib::drift::CusumConfig;
use calib::model::Model;
use calib::pipeline::{CameraPrior, Options};
use clap::Parser;
use common::dir_snapshot;
use daemon::config::Config;
use daemon::persist::StateDir;
use daemon::replay::{recording_files, replay, ReplayOptions, Replayed};
use daemon::service::Startup;
use daemon::supervisor::Event;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sim::experiments::{oracle_full_prior, Errors};
use sim::publish::NicoGrip;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data").join(name)
}

#[derive(Parser)]
struct Scenario {
    #[command(flatten)]
    grip: NicoGrip,
}

/// The scenario a fixture was recorded from, and the replay into a fresh state directory.
fn replayed(name: &str, tag: &str) -> (NicoGrip, PathBuf, Replayed) {
    replayed_with(name, tag).0
}

/// [`replayed`], with the configuration the recording carries.
fn replayed_with(name: &str, tag: &str) -> ((NicoGrip, PathBuf, Replayed), Config) {
    let args = std::fs::read_to_string(fixture(&format!("{name}.scenario"))).unwrap();
    let grip = Scenario::parse_from(std::iter::once("scenario").chain(args.split_whitespace())).grip;
    let path = fixture(&format!("{name}.mcap"));
    let meta = recording::read_metadata(&path).unwrap();
    assert_eq!(meta.get("source").map(String::as_str), Some("ecoself record (live)"), "{meta:?}");
    let dir = std::env::temp_dir().join(format!("ecoself-fixture-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let s = Startup::embedded(&meta, &path, dir.clone()).unwrap();
    let config = s.config.clone();
    let r =
        replay(&s.config, s.cameras, s.nominal, &recording_files(&path), ReplayOptions::default()).unwrap();
    print!("{name}: {}", r.report());
    for (file, stats) in &r.files {
        assert_eq!(stats.skipped(), 0, "{}: {stats:?}", file.display());
        assert!(stats.truncated.is_none(), "{}: {stats:?}", file.display());
    }
    assert!(r.followed_recording && r.misplaced.is_empty(), "{:?}", r.misplaced);
    let recorded: Vec<u64> = r.recorded_models.iter().map(|m| m["model_version"].as_u64().unwrap()).collect();
    let ours: Vec<u64> = r.published.iter().map(|m| m.model_version).collect();
    assert_eq!(ours, recorded, "the live daemon's model versions");
    for (version, c) in r.compare_models(1e-9) {
        c.unwrap_or_else(|e| panic!("{name}, model {version}: {e}"));
    }
    ((grip, dir, r), config)
}

/// The change at pose `from` of the scenario (the arm's arrival there) must be alarmed
/// within the CUSUM's delay in poses (the samples of one rest add one pose's evidence,
/// `calib::drift`) and model 2 promoted on the evidence of at most 30 samples after it: the
/// samples it was trained on and the held-out ones its promotion was judged on (as the VM
/// test counts them; under the emulated CPU the result itself landed a few samples later).
fn change(r: &Replayed, dir: &Path, config: &Config, grip: &NicoGrip, from: usize) {
    let (scenario, _) = grip.scenario();
    let at = r.samples_by(scenario.arrival_ns(from));
    let alarm = r
        .events
        .iter()
        .find(|e| matches!(e.event, Event::Alarm { .. }))
        .map(|e| e.samples)
        .expect("an alarm");
    let v2 = r.published.iter().find(|m| m.model_version == 2).expect("model 2");
    let evidence = r.samples_by(v2.samples_last_ns) + config.promotion.holdout_samples as u64 - at;
    assert!(alarm > at, "no alarm before the change (at sample {at}): alarm at {alarm}");
    // The poses of the scenario seen since the change up to the alarming sample (sequence
    // numbers `at` to `alarm − 1`; a pose all of whose frames were refused adds no evidence).
    let buffer = StateDir::open(dir).unwrap().load().buffer.expect("buffer.json").0;
    let seen = scenario.poses_seen(buffer.iter().filter(|e| (at..alarm).contains(&e.seq)).map(|e| e.time_ns));
    let poses = seen.len();
    let delay = CusumConfig::for_false_alarm_interval(config.drift.false_alarm_interval).detection_delay();
    println!(
        "change at sample {at}: alarm after {} samples, at the {poses}th pose seen since, scenario poses {seen:?} (the CUSUM's delay: {delay}); model 2 on the evidence of {evidence} samples after it",
        alarm - at
    );
    assert!(poses <= delay, "alarm at the {poses}th pose seen since the change");
    assert!(evidence <= 30, "model 2 on the evidence of {evidence} samples after the change");
}

#[test]
fn the_first_calibration_replays_within_the_oracle_counts_the_bad_input_and_twice_to_the_same_bits() {
    let (grip, dir, r) = replayed("first-calibration", "a");
    let c = r.inputs;
    assert_eq!(c.det_malformed + c.det_non_finite + c.det_unknown_camera, 500, "{c:?}");
    assert_eq!(c.can_malformed, 200, "{c:?}");
    let scenario = grip.scenario().0;
    // The camera process was killed at pose 70 for a second (about 7 poses).
    let (killed, later) = (r.samples_by(scenario.arrival_ns(70)), r.samples_by(scenario.arrival_ns(90)));
    assert!(later > killed + 5, "sampling went on after the camera restart: {killed} → {later}");
    assert!(!r.events.iter().any(|e| matches!(e.event, Event::Alarm { .. })), "no alarm from the faults");
    assert!(r.aligned.too_fast > 0, "frames while the arm moved are refused: {:?}", r.aligned);
    assert_eq!(r.published.first().map(|m| m.model_version), Some(1));
    let state = StateDir::open(&dir).unwrap().load();
    let v1 = state.active.expect("active.json").calibration;
    let snapshot = &r.published[0];
    let fitted: Vec<_> = state
        .buffer
        .expect("buffer.json")
        .0
        .into_iter()
        .filter(|e| (snapshot.samples_first_ns..=snapshot.samples_last_ns).contains(&e.time_ns))
        .map(|e| e.sample)
        .collect();
    assert_eq!(fitted.len() as u64, snapshot.samples_fitted, "the fitted samples are in the buffer");
    let rig = NicoGrip::rig();
    let test = rig.random(&mut ChaCha8Rng::seed_from_u64(3), 100);
    let opts = Options { camera_prior: Some(CameraPrior::Chessboard), ..Options::default() };
    let oracle = oracle_full_prior(&rig.robot, &v1.model.cameras, &fitted, &opts);
    Errors::of(&v1.model, &test).assert_within(&Errors::of(&oracle, &test), 1.2, "model 1 of the fixture");

    let (_, dir_b, _) = replayed("first-calibration", "b");
    assert_eq!(dir_snapshot(&dir), dir_snapshot(&dir_b), "two replays wrote different state");
    std::fs::remove_dir_all(&dir).unwrap();
    std::fs::remove_dir_all(&dir_b).unwrap();
}

#[test]
fn the_tool_grip_is_alarmed_and_adapted_within_the_sample_budget() {
    let ((grip, dir, r), config) = replayed_with("tool-grip", "grip");
    change(&r, &dir, &config, &grip, grip.scenario().1);
    let (v1, v2) = (&r.published[0], r.published.iter().find(|m| m.model_version == 2).unwrap());
    let moved = v2.tool_mm.iter().zip(&v1.tool_mm).map(|(a, b)| (a - b).powi(2)).sum::<f64>().sqrt();
    println!("the tool point moved {moved:.1} mm");
    assert!((moved - grip.tool_mm).abs() < 15.0, "a {} mm tool: moved {moved} mm", grip.tool_mm);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_knocked_camera_is_alarmed_found_and_relearnt_within_the_sample_budget() {
    let ((grip, dir, r), config) = replayed_with("camera-knocked", "knock");
    change(&r, &dir, &config, &grip, grip.scenario().1);
    let state = StateDir::open(&dir).unwrap().load();
    let models: Vec<_> = [state.previous, state.active].into_iter().flatten().collect();
    let file = |v: u64| models.iter().find(|m| m.version == v).expect("in the state dir");
    let (v1, v2) = (&file(1).calibration, &file(2).calibration);
    let stages: Vec<&str> = file(2).stages.iter().map(|s| s.name.as_str()).collect();
    let turn = |m: &Model, k: usize| {
        let r = v1.model.cameras[k].rotation.transpose() * m.cameras[k].rotation;
        nalgebra::Rotation3::from_matrix(&r).angle().to_degrees()
    };
    println!(
        "model 2: camera 1 turned {:.3}°, camera 2 {:.3}° (knocked {}°); stages {stages:?}",
        turn(&v2.model, 0),
        turn(&v2.model, 1),
        grip.knock_deg
    );
    assert_eq!(stages.first(), Some(&"camera 2 moved"), "{stages:?}");
    assert!((turn(&v2.model, 1) - grip.knock_deg).abs() < 0.1);
    assert!(turn(&v2.model, 0) < 1e-9, "camera 1 is the world frame");
    std::fs::remove_dir_all(&dir).unwrap();
}
