//! Round trips through every camera file format, reading files as OpenCV, ROS and Kalibr
//! write them, and refusing distortion ecoself cannot represent.

use calib::camera::Camera;
use calib::camera_files::{kalibr, opencv, ros, CameraFileError};
use calib::formats::json;
use sim::cameras::{radtan_rig, stereo_rig};

#[test]
fn opencv_round_trip_is_exact_with_extrinsics() {
    for cam in stereo_rig().into_iter().chain(radtan_rig()) {
        let back = opencv::read(&opencv::write(&cam)).unwrap();
        assert_eq!(back, cam);
    }
}

#[test]
fn opencv_stereo_calib_pair_round_trip() {
    let rig = radtan_rig();
    let (intrinsics, extrinsics) = opencv::write_stereo(&[rig[0].clone(), rig[1].clone()]);
    assert!(intrinsics.contains("M2: !!opencv-matrix") && extrinsics.contains("T: !!opencv-matrix"));
    let back = opencv::read_stereo(&intrinsics, &extrinsics, [(640, 480), (640, 480)]).unwrap();
    assert_eq!(back[0], rig[0]);
    assert_eq!(back[1], rig[1]);
    // With the world elsewhere, R, T are still camera 2 from camera 1.
    let shift = nalgebra::Vector3::new(10.0, -20.0, 5.0);
    let moved: Vec<Camera> =
        rig.iter().map(|c| Camera { translation: c.translation + c.rotation * shift, ..c.clone() }).collect();
    let (i2, e2) = opencv::write_stereo(&[moved[0].clone(), moved[1].clone()]);
    let back = opencv::read_stereo(&i2, &e2, [(640, 480), (640, 480)]).unwrap();
    assert!((back[1].translation - rig[1].translation).norm() < 1e-12);
    // A lens that folds the image over is refused naming the camera and the term.
    let mut absurd = rig.clone();
    absurd[1].intrinsics.k1 = -1.2;
    let (i3, e3) = opencv::write_stereo(&[absurd[0].clone(), absurd[1].clone()]);
    let e = opencv::read_stereo(&i3, &e3, [(640, 480), (640, 480)]).unwrap_err();
    assert!(e.to_string().starts_with("camera 2 (M2, D2): `k1`: radial distortion"), "{e}");
}

#[test]
fn ros_round_trip_keeps_the_intrinsics() {
    for (k, cam) in radtan_rig().into_iter().enumerate() {
        let name = format!("head/camera_{k}");
        let (back, back_name) = ros::read(&ros::write(&cam, &name)).unwrap();
        assert_eq!(back_name, name);
        assert_eq!(back.intrinsics, cam.intrinsics);
        assert_eq!((back.width, back.height), (cam.width, cam.height));
        // camera_info has no unrectified pose: the camera comes back at the origin.
        assert_eq!(back.rotation, nalgebra::Matrix3::identity());
    }
}

#[test]
fn cameras_json_round_trip() {
    for rig in [stereo_rig(), radtan_rig()] {
        assert_eq!(json::parse_cameras(&json::write_cameras(&rig)).unwrap(), rig);
    }
}

/// The radtan rig without k3, which Kalibr's radtan lacks.
fn kalibr_rig() -> Vec<Camera> {
    let mut rig = radtan_rig();
    rig.iter_mut().for_each(|c| c.intrinsics.k3 = 0.0);
    rig
}

#[test]
fn kalibr_round_trip_chains_the_cameras_from_cam0() {
    let rig = kalibr_rig();
    let mut three = rig.clone();
    let mut third = rig[1].clone();
    third.translation += nalgebra::Vector3::new(-55.0, 3.0, 1.5);
    three.push(third);
    let text = kalibr::write(&three).unwrap();
    assert!(text.contains("cam2:\n  T_cn_cnm1:\n  - [ "), "{text}");
    let back = kalibr::read(&text).unwrap();
    assert_eq!(back.len(), 3);
    for (b, c) in back.iter().zip(&three) {
        assert_eq!(b.intrinsics, c.intrinsics);
        assert_eq!((b.width, b.height), (c.width, c.height));
        assert!((b.rotation - c.rotation).norm() < 1e-12 && (b.translation - c.translation).norm() < 1e-9);
    }
    // The world frame is cam0's; the chain is kept when the rig is elsewhere.
    let shift = nalgebra::Vector3::new(10.0, -20.0, 5.0);
    let moved: Vec<Camera> =
        rig.iter().map(|c| Camera { translation: c.translation + c.rotation * shift, ..c.clone() }).collect();
    let back = kalibr::read(&kalibr::write(&moved).unwrap()).unwrap();
    assert_eq!(back[0].translation, nalgebra::Vector3::zeros());
    assert!((back[1].translation - rig[1].translation).norm() < 1e-9);
    assert!(text.contains("T_cn_cnm1") && text.contains("0.06"), "baseline written in metres: {text}");
}

