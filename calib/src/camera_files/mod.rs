//! Camera files robot integrators already have: OpenCV `FileStorage` YAML, ROS
//! `camera_info` YAML and Kalibr camchains, read into and written from `camera::Camera`.
//! Pure text in, text out. ecoself's model is OpenCV's plumb bob (k1, k2, p1, p2, k3);
//! terms it lacks (rational k4–k6, thin prism s1–s4, tilt τx, τy) are refused when
//! non-zero, never dropped, and so are other models (fisheye/equidistant, omni, …). Every
//! camera read passes `Intrinsics::check`. See `docs/stereo.md`.

pub mod kalibr;
pub mod opencv;
pub mod ros;
pub mod yaml;

use crate::camera::{Camera, Intrinsics, IntrinsicsError};
use nalgebra::Matrix3;
use thiserror::Error;
use yaml::{Mapping, Value};

/// A camera file that cannot be read as an ecoself camera.
#[derive(Clone, Debug, PartialEq, Error)]
pub enum CameraFileError {
    #[error("line {line}: {reason}")]
    Syntax { line: usize, reason: String },
    #[error("missing `{0}`")]
    Missing(String),
    #[error("`{key}`: {reason}")]
    Invalid { key: String, reason: String },
    #[error("`{key}`: distortion term {term} = {value} of OpenCV's {model} model is not zero, but ecoself's camera model is OpenCV's plumb bob (k1, k2, p1, p2, k3 only); refusing rather than dropping it")]
    UnrepresentableDistortion { key: String, term: &'static str, model: &'static str, value: f64 },
    #[error("{0} cannot be represented: ecoself's model is the pinhole camera with OpenCV's plumb bob (radtan) distortion k1, k2, p1, p2, k3")]
    UnsupportedModel(String),
    #[error("camera {camera}: {term} = {value} cannot be written as Kalibr's pinhole-radtan, which has no {term}; calibrate with `--fix {term}=0`, or export OpenCV or ROS files")]
    NotKalibr { camera: usize, term: &'static str, value: f64 },
    #[error("{camera}: {error}")]
    Unusable { camera: String, error: IntrinsicsError },
}

impl From<yaml::SyntaxError> for CameraFileError {
    fn from(e: yaml::SyntaxError) -> Self {
        CameraFileError::Syntax { line: e.line, reason: e.reason }
    }
}

fn invalid(key: &str, reason: impl Into<String>) -> CameraFileError {
    CameraFileError::Invalid { key: key.to_string(), reason: reason.into() }
}

fn get<'a>(map: &'a Mapping, key: &str) -> Option<&'a Value> {
    map.iter().find(|(k, _)| k == key).map(|(_, v)| v)
}

fn require<'a>(map: &'a Mapping, key: &str) -> Result<&'a Value, CameraFileError> {
    get(map, key).ok_or_else(|| CameraFileError::Missing(key.to_string()))
}

fn number(key: &str, s: &str) -> Result<f64, CameraFileError> {
    s.trim()
        .parse::<f64>()
        .ok()
        .filter(|x| x.is_finite())
        .ok_or_else(|| invalid(key, format!("`{s}` is not a finite number")))
}

fn scalar<'a>(map: &'a Mapping, key: &str) -> Result<&'a str, CameraFileError> {
    match require(map, key)? {
        Value::Scalar(s) => Ok(s),
        _ => Err(invalid(key, "expected a single value")),
    }
}

fn image_dimension(map: &Mapping, key: &str) -> Result<u32, CameraFileError> {
    let s = scalar(map, key)?;
    s.parse::<u32>()
        .ok()
        .filter(|&n| n > 0)
        .ok_or_else(|| invalid(key, format!("`{s}` is not a positive integer")))
}

