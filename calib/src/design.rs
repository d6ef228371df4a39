//! Which pose to measure next, and how well the model already predicts (issue 14, item 2).
//!
//! A calibration that takes whatever poses come needs many: random poses repeat what earlier
//! ones showed. With a model and its parameter covariance Σ, the pose worth measuring next is
//! the one whose pixels the model is least sure of: adding a pose with pixel Jacobian `J` and
//! detection noise σ multiplies the determinant of the information matrix by
//! `det(I + J Σ Jᵀ / σ²)`, so the greedy D-optimal choice is the candidate with the largest
//! `ln det(I + Σ_px / σ²)`, `Σ_px = J Σ Jᵀ` the covariance of its predicted pixels
//! (`uncertainty::predict`, per camera: the cameras' cross-covariance is left out, so the
//! gain of a pose both cameras see is over-counted alike for every candidate). The same
//! predicted pixel covariance over a set of poses spanning the workspace says how good the
//! model is without held-out data: [`workspace_sigma`].
//!
//! Candidates are the caller's (within its joint limits, e.g. from [`halton`]); a candidate
//! counts only where every camera is predicted to see the end-effector, as a sample that
//! triangulates needs.

use nalgebra::{DMatrix, Matrix2};

use crate::model::{Model, CAMERA_DIM};
use crate::refine::pixel_jacobian;
use crate::uncertainty::predict;

/// The first primes: the Halton sequence's bases, one per joint.
const PRIMES: [u32; 12] = [2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37];

/// `count` points of the Halton sequence scaled into `limits` (one `[low, high]` per joint),
/// from index `skip` on: spread evenly over the box, deterministic, and strictly inside it
/// (each coordinate's radical inverse lies in (0, 1)). At most 12 joints.
pub fn halton(limits: &[(f64, f64)], count: usize, skip: usize) -> Vec<Vec<f64>> {
    assert!(limits.len() <= PRIMES.len(), "at most {} joints", PRIMES.len());
    (skip + 1..=skip + count)
        .map(|k| {
            limits
                .iter()
                .zip(PRIMES)
                .map(|(&(lo, hi), base)| lo + (hi - lo) * radical_inverse(k as u64, u64::from(base)))
                .collect()
        })
        .collect()
}

/// The digits of `k` in `base` mirrored about the radix point.
fn radical_inverse(mut k: u64, base: u64) -> f64 {
    let (mut value, mut scale) = (0.0, 1.0 / base as f64);
    while k > 0 {
        value += (k % base) as f64 * scale;
        k /= base;
        scale /= base as f64;
    }
    value
}

/// The information a sample at readings `q` would add: `Σ_cameras ln det(I + Σ_px/σ²)`, or
/// `None` unless every camera is predicted to see it. 0 for a model without covariance.
pub fn gain(model: &Model, covariance: Option<&DMatrix<f64>>, q: &[f64], pixel_sigma: f64) -> Option<f64> {
    let p = predict(model, covariance, q);
    let seen: Option<Vec<Matrix2<f64>>> = p.pixels.iter().map(|px| px.map(|px| px.covariance)).collect();
    let s2 = pixel_sigma * pixel_sigma;
    Some(seen?.iter().map(|c| (Matrix2::identity() + c / s2).determinant().max(1.0).ln()).sum())
}

/// The candidate (index into `candidates`) worth measuring next: the largest [`gain`];
/// `None` when no candidate is seen by every camera.
pub fn next_pose(
    model: &Model,
    covariance: Option<&DMatrix<f64>>,
    candidates: &[Vec<f64>],
    pixel_sigma: f64,
) -> Option<usize> {
    candidates
        .iter()
        .enumerate()
        .filter_map(|(i, q)| Some((i, gain(model, covariance, q, pixel_sigma)?)))
        .fold(
            None,
            |best: Option<(usize, f64)>, c| if best.is_some_and(|b| b.1 >= c.1) { best } else { Some(c) },
        )
        .map(|b| b.0)
}

/// Updates `covariance` for a sample at readings `q` with detection noise `pixel_sigma`,
/// as the fit would to first order once the sample is in: `Σ ← Σ − Σ Jᵀ (σ²I + J Σ Jᵀ)⁻¹ J Σ`
/// with `J` the stacked pixel Jacobian over the whole model of the cameras that see it.
/// Between refits, so a run of proposals spreads out instead of repeating the pose the last
/// fit was least sure of. `false` (nothing changed) when no camera sees it.
pub fn add_pose(model: &Model, covariance: &mut DMatrix<f64>, q: &[f64], pixel_sigma: f64) -> bool {
    let Some(j) = seen_pixel_jacobian(model, q) else { return false };
    let sj = &*covariance * j.transpose();
    let Some(inverse) = innovation(&j, &sj, pixel_sigma).cholesky().map(|c| c.inverse()) else {
        return false;
    };
    *covariance -= &sj * inverse * sj.transpose();
    true
}

