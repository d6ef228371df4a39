//! The calibration pipeline: validate the detections, Zhang's closed form per camera, the
//! stereo extrinsics from views seen by both cameras, one bundle adjustment over
//! everything, and the report (reprojection RMS, covariance, square-width accuracy).

use super::bundle::{inverse, Bundle, Observation};
use super::{
    homography::homography, square_widths, zhang, Board, Corner, ImageSize, SquareWidths, StereoError,
};
use crate::camera::{Camera, Intrinsics, N_INTRINSICS};
use crate::kinematics::Pose;
use crate::lm;
use nalgebra::{DMatrix, Matrix3, Vector2, Vector3};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashSet};

/// Index of k3 in `Intrinsics::to_array`.
const K3: usize = N_INTRINSICS - 1;

/// Fewest corners of one view in one camera for a homography.
const MIN_CORNERS_PER_VIEW: usize = 4;

/// Calibration settings.
#[derive(Clone, Debug)]
pub struct Options {
    /// Intrinsics held at a given value in every camera, in `Intrinsics::to_array` order
    /// `[fx, fy, skew, cx, cy, k1, k2, p1, p2, k3]`; `Some(0.0)` at index 2 for zero skew.
    /// The others are estimated. Default: k3 held at 0 (`docs/stereo.md`): boards rarely
    /// reach the image corners, and a free k3 then extrapolates into a lens that folds the
    /// image over there.
    pub fixed_intrinsics: [Option<f64>; N_INTRINSICS],
    /// Camera (0-based) whose frame is the world frame of the result.
    pub world_camera: usize,
    pub lm: lm::Options,
}

impl Default for Options {
    fn default() -> Self {
        let mut fixed_intrinsics = [None; N_INTRINSICS];
        fixed_intrinsics[K3] = Some(0.0);
        Options { fixed_intrinsics, world_camera: 0, lm: lm::Options::default() }
    }
}

/// One camera's part of the report.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CameraReport {
    /// Corners of this camera used by the bundle adjustment.
    pub detections: usize,
    /// Views with a homography in this camera (those that fed Zhang's closed form).
    pub zhang_views: usize,
    /// `sqrt(mean ‖reprojection error‖²)` over this camera's corners, px.
    pub reprojection_rms: f64,
    /// Zhang's closed-form intrinsics with the linear k1, k2, before bundle adjustment.
    pub closed_form: Intrinsics,
    /// Standard deviations of the intrinsics (`to_array` order; pinned ones are zero),
    /// `None` when the normal matrix is singular.
    pub intrinsics_sigma: Option<[f64; N_INTRINSICS]>,
    /// Their covariance, row by row.
    pub intrinsics_covariance: Option<[[f64; N_INTRINSICS]; N_INTRINSICS]>,
}

/// What the calibration did and how good it is.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Report {
    pub cameras: Vec<CameraReport>,
    /// Views in the bundle adjustment.
    pub views: usize,
    /// Views dropped because no camera had a homography for them.
    pub views_dropped: usize,
    pub iterations: usize,
    pub termination: String,
    /// RMS reprojection error over all corners before and after the bundle adjustment, px.
    pub initial_rms: f64,
    pub final_rms: f64,
    /// Standard deviations of cameras 2… relative to camera 1, `[ω (rad), t (mm)]` with
    /// `ω` the left rotation increment; `None` when the covariance is singular.
    pub extrinsics_sigma: Option<Vec<[f64; 6]>>,
    /// The paper's stereo accuracy figure (reconstructed square sides, mm); `None` with a
    /// single camera or no corner seen by two cameras.
    pub square_widths: Option<SquareWidths>,
}

impl Report {
    /// The report as pretty-printed JSON (for files next to the cameras JSON).
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("plain data serialises") + "\n"
    }

    /// Reads a report written by `to_json` (its σ feed `pipeline::CameraPrior::from_stereo`).
    pub fn from_json(text: &str) -> Result<Report, serde_json::Error> {
        serde_json::from_str(text)
    }
}

/// Calibrated cameras (world frame per `Options::world_camera`) and the report.
#[derive(Clone, Debug)]
pub struct StereoCalibration {
    pub cameras: Vec<Camera>,
    pub report: Report,
    /// Covariance of all bundle parameters, tangent layout: intrinsics of camera k at `7k`;
    /// then cameras 2… relative to camera 1, `[ω (rad), t (mm)]` each; then each view's board
    /// pose in camera 1. Pinned parameters have zero rows. `None` when singular.
    pub covariance: Option<DMatrix<f64>>,
}

