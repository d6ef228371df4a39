//! Pinhole camera with skew and two radial distortion terms (Zhang 2000), identical to
//! OpenCV's model with `p1 = p2 = k3 = 0`, so a file written by ecoself reads the same in
//! OpenCV. Conventions are fixed in `docs/formats.md`: `x_cam = R·X + t` with `X` in mm in
//! the world frame; `x = x_cam/z`, `y = y_cam/z`, `r² = x²+y²`,
//! `x_d = x(1+k1 r²+k2 r⁴)`; `u = fx·x_d + skew·y_d + cx`, `v = fy·y_d + cy`.

use nalgebra::{Matrix2, Matrix2x3, Matrix3, Point2, SMatrix, Vector2, Vector3};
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

    /// From a calibration matrix `K` (normalised so `K[2][2] = 1`) and radial terms.
    pub fn from_k_matrix(k: &Matrix3<f64>, k1: f64, k2: f64) -> Self {
        Intrinsics { fx: k[(0, 0)], fy: k[(1, 1)], skew: k[(0, 1)], cx: k[(0, 2)], cy: k[(1, 2)], k1, k2 }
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

/// A projection with its derivatives, for the estimators.
#[derive(Clone, Copy, Debug)]
pub struct Projection {
    pub pixel: Point2<f64>,
    /// ∂pixel/∂x_cam.
    pub d_camera_point: Matrix2x3<f64>,
    /// ∂pixel/∂intrinsics, columns in `Intrinsics::to_array` order.
    pub d_intrinsics: SMatrix<f64, 2, N_INTRINSICS>,
}

impl Intrinsics {
    /// Projects a point given in the camera frame, with analytic derivatives.
    /// `None` on or behind the image plane.
    pub fn project_camera_point(&self, xc: &Vector3<f64>) -> Option<Projection> {
        if xc.z <= 0.0 {
            return None;
        }
        let iz = 1.0 / xc.z;
        let (x, y) = (xc.x * iz, xc.y * iz);
        let r2 = x * x + y * y;
        let f = 1.0 + self.k1 * r2 + self.k2 * r2 * r2;
        let df = self.k1 + 2.0 * self.k2 * r2;
        let (xd, yd) = (x * f, y * f);
        let pixel = Point2::new(self.fx * xd + self.skew * yd + self.cx, self.fy * yd + self.cy);
        // pixel ← distorted ← normalised ← camera point.
        let d_pix_d_dist = Matrix2::new(self.fx, self.skew, 0.0, self.fy);
        let d_dist_d_norm =
            Matrix2::new(f + 2.0 * x * x * df, 2.0 * x * y * df, 2.0 * x * y * df, f + 2.0 * y * y * df);
        let d_norm_d_cam = Matrix2x3::new(iz, 0.0, -x * iz, 0.0, iz, -y * iz);
        let d_camera_point = d_pix_d_dist * d_dist_d_norm * d_norm_d_cam;
        let a = self.fx * x + self.skew * y;
        #[rustfmt::skip]
        let d_intrinsics = SMatrix::<f64, 2, N_INTRINSICS>::from_row_slice(&[
            xd, 0.0, yd, 1.0, 0.0, a * r2, a * r2 * r2,
            0.0, yd, 0.0, 0.0, 1.0, self.fy * y * r2, self.fy * y * r2 * r2,
        ]);
        Some(Projection { pixel, d_camera_point, d_intrinsics })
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

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn test_intrinsics() -> Intrinsics {
        Intrinsics { fx: 520.0, fy: 515.0, skew: 0.8, cx: 322.0, cy: 238.0, k1: -0.21, k2: 0.08 }
    }

    #[test]
    fn projection_jacobians_match_finite_differences() {
        let k = test_intrinsics();
        let xc = Vector3::new(80.0, -55.0, 420.0);
        let p = k.project_camera_point(&xc).unwrap();
        let h = 1e-6;
        for c in 0..3 {
            let mut a = xc;
            let mut b = xc;
            a[c] += h;
            b[c] -= h;
            let fd = (k.project_camera_point(&a).unwrap().pixel - k.project_camera_point(&b).unwrap().pixel)
                / (2.0 * h);
            assert!((fd - p.d_camera_point.column(c)).norm() < 1e-6, "camera point column {c}");
        }
        for c in 0..N_INTRINSICS {
            let mut a = k.to_array();
            let mut b = k.to_array();
            a[c] += h;
            b[c] -= h;
            let pa = Intrinsics::from_array(a).project_camera_point(&xc).unwrap().pixel;
            let pb = Intrinsics::from_array(b).project_camera_point(&xc).unwrap().pixel;
            let fd = (pa - pb) / (2.0 * h);
            assert!(
                (fd - p.d_intrinsics.column(c)).norm() < 1e-5,
                "intrinsic column {c}: {fd} vs {}",
                p.d_intrinsics.column(c)
            );
        }
    }

    #[test]
    fn undistortion_inverts_distortion() {
        let k = test_intrinsics();
        for &(x, y) in &[(0.0, 0.0), (0.3, -0.2), (-0.55, 0.4), (0.6, 0.45)] {
            let xn = Vector2::new(x, y);
            let back = k.pixel_to_normalized(k.distort_to_pixel(xn));
            assert!((back - xn).norm() < 1e-12, "({x},{y}) -> {back}");
        }
    }

    #[test]
    fn project_matches_closed_form_without_distortion() {
        let k = Intrinsics { fx: 500.0, fy: 400.0, skew: 0.0, cx: 320.0, cy: 240.0, k1: 0.0, k2: 0.0 };
        let cam = Camera {
            width: 640,
            height: 480,
            intrinsics: k,
            rotation: Matrix3::identity(),
            translation: Vector3::new(0.0, 0.0, 100.0),
        };
        let p = cam.project(&Vector3::new(10.0, 20.0, 100.0)).unwrap();
        assert!((p.x - (320.0 + 500.0 * 10.0 / 200.0)).abs() < 1e-12);
        assert!((p.y - (240.0 + 400.0 * 20.0 / 200.0)).abs() < 1e-12);
        assert!(cam.project(&Vector3::new(0.0, 0.0, -150.0)).is_none());
        assert!(cam.in_image(&p));
    }
}
