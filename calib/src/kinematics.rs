//! Serial chain of revolute joints in Denavit-Hartenberg form (paper §II-A), with the paper's
//! encoder model: motor reading `q = θ̂ + G·θ` (eq. 2), so the DH angle is `θ = (q − θ̂)/G`.
//!
//! `T_i = Rz(θ_i)·Tz(D_i)·Tx(r_i)·Rx(α_i)·Ry(β_i)` maps frame *i* to frame *i+1*; joint *i*
//! turns about `z_i`. `β` is Hayati's parameter: plain DH (β = 0) is singular for (nearly)
//! parallel consecutive axes, where the common normal runs off to infinity and `D_i`, `D_{i+1}`
//! trade against each other. For such pairs `D_i` is pinned to 0 and `β_i` is free, which
//! describes any nearly parallel next axis with small, well-conditioned numbers; elsewhere
//! `β_i` is pinned to 0 and the model is the paper's DH. The base pose `M_0` maps frame 1 into the measurement (world) frame and the
//! end-effector is the point `tool` in frame *n+1*: `E = M_0·T_1⋯T_n·tool` (eq. 1).
//!
//! Backlash (optional, `Chain::backlash`): the encoder sits on the motor side, and between
//! motor and link is a deadband of width `b_i` (link radians). Driven into a pose, the link
//! lags its reading by half the deadband on the side it came from:
//! `θ_i = (q_i − θ̂_i)/G_i − s_i·sign(G_i)·b_i/2`, where `s_i` ([`Approach`]) is the sign of
//! the reading's last motion before the pose (+1 rising, −1 falling, 0 unknown: the
//! deadband's middle, the geometric model's angle). A chain without backlash is the
//! paper's model exactly.
//!
//! Compliance (optional, `Chain::compliance` with `Chain::loads`): each joint bends by
//! `c_i·τ_i`, `τ_i` the gravity torque about its axis from point masses at the link centres
//! and the tool point (elasto-geometric calibration). The torque is taken at the unbent
//! pose: the bend's own effect on it is smaller by the bend, a few 1e-3. An estimator holds
//! the torques as data computed from the model it starts from (`JointState::torque`), so
//! its Jacobian is exact for them; a prediction computes them from the chain it predicts
//! with ([`Chain::gravity_torques`]).
//!
//! Tangent-space parameter layout used by every estimator (`Chain::dim`):
//! `[ω_base (3, local), v_base (3, local)] ++ per joint [D, r, α, β, θ̂, G] ++ tool [x, y, z]`,
//! then, only when the chain models backlash, one deadband `b` per joint, and only when it
//! models compliance, one compliance `c` per joint.

use nalgebra::{Matrix3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};

/// One revolute joint: DH geometry and encoder model.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Joint {
    /// Distance along `z_i` between `x_i` and `x_{i+1}` (mm).
    pub d: f64,
    /// Joint radius along `x_{i+1}` (mm).
    pub r: f64,
    /// Angle from `z_i` to `z_{i+1}` about `x_{i+1}` (rad).
    pub alpha: f64,
    /// Hayati's rotation about the new y axis (rad); 0 in plain DH.
    #[serde(default)]
    pub beta: f64,
    /// Encoder offset θ̂ (rad, in motor units).
    pub offset: f64,
    /// Gear ratio G (motor radians per joint radian).
    pub gear: f64,
}

impl Joint {
    /// DH angle for a motor reading.
    pub fn angle(&self, q: f64) -> f64 {
        (q - self.offset) / self.gear
    }

    /// Motor reading for a DH angle (eq. 2).
    pub fn reading(&self, theta: f64) -> f64 {
        self.offset + self.gear * theta
    }
}

/// A rigid transform `X_world = R·X_local + t`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub rotation: Matrix3<f64>,
    pub translation: Vector3<f64>,
}

impl Pose {
    pub fn identity() -> Self {
        Pose { rotation: Matrix3::identity(), translation: Vector3::zeros() }
    }

    pub fn transform(&self, x: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * x + self.translation
    }

    pub fn compose(&self, other: &Pose) -> Pose {
        Pose {
            rotation: self.rotation * other.rotation,
            translation: self.rotation * other.translation + self.translation,
        }
    }

    /// The link transform `Rz(θ)·Tz(d)·Tx(r)·Rx(α)·Ry(β)`.
    pub fn link(theta: f64, joint: &Joint) -> Pose {
        Link::new(joint).after(&Pose::identity(), theta.sin_cos())
    }
}

/// A link's constant part: the sines and cosines of α and β and the lengths. The
/// estimators evaluate the chain at every sample in every pass, and computing these once per
/// pass instead of once per sample leaves one `sin_cos` per joint and sample (the joint
/// angle's).
#[derive(Clone, Copy, Debug)]
struct Link {
    sa: f64,
    ca: f64,
    /// Sine and cosine of β, `None` in plain DH (β = 0).
    beta: Option<(f64, f64)>,
    d: f64,
    r: f64,
}

