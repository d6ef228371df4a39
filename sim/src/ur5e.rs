//! A UR5e-like arm from Universal Robots' published DH table, written as a URDF in the style
//! of ur_description (the way a robot arrives with its URDF), and the robot the URDF import
//! makes of it, with a stereo rig that sees its marker.
//!
//! The DH table (standard DH, metres, radians): Universal Robots, "DH parameters for
//! calculations of kinematics and dynamics", support article,
//! <https://www.universal-robots.com/articles/ur/application-installation/dh-parameters-for-calculations-of-kinematics-and-dynamics/>.

use crate::robots::Robot;
use calib::camera::{Camera, Intrinsics};
use calib::formats::urdf::import;
use nalgebra::{Matrix3, Vector3};
use std::f64::consts::FRAC_PI_2;
use std::fmt::Write;

/// `d_i` (m).
pub const D: [f64; 6] = [0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996];
/// `a_i` (m).
pub const A: [f64; 6] = [0.0, -0.425, -0.3922, 0.0, 0.0, 0.0];
/// `α_i` (rad).
pub const ALPHA: [f64; 6] = [FRAC_PI_2, 0.0, 0.0, FRAC_PI_2, -FRAC_PI_2, 0.0];
/// `world` → `base_link` in the URDF (m, rad yaw): the robot standing on a table.
pub const BASE_XYZ: [f64; 3] = [0.25, -0.5, 0.75];
pub const BASE_YAW: f64 = 0.3;
/// The tracked marker on the flange (m, in `tool0`): off the wrist-3 axis, as any marker
/// must be for that joint to be observable.
pub const MARKER: [f64; 3] = [0.04, 0.015, 0.03];
/// The first joint's ros2_control SimpleTransmission: a harmonic drive's reduction and a
/// joint offset (rad), so the import's transmission path is exercised.
pub const J1_REDUCTION: f64 = 101.0;
pub const J1_OFFSET: f64 = 0.125;
/// ur_description's joint names, in chain order.
pub const JOINTS: [&str; 6] = [
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
];
const LINKS: [&str; 6] =
    ["shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link", "wrist_3_link"];

/// The URDF: `world` → `base_link` (table pose) → `base_link_inertia` (turned by π about z,
/// as in ur_description), each joint's origin `xyz = (a_{i−1}, −sin α_{i−1}·d_i,
/// cos α_{i−1}·d_i)`, `rpy = (α_{i−1}, 0, 0)` (how ur_description's kinematics parameters
/// encode the DH table), then `flange` and `tool0` with their rpy origins, a `marker` link
/// below `tool0`, and the first joint's transmission.
pub fn urdf() -> String {
    let mut s = String::from("<?xml version=\"1.0\"?>\n<robot name=\"ur5e\">\n  <link name=\"world\"/>\n");
    let [x, y, z] = BASE_XYZ;
    let fixed = |s: &mut String, name: &str, parent: &str, child: &str, xyz: &str, rpy: &str| {
        writeln!(
            s,
            "  <link name=\"{child}\"/>\n  <joint name=\"{name}\" type=\"fixed\">\n    <parent link=\"{parent}\"/>\n    \
             <child link=\"{child}\"/>\n    <origin xyz=\"{xyz}\" rpy=\"{rpy}\"/>\n  </joint>"
        )
        .unwrap()
    };
    fixed(&mut s, "world_joint", "world", "base_link", &format!("{x} {y} {z}"), &format!("0 0 {BASE_YAW}"));
    fixed(
        &mut s,
        "base_link-base_link_inertia",
        "base_link",
        "base_link_inertia",
        "0 0 0",
        "0 0 3.141592653589793",
    );
    let mut parent = "base_link_inertia";
    for i in 0..6 {
        let (a, alpha) = if i == 0 { (0.0, 0.0) } else { (A[i - 1], ALPHA[i - 1]) };
        writeln!(
            s,
            "  <link name=\"{child}\"/>\n  <joint name=\"{joint}\" type=\"revolute\">\n    <parent link=\"{parent}\"/>\n    \
             <child link=\"{child}\"/>\n    <origin xyz=\"{a} {} {}\" rpy=\"{alpha} 0 0\"/>\n    <axis xyz=\"0 0 1\"/>\n    \
             <limit lower=\"-6.283185307179586\" upper=\"6.283185307179586\" effort=\"150\" velocity=\"3.14\"/>\n  </joint>",
            -alpha.sin() * D[i],
            alpha.cos() * D[i],
            joint = JOINTS[i],
            child = LINKS[i],
        )
        .unwrap();
        parent = LINKS[i];
    }
    fixed(
        &mut s,
        "wrist_3-flange",
        "wrist_3_link",
        "flange",
        "0 0 0",
        "0 -1.5707963267948966 -1.5707963267948966",
    );
    fixed(&mut s, "flange-tool0", "flange", "tool0", "0 0 0", "1.5707963267948966 0 1.5707963267948966");
    let [mx, my, mz] = MARKER;
    fixed(&mut s, "tool0-marker", "tool0", "marker", &format!("{mx} {my} {mz}"), "0 0 0");
    writeln!(
        s,
        "  <ros2_control name=\"ur5e\" type=\"system\">\n    <hardware>\n      <plugin>mock_components/GenericSystem</plugin>\n    \
         </hardware>\n    <transmission name=\"shoulder_pan_transmission\">\n      \
         <plugin>transmission_interface/SimpleTransmission</plugin>\n      <actuator name=\"shoulder_pan_motor\" role=\"actuator1\"/>\n      \
         <joint name=\"shoulder_pan_joint\" role=\"joint1\">\n        <mechanical_reduction>{J1_REDUCTION}</mechanical_reduction>\n        \
         <offset>{J1_OFFSET}</offset>\n      </joint>\n    </transmission>\n  </ros2_control>\n</robot>"
    )
    .unwrap();
    s
}

