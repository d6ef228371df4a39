//! The request-response plumbing every query service shares (predictions, operator
//! commands): a server that answers whatever is pending without blocking the daemon's loop,
//! and a client that waits a bounded time for its answer.

use std::fmt::Debug;
use std::time::{Duration, Instant};

use iceoryx2::port::client::Client;
use iceoryx2::port::server::Server;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;

use super::config::{ipc_err, IpcError, IpcNode};
use super::services;

/// How often a waiting client looks for its reply.
const REPLY_POLL: Duration = Duration::from_micros(200);

/// Answers requests on one service.
pub(crate) struct Responder<Req: ZeroCopySend + Debug + 'static, Resp: ZeroCopySend + Debug + 'static> {
    service: &'static str,
    server: Server<ipc::Service, Req, (), Resp, ()>,
}

impl<Req, Resp> Responder<Req, Resp>
where
    Req: ZeroCopySend + Debug + Copy + 'static,
    Resp: ZeroCopySend + Debug + Copy + 'static,
{
    pub(crate) fn new(node: &IpcNode, service: &'static str) -> Result<Self, IpcError> {
        let server = services::request_response::<Req, Resp>(node, service)?
            .server_builder()
            .create()
            .map_err(ipc_err(format!("create server on {service}")))?;
        Ok(Self { service, server })
    }

    /// Connects new clients and answers every pending request with `answer`; returns how
    /// many were answered.
    pub(crate) fn serve_pending(&self, mut answer: impl FnMut(&Req) -> Resp) -> Result<usize, IpcError> {
        let service = self.service;
        self.server.update_connections().map_err(ipc_err(format!("update connections on {service}")))?;
        let mut served = 0;
        while let Some(active) = self.server.receive().map_err(ipc_err(format!("receive on {service}")))? {
            let reply = answer(active.payload());
            active.send_copy(reply).map_err(ipc_err(format!("reply on {service}")))?;
            served += 1;
        }
        Ok(served)
    }
}

/// Sends requests on one service.
pub(crate) struct Requester<Req: ZeroCopySend + Debug + 'static, Resp: ZeroCopySend + Debug + 'static> {
    service: &'static str,
    client: Client<ipc::Service, Req, (), Resp, ()>,
}

impl<Req, Resp> Requester<Req, Resp>
where
    Req: ZeroCopySend + Debug + Copy + 'static,
    Resp: ZeroCopySend + Debug + Copy + 'static,
{
    pub(crate) fn new(node: &IpcNode, service: &'static str) -> Result<Self, IpcError> {
        let client = services::request_response::<Req, Resp>(node, service)?
            .client_builder()
            .create()
            .map_err(ipc_err(format!("create client on {service}")))?;
        Ok(Self { service, client })
    }

    /// Sends `request` and waits up to `timeout` for the reply (`None` on timeout).
    pub(crate) fn request(&self, request: &Req, timeout: Duration) -> Result<Option<Resp>, IpcError> {
        let service = self.service;
        let pending =
            self.client.send_copy(*request).map_err(ipc_err(format!("send request on {service}")))?;
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(reply) = pending.receive().map_err(ipc_err(format!("receive reply on {service}")))? {
                return Ok(Some(*reply.payload()));
            }
            if Instant::now() >= deadline {
                return Ok(None);
            }
            std::thread::sleep(REPLY_POLL);
        }
    }
}
