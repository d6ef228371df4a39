//! Circle Point Analysis (paper §III-A1, Algorithm 1) and the offset/gear fit (§III-A2).
//!
//! From a home pose and, per joint, at least two poses with that joint alone moved, each
//! joint's axis is the normal line through the centre of the circle its arc traces. The DH
//! parameters follow from consecutive axes (common normals; parallel axes get `D_i = 0`
//! with `x_{i+1}` through the next axis, intersecting axes get `x_{i+1} = z_i × z_{i+1}`),
//! every arc sample yields a joint-angle estimate, and `q = θ̂ + G·θ` is then fitted per joint
//! in closed form (the paper used BFGS; the problem is linear).

use crate::circle::{self, Circle, CircleError};
use crate::kinematics::{Chain, Joint, Pose};
use crate::samples::{Sample, Tag};
use crate::stats::median;
use nalgebra::{Matrix3, Vector3};

/// Settings of the analysis.
#[derive(Clone, Copy, Debug)]
pub struct CpaOptions {
    /// Consecutive axes closer than this angle (rad) are treated as parallel.
    pub parallel_tolerance: f64,
    /// A joint whose reading differs from home by less than this (motor rad) did not move.
    pub still_tolerance: f64,
    /// Also take Hayati's form for a link whose axes are closer to parallel than to
    /// perpendicular and whose plain-DH common normal lies far off ([`far_normal`]). Off in
    /// a first attempt; `pipeline::calibrate` tries it when the plain form cannot be
    /// identified.
    pub hayati_far_normals: bool,
}

impl Default for CpaOptions {
    fn default() -> Self {
        CpaOptions {
            parallel_tolerance: 10f64.to_radians(),
            still_tolerance: 1e-3,
            hayati_far_normals: false,
        }
    }
}

/// Why the analysis cannot run on the given data.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum CpaError {
    #[error("no `home` sample with a 3D point: CPA needs the home pose")]
    NoHome,
    #[error("`home` samples disagree: joint {joint} readings spread over {spread:.4} rad")]
    HomeDisagrees { joint: usize, spread: f64 },
    #[error("sample {sample} is tagged arc{arc} but joint {moved} is {delta:.4} rad away from home: only joint {arc} may move on its arc")]
    ArcMovesOtherJoint { sample: usize, arc: usize, moved: usize, delta: f64 },
    #[error("joint {joint}: CPA needs at least 2 arc poses away from home with a 3D point, found {found}")]
    TooFewArcPoses { joint: usize, found: usize },
    #[error("joint {joint}: its arc defines no circle: {source}")]
    Circle { joint: usize, source: CircleError },
    #[error("joints {joint} and {next} turn about the same line: their DH parameters are not separable")]
    CoincidentAxes { joint: usize, next: usize },
    #[error("the end-effector lies on the axis of joint {joint} (radius {radius:.3} mm): its offset and gear cannot be observed")]
    EndEffectorOnAxis { joint: usize, radius: f64 },
    /// Arc poses are those whose reading moved from home, so what did not change is the
    /// points: the end-effector on the joint's axis, or points not of this arc.
    #[error("joint {joint}: its arc's points do not turn about its axis although its readings change, so its gear ratio cannot be determined (the end-effector on the axis, or points not of this arc)")]
    GearUnidentifiable { joint: usize },
}

/// The result: an initial chain plus what the analysis measured.
#[derive(Clone, Debug)]
pub struct Cpa {
    pub chain: Chain,
    /// One circle per joint, normals oriented so that a growing reading turns positively.
    pub circles: Vec<Circle>,
    /// Home motor readings.
    pub home: Vec<f64>,
    /// `(sample index, joint, θ estimate)` for the home samples and every arc sample.
    pub angle_estimates: Vec<(usize, usize, f64)>,
}

