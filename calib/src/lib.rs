//! Pure estimation for ecoself (see `docs/architecture.md`).
pub mod camera;
pub mod camera_files;
pub mod circle;
pub mod cpa;
#[cfg(test)]
mod dense_reference;
pub mod design;
pub mod drift;
pub mod formats;
pub mod identify;
pub mod kinematics;
pub mod latency;
pub mod lm;
pub mod model;
pub mod motion_latency;
pub mod nominal;
pub mod pipeline;
pub mod progress;
pub mod refine;
pub mod samples;
pub mod stats;
pub mod stereo;
pub mod trace;
pub mod triangulate;
pub mod uncertainty;
