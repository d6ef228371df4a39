//! Before the first model: provisional fits that say whether the data is already good
//! enough, and which pose to ask a controller for next (issue 14, item 2; `calib::design`).
//!
//! With `calibration.target_sigma_px` set, once the CPA arcs are in the supervisor fits the
//! buffer every [`REFIT_SAMPLES`] samples without publishing the result. A fit whose own
//! predicted pixel σ over the workspace (Halton poses within the arc ranges) is at most the
//! target, and whose predictions there moved from the last fit's by no more than the target
//! too ([`Provisional::change_since`]), becomes model 1 at once. The second condition is
//! the check a young covariance needs: on the Nico arm at a 0.3 px target, σ alone stopped
//! one seed of three at 38 and 46 poses with held-out pixels 1.12× the oracle's on 200
//! poses; with it, 48 and 51 poses at 1.03×. So the first model comes when the data
//! determines it, not after a fixed count (`calibration.random_samples` stays the most
//! that is waited for). Until then the fit's covariance proposes the next pose: the candidate it is least
//! sure of, learning of each new sample as the next fit will (`calib::design::add_pose`),
//! so a run of proposals spreads over the workspace.

use calib::design::{add_pose, halton, next_pose, workspace_change, workspace_sigma};
use calib::pipeline::Calibration;
use std::sync::Mutex;

use nalgebra::DMatrix;

/// Samples between provisional fits.
pub const REFIT_SAMPLES: u64 = 5;
/// Poses over which the workspace σ is taken.
const WORKSPACE_POSES: usize = 200;
/// Candidates a proposal is chosen from (a different stretch of the Halton sequence).
const CANDIDATES: usize = 200;

/// A provisional fit and the pose it proposes.
pub struct Provisional {
    calibration: Calibration,
    /// The poses the workspace σ and the change between fits are taken over.
    workspace: Vec<Vec<f64>>,
    candidates: Vec<Vec<f64>>,
    pixel_sigma: f64,
    /// The readings of every pose sampled so far, and the tolerance within which a
    /// candidate is one of them: never proposed again. Greedy D-optimal design may ask for
    /// a pose twice, but a rest's frames share most of their error, so a second visit adds
    /// little, and a controller told to stay where it is only makes its rest longer.
    visited: Vec<Vec<f64>>,
    tolerance_rad: f64,
    proposal: Option<Vec<f64>>,
    /// The last [`Provisional::proposal_after`], by the readings it was asked for: the needs
    /// are published ten times a second while a pose is held, and each answer costs a
    /// covariance update and a pass over the candidates.
    after: Mutex<Option<Answered>>,
}

/// Readings asked about, and the proposal after them.
type Answered = (Vec<f64>, Option<Vec<f64>>);

impl Provisional {
    /// The fit `calibration` with joint `ranges` (motor readings) and detection noise
    /// `pixel_sigma`; `visited`, the readings of the poses sampled so far, are not proposed
    /// (a candidate within `tolerance_rad` of one on every joint is that pose).
    pub fn new(
        calibration: Calibration,
        ranges: &[(f64, f64)],
        pixel_sigma: f64,
        tolerance_rad: f64,
        visited: Vec<Vec<f64>>,
    ) -> Self {
        let workspace = halton(ranges, WORKSPACE_POSES, 0);
        let candidates = halton(ranges, CANDIDATES, WORKSPACE_POSES);
        let mut p = Provisional {
            calibration,
            workspace,
            candidates,
            pixel_sigma,
            visited,
            tolerance_rad,
            proposal: None,
            after: Mutex::new(None),
        };
        p.propose();
        p
    }

    /// The model's own predicted pixel σ over the workspace (px; infinite without a
    /// covariance or a pose in view).
    pub fn workspace_sigma(&self) -> f64 {
        let c = &self.calibration;
        c.covariance
            .as_ref()
            .and_then(|cov| workspace_sigma(&c.model, cov, &self.workspace))
            .unwrap_or(f64::INFINITY)
    }

