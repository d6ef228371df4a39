//! The least-squares problems of the paper's refinements: kinematic parameters against 3D
//! points (§III-A3) and the full kinematic + visual model against pixels in every camera
//! (§III-B), plus a Gaussian prior wrapper for incremental re-estimation.

use crate::camera::{Camera, N_INTRINSICS};
use crate::kinematics::{Chain, JointState};
use crate::lm::{Block, NormalEquations, Problem};
use crate::model::{Model, CAMERA_DIM, CAMERA_POSITION, CAMERA_ROTATION};
use nalgebra::{DMatrix, DVector, Matrix2x3, Matrix3, Point2, SMatrix, Vector2, Vector3};

/// One 3D observation: motor readings and the measured end-effector (mm).
#[derive(Clone, Debug, PartialEq)]
pub struct PointObservation {
    /// Where the arm was, as a pixel observation's.
    pub reading: Reading,
    pub point: Vector3<f64>,
}

/// One sample's motor readings and the side each joint approached them from
/// (`kinematics::Approach`; empty: unknown), which a chain that models backlash needs, and
/// the gravity torques a chain that models compliance bends under (empty until a
/// refinement fills them from the chain it starts from, [`loaded`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Reading {
    pub q: Vec<f64>,
    pub approach: Vec<i8>,
    pub torque: Vec<f64>,
}

impl Reading {
    /// Readings whose approach is not known.
    pub fn unapproached(q: Vec<f64>) -> Reading {
        Reading { q, ..Reading::default() }
    }

    /// These readings with the gravity torques of `chain` (none without compliance).
    pub fn loaded(&self, chain: &Chain) -> Reading {
        Reading { torque: chain.gravity_torques(&self.q, &self.approach), ..self.clone() }
    }

    fn state(&self) -> JointState<'_> {
        JointState { approach: &self.approach, torque: &self.torque }
    }
}

/// `readings` with the gravity torques `chain` puts on its joints there, where they have
/// none and `chain` models compliance (else as given): a refinement holds them as data, so
/// its Jacobian is exact. Torques from the model a refinement starts from are off by the
/// start's geometric error; a caller that knows a better geometry gives them
/// ([`torques_of`]).
pub fn loaded<'a>(chain: &Chain, readings: &'a [Reading]) -> std::borrow::Cow<'a, [Reading]> {
    if chain.compliance.is_empty() || readings.iter().all(|r| !r.torque.is_empty()) {
        return readings.into();
    }
    torques_of(chain, readings).into()
}

/// `readings` with the gravity torques of `chain` (none without compliance).
pub fn torques_of(chain: &Chain, readings: &[Reading]) -> Vec<Reading> {
    readings.iter().map(|r| r.loaded(chain)).collect()
}

/// [`loaded`] for 3D observations.
pub fn loaded_points<'a>(
    chain: &Chain,
    data: &'a [PointObservation],
) -> std::borrow::Cow<'a, [PointObservation]> {
    if chain.compliance.is_empty() || data.iter().all(|o| !o.reading.torque.is_empty()) {
        return data.into();
    }
    data.iter()
        .map(|o| PointObservation { reading: o.reading.loaded(chain), point: o.point })
        .collect::<Vec<_>>()
        .into()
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
    fn visit(&self, jacobian: bool, visitor: &mut dyn FnMut(Block<'_>)) {
        let dim = self.chain.dim();
        let columns: Vec<usize> = (0..dim).collect();
        let mut j = vec![0.0; 3 * dim];
        let mut kinematics = self.chain.kinematics();
        for obs in self.data {
            let (e, columns, jacobian) = if jacobian {
                let state = obs.reading.state();
                let e = kinematics.end_effector_jacobian_in(&obs.reading.q, state, &mut j) - obs.point;
                (e, &columns[..], &j[..])
            } else {
                let state = obs.reading.state();
                (kinematics.end_effector_in(&obs.reading.q, state) - obs.point, &[][..], &[][..])
            };
            visitor(Block { residuals: e.as_slice(), columns, jacobian, robust: true });
        }
    }
    fn retract(&mut self, delta: &DVector<f64>) {
        self.chain.retract(delta.as_slice());
    }
}

/// One pixel observation of the end-effector.
#[derive(Clone, Debug, PartialEq)]
pub struct PixelObservation {
    /// Index into the problem's list of joint readings.
    pub sample: usize,
    pub camera: usize,
    pub pixel: Point2<f64>,
    /// The pixel's residual and its rows of the Jacobian are multiplied by this: the data
    /// set's typical pixel σ over this one's (`pipeline::pixel_observations`), so a typical
    /// pixel weighs 1 and the robust loss and the noise estimates stay in its pixels, while
    /// a pose whose frames disagreed (the arm still moving) counts for less.
    pub weight: f64,
}

