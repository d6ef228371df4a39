//! The one definition of each service's settings.

use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe, request_response};
use shm_types::{service_names, CameraDetections};

use super::config::{ipc_err, IpcError, IpcNode};
use super::request::Wake;

/// The prediction service's events.
pub(crate) const PREDICT_WAKE: Wake =
    Wake { requested: service_names::PREDICT_REQUESTED, answered: service_names::PREDICT_ANSWERED };
/// The command service's events.
pub(crate) const COMMAND_WAKE: Wake =
    Wake { requested: service_names::COMMAND_REQUESTED, answered: service_names::COMMAND_ANSWERED };
/// The tool service's events.
pub(crate) const TOOL_WAKE: Wake =
    Wake { requested: service_names::TOOL_REQUESTED, answered: service_names::TOOL_ANSWERED };

fn name(n: &str) -> Result<ServiceName, IpcError> {
    ServiceName::new(n).map_err(ipc_err(format!("service name {n:?}")))
}

/// A publish-subscribe service whose subscribers receive the last value when they connect.
pub(crate) fn latest<T>(
    node: &IpcNode,
    service: &str,
) -> Result<publish_subscribe::PortFactory<ipc::Service, T, ()>, IpcError>
where
    T: ZeroCopySend + std::fmt::Debug + 'static,
{
    node.node
        .service_builder(&name(service)?)
        .publish_subscribe::<T>()
        .history_size(1)
        .subscriber_max_buffer_size(1)
        .max_publishers(1)
        .max_subscribers(16)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(ipc_err(format!("open service {service}")))
}

/// Camera detections: several camera publishers, one subscriber (the daemon); a slow reader
/// loses the oldest frames, never blocks a camera.
pub(crate) fn detections(
    node: &IpcNode,
) -> Result<publish_subscribe::PortFactory<ipc::Service, CameraDetections, ()>, IpcError> {
    node.node
        .service_builder(&name(service_names::DETECTIONS)?)
        .publish_subscribe::<CameraDetections>()
        .subscriber_max_buffer_size(shm_types::detection_service::SUBSCRIBER_BUFFER)
        .max_publishers(shm_types::MAX_CAMERAS)
        .max_subscribers(shm_types::detection_service::MAX_SUBSCRIBERS)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(ipc_err(format!("open service {}", service_names::DETECTIONS)))
}

/// The "model changed" event.
pub(crate) fn model_changed(node: &IpcNode) -> Result<event::PortFactory<ipc::Service>, IpcError> {
    node.node
        .service_builder(&name(service_names::MODEL_CHANGED)?)
        .event()
        .max_listeners(16)
        .open_or_create()
        .map_err(ipc_err(format!("open service {}", service_names::MODEL_CHANGED)))
}

/// One of the events that wake a request-response service's server or its clients
/// (`request.rs`).
pub(crate) fn wake_event(
    node: &IpcNode,
    service: &str,
) -> Result<event::PortFactory<ipc::Service>, IpcError> {
    node.node
        .service_builder(&name(service)?)
        .event()
        .max_listeners(16)
        .max_notifiers(16)
        .open_or_create()
        .map_err(ipc_err(format!("open service {service}")))
}

/// A request-response service (predictions, commands): one server (the daemon), any client.
pub(crate) fn request_response<Req, Resp>(
    node: &IpcNode,
    service: &str,
) -> Result<request_response::PortFactory<ipc::Service, Req, (), Resp, ()>, IpcError>
where
    Req: ZeroCopySend + std::fmt::Debug + 'static,
    Resp: ZeroCopySend + std::fmt::Debug + 'static,
{
    node.node
        .service_builder(&name(service)?)
        .request_response::<Req, Resp>()
        .max_clients(16)
        .max_servers(1)
        .open_or_create()
        .map_err(ipc_err(format!("open service {service}")))
}
