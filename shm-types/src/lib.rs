//! Shared-memory payloads between `ecoselfd` and the processes around it (camera pipelines,
//! controllers, tools).
//!
//! Every type here is `#[repr(C)]`, fixed-size and free of pointers, so iceoryx2 can hand it
//! across processes without copying, and so the C header `include/ecoself_shm.h` (checked
//! field by field against these definitions in `tests/c_header.rs`) and iceoryx2's Python
//! `ctypes` bindings describe the same bytes. All padding is explicit (`reserved*` fields,
//! always zero) so the layout does not depend on a compiler's padding rules.
//!
//! Conventions, fixed for every payload:
//! - units are millimetres, radians, pixels and nanoseconds;
//! - every timestamp the daemon compares is CLOCK_MONOTONIC nanoseconds (CAN receive times
//!   are converted to it at the driver edge); the only CLOCK_REALTIME field is
//!   [`ModelSnapshot::created_realtime_ns`], which is for humans;
//! - "unknown" floating-point values (an absent pixel sigma, the standard deviation of a
//!   pinned parameter) are NaN;
//! - each payload starts with `format_version` = [`FORMAT_VERSION`]; a reader refuses a
//!   payload with another version rather than misreading it.
//!
//! The layout is documented in `docs/io.md`.

/// A `#[repr(u32)]` code enum and its `from_code`: the one list of its variants, so decoding
/// cannot forget one.
macro_rules! code_enum {
    ($(#[$m:meta])* pub enum $name:ident { $($(#[$vm:meta])* $v:ident = $n:literal,)+ }) => {
        $(#[$m])*
        #[repr(u32)]
        #[derive(Debug, Clone, Copy, PartialEq, Eq)]
        pub enum $name {
            $($(#[$vm])* $v = $n,)+
        }

        impl $name {
            /// Decodes a raw code; `None` for codes this library does not know.
            pub fn from_code(code: u32) -> Option<Self> {
                [$(Self::$v),+].into_iter().find(|s| *s as u32 == code)
            }
        }
    };
}

mod command;
mod detections;
mod model;
mod needs;
mod prediction;
mod services;
mod status;
mod tool;

pub use command::{CommandKind, CommandReply, CommandRequest, CommandStatus};
pub use detections::{CameraDetections, Marker};
pub use model::{model_flags, BaseTransform, CameraParams, FitStats, JointParams, ModelSnapshot};
pub use needs::{CalibrationNeeds, NextPose};
pub use prediction::{PixelPrediction, PredictionReply, PredictionRequest, PredictionStatus};
pub use services::{detection_service, service_names};
pub use status::{DaemonState, DaemonStatus, InputCounters};
pub use tool::{ToolReply, ToolRequest, ToolStatus};

/// A payload type of this crate: `#[repr(C)]`, `Copy`, and without implicit padding (every
/// byte belongs to a field; `tests/c_header.rs` checks that the field sizes add up to the
/// struct size), so its bytes are always initialised and can be compared or hashed directly.
pub trait Payload: iceoryx2::prelude::ZeroCopySend + Copy + sealed::Sealed {
    /// The payload's bytes as they travel through shared memory.
    fn as_bytes(&self) -> &[u8] {
        // SAFETY: `Self` is repr(C) without padding (checked by tests/c_header.rs), so all
        // `size_of::<Self>()` bytes are initialised, and the slice borrows `self`.
        unsafe {
            core::slice::from_raw_parts((self as *const Self).cast::<u8>(), core::mem::size_of::<Self>())
        }
    }

    /// The payload whose bytes are `bytes`, as [`Payload::as_bytes`] gave them (`None` unless
    /// exactly `size_of::<Self>()` long): for payloads recorded to a file and played back.
    fn from_bytes(bytes: &[u8]) -> Option<Self> {
        (bytes.len() == core::mem::size_of::<Self>()).then(|| {
            // SAFETY: the length is the size, and every field of every payload is an integer or
            // a float (codes are `u32`), for which every bit pattern is a value; read_unaligned
            // copies, so the alignment of `bytes` does not matter.
            unsafe { core::ptr::read_unaligned(bytes.as_ptr().cast::<Self>()) }
        })
    }
}

mod sealed {
    pub trait Sealed {}
}

macro_rules! payloads {
    ($($t:ty),*) => {$(
        impl sealed::Sealed for $t {}
        impl Payload for $t {}
    )*};
}

payloads!(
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
    ToolReply
);

/// Layout version carried in every payload; bump it on any layout change.
pub const FORMAT_VERSION: u32 = 5;
/// Most revolute joints a kinematic chain may have.
pub const MAX_JOINTS: usize = 16;
/// Most cameras a model may have.
pub const MAX_CAMERAS: usize = 4;
/// Most markers one camera frame may report.
pub const MAX_MARKERS: usize = 64;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bytes_read_back_as_the_same_payload_and_other_lengths_are_refused() {
        let mut d = CameraDetections::new(2, 77, 123_456_789_012);
        d.push(Marker::new(5, 320.25, -0.5));
        d.push(Marker { sigma_px: 0.125, ..Marker::new(6, 1.0, 2.0) });
        let back = CameraDetections::from_bytes(d.as_bytes()).unwrap();
        assert_eq!(back.as_bytes(), d.as_bytes());
        assert_eq!((back.camera_id, back.frame_seq, back.markers().unwrap()[1].sigma_px), (2, 77, 0.125));
        assert!(back.markers().unwrap()[0].sigma_px.is_nan());
        // Unaligned input is read by copy.
        let mut shifted = vec![0u8; 1];
        shifted.extend_from_slice(d.as_bytes());
        assert_eq!(CameraDetections::from_bytes(&shifted[1..]).unwrap().as_bytes(), d.as_bytes());
        assert!(CameraDetections::from_bytes(&shifted).is_none());
        assert!(CameraDetections::from_bytes(&d.as_bytes()[1..]).is_none());
    }
}
