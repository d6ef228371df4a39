//! Levenberg-Marquardt for self-calibration, on a manifold and at any data size. A problem
//! exposes a tangent-space step (`retract`), so rotations and unit vectors are updated
//! without singular parameterisations, and hands its residuals to the solver one
//! observation at a time ([`Block`]: one 3D point's or one pixel's residual rows with the
//! Jacobian entries of the few parameters it depends on). The solver accumulates the
//! normal equations `JᵀWJ`, `JᵀWr` and the robust cost over the blocks, so memory is
//! O(parameters²) whatever the number of observations and time is linear in it; the whole
//! `m × n` Jacobian never exists. Supports pinned parameters, Marquardt scaling, robust
//! losses by iteratively re-weighted blocks, a termination report and the parameter
//! covariance from the final normal equations.

use nalgebra::{DMatrix, DVector};

/// One observation's residuals (or one prior row) and their Jacobian over a sparse set of
/// parameters.
#[derive(Clone, Copy, Debug)]
pub struct Block<'a> {
    pub residuals: &'a [f64],
    /// Parameter indices of the Jacobian's columns; parameters not listed have zero
    /// derivative. Empty when the Jacobian was not asked for.
    pub columns: &'a [usize],
    /// Column-major `residuals.len() × columns.len()` (nalgebra's layout: column `c` is
    /// `jacobian[c·rows .. (c+1)·rows]`).
    pub jacobian: &'a [f64],
    /// Whether the robust loss acts on the block's squared norm (an observation) or not (a
    /// prior row, never down-weighted).
    pub robust: bool,
}

