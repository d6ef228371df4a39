//! What a real arm and its marker do that the geometric DH model leaves out: backlash,
//! gravity compliance, a marker off the tool point, a disc marker's perspective centre bias,
//! and (streaming only) camera stamp jitter and dropped frames.
//!
//! The simulated arm is otherwise exactly a DH chain, so figures from it say more about the
//! solver than about an arm. Each effect here is on its own switch, so a figure can be
//! traced to the effect behind it, and [`Imperfections::none`] is exactly the perfect arm
//! (no arithmetic and no random draws, so seeded datasets and recorded fixtures stay
//! bit-identical). The truth a calibration is compared against stays the geometric DH
//! model: the estimators model none of these, and the point is to see how gracefully they
//! degrade. Values and sources of [`Imperfections::realistic`]: `docs/simulator.md`.

use crate::robots::{readings, Robot};
use calib::kinematics::{Chain, Loads};
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The most gravity may bend a joint of [`Imperfections::realistic_for`]'s arms (rad): the
/// sag of Nico's shoulder under its realistic compliance, about 0.5°.
pub const SAG_DESIGN_RAD: f64 = 0.5 * std::f64::consts::PI / 180.0;

/// Stiffness of Nico's servos under [`Imperfections::realistic`] (N·m/rad), the least a
/// joint of [`Imperfections::realistic_for`]'s arms gets.
const SERVO_STIFFNESS: f64 = 50.0;

/// Poses over which [`Imperfections::realistic_for`] finds each joint's largest torque.
const SIZING_POSES: usize = 500;

/// Standard gravity (m/s²).
pub const STANDARD_GRAVITY: f64 = 9.806_65;

/// Every imperfection, each `None` when off.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Imperfections {
    pub backlash: Option<Backlash>,
    pub compliance: Option<Compliance>,
    /// Where the detected marker sits relative to the tool point (mm, last link's frame).
    pub marker_offset: Option<Vector3<f64>>,
    pub disc: Option<DiscMarker>,
    /// Streaming scenario only (the batch `Rig` has no time).
    pub stamps: Option<StampErrors>,
}

/// Per-joint backlash: the encoder is on the motor side, so between motor and link there is
/// a deadband of width `deadband[j]` (rad of DH angle), and the link lags the encoder by
/// half of it in the direction it was last driven.
#[derive(Clone, Debug, PartialEq)]
pub struct Backlash {
    pub deadband: Vec<f64>,
}

/// Joint compliance under gravity: each joint deflects by the gravity torque about its axis
/// over its stiffness. Masses are point masses at the link centres (the midpoint of a
/// link's two frame origins; the last link's runs from its joint to the tool point) and at
/// the tool point.
#[derive(Clone, Debug, PartialEq)]
pub struct Compliance {
    /// Mass of the link each joint moves (kg), one per joint.
    pub link_masses: Vec<f64>,
    /// Mass at the tool point (kg).
    pub tool_mass: f64,
    /// Torsional stiffness of each joint (N·m/rad).
    pub stiffness: Vec<f64>,
    pub gravity: Gravity,
}

/// Which way is down.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Gravity {
    /// −z of the base frame (frame 1): an arm standing on its first axis.
    BaseDown,
    /// A direction in the world (measurement) frame; its length is ignored.
    World(Vector3<f64>),
}

/// A disc marker: its detected centre is the centre of the ellipse it projects to, which is
/// not the projection of its centre when it is seen obliquely. Either face counts as the
/// one seen (no self-occlusion: the visibility rule stays the camera's image bounds).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DiscMarker {
    /// Radius (mm).
    pub radius: f64,
    /// The disc's normal in the last link's frame (normalised on use).
    pub normal: Vector3<f64>,
}

/// Camera timing errors of the streaming scenario.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StampErrors {
    /// Standard deviation of each frame's stamp error (ns), Gaussian, around any constant
    /// stamp offset the scenario has.
    pub jitter_ns: f64,
    /// Probability that a camera frame is lost.
    pub drop_rate: f64,
}

impl Imperfections {
    /// The perfect arm: today's behaviour, bit for bit.
    pub fn none() -> Imperfections {
        Imperfections::default()
    }

