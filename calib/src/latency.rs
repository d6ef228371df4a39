//! Camera-to-encoder latency estimated from the data. A camera pipeline that stamps frames at
//! readout instead of exposure, or a camera clock offset, shifts every capture time by a
//! constant `L`; the encoder time of a capture is `capture − L` (the daemon aligner's
//! convention). At rest a wrong `L` is harmless; in motion it pairs the pixels of one pose
//! with the readings of another, so the observations taken while the arm moves determine `L`:
//! for a candidate `L` each observation's joints are read from the encoder traces at
//! `capture − L`, its pixels predicted by the model and compared with the detections.
//!
//! Method: a coarse grid over the search interval on a Huber pixel cost finds the basin
//! (about as wide as a move, so a grid much finer than a move cannot step over it, and
//! outliers do not pull it), then IRLS Gauss–Newton on the scalar `L` refines it with the
//! analytic derivative `∂pixel/∂L = −(∂pixel/∂q)·q̇`: `∂pixel/∂q` from the chain's Jacobian
//! (the offset column `∂E/∂θ̂ = −∂E/∂q`) and the projection's, `q̇` the slope of the trace
//! segment. Its σ is the curvature's, `σ̂² / Σ w·|∂pixel/∂L|²`, with `σ̂` the residuals'
//! robust scale (MAD), never below the detection noise: model error widens it, outliers do
//! not; or, when larger, the scatter of the score over blocks of frames close in time, since
//! the model's error is correlated along a move.

use nalgebra::{Point2, Vector2, Vector3};

use crate::kinematics::{Chain, OFFSET};
use crate::lm::Loss;
use crate::model::Model;
use crate::trace::{bracket, Bracket, Segment};

/// Huber threshold in detection sigmas (95 % efficiency under Gaussian noise).
const HUBER_SIGMAS: f64 = 1.345;
/// Grid intervals over the search interval (2 ms steps over ±100 ms: a move lasts tens of ms).
const GRID_STEPS: i128 = 100;
/// Median residual component, in detection sigmas, beyond which the model is taken to be too
/// far from the data to time it.
const MODEL_OFF_SIGMAS: f64 = 20.0;
/// Gauss–Newton iterations at most; it converges in a handful (one scalar, IRLS).
const MAX_ITERATIONS: usize = 50;
/// Residual of a prediction behind a camera: large, finite and flat, as in the image
/// refinement, so such latencies are never preferred and never produce NaN.
const BEHIND_PX: f64 = 1e6;

/// A camera frame taken (possibly) while the arm moved.
#[derive(Clone, Debug, PartialEq)]
pub struct LatencyObservation {
    /// Capture time as the cameras stamp it (ns, the encoders' clock).
    pub capture_ns: u64,
    /// The end-effector in each camera of the model (`None`: not seen).
    pub pixels: Vec<Option<Point2<f64>>>,
}

/// Settings of [`estimate`].
#[derive(Clone, Debug, PartialEq)]
pub struct LatencyOptions {
    /// Search interval `[min_ns, max_ns]` (ns).
    pub min_ns: i64,
    pub max_ns: i64,
    /// Detection noise (px).
    pub pixel_sigma_px: f64,
    /// An observation is used only if every joint's trace covers its encoder times over the
    /// whole interval with consecutive readings at most this far apart (a stalled bus).
    pub max_gap_ns: u64,
    /// Fewest usable observations.
    pub min_observations: usize,
    /// Largest acceptable σ (ns): beyond it the arm did not move enough for the data to tell.
    pub max_sigma_ns: f64,
    /// Frames within one block of this length (ns) are taken to share their model error when
    /// σ is computed (about one move of the arm).
    pub block_ns: u64,
}

/// The estimate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LatencyEstimate {
    /// Capture time minus encoder time of the same instant (ns).
    pub latency_ns: i64,
    /// Its standard deviation (ns).
    pub sigma_ns: f64,
    /// RMS pixel error of the used detections at the estimate.
    pub rms_px: f64,
    pub observations_used: usize,
}

