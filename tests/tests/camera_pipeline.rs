//! The reference camera pipeline (examples/camera_pipeline, Python + OpenCV ArUco) on videos
//! this test renders: the simulated Nico arm's grip scenario, the end-effector marker drawn
//! at its projected pose in each camera of the stereo rig (tests/python/render_marker_video.py:
//! homography warp of the marker image, blur, noise), one video per camera, played by one
//! pipeline process per camera into the daemon's own detection input. The detections must be
//! within 0.3 px RMS of the true projection of the marker centre, stamped at the frames'
//! times; frames without the marker are counted, not published; a marker id outside the
//! dictionary is refused.
//!
//! With `ECOSELF_PIPELINE_RECORDING=FILE` the received payloads are also written to FILE
//! (`sim::publish::Recording`): the daemon's end-to-end test in the VM calibrates from them.

mod support;

use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use calib::camera::Camera;
use drivers::clock::monotonic_ns;
use drivers::ipc::{DetectionSubscriber, DetectionValidator, ImageSize, IpcConfig, IpcNode};
use drivers::mock::{discard_isolated, isolated_ipc};
use nalgebra::{Point2, Rotation3, Unit, Vector3};
use serde_json::{json, Value};
use shm_types::CameraDetections;
use sim::publish::{NicoGrip, Recording, Scenario};
use support::{python, workspace};

const FPS: f64 = 60.0;
const DICTIONARY: &str = "DICT_4X4_50";
const MARKER_ID: u32 = 7;
/// Side of the marker's black square, mm.
const MARKER_MM: f64 = 30.0;
/// Every this many frames the marker is hidden (an occlusion) for one frame.
const HIDDEN_EVERY: usize = 97;

/// The scenario the videos show: CPA arcs and random poses, no tool; `start_ns` is set when
/// the pipelines start.
fn grip() -> NicoGrip {
    NicoGrip {
        seed: 5,
        per_joint: 15,
        random: 50,
        tool_poses: 0,
        tool_mm: 100.0,
        knock_deg: 0.0,
        tool_kg: 0.0,
        rest_ms: 100,
        move_ms: 40,
        start_ns: 0,
    }
}

/// Frame `k`'s time after the scenario's start, ns (the pipeline's stamp rule for files).
fn frame_offset_ns(k: usize) -> u64 {
    (k as f64 * 1e9 / FPS).round() as u64
}

/// The marker's four outer corners in the world (ArUco order: the marker image's top-left,
/// top-right, bottom-right, bottom-left), centred on the end-effector point `e`. It faces
/// the rig (`towards`), tilted 20° from it and rolled in its plane by `roll`, so the views are
/// oblique and the marker turns with the wrist.
fn marker_corners(e: &Vector3<f64>, towards: &Vector3<f64>, roll: f64) -> [Vector3<f64>; 4] {
    let n = (towards - e).normalize();
    let a = n.cross(&Vector3::y()).normalize();
    let b = a.cross(&n);
    let (a, b) = (a * roll.cos() + b * roll.sin(), b * roll.cos() - a * roll.sin());
    let b = Rotation3::from_axis_angle(&Unit::new_normalize(a), 20f64.to_radians()) * b;
    let h = MARKER_MM / 2.0;
    [e - a * h - b * h, e + a * h - b * h, e + a * h + b * h, e - a * h + b * h]
}

/// One frame of one camera as drawn.
#[derive(Clone, Copy)]
struct Frame {
    /// The marker's corners in the image; `None` when it is hidden.
    corners: Option<[Point2<f64>; 4]>,
    /// The true projection of the marker centre.
    truth: Point2<f64>,
    /// How far the marker's nearest corner is inside the image, px (negative: beyond it).
    inside_px: f64,
}

/// A marker whose nearest corner is this close to the image border may or may not be found
/// (ArUco refuses candidates with a corner within 3 px of it, judged before sub-pixel
/// refinement); one with a corner beyond the image's edge (−0.5 px) cannot be, one further
/// in than 5 px must be.
const BORDER_PX: (f64, f64) = (-0.5, 5.0);

impl Frame {
    fn must_be_found(&self) -> bool {
        self.corners.is_some() && self.inside_px > BORDER_PX.1
    }

    fn may_be_found(&self) -> bool {
        self.corners.is_some() && self.inside_px >= BORDER_PX.0
    }
}

