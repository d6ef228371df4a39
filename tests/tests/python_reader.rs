//! A Python controller using iceoryx2's own Python package (shm-types/python/read_model.py)
//! joins after the daemon published its model, receives it at once, and reads every field
//! the same as Rust wrote it; its ctypes mirror has the Rust sizes for every payload, and it
//! tells an extended model (flag EXTENDED) from the daemon's own snapshots. Another
//! (shm-types/python/predict.py) asks the prediction service the way docs/io.md says, with
//! the "requested" and "answered" events, and a third (shm-types/python/tool.py) reports the
//! tool's mass to a tool server the same way.

mod support;

use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Mutex};
use std::time::{Duration, Instant};
use support::{python, workspace};

use drivers::ipc::{IpcConfig, IpcNode, ModelPublisher, PredictionService, Predictor, ToolServer};
use drivers::mock::{discard_isolated, isolated_ipc};
use serde_json::Value;
use shm_types::*;

macro_rules! sizes {
    ($($t:ty => $name:literal),* $(,)?) => { vec![$(($name, std::mem::size_of::<$t>())),*] };
}

/// `(iceoryx2 type name, size)` of every payload, as Rust lays them out.
fn rust_payloads() -> Vec<(&'static str, usize)> {
    sizes!(
        Marker => "ecoself::Marker",
        CameraDetections => "ecoself::CameraDetections",
        JointParams => "ecoself::JointParams",
        BaseTransform => "ecoself::BaseTransform",
        CameraParams => "ecoself::CameraParams",
        FitStats => "ecoself::FitStats",
        ModelSnapshot => "ecoself::ModelSnapshot",
        PredictionRequest => "ecoself::PredictionRequest",
        PixelPrediction => "ecoself::PixelPrediction",
        PredictionReply => "ecoself::PredictionReply",
        InputCounters => "ecoself::InputCounters",
        DaemonStatus => "ecoself::DaemonStatus",
        CommandRequest => "ecoself::CommandRequest",
        CommandReply => "ecoself::CommandReply",
        CalibrationNeeds => "ecoself::CalibrationNeeds",
        ToolRequest => "ecoself::ToolRequest",
        ToolReply => "ecoself::ToolReply",
    )
}

#[test]
fn a_python_controller_reads_the_published_model() {
    // Find the interpreter before creating any iceoryx2 resource, so a missing one fails
    // without leaving shared memory behind.
    let python = python();
    let config = isolated_ipc("py");
    let mut model = ModelSnapshot::empty(17);
    model.parent_version = 16;
    model.flags = model_flags::FITTED | model_flags::CAMERAS_REFINED;
    model.samples_fitted = 1234;
    model.n_joints = 2;
    model.n_cameras = 2;
    model.joints[1] = JointParams {
        d_mm: 12.5,
        r_mm: -300.25,
        alpha_rad: 1.5,
        offset_rad: 0.01,
        gear: 2.0,
        beta_rad: 0.125,
    };
    model.joints_sigma[1].d_mm = 0.125;
    model.cameras[1] = CameraParams::pinhole(1280, 720, 910.5);
    model.cameras[1].k1 = -0.125;
    model.cameras[1].p2 = 6.25e-4;
    model.cameras[1].k3 = -0.0625;
    model.tool_mm = [1.0, 0.0, 88.5];
    model.fit.camera_rms_px = [0.25, 0.5, f64::NAN, f64::NAN];
    {
        let v = read_published(&python, &config, &model);
        assert_eq!(v["model_version"], 17);
        assert_eq!(v["parent_version"], 16);
        assert_eq!(v["flags"], 3);
        assert_eq!(v["samples_fitted"], 1234);
        assert_eq!(v["joints"].as_array().unwrap().len(), 2);
        assert_eq!(v["joints"][1]["r_mm"], -300.25);
        assert_eq!(v["joints"][1]["gear"], 2.0);
        assert_eq!(v["joints"][1]["beta_rad"], 0.125);
        assert_eq!(v["joints_sigma"][1]["d_mm"], 0.125);
        assert_eq!(v["joints_sigma"][1]["r_mm"], Value::Null, "NaN = unknown");
        assert_eq!(v["cameras"][1]["width"], 1280);
        assert_eq!(v["cameras"][1]["fx"], 910.5);
        assert_eq!(v["cameras"][1]["cx"], 640.0);
        assert_eq!(v["cameras"][1]["k1"], -0.125);
        assert_eq!(v["cameras"][1]["p2"], 6.25e-4);
        assert_eq!(v["cameras"][1]["k3"], -0.0625);
        assert_eq!(v["cameras"][1]["p1"], 0.0);
        assert_eq!(v["tool_mm"], serde_json::json!([1.0, 0.0, 88.5]));
        assert_eq!(v["fit"]["camera_rms_px"], serde_json::json!([0.25, 0.5, null, null]));
        assert_eq!(v["base"]["rotation"][4], 1.0);
        for (name, size) in rust_payloads() {
            assert_eq!(v["sizes"][name], size, "ctypes size of {name}");
        }
    }
    let left = discard_isolated(&config);
    assert!(left.is_empty(), "left behind: {left:?}");
}

