//! Prediction queries: a controller sends joint readings, the daemon answers with where the
//! end-effector is and where each camera sees it, under the active model.

use iceoryx2::prelude::ZeroCopySend;

use crate::{FORMAT_VERSION, MAX_CAMERAS, MAX_JOINTS};

/// A query: "where is the end-effector at these motor readings?".
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("ecoself::PredictionRequest")]
pub struct PredictionRequest {
    /// [`FORMAT_VERSION`].
    pub format_version: u32,
    /// Number of valid entries in `q`.
    pub n_joints: u32,
    /// Chosen by the client, echoed in the reply.
    pub request_id: u64,
    /// Motor readings q, rad (the same quantity the encoders report).
    pub q: [f64; MAX_JOINTS],
}

impl PredictionRequest {
    /// A request for the readings `q` (at most `MAX_JOINTS` are used).
    pub fn new(request_id: u64, q: &[f64]) -> Self {
        let n = q.len().min(MAX_JOINTS);
        let mut qs = [0.0; MAX_JOINTS];
        qs[..n].copy_from_slice(&q[..n]);
        Self { format_version: FORMAT_VERSION, n_joints: n as u32, request_id, q: qs }
    }
}

code_enum! {
    /// Outcome of a prediction query, [`PredictionReply::status`].
    pub enum PredictionStatus {
        /// The reply's geometry is valid.
        Ok = 0,
        /// The daemon has no calibrated model yet.
        NoModel = 1,
        /// `n_joints` differs from the model's joint count.
        WrongJointCount = 2,
        /// A reading is NaN or infinite.
        NonFiniteInput = 3,
        /// The request's `format_version` is not [`FORMAT_VERSION`].
        WrongFormatVersion = 4,
    }
}

/// Where one camera sees the predicted point.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("ecoself::PixelPrediction")]
pub struct PixelPrediction {
    /// Predicted u, pixels.
    pub u: f64,
    /// Predicted v, pixels.
    pub v: f64,
    /// Standard deviation of `u`, pixels.
    pub sigma_u: f64,
    /// Standard deviation of `v`, pixels.
    pub sigma_v: f64,
    /// 1 when the point is in front of the camera and inside its image, else 0.
    pub visible: u32,
    /// Always zero.
    pub reserved: u32,
}

/// The answer to one [`PredictionRequest`].
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("ecoself::PredictionReply")]
pub struct PredictionReply {
    /// [`FORMAT_VERSION`].
    pub format_version: u32,
    /// A [`PredictionStatus`] code; the geometry is meaningful only for `Ok`.
    pub status: u32,
    /// The request's `request_id`.
    pub request_id: u64,
    /// Version of the model that answered (0 when there is none).
    pub model_version: u64,
    /// Number of valid entries in `cameras`.
    pub n_cameras: u32,
    /// Always zero.
    pub reserved: u32,
    /// End-effector position in the world frame, mm.
    pub xyz_mm: [f64; 3],
    /// Covariance of `xyz_mm`, mm², row-major 3×3.
    pub xyz_cov_mm2: [f64; 9],
    /// Per-camera pixel predictions.
    pub cameras: [PixelPrediction; MAX_CAMERAS],
}

impl PredictionReply {
    /// A reply carrying only a status (no geometry), e.g. an error.
    pub fn status_only(request_id: u64, model_version: u64, status: PredictionStatus) -> Self {
        let nan_px = PixelPrediction {
            u: f64::NAN,
            v: f64::NAN,
            sigma_u: f64::NAN,
            sigma_v: f64::NAN,
            visible: 0,
            reserved: 0,
        };
        Self {
            format_version: FORMAT_VERSION,
            status: status as u32,
            request_id,
            model_version,
            n_cameras: 0,
            reserved: 0,
            xyz_mm: [f64::NAN; 3],
            xyz_cov_mm2: [f64::NAN; 9],
            cameras: [nan_px; MAX_CAMERAS],
        }
    }

    /// Standard deviations of x, y, z (square roots of the covariance diagonal), mm.
    pub fn xyz_sigma_mm(&self) -> [f64; 3] {
        [0, 4, 8].map(|i| self.xyz_cov_mm2[i].sqrt())
    }
}
