//! Cameras JSON and model JSON (`docs/formats.md`). Unknown fields are refused, so a typo or
//! a distortion term ecoself cannot represent (`k4`, `s1`) is an error, never dropped.
//! `p1`, `p2`, `k3` may be absent (files from before ecoself had them) and then are 0.

use crate::camera::{Camera, Intrinsics};
use crate::kinematics::{Chain, Joint, Loads, Pose};
use crate::model::Model;
use crate::pipeline::{Calibration, PriorFit, StageReport, PRIOR_GROUPS};
use nalgebra::{DMatrix, Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// Model file format identifier and version.
pub const MODEL_FORMAT: &str = "ecoself-model";
pub const MODEL_FORMAT_VERSION: u32 = 1;

/// A JSON document that does not describe a valid camera set or model.
#[derive(Debug, thiserror::Error)]
pub enum JsonError {
    /// Transparent: with its own message and serde's as the source, an error chain printed
    /// serde's message twice.
    #[error(transparent)]
    Syntax(#[from] serde_json::Error),
    #[error("{place}: {reason}")]
    Invalid { place: String, reason: String },
}

fn invalid(place: impl Into<String>, reason: impl Into<String>) -> JsonError {
    JsonError::Invalid { place: place.into(), reason: reason.into() }
}

/// One camera as written in files.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraJson {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub skew: f64,
    pub cx: f64,
    pub cy: f64,
    pub k1: f64,
    pub k2: f64,
    #[serde(default)]
    pub p1: f64,
    #[serde(default)]
    pub p2: f64,
    #[serde(default)]
    pub k3: f64,
    /// Row-major rotation, `x_cam = R·X + t`.
    #[serde(rename = "R")]
    pub r: [f64; 9],
    pub t: [f64; 3],
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct CamerasJson {
    cameras: Vec<CameraJson>,
}

fn rotation_from(place: &str, r: &[f64; 9]) -> Result<Matrix3<f64>, JsonError> {
    let m = Matrix3::from_row_slice(r);
    if !r.iter().all(|v| v.is_finite()) {
        return Err(invalid(place, "R has a non-finite entry"));
    }
    if (m.transpose() * m - Matrix3::identity()).norm() > 1e-6 || m.determinant() < 0.0 {
        return Err(invalid(place, "R is not a rotation (orthonormal, determinant +1)"));
    }
    Ok(m)
}

/// A rotation as the row-major 9 numbers every file and payload of the project uses.
pub fn row_major(m: &Matrix3<f64>) -> [f64; 9] {
    std::array::from_fn(|i| m[(i / 3, i % 3)])
}

impl CameraJson {
    pub fn from_camera(c: &Camera) -> Self {
        let i = &c.intrinsics;
        CameraJson {
            width: c.width,
            height: c.height,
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
            r: row_major(&c.rotation),
            t: c.translation.into(),
        }
    }

    /// Validates (`Intrinsics::check`) and converts; `place` names the camera in messages.
    pub fn to_camera(&self, place: &str) -> Result<Camera, JsonError> {
        if !self.t.iter().all(|v| v.is_finite()) {
            return Err(invalid(place, "non-finite translation `t`"));
        }
        if self.width == 0 || self.height == 0 {
            return Err(invalid(place, "width and height must be positive"));
        }
        let intrinsics = Intrinsics {
            fx: self.fx,
            fy: self.fy,
            skew: self.skew,
            cx: self.cx,
            cy: self.cy,
            k1: self.k1,
            k2: self.k2,
            p1: self.p1,
            p2: self.p2,
            k3: self.k3,
        };
        intrinsics.check(self.width, self.height).map_err(|e| invalid(place, e.to_string()))?;
        Ok(Camera {
            width: self.width,
            height: self.height,
            intrinsics,
            rotation: rotation_from(place, &self.r)?,
            translation: Vector3::from(self.t),
        })
    }
}

fn cameras_from(list: &[CameraJson]) -> Result<Vec<Camera>, JsonError> {
    list.iter().enumerate().map(|(k, c)| c.to_camera(&format!("camera {}", k + 1))).collect()
}

/// Parses a cameras file.
pub fn parse_cameras(text: &str) -> Result<Vec<Camera>, JsonError> {
    let doc: CamerasJson = serde_json::from_str(text)?;
    if doc.cameras.is_empty() {
        return Err(invalid("cameras", "the list is empty"));
    }
    cameras_from(&doc.cameras)
}

/// Writes a cameras file.
pub fn write_cameras(cameras: &[Camera]) -> String {
    let doc = CamerasJson { cameras: cameras.iter().map(CameraJson::from_camera).collect() };
    serde_json::to_string_pretty(&doc).expect("plain data serialises") + "\n"
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct JointJson {
    d: f64,
    r: f64,
    alpha: f64,
    /// Hayati's β (rad); present only for (nearly) parallel consecutive axes.
    #[serde(default, skip_serializing_if = "is_zero")]
    beta: f64,
    offset: f64,
    gear: f64,
    /// Backlash deadband (rad of link angle); present on every joint of a model that
    /// estimates it, on none otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    backlash: Option<f64>,
    /// Compliance (rad of link angle per N·m); present on every joint of a model that
    /// estimates it, on none otherwise, and then with the model's `loads`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    compliance: Option<f64>,
}

/// The masses a model's compliance bends under (`kinematics::Loads`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct LoadsJson {
    /// kg, one per joint.
    link_masses: Vec<f64>,
    /// kg.
    tool_mass: f64,
    /// Unit direction of gravity in the world frame.
    down: [f64; 3],
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct PoseJson {
    #[serde(rename = "R")]
    r: [f64; 9],
    t: [f64; 3],
}

/// One estimation stage as recorded in the model file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StageJson {
    pub name: String,
    pub observations: usize,
    pub free_parameters: usize,
    pub initial_rms: f64,
    pub final_rms: f64,
    pub iterations: usize,
    pub termination: String,
    /// What the camera prior's consistency test decided, for a stage that had one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera_prior: Option<PriorFitJson>,
}

/// `PriorFit` in the model file: per group of `pipeline::PRIOR_GROUPS`, named.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PriorFitJson {
    pub pixel_sigma: f64,
    pub groups: Vec<PriorGroupJson>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PriorGroupJson {
    pub group: String,
    /// σ multiplier applied to the stated prior.
    pub scale: f64,
    pub chi2: f64,
    pub redundancy: f64,
}

impl PriorFitJson {
    fn from_fit(p: &PriorFit) -> Self {
        PriorFitJson {
            pixel_sigma: p.pixel_sigma,
            groups: PRIOR_GROUPS
                .iter()
                .enumerate()
                .map(|(g, name)| PriorGroupJson {
                    group: (*name).into(),
                    scale: p.scale[g],
                    chi2: p.chi2[g],
                    redundancy: p.redundancy[g],
                })
                .collect(),
        }
    }
}

/// The model file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ModelJson {
    format: String,
    format_version: u32,
    /// Monotonic model version; 0 for offline fits.
    version: u64,
    /// Version this model was derived from (0: none).
    parent_version: u64,
    joints: Vec<JointJson>,
    base: PoseJson,
    tool: [f64; 3],
    #[serde(default, skip_serializing_if = "Option::is_none")]
    loads: Option<LoadsJson>,
    cameras: Vec<CameraJson>,
    parameters: Vec<String>,
    pinned: Vec<bool>,
    /// Standard deviation per parameter (0 where pinned).
    std: Vec<f64>,
    /// Row-major covariance over `parameters`, or empty when unknown.
    covariance: Vec<Vec<f64>>,
    stages: Vec<StageJson>,
}

/// A model file's content.
#[derive(Clone, Debug)]
pub struct ModelFile {
    pub version: u64,
    pub parent_version: u64,
    pub calibration: Calibration,
    pub stages: Vec<StageJson>,
}

/// Standard deviations from a covariance's diagonal (rounding below zero clamped to 0).
pub fn standard_deviations(covariance: &DMatrix<f64>) -> Vec<f64> {
    covariance.diagonal().iter().map(|v| v.max(0.0).sqrt()).collect()
}

impl StageJson {
    /// How a stage is recorded in the model file.
    pub fn of(s: &StageReport) -> StageJson {
        StageJson {
            name: s.name.into(),
            observations: s.observations,
            free_parameters: s.free_parameters,
            initial_rms: s.initial_rms,
            final_rms: s.final_rms,
            iterations: s.iterations,
            termination: format!("{:?}", s.termination),
            camera_prior: s.prior.as_ref().map(PriorFitJson::from_fit),
        }
    }
}

/// Writes a model file.
pub fn write_model(cal: &Calibration, version: u64, parent_version: u64) -> String {
    let stages: Vec<StageJson> = cal.stages.iter().map(StageJson::of).collect();
    write_model_with_stages(cal, &stages, version, parent_version)
}

/// Writes a model file whose stages are `stages` as recorded (a model read back from a file
/// carries its stages only in that form), not `cal.stages`.
pub fn write_model_with_stages(
    cal: &Calibration,
    stages: &[StageJson],
    version: u64,
    parent_version: u64,
) -> String {
    let dim = cal.model.dim();
    let (std, covariance) = match &cal.covariance {
        Some(c) => (standard_deviations(c), (0..dim).map(|i| c.row(i).iter().copied().collect()).collect()),
        None => (vec![0.0; dim], Vec::new()),
    };
    model_document(cal, stages, version, parent_version, std, covariance)
}

/// Writes a model file whose covariance is unknown but whose standard deviations are
/// (`std`, one per parameter, 0 where none is known): a model as the daemon publishes it,
/// which carries σ but not the correlations (`ecoself model --json`).
pub fn write_model_with_std(cal: &Calibration, std: Vec<f64>, version: u64, parent_version: u64) -> String {
    assert_eq!(std.len(), cal.model.dim(), "one standard deviation per parameter");
    model_document(cal, &[], version, parent_version, std, Vec::new())
}

fn model_document(
    cal: &Calibration,
    stages: &[StageJson],
    version: u64,
    parent_version: u64,
    std: Vec<f64>,
    covariance: Vec<Vec<f64>>,
) -> String {
    let m = &cal.model;
    let doc = ModelJson {
        format: MODEL_FORMAT.into(),
        format_version: MODEL_FORMAT_VERSION,
        version,
        parent_version,
        joints: m
            .chain
            .joints
            .iter()
            .enumerate()
            .map(|(k, j)| JointJson {
                d: j.d,
                r: j.r,
                alpha: j.alpha,
                beta: j.beta,
                offset: j.offset,
                gear: j.gear,
                backlash: m.chain.backlash.get(k).copied(),
                compliance: m.chain.compliance.get(k).copied(),
            })
            .collect(),
        base: PoseJson { r: row_major(&m.chain.base.rotation), t: m.chain.base.translation.into() },
        tool: m.chain.tool.into(),
        // Masses matter only to a compliance (and are refused without one).
        loads: m.chain.loads.as_ref().filter(|_| !m.chain.compliance.is_empty()).map(|l| LoadsJson {
            link_masses: l.link_masses.clone(),
            tool_mass: l.tool_mass,
            down: l.down.into(),
        }),
        cameras: m.cameras.iter().map(CameraJson::from_camera).collect(),
        parameters: m.parameter_names(),
        pinned: cal.pinned.clone(),
        std,
        covariance,
        stages: stages.to_vec(),
    };
    serde_json::to_string_pretty(&doc).expect("plain data serialises") + "\n"
}

/// A joint parameter a model has on every joint or on none (`backlash`, `compliance`):
/// its values, or empty.
fn per_joint(
    joints: &[JointJson],
    name: &str,
    value: impl Fn(&JointJson) -> Option<f64>,
) -> Result<Vec<f64>, JsonError> {
    let given: Vec<f64> = joints.iter().filter_map(&value).collect();
    if !given.is_empty() && given.len() != joints.len() {
        let k = joints.iter().position(|j| value(j).is_none()).expect("one joint lacks it");
        return Err(invalid(
            format!("joints[{k}]"),
            format!("{name} is given for some joints but not this one"),
        ));
    }
    if let Some(k) = given.iter().position(|v| !v.is_finite()) {
        return Err(invalid(format!("joints[{k}].{name}"), "must be finite"));
    }
    Ok(given)
}

fn loads_from(l: &LoadsJson, joints: usize) -> Result<Loads, JsonError> {
    let loads =
        Loads { link_masses: l.link_masses.clone(), tool_mass: l.tool_mass, down: Vector3::from(l.down) };
    loads.check(joints).map_err(|f| invalid(format!("loads.{}", f.field), f.reason))?;
    Ok(loads)
}

/// Parses and validates a model file.
pub fn parse_model(text: &str) -> Result<ModelFile, JsonError> {
    let doc: ModelJson = serde_json::from_str(text)?;
    if doc.format != MODEL_FORMAT {
        return Err(invalid("format", format!("expected `{MODEL_FORMAT}`, found `{}`", doc.format)));
    }
    if doc.format_version != MODEL_FORMAT_VERSION {
        return Err(invalid(
            "format_version",
            format!("this ecoself reads version {MODEL_FORMAT_VERSION}, found {}", doc.format_version),
        ));
    }
    if doc.joints.is_empty() || doc.joints.len() > 16 {
        return Err(invalid("joints", format!("1 to 16 joints supported, found {}", doc.joints.len())));
    }
    let mut joints = Vec::with_capacity(doc.joints.len());
    for (k, j) in doc.joints.iter().enumerate() {
        if ![j.d, j.r, j.alpha, j.beta, j.offset, j.gear].iter().all(|v| v.is_finite()) || j.gear == 0.0 {
            return Err(invalid(format!("joints[{k}]"), "parameters must be finite and gear non-zero"));
        }
        joints.push(Joint { d: j.d, r: j.r, alpha: j.alpha, beta: j.beta, offset: j.offset, gear: j.gear });
    }
    // A fitted deadband or compliance near zero may come out slightly negative: only
    // finiteness is checked.
    let backlash = per_joint(&doc.joints, "backlash", |j| j.backlash)?;
    let compliance = per_joint(&doc.joints, "compliance", |j| j.compliance)?;
    let loads = match (&doc.loads, compliance.is_empty()) {
        (None, true) => None,
        (None, false) => {
            return Err(invalid("loads", "a model with compliance needs the masses it bends under"))
        }
        (Some(_), true) => return Err(invalid("loads", "given, but no joint has a compliance")),
        (Some(l), false) => Some(loads_from(l, joints.len())?),
    };
    let base = Pose { rotation: rotation_from("base", &doc.base.r)?, translation: Vector3::from(doc.base.t) };
    let model = Model {
        chain: Chain { base, joints, tool: Vector3::from(doc.tool), backlash, compliance, loads },
        cameras: cameras_from(&doc.cameras)?,
    };
    let dim = model.dim();
    if doc.parameters != model.parameter_names() {
        return Err(invalid(
            "parameters",
            "names do not match the model's layout (joint or camera count changed?)",
        ));
    }
    if doc.pinned.len() != dim || doc.std.len() != dim {
        return Err(invalid("pinned/std", format!("expected {dim} entries")));
    }
    let covariance = match doc.covariance.len() {
        0 => None,
        n if n == dim && doc.covariance.iter().all(|r| r.len() == dim) => {
            Some(DMatrix::from_fn(dim, dim, |a, b| doc.covariance[a][b]))
        }
        _ => return Err(invalid("covariance", format!("expected {dim}×{dim} or empty"))),
    };
    Ok(ModelFile {
        version: doc.version,
        parent_version: doc.parent_version,
        calibration: Calibration { model, stages: Vec::new(), covariance, pinned: doc.pinned },
        stages: doc.stages,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::so3_exp;

    fn model() -> Model {
        let r = so3_exp(&Vector3::new(0.1, -0.2, 0.3));
        Model {
            chain: Chain {
                base: Pose { rotation: r, translation: Vector3::new(1.0, 2.0, 3.0) },
                joints: vec![Joint { d: 1.0, r: 2.0, alpha: 0.5, beta: 0.0, offset: 0.1, gear: 2.0 }; 2],
                tool: Vector3::new(5.0, 0.0, 7.0),
                backlash: Vec::new(),
                compliance: Vec::new(),
                loads: None,
            },
            cameras: vec![Camera {
                width: 640,
                height: 480,
                intrinsics: Intrinsics {
                    fx: 500.0,
                    fy: 501.0,
                    skew: 0.1,
                    cx: 320.0,
                    cy: 240.0,
                    k1: -0.1,
                    k2: 0.01,
                    p1: 4e-4,
                    p2: -2e-4,
                    k3: 0.003,
                },
                rotation: r,
                translation: Vector3::new(4.0, 5.0, 6.0),
            }],
        }
    }

    #[test]
    fn model_round_trip_keeps_everything() {
        let m = model();
        let dim = m.dim();
        let cov = DMatrix::from_fn(dim, dim, |a, b| if a == b { 0.5 + a as f64 } else { 0.0 });
        let cal = Calibration { model: m, stages: vec![], covariance: Some(cov), pinned: vec![false; dim] };
        let back = parse_model(&write_model(&cal, 7, 6)).unwrap();
        assert_eq!((back.version, back.parent_version), (7, 6));
        assert!((back.calibration.model.chain.base.rotation - cal.model.chain.base.rotation).norm() < 1e-15);
        assert_eq!(back.calibration.model.cameras, cal.model.cameras);
        assert_eq!(back.calibration.covariance, cal.covariance);
    }

    #[test]
    fn backlash_compliance_and_their_loads_round_trip_and_are_checked_by_name() {
        let mut m = model();
        let n = m.chain.joint_count();
        m.chain.backlash = (0..n).map(|k| 0.001 * (k as f64 + 1.0)).collect();
        m.chain.compliance = (0..n).map(|k| 0.01 - 0.002 * k as f64).collect();
        m.chain.loads =
            Some(Loads { link_masses: vec![0.2; n], tool_mass: 0.35, down: Vector3::new(0.0, 0.6, 0.8) });
        let dim = m.dim();
        let cal = Calibration { model: m, stages: vec![], covariance: None, pinned: vec![false; dim] };
        let text = write_model(&cal, 1, 0);
        let back = parse_model(&text).unwrap().calibration.model.chain;
        let chain = &cal.model.chain;
        assert_eq!(
            (&back.backlash, &back.compliance, &back.loads),
            (&chain.backlash, &chain.compliance, &chain.loads)
        );
        let doc: serde_json::Value = serde_json::from_str(&text).unwrap();
        let edited = |edit: &dyn Fn(&mut serde_json::Value)| {
            let mut d = doc.clone();
            edit(&mut d);
            parse_model(&d.to_string()).unwrap_err().to_string()
        };
        type Edit<'a> = &'a dyn Fn(&mut serde_json::Value);
        let cases: [(Edit, &str); 6] = [
            (
                &|d| drop(d["joints"][1].as_object_mut().unwrap().remove("compliance")),
                "joints[1]: compliance is given for some joints",
            ),
            (
                &|d| drop(d.as_object_mut().unwrap().remove("loads")),
                "loads: a model with compliance needs the masses",
            ),
            (&|d| d["loads"]["link_masses"] = serde_json::json!([0.2]), "loads.link_masses: 1 masses for"),
            (
                &|d| d["loads"]["link_masses"][0] = serde_json::json!(-1.0),
                "loads.link_masses[0]: must be a finite mass",
            ),
            (&|d| d["loads"]["tool_mass"] = serde_json::json!(-0.1), "loads.tool_mass"),
            (
                &|d| d["loads"]["down"] = serde_json::json!([0.0, 9.81, 0.0]),
                "loads.down: must be a unit vector",
            ),
        ];
        for (edit, needle) in cases {
            let e = edited(edit);
            assert!(e.contains(needle), "`{e}` should say `{needle}`");
        }
        // Loads without a compliance to bend are not written, and refused when given.
        let mut stiff = cal.clone();
        stiff.model.chain.compliance.clear();
        stiff.pinned.truncate(stiff.model.dim());
        let mut d: serde_json::Value = serde_json::from_str(&write_model(&stiff, 1, 0)).unwrap();
        assert!(d.get("loads").is_none());
        d["loads"] = doc["loads"].clone();
        let e = parse_model(&d.to_string()).unwrap_err().to_string();
        assert!(e.contains("loads: given, but no joint has a compliance"), "{e}");
    }

    #[test]
    fn cameras_round_trip_and_refuse_unknown_distortion() {
        let cams = model().cameras;
        assert_eq!(parse_cameras(&write_cameras(&cams)).unwrap(), cams);
        let with_k4 = write_cameras(&cams).replace("\"k2\"", "\"k4\": 0.1, \"k2\"");
        let e = parse_cameras(&with_k4).unwrap_err().to_string();
        assert!(e.contains("k4"), "{e}");
        let mut scaled = CameraJson::from_camera(&cams[0]);
        scaled.r.iter_mut().for_each(|v| *v *= 2.0);
        let e = scaled.to_camera("camera 1").unwrap_err().to_string();
        assert!(e.contains("camera 1") && e.contains("not a rotation"), "{e}");
    }

    /// A cameras file written before ecoself had p1, p2, k3 (the format of version 0.x).
    const OLD_CAMERAS: &str = r#"{"cameras": [{"width": 640, "height": 480, "fx": 532.0, "fy": 529.0,
        "skew": 0.4, "cx": 318.5, "cy": 243.0, "k1": -0.12, "k2": 0.05,
        "R": [1, 0, 0, 0, 1, 0, 0, 0, 1], "t": [0, 0, 0]}]}"#;

    #[test]
    fn a_file_without_tangential_terms_still_reads_with_them_zero() {
        let cams = parse_cameras(OLD_CAMERAS).unwrap();
        let i = cams[0].intrinsics;
        assert_eq!((i.k1, i.k2, i.p1, i.p2, i.k3), (-0.12, 0.05, 0.0, 0.0, 0.0));
    }

    #[test]
    fn absurd_distortion_is_refused_naming_camera_and_field() {
        let mut cams = model().cameras;
        cams.push(cams[0].clone());
        cams[1].intrinsics.k1 = -1.5;
        let e = parse_cameras(&write_cameras(&cams)).unwrap_err().to_string();
        assert!(e.contains("camera 2") && e.contains("`k1`") && e.contains("monotonic"), "{e}");
        cams[1].intrinsics.k1 = -0.1;
        cams[1].intrinsics.p2 = 0.9;
        let e = parse_cameras(&write_cameras(&cams)).unwrap_err().to_string();
        assert!(e.contains("camera 2") && e.contains("`p2`"), "{e}");
    }

    #[test]
    fn invalid_models_name_the_field() {
        let m = model();
        let dim = m.dim();
        let cal = Calibration { model: m, stages: vec![], covariance: None, pinned: vec![false; dim] };
        let text = write_model(&cal, 1, 0);
        let e = parse_model(&text.replace("\"gear\": 2.0", "\"gear\": 0.0")).unwrap_err().to_string();
        assert!(e.contains("joints[0]"), "{e}");
        let e = parse_model(&text.replace("\"format_version\": 1", "\"format_version\": 9"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("format_version"), "{e}");
    }
}
