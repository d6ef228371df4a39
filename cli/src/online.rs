//! The daemon-facing subcommands: read the running `ecoselfd`'s status and model and ask it
//! for predictions over iceoryx2 (the placement must match the daemon's `[ipc]` settings).
//! `approve` and `rollback` are not here yet: shm-types has no command service to carry them.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use clap::Args;
use drivers::ipc::{IpcConfig, IpcNode, LatestSubscriber, ModelWatcher, PredictionClient};
use shm_types::{service_names, DaemonState, DaemonStatus, PredictionRequest, PredictionStatus};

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
}

fn state_name(code: u32) -> &'static str {
    const STATES: [(DaemonState, &str); 7] = [
        (DaemonState::Uninitialised, "uninitialised"),
        (DaemonState::Collecting, "collecting"),
        (DaemonState::Calibrated, "calibrated"),
        (DaemonState::Monitoring, "monitoring"),
        (DaemonState::Drift, "drift"),
        (DaemonState::Adapting, "adapting"),
        (DaemonState::Promoted, "promoted"),
    ];
    STATES.iter().find(|(s, _)| *s as u32 == code).map_or("unknown", |(_, n)| n)
}

pub fn status(a: StatusArgs) -> Result<()> {
    let node = a.at.node()?;
    let sub = LatestSubscriber::<DaemonStatus>::new(&node, service_names::STATUS)?;
    let s = a.at.wait("status", || Ok(sub.latest()?))?;
    let i = &s.inputs;
    println!("state {}  model {}", state_name(s.state), s.active_model_version);
    println!(
        "samples {} formed, {} buffered; recent residual {:.2} px",
        s.samples_total, s.samples_buffered, s.last_residuals.rms_px
    );
    println!(
        "can: {} decoded, {} malformed, {} unknown id, {} error frames, {} interruptions",
        i.can_decoded, i.can_malformed, i.can_unknown_id, i.can_error_frames, i.can_interruptions
    );
    println!(
        "detections: {} accepted, {} malformed, {} non-finite, {} out of image, {} unknown camera, {} time backwards, {} time future",
        i.det_accepted, i.det_malformed, i.det_non_finite, i.det_out_of_image, i.det_unknown_camera, i.det_time_backwards, i.det_time_future
    );
    Ok(())
}

#[derive(Args)]
pub struct ModelArgs {
    #[command(flatten)]
    at: Placement,
}

pub fn model(a: ModelArgs) -> Result<()> {
    let node = a.at.node()?;
    let w = ModelWatcher::new(&node)?;
    let m = a.at.wait("model", || Ok(w.latest()?))?;
    println!(
        "model {} (from {}), {} joints, {} cameras, fitted on {} samples, {:.2} px",
        m.model_version, m.parent_version, m.n_joints, m.n_cameras, m.samples_fitted, m.fit.rms_px
    );
    println!("joint  d_mm  r_mm  alpha_rad  beta_rad  offset_rad  gear");
    for (k, j) in m.joints[..m.n_joints as usize].iter().enumerate() {
        println!(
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
    println!("tool_mm {:.3} {:.3} {:.3}", m.tool_mm[0], m.tool_mm[1], m.tool_mm[2]);
    Ok(())
}

#[derive(Args)]
pub struct QueryArgs {
    #[command(flatten)]
    at: Placement,
    /// Motor readings (rad), one per joint, comma separated.
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true, required = true)]
    q: Vec<f64>,
}

pub fn query(a: QueryArgs) -> Result<()> {
    if a.q.len() > shm_types::MAX_JOINTS {
        bail!("--q: at most {} readings, got {}", shm_types::MAX_JOINTS, a.q.len());
    }
    let node = a.at.node()?;
    let client = PredictionClient::new(&node)?;
    let reply = client
        .request(&PredictionRequest::new(1, &a.q), Duration::from_millis(a.at.timeout_ms))?
        .with_context(|| format!("no reply from ecoselfd within {} ms", a.at.timeout_ms))?;
    match PredictionStatus::from_code(reply.status) {
        Some(PredictionStatus::Ok) => {}
        Some(s) => bail!("ecoselfd refused the query: {s:?}"),
        None => bail!("ecoselfd answered with unknown status {}", reply.status),
    }
    let sd = reply.xyz_sigma_mm();
    let x = reply.xyz_mm;
    println!(
        "model {}: x {:.3} y {:.3} z {:.3} mm (σ {:.3} {:.3} {:.3})",
        reply.model_version, x[0], x[1], x[2], sd[0], sd[1], sd[2]
    );
    for (c, p) in reply.cameras[..reply.n_cameras as usize].iter().enumerate() {
        if p.visible == 1 {
            println!("camera {}: u {:.2} v {:.2} px (σ {:.2} {:.2})", c + 1, p.u, p.v, p.sigma_u, p.sigma_v);
        } else {
            println!("camera {}: not visible", c + 1);
        }
    }
    Ok(())
}
