//! Forms samples from the two streams: each camera detection is matched with the joint
//! readings at its capture time, interpolated between the CAN frames around it. The
//! detections of the cameras taken at one instant are grouped into one sample. A sample
//! taken while a joint moves fast is refused (its pixels and readings do not describe the
//! same pose), and so is one whose encoder readings around the capture time are too far
//! apart (a stalled bus). Every refusal is counted. With `estimate_latency` the frames refused
//! for motion are handed on ([`Aligner::take_moving`]): they are what the latency estimate
//! (`crate::latency`) learns from.

use std::collections::VecDeque;

use calib::latency::LatencyObservation;
use calib::trace::{bracket, Bracket};
use drivers::can::JointReading;
use nalgebra::Point2;
use shm_types::CameraDetections;

use crate::approach::Sides;
use crate::config::AlignmentConfig;

/// Joint history kept per joint (ns): covers any configured latency and speed window.
const HISTORY_NS: u64 = 2_000_000_000;
/// A group waiting this long (ns, behind the newest detection) for encoder data is dropped.
const GIVE_UP_NS: u64 = 1_000_000_000;
/// While the latency is unsettled, frames are held this long (ns, behind the newest
/// detection) for it to settle; see [`Aligner::settle`].
pub const HOLD_NS: u64 = 10_000_000_000;

/// Readings at one instant with the pixels seen then; not yet tagged.
#[derive(Clone, Debug, PartialEq)]
pub struct Aligned {
    /// Capture time (CLOCK_MONOTONIC ns).
    pub time_ns: u64,
    pub q: Vec<f64>,
    pub pixels: Vec<Option<Point2<f64>>>,
    /// Per joint the side its reading was approached from (`crate::approach`).
    pub approach: Vec<i8>,
    /// Per camera the σ (px) of its pixel, once `crate::poses` has made a pose of frames;
    /// empty for a frame (one frame's σ, `calibration.pixel_sigma_px`).
    pub pixel_sigma: Vec<f64>,
}

/// Why detections did not become a sample.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct AlignCounters {
    /// Frames formed: the detections of one instant paired with the joint readings then
    /// (`crate::poses` makes one sample of the frames of a rest).
    pub samples: u64,
    /// A joint moved faster than `max_joint_speed_rad_s`.
    pub too_fast: u64,
    /// Encoder readings around the capture time further apart than `max_encoder_gap_ns`.
    pub encoder_gap: u64,
    /// No encoder readings reached the capture time within a second.
    pub no_encoder_data: u64,
    /// Frames without the end-effector marker.
    pub no_marker: u64,
    /// Camera frames left out of their pose as outliers (`crate::poses::OUTLIER_SIGMAS`);
    /// counted by the pose stage, reported here beside the aligner's refusals.
    pub outlier_frames: u64,
}

struct Group {
    /// Encoder time: the capture time minus the latency.
    time_ns: u64,
    /// Capture time as stamped.
    capture_ns: u64,
    pixels: Vec<Option<Point2<f64>>>,
}

/// The aligner.
pub struct Aligner {
    config: AlignmentConfig,
    /// Per joint, time-ordered; kept contiguous (`make_contiguous` after each push, O(1)
    /// unless the ring wrapped) so it is searched as a slice by `calib::trace`.
    tracks: Vec<VecDeque<(u64, f64)>>,
    /// Each joint's side, from every reading (not only the 2 s kept).
    sides: Sides,
    cameras: usize,
    pending: VecDeque<Group>,
    newest_detection_ns: u64,
    counters: AlignCounters,
    /// Frames refused for motion, kept for the latency estimate until taken.
    moving: Vec<LatencyObservation>,
    /// With `estimate_latency`, until the first estimate: frames are held, not formed.
    holding: bool,
    /// Camera frames added while holding.
    held_total: u64,
}

impl Aligner {
    pub fn new(config: AlignmentConfig, joints: usize, cameras: usize) -> Self {
        Self {
            config,
            tracks: vec![VecDeque::new(); joints],
            sides: Sides::new(joints, config.reversal_rad),
            cameras,
            pending: VecDeque::new(),
            newest_detection_ns: 0,
            counters: AlignCounters::default(),
            moving: Vec::new(),
            holding: config.estimate_latency,
            held_total: 0,
        }
    }

