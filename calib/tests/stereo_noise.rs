//! With pixel noise, the calibrated intrinsics scatter around the truth as their reported
//! covariance says, and boards partly out of view are used.

use calib::camera::{INTRINSIC_NAMES, N_INTRINSICS};
use calib::stereo::{calibrate, Board, Options};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sim::board::{image_sizes, render, Placement};
use sim::cameras::{radtan_rig, stereo_rig};

const BOARD: Board = Board { rows: 5, cols: 6, square: 28.0 };
const NOISE_PX: f64 = 0.2;
const SEEDS: u64 = 30;

#[test]
fn intrinsics_errors_match_reported_covariance_across_seeds() {
    let truth = stereo_rig();
    let mut z = Vec::new();
    for seed in 0..SEEDS {
        let placement = Placement { views: 8, noise_px: NOISE_PX, ..Placement::default() };
        let views = render(&truth, &BOARD, &placement, &mut ChaCha8Rng::seed_from_u64(1000 + seed));
        let cal = calibrate(&views.corners, &BOARD, &image_sizes(&truth), &Options::default()).unwrap();
        for (k, cam) in truth.iter().enumerate() {
            let report = &cal.report.cameras[k];
            // Per-corner RMS of a 2-D Gaussian is σ√2, less the fitted degrees of freedom.
            let rms = report.reprojection_rms;
            assert!(
                (0.8..1.05).contains(&(rms / (NOISE_PX * 2f64.sqrt()))),
                "seed {seed} camera {k}: rms {rms}"
            );
            let sigma = report.intrinsics_sigma.expect("regular covariance");
            let est = cal.cameras[k].intrinsics.to_array();
            let tru = cam.intrinsics.to_array();
            // Held intrinsics (k3 by default) have σ = 0 and no error to normalise.
            for c in (0..N_INTRINSICS).filter(|&c| sigma[c] > 0.0) {
                z.push((est[c] - tru[c]) / sigma[c]);
            }
        }
    }
    let n = z.len() as f64;
    let rms = (z.iter().map(|v| v * v).sum::<f64>() / n).sqrt();
    let within = z.iter().filter(|v| v.abs() < 2.0).count() as f64 / n;
    assert!((0.8..1.25).contains(&rms), "normalised error RMS {rms} over {n} values");
    assert!((0.9..0.99).contains(&within), "{within} of normalised errors within 2σ");
}

/// With tangential distortion and k3 (a real lens), every intrinsic of both cameras lies
/// within 2σ of its reported σ in at least 90 % of 30 seeds (20 views of the 7×9 board).
#[test]
fn every_plumb_bob_intrinsic_is_recovered_within_two_sigma() {
    let truth = radtan_rig();
    let mut within = vec![[0usize; N_INTRINSICS]; truth.len()];
    for seed in 0..SEEDS {
        let placement = Placement { views: 20, noise_px: NOISE_PX, ..Placement::default() };
        let views =
            render(&truth, &sim::cameras::BOARD, &placement, &mut ChaCha8Rng::seed_from_u64(3000 + seed));
        let cal = calibrate(
            &views.corners,
            &sim::cameras::BOARD,
            &image_sizes(&truth),
            &Options { fixed_intrinsics: [None; N_INTRINSICS], ..Options::default() },
        )
        .unwrap();
        for (k, cam) in truth.iter().enumerate() {
            let sigma = cal.report.cameras[k].intrinsics_sigma.expect("regular covariance");
            let (est, tru) = (cal.cameras[k].intrinsics.to_array(), cam.intrinsics.to_array());
            for c in 0..N_INTRINSICS {
                within[k][c] += usize::from((est[c] - tru[c]).abs() < 2.0 * sigma[c]);
            }
        }
    }
    let fewest = within.iter().flatten().min().copied().unwrap_or(0);
    eprintln!("fewest seeds within 2σ for any intrinsic: {fewest} of {SEEDS}; per camera {within:?}");
    for (k, counts) in within.iter().enumerate() {
        for (c, &n) in counts.iter().enumerate() {
            assert!(
                n as f64 >= 0.9 * SEEDS as f64,
                "camera {} {}: within 2σ in {n} of {SEEDS} seeds",
                k + 1,
                INTRINSIC_NAMES[c]
            );
        }
    }
}

#[test]
fn boards_partly_out_of_view_are_used() {
    let truth = stereo_rig();
    let placement = Placement { views: 8, lateral: 0.6, distance: (350.0, 550.0), ..Placement::default() };
    let views = render(&truth, &BOARD, &placement, &mut ChaCha8Rng::seed_from_u64(77));
    let full = BOARD.rows * BOARD.cols;
    let partial = (0..8u32)
        .flat_map(|v| (0..2).map(move |k| (v, k)))
        .filter(|&(v, k)| {
            let n = views.corners.iter().filter(|c| c.view == v && c.camera == k).count();
            n > 0 && n < full
        })
        .count();
    assert!(partial >= 2, "placement should cut some boards at the image edge, got {partial}");
    let cal = calibrate(&views.corners, &BOARD, &image_sizes(&truth), &Options::default()).unwrap();
    for (k, cam) in truth.iter().enumerate() {
        let (a, b) = (cal.cameras[k].intrinsics.to_array(), cam.intrinsics.to_array());
        for c in 0..N_INTRINSICS {
            assert!(
                (a[c] - b[c]).abs() < 1e-6 * (1.0 + b[c].abs()),
                "camera {k} parameter {c}: {} vs {}",
                a[c],
                b[c]
            );
        }
    }
}

#[test]
fn a_robust_loss_resists_misdetected_corners() {
    let truth = stereo_rig();
    let placement = Placement { views: 8, noise_px: NOISE_PX, ..Placement::default() };
    let mut views = render(&truth, &BOARD, &placement, &mut ChaCha8Rng::seed_from_u64(4242));
    // Every 40th corner misdetected by 15 px (a detector snapping to the wrong corner).
    for c in views.corners.iter_mut().step_by(40) {
        c.pixel.x += 15.0;
    }
    let sizes = image_sizes(&truth);
    let fx_error = |opts: &Options| {
        let cal = calibrate(&views.corners, &BOARD, &sizes, opts).unwrap();
        (cal.cameras[0].intrinsics.fx - truth[0].intrinsics.fx).abs()
    };
    let plain = fx_error(&Options::default());
    let mut robust_opts = Options::default();
    robust_opts.lm.loss = calib::lm::Loss::Huber(1.0);
    let robust = fx_error(&robust_opts);
    assert!(robust < 3.0, "robust fx error {robust} px");
    assert!(plain > 2.0 * robust, "outliers should hurt plain least squares more: {plain} vs {robust}");
}
