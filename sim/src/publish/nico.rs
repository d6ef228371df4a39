//! The simulated Nico arm's grip protocol as one set of numbers, so a test and the publisher
//! processes it starts (and kills, and restarts) build the same scenario: the same poses,
//! timing and noise, hence the same detections at the same instant.

use clap::Args;

use super::{RobotScenario, Timing};
use crate::cameras::knocked;
use crate::imperfections::Imperfections;
use crate::robots::tool_offset;
use crate::sampling::{Noise, Rig};

/// The parameters of [`RobotScenario::grip_protocol`] on the Nico arm and stereo rig.
#[derive(Args, Clone, Copy, Debug, PartialEq)]
pub struct NicoGrip {
    /// Seed of the poses and the noise.
    #[arg(long, default_value_t = 5)]
    pub seed: u64,
    /// CPA poses per joint.
    #[arg(long, default_value_t = 15)]
    pub per_joint: usize,
    /// Random poses before the grip.
    #[arg(long, default_value_t = 100)]
    pub random: usize,
    /// Random poses holding the tool.
    #[arg(long, default_value_t = 80)]
    pub tool_poses: usize,
    /// Tool length, mm (0: no tool).
    #[arg(long, default_value_t = 100.0, value_parser = finite)]
    pub tool_mm: f64,
    /// From the same pose on, the second camera turned by this many degrees about its
    /// vertical axis, around its centre: a camera knocked out of place (0: it stays).
    #[arg(long, default_value_t = 0.0, value_parser = finite)]
    pub knock_deg: f64,
    /// The gripped tool's mass, kg: above 0 the arm sags as a servo-driven arm does
    /// (`Imperfections::sagging`, before the grip too) and the tool weighs
    /// this from the grip on (0: a rigid arm and a weightless tool).
    #[arg(long, default_value_t = 0.0, value_parser = mass_kg)]
    pub tool_kg: f64,
    /// Rest at each pose, ms.
    #[arg(long, default_value_t = 60)]
    pub rest_ms: u64,
    /// Move between poses, ms.
    #[arg(long, default_value_t = 40)]
    pub move_ms: u64,
    /// When the first pose starts, CLOCK_MONOTONIC ns.
    #[arg(long)]
    pub start_ns: u64,
}

impl NicoGrip {
    /// The rig: Nico arm, stereo cameras, realistic noise, seen by both cameras.
    pub fn rig() -> Rig {
        Rig::nico_stereo(Noise::realistic())
    }

    /// The scenario and the index of the first pose with the tool (and the knocked camera).
    pub fn scenario(&self) -> (RobotScenario, usize) {
        let (mut s, grip) = RobotScenario::grip_protocol(
            &Self::rig(),
            self.seed,
            self.per_joint,
            self.random,
            self.tool_poses,
            tool_offset(self.tool_mm),
            self.start_ns,
        );
        if self.tool_kg > 0.0 {
            s = s.with_imperfections(Imperfections::sagging()).with_tool_mass(self.tool_kg);
        }
        if self.knock_deg != 0.0 {
            let camera = &Self::rig().cameras[1];
            s = s.with_camera_moved_from(grip, 1, knocked(camera, self.knock_deg.to_radians()));
        }
        (s.with_timing(Timing { rest_ns: self.rest_ms * 1_000_000, move_ns: self.move_ms * 1_000_000 }), grip)
    }

    /// The command-line arguments that parse back to `self`.
    pub fn to_args(&self) -> Vec<String> {
        [
            ("--seed", self.seed.to_string()),
            ("--per-joint", self.per_joint.to_string()),
            ("--random", self.random.to_string()),
            ("--tool-poses", self.tool_poses.to_string()),
            ("--tool-mm", self.tool_mm.to_string()),
            ("--knock-deg", self.knock_deg.to_string()),
            ("--tool-kg", self.tool_kg.to_string()),
            ("--rest-ms", self.rest_ms.to_string()),
            ("--move-ms", self.move_ms.to_string()),
            ("--start-ns", self.start_ns.to_string()),
        ]
        .into_iter()
        .flat_map(|(k, v)| [k.to_string(), v])
        .collect()
    }
}

/// A finite number: NaN or infinity would make every detection NaN.
fn finite(s: &str) -> Result<f64, String> {
    let x: f64 = s.parse().map_err(|e| format!("{e}"))?;
    x.is_finite().then_some(x).ok_or_else(|| format!("{s} is not a finite number"))
}

/// A mass (kg), finite and not negative: a negative or NaN mass would otherwise read as 0,
/// a rigid arm, where the caller asked for a sagging one.
fn mass_kg(s: &str) -> Result<f64, String> {
    let x = finite(s)?;
    (x >= 0.0).then_some(x).ok_or_else(|| format!("{s} kg is negative"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        grip: NicoGrip,
    }

    #[test]
    fn the_arguments_parse_back_to_the_same_scenario() {
        let g = NicoGrip {
            seed: 9,
            per_joint: 7,
            random: 11,
            tool_poses: 13,
            tool_mm: 87.5,
            knock_deg: 0.4,
            tool_kg: 0.25,
            rest_ms: 120,
            move_ms: 40,
            start_ns: 123_456_789,
        };
        let back = Cli::parse_from(std::iter::once("x".to_string()).chain(g.to_args())).grip;
        assert_eq!(back, g);
        let ((a, ga), (b, gb)) = (g.scenario(), back.scenario());
        assert_eq!((ga, a.end_ns(), a.arrival_ns(5)), (gb, b.end_ns(), b.arrival_ns(5)));
    }

    #[test]
    fn a_negative_or_nan_mass_and_a_nan_length_are_refused_by_name() {
        for (arg, value, why) in [
            ("--tool-kg", "-0.4", "-0.4 kg is negative"),
            ("--tool-kg", "NaN", "NaN is not a finite number"),
            ("--tool-mm", "inf", "inf is not a finite number"),
            ("--knock-deg", "nan", "nan is not a finite number"),
        ] {
            let args = ["x".to_string(), "--start-ns=1".into(), format!("{arg}={value}")];
            let e = Cli::try_parse_from(args).err().unwrap_or_else(|| panic!("{arg} {value} parsed"));
            let text = e.to_string();
            assert!(text.contains(arg) && text.contains(why), "{text}");
        }
        assert_eq!(
            Cli::try_parse_from(["x", "--start-ns", "1", "--tool-kg", "0.4"]).unwrap().grip.tool_kg,
            0.4
        );
    }
}
