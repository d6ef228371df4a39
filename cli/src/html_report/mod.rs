//! `ecoself report`: a calibration report as one self-contained HTML file (inline SVG and
//! CSS, no script, nothing fetched), for a person to look at: where in each image the
//! model misses and by how much, how the misses depend on each joint's reading (an encoder
//! offset or gear error shows there before anywhere else), the fit stages, and every
//! parameter with its σ, what held it, and (`--previous`) how far it moved in σ.

pub(crate) mod parameters;
mod plots;
mod residuals;

use crate::files;
use anyhow::{bail, Result};
use calib::formats::json::ModelFile;
use calib::formats::samples_csv::SamplesFile;
use parameters::{Status, LARGE_CHANGE};
use residuals::Residuals;
use std::fmt::Write;
use std::path::{Path, PathBuf};
use svg_plot::escape;

#[derive(clap::Args)]
pub struct Args {
    /// Model JSON to report on.
    #[arg(long)]
    model: PathBuf,
    /// Samples CSV whose residuals are shown: held-out samples show how the model predicts,
    /// its training samples what it fitted.
    #[arg(long)]
    samples: PathBuf,
    /// An earlier model of the same robot (joint and camera counts equal): each parameter's
    /// change is shown in units of the earlier σ, highlighted from 3σ.
    #[arg(long)]
    previous: Option<PathBuf>,
    /// Output HTML file.
    #[arg(long)]
    out: PathBuf,
}

pub fn run(a: Args) -> Result<()> {
    let model = files::model(&a.model)?;
    let previous = a.previous.as_deref().map(files::model).transpose()?;
    let file = files::samples(&a.samples)?;
    let m = &model.calibration.model;
    let (joints, cameras) = (m.chain.joint_count(), m.cameras.len());
    let (s, mp) = (a.samples.display(), a.model.display());
    if file.samples.is_empty() {
        bail!("{s}: no samples (a header and no rows): nothing to report");
    }
    if file.joints != joints {
        bail!("{s}: {} joint columns, the model {mp} has {joints} joints", file.joints);
    }
    if cameras > 0 && file.cameras != cameras {
        bail!("{s}: pixel columns for {} cameras, the model {mp} has {cameras}", file.cameras);
    }
    if let (Some(p), Some(path)) = (&previous, &a.previous) {
        let pm = &p.calibration.model;
        if pm.parameter_names() != m.parameter_names() {
            bail!(
                "{}: a model of {} joints and {} cameras, {mp} has {joints} and {cameras}: their parameters cannot be compared",
                path.display(),
                pm.chain.joint_count(),
                pm.cameras.len()
            );
        }
    }
    let res = residuals::residuals(m, &file.samples);
    if res.pixels.is_empty() && res.points.is_empty() {
        let what = if cameras > 0 { "no pixel the model's cameras could predict" } else { "no x,y,z point" };
        bail!("{s}: {what}: nothing to compare the model {mp} with");
    }
    let html = render(
        &Sources { model: &a.model, samples: &a.samples, previous: a.previous.as_deref() },
        &model,
        previous.as_ref(),
        &file,
        &res,
    );
    files::write_atomic(&a.out, &html)?;
    eprintln!("wrote {}", a.out.display());
    Ok(())
}

struct Sources<'a> {
    model: &'a Path,
    samples: &'a Path,
    previous: Option<&'a Path>,
}

const STYLE: &str = "body{font-family:sans-serif;margin:24px;max-width:1400px;color:#222}\
h1{font-size:22px}h2{font-size:17px;margin-top:28px;border-bottom:1px solid #ccc}\
.plots{display:flex;flex-wrap:wrap;gap:20px;align-items:flex-start}figure{margin:0}figcaption{font-size:12px;color:#444}\
table{border-collapse:collapse;font-size:12px}td,th{border:1px solid #ccc;padding:2px 6px;text-align:right}\
td:first-child,th:first-child{text-align:left}tr.large td{background:#fde2e2;font-weight:bold}\
td.status{color:#777;font-style:italic}.key{display:inline-block;width:10px;height:10px;margin:0 4px 0 10px}\
p.note{font-size:13px;color:#444;max-width:900px}";

fn render(
    src: &Sources,
    model: &ModelFile,
    previous: Option<&ModelFile>,
    file: &SamplesFile,
    res: &Residuals,
) -> String {
    let m = &model.calibration.model;
    let mut h = String::new();
    let _ = write!(
        h,
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>ecoself calibration report</title><style>{STYLE}</style></head><body>\n<h1>Calibration report</h1>\n"
    );
    let _ = writeln!(
        h,
        "<p class=\"note\">Model <code>{}</code> (version {}, derived from {}), {} joints, {} cameras; samples <code>{}</code>: {} samples.{}</p>",
        escape(&src.model.display().to_string()),
        model.version,
        model.parent_version,
        m.chain.joint_count(),
        m.cameras.len(),
        escape(&src.samples.display().to_string()),
        file.samples.len(),
        src.previous.map_or(String::new(), |p| format!(" Changes against <code>{}</code>.", escape(&p.display().to_string())))
    );
    summary(&mut h, model, res);
    if !res.pixels.is_empty() {
        image_section(&mut h, model, res);
    }
    joint_section(&mut h, model, file, res);
    stages_section(&mut h, model);
    parameters_section(&mut h, model, previous);
    h.push_str("</body></html>\n");
    h
}

