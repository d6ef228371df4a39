//! The estimator worker: one thread running the calibration core, so the daemon loop never
//! blocks on a fit. The loop sends a job holding a snapshot of the samples and receives the
//! result over a channel; at most one job is in flight.

use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender, TryRecvError};
use std::thread::JoinHandle;
use std::time::Duration;

use calib::camera::Camera;
use calib::model::Model;
use calib::pipeline::{self, CalibError, Calibration, Options};
use calib::samples::Sample;
use nalgebra::DMatrix;

/// What to estimate.
pub enum Job {
    /// From no model (CPA, then LM).
    Calibrate { samples: Vec<Sample>, joints: usize, cameras: Vec<Camera> },
    /// Incrementally from `model` (`calib::pipeline::adapt`).
    Adapt { model: Box<Model>, covariance: Option<DMatrix<f64>>, samples: Vec<Sample> },
}

/// A job's result with the time the fit took.
pub struct Outcome {
    pub result: Result<Calibration, CalibError>,
    pub seconds: f64,
}

/// The worker thread and its channels.
pub struct Estimator {
    jobs: Option<Sender<Job>>,
    results: Receiver<Outcome>,
    busy: bool,
    thread: Option<JoinHandle<()>>,
}

impl Estimator {
    /// Starts the worker with the estimation settings.
    pub fn spawn(options: Options) -> std::io::Result<Self> {
        let (jobs, job_rx) = mpsc::channel::<Job>();
        let (result_tx, results) = mpsc::channel();
        let thread = std::thread::Builder::new().name("estimator".into()).spawn(move || {
            for job in job_rx {
                let t0 = std::time::Instant::now();
                let result = match job {
                    Job::Calibrate { samples, joints, cameras } => {
                        pipeline::calibrate(&samples, joints, Some(&cameras), &options)
                    }
                    Job::Adapt { model, covariance, samples } => {
                        pipeline::adapt(&model, covariance.as_ref(), &samples, &options)
                    }
                };
                if result_tx.send(Outcome { result, seconds: t0.elapsed().as_secs_f64() }).is_err() {
                    return;
                }
            }
        })?;
        Ok(Self { jobs: Some(jobs), results, busy: false, thread: Some(thread) })
    }

    /// Whether a job is in flight.
    pub fn busy(&self) -> bool {
        self.busy
    }

    /// Hands `job` to the worker; refused (returned) while another is in flight.
    pub fn submit(&mut self, job: Job) -> Result<(), Job> {
        if self.busy {
            return Err(job);
        }
        let tx = self.jobs.as_ref().expect("sender lives until drop");
        tx.send(job).map_err(|e| e.0)?;
        self.busy = true;
        Ok(())
    }

    /// The finished job's outcome, if there is one; never blocks.
    pub fn try_result(&mut self) -> Option<Outcome> {
        match self.results.try_recv() {
            Ok(o) => {
                self.busy = false;
                Some(o)
            }
            Err(TryRecvError::Empty | TryRecvError::Disconnected) => None,
        }
    }

    /// Waits up to `timeout` for the job in flight (replay tests, shutdown drain).
    pub fn wait_result(&mut self, timeout: Duration) -> Option<Outcome> {
        if !self.busy {
            return None;
        }
        match self.results.recv_timeout(timeout) {
            Ok(o) => {
                self.busy = false;
                Some(o)
            }
            Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => None,
        }
    }
}

impl Drop for Estimator {
    fn drop(&mut self) {
        drop(self.jobs.take());
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
