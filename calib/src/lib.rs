//! Pure estimation for ecoself (see `docs/architecture.md`).
pub mod camera;
pub mod camera_files;
pub mod circle;
pub mod cpa;
pub mod drift;
pub mod formats;
pub mod identify;
pub mod kinematics;
pub mod lm;
pub mod model;
pub mod pipeline;
pub mod refine;
pub mod samples;
pub mod stereo;
pub mod triangulate;
pub mod uncertainty;
