//! The tool the robot holds, over request-response: a controller (or `ecoself tool`) is the
//! client, the daemon the server, which hands each well-formed request to its supervisor.

use std::time::Duration;

use shm_types::{service_names, ToolReply, ToolRequest, ToolStatus, FORMAT_VERSION};

use super::config::{IpcError, IpcNode};
use super::request::{Requester, Responder};
use super::services;

/// Serves tool requests.
pub struct ToolServer {
    responder: Responder<ToolRequest, ToolReply>,
}

impl ToolServer {
    pub fn new(node: &IpcNode) -> Result<Self, IpcError> {
        Ok(Self { responder: Responder::new(node, service_names::TOOL, services::TOOL_WAKE)? })
    }

    /// Answers every pending request: one of another format version, or whose mass is not
    /// finite and ≥ 0, is refused here (version 0 in the reply); the rest go to `execute`
    /// with the version the client expects and the mass, which returns the status and the
    /// active version after it. Returns how many were answered.
    pub fn serve_pending(
        &self,
        mut execute: impl FnMut(u64, f64) -> (ToolStatus, u64),
    ) -> Result<usize, IpcError> {
        self.responder.serve_pending(|req| {
            if req.format_version != FORMAT_VERSION {
                return ToolReply::new(req.request_id, ToolStatus::WrongFormatVersion, 0);
            }
            if !(req.tool_mass_kg.is_finite() && req.tool_mass_kg >= 0.0) {
                return ToolReply::new(req.request_id, ToolStatus::InvalidMass, 0);
            }
            let (status, active) = execute(req.expected_version, req.tool_mass_kg);
            ToolReply::new(req.request_id, status, active)
        })
    }
}

/// Sends tool requests.
pub struct ToolClient {
    requester: Requester<ToolRequest, ToolReply>,
}

impl ToolClient {
    pub fn new(node: &IpcNode) -> Result<Self, IpcError> {
        Ok(Self { requester: Requester::new(node, service_names::TOOL, services::TOOL_WAKE)? })
    }

    /// Sends `request` and waits up to `timeout` for the reply (`None` on timeout).
    pub fn request(&self, request: &ToolRequest, timeout: Duration) -> Result<Option<ToolReply>, IpcError> {
        self.requester.request(request, timeout)
    }
}
