//! Load benchmark: the daemon loop in real time with 6 joints at 1 kHz and two cameras at
//! 60 Hz, as the service runs it (one loop thread ticking every 5 ms, `DaemonLoop::paced_tick`, the
//! estimator on its own thread), fed by `common::Load`. Prints: CPU of the loop thread (and the
//! process), peak RSS, detection-to-residual latency p50/p99, time from drift alarm to the
//! published model.
//!
//!     cargo bench -p daemon --bench load [-- SECONDS]

mod common;

use std::time::{Duration, Instant};

use common::{process_cpu_s, quantile, status_kb, thread_cpu_s, Load};
use daemon::supervisor::Event;
use drivers::clock::monotonic_ns;

fn main() {
    let seconds: u64 = std::env::args().skip(1).find_map(|a| a.parse().ok()).unwrap_or(30);
    let Load { daemon: mut l, end_ns: end, producer, state_dir: _dir, .. } = Load::start(seconds);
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
    let pct = |p: f64| quantile(&latencies, p);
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
}