/// Calibrates the cameras whose image sizes are `sizes` from board `corners` detections.
pub fn calibrate(
    corners: &[Corner],
    board: &Board,
    sizes: &[ImageSize],
    opts: &Options,
) -> Result<StereoCalibration, StereoError> {
    validate(corners, board, sizes, opts)?;
    let n_cam = sizes.len();
    let labels: Vec<u32> =
        corners.iter().map(|c| c.view).collect::<std::collections::BTreeSet<_>>().into_iter().collect();
    let view_index: BTreeMap<u32, usize> = labels.iter().enumerate().map(|(k, &l)| (l, k)).collect();
    // per camera, per view: the corners.
    let mut grouped: Vec<BTreeMap<usize, Vec<&Corner>>> = vec![BTreeMap::new(); n_cam];
    for c in corners {
        grouped[c.camera].entry(view_index[&c.view]).or_default().push(c);
    }

    let mut closed_form = Vec::with_capacity(n_cam);
    let mut zhang_poses = Vec::with_capacity(n_cam);
    for (camera, views) in grouped.iter().enumerate() {
        let (k, poses) = closed_form_camera(views, board, sizes[camera], camera, &opts.fixed_intrinsics)?;
        closed_form.push(k);
        zhang_poses.push(poses);
    }
    let extrinsics = initial_extrinsics(&zhang_poses)?;
    // Board poses in camera 1, from the first camera that has one; views without any are dropped.
    let mut views = Vec::new();
    let mut dense = BTreeMap::new();
    for v in 0..labels.len() {
        let pose = (0..n_cam).find_map(|k| {
            zhang_poses[k].get(&v).map(|p| if k == 0 { *p } else { inverse(&extrinsics[k - 1]).compose(p) })
        });
        if let Some(p) = pose {
            dense.insert(v, views.len());
            views.push(p);
        }
    }
    let observations: Vec<Observation> = corners
        .iter()
        .filter_map(|c| {
            dense.get(&view_index[&c.view]).map(|&view| Observation {
                view,
                camera: c.camera,
                board_point: board.point(c.i, c.j),
                pixel: c.pixel,
            })
        })
        .collect();

    let mut bundle = Bundle { intrinsics: closed_form.clone(), extrinsics, views, observations };
    let initial_rms = rms(&bundle, None);
    let dim = lm::Problem::dim(&bundle);
    let mut pinned = vec![false; dim];
    for camera in 0..n_cam {
        for (c, fixed) in opts.fixed_intrinsics.iter().enumerate() {
            pinned[bundle.intrinsics_offset(camera) + c] = fixed.is_some();
        }
    }
    let lm_report = lm::solve(&mut bundle, &pinned, &opts.lm);
    if !lm_report.termination.converged() {
        return Err(StereoError::NotConverged { iterations: lm_report.iterations });
    }
    let covariance = lm_report.full_covariance(dim);

    let world = inverse(&bundle.camera_pose(opts.world_camera));
    let cameras: Vec<Camera> = (0..n_cam)
        .map(|k| {
            let pose = bundle.camera_pose(k).compose(&world);
            Camera {
                width: sizes[k].width,
                height: sizes[k].height,
                intrinsics: bundle.intrinsics[k],
                rotation: pose.rotation,
                translation: pose.translation,
            }
        })
        .collect();
    let camera_reports = (0..n_cam)
        .map(|k| CameraReport {
            detections: bundle.observations.iter().filter(|o| o.camera == k).count(),
            zhang_views: zhang_poses[k].len(),
            reprojection_rms: rms(&bundle, Some(k)),
            closed_form: closed_form[k],
            intrinsics_sigma: covariance.as_ref().map(|c| {
                let o = bundle.intrinsics_offset(k);
                std::array::from_fn(|a| c[(o + a, o + a)].max(0.0).sqrt())
            }),
            intrinsics_covariance: covariance.as_ref().map(|c| {
                let o = bundle.intrinsics_offset(k);
                std::array::from_fn(|a| std::array::from_fn(|b| c[(o + a, o + b)]))
            }),
        })
        .collect();
    let report = Report {
        cameras: camera_reports,
        views: bundle.views.len(),
        views_dropped: labels.len() - bundle.views.len(),
        iterations: lm_report.iterations,
        termination: format!("{:?}", lm_report.termination),
        initial_rms,
        final_rms: rms(&bundle, None),
        extrinsics_sigma: covariance.as_ref().map(|c| {
            (1..n_cam)
                .map(|k| {
                    let o = bundle.extrinsics_offset(k);
                    std::array::from_fn(|a| c[(o + a, o + a)].max(0.0).sqrt())
                })
                .collect()
        }),
        square_widths: square_widths(&cameras, corners),
    };
    Ok(StereoCalibration { cameras, report, covariance })
}

/// Board poses of one camera, by dense view index.
type ViewPoses = BTreeMap<usize, Pose>;