impl Link {
    fn new(joint: &Joint) -> Self {
        let (sa, ca) = joint.alpha.sin_cos();
        let beta = (joint.beta != 0.0).then(|| joint.beta.sin_cos());
        Link { sa, ca, beta, d: joint.d, r: joint.r }
    }

    /// `a · T(θ)`, rotating `a`'s columns by each elementary rotation in turn instead of
    /// multiplying full 3 × 3 matrices: half the multiplications, in the estimators'
    /// innermost loop.
    fn after(&self, a: &Pose, (st, ct): (f64, f64)) -> Pose {
        let column = |k: usize| a.rotation.column(k).into_owned();
        let (a0, a1, z) = (column(0), column(1), column(2));
        // Rz(θ): x and y turn about z.
        let x = a0 * ct + a1 * st;
        let y = a1 * ct - a0 * st;
        let translation = a.translation + x * self.r + z * self.d;
        // Rx(α): y and z turn about the new x.
        let (y, z) = (y * self.ca + z * self.sa, z * self.ca - y * self.sa);
        // Ry(β): z and x turn about the new y.
        let (x, z) = match self.beta {
            None => (x, z),
            Some((sb, cb)) => (x * cb - z * sb, x * sb + z * cb),
        };
        Pose { rotation: Matrix3::from_columns(&[x, y, z]), translation }
    }
}

/// Sine and cosine of a joint angle, the estimators' one transcendental per joint and sample,
/// from the `libm` crate (a Rust port of musl's) instead of the system's: glibc picks an
/// AVX/FMA `sincos` at run time, and every call from this baseline-x86-64 code paid an
/// SSE/AVX transition on its way in and out — three quarters of its profile samples sat on
/// its first VEX instruction, and sin/cos were 40 % of a large calibration.
fn sin_cos(theta: f64) -> (f64, f64) {
    libm::sincos(theta)
}

/// Joint `i`'s side in `approach` (0 where it is not given).
fn side(approach: &Approach, i: usize) -> i8 {
    approach.get(i).copied().unwrap_or(0)
}

/// `exp` of a rotation vector.
pub fn so3_exp(w: &Vector3<f64>) -> Matrix3<f64> {
    Rotation3::new(*w).into_inner()
}

/// Number of tangent parameters of the base pose.
pub const BASE_DIM: usize = 6;
/// Number of parameters per joint.
pub const JOINT_DIM: usize = 6;
/// Offsets of a joint's parameters inside its block.
pub const D: usize = 0;
pub const R: usize = 1;
pub const ALPHA: usize = 2;
pub const BETA: usize = 3;
pub const OFFSET: usize = 4;
pub const GEAR: usize = 5;

/// On which side of its backlash each joint was driven into a pose: per joint the sign of
/// its reading's last motion before the pose, +1 rising, −1 falling, 0 not known. An empty
/// slice is "not known" for every joint.
pub type Approach = [i8];

/// What moves a link besides its reading, per joint: the side it was driven into the pose
/// from (backlash) and the gravity torque about its axis there (N·m, compliance). An empty
/// slice is "none" for every joint.
#[derive(Clone, Copy, Debug, Default)]
pub struct JointState<'a> {
    pub approach: &'a Approach,
    pub torque: &'a [f64],
}

/// Standard gravity (m/s²), the weight of a kilogram in newtons.
pub const STANDARD_GRAVITY: f64 = 9.80665;

/// The gravity loads a chain that models compliance bends under: point masses at the link
/// centres (the midpoint of a link's two frame origins; the last link's runs from its joint
/// to the tool point) and at the tool point, pulled along `down`. They are the arm's known
/// masses (a URDF's, a datasheet's), not estimated: the data see only each compliance
/// times its torque.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Loads {
    /// Mass of the link each joint moves (kg), one per joint.
    pub link_masses: Vec<f64>,
    /// Mass at the tool point (kg): a gripped tool's.
    pub tool_mass: f64,
    /// The direction gravity pulls in, in the world (measurement) frame; unit length.
    pub down: Vector3<f64>,
}

/// Why [`Loads`] cannot be a chain's: the field at fault (`link_masses[2]`, `down`) and the
/// reason, which each caller words for its own input (a model file's `loads.` keys, the
/// CLI's flags).
#[derive(Clone, Debug, PartialEq)]
pub struct LoadsFault {
    pub field: String,
    pub reason: String,
}