/// Runs CPA on `samples` whose 3D points are `points[k]` (tracker or triangulated).
pub fn analyse(
    samples: &[Sample],
    points: &[Option<Vector3<f64>>],
    joints: usize,
    opts: &CpaOptions,
) -> Result<Cpa, CpaError> {
    let homes: Vec<usize> =
        (0..samples.len()).filter(|&k| samples[k].tag == Tag::Home && points[k].is_some()).collect();
    if homes.is_empty() {
        return Err(CpaError::NoHome);
    }
    let mut home = Vec::with_capacity(joints);
    for j in 0..joints {
        let values: Vec<f64> = homes.iter().map(|&k| samples[k].q[j]).collect();
        let (lo, hi) = values.iter().fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
        if hi - lo > opts.still_tolerance {
            return Err(CpaError::HomeDisagrees { joint: j + 1, spread: hi - lo });
        }
        home.push(values.iter().sum::<f64>() / values.len() as f64);
    }
    // Coordinate-wise median: one bad home detection must not move every circle.
    let p_home = Vector3::from_fn(|c, _| median(homes.iter().map(|&k| points[k].unwrap()[c]).collect()));

    let mut circles = Vec::with_capacity(joints);
    let mut arcs: Vec<Vec<usize>> = Vec::with_capacity(joints);
    for j in 0..joints {
        let mut arc = Vec::new();
        for (k, s) in samples.iter().enumerate() {
            if s.tag != Tag::Arc(j) || points[k].is_none() {
                continue;
            }
            if let Some(m) = (0..joints).find(|&m| m != j && (s.q[m] - home[m]).abs() > opts.still_tolerance)
            {
                return Err(CpaError::ArcMovesOtherJoint {
                    sample: k,
                    arc: j + 1,
                    moved: m + 1,
                    delta: s.q[m] - home[m],
                });
            }
            if (s.q[j] - home[j]).abs() > opts.still_tolerance {
                arc.push(k);
            }
        }
        if arc.len() < 2 {
            return Err(CpaError::TooFewArcPoses { joint: j + 1, found: arc.len() });
        }
        let pts: Vec<Vector3<f64>> =
            std::iter::once(p_home).chain(arc.iter().map(|&k| points[k].unwrap())).collect();
        let readings: Vec<f64> =
            std::iter::once(home[j]).chain(arc.iter().map(|&k| samples[k].q[j])).collect();
        let (mut c, inliers) =
            robust_circle(&pts, &readings).map_err(|source| CpaError::Circle { joint: j + 1, source })?;
        let arc: Vec<usize> = arc.iter().zip(&inliers[1..]).filter(|(_, &ok)| ok).map(|(&k, _)| k).collect();
        // Orient z so a growing reading turns the end-effector positively (G > 0).
        let turn: f64 = arc
            .iter()
            .map(|&k| {
                let s = (samples[k].q[j] - home[j]).signum();
                s * c.normal.dot(&(p_home - c.centre).cross(&(points[k].unwrap() - c.centre)))
            })
            .sum();
        if turn < 0.0 {
            c.normal = -c.normal;
        }
        circles.push(c);
        arcs.push(arc);
    }

    let axes: Vec<AxisLine> =
        circles.iter().map(|c| AxisLine { point: c.centre, direction: c.normal }).collect();
    let AxisGeometry { base, links, home_angles, tool } = dh_from_axes(&axes, &p_home, opts)?;

    let mut angle_estimates = Vec::new();
    let mut chain_joints = Vec::with_capacity(joints);
    for j in 0..joints {
        let c = &circles[j];
        let from = p_home - c.centre;
        let mut pairs: Vec<(f64, f64)> = vec![(home_angles[j], home[j])];
        for &k in &homes {
            angle_estimates.push((k, j, home_angles[j]));
        }
        for &k in &arcs[j] {
            let to = points[k].unwrap() - c.centre;
            let phi = c.normal.dot(&from.cross(&to)).atan2(from.dot(&to));
            let theta = home_angles[j] + phi;
            angle_estimates.push((k, j, theta));
            pairs.push((theta, samples[k].q[j]));
        }
        let (offset, gear) = fit_offset_gear(&pairs).ok_or(CpaError::GearUnidentifiable { joint: j + 1 })?;
        let [d, r, alpha, beta] = links[j];
        chain_joints.push(Joint { d, r, alpha, beta, offset, gear });
    }
    Ok(Cpa {
        chain: Chain {
            base,
            joints: chain_joints,
            tool,
            backlash: Vec::new(),
            compliance: Vec::new(),
            loads: None,
        },
        circles,
        home,
        angle_estimates,
    })
}

