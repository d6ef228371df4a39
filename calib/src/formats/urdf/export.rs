//! A model as URDF: the chain as revolute joints whose zero is the DH angle θ = 0, the
//! end-effector point as a fixed `tool0` link, each camera as `<cam>_link` (REP 103 body
//! frame: x forward, y left, z up) and `<cam>_optical_frame` (z forward, x right, y down),
//! and the encoder model as ros2_control `SimpleTransmission`s.
//!
//! ros2_control's SimpleTransmission maps an actuator position to the joint by
//! `joint = actuator / mechanical_reduction + offset` (transmission_interface's
//! `simple_transmission.hpp`, `actuator_to_joint`). ecoself's motor reading is
//! `q = θ̂ + G·θ`, so `mechanical_reduction = G` and `offset = −θ̂/G` give the joint position θ.

use super::{check_name, error, pose_to_xyz_rpy, UrdfError};
use crate::formats::json::{standard_deviations, CameraJson};
use crate::kinematics::{Chain, Pose};
use crate::model::Model;
use nalgebra::{DMatrix, Matrix3, Vector3};
use std::fmt::Write;

/// Joint position limits written when none are given (rad): one turn each way, so no
/// reachable configuration is cut off. URDF requires limits on revolute joints; a MoveIt
/// setup should replace them with the robot's real ones (`--limits`).
pub const DEFAULT_LIMIT: f64 = 2.0 * std::f64::consts::PI;
/// `velocity` (rad/s) and `effort` (N·m) placeholders: ecoself knows no dynamics, but the
/// URDF schema requires both attributes.
pub const DEFAULT_VELOCITY: f64 = std::f64::consts::PI;
pub const DEFAULT_EFFORT: f64 = 100.0;
/// The ros2_control hardware written when none is given: ros2_control's mock system, so the
/// file loads as is; a real robot names its own driver plugin.
pub const DEFAULT_HARDWARE: &str = "mock_components/GenericSystem";

/// Names and settings of an export.
#[derive(Clone, Debug)]
pub struct ExportOptions {
    pub robot_name: String,
    /// Prepended to every link and joint name (`left_`, `arm1/`).
    pub prefix: String,
    /// The root link: the model's measurement (world) frame.
    pub base_link: String,
    /// One name per joint; `joint1…jointN` when `None`.
    pub joint_names: Option<Vec<String>>,
    /// One name per camera; `camera1…cameraK` when `None`.
    pub camera_names: Option<Vec<String>>,
    /// `(lower, upper)` per joint (rad of θ); `±DEFAULT_LIMIT` when `None`.
    pub limits: Option<Vec<(f64, f64)>>,
    pub hardware_plugin: String,
}

impl Default for ExportOptions {
    fn default() -> Self {
        ExportOptions {
            robot_name: "ecoself_robot".into(),
            prefix: String::new(),
            base_link: "base_link".into(),
            joint_names: None,
            camera_names: None,
            limits: None,
            hardware_plugin: DEFAULT_HARDWARE.into(),
        }
    }
}

/// Every frame and joint name an export writes, in model order.
#[derive(Clone, Debug, PartialEq)]
pub struct Names {
    pub base: String,
    pub joints: Vec<String>,
    /// The link each joint moves (`link1…`, or the joint name + `_link` for given names).
    pub links: Vec<String>,
    pub tool: String,
    /// `(camera, link, optical frame)`.
    pub cameras: Vec<(String, String, String)>,
}

