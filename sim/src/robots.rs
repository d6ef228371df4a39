//! Robots with known parameters: the Nico-like arm of the paper and randomised chains with
//! parallel and intersecting axes.

use calib::kinematics::{so3_exp, Chain, Joint, Pose};
use nalgebra::{Matrix3, Vector3};
use rand::Rng;
use std::f64::consts::FRAC_PI_2;

/// A simulated robot: the true chain and each joint's DH-angle range (rad).
#[derive(Clone, Debug)]
pub struct Robot {
    pub name: String,
    pub chain: Chain,
    pub limits: Vec<(f64, f64)>,
}

/// Motor readings of DH angles `angles` on `chain`.
pub fn readings(chain: &Chain, angles: &[f64]) -> Vec<f64> {
    chain.joints.iter().zip(angles).map(|(j, &t)| j.reading(t)).collect()
}

/// DH angles of motor readings `q` on `chain`.
pub fn angles(chain: &Chain, q: &[f64]) -> Vec<f64> {
    chain.joints.iter().zip(q).map(|(j, &q)| j.angle(q)).collect()
}

impl Robot {
    /// DH angles to motor readings.
    pub fn readings(&self, angles: &[f64]) -> Vec<f64> {
        readings(&self.chain, angles)
    }

    /// Angles at the middle of every range: the CPA home.
    pub fn home_angles(&self) -> Vec<f64> {
        self.limits.iter().map(|(lo, hi)| 0.5 * (lo + hi)).collect()
    }

    /// Same robot holding a tool: the end-effector moves by `offset` (mm, last frame).
    pub fn with_tool(&self, offset: Vector3<f64>) -> Robot {
        let mut r = self.clone();
        r.chain.tool += offset;
        r.name = format!("{} + tool", self.name);
        r
    }
}

/// Upper arm (shoulder to elbow) and forearm (elbow to end-effector) of the paper's Nico.
pub const NICO_UPPER_ARM: f64 = 130.0;
pub const NICO_FOREARM: f64 = 127.0;
/// Offset of the tracked marker from the forearm axis (mm): the paper's marker sits on the
/// back of the hand, which also makes forearm roll observable.
const NICO_MARKER_OFFSET: f64 = 25.0;

/// The paper's 4 DOF: two intersecting shoulder axes, two intersecting elbow axes, the elbow
/// flexion parallel to the second shoulder axis. Expressed in camera 1's frame (x right,
/// y down, z forward): the right shoulder sits below-left of the cameras, the arm reaching
/// forward into the stereo field of view.
pub fn nico_arm() -> Robot {
    let base = Pose {
        // z_1 lateral (camera x), x_1 pointing forward (camera z).
        rotation: Matrix3::from_columns(&[Vector3::z(), -Vector3::y(), Vector3::x()]),
        translation: Vector3::new(-10.0, 10.0, 200.0),
    };
    let tool_z = (NICO_FOREARM * NICO_FOREARM - NICO_MARKER_OFFSET * NICO_MARKER_OFFSET).sqrt();
    let chain = Chain {
        base,
        joints: vec![
            Joint { d: 0.0, r: 0.0, alpha: FRAC_PI_2, beta: 0.0, offset: 0.12, gear: 1.0 },
            Joint { d: 0.0, r: NICO_UPPER_ARM, alpha: 0.0, beta: 0.0, offset: -0.31, gear: 1.0 },
            Joint { d: 0.0, r: 0.0, alpha: FRAC_PI_2, beta: 0.0, offset: 0.07, gear: 1.0 },
            Joint { d: 0.0, r: 0.0, alpha: 0.0, beta: 0.0, offset: -0.18, gear: 1.0 },
        ],
        tool: Vector3::new(NICO_MARKER_OFFSET, 0.0, tool_z),
        backlash: Vec::new(),
        compliance: Vec::new(),
        loads: None,
    };
    let deg = |a: f64, b: f64| (a.to_radians(), b.to_radians());
    Robot {
        name: "nico-arm".into(),
        chain,
        limits: vec![deg(-60.0, 20.0), deg(-40.0, 40.0), deg(-10.0, 100.0), deg(-70.0, 70.0)],
    }
}

/// Kind of relation between consecutive axes in a random robot.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AxisRelation {
    General,
    Parallel,
    /// Parallel up to a few degrees of manufacturing error (Hayati's case).
    NearlyParallel,
    Intersecting,
}

/// A random `n`-joint robot whose consecutive axes follow `relations` (length n−1),
/// placed about 600 mm in front of the measurement frame's origin.
pub fn random_robot<R: Rng>(rng: &mut R, relations: &[AxisRelation]) -> Robot {
    let n = relations.len() + 1;
    let mut joints = Vec::with_capacity(n);
    for rel in relations {
        let tilt = |rng: &mut R| rng.gen_range(0.5f64..3.0).to_radians() * sign(rng);
        let (r, alpha, beta) = match rel {
            AxisRelation::General => (rng.gen_range(30.0..120.0), rng.gen_range(0.4..1.4) * sign(rng), 0.0),
            AxisRelation::Parallel => (rng.gen_range(60.0..140.0), 0.0, 0.0),
            AxisRelation::NearlyParallel => (rng.gen_range(60.0..140.0), tilt(rng), tilt(rng)),
            AxisRelation::Intersecting => (0.0, rng.gen_range(0.6..1.5) * sign(rng), 0.0),
        };
        let parallel = matches!(rel, AxisRelation::Parallel | AxisRelation::NearlyParallel);
        joints.push(Joint {
            d: if parallel { 0.0 } else { rng.gen_range(-50.0..50.0) },
            r,
            alpha,
            beta,
            offset: rng.gen_range(-0.5..0.5),
            gear: rng.gen_range(0.5..3.0),
        });
    }
    joints.push(Joint {
        d: 0.0,
        r: 0.0,
        alpha: 0.0,
        beta: 0.0,
        offset: rng.gen_range(-0.5..0.5),
        gear: rng.gen_range(0.5..3.0),
    });
    let w = Vector3::new(rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0));
    let base = Pose { rotation: so3_exp(&w), translation: Vector3::new(0.0, 0.0, 600.0) };
    let tool = Vector3::new(rng.gen_range(30.0..90.0), 0.0, rng.gen_range(-40.0..60.0));
    let limits = (0..n).map(|_| (-1.2, 1.2)).collect();
    Robot {
        name: format!("random-{n}"),
        chain: Chain { base, joints, tool, backlash: Vec::new(), compliance: Vec::new(), loads: None },
        limits,
    }
}

fn sign<R: Rng>(rng: &mut R) -> f64 {
    if rng.gen_bool(0.5) {
        1.0
    } else {
        -1.0
    }
}

/// A screwdriver of `length` mm held in the hand: mostly along the forearm direction (the
/// last frame's z), slightly off it, as a real grip is.
pub fn tool_offset(length: f64) -> Vector3<f64> {
    Vector3::new(0.15, 0.1, 0.98).normalize() * length
}
