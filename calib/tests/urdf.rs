//! URDF export and import (`calib::formats::urdf`): an import of an export reproduces the
//! model's forward kinematics; a URDF written from Universal Robots' published UR5e DH
//! table in ur_description's style (`sim::ur5e::urdf`) imports to that table's kinematics; bad URDFs are
//! refused naming the element.

use calib::formats::urdf::{export, import, UrdfError};
use calib::kinematics::Chain;
use calib::model::Model;
use nalgebra::{Rotation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sim::robots::{nico_arm, random_robot, AxisRelation};
use sim::ur5e;
use std::f64::consts::{FRAC_PI_2, PI};

/// Largest end-effector difference (mm) between two chains over random readings of `a`.
fn worst_fk_difference(a: &Chain, b: &Chain, rng: &mut ChaCha8Rng, samples: usize) -> f64 {
    (0..samples)
        .map(|_| {
            let q: Vec<f64> = a.joints.iter().map(|_| rng.gen_range(-3.0..3.0)).collect();
            (a.end_effector(&q) - b.end_effector(&q)).norm()
        })
        .fold(0.0, f64::max)
}

fn robots() -> Vec<Chain> {
    use AxisRelation::*;
    let mut rng = ChaCha8Rng::seed_from_u64(10);
    let mut out = vec![nico_arm().chain];
    let shapes: [&[AxisRelation]; 6] = [
        &[General, General],
        &[Parallel, NearlyParallel, General],
        &[NearlyParallel, Intersecting, Parallel, General],
        &[General, Parallel, Parallel, Intersecting, General],
        &[Intersecting, NearlyParallel, General, Parallel, Intersecting, General],
        &[Parallel, Parallel, General, NearlyParallel, General, Intersecting],
    ];
    for _ in 0..4 {
        for s in shapes {
            out.push(random_robot(&mut rng, s).chain);
        }
    }
    out
}

#[test]
fn import_of_export_reproduces_the_forward_kinematics() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for (k, chain) in robots().into_iter().enumerate() {
        let model = Model { chain: chain.clone(), cameras: sim::cameras::stereo_rig() };
        let text = export::write(&model, None, &export::ExportOptions::default()).unwrap();
        let back = import::read(&text, "base_link", "tool0").unwrap();
        let n = chain.joint_count();
        assert_eq!(back.joint_names, (1..=n).map(|j| format!("joint{j}")).collect::<Vec<_>>());
        let worst = worst_fk_difference(&chain, &back.chain, &mut rng, 1000);
        assert!(worst < 1e-9, "robot {k}: import of export differs by {worst:e} mm");
        for (a, b) in chain.joints.iter().zip(&back.chain.joints) {
            assert!((a.gear - b.gear).abs() < 1e-12, "robot {k}: gear {} read back as {}", a.gear, b.gear);
        }
    }
}

#[test]
fn names_prefix_and_limits_are_written_as_given() {
    let model = Model { chain: nico_arm().chain, cameras: sim::cameras::stereo_rig() };
    let opts = export::ExportOptions {
        prefix: "right_".into(),
        base_link: "world".into(),
        joint_names: Some(["shoulder_a", "shoulder_b", "elbow", "forearm"].map(String::from).to_vec()),
        limits: Some(vec![(-1.0, 1.0); 4]),
        ..Default::default()
    };
    let text = export::write(&model, None, &opts).unwrap();
    for needle in [
        "<link name=\"right_world\"/>",
        "<joint name=\"right_elbow\" type=\"revolute\">",
        "<child link=\"right_elbow_link\"/>",
        "<link name=\"right_camera2_optical_frame\"/>",
        "<limit lower=\"-1\" upper=\"1\"",
    ] {
        assert!(text.contains(needle), "missing {needle}");
    }
    let back = import::read(&text, "right_world", "right_tool0").unwrap();
    assert_eq!(back.joint_names[2], "right_elbow");
    let short = export::ExportOptions { joint_names: Some(vec!["a".into()]), ..Default::default() };
    let e = export::write(&model, None, &short).unwrap_err().to_string();
    assert!(e.contains("--joint-names") && e.contains("1 names for a model with 4 joints"), "{e}");
}

