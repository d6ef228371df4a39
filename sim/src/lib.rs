//! sim (see `docs/architecture.md`).

#[cfg(feature = "publish")]
pub mod publish;
