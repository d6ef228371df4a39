//! Pinhole camera with skew and two radial distortion terms (Zhang 2000), identical to
//! OpenCV's model with `p1 = p2 = k3 = 0`, so a file written by ecoself reads the same in
//! OpenCV. Conventions are fixed in `docs/formats.md`: `x_cam = R·X + t` with `X` in mm in
//! the world frame; `x = x_cam/z`, `y = y_cam/z`, `r² = x²+y²`,
//! `x_d = x(1+k1 r²+k2 r⁴)`; `u = fx·x_d + skew·y_d + cx`, `v = fy·y_d + cy`.

use nalgebra::{Matrix2, Matrix3, Point2, Vector2, Vector3};
use serde::{Deserialize, Serialize};

/// Intrinsic parameters. Order of the 7-vector used by the estimators:
/// `[fx, fy, skew, cx, cy, k1, k2]`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub skew: f64,
    pub cx: f64,
    pub cy: f64,
    pub k1: f64,
    pub k2: f64,
}

/// Number of intrinsic parameters.
pub const N_INTRINSICS: usize = 7;

impl Intrinsics {
    pub fn to_array(&self) -> [f64; N_INTRINSICS] {
        [self.fx, self.fy, self.skew, self.cx, self.cy, self.k1, self.k2]
    }

    pub fn from_array(a: [f64; N_INTRINSICS]) -> Self {
        Intrinsics { fx: a[0], fy: a[1], skew: a[2], cx: a[3], cy: a[4], k1: a[5], k2: a[6] }
    }

    /// The upper-triangular calibration matrix K (distortion excluded).
    pub fn k_matrix(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx, self.skew, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    /// Radial distortion factor `1 + k1 r² + k2 r⁴` at normalised point `(x, y)`.
    fn radial(&self, x: f64, y: f64) -> f64 {
        let r2 = x * x + y * y;
        1.0 + self.k1 * r2 + self.k2 * r2 * r2
    }

    /// Normalised (undistorted) image coordinates to pixels.
    pub fn distort_to_pixel(&self, xn: Vector2<f64>) -> Point2<f64> {
        let f = self.radial(xn.x, xn.y);
        let (xd, yd) = (xn.x * f, xn.y * f);
        Point2::new(self.fx * xd + self.skew * yd + self.cx, self.fy * yd + self.cy)
    }

    /// Pixels to normalised undistorted coordinates: inverts K exactly, then the radial
    /// model by Newton iteration (a handful of steps converge to machine precision for any
    /// distortion a real lens has; the fixed-point iteration OpenCV uses is slower to
    /// converge near the image corners).
    pub fn pixel_to_normalized(&self, p: Point2<f64>) -> Vector2<f64> {
        let yd = (p.y - self.cy) / self.fy;
        let xd = (p.x - self.cx - self.skew * yd) / self.fx;
        let target = Vector2::new(xd, yd);
        let mut xn = target;
        for _ in 0..20 {
            let (x, y) = (xn.x, xn.y);
            let r2 = x * x + y * y;
            let f = 1.0 + self.k1 * r2 + self.k2 * r2 * r2;
            let df_dr2 = self.k1 + 2.0 * self.k2 * r2;
            let residual = Vector2::new(x * f, y * f) - target;
            if residual.norm() < 1e-15 {
                break;
            }
            let jac = Matrix2::new(
                f + 2.0 * x * x * df_dr2,
                2.0 * x * y * df_dr2,
                2.0 * x * y * df_dr2,
                f + 2.0 * y * y * df_dr2,
            );
            match jac.try_inverse() {
                Some(inv) => xn -= inv * residual,
                None => break,
            }
        }
        xn
    }
}

/// A camera: intrinsics plus the world-to-camera transform `x_cam = R·X + t`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    pub width: u32,
    pub height: u32,
    pub intrinsics: Intrinsics,
    pub rotation: Matrix3<f64>,
    pub translation: Vector3<f64>,
}

impl Camera {
    /// World point to camera frame.
    pub fn to_camera_frame(&self, x: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * x + self.translation
    }

    /// Camera centre in the world frame, `C = -Rᵀ t`.
    pub fn centre(&self) -> Vector3<f64> {
        -(self.rotation.transpose() * self.translation)
    }

    /// Projects a world point. `None` when it lies on or behind the image plane.
    pub fn project(&self, x: &Vector3<f64>) -> Option<Point2<f64>> {
        let xc = self.to_camera_frame(x);
        if xc.z <= 0.0 {
            return None;
        }
        Some(self.intrinsics.distort_to_pixel(Vector2::new(xc.x / xc.z, xc.y / xc.z)))
    }

    /// Whether a pixel lies inside the image.
    pub fn in_image(&self, p: &Point2<f64>) -> bool {
        p.x >= 0.0 && p.y >= 0.0 && p.x < f64::from(self.width) && p.y < f64::from(self.height)
    }
}
