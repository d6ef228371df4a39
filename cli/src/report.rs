//! Human-readable fit reports.

use calib::formats::json::StageJson;
use calib::model::Model;
use calib::pipeline::{Calibration, StageReport, PRIOR_GROUPS};
use std::fmt::Write;

/// Stages, then each parameter with its standard deviation.
pub fn render(cal: &Calibration) -> String {
    let mut out = String::new();
    for s in &cal.stages {
        out += &stage_line(s);
        out.push('\n');
    }
    writeln!(out, "{:<16} {:>14} {:>12}", "parameter", "value", "std").unwrap();
    for p in parameters(cal) {
        let s = match (p.pinned, p.std) {
            (true, _) => "pinned".to_string(),
            (false, s) => s.map_or("-".into(), |s| format!("{s:.3e}")),
        };
        writeln!(out, "{:<16} {:>14.6} {s:>12}", p.name, p.value).unwrap();
    }
    out
}

/// The report as one JSON object (`--json`; its keys are in docs/formats.md,
/// "Machine-readable output"): the stages as the model file records them, the reported
/// parameters, and the unit warnings.
pub fn json(cal: &Calibration) -> serde_json::Value {
    let stages: Vec<StageJson> = cal.stages.iter().map(StageJson::of).collect();
    let parameters: Vec<serde_json::Value> = parameters(cal)
        .into_iter()
        .map(|p| serde_json::json!({"name": p.name, "value": p.value, "std": p.std, "pinned": p.pinned}))
        .collect();
    serde_json::json!({
        "stages": stages,
        "parameters": parameters,
        "warnings": cal.warnings(),
    })
}

/// A parameter as the reports show it.
struct Reported {
    name: String,
    value: f64,
    /// From the covariance; `None` without one, and for a pinned parameter.
    std: Option<f64>,
    pinned: bool,
}

/// The parameters with a value of their own, in layout order: not the base's and cameras'
/// pose steps, whose entries are tangent-space increments (always 0 in a fitted model).
fn parameters(cal: &Calibration) -> Vec<Reported> {
    let m: &Model = &cal.model;
    let std = |i: usize| cal.covariance.as_ref().map(|c| c[(i, i)].max(0.0).sqrt());
    m.parameter_names()
        .into_iter()
        .zip(parameter_values(m))
        .enumerate()
        .filter(|(_, (name, _))| {
            !(name.contains(".rot") || name.contains(".pos") || name.starts_with("base."))
        })
        .map(|(i, (name, value))| {
            let pinned = cal.pinned[i];
            Reported { name, value, std: if pinned { None } else { std(i) }, pinned }
        })
        .collect()
}

pub fn stage_line(s: &StageReport) -> String {
    let mut line = format!(
        "{:<36} {:>5} obs {:>3} free  rms {:>10.4} -> {:>10.6}  ({} iterations, {:?})",
        s.name, s.observations, s.free_parameters, s.initial_rms, s.final_rms, s.iterations, s.termination
    );
    if !s.held.is_empty() {
        write!(
            line,
            "\n  held at their start (the data cannot determine them, or they move nothing the data see): {}",
            s.held.join(", ")
        )
        .unwrap();
    }
    if let Some(p) = &s.prior {
        write!(line, "\n  camera prior: pixel σ {:.3} px; σ scale, χ²/redundancy per group:", p.pixel_sigma)
            .unwrap();
        for (g, name) in PRIOR_GROUPS.iter().enumerate() {
            write!(line, " {name} ×{:.2} ({:.1}/{:.1})", p.scale[g], p.chi2[g], p.redundancy[g]).unwrap();
        }
    }
    line
}

/// Values of the named (non-tangent) parameters in layout order; tangent-only entries
/// (base and camera pose steps) are zero.
pub fn parameter_values(m: &Model) -> Vec<f64> {
    let mut v = vec![0.0; 6];
    for j in &m.chain.joints {
        v.extend([j.d, j.r, j.alpha, j.beta, j.offset, j.gear]);
    }
    v.extend(m.chain.tool.iter());
    v.extend(&m.chain.backlash);
    v.extend(&m.chain.compliance);
    for c in &m.cameras {
        v.extend(c.intrinsics.to_array());
        v.extend([0.0; 6]);
    }
    v
}
