//! Feature `replay`: the daemon loop on the in-process mock drivers, fed by a simulated robot
//! (`sim::publish::RobotScenario`): encoder frames at 1 kHz through the real CAN frame
//! decoder, camera detections at 60 Hz through the real validator. Used by the end-to-end
//! tests (in virtual time, each estimation waited for) and by the demo (in real time, the
//! estimator running alongside as in the service).

use std::time::Duration;

use calib::camera::Camera;
use drivers::can::{FrameEncoder, RawFrame};
use drivers::clock::monotonic_ns;
use drivers::ipc::{DetectionValidator, ImageSize};
use drivers::mock::{MockDetectionSource, MockEncoderSource, RecordingModelSink};
use shm_types::CameraDetections;
use sim::publish::{RobotScenario, Scenario};

use crate::config::Config;
use crate::persist::PersistError;
use crate::run::DaemonLoop;
use crate::supervisor::{Event, Supervisor};

const MS: u64 = 1_000_000;
/// Camera frame period (60 Hz).
pub const CAMERA_PERIOD_NS: u64 = 16_666_667;
/// Detections may lead the clock by this much in the validator.
const MAX_FUTURE_NS: u64 = 50_000_000;

pub type MockLoop = DaemonLoop<MockEncoderSource, MockDetectionSource, RecordingModelSink>;

/// Why a replay could not run.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error(transparent)]
    Persist(#[from] PersistError),
    #[error(transparent)]
    Can(#[from] drivers::can::ConfigError),
}

/// The loop on the mock drivers for `config`, resuming from its state directory.
pub fn mock_loop(config: &Config, cameras: Vec<Camera>) -> Result<MockLoop, ReplayError> {
    let sizes: Vec<ImageSize> =
        cameras.iter().map(|c| ImageSize { width: c.width, height: c.height }).collect();
    let n = cameras.len();
    let sup = Supervisor::open(config, cameras, None)?;
    Ok(DaemonLoop::new(
        sup,
        config.alignment,
        config.can.joints.len(),
        n,
        MockEncoderSource::new(&config.can)?,
        MockDetectionSource::new(DetectionValidator::new(&sizes, MAX_FUTURE_NS)),
        RecordingModelSink::default(),
    ))
}

/// How time passes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pace {
    /// As fast as possible; each estimation (and latency estimate) is waited for as soon as
    /// it is submitted, so results do not depend on the machine.
    Virtual,
    /// Scenario time is CLOCK_MONOTONIC: the player sleeps until each millisecond is due and
    /// the estimator runs alongside.
    RealTime,
}

/// Plays a scenario into a loop, one tick per millisecond.
pub struct Player {
    encoder: FrameEncoder,
    seq: Vec<u64>,
    next_frame_ns: u64,
    pace: Pace,
    /// Every event, with the sample count when it happened.
    pub events: Vec<(u64, Event)>,
}

impl Player {
    /// A player whose first camera frame is at `start_ns`.
    pub fn new(config: &Config, start_ns: u64, pace: Pace) -> Result<Player, ReplayError> {
        Ok(Player {
            encoder: FrameEncoder::from_config(&config.can)?,
            seq: Vec::new(),
            next_frame_ns: start_ns,
            pace,
            events: Vec::new(),
        })
    }

    /// Plays `[from, to)`; `camera_off` silences the cameras over a time range; `on_tick`
    /// sees the loop and the tick's events after every tick.
    pub fn play(
        &mut self,
        l: &mut MockLoop,
        s: &RobotScenario,
        from: u64,
        to: u64,
        camera_off: Option<(u64, u64)>,
        mut on_tick: impl FnMut(&MockLoop, &[Event]),
    ) {
        let cameras = s.cameras().len();
        self.seq.resize(cameras, 0);
        let mut q = vec![0.0; s.joints()];
        for t in (from..to).step_by(MS as usize) {
            if self.pace == Pace::RealTime {
                let now = monotonic_ns();
                if t > now {
                    std::thread::sleep(Duration::from_nanos(t - now));
                }
            }
            s.joints_at(t, &mut q);
            for f in self.encoder.encode(&q) {
                l.encoders_mut().push(RawFrame::new(f.id_word, &f.data, t));
            }
            if t >= self.next_frame_ns {
                self.next_frame_ns += CAMERA_PERIOD_NS;
                let silent = camera_off.is_some_and(|(a, b)| (a..b).contains(&t));
                for cam in 0..cameras {
                    self.seq[cam] += 1;
                    let mut d = CameraDetections::new(cam as u32, self.seq[cam], s.stamp_ns(t));
                    s.detections_at(t, cam, &mut d);
                    if !silent && d.n_markers > 0 {
                        l.detections_mut().push(d);
                    }
                }
            }
            let mut events = l.tick(Duration::ZERO);
            if self.pace == Pace::Virtual && l.supervisor().estimating() {
                l.supervisor_mut().wait_estimator(Duration::from_secs(120));
                events.extend(l.tick(Duration::ZERO));
            }
            if self.pace == Pace::Virtual {
                l.wait_latency(Duration::from_secs(60));
            }
            on_tick(l, &events);
            let n = l.supervisor().samples_total();
            self.events.extend(events.into_iter().map(|e| (n, e)));
        }
    }
}
