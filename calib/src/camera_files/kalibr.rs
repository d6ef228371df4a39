//! Kalibr camera chains (`camchain.yaml`, as `kalibr_calibrate_cameras` writes them):
//! `cam0`, `cam1`, … each with `camera_model: pinhole`, `intrinsics: [fu, fv, pu, pv]`,
//! `distortion_model: radtan` (or `none`), `distortion_coeffs: [k1, k2, p1, p2]` and
//! `resolution: [w, h]`; `cam1`… add `T_cn_cnm1`, the 4×4 transform from the previous
//! camera's frame to this one's (`x_cn = T·x_cnm1`), translation in **metres**.
//!
//! Kalibr's radtan is OpenCV's plumb bob with `k3 = 0` and its pinhole has no skew, so a
//! camera with non-zero `k3` or skew is refused on export, naming it, rather than written
//! wrong. On import the world frame is `cam0`'s, as for OpenCV's stereo pair
//! (`opencv::read_stereo`): camera 1 at the identity, each further camera chained through
//! `T_cn_cnm1`; translations become millimetres. Other Kalibr models (`equidistant`,
//! `fov`, `omni`, `ds`, `eucm`) are refused by name; `rostopic`, `cam_overlaps` and the
//! IMU transform `T_cam_imu` are not needed and ignored.

use super::yaml::{self, flow, Mapping, Value};
use super::CameraFileError;
use super::{checked, get, invalid, number, require, rotation_matrix, scalar};
use crate::camera::{Camera, Intrinsics};
use crate::kinematics::Pose;
use nalgebra::{Matrix3, Matrix4, Vector3};
use std::fmt::Write;

/// Millimetres per Kalibr length unit (metres).
const MM_PER_UNIT: f64 = 1000.0;

/// Reads a camchain: the cameras in `cam0`, `cam1`, … order, world frame = `cam0`.
pub fn read(text: &str) -> Result<Vec<Camera>, CameraFileError> {
    let map = yaml::parse(text)?;
    if let Some((key, _)) = map.iter().find(|(k, _)| camera_index(k).is_none()) {
        return Err(invalid(key, "a camchain has only cam0, cam1, … entries"));
    }
    let mut cameras: Vec<Camera> = Vec::new();
    for n in 0.. {
        let name = format!("cam{n}");
        let Some(entry) = get(&map, &name) else { break };
        let Value::Mapping(cam) = entry else {
            return Err(invalid(&name, "expected a mapping of camera fields"));
        };
        let mut camera = read_camera(cam, &name)?;
        if let Some(previous) = cameras.last() {
            let from_previous = relative_pose(cam, &name)?;
            let world_to_previous = Pose { rotation: previous.rotation, translation: previous.translation };
            let pose = from_previous.compose(&world_to_previous);
            (camera.rotation, camera.translation) = (pose.rotation, pose.translation);
        }
        cameras.push(checked(camera, &name)?);
    }
    if cameras.is_empty() {
        return Err(CameraFileError::Missing("cam0".into()));
    }
    if cameras.len() != map.len() {
        return Err(invalid(
            &format!("cam{}", cameras.len()),
            "missing: camera entries must be numbered cam0, cam1, … without gaps",
        ));
    }
    Ok(cameras)
}

fn camera_index(key: &str) -> Option<usize> {
    key.strip_prefix("cam")?.parse().ok()
}

/// A field of camera `name` as a flow list of `n` numbers.
fn numbers(cam: &Mapping, name: &str, key: &str, n: usize) -> Result<Vec<f64>, CameraFileError> {
    let place = format!("{name}.{key}");
    let Value::Sequence(items) = require(cam, key).map_err(|_| CameraFileError::Missing(place.clone()))?
    else {
        return Err(invalid(&place, "expected a list of numbers"));
    };
    if items.len() != n {
        return Err(invalid(&place, format!("expected {n} values, found {}", items.len())));
    }
    items.iter().map(|s| number(&place, s)).collect()
}

