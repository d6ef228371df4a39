//! A fleet through one Zenoh router (issue 15): ROBOTS simulated robots, each its own Zenoh
//! session in client mode as `ecoself bridge` would be, put a status message (the size of a
//! real one) on `ecoself/ROBOT/status` once a second and a model JSON (the Nico arm with its
//! stereo rig) on `ecoself/ROBOT/model` once a minute, spread evenly over the second and the
//! minute; one fleet client subscribed to `ecoself/*/status` and `ecoself/*/model` measures
//! each message's latency from its put (the message's `time_unix_ms`, the same host's clock)
//! to its arrival. The router is this bench re-executed with `--router` (Zenoh's router mode,
//! TCP on loopback), so its CPU time and peak resident set are its own (`/proc/PID`).
//!
//! `cargo bench -p ecoself-cli --features fleet --bench fleet_router [-- ROBOTS SECONDS]`
//! (default 100 robots, 130 s: two model changes of every robot; the first 10 s are warm-up).

use std::collections::BinaryHeap;
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use zenoh::Wait;

const WARM_UP: Duration = Duration::from_secs(10);

fn main() {
    let args: Vec<String> = std::env::args().skip(1).filter(|a| a != "--bench").collect();
    if args.first().map(String::as_str) == Some("--router") {
        router(&args[1]);
    }
    let robots: usize = args.first().map_or(100, |a| a.parse().expect("ROBOTS"));
    let seconds: u64 = args.get(1).map_or(130, |a| a.parse().expect("SECONDS"));
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut router = Command::new(std::env::current_exe().unwrap())
        .args(["--router", &endpoint])
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(router.stdout.as_mut().unwrap()).read_line(&mut line).unwrap();
    assert_eq!(line.trim(), "router up");

    let latencies: Arc<Mutex<[Vec<f64>; 2]>> = Arc::default();
    let fleet = session("client", &endpoint);
    // Messages put from this time on (unix ms, as f64 bits) are measured.
    let measuring = Arc::new(std::sync::atomic::AtomicU64::new(f64::INFINITY.to_bits()));
    let subscribers: Vec<_> = [("status", 0), ("model", 1)]
        .into_iter()
        .map(|(topic, k)| {
            let (lat, on) = (latencies.clone(), measuring.clone());
            fleet
                .declare_subscriber(format!("ecoself/*/{topic}"))
                .callback(move |sample| {
                    let text = sample.payload().try_to_string().unwrap().into_owned();
                    let m: serde_json::Value = serde_json::from_str(&text).unwrap();
                    let sent = m["time_unix_ms"].as_f64().unwrap();
                    if sent >= f64::from_bits(on.load(std::sync::atomic::Ordering::Relaxed)) {
                        lat.lock().unwrap()[k].push(unix_ms() - sent);
                    }
                })
                .wait()
                .unwrap()
        })
        .collect();

    let model_text = {
        let rig = sim::sampling::Rig::nico_stereo(sim::sampling::Noise::realistic());
        let model = calib::model::Model { chain: rig.robot.chain.clone(), cameras: rig.cameras.clone() };
        let dim = model.dim();
        let cal = calib::pipeline::Calibration {
            model,
            stages: vec![],
            covariance: None,
            pinned: vec![false; dim],
        };
        calib::formats::json::write_model(&cal, 7, 6)
    };
    let sessions: Vec<zenoh::Session> = (0..robots).map(|_| session("client", &endpoint)).collect();
    let publishers: Vec<[zenoh::pubsub::Publisher; 2]> = sessions
        .iter()
        .enumerate()
        .map(|(r, s)| {
            ["status", "model"].map(|t| s.declare_publisher(format!("ecoself/robot-{r}/{t}")).wait().unwrap())
        })
        .collect();
    // (due, robot, kind): status every second, the model every minute, spread evenly.
    let mut due: BinaryHeap<std::cmp::Reverse<(Duration, usize, usize)>> = BinaryHeap::new();
    for r in 0..robots {
        due.push(std::cmp::Reverse((Duration::from_secs(1) * r as u32 / robots as u32, r, 0)));
        due.push(std::cmp::Reverse((Duration::from_secs(60) * r as u32 / robots as u32, r, 1)));
    }
    let start = Instant::now();
    let (mut sent, mut bytes, mut cpu0) = ([0u64; 2], [0u64; 2], None);
    while let Some(std::cmp::Reverse((at, r, kind))) = due.pop() {
        if at > Duration::from_secs(seconds) {
            break;
        }
        if cpu0.is_none() && at >= WARM_UP {
            cpu0 = Some((cpu_seconds(router.id()), Instant::now()));
            measuring.store(unix_ms().to_bits(), std::sync::atomic::Ordering::Relaxed);
        }
        std::thread::sleep(at.saturating_sub(start.elapsed()));
        let text = match kind {
            0 => status_message(r, sent[0]),
            _ => format!("{{\"time_unix_ms\":{},\"model\":{model_text}}}", unix_ms()),
        };
        if cpu0.is_some() {
            sent[kind] += 1;
            bytes[kind] += text.len() as u64;
        }
        publishers[r][kind].put(text).wait().unwrap();
        due.push(std::cmp::Reverse((at + Duration::from_secs(if kind == 0 { 1 } else { 60 }), r, kind)));
    }
    // The last messages arrive.
    std::thread::sleep(Duration::from_millis(500));
    let (cpu_start, t0) = cpu0.expect("longer than the warm-up");
    let cpu = (cpu_seconds(router.id()) - cpu_start) / t0.elapsed().as_secs_f64();
    let (rss, peak) = (status_kb(router.id(), "VmRSS:"), status_kb(router.id(), "VmHWM:"));
    drop(subscribers);
    let mut lat = latencies.lock().unwrap().clone();
    println!(
        "{robots} robots through one router, {:.0} s measured after {} s of warm-up:",
        t0.elapsed().as_secs_f64(),
        WARM_UP.as_secs()
    );
    for (k, name) in ["status (1 Hz each)", "model (1/min each)"].iter().enumerate() {
        let l = &mut lat[k];
        l.sort_by(f64::total_cmp);
        let q = |p: f64| l.get(((l.len() as f64 - 1.0) * p).round() as usize).copied().unwrap_or(f64::NAN);
        println!(
            "  {name}: {} sent ({:.1} kB each), {} received; latency p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms",
            sent[k],
            bytes[k] as f64 / sent[k].max(1) as f64 / 1e3,
            l.len(),
            q(0.5),
            q(0.99),
            q(1.0)
        );
    }
    println!("  router: {:.2} % of one core, resident {rss} kB (peak {peak} kB)", cpu * 100.0);
    router.kill().unwrap();
    router.wait().unwrap();
}