fn summary(h: &mut String, model: &ModelFile, res: &Residuals) {
    h.push_str("<table class=\"summary\"><tr><th>measurements</th><th>count</th><th>RMS error</th><th>max</th></tr>\n");
    let mut row = |name: String, lengths: Vec<f64>, unit: &str| {
        let max = lengths.iter().copied().fold(0.0, f64::max);
        if let Some(rms) = residuals::rms(lengths.iter().copied()) {
            let _ = writeln!(
                h,
                "<tr><td>{name}</td><td>{}</td><td>{rms:.3} {unit}</td><td>{max:.3} {unit}</td></tr>",
                lengths.len()
            );
        }
    };
    for c in 0..model.calibration.model.cameras.len() {
        row(
            format!("camera {}", c + 1),
            res.pixels.iter().filter(|r| r.camera == c).map(|r| r.error.norm()).collect(),
            "px",
        );
    }
    row("3D points".into(), res.points.iter().map(|r| r.error.norm()).collect(), "mm");
    h.push_str("</table>\n");
    if res.unpredicted > 0 {
        let _ = writeln!(
            h,
            "<p class=\"note\">{} views the model predicts behind their camera are left out.</p>",
            res.unpredicted
        );
    }
}

fn key(colour: &str) -> String {
    format!("<span class=\"key\" style=\"background:{colour}\"></span>")
}

fn image_section(h: &mut String, model: &ModelFile, res: &Residuals) {
    let cams = &model.calibration.model.cameras;
    // One scale for all cameras, so their errors compare at a glance.
    let lengths: Vec<f64> = res.pixels.iter().map(|r| r.error.norm()).collect();
    let scale = plots::magnification(cams.iter().map(|c| c.width).max().unwrap_or(640), &lengths);
    let _ = writeln!(
        h,
        "<h2>Residuals over the image</h2>\n<p class=\"note\">Each dot is an observed pixel; its line points to where the model predicts it, the error magnified <b>×{scale}</b> (a line of {scale} px on the image axes is a 1 px error). A pattern across the image (lines that turn about the centre, or grow towards the corners) is a camera's pose or distortion; errors that follow the arm's reach are kinematic.</p>\n<div class=\"plots\">"
    );
    for (c, cam) in cams.iter().enumerate() {
        let mine: Vec<_> = res.pixels.iter().filter(|r| r.camera == c).collect();
        let rms = residuals::rms(mine.iter().map(|r| r.error.norm())).unwrap_or(0.0);
        let _ = writeln!(
            h,
            "<figure>{}<figcaption>camera {}: {} views, RMS {rms:.3} px, errors ×{scale}</figcaption></figure>",
            plots::image_residuals(cam, c + 1, &mine, scale),
            c + 1,
            mine.len()
        );
    }
    h.push_str("</div>\n");
}

fn joint_section(h: &mut String, model: &ModelFile, file: &SamplesFile, res: &Residuals) {
    let pixels = !res.pixels.is_empty();
    let (unit, names) = if pixels { ("px", &["u", "v"][..]) } else { ("mm", &["x", "y", "z"][..]) };
    let legend: String = names.iter().zip(plots::COLOURS).map(|(n, c)| format!("{}{n}", key(c))).collect();
    let _ = writeln!(
        h,
        "<h2>Residual against joint reading</h2>\n<p class=\"note\">Signed error (measured − predicted) per component against each joint's motor reading{}:{legend}; the lines are the medians over 16 bins of the reading. A wrong encoder offset shows as a smooth wave in its joint's reading, a wrong gear ratio as one whose size grows away from the joint's zero.</p>\n<div class=\"plots\">",
        if pixels { ", all cameras together" } else { "" }
    );
    for j in 0..model.calibration.model.chain.joint_count() {
        let points: Vec<(f64, Vec<f64>)> = if pixels {
            res.pixels.iter().map(|r| (file.samples[r.sample].q[j], vec![r.error.x, r.error.y])).collect()
        } else {
            res.points
                .iter()
                .map(|r| (file.samples[r.sample].q[j], r.error.iter().copied().collect()))
                .collect()
        };
        let (svg, beyond) = plots::joint_residuals(j + 1, &points, unit);
        let edge = if beyond > 0 {
            format!(", {beyond} beyond the axis drawn on its edge (open circles)")
        } else {
            String::new()
        };
        let _ = writeln!(h, "<figure>{svg}<figcaption>joint {}{edge}</figcaption></figure>", j + 1);
    }
    h.push_str("</div>\n");
}

