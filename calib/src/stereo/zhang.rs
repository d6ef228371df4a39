//! Zhang's closed-form calibration from planar-target homographies (Zhang 2000, §3.1 and
//! §3.3): the image of the absolute conic `B = K⁻ᵀK⁻¹` from the two constraints each view
//! gives, the intrinsics (with skew) from `B`, each view's board pose from `K⁻¹H`, and the
//! radial terms k1, k2 by linear least squares on the observed versus ideal pixels. These
//! are only starting values for the bundle adjustment.

use super::{ImageSize, StereoError};
use crate::camera::Intrinsics;
use nalgebra::{DMatrix, DVector, Matrix3, Point2, Vector3, Vector6};

/// Smallest accepted ratio of the second-smallest to the largest singular value of Zhang's
/// `V` matrix (built from pixel-normalised homographies). Boards at fewer than three
/// distinct orientations leave `V` rank-deficient; three well-spread orientations give
/// ratios of 10⁻² and more. The ratio grows with noise and distortion even for degenerate
/// views, so this only catches near-exact degeneracy; `MIN_DEPTH_VARIATION` catches the
/// common case of boards held parallel to the image plane whatever the noise.
pub(crate) const MIN_ORIENTATION_RATIO: f64 = 1e-4;

/// Smallest accepted largest-over-views relative depth variation across the board (see
/// `depth_variation`). A board tilted by θ at distance z with half-extent L gives about
/// `2 L sin θ / z`: 0.03 is a tilt of about 5° for a 200 mm board at 600 mm. Pixel noise of
/// 0.5 px moves the estimate by ~10⁻³, but radial distortion (k1 = −0.12) alone fakes up
/// to ~0.02 on parallel boards held off-centre, hence the margin.
pub(crate) const MIN_DEPTH_VARIATION: f64 = 0.03;

/// `(max − min)/max` of the camera-frame depth of the board points `plane` under
/// homography `h`: the third row of `H = K[r1 r2 t]` is `(r31, r32, t_z)`, so it gives each
/// point's depth up to one common scale without knowing `K`. Zero for a board parallel to
/// the image plane.
pub(crate) fn depth_variation(h: &Matrix3<f64>, plane: &[nalgebra::Vector2<f64>]) -> f64 {
    let depths: Vec<f64> =
        plane.iter().map(|p| (h[(2, 0)] * p.x + h[(2, 1)] * p.y + h[(2, 2)]).abs()).collect();
    let max = depths.iter().copied().fold(0.0, f64::max);
    let min = depths.iter().copied().fold(f64::INFINITY, f64::min);
    if max > 0.0 {
        (max - min) / max
    } else {
        0.0
    }
}

/// `v_ij` of Zhang's eq. (8): `h_iᵀ B h_j = v_ijᵀ b` with `b = [B11, B12, B22, B13, B23, B33]`.
fn v(h: &Matrix3<f64>, i: usize, j: usize) -> Vector6<f64> {
    let (hi, hj) = (h.column(i), h.column(j));
    Vector6::new(
        hi[0] * hj[0],
        hi[0] * hj[1] + hi[1] * hj[0],
        hi[1] * hj[1],
        hi[2] * hj[0] + hi[0] * hj[2],
        hi[2] * hj[1] + hi[1] * hj[2],
        hi[2] * hj[2],
    )
}

/// Pixel normalisation `N` (centre of the image to the origin, half the mean side to 1), so
/// that `V` is well conditioned. `N·K` is still upper triangular, so `K` is recovered as
/// `N⁻¹·(N·K)`.
fn pixel_normalisation(size: ImageSize) -> Matrix3<f64> {
    let (w, h) = (f64::from(size.width), f64::from(size.height));
    let s = 4.0 / (w + h);
    Matrix3::new(s, 0.0, -s * w / 2.0, 0.0, s, -s * h / 2.0, 0.0, 0.0, 1.0)
}

