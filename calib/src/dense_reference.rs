//! Test only: the solver as it was before the normal equations were accumulated over blocks
//! (the whole m × n Jacobian, weighted and multiplied at once), kept here as the reference
//! the accumulated solver must reproduce to 1e-9 relative on every problem of the crate:
//! 3D refinement, full-model refinement with and without the camera prior, adaptation
//! (a dense prior from an earlier fit) and the stereo bundle adjustment.

use crate::camera::Intrinsics;
use crate::kinematics::{so3_exp, Chain, Pose};
use crate::lm::{self, Loss, Options, Problem, Report, Termination};
use crate::model::Model;
use crate::pipeline::CameraPrior;
use crate::refine::tests::fixture;
use crate::refine::{ImageProblem, PixelObservation, PointObservation, PointProblem, Reading, WithPrior};
use crate::stereo::bundle::{Bundle, Observation};
use nalgebra::{DMatrix, DVector, Point2, Vector2, Vector3};
use std::ops::Range;

/// Residual ranges of the robust blocks, in visiting order.
fn robust_ranges<P: Problem>(p: &P) -> Vec<Range<usize>> {
    let (mut ranges, mut row) = (Vec::new(), 0);
    p.visit(false, &mut |b| {
        if b.robust {
            ranges.push(row..row + b.residuals.len());
        }
        row += b.residuals.len();
    });
    ranges
}

/// The former `lm::robust_cost`: cost of `r` and per-residual square-root weights.
fn robust_cost(loss: Loss, blocks: &[Range<usize>], r: &DVector<f64>, sqrt_w: &mut DVector<f64>) -> f64 {
    sqrt_w.fill(1.0);
    let mut covered = 0.0;
    let mut cost = 0.0;
    for b in blocks {
        let s: f64 = r.rows_range(b.clone()).norm_squared();
        covered += s;
        cost += loss.rho(s);
        sqrt_w.rows_range_mut(b.clone()).fill(loss.weight(s).sqrt());
    }
    0.5 * (cost + r.norm_squared() - covered)
}

/// The former `lm::normal_equations`, on the dense Jacobian.
fn normal_equations(
    j: &DMatrix<f64>,
    r: &DVector<f64>,
    sqrt_w: &DVector<f64>,
    free: &[usize],
) -> (DMatrix<f64>, DVector<f64>) {
    let jf = DMatrix::from_fn(j.nrows(), free.len(), |i, a| j[(i, free[a])] * sqrt_w[i]);
    let rw = r.component_mul(sqrt_w);
    (jf.transpose() * &jf, jf.transpose() * rw)
}

