//! `ecoselfd replay`: a recording (`recording` crate, made by `ecoself record`) fed through
//! the daemon's own loop — the real CAN decoder, detection validator, aligner, supervisor
//! and estimator, on the scripted inputs of `drivers::scripted` — in virtual time.
//!
//! Time is the recording's: CAN frames enter at their kernel receive times, detections at
//! the times the recorder received them (and are validated against those), and the loop
//! ticks every 5 ms of recorded time as the service does. What is left to the machine in a
//! live run is when an estimation finishes. The replay makes that the recording's too: the
//! daemon publishes its status at every tick that handled an estimation result, with the
//! count of results handled (`estimations_finished`) and of samples formed, so the replay
//! waits for each job and hands its result to the supervisor after the very sample the live
//! daemon did. With no status in the recording (an imported candump log) each result is
//! taken as soon as it is computed, as the simulator harness does. Either way the outcome
//! depends on the recording alone: two replays write bit-identical state directories.

mod plot;

use std::cmp::Reverse;
use std::collections::{BTreeMap, BinaryHeap};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use calib::camera::Camera;
use calib::formats::json::ModelFile;
use calib::progress::Progress;
use drivers::ipc::{DetectionValidator, ImageSize};
use drivers::scripted::{CollectingModelSink, ScriptedDetections, ScriptedEncoders};
use recording::{read_file, Entry, ReadStats, Record};
use shm_types::{InputCounters, ModelSnapshot};

use crate::aligner::AlignCounters;
use crate::config::Config;
use crate::persist::PersistError;
use crate::run::DaemonLoop;
use crate::supervisor::{Event, Parts, Supervisor};

pub use plot::residual_svg;

/// The service's loop period, which the replay ticks at in recorded time.
const TICK_NS: u64 = 5_000_000;
/// How far out of order the recorder may have written messages (CAN frames carry their
/// kernel receive time, detections the time the recorder got them): entries are held this
/// long before they are fed, in time order.
const REORDER_NS: u64 = 1_000_000_000;
/// No estimation takes longer, even unoptimised.
const JOB_WAIT: Duration = Duration::from_secs(600);

