//! `ecoself-sim-detections`: publishes a seeded synthetic robot's camera detections: the
//! sinusoidal I/O scenario, or (`nico-grip`) the simulated Nico arm's grip protocol, which the
//! daemon's end-to-end test kills and restarts as a camera pipeline that crashes.

use std::path::PathBuf;

use clap::{Parser, Subcommand};
use drivers::ipc::{IpcConfig, IpcNode};
use sim::publish::{DetectionStream, NicoGrip, Scenario, Schedule, SineScenario};

/// Publishes synthetic detections over iceoryx2.
#[derive(Parser)]
struct Args {
    #[arg(long, default_value_t = 2)]
    cameras: usize,
    /// Frames per camera per second.
    #[arg(long, default_value_t = 30.0)]
    rate_hz: f64,
    /// Capture-to-publication latency, ms.
    #[arg(long, default_value_t = 20.0)]
    latency_ms: f64,
    /// Number of ticks (default: until killed, or the Nico scenario's end).
    #[arg(long)]
    ticks: Option<u64>,
    /// iceoryx2 root path (default: the daemon's).
    #[arg(long)]
    iox_root: Option<PathBuf>,
    /// iceoryx2 file prefix (default: the daemon's).
    #[arg(long)]
    iox_prefix: Option<String>,
    #[command(subcommand)]
    scenario: Option<Which>,
}

#[derive(Subcommand)]
enum Which {
    /// The built-in sinusoidal scenario (the default).
    Sine {
        #[arg(long, default_value_t = 6)]
        joints: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// The simulated Nico arm's CPA arcs, random poses and tool grip.
    NicoGrip(NicoGrip),
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args = Args::parse();
    let mut ipc = IpcConfig::default();
    if let Some(root) = args.iox_root {
        ipc.root_path = root;
    }
    if let Some(prefix) = args.iox_prefix {
        ipc.prefix = prefix;
    }
    let node = IpcNode::new(&ipc, "ecoself-sim-detections")?;
    let mut stream = DetectionStream::new(&node, args.cameras)?;
    let latency_ns = (args.latency_ms * 1e6).round() as u64;
    let (scenario, ticks): (Box<dyn Scenario>, _) = match args
        .scenario
        .unwrap_or(Which::Sine { joints: 6, seed: 1 })
    {
        Which::Sine { joints, seed } => (Box::new(SineScenario::new(seed, joints, args.cameras)), args.ticks),
        Which::NicoGrip(g) => {
            let s = g.scenario().0;
            let left = s.end_ns().saturating_sub(drivers::clock::monotonic_ns()) as f64 * 1e-9;
            (Box::new(s), args.ticks.or(Some((left * args.rate_hz) as u64)))
        }
    };
    let sent = stream.play(&*scenario, Schedule::new(args.rate_hz, ticks), latency_ns)?;
    eprintln!("ecoself-sim-detections: published {sent} frames");
    Ok(())
}
