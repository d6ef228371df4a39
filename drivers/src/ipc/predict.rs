//! Prediction request-response: the daemon answers controllers' "where is the end-effector
//! at these readings?" with whatever [`Predictor`] it was given.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::Duration;

use shm_types::{
    service_names, PredictionReply, PredictionRequest, PredictionStatus, FORMAT_VERSION, MAX_JOINTS,
};

use super::config::{IpcConfig, IpcError, IpcNode};
use super::request::{Requester, Responder};
use super::services;
use crate::placement::{PlacementError, ThreadPlacement};

/// How long the server thread sleeps without a "requested" signal before it looks anyway:
/// a client that does not signal (a plain iceoryx2 one) is answered within this, as it was
/// by the daemon's 5 ms loop tick; it is also how soon the thread sees a stop.
const UNSIGNALLED_POLL: Duration = Duration::from_millis(5);

/// Computes replies; the daemon supplies one backed by the active model.
pub trait Predictor: Send {
    /// Version of the model answering (0 when there is none).
    fn model_version(&self) -> u64;
    /// Joints the model has (0 when there is none).
    fn joints(&self) -> usize;
    /// Answers for motor readings `q` (exactly `joints()` finite values). The server fills in
    /// `request_id`.
    fn predict(&mut self, q: &[f64]) -> PredictionReply;
}

/// Where a new predictor waits for the server to take it: the lock is held only to move a
/// box in or out, never while a prediction is computed, so whoever hands one over (the
/// daemon's loop) never waits for a client.
#[derive(Clone, Default)]
struct PredictorHandoff(Arc<Mutex<Option<Box<dyn Predictor>>>>);

impl PredictorHandoff {
    /// Makes `predictor` the one that answers every request the server takes from now on.
    fn set(&self, predictor: Box<dyn Predictor>) {
        *self.0.lock().unwrap_or_else(PoisonError::into_inner) = Some(predictor);
    }

    fn take(&self) -> Option<Box<dyn Predictor>> {
        self.0.lock().unwrap_or_else(PoisonError::into_inner).take()
    }
}

/// Serves prediction requests (its iceoryx2 ports belong to the thread that created them).
struct PredictionServer {
    responder: Responder<PredictionRequest, PredictionReply>,
    predictor: Box<dyn Predictor>,
    handoff: PredictorHandoff,
}

impl PredictionServer {
    /// Opens the prediction service with `predictor` answering.
    fn new(node: &IpcNode, predictor: Box<dyn Predictor>) -> Result<Self, IpcError> {
        Ok(Self {
            responder: Responder::new(node, service_names::PREDICT, services::PREDICT_WAKE)?,
            predictor,
            handoff: PredictorHandoff::default(),
        })
    }

    /// Where to hand this server a new predictor (e.g. when a model is promoted), from any
    /// thread.
    fn handoff(&self) -> PredictorHandoff {
        self.handoff.clone()
    }

    /// Blocks until a client signals a request or `timeout` passes.
    fn wait(&self, timeout: Duration) -> Result<(), IpcError> {
        self.responder.wait(timeout)
    }

    /// Answers every pending request; returns how many. A predictor handed over before a
    /// request was read answers it.
    fn serve_pending(&mut self) -> Result<usize, IpcError> {
        let (predictor, handoff) = (&mut self.predictor, &self.handoff);
        self.responder.serve_pending(|req| {
            if let Some(p) = handoff.take() {
                *predictor = p;
            }
            answer(predictor.as_mut(), req)
        })
    }
}

