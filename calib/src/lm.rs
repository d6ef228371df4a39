//! Dense Levenberg-Marquardt for the small problems of self-calibration (tens of parameters,
//! hundreds to a few thousand residuals), on a manifold: a problem exposes a tangent-space
//! step (`retract`) so rotations and unit vectors are updated without singular
//! parameterisations. Supports pinned parameters, Marquardt scaling, robust losses by
//! iteratively re-weighted blocks, a termination report and the parameter covariance from
//! the final Jacobian.

use nalgebra::{DMatrix, DVector};
use std::ops::Range;

/// A nonlinear least-squares problem: minimise ½‖r(x)‖² over its state `x`.
pub trait Problem: Clone {
    /// Dimension of the tangent space (number of parameters, pinned ones included).
    fn dim(&self) -> usize;
    /// Number of residuals.
    fn residual_count(&self) -> usize;
    /// Residuals at the current state, into `r` (length `residual_count`).
    fn residuals(&self, r: &mut DVector<f64>);
    /// Residuals and their Jacobian with respect to a tangent step at the current state.
    fn residuals_and_jacobian(&self, r: &mut DVector<f64>, j: &mut DMatrix<f64>);
    /// Moves the state by a tangent step `delta` (length `dim`; pinned entries are zero).
    fn retract(&mut self, delta: &DVector<f64>);
    /// Groups of residuals that belong to one observation (a 3D point, a pixel): a robust
    /// loss acts on a group's squared norm. Residuals outside every group (priors) are
    /// never down-weighted.
    fn robust_blocks(&self) -> Vec<Range<usize>>;
}

/// Robust loss on an observation's squared residual norm `s`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Loss {
    /// Plain least squares.
    Squared,
    /// Huber with threshold `c` (in residual units): quadratic inside, linear outside.
    Huber(f64),
    /// Cauchy with scale `c`: `c² log(1 + s/c²)`.
    Cauchy(f64),
}

impl Loss {
    /// `ρ(s)` with the convention `ρ(s) = s` for small `s`.
    pub fn rho(&self, s: f64) -> f64 {
        match *self {
            Loss::Squared => s,
            Loss::Huber(c) => {
                if s <= c * c {
                    s
                } else {
                    2.0 * c * s.sqrt() - c * c
                }
            }
            Loss::Cauchy(c) => c * c * (s / (c * c)).ln_1p(),
        }
    }

    /// IRLS weight `ρ'(s)`.
    pub fn weight(&self, s: f64) -> f64 {
        match *self {
            Loss::Squared => 1.0,
            Loss::Huber(c) => {
                if s <= c * c {
                    1.0
                } else {
                    c / s.sqrt()
                }
            }
            Loss::Cauchy(c) => 1.0 / (1.0 + s / (c * c)),
        }
    }
}

/// Solver settings.
#[derive(Clone, Debug)]
pub struct Options {
    pub max_iterations: usize,
    /// Stop when an accepted step lowers the cost by less than this fraction.
    pub cost_tolerance: f64,
    /// Stop when an accepted step lowers the cost by less than this fraction of the
    /// residual variance per degree of freedom (statistically meaningless progress).
    pub significance: f64,
    /// Stop when the scaled gradient's max-norm falls below this.
    pub gradient_tolerance: f64,
    /// Stop when the cost per residual falls below this (exact data).
    pub absolute_tolerance: f64,
    /// Initial damping relative to the largest diagonal entry of JᵀJ.
    pub initial_damping: f64,
    pub loss: Loss,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            max_iterations: 200,
            cost_tolerance: 1e-12,
            significance: 1e-6,
            gradient_tolerance: 1e-14,
            absolute_tolerance: 1e-28,
            initial_damping: 1e-4,
            loss: Loss::Squared,
        }
    }
}

/// Why the solver stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Termination {
    /// Cost decrease below `cost_tolerance` (relative) or `significance` (of σ̂²).
    CostConverged,
    /// Gradient below `gradient_tolerance`.
    GradientConverged,
    /// Cost essentially zero.
    ExactFit,
    /// No step could lower the cost even at very large damping.
    NoDescent,
    /// Iteration limit reached before convergence.
    MaxIterations,
    /// Nothing to do: every parameter pinned, or no residuals.
    NothingFree,
}

impl Termination {
    /// Whether the result is a converged minimum.
    pub fn converged(&self) -> bool {
        !matches!(self, Termination::MaxIterations)
    }
}

