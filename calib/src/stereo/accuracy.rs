//! The paper's stereo accuracy figure: triangulate every board corner seen by two or more
//! cameras (`crate::triangulate`) and take the standard deviation of the distances between adjacent reconstructed
//! corners, which should all equal the square size (28 mm in the paper: SD 1.66 mm after
//! standard calibration, 1.09 mm after full-model learning). Usable on any set of cameras,
//! so the same figure can be computed again after the arm refines them.

use super::Corner;
use crate::camera::Camera;
use crate::triangulate::{triangulate, View};
use nalgebra::{Point2, Vector3};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Statistics of the reconstructed square sides, mm.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SquareWidths {
    /// Number of adjacent-corner distances measured (each board edge once).
    pub count: usize,
    pub mean: f64,
    /// Sample standard deviation (n − 1).
    pub sd: f64,
}

/// A board corner in one view: `(view, i, j)`.
type CornerKey = (u32, usize, usize);

/// Triangulates every `(view, i, j)` corner detected by at least two of `cameras` and
/// measures the distance to its reconstructed neighbours `(i+1, j)` and `(i, j+1)`.
/// Corners naming a camera beyond `cameras` are not used. `None` with fewer than two
/// distances.
pub fn square_widths(cameras: &[Camera], corners: &[Corner]) -> Option<SquareWidths> {
    let mut seen: BTreeMap<CornerKey, Vec<(usize, Point2<f64>)>> = BTreeMap::new();
    for c in corners.iter().filter(|c| c.camera < cameras.len()) {
        seen.entry((c.view, c.i, c.j)).or_default().push((c.camera, c.pixel));
    }
    let points: BTreeMap<CornerKey, Vector3<f64>> = seen
        .into_iter()
        .filter_map(|(key, obs)| {
            let views: Vec<View> = obs.iter().map(|&(k, p)| (&cameras[k], p)).collect();
            triangulate(&views).map(|x| (key, x))
        })
        .collect();
    let mut widths = Vec::new();
    for (&(view, i, j), x) in &points {
        for next in [(view, i + 1, j), (view, i, j + 1)] {
            if let Some(y) = points.get(&next) {
                widths.push((x - y).norm());
            }
        }
    }
    if widths.len() < 2 {
        return None;
    }
    let n = widths.len() as f64;
    let mean = widths.iter().sum::<f64>() / n;
    let sd = (widths.iter().map(|w| (w - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
    Some(SquareWidths { count: widths.len(), mean, sd })
}
