//! Calibration of simulated stereo rigs from chessboard views against the known cameras.

use calib::camera::{Camera, Intrinsics};
use calib::stereo::{calibrate, Board, Options};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sim::board::{image_sizes, render, Placement};
use sim::cameras::stereo_rig;

const BOARD: Board = Board { rows: 6, cols: 8, square: 28.0 };

/// Eight views: enough for Zhang and small enough for the unoptimised test build.
fn placement() -> Placement {
    Placement { views: 8, ..Placement::default() }
}

fn max_relative_intrinsics_error(a: &Intrinsics, b: &Intrinsics) -> f64 {
    // Focal lengths and centre relative to fx; skew and distortion absolute.
    let scale = [b.fx, b.fy, b.fx, b.fx, b.fx, 1.0, 1.0];
    a.to_array().iter().zip(b.to_array()).zip(scale).map(|((x, y), s)| (x - y).abs() / s).fold(0.0, f64::max)
}

fn pose_error(a: &Camera, b: &Camera) -> (f64, f64) {
    // ‖Ra − Rb‖_F/√2 ≈ the angle between them, without acos's loss of precision near 0.
    let angle = (a.rotation - b.rotation).norm() / std::f64::consts::SQRT_2;
    (angle, (a.translation - b.translation).norm())
}

fn undistorted(mut cams: Vec<Camera>) -> Vec<Camera> {
    for c in &mut cams {
        c.intrinsics.k1 = 0.0;
        c.intrinsics.k2 = 0.0;
    }
    cams
}

#[test]
fn zhang_closed_form_is_exact_without_distortion_or_noise() {
    let truth = undistorted(stereo_rig());
    for seed in 0..3 {
        let views = render(&truth, &BOARD, &placement(), &mut ChaCha8Rng::seed_from_u64(seed));
        let cal = calibrate(&views.corners, &BOARD, &image_sizes(&truth), &Options::default()).unwrap();
        for (k, cam) in truth.iter().enumerate() {
            let cf = &cal.report.cameras[k].closed_form;
            let err = max_relative_intrinsics_error(cf, &cam.intrinsics);
            assert!(err < 1e-8, "seed {seed} camera {k}: closed form {cf:?} vs {:?}", cam.intrinsics);
        }
    }
}

#[test]
fn bundle_adjustment_recovers_distorted_rig_exactly_at_zero_noise() {
    let truth = stereo_rig();
    for seed in 0..3 {
        let views = render(&truth, &BOARD, &placement(), &mut ChaCha8Rng::seed_from_u64(seed));
        let cal = calibrate(&views.corners, &BOARD, &image_sizes(&truth), &Options::default()).unwrap();
        // The closed form is biased by the distortion; the bundle adjustment removes it.
        let closed = max_relative_intrinsics_error(&cal.report.cameras[0].closed_form, &truth[0].intrinsics);
        assert!(closed > 1e-6, "closed form should be biased by distortion, error {closed}");
        for (k, cam) in truth.iter().enumerate() {
            let err = max_relative_intrinsics_error(&cal.cameras[k].intrinsics, &cam.intrinsics);
            assert!(
                err < 1e-8,
                "seed {seed} camera {k}: {:?} vs {:?}",
                cal.cameras[k].intrinsics,
                cam.intrinsics
            );
            let (angle, dist) = pose_error(&cal.cameras[k], cam);
            assert!(angle < 1e-9 && dist < 1e-6, "seed {seed} camera {k}: pose error {angle} rad {dist} mm");
            assert!(cal.report.cameras[k].reprojection_rms < 1e-6);
        }
        let sw = cal.report.square_widths.expect("both cameras see the board");
        assert!((sw.mean - BOARD.square).abs() < 1e-6 && sw.sd < 1e-6, "{sw:?}");
        assert!(sw.count > 100);
    }
}