/// What the solver did, and the uncertainty of what it found.
#[derive(Clone, Debug)]
pub struct Report {
    pub iterations: usize,
    pub initial_cost: f64,
    /// Final ½ Σ ρ(‖r_b‖²) (robust cost; equals ½‖r‖² for `Loss::Squared`).
    pub final_cost: f64,
    pub termination: Termination,
    pub residual_count: usize,
    /// Indices of the parameters that were free.
    pub free: Vec<usize>,
    /// Covariance of the free parameters (in `free` order): σ̂²·(JᵀWJ)⁻¹ with σ̂² the
    /// residual variance per degree of freedom. `None` when JᵀWJ is singular.
    pub covariance: Option<DMatrix<f64>>,
    /// Unbiased residual variance σ̂² = 2·cost / (m − n_free).
    pub residual_variance: f64,
}

impl Report {
    /// Full `dim × dim` covariance with zero rows and columns for pinned parameters.
    pub fn full_covariance(&self, dim: usize) -> Option<DMatrix<f64>> {
        let cov = self.covariance.as_ref()?;
        let mut full = DMatrix::zeros(dim, dim);
        for (a, &i) in self.free.iter().enumerate() {
            for (b, &j) in self.free.iter().enumerate() {
                full[(i, j)] = cov[(a, b)];
            }
        }
        Some(full)
    }
}

/// Robust cost and per-residual square-root weights of residual vector `r`. The residuals
/// outside every block are summed on their own, never as the total minus the blocks': with
/// huge residuals that difference is all rounding error, can be negative, and then reads as
/// an exact fit and as a decrease for any step.
fn robust_cost(loss: Loss, blocks: &[Range<usize>], r: &DVector<f64>, sqrt_w: &mut DVector<f64>) -> f64 {
    sqrt_w.fill(1.0);
    let mut in_block = vec![false; r.len()];
    let mut cost = 0.0;
    for b in blocks {
        let s: f64 = r.rows_range(b.clone()).norm_squared();
        cost += loss.rho(s);
        sqrt_w.rows_range_mut(b.clone()).fill(loss.weight(s).sqrt());
        in_block[b.clone()].fill(true);
    }
    cost += r.iter().zip(&in_block).filter(|(_, &b)| !b).map(|(ri, _)| ri * ri).sum::<f64>();
    0.5 * cost
}