/// Why the prediction thread did not open its service.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PredictionServiceError {
    #[error("the prediction thread: {0}")]
    Placement(#[from] PlacementError),
    #[error(transparent)]
    Ipc(#[from] IpcError),
}

/// A [`PredictionServer`] on a thread of its own that sleeps until a request arrives and
/// answers it at once, so a reply never waits for the daemon's loop. Stops when dropped.
pub struct PredictionService {
    handoff: PredictorHandoff,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl PredictionService {
    /// Opens the prediction service on a node of its own (named `node_name`, on `config`'s
    /// placement) in a new thread scheduled as `placement` says, with `predictor`
    /// answering; returns once it is open. A placement the process may not apply opens
    /// nothing: a controller that was promised a real-time reply must not get a normal one
    /// without a word.
    pub fn spawn(
        config: &IpcConfig,
        node_name: &str,
        predictor: Box<dyn Predictor>,
        placement: ThreadPlacement,
    ) -> Result<Self, PredictionServiceError> {
        let (config, node_name) = (config.clone(), node_name.to_owned());
        let stop = Arc::new(AtomicBool::new(false));
        let (opened_tx, opened_rx) = mpsc::channel();
        let thread_stop = stop.clone();
        let thread = std::thread::Builder::new()
            .name("predictions".into())
            .spawn(move || {
                let opened = placement.apply().map_err(PredictionServiceError::from).and_then(|()| {
                    let node = IpcNode::new(&config, &node_name)?;
                    Ok(PredictionServer::new(&node, predictor).map(|s| (node, s))?)
                });
                let (_node, mut server) = match opened {
                    Ok(o) => o,
                    Err(e) => {
                        let _ = opened_tx.send(Err(e));
                        return;
                    }
                };
                let _ = opened_tx.send(Ok(server.handoff()));
                while !thread_stop.load(Ordering::Relaxed) {
                    if let Err(e) = server.wait(UNSIGNALLED_POLL).and_then(|()| server.serve_pending()) {
                        tracing::warn!(error = %e, "prediction server");
                        // A persistent failure must not spin.
                        std::thread::sleep(UNSIGNALLED_POLL);
                    }
                }
            })
            .map_err(|e| IpcError { what: "start the prediction thread".into(), detail: e.to_string() })?;
        let handoff = match opened_rx.recv() {
            Ok(Ok(h)) => h,
            Ok(Err(e)) => {
                let _ = thread.join();
                return Err(e);
            }
            Err(_) => {
                let _ = thread.join();
                return Err(IpcError {
                    what: "start the prediction thread".into(),
                    detail: "it ended before opening the service".into(),
                }
                .into());
            }
        };
        Ok(Self { handoff, stop, thread: Some(thread) })
    }

    /// Makes `predictor` answer every request read from now on.
    pub fn set_predictor(&self, predictor: Box<dyn Predictor>) {
        self.handoff.set(predictor);
    }
}

impl Drop for PredictionService {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Checks the request, then asks the predictor.
fn answer(predictor: &mut dyn Predictor, req: &PredictionRequest) -> PredictionReply {
    let version = predictor.model_version();
    let reject = |status| PredictionReply::status_only(req.request_id, version, status);
    if req.format_version != FORMAT_VERSION {
        return reject(PredictionStatus::WrongFormatVersion);
    }
    if predictor.joints() == 0 {
        return reject(PredictionStatus::NoModel);
    }
    let n = req.n_joints as usize;
    if n > MAX_JOINTS || n != predictor.joints() {
        return reject(PredictionStatus::WrongJointCount);
    }
    let q = &req.q[..n];
    if q.iter().any(|v| !v.is_finite()) {
        return reject(PredictionStatus::NonFiniteInput);
    }
    let mut reply = predictor.predict(q);
    reply.request_id = req.request_id;
    reply
}
/// Asks the daemon for predictions.
pub struct PredictionClient {
    requester: Requester<PredictionRequest, PredictionReply>,
}

impl PredictionClient {
    /// Opens the prediction service.
    pub fn new(node: &IpcNode) -> Result<Self, IpcError> {
        Ok(Self { requester: Requester::new(node, service_names::PREDICT, services::PREDICT_WAKE)? })
    }

    /// Sends `request` and waits up to `timeout` for the reply (`None` on timeout).
    pub fn request(
        &self,
        request: &PredictionRequest,
        timeout: Duration,
    ) -> Result<Option<PredictionReply>, IpcError> {
        self.requester.request(request, timeout)
    }
}
