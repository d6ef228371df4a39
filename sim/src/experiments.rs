//! The paper's experiments (§IV) on the simulated Nico arm, each beside an *oracle*: the same
//! solver on the same data started from the true parameters, the best any estimator can
//! do. `docs/results.md` is generated from these by the `paper-results` binary.

use crate::cameras::{chessboard_calibration, stereo_rig};
use crate::imperfections::{Compliance, Imperfections};
use crate::robots::{nico_arm, tool_offset, Robot};
use crate::sampling::{Dataset, Noise, Rig, Visibility};
use calib::camera::Camera;
use calib::kinematics::Chain;
use calib::model::Model;
use calib::pipeline::{self, Calibration, Options};
use calib::refine::{PointObservation, Reading};
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Mean and standard deviation over pooled test samples.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Stat {
    pub mean: f64,
    pub sd: f64,
}

impl Stat {
    pub fn of(values: &[f64]) -> Stat {
        let n = values.len().max(1) as f64;
        let mean = values.iter().sum::<f64>() / n;
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
        Stat { mean, sd: var.sqrt() }
    }
}

impl std::fmt::Display for Stat {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let p = f.precision().unwrap_or(2);
        write!(f, "{:.p$} (SD {:.p$})", self.mean, self.sd)
    }
}

/// Test errors of one estimate: 3D against the true position (mm), 2D against the detected
/// pixels in both cameras (px).
#[derive(Clone, Debug, Default)]
pub struct Errors {
    pub mm: Vec<f64>,
    pub px: Vec<f64>,
    /// 3D against where the marker really was (`Dataset::marker`; the same as `mm` on a
    /// perfect arm).
    pub marker_mm: Vec<f64>,
}

impl Errors {
    /// The errors of `model` on `test`.
    pub fn of(model: &Model, test: &Dataset) -> Errors {
        let mut e = Errors::default();
        e.add(model, test);
        e
    }

    /// "x px y mm; oracle x px y mm": mean errors beside `oracle`'s, for test output.
    pub fn versus(&self, oracle: &Errors) -> String {
        format!(
            "{:.3} px {:.3} mm; oracle {:.3} px {:.3} mm",
            self.px().mean,
            self.mm().mean,
            oracle.px().mean,
            oracle.mm().mean
        )
    }

    /// For tests: prints these errors next to `oracle`'s (the same test set) and asserts that
    /// the mean pixel and 3D errors are each within `factor` times the oracle's.
    pub fn assert_within(&self, oracle: &Errors, factor: f64, what: &str) {
        let (o, b) = (self, oracle);
        println!("{what}: {}", o.versus(b));
        assert!(o.px().mean <= factor * b.px().mean, "{what}: {} px vs oracle {}", o.px(), b.px());
        assert!(o.mm().mean <= factor * b.mm().mean, "{what}: {} mm vs oracle {}", o.mm(), b.mm());
    }

    pub fn add(&mut self, model: &Model, test: &Dataset) {
        // A dataset assembled by hand may carry no markers; its marker errors stay empty.
        let markers = (test.marker.len() == test.samples.len()).then_some(&test.marker);
        for (k, (s, x)) in test.samples.iter().zip(&test.truth).enumerate() {
            let predicted = model.predict_point_approached(&s.q, &s.approach);
            self.mm.push((predicted - x).norm());
            if let Some(m) = markers {
                self.marker_mm.push((predicted - m[k]).norm());
            }
            if model.cameras.is_empty() {
                continue;
            }
            let pred = model.predict_pixels_approached(&s.q, &s.approach);
            for (p, o) in pred.iter().zip(&s.pixels) {
                if let (Some(p), Some(o)) = (p, o) {
                    self.px.push((p - o).norm());
                }
            }
        }
    }

    /// Pools `other`'s errors (another seed's) with these.
    pub fn append(&mut self, other: Errors) {
        self.mm.extend(other.mm);
        self.px.extend(other.px);
        self.marker_mm.extend(other.marker_mm);
    }

    pub fn mm(&self) -> Stat {
        Stat::of(&self.mm)
    }

    pub fn px(&self) -> Stat {
        Stat::of(&self.px)
    }

    pub fn marker_mm(&self) -> Stat {
        Stat::of(&self.marker_mm)
    }
}

/// One estimate and its oracle, pooled over seeds.
#[derive(Clone, Debug, Default)]
pub struct Comparison {
    pub ours: Errors,
    pub oracle: Errors,
}