/// Per camera, every frame of the scenario.
fn views(cameras: &[Camera]) -> Vec<Vec<Frame>> {
    let (scenario, _) = grip().scenario();
    let rig = NicoGrip::rig();
    let towards = cameras.iter().map(Camera::centre).sum::<Vector3<f64>>() / cameras.len() as f64;
    let frames = (scenario.end_ns() as f64 * FPS * 1e-9).floor() as usize;
    let mut q = vec![0.0; scenario.joints()];
    let mut out = vec![Vec::with_capacity(frames); cameras.len()];
    for k in 0..frames {
        scenario.joints_at(frame_offset_ns(k), &mut q);
        let e = rig.robot.chain.end_effector(&q);
        let corners = marker_corners(&e, &towards, q[3]);
        for (cam, view) in cameras.iter().zip(out.iter_mut()) {
            let c = corners.map(|x| cam.project(&x).expect("marker in front of the camera"));
            let (w, h) = (f64::from(cam.width) - 1.0, f64::from(cam.height) - 1.0);
            let inside_px =
                c.iter().map(|p| p.x.min(p.y).min(w - p.x).min(h - p.y)).fold(f64::INFINITY, f64::min);
            let hidden = k % HIDDEN_EVERY == HIDDEN_EVERY / 2;
            view.push(Frame { corners: (!hidden).then_some(c), truth: cam.project(&e).unwrap(), inside_px });
        }
    }
    out
}

fn render(view: &[Frame], cam: &Camera, video: &Path, seed: u64) -> Child {
    let frames: Vec<Value> = view
        .iter()
        .map(|f| match f.corners {
            Some(c) => json!(c.iter().map(|p| [p.x, p.y]).collect::<Vec<_>>()),
            None => Value::Null,
        })
        .collect();
    let request = json!({
        "fps": FPS, "width": cam.width, "height": cam.height, "dictionary": DICTIONARY,
        "marker_id": MARKER_ID, "blur_px": 0.8, "noise_grey": 3.0, "seed": seed, "frames": frames,
    });
    let path = video.with_extension("json");
    std::fs::write(&path, request.to_string()).unwrap();
    Command::new(python())
        .arg(workspace().join("tests/python/render_marker_video.py"))
        .args([&path, video])
        .spawn()
        .expect("starting python")
}

/// `python -m ecoself_camera_pipeline ARGS` as README.md runs it.
fn pipeline(ipc: &IpcConfig, args: &[&str]) -> Command {
    let path = format!(
        "{}:{}",
        workspace().join("examples/camera_pipeline").display(),
        workspace().join("shm-types/python").display()
    );
    let mut c = Command::new(python());
    c.env("PYTHONPATH", path)
        .args(["-m", "ecoself_camera_pipeline", "--dictionary", DICTIONARY, "--report-s", "2"])
        .args(["--iox-root", ipc.root_path.to_str().unwrap(), "--iox-prefix", &ipc.prefix])
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    c
}

fn summary(out: &Output) -> Value {
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "pipeline failed: {stderr}");
    eprint!("{stderr}");
    serde_json::from_str(stdout.lines().last().unwrap_or_default())
        .unwrap_or_else(|e| panic!("summary {stdout:?}: {e}"))
}

