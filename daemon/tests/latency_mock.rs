//! Camera-to-encoder latency estimation end to end on the mock drivers, in virtual time: the
//! simulated Nico arm (ODrive frames at 1 kHz, stereo at 60 Hz) whose cameras stamp every
//! frame 30 ms after the true capture instant, a daemon configured with latency 0.

mod common;

use calib::latency::LatencyError;
use calib::pipeline::Calibration;
use common::{config_in, grip_scenario, rig, temp_state, MS, START_NS};
use daemon::persist::{Slot, StateDir};
use daemon::simulate::{mock_loop, MockLoop, Pace, Player};
use daemon::supervisor::Event;
use sim::imperfections::{Imperfections, StampErrors};
use sim::publish::{RobotScenario, Timing};

/// A formed sample with its capture time.
struct Sample {
    time_ns: u64,
    q: Vec<f64>,
    pixels: Vec<Option<nalgebra::Point2<f64>>>,
}

const LATE_NS: i64 = 30 * MS as i64;

/// What one run of the CPA + random protocol left behind.
struct Run {
    latency_ns: i64,
    estimate: Option<calib::latency::LatencyEstimate>,
    /// The latency used at the middle of the run.
    latency_at_mid_ns: i64,
    /// Per detection of the samples formed in the second half: pixel error against the true
    /// arm and cameras, sorted.
    errors_px: Vec<f64>,
}

impl Run {
    fn p95(&self) -> f64 {
        self.errors_px[self.errors_px.len() * 95 / 100]
    }
}

fn run(tag: &str, estimate_latency: bool) -> Run {
    let (scenario, cameras, _) = grip_scenario(21, 0);
    let scenario = scenario.with_stamp_offset(LATE_NS);
    let extra =
        format!("[alignment]\nestimate_latency = {estimate_latency}\n[calibration]\narc_samples = 10");
    let config = config_in(&temp_state(tag), &extra);
    let mut l = mock_loop(&config, cameras).unwrap();
    let mut p = Player::new(&config, START_NS, Pace::Virtual).unwrap();
    let mut formed: Vec<(u64, Sample)> = Vec::new();
    let mut collect = |l: &MockLoop, _: &[Event]| {
        let last = formed.last().map_or(0, |(seq, _)| seq + 1);
        for e in l.supervisor().buffer().entries().iter().filter(|e| e.seq >= last) {
            formed.push((
                e.seq,
                Sample { time_ns: e.time_ns, q: e.sample.q.clone(), pixels: e.sample.pixels.clone() },
            ));
        }
    };
    let mid = (START_NS + scenario.end_ns()) / 2;
    p.play(&mut l, &scenario, START_NS, mid, None, &mut collect);
    let latency_at_mid_ns = l.camera_latency_ns();
    println!("{tag}: at mid {latency_at_mid_ns} ns, {:?}", l.latency_estimate());
    p.play(&mut l, &scenario, mid, scenario.end_ns(), None, &mut collect);
    assert!(l.supervisor().active().is_some(), "calibrated");
    let st = l.status(0);
    assert_eq!(st.camera_latency_ns, l.camera_latency_ns(), "published");
    let sigma = l.latency_estimate().map(|e| e.sigma_ns);
    assert_eq!(sigma.is_none(), st.camera_latency_sigma_ns.is_nan(), "σ NaN when configured");
    assert!(sigma.is_none_or(|s| s == st.camera_latency_sigma_ns));
    let truth = rig();
    let mut errors_px: Vec<f64> = formed
        .iter()
        .filter(|(_, s)| s.time_ns >= mid)
        .flat_map(|(_, s)| {
            let x = truth.robot.chain.end_effector(&s.q);
            truth
                .cameras
                .iter()
                .zip(&s.pixels)
                .filter_map(move |(c, o)| Some((c.project(&x)? - (*o)?).norm()))
        })
        .collect();
    errors_px.sort_by(f64::total_cmp);
    if let Some(t) = l.latency() {
        let (frames, readings) = t.kept();
        println!("{tag}: kept {frames} frames with {readings} readings ({} kB)", readings * 16 / 1000);
        assert!(frames <= config.alignment.latency_observations);
    }
    // A rest is one sample (`daemon::poses`), also while the aligner holds the frames for
    // an unsettled latency and lets them go a few at a time: at most a few rests split (an
    // arm still settling after `poses::SETTLE_NS`).
    let poses = scenario.poses_seen(formed.iter().map(|(_, s)| s.time_ns)).len();
    println!("{tag}: {} samples of {poses} poses", formed.len());
    assert!(formed.len() as f64 <= 1.05 * poses as f64 + 2.0, "{} samples of {poses} poses", formed.len());
    let alarms = p.events.iter().filter(|(_, e)| matches!(e, Event::Alarm { .. })).count();
    let r = Run {
        latency_ns: l.camera_latency_ns(),
        estimate: l.latency_estimate(),
        latency_at_mid_ns,
        errors_px,
    };
    println!(
        "{tag}: latency {} ns, estimate {:?}; second half: {} detections, p95 error {:.2} px, max {:.1} px; \
         recent RMS against the active model {:.2} px, {alarms} alarms, {:?}",
        r.latency_ns,
        r.estimate,
        r.errors_px.len(),
        r.p95(),
        r.errors_px.last().unwrap(),
        l.supervisor().recent_rms_px(),
        l.align_counters()
    );
    std::fs::remove_dir_all(&config.state_dir).unwrap();
    r
}

