//! The supervisor: the lifecycle state machine over the sample stream. It tags and buffers
//! samples, calibrates from scratch once the CPA arcs are in, tests every later sample
//! against the active model (the [`DriftDetector`]), adapts after a drift alarm on the
//! samples since the change point, and promotes a candidate only through the held-out gate.
//! Estimation runs on the [`Estimator`]; nothing here blocks on it. Every model is on disk
//! before it is reported as published, and the models in memory change only after the state
//! directory did: a write that fails (a full disk, a read-only file system) is reported,
//! counted in [`Faults`] and changes nothing, and the daemon goes on serving the models it
//! has. An estimation job that fails or panics returns the lifecycle to where it was before
//! the job.
//!
//! The lifecycle is an enum whose variants carry their data ([`lifecycle`]); the estimator,
//! the drift detector and the clock come in as [`Parts`], so that `tests` drives every
//! transition with scripted ones.

mod lifecycle;
#[cfg(test)]
mod tests;

use std::time::Duration;

use calib::camera::Camera;
use calib::cpa::CpaOptions;
use calib::formats::json::ModelFile;
use calib::model::Model;
use calib::pipeline::{Calibration, CameraPrior, Options};
use calib::samples::{Sample, Tag};
use calib::stats::median;
use calib::uncertainty::{pixel_chi2, predict_approached};

use crate::aligner::Aligned;
use crate::arcs::{ArcTagger, Needs, Pose};
use crate::buffer::{Entry, SampleBuffer};
use crate::clock::{Clock, SystemClock};
use crate::config::Config;
use crate::drift::{CusumDetector, DriftDetector};
use crate::estimator::{Estimator, EstimatorThread, Job, Outcome};
use crate::persist::{ModelWrite, PersistError, Refused, Shape, Slot, StateDir};
use crate::proposal::{Provisional, REFIT_SAMPLES};
use crate::state::State;
use crate::versioned::{Fitted, Versioned};
use crate::worker::Done;
use lifecycle::{Alarmed, Collecting, Lifecycle, Phase, Serving};

/// After a failed first calibration, wait this many samples before trying again.
const CALIBRATION_RETRY_SAMPLES: u64 = 20;
/// Rejected candidates after one alarm before the alarm is taken as unconfirmed.
const MAX_ATTEMPTS: usize = 3;
/// A candidate that predicts the held-out samples this many times better than the active
/// model is promoted even when it does not regain the accuracy before the change (flagged in
/// the log and the transition): the change may be one the model cannot represent (a heavy
/// tool's sag the daemon was not told of), and refusing it kept serving a model 43 px off
/// over 2–5 px candidates. A candidate trained across an early change point is served too;
/// it is still far better for the robot as it is, and the next alarm adapts from it.
const FAR_BETTER: f64 = 4.0;
/// Pixel errors kept for the status's recent-residual figure.
const RESIDUAL_WINDOW: usize = 200;
/// Half the arc a joint is asked to sweep around home when `calibration.arc_limits_rad` is
/// not configured (motor rad): wide enough for a well-conditioned circle fit on any joint,
/// small enough to stay clear of typical limits.
const DEFAULT_ARC_HALF_SPAN_RAD: f64 = 0.5;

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

/// Why a tool's mass was not taken ([`Supervisor::set_tool_mass`]).
#[derive(Debug, thiserror::Error)]
pub enum ToolError {
    #[error("there is no active model yet")]
    NoModel,
    #[error("the active model learnt no compliance (calibration.link_masses_kg), so a tool's mass does not bend it")]
    NoCompliance,
    #[error("the request expected model {expected}, but the active model is model {found}")]
    VersionMismatch { expected: u64, found: u64 },
    #[error(transparent)]
    Persist(#[from] PersistError),
}

/// What the supervisor runs on besides the configuration: the daemon's are
/// [`Parts::for_config`]; tests pass scripted ones.
pub struct Parts {
    pub estimator: Box<dyn Estimator>,
    pub detector: Box<dyn DriftDetector>,
    pub clock: Box<dyn Clock>,
}

impl Parts {
    /// The estimator thread with the configured estimation settings, the CUSUM detector at
    /// the configured false-alarm interval, the system clock.
    pub fn for_config(config: &Config) -> Result<Parts, PersistError> {
        let c = &config.calibration;
        let estimator = EstimatorThread::spawn(Options {
            cpa: CpaOptions { still_tolerance: c.still_tolerance_rad, ..CpaOptions::default() },
            pins: c.pins.clone(),
            camera_prior: c.camera_prior.then_some(CameraPrior::Chessboard),
            backlash: c.backlash,
            compliance: c.loads(),
            ..Options::default()
        })
        .map_err(|source| PersistError::Io { path: "estimator thread".into(), source })?;
        Ok(Parts {
            estimator: Box::new(estimator),
            detector: Box::new(CusumDetector::new(config.drift.false_alarm_interval, c.still_tolerance_rad)),
            clock: Box::new(SystemClock),
        })
    }
}

/// A candidate that passed the gate and waits for approval, with the first sample of the
/// changed robot it was adapted to (0 for one read from disk): promoted, it makes the
/// samples before that forgotten.
#[derive(Clone, Debug)]
struct Held {
    model: Versioned,
    change_seq: u64,
}

/// The estimation job in flight: what it is, for its log lines, and what its result is
/// judged with.
struct InFlight {
    what: String,
    fitted: Fitted,
    kind: JobKind,
}

enum JobKind {
    /// Model 1.
    First,
    /// Short of the configured count: model 1 if good enough, else the next-pose proposer.
    Provisional,
    /// A candidate, judged on the held-out samples against its training samples.
    Adapt { holdout: Vec<Sample>, training: Vec<Sample> },
}

/// The supervisor.
pub struct Supervisor {
    life: Lifecycle,
    cx: Context,
}

/// Everything but the lifecycle: what every state reads and writes. Apart from the
/// lifecycle so that a transition can take the lifecycle's data by value while it writes here.
struct Context {
    config: Config,
    cameras: Vec<Camera>,
    joints: usize,
    store: StateDir,
    estimator: Box<dyn Estimator>,
    detector: Box<dyn DriftDetector>,
    buffer: SampleBuffer,
    tagger: ArcTagger,
    previous: Option<Versioned>,
    candidate: Option<Held>,
    last_version: u64,
    alarms: Alarms,
    /// When the robot last told of a change it made (a tool's mass, `set_tool_mass`; the
    /// samples' clock, ns): the samples before it are the robot as it was, so an adaptation
    /// never trains on them even when the drift test places the change a sample or two
    /// earlier.
    changed_at_ns: u64,
    job: Option<InFlight>,
    faults: Faults,
    since_persist: usize,
    /// Lines in the state directory's buffer journal; `None`: unknown, so the next persist
    /// writes a snapshot.
    journal_lines: Option<usize>,
    samples_total: u64,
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
        Self::open_with(config, cameras, nominal, Parts::for_config(config)?)
    }