/// The robot `import-urdf` makes of `urdf()` from `world` to `marker` (mm, in `world`),
/// with joint-position ranges (motor readings through the transmission) that keep the
/// marker in front of `stereo_rig()`: around an arm reaching forward over the table.
pub fn robot() -> Robot {
    let imported = import::read(&urdf(), "world", "marker").expect("the UR5e URDF imports");
    let chain = imported.chain;
    // Joint positions (rad) around a reaching pose, then as DH angles for `Robot::limits`.
    let centre = [0.0, -1.9, 1.6, -1.3, -1.57, 0.0];
    let half = [0.5, 0.35, 0.4, 0.6, 0.6, 1.2];
    let limits = chain
        .joints
        .iter()
        .enumerate()
        .map(|(i, j)| {
            let joint_to_reading = |p: f64| if i == 0 { J1_REDUCTION * (p - J1_OFFSET) } else { p };
            let (a, b) = (
                j.angle(joint_to_reading(centre[i] - half[i])),
                j.angle(joint_to_reading(centre[i] + half[i])),
            );
            (a.min(b), a.max(b))
        })
        .collect();
    Robot { name: "ur5e".into(), chain, limits }
}

/// Two 1280×960 cameras 0.4 m apart, toed in, 2 m from the centre of the marker positions
/// `robot` reaches (the mean over the corners of its joint ranges), looking at it from the
/// side and above (world frame, mm).
pub fn stereo_rig(robot: &Robot) -> Vec<Camera> {
    let n = robot.limits.len();
    let corners: Vec<Vector3<f64>> = (0..1usize << n)
        .map(|bits| {
            let angles: Vec<f64> = (0..n)
                .map(|i| if bits >> i & 1 == 1 { robot.limits[i].1 } else { robot.limits[i].0 })
                .collect();
            robot.chain.end_effector(&robot.readings(&angles))
        })
        .collect();
    let target = corners.iter().sum::<Vector3<f64>>() / corners.len() as f64;
    let look = |centre: Vector3<f64>, k1: f64| {
        let z = (target - centre).normalize();
        let x = z.cross(&Vector3::z()).normalize();
        let y = z.cross(&x);
        let rotation = Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]);
        Camera {
            width: 1280,
            height: 960,
            intrinsics: Intrinsics {
                fx: 1100.0,
                fy: 1098.0,
                skew: 0.0,
                cx: 641.0,
                cy: 478.5,
                k1,
                k2: 0.02,
                p1: 0.0,
                p2: 0.0,
                k3: 0.0,
            },
            rotation,
            translation: -(rotation * centre),
        }
    };
    let away = Vector3::new(1.0, -1.2, 0.6).normalize() * 2000.0;
    let side = away.cross(&Vector3::z()).normalize() * 200.0;
    vec![look(target + away - side, -0.08), look(target + away + side, -0.06)]
}