/// A joint's circle with gross outliers removed: fit, drop points farther from the circle
/// than 4 robust standard deviations (MAD), refit, until stable (at most 5 rounds). Point 0 (home) is always
/// kept. With enough poses the fit ties each point to its reading (robust on small, noisy
/// arcs); at the paper's minimum of home + 2 poses the free NIST fit is exact.
fn robust_circle(points: &[Vector3<f64>], readings: &[f64]) -> Result<(Circle, Vec<bool>), CircleError> {
    let mut keep = vec![true; points.len()];
    for round in 0.. {
        let (p, q): (Vec<Vector3<f64>>, Vec<f64>) =
            points.iter().zip(readings).zip(&keep).filter(|(_, &k)| k).map(|((p, q), _)| (*p, *q)).unzip();
        let circle = if p.len() >= 5 { circle::fit_arc(&p, &q)? } else { circle::fit(&p)? };
        if p.len() <= 5 {
            return Ok((circle, keep));
        }
        let dist: Vec<f64> = points.iter().map(|x| circle.distance(x)).collect();
        let sigma = 1.4826 * median(dist.iter().zip(&keep).filter(|(_, &k)| k).map(|(d, _)| *d).collect());
        let limit = (4.0 * sigma).max(1e-6);
        let next: Vec<bool> = dist.iter().enumerate().map(|(i, &d)| i == 0 || d <= limit).collect();
        // A few rounds suffice; the cap also ends a (rare) two-state oscillation.
        if next == keep || next.iter().filter(|&&k| k).count() < 5 || round == 4 {
            return Ok((circle, keep));
        }
        keep = next;
    }
    unreachable!("the loop returns")
}

/// Least-squares `q = offset + gear·θ` over `(θ, q)` pairs.
fn fit_offset_gear(pairs: &[(f64, f64)]) -> Option<(f64, f64)> {
    let n = pairs.len() as f64;
    let mt = pairs.iter().map(|p| p.0).sum::<f64>() / n;
    let mq = pairs.iter().map(|p| p.1).sum::<f64>() / n;
    let stt: f64 = pairs.iter().map(|p| (p.0 - mt).powi(2)).sum();
    let stq: f64 = pairs.iter().map(|p| (p.0 - mt) * (p.1 - mq)).sum();
    if stt < 1e-18 {
        return None;
    }
    let gear = stq / stt;
    Some((mq - gear * mt, gear))
}

/// Closest points of two non-parallel lines `p + s·u` and `q + t·v` (unit directions).
fn closest_points(
    p: &Vector3<f64>,
    u: &Vector3<f64>,
    q: &Vector3<f64>,
    v: &Vector3<f64>,
) -> (Vector3<f64>, Vector3<f64>) {
    let w0 = p - q;
    let b = u.dot(v);
    let (d, e) = (u.dot(&w0), v.dot(&w0));
    let denom = 1.0 - b * b;
    let s = (b * e - d) / denom;
    let t = (e - b * d) / denom;
    (p + u * s, q + v * t)
}

/// Whether plain DH would put link `i`'s frame far off for axes that are closer to parallel
/// than to perpendicular: the common normal's foot on axis `i` farther from that frame's
/// origin `o` than the end-effector at home is. That is the far normal of nearly parallel
/// axes, whose `D` the next joint's trades with: CPA through a short arc estimated a truly
/// parallel elbow of a random 6-joint arm 11–16° off (3 seeds of 20), beyond
/// [`CpaOptions::parallel_tolerance`], and plain DH then put `D` ≈ 370 mm, which the
/// refinement could not separate from the next joint's. Hayati's form is well conditioned
/// there, up to 45° (it fails as the axes turn perpendicular, as plain DH does as they turn
/// parallel); axes that meet near the arm keep plain DH, whose normal is where they meet.
/// Not the first choice: on the Nico arm's parallel upper arm through a 60 mm baseline, 10
/// poses per arc, Hayati's form there left the elbow's `D` and the upper arm's `r`
/// inseparable in 2 seeds of 20 that plain DH calibrated.
fn far_normal(axis: &AxisLine, next: &AxisLine, o: &Vector3<f64>, p_home: &Vector3<f64>) -> bool {
    let cos = axis.direction.dot(&next.direction).abs();
    if cos < std::f64::consts::FRAC_1_SQRT_2 {
        return false;
    }
    let (a, _) = closest_points(&axis.point, &axis.direction, &next.point, &next.direction);
    (a - o).dot(&axis.direction).abs() > (p_home - o).norm()
}

