//! `ecoself-sim-can`: plays a seeded synthetic robot's encoders onto a CAN interface.

use clap::{Parser, ValueEnum};
use sim::publish::{CanPublisher, Protocol, Schedule, SineScenario};

#[derive(Clone, Copy, ValueEnum)]
enum ProtocolArg {
    Cia402,
    Odrive,
}

/// Sends encoder frames of the built-in sinusoidal scenario (joint j = drive node j + 1).
#[derive(Parser)]
struct Args {
    /// CAN interface, e.g. vcan0.
    #[arg(long)]
    interface: String,
    #[arg(long, value_enum, default_value = "cia402")]
    protocol: ProtocolArg,
    #[arg(long, default_value_t = 6)]
    joints: usize,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Readings per joint per second.
    #[arg(long, default_value_t = 100.0)]
    rate_hz: f64,
    /// Number of ticks to send (default: until killed).
    #[arg(long)]
    ticks: Option<u64>,
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args = Args::parse();
    let protocol = match args.protocol {
        ProtocolArg::Cia402 => Protocol::Cia402,
        ProtocolArg::Odrive => Protocol::Odrive,
    };
    let publisher = CanPublisher::new(&protocol.config(&args.interface, args.joints))?;
    let scenario = SineScenario::new(args.seed, args.joints, 0);
    let sent = publisher.play(&scenario, Schedule::new(args.rate_hz, args.ticks))?;
    eprintln!("ecoself-sim-can: sent {sent} frames on {}", args.interface);
    Ok(())
}
