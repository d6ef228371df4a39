/*
 * ecoself shared-memory payloads (iceoryx2), format version 5.
 *
 * Mirrors shm-types/src (Rust, #[repr(C)]); tests/c_header.rs in that crate compiles this
 * header and compares every sizeof/offsetof with the Rust definitions. All padding is
 * explicit (reserved fields, always zero).
 *
 * Units: mm, rad, px, ns. Timestamps are CLOCK_MONOTONIC ns except
 * ecoself_model_snapshot.created_realtime_ns (CLOCK_REALTIME, for humans). Unknown floats
 * (absent sigma, std dev of a pinned parameter) are NaN.
 *
 * Kinematics: joint i transform (frame i -> i+1) = Rz(theta) Tz(d) Tx(r) Rx(alpha) Ry(beta_rad), with the
 * motor reading q = offset + gear * theta; base = frame 1's pose in the world (X_world = R X_1 + t);
 * tool = end-effector point
 * in frame n+1. Cameras: x_cam = R X + t, x = x_cam/z, y = y_cam/z, r2 = x^2 + y^2,
 * f = 1 + k1 r2 + k2 r2^2 + k3 r2^3, x_d = x f + 2 p1 x y + p2 (r2 + 2 x^2),
 * y_d = y f + p1 (r2 + 2 y^2) + 2 p2 x y (OpenCV's plumb bob), u = fx x_d + skew y_d + cx,
 * v = fy y_d + cy.
 * Matrices are row-major.
 *
 * iceoryx2 type names (must match when opening a service from C/C++/Python) are given next to
 * each struct; service names are the ECOSELF_SERVICE_* strings.
 */
#ifndef ECOSELF_SHM_H
#define ECOSELF_SHM_H

#include <stdint.h>

#define ECOSELF_FORMAT_VERSION 5u
#define ECOSELF_MAX_JOINTS 16
#define ECOSELF_MAX_CAMERAS 4
#define ECOSELF_MAX_MARKERS 64

#define ECOSELF_SERVICE_DETECTIONS "ecoself/detections"
#define ECOSELF_SERVICE_MODEL "ecoself/model"
#define ECOSELF_SERVICE_MODEL_CHANGED "ecoself/model/changed"
#define ECOSELF_SERVICE_PREDICT "ecoself/predict"
/* Events paired with a request-response service: notify REQUESTED after sending a request
 * (the daemon answers at once; without it, within 5 ms), wait on ANSWERED for the reply. */
#define ECOSELF_SERVICE_PREDICT_REQUESTED "ecoself/predict/requested"
#define ECOSELF_SERVICE_PREDICT_ANSWERED "ecoself/predict/answered"
#define ECOSELF_SERVICE_STATUS "ecoself/status"
#define ECOSELF_SERVICE_COMMAND "ecoself/command"
#define ECOSELF_SERVICE_COMMAND_REQUESTED "ecoself/command/requested"
#define ECOSELF_SERVICE_COMMAND_ANSWERED "ecoself/command/answered"
#define ECOSELF_SERVICE_NEEDS "ecoself/needs"
#define ECOSELF_SERVICE_TOOL "ecoself/tool"
#define ECOSELF_SERVICE_TOOL_REQUESTED "ecoself/tool/requested"
#define ECOSELF_SERVICE_TOOL_ANSWERED "ecoself/tool/answered"
/* Settings of the detection service every opener must ask for (iceoryx2). */
#define ECOSELF_DETECTIONS_SUBSCRIBER_BUFFER 1024
#define ECOSELF_DETECTIONS_MAX_SUBSCRIBERS 4

/* ecoself_model_snapshot.flags bits */
#define ECOSELF_MODEL_FLAG_FITTED (1u << 0)
#define ECOSELF_MODEL_FLAG_CAMERAS_REFINED (1u << 1)
#define ECOSELF_MODEL_FLAG_DRIFT_SUSPECTED (1u << 2)
/* the model has parameters the snapshot does not carry (backlash, compliance): use the
   prediction service, or the model file active.json */
#define ECOSELF_MODEL_FLAG_EXTENDED (1u << 3)

/* ecoself_prediction_reply.status */
enum ecoself_prediction_status {
    ECOSELF_PREDICTION_OK = 0,
    ECOSELF_PREDICTION_NO_MODEL = 1,
    ECOSELF_PREDICTION_WRONG_JOINT_COUNT = 2,
    ECOSELF_PREDICTION_NON_FINITE_INPUT = 3,
    ECOSELF_PREDICTION_WRONG_FORMAT_VERSION = 4
};

/* ecoself_daemon_status.state */
enum ecoself_daemon_state {
    ECOSELF_STATE_UNINITIALISED = 0,
    ECOSELF_STATE_COLLECTING = 1,
    ECOSELF_STATE_CALIBRATED = 2,
    ECOSELF_STATE_MONITORING = 3,
    ECOSELF_STATE_DRIFT = 4,
    ECOSELF_STATE_ADAPTING = 5,
    ECOSELF_STATE_PROMOTED = 6
};

