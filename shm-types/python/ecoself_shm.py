"""ctypes mirror of ecoself's shared-memory payloads (shm-types/src, include/ecoself_shm.h).

Each class's type_name() is the Rust #[type_name(..)], so iceoryx2's Python package opens
the daemon's services with these types. Units: mm, rad, px, ns; timestamps CLOCK_MONOTONIC
except ModelSnapshot.created_realtime_ns. Unknown floats are NaN.
"""

import ctypes

FORMAT_VERSION = 5
MAX_JOINTS = 16
MAX_CAMERAS = 4
MAX_MARKERS = 64

SERVICE_DETECTIONS = "ecoself/detections"
# The detection service's settings every opener must ask for (shm_types::detection_service).
DETECTIONS_SUBSCRIBER_BUFFER = 1024
DETECTIONS_MAX_SUBSCRIBERS = 4
SERVICE_MODEL = "ecoself/model"
SERVICE_MODEL_CHANGED = "ecoself/model/changed"
SERVICE_PREDICT = "ecoself/predict"
# Events paired with a request-response service: notify *_REQUESTED after sending a request
# (the daemon answers at once; without it, within 5 ms), wait on *_ANSWERED for the reply.
SERVICE_PREDICT_REQUESTED = "ecoself/predict/requested"
SERVICE_PREDICT_ANSWERED = "ecoself/predict/answered"
SERVICE_STATUS = "ecoself/status"
SERVICE_COMMAND = "ecoself/command"
SERVICE_COMMAND_REQUESTED = "ecoself/command/requested"
SERVICE_COMMAND_ANSWERED = "ecoself/command/answered"
SERVICE_NEEDS = "ecoself/needs"
SERVICE_TOOL = "ecoself/tool"
SERVICE_TOOL_REQUESTED = "ecoself/tool/requested"
SERVICE_TOOL_ANSWERED = "ecoself/tool/answered"

# Codes and flags (docs/io.md "Codes"; a reader treats an unknown code as an error).
MODEL_FLAG_FITTED = 1 << 0
MODEL_FLAG_CAMERAS_REFINED = 1 << 1
MODEL_FLAG_DRIFT_SUSPECTED = 1 << 2
MODEL_FLAG_EXTENDED = 1 << 3
# PredictionReply.status
PREDICTION_OK = 0
PREDICTION_NO_MODEL = 1
PREDICTION_WRONG_JOINT_COUNT = 2
PREDICTION_NON_FINITE_INPUT = 3
PREDICTION_WRONG_FORMAT_VERSION = 4
# DaemonStatus.state
STATE_UNINITIALISED = 0
STATE_COLLECTING = 1
STATE_CALIBRATED = 2
STATE_MONITORING = 3
STATE_DRIFT = 4
STATE_ADAPTING = 5
STATE_PROMOTED = 6
# CommandRequest.command
COMMAND_APPROVE = 1
COMMAND_ROLLBACK = 2
# CommandReply.status
COMMAND_OK = 0
COMMAND_NO_CANDIDATE = 1
COMMAND_NO_PREVIOUS = 2
COMMAND_VERSION_MISMATCH = 3
COMMAND_PERSIST_FAILED = 4
COMMAND_UNKNOWN_COMMAND = 5
COMMAND_WRONG_FORMAT_VERSION = 6
# ToolReply.status
TOOL_OK = 0
TOOL_NO_MODEL = 1
TOOL_NO_COMPLIANCE = 2
TOOL_INVALID_MASS = 3
TOOL_VERSION_MISMATCH = 4
TOOL_PERSIST_FAILED = 5
TOOL_WRONG_FORMAT_VERSION = 6
# CalibrationNeeds.next_kind
NEXT_POSE_NONE = 0
NEXT_POSE_HOME = 1
NEXT_POSE_ARC = 2
NEXT_POSE_ANYWHERE = 3
NEXT_POSE_PROPOSED = 4

f64 = ctypes.c_double
u32 = ctypes.c_uint32
u64 = ctypes.c_uint64
i64 = ctypes.c_int64


class _Payload(ctypes.Structure):
    """Base: type_name() from the class attribute _type_name_."""

    _type_name_ = ""

    @classmethod
    def type_name(cls) -> str:
        return cls._type_name_


class Marker(_Payload):
    _type_name_ = "ecoself::Marker"
    _fields_ = [("u", f64), ("v", f64), ("sigma_px", f64), ("id", u32), ("reserved", u32)]


class CameraDetections(_Payload):
    _type_name_ = "ecoself::CameraDetections"
    _fields_ = [
        ("format_version", u32),
        ("camera_id", u32),
        ("frame_seq", u64),
        ("capture_time_ns", u64),
        ("n_markers", u32),
        ("reserved", u32),
        ("markers", Marker * MAX_MARKERS),
    ]


class JointParams(_Payload):
    _type_name_ = "ecoself::JointParams"
    _fields_ = [("d_mm", f64), ("r_mm", f64), ("alpha_rad", f64), ("offset_rad", f64), ("gear", f64), ("beta_rad", f64)]


class BaseTransform(_Payload):
    _type_name_ = "ecoself::BaseTransform"
    _fields_ = [("rotation", f64 * 9), ("translation_mm", f64 * 3)]


class CameraParams(_Payload):
    _type_name_ = "ecoself::CameraParams"
    _fields_ = [
        ("width", u32),
        ("height", u32),
        ("fx", f64),
        ("fy", f64),
        ("skew", f64),
        ("cx", f64),
        ("cy", f64),
        ("k1", f64),
        ("k2", f64),
        ("p1", f64),
        ("p2", f64),
        ("k3", f64),
        ("rotation", f64 * 9),
        ("translation_mm", f64 * 3),
        ("intrinsics_sigma", f64 * 10),
    ]