/// Zhang's closed form for one camera from its detections grouped by view: intrinsics
/// (with the linear k1, k2 and the fixed values applied) and the board pose of every view
/// it has a homography for.
fn closed_form_camera(
    views: &BTreeMap<usize, Vec<&Corner>>,
    board: &Board,
    size: ImageSize,
    camera: usize,
    fixed: &[Option<f64>; N_INTRINSICS],
) -> Result<(Intrinsics, ViewPoses), StereoError> {
    let homs: Vec<(usize, Matrix3<f64>, f64)> = views
        .iter()
        .filter(|(_, cs)| cs.len() >= MIN_CORNERS_PER_VIEW)
        .filter_map(|(&v, cs)| {
            let plane: Vec<Vector2<f64>> = cs.iter().map(|c| board.point(c.i, c.j).xy()).collect();
            let image: Vec<Vector2<f64>> = cs.iter().map(|c| c.pixel.coords).collect();
            homography(&plane, &image).map(|h| (v, h, zhang::depth_variation(&h, &plane)))
        })
        .collect();
    let hs: Vec<Matrix3<f64>> = homs.iter().map(|(_, h, _)| *h).collect();
    let variations: Vec<f64> = homs.iter().map(|(_, _, d)| *d).collect();
    let mut k = zhang::intrinsics(&hs, &variations, size, camera)?;
    let kmat = k.k_matrix();
    let poses: ViewPoses = homs
        .iter()
        .map(|(v, h, _)| {
            let (rotation, translation) = zhang::pose(&kmat, h);
            (*v, Pose { rotation, translation })
        })
        .collect();
    let posed: Vec<zhang::PosedCorner> = poses
        .iter()
        .flat_map(|(v, pose)| {
            views[v].iter().map(move |c| zhang::PosedCorner {
                camera_point: pose.transform(&board.point(c.i, c.j)),
                pixel: c.pixel,
            })
        })
        .collect();
    (k.k1, k.k2) = zhang::radial_distortion(&k, &posed);
    let mut a = k.to_array();
    for (v, fixed) in a.iter_mut().zip(fixed) {
        if let Some(x) = fixed {
            *v = *x;
        }
    }
    Ok((Intrinsics::from_array(a), poses))
}

/// Cameras 2… relative to camera 1 from the views both posed: chordal mean of `R_k R_1ᵀ`,
/// mean of `t_k − R t_1`.
fn initial_extrinsics(zhang_poses: &[ViewPoses]) -> Result<Vec<Pose>, StereoError> {
    let mut extrinsics = Vec::with_capacity(zhang_poses.len().saturating_sub(1));
    for (camera, poses) in zhang_poses.iter().enumerate().skip(1) {
        let common: Vec<(&Pose, &Pose)> =
            poses.iter().filter_map(|(v, pk)| zhang_poses[0].get(v).map(|p0| (p0, pk))).collect();
        if common.is_empty() {
            return Err(StereoError::NoCommonView { camera });
        }
        let sum: Matrix3<f64> = common.iter().map(|(p0, pk)| pk.rotation * p0.rotation.transpose()).sum();
        let rotation = zhang::nearest_rotation(&sum);
        let translation =
            common.iter().map(|(p0, pk)| pk.translation - rotation * p0.translation).sum::<Vector3<f64>>()
                / common.len() as f64;
        extrinsics.push(Pose { rotation, translation });
    }
    Ok(extrinsics)
}

/// RMS reprojection error (px per corner) of one camera's corners, or of all.
fn rms(bundle: &Bundle, camera: Option<usize>) -> f64 {
    let errors: Vec<f64> = bundle
        .reprojection_errors()
        .into_iter()
        .zip(&bundle.observations)
        .filter(|(_, o)| camera.is_none_or(|k| o.camera == k))
        .map(|(e, _)| e.map_or(f64::INFINITY, |e| e.norm_squared()))
        .collect();
    if errors.is_empty() {
        return 0.0;
    }
    (errors.iter().sum::<f64>() / errors.len() as f64).sqrt()
}

/// The input checks, each naming the offending corner or camera.
fn validate(
    corners: &[Corner],
    board: &Board,
    sizes: &[ImageSize],
    opts: &Options,
) -> Result<(), StereoError> {
    if sizes.is_empty() {
        return Err(StereoError::NoCameras);
    }
    board.check()?;
    if opts.world_camera >= sizes.len() {
        return Err(StereoError::UnknownWorldCamera { world: opts.world_camera, count: sizes.len() });
    }
    let mut seen = HashSet::new();
    let mut detections = vec![0usize; sizes.len()];
    for c in corners {
        let (view, camera, i, j) = (c.view, c.camera, c.i, c.j);
        if camera >= sizes.len() {
            return Err(StereoError::UnknownCamera { view, camera, i, j, count: sizes.len() });
        }
        if i >= board.rows || j >= board.cols {
            return Err(StereoError::CornerOutsideBoard {
                view,
                camera,
                i,
                j,
                rows: board.rows,
                cols: board.cols,
            });
        }
        if !(c.pixel.x.is_finite() && c.pixel.y.is_finite()) {
            return Err(StereoError::NonFinitePixel { view, camera, i, j });
        }
        if !seen.insert((view, camera, i, j)) {
            return Err(StereoError::DuplicateCorner { view, camera, i, j });
        }
        detections[camera] += 1;
    }
    if let Some(camera) = detections.iter().position(|&n| n == 0) {
        return Err(StereoError::CameraWithoutDetections { camera });
    }
    Ok(())
}
