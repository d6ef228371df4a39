//! Feature `simulate`: the daemon loop on the in-process mock drivers, fed by a simulated robot
//! (`sim::publish::RobotScenario`): encoder frames at 1 kHz through the real CAN frame
//! decoder, camera detections at 60 Hz through the real validator. Used by the end-to-end
//! tests (in virtual time, each estimation waited for) and by the demo (in real time, the
//! estimator running alongside as in the service).

use std::time::Duration;

use calib::camera::Camera;
use drivers::can::{FrameEncoder, RawFrame};
use drivers::clock::monotonic_ns;
use recording::Recorder;
use shm_types::CameraDetections;
use sim::publish::{RobotScenario, Scenario};

use crate::config::Config;
use crate::estimator::{Estimator, Job, Outcome};
use crate::replay::{scripted_loop, scripted_loop_with, LoopError, ScriptedLoop};
use crate::supervisor::{Event, Parts};
use crate::worker::Done;

const MS: u64 = 1_000_000;
/// Camera frame period (60 Hz).
pub const CAMERA_PERIOD_NS: u64 = 16_666_667;
pub type MockLoop = ScriptedLoop;

/// The loop on the scripted drivers for `config`, resuming from its state directory.
pub fn mock_loop(config: &Config, cameras: Vec<Camera>) -> Result<MockLoop, LoopError> {
    scripted_loop(config, cameras, None)
}

/// [`mock_loop`] with an estimator whose every result is taken `ticks` loop ticks (scenario
/// milliseconds) after its job was handed over, waited for then: an estimator alongside that
/// is slower than the poses come, as in a live run, but landing after the same samples on
/// every machine however loaded (a recording's replay must follow such a run's timing).
pub fn lagging_loop(config: &Config, cameras: Vec<Camera>, ticks: u32) -> Result<MockLoop, LoopError> {
    let mut parts = Parts::for_config(config)?;
    parts.estimator = Box::new(Lagging { inner: parts.estimator, ticks, left: 0 });
    scripted_loop_with(config, cameras, None, parts)
}

/// The estimator of [`lagging_loop`]: the loop asks for a result once per tick.
struct Lagging {
    inner: Box<dyn Estimator>,
    ticks: u32,
    left: u32,
}

impl Estimator for Lagging {
    fn submit(&mut self, job: Job) -> Result<(), Job> {
        self.inner.submit(job)?;
        self.left = self.ticks;
        Ok(())
    }
    fn busy(&self) -> bool {
        self.inner.busy()
    }
    fn try_result(&mut self) -> Option<Done<Outcome>> {
        if !self.inner.busy() {
            return None;
        }
        if self.left > 0 {
            self.left -= 1;
            return None;
        }
        self.inner.wait_result(Duration::from_secs(600))
    }
    fn wait_result(&mut self, timeout: Duration) -> Option<Done<Outcome>> {
        self.inner.wait_result(timeout)
    }
    fn restarts(&self) -> u64 {
        self.inner.restarts()
    }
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
    /// As fast as possible with the estimator alongside, its results taken whenever they are
    /// done, as in a live run: after how many samples depends on the machine (what a
    /// recording's replay must reproduce).
    Free,
}

/// The service's status interval, which the recorded status follows.
const STATUS_EVERY_NS: u64 = 100_000_000;

/// Plays a scenario into a loop, one tick per millisecond.
pub struct Player {
    encoder: FrameEncoder,
    seq: Vec<u64>,
    next_frame_ns: u64,
    pace: Pace,
    /// Every event, with the sample count when it happened.
    pub events: Vec<(u64, Event)>,
    /// Records what the loop is fed and what it publishes, as `ecoself record` would.
    pub recorder: Option<Recorder>,
    last_status_ns: Option<u64>,
    models_recorded: usize,
}

impl Player {
    /// A player whose first camera frame is at `start_ns`.
    pub fn new(config: &Config, start_ns: u64, pace: Pace) -> Result<Player, LoopError> {
        Ok(Player {
            encoder: FrameEncoder::from_config(&config.can)?,
            seq: Vec::new(),
            next_frame_ns: start_ns,
            pace,
            events: Vec::new(),
            recorder: None,
            last_status_ns: None,
            models_recorded: 0,
        })
    }

    /// Hands the recorder, if any, one message; a failed write ends the recording (the
    /// tests that record check its files).
    fn record(&mut self, write: impl FnOnce(&mut Recorder) -> Result<(), recording::RecordError>) {
        if let Some(r) = &mut self.recorder {
            if let Err(e) = write(r) {
                tracing::error!(error = %e, "recording stopped");
                self.recorder = None;
            }
        }
    }

    /// Records the status as the service publishes it (every 100 ms, and at every tick with
    /// events) and every newly published model.
    fn record_outputs(&mut self, l: &MockLoop, t: u64, events: bool) {
        if self.recorder.is_none() {
            return;
        }
        if events || self.last_status_ns.is_none_or(|last| t >= last + STATUS_EVERY_NS) {
            self.last_status_ns = Some(t);
            let status = l.status(t);
            self.record(|r| r.status(t, &status));
        }
        let published = &l.sink().published;
        for m in &published[self.models_recorded..] {
            self.record(|r| r.model(t, m));
        }
        self.models_recorded = published.len();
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
                let frame = RawFrame::new(f.id_word, &f.data, t);
                self.record(|r| r.can(&frame));
                l.encoders_mut().push(frame);
            }
            if t >= self.next_frame_ns {
                self.next_frame_ns += CAMERA_PERIOD_NS;
                let silent = camera_off.is_some_and(|(a, b)| (a..b).contains(&t));
                for cam in 0..cameras {
                    self.seq[cam] += 1;
                    let mut d = CameraDetections::new(cam as u32, self.seq[cam], s.stamp_ns(t));
                    s.detections_at(t, cam, &mut d);
                    if !silent && d.n_markers > 0 {
                        self.record(|r| r.detections(t, &d));
                        l.detections_mut().push_received(d, t);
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
            self.record_outputs(l, t, !events.is_empty());
            on_tick(l, &events);
            let n = l.supervisor().samples_total();
            self.events.extend(events.into_iter().map(|e| (n, e)));
        }
    }
}
