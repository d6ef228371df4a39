//! Online camera-to-encoder latency (`alignment.estimate_latency`): keeps the frames the
//! aligner refused because the arm moved, with copies of the encoder readings around each,
//! and estimates the latency from them with `calib::latency` against the active model on a
//! worker thread of its own (8.8 ms for 300 frames, `docs/benchmarks.md`: too much for the
//! loop thread). A good estimate replaces the aligner's latency.
//!
//! The search interval is fixed: `camera_latency_ns ± latency_search_ns`. A frame waits
//! until every joint's readings reach the end of its window (capture − (latency − search)),
//! then the readings from the window's start (capture − (latency + search)) on are copied
//! from the aligner's 2 s history into one trace per joint shared by all kept frames (the
//! frames of one move share most of their windows). Memory bound: at most
//! `latency_observations` frames kept and as many waiting, and per joint at most
//! `latency_observations × (2·latency_search·rate + 2)` readings of 16 bytes (frames far
//! apart share nothing): 300 × 202 × 16 B ≈ 1 MB per joint with the defaults at 1 kHz,
//! typically a fifth of that. The oldest frame goes first.
//!
//! Before any of that the latency is settled: while the aligner holds the frames (it does
//! until the first estimate, `Aligner::settled`), they are estimated on as they come, against
//! the active model if there is one, else from their motion alone (`calib::motion_latency`),
//! so that even the first model is fitted on samples paired at the estimated latency.
//!
//! When, against a model: the first estimate once the latency is settled and an active model
//! and [`MIN_LATENCY_OBSERVATIONS`] frames are there,
//! again for every new active model and after every [`REESTIMATE_AFTER`] new frames (the
//! latency of a camera pipeline can change with its load; the newest frames then dominate
//! the store). Each refusal is logged with its reason and the latency stays.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use calib::latency::{self, LatencyError, LatencyEstimate, LatencyObservation, LatencyOptions};
use calib::model::Model;
use calib::motion_latency;
use calib::trace::{bracket, Bracket};

use crate::aligner::Aligner;
use crate::config::{AlignmentConfig, MIN_LATENCY_OBSERVATIONS};
use crate::versioned::Versioned;
use crate::worker::{Done, Worker};

/// New kept frames after which the latency is estimated again.
pub const REESTIMATE_AFTER: usize = 200;
/// Largest σ of an estimate that is used (ns): at the arm's fastest moves (several px per
/// ms) a latency error of 1 ms still moves a pixel by several px, so a coarser estimate
/// would not make the samples near motion consistent.
pub const MAX_SIGMA_NS: f64 = 1_000_000.0;
/// Frames this close in time (ns) are taken to share the model's error when σ is computed:
/// a move of the arm lasts tens of ms, and the error changes with the pose.
const BLOCK_NS: u64 = 100_000_000;
/// Fewest pairs of consecutive frames showing motion for the estimate from motion alone.
pub const MIN_MOVING_PAIRS: usize = 20;
/// Largest σ of an estimate from motion alone that settles the latency (ns): it only has to
/// pair the frames at rest with their readings, and at the aligner's default speed limit
/// (0.05 rad/s) 5 ms is 0.25 mrad. The estimate against the first model then refines it.
pub const MAX_MOTION_SIGMA_NS: f64 = 5_000_000.0;
/// Frames held since the last settling estimate before the next is tried.
const MOTION_EVERY: u64 = 60;

/// What the worker estimates on.
pub struct LatencyJob {
    /// The model and its version; `None`: from motion alone (`calib::motion_latency`), on the
    /// frames the aligner holds while the latency is unsettled.
    pub model: Option<(Box<Model>, u64)>,
    pub traces: Vec<Vec<(u64, f64)>>,
    pub observations: Vec<LatencyObservation>,
    pub options: LatencyOptions,
}

