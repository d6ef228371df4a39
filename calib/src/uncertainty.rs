//! Predictions with their uncertainty, and residuals normalised by it: what a controller
//! querying the model needs, and what drift detection tests (a residual is judged against
//! the measurement noise *and* the model's own uncertainty at that pose).

use crate::model::{Model, CAMERA_DIM};
use crate::refine::pixel_jacobian;
use nalgebra::{Const, DMatrix, Dyn, Matrix2, Matrix3, MatrixView, Point2, Vector3, U3};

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
///
/// This is the prediction service's hot path (1 kHz, p99 ≤ 100 µs round trip), so the
/// Jacobians are never formed over the whole parameter vector. Camera k's pixel row pair
/// is `J = [A | B]` over the chain's columns and camera k's own (zero elsewhere), with
/// `A = D·Jp` (`D` = ∂pixel/∂point, `Jp` = the 3 × cdim end-effector Jacobian) and `B` =
/// ∂pixel/∂camera k, so `J Σ Jᵀ = D·P·Dᵀ + A Σck Bᵀ + B Σkc Aᵀ + B Σkk Bᵀ` with
/// `P = Jp Σcc Jpᵀ`, the point's covariance: only the chain block and camera k's rows and
/// columns of Σ are read, and every intermediate is of fixed size, on the stack (`Jp` is
/// the one allocation besides the result's). Both cross blocks are formed, not one and its
/// transpose, so a Σ that is not exactly symmetric (the round-off of an inverse) gives
/// what the full `J Σ Jᵀ` gives.
///
/// The point's covariance reads only the chain's block, so a chain-sized `covariance` is
/// enough for it; the pixels' need all of `model`'s parameters (it panics otherwise, when
/// a camera sees the point).
pub fn predict(model: &Model, covariance: Option<&DMatrix<f64>>, q: &[f64]) -> Prediction {
    predict_approached(model, covariance, q, &[])
}

/// [`predict`] at readings approached from `approach` (one side per joint, or none: every
/// side unknown), for a model with backlash: the daemon's drift monitor knows each sample's
/// sides from the encoder stream, a prediction request does not.
pub fn predict_approached(
    model: &Model,
    covariance: Option<&DMatrix<f64>>,
    q: &[f64],
    approach: &[i8],
) -> Prediction {
    let cdim = model.chain.dim();
    let mut jp_data = vec![0.0; 3 * cdim];
    // A chain that models compliance bends under the torques at `q` (none otherwise: no
    // allocation on the prediction path).
    let torque = model.chain.gravity_torques(q, approach);
    let state = crate::kinematics::JointState { approach, torque: &torque };
    let point = model.chain.kinematics().end_effector_jacobian_in(q, state, &mut jp_data);
    let jp = MatrixView::<f64, U3, Dyn>::from_slice(&jp_data, cdim);
    let point_covariance = match covariance {
        // Σ_j (Jp·Σcc[:, j])·Jp[:, j]ᵀ: no 3 × cdim intermediate.
        Some(c) => (0..cdim).fold(Matrix3::zeros(), |acc, j| {
            acc + jp * c.generic_view((0, j), (Dyn(cdim), Const::<1>)) * jp.column(j).transpose()
        }),
        None => Matrix3::zeros(),
    };
    let pixels = model
        .cameras
        .iter()
        .enumerate()
        .map(|(k, cam)| {
            let pixel = cam.project(&point).filter(|p| cam.in_image(p))?;
            let covariance = match covariance {
                Some(c) => {
                    assert_eq!(c.shape(), (model.dim(), model.dim()), "a covariance over the whole model");
                    let o = model.camera_offset(k);
                    let pj = pixel_jacobian(cam, &model.centre_basis(k), &point)
                        .expect("project saw the point in front of the camera");
                    let (d, b) = (pj.d_point, pj.d_camera);
                    // Jp·Σck (3 × CAMERA_DIM) and Σkc·Jpᵀ (CAMERA_DIM × 3).
                    let jp_sck = jp * c.generic_view((0, o), (Dyn(cdim), Const::<CAMERA_DIM>));
                    let skc_jpt = c.generic_view((o, 0), (Const::<CAMERA_DIM>, Dyn(cdim))) * jp.transpose();
                    d * point_covariance * d.transpose()
                        + d * jp_sck * b.transpose()
                        + b * skc_jpt * d.transpose()
                        + b * c.fixed_view::<CAMERA_DIM, CAMERA_DIM>(o, o) * b.transpose()
                }
                None => Matrix2::zeros(),
            };
            Some(PixelPrediction { pixel, covariance })
        })
        .collect();
    Prediction { point, point_covariance, pixels }
}

