//! Daemon status: what `ecoselfd` is doing and what it has rejected.

use iceoryx2::prelude::ZeroCopySend;

use crate::{FitStats, FORMAT_VERSION};

code_enum! {
    /// The daemon's state machine (see `docs/architecture.md`).
    pub enum DaemonState {
        /// No model and no samples yet.
        Uninitialised = 0,
        /// Gathering samples for a first calibration.
        Collecting = 1,
        /// A model was fitted and published.
        Calibrated = 2,
        /// Checking new samples against the active model.
        Monitoring = 3,
        /// Residuals have drifted away from the active model.
        Drift = 4,
        /// Re-estimating after drift.
        Adapting = 5,
        /// A re-estimated model has just been promoted to active.
        Promoted = 6,
    }
}

/// Counters of the daemon's input streams: what was accepted and, by reason, what was
/// rejected. The drivers keep one of these each and the status carries their sum.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("ecoself::InputCounters")]
pub struct InputCounters {
    /// CAN frames decoded into joint readings.
    pub can_decoded: u64,
    /// CAN frames with a known id but the wrong length, or a non-data frame (RTR).
    pub can_malformed: u64,
    /// CAN frames whose id no joint mapping claims.
    pub can_unknown_id: u64,
    /// CAN error frames received (bus-off included).
    pub can_error_frames: u64,
    /// Bus-off conditions reported by error frames.
    pub can_bus_off: u64,
    /// Times CAN input was interrupted: interface down or removed, or a socket error.
    pub can_interruptions: u64,
    /// Camera frames accepted.
    pub det_accepted: u64,
    /// Camera frames with a wrong format version or too many markers.
    pub det_malformed: u64,
    /// Camera frames with a NaN or infinite pixel or sigma.
    pub det_non_finite: u64,
    /// Camera frames with a pixel outside the camera's image.
    pub det_out_of_image: u64,
    /// Camera frames from a camera the model does not have.
    pub det_unknown_camera: u64,
    /// Camera frames whose capture time is not after the camera's previous frame.
    pub det_time_backwards: u64,
    /// Camera frames whose capture time lies too far in the future.
    pub det_time_future: u64,
    /// CAN frames the kernel dropped because the socket's receive queue was full (the daemon
    /// read too late): `SO_RXQ_OVFL`'s count.
    pub can_rx_overflow: u64,
    /// Camera frames missing from a camera's `frame_seq` run: dropped by the daemon's full
    /// subscriber buffer (the oldest go first), or never published by the camera.
    pub det_seq_lost: u64,
}

impl InputCounters {
    /// Field-wise sum, for aggregating several drivers.
    pub fn add(&mut self, o: &Self) {
        self.can_decoded += o.can_decoded;
        self.can_malformed += o.can_malformed;
        self.can_unknown_id += o.can_unknown_id;
        self.can_error_frames += o.can_error_frames;
        self.can_bus_off += o.can_bus_off;
        self.can_interruptions += o.can_interruptions;
        self.det_accepted += o.det_accepted;
        self.det_malformed += o.det_malformed;
        self.det_non_finite += o.det_non_finite;
        self.det_out_of_image += o.det_out_of_image;
        self.det_unknown_camera += o.det_unknown_camera;
        self.det_time_backwards += o.det_time_backwards;
        self.det_time_future += o.det_time_future;
        self.can_rx_overflow += o.can_rx_overflow;
        self.det_seq_lost += o.det_seq_lost;
    }
}

/// Periodic status of the daemon.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("ecoself::DaemonStatus")]
pub struct DaemonStatus {
    /// [`FORMAT_VERSION`].
    pub format_version: u32,
    /// A [`DaemonState`] code.
    pub state: u32,
    /// Time of this status, CLOCK_MONOTONIC ns.
    pub time_ns: u64,
    /// Version of the model currently published (0 when none).
    pub active_model_version: u64,
    /// Samples formed since start: one per resting pose (the joint readings and pixels of
    /// its camera frames averaged).
    pub samples_total: u64,
    /// Samples currently held in the buffer.
    pub samples_buffered: u64,
    /// Input counters.
    pub inputs: InputCounters,
    /// Residuals of recent samples against the active model.
    pub last_residuals: FitStats,
    /// Version of the model a rollback returns to (0 when none).
    pub previous_model_version: u64,
    /// Version of the candidate waiting for `ecoself approve` (0 when none).
    pub candidate_model_version: u64,
    /// Drift alarms raised since start.
    pub alarms: u64,
    /// Sequence number of the sample that raised the last alarm (samples are numbered from
    /// 0 in the order formed; `samples_total` is the next one's).
    pub last_alarm_seq: u64,
    /// Samples from the estimated change point to the last alarm, both counted (0 before any
    /// alarm): the detection delay.
    pub last_alarm_delay_samples: u64,
    /// Camera-to-encoder latency in use (ns, subtracted from capture times).
    pub camera_latency_ns: i64,
    /// Standard deviation of an estimated latency (ns); NaN when it is configured.
    pub camera_latency_sigma_ns: f64,
    /// Faults survived since start (`docs/reliability.md`): writes to the state directory
    /// that failed (nothing changed; the daemon serves on with the models on disk).
    pub persist_failures: u64,
    /// Estimation jobs that ended without a model, panics included.
    pub estimation_failures: u64,
    /// Estimation jobs that panicked (caught; the lifecycle went back to where it was).
    pub estimation_panics: u64,
    /// Estimator threads started again after one died.
    pub estimator_restarts: u64,
    /// Estimation jobs whose result the daemon has handled (a model, a held or rejected
    /// candidate, a failure or a panic): with `samples_total` in the status published at the
    /// tick that handled one, it says after which sample a result took effect, which is what
    /// `ecoself replay` needs to reproduce a live run.
    pub estimations_finished: u64,
}

impl DaemonStatus {
    /// A status in `state` with no counts.
    pub fn new(state: DaemonState, time_ns: u64) -> Self {
        Self {
            format_version: FORMAT_VERSION,
            state: state as u32,
            time_ns,
            active_model_version: 0,
            samples_total: 0,
            samples_buffered: 0,
            inputs: InputCounters::default(),
            last_residuals: FitStats::UNKNOWN,
            previous_model_version: 0,
            candidate_model_version: 0,
            alarms: 0,
            last_alarm_seq: 0,
            last_alarm_delay_samples: 0,
            camera_latency_ns: 0,
            camera_latency_sigma_ns: f64::NAN,
            persist_failures: 0,
            estimation_failures: 0,
            estimation_panics: 0,
            estimator_restarts: 0,
            estimations_finished: 0,
        }
    }
}
