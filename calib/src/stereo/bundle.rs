//! Bundle adjustment of a multi-camera rig over planar-target views: minimises the pixel
//! reprojection error over every camera's intrinsics (7 each), every camera's pose relative
//! to camera 1 (6 each, cameras 2…), and every view's board pose in camera 1's frame (6
//! each). Camera 1 is the frame, and the board's square size fixes the scale, so the
//! problem has no gauge freedom and its covariance is regular. Rotations are updated on the
//! manifold, `R ← Exp(ω)·R`.

use crate::camera::{Intrinsics, N_INTRINSICS};
use crate::kinematics::{so3_exp, Pose};
use crate::lm::{Block, Problem};
use nalgebra::{DVector, Matrix3, Point2, SMatrix, Vector2, Vector3};

/// The inverse of a rigid transform.
pub(crate) fn inverse(p: &Pose) -> Pose {
    let rt = p.rotation.transpose();
    Pose { rotation: rt, translation: -(rt * p.translation) }
}

/// Left-multiplicative tangent update from `[ω, δt]`: `R ← Exp(ω)·R`, `t ← t + δt`.
fn retract_pose(p: &mut Pose, d: &[f64]) {
    p.rotation = so3_exp(&Vector3::new(d[0], d[1], d[2])) * p.rotation;
    p.translation += Vector3::new(d[3], d[4], d[5]);
}

/// One detected corner: which view and camera, the board point (mm), the pixel.
#[derive(Clone, Debug)]
pub(crate) struct Observation {
    pub view: usize,
    pub camera: usize,
    pub board_point: Vector3<f64>,
    pub pixel: Point2<f64>,
}

/// Residual given to a point that falls behind its camera: large enough that the LM
/// rejects any step producing it (the starting state has every point in front).
const BEHIND_CAMERA_RESIDUAL: f64 = 1e6;

/// Bundle-adjustment state and data. Tangent layout: intrinsics of camera k at `7k`, then
/// the extrinsics of cameras 2… (6 each, `[ω, t]`), then the board pose of each view.
#[derive(Clone, Debug)]
pub(crate) struct Bundle {
    pub intrinsics: Vec<Intrinsics>,
    /// Camera k (k ≥ 1) from camera 1, at index k − 1.
    pub extrinsics: Vec<Pose>,
    /// Board → camera 1, per view.
    pub views: Vec<Pose>,
    pub observations: Vec<Observation>,
}

impl Bundle {
    pub fn camera_count(&self) -> usize {
        self.intrinsics.len()
    }

    pub fn intrinsics_offset(&self, camera: usize) -> usize {
        N_INTRINSICS * camera
    }

    /// Offset of camera `camera`'s extrinsics (camera ≥ 1).
    pub fn extrinsics_offset(&self, camera: usize) -> usize {
        N_INTRINSICS * self.camera_count() + 6 * (camera - 1)
    }

    pub fn view_offset(&self, view: usize) -> usize {
        N_INTRINSICS * self.camera_count() + 6 * (self.camera_count() - 1) + 6 * view
    }

    /// Camera `k`'s pose relative to camera 1.
    pub fn camera_pose(&self, camera: usize) -> Pose {
        if camera == 0 {
            Pose::identity()
        } else {
            self.extrinsics[camera - 1]
        }
    }

    /// Per observation, the reprojected pixel minus the observed one (`None` behind the camera).
    pub fn reprojection_errors(&self) -> Vec<Option<nalgebra::Vector2<f64>>> {
        self.observations
            .iter()
            .map(|o| {
                let xc = self.camera_pose(o.camera).transform(&self.views[o.view].transform(&o.board_point));
                self.intrinsics[o.camera].project_camera_point(&xc).map(|p| p.pixel - o.pixel)
            })
            .collect()
    }
}

/// `[v]×`, the cross-product matrix.
fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

impl Problem for Bundle {
    fn dim(&self) -> usize {
        self.view_offset(self.views.len())
    }

    fn residual_count(&self) -> usize {
        2 * self.observations.len()
    }

