//! What the mock-driven end-to-end tests share: the configuration and the simulated robot
//! with a tool grip as a scenario (played by `daemon::replay`).

#![allow(dead_code)] // each test binary uses part of it

use calib::camera::Camera;
use daemon::config::Config;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sim::publish::RobotScenario;
use sim::robots::tool_offset;
use sim::sampling::{Noise, Rig};

pub const MS: u64 = 1_000_000;
pub const START_NS: u64 = 1_000 * MS;

/// A 4-joint ODrive configuration with its state in `dir` and `extra` settings (tables).
pub fn config_in(dir: &std::path::Path, extra: &str) -> Config {
    let joints: String =
        (1..=4).map(|n| format!("[[can.joints]]\nprotocol = \"odrive\"\nnode_id = {n}\n")).collect();
    let text = format!("state_dir = {dir:?}\ncameras_file = \"unused.json\"\n{extra}\n[can]\ninterface = \"vcan0\"\n{joints}");
    Config::parse(&text, std::path::Path::new("test.toml")).unwrap()
}

pub fn temp_state(tag: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("ecoself-e2e-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// The paper's robot with the stereo rig and realistic noise.
pub fn rig() -> Rig {
    Rig::nico_stereo(Noise::realistic())
}

/// CPA (15 per joint) and 160 random poses, then `tool_poses` random poses holding a 100 mm
/// tool; the imperfect cameras the daemon starts with; the index of the first tool pose.
pub fn grip_scenario(seed: u64, tool_poses: usize) -> (RobotScenario, Vec<Camera>, usize) {
    let rig = rig();
    let (scenario, grip) =
        RobotScenario::grip_protocol(&rig, seed, 15, 160, tool_poses, tool_offset(100.0), START_NS);
    let cameras =
        sim::cameras::chessboard_calibration(&rig.cameras, &mut ChaCha8Rng::seed_from_u64(seed + 1)).cameras;
    (scenario, cameras, grip)
}
