//! Camera-to-encoder latency without a model: when the end-effector moves in the images, the
//! encoders must show the joints moving over the same interval. `calib::latency` needs a
//! model to predict pixels, and a model fitted on samples paired at a wrong latency is itself
//! wrong (a 33 ms stamp error gave a first model 10–20× the oracle, and a latency estimate on
//! it that failed or went astray): this estimate comes first, so the first model is fitted
//! on samples paired at the right latency.
//!
//! Method: for each pair of consecutive frames of one camera with the marker seen in both,
//! the marker's pixel displacement `d` and, for a candidate latency `L`, the joints'
//! displacement over the same interval of encoder time, `D(L) = Σ_j |q_j(b − L) − q_j(a − L)|`
//! (`a`, `b` the two capture times). At the true latency `D` is zero exactly when `d` is
//! noise and large when `d` is, so the correlation of `d` with `D(L)` over all pairs peaks
//! there; at another latency the frames at the start and end of each move are paired with
//! readings at rest, and rests with motion. The peak is found on a grid over the search
//! interval and refined by a parabola through its neighbours. The displacement-to-pixel
//! factor differs from pose to pose (no model), which widens the peak but does not move it.
//! σ is a delete-one-block jackknife over blocks of `block_ns` (frames of one move share
//! their error), never below the grid's resolution.

use std::collections::BTreeMap;

use crate::latency::{
    checked_traces, covers, LatencyError, LatencyEstimate, LatencyObservation, LatencyOptions,
};
use crate::trace::{bracket, Bracket};

/// Grid intervals over the search interval (0.5 ms over ±100 ms).
const GRID_STEPS: usize = 400;
/// A pair of frames further apart than this many median frame intervals of its camera is not
/// a pair (a frame was lost between them).
const MAX_PAIR_GAP: f64 = 2.5;
/// Pixel displacement, in detection sigmas, above which a pair counts as moving.
const MOVING_SIGMAS: f64 = 5.0;
/// Frames within one block of this length (ns) share one pixels-per-radian factor and are
/// left out together by the jackknife. Long enough to hold several moves: a perfectly
/// periodic protocol looks the same shifted by one period, and only the different sizes of
/// its moves tell the shift apart, which a factor per move would fit away. Short enough that
/// the arm's pose (its pixels per radian) does not change much within it.
const FIT_BLOCK_NS: u64 = 1_000_000_000;
/// Fewest blocks for the jackknife's σ.
pub const MIN_BLOCKS: usize = 5;
/// Smallest share of the pixel motion's sum of squares the joints' motion must explain at
/// the best latency for the motions to be taken as matched.
const MIN_EXPLAINED: f64 = 0.5;

/// One pair of consecutive frames of a camera.
struct Pair {
    a_ns: u64,
    b_ns: u64,
    d_px: f64,
}

