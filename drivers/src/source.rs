//! The small traits the daemon loop sees its I/O through, so the same loop runs on real CAN,
//! on vcan in the test VM, and on the in-process mocks of the `mock` feature.

use std::time::Duration;

use shm_types::{CameraDetections, InputCounters, ModelSnapshot};

use crate::can::{CanEncoderDriver, JointReading};
use crate::ipc::{DetectionSubscriber, IpcError, ModelPublisher};

/// Timestamped joint readings.
pub trait EncoderSource {
    /// Waits up to `timeout` for input, appends decoded readings to `out`, returns the number
    /// of frames processed (decoded or rejected).
    fn poll(&mut self, timeout: Duration, out: &mut Vec<JointReading>) -> usize;
    /// Decoded / rejected / interruption counts.
    fn counters(&self) -> InputCounters;
}

/// Validated camera detections.
pub trait DetectionSource {
    /// Appends every valid frame received since the last call to `out`; returns the number of
    /// frames received (valid or not).
    fn poll(&mut self, out: &mut Vec<CameraDetections>) -> Result<usize, IpcError>;
    /// Accepted / rejected counts.
    fn counters(&self) -> InputCounters;
}

/// Where promoted models go.
pub trait ModelSink {
    /// Makes `model` the one controllers see.
    fn publish(&mut self, model: &ModelSnapshot) -> Result<(), IpcError>;
}

impl EncoderSource for CanEncoderDriver {
    fn poll(&mut self, timeout: Duration, out: &mut Vec<JointReading>) -> usize {
        CanEncoderDriver::poll(self, timeout, out)
    }
    fn counters(&self) -> InputCounters {
        CanEncoderDriver::counters(self)
    }
}

impl DetectionSource for DetectionSubscriber {
    fn poll(&mut self, out: &mut Vec<CameraDetections>) -> Result<usize, IpcError> {
        DetectionSubscriber::poll(self, out)
    }
    fn counters(&self) -> InputCounters {
        DetectionSubscriber::counters(self)
    }
}

impl ModelSink for ModelPublisher {
    fn publish(&mut self, model: &ModelSnapshot) -> Result<(), IpcError> {
        ModelPublisher::publish(self, model)
    }
}