    /// [`Supervisor::open`] on the given parts.
    pub fn open_with(
        config: &Config,
        cameras: Vec<Camera>,
        nominal: Option<ModelFile>,
        parts: Parts,
    ) -> Result<Self, PersistError> {
        let shape = Shape {
            joints: config.can.joints.len(),
            images: cameras.iter().map(|c| (c.width, c.height)).collect(),
        };
        let store = StateDir::lock(&config.state_dir)?;
        let mut loaded = store.load_checked(Some(&shape));
        let now = parts.clock.unix_seconds();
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
        let capacity = config.buffer.capacity;
        let buffer = match loaded.buffer {
            Some((entries, next)) => SampleBuffer::restore(capacity, entries, next),
            None => SampleBuffer::new(capacity),
        };
        let home = config.calibration.home_q.clone().or_else(|| {
            buffer.entries().iter().find(|e| e.sample.tag == Tag::Home).map(|e| e.sample.q.clone())
        });
        let mut active = loaded.active.map(Versioned::from);
        let previous = loaded.previous.map(Versioned::from);
        let candidate = loaded.candidate.map(|m| Held { model: Versioned::from(m), change_seq: 0 });
        let last_version = [active.as_ref(), previous.as_ref(), candidate.as_ref().map(|c| &c.model)]
            .into_iter()
            .flatten()
            .map(|m| m.version)
            .max()
            .unwrap_or(0)
            .max(refused_versions);
        let mut cx = Context {
            config: config.clone(),
            cameras,
            joints: config.can.joints.len(),
            store,
            estimator: parts.estimator,
            detector: parts.detector,
            tagger: ArcTagger::new(home, config.calibration.still_tolerance_rad),
            samples_total: buffer.next_seq(),
            buffer,
            previous,
            candidate,
            last_version,
            alarms: Alarms::default(),
            changed_at_ns: 0,
            job: None,
            faults: Faults::default(),
            since_persist: 0,
            journal_lines: None,
            refused: loaded.refused,
            events: Vec::new(),
        };
        if active.is_none() {
            if let Some(n) = nominal {
                let mut n = Versioned::from(n);
                if n.version <= cx.last_version && cx.last_version > 0 {
                    tracing::warn!(
                        nominal = n.version,
                        version = cx.last_version + 1,
                        "the nominal model's version was given out before; it starts as a new version"
                    );
                    n.version = cx.last_version + 1;
                }
                cx.last_version = cx.last_version.max(n.version);
                // The nominal model is the configuration's: it is used even when it cannot
                // be written (it is read again at the next start).
                if let Err(e) = cx.store.commit(&[(Slot::Active, Some(n.write()))]) {
                    cx.persist_failed("the nominal model as active.json", &e);
                }
                active = Some(n);
            }
        }
        let Some(active) = active else {
            let life = if cx.buffer.is_empty() {
                Lifecycle::Uninitialised
            } else {
                let n = cx.buffer.len();
                cx.transition(
                    State::Uninitialised,
                    State::Collecting,
                    format!("resumed {n} buffered samples"),
                );
                Lifecycle::Collecting(Collecting::default())
            };
            return Ok(Supervisor { life, cx });
        };
        let mut s = Serving::new(active, Phase::Monitoring);
        let mut from = State::Uninitialised;
        if let Some(c) = cx.candidate.clone().filter(|_| !config.promotion.require_approval) {
            // Held for approval before `require_approval` was turned off: it passed the gate,
            // so it is promoted now if it was adapted from the active model, else set aside.
            if s.active.version == c.model.parent {
                let why = "held for approval, and promotion.require_approval is now off";
                match cx.promote_over(&mut s, from, c, why) {
                    Ok(_) => from = State::Promoted,
                    Err(e) => cx.persist_failed("promoting the held candidate", &e),
                }
            } else {
                let aside = cx.store.set_aside(&cx.store.path(Slot::Candidate), now)?;
                tracing::warn!(version = c.model.version, parent = c.model.parent, moved_to = %aside.display(), "a held candidate was not adapted from the active model and require_approval is off: moved aside");
                cx.candidate = None;
            }
        }
        let version = s.active.version;
        if from != State::Promoted {
            cx.events.push(Event::Activated { version });
        }
        let (phase, why) = if cx.candidate.is_some() {
            (Phase::Held, format!("resumed model {version}; a candidate waits for approval"))
        } else {
            (Phase::Monitoring, format!("resumed model {version}"))
        };
        s.phase = phase;
        cx.transition(from, s.phase.state(), why);
        Ok(Supervisor { life: Lifecycle::Serving(s), cx })
    }

