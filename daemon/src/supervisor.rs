//! The supervisor: the lifecycle state machine over the sample stream. It tags and buffers
//! samples, calibrates from scratch once the CPA arcs are in, tests every later sample
//! against the active model (CUSUM on its uncertainty-normalised pixel χ²), adapts after a
//! drift alarm on the samples since the change point, and promotes a candidate only through
//! the held-out gate. Estimation runs on the [`Estimator`] thread; nothing here blocks on it.
//! Every model is on disk before it is reported as published, and the models in memory
//! change only after the state directory did: a write that fails (a full disk, a read-only
//! file system) is reported, counted in [`Faults`] and changes nothing, and the daemon goes
//! on serving the models it has. An estimation job that fails or panics returns the
//! lifecycle to where it was before the job.

use std::collections::VecDeque;
use std::time::Duration;

use calib::camera::Camera;
use calib::cpa::CpaOptions;
use calib::drift::{Cusum, CusumConfig};
use calib::formats::json::{ModelFile, StageJson};
use calib::model::Model;
use calib::pipeline::{Calibration, CameraPrior, Options};
use calib::samples::{Sample, Tag};
use calib::stats::median;
use calib::uncertainty::{pixel_chi2, predict};

use crate::aligner::Aligned;
use crate::arcs::{ArcTagger, Needs, Pose};
use crate::buffer::SampleBuffer;
use crate::config::Config;
use crate::estimator::{Estimator, Job, Outcome};
use crate::persist::{ModelWrite, PersistError, Refused, Shape, Slot, StateDir};
use crate::proposal::{Provisional, REFIT_SAMPLES};
use crate::state::State;
use crate::worker::Done;

/// Monitored sample sequence numbers remembered to map a CUSUM change point back to a sample.
const CHANGE_POINT_MEMORY: usize = 4096;
/// After a failed first calibration, wait this many samples before trying again.
const CALIBRATION_RETRY_SAMPLES: u64 = 20;
/// Rejected candidates after one alarm before the alarm is taken as unconfirmed.
const MAX_ATTEMPTS: usize = 3;
/// Pixel errors kept for the status's recent-residual figure.
const RESIDUAL_WINDOW: usize = 200;
/// Half the arc a joint is asked to sweep around home when `calibration.arc_limits_rad` is
/// not configured (motor rad): wide enough for a well-conditioned circle fit on any joint,
/// small enough to stay clear of typical limits.
const DEFAULT_ARC_HALF_SPAN_RAD: f64 = 0.5;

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
    fn of(entries: &[crate::buffer::Entry]) -> Fitted {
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

/// Drift alarms since start.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Alarms {
    pub count: u64,
    /// Sequence number of the sample that raised the last alarm.
    pub last_seq: u64,
    /// Detection delay of the last alarm: samples from the estimated change point to the
    /// alarm, both counted (0 before any alarm).
    pub last_delay: u64,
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

    fn write(&self) -> ModelWrite<'_> {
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

/// Faults the daemon survived since start (published in the status).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Faults {
    /// State-directory writes that failed; the models in memory stayed those on disk.
    pub persist_failures: u64,
    /// Estimation jobs that ended in an error (panics included).
    pub estimation_failures: u64,
    /// Estimation jobs that panicked.
    pub estimation_panics: u64,
    /// Estimator threads started again after one died.
    pub estimator_restarts: u64,
    /// Estimation jobs whose result was handled, whatever it was.
    pub estimations_finished: u64,
}

/// Something that happened, for the loop (publishing) and for tests and the demo.
#[derive(Clone, Debug, PartialEq)]
pub enum Event {
    Transition {
        from: State,
        to: State,
        reason: String,
    },
    /// A model became active (it is on disk): publish it.
    Activated {
        version: u64,
    },
    /// Drift alarm at sample `seq`; the change began at `change_seq`.
    Alarm {
        seq: u64,
        change_seq: u64,
    },
    CandidateRejected {
        reason: String,
    },
    /// A candidate passed the gate and waits for `approve`.
    CandidateHeld {
        version: u64,
    },
    EstimationFailed {
        reason: String,
    },
    /// An estimation job panicked (also reported as [`Event::EstimationFailed`]).
    EstimationPanicked {
        job: String,
        message: String,
    },
    /// A write to the state directory failed; nothing in memory changed.
    PersistFailed {
        reason: String,
    },
}

