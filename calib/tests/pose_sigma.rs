//! A sample's pixel σ (`Sample::pixel_sigma`, the daemon's poses) weighs its pixels: a pose
//! whose frames disagreed (one caught mid-move) then costs the fit little, where unweighted
//! it pulls the model by its error.

use calib::pipeline::{calibrate, Options};
use calib::samples::Sample;
use nalgebra::Vector2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sim::robots::nico_arm;
use sim::sampling::{Noise, Rig, Visibility};

const FRAME_SIGMA: f64 = 0.5;

/// Median pixel error of `model` over `test`'s noise-free pixels.
fn median_px(model: &calib::model::Model, test: &[Sample]) -> f64 {
    let mut e: Vec<f64> = test
        .iter()
        .flat_map(|s| {
            let predicted = model.predict_pixels(&s.q);
            predicted.into_iter().zip(s.pixels.clone()).filter_map(|(p, o)| Some((p? - o?).norm()))
        })
        .collect();
    e.sort_by(f64::total_cmp);
    e[e.len() / 2]
}

#[test]
fn poses_caught_mid_move_weigh_what_their_sigma_says() {
    let (mut weighted, mut unweighted, mut clean) = (Vec::new(), Vec::new(), Vec::new());
    for seed in 0..4u64 {
        let mut rng = ChaCha8Rng::seed_from_u64(900 + seed);
        let noise = Noise { pixel_px: 0.3, ..Noise::none() };
        let rig = Rig {
            robot: nico_arm(),
            cameras: sim::cameras::stereo_rig(),
            noise,
            visibility: Visibility::AllCameras,
        };
        let mut train = rig.cpa(&mut rng, 10, false);
        train.extend(rig.random(&mut rng, 60));
        let exact = Rig { noise: Noise::none(), ..rig.clone() };
        let test = exact.random(&mut rng, 200).samples;
        let fit = |samples: &[Sample]| {
            let cal = calibrate(samples, 4, Some(&rig.cameras), &Options::default()).expect("a model");
            median_px(&cal.model, &test)
        };
        let steady: Vec<Sample> =
            train.samples.iter().map(|s| Sample { pixel_sigma: vec![FRAME_SIGMA; 2], ..s.clone() }).collect();
        // One random pose in six was seen by the first camera with a frame from the move before it:
        // its mean is 6 px off, and the frames' scatter says so.
        let mut caught = steady.clone();
        for s in caught.iter_mut().filter(|s| s.tag == calib::samples::Tag::Random).step_by(6) {
            let angle: f64 = rng.gen_range(0.0..std::f64::consts::TAU);
            let p = s.pixels[0].as_mut().expect("every camera sees every pose");
            *p += Vector2::new(angle.cos(), angle.sin()) * 6.0;
            s.pixel_sigma[0] = 4.0;
        }
        let stripped: Vec<Sample> =
            caught.iter().map(|s| Sample { pixel_sigma: Vec::new(), ..s.clone() }).collect();
        weighted.push(fit(&caught));
        unweighted.push(fit(&stripped));
        clean.push(fit(&steady));
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (w, u, c) = (mean(&weighted), mean(&unweighted), mean(&clean));
    eprintln!("median px over 4 seeds: weighted {w:.3}, unweighted {u:.3}, without the caught poses {c:.3}");
    assert!(w < 0.8 * u, "weighted {weighted:?} against unweighted {unweighted:?}");
    assert!(w < 1.25 * c, "weighted {weighted:?} against steady poses {clean:?}");
}