/// A job's result with the model version it used (`None`: from motion) and the time it took.
pub struct LatencyOutcome {
    pub result: Result<LatencyEstimate, LatencyError>,
    pub version: Option<u64>,
    pub seconds: f64,
}

/// The store of moving frames and the estimation worker.
pub struct LatencyTracker {
    options: LatencyOptions,
    capacity: usize,
    waiting: VecDeque<LatencyObservation>,
    kept: VecDeque<LatencyObservation>,
    traces: Vec<VecDeque<(u64, f64)>>,
    taken: Vec<LatencyObservation>,
    new_since_job: usize,
    job_version: Option<u64>,
    /// The aligner's count of held frames when the last settling estimate was started.
    held_at_job: u64,
    held: Vec<LatencyObservation>,
    /// The active model was refused as too far off the held frames: settle from motion.
    model_off: bool,
    worker: Worker<LatencyJob, LatencyOutcome>,
    estimate: Option<LatencyEstimate>,
    refused: Option<LatencyError>,
    refusals: u64,
}

impl LatencyTracker {
    /// The tracker for `config` (`estimate_latency` set) and detection noise `pixel_sigma_px`.
    pub fn new(config: &AlignmentConfig, pixel_sigma_px: f64, joints: usize) -> std::io::Result<Self> {
        let search = config.latency_search_ns as i64;
        let options = LatencyOptions {
            min_ns: config.camera_latency_ns - search,
            max_ns: config.camera_latency_ns + search,
            pixel_sigma_px,
            max_gap_ns: config.max_encoder_gap_ns,
            min_observations: MIN_LATENCY_OBSERVATIONS,
            max_sigma_ns: MAX_SIGMA_NS,
            block_ns: BLOCK_NS,
        };
        let worker = Worker::start("latency", |job: LatencyJob| {
            let t0 = Instant::now();
            let result = match &job.model {
                Some((model, _)) => latency::estimate(model, &job.traces, &job.observations, &job.options),
                None => motion_latency::estimate(&job.traces, &job.observations, &job.options),
            };
            LatencyOutcome { result, version: job.model.map(|m| m.1), seconds: t0.elapsed().as_secs_f64() }
        })?;
        Ok(Self {
            options,
            capacity: config.latency_observations,
            waiting: VecDeque::new(),
            kept: VecDeque::new(),
            traces: vec![VecDeque::new(); joints],
            taken: Vec::new(),
            new_since_job: 0,
            job_version: None,
            held_at_job: 0,
            held: Vec::new(),
            model_off: false,
            worker,
            estimate: None,
            refused: None,
            refusals: 0,
        })
    }

    /// The estimate in use, if any.
    pub fn estimate(&self) -> Option<LatencyEstimate> {
        self.estimate
    }

    /// Why the last estimate was refused (cleared by a good one), and how many were.
    pub fn refused(&self) -> (Option<&LatencyError>, u64) {
        (self.refused.as_ref(), self.refusals)
    }

    /// Frames kept for the next estimate and the encoder readings kept for them (all joints).
    pub fn kept(&self) -> (usize, usize) {
        (self.kept.len(), self.traces.iter().map(VecDeque::len).sum())
    }

    /// Whether an estimate is in flight.
    pub fn busy(&self) -> bool {
        self.worker.busy()
    }

    /// One loop tick: takes the aligner's moving frames, keeps those whose readings are in,
    /// applies a finished estimate to the aligner and starts the next one when due.
    pub fn update(&mut self, aligner: &mut Aligner, active: Option<&Versioned>) {
        aligner.take_moving(&mut self.taken);
        self.waiting.extend(self.taken.drain(..));
        while self.waiting.len() > self.capacity {
            self.waiting.pop_front();
        }
        self.keep_ready(aligner);
        if let Some(o) = self.worker.try_result() {
            self.apply(o, aligner);
        }
        if !aligner.settled() {
            self.settle(aligner, active);
            return;
        }
        let Some(active) = active else { return };
        let due = self.job_version != Some(active.version) || self.new_since_job >= REESTIMATE_AFTER;
        if self.worker.busy() || self.kept.len() < MIN_LATENCY_OBSERVATIONS || !due {
            return;
        }
        let job = LatencyJob {
            model: Some((Box::new(active.calibration.model.clone()), active.version)),
            traces: self.traces.iter().map(|t| t.iter().copied().collect()).collect(),
            observations: self.kept.iter().cloned().collect(),
            options: self.options.clone(),
        };
        if self.worker.submit(job).is_err() {
            tracing::error!("latency thread is gone");
            return;
        }
        self.job_version = Some(active.version);
        self.new_since_job = 0;
    }

