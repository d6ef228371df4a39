//! How often the drift monitor raises a false alarm on an unchanged robot that rests at each
//! pose: random poses of the Nico stereo rig, `per pose` samples at each (fresh
//! detection noise, 1 % gross outliers, the same readings), fed to the supervisor with a
//! model calibrated offline with the chessboard camera prior. Prints the alarms in
//! `SAMPLES` (30,000) samples for 1, 2, 4 and 16 samples per pose, over three seeds: a
//! rest's samples share the model's error at its pose, so the monitor counts them as one
//! pose's evidence (`calib::drift`), and the configured interval
//! (`drift.false_alarm_interval`, 10⁶ poses) should hold at every count.
//!
//!     cargo bench -p daemon --bench false_alarms [-- SAMPLES]

use calib::formats::json::ModelFile;
use calib::pipeline::{self, CameraPrior, Options};
use calib::samples::Tag;
use daemon::aligner::Aligned;
use daemon::config::Config;
use daemon::simulate::CAMERA_PERIOD_NS;
use daemon::supervisor::{Event, Supervisor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sim::experiments::stereo_data;
use sim::sampling::{Noise, Rig};

fn main() {
    let samples: usize = std::env::args().skip(1).find_map(|a| a.parse().ok()).unwrap_or(30_000);
    let rig = Rig::nico_stereo(Noise::realistic());
    println!("samples per pose | seed | poses | false alarms in {samples} samples (at sample)");
    for per_pose in [1, 2, 4, 16] {
        for seed in [8u64, 9, 10] {
            let (poses, alarms) = run(&rig, seed, per_pose, samples);
            println!("{per_pose:>16} | {seed:>4} | {poses:>5} | {} {alarms:?}", alarms.len());
        }
    }
}

/// (poses, the sample index of each alarm).
fn run(rig: &Rig, seed: u64, per_pose: usize, samples: usize) -> (usize, Vec<usize>) {
    let (train, _, calibration) = stereo_data(rig, seed);
    let opts = Options { camera_prior: Some(CameraPrior::Chessboard), ..Options::default() };
    let joints = rig.robot.limits.len();
    let cal = pipeline::calibrate(&train.samples, joints, Some(&calibration.cameras), &opts).unwrap();
    let nominal = ModelFile { version: 1, parent_version: 0, calibration: cal, stages: Vec::new() };
    let dir =
        std::env::temp_dir().join(format!("ecoself-false-alarms-{}-{seed}-{per_pose}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let can: String =
        (1..=joints).map(|n| format!("[[can.joints]]\nprotocol = \"odrive\"\nnode_id = {n}\n")).collect();
    let text =
        format!("state_dir = {dir:?}\ncameras_file = \"unused.json\"\n[can]\ninterface = \"vcan0\"\n{can}");
    let config = Config::parse(&text, std::path::Path::new("false_alarms.toml")).unwrap();
    let mut sup = Supervisor::open(&config, calibration.cameras.clone(), Some(nominal)).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(100 + seed);
    let (mut fed, mut poses, mut alarms) = (0, 0, Vec::new());
    while fed < samples {
        let angles: Vec<f64> = rig.robot.limits.iter().map(|&(lo, hi)| rng.gen_range(lo..hi)).collect();
        if rig.observe(&mut rng, Tag::Random, &angles).is_none() {
            continue;
        }
        poses += 1;
        for _ in 0..per_pose {
            let (s, _) = rig.observe(&mut rng, Tag::Random, &angles).expect("seen once, seen again");
            sup.on_sample(Aligned {
                time_ns: 1_000_000_000 + fed as u64 * CAMERA_PERIOD_NS,
                q: s.q,
                pixels: s.pixels,
                approach: s.approach,
                pixel_sigma: Vec::new(),
            });
            if sup.estimating() {
                sup.wait_estimator(std::time::Duration::from_secs(120));
            }
            fed += 1;
            if sup.take_events().iter().any(|e| matches!(e, Event::Alarm { .. })) {
                alarms.push(fed);
            }
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    (poses, alarms)
}