    /// Whether the latency is settled: configured, or estimated once. Until then (with
    /// `estimate_latency`) the frames are held for up to [`HOLD_NS`] instead of formed into
    /// samples, so the first model is fitted on samples paired at the estimated latency
    /// rather than at a configured one that may be tens of ms off (a 33 ms stamp error paired
    /// the frames at the start and end of every move with the wrong pose, and the first model
    /// came out 10–20× the oracle). A frame held that long without an estimate is formed at
    /// the configured latency, but only if the joints were still over the whole search
    /// interval around it, where no latency in that interval can mispair it.
    pub fn settled(&self) -> bool {
        !self.holding
    }

    /// The latency is settled: the held frames are formed from the next drain on.
    pub fn settle(&mut self) {
        self.holding = false;
    }

    /// Camera frames added while the latency was unsettled, in all.
    pub fn held_total(&self) -> u64 {
        self.held_total
    }

    /// The frames held while the latency is unsettled (capture time and pixels), into `out`.
    pub fn held(&self, out: &mut Vec<LatencyObservation>) {
        out.clear();
        if self.holding {
            out.extend(
                self.pending
                    .iter()
                    .map(|g| LatencyObservation { capture_ns: g.capture_ns, pixels: g.pixels.clone() }),
            );
        }
    }

    /// Half the window over which a sample's joints must be still (ns): the speed window, or
    /// while the latency is unsettled the whole search interval.
    fn still_half_ns(&self) -> u64 {
        let half = self.config.speed_window_ns / 2;
        if self.holding {
            half.max(self.config.latency_search_ns)
        } else {
            half
        }
    }

    /// Sets the latency; the frames still waiting for their encoder readings move with it.
    pub fn set_latency_ns(&mut self, latency_ns: i64) {
        let shift = self.config.camera_latency_ns - latency_ns;
        self.config.camera_latency_ns = latency_ns;
        for g in &mut self.pending {
            g.time_ns = g.capture_ns.saturating_add_signed(-latency_ns);
        }
        self.newest_detection_ns = self.newest_detection_ns.saturating_add_signed(shift);
    }

    /// Joint `joint`'s recent readings (the last 2 s), time-ordered.
    pub fn track(&self, joint: usize) -> &[(u64, f64)] {
        self.tracks.get(joint).map_or(&[], |t| t.as_slices().0)
    }

    /// Moves the frames refused for motion since the last call (with `estimate_latency`) to
    /// `out`.
    pub fn take_moving(&mut self, out: &mut Vec<LatencyObservation>) {
        out.append(&mut self.moving);
    }

    pub fn counters(&self) -> AlignCounters {
        self.counters
    }

    /// Every detection before this time (on the encoders' clock, as [`Aligned::time_ns`]) has
    /// been formed into a frame or refused: the oldest one still waiting (for its encoder
    /// readings, its other cameras, or a settled latency), else the newest detection.
    pub fn decided_until_ns(&self) -> u64 {
        self.pending.front().map_or(self.newest_detection_ns, |g| g.time_ns)
    }

    /// The camera-to-encoder latency subtracted from capture times (ns).
    pub fn latency_ns(&self) -> i64 {
        self.config.camera_latency_ns
    }

    pub fn joints(&self) -> usize {
        self.tracks.len()
    }

    /// Adds a joint reading (readings of one joint must come in time order; an older one is
    /// ignored).
    pub fn add_reading(&mut self, r: &JointReading) {
        let Some(track) = self.tracks.get_mut(r.joint) else { return };
        if track.back().is_some_and(|&(t, _)| t >= r.time_ns) {
            return;
        }
        track.push_back((r.time_ns, r.q_rad));
        track.make_contiguous();
        self.sides.add(r.joint, r.time_ns, r.q_rad);
    }