/// Intrinsics (k1 = k2 = 0) from at least three homographies of one camera, with the
/// `depth_variation` of each view. `camera` only names the camera in errors.
pub(crate) fn intrinsics(
    homographies: &[Matrix3<f64>],
    depth_variations: &[f64],
    size: ImageSize,
    camera: usize,
) -> Result<Intrinsics, StereoError> {
    if homographies.len() < 3 {
        return Err(StereoError::TooFewViews { camera, usable: homographies.len() });
    }
    let largest_variation = depth_variations.iter().copied().fold(0.0, f64::max);
    if largest_variation < MIN_DEPTH_VARIATION {
        return Err(StereoError::FrontoParallelBoards { camera, depth_variation: largest_variation });
    }
    let n = pixel_normalisation(size);
    let mut vm = DMatrix::zeros(2 * homographies.len(), 6);
    for (k, h) in homographies.iter().enumerate() {
        let h = n * h;
        let h = h / h.norm();
        vm.row_mut(2 * k).copy_from(&v(&h, 0, 1).transpose());
        vm.row_mut(2 * k + 1).copy_from(&(v(&h, 0, 0) - v(&h, 1, 1)).transpose());
    }
    let svd = vm.svd(false, true);
    let v_t = svd.v_t.expect("V_t requested");
    let mut order: Vec<usize> = (0..6).collect();
    order.sort_by(|&i, &j| svd.singular_values[i].total_cmp(&svd.singular_values[j]));
    let ratio = svd.singular_values[order[1]] / svd.singular_values[order[5]];
    if ratio < MIN_ORIENTATION_RATIO {
        return Err(StereoError::ParallelBoards { camera, ratio });
    }
    let b = v_t.row(order[0]);
    let mut bm = Matrix3::new(b[0], b[1], b[3], b[1], b[2], b[4], b[3], b[4], b[5]);
    if bm[(0, 0)] < 0.0 {
        bm = -bm;
    }
    // B ∝ K⁻ᵀK⁻¹ with K⁻ᵀ lower triangular: its Cholesky factor L is K⁻ᵀ up to scale.
    let l = bm.cholesky().ok_or(StereoError::NotPositiveDefinite { camera })?.l();
    let kn = l.transpose().try_inverse().ok_or(StereoError::NotPositiveDefinite { camera })?;
    let k = n.try_inverse().expect("pixel normalisation is invertible") * kn;
    let k = k / k[(2, 2)];
    Ok(Intrinsics::from_k_matrix(&k, [0.0; 5]))
}

/// Board pose `(R, t)` (board → camera, `x_cam = R·P + t`) from a homography and `K`:
/// `K⁻¹H ∝ [r1 r2 t]`, sign chosen so the board is in front, rotation made orthonormal by
/// SVD (the nearest rotation in Frobenius norm).
pub(crate) fn pose(k: &Matrix3<f64>, h: &Matrix3<f64>) -> (Matrix3<f64>, Vector3<f64>) {
    let m = k.try_inverse().expect("calibration matrix with positive focal lengths") * h;
    let mut lambda = 2.0 / (m.column(0).norm() + m.column(1).norm());
    if m[(2, 2)] * lambda < 0.0 {
        lambda = -lambda;
    }
    let r1: Vector3<f64> = m.column(0) * lambda;
    let r2: Vector3<f64> = m.column(1) * lambda;
    let t: Vector3<f64> = m.column(2) * lambda;
    let q = Matrix3::from_columns(&[r1, r2, r1.cross(&r2)]);
    (nearest_rotation(&q), t)
}

/// The rotation closest to `m` in Frobenius norm (`U·diag(1,1,det)·Vᵀ`).
pub(crate) fn nearest_rotation(m: &Matrix3<f64>) -> Matrix3<f64> {
    let svd = m.svd(true, true);
    let (u, v_t) = (svd.u.expect("U requested"), svd.v_t.expect("V_t requested"));
    let d = (u * v_t).determinant().signum();
    u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * v_t
}

/// One observed board corner for the distortion fit: its position in the camera frame
/// (from a closed-form pose) and its observed pixel.
pub(crate) struct PosedCorner {
    pub camera_point: Vector3<f64>,
    pub pixel: Point2<f64>,
}