impl Loads {
    /// Whether these can be the loads of a `joints`-joint chain: one finite, non-negative
    /// mass per joint, a finite non-negative tool mass and a unit `down`. The one check under
    /// every way loads enter (a model file, `calibrate`'s and `adapt`'s options).
    pub fn check(&self, joints: usize) -> Result<(), LoadsFault> {
        let fault = |field: String, reason: &str| Err(LoadsFault { field, reason: reason.into() });
        let n = self.link_masses.len();
        if n != joints {
            return fault("link_masses".into(), &format!("{n} masses for {joints} joints"));
        }
        let mass = |m: f64| m.is_finite() && m >= 0.0;
        if let Some(k) = self.link_masses.iter().position(|&m| !mass(m)) {
            return fault(format!("link_masses[{k}]"), "must be a finite mass ≥ 0 (kg)");
        }
        if !mass(self.tool_mass) {
            return fault("tool_mass".into(), "must be a finite mass ≥ 0 (kg)");
        }
        if !self.down.iter().all(|v| v.is_finite()) || (self.down.norm() - 1.0).abs() > 1e-6 {
            return fault("down".into(), "must be a unit vector");
        }
        Ok(())
    }
}

/// Kinematic chain: base pose, joints, end-effector point.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Chain {
    pub base: Pose,
    pub joints: Vec<Joint>,
    pub tool: Vector3<f64>,
    /// Per joint its backlash deadband `b` (link radians, see the module doc); empty when the
    /// chain does not model backlash (the paper's model, and the default), so the parameter
    /// vector has these entries only where they are estimated.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub backlash: Vec<f64>,
    /// Per joint its compliance `c` (link rad per N·m, see the module doc); empty when the
    /// chain does not model compliance. Needs `loads`.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub compliance: Vec<f64>,
    /// The masses the compliance bends under; `None` without compliance.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub loads: Option<Loads>,
}

/// World-frame geometry of every joint at one configuration, for Jacobians and for callers
/// that need the axes (link lengths, CPA checks).
#[derive(Clone, Debug)]
pub struct ChainFrames {
    /// Frame *i* (before joint *i*'s rotation) for i = 1..=n, then frame n+1.
    pub frames: Vec<Pose>,
    /// DH angles θ_i.
    pub angles: Vec<f64>,
    /// End-effector in the world frame.
    pub end_effector: Vector3<f64>,
}

impl Chain {
    pub fn joint_count(&self) -> usize {
        self.joints.len()
    }

    /// Tangent dimension of the chain's parameter vector.
    pub fn dim(&self) -> usize {
        BASE_DIM + JOINT_DIM * self.joints.len() + 3 + self.backlash.len() + self.compliance.len()
    }

    /// Index of joint `i`'s (0-based) backlash deadband; only for a chain that models it.
    pub fn backlash_index(&self, i: usize) -> usize {
        debug_assert!(i < self.backlash.len(), "joint {i} has no backlash parameter");
        BASE_DIM + JOINT_DIM * self.joints.len() + 3 + i
    }

    /// Index of joint `i`'s (0-based) compliance; only for a chain that models it.
    pub fn compliance_index(&self, i: usize) -> usize {
        debug_assert!(i < self.compliance.len(), "joint {i} has no compliance parameter");
        BASE_DIM + JOINT_DIM * self.joints.len() + 3 + self.backlash.len() + i
    }

    /// Joint `i`'s angle at reading `q` in `state` (see the module doc).
    fn angle(&self, i: usize, q: f64, state: JointState<'_>) -> f64 {
        let joint = &self.joints[i];
        joint.angle(q) - self.backlash_lag(i, side(state.approach, i)) + self.bend(i, state.torque)
    }

    /// How far joint `i` bends under `torque`: `c·τ` (0 without compliance or torque).
    fn bend(&self, i: usize, torque: &[f64]) -> f64 {
        match (self.compliance.get(i), torque.get(i)) {
            (Some(c), Some(t)) => c * t,
            _ => 0.0,
        }
    }

    /// Gravity torque about each joint's axis (N·m) under [`Chain::loads`] at readings `q`
    /// reached from `approach`, the pose taken unbent (module doc). Empty for a chain that
    /// models no compliance.
    pub fn gravity_torques(&self, q: &[f64], approach: &Approach) -> Vec<f64> {
        let Some(loads) = self.loads.as_ref().filter(|_| !self.compliance.is_empty()) else {
            return Vec::new();
        };
        assert_eq!(loads.link_masses.len(), self.joints.len(), "one link mass per joint");
        let mut k = self.kinematics();
        let tool = k.forward(q, JointState { approach, torque: &[] });
        let weight = loads.down * STANDARD_GRAVITY;
        // From the tip inwards: the mass beyond joint j and its first moment (kg, kg·mm), so
        // that the moment about joint j's origin o is (Σ m·c − M·o) × g.
        let (mut mass, mut moment, mut outer) = (loads.tool_mass, tool * loads.tool_mass, tool);
        let mut torques = vec![0.0; self.joints.len()];
        for (j, frame) in k.frames[..self.joints.len()].iter().enumerate().rev() {
            let m = loads.link_masses[j];
            mass += m;
            moment += (frame.translation + outer) * (m / 2.0);
            outer = frame.translation;
            let lever_m = (moment - frame.translation * mass) * 1e-3;
            torques[j] = frame.rotation.column(2).dot(&lever_m.cross(&weight));
        }
        torques
    }