    pub fn state(&self) -> State {
        self.life.state()
    }

    /// The configuration it runs with.
    pub fn config(&self) -> &Config {
        &self.cx.config
    }

    pub fn active(&self) -> Option<&Versioned> {
        match &self.life {
            Lifecycle::Serving(s) => Some(&s.active),
            _ => None,
        }
    }

    pub fn previous(&self) -> Option<&Versioned> {
        self.cx.previous.as_ref()
    }

    pub fn candidate(&self) -> Option<&Versioned> {
        self.cx.candidate.as_ref().map(|c| &c.model)
    }

    pub fn buffer(&self) -> &SampleBuffer {
        &self.cx.buffer
    }

    /// Samples formed since the state directory was created.
    pub fn samples_total(&self) -> u64 {
        self.cx.samples_total
    }

    /// State files refused at start.
    pub fn refused(&self) -> &[Refused] {
        &self.cx.refused
    }

    /// What a first calibration still needs (empty once calibrated).
    pub fn needs(&self) -> Needs {
        self.needs_seeing(None)
    }

    /// [`Supervisor::needs`] counting `seeing`, the readings of the pose the arm holds now
    /// (`PoseGrouper::seeing`), as a sample: it becomes one only once the arm moves on, and
    /// a controller that asks before it leaves must be told what comes after it.
    pub fn needs_seeing(&self, seeing: Option<&[f64]>) -> Needs {
        match &self.life {
            Lifecycle::Serving(_) => Needs::default(),
            _ => self.cx.needs(seeing.map(|q| self.cx.tagger.peek(q))),
        }
    }

    /// The home readings (configured, or the first sample's).
    pub fn home(&self) -> Option<&[f64]> {
        self.cx.tagger.home()
    }

    /// The pose a controller should drive next for a first calibration.
    pub fn next_pose(&self) -> Pose {
        self.next_pose_seeing(None)
    }

    /// [`Supervisor::next_pose`] once the pose the arm holds now (`seeing`, as in
    /// [`Supervisor::needs_seeing`]) is a sample: never that pose again.
    pub fn next_pose_seeing(&self, seeing: Option<&[f64]>) -> Pose {
        let needs = self.needs_seeing(seeing);
        let arcs_done = !needs.home && needs.arcs.is_empty();
        let provisional = match &self.life {
            Lifecycle::Collecting(c) => c.provisional.as_ref(),
            _ => None,
        };
        if let Some(p) = provisional.filter(|_| arcs_done && needs.random > 0) {
            let q = match seeing {
                Some(q) => p.proposal_after(q),
                None => p.proposal().map(<[f64]>::to_vec),
            };
            if let Some(q) = q {
                return Pose::Proposed { q };
            }
        }
        let cx = &self.cx;
        let mut visited = vec![Vec::new(); cx.joints];
        let seen = seeing.map(|q| (cx.tagger.peek(q), q));
        for (tag, q) in cx.buffer.entries().iter().map(|e| (e.sample.tag, &e.sample.q[..])).chain(seen) {
            if let Tag::Arc(j) = tag {
                visited[j].push(q[j]);
            }
        }
        // With no home yet, the pose held becomes it (`ArcTagger::tag`).
        let home = cx.tagger.home().or(seeing);
        needs.next_pose(home, &visited, &cx.ranges_around(home), cx.config.calibration.arc_samples)
    }

    /// Drift alarms since start.
    pub fn alarms(&self) -> Alarms {
        self.cx.alarms
    }

    /// RMS pixel error of the recent samples against the active model (NaN before any).
    pub fn recent_rms_px(&self) -> f64 {
        let Lifecycle::Serving(s) = &self.life else { return f64::NAN };
        let n = s.residuals.len() as f64;
        (s.residuals.iter().map(|e| e * e).sum::<f64>() / n).sqrt()
    }

    /// Events since the last call.
    pub fn take_events(&mut self) -> Vec<Event> {
        std::mem::take(&mut self.cx.events)
    }

    /// Faults survived since start.
    pub fn faults(&self) -> Faults {
        Faults { estimator_restarts: self.cx.estimator.restarts(), ..self.cx.faults }
    }

    /// Whether an estimation job is in flight.
    pub fn estimating(&self) -> bool {
        self.cx.estimator.busy()
    }

    /// The estimation in flight (`calibrate on 400 samples`), if any.
    pub fn estimation_in_flight(&self) -> Option<&str> {
        self.cx.job.as_ref().map(|j| j.what.as_str())
    }

