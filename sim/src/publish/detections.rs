//! Camera detections over iceoryx2.

use drivers::ipc::{DetectionPublisher, IpcError, IpcNode};
use shm_types::CameraDetections;

use super::{Scenario, Schedule};

/// Publishes every camera's view of a scenario.
pub struct DetectionStream {
    publisher: DetectionPublisher,
    seq: Vec<u64>,
}

impl DetectionStream {
    /// Opens the detection service on `node` for `cameras` cameras.
    pub fn new(node: &IpcNode, cameras: usize) -> Result<Self, IpcError> {
        Ok(Self { publisher: DetectionPublisher::new(node)?, seq: vec![0; cameras] })
    }

    /// Plays `scenario`: each tick of `schedule` is a publication; its frames were captured
    /// `latency_ns` earlier and carry that capture time as the scenario stamps it
    /// ([`Scenario::stamp_ns`]), as a camera pipeline's output would. A frame the scenario
    /// drops ([`Scenario::dropped`]) is not published but still counts in its camera's
    /// sequence numbers, so the gap shows as a lost frame does.
    /// Returns the number of frames published.
    pub fn play(
        &mut self,
        scenario: &dyn Scenario,
        mut schedule: Schedule,
        latency_ns: u64,
    ) -> Result<u64, IpcError> {
        let mut published = 0;
        while let Some(t) = schedule.wait() {
            published += self.publish_at(scenario, t, latency_ns)?;
        }
        Ok(published)
    }

    /// One publication of [`DetectionStream::play`], at `t_ns`: for a caller that decides
    /// itself when to stop. Returns the number of frames published.
    pub fn publish_at(
        &mut self,
        scenario: &dyn Scenario,
        t_ns: u64,
        latency_ns: u64,
    ) -> Result<u64, IpcError> {
        self.publisher.tick()?;
        let capture_ns = t_ns.saturating_sub(latency_ns);
        let mut published = 0;
        for camera in 0..self.seq.len() {
            if scenario.dropped(capture_ns, camera) {
                self.seq[camera] += 1;
                continue;
            }
            let mut d = CameraDetections::new(camera as u32, self.seq[camera], scenario.stamp_ns(capture_ns));
            scenario.detections_at(capture_ns, camera, &mut d);
            self.publisher.publish(&d)?;
            self.seq[camera] += 1;
            published += 1;
        }
        Ok(published)
    }
}