    /// The arm `geometric` as an estimator with the extended model would know it if it knew
    /// the truth: its true deadbands (`backlash`: 0 where there is none; empty when the model
    /// has no backlash) and, with `loads`, its true compliances (1/stiffness, 0 on a stiff
    /// arm). An oracle starts here.
    pub fn true_chain(&self, geometric: &Chain, backlash: bool, loads: Option<Loads>) -> Chain {
        let n = geometric.joint_count();
        Chain {
            backlash: match (&self.backlash, backlash) {
                (_, false) => Vec::new(),
                (Some(b), true) => b.deadband.clone(),
                (None, true) => vec![0.0; n],
            },
            compliance: match (&self.compliance, &loads) {
                (_, None) => Vec::new(),
                (Some(c), Some(_)) => c.stiffness.iter().map(|k| 1.0 / k).collect(),
                (None, Some(_)) => vec![0.0; n],
            },
            loads,
            ..geometric.clone()
        }
    }

    /// [`Imperfections::realistic`]'s compliance alone: the Nico arm sagging under its links
    /// and a held tool's mass, rigid otherwise.
    pub fn sagging() -> Imperfections {
        Imperfections { compliance: Imperfections::realistic().compliance, ..Imperfections::none() }
    }

    /// Every effect at a plausible size for the simulated Nico arm (4 joints, world frame =
    /// camera 1 with y pointing down). Values and their sources: `docs/simulator.md`.
    pub fn realistic() -> Imperfections {
        Imperfections {
            backlash: Some(Backlash { deadband: vec![0.33f64.to_radians(); 4] }),
            compliance: Some(Compliance {
                link_masses: vec![0.05, 0.20, 0.05, 0.15],
                tool_mass: 0.0,
                stiffness: vec![SERVO_STIFFNESS; 4],
                gravity: Gravity::World(Vector3::y()),
            }),
            marker_offset: Some(Vector3::new(3.0, 1.0, -1.5)),
            disc: Some(DiscMarker { radius: 10.0, normal: Vector3::x() }),
            stamps: Some(StampErrors { jitter_ns: 1.0e6, drop_rate: 0.02 }),
        }
    }

    /// Every effect of [`Imperfections::realistic`] for another servo-class arm seen as the
    /// Nico rig sees its arm (world = camera 1, y pointing down), its compliance sized for
    /// the arm: each link weighs a servo (0.05 kg) plus 1 kg/m of its length at the middle
    /// of the limits (Nico's hand-set masses follow that rule within 0.03 kg), and each
    /// joint is as stiff as Nico's servos (50 N·m/rad) or stiffer, as far as it takes for
    /// gravity to bend it by at most [`SAG_DESIGN_RAD`] over the poses within the limits: a
    /// designer sizes the servos for the load, so a longer arm's shoulder is no floppier.
    pub fn realistic_for(robot: &Robot) -> Imperfections {
        let chain = &robot.chain;
        let n = chain.joint_count();
        let home = chain.frames(&robot.readings(&robot.home_angles()));
        let end = |i: usize| if i + 1 < n { home.frames[i + 1].translation } else { home.end_effector };
        let link_masses: Vec<f64> =
            (0..n).map(|i| 0.05 + 1e-3 * (end(i) - home.frames[i].translation).norm()).collect();
        let unit = Compliance {
            link_masses,
            tool_mass: 0.0,
            stiffness: vec![1.0; n],
            gravity: Gravity::World(Vector3::y()),
        };
        // The largest torque about each joint over poses spread through the limits (a fixed
        // sequence, so the arm is the same in every run).
        let mut rng = ChaCha8Rng::seed_from_u64(0x5a6);
        let mut max_torque = vec![0.0f64; n];
        for _ in 0..SIZING_POSES {
            let angles: Vec<f64> = robot.limits.iter().map(|&(lo, hi)| rng.gen_range(lo..hi)).collect();
            for (m, t) in max_torque.iter_mut().zip(unit.torques(chain, &robot.readings(&angles))) {
                *m = m.max(t.abs());
            }
        }
        let stiffness = max_torque.iter().map(|t| (t / SAG_DESIGN_RAD).max(SERVO_STIFFNESS)).collect();
        let real = Imperfections::realistic();
        Imperfections {
            backlash: Some(Backlash { deadband: vec![real.backlash.unwrap().deadband[0]; n] }),
            compliance: Some(Compliance { stiffness, ..unit }),
            ..real
        }
    }