/// Why no latency was estimated.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum LatencyError {
    #[error("invalid options: {0}")]
    Options(String),
    #[error("inconsistent input: {0}")]
    Mismatch(String),
    #[error("non-finite input: {0}")]
    NonFinite(String),
    #[error(
        "{used} observations are seen and covered by encoder readings over the search interval, \
         {needed} needed"
    )]
    TooFewObservations { used: usize, needed: usize },
    #[error("the frames span {blocks} blocks of {block_s} s, {needed} needed for σ")]
    TooFewBlocks { blocks: usize, needed: usize, block_s: f64 },
    #[error(
        "latency not observable: the predicted pixels move at {rms_speed_px_s:.1} px/s RMS over \
         {detections} detections, giving σ {sigma_ns:.0} ns > {max_sigma_ns:.0} ns allowed"
    )]
    NotObservable { rms_speed_px_s: f64, detections: usize, sigma_ns: f64, max_sigma_ns: f64 },
    #[error(
        "the pixels' motion does not follow the encoders' at any latency of the search interval \
         (at best the joints explain {:.0} % of it): another marker, another arm, or a latency \
         outside it",
        explained * 100.0
    )]
    NoMotionMatch { explained: f64 },
    #[error(
        "the model is too far from the data for its pixels to time the frames: median pixel \
         error {median_px:.1} px at the best latency, {behind} predictions behind a camera"
    )]
    ModelOff { median_px: f64, behind: usize },
    #[error(
        "the best latency {latency_ns} ns lies at the edge of the search interval \
         [{min_ns}, {max_ns}] ns; the true one may lie outside"
    )]
    AtEdge { latency_ns: i64, min_ns: i64, max_ns: i64 },
}

/// Estimates the latency of `observations` against `model` and the joints' encoder `traces`
/// (one per joint, time-ordered, read by linear interpolation).
pub fn estimate<T: AsRef<[(u64, f64)]>>(
    model: &Model,
    traces: &[T],
    observations: &[LatencyObservation],
    o: &LatencyOptions,
) -> Result<LatencyEstimate, LatencyError> {
    let p = Problem::new(model, traces, observations, o)?;
    if p.observations.len() < o.min_observations {
        return Err(LatencyError::TooFewObservations {
            used: p.observations.len(),
            needed: o.min_observations,
        });
    }
    let span = i128::from(o.max_ns) - i128::from(o.min_ns);
    let (best, mut cost) = (0..=GRID_STEPS)
        .map(|k| {
            let l = (i128::from(o.min_ns) + span * k / GRID_STEPS) as i64;
            (k, p.cost(l))
        })
        .fold((0, f64::INFINITY), |a, b| if b.1 < a.1 { b } else { a });
    let mut l = (i128::from(o.min_ns) + span * best / GRID_STEPS) as i64;
    let mut terms = Vec::new();
    for _ in 0..MAX_ITERATIONS {
        p.terms(l, &mut terms);
        let (mut g, mut h) = (0.0, 0.0);
        for t in &terms {
            let w = p.loss.weight(t.r.norm_squared());
            g += w * t.dr.dot(&t.r);
            h += w * t.dr.norm_squared();
        }
        if h <= 0.0 {
            break;
        }
        let target = (l as f64 - g / h).clamp(o.min_ns as f64, o.max_ns as f64).round() as i64;
        // Backtrack: the cost is piecewise smooth (the traces are piecewise linear).
        let (mut next, mut c) = (target, p.cost(target));
        for _ in 0..20 {
            if c <= cost || next == l {
                break;
            }
            next = l + (next - l) / 2;
            c = p.cost(next);
        }
        if c > cost || next == l {
            break;
        }
        let moved = next.abs_diff(l);
        (l, cost) = (next, c);
        if moved <= 1 {
            break;
        }
    }
    p.terms(l, &mut terms);
    let seen: Vec<&Term> = terms.iter().filter(|t| t.seen).collect();
    let mut abs: Vec<f64> = seen.iter().flat_map(|t| [t.r.x.abs(), t.r.y.abs()]).collect();
    abs.sort_by(f64::total_cmp);
    let median_px = abs.get(abs.len() / 2).copied().unwrap_or(0.0);
    let behind = terms.len() - seen.len();
    // A model this far off times the frames by its own errors, not by the motion: a first
    // model fitted on frames paired 43 ms apart gave −8.7 ms "with σ 25 µs" against the true
    // +43 ms, its predictions behind the cameras.
    if behind > 0 || median_px > MODEL_OFF_SIGMAS * o.pixel_sigma_px {
        return Err(LatencyError::ModelOff { median_px, behind });
    }
    let m = seen.len().max(1) as f64;
    let (mut swj2, mut sj2, mut sr2) = (0.0, 0.0, 0.0);
    for t in &seen {
        swj2 += p.loss.weight(t.r.norm_squared()) * t.dr.norm_squared();
        sj2 += t.dr.norm_squared();
        sr2 += t.r.norm_squared();
    }
    let not_observable = |sigma_ns| LatencyError::NotObservable {
        rms_speed_px_s: (sj2 / m).sqrt() * 1e9,
        detections: seen.len(),
        sigma_ns,
        max_sigma_ns: o.max_sigma_ns,
    };
    // First what the motion alone allows (detection noise only): a still arm is refused as
    // such, wherever its flat cost has its minimum.
    let sigma_motion = if swj2 > 0.0 { o.pixel_sigma_px / swj2.sqrt() } else { f64::INFINITY };
    if sigma_motion > o.max_sigma_ns {
        return Err(not_observable(sigma_motion));
    }
    if best == 0 || best == GRID_STEPS || l <= o.min_ns || l >= o.max_ns {
        return Err(LatencyError::AtEdge { latency_ns: l, min_ns: o.min_ns, max_ns: o.max_ns });
    }
    // Then with the residuals' robust scale (MAD of the components), which model error
    // widens and outliers do not.
    let mad_sigma = 1.4826 * median_px;
    let sigma_curvature = sigma_motion * (mad_sigma / o.pixel_sigma_px).max(1.0);
    // The model's error changes slowly with the pose, so the residuals of the frames of one
    // move are correlated and the curvature alone is optimistic: the scatter of the score
    // `Σ w·(∂r/∂L)·r` over blocks of `block_ns` (a cluster-robust sandwich, with the
    // small-sample factor B/(B−1)) is used when it is larger.
    let mut scores = std::collections::BTreeMap::<u64, f64>::new();
    for t in &seen {
        *scores.entry(t.capture_ns / o.block_ns).or_default() +=
            p.loss.weight(t.r.norm_squared()) * t.dr.dot(&t.r);
    }
    let blocks = scores.len() as f64;
    let sandwich = if blocks > 1.0 {
        (scores.values().map(|s| s * s).sum::<f64>() * blocks / (blocks - 1.0)).sqrt() / swj2
    } else {
        0.0
    };
    let sigma_ns = sigma_curvature.max(sandwich).max(jitter_sigma(&seen, o.pixel_sigma_px));
    if sigma_ns > o.max_sigma_ns {
        return Err(not_observable(sigma_ns));
    }
    Ok(LatencyEstimate {
        latency_ns: l,
        sigma_ns,
        rms_px: (sr2 / m).sqrt(),
        observations_used: p.observations.len(),
    })
}