fn read_camera(cam: &Mapping, name: &str) -> Result<Camera, CameraFileError> {
    let field = |key: &str| {
        scalar(cam, key).map_err(|e| match e {
            CameraFileError::Missing(_) => CameraFileError::Missing(format!("{name}.{key}")),
            _ => invalid(&format!("{name}.{key}"), "expected a single value"),
        })
    };
    let model = field("camera_model")?;
    if model != "pinhole" {
        return Err(CameraFileError::UnsupportedModel(format!("{name}: Kalibr camera_model `{model}`")));
    }
    let distortion = match field("distortion_model")? {
        "radtan" => numbers(cam, name, "distortion_coeffs", 4)?,
        "none" => vec![0.0; 4],
        other => {
            return Err(CameraFileError::UnsupportedModel(format!(
                "{name}: Kalibr distortion_model `{other}`"
            )))
        }
    };
    let [fu, fv, pu, pv] = numbers(cam, name, "intrinsics", 4)?[..] else { unreachable!("four checked") };
    let size = numbers(cam, name, "resolution", 2)?;
    let dimension = |k: usize| -> Result<u32, CameraFileError> {
        let v = size[k];
        let ok = v >= 1.0 && v <= f64::from(u32::MAX) && v.fract() == 0.0;
        ok.then_some(v as u32)
            .ok_or_else(|| invalid(&format!("{name}.resolution"), format!("`{v}` is not a positive integer")))
    };
    let [k1, k2, p1, p2] = distortion[..] else { unreachable!("four checked") };
    Ok(Camera {
        width: dimension(0)?,
        height: dimension(1)?,
        intrinsics: Intrinsics { fx: fu, fy: fv, skew: 0.0, cx: pu, cy: pv, k1, k2, p1, p2, k3: 0.0 },
        rotation: Matrix3::identity(),
        translation: Vector3::zeros(),
    })
}

/// `T_cn_cnm1` of camera `name`, translation in mm.
fn relative_pose(cam: &Mapping, name: &str) -> Result<Pose, CameraFileError> {
    let place = format!("{name}.T_cn_cnm1");
    let rows = match get(cam, "T_cn_cnm1") {
        None => return Err(CameraFileError::Missing(place)),
        Some(Value::Rows(rows)) => rows,
        Some(_) => return Err(invalid(&place, "expected a 4×4 matrix as four rows")),
    };
    if rows.len() != 4 || rows.iter().any(|r| r.len() != 4) {
        return Err(invalid(&place, "expected 4 rows of 4 numbers"));
    }
    let values = rows.iter().flatten().map(|s| number(&place, s)).collect::<Result<Vec<f64>, _>>()?;
    let t = Matrix4::from_row_slice(&values);
    if t.row(3).iter().zip([0.0, 0.0, 0.0, 1.0]).any(|(a, b)| (a - b).abs() > 1e-9) {
        return Err(invalid(&place, "last row must be [0, 0, 0, 1]"));
    }
    let rotation = rotation_matrix(&place, t.fixed_view::<3, 3>(0, 0).into_owned())?;
    Ok(Pose { rotation, translation: t.fixed_view::<3, 1>(0, 3).into_owned() * MM_PER_UNIT })
}

/// Writes cameras as a camchain (camera 1 → `cam0`). Refuses, naming the camera, one that
/// Kalibr's pinhole-radtan cannot represent (non-zero `k3` or skew).
pub fn write(cameras: &[Camera]) -> Result<String, CameraFileError> {
    let mut out = String::new();
    for (n, cam) in cameras.iter().enumerate() {
        let i = &cam.intrinsics;
        let name = format!("cam{n}");
        for (term, value) in [("k3", i.k3), ("skew", i.skew)] {
            if value != 0.0 {
                return Err(CameraFileError::NotKalibr { camera: n + 1, term, value });
            }
        }
        let _ = writeln!(out, "{name}:");
        if n > 0 {
            let prev = &cameras[n - 1];
            let rotation = cam.rotation * prev.rotation.transpose();
            let translation = (cam.translation - rotation * prev.translation) / MM_PER_UNIT;
            out.push_str("  T_cn_cnm1:\n");
            for r in 0..3 {
                let row = [rotation[(r, 0)], rotation[(r, 1)], rotation[(r, 2)], translation[r]];
                let _ = writeln!(out, "  - {}", flow(&row));
            }
            let _ = writeln!(out, "  - {}", flow(&[0.0, 0.0, 0.0, 1.0]));
        }
        let _ = writeln!(out, "  camera_model: pinhole");
        let _ = writeln!(out, "  intrinsics: {}", flow(&[i.fx, i.fy, i.cx, i.cy]));
        let _ = writeln!(out, "  distortion_model: radtan");
        let _ = writeln!(out, "  distortion_coeffs: {}", flow(&[i.k1, i.k2, i.p1, i.p2]));
        let _ = writeln!(out, "  resolution: [{}, {}]", cam.width, cam.height);
    }
    Ok(out)
}