    /// Whether any effect changes what the tracker or the cameras see of the marker (all
    /// but the stamps): when none does, the samplers skip [`Imperfections::marker`].
    pub fn changes_the_marker(&self) -> bool {
        self.backlash.is_some()
            || self.compliance.is_some()
            || self.marker_offset.is_some()
            || self.disc.is_some()
    }

    /// Where the marker really is when the arm was commanded to DH angles `angles`, its
    /// joints resting on deadband sides `sides` ([`Approach::visit`]): its centre (world mm)
    /// and, with a disc marker, its normal (world, unit).
    pub fn marker(
        &self,
        chain: &Chain,
        angles: &[f64],
        sides: &[f64],
    ) -> (Vector3<f64>, Option<Vector3<f64>>) {
        let mut theta = angles.to_vec();
        if let Some(b) = &self.backlash {
            b.apply(&mut theta, sides);
        }
        if let Some(c) = &self.compliance {
            let deflection = c.deflection(chain, &readings(chain, &theta));
            for (t, d) in theta.iter_mut().zip(deflection) {
                *t += d;
            }
        }
        let frames = chain.frames(&readings(chain, &theta));
        let last = frames.frames[chain.joint_count()];
        let point = match self.marker_offset {
            Some(offset) => last.transform(&(chain.tool + offset)),
            None => frames.end_effector,
        };
        (point, self.disc.map(|d| last.rotation * d.normal.normalize()))
    }

    /// Where a camera at `eye` sees the marker whose centre and normal [`Imperfections::marker`]
    /// gave: the disc's apparent centre, or the centre itself without a disc.
    pub fn seen_from(
        &self,
        eye: &Vector3<f64>,
        centre: &Vector3<f64>,
        normal: Option<Vector3<f64>>,
    ) -> Vector3<f64> {
        match (&self.disc, normal) {
            (Some(disc), Some(n)) => disc.apparent_centre(eye, centre, &n),
            _ => *centre,
        }
    }
}

impl Backlash {
    /// Link angles from encoder-derived angles `theta`, in place: each lags by half its
    /// deadband on the side (`sides[j]` = ±1, 0 before a joint first moves) it came from.
    pub fn apply(&self, theta: &mut [f64], sides: &[f64]) {
        assert_eq!(self.deadband.len(), theta.len(), "one backlash deadband per joint");
        for ((t, b), s) in theta.iter_mut().zip(&self.deadband).zip(sides) {
            *t -= s * b / 2.0;
        }
    }
}

/// The arm's motion history backlash depends on: on which side of its deadband each joint
/// rests, set by the direction it last moved in. A joint that does not move between two
/// poses keeps its side, as a real one does.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Approach {
    previous: Option<Vec<f64>>,
    sides: Vec<f64>,
}

impl Approach {
    /// The arm moves to DH angles `angles`; returns each joint's side: +1 when it last moved
    /// towards larger angles, −1 towards smaller, 0 before it first moved (centred, as after
    /// an unknown start).
    pub fn visit(&mut self, angles: &[f64]) -> &[f64] {
        if self.sides.len() != angles.len() {
            self.sides = vec![0.0; angles.len()];
        }
        if let Some(previous) = &self.previous {
            for ((s, a), p) in self.sides.iter_mut().zip(angles).zip(previous) {
                if a != p {
                    *s = (a - p).signum();
                }
            }
        }
        self.previous = Some(angles.to_vec());
        &self.sides
    }
}

impl Compliance {
    /// These masses and this gravity as an estimator that models compliance is told them
    /// (what a URDF or a datasheet gives), for the arm `chain`.
    pub fn loads(&self, chain: &Chain) -> Loads {
        Loads { link_masses: self.link_masses.clone(), tool_mass: self.tool_mass, down: self.down(chain) }
    }

    /// The direction gravity pulls in, in the world frame.
    fn down(&self, chain: &Chain) -> Vector3<f64> {
        match self.gravity {
            Gravity::BaseDown => -chain.base.rotation.column(2).into_owned(),
            Gravity::World(g) => g.normalize(),
        }
    }