/// Why a replay could not run.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error(transparent)]
    Loop(#[from] LoopError),
    #[error(transparent)]
    Persist(#[from] PersistError),
    #[error(transparent)]
    Read(#[from] recording::ReadError),
    #[error("{0}: no CAN frames and no detections in the recording")]
    Empty(String),
}

/// How to replay.
#[derive(Clone, Debug, Default)]
pub struct ReplayOptions {
    /// Recorded seconds per wall-clock second (`None`: as fast as the CPU allows).
    pub speed: Option<f64>,
    /// Take each estimation result as soon as it is computed, as for a recording without
    /// status, even where the recording says where the live daemon took it: what a daemon
    /// never behind its input would have done, and the common ground on which a recording
    /// and an import of the same run (which has no status) are compared.
    pub when_computed: bool,
    /// Told how far the replay has got, once per recorded second (`replaying: 12 s
    /// recorded, 340 samples`), and what it waits for while an estimation runs; silent by
    /// default (`ecoselfd replay` draws it as a status line on a terminal).
    pub progress: Progress,
}

/// Something the supervisor reported, with when (recorded time) and after how many samples.
#[derive(Clone, Debug, PartialEq)]
pub struct TimedEvent {
    pub time_ns: u64,
    pub samples: u64,
    pub event: Event,
}

/// What a replay did.
#[derive(Debug)]
pub struct Replayed {
    pub events: Vec<TimedEvent>,
    /// The models the replayed daemon published, in order.
    pub published: Vec<ModelSnapshot>,
    /// The models the live daemon published, as recorded (JSON view), in order.
    pub recorded_models: Vec<serde_json::Value>,
    /// Per file read: what was read and what was skipped.
    pub files: Vec<(PathBuf, ReadStats)>,
    pub inputs: InputCounters,
    /// What the aligner made of the frames: samples formed, frames refused and why.
    pub aligned: AlignCounters,
    pub samples: u64,
    /// Recorded time and the RMS pixel residual of recent samples, after each tick that
    /// formed samples while a model was active.
    pub residuals: Vec<(u64, f64)>,
    /// Recorded time and the samples formed so far, after each tick that formed samples:
    /// where in the sample sequence a moment of the recording (a grip, a knock) falls.
    pub sample_counts: Vec<(u64, u64)>,
    /// Whether estimation results were placed where the live daemon placed them (the
    /// recording had its status), rather than taken at once.
    pub followed_recording: bool,
    /// Results the replay could not place where the recording said (it had already passed
    /// that sample): each a description.
    pub misplaced: Vec<String>,
    /// Recorded time of the first and last input fed.
    pub span_ns: (u64, u64),
    /// The estimation still in flight when a recording with status ended without saying
    /// where the live daemon took its result (it came after the recorder stopped, if ever):
    /// its description. The replay leaves it unfinished, as the recording does, rather than
    /// publish what the recording cannot confirm.
    pub unfinished: Option<String>,
}

/// The daemon's loop on scripted inputs.
pub type ScriptedLoop = DaemonLoop<ScriptedEncoders, ScriptedDetections, CollectingModelSink>;

/// An input entry ordered by time, then by the order it was read.
struct Queued(u64, u64, Entry);

impl PartialEq for Queued {
    fn eq(&self, other: &Self) -> bool {
        (self.0, self.1) == (other.0, other.1)
    }
}
impl Eq for Queued {}
impl PartialOrd for Queued {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Queued {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        (self.0, self.1).cmp(&(other.0, other.1))
    }
}

struct Replay {
    l: ScriptedLoop,
    options: ReplayOptions,
    queue: BinaryHeap<Reverse<Queued>>,
    read: u64,
    newest_ns: u64,
    next_tick_ns: Option<u64>,
    /// For job k (counted from 1), the sample count after which the live daemon handled it.
    handled_after: BTreeMap<u64, u64>,
    saw_status: bool,
    recorded_finished: u64,
    started: Option<(Instant, u64)>,
    /// The recorded second last told to `options.progress`.
    reported_second: Option<u64>,
    out: Replayed,
}

impl Replay {
    fn take(&mut self, e: Entry) {
        match e.record {
            Record::Status(_) if self.options.when_computed => {}
            Record::Status(s) => {
                self.saw_status = true;
                for job in self.recorded_finished + 1..=s.estimations_finished {
                    self.handled_after.insert(job, s.samples_total);
                }
                self.recorded_finished = self.recorded_finished.max(s.estimations_finished);
            }
            Record::Model(m) => self.out.recorded_models.push(m),
            Record::Needs(_) => {}
            Record::Can(_) | Record::Detections(_) => {
                self.newest_ns = self.newest_ns.max(e.time_ns);
                self.read += 1;
                self.queue.push(Reverse(Queued(e.time_ns, self.read, e)));
                while let Some(Reverse(q)) = self.queue.peek() {
                    if q.0.saturating_add(REORDER_NS) > self.newest_ns || self.result_place_unknown() {
                        break;
                    }
                    let Some(Reverse(q)) = self.queue.pop() else { break };
                    self.feed(q.2);
                }
            }
        }
    }

    /// An estimation is in flight and the recording has not yet said (in a status read so
    /// far) after which sample the live daemon took its result: the input is held until it
    /// does. A live daemon that fell behind its input published that status seconds after
    /// the data of the sample, later than the reorder window reads ahead.
    fn result_place_unknown(&self) -> bool {
        let s = self.l.supervisor();
        self.saw_status
            && s.estimating()
            && !self.handled_after.contains_key(&(s.faults().estimations_finished + 1))
    }

    /// Ticks up to the entry's time, then queues it in its source.
    fn feed(&mut self, e: Entry) {
        let t = e.time_ns;
        if self.out.span_ns.0 == 0 {
            self.out.span_ns.0 = t;
        }
        self.out.span_ns.1 = self.out.span_ns.1.max(t);
        let next = *self.next_tick_ns.get_or_insert(t.next_multiple_of(TICK_NS));
        if t > next + REORDER_NS {
            // A gap in the input: nothing happens in the loop meanwhile but what the data
            // drive, so the empty ticks are skipped.
            self.tick(next);
            self.next_tick_ns = Some(t.next_multiple_of(TICK_NS));
        }
        while let Some(next) = self.next_tick_ns.filter(|&n| n < t) {
            self.tick(next);
            self.next_tick_ns = Some(next + TICK_NS);
        }
        match e.record {
            Record::Can(f) => self.l.encoders_mut().push(f),
            Record::Detections(d) => self.l.detections_mut().push_received(*d, t),
            _ => {}
        }
    }

    fn tick(&mut self, t: u64) {
        if let (Some(speed), Some((wall, t0))) = (self.options.speed, self.started) {
            let due = Duration::from_secs_f64(t.saturating_sub(t0) as f64 * 1e-9 / speed);
            if let Some(rest) = due.checked_sub(wall.elapsed()) {
                std::thread::sleep(rest);
            }
        }
        let (_, t0) = *self.started.get_or_insert((Instant::now(), t));
        let second = t.saturating_sub(t0) / 1_000_000_000;
        if self.reported_second != Some(second) {
            self.reported_second = Some(second);
            let samples = self.l.supervisor().samples_total();
            self.options.progress.stage(&format!("replaying: {second} s recorded, {samples} samples"));
        }
        let (follow, handled_after, progress) =
            (self.saw_status, &self.handled_after, &self.options.progress);
        let misplaced = &mut self.out.misplaced;
        let before = self.l.supervisor().samples_total();
        let events = self
            .l
            .tick_collecting(Duration::ZERO, |s, _| collect(s, follow, handled_after, misplaced, progress));
        self.l.wait_latency(JOB_WAIT);
        let s = self.l.supervisor();
        let samples = s.samples_total();
        if samples != before {
            self.out.sample_counts.push((t, samples));
            if s.active().is_some() {
                self.out.residuals.push((t, s.recent_rms_px()));
            }
        }
        self.out.events.extend(events.into_iter().map(|event| TimedEvent { time_ns: t, samples, event }));
    }

    /// Feeds what is still queued, then lets the estimation in flight finish.
    fn finish(mut self) -> Result<Replayed, ReplayError> {
        while let Some(Reverse(q)) = self.queue.pop() {
            self.feed(q.2);
        }
        let mut t = self.next_tick_ns.unwrap_or(0);
        self.tick(t);
        if self.result_place_unknown() {
            self.out.unfinished = self.l.supervisor().estimation_in_flight().map(str::to_string);
            // The last rest is a sample all the same, as at the live daemon's shutdown.
            self.l.close_pose();
            self.l.supervisor_mut().persist_buffer()?;
        } else {
            while self.l.supervisor().estimating() {
                t += TICK_NS;
                self.l.supervisor_mut().wait_estimator(JOB_WAIT);
                self.tick(t);
            }
            self.l.drain(JOB_WAIT)?;
        }
        self.out.followed_recording = self.saw_status;
        self.out.published = self.l.sink().published.clone();
        self.out.inputs = self.l.input_counters();
        self.out.aligned = self.l.align_counters();
        self.out.samples = self.l.supervisor().samples_total();
        Ok(self.out)
    }
}

/// Takes a finished estimation where the live daemon did (after sample
/// `handled_after[job]`), or at once when the recording does not say.
fn collect(
    s: &mut Supervisor,
    follow: bool,
    handled_after: &BTreeMap<u64, u64>,
    misplaced: &mut Vec<String>,
    progress: &Progress,
) {
    if !s.estimating() {
        return;
    }
    let wait = |s: &mut Supervisor| {
        progress.stage(&format!("waiting for the estimation ({})", s.estimation_in_flight().unwrap_or("")));
        s.wait_estimator(JOB_WAIT);
    };
    if !follow {
        wait(s);
        return;
    }
    let job = s.faults().estimations_finished + 1;
    let Some(&after) = handled_after.get(&job) else { return };
    let samples = s.samples_total();
    if samples >= after {
        if samples > after {
            misplaced.push(format!("estimation {job}: handled after sample {samples}, live after {after}"));
        }
        wait(s);
    }
}

/// Why the loop on scripted inputs could not be made.
#[derive(Debug, thiserror::Error)]
pub enum LoopError {
    #[error(transparent)]
    Persist(#[from] PersistError),
    #[error(transparent)]
    Can(#[from] drivers::can::ConfigError),
}

/// The daemon's loop on scripted inputs for `config` (its decoder, validator and state
/// directory, resumed as the service resumes it): the replay's, and the simulator's.
pub fn scripted_loop(
    config: &Config,
    cameras: Vec<Camera>,
    nominal: Option<ModelFile>,
) -> Result<ScriptedLoop, LoopError> {
    scripted_loop_with(config, cameras, nominal, Parts::for_config(config)?)
}

/// [`scripted_loop`] on the given parts (a test's estimator).
pub fn scripted_loop_with(
    config: &Config,
    cameras: Vec<Camera>,
    nominal: Option<ModelFile>,
    parts: Parts,
) -> Result<ScriptedLoop, LoopError> {
    let sizes: Vec<ImageSize> =
        cameras.iter().map(|c| ImageSize { width: c.width, height: c.height }).collect();
    let n = cameras.len();
    let supervisor = Supervisor::open_with(config, cameras, nominal, parts)?;
    Ok(DaemonLoop::new(
        supervisor,
        config.alignment,
        config.can.joints.len(),
        n,
        ScriptedEncoders::new(&config.can)?,
        ScriptedDetections::new(DetectionValidator::new(&sizes, config.alignment.max_future_ns())),
        CollectingModelSink::default(),
    ))
}

/// Replays `files` (one recording, in order) through a daemon configured by `config` whose
/// state directory is `config.state_dir` (resumed as a daemon would).
pub fn replay(
    config: &Config,
    cameras: Vec<Camera>,
    nominal: Option<ModelFile>,
    files: &[PathBuf],
    options: ReplayOptions,
) -> Result<Replayed, ReplayError> {
    let l = scripted_loop(config, cameras, nominal)?;
    let mut r = Replay {
        l,
        options,
        queue: BinaryHeap::new(),
        read: 0,
        newest_ns: 0,
        next_tick_ns: None,
        handled_after: BTreeMap::new(),
        saw_status: false,
        recorded_finished: 0,
        started: None,
        reported_second: None,
        out: Replayed {
            events: Vec::new(),
            published: Vec::new(),
            recorded_models: Vec::new(),
            files: Vec::new(),
            inputs: InputCounters::default(),
            aligned: AlignCounters::default(),
            samples: 0,
            residuals: Vec::new(),
            sample_counts: Vec::new(),
            followed_recording: false,
            misplaced: Vec::new(),
            span_ns: (0, 0),
            unfinished: None,
        },
    };
    // The resumed model, if any, is published at the first tick, as in the service.
    for path in files {
        let stats = read_file(path, |e| r.take(e))?;
        r.out.files.push((path.clone(), stats));
    }
    if r.read == 0 {
        let names: Vec<String> = files.iter().map(|p| p.display().to_string()).collect();
        return Err(ReplayError::Empty(names.join(", ")));
    }
    r.finish()
}

/// The files of the recording that starts with `first`: it and its numbered successors
/// (`run.001.mcap`, …) as the recorder splits them.
pub fn recording_files(first: &Path) -> Vec<PathBuf> {
    let mut files = vec![first.to_path_buf()];
    for i in 1.. {
        let p = recording::split_path(first, i);
        if !p.exists() {
            break;
        }
        files.push(p);
    }
    files
}

impl Replayed {
    /// Each recorded model against the replayed model of the same version: `Ok` with what
    /// agreed, or the first difference (parameters compared within `rel`).
    pub fn compare_models(&self, rel: f64) -> Vec<(u64, Result<(), String>)> {
        self.recorded_models
            .iter()
            .map(|rec| {
                let version = rec["model_version"].as_u64().unwrap_or(0);
                let ours = self.published.iter().rev().find(|m| m.model_version == version);
                let result = match ours {
                    None => Err(format!("model {version} was published live but not by the replay")),
                    Some(m) => recording::json::compare(
                        rec,
                        &recording::json::model_json(m),
                        rel,
                        &["created_realtime_ns"],
                    ),
                };
                (version, result)
            })
            .collect()
    }

    /// The timeline and the summary, as `ecoselfd replay` prints them.
    pub fn report(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let t0 = self.span_ns.0;
        let secs = |t: u64| t.saturating_sub(t0) as f64 * 1e-9;
        for (path, st) in &self.files {
            let read: Vec<String> = st.messages.iter().map(|(t, n)| format!("{t} {n}")).collect();
            let _ = writeln!(s, "{}: {}", path.display(), read.join(", "));
            if st.skipped() > 0 {
                let _ = writeln!(
                    s,
                    "  skipped: {} unknown topic, {} schema mismatch{}, {} malformed{}, {} time backwards",
                    st.unknown_topic.values().sum::<u64>(),
                    st.schema_mismatch,
                    st.first_schema_mismatch.as_ref().map(|m| format!(" ({m})")).unwrap_or_default(),
                    st.malformed,
                    st.first_malformed.as_ref().map(|m| format!(" ({m})")).unwrap_or_default(),
                    st.time_backwards,
                );
            }
            if let Some(t) = &st.truncated {
                let _ = writeln!(s, "  truncated: {t}; replayed up to there");
            }
        }
        let _ = writeln!(
            s,
            "{:.3} s recorded, {} samples; estimation results {}",
            secs(self.span_ns.1),
            self.samples,
            if self.followed_recording {
                "placed where the live daemon took them (from its recorded status)"
            } else {
                "taken as soon as computed (none placed by a recorded status)"
            }
        );
        for e in &self.events {
            let what = match &e.event {
                Event::Transition { from, to, reason } => format!("{from:?} → {to:?}: {reason}"),
                Event::Activated { version } => format!("model {version} active"),
                Event::Alarm { seq, change_seq } => {
                    format!("drift alarm at sample {seq}, change from {change_seq}")
                }
                Event::CandidateRejected { reason } => format!("candidate rejected: {reason}"),
                Event::CandidateHeld { version } => format!("candidate {version} held for approval"),
                Event::EstimationFailed { reason } => format!("estimation failed: {reason}"),
                Event::EstimationPanicked { job, message } => {
                    format!("estimation panicked: {job}: {message}")
                }
                Event::PersistFailed { reason } => format!("persist failed: {reason}"),
            };
            let _ = writeln!(s, "{:>10.3} s  sample {:>6}  {what}", secs(e.time_ns), e.samples);
        }
        for m in &self.misplaced {
            let _ = writeln!(s, "not reproduced: {m}");
        }
        if let Some(job) = &self.unfinished {
            let _ = writeln!(
                s,
                "left unfinished: {job}, in flight when the recording ended (the recording does not show its result)"
            );
        }
        for (version, r) in self.compare_models(MODEL_TOLERANCE) {
            match r {
                Ok(()) => {
                    let _ = writeln!(s, "model {version}: as recorded (within {MODEL_TOLERANCE:e} relative)");
                }
                Err(e) => {
                    let _ = writeln!(s, "model {version}: differs from the recording: {e}");
                }
            }
        }
        s
    }

    /// The samples formed by recorded time `time_ns`.
    pub fn samples_by(&self, time_ns: u64) -> u64 {
        let formed = self.sample_counts.partition_point(|&(t, _)| t <= time_ns);
        formed.checked_sub(1).map_or(0, |i| self.sample_counts[i].1)
    }

    /// Whether every recorded model was reproduced and every result placed as recorded.
    pub fn reproduced(&self) -> bool {
        self.misplaced.is_empty() && self.compare_models(MODEL_TOLERANCE).iter().all(|(_, r)| r.is_ok())
    }
}

/// Relative tolerance for "the same model": the replay computes with the same code on the
/// same inputs, so only the last bits of a float may differ (a different CPU's libm).
pub const MODEL_TOLERANCE: f64 = 1e-9;