    /// How far this fit's predicted pixels over the workspace moved from `earlier`'s (px
    /// RMS per axis; infinite with no pose in view of both).
    pub fn change_since(&self, earlier: &Provisional) -> f64 {
        workspace_change(&earlier.calibration.model, &self.calibration.model, &self.workspace)
            .unwrap_or(f64::INFINITY)
    }

    /// A sample at readings `q` came in: the covariance learns of it, the proposal moves on.
    pub fn observe(&mut self, q: &[f64]) {
        self.visited.push(q.to_vec());
        if let Some(cov) = self.calibration.covariance.as_mut() {
            add_pose(&self.calibration.model, cov, q, self.pixel_sigma);
        }
        // Visited now, it is not proposed again, whether or not the covariance took it in.
        self.propose();
    }

    /// The readings to drive to next, if any candidate is in view.
    pub fn proposal(&self) -> Option<&[f64]> {
        self.proposal.as_deref()
    }

    /// The proposal once a sample at `q` has come in (what [`Provisional::observe`] would
    /// make it), leaving this one as it is: the pose the arm holds now is not a sample until
    /// it moves on, and a controller asking then must not be sent where it already is.
    pub fn proposal_after(&self, q: &[f64]) -> Option<Vec<f64>> {
        let mut memo = self.after.lock().expect("not poisoned");
        if let Some((_, answer)) = memo.as_ref().filter(|(asked, _)| asked.as_slice() == q) {
            return answer.clone();
        }
        let c = &self.calibration;
        let mut cov = c.covariance.clone();
        if let Some(cov) = cov.as_mut() {
            add_pose(&c.model, cov, q, self.pixel_sigma);
        }
        let answer = self.choose(cov.as_ref(), Some(q));
        *memo = Some((q.to_vec(), answer.clone()));
        answer
    }

    /// The fit, to become model 1.
    pub fn into_calibration(self) -> Calibration {
        self.calibration
    }

    fn propose(&mut self) {
        self.proposal = self.choose(self.calibration.covariance.as_ref(), None);
        *self.after.get_mut().expect("not poisoned") = None;
    }

    /// The candidate the fit's model is least sure of under `covariance`, among those not
    /// visited and not `also`.
    fn choose(&self, covariance: Option<&DMatrix<f64>>, also: Option<&[f64]>) -> Option<Vec<f64>> {
        let near = |c: &[f64], q: &[f64]| c.iter().zip(q).all(|(a, b)| (a - b).abs() <= self.tolerance_rad);
        let open: Vec<Vec<f64>> = self
            .candidates
            .iter()
            .filter(|c| !self.visited.iter().map(Vec::as_slice).chain(also).any(|q| near(c, q)))
            .cloned()
            .collect();
        next_pose(&self.calibration.model, covariance, &open, self.pixel_sigma).map(|i| open[i].clone())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use calib::model::Model;

    fn provisional() -> Provisional {
        let model = Model { chain: sim::robots::nico_arm().chain, cameras: sim::cameras::stereo_rig() };
        let dim = model.dim();
        let calibration = Calibration {
            model,
            stages: vec![],
            covariance: Some(DMatrix::identity(dim, dim) * 1e-6),
            pinned: vec![false; dim],
        };
        Provisional::new(calibration, &[(-0.5, 0.5); 4], 0.5, 1e-3, Vec::new())
    }

    #[test]
    fn the_proposal_after_a_held_pose_is_remembered_until_a_sample_comes_in() {
        let mut p = provisional();
        let held = p.proposal().expect("a proposal").to_vec();
        let after = p.proposal_after(&held).expect("a proposal after it");
        assert!(after.iter().zip(&held).any(|(a, b)| (a - b).abs() > 1e-3), "the held pose again");
        assert_eq!(p.proposal_after(&held).as_ref(), Some(&after), "remembered");
        // A sample at what was proposed next: asked about the same pose, the answer moves on
        // and equals what a proposer that never remembered anything gives.
        p.observe(&after);
        let again = p.proposal_after(&held).expect("a proposal");
        assert_ne!(again, after);
        let mut fresh = provisional();
        fresh.observe(&after);
        assert_eq!(fresh.proposal_after(&held), Some(again));
    }
}