/* ecoself_command_request.command */
enum ecoself_command_kind {
    ECOSELF_COMMAND_APPROVE = 1,
    ECOSELF_COMMAND_ROLLBACK = 2
};

/* ecoself_command_reply.status */
enum ecoself_command_status {
    ECOSELF_COMMAND_OK = 0,
    ECOSELF_COMMAND_NO_CANDIDATE = 1,
    ECOSELF_COMMAND_NO_PREVIOUS = 2,
    ECOSELF_COMMAND_VERSION_MISMATCH = 3,
    ECOSELF_COMMAND_PERSIST_FAILED = 4,
    ECOSELF_COMMAND_UNKNOWN_COMMAND = 5,
    ECOSELF_COMMAND_WRONG_FORMAT_VERSION = 6
};

/* ecoself_tool_reply.status */
enum ecoself_tool_status {
    ECOSELF_TOOL_OK = 0,
    ECOSELF_TOOL_NO_MODEL = 1,
    ECOSELF_TOOL_NO_COMPLIANCE = 2,
    ECOSELF_TOOL_INVALID_MASS = 3,
    ECOSELF_TOOL_VERSION_MISMATCH = 4,
    ECOSELF_TOOL_PERSIST_FAILED = 5,
    ECOSELF_TOOL_WRONG_FORMAT_VERSION = 6
};

/* ecoself_calibration_needs.next_kind */
enum ecoself_next_pose {
    ECOSELF_NEXT_POSE_NONE = 0,
    ECOSELF_NEXT_POSE_HOME = 1,
    ECOSELF_NEXT_POSE_ARC = 2,
    ECOSELF_NEXT_POSE_ANYWHERE = 3,
    ECOSELF_NEXT_POSE_PROPOSED = 4
};

/* type name "ecoself::Marker" */
typedef struct ecoself_marker {
    double u;
    double v;
    double sigma_px; /* NaN when unknown */
    uint32_t id;
    uint32_t reserved;
} ecoself_marker;

/* type name "ecoself::CameraDetections" */
typedef struct ecoself_camera_detections {
    uint32_t format_version;
    uint32_t camera_id;
    uint64_t frame_seq;
    uint64_t capture_time_ns; /* CLOCK_MONOTONIC, exposure mid-point */
    uint32_t n_markers;
    uint32_t reserved;
    ecoself_marker markers[ECOSELF_MAX_MARKERS];
} ecoself_camera_detections;

/* type name "ecoself::JointParams" */
typedef struct ecoself_joint_params {
    double d_mm;
    double r_mm;
    double alpha_rad;
    double offset_rad;
    double gear;
    double beta_rad; /* Hayati rotation about y_{i+1} after Rx(alpha); 0 unless axes i, i+1 nearly parallel */
} ecoself_joint_params;

/* type name "ecoself::BaseTransform" */
typedef struct ecoself_base_transform {
    double rotation[9];
    double translation_mm[3];
} ecoself_base_transform;

/* type name "ecoself::CameraParams" */
typedef struct ecoself_camera_params {
    uint32_t width;
    uint32_t height;
    double fx;
    double fy;
    double skew;
    double cx;
    double cy;
    double k1;
    double k2;
    double p1;
    double p2;
    double k3;
    double rotation[9];
    double translation_mm[3];
    double intrinsics_sigma[10]; /* fx, fy, skew, cx, cy, k1, k2, p1, p2, k3 */
} ecoself_camera_params;

/* type name "ecoself::FitStats" */
typedef struct ecoself_fit_stats {
    double rms_3d_mm;
    double rms_px;
    double camera_rms_px[ECOSELF_MAX_CAMERAS];
} ecoself_fit_stats;

/* type name "ecoself::ModelSnapshot" */
typedef struct ecoself_model_snapshot {
    uint32_t format_version;
    uint32_t flags;
    uint64_t model_version;
    uint64_t parent_version;
    uint64_t created_realtime_ns; /* CLOCK_REALTIME */
    uint64_t samples_fitted;
    uint64_t samples_first_ns; /* CLOCK_MONOTONIC */
    uint64_t samples_last_ns;  /* CLOCK_MONOTONIC */
    uint32_t n_joints;
    uint32_t n_cameras;
    ecoself_joint_params joints[ECOSELF_MAX_JOINTS];
    ecoself_joint_params joints_sigma[ECOSELF_MAX_JOINTS];
    ecoself_base_transform base;
    double base_sigma[6]; /* rot x, y, z (rad), trans x, y, z (mm) */
    double tool_mm[3];
    double tool_sigma_mm[3];
    ecoself_camera_params cameras[ECOSELF_MAX_CAMERAS];
    ecoself_fit_stats fit;
} ecoself_model_snapshot;

