//! The paper's estimator end to end: CPA → offset/gear → LM against 3D points → full
//! kinematic + visual LM against pixels (§III), and tool adaptation by retraining the
//! initialised model (§IV-D), staged and with the earlier fit as a prior.

use crate::camera::{Camera, N_INTRINSICS};
use crate::cpa::{self, CpaError, CpaOptions};
use crate::identify;
use crate::kinematics::{Chain, Loads, BASE_DIM, OFFSET};
use crate::lm::{self, Loss, Problem, Report, Termination};
use crate::model::{resolve_pins, Model, CAMERA_DIM, CAMERA_POSITION, CAMERA_ROTATION};
use crate::progress::Progress;
use crate::refine::{
    loaded, loaded_points, torques_of, ImageProblem, PixelObservation, PointObservation, PointProblem,
    Reading, WithPrior,
};
use crate::samples::{approach_from_order, Sample};
use crate::triangulate::triangulate;
use nalgebra::{DMatrix, Point2, Vector3};

/// Settings of a calibration or adaptation.
#[derive(Clone, Debug)]
pub struct Options {
    pub cpa: CpaOptions,
    /// Pin specifications (see `model::resolve_pins`).
    pub pins: Vec<String>,
    /// Robust loss on 3D residuals (mm).
    pub loss_3d: Loss,
    /// Robust loss on pixel residuals (px).
    pub loss_2d: Loss,
    /// Run the full kinematic + visual refinement when cameras and pixels are present.
    pub full_model: bool,
    /// How far the given cameras may be off (their calibration's uncertainty). `Some` holds
    /// the full-model refinement to them by a Gaussian prior, so the pixels refine the
    /// cameras only where they carry information: without it the depth scale (focal length
    /// against distance) is weakly observed from an arm's small workspace and the 3D fit
    /// can drift while the 2D fit improves.
    pub camera_prior: Option<CameraPrior>,
    /// Whether the camera prior is taken at its stated scale or scaled until the data
    /// agree with it (`PriorScale`).
    pub prior_scale: PriorScale,
    /// Also estimate each joint's backlash deadband (`kinematics::Chain::backlash`) from the
    /// side the joint approached each pose from (`Sample::approach`, else the samples'
    /// order). Off by default: a joint's backlash is seen only where it reverses, and the
    /// paper's model has none.
    pub backlash: bool,
    /// Also estimate each joint's compliance (`kinematics::Chain::compliance`) under these
    /// known masses: the elasto-geometric model, for an arm that sags under its own weight
    /// or a heavy tool's. Off by default (the paper's model has none).
    pub compliance: Option<Loads>,
    /// For [`adapt`] of a model with compliance: the mass now at the tool point (kg), a
    /// gripped tool's, whose weight bends the arm by the compliances already learnt. `None`
    /// keeps the model's.
    pub tool_mass: Option<f64>,
    /// Told as each stage begins (silent by default).
    pub progress: Progress,
}

/// How much of the stated camera prior to trust.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PriorScale {
    /// As stated, against pixels weighted by the noise the data show.
    Stated,
    /// Scaled until the prior is consistent with the data (variance-component estimation,
    /// `docs/architecture.md`): a given calibration worse than its stated uncertainty is
    /// then overruled by the pixels instead of holding the fit to its errors, and one
    /// better than stated holds the weakly seen depth scale more firmly.
    Estimated,
}

/// The kinds of camera parameter whose prior is tested and scaled separately: a real
/// calibration is usually off in some (the principal point, the focal length) while right in
/// others, and one common factor would either over-trust the first or loosen the second.
pub const PRIOR_GROUPS: [&str; 5] = ["focal", "principal point", "distortion", "rotation", "position"];

/// The prior group of camera parameter `p` (its index in the camera's layout).
fn prior_group(p: usize) -> usize {
    match p {
        0 | 1 => 0,
        p if p < 5 => 1,
        p if p < N_INTRINSICS => 2,
        p if p < N_INTRINSICS + 3 => 3,
        _ => 4,
    }
}

/// What the camera prior's consistency test found, reported with the stage; per group of
/// `PRIOR_GROUPS`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PriorFit {
    /// The σ multiplier applied to the stated prior (1 where the data agree with it, or
    /// cannot check it; down to [`MIN_PRIOR_SCALE`] where they agree better than stated).
    pub scale: [f64; PRIOR_GROUPS.len()],
    /// The prior's residual `‖S·δ‖²` in units of the stated σ: how far the fitted cameras
    /// moved from the given ones.
    pub chi2: [f64; PRIOR_GROUPS.len()],
    /// The prior's redundancy: the part of its rows the pixels check, the χ²'s degrees of
    /// freedom (`rows − tr(N⁻¹·Nₚ)`).
    pub redundancy: [f64; PRIOR_GROUPS.len()],
    /// Pixel noise σ estimated from the residuals (px), which weighs the pixels against the
    /// prior.
    pub pixel_sigma: f64,
}

/// How far the given cameras may be off, for `Options::camera_prior`.
#[derive(Clone, Debug, PartialEq)]
pub enum CameraPrior {
    /// What a chessboard calibration typically achieves: focal lengths 0.3 %, skew and
    /// principal point 1 px, k1, k2 0.02, p1, p2 1e-3, k3 0.05, rotation 0.5 mrad,
    /// centre 0.5 mm.
    Chessboard,
    /// Per camera, the standard deviation of each of its parameters in the model's
    /// layout (`model::CAMERA_DIM`); 0 means no prior on that parameter. `from_stereo`
    /// builds it from ecoself's own chessboard calibration.
    Sigmas(Vec<[f64; CAMERA_DIM]>),
}

impl CameraPrior {
    /// The uncertainty a stereo calibration reported: its intrinsic σ, and for cameras 2…
    /// the rotation σ and the centre σ (translation σ plus the rotation's lever arm over
    /// the baseline). `None` when the calibration had no covariance.
    pub fn from_stereo(report: &crate::stereo::Report, cameras: &[Camera]) -> Option<CameraPrior> {
        let extrinsics = report.extrinsics_sigma.as_ref()?;
        let sigmas = report
            .cameras
            .iter()
            .enumerate()
            .map(|(k, cam)| {
                let mut s = [0.0; CAMERA_DIM];
                s[..N_INTRINSICS].copy_from_slice(&cam.intrinsics_sigma?);
                if k > 0 {
                    let e = extrinsics.get(k - 1)?;
                    let lever = (cameras[k].centre() - cameras[0].centre()).norm();
                    let rot = e[..3].iter().fold(0.0f64, |m, v| m.max(*v));
                    s[CAMERA_ROTATION..CAMERA_ROTATION + 3].copy_from_slice(&e[..3]);
                    for c in 0..3 {
                        s[CAMERA_POSITION + c] = (e[3 + c].powi(2) + (lever * rot).powi(2)).sqrt();
                    }
                }
                Some(s)
            })
            .collect::<Option<Vec<_>>>()?;
        Some(CameraPrior::Sigmas(sigmas))
    }