    /// Drops the readings no sample can need any more: those more than [`HISTORY_NS`] behind
    /// their joint's newest, except what the oldest waiting detection still needs (its
    /// speed window and the reading before it). Done when draining, after the tick's
    /// detections were added, not as readings arrive: a loop that stalled reads seconds of
    /// frames at once, and pruning then would drop the readings of detections read in the
    /// same batch, so a stalled daemon would form other samples than one reading as the data
    /// came (and than the replay of its recording).
    fn prune(&mut self) {
        let need = self
            .pending
            .front()
            .map(|g| g.time_ns.saturating_sub(self.still_half_ns() + self.config.max_encoder_gap_ns));
        let mut oldest_kept = u64::MAX;
        for track in &mut self.tracks {
            let Some(&(newest, _)) = track.back() else { continue };
            let keep_from = newest.saturating_sub(HISTORY_NS).min(need.unwrap_or(u64::MAX));
            // Keep the last reading before `keep_from`: it brackets a capture there.
            while track.get(1).is_some_and(|&(t, _)| t <= keep_from) {
                track.pop_front();
            }
            oldest_kept = oldest_kept.min(track.front().map_or(u64::MAX, |r| r.0));
        }
        // No frame can be formed before the oldest reading kept.
        if oldest_kept < u64::MAX {
            self.sides.forget_before(oldest_kept);
        }
    }

    /// Adds a validated detection frame.
    pub fn add_detection(&mut self, d: &CameraDetections) {
        let marker = d.markers().and_then(|m| match self.config.marker_id {
            Some(id) => m.iter().find(|k| k.id == id),
            None => m.first(),
        });
        let Some(marker) = marker else {
            self.counters.no_marker += 1;
            return;
        };
        let camera = d.camera_id as usize;
        if camera >= self.cameras {
            return;
        }
        let capture_ns = d.capture_time_ns;
        self.held_total += u64::from(self.holding);
        let time_ns = capture_ns.saturating_add_signed(-self.config.camera_latency_ns);
        self.newest_detection_ns = self.newest_detection_ns.max(time_ns);
        let sync = self.config.camera_sync_ns;
        let pixel = Some(Point2::new(marker.u, marker.v));
        match self
            .pending
            .iter_mut()
            .find(|g| g.time_ns.abs_diff(time_ns) <= sync && g.pixels[camera].is_none())
        {
            Some(g) => g.pixels[camera] = pixel,
            None => {
                let mut pixels = vec![None; self.cameras];
                pixels[camera] = pixel;
                let at = self.pending.partition_point(|g| g.time_ns <= time_ns);
                self.pending.insert(at, Group { time_ns, capture_ns, pixels });
            }
        }
    }

    /// Appends to `out` every sample whose detections are complete (or can no longer be
    /// completed) and whose encoder readings are in.
    pub fn drain(&mut self, out: &mut Vec<Aligned>) {
        self.prune();
        let sync = self.config.camera_sync_ns;
        while let Some(g) = self.pending.front() {
            let complete = g.pixels.iter().all(Option::is_some);
            let superseded = self.newest_detection_ns > g.time_ns + 2 * sync;
            if !complete && !superseded {
                return;
            }
            if self.holding && self.newest_detection_ns < g.time_ns + HOLD_NS {
                return;
            }
            let t = g.time_ns;
            match self.joints_at(t) {
                Ok(q) => {
                    let g = self.pending.pop_front().expect("front exists");
                    self.counters.samples += 1;
                    out.push(Aligned {
                        time_ns: t,
                        q,
                        pixels: g.pixels,
                        approach: self.sides.at(t),
                        pixel_sigma: Vec::new(),
                    });
                }
                Err(Refusal::NotYet) if self.newest_detection_ns < t + GIVE_UP_NS => return,
                Err(r) => {
                    let g = self.pending.pop_front().expect("front exists");
                    match r {
                        Refusal::TooFast => {
                            self.counters.too_fast += 1;
                            if self.config.estimate_latency {
                                self.moving
                                    .push(LatencyObservation { capture_ns: g.capture_ns, pixels: g.pixels });
                            }
                        }
                        Refusal::Gap => self.counters.encoder_gap += 1,
                        Refusal::NotYet | Refusal::Missing => self.counters.no_encoder_data += 1,
                    }
                }
            }
        }
    }

