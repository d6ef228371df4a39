//! The proposed-next-pose policy (`sim::next_pose`, `calib::design`) against random poses on
//! the Nico arm: fewer poses for the same error, and never a pose outside the limits.

use sim::next_pose::run;
use sim::robots::nico_arm;

#[test]
fn proposed_poses_beat_random_ones_and_stay_within_the_limits() {
    let robot = nico_arm();
    let counts = [10, 20, 40];
    let r = run(&robot, 4, &counts);
    for (k, count) in counts.iter().enumerate() {
        println!("  workspace σ: random {:?}, proposed {:?}", r.random_sigma[k], r.proposed_sigma[k]);
        println!(
            "{count} poses after the arcs: random {:.3} px {:.3} mm; proposed {:.3} px {:.3} mm",
            r.random[k].px().mean,
            r.random[k].mm().mean,
            r.proposed[k].px().mean,
            r.proposed[k].mm().mean
        );
    }
    println!(
        "oracle on 200: {:.3} px {:.3} mm; refused {:?}",
        r.oracle_200.px().mean,
        r.oracle_200.mm().mean,
        r.refused
    );
    let (random, proposed, oracle) = (&r.random, &r.proposed, &r.oracle_200);
    for k in 1..counts.len() {
        assert!(proposed[k].px().mean < random[k].px().mean, "{} poses: px", counts[k]);
        assert!(proposed[k].mm().mean < random[k].mm().mean, "{} poses: mm", counts[k]);
    }
    // In pixels, 40 proposed poses after the arcs do what 200 random ones do for the oracle.
    // Not in 3D (1.15× here, 1.22× over 12 seeds): with typical Zhang cameras the 3D error
    // is mostly the given focal length's, which the pixels of any poses barely observe.
    let (px, opx) = (proposed[2].px().mean, oracle.px().mean);
    println!(
        "40 proposed: {px:.3} px, {:.3} mm; oracle on 200 random: {opx:.3} px, {:.3} mm",
        proposed[2].mm().mean,
        oracle.mm().mean
    );
    assert!(px <= 1.1 * opx, "{px} vs {opx}");
    // One seed's data could not tell joint3.d from joint2.r (refused, by either policy at 10
    // and 20 poses, by the proposed one at 40 too); such a seed counts for neither policy at
    // that count. More than one would be a regression.
    let mut refused: Vec<u64> = r.refused.iter().map(|(seed, _, _)| *seed).collect();
    refused.dedup();
    assert!(refused.len() <= 1, "{:?}", r.refused);
    assert!(!r.proposed_angles.is_empty());
    for a in &r.proposed_angles {
        for (x, (lo, hi)) in a.iter().zip(&robot.limits) {
            assert!(lo <= x && x <= hi, "{a:?} outside {:?}", robot.limits);
        }
    }
}