/// Estimates the latency of `observations` (every frame of the marker, moving or still)
/// against the joints' encoder `traces` (one per joint, time-ordered). Uses
/// `o.min_observations` as the fewest pairs of frames showing motion.
pub fn estimate<T: AsRef<[(u64, f64)]>>(
    traces: &[T],
    observations: &[LatencyObservation],
    o: &LatencyOptions,
) -> Result<LatencyEstimate, LatencyError> {
    if o.min_ns >= o.max_ns {
        return Err(LatencyError::Options(format!("empty search interval [{}, {}] ns", o.min_ns, o.max_ns)));
    }
    if !(o.pixel_sigma_px.is_finite() && o.pixel_sigma_px > 0.0) || o.block_ns == 0 {
        return Err(LatencyError::Options("pixel sigma and block length must be > 0".into()));
    }
    let traces = checked_traces(traces)?;
    let pairs = pairs(&traces, observations, o)?;
    let moving = pairs.iter().filter(|p| p.d_px > MOVING_SIGMAS * o.pixel_sigma_px).count();
    if moving < o.min_observations {
        return Err(LatencyError::TooFewObservations { used: moving, needed: o.min_observations });
    }
    let step = (o.max_ns - o.min_ns) as f64 / GRID_STEPS as f64;
    let grid: Vec<i64> = (0..=GRID_STEPS).map(|k| o.min_ns + (k as f64 * step).round() as i64).collect();
    // Per block of time (about one move) the sums of its fit at every grid latency, so the
    // cost is a sum over blocks and a block can be left out without recomputing.
    let mut blocks: BTreeMap<u64, Block> = BTreeMap::new();
    let q = |t: u64, trace: &[(u64, f64)]| match bracket(trace, t) {
        Bracket::Within(s) => s.value(t),
        b => unreachable!("pairs are covered over the search interval, got {b:?}"),
    };
    for p in &pairs {
        let displacement: Vec<f64> = grid
            .iter()
            .map(|&l| {
                let (a, b) = (p.a_ns.saturating_add_signed(-l), p.b_ns.saturating_add_signed(-l));
                traces.iter().map(|tr| (q(b, tr) - q(a, tr)).abs()).sum()
            })
            .collect();
        blocks
            .entry(p.a_ns / FIT_BLOCK_NS)
            .or_insert_with(|| Block::new(grid.len()))
            .add(p.d_px, &displacement);
    }
    if blocks.len() < MIN_BLOCKS {
        let block_s = FIT_BLOCK_NS as f64 * 1e-9;
        return Err(LatencyError::TooFewBlocks { blocks: blocks.len(), needed: MIN_BLOCKS, block_s });
    }
    let cost: Vec<f64> = (0..grid.len()).map(|k| blocks.values().map(|b| b.residual(k)).sum()).collect();
    let (best, rss) = lowest(grid.len(), |k| cost[k]);
    // The share of the pixel motion the joints' motion explains at the best latency.
    let total: f64 = blocks.values().map(|b| b.dd).sum();
    let explained = (1.0 - rss / total).max(0.0);
    if explained < MIN_EXPLAINED {
        return Err(LatencyError::NoMotionMatch { explained });
    }
    if best == 0 || best == GRID_STEPS {
        return Err(LatencyError::AtEdge { latency_ns: grid[best], min_ns: o.min_ns, max_ns: o.max_ns });
    }
    // The minimum refined by a parabola through its neighbours, with a block left out or not.
    let refined = |without: Option<&Block>| {
        let c = |k: usize| cost[k] - without.map_or(0.0, |b| b.residual(k));
        let (k, _) = lowest(grid.len(), c);
        let k = k.clamp(1, GRID_STEPS - 1);
        let (lo, mid, hi) = (c(k - 1), c(k), c(k + 1));
        let curvature = lo - 2.0 * mid + hi;
        let shift = if curvature > 0.0 { (0.5 * (lo - hi) / curvature).clamp(-0.5, 0.5) } else { 0.0 };
        grid[k] as f64 + shift * step
    };
    let latency = refined(None);
    let n = blocks.len() as f64;
    let jackknife: Vec<f64> = blocks.values().map(|b| refined(Some(b))).collect();
    let mean = jackknife.iter().sum::<f64>() / n;
    let spread = ((n - 1.0) / n * jackknife.iter().map(|l| (l - mean).powi(2)).sum::<f64>()).sqrt();
    let sigma_ns = spread.max(step / 12f64.sqrt());
    if sigma_ns > o.max_sigma_ns {
        return Err(LatencyError::NotObservable {
            rms_speed_px_s: f64::NAN,
            detections: moving,
            sigma_ns,
            max_sigma_ns: o.max_sigma_ns,
        });
    }
    Ok(LatencyEstimate {
        latency_ns: latency.round() as i64,
        sigma_ns,
        rms_px: f64::NAN,
        observations_used: pairs.len(),
    })
}