    /// Joint readings at `t`, or why not.
    fn joints_at(&self, t: u64) -> Result<Vec<f64>, Refusal> {
        let half = self.still_half_ns();
        let mut q = Vec::with_capacity(self.tracks.len());
        let mut fast = false;
        for track in &self.tracks {
            let track = track.as_slices().0;
            if track.last().is_none_or(|&(tb, _)| tb < t + half) {
                return Err(Refusal::NotYet);
            }
            match bracket(track, t) {
                // A reading at the capture time itself needs no neighbour.
                Bracket::Within(s) if s.b.0 != t && s.gap_ns() > self.config.max_encoder_gap_ns => {
                    return Err(Refusal::Gap)
                }
                Bracket::Within(s) => q.push(s.value(t)),
                // Every reading is later: an earlier one will never come (start-up, or
                // history pruned); waiting would hold up every later sample.
                Bracket::Before => return Err(Refusal::Missing),
                Bracket::After => return Err(Refusal::NotYet),
            }
            // Speed over the window around t: the readings just outside it on either side.
            let lo = track.partition_point(|&(ti, _)| ti + half <= t).saturating_sub(1);
            let hi = track.partition_point(|&(ti, _)| ti < t + half).min(track.len() - 1);
            let (t0, q0) = track[lo];
            let (t1, q1) = track[hi];
            // Unsettled, the window is the search interval: a move and back inside it leaves no
            // net displacement, so the readings' whole range counts.
            let moved = if self.holding {
                let (min, max) = track[lo..=hi].iter().fold((q0, q0), |(a, b), r| (a.min(r.1), b.max(r.1)));
                max - min
            } else {
                (q1 - q0).abs()
            };
            if t1 > t0 && moved / ((t1 - t0) as f64 * 1e-9) > self.config.max_joint_speed_rad_s {
                fast = true;
            }
        }
        if fast {
            Err(Refusal::TooFast)
        } else {
            Ok(q)
        }
    }
}

enum Refusal {
    NotYet,
    Missing,
    Gap,
    TooFast,
}

#[cfg(test)]
mod tests {
    use super::*;
    use shm_types::Marker;

    const MS: u64 = 1_000_000;

    fn aligner() -> Aligner {
        Aligner::new(AlignmentConfig::default(), 2, 2)
    }

    fn det(camera: u32, t: u64, u: f64) -> CameraDetections {
        let mut d = CameraDetections::new(camera, t, t);
        d.push(Marker::new(7, u, u + 1.0));
        d
    }

    /// Joint 0 at `q0 + v·t`, joint 1 still, readings every ms over [from, to).
    fn readings(a: &mut Aligner, from: u64, to: u64, q0: f64, v: f64) {
        for t in (from..to).step_by(MS as usize) {
            for joint in 0..2 {
                let q = if joint == 0 { q0 + v * t as f64 * 1e-9 } else { 0.5 };
                a.add_reading(&JointReading { joint, q_rad: q, time_ns: t });
            }
        }
    }

    /// 6 s of a joint that rests 300 ms and moves 100 ms in turn (1 kHz), two cameras at 60 Hz:
    /// readings and detections, time-ordered.
    fn stream() -> (Vec<JointReading>, Vec<CameraDetections>) {
        let q = |t: u64| {
            let (cycle, phase) = (t / (400 * MS), t % (400 * MS));
            cycle as f64 * 0.2
                + if phase < 300 * MS { 0.0 } else { 0.2 * (phase - 300 * MS) as f64 / (100 * MS) as f64 }
        };
        let readings = (0..6000 * MS)
            .step_by(MS as usize)
            .flat_map(|t| {
                (0..2).map(move |joint| JointReading {
                    joint,
                    q_rad: if joint == 0 { q(t) } else { 0.5 },
                    time_ns: t,
                })
            })
            .collect();
        let detections = (1..360u64)
            .flat_map(|k| (0..2).map(move |c| det(c, k * 16_666_667 + u64::from(c) * MS / 2, k as f64)))
            .collect();
        (readings, detections)
    }

