//! `ecoselfd` as a service: the configuration's files checked at start, the real drivers
//! (SocketCAN encoders, iceoryx2 detections, model/status/needs publishers, prediction and
//! command servers) opened, and the loop run until SIGTERM, with systemd notified of readiness, status and
//! liveness (`sd_notify`: READY, STATUS, WATCHDOG, STOPPING).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use calib::camera::Camera;
use calib::formats::json::{parse_cameras, parse_model, ModelFile};
use calib::kinematics::{Chain, Joint, Pose};
use calib::model::{resolve_pins, Model};
use drivers::can::CanEncoderDriver;
use drivers::clock::monotonic_ns;
use drivers::ipc::{
    CommandServer, DetectionSubscriber, DetectionValidator, ImageSize, IpcNode, LatestPublisher,
    ModelPublisher, PredictionService, PredictionServiceError, Predictor, ToolServer,
};
use drivers::placement::PlacementError;
use nalgebra::Vector3;
use sd_notify::NotifyState;
use shm_types::{
    service_names, CalibrationNeeds, CommandStatus, DaemonStatus, PredictionReply, PredictionStatus,
    ToolStatus, MAX_CAMERAS,
};

use crate::config::{Config, ConfigError};
use crate::run::DaemonLoop;
use crate::snapshot::ModelPredictor;
use crate::supervisor::{Event, Supervisor};

/// Loop period (`DaemonLoop::paced_tick`).
const TICK: Duration = Duration::from_millis(5);
/// Status (and calibration needs) publication interval.
const STATUS_EVERY: Duration = Duration::from_millis(100);
/// How often the resources of crashed peers (cameras, controllers) are removed.
const DEAD_NODE_SWEEP: Duration = Duration::from_secs(1);
/// On SIGTERM an estimation in flight gets this long to finish.
const DRAIN_GRACE: Duration = Duration::from_secs(5);

