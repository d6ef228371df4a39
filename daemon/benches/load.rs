//! Load benchmark: the daemon loop in real time with 6 joints at 1 kHz and two cameras at
//! 60 Hz, as the service runs it (one loop thread ticking every 5 ms, `DaemonLoop::paced_tick`, the
//! estimator on its own thread). A producer thread plays a simulated 6-joint arm
//! (the Nico arm with a 2-joint wrist) onto channels standing in for the CAN socket and the
//! iceoryx2 subscriber; frames still go through the real CAN decoder and detection
//! validator. Halfway a 100 mm tool is gripped. Prints: CPU of the loop thread (and the
//! process), peak RSS, detection-to-residual latency p50/p99, time from drift alarm to the
//! published model.
//!
//!     cargo bench -p daemon --bench load [-- SECONDS]

use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

use calib::formats::json::ModelFile;
use calib::kinematics::Joint;
use calib::model::Model;
use calib::pipeline::Calibration;
use daemon::config::Config;
use daemon::run::DaemonLoop;
use daemon::supervisor::{Event, Supervisor};
use drivers::can::{FrameEncoder, JointReading, RawFrame};
use drivers::clock::monotonic_ns;
use drivers::ipc::{DetectionValidator, ImageSize, IpcError};
use drivers::mock::{MockDetectionSource, MockEncoderSource, RecordingModelSink};
use drivers::source::{DetectionSource, EncoderSource};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use shm_types::{CameraDetections, InputCounters};
use sim::publish::{RobotScenario, Scenario, Timing};
use sim::robots::{nico_arm, tool_offset, Robot};
use sim::sampling::{Noise, Rig, Visibility};

/// CAN frames from a channel: blocks up to the timeout for the first, like the socket.
struct ChannelEncoders {
    rx: Receiver<RawFrame>,
    mock: MockEncoderSource,
}

impl EncoderSource for ChannelEncoders {
    fn poll(&mut self, timeout: Duration, out: &mut Vec<JointReading>) -> usize {
        match self.rx.recv_timeout(timeout) {
            Ok(f) => self.mock.push(f),
            Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => return 0,
        }
        self.rx.try_iter().for_each(|f| self.mock.push(f));
        self.mock.poll(Duration::ZERO, out)
    }
    fn counters(&self) -> InputCounters {
        self.mock.counters()
    }
}

struct ChannelDetections {
    rx: Receiver<CameraDetections>,
    mock: MockDetectionSource,
}

impl DetectionSource for ChannelDetections {
    fn poll(&mut self, out: &mut Vec<CameraDetections>) -> Result<usize, IpcError> {
        self.rx.try_iter().for_each(|d| self.mock.push(d));
        self.mock.poll(out)
    }
    fn counters(&self) -> InputCounters {
        self.mock.counters()
    }
}

fn thread_cpu_s() -> f64 {
    // SAFETY: getrusage fills the struct we pass.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_THREAD, &mut u) };
    let t = |v: libc::timeval| v.tv_sec as f64 + v.tv_usec as f64 * 1e-6;
    t(u.ru_utime) + t(u.ru_stime)
}

fn process_cpu_s() -> f64 {
    // SAFETY: as above.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) };
    let t = |v: libc::timeval| v.tv_sec as f64 + v.tv_usec as f64 * 1e-6;
    t(u.ru_utime) + t(u.ru_stime)
}

fn status_kb(key: &str) -> u64 {
    let s = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    s.lines()
        .find(|l| l.starts_with(key))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(0)
}

/// The Nico arm with two more wrist joints, 6 in all.
fn six_joint_arm() -> Robot {
    let mut r = nico_arm();
    // Last twist 0 as on the Nico arm: calib::pipeline::adapt frees the last offset with tool x and z.
    for alpha in [std::f64::consts::FRAC_PI_2, 0.0] {
        r.chain.joints.push(Joint { d: 12.0, r: 25.0, alpha, beta: 0.0, offset: 0.0, gear: 1.0 });
        r.limits.push((-0.6, 0.6));
    }
    // The marker off every wrist axis, so each joint moves it.
    r.chain.tool = nalgebra::Vector3::new(20.0, 15.0, 30.0);
    r.name = "nico + wrist".into();
    r
}

