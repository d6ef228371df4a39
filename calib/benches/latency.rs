//! Times `calib::latency::estimate` at the daemon's size: 300 frames of the simulated Nico arm
//! taken while it moves (60 ms rest, 40 ms smoothstep moves between random poses, as
//! `sim::publish::Timing::BRISK`), both cameras, encoders at 1 kHz, stamps 30 ms late, search
//! ±100 ms. Prints median and spread; `docs/benchmarks.md` records the figures.
//!
//! `cargo bench -p calib --bench latency`

use calib::latency::{estimate, LatencyObservation, LatencyOptions};
use nalgebra::Point2;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::time::Instant;

const MS: u64 = 1_000_000;

fn main() {
    let rig = sim::sampling::Rig::nico_stereo(sim::sampling::Noise::realistic());
    let model = calib::model::Model { chain: rig.robot.chain.clone(), cameras: rig.cameras.clone() };
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let poses: Vec<Vec<f64>> = rig.random(&mut rng, 200).samples.into_iter().map(|s| s.q).collect();
    // Pose k is reached at k·100 ms after a 40 ms move from pose k − 1.
    let q_at = |t: u64| -> Vec<f64> {
        let (k, phase) = ((t / (100 * MS)) as usize, t % (100 * MS));
        let k = k.clamp(1, poses.len() - 1);
        let s = (phase as f64 / (40 * MS) as f64).min(1.0);
        let w = s * s * (3.0 - 2.0 * s);
        poses[k - 1].iter().zip(&poses[k]).map(|(a, b)| a + (b - a) * w).collect()
    };
    let end = poses.len() as u64 * 100 * MS;
    let readings: Vec<(u64, Vec<f64>)> = (0..end).step_by(MS as usize).map(|t| (t, q_at(t))).collect();
    let traces: Vec<Vec<(u64, f64)>> =
        (0..4).map(|j| readings.iter().map(|(t, q)| (*t, q[j])).collect()).collect();
    let noise = Normal::new(0.0, 0.5).unwrap();
    let observations: Vec<LatencyObservation> = (0..)
        .map(|k: u64| 200 * MS + k * 16_666_667)
        .filter(|t| (t % (100 * MS)) < 45 * MS)
        .take(300)
        .map(|t| LatencyObservation {
            capture_ns: t + 30 * MS,
            pixels: model
                .predict_pixels(&q_at(t))
                .into_iter()
                .map(|p| p.map(|p| Point2::new(p.x + noise.sample(&mut rng), p.y + noise.sample(&mut rng))))
                .collect(),
        })
        .collect();
    let options = LatencyOptions {
        min_ns: -100 * MS as i64,
        max_ns: 100 * MS as i64,
        pixel_sigma_px: 0.5,
        max_gap_ns: 20 * MS,
        min_observations: 40,
        max_sigma_ns: 1e6,
        block_ns: 100 * MS,
    };
    let e = estimate(&model, &traces, &observations, &options).expect("estimates");
    let mut times = Vec::new();
    for _ in 0..30 {
        let t0 = Instant::now();
        std::hint::black_box(estimate(&model, &traces, &observations, &options).expect("estimates"));
        times.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(f64::total_cmp);
    let q = |f: f64| times[((times.len() - 1) as f64 * f) as usize];
    println!(
        "latency estimate, {} frames, ±100 ms: median {:.2} ms (p10 {:.2}, p90 {:.2}; {} runs); \
         estimate {} ns (true 30000000), σ {:.0} ns",
        e.observations_used,
        q(0.5),
        q(0.1),
        q(0.9),
        times.len(),
        e.latency_ns,
        e.sigma_ns
    );
}
