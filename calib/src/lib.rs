//! Pure estimation for ecoself (see `docs/architecture.md`).
pub mod camera;
pub mod lm;