/// The latency's σ when each capture instant's stamp has an error of its own (jitter: a
/// host stamping frames as they arrive), as a variance component: instant `k`'s own latency
/// `δ_k = −Σ ∂r/∂L·r / Σ|∂r/∂L|²` scatters by `σ_j² + σ_px²/Σ|∂r/∂L|²`; `σ_j²` is what the
/// robust scatter of the fastest half of the instants (where the detection noise matters
/// least) holds beyond their noise, and the latency, a weighted mean of the instants, then
/// has `1/Σ 1/(σ_j² + σ_px²/Σ|∂r/∂L|²)`. Without jitter `σ_j` is about 0 and this is the
/// curvature's σ; with 1 ms of jitter the curvature and block scatter were 2.8× too small
/// (the Huber weights take a jittered fast frame for an outlier).
fn jitter_sigma(seen: &[&Term], pixel_sigma_px: f64) -> f64 {
    let mut instants = std::collections::BTreeMap::<u64, (f64, f64)>::new();
    for t in seen {
        let (num, den) = instants.entry(t.capture_ns).or_default();
        *num -= t.dr.dot(&t.r);
        *den += t.dr.norm_squared();
    }
    let mut k: Vec<(f64, f64)> =
        instants.values().filter(|(_, d)| *d > 0.0).map(|&(n, d)| (n / d, d)).collect();
    if k.len() < 8 {
        return 0.0;
    }
    k.sort_by(|a, b| b.1.total_cmp(&a.1));
    let fast = &k[..k.len() / 2];
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let centre = median(fast.iter().map(|f| f.0).collect());
    let mad = 1.4826 * median(fast.iter().map(|f| (f.0 - centre).abs()).collect());
    let noise = median(fast.iter().map(|f| pixel_sigma_px * pixel_sigma_px / f.1).collect());
    let jitter2 = (mad * mad - noise).max(0.0);
    let precision: f64 = k.iter().map(|&(_, d)| 1.0 / (jitter2 + pixel_sigma_px * pixel_sigma_px / d)).sum();
    1.0 / precision.sqrt()
}

