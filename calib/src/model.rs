//! The combined kinematic + visual model (paper §II-C, eq. 5): the chain in the cameras'
//! world frame, and the cameras. Defines the full parameter vector the full-model
//! refinement works on, its names (for pinning and reports) and its gauge.
//!
//! Layout: the chain's parameters (`Chain::dim`), then per camera `CAMERA_DIM` = 16: the
//! intrinsics in `Intrinsics::to_array` order, then the pose:
//! `[fx, fy, skew, cx, cy, k1, k2, p1, p2, k3, rot1, rot2, rot3, pos1, pos2, pos3]`. `rot` is a
//! rotation step `R ← Exp(ω)·R`. `pos` moves the camera centre: for camera 1 along the world
//! axes; for the others in a basis around camera 1's centre whose third direction (`pos3`)
//! is the distance from camera 1, so the stereo baseline, the model's only metric scale,
//! can be pinned on its own.

use crate::camera::{Camera, Intrinsics, DISTORTION_START, INTRINSIC_NAMES, N_INTRINSICS};
use crate::circle::orthonormal_basis;
use crate::kinematics::{so3_exp, Approach, Chain, BASE_DIM, JOINT_DIM};
use nalgebra::{Matrix3, Point2, Rotation3, Vector3};

/// Parameters per camera.
pub const CAMERA_DIM: usize = N_INTRINSICS + 6;
/// Offset of the rotation step `[rot1, rot2, rot3]` within a camera's block.
pub const CAMERA_ROTATION: usize = N_INTRINSICS;
/// Offset of the centre step `[pos1, pos2, pos3]` within a camera's block.
pub const CAMERA_POSITION: usize = N_INTRINSICS + 3;
const POSE_NAMES: [&str; 6] = ["rot1", "rot2", "rot3", "pos1", "pos2", "pos3"];

/// Name of parameter `p` within a camera's block.
fn camera_parameter_name(p: usize) -> &'static str {
    if p < N_INTRINSICS {
        INTRINSIC_NAMES[p]
    } else {
        POSE_NAMES[p - N_INTRINSICS]
    }
}

/// Arm and cameras in one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Model {
    pub chain: Chain,
    pub cameras: Vec<Camera>,
}

impl Model {
    /// Gear ratios that look like a unit mistake rather than a transmission: within 3 % of
    /// 180/π (readings in degrees where radians are expected) or of π/180 (the reverse);
    /// 3 % because a gear fitted from a first calibration's few arc poses is known to about
    /// 1–2 %. The fit absorbs either mistake into the gear and predicts well, so nothing
    /// else would show it; no common gearbox ratio (50, 80, 100, 120, 160) is that close,
    /// but one could be, hence a warning, not an error.
    pub fn unit_warnings(&self) -> Vec<String> {
        let degrees = 180.0 / std::f64::consts::PI;
        self.chain
            .joints
            .iter()
            .enumerate()
            .filter_map(|(k, j)| {
                let near = |v: f64| (j.gear.abs() / v - 1.0).abs() < 0.03;
                let hint = if near(degrees) {
                    "≈ 180/π: are the readings in degrees? ecoself expects radians"
                } else if near(1.0 / degrees) {
                    "≈ π/180: are the readings radians where degrees were meant?"
                } else {
                    return None;
                };
                Some(format!("joint {}: gear {:.4} {hint}", k + 1, j.gear))
            })
            .collect()
    }

    pub fn dim(&self) -> usize {
        self.chain.dim() + CAMERA_DIM * self.cameras.len()
    }

    /// Index of camera `k`'s first parameter.
    pub fn camera_offset(&self, k: usize) -> usize {
        self.chain.dim() + CAMERA_DIM * k
    }

    /// Name of parameter `i`: the chain's names, then `cameraK.<name>` with K 1-based.
    pub fn parameter_name(&self, i: usize) -> String {
        let c = self.chain.dim();
        if i < c {
            self.chain.parameter_name(i)
        } else {
            format!("camera{}.{}", (i - c) / CAMERA_DIM + 1, camera_parameter_name((i - c) % CAMERA_DIM))
        }
    }

    /// Parameter names in layout order.
    pub fn parameter_names(&self) -> Vec<String> {
        (0..self.dim()).map(|i| self.parameter_name(i)).collect()
    }

    /// Basis in which camera `k`'s centre moves (columns): world axes for camera 1; for the
    /// others two directions orthogonal to the baseline, then the baseline direction.
    pub fn centre_basis(&self, k: usize) -> Matrix3<f64> {
        if k == 0 {
            return Matrix3::identity();
        }
        let u = (self.cameras[k].centre() - self.cameras[0].centre()).normalize();
        let (e1, e2) = orthonormal_basis(&u);
        Matrix3::from_columns(&[e1, e2, u])
    }