/// Publishes `model` on `config`'s model service and returns what read_model.py printed.
fn read_published(python: &std::path::Path, config: &IpcConfig, model: &ModelSnapshot) -> Value {
    let node = IpcNode::new(config, "daemon").unwrap();
    let publisher = ModelPublisher::new(&node).unwrap();
    publisher.publish(model).unwrap();
    let mut child = Command::new(python)
        .arg(workspace().join("shm-types/python/read_model.py"))
        .args(["--root", config.root_path.to_str().unwrap(), "--prefix", &config.prefix, "--timeout", "20"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("starting python");
    // Tick like the daemon loop does, so the late subscriber is connected and gets history.
    let deadline = Instant::now() + Duration::from_secs(60);
    while child.try_wait().unwrap().is_none() {
        assert!(Instant::now() < deadline, "python reader hung");
        publisher.tick().unwrap();
        std::thread::sleep(Duration::from_millis(5));
    }
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "read_model.py failed: {}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap()
}

/// docs/io.md: a model that learnt backlash or compliance is published with the flag
/// EXTENDED, and a controller must then not predict from the snapshot's joints. The
/// snapshots here are the daemon's own (`daemon::snapshot`) of the Nico arm's model, as is
/// and with backlash; read_model.py decodes the bit by the documented constant.
#[test]
fn a_python_controller_sees_that_a_published_model_is_extended() {
    use calib::model::Model;
    use calib::pipeline::Calibration;
    use daemon::versioned::Versioned;
    let python = python();
    let rig = sim::sampling::Rig::nico_stereo(sim::sampling::Noise::realistic());
    let versioned = |backlash: Vec<f64>| {
        let mut chain = rig.robot.chain.clone();
        chain.backlash = backlash;
        let model = Model { chain, cameras: rig.cameras.clone() };
        let pinned = vec![false; model.dim()];
        let calibration = Calibration { model, stages: Vec::new(), covariance: None, pinned };
        Versioned { calibration, stages: Vec::new(), version: 3, parent: 2, fitted: None }
    };
    for (backlash, extended) in [(Vec::new(), false), (vec![0.005; 4], true)] {
        let config = isolated_ipc(if extended { "pyext" } else { "pygeo" });
        let snapshot = daemon::snapshot::snapshot(&versioned(backlash), 1).unwrap();
        let v = read_published(&python, &config, &snapshot);
        assert_eq!(v["model_version"], 3);
        assert_eq!(v["extended"], extended, "{v}");
        assert_eq!(v["flags"].as_u64().unwrap() & u64::from(model_flags::EXTENDED) != 0, extended);
        let left = discard_isolated(&config);
        assert!(left.is_empty(), "left behind: {left:?}");
    }
}

/// The end-effector at (q0 + q1, q0 − q1, 7) mm, model version 5.
struct Plane;

impl Predictor for Plane {
    fn model_version(&self) -> u64 {
        5
    }
    fn joints(&self) -> usize {
        2
    }
    fn predict(&mut self, q: &[f64]) -> PredictionReply {
        let mut r = PredictionReply::status_only(0, 5, PredictionStatus::Ok);
        r.xyz_mm = [q[0] + q[1], q[0] - q[1], 7.0];
        r
    }
}

#[test]
fn a_python_controller_gets_predictions_with_the_documented_events() {
    let python = python();
    let config = isolated_ipc("py-predict");
    {
        let _service =
            PredictionService::spawn(&config, "daemon", Box::new(Plane), Default::default()).unwrap();
        let out = Command::new(&python)
            .arg(workspace().join("shm-types/python/predict.py"))
            .args(["--root", config.root_path.to_str().unwrap(), "--prefix", &config.prefix])
            .args(["--timeout", "20", "--", "1.5", "0.25"])
            .output()
            .expect("starting python");
        assert!(out.status.success(), "predict.py failed: {}", String::from_utf8_lossy(&out.stderr));
        let v: Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(v["format_version"], FORMAT_VERSION);
        assert_eq!(v["status"], PredictionStatus::Ok as u32);
        assert_eq!((v["request_id"].as_u64(), v["model_version"].as_u64()), (Some(1), Some(5)));
        assert_eq!(v["xyz_mm"], serde_json::json!([1.75, 1.25, 7.0]));
    }
    let left = discard_isolated(&config);
    assert!(left.is_empty(), "left behind: {left:?}");
}

/// Runs shm-types/python/tool.py against `config` with `args`; its JSON output.
fn run_tool_py(python: &std::path::Path, config: &IpcConfig, args: &[&str]) -> Value {
    let out = Command::new(python)
        .arg(workspace().join("shm-types/python/tool.py"))
        .args(["--root", config.root_path.to_str().unwrap(), "--prefix", &config.prefix])
        .args(["--timeout", "20"])
        .args(args)
        .output()
        .expect("starting python");
    assert!(out.status.success(), "tool.py {args:?} failed: {}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap()
}

/// Sets the flag when dropped, so the server thread stops even when an assertion fails.
struct StopOnDrop<'a>(&'a AtomicBool);

impl Drop for StopOnDrop<'_> {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Relaxed);
    }
}

