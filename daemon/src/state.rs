//! The daemon's lifecycle state as it is published (`DaemonStatus.state`) and reported in
//! transitions. The state machine itself, whose states carry their data, is the
//! supervisor's (`crate::supervisor`).

use shm_types::DaemonState;

/// Where the daemon is in its lifecycle.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum State {
    /// No model and no samples yet.
    Uninitialised,
    /// Gathering the CPA arcs and refinement samples for a first calibration.
    Collecting,
    /// A first model was fitted and published.
    Calibrated,
    /// Testing each new sample against the active model.
    Monitoring,
    /// The residuals have drifted: gathering samples of the changed robot.
    Drift,
    /// A candidate is being estimated, or waits for approval.
    Adapting,
    /// A candidate was just promoted.
    Promoted,
}

impl State {
    /// The published code.
    pub fn code(self) -> DaemonState {
        match self {
            State::Uninitialised => DaemonState::Uninitialised,
            State::Collecting => DaemonState::Collecting,
            State::Calibrated => DaemonState::Calibrated,
            State::Monitoring => DaemonState::Monitoring,
            State::Drift => DaemonState::Drift,
            State::Adapting => DaemonState::Adapting,
            State::Promoted => DaemonState::Promoted,
        }
    }
}
