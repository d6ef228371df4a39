//! A nominal chain from a URDF: the serial chain from a base link to a tip link, fixed
//! joints folded in, each revolute or continuous joint's axis line at zero position turned
//! into DH/Hayati parameters by the same geometry CPA uses (`cpa::dh_from_axes`), the tool
//! point at the tip link's origin.
//!
//! The encoder model: a joint's URDF position `j` is θ minus the DH home angle `h` that
//! `dh_from_axes` finds (URDF zeros are arbitrary, DH's are not), and the reading is
//! `j = q / reduction + offset` (ros2_control's SimpleTransmission; reduction 1 and offset 0
//! without a transmission). So `q = G·θ + θ̂` with `G = reduction`, `θ̂ = −G·(offset + h)`.

use super::{error, pose_from_xyz_rpy, UrdfError};
use crate::cpa::{dh_from_axes, AxisGeometry, AxisLine, CpaError, CpaOptions};
use crate::kinematics::{Chain, Joint, Pose};
use nalgebra::Vector3;
use roxmltree::{Document, Node};
use std::collections::HashMap;

/// The chain read from a URDF, with the names of its revolute joints in chain order.
#[derive(Clone, Debug)]
pub struct Imported {
    /// In the base link's frame, millimetres.
    pub chain: Chain,
    pub joint_names: Vec<String>,
}

/// One `<joint>` as far as the chain needs it.
struct UrdfJoint<'a> {
    name: &'a str,
    kind: &'a str,
    parent: &'a str,
    child: &'a str,
    origin: Pose,
    axis: Vector3<f64>,
    mimic: bool,
    line: u32,
}

impl UrdfJoint<'_> {
    fn place(&self) -> String {
        format!("joint `{}` (line {})", self.name, self.line)
    }
}

fn line(doc: &Document, node: Node) -> u32 {
    doc.text_pos_at(node.range().start).row
}

fn place_of(doc: &Document, node: Node, what: &str) -> String {
    match node.attribute("name") {
        Some(n) => format!("{what} `{n}` (line {})", line(doc, node)),
        None => format!("{what} (line {})", line(doc, node)),
    }
}

fn child<'a, 'i>(node: Node<'a, 'i>, tag: &str) -> Option<Node<'a, 'i>> {
    node.children().find(|c| c.has_tag_name(tag))
}

/// Three numbers from attribute `attr` of `node` (`default` when absent).
fn triple(place: &str, node: Option<Node>, attr: &str, default: [f64; 3]) -> Result<[f64; 3], UrdfError> {
    let Some(text) = node.and_then(|n| n.attribute(attr)) else { return Ok(default) };
    let v: Vec<f64> = text
        .split_whitespace()
        .map(|t| t.parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| error(place, format!("{attr}=\"{text}\" is not three numbers")))?;
    match v.as_slice() {
        [a, b, c] if v.iter().all(|x| x.is_finite()) => Ok([*a, *b, *c]),
        _ => Err(error(place, format!("{attr}=\"{text}\" is not three finite numbers"))),
    }
}

/// A number in an element's text.
fn number(doc: &Document, node: Node) -> Result<f64, UrdfError> {
    let text = node.text().unwrap_or("").trim();
    text.parse::<f64>().ok().filter(|v| v.is_finite()).ok_or_else(|| {
        error(place_of(doc, node, node.tag_name().name()), format!("`{text}` is not a number"))
    })
}

fn parse_joint<'a>(doc: &Document, node: Node<'a, '_>) -> Result<UrdfJoint<'a>, UrdfError> {
    let place = place_of(doc, node, "joint");
    let name = node.attribute("name").ok_or_else(|| error(&place, "has no name"))?;
    let kind = node.attribute("type").ok_or_else(|| error(&place, "has no type"))?;
    let link_of = |tag: &str| {
        child(node, tag)
            .and_then(|c| c.attribute("link"))
            .ok_or_else(|| error(&place, format!("has no <{tag} link=…>")))
    };
    let o = child(node, "origin");
    let origin = pose_from_xyz_rpy(triple(&place, o, "xyz", [0.0; 3])?, triple(&place, o, "rpy", [0.0; 3])?);
    let axis = Vector3::from(triple(&place, child(node, "axis"), "xyz", [1.0, 0.0, 0.0])?);
    Ok(UrdfJoint {
        name,
        kind,
        parent: link_of("parent")?,
        child: link_of("child")?,
        origin,
        axis,
        mimic: child(node, "mimic").is_some(),
        line: line(doc, node),
    })
}