fn main() {
    let seconds: u64 = std::env::args().skip(1).find_map(|a| a.parse().ok()).unwrap_or(30);
    let rig = Rig {
        robot: six_joint_arm(),
        cameras: sim::cameras::stereo_rig(),
        noise: Noise::realistic(),
        visibility: Visibility::AllCameras,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    // Start from the true model with a (diagonal, 1e-6) covariance, so monitoring does the
    // full work from the first sample: J·Σ·Jᵀ over the dense matrix costs the same for any Σ.
    let model = Model { chain: rig.robot.chain.clone(), cameras: rig.cameras.clone() };
    let dim = model.dim();
    let covariance = Some(nalgebra::DMatrix::from_diagonal_element(dim, dim, 1e-6));
    let fit = Calibration { model, stages: vec![], covariance, pinned: vec![false; dim] };
    let nominal = ModelFile { version: 1, parent_version: 0, calibration: fit, stages: vec![] };

    let poses_n = (seconds * 10) as usize;
    let poses: Vec<Vec<f64>> = rig.random(&mut rng, poses_n).samples.into_iter().map(|s| s.q).collect();
    let start = monotonic_ns() + 200_000_000;
    let end = start + seconds * 1_000_000_000;
    let scenario = RobotScenario::new(&rig, poses, Timing::BRISK, start, 7)
        .with_tool_from(poses_n / 2, rig.robot.with_tool(tool_offset(100.0)));

    let dir = std::env::temp_dir().join(format!("ecoself-bench-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let joints: String =
        (1..=6).map(|n| format!("[[can.joints]]\nprotocol = \"odrive\"\nnode_id = {n}\n")).collect();
    let config = Config::parse(
        &format!("state_dir = {dir:?}\ncameras_file = \"unused.json\"\n[can]\ninterface = \"sim\"\n{joints}"),
        std::path::Path::new("bench.toml"),
    )
    .unwrap();
    let sizes: Vec<ImageSize> =
        rig.cameras.iter().map(|c| ImageSize { width: c.width, height: c.height }).collect();
    let (can_tx, can_rx) = mpsc::channel();
    let (det_tx, det_rx) = mpsc::channel();
    let encoder = FrameEncoder::from_config(&config.can).unwrap();
    let producer = std::thread::spawn(move || {
        let mut q = vec![0.0; 6];
        let mut seq = [0u64; 2];
        let mut next_frame = start;
        let mut t = start;
        while t < end {
            let now = monotonic_ns();
            if t > now {
                std::thread::sleep(Duration::from_nanos(t - now));
            }
            scenario.joints_at(t, &mut q);
            for f in encoder.encode(&q) {
                let _ = can_tx.send(RawFrame::new(f.id_word, &f.data, t));
            }
            if t >= next_frame {
                next_frame += daemon::replay::CAMERA_PERIOD_NS;
                for (cam, s) in seq.iter_mut().enumerate() {
                    *s += 1;
                    let mut d = CameraDetections::new(cam as u32, *s, t);
                    scenario.detections_at(t, cam, &mut d);
                    if d.n_markers > 0 {
                        let _ = det_tx.send(d);
                    }
                }
            }
            t += 1_000_000;
        }
        thread_cpu_s()
    });

    let sup = Supervisor::open(&config, rig.cameras.clone(), Some(nominal)).unwrap();
    let mut l = DaemonLoop::new(
        sup,
        config.alignment,
        6,
        2,
        ChannelEncoders { rx: can_rx, mock: MockEncoderSource::new(&config.can).unwrap() },
        ChannelDetections {
            rx: det_rx,
            mock: MockDetectionSource::new(DetectionValidator::new(&sizes, 50_000_000)),
        },
        RecordingModelSink::default(),
    );
    let (cpu0, wall0) = (thread_cpu_s(), Instant::now());
    let mut latencies = Vec::new();
    let (mut alarm, mut published) = (None, None);
    let mut seen = l.supervisor().buffer().next_seq();
    while monotonic_ns() < end + 100_000_000 {
        let events = l.paced_tick(Duration::from_millis(5));
        let now = monotonic_ns();
        let s = l.supervisor();
        for e in s.buffer().since(seen) {
            latencies.push((now - e.time_ns) as f64 * 1e-6);
        }
        seen = s.buffer().next_seq();
        for e in &events {
            match e {
                Event::Alarm { .. } if alarm.is_none() => alarm = Some(Instant::now()),
                Event::Activated { version } if *version > 1 && published.is_none() => {
                    published = Some(Instant::now())
                }
                Event::Transition { to, reason, .. } => {
                    println!("  [{:5.1} s] {to:?}: {reason}", wall0.elapsed().as_secs_f64())
                }
                Event::EstimationFailed { reason } => println!("  estimation failed: {reason}"),
                _ => {}
            }
        }
    }
    let loop_cpu = thread_cpu_s() - cpu0;
    let wall = wall0.elapsed().as_secs_f64();
    let producer_cpu = producer.join().unwrap();
    latencies.sort_by(f64::total_cmp);
    let pct =
        |p: f64| latencies.get(((latencies.len() as f64 - 1.0) * p) as usize).copied().unwrap_or(f64::NAN);
    let c = l.input_counters();
    println!("load: 6 joints @ 1 kHz (ODrive frames), 2 cameras @ 60 Hz, {wall:.1} s");
    println!(
        "  frames decoded {}, detections accepted {}, samples {}, refused moving {}",
        c.can_decoded,
        c.det_accepted,
        latencies.len(),
        l.align_counters().too_fast
    );
    println!("  loop thread CPU: {:.2} % of one core", 100.0 * loop_cpu / wall);
    println!(
        "  process CPU without the producer (loop + estimator): {:.2} % of one core",
        100.0 * (process_cpu_s() - producer_cpu) / wall
    );
    println!(
        "  RSS now {} kB, peak {} kB (process, incl. producer and simulation)",
        status_kb("VmRSS:"),
        status_kb("VmHWM:")
    );
    println!("  detection-to-residual latency: p50 {:.1} ms, p99 {:.1} ms", pct(0.5), pct(0.99));
    println!(
        "  final state {:?}, estimating {}, model {}",
        l.supervisor().state(),
        l.supervisor().estimating(),
        l.supervisor().active().map_or(0, |a| a.version)
    );
    match (alarm, published) {
        (Some(a), Some(p)) => {
            println!("  drift alarm to published model: {:.0} ms", (p - a).as_secs_f64() * 1e3)
        }
        _ => println!("  drift alarm to published model: no promotion (alarm {alarm:?})"),
    }
    let _ = std::fs::remove_dir_all(&dir);
}
