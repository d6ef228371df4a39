//! Triangulation from two or more calibrated views (paper §II-B): a linear least-squares
//! intersection of the undistorted viewing rays, then Gauss-Newton on the pixel
//! reprojection error.

use crate::camera::Camera;
use nalgebra::{Matrix3, Point2, SymmetricEigen, Vector3};

/// A view of the point: the camera and the observed pixel.
pub type View<'a> = (&'a Camera, Point2<f64>);

/// Triangulates a point; `None` with fewer than two views, a degenerate geometry (rays
/// parallel), or a solution behind a camera.
pub fn triangulate(views: &[View]) -> Option<Vector3<f64>> {
    if views.len() < 2 {
        return None;
    }
    // Linear start: the point nearest to every viewing ray in the least-squares sense,
    // Σ (I − d dᵀ) X = Σ (I − d dᵀ) C. Unlike the homogeneous DLT it needs no
    // normalisation, as every term is in millimetres.
    let mut a = Matrix3::zeros();
    let mut b = Vector3::zeros();
    for (cam, px) in views {
        let xn = cam.intrinsics.pixel_to_normalized(*px);
        let d = (cam.rotation.transpose() * Vector3::new(xn.x, xn.y, 1.0)).normalize();
        let m = Matrix3::identity() - d * d.transpose();
        a += m;
        b += m * cam.centre();
    }
    if SymmetricEigen::new(a).eigenvalues.min() < 1e-12 {
        return None;
    }
    let mut x = a.cholesky()?.solve(&b);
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Intrinsics;
    use nalgebra::Rotation3;

    fn rig() -> Vec<Camera> {
        let k = Intrinsics {
            fx: 530.0,
            fy: 528.0,
            skew: 0.5,
            cx: 320.0,
            cy: 240.0,
            k1: -0.15,
            k2: 0.04,
            p1: 8e-4,
            p2: -5e-4,
            k3: 0.01,
        };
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
    fn noisy_pixels_triangulate_near_the_point() {
        // Regression: a homogeneous DLT without normalisation failed on such input.
        let cams = rig();
        let x = Vector3::new(-80.0, 108.0, 417.0);
        let views: Vec<View> = cams
            .iter()
            .enumerate()
            .map(|(k, c)| (c, c.project(&x).unwrap() + nalgebra::Vector2::new(0.4, -0.3) * (k as f64 - 0.5)))
            .collect();
        let t = triangulate(&views).expect("well-posed stereo geometry");
        assert!((t - x).norm() < 5.0, "{t} vs {x}");
    }

    #[test]
    fn one_view_is_not_enough() {
        let cams = rig();
        let x = Vector3::new(0.0, 0.0, 400.0);
        assert!(triangulate(&[(&cams[0], cams[0].project(&x).unwrap())]).is_none());
    }
}