#[test]
fn a_30_ms_stamp_error_is_estimated_and_then_samples_near_motion_are_consistent() {
    let fixed = run("latency-fixed", false);
    let est = run("latency-estimated", true);
    assert_eq!(fixed.latency_ns, 0, "without estimation the configured latency stays");
    assert!(fixed.estimate.is_none());
    let e = est.estimate.expect("a latency estimate");
    assert_eq!(est.latency_ns, e.latency_ns, "the aligner uses the estimate");
    let at_mid = (est.latency_at_mid_ns - LATE_NS).abs();
    assert!(at_mid < MS as i64, "estimated in the first half: {} ns", est.latency_at_mid_ns);
    // 1 ms: at this arm's fastest moves a pixel moves ~10 px/ms, so an error of 1 ms would
    // still leave visibly inconsistent samples. The reported σ is far smaller (µs) and also
    // asserted on: 3σ, but at least 0.1 ms, since σ rests on the model's error being
    // uncorrelated beyond 100 ms blocks (`calib::latency`), which a first model need not be.
    let err = (e.latency_ns - LATE_NS).abs() as f64;
    assert!(err < 1.0 * MS as f64 && err < 3.0 * e.sigma_ns.max(0.1 * MS as f64), "{e:?}");
    assert!(e.sigma_ns < 0.5 * MS as f64, "{e:?}");
    // The samples: with 0.5 px noise and 1 % outliers the 95th percentile of the pixel error
    // against the truth is ~1.2 px; a 30 ms stamp error pairs the last frames of each move
    // with the pose the arm is about to reach.
    assert!(est.p95() < 2.0, "{:.2} px", est.p95());
    assert!(fixed.p95() > 2.0 * est.p95(), "{:.2} vs {:.2} px", fixed.p95(), est.p95());
}

