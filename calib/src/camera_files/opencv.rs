//! OpenCV `FileStorage` YAML, as `cv::FileStorage` and the calibration samples write it:
//! `image_width`, `image_height`, `camera_matrix` and `distortion_coefficients` as
//! `!!opencv-matrix`, and the stereo `R` (3×3) and `T` (3×1): `x_cam = R·X + T`, which is
//! exactly OpenCV's `stereoCalibrate` R, T for camera 2 when the world frame is camera 1
//! (and identity, zero for camera 1). Files without `R`, `T` read as a camera at the
//! world origin.

use super::{camera_matrix, get, image_dimension, intrinsics, invalid, k_row_major, matrix, plumb_bob, yaml};
use super::{CameraFileError, Value};
use crate::camera::Camera;
use nalgebra::{Matrix3, Vector3};
use std::fmt::Write;

fn write_matrix(out: &mut String, key: &str, rows: usize, cols: usize, data: &[f64]) {
    let _ = writeln!(
        out,
        "{key}: !!opencv-matrix\n   rows: {rows}\n   cols: {cols}\n   dt: d\n   data: {}",
        yaml::flow(data)
    );
}

/// Writes one camera.
pub fn write(camera: &Camera) -> String {
    let mut out = String::from("%YAML:1.0\n---\n");
    let _ = writeln!(out, "image_width: {}\nimage_height: {}", camera.width, camera.height);
    write_matrix(&mut out, "camera_matrix", 3, 3, &k_row_major(&camera.intrinsics));
    write_matrix(&mut out, "distortion_coefficients", 1, 5, &plumb_bob(&camera.intrinsics));
    let r = camera.rotation;
    let rows: Vec<f64> = (0..3).flat_map(|i| (0..3).map(move |j| r[(i, j)])).collect();
    write_matrix(&mut out, "R", 3, 3, &rows);
    write_matrix(&mut out, "T", 3, 1, camera.translation.as_slice());
    out
}

/// Reads one camera.
pub fn read(text: &str) -> Result<Camera, CameraFileError> {
    let map = yaml::parse(text)?;
    let (rows, cols, k) = matrix(&map, "camera_matrix")?;
    let k = camera_matrix("camera_matrix", rows, cols, &k)?;
    let (rows, cols, d) = matrix(&map, "distortion_coefficients")?;
    if rows != 1 && cols != 1 {
        return Err(invalid("distortion_coefficients", format!("expected a vector, got {rows}×{cols}")));
    }
    let intrinsics = intrinsics(&k, "distortion_coefficients", &d)?;
    let (rotation, translation) = match (get(&map, "R"), get(&map, "T")) {
        (None, None) => (Matrix3::identity(), Vector3::zeros()),
        (Some(Value::Mapping(_)), Some(Value::Mapping(_))) => (rotation(&map)?, translation(&map)?),
        _ => return Err(invalid("R", "R and T must both be matrices, or both be absent")),
    };
    Ok(Camera {
        width: image_dimension(&map, "image_width")?,
        height: image_dimension(&map, "image_height")?,
        intrinsics,
        rotation,
        translation,
    })
}

fn rotation(map: &yaml::Mapping) -> Result<Matrix3<f64>, CameraFileError> {
    let (rows, cols, r) = matrix(map, "R")?;
    if (rows, cols) != (3, 3) {
        return Err(invalid("R", format!("expected 3×3, got {rows}×{cols}")));
    }
    let r = Matrix3::from_row_slice(&r);
    if (r.transpose() * r - Matrix3::identity()).norm() > 1e-6 || r.determinant() < 0.0 {
        return Err(invalid("R", "not a rotation (orthonormal, determinant +1)"));
    }
    Ok(r)
}

fn translation(map: &yaml::Mapping) -> Result<Vector3<f64>, CameraFileError> {
    let (rows, cols, t) = matrix(map, "T")?;
    if rows * cols != 3 || (rows != 1 && cols != 1) {
        return Err(invalid("T", format!("expected a 3-vector, got {rows}×{cols}")));
    }
    Ok(Vector3::new(t[0], t[1], t[2]))
}
