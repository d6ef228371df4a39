//! The published model snapshot: kinematics, cameras, provenance and fit quality.
//!
//! Kinematics (paper eq. 2 and §II-A): joint *i* has DH parameters `d` (mm, along `z_i`),
//! `r` (mm, along `x_{i+1}`), `alpha` (rad, about `x_{i+1}`); its transform frame *i* → *i+1*
//! is `Rz(θ)·Tz(d)·Tx(r)·Rx(alpha)·Ry(beta)`, where the joint angle θ comes from the motor reading `q`
//! by `q = offset + gear·θ`. The chain sits in the world frame through `base`, frame 1's pose
//! in the world (`X_world = R·X_1 + t`), and the end-effector point is `tool_mm` in frame *n+1*.
//!
//! Cameras: `x_cam = R·X + t`; `x = x_cam/z`, `y = y_cam/z`, `r² = x² + y²`,
//! `f = 1 + k1 r² + k2 r⁴ + k3 r⁶`, `x_d = x·f + 2 p1 x y + p2 (r² + 2x²)`,
//! `y_d = y·f + p1 (r² + 2y²) + 2 p2 x y` (OpenCV's plumb bob), `u = fx·x_d + skew·y_d + cx`,
//! `v = fy·y_d + cy`.

use iceoryx2::prelude::ZeroCopySend;

use crate::{FORMAT_VERSION, MAX_CAMERAS, MAX_JOINTS};

/// Bits of [`ModelSnapshot::flags`].
pub mod model_flags {
    /// The parameters come from a fit to observed samples (not only from a prior).
    pub const FITTED: u32 = 1 << 0;
    /// The camera parameters were refined jointly with the kinematics.
    pub const CAMERAS_REFINED: u32 = 1 << 1;
    /// The monitor currently sees residuals inconsistent with this model.
    pub const DRIFT_SUSPECTED: u32 = 1 << 2;
    /// The model has parameters this snapshot does not carry (each joint's backlash or
    /// compliance, the masses it bends under): its joints and tool point alone do not
    /// predict the arm. The prediction service answers with the whole model; the model file
    /// (`active.json`) holds it.
    pub const EXTENDED: u32 = 1 << 3;
}

/// DH and encoder parameters of one revolute joint (or their standard deviations).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("ecoself::JointParams")]
pub struct JointParams {
    /// Offset along `z_i`, mm.
    pub d_mm: f64,
    /// Offset along `x_{i+1}`, mm.
    pub r_mm: f64,
    /// Twist about `x_{i+1}`, rad.
    pub alpha_rad: f64,
    /// Encoder offset θ̂, rad (motor reading at θ = 0).
    pub offset_rad: f64,
    /// Gear ratio G, dimensionless (motor radians per joint radian).
    pub gear: f64,
    /// Hayati's rotation about `y_{i+1}` (rad), applied after `Rx(alpha)`: 0 unless axes
    /// `i` and `i+1` are nearly parallel, where it replaces the ill-conditioned DH `d`.
    pub beta_rad: f64,
}

impl JointParams {
    /// All six values NaN: the "unknown" standard deviation.
    pub const UNKNOWN: Self = Self {
        d_mm: f64::NAN,
        r_mm: f64::NAN,
        alpha_rad: f64::NAN,
        offset_rad: f64::NAN,
        gear: f64::NAN,
        beta_rad: f64::NAN,
    };
}

/// A rigid transform `X' = R·X + t`, `R` row-major.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("ecoself::BaseTransform")]
pub struct BaseTransform {
    /// Rotation, row-major 3×3.
    pub rotation: [f64; 9],
    /// Translation, mm.
    pub translation_mm: [f64; 3],
}

impl BaseTransform {
    /// The identity transform.
    pub const IDENTITY: Self =
        Self { rotation: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0], translation_mm: [0.0; 3] };
}

/// Intrinsics, distortion and extrinsics of one camera.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("ecoself::CameraParams")]
pub struct CameraParams {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Focal length along u, pixels.
    pub fx: f64,
    /// Focal length along v, pixels.
    pub fy: f64,
    /// Skew, pixels.
    pub skew: f64,
    /// Principal point u, pixels.
    pub cx: f64,
    /// Principal point v, pixels.
    pub cy: f64,
    /// First radial distortion coefficient.
    pub k1: f64,
    /// Second radial distortion coefficient.
    pub k2: f64,
    /// First tangential distortion coefficient.
    pub p1: f64,
    /// Second tangential distortion coefficient.
    pub p2: f64,
    /// Third radial distortion coefficient.
    pub k3: f64,
    /// World → camera rotation, row-major.
    pub rotation: [f64; 9],
    /// World → camera translation, mm.
    pub translation_mm: [f64; 3],
    /// Standard deviations of `fx, fy, skew, cx, cy, k1, k2, p1, p2, k3`, in that order
    /// (NaN when pinned).
    pub intrinsics_sigma: [f64; 10],
}

