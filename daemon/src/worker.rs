//! A worker thread running one kind of job, so the daemon loop never blocks on a
//! computation: the loop sends a job and receives its result over a channel; at most one job
//! is in flight. The estimator (calibration, adaptation) and the latency estimate each have
//! one.

use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender, TryRecvError};
use std::thread::JoinHandle;
use std::time::Duration;

/// The worker thread and its channels.
pub struct Worker<J, O> {
    jobs: Option<Sender<J>>,
    results: Receiver<O>,
    busy: bool,
    thread: Option<JoinHandle<()>>,
}

impl<J: Send + 'static, O: Send + 'static> Worker<J, O> {
    /// Starts thread `name` answering each job with `run(job)`.
    pub fn start(name: &str, mut run: impl FnMut(J) -> O + Send + 'static) -> std::io::Result<Self> {
        let (jobs, job_rx) = mpsc::channel::<J>();
        let (result_tx, results) = mpsc::channel();
        let thread = std::thread::Builder::new().name(name.into()).spawn(move || {
            for job in job_rx {
                if result_tx.send(run(job)).is_err() {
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
    pub fn submit(&mut self, job: J) -> Result<(), J> {
        if self.busy {
            return Err(job);
        }
        let tx = self.jobs.as_ref().expect("sender lives until drop");
        tx.send(job).map_err(|e| e.0)?;
        self.busy = true;
        Ok(())
    }

    /// The finished job's result, if there is one; never blocks.
    pub fn try_result(&mut self) -> Option<O> {
        match self.results.try_recv() {
            Ok(o) => {
                self.busy = false;
                Some(o)
            }
            Err(TryRecvError::Empty | TryRecvError::Disconnected) => None,
        }
    }

    /// Waits up to `timeout` for the job in flight (replay tests, shutdown drain).
    pub fn wait_result(&mut self, timeout: Duration) -> Option<O> {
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

impl<J, O> Drop for Worker<J, O> {
    fn drop(&mut self) {
        drop(self.jobs.take());
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
