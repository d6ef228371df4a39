//! Operator commands: `ecoself approve` and `ecoself rollback` ask the running daemon to change
//! its active model. Each command may name the version it expects to act on, so an operator
//! who approved what `ecoself status` showed never approves a newer candidate by accident.

use iceoryx2::prelude::ZeroCopySend;

use crate::FORMAT_VERSION;

/// What a [`CommandRequest`] asks for.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CommandKind {
    /// Promote the candidate held for approval (`promotion.require_approval`).
    Approve = 1,
    /// Make the previous model active again (as a new version).
    Rollback = 2,
}

impl CommandKind {
    /// Decodes a raw command code; `None` for codes this library does not know.
    pub fn from_code(code: u32) -> Option<Self> {
        [Self::Approve, Self::Rollback].into_iter().find(|c| *c as u32 == code)
    }
}

/// A command to the daemon.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("ecoself::CommandRequest")]
pub struct CommandRequest {
    /// [`FORMAT_VERSION`].
    pub format_version: u32,
    /// A [`CommandKind`] code.
    pub command: u32,
    /// Chosen by the client, echoed in the reply.
    pub request_id: u64,
    /// Approve: the candidate's version; rollback: the active model's version. The daemon
    /// refuses with `VersionMismatch` when it differs; 0 accepts whatever is there.
    pub expected_version: u64,
}

impl CommandRequest {
    pub fn new(request_id: u64, command: CommandKind, expected_version: u64) -> Self {
        Self { format_version: FORMAT_VERSION, command: command as u32, request_id, expected_version }
    }
}

/// Outcome of a command, [`CommandReply::status`].
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CommandStatus {
    /// Done: `active_model_version` is the model now active and published.
    Ok = 0,
    /// Approve: no candidate is waiting.
    NoCandidate = 1,
    /// Rollback: there is no previous model.
    NoPrevious = 2,
    /// The candidate (approve) or active model (rollback) is not `expected_version`.
    VersionMismatch = 3,
    /// The daemon could not write the state directory; nothing changed.
    PersistFailed = 4,
    /// The `command` code is not a [`CommandKind`].
    UnknownCommand = 5,
    /// The request's `format_version` is not [`FORMAT_VERSION`].
    WrongFormatVersion = 6,
}

impl CommandStatus {
    /// Decodes a raw status code; `None` for codes this library does not know.
    pub fn from_code(code: u32) -> Option<Self> {
        [
            Self::Ok,
            Self::NoCandidate,
            Self::NoPrevious,
            Self::VersionMismatch,
            Self::PersistFailed,
            Self::UnknownCommand,
            Self::WrongFormatVersion,
        ]
        .into_iter()
        .find(|s| *s as u32 == code)
    }
}

/// The answer to one [`CommandRequest`].
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("ecoself::CommandReply")]
pub struct CommandReply {
    /// [`FORMAT_VERSION`].
    pub format_version: u32,
    /// A [`CommandStatus`] code.
    pub status: u32,
    /// The request's `request_id`.
    pub request_id: u64,
    /// The active model's version after the command (0 when there is none).
    pub active_model_version: u64,
    /// The candidate's version after the command (0 when there is none).
    pub candidate_model_version: u64,
}

impl CommandReply {
    pub fn new(request_id: u64, status: CommandStatus, active: u64, candidate: u64) -> Self {
        Self {
            format_version: FORMAT_VERSION,
            status: status as u32,
            request_id,
            active_model_version: active,
            candidate_model_version: candidate,
        }
    }
}