/// The marker in `world` (mm) by Universal Robots' published standard DH table of the UR5e
/// (`sim::ur5e`, which cites it), computed with nalgebra's own
/// rotations (not the importer's): world ← base_link ← (Rz π) DH base, `T_1⋯T_6`, then
/// flange and tool0 rotations and the marker offset.
fn ur5e_dh_marker(joint: &[f64]) -> Vector3<f64> {
    let rpy = |r: f64, p: f64, y: f64| Rotation3::from_euler_angles(r, p, y);
    let mut rot = rpy(0.0, 0.0, ur5e::BASE_YAW) * rpy(0.0, 0.0, PI);
    let mut pos = Vector3::from(ur5e::BASE_XYZ);
    for (i, &theta) in joint.iter().enumerate() {
        // T_i = Rz(θ)·Tz(d)·Tx(a)·Rx(α)
        rot *= rpy(0.0, 0.0, theta);
        pos += rot * Vector3::new(ur5e::A[i], 0.0, ur5e::D[i]);
        rot *= rpy(ur5e::ALPHA[i], 0.0, 0.0);
    }
    let tool0 = rot * rpy(0.0, -FRAC_PI_2, -FRAC_PI_2) * rpy(FRAC_PI_2, 0.0, FRAC_PI_2);
    (pos + tool0 * Vector3::from(ur5e::MARKER)) * 1000.0
}

#[test]
fn ur5e_from_its_published_dh_table_imports_to_that_kinematics() {
    let imported = import::read(&ur5e::urdf(), "world", "marker").unwrap();
    assert_eq!(imported.joint_names[0], "shoulder_pan_joint");
    assert_eq!(imported.chain.joints[0].gear, ur5e::J1_REDUCTION);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut worst: f64 = 0.0;
    for _ in 0..1000 {
        let joint: Vec<f64> = (0..6).map(|_| rng.gen_range(-PI..PI)).collect();
        // The motor reading that the transmission maps to this joint position.
        let mut q = joint.clone();
        q[0] = ur5e::J1_REDUCTION * (joint[0] - ur5e::J1_OFFSET);
        worst = worst.max((imported.chain.end_effector(&q) - ur5e_dh_marker(&joint)).norm());
    }
    assert!(worst < 1e-9, "imported UR5e differs from its DH table by {worst:e} mm");
}

fn refused(urdf: &str, base: &str, tip: &str) -> UrdfError {
    match import::read(urdf, base, tip) {
        Ok(_) => panic!("should refuse"),
        Err(e) => e,
    }
}

#[test]
fn bad_urdfs_are_refused_naming_the_element() {
    let good = ur5e::urdf();
    let check = |e: UrdfError, place: &str, reason: &str| {
        let text = e.to_string();
        assert!(
            text.contains(place) && text.contains(reason),
            "`{text}` should name `{place}` and say `{reason}`"
        );
    };
    let prismatic = good.replace("\"elbow_joint\" type=\"revolute\"", "\"elbow_joint\" type=\"prismatic\"");
    check(refused(&prismatic, "world", "marker"), "joint `elbow_joint` (line", "is prismatic");
    let floating = good.replace("\"world_joint\" type=\"fixed\"", "\"world_joint\" type=\"floating\"");
    check(refused(&floating, "world", "marker"), "joint `world_joint`", "is floating");
    let mimic = good.replace("<axis xyz=\"0 0 1\"/>", "<axis xyz=\"0 0 1\"/><mimic joint=\"x\"/>");
    check(refused(&mimic, "world", "marker"), "joint `shoulder_pan_joint`", "mimics");
    let missing = good.replace("<link name=\"forearm_link\"/>", "");
    check(refused(&missing, "world", "marker"), "joint `elbow_joint`", "link `forearm_link` is not declared");
    let looped = good.replace(
        "</robot>",
        "<joint name=\"back\" type=\"fixed\"><parent link=\"marker\"/><child link=\"shoulder_link\"/></joint></robot>",
    );
    check(refused(&looped, "world", "marker"), "link `shoulder_link`", "has two parents");
    check(refused(&good, "marker", "world"), "link `world`", "is not below base link `marker`");
    check(refused(&good, "world", "gripper"), "link `gripper`", "is not in the URDF");
    check(refused(&good, "world", "tool0"), "link `tool0`", "lies on the axis of joint `wrist_3_joint`");
    let diff = good.replace(
        "</ros2_control>",
        "<transmission name=\"t2\"><plugin>transmission_interface/DifferentialTransmission</plugin>\
         <joint name=\"wrist_2_joint\"/></transmission></ros2_control>",
    );
    check(refused(&diff, "world", "marker"), "transmission `t2`", "is not a SimpleTransmission");
    check(refused("<robot><link", "a", "b"), "URDF", "not XML");
}

#[test]
fn joint_parameter_sigma_and_camera_intrinsics_are_in_comments() {
    let model = Model { chain: nico_arm().chain, cameras: sim::cameras::stereo_rig() };
    let std: Vec<f64> = (0..model.dim()).map(|i| 0.001 * (i + 1) as f64).collect();
    let text = export::write(&model, Some(&std), &export::ExportOptions::default()).unwrap();
    let j2 = model.parameter_names().iter().position(|n| n == "joint2.r").unwrap();
    assert!(text.contains(&format!("r mm {}", std[j2])), "joint2's σ(r) in a comment");
    assert!(text.contains("\"fx\":532.0"), "camera 1's fx in its comment");
}