impl ExportOptions {
    /// Resolves and checks the names for a model with `joints` joints and `cameras` cameras.
    pub fn names(&self, joints: usize, cameras: usize) -> Result<Names, UrdfError> {
        let p = &self.prefix;
        let list = |given: &Option<Vec<String>>, option: &str, what: &str, n: usize| match given {
            Some(v) if v.len() != n => {
                Err(error(option, format!("{} names for a model with {n} {what}s", v.len())))
            }
            Some(v) => Ok((v.clone(), true)),
            None => Ok(((1..=n).map(|k| format!("{what}{k}")).collect(), false)),
        };
        let (joints_given, named) = list(&self.joint_names, "--joint-names", "joint", joints)?;
        let links = joints_given
            .iter()
            .enumerate()
            .map(|(k, j)| if named { format!("{p}{j}_link") } else { format!("{p}link{}", k + 1) })
            .collect();
        let (cams, _) = list(&self.camera_names, "--camera-names", "camera", cameras)?;
        let names = Names {
            base: format!("{p}{}", self.base_link),
            joints: joints_given.iter().map(|j| format!("{p}{j}")).collect(),
            links,
            tool: format!("{p}tool0"),
            cameras: cams
                .iter()
                .map(|c| (format!("{p}{c}"), format!("{p}{c}_link"), format!("{p}{c}_optical_frame")))
                .collect(),
        };
        check_name("--robot-name", &self.robot_name)?;
        let all: Vec<&String> = std::iter::once(&names.base)
            .chain(&names.joints)
            .chain(&names.links)
            .chain(std::iter::once(&names.tool))
            .chain(names.cameras.iter().flat_map(|(c, l, o)| [c, l, o]))
            .collect();
        for (k, n) in all.iter().enumerate() {
            check_name("names", n)?;
            if all[..k].contains(n) {
                return Err(error("names", format!("`{n}` is used twice")));
            }
        }
        Ok(names)
    }
}

/// Rotation from a camera's optical frame (z forward, x right, y down) to its REP 103 body
/// frame (x forward, y left, z up): optical x = −body y, optical y = −body z, optical z = body x.
fn optical_in_body() -> Matrix3<f64> {
    Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0)
}

/// `v` with full round-trip precision (Rust's shortest representation that parses back to
/// the same double).
fn num(v: f64) -> String {
    format!("{v}")
}

fn origin(out: &mut String, p: &Pose) {
    let (xyz, rpy) = pose_to_xyz_rpy(p);
    let j = |a: [f64; 3]| a.map(num).join(" ");
    writeln!(out, "    <origin xyz=\"{}\" rpy=\"{}\"/>", j(xyz), j(rpy)).unwrap();
}

fn fixed_joint(out: &mut String, name: &str, parent: &str, child: &str, pose: &Pose) {
    writeln!(out, "  <joint name=\"{name}\" type=\"fixed\">").unwrap();
    writeln!(out, "    <parent link=\"{parent}\"/>\n    <child link=\"{child}\"/>").unwrap();
    origin(out, pose);
    out.push_str("  </joint>\n");
}

/// `σ: label value, …` for the parameters `first..first + labels.len()`, or nothing without σ.
fn sigma_comment<L: AsRef<str>>(std: Option<&[f64]>, labels: &[L], first: usize) -> String {
    let Some(std) = std else { return String::new() };
    let parts: Vec<String> =
        labels.iter().enumerate().map(|(k, l)| format!("{} {}", l.as_ref(), num(std[first + k]))).collect();
    format!("σ: {}", parts.join(", "))
}