/* type name "ecoself::PredictionRequest" */
typedef struct ecoself_prediction_request {
    uint32_t format_version;
    uint32_t n_joints;
    uint64_t request_id;
    double q[ECOSELF_MAX_JOINTS]; /* motor readings, rad */
} ecoself_prediction_request;

/* type name "ecoself::PixelPrediction" */
typedef struct ecoself_pixel_prediction {
    double u;
    double v;
    double sigma_u;
    double sigma_v;
    uint32_t visible;
    uint32_t reserved;
} ecoself_pixel_prediction;

/* type name "ecoself::PredictionReply" */
typedef struct ecoself_prediction_reply {
    uint32_t format_version;
    uint32_t status; /* enum ecoself_prediction_status */
    uint64_t request_id;
    uint64_t model_version;
    uint32_t n_cameras;
    uint32_t reserved;
    double xyz_mm[3];
    double xyz_cov_mm2[9];
    ecoself_pixel_prediction cameras[ECOSELF_MAX_CAMERAS];
} ecoself_prediction_reply;

/* type name "ecoself::InputCounters" */
typedef struct ecoself_input_counters {
    uint64_t can_decoded;
    uint64_t can_malformed;
    uint64_t can_unknown_id;
    uint64_t can_error_frames;
    uint64_t can_bus_off;
    uint64_t can_interruptions;
    uint64_t det_accepted;
    uint64_t det_malformed;
    uint64_t det_non_finite;
    uint64_t det_out_of_image;
    uint64_t det_unknown_camera;
    uint64_t det_time_backwards;
    uint64_t det_time_future;
    uint64_t can_rx_overflow; /* frames the kernel dropped: socket receive queue full (SO_RXQ_OVFL) */
    uint64_t det_seq_lost;    /* frames missing from a camera's frame_seq run (subscriber buffer full) */
} ecoself_input_counters;

/* type name "ecoself::DaemonStatus" */
typedef struct ecoself_daemon_status {
    uint32_t format_version;
    uint32_t state; /* enum ecoself_daemon_state */
    uint64_t time_ns;
    uint64_t active_model_version;
    uint64_t samples_total;
    uint64_t samples_buffered;
    ecoself_input_counters inputs;
    ecoself_fit_stats last_residuals;
    uint64_t previous_model_version;
    uint64_t candidate_model_version;
    uint64_t alarms;
    uint64_t last_alarm_seq;
    uint64_t last_alarm_delay_samples;
    int64_t camera_latency_ns;
    double camera_latency_sigma_ns; /* NaN when configured, not estimated */
    uint64_t persist_failures;      /* state-directory writes that failed (nothing changed) */
    uint64_t estimation_failures;   /* estimation jobs without a model, panics included */
    uint64_t estimation_panics;     /* estimation jobs that panicked (caught) */
    uint64_t estimator_restarts;    /* estimator threads started again after one died */
    uint64_t estimations_finished;  /* estimation jobs whose result was handled */
} ecoself_daemon_status;

/* type name "ecoself::CommandRequest" */
typedef struct ecoself_command_request {
    uint32_t format_version;
    uint32_t command; /* enum ecoself_command_kind */
    uint64_t request_id;
    uint64_t expected_version; /* approve: candidate, rollback: active; 0 = any */
} ecoself_command_request;

/* type name "ecoself::CommandReply" */
typedef struct ecoself_command_reply {
    uint32_t format_version;
    uint32_t status; /* enum ecoself_command_status */
    uint64_t request_id;
    uint64_t active_model_version;
    uint64_t candidate_model_version;
} ecoself_command_reply;

/* type name "ecoself::CalibrationNeeds" */
typedef struct ecoself_calibration_needs {
    uint32_t format_version;
    uint32_t n_joints;
    uint32_t home_needed;
    uint32_t random_needed;
    uint32_t arc_needed[ECOSELF_MAX_JOINTS];
    uint32_t next_kind; /* enum ecoself_next_pose */
    uint32_t next_joint;
    double home_q[ECOSELF_MAX_JOINTS]; /* NaN until known */
    double next_q[ECOSELF_MAX_JOINTS]; /* NaN where any reading will do */
} ecoself_calibration_needs;

/* The tool a controller gripped (or released): the daemon bends a model that learnt
 * compliance under its mass. */
/* type name "ecoself::ToolRequest" */
typedef struct ecoself_tool_request {
    uint32_t format_version;
    uint32_t reserved;
    uint64_t request_id;
    uint64_t expected_version; /* the active model the client means; 0 = any */
    double tool_mass_kg;       /* finite and >= 0; 0 when the tool was released */
} ecoself_tool_request;

/* type name "ecoself::ToolReply" */
typedef struct ecoself_tool_reply {
    uint32_t format_version;
    uint32_t status; /* enum ecoself_tool_status */
    uint64_t request_id;
    uint64_t active_model_version; /* after the request; 0 when there is none */
} ecoself_tool_reply;

#endif /* ECOSELF_SHM_H */
