//! Observations of the end-effector: joint readings with a 3D tracker point and/or pixels.

use nalgebra::{Point2, Vector3};

/// How a sample was taken (paper Algorithm 1 and §III-A3).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Tag {
    /// The CPA home pose.
    Home,
    /// A CPA pose on the arc of one joint (0-based index) moved alone from home.
    Arc(usize),
    /// A pose anywhere, for refinement or testing.
    Random,
}

/// One sample: motor readings (rad), optionally a tracker point (mm) and pixels per camera.
#[derive(Clone, Debug, PartialEq)]
pub struct Sample {
    pub tag: Tag,
    pub q: Vec<f64>,
    pub point: Option<Vector3<f64>>,
    /// One entry per camera; `None` where the camera did not see the end-effector.
    pub pixels: Vec<Option<Point2<f64>>>,
    /// The side each joint was driven into the pose from (`kinematics::Approach`), as the
    /// encoder stream showed it; empty where it is not known (a file without the columns),
    /// and then [`approach_from_order`] infers it from the samples' order.
    pub approach: Vec<i8>,
    /// One per camera where the sample's source knows it: the σ (px) of its pixel, as the
    /// daemon's poses give it (one frame's σ, more where the pose's frames disagreed, see
    /// `daemon::poses`); empty where not known, and then the pixels of such samples weigh
    /// alike. Entries of cameras that did not see the sample are not used.
    pub pixel_sigma: Vec<f64>,
}

/// Camera `c`'s entry of a [`Sample::pixel_sigma`], where it is a usable σ (finite, > 0):
/// what every reader of the σ takes, so a fit and the monitor never disagree on which are known.
pub fn known_sigma(pixel_sigma: &[f64], c: usize) -> Option<f64> {
    pixel_sigma.get(c).copied().filter(|v| *v > 0.0 && v.is_finite())
}

impl Sample {
    /// Number of cameras that saw this sample.
    pub fn views(&self) -> usize {
        self.pixels.iter().filter(|p| p.is_some()).count()
    }
}

/// Each sample's approach ([`Sample::approach`]) where it is given, else inferred from the
/// samples in the order the arm visited them: a joint's side is the sign of its reading's
/// change from the previous sample, kept where the reading did not change, and 0 before the
/// joint first moved. Exact for an arm that moved straight from pose to pose and was seen
/// at each; a pose the cameras missed between two samples, or a move that overshot and came
/// back, is not in the samples, so an encoder stream's `approach` is better where there is one.
pub fn approach_from_order(samples: &[Sample]) -> Vec<Vec<i8>> {
    let mut sides: Vec<i8> = Vec::new();
    let mut previous: Option<&[f64]> = None;
    samples
        .iter()
        .map(|s| {
            if sides.len() != s.q.len() {
                sides = vec![0; s.q.len()];
            }
            if let Some(p) = previous.filter(|p| p.len() == s.q.len()) {
                for ((side, q), p) in sides.iter_mut().zip(&s.q).zip(p) {
                    if q != p {
                        *side = if q > p { 1 } else { -1 };
                    }
                }
            }
            previous = Some(&s.q);
            if s.approach.is_empty() {
                sides.clone()
            } else {
                s.approach.clone()
            }
        })
        .collect()
}
