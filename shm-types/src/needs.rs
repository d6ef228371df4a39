//! What a first calibration still needs, for a controller that drives the arm: the paper's
//! Circle Point Analysis wants the home pose, then each joint alone swept through an arc, then
//! some poses anywhere. The daemon finds these motions in whatever the arm does; a controller
//! that wants to be done sooner drives `next_q`.

use iceoryx2::prelude::ZeroCopySend;

use crate::{FORMAT_VERSION, MAX_JOINTS};

code_enum! {
    /// What [`CalibrationNeeds::next_q`] is.
    pub enum NextPose {
        /// Nothing more is needed (calibrated, or calibrating now).
        None = 0,
        /// Drive to the home pose (`next_q`; NaN entries: any reading, the first still pose
        /// becomes home).
        Home = 1,
        /// Drive joint `next_joint` alone to `next_q` (every other joint at home).
        Arc = 2,
        /// Any pose away from home, several joints moved (`next_q` is NaN).
        Anywhere = 3,
        /// Drive every joint to `next_q`: among the poses away from home, the one the
        /// provisional model fitted so far is least sure of (`calib::design`), so the first
        /// calibration needs fewer poses. Any other pose away from home still counts.
        Proposed = 4,
    }
}

/// Published on `ecoself/needs` (history 1) while the daemon has no model.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("ecoself::CalibrationNeeds")]
pub struct CalibrationNeeds {
    /// [`FORMAT_VERSION`].
    pub format_version: u32,
    /// Number of valid entries in the per-joint arrays.
    pub n_joints: u32,
    /// 1 while no home sample has been seen.
    pub home_needed: u32,
    /// Samples still wanted away from home (several joints moved).
    pub random_needed: u32,
    /// Still-pose samples still wanted on each joint's arc.
    pub arc_needed: [u32; MAX_JOINTS],
    /// A [`NextPose`] code.
    pub next_kind: u32,
    /// For [`NextPose::Arc`], the joint to move (0-based).
    pub next_joint: u32,
    /// The home readings (rad; NaN until known).
    pub home_q: [f64; MAX_JOINTS],
    /// The pose to drive to next (rad; NaN where any reading will do).
    pub next_q: [f64; MAX_JOINTS],
}

impl CalibrationNeeds {
    /// Nothing needed, for `n_joints` joints.
    pub fn none(n_joints: usize) -> Self {
        Self {
            format_version: FORMAT_VERSION,
            n_joints: n_joints.min(MAX_JOINTS) as u32,
            home_needed: 0,
            random_needed: 0,
            arc_needed: [0; MAX_JOINTS],
            next_kind: NextPose::None as u32,
            next_joint: 0,
            home_q: [f64::NAN; MAX_JOINTS],
            next_q: [f64::NAN; MAX_JOINTS],
        }
    }
}
