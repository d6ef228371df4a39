//! `ecoself export-urdf` checked by parties other than ecoself: urdfdom's `check_urdf`
//! accepts every file, and yourdfpy's forward kinematics through the file's own
//! ros2_control transmissions equals `ecoself predict` (1e-9 mm over 1000 readings; the
//! camera optical frames project like the cameras JSON, 1e-9 px), for the Nico arm and
//! random 3–7 joint robots with parallel and nearly parallel axes (cli/tests/urdf_fk.py).
//! `import-urdf` of the export predicts the same; bad URDFs fail naming the element.

use calib::formats::json;
use calib::model::Model;
use calib::pipeline::Calibration;
use nalgebra::DMatrix;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sim::robots::{nico_arm, random_robot, AxisRelation, Robot};
use std::fmt::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn ecoself(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ecoself")).args(args).output().expect("runs")
}

fn ok(out: Output, what: &str) -> String {
    assert!(
        out.status.success(),
        "{what} failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ecoself-urdf-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// The Python with yourdfpy: $ECOSELF_PYTHON, or the venv scripts/test.sh makes.
fn python() -> PathBuf {
    let p = std::env::var_os("ECOSELF_PYTHON").map(PathBuf::from).unwrap_or_else(|| {
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).parent().unwrap().join("target/py-venv/bin/python")
    });
    let has = Command::new(&p).args(["-c", "import yourdfpy"]).output().is_ok_and(|o| o.status.success());
    assert!(
        has,
        "{} cannot import yourdfpy: run scripts/test.sh (it installs yourdfpy into target/py-venv) \
         or set ECOSELF_PYTHON to a Python that has it",
        p.display()
    );
    p
}

fn check_urdf(urdf: &Path) {
    let out = Command::new("check_urdf").arg(urdf).output().unwrap_or_else(|e| {
        panic!("check_urdf cannot run ({e}): install Debian's liburdfdom-tools (scripts/test.sh does)")
    });
    let text = ok(out, &format!("check_urdf {}", urdf.display()));
    assert!(text.contains("Successfully Parsed XML"), "{text}");
}

/// Writes the model file for `robot` seen by the simulated stereo rig, with a covariance
/// so the σ side file has content.
fn write_model(robot: &Robot, path: &Path) {
    let model = Model { chain: robot.chain.clone(), cameras: sim::cameras::stereo_rig() };
    let dim = model.dim();
    let cov = DMatrix::from_fn(dim, dim, |a, b| if a == b { 1e-4 * (1 + a) as f64 } else { 0.0 });
    let cal = Calibration { pinned: vec![false; dim], model, stages: vec![], covariance: Some(cov) };
    std::fs::write(path, json::write_model(&cal, 3, 2)).unwrap();
}

/// 1000 random readings within the robot's joint ranges.
fn write_samples(robot: &Robot, path: &Path, rng: &mut ChaCha8Rng) {
    let n = robot.chain.joint_count();
    let mut csv = String::from("tag");
    (1..=n).for_each(|k| write!(csv, ",q{k}").unwrap());
    csv.push('\n');
    for _ in 0..1000 {
        let angles: Vec<f64> = robot.limits.iter().map(|&(lo, hi)| rng.gen_range(lo..hi)).collect();
        csv.push_str("random");
        robot.readings(&angles).iter().for_each(|q| write!(csv, ",{q}").unwrap());
        csv.push('\n');
    }
    std::fs::write(path, csv).unwrap();
}

fn robots() -> Vec<Robot> {
    use AxisRelation::*;
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let shapes: [&[AxisRelation]; 5] = [
        &[General, Parallel],
        &[NearlyParallel, General, Intersecting],
        &[Parallel, NearlyParallel, General, Intersecting],
        &[General, Parallel, Parallel, Intersecting, General],
        &[Intersecting, NearlyParallel, General, Parallel, Intersecting, NearlyParallel],
    ];
    std::iter::once(nico_arm()).chain(shapes.iter().map(|s| random_robot(&mut rng, s))).collect()
}

#[test]
fn yourdfpy_and_check_urdf_agree_with_predict() {
    let python = python();
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/urdf_fk.py");
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for (k, robot) in robots().iter().enumerate() {
        let d = tmp(&format!("fk{k}"));
        let (model, samples, pred) = (d.join("model.json"), d.join("samples.csv"), d.join("pred.csv"));
        let (urdf, sigma, cameras) = (d.join("robot.urdf"), d.join("sigma.json"), d.join("cameras.json"));
        write_model(robot, &model);
        write_samples(robot, &samples, &mut rng);
        std::fs::write(&cameras, json::write_cameras(&sim::cameras::stereo_rig())).unwrap();
        ok(
            ecoself(&["export-urdf", "--model", s(&model), "--out", s(&urdf), "--sigma-out", s(&sigma)]),
            "export",
        );
        check_urdf(&urdf);
        ok(
            ecoself(&["predict", "--model", s(&model), "--samples", s(&samples), "--out", s(&pred)]),
            "predict",
        );
        let out = Command::new(&python)
            .arg(&script)
            .args([&urdf, &samples, &pred, &cameras].map(|p| s(p).to_string()))
            .args(["base_link", "tool0", "camera1_optical_frame,camera2_optical_frame"])
            .output()
            .unwrap();
        let report = ok(out, &format!("{} ({})", script.display(), robot.name));
        eprintln!("{}: {report}", robot.name);
        let sigma: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&sigma).unwrap()).unwrap();
        assert_eq!(sigma["cameras"][1]["optical_frame"], "camera2_optical_frame");
        assert_eq!(sigma["std"][6].as_f64().unwrap(), 7e-4f64.sqrt());
        std::fs::remove_dir_all(&d).unwrap();
    }
}