    /// Takes one aligned sample.
    pub fn on_sample(&mut self, a: Aligned) {
        let cx = &mut self.cx;
        let tag = match self.life {
            Lifecycle::Serving(_) => Tag::Random,
            _ => cx.tagger.tag(&a.q),
        };
        let sample = Sample {
            tag,
            q: a.q,
            point: None,
            pixels: a.pixels,
            approach: a.approach,
            pixel_sigma: a.pixel_sigma,
        };
        let seq = cx.buffer.push(a.time_ns, sample.clone());
        cx.samples_total += 1;
        match &mut self.life {
            Lifecycle::Uninitialised => {
                cx.transition(State::Uninitialised, State::Collecting, "first sample".into());
                let mut c = Collecting::default();
                cx.try_calibrate(&mut c);
                self.life = Lifecycle::Collecting(c);
            }
            Lifecycle::Collecting(c) => {
                if let Some(p) = c.provisional.as_mut().filter(|_| sample.tag == Tag::Random) {
                    p.observe(&sample.q);
                }
                cx.try_calibrate(c)
            }
            Lifecycle::Serving(s) => match s.phase {
                Phase::Calibrated | Phase::Promoted => {
                    cx.enter(s, Phase::Monitoring, "testing new samples against the active model".into());
                    cx.monitor(s, seq, &sample);
                }
                Phase::Monitoring => cx.monitor(s, seq, &sample),
                Phase::Drift(alarm) => cx.try_adapt(s, alarm),
                Phase::Adapting(_) | Phase::Held => {}
            },
        }
        cx.since_persist += 1;
        if cx.since_persist >= cx.config.buffer.persist_every {
            if let Err(e) = cx.persist_buffer() {
                cx.persist_failed("the sample buffer", &e);
            }
        }
    }

    /// Handles a finished estimation, if any; never blocks.
    pub fn poll_estimator(&mut self) {
        if let Some(done) = self.cx.estimator.try_result() {
            self.finish(done);
        }
    }

    /// Waits up to `timeout` for the estimation in flight and handles it (replay tests, which
    /// model an estimator faster than the sample rate; shutdown drain).
    pub fn wait_estimator(&mut self, timeout: Duration) {
        if let Some(done) = self.cx.estimator.wait_result(timeout) {
            self.finish(done);
        }
    }

    /// Appends the buffer's changes to the state directory's journal, or writes a new
    /// snapshot when the journal has grown as long as the buffer, at start (the journal may
    /// hold what the last run left, a torn line among it) and after a failed write (an append
    /// may have left a torn line); `crate::persist`. A failure drops the pending changes:
    /// the snapshot that comes next holds them all.
    pub fn persist_buffer(&mut self) -> Result<(), PersistError> {
        self.cx.persist_buffer()
    }

    /// Promotes the candidate held for approval; returns its version. `expected` (0: any) is
    /// the candidate version the operator approves.
    /// The promoted model's version is the candidate's, or a new one when a rollback gave
    /// out a newer version meanwhile (versions only increase). Nothing changes unless the
    /// state directory did.
    pub fn approve(&mut self, expected: u64) -> Result<u64, CommandError> {
        let cx = &mut self.cx;
        let c = cx.candidate.as_ref().ok_or(CommandError::NoCandidate)?;
        if expected != 0 && expected != c.model.version {
            return Err(CommandError::VersionMismatch {
                expected,
                found: c.model.version,
                what: "candidate",
            });
        }
        let c = c.clone();
        let why = "approved by the operator";
        let promoted = match &mut self.life {
            Lifecycle::Serving(s) => {
                let from = s.phase.state();
                cx.promote_over(s, from, c, why)
            }
            // The active model was refused at start: the candidate replaces none.
            life => cx.promote(None, life.state(), c, why).map(|m| {
                let version = m.version;
                *life = Lifecycle::Serving(Serving::new(m, Phase::Promoted));
                version
            }),
        };
        promoted.map_err(|e| {
            cx.persist_failed("the approved candidate", &e);
            e.into()
        })
    }

    /// Makes the previous model active again, as a new version; returns it. `expected` (0:
    /// any) is the active version the operator means to leave.
    /// Nothing changes unless the state directory did.
    pub fn rollback(&mut self, expected: u64) -> Result<u64, CommandError> {
        let cx = &mut self.cx;
        let back = cx.previous.as_ref().ok_or(CommandError::NoPrevious)?;
        let serving = match &mut self.life {
            Lifecycle::Serving(s) => Some(s),
            _ => None,
        };
        let found = serving.as_ref().map_or(0, |s| s.active.version);
        if expected != 0 && expected != found {
            return Err(CommandError::VersionMismatch { expected, found, what: "active model" });
        }
        let version = cx.last_version + 1;
        let restored = Versioned { version, parent: back.version, ..back.clone() };
        let back_version = back.version;
        let mut changes: Vec<(Slot, Option<ModelWrite>)> = Vec::new();
        if let Some(s) = &serving {
            changes.push((Slot::Previous, Some(s.active.write())));
        }
        changes.push((Slot::Active, Some(restored.write())));
        if let Err(e) = cx.store.commit(&changes) {
            cx.persist_failed("rollback", &e);
            return Err(e.into());
        }
        cx.last_version = version;
        cx.events.push(Event::Activated { version });
        cx.detector.restart();
        let why = format!("rolled back: model {version} restores model {back_version}");
        match serving {
            Some(s) => {
                cx.previous = Some(std::mem::replace(&mut s.active, restored));
                s.residuals.clear();
                cx.enter(s, Phase::Monitoring, why);
            }
            None => {
                cx.previous = None;
                cx.transition(self.life.state(), State::Monitoring, why);
                self.life = Lifecycle::Serving(Serving::new(restored, Phase::Monitoring));
            }
        }
        Ok(version)
    }

