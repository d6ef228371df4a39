//! OpenCV `FileStorage` YAML, as `cv::FileStorage` and the calibration samples write it:
//! `image_width`, `image_height`, `camera_matrix` and `distortion_coefficients` as
//! `!!opencv-matrix`, and the stereo `R` (3×3) and `T` (3×1): `x_cam = R·X + T`, which is
//! exactly OpenCV's `stereoCalibrate` R, T for camera 2 when the world frame is camera 1
//! (and identity, zero for camera 1). Files without `R`, `T` read as a camera at the
//! world origin. The two-file layout of OpenCV's `stereo_calib` sample (`M1`, `D1`, `M2`,
//! `D2`; `R`, `T`) is read and written too.

use super::{
    camera_matrix, checked, get, image_dimension, intrinsics, invalid, k_row_major, matrix, rotation_matrix,
    yaml,
};
use super::{CameraFileError, Value};
use crate::camera::{Camera, Intrinsics};
use nalgebra::{Matrix3, Vector3};
use std::fmt::Write;

fn write_matrix(out: &mut String, key: &str, rows: usize, cols: usize, data: &[f64]) {
    let _ = writeln!(
        out,
        "{key}: !!opencv-matrix\n   rows: {rows}\n   cols: {cols}\n   dt: d\n   data: {}",
        yaml::flow(data)
    );
}

fn write_pose(out: &mut String, rotation: &Matrix3<f64>, translation: &Vector3<f64>) {
    let rows: Vec<f64> = (0..3).flat_map(|i| (0..3).map(move |j| rotation[(i, j)])).collect();
    write_matrix(out, "R", 3, 3, &rows);
    write_matrix(out, "T", 3, 1, translation.as_slice());
}

/// Writes one camera.
pub fn write(camera: &Camera) -> String {
    let mut out = String::from(HEADER);
    let _ = writeln!(out, "image_width: {}\nimage_height: {}", camera.width, camera.height);
    write_matrix(&mut out, "camera_matrix", 3, 3, &k_row_major(&camera.intrinsics));
    write_matrix(&mut out, "distortion_coefficients", 1, 5, &camera.intrinsics.distortion());
    write_pose(&mut out, &camera.rotation, &camera.translation);
    out
}

const HEADER: &str = "%YAML:1.0\n---\n";

/// Reads one camera.
pub fn read(text: &str) -> Result<Camera, CameraFileError> {
    let map = yaml::parse(text)?;
    let intrinsics = read_intrinsics(&map, "camera_matrix", "distortion_coefficients")?;
    let (rotation, translation) = match (get(&map, "R"), get(&map, "T")) {
        (None, None) => (Matrix3::identity(), Vector3::zeros()),
        (Some(Value::Mapping(_)), Some(Value::Mapping(_))) => (rotation(&map)?, translation(&map)?),
        _ => return Err(invalid("R", "R and T must both be matrices, or both be absent")),
    };
    let camera = Camera {
        width: image_dimension(&map, "image_width")?,
        height: image_dimension(&map, "image_height")?,
        intrinsics,
        rotation,
        translation,
    };
    checked(camera, "the camera")
}

/// Writes a camera pair as OpenCV's `stereo_calib` sample does: an intrinsics file
/// (`M1`, `D1`, `M2`, `D2`) and an extrinsics file (`R`, `T`: camera 2 from camera 1,
/// whatever the world frame). The sample's rectification entries (`R1`, `R2`, `P1`, `P2`,
/// `Q`) are not written: ecoself does not rectify.
pub fn write_stereo(cameras: &[Camera; 2]) -> (String, String) {
    let mut intrinsics = String::from(HEADER);
    for (k, cam) in cameras.iter().enumerate() {
        write_matrix(&mut intrinsics, &format!("M{}", k + 1), 3, 3, &k_row_major(&cam.intrinsics));
        write_matrix(&mut intrinsics, &format!("D{}", k + 1), 1, 5, &cam.intrinsics.distortion());
    }
    let [c1, c2] = cameras;
    let rotation = c2.rotation * c1.rotation.transpose();
    let translation = c2.translation - rotation * c1.translation;
    let mut extrinsics = String::from(HEADER);
    write_pose(&mut extrinsics, &rotation, &translation);
    (intrinsics, extrinsics)
}

/// Reads a `stereo_calib` pair of files; the world frame is camera 1. The files carry no
/// image size, so it is given as `(width, height)` per camera.
pub fn read_stereo(
    intrinsics: &str,
    extrinsics: &str,
    sizes: [(u32, u32); 2],
) -> Result<[Camera; 2], CameraFileError> {
    let im = yaml::parse(intrinsics)?;
    let ex = yaml::parse(extrinsics)?;
    let (rotation, translation) = (rotation(&ex)?, translation(&ex)?);
    let camera = |k: usize, rotation, translation| -> Result<Camera, CameraFileError> {
        let camera = Camera {
            width: sizes[k].0,
            height: sizes[k].1,
            intrinsics: read_intrinsics(&im, &format!("M{}", k + 1), &format!("D{}", k + 1))?,
            rotation,
            translation,
        };
        checked(camera, &format!("camera {} (M{0}, D{0})", k + 1))
    };
    Ok([camera(0, Matrix3::identity(), Vector3::zeros())?, camera(1, rotation, translation)?])
}

fn read_intrinsics(map: &yaml::Mapping, k_key: &str, d_key: &str) -> Result<Intrinsics, CameraFileError> {
    let (rows, cols, k) = matrix(map, k_key)?;
    let k = camera_matrix(k_key, rows, cols, &k)?;
    let (rows, cols, d) = matrix(map, d_key)?;
    if rows != 1 && cols != 1 {
        return Err(invalid(d_key, format!("expected a vector, got {rows}×{cols}")));
    }
    intrinsics(&k, d_key, &d)
}

fn rotation(map: &yaml::Mapping) -> Result<Matrix3<f64>, CameraFileError> {
    let (rows, cols, r) = matrix(map, "R")?;
    if (rows, cols) != (3, 3) {
        return Err(invalid("R", format!("expected 3×3, got {rows}×{cols}")));
    }
    rotation_matrix("R", Matrix3::from_row_slice(&r))
}

fn translation(map: &yaml::Mapping) -> Result<Vector3<f64>, CameraFileError> {
    let (rows, cols, t) = matrix(map, "T")?;
    if rows * cols != 3 || (rows != 1 && cols != 1) {
        return Err(invalid("T", format!("expected a 3-vector, got {rows}×{cols}")));
    }
    Ok(Vector3::new(t[0], t[1], t[2]))
}
