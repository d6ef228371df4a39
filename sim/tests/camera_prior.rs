//! Issue 9: with the default options the full-model refinement must predict held-out pixels
//! as well as the free-camera oracle whatever the quality of the given cameras, and keep the
//! 3D model within 1.1× the better of the stated prior and no prior — on the Nico arm and on
//! random 5- and 6-joint arms, with cameras exact, typical and poor, over the 20 seeds
//! (the 3D margin on a random arm with typical cameras is thin at fewer).

use sim::camera_quality::{robots, run, Quality};

#[test]
fn default_prior_follows_the_data_for_any_camera_quality() {
    for robot in robots() {
        for quality in Quality::ALL {
            let r = run(&robot, quality, 20);
            let (px, oracle_px) = (r.default.px().mean, r.oracle.px().mean);
            let mm = r.default.mm().mean;
            let best_mm = r.stated_prior.mm().mean.min(r.no_prior.mm().mean);
            println!(
                "{} {quality:?}: {px:.3} px (oracle {oracle_px:.3}), {mm:.3} mm (stated prior {:.3}, none {:.3}); {} seeds refused",
                robot.name,
                r.stated_prior.mm().mean,
                r.no_prior.mm().mean,
                r.refused.len()
            );
            assert!(r.refused.len() <= 3, "{} {quality:?}: refused {:?}", robot.name, r.refused);
            assert!(px <= 1.05 * oracle_px, "{} {quality:?}: {px} px vs oracle {oracle_px}", robot.name);
            assert!(
                mm <= 1.1 * best_mm,
                "{} {quality:?}: {mm} mm vs best fixed choice {best_mm}",
                robot.name
            );
            // The prior is loosened only when the cameras are off.
            let loosened = r.scales.iter().filter(|s| s.iter().any(|v| *v > 1.5)).count();
            match quality {
                Quality::Exact => {
                    assert!(loosened <= 1, "{}: exact cameras loosened {loosened}×", robot.name)
                }
                // In some seeds the pixels cannot check any group enough to loosen it
                // (redundancy below one row), and the stated σ is kept; in most they can.
                Quality::Poor => {
                    assert!(2 * loosened > r.scales.len(), "{}: poor cameras kept {loosened}×", robot.name)
                }
                Quality::Typical => {}
            }
        }
    }
}