/// Runs a router on `endpoint` until killed.
fn router(endpoint: &str) -> ! {
    let _router = session_with("router", &[], &[endpoint.to_owned()]);
    println!("router up");
    loop {
        std::thread::sleep(Duration::from_secs(3600));
    }
}

fn session(mode: &str, endpoint: &str) -> zenoh::Session {
    session_with(mode, &[endpoint.to_owned()], &[])
}

fn session_with(mode: &str, connect: &[String], listen: &[String]) -> zenoh::Session {
    let mut c = zenoh::Config::default();
    let list = |v: &[String]| serde_json::to_string(v).unwrap();
    c.insert_json5("mode", &format!("{mode:?}")).unwrap();
    c.insert_json5("connect/endpoints", &list(connect)).unwrap();
    c.insert_json5("listen/endpoints", &list(listen)).unwrap();
    c.insert_json5("scouting/multicast/enabled", "false").unwrap();
    zenoh::open(c).wait().unwrap()
}

/// A status message as `ecoself bridge` puts it, with `ecoself status --json`'s keys.
fn status_message(robot: usize, seq: u64) -> String {
    serde_json::json!({
        "robot": format!("robot-{robot}"), "seq": seq, "bridge_started_unix_ms": 0, "time_unix_ms": unix_ms(),
        "status": {
            "state": "monitoring", "model_version": 7, "previous_version": 6, "candidate_version": 0,
            "alarms": 1, "last_alarm_delay_samples": 5, "camera_latency_ms": 30.0, "camera_latency_sigma_ms": 0.2,
            "samples_total": 123456, "samples_buffered": 2000, "recent_residual_px": 0.85,
            "estimations_finished": 3,
            "can": {"decoded": 123456789, "malformed": 0, "unknown_id": 0, "error_frames": 0, "bus_off": 0,
                    "interruptions": 0, "rx_overflow": 0},
            "detections": {"accepted": 1234567, "malformed": 0, "non_finite": 0, "out_of_image": 0,
                           "unknown_camera": 0, "time_backwards": 0, "time_future": 0, "seq_lost": 0},
            "faults": {"persist_failures": 0, "estimation_failures": 0, "estimation_panics": 0,
                       "estimator_restarts": 0},
        }
    })
    .to_string()
}

fn unix_ms() -> f64 {
    SystemTime::now().duration_since(UNIX_EPOCH).unwrap().as_secs_f64() * 1e3
}

/// User + system CPU seconds of process `pid` (`/proc/PID/stat`).
fn cpu_seconds(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
    let fields: Vec<&str> = stat.rsplit(')').next().unwrap().split_whitespace().collect();
    // SAFETY: sysconf only reads a system constant.
    let tick = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
    (fields[11].parse::<f64>().unwrap() + fields[12].parse::<f64>().unwrap()) / tick
}

/// A kB figure of `/proc/PID/status` (`VmRSS:`, `VmHWM:`).
fn status_kb(pid: u32, key: &str) -> u64 {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    s.lines()
        .find_map(|l| l.strip_prefix(key))
        .and_then(|v| v.split_whitespace().next()?.parse().ok())
        .unwrap_or(0)
}