/// The URDF of `model`; `std` (one per model parameter, `Model::parameter_names` order)
/// goes into comments when given.
pub fn write(model: &Model, std: Option<&[f64]>, opts: &ExportOptions) -> Result<String, UrdfError> {
    let chain = &model.chain;
    let n = chain.joint_count();
    let names = opts.names(n, model.cameras.len())?;
    if let Some(s) = std {
        if s.len() != model.dim() {
            return Err(error("std", format!("{} values for {} parameters", s.len(), model.dim())));
        }
    }
    let limits = match &opts.limits {
        Some(l) if l.len() != n => {
            return Err(error("--limits", format!("{} pairs for {n} joints", l.len())))
        }
        Some(l) => l.clone(),
        None => vec![(-DEFAULT_LIMIT, DEFAULT_LIMIT); n],
    };
    for (k, (lo, hi)) in limits.iter().enumerate() {
        if !(lo.is_finite() && hi.is_finite() && lo < hi) {
            return Err(error(format!("--limits (joint {})", names.joints[k]), "lower must be below upper"));
        }
    }
    let mut out = String::from("<?xml version=\"1.0\"?>\n");
    out.push_str(
        "<!-- Written by ecoself export-urdf (docs/formats.md, \"URDF\"). Lengths in metres, angles in\n     \
         radians. Joint position = the DH angle θ; ros2_control's SimpleTransmission maps the motor\n     \
         reading q to it: joint = q / mechanical_reduction + offset. -->\n",
    );
    writeln!(out, "<robot name=\"{}\">", opts.robot_name).unwrap();
    writeln!(out, "  <!-- The model's measurement frame (millimetres in ecoself's files). -->").unwrap();
    writeln!(out, "  <link name=\"{}\"/>", names.base).unwrap();
    let joint_labels = ["d mm", "r mm", "alpha rad", "beta rad", "offset rad", "gear"];
    for (i, joint) in chain.joints.iter().enumerate() {
        // Joint i turns link i about z_i; its origin is frame i in link i−1 (the base pose
        // for joint 1, else the constant part Tz(D)·Tx(r)·Rx(α)·Ry(β) of link i−1).
        let at = if i == 0 { chain.base } else { Pose::link(0.0, &chain.joints[i - 1]) };
        let parent = if i == 0 { &names.base } else { &names.links[i - 1] };
        let sigma = sigma_comment(std, &joint_labels, Chain::joint_index(i, 0));
        writeln!(
            out,
            "  <!-- {}: D {} mm, r {} mm, alpha {} rad, beta {} rad; encoder offset {} rad, gear {}. {sigma} -->",
            names.joints[i],
            num(joint.d),
            num(joint.r),
            num(joint.alpha),
            num(joint.beta),
            num(joint.offset),
            num(joint.gear)
        )
        .unwrap();
        writeln!(out, "  <joint name=\"{}\" type=\"revolute\">", names.joints[i]).unwrap();
        writeln!(out, "    <parent link=\"{parent}\"/>\n    <child link=\"{}\"/>", names.links[i]).unwrap();
        origin(&mut out, &at);
        out.push_str("    <axis xyz=\"0 0 1\"/>\n");
        let (lo, hi) = limits[i];
        writeln!(
            out,
            "    <limit lower=\"{}\" upper=\"{}\" velocity=\"{}\" effort=\"{}\"/>",
            num(lo),
            num(hi),
            num(DEFAULT_VELOCITY),
            num(DEFAULT_EFFORT)
        )
        .unwrap();
        out.push_str("  </joint>\n");
        writeln!(out, "  <link name=\"{}\"/>", names.links[i]).unwrap();
    }
    // tool0: frame n+1 moved to the end-effector point.
    let last = Pose::link(0.0, &chain.joints[n - 1]);
    let tool = Pose { rotation: last.rotation, translation: last.transform(&chain.tool) };
    let tool_sigma = sigma_comment(std, &["x mm", "y mm", "z mm"], chain.tool_index(0));
    writeln!(out, "  <!-- The end-effector point; orientation of frame n+1. {tool_sigma} -->").unwrap();
    fixed_joint(&mut out, &format!("{}_joint", names.tool), &names.links[n - 1], &names.tool, &tool);
    writeln!(out, "  <link name=\"{}\"/>", names.tool).unwrap();
    for (k, cam) in model.cameras.iter().enumerate() {
        let (label, link, optical) = &names.cameras[k];
        // x_cam = R·X + t: the optical frame in the measurement frame is (Rᵀ, −Rᵀt).
        let rt = cam.rotation.transpose();
        let optical_pose = Pose { rotation: rt, translation: -(rt * cam.translation) };
        let body =
            Pose { rotation: rt * optical_in_body().transpose(), translation: optical_pose.translation };
        let json = serde_json::to_string(&CameraJson::from_camera(cam)).expect("plain data serialises");
        // Labels `fx`, `k1`, `rot1`, … from the model's own parameter names.
        let first = model.camera_offset(k);
        let next = if k + 1 < model.cameras.len() { model.camera_offset(k + 1) } else { model.dim() };
        let labels: Vec<String> = (first..next)
            .map(|i| model.parameter_name(i).rsplit('.').next().unwrap_or_default().to_string())
            .collect();
        let cam_sigma = sigma_comment(std, &labels, first);
        writeln!(out, "  <!-- {label}: the cameras JSON entry (pixels; R, t in mm): {json} {cam_sigma} -->")
            .unwrap();
        fixed_joint(&mut out, &format!("{label}_joint"), &names.base, link, &body);
        writeln!(out, "  <link name=\"{link}\"/>").unwrap();
        let in_body = Pose { rotation: optical_in_body(), translation: Vector3::zeros() };
        fixed_joint(&mut out, &format!("{label}_optical_joint"), link, optical, &in_body);
        writeln!(out, "  <link name=\"{optical}\"/>").unwrap();
    }
    writeln!(out, "  <ros2_control name=\"{}\" type=\"system\">", opts.robot_name).unwrap();
    writeln!(out, "    <hardware>\n      <plugin>{}</plugin>\n    </hardware>", opts.hardware_plugin)
        .unwrap();
    for j in &names.joints {
        writeln!(
            out,
            "    <joint name=\"{j}\">\n      <command_interface name=\"position\"/>\n      \
             <state_interface name=\"position\"/>\n    </joint>"
        )
        .unwrap();
    }
    for (j, joint) in names.joints.iter().zip(&chain.joints) {
        writeln!(out, "    <transmission name=\"{j}_transmission\">").unwrap();
        out.push_str("      <plugin>transmission_interface/SimpleTransmission</plugin>\n");
        writeln!(out, "      <actuator name=\"{j}_motor\" role=\"actuator1\"/>").unwrap();
        writeln!(out, "      <joint name=\"{j}\" role=\"joint1\">").unwrap();
        writeln!(out, "        <mechanical_reduction>{}</mechanical_reduction>", num(joint.gear)).unwrap();
        writeln!(out, "        <offset>{}</offset>", num(-joint.offset / joint.gear)).unwrap();
        out.push_str("      </joint>\n    </transmission>\n");
    }
    out.push_str("  </ros2_control>\n</robot>\n");
    Ok(out)
}