/// Signed angle from `a` to `b` about unit axis `n`.
fn angle_about(a: &Vector3<f64>, b: &Vector3<f64>, n: &Vector3<f64>) -> f64 {
    n.dot(&a.cross(b)).atan2(a.dot(b))
}

/// A joint axis as a line in the measurement frame: a point on it and its unit direction
/// (positive rotation by the right-hand rule). CPA gets it from a circle (centre, normal);
/// a URDF import from a joint's origin and axis at zero position.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AxisLine {
    pub point: Vector3<f64>,
    pub direction: Vector3<f64>,
}

/// A chain's DH/Hayati geometry from its axis lines at one configuration (`dh_from_axes`).
#[derive(Clone, Debug, PartialEq)]
pub struct AxisGeometry {
    /// Frame 1 in the measurement frame.
    pub base: Pose,
    /// Per joint `[D, r, α, β]`.
    pub links: Vec<[f64; 4]>,
    /// Each joint's DH angle θ at the configuration the axes were taken in.
    pub home_angles: Vec<f64>,
    /// The end-effector point in frame n+1.
    pub tool: Vector3<f64>,
}

/// Link parameters and frames from the axis lines at home: base pose, `(D, r, α, β)` per
/// joint, home angles and the end-effector point `p_home` in the last frame. Frame 1's origin is the
/// foot of the first common normal (or the first axis's point when the first two axes
/// are parallel) and `x_1` is the first link's x axis, so joint 1's home angle is zero (the
/// base gauge). Nearly parallel pairs use Hayati's form (D = 0, β free): `x_{i+1}` runs in
/// the plane normal to `z_i` from `O_i` to where that plane meets axis i+1.
pub fn dh_from_axes(
    axes: &[AxisLine],
    p_home: &Vector3<f64>,
    opts: &CpaOptions,
) -> Result<AxisGeometry, CpaError> {
    let n = axes.len();
    let sin_tol = opts.parallel_tolerance.sin();
    let z = |i: usize| axes[i].direction;
    // Frame i: origin and x axis (its z is the joint axis). Frame 1's origin comes first.
    let mut origins: Vec<Vector3<f64>> = Vec::with_capacity(n + 1);
    let mut xs: Vec<Vector3<f64>> = Vec::with_capacity(n + 1);
    let mut links: Vec<[f64; 4]> = Vec::with_capacity(n);
    // x_{i+1} of each link: the direction joint i's angle is measured to.
    let mut link_x: Vec<Vector3<f64>> = Vec::with_capacity(n);
    for i in 0..n {
        let zi = z(i);
        let start = |origins: &[Vector3<f64>], a: Vector3<f64>| if i == 0 { a } else { origins[i] };
        if i + 1 == n {
            // Last frame: x_{n+1} points at the end-effector; D = r = α = β = 0.
            let o = start(&origins, axes[0].point);
            let w = p_home - o;
            let perp = w - zi * zi.dot(&w);
            if perp.norm() < 1e-6 {
                return Err(CpaError::EndEffectorOnAxis { joint: i + 1, radius: perp.norm() });
            }
            let x = perp.normalize();
            if i == 0 {
                origins.push(o);
                xs.push(x);
            }
            links.push([0.0; 4]);
            link_x.push(x);
            origins.push(o);
            xs.push(x);
            continue;
        }
        let zn = z(i + 1);
        let cross = zi.cross(&zn);
        let far = opts.hayati_far_normals && i > 0 && far_normal(&axes[i], &axes[i + 1], &origins[i], p_home);
        if cross.norm() < sin_tol || far {
            let o = start(&origins, axes[0].point);
            let c = axes[i + 1].point;
            let b = c + zn * ((o - c).dot(&zi) / zn.dot(&zi));
            let gap = b - o;
            if gap.norm() < 1e-9 * (1.0 + o.norm()) {
                return Err(CpaError::CoincidentAxes { joint: i + 1, next: i + 2 });
            }
            let x = gap.normalize();
            let y = zi.cross(&x);
            // z_{i+1} = Rx(α)·Ry(β)·e_z = (sin β, −sin α cos β, cos α cos β) in (x, y, z_i).
            let beta = zn.dot(&x).clamp(-1.0, 1.0).asin();
            let alpha = (-zn.dot(&y)).atan2(zn.dot(&zi));
            let (sa, ca) = alpha.sin_cos();
            let (sb, cb) = beta.sin_cos();
            let frame_x = x * cb + y * (sa * sb) - zi * (ca * sb);
            if i == 0 {
                origins.push(o);
                xs.push(x);
            }
            links.push([0.0, gap.norm(), alpha, beta]);
            link_x.push(x);
            origins.push(b);
            xs.push(frame_x);
        } else {
            let (a, b) = closest_points(&axes[i].point, &zi, &axes[i + 1].point, &zn);
            let x = cross.normalize();
            if i == 0 {
                origins.push(a);
                xs.push(x);
            }
            let d = (a - origins[i]).dot(&zi);
            links.push([d, (b - a).dot(&x), angle_about(&zi, &zn, &x), 0.0]);
            link_x.push(x);
            origins.push(b);
            xs.push(x);
        }
    }
    let home_angles: Vec<f64> = (0..n).map(|i| angle_about(&xs[i], &link_x[i], &z(i))).collect();
    let z1 = z(0);
    let base =
        Pose { rotation: Matrix3::from_columns(&[xs[0], z1.cross(&xs[0]), z1]), translation: origins[0] };
    let w = p_home - origins[n];
    let zn = z(n - 1);
    let tool = Vector3::new(w.dot(&xs[n]), 0.0, w.dot(&zn));
    Ok(AxisGeometry { base, links, home_angles, tool })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Axes 1 and 2 meet at (0, 0, 50) (frame 2's origin); axis 3 is 15° off parallel to
    /// axis 2, beyond the parallel tolerance, with its closest approach to axis 2 at
    /// `closest_x` along it.
    fn link_2(closest_x: f64) -> [f64; 4] {
        let (s, c) = 15f64.to_radians().sin_cos();
        let line = |point: [f64; 3], direction: [f64; 3]| AxisLine {
            point: Vector3::from(point),
            direction: Vector3::from(direction).normalize(),
        };
        let axes = [
            line([0.0; 3], [0.0, 0.0, 1.0]),
            line([0.0, 0.0, 50.0], [1.0, 0.0, 0.0]),
            line([closest_x, 90.0, 50.0], [c, 0.0, s]),
        ];
        let p_home = Vector3::new(0.0, 150.0, 50.0 - closest_x * s / c);
        dh_from_axes(&axes, &p_home, &CpaOptions { hayati_far_normals: true, ..CpaOptions::default() })
            .expect("a valid geometry")
            .links[1]
    }

    #[test]
    fn nearly_parallel_axes_whose_normal_is_far_off_take_hayatis_form() {
        let [d, r, alpha, beta] = link_2(400.0);
        assert_eq!(d, 0.0, "Hayati's form has no D");
        // Axis 3 crosses the plane normal to axis 2 through frame 2's origin at
        // (0, 90, 50 − 400·tan 15°).
        let crossing = Vector3::new(0.0, 90.0, -400.0 * 15f64.to_radians().tan());
        assert!((r - crossing.norm()).abs() < 1e-9, "r {r}, expected {}", crossing.norm());
        let angle = (alpha.cos() * beta.cos()).acos().to_degrees();
        assert!((angle - 15.0).abs() < 1e-9, "the axes' angle {angle}°");
    }

    #[test]
    fn nearly_parallel_axes_whose_normal_is_near_keep_plain_dh() {
        let [d, r, alpha, beta] = link_2(20.0);
        assert!((d - 20.0).abs() < 1e-9, "D {d}: the normal's foot along axis 2");
        assert!((r.abs() - 90.0).abs() < 1e-9, "r {r}: the normal's length");
        assert_eq!(beta, 0.0);
        assert!((alpha.abs().to_degrees() - 15.0).abs() < 1e-9, "α {}°", alpha.to_degrees());
    }
}
