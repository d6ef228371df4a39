//! ecoselfd end to end on a real kernel CAN stack (feature `vcan`; vm/run-tests.sh runs it in
//! the test VM): the service (`daemon::service::run`) in a thread with its real drivers, the
//! synthetic publishers playing the simulated Nico arm (`sim::publish::RobotScenario`: CPA
//! arcs, random poses, a 100 mm tool grip) as ODrive frames onto a vcan interface at 1 kHz and
//! as stereo detections over iceoryx2 at 60 Hz, in real time. Another process's view (the
//! model and status services) must show a first model calibrated from scratch, the interface
//! going down and up counted with sampling resuming, and an adapted model after the grip.

use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use calib::formats::json::write_cameras;
use daemon::config::Config;
use daemon::service::{run, Startup};
use drivers::clock::monotonic_ns;
use drivers::ipc::{IpcNode, LatestSubscriber, ModelWatcher};
use drivers::mock::{discard_isolated, isolated_ipc};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use shm_types::{service_names, DaemonStatus, ModelSnapshot};
use sim::publish::{CanPublisher, DetectionStream, Protocol, RobotScenario, Schedule, Timing};
use sim::robots::{nico_arm, tool_offset};
use sim::sampling::{Noise, Rig, Visibility};

const IFACE: &str = "vcand0";

fn ip(args: &str) {
    let args: Vec<&str> = args.split_whitespace().collect();
    let ok = Command::new("ip").args(&args).status().map(|s| s.success()).unwrap_or(false);
    assert!(ok, "ip {args:?} failed");
}