/// A nonlinear least-squares problem: minimise ½ Σ ρ(‖r_b‖²) over its state `x`.
pub trait Problem: Clone {
    /// Dimension of the tangent space (number of parameters, pinned ones included).
    fn dim(&self) -> usize;
    /// Number of residuals over all blocks.
    fn residual_count(&self) -> usize;
    /// Calls `visitor` with every block at the current state, always in the same order;
    /// with `jacobian` false the blocks carry no Jacobian (residuals only).
    fn visit(&self, jacobian: bool, visitor: &mut dyn FnMut(Block<'_>));
    /// Moves the state by a tangent step `delta` (length `dim`; pinned entries are zero).
    fn retract(&mut self, delta: &DVector<f64>);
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
    /// At the final state: ½ Σ ρ(‖r_b‖²) (robust cost; equals ½‖r‖² for `Loss::Squared`)
    /// and what the observations contribute.
    pub final_evaluation: Evaluation,
    pub termination: Termination,
    pub residual_count: usize,
    /// Indices of the parameters that were free.
    pub free: Vec<usize>,
    /// Covariance of the free parameters (in `free` order): σ̂²·(JᵀWJ)⁻¹ with σ̂² the
    /// residual variance per degree of freedom. `None` when JᵀWJ is singular.
    pub covariance: Option<DMatrix<f64>>,
    /// Unbiased residual variance σ̂² = 2·cost / (m − n_free).
    pub residual_variance: f64,
    /// The damping the solver ended with (relative to JᵀJ's diagonal, as
    /// `Options::initial_damping`): where a fit of a slightly changed problem from this state
    /// should start. The default start damps the weakly determined directions (a camera's
    /// depth scale under a prior) for several iterations before they move.
    pub damping: f64,
    /// The normal equations at the final state: with `damping`, where a fit of a slightly
    /// changed problem (a prior re-weighted) starts without a pass over the data.
    pub normal: NormalEquations,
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

/// The cost of a problem at its current state, and what its observations contribute.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Evaluation {
    /// ½ Σ ρ(‖r_b‖²), prior rows unweighted.
    pub cost: f64,
    /// Number of robust blocks (observations).
    pub observations: usize,
    /// Their plain Σ ‖r_b‖², for an RMS per observation that leaves the priors out.
    pub observation_squares: f64,
}

impl Evaluation {
    /// Adds block `b`'s share; returns the square root of its IRLS weight.
    fn add(&mut self, loss: Loss, b: &Block<'_>) -> f64 {
        let s: f64 = b.residuals.iter().map(|r| r * r).sum();
        if b.robust {
            self.cost += 0.5 * loss.rho(s);
            self.observations += 1;
            self.observation_squares += s;
            loss.weight(s).sqrt()
        } else {
            self.cost += 0.5 * s;
            1.0
        }
    }
}

/// The weighted normal equations over the free parameters at the problem's current state.
#[derive(Clone, Debug)]
pub struct NormalEquations {
    /// `JᵀWJ`, in the order of the `free` list it was built for.
    pub jtj: DMatrix<f64>,
    /// `JᵀWr`.
    pub gradient: DVector<f64>,
    pub evaluation: Evaluation,
}

/// Rows gathered before they go into `JᵀWJ` as one product: enough for the matrix kernel
/// to run at speed, small enough to stay in cache (512 × 60 × 8 B = 240 kB at the stereo
/// experiment's size).
const CHUNK_ROWS: usize = 512;

/// Marks a pinned parameter in `Accumulator::column_of`.
const PINNED: usize = usize::MAX;

/// Accumulates the normal equations over the free parameters: `[J r]ᵀ[J r]` holds `JᵀWJ`
/// and, in its last column, `JᵀWr`. Blocks are gathered by the parameters they touch
/// ([`Gather`]): a pixel depends on the chain and its own camera, not on the other cameras,
/// and its rows multiplied at the full width would spend a third of the product on zeros
/// (the products were the largest cost of a large calibration). Each set of columns sums
/// its own compact `[J r]ᵀ[J r]`, scattered into the full one at the end.
struct Accumulator {
    /// Per parameter, its column among the free ones, or `PINNED`.
    column_of: Vec<usize>,
    /// The free parameters' count.
    free: usize,
    gathers: Vec<Gather>,
    /// The gather the last block went to (blocks come in runs of one kind).
    last: usize,
}

/// Column sets beyond this many share one gather at the full width (a problem whose every
/// block has its own columns gains nothing from gathering them).
const MAX_GATHERS: usize = 64;

/// The rows of the blocks that touch one set of parameters, one chunk of weighted rows
/// `[√w·J | √w·r]` at a time over the free ones among them. The products run in faer, whose
/// kernel is about 1.6× nalgebra's at these sizes (`benches/linear_algebra.rs`). The chunk is
/// a plain row-major buffer: a block's rows are then contiguous, and scattering them is slice
/// writes instead of indexed matrix access (the scatter was 16 % of a large calibration).
struct Gather {
    /// The blocks' `columns` (empty: the full-width gather of any block).
    key: Vec<usize>,
    /// Per free column of the full sum, its column here, or `PINNED`.
    local_of: Vec<usize>,
    /// Per column of the blocks (`key`), its column here, or `PINNED`: every block of a keyed
    /// gather writes every column here, so its chunk needs no zeroing between products.
    local_by_block: Vec<usize>,
    /// Per column here (the residual's last), the full sum's column.
    global: Vec<usize>,
    /// Row-major `capacity × width`, `width` = the free columns here + 1.
    chunk: Vec<f64>,
    width: usize,
    rows: usize,
    sum: faer::Mat<f64>,
}

impl Gather {
    fn new(key: &[usize], column_of: &[usize], free: usize) -> Gather {
        let mut global: Vec<usize> = if key.is_empty() {
            (0..free).collect()
        } else {
            let mut g: Vec<usize> = key.iter().map(|&p| column_of[p]).filter(|&f| f != PINNED).collect();
            g.sort_unstable();
            g.dedup();
            g
        };
        let mut local_of = vec![PINNED; free];
        for (l, &g) in global.iter().enumerate() {
            local_of[g] = l;
        }
        global.push(free);
        let width = global.len();
        let local_by_block = key
            .iter()
            .map(|&p| if column_of[p] == PINNED { PINNED } else { local_of[column_of[p]] })
            .collect();
        Gather {
            key: key.to_vec(),
            local_of,
            local_by_block,
            global,
            chunk: Vec::new(),
            width,
            rows: 0,
            sum: faer::Mat::zeros(width, width),
        }
    }

    fn add(&mut self, b: &Block<'_>, sqrt_w: f64, column_of: &[usize]) {
        let (k, width) = (b.residuals.len(), self.width);
        if (self.rows + k) * width > self.chunk.len() {
            self.flush();
            self.chunk.resize((CHUNK_ROWS.max(k)) * width, 0.0);
        }
        let rows = &mut self.chunk[self.rows * width..(self.rows + k) * width];
        for (i, row) in rows.chunks_exact_mut(width).enumerate() {
            if self.key.is_empty() {
                for (c, &p) in b.columns.iter().enumerate() {
                    let f = column_of[p];
                    if f != PINNED {
                        row[self.local_of[f]] = sqrt_w * b.jacobian[c * k + i];
                    }
                }
            } else {
                for (c, &l) in self.local_by_block.iter().enumerate() {
                    if l != PINNED {
                        row[l] = sqrt_w * b.jacobian[c * k + i];
                    }
                }
            }
            row[width - 1] = sqrt_w * b.residuals[i];
        }
        self.rows += k;
    }

    fn flush(&mut self) {
        if self.rows == 0 {
            return;
        }
        let used = &mut self.chunk[..self.rows * self.width];
        let rows = faer::MatRef::from_row_major_slice(used, self.rows, self.width);
        // The sum is symmetric: only its lower triangle is computed.
        use faer::linalg::matmul::triangular::{matmul, BlockStructure::*};
        matmul(
            self.sum.as_mut(),
            TriangularLower,
            faer::Accum::Add,
            rows.transpose(),
            Rectangular,
            rows,
            Rectangular,
            1.0,
            faer::Par::Seq,
        );
        // The full-width gather's blocks leave the columns they do not touch as they were.
        if self.key.is_empty() {
            used.fill(0.0);
        }
        self.rows = 0;
    }
}

impl Accumulator {
    fn new(dim: usize, free: &[usize]) -> Self {
        let mut column_of = vec![PINNED; dim];
        for (k, &i) in free.iter().enumerate() {
            column_of[i] = k;
        }
        Accumulator { column_of, free: free.len(), gathers: Vec::new(), last: 0 }
    }

    fn add(&mut self, b: &Block<'_>, sqrt_w: f64) {
        let found = match self.gathers.get(self.last) {
            Some(g) if g.key == b.columns => Some(self.last),
            _ => self.gathers.iter().position(|g| g.key == b.columns),
        };
        let at = match found {
            Some(at) => at,
            None if self.gathers.len() < MAX_GATHERS => {
                self.gathers.push(Gather::new(b.columns, &self.column_of, self.free));
                self.gathers.len() - 1
            }
            // The full-width gather takes every block beyond the cap.
            None => match self.gathers.iter().position(|g| g.key.is_empty()) {
                Some(at) => at,
                None => {
                    self.gathers.push(Gather::new(&[], &self.column_of, self.free));
                    self.gathers.len() - 1
                }
            },
        };
        self.last = at;
        self.gathers[at].add(b, sqrt_w, &self.column_of);
    }

    /// The lower triangle of `[J r]ᵀ[J r]` over every block added.
    fn finish(mut self) -> faer::Mat<f64> {
        let width = self.free + 1;
        let mut sum = faer::Mat::zeros(width, width);
        for g in &mut self.gathers {
            g.flush();
            for (a, &ga) in g.global.iter().enumerate() {
                for (b, &gb) in g.global.iter().enumerate().take(a + 1) {
                    sum[(ga.max(gb), ga.min(gb))] += g.sum[(a, b)];
                }
            }
        }
        sum
    }
}

/// `JᵀWJ` and `JᵀWr` out of the lower triangle of an accumulated `[J r]ᵀ[J r]`.
fn split(sum: &faer::Mat<f64>, evaluation: Evaluation) -> NormalEquations {
    let nf = sum.nrows() - 1;
    NormalEquations {
        jtj: DMatrix::from_fn(nf, nf, |a, b| sum[(a.max(b), a.min(b))]),
        gradient: DVector::from_fn(nf, |a, _| sum[(nf, a)]),
        evaluation,
    }
}

/// Builds the normal equations over the `free` parameters in one pass over the blocks,
/// each weighted by the IRLS weight of `loss` at its current residual.
pub fn normal_equations<P: Problem>(problem: &P, free: &[usize], loss: Loss) -> NormalEquations {
    let mut acc = Accumulator::new(problem.dim(), free);
    let mut evaluation = Evaluation::default();
    problem.visit(true, &mut |b| {
        let sqrt_w = evaluation.add(loss, &b);
        acc.add(&b, sqrt_w);
    });
    split(&acc.finish(), evaluation)
}

/// The normal equations of plain least squares (for the identifiability check, which asks
/// what the data determine whatever the weights) and those weighted by `loss` (where the
/// solver starts), in one pass: blocks at full weight go into one sum both share, only the
/// down-weighted ones into one sum each. Equal to [`normal_equations`] with `Loss::Squared`
/// and with `loss`, up to the order of summation.
pub fn plain_and_weighted_normal_equations<P: Problem>(
    problem: &P,
    free: &[usize],
    loss: Loss,
) -> (NormalEquations, NormalEquations) {
    let dim = problem.dim();
    let (mut shared, mut plain_only, mut weighted_only) =
        (Accumulator::new(dim, free), Accumulator::new(dim, free), Accumulator::new(dim, free));
    let (mut plain, mut weighted) = (Evaluation::default(), Evaluation::default());
    problem.visit(true, &mut |b| {
        plain.add(Loss::Squared, &b);
        let sqrt_w = weighted.add(loss, &b);
        if sqrt_w == 1.0 {
            shared.add(&b, 1.0);
        } else {
            plain_only.add(&b, 1.0);
            weighted_only.add(&b, sqrt_w);
        }
    });
    let shared = shared.finish();
    (split(&(&shared + plain_only.finish()), plain), split(&(&shared + weighted_only.finish()), weighted))
}

/// Minimises the problem in place; `pinned[i]` keeps parameter `i` fixed.
pub fn solve<P: Problem>(problem: &mut P, pinned: &[bool], opts: &Options) -> Report {
    let free: Vec<usize> = (0..pinned.len()).filter(|&i| !pinned[i]).collect();
    let start = normal_equations(problem, &free, opts.loss);
    solve_from(problem, pinned, opts, start)
}

/// [`solve`] from normal equations already built at the problem's current state (weighted
/// by `opts.loss`, over the parameters `pinned` leaves free), saving the solver's first
/// pass over the data.
pub fn solve_from<P: Problem>(
    problem: &mut P,
    pinned: &[bool],
    opts: &Options,
    start: NormalEquations,
) -> Report {
    let dim = problem.dim();
    assert_eq!(pinned.len(), dim, "pin mask length must equal the problem dimension");
    let m = problem.residual_count();
    let free: Vec<usize> = (0..dim).filter(|&i| !pinned[i]).collect();
    let nf = free.len();
    assert_eq!(start.jtj.nrows(), nf, "normal equations over the free parameters");

    let mut normal = start;
    let initial_cost = normal.evaluation.cost;
    let mut cost = initial_cost;
    let mut report = Report {
        iterations: 0,
        initial_cost,
        final_evaluation: normal.evaluation,
        termination: Termination::NothingFree,
        residual_count: m,
        free: free.clone(),
        covariance: None,
        residual_variance: 0.0,
        damping: opts.initial_damping,
        normal: normal.clone(),
    };
    if nf == 0 || m == 0 {
        finish(&mut report, &normal.jtj, m);
        return report;
    }

    let mut lambda = -1.0;
    let mut nu = 2.0;
    // The normal equations at the last accepted step, built with its cost.
    let mut accepted_normal = None;
    let mut termination = Termination::MaxIterations;
    let mut iterations = 0;
    let mut delta_full = DVector::zeros(dim);
    while iterations < opts.max_iterations {
        if let Some(n) = accepted_normal.take() {
            normal = n;
        }
        if cost <= opts.absolute_tolerance * m as f64 {
            termination = Termination::ExactFit;
            break;
        }
        let (jtj, g) = (&normal.jtj, &normal.gradient);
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
                Some(ch) => ch.solve(&(-g)),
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
            // The trial's cost comes with its normal equations: most steps are accepted, and
            // an accepted one then needs no second pass over the data for them.
            let trial = normal_equations(&candidate, &free, opts.loss);
            let new_cost = trial.evaluation.cost;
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
                accepted_normal = Some(trial);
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
    if let Some(n) = accepted_normal {
        normal = n;
    }
    report.iterations = iterations;
    report.damping = if lambda < 0.0 { opts.initial_damping } else { lambda };
    report.final_evaluation = normal.evaluation;
    report.termination = termination;
    finish(&mut report, &normal.jtj, m);
    report.normal = normal;
    report
}

/// Fills the covariance and residual variance from the final normal equations.
fn finish(report: &mut Report, jtj: &DMatrix<f64>, m: usize) {
    let nf = report.free.len();
    let dof = m.saturating_sub(nf);
    report.residual_variance = if dof > 0 { 2.0 * report.final_evaluation.cost / dof as f64 } else { 0.0 };
    if nf == 0 {
        return;
    }
    report.covariance = jtj.clone().cholesky().map(|ch| ch.inverse() * report.residual_variance);
}

/// The residuals and the dense `m × dim` Jacobian, assembled from the blocks. Only for a
/// handful of residuals (one prediction's pixels, the tests' finite-difference checks);
/// the solver never forms it.
pub fn dense_jacobian<P: Problem>(problem: &P) -> (DVector<f64>, DMatrix<f64>) {
    let (m, dim) = (problem.residual_count(), problem.dim());
    let (mut r, mut j) = (DVector::zeros(m), DMatrix::zeros(m, dim));
    let mut row = 0;
    problem.visit(true, &mut |b| {
        let k = b.residuals.len();
        r.rows_mut(row, k).copy_from_slice(b.residuals);
        for (c, &p) in b.columns.iter().enumerate() {
            j.view_mut((row, p), (k, 1)).copy_from_slice(&b.jacobian[c * k..(c + 1) * k]);
        }
        row += k;
    });
    assert_eq!(row, m, "blocks must cover residual_count residuals");
    (r, j)
}

/// Test support: every analytic Jacobian of the crate is checked against central
/// differences of `retract` through this one function (and the blocks without a Jacobian
/// against those with one).
#[cfg(test)]
pub(crate) fn assert_jacobian_matches_finite_differences<P: Problem>(
    p: &P,
    step: f64,
    tolerance: f64,
    name: &dyn Fn(usize) -> String,
) {
    let n = p.dim();
    let (r, j) = dense_jacobian(p);
    let r0 = residuals(p);
    assert!((&r - &r0).norm() <= 1e-9 * (1.0 + r.norm()), "blocks with and without the Jacobian disagree");
    for c in 0..n {
        let mut d = DVector::zeros(n);
        d[c] = step;
        let mut plus = p.clone();
        plus.retract(&d);
        let mut minus = p.clone();
        minus.retract(&(-d));
        let fd = (residuals(&plus) - residuals(&minus)) / (2.0 * step);
        let err = (&fd - j.column(c)).norm();
        assert!(err <= tolerance * (1.0 + fd.norm()), "{}: |finite difference − analytic| = {err}", name(c));
    }
}

/// Test support: the residual vector of a cost-only pass.
#[cfg(test)]
pub(crate) fn residuals<P: Problem>(p: &P) -> DVector<f64> {
    let mut r = Vec::with_capacity(p.residual_count());
    p.visit(false, &mut |b| r.extend_from_slice(b.residuals));
    DVector::from_vec(r)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Residuals far larger than the loss scale (an adaptation on pixels it cannot fit):
    /// the cost must be the sum of the blocks' ρ and the prior rows' squares, each summed on
    /// its own — subtracting the blocks' squared norm from the total, as the dense solver
    /// did, left only rounding error, went negative, read as an exact fit and let every step
    /// that "lowered" it through (RMS 9370 px → 6.6e15 px, `ExactFit`).
    #[test]
    fn the_robust_cost_of_huge_residuals_is_exact_and_positive() {
        #[derive(Clone)]
        struct Huge(Vec<f64>);
        impl Problem for Huge {
            fn dim(&self) -> usize {
                1
            }
            fn residual_count(&self) -> usize {
                self.0.len()
            }
            fn visit(&self, _: bool, visitor: &mut dyn FnMut(Block<'_>)) {
                // Pairs of observations, and the last two residuals a prior row each.
                let (obs, prior) = self.0.split_at(self.0.len() - 2);
                for pair in obs.chunks(2) {
                    visitor(Block { residuals: pair, columns: &[], jacobian: &[], robust: true });
                }
                for row in prior.chunks(1) {
                    visitor(Block { residuals: row, columns: &[], jacobian: &[], robust: false });
                }
            }
            fn retract(&mut self, _: &DVector<f64>) {}
        }
        let r: Vec<f64> = (0..2000).map(|i| 1e16 * (1.0 + ((i * 7919) % 997) as f64 / 997.0)).collect();
        let problem = Huge(r.clone());
        for loss in [Loss::Huber(1.0), Loss::Cauchy(1.0)] {
            let blocks: f64 = r[..1998].chunks(2).map(|p| loss.rho(p[0] * p[0] + p[1] * p[1])).sum();
            let expected = 0.5 * (blocks + r[1998] * r[1998] + r[1999] * r[1999]);
            let cost = normal_equations(&problem, &[0], loss).evaluation.cost;
            assert!(
                cost > 0.0 && ((cost - expected) / expected).abs() < 1e-12,
                "{loss:?}: {cost} vs {expected}"
            );
        }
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
        fn visit(&self, jacobian: bool, visitor: &mut dyn FnMut(Block<'_>)) {
            for (&x, &y) in self.x.iter().zip(&self.y) {
                let e = (self.p[1] * x).exp();
                let j = [e, self.p[0] * x * e, 1.0];
                let (columns, jacobian) =
                    if jacobian { (&[0, 1, 2][..], &j[..]) } else { (&[][..], &[][..]) };
                visitor(Block {
                    residuals: &[self.p[0] * e + self.p[2] - y],
                    columns,
                    jacobian,
                    robust: true,
                });
            }
        }
        fn retract(&mut self, d: &DVector<f64>) {
            for k in 0..3 {
                self.p[k] += d[k];
            }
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
        assert!(rep.final_evaluation.cost < 1e-20);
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
        let (r, j) = dense_jacobian(&p);
        let expected = (j.transpose() * &j).try_inverse().unwrap() * (r.norm_squared() / 37.0);
        assert!((cov - &expected).norm() < 1e-9 * expected.norm());
    }

    /// The identifiability check's plain normal equations and the solver's weighted ones
    /// from one pass equal those of two passes, with blocks down-weighted (the start is far
    /// from the data, and one point is an outlier) and blocks at full weight.
    #[test]
    fn one_pass_gives_the_plain_and_the_weighted_normal_equations() {
        let p = data([2.5, -1.3, 0.7], Some(7));
        let (loss, free) = (Loss::Huber(0.5), [0, 1, 2]);
        let (plain, weighted) = plain_and_weighted_normal_equations(&p, &free, loss);
        let close = |a: &DMatrix<f64>, b: &DMatrix<f64>| (a - b).norm() <= 1e-13 * b.norm();
        for (got, want) in [
            (&plain, normal_equations(&p, &free, Loss::Squared)),
            (&weighted, normal_equations(&p, &free, loss)),
        ] {
            assert!(close(&got.jtj, &want.jtj), "JᵀWJ {} vs {}", got.jtj, want.jtj);
            assert!((&got.gradient - &want.gradient).norm() <= 1e-13 * want.gradient.norm());
            let (g, w) = (got.evaluation, want.evaluation);
            assert!((g.cost - w.cost).abs() <= 1e-13 * w.cost && g.observations == w.observations);
        }
        let (below, above) =
            p.x.iter()
                .zip(&p.y)
                .partition::<Vec<_>, _>(|(&x, &y)| (p.p[0] * (p.p[1] * x).exp() + p.p[2] - y).abs() <= 0.5);
        assert!(!below.is_empty() && !above.is_empty(), "both kinds of block");
        assert!(!close(&plain.jtj, &weighted.jtj), "the weights must matter");
    }

    /// Fixed blocks over given columns (a linear problem: the Jacobian does not change).
    #[derive(Clone)]
    struct Fixed {
        dim: usize,
        blocks: Vec<(Vec<f64>, Vec<usize>, Vec<f64>)>,
    }

    impl Problem for Fixed {
        fn dim(&self) -> usize {
            self.dim
        }
        fn residual_count(&self) -> usize {
            self.blocks.iter().map(|b| b.0.len()).sum()
        }
        fn visit(&self, jacobian: bool, visitor: &mut dyn FnMut(Block<'_>)) {
            for (r, c, j) in &self.blocks {
                let (columns, jacobian) = if jacobian { (&c[..], &j[..]) } else { (&[][..], &[][..]) };
                visitor(Block { residuals: r, columns, jacobian, robust: true });
            }
        }
        fn retract(&mut self, _: &DVector<f64>) {}
    }

    #[test]
    fn normal_equations_gathered_by_columns_equal_the_dense_product() {
        // Blocks of 1–3 rows over scattered column sets: a few sets shared by many blocks
        // (one gather each), and beyond the cap of 64 sets one of their own each (the
        // full-width gather); some columns pinned, some listed in another order.
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let dim = 40;
        let shared: Vec<Vec<usize>> = (0..5).map(|k| (k..dim).step_by(5 + k).rev().collect()).collect();
        let blocks = (0..400)
            .map(|i| {
                let columns: Vec<usize> = if i % 3 == 0 {
                    (0..dim).filter(|_| rng.gen_bool(0.3)).collect()
                } else {
                    shared[i % shared.len()].clone()
                };
                let rows = 1 + i % 3;
                let jac = (0..rows * columns.len()).map(|_| rng.gen_range(-1.0..1.0)).collect();
                ((0..rows).map(|_| rng.gen_range(-1.0..1.0)).collect(), columns, jac)
            })
            .collect();
        let p = Fixed { dim, blocks };
        let free: Vec<usize> = (0..dim).filter(|i| i % 7 != 3).collect();
        let (r, j) = dense_jacobian(&p);
        let jf = j.select_columns(&free);
        let got = normal_equations(&p, &free, Loss::Squared);
        let want = jf.transpose() * &jf;
        assert!((&got.jtj - &want).norm() <= 1e-12 * want.norm(), "JᵀJ differs");
        let g = jf.transpose() * r;
        assert!((&got.gradient - &g).norm() <= 1e-12 * g.norm(), "Jᵀr differs");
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
