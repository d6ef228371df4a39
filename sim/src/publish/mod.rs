//! Synthetic publishers (feature `publish`): processes that play a simulated robot onto the
//! daemon's real inputs, deterministically from a seed: encoder frames onto a CAN interface
//! in a preset protocol, and camera detections over iceoryx2 at a given rate and latency.
//!
//! What they play comes from a [`Scenario`]: joint readings and detections as functions of
//! CLOCK_MONOTONIC time. Every process evaluating the same scenario (same seed) at the same
//! instant gets the same values, so the encoder and camera publishers agree without talking
//! to each other. [`SineScenario`] exercises the I/O paths; [`RobotScenario`] plays the simulated
//! robot (CPA arcs, random poses, a tool grip) for the daemon's end-to-end tests and demo.

mod can;
mod detections;
mod driven;
mod nico;
mod recording;
mod robot;
mod scenario;
mod schedule;

pub use can::{sending_time_ns, CanPublishError, CanPublisher, Protocol};
pub use detections::DetectionStream;
pub use driven::{pose_for, Driven};
pub use nico::NicoGrip;
pub use recording::{Recording, RecordingError};
pub use robot::{RobotScenario, Timing};
pub use scenario::{Scenario, SineScenario};
pub use schedule::Schedule;