/// The former `lm::solve`, line for line, on the dense Jacobian.
fn dense_solve<P: Problem>(problem: &mut P, pinned: &[bool], opts: &Options) -> Report {
    let dim = problem.dim();
    let m = problem.residual_count();
    let free: Vec<usize> = (0..dim).filter(|&i| !pinned[i]).collect();
    let nf = free.len();
    let blocks = robust_ranges(problem);
    let mut sqrt_w = DVector::from_element(m, 1.0);
    let mut trial_w = DVector::from_element(m, 1.0);
    let (mut r, mut j) = lm::dense_jacobian(problem);
    let initial_cost = robust_cost(opts.loss, &blocks, &r, &mut sqrt_w);
    let mut cost = initial_cost;
    let mut lambda = -1.0;
    let mut nu = 2.0;
    let mut need_jacobian = false;
    let mut termination = Termination::MaxIterations;
    let mut iterations = 0;
    let mut delta_full = DVector::zeros(dim);
    while iterations < opts.max_iterations {
        if need_jacobian {
            (r, j) = lm::dense_jacobian(problem);
            cost = robust_cost(opts.loss, &blocks, &r, &mut sqrt_w);
            need_jacobian = false;
        }
        if cost <= opts.absolute_tolerance * m as f64 {
            termination = Termination::ExactFit;
            break;
        }
        let (jtj, g) = normal_equations(&j, &r, &sqrt_w, &free);
        let diag: Vec<f64> = (0..nf).map(|i| jtj[(i, i)].max(1e-300)).collect();
        let scaled_gradient = (0..nf).map(|i| g[i].abs() / diag[i].sqrt()).fold(0.0, f64::max);
        if scaled_gradient <= opts.gradient_tolerance * (2.0 * cost).sqrt().max(1e-300) {
            termination = Termination::GradientConverged;
            break;
        }
        if lambda < 0.0 {
            lambda = opts.initial_damping;
        }
        let mut accepted = false;
        while !accepted {
            iterations += 1;
            let mut a = jtj.clone();
            for i in 0..nf {
                a[(i, i)] += lambda * diag[i];
            }
            let step = match a.cholesky() {
                Some(ch) => ch.solve(&(-&g)),
                None => {
                    lambda *= nu;
                    nu *= 2.0;
                    if lambda > 1e30 {
                        break;
                    }
                    continue;
                }
            };
            delta_full.fill(0.0);
            for (k, &i) in free.iter().enumerate() {
                delta_full[i] = step[k];
            }
            let mut candidate = problem.clone();
            candidate.retract(&delta_full);
            let trial = lm::residuals(&candidate);
            let new_cost = robust_cost(opts.loss, &blocks, &trial, &mut trial_w);
            let predicted: f64 =
                0.5 * (0..nf).map(|i| step[i] * (lambda * diag[i] * step[i] - g[i])).sum::<f64>();
            let actual = cost - new_cost;
            if new_cost.is_finite() && actual > 0.0 && predicted > 0.0 {
                let rho = actual / predicted;
                *problem = candidate;
                lambda *= (1.0 / 3.0f64).max(1.0 - (2.0 * rho - 1.0).powi(3));
                nu = 2.0;
                accepted = true;
                need_jacobian = true;
                let old = cost;
                cost = new_cost;
                let variance = 2.0 * old / (m.saturating_sub(nf)).max(1) as f64;
                if actual <= opts.cost_tolerance * old || actual <= opts.significance * variance {
                    termination = Termination::CostConverged;
                }
            } else {
                lambda *= nu;
                nu *= 2.0;
                if lambda > 1e30 {
                    break;
                }
            }
            if iterations >= opts.max_iterations {
                break;
            }
        }
        if !accepted {
            termination = if lambda > 1e30 { Termination::NoDescent } else { Termination::MaxIterations };
            break;
        }
        if termination == Termination::CostConverged {
            break;
        }
    }
    if need_jacobian {
        (r, j) = lm::dense_jacobian(problem);
        cost = robust_cost(opts.loss, &blocks, &r, &mut sqrt_w);
    }
    let dof = m.saturating_sub(nf);
    let residual_variance = if dof > 0 { 2.0 * cost / dof as f64 } else { 0.0 };
    let (jtj, gradient) = normal_equations(&j, &r, &sqrt_w, &free);
    let covariance = jtj.clone().cholesky().map(|ch| ch.inverse() * residual_variance);
    let final_evaluation = lm::Evaluation {
        cost,
        observations: blocks.len(),
        observation_squares: blocks.iter().map(|b| r.rows_range(b.clone()).norm_squared()).sum(),
    };
    Report {
        iterations,
        initial_cost,
        final_evaluation,
        termination,
        residual_count: m,
        free,
        covariance,
        residual_variance,
        damping: if lambda < 0.0 { opts.initial_damping } else { lambda },
        normal: lm::NormalEquations { jtj, gradient, evaluation: final_evaluation },
    }
}

/// The state of a problem as plain numbers, to compare two solutions.
trait State {
    fn state(&self) -> Vec<f64>;
}

fn chain_state(c: &Chain) -> Vec<f64> {
    let mut v: Vec<f64> = c.base.rotation.iter().chain(c.base.translation.iter()).copied().collect();
    for j in &c.joints {
        v.extend([j.d, j.r, j.alpha, j.beta, j.offset, j.gear]);
    }
    v.extend(c.tool.iter());
    v
}

impl State for PointProblem<'_> {
    fn state(&self) -> Vec<f64> {
        chain_state(&self.chain)
    }
}

impl State for ImageProblem<'_> {
    fn state(&self) -> Vec<f64> {
        let mut v = chain_state(&self.model.chain);
        for c in &self.model.cameras {
            v.extend(c.intrinsics.to_array());
            v.extend(c.rotation.iter().chain(c.translation.iter()));
        }
        v
    }
}

impl<P: State> State for WithPrior<P> {
    fn state(&self) -> Vec<f64> {
        self.inner.state()
    }
}

fn pose_state(p: &Pose) -> impl Iterator<Item = f64> + '_ {
    p.rotation.iter().chain(p.translation.iter()).copied()
}

impl State for Bundle {
    fn state(&self) -> Vec<f64> {
        let mut v: Vec<f64> = self.intrinsics.iter().flat_map(|k| k.to_array()).collect();
        self.extrinsics.iter().chain(&self.views).for_each(|p| v.extend(pose_state(p)));
        v
    }
}