    /// Gravity torque about each joint's axis (N·m) at motor readings `q` of `chain`.
    pub fn torques(&self, chain: &Chain, q: &[f64]) -> Vec<f64> {
        let n = chain.joint_count();
        assert_eq!(self.link_masses.len(), n, "one link mass per joint");
        let f = chain.frames(q);
        let down = self.down(chain);
        let weight = |m: f64| down * (m * STANDARD_GRAVITY);
        // Link i's centre: from its frame origin to the next (the tool point for the last).
        let ends = |i: usize| if i + 1 < n { f.frames[i + 1].translation } else { f.end_effector };
        let masses: Vec<(Vector3<f64>, f64)> = (0..n)
            .map(|i| ((f.frames[i].translation + ends(i)) / 2.0, self.link_masses[i]))
            .chain(std::iter::once((f.end_effector, self.tool_mass)))
            .collect();
        (0..n)
            .map(|j| {
                let (axis, origin) = (f.frames[j].rotation.column(2).into_owned(), f.frames[j].translation);
                // Joint j carries links j.. and the tool; lever arms mm → m.
                let moment: Vector3<f64> =
                    masses[j..].iter().map(|(c, m)| ((c - origin) * 1e-3).cross(&weight(*m))).sum();
                moment.dot(&axis)
            })
            .collect()
    }

    /// Deflection of each joint's DH angle (rad): torque / stiffness, the torque taken at
    /// the undeflected pose (first order: the deflection's own effect on the torque is
    /// smaller by the deflection, a few 1e-3).
    pub fn deflection(&self, chain: &Chain, q: &[f64]) -> Vec<f64> {
        assert_eq!(self.stiffness.len(), chain.joint_count(), "one stiffness per joint");
        self.torques(chain, q).iter().zip(&self.stiffness).map(|(t, k)| t / k).collect()
    }
}

