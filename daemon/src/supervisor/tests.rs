//! The supervisor's transitions, every one, each driven with a scripted estimator (answers
//! given when the test says), a drift detector that alarms on cue and a fixed clock, on a
//! real state directory: the whole module runs in milliseconds. A write is made to fail by a
//! directory where the state directory stages the file (`.active.json.tmp`), which fails
//! even for root and before anything on disk changed.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use calib::model::Model;
use calib::pipeline::{CalibError, Calibration};
use nalgebra::DMatrix;

use super::*;
use crate::drift::DriftAlarm;
use crate::worker::Panicked;

/// Joints of the robot (the Nico arm's first four).
const JOINTS: usize = 4;
/// 2023-11-14T22:13:20Z.
const FIXED_UNIX_SECONDS: u64 = 1_700_000_000;

#[derive(Default)]
struct Script {
    pending: Option<Job>,
    answers: VecDeque<Done<Outcome>>,
    jobs: Vec<String>,
}

/// An estimator that holds each job until the test answers it.
#[derive(Clone, Default)]
struct ScriptedEstimator(Arc<Mutex<Script>>);

impl ScriptedEstimator {
    fn answer(&self, done: Done<Outcome>) {
        self.0.lock().unwrap().answers.push_back(done);
    }
    fn jobs(&self) -> Vec<String> {
        self.0.lock().unwrap().jobs.clone()
    }
}

impl Estimator for ScriptedEstimator {
    fn submit(&mut self, job: Job) -> Result<(), Job> {
        let mut s = self.0.lock().unwrap();
        if s.pending.is_some() {
            return Err(job);
        }
        s.jobs.push(job.describe());
        s.pending = Some(job);
        Ok(())
    }
    fn busy(&self) -> bool {
        self.0.lock().unwrap().pending.is_some()
    }
    fn try_result(&mut self) -> Option<Done<Outcome>> {
        let mut s = self.0.lock().unwrap();
        s.pending.as_ref()?;
        let done = s.answers.pop_front()?;
        s.pending = None;
        Some(done)
    }
    fn wait_result(&mut self, _: Duration) -> Option<Done<Outcome>> {
        self.try_result()
    }
    fn restarts(&self) -> u64 {
        0
    }
}

/// A detector that raises an alarm at the next sample when told, with the change point it
/// is told.
#[derive(Clone, Default)]
struct CuedDetector(Arc<Mutex<Option<u64>>>);

impl CuedDetector {
    fn alarm_next(&self, change_seq: u64) {
        *self.0.lock().unwrap() = Some(change_seq);
    }
}

impl DriftDetector for CuedDetector {
    fn observe(&mut self, _: u64, _: &[f64], _: f64, _: usize) -> Option<DriftAlarm> {
        let change_seq = self.0.lock().unwrap().take()?;
        Some(DriftAlarm { change_seq, why: "cued".into() })
    }
    fn restart(&mut self) {}
}

struct FixedClock;

impl Clock for FixedClock {
    fn unix_seconds(&self) -> u64 {
        FIXED_UNIX_SECONDS
    }
}

/// The robot the samples come from, `tool_mm` along the tool's x.
fn robot(tool_mm: f64) -> Model {
    let mut chain = sim::robots::nico_arm().chain;
    chain.joints.truncate(JOINTS);
    chain.tool.x = tool_mm;
    Model { chain, cameras: sim::cameras::stereo_rig() }
}

fn fit(model: Model) -> Calibration {
    let dim = model.dim();
    Calibration { model, stages: vec![], covariance: None, pinned: vec![false; dim] }
}

fn fitted(model: Model) -> Done<Outcome> {
    Ok(Outcome { result: Ok(fit(model)), seconds: 0.01 })
}

fn failed() -> Done<Outcome> {
    Ok(Outcome { result: Err(CalibError::NoPoints("scripted".into())), seconds: 0.01 })
}

fn panicked() -> Done<Outcome> {
    Err(Panicked("scripted panic".into()))
}