/// A world point's pixel in one camera with its derivatives: the two rows of the full
/// model's Jacobian that pixel contributes, in factored form. Shared by [`ImageProblem`]
/// and `uncertainty::predict`, which needs the same rows without building a problem.
#[derive(Clone, Copy, Debug)]
pub(crate) struct PixelJacobian {
    pub pixel: Point2<f64>,
    /// ∂pixel/∂X for the world point X: the chain's columns are this times ∂X/∂chain.
    pub d_point: Matrix2x3<f64>,
    /// ∂pixel/∂(the camera's own `CAMERA_DIM` parameters), in the model's layout.
    pub d_camera: SMatrix<f64, 2, CAMERA_DIM>,
}

/// The pixel of world point `point` in `cam` and its derivatives (see [`PixelJacobian`]);
/// `basis` is the camera's `Model::centre_basis`. `None` on or behind the image plane.
pub(crate) fn pixel_jacobian(
    cam: &Camera,
    basis: &Matrix3<f64>,
    point: &Vector3<f64>,
) -> Option<PixelJacobian> {
    let xc = cam.to_camera_frame(point);
    let p = cam.intrinsics.project_camera_point(&xc)?;
    let d_point: Matrix2x3<f64> = p.d_camera_point * cam.rotation;
    let mut d_camera = SMatrix::<f64, 2, CAMERA_DIM>::zeros();
    d_camera.fixed_view_mut::<2, N_INTRINSICS>(0, 0).copy_from(&p.d_intrinsics);
    d_camera.fixed_view_mut::<2, 3>(0, CAMERA_ROTATION).copy_from(&(p.d_camera_point * -xc.cross_matrix()));
    d_camera.fixed_view_mut::<2, 3>(0, CAMERA_POSITION).copy_from(&(-d_point * basis));
    Some(PixelJacobian { pixel: p.pixel, d_point, d_camera })
}

/// Predicted pixels (eq. 5) against detections, over the whole model.
#[derive(Clone)]
pub struct ImageProblem<'a> {
    pub model: Model,
    pub readings: &'a [Reading],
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
    /// A pixel depends on the chain and on its own camera: its block's columns are the
    /// chain's, then that camera's `CAMERA_DIM`. The end-effector (and its Jacobian) of a
    /// sample is computed once for the consecutive observations of that sample (the
    /// cameras that saw it).
    fn visit(&self, jacobian: bool, visitor: &mut dyn FnMut(Block<'_>)) {
        let cdim = self.model.chain.dim();
        let bases: Vec<Matrix3<f64>> =
            (0..self.model.cameras.len()).map(|k| self.model.centre_basis(k)).collect();
        let mut kinematics = self.model.chain.kinematics();
        let mut chain_j = vec![0.0; 3 * cdim];
        let mut columns: Vec<usize> = (0..cdim + CAMERA_DIM).collect();
        let mut j = DMatrix::zeros(2, cdim + CAMERA_DIM);
        let mut current: Option<(usize, Vector3<f64>)> = None;
        for obs in self.data {
            let point = match current {
                Some((s, x)) if s == obs.sample => x,
                _ => {
                    let r = &self.readings[obs.sample];
                    let x = if jacobian {
                        kinematics.end_effector_jacobian_in(&r.q, r.state(), &mut chain_j)
                    } else {
                        kinematics.end_effector_in(&r.q, r.state())
                    };
                    current = Some((obs.sample, x));
                    x
                }
            };
            let cam = &self.model.cameras[obs.camera];
            let Some(p) = pixel_jacobian(cam, &bases[obs.camera], &point) else {
                let e = Vector2::repeat(Self::BEHIND);
                visitor(Block { residuals: e.as_slice(), columns: &[], jacobian: &[], robust: true });
                continue;
            };
            let e = (p.pixel - obs.pixel) * obs.weight;
            if !jacobian {
                visitor(Block { residuals: e.as_slice(), columns: &[], jacobian: &[], robust: true });
                continue;
            }
            let d_point = p.d_point * obs.weight;
            for (out, d) in j.as_mut_slice()[..2 * cdim].chunks_exact_mut(2).zip(chain_j.chunks_exact(3)) {
                out.copy_from_slice((d_point * Vector3::new(d[0], d[1], d[2])).as_slice());
            }
            j.fixed_view_mut::<2, CAMERA_DIM>(0, cdim).copy_from(&(p.d_camera * obs.weight));
            let o = self.model.camera_offset(obs.camera);
            for (k, c) in columns[cdim..].iter_mut().enumerate() {
                *c = o + k;
            }
            visitor(Block {
                residuals: e.as_slice(),
                columns: &columns,
                jacobian: j.as_slice(),
                robust: true,
            });
        }
    }
    fn retract(&mut self, delta: &DVector<f64>) {
        self.model.retract(delta.as_slice());
    }
}

