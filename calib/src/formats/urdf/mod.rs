//! URDF out and in (`docs/formats.md`, "URDF"): the calibrated chain, cameras and encoder
//! model as a URDF with ros2_control transmissions (`export`), and a nominal chain from a
//! robot's existing URDF (`import`). Strings only; the CLI reads and writes the files.
//!
//! URDF is in metres and radians, ecoself in millimetres and radians; both put a child
//! frame at `parent · Trans(xyz) · Rz(yaw)·Ry(pitch)·Rx(roll)` and turn a revolute joint by
//! its position about `axis` in the child frame (the URDF specification,
//! <http://wiki.ros.org/urdf/XML/joint>).

pub mod export;
pub mod import;

use crate::kinematics::Pose;
use nalgebra::{Matrix3, Rotation3, Vector3};

/// Millimetres per URDF metre.
const MM_PER_M: f64 = 1000.0;

/// A URDF that cannot be written or read, with the element and reason.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{place}: {reason}")]
pub struct UrdfError {
    /// The element (`joint `elbow` (line 12)`) or option the error is about.
    pub place: String,
    pub reason: String,
}

fn error(place: impl Into<String>, reason: impl Into<String>) -> UrdfError {
    UrdfError { place: place.into(), reason: reason.into() }
}

/// URDF's fixed-axis roll-pitch-yaw: `R = Rz(yaw)·Ry(pitch)·Rx(roll)`.
fn rotation_from_rpy(rpy: [f64; 3]) -> Matrix3<f64> {
    let [r, p, y] = rpy;
    (Rotation3::from_axis_angle(&Vector3::z_axis(), y)
        * Rotation3::from_axis_angle(&Vector3::y_axis(), p)
        * Rotation3::from_axis_angle(&Vector3::x_axis(), r))
    .into_inner()
}

/// The inverse of `rotation_from_rpy`. Near pitch ±90° roll and yaw are individually
/// ill-conditioned (only their difference is determined), so roll is solved from the
/// rotation left after yaw and pitch: the pair then reproduces `m` to rounding even where
/// each angle alone is uncertain.
fn rpy_from_rotation(m: &Matrix3<f64>) -> [f64; 3] {
    let pitch = (-m[(2, 0)]).atan2(m[(0, 0)].hypot(m[(1, 0)]));
    let yaw = m[(1, 0)].atan2(m[(0, 0)]);
    let rest = rotation_from_rpy([0.0, pitch, yaw]).transpose() * m;
    let roll = rest[(2, 1)].atan2(rest[(2, 2)]);
    [roll, pitch, yaw]
}

/// A pose (mm) as URDF `xyz` (m) and `rpy` (rad).
fn pose_to_xyz_rpy(p: &Pose) -> ([f64; 3], [f64; 3]) {
    let t = p.translation / MM_PER_M;
    ([t.x, t.y, t.z], rpy_from_rotation(&p.rotation))
}

/// URDF `xyz` (m) and `rpy` (rad) as a pose (mm).
fn pose_from_xyz_rpy(xyz: [f64; 3], rpy: [f64; 3]) -> Pose {
    Pose { rotation: rotation_from_rpy(rpy), translation: Vector3::from(xyz) * MM_PER_M }
}

/// Frame names must be plain identifiers (letters, digits, `_`, `/` for namespaces, not
/// starting with a digit), so they need no XML escaping and are valid ROS names.
fn check_name(place: &str, name: &str) -> Result<(), UrdfError> {
    let ok = !name.is_empty()
        && !name.starts_with(|c: char| c.is_ascii_digit())
        && name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '/');
    if ok {
        Ok(())
    } else {
        Err(error(place, format!("`{name}` is not a valid frame name (letters, digits, `_`, `/`)")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::so3_exp;
    use std::f64::consts::FRAC_PI_2;

    #[test]
    fn rpy_round_trips_to_rounding_even_near_gimbal_lock() {
        let mut worst: f64 = 0.0;
        for k in 0..2000 {
            let a = k as f64 * 0.37;
            let w = Vector3::new(a.sin(), (1.3 * a).cos(), (0.7 * a).sin()) * (0.5 + (k % 7) as f64);
            worst = worst.max((rotation_from_rpy(rpy_from_rotation(&so3_exp(&w))) - so3_exp(&w)).norm());
        }
        for tilt in [0.0, 1e-12, 1e-8, 1e-5, -1e-9] {
            for sign in [1.0, -1.0] {
                let m = rotation_from_rpy([0.3, sign * (FRAC_PI_2 - tilt), -1.1]);
                worst = worst.max((rotation_from_rpy(rpy_from_rotation(&m)) - m).norm());
            }
        }
        assert!(worst < 2e-15, "worst rotation error {worst:e}");
    }

    #[test]
    fn names_that_need_escaping_are_refused() {
        assert!(check_name("--prefix", "left_arm/").is_ok());
        for bad in ["a b", "x\"y", "<j>", "", "1joint", "a--b"] {
            let e = check_name("--prefix", bad).unwrap_err().to_string();
            assert!(e.starts_with("--prefix:") && e.contains("not a valid frame name"), "{e}");
        }
    }
}
