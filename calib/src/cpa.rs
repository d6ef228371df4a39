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
use nalgebra::{Matrix3, Vector3};

/// Settings of the analysis.
#[derive(Clone, Copy, Debug)]
pub struct CpaOptions {
    /// Consecutive axes closer than this angle (rad) are treated as parallel.
    pub parallel_tolerance: f64,
    /// A joint whose reading differs from home by less than this (motor rad) did not move.
    pub still_tolerance: f64,
}

impl Default for CpaOptions {
    fn default() -> Self {
        CpaOptions { parallel_tolerance: 2f64.to_radians(), still_tolerance: 1e-3 }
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
    #[error("joint {joint}: the arc readings do not change, so its gear ratio cannot be determined")]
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
    let p_home = homes.iter().map(|&k| points[k].unwrap()).sum::<Vector3<f64>>() / homes.len() as f64;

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
        let mut c = circle::fit(&pts).map_err(|source| CpaError::Circle { joint: j + 1, source })?;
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

    let (base, links, home_angles, tool) = dh_from_axes(&circles, &p_home, opts)?;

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
        let (d, r, alpha) = links[j];
        chain_joints.push(Joint { d, r, alpha, offset, gear });
    }
    Ok(Cpa { chain: Chain { base, joints: chain_joints, tool }, circles, home, angle_estimates })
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

/// Signed angle from `a` to `b` about unit axis `n`.
fn angle_about(a: &Vector3<f64>, b: &Vector3<f64>, n: &Vector3<f64>) -> f64 {
    n.dot(&a.cross(b)).atan2(a.dot(b))
}

type Links = Vec<(f64, f64, f64)>;

/// DH frames from the axis lines at home: base pose, `(D, r, α)` per joint, home angles
/// and the end-effector point in the last frame. Frame 1's origin is the foot of the first
/// common normal, and `x_1 = x_2`, so joint 1's home angle is zero (the base gauge).
fn dh_from_axes(
    circles: &[Circle],
    p_home: &Vector3<f64>,
    opts: &CpaOptions,
) -> Result<(Pose, Links, Vec<f64>, Vector3<f64>), CpaError> {
    let n = circles.len();
    let sin_tol = opts.parallel_tolerance.sin();
    // Walk the chain: origin O_i and x_i of each frame, computing x_{i+1} from the next axis.
    let mut origins: Vec<Vector3<f64>> = Vec::with_capacity(n + 1);
    let mut xs: Vec<Vector3<f64>> = Vec::with_capacity(n + 1);
    let mut links: Links = Vec::with_capacity(n);
    let z = |i: usize| circles[i].normal;
    for i in 0..n {
        let zi = z(i);
        let (a, b, x_next) = if i + 1 < n {
            let zn = z(i + 1);
            let cross = zi.cross(&zn);
            if cross.norm() < sin_tol {
                // Parallel: D_i = 0, x_{i+1} runs from O_i straight across to axis i+1.
                let a = if i == 0 { circles[0].centre } else { origins[i] };
                let c = circles[i + 1].centre;
                let b = c + zn * zn.dot(&(a - c));
                let gap = b - a;
                if gap.norm() < 1e-9 * (1.0 + a.norm()) {
                    return Err(CpaError::CoincidentAxes { joint: i + 1, next: i + 2 });
                }
                (a, b, gap.normalize())
            } else {
                let (a, b) = closest_points(&circles[i].centre, &zi, &circles[i + 1].centre, &zn);
                (a, b, cross.normalize())
            }
        } else {
            // Last frame: x_{n+1} points at the end-effector.
            let a = if i == 0 { circles[0].centre } else { origins[i] };
            let w = p_home - a;
            let perp = w - zi * zi.dot(&w);
            if perp.norm() < 1e-6 {
                return Err(CpaError::EndEffectorOnAxis { joint: i + 1, radius: perp.norm() });
            }
            (a, a, perp.normalize())
        };
        if i == 0 {
            origins.push(a);
            xs.push(x_next);
        }
        let d = (a - origins[i]).dot(&zi);
        let r = (b - a).dot(&x_next);
        let alpha = if i + 1 < n { angle_about(&zi, &z(i + 1), &x_next) } else { 0.0 };
        links.push((d, r, alpha));
        origins.push(b);
        xs.push(x_next);
    }
    let home_angles: Vec<f64> = (0..n).map(|i| angle_about(&xs[i], &xs[i + 1], &z(i))).collect();
    let z1 = z(0);
    let base =
        Pose { rotation: Matrix3::from_columns(&[xs[0], z1.cross(&xs[0]), z1]), translation: origins[0] };
    let w = p_home - origins[n];
    let zn = z(n - 1);
    let tool = Vector3::new(w.dot(&xs[n]), 0.0, w.dot(&zn));
    Ok((base, links, home_angles, tool))
}
