//! Camera detections: what a camera pipeline publishes for each processed frame.

use iceoryx2::prelude::ZeroCopySend;

use crate::{FORMAT_VERSION, MAX_MARKERS};

/// One detected marker in one image.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("ecoself::Marker")]
pub struct Marker {
    /// Horizontal pixel coordinate (0 = left edge of the first pixel column's centre).
    pub u: f64,
    /// Vertical pixel coordinate.
    pub v: f64,
    /// Standard deviation of `u` and `v` in pixels; NaN when the detector does not know it.
    pub sigma_px: f64,
    /// Marker identity as reported by the detector (e.g. an ArUco id).
    pub id: u32,
    /// Always zero.
    pub reserved: u32,
}

impl Marker {
    /// A marker at `(u, v)` with an unknown pixel sigma.
    pub fn new(id: u32, u: f64, v: f64) -> Self {
        Self { u, v, sigma_px: f64::NAN, id, reserved: 0 }
    }
}

/// All markers detected in one frame of one camera.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("ecoself::CameraDetections")]
pub struct CameraDetections {
    /// [`FORMAT_VERSION`].
    pub format_version: u32,
    /// Index of the camera in the model (0-based, < `MAX_CAMERAS`).
    pub camera_id: u32,
    /// Frame sequence number of this camera; increases by one per captured frame.
    pub frame_seq: u64,
    /// Exposure mid-point, CLOCK_MONOTONIC nanoseconds.
    pub capture_time_ns: u64,
    /// Number of valid entries at the front of `markers`.
    pub n_markers: u32,
    /// Always zero.
    pub reserved: u32,
    /// Detected markers; entries at `n_markers..` are ignored.
    pub markers: [Marker; MAX_MARKERS],
}

impl CameraDetections {
    /// An empty detection frame for `camera_id`.
    pub fn new(camera_id: u32, frame_seq: u64, capture_time_ns: u64) -> Self {
        Self {
            format_version: FORMAT_VERSION,
            camera_id,
            frame_seq,
            capture_time_ns,
            n_markers: 0,
            reserved: 0,
            markers: [Marker::new(0, 0.0, 0.0); MAX_MARKERS],
        }
    }

    /// Appends a marker; returns `false` (and drops it) when the frame is full.
    pub fn push(&mut self, marker: Marker) -> bool {
        let n = self.n_markers as usize;
        if n >= MAX_MARKERS {
            return false;
        }
        self.markers[n] = marker;
        self.n_markers += 1;
        true
    }

    /// The valid markers, or `None` when `n_markers` exceeds the capacity (a malformed payload).
    pub fn markers(&self) -> Option<&[Marker]> {
        self.markers.get(..self.n_markers as usize)
    }
}
