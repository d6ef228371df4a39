//! Synthetic robots with known parameters: the ground truth the estimators are checked
//! against, and the data the demo and the documentation's experiments run on. Everything is
//! deterministic from the caller's seeded RNG.

pub mod board;
pub mod camera_quality;
pub mod cameras;
pub mod experiments;
pub mod imperfections;
pub mod next_pose;
pub mod robots;
pub mod sampling;
pub mod ur5e;

#[cfg(feature = "publish")]
pub mod publish;