class FitStats(_Payload):
    _type_name_ = "ecoself::FitStats"
    _fields_ = [("rms_3d_mm", f64), ("rms_px", f64), ("camera_rms_px", f64 * MAX_CAMERAS)]


class ModelSnapshot(_Payload):
    _type_name_ = "ecoself::ModelSnapshot"
    _fields_ = [
        ("format_version", u32),
        ("flags", u32),
        ("model_version", u64),
        ("parent_version", u64),
        ("created_realtime_ns", u64),
        ("samples_fitted", u64),
        ("samples_first_ns", u64),
        ("samples_last_ns", u64),
        ("n_joints", u32),
        ("n_cameras", u32),
        ("joints", JointParams * MAX_JOINTS),
        ("joints_sigma", JointParams * MAX_JOINTS),
        ("base", BaseTransform),
        ("base_sigma", f64 * 6),
        ("tool_mm", f64 * 3),
        ("tool_sigma_mm", f64 * 3),
        ("cameras", CameraParams * MAX_CAMERAS),
        ("fit", FitStats),
    ]


class PredictionRequest(_Payload):
    _type_name_ = "ecoself::PredictionRequest"
    _fields_ = [("format_version", u32), ("n_joints", u32), ("request_id", u64), ("q", f64 * MAX_JOINTS)]


class PixelPrediction(_Payload):
    _type_name_ = "ecoself::PixelPrediction"
    _fields_ = [
        ("u", f64),
        ("v", f64),
        ("sigma_u", f64),
        ("sigma_v", f64),
        ("visible", u32),
        ("reserved", u32),
    ]


class PredictionReply(_Payload):
    _type_name_ = "ecoself::PredictionReply"
    _fields_ = [
        ("format_version", u32),
        ("status", u32),
        ("request_id", u64),
        ("model_version", u64),
        ("n_cameras", u32),
        ("reserved", u32),
        ("xyz_mm", f64 * 3),
        ("xyz_cov_mm2", f64 * 9),
        ("cameras", PixelPrediction * MAX_CAMERAS),
    ]


class InputCounters(_Payload):
    _type_name_ = "ecoself::InputCounters"
    _fields_ = [
        (name, u64)
        for name in (
            "can_decoded",
            "can_malformed",
            "can_unknown_id",
            "can_error_frames",
            "can_bus_off",
            "can_interruptions",
            "det_accepted",
            "det_malformed",
            "det_non_finite",
            "det_out_of_image",
            "det_unknown_camera",
            "det_time_backwards",
            "det_time_future",
            "can_rx_overflow",
            "det_seq_lost",
        )
    ]


class DaemonStatus(_Payload):
    _type_name_ = "ecoself::DaemonStatus"
    _fields_ = [
        ("format_version", u32),
        ("state", u32),
        ("time_ns", u64),
        ("active_model_version", u64),
        ("samples_total", u64),
        ("samples_buffered", u64),
        ("inputs", InputCounters),
        ("last_residuals", FitStats),
        ("previous_model_version", u64),
        ("candidate_model_version", u64),
        ("alarms", u64),
        ("last_alarm_seq", u64),
        ("last_alarm_delay_samples", u64),
        ("camera_latency_ns", i64),
        ("camera_latency_sigma_ns", f64),
        ("persist_failures", u64),
        ("estimation_failures", u64),
        ("estimation_panics", u64),
        ("estimator_restarts", u64),
        ("estimations_finished", u64),
    ]


class CommandRequest(_Payload):
    _type_name_ = "ecoself::CommandRequest"
    _fields_ = [("format_version", u32), ("command", u32), ("request_id", u64), ("expected_version", u64)]


class CommandReply(_Payload):
    _type_name_ = "ecoself::CommandReply"
    _fields_ = [
        ("format_version", u32),
        ("status", u32),
        ("request_id", u64),
        ("active_model_version", u64),
        ("candidate_model_version", u64),
    ]


class CalibrationNeeds(_Payload):
    _type_name_ = "ecoself::CalibrationNeeds"
    _fields_ = [
        ("format_version", u32),
        ("n_joints", u32),
        ("home_needed", u32),
        ("random_needed", u32),
        ("arc_needed", u32 * MAX_JOINTS),
        ("next_kind", u32),
        ("next_joint", u32),
        ("home_q", f64 * MAX_JOINTS),
        ("next_q", f64 * MAX_JOINTS),
    ]


class ToolRequest(_Payload):
    """The mass (kg) the robot now holds at its tool point, 0 when it released the tool."""

    _type_name_ = "ecoself::ToolRequest"
    _fields_ = [
        ("format_version", u32),
        ("reserved", u32),
        ("request_id", u64),
        ("expected_version", u64),
        ("tool_mass_kg", f64),
    ]


class ToolReply(_Payload):
    _type_name_ = "ecoself::ToolReply"
    _fields_ = [("format_version", u32), ("status", u32), ("request_id", u64), ("active_model_version", u64)]


PAYLOADS = [
    Marker,
    CameraDetections,
    JointParams,
    BaseTransform,
    CameraParams,
    FitStats,
    ModelSnapshot,
    PredictionRequest,
    PixelPrediction,
    PredictionReply,
    InputCounters,
    DaemonStatus,
    CommandRequest,
    CommandReply,
    CalibrationNeeds,
    ToolRequest,
    ToolReply,
]
