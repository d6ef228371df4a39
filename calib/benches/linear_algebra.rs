//! nalgebra or faer for the LM's dense linear algebra? Times one iteration's work at the
//! stereo experiment's size — the normal matrix JᵀJ of a 640×42 Jacobian and a Cholesky
//! solve of the 42×42 system — in both. `docs/benchmarks.md` records the answer.
//!
//! `cargo bench -p calib --bench linear_algebra`

use faer::linalg::solvers::Solve;
use std::time::Instant;

fn time<F: FnMut() -> f64>(mut f: F) -> f64 {
    let mut sink = 0.0;
    for _ in 0..200 {
        sink += f();
    }
    let mut t: Vec<f64> = (0..2000)
        .map(|_| {
            let t0 = Instant::now();
            sink += f();
            t0.elapsed().as_secs_f64() * 1e6
        })
        .collect();
    std::hint::black_box(sink);
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}

fn main() {
    let (m, n) = (640, 42);
    let value = |i: usize, j: usize| {
        ((i * 31 + j * 17) % 97) as f64 / 97.0 - 0.5 + if i % n == j { 3.0 } else { 0.0 }
    };
    let j_na = nalgebra::DMatrix::from_fn(m, n, value);
    let r_na = nalgebra::DVector::from_fn(m, |i, _| (i % 7) as f64);
    let na = time(|| {
        let jt = j_na.transpose();
        let a = &jt * &j_na;
        let g = &jt * &r_na;
        a.cholesky().expect("SPD").solve(&g)[0]
    });
    let j_fa = faer::Mat::<f64>::from_fn(m, n, value);
    let r_fa = faer::Mat::<f64>::from_fn(m, 1, |i, _| (i % 7) as f64);
    let fa = time(|| {
        let a = j_fa.transpose() * &j_fa;
        let g = j_fa.transpose() * &r_fa;
        a.llt(faer::Side::Lower).expect("SPD").solve(&g)[(0, 0)]
    });
    println!("JᵀJ ({m}×{n}) + Cholesky solve, median of 2000: nalgebra {na:.1} µs, faer {fa:.1} µs");
}
