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
}

impl Sample {
    /// Number of cameras that saw this sample.
    pub fn views(&self) -> usize {
        self.pixels.iter().filter(|p| p.is_some()).count()
    }
}
