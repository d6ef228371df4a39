//! Human-readable fit reports.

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
    let m: &Model = &cal.model;
    let std = |i: usize| cal.covariance.as_ref().map(|c| c[(i, i)].max(0.0).sqrt());
    writeln!(out, "{:<16} {:>14} {:>12}", "parameter", "value", "std").unwrap();
    let values = parameter_values(m);
    for (i, (name, value)) in m.parameter_names().iter().zip(values).enumerate() {
        if name.contains(".rot") || name.contains(".pos") || name.starts_with("base.") {
            continue;
        }
        let s = if cal.pinned[i] {
            "pinned".to_string()
        } else {
            std(i).map_or("-".into(), |s| format!("{s:.3e}"))
        };
        writeln!(out, "{name:<16} {value:>14.6} {s:>12}").unwrap();
    }
    out
}

pub fn stage_line(s: &StageReport) -> String {
    let mut line = format!(
        "{:<36} {:>5} obs {:>3} free  rms {:>10.4} -> {:>10.6}  ({} iterations, {:?})",
        s.name, s.observations, s.free_parameters, s.initial_rms, s.final_rms, s.iterations, s.termination
    );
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
fn parameter_values(m: &Model) -> Vec<f64> {
    let mut v = vec![0.0; 6];
    for j in &m.chain.joints {
        v.extend([j.d, j.r, j.alpha, j.beta, j.offset, j.gear]);
    }
    v.extend(m.chain.tool.iter());
    for c in &m.cameras {
        v.extend(c.intrinsics.to_array());
        v.extend([0.0; 6]);
    }
    v
}