/// The candidate (index into `candidates`) whose sample would most shrink the model's 3D
/// uncertainty over `reference` poses (A-optimal: the largest drop of `Σ_ref tr Σ_point`),
/// `None` when no candidate is seen by every camera or there is no covariance.
///
/// Why beside [`next_pose`]: with the cameras' focal lengths only roughly known, most of a
/// first model's 3D error is depth that its pixels barely show, so the candidate whose own
/// pixels are least certain is not the one that teaches the most about where the arm is.
/// The drop is exact to first order: with `A = Σ_ref Jpᵀ Jp` over the chain's parameters,
/// adding a sample with pixel Jacobian `J` takes `tr(S⁻¹ J Σ A Σ Jᵀ)` from `tr(A Σ)`, with
/// `S = σ²I + J Σ Jᵀ`; `Σ A Σ` is formed once, so a candidate costs two products of a
/// few rows with Σ.
pub fn next_pose_for_points(
    model: &Model,
    covariance: Option<&DMatrix<f64>>,
    candidates: &[Vec<f64>],
    reference: &[Vec<f64>],
    pixel_sigma: f64,
) -> Option<usize> {
    let sigma = covariance?;
    let cdim = model.chain.dim();
    let mut a = DMatrix::zeros(cdim, cdim);
    let mut jp = vec![0.0; 3 * cdim];
    for q in reference {
        model.chain.kinematics().end_effector_jacobian(q, &mut jp);
        let j = DMatrix::from_column_slice(3, cdim, &jp);
        a += j.transpose() * j;
    }
    let chain_rows = sigma.rows(0, cdim);
    let g = chain_rows.transpose() * a * chain_rows;
    let mut best: Option<(usize, f64)> = None;
    for (i, q) in candidates.iter().enumerate() {
        // As [`next_pose`]: a sample that triangulates, seen by every camera.
        let Some(j) = seen_pixel_jacobian(model, q).filter(|j| j.nrows() == 2 * model.cameras.len()) else {
            continue;
        };
        let sj = sigma * j.transpose();
        let Some(s) = innovation(&j, &sj, pixel_sigma).cholesky() else { continue };
        let drop = (s.solve(&(&j * &g * j.transpose()))).trace();
        if best.is_none_or(|b| drop > b.1) {
            best = Some((i, drop));
        }
    }
    best.map(|b| b.0)
}

/// `σ²I + J Σ Jᵀ` from `J` and `Σ Jᵀ`: the covariance of a new sample's pixel residuals.
fn innovation(j: &DMatrix<f64>, sj: &DMatrix<f64>, pixel_sigma: f64) -> DMatrix<f64> {
    j * sj + DMatrix::identity(j.nrows(), j.nrows()) * (pixel_sigma * pixel_sigma)
}

/// The pixel Jacobian over the whole model at readings `q` of the cameras predicted to see
/// the end-effector, two rows each; `None` when none does.
fn seen_pixel_jacobian(model: &Model, q: &[f64]) -> Option<DMatrix<f64>> {
    let cdim = model.chain.dim();
    let mut jp = vec![0.0; 3 * cdim];
    let point = model.chain.kinematics().end_effector_jacobian(q, &mut jp);
    let jp = nalgebra::DMatrix::from_column_slice(3, cdim, &jp);
    let rows: Vec<DMatrix<f64>> = model
        .cameras
        .iter()
        .enumerate()
        .filter(|(_, cam)| cam.project(&point).is_some_and(|p| cam.in_image(&p)))
        .filter_map(|(k, cam)| {
            let pj = pixel_jacobian(cam, &model.centre_basis(k), &point)?;
            let mut j = DMatrix::zeros(2, model.dim());
            j.view_mut((0, 0), (2, cdim)).copy_from(&(pj.d_point * &jp));
            j.view_mut((0, model.camera_offset(k)), (2, CAMERA_DIM)).copy_from(&pj.d_camera);
            Some(j)
        })
        .collect();
    if rows.is_empty() {
        return None;
    }
    let mut j = DMatrix::zeros(2 * rows.len(), model.dim());
    for (i, r) in rows.iter().enumerate() {
        j.rows_mut(2 * i, 2).copy_from(r);
    }
    Some(j)
}

/// The model's own pixel uncertainty over the workspace: the RMS over `poses` seen by every
/// camera, and over the cameras, of `√(tr Σ_px / 2)` (px per axis), detection noise not
/// included. `None` when no pose is seen.
pub fn workspace_sigma(model: &Model, covariance: &DMatrix<f64>, poses: &[Vec<f64>]) -> Option<f64> {
    let (mut sum, mut n) = (0.0, 0usize);
    for q in poses {
        let p = predict(model, Some(covariance), q);
        let Some(seen) = p.pixels.iter().copied().collect::<Option<Vec<_>>>() else { continue };
        for px in seen {
            sum += px.covariance.trace() / 2.0;
            n += 1;
        }
    }
    (n > 0).then(|| (sum / n as f64).sqrt())
}

