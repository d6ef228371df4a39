//! The estimator worker: one thread ([`Worker`]) running the calibration core, so the daemon
//! loop never blocks on a fit. The loop sends a job holding a snapshot of the samples and
//! receives the result over a channel; at most one job is in flight.

use calib::camera::Camera;
use calib::model::Model;
use calib::pipeline::{self, CalibError, Calibration, Options};
use calib::samples::Sample;
use nalgebra::DMatrix;

use crate::worker::Worker;

/// What to estimate.
#[derive(Debug)]
pub enum Job {
    /// From no model (CPA, then LM).
    Calibrate { samples: Vec<Sample>, joints: usize, cameras: Vec<Camera> },
    /// Incrementally from `model` (`calib::pipeline::adapt`).
    Adapt { model: Box<Model>, covariance: Option<DMatrix<f64>>, samples: Vec<Sample> },
}

impl Job {
    /// What the job is, for the log and the status: `calibrate on 400 samples`.
    pub fn describe(&self) -> String {
        match self {
            Job::Calibrate { samples, .. } => format!("calibrate on {} samples", samples.len()),
            Job::Adapt { samples, .. } => format!("adapt on {} samples", samples.len()),
        }
    }
}

/// A job's result with the time the fit took.
pub struct Outcome {
    pub result: Result<Calibration, CalibError>,
    pub seconds: f64,
}

/// The estimation worker.
pub type Estimator = Worker<Job, Outcome>;

impl Estimator {
    /// Starts the worker with the estimation settings.
    pub fn spawn(options: Options) -> std::io::Result<Self> {
        Worker::start("estimator", move |job| {
            let t0 = std::time::Instant::now();
            #[cfg(feature = "fault-injection")]
            crate::fault::maybe_panic(&job);
            let result = match job {
                Job::Calibrate { samples, joints, cameras } => {
                    pipeline::calibrate(&samples, joints, Some(&cameras), &options)
                }
                Job::Adapt { model, covariance, samples } => {
                    pipeline::adapt(&model, covariance.as_ref(), &samples, &options)
                }
            };
            Outcome { result, seconds: t0.elapsed().as_secs_f64() }
        })
    }
}