/// Experiment scale: seeds per experiment.
#[derive(Clone, Copy, Debug)]
pub struct Scale {
    pub seeds: u64,
}

fn rig(robot: Robot, visibility: Visibility) -> Rig {
    Rig { robot, cameras: stereo_rig(), noise: Noise::realistic(), visibility }
}

fn points(data: &[calib::samples::Sample], cams: Option<&[Camera]>) -> Vec<PointObservation> {
    data.iter()
        .zip(pipeline::measured_points(data, cams))
        .zip(calib::samples::approach_from_order(data))
        .filter_map(|((s, p), approach)| {
            p.map(|point| PointObservation {
                reading: Reading { q: s.q.clone(), approach, torque: Vec::new() },
                point,
            })
        })
        .collect()
}

/// The oracle of the 3D refinement: start from the truth, same data, pins and loss.
fn oracle_3d(truth: &Robot, data: &[calib::samples::Sample], cams: Option<&[Camera]>) -> Model {
    let opts = Options::default();
    let pins = truth.chain.gauge_pins(opts.cpa.parallel_tolerance);
    let (chain, _, _) =
        pipeline::refine_points(&truth.chain, &points(data, cams), &pins, opts.loss_3d, "oracle")
            .expect("the truth is identifiable");
    Model { chain, cameras: cams.map(<[Camera]>::to_vec).unwrap_or_default() }
}

/// The oracle of the full-model refinement, from the true arm and the true cameras.
pub fn oracle_full(
    truth: &Robot,
    cams: &[Camera],
    data: &[calib::samples::Sample],
    pins: &[String],
) -> Model {
    let opts = Options::default();
    let model = Model { chain: truth.chain.clone(), cameras: cams.to_vec() };
    let gauge = model.gauge_pins(opts.cpa.parallel_tolerance);
    let user = calib::model::resolve_pins(&model.parameter_names(), pins).expect("known pins");
    let pinned: Vec<bool> = gauge.iter().zip(&user).map(|(g, u)| *g || *u).collect();
    let (readings, obs) = pipeline::pixel_observations(data);
    pipeline::refine_pixels(&model, &readings, &obs, &pinned, opts.loss_2d, None, "oracle")
        .expect("identifiable")
        .0
}

/// Fig. 3/4: Vicon-like tracker, CPA with `per_joint` poses per joint plus `random` random
/// refinement poses; errors after CPA alone and after nonlinear refinement.
pub struct TrackerRun {
    pub cpa_points: usize,
    pub random: usize,
    pub cpa: Errors,
    pub refined: Comparison,
}

pub fn tracker(scale: Scale, per_joint: usize, random: usize) -> TrackerRun {
    let rig = rig(nico_arm(), Visibility::Tracker);
    let mut run =
        TrackerRun { cpa_points: 0, random, cpa: Errors::default(), refined: Comparison::default() };
    for seed in 0..scale.seeds {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut train = rig.cpa(&mut rng, per_joint, per_joint > 2);
        run.cpa_points = train.len();
        train.extend(rig.random(&mut rng, random));
        let test = rig.random(&mut rng, 100);
        let cal = pipeline::calibrate(&train.samples, 4, None, &Options::default()).expect("calibrates");
        let pts = pipeline::measured_points(&train.samples, None);
        let cpa = calib::cpa::analyse(&train.samples, &pts, 4, &Options::default().cpa).expect("CPA");
        run.cpa.add(&Model { chain: cpa.chain, cameras: vec![] }, &test);
        run.refined.ours.add(&cal.model, &test);
        run.refined.oracle.add(&oracle_3d(&rig.robot, &train.samples, None), &test);
    }
    run
}

/// §IV-B and Figs. 5–7: 60 CPA + 100 random training samples through the stereo pair,
/// calibrated by "standard techniques" (i.e. imperfectly), 100 test samples.
#[derive(Default)]
pub struct StereoRun {
    pub kinematic: Comparison,
    pub full: Comparison,
    pub intrinsics_pinned: Comparison,
    /// Full model held to the cameras by a chessboard-grade prior.
    pub full_with_prior: Comparison,
    /// Full model held to the cameras by their calibration's own covariance.
    pub full_with_own_prior: Comparison,
    /// Link lengths (upper arm, forearm) of the full model (mm), without and with the
    /// calibration's own covariance as prior.
    pub links: Vec<[f64; 2]>,
    pub links_with_prior: Vec<[f64; 2]>,
    /// The paper's stereo accuracy figure (SD of reconstructed square widths, mm) of the
    /// board-calibrated cameras and of the cameras after full-model learning (own prior),
    /// from fresh views with 0.2 px detections and from exact corners (the calibration
    /// error alone).
    pub squares_noisy: [Vec<f64>; 2],
    pub squares_exact: [Vec<f64>; 2],
}