impl DiscMarker {
    /// Where the detected centre of a disc centred at `centre` with world normal `normal`
    /// appears to be, seen from a camera at `eye` (all world, mm): a point displaced across
    /// the ray, so that projecting it through the camera's full model gives the ellipse
    /// centre. With θ the angle between the normal and the ray and D the distance, the
    /// ellipse centre sits `r² sinθ cosθ / (D² − r² sin²θ)` (rad, ≈ r² sin2θ / (2D²))
    /// from the centre's image, towards the disc's nearer edge: exact under a pinhole for a
    /// disc on the optical axis, first order elsewhere (derivation in `docs/simulator.md`).
    pub fn apparent_centre(
        &self,
        eye: &Vector3<f64>,
        centre: &Vector3<f64>,
        normal: &Vector3<f64>,
    ) -> Vector3<f64> {
        let ray = centre - eye;
        let d = ray.norm();
        let u = ray / d;
        // The normal of the face the camera sees.
        let n = if normal.dot(&u) > 0.0 { -normal } else { *normal };
        let cos = -n.dot(&u);
        // n = −cosθ·u + sinθ·t: the disc's edge along +t is the far one.
        let across = n + u * cos;
        let sin = across.norm();
        if sin < 1e-12 {
            return *centre;
        }
        let r2 = self.radius * self.radius;
        let shift = r2 * sin * cos / (d * d - r2 * sin * sin);
        centre - across / sin * (shift * d)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use calib::kinematics::{Joint, Pose};
    use std::f64::consts::FRAC_PI_2;

    /// Two links in a horizontal plane (axes along world z), gravity along −y.
    fn horizontal_arm() -> (Chain, Compliance) {
        let joint = |r| Joint { d: 0.0, r, alpha: 0.0, beta: 0.0, offset: 0.0, gear: 1.0 };
        let chain = Chain {
            base: Pose::identity(),
            joints: vec![joint(200.0), joint(0.0)],
            tool: Vector3::new(100.0, 0.0, 0.0),
            backlash: Vec::new(),
            compliance: Vec::new(),
            loads: None,
        };
        let c = Compliance {
            link_masses: vec![2.0, 1.0],
            tool_mass: 0.5,
            stiffness: vec![1000.0, 500.0],
            gravity: Gravity::World(-Vector3::y()),
        };
        (chain, c)
    }

    #[test]
    fn compliance_matches_torque_over_stiffness_by_hand() {
        let (chain, c) = horizontal_arm();
        // Stretched out along x: link 1's centre at 0.1 m, link 2's at 0.25 m, the tool at
        // 0.3 m; gravity pulls towards −y, a negative torque about +z.
        let g = STANDARD_GRAVITY;
        let t1 = -g * (2.0 * 0.1 + 1.0 * 0.25 + 0.5 * 0.3);
        let t2 = -g * (1.0 * 0.05 + 0.5 * 0.1);
        let d = c.deflection(&chain, &[0.0, 0.0]);
        assert!((d[0] - t1 / 1000.0).abs() < 1e-12, "{} vs {}", d[0], t1 / 1000.0);
        assert!((d[1] - t2 / 500.0).abs() < 1e-12, "{} vs {}", d[1], t2 / 500.0);
        // Pointing straight down (−y) no joint carries a torque; pointing up, neither.
        for q in [[-FRAC_PI_2, 0.0], [FRAC_PI_2, 0.0]] {
            assert!(c.torques(&chain, &q).iter().all(|t| t.abs() < 1e-12), "{q:?}");
        }
        // Gravity along the axes: no torque at all.
        let up = Compliance { gravity: Gravity::BaseDown, ..c.clone() };
        assert!(up.torques(&chain, &[0.3, -0.7]).iter().all(|t| t.abs() < 1e-12));
    }

    #[test]
    fn the_approach_side_follows_the_last_motion_of_each_joint() {
        let mut a = Approach::default();
        assert_eq!(a.visit(&[0.0, 0.0]), &[0.0, 0.0]);
        assert_eq!(a.visit(&[0.2, 0.0]), &[1.0, 0.0]);
        assert_eq!(a.visit(&[0.2, -0.1]), &[1.0, -1.0], "joint 1 did not move: it keeps its side");
        assert_eq!(a.visit(&[0.1, 0.3]), &[-1.0, 1.0]);
    }

    #[test]
    fn the_disc_bias_is_zero_head_on_and_grows_with_the_angle() {
        let disc = DiscMarker { radius: 10.0, normal: Vector3::z() };
        let eye = Vector3::zeros();
        let centre = Vector3::new(0.0, 0.0, 300.0);
        let shift_at = |deg: f64| {
            let normal =
                nalgebra::Rotation3::from_axis_angle(&Vector3::x_axis(), deg.to_radians()) * -Vector3::z();
            let seen = disc.apparent_centre(&eye, &centre, &normal);
            let q = seen / seen.z;
            q.y.hypot(q.x)
        };
        assert_eq!(shift_at(0.0), 0.0);
        let shifts: Vec<f64> = [10.0, 20.0, 30.0, 40.0].iter().map(|&d| shift_at(d)).collect();
        assert!(shifts.windows(2).all(|w| w[1] > w[0]), "{shifts:?}");
        // First order: r² sin2θ / (2D²).
        let want = 100.0 * (60.0f64).to_radians().sin() / (2.0 * 300.0 * 300.0);
        assert!((shifts[2] - want).abs() < 0.01 * want, "{} vs {want}", shifts[2]);
        // The normal's sign does not matter: the camera sees one face.
        let normal = nalgebra::Rotation3::from_axis_angle(&Vector3::x_axis(), 0.5) * Vector3::z();
        assert_eq!(
            disc.apparent_centre(&eye, &centre, &normal),
            disc.apparent_centre(&eye, &centre, &-normal)
        );
    }

    #[test]
    fn the_ellipse_centre_is_the_exact_one_on_the_axis() {
        // Project the rim of a tilted disc and take the midpoint of its extreme image points
        // along the tilt (the ellipse is symmetric across it).
        let disc = DiscMarker { radius: 15.0, normal: Vector3::z() };
        let (centre, tilt) = (Vector3::new(0.0, 0.0, 200.0), 0.7f64);
        let normal = nalgebra::Rotation3::from_axis_angle(&Vector3::x_axis(), tilt) * -Vector3::z();
        let (e1, e2) = (Vector3::x(), normal.cross(&Vector3::x()));
        let ys: Vec<f64> = (0..100_000)
            .map(|k| {
                let phi = k as f64 / 100_000.0 * std::f64::consts::TAU;
                let p = centre + (e1 * phi.cos() + e2 * phi.sin()) * disc.radius;
                p.y / p.z
            })
            .collect();
        let (lo, hi) = ys.iter().fold((f64::MAX, f64::MIN), |(a, b), &y| (a.min(y), b.max(y)));
        let seen = disc.apparent_centre(&Vector3::zeros(), &centre, &normal);
        assert!(
            ((lo + hi) / 2.0 - seen.y / seen.z).abs() < 1e-9,
            "{} vs {}",
            (lo + hi) / 2.0,
            seen.y / seen.z
        );
    }
}