#[test]
fn an_arm_too_slow_for_the_latency_to_show_leaves_it_as_configured() {
    let rig = rig();
    let dir = temp_state("latency-slow");
    let truth = calib::model::Model { chain: rig.robot.chain.clone(), cameras: rig.cameras.clone() };
    let pinned = vec![false; truth.dim()];
    let cal = Calibration { model: truth, stages: Vec::new(), covariance: None, pinned };
    StateDir::open(&dir).unwrap().write_model(Slot::Active, &cal, 1, 0).unwrap();
    // Joints creeping 3 mrad back and forth over 600 ms: faster than the (lowered) speed
    // limit, so the frames are kept as moving, but the end-effector moves at about a pixel
    // per second, far too slowly for a 30 ms stamp error to show against 0.5 px noise.
    let home = rig.robot.readings(&rig.robot.home_angles());
    let away: Vec<f64> = home.iter().map(|q| q + 0.003).collect();
    let poses = (0..40).map(|k| if k % 2 == 0 { home.clone() } else { away.clone() }).collect();
    let timing = Timing { rest_ns: 60 * MS, move_ns: 600 * MS };
    let scenario = RobotScenario::new(&rig, poses, timing, START_NS, 5).with_stamp_offset(LATE_NS);
    let extra = "[alignment]\nestimate_latency = true\nmax_joint_speed_rad_s = 0.001";
    let config = config_in(&dir, extra);
    let mut l = mock_loop(&config, rig.cameras.clone()).unwrap();
    let mut p = Player::new(&config, START_NS, Pace::Virtual).unwrap();
    p.play(&mut l, &scenario, START_NS, scenario.end_ns(), None, |_, _| {});
    let t = l.latency().expect("estimation configured");
    let (why, refusals) = t.refused();
    println!("refused {refusals}×: {why:?}; {:?}", l.align_counters());
    assert!(l.align_counters().too_fast > 500, "the frames were taken as moving: {:?}", l.align_counters());
    assert!(refusals >= 2, "estimated and refused more than once");
    assert!(matches!(why, Some(LatencyError::NotObservable { .. })), "{why:?}");
    assert!(l.latency_estimate().is_none());
    assert_eq!(l.camera_latency_ns(), 0);
    assert_eq!(l.io_errors, 0);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Model 1 and the latency estimates of one run of the grip protocol (no grip) with the
/// cameras stamping `late_ns` late.
struct Seeded {
    model1: calib::model::Model,
    /// The samples model 1 was fitted on (the buffer when it became active).
    model1_samples: Vec<calib::samples::Sample>,
    first: Option<calib::latency::LatencyEstimate>,
    last: Option<calib::latency::LatencyEstimate>,
    /// The latency the aligner used when model 1 became active.
    latency_at_model1_ns: i64,
    cameras: Vec<calib::camera::Camera>,
}

fn seeded(seed: u64, late_ns: i64, stamps: Option<StampErrors>) -> Seeded {
    let (scenario, cameras, _) = grip_scenario(seed, 0);
    let scenario = scenario
        .with_stamp_offset(late_ns)
        .with_imperfections(Imperfections { stamps, ..Imperfections::none() });
    let config = config_in(
        // Named for the stamps too: the tests with and without jitter run the same seeds and
        // lateness in parallel, and one's state directory must not be the other's.
        &temp_state(&format!(
            "latency-seed{seed}-{late_ns}-{}",
            if stamps.is_some() { "jittered" } else { "exact" }
        )),
        "[alignment]\nestimate_latency = true\n[calibration]\narc_samples = 10",
    );
    let mut l = mock_loop(&config, cameras.clone()).unwrap();
    let mut p = Player::new(&config, START_NS, Pace::Virtual).unwrap();
    let (mut model1, mut first, mut latency_at_model1_ns) = (None, None, 0);
    p.play(&mut l, &scenario, START_NS, scenario.end_ns(), None, |l, events| {
        if model1.is_none() && events.iter().any(|e| matches!(e, Event::Activated { version: 1 })) {
            let a = l.supervisor().active().expect("activated");
            let samples = l.supervisor().buffer().entries().iter().map(|e| e.sample.clone()).collect();
            model1 = Some((a.calibration.model.clone(), samples));
            latency_at_model1_ns = l.camera_latency_ns();
        }
        if first.is_none() {
            first = l.latency_estimate();
        }
    });
    let (model1, model1_samples) = model1.expect("model 1");
    let last = l.latency_estimate();
    std::fs::remove_dir_all(&config.state_dir).unwrap();
    Seeded { model1, model1_samples, first, last, latency_at_model1_ns, cameras }
}

/// Issue 14, item 4: stamps 10–50 ms late over 20 seeds, latency estimation on. Model 1
/// against the oracle fitted on the correctly stamped run's first-calibration samples; the
/// first latency estimate (from motion, before any model) and the last (against the model)
/// normalised by their σ.
#[test]
fn stamp_errors_of_10_to_50_ms_over_twenty_seeds() {
    twenty_seeds(None);
}

/// [`stamp_errors_of_10_to_50_ms_over_twenty_seeds`] with each capture instant's stamp off by
/// a further 1 ms (σ, host-side stamping of USB cameras, docs/simulator.md) and 2 % of the
/// frames lost, in both runs: the latency's σ must count the jitter too
/// (`calib::latency::jitter_sigma`; without it the normalised error RMS was 2.78).
#[test]
fn stamp_errors_of_10_to_50_ms_with_1_ms_of_jitter_over_twenty_seeds() {
    twenty_seeds(Some(StampErrors { jitter_ns: 1.0e6, drop_rate: 0.02 }));
}

fn twenty_seeds(stamps: Option<StampErrors>) {
    use calib::pipeline::{CameraPrior, Options};
    use rand::SeedableRng;
    use sim::experiments::{oracle_full_prior, Errors};
    let rig = rig();
    let opts = Options { camera_prior: Some(CameraPrior::Chessboard), ..Options::default() };
    let (mut nees_first, mut nees_last, mut ratios_px, mut mm) = (vec![], vec![], vec![], vec![]);
    for k in 0..20u64 {
        let late = (10 + 40 * k as i64 / 19) * MS as i64;
        let wrong = seeded(100 + k, late, stamps);
        let right = seeded(100 + k, 0, stamps);
        let test = rig.random(&mut rand_chacha::ChaCha8Rng::seed_from_u64(1000 + k), 100);
        let oracle = oracle_full_prior(&rig.robot, &right.cameras, &right.model1_samples, &opts);
        let (ours, best) = (Errors::of(&wrong.model1, &test), Errors::of(&oracle, &test));
        let z = |e: Option<calib::latency::LatencyEstimate>| {
            e.map_or(f64::NAN, |e| (e.latency_ns - late) as f64 / e.sigma_ns)
        };
        let (zf, zl) = (z(wrong.first), z(wrong.last));
        let settled = wrong.latency_at_model1_ns - late;
        assert!(settled.abs() < MS as i64, "seed {k}: model 1 paired at {settled} ns from the truth");
        println!(
            "seed {k}: late {} ms; model 1 {} ({} samples, oracle on {}); first z {zf:.2} ({:?}), last z {zl:.2} ({:?})",
            late / MS as i64,
            ours.versus(&best),
            wrong.model1_samples.len(),
            right.model1_samples.len(),
            wrong.first,
            wrong.last
        );
        nees_first.push(zf * zf);
        nees_last.push(zl * zl);
        ratios_px.push(ours.px().mean / best.px().mean);
        mm.push((ours.mm().mean, best.mm().mean));
    }
    let rms = |v: &[f64]| (v.iter().sum::<f64>() / v.len() as f64).sqrt();
    let max = |v: &[f64]| v.iter().copied().fold(0.0, f64::max);
    let (first, last) = (rms(&nees_first), rms(&nees_last));
    let pooled_mm = mm.iter().map(|m| m.0).sum::<f64>() / mm.iter().map(|m| m.1).sum::<f64>();
    println!(
        "normalised error RMS: first {first:.2}, last {last:.2}; model 1 / oracle: px max {:.3}, mm over the seeds {pooled_mm:.3}",
        max(&ratios_px),
    );
    // Model 1 is fitted on samples paired at the latency estimated from motion, so it is as
    // good as the oracle on correctly stamped samples (before: 1.4× at 30 ms, 10–120× from
    // 33 ms on, where the model-based estimate then failed or went astray). In pixels seed by
    // seed; in 3D over the seeds, since one seed's 3D error swings by half (1.2 against 1.7
    // mm at equal pixels, seed 19 with jitter) when a few poses' means move by 0.3 px, as
    // frames dropped or paired at a slightly different latency make them: the depth of the
    // workspace is weakly seen, and where LM stops along it is not the latency's doing.
    assert!(max(&ratios_px) <= 1.1, "model 1 / oracle in pixels: {ratios_px:?}");
    assert!(pooled_mm <= 1.1, "model 1 / oracle in 3D over the seeds: {mm:?}");
    // NaN (no estimate) fails these too.
    assert!((0.7..=1.5).contains(&last), "the latency's σ: normalised error RMS {last:.2}");
    // The estimate from motion may be cautious (it only has to pair the rests), not
    // optimistic.
    assert!(first <= 1.5, "the first estimate's σ: normalised error RMS {first:.2}");
}

/// Cameras stamping 50 ms late with 1 ms of jitter and 2 % of frames lost (`sim::imperfections`,
/// `StampErrors`): a fixed 50 ms margin for stamps ahead of the host clock refused about half
/// the frames as from the future, an arc never filled and there was no first calibration.
/// The margin now follows the configured latency and its search
/// (`AlignmentConfig::max_future_ns`): every frame is taken and model 1 comes, paired at
/// the estimated latency.
#[test]
fn cameras_stamping_50_ms_late_with_jitter_are_not_refused_as_from_the_future() {
    let (scenario, cameras, _) = grip_scenario(119, 0);
    let jitter = StampErrors { jitter_ns: 1.0e6, drop_rate: 0.02 };
    let messy = Imperfections { stamps: Some(jitter), ..Imperfections::none() };
    let scenario = scenario.with_stamp_offset(50 * MS as i64).with_imperfections(messy);
    let extra = "[alignment]\nestimate_latency = true\n[calibration]\narc_samples = 10";
    let config = config_in(&temp_state("latency-jitter-50"), extra);
    let mut l = mock_loop(&config, cameras).unwrap();
    let mut p = Player::new(&config, START_NS, Pace::Virtual).unwrap();
    p.play(&mut l, &scenario, START_NS, scenario.end_ns(), None, |_, _| {});
    let c = l.input_counters();
    println!("{c:?}; latency {} ns, {:?}", l.camera_latency_ns(), l.latency_estimate());
    assert_eq!(c.det_time_future, 0, "no frame refused as from the future");
    assert!(l.supervisor().active().is_some(), "calibrated: {:?}", l.needs());
    let e = l.latency_estimate().expect("estimated");
    assert!((e.latency_ns - 50 * MS as i64).abs() < MS as i64, "{e:?}");
    std::fs::remove_dir_all(&config.state_dir).unwrap();
}