/// A joint's transmission: `(reduction, offset)`, or why it cannot be represented.
type Transmission = Result<(f64, f64), UrdfError>;

/// `(reduction, offset)` per joint from SimpleTransmissions: ros2_control's
/// (`<ros2_control><transmission><plugin>…<joint name><mechanical_reduction><offset>`) and
/// ROS 1's (`<transmission><type>…<joint name><actuator><mechanicalReduction>`).
fn transmissions(doc: &Document) -> Result<HashMap<String, Transmission>, UrdfError> {
    let root = doc.root_element();
    let ros2 = root.children().filter(|c| c.has_tag_name("ros2_control")).flat_map(|r| r.children());
    let mut out: HashMap<String, Transmission> = HashMap::new();
    for t in root.children().chain(ros2).filter(|c| c.has_tag_name("transmission")) {
        let place = place_of(doc, t, "transmission");
        let kind = child(t, "plugin").or_else(|| child(t, "type")).and_then(|k| k.text()).map(str::trim);
        let joints: Vec<Node> = t.children().filter(|c| c.has_tag_name("joint")).collect();
        if kind != Some("transmission_interface/SimpleTransmission") {
            // Not representable, but only an error if it drives a joint of the chain.
            for j in &joints {
                let name = j.attribute("name").unwrap_or("");
                let why = format!(
                    "{} is not a SimpleTransmission (one motor per joint)",
                    kind.unwrap_or("no plugin")
                );
                out.insert(name.to_string(), Err(error(&place, why)));
            }
            continue;
        }
        let [j] = joints.as_slice() else {
            return Err(error(
                &place,
                format!("a SimpleTransmission drives one joint, found {}", joints.len()),
            ));
        };
        let name = j.attribute("name").ok_or_else(|| error(&place, "its <joint> has no name"))?;
        let reduction_node = child(*j, "mechanical_reduction")
            .or_else(|| child(t, "actuator").and_then(|a| child(a, "mechanicalReduction")));
        let reduction = reduction_node.map(|n| number(doc, n)).transpose()?.unwrap_or(1.0);
        if reduction == 0.0 {
            return Err(error(&place, "mechanical_reduction is 0"));
        }
        let offset = child(*j, "offset").map(|n| number(doc, n)).transpose()?.unwrap_or(0.0);
        if out.insert(name.to_string(), Ok((reduction, offset))).is_some() {
            return Err(error(&place, format!("joint `{name}` has a second transmission")));
        }
    }
    Ok(out)
}

