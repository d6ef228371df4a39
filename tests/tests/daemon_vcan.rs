//! ecoselfd end to end on a real kernel CAN stack (feature `vcan`; vm/run-tests.sh runs it in
//! the test VM, one test at a time): the service (`daemon::service::run`) in a thread with its
//! real drivers; the simulated Nico arm played as ODrive frames onto a vcan interface at
//! 1 kHz (a thread of this test) and as stereo detections over iceoryx2 (the
//! `ecoself-sim-detections` process, killed and restarted like a crashing camera pipeline),
//! in real time. What another process sees (model, status, the state directory) must meet the
//! issue's numbers: from scratch within 1.2× of the oracle on the daemon's own samples, the
//! grip alarmed within the CUSUM's delay of 5 poses and adapted on at most 30 samples, the
//! adapted model within 1.2× of the oracle, and 10,000 samples of an unchanged robot without
//! a false alarm; while the bus goes down and up, the camera process dies and returns, and a
//! flood of malformed detections is counted. On the sagging arm, told a heavy tool's mass at
//! the grip, the adaptation from at most 10 poses within 1.2× of the oracle.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use calib::camera::Camera;
use calib::drift::CusumConfig;
use calib::formats::json::{write_cameras, ModelFile};
use calib::model::Model;
use calib::pipeline::{self, CameraPrior, Options};
use calib::samples::Sample;
use daemon::buffer::Entry;
use daemon::config::Config;
use daemon::persist::StateDir;
use daemon::service::{run, ServiceError, Startup};
use drivers::clock::monotonic_ns;
use drivers::ipc::{DetectionPublisher, IpcConfig, IpcNode, LatestSubscriber, ModelWatcher, ToolClient};
use drivers::mock::{discard_isolated, isolated_ipc};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use shm_types::{
    service_names, CalibrationNeeds, CameraDetections, DaemonState, DaemonStatus, Marker, ModelSnapshot,
    NextPose, ToolRequest, ToolStatus,
};
use sim::experiments::{oracle_full_prior, Errors, HeavyTool, HEAVY_TOOL_KG, HEAVY_TOOL_POSES};
use sim::publish::{
    CanPublisher, DetectionStream, NicoGrip, Protocol, Recording, RobotScenario, Schedule, Timing,
};
use sim::sampling::Rig;

const JOINTS: usize = 4;

fn ip(args: &str) {
    let args: Vec<&str> = args.split_whitespace().collect();
    let ok = Command::new("ip").args(&args).status().map(|s| s.success()).unwrap_or(false);
    assert!(ok, "ip {args:?} failed");
}

/// Polls `f` every 20 ms until it yields or `timeout` passes.
fn wait_for<T>(timeout: Duration, f: impl FnMut() -> Option<T>) -> Option<T> {
    poll_every(Duration::from_millis(20), timeout, f)
}

/// Polls `f` every `period` until it yields or `timeout` passes.
fn poll_every<T>(period: Duration, timeout: Duration, mut f: impl FnMut() -> Option<T>) -> Option<T> {
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        if let Some(v) = f() {
            return Some(v);
        }
        std::thread::sleep(period);
    }
    None
}

/// Polls `f` on the state directory's buffer (`buffer.json`, up to 2000 samples) every
/// 250 ms, not 20: each poll parses it all in this debug build on an emulated CPU the daemon
/// shares (with the buffer written every 5 samples and polled every 20 ms, two runs of
/// 2026-12-20 had the daemon 8 s and over 10 s behind its cameras at the grip; written
/// every 25 and polled every 250 ms, the next kept up).
fn wait_for_buffer<T>(timeout: Duration, f: impl FnMut() -> Option<T>) -> Option<T> {
    poll_every(Duration::from_millis(250), timeout, f)
}

/// A vcan interface, a state directory and an iceoryx2 placement of one test, and the service
/// running on them.
struct Bench {
    iface: &'static str,
    joints: usize,
    dir: PathBuf,
    ipc: IpcConfig,
    stop: Arc<AtomicBool>,
    /// Cleared to stop the CAN publisher before its scenario ends.
    playing: Arc<AtomicBool>,
    service: Option<JoinHandle<Result<(), ServiceError>>>,
}

impl Bench {
    /// Creates `iface` and starts the service with `extra` configuration sections.
    fn start(iface: &'static str, cameras: &[Camera], nominal: Option<ModelFile>, extra: &str) -> Bench {
        Bench::start_with(iface, JOINTS, cameras, nominal, extra)
    }

