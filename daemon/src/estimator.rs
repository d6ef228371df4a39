//! The estimator: what the supervisor hands its fits to, at most one job in flight, so the
//! daemon loop never blocks on a fit. In the daemon it is [`EstimatorThread`], one thread
//! ([`Worker`]) running the calibration core: the loop sends a job holding a snapshot of the
//! samples and receives the result over a channel. Behind the [`Estimator`] trait so that the
//! supervisor's every transition, an estimation that fails or panics included, can be tested
//! with a scripted estimator in milliseconds.

use std::time::Duration;

use calib::camera::Camera;
use calib::model::Model;
use calib::pipeline::{self, CalibError, Calibration, Options};
use calib::samples::Sample;
use nalgebra::DMatrix;

use crate::worker::{Done, Worker};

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

/// Runs estimation jobs, one at a time, without blocking the caller.
pub trait Estimator: Send {
    /// Hands `job` over; refused (returned) while another is in flight or when the
    /// estimator cannot take it.
    fn submit(&mut self, job: Job) -> Result<(), Job>;
    /// Whether a job is in flight.
    fn busy(&self) -> bool;
    /// The finished job's result, if there is one; never blocks. A job that panicked is
    /// answered with the panic.
    fn try_result(&mut self) -> Option<Done<Outcome>>;
    /// Waits up to `timeout` for the job in flight.
    fn wait_result(&mut self, timeout: Duration) -> Option<Done<Outcome>>;
    /// Times the estimator was started again after it died.
    fn restarts(&self) -> u64;
}

/// The daemon's estimator: a worker thread.
pub type EstimatorThread = Worker<Job, Outcome>;

impl Estimator for EstimatorThread {
    fn submit(&mut self, job: Job) -> Result<(), Job> {
        Worker::submit(self, job)
    }
    fn busy(&self) -> bool {
        Worker::busy(self)
    }
    fn try_result(&mut self) -> Option<Done<Outcome>> {
        Worker::try_result(self)
    }
    fn wait_result(&mut self, timeout: Duration) -> Option<Done<Outcome>> {
        Worker::wait_result(self, timeout)
    }
    fn restarts(&self) -> u64 {
        Worker::restarts(self)
    }
}

impl EstimatorThread {
    /// Starts the worker with the estimation settings.
    pub fn spawn(options: Options) -> std::io::Result<Self> {
        Worker::start("estimator", move |job: Job| {
            let t0 = std::time::Instant::now();
            #[cfg(feature = "fault-injection")]
            crate::fault::maybe_panic(&job.describe());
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
