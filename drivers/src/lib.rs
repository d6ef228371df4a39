//! ecoselfd's I/O: SocketCAN joint encoders in, iceoryx2 camera detections in, the model,
//! predictions and status out.
//!
//! Every timestamp leaving this crate is CLOCK_MONOTONIC nanoseconds ([`clock`]).

pub mod can;
pub mod clock;
pub mod ipc;
pub mod placement;
pub mod scripted;
pub mod source;

#[cfg(feature = "mock")]
pub mod mock;