#[test]
fn a_python_controller_reports_its_tool_with_the_documented_events() {
    let python = python();
    let config = isolated_ipc("py-tool");
    // What reached the server's handler: (expected version, mass).
    let received = Mutex::new(Vec::<(u64, f64)>::new());
    let stop = AtomicBool::new(false);
    std::thread::scope(|s| {
        let _stop = StopOnDrop(&stop);
        let (ready, is_ready) = mpsc::channel();
        // The daemon's loop, answering every 5 ms; the ports are created on the thread that
        // uses them.
        let (config, received, stop) = (&config, &received, &stop);
        s.spawn(move || {
            let node = IpcNode::new(config, "daemon").unwrap();
            let server = ToolServer::new(&node).unwrap();
            ready.send(()).unwrap();
            while !stop.load(Ordering::Relaxed) {
                server
                    .serve_pending(|expected, mass| {
                        received.lock().unwrap().push((expected, mass));
                        if (expected, mass) == (7, 0.4) {
                            (ToolStatus::Ok, 8)
                        } else {
                            (ToolStatus::VersionMismatch, 7)
                        }
                    })
                    .unwrap();
                std::thread::sleep(Duration::from_millis(5));
            }
        });
        is_ready.recv().expect("the tool server did not start");

        let v = run_tool_py(&python, config, &["--expect", "7", "0.4"]);
        assert_eq!(v["format_version"], FORMAT_VERSION);
        assert_eq!(v["status"], ToolStatus::Ok as u32);
        assert_eq!(v["status_name"], "TOOL_OK");
        assert_eq!((v["request_id"].as_u64(), v["active_model_version"].as_u64()), (Some(1), Some(8)));
        assert_eq!(*received.lock().unwrap(), [(7, 0.4)]);

        // Refused by the server itself: the handler never sees it.
        let v = run_tool_py(&python, config, &["--expect", "7", "--", "-1"]);
        assert_eq!(v["format_version"], FORMAT_VERSION);
        assert_eq!(v["status"], ToolStatus::InvalidMass as u32);
        assert_eq!(v["status_name"], "TOOL_INVALID_MASS");
        assert_eq!((v["request_id"].as_u64(), v["active_model_version"].as_u64()), (Some(1), Some(0)));
        assert_eq!(*received.lock().unwrap(), [(7, 0.4)]);
    });
    let left = discard_isolated(&config);
    assert!(left.is_empty(), "left behind: {left:?}");
}
