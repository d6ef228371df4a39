//! Bad calibration input is refused with an error naming the cause.

use calib::stereo::{calibrate, Board, Corner, Options, StereoError};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sim::board::{image_sizes, render, Placement};
use sim::cameras::stereo_rig;

const BOARD: Board = Board { rows: 5, cols: 6, square: 28.0 };

fn views(placement: Placement, seed: u64) -> Vec<Corner> {
    render(&stereo_rig(), &BOARD, &placement, &mut ChaCha8Rng::seed_from_u64(seed)).corners
}

fn run(corners: &[Corner]) -> Result<(), StereoError> {
    calibrate(corners, &BOARD, &image_sizes(&stereo_rig()), &Options::default()).map(|_| ())
}

fn few(views: usize) -> Placement {
    Placement { views, ..Placement::default() }
}

#[test]
fn too_few_views_names_the_camera_and_the_need() {
    let e = run(&views(few(2), 1)).unwrap_err();
    assert_eq!(e, StereoError::TooFewViews { camera: 0, usable: 2 });
    assert!(e.to_string().starts_with("camera 1: only 2 views"), "{e}");
    assert!(e.to_string().contains("at least 3 views"), "{e}");
}

#[test]
fn boards_parallel_to_the_image_plane_are_degenerate_with_or_without_noise() {
    for (seed, noise_px) in [(1, 0.0), (2, 0.2), (3, 1.0)] {
        let p = Placement { views: 8, tilt: (0.0, 0.0), noise_px, ..Placement::default() };
        let e = run(&views(p, seed)).unwrap_err();
        assert!(matches!(e, StereoError::FrontoParallelBoards { camera: 0, .. }), "noise {noise_px}: {e}");
        assert!(e.to_string().contains("parallel to the image plane"));
    }
    // The same placements with a modest tilt calibrate.
    let p = Placement { views: 8, tilt: (0.2, 0.4), noise_px: 0.2, ..Placement::default() };
    run(&views(p, 2)).unwrap();
}

#[test]
fn a_camera_without_detections_is_named() {
    let corners: Vec<Corner> = views(few(4), 3).into_iter().filter(|c| c.camera == 0).collect();
    let e = run(&corners).unwrap_err();
    assert_eq!(e, StereoError::CameraWithoutDetections { camera: 1 });
    assert_eq!(e.to_string(), "camera 2 has no detections");
}

#[test]
fn corrupt_detections_are_named_by_view_camera_and_corner() {
    let good = views(few(4), 4);
    let mut dup = good.clone();
    dup.push(good[5]);
    let c = good[5];
    assert_eq!(
        run(&dup).unwrap_err(),
        StereoError::DuplicateCorner { view: c.view, camera: c.camera, i: c.i, j: c.j }
    );
    let mut nan = good.clone();
    nan[7].pixel.y = f64::NAN;
    assert!(matches!(run(&nan).unwrap_err(), StereoError::NonFinitePixel { .. }));
    let mut outside = good.clone();
    outside[2].i = BOARD.rows;
    let e = run(&outside).unwrap_err();
    assert!(matches!(e, StereoError::CornerOutsideBoard { rows: 5, cols: 6, .. }), "{e}");
    assert!(e.to_string().contains("outside the 5×6 board"));
    let mut third = good.clone();
    third[0].camera = 2;
    assert!(matches!(run(&third).unwrap_err(), StereoError::UnknownCamera { camera: 2, count: 2, .. }));
    let e =
        calibrate(&good, &Board { square: 0.0, ..BOARD }, &image_sizes(&stereo_rig()), &Options::default());
    assert!(matches!(e, Err(StereoError::BadBoard { .. })));
}

#[test]
fn cameras_that_never_see_a_board_together_are_refused() {
    // Relabel camera 2's views so no view is seen by both cameras.
    let corners: Vec<Corner> = views(few(4), 5)
        .into_iter()
        .map(|c| if c.camera == 1 { Corner { view: c.view + 100, ..c } } else { c })
        .collect();
    assert_eq!(run(&corners).unwrap_err(), StereoError::NoCommonView { camera: 1 });
}