    /// [`Bench::start`] for an arm of `joints` joints.
    fn start_with(
        iface: &'static str,
        joints: usize,
        cameras: &[Camera],
        nominal: Option<ModelFile>,
        extra: &str,
    ) -> Bench {
        let _ = Command::new("ip").args(["link", "del", iface]).stderr(Stdio::null()).status();
        ip(&format!("link add dev {iface} type vcan"));
        ip(&format!("link set {iface} up"));
        let dir = std::env::temp_dir().join(format!("ecoself-daemon-{iface}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let ipc = isolated_ipc(iface);
        std::fs::write(dir.join("cameras.json"), write_cameras(cameras)).unwrap();
        let nodes: String =
            (1..=joints).map(|n| format!("[[can.joints]]\nprotocol = \"odrive\"\nnode_id = {n}\n")).collect();
        // Under the VM's emulated CPU the CAN publisher's frames reach the socket (and get
        // their receive stamp) up to tens of ms late, so the speed window is wider than the
        // default 20 ms: near a move the readings at a capture time would be of the pose
        // before it.
        let text = format!(
            "state_dir = {:?}\ncameras_file = {:?}\n[alignment]\nspeed_window_ns = 60000000\n[ipc]\nroot_path = {:?}\nprefix = {:?}\n[can]\ninterface = \"{iface}\"\n{nodes}{extra}\n",
            dir.join("state"), dir.join("cameras.json"), ipc.root_path, ipc.prefix
        );
        // Also as a file, for the processes beside the daemon (`ecoself record`).
        std::fs::write(dir.join("ecoselfd.toml"), &text).unwrap();
        let mut config = Config::parse(&text, Path::new("vcan.toml")).unwrap();
        // The publisher's preset layout, the same joints as above.
        config.can = Protocol::Odrive.config(iface, joints);
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let cameras = cameras.to_vec();
        let service = Some(std::thread::spawn(move || run(Startup { config, cameras, nominal }, &flag)));
        Bench { iface, joints, dir, ipc, stop, playing: Arc::new(AtomicBool::new(true)), service }
    }

    /// Plays `scenario`'s joints onto the interface at 1 kHz until its end or [`Bench::stop`];
    /// the thread returns the number of frames sent.
    fn play_can(&self, scenario: Arc<RobotScenario>) -> JoinHandle<u64> {
        self.play_can_at(scenario, 1000.0)
    }

    /// Plays `grip` from 5 s from now (the camera process takes a second or two to publish
    /// under the emulated CPU, and the arm rests at home for only 100 ms): CAN at `rate_hz`
    /// and the camera process. Returns the scenario, its first pose with the tool, the CAN
    /// publisher and the camera process.
    fn play(&self, grip: &mut NicoGrip, rate_hz: f64) -> (Arc<RobotScenario>, usize, JoinHandle<u64>, Child) {
        grip.start_ns = monotonic_ns() + 5_000_000_000;
        let (scenario, grip_pose) = grip.scenario();
        let scenario = Arc::new(scenario);
        let can = self.play_can_at(scenario.clone(), rate_hz);
        (scenario, grip_pose, can, cameras_process(grip, &self.ipc))
    }

    /// [`Bench::play_can`] at `rate_hz` frames per joint per second.
    fn play_can_at(&self, scenario: Arc<RobotScenario>, rate_hz: f64) -> JoinHandle<u64> {
        let ticks = (scenario.end_ns().saturating_sub(monotonic_ns()) as f64 * 1e-9 * rate_hz) as u64;
        self.play_can_for(scenario, rate_hz, Some(ticks))
    }

    /// Plays any scenario's joints at `rate_hz` for `ticks` (`None`: until [`Bench::stop`]).
    fn play_can_for(
        &self,
        scenario: Arc<dyn sim::publish::Scenario>,
        rate_hz: f64,
        ticks: Option<u64>,
    ) -> JoinHandle<u64> {
        let (iface, joints, playing) = (self.iface, self.joints, self.playing.clone());
        std::thread::spawn(move || {
            let p = CanPublisher::new(&Protocol::Odrive.config(iface, joints)).unwrap();
            let mut schedule = Schedule::new(rate_hz, ticks);
            let mut q = vec![0.0; joints];
            let mut sent = 0;
            while let (Some(t), true) = (schedule.wait(), playing.load(Ordering::Relaxed)) {
                sim::publish::Scenario::joints_at(&*scenario, sim::publish::sending_time_ns(t), &mut q);
                // Sends fail while the interface is down; the publisher carries on, as a
                // drive would.
                sent += p.publish(&q).unwrap_or(0) as u64;
            }
            sent
        })
    }

    fn state(&self) -> StateDir {
        StateDir::open(&self.dir.join("state")).unwrap()
    }

    /// The buffered samples on disk, once they include one captured at or after `time_ns`
    /// (the buffer is written every `buffer.persist_every` samples).
    fn buffer_reaching(&self, time_ns: u64) -> Vec<Entry> {
        wait_for_buffer(Duration::from_secs(10), || {
            let entries = self.state().load().buffer?.0;
            entries.last().is_some_and(|e| e.time_ns >= time_ns).then_some(entries)
        })
        .unwrap_or_else(|| panic!("buffer.json reaches {time_ns} within 10 s"))
    }

    /// Stops the CAN publisher (joined by `can`) and the service, and removes everything.
    fn stop(self, can: JoinHandle<u64>) {
        self.playing.store(false, Ordering::Relaxed);
        can.join().unwrap();
        self.shutdown();
    }

    /// Stops the service (the CAN publisher already stopped) and removes everything.
    fn shutdown(mut self) {
        self.stop.store(true, Ordering::Relaxed);
        self.service.take().unwrap().join().unwrap().unwrap();
        assert_eq!(discard_isolated(&self.ipc), Vec::<String>::new());
        let _ = Command::new("ip").args(["link", "del", self.iface]).status();
        std::fs::remove_dir_all(&self.dir).unwrap();
    }
}

/// A test that fails before [`Bench::stop`] still stops its publisher and service, so they do
/// not take the emulated CPU from the tests after it (the VM runs them one after another in
/// one process).
impl Drop for Bench {
    fn drop(&mut self) {
        self.playing.store(false, Ordering::Relaxed);
        self.stop.store(true, Ordering::Relaxed);
    }
}

/// The other process's view: the model and status services.
struct Observer {
    models: ModelWatcher,
    status: LatestSubscriber<DaemonStatus>,
    latest_status: Option<DaemonStatus>,
    latest_model: Option<ModelSnapshot>,
    _node: IpcNode,
}

impl Observer {
    fn new(ipc: &IpcConfig) -> Observer {
        let node = IpcNode::new(ipc, "observer").unwrap();
        Observer {
            models: ModelWatcher::new(&node).unwrap(),
            status: LatestSubscriber::new(&node, service_names::STATUS).unwrap(),
            latest_status: None,
            latest_model: None,
            _node: node,
        }
    }

    /// The newest status (waiting up to 2 s for the first).
    fn status(&mut self) -> DaemonStatus {
        self.status_within(Duration::from_secs(2))
    }

    /// Waits for the service's first status. Under the VM's emulated CPU the service takes
    /// seconds to start, so a scenario's clock starts only after it: an arm that left home
    /// before the service was up would leave the first calibration without a home sample.
    fn ready(&mut self) -> DaemonStatus {
        self.status_within(Duration::from_secs(60))
    }

    fn status_within(&mut self, timeout: Duration) -> DaemonStatus {
        let s = &self.status;
        let fresh = wait_for(timeout, || s.latest().unwrap().or(self.latest_status));
        self.latest_status = fresh;
        fresh.unwrap_or_else(|| panic!("a status within {timeout:?}"))
    }

    /// Waits up to `timeout` for a status satisfying `f`.
    fn status_until(
        &mut self,
        timeout: Duration,
        mut f: impl FnMut(&DaemonStatus) -> bool,
    ) -> Option<DaemonStatus> {
        let deadline = Instant::now() + timeout;
        loop {
            let s = self.status();
            if f(&s) {
                return Some(s);
            }
            if Instant::now() >= deadline {
                return None;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Waits up to `timeout` for model `version` or later.
    fn model(&mut self, version: u64, timeout: Duration) -> Option<ModelSnapshot> {
        let m = &self.models;
        let latest = &mut self.latest_model;
        wait_for(timeout, || {
            *latest = m.latest().unwrap().or(*latest);
            latest.filter(|m| m.model_version >= version)
        })
    }
}

/// The synthetic camera pipeline process, playing `grip` at 60 Hz onto `ipc`.
fn cameras_process(grip: &NicoGrip, ipc: &IpcConfig) -> Child {
    Command::new("ecoself-sim-detections")
        .args(["--cameras", "2", "--rate-hz", "60", "--latency-ms", "0"])
        .args(["--iox-root", ipc.root_path.to_str().unwrap(), "--iox-prefix", &ipc.prefix, "nico-grip"])
        .args(grip.to_args())
        .spawn()
        .expect("ecoself-sim-detections on PATH (vm/run-tests.sh --with)")
}

/// The configuration sections of a calibration from scratch on `grip`'s protocol (10 samples
/// an arc, 40 random), with its home pose configured as an integrator would (taking the first
/// sample's pose instead depends on the daemon being up before the arm leaves home), and
/// `extra` sections.
fn from_scratch(grip: &NicoGrip, extra: &str) -> String {
    from_scratch_on(grip, 40, extra)
}

/// [`from_scratch`] on `random` random samples; the `[calibration]` section comes last, so
/// lines after it are of that section.
fn from_scratch_on(grip: &NicoGrip, random: usize, extra: &str) -> String {
    let mut home = vec![0.0; JOINTS];
    sim::publish::Scenario::joints_at(&grip.scenario().0, grip.start_ns, &mut home);
    format!("{extra}\n[calibration]\narc_samples = 10\nrandom_samples = {random}\nhome_q = {home:?}")
}

/// Detections the daemon's validator refuses (unknown camera, NaN, wrong format version).
fn rejected(s: &DaemonStatus) -> u64 {
    s.inputs.det_malformed + s.inputs.det_non_finite + s.inputs.det_unknown_camera
}

/// Publishes `bursts` × 25 malformed detections from another process's node (an unknown
/// camera, a NaN, a wrong format version in turn), each burst waited for until the daemon
/// counted it: its subscriber holds `SUBSCRIBER_BUFFER` frames, and a burst larger than what
/// it drains in one stall of the emulated CPU would lose frames to iceoryx2's overflow,
/// unseen and so uncounted. A loop stalled for seconds publishes no status meanwhile, so
/// each burst is given 15 s.
fn publish_malformed(ipc: &IpcConfig, obs: &mut Observer, bursts: u64) {
    let before = rejected(&obs.status());
    let node = IpcNode::new(ipc, "bad-camera").unwrap();
    let publisher = DetectionPublisher::new(&node).unwrap();
    for burst in 0..bursts {
        for k in 0..25 {
            let i = burst * 25 + k;
            publisher.tick().unwrap();
            let mut bad = CameraDetections::new(if i % 3 == 0 { 7 } else { 1 }, i, monotonic_ns());
            bad.push(Marker::new(0, if i % 3 == 1 { f64::NAN } else { 100.0 }, 100.0));
            if i % 3 == 2 {
                bad.format_version = 99;
            }
            publisher.publish(&bad).unwrap();
        }
        let want = before + 25 * (burst + 1);
        let counted = obs.status_until(Duration::from_secs(15), |s| rejected(s) >= want);
        assert!(counted.is_some(), "burst {burst} counted: {:?}", obs.status().inputs);
    }
}

/// `ecoself record --config` beside the daemon, from the moment it says it is recording.
struct LiveRecorder(Child);

impl LiveRecorder {
    fn start(config: &Path, out: &Path) -> LiveRecorder {
        let mut child = Command::new("ecoself")
            .args(["record", "--config"])
            .arg(config)
            .arg("--out")
            .arg(out)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("ecoself on PATH (vm/run-tests.sh --with)");
        // Every frame must be recorded: the publishers start once the recorder is up.
        let mut ready = String::new();
        std::io::BufRead::read_line(&mut std::io::BufReader::new(child.stderr.as_mut().unwrap()), &mut ready)
            .unwrap();
        assert!(ready.contains("recording"), "{ready}");
        LiveRecorder(child)
    }

    /// Stops it as an operator would (SIGINT); its summary, after asserting it succeeded.
    fn stop(self) -> String {
        // SAFETY: signalling a child of this process.
        unsafe { libc::kill(self.0.id() as libc::pid_t, libc::SIGINT) };
        let done = self.0.wait_with_output().unwrap();
        let summary = String::from_utf8_lossy(&done.stdout).into_owned();
        println!("recorder: {summary}{}", String::from_utf8_lossy(&done.stderr));
        assert!(done.status.success(), "{done:?}");
        summary
    }
}

/// The samples of `entries` captured in `[first_ns, last_ns]`.
fn between(entries: &[Entry], first_ns: u64, last_ns: u64) -> Vec<&Entry> {
    entries.iter().filter(|e| (first_ns..=last_ns).contains(&e.time_ns)).collect()
}

fn samples(entries: &[&Entry]) -> Vec<Sample> {
    entries.iter().map(|e| e.sample.clone()).collect()
}

/// Model `v1` (the daemon's first, from scratch) as the state directory holds it: exactly the
/// samples it fitted, read back from `buffer.json`, and its errors on 100 random test poses
/// of the Nico rig.
struct FromScratch {
    fitted: Vec<Sample>,
    test: sim::sampling::Dataset,
    ours: Errors,
}

impl FromScratch {
    fn read(bench: &Bench, v1: &ModelSnapshot, rng: &mut ChaCha8Rng) -> FromScratch {
        let rig = NicoGrip::rig();
        assert_eq!((v1.model_version, v1.parent_version, v1.n_joints, v1.n_cameras), (1, 0, 4, 2));
        let fitted = bench.buffer_reaching(v1.samples_last_ns);
        let fitted = between(&fitted, v1.samples_first_ns, v1.samples_last_ns);
        assert_eq!(fitted.len() as u64, v1.samples_fitted, "the fitted samples are on disk");
        // For diagnosis: the fitted samples against the true arm (the detection noise alone,
        // unless readings were paired with the wrong capture times).
        let truth = Model { chain: rig.robot.chain.clone(), cameras: rig.cameras.clone() };
        let data = sim::sampling::Dataset {
            samples: samples(&fitted),
            truth: fitted.iter().map(|e| truth.predict_point(&e.sample.q)).collect(),
            marker: Vec::new(),
        };
        println!("fitted samples against the truth: {} px", Errors::of(&truth, &data).px());
        let model1 = bench.state().load().active.expect("active.json").calibration;
        let test = rig.random(rng, 100);
        let ours = Errors::of(&model1.model, &test);
        FromScratch { fitted: samples(&fitted), test, ours }
    }

    /// Within `factor` of the oracle (LM from the truth under the same camera prior) on the
    /// same samples. Under the emulated CPU the oracle fit takes as long as the daemon's.
    fn assert_within_oracle(&self, cameras: &[Camera], factor: f64) {
        let rig = NicoGrip::rig();
        let opts = Options { camera_prior: Some(CameraPrior::Chessboard), ..Options::default() };
        let oracle = Errors::of(&oracle_full_prior(&rig.robot, cameras, &self.fitted, &opts), &self.test);
        self.ours.assert_within(&oracle, factor, &format!("from scratch on {} samples", self.fitted.len()));
    }
}

#[test]
fn calibrates_within_the_oracle_survives_faults_and_adapts_to_a_tool_within_the_sample_budget() {
    // The daemon's transitions on the VM console, for when it fails there.
    let _ = tracing_subscriber::fmt().with_env_filter("daemon=info").with_test_writer().try_init();
    let rig = NicoGrip::rig();
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    // Calibrate the cameras before the scenario's clock starts: under the VM's emulated CPU
    // the bundle adjustment takes seconds.
    let cameras = sim::cameras::chessboard_calibration(&rig.cameras, &mut rng).cameras;
    let mut grip = NicoGrip {
        seed: 5,
        // 20 poses an arc: under a loaded emulated CPU a pose near a move can lose its
        // samples, and each arc needs `arc_samples` = 10.
        per_joint: 20,
        // Long enough before the grip for the faults below, after a first calibration that
        // takes 10–30 s under the emulated CPU (the camera prior's variance components refit
        // a few times; debug build). 400 (56 s) were not in one CI run of 2026-12-20: the
        // grip came while the faults were still being checked.
        random: 700,
        tool_poses: 80,
        tool_mm: 100.0,
        knock_deg: 0.0,
        tool_kg: 0.0,
        // 100 ms rests: with the 60 ms speed window a camera at 60 Hz gives 2–3 samples a
        // pose. Longer rests give more samples of fewer poses, and 20 samples of 5 poses
        // adapt to a tool up to 1.4× worse than the same adaptation from the truth.
        rest_ms: 100,
        move_ms: 40,
        start_ns: 0,
    };
    // The buffer is written every 25 samples, not 5: the test reads its samples from the
    // state directory, and each write is the whole buffer (2000 samples before the grip) as
    // JSON on the loop thread of this debug build (`wait_for_buffer`). It holds 3000: with
    // the default 2000 a run that had formed more by the grip (2047 in one CI run of
    // 2026-12-20) evicted each tooled pose's earlier samples for its newest (the buffer
    // keeps poses apart), so the 20 training samples spanned 59 after the grip and the
    // sample budget below failed; what it checks is the adaptation's data, not eviction.
    let bench = Bench::start(
        "vcand0",
        &cameras,
        None,
        &from_scratch(&grip, "[buffer]\npersist_every = 25\ncapacity = 3000"),
    );
    let mut obs = Observer::new(&bench.ipc);
    obs.ready();
    let (scenario, grip_pose, can, mut camera) = bench.play(&mut grip, 1000.0);

    // 1. From scratch, within 1.2× of the oracle (LM from the truth under the same camera
    //    prior) on exactly the samples the daemon fitted, read back from its state directory.
    let grip_ns = scenario.arrival_ns(grip_pose);
    let Some(v1) = obs.model(1, Duration::from_nanos(grip_ns.saturating_sub(monotonic_ns()))) else {
        let mut tags = std::collections::BTreeMap::new();
        for e in bench.state().load().buffer.map(|b| b.0).unwrap_or_default() {
            *tags.entry(format!("{:?}", e.sample.tag)).or_insert(0) += 1;
        }
        panic!("no model before the grip; buffered samples by tag {tags:?}; {:?}", obs.status());
    };
    // The oracle is computed at the end: the faults below must come before the grip.
    let first = FromScratch::read(&bench, &v1, &mut rng);
    let faults_from = monotonic_ns();

    // 2. Faults before the grip: the bus goes down and up; the camera process is killed and
    //    restarted; a flood of malformed detections. Each is counted and sampling resumes.
    let before = obs.status();
    ip(&format!("link set {} down", bench.iface));
    std::thread::sleep(Duration::from_millis(500));
    ip(&format!("link set {} up", bench.iface));
    let resumed = obs.status_until(Duration::from_secs(10), |s| {
        s.inputs.can_interruptions > before.inputs.can_interruptions
            && s.samples_total > before.samples_total + 10
    });
    assert!(
        resumed.is_some(),
        "interruption counted and sampling resumed: before {before:?}, now {:?}",
        obs.status()
    );

    let stage =
        |what: &str| println!("{what}: {:.1} s after model 1", (monotonic_ns() - faults_from) as f64 * 1e-9);
    stage("bus down and up, sampling resumed");
    camera.kill().unwrap();
    camera.wait().unwrap();
    // A daemon behind its input still reads what the camera queued before it died (at most
    // the subscriber buffer), and a loop stalled by the emulated CPU publishes no status
    // meanwhile: one CI run read 66 frames more in the 700 ms after the first 300. So the
    // status compared is the daemon's own after 300 ms of its clock without a new frame;
    // then nothing more may come in 700 ms more of its clock.
    let killed = obs.status();
    let ms = 1_000_000;
    let mut dead = killed;
    let mut quiet = false;
    for _ in 0..20 {
        let t = dead.time_ns;
        let Some(next) = obs.status_until(Duration::from_secs(10), |s| s.time_ns >= t + 300 * ms) else {
            break;
        };
        quiet = next.inputs.det_accepted == dead.inputs.det_accepted;
        dead = next;
        if quiet {
            break;
        }
    }
    assert!(quiet, "frames kept coming after the kill: {killed:?} then {dead:?}");
    let backlog = dead.inputs.det_accepted - killed.inputs.det_accepted;
    assert!(
        backlog <= shm_types::detection_service::SUBSCRIBER_BUFFER as u64,
        "{backlog} frames read after the kill: more than the subscriber buffer holds"
    );
    let t = dead.time_ns;
    let still = obs.status_until(Duration::from_secs(10), |s| s.time_ns >= t + 700 * ms).expect("a status");
    assert_eq!(still.inputs.det_accepted, dead.inputs.det_accepted, "no camera frames while it is dead");
    assert_ne!(still.state, DaemonState::Drift as u32, "an outage is not drift");
    stage("camera killed, no frames while dead");
    camera = cameras_process(&grip, &bench.ipc);
    let back = obs.status_until(Duration::from_secs(10), |s| s.samples_total > still.samples_total + 10);
    assert!(back.is_some(), "sampling resumed after the camera process returned: {:?}", obs.status());
    stage("camera restarted, sampling resumed");

    let flood = obs.status();
    publish_malformed(&bench.ipc, &mut obs, 40);
    let after = obs.status();
    assert_eq!(rejected(&after) - rejected(&flood), 1000, "{:?}", after.inputs);
    stage("1000 malformed detections counted");
    assert!(monotonic_ns() < grip_ns, "the faults took too long: the grip came during them");
    assert_eq!(after.alarms, 0, "no false alarm before the grip");

    // 3. The grip: alarmed within the CUSUM's delay in poses (the samples of one rest add
    //    one pose's evidence, `calib::drift`), adapted on at most 30 samples (training +
    //    held-out), and within 1.2× of the oracle adaptation. Before the grip the daemon may
    //    already have refined model 1 where the random poses showed it worse than its
    //    covariance claims; those alarms are counted and reported.
    std::thread::sleep(Duration::from_nanos(grip_ns.saturating_sub(monotonic_ns())));
    let at_grip = bench.buffer_reaching(grip_ns);
    let first_tooled = at_grip.iter().find(|e| e.time_ns >= grip_ns).expect("a sample with the tool").seq;
    //    Unless the grip came while the daemon still adapted to an earlier alarm (one of
    //    those refinements, or a false alarm): the grip is then found when that alarm's
    //    candidate meets the tooled samples (the supervisor's later change), after the
    //    held-out samples and those that came during the adaptation job, and the adaptation
    //    trains on all the samples since (seen once in CI, on 2026-12-15: the candidate
    //    trained across the grip was promoted then, before the later change was looked for).
    //    The daemon may run up to its detection subscriber's buffer behind the cameras
    //    under the emulated CPU (8.5 s; one run on 2026-12-20 alarmed 8 s after the grip,
    //    10 samples after it, 3 s before the scenario ended), so the waits below go on that
    //    long past the scenario's end.
    let behind = Duration::from_secs(10);
    let mut adapting_earlier = None;
    let alarm = obs
        .status_until(Duration::from_nanos(scenario.end_ns() - monotonic_ns()) + behind, |s| {
            let busy = [DaemonState::Drift as u32, DaemonState::Adapting as u32].contains(&s.state);
            if busy && s.alarms >= 1 && s.last_alarm_seq < first_tooled && s.samples_total > first_tooled {
                adapting_earlier = Some(s.last_alarm_seq);
            }
            s.alarms >= 1 && s.last_alarm_seq >= first_tooled
        })
        .expect("drift alarm after the grip");
    let delay = alarm.last_alarm_seq + 1 - first_tooled;
    println!(
        "alarm {delay} samples after the grip (published delay {}); alarms before the grip: {}; still adapting to one at the grip: {adapting_earlier:?}",
        alarm.last_alarm_delay_samples,
        alarm.alarms - 1
    );
    // The change point is estimated where the final block of clipped CUSUM increments
    // begins: exact in most runs, 3 samples early in one (with the 4 MiB CAN queue, an alarm
    // 2 samples after the grip published as 5).
    assert!(alarm.last_alarm_delay_samples.abs_diff(delay) <= 3, "{alarm:?}");

    let remaining = Duration::from_nanos(scenario.end_ns().saturating_sub(monotonic_ns())) + behind;
    // The model active at the alarm: the status seen may already show the promoted
    // adaptation (under the emulated CPU this test's polling can miss the few hundred ms of
    // Drift and Adapting), whose previous model is then the one it adapted.
    let promoted = alarm.active_model_version > after.active_model_version;
    let at_alarm = if promoted { alarm.previous_model_version } else { alarm.active_model_version };
    let adapted = obs.model(at_alarm + 1, remaining).expect("adapted to the tool");
    assert_eq!(adapted.parent_version, at_alarm, "{alarm:?}");
    let now = bench.buffer_reaching(adapted.samples_last_ns);
    let used = between(&now, adapted.samples_first_ns, adapted.samples_last_ns);
    assert_eq!(used.len() as u64, adapted.samples_fitted);
    let last_trained = used.last().unwrap().seq;
    // The poses of the scenario seen with the tool up to the alarm (a pose all of whose
    // frames were lost or refused adds no evidence).
    let seen = wait_for_buffer(Duration::from_secs(10), || {
        let entries = bench.state().load().buffer?.0;
        entries.last().is_some_and(|e| e.seq >= alarm.last_alarm_seq).then_some(entries)
    })
    .expect("the alarming sample in buffer.json");
    let tooled_poses = scenario.poses_seen(
        seen.iter().filter(|e| (first_tooled..=alarm.last_alarm_seq).contains(&e.seq)).map(|e| e.time_ns),
    );
    let poses = tooled_poses.len();
    // The service runs with the default drift settings.
    let interval = daemon::config::DriftConfig::default().false_alarm_interval;
    let cusum_delay = CusumConfig::for_false_alarm_interval(interval).detection_delay();
    println!("alarm at the {poses}th pose seen with the tool, scenario poses {tooled_poses:?} (the CUSUM's delay: {cusum_delay} poses)");
    if adapting_earlier.is_none() {
        assert!(poses <= cusum_delay, "alarm at the {poses}th pose seen with the tool");
    }
    let holdout = 6; // promotion.holdout_samples
    let needed = last_trained + 1 - first_tooled + holdout;
    println!(
        "adapted on {} samples; promoted on the evidence of {needed} samples after the grip",
        used.len()
    );
    if adapting_earlier.is_none() {
        assert!(needed <= 30, "promotion needed {needed} samples after the grip");
    }
    // The daemon places the change point itself (the first sample of the CUSUM run that
    // alone reaches the clip); a sample or two before the grip that happen to fit the old
    // model badly can pull it earlier.
    let early = first_tooled.saturating_sub(used.first().unwrap().seq);
    assert!(early <= 2, "trained on {early} samples from before the grip");

    let tooled = Rig { robot: rig.robot.with_tool(sim::robots::tool_offset(grip.tool_mm)), ..rig.clone() };
    let state = bench.state().load();
    let active = state.active.expect("active.json");
    println!("model 2's stages: {:?}", active.stages.iter().map(|s| &s.name).collect::<Vec<_>>());
    let model2 = active.calibration;
    let parent = state.previous.expect("previous.json").calibration;
    let truth = Model { chain: tooled.robot.chain.clone(), cameras: tooled.cameras.clone() };
    // Printed for diagnosis: the training samples against the true tooled arm (the detection
    // noise alone, unless encoder stamps near a move were wrong, which would show here first).
    let clean = Errors::of(
        &truth,
        &sim::sampling::Dataset {
            samples: samples(&used),
            truth: used.iter().map(|u| truth.predict_point(&u.sample.q)).collect(),
            marker: Vec::new(),
        },
    );
    println!("training samples against the truth: {} px", clean.px());
    let oracle2 =
        pipeline::adapt(&truth, parent.covariance.as_ref(), &samples(&used), &Options::default()).unwrap();
    let test2 = tooled.random(&mut rng, 100);
    let (ours2, best2) = (Errors::of(&model2.model, &test2), Errors::of(&oracle2.model, &test2));
    println!("tool: adapted {}", ours2.versus(&best2));
    // For diagnosis: what model 2 inherits, model 1 on the bare arm.
    println!("model 1 on the bare arm: {} mm", Errors::of(&parent.model, &rig.random(&mut rng, 100)).mm());
    assert!(ours2.px().mean <= 1.2 * best2.px().mean, "{} vs {}", ours2.px(), best2.px());
    // In 3D the oracle above knows more than the daemon can: the true arm and cameras, where
    // model 2 inherits model 1's errors, and those vary from run to run with the poses and
    // the samples the emulated CPU's timing gives model 1 (in CI on 2026-12-15 model 1 was
    // 2.24 mm off on the bare arm, its training samples 0.88 px (SD 2.41) from the truth, and
    // model 2 7.41 mm against this oracle's 2.74 mm; eleven other runs gave 1.4–5.1 mm). The
    // bound is the paper's 7.18 mm after 52 samples, unless the same adaptation started from
    // model 1 with the true tool point in place, on the same samples, does as badly: then
    // those 20 samples cannot pin the tool on top of model 1 (two VM runs: 2.51 mm against
    // 9.13 mm from the true tool, and 2.78 against 2.78), and the figure is the data's.
    let mut tool_known = parent.model.clone();
    tool_known.chain.tool = tooled.robot.chain.tool;
    let from_model1 =
        pipeline::adapt(&tool_known, parent.covariance.as_ref(), &samples(&used), &Options::default())
            .unwrap();
    let inherited = Errors::of(&from_model1.model, &test2);
    println!(
        "3D: adapted {:.3} mm; the same adaptation from model 1 with the true tool {:.3} mm",
        ours2.mm().mean,
        inherited.mm().mean
    );
    assert!(
        ours2.mm().mean <= 7.18 || ours2.mm().mean <= 1.2 * inherited.mm().mean,
        "{} mm, from the true tool {} mm",
        ours2.mm(),
        inherited.mm()
    );

    let status = obs.status();
    let _ = camera.kill();
    camera.wait().unwrap();
    let c = status.inputs;
    println!(
        "can decoded {}, interruptions {}, detections accepted {}, rejected {}",
        c.can_decoded,
        c.can_interruptions,
        c.det_accepted,
        rejected(&status)
    );
    drop(obs);
    bench.stop(can);

    first.assert_within_oracle(&cameras, 1.2);
}

/// Issue 14: a heavy tool (0.4 kg 100 mm out: about 10 mm of sag at the tool) gripped by the
/// sagging arm, the daemon configured with the arm's link masses and told the tool's mass by
/// the controller as it grips (`ecoself/tool`, over iceoryx2 from another node): the
/// adaptation trains on at most 10 poses, all captured after the grip, and predicts the
/// tooled arm within 1.2× of the oracle in pixels (the same adaptation on the same samples
/// started at the true tooled arm, its true compliances and the true cameras). The same as
/// `daemon/tests/extended_model.rs` (mock drivers, virtual time), here with the real drivers
/// in real time under the emulated CPU.
#[test]
fn told_a_heavy_tools_mass_at_the_grip_it_adapts_from_ten_poses_within_the_oracle() {
    let _ = tracing_subscriber::fmt().with_env_filter("daemon=info").with_test_writer().try_init();
    let HeavyTool { rig, tooled, heavy, truth, opts, .. } = HeavyTool::nico();
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let cameras = sim::cameras::chessboard_calibration(&rig.cameras, &mut rng).cameras;
    let mut grip = NicoGrip {
        seed: 8,
        per_joint: 20,
        // Model 1 needs 200 (below) and 10–30 s of the emulated CPU to fit; the grip comes
        // at the 531st pose, 74 s in.
        random: 450,
        tool_poses: 60,
        tool_mm: 100.0,
        knock_deg: 0.0,
        tool_kg: HEAVY_TOOL_KG,
        rest_ms: 100,
        move_ms: 40,
        start_ns: 0,
    };
    let loads = opts.compliance.as_ref().expect("the arm's masses");
    let down = [loads.down.x, loads.down.y, loads.down.z];
    let masses = format!("link_masses_kg = {:?}\ngravity_down = {down:?}", loads.link_masses);
    let promotion = format!("[promotion]\ntrain_samples = {HEAVY_TOOL_POSES}\nholdout_samples = 4");
    let config = format!(
        "{}\n{masses}",
        from_scratch_on(&grip, 200, &format!("[buffer]\npersist_every = 25\n{promotion}"))
    );
    let bench = Bench::start("vcand4", &cameras, None, &config);
    let mut obs = Observer::new(&bench.ipc);
    obs.ready();
    let (scenario, grip_pose, can, mut camera) = bench.play(&mut grip, 1000.0);
    // Model 1 on 200 random poses, not `from_scratch`'s 40: the adaptation keeps what 10
    // poses cannot correct, and from 40 it was 0.99–1.27× the oracle over 8 VM runs (1.74×
    // once, before a pose left out a wrong detection), from 200 1.00–1.08× over 6. The
    // controller, a node of its own, tells the mass during the move to the first pose with
    // the tool.
    let controller = IpcNode::new(&bench.ipc, "controller").unwrap();
    let tool = ToolClient::new(&controller).unwrap();
    let tell_ns = scenario.arrival_ns(grip_pose) - grip.move_ms * 1_000_000 / 2;
    let v1 = obs.model(1, Duration::from_nanos(tell_ns.saturating_sub(monotonic_ns())));
    assert!(v1.is_some(), "no model before the grip: {:?}", obs.status());
    std::thread::sleep(Duration::from_nanos(tell_ns.saturating_sub(monotonic_ns())));
    let reply = tool
        .request(&ToolRequest::new(1, 0, HEAVY_TOOL_KG), Duration::from_secs(15))
        .unwrap()
        .expect("the daemon answers the tool request");
    assert_eq!(reply.status, ToolStatus::Ok as u32, "{reply:?}");
    let told = reply.active_model_version;
    println!("told the mass: model {told}, answered in {:.2} s", (monotonic_ns() - tell_ns) as f64 * 1e-9);

    // The daemon may run seconds behind the cameras under the emulated CPU.
    let remaining =
        Duration::from_nanos(scenario.end_ns().saturating_sub(monotonic_ns())) + Duration::from_secs(10);
    let adapted = obs.model(told + 1, remaining).expect("adapted after the grip");
    let used = bench.buffer_reaching(adapted.samples_last_ns);
    let used = between(&used, adapted.samples_first_ns, adapted.samples_last_ns);
    assert_eq!(used.len() as u64, adapted.samples_fitted, "the fitted samples are on disk");
    let poses = scenario.poses_seen(used.iter().map(|e| e.time_ns));
    println!(
        "model {} (parent {}) adapted on {} samples, scenario poses {poses:?}",
        adapted.model_version,
        adapted.parent_version,
        used.len()
    );
    assert!(used.len() <= HEAVY_TOOL_POSES, "trained on {} samples", used.len());
    assert!(used.iter().all(|e| e.time_ns >= tell_ns), "trained on samples from before the grip");

    let state = bench.state().load();
    let active = state.active.expect("active.json");
    assert_eq!(active.version, adapted.model_version, "the adapted model is still the active one");
    let parent = state.previous.expect("previous.json").calibration;
    let oracle = pipeline::adapt(&truth, parent.covariance.as_ref(), &samples(&used), &opts).unwrap();
    let test = tooled.sampler(&heavy).random(&mut rng, 100);
    let (ours, best) = (Errors::of(&active.calibration.model, &test), Errors::of(&oracle.model, &test));
    // For diagnosis: the training samples against the true tooled arm (detection noise
    // alone, unless readings were paired with the wrong frames).
    let data = sim::sampling::Dataset {
        samples: samples(&used),
        truth: used.iter().map(|e| truth.predict_point(&e.sample.q)).collect(),
        marker: Vec::new(),
    };
    println!("training samples against the truth: {} px", Errors::of(&truth, &data).px());
    for e in &used {
        let (k, _) = scenario.pose_at(e.time_ns);
        let mut rest = vec![0.0; JOINTS];
        sim::publish::Scenario::joints_at(&*scenario, scenario.arrival_ns(k) + 50_000_000, &mut rest);
        let dq = e.sample.q.iter().zip(&rest).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        let predicted = truth.predict_pixels(&e.sample.q);
        let px: Vec<String> = predicted
            .iter()
            .zip(&e.sample.pixels)
            .map(|(p, o)| match (p, o) {
                (Some(p), Some(o)) => format!("{:.2}", (p - o).norm()),
                _ => "-".into(),
            })
            .collect();
        println!(
            "training pose {k} at +{:.1} ms of its arrival: readings {:.3} mrad from the rest, pixels {px:?} px off, σ {:?}",
            (e.time_ns as f64 - scenario.arrival_ns(k) as f64) * 1e-6,
            dq * 1e3,
            e.sample.pixel_sigma
        );
    }
    println!(
        "heavy tool: adapted {}; against the marker {:.3} mm, oracle {:.3} mm",
        ours.versus(&best),
        ours.marker_mm().mean,
        best.marker_mm().mean
    );
    assert!(ours.px().mean <= 1.2 * best.px().mean, "{} vs {}", ours.px(), best.px());

    drop((tool, controller));
    let _ = camera.kill();
    camera.wait().unwrap();
    drop(obs);
    bench.stop(can);
}

/// Issue 14 end to end on the real drivers: a controller, a node of its own, holds each pose
/// 600 ms and, 150 ms before it leaves, reads `ecoself/needs` and drives to the pose named
/// there, waiting for no acknowledgment (`sim::publish::Driven`: the CAN publisher and an
/// in-process camera publisher at 60 Hz play the poses as they are pushed). With
/// `target_sigma_px`, arcs of 5 poses and at most 60 poses in all, model 1 must come from at
/// most 60 poses, every proposal within the configured ranges, and within 1.1× in pixels of
/// the oracle fitted from the truth on its arcs and 200 random poses of that workspace.
#[test]
fn a_controller_following_the_needs_gets_model_1_from_at_most_60_poses_within_the_oracle() {
    let rig = NicoGrip::rig();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let cameras = sim::cameras::chessboard_calibration(&rig.cameras, &mut rng).cameras;
    follow_the_needs("vcand5", &rig, &cameras, 5, 0.3, rng);
}

/// The same on the 6-joint arm with three parallel axes (`sim::camera_quality::robots`), its
/// cameras as typically calibrated, 4 poses an arc and a 0.25 px target (as
/// `daemon/tests/simulated_runs.rs`'s closed loop on it).
#[test]
fn a_controller_following_the_needs_on_six_joints_gets_model_1_from_at_most_60_poses_within_the_oracle() {
    let robot = sim::camera_quality::robots().pop().expect("the 6-joint arm");
    let rig = Rig::stereo(robot, sim::sampling::Noise::realistic());
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let cameras =
        sim::camera_quality::given_cameras(&rig.cameras, sim::camera_quality::Quality::Typical, &mut rng);
    follow_the_needs("vcand6", &rig, &cameras, 4, 0.25, rng);
}

/// The test above on `rig`, seen by the daemon through `cameras`, with arcs of `arc_samples`
/// poses and a `target` (px); `rng` draws the poses "anywhere" and the oracle's.
fn follow_the_needs(
    iface: &'static str,
    rig: &Rig,
    cameras: &[Camera],
    arc_samples: usize,
    target: f64,
    mut rng: ChaCha8Rng,
) {
    let _ = tracing_subscriber::fmt().with_env_filter("daemon=info").with_test_writer().try_init();
    let robot = &rig.robot;
    let joints = robot.chain.joint_count();
    let ranges = sim::next_pose::middle_ranges(robot);
    let home = robot.readings(&robot.home_angles());
    let limits: Vec<String> = ranges.iter().map(|(a, b)| format!("[{a}, {b}]")).collect();
    let config = format!(
        "[buffer]\npersist_every = 5\n[calibration]\nhome_q = {home:?}\narc_limits_rad = [{}]\ntarget_sigma_px = {target}\narc_samples = {arc_samples}\nrandom_samples = {}",
        limits.join(", "),
        60 - (1 + joints * arc_samples)
    );
    let bench = Bench::start_with(iface, joints, cameras, None, &config);
    let mut obs = Observer::new(&bench.ipc);
    obs.ready();
    let timing = Timing { rest_ns: 600_000_000, move_ns: 300_000_000 };
    let start = monotonic_ns() + 3_000_000_000;
    // A rest's frames share most of their pixel error, as a real detector's do: else a pose's
    // mean would be some 4× less noisy than a frame, and the target met on too few poses.
    let first = RobotScenario::new(rig, vec![home.clone()], timing, start, 3).with_rest_noise(0.8);
    let driven = Arc::new(sim::publish::Driven::new(first));
    let can = bench.play_can_for(driven.clone(), 1000.0, None);
    let cameras_thread = {
        let (driven, ipc, playing) = (driven.clone(), bench.ipc.clone(), bench.playing.clone());
        std::thread::spawn(move || {
            let node = IpcNode::new(&ipc, "cameras").unwrap();
            let mut stream = DetectionStream::new(&node, 2).unwrap();
            let mut schedule = Schedule::new(60.0, None);
            // From the scenario's start: the arm rests at home until then, and a rest over a
            // second is several samples.
            while let (Some(t), true) = (schedule.wait(), playing.load(Ordering::Relaxed)) {
                if t >= start {
                    stream.publish_at(&*driven, t, 0).unwrap();
                }
            }
        })
    };
    let controller = IpcNode::new(&bench.ipc, "controller").unwrap();
    let needs_sub = LatestSubscriber::<CalibrationNeeds>::new(&controller, service_names::NEEDS).unwrap();
    let (mut proposed, mut sent_back, mut needs) = (0, 0, None);
    let v1 = loop {
        let leave = driven.departure_ns();
        std::thread::sleep(Duration::from_nanos(
            leave.saturating_sub(150_000_000).saturating_sub(monotonic_ns()),
        ));
        if let Some(m) = obs.model(1, Duration::from_millis(1)) {
            break m;
        }
        let poses = driven.scenario().poses().len();
        assert!(poses < 120, "no model 1 after {poses} poses: {:?}", obs.status());
        let held = driven.scenario().poses().last().unwrap().clone();
        needs = needs_sub.latest().unwrap().or(needs);
        let needs = needs.expect("the needs are published");
        // Calibrating now (the target met), nothing is named: anywhere within the ranges.
        let (next, kind) = sim::publish::pose_for(&needs, &home, &ranges, &mut rng);
        if kind == Some(NextPose::Proposed) {
            proposed += 1;
            let inside = next.iter().zip(&ranges).all(|(x, (lo, hi))| lo <= x && x <= hi);
            assert!(inside, "proposed {next:?} outside {ranges:?}");
        }
        if next.iter().zip(&held).all(|(a, b)| (a - b).abs() <= 1e-3) {
            sent_back += 1;
        }
        driven.push(next, monotonic_ns());
    };
    let driven_poses = driven.scenario().poses().len();
    let used = bench.buffer_reaching(v1.samples_last_ns);
    let used = between(&used, v1.samples_first_ns, v1.samples_last_ns);
    assert_eq!(used.len() as u64, v1.samples_fitted, "the fitted samples are on disk");
    let seen = driven.scenario().poses_seen(used.iter().map(|e| e.time_ns));
    println!(
        "{joints} joints following the needs: model 1 on {} samples of {} poses ({driven_poses} driven, {proposed} proposed, {sent_back} sent back to the pose held, {} periods late)",
        used.len(),
        seen.len(),
        driven.late()
    );
    assert!(used.len() <= 60, "model 1 on {} samples", used.len());
    assert!(proposed > 0, "no proposal after the arcs");
    let arcs: Vec<Sample> = used
        .iter()
        .filter(|e| matches!(e.sample.tag, calib::samples::Tag::Home | calib::samples::Tag::Arc(_)))
        .map(|e| e.sample.clone())
        .collect();
    let model = bench.state().load().active.expect("active.json").calibration.model;
    let (ours, oracle) = sim::next_pose::against_the_oracle(rig, cameras, &arcs, &model, &mut rng);
    println!("{joints} joints following the needs: {}", ours.versus(&oracle));
    assert!(ours.px().mean <= 1.1 * oracle.px().mean, "{}", ours.versus(&oracle));

    drop((needs_sub, controller));
    bench.playing.store(false, Ordering::Relaxed);
    cameras_thread.join().unwrap();
    drop(obs);
    bench.stop(can);
}

#[test]
fn no_false_alarm_in_six_hundred_poses_of_an_unchanged_robot() {
    let _ = tracing_subscriber::fmt().with_env_filter("daemon=info").with_test_writer().try_init();
    let rig = NicoGrip::rig();
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    // The true arm and cameras as the daemon's model, then 400 ms rests at random poses and
    // 200 Hz cameras: some 80 frames a pose, which the aligner pairs with the readings and
    // `daemon::poses` makes one sample. The true model, because what this test is about is
    // the drivers, the alignment and the pose stage under emulation: against it every
    // sample's residual is its detection noise alone, and a reading paired with the wrong
    // frame, or frames of two poses taken for one, stands out. The test ends at 600 poses
    // (about 4.4 minutes); the scenario has 100 more for a starved run that loses a pose's
    // every frame. Before a rest counted as one pose, from a model calibrated offline, whose
    // error at a pose its frames share, this test raised a false alarm in one clean-clone
    // run of three (`cargo bench -p daemon --bench false_alarms` measures it).
    const POSES: u64 = 600;
    let calibration = sim::experiments::stereo_data(&rig, 8).2;
    let model = Model { chain: rig.robot.chain.clone(), cameras: rig.cameras.clone() };
    let pinned = vec![false; model.dim()];
    let truth = pipeline::Calibration { model, stages: Vec::new(), covariance: None, pinned };
    let nominal = ModelFile { version: 1, parent_version: 0, calibration: truth, stages: Vec::new() };
    let poses = rig.random(&mut rng, POSES as usize + 100).samples.into_iter().map(|s| s.q).collect();
    let timing = Timing { rest_ns: 400_000_000, move_ns: 40_000_000 };
    let bench = Bench::start("vcand1", &calibration.cameras, Some(nominal), "");
    let mut obs = Observer::new(&bench.ipc);
    obs.ready();
    let t0 = monotonic_ns() + 1_000_000_000;
    let per_pose_ns = timing.rest_ns + timing.move_ns;
    let scenario = Arc::new(RobotScenario::new(&rig, poses, timing, t0, 8));
    let can = bench.play_can(scenario.clone());
    let ipc = bench.ipc.clone();
    let playing = Arc::new(AtomicBool::new(true));
    let (s2, go) = (scenario.clone(), playing.clone());
    let det = std::thread::spawn(move || {
        let node = IpcNode::new(&ipc, "sim-cameras").unwrap();
        let mut stream = DetectionStream::new(&node, 2).unwrap();
        let mut frames = 0;
        while go.load(Ordering::Relaxed) {
            frames += stream.play(&*s2, Schedule::new(200.0, Some(200)), 0).unwrap();
        }
        frames
    });
    let start = obs.status();
    let budget = Duration::from_nanos(scenario.end_ns().saturating_sub(monotonic_ns()));
    let done = obs.status_until(budget, |s| s.samples_total >= start.samples_total + POSES || s.alarms > 0);
    playing.store(false, Ordering::Relaxed);
    let end = obs.status();
    println!(
        "{} samples of an unchanged robot over about {} poses, {} alarms; {} refused detections, state {}; {} CAN frames dropped by the kernel, {} detections lost",
        end.samples_total - start.samples_total,
        monotonic_ns().saturating_sub(t0) / per_pose_ns,
        end.alarms,
        end.inputs.det_malformed + end.inputs.det_non_finite + end.inputs.det_out_of_image,
        end.state,
        end.inputs.can_rx_overflow,
        end.inputs.det_seq_lost
    );
    assert!(done.is_some(), "{POSES} poses within the scenario: {end:?}");
    assert_eq!(end.alarms, 0, "a false alarm: {end:?}");
    assert_eq!(end.active_model_version, 1);
    // A 400 ms rest is one sample (it is shorter than `poses::MAX_SPAN_NS`): at most a few
    // split in two (an arm still settling after `poses::SETTLE_NS`).
    let elapsed = monotonic_ns().saturating_sub(t0) / per_pose_ns;
    let samples = end.samples_total - start.samples_total;
    println!("{samples} samples over {elapsed} poses of the scenario");
    assert!(samples as f64 <= 1.05 * elapsed as f64 + 2.0, "{samples} samples of {elapsed} poses: {end:?}");
    assert!(det.join().unwrap() > 0);
    drop(obs);
    bench.stop(can);
}

#[test]
fn calibrates_from_scratch_on_the_reference_camera_pipelines_detections() {
    let _ = tracing_subscriber::fmt().with_env_filter("daemon=info").with_test_writer().try_init();
    // What examples/camera_pipeline published on the host for videos of this scenario
    // (tests/tests/camera_pipeline.rs; the VM has no Python), played byte for byte with the
    // capture times moved to now, while this test plays the same scenario's joints onto CAN.
    let path = std::env::var_os("ECOSELF_PIPELINE_RECORDING").expect(
        "ECOSELF_PIPELINE_RECORDING: the recording tests/tests/camera_pipeline.rs writes \
         (scripts/test.sh passes it into the VM with vm/run-tests.sh --file)",
    );
    let recording = Recording::read(Path::new(&path)).unwrap();
    let rig = NicoGrip::rig();
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let cameras = sim::cameras::chessboard_calibration(&rig.cameras, &mut rng).cameras;
    let mut home = vec![0.0; JOINTS];
    let (unshifted, _) = recording.grip.scenario();
    sim::publish::Scenario::joints_at(&unshifted, recording.grip.start_ns, &mut home);
    let extra = format!(
        "[buffer]\npersist_every = 5\n[calibration]\narc_samples = 10\nrandom_samples = 40\nhome_q = {home:?}"
    );
    let bench = Bench::start("vcand2", &cameras, None, &extra);
    // The scenario starts once the daemon runs: its home pose and first arc take only 2 s,
    // and the daemon's start under the emulated CPU can take longer than that.
    let mut obs = Observer::new(&bench.ipc);
    obs.status();
    let recording = recording.shifted_to(monotonic_ns() + 1_000_000_000);
    let scenario = Arc::new(recording.grip.scenario().0);
    let can = bench.play_can(scenario.clone());
    let (ipc, playing) = (bench.ipc.clone(), bench.playing.clone());
    let frames = recording.frames.len();
    let cameras_thread = std::thread::spawn(move || {
        let node = IpcNode::new(&ipc, "reference-pipeline").unwrap();
        let publisher = DetectionPublisher::new(&node).unwrap();
        recording.play(&publisher, || playing.load(Ordering::Relaxed)).unwrap()
    });
    // The first calibration took 18 s of the emulated CPU with the host idle and 99 s with it
    // loaded; the bound is for a hang, not a speed.
    let budget =
        Duration::from_nanos(scenario.end_ns().saturating_sub(monotonic_ns())) + Duration::from_secs(300);
    let v1 = obs.model(1, budget).unwrap_or_else(|| {
        let node = IpcNode::new(&bench.ipc, "needs").unwrap();
        let needs = LatestSubscriber::<CalibrationNeeds>::new(&node, service_names::NEEDS).unwrap();
        let needs = wait_for(Duration::from_secs(2), || needs.latest().unwrap());
        panic!("calibrated from the pipeline's detections: {:?}, needs {needs:?}", obs.status())
    });
    FromScratch::read(&bench, &v1, &mut rng).assert_within_oracle(&cameras, 1.3);
    let status = obs.status();
    println!(
        "{} of {frames} recorded frames accepted, {} samples",
        status.inputs.det_accepted, status.samples_total
    );
    drop(obs);
    bench.playing.store(false, Ordering::Relaxed);
    cameras_thread.join().unwrap();
    bench.stop(can);
}

#[test]
fn records_a_live_run_that_the_host_replays() {
    // `ecoself record` beside the daemon while the arm calibrates from scratch and is
    // gripped a tool; the recording goes back to the host (vm/run-tests.sh --out), where
    // tests/tests/vm_recording.rs replays it and must find what the daemon published.
    let var = |name: &str| {
        std::env::var_os(name).unwrap_or_else(|| {
            panic!("{name}: where to write (scripts/test.sh passes it with vm/run-tests.sh --out)")
        })
    };
    let (out, candump_out, clock_out) =
        (var("ECOSELF_VM_RECORDING"), var("ECOSELF_VM_CANDUMP"), var("ECOSELF_VM_CLOCK"));
    let _ = tracing_subscriber::fmt().with_env_filter("daemon=info").with_test_writer().try_init();
    let rig = NicoGrip::rig();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let cameras = sim::cameras::chessboard_calibration(&rig.cameras, &mut rng).cameras;
    let mut grip = NicoGrip {
        seed: 3,
        per_joint: 20,
        random: 300,
        tool_poses: 60,
        tool_mm: 100.0,
        knock_deg: 0.0,
        tool_kg: 0.0,
        rest_ms: 100,
        move_ms: 40,
        start_ns: 0,
    };
    let bench = Bench::start("vcand3", &cameras, None, &from_scratch(&grip, "[buffer]\npersist_every = 5"));
    // The recorder decodes nothing, but the replay decodes with the configuration it
    // carries: it must be the daemon's.
    let text = std::fs::read_to_string(bench.dir.join("ecoselfd.toml")).unwrap();
    assert_eq!(
        Config::parse(&text, Path::new("vcan.toml")).unwrap().can,
        Protocol::Odrive.config("vcand3", JOINTS)
    );
    let mut obs = Observer::new(&bench.ipc);
    obs.ready();
    let recorder = LiveRecorder::start(&bench.dir.join("ecoselfd.toml"), Path::new(&out));
    // can-utils' candump logs the same bus, for `ecoself record --from-candump` on the host;
    // with the clock offset an integrator would note down.
    let mut candump = Command::new("candump")
        .args(["-L", "vcand3"])
        .stdout(std::fs::File::create(&candump_out).unwrap())
        .spawn()
        .expect("candump in the VM");
    // Measured as the drivers do (the tightest of a few monotonic–realtime–monotonic
    // reads): two plain reads on the loaded emulated CPU can be a preemption apart, which
    // shifts every imported frame against the detections by as much.
    let offset_ns = drivers::clock::RealtimeToMonotonic::new().offset_ns();
    std::fs::write(&clock_out, format!("{offset_ns}\n")).unwrap();
    let plain = drivers::clock::realtime_ns() as i128 - monotonic_ns() as i128;
    println!("clock offset {offset_ns} ns; two plain reads gave {plain} ns ({} ns off)", plain - offset_ns);
    std::thread::sleep(Duration::from_millis(500));
    // 200 Hz per joint, as the fixtures: the recorder's full-rate load has its own test
    // below, and at 1 kHz the emulated CPU, shared with candump and the recorder, starved the
    // daemon (its socket dropped frames and the first calibration took minutes).
    let (scenario, grip_pose, can, mut camera) = bench.play(&mut grip, 200.0);
    // The whole scenario, the grip and what the daemon makes of it included, is recorded.
    std::thread::sleep(Duration::from_nanos(scenario.end_ns().saturating_sub(monotonic_ns())));
    let sent = {
        bench.playing.store(false, Ordering::Relaxed);
        let _ = camera.kill();
        let _ = camera.wait();
        can.join().unwrap()
    };
    // With the sources stopped the emulated CPU is the estimator's: with the bus at 4 kHz
    // (decoded by the daemon, logged by candump, recorded) one CI run's first calibration
    // took minutes there (a job that failed for want of distinct poses, then its retry on
    // 1282 samples); in an idle VM it takes seconds.
    let latest = obs
        .model(1, Duration::from_secs(600))
        .unwrap_or_else(|| panic!("no first model: {:?}", obs.status()));
    // Let the recorder take the last messages, then stop it as an operator would: an
    // estimation still in flight then is left unfinished by the replay, as by the recording.
    std::thread::sleep(Duration::from_secs(2));
    let status = obs.status();
    let summary = recorder.stop();
    // SAFETY: signalling a child of this process.
    unsafe { libc::kill(candump.id() as libc::pid_t, libc::SIGINT) };
    candump.wait().unwrap();
    println!(
        "live: model {} (fitted on {} samples), {} samples, {} alarms, {} CAN frames sent, {} dropped by the kernel, {} detections lost, grip at pose {grip_pose}",
        status.active_model_version, latest.samples_fitted, status.samples_total, status.alarms, sent,
        status.inputs.can_rx_overflow, status.inputs.det_seq_lost
    );
    assert!(summary.contains(&format!("can {sent},")), "every frame sent was recorded: {summary}");
    assert!(summary.contains("not recorded: 0 CAN frames dropped by the kernel"), "{summary}");
    drop(obs);
    bench.shutdown();
}

#[test]
fn the_recorder_keeps_every_frame_of_six_joints_at_1_khz_and_two_cameras_at_60_hz() {
    // `ecoself record` alone at the full input of a 6-joint arm: every frame the publishers
    // sent is recorded, none dropped by the kernel or the subscriber buffer. Its CPU is
    // printed (the emulated CPU runs code 10–50× slower than a robot computer).
    let iface = "vcand4";
    let _ = Command::new("ip").args(["link", "del", iface]).stderr(Stdio::null()).status();
    ip(&format!("link add dev {iface} type vcan"));
    ip(&format!("link set {iface} up"));
    let dir = std::env::temp_dir().join(format!("ecoself-recorder-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let ipc = isolated_ipc(iface);
    std::fs::write(dir.join("cameras.json"), write_cameras(&NicoGrip::rig().cameras)).unwrap();
    let joints: String =
        (1..=6).map(|n| format!("[[can.joints]]\nprotocol = \"odrive\"\nnode_id = {n}\n")).collect();
    std::fs::write(
        dir.join("ecoselfd.toml"),
        format!(
            "state_dir = {:?}\ncameras_file = {:?}\n[ipc]\nroot_path = {:?}\nprefix = {:?}\n[can]\ninterface = \"{iface}\"\n{joints}",
            dir.join("state"),
            dir.join("cameras.json"),
            ipc.root_path,
            ipc.prefix
        ),
    )
    .unwrap();
    let recorder = LiveRecorder::start(&dir.join("ecoselfd.toml"), &dir.join("load.mcap"));
    // Camera frames for longer than the 20 s of CAN below.
    let grip = NicoGrip {
        seed: 1,
        per_joint: 15,
        random: 200,
        tool_poses: 10,
        tool_mm: 100.0,
        knock_deg: 0.0,
        tool_kg: 0.0,
        rest_ms: 60,
        move_ms: 40,
        start_ns: monotonic_ns() + 1_000_000_000,
    };
    let mut camera = cameras_process(&grip, &ipc);
    let can = Command::new("ecoself-sim-can")
        .args([
            "--interface",
            iface,
            "--protocol",
            "odrive",
            "--joints",
            "6",
            "--rate-hz",
            "1000",
            "--ticks",
            "20000",
        ])
        .output()
        .expect("ecoself-sim-can on PATH (vm/run-tests.sh --with)");
    let sent: u64 = String::from_utf8_lossy(&can.stderr)
        .split_whitespace()
        .skip_while(|w| *w != "sent")
        .nth(1)
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("{can:?}"));
    let _ = camera.kill();
    let _ = camera.wait();
    std::thread::sleep(Duration::from_secs(1));
    let summary = recorder.stop();
    println!("{sent} CAN frames sent");
    assert!(summary.contains(&format!("can {sent},")), "every frame sent was recorded: {summary}");
    assert!(
        summary.contains("not recorded: 0 CAN frames dropped by the kernel, 0 detections missing"),
        "{summary}"
    );
    let detections: u64 = summary
        .split("detections ")
        .nth(1)
        .and_then(|s| s.split(',').next())
        .and_then(|n| n.parse().ok())
        .unwrap();
    assert!(detections > 2 * 60 * 15, "two cameras at 60 Hz for 20 s: {detections}");
    assert_eq!(discard_isolated(&ipc), Vec::<String>::new());
    let _ = Command::new("ip").args(["link", "del", iface]).status();
    std::fs::remove_dir_all(&dir).unwrap();
}

/// What `records_the_fixtures` records: the file name under `tests/data/`, the scenario (its
/// start set when it runs) and whether faults come mid-way (malformed input, a camera
/// process restarted).
fn fixtures() -> [(&'static str, NicoGrip, bool); 3] {
    // Poses beyond `from_scratch`'s budgets (10 an arc, 40 random): a pose near a move, or
    // while the camera process restarts, can lose every frame, and a sample is a pose.
    let calibration = NicoGrip {
        seed: 21,
        per_joint: 14,
        random: 60,
        tool_poses: 0,
        tool_mm: 0.0,
        knock_deg: 0.0,
        tool_kg: 0.0,
        rest_ms: 100,
        move_ms: 40,
        start_ns: 0,
    };
    // The change comes 70 random poses (about 10 s) after model 1 could be fitted: the
    // emulated CPU takes seconds to fit it, and the arm is watched unchanged meanwhile.
    let changed = NicoGrip { random: 120, tool_poses: 50, ..calibration };
    [
        ("first-calibration", calibration, true),
        ("tool-grip", NicoGrip { seed: 22, tool_mm: 100.0, ..changed }, false),
        ("camera-knocked", NicoGrip { seed: 23, knock_deg: 0.7, ..changed }, false),
    ]
}

#[test]
#[ignore = "a tool, not a check: writes the recordings under tests/data (tests/data/make-fixtures.sh)"]
fn records_the_fixtures() {
    // Each fixture: the live service from scratch on vcan with the simulated Nico arm (ODrive
    // CAN at 200 Hz, small enough to keep in git; stereo detections from the camera process),
    // recorded by `ecoself record`; the scenario's arguments beside it, for the host test
    // that replays it (daemon/tests/fixtures.rs).
    // Where each file goes: ECOSELF_FIXTURE_<NAME>_{MCAP,SCENARIO} (vm/run-tests.sh --out).
    let out = |name: &str, what: &str| {
        let var = format!("ECOSELF_FIXTURE_{}_{what}", name.to_uppercase().replace('-', "_"));
        PathBuf::from(std::env::var_os(&var).unwrap_or_else(|| panic!("{var}: where to write")))
    };
    let _ = tracing_subscriber::fmt().with_env_filter("daemon=info").with_test_writer().try_init();
    for (name, mut grip, faults) in fixtures() {
        let cameras = sim::cameras::chessboard_calibration(
            &NicoGrip::rig().cameras,
            &mut ChaCha8Rng::seed_from_u64(grip.seed),
        )
        .cameras;
        let bench = Bench::start("vcanfx", &cameras, None, &from_scratch(&grip, ""));
        let mut obs = Observer::new(&bench.ipc);
        obs.ready();
        let recorder = LiveRecorder::start(&bench.dir.join("ecoselfd.toml"), &bench.dir.join("run.mcap"));
        grip.start_ns = monotonic_ns() + 2_000_000_000;
        let scenario = Arc::new(grip.scenario().0);
        let can = bench.play_can_at(scenario.clone(), 200.0);
        let mut camera = cameras_process(&grip, &bench.ipc);
        if faults {
            // Mid-way through the calibration: 500 malformed detections, 200 malformed CAN
            // frames (an ODrive encoder estimate of 2 bytes, from can-utils' cangen), and the
            // camera process killed among the random poses (poses lost on an arc would leave
            // it short) and restarted a second later.
            let sleep_until =
                |ns: u64| std::thread::sleep(Duration::from_nanos(ns.saturating_sub(monotonic_ns())));
            sleep_until(scenario.arrival_ns(30));
            publish_malformed(&bench.ipc, &mut obs, 20);
            let cangen = Command::new("cangen")
                .args([bench.iface, "-I", "029", "-L", "2", "-D", "0102", "-n", "200", "-g", "1"])
                .status()
                .expect("cangen in the VM");
            assert!(cangen.success());
            sleep_until(scenario.arrival_ns(70));
            let _ = camera.kill();
            let _ = camera.wait();
            std::thread::sleep(Duration::from_secs(1));
            camera = cameras_process(&grip, &bench.ipc);
        }
        std::thread::sleep(Duration::from_nanos(scenario.end_ns().saturating_sub(monotonic_ns())));
        let sent = can.join().unwrap();
        let _ = camera.kill();
        let _ = camera.wait();
        std::thread::sleep(Duration::from_secs(2));
        let status = obs.status();
        let summary = recorder.stop();
        let sent = sent + if faults { 200 } else { 0 };
        assert!(summary.contains(&format!("can {sent},")), "every frame sent was recorded: {summary}");
        println!(
            "{name}: model {}, {} samples, {} alarms, {} detections refused, {} CAN frames malformed",
            status.active_model_version,
            status.samples_total,
            status.alarms,
            rejected(&status),
            status.inputs.can_malformed
        );
        // One file each: the recorder splits at 1 GiB.
        std::fs::copy(bench.dir.join("run.mcap"), out(name, "MCAP")).unwrap();
        std::fs::write(out(name, "SCENARIO"), grip.to_args().join(" ") + "\n").unwrap();
        drop(obs);
        bench.shutdown();
    }
}
