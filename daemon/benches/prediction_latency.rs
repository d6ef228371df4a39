//! Prediction latency from another process: the daemon's loop under its full input load
//! (`common::Load`: 6 joints at 1 kHz, two cameras at 60 Hz, a tool gripped halfway, so an
//! adaptation runs and a new model is handed to the prediction thread) with the prediction
//! service as `ecoselfd` runs it (`PredictionService`, its own thread and node), and a
//! client in a child process (this program again, `--client`) asking at 1 kHz through
//! `PredictionClient`. The client times each round trip (send to reply in hand) and prints
//! p50/p99/p99.9/max; this process prints the loop thread's CPU.
//!
//! Before the client, a floor client measures the platform's own round trip between two
//! processes (a byte over pipes, nothing of ecoself or iceoryx2) under the same load.
//!
//!     cargo bench -p daemon --bench prediction_latency [-- SECONDS] [--realtime-priority=N]
//!         [--client-realtime-priority=M] [--cpu=C]
//!
//! `N` is the daemon's `prediction.realtime_priority` (and the floor's echo process runs
//! at it too); `M` puts both clients under SCHED_FIFO, as a controller's update loop runs
//! (ros2_control's controller manager asks for priority 50); `C` is the daemon's
//! `prediction.cpus = [C]`, with both clients and the echo on that CPU too, as a
//! controller on an isolated core with the prediction thread beside it.

mod common;

use std::process::Command;
use std::time::{Duration, Instant};

use common::{process_cpu_s, quantile, status_kb, thread_cpu_s, Load};
use daemon::snapshot::ModelPredictor;
use daemon::supervisor::Event;
use drivers::clock::monotonic_ns;
use drivers::ipc::{IpcConfig, IpcNode, PredictionClient, PredictionService, Predictor};
use drivers::placement::ThreadPlacement;
use shm_types::{PredictionRequest, PredictionStatus};

/// Request period of the client.
const PERIOD: Duration = Duration::from_millis(1);

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let flag = |name: &str| args.iter().find_map(|a| a.strip_prefix(name)).map(|v| v.parse::<u8>().unwrap());
    // The daemon's `[prediction]` configuration, and the clients' placement.
    let cpus: Vec<usize> = flag("--cpu=").map(usize::from).into_iter().collect();
    let server = ThreadPlacement { fifo_priority: flag("--realtime-priority="), cpus: cpus.clone() };
    let client_placement = ThreadPlacement { fifo_priority: flag("--client-realtime-priority="), cpus };
    if let Some(i) = args.iter().position(|a| a == "--client") {
        client_placement.apply().unwrap();
        let config = IpcConfig { root_path: args[i + 1].clone().into(), prefix: args[i + 2].clone() };
        return client(&config, args[i + 3].parse().unwrap());
    }
    if let Some(i) = args.iter().position(|a| a == "--floor") {
        client_placement.apply().unwrap();
        return floor(args[i + 1].parse().unwrap(), &placement_args(&args));
    }
    if args.iter().any(|a| a == "--echo") {
        server.apply().unwrap();
        return echo();
    }
    let seconds: u64 = args.iter().skip(1).find_map(|a| a.parse().ok()).unwrap_or(20);
    let ipc = drivers::mock::isolated_ipc("predlat");
    let Load { daemon: mut l, end_ns, producer, state_dir: _dir } = Load::start(FLOOR_SECONDS + seconds + 1);
    // The daemon starts from the nominal model (version 1), as `ecoselfd` with `nominal_model`.
    let predictor = |l: &common::BenchLoop| {
        let a = l.supervisor().active().expect("an active model");
        Box::new(ModelPredictor::new(a.version, &a.calibration))
    };
    // The predictor's own cost, in this thread, for comparison with the round trip.
    let mut alone = predictor(&l);
    let mut compute_us: Vec<f64> = (0..2000u64)
        .map(|i| {
            let t0 = Instant::now();
            std::hint::black_box(alone.predict(&request_q(i)));
            t0.elapsed().as_secs_f64() * 1e6
        })
        .collect();
    compute_us.sort_by(f64::total_cmp);
    println!(
        "prediction compute alone (ModelPredictor, 6 joints, 2 cameras, covariance): p50 {:.1} µs, p99 {:.1} µs",
        quantile(&compute_us, 0.5),
        quantile(&compute_us, 0.99)
    );
    let predictions = PredictionService::spawn(&ipc, "ecoselfd-predictions", predictor(&l), server).unwrap();
    let placement = placement_args(&args);
    let spawn = |args: &[&str]| {
        Command::new(std::env::current_exe().unwrap()).args(args).args(&placement).spawn().unwrap()
    };
    // First the platform's floor under the same load, then the prediction client.
    let mut floor = Some(spawn(&["--floor", &FLOOR_SECONDS.to_string()]));
    let mut child = None;
    let (cpu0, process0, wall0) = (thread_cpu_s(), process_cpu_s(), Instant::now());
    let mut promoted = 0;
    while monotonic_ns() < end_ns {
        let events = l.paced_tick(Duration::from_millis(5));
        if events.iter().any(|e| matches!(e, Event::Activated { .. })) {
            predictions.set_predictor(predictor(&l));
            promoted += 1;
        }
        if floor.as_mut().is_some_and(|f| f.try_wait().unwrap().is_some()) {
            assert!(floor.take().unwrap().wait().unwrap().success(), "floor client failed");
            child = Some(spawn(&[
                "--client",
                ipc.root_path.to_str().unwrap(),
                &ipc.prefix,
                &seconds.to_string(),
            ]));
        }
    }
    let mut child = child.expect("the floor client ended before the load did");
    let loop_cpu = thread_cpu_s() - cpu0;
    let wall = wall0.elapsed().as_secs_f64();
    let process_cpu = process_cpu_s() - process0;
    let status = child.wait().unwrap();
    let producer_cpu = producer.join().unwrap();
    let c = l.input_counters();
    println!(
        "daemon: frames decoded {}, detections accepted {}, samples {}, models handed to the prediction thread {promoted}",
        c.can_decoded,
        c.det_accepted,
        l.supervisor().samples_total()
    );
    println!("  loop thread CPU: {:.2} % of one core over {wall:.1} s", 100.0 * loop_cpu / wall);
    println!(
        "  process CPU without the producer (loop, prediction thread, estimator): {:.2} % of one core; peak RSS {} kB",
        100.0 * (process_cpu - producer_cpu) / wall,
        status_kb("VmHWM:")
    );
    drop(predictions);
    drop(l);
    let left = drivers::mock::discard_isolated(&ipc);
    assert!(left.is_empty(), "left behind: {left:?}");
    assert!(status.success(), "client: {status}");
}

