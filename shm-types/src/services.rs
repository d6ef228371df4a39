//! Names of the iceoryx2 services `ecoselfd` offers and consumes.
//!
//! A deployment (or a test) isolates itself from others with iceoryx2's root path and file
//! prefix; the names stay the same everywhere so C, C++ and Python clients hard-code them.
pub mod service_names {
    /// Publish-subscribe of [`crate::CameraDetections`], all cameras on one service.
    pub const DETECTIONS: &str = "ecoself/detections";
    /// Publish-subscribe of [`crate::ModelSnapshot`] with history 1 (late joiners get the
    /// active model at once).
    pub const MODEL: &str = "ecoself/model";
    /// Event notified once per model published on [`MODEL`]; a waiting controller then
    /// reads the newest sample there.
    pub const MODEL_CHANGED: &str = "ecoself/model/changed";
    /// Request-response: [`crate::PredictionRequest`] → [`crate::PredictionReply`].
    pub const PREDICT: &str = "ecoself/predict";
    /// Publish-subscribe of [`crate::DaemonStatus`] with history 1.
    pub const STATUS: &str = "ecoself/status";
    /// Request-response: [`crate::CommandRequest`] → [`crate::CommandReply`] (approve,
    /// rollback).
    pub const COMMAND: &str = "ecoself/command";
    /// Publish-subscribe of [`crate::CalibrationNeeds`] with history 1.
    pub const NEEDS: &str = "ecoself/needs";
}