#[test]
fn import_urdf_of_export_urdf_predicts_the_same() {
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    for (k, robot) in robots().iter().enumerate() {
        let d = tmp(&format!("rt{k}"));
        let (model, samples, urdf) = (d.join("model.json"), d.join("samples.csv"), d.join("robot.urdf"));
        let (cameras, nominal) = (d.join("cameras.json"), d.join("nominal.json"));
        write_model(robot, &model);
        write_samples(robot, &samples, &mut rng);
        std::fs::write(&cameras, json::write_cameras(&sim::cameras::stereo_rig())).unwrap();
        ok(ecoself(&["export-urdf", "--model", s(&model), "--out", s(&urdf), "--prefix", "arm_"]), "export");
        let args = ["import-urdf", s(&urdf), "--base", "arm_base_link", "--tip", "arm_tool0"];
        let tol = ["--tolerances", "1,0.002,0.005"];
        ok(ecoself(&[&args[..], &tol, &["--cameras", s(&cameras), "--out", s(&nominal)]].concat()), "import");
        let doc: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&nominal).unwrap()).unwrap();
        let names: Vec<&str> =
            doc["parameters"].as_array().unwrap().iter().map(|v| v.as_str().unwrap()).collect();
        let std_of = |n: &str| doc["std"][names.iter().position(|x| *x == n).unwrap()].as_f64().unwrap();
        assert_eq!((std_of("joint1.r"), std_of("joint1.alpha"), std_of("base.rz")), (1.0, 0.002, 0.0));
        let [a, b] = [&model, &nominal].map(|m| {
            let pred = d.join(format!("{}.csv", m.file_stem().unwrap().to_str().unwrap()));
            ok(
                ecoself(&["predict", "--model", s(m), "--samples", s(&samples), "--out", s(&pred)]),
                "predict",
            );
            std::fs::read_to_string(pred).unwrap()
        });
        let mut worst: f64 = 0.0;
        for (ra, rb) in a.lines().zip(b.lines()).skip(1) {
            for (x, y) in ra.split(',').zip(rb.split(',')).take(3) {
                worst = worst.max((x.parse::<f64>().unwrap() - y.parse::<f64>().unwrap()).abs());
            }
        }
        assert!(worst <= 1e-9, "{}: import of export predicts {worst:e} mm apart", robot.name);
        std::fs::remove_dir_all(&d).unwrap();
    }
}

#[test]
fn bad_urdfs_fail_naming_the_element_and_write_nothing() {
    let d = tmp("bad");
    let out = d.join("nominal.json");
    let cases = [
        ("prismatic", "<joint name=\"slide\" type=\"prismatic\">", "joint `slide` (line 4): is prismatic"),
        (
            "missing",
            "<joint name=\"j\" type=\"revolute\">",
            "joint `j` (line 4): link `ghost` is not declared",
        ),
    ];
    for (name, joint, needle) in cases {
        let child = if name == "missing" { "ghost" } else { "b" };
        let urdf = d.join(format!("{name}.urdf"));
        std::fs::write(
            &urdf,
            format!(
                "<robot name=\"r\">\n<link name=\"a\"/>\n<link name=\"b\"/>\n{joint}<parent link=\"a\"/>\
                 <child link=\"{child}\"/><axis xyz=\"0 0 1\"/></joint>\n</robot>\n"
            ),
        )
        .unwrap();
        let o = ecoself(&["import-urdf", s(&urdf), "--base", "a", "--tip", "b", "--out", s(&out)]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && err.contains(needle), "{name}: `{err}` should say `{needle}`");
        assert!(err.contains(s(&urdf)), "{name}: the file is named: {err}");
        assert!(!out.exists(), "{name}: no output on failure");
    }
    let bad_tol = ecoself(&[
        "import-urdf",
        "x.urdf",
        "--base",
        "a",
        "--tip",
        "b",
        "--tolerances",
        "1,0,0.005",
        "--out",
        s(&out),
    ]);
    let err = String::from_utf8_lossy(&bad_tol.stderr);
    assert!(
        !bad_tol.status.success() && err.contains("--tolerances: each must be a positive number"),
        "{err}"
    );
    std::fs::remove_dir_all(&d).unwrap();
}
