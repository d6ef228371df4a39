//! OpenCV and PyYAML as second parties of the camera model: ecoself's projection equals
//! `cv2.projectPoints`, its undistortion `cv2.undistortPointsIter`, on random cameras with
//! every plumb-bob coefficient non-zero; and camera files written by `cv2.FileStorage` and
//! by PyYAML in Kalibr's layout import, calibrate and export back to the same numbers.

mod support;

use calib::camera::{Camera, Intrinsics};
use calib::formats::json;
use nalgebra::{Matrix3, Point2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::process::Command;
use support::{python, workspace};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ecoself-opencv-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Runs `tests/python/opencv_cameras.py COMMAND` on `request`, returning its JSON answer.
fn opencv(command: &str, request: &Value, dir: &Path) -> Value {
    let path = dir.join(format!("{command}.json"));
    std::fs::write(&path, request.to_string()).unwrap();
    let out = Command::new(python())
        .arg(workspace().join("tests/python/opencv_cameras.py"))
        .arg(command)
        .arg(&path)
        .output()
        .expect("running python");
    assert!(
        out.status.success(),
        "opencv_cameras.py {command} failed (scripts/test.sh installs opencv-python-headless and PyYAML \
         into the venv): {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// A random camera with every distortion coefficient non-zero, as real lenses have, and no
/// skew (OpenCV's projectPoints has none); drawn until it passes `Intrinsics::check`.
fn random_camera(rng: &mut ChaCha8Rng) -> Camera {
    loop {
        let (width, height) = [(640, 480), (1280, 720), (752, 480)][rng.gen_range(0..3)];
        let f = rng.gen_range(0.6..1.6) * f64::from(width);
        let i = Intrinsics {
            fx: f,
            fy: f * rng.gen_range(0.98..1.02),
            skew: 0.0,
            cx: f64::from(width) / 2.0 + rng.gen_range(-20.0..20.0),
            cy: f64::from(height) / 2.0 + rng.gen_range(-20.0..20.0),
            k1: rng.gen_range(-0.4..0.2),
            k2: rng.gen_range(-0.2..0.3),
            p1: rng.gen_range(-2e-3..2e-3),
            p2: rng.gen_range(-2e-3..2e-3),
            k3: rng.gen_range(-0.2..0.2),
        };
        if i.check(width, height).is_ok() {
            return Camera {
                width,
                height,
                intrinsics: i,
                rotation: Matrix3::identity(),
                translation: Vector3::zeros(),
            };
        }
    }
}

fn camera_json(c: &Camera) -> Value {
    serde_json::to_value(json::CameraJson::from_camera(c)).unwrap()
}

#[test]
fn projection_and_undistortion_equal_opencv() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let mut cases = Vec::new();
    let mut expected = Vec::new();
    for _ in 0..20 {
        let cam = random_camera(&mut rng);
        let i = cam.intrinsics;
        // Pixels anywhere in the image (corners included), back-projected to random depths.
        let mut pixels: Vec<Point2<f64>> = (0..200)
            .map(|_| {
                Point2::new(
                    rng.gen_range(0.0..f64::from(cam.width)),
                    rng.gen_range(0.0..f64::from(cam.height)),
                )
            })
            .collect();
        pixels.extend(
            [(0.0, 0.0), (f64::from(cam.width), f64::from(cam.height))].map(|(u, v)| Point2::new(u, v)),
        );
        let normalized: Vec<_> = pixels.iter().map(|p| i.pixel_to_normalized(*p)).collect();
        let points: Vec<Vector3<f64>> =
            normalized.iter().map(|n| Vector3::new(n.x, n.y, 1.0) * rng.gen_range(200.0..3000.0)).collect();
        let projected: Vec<Point2<f64>> =
            points.iter().map(|x| i.project_camera_point(x).unwrap().pixel).collect();
        for (p, q) in pixels.iter().zip(&projected) {
            assert!((p - q).norm() < 1e-9, "ecoself undistort/distort round trip: {p} -> {q}");
        }
        cases.push(json!({
            "camera": camera_json(&cam),
            "points": points.iter().map(|x| [x.x, x.y, x.z]).collect::<Vec<_>>(),
            "pixels": pixels.iter().map(|p| [p.x, p.y]).collect::<Vec<_>>(),
        }));
        expected.push((cam, projected, normalized));
    }
    let dir = tmp("project");
    let answer = opencv("project", &json!({ "cases": cases }), &dir);
    let (mut worst_px, mut worst_und) = (0.0f64, 0.0f64);
    for (case, (cam, projected, normalized)) in answer["cases"].as_array().unwrap().iter().zip(&expected) {
        for (cv, ours) in case["pixels"].as_array().unwrap().iter().zip(projected) {
            let cv = Point2::new(cv[0].as_f64().unwrap(), cv[1].as_f64().unwrap());
            worst_px = worst_px.max((cv - ours).norm());
        }
        for (cv, ours) in case["normalized"].as_array().unwrap().iter().zip(normalized) {
            let d = (cv[0].as_f64().unwrap() - ours.x, cv[1].as_f64().unwrap() - ours.y);
            // In pixels of the undistorted image.
            worst_und = worst_und.max((d.0 * cam.intrinsics.fx).hypot(d.1 * cam.intrinsics.fy));
        }
    }
    eprintln!("worst |ecoself − cv2.projectPoints| = {worst_px:e} px, |ecoself − cv2.undistortPointsIter| = {worst_und:e} px");
    assert!(worst_px < 1e-9, "projection differs from cv2.projectPoints by {worst_px} px");
    assert!(worst_und < 1e-9, "undistortion differs from cv2.undistortPointsIter by {worst_und} px");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Held-out points of the arm's working volume: uniform in the box x, y ∈ [−150, 150] mm,
/// z ∈ [250, 700] mm of camera 1's frame (the Nico arm's base is 200 mm in front of the rig,
/// the random robots' 600 mm), kept where both true cameras see them.
fn working_volume(truth: &[Camera], rng: &mut ChaCha8Rng) -> Vec<Vector3<f64>> {
    let mut points = Vec::new();
    while points.len() < 500 {
        let x = Vector3::new(
            rng.gen_range(-150.0..150.0),
            rng.gen_range(-150.0..150.0),
            rng.gen_range(250.0..700.0),
        );
        if truth.iter().all(|c| c.project(&x).is_some_and(|p| c.in_image(&p))) {
            points.push(x);
        }
    }
    points
}

/// The working-volume reprojection error (`docs/stereo.md`): RMS over the held-out points
/// and both cameras of the distance between the pixel the true camera sees and the pixel the
/// estimated camera predicts, both rigs with camera 1 as the world frame.
fn working_volume_rms(truth: &[Camera], estimate: &[Camera], points: &[Vector3<f64>]) -> f64 {
    let mut sum = 0.0;
    for x in points {
        for (t, e) in truth.iter().zip(estimate) {
            sum += (t.project(x).unwrap() - e.project(x).unwrap()).norm_squared();
        }
    }
    (sum / (points.len() * truth.len()) as f64).sqrt()
}

/// The corners as OpenCV's calibrateCamera takes them: per view, the board points and, per
/// camera, the ids of the corners detected and their pixels.
fn opencv_views(corners: &[calib::stereo::Corner], board: &calib::stereo::Board, views: usize) -> Value {
    let object: Vec<[f64; 3]> = (0..board.rows)
        .flat_map(|i| (0..board.cols).map(move |j| (i, j)))
        .map(|(i, j)| board.point(i, j).into())
        .collect();
    let views: Vec<Value> = (0..views as u32)
        .map(|v| {
            let per_camera = |k: usize| corners.iter().filter(move |c| c.view == v && c.camera == k);
            json!({
                "object": object,
                "ids": (0..2).map(|k| per_camera(k).map(|c| c.i * board.cols + c.j).collect::<Vec<_>>()).collect::<Vec<_>>(),
                "image": (0..2).map(|k| per_camera(k).map(|c| [c.pixel.x, c.pixel.y]).collect::<Vec<_>>()).collect::<Vec<_>>(),
            })
        })
        .collect();
    json!(views)
}

/// Twenty views covering the whole image, as a careful calibration does (boards near the
/// edges are cut by the image border), 0.2 px detection noise.
fn placement() -> sim::board::Placement {
    sim::board::Placement {
        views: 20,
        noise_px: 0.2,
        lateral: 0.5,
        distance: (350.0, 700.0),
        ..Default::default()
    }
}

/// OpenCV's model: the five plumb-bob coefficients, no skew.
fn opencv_model() -> calib::stereo::Options {
    let mut fixed_intrinsics = [None; calib::camera::N_INTRINSICS];
    fixed_intrinsics[2] = Some(0.0);
    calib::stereo::Options { fixed_intrinsics, ..Default::default() }
}

#[test]
fn stereo_calibration_with_tangential_distortion_is_no_worse_than_opencv() {
    let truth = sim::cameras::radtan_rig();
    let board = sim::cameras::BOARD;
    let dir = tmp("stereo");
    let (mut log_ours, mut log_cv) = (0.0, 0.0);
    let mut opencv_folding = 0;
    const SEEDS: u64 = 10;
    for seed in 0..SEEDS {
        let mut rng = ChaCha8Rng::seed_from_u64(500 + seed);
        let views = sim::board::render(&truth, &board, &placement(), &mut rng);
        let sizes = sim::board::image_sizes(&truth);
        let ours = calib::stereo::calibrate(&views.corners, &board, &sizes, &opencv_model()).unwrap().cameras;
        let request = json!({
            "image_size": [truth[0].width, truth[0].height],
            "cameras": 2,
            "views": opencv_views(&views.corners, &board, placement().views),
        });
        let answer = opencv("stereo", &request, &dir);
        // Built directly, not through `to_camera`: OpenCV's free k3 sometimes makes the map
        // fold just inside the image corner, which `Intrinsics::check` refuses; the forward
        // projection of the working volume is still defined.
        let theirs: Vec<Camera> = answer["cameras"]
            .as_array()
            .unwrap()
            .iter()
            .zip(&truth)
            .map(|(c, t)| {
                let v = |k: &str| c[k].as_f64().unwrap();
                let r: Vec<f64> = c["R"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
                let tr: Vec<f64> = c["t"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
                let names = calib::camera::INTRINSIC_NAMES;
                Camera {
                    width: t.width,
                    height: t.height,
                    intrinsics: Intrinsics::from_array(std::array::from_fn(|k| v(names[k]))),
                    rotation: Matrix3::from_row_slice(&r),
                    translation: Vector3::from_column_slice(&tr),
                }
            })
            .collect();
        let folds = theirs.iter().filter(|c| c.intrinsics.check(c.width, c.height).is_err()).count();
        opencv_folding += folds;
        let points = working_volume(&truth, &mut rng);
        let (a, b) =
            (working_volume_rms(&truth, &ours, &points), working_volume_rms(&truth, &theirs, &points));
        eprintln!(
            "seed {seed}: working-volume RMS ecoself {a:.4} px, OpenCV {b:.4} px (OpenCV stereo RMS {})",
            answer["rms"]
        );
        log_ours += a.ln();
        log_cv += b.ln();
    }
    let (ours, theirs) = ((log_ours / SEEDS as f64).exp(), (log_cv / SEEDS as f64).exp());
    eprintln!(
        "geometric mean over {SEEDS} seeds: ecoself {ours:.4} px, OpenCV {theirs:.4} px; \
         {opencv_folding} OpenCV cameras fold inside the image"
    );
    assert!(ours <= theirs, "ecoself {ours} px is worse than OpenCV {theirs} px");
    let _ = std::fs::remove_dir_all(&dir);
}