/// Why an operator command was refused.
#[derive(Debug, thiserror::Error)]
pub enum CommandError {
    #[error("no candidate is waiting for approval")]
    NoCandidate,
    #[error("there is no previous model to return to")]
    NoPrevious,
    #[error("the command expected model {expected}, but the {what} is model {found}")]
    VersionMismatch { expected: u64, found: u64, what: &'static str },
    #[error(transparent)]
    Persist(#[from] PersistError),
}

/// The supervisor.
pub struct Supervisor {
    config: Config,
    cameras: Vec<Camera>,
    joints: usize,
    store: StateDir,
    estimator: Estimator,
    state: State,
    buffer: SampleBuffer,
    tagger: ArcTagger,
    active: Option<Versioned>,
    previous: Option<Versioned>,
    candidate: Option<Versioned>,
    last_version: u64,
    cusum: Cusum,
    /// Sequence numbers and standardised χ² of the samples fed to `cusum`; the front one has
    /// index `fed_base`.
    fed: VecDeque<(u64, f64)>,
    fed_base: u64,
    /// Readings of the pose the last sample fed to `cusum` showed (its first sample's): the
    /// samples of one rest add one pose's evidence (`calib::drift`).
    pose_q: Option<Vec<f64>>,
    change_seq: u64,
    /// Median pixel error of the active model's recent samples when the alarm came: the
    /// accuracy an adapted candidate must return to.
    baseline_px: f64,
    alarms: Alarms,
    attempts: usize,
    holdout: Vec<Sample>,
    /// What the adaptation in flight trains on, for the gate's consistency check.
    training: Vec<Sample>,
    calibrate_after: u64,
    /// Before model 1, with `calibration.target_sigma_px`: the latest provisional fit, the
    /// buffer's next sequence number when it was started, and whether the job in flight is
    /// one (`crate::proposal`).
    provisional: Option<Provisional>,
    provisional_at: Option<u64>,
    job_provisional: bool,
    /// What the job in flight is fitted on.
    job_fitted: Fitted,
    /// What the job in flight is ([`Job::describe`]), for its failure's log line.
    job_what: String,
    faults: Faults,
    since_persist: usize,
    /// Lines in the state directory's buffer journal; `None`: unknown, so the next persist
    /// writes a snapshot.
    journal_lines: Option<usize>,
    samples_total: u64,
    residuals: VecDeque<f64>,
    refused: Vec<Refused>,
    events: Vec<Event>,
}

impl Supervisor {
    /// Opens the state directory and resumes from it; `nominal` (the configured starting
    /// model) is used only when the directory holds no active model.
    pub fn open(
        config: &Config,
        cameras: Vec<Camera>,
        nominal: Option<ModelFile>,
    ) -> Result<Self, PersistError> {
        let shape = Shape {
            joints: config.can.joints.len(),
            images: cameras.iter().map(|c| (c.width, c.height)).collect(),
        };
        let store = StateDir::lock(&config.state_dir)?;
        let mut loaded = store.load_checked(Some(&shape));
        let now = unix_now();
        for r in &mut loaded.refused {
            let aside = store.set_aside(&r.path, now)?;
            tracing::error!(path = %r.path.display(), moved_to = %aside.display(), reason = %r.reason, "refusing a state file; it is moved aside for inspection and the other files are used");
            r.path = aside;
        }
        if loaded.journal_torn_bytes > 0 {
            tracing::warn!(
                bytes = loaded.journal_torn_bytes,
                "buffer.journal ends in a torn line (a crash while appending); it is ignored, and the next write replaces the journal"
            );
        }
        // Versions only increase: a refused model's version is never given out again.
        let refused_versions = loaded.refused.iter().filter_map(|r| r.version).max().unwrap_or(0);
        let estimator = Estimator::spawn(Options {
            cpa: CpaOptions {
                still_tolerance: config.calibration.still_tolerance_rad,
                ..CpaOptions::default()
            },
            pins: config.calibration.pins.clone(),
            camera_prior: config.calibration.camera_prior.then_some(CameraPrior::Chessboard),
            ..Options::default()
        })
        .map_err(|source| PersistError::Io { path: "estimator thread".into(), source })?;
        let capacity = config.buffer.capacity;
        let buffer = match loaded.buffer {
            Some((entries, next)) => SampleBuffer::restore(capacity, entries, next),
            None => SampleBuffer::new(capacity),
        };
        let home = config.calibration.home_q.clone().or_else(|| {
            buffer.entries().iter().find(|e| e.sample.tag == Tag::Home).map(|e| e.sample.q.clone())
        });
        let mut s = Supervisor {
            config: config.clone(),
            cameras,
            joints: config.can.joints.len(),
            store,
            estimator,
            state: State::Uninitialised,
            tagger: ArcTagger::new(home, config.calibration.still_tolerance_rad),
            active: loaded.active.map(Versioned::from),
            previous: loaded.previous.map(Versioned::from),
            candidate: loaded.candidate.map(Versioned::from),
            last_version: 0,
            cusum: Cusum::new(CusumConfig::for_false_alarm_interval(config.drift.false_alarm_interval)),
            fed: VecDeque::new(),
            fed_base: 0,
            pose_q: None,
            change_seq: 0,
            baseline_px: f64::NAN,
            alarms: Alarms::default(),
            attempts: 0,
            holdout: Vec::new(),
            training: Vec::new(),
            calibrate_after: 0,
            provisional: None,
            provisional_at: None,
            job_provisional: false,
            job_fitted: Fitted::default(),
            job_what: String::new(),
            faults: Faults::default(),
            since_persist: 0,
            journal_lines: None,
            samples_total: buffer.next_seq(),
            buffer,
            residuals: VecDeque::new(),
            refused: loaded.refused,
            events: Vec::new(),
        };
        s.last_version = [&s.active, &s.previous, &s.candidate]
            .iter()
            .filter_map(|m| m.as_ref())
            .map(|m| m.version)
            .max()
            .unwrap_or(0)
            .max(refused_versions);
        if s.active.is_none() {
            if let Some(n) = nominal {
                let mut n = Versioned::from(n);
                if n.version <= s.last_version && s.last_version > 0 {
                    tracing::warn!(
                        nominal = n.version,
                        version = s.last_version + 1,
                        "the nominal model's version was given out before; it starts as a new version"
                    );
                    n.version = s.last_version + 1;
                }
                s.last_version = s.last_version.max(n.version);
                // The nominal model is the configuration's: it is used even when it cannot
                // be written (it is read again at the next start).
                if let Err(e) = s.store.commit(&[(Slot::Active, Some(n.write()))]) {
                    s.persist_failed("the nominal model as active.json", &e);
                }
                s.active = Some(n);
            }
        }
        if let Some(c) = s.candidate.clone().filter(|_| !config.promotion.require_approval) {
            // Held for approval before `require_approval` was turned off: it passed the gate,
            // so it is promoted now if it was adapted from the active model, else set aside.
            if s.active.as_ref().is_some_and(|a| a.version == c.parent) {
                let why = "held for approval, and promotion.require_approval is now off";
                if let Err(e) = s.promote(c, why) {
                    s.persist_failed("promoting the held candidate", &e);
                }
            } else {
                let aside = s.store.set_aside(&s.store.path(Slot::Candidate), now)?;
                tracing::warn!(version = c.version, parent = c.parent, moved_to = %aside.display(), "a held candidate was not adapted from the active model and require_approval is off: moved aside");
                s.candidate = None;
            }
        }
        if let Some(a) = &s.active {
            let version = a.version;
            if s.state != State::Promoted {
                s.events.push(Event::Activated { version });
            }
            let (to, why) = if s.candidate.is_some() {
                (State::Adapting, format!("resumed model {version}; a candidate waits for approval"))
            } else {
                (State::Monitoring, format!("resumed model {version}"))
            };
            s.transition(to, why);
        } else if !s.buffer.is_empty() {
            let n = s.buffer.len();
            s.transition(State::Collecting, format!("resumed {n} buffered samples"));
        }
        Ok(s)
    }

    pub fn state(&self) -> State {
        self.state
    }

    /// The configuration it runs with.
    pub fn config(&self) -> &Config {
        &self.config
    }

    pub fn active(&self) -> Option<&Versioned> {
        self.active.as_ref()
    }

    pub fn previous(&self) -> Option<&Versioned> {
        self.previous.as_ref()
    }

    pub fn candidate(&self) -> Option<&Versioned> {
        self.candidate.as_ref()
    }

    pub fn buffer(&self) -> &SampleBuffer {
        &self.buffer
    }

    /// Samples formed since the state directory was created.
    pub fn samples_total(&self) -> u64 {
        self.samples_total
    }

    /// State files refused at start.
    pub fn refused(&self) -> &[Refused] {
        &self.refused
    }

    /// What a first calibration still needs (empty once calibrated).
    pub fn needs(&self) -> Needs {
        if self.active.is_some() {
            return Needs::default();
        }
        let c = &self.config.calibration;
        Needs::of(
            self.buffer.entries().iter().map(|e| &e.sample.tag),
            self.joints,
            c.arc_samples,
            c.random_samples,
        )
    }

    /// The home readings (configured, or the first sample's).
    pub fn home(&self) -> Option<&[f64]> {
        self.tagger.home()
    }

    /// The pose a controller should drive next for a first calibration.
    pub fn next_pose(&self) -> Pose {
        let needs = self.needs();
        let arcs_done = !needs.home && needs.arcs.is_empty();
        if let Some(q) = self
            .provisional
            .as_ref()
            .and_then(Provisional::proposal)
            .filter(|_| arcs_done && needs.random > 0)
        {
            return Pose::Proposed { q: q.to_vec() };
        }
        let c = &self.config.calibration;
        let mut visited = vec![Vec::new(); self.joints];
        for e in self.buffer.entries() {
            if let Tag::Arc(j) = e.sample.tag {
                visited[j].push(e.sample.q[j]);
            }
        }
        needs.next_pose(self.tagger.home(), &visited, &self.ranges(), c.arc_samples)
    }

    /// Each joint's range (motor readings) for arcs and proposed poses: `arc_limits_rad`, or
    /// home ± 0.5 rad.
    fn ranges(&self) -> Vec<(f64, f64)> {
        match (&self.config.calibration.arc_limits_rad, self.tagger.home()) {
            (Some(l), _) => l.iter().map(|&[lo, hi]| (lo, hi)).collect(),
            (None, Some(h)) => {
                h.iter().map(|&q| (q - DEFAULT_ARC_HALF_SPAN_RAD, q + DEFAULT_ARC_HALF_SPAN_RAD)).collect()
            }
            (None, None) => vec![(0.0, 0.0); self.joints],
        }
    }

    /// Drift alarms since start.
    pub fn alarms(&self) -> Alarms {
        self.alarms
    }

    /// RMS pixel error of the recent samples against the active model (NaN before any).
    pub fn recent_rms_px(&self) -> f64 {
        let n = self.residuals.len() as f64;
        (self.residuals.iter().map(|e| e * e).sum::<f64>() / n).sqrt()
    }

    /// Events since the last call.
    pub fn take_events(&mut self) -> Vec<Event> {
        std::mem::take(&mut self.events)
    }

    /// Faults survived since start.
    pub fn faults(&self) -> Faults {
        Faults { estimator_restarts: self.estimator.restarts(), ..self.faults }
    }

    /// Whether an estimation job is in flight.
    pub fn estimating(&self) -> bool {
        self.estimator.busy()
    }

    /// The estimation in flight (`calibrate on 400 samples`), if any.
    pub fn estimation_in_flight(&self) -> Option<&str> {
        self.estimating().then_some(self.job_what.as_str())
    }

    /// Takes one aligned sample.
    pub fn on_sample(&mut self, a: Aligned) {
        let tag = if self.active.is_none() { self.tagger.tag(&a.q) } else { Tag::Random };
        let sample = Sample { tag, q: a.q, point: None, pixels: a.pixels };
        let seq = self.buffer.push(a.time_ns, sample.clone());
        self.samples_total += 1;
        match self.state {
            State::Uninitialised => {
                self.transition(State::Collecting, "first sample".into());
                self.try_calibrate();
            }
            State::Collecting => {
                if let Some(p) = self.provisional.as_mut().filter(|_| sample.tag == Tag::Random) {
                    p.observe(&sample.q);
                }
                self.try_calibrate()
            }
            State::Calibrated | State::Promoted => {
                self.transition(State::Monitoring, "testing new samples against the active model".into());
                self.monitor(seq, &sample);
            }
            State::Monitoring => self.monitor(seq, &sample),
            State::Drift => self.try_adapt(),
            State::Adapting => {}
        }
        self.since_persist += 1;
        if self.since_persist >= self.config.buffer.persist_every {
            if let Err(e) = self.persist_buffer() {
                self.persist_failed("the sample buffer", &e);
            }
        }
    }

    /// Handles a finished estimation, if any; never blocks.
    pub fn poll_estimator(&mut self) {
        if let Some(done) = self.estimator.try_result() {
            self.finish(done);
        }
    }

    /// Waits up to `timeout` for the estimation in flight and handles it (replay tests, which
    /// model an estimator faster than the sample rate; shutdown drain).
    pub fn wait_estimator(&mut self, timeout: Duration) {
        if let Some(done) = self.estimator.wait_result(timeout) {
            self.finish(done);
        }
    }

    /// Appends the buffer's changes to the state directory's journal, or writes a new
    /// snapshot when the journal has grown as long as the buffer, at start (the journal may
    /// hold what the last run left, a torn line among it) and after a failed write (an append
    /// may have left a torn line); `crate::persist`. A failure drops the pending changes:
    /// the snapshot that comes next holds them all.
    pub fn persist_buffer(&mut self) -> Result<(), PersistError> {
        self.since_persist = 0;
        let changes = self.buffer.take_changes();
        let snapshot = self.journal_lines.is_none_or(|n| n + changes.len() > self.buffer.capacity());
        let written = if snapshot {
            self.store.write_buffer(self.buffer.entries(), self.buffer.next_seq())
        } else {
            self.store.append_buffer(&changes)
        };
        self.journal_lines = match (&written, snapshot) {
            (Err(_), _) => None,
            (Ok(()), true) => Some(0),
            (Ok(()), false) => self.journal_lines.map(|n| n + changes.len()),
        };
        written
    }

    /// Promotes the candidate held for approval; returns its version. `expected` (0: any) is
    /// the candidate version the operator approves.
    /// The promoted model's version is the candidate's, or a new one when a rollback gave
    /// out a newer version meanwhile (versions only increase). Nothing changes unless the
    /// state directory did.
    pub fn approve(&mut self, expected: u64) -> Result<u64, CommandError> {
        let c = self.candidate.as_ref().ok_or(CommandError::NoCandidate)?;
        if expected != 0 && expected != c.version {
            return Err(CommandError::VersionMismatch { expected, found: c.version, what: "candidate" });
        }
        let c = c.clone();
        self.promote(c, "approved by the operator").map_err(|e| {
            self.persist_failed("the approved candidate", &e);
            e.into()
        })
    }

    /// Makes the previous model active again, as a new version; returns it. `expected` (0:
    /// any) is the active version the operator means to leave.
    /// Nothing changes unless the state directory did.
    pub fn rollback(&mut self, expected: u64) -> Result<u64, CommandError> {
        let back = self.previous.as_ref().ok_or(CommandError::NoPrevious)?;
        let found = self.active.as_ref().map_or(0, |a| a.version);
        if expected != 0 && expected != found {
            return Err(CommandError::VersionMismatch { expected, found, what: "active model" });
        }
        let version = self.last_version + 1;
        let restored = Versioned { version, parent: back.version, ..back.clone() };
        let mut changes: Vec<(Slot, Option<ModelWrite>)> = Vec::new();
        if let Some(old) = &self.active {
            changes.push((Slot::Previous, Some(old.write())));
        }
        changes.push((Slot::Active, Some(restored.write())));
        if let Err(e) = self.store.commit(&changes) {
            self.persist_failed("rollback", &e);
            return Err(e.into());
        }
        let back_version = back.version;
        self.last_version = version;
        self.previous = self.active.take();
        self.active = Some(restored);
        self.events.push(Event::Activated { version });
        self.restart_monitoring();
        self.transition(
            State::Monitoring,
            format!("rolled back: model {version} restores model {back_version}"),
        );
        Ok(version)
    }

    fn transition(&mut self, to: State, reason: String) {
        let from = self.state;
        tracing::info!(?from, ?to, %reason, "state");
        self.state = to;
        self.events.push(Event::Transition { from, to, reason });
    }

    fn try_calibrate(&mut self) {
        if self.estimator.busy() || self.buffer.next_seq() < self.calibrate_after {
            return;
        }
        let needs = self.needs();
        let next = self.buffer.next_seq();
        // Short of the count: a provisional fit, once the arcs are in and every few samples.
        let provisional = !needs.satisfied();
        if provisional {
            let arcs_done = !needs.home && needs.arcs.is_empty();
            let due = self.provisional_at.is_none_or(|at| next >= at + REFIT_SAMPLES);
            if !(arcs_done && due && self.config.calibration.target_sigma_px > 0.0) {
                return;
            }
            self.provisional_at = Some(next);
        }
        self.job_provisional = provisional;
        let samples: Vec<Sample> = self.buffer.entries().iter().map(|e| e.sample.clone()).collect();
        self.job_fitted = Fitted::of(self.buffer.entries());
        tracing::info!(samples = samples.len(), provisional, "calibrating from scratch");
        let job = Job::Calibrate { samples, joints: self.joints, cameras: self.cameras.clone() };
        self.job_what = job.describe();
        if self.estimator.submit(job).is_err() {
            tracing::error!("estimator thread is gone and cannot be started again");
        }
    }

    fn monitor(&mut self, seq: u64, sample: &Sample) {
        let active = self.active.as_ref().expect("monitoring implies an active model");
        let cal = &active.calibration;
        let prediction = predict(&cal.model, cal.covariance.as_ref(), &sample.q);
        for (p, o) in prediction.pixels.iter().zip(&sample.pixels) {
            if let (Some(p), Some(o)) = (p, o) {
                if self.residuals.len() == RESIDUAL_WINDOW {
                    self.residuals.pop_front();
                }
                self.residuals.push_back((p.pixel - o).norm());
            }
        }
        let Some((chi2, dof)) =
            pixel_chi2(&prediction, &sample.pixels, self.config.calibration.pixel_sigma_px)
        else {
            return;
        };
        self.fed.push_back((seq, (chi2 - dof as f64) / (2.0 * dof as f64).sqrt()));
        if self.fed.len() > CHANGE_POINT_MEMORY {
            self.fed.pop_front();
            self.fed_base += 1;
        }
        let tolerance = self.config.calibration.still_tolerance_rad;
        let same_pose = self
            .pose_q
            .as_ref()
            .is_some_and(|p| p.iter().zip(&sample.q).all(|(a, b)| (a - b).abs() <= tolerance));
        if !same_pose {
            self.pose_q = Some(sample.q.clone());
        }
        if let Some(alarm) = self.cusum.update(chi2, dof, same_pose) {
            // The CUSUM run starts where the statistic last left 0, often well before an
            // abrupt change where the model was already a little off (poses it extrapolates
            // to); training on those would pull the candidate back. An abrupt change makes
            // every later sample alone reach the increment clip, so the change is taken to
            // begin where the run's final unbroken block of such samples does (the first of
            // the run if none does).
            let index = alarm.change_point.saturating_sub(self.fed_base) as usize;
            let clip = self.cusum.config.clip;
            let run: Vec<(u64, f64)> = self.fed.range(index.min(self.fed.len())..).copied().collect();
            let end = run.iter().rposition(|(_, z)| *z >= clip);
            let change_seq = match end {
                Some(end) => {
                    let start = run[..=end].iter().rposition(|(_, z)| *z < clip).map_or(0, |k| k + 1);
                    run[start].0
                }
                None => run.first().map_or(seq, |&(s, _)| s),
            };
            self.baseline_px = median(self.residuals.iter().copied().collect());
            let why = format!(
                "CUSUM {:.1} > {:.1} at sample {seq}; change began at sample {change_seq}",
                alarm.statistic, self.cusum.config.threshold
            );
            self.raise_alarm(seq, change_seq, why);
        }
    }

    fn try_adapt(&mut self) {
        let p = self.config.promotion;
        let since = self.buffer.since(self.change_seq);
        let needed = p.train_samples + p.holdout_samples * (self.attempts + 1);
        if self.estimator.busy() || since.len() < needed {
            return;
        }
        let (train, holdout) = since.split_at(since.len() - p.holdout_samples);
        let samples: Vec<Sample> = train.iter().map(|e| e.sample.clone()).collect();
        self.job_fitted = Fitted::of(train);
        self.holdout = holdout.iter().map(|e| e.sample.clone()).collect();
        self.training = samples.clone();
        let active = self.active.as_ref().expect("drift implies an active model");
        let job = Job::Adapt {
            model: Box::new(active.calibration.model.clone()),
            covariance: active.calibration.covariance.clone(),
            samples,
        };
        let n = train.len();
        self.job_what = job.describe();
        if self.estimator.submit(job).is_err() {
            tracing::error!("estimator thread is gone and cannot be started again");
            return;
        }
        self.transition(State::Adapting, format!("adapting on {n} samples since the change point"));
    }

    fn finish(&mut self, done: Done<Outcome>) {
        let job = std::mem::take(&mut self.job_what);
        self.faults.estimations_finished += 1;
        let Outcome { result, seconds } = match done {
            Ok(outcome) => outcome,
            Err(p) => {
                self.faults.estimation_panics += 1;
                tracing::error!(job = %job, state = ?self.state, error = %p, "estimation job panicked");
                self.events.push(Event::EstimationPanicked { job: job.clone(), message: p.0.clone() });
                self.estimation_failed(format!("{job}: {p}"));
                return;
            }
        };
        let provisional = std::mem::take(&mut self.job_provisional);
        match (self.state, result) {
            (State::Collecting, Ok(cal)) if provisional => self.provisional_done(cal, seconds),
            (State::Collecting, Err(e)) if provisional => {
                tracing::info!(reason = %e, "provisional calibration not possible yet");
            }
            (State::Collecting, Ok(cal)) => self.activate_first(cal, format!("{seconds:.2} s")),
            (State::Adapting, Ok(cal)) => self.gate(cal, seconds),
            (state, Err(e)) => {
                tracing::warn!(?state, job = %job, reason = %e, "estimation failed");
                self.estimation_failed(e.to_string());
            }
            (state, Ok(_)) => {
                tracing::warn!(?state, "estimation result arrived in an unexpected state; dropped")
            }
        }
    }

    /// Model 1: committed, then active (`detail` goes into the transition's reason).
    fn activate_first(&mut self, cal: Calibration, detail: String) {
        let version = self.last_version + 1;
        let m = Versioned::fitted(cal, version, 0, self.job_fitted);
        if let Err(e) = self.store.commit(&[(Slot::Active, Some(m.write()))]) {
            self.persist_failed("the first calibration", &e);
            self.calibrate_after = self.buffer.next_seq() + CALIBRATION_RETRY_SAMPLES;
            return;
        }
        self.last_version = version;
        for w in m.calibration.model.unit_warnings() {
            tracing::warn!(version, "{w}");
        }
        self.active = Some(m);
        self.provisional = None;
        self.events.push(Event::Activated { version });
        self.restart_monitoring();
        self.transition(State::Calibrated, format!("first calibration, model {version} ({detail})"));
    }

    /// A provisional fit: model 1 if its predicted pixel σ over the workspace meets the
    /// target, else the proposer of the next poses.
    fn provisional_done(&mut self, cal: Calibration, seconds: f64) {
        let c = &self.config.calibration;
        let ranges = self.ranges();
        let p = Provisional::new(cal, &ranges, c.pixel_sigma_px);
        let sigma = p.workspace_sigma(&ranges);
        let samples = self.job_fitted.count;
        if sigma <= c.target_sigma_px {
            let detail = format!(
                "{samples} samples, predicted pixel σ {sigma:.3} px ≤ {} px, {seconds:.2} s",
                c.target_sigma_px
            );
            self.activate_first(p.into_calibration(), detail);
        } else {
            tracing::info!(
                samples,
                sigma_px = sigma,
                target_px = c.target_sigma_px,
                "provisional calibration: not yet good enough"
            );
            self.provisional = Some(p);
        }
    }

    /// A job ended without a model: back to where the lifecycle was before it (collecting,
    /// to retry later; drift, to try another candidate).
    fn estimation_failed(&mut self, reason: String) {
        self.faults.estimation_failures += 1;
        self.events.push(Event::EstimationFailed { reason: reason.clone() });
        if self.state == State::Adapting {
            self.reject(format!("adaptation failed: {reason}"));
        } else {
            self.calibrate_after = self.buffer.next_seq() + CALIBRATION_RETRY_SAMPLES;
        }
    }

    /// A state-directory write failed: reported, counted; the caller changes nothing.
    fn persist_failed(&mut self, what: &str, e: &PersistError) {
        self.faults.persist_failures += 1;
        let reason = format!("writing {what}: {e}");
        tracing::error!(%reason, "state directory write failed; the models in memory are those on disk");
        self.events.push(Event::PersistFailed { reason });
    }

    /// The promotion gate: the candidate must predict the held-out recent samples better than
    /// the active model, and about as well as it fits its own training samples (median
    /// pixel errors, see [`median_pixel_error`]).
    fn gate(&mut self, cal: Calibration, seconds: f64) {
        let active = self.active.as_ref().expect("adapting implies an active model");
        let cand = median_pixel_error(&cal.model, &self.holdout);
        let act = median_pixel_error(&active.calibration.model, &self.holdout);
        let parent = active.version;
        let train = median_pixel_error(&cal.model, &self.training);
        let sigma = self.config.calibration.pixel_sigma_px;
        let ratio = self.config.promotion.max_holdout_ratio;
        let passes = cand.is_finite() && cand < act && cand <= ratio * train.max(sigma);
        if !passes && self.later_change(&cal.model, ratio * train.max(sigma)) {
            return;
        }
        if !(cand.is_finite() && cand < act) {
            self.reject(format!(
                "candidate predicts the held-out samples no better: median {cand:.2} px vs active {act:.2} px"
            ));
            return;
        }
        if !(train.is_finite() && cand <= ratio * train.max(sigma)) {
            self.reject(format!(
                "candidate is inconsistent: held-out median {cand:.2} px vs training {train:.2} px"
            ));
            return;
        }
        // Trained across the change (an early change point), a candidate fits neither robot
        // and its training error is as poor as its held-out one: it must also be about as
        // good as the active model was before the change.
        let before = self.baseline_px;
        if cand > ratio * before.max(sigma) {
            self.reject(format!(
                "candidate does not regain the accuracy before the change: held-out median {cand:.2} px vs {before:.2} px before"
            ));
            return;
        }
        let version = self.last_version + 1;
        let c = Versioned::fitted(cal, version, parent, self.job_fitted);
        let mut held: Vec<&str> = Vec::new();
        for p in c.calibration.stages.iter().flat_map(|s| &s.held) {
            if !held.contains(&p.as_str()) {
                held.push(p);
            }
        }
        let mut why = format!("held-out median {cand:.2} px vs active {act:.2} px, fitted in {seconds:.2} s");
        if !held.is_empty() {
            why += &format!(
                "; kept from the active model (not determined by the new samples): {}",
                held.join(", ")
            );
        }
        if self.config.promotion.require_approval {
            if let Err(e) = self.store.commit(&[(Slot::Candidate, Some(c.write()))]) {
                self.persist_failed("the candidate", &e);
                self.reject(format!("the candidate could not be written: {e}"));
                return;
            }
            self.last_version = version;
            self.events.push(Event::CandidateHeld { version: c.version });
            tracing::info!(version = c.version, %why, "candidate waits for approval");
            self.candidate = Some(c);
            return;
        }
        if let Err(e) = self.promote(c, &why) {
            self.persist_failed("the promoted candidate", &e);
            self.reject(format!("the candidate could not be written: {e}"));
        }
    }

    /// A change after the one being adapted to: the candidate fits its training samples
    /// but misses the samples since from some point on (a tool gripped while the daemon
    /// adapted to an earlier alarm, perhaps a false one, or an alarm whose change point came
    /// early). Trained on, those samples would give a model of neither robot, which the gate
    /// can pass once they outnumber the others. Found, it is a new alarm at the newest
    /// sample, with the change where the candidate's misses begin
    /// ([`final_miss_run`]); the attempts start again from there.
    fn later_change(&mut self, candidate: &Model, miss_px: f64) -> bool {
        let since = self.buffer.since(self.change_seq);
        let errors: Vec<f64> =
            since.iter().map(|e| median_pixel_error(candidate, std::slice::from_ref(&e.sample))).collect();
        let min_run = self.config.promotion.holdout_samples;
        let Some(start) = final_miss_run(&errors, miss_px, min_run) else { return false };
        let (Some(change), Some(newest)) = (since.get(start), since.last()) else { return false };
        if start == 0 {
            return false;
        }
        let (change_seq, seq, missed) = (change.seq, newest.seq, since.len() - start);
        let why = format!(
            "a later change at sample {change_seq}: the candidate misses the {missed} samples since by more than {miss_px:.2} px"
        );
        self.raise_alarm(seq, change_seq, why);
        true
    }

    /// A drift alarm raised at sample `seq` for a change that began at `change_seq`: counted,
    /// reported, and adapted to from the change on (the attempts start again).
    fn raise_alarm(&mut self, seq: u64, change_seq: u64, why: String) {
        self.change_seq = change_seq;
        self.alarms =
            Alarms { count: self.alarms.count + 1, last_seq: seq, last_delay: seq - change_seq + 1 };
        self.attempts = 0;
        self.events.push(Event::Alarm { seq, change_seq });
        self.transition(State::Drift, why);
        self.try_adapt();
    }

    fn reject(&mut self, reason: String) {
        tracing::warn!(%reason, "candidate discarded; the active model stays");
        self.events.push(Event::CandidateRejected { reason: reason.clone() });
        self.attempts += 1;
        if self.attempts >= MAX_ATTEMPTS {
            self.restart_monitoring();
            self.transition(
                State::Monitoring,
                format!("alarm not confirmed after {MAX_ATTEMPTS} candidates: {reason}"),
            );
        } else {
            self.transition(State::Drift, reason);
        }
    }

    /// Makes `c` active (the active model becoming the previous one); returns its version,
    /// a new one if `c`'s was overtaken (see [`Supervisor::approve`]). Nothing changes
    /// unless the state directory did.
    fn promote(&mut self, mut c: Versioned, why: &str) -> Result<u64, PersistError> {
        if c.version < self.last_version {
            c.version = self.last_version + 1;
        }
        let old = self.active.as_ref().expect("promotion implies an active model");
        // Order matters for a crash between the renames: previous first (then both hold the
        // old model), active next, the candidate file last.
        self.store.commit(&[
            (Slot::Previous, Some(old.write())),
            (Slot::Active, Some(c.write())),
            (Slot::Candidate, None),
        ])?;
        let version = c.version;
        self.last_version = self.last_version.max(version);
        self.previous = self.active.take();
        self.active = Some(c);
        self.candidate = None;
        // Samples before the change describe a robot that no longer exists; what they
        // taught lives on in the covariance prior of the adaptation.
        self.buffer.forget_before(self.change_seq);
        self.events.push(Event::Activated { version });
        self.restart_monitoring();
        self.transition(State::Promoted, format!("model {version} promoted: {why}"));
        Ok(version)
    }

    fn restart_monitoring(&mut self) {
        self.cusum = Cusum::new(self.cusum.config);
        self.fed.clear();
        self.fed_base = 0;
        self.pose_q = None;
        self.residuals.clear();
        self.holdout.clear();
        self.training.clear();
    }
}

fn unix_now() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs())
}