/// One full-model variant: ours from scratch and its oracle from the true arm.
fn full_variant(
    run: &mut Comparison,
    rig: &Rig,
    train: &[calib::samples::Sample],
    test: &Dataset,
    cams: &[Camera],
    opts: &Options,
) -> Model {
    let ours = pipeline::calibrate(train, 4, Some(cams), opts).expect("calibrates");
    run.ours.add(&ours.model, test);
    run.oracle.add(&oracle_full_prior(&rig.robot, cams, train, opts), test);
    ours.model
}

pub fn stereo(scale: Scale) -> StereoRun {
    use crate::board::{render, Placement};
    let rig = rig(nico_arm(), Visibility::AllCameras);
    let mut run = StereoRun::default();
    for seed in 0..scale.seeds {
        let (train, test, calibration) = stereo_data(&rig, seed);
        let cams = &calibration.cameras;
        let kin_opts = Options { full_model: false, ..Options::default() };
        let kin = pipeline::calibrate(&train.samples, 4, Some(cams), &kin_opts).expect("calibrates");
        run.kinematic.ours.add(&kin.model, &test);
        run.kinematic.oracle.add(&oracle_3d(&rig.robot, &train.samples, Some(cams)), &test);
        let full =
            pipeline::calibrate(&train.samples, 4, Some(cams), &Options::default()).expect("calibrates");
        run.full.ours.add(&full.model, &test);
        run.full.oracle.add(&oracle_full(&rig.robot, &rig.cameras, &train.samples, &[]), &test);
        run.links.push(link_lengths(&full.model));
        let chessboard =
            Options { camera_prior: Some(pipeline::CameraPrior::Chessboard), ..Options::default() };
        full_variant(&mut run.full_with_prior, &rig, &train.samples, &test, cams, &chessboard);
        let own =
            pipeline::CameraPrior::from_stereo(&calibration.report, cams).expect("calibration covariance");
        let own = Options { camera_prior: Some(own), ..Options::default() };
        let learnt = full_variant(&mut run.full_with_own_prior, &rig, &train.samples, &test, cams, &own);
        run.links_with_prior.push(link_lengths(&learnt));
        let pinned = Options { pins: vec!["intrinsics".into()], ..Options::default() };
        let ip = pipeline::calibrate(&train.samples, 4, Some(cams), &pinned).expect("calibrates");
        run.intrinsics_pinned.ours.add(&ip.model, &test);
        let oracle_ip = oracle_full(
            &rig.robot,
            &cams_with_true_extrinsics(cams, &rig.cameras),
            &train.samples,
            &["intrinsics".into()],
        );
        run.intrinsics_pinned.oracle.add(&oracle_ip, &test);
        // Fresh target views measure the stereo accuracy before and after.
        let mut rng = ChaCha8Rng::seed_from_u64(7000 + seed);
        for (noise_px, out) in [(0.2, &mut run.squares_noisy), (0.0, &mut run.squares_exact)] {
            let placement = Placement { views: 10, noise_px, ..Placement::default() };
            let views = render(&rig.cameras, &crate::cameras::BOARD, &placement, &mut rng);
            for (k, cameras) in [cams, &learnt.cameras].into_iter().enumerate() {
                out[k].push(calib::stereo::square_widths(cameras, &views.corners).expect("seen by both").sd);
            }
        }
    }
    run
}

/// The oracle of the full model with a camera prior: the same problem (prior centred on
/// the calibrated cameras the robot believes in) started from the true arm.
pub fn oracle_full_prior(
    truth: &Robot,
    calibrated: &[Camera],
    data: &[calib::samples::Sample],
    opts: &Options,
) -> Model {
    oracle_full_prior_from(&truth.chain, calibrated, data, opts)
}

/// [`oracle_full_prior`] started from `truth`, a chain that may model more than the
/// geometry (its backlash).
pub fn oracle_full_prior_from(
    truth: &Chain,
    calibrated: &[Camera],
    data: &[calib::samples::Sample],
    opts: &Options,
) -> Model {
    let start = Model { chain: truth.clone(), cameras: calibrated.to_vec() };
    let pinned = start.gauge_pins(opts.cpa.parallel_tolerance);
    let s = opts.camera_prior.as_ref().expect("prior").rows(&start);
    let (readings, obs) = pipeline::pixel_observations(data);
    pipeline::refine_pixels_with_camera_prior(
        &start,
        &readings,
        &obs,
        &pinned,
        opts.loss_2d,
        &s,
        opts.prior_scale,
        "oracle",
    )
    .expect("identifiable")
    .0
}