/// Radial terms `(k1, k2)` by linear least squares (Zhang §3.3): with ideal pixel
/// `(u, v)` and normalised radius `r`, the observed pixel is
/// `u + (u − cx)(k1 r² + k2 r⁴)`, `v + (v − cy)(k1 r² + k2 r⁴)` (skew folded into `u − cx`).
/// `(0, 0)` when the system is degenerate (all corners near the centre).
pub(crate) fn radial_distortion(k: &Intrinsics, corners: &[PosedCorner]) -> (f64, f64) {
    let mut a = DMatrix::zeros(2 * corners.len(), 2);
    let mut rhs = DVector::zeros(2 * corners.len());
    let undistorted = k.undistorted();
    for (n, c) in corners.iter().enumerate() {
        let xc = c.camera_point;
        let (x, y) = (xc.x / xc.z, xc.y / xc.z);
        let r2 = x * x + y * y;
        let ideal = undistorted.distort_to_pixel(nalgebra::Vector2::new(x, y));
        let (du, dv) = (ideal.x - k.cx, ideal.y - k.cy);
        a.row_mut(2 * n).copy_from_slice(&[du * r2, du * r2 * r2]);
        a.row_mut(2 * n + 1).copy_from_slice(&[dv * r2, dv * r2 * r2]);
        rhs[2 * n] = c.pixel.x - ideal.x;
        rhs[2 * n + 1] = c.pixel.y - ideal.y;
    }
    match a.svd(true, true).solve(&rhs, 1e-12) {
        Ok(kk) if kk.iter().all(|v| v.is_finite()) => (kk[0], kk[1]),
        _ => (0.0, 0.0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Camera;
    use crate::kinematics::so3_exp;
    use nalgebra::Vector2;

    fn truth() -> Intrinsics {
        // Radial k1, k2 only: the linear distortion initialisation estimates those two.
        let d = [-0.2, 0.07, 0.0, 0.0, 0.0];
        Intrinsics::from_k_matrix(&Matrix3::new(530.0, 0.7, 321.0, 0.0, 524.0, 236.0, 0.0, 0.0, 1.0), d)
    }

    /// Board poses at distinct orientations, and the board points of a 6×8 grid of 25 mm.
    /// Board → camera transform `(R, t)`.
    type BoardPose = (Matrix3<f64>, Vector3<f64>);

    fn scene() -> (Vec<BoardPose>, Vec<Vector2<f64>>) {
        let poses = [(0.4, -0.1, 0.2), (-0.3, 0.35, -0.1), (0.1, 0.45, 0.5), (-0.45, -0.3, 0.0)]
            .iter()
            .map(|&(a, b, c)| (so3_exp(&Vector3::new(a, b, c)), Vector3::new(-80.0, -60.0, 550.0)))
            .collect();
        let plane = (0..6)
            .flat_map(|i| (0..8).map(move |j| Vector2::new(25.0 * i as f64, 25.0 * j as f64)))
            .collect();
        (poses, plane)
    }

    fn project(k: &Intrinsics, pose: &BoardPose, p: &Vector2<f64>) -> Point2<f64> {
        let cam = Camera { width: 640, height: 480, intrinsics: *k, rotation: pose.0, translation: pose.1 };
        cam.project(&Vector3::new(p.x, p.y, 0.0)).unwrap()
    }

    #[test]
    fn closed_form_recovers_undistorted_camera_and_poses_exactly() {
        let k = truth().undistorted();
        let (poses, plane) = scene();
        let homs: Vec<Matrix3<f64>> = poses
            .iter()
            .map(|pose| {
                let image: Vec<_> = plane.iter().map(|p| project(&k, pose, p).coords).collect();
                super::super::homography::homography(&plane, &image).unwrap()
            })
            .collect();
        let variations: Vec<f64> = homs.iter().map(|h| depth_variation(h, &plane)).collect();
        let size = ImageSize { width: 640, height: 480 };
        let est = intrinsics(&homs, &variations, size, 0).unwrap();
        for (a, b) in est.to_array().iter().zip(k.to_array()) {
            assert!((a - b).abs() < 1e-7, "{est:?} vs {k:?}");
        }
        for (h, (r, t)) in homs.iter().zip(&poses) {
            let (re, te) = pose(&est.k_matrix(), h);
            assert!((re - r).norm() < 1e-9 && (te - t).norm() < 1e-6, "{te} vs {t}");
        }
    }

    #[test]
    fn linear_distortion_is_exact_given_true_intrinsics_and_poses() {
        let k = truth();
        let (poses, plane) = scene();
        let corners: Vec<PosedCorner> = poses
            .iter()
            .flat_map(|pose| {
                plane.iter().map(move |p| PosedCorner {
                    camera_point: pose.0 * Vector3::new(p.x, p.y, 0.0) + pose.1,
                    pixel: project(&k, pose, p),
                })
            })
            .collect();
        let (k1, k2) = radial_distortion(&k, &corners);
        assert!((k1 - k.k1).abs() < 1e-10 && (k2 - k.k2).abs() < 1e-10, "{k1} {k2}");
    }

    #[test]
    fn depth_variation_is_zero_for_a_fronto_parallel_board() {
        let (_, plane) = scene();
        let k = truth().undistorted();
        let flat = (Matrix3::identity(), Vector3::new(-80.0, -60.0, 550.0));
        let image: Vec<_> = plane.iter().map(|p| project(&k, &flat, p).coords).collect();
        let h = super::super::homography::homography(&plane, &image).unwrap();
        assert!(depth_variation(&h, &plane) < 1e-9);
        let err =
            intrinsics(&[h; 3], &[depth_variation(&h, &plane); 3], ImageSize { width: 640, height: 480 }, 1);
        assert!(matches!(err, Err(StereoError::FrontoParallelBoards { camera: 1, .. })));
    }

    #[test]
    fn tilted_but_mutually_parallel_boards_are_degenerate() {
        // Same orientation, different positions: every view constrains B identically.
        let k = truth().undistorted();
        let (_, plane) = scene();
        let r = so3_exp(&Vector3::new(0.4, -0.2, 0.0));
        let homs: Vec<Matrix3<f64>> = [(-80.0, -60.0, 550.0), (-150.0, 10.0, 650.0), (0.0, -90.0, 500.0)]
            .iter()
            .map(|&(x, y, z)| {
                let pose = (r, Vector3::new(x, y, z));
                let image: Vec<_> = plane.iter().map(|p| project(&k, &pose, p).coords).collect();
                super::super::homography::homography(&plane, &image).unwrap()
            })
            .collect();
        let variations: Vec<f64> = homs.iter().map(|h| depth_variation(h, &plane)).collect();
        assert!(variations.iter().all(|&v| v > MIN_DEPTH_VARIATION), "tilted boards: {variations:?}");
        let err = intrinsics(&homs, &variations, ImageSize { width: 640, height: 480 }, 0);
        assert!(matches!(err, Err(StereoError::ParallelBoards { camera: 0, .. })), "{err:?}");
    }
}