/// How far two models' predicted pixels lie apart over `poses`: the RMS per image axis (px)
/// over every pose and camera both see, so it compares with [`workspace_sigma`]. Between
/// two fits a few poses apart, a change larger than the older one's σ says that σ was too
/// sure of itself. `None` when no pose is in view of both.
pub fn workspace_change(a: &Model, b: &Model, poses: &[Vec<f64>]) -> Option<f64> {
    let (mut sum, mut n) = (0.0, 0usize);
    for q in poses {
        let (pa, pb) = (predict(a, None, q), predict(b, None, q));
        for (x, y) in pa.pixels.iter().zip(&pb.pixels) {
            if let (Some(x), Some(y)) = (x, y) {
                sum += (x.pixel - y.pixel).norm_squared() / 2.0;
                n += 1;
            }
        }
    }
    (n > 0).then(|| (sum / n as f64).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::refine::tests::fixture;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn halton_points_lie_strictly_inside_the_limits(
            box_ in prop::collection::vec((-4.0f64..4.0, 0.001f64..3.0), 1..=7),
            skip in 0usize..10_000,
        ) {
            let limits: Vec<(f64, f64)> = box_.iter().map(|&(lo, w)| (lo, lo + w)).collect();
            for p in halton(&limits, 50, skip) {
                prop_assert_eq!(p.len(), limits.len());
                for (x, (lo, hi)) in p.iter().zip(&limits) {
                    prop_assert!(lo < x && x < hi, "{} outside ({}, {})", x, lo, hi);
                }
            }
        }
    }

    #[test]
    fn halton_points_fill_the_box_evenly() {
        let p = halton(&[(0.0, 1.0), (-2.0, 2.0)], 1000, 0);
        // Every cell of a 10 × 10 grid holds 10 ± 4 points (a low-discrepancy sequence;
        // uniform random points would, nine times in ten, leave some cell with 3 or fewer or
        // 18 or more).
        let mut cells = [0usize; 100];
        for x in &p {
            cells[(x[0] * 10.0) as usize * 10 + ((x[1] + 2.0) / 4.0 * 10.0) as usize] += 1;
        }
        assert!(cells.iter().all(|&c| (6..=14).contains(&c)), "{cells:?}");
        assert_eq!(halton(&[(0.0, 1.0)], 3, 0), vec![vec![0.5], vec![0.25], vec![0.75]]);
    }

    /// The fixture's covariance: a diagonal over its parameters, larger on the first joint's
    /// offset, so poses where that joint's lever is long are the least certain.
    fn uncertain() -> (Model, DMatrix<f64>) {
        let m = fixture();
        let mut c = DMatrix::from_diagonal_element(m.dim(), m.dim(), 1e-8);
        let offset = crate::kinematics::Chain::joint_index(0, crate::kinematics::OFFSET);
        c[(offset, offset)] = 1e-4;
        (m, c)
    }

    #[test]
    fn the_next_pose_is_the_least_certain_one_seen_by_every_camera() {
        let (m, c) = uncertain();
        let candidates = halton(&[(-0.3, 0.9), (-0.8, 0.4), (-0.2, 1.2)], 200, 0);
        let best = next_pose(&m, Some(&c), &candidates, 0.5).expect("some candidate is seen");
        let g = |q: &Vec<f64>| gain(&m, Some(&c), q, 0.5);
        let top = g(&candidates[best]).unwrap();
        for q in &candidates {
            assert!(g(q).is_none_or(|x| x <= top));
        }
        // Its predicted pixels are more uncertain than the workspace's on average.
        let one = workspace_sigma(&m, &c, &candidates[best..=best]).unwrap();
        assert!(one > workspace_sigma(&m, &c, &candidates).unwrap());
        // No covariance, no information; a model four times as uncertain, more.
        assert_eq!(g(&candidates[best]).map(|_| gain(&m, None, &candidates[best], 0.5)), Some(Some(0.0)));
        assert!(gain(&m, Some(&(&c * 4.0)), &candidates[best], 0.5).unwrap() > top);
    }

    #[test]
    fn a_measured_pose_updates_the_covariance_as_the_information_form_does() {
        let (m, c) = uncertain();
        let q = [0.4, -0.3, 0.6];
        let mut updated = c.clone();
        assert!(add_pose(&m, &mut updated, &q, 0.5));
        // The pixel Jacobian by central differences of `retract`, independent of the analytic
        // one `add_pose` uses; then (Σ⁻¹ + Jᵀ J / σ²)⁻¹ directly.
        let rows: Vec<Vec<f64>> = (0..m.dim())
            .map(|i| {
                let h = 1e-6;
                let at = |t: f64| {
                    let mut d = vec![0.0; m.dim()];
                    d[i] = t;
                    let mut mm = m.clone();
                    mm.retract(&d);
                    mm.predict_pixels(&q)
                        .into_iter()
                        .flat_map(|p| {
                            let p = p.expect("seen");
                            [p.x, p.y]
                        })
                        .collect::<Vec<f64>>()
                };
                at(h).iter().zip(at(-h)).map(|(a, b)| (a - b) / (2.0 * h)).collect()
            })
            .collect();
        let j = DMatrix::from_fn(rows[0].len(), m.dim(), |r, col| rows[col][r]);
        let information = c.clone().try_inverse().unwrap() + j.transpose() * &j / 0.25;
        let expected = information.try_inverse().unwrap();
        let err = (&updated - &expected).amax() / expected.amax();
        assert!(err < 1e-5, "relative error {err:e}");
        // The measured pose's own gain collapses: its pixels are now known to about σ.
        let (g0, g1) = (gain(&m, Some(&c), &q, 0.5).unwrap(), gain(&m, Some(&updated), &q, 0.5).unwrap());
        assert!(g1 < 0.5 * g0, "{g0} → {g1}");
    }

    #[test]
    fn the_pose_for_points_is_the_one_whose_update_most_shrinks_the_3d_uncertainty() {
        let (m, c) = uncertain();
        let candidates = halton(&[(-0.3, 0.9), (-0.8, 0.4), (-0.2, 1.2)], 60, 0);
        let reference = halton(&[(-0.3, 0.9), (-0.8, 0.4), (-0.2, 1.2)], 30, 500);
        // By brute force, independent of the closed form: each candidate taken in by
        // `add_pose`, then the points' covariances by `predict`.
        let spread = |cov: &DMatrix<f64>| -> f64 {
            reference.iter().map(|q| predict(&m, Some(cov), q).point_covariance.trace()).sum()
        };
        let after: Vec<Option<f64>> = candidates
            .iter()
            .map(|q| {
                let seen = m.predict_pixels(q).iter().all(|p| p.is_some());
                let mut updated = c.clone();
                (seen && add_pose(&m, &mut updated, q, 0.5)).then(|| spread(&updated))
            })
            .collect();
        let best =
            next_pose_for_points(&m, Some(&c), &candidates, &reference, 0.5).expect("a candidate in view");
        let least = after.iter().flatten().fold(f64::INFINITY, |a, &b| a.min(b));
        assert!(after[best].is_some_and(|b| b <= least * (1.0 + 1e-9)), "{best}: {after:?}");
        assert!(least < spread(&c));
        // Not necessarily the pixels' choice: that one's update leaves at least as much.
        let by_pixels = next_pose(&m, Some(&c), &candidates, 0.5).unwrap();
        assert!(after[by_pixels].unwrap() >= least);
        assert_eq!(next_pose_for_points(&m, None, &candidates, &reference, 0.5), None);
    }

    #[test]
    fn the_change_between_models_is_the_rms_pixel_shift_per_axis() {
        let (m, _) = uncertain();
        let poses = halton(&[(-0.3, 0.9), (-0.8, 0.4), (-0.2, 1.2)], 50, 0);
        assert_eq!(workspace_change(&m, &m, &poses), Some(0.0));
        // Every principal point 3 px right and 4 px down: every pixel moves 5 px, √(25/2) per
        // axis, whichever model is the earlier.
        let mut shifted = m.clone();
        for c in &mut shifted.cameras {
            c.intrinsics.cx += 3.0;
            c.intrinsics.cy += 4.0;
        }
        for change in [workspace_change(&m, &shifted, &poses), workspace_change(&shifted, &m, &poses)] {
            let change = change.expect("poses in view");
            assert!((change - 12.5f64.sqrt()).abs() < 1e-9, "{change}");
        }
        let mut away = m.clone();
        away.chain.base.translation.z = -10_000.0;
        assert_eq!(workspace_change(&m, &away, &poses), None, "no pose in view of both");
    }

    #[test]
    fn nothing_is_proposed_where_no_camera_sees() {
        let (mut m, c) = uncertain();
        // The base 10 m behind the cameras: no candidate in view.
        m.chain.base.translation.z = -10_000.0;
        let candidates = halton(&[(-0.3, 0.9), (-0.8, 0.4), (-0.2, 1.2)], 50, 0);
        assert_eq!(next_pose(&m, Some(&c), &candidates, 0.5), None);
        assert_eq!(next_pose_for_points(&m, Some(&c), &candidates, &candidates, 0.5), None);
        assert_eq!(workspace_sigma(&m, &c, &candidates), None);
    }
}