    /// Applies a tangent step of length `dim`.
    pub fn retract(&mut self, delta: &[f64]) {
        let c = self.chain.dim();
        self.chain.retract(&delta[..c]);
        let origin = self.cameras.first().map(|c| c.centre());
        for k in 0..self.cameras.len() {
            let d = &delta[self.camera_offset(k)..self.camera_offset(k) + CAMERA_DIM];
            let basis = self.centre_basis(k);
            let cam = &mut self.cameras[k];
            let mut a = cam.intrinsics.to_array();
            for (p, dp) in a.iter_mut().zip(&d[..N_INTRINSICS]) {
                *p += dp;
            }
            cam.intrinsics = Intrinsics::from_array(a);
            let centre = cam.centre();
            let new_centre = match origin {
                Some(o) if k > 0 => {
                    let rel = centre - o;
                    let [a, b, along] = [0, 1, 2].map(|c| d[CAMERA_POSITION + c]);
                    let moved = rel + basis.column(0) * a + basis.column(1) * b;
                    o + moved.normalize() * (rel.norm() + along)
                }
                _ => centre + Vector3::from_column_slice(&d[CAMERA_POSITION..CAMERA_POSITION + 3]),
            };
            let rot = &d[CAMERA_ROTATION..CAMERA_ROTATION + 3];
            cam.rotation = so3_exp(&Vector3::from_column_slice(rot)) * cam.rotation;
            cam.translation = -(cam.rotation * new_centre);
        }
    }

    /// The tangent step that [`Model::retract`] takes from `self` to `other` (same joint and
    /// camera counts): what moved between two fits, in the parameters' own units and
    /// directions, so it can be set against the covariance. Exact for retract's steps
    /// (rotations by their logarithm, camera k > 1's centre in the basis it moves in).
    pub fn difference(&self, other: &Model) -> Vec<f64> {
        assert_eq!(self.dim(), other.dim(), "models of different layouts");
        let log = |m: Matrix3<f64>| Rotation3::from_matrix_unchecked(m).scaled_axis();
        let (a, b) = (&self.chain, &other.chain);
        let mut d = vec![0.0; self.dim()];
        d[..3].copy_from_slice(log(a.base.rotation.transpose() * b.base.rotation).as_slice());
        d[3..BASE_DIM].copy_from_slice(
            (a.base.rotation.transpose() * (b.base.translation - a.base.translation)).as_slice(),
        );
        for (i, (ja, jb)) in a.joints.iter().zip(&b.joints).enumerate() {
            let o = BASE_DIM + JOINT_DIM * i;
            let (pa, pb) = (
                [ja.d, ja.r, ja.alpha, ja.beta, ja.offset, ja.gear],
                [jb.d, jb.r, jb.alpha, jb.beta, jb.offset, jb.gear],
            );
            (0..JOINT_DIM).for_each(|p| d[o + p] = pb[p] - pa[p]);
        }
        let t = a.tool_index(0);
        d[t..t + 3].copy_from_slice((b.tool - a.tool).as_slice());
        for (i, (ba, bb)) in a.backlash.iter().zip(&b.backlash).enumerate() {
            d[a.backlash_index(i)] = bb - ba;
        }
        for (i, (ca, cb)) in a.compliance.iter().zip(&b.compliance).enumerate() {
            d[a.compliance_index(i)] = cb - ca;
        }
        let origin = self.cameras.first().map(|c| c.centre());
        for (k, (ca, cb)) in self.cameras.iter().zip(&other.cameras).enumerate() {
            let o = self.camera_offset(k);
            let (ia, ib) = (ca.intrinsics.to_array(), cb.intrinsics.to_array());
            (0..N_INTRINSICS).for_each(|p| d[o + p] = ib[p] - ia[p]);
            d[o + CAMERA_ROTATION..o + CAMERA_POSITION]
                .copy_from_slice(log(cb.rotation * ca.rotation.transpose()).as_slice());
            let step = match origin {
                Some(origin) if k > 0 => {
                    // retract moves camera k's centre to origin + unit(rel + a·e1 + b·e2)·(|rel| +
                    // along), rel from camera 1's old centre, (e1, e2) around the direction
                    // from camera 1's new one (it has moved first).
                    let rel = ca.centre() - origin;
                    let to = cb.centre() - origin;
                    let u = (ca.centre() - other.cameras[0].centre()).normalize();
                    let (e1, e2) = orthonormal_basis(&u);
                    let moved = to * (rel.dot(&u) / to.dot(&u)) - rel;
                    Vector3::new(e1.dot(&moved), e2.dot(&moved), to.norm() - rel.norm())
                }
                _ => cb.centre() - ca.centre(),
            };
            d[o + CAMERA_POSITION..o + CAMERA_DIM].copy_from_slice(step.as_slice());
        }
        d
    }

    /// Structural gauge (see `docs/architecture.md`): the chain's, plus camera 1's pose
    /// (it defines the world frame) and the baseline of camera 2 (the metric scale).
    pub fn gauge_pins(&self, parallel_tolerance: f64) -> Vec<bool> {
        let mut pins = self.chain.gauge_pins(parallel_tolerance);
        pins.resize(self.dim(), false);
        if !self.cameras.is_empty() {
            let o = self.camera_offset(0);
            pins[o + CAMERA_ROTATION..o + CAMERA_DIM].iter_mut().for_each(|p| *p = true);
        }
        if self.cameras.len() > 1 {
            pins[self.camera_offset(1) + CAMERA_POSITION + 2] = true;
        }
        pins
    }

