//! A worker thread running one kind of job, so the daemon loop never blocks on a
//! computation: the loop sends a job and receives its result over a channel; at most one job
//! is in flight. The estimator (calibration, adaptation) and the latency estimate each have
//! one.
//!
//! A job that panics is caught on the worker thread and answered with [`Panicked`], so the
//! loop learns of it instead of waiting forever for a result; a thread that died anyway (a
//! panic that escapes the catch) is noticed by its closed channel, its job answered the same
//! way, and a new thread started.

use std::any::Any;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender, TryRecvError};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

/// A job that did not return: its panic message.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("the job panicked: {0}")]
pub struct Panicked(pub String);

/// What a job came back with.
pub type Done<O> = Result<O, Panicked>;

type Run<J, O> = Arc<dyn Fn(J) -> O + Send + Sync>;

/// The worker thread and its channels.
pub struct Worker<J, O> {
    name: String,
    run: Run<J, O>,
    jobs: Option<Sender<J>>,
    results: Receiver<Done<O>>,
    busy: bool,
    restarts: u64,
    thread: Option<JoinHandle<()>>,
}

impl<J: Send + 'static, O: Send + 'static> Worker<J, O> {
    /// Starts thread `name` answering each job with `run(job)`.
    pub fn start(name: &str, run: impl Fn(J) -> O + Send + Sync + 'static) -> std::io::Result<Self> {
        let run: Run<J, O> = Arc::new(run);
        let (jobs, results, thread) = spawn(name, run.clone())?;
        Ok(Self {
            name: name.into(),
            run,
            jobs: Some(jobs),
            results,
            busy: false,
            restarts: 0,
            thread: Some(thread),
        })
    }

    /// Whether a job is in flight.
    pub fn busy(&self) -> bool {
        self.busy
    }

    /// Threads started again after the previous one died.
    pub fn restarts(&self) -> u64 {
        self.restarts
    }

    /// Hands `job` to the worker; refused (returned) while another is in flight, or when
    /// the thread is gone and cannot be started again.
    pub fn submit(&mut self, job: J) -> Result<(), J> {
        if self.busy {
            return Err(job);
        }
        let tx = self.jobs.as_ref().expect("sender lives until drop");
        let job = match tx.send(job) {
            Ok(()) => {
                self.busy = true;
                return Ok(());
            }
            Err(e) => e.0,
        };
        self.restart();
        let tx = self.jobs.as_ref().expect("sender lives until drop");
        tx.send(job).map_err(|e| e.0)?;
        self.busy = true;
        Ok(())
    }

    /// The finished job's result, if there is one; never blocks.
    pub fn try_result(&mut self) -> Option<Done<O>> {
        match self.results.try_recv() {
            Ok(o) => {
                self.busy = false;
                Some(o)
            }
            Err(TryRecvError::Empty) => None,
            Err(TryRecvError::Disconnected) => self.died(),
        }
    }

    /// Waits up to `timeout` for the job in flight (replay tests, shutdown drain).
    pub fn wait_result(&mut self, timeout: Duration) -> Option<Done<O>> {
        if !self.busy {
            return None;
        }
        match self.results.recv_timeout(timeout) {
            Ok(o) => {
                self.busy = false;
                Some(o)
            }
            Err(RecvTimeoutError::Timeout) => None,
            Err(RecvTimeoutError::Disconnected) => self.died(),
        }
    }

    /// The thread is gone: its job (if any) is answered as panicked, and a new one started.
    fn died(&mut self) -> Option<Done<O>> {
        tracing::error!(worker = %self.name, "worker thread died; starting a new one");
        self.restart();
        std::mem::take(&mut self.busy)
            .then(|| Err(Panicked(format!("the {} thread died during the job", self.name))))
    }

    fn restart(&mut self) {
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        match spawn(&self.name, self.run.clone()) {
            Ok((jobs, results, thread)) => {
                (self.jobs, self.results, self.thread) = (Some(jobs), results, Some(thread));
                self.restarts += 1;
            }
            Err(e) => tracing::error!(worker = %self.name, error = %e, "cannot start the worker thread"),
        }
    }
}

type Spawned<J, O> = (Sender<J>, Receiver<Done<O>>, JoinHandle<()>);

fn spawn<J: Send + 'static, O: Send + 'static>(name: &str, run: Run<J, O>) -> std::io::Result<Spawned<J, O>> {
    let (jobs, job_rx) = mpsc::channel::<J>();
    let (result_tx, results) = mpsc::channel();
    let thread = std::thread::Builder::new().name(name.into()).spawn(move || {
        for job in job_rx {
            // The job owns its data and the closure only reads what it captured, so a panic
            // leaves nothing half-changed that a later job could see.
            let done = catch_unwind(AssertUnwindSafe(|| run(job))).map_err(|p| Panicked(message(&*p)));
            if result_tx.send(done).is_err() {
                return;
            }
        }
    })?;
    Ok((jobs, results, thread))
}

fn message(payload: &(dyn Any + Send)) -> String {
    match (payload.downcast_ref::<&str>(), payload.downcast_ref::<String>()) {
        (Some(s), _) => (*s).to_string(),
        (_, Some(s)) => s.clone(),
        _ => "(a non-string panic payload)".into(),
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

#[cfg(test)]
mod tests {
    use super::*;

    const WAIT: Duration = Duration::from_secs(10);

    #[test]
    fn a_panicking_job_is_answered_and_the_worker_takes_the_next() {
        let mut w = Worker::start("test", |n: u32| {
            assert!(n != 13, "unlucky {n}");
            n * 2
        })
        .unwrap();
        w.submit(13).unwrap();
        assert_eq!(w.wait_result(WAIT), Some(Err(Panicked("unlucky 13".into()))));
        assert!(!w.busy());
        w.submit(4).unwrap();
        assert_eq!(w.wait_result(WAIT), Some(Ok(8)));
        assert_eq!(w.restarts(), 0, "a caught panic needs no new thread");
    }

    /// A panic payload whose drop panics again: the second panic escapes the catch and ends
    /// the thread, the case a restart is for.
    struct Bomb;
    impl Drop for Bomb {
        fn drop(&mut self) {
            panic!("payload dropped");
        }
    }

    #[test]
    fn a_dead_thread_answers_its_job_and_is_restarted() {
        let mut w = Worker::start("test", |n: u32| {
            if n == 0 {
                std::panic::panic_any(Bomb);
            }
            n + 1
        })
        .unwrap();
        w.submit(0).unwrap();
        let done = w.wait_result(WAIT).expect("an answer, not a wait forever");
        assert!(matches!(&done, Err(Panicked(m)) if m.contains("died")), "{done:?}");
        assert_eq!(w.restarts(), 1);
        w.submit(1).unwrap();
        assert_eq!(w.wait_result(WAIT), Some(Ok(2)));
    }
}
