//! ecoselfd, the online calibration daemon, as a library: the binary (`src/main.rs`) only
//! reads the configuration, opens the drivers and runs [`supervisor`]'s loop, so tests and the
//! demo run the same loop on mock or in-process sources (see `docs/daemon.md`).

pub mod aligner;
pub mod approach;
pub mod arcs;
pub mod buffer;
pub mod clock;
pub mod config;
pub mod drift;
pub mod estimator;
#[cfg(feature = "fault-injection")]
pub mod fault;
pub mod latency;
pub mod logging;
pub mod persist;
pub mod poses;
pub mod proposal;
pub mod replay;
pub mod run;
pub mod service;
#[cfg(feature = "simulate")]
pub mod simulate;
pub mod snapshot;
pub mod state;
pub mod supervisor;
pub mod versioned;
pub mod worker;
