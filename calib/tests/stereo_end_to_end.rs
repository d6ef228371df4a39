//! The paper's pipeline from nothing: calibrate the stereo pair from chessboard views, then
//! learn the arm through those cameras.

use calib::camera::Camera;
use calib::pipeline;
use calib::stereo::{calibrate, Board, Options};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sim::board::{image_sizes, render, Placement};
use sim::robots::nico_arm;
use sim::sampling::{Dataset, Noise, Rig, Visibility};

const BOARD: Board = Board { rows: 7, cols: 9, square: 28.0 };

/// Cameras calibrated from simulated board views of the true rig.
fn board_calibrated(truth: &[Camera], noise_px: f64, seed: u64) -> Vec<Camera> {
    let placement = Placement { views: 20, noise_px, ..Placement::default() };
    let views = render(truth, &BOARD, &placement, &mut ChaCha8Rng::seed_from_u64(seed));
    calibrate(&views.corners, &BOARD, &image_sizes(truth), &Options::default()).unwrap().cameras
}

/// Mean 3D prediction error (mm) of the arm learnt through `cameras`, on test poses.
fn arm_error(rig: &Rig, cameras: &[Camera], seed: u64, opts: &pipeline::Options) -> f64 {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut train = rig.cpa(&mut rng, 15, false);
    train.extend(rig.random(&mut rng, 100));
    let test: Dataset = rig.random(&mut rng, 100);
    let cal = pipeline::calibrate(&train.samples, 4, Some(cameras), opts).unwrap();
    let errors: Vec<f64> = test
        .samples
        .iter()
        .zip(&test.truth)
        .map(|(s, x)| (cal.model.predict_point(&s.q) - x).norm())
        .collect();
    errors.iter().sum::<f64>() / errors.len() as f64
}

#[test]
fn arm_learnt_through_board_calibrated_cameras_is_exact_without_noise() {
    let truth = sim::cameras::stereo_rig();
    let cameras = board_calibrated(&truth, 0.0, 1);
    let rig =
        Rig { robot: nico_arm(), cameras: truth, noise: Noise::none(), visibility: Visibility::AllCameras };
    let err = arm_error(&rig, &cameras, 2, &pipeline::Options::default());
    assert!(err < 1e-6, "mean 3D error {err:e} mm");
}

/// With realistic arm-data noise and 0.2 px board detections (20 views), the kinematic
/// stage through the board-calibrated cameras is within a small factor of what the true
/// cameras give (measured: 1.6–2.1 mm vs 0.8–1.1 mm over three seeds), and full-model
/// learning, which re-estimates the cameras from the arm, ends where it ends from the true
/// cameras (within 2 % over three seeds).
#[test]
fn arm_learnt_through_noisy_board_calibration_is_close_to_truth_cameras() {
    let truth = sim::cameras::stereo_rig();
    let cameras = board_calibrated(&truth, 0.2, 3);
    let rig = Rig {
        robot: nico_arm(),
        cameras: truth.clone(),
        noise: Noise::realistic(),
        visibility: Visibility::AllCameras,
    };
    let kinematic = pipeline::Options { full_model: false, ..pipeline::Options::default() };
    let (board, ideal) = (arm_error(&rig, &cameras, 4, &kinematic), arm_error(&rig, &truth, 4, &kinematic));
    assert!(
        board < 3.0 && board < 3.0 * ideal,
        "kinematic stage: {board} mm vs {ideal} mm with true cameras"
    );
    let full = pipeline::Options::default();
    let (board, ideal) = (arm_error(&rig, &cameras, 4, &full), arm_error(&rig, &truth, 4, &full));
    assert!((board - ideal).abs() < 0.1 * ideal, "full model: {board} mm vs {ideal} mm with true cameras");
}
