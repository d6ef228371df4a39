//! Pure estimation for ecoself (see `docs/architecture.md`).
pub mod camera;
pub mod circle;
pub mod kinematics;
pub mod lm;
