//! Calibration of one or more cameras from views of a planar chessboard, as the paper's
//! starting point ("calibrated using standard techniques"): Zhang's closed form per camera,
//! then one bundle adjustment over all cameras and views together, in millimetres from the
//! known square size. World frame = camera 1 unless `Options::world_camera` says otherwise.
//! See `docs/stereo.md`.

mod accuracy;
pub(crate) mod bundle;
mod calibrate;
pub mod corners;
mod homography;
mod zhang;

pub use accuracy::{square_widths, SquareWidths};
pub use calibrate::{calibrate, CameraReport, Options, Report, StereoCalibration};

use nalgebra::{Point2, Vector3};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// A chessboard target: `rows × cols` corners `square` mm apart. Corner `(i, j)` is at
/// `(i·square, j·square, 0)` in the board frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Board {
    pub rows: usize,
    pub cols: usize,
    /// Side of one square, mm.
    pub square: f64,
}

impl Board {
    /// Board-frame position (mm) of corner `(i, j)`.
    pub fn point(&self, i: usize, j: usize) -> Vector3<f64> {
        Vector3::new(i as f64 * self.square, j as f64 * self.square, 0.0)
    }

    fn check(&self) -> Result<(), StereoError> {
        if self.rows < 2 || self.cols < 2 || !(self.square.is_finite() && self.square > 0.0) {
            return Err(StereoError::BadBoard { rows: self.rows, cols: self.cols, square: self.square });
        }
        Ok(())
    }
}

/// Image size in pixels (needed for the cameras file and to condition Zhang's system).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ImageSize {
    pub width: u32,
    pub height: u32,
}

/// One detected board corner. `camera` is a 0-based index (messages and the corners CSV
/// number cameras from 1); `view` is any label shared by the detections of one board
/// placement, in every camera.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Corner {
    pub view: u32,
    pub camera: usize,
    pub i: usize,
    pub j: usize,
    pub pixel: Point2<f64>,
}

/// Why a calibration could not be done. Cameras are numbered from 1 in the messages.
#[derive(Clone, Debug, PartialEq, Error)]
pub enum StereoError {
    #[error("no cameras: give the image size of every camera")]
    NoCameras,
    #[error(
        "board must have at least 2×2 corners and a positive square size, got {rows}×{cols} with {square} mm"
    )]
    BadBoard { rows: usize, cols: usize, square: f64 },
    #[error("world camera {} does not exist: there are {count} cameras", .world + 1)]
    UnknownWorldCamera { world: usize, count: usize },
    #[error("corner (view {view}, camera {}, i {i}, j {j}) names a camera beyond the {count} whose image sizes were given", .camera + 1)]
    UnknownCamera { view: u32, camera: usize, i: usize, j: usize, count: usize },
    #[error("corner (view {view}, camera {}, i {i}, j {j}) is outside the {rows}×{cols} board", .camera + 1)]
    CornerOutsideBoard { view: u32, camera: usize, i: usize, j: usize, rows: usize, cols: usize },
    #[error("corner (view {view}, camera {}, i {i}, j {j}) has a non-finite pixel", .camera + 1)]
    NonFinitePixel { view: u32, camera: usize, i: usize, j: usize },
    #[error("corner (view {view}, camera {}, i {i}, j {j}) is detected more than once", .camera + 1)]
    DuplicateCorner { view: u32, camera: usize, i: usize, j: usize },
    #[error("camera {} has no detections", .camera + 1)]
    CameraWithoutDetections { camera: usize },
    #[error("camera {}: only {usable} views with at least 4 non-collinear corners; Zhang's method with skew needs at least 3 views at different orientations", .camera + 1)]
    TooFewViews { camera: usize, usable: usize },
    #[error("camera {}: every board view is (nearly) parallel to the image plane (largest relative depth change across a board {depth_variation:.1e}, need 3e-2), which leaves the intrinsics undetermined (Zhang's degenerate case); tilt the board by 10° or more in several directions", .camera + 1)]
    FrontoParallelBoards { camera: usize, depth_variation: f64 },
    #[error("camera {}: the board views have fewer than three distinct orientations (singular value ratio {ratio:.1e}), which leaves the intrinsics undetermined (Zhang's degenerate case); tilt the board differently between views", .camera + 1)]
    ParallelBoards { camera: usize, ratio: f64 },
    #[error("camera {}: the closed-form image of the absolute conic is not positive definite; the views are too noisy or too close to degenerate", .camera + 1)]
    NotPositiveDefinite { camera: usize },
    #[error("camera {} shares no view with camera 1 in which both detect at least 4 non-collinear corners, so its pose relative to camera 1 is unknown", .camera + 1)]
    NoCommonView { camera: usize },
    #[error("bundle adjustment stopped without converging ({iterations} iterations)")]
    NotConverged { iterations: usize },
}
