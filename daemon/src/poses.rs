//! Turns the aligner's camera instants into poses. At 60 Hz a resting arm gives several
//! frames of one pose; as samples they would make "100 samples" mean perhaps 30 poses, weigh
//! a long rest several times over, and let a budget of 6 held-out samples be one pose seen
//! six times. So consecutive frames whose readings stay within `still_tolerance_rad` of the
//! pose's anchor are one sample: the mean readings and, per camera, the mean pixel of the
//! frames that saw it with its σ. That σ is `σ_f² + max(0, s² − σ_f²)/n` under the root,
//! `σ_f` one frame's (`calibration.pixel_sigma_px`), `s²` the frames' scatter (per axis)
//! and `n` their count: the frames of a rest see one marker in one light, so their mean
//! keeps the detector's error of one frame and a long rest is not trusted more than a short
//! one, while frames that disagree beyond one frame's noise (the arm still moving, a
//! detection caught mid-move) make the mean as uncertain as their excess scatter says, and
//! the fits weigh it down. Scatter within one frame's σ changes nothing: estimated from two
//! or three frames it is itself noise, and weights drawn from it would only add noise to the
//! fits. Before that, of three or more frames a camera saw, those farther than
//! [`OUTLIER_SIGMAS`] single-frame σ from their median are left out (and counted): a
//! detector's occasional wrong detection would otherwise move the pose's mean by its error
//! over the frame count. The anchor follows the newest frame for the pose's first
//! [`SETTLE_NS`], then stays, so a slow creep ends the pose: an arm coming to rest still
//! moves under the aligner's speed limit (0.05 rad/s is 0.8 mrad a frame at 60 Hz), so its
//! first frames may lie beyond the tolerance from the rest, and measured from the first
//! frame the rest would be cut into several poses. A pose ends when a frame of another pose
//! is formed, when the aligner has decided [`CLOSE_AFTER_NS`] of later detections without
//! forming one of it (the arm moved on: its frames are refused for motion), or after
//! [`MAX_SPAN_NS`], so an arm resting for an hour is still tested against the model once a
//! second. Decided, not merely
//! seen: while the latency is unsettled the aligner holds frames for seconds, and a pose
//! must not be cut at each of the frames it lets go.

use nalgebra::{Point2, Vector2};

use crate::aligner::Aligned;

/// A pose without a frame over this long (ns) of decided detections is over.
pub const CLOSE_AFTER_NS: u64 = 100_000_000;
/// A pose is at most this long (ns): a longer rest gives one sample per this.
pub const MAX_SPAN_NS: u64 = 1_000_000_000;
/// The first this long (ns) of a pose is the arm settling: its anchor follows its newest
/// frame. Under the aligner's default speed limit (0.05 rad/s) the arm moves at most 5 mrad
/// meanwhile, and the mean of such frames is the mean pose's to first order.
pub const SETTLE_NS: u64 = 100_000_000;

/// The pose being seen, summed.
#[derive(Debug)]
struct Open {
    /// The readings the pose's frames must stay near: its newest frame's during the first
    /// [`SETTLE_NS`], then fixed.
    anchor_q: Vec<f64>,
    first_ns: u64,
    last_ns: u64,
    frames: u32,
    time_sum: u128,
    q_sum: Vec<f64>,
    /// Per camera: the pixels of the frames that saw it.
    pixels: Vec<Vec<Vector2<f64>>>,
    /// The sides the joints rest on; a frame on other sides is another pose.
    approach: Vec<i8>,
}

impl Open {
    fn new(a: &Aligned) -> Self {
        let mut open = Open {
            anchor_q: a.q.clone(),
            first_ns: a.time_ns,
            last_ns: a.time_ns,
            frames: 0,
            time_sum: 0,
            q_sum: vec![0.0; a.q.len()],
            pixels: vec![Vec::new(); a.pixels.len()],
            approach: a.approach.clone(),
        };
        open.add(a);
        open
    }

