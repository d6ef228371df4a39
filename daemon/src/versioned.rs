//! A model with its place in the version history and what it was fitted on: what the
//! supervisor keeps in each state-directory slot, the latency tracker predicts with and the
//! snapshot publishes. Its own module so that those three need not know one another.

use calib::formats::json::{ModelFile, StageJson};
use calib::pipeline::Calibration;

use crate::persist::ModelWrite;

/// The samples a model was fitted on.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Fitted {
    pub count: usize,
    /// Sequence numbers and capture times (CLOCK_MONOTONIC ns) of the first and last.
    pub first_seq: u64,
    pub last_seq: u64,
    pub first_ns: u64,
    pub last_ns: u64,
}

impl Fitted {
    /// What `entries` (in buffer order) span.
    pub fn of(entries: &[crate::buffer::Entry]) -> Fitted {
        match (entries.first(), entries.last()) {
            (Some(a), Some(b)) => Fitted {
                count: entries.len(),
                first_seq: a.seq,
                last_seq: b.seq,
                first_ns: a.time_ns,
                last_ns: b.time_ns,
            },
            _ => Fitted::default(),
        }
    }
}

/// A model with its place in the version history.
#[derive(Clone, Debug)]
pub struct Versioned {
    pub calibration: Calibration,
    /// The estimation stages as the model file records them: a model read back from disk
    /// has them only in this form (`calibration.stages` is empty then), and every rewrite
    /// of the model (a rollback, a promotion, the nominal model) must keep them.
    pub stages: Vec<StageJson>,
    pub version: u64,
    pub parent: u64,
    /// What it was fitted on; `None` for models read from disk (model files do not record it).
    pub fitted: Option<Fitted>,
}

impl Versioned {
    /// A model just fitted.
    pub fn fitted(calibration: Calibration, version: u64, parent: u64, fitted: Fitted) -> Self {
        let stages = calibration.stages.iter().map(StageJson::of).collect();
        Versioned { calibration, stages, version, parent, fitted: Some(fitted) }
    }

    pub fn write(&self) -> ModelWrite<'_> {
        ModelWrite {
            cal: &self.calibration,
            stages: &self.stages,
            version: self.version,
            parent: self.parent,
        }
    }
}

impl From<ModelFile> for Versioned {
    fn from(f: ModelFile) -> Self {
        Versioned {
            calibration: f.calibration,
            stages: f.stages,
            version: f.version,
            parent: f.parent_version,
            fitted: None,
        }
    }
}