/// Reads the serial chain from link `base` to link `tip`.
pub fn read(text: &str, base: &str, tip: &str) -> Result<Imported, UrdfError> {
    let doc = Document::parse(text).map_err(|e| error("URDF", format!("not XML: {e}")))?;
    let root = doc.root_element();
    if !root.has_tag_name("robot") {
        return Err(error("URDF", format!("the root element is <{}>, not <robot>", root.tag_name().name())));
    }
    let mut links: HashMap<&str, u32> = HashMap::new();
    for l in root.children().filter(|c| c.has_tag_name("link")) {
        let name = l.attribute("name").ok_or_else(|| error(place_of(&doc, l, "link"), "has no name"))?;
        if let Some(first) = links.insert(name, line(&doc, l)) {
            return Err(error(place_of(&doc, l, "link"), format!("declared again (first at line {first})")));
        }
    }
    let joints: Vec<UrdfJoint> = root
        .children()
        .filter(|c| c.has_tag_name("joint"))
        .map(|j| parse_joint(&doc, j))
        .collect::<Result<_, _>>()?;
    // Each link's parent joint; a second parent is a loop or a graph URDF cannot express.
    let mut parent_of: HashMap<&str, &UrdfJoint> = HashMap::new();
    for j in &joints {
        for link in [j.parent, j.child] {
            if !links.contains_key(link) {
                return Err(error(j.place(), format!("link `{link}` is not declared")));
            }
        }
        if let Some(other) = parent_of.insert(j.child, j) {
            return Err(error(
                format!("link `{}`", j.child),
                format!("has two parents ({} and {}): a loop, not a tree", other.place(), j.place()),
            ));
        }
    }
    for name in [base, tip] {
        if !links.contains_key(name) {
            return Err(error(format!("link `{name}`"), "is not in the URDF"));
        }
    }
    // Walk up from the tip; the joints passed, reversed, are the chain.
    let mut path: Vec<&UrdfJoint> = Vec::new();
    let mut at = tip;
    while at != base {
        let Some(j) = parent_of.get(at) else {
            return Err(error(format!("link `{tip}`"), format!("is not below base link `{base}`")));
        };
        if path.iter().any(|p| p.name == j.name) {
            return Err(error(j.place(), "closes a loop in the kinematic tree"));
        }
        path.push(j);
        at = j.parent;
    }
    path.reverse();
    let trans = transmissions(&doc)?;
    let mut frame = Pose::identity();
    let mut axes = Vec::new();
    let mut names = Vec::new();
    for j in &path {
        frame = frame.compose(&j.origin);
        match j.kind {
            "fixed" => continue,
            "revolute" | "continuous" => {}
            other => {
                return Err(error(
                    j.place(),
                    format!("is {other}: ecoself models chains of revolute joints only"),
                ))
            }
        }
        if j.mimic {
            return Err(error(j.place(), "mimics another joint: ecoself models independent joints only"));
        }
        if j.axis.norm() < 1e-9 {
            return Err(error(j.place(), "its axis has zero length"));
        }
        axes.push(AxisLine { point: frame.translation, direction: frame.rotation * j.axis.normalize() });
        names.push(j.name.to_string());
    }
    if axes.is_empty() {
        return Err(error(format!("links `{base}` to `{tip}`"), "no revolute joint between them"));
    }
    let geometry = dh_from_axes(&axes, &frame.translation, &CpaOptions::default())
        .map_err(|e| geometry_error(e, &names, tip))?;
    let AxisGeometry { base: base_pose, links: dh, home_angles, tool } = geometry;
    let mut chain_joints = Vec::with_capacity(names.len());
    for (k, name) in names.iter().enumerate() {
        let (gear, offset) = trans.get(name.as_str()).cloned().unwrap_or(Ok((1.0, 0.0)))?;
        let [d, r, alpha, beta] = dh[k];
        chain_joints.push(Joint { d, r, alpha, beta, gear, offset: -gear * (offset + home_angles[k]) });
    }
    Ok(Imported {
        chain: Chain {
            base: base_pose,
            joints: chain_joints,
            tool,
            backlash: Vec::new(),
            compliance: Vec::new(),
            loads: None,
        },
        joint_names: names,
    })
}

/// A geometry the DH form cannot take, with the URDF's joint names.
fn geometry_error(e: CpaError, names: &[String], tip: &str) -> UrdfError {
    let name = |k: usize| names[k - 1].as_str();
    match e {
        CpaError::CoincidentAxes { joint, next } => error(
            format!("joints `{}` and `{}`", name(joint), name(next)),
            "turn about the same line: their DH parameters are not separable",
        ),
        CpaError::EndEffectorOnAxis { joint, .. } => error(
            format!("link `{tip}`"),
            format!(
                "lies on the axis of joint `{}`: the tool point must be off it (its offset is unobservable); \
                 give a tip link at the tracked marker",
                name(joint)
            ),
        ),
        other => error("chain", other.to_string()),
    }
}