    fn add(&mut self, a: &Aligned) {
        if a.time_ns < self.first_ns + SETTLE_NS {
            self.anchor_q.clone_from(&a.q);
        }
        self.last_ns = a.time_ns;
        self.frames += 1;
        self.time_sum += u128::from(a.time_ns);
        for (s, q) in self.q_sum.iter_mut().zip(&a.q) {
            *s += q;
        }
        for (seen, p) in self.pixels.iter_mut().zip(&a.pixels) {
            if let Some(p) = p {
                seen.push(p.coords);
            }
        }
    }

    /// Whether `a` is another frame of this pose.
    fn takes(&self, a: &Aligned, tolerance: f64) -> bool {
        a.time_ns < self.first_ns + MAX_SPAN_NS
            && a.approach == self.approach
            && a.q.iter().zip(&self.anchor_q).all(|(q, f)| (q - f).abs() <= tolerance)
    }

    /// The pose: its frames' means, and per camera its pixel with its σ (see the module's
    /// documentation); with the number of frames left out as outliers.
    fn sample(self, frame_sigma: f64) -> (Aligned, usize) {
        let n = f64::from(self.frames);
        let mut outliers = 0;
        let (pixels, pixel_sigma) = self
            .pixels
            .into_iter()
            .map(|mut seen| {
                outliers += drop_outliers(&mut seen, OUTLIER_SIGMAS * frame_sigma);
                mean_and_sigma(&seen, frame_sigma)
            })
            .unzip();
        let pose = Aligned {
            // The middle of the rest: the frames' mean time (on the encoders' clock).
            time_ns: (self.time_sum / u128::from(self.frames)) as u64,
            q: self.q_sum.iter().map(|s| s / n).collect(),
            pixels,
            pixel_sigma,
            approach: self.approach,
        };
        (pose, outliers)
    }
}

/// A frame this many single-frame σ from the median of three or more is an outlier.
pub const OUTLIER_SIGMAS: f64 = 6.0;

/// Leaves out of `seen` (one camera's frames of a pose) those farther than `bound` (px) from
/// their median, per axis, when there are three or more and most stay: a detector's occasional
/// wrong detection (1 % of frames at 25 px in `Noise::realistic`) or a frame caught mid-move,
/// which the mean would carry. Two frames that disagree cannot say which is wrong; their
/// scatter then raises the σ instead. Returns how many were left out.
fn drop_outliers(seen: &mut Vec<Vector2<f64>>, bound: f64) -> usize {
    if seen.len() < 3 {
        return 0;
    }
    let median = |axis: usize| calib::stats::median(seen.iter().map(|p| p[axis]).collect());
    let m = Vector2::new(median(0), median(1));
    let keep = |p: &Vector2<f64>| (p - m).abs().max() <= bound;
    let kept = seen.iter().filter(|p| keep(p)).count();
    if kept * 2 <= seen.len() {
        return 0;
    }
    let before = seen.len();
    seen.retain(keep);
    before - seen.len()
}

/// One camera's pixel from its frames of a pose, and its σ: `frame_sigma` from fewer than
/// two, more where they scatter beyond it (the module's documentation).
fn mean_and_sigma(seen: &[Vector2<f64>], frame_sigma: f64) -> (Option<Point2<f64>>, f64) {
    if seen.is_empty() {
        return (None, frame_sigma);
    }
    let k = seen.len() as f64;
    let mean = seen.iter().sum::<Vector2<f64>>() / k;
    if seen.len() < 2 {
        return (Some(Point2::from(mean)), frame_sigma);
    }
    // Per axis: the scatter about the mean, unbiased, over the two axes.
    let scatter = seen.iter().map(|p| (p - mean).norm_squared()).sum::<f64>() / (2.0 * (k - 1.0));
    let excess = (scatter - frame_sigma * frame_sigma).max(0.0);
    (Some(Point2::from(mean)), (frame_sigma * frame_sigma + excess / k).sqrt())
}

/// Groups aligned frames into poses (see the module's documentation).
#[derive(Debug)]
pub struct PoseGrouper {
    tolerance_rad: f64,
    frame_sigma_px: f64,
    open: Option<Open>,
    outlier_frames: u64,
}