    /// The robot now holds a tool of `mass_kg` at its tool point (0: released): makes the
    /// active model with that tool mass active, as a new version; returns it. A model that
    /// learnt each joint's compliance then bends under the tool's weight at once, so the
    /// adaptation the grip sets off learns only the tool's geometry (the mass itself the few
    /// poses of an adaptation cannot tell from a longer tool: `sim/tests/extended_model.rs`).
    /// As after a rollback the monitor starts afresh and an adaptation in flight is
    /// dropped, and so is a candidate held for approval: both start from the model without
    /// the mass. `expected` (0: any) is the
    /// active version the client means; `now_ns` (the samples' clock) when the robot took or
    /// left the tool: no adaptation trains on the samples before it. Nothing changes unless
    /// the state directory did.
    pub fn set_tool_mass(&mut self, expected: u64, mass_kg: f64, now_ns: u64) -> Result<u64, ToolError> {
        let cx = &mut self.cx;
        let Lifecycle::Serving(s) = &mut self.life else { return Err(ToolError::NoModel) };
        if expected != 0 && expected != s.active.version {
            return Err(ToolError::VersionMismatch { expected, found: s.active.version });
        }
        let mut weighed = s.active.clone();
        let chain = &mut weighed.calibration.model.chain;
        let bends = !chain.compliance.is_empty();
        let Some(loads) = chain.loads.as_mut().filter(|_| bends) else { return Err(ToolError::NoCompliance) };
        loads.tool_mass = mass_kg;
        let version = cx.last_version + 1;
        let weighed = Versioned { version, parent: s.active.version, ..weighed };
        let mut changes =
            vec![(Slot::Previous, Some(s.active.write())), (Slot::Active, Some(weighed.write()))];
        // A candidate held for approval was adapted without the mass: approved, it would
        // predict the arm unbent; it goes.
        if cx.candidate.is_some() {
            changes.push((Slot::Candidate, None));
        }
        if let Err(e) = cx.store.commit(&changes) {
            cx.persist_failed("the tool mass", &e);
            return Err(e.into());
        }
        cx.candidate = None;
        cx.last_version = version;
        cx.changed_at_ns = now_ns;
        cx.events.push(Event::Activated { version });
        cx.detector.restart();
        let why = format!(
            "a {mass_kg} kg tool held: model {version} is model {} bending under it",
            s.active.version
        );
        cx.previous = Some(std::mem::replace(&mut s.active, weighed));
        s.residuals.clear();
        cx.enter(s, Phase::Monitoring, why);
        Ok(version)
    }

    fn finish(&mut self, done: Done<Outcome>) {
        let cx = &mut self.cx;
        cx.faults.estimations_finished += 1;
        let Some(job) = cx.job.take() else {
            tracing::warn!("an estimation result arrived with no job in flight; dropped");
            return;
        };
        let Outcome { result, seconds } = match done {
            Ok(outcome) => outcome,
            Err(p) => {
                cx.faults.estimation_panics += 1;
                tracing::error!(job = %job.what, state = ?self.life.state(), error = %p, "estimation job panicked");
                cx.events.push(Event::EstimationPanicked { job: job.what.clone(), message: p.0.clone() });
                cx.estimation_failed(&mut self.life, format!("{}: {p}", job.what));
                return;
            }
        };
        let state = self.life.state();
        let activated = match (job.kind, &mut self.life, result) {
            (JobKind::Provisional, Lifecycle::Collecting(c), Ok(cal)) => {
                cx.provisional_done(c, cal, job.fitted, seconds)
            }
            (JobKind::Provisional, Lifecycle::Collecting(_), Err(e)) => {
                tracing::info!(reason = %e, "provisional calibration not possible yet");
                None
            }
            (JobKind::First, Lifecycle::Collecting(c), Ok(cal)) => {
                cx.activate_first(c, cal, job.fitted, format!("{seconds:.2} s"))
            }
            (JobKind::Adapt { holdout, training }, Lifecycle::Serving(s), Ok(cal)) => {
                match s.phase {
                    Phase::Adapting(alarm) => {
                        cx.gate(s, alarm, cal, job.fitted, &holdout, &training, seconds)
                    }
                    _ => tracing::warn!(?state, "estimation result arrived in an unexpected state; dropped"),
                }
                None
            }
            (_, life, Err(e)) => {
                tracing::warn!(?state, job = %job.what, reason = %e, "estimation failed");
                cx.estimation_failed(life, e.to_string());
                None
            }
            (_, _, Ok(_)) => {
                tracing::warn!(?state, "estimation result arrived in an unexpected state; dropped");
                None
            }
        };
        if let Some(s) = activated {
            self.life = Lifecycle::Serving(s);
        }
    }
}

impl Context {
    fn transition(&mut self, from: State, to: State, reason: String) {
        tracing::info!(?from, ?to, %reason, "state");
        self.events.push(Event::Transition { from, to, reason });
    }

    /// Moves `s` to `phase`, reported as a transition.
    fn enter(&mut self, s: &mut Serving, phase: Phase, reason: String) {
        let from = s.phase.state();
        s.phase = phase;
        self.transition(from, phase.state(), reason);
    }

    /// What the buffered samples, and one more tagged `more`, leave to be sampled.
    fn needs(&self, more: Option<Tag>) -> Needs {
        let c = &self.config.calibration;
        Needs::of(
            self.buffer.entries().iter().map(|e| &e.sample.tag).chain(more.as_ref()),
            self.joints,
            c.arc_samples,
            c.random_samples,
        )
    }

