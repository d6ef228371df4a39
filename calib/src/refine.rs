//! The least-squares problems of the paper's refinements: kinematic parameters against 3D
//! points (§III-A3) and the full kinematic + visual model against pixels in every camera
//! (§III-B), plus a Gaussian prior wrapper for incremental re-estimation.

use crate::camera::N_INTRINSICS;
use crate::kinematics::Chain;
use crate::lm::Problem;
use crate::model::{Model, CAMERA_POSITION, CAMERA_ROTATION};
use nalgebra::{DMatrix, DVector, Matrix2x3, Matrix3, Point2, Vector3};
use std::ops::Range;

/// One 3D observation: motor readings and the measured end-effector (mm).
#[derive(Clone, Debug, PartialEq)]
pub struct PointObservation {
    pub q: Vec<f64>,
    pub point: Vector3<f64>,
}

/// End-effector positions against measured 3D points.
#[derive(Clone)]
pub struct PointProblem<'a> {
    pub chain: Chain,
    pub data: &'a [PointObservation],
}

impl Problem for PointProblem<'_> {
    fn dim(&self) -> usize {
        self.chain.dim()
    }
    fn residual_count(&self) -> usize {
        3 * self.data.len()
    }
    fn residuals(&self, r: &mut DVector<f64>) {
        for (k, obs) in self.data.iter().enumerate() {
            let e = self.chain.end_effector(&obs.q) - obs.point;
            r.fixed_rows_mut::<3>(3 * k).copy_from(&e);
        }
    }
    fn residuals_and_jacobian(&self, r: &mut DVector<f64>, j: &mut DMatrix<f64>) {
        for (k, obs) in self.data.iter().enumerate() {
            let e = self.chain.end_effector_jacobian(&obs.q, j, 3 * k, 0) - obs.point;
            r.fixed_rows_mut::<3>(3 * k).copy_from(&e);
        }
    }
    fn retract(&mut self, delta: &DVector<f64>) {
        self.chain.retract(delta.as_slice());
    }
    fn robust_blocks(&self) -> Vec<Range<usize>> {
        (0..self.data.len()).map(|k| 3 * k..3 * k + 3).collect()
    }
}

/// One pixel observation of the end-effector.
#[derive(Clone, Debug, PartialEq)]
pub struct PixelObservation {
    /// Index into the problem's list of joint readings.
    pub sample: usize,
    pub camera: usize,
    pub pixel: Point2<f64>,
}

/// Predicted pixels (eq. 5) against detections, over the whole model.
#[derive(Clone)]
pub struct ImageProblem<'a> {
    pub model: Model,
    pub readings: &'a [Vec<f64>],
    pub data: &'a [PixelObservation],
}

impl ImageProblem<'_> {
    /// Behind-camera predictions get this residual: large, finite and flat, so the solver
    /// backs away from such steps instead of producing NaN.
    const BEHIND: f64 = 1e6;
}

impl Problem for ImageProblem<'_> {
    fn dim(&self) -> usize {
        self.model.dim()
    }
    fn residual_count(&self) -> usize {
        2 * self.data.len()
    }
    fn residuals(&self, r: &mut DVector<f64>) {
        let points: Vec<Vector3<f64>> =
            self.readings.iter().map(|q| self.model.chain.end_effector(q)).collect();
        for (k, obs) in self.data.iter().enumerate() {
            let cam = &self.model.cameras[obs.camera];
            let e = match cam.intrinsics.project_camera_point(&cam.to_camera_frame(&points[obs.sample])) {
                Some(p) => p.pixel - obs.pixel,
                None => nalgebra::Vector2::repeat(Self::BEHIND),
            };
            r.fixed_rows_mut::<2>(2 * k).copy_from(&e);
        }
    }
    fn residuals_and_jacobian(&self, r: &mut DVector<f64>, j: &mut DMatrix<f64>) {
        j.fill(0.0);
        let cdim = self.model.chain.dim();
        // Chain Jacobian of every sample once; each camera's rows reuse it.
        let mut chain_j = DMatrix::zeros(3 * self.readings.len(), cdim);
        let points: Vec<Vector3<f64>> = self
            .readings
            .iter()
            .enumerate()
            .map(|(s, q)| self.model.chain.end_effector_jacobian(q, &mut chain_j, 3 * s, 0))
            .collect();
        let bases: Vec<Matrix3<f64>> =
            (0..self.model.cameras.len()).map(|k| self.model.centre_basis(k)).collect();
        for (k, obs) in self.data.iter().enumerate() {
            let cam = &self.model.cameras[obs.camera];
            let xc = cam.to_camera_frame(&points[obs.sample]);
            let Some(p) = cam.intrinsics.project_camera_point(&xc) else {
                r.fixed_rows_mut::<2>(2 * k).fill(Self::BEHIND);
                continue;
            };
            r.fixed_rows_mut::<2>(2 * k).copy_from(&(p.pixel - obs.pixel));
            let d_world: Matrix2x3<f64> = p.d_camera_point * cam.rotation;
            let block = d_world * chain_j.fixed_rows::<3>(3 * obs.sample);
            j.view_mut((2 * k, 0), (2, cdim)).copy_from(&block);
            let o = self.model.camera_offset(obs.camera);
            j.view_mut((2 * k, o), (2, N_INTRINSICS)).copy_from(&p.d_intrinsics);
            j.view_mut((2 * k, o + CAMERA_ROTATION), (2, 3))
                .copy_from(&(p.d_camera_point * -xc.cross_matrix()));
            j.view_mut((2 * k, o + CAMERA_POSITION), (2, 3)).copy_from(&(-d_world * bases[obs.camera]));
        }
    }
    fn retract(&mut self, delta: &DVector<f64>) {
        self.model.retract(delta.as_slice());
    }
    fn robust_blocks(&self) -> Vec<Range<usize>> {
        (0..self.data.len()).map(|k| 2 * k..2 * k + 2).collect()
    }
}