    /// How far joint `i`'s link lags the angle its reading says, approached from side `s`:
    /// `s·sign(G)·b/2` (0 without backlash or side).
    fn backlash_lag(&self, i: usize, s: i8) -> f64 {
        match self.backlash.get(i) {
            Some(b) if s != 0 => f64::from(s) * self.joints[i].gear.signum() * b / 2.0,
            _ => 0.0,
        }
    }

    /// Index of joint `i`'s (0-based) parameter `k` (one of `D, R, ALPHA, BETA, OFFSET, GEAR`).
    pub fn joint_index(i: usize, k: usize) -> usize {
        BASE_DIM + JOINT_DIM * i + k
    }

    /// Index of the tool's coordinate `k` (0 = x, 1 = y, 2 = z).
    pub fn tool_index(&self, k: usize) -> usize {
        BASE_DIM + JOINT_DIM * self.joints.len() + k
    }

    /// Human-readable name of parameter `i`, 1-based joints as in the paper.
    pub fn parameter_name(&self, i: usize) -> String {
        const BASE: [&str; 6] = ["base.rx", "base.ry", "base.rz", "base.tx", "base.ty", "base.tz"];
        const JOINT: [&str; JOINT_DIM] = ["d", "r", "alpha", "beta", "offset", "gear"];
        if i < BASE_DIM {
            return BASE[i].to_string();
        }
        let j = i - BASE_DIM;
        if j < JOINT_DIM * self.joints.len() {
            return format!("joint{}.{}", j / JOINT_DIM + 1, JOINT[j % JOINT_DIM]);
        }
        match j - JOINT_DIM * self.joints.len() {
            t @ 0..3 => format!("tool.{}", ["x", "y", "z"][t]),
            t if t - 3 < self.backlash.len() => format!("joint{}.backlash", t - 3 + 1),
            t => format!("joint{}.compliance", t - 3 - self.backlash.len() + 1),
        }
    }

    /// Frames of the chain at motor readings `q`.
    pub fn frames(&self, q: &[f64]) -> ChainFrames {
        let mut k = self.kinematics();
        let end_effector = k.forward(q, JointState::default());
        ChainFrames {
            frames: k.frames,
            angles: k.angles.iter().map(|(theta, _)| *theta).collect(),
            end_effector,
        }
    }

    /// End-effector position in the world frame (eq. 1), for one evaluation; a pass over
    /// many readings goes through [`Chain::kinematics`].
    pub fn end_effector(&self, q: &[f64]) -> Vector3<f64> {
        let torque = self.gravity_torques(q, &[]);
        self.end_effector_through(
            self.joints.iter().map(Link::new),
            q,
            JointState { approach: &[], torque: &torque },
        )
    }

    /// `M_0·T_1⋯T_n·tool` with the given links (one per joint), composed without keeping the
    /// intermediate frames.
    fn end_effector_through(
        &self,
        links: impl Iterator<Item = Link>,
        q: &[f64],
        state: JointState<'_>,
    ) -> Vector3<f64> {
        assert_eq!(q.len(), self.joints.len(), "one motor reading per joint");
        let a = links
            .zip(q)
            .enumerate()
            .fold(self.base, |a, (i, (link, &qi))| link.after(&a, sin_cos(self.angle(i, qi, state))));
        a.transform(&self.tool)
    }

    /// The chain prepared for evaluation at many readings.
    pub fn kinematics(&self) -> Kinematics<'_> {
        let n = self.joints.len();
        Kinematics {
            chain: self,
            links: self.joints.iter().map(Link::new).collect(),
            frames: Vec::with_capacity(n + 1),
            angles: Vec::with_capacity(n),
        }
    }

    /// Applies a tangent step: the base multiplicatively in its local frame, the rest additively.
    pub fn retract(&mut self, delta: &[f64]) {
        assert_eq!(delta.len(), self.dim());
        let w = Vector3::new(delta[0], delta[1], delta[2]);
        let v = Vector3::new(delta[3], delta[4], delta[5]);
        self.base.translation += self.base.rotation * v;
        self.base.rotation *= so3_exp(&w);
        for (i, joint) in self.joints.iter_mut().enumerate() {
            let b = BASE_DIM + JOINT_DIM * i;
            joint.d += delta[b + D];
            joint.r += delta[b + R];
            joint.alpha += delta[b + ALPHA];
            joint.beta += delta[b + BETA];
            joint.offset += delta[b + OFFSET];
            joint.gear += delta[b + GEAR];
        }
        let t = BASE_DIM + JOINT_DIM * self.joints.len();
        self.tool += Vector3::new(delta[t], delta[t + 1], delta[t + 2]);
        for (b, d) in self.backlash.iter_mut().zip(&delta[t + 3..]) {
            *b += d;
        }
        for (c, d) in self.compliance.iter_mut().zip(&delta[t + 3 + self.backlash.len()..]) {
            *c += d;
        }
    }

    /// Whether joint `i` and the next have (nearly) parallel axes, so that the link uses
    /// Hayati's `β` instead of `D`.
    pub fn is_parallel_link(&self, i: usize, parallel_tolerance: f64) -> bool {
        let j = &self.joints[i];
        i + 1 < self.joints.len() && (j.beta != 0.0 || j.alpha.sin().abs() < parallel_tolerance.sin())
    }

    /// The structural gauge pins (see `docs/architecture.md`): parameters no data can fix.
    /// `parallel_tolerance` (rad) decides when consecutive axes count as parallel.
    pub fn gauge_pins(&self, parallel_tolerance: f64) -> Vec<bool> {
        let n = self.joints.len();
        let mut pinned = vec![false; self.dim()];
        pinned[2] = true; // base rotation about z_1 ≡ offset of joint 1
        pinned[5] = true; // base translation along z_1 ≡ D of joint 1
        for i in 0..n.saturating_sub(1) {
            let k = if self.is_parallel_link(i, parallel_tolerance) { D } else { BETA };
            pinned[Self::joint_index(i, k)] = true;
        }
        if n > 0 {
            for k in [D, R, ALPHA, BETA] {
                pinned[Self::joint_index(n - 1, k)] = true;
            }
        }
        pinned[self.tool_index(1)] = true;
        pinned
    }
}