#[test]
fn world_frame_can_be_another_camera() {
    let truth = stereo_rig();
    let views = render(&truth, &BOARD, &placement(), &mut ChaCha8Rng::seed_from_u64(3));
    let opts = Options { world_camera: 1, ..Options::default() };
    let cal = calibrate(&views.corners, &BOARD, &image_sizes(&truth), &opts).unwrap();
    let (angle, dist) = pose_error(
        &cal.cameras[1],
        &Camera {
            rotation: nalgebra::Matrix3::identity(),
            translation: nalgebra::Vector3::zeros(),
            ..truth[1].clone()
        },
    );
    assert!(angle < 1e-12 && dist < 1e-9);
    // Camera 1 in camera 2's frame is the inverse of the true camera 2 pose.
    let inv_r = truth[1].rotation.transpose();
    assert!((cal.cameras[0].rotation - inv_r).norm() < 1e-9);
    assert!((cal.cameras[0].translation + inv_r * truth[1].translation).norm() < 1e-6);
}

#[test]
fn pinned_skew_stays_at_its_value() {
    let mut truth = stereo_rig();
    for c in &mut truth {
        c.intrinsics.skew = 0.0;
    }
    let views = render(&truth, &BOARD, &placement(), &mut ChaCha8Rng::seed_from_u64(11));
    let mut opts = Options::default();
    opts.fixed_intrinsics[2] = Some(0.0);
    let cal = calibrate(&views.corners, &BOARD, &image_sizes(&truth), &opts).unwrap();
    for (k, cam) in truth.iter().enumerate() {
        assert_eq!(cal.cameras[k].intrinsics.skew, 0.0);
        assert!(max_relative_intrinsics_error(&cal.cameras[k].intrinsics, &cam.intrinsics) < 1e-8);
        let sigma = cal.report.cameras[k].intrinsics_sigma.unwrap();
        assert_eq!(sigma[2], 0.0, "a pinned parameter has no variance");
    }
}

#[test]
fn views_seen_by_one_camera_only_are_used() {
    let truth = stereo_rig();
    let views = render(&truth, &BOARD, &placement(), &mut ChaCha8Rng::seed_from_u64(21));
    // Camera 1 misses views 0 and 1 entirely; camera 2 misses view 2.
    let corners: Vec<_> = views
        .corners
        .into_iter()
        .filter(|c| !((c.camera == 0 && c.view < 2) || (c.camera == 1 && c.view == 2)))
        .collect();
    let cal = calibrate(&corners, &BOARD, &image_sizes(&truth), &Options::default()).unwrap();
    assert_eq!(cal.report.views, 8);
    assert_eq!(cal.report.cameras[0].zhang_views, 6);
    assert_eq!(cal.report.cameras[1].zhang_views, 7);
    let total: usize = cal.report.cameras.iter().map(|c| c.detections).sum();
    assert_eq!(total, corners.len());
    for (k, cam) in truth.iter().enumerate() {
        assert!(max_relative_intrinsics_error(&cal.cameras[k].intrinsics, &cam.intrinsics) < 1e-8);
    }
    let sigma = cal.report.extrinsics_sigma.expect("regular covariance");
    assert_eq!(sigma.len(), 1);
}

#[test]
fn three_cameras_and_strong_distortion_recover_exactly() {
    let mut truth = stereo_rig();
    let mut third = truth[1].clone();
    third.intrinsics.k1 = -0.35;
    third.intrinsics.k2 = 0.15;
    third.translation = -(third.rotation * nalgebra::Vector3::new(30.0, 50.0, 0.0));
    truth.push(third);
    let views = render(&truth, &BOARD, &placement(), &mut ChaCha8Rng::seed_from_u64(8));
    let cal = calibrate(&views.corners, &BOARD, &image_sizes(&truth), &Options::default()).unwrap();
    for (k, cam) in truth.iter().enumerate() {
        assert!(
            max_relative_intrinsics_error(&cal.cameras[k].intrinsics, &cam.intrinsics) < 1e-8,
            "camera {k}"
        );
        let (angle, dist) = pose_error(&cal.cameras[k], cam);
        assert!(angle < 1e-9 && dist < 1e-6, "camera {k}: {angle} rad {dist} mm");
    }
    assert_eq!(cal.report.extrinsics_sigma.unwrap().len(), 2);
}