/// A Gaussian prior on the tangent step from the start state: extra residuals `S·δ`, where
/// `SᵀS` is the prior information matrix and `δ` the accumulated step (first order in the
/// step, which is what an incremental update makes).
#[derive(Clone)]
pub struct WithPrior<P> {
    pub inner: P,
    sqrt_information: DMatrix<f64>,
    accumulated: DVector<f64>,
}

impl<P: Problem> WithPrior<P> {
    /// `sqrt_information` has `dim` columns; its rows are extra residuals.
    pub fn new(inner: P, sqrt_information: DMatrix<f64>) -> Self {
        assert_eq!(sqrt_information.ncols(), inner.dim());
        let accumulated = DVector::zeros(inner.dim());
        WithPrior { inner, sqrt_information, accumulated }
    }
}

impl<P> WithPrior<P> {
    /// The accumulated step from the start state, the prior's centre.
    pub fn displacement(&self) -> &DVector<f64> {
        &self.accumulated
    }

    /// Multiplies each prior row by its factor (that row's σ divided by it), keeping the
    /// state and its distance from the centre.
    pub fn rescale_prior(&mut self, factors: &[f64]) {
        for (mut row, f) in self.sqrt_information.row_iter_mut().zip(factors) {
            row *= *f;
        }
    }
}