/// Solves a copy of `problem` with both solvers and asserts the same termination and the
/// same state, cost and covariance to 1e-9 relative.
fn assert_same_solution<P: Problem + State>(name: &str, problem: &P, pinned: &[bool], loss: Loss) {
    let opts = Options { loss, ..Options::default() };
    let (mut dense, mut accumulated) = (problem.clone(), problem.clone());
    let want = dense_solve(&mut dense, pinned, &opts);
    let got = lm::solve(&mut accumulated, pinned, &opts);
    assert!(want.iterations > 1, "{name}: the reference must do some work ({want:?})");
    // Iteration counts may differ by a rejected trial step: one whose cost change is at
    // round-off, accepted or refused by the last bit. The results may not.
    assert_eq!(got.termination, want.termination, "{name}");
    let close = |a: f64, b: f64, scale: f64| (a - b).abs() <= 1e-9 * scale;
    assert!(close(got.initial_cost, want.initial_cost, want.initial_cost), "{name}: initial cost");
    let (g, w) = (got.final_evaluation, want.final_evaluation);
    assert!(close(g.cost, w.cost, w.cost), "{name}: final cost");
    assert_eq!(g.observations, w.observations, "{name}: observations");
    assert!(close(g.observation_squares, w.observation_squares, w.observation_squares), "{name}: squares");
    let (a, b) = (accumulated.state(), dense.state());
    for (k, (x, y)) in a.iter().zip(&b).enumerate() {
        assert!(close(*x, *y, y.abs().max(1.0)), "{name}: state entry {k}: {x} vs {y}");
    }
    let (ca, cb) = (got.covariance.expect("covariance"), want.covariance.expect("covariance"));
    assert!((&ca - &cb).norm() <= 1e-9 * cb.norm(), "{name}: covariance differs by {}", (&ca - &cb).norm());
}