/// With intrinsics pinned, the best reachable model keeps the imperfect intrinsics; its
/// oracle starts from them with the true extrinsics.
fn cams_with_true_extrinsics(calibrated: &[Camera], truth: &[Camera]) -> Vec<Camera> {
    calibrated.iter().zip(truth).map(|(c, t)| Camera { intrinsics: c.intrinsics, ..t.clone() }).collect()
}

/// The stereo experiment's data for one seed: training set (60 CPA + 100 random), test set
/// and the cameras the robot starts with, calibrated from chessboard views (with their
/// covariance).
pub fn stereo_data(rig: &Rig, seed: u64) -> (Dataset, Dataset, calib::stereo::StereoCalibration) {
    stereo_data_with(rig, &Imperfections::none(), seed)
}

/// [`stereo_data`] on an arm with `imperfections`, the training and test poses visited in
/// that order by one arm; the truth stays the geometric DH model's.
pub fn stereo_data_with(
    rig: &Rig,
    imperfections: &Imperfections,
    seed: u64,
) -> (Dataset, Dataset, calib::stereo::StereoCalibration) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut arm = rig.sampler(imperfections);
    let mut train = arm.cpa(&mut rng, 15, false);
    train.extend(arm.random(&mut rng, 100));
    let test = arm.random(&mut rng, 100);
    let cams = chessboard_calibration(&rig.cameras, &mut rng);
    (train, test, cams)
}

/// One arm of [`messy_arm`].
pub struct MessyRow {
    pub arm: &'static str,
    /// The geometric model (`ecoself calibrate`) and its oracle.
    pub run: Comparison,
    /// The extended model (`ecoself calibrate --backlash`) and its oracle, the extended
    /// refinement started at the true arm with its true deadbands (the true structure where
    /// the arm's imperfections are backlash and a marker offset, which the tool point takes).
    pub extended: Comparison,
    /// Each calibrated seed's mean 3D error against the marker (mm), ours.
    pub seed_marker_mm: Vec<f64>,
    /// Seeds the pipeline refused, with the reason (they count for neither column).
    pub refused: Vec<(u64, String)>,
}

/// The arms of [`messy_arm`] made of `real` (every effect at its realistic size): the
/// perfect one first, each effect alone, all of them last.
pub fn messy_arms(real: &Imperfections) -> Vec<(&'static str, Imperfections)> {
    let none = Imperfections::none();
    vec![
        ("perfect", none.clone()),
        ("backlash", Imperfections { backlash: real.backlash.clone(), ..none.clone() }),
        ("compliance", Imperfections { compliance: real.compliance.clone(), ..none.clone() }),
        ("marker offset", Imperfections { marker_offset: real.marker_offset, ..none.clone() }),
        ("disc bias", Imperfections { disc: real.disc, ..none.clone() }),
        ("all four", Imperfections { stamps: None, ..real.clone() }),
    ]
}

/// Issue 14's messy simulator, effect by effect: `robot` in the stereo experiment (15 CPA
/// poses per joint + 100 random, chessboard-calibrated cameras, realistic noise) perfect,
/// with each effect of `real` alone (the stamps aside: the batch rig has no time), and with
/// all of them. Each arm is calibrated as `ecoself calibrate` does by default (the full
/// model under the chessboard-grade camera prior), and its geometric oracle is the same
/// refinement started at the true arm.
pub fn messy_arm(robot: &Robot, real: &Imperfections, scale: Scale) -> Vec<MessyRow> {
    let rig = rig(robot.clone(), Visibility::AllCameras);
    let n = robot.chain.joint_count();
    let opts = Options { camera_prior: Some(pipeline::CameraPrior::Chessboard), ..Options::default() };
    // The extended model is told the arm's masses, as its URDF or datasheet would give them.
    let loads = real.compliance.as_ref().map(|c| c.loads(&robot.chain));
    let extended = Options { backlash: true, compliance: loads.clone(), ..opts.clone() };
    messy_arms(real)
        .into_iter()
        .map(|(arm, imperfections)| {
            let mut row = MessyRow {
                arm,
                run: Comparison::default(),
                extended: Comparison::default(),
                seed_marker_mm: Vec::new(),
                refused: Vec::new(),
            };
            let truth = imperfections.true_chain(&rig.robot.chain, true, loads.clone());
            for seed in 0..scale.seeds {
                let (train, test, calibration) = stereo_data_with(&rig, &imperfections, seed);
                let cams = &calibration.cameras;
                let both = pipeline::calibrate(&train.samples, n, Some(cams), &opts).and_then(|ours| {
                    Ok((ours, pipeline::calibrate(&train.samples, n, Some(cams), &extended)?))
                });
                match both {
                    Ok((ours, ext)) => {
                        let before = row.run.ours.marker_mm.len();
                        row.run.ours.add(&ours.model, &test);
                        row.seed_marker_mm.push(Stat::of(&row.run.ours.marker_mm[before..]).mean);
                        row.run
                            .oracle
                            .add(&oracle_full_prior(&rig.robot, cams, &train.samples, &opts), &test);
                        row.extended.ours.add(&ext.model, &test);
                        row.extended
                            .oracle
                            .add(&oracle_full_prior_from(&truth, cams, &train.samples, &extended), &test);
                    }
                    Err(e) => row.refused.push((seed, e.to_string())),
                }
            }
            row
        })
        .collect()
}

