//! Prediction request-response: the daemon answers controllers' "where is the end-effector
//! at these readings?" with whatever [`Predictor`] it was given.

use std::time::Duration;

use shm_types::{
    service_names, PredictionReply, PredictionRequest, PredictionStatus, FORMAT_VERSION, MAX_JOINTS,
};

use super::config::{IpcError, IpcNode};
use super::request::{Requester, Responder};

/// Computes replies; the daemon supplies one backed by the active model.
pub trait Predictor {
    /// Version of the model answering (0 when there is none).
    fn model_version(&self) -> u64;
    /// Joints the model has (0 when there is none).
    fn joints(&self) -> usize;
    /// Answers for motor readings `q` (exactly `joints()` finite values). The server fills in
    /// `request_id`.
    fn predict(&mut self, q: &[f64]) -> PredictionReply;
}

/// Serves prediction requests.
pub struct PredictionServer {
    responder: Responder<PredictionRequest, PredictionReply>,
    predictor: Box<dyn Predictor>,
}

impl PredictionServer {
    /// Opens the prediction service with `predictor` answering.
    pub fn new(node: &IpcNode, predictor: Box<dyn Predictor>) -> Result<Self, IpcError> {
        Ok(Self { responder: Responder::new(node, service_names::PREDICT)?, predictor })
    }

    /// Replaces the predictor (e.g. when a new model is promoted).
    pub fn set_predictor(&mut self, predictor: Box<dyn Predictor>) {
        self.predictor = predictor;
    }

    /// Answers every pending request; returns how many.
    pub fn serve_pending(&mut self) -> Result<usize, IpcError> {
        let predictor = &mut self.predictor;
        self.responder.serve_pending(|req| answer(predictor.as_mut(), req))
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
        Ok(Self { requester: Requester::new(node, service_names::PREDICT)? })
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
