//! The daemon-facing subcommands: read the running `ecoselfd`'s status, calibration needs and
//! model, ask it for predictions, and approve or roll back models, over iceoryx2 (the
//! placement must match the daemon's `[ipc]` settings).

use crate::stdout::{out, outln};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use calib::camera::{Camera, Intrinsics};
use calib::formats::json;
use calib::kinematics::{Chain, Joint, Pose, ALPHA, BETA, D, GEAR, OFFSET, R};
use calib::model::Model;
use calib::pipeline::Calibration;
use clap::Args;
use drivers::ipc::{
    CommandClient, IpcConfig, IpcNode, LatestSubscriber, ModelWatcher, PredictionClient, ToolClient,
};
use nalgebra::{Matrix3, Vector3};
use recording::json::{state_name, status_json};
use shm_types::{
    model_flags, service_names, CalibrationNeeds, CommandKind, CommandRequest, CommandStatus, DaemonStatus,
    ModelSnapshot, NextPose, PredictionReply, PredictionRequest, PredictionStatus, ToolRequest, ToolStatus,
};

/// Where the daemon's iceoryx2 services live.
#[derive(Args)]
pub struct Placement {
    /// iceoryx2 root path of the daemon (its `ipc.root_path`).
    #[arg(long, default_value = "/run/ecoself/iceoryx2")]
    ipc_root: PathBuf,
    /// iceoryx2 prefix of the daemon (its `ipc.prefix`).
    #[arg(long, default_value = "ecoself_")]
    ipc_prefix: String,
    /// How long to wait for the daemon (ms).
    #[arg(long, default_value_t = 2000)]
    timeout_ms: u64,
}

impl Placement {
    fn node(&self) -> Result<IpcNode> {
        let config = IpcConfig { root_path: self.ipc_root.clone(), prefix: self.ipc_prefix.clone() };
        IpcNode::new(&config, "ecoself-cli").context("opening iceoryx2")
    }