/// Shoulder→elbow and elbow→end-effector distances, as measured on the real robot: the
/// shoulder is where axes 1 and 2 (nearly) meet, the elbow where axes 3 and 4 do.
pub fn link_lengths(model: &Model) -> [f64; 2] {
    let f = model.chain.frames(&[0.0; 4]);
    let axis = |i: usize| (f.frames[i].translation, f.frames[i].rotation.column(2).into_owned());
    let meet = |a: (Vector3<f64>, Vector3<f64>), b: (Vector3<f64>, Vector3<f64>)| {
        let w = a.0 - b.0;
        let (u, v) = (a.1, b.1);
        let bb = u.dot(&v);
        let den = 1.0 - bb * bb;
        let s = (bb * v.dot(&w) - u.dot(&w)) / den;
        let t = (v.dot(&w) - bb * u.dot(&w)) / den;
        0.5 * (a.0 + u * s + b.0 + v * t)
    };
    let shoulder = meet(axis(0), axis(1));
    let elbow = meet(axis(2), axis(3));
    [(elbow - shoulder).norm(), (f.end_effector - elbow).norm()]
}

/// Issue 14's heavy tool: the Nico arm with servo-class sag, calibrated with its masses
/// (`calibrate --link-masses … --down …`, chessboard-grade camera prior), then a
/// [`HEAVY_TOOL_KG`] tool 100 mm out gripped and the model adapted from
/// [`HEAVY_TOOL_POSES`] random poses with the tool (`adapt --tool-mass`) and without its
/// mass (plain `adapt`); test on 100 tool poses, 3D against where the marker really was.
pub struct HeavyToolRun {
    /// The first model on its own (untooled) test poses: the error the adaptation inherits.
    pub before: Errors,
    /// Adapted with the tool's mass, beside its oracle: the same adaptation started at the
    /// true tooled arm (its true compliances, the tool's mass) and true cameras, as in
    /// [`tool`].
    pub weighed: Comparison,
    /// Adapted without the tool's mass (the geometry absorbs the sag).
    pub unweighed: Errors,
    /// Per seed the adapted model's mean pixel error over its oracle's.
    pub px_ratios: Vec<f64>,
}

/// The gripped tool of [`heavy_tool`] (kg): with 100 mm of lever it sags the Nico arm by
/// about 1.5° more at the shoulder, 10 mm at the tool.
pub const HEAVY_TOOL_KG: f64 = 0.4;

/// The poses [`heavy_tool`] adapts from (issue 14: ≤ 10).
pub const HEAVY_TOOL_POSES: usize = 10;

/// The heavy-tool experiment's arms, for [`heavy_tool`] and the daemon's end-to-end test of
/// the same: the Nico arm with servo-class sag alone, and with the [`HEAVY_TOOL_KG`] tool
/// 100 mm out.
pub struct HeavyTool {
    pub rig: Rig,
    pub sagging: Imperfections,
    /// The arm holding the tool, and its imperfections then (the sag under the tool too).
    pub tooled: Rig,
    pub heavy: Imperfections,
    /// The true tooled arm with its true compliances and masses, and the true cameras:
    /// where the oracle adaptation starts.
    pub truth: Model,
    /// The extended model's options: the arm's masses, the chessboard-grade camera prior.
    pub opts: Options,
}