/// The pairs of consecutive frames of each camera whose encoder interval is covered at every
/// latency of the search interval.
fn pairs(
    traces: &[&[(u64, f64)]],
    observations: &[LatencyObservation],
    o: &LatencyOptions,
) -> Result<Vec<Pair>, LatencyError> {
    let cameras = observations.iter().map(|ob| ob.pixels.len()).max().unwrap_or(0);
    let mut pairs = Vec::new();
    for cam in 0..cameras {
        let mut seen: Vec<(u64, nalgebra::Point2<f64>)> =
            observations.iter().filter_map(|ob| Some((ob.capture_ns, (*ob.pixels.get(cam)?)?))).collect();
        if let Some((t, _)) = seen.iter().find(|(_, p)| !(p.x.is_finite() && p.y.is_finite())) {
            return Err(LatencyError::NonFinite(format!("pixel of the observation at {t} ns")));
        }
        seen.sort_by_key(|s| s.0);
        let mut gaps: Vec<u64> = seen.windows(2).map(|w| w[1].0 - w[0].0).filter(|&g| g > 0).collect();
        gaps.sort_unstable();
        let Some(&median) = gaps.get(gaps.len() / 2) else { continue };
        for w in seen.windows(2) {
            let ((a, pa), (b, pb)) = (w[0], w[1]);
            let covered = |tr: &&[(u64, f64)]| {
                let lo = a.checked_add_signed(-o.max_ns);
                let hi = b.checked_add_signed(-o.min_ns);
                lo.zip(hi).is_some_and(|(lo, hi)| covers(tr, lo, hi, o.max_gap_ns))
            };
            if b > a && (b - a) as f64 <= MAX_PAIR_GAP * median as f64 && traces.iter().all(covered) {
                pairs.push(Pair { a_ns: a, b_ns: b, d_px: (pb - pa).norm() });
            }
        }
    }
    Ok(pairs)
}

/// Per block of time, the sums its least-squares fit `d ≈ k·D(L)` (one factor `k` for the
/// block) needs at every grid latency.
struct Block {
    dd: f64,
    cross: Vec<f64>,
    big_dd: Vec<f64>,
}

impl Block {
    fn new(len: usize) -> Self {
        Self { dd: 0.0, cross: vec![0.0; len], big_dd: vec![0.0; len] }
    }

    fn add(&mut self, d: f64, displacement: &[f64]) {
        self.dd += d * d;
        for (k, &x) in displacement.iter().enumerate() {
            self.cross[k] += d * x;
            self.big_dd[k] += x * x;
        }
    }

    /// The residual sum of squares of the block's fit at grid point `k`.
    fn residual(&self, k: usize) -> f64 {
        if self.big_dd[k] > 0.0 {
            self.dd - self.cross[k] * self.cross[k] / self.big_dd[k]
        } else {
            self.dd
        }
    }
}

