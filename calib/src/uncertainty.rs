//! Predictions with their uncertainty, and residuals normalised by it: what a controller
//! querying the model needs, and what drift detection tests (a residual is judged against
//! the measurement noise *and* the model's own uncertainty at that pose).

use crate::model::Model;
use crate::refine::{ImageProblem, PixelObservation};
use nalgebra::{DMatrix, Matrix2, Matrix3, Point2, Vector3};

/// A predicted pixel and its 2×2 covariance (px²).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PixelPrediction {
    pub pixel: Point2<f64>,
    pub covariance: Matrix2<f64>,
}

/// A prediction for one set of joint readings.
#[derive(Clone, Debug, PartialEq)]
pub struct Prediction {
    pub point: Vector3<f64>,
    /// 3×3 covariance of the point (mm²) from the model's parameter covariance.
    pub point_covariance: Matrix3<f64>,
    /// Per camera; `None` outside the image or behind the camera.
    pub pixels: Vec<Option<PixelPrediction>>,
}

/// Predicts the end-effector and its pixels at readings `q`, propagating `covariance`
/// (over `model`'s parameter vector) to first order: `J Σ Jᵀ`.
pub fn predict(model: &Model, covariance: Option<&DMatrix<f64>>, q: &[f64]) -> Prediction {
    let cdim = model.chain.dim();
    let mut jp = DMatrix::zeros(3, cdim);
    let point = model.chain.kinematics().end_effector_jacobian(q, jp.as_mut_slice());
    let point_covariance = match covariance {
        Some(c) => {
            let c = c.view((0, 0), (cdim, cdim));
            let m = &jp * c * jp.transpose();
            Matrix3::from_fn(|a, b| m[(a, b)])
        }
        None => Matrix3::zeros(),
    };
    let readings = [q.to_vec()];
    let pixels = model
        .cameras
        .iter()
        .enumerate()
        .map(|(k, cam)| {
            let pixel = cam.project(&point).filter(|p| cam.in_image(p))?;
            let covariance = match covariance {
                Some(c) => {
                    let data = [PixelObservation { sample: 0, camera: k, pixel }];
                    let problem = ImageProblem { model: model.clone(), readings: &readings, data: &data };
                    let (_, j) = crate::lm::dense_jacobian(&problem);
                    let m = &j * c * j.transpose();
                    Matrix2::new(m[(0, 0)], m[(0, 1)], m[(1, 0)], m[(1, 1)])
                }
                None => Matrix2::zeros(),
            };
            Some(PixelPrediction { pixel, covariance })
        })
        .collect();
    Prediction { point, point_covariance, pixels }
}

/// Squared Mahalanobis norm of the pixel residuals of one sample and its degrees of
/// freedom, against `pixel_sigma` (px) of detection noise plus the prediction's own
/// covariance. `None` when no camera both predicts and sees the end-effector.
pub fn pixel_chi2(
    prediction: &Prediction,
    observed: &[Option<Point2<f64>>],
    pixel_sigma: f64,
) -> Option<(f64, usize)> {
    let mut chi2 = 0.0;
    let mut dof = 0;
    for (pred, seen) in prediction.pixels.iter().zip(observed) {
        if let (Some(p), Some(o)) = (pred, seen) {
            let s = p.covariance + Matrix2::identity() * pixel_sigma * pixel_sigma;
            let r = o - p.pixel;
            chi2 += (r.transpose() * s.try_inverse()? * r)[(0, 0)];
            dof += 2;
        }
    }
    (dof > 0).then_some((chi2, dof))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::refine::tests::fixture;

    #[test]
    fn propagated_covariance_matches_sampling() {
        // Perturb the model by draws from a known covariance; the spread of the predicted
        // point must match J Σ Jᵀ.
        let model = fixture();
        let dim = model.dim();
        let sd: Vec<f64> = (0..dim).map(|i| if i < model.chain.dim() { 1e-3 } else { 0.0 }).collect();
        let cov = DMatrix::from_fn(dim, dim, |a, b| if a == b { sd[a] * sd[a] } else { 0.0 });
        let q = [0.3, -0.2, 0.5];
        let pred = predict(&model, Some(&cov), &q);
        let mut s = 12345u64;
        let mut normal = move || {
            // Box-Muller on a small LCG: deterministic, no extra dependency.
            let mut u = || {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                ((s >> 11) as f64 + 0.5) / (1u64 << 53) as f64
            };
            (-2.0 * u().ln()).sqrt() * (std::f64::consts::TAU * u()).cos()
        };
        let n = 4000;
        let mut acc = Matrix3::zeros();
        for _ in 0..n {
            let delta: Vec<f64> = sd.iter().map(|s| s * normal()).collect();
            let mut m = model.clone();
            m.retract(&delta);
            let d = m.predict_point(&q) - pred.point;
            acc += d * d.transpose();
        }
        let sampled = acc / n as f64;
        let rel = (sampled - pred.point_covariance).norm() / pred.point_covariance.norm();
        assert!(rel < 0.1, "sampled {sampled} vs propagated {}", pred.point_covariance);
        let px = pred.pixels[0].expect("visible");
        assert!(px.covariance[(0, 0)] > 0.0 && px.covariance[(1, 1)] > 0.0);
    }

    #[test]
    fn chi2_counts_seen_cameras_only() {
        let model = fixture();
        let pred = predict(&model, None, &[0.1, 0.2, 0.3]);
        let p = pred.pixels[0].unwrap().pixel;
        let (chi2, dof) =
            pixel_chi2(&pred, &[Some(p + nalgebra::Vector2::new(3.0, 4.0)), None], 1.0).unwrap();
        assert_eq!(dof, 2);
        assert!((chi2 - 25.0).abs() < 1e-9);
        assert!(pixel_chi2(&pred, &[None, None], 1.0).is_none());
    }
}
