//! File access for the CLI: reads that name the file in every error, and atomic writes
//! (temp file, fsync, rename, fsync of the directory) so a failed or interrupted run never
//! leaves a partial output file.

use anyhow::{Context, Result};
use calib::camera::Camera;
use calib::formats::{json, samples_csv};
use std::fs::{self, File};
use std::io::Write;
use std::path::Path;

pub fn read(path: &Path) -> Result<String> {
    fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))
}

pub fn samples(path: &Path) -> Result<samples_csv::SamplesFile> {
    samples_csv::parse(&read(path)?).with_context(|| format!("{}", path.display()))
}

pub fn cameras(path: &Path) -> Result<Vec<Camera>> {
    json::parse_cameras(&read(path)?).with_context(|| format!("{}", path.display()))
}

pub fn model(path: &Path) -> Result<json::ModelFile> {
    json::parse_model(&read(path)?).with_context(|| format!("{}", path.display()))
}

/// Replaces `path` with `content` atomically.
pub fn write_atomic(path: &Path, content: &str) -> Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let name = path.file_name().with_context(|| format!("{} is not a file path", path.display()))?;
    let tmp = dir.join(format!(".{}.tmp{}", name.to_string_lossy(), std::process::id()));
    let result = (|| -> std::io::Result<()> {
        let mut f = File::create(&tmp)?;
        f.write_all(content.as_bytes())?;
        f.sync_all()?;
        fs::rename(&tmp, path)?;
        File::open(dir)?.sync_all()
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result.with_context(|| format!("cannot write {}", path.display()))
}
