//! The tool the robot holds: a controller that grips (or releases) a tool tells the daemon
//! its mass, so a model that learnt each joint's compliance bends under it at once
//! (`calibration.link_masses_kg`; docs/daemon.md) and the adaptation after the grip learns
//! only the tool's geometry. The mass cannot be learnt from the few poses an adaptation has:
//! the sag of a heavier tool is fitted nearly as well by a longer one.

use iceoryx2::prelude::ZeroCopySend;

use crate::FORMAT_VERSION;

/// "The robot now holds a tool of this mass at its tool point" (0: none).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("ecoself::ToolRequest")]
pub struct ToolRequest {
    /// [`FORMAT_VERSION`].
    pub format_version: u32,
    /// Zero.
    pub reserved: u32,
    /// Chosen by the client, echoed in the reply.
    pub request_id: u64,
    /// The active model's version the client means; the daemon refuses with
    /// `VersionMismatch` when it differs; 0 accepts whatever is active.
    pub expected_version: u64,
    /// The mass now held at the tool point (kg), finite and ≥ 0; 0 when the tool was released.
    pub tool_mass_kg: f64,
}

impl ToolRequest {
    pub fn new(request_id: u64, expected_version: u64, tool_mass_kg: f64) -> Self {
        Self { format_version: FORMAT_VERSION, reserved: 0, request_id, expected_version, tool_mass_kg }
    }
}

code_enum! {
    /// Outcome of a [`ToolRequest`], [`ToolReply::status`].
    pub enum ToolStatus {
        /// Done: `active_model_version` is a new model that bends under the mass, active
        /// and published.
        Ok = 0,
        /// There is no active model yet.
        NoModel = 1,
        /// The active model learnt no compliance, so a mass does not bend it.
        NoCompliance = 2,
        /// `tool_mass_kg` is not finite and ≥ 0.
        InvalidMass = 3,
        /// The active model is not `expected_version`.
        VersionMismatch = 4,
        /// The daemon could not write the state directory; nothing changed.
        PersistFailed = 5,
        /// The request's `format_version` is not [`FORMAT_VERSION`].
        WrongFormatVersion = 6,
    }
}

/// The answer to one [`ToolRequest`].
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("ecoself::ToolReply")]
pub struct ToolReply {
    /// [`FORMAT_VERSION`].
    pub format_version: u32,
    /// A [`ToolStatus`] code.
    pub status: u32,
    /// The request's `request_id`.
    pub request_id: u64,
    /// The active model's version after the request (0 when there is none).
    pub active_model_version: u64,
}

impl ToolReply {
    pub fn new(request_id: u64, status: ToolStatus, active: u64) -> Self {
        Self {
            format_version: FORMAT_VERSION,
            status: status as u32,
            request_id,
            active_model_version: active,
        }
    }
}