/// How long the platform's floor is measured before the prediction client starts.
const FLOOR_SECONDS: u64 = 5;

/// The platform's floor for a round trip between two processes, with nothing of ecoself or
/// iceoryx2 in it: one byte to an echo process over a pipe and back over another, at 1 kHz,
/// timed like the prediction client. Two wake-ups across processes, as a prediction has;
/// what a prediction takes beyond this is ecoself's and iceoryx2's.
fn floor(seconds: u64, placement_args: &[String]) {
    use std::io::{Read, Write};
    let mut echo = Command::new(std::env::current_exe().unwrap())
        .arg("--echo")
        .args(placement_args)
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let (mut to, mut from) = (echo.stdin.take().unwrap(), echo.stdout.take().unwrap());
    let mut byte = [0u8; 1];
    to.write_all(&byte).unwrap();
    from.read_exact(&mut byte).unwrap();
    let n = seconds * 1000;
    let mut rtt_us = Vec::with_capacity(n as usize);
    let mut next = Instant::now();
    for i in 0..n {
        next += PERIOD;
        if let Some(rest) = next.checked_duration_since(Instant::now()) {
            std::thread::sleep(rest);
        }
        let t0 = Instant::now();
        to.write_all(&[i as u8]).unwrap();
        from.read_exact(&mut byte).unwrap();
        rtt_us.push(t0.elapsed().as_secs_f64() * 1e6);
        assert_eq!(byte[0], i as u8);
    }
    drop(to);
    assert!(echo.wait().unwrap().success());
    print_quantiles(
        &format!("platform floor (one byte over two pipes to another process and back), {n} at 1 kHz"),
        rtt_us,
    );
}

/// The other end of [`floor`]: echoes each byte until its input closes.
fn echo() {
    use std::io::{Read, Write};
    let (mut input, mut output) = (std::io::stdin().lock(), std::io::stdout().lock());
    let mut byte = [0u8; 1];
    while input.read_exact(&mut byte).is_ok() {
        output.write_all(&byte).unwrap();
        output.flush().unwrap();
    }
}

/// The placement flags of this program's arguments, for the processes it starts.
fn placement_args(args: &[String]) -> Vec<String> {
    args.iter().filter(|a| a.starts_with("--") && a.contains('=')).cloned().collect()
}

/// Prints `label: p50 …, p99 …, p99.9 …, max …` of round trips in µs.
fn print_quantiles(label: &str, mut rtt_us: Vec<f64>) {
    rtt_us.sort_by(f64::total_cmp);
    let p = |x: f64| quantile(&rtt_us, x);
    println!(
        "{label}: p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs, max {:.1} µs",
        p(0.5),
        p(0.99),
        p(0.999),
        rtt_us.last().copied().unwrap_or(f64::NAN)
    );
}

/// The readings of request `i`: every joint moving, within the arm's limits.
fn request_q(i: u64) -> Vec<f64> {
    (0..6).map(|j| 0.3 * ((i as f64) * 1e-3 + j as f64).sin()).collect()
}

/// Asks at 1 kHz for `seconds` after the first answer, with readings that change per request.
fn client(config: &IpcConfig, seconds: u64) {
    let node = IpcNode::new(config, "controller").unwrap();
    let client = PredictionClient::new(&node).unwrap();
    let q = request_q;
    // The first round trip connects client and server; it is not timed.
    let first = client.request(&PredictionRequest::new(0, &q(0)), Duration::from_secs(5)).unwrap();
    assert!(first.is_some(), "no first reply within 5 s");
    let n = seconds * 1000;
    let mut rtt_us = Vec::with_capacity(n as usize);
    let mut next = Instant::now();
    let mut versions = std::collections::BTreeSet::new();
    for i in 1..=n {
        next += PERIOD;
        if let Some(rest) = next.checked_duration_since(Instant::now()) {
            std::thread::sleep(rest);
        }
        let request = PredictionRequest::new(i, &q(i));
        let t0 = Instant::now();
        let reply = client.request(&request, Duration::from_secs(1)).unwrap().expect("reply within 1 s");
        rtt_us.push(t0.elapsed().as_secs_f64() * 1e6);
        assert_eq!(reply.request_id, i);
        assert_eq!(PredictionStatus::from_code(reply.status), Some(PredictionStatus::Ok));
        versions.insert(reply.model_version);
    }
    print_quantiles(
        &format!("prediction round trip from another process, {n} requests at 1 kHz (models {versions:?})"),
        rtt_us,
    );
}
