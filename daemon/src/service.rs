//! `ecoselfd` as a service: the configuration's files checked at start, the real drivers
//! (SocketCAN encoders, iceoryx2 detections, model/status/needs publishers, prediction and
//! command servers) opened, and the loop run until SIGTERM, with systemd notified of readiness, status and
//! liveness (`sd_notify`: READY, STATUS, WATCHDOG, STOPPING).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use calib::camera::Camera;
use calib::formats::json::{parse_cameras, parse_model, ModelFile};
use drivers::can::CanEncoderDriver;
use drivers::clock::monotonic_ns;
use drivers::ipc::{
    CommandServer, DetectionSubscriber, DetectionValidator, ImageSize, IpcNode, LatestPublisher,
    ModelPublisher, PredictionServer, Predictor,
};
use sd_notify::NotifyState;
use shm_types::{
    service_names, CalibrationNeeds, CommandStatus, DaemonStatus, PredictionReply, PredictionStatus,
    MAX_CAMERAS,
};

use crate::config::{Config, ConfigError};
use crate::run::DaemonLoop;
use crate::snapshot::ModelPredictor;
use crate::supervisor::{Event, Supervisor};

/// Loop period (`DaemonLoop::paced_tick`).
const TICK: Duration = Duration::from_millis(5);
/// Status (and calibration needs) publication interval.
const STATUS_EVERY: Duration = Duration::from_millis(100);
/// Detections may lead the host clock by this much.
const MAX_FUTURE_NS: u64 = 50_000_000;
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
    #[error("can: {0}")]
    Can(#[from] drivers::can::ConfigError),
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
        let config = Config::load(path)?;
        let read = |p: &Path| {
            std::fs::read_to_string(p)
                .map_err(|e| ServiceError::File { path: p.into(), reason: e.to_string() })
        };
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
        Ok(Startup { config, cameras, nominal })
    }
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
    let _ = sd_notify::notify(false, state);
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
    let detections = DetectionSubscriber::new(&node, DetectionValidator::new(&sizes, MAX_FUTURE_NS))?;
    let model_pub = ModelPublisher::new(&node)?;
    let status_pub = LatestPublisher::<DaemonStatus>::new(&node, service_names::STATUS)?;
    let needs_pub = LatestPublisher::<CalibrationNeeds>::new(&node, service_names::NEEDS)?;
    let mut server = PredictionServer::new(&node, predictor(&supervisor))?;
    let commands = CommandServer::new(&node)?;
    let mut l =
        DaemonLoop::new(supervisor, config.alignment, joints, sizes.len(), encoders, detections, model_pub);
    // The resumed model is published by the first tick (its `Activated` event), once.
    let mut watchdog_us = 0;
    let watchdog = sd_notify::watchdog_enabled(false, &mut watchdog_us);
    notify(&[NotifyState::Ready, NotifyState::Status(&format!("{:?}", l.supervisor().state()))]);
    tracing::info!(state = ?l.supervisor().state(), watchdog, "ecoselfd ready");
    let mut last_status = Instant::now() - STATUS_EVERY;
    let mut last_sweep = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        let events = l.paced_tick(TICK);
        if events.iter().any(|e| matches!(e, Event::Activated { .. })) {
            server.set_predictor(predictor(l.supervisor()));
        }
        if events.iter().any(|e| matches!(e, Event::Transition { .. })) {
            notify(&[NotifyState::Status(&format!("{:?}", l.supervisor().state()))]);
        }
        if let Err(e) = server.serve_pending() {
            l.io_errors += 1;
            tracing::warn!(error = %e, "prediction server");
        }
        let served = commands.serve_pending(|kind, expected| {
            let o = l.execute(kind, expected);
            // The reply says which model is active: from now on predictions come from it.
            if o.status == CommandStatus::Ok {
                server.set_predictor(predictor(l.supervisor()));
            }
            o
        });
        if let Err(e) = served {
            l.io_errors += 1;
            tracing::warn!(error = %e, "command server");
        }
        let ticks = [l.sink().tick(), status_pub.tick(), needs_pub.tick()];
        if last_status.elapsed() >= STATUS_EVERY {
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