    /// While the latency is unsettled the aligner lets held frames go 10 s late, a few per
    /// tick; `crate::poses` must still make one sample of a rest (one a second, its longest
    /// span), which it can only if it closes a pose by the detections decided, not seen
    /// (by those seen, each of these 239 frames was a sample of its own).
    #[test]
    fn a_rest_held_for_an_unsettled_latency_is_still_one_pose_a_second() {
        let config = AlignmentConfig { estimate_latency: true, ..AlignmentConfig::default() };
        let mut a = Aligner::new(config, 2, 2);
        let mut poses = crate::poses::PoseGrouper::new(1e-3, 0.5);
        let (mut frames, mut samples) = (Vec::new(), Vec::new());
        let (end, tick) = (14_000 * MS, 5 * MS);
        let mut k = 1u64;
        for now in (tick..end).step_by(tick as usize) {
            readings(&mut a, now - tick, now, 0.1, 0.0);
            while k * 16_666_667 < now {
                for c in 0..2 {
                    a.add_detection(&det(c, k * 16_666_667, 10.0));
                }
                k += 1;
            }
            a.drain(&mut frames);
            for f in frames.drain(..) {
                poses.add(f, &mut samples);
            }
            poses.close_stale(a.decided_until_ns(), &mut samples);
        }
        // Frames of the first 4 s (held 10 s each) went: four seconds of rest.
        let formed = a.counters().samples;
        assert!(formed >= 200, "{formed} frames");
        assert!((3..=4).contains(&samples.len()), "{} samples of {formed} frames", samples.len());
    }

    /// Feeds the stream as a loop ticking every `tick` would read it: the readings and
    /// detections up to each tick, then one drain.
    fn feed(tick: u64) -> (Vec<Aligned>, AlignCounters) {
        let (readings, detections) = stream();
        let mut a = aligner();
        let (mut out, mut r, mut d) = (Vec::new(), 0, 0);
        // Until every input is read, and a tick after.
        for now in (1..).map(|k| k * tick).take_while(|&n| n < 6000 * MS + 2 * tick) {
            while readings.get(r).is_some_and(|x| x.time_ns < now) {
                a.add_reading(&readings[r]);
                r += 1;
            }
            while detections.get(d).is_some_and(|x| x.capture_time_ns < now) {
                a.add_detection(&detections[d]);
                d += 1;
            }
            a.drain(&mut out);
        }
        (out, a.counters())
    }

    #[test]
    fn a_frame_carries_the_side_each_joint_last_moved_from_even_when_formed_after_the_next_move() {
        let mut a = aligner();
        let mut out = Vec::new();
        // Joint 0 rests at 0.1, rises to 0.2 by 200 ms (0.5 rad/s), rests, falls back by
        // 600 ms and rests; joint 1 never moves.
        readings(&mut a, 0, 100 * MS, 0.1, 0.0);
        readings(&mut a, 100 * MS, 300 * MS, 0.1 - 0.05, 0.5);
        readings(&mut a, 300 * MS, 500 * MS, 0.2, 0.0);
        readings(&mut a, 500 * MS, 600 * MS, 0.2 + 0.25, -0.5);
        readings(&mut a, 600 * MS, 900 * MS, 0.15, 0.0);
        for (k, t) in [50, 400, 800].into_iter().enumerate() {
            for c in 0..2 {
                a.add_detection(&det(c, t * MS, k as f64));
            }
        }
        a.drain(&mut out);
        let sides: Vec<_> = out.iter().map(|f| (f.time_ns / MS, f.approach.clone())).collect();
        assert_eq!(sides, [(50, vec![0, 0]), (400, vec![1, 0]), (800, vec![-1, 0])]);
    }

    #[test]
    fn a_loop_that_reads_seconds_of_input_at_once_forms_the_samples_one_reading_as_it_came_does() {
        let (steady, c) = feed(5 * MS);
        assert!(c.samples > 200 && c.too_fast > 50, "{c:?}");
        // A loop stalled for 2.5 s at a time (longer than the joint history kept).
        for stalled in [2_500 * MS, 3_000 * MS] {
            let (batched, cb) = feed(stalled);
            assert_eq!(cb, c, "stalled {stalled} ns");
            assert_eq!(batched, steady, "stalled {stalled} ns");
        }
    }

    #[test]
    fn interpolates_the_readings_at_capture_time() {
        let mut a = aligner();
        // Slow motion (0.01 rad/s) sampled at 1 kHz; capture half-way between two frames.
        readings(&mut a, 0, 200 * MS, 1.0, 0.01);
        let t = 100 * MS + MS / 2;
        a.add_detection(&det(0, t, 10.0));
        a.add_detection(&det(1, t + MS, 20.0));
        let mut out = Vec::new();
        a.drain(&mut out);
        assert_eq!(out.len(), 1, "{:?}", a.counters());
        assert!((out[0].q[0] - (1.0 + 0.01 * t as f64 * 1e-9)).abs() < 1e-12);
        assert_eq!(out[0].q[1], 0.5);
        assert_eq!(out[0].pixels, vec![Some(Point2::new(10.0, 11.0)), Some(Point2::new(20.0, 21.0))]);
    }

