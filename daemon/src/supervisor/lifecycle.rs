//! The supervisor's lifecycle: one enum whose variants carry what each state acts on, so that
//! a state without its data cannot be represented (monitoring without an active model,
//! adapting without the alarm it adapts to). Its code is [`State`], which
//! `DaemonStatus.state` publishes.

use std::collections::VecDeque;

use crate::proposal::Provisional;
use crate::state::State;
use crate::versioned::Versioned;

/// Where the daemon is.
pub(super) enum Lifecycle {
    /// No model and no samples yet.
    Uninitialised,
    /// Gathering samples for a first calibration.
    Collecting(Collecting),
    /// A model is active.
    Serving(Serving),
}

impl Lifecycle {
    /// The published code.
    pub(super) fn state(&self) -> State {
        match self {
            Lifecycle::Uninitialised => State::Uninitialised,
            Lifecycle::Collecting(_) => State::Collecting,
            Lifecycle::Serving(s) => s.phase.state(),
        }
    }
}

/// Before the first model.
#[derive(Default)]
pub(super) struct Collecting {
    /// No calibration is started before the buffer's next sequence number reaches this (a
    /// retry after a failed one).
    pub calibrate_after: u64,
    /// With `calibration.target_sigma_px`: the latest provisional fit, and the buffer's next
    /// sequence number when the last one was started (`crate::proposal`).
    pub provisional: Option<Provisional>,
    pub provisional_at: Option<u64>,
}

/// With an active model.
pub(super) struct Serving {
    pub active: Versioned,
    pub phase: Phase,
    /// Pixel errors of the recent samples against `active`, for the status and the accuracy
    /// an adaptation must return to.
    pub residuals: VecDeque<f64>,
}

impl Serving {
    pub(super) fn new(active: Versioned, phase: Phase) -> Self {
        Serving { active, phase, residuals: VecDeque::new() }
    }
}

/// What is done with the active model.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) enum Phase {
    /// A first model was fitted and published.
    Calibrated,
    /// A candidate was just promoted.
    Promoted,
    /// Testing each new sample against the active model.
    Monitoring,
    /// The residuals drifted: gathering samples of the changed robot.
    Drift(Alarmed),
    /// A candidate for the changed robot is being estimated.
    Adapting(Alarmed),
    /// A candidate passed the gate and waits for approval (published as adapting).
    Held,
}

impl Phase {
    pub(super) fn state(self) -> State {
        match self {
            Phase::Calibrated => State::Calibrated,
            Phase::Promoted => State::Promoted,
            Phase::Monitoring => State::Monitoring,
            Phase::Drift(_) => State::Drift,
            Phase::Adapting(_) | Phase::Held => State::Adapting,
        }
    }
}

/// The drift alarm being adapted to.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Alarmed {
    /// The first sample of the changed robot.
    pub change_seq: u64,
    /// Median pixel error of the active model's recent samples when the alarm came: the
    /// accuracy a candidate must return to.
    pub baseline_px: f64,
    /// Candidates rejected since the alarm.
    pub attempts: usize,
}