    /// A corner depends on its camera's intrinsics, its view's board pose and (cameras
    /// 2…) its camera's pose: those are its block's columns.
    fn visit(&self, jacobian: bool, visitor: &mut dyn FnMut(Block<'_>)) {
        const BLOCK_COLUMNS: usize = N_INTRINSICS + 12;
        let mut columns = [0usize; BLOCK_COLUMNS];
        let mut j = SMatrix::<f64, 2, BLOCK_COLUMNS>::zeros();
        for o in &self.observations {
            let view = &self.views[o.view];
            let cam = self.camera_pose(o.camera);
            let x1 = view.transform(&o.board_point);
            let xk = cam.transform(&x1);
            let Some(p) = self.intrinsics[o.camera].project_camera_point(&xk) else {
                let e = Vector2::repeat(BEHIND_CAMERA_RESIDUAL);
                visitor(Block { residuals: e.as_slice(), columns: &[], jacobian: &[], robust: true });
                continue;
            };
            let e = p.pixel - o.pixel;
            if !jacobian {
                visitor(Block { residuals: e.as_slice(), columns: &[], jacobian: &[], robust: true });
                continue;
            }
            let (io, vo) = (self.intrinsics_offset(o.camera), self.view_offset(o.view));
            j.fixed_view_mut::<2, N_INTRINSICS>(0, 0).copy_from(&p.d_intrinsics);
            // x1 = Exp(ω)·R_v·P + t_v  ⇒  ∂x1/∂ω = −[R_v P]×, ∂x1/∂t_v = I.
            let d_x1 = p.d_camera_point * cam.rotation;
            j.fixed_view_mut::<2, 3>(0, N_INTRINSICS)
                .copy_from(&(-d_x1 * skew(&(view.rotation * o.board_point))));
            j.fixed_view_mut::<2, 3>(0, N_INTRINSICS + 3).copy_from(&d_x1);
            let mut n = N_INTRINSICS + 6;
            let offsets = (io..io + N_INTRINSICS).chain(vo..vo + 6);
            columns.iter_mut().zip(offsets).for_each(|(c, i)| *c = i);
            if o.camera > 0 {
                // xk = Exp(ω)·R_k·x1 + t_k  ⇒  ∂xk/∂ω = −[R_k x1]×, ∂xk/∂t_k = I.
                j.fixed_view_mut::<2, 3>(0, n).copy_from(&(-p.d_camera_point * skew(&(cam.rotation * x1))));
                j.fixed_view_mut::<2, 3>(0, n + 3).copy_from(&p.d_camera_point);
                let eo = self.extrinsics_offset(o.camera);
                columns[n..n + 6].iter_mut().zip(eo..eo + 6).for_each(|(c, i)| *c = i);
                n += 6;
            }
            visitor(Block {
                residuals: e.as_slice(),
                columns: &columns[..n],
                jacobian: &j.as_slice()[..2 * n],
                robust: true,
            });
        }
    }

    fn retract(&mut self, delta: &DVector<f64>) {
        for k in 0..self.camera_count() {
            let o = self.intrinsics_offset(k);
            let mut a = self.intrinsics[k].to_array();
            for (c, v) in a.iter_mut().enumerate() {
                *v += delta[o + c];
            }
            self.intrinsics[k] = Intrinsics::from_array(a);
        }
        for k in 1..self.camera_count() {
            let o = self.extrinsics_offset(k);
            retract_pose(&mut self.extrinsics[k - 1], &delta.as_slice()[o..o + 6]);
        }
        for v in 0..self.views.len() {
            let o = self.view_offset(v);
            retract_pose(&mut self.views[v], &delta.as_slice()[o..o + 6]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rig() -> Bundle {
        let k0 = Intrinsics {
            fx: 520.0,
            fy: 515.0,
            skew: 0.8,
            cx: 322.0,
            cy: 238.0,
            k1: -0.21,
            k2: 0.08,
            p1: 9e-4,
            p2: -6e-4,
            k3: 0.03,
        };
        let k1 = Intrinsics {
            fx: 505.0,
            fy: 509.0,
            skew: -0.3,
            cx: 317.0,
            cy: 244.0,
            k1: -0.18,
            k2: 0.05,
            p1: -4e-4,
            p2: 1.1e-3,
            k3: -0.02,
        };
        let ext = Pose {
            rotation: so3_exp(&Vector3::new(0.01, -0.08, 0.02)),
            translation: Vector3::new(-120.0, 2.0, 3.0),
        };
        let views = vec![
            Pose {
                rotation: so3_exp(&Vector3::new(0.3, -0.2, 0.1)),
                translation: Vector3::new(-60.0, -50.0, 600.0),
            },
            Pose {
                rotation: so3_exp(&Vector3::new(-0.25, 0.35, -0.4)),
                translation: Vector3::new(-20.0, -70.0, 700.0),
            },
        ];
        let mut observations = Vec::new();
        for view in 0..2 {
            for camera in 0..2 {
                for (i, j) in [(0, 0), (3, 1), (1, 4), (5, 5)] {
                    observations.push(Observation {
                        view,
                        camera,
                        board_point: Vector3::new(i as f64 * 28.0, j as f64 * 28.0, 0.0),
                        pixel: Point2::new(300.0 + i as f64, 200.0 + j as f64),
                    });
                }
            }
        }
        Bundle { intrinsics: vec![k0, k1], extrinsics: vec![ext], views, observations }
    }

    #[test]
    fn jacobian_matches_finite_differences_of_retract() {
        crate::lm::assert_jacobian_matches_finite_differences(&rig(), 1e-6, 1e-5, &|c| format!("column {c}"));
    }
}