    /// Chessboard-grade standard deviations of `cam`'s parameters, in the model's layout.
    pub fn chessboard_sigmas(cam: &Camera) -> [f64; CAMERA_DIM] {
        let i = &cam.intrinsics;
        let (f, px, k, p, k3, rot, pos) = (0.003, 1.0, 0.02, 1e-3, 0.05, 5e-4, 0.5);
        let mut s = [0.0; CAMERA_DIM];
        s[..N_INTRINSICS].copy_from_slice(&[f * i.fx, f * i.fy, px, px, px, k, k, p, p, k3]);
        s[CAMERA_ROTATION..].copy_from_slice(&[rot, rot, rot, pos, pos, pos]);
        s
    }

    /// Rows `S` of the prior `S·δ` over the model's parameters.
    pub fn rows(&self, model: &Model) -> DMatrix<f64> {
        let per_camera: Vec<[f64; CAMERA_DIM]> = match self {
            CameraPrior::Chessboard => model.cameras.iter().map(CameraPrior::chessboard_sigmas).collect(),
            CameraPrior::Sigmas(s) => s.clone(),
        };
        let entries: Vec<(usize, f64)> = per_camera
            .iter()
            .enumerate()
            .take(model.cameras.len())
            .flat_map(|(c, s)| s.iter().enumerate().map(move |(p, sd)| (c * CAMERA_DIM + p, *sd)))
            .filter(|(_, sd)| *sd > 0.0)
            .collect();
        let mut rows = DMatrix::zeros(entries.len(), model.dim());
        for (row, (offset, sd)) in entries.iter().enumerate() {
            rows[(row, model.camera_offset(0) + offset)] = 1.0 / sd;
        }
        rows
    }
}

impl Default for Options {
    fn default() -> Self {
        Options {
            cpa: CpaOptions::default(),
            pins: Vec::new(),
            loss_3d: Loss::Huber(3.0),
            loss_2d: Loss::Huber(2.0),
            full_model: true,
            camera_prior: None,
            prior_scale: PriorScale::Estimated,
            backlash: false,
            compliance: None,
            tool_mass: None,
            progress: Progress::default(),
        }
    }
}