/// Squared Mahalanobis norm of the pixel residuals of one sample and its degrees of
/// freedom, against its pixels' σ (px; `sigma`, one per camera, as `Sample::pixel_sigma`;
/// `pixel_sigma` where it has none or none usable, `samples::known_sigma`) of detection noise plus the prediction's own
/// covariance. `None` when no camera both predicts and sees the end-effector.
pub fn pixel_chi2(
    prediction: &Prediction,
    observed: &[Option<Point2<f64>>],
    sigma: &[f64],
    pixel_sigma: f64,
) -> Option<(f64, usize)> {
    let mut chi2 = 0.0;
    let mut dof = 0;
    for (c, (pred, seen)) in prediction.pixels.iter().zip(observed).enumerate() {
        if let (Some(p), Some(o)) = (pred, seen) {
            let sigma = crate::samples::known_sigma(sigma, c).unwrap_or(pixel_sigma);
            let s = p.covariance + Matrix2::identity() * sigma * sigma;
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
    use crate::camera::Camera;
    use crate::dense_reference::lcg;
    use crate::kinematics::tests::random_chain;
    use crate::refine::tests::fixture;
    use crate::refine::{ImageProblem, PixelObservation};
    use nalgebra::SMatrix;
    use std::panic::{catch_unwind, AssertUnwindSafe};

    /// The former `predict`, kept as the reference: for each camera the image problem's
    /// dense Jacobian over the whole parameter vector (from a clone of the model), and
    /// `J Σ Jᵀ` with heap-allocated products.
    fn dense_predict(model: &Model, covariance: Option<&DMatrix<f64>>, q: &[f64]) -> Prediction {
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
        let readings = [crate::refine::Reading::unapproached(q.to_vec())];
        let pixels = model
            .cameras
            .iter()
            .enumerate()
            .map(|(k, cam)| {
                let pixel = cam.project(&point).filter(|p| cam.in_image(p))?;
                let covariance = match covariance {
                    Some(c) => {
                        let data = [PixelObservation { sample: 0, camera: k, pixel, weight: 1.0 }];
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

    /// A dense, non-diagonal, positive definite `n × n` covariance of scale `sd`²:
    /// `sd²·(L·Lᵀ/n + 0.1·I)`, L uniform in [−1, 1).
    fn dense_covariance(n: usize, sd: f64, seed: u64) -> DMatrix<f64> {
        let mut s = seed;
        let l = DMatrix::from_fn(n, n, |_, _| lcg(&mut s));
        (&l * l.transpose() / n as f64 + DMatrix::identity(n, n) * 0.1) * (sd * sd)
    }

    /// The fixture's lens at `centre`, looking at `target`.
    fn camera_looking_at(centre: Vector3<f64>, target: Vector3<f64>) -> Camera {
        let z = (target - centre).normalize();
        let x = z.cross(&Vector3::y()).normalize();
        let rotation = Matrix3::from_rows(&[x.transpose(), z.cross(&x).transpose(), z.transpose()]);
        Camera { translation: -(rotation * centre), rotation, ..fixture().cameras[0].clone() }
    }

    /// A random chain of `joints` joints from `seed`, readings for it, and four cameras:
    /// two looking at the end-effector from 600–800 mm, one facing away from it (behind)
    /// and one looking 70° past it (in front, outside the image).
    fn random_case(seed: u64, joints: usize) -> (Model, Vec<f64>) {
        let chain = random_chain(seed, joints);
        let mut s = seed ^ 0x9e37_79b9;
        let q: Vec<f64> = (0..joints).map(|_| lcg(&mut s)).collect();
        let x = chain.end_effector(&q);
        let mut at =
            |scale: f64| x + Vector3::new(lcg(&mut s) * 0.5, lcg(&mut s) * 0.5, -1.0).normalize() * scale;
        let (c1, c2, c3) = (at(600.0), at(800.0), at(700.0));
        let side = (x - c3).normalize().cross(&Vector3::x()).normalize()
            * (x - c3).norm()
            * 70f64.to_radians().tan();
        let cameras = vec![
            camera_looking_at(c1, x),
            camera_looking_at(c2, x),
            camera_looking_at(c3, c3 - (x - c3)),
            camera_looking_at(c3, x + side),
        ];
        let model = Model { chain, cameras };
        assert!(model.cameras[2].project(&x).is_none(), "camera 3 faces away");
        assert!(
            model.cameras[3].project(&x).is_some_and(|p| !model.cameras[3].in_image(&p)),
            "camera 4 misses"
        );
        (model, q)
    }

    /// Every model of the tests with its readings: the fixture at three readings and
    /// random robots of 3 to 7 joints.
    fn cases() -> Vec<(Model, Vec<f64>)> {
        let fixture_cases =
            [[0.3, -0.2, 0.5], [0.1, 0.2, 0.3], [-0.7, 0.4, 1.1]].map(|q| (fixture(), q.to_vec()));
        let random = (3..=7).flat_map(|n| (0..2).map(move |rep| random_case(10 * n as u64 + rep, n)));
        fixture_cases.into_iter().chain(random).collect()
    }

    fn assert_close<const R: usize>(
        got: &SMatrix<f64, R, R>,
        want: &SMatrix<f64, R, R>,
        tolerance: f64,
        what: &str,
    ) {
        let err = (got - want).norm();
        assert!(err <= tolerance * want.norm(), "{what}: got {got} want {want} (|difference| {err:e})");
    }

    fn assert_same(got: &Prediction, want: &Prediction, what: &str) {
        assert_eq!(got.point, want.point, "{what}: point");
        assert_close(
            &got.point_covariance,
            &want.point_covariance,
            1e-9,
            &format!("{what}: point covariance"),
        );
        assert_eq!(got.pixels.len(), want.pixels.len());
        for (k, (g, w)) in got.pixels.iter().zip(&want.pixels).enumerate() {
            match (g, w) {
                (Some(g), Some(w)) => {
                    assert_eq!(g.pixel, w.pixel, "{what}: camera {k}'s pixel");
                    assert_close(
                        &g.covariance,
                        &w.covariance,
                        1e-9,
                        &format!("{what}: camera {k}'s covariance"),
                    );
                }
                (None, None) => {}
                _ => panic!("{what}: camera {k}: got {g:?}, want {w:?}"),
            }
        }
    }

    #[test]
    fn factored_propagation_equals_the_dense_jacobian() {
        for (i, (model, q)) in cases().iter().enumerate() {
            let n = model.dim();
            let what = format!("case {i} ({} joints)", model.chain.joints.len());
            assert_same(
                &predict(model, None, q),
                &dense_predict(model, None, q),
                &format!("{what}, no covariance"),
            );
            let diagonal =
                DMatrix::from_fn(n, n, |a, b| if a == b { 1e-6 * (1.0 + a as f64 / n as f64) } else { 0.0 });
            let full = dense_covariance(n, 1e-3, i as u64 + 1);
            for (name, c) in [("diagonal", &diagonal), ("full", &full)] {
                assert_same(
                    &predict(model, Some(c), q),
                    &dense_predict(model, Some(c), q),
                    &format!("{what}, {name}"),
                );
            }
            let p = predict(model, Some(&full), q);
            assert!(p.pixels[..2].iter().all(Option::is_some), "{what}: the cameras that look see it");
            assert!(p.pixels[2..].iter().all(Option::is_none), "{what}: the others do not");
        }
    }

    #[test]
    fn a_chain_sized_covariance_serves_the_point_only() {
        let (model, q) = random_case(1, 6);
        let cdim = model.chain.dim();
        let c = dense_covariance(cdim, 1e-3, 9);
        // No camera that sees the point: the chain's block is all that is read.
        let blind = Model { cameras: model.cameras[2..].to_vec(), ..model.clone() };
        assert_same(&predict(&blind, Some(&c), &q), &dense_predict(&blind, Some(&c), &q), "blind cameras");
        let arm = Model { cameras: vec![], ..model.clone() };
        assert_same(&predict(&arm, Some(&c), &q), &dense_predict(&arm, Some(&c), &q), "no cameras");
        // A camera that sees it needs its own parameters' covariance, as before.
        for f in [predict, dense_predict] {
            assert!(catch_unwind(AssertUnwindSafe(|| f(&model, Some(&c), &q))).is_err());
        }
    }

    #[test]
    fn pixel_covariance_is_that_of_the_finite_difference_jacobian() {
        // J by central differences of the projected end-effector as `retract` perturbs each
        // parameter; the propagated covariance must be J Σ Jᵀ for a full Σ.
        let h = 1e-6;
        for (i, (model, q)) in cases().iter().enumerate() {
            let n = model.dim();
            let c = dense_covariance(n, 1e-3, 100 + i as u64);
            let pred = predict(model, Some(&c), q);
            let pixels = |step: &[f64]| {
                let mut m = model.clone();
                m.retract(step);
                let x = m.predict_point(q);
                m.cameras.iter().map(|cam| cam.project(&x)).collect::<Vec<_>>()
            };
            let mut j: Vec<DMatrix<f64>> = vec![DMatrix::zeros(2, n); model.cameras.len()];
            for p in 0..n {
                let mut step = vec![0.0; n];
                step[p] = h;
                let plus = pixels(&step);
                step[p] = -h;
                let minus = pixels(&step);
                for (k, (a, b)) in plus.iter().zip(&minus).enumerate() {
                    if let (Some(a), Some(b)) = (a, b) {
                        j[k].set_column(p, &((a - b) / (2.0 * h)));
                    }
                }
            }
            for (k, px) in pred.pixels.iter().enumerate() {
                let Some(px) = px else { continue };
                let m = &j[k] * &c * j[k].transpose();
                let want = Matrix2::new(m[(0, 0)], m[(0, 1)], m[(1, 0)], m[(1, 1)]);
                assert_close(&px.covariance, &want, 1e-6, &format!("case {i}, camera {k}"));
            }
        }
    }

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
        let seen = [Some(p + nalgebra::Vector2::new(3.0, 4.0)), None];
        let (chi2, dof) = pixel_chi2(&pred, &seen, &[], 1.0).unwrap();
        assert_eq!(dof, 2);
        assert!((chi2 - 25.0).abs() < 1e-9);
        assert!(pixel_chi2(&pred, &[None, None], &[], 1.0).is_none());
        // The sample's own σ where it has one.
        let (chi2, _) = pixel_chi2(&pred, &seen, &[2.5, 9.0], 1.0).unwrap();
        assert!((chi2 - 4.0).abs() < 1e-9, "{chi2}");
        // One that is not a σ is not used, as the fits do not use it.
        for bad in [0.0, -2.5, f64::NAN, f64::INFINITY] {
            let (chi2, _) = pixel_chi2(&pred, &seen, &[bad, 9.0], 1.0).unwrap();
            assert!((chi2 - 25.0).abs() < 1e-9, "σ {bad}: {chi2}");
        }
    }
}
