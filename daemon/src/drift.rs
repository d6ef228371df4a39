//! The drift detector: decides from each monitored sample's pixel χ² against the active
//! model whether the robot changed (a tool gripped, a camera knocked), and where the change
//! began. Behind a trait so that the supervisor's transitions can be tested with alarms on
//! cue, and so that its change-point rule lives with the statistic it reads.

use std::collections::VecDeque;

use calib::drift::{Cusum, CusumConfig};

/// Monitored sample sequence numbers remembered to map a CUSUM change point back to a sample.
const CHANGE_POINT_MEMORY: usize = 4096;

/// A drift alarm.
#[derive(Clone, Debug, PartialEq)]
pub struct DriftAlarm {
    /// Sequence number of the first sample of the changed robot.
    pub change_seq: u64,
    /// Why, for the log and the transition's reason.
    pub why: String,
}

/// Tests monitored samples for a change of the robot.
pub trait DriftDetector: Send {
    /// Takes sample `seq` (readings `q`), whose pixels have χ² `chi2` on `dof` degrees of
    /// freedom against the active model; an alarm if the robot changed.
    fn observe(&mut self, seq: u64, q: &[f64], chi2: f64, dof: usize) -> Option<DriftAlarm>;
    /// Forgets everything seen: a new active model is monitored from here.
    fn restart(&mut self);
}

/// CUSUM on the uncertainty-normalised pixel χ² (`calib::drift`), the samples of one rest
/// adding one pose's evidence.
pub struct CusumDetector {
    cusum: Cusum,
    /// Readings closer than this (motor rad) on every joint are the same pose.
    still_tolerance: f64,
    /// Sequence numbers and standardised χ² of the samples fed to `cusum`; the front one has
    /// index `fed_base`.
    fed: VecDeque<(u64, f64)>,
    fed_base: u64,
    /// Readings of the pose the last sample showed (its first sample's).
    pose_q: Option<Vec<f64>>,
}

impl CusumDetector {
    /// A detector raising one false alarm per `false_alarm_interval` unchanged poses on
    /// average.
    pub fn new(false_alarm_interval: f64, still_tolerance: f64) -> Self {
        CusumDetector {
            cusum: Cusum::new(CusumConfig::for_false_alarm_interval(false_alarm_interval)),
            still_tolerance,
            fed: VecDeque::new(),
            fed_base: 0,
            pose_q: None,
        }
    }

    /// Where the change behind an alarm whose CUSUM run starts at update `change_point` began.
    /// The run starts where the statistic last left 0, often well before an abrupt change
    /// where the model was already a little off (poses it extrapolates to); training on those
    /// would pull the candidate back. An abrupt change makes every later sample alone reach
    /// the increment clip, so the change is taken to begin where the run's final unbroken
    /// block of such samples does (the first of the run if none does).
    fn change_seq(&self, change_point: u64, seq: u64) -> u64 {
        let index = change_point.saturating_sub(self.fed_base) as usize;
        let clip = self.cusum.config.clip;
        let run: Vec<(u64, f64)> = self.fed.range(index.min(self.fed.len())..).copied().collect();
        match run.iter().rposition(|(_, z)| *z >= clip) {
            Some(end) => {
                let start = run[..=end].iter().rposition(|(_, z)| *z < clip).map_or(0, |k| k + 1);
                run[start].0
            }
            None => run.first().map_or(seq, |&(s, _)| s),
        }
    }
}

impl DriftDetector for CusumDetector {
    fn observe(&mut self, seq: u64, q: &[f64], chi2: f64, dof: usize) -> Option<DriftAlarm> {
        self.fed.push_back((seq, (chi2 - dof as f64) / (2.0 * dof as f64).sqrt()));
        if self.fed.len() > CHANGE_POINT_MEMORY {
            self.fed.pop_front();
            self.fed_base += 1;
        }
        let tolerance = self.still_tolerance;
        let same_pose =
            self.pose_q.as_ref().is_some_and(|p| p.iter().zip(q).all(|(a, b)| (a - b).abs() <= tolerance));
        if !same_pose {
            self.pose_q = Some(q.to_vec());
        }
        let alarm = self.cusum.update(chi2, dof, same_pose)?;
        let change_seq = self.change_seq(alarm.change_point, seq);
        let why = format!(
            "CUSUM {:.1} > {:.1} at sample {seq}; change began at sample {change_seq}",
            alarm.statistic, self.cusum.config.threshold
        );
        Some(DriftAlarm { change_seq, why })
    }

    fn restart(&mut self) {
        self.cusum = Cusum::new(self.cusum.config);
        self.fed.clear();
        self.fed_base = 0;
        self.pose_q = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Unchanged samples at their expected χ², a few drifting a little (poses the model
    /// extrapolates to), then an abrupt change: the alarm places the change at the first
    /// sample of the changed robot, not where the CUSUM run began.
    #[test]
    fn an_abrupt_change_is_placed_at_its_first_sample() {
        let mut d = CusumDetector::new(1e6, 1e-3);
        let dof = 4;
        let q = |seq: u64| vec![seq as f64; 3];
        for seq in 0..200 {
            assert_eq!(d.observe(seq, &q(seq), dof as f64, dof), None, "no alarm on unchanged samples");
        }
        for seq in 200..203 {
            assert_eq!(d.observe(seq, &q(seq), 2.5 * dof as f64, dof), None);
        }
        let alarm = (203..260).find_map(|seq| d.observe(seq, &q(seq), 1e4, dof)).expect("an alarm");
        assert_eq!(alarm.change_seq, 203, "{}", alarm.why);
        d.restart();
        assert_eq!(d.observe(0, &q(0), dof as f64, dof), None, "restarted: the run is forgotten");
    }
}