/// A chain prepared for evaluation at many readings (an estimator's pass over its samples):
/// the links' constant trig is computed once, and the Jacobian's per-joint scratch is kept,
/// so a sample costs one `sin_cos` per joint and no allocation.
pub struct Kinematics<'a> {
    chain: &'a Chain,
    links: Vec<Link>,
    /// At the readings last given to `forward`: frame *i* (before joint *i*'s rotation) for
    /// i = 1..=n, then frame n+1.
    frames: Vec<Pose>,
    /// At the same readings, per joint: θ and its (sine, cosine).
    angles: Vec<(f64, (f64, f64))>,
}

impl Kinematics<'_> {
    /// End-effector position in the world frame (eq. 1).
    pub fn end_effector(&self, q: &[f64]) -> Vector3<f64> {
        self.end_effector_approached(q, &[])
    }

    /// End-effector position at readings `q` reached from `approach` (for backlash), bent
    /// by the gravity torques there (for compliance).
    pub fn end_effector_approached(&self, q: &[f64], approach: &Approach) -> Vector3<f64> {
        let torque = self.chain.gravity_torques(q, approach);
        self.end_effector_in(q, JointState { approach, torque: &torque })
    }

    /// End-effector position at readings `q` in `state`.
    pub fn end_effector_in(&self, q: &[f64], state: JointState<'_>) -> Vector3<f64> {
        self.chain.end_effector_through(self.links.iter().copied(), q, state)
    }

    /// Fills `frames` and `angles` at readings `q` in `state`; returns the end-effector.
    fn forward(&mut self, q: &[f64], state: JointState<'_>) -> Vector3<f64> {
        let chain = self.chain;
        assert_eq!(q.len(), chain.joints.len(), "one motor reading per joint");
        self.frames.clear();
        self.angles.clear();
        let mut a = chain.base;
        for (i, (link, &qi)) in self.links.iter().zip(q).enumerate() {
            self.frames.push(a);
            let theta = chain.angle(i, qi, state);
            let trig = sin_cos(theta);
            self.angles.push((theta, trig));
            a = link.after(&a, trig);
        }
        self.frames.push(a);
        a.transform(&chain.tool)
    }

    /// End-effector position and its Jacobian w.r.t. a tangent step, written into `jac`:
    /// column-major 3 × `Chain::dim` (column `c` is `jac[3c .. 3c+3]`).
    ///
    /// Each DH parameter moves the end-effector as a screw in a known world frame: a joint
    /// angle or α is a rotation about a world axis through a world point (`a × (E − o)`),
    /// a length is a translation along a world axis. So the Jacobian costs one pass over
    /// the frames.
    pub fn end_effector_jacobian(&mut self, q: &[f64], jac: &mut [f64]) -> Vector3<f64> {
        self.end_effector_jacobian_in(q, JointState::default(), jac)
    }

    /// [`Kinematics::end_effector_jacobian`] at readings in `state`, its torques held as
    /// data (the module doc).
    pub fn end_effector_jacobian_in(
        &mut self,
        q: &[f64],
        state: JointState<'_>,
        jac: &mut [f64],
    ) -> Vector3<f64> {
        let chain = self.chain;
        assert_eq!(jac.len(), 3 * chain.dim(), "a 3 × dim Jacobian");
        let e = self.forward(q, state);
        let mut set = |col: usize, v: Vector3<f64>| jac[3 * col..3 * col + 3].copy_from_slice(v.as_slice());
        let r0 = chain.base.rotation;
        for k in 0..3 {
            let axis = r0.column(k).into_owned();
            set(k, axis.cross(&(e - chain.base.translation)));
            set(3 + k, axis);
        }
        for (i, joint) in chain.joints.iter().enumerate() {
            let frame = &self.frames[i];
            let z = frame.rotation.column(2).into_owned();
            let o = frame.translation;
            let (theta, (st, ct)) = self.angles[i];
            let d_theta = z.cross(&(e - o));
            let x_next = frame.rotation * Vector3::new(ct, st, 0.0);
            let o_next = o + z * joint.d + x_next * joint.r;
            let base = Chain::joint_index(i, 0);
            set(base + D, z);
            set(base + R, x_next);
            set(base + ALPHA, x_next.cross(&(e - o_next)));
            // β turns about the y axis after Rx(α), i.e. frame i+1's y axis.
            let y_next = self.frames[i + 1].rotation.column(1).into_owned();
            set(base + BETA, y_next.cross(&(e - o_next)));
            set(base + OFFSET, d_theta * (-1.0 / joint.gear));
            // θ + lag − bend = (q − θ̂)/G: the lag's sign(G) does not move with a small step of G.
            let lag = chain.backlash_lag(i, side(state.approach, i));
            set(base + GEAR, d_theta * (-(theta + lag - chain.bend(i, state.torque)) / joint.gear));
            if i < chain.backlash.len() {
                let s = f64::from(side(state.approach, i));
                set(chain.backlash_index(i), d_theta * (-s * joint.gear.signum() / 2.0));
            }
            if i < chain.compliance.len() {
                set(chain.compliance_index(i), d_theta * state.torque.get(i).copied().unwrap_or(0.0));
            }
        }
        let rt = self.frames[chain.joints.len()].rotation;
        for k in 0..3 {
            set(chain.tool_index(k), rt.column(k).into_owned());
        }
        e
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use nalgebra::DMatrix;
    use std::f64::consts::FRAC_PI_2;

    pub(crate) fn planar_two_link() -> Chain {
        Chain {
            base: Pose::identity(),
            joints: vec![
                Joint { d: 0.0, r: 100.0, alpha: 0.0, beta: 0.0, offset: 0.0, gear: 1.0 },
                Joint { d: 0.0, r: 0.0, alpha: 0.0, beta: 0.0, offset: 0.0, gear: 1.0 },
            ],
            tool: Vector3::new(50.0, 0.0, 0.0),
            backlash: Vec::new(),
            compliance: Vec::new(),
            loads: None,
        }
    }

    #[test]
    fn link_is_the_product_of_its_elementary_transforms() {
        let joint = Joint { d: 12.0, r: -30.0, alpha: 0.7, beta: -0.2, offset: 0.0, gear: 1.0 };
        let theta = 1.1;
        let rz = Rotation3::from_axis_angle(&Vector3::z_axis(), theta);
        let rx = Rotation3::from_axis_angle(&Vector3::x_axis(), joint.alpha);
        let ry = Rotation3::from_axis_angle(&Vector3::y_axis(), joint.beta);
        for (joint, rotation) in [(joint, rz * rx * ry), (Joint { beta: 0.0, ..joint }, rz * rx)] {
            let link = Pose::link(theta, &joint);
            assert!((link.rotation - rotation.into_inner()).norm() < 1e-14, "{joint:?}");
            assert!((link.translation - rz * Vector3::new(joint.r, 0.0, joint.d)).norm() < 1e-12);
        }
    }

    #[test]
    fn planar_arm_matches_hand_computed_positions() {
        let c = planar_two_link();
        // Straight out along x.
        assert!((c.end_effector(&[0.0, 0.0]) - Vector3::new(150.0, 0.0, 0.0)).norm() < 1e-12);
        // Shoulder at 90°: along y.
        assert!((c.end_effector(&[FRAC_PI_2, 0.0]) - Vector3::new(0.0, 150.0, 0.0)).norm() < 1e-12);
        // Elbow at 90°: (100, 50).
        assert!((c.end_effector(&[0.0, FRAC_PI_2]) - Vector3::new(100.0, 50.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn encoder_model_maps_readings_to_angles() {
        let mut c = planar_two_link();
        c.joints[0].offset = 0.3;
        c.joints[0].gear = -2.0;
        // q = θ̂ + Gθ ⇒ θ = 90° at q = 0.3 − π.
        let q = c.joints[0].reading(FRAC_PI_2);
        assert!((q - (0.3 - std::f64::consts::PI)).abs() < 1e-12);
        assert!((c.end_effector(&[q, 0.0]) - Vector3::new(0.0, 150.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn alpha_and_d_follow_the_dh_convention() {
        // Joint 1 about z; α = 90° turns z_2 onto −y_1... at θ1 = 0, z_2 = Rx(90°)·z = −y.
        let c = Chain {
            base: Pose { rotation: Matrix3::identity(), translation: Vector3::new(1.0, 2.0, 3.0) },
            joints: vec![
                Joint { d: 10.0, r: 20.0, alpha: FRAC_PI_2, beta: 0.0, offset: 0.0, gear: 1.0 },
                Joint { d: 0.0, r: 0.0, alpha: 0.0, beta: 0.0, offset: 0.0, gear: 1.0 },
            ],
            tool: Vector3::new(0.0, 0.0, 30.0),
            backlash: Vec::new(),
            compliance: Vec::new(),
            loads: None,
        };
        // Tool 30 along z_3 = z_2 = −y, from origin (1+20, 2, 3+10).
        let e = c.end_effector(&[0.0, 0.7]);
        assert!((e - Vector3::new(21.0, 2.0 - 30.0, 13.0)).norm() < 1e-12, "{e}");
    }

    /// A chain of `joints` joints with every parameter drawn from `seed`: general axes
    /// (non-zero β), large gears. Also the random robots of `uncertainty`'s tests.
    pub(crate) fn random_chain(seed: u64, joints: usize) -> Chain {
        let mut s = seed;
        let mut next = move || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        };
        let base = Pose {
            rotation: so3_exp(&Vector3::new(next(), next(), next())),
            translation: Vector3::new(100.0 * next(), 100.0 * next(), 500.0),
        };
        let joints = (0..joints)
            .map(|_| Joint {
                d: 50.0 * next(),
                r: 80.0 * next(),
                alpha: 2.0 * next(),
                beta: 0.3 * next(),
                offset: next(),
                gear: 1.0 + next().abs() * 50.0,
            })
            .collect();
        Chain {
            base,
            joints,
            tool: Vector3::new(40.0 * next(), 10.0 * next(), 30.0 * next()),
            backlash: Vec::new(),
            compliance: Vec::new(),
            loads: None,
        }
    }

    /// [`random_chain`] modelling backlash, with odd joints' gears reversed, and a side for
    /// each joint (unknown for every third).
    fn with_backlash(mut c: Chain, seed: u64) -> (Chain, Vec<i8>) {
        let n = c.joint_count();
        c.backlash = (0..n).map(|i| 0.002 + 0.003 * i as f64).collect();
        c.joints.iter_mut().skip(1).step_by(2).for_each(|j| j.gear = -j.gear);
        let sides = (0..n).map(|i| [1, -1, 0][(i + seed as usize) % 3]).collect();
        (c, sides)
    }

    /// [`with_backlash`] also modelling compliance under masses along every link and a tool.
    fn with_compliance(c: Chain, seed: u64) -> (Chain, Vec<i8>) {
        let (mut c, sides) = with_backlash(c, seed);
        let n = c.joint_count();
        c.compliance = (0..n).map(|i| 0.01 + 0.004 * i as f64).collect();
        let down = Vector3::new(0.3, -1.0, 0.1 * seed as f64).normalize();
        c.loads = Some(Loads {
            link_masses: (0..n).map(|i| 0.5 - 0.05 * i as f64).collect(),
            tool_mass: 0.8,
            down,
        });
        (c, sides)
    }

    #[test]
    fn analytic_jacobian_matches_finite_differences() {
        for seed in 0..60 {
            let (c, approach) = match seed {
                0..20 => (random_chain(seed, 5), Vec::new()),
                20..40 => with_backlash(random_chain(seed, 5), seed),
                _ => with_compliance(random_chain(seed, 5), seed),
            };
            let q: Vec<f64> = (0..5).map(|i| 0.3 * i as f64 - 0.5 + seed as f64 * 0.1).collect();
            // The torques are the refinement's data, held fixed under the steps.
            let torque = c.gravity_torques(&q, &approach);
            assert_eq!(torque.len(), if seed < 40 { 0 } else { 5 });
            let state = JointState { approach: &approach, torque: &torque };
            let mut jac = DMatrix::zeros(3, c.dim());
            let mut kinematics = c.kinematics();
            let e = kinematics.end_effector_jacobian_in(&q, state, jac.as_mut_slice());
            // The ways to the end-effector agree.
            assert!((e - kinematics.end_effector_approached(&q, &approach)).norm() < 1e-12);
            if approach.is_empty() {
                assert!((e - c.end_effector(&q)).norm() < 1e-12);
            }
            let h = 1e-6;
            for p in 0..c.dim() {
                let mut delta = vec![0.0; c.dim()];
                delta[p] = h;
                let mut plus = c.clone();
                plus.retract(&delta);
                delta[p] = -h;
                let mut minus = c.clone();
                minus.retract(&delta);
                let at = |c: &Chain| c.kinematics().end_effector_in(&q, state);
                let fd = (at(&plus) - at(&minus)) / (2.0 * h);
                let an = jac.column(p);
                assert!(
                    (fd - an).norm() < 1e-5 * (1.0 + fd.norm()),
                    "seed {seed} {}: fd {fd} analytic {an}",
                    c.parameter_name(p)
                );
            }
        }
    }

    #[test]
    fn backlash_lags_the_link_by_half_its_deadband_against_the_approach() {
        // Joint 1 of the planar arm, gear −2: a reading that rose drove the link towards
        // smaller angles, so it lags at θ + b/2 (the module doc's s·sign(G)·b/2 with s = +1).
        let mut c = planar_two_link();
        c.joints[0].gear = -2.0;
        c.backlash = vec![0.02, 0.0];
        let q = [c.joints[0].reading(0.3), 0.0];
        let at = |theta: f64| Vector3::new(150.0 * theta.cos(), 150.0 * theta.sin(), 0.0);
        let k = c.kinematics();
        for (side, theta) in [(1, 0.31), (-1, 0.29), (0, 0.3)] {
            let e = k.end_effector_approached(&q, &[side, 1]);
            assert!((e - at(theta)).norm() < 1e-9, "side {side}: {e} against {}", at(theta));
        }
        assert_eq!(c.dim(), BASE_DIM + 2 * JOINT_DIM + 3 + 2);
        assert_eq!(c.parameter_name(c.backlash_index(1)), "joint2.backlash");
    }

    #[test]
    fn gravity_bends_each_joint_by_its_compliance_times_the_torque_of_the_masses_beyond_it() {
        // The planar arm straight out along x, its axes along z, gravity along −y: link 1's
        // centre at 50 mm, link 2's at 125 mm, the tool at 150 mm.
        let mut c = planar_two_link();
        let (m1, m2, mt) = (0.4, 0.3, 0.5);
        c.compliance = vec![0.01, 0.02];
        c.loads = Some(Loads { link_masses: vec![m1, m2], tool_mass: mt, down: -Vector3::y() });
        let g = STANDARD_GRAVITY;
        let tau = [-g * (0.05 * m1 + 0.125 * m2 + 0.15 * mt), -g * (0.025 * m2 + 0.05 * mt)];
        let torque = c.gravity_torques(&[0.0, 0.0], &[]);
        assert!((torque[0] - tau[0]).abs() < 1e-12 && (torque[1] - tau[1]).abs() < 1e-12, "{torque:?}");
        let (t1, t2) = (0.01 * tau[0], 0.01 * tau[0] + 0.02 * tau[1]);
        let bent = Vector3::new(100.0 * t1.cos() + 50.0 * t2.cos(), 100.0 * t1.sin() + 50.0 * t2.sin(), 0.0);
        assert!((c.end_effector(&[0.0, 0.0]) - bent).norm() < 1e-9, "{}", c.end_effector(&[0.0, 0.0]));
        // Pointing up, the arm carries no torque about its axes.
        let up = c.gravity_torques(&[FRAC_PI_2, 0.0], &[]);
        assert!(up.iter().all(|t| t.abs() < 1e-12), "{up:?}");
        assert_eq!(c.parameter_name(c.compliance_index(1)), "joint2.compliance");
        // Without compliance, no torques and the geometric arm.
        c.compliance.clear();
        assert!(c.gravity_torques(&[0.0, 0.0], &[]).is_empty());
        assert!((c.end_effector(&[0.0, 0.0]) - Vector3::new(150.0, 0.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn gauge_pins_cover_the_known_symmetries() {
        let mut c = random_chain(3, 5);
        c.joints.iter_mut().for_each(|j| j.beta = 0.0);
        c.joints[1].alpha = 0.0; // z_2 ∥ z_3: Hayati form for link 2
        let pins = c.gauge_pins(1e-3);
        let names: Vec<String> = (0..c.dim()).filter(|&i| pins[i]).map(|i| c.parameter_name(i)).collect();
        let expected = [
            "base.rz",
            "base.tz",
            "joint1.beta",
            "joint2.d",
            "joint3.beta",
            "joint4.beta",
            "joint5.d",
            "joint5.r",
            "joint5.alpha",
            "joint5.beta",
            "tool.y",
        ];
        assert_eq!(names, expected);
    }

    #[test]
    fn parallel_links_trade_depths_exactly() {
        // For z_i ∥ z_{i+1}, D_i and D_{i+1} translate along the same line: the reason the
        // Hayati form pins D_i.
        let mut c = random_chain(8, 5);
        c.joints[1].alpha = 0.0;
        c.joints[1].beta = 0.0;
        let q = [0.2, 0.5, -0.3, 0.8, 0.1];
        let e = c.end_effector(&q);
        let mut moved = c.clone();
        moved.joints[1].d += 7.0;
        moved.joints[2].d -= 7.0;
        assert!((moved.end_effector(&q) - e).norm() < 1e-9);
    }

    #[test]
    fn pinned_gauge_directions_are_exact_symmetries() {
        // Moving along a gauge direction, compensated by its partner, leaves every
        // end-effector position unchanged: proves the pins remove true null directions.
        let c = random_chain(5, 5);
        let q = [0.1, -0.4, 0.9, 0.3, -1.2];
        let e = c.end_effector(&q);
        // base rotation about z_1 by ε ≡ offset of joint 1 increased by G·ε.
        let eps = 0.01;
        let mut moved = c.clone();
        let mut delta = vec![0.0; c.dim()];
        delta[2] = eps;
        delta[Chain::joint_index(0, OFFSET)] = c.joints[0].gear * eps;
        moved.retract(&delta);
        assert!((moved.end_effector(&q) - e).norm() < 1e-9);
    }
}
