//! Plane-to-image homographies by the normalised direct linear transform (Hartley 1997):
//! both point sets are translated to their centroid and scaled to mean distance √2 before
//! the SVD, which keeps the 9-column system well conditioned whatever the pixel and
//! millimetre magnitudes are.

use nalgebra::{DMatrix, Matrix3, Vector2};

/// Similarity that moves `points` to zero centroid and mean distance √2 from it.
/// `None` when every point coincides.
fn normalising_transform(points: &[Vector2<f64>]) -> Option<Matrix3<f64>> {
    let n = points.len() as f64;
    let centroid = points.iter().sum::<Vector2<f64>>() / n;
    let mean_dist = points.iter().map(|p| (p - centroid).norm()).sum::<f64>() / n;
    if mean_dist.is_nan() || mean_dist <= 0.0 {
        return None;
    }
    let s = std::f64::consts::SQRT_2 / mean_dist;
    Some(Matrix3::new(s, 0.0, -s * centroid.x, 0.0, s, -s * centroid.y, 0.0, 0.0, 1.0))
}

fn apply(t: &Matrix3<f64>, p: &Vector2<f64>) -> Vector2<f64> {
    let h = t * p.push(1.0);
    Vector2::new(h.x / h.z, h.y / h.z)
}

/// The homography `H` with `image ≃ H·(plane, 1)`, scaled to unit Frobenius norm.
///
/// Needs at least four correspondences, not all on one line: `None` otherwise (the null
/// space of the DLT system is then more than one-dimensional).
pub(crate) fn homography(plane: &[Vector2<f64>], image: &[Vector2<f64>]) -> Option<Matrix3<f64>> {
    assert_eq!(plane.len(), image.len(), "homography needs paired points");
    if plane.len() < 4 {
        return None;
    }
    let tp = normalising_transform(plane)?;
    let ti = normalising_transform(image)?;
    // At least 9 rows so the SVD yields the full 9×9 right singular basis.
    let rows = (2 * plane.len()).max(9);
    let mut a = DMatrix::zeros(rows, 9);
    for (k, (p, q)) in plane.iter().zip(image).enumerate() {
        let p = apply(&tp, p);
        let q = apply(&ti, q);
        let (x, y, u, v) = (p.x, p.y, q.x, q.y);
        let r = 2 * k;
        a.row_mut(r).copy_from_slice(&[-x, -y, -1.0, 0.0, 0.0, 0.0, u * x, u * y, u]);
        a.row_mut(r + 1).copy_from_slice(&[0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v]);
    }
    let svd = a.svd(false, true);
    let v_t = svd.v_t?;
    let mut order: Vec<usize> = (0..9).collect();
    order.sort_by(|&i, &j| svd.singular_values[i].total_cmp(&svd.singular_values[j]));
    // A second (near-)zero singular value means the points are collinear.
    if svd.singular_values[order[1]] <= 1e-9 * svd.singular_values[order[8]] {
        return None;
    }
    let h = v_t.row(order[0]);
    let hn = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
    let h = ti.try_inverse()? * hn * tp;
    Some(h / h.norm())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map(h: &Matrix3<f64>, p: &Vector2<f64>) -> Vector2<f64> {
        apply(h, p)
    }

    #[test]
    fn recovers_exact_homography() {
        let truth = Matrix3::new(510.0, 3.0, 320.0, -12.0, 498.0, 240.0, 0.0004, -0.0007, 1.0);
        let plane: Vec<Vector2<f64>> = (0..6)
            .flat_map(|i| (0..5).map(move |j| Vector2::new(i as f64 * 28.0, j as f64 * 28.0)))
            .collect();
        let image: Vec<Vector2<f64>> = plane.iter().map(|p| map(&truth, p)).collect();
        let h = homography(&plane, &image).unwrap();
        for (p, q) in plane.iter().zip(&image) {
            assert!((map(&h, p) - q).norm() < 1e-8, "{} vs {}", map(&h, p), q);
        }
        let scaled = truth / truth.norm();
        let sign = if h[(2, 2)] * scaled[(2, 2)] > 0.0 { 1.0 } else { -1.0 };
        assert!((h * sign - scaled).norm() < 1e-10);
    }

    #[test]
    fn four_points_suffice_and_collinear_points_are_refused() {
        let truth = Matrix3::new(2.0, 0.1, 5.0, 0.0, 1.5, -3.0, 0.001, 0.0, 1.0);
        let plane =
            [Vector2::new(0.0, 0.0), Vector2::new(1.0, 0.0), Vector2::new(0.0, 1.0), Vector2::new(1.0, 1.0)];
        let image: Vec<_> = plane.iter().map(|p| map(&truth, p)).collect();
        let h = homography(&plane, &image).unwrap();
        assert!((map(&h, &Vector2::new(0.5, 0.25)) - map(&truth, &Vector2::new(0.5, 0.25))).norm() < 1e-10);
        let line: Vec<_> = (0..6).map(|k| Vector2::new(k as f64, 2.0 * k as f64)).collect();
        let line_img: Vec<_> = line.iter().map(|p| map(&truth, p)).collect();
        assert!(homography(&line, &line_img).is_none());
        assert!(homography(&plane[..3], &image[..3]).is_none());
    }
}