#[test]
fn the_pipeline_finds_the_rendered_marker_within_0_3_px_and_counts_the_frames_without_it() {
    // The interpreter first, so a missing one fails before any iceoryx2 resource exists.
    python();
    let cameras = NicoGrip::rig().cameras;
    let views = views(&cameras);
    let dir = std::env::temp_dir().join(format!("ecoself-camera-pipeline-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let videos: Vec<_> = (0..cameras.len()).map(|c| dir.join(format!("camera{c}.mkv"))).collect();
    let mut renders: Vec<Child> =
        cameras.iter().enumerate().map(|(c, cam)| render(&views[c], cam, &videos[c], c as u64 + 1)).collect();
    for r in &mut renders {
        assert!(r.wait().unwrap().success(), "rendering failed");
    }

    let ipc = isolated_ipc("campipe");
    let mut received: Vec<CameraDetections> = Vec::new();
    let start_ns;
    let outputs: Vec<Output>;
    {
        let node = IpcNode::new(&ipc, "daemon").unwrap();
        let sizes: Vec<_> = cameras.iter().map(|c| ImageSize { width: c.width, height: c.height }).collect();
        let mut input = DetectionSubscriber::new(&node, DetectionValidator::new(&sizes, 20_000_000)).unwrap();

        // A marker id outside the dictionary is refused before anything is opened.
        let bad = pipeline(
            &ipc,
            &["--video", videos[0].to_str().unwrap(), "--camera-id", "0", "--marker-id", "50"],
        )
        .output()
        .unwrap();
        let stderr = String::from_utf8_lossy(&bad.stderr);
        assert_eq!(bad.status.code(), Some(2), "{stderr}");
        assert!(stderr.contains("--marker-id 50: not in DICT_4X4_50 (ids 0..49)"), "{stderr}");

        // Both cameras' frame 0 at the same instant, far enough ahead for Python to start.
        start_ns = monotonic_ns() + 3_000_000_000;
        let start = start_ns.to_string();
        let mut children: Vec<Child> = videos
            .iter()
            .enumerate()
            .map(|(c, v)| {
                let (c, id) = (c.to_string(), MARKER_ID.to_string());
                pipeline(
                    &ipc,
                    &[
                        "--video",
                        v.to_str().unwrap(),
                        "--camera-id",
                        &c,
                        "--marker-id",
                        &id,
                        "--start-ns",
                        &start,
                    ],
                )
                .spawn()
                .unwrap()
            })
            .collect();
        let deadline = Instant::now() + Duration::from_secs(300);
        while children.iter_mut().any(|c| c.try_wait().unwrap().is_none()) {
            assert!(Instant::now() < deadline, "pipelines hung");
            input.poll(&mut received).unwrap();
            std::thread::sleep(Duration::from_millis(1));
        }
        outputs = children.into_iter().map(|c| c.wait_with_output().unwrap()).collect();
        input.poll(&mut received).unwrap();
        let counters = input.counters();
        assert_eq!(
            counters.det_accepted,
            received.len() as u64,
            "every frame valid: {:?}",
            input.last_rejection()
        );
    }
    assert_eq!(discard_isolated(&ipc), Vec::<String>::new());
    std::fs::remove_dir_all(&dir).unwrap();

    for (c, out) in outputs.iter().enumerate() {
        let s = summary(out);
        let view = &views[c];
        let hidden = view.iter().filter(|f| f.corners.is_none()).count();
        let must = view.iter().filter(|f| f.must_be_found()).count();
        let may = view.iter().filter(|f| f.may_be_found()).count();
        let published = s["published"].as_u64().unwrap() as usize;
        assert_eq!((&s["camera_id"], &s["frames"]), (&json!(c), &json!(view.len())), "camera {c}: {s}");
        assert!(s["seconds"].as_f64().unwrap() > 0.0 && s["rate_hz"].as_f64().unwrap() > 0.0, "{s}");
        assert!(
            (must..=may).contains(&published),
            "camera {c}: {must}..={may} frames have the marker in view: {s}"
        );
        assert_eq!(s["without_marker"], view.len() - published, "camera {c}: {s}");

        let mine: BTreeMap<u64, &CameraDetections> =
            received.iter().filter(|d| d.camera_id == c as u32).map(|d| (d.frame_seq, d)).collect();
        assert_eq!(mine.len(), published, "camera {c}: every published frame received once");
        for (k, f) in view.iter().enumerate() {
            assert!(
                !f.must_be_found() || mine.contains_key(&(k as u64)),
                "camera {c} frame {k}: marker not found"
            );
        }
        let (mut sq, mut worst) = (0.0, 0.0f64);
        for (&k, d) in &mine {
            let f = &view[k as usize];
            assert!(
                f.may_be_found(),
                "camera {c} frame {k}: published, but no marker in view ({} px)",
                f.inside_px
            );
            let truth = f.truth;
            assert_eq!(
                d.capture_time_ns,
                start_ns + frame_offset_ns(k as usize),
                "camera {c} frame {k}: stamp"
            );
            let m = d.markers().unwrap();
            assert_eq!((m.len(), m[0].id), (1, MARKER_ID));
            let e = ((m[0].u - truth.x).powi(2) + (m[0].v - truth.y).powi(2)).sqrt();
            sq += e * e;
            worst = worst.max(e);
        }
        let rms = (sq / mine.len() as f64).sqrt();
        println!(
            "camera {c}: {} frames, {hidden} with the marker hidden, {} near or beyond the border, {published} found; centre error RMS {rms:.3} px, max {worst:.3} px, {} frames/s",
            view.len(),
            view.len() - hidden - must,
            s["rate_hz"]
        );
        assert!(rms <= 0.3, "camera {c}: centre RMS {rms:.3} px");
    }

    if let Some(path) = std::env::var_os("ECOSELF_PIPELINE_RECORDING") {
        received.sort_by_key(|d| (d.capture_time_ns, d.camera_id));
        let recording = Recording { grip: NicoGrip { start_ns, ..grip() }, frames: received };
        let tmp = Path::new(&path).with_extension("tmp");
        std::fs::write(&tmp, recording.to_bytes()).unwrap();
        std::fs::rename(&tmp, &path).unwrap();
        println!("recorded {} frames to {}", recording.frames.len(), Path::new(&path).display());
    }
}
