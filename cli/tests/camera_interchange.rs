//! Camera files written by OpenCV (`cv2.FileStorage`) and by PyYAML in Kalibr's camchain
//! layout (both of PyYAML's styles) import, calibrate an arm as its cameras, and export back
//! to the same numbers, read back by cv2 and PyYAML (`tests/python/opencv_cameras.py`).

#[path = "../../tests/tests/support/mod.rs"]
mod support;

use calib::camera::Camera;
use calib::formats::json;
use serde_json::{json, Value};
use std::path::Path;
use std::process::Command;

fn ecoself(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_ecoself")).args(args).output().expect("runs");
    assert!(out.status.success(), "ecoself {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap()
}

fn python(command: &str, request: &Value, dir: &Path) -> Value {
    let path = dir.join(format!("{command}.json"));
    std::fs::write(&path, request.to_string()).unwrap();
    let out = Command::new(support::python())
        .arg(support::workspace().join("tests/python/opencv_cameras.py"))
        .args([command, path.to_str().unwrap()])
        .output()
        .expect("running python");
    assert!(
        out.status.success(),
        "opencv_cameras.py {command} (scripts/test.sh installs opencv-python-headless and PyYAML): {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-12 * (1.0 + a.abs().max(b.abs()))
}

fn numbers(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .flat_map(|x| x.as_array().cloned().unwrap_or(vec![x.clone()]))
        .map(|x| x.as_f64().unwrap())
        .collect()
}

#[test]
fn opencv_and_kalibr_files_import_calibrate_and_export_back() {
    let d = std::env::temp_dir().join(format!("ecoself-interchange-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    ecoself(&["simulate", "--out-dir", s(&d), "--random", "40", "--test", "5"]);
    // The simulated rig with tangential terms added and, for Kalibr's pinhole, no skew and
    // no k3: small changes the full-model refinement absorbs.
    let mut rig =
        json::parse_cameras(&std::fs::read_to_string(d.join("cameras-true.json")).unwrap()).unwrap();
    for (c, (p1, p2)) in rig.iter_mut().zip([(4e-4, -3e-4), (-2e-4, 5e-4)]) {
        (c.intrinsics.p1, c.intrinsics.p2, c.intrinsics.skew) = (p1, p2, 0.0);
    }
    let rig_json: Vec<Value> =
        rig.iter().map(|c| serde_json::to_value(json::CameraJson::from_camera(c)).unwrap()).collect();
    let opencv_in = [d.join("cv1.yml"), d.join("cv2.yml")];
    let (flow, block) = (d.join("camchain.yaml"), d.join("camchain-block.yaml"));
    let written = python(
        "write-files",
        &json!({"cameras": rig_json, "opencv": [s(&opencv_in[0]), s(&opencv_in[1])], "kalibr": s(&flow), "kalibr_block": s(&block)}),
        &d,
    );

    let imported = |args: &[&str], name: &str| -> Vec<Camera> {
        let out = d.join(name);
        ecoself(&[&["import-cameras"], args, &["--out", s(&out)]].concat());
        json::parse_cameras(&std::fs::read_to_string(out).unwrap()).unwrap()
    };
    let from_opencv = imported(&["--opencv", s(&opencv_in[0]), "--opencv", s(&opencv_in[1])], "opencv.json");
    assert_eq!(from_opencv, rig, "cv2.FileStorage files read exactly");
    let from_kalibr = imported(&["--kalibr", s(&flow)], "kalibr.json");
    assert_eq!(from_kalibr, imported(&["--kalibr", s(&block)], "kalibr-block.json"), "both PyYAML styles");
    for (k, c) in from_kalibr.iter().zip(&rig) {
        assert_eq!(k.intrinsics, c.intrinsics);
        assert!((k.rotation - c.rotation).norm() < 1e-12 && (k.translation - c.translation).norm() < 1e-9);
    }

    for cameras in ["opencv.json", "kalibr.json"] {
        let report = ecoself(&[
            "calibrate",
            "--samples",
            s(&d.join("train.csv")),
            "--cameras",
            s(&d.join(cameras)),
            "--out",
            s(&d.join(format!("model-{cameras}"))),
        ]);
        assert!(report.contains("full-model refinement"), "{report}");
    }

    let (prefix, chain_out) = (d.join("out"), d.join("out-camchain.yaml"));
    ecoself(&[
        "export-cameras",
        "--cameras",
        s(&d.join("opencv.json")),
        "--opencv",
        s(&prefix),
        "--kalibr",
        s(&chain_out),
    ]);
    let back = python(
        "read-files",
        &json!({"opencv": [s(&d.join("out1.yml")), s(&d.join("out2.yml"))], "kalibr": s(&chain_out)}),
        &d,
    );
    for (c, f) in rig.iter().zip(back["opencv"].as_array().unwrap()) {
        let i = &c.intrinsics;
        assert_eq!(numbers(&f["K"]), vec![i.fx, i.skew, i.cx, 0.0, i.fy, i.cy, 0.0, 0.0, 1.0]);
        assert_eq!(numbers(&f["D"]), i.distortion().to_vec());
        assert_eq!(numbers(&f["T"]), c.translation.as_slice().to_vec());
        assert_eq!(
            (f["width"].as_u64(), f["height"].as_u64()),
            (Some(c.width.into()), Some(c.height.into()))
        );
    }
    for n in 0..rig.len() {
        let (ours, theirs) = (&back["kalibr"][format!("cam{n}")], &written["kalibr"][format!("cam{n}")]);
        for key in ["intrinsics", "distortion_coeffs", "resolution", "T_cn_cnm1"] {
            if n == 0 && key == "T_cn_cnm1" {
                continue;
            }
            let (a, b) = (numbers(&ours[key]), numbers(&theirs[key]));
            assert!(
                a.len() == b.len() && a.iter().zip(&b).all(|(x, y)| close(*x, *y)),
                "cam{n}.{key}: {a:?} vs {b:?}"
            );
        }
        assert_eq!(ours["camera_model"], "pinhole");
        assert_eq!(ours["distortion_model"], "radtan");
    }
    let _ = std::fs::remove_dir_all(&d);
}
