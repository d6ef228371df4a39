//! A nominal model's uncertainty: a robot described by its drawings (a URDF) is built to
//! manufacturing tolerances, not exactly. As a covariance, the tolerances make the nominal
//! model a prior like a calibrated one's, so the first adaptation (`pipeline::adapt`) moves
//! each parameter as far as the data say, and no farther than the tolerance, instead of
//! fitting 40-odd free parameters to the few samples since an alarm.

use crate::kinematics::{ALPHA, BASE_DIM, BETA, GEAR, JOINT_DIM, OFFSET};
use crate::model::Model;
use crate::pipeline::CameraPrior;
use nalgebra::DMatrix;

/// Standard deviations of a built robot around its drawings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tolerances {
    /// Link lengths, base translation and tool point (mm).
    pub length_mm: f64,
    /// Link twists, Hayati β and base rotation (rad).
    pub angle_rad: f64,
    /// Encoder zeros, in joint radians (scaled by the gear to motor radians).
    pub offset_rad: f64,
    /// Gear ratios, relative.
    pub gear_rel: f64,
}

impl Default for Tolerances {
    /// A machined industrial arm before calibration: 1 mm, 2 mrad, 5 mrad encoder zeros,
    /// gear ratios exact to 10⁻⁴.
    fn default() -> Self {
        Tolerances { length_mm: 1.0, angle_rad: 2e-3, offset_rad: 5e-3, gear_rel: 1e-4 }
    }
}

/// Diagonal covariance over `model`'s parameters: the tolerances for the chain, the
/// chessboard-grade prior for the cameras (`CameraPrior::chessboard_sigmas`), 0 where
/// `pinned`.
pub fn covariance(model: &Model, pinned: &[bool], tol: &Tolerances) -> DMatrix<f64> {
    let chain = &model.chain;
    let cdim = chain.dim();
    let sigma = |i: usize| -> f64 {
        if i < BASE_DIM {
            return if i < 3 { tol.angle_rad } else { tol.length_mm };
        }
        if i >= chain.tool_index(0) {
            return tol.length_mm;
        }
        let (joint, k) = ((i - BASE_DIM) / JOINT_DIM, (i - BASE_DIM) % JOINT_DIM);
        let gear = chain.joints[joint].gear.abs();
        match k {
            OFFSET => tol.offset_rad * gear,
            GEAR => tol.gear_rel * gear,
            ALPHA | BETA => tol.angle_rad,
            _ => tol.length_mm,
        }
    };
    let mut sd: Vec<f64> = (0..cdim).map(sigma).collect();
    for cam in &model.cameras {
        sd.extend(CameraPrior::chessboard_sigmas(cam));
    }
    DMatrix::from_diagonal(&nalgebra::DVector::from_iterator(
        sd.len(),
        sd.iter().zip(pinned).map(|(s, &p)| if p { 0.0 } else { s * s }),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::{Chain, Joint, Pose};

    #[test]
    fn each_parameter_gets_its_tolerance_and_pins_get_none() {
        let robot_chain = Chain {
            base: Pose::identity(),
            joints: vec![Joint { d: 1.0, r: 2.0, alpha: 0.3, beta: 0.0, offset: 0.0, gear: 101.0 }; 2],
            tool: nalgebra::Vector3::new(10.0, 0.0, 5.0),
            backlash: Vec::new(),
            compliance: Vec::new(),
            loads: None,
        };
        let model = Model { chain: robot_chain, cameras: vec![] };
        let pins = model.gauge_pins(0.17);
        let tol = Tolerances::default();
        let c = covariance(&model, &pins, &tol);
        let names = model.parameter_names();
        let sd = |name: &str| {
            let i = names.iter().position(|n| n == name).unwrap();
            c[(i, i)].sqrt()
        };
        assert_eq!(sd("joint1.r"), 1.0);
        assert_eq!(sd("joint1.alpha"), 2e-3);
        assert!((sd("joint1.offset") - 5e-3 * 101.0).abs() < 1e-12);
        assert!((sd("joint2.gear") - 101e-4).abs() < 1e-12);
        assert_eq!(sd("base.rx"), 2e-3);
        assert_eq!(sd("tool.x"), 1.0);
        assert_eq!(sd("base.rz"), 0.0, "pinned by the gauge");
        assert_eq!(sd("tool.y"), 0.0, "pinned by the gauge");
    }
}