/// A supervisor on a state directory, with its scripted parts.
struct Bench {
    sup: Supervisor,
    estimator: ScriptedEstimator,
    detector: CuedDetector,
    dir: PathBuf,
    calibration: &'static str,
    time_ns: u64,
    poses: usize,
}

/// Arcs of 3 samples and 4 refinement samples for model 1.
const FEW: &str = "arc_samples = 3\nrandom_samples = 4";

impl Bench {
    /// The `[calibration]` table's lines `calibration`; adaptation on 4 samples and 2 held
    /// out; candidates held for approval if `approval`.
    fn new(tag: &str, calibration: &'static str, approval: bool) -> Bench {
        let dir = std::env::temp_dir().join(format!("ecoself-supervisor-{}-{tag}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        Bench::open(dir, calibration, approval, 0)
    }

    fn open(dir: PathBuf, calibration: &'static str, approval: bool, time_ns: u64) -> Bench {
        let estimator = ScriptedEstimator::default();
        let detector = CuedDetector::default();
        let parts = Parts {
            estimator: Box::new(estimator.clone()),
            detector: Box::new(detector.clone()),
            clock: Box::new(FixedClock),
        };
        let config = config(&dir, calibration, approval);
        let sup = Supervisor::open_with(&config, sim::cameras::stereo_rig(), None, parts).unwrap();
        Bench { sup, estimator, detector, dir, calibration, time_ns, poses: 0 }
    }

    /// The same state directory opened by a new supervisor (a restart), with candidates
    /// held for approval if `approval`.
    fn restart(mut self, approval: bool) -> Bench {
        let dir = std::mem::take(&mut self.dir);
        let (calibration, time_ns) = (self.calibration, self.time_ns);
        drop(self);
        Bench::open(dir, calibration, approval, time_ns)
    }

    fn sample(&mut self, model: &Model, q: Vec<f64>) {
        self.time_ns += 10_000_000;
        let pixels = model.predict_pixels(&q);
        self.sup.on_sample(Aligned {
            time_ns: self.time_ns,
            q,
            pixels,
            approach: Vec::new(),
            pixel_sigma: Vec::new(),
        });
    }

    /// `n` poses of `model`, each seen by both cameras.
    fn poses(&mut self, model: &Model, n: usize) {
        for _ in 0..n {
            let q = loop {
                self.poses += 1;
                let k = self.poses as f64;
                let q: Vec<f64> = (0..JOINTS).map(|j| 0.4 * (1.7 * k + 2.3 * j as f64).sin()).collect();
                if model.predict_pixels(&q).iter().all(Option::is_some) {
                    break q;
                }
            };
            self.sample(model, q);
        }
    }

    /// Home, then each joint's arc: what a first calibration needs besides refinement poses.
    fn home_and_arcs(&mut self, model: &Model) {
        self.sample(model, vec![0.0; JOINTS]);
        for j in 0..JOINTS {
            for step in 1..=3 {
                let mut q = vec![0.0; JOINTS];
                q[j] = 0.1 * step as f64;
                self.sample(model, q);
            }
        }
    }

    /// Answers the job in flight and lets the supervisor handle it.
    fn answer(&mut self, done: Done<Outcome>) {
        assert!(self.sup.estimating(), "no job in flight to answer");
        self.estimator.answer(done);
        self.sup.poll_estimator();
    }

    /// Collecting to model 1 of `model`.
    fn calibrated(&mut self, model: &Model) {
        self.home_and_arcs(model);
        self.poses(model, 4);
        self.answer(fitted(model.clone()));
        assert_eq!(self.sup.state(), State::Calibrated);
    }

    /// From monitoring: an alarm with the change at the next sample, then enough samples
    /// of `changed` for a candidate (4 to train, 2 held out).
    fn alarm_and_adapt(&mut self, changed: &Model) {
        let change = self.sup.buffer().next_seq();
        self.detector.alarm_next(change);
        self.poses(changed, 1);
        assert_eq!(self.sup.state(), State::Drift);
        self.poses(changed, 5);
        assert_eq!(self.sup.state(), State::Adapting);
        assert!(self.sup.estimating());
    }

    /// Model 1 of `a`, monitored for 5 samples, then an alarm and samples of `changed`:
    /// adapting.
    fn adapting(&mut self, a: &Model, changed: &Model) {
        self.calibrated(a);
        self.poses(a, 5);
        self.alarm_and_adapt(changed);
    }

    /// The transitions reported since the last call, as (from, to).
    fn transitions(&mut self) -> Vec<(State, State)> {
        self.sup
            .take_events()
            .into_iter()
            .filter_map(|e| match e {
                Event::Transition { from, to, .. } => Some((from, to)),
                _ => None,
            })
            .collect()
    }

    /// The transitions' reasons since the last call (which also takes the transitions).
    fn take_reasons(&mut self) -> Vec<String> {
        self.sup
            .take_events()
            .into_iter()
            .filter_map(|e| match e {
                Event::Transition { reason, .. } => Some(reason),
                _ => None,
            })
            .collect()
    }

    fn versions(&self) -> [u64; 3] {
        let s = &self.sup;
        [s.active(), s.previous(), s.candidate()].map(|m| m.map_or(0, |m| m.version))
    }

    fn on_disk(&self) -> [u64; 3] {
        let l = StateDir::open(&self.dir).unwrap().load();
        [l.active, l.previous, l.candidate].map(|m| m.map_or(0, |m| m.version))
    }

    /// Makes every write of `file` fail until [`Bench::unblock`].
    fn block(&self, file: &str) {
        std::fs::create_dir_all(staging(&self.dir, file)).unwrap();
    }

    fn unblock(&self, file: &str) {
        std::fs::remove_dir_all(staging(&self.dir, file)).unwrap();
    }
}

impl Drop for Bench {
    fn drop(&mut self) {
        if !self.dir.as_os_str().is_empty() {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

fn staging(dir: &Path, file: &str) -> PathBuf {
    dir.join(format!(".{file}.tmp"))
}

fn config(dir: &Path, calibration: &str, approval: bool) -> Config {
    let joints: String =
        (1..=JOINTS).map(|n| format!("[[can.joints]]\nprotocol = \"odrive\"\nnode_id = {n}\n")).collect();
    let text = format!(
        "state_dir = {dir:?}\ncameras_file = \"unused.json\"\n\
         [calibration]\n{calibration}\n\
         [promotion]\ntrain_samples = 4\nholdout_samples = 2\nrequire_approval = {approval}\n\
         [can]\ninterface = \"vcan0\"\n{joints}"
    );
    Config::parse(&text, Path::new("test.toml")).unwrap()
}

#[test]
fn the_first_sample_starts_collecting_and_a_fit_makes_model_1() {
    let a = robot(20.0);
    let mut b = Bench::new("first", FEW, false);
    assert_eq!(b.sup.state(), State::Uninitialised);
    b.home_and_arcs(&a);
    assert_eq!(b.transitions(), [(State::Uninitialised, State::Collecting)]);
    b.poses(&a, 3);
    assert!(!b.sup.estimating(), "one refinement pose short: no fit yet");
    b.poses(&a, 1);
    assert_eq!(b.estimator.jobs(), ["calibrate on 17 samples"]);
    b.answer(fitted(a.clone()));
    assert_eq!(b.transitions(), [(State::Collecting, State::Calibrated)]);
    assert_eq!((b.versions(), b.on_disk()), ([1, 0, 0], [1, 0, 0]));
    assert_eq!(b.sup.active().unwrap().fitted.map(|f| f.count), Some(17));
    b.poses(&a, 1);
    assert_eq!(b.transitions(), [(State::Calibrated, State::Monitoring)]);
    assert!(b.sup.recent_rms_px() < 1e-9, "the samples fit the model exactly");
}

#[test]
fn a_failed_or_panicked_first_fit_keeps_collecting_and_retries_later() {
    let a = robot(20.0);
    let mut b = Bench::new("first-fails", FEW, false);
    b.home_and_arcs(&a);
    b.poses(&a, 4);
    b.answer(failed());
    assert_eq!(b.sup.state(), State::Collecting);
    b.poses(&a, CALIBRATION_RETRY_SAMPLES as usize - 1);
    assert!(!b.sup.estimating(), "no retry before {CALIBRATION_RETRY_SAMPLES} more samples");
    b.poses(&a, 1);
    b.answer(panicked());
    assert_eq!(b.sup.state(), State::Collecting);
    let f = b.sup.faults();
    assert_eq!((f.estimation_failures, f.estimation_panics, f.estimations_finished), (2, 1, 2));
    let events = b.sup.take_events();
    assert!(events
        .iter()
        .any(|e| matches!(e, Event::EstimationPanicked { job, .. } if job == "calibrate on 37 samples")));
    b.poses(&a, CALIBRATION_RETRY_SAMPLES as usize);
    b.answer(fitted(a));
    assert_eq!(b.sup.state(), State::Calibrated);
}

#[test]
fn model_1_that_cannot_be_written_is_not_active_and_is_fitted_again() {
    let a = robot(20.0);
    let mut b = Bench::new("first-unwritable", FEW, false);
    b.block("active.json");
    b.home_and_arcs(&a);
    b.poses(&a, 4);
    b.answer(fitted(a.clone()));
    assert_eq!(b.sup.state(), State::Collecting);
    assert_eq!((b.versions(), b.on_disk()), ([0, 0, 0], [0, 0, 0]));
    assert_eq!(b.sup.faults().persist_failures, 1);
    b.unblock("active.json");
    b.poses(&a, CALIBRATION_RETRY_SAMPLES as usize);
    b.answer(fitted(a));
    assert_eq!((b.sup.state(), b.versions(), b.on_disk()), (State::Calibrated, [1, 0, 0], [1, 0, 0]));
}

#[test]
fn the_needs_count_the_pose_the_arm_holds_so_a_controller_is_sent_on_from_it() {
    let a = robot(20.0);
    let mut b = Bench::new("seeing", "arc_samples = 3\nrandom_samples = 50\ntarget_sigma_px = 1.0", false);
    // Home: the needs seeing it ask for the first arc, as they do once it is a sample.
    let home = vec![0.0; JOINTS];
    assert!(b.sup.needs().home);
    let seeing_home = b.sup.next_pose_seeing(Some(&home));
    b.sample(&a, home);
    assert_eq!(seeing_home, b.sup.next_pose());
    // On an arc: each pose held is counted, so the next is another of the arc's targets.
    for _ in 0..JOINTS * 3 {
        let Pose::Arc { q, .. } = b.sup.next_pose() else { panic!("an arc wanted: {:?}", b.sup.needs()) };
        let (needs, next) = (b.sup.needs_seeing(Some(&q)), b.sup.next_pose_seeing(Some(&q)));
        assert_ne!(next, Pose::Arc { joint: next_joint(&next), q: q.clone() }, "sent back to {q:?}");
        b.sample(&a, q);
        assert_eq!((needs, next), (b.sup.needs(), b.sup.next_pose()));
    }
    // Proposals: the provisional fit, sure of itself, proposes; held, a proposal is counted.
    let mut c = fit(a.clone());
    c.covariance = Some(DMatrix::identity(a.dim(), a.dim()) * 1e-6);
    b.answer(Ok(Outcome { result: Ok(c), seconds: 0.01 }));
    for _ in 0..3 {
        let Pose::Proposed { q } = b.sup.next_pose() else { panic!("a proposal wanted") };
        let next = b.sup.next_pose_seeing(Some(&q));
        assert_ne!(next, Pose::Proposed { q: q.clone() }, "sent back to the pose it holds");
        b.sample(&a, q);
        assert_eq!(next, b.sup.next_pose());
    }
}

/// The joint of an arc pose (0 for any other).
fn next_joint(p: &Pose) -> usize {
    match p {
        Pose::Arc { joint, .. } => *joint,
        _ => 0,
    }
}

#[test]
fn a_provisional_fit_becomes_model_1_only_when_its_predicted_sigma_meets_the_target() {
    let a = robot(20.0);
    let mut b =
        Bench::new("provisional", "arc_samples = 3\nrandom_samples = 50\ntarget_sigma_px = 1.0", false);
    b.home_and_arcs(&a);
    assert_eq!(b.estimator.jobs(), ["calibrate on 13 samples"], "a provisional fit once the arcs are in");
    // No covariance: the predicted σ is unknown, so not good enough; the fit proposes poses.
    b.answer(fitted(a.clone()));
    assert_eq!(b.sup.state(), State::Collecting);
    b.poses(&a, REFIT_SAMPLES as usize - 1);
    assert!(!b.sup.estimating(), "the next provisional fit is {REFIT_SAMPLES} samples later");
    b.poses(&a, 1);
    let sure = |m: &Model| {
        let mut c = fit(m.clone());
        c.covariance = Some(DMatrix::identity(m.dim(), m.dim()) * 1e-14);
        Ok(Outcome { result: Ok(c), seconds: 0.01 })
    };
    // Sure of itself, but its predictions moved from the last fit's by more than the target
    // (the tool point 5 mm off): that σ is not to be believed yet.
    let moved = robot(25.0);
    b.answer(sure(&moved));
    assert_eq!(b.sup.state(), State::Collecting, "5 mm from the last fit");
    b.poses(&a, REFIT_SAMPLES as usize);
    b.answer(sure(&moved));
    assert_eq!(b.sup.state(), State::Calibrated, "predicted σ far below the target, and the fit stable");
    assert_eq!(b.versions(), [1, 0, 0]);
}

#[test]
fn an_alarm_adapts_and_a_candidate_that_passes_the_gate_is_promoted() {
    let (a, t) = (robot(20.0), robot(60.0));
    let mut b = Bench::new("promote", FEW, false);
    b.calibrated(&a);
    b.poses(&a, 10);
    b.transitions();
    let change = b.sup.buffer().next_seq();
    b.alarm_and_adapt(&t);
    assert_eq!(b.sup.alarms().count, 1);
    assert_eq!(
        b.transitions(),
        [(State::Monitoring, State::Drift), (State::Drift, State::Adapting)],
        "samples of the changed robot"
    );
    assert_eq!(b.estimator.jobs().last().unwrap(), "adapt on 4 samples");
    b.answer(fitted(t.clone()));
    assert_eq!(b.transitions(), [(State::Adapting, State::Promoted)]);
    assert_eq!((b.versions(), b.on_disk()), ([2, 1, 0], [2, 1, 0]));
    assert_eq!(b.sup.buffer().entries()[0].seq, change, "the samples before the change are forgotten");
    b.poses(&t, 1);
    assert_eq!(b.transitions(), [(State::Promoted, State::Monitoring)]);
}

#[test]
fn rejected_candidates_return_to_drift_and_the_third_gives_the_alarm_up() {
    let (a, t, worse) = (robot(20.0), robot(60.0), robot(120.0));
    let mut b = Bench::new("reject", FEW, false);
    b.adapting(&a, &t);
    b.transitions();
    // A candidate worse than the active model on the held-out samples.
    b.answer(fitted(worse));
    assert_eq!(b.transitions(), [(State::Adapting, State::Drift)]);
    // The next attempt needs two more held-out samples; its estimation fails.
    b.poses(&t, 1);
    assert_eq!(b.sup.state(), State::Drift);
    b.poses(&t, 1);
    b.answer(failed());
    assert_eq!(b.transitions(), [(State::Drift, State::Adapting), (State::Adapting, State::Drift)]);
    b.poses(&t, 2);
    b.answer(panicked());
    assert_eq!(
        b.transitions(),
        [(State::Drift, State::Adapting), (State::Adapting, State::Monitoring)],
        "given up after {MAX_ATTEMPTS}"
    );
    assert_eq!(b.estimator.jobs()[1..], ["adapt on 4 samples", "adapt on 6 samples", "adapt on 8 samples"]);
    assert_eq!((b.versions(), b.on_disk()), ([1, 0, 0], [1, 0, 0]));
    assert_eq!(b.sup.faults().estimation_panics, 1);
}

#[test]
fn a_candidate_short_of_the_accuracy_before_the_change_is_promoted_only_when_far_better() {
    let (a, t) = (robot(20.0), robot(60.0));
    let mut b = Bench::new("far-better", FEW, false);
    b.adapting(&a, &t);
    let holdout: Vec<Sample> =
        b.sup.buffer().entries().iter().rev().take(2).map(|e| e.sample.clone()).collect();
    let px = |m: &Model| median_pixel_error(m, &holdout);
    // Each candidate a tool between the two robots'; the active model (a) is far off t.
    let (short, far) = (robot(40.0), robot(56.0));
    let bound = 3.0 * b.sup.cx.config.calibration.pixel_sigma_px;
    // Both short of 3× the accuracy before the change (0 px: noise-free samples, so the
    // pixel σ); one 2× better than the active model, the other 10×.
    let (pa, ps, pf) = (px(&a), px(&short), px(&far));
    assert!(
        ps > bound && pf > bound && FAR_BETTER * ps > pa && FAR_BETTER * pf < pa,
        "{pa} {ps} {pf} {bound}"
    );
    b.take_reasons();
    b.answer(fitted(short));
    let reasons = b.take_reasons();
    assert!(
        reasons.iter().any(|r| r.contains("does not regain the accuracy before the change")),
        "{reasons:?}"
    );
    assert_eq!(b.versions(), [1, 0, 0]);
    b.poses(&t, 2);
    b.answer(fitted(far));
    let reasons = b.take_reasons();
    assert_eq!(b.sup.state(), State::Promoted, "{reasons:?}");
    assert!(reasons.iter().any(|r| r.contains("short of the accuracy before the change")), "{reasons:?}");
    assert_eq!((b.versions(), b.on_disk()), ([2, 1, 0], [2, 1, 0]));
}

#[test]
fn a_candidate_that_cannot_be_written_is_rejected_and_nothing_changes() {
    let (a, t) = (robot(20.0), robot(60.0));
    let mut b = Bench::new("candidate-unwritable", FEW, false);
    b.adapting(&a, &t);
    b.block("active.json");
    b.transitions();
    b.answer(fitted(t.clone()));
    assert_eq!(b.transitions(), [(State::Adapting, State::Drift)]);
    assert_eq!((b.versions(), b.on_disk()), ([1, 0, 0], [1, 0, 0]));
    assert_eq!(b.sup.faults().persist_failures, 1);
    b.unblock("active.json");
    b.poses(&t, 2);
    b.answer(fitted(t));
    assert_eq!((b.sup.state(), b.versions()), (State::Promoted, [2, 1, 0]));
}

#[test]
fn a_held_candidate_waits_ignoring_samples_and_approve_checks_the_version_and_the_disk() {
    let (a, t) = (robot(20.0), robot(60.0));
    let mut b = Bench::new("approve", FEW, true);
    b.adapting(&a, &t);
    b.transitions();
    b.answer(fitted(t.clone()));
    assert_eq!(b.sup.state(), State::Adapting);
    assert!(b.transitions().is_empty(), "held: still adapting");
    assert_eq!((b.versions(), b.on_disk()), ([1, 0, 2], [1, 0, 2]));
    let seq = b.sup.buffer().next_seq();
    b.poses(&t, 30);
    assert!(!b.sup.estimating() && b.sup.state() == State::Adapting, "samples wait with the candidate");
    assert_eq!(b.sup.buffer().next_seq(), seq + 30, "but are buffered");
    assert!(matches!(b.sup.approve(7), Err(CommandError::VersionMismatch { expected: 7, found: 2, .. })));
    b.block("active.json");
    assert!(matches!(b.sup.approve(2), Err(CommandError::Persist(_))));
    assert_eq!((b.sup.state(), b.versions(), b.on_disk()), (State::Adapting, [1, 0, 2], [1, 0, 2]));
    b.unblock("active.json");
    assert_eq!(b.sup.approve(2).unwrap(), 2);
    assert_eq!(b.transitions(), [(State::Adapting, State::Promoted)]);
    assert_eq!((b.versions(), b.on_disk()), ([2, 1, 0], [2, 1, 0]));
    assert!(matches!(b.sup.approve(0), Err(CommandError::NoCandidate)));
}

#[test]
fn rollback_restores_the_previous_model_as_a_new_version_and_only_once_it_is_written() {
    let (a, t) = (robot(20.0), robot(60.0));
    let mut b = Bench::new("rollback", FEW, false);
    b.calibrated(&a);
    assert!(matches!(b.sup.rollback(0), Err(CommandError::NoPrevious)));
    b.poses(&a, 5);
    b.alarm_and_adapt(&t);
    b.answer(fitted(t.clone()));
    b.transitions();
    assert!(matches!(b.sup.rollback(1), Err(CommandError::VersionMismatch { expected: 1, found: 2, .. })));
    b.block("active.json");
    assert!(matches!(b.sup.rollback(2), Err(CommandError::Persist(_))));
    assert_eq!((b.sup.state(), b.versions(), b.on_disk()), (State::Promoted, [2, 1, 0], [2, 1, 0]));
    b.unblock("active.json");
    assert_eq!(b.sup.rollback(2).unwrap(), 3);
    assert_eq!(b.transitions(), [(State::Promoted, State::Monitoring)]);
    assert_eq!((b.versions(), b.on_disk()), ([3, 2, 0], [3, 2, 0]));
    assert_eq!(b.sup.active().unwrap().calibration.model.chain.tool.x, 20.0, "model 1 again");
}

/// `model` with compliance under known masses (the Nico arm's servo-class sag).
fn sagging(mut model: Model) -> Model {
    let chain = &mut model.chain;
    chain.compliance = vec![0.02; JOINTS];
    chain.loads = Some(calib::kinematics::Loads {
        link_masses: vec![0.05, 0.2, 0.05, 0.15],
        tool_mass: 0.0,
        down: nalgebra::Vector3::y(),
    });
    model
}

#[test]
fn a_tool_mass_makes_the_active_model_bend_under_it_as_a_new_version_once_written() {
    let (a, t) = (sagging(robot(20.0)), robot(60.0));
    let mut b = Bench::new("tool-mass", FEW, false);
    assert!(matches!(b.sup.set_tool_mass(0, 0.4, 0), Err(ToolError::NoModel)));
    b.calibrated(&a);
    b.transitions();
    assert!(matches!(
        b.sup.set_tool_mass(2, 0.4, 0),
        Err(ToolError::VersionMismatch { expected: 2, found: 1 })
    ));
    b.block("active.json");
    assert!(matches!(b.sup.set_tool_mass(1, 0.4, 0), Err(ToolError::Persist(_))));
    assert_eq!((b.versions(), b.on_disk()), ([1, 0, 0], [1, 0, 0]), "nothing changed");
    b.unblock("active.json");
    let q = [0.3, -0.4, 0.5, 0.2];
    let before = b.sup.active().unwrap().calibration.model.predict_point(&q);
    assert_eq!(b.sup.set_tool_mass(1, 0.4, 0).unwrap(), 2);
    assert_eq!(b.transitions(), [(State::Calibrated, State::Monitoring)]);
    assert_eq!((b.versions(), b.on_disk()), ([2, 1, 0], [2, 1, 0]));
    let weighed = &b.sup.active().unwrap().calibration.model;
    assert_eq!(weighed.chain.loads.as_ref().unwrap().tool_mass, 0.4);
    let sag = (weighed.predict_point(&q) - before).norm();
    assert!(sag > 0.5, "the tool's weight bends the arm: {sag} mm");
    let on_disk = StateDir::open(&b.dir).unwrap().load().active.unwrap();
    assert_eq!(on_disk.calibration.model.chain.loads.unwrap().tool_mass, 0.4, "active.json");
    // While adapting to a change the mass is taken and the adaptation dropped; a model that
    // learnt no compliance does not take one.
    b.poses(&a, 5);
    b.alarm_and_adapt(&t);
    b.transitions();
    assert_eq!(b.sup.set_tool_mass(0, 0.0, 0).unwrap(), 3);
    assert_eq!(b.transitions(), [(State::Adapting, State::Monitoring)]);
    b.answer(fitted(t.clone()));
    assert_eq!(
        (b.sup.state(), b.versions()),
        (State::Monitoring, [3, 2, 0]),
        "the late candidate is dropped"
    );
    // A candidate held for approval (adapted without the mass) goes with it.
    let mut held = Bench::new("tool-mass-held", FEW, true);
    held.adapting(&a, &t);
    held.answer(fitted(t.clone()));
    assert_eq!((held.sup.state(), held.versions()), (State::Adapting, [1, 0, 2]), "a candidate waits");
    assert_eq!(held.sup.set_tool_mass(0, 0.4, 0).unwrap(), 3);
    assert_eq!((held.versions(), held.on_disk()), ([3, 1, 0], [3, 1, 0]), "the candidate dropped");
    let mut stiff = Bench::new("tool-mass-stiff", FEW, false);
    stiff.calibrated(&robot(20.0));
    assert!(matches!(stiff.sup.set_tool_mass(0, 0.4, 0), Err(ToolError::NoCompliance)));
}

#[test]
fn a_rollback_while_adapting_drops_the_candidate_that_arrives_after() {
    let (a, t) = (robot(20.0), robot(60.0));
    let mut b = Bench::new("rollback-adapting", FEW, false);
    b.adapting(&a, &t);
    b.answer(fitted(t.clone()));
    b.poses(&t, 3);
    b.alarm_and_adapt(&a);
    b.transitions();
    assert_eq!(b.sup.rollback(0).unwrap(), 3);
    assert_eq!(b.transitions(), [(State::Adapting, State::Monitoring)]);
    b.answer(fitted(a));
    assert_eq!(
        (b.sup.state(), b.versions()),
        (State::Monitoring, [3, 2, 0]),
        "the late candidate is dropped"
    );
    assert!(!b.sup.estimating());
}

#[test]
fn a_restart_resumes_every_state_from_the_state_directory() {
    let (a, t) = (robot(20.0), robot(60.0));
    let mut b = Bench::new("restart", FEW, true);
    b = b.restart(true);
    assert_eq!((b.sup.state(), b.transitions()), (State::Uninitialised, vec![]));
    b.home_and_arcs(&a);
    b.sup.persist_buffer().unwrap();
    b = b.restart(true);
    assert_eq!(b.transitions(), [(State::Uninitialised, State::Collecting)], "resumed buffered samples");
    assert_eq!(b.sup.buffer().len(), 13);
    b.poses(&a, 4);
    b.answer(fitted(a.clone()));
    b = b.restart(true);
    assert_eq!(b.transitions(), [(State::Uninitialised, State::Monitoring)], "resumed model 1");
    b.poses(&a, 5);
    b.alarm_and_adapt(&t);
    b.answer(fitted(t.clone()));
    b = b.restart(true);
    assert_eq!(b.transitions(), [(State::Uninitialised, State::Adapting)], "a candidate waits");
    assert_eq!(b.versions(), [1, 0, 2]);
    // With approval off now, the held candidate is promoted at start.
    b = b.restart(false);
    assert_eq!(
        b.transitions(),
        [(State::Uninitialised, State::Promoted), (State::Promoted, State::Monitoring)]
    );
    assert_eq!((b.versions(), b.on_disk()), ([2, 1, 0], [2, 1, 0]));
}

#[test]
fn a_candidate_whose_active_model_was_refused_can_still_be_approved() {
    let (a, t) = (robot(20.0), robot(60.0));
    let mut b = Bench::new("approve-no-active", FEW, true);
    b.adapting(&a, &t);
    b.answer(fitted(t));
    let dir = b.dir.clone();
    std::fs::write(dir.join("active.json"), "{ not a model").unwrap();
    b = b.restart(true);
    assert_eq!(b.sup.state(), State::Uninitialised);
    assert_eq!(b.sup.refused().len(), 1);
    assert!(b.sup.refused()[0].path.ends_with("active.json.refused-20231114T221320Z"));
    assert_eq!(b.sup.approve(2).unwrap(), 2);
    assert_eq!(b.transitions(), [(State::Uninitialised, State::Promoted)]);
    assert_eq!((b.versions(), b.on_disk()), ([2, 0, 0], [2, 0, 0]));
}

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
