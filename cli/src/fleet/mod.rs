//! The fleet side (cargo feature `fleet`, off by default so the default build stays free of
//! Zenoh): `ecoself bridge` puts one robot's daemon on Zenoh, `ecoself fleet` reads every
//! bridged robot (docs/fleet.md).

mod bridge;
mod client;
mod config;
mod keys;

pub use bridge::{run as bridge, BridgeArgs};
pub use client::{run as fleet, FleetArgs};