impl CameraParams {
    /// A distortion-free camera at the world origin looking along +z.
    pub fn pinhole(width: u32, height: u32, f: f64) -> Self {
        Self {
            width,
            height,
            fx: f,
            fy: f,
            skew: 0.0,
            cx: f64::from(width) / 2.0,
            cy: f64::from(height) / 2.0,
            k1: 0.0,
            k2: 0.0,
            p1: 0.0,
            p2: 0.0,
            k3: 0.0,
            rotation: BaseTransform::IDENTITY.rotation,
            translation_mm: [0.0; 3],
            intrinsics_sigma: [f64::NAN; 10],
        }
    }
}

/// Residual statistics of a fit (or of recent samples against the active model).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("ecoself::FitStats")]
pub struct FitStats {
    /// RMS 3D residual of triangulated end-effector points, mm.
    pub rms_3d_mm: f64,
    /// RMS reprojection residual over all cameras, pixels.
    pub rms_px: f64,
    /// RMS reprojection residual per camera, pixels (NaN for absent cameras).
    pub camera_rms_px: [f64; MAX_CAMERAS],
}

impl FitStats {
    /// No statistics yet.
    pub const UNKNOWN: Self =
        Self { rms_3d_mm: f64::NAN, rms_px: f64::NAN, camera_rms_px: [f64::NAN; MAX_CAMERAS] };
}

/// The model `ecoselfd` publishes: one immutable, versioned snapshot.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("ecoself::ModelSnapshot")]
pub struct ModelSnapshot {
    /// [`FORMAT_VERSION`].
    pub format_version: u32,
    /// [`model_flags`] bits.
    pub flags: u32,
    /// Monotonic model version; a newer model always has a larger one.
    pub model_version: u64,
    /// Version this model was derived from (0 for the first).
    pub parent_version: u64,
    /// Creation time, CLOCK_REALTIME ns (for humans and logs; never compared).
    pub created_realtime_ns: u64,
    /// Number of samples the fit used.
    pub samples_fitted: u64,
    /// Capture time of the oldest fitted sample, CLOCK_MONOTONIC ns.
    pub samples_first_ns: u64,
    /// Capture time of the newest fitted sample, CLOCK_MONOTONIC ns.
    pub samples_last_ns: u64,
    /// Number of valid entries in `joints` / `joints_sigma`.
    pub n_joints: u32,
    /// Number of valid entries in `cameras`.
    pub n_cameras: u32,
    /// Per-joint parameters.
    pub joints: [JointParams; MAX_JOINTS],
    /// Per-joint standard deviations (NaN when pinned).
    pub joints_sigma: [JointParams; MAX_JOINTS],
    /// World → frame 1.
    pub base: BaseTransform,
    /// Standard deviations of the base pose: small rotations about world x, y, z (rad), then
    /// translation x, y, z (mm).
    pub base_sigma: [f64; 6],
    /// End-effector point in frame n+1, mm.
    pub tool_mm: [f64; 3],
    /// Standard deviations of `tool_mm`, mm.
    pub tool_sigma_mm: [f64; 3],
    /// Cameras.
    pub cameras: [CameraParams; MAX_CAMERAS],
    /// Residuals of the fit that produced this model.
    pub fit: FitStats,
}

impl ModelSnapshot {
    /// An empty snapshot (no joints, no cameras, all statistics unknown) of `model_version`.
    pub fn empty(model_version: u64) -> Self {
        Self {
            format_version: FORMAT_VERSION,
            flags: 0,
            model_version,
            parent_version: 0,
            created_realtime_ns: 0,
            samples_fitted: 0,
            samples_first_ns: 0,
            samples_last_ns: 0,
            n_joints: 0,
            n_cameras: 0,
            joints: [JointParams {
                d_mm: 0.0,
                r_mm: 0.0,
                alpha_rad: 0.0,
                offset_rad: 0.0,
                gear: 1.0,
                beta_rad: 0.0,
            }; MAX_JOINTS],
            joints_sigma: [JointParams::UNKNOWN; MAX_JOINTS],
            base: BaseTransform::IDENTITY,
            base_sigma: [f64::NAN; 6],
            tool_mm: [0.0; 3],
            tool_sigma_mm: [f64::NAN; 3],
            cameras: [CameraParams::pinhole(0, 0, 0.0); MAX_CAMERAS],
            fit: FitStats::UNKNOWN,
        }
    }
}