/// Polls `f` every 50 ms until it yields or `timeout` passes.
fn wait_for<T>(timeout: Duration, mut f: impl FnMut() -> Option<T>) -> Option<T> {
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        if let Some(v) = f() {
            return Some(v);
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    None
}

#[test]
fn calibrates_from_scratch_survives_the_bus_going_down_and_adapts_to_a_tool() {
    // The daemon's transitions on the VM console, for when it fails there.
    tracing_subscriber::fmt().with_env_filter("daemon=info").with_test_writer().init();
    let _ = Command::new("ip").args(["link", "del", IFACE]).stderr(std::process::Stdio::null()).status();
    ip(&format!("link add dev {IFACE} type vcan"));
    ip(&format!("link set {IFACE} up"));
    let dir = std::env::temp_dir().join(format!("ecoself-daemon-vcan-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let ipc = isolated_ipc("dvcan");

    let rig = Rig {
        robot: nico_arm(),
        cameras: sim::cameras::stereo_rig(),
        noise: Noise::realistic(),
        visibility: Visibility::AllCameras,
    };
    // Calibrate the cameras before the scenario's clock starts: under the VM's emulated CPU
    // the bundle adjustment takes seconds.
    let cameras =
        sim::cameras::chessboard_calibration(&rig.cameras, &mut ChaCha8Rng::seed_from_u64(6)).cameras;
    let start = monotonic_ns() + 1_000_000_000;
    let (scenario, grip) = RobotScenario::grip_protocol(&rig, 5, 15, 100, 80, tool_offset(100.0), start);
    // Longer rests and a wider speed window than the mock tests': under the VM's emulated CPU
    // the CAN publisher's frames reach the socket (and get their receive stamp) up to tens of
    // ms late, so near a move the readings at a capture time would be of the pose before it.
    let scenario = Arc::new(scenario.with_timing(Timing { rest_ns: 120_000_000, move_ns: 40_000_000 }));
    std::fs::write(dir.join("cameras.json"), write_cameras(&cameras)).unwrap();
    let text = format!(
        "state_dir = {:?}\ncameras_file = {:?}\n[alignment]\nspeed_window_ns = 60000000\n[calibration]\narc_samples = 10\nrandom_samples = 40\n[ipc]\nroot_path = {:?}\nprefix = {:?}\n[can]\ninterface = \"{IFACE}\"\n[[can.joints]]\nprotocol = \"odrive\"\nnode_id = 1\n",
        dir.join("state"), dir.join("cameras.json"), ipc.root_path, ipc.prefix
    );
    let mut config = Config::parse(&text, std::path::Path::new("vcan.toml")).unwrap();
    config.can = Protocol::Odrive.config(IFACE, 4);
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    let service = std::thread::spawn(move || run(Startup { config, cameras, nominal: None }, &flag));

    // The publishers, in real time from `start` to the scenario's end.
    let ticks = |hz: f64| Some(((scenario.end_ns() - monotonic_ns()) as f64 * 1e-9 * hz) as u64);
    let (s1, s2) = (scenario.clone(), scenario.clone());
    let (can_ticks, det_ticks) = (ticks(1000.0), ticks(60.0));
    let can = std::thread::spawn(move || {
        let p = CanPublisher::new(&Protocol::Odrive.config(IFACE, 4)).unwrap();
        // Sends fail while the interface is down; the publisher carries on, as a drive would.
        let mut schedule = Schedule::new(1000.0, can_ticks);
        let mut q = vec![0.0; 4];
        while let Some(t) = schedule.wait() {
            sim::publish::Scenario::joints_at(&*s1, t, &mut q);
            let _ = p.publish(&q);
        }
    });
    let det_ipc = ipc.clone();
    let det = std::thread::spawn(move || {
        let node = IpcNode::new(&det_ipc, "sim-cameras").unwrap();
        DetectionStream::new(&node, 2).unwrap().play(&*s2, Schedule::new(60.0, det_ticks), 0).unwrap()
    });

    let node = IpcNode::new(&ipc, "observer").unwrap();
    let models = ModelWatcher::new(&node).unwrap();
    let status = LatestSubscriber::<DaemonStatus>::new(&node, service_names::STATUS).unwrap();
    let mut latest_status = None;
    let model = |min: u64| {
        let m: Option<ModelSnapshot> = models.latest().unwrap();
        m.filter(|m| m.model_version >= min)
    };
    let grip_ns = scenario.arrival_ns(grip);
    let v1 = wait_for(Duration::from_nanos(grip_ns - monotonic_ns()), || model(1))
        .expect("calibrated from scratch before the grip");
    assert_eq!((v1.model_version, v1.parent_version, v1.n_joints, v1.n_cameras), (1, 0, 4, 2));
    // RMS over all fitted pixels, the simulated 1 % gross outliers (up to 25 px) included; a
    // wrong model is off by tens of pixels.
    assert!(v1.fit.rms_px < 5.0, "model 1 fits to {} px", v1.fit.rms_px);

    // The bus goes down and comes back; the daemon counts it and samples again.
    let before = wait_for(Duration::from_secs(2), || status.latest().unwrap()).expect("status");
    ip(&format!("link set {IFACE} down"));
    std::thread::sleep(Duration::from_millis(500));
    ip(&format!("link set {IFACE} up"));
    let after = wait_for(Duration::from_secs(10), || {
        latest_status = status.latest().unwrap().or(latest_status);
        latest_status.filter(|s| {
            s.inputs.can_interruptions > before.inputs.can_interruptions
                && s.samples_total > before.samples_total + 10
        })
    });
    assert!(
        after.is_some(),
        "interruption counted and sampling resumed: before {before:?}, now {latest_status:?}"
    );

    let remaining =
        Duration::from_nanos(scenario.end_ns().saturating_sub(monotonic_ns())) + Duration::from_secs(5);
    let v2 = wait_for(remaining, || model(2)).expect("adapted to the tool");
    assert_eq!(v2.parent_version, 1);
    let moved: f64 = v2.tool_mm.iter().zip(&v1.tool_mm).map(|(a, b)| (a - b).powi(2)).sum::<f64>().sqrt();
    assert!(moved > 50.0, "the tool point moved by {moved:.1} mm");

    can.join().unwrap();
    assert!(det.join().unwrap() > 0);
    stop.store(true, Ordering::Relaxed);
    service.join().unwrap().unwrap();
    let c = status.latest().unwrap().or(latest_status).unwrap().inputs;
    println!(
        "can decoded {}, interruptions {}, detections accepted {}",
        c.can_decoded, c.can_interruptions, c.det_accepted
    );
    drop((models, status, node));
    assert_eq!(discard_isolated(&ipc), Vec::<String>::new());
    let _ = Command::new("ip").args(["link", "del", IFACE]).status();
    std::fs::remove_dir_all(&dir).unwrap();
}