/// One detection's residual (predicted − observed, px) and its derivative by the latency
/// (px/ns); `seen` is false for a prediction behind the camera.
#[derive(Clone, Copy, Debug)]
struct Term {
    r: Vector2<f64>,
    dr: Vector2<f64>,
    seen: bool,
    /// The observation's capture time.
    capture_ns: u64,
}

/// The checked input: the usable observations and the traces as slices.
struct Problem<'a> {
    model: &'a Model,
    traces: Vec<&'a [(u64, f64)]>,
    observations: Vec<&'a LatencyObservation>,
    loss: Loss,
}

impl<'a> Problem<'a> {
    fn new<T: AsRef<[(u64, f64)]>>(
        model: &'a Model,
        traces: &'a [T],
        observations: &'a [LatencyObservation],
        o: &LatencyOptions,
    ) -> Result<Self, LatencyError> {
        let bad = |s: String| Err(LatencyError::Options(s));
        if o.min_ns >= o.max_ns {
            return bad(format!("empty search interval [{}, {}] ns", o.min_ns, o.max_ns));
        }
        if !(o.pixel_sigma_px.is_finite() && o.pixel_sigma_px > 0.0) {
            return bad(format!("pixel sigma must be > 0, got {}", o.pixel_sigma_px));
        }
        if !(o.max_sigma_ns.is_finite() && o.max_sigma_ns > 0.0) || o.min_observations == 0 || o.block_ns == 0
        {
            return bad("max sigma, min observations and block length must be > 0".into());
        }
        let joints = model.chain.joint_count();
        if traces.len() != joints {
            return Err(LatencyError::Mismatch(format!("{} traces for {joints} joints", traces.len())));
        }
        let traces = checked_traces(traces)?;
        let cameras = model.cameras.len();
        for ob in observations {
            if ob.pixels.len() != cameras {
                return Err(LatencyError::Mismatch(format!(
                    "observation at {} ns has {} cameras, the model {cameras}",
                    ob.capture_ns,
                    ob.pixels.len()
                )));
            }
            if ob.pixels.iter().flatten().any(|p| !(p.x.is_finite() && p.y.is_finite())) {
                return Err(LatencyError::NonFinite(format!(
                    "pixel of the observation at {} ns",
                    ob.capture_ns
                )));
            }
        }
        let covered = |ob: &LatencyObservation| {
            let lo = i128::from(ob.capture_ns) - i128::from(o.max_ns);
            let hi = i128::from(ob.capture_ns) - i128::from(o.min_ns);
            lo >= 0 && traces.iter().all(|tr| covers(tr, lo as u64, hi as u64, o.max_gap_ns))
        };
        let observations =
            observations.iter().filter(|ob| ob.pixels.iter().any(Option::is_some) && covered(ob)).collect();
        Ok(Problem { model, traces, observations, loss: Loss::Huber(HUBER_SIGMAS * o.pixel_sigma_px) })
    }

    /// Every joint's trace segment at encoder time `tau` (covered: checked in `new`).
    fn segment(trace: &[(u64, f64)], tau: u64) -> Segment {
        match bracket(trace, tau) {
            Bracket::Within(s) => s,
            b => unreachable!("admitted observations are covered, got {b:?}"),
        }
    }

    /// Huber cost at latency `l`.
    fn cost(&self, l: i64) -> f64 {
        let mut q = vec![0.0; self.traces.len()];
        let kinematics = self.model.chain.kinematics();
        let mut cost = 0.0;
        for ob in &self.observations {
            let tau = ob.capture_ns.saturating_add_signed(-l);
            for (q, trace) in q.iter_mut().zip(&self.traces) {
                *q = Self::segment(trace, tau).value(tau);
            }
            let e = kinematics.end_effector(&q);
            for (cam, px) in self.model.cameras.iter().zip(&ob.pixels) {
                let Some(px) = px else { continue };
                let r2 = match cam.project(&e) {
                    Some(p) => (p - px).norm_squared(),
                    None => 2.0 * BEHIND_PX * BEHIND_PX,
                };
                cost += self.loss.rho(r2);
            }
        }
        cost
    }

