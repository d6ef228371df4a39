//! `ecoself export-urdf` / `import-urdf`: a calibrated model for URDF consumers (MoveIt,
//! ros2_control, RViz), and a nominal model from a robot's existing URDF
//! (`docs/formats.md`, "URDF").

use crate::files::{self, write_atomic};
use anyhow::{Context, Result};
use calib::cpa::CpaOptions;
use calib::formats::json;
use calib::formats::urdf::{export, import};
use calib::model::Model;
use calib::nominal::{self, Tolerances};
use calib::pipeline::Calibration;
use clap::Args;
use std::path::PathBuf;

#[derive(Args)]
pub struct ExportArgs {
    /// Model JSON to export.
    #[arg(long)]
    model: PathBuf,
    /// URDF to write.
    #[arg(long)]
    out: PathBuf,
    /// Joint names in chain order, comma separated (default joint1…jointN; links are then
    /// NAME_link, else link1…linkN).
    #[arg(long, value_delimiter = ',')]
    joint_names: Option<Vec<String>>,
    /// Camera names, comma separated (default camera1…cameraK): frames NAME_link and
    /// NAME_optical_frame.
    #[arg(long, value_delimiter = ',')]
    camera_names: Option<Vec<String>>,
    /// Prepended to every link and joint name.
    #[arg(long, default_value = "")]
    prefix: String,
    /// The root link: the model's measurement frame.
    #[arg(long, default_value = "base_link")]
    base_link: String,
    /// The `<robot name>` and the ros2_control system's name.
    #[arg(long, default_value = "ecoself_robot")]
    robot_name: String,
    /// Joint limits LOWER:UPPER (rad of the joint position θ), one per joint, comma
    /// separated; default ±2π (URDF requires limits on revolute joints).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    limits: Option<Vec<String>>,
    /// The ros2_control hardware plugin.
    #[arg(long, default_value = export::DEFAULT_HARDWARE)]
    hardware_plugin: String,
    /// Also write the parameters' standard deviations and covariance, with the URDF joint
    /// and camera frame they belong to, to this JSON side file.
    #[arg(long)]
    sigma_out: Option<PathBuf>,
}

fn limit_pair(text: &str) -> Result<(f64, f64)> {
    let (lo, hi) = text.split_once(':').with_context(|| format!("--limits: `{text}` is not LOWER:UPPER"))?;
    let num = |s: &str| {
        s.trim().parse::<f64>().with_context(|| format!("--limits: `{s}` in `{text}` is not a number"))
    };
    Ok((num(lo)?, num(hi)?))
}

pub fn export(a: ExportArgs) -> Result<()> {
    let file = files::model(&a.model)?;
    let cal = &file.calibration;
    let opts = export::ExportOptions {
        robot_name: a.robot_name,
        prefix: a.prefix,
        base_link: a.base_link,
        joint_names: a.joint_names,
        camera_names: a.camera_names,
        limits: a.limits.map(|l| l.iter().map(|p| limit_pair(p)).collect::<Result<_>>()).transpose()?,
        hardware_plugin: a.hardware_plugin,
    };
    let std = cal.covariance.as_ref().map(json::standard_deviations);
    let urdf = export::write(&cal.model, std.as_deref(), &opts)?;
    let sigma = a.sigma_out.as_ref().map(|_| {
        let names = opts.names(cal.model.chain.joint_count(), cal.model.cameras.len())?;
        anyhow::Ok(export::write_sigma(&cal.model, cal.covariance.as_ref(), &names))
    });
    let sigma = sigma.transpose()?;
    write_atomic(&a.out, &urdf)?;
    if let (Some(path), Some(text)) = (&a.sigma_out, sigma) {
        write_atomic(path, &text)?;
    }
    eprintln!("wrote {}", a.out.display());
    Ok(())
}

#[derive(Args)]
pub struct ImportArgs {
    /// The robot's URDF (xacro already expanded).
    urdf: PathBuf,
    /// The chain's base link: the nominal model's measurement frame.
    #[arg(long)]
    base: String,
    /// The link at the tracked end-effector point (off the last joint's axis).
    #[arg(long)]
    tip: String,
    /// Cameras JSON for the model, poses in the base link's frame (mm); the daemon's
    /// `nominal_model` must have the cameras of its `cameras_file`.
    #[arg(long)]
    cameras: Option<PathBuf>,
    /// Write the robot's manufacturing tolerances as the model's covariance (σ of link
    /// lengths, base translation and tool point in mm; twists and base rotation in rad;
    /// encoder zeros in joint rad): LENGTH,ANGLE,OFFSET, e.g. 1,0.002,0.005. The daemon
    /// then expects residuals of that size from the nominal model (it alarms only beyond
    /// them) and uses it as the first adaptation's prior (docs/formats.md).
    #[arg(long, value_delimiter = ',', value_name = "LENGTH_MM,ANGLE_RAD,OFFSET_RAD")]
    tolerances: Option<Vec<f64>>,
    /// Model JSON to write.
    #[arg(long)]
    out: PathBuf,
}

pub fn import(a: ImportArgs) -> Result<()> {
    // Checked before any file is read, so a typo costs nothing.
    let tolerances = match a.tolerances.as_deref() {
        None => None,
        Some(&[length_mm, angle_rad, offset_rad]) => {
            if ![length_mm, angle_rad, offset_rad].iter().all(|v| v.is_finite() && *v > 0.0) {
                anyhow::bail!(
                    "--tolerances: each must be a positive number, got {length_mm},{angle_rad},{offset_rad}"
                );
            }
            Some(Tolerances { length_mm, angle_rad, offset_rad, ..Tolerances::default() })
        }
        Some(other) => anyhow::bail!("--tolerances: three numbers, got {}", other.len()),
    };
    let text = files::read(&a.urdf)?;
    let imported = import::read(&text, &a.base, &a.tip).with_context(|| format!("{}", a.urdf.display()))?;
    let cameras = a.cameras.as_deref().map(files::cameras).transpose()?.unwrap_or_default();
    let model = Model { chain: imported.chain, cameras };
    let pinned = model.gauge_pins(CpaOptions::default().parallel_tolerance);
    let covariance = tolerances.map(|tol| nominal::covariance(&model, &pinned, &tol));
    let cal = Calibration { model, stages: Vec::new(), covariance, pinned };
    write_atomic(&a.out, &json::write_model(&cal, 0, 0))?;
    eprintln!(
        "wrote {} ({} joints: {})",
        a.out.display(),
        imported.joint_names.len(),
        imported.joint_names.join(", ")
    );
    Ok(())
}