/// Why the service could not start or had to stop.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("{path}: {reason}")]
    File { path: PathBuf, reason: String },
    #[error(transparent)]
    Persist(#[from] crate::persist::PersistError),
    #[error(transparent)]
    Ipc(#[from] drivers::ipc::IpcError),
    #[error("ipc.prefix `{prefix}` (ipc.root_path {root}) is in use by another ecoselfd: give each daemon its own prefix ({source})")]
    PrefixInUse { prefix: String, root: PathBuf, source: drivers::ipc::IpcError },
    #[error("can: {0}")]
    Can(#[from] drivers::can::ConfigError),
    #[error("prediction.realtime_priority = {priority}: run the prediction thread under SCHED_FIFO at priority {priority}: {detail}; under systemd the unit needs a drop-in (docs/daemon.md, \"Real-time predictions\")")]
    Realtime { priority: u8, detail: String },
    #[error("prediction.cpus = {cpus:?}: pin the prediction thread to them: {detail}")]
    Cpus { cpus: Vec<usize>, detail: String },
}

impl From<PlacementError> for ServiceError {
    /// The prediction thread's is the only placement the daemon applies.
    fn from(e: PlacementError) -> Self {
        match e {
            PlacementError::Priority { priority, detail } => ServiceError::Realtime { priority, detail },
            PlacementError::Cpus { cpus, detail } => ServiceError::Cpus { cpus, detail },
        }
    }
}

impl From<PredictionServiceError> for ServiceError {
    fn from(e: PredictionServiceError) -> Self {
        match e {
            PredictionServiceError::Placement(e) => e.into(),
            PredictionServiceError::Ipc(e) => e.into(),
        }
    }
}

fn read_file(p: &Path) -> Result<String, ServiceError> {
    std::fs::read_to_string(p).map_err(|e| ServiceError::File { path: p.into(), reason: e.to_string() })
}

/// The configuration with the files it names, checked against each other.
pub struct Startup {
    pub config: Config,
    pub cameras: Vec<Camera>,
    pub nominal: Option<ModelFile>,
}

impl Startup {
    /// Reads and checks the configuration at `path` and the files it names.
    pub fn load(path: &Path) -> Result<Startup, ServiceError> {
        let startup = Self::check(Config::load(path)?, path, read_file)?;
        // Tried here, before the state directory is touched, so `--check-config` refuses a
        // priority or CPUs the process may not use as the start would (a replay needs none).
        startup.config.prediction.placement().check()?;
        Ok(startup)
    }

    /// The configuration at `path` for a replay whose state is in `state_dir`, which must not
    /// be the configured (live) one.
    pub fn load_for_replay(path: &Path, state_dir: PathBuf) -> Result<Startup, ServiceError> {
        let mut config = Config::load(path)?;
        if std::fs::canonicalize(&state_dir).ok() == std::fs::canonicalize(&config.state_dir).ok() {
            return Err(ServiceError::File {
                path: state_dir,
                reason: format!(
                    "is the state directory {} configures: a replay must not touch the live daemon's state",
                    path.display()
                ),
            });
        }
        config.state_dir = state_dir;
        Self::check(config, path, read_file)
    }

    /// The configuration a live recorder embedded in a recording (`config_toml`, with the
    /// files it names: `cameras_json`, `nominal_model_json`), checked as [`Startup::load`]
    /// checks a file, with its state in `state_dir`. `label` names the recording in errors.
    pub fn embedded(
        metadata: &std::collections::BTreeMap<String, String>,
        label: &Path,
        state_dir: PathBuf,
    ) -> Result<Startup, ServiceError> {
        let missing = |what: &str| ServiceError::File {
            path: label.into(),
            reason: format!(
                "the recording holds no {what} (it was not made by `ecoself record --config`): give --config"
            ),
        };
        let text = metadata.get("config_toml").ok_or_else(|| missing("daemon configuration"))?;
        let mut config = Config::parse(text, label)?;
        config.state_dir = state_dir;
        let (cameras_file, nominal) = (config.cameras_file.clone(), config.nominal_model.clone());
        Self::check(config, label, |p: &Path| {
            let key = if p == cameras_file {
                "cameras_json"
            } else if Some(p) == nominal.as_deref() {
                "nominal_model_json"
            } else {
                return Err(missing(&p.display().to_string()));
            };
            metadata.get(key).cloned().ok_or_else(|| missing(key))
        })
    }

    /// Checks `config` (read from `path`) against the files it names, read by `read`.
    fn check(
        config: Config,
        path: &Path,
        read: impl Fn(&Path) -> Result<String, ServiceError>,
    ) -> Result<Startup, ServiceError> {
        let file_err = |p: &Path, reason: String| ServiceError::File { path: p.into(), reason };
        let cameras = parse_cameras(&read(&config.cameras_file)?)
            .map_err(|e| file_err(&config.cameras_file, e.to_string()))?;
        if cameras.is_empty() || cameras.len() > MAX_CAMERAS {
            return Err(file_err(
                &config.cameras_file,
                format!("1..={MAX_CAMERAS} cameras, found {}", cameras.len()),
            ));
        }
        let nominal = match &config.nominal_model {
            None => None,
            Some(p) => {
                let m = parse_model(&read(p)?).map_err(|e| file_err(p, e.to_string()))?;
                let joints = m.calibration.model.chain.joints.len();
                if joints != config.can.joints.len() {
                    return Err(file_err(
                        p,
                        format!("{joints} joints, but can.joints maps {}", config.can.joints.len()),
                    ));
                }
                if m.calibration.model.cameras.len() != cameras.len() {
                    return Err(file_err(
                        p,
                        format!(
                            "{} cameras, but cameras_file has {}",
                            m.calibration.model.cameras.len(),
                            cameras.len()
                        ),
                    ));
                }
                Some(m)
            }
        };
        let invalid = |key: &str, reason: String| {
            ServiceError::Config(ConfigError::Invalid { path: path.into(), key: key.into(), reason })
        };
        // The pins resolve against the model the daemon will fit: its parameter names
        // depend only on the joint and camera counts.
        let shape = match &nominal {
            Some(m) => m.calibration.model.clone(),
            None => Model {
                chain: Chain {
                    base: Pose::identity(),
                    joints: vec![
                        Joint { d: 0.0, r: 0.0, alpha: 0.0, beta: 0.0, offset: 0.0, gear: 1.0 };
                        config.can.joints.len()
                    ],
                    tool: Vector3::zeros(),
                    backlash: Vec::new(),
                    compliance: Vec::new(),
                    loads: None,
                },
                cameras: cameras.clone(),
            },
        };
        resolve_pins(&shape.parameter_names(), &config.calibration.pins).map_err(|spec| {
            invalid(
                "calibration.pins",
                format!("`{spec}` names no parameter or group of this robot and cameras"),
            )
        })?;
        writable(&config.state_dir).map_err(|reason| invalid("state_dir", reason))?;
        Ok(Startup { config, cameras, nominal })
    }
}

/// Whether the daemon can create and write `dir`: it, or the nearest ancestor that exists,
/// is a directory this process may write (access(2), which also sees a read-only mount).
fn writable(dir: &Path) -> Result<(), String> {
    let existing = dir.ancestors().find(|p| p.exists()).unwrap_or(Path::new("/"));
    if !existing.is_dir() {
        return Err(format!("{} is not a directory", existing.display()));
    }
    let c = std::ffi::CString::new(existing.as_os_str().as_encoded_bytes())
        .map_err(|_| format!("{} contains a NUL byte", existing.display()))?;
    // SAFETY: access(2) on a NUL-terminated path this function owns.
    if unsafe { libc::access(c.as_ptr(), libc::W_OK | libc::X_OK) } != 0 {
        return Err(format!("{}: not writable: {}", existing.display(), std::io::Error::last_os_error()));
    }
    Ok(())
}

/// Answers "no model" until the first calibration.
struct NoModel;

impl Predictor for NoModel {
    fn model_version(&self) -> u64 {
        0
    }
    fn joints(&self) -> usize {
        0
    }
    fn predict(&mut self, _q: &[f64]) -> PredictionReply {
        PredictionReply::status_only(0, 0, PredictionStatus::NoModel)
    }
}

fn predictor(s: &Supervisor) -> Box<dyn Predictor> {
    match s.active() {
        Some(a) => Box::new(ModelPredictor::new(a.version, &a.calibration)),
        None => Box::new(NoModel),
    }
}

fn notify(state: &[NotifyState]) {
    // Outside systemd (no NOTIFY_SOCKET) this is a no-op; a failure is not worth stopping for.
    let _ = sd_notify::notify(state);
}

/// Runs the service until `stop` is set; then drains and persists.
pub fn run(startup: Startup, stop: &AtomicBool) -> Result<(), ServiceError> {
    let Startup { config, cameras, nominal } = startup;
    let sizes: Vec<ImageSize> =
        cameras.iter().map(|c| ImageSize { width: c.width, height: c.height }).collect();
    let joints = config.can.joints.len();
    let supervisor = Supervisor::open(&config, cameras, nominal)?;
    let node = IpcNode::new(&config.ipc, "ecoselfd")?;
    let encoders = CanEncoderDriver::new(config.can.clone())?;
    let detections =
        DetectionSubscriber::new(&node, DetectionValidator::new(&sizes, config.alignment.max_future_ns()))?;
    // The model service takes one publisher: a second daemon on the same placement is
    // refused here, before it publishes anything.
    let model_pub = ModelPublisher::new(&node).map_err(|source| {
        if source.detail.contains("ExceedsMaxSupportedPublishers") {
            ServiceError::PrefixInUse {
                prefix: config.ipc.prefix.clone(),
                root: config.ipc.root_path.clone(),
                source,
            }
        } else {
            source.into()
        }
    })?;
    let status_pub = LatestPublisher::<DaemonStatus>::new(&node, service_names::STATUS)?;
    let needs_pub = LatestPublisher::<CalibrationNeeds>::new(&node, service_names::NEEDS)?;
    // Predictions are answered on a thread of their own as each request arrives; the loop
    // only hands it a new predictor when the active model changes.
    let predictions = PredictionService::spawn(
        &config.ipc,
        "ecoselfd-predictions",
        predictor(&supervisor),
        config.prediction.placement(),
    )?;
    let commands = CommandServer::new(&node)?;
    let tools = ToolServer::new(&node)?;
    let mut l =
        DaemonLoop::new(supervisor, config.alignment, joints, sizes.len(), encoders, detections, model_pub);
    // The resumed model is published by the first tick (its `Activated` event), once.
    let watchdog = sd_notify::watchdog_enabled().is_some();
    notify(&[NotifyState::Ready, NotifyState::Status(&format!("{:?}", l.supervisor().state()))]);
    tracing::info!(state = ?l.supervisor().state(), watchdog, "ecoselfd ready");
    let mut last_status = Instant::now() - STATUS_EVERY;
    let mut last_sweep = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        let events = l.paced_tick(TICK);
        if events.iter().any(|e| matches!(e, Event::Activated { .. })) {
            predictions.set_predictor(predictor(l.supervisor()));
        }
        if events.iter().any(|e| matches!(e, Event::Transition { .. })) {
            notify(&[NotifyState::Status(&format!("{:?}", l.supervisor().state()))]);
        }
        let served = commands.serve_pending(|kind, expected| {
            let o = l.execute(kind, expected);
            // The reply says which model is active: from now on predictions come from it.
            if o.status == CommandStatus::Ok {
                predictions.set_predictor(predictor(l.supervisor()));
            }
            o
        });
        if let Err(e) = served {
            l.io_errors += 1;
            tracing::warn!(error = %e, "command server");
        }
        let served = tools.serve_pending(|expected, mass_kg| {
            let (status, active) = l.tool(expected, mass_kg, monotonic_ns());
            if status == ToolStatus::Ok {
                predictions.set_predictor(predictor(l.supervisor()));
            }
            (status, active)
        });
        if let Err(e) = served {
            l.io_errors += 1;
            tracing::warn!(error = %e, "tool server");
        }
        let ticks = [l.sink().tick(), status_pub.tick(), needs_pub.tick()];
        // Also at every tick with events: a recording then holds the sample count at which
        // each estimation result took effect (`estimations_finished`), for `ecoself replay`.
        if !events.is_empty() || last_status.elapsed() >= STATUS_EVERY {
            last_status = Instant::now();
            let published = [status_pub.publish(&l.status(monotonic_ns())), needs_pub.publish(&l.needs())];
            for r in ticks.into_iter().chain(published) {
                if let Err(e) = r {
                    l.io_errors += 1;
                    tracing::warn!(error = %e, "publishing");
                }
            }
            if watchdog {
                notify(&[NotifyState::Watchdog]);
            }
        }
        if last_sweep.elapsed() >= DEAD_NODE_SWEEP {
            last_sweep = Instant::now();
            let removed = node.cleanup_dead_nodes();
            if removed > 0 {
                tracing::warn!(removed, "removed the iceoryx2 resources of crashed peer processes");
            }
        }
    }
    notify(&[NotifyState::Stopping]);
    tracing::info!("stopping: draining the estimator and persisting the buffer");
    l.drain(DRAIN_GRACE)?;
    Ok(())
}