    /// Residuals and their derivatives by the latency at `l`, into `out`.
    fn terms(&self, l: i64, out: &mut Vec<Term>) {
        out.clear();
        let chain = &self.model.chain;
        let n = self.traces.len();
        let (mut q, mut qdot) = (vec![0.0; n], vec![0.0; n]);
        let mut kinematics = chain.kinematics();
        let mut jac = vec![0.0; 3 * chain.dim()];
        for ob in &self.observations {
            let tau = ob.capture_ns.saturating_add_signed(-l);
            for (j, trace) in self.traces.iter().enumerate() {
                let s = Self::segment(trace, tau);
                (q[j], qdot[j]) = (s.value(tau), s.slope_per_ns());
            }
            let e = kinematics.end_effector_jacobian(&q, &mut jac);
            // dE/dτ = Σ ∂E/∂q_j · q̇_j, and ∂E/∂q_j = −∂E/∂θ̂_j.
            let de_dtau: Vector3<f64> = (0..n)
                .map(|j| {
                    -Vector3::from_column_slice(&jac[3 * Chain::joint_index(j, OFFSET)..][..3]) * qdot[j]
                })
                .sum();
            for (cam, px) in self.model.cameras.iter().zip(&ob.pixels) {
                let Some(px) = px else { continue };
                out.push(match cam.intrinsics.project_camera_point(&cam.to_camera_frame(&e)) {
                    // τ = capture − L, so ∂r/∂L = −∂pixel/∂τ.
                    Some(p) => Term {
                        r: p.pixel - px,
                        dr: -(p.d_camera_point * cam.rotation * de_dtau),
                        seen: true,
                        capture_ns: ob.capture_ns,
                    },
                    None => Term {
                        r: Vector2::repeat(BEHIND_PX),
                        dr: Vector2::zeros(),
                        seen: false,
                        capture_ns: ob.capture_ns,
                    },
                });
            }
        }
    }
}

/// The traces as slices, each checked finite and strictly time-ordered.
pub(crate) fn checked_traces<T: AsRef<[(u64, f64)]>>(
    traces: &[T],
) -> Result<Vec<&[(u64, f64)]>, LatencyError> {
    let traces: Vec<&[(u64, f64)]> = traces.iter().map(AsRef::as_ref).collect();
    for (j, trace) in traces.iter().enumerate() {
        if let Some(&(t, _)) = trace.iter().find(|(_, q)| !q.is_finite()) {
            return Err(LatencyError::NonFinite(format!("joint {j} reading at {t} ns")));
        }
        if let Some(w) = trace.windows(2).find(|w| w[1].0 <= w[0].0) {
            return Err(LatencyError::Mismatch(format!(
                "joint {j} readings out of time order at {} ns",
                w[1].0
            )));
        }
    }
    Ok(traces)
}