impl PoseGrouper {
    /// Frames whose readings are all within `tolerance_rad` of a pose's anchor are that pose;
    /// a frame's pixel has σ `frame_sigma_px`.
    pub fn new(tolerance_rad: f64, frame_sigma_px: f64) -> Self {
        Self { tolerance_rad, frame_sigma_px, open: None, outlier_frames: 0 }
    }

    /// Camera frames left out of their poses as outliers ([`OUTLIER_SIGMAS`]) so far.
    pub fn outlier_frames(&self) -> u64 {
        self.outlier_frames
    }

    /// The readings of the pose being seen, once it has settled ([`SETTLE_NS`] of frames):
    /// the arm holds it now, and it becomes a sample when the arm moves on. What a
    /// controller asking for its next pose meanwhile must be told to go on from.
    pub fn seeing(&self) -> Option<&[f64]> {
        self.open.as_ref().filter(|o| o.last_ns >= o.first_ns + SETTLE_NS).map(|o| &o.anchor_q[..])
    }

    /// Ends the open pose, if any, into `out`.
    fn end(&mut self, next: Option<Open>, out: &mut Vec<Aligned>) {
        if let Some(open) = std::mem::replace(&mut self.open, next) {
            let (pose, outliers) = open.sample(self.frame_sigma_px);
            self.outlier_frames += outliers as u64;
            out.push(pose);
        }
    }

    /// Takes one aligned frame; appends to `out` the pose it ends, if any.
    pub fn add(&mut self, a: Aligned, out: &mut Vec<Aligned>) {
        match &mut self.open {
            Some(open) if open.takes(&a, self.tolerance_rad) => open.add(&a),
            _ => self.end(Some(Open::new(&a)), out),
        }
    }

    /// Ends the open pose if the aligner has decided every detection up to
    /// [`CLOSE_AFTER_NS`] past its last frame (`decided_until_ns`:
    /// `Aligner::decided_until_ns`) and formed none of them into it.
    pub fn close_stale(&mut self, decided_until_ns: u64, out: &mut Vec<Aligned>) {
        if self.open.as_ref().is_some_and(|o| decided_until_ns > o.last_ns + CLOSE_AFTER_NS) {
            self.close(out);
        }
    }