    /// While the latency is unsettled: estimates it on the frames the aligner holds, once
    /// every [`MOTION_EVERY`] new ones, against the active model when there is one (a
    /// restart) and it is not too far off, else from their motion alone.
    fn settle(&mut self, aligner: &Aligner, active: Option<&Versioned>) {
        if self.worker.busy() || aligner.held_total() < self.held_at_job + MOTION_EVERY {
            return;
        }
        aligner.held(&mut self.held);
        let model =
            active.filter(|_| !self.model_off).map(|a| (Box::new(a.calibration.model.clone()), a.version));
        let options = match model {
            Some(_) => self.options.clone(),
            None => LatencyOptions {
                min_observations: MIN_MOVING_PAIRS,
                max_sigma_ns: MAX_MOTION_SIGMA_NS,
                ..self.options.clone()
            },
        };
        let job = LatencyJob {
            model,
            traces: (0..aligner.joints()).map(|j| aligner.track(j).to_vec()).collect(),
            observations: std::mem::take(&mut self.held),
            options,
        };
        if self.worker.submit(job).is_err() {
            tracing::error!("latency thread is gone");
            return;
        }
        self.held_at_job = aligner.held_total();
    }

    /// Waits up to `timeout` for the estimate in flight and applies it (replay tests).
    pub fn wait(&mut self, aligner: &mut Aligner, timeout: Duration) {
        if let Some(o) = self.worker.wait_result(timeout) {
            self.apply(o, aligner);
        }
    }

    fn apply(&mut self, done: Done<LatencyOutcome>, aligner: &mut Aligner) {
        let o = match done {
            Ok(o) => o,
            Err(p) => {
                tracing::error!(error = %p, latency_ns = aligner.latency_ns(), "camera latency estimation failed; it stays");
                self.refusals += 1;
                return;
            }
        };
        match o.result {
            Ok(e) => {
                tracing::info!(
                    latency_ns = e.latency_ns,
                    sigma_ns = e.sigma_ns,
                    observations = e.observations_used,
                    rms_px = e.rms_px,
                    previous_ns = aligner.latency_ns(),
                    model = o.version,
                    seconds = o.seconds,
                    "{}",
                    if o.version.is_some() {
                        "camera latency estimated"
                    } else {
                        "camera latency estimated from motion"
                    }
                );
                aligner.set_latency_ns(e.latency_ns);
                aligner.settle();
                self.estimate = Some(e);
                self.refused = None;
            }
            Err(e) => {
                self.model_off |= !aligner.settled() && matches!(e, LatencyError::ModelOff { .. });
                // Settling retries every 60 frames: a still arm would log the same reason twice
                // a second.
                let repeated =
                    self.refused.as_ref().map(std::mem::discriminant) == Some(std::mem::discriminant(&e));
                if repeated && !aligner.settled() {
                    tracing::debug!(reason = %e, latency_ns = aligner.latency_ns(), model = o.version, "camera latency not estimated; it stays");
                } else {
                    tracing::info!(reason = %e, latency_ns = aligner.latency_ns(), model = o.version, "camera latency not estimated; it stays");
                }
                self.refused = Some(e);
                self.refusals += 1;
            }
        }
    }