/// A deterministic uniform draw in [−1, 1) (also `uncertainty`'s tests' random numbers).
pub(crate) fn lcg(seed: &mut u64) -> f64 {
    *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    ((*seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
}

/// Readings, the 3D points and pixels the fixture model gives for them with noise and one
/// gross outlier each, and a start model off the truth in every parameter. 200 readings over
/// ±1.2 rad keep the problems well conditioned: in a flat valley (60 readings over ±0.8 rad,
/// cameras free) any two summation orders stop at points that differ by round-off times the
/// condition number (1e-8 relative was seen), which says nothing about the accumulation.
struct Data {
    readings: Vec<Vec<f64>>,
    points: Vec<PointObservation>,
    pixels: Vec<PixelObservation>,
    start: Model,
    pinned: Vec<bool>,
}

fn data(seed: u64) -> Data {
    let truth = fixture();
    let mut s = seed;
    let readings: Vec<Vec<f64>> = (0..200).map(|_| (0..3).map(|_| 1.2 * lcg(&mut s)).collect()).collect();
    let mut points: Vec<PointObservation> = readings
        .iter()
        .map(|q| {
            let noise = Vector3::new(lcg(&mut s), lcg(&mut s), lcg(&mut s)) * 0.4;
            PointObservation {
                reading: Reading::unapproached(q.clone()),
                point: truth.predict_point(q) + noise,
            }
        })
        .collect();
    points[7].point.x += 40.0;
    let mut pixels = Vec::new();
    for (k, q) in readings.iter().enumerate() {
        for (c, p) in truth.predict_pixels(q).into_iter().enumerate() {
            let p = p.expect("the fixture sees every reading");
            let noise = Vector2::new(lcg(&mut s), lcg(&mut s)) * 0.5;
            pixels.push(PixelObservation { sample: k, camera: c, pixel: p + noise, weight: 1.0 });
        }
    }
    pixels[11].pixel.y += 30.0;
    let pinned = truth.gauge_pins(10f64.to_radians());
    let mut start = truth.clone();
    let cdim = start.chain.dim();
    let step: Vec<f64> = (0..start.dim())
        .map(|i| if pinned[i] { 0.0 } else { lcg(&mut s) * if i < cdim { 0.01 } else { 0.002 } })
        .collect();
    start.retract(&step);
    Data { readings, points, pixels, start, pinned }
}

/// A dense upper-triangular square root of an information matrix over the free parameters
/// of `pinned`, as an adaptation's prior from an earlier fit's covariance is.
fn dense_prior(pinned: &[bool], seed: u64) -> DMatrix<f64> {
    let n = pinned.len();
    let mut s = seed;
    DMatrix::from_fn(n, n, |a, b| match (pinned[a] || pinned[b], a.cmp(&b)) {
        (true, _) | (false, std::cmp::Ordering::Greater) => 0.0,
        (false, std::cmp::Ordering::Equal) => 20.0,
        (false, std::cmp::Ordering::Less) => lcg(&mut s),
    })
}

#[test]
fn refinements_equal_the_dense_solver() {
    for seed in 1..=3 {
        let d = data(seed);
        let cdim = d.start.chain.dim();
        let points = PointProblem { chain: d.start.chain.clone(), data: &d.points };
        assert_same_solution("3D refinement", &points, &d.pinned[..cdim], Loss::Huber(3.0));
        let readings: Vec<Reading> = d.readings.iter().cloned().map(Reading::unapproached).collect();
        let image = ImageProblem { model: d.start.clone(), readings: &readings, data: &d.pixels };
        assert_same_solution("full model", &image, &d.pinned, Loss::Huber(2.0));
        assert_same_solution("full model, plain least squares", &image, &d.pinned, Loss::Squared);
        let prior = CameraPrior::Chessboard.rows(&d.start);
        assert_same_solution(
            "full model, camera prior",
            &WithPrior::new(image.clone(), prior),
            &d.pinned,
            Loss::Huber(2.0),
        );
        let s = dense_prior(&d.pinned[..cdim], seed);
        assert_same_solution(
            "adaptation, 3D",
            &WithPrior::new(points, s),
            &d.pinned[..cdim],
            Loss::Huber(3.0),
        );
        let s = dense_prior(&d.pinned, seed);
        assert_same_solution("adaptation, pixels", &WithPrior::new(image, s), &d.pinned, Loss::Huber(2.0));
    }
}

#[test]
fn stereo_bundle_equals_the_dense_solver() {
    let truth = [
        Intrinsics {
            fx: 520.0,
            fy: 515.0,
            skew: 0.8,
            cx: 322.0,
            cy: 238.0,
            k1: -0.21,
            k2: 0.08,
            p1: 1.2e-3,
            p2: -6e-4,
            k3: 0.01,
        },
        Intrinsics {
            fx: 505.0,
            fy: 509.0,
            skew: -0.3,
            cx: 317.0,
            cy: 244.0,
            k1: -0.18,
            k2: 0.05,
            p1: -8e-4,
            p2: 4e-4,
            k3: -0.006,
        },
    ];
    let extrinsic = Pose {
        rotation: so3_exp(&Vector3::new(0.01, -0.08, 0.02)),
        translation: Vector3::new(-120.0, 2.0, 3.0),
    };
    let mut s = 7u64;
    let views: Vec<Pose> = (0..6)
        .map(|_| Pose {
            rotation: so3_exp(&(Vector3::new(lcg(&mut s), lcg(&mut s), lcg(&mut s)) * 0.4)),
            translation: Vector3::new(
                -80.0 + 30.0 * lcg(&mut s),
                -60.0 + 30.0 * lcg(&mut s),
                650.0 + 80.0 * lcg(&mut s),
            ),
        })
        .collect();
    let exact =
        Bundle { intrinsics: truth.to_vec(), extrinsics: vec![extrinsic], views, observations: Vec::new() };
    let mut observations = Vec::new();
    for view in 0..exact.views.len() {
        for (camera, intrinsics) in truth.iter().enumerate() {
            for (i, j) in (0..7).flat_map(|i| (0..6).map(move |j| (i, j))) {
                let board_point = Vector3::new(i as f64 * 28.0, j as f64 * 28.0, 0.0);
                let xc = exact.camera_pose(camera).transform(&exact.views[view].transform(&board_point));
                let pixel = intrinsics.project_camera_point(&xc).expect("in front").pixel;
                let noise = Vector2::new(lcg(&mut s), lcg(&mut s)) * 0.3;
                observations.push(Observation {
                    view,
                    camera,
                    board_point,
                    pixel: Point2::from(pixel.coords + noise),
                });
            }
        }
    }
    let mut start = Bundle { observations, ..exact };
    let dim = start.dim();
    let step: Vec<f64> = (0..dim).map(|_| lcg(&mut s) * 0.002).collect();
    start.retract(&DVector::from_vec(step));
    start.intrinsics[0].fx += 6.0;
    start.intrinsics[1].cy -= 4.0;
    let pinned = vec![false; dim];
    assert_same_solution("stereo bundle", &start, &pinned, Loss::Squared);
    assert_same_solution("stereo bundle, Huber", &start, &pinned, Loss::Huber(1.0));
}