/// The grid point of the smallest cost (`cost(k)` for every `k < len`) and the cost there.
fn lowest(len: usize, cost: impl Fn(usize) -> f64) -> (usize, f64) {
    (0..len).map(|k| (k, cost(k))).fold((0, f64::INFINITY), |a, b| if b.1 < a.1 { b } else { a })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::refine::tests::fixture;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    const MS: u64 = 1_000_000;
    const SIGMA_PX: f64 = 0.5;

    fn options() -> LatencyOptions {
        LatencyOptions {
            min_ns: -100 * MS as i64,
            max_ns: 100 * MS as i64,
            pixel_sigma_px: SIGMA_PX,
            max_gap_ns: 20 * MS,
            min_observations: 20,
            max_sigma_ns: 5.0 * MS as f64,
            block_ns: 100 * MS,
        }
    }

    /// The fixture arm going from random pose to random pose (`rest_ms` still, `move_ms` a
    /// smooth move), encoders at 1 kHz for 20 s, stereo frames at 60 Hz with Gaussian
    /// noise stamped `latency` late; `moving = false` keeps it at its first pose.
    fn scene(
        seed: u64,
        latency: i64,
        rest_ms: u64,
        move_ms: u64,
        moving: bool,
    ) -> (Vec<Vec<(u64, f64)>>, Vec<LatencyObservation>) {
        let model = fixture();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let home = [0.3, -0.2, 0.5];
        let poses: Vec<[f64; 3]> =
            (0..300).map(|_| home.map(|c| if moving { c + rng.gen_range(-0.3..0.3) } else { c })).collect();
        let period = (rest_ms + move_ms) * MS;
        let t0 = 1_000 * MS;
        let q_at = |t: u64| -> Vec<f64> {
            let (k, phase) = (((t - t0) / period) as usize, (t - t0) % period);
            let (from, to) = (poses[k % poses.len()], poses[(k + 1) % poses.len()]);
            let s = phase.saturating_sub(rest_ms * MS) as f64 / (move_ms * MS) as f64;
            let s = 0.5 - 0.5 * (std::f64::consts::PI * s).cos();
            (0..3).map(|j| from[j] + s * (to[j] - from[j])).collect()
        };
        let end = t0 + 20_000 * MS;
        let readings: Vec<(u64, Vec<f64>)> = (t0..end).step_by(MS as usize).map(|t| (t, q_at(t))).collect();
        let traces = (0..3).map(|j| readings.iter().map(|(t, q)| (*t, q[j])).collect()).collect();
        let noise = Normal::new(0.0, SIGMA_PX).unwrap();
        let observations = (t0 + 200 * MS..end - 200 * MS)
            .step_by(16_666_667)
            .map(|t| LatencyObservation {
                capture_ns: t.saturating_add_signed(latency),
                pixels: model
                    .predict_pixels(&q_at(t))
                    .into_iter()
                    .map(|p| {
                        p.map(|p| p + nalgebra::Vector2::new(noise.sample(&mut rng), noise.sample(&mut rng)))
                    })
                    .collect(),
            })
            .collect();
        (traces, observations)
    }

    #[test]
    fn recovers_known_latencies_of_rest_and_move_motion_within_a_few_sigma() {
        let mut z2 = Vec::new();
        for latency in [-40, 0, 33, 70] {
            let latency = latency * MS as i64;
            for seed in 0..4 {
                // A brisk protocol and one with rests of a real calibration's length.
                let (rest, mv) = if seed % 2 == 0 { (60, 40) } else { (500, 400) };
                let (traces, obs) = scene(seed, latency, rest, mv, true);
                let e = estimate(&traces, &obs, &options()).unwrap();
                let err = (e.latency_ns - latency) as f64;
                println!("L {latency} seed {seed}: error {err:.0} ns, σ {:.0} ns", e.sigma_ns);
                // What the estimate is for: pairing the frames at rest with their readings. At
                // the aligner's speed limit (0.05 rad/s) 5 ms is 0.25 mrad.
                assert!(err.abs() < 3.0 * e.sigma_ns.max(0.5 * MS as f64), "L {latency} seed {seed}: {e:?}");
                let bound = if rest == 60 { 1.0 } else { 5.0 } * MS as f64;
                assert!(e.sigma_ns < bound, "{e:?}");
                z2.push((err / e.sigma_ns).powi(2));
            }
        }
        let rms = (z2.iter().sum::<f64>() / z2.len() as f64).sqrt();
        println!("normalised error RMS {rms:.2}");
        assert!(rms < 3.0, "σ far too small: normalised error RMS {rms:.2}");
    }

    #[test]
    fn an_arm_at_rest_is_refused_not_guessed() {
        let (traces, obs) = scene(3, 20 * MS as i64, 60, 40, false);
        let r = estimate(&traces, &obs, &options());
        // A few pairs of still frames exceed the threshold by noise alone, far too few.
        assert!(matches!(r, Err(LatencyError::TooFewObservations { .. })), "{r:?}");
    }

    #[test]
    fn pixels_that_do_not_follow_the_joints_are_refused() {
        let (traces, mut obs) = scene(4, 0, 60, 40, true);
        // The pixels of another run: they move, but not when these joints do.
        let (_, other) = scene(5, 37 * MS as i64, 90, 70, true);
        for (a, b) in obs.iter_mut().zip(other) {
            a.pixels = b.pixels;
        }
        let r = estimate(&traces, &obs, &options());
        assert!(matches!(r, Err(LatencyError::NoMotionMatch { .. })), "{r:?}");
    }

    #[test]
    fn a_latency_beyond_the_search_interval_is_reported_at_its_edge() {
        let (traces, obs) = scene(6, 130 * MS as i64, 500, 400, true);
        let r = estimate(&traces, &obs, &options());
        assert!(matches!(r, Err(LatencyError::AtEdge { .. })), "{r:?}");
    }
}
