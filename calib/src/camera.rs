//! Pinhole camera with skew and OpenCV's full "plumb bob" (radtan) distortion: radial k1,
//! k2, k3 and tangential p1, p2 (Brown–Conrady), so a file written by ecoself reads the
//! same in OpenCV, ROS and Kalibr. Conventions are fixed in `docs/formats.md`:
//! `x_cam = R·X + t` with `X` in mm in the world frame; `x = x_cam/z`, `y = y_cam/z`,
//! `r² = x²+y²`, `f = 1 + k1 r² + k2 r⁴ + k3 r⁶`,
//! `x_d = x·f + 2 p1 x y + p2 (r² + 2x²)`, `y_d = y·f + p1 (r² + 2y²) + 2 p2 x y`;
//! `u = fx·x_d + skew·y_d + cx`, `v = fy·y_d + cy`.

use nalgebra::{Matrix2, Matrix2x3, Matrix3, Point2, SMatrix, Vector2, Vector3};
use serde::{Deserialize, Serialize};

/// Intrinsic parameters. Order of the vector used by the estimators (`to_array`):
/// `[fx, fy, skew, cx, cy, k1, k2, p1, p2, k3]` — the pinhole terms, then the distortion
/// coefficients in OpenCV's order, so the distortion block is OpenCV's `D` vector.
/// `p1`, `p2`, `k3` default to 0 when deserialised (files from before they existed).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub skew: f64,
    pub cx: f64,
    pub cy: f64,
    pub k1: f64,
    pub k2: f64,
    #[serde(default)]
    pub p1: f64,
    #[serde(default)]
    pub p2: f64,
    #[serde(default)]
    pub k3: f64,
}

/// Number of intrinsic parameters.
pub const N_INTRINSICS: usize = 10;
/// Index of the first distortion coefficient in `to_array`.
pub const DISTORTION_START: usize = 5;
/// Names of the intrinsics in `to_array` order (also their names in files and pins).
pub const INTRINSIC_NAMES: [&str; N_INTRINSICS] =
    ["fx", "fy", "skew", "cx", "cy", "k1", "k2", "p1", "p2", "k3"];

/// The distortion map at one normalised point: its value, its Jacobian (symmetric: the
/// map is the gradient of a potential) and its derivatives w.r.t. `[k1, k2, p1, p2, k3]`.
struct Distortion {
    value: Vector2<f64>,
    jacobian: Matrix2<f64>,
    d_coefficients: SMatrix<f64, 2, 5>,
}

impl Intrinsics {
    pub fn to_array(&self) -> [f64; N_INTRINSICS] {
        [self.fx, self.fy, self.skew, self.cx, self.cy, self.k1, self.k2, self.p1, self.p2, self.k3]
    }

    pub fn from_array(a: [f64; N_INTRINSICS]) -> Self {
        Intrinsics {
            fx: a[0],
            fy: a[1],
            skew: a[2],
            cx: a[3],
            cy: a[4],
            k1: a[5],
            k2: a[6],
            p1: a[7],
            p2: a[8],
            k3: a[9],
        }
    }

    /// From a calibration matrix `K` (normalised so `K[2][2] = 1`) and the distortion
    /// coefficients in OpenCV's order `[k1, k2, p1, p2, k3]`.
    pub fn from_k_matrix(k: &Matrix3<f64>, d: [f64; 5]) -> Self {
        let [k1, k2, p1, p2, k3] = d;
        Intrinsics {
            fx: k[(0, 0)],
            fy: k[(1, 1)],
            skew: k[(0, 1)],
            cx: k[(0, 2)],
            cy: k[(1, 2)],
            k1,
            k2,
            p1,
            p2,
            k3,
        }
    }

    /// The distortion coefficients in OpenCV's order `[k1, k2, p1, p2, k3]`.
    pub fn distortion(&self) -> [f64; 5] {
        [self.k1, self.k2, self.p1, self.p2, self.k3]
    }

    /// The same camera without distortion.
    pub fn undistorted(&self) -> Self {
        Intrinsics::from_k_matrix(&self.k_matrix(), [0.0; 5])
    }