/// The side file of an export (`--sigma-out`): which URDF joint and camera frame each of
/// the model's parameters belongs to, their standard deviations and covariance, and each
/// camera's intrinsics and distortion as in the cameras JSON.
#[derive(serde::Serialize)]
struct SigmaFile<'a> {
    format: &'static str,
    format_version: u32,
    /// URDF joint names; `jointK.*` parameters belong to the K-th.
    joints: &'a [String],
    /// `cameraK.*` parameters belong to the K-th.
    cameras: Vec<SigmaCamera<'a>>,
    parameters: Vec<String>,
    std: Vec<f64>,
    covariance: Vec<Vec<f64>>,
}

#[derive(serde::Serialize)]
struct SigmaCamera<'a> {
    link: &'a str,
    optical_frame: &'a str,
    camera: CameraJson,
}

/// Format identifier of the side file.
pub const SIGMA_FORMAT: &str = "ecoself-urdf-sigma";

/// Writes the side file for an export of `model` under `names`.
pub fn write_sigma(model: &Model, covariance: Option<&DMatrix<f64>>, names: &Names) -> String {
    let dim = model.dim();
    let doc = SigmaFile {
        format: SIGMA_FORMAT,
        format_version: 1,
        joints: &names.joints,
        cameras: model
            .cameras
            .iter()
            .zip(&names.cameras)
            .map(|(c, (_, link, optical))| SigmaCamera {
                link,
                optical_frame: optical,
                camera: CameraJson::from_camera(c),
            })
            .collect(),
        parameters: model.parameter_names(),
        std: covariance.map(standard_deviations).unwrap_or_else(|| vec![0.0; dim]),
        covariance: covariance
            .map(|c| c.row_iter().map(|r| r.iter().copied().collect()).collect())
            .unwrap_or_default(),
    };
    serde_json::to_string_pretty(&doc).expect("plain data serialises") + "\n"
}
