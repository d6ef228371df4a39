//! Synthetic publishers (feature `publish`): processes that play a simulated robot onto the
//! daemon's real inputs, deterministically from a seed: encoder frames onto a CAN interface
//! in a preset protocol, and camera detections over iceoryx2 at a given rate and latency.
//!
//! What they play comes from a [`Scenario`]: joint readings and detections as functions of
//! CLOCK_MONOTONIC time. Every process evaluating the same scenario (same seed) at the same
//! instant gets the same values, so the encoder and camera publishers agree without talking
//! to each other. [`SineScenario`] is the built-in one; the simulated robot plugs in by
//! implementing the trait.

mod can;
mod detections;
mod scenario;
mod schedule;

pub use can::{CanPublishError, CanPublisher, Protocol};
pub use detections::DetectionStream;
pub use scenario::{Scenario, SineScenario};
pub use schedule::Schedule;