#[test]
fn kalibr_refuses_what_pinhole_radtan_cannot_hold_naming_the_camera() {
    let mut rig = kalibr_rig();
    rig[1].intrinsics.k3 = -0.03;
    let e = kalibr::write(&rig).unwrap_err();
    assert_eq!(e, CameraFileError::NotKalibr { camera: 2, term: "k3", value: -0.03 });
    rig[1].intrinsics.k3 = 0.0;
    rig[1].intrinsics.skew = 0.2;
    let e = kalibr::write(&rig).unwrap_err().to_string();
    assert!(e.starts_with("camera 2: skew = 0.2") && e.contains("--fix skew=0"), "{e}");
    rig[1].intrinsics.skew = 0.0;
    let text = kalibr::write(&rig).unwrap();
    for (from, to, named) in [
        ("camera_model: pinhole", "camera_model: omni", "Kalibr camera_model `omni`"),
        ("camera_model: pinhole", "camera_model: ds", "Kalibr camera_model `ds`"),
        ("camera_model: pinhole", "camera_model: eucm", "Kalibr camera_model `eucm`"),
        (
            "distortion_model: radtan",
            "distortion_model: equidistant",
            "Kalibr distortion_model `equidistant`",
        ),
    ] {
        let e = kalibr::read(&text.replacen(from, to, 1)).unwrap_err().to_string();
        assert!(e.starts_with("cam0: ") && e.contains(named), "{e}");
    }
    let no_t = text.replace("  T_cn_cnm1:\n", "  T_old:\n");
    assert!(kalibr::read(&no_t).is_err());
    let e = kalibr::read(&text.replace("  resolution: [640, 480]\n", "")).unwrap_err();
    assert_eq!(e, CameraFileError::Missing("cam0.resolution".into()));
    let e = kalibr::read(&text.replace("cam1:", "cam2:")).unwrap_err().to_string();
    assert!(e.contains("cam1") && e.contains("without gaps"), "{e}");
    let e = kalibr::read(&text.replacen("distortion_coeffs: [ -0.14", "distortion_coeffs: [ -1.4", 1))
        .unwrap_err();
    assert!(e.to_string().starts_with("cam0: `k1`"), "{e}");
}

/// As OpenCV's `calibration` sample writes it (exponent notation, `0.`, wrapped data).
const OPENCV_FILE: &str = "%YAML:1.0
---
calibration_time: \"Tue 03 Mar 2026 10:00:00 CET\"
image_width: 640
image_height: 480
flags: 0
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 5.3212345678901234e+02, 4.0000000000000002e-01, 3.1850000000000000e+02, 0.,
       5.2900000000000000e+02, 2.4300000000000000e+02, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 5
   cols: 1
   dt: d
   data: [ -1.2e-01, 5.0e-02, 0., 0., 0. ]
avg_reprojection_error: 2.1e-01
";

#[test]
fn reads_an_opencv_sample_file() {
    let cam = opencv::read(OPENCV_FILE).unwrap();
    assert_eq!((cam.width, cam.height), (640, 480));
    let i = cam.intrinsics;
    assert_eq!(
        (i.fx, i.skew, i.cx, i.fy, i.cy),
        ("5.3212345678901234e+02".parse().unwrap(), 0.4, 318.5, 529.0, 243.0)
    );
    assert_eq!((i.k1, i.k2), (-0.12, 0.05));
    assert_eq!(cam.rotation, nalgebra::Matrix3::identity());
}

