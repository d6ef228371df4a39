//! Triangulation from two or more calibrated views (paper §II-B): linear DLT on undistorted
//! normalised coordinates, then Gauss-Newton on the pixel reprojection error.

use crate::camera::Camera;
use nalgebra::{Matrix3, Matrix4, Point2, SymmetricEigen, Vector3, Vector4};

/// A view of the point: the camera and the observed pixel.
pub type View<'a> = (&'a Camera, Point2<f64>);

/// Triangulates a point; `None` with fewer than two views, a degenerate geometry (rays
/// parallel), or a solution behind a camera.
pub fn triangulate(views: &[View]) -> Option<Vector3<f64>> {
    if views.len() < 2 {
        return None;
    }
    let mut a = Matrix4::zeros();
    for (cam, px) in views {
        let xn = cam.intrinsics.pixel_to_normalized(*px);
        let p = projection_matrix(cam);
        for row in [p.row(0) - p.row(2) * xn.x, p.row(1) - p.row(2) * xn.y] {
            let r = row.transpose();
            let r = r / r.norm();
            a += r * r.transpose();
        }
    }
    let eig = SymmetricEigen::new(a);
    let (k, _) = eig.eigenvalues.iter().enumerate().min_by(|x, y| x.1.total_cmp(y.1))?;
    let h: Vector4<f64> = eig.eigenvectors.column(k).into_owned();
    if h.w.abs() < 1e-12 * h.norm() {
        return None;
    }
    let mut x = h.xyz() / h.w;
    for _ in 0..10 {
        let mut jtj = Matrix3::zeros();
        let mut jtr = Vector3::zeros();
        for (cam, px) in views {
            let proj = cam.intrinsics.project_camera_point(&cam.to_camera_frame(&x))?;
            let j = proj.d_camera_point * cam.rotation;
            let r = proj.pixel - px;
            jtj += j.transpose() * j;
            jtr += j.transpose() * r;
        }
        let step = jtj.cholesky()?.solve(&jtr);
        x -= step;
        if step.norm() < 1e-12 * (1.0 + x.norm()) {
            break;
        }
    }
    views.iter().all(|(cam, _)| cam.to_camera_frame(&x).z > 0.0).then_some(x)
}

/// The 3×4 matrix `[R | t]` mapping homogeneous world points to the camera frame.
fn projection_matrix(cam: &Camera) -> nalgebra::Matrix3x4<f64> {
    let mut p = nalgebra::Matrix3x4::zeros();
    p.fixed_view_mut::<3, 3>(0, 0).copy_from(&cam.rotation);
    p.set_column(3, &cam.translation);
    p
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Intrinsics;
    use nalgebra::Rotation3;

    fn rig() -> Vec<Camera> {
        let k = Intrinsics { fx: 530.0, fy: 528.0, skew: 0.5, cx: 320.0, cy: 240.0, k1: -0.15, k2: 0.04 };
        let r2 = Rotation3::new(Vector3::new(0.01, -0.07, 0.0)).into_inner();
        vec![
            Camera {
                width: 640,
                height: 480,
                intrinsics: k,
                rotation: Matrix3::identity(),
                translation: Vector3::zeros(),
            },
            Camera {
                width: 640,
                height: 480,
                intrinsics: k,
                rotation: r2,
                translation: -(r2 * Vector3::new(60.0, 0.0, 0.0)),
            },
        ]
    }

    #[test]
    fn exact_pixels_triangulate_to_the_point() {
        let cams = rig();
        for x in [
            Vector3::new(0.0, 0.0, 400.0),
            Vector3::new(-120.0, 80.0, 350.0),
            Vector3::new(90.0, -60.0, 700.0),
        ] {
            let views: Vec<View> = cams.iter().map(|c| (c, c.project(&x).unwrap())).collect();
            let t = triangulate(&views).unwrap();
            assert!((t - x).norm() < 1e-9, "{t} vs {x}");
        }
    }

    #[test]
    fn one_view_is_not_enough() {
        let cams = rig();
        let x = Vector3::new(0.0, 0.0, 400.0);
        assert!(triangulate(&[(&cams[0], cams[0].project(&x).unwrap())]).is_none());
    }
}