    /// Predicted end-effector position for motor readings `q`.
    pub fn predict_point(&self, q: &[f64]) -> Vector3<f64> {
        self.chain.end_effector(q)
    }

    /// [`Model::predict_point`] at readings reached from `approach`, for a chain that models
    /// backlash (the same point otherwise).
    pub fn predict_point_approached(&self, q: &[f64], approach: &Approach) -> Vector3<f64> {
        self.chain.kinematics().end_effector_approached(q, approach)
    }

    /// Predicted pixels in every camera (`None` behind a camera or outside its image).
    pub fn predict_pixels(&self, q: &[f64]) -> Vec<Option<Point2<f64>>> {
        self.predict_pixels_approached(q, &[])
    }

    /// [`Model::predict_pixels`] at readings reached from `approach`.
    pub fn predict_pixels_approached(&self, q: &[f64], approach: &Approach) -> Vec<Option<Point2<f64>>> {
        let x = self.predict_point_approached(q, approach);
        self.cameras.iter().map(|c| c.project(&x).filter(|p| c.in_image(p))).collect()
    }
}

/// Resolves pin specifications against parameter names. A spec pins every parameter whose
/// name equals it or starts with it followed by `.` (`joint2` pins all of joint 2,
/// `camera1` all of camera 1), or is one of the groups: `kinematics`, `cameras`,
/// `intrinsics` (all ten, distortion included), `distortion` (k1, k2, p1, p2, k3),
/// `extrinsics` (rot, pos), `offsets`, `gears` (prefixes `base`, `tool` work as above).
/// Returns the unknown spec on failure.
pub fn resolve_pins(names: &[String], specs: &[String]) -> Result<Vec<bool>, String> {
    let mut pins = vec![false; names.len()];
    for spec in specs {
        let mut hit = false;
        for (i, name) in names.iter().enumerate() {
            if pin_matches(spec, name) {
                pins[i] = true;
                hit = true;
            }
        }
        if !hit {
            return Err(spec.clone());
        }
    }
    Ok(pins)
}

fn pin_matches(spec: &str, name: &str) -> bool {
    let field = name.rsplit('.').next().unwrap_or(name);
    let is_camera = name.starts_with("camera");
    match spec {
        "kinematics" => !is_camera,
        "cameras" => is_camera,
        "intrinsics" => is_camera && INTRINSIC_NAMES.contains(&field),
        "distortion" => is_camera && INTRINSIC_NAMES[DISTORTION_START..].contains(&field),
        "extrinsics" => is_camera && POSE_NAMES.contains(&field),
        "offsets" => !is_camera && field == "offset",
        "gears" => !is_camera && field == "gear",
        _ => name == spec || name.strip_prefix(spec).is_some_and(|rest| rest.starts_with('.')),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn difference_undoes_retract() {
        let mut m = crate::refine::tests::fixture();
        m.chain.joints[1].beta = 0.01;
        let step: Vec<f64> = (0..m.dim()).map(|i| 1e-3 * ((i * 7919 % 23) as f64 - 11.0)).collect();
        let mut moved = m.clone();
        moved.retract(&step);
        let back = m.difference(&moved);
        for (i, (a, b)) in step.iter().zip(&back).enumerate() {
            assert!((a - b).abs() < 1e-9, "{}: stepped {a}, difference {b}", m.parameter_name(i));
        }
        assert!(m.difference(&m).iter().all(|v| v.abs() < 1e-12));
    }

    #[test]
    fn pin_groups_resolve_to_names() {
        let names: Vec<String> = [
            "joint1.gear",
            "joint1.offset",
            "tool.x",
            "camera1.fx",
            "camera1.k1",
            "camera1.p2",
            "camera1.k3",
            "camera1.rot1",
            "camera2.pos3",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        let get = |spec: &str| {
            let p = resolve_pins(&names, &[spec.to_string()]).unwrap();
            names.iter().zip(p).filter(|(_, p)| *p).map(|(n, _)| n.as_str()).collect::<Vec<_>>()
        };
        assert_eq!(get("intrinsics"), ["camera1.fx", "camera1.k1", "camera1.p2", "camera1.k3"]);
        assert_eq!(get("distortion"), ["camera1.k1", "camera1.p2", "camera1.k3"]);
        assert_eq!(get("camera1.k3"), ["camera1.k3"]);
        assert_eq!(get("extrinsics"), ["camera1.rot1", "camera2.pos3"]);
        assert_eq!(get("kinematics"), ["joint1.gear", "joint1.offset", "tool.x"]);
        assert_eq!(get("joint1"), ["joint1.gear", "joint1.offset"]);
        assert_eq!(get("gears"), ["joint1.gear"]);
        assert_eq!(resolve_pins(&names, &["joint"].map(String::from)), Err("joint".to_string()));
    }
}
