//! Synthetic chessboard views for camera calibration: random board placements in front of a
//! camera rig, projected through the true cameras, with pixel noise and partial visibility
//! (corners outside an image are simply not detected), so `calib::stereo` is tested against
//! known cameras.

use calib::camera::Camera;
use calib::stereo::{Board, Corner, ImageSize};
use nalgebra::{Matrix3, Point2, Rotation3, Unit, Vector3};
use rand::Rng;
use rand_distr::{Distribution, Normal};

/// How the board is placed in each view.
#[derive(Clone, Debug)]
pub struct Placement {
    pub views: usize,
    /// Range of the board centre's distance from the rig along its viewing direction, mm.
    pub distance: (f64, f64),
    /// Largest lateral offset of the board centre from the viewing axis, as a fraction of the
    /// distance (larger values push the board partly out of view).
    pub lateral: f64,
    /// Tilt of the board's normal from the viewing axis, uniform in this range, rad.
    /// `(0, 0)` gives boards all parallel to camera 1's image plane (Zhang's degenerate case).
    pub tilt: (f64, f64),
    /// Largest rotation of the board about its own normal, rad.
    pub roll: f64,
    /// Standard deviation of the Gaussian pixel noise per coordinate, px.
    pub noise_px: f64,
}

impl Default for Placement {
    fn default() -> Self {
        Placement {
            views: 15,
            distance: (450.0, 800.0),
            lateral: 0.15,
            tilt: (0.25, 0.7),
            roll: 0.5,
            noise_px: 0.0,
        }
    }
}

/// Rendered views: the true board poses (board → world, `X = R·P + t`) and the detections.
#[derive(Clone, Debug)]
pub struct BoardViews {
    pub poses: Vec<(Matrix3<f64>, Vector3<f64>)>,
    pub corners: Vec<Corner>,
}

/// Image sizes of `cameras`, as `calib::stereo::calibrate` wants them.
pub fn image_sizes(cameras: &[Camera]) -> Vec<ImageSize> {
    cameras.iter().map(|c| ImageSize { width: c.width, height: c.height }).collect()
}

/// Renders `placement.views` random board views seen by `cameras` (view labels 0, 1, …).
pub fn render<R: Rng>(cameras: &[Camera], board: &Board, placement: &Placement, rng: &mut R) -> BoardViews {
    let n = cameras.len() as f64;
    let rig_centre = cameras.iter().map(Camera::centre).sum::<Vector3<f64>>() / n;
    let axes = cameras[0].rotation.transpose();
    let forward = axes.column(2).into_owned();
    let side = axes.column(0).into_owned();
    let up = axes.column(1).into_owned();
    let board_centre = Vector3::new(
        (board.rows - 1) as f64 * board.square / 2.0,
        (board.cols - 1) as f64 * board.square / 2.0,
        0.0,
    );
    let noise = Normal::new(0.0, placement.noise_px).expect("noise must be finite and non-negative");
    let mut poses = Vec::with_capacity(placement.views);
    let mut corners = Vec::new();
    for view in 0..placement.views {
        let d = rng.gen_range(placement.distance.0..=placement.distance.1);
        let lat = placement.lateral * d;
        let centre =
            rig_centre + forward * d + side * rng.gen_range(-lat..=lat) + up * rng.gen_range(-lat..=lat);
        let azimuth = rng.gen_range(0.0..std::f64::consts::TAU);
        let tilt_axis = Unit::new_normalize(side * azimuth.cos() + up * azimuth.sin());
        let tilt = Rotation3::from_axis_angle(&tilt_axis, rng.gen_range(placement.tilt.0..=placement.tilt.1));
        let roll =
            Rotation3::from_axis_angle(&Vector3::z_axis(), rng.gen_range(-placement.roll..=placement.roll));
        let rotation = tilt.into_inner() * axes * roll.into_inner();
        let translation = centre - rotation * board_centre;
        for (camera, cam) in cameras.iter().enumerate() {
            for i in 0..board.rows {
                for j in 0..board.cols {
                    let Some(p) = cam.project(&(rotation * board.point(i, j) + translation)) else {
                        continue;
                    };
                    let pixel = Point2::new(p.x + noise.sample(rng), p.y + noise.sample(rng));
                    if cam.in_image(&pixel) {
                        corners.push(Corner { view: view as u32, camera, i, j, pixel });
                    }
                }
            }
        }
        poses.push((rotation, translation));
    }
    BoardViews { poses, corners }
}
