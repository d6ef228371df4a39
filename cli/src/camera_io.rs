//! `ecoself import-cameras` / `export-cameras`: the camera files integrators already have
//! (OpenCV FileStorage YAML, OpenCV's stereo_calib pair, ROS camera_info, Kalibr camchain)
//! to and from the cameras JSON the estimator reads.

use crate::files::{read, write_atomic};
use anyhow::{bail, Context, Result};
use calib::camera::Camera;
use calib::camera_files::{kalibr, opencv, ros};
use calib::formats::json;
use clap::Args;
use std::path::{Path, PathBuf};

#[derive(Args)]
pub struct ImportArgs {
    /// An OpenCV FileStorage YAML per camera (camera_matrix, distortion_coefficients, and
    /// R, T for x_cam = R·X + T; absent R, T put the camera at the world origin). Repeatable,
    /// in camera order.
    #[arg(long, value_name = "FILE")]
    opencv: Vec<PathBuf>,
    /// OpenCV stereo_calib's pair of files: intrinsics (M1 D1 M2 D2) and extrinsics (R T);
    /// the world frame is camera 1. Needs --image-size.
    #[arg(long, num_args = 2, value_names = ["INTRINSICS", "EXTRINSICS"])]
    opencv_stereo: Vec<PathBuf>,
    /// A ROS camera_info YAML. It carries no pose, so it describes one camera at the origin.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["opencv", "opencv_stereo"])]
    ros: Option<PathBuf>,
    /// A Kalibr camchain.yaml (pinhole-radtan): every camera, the world frame is cam0's.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["opencv", "opencv_stereo", "ros"])]
    kalibr: Option<PathBuf>,
    /// Image size WIDTHxHEIGHT for --opencv-stereo (once for both cameras, or once each).
    #[arg(long, value_name = "WxH")]
    image_size: Vec<String>,
    /// Cameras JSON to write.
    #[arg(long)]
    out: PathBuf,
}

fn size(text: &str) -> Result<(u32, u32)> {
    let (w, h) = text.split_once('x').with_context(|| format!("image size `{text}` is not WIDTHxHEIGHT"))?;
    Ok((
        w.parse().with_context(|| format!("width in `{text}`"))?,
        h.parse().with_context(|| format!("height in `{text}`"))?,
    ))
}

pub fn import(a: ImportArgs) -> Result<()> {
    let named = |p: &Path, e: calib::camera_files::CameraFileError| anyhow::anyhow!("{}: {e}", p.display());
    let mut cameras: Vec<Camera> = Vec::new();
    if let [intrinsics, extrinsics] = a.opencv_stereo.as_slice() {
        let sizes = match a.image_size.as_slice() {
            [one] => [size(one)?; 2],
            [first, second] => [size(first)?, size(second)?],
            _ => bail!("--opencv-stereo needs --image-size once (both cameras) or twice (one each)"),
        };
        let pair = opencv::read_stereo(&read(intrinsics)?, &read(extrinsics)?, sizes)
            .map_err(|e| anyhow::anyhow!("{} / {}: {e}", intrinsics.display(), extrinsics.display()))?;
        cameras.extend(pair);
    }
    for path in &a.opencv {
        cameras.push(opencv::read(&read(path)?).map_err(|e| named(path, e))?);
    }
    if let Some(path) = &a.ros {
        cameras.push(ros::read(&read(path)?).map_err(|e| named(path, e))?.0);
    }
    if let Some(path) = &a.kalibr {
        cameras.extend(kalibr::read(&read(path)?).map_err(|e| named(path, e))?);
    }
    if cameras.is_empty() {
        bail!("nothing to import: give --opencv, --opencv-stereo, --ros or --kalibr");
    }
    write_atomic(&a.out, &json::write_cameras(&cameras))?;
    eprintln!("wrote {} camera(s) to {}", cameras.len(), a.out.display());
    Ok(())
}

#[derive(Args)]
pub struct ExportArgs {
    /// Cameras JSON to read.
    #[arg(long)]
    cameras: PathBuf,
    /// Write OpenCV FileStorage YAML files PREFIX1.yml, PREFIX2.yml, …
    #[arg(long, value_name = "PREFIX")]
    opencv: Option<String>,
    /// Write ROS camera_info YAML files PREFIX1.yaml, PREFIX2.yaml, … (intrinsics only).
    #[arg(long, value_name = "PREFIX")]
    ros: Option<String>,
    /// Write a Kalibr camchain.yaml (pinhole-radtan; cameras need k3 = 0 and skew = 0).
    #[arg(long, value_name = "FILE")]
    kalibr: Option<PathBuf>,
}

pub fn export(a: ExportArgs) -> Result<()> {
    let cameras = crate::files::cameras(&a.cameras)?;
    if a.opencv.is_none() && a.ros.is_none() && a.kalibr.is_none() {
        bail!("nothing to export: give --opencv, --ros and/or --kalibr");
    }
    if let Some(path) = &a.kalibr {
        let text = kalibr::write(&cameras).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        write_atomic(path, &text)?;
    }
    write_camera_files(&cameras, a.opencv.as_deref(), a.ros.as_deref())
}

/// Writes `cameras` as OpenCV and/or ROS files, numbered from 1 after each prefix.
pub fn write_camera_files(
    cameras: &[Camera],
    opencv_prefix: Option<&str>,
    ros_prefix: Option<&str>,
) -> Result<()> {
    for (k, cam) in cameras.iter().enumerate() {
        if let Some(prefix) = opencv_prefix {
            write_atomic(Path::new(&format!("{prefix}{}.yml", k + 1)), &opencv::write(cam))?;
        }
        if let Some(prefix) = ros_prefix {
            write_atomic(
                Path::new(&format!("{prefix}{}.yaml", k + 1)),
                &ros::write(cam, &format!("camera{}", k + 1)),
            )?;
        }
    }
    Ok(())
}
