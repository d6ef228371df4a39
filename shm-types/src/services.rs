//! Names of the iceoryx2 services `ecoselfd` offers and consumes.
//!
//! A deployment (or a test) isolates itself from others with iceoryx2's root path and file
//! prefix; the names stay the same everywhere so C, C++ and Python clients hard-code them.
/// The detection service's settings. Every process that opens the service (the daemon, a
/// camera pipeline, the recorder) must ask for the same, or opening it fails; so they are
/// here, in the C header and in the Python mirror, and not in each program.
pub mod detection_service {
    /// Frames a subscriber holds before the oldest is overwritten (iceoryx2 safe overflow):
    /// 8.5 s of two 60 Hz cameras, so a subscriber stalled by its machine (a loaded robot
    /// computer, an emulated CPU) loses none; 64 lost 3–15 % in the test VM, and 256 (2 s)
    /// still lost 64 frames of a live run there on 2026-12-20, while the first calibration
    /// took the emulated CPU. Each publisher's shared memory holds this many frames for
    /// each of [`MAX_SUBSCRIBERS`]: 1024 × 4 × 2080 bytes, 8.5 MB.
    pub const SUBSCRIBER_BUFFER: usize = 1024;
    /// Subscribers at most: the daemon, a recorder and two more.
    pub const MAX_SUBSCRIBERS: usize = 4;
}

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
    /// Event a prediction client notifies after sending a request: the daemon's server
    /// thread sleeps on it and answers at once (without it, within 5 ms).
    pub const PREDICT_REQUESTED: &str = "ecoself/predict/requested";
    /// Event the daemon notifies after answering prediction requests: a waiting client
    /// sleeps on it instead of polling for its reply.
    pub const PREDICT_ANSWERED: &str = "ecoself/predict/answered";
    /// Publish-subscribe of [`crate::DaemonStatus`] with history 1.
    pub const STATUS: &str = "ecoself/status";
    /// Request-response: [`crate::CommandRequest`] → [`crate::CommandReply`] (approve,
    /// rollback).
    pub const COMMAND: &str = "ecoself/command";
    /// Event a command client notifies after sending a request (as [`PREDICT_REQUESTED`]).
    pub const COMMAND_REQUESTED: &str = "ecoself/command/requested";
    /// Event the daemon notifies after answering commands (as [`PREDICT_ANSWERED`]).
    pub const COMMAND_ANSWERED: &str = "ecoself/command/answered";
    /// Publish-subscribe of [`crate::CalibrationNeeds`] with history 1.
    pub const NEEDS: &str = "ecoself/needs";
    /// Request-response: [`crate::ToolRequest`] → [`crate::ToolReply`] (the tool now held).
    pub const TOOL: &str = "ecoself/tool";
    /// Event a tool client notifies after sending a request (as [`PREDICT_REQUESTED`]).
    pub const TOOL_REQUESTED: &str = "ecoself/tool/requested";
    /// Event the daemon notifies after answering tool requests (as [`PREDICT_ANSWERED`]).
    pub const TOOL_ANSWERED: &str = "ecoself/tool/answered";
}