    /// The upper-triangular calibration matrix K (distortion excluded).
    pub fn k_matrix(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx, self.skew, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    /// The distortion map at normalised point `(x, y)`, with its derivatives.
    fn distort(&self, x: f64, y: f64) -> Distortion {
        let (p1, p2) = (self.p1, self.p2);
        let r2 = x * x + y * y;
        let f = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        let df = self.k1 + r2 * (2.0 * self.k2 + 3.0 * r2 * self.k3);
        let value = Vector2::new(
            x * f + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * f + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
        );
        let off = 2.0 * x * y * df + 2.0 * p1 * x + 2.0 * p2 * y;
        let jacobian = Matrix2::new(
            f + 2.0 * x * x * df + 2.0 * p1 * y + 6.0 * p2 * x,
            off,
            off,
            f + 2.0 * y * y * df + 6.0 * p1 * y + 2.0 * p2 * x,
        );
        let (r4, r6) = (r2 * r2, r2 * r2 * r2);
        #[rustfmt::skip]
        let d_coefficients = SMatrix::<f64, 2, 5>::from_row_slice(&[
            x * r2, x * r4, 2.0 * x * y, r2 + 2.0 * x * x, x * r6,
            y * r2, y * r4, r2 + 2.0 * y * y, 2.0 * x * y, y * r6,
        ]);
        Distortion { value, jacobian, d_coefficients }
    }

    /// Distorted normalised coordinates to pixels (applies K).
    fn apply_k(&self, d: &Vector2<f64>) -> Point2<f64> {
        Point2::new(self.fx * d.x + self.skew * d.y + self.cx, self.fy * d.y + self.cy)
    }

    /// Pixels to distorted normalised coordinates (inverts K exactly).
    fn invert_k(&self, p: Point2<f64>) -> Vector2<f64> {
        let yd = (p.y - self.cy) / self.fy;
        Vector2::new((p.x - self.cx - self.skew * yd) / self.fx, yd)
    }

    /// Normalised (undistorted) image coordinates to pixels.
    pub fn distort_to_pixel(&self, xn: Vector2<f64>) -> Point2<f64> {
        self.apply_k(&self.distort(xn.x, xn.y).value)
    }

    /// Pixels to normalised undistorted coordinates: inverts K exactly, then the
    /// distortion map by Newton iteration on its (symmetric) Jacobian, halving a step that
    /// does not reduce the residual. Over the image of a camera that passes
    /// `check_distortion` the map is monotonic, so this converges to machine precision in
    /// a handful of steps; OpenCV's fixed-point iteration converges linearly and slowly
    /// near the image corners.
    pub fn pixel_to_normalized(&self, p: Point2<f64>) -> Vector2<f64> {
        let target = self.invert_k(p);
        let mut xn = target;
        let mut d = self.distort(xn.x, xn.y);
        let mut residual = d.value - target;
        for _ in 0..50 {
            if residual.norm() < 1e-16 * (1.0 + target.norm()) {
                break;
            }
            let Some(inv) = d.jacobian.try_inverse() else { break };
            let mut step = inv * residual;
            let mut improved = false;
            for _ in 0..30 {
                let trial = xn - step;
                let dt = self.distort(trial.x, trial.y);
                let rt = dt.value - target;
                if rt.norm() < residual.norm() {
                    (xn, d, residual, improved) = (trial, dt, rt, true);
                    break;
                }
                step /= 2.0;
            }
            if !improved {
                break;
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
        let d = self.distort(x, y);
        let pixel = self.apply_k(&d.value);
        // pixel ← distorted ← normalised ← camera point.
        let d_pix_d_dist = Matrix2::new(self.fx, self.skew, 0.0, self.fy);
        let d_norm_d_cam = Matrix2x3::new(iz, 0.0, -x * iz, 0.0, iz, -y * iz);
        let d_camera_point = d_pix_d_dist * d.jacobian * d_norm_d_cam;
        let (xd, yd) = (d.value.x, d.value.y);
        let mut d_intrinsics = SMatrix::<f64, 2, N_INTRINSICS>::zeros();
        #[rustfmt::skip]
        d_intrinsics.fixed_view_mut::<2, DISTORTION_START>(0, 0).copy_from(&SMatrix::<f64, 2, DISTORTION_START>::from_row_slice(&[
            xd, 0.0, yd, 1.0, 0.0,
            0.0, yd, 0.0, 0.0, 1.0,
        ]));
        d_intrinsics
            .fixed_view_mut::<2, 5>(0, DISTORTION_START)
            .copy_from(&(d_pix_d_dist * d.d_coefficients));
        Some(Projection { pixel, d_camera_point, d_intrinsics })
    }
}

/// Why a camera's intrinsics cannot be used; the caller names the camera.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("`{field}`: {reason}")]
pub struct IntrinsicsError {
    pub field: &'static str,
    pub reason: String,
}

impl Intrinsics {
    /// The one check every camera entering ecoself passes (cameras JSON, model JSON,
    /// imported camera files, so the daemon's config and state too): finite values,
    /// positive focal lengths, and a distortion map that is one-to-one over a
    /// `width`×`height` image. The radial map `r ↦ r·(1 + k1 r² + k2 r⁴ + k3 r⁶)` must
    /// increase from the centre until it reaches the image corner farthest out, and the
    /// Jacobian of the whole map (tangential terms included) must stay positive definite
    /// over that disk; otherwise points fold over, undistortion is ambiguous and the
    /// estimators diverge. Blames the coefficient whose term breaks it.
    pub fn check(&self, width: u32, height: u32) -> Result<(), IntrinsicsError> {
        let fail = |field, reason: String| Err(IntrinsicsError { field, reason });
        for (name, value) in INTRINSIC_NAMES.iter().zip(self.to_array()) {
            if !value.is_finite() {
                return fail(name, format!("{value} is not a finite number"));
            }
        }
        if self.fx <= 0.0 || self.fy <= 0.0 {
            return fail(if self.fx <= 0.0 { "fx" } else { "fy" }, "focal lengths must be positive".into());
        }
        let (w, h) = (f64::from(width), f64::from(height));
        let corner = [(0.0, 0.0), (w, 0.0), (0.0, h), (w, h)]
            .iter()
            .map(|&(u, v)| self.invert_k(Point2::new(u, v)).norm())
            .fold(0.0, f64::max);
        let radius = self.radial_reach(corner)?;
        const RINGS: usize = 64;
        const SPOKES: usize = 72;
        for ring in 1..=RINGS {
            let r = radius * ring as f64 / RINGS as f64;
            for spoke in 0..SPOKES {
                let a = std::f64::consts::TAU * spoke as f64 / SPOKES as f64;
                let (x, y) = (r * a.cos(), r * a.sin());
                let j = self.distort(x, y).jacobian;
                if j[(0, 0)] <= 0.0 || j.determinant() <= 0.0 {
                    let field = if self.p1.abs() >= self.p2.abs() { "p1" } else { "p2" };
                    return fail(
                        field,
                        format!(
                            "tangential distortion p1 = {}, p2 = {} folds the image over at normalised \
                             point ({x:.3}, {y:.3}), inside the {width}×{height} image",
                            self.p1, self.p2
                        ),
                    );
                }
            }
        }
        Ok(())
    }

    /// The undistorted radius at which the radial map reaches distorted radius `target`,
    /// or the error naming the coefficient that makes it turn back first.
    fn radial_reach(&self, target: f64) -> Result<f64, IntrinsicsError> {
        const STEPS: usize = 4000;
        const REACH: usize = 50;
        let step = target / STEPS as f64;
        for n in 1..=STEPS * REACH {
            let r = step * n as f64;
            let r2 = r * r;
            let terms = [3.0 * self.k1 * r2, 5.0 * self.k2 * r2 * r2, 7.0 * self.k3 * r2 * r2 * r2];
            if 1.0 + terms.iter().sum::<f64>() <= 0.0 {
                let worst = (0..3).min_by(|&a, &b| terms[a].total_cmp(&terms[b])).unwrap_or(0);
                return Err(IntrinsicsError {
                    field: ["k1", "k2", "k3"][worst],
                    reason: format!(
                        "radial distortion k1 = {}, k2 = {}, k3 = {} is not monotonic: r·(1 + k1 r² + k2 r⁴ \
                         + k3 r⁶) turns back at normalised radius {r:.3}, before the image corner \
                         (distorted radius {target:.3})",
                        self.k1, self.k2, self.k3
                    ),
                });
            }
            if r * (1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3))) >= target {
                return Ok(r);
            }
        }
        Err(IntrinsicsError {
            field: "k1",
            reason: format!("radial distortion shrinks the image so much that the corner (distorted radius {target:.3}) is beyond normalised radius {:.3}", target * REACH as f64),
        })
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
        Intrinsics {
            fx: 520.0,
            fy: 515.0,
            skew: 0.8,
            cx: 322.0,
            cy: 238.0,
            k1: -0.21,
            k2: 0.08,
            p1: 1.2e-3,
            p2: -8e-4,
            k3: -0.02,
        }
    }

    #[test]
    fn projection_jacobians_match_finite_differences() {
        let k = test_intrinsics();
        for xc in [Vector3::new(80.0, -55.0, 420.0), Vector3::new(-190.0, 130.0, 380.0)] {
            let p = k.project_camera_point(&xc).unwrap();
            let h = 1e-6;
            for c in 0..3 {
                let mut a = xc;
                let mut b = xc;
                a[c] += h;
                b[c] -= h;
                let fd = (k.project_camera_point(&a).unwrap().pixel
                    - k.project_camera_point(&b).unwrap().pixel)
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
                    (fd - p.d_intrinsics.column(c)).norm() < 1e-5 * (1.0 + fd.norm()),
                    "{}: {fd} vs {}",
                    INTRINSIC_NAMES[c],
                    p.d_intrinsics.column(c)
                );
            }
        }
    }