    /// Moves the waiting frames whose windows the encoder readings cover into the store,
    /// copying the readings; a frame whose window start has left the aligner's history is
    /// dropped.
    fn keep_ready(&mut self, aligner: &Aligner) {
        let joints = self.traces.len();
        let Some(newest) = (0..joints).map(|j| aligner.track(j).last().map(|r| r.0)).min().flatten() else {
            return;
        };
        while let Some(ob) = self.waiting.front() {
            let lo = ob.capture_ns.saturating_add_signed(-self.options.max_ns);
            let hi = ob.capture_ns.saturating_add_signed(-self.options.min_ns);
            if newest < hi {
                return;
            }
            let ob = self.waiting.pop_front().expect("front exists");
            if (0..joints).any(|j| bracket(aligner.track(j), lo) == Bracket::Before) {
                continue;
            }
            for (j, kept) in self.traces.iter_mut().enumerate() {
                let track = aligner.track(j);
                let first = track.partition_point(|&(t, _)| t < lo).saturating_sub(1);
                let last = track.partition_point(|&(t, _)| t < hi).min(track.len() - 1);
                let since = kept.back().map_or(0, |r| r.0 + 1);
                kept.extend(track[first..=last].iter().filter(|r| r.0 >= since));
            }
            self.kept.push_back(ob);
            self.new_since_job += 1;
            if self.kept.len() > self.capacity {
                self.kept.pop_front();
                self.trim();
            }
        }
    }

    /// Drops the readings before the oldest kept frame's window (keeping the one at or
    /// before its start, which the interpolation needs).
    fn trim(&mut self) {
        let Some(oldest) = self.kept.front() else { return };
        let lo = oldest.capture_ns.saturating_add_signed(-self.options.max_ns);
        for t in &mut self.traces {
            while t.get(1).is_some_and(|r| r.0 <= lo) {
                t.pop_front();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use drivers::can::JointReading;
    use shm_types::{CameraDetections, Marker};

    const MS: u64 = 1_000_000;

    #[test]
    fn the_store_keeps_the_newest_frames_and_only_the_readings_their_windows_need() {
        let config = AlignmentConfig {
            estimate_latency: true,
            latency_search_ns: 10 * MS,
            latency_observations: MIN_LATENCY_OBSERVATIONS,
            ..AlignmentConfig::default()
        };
        let mut aligner = Aligner::new(config, 2, 1);
        aligner.settle();
        let mut tracker = LatencyTracker::new(&config, 0.5, 2).unwrap();
        // Both joints at 1 rad/s for 5 s, read at 1 kHz; a frame every 17 ms.
        let mut frame_at = 100 * MS;
        for t in (0..5000 * MS).step_by(MS as usize) {
            for joint in 0..2 {
                aligner.add_reading(&JointReading { joint, q_rad: t as f64 * 1e-9, time_ns: t });
            }
            if t == frame_at {
                let mut d = CameraDetections::new(0, t / MS, t);
                d.push(Marker::new(0, 1.0, 1.0));
                aligner.add_detection(&d);
                frame_at += 17 * MS;
            }
            aligner.drain(&mut Vec::new());
            tracker.update(&mut aligner, None);
        }
        assert!(aligner.counters().too_fast > 200, "{:?}", aligner.counters());
        let (frames, readings) = tracker.kept();
        assert_eq!(frames, MIN_LATENCY_OBSERVATIONS, "the newest frames, as many as configured");
        // Per joint at most each frame's window (±10 ms at 1 kHz and the readings just
        // outside), and here, with windows overlapping, the span of the frames.
        let per_joint = readings / 2;
        assert!(per_joint <= MIN_LATENCY_OBSERVATIONS * 23, "{per_joint} readings per joint");
        assert!(per_joint >= (MIN_LATENCY_OBSERVATIONS - 1) * 17, "{per_joint} readings per joint");
        assert!(!tracker.busy(), "no estimate without an active model");
    }
}