/// Minimises the problem in place; `pinned[i]` keeps parameter `i` fixed.
pub fn solve<P: Problem>(problem: &mut P, pinned: &[bool], opts: &Options) -> Report {
    let dim = problem.dim();
    assert_eq!(pinned.len(), dim, "pin mask length must equal the problem dimension");
    let m = problem.residual_count();
    let free: Vec<usize> = (0..dim).filter(|&i| !pinned[i]).collect();
    let nf = free.len();
    let blocks = problem.robust_blocks();

    let mut r = DVector::zeros(m);
    let mut j = DMatrix::zeros(m, dim);
    let mut sqrt_w = DVector::from_element(m, 1.0);
    let mut trial = DVector::zeros(m);
    let mut trial_w = DVector::from_element(m, 1.0);

    problem.residuals_and_jacobian(&mut r, &mut j);
    let initial_cost = robust_cost(opts.loss, &blocks, &r, &mut sqrt_w);
    let mut cost = initial_cost;
    let mut report = Report {
        iterations: 0,
        initial_cost,
        final_cost: cost,
        termination: Termination::NothingFree,
        residual_count: m,
        free: free.clone(),
        covariance: None,
        residual_variance: 0.0,
    };
    if nf == 0 || m == 0 {
        finish(&mut report, &j, &sqrt_w, m);
        return report;
    }

    let mut lambda = -1.0;
    let mut nu = 2.0;
    let mut need_jacobian = false;
    let mut termination = Termination::MaxIterations;
    let mut iterations = 0;
    let mut delta_full = DVector::zeros(dim);
    while iterations < opts.max_iterations {
        if need_jacobian {
            problem.residuals_and_jacobian(&mut r, &mut j);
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
        // Inner loop: raise the damping until a step lowers the cost.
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
            candidate.residuals(&mut trial);
            let new_cost = robust_cost(opts.loss, &blocks, &trial, &mut trial_w);
            // Predicted decrease of the linear model: ½ δᵀ(λDδ − g).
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
                // Converged when the decrease is negligible relative to the cost, or to the
                // residual variance: a step that lowers the cost by a millionth of σ̂² moves
                // the parameters by about a thousandth of their standard error.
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
        problem.residuals_and_jacobian(&mut r, &mut j);
        cost = robust_cost(opts.loss, &blocks, &r, &mut sqrt_w);
    }
    report.iterations = iterations;
    report.final_cost = cost;
    report.termination = termination;
    finish(&mut report, &j, &sqrt_w, m);
    report
}

/// Weighted normal equations over the free columns: `(JᵀWJ, JᵀWr)`. The product runs in
/// faer, whose kernel is about 1.6× nalgebra's at these sizes (`benches/linear_algebra.rs`);
/// the small results come back as nalgebra matrices for the rest of the solver.
fn normal_equations(
    j: &DMatrix<f64>,
    r: &DVector<f64>,
    sqrt_w: &DVector<f64>,
    free: &[usize],
) -> (DMatrix<f64>, DVector<f64>) {
    let (m, nf) = (j.nrows(), free.len());
    let (src, w) = (j.as_slice(), sqrt_w.as_slice());
    let jf = faer::Mat::<f64>::from_fn(m, nf, |i, a| src[free[a] * m + i] * w[i]);
    let rw = faer::Mat::<f64>::from_fn(m, 1, |i, _| r[i] * w[i]);
    let a = jf.transpose() * &jf;
    let g = jf.transpose() * &rw;
    (DMatrix::from_fn(nf, nf, |x, y| a[(x, y)]), DVector::from_fn(nf, |x, _| g[(x, 0)]))
}

/// Fills the covariance and residual variance from the final Jacobian.
fn finish(report: &mut Report, j: &DMatrix<f64>, sqrt_w: &DVector<f64>, m: usize) {
    let nf = report.free.len();
    let dof = m.saturating_sub(nf);
    report.residual_variance = if dof > 0 { 2.0 * report.final_cost / dof as f64 } else { 0.0 };
    if nf == 0 {
        return;
    }
    let zero = DVector::zeros(m);
    let (jtj, _) = normal_equations(j, &zero, sqrt_w, &report.free);
    report.covariance = jtj.cholesky().map(|ch| ch.inverse() * report.residual_variance);
}

/// Test support: every analytic Jacobian of the crate is checked against central
/// differences of `retract` through this one function.
#[cfg(test)]
pub(crate) fn assert_jacobian_matches_finite_differences<P: Problem>(
    p: &P,
    step: f64,
    tolerance: f64,
    name: &dyn Fn(usize) -> String,
) {
    let (m, n) = (p.residual_count(), p.dim());
    let (mut r, mut j) = (DVector::zeros(m), DMatrix::zeros(m, n));
    p.residuals_and_jacobian(&mut r, &mut j);
    let mut r0 = DVector::zeros(m);
    p.residuals(&mut r0);
    assert!(
        (&r - &r0).norm() <= 1e-9 * (1.0 + r.norm()),
        "residuals() and residuals_and_jacobian() disagree"
    );
    for c in 0..n {
        let mut d = DVector::zeros(n);
        d[c] = step;
        let mut plus = p.clone();
        plus.retract(&d);
        let mut minus = p.clone();
        minus.retract(&(-d));
        let (mut rp, mut rm) = (DVector::zeros(m), DVector::zeros(m));
        plus.residuals(&mut rp);
        minus.residuals(&mut rm);
        let fd = (rp - rm) / (2.0 * step);
        let err = (&fd - j.column(c)).norm();
        assert!(err <= tolerance * (1.0 + fd.norm()), "{}: |finite difference − analytic| = {err}", name(c));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Residuals far larger than the loss scale (an adaptation on pixels it cannot fit):
    /// the cost must be the sum of the blocks' ρ, not the rounding error of subtracting the
    /// covered squared norm from the total, which went negative, read as an exact fit and
    /// let every step that "lowered" it through (RMS 9370 px → 6.6e15 px, `ExactFit`).
    #[test]
    fn the_robust_cost_of_huge_residuals_is_exact_and_positive() {
        let m = 2000;
        let r = DVector::from_fn(m, |i, _| 1e16 * (1.0 + ((i * 7919) % 997) as f64 / 997.0));
        let blocks: Vec<Range<usize>> = (0..m / 2).map(|b| 2 * b..2 * b + 2).collect();
        for loss in [Loss::Huber(1.0), Loss::Cauchy(1.0)] {
            let expected: f64 =
                0.5 * blocks.iter().map(|b| loss.rho(r.rows_range(b.clone()).norm_squared())).sum::<f64>();
            let cost = robust_cost(loss, &blocks, &r, &mut DVector::zeros(m));
            assert!(
                cost > 0.0 && ((cost - expected) / expected).abs() < 1e-12,
                "{loss:?}: {cost} vs {expected}"
            );
        }
        // Residuals outside every block count in full.
        let cost = robust_cost(Loss::Huber(1.0), &blocks[1..], &r, &mut DVector::zeros(m));
        let outside = 0.5 * r.rows(0, 2).norm_squared();
        assert!(cost > outside, "{cost} vs {outside}");
    }

    /// Fits y = a·exp(b·x) + c: a classic small nonlinear test with known answer.
    #[derive(Clone)]
    struct ExpFit {
        x: Vec<f64>,
        y: Vec<f64>,
        p: [f64; 3],
    }

    impl Problem for ExpFit {
        fn dim(&self) -> usize {
            3
        }
        fn residual_count(&self) -> usize {
            self.x.len()
        }
        fn residuals(&self, r: &mut DVector<f64>) {
            for (i, (&x, &y)) in self.x.iter().zip(&self.y).enumerate() {
                r[i] = self.p[0] * (self.p[1] * x).exp() + self.p[2] - y;
            }
        }
        fn residuals_and_jacobian(&self, r: &mut DVector<f64>, j: &mut DMatrix<f64>) {
            self.residuals(r);
            for (i, &x) in self.x.iter().enumerate() {
                let e = (self.p[1] * x).exp();
                j[(i, 0)] = e;
                j[(i, 1)] = self.p[0] * x * e;
                j[(i, 2)] = 1.0;
            }
        }
        fn retract(&mut self, d: &DVector<f64>) {
            for k in 0..3 {
                self.p[k] += d[k];
            }
        }
        fn robust_blocks(&self) -> Vec<Range<usize>> {
            (0..self.x.len()).map(|i| i..i + 1).collect()
        }
    }

    fn data(truth: [f64; 3], outlier: Option<usize>) -> ExpFit {
        let x: Vec<f64> = (0..40).map(|i| i as f64 * 0.05).collect();
        let mut y: Vec<f64> = x.iter().map(|&x| truth[0] * (truth[1] * x).exp() + truth[2]).collect();
        if let Some(k) = outlier {
            y[k] += 50.0;
        }
        ExpFit { x, y, p: [1.0, 0.0, 0.0] }
    }

    #[test]
    fn exact_data_recovers_parameters() {
        let truth = [2.5, -1.3, 0.7];
        let mut p = data(truth, None);
        let rep = solve(&mut p, &[false; 3], &Options::default());
        assert!(rep.termination.converged(), "{rep:?}");
        for (k, t) in truth.iter().enumerate() {
            assert!((p.p[k] - t).abs() < 1e-9, "param {k}: {} vs {t}", p.p[k]);
        }
        assert!(rep.final_cost < 1e-20);
    }

    #[test]
    fn pinned_parameter_does_not_move() {
        let mut p = data([2.5, -1.3, 0.7], None);
        p.p[2] = 0.7;
        let rep = solve(&mut p, &[false, false, true], &Options::default());
        assert_eq!(p.p[2], 0.7);
        assert_eq!(rep.free, vec![0, 1]);
        assert!((p.p[0] - 2.5).abs() < 1e-9);
    }

    #[test]
    fn robust_loss_rejects_gross_outlier() {
        let truth = [2.5, -1.3, 0.7];
        let mut plain = data(truth, Some(7));
        solve(&mut plain, &[false; 3], &Options::default());
        let mut robust = data(truth, Some(7));
        let opts = Options { loss: Loss::Cauchy(0.1), ..Options::default() };
        solve(&mut robust, &[false; 3], &opts);
        let err = |p: &ExpFit| (0..3).map(|k| (p.p[k] - truth[k]).abs()).fold(0.0, f64::max);
        assert!(err(&plain) > 0.1, "outlier should bias plain least squares");
        assert!(err(&robust) < 1e-3, "robust error {}", err(&robust));
    }

    #[test]
    fn covariance_matches_inverse_normal_matrix() {
        let mut p = data([2.5, -1.3, 0.7], None);
        // Deterministic perturbation so the residual variance is non-zero.
        for (i, y) in p.y.iter_mut().enumerate() {
            *y += 0.01 * ((i * 7919 % 13) as f64 - 6.0);
        }
        let rep = solve(&mut p, &[false; 3], &Options::default());
        let cov = rep.covariance.clone().expect("regular problem has a covariance");
        let mut r = DVector::zeros(40);
        let mut j = DMatrix::zeros(40, 3);
        p.residuals_and_jacobian(&mut r, &mut j);
        let expected = (j.transpose() * &j).try_inverse().unwrap() * (r.norm_squared() / 37.0);
        assert!((cov - &expected).norm() < 1e-9 * expected.norm());
    }

    #[test]
    fn huber_and_cauchy_weights_are_continuous_at_threshold() {
        for loss in [Loss::Huber(2.0), Loss::Cauchy(2.0)] {
            let below = loss.rho(4.0 - 1e-9);
            let above = loss.rho(4.0 + 1e-9);
            assert!((below - above).abs() < 1e-6);
            assert!(loss.weight(100.0) < loss.weight(1.0));
        }
    }
}