    #[test]
    fn undistortion_inverts_distortion_over_the_whole_image() {
        let k = test_intrinsics();
        k.check(640, 480).unwrap();
        let mut worst = 0.0f64;
        for u in (0..=640).step_by(16) {
            for v in (0..=480).step_by(16) {
                let p = Point2::new(f64::from(u), f64::from(v));
                let back = k.distort_to_pixel(k.pixel_to_normalized(p));
                worst = worst.max((back - p).norm());
            }
        }
        assert!(worst < 1e-9, "worst round trip {worst} px");
        for &(x, y) in &[(0.0, 0.0), (0.3, -0.2), (-0.55, 0.4), (0.6, 0.45)] {
            let xn = Vector2::new(x, y);
            let back = k.pixel_to_normalized(k.distort_to_pixel(xn));
            assert!((back - xn).norm() < 1e-12, "({x},{y}) -> {back}");
        }
    }

    #[test]
    fn check_refuses_non_finite_and_folding_distortion_by_name() {
        let good = test_intrinsics();
        let field = |k: Intrinsics| k.check(640, 480).unwrap_err().field;
        assert_eq!(field(Intrinsics { p2: f64::NAN, ..good }), "p2");
        assert_eq!(field(Intrinsics { k3: f64::INFINITY, ..good }), "k3");
        assert_eq!(field(Intrinsics { fy: -1.0, ..good }), "fy");
        // r(1 + k1 r²) turns back at r = 1/√(3·0.9) ≈ 0.61, inside the corner (≈ 0.77).
        assert_eq!(field(Intrinsics { k1: -0.9, k2: 0.0, k3: 0.0, ..good }), "k1");
        assert_eq!(field(Intrinsics { k1: 0.0, k2: 0.0, k3: -2.0, ..good }), "k3");
        // The same k1 is fine on a smaller image, whose corners lie inside the turning point.
        Intrinsics { k1: -0.9, k2: 0.0, k3: 0.0, ..good }.check(320, 240).unwrap_err();
        Intrinsics { k1: -0.9, k2: 0.0, k3: 0.0, cx: 160.0, cy: 120.0, ..good }.check(320, 240).unwrap();
        let e = Intrinsics { p1: 0.8, ..good }.check(640, 480).unwrap_err();
        assert_eq!(e.field, "p1", "{e}");
        assert!(e.to_string().contains("folds"), "{e}");
        assert_eq!(field(Intrinsics { p1: 0.0, p2: -0.9, ..good }), "p2");
    }

    #[test]
    fn project_matches_closed_form_without_distortion() {
        let k = Intrinsics { fx: 500.0, fy: 400.0, skew: 0.0, cx: 320.0, cy: 240.0, ..test_intrinsics() }
            .undistorted();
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