impl<P: Problem> Problem for WithPrior<P> {
    fn dim(&self) -> usize {
        self.inner.dim()
    }
    fn residual_count(&self) -> usize {
        self.inner.residual_count() + self.sqrt_information.nrows()
    }
    fn residuals(&self, r: &mut DVector<f64>) {
        let m = self.inner.residual_count();
        let mut head = DVector::zeros(m);
        self.inner.residuals(&mut head);
        r.rows_mut(0, m).copy_from(&head);
        r.rows_mut(m, self.sqrt_information.nrows()).copy_from(&(&self.sqrt_information * &self.accumulated));
    }
    fn residuals_and_jacobian(&self, r: &mut DVector<f64>, j: &mut DMatrix<f64>) {
        let m = self.inner.residual_count();
        let p = self.sqrt_information.nrows();
        let mut head = DVector::zeros(m);
        let mut jh = DMatrix::zeros(m, self.dim());
        self.inner.residuals_and_jacobian(&mut head, &mut jh);
        r.rows_mut(0, m).copy_from(&head);
        r.rows_mut(m, p).copy_from(&(&self.sqrt_information * &self.accumulated));
        j.rows_mut(0, m).copy_from(&jh);
        j.rows_mut(m, p).copy_from(&self.sqrt_information);
    }
    fn retract(&mut self, delta: &DVector<f64>) {
        self.inner.retract(delta);
        self.accumulated += delta;
    }
    fn robust_blocks(&self) -> Vec<Range<usize>> {
        self.inner.robust_blocks()
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::camera::{Camera, Intrinsics};
    use crate::kinematics::{so3_exp, Joint, Pose};

    pub(crate) fn fixture() -> Model {
        let chain = Chain {
            base: Pose {
                rotation: so3_exp(&Vector3::new(0.3, -0.2, 0.1)),
                translation: Vector3::new(-20.0, 30.0, 380.0),
            },
            joints: vec![
                Joint { d: 5.0, r: 10.0, alpha: 1.2, beta: 0.0, offset: 0.1, gear: 1.5 },
                Joint { d: -3.0, r: 120.0, alpha: 0.0, beta: 0.0, offset: -0.2, gear: 0.8 },
                Joint { d: 0.0, r: 0.0, alpha: 0.0, beta: 0.0, offset: 0.05, gear: 2.0 },
            ],
            tool: Vector3::new(60.0, 0.0, 20.0),
        };
        // Every distortion term non-zero, so the Jacobian check covers p1, p2 and k3 too.
        let k = Intrinsics {
            fx: 530.0,
            fy: 525.0,
            skew: 0.3,
            cx: 320.0,
            cy: 240.0,
            k1: -0.1,
            k2: 0.03,
            p1: 1.5e-3,
            p2: -7e-4,
            k3: 0.02,
        };
        let r2 = so3_exp(&Vector3::new(0.01, -0.06, 0.0));
        let cameras = vec![
            Camera {
                width: 640,
                height: 480,
                intrinsics: k,
                rotation: so3_exp(&Vector3::new(0.02, 0.01, 0.0)),
                translation: Vector3::new(1.0, 2.0, 3.0),
            },
            Camera {
                width: 640,
                height: 480,
                intrinsics: k,
                rotation: r2,
                translation: -(r2 * Vector3::new(60.0, 1.0, 0.0)),
            },
        ];
        Model { chain, cameras }
    }

    fn check_jacobian<P: Problem>(p: &P, names: &dyn Fn(usize) -> String) {
        crate::lm::assert_jacobian_matches_finite_differences(p, 1e-6, 1e-4, names);
    }

    fn readings() -> Vec<Vec<f64>> {
        (0..6).map(|k| vec![0.1 * k as f64, -0.3 + 0.05 * k as f64, 0.2 * (k as f64).sin()]).collect()
    }

    #[test]
    fn image_jacobian_matches_finite_differences() {
        let model = fixture();
        let q = readings();
        let data: Vec<PixelObservation> = (0..q.len())
            .flat_map(|s| {
                (0..2).map(move |c| PixelObservation {
                    sample: s,
                    camera: c,
                    pixel: Point2::new(300.0 + s as f64, 200.0),
                })
            })
            .collect();
        let p = ImageProblem { model: model.clone(), readings: &q, data: &data };
        check_jacobian(&p, &|i| model.parameter_name(i));
    }

    #[test]
    fn point_and_prior_jacobians_match_finite_differences() {
        let model = fixture();
        let data: Vec<PointObservation> = readings()
            .into_iter()
            .map(|q| PointObservation { q, point: Vector3::new(1.0, 2.0, 400.0) })
            .collect();
        let p = PointProblem { chain: model.chain.clone(), data: &data };
        check_jacobian(&p, &|i| model.chain.parameter_name(i));
        let n = p.dim();
        let s = DMatrix::from_fn(n, n, |a, b| if a <= b { 1.0 + (a * 7 + b) as f64 * 0.01 } else { 0.0 });
        let mut wp = WithPrior::new(p, s);
        let mut d = DVector::zeros(n);
        d[7] = 0.01;
        wp.retract(&d);
        check_jacobian(&wp, &|i| model.chain.parameter_name(i));
    }

    #[test]
    fn baseline_step_keeps_other_camera_distance_and_moves_along_baseline() {
        let mut model = fixture();
        let before = (model.cameras[1].centre() - model.cameras[0].centre()).norm();
        let mut d = vec![0.0; model.dim()];
        let o = model.camera_offset(1);
        let pos = o + CAMERA_POSITION;
        d[pos] = 2.0;
        d[pos + 1] = -1.0;
        model.retract(&d);
        let after = (model.cameras[1].centre() - model.cameras[0].centre()).norm();
        assert!((before - after).abs() < 1e-9, "pos1/pos2 must not change the baseline");
        d[pos] = 0.0;
        d[pos + 1] = 0.0;
        d[pos + 2] = 0.5;
        model.retract(&d);
        let grown = (model.cameras[1].centre() - model.cameras[0].centre()).norm();
        assert!((grown - before - 0.5).abs() < 1e-9);
    }
}