/// Whether `trace` covers `[lo, hi]` with readings at most `max_gap` apart.
pub(crate) fn covers(trace: &[(u64, f64)], lo: u64, hi: u64, max_gap: u64) -> bool {
    if !matches!((bracket(trace, lo), bracket(trace, hi)), (Bracket::Within(_), Bracket::Within(_))) {
        return false;
    }
    let first = trace.partition_point(|&(t, _)| t < lo).saturating_sub(1);
    let last = trace.partition_point(|&(t, _)| t < hi);
    trace[first..=last].windows(2).all(|w| w[1].0 - w[0].0 <= max_gap)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::refine::tests::fixture;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    const MS: i64 = 1_000_000;
    const SIGMA_PX: f64 = 0.5;

    type Trace = Vec<(u64, f64)>;

    fn options() -> LatencyOptions {
        LatencyOptions {
            min_ns: -100 * MS,
            max_ns: 100 * MS,
            pixel_sigma_px: SIGMA_PX,
            max_gap_ns: 20 * MS as u64,
            min_observations: 20,
            max_sigma_ns: 2.0 * MS as f64,
            block_ns: 100 * MS as u64,
        }
    }

    /// The fixture arm swinging each joint sinusoidally (or still), encoders read at 1 kHz
    /// for 3 s, 120 stereo frames at 60 Hz with Gaussian pixel noise (and a share of gross
    /// outliers) stamped `latency` late.
    fn scene(
        seed: u64,
        latency: i64,
        moving: bool,
        outliers: f64,
    ) -> (Model, Vec<Trace>, Vec<LatencyObservation>) {
        let model = fixture();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let motion: Vec<[f64; 4]> = [0.3, -0.2, 0.5]
            .iter()
            .map(|&c| [c, rng.gen_range(0.1..0.3), rng.gen_range(0.3..0.8), rng.gen_range(0.0..6.3)])
            .collect();
        let q_at = |t: u64| -> Vec<f64> {
            let s = t as f64 * 1e-9;
            let swing = if moving { 1.0 } else { 0.0 };
            motion
                .iter()
                .map(|[c, a, f, ph]| c + swing * a * (std::f64::consts::TAU * f * s + ph).sin())
                .collect()
        };
        let t0 = 1_000_000_000u64;
        let readings: Vec<(u64, Vec<f64>)> =
            (0..3000).map(|k| t0 + k * MS as u64).map(|t| (t, q_at(t))).collect();
        let traces = (0..3).map(|j| readings.iter().map(|(t, q)| (*t, q[j])).collect()).collect();
        let noise = Normal::new(0.0, SIGMA_PX).unwrap();
        let observations = (0..120u64)
            .map(|k| {
                let t = t0 + 500 * MS as u64 + k * 16_666_667;
                let pixels = model
                    .predict_pixels(&q_at(t))
                    .into_iter()
                    .map(|p| {
                        p.map(|p| {
                            let gross = if rng.gen_bool(outliers) { 40.0 } else { 0.0 };
                            Point2::new(
                                p.x + noise.sample(&mut rng) + gross,
                                p.y + noise.sample(&mut rng) - gross,
                            )
                        })
                    })
                    .collect();
                LatencyObservation { capture_ns: t.saturating_add_signed(latency), pixels }
            })
            .collect();
        (model, traces, observations)
    }

    #[test]
    fn recovers_known_latencies_within_a_few_sigma_despite_outliers() {
        for latency in [-40 * MS, 0, 15 * MS, 60 * MS] {
            for seed in 0..8 {
                let outliers = if seed % 2 == 0 { 0.0 } else { 0.05 };
                let (model, traces, obs) = scene(seed, latency, true, outliers);
                let e = estimate(&model, &traces, &obs, &options()).unwrap();
                let err = (e.latency_ns - latency) as f64;
                assert!(err.abs() < 4.0 * e.sigma_ns, "L {latency} seed {seed}: {e:?}");
                assert!(e.sigma_ns < MS as f64, "{e:?}");
                assert!(e.observations_used >= 100, "{e:?}");
            }
        }
    }

    #[test]
    fn the_reported_sigma_is_honest() {
        let mut z2 = Vec::new();
        for seed in 100..160 {
            let latency = ChaCha8Rng::seed_from_u64(seed).gen_range(-50 * MS..50 * MS);
            let (model, traces, obs) = scene(seed, latency, true, 0.0);
            let e = estimate(&model, &traces, &obs, &options()).unwrap();
            z2.push(((e.latency_ns - latency) as f64 / e.sigma_ns).powi(2));
        }
        let rms = (z2.iter().sum::<f64>() / z2.len() as f64).sqrt();
        println!("normalised error RMS {rms:.2} over {} seeds", z2.len());
        assert!((0.7..1.4).contains(&rms), "normalised error RMS {rms}");
    }

    #[test]
    fn a_biased_model_widens_sigma_by_the_block_scatter() {
        // The model the estimate runs on is off (tool 1 mm, an offset 2 mrad): its error is
        // correlated along the motion, which the curvature alone does not know.
        let normalised_rms = |block_ns: u64| {
            let mut z2 = Vec::new();
            for seed in 200..260 {
                let latency = ChaCha8Rng::seed_from_u64(seed).gen_range(-50 * MS..50 * MS);
                let (mut model, traces, obs) = scene(seed, latency, true, 0.0);
                model.chain.tool.x += 1.0;
                model.chain.joints[1].offset += 0.002;
                if let Ok(e) = estimate(&model, &traces, &obs, &LatencyOptions { block_ns, ..options() }) {
                    z2.push(((e.latency_ns - latency) as f64 / e.sigma_ns).powi(2));
                }
            }
            assert!(z2.len() >= 40, "{} of 60 estimated", z2.len());
            (z2.iter().sum::<f64>() / z2.len() as f64).sqrt()
        };
        let (blocks, curvature) = (normalised_rms(100 * MS as u64), normalised_rms(u64::MAX));
        println!("biased model: normalised error RMS {blocks:.2} with 100 ms blocks, {curvature:.2} without");
        assert!(blocks < 0.7 * curvature, "{blocks:.2} vs {curvature:.2}");
        assert!(blocks < 2.5, "{blocks:.2}");
    }

    #[test]
    fn a_model_far_from_the_data_is_refused_not_trusted() {
        // A model 60 mm off at the tool: its pixels are tens of px from every detection, so
        // the latency it prefers says more about its error than about the stamps.
        let (mut model, traces, obs) = scene(6, 15 * MS, true, 0.0);
        assert!(estimate(&model, &traces, &obs, &options()).is_ok(), "the true model is fine");
        model.chain.tool.y += 60.0;
        match estimate(&model, &traces, &obs, &options()) {
            Err(LatencyError::ModelOff { median_px, .. }) => assert!(median_px > 20.0 * SIGMA_PX),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn a_still_arm_is_refused_as_not_observable() {
        let (model, traces, obs) = scene(3, 20 * MS, false, 0.0);
        match estimate(&model, &traces, &obs, &options()) {
            Err(LatencyError::NotObservable { rms_speed_px_s, detections, .. }) => {
                assert_eq!(rms_speed_px_s, 0.0);
                assert!(detections >= 100);
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn a_latency_outside_the_interval_is_refused_at_the_edge() {
        let (model, traces, obs) = scene(4, 90 * MS, true, 0.0);
        let o = LatencyOptions { min_ns: -50 * MS, max_ns: 50 * MS, ..options() };
        assert!(matches!(estimate(&model, &traces, &obs, &o), Err(LatencyError::AtEdge { .. })));
    }

    #[test]
    fn bad_input_is_refused_with_the_reason() {
        let (model, mut traces, mut obs) = scene(5, 0, true, 0.0);
        let few = estimate(&model, &traces, &obs[..10], &options());
        assert_eq!(few, Err(LatencyError::TooFewObservations { used: 10, needed: 20 }));
        let far = LatencyOptions { max_gap_ns: 500_000, ..options() };
        assert!(matches!(
            estimate(&model, &traces, &obs, &far),
            Err(LatencyError::TooFewObservations { used: 0, .. })
        ));
        obs[3].pixels[0] = Some(Point2::new(f64::NAN, 1.0));
        assert!(matches!(estimate(&model, &traces, &obs, &options()), Err(LatencyError::NonFinite(_))));
        traces[1][7].1 = f64::INFINITY;
        assert!(matches!(estimate(&model, &traces, &obs, &options()), Err(LatencyError::NonFinite(_))));
        assert!(matches!(estimate(&model, &traces[..2], &obs, &options()), Err(LatencyError::Mismatch(_))));
    }

    #[test]
    fn the_latency_derivative_matches_finite_differences() {
        let (model, traces, obs) = scene(6, 10 * MS, true, 0.0);
        let p = Problem::new(&model, &traces, &obs, &options()).unwrap();
        let (mut at, mut plus, mut minus) = (Vec::new(), Vec::new(), Vec::new());
        // 12.3 ms: the shifted encoder times stay inside their 1 ms trace segments for ±h.
        let (l, h) = (12 * MS + 300_000, 1000);
        p.terms(l, &mut at);
        p.terms(l + h, &mut plus);
        p.terms(l - h, &mut minus);
        let mut checked = 0;
        for ((a, b), c) in at.iter().zip(&plus).zip(&minus) {
            let fd = (b.r - c.r) / (2 * h) as f64;
            assert!((fd - a.dr).norm() <= 1e-6 * a.dr.norm().max(1e-9) + 1e-12, "{fd} vs {}", a.dr);
            checked += usize::from(a.dr.norm() > 0.0);
        }
        assert!(checked > 100, "{checked} moving detections checked");
    }
}