/// Where the final run of misses in `errors` (one per sample, in order) begins: the suffix
/// in which misses (an error above `miss`, or none visible) outnumber hits by
/// the widest margin, if that margin is at least `min_run` (the latest such suffix: a chance
/// miss just before the change does not pull it earlier). By margin, not an unbroken run: a
/// pose where the tool or a knocked camera happens to change little hits by chance.
fn final_miss_run(errors: &[f64], miss: f64, min_run: usize) -> Option<usize> {
    let (mut sum, mut best, mut start) = (0i64, 0i64, None);
    for (i, &e) in errors.iter().enumerate().rev() {
        sum += if e > miss || e.is_nan() { 1 } else { -1 };
        if sum > best {
            (best, start) = (sum, Some(i));
        }
    }
    start.filter(|_| best >= min_run as i64)
}

/// Median pixel error of `model` over `samples` (NaN when nothing is visible). The gate's
/// statistic: robust to the odd gross detection error, which in an RMS over the few held-out
/// samples would reject a good candidate (6 samples, 12 pixels: one 25 px outlier makes the
/// RMS 7 px) or let a bad one through.
pub fn median_pixel_error(model: &Model, samples: &[Sample]) -> f64 {
    median(
        samples
            .iter()
            .flat_map(|s| {
                model
                    .predict_pixels(&s.q)
                    .into_iter()
                    .zip(&s.pixels)
                    .filter_map(|(p, o)| Some((p? - (*o)?).norm()))
            })
            .collect(),
    )
}

#[cfg(test)]
mod tests {
    use super::final_miss_run;

    #[test]
    fn the_final_miss_run_starts_at_the_change_and_tolerates_a_chance_hit() {
        let hit = 0.5;
        let miss = 20.0;
        // 10 hits, then misses with one chance hit among them: the run starts at the change.
        let mut e = vec![hit; 10];
        e.extend([miss, miss, hit, miss, miss, miss, miss, miss, miss, miss, miss]);
        assert_eq!(final_miss_run(&e, 2.0, 6), Some(10));
        // A miss among the hits before the change does not pull the start back.
        e[7] = miss;
        assert_eq!(final_miss_run(&e, 2.0, 6), Some(10));
        // Too short a run of misses is no change.
        assert_eq!(final_miss_run(&[hit, hit, hit, miss, miss, miss], 2.0, 6), None);
        // Scattered misses are noise, not a change.
        let scattered: Vec<f64> = (0..40).map(|i| if i % 3 == 0 { miss } else { hit }).collect();
        assert_eq!(final_miss_run(&scattered, 2.0, 6), None);
        // Nothing visible is a miss.
        assert_eq!(final_miss_run(&[hit, hit, f64::NAN, miss, miss, miss, miss, miss], 2.0, 6), Some(2));
    }
}