/// As `camera_calibration_parsers` writes it.
const ROS_FILE: &str = "image_width: 640
image_height: 480
camera_name: narrow_stereo/left
camera_matrix:
  rows: 3
  cols: 3
  data: [532.1, 0, 318.5, 0, 529, 243, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.12, 0.05, 0, 0, 0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [0.9999, -0.0012, 0.0141, 0.0012, 1, 0.0001, -0.0141, -0.0001, 0.9999]
projection_matrix:
  rows: 3
  cols: 4
  data: [510.2, 0, 310.1, 0, 0, 510.2, 240.3, 0, 0, 0, 1, 0]
";

#[test]
fn reads_a_ros_camera_info_file() {
    let (cam, name) = ros::read(ROS_FILE).unwrap();
    assert_eq!(name, "narrow_stereo/left");
    assert_eq!((cam.intrinsics.fx, cam.intrinsics.cy, cam.intrinsics.k1), (532.1, 243.0, -0.12));
}

fn opencv_with_distortion(d: &str) -> String {
    OPENCV_FILE.replace("[ -1.2e-01, 5.0e-02, 0., 0., 0. ]", d)
}

#[test]
fn unrepresentable_distortion_is_refused_not_dropped() {
    let five = opencv::read(&opencv_with_distortion("[ -1.2e-01, 5.0e-02, 1e-4, -2e-4, 0.01 ]")).unwrap();
    assert_eq!(five.intrinsics.distortion(), [-0.12, 0.05, 1e-4, -2e-4, 0.01]);
    // Rational (8), thin prism (12) and tilted (14) terms are refused by name when non-zero.
    for (n, term, model) in [(8, "k4", "rational"), (12, "s1", "thin prism"), (14, "tau_x", "tilted")] {
        let index =
            ["k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6", "s1", "s2", "s3", "s4", "tau_x", "tau_y"]
                .iter()
                .position(|t| *t == term)
                .unwrap();
        let d: Vec<String> = (0..n).map(|k| if k == index { "0.25".into() } else { "0.".into() }).collect();
        let text = OPENCV_FILE
            .replace("rows: 5\n", &format!("rows: {n}\n"))
            .replace("[ -1.2e-01, 5.0e-02, 0., 0., 0. ]", &format!("[ {} ]", d.join(", ")));
        let e = opencv::read(&text).unwrap_err();
        assert!(matches!(e, CameraFileError::UnrepresentableDistortion { term: t, .. } if t == term), "{e}");
        assert!(e.to_string().contains(&format!("{term} = 0.25 of OpenCV's {model} model")), "{e}");
    }
    // A 4-term vector (k1, k2, p1, p2) and an 8-term one with zero extra terms are fine.
    let four = OPENCV_FILE
        .replace("rows: 5\n", "rows: 4\n")
        .replace("[ -1.2e-01, 5.0e-02, 0., 0., 0. ]", "[ -0.1, 0.02, 1e-3, 0. ]");
    let i = opencv::read(&four).unwrap().intrinsics;
    assert_eq!((i.k1, i.p1, i.k3), (-0.1, 1e-3, 0.0));
    let e = opencv::read(&opencv_with_distortion("[ -1.2e-01, 5.0e-02, 0., 0. ]")).unwrap_err();
    assert!(matches!(e, CameraFileError::Invalid { .. }), "a 5×1 matrix with 4 values: {e}");

    let fisheye = ROS_FILE.replace("plumb_bob", "equidistant");
    let e = ros::read(&fisheye).unwrap_err();
    assert_eq!(e, CameraFileError::UnsupportedModel("distortion_model `equidistant`".into()));
    assert!(e.to_string().starts_with("distortion_model `equidistant` cannot be represented"), "{e}");
    let rational = ROS_FILE.replace("plumb_bob", "rational_polynomial").replace(
        "cols: 5\n  data: [-0.12, 0.05, 0, 0, 0]",
        "cols: 8\n  data: [-0.12, 0.05, 0, 0, 0, 0.3, 0, 0]",
    );
    let e = ros::read(&rational).unwrap_err();
    assert!(
        matches!(e, CameraFileError::UnrepresentableDistortion { term: "k4", value, .. } if value == 0.3),
        "{e}"
    );
    let plumb5 = ROS_FILE.replace("[-0.12, 0.05, 0, 0, 0]", "[-0.12, 0.05, 0.001, -0.002, 0.01]");
    assert_eq!(ros::read(&plumb5).unwrap().0.intrinsics.distortion(), [-0.12, 0.05, 0.001, -0.002, 0.01]);
}

#[test]
fn malformed_files_name_key_and_cause() {
    let no_k = OPENCV_FILE.replace("camera_matrix", "cam_matrix");
    assert_eq!(opencv::read(&no_k).unwrap_err(), CameraFileError::Missing("camera_matrix".into()));
    let bad = OPENCV_FILE.replace("0., 0., 1. ]", "0., 0., 2. ]");
    assert!(opencv::read(&bad)
        .unwrap_err()
        .to_string()
        .starts_with("`camera_matrix`: not an upper-triangular"));
    let mut cam: Camera = stereo_rig()[1].clone();
    cam.rotation *= 1.01;
    let e = opencv::read(&opencv::write(&cam)).unwrap_err();
    assert!(e.to_string().contains("not a rotation"), "{e}");
    let e = opencv::read("a: 1\n b: 2\n").unwrap_err();
    assert_eq!(e, CameraFileError::Syntax { line: 2, reason: "unexpected indentation".into() });
}
