//! The active model as the controllers see it: a `ModelSnapshot` for the model service and a
//! [`Predictor`] answering prediction requests with `calib::uncertainty::predict`.

use calib::formats::json::row_major;
use calib::kinematics::{Chain, ALPHA, BETA, D, GEAR, OFFSET, R};
use calib::model::Model;
use calib::pipeline::Calibration;
use calib::uncertainty::predict;
use drivers::ipc::Predictor;
use nalgebra::DMatrix;
use shm_types::{
    model_flags, BaseTransform, CameraParams, FitStats, JointParams, ModelSnapshot, PixelPrediction,
    PredictionReply, PredictionStatus, MAX_CAMERAS, MAX_JOINTS,
};

use crate::versioned::Versioned;

/// Why a model cannot be published.
#[derive(Debug, thiserror::Error)]
pub enum SnapshotError {
    #[error("model has {found} {what}; the snapshot holds at most {max}")]
    TooLarge { what: &'static str, found: usize, max: usize },
}

/// The snapshot of `m`, created at `realtime_ns` (CLOCK_REALTIME, for humans).
pub fn snapshot(m: &Versioned, realtime_ns: u64) -> Result<ModelSnapshot, SnapshotError> {
    let cal = &m.calibration;
    let model = &cal.model;
    let (nj, nc) = (model.chain.joints.len(), model.cameras.len());
    if nj > MAX_JOINTS {
        return Err(SnapshotError::TooLarge { what: "joints", found: nj, max: MAX_JOINTS });
    }
    if nc > MAX_CAMERAS {
        return Err(SnapshotError::TooLarge { what: "cameras", found: nc, max: MAX_CAMERAS });
    }
    // A pinned parameter was not estimated: its σ is unknown (NaN, docs/io.md), not the 0
    // its zero row in the covariance would give.
    let sd = |i: usize| match &cal.covariance {
        Some(c) if !cal.pinned.get(i).copied().unwrap_or(false) => c[(i, i)].max(0.0).sqrt(),
        _ => f64::NAN,
    };
    let mut s = ModelSnapshot::empty(m.version);
    s.parent_version = m.parent;
    s.created_realtime_ns = realtime_ns;
    s.flags = model_flags::FITTED | if nc > 0 { model_flags::CAMERAS_REFINED } else { 0 };
    let chain = &m.calibration.model.chain;
    if !chain.backlash.is_empty() || !chain.compliance.is_empty() {
        s.flags |= model_flags::EXTENDED;
    }
    if let Some(f) = m.fitted {
        s.samples_fitted = f.count as u64;
        s.samples_first_ns = f.first_ns;
        s.samples_last_ns = f.last_ns;
    }
    s.n_joints = nj as u32;
    s.n_cameras = nc as u32;
    for (i, j) in model.chain.joints.iter().enumerate() {
        s.joints[i] = JointParams {
            d_mm: j.d,
            r_mm: j.r,
            alpha_rad: j.alpha,
            offset_rad: j.offset,
            gear: j.gear,
            beta_rad: j.beta,
        };
        let k = |p| sd(Chain::joint_index(i, p));
        s.joints_sigma[i] = JointParams {
            d_mm: k(D),
            r_mm: k(R),
            alpha_rad: k(ALPHA),
            offset_rad: k(OFFSET),
            gear: k(GEAR),
            beta_rad: k(BETA),
        };
    }
    let base = &model.chain.base;
    s.base = BaseTransform { rotation: row_major(&base.rotation), translation_mm: base.translation.into() };
    s.base_sigma = std::array::from_fn(sd);
    s.tool_mm = model.chain.tool.into();
    s.tool_sigma_mm = std::array::from_fn(|k| sd(model.chain.tool_index(k)));
    for (c, cam) in model.cameras.iter().enumerate() {
        let o = model.camera_offset(c);
        let i = &cam.intrinsics;
        s.cameras[c] = CameraParams {
            width: cam.width,
            height: cam.height,
            fx: i.fx,
            fy: i.fy,
            skew: i.skew,
            cx: i.cx,
            cy: i.cy,
            k1: i.k1,
            k2: i.k2,
            p1: i.p1,
            p2: i.p2,
            k3: i.k3,
            rotation: row_major(&cam.rotation),
            translation_mm: cam.translation.into(),
            intrinsics_sigma: std::array::from_fn(|p| sd(o + p)),
        };
    }
    s.fit = FitStats {
        rms_3d_mm: f64::NAN,
        rms_px: m.stages.last().map_or(f64::NAN, |st| st.final_rms),
        camera_rms_px: [f64::NAN; MAX_CAMERAS],
    };
    Ok(s)
}

/// Answers prediction requests from one model.
pub struct ModelPredictor {
    model: Model,
    covariance: Option<DMatrix<f64>>,
    version: u64,
}

impl ModelPredictor {
    pub fn new(version: u64, cal: &Calibration) -> Self {
        Self { model: cal.model.clone(), covariance: cal.covariance.clone(), version }
    }
}

impl Predictor for ModelPredictor {
    fn model_version(&self) -> u64 {
        self.version
    }
    fn joints(&self) -> usize {
        self.model.chain.joints.len()
    }
    fn predict(&mut self, q: &[f64]) -> PredictionReply {
        let p = predict(&self.model, self.covariance.as_ref(), q);
        let mut r = PredictionReply::status_only(0, self.version, PredictionStatus::Ok);
        r.n_cameras = self.model.cameras.len() as u32;
        r.xyz_mm = p.point.into();
        r.xyz_cov_mm2 = row_major(&p.point_covariance);
        for (c, (px, cam)) in p.pixels.iter().zip(&self.model.cameras).enumerate() {
            if let Some(px) = px {
                r.cameras[c] = PixelPrediction {
                    u: px.pixel.x,
                    v: px.pixel.y,
                    sigma_u: px.covariance[(0, 0)].max(0.0).sqrt(),
                    sigma_v: px.covariance[(1, 1)].max(0.0).sqrt(),
                    visible: u32::from(cam.in_image(&px.pixel)),
                    reserved: 0,
                };
            }
        }
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use calib::kinematics::{Joint, Pose};
    use nalgebra::Vector3;

    #[test]
    fn snapshot_carries_parameters_sigmas_and_history() {
        let joints = vec![Joint { d: 1.0, r: 2.0, alpha: 0.5, beta: 0.02, offset: 0.1, gear: 2.0 }; 3];
        let model = Model {
            chain: Chain {
                base: Pose::identity(),
                joints,
                tool: Vector3::new(4.0, 5.0, 6.0),
                backlash: Vec::new(),
                compliance: Vec::new(),
                loads: None,
            },
            cameras: vec![],
        };
        let dim = model.dim();
        let cov = DMatrix::from_fn(dim, dim, |a, b| if a == b { (a + 1) as f64 } else { 0.0 });
        let mut pinned = vec![false; dim];
        pinned[Chain::joint_index(0, BETA)] = true;
        let cal = Calibration { model, stages: vec![], covariance: Some(cov), pinned };
        let v = Versioned { calibration: cal, stages: vec![], version: 9, parent: 8, fitted: None };
        let s = snapshot(&v, 5).unwrap();
        assert_eq!((s.model_version, s.parent_version, s.n_joints, s.n_cameras), (9, 8, 3, 0));
        assert_eq!(s.joints[2].beta_rad, 0.02);
        assert_eq!(s.joints_sigma[1].beta_rad, ((Chain::joint_index(1, BETA) + 1) as f64).sqrt());
        assert_eq!(s.tool_mm, [4.0, 5.0, 6.0]);
        assert_eq!(s.tool_sigma_mm[0], ((v.calibration.model.chain.tool_index(0) + 1) as f64).sqrt());
        assert_eq!(s.base_sigma[5], 6f64.sqrt());
        assert!(s.joints_sigma[0].beta_rad.is_nan(), "a pinned parameter's σ is unknown, not 0");
        let mut p = ModelPredictor::new(9, &v.calibration);
        let r = p.predict(&[0.1, 0.2, 0.3]);
        let want = v.calibration.model.predict_point(&[0.1, 0.2, 0.3]);
        assert_eq!(r.xyz_mm, <[f64; 3]>::from(want));
        assert_eq!(r.model_version, 9);
        assert_eq!(s.flags & model_flags::EXTENDED, 0, "a geometric model is all there");
        // A model with backlash: the snapshot says it does not carry all of it.
        let mut extended = v.clone();
        extended.calibration.model.chain.backlash = vec![0.01; 3];
        let dim = extended.calibration.model.dim();
        extended.calibration.covariance = None;
        extended.calibration.pinned = vec![false; dim];
        assert_ne!(snapshot(&extended, 5).unwrap().flags & model_flags::EXTENDED, 0);
    }

    #[test]
    fn a_model_read_back_from_its_file_publishes_its_fit() {
        let model = Model {
            chain: Chain {
                base: Pose::identity(),
                joints: vec![Joint { d: 1.0, r: 2.0, alpha: 0.5, beta: 0.0, offset: 0.0, gear: 1.0 }; 2],
                tool: Vector3::zeros(),
                backlash: Vec::new(),
                compliance: Vec::new(),
                loads: None,
            },
            cameras: vec![],
        };
        let dim = model.dim();
        let stage = calib::pipeline::StageReport {
            name: "full-model refinement",
            observations: 40,
            free_parameters: 12,
            initial_rms: 3.0,
            final_rms: 0.75,
            iterations: 6,
            termination: calib::lm::Termination::CostConverged,
            held: vec![],
            prior: None,
            unsettled_bend: None,
        };
        let cal = Calibration { model, stages: vec![stage], covariance: None, pinned: vec![false; dim] };
        let text = calib::formats::json::write_model(&cal, 3, 2);
        // After a restart the daemon knows the model from its file only.
        let v = Versioned::from(calib::formats::json::parse_model(&text).unwrap());
        assert!(v.calibration.stages.is_empty());
        assert_eq!(snapshot(&v, 0).unwrap().fit.rms_px, 0.75);
    }
}
