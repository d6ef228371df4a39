//! iceoryx2 input and output: detections, operator commands and the tool held in; model /
//! status / needs / predictions out.
//!
//! Every service is opened through one function in `services.rs`, so creators and openers
//! always agree on its settings. Publishers of "latest value" services (model, status) keep
//! a history of one, so a controller that starts later receives the current value at once;
//! that delivery happens when the publisher runs `update_connections()`, which the owner
//! does on every loop tick ([`LatestPublisher::tick`]).

mod command;
mod config;
mod detections;
mod latest;
mod predict;
mod request;
mod services;
mod tool;

pub use command::{CommandClient, CommandOutcome, CommandServer};
pub use config::{IpcConfig, IpcError, IpcNode};
pub use detections::{
    DetectionIntake, DetectionPublisher, DetectionRejection, DetectionSubscriber, DetectionTap,
    DetectionValidator, ImageSize,
};
pub use latest::{LatestPublisher, LatestSubscriber, ModelPublisher, ModelWatcher};
pub use predict::{PredictionClient, PredictionService, PredictionServiceError, Predictor};
pub use tool::{ToolClient, ToolServer};
