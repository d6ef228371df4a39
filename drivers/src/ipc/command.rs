//! Operator commands over request-response: `ecoself approve` / `ecoself rollback` (the
//! client) and the daemon (the server, which hands each well-formed command to its
//! supervisor).

use std::time::Duration;

use shm_types::{service_names, CommandKind, CommandReply, CommandRequest, CommandStatus, FORMAT_VERSION};

use super::config::{IpcError, IpcNode};
use super::request::{Requester, Responder};
use super::services;

/// What the daemon did with a command: the reply's status and the versions after it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CommandOutcome {
    pub status: CommandStatus,
    pub active_version: u64,
    pub candidate_version: u64,
}

/// Serves operator commands.
pub struct CommandServer {
    responder: Responder<CommandRequest, CommandReply>,
}

impl CommandServer {
    pub fn new(node: &IpcNode) -> Result<Self, IpcError> {
        Ok(Self { responder: Responder::new(node, service_names::COMMAND, services::COMMAND_WAKE)? })
    }

    /// Answers every pending command: a request of another format version or with an unknown
    /// command is refused here (versions 0 in the reply); the rest go to `execute` with the
    /// version the client expects. Returns how many were answered.
    pub fn serve_pending(
        &self,
        mut execute: impl FnMut(CommandKind, u64) -> CommandOutcome,
    ) -> Result<usize, IpcError> {
        self.responder.serve_pending(|req| {
            let refuse = |status| CommandReply::new(req.request_id, status, 0, 0);
            if req.format_version != FORMAT_VERSION {
                return refuse(CommandStatus::WrongFormatVersion);
            }
            let Some(kind) = CommandKind::from_code(req.command) else {
                return refuse(CommandStatus::UnknownCommand);
            };
            let o = execute(kind, req.expected_version);
            CommandReply::new(req.request_id, o.status, o.active_version, o.candidate_version)
        })
    }
}

/// Sends operator commands.
pub struct CommandClient {
    requester: Requester<CommandRequest, CommandReply>,
}

impl CommandClient {
    pub fn new(node: &IpcNode) -> Result<Self, IpcError> {
        Ok(Self { requester: Requester::new(node, service_names::COMMAND, services::COMMAND_WAKE)? })
    }

    /// Sends `request` and waits up to `timeout` for the reply (`None` on timeout).
    pub fn request(
        &self,
        request: &CommandRequest,
        timeout: Duration,
    ) -> Result<Option<CommandReply>, IpcError> {
        self.requester.request(request, timeout)
    }
}