    /// Polls `get` until it yields or the timeout passes.
    fn wait<T>(&self, what: &str, mut get: impl FnMut() -> Result<Option<T>>) -> Result<T> {
        let deadline = Instant::now() + Duration::from_millis(self.timeout_ms);
        loop {
            if let Some(v) = get()? {
                return Ok(v);
            }
            if Instant::now() >= deadline {
                bail!(
                    "no {what} from ecoselfd within {} ms (is it running with this --ipc-root/--ipc-prefix?)",
                    self.timeout_ms
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

#[derive(Args)]
pub struct StatusArgs {
    #[command(flatten)]
    at: Placement,
    /// Print one JSON object (the keys are in docs/daemon.md, "`ecoself status --json`").
    #[arg(long)]
    json: bool,
}

pub fn status(a: StatusArgs) -> Result<()> {
    let node = a.at.node()?;
    let sub = LatestSubscriber::<DaemonStatus>::new(&node, service_names::STATUS)?;
    let needs = LatestSubscriber::<CalibrationNeeds>::new(&node, service_names::NEEDS)?;
    let s = a.at.wait("status", || Ok(sub.latest()?))?;
    if a.json {
        let n = if s.active_model_version == 0 {
            Some(a.at.wait("calibration needs", || Ok(needs.latest()?))?)
        } else {
            None
        };
        outln!("{}", status_json(&s, n.as_ref()));
        return Ok(());
    }
    let i = &s.inputs;
    let version = |v: u64| if v == 0 { "none".to_string() } else { v.to_string() };
    outln!(
        "state {}  model {}  previous {}  candidate {}",
        state_name(s.state),
        version(s.active_model_version),
        version(s.previous_model_version),
        version(s.candidate_model_version)
    );
    if s.candidate_model_version != 0 {
        outln!(
            "candidate {} waits: ecoself approve --version {}",
            s.candidate_model_version,
            s.candidate_model_version
        );
    }
    let latency = if s.camera_latency_sigma_ns.is_nan() {
        "configured".to_string()
    } else {
        format!("estimated, σ {:.2} ms", s.camera_latency_sigma_ns * 1e-6)
    };
    outln!(
        "drift alarms {} (last detected {} samples after the change); camera latency {:.2} ms ({latency})",
        s.alarms,
        s.last_alarm_delay_samples,
        s.camera_latency_ns as f64 * 1e-6
    );
    outln!(
        "samples {} formed, {} buffered; recent residual {:.2} px",
        s.samples_total,
        s.samples_buffered,
        s.last_residuals.rms_px
    );
    outln!(
        "can: {} decoded, {} malformed, {} unknown id, {} error frames, {} interruptions, {} dropped (receive queue full)",
        i.can_decoded,
        i.can_malformed,
        i.can_unknown_id,
        i.can_error_frames,
        i.can_interruptions,
        i.can_rx_overflow
    );
    outln!(
        "detections: {} accepted, {} malformed, {} non-finite, {} out of image, {} unknown camera, {} time backwards, {} time future, {} lost (sequence gaps)",
        i.det_accepted, i.det_malformed, i.det_non_finite, i.det_out_of_image, i.det_unknown_camera, i.det_time_backwards, i.det_time_future, i.det_seq_lost
    );
    outln!(
        "faults: {} state-directory writes failed, {} estimations failed ({} panicked), {} estimator restarts",
        s.persist_failures, s.estimation_failures, s.estimation_panics, s.estimator_restarts
    );
    if s.active_model_version == 0 {
        print_needs(&a.at.wait("calibration needs", || Ok(needs.latest()?))?);
    }
    Ok(())
}

/// What a first calibration still needs, and the pose to drive next.
fn print_needs(n: &CalibrationNeeds) {
    let joints = n.n_joints as usize;
    let arcs: Vec<String> = n.arc_needed[..joints]
        .iter()
        .enumerate()
        .filter(|(_, m)| **m > 0)
        .map(|(j, m)| format!("joint {} ×{m}", j + 1))
        .collect();
    outln!(
        "needs: home {}, arcs [{}], {} samples elsewhere",
        if n.home_needed == 1 { "yes" } else { "no" },
        arcs.join(", "),
        n.random_needed
    );
    let q = |v: &[f64]| v[..joints].iter().map(|x| format!("{x:.4}")).collect::<Vec<_>>().join(",");
    match NextPose::from_code(n.next_kind) {
        Some(NextPose::Home) => outln!("next pose: home q {}", q(&n.next_q)),
        Some(NextPose::Arc) => outln!("next pose: joint {} alone, q {}", n.next_joint + 1, q(&n.next_q)),
        Some(NextPose::Anywhere) => outln!("next pose: anywhere away from home, several joints moved"),
        Some(NextPose::Proposed) => outln!("next pose: proposed, q {}", q(&n.next_q)),
        Some(NextPose::None) | None => outln!("next pose: none (calibrating)"),
    }
}

#[derive(Args)]
pub struct ModelArgs {
    #[command(flatten)]
    at: Placement,
    /// Print the model in the model JSON format (docs/formats.md), which every `--model`
    /// option reads; `std` is the published σ and `covariance` is empty (not published).
    #[arg(long)]
    json: bool,
}

pub fn model(a: ModelArgs) -> Result<()> {
    let node = a.at.node()?;
    let w = ModelWatcher::new(&node)?;
    let m = a.at.wait("model", || Ok(w.latest()?))?;
    if a.json {
        out!("{}", published_model_file(&m)?);
        return Ok(());
    }
    outln!(
        "model {} (from {}), {} joints, {} cameras, fitted on {} samples, {:.2} px",
        m.model_version,
        m.parent_version,
        m.n_joints,
        m.n_cameras,
        m.samples_fitted,
        m.fit.rms_px
    );
    outln!("joint  d_mm  r_mm  alpha_rad  beta_rad  offset_rad  gear");
    for (k, j) in m.joints[..m.n_joints as usize].iter().enumerate() {
        outln!(
            "{:5} {:.3} {:.3} {:.5} {:.5} {:.5} {:.5}",
            k + 1,
            j.d_mm,
            j.r_mm,
            j.alpha_rad,
            j.beta_rad,
            j.offset_rad,
            j.gear
        );
    }
    outln!("tool_mm {:.3} {:.3} {:.3}", m.tool_mm[0], m.tool_mm[1], m.tool_mm[2]);
    if m.flags & model_flags::EXTENDED != 0 {
        outln!(
            "and each joint's backlash or compliance, which the snapshot does not carry: see the daemon's state_dir/active.json"
        );
    }
    Ok(())
}

/// The published model as a model file: its parameters, and the σ the snapshot carries
/// (0 where it publishes none: pinned parameters, the cameras' poses, or a model without a
/// covariance). The file is checked by the same parser that reads `--model` files.
pub(crate) fn published_model_file(m: &ModelSnapshot) -> Result<String> {
    if m.flags & model_flags::EXTENDED != 0 {
        bail!(
            "model {} has parameters the published snapshot does not carry (backlash or compliance); \
             its model file is the daemon's state_dir/active.json (predictions over ecoself/predict use all of it)",
            m.model_version
        );
    }
    let (nj, nc) = (m.n_joints as usize, m.n_cameras as usize);
    if nj > m.joints.len() || nc > m.cameras.len() {
        bail!("the published model claims {nj} joints and {nc} cameras, more than a snapshot holds");
    }
    let pose = |r: &[f64; 9], t: &[f64; 3]| (Matrix3::from_row_slice(r), Vector3::from(*t));
    let (rotation, translation) = pose(&m.base.rotation, &m.base.translation_mm);
    let chain = Chain {
        base: Pose { rotation, translation },
        joints: m.joints[..nj]
            .iter()
            .map(|j| Joint {
                d: j.d_mm,
                r: j.r_mm,
                alpha: j.alpha_rad,
                beta: j.beta_rad,
                offset: j.offset_rad,
                gear: j.gear,
            })
            .collect(),
        tool: Vector3::from(m.tool_mm),
        backlash: Vec::new(),
        compliance: Vec::new(),
        loads: None,
    };
    let cameras = m.cameras[..nc]
        .iter()
        .map(|c| {
            let (rotation, translation) = pose(&c.rotation, &c.translation_mm);
            let intrinsics = Intrinsics {
                fx: c.fx,
                fy: c.fy,
                skew: c.skew,
                cx: c.cx,
                cy: c.cy,
                k1: c.k1,
                k2: c.k2,
                p1: c.p1,
                p2: c.p2,
                k3: c.k3,
            };
            Camera { width: c.width, height: c.height, intrinsics, rotation, translation }
        })
        .collect();
    let model = Model { chain, cameras };
    let mut std = vec![f64::NAN; model.dim()];
    std[..6].copy_from_slice(&m.base_sigma);
    for (i, s) in m.joints_sigma[..nj].iter().enumerate() {
        for (k, v) in [
            (D, s.d_mm),
            (R, s.r_mm),
            (ALPHA, s.alpha_rad),
            (BETA, s.beta_rad),
            (OFFSET, s.offset_rad),
            (GEAR, s.gear),
        ] {
            std[Chain::joint_index(i, k)] = v;
        }
    }
    for k in 0..3 {
        std[model.chain.tool_index(k)] = m.tool_sigma_mm[k];
    }
    for (c, cam) in m.cameras[..nc].iter().enumerate() {
        let o = model.camera_offset(c);
        std[o..o + cam.intrinsics_sigma.len()].copy_from_slice(&cam.intrinsics_sigma);
    }
    let std = std.into_iter().map(|s| if s.is_finite() { s } else { 0.0 }).collect();
    let dim = model.dim();
    let cal = Calibration { model, stages: Vec::new(), covariance: None, pinned: vec![false; dim] };
    let text = json::write_model_with_std(&cal, std, m.model_version, m.parent_version);
    json::parse_model(&text).context("the published model does not make a valid model file")?;
    Ok(text)
}

pub fn query(q: &[f64], at: &Placement) -> Result<()> {
    let node = at.node()?;
    let client = PredictionClient::new(&node)?;
    let reply = request_prediction(&client, 1, q, Duration::from_millis(at.timeout_ms))
        .map_err(|e| anyhow::anyhow!("--q: {e}"))?;
    let sd = reply.xyz_sigma_mm();
    let x = reply.xyz_mm;
    outln!(
        "model {}: x {:.3} y {:.3} z {:.3} mm (σ {:.3} {:.3} {:.3})",
        reply.model_version,
        x[0],
        x[1],
        x[2],
        sd[0],
        sd[1],
        sd[2]
    );
    for (c, p) in reply.cameras[..reply.n_cameras as usize].iter().enumerate() {
        if p.visible == 1 {
            outln!("camera {}: u {:.2} v {:.2} px (σ {:.2} {:.2})", c + 1, p.u, p.v, p.sigma_u, p.sigma_v);
        } else {
            outln!("camera {}: not visible", c + 1);
        }
    }
    Ok(())
}

/// Asks the daemon for its prediction at readings `q` (request `id`), waiting up to
/// `timeout`: the reply, or why there is none (`ecoself predict --q`, and the bridge's
/// predictions for the fleet).
pub(crate) fn request_prediction(
    client: &PredictionClient,
    id: u64,
    q: &[f64],
    timeout: Duration,
) -> Result<PredictionReply> {
    if q.len() > shm_types::MAX_JOINTS {
        bail!("at most {} readings, got {}", shm_types::MAX_JOINTS, q.len());
    }
    let reply = client
        .request(&PredictionRequest::new(id, q), timeout)?
        .with_context(|| format!("no reply from ecoselfd within {} ms", timeout.as_millis()))?;
    match PredictionStatus::from_code(reply.status) {
        Some(PredictionStatus::Ok) => Ok(reply),
        Some(s) => bail!("ecoselfd refused the prediction: {s:?}"),
        None => bail!("ecoselfd answered with unknown status {}", reply.status),
    }
}

#[derive(Args)]
pub struct CommandArgs {
    #[command(flatten)]
    at: Placement,
    /// Act only if this is the version concerned (approve: the candidate; rollback: the
    /// active model), as `ecoself status` showed it.
    #[arg(long)]
    version: Option<u64>,
}

pub fn command(kind: CommandKind, a: CommandArgs) -> Result<()> {
    let node = a.at.node()?;
    let client = CommandClient::new(&node)?;
    let active = send_command(&client, kind, a.version.unwrap_or(0), Duration::from_millis(a.at.timeout_ms))?;
    outln!("model {active} is active");
    Ok(())
}

#[derive(Args)]
pub struct ToolArgs {
    #[command(flatten)]
    at: Placement,
    /// The mass the robot now holds at its tool point (kg); 0 when it released the tool.
    #[arg(long)]
    mass: f64,
    /// Act only if this is the active model's version, as `ecoself status` showed it.
    #[arg(long)]
    version: Option<u64>,
}

/// `ecoself tool --mass KG`: tells the daemon the mass the robot now holds, so a model that
/// learnt compliance bends under it (docs/daemon.md).
pub fn tool(a: ToolArgs) -> Result<()> {
    if !(a.mass.is_finite() && a.mass >= 0.0) {
        bail!("--mass must be a finite mass ≥ 0 (kg), got {}", a.mass);
    }
    let node = a.at.node()?;
    let client = ToolClient::new(&node)?;
    let version = a.version.unwrap_or(0);
    let timeout = Duration::from_millis(a.at.timeout_ms);
    let request = ToolRequest::new(std::process::id().into(), version, a.mass);
    let reply = client
        .request(&request, timeout)?
        .with_context(|| format!("no reply from ecoselfd within {} ms", timeout.as_millis()))?;
    let active = reply.active_model_version;
    match ToolStatus::from_code(reply.status) {
        Some(ToolStatus::Ok) => {
            outln!("model {active} is active, bending under {} kg at the tool", a.mass);
            Ok(())
        }
        Some(ToolStatus::NoModel) => bail!("ecoselfd has no model yet"),
        Some(ToolStatus::NoCompliance) => bail!(
            "model {active} learnt no compliance, so a mass does not bend it (configure calibration.link_masses_kg)"
        ),
        Some(ToolStatus::VersionMismatch) => bail!("refused: --version {version} is not the active model {active}"),
        Some(ToolStatus::PersistFailed) => {
            bail!("ecoselfd could not write its state directory; nothing changed (see its journal)")
        }
        Some(s) => bail!("ecoselfd refused the tool mass: {s:?}"),
        None => bail!("ecoselfd answered with unknown status {}", reply.status),
    }
}

/// Sends `kind` for `version` (0: whichever) and waits up to `timeout` for the daemon's
/// answer: the model active after it, or why nothing changed (`ecoself approve`/`rollback`,
/// and the same commands from the fleet through `ecoself bridge`).
pub(crate) fn send_command(
    client: &CommandClient,
    kind: CommandKind,
    version: u64,
    timeout: Duration,
) -> Result<u64> {
    let request = CommandRequest::new(std::process::id().into(), kind, version);
    let reply = client
        .request(&request, timeout)?
        .with_context(|| format!("no reply from ecoselfd within {} ms", timeout.as_millis()))?;
    let (active, candidate) = (reply.active_model_version, reply.candidate_model_version);
    match CommandStatus::from_code(reply.status) {
        Some(CommandStatus::Ok) => Ok(active),
        Some(CommandStatus::NoCandidate) => {
            bail!("no candidate waits for approval (model {active} is active)")
        }
        Some(CommandStatus::NoPrevious) => {
            bail!("there is no previous model to return to (model {active} is active)")
        }
        Some(CommandStatus::VersionMismatch) => bail!(
            "refused: --version {version} is not the {} (active model {active}, candidate {})",
            if kind == CommandKind::Approve { "candidate" } else { "active model" },
            if candidate == 0 { "none".to_string() } else { candidate.to_string() }
        ),
        Some(CommandStatus::PersistFailed) => {
            bail!("ecoselfd could not write its state directory; nothing changed (see its journal)")
        }
        Some(s) => bail!("ecoselfd refused the command: {s:?}"),
        None => bail!("ecoselfd answered with unknown status {}", reply.status),
    }
}
