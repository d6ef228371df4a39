//! Identifiability: what the data cannot determine, found before solving from the rank of
//! the column-scaled Jacobian at the starting estimate, and named parameter by parameter.
//! The check works on the normal matrix `JᵀJ` (what the solver accumulates, n × n whatever
//! the data size): scaling `J`'s columns to unit norm is `D⁻¹·JᵀJ·D⁻¹` with `D` the square
//! root of its diagonal.

use nalgebra::{DMatrix, DVector, SymmetricEigen};

/// A direction of parameter space the data does not constrain.
#[derive(Clone, Debug, PartialEq)]
pub struct Unidentifiable {
    /// Parameters taking part in the null direction, largest share first.
    pub parameters: Vec<String>,
    pub reason: String,
}

/// Relative eigenvalue below which a direction counts as unobserved. Far above round-off
/// of well-posed problems (~1e-16) and far below any honest but weak direction.
const RANK_TOLERANCE: f64 = 1e-12;

/// Checks the free parameters `free` from their normal matrix `jtj` (`JᵀJ` in `free`
/// order); `names[i]` names parameter `i`.
pub fn check(jtj: &DMatrix<f64>, free: &[usize], names: &[String]) -> Result<(), Unidentifiable> {
    let norms: Vec<f64> = (0..free.len()).map(|k| jtj[(k, k)].max(0.0).sqrt()).collect();
    let scale = norms.iter().cloned().fold(0.0, f64::max);
    let dead: Vec<String> = free
        .iter()
        .zip(&norms)
        .filter(|(_, &n)| n <= 1e-12 * scale.max(1e-300))
        .map(|(&i, _)| names[i].clone())
        .collect();
    if !dead.is_empty() {
        return Err(Unidentifiable { parameters: dead, reason: "no residual depends on it".into() });
    }
    let normal = DMatrix::from_fn(free.len(), free.len(), |a, b| jtj[(a, b)] / (norms[a] * norms[b]));
    // Fast path: a Cholesky factor and a few inverse-iteration steps bound the smallest
    // eigenvalue; only a (nearly) singular matrix pays for the eigen-decomposition that
    // names the parameters involved. The trace (the dimension, as columns have unit norm)
    // stands in for the largest eigenvalue, to within that factor.
    let n = normal.nrows();
    if let Some(ch) = normal.clone().cholesky() {
        let mut v = DVector::from_element(n, 1.0 / (n as f64).sqrt());
        let mut growth = 0.0;
        for _ in 0..8 {
            let w = ch.solve(&v);
            growth = w.norm();
            v = w / growth;
        }
        if 1.0 / growth > RANK_TOLERANCE * n as f64 {
            return Ok(());
        }
    }
    let eig = SymmetricEigen::new(normal);
    let max = eig.eigenvalues.iter().cloned().fold(0.0, f64::max);
    let (k, &min) =
        eig.eigenvalues.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1)).expect("free parameters");
    if min > RANK_TOLERANCE * max {
        return Ok(());
    }
    let v = eig.eigenvectors.column(k);
    let mut shares: Vec<(usize, f64)> = (0..free.len()).map(|c| (c, v[c].abs())).collect();
    shares.sort_by(|a, b| b.1.total_cmp(&a.1));
    let parameters =
        shares.iter().take_while(|(_, s)| *s > 0.1).map(|(c, _)| names[free[*c]].clone()).collect();
    Err(Unidentifiable {
        parameters,
        reason: "the data moves them only together, so they cannot be separated (pin one, or add poses that move them differently)".into(),
    })
}