    /// Still joints read up to 100 ms and a frame pair captured at 95 ms, drained once: the
    /// pair waits for the readings after its capture (the speed window).
    fn waiting_at_95_ms() -> (Aligner, Vec<Aligned>) {
        let mut a = aligner();
        readings(&mut a, 0, 100 * MS, 0.0, 0.0);
        a.add_detection(&det(0, 95 * MS, 1.0));
        a.add_detection(&det(1, 95 * MS, 1.0));
        let mut out = Vec::new();
        a.drain(&mut out);
        (a, out)
    }

    #[test]
    fn waits_for_encoder_readings_after_the_capture() {
        let (mut a, mut out) = waiting_at_95_ms();
        assert!(out.is_empty(), "the speed window after the capture is not covered yet");
        readings(&mut a, 100 * MS, 120 * MS, 0.0, 0.0);
        a.drain(&mut out);
        assert_eq!(out.len(), 1);
    }

    #[test]
    fn refuses_fast_motion_and_gaps_and_counts_them() {
        let mut a = aligner();
        readings(&mut a, 0, 200 * MS, 0.0, 1.0);
        a.add_detection(&det(0, 100 * MS, 1.0));
        a.add_detection(&det(1, 100 * MS, 1.0));
        let mut b = aligner();
        readings(&mut b, 0, 50 * MS, 0.0, 0.0);
        readings(&mut b, 150 * MS, 250 * MS, 0.0, 0.0);
        b.add_detection(&det(0, 100 * MS, 1.0));
        b.add_detection(&det(1, 100 * MS, 1.0));
        let mut out = Vec::new();
        a.drain(&mut out);
        b.drain(&mut out);
        assert!(out.is_empty());
        assert_eq!(a.counters().too_fast, 1);
        assert_eq!(b.counters().encoder_gap, 1);
    }

    #[test]
    fn a_lone_camera_frame_is_emitted_once_superseded() {
        let mut a = aligner();
        readings(&mut a, 0, 300 * MS, 0.0, 0.0);
        a.add_detection(&det(0, 100 * MS, 1.0));
        let mut out = Vec::new();
        a.drain(&mut out);
        assert!(out.is_empty(), "camera 1 may still come");
        a.add_detection(&det(0, 116 * MS, 2.0));
        a.add_detection(&det(1, 116 * MS, 2.0));
        a.drain(&mut out);
        assert_eq!(out.len(), 2);
        assert_eq!(out[0].pixels[1], None);
        assert!(out[1].pixels.iter().all(Option::is_some));
    }

    #[test]
    fn a_capture_before_the_first_reading_is_refused_at_once_not_waited_for() {
        let mut a = aligner();
        readings(&mut a, 10 * MS, 200 * MS, 0.0, 0.0);
        for t in [5 * MS, 50 * MS] {
            a.add_detection(&det(0, t, 1.0));
            a.add_detection(&det(1, t, 1.0));
        }
        let mut out = Vec::new();
        a.drain(&mut out);
        assert_eq!(out.len(), 1, "the later sample is not held up");
        assert_eq!(out[0].time_ns, 50 * MS);
        assert_eq!(a.counters().no_encoder_data, 1);
    }

    #[test]
    fn latency_shifts_the_capture_time() {
        let config = AlignmentConfig { camera_latency_ns: 10 * MS as i64, ..AlignmentConfig::default() };
        let mut a = Aligner::new(config, 2, 2);
        readings(&mut a, 0, 200 * MS, 0.0, 0.01);
        a.add_detection(&det(0, 110 * MS, 1.0));
        a.add_detection(&det(1, 110 * MS, 1.0));
        let mut out = Vec::new();
        a.drain(&mut out);
        assert_eq!(out[0].time_ns, 100 * MS);
        assert!((out[0].q[0] - 0.001).abs() < 1e-12);
    }