/// Why a calibration cannot be computed from the given input.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum CalibError {
    #[error("sample {sample}: {found} joint readings, expected {expected}")]
    WrongJointCount { sample: usize, found: usize, expected: usize },
    #[error("sample {sample}: pixels for {found} cameras, but {expected} cameras are given")]
    WrongCameraCount { sample: usize, found: usize, expected: usize },
    #[error("sample {sample}: non-finite {field}")]
    NonFinite { sample: usize, field: &'static str },
    #[error("no 3D points: {0}")]
    NoPoints(String),
    #[error("pixels need cameras: give a cameras file")]
    NoCameras,
    #[error(transparent)]
    Cpa(#[from] CpaError),
    #[error("unknown pin `{0}`: use a parameter name (e.g. joint2.gear, camera1.fx), a prefix (joint2, camera1, tool, base) or a group (kinematics, cameras, intrinsics, distortion, extrinsics, offsets, gears)")]
    UnknownPin(String),
    #[error("{stage}: cannot determine {}: {reason}", parameters.join(", "))]
    Unidentifiable { stage: &'static str, parameters: Vec<String>, reason: String },
    #[error("{stage}: {residuals} residuals cannot determine {parameters} free parameters; add samples")]
    TooFewObservations { stage: &'static str, residuals: usize, parameters: usize },
    #[error("compliance loads: {0}")]
    Loads(String),
}

/// What one estimation stage did.
#[derive(Clone, Debug, PartialEq)]
pub struct StageReport {
    pub name: &'static str,
    /// Observations used (3D points or pixel pairs).
    pub observations: usize,
    pub free_parameters: usize,
    /// RMS error per observation before and after (mm or px).
    pub initial_rms: f64,
    pub final_rms: f64,
    pub iterations: usize,
    pub termination: Termination,
    /// Parameters this stage held at their starting values because its data could not
    /// determine them (adaptation only; see [`adapt`]).
    pub held: Vec<String>,
    /// The camera prior's scale and consistency, for a stage that had one.
    pub prior: Option<PriorFit>,
    /// With compliance: the largest change of a joint's bend (rad) between the torques the
    /// stage was last fitted with and its fitted chain's, when [`MAX_TORQUE_REFITS`] ran out
    /// before the bends settled ([`Calibration::warnings`] reports it); `None` otherwise.
    pub unsettled_bend: Option<f64>,
}

/// A fitted model, its uncertainty and how it was obtained.
#[derive(Clone, Debug)]
pub struct Calibration {
    pub model: Model,
    pub stages: Vec<StageReport>,
    /// Covariance over `model`'s full parameter vector (zero rows for pinned parameters).
    pub covariance: Option<DMatrix<f64>>,
    pub pinned: Vec<bool>,
}

impl Calibration {
    /// What the fit suggests is wrong with its input, as text: the model's unit warnings
    /// (`Model::unit_warnings`), a stage whose bends had not settled (`StageReport::
    /// unsettled_bend`), then the deadbands and the compliances fitted below zero.
    /// Neither can be negative in an arm; the fit makes them so where the input contradicts
    /// the data (approach sides of the wrong sign, masses or a direction of gravity that
    /// are not the arm's), and would otherwise absorb the contradiction silently. A
    /// parameter is named when it alone is [`CONTRADICTED`] σ below zero; else the family
    /// is, when its precision-weighted mean is (each joint's sag alone may be a few σ, as
    /// on the simulated Nico arm: 3.5σ).
    pub fn warnings(&self) -> Vec<String> {
        let mut out = self.model.unit_warnings();
        for (stage, change) in self.stages.iter().filter_map(|s| Some((s.name, s.unsettled_bend?))) {
            out.push(format!(
                "{stage}: the bends had not settled after {MAX_TORQUE_REFITS} refits (a joint's bend still moved by {change:.1e} rad), so the compliances fit torques the model does not predict; are the masses and the direction of gravity the arm's?"
            ));
        }
        let Some(cov) = &self.covariance else { return out };
        let chain = &self.model.chain;
        let backlash: Vec<usize> = (0..chain.backlash.len()).map(|j| chain.backlash_index(j)).collect();
        let compliance: Vec<usize> = (0..chain.compliance.len()).map(|j| chain.compliance_index(j)).collect();
        let families = [
            (&backlash, "backlash", "a deadband cannot be negative; the data contradict the approach sides given (are they the signs of the readings' own motion?)"),
            (&compliance, "compliance", "a joint cannot stiffen under load; the data contradict the masses or the direction of gravity given (down is where gravity pulls, in the world frame)"),
        ];
        let value = |i: usize| {
            if backlash.contains(&i) {
                chain.backlash[i - backlash[0]]
            } else {
                chain.compliance[i - compliance[0]]
            }
        };
        for (indices, name, why) in families {
            let free: Vec<usize> =
                indices.iter().copied().filter(|&i| !self.pinned[i] && cov[(i, i)] > 0.0).collect();
            let below: Vec<String> = free
                .iter()
                .filter(|&&i| value(i) < -CONTRADICTED * cov[(i, i)].sqrt())
                .map(|&i| {
                    format!(
                        "{} = {:.4e} ± {:.1e}",
                        self.model.parameter_name(i),
                        value(i),
                        cov[(i, i)].sqrt()
                    )
                })
                .collect();
            if !below.is_empty() {
                out.push(format!("{}: {why}", below.join(", ")));
                continue;
            }
            // w·v over its σ, w the precisions: the family's best single estimate of "how negative".
            let w: Vec<f64> = free.iter().map(|&i| 1.0 / cov[(i, i)]).collect();
            let mean: f64 = free.iter().zip(&w).map(|(&i, w)| w * value(i)).sum();
            let var: f64 = free
                .iter()
                .zip(&w)
                .flat_map(|(&a, wa)| free.iter().zip(&w).map(move |(&b, wb)| wa * wb * cov[(a, b)]))
                .sum();
            if var > 0.0 && mean < -CONTRADICTED * var.sqrt() {
                out.push(format!(
                    "the {name} values are {:.1}σ below zero together: {why}",
                    -mean / var.sqrt()
                ));
            }
        }
        out
    }
}

/// σ multiples below zero at which a fitted deadband or compliance contradicts the input:
/// at 4σ a correct input raises it once in 30,000 parameters.
const CONTRADICTED: f64 = 4.0;

/// Calibrates from no prior model (CPA, then the refinements).
pub fn calibrate(
    samples: &[Sample],
    joints: usize,
    cameras: Option<&[Camera]>,
    opts: &Options,
) -> Result<Calibration, CalibError> {
    match calibrate_once(samples, joints, cameras, opts) {
        // The link forms are CPA's choice, not the arm's: where plain DH cannot be
        // identified, the same geometry in Hayati's form for nearly parallel axes with a far
        // normal (`cpa::far_normal`) may be. The first refusal stands if that is no better.
        Err(refused @ CalibError::Unidentifiable { .. }) if !opts.cpa.hayati_far_normals => {
            let cpa = cpa::CpaOptions { hayati_far_normals: true, ..opts.cpa };
            calibrate_once(samples, joints, cameras, &Options { cpa, ..opts.clone() }).map_err(|_| refused)
        }
        result => result,
    }
}

fn calibrate_once(
    samples: &[Sample],
    joints: usize,
    cameras: Option<&[Camera]>,
    opts: &Options,
) -> Result<Calibration, CalibError> {
    validate(samples, joints, cameras)?;
    let points = measured_points(samples, cameras);
    if points.iter().all(Option::is_none) {
        return Err(CalibError::NoPoints(why_no_points(samples, cameras)));
    }
    opts.progress.stage(CPA_STAGE);
    let cpa = cpa::analyse(samples, &points, joints, &opts.cpa)?;
    let mut model = Model { chain: cpa.chain, cameras: cameras.map(<[Camera]>::to_vec).unwrap_or_default() };
    let (readings, pixel_data) = pixel_observations(samples);
    if opts.backlash {
        model.chain.backlash = vec![0.0; joints];
    }
    if let Some(loads) = &opts.compliance {
        check_loads(loads, joints)?;
        model.chain.compliance = vec![0.0; joints];
        model.chain.loads = Some(loads.clone());
    }
    let gauge = model.gauge_pins(opts.cpa.parallel_tolerance);
    let user = resolve_pins(&model.parameter_names(), &opts.pins).map_err(CalibError::UnknownPin)?;
    let mut pinned: Vec<bool> = gauge.iter().zip(&user).map(|(g, u)| *g || *u).collect();
    let full_model = opts.full_model && !model.cameras.is_empty() && !pixel_data.is_empty();
    // The compliances are learnt in the last stage, their torques from the stage before:
    // CPA's axes are too rough to tell a joint gravity does not load (`unloaded_compliance`).
    let compliance: Vec<usize> =
        (0..model.chain.compliance.len()).map(|j| model.chain.compliance_index(j)).collect();
    let mut unseen = unreversed_backlash(&model.chain, &readings);
    if !full_model {
        unseen.extend(unloaded_compliance(&model.chain, &readings));
    }
    let mut held: Vec<String> =
        unseen.iter().filter(|&&i| !pinned[i]).map(|&i| model.parameter_name(i)).collect();
    unseen.iter().for_each(|&i| pinned[i] = true);
    let mut pinned_3d = pinned.clone();
    if full_model {
        compliance.iter().for_each(|&i| pinned_3d[i] = true);
    }

    let point_data: Vec<PointObservation> = points
        .iter()
        .zip(&readings)
        .filter_map(|(p, r)| p.map(|point| PointObservation { reading: r.clone(), point }))
        .collect();
    let cdim = model.chain.dim();
    opts.progress.stage("3D refinement");
    // With pixels to follow, the 3D fit only starts the full model: converged loosely, on
    // at most `START_POINTS` of the points, evenly spread over the samples.
    let solver_3d = solver_for(opts.loss_3d, full_model);
    let stride = if full_model { point_data.len().div_ceil(START_POINTS) } else { 1 };
    let point_data: Vec<PointObservation> = point_data.into_iter().step_by(stride.max(1)).collect();
    let (chain, stage, report) =
        refine_points_by(&model.chain, &point_data, &pinned_3d[..cdim], &solver_3d, "3D refinement")?;
    model.chain = chain;
    let mut stages = vec![stage];
    let mut covariance = report.full_covariance(cdim).map(|c| embed(&c, model.dim()));

    if full_model {
        let unloaded = unloaded_compliance(&model.chain, &readings);
        held.extend(unloaded.iter().filter(|&&i| !pinned[i]).map(|&i| model.parameter_name(i)));
        unloaded.iter().for_each(|&i| pinned[i] = true);
        let stage = if opts.camera_prior.is_some() { FULL_PRIOR_STAGE } else { FULL_STAGE };
        opts.progress.stage(stage);
        let fit = |readings: &[Reading]| match &opts.camera_prior {
            Some(prior) => refine_pixels_with_camera_prior(
                &model,
                readings,
                &pixel_data,
                &pinned,
                opts.loss_2d,
                &prior.rows(&model),
                opts.prior_scale,
                stage,
            ),
            None => refine_pixels(&model, readings, &pixel_data, &pinned, opts.loss_2d, None, stage),
        };
        // Borrowed as given without compliance: a million readings are not copied.
        let mut loaded = loaded(&model.chain, &readings);
        let (mut m, mut stage, mut report) = fit(&loaded)?;
        // The fit held the gravity torques of the chain it started from; the pixels move
        // the geometry (a 3D fit through stereo is off by mm), so the fitted chain's torques
        // differ, and it would predict with those. Fit again from the same start (the
        // camera prior stays centred on the given cameras) with the fitted chain's torques,
        // until the bends settle.
        for _ in 0..MAX_TORQUE_REFITS {
            if bend_change(&loaded, &m.chain) <= BENDS_SETTLED {
                break;
            }
            loaded = torques_of(&m.chain, &readings).into();
            let (again, next, rep) = fit(&loaded)?;
            stage = StageReport { iterations: stage.iterations + next.iterations, ..next };
            (m, report) = (again, rep);
        }
        let change = bend_change(&loaded, &m.chain);
        stage.unsettled_bend = (change > BENDS_SETTLED).then_some(change);
        model = m;
        stages.push(stage);
        covariance = report.full_covariance(model.dim());
    }
    stages.iter_mut().for_each(|s| s.held.extend(held.iter().cloned()));
    Ok(Calibration { model, stages, covariance, pinned })
}

/// The backlash parameters of `chain` no data can determine: a joint seen approached from
/// one side only (or from neither) shifts every one of its angles by the same `b/2`, which
/// its encoder offset already does. They are held at their start and named in the stages'
/// `held`, so that a joint that never reversed is reported instead of refused.
fn unreversed_backlash(chain: &Chain, readings: &[Reading]) -> Vec<usize> {
    (0..chain.backlash.len())
        .filter(|&j| {
            let side = |s: i8| readings.iter().any(|r| r.approach.get(j) == Some(&s));
            !(side(1) && side(-1))
        })
        .map(|j| chain.backlash_index(j))
        .collect()
}

/// The compliance parameters of `chain` the data cannot determine: a joint whose gravity
/// torque is the same at every sample (an axis along gravity has none) bends every angle by
/// the same amount, which its encoder offset already does. Held at 0 and named as
/// [`unreversed_backlash`]. The torques are those of the chain the stage before gave, whose
/// axes are off by a fraction of a degree to a degree, so "the same" is relative: a joint
/// whose torque varies by less than [`UNLOADED`] of the most varying joint's. Measured: the
/// simulated Nico arm with gravity exactly along its first axis shows 6 % on that axis
/// after the 3D refinement (`sim/tests/extended_model.rs`).
fn unloaded_compliance(chain: &Chain, readings: &[Reading]) -> Vec<usize> {
    let torques: Vec<Vec<f64>> = readings.iter().map(|r| chain.gravity_torques(&r.q, &r.approach)).collect();
    let spread: Vec<f64> = (0..chain.compliance.len())
        .map(|j| {
            let (lo, hi) = torques
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), t| (lo.min(t[j]), hi.max(t[j])));
            hi - lo
        })
        .collect();
    let most = spread.iter().copied().fold(0.0, f64::max);
    (0..chain.compliance.len())
        .filter(|&j| spread[j] <= UNLOADED * most)
        .map(|j| chain.compliance_index(j))
        .collect()
}

/// Most refits of the full model with the torques of the chain it fitted (the comment in
/// `calibrate_once` says why); each starts from the same model, with the last fit's torques.
const MAX_TORQUE_REFITS: usize = 4;

/// The largest difference, over readings and joints, between `fitted`'s bends under its own
/// gravity torques and under the torques of `loaded`, which it was fitted with (rad; 0
/// without compliance).
fn bend_change(loaded: &[Reading], fitted: &Chain) -> f64 {
    loaded
        .iter()
        .flat_map(|r| {
            let after = fitted.gravity_torques(&r.q, &r.approach);
            let bends: Vec<f64> = r
                .torque
                .iter()
                .zip(&after)
                .zip(&fitted.compliance)
                .map(|((b, a), c)| (c * (a - b)).abs())
                .collect();
            bends
        })
        .fold(0.0, f64::max)
}

/// The bends have settled when [`bend_change`] is at most this: 1e-5 rad, 2″, 3 µm at a
/// 300 mm lever.
const BENDS_SETTLED: f64 = 1e-5;

/// See [`unloaded_compliance`]: at equal stiffness such a joint bends by at most a tenth
/// of the most loaded joint's bend, which is itself a fraction of a degree.
const UNLOADED: f64 = 0.1;

/// [`Loads::check`] worded as a calibration error.
fn check_loads(loads: &Loads, joints: usize) -> Result<(), CalibError> {
    loads.check(joints).map_err(|f| CalibError::Loads(format!("{}: {}", f.field, f.reason)))
}

/// The most points the 3D refinement fits when the full model follows it. That fit is only
/// the full model's start, and 10⁵ points already place it far closer to its optimum than
/// the pixels then move it; at 10⁶ samples the other 9·10⁵ cost a third of the calibration
/// (docs/benchmarks.md).
const START_POINTS: usize = 100_000;

/// The stages of [`calibrate`] as [`Progress`] hears of them; CPA has no `StageReport`.
const CPA_STAGE: &str = "Circle Point Analysis";
const FULL_STAGE: &str = "full-model refinement";
const FULL_PRIOR_STAGE: &str = "full-model refinement (camera prior)";

/// Retrains an initialised model on new samples (a gripped tool, a knocked camera): first
/// only what one change would move, then everything, held to the earlier fit by its
/// covariance as a prior except where the change was found. The changes tried are a grip
/// (the end-effector point and the last joint's offset, its angular position) and, with
/// pixels, each camera knocked (its pose; see [`change_hypotheses`]); the one whose fit
/// explains the new pixels best, by BIC, is taken. Without it a knocked camera was held by
/// the earlier fit's tight covariance where it had been, the "tool" absorbed part of the
/// error, and the daemon promoted model after model without regaining its accuracy.
pub fn adapt(
    previous: &Model,
    covariance: Option<&DMatrix<f64>>,
    samples: &[Sample],
    opts: &Options,
) -> Result<Calibration, CalibError> {
    let joints = previous.chain.joint_count();
    let cams = (!previous.cameras.is_empty()).then_some(previous.cameras.as_slice());
    validate(samples, joints, cams)?;
    let mut model = previous.clone();
    if let Some(mass) = opts.tool_mass {
        let bends = !model.chain.compliance.is_empty();
        let Some(loads) = model.chain.loads.as_mut().filter(|_| bends) else {
            return Err(CalibError::Loads(
                "a tool mass bends only a model with compliance (calibrate --link-masses)".into(),
            ));
        };
        loads.tool_mass = mass;
        check_loads(loads, joints)?;
    }
    let gauge = model.gauge_pins(opts.cpa.parallel_tolerance);
    let user = resolve_pins(&model.parameter_names(), &opts.pins).map_err(CalibError::UnknownPin)?;
    let pinned: Vec<bool> = gauge.iter().zip(&user).map(|(g, u)| *g || *u).collect();
    let last = joints - 1;
    let tool_params =
        [Chain::joint_index(last, OFFSET), model.chain.tool_index(0), model.chain.tool_index(2)];
    let only_tool: Vec<bool> = (0..model.dim()).map(|i| pinned[i] || !tool_params.contains(&i)).collect();
    let prior = covariance.and_then(|c| prior_information(c, &pinned, &tool_params));

    let (readings, pixel_data) = pixel_observations(samples);
    let tracked: Vec<PointObservation> = samples
        .iter()
        .zip(&readings)
        .filter_map(|(s, r)| s.point.map(|point| PointObservation { reading: r.clone(), point }))
        .collect();
    let names = model.parameter_names();
    let mut stages = Vec::new();
    let (cov, final_pins);
    if !tracked.is_empty() {
        let cdim = model.chain.dim();
        opts.progress.stage("tool");
        let (chain, stage, _, _) = holding_unidentifiable(&only_tool[..cdim], &names, |pins| {
            refine_points(&model.chain, &tracked, pins, opts.loss_3d, "tool")
        })?;
        model.chain = chain;
        stages.push(stage);
        let chain_prior = prior.as_ref().map(|s| s.columns(0, cdim).into_owned());
        opts.progress.stage(if chain_prior.is_some() {
            "all parameters (with prior)"
        } else {
            "all parameters"
        });
        let (chain, stage, report, pins) = holding_unidentifiable(&pinned[..cdim], &names, |pins| {
            refine_points_with_prior(&model.chain, &tracked, pins, opts.loss_3d, chain_prior.clone())
        })?;
        model.chain = chain;
        stages.push(stage);
        cov = report.full_covariance(cdim).map(|c| embed(&c, model.dim()));
        final_pins = pins.into_iter().chain(pinned[cdim..].iter().copied()).collect();
    } else if !pixel_data.is_empty() && !model.cameras.is_empty() {
        let (mut best, mut refused) = (None::<(f64, Model, StageReport, Vec<usize>)>, None);
        for (name, changed) in change_hypotheses(&model, &pinned, &tool_params) {
            let only: Vec<bool> = (0..model.dim()).map(|i| pinned[i] || !changed.contains(&i)).collect();
            opts.progress.stage(name);
            match holding_unidentifiable(&only, &names, |pins| {
                refine_pixels(&model, &readings, &pixel_data, pins, opts.loss_2d, None, name)
            }) {
                Ok((m, stage, _, pins)) => {
                    let bic = bic(&stage, pins.iter().filter(|p| !**p).count());
                    if best.as_ref().is_none_or(|b| bic < b.0) {
                        best = Some((bic, m, stage, changed));
                    }
                }
                Err(e) => {
                    refused.get_or_insert(e);
                }
            }
        }
        // With no change identifiable, the tool's reason (tried first) is the error.
        let (_, m, stage, changed) = match (best, refused) {
            (Some(b), _) => b,
            (None, e) => return Err(e.expect("the tool is always tried")),
        };
        let prior = covariance.and_then(|c| prior_information(c, &pinned, &changed));
        model = m;
        stages.push(stage);
        let all = "all parameters (with prior)";
        opts.progress.stage(all);
        let (m, stage, report, pins) = holding_unidentifiable(&pinned, &names, |pins| {
            refine_pixels(&model, &readings, &pixel_data, pins, opts.loss_2d, prior.clone(), all)
        })?;
        model = m;
        stages.push(stage);
        cov = report.full_covariance(model.dim());
        final_pins = pins;
    } else {
        return Err(CalibError::NoPoints(why_no_points(samples, Some(&model.cameras))));
    }
    Ok(Calibration { model, stages, covariance: cov, pinned: final_pins })
}

/// Runs an adaptation stage with `pinned`; while the stage finds a parameter its data cannot
/// determine, holds that parameter at its starting value (the earlier model's, the best
/// there is) and runs again, recording it in the stage's `held`. A tool gripped along the
/// wrist axis, for example, makes the last joint's offset invisible; refusing the whole
/// adaptation for it would leave the robot with a model that ignores the tool.
fn holding_unidentifiable<X>(
    pinned: &[bool],
    names: &[String],
    mut stage: impl FnMut(&[bool]) -> Result<(X, StageReport, Report), CalibError>,
) -> Result<(X, StageReport, Report, Vec<bool>), CalibError> {
    let mut pins = pinned.to_vec();
    let mut held = Vec::new();
    loop {
        match stage(&pins) {
            Ok((x, mut report, lm)) => {
                report.held = held;
                return Ok((x, report, lm, pins));
            }
            Err(CalibError::Unidentifiable { stage, parameters, reason }) => {
                match parameters.first().and_then(|p| names.iter().position(|n| n == p)) {
                    Some(i) if !pins[i] => {
                        pins[i] = true;
                        held.push(names[i].clone());
                    }
                    _ => return Err(CalibError::Unidentifiable { stage, parameters, reason }),
                }
            }
            Err(e) => return Err(e),
        }
    }
}

/// Stage names of the changes [`adapt`] tries, camera by camera (more cameras share the last).
const CAMERA_MOVED: [&str; 4] = ["camera 1 moved", "camera 2 moved", "camera 3 moved", "camera k moved"];

/// The changes [`adapt`] tries, each a stage name and the parameters it frees: the tool
/// (`tool_params`) and, per camera, its pose. Camera 1's pose is the world frame (the
/// gauge), so camera 1 knocked moves everything else in it: the arm's base and the other
/// cameras' poses. Pinned parameters stay pinned.
fn change_hypotheses(
    model: &Model,
    pinned: &[bool],
    tool_params: &[usize],
) -> Vec<(&'static str, Vec<usize>)> {
    let pose = |k: usize| {
        let o = model.camera_offset(k);
        (o + CAMERA_ROTATION..o + CAMERA_DIM).collect::<Vec<_>>()
    };
    let free = |v: Vec<usize>| v.into_iter().filter(|&i| !pinned[i]).collect::<Vec<_>>();
    let mut out = vec![("tool", tool_params.to_vec())];
    for k in 0..model.cameras.len() {
        let changed = if k == 0 {
            (0..BASE_DIM).chain((1..model.cameras.len()).flat_map(pose)).collect()
        } else {
            pose(k)
        };
        out.push((CAMERA_MOVED[k.min(CAMERA_MOVED.len() - 1)], free(changed)));
    }
    out
}

/// Bayesian information criterion of a pixel stage with `free` parameters: `n·ln(RSS/n) +
/// free·ln(n)` over the n pixel coordinates. The changes free 3 to 11 parameters; the
/// penalty keeps one that frees more from winning on noise alone.
fn bic(stage: &StageReport, free: usize) -> f64 {
    let n = 2.0 * stage.observations as f64;
    let rss = stage.final_rms.powi(2) * stage.observations as f64;
    n * (rss / n).max(f64::MIN_POSITIVE).ln() + free as f64 * n.ln()
}

/// LM of the chain against 3D points.
pub fn refine_points(
    chain: &Chain,
    data: &[PointObservation],
    pinned: &[bool],
    loss: Loss,
    stage: &'static str,
) -> Result<(Chain, StageReport, Report), CalibError> {
    refine_points_by(chain, data, pinned, &solver(loss), stage)
}

/// [`refine_points`] with the solver's settings given.
fn refine_points_by(
    chain: &Chain,
    data: &[PointObservation],
    pinned: &[bool],
    opts: &lm::Options,
    stage: &'static str,
) -> Result<(Chain, StageReport, Report), CalibError> {
    let data = loaded_points(chain, data);
    let problem = PointProblem { chain: chain.clone(), data: &data };
    let names: Vec<String> = (0..chain.dim()).map(|i| chain.parameter_name(i)).collect();
    let (p, st, rep) = run_stage(problem, pinned, &names, opts, stage)?;
    Ok((p.chain, st, rep))
}

fn refine_points_with_prior(
    chain: &Chain,
    data: &[PointObservation],
    pinned: &[bool],
    loss: Loss,
    prior: Option<DMatrix<f64>>,
) -> Result<(Chain, StageReport, Report), CalibError> {
    let Some(s) = prior else {
        return refine_points(chain, data, pinned, loss, "all parameters");
    };
    let names: Vec<String> = (0..chain.dim()).map(|i| chain.parameter_name(i)).collect();
    let data = loaded_points(chain, data);
    let problem = WithPrior::new(PointProblem { chain: chain.clone(), data: &data }, s);
    let (p, st, rep) = run_stage(problem, pinned, &names, &solver(loss), "all parameters (with prior)")?;
    Ok((p.inner.chain, st, rep))
}

/// LM of the whole model against pixels, optionally with a prior (rows of `S`, `SᵀS` the
/// information over the model's parameters).
pub fn refine_pixels(
    model: &Model,
    readings: &[Reading],
    data: &[PixelObservation],
    pinned: &[bool],
    loss: Loss,
    prior: Option<DMatrix<f64>>,
    stage: &'static str,
) -> Result<(Model, StageReport, Report), CalibError> {
    let names = model.parameter_names();
    let readings = loaded(&model.chain, readings);
    let problem = ImageProblem { model: model.clone(), readings: &readings, data };
    match prior {
        None => {
            let (p, st, rep) = run_stage(problem, pinned, &names, &solver(loss), stage)?;
            Ok((p.model, st, rep))
        }
        Some(s) => {
            let (p, st, rep) = run_stage(WithPrior::new(problem, s), pinned, &names, &solver(loss), stage)?;
            Ok((p.inner.model, st, rep))
        }
    }
}

/// LM of the whole model against pixels, held to the given cameras by `prior` (rows `S` in
/// units of the stated σ, as `CameraPrior::rows` makes them), at the stated scale or at the
/// scale the data support.
///
/// The pixels and the prior are two groups of observations whose variances are unknown up
/// to their stated ratio: the pixel noise is whatever the detector gives, and a real
/// calibration is often worse than the σ it reports. Both are estimated from the fit by
/// variance components (Förstner 1979): a group's variance is its weighted squared
/// residual over its redundancy, the part of its observations the other group checks
/// (`rᵍ = nᵍ − tr(N⁻¹·Nᵍ)`). The prior's σ factor may fall to [`MIN_PRIOR_SCALE`] where the
/// data agree with the prior better than stated, and rises without bound where they do
/// not; the pixel σ is taken robustly (the
/// median squared residual), so gross detection errors do not loosen the pixels. The fit is
/// repeated, warm-started, until the weights settle.
#[allow(clippy::too_many_arguments)]
pub fn refine_pixels_with_camera_prior(
    model: &Model,
    readings: &[Reading],
    data: &[PixelObservation],
    pinned: &[bool],
    loss: Loss,
    prior: &DMatrix<f64>,
    scale: PriorScale,
    stage: &'static str,
) -> Result<(Model, StageReport, Report), CalibError> {
    /// Rounds of re-weighting; the weights change by well under 1 % after a few.
    const ROUNDS: usize = 12;
    let names = model.parameter_names();
    let groups = prior_row_groups(model, prior);
    // The first round weighs the pixels as 1 px noise: the prior's rows as stated.
    let mut weights = [1.0; PRIOR_GROUPS.len()];
    let readings = loaded(&model.chain, readings);
    let problem =
        WithPrior::new(ImageProblem { model: model.clone(), readings: &readings, data }, prior.clone());
    // Identifiability is the data's, checked once: the rounds after the first change only
    // the prior's weights, and each starts from the normal equations where the last ended.
    let (mut problem, mut st, mut report) =
        run_stage(problem, pinned, &names, &solver_for(loss, true), stage)?;
    let (initial_rms, mut iterations, mut last) = (st.initial_rms, st.iterations, false);
    for round in 1.. {
        let mut fit = prior_consistency(&problem, prior, &groups, &weights, &report);
        if scale == PriorScale::Stated {
            fit.scale = [1.0; PRIOR_GROUPS.len()];
        }
        if last {
            st.initial_rms = initial_rms;
            st.iterations = iterations;
            st.prior = Some(fit);
            return Ok((problem.inner.model, st, report));
        }
        let next: [f64; PRIOR_GROUPS.len()] = std::array::from_fn(|g| fit.pixel_sigma / fit.scale[g]);
        let settled = next.iter().zip(&weights).all(|(n, w)| (n / w - 1.0).abs() < 0.01);
        let factors: Vec<f64> = groups.iter().map(|&g| next[g] / weights[g]).collect();
        let mut start = report.normal.clone();
        problem.rescale_prior(&factors, &mut start, &report.free);
        weights = next;
        // The last round runs at the weights that settled, converged as any stage is; the
        // ones before only start it. Each starts damped as the last ended, at most as a
        // fresh fit.
        last = settled || round + 1 == ROUNDS;
        let damping = report.damping.min(solver(loss).initial_damping);
        let opts = lm::Options { initial_damping: damping, ..solver_for(loss, !last) };
        report = lm::solve_from(&mut problem, pinned, &opts, start);
        iterations += report.iterations;
        st = stage_report(stage, initial_rms, &report);
    }
    unreachable!("the loop returns in its last round")
}

/// The smallest σ multiplier the data may give a prior group. Calibration tools state
/// conservative σ (ecoself's own stereo calibration, and a chessboard-grade σ for cameras
/// that are in fact exact), and a prior held at a pessimistic σ lets the pixels pull the
/// cameras along the depth scale they barely see: the Nico arm with exact cameras lost
/// 2.3× in 3D with the factor floored at 1. Below 1/2 the estimate rests on too little
/// redundancy to be believed (a group's χ² over a few degrees of freedom), and the prior
/// would be trusted far beyond what its maker claimed.
pub const MIN_PRIOR_SCALE: f64 = 0.5;

/// The `PRIOR_GROUPS` entry of each prior row (a row of `CameraPrior::rows` constrains one
/// camera parameter).
fn prior_row_groups(model: &Model, prior: &DMatrix<f64>) -> Vec<usize> {
    let first = model.camera_offset(0);
    prior
        .row_iter()
        .map(|row| {
            let col = row.iter().position(|v| *v != 0.0).unwrap_or(first);
            prior_group(col.saturating_sub(first) % CAMERA_DIM)
        })
        .collect()
}

/// The variance components of a fit held to a camera prior whose rows of group `g` carry
/// `weights[g]` (pixels weigh 1): the pixel σ, and per group the prior's χ², redundancy and
/// the σ multiplier that makes it consistent (≥ [`MIN_PRIOR_SCALE`]; 1 where the data cannot
/// check it).
fn prior_consistency(
    problem: &WithPrior<ImageProblem<'_>>,
    prior: &DMatrix<f64>,
    groups: &[usize],
    weights: &[f64; PRIOR_GROUPS.len()],
    report: &Report,
) -> PriorFit {
    const G: usize = PRIOR_GROUPS.len();
    let residual = prior * problem.displacement();
    let (mut chi2, mut trace) = ([0.0; G], [0.0; G]);
    let mut rows = [0usize; G];
    for (row, &g) in groups.iter().enumerate() {
        chi2[g] += residual[row].powi(2);
        rows[g] += 1;
    }
    // tr(N⁻¹·Nᵍ) over the free parameters, with N⁻¹ = covariance / σ̂² and Nᵍ = w²·SᵍᵀSᵍ.
    let checked = report.covariance.as_ref().filter(|_| report.residual_variance > 0.0);
    if let Some(cov) = checked {
        let s = prior.select_columns(&report.free);
        for (row, &g) in groups.iter().enumerate() {
            let v = s.row(row);
            trace[g] += weights[g].powi(2) * (v * cov * v.transpose())[(0, 0)] / report.residual_variance;
        }
    }
    let redundancy: [f64; G] =
        std::array::from_fn(|g| if checked.is_some() { (rows[g] as f64 - trace[g]).max(0.0) } else { 0.0 });
    // Below one row's worth of redundancy the χ² says nothing about the prior.
    let scale = std::array::from_fn(|g| {
        if redundancy[g] >= 1.0 {
            (chi2[g] / redundancy[g]).sqrt().max(MIN_PRIOR_SCALE)
        } else {
            1.0
        }
    });
    let mut squared = Vec::new();
    problem.inner.visit(false, &mut |b| squared.push(b.residuals.iter().map(|r| r * r).sum::<f64>()));
    // The median of a 2-D Gaussian residual's squared norm is 2·ln 2·σ²; the pixels' own
    // redundancy (their count less the parameters they determine) corrects for the fit.
    let median = crate::stats::median(squared);
    let determined = report.free.len() as f64 - trace.iter().sum::<f64>();
    let m = problem.inner.residual_count() as f64;
    let pixel_sigma = (median / (2.0 * std::f64::consts::LN_2) * m / (m - determined).max(1.0)).sqrt();
    PriorFit { scale, chi2, redundancy, pixel_sigma: pixel_sigma.max(1e-6) }
}

/// The solver's settings for a stage robust by `loss`.
fn solver(loss: Loss) -> lm::Options {
    lm::Options { loss, ..lm::Options::default() }
}

/// The settings for a fit that may only start another (`starts_another`: the 3D fit before
/// the full model, a camera prior's re-weighting rounds before the last): it stops once a step
/// lowers the cost by less than a thousandth of σ̂², its parameters then within a few
/// hundredths of their standard error of its optimum, which the next fit leaves anyway.
/// Converged as tightly as a final fit, these took two thirds of a large calibration's
/// iterations (docs/benchmarks.md).
fn solver_for(loss: Loss, starts_another: bool) -> lm::Options {
    let opts = solver(loss);
    if starts_another {
        lm::Options { significance: 1e-3, ..opts }
    } else {
        opts
    }
}

/// Checks identifiability, solves, and reports. The reported RMS ignores prior rows.
fn run_stage<P: Problem>(
    mut problem: P,
    pinned: &[bool],
    names: &[String],
    opts: &lm::Options,
    stage: &'static str,
) -> Result<(P, StageReport, Report), CalibError> {
    let m = problem.residual_count();
    let free: Vec<usize> = (0..pinned.len()).filter(|&i| !pinned[i]).collect();
    // Prior rows count: they are information too.
    if m < free.len() {
        return Err(CalibError::TooFewObservations { stage, residuals: m, parameters: free.len() });
    }
    let (plain, weighted) = lm::plain_and_weighted_normal_equations(&problem, &free, opts.loss);
    identify::check(&plain.jtj, &free, names).map_err(|u| CalibError::Unidentifiable {
        stage,
        parameters: u.parameters,
        reason: u.reason,
    })?;
    let initial_rms = rms(&plain.evaluation);
    let report = lm::solve_from(&mut problem, pinned, opts, weighted);
    let st = stage_report(stage, initial_rms, &report);
    Ok((problem, st, report))
}

/// The RMS per observation, prior rows left out.
fn rms(e: &lm::Evaluation) -> f64 {
    (e.observation_squares / e.observations as f64).sqrt()
}

/// What a stage that started at `initial_rms` reports of its solve.
fn stage_report(stage: &'static str, initial_rms: f64, report: &Report) -> StageReport {
    StageReport {
        name: stage,
        observations: report.final_evaluation.observations,
        free_parameters: report.free.len(),
        initial_rms,
        final_rms: rms(&report.final_evaluation),
        iterations: report.iterations,
        termination: report.termination,
        held: Vec::new(),
        prior: None,
        unsettled_bend: None,
    }
}

/// Square root of the prior information over the free parameters a grip does not touch:
/// the marginal covariance of those parameters, inverted. Parameters the earlier fit did
/// not estimate (zero variance) get no prior.
fn prior_information(cov: &DMatrix<f64>, pinned: &[bool], released: &[usize]) -> Option<DMatrix<f64>> {
    let dim = cov.nrows();
    let keep: Vec<usize> =
        (0..dim).filter(|&i| !pinned[i] && !released.contains(&i) && cov[(i, i)] > 0.0).collect();
    if keep.is_empty() {
        return None;
    }
    // Floor (σ ≥ 1e-5 mm or rad): a fit to exact data reports zero covariance, which as a
    // prior would be infinitely stiff and numerically singular.
    let marginal = DMatrix::from_fn(keep.len(), keep.len(), |a, b| {
        cov[(keep[a], keep[b])] + if a == b { 1e-10 } else { 0.0 }
    });
    let info = marginal.cholesky()?.inverse();
    let l = info.cholesky()?.l();
    let mut s = DMatrix::zeros(keep.len(), dim);
    for (a, _) in keep.iter().enumerate() {
        for (b, &col) in keep.iter().enumerate() {
            s[(a, col)] = l[(b, a)];
        }
    }
    Some(s)
}

fn embed(c: &DMatrix<f64>, dim: usize) -> DMatrix<f64> {
    let mut out = DMatrix::zeros(dim, dim);
    out.view_mut((0, 0), (c.nrows(), c.ncols())).copy_from(c);
    out
}

fn validate(samples: &[Sample], joints: usize, cameras: Option<&[Camera]>) -> Result<(), CalibError> {
    for (k, s) in samples.iter().enumerate() {
        if s.q.len() != joints {
            return Err(CalibError::WrongJointCount { sample: k, found: s.q.len(), expected: joints });
        }
        if s.q.iter().any(|q| !q.is_finite()) {
            return Err(CalibError::NonFinite { sample: k, field: "joint reading" });
        }
        if s.point.is_some_and(|p| !p.iter().all(|c| c.is_finite())) {
            return Err(CalibError::NonFinite { sample: k, field: "3D point" });
        }
        if s.pixels.iter().flatten().any(|p| !(p.x.is_finite() && p.y.is_finite())) {
            return Err(CalibError::NonFinite { sample: k, field: "pixel" });
        }
        if s.views() > 0 {
            let n = cameras.map_or(0, <[Camera]>::len);
            if n == 0 {
                return Err(CalibError::NoCameras);
            }
            if s.pixels.len() > n {
                return Err(CalibError::WrongCameraCount { sample: k, found: s.pixels.len(), expected: n });
            }
        }
    }
    Ok(())
}

/// The 3D point of each sample: the tracker's when present, else triangulated. A
/// triangulated point whose views disagree (reprojection error over 3 px and over five
/// times the median) is dropped: one camera saw something else, and a CPA circle would
/// be bent by it.
pub fn measured_points(samples: &[Sample], cameras: Option<&[Camera]>) -> Vec<Option<Vector3<f64>>> {
    let triangulated: Vec<Option<(Vector3<f64>, f64)>> = samples
        .iter()
        .map(|s| {
            let cams = cameras?;
            let views: Vec<_> =
                s.pixels.iter().enumerate().filter_map(|(c, p)| p.map(|p| (&cams[c], p))).collect();
            let x = triangulate(&views)?;
            let err = views
                .iter()
                .map(|(c, p)| c.project(&x).map_or(f64::INFINITY, |q| (q - p).norm_squared()))
                .sum::<f64>()
                / views.len() as f64;
            Some((x, err.sqrt()))
        })
        .collect();
    let mut errors: Vec<f64> = triangulated.iter().flatten().map(|(_, e)| *e).collect();
    errors.sort_by(f64::total_cmp);
    let limit = errors.get(errors.len() / 2).map_or(f64::INFINITY, |m| (5.0 * m).max(3.0));
    samples
        .iter()
        .zip(triangulated)
        .map(|(s, t)| s.point.or_else(|| t.filter(|(_, e)| *e <= limit).map(|(x, _)| x)))
        .collect()
}

/// Why `samples` give no 3D point (none has x,y,z and none triangulates), in the terms of
/// the input: what is missing, or which pixels the cameras cannot have seen.
fn why_no_points(samples: &[Sample], cameras: Option<&[Camera]>) -> String {
    const GIVE: &str = "give x,y,z columns, or pixels seen by two cameras together with a cameras file";
    let seen_twice = samples.iter().filter(|s| s.pixels.iter().flatten().count() >= 2).count();
    let Some(cams) = cameras.filter(|c| !c.is_empty() && seen_twice > 0) else {
        return format!("no sample has x,y,z or pixels in two cameras: {GIVE}");
    };
    let inside = |c: &Camera, p: &Point2<f64>| {
        (0.0..f64::from(c.width)).contains(&p.x) && (0.0..f64::from(c.height)).contains(&p.y)
    };
    let (mut total, mut outside, mut example) = (0, 0, None);
    for (k, s) in samples.iter().enumerate() {
        for (c, p) in s.pixels.iter().enumerate() {
            let (Some(p), Some(cam)) = (p, cams.get(c)) else { continue };
            total += 1;
            if !inside(cam, p) {
                outside += 1;
                example.get_or_insert((k + 1, c + 1, *p, cam.width, cam.height));
            }
        }
    }
    match example {
        Some((k, c, p, w, h)) if 2 * outside > total => format!(
            "{outside} of {total} pixels lie outside their camera's image (sample {k}: camera {c} at ({:.1}, {:.1}) in a {w}×{h} image): are the cameras file and the samples from the same rig?",
            p.x, p.y
        ),
        _ => format!(
            "the pixels of none of the {seen_twice} samples seen by two cameras meet in a point the cameras file allows (rays that miss each other, or behind a camera): are the cameras file and the samples from the same rig?"
        ),
    }
}

/// Every sample's readings and every (sample, camera) pixel, weighted by the data set's
/// typical pixel σ (the median of those the samples give, [`Sample::pixel_sigma`]) over its
/// own: a typical pixel weighs 1, so the robust loss and the noise estimates stay in its
/// pixels, and one whose pose's frames disagreed counts for less. Pixels of a sample
/// without σ weigh 1, as do all where none gives one.
pub fn pixel_observations(samples: &[Sample]) -> (Vec<Reading>, Vec<PixelObservation>) {
    let readings = samples
        .iter()
        .zip(approach_from_order(samples))
        .map(|(s, approach)| Reading { q: s.q.clone(), approach, torque: Vec::new() })
        .collect();
    let sigma = |s: &Sample, c: usize| crate::samples::known_sigma(&s.pixel_sigma, c);
    let seen = samples
        .iter()
        .flat_map(|s| (0..s.pixels.len()).filter(|&c| s.pixels[c].is_some()).map(move |c| (s, c)));
    let known: Vec<f64> = seen.filter_map(|(s, c)| sigma(s, c)).collect();
    let typical = (!known.is_empty()).then(|| crate::stats::median(known));
    let data = samples
        .iter()
        .enumerate()
        .flat_map(|(k, s)| {
            s.pixels.iter().enumerate().filter_map(move |(c, p)| {
                let weight = match (typical, sigma(s, c)) {
                    (Some(t), Some(own)) => t / own,
                    _ => 1.0,
                };
                p.map(|pixel| PixelObservation { sample: k, camera: c, pixel, weight })
            })
        })
        .collect();
    (readings, data)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::{tests::planar_two_link, STANDARD_GRAVITY};

    /// The planar arm straight out along x under gravity along −y, with compliance.
    fn bending_arm() -> Chain {
        let mut c = planar_two_link();
        c.compliance = vec![0.01, 0.02];
        c.loads = Some(Loads { link_masses: vec![0.4, 0.3], tool_mass: 0.5, down: -Vector3::y() });
        c
    }

    #[test]
    fn the_bend_change_is_the_largest_bend_between_the_torques_given_and_the_chains_own() {
        let arm = bending_arm();
        let readings = [Reading { q: vec![0.0, 0.0], approach: Vec::new(), torque: Vec::new() }];
        let loaded = torques_of(&arm, &readings);
        assert_eq!(bend_change(&loaded, &arm), 0.0);
        // Fitted pointing up, the arm carries no torque: each joint's bend changes by all of
        // its bend straight out (link 1's centre at 50 mm, link 2's at 125 mm, the tool at 150).
        let mut up = arm.clone();
        up.joints[0].offset = -std::f64::consts::FRAC_PI_2;
        let g = STANDARD_GRAVITY;
        let bends =
            [0.01 * g * (0.05 * 0.4 + 0.125 * 0.3 + 0.15 * 0.5), 0.02 * g * (0.025 * 0.3 + 0.05 * 0.5)];
        let change = bend_change(&loaded, &up);
        assert!((change - bends[0].max(bends[1])).abs() < 1e-12, "{change} vs {bends:?}");
        // Without compliance nothing bends.
        assert_eq!(bend_change(&readings, &planar_two_link()), 0.0);
    }

    #[test]
    fn bends_left_unsettled_are_a_warning_naming_the_stage() {
        let model = Model { chain: bending_arm(), cameras: Vec::new() };
        let dim = model.dim();
        let stage = |unsettled_bend| StageReport {
            name: FULL_STAGE,
            observations: 100,
            free_parameters: 12,
            initial_rms: 2.0,
            final_rms: 1.0,
            iterations: 40,
            termination: Termination::MaxIterations,
            held: Vec::new(),
            prior: None,
            unsettled_bend,
        };
        let cal = |s| Calibration {
            model: model.clone(),
            stages: vec![s],
            covariance: None,
            pinned: vec![false; dim],
        };
        assert!(cal(stage(None)).warnings().is_empty());
        let w = cal(stage(Some(3.2e-4))).warnings();
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(
            w[0].starts_with("full-model refinement: the bends had not settled after 4 refits"),
            "{}",
            w[0]
        );
        assert!(w[0].contains("3.2e-4 rad"), "{}", w[0]);
    }
}
