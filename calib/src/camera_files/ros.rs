//! ROS `camera_info` YAML as `camera_calibration_parsers` reads and writes it. It describes
//! one camera's intrinsics (`camera_matrix`, `distortion_model`, `distortion_coefficients`)
//! plus a rectification and a projection matrix for rectified stereo; it carries no
//! unrectified camera pose, so a camera read from it sits at the world origin and writing
//! one keeps only its intrinsics (rectification = identity, projection = `[K | 0]`).
//! Models: `plumb_bob` (k1, k2, p1, p2, k3) and `rational_polynomial` (8 terms) with
//! k4, k5, k6 zero; anything else (`equidistant`, …) is refused.

use super::CameraFileError;
use super::{camera_matrix, checked, image_dimension, intrinsics, k_row_major, matrix, scalar, yaml};
use crate::camera::Camera;
use nalgebra::{Matrix3, Vector3};
use std::fmt::Write;

fn write_matrix(out: &mut String, key: &str, rows: usize, cols: usize, data: &[f64]) {
    let _ = writeln!(out, "{key}:\n  rows: {rows}\n  cols: {cols}\n  data: {}", yaml::flow(data));
}

/// Writes a camera's intrinsics under `camera_name`.
pub fn write(camera: &Camera, camera_name: &str) -> String {
    let i = &camera.intrinsics;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "image_width: {}\nimage_height: {}\ncamera_name: {camera_name}",
        camera.width, camera.height
    );
    write_matrix(&mut out, "camera_matrix", 3, 3, &k_row_major(i));
    out.push_str("distortion_model: plumb_bob\n");
    write_matrix(&mut out, "distortion_coefficients", 1, 5, &i.distortion());
    write_matrix(&mut out, "rectification_matrix", 3, 3, Matrix3::<f64>::identity().as_slice());
    let p = [i.fx, i.skew, i.cx, 0.0, 0.0, i.fy, i.cy, 0.0, 0.0, 0.0, 1.0, 0.0];
    write_matrix(&mut out, "projection_matrix", 3, 4, &p);
    out
}

/// Reads a camera (at the world origin) and its `camera_name` (empty if absent).
pub fn read(text: &str) -> Result<(Camera, String), CameraFileError> {
    let map = yaml::parse(text)?;
    let model = scalar(&map, "distortion_model")?;
    let expected = match model {
        "plumb_bob" => 5,
        "rational_polynomial" => 8,
        other => return Err(CameraFileError::UnsupportedModel(format!("distortion_model `{other}`"))),
    };
    let (rows, cols, k) = matrix(&map, "camera_matrix")?;
    let k = camera_matrix("camera_matrix", rows, cols, &k)?;
    let (_, _, d) = matrix(&map, "distortion_coefficients")?;
    if d.len() != expected && !d.is_empty() {
        return Err(super::invalid(
            "distortion_coefficients",
            format!("{model} has {expected} coefficients, found {}", d.len()),
        ));
    }
    let camera = Camera {
        width: image_dimension(&map, "image_width")?,
        height: image_dimension(&map, "image_height")?,
        intrinsics: intrinsics(&k, "distortion_coefficients", &d)?,
        rotation: Matrix3::identity(),
        translation: Vector3::zeros(),
    };
    let name = scalar(&map, "camera_name").map(str::to_string).unwrap_or_default();
    Ok((checked(camera, "the camera")?, name))
}