impl HeavyTool {
    pub fn nico() -> HeavyTool {
        let rig = Rig::nico_stereo(Noise::realistic());
        let sagging = Imperfections::sagging();
        let compliance = sagging.compliance.clone().expect("realistic compliance");
        let opts = Options {
            camera_prior: Some(pipeline::CameraPrior::Chessboard),
            compliance: Some(compliance.loads(&rig.robot.chain)),
            ..Options::default()
        };
        let tooled = Rig { robot: rig.robot.with_tool(tool_offset(100.0)), ..rig.clone() };
        let heavy = Imperfections {
            compliance: Some(Compliance { tool_mass: HEAVY_TOOL_KG, ..compliance }),
            ..Imperfections::none()
        };
        let loads = heavy.compliance.as_ref().map(|c| c.loads(&tooled.robot.chain));
        let truth = Model {
            chain: heavy.true_chain(&tooled.robot.chain, false, loads),
            cameras: tooled.cameras.clone(),
        };
        HeavyTool { rig, sagging, tooled, heavy, truth, opts }
    }
}

pub fn heavy_tool(scale: Scale) -> HeavyToolRun {
    let HeavyTool { rig, sagging, tooled, heavy, truth, opts } = HeavyTool::nico();
    let mut run = HeavyToolRun {
        before: Errors::default(),
        weighed: Comparison::default(),
        unweighed: Errors::default(),
        px_ratios: Vec::new(),
    };
    for seed in 0..scale.seeds {
        let (train, before, cams) = stereo_data_with(&rig, &sagging, seed);
        let cal = pipeline::calibrate(&train.samples, 4, Some(&cams.cameras), &opts).expect("calibrates");
        run.before.add(&cal.model, &before);
        let mut rng = ChaCha8Rng::seed_from_u64(100 + seed);
        let mut arm = tooled.sampler(&heavy);
        let (new, test) = (arm.random(&mut rng, HEAVY_TOOL_POSES), arm.random(&mut rng, 100));
        let adapted = |start: &Model, tool_mass| {
            let o = Options { tool_mass, ..opts.clone() };
            let a = pipeline::adapt(start, cal.covariance.as_ref(), &new.samples, &o).expect("adapts");
            Errors::of(&a.model, &test)
        };
        let (ours, oracle) = (adapted(&cal.model, Some(HEAVY_TOOL_KG)), adapted(&truth, Some(HEAVY_TOOL_KG)));
        run.px_ratios.push(ours.px().mean / oracle.px().mean);
        run.unweighed.append(adapted(&cal.model, None));
        run.weighed.ours.append(ours);
        run.weighed.oracle.append(oracle);
    }
    run
}

/// §IV-D: the fully trained stereo model (under its cameras' calibration covariance)
/// retrained with a 100 mm screwdriver in the hand from `samples` random poses; test on
/// 100 tool poses.
pub struct ToolRun {
    pub samples: usize,
    pub before: Errors,
    pub adapted: Comparison,
}

pub fn tool(scale: Scale, samples: usize) -> ToolRun {
    let rig = rig(nico_arm(), Visibility::AllCameras);
    let mut run = ToolRun { samples, before: Errors::default(), adapted: Comparison::default() };
    for seed in 0..scale.seeds {
        let (train, _, calibration) = stereo_data(&rig, seed);
        let prior = pipeline::CameraPrior::from_stereo(&calibration.report, &calibration.cameras);
        let cams = calibration.cameras;
        let opts = Options { camera_prior: prior, ..Options::default() };
        let cal: Calibration =
            pipeline::calibrate(&train.samples, 4, Some(&cams), &opts).expect("calibrates");
        let tooled = Rig { robot: rig.robot.with_tool(tool_offset(100.0)), ..rig.clone() };
        let mut rng = ChaCha8Rng::seed_from_u64(1000 + seed);
        let new = tooled.random(&mut rng, samples);
        let test = tooled.random(&mut rng, 100);
        run.before.add(&cal.model, &test);
        let adapted = pipeline::adapt(&cal.model, cal.covariance.as_ref(), &new.samples, &Options::default())
            .expect("adapts");
        run.adapted.ours.add(&adapted.model, &test);
        // Oracle: the same adaptation started from the true tooled arm and true cameras.
        let truth = Model { chain: tooled.robot.chain.clone(), cameras: tooled.cameras.clone() };
        let oracle = pipeline::adapt(&truth, cal.covariance.as_ref(), &new.samples, &Options::default())
            .expect("adapts");
        run.adapted.oracle.add(&oracle.model, &test);
    }
    run
}