fn stages_section(h: &mut String, model: &ModelFile) {
    let pixel_unit = if model.calibration.model.cameras.is_empty() { "mm" } else { "px" };
    h.push_str("<h2>Fit stages</h2>\n<table class=\"stages\"><tr><th>stage</th><th>observations</th><th>free parameters</th><th>RMS before</th><th>RMS after</th><th>iterations</th><th>termination</th></tr>\n");
    for s in &model.stages {
        let unit = if s.name == "3D refinement" { "mm" } else { pixel_unit };
        let _ = writeln!(
            h,
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{:.4} {unit}</td><td>{:.4} {unit}</td><td>{}</td><td>{}</td></tr>",
            escape(&s.name),
            s.observations,
            s.free_parameters,
            s.initial_rms,
            s.final_rms,
            s.iterations,
            escape(&s.termination)
        );
        if let Some(p) = &s.camera_prior {
            let groups: Vec<String> = p
                .groups
                .iter()
                .map(|g| {
                    format!(
                        "{} ×{:.2} (χ² {:.1} / redundancy {:.1})",
                        escape(&g.group),
                        g.scale,
                        g.chi2,
                        g.redundancy
                    )
                })
                .collect();
            let _ = writeln!(
                h,
                "<tr><td colspan=\"7\" class=\"status\">camera prior: pixel σ {:.3} px; σ scale per group: {}</td></tr>",
                p.pixel_sigma,
                groups.join(", ")
            );
        }
    }
    if model.stages.is_empty() {
        h.push_str("<tr><td colspan=\"7\">the model file records no stages</td></tr>\n");
    }
    h.push_str("</table>\n");
}

fn parameters_section(h: &mut String, model: &ModelFile, previous: Option<&ModelFile>) {
    let rows = parameters::rows(model, previous);
    let _ = writeln!(
        h,
        "<h2>Parameters</h2>\n<p class=\"note\">σ from the model's covariance{}. <i>gauge</i> (in the σ column): fixed by a symmetry of the model (the world frame, the scale, the end-effector's frame); <i>pinned/held</i> (in the σ column): pinned by the user, or held by an adaptation because its samples could not determine it. Pose rows (base, camera rot/pos) are steps, not values: their σ and change are in the directions the fit moves them.{}</p>",
        if model.calibration.covariance.is_none() { " (this model file has none)" } else { "" },
        if previous.is_some() {
            format!(" Δ is this model minus the previous; Δ/σ uses the previous model's σ, and rows from {LARGE_CHANGE}σ are highlighted.")
        } else {
            String::new()
        }
    );
    // The arm's table and each camera's side by side: one long table was most of the page.
    h.push_str("<div class=\"plots\">\n");
    let mut group = None;
    for r in rows {
        let this = if r.name.starts_with("camera") { r.name.split('.').next().unwrap_or("") } else { "arm" }
            .to_string();
        if group.as_ref() != Some(&this) {
            if group.is_some() {
                h.push_str("</table>\n");
            }
            h.push_str(
                "<table class=\"parameters\"><tr><th>parameter</th><th>value</th><th>unit</th><th>σ</th>",
            );
            if previous.is_some() {
                h.push_str("<th>Δ</th><th>Δ/σ</th>");
            }
            h.push_str("</tr>\n");
            group = Some(this);
        }
        let ratio = r.change.as_ref().and_then(|c| c.in_sigmas());
        let large = ratio.is_some_and(|x| x.abs() >= LARGE_CHANGE);
        // Where there is no σ, the σ cell says what fixed the parameter.
        let sigma = match (r.status, r.sigma) {
            (Status::Gauge, _) => "<td class=\"status\">gauge</td>".to_string(),
            (Status::Pinned, _) => "<td class=\"status\">pinned/held</td>".to_string(),
            (Status::Free, s) => format!("<td>{}</td>", s.map_or("—".into(), |s| format!("{s:.3e}"))),
        };
        let _ = write!(
            h,
            "<tr{}><td>{}</td><td>{}</td><td>{}</td>{sigma}",
            if large { " class=\"large\"" } else { "" },
            escape(&r.name),
            r.value.map_or("—".into(), |v| format!("{v:.6}")),
            r.unit
        );
        if let Some(c) = &r.change {
            let _ = write!(
                h,
                "<td>{:.3e}</td><td>{}</td>",
                c.delta,
                ratio.map_or("—".into(), |x| format!("{x:+.2}"))
            );
        }
        h.push_str("</tr>\n");
    }
    h.push_str("</table>\n</div>\n");
}