/// A Gaussian prior on the tangent step from the start state: extra residuals `S·δ`, where
/// `SᵀS` is the prior information matrix and `δ` the accumulated step (first order in the
/// step, which is what an incremental update makes). Each row of `S` is a block of its own
/// over its nonzero columns, never down-weighted by the robust loss.
#[derive(Clone)]
pub struct WithPrior<P> {
    pub inner: P,
    sqrt_information: DMatrix<f64>,
    accumulated: DVector<f64>,
    /// Per row of `S`, its nonzero columns and their entries (column-major 1 × k).
    rows: Vec<(Vec<usize>, Vec<f64>)>,
}

impl<P: Problem> WithPrior<P> {
    /// `sqrt_information` has `dim` columns; its rows are extra residuals.
    pub fn new(inner: P, sqrt_information: DMatrix<f64>) -> Self {
        assert_eq!(sqrt_information.ncols(), inner.dim());
        let accumulated = DVector::zeros(inner.dim());
        let rows = sqrt_information
            .row_iter()
            .map(|row| row.iter().enumerate().filter(|(_, v)| **v != 0.0).map(|(c, v)| (c, *v)).unzip())
            .collect();
        WithPrior { inner, sqrt_information, accumulated, rows }
    }
}

impl<P> WithPrior<P> {
    /// The accumulated step from the start state, the prior's centre.
    pub fn displacement(&self) -> &DVector<f64> {
        &self.accumulated
    }