    #[test]
    fn frames_refused_for_motion_are_kept_with_their_stamp_for_the_latency_estimate() {
        for estimate_latency in [false, true] {
            let config = AlignmentConfig {
                camera_latency_ns: 5 * MS as i64,
                estimate_latency,
                ..AlignmentConfig::default()
            };
            let mut a = Aligner::new(config, 2, 2);
            a.settle();
            readings(&mut a, 0, 200 * MS, 0.0, 1.0);
            a.add_detection(&det(0, 100 * MS, 1.0));
            a.add_detection(&det(1, 100 * MS, 2.0));
            let (mut out, mut moving) = (Vec::new(), Vec::new());
            a.drain(&mut out);
            a.take_moving(&mut moving);
            assert!(out.is_empty());
            if estimate_latency {
                assert_eq!(moving.len(), 1);
                assert_eq!(moving[0].capture_ns, 100 * MS, "the stamp, not the encoder time");
                assert_eq!(moving[0].pixels, vec![Some(Point2::new(1.0, 2.0)), Some(Point2::new(2.0, 3.0))]);
            } else {
                assert!(moving.is_empty());
            }
        }
    }

    #[test]
    fn a_new_latency_moves_the_frames_waiting_for_readings() {
        let (mut a, mut out) = waiting_at_95_ms();
        assert!(out.is_empty());
        a.set_latency_ns(10 * MS as i64);
        assert_eq!(a.latency_ns(), 10 * MS as i64);
        readings(&mut a, 100 * MS, 120 * MS, 0.0, 0.0);
        a.drain(&mut out);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].time_ns, 85 * MS);
    }

    fn holding() -> Aligner {
        let config = AlignmentConfig { estimate_latency: true, ..AlignmentConfig::default() };
        Aligner::new(config, 2, 2)
    }

    #[test]
    fn frames_are_held_until_the_latency_settles_then_formed_at_the_new_latency() {
        let mut a = holding();
        assert!(!a.settled());
        readings(&mut a, 0, 400 * MS, 0.0, 0.0);
        a.add_detection(&det(0, 100 * MS, 1.0));
        a.add_detection(&det(1, 100 * MS, 1.0));
        let (mut out, mut held) = (Vec::new(), Vec::new());
        a.drain(&mut out);
        assert!(out.is_empty(), "held");
        a.held(&mut held);
        assert_eq!(held.len(), 1);
        assert_eq!(held[0].capture_ns, 100 * MS);
        a.set_latency_ns(20 * MS as i64);
        a.settle();
        a.drain(&mut out);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].time_ns, 80 * MS, "paired at the settled latency");
        a.held(&mut held);
        assert!(held.is_empty(), "nothing held once settled");
    }

    #[test]
    fn a_frame_held_too_long_is_formed_only_if_still_over_the_whole_search_interval() {
        // Joint 0 still but for a 20 ms move 50 ms after frame A (inside the ±100 ms search
        // interval; the 20 ms speed window alone would pass A), and still around frame B.
        let mut a = holding();
        for t in (0..HOLD_NS + 3_000 * MS).step_by(MS as usize) {
            let q0 = if t < 1_050 * MS {
                0.0
            } else {
                0.1 * ((t.min(1_070 * MS) - 1_050 * MS) as f64 / (20 * MS) as f64)
            };
            a.add_reading(&JointReading { joint: 0, q_rad: q0, time_ns: t });
            a.add_reading(&JointReading { joint: 1, q_rad: 0.5, time_ns: t });
        }
        for t in [1_000 * MS, 2_000 * MS] {
            a.add_detection(&det(0, t, 1.0));
            a.add_detection(&det(1, t, 1.0));
        }
        let mut out = Vec::new();
        a.drain(&mut out);
        assert!(out.is_empty(), "both held");
        // A detection more than the hold later ages both out, unsettled.
        a.add_detection(&det(0, HOLD_NS + 2_500 * MS, 1.0));
        a.drain(&mut out);
        assert!(!a.settled());
        assert_eq!(out.len(), 1, "{:?}", a.counters());
        assert_eq!(out[0].time_ns, 2_000 * MS);
        assert_eq!(a.counters().too_fast, 1, "frame A: the joint moved within the search interval");
    }
}
