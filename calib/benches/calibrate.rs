//! Times the whole `calibrate` pipeline (CPA, 3D LM, full-model LM) on the paper's stereo
//! experiment: 60 CPA + 100 random samples of the simulated Nico arm in both cameras.
//! Prints median and spread over repeated runs; `docs/benchmarks.md` records the figures.
//!
//! `cargo bench -p calib --bench calibrate`

use calib::pipeline::{calibrate, CameraPrior, Options};
use std::time::Instant;

fn main() {
    let rig = sim::sampling::Rig::nico_stereo(sim::sampling::Noise::realistic());
    for (name, opts) in [
        ("paper method", Options::default()),
        (
            "with camera prior (CLI default)",
            Options { camera_prior: Some(CameraPrior::Chessboard), ..Options::default() },
        ),
        ("kinematic only (no full model)", Options { full_model: false, ..Options::default() }),
    ] {
        let mut times = Vec::new();
        for seed in 0..10 {
            let (train, _, calibration) = sim::experiments::stereo_data(&rig, seed);
            let cams = calibration.cameras;
            // Warm up once per data set, then time.
            calibrate(&train.samples, 4, Some(&cams), &opts).expect("calibrates");
            for _ in 0..10 {
                let t0 = Instant::now();
                let cal = calibrate(&train.samples, 4, Some(&cams), &opts).expect("calibrates");
                times.push(t0.elapsed().as_secs_f64() * 1e3);
                std::hint::black_box(cal);
            }
        }
        times.sort_by(f64::total_cmp);
        let q = |f: f64| times[((times.len() - 1) as f64 * f) as usize];
        println!(
            "calibrate, stereo experiment, {name}: median {:.2} ms  (p10 {:.2}, p90 {:.2}, max {:.2}; {} runs, 10 data sets)",
            q(0.5),
            q(0.1),
            q(0.9),
            q(1.0),
            times.len()
        );
    }
}
