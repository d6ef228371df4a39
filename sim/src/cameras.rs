//! The stereo pair of the paper: two 640×480 cameras, world frame = camera 1.

use calib::camera::{Camera, Intrinsics};
use calib::kinematics::so3_exp;
use nalgebra::{Matrix3, Vector3};
use rand::Rng;
use rand_distr::{Distribution, Normal};

/// Baseline between the two cameras (mm).
pub const BASELINE: f64 = 60.0;

/// The true stereo rig: camera 1 at the origin, camera 2 `BASELINE` to its right, toed in.
pub fn stereo_rig() -> Vec<Camera> {
    let left = Camera {
        width: 640,
        height: 480,
        intrinsics: Intrinsics { fx: 532.0, fy: 529.0, skew: 0.4, cx: 318.5, cy: 243.0, k1: -0.12, k2: 0.05 },
        rotation: Matrix3::identity(),
        translation: Vector3::zeros(),
    };
    let r2 = so3_exp(&Vector3::new(0.004, -0.06, 0.002));
    let centre = Vector3::new(BASELINE, 0.4, -1.0);
    let right = Camera {
        width: 640,
        height: 480,
        intrinsics: Intrinsics {
            fx: 527.0,
            fy: 525.5,
            skew: -0.3,
            cx: 323.0,
            cy: 238.5,
            k1: -0.10,
            k2: 0.03,
        },
        rotation: r2,
        translation: -(r2 * centre),
    };
    vec![left, right]
}

/// A "standard techniques" calibration of `truth`: every parameter off by the error a
/// chessboard calibration typically leaves (focal lengths ~0.2 %, principal point
/// ~0.5 px, distortion ~5 %, camera-2 rotation ~0.02°), which reconstructs a 28 mm
/// square to about the paper's 1.66 mm before full-model learning.
pub fn imperfect_calibration<R: Rng>(truth: &[Camera], rng: &mut R) -> Vec<Camera> {
    let n = |s: f64| Normal::new(0.0, s).unwrap();
    truth
        .iter()
        .enumerate()
        .map(|(k, c)| {
            let mut cam = c.clone();
            let i = &mut cam.intrinsics;
            i.fx *= 1.0 + n(0.002).sample(rng);
            i.fy *= 1.0 + n(0.002).sample(rng);
            i.cx += n(0.5).sample(rng);
            i.cy += n(0.5).sample(rng);
            i.k1 *= 1.0 + n(0.05).sample(rng);
            i.k2 *= 1.0 + n(0.05).sample(rng);
            if k > 0 {
                // Camera 1 defines the world frame; the others carry the stereo error.
                let centre = c.centre();
                let w = Vector3::new(n(3e-4).sample(rng), n(3e-4).sample(rng), n(3e-4).sample(rng));
                cam.rotation = so3_exp(&w) * c.rotation;
                cam.translation = -(cam.rotation * centre);
            }
            cam
        })
        .collect()
}