    /// Multiplies each prior row by its factor (that row's σ divided by it), keeping the
    /// state and its distance from the centre, and `normal`, the normal equations at this
    /// state over the parameters `free`, with it: the data's share stays, each prior row's
    /// enters at f² its former weight. A re-weighted fit then starts without a pass over the
    /// data. The row is the residual's and the Jacobian's: scaling one without the other
    /// leaves normal equations that disagree with the cost, and the solver crawls to a point
    /// the weights do not describe.
    pub fn rescale_prior(&mut self, factors: &[f64], normal: &mut NormalEquations, free: &[usize]) {
        assert_eq!(factors.len(), self.rows.len(), "one factor per prior row");
        let mut column_of = vec![None; self.accumulated.len()];
        free.iter().enumerate().for_each(|(k, &i)| column_of[i] = Some(k));
        let residuals = &self.sqrt_information * &self.accumulated;
        for (r, ((mut row, (columns, values)), f)) in
            self.sqrt_information.row_iter_mut().zip(&mut self.rows).zip(factors).enumerate()
        {
            let gain = f * f - 1.0;
            let local: Vec<(usize, f64)> =
                columns.iter().zip(values.iter()).filter_map(|(&c, &v)| Some((column_of[c]?, v))).collect();
            for &(a, va) in &local {
                normal.gradient[a] += gain * va * residuals[r];
                for &(b, vb) in &local {
                    normal.jtj[(a, b)] += gain * va * vb;
                }
            }
            normal.evaluation.cost += 0.5 * gain * residuals[r] * residuals[r];
            row *= *f;
            values.iter_mut().for_each(|v| *v *= *f);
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
    fn visit(&self, jacobian: bool, visitor: &mut dyn FnMut(Block<'_>)) {
        self.inner.visit(jacobian, visitor);
        let prior = &self.sqrt_information * &self.accumulated;
        for (r, (columns, values)) in prior.iter().zip(&self.rows) {
            let (columns, jacobian) = if jacobian { (&columns[..], &values[..]) } else { (&[][..], &[][..]) };
            visitor(Block { residuals: std::slice::from_ref(r), columns, jacobian, robust: false });
        }
    }
    fn retract(&mut self, delta: &DVector<f64>) {
        self.inner.retract(delta);
        self.accumulated += delta;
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
            backlash: Vec::new(),
            compliance: Vec::new(),
            loads: None,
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

    fn readings() -> Vec<Reading> {
        (0..6)
            .map(|k| {
                Reading::unapproached(vec![0.1 * k as f64, -0.3 + 0.05 * k as f64, 0.2 * (k as f64).sin()])
            })
            .collect()
    }

    /// [`fixture`] modelling backlash and compliance, one gear reversed, and [`readings`]
    /// approached from every combination of sides (the third joint's side left unknown in
    /// some), with the torques its loads put on them.
    fn with_backlash() -> (Model, Vec<Reading>) {
        let mut model = fixture();
        model.chain.backlash = vec![0.004, 0.01, 0.002];
        model.chain.compliance = vec![0.02, 0.01, 0.03];
        model.chain.loads = Some(crate::kinematics::Loads {
            link_masses: vec![0.3, 0.2, 0.1],
            tool_mass: 0.5,
            down: Vector3::new(0.0, 1.0, 0.2).normalize(),
        });
        model.chain.joints[1].gear = -0.8;
        let sides = [[1, -1, 0], [-1, 1, 1], [1, 1, -1], [-1, -1, 0], [0, 1, 1], [1, 0, -1]];
        let readings: Vec<Reading> =
            readings().into_iter().zip(sides).map(|(r, s)| Reading { approach: s.to_vec(), ..r }).collect();
        let readings = loaded(&model.chain, &readings).into_owned();
        assert!(readings.iter().all(|r| r.torque.len() == 3 && r.torque.iter().any(|t| t.abs() > 1e-3)));
        (model, readings)
    }

    fn pixels_of(readings: &[Reading]) -> Vec<PixelObservation> {
        (0..readings.len())
            .flat_map(|s| {
                (0..2).map(move |c| PixelObservation {
                    sample: s,
                    camera: c,
                    pixel: Point2::new(300.0 + s as f64, 200.0),
                    // Weights other than 1, so the check covers them.
                    weight: 0.5 + 0.25 * c as f64 + 0.1 * s as f64,
                })
            })
            .collect()
    }

    #[test]
    fn jacobians_with_backlash_and_compliance_match_finite_differences() {
        let (model, q) = with_backlash();
        let data = pixels_of(&q);
        let p = ImageProblem { model: model.clone(), readings: &q, data: &data };
        check_jacobian(&p, &|i| model.parameter_name(i));
        let points: Vec<PointObservation> =
            q.iter().map(|r| PointObservation { reading: r.clone(), point: Vector3::zeros() }).collect();
        let p = PointProblem { chain: model.chain.clone(), data: &points };
        check_jacobian(&p, &|i| model.chain.parameter_name(i));
    }

    #[test]
    fn image_jacobian_matches_finite_differences() {
        let model = fixture();
        let q = readings();
        let data = pixels_of(&q);
        let p = ImageProblem { model: model.clone(), readings: &q, data: &data };
        check_jacobian(&p, &|i| model.parameter_name(i));
    }

    #[test]
    fn point_and_prior_jacobians_match_finite_differences() {
        let model = fixture();
        let data: Vec<PointObservation> = readings()
            .into_iter()
            .map(|reading| PointObservation { reading, point: Vector3::new(1.0, 2.0, 400.0) })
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
        // Re-weighted, as the camera prior's variance components do between rounds: the
        // Jacobian follows, and so do the normal equations, as a new pass builds them.
        let factors: Vec<f64> = (0..n).map(|r| 0.5 + 0.25 * r as f64).collect();
        let free: Vec<usize> = (0..n).filter(|i| i % 4 != 1).collect();
        let mut normal = crate::lm::normal_equations(&wp, &free, crate::lm::Loss::Huber(2.0));
        wp.rescale_prior(&factors, &mut normal, &free);
        check_jacobian(&wp, &|i| model.chain.parameter_name(i));
        let fresh = crate::lm::normal_equations(&wp, &free, crate::lm::Loss::Huber(2.0));
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-10 * (1.0 + b.abs());
        assert!(normal.jtj.iter().zip(fresh.jtj.iter()).all(|(a, b)| close(*a, *b)), "JᵀWJ");
        assert!(normal.gradient.iter().zip(fresh.gradient.iter()).all(|(a, b)| close(*a, *b)), "JᵀWr");
        assert!(close(normal.evaluation.cost, fresh.evaluation.cost), "cost");
        assert_eq!(normal.evaluation.observations, fresh.evaluation.observations);
        assert!(close(normal.evaluation.observation_squares, fresh.evaluation.observation_squares));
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