    /// Ends the open pose whatever its age: at shutdown, so a pose seen is never lost.
    pub fn close(&mut self, out: &mut Vec<Aligned>) {
        self.end(None, out);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;
    const SIGMA: f64 = 0.5;

    fn frame(t_ms: u64, q: &[f64], pixels: &[Option<(f64, f64)>]) -> Aligned {
        Aligned {
            time_ns: t_ms * MS,
            q: q.to_vec(),
            pixels: pixels.iter().map(|p| p.map(|(x, y)| Point2::new(x, y))).collect(),
            approach: vec![1; q.len()],
            pixel_sigma: Vec::new(),
        }
    }

    #[test]
    fn the_frames_of_one_rest_are_one_sample_with_mean_readings_and_pixels() {
        let mut g = PoseGrouper::new(1e-3, SIGMA);
        let mut out = Vec::new();
        g.add(frame(0, &[0.1, 0.2], &[Some((10.0, 20.0)), Some((30.0, 40.0))]), &mut out);
        g.add(frame(17, &[0.1004, 0.2], &[Some((12.0, 22.0)), None]), &mut out);
        g.add(frame(34, &[0.1008, 0.2006], &[Some((14.0, 18.0)), Some((32.0, 44.0))]), &mut out);
        assert!(out.is_empty(), "the pose is still being seen");
        // The next pose ends it.
        g.add(frame(200, &[0.3, 0.2], &[Some((50.0, 50.0)), Some((60.0, 60.0))]), &mut out);
        assert_eq!(out.len(), 1);
        let p = &out[0];
        assert_eq!(p.time_ns, 17 * MS);
        assert!((p.q[0] - 0.1004).abs() < 1e-12 && (p.q[1] - 0.2002).abs() < 1e-12, "{:?}", p.q);
        assert_eq!(p.pixels, vec![Some(Point2::new(12.0, 20.0)), Some(Point2::new(31.0, 42.0))]);
        // Camera 0: squared deviations 4 + 4 + 8 over 2 axes × 2 degrees of freedom, less
        // one frame's σ², a third of it for the mean; camera 1: 5 + 5 over 2 × 1, a half.
        let excess = |scatter: f64, n: f64| (SIGMA * SIGMA + (scatter - SIGMA * SIGMA) / n).sqrt();
        let expected = [excess(16.0 / 4.0, 3.0), excess(10.0 / 2.0, 2.0)];
        assert!(
            p.pixel_sigma.iter().zip(expected).all(|(s, e)| (s - e).abs() < 1e-12),
            "{:?}",
            p.pixel_sigma
        );
    }

    #[test]
    fn a_still_marker_keeps_one_frames_sigma_and_two_frames_that_disagree_raise_it() {
        let mut g = PoseGrouper::new(1e-3, SIGMA);
        let mut out = Vec::new();
        // 30 frames of one still marker: their mean is no surer than a frame (same marker,
        // same light), in camera 0; camera 1 saw one frame of them.
        for k in 0..30 {
            let one = (k == 0).then_some((5.0, 5.0));
            g.add(frame(17 * k, &[0.2], &[Some((100.0, 50.0)), one]), &mut out);
        }
        // Frames that scatter less than one frame's σ (0.28 px per axis): still one frame's.
        for (k, u) in [100.0, 100.4, 99.6].iter().enumerate() {
            g.add(frame(700 + 17 * k as u64, &[0.3], &[Some((*u, 50.0)), Some((*u, 7.0))]), &mut out);
        }
        // Two frames 10 px apart in camera 0 (one caught mid-move, or a wrong detection):
        // which is right cannot be told, so the σ rises to the mean's error (5 px) in size;
        // camera 1 is still.
        for (k, u) in [100.0, 110.0].iter().enumerate() {
            g.add(frame(1000 + 17 * k as u64, &[0.4], &[Some((*u, 50.0)), Some((7.0, 7.0))]), &mut out);
        }
        g.close(&mut out);
        assert_eq!(out.len(), 3);
        assert_eq!(out[0].pixel_sigma, vec![SIGMA, SIGMA]);
        assert_eq!(out[1].pixel_sigma, vec![SIGMA, SIGMA]);
        assert_eq!(out[2].pixel_sigma[1], SIGMA);
        let (sigma, error) = (out[2].pixel_sigma[0], out[2].pixels[0].unwrap().x - 100.0);
        assert!(
            (error - 5.0).abs() < 1e-12 && sigma > 0.6 * error && sigma < error,
            "σ {sigma} for an error of {error}"
        );
        assert_eq!(g.outlier_frames(), 0);
    }

    #[test]
    fn a_wrong_detection_among_three_or_more_frames_is_left_out_and_counted() {
        let mut g = PoseGrouper::new(1e-3, SIGMA);
        let mut out = Vec::new();
        // Camera 0: one frame of four 25 px off (a detector's wrong detection); camera 1:
        // three frames spread evenly over 10 px, none the majority's odd one out, all kept.
        let frames =
            [((100.0, 50.0), 20.0), ((100.5, 50.0), 25.0), ((125.0, 50.0), 30.0), ((99.5, 50.0), 25.0)];
        for (k, (p, u1)) in frames.iter().enumerate() {
            let second = (k < 3).then_some((*u1, 7.0));
            g.add(frame(17 * k as u64, &[0.2], &[Some(*p), second]), &mut out);
        }
        g.close(&mut out);
        let p = &out[0];
        assert_eq!(p.pixels[0], Some(Point2::new(100.0, 50.0)), "the mean of the three that agree");
        assert_eq!(p.pixel_sigma[0], SIGMA, "they agree within one frame's σ");
        assert_eq!(p.pixels[1], Some(Point2::new(25.0, 7.0)));
        assert!(p.pixel_sigma[1] > 2.0, "the spread ones raise the σ: {}", p.pixel_sigma[1]);
        assert_eq!(g.outlier_frames(), 1);
    }

    #[test]
    fn an_arm_settling_into_a_rest_is_one_pose() {
        let mut g = PoseGrouper::new(1e-3, SIGMA);
        let mut out = Vec::new();
        // Settling at 0.8 mrad a frame (under the aligner's 0.05 rad/s at 60 Hz), then still:
        // the rest is 2.4 mrad from the first frame, beyond the tolerance.
        for (k, q) in [0.0, 0.8e-3, 1.6e-3, 2.4e-3, 2.4e-3, 2.45e-3, 2.4e-3].iter().enumerate() {
            g.add(frame(17 * k as u64, &[*q], &[Some((0.0, 0.0))]), &mut out);
        }
        g.close(&mut out);
        assert_eq!(out.len(), 1, "one rest, one sample: {out:?}");
    }

    #[test]
    fn after_settling_a_pose_is_measured_from_its_anchor_so_a_slow_creep_ends_it() {
        let mut g = PoseGrouper::new(1e-3, SIGMA);
        let mut out = Vec::new();
        // 0.4 mrad per frame: the anchor follows for the first 100 ms (frames 0-5, the last at
        // 85 ms and 2.0 mrad), and frame 8 (3.2 mrad) is the first beyond the tolerance of it.
        for k in 0..9 {
            g.add(frame(17 * k, &[0.4e-3 * k as f64], &[Some((0.0, 0.0))]), &mut out);
        }
        assert_eq!(out.len(), 1, "frames 0-7 are one pose, frame 8 starts the next");
        assert!((out[0].q[0] - 0.4e-3 * 3.5).abs() < 1e-12, "{:?}", out[0].q);
    }

    #[test]
    fn a_pose_ends_when_the_cameras_go_on_without_it_or_after_its_longest_span() {
        let mut g = PoseGrouper::new(1e-3, SIGMA);
        let mut out = Vec::new();
        g.add(frame(0, &[0.0], &[Some((1.0, 1.0))]), &mut out);
        g.close_stale(CLOSE_AFTER_NS / MS * MS, &mut out);
        assert!(out.is_empty(), "not yet stale");
        g.close_stale(CLOSE_AFTER_NS + MS, &mut out);
        assert_eq!(out.len(), 1, "the arm moved on");
        // A rest of 2.5 s at 60 Hz: one sample per second, the last at close.
        out.clear();
        for k in 0..150u64 {
            g.add(frame(10_000 + k * 1000 / 60, &[0.5], &[Some((1.0, 1.0))]), &mut out);
        }
        assert_eq!(out.len(), 2, "two whole seconds");
        g.close(&mut out);
        assert_eq!(out.len(), 3, "and the rest at shutdown");
        g.close(&mut out);
        assert_eq!(out.len(), 3, "nothing twice");
    }

    #[test]
    fn a_frame_on_other_sides_is_another_pose_and_a_pose_keeps_its_sides() {
        let mut g = PoseGrouper::new(1e-3, SIGMA);
        let mut out = Vec::new();
        g.add(frame(0, &[0.0, 0.0], &[Some((1.0, 1.0))]), &mut out);
        let reversed = Aligned { approach: vec![1, -1], ..frame(17, &[0.0, 0.0], &[Some((1.0, 1.0))]) };
        g.add(reversed, &mut out);
        g.close(&mut out);
        assert_eq!(out.len(), 2, "{out:?}");
        assert_eq!(
            (out[0].approach.as_slice(), out[1].approach.as_slice()),
            ([1, 1].as_slice(), [1, -1].as_slice())
        );
    }

    #[test]
    fn a_camera_that_saw_no_frame_of_the_pose_saw_nothing() {
        let mut g = PoseGrouper::new(1e-3, SIGMA);
        let mut out = Vec::new();
        g.add(frame(0, &[0.0], &[Some((1.0, 1.0)), None]), &mut out);
        g.add(frame(17, &[0.0], &[Some((3.0, 1.0)), None]), &mut out);
        g.close(&mut out);
        assert_eq!(out[0].pixels, vec![Some(Point2::new(2.0, 1.0)), None]);
    }
}