    /// Each joint's range (motor readings) for arcs and proposed poses: `arc_limits_rad`, or
    /// home ± 0.5 rad.
    fn ranges(&self) -> Vec<(f64, f64)> {
        self.ranges_around(self.tagger.home())
    }

    /// [`Context::ranges`] with `home` the home readings.
    fn ranges_around(&self, home: Option<&[f64]>) -> Vec<(f64, f64)> {
        match (&self.config.calibration.arc_limits_rad, home) {
            (Some(l), _) => l.iter().map(|&[lo, hi]| (lo, hi)).collect(),
            (None, Some(h)) => {
                h.iter().map(|&q| (q - DEFAULT_ARC_HALF_SPAN_RAD, q + DEFAULT_ARC_HALF_SPAN_RAD)).collect()
            }
            (None, None) => vec![(0.0, 0.0); self.joints],
        }
    }

    fn persist_buffer(&mut self) -> Result<(), PersistError> {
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

    /// Hands `job` to the estimator; `false` if it could not take it.
    fn submit(&mut self, job: Job, fitted: Fitted, kind: JobKind) -> bool {
        let what = job.describe();
        if self.estimator.submit(job).is_err() {
            tracing::error!("estimator thread is gone and cannot be started again");
            return false;
        }
        self.job = Some(InFlight { what, fitted, kind });
        true
    }

    fn try_calibrate(&mut self, c: &mut Collecting) {
        if self.estimator.busy() || self.buffer.next_seq() < c.calibrate_after {
            return;
        }
        let needs = self.needs(None);
        let next = self.buffer.next_seq();
        // Short of the count: a provisional fit, once the arcs are in and every few samples.
        let provisional = !needs.satisfied();
        if provisional {
            let arcs_done = !needs.home && needs.arcs.is_empty();
            let due = c.provisional_at.is_none_or(|at| next >= at + REFIT_SAMPLES);
            if !(arcs_done && due && self.config.calibration.target_sigma_px > 0.0) {
                return;
            }
            c.provisional_at = Some(next);
        }
        let samples: Vec<Sample> = self.buffer.entries().iter().map(|e| e.sample.clone()).collect();
        let fitted = Fitted::of(self.buffer.entries());
        tracing::info!(samples = samples.len(), provisional, "calibrating from scratch");
        let job = Job::Calibrate { samples, joints: self.joints, cameras: self.cameras.clone() };
        self.submit(job, fitted, if provisional { JobKind::Provisional } else { JobKind::First });
    }

    fn monitor(&mut self, s: &mut Serving, seq: u64, sample: &Sample) {
        let cal = &s.active.calibration;
        let prediction = predict_approached(&cal.model, cal.covariance.as_ref(), &sample.q, &sample.approach);
        for (p, o) in prediction.pixels.iter().zip(&sample.pixels) {
            if let (Some(p), Some(o)) = (p, o) {
                if s.residuals.len() == RESIDUAL_WINDOW {
                    s.residuals.pop_front();
                }
                s.residuals.push_back((p.pixel - o).norm());
            }
        }
        let Some((chi2, dof)) = pixel_chi2(
            &prediction,
            &sample.pixels,
            &sample.pixel_sigma,
            self.config.calibration.pixel_sigma_px,
        ) else {
            return;
        };
        if let Some(alarm) = self.detector.observe(seq, &sample.q, chi2, dof) {
            let baseline_px = median(s.residuals.iter().copied().collect());
            self.raise_alarm(
                s,
                seq,
                Alarmed { change_seq: alarm.change_seq, baseline_px, attempts: 0 },
                alarm.why,
            );
        }
    }

    /// A drift alarm raised at sample `seq`: counted, reported, and adapted to from the
    /// change on.
    fn raise_alarm(&mut self, s: &mut Serving, seq: u64, alarm: Alarmed, why: String) {
        let change_seq = alarm.change_seq;
        self.alarms =
            Alarms { count: self.alarms.count + 1, last_seq: seq, last_delay: seq - change_seq + 1 };
        self.events.push(Event::Alarm { seq, change_seq });
        self.enter(s, Phase::Drift(alarm), why);
        self.try_adapt(s, alarm);
    }

    fn try_adapt(&mut self, s: &mut Serving, alarm: Alarmed) {
        let p = self.config.promotion;
        let since = self.buffer.since(alarm.change_seq);
        let since = &since[since.partition_point(|e| e.time_ns < self.changed_at_ns)..];
        let needed = p.train_samples + p.holdout_samples * (alarm.attempts + 1);
        if self.estimator.busy() || since.len() < needed {
            return;
        }
        let (train, holdout) = since.split_at(since.len() - p.holdout_samples);
        let samples: Vec<Sample> = train.iter().map(|e| e.sample.clone()).collect();
        let fitted = Fitted::of(train);
        let holdout = holdout.iter().map(|e| e.sample.clone()).collect();
        let training = samples.clone();
        let job = Job::Adapt {
            model: Box::new(s.active.calibration.model.clone()),
            covariance: s.active.calibration.covariance.clone(),
            samples,
        };
        let n = train.len();
        if self.submit(job, fitted, JobKind::Adapt { holdout, training }) {
            self.enter(s, Phase::Adapting(alarm), format!("adapting on {n} samples since the change point"));
        }
    }

    /// Model 1: committed, then active (`detail` goes into the transition's reason).
    fn activate_first(
        &mut self,
        c: &mut Collecting,
        cal: Calibration,
        fitted: Fitted,
        detail: String,
    ) -> Option<Serving> {
        let version = self.last_version + 1;
        let m = Versioned::fitted(cal, version, 0, fitted);
        if let Err(e) = self.store.commit(&[(Slot::Active, Some(m.write()))]) {
            self.persist_failed("the first calibration", &e);
            c.calibrate_after = self.buffer.next_seq() + CALIBRATION_RETRY_SAMPLES;
            return None;
        }
        self.last_version = version;
        for w in m.calibration.warnings() {
            tracing::warn!(version, "{w}");
        }
        self.events.push(Event::Activated { version });
        self.detector.restart();
        self.transition(
            State::Collecting,
            State::Calibrated,
            format!("first calibration, model {version} ({detail})"),
        );
        Some(Serving::new(m, Phase::Calibrated))
    }

    /// A provisional fit: model 1 if its predicted pixel σ over the workspace meets the
    /// target, else the proposer of the next poses.
    fn provisional_done(
        &mut self,
        c: &mut Collecting,
        cal: Calibration,
        fitted: Fitted,
        seconds: f64,
    ) -> Option<Serving> {
        let cc = &self.config.calibration;
        let ranges = self.ranges();
        // The poses it was fitted on, and those since that no proposal counts (arcs, home);
        // the random ones since are observed below.
        let since = |e: &&Entry| e.seq > fitted.last_seq && e.sample.tag == Tag::Random;
        let visited =
            self.buffer.entries().iter().filter(|e| !since(e)).map(|e| e.sample.q.clone()).collect();
        let mut p = Provisional::new(cal, &ranges, cc.pixel_sigma_px, cc.still_tolerance_rad, visited);
        let sigma = p.workspace_sigma();
        let change = c.provisional.as_ref().map_or(f64::INFINITY, |earlier| p.change_since(earlier));
        let samples = fitted.count;
        if sigma <= cc.target_sigma_px && change <= cc.target_sigma_px {
            let detail = format!(
                "{samples} samples, predicted pixel σ {sigma:.3} px ≤ {} px, {change:.3} px from the last fit, {seconds:.2} s",
                cc.target_sigma_px
            );
            return self.activate_first(c, p.into_calibration(), fitted, detail);
        }
        tracing::info!(
            samples,
            sigma_px = sigma,
            change_px = change,
            target_px = cc.target_sigma_px,
            "provisional calibration: not yet good enough"
        );
        // The poses sampled while it was fitted: its proposals learn of them, as of the next.
        for e in self.buffer.entries().iter().filter(since) {
            p.observe(&e.sample.q);
        }
        c.provisional = Some(p);
        None
    }

    /// A job ended without a model: back to where the lifecycle was before it (collecting,
    /// to retry later; drift, to try another candidate).
    fn estimation_failed(&mut self, life: &mut Lifecycle, reason: String) {
        self.faults.estimation_failures += 1;
        self.events.push(Event::EstimationFailed { reason: reason.clone() });
        match life {
            Lifecycle::Serving(s) => {
                if let Phase::Adapting(alarm) = s.phase {
                    self.reject(s, alarm, format!("adaptation failed: {reason}"));
                }
            }
            Lifecycle::Collecting(c) => {
                c.calibrate_after = self.buffer.next_seq() + CALIBRATION_RETRY_SAMPLES
            }
            Lifecycle::Uninitialised => {}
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
    #[allow(clippy::too_many_arguments)]
    fn gate(
        &mut self,
        s: &mut Serving,
        alarm: Alarmed,
        cal: Calibration,
        fitted: Fitted,
        holdout: &[Sample],
        training: &[Sample],
        seconds: f64,
    ) {
        let cand = median_pixel_error(&cal.model, holdout);
        let act = median_pixel_error(&s.active.calibration.model, holdout);
        let parent = s.active.version;
        let train = median_pixel_error(&cal.model, training);
        let sigma = self.config.calibration.pixel_sigma_px;
        let ratio = self.config.promotion.max_holdout_ratio;
        let passes = cand.is_finite() && cand < act && cand <= ratio * train.max(sigma);
        if !passes && self.later_change(s, alarm, &cal.model, ratio * train.max(sigma)) {
            return;
        }
        if !(cand.is_finite() && cand < act) {
            self.reject(
                s,
                alarm,
                format!("candidate predicts the held-out samples no better: median {cand:.2} px vs active {act:.2} px"),
            );
            return;
        }
        if !(train.is_finite() && cand <= ratio * train.max(sigma)) {
            self.reject(
                s,
                alarm,
                format!("candidate is inconsistent: held-out median {cand:.2} px vs training {train:.2} px"),
            );
            return;
        }
        // Trained across the change (an early change point), a candidate fits neither robot
        // and its training error is as poor as its held-out one: it must also be about as
        // good as the active model was before the change.
        let before = alarm.baseline_px;
        let short = cand > ratio * before.max(sigma);
        if short && cand * FAR_BETTER > act {
            self.reject(s, alarm, format!(
                "candidate does not regain the accuracy before the change: held-out median {cand:.2} px vs {before:.2} px before"
            ));
            return;
        }
        let version = self.last_version + 1;
        let c = Versioned::fitted(cal, version, parent, fitted);
        let mut held: Vec<&str> = Vec::new();
        for p in c.calibration.stages.iter().flat_map(|s| &s.held) {
            if !held.contains(&p.as_str()) {
                held.push(p);
            }
        }
        let mut why = format!("held-out median {cand:.2} px vs active {act:.2} px, fitted in {seconds:.2} s");
        if short {
            why += &format!(
                "; short of the accuracy before the change ({before:.2} px) but over {FAR_BETTER}× better than the active model: the change may be one the model does not represent (a tool's mass not told?)"
            );
            tracing::warn!(
                version,
                held_out_px = cand,
                before_px = before,
                active_px = act,
                "promoting a candidate that does not regain the accuracy before the change"
            );
        }
        if !held.is_empty() {
            why += &format!(
                "; kept from the active model (not determined by the new samples): {}",
                held.join(", ")
            );
        }
        let c = Held { model: c, change_seq: alarm.change_seq };
        if self.config.promotion.require_approval {
            if let Err(e) = self.store.commit(&[(Slot::Candidate, Some(c.model.write()))]) {
                self.persist_failed("the candidate", &e);
                self.reject(s, alarm, format!("the candidate could not be written: {e}"));
                return;
            }
            self.last_version = version;
            self.events.push(Event::CandidateHeld { version });
            tracing::info!(version, %why, "candidate waits for approval");
            self.candidate = Some(c);
            // Still published as adapting: no transition.
            s.phase = Phase::Held;
            return;
        }
        if let Err(e) = self.promote_over(s, State::Adapting, c, &why) {
            self.persist_failed("the promoted candidate", &e);
            self.reject(s, alarm, format!("the candidate could not be written: {e}"));
        }
    }

    /// A change after the one being adapted to: the candidate fits its training samples
    /// but misses the samples since from some point on (a tool gripped while the daemon
    /// adapted to an earlier alarm, perhaps a false one, or an alarm whose change point came
    /// early). Trained on, those samples would give a model of neither robot, which the gate
    /// can pass once they outnumber the others. Found, it is a new alarm at the newest
    /// sample, with the change where the candidate's misses begin
    /// ([`final_miss_run`]); the attempts start again from there.
    fn later_change(&mut self, s: &mut Serving, alarm: Alarmed, candidate: &Model, miss_px: f64) -> bool {
        let since = self.buffer.since(alarm.change_seq);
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
        self.raise_alarm(s, seq, Alarmed { change_seq, attempts: 0, ..alarm }, why);
        true
    }

    fn reject(&mut self, s: &mut Serving, alarm: Alarmed, reason: String) {
        tracing::warn!(%reason, "candidate discarded; the active model stays");
        self.events.push(Event::CandidateRejected { reason: reason.clone() });
        let attempts = alarm.attempts + 1;
        if attempts >= MAX_ATTEMPTS {
            self.restart_monitoring(s);
            self.enter(
                s,
                Phase::Monitoring,
                format!("alarm not confirmed after {MAX_ATTEMPTS} candidates: {reason}"),
            );
        } else {
            self.enter(s, Phase::Drift(Alarmed { attempts, ..alarm }), reason);
        }
    }

    /// Commits `c` as the active model, `old` (the active model, if there is one) as the
    /// previous one, and reports it; returns it, with a new version if `c`'s was overtaken
    /// (see [`Supervisor::approve`]). `from` is the state the transition is reported from.
    /// Nothing changes unless the state directory did.
    fn promote(
        &mut self,
        old: Option<&Versioned>,
        from: State,
        c: Held,
        why: &str,
    ) -> Result<Versioned, PersistError> {
        let Held { model: mut c, change_seq } = c;
        if c.version < self.last_version {
            c.version = self.last_version + 1;
        }
        // Order matters for a crash between the renames: previous first (then both hold the
        // old model), active next, the candidate file last.
        let mut changes: Vec<(Slot, Option<ModelWrite>)> = Vec::new();
        if let Some(old) = old {
            changes.push((Slot::Previous, Some(old.write())));
        }
        changes.extend([(Slot::Active, Some(c.write())), (Slot::Candidate, None)]);
        self.store.commit(&changes)?;
        let version = c.version;
        self.last_version = self.last_version.max(version);
        self.candidate = None;
        // Samples before the change describe a robot that no longer exists; what they
        // taught lives on in the covariance prior of the adaptation.
        self.buffer.forget_before(change_seq);
        self.events.push(Event::Activated { version });
        self.detector.restart();
        self.transition(from, State::Promoted, format!("model {version} promoted: {why}"));
        Ok(c)
    }

    /// [`Context::promote`] over the active model of `s`; returns the promoted version.
    fn promote_over(
        &mut self,
        s: &mut Serving,
        from: State,
        c: Held,
        why: &str,
    ) -> Result<u64, PersistError> {
        let promoted = self.promote(Some(&s.active), from, c, why)?;
        let version = promoted.version;
        self.previous = Some(std::mem::replace(&mut s.active, promoted));
        s.residuals.clear();
        s.phase = Phase::Promoted;
        Ok(version)
    }

    /// A new active model, or an alarm given up: monitored from scratch.
    fn restart_monitoring(&mut self, s: &mut Serving) {
        self.detector.restart();
        s.residuals.clear();
    }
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
                    .predict_pixels_approached(&s.q, &s.approach)
                    .into_iter()
                    .zip(&s.pixels)
                    .filter_map(|(p, o)| Some((p? - (*o)?).norm()))
            })
            .collect(),
    )
}
