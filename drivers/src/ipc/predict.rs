//! Prediction request-response: the daemon answers controllers' "where is the end-effector
//! at these readings?" with whatever [`Predictor`] it was given.

use std::time::{Duration, Instant};

use iceoryx2::port::client::Client;
use iceoryx2::port::server::Server;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use shm_types::{
    service_names, PredictionReply, PredictionRequest, PredictionStatus, FORMAT_VERSION, MAX_JOINTS,
};

use super::config::{ipc_err, IpcError, IpcNode};
use super::services;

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
    server: Server<ipc::Service, PredictionRequest, (), PredictionReply, ()>,
    predictor: Box<dyn Predictor>,
}

impl PredictionServer {
    /// Opens the prediction service with `predictor` answering.
    pub fn new(node: &IpcNode, predictor: Box<dyn Predictor>) -> Result<Self, IpcError> {
        let server = services::predict(node)?
            .server_builder()
            .create()
            .map_err(ipc_err(format!("create server on {}", service_names::PREDICT)))?;
        Ok(Self { server, predictor })
    }

    /// Replaces the predictor (e.g. when a new model is promoted).
    pub fn set_predictor(&mut self, predictor: Box<dyn Predictor>) {
        self.predictor = predictor;
    }

    /// Answers every pending request; returns how many.
    pub fn serve_pending(&mut self) -> Result<usize, IpcError> {
        self.server
            .update_connections()
            .map_err(ipc_err(format!("update connections on {}", service_names::PREDICT)))?;
        let mut served = 0;
        while let Some(active) =
            self.server.receive().map_err(ipc_err(format!("receive on {}", service_names::PREDICT)))?
        {
            let reply = self.answer(active.payload());
            active.send_copy(reply).map_err(ipc_err(format!("reply on {}", service_names::PREDICT)))?;
            served += 1;
        }
        Ok(served)
    }

    /// Checks the request, then asks the predictor.
    fn answer(&mut self, req: &PredictionRequest) -> PredictionReply {
        let version = self.predictor.model_version();
        let reject = |status| PredictionReply::status_only(req.request_id, version, status);
        if req.format_version != FORMAT_VERSION {
            return reject(PredictionStatus::WrongFormatVersion);
        }
        if self.predictor.joints() == 0 {
            return reject(PredictionStatus::NoModel);
        }
        let n = req.n_joints as usize;
        if n > MAX_JOINTS || n != self.predictor.joints() {
            return reject(PredictionStatus::WrongJointCount);
        }
        let q = &req.q[..n];
        if q.iter().any(|v| !v.is_finite()) {
            return reject(PredictionStatus::NonFiniteInput);
        }
        let mut reply = self.predictor.predict(q);
        reply.request_id = req.request_id;
        reply
    }
}

/// Asks the daemon for predictions.
pub struct PredictionClient {
    client: Client<ipc::Service, PredictionRequest, (), PredictionReply, ()>,
}

impl PredictionClient {
    /// Opens the prediction service.
    pub fn new(node: &IpcNode) -> Result<Self, IpcError> {
        let client = services::predict(node)?
            .client_builder()
            .create()
            .map_err(ipc_err(format!("create client on {}", service_names::PREDICT)))?;
        Ok(Self { client })
    }

    /// Sends `request` and waits up to `timeout` for the reply (`None` on timeout).
    pub fn request(
        &self,
        request: &PredictionRequest,
        timeout: Duration,
    ) -> Result<Option<PredictionReply>, IpcError> {
        let pending = self
            .client
            .send_copy(*request)
            .map_err(ipc_err(format!("send request on {}", service_names::PREDICT)))?;
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(reply) =
                pending.receive().map_err(ipc_err(format!("receive reply on {}", service_names::PREDICT)))?
            {
                return Ok(Some(*reply.payload()));
            }
            if Instant::now() >= deadline {
                return Ok(None);
            }
            std::thread::sleep(Duration::from_micros(200));
        }
    }
}