/// A `{rows, cols, data}` matrix (OpenCV `!!opencv-matrix` or ROS), row-major.
fn matrix(map: &Mapping, key: &str) -> Result<(usize, usize, Vec<f64>), CameraFileError> {
    let Value::Mapping(m) = require(map, key)? else {
        return Err(invalid(key, "expected a matrix with rows, cols and data"));
    };
    let dim = |k: &str| -> Result<usize, CameraFileError> {
        let s = scalar(m, k).map_err(|_| invalid(key, format!("matrix lacks `{k}`")))?;
        s.parse::<usize>().map_err(|_| invalid(key, format!("{k} `{s}` is not a count")))
    };
    let (rows, cols) = (dim("rows")?, dim("cols")?);
    let Some(Value::Sequence(items)) = get(m, "data") else {
        return Err(invalid(key, "matrix lacks a `data: [ … ]` list"));
    };
    let data = items.iter().map(|s| number(key, s)).collect::<Result<Vec<f64>, _>>()?;
    if data.len() != rows * cols {
        return Err(invalid(key, format!("{rows}×{cols} matrix with {} values", data.len())));
    }
    Ok((rows, cols, data))
}

/// `K` from a row-major 3×3 with the zero and unit entries it must have.
fn camera_matrix(key: &str, rows: usize, cols: usize, d: &[f64]) -> Result<Matrix3<f64>, CameraFileError> {
    if (rows, cols) != (3, 3) {
        return Err(invalid(key, format!("expected 3×3, got {rows}×{cols}")));
    }
    if d[3] != 0.0 || d[6] != 0.0 || d[7] != 0.0 || d[8] != 1.0 {
        return Err(invalid(key, "not an upper-triangular calibration matrix [fx s cx; 0 fy cy; 0 0 1]"));
    }
    if !(d[0] > 0.0 && d[4] > 0.0) {
        return Err(invalid(key, "focal lengths must be positive"));
    }
    Ok(Matrix3::from_row_slice(d))
}

/// `r` if it is a rotation (orthonormal, determinant +1).
fn rotation_matrix(key: &str, r: Matrix3<f64>) -> Result<Matrix3<f64>, CameraFileError> {
    if (r.transpose() * r - Matrix3::identity()).norm() > 1e-6 || r.determinant() < 0.0 {
        return Err(invalid(key, "not a rotation (orthonormal, determinant +1)"));
    }
    Ok(r)
}

/// OpenCV's distortion vector order.
const DISTORTION_TERMS: [&str; 14] =
    ["k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6", "s1", "s2", "s3", "s4", "tau_x", "tau_y"];

/// Intrinsics from `K` and an OpenCV-ordered distortion vector (4, 5, 8, 12 or 14 terms, or
/// empty for none); every term after k3 must be exactly zero.
fn intrinsics(k: &Matrix3<f64>, key: &str, distortion: &[f64]) -> Result<Intrinsics, CameraFileError> {
    if ![0, 4, 5, 8, 12, 14].contains(&distortion.len()) {
        return Err(invalid(
            key,
            format!("{} distortion coefficients; OpenCV uses 4, 5, 8, 12 or 14", distortion.len()),
        ));
    }
    for (term, &value) in DISTORTION_TERMS.iter().zip(distortion).skip(5) {
        if value != 0.0 {
            let model = match term.as_bytes()[0] {
                b'k' => "rational",
                b's' => "thin prism",
                _ => "tilted",
            };
            return Err(CameraFileError::UnrepresentableDistortion {
                key: key.to_string(),
                term,
                model,
                value,
            });
        }
    }
    let coefficient = |n: usize| distortion.get(n).copied().unwrap_or(0.0);
    Ok(Intrinsics::from_k_matrix(k, std::array::from_fn(coefficient)))
}

/// Row-major entries of `K`.
fn k_row_major(i: &Intrinsics) -> [f64; 9] {
    [i.fx, i.skew, i.cx, 0.0, i.fy, i.cy, 0.0, 0.0, 1.0]
}

/// `camera` if it passes `Intrinsics::check`, else the error naming it as `name`.
fn checked(camera: Camera, name: &str) -> Result<Camera, CameraFileError> {
    match camera.intrinsics.check(camera.width, camera.height) {
        Ok(()) => Ok(camera),
        Err(error) => Err(CameraFileError::Unusable { camera: name.to_string(), error }),
    }
}
