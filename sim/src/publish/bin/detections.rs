//! `ecoself-sim-detections`: publishes a seeded synthetic robot's camera detections.

use std::path::PathBuf;

use clap::Parser;
use drivers::ipc::{IpcConfig, IpcNode};
use sim::publish::{DetectionStream, Schedule, SineScenario};

/// Publishes detections of the built-in sinusoidal scenario over iceoryx2.
#[derive(Parser)]
struct Args {
    #[arg(long, default_value_t = 6)]
    joints: usize,
    #[arg(long, default_value_t = 2)]
    cameras: usize,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Frames per camera per second.
    #[arg(long, default_value_t = 30.0)]
    rate_hz: f64,
    /// Capture-to-publication latency, ms.
    #[arg(long, default_value_t = 20.0)]
    latency_ms: f64,
    /// Number of ticks (default: until killed).
    #[arg(long)]
    ticks: Option<u64>,
    /// iceoryx2 root path (default: the daemon's).
    #[arg(long)]
    iox_root: Option<PathBuf>,
    /// iceoryx2 file prefix (default: the daemon's).
    #[arg(long)]
    iox_prefix: Option<String>,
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
    let scenario = SineScenario::new(args.seed, args.joints, args.cameras);
    let latency_ns = (args.latency_ms * 1e6).round() as u64;
    let sent = stream.play(&scenario, Schedule::new(args.rate_hz, args.ticks), latency_ns)?;
    eprintln!("ecoself-sim-detections: published {sent} frames");
    Ok(())
}
