//! The daemon's one TOML configuration file: parsed strictly (unknown keys refused at every
//! level) and range-checked, so a typo or an impossible setting stops the service at start
//! with the key and the reason instead of producing a silently wrong calibration.

use std::path::{Path, PathBuf};

use calib::kinematics::Loads;
use drivers::can::CanConfig;
use drivers::ipc::IpcConfig;
use drivers::placement::ThreadPlacement;
use nalgebra::Vector3;
use serde::Deserialize;

/// Everything `ecoselfd` is configured with.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// Where active/previous/candidate models and the sample buffer are kept.
    pub state_dir: PathBuf,
    /// Cameras JSON (`docs/formats.md`) with the cameras' calibration the daemon starts from;
    /// one entry per camera id, image sizes included.
    pub cameras_file: PathBuf,
    /// Optional model JSON to start monitoring from instead of calibrating from scratch.
    #[serde(default)]
    pub nominal_model: Option<PathBuf>,
    /// The joint encoders on CAN (one `[[can.joints]]` per joint, in chain order).
    pub can: CanConfig,
    /// iceoryx2 placement.
    #[serde(default)]
    pub ipc: IpcConfig,
    #[serde(default)]
    pub alignment: AlignmentConfig,
    #[serde(default)]
    pub buffer: BufferConfig,
    #[serde(default)]
    pub calibration: CalibrationConfig,
    #[serde(default)]
    pub drift: DriftConfig,
    #[serde(default)]
    pub promotion: PromotionConfig,
    #[serde(default)]
    pub prediction: PredictionConfig,
}

/// Fewest kept frames for a latency estimate (`crate::latency`). Each moving frame alone pins the latency to about a
/// tenth of a millisecond; what limits the estimate is the model's pose-dependent error,
/// which averages out only over many poses and directions of motion: at 60 Hz a move leaves
/// about three refused frames, so 40 span more than ten moves.
pub const MIN_LATENCY_OBSERVATIONS: usize = 40;

/// How detections are matched with encoder readings.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AlignmentConfig {
    /// Camera capture time minus the encoder time of the same instant (ns): subtracted from
    /// each capture time before interpolating the joints. With `estimate_latency` the
    /// starting value and the centre of the search.
    pub camera_latency_ns: i64,
    /// Estimate the latency from the frames taken while the arm moves (`crate::latency`) and
    /// use the estimate instead of `camera_latency_ns` once one is good enough.
    pub estimate_latency: bool,
    /// The estimate searches `camera_latency_ns ± latency_search_ns` (ns).
    pub latency_search_ns: u64,
    /// Moving frames kept for the estimate (with the encoder readings around each, see
    /// `crate::latency` for the memory this takes).
    pub latency_observations: usize,
    /// Longest gap between the two encoder readings bracketing a capture time (ns); a
    /// longer gap means a stalled bus and the detection is not used.
    pub max_encoder_gap_ns: u64,
    /// Fastest joint motion at which a sample is still taken (motor rad/s): motion blur and
    /// timing error grow with speed.
    pub max_joint_speed_rad_s: f64,
    /// Joint speed is measured over this window centred on the capture time (ns), long
    /// enough that one encoder count of jitter does not read as motion.
    pub speed_window_ns: u64,
    /// Detections of the different cameras within this time of each other form one sample.
    pub camera_sync_ns: u64,
    /// Marker id of the end-effector; `None` takes the first marker of a frame.
    pub marker_id: Option<u32>,
    /// A joint has reversed once its reading goes this far (motor rad) back from its last
    /// extreme (`crate::approach`): above the encoder's noise at rest, below a backlash
    /// deadband.
    pub reversal_rad: f64,
}

impl AlignmentConfig {
    /// How far ahead of the host clock a detection's capture time may be before it is
    /// refused as a clock error (`det_time_future`): 50 ms of clock noise beyond the latest
    /// the latency may put it, `camera_latency_ns` and, when estimated, the search around
    /// it. A fixed 50 ms refused half the frames of a camera stamping 50 ms late with 1 ms of
    /// jitter, and its first calibration never came (`daemon/tests/latency_mock.rs`).
    pub fn max_future_ns(&self) -> u64 {
        let search = if self.estimate_latency { self.latency_search_ns } else { 0 };
        CLOCK_NOISE_NS + u64::try_from(self.camera_latency_ns).unwrap_or(0) + search
    }
}

/// Clock noise a detection's stamp may show beyond its latency (ns).
const CLOCK_NOISE_NS: u64 = 50_000_000;

impl Default for AlignmentConfig {
    fn default() -> Self {
        Self {
            camera_latency_ns: 0,
            estimate_latency: false,
            latency_search_ns: 100_000_000,
            latency_observations: 300,
            max_encoder_gap_ns: 20_000_000,
            max_joint_speed_rad_s: 0.05,
            speed_window_ns: 20_000_000,
            camera_sync_ns: 2_000_000,
            marker_id: None,
            reversal_rad: 2e-3,
        }
    }
}

/// The bounded sample buffer.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BufferConfig {
    /// Most samples kept.
    pub capacity: usize,
    /// Write the buffer to the state directory after this many new samples.
    pub persist_every: usize,
}

impl Default for BufferConfig {
    fn default() -> Self {
        Self { capacity: 2000, persist_every: 50 }
    }
}

/// Calibration from scratch (the paper's CPA protocol, detected in the stream).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CalibrationConfig {
    /// Motor readings of the home pose; `None` takes the first sample's.
    pub home_q: Option<Vec<f64>>,
    /// A joint farther than this from home (motor rad) has moved; also what keeps
    /// consecutive samples one pose for the drift monitor.
    pub still_tolerance_rad: f64,
    /// Arc samples needed per joint before calibrating.
    pub arc_samples: usize,
    /// `[low, high]` motor readings (rad) each joint's arc should sweep, for the poses the
    /// daemon asks a controller to drive (`ecoself/needs`); `None`: home ± 0.5 rad.
    pub arc_limits_rad: Option<Vec<[f64; 2]>>,
    /// Samples off the arcs (several joints moved) needed as well: the most a first
    /// calibration waits for.
    pub random_samples: usize,
    /// With a value > 0: once the arcs are in, provisional fits every few samples; the first
    /// whose own predicted pixel σ over the workspace is at most this (px), and whose
    /// predictions moved from the last fit's by no more than this, becomes model 1,
    /// and until then `ecoself/needs` proposes the pose it is least sure of
    /// (`daemon::proposal`). 0: off, model 1 after `random_samples`.
    pub target_sigma_px: f64,
    /// Detection noise (px) assumed by the drift test and the promotion gate.
    pub pixel_sigma_px: f64,
    /// Hold the full-model fit to the configured cameras by a chessboard calibration's
    /// uncertainty (`calib::pipeline::CameraPrior::Chessboard`): without it the depth scale
    /// is weakly observed from an arm's small workspace and the 3D error grows.
    pub camera_prior: bool,
    /// Parameters never estimated (see `calib::model::resolve_pins`).
    pub pins: Vec<String>,
    /// Learn each joint's backlash deadband (`calib::pipeline::Options::backlash`), from
    /// the side each sample's readings were approached from (`alignment.reversal_rad`).
    pub backlash: bool,
    /// The mass of the link each joint moves (kg), one per joint: with `gravity_down`, learn
    /// each joint's compliance under gravity (`calib::pipeline::Options::compliance`).
    /// Empty: off.
    pub link_masses_kg: Vec<f64>,
    /// The mass at the tool point (kg) with the compliance.
    pub tool_mass_kg: f64,
    /// The direction gravity pulls in, in the model's world frame (camera 1's, as the
    /// cameras file gives it); any length, normalised. Needed with `link_masses_kg`.
    pub gravity_down: Option<[f64; 3]>,
}

impl CalibrationConfig {
    /// The masses the compliance bends under, if configured.
    pub fn loads(&self) -> Option<Loads> {
        let down = Vector3::from(self.gravity_down?);
        (!self.link_masses_kg.is_empty()).then(|| Loads {
            link_masses: self.link_masses_kg.clone(),
            tool_mass: self.tool_mass_kg,
            down: down / down.norm(),
        })
    }
}

impl Default for CalibrationConfig {
    fn default() -> Self {
        Self {
            home_q: None,
            still_tolerance_rad: 1e-3,
            arc_samples: 15,
            arc_limits_rad: None,
            random_samples: 100,
            target_sigma_px: 0.0,
            pixel_sigma_px: 0.5,
            camera_prior: true,
            pins: Vec::new(),
            backlash: false,
            link_masses_kg: Vec::new(),
            tool_mass_kg: 0.0,
            gravity_down: None,
        }
    }
}

/// Drift detection (CUSUM on normalised pixel residuals, `calib::drift`).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DriftConfig {
    /// Mean number of poses of an unchanged robot between false alarms (the samples of one
    /// rest count once, `calib::drift`).
    pub false_alarm_interval: f64,
}

impl Default for DriftConfig {
    fn default() -> Self {
        Self { false_alarm_interval: 1e6 }
    }
}

/// When an adapted candidate replaces the active model.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PromotionConfig {
    /// Samples (poses, `daemon::poses`) after the change point the adaptation trains on.
    /// 20 was chosen when a sample was a camera frame: 12 of them were only 3–4 poses, and
    /// the adapted model then predicted up to 2.6× worse than the same adaptation started
    /// from the truth (8 seeds; 20 frames: at most 1.10×). 20 poses carry more than that;
    /// how few poses suffice is not yet measured. With 6 held out and the alarm within 10,
    /// promotion comes within 30 poses of the change.
    pub train_samples: usize,
    /// Most recent samples after those, held out to judge the candidate.
    pub holdout_samples: usize,
    /// Held-out median pixel error of the candidate may be at most this multiple of its
    /// training one (larger means it fits the training samples but not the robot:
    /// inconsistent).
    pub max_holdout_ratio: f64,
    /// Hold a passing candidate for a human (`ecoself approve`) instead of promoting it.
    pub require_approval: bool,
}

impl Default for PromotionConfig {
    fn default() -> Self {
        Self { train_samples: 20, holdout_samples: 6, max_holdout_ratio: 3.0, require_approval: false }
    }
}

/// How the thread that answers prediction requests is scheduled.
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PredictionConfig {
    /// SCHED_FIFO priority (1–99) of the prediction thread alone, 0 for the normal
    /// scheduler. A controller that asks every cycle waits for the reply, so on a busy
    /// computer the reply must not queue behind the estimator or other programs; the
    /// estimator and the loop stay at normal priority, so a long fit cannot starve the
    /// machine. Under systemd it takes a drop-in (docs/daemon.md, "Real-time predictions").
    pub realtime_priority: u8,
    /// The CPUs the prediction thread alone runs on (empty: wherever the process may). A
    /// controller pinned to an isolated core gets its replies fastest from a thread on
    /// that core: the reply then wakes it without waking another CPU.
    pub cpus: Vec<usize>,
}

impl PredictionConfig {
    /// The prediction thread's scheduling.
    pub fn placement(&self) -> ThreadPlacement {
        ThreadPlacement {
            fifo_priority: (self.realtime_priority > 0).then_some(self.realtime_priority),
            cpus: self.cpus.clone(),
        }
    }
}

/// Why a configuration was refused.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("{path}: {key}: {reason}")]
    Invalid { path: PathBuf, key: String, reason: String },
}

/// The key a TOML error is about (`drift.false_alarm_interval`; the table for a missing key)
/// and the reason on one line with its line number: the parser's own message spans several
/// lines with a source excerpt, and the service's log and `--check-config` print one
/// `FILE: key: reason` line.
fn locate(text: &str, e: &toml::de::Error) -> (String, String) {
    let message = e.message().lines().map(str::trim).filter(|l| !l.is_empty()).collect::<Vec<_>>().join("; ");
    let Some(span) = e.span() else { return ("(file)".into(), message) };
    let start = span.start.min(text.len());
    let line_no = text[..start].matches('\n').count() + 1;
    let before = &text[..start];
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    let line = text[line_start..].lines().next().unwrap_or("").trim();
    let table = before[..line_start]
        .lines()
        .rev()
        .map(str::trim)
        .find(|l| l.starts_with('['))
        .map(|l| l.trim_matches(|c| c == '[' || c == ']').trim().to_string());
    let key = match line.split_once('=') {
        _ if line.starts_with('[') => line.trim_matches(|c| c == '[' || c == ']').trim().to_string(),
        Some((k, _)) => {
            let k = k.trim().trim_matches('"');
            table.map_or_else(|| k.to_string(), |t| format!("{t}.{k}"))
        }
        None => table.unwrap_or_else(|| "(top level)".into()),
    };
    (key, format!("{message} (line {line_no})"))
}

impl Config {
    /// Reads, parses and validates the file at `path`.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| ConfigError::Read { path: path.into(), source })?;
        Config::parse(&text, path)
    }

    /// Parses and validates `text` (`path` names it in errors).
    pub fn parse(text: &str, path: &Path) -> Result<Config, ConfigError> {
        let config: Config = toml::from_str(text).map_err(|e| {
            let (key, reason) = locate(text, &e);
            ConfigError::Invalid { path: path.into(), key, reason }
        })?;
        config.validate().map_err(|(key, reason)| ConfigError::Invalid { path: path.into(), key, reason })?;
        Ok(config)
    }

    /// Range checks; the error names the key.
    fn validate(&self) -> Result<(), (String, String)> {
        let bad = |key: &str, reason: String| Err((key.to_string(), reason));
        if let Err(e) = self.can.validate() {
            return Err(("can".into(), e.to_string()));
        }
        let joints = self.can.joints.len();
        // iceoryx2 puts the prefix into file names under /dev/shm and `ipc.root_path`.
        let prefix = &self.ipc.prefix;
        if prefix.is_empty()
            || prefix.len() > 64
            || !prefix.chars().all(|c| c.is_ascii_alphanumeric() || "_-.".contains(c))
        {
            return bad(
                "ipc.prefix",
                format!(
                    "must be 1..=64 characters of A-Z a-z 0-9 _ - . (a file name prefix), got {prefix:?}"
                ),
            );
        }
        let a = &self.alignment;
        if a.camera_latency_ns.unsigned_abs() > 1_000_000_000 {
            return bad(
                "alignment.camera_latency_ns",
                format!("must be within ±1 s, got {}", a.camera_latency_ns),
            );
        }
        // The aligner keeps 2 s of readings; a frame's window (twice the search) must fit.
        if !(1_000_000..=500_000_000).contains(&a.latency_search_ns) {
            return bad(
                "alignment.latency_search_ns",
                format!("must be 1 ms..500 ms, got {}", a.latency_search_ns),
            );
        }
        let min = MIN_LATENCY_OBSERVATIONS;
        if !(min..=100_000).contains(&a.latency_observations) {
            return bad(
                "alignment.latency_observations",
                format!("must be {min}..=100000 (an estimate needs {min}), got {}", a.latency_observations),
            );
        }
        if !(1_000..=1_000_000_000).contains(&a.max_encoder_gap_ns) {
            return bad(
                "alignment.max_encoder_gap_ns",
                format!("must be 1 µs..1 s, got {}", a.max_encoder_gap_ns),
            );
        }
        if !(a.max_joint_speed_rad_s.is_finite() && a.max_joint_speed_rad_s > 0.0) {
            return bad(
                "alignment.max_joint_speed_rad_s",
                format!("must be > 0, got {}", a.max_joint_speed_rad_s),
            );
        }
        if !(1_000..=500_000_000).contains(&a.speed_window_ns) {
            return bad(
                "alignment.speed_window_ns",
                format!("must be 1 µs..500 ms, got {}", a.speed_window_ns),
            );
        }
        if a.camera_sync_ns > 100_000_000 {
            return bad("alignment.camera_sync_ns", format!("must be ≤ 100 ms, got {}", a.camera_sync_ns));
        }
        if !(a.reversal_rad.is_finite() && a.reversal_rad > 0.0 && a.reversal_rad <= 0.1) {
            return bad("alignment.reversal_rad", format!("must be in (0, 0.1] rad, got {}", a.reversal_rad));
        }
        let b = &self.buffer;
        if !(100..=1_000_000).contains(&b.capacity) {
            return bad("buffer.capacity", format!("must be 100..=1000000 samples, got {}", b.capacity));
        }
        if b.persist_every == 0 {
            return bad("buffer.persist_every", "must be ≥ 1".into());
        }
        let c = &self.calibration;
        if let Some(h) = &c.home_q {
            if h.len() != joints {
                return bad("calibration.home_q", format!("{} readings for {joints} joints", h.len()));
            }
            if h.iter().any(|v| !v.is_finite()) {
                return bad("calibration.home_q", "readings must be finite".into());
            }
        }
        if !(c.still_tolerance_rad.is_finite() && c.still_tolerance_rad > 0.0) {
            return bad(
                "calibration.still_tolerance_rad",
                format!("must be > 0, got {}", c.still_tolerance_rad),
            );
        }
        if c.arc_samples < 3 {
            return bad(
                "calibration.arc_samples",
                format!("a circle needs ≥ 3 points, got {}", c.arc_samples),
            );
        }
        if let Some(l) = &c.arc_limits_rad {
            if l.len() != joints {
                return bad("calibration.arc_limits_rad", format!("{} ranges for {joints} joints", l.len()));
            }
            if let Some((j, [lo, hi])) =
                l.iter().enumerate().find(|(_, [lo, hi])| !(lo < hi && lo.is_finite() && hi.is_finite()))
            {
                return bad(
                    "calibration.arc_limits_rad",
                    format!("joint {}: [{lo}, {hi}] is not a finite range with low < high", j + 1),
                );
            }
        }
        if c.arc_samples * joints + c.random_samples > b.capacity {
            return bad(
                "calibration.random_samples",
                format!(
                    "{} arc + {} random samples do not fit buffer.capacity {}",
                    c.arc_samples * joints,
                    c.random_samples,
                    b.capacity
                ),
            );
        }
        if !(c.target_sigma_px.is_finite() && c.target_sigma_px >= 0.0) {
            return bad(
                "calibration.target_sigma_px",
                format!("must be ≥ 0 (0: off), got {}", c.target_sigma_px),
            );
        }
        if !(c.pixel_sigma_px.is_finite() && c.pixel_sigma_px > 0.0) {
            return bad("calibration.pixel_sigma_px", format!("must be > 0, got {}", c.pixel_sigma_px));
        }
        match (c.link_masses_kg.is_empty(), c.gravity_down) {
            (true, None) if c.tool_mass_kg == 0.0 => {}
            (true, _) => {
                return bad(
                    "calibration.link_masses_kg",
                    "gravity_down and tool_mass_kg are for the compliance, which needs the link masses"
                        .into(),
                )
            }
            (false, None) => {
                return bad(
                    "calibration.gravity_down",
                    "the link masses need the direction gravity pulls in".into(),
                )
            }
            (false, Some(d)) => {
                let norm = Vector3::from(d).norm();
                if !(norm.is_finite() && norm > 0.0) {
                    return bad(
                        "calibration.gravity_down",
                        format!("must be a finite, non-zero direction, got {d:?}"),
                    );
                }
            }
        }
        if let Some(Err(f)) = c.loads().map(|l| l.check(joints)) {
            let key = match f.field.split('[').next() {
                Some("link_masses") => "calibration.link_masses_kg",
                Some("tool_mass") => "calibration.tool_mass_kg",
                _ => "calibration.gravity_down",
            };
            let index = f.field.find('[').map_or("", |i| &f.field[i..]);
            return bad(key, format!("{index}{}{}", if index.is_empty() { "" } else { " " }, f.reason));
        }
        if !(self.drift.false_alarm_interval.is_finite() && self.drift.false_alarm_interval >= 100.0) {
            return bad(
                "drift.false_alarm_interval",
                format!("must be ≥ 100 samples, got {}", self.drift.false_alarm_interval),
            );
        }
        let p = &self.promotion;
        if p.train_samples < 4 {
            return bad("promotion.train_samples", format!("must be ≥ 4, got {}", p.train_samples));
        }
        if p.holdout_samples < 2 {
            return bad("promotion.holdout_samples", format!("must be ≥ 2, got {}", p.holdout_samples));
        }
        if !(p.max_holdout_ratio.is_finite() && p.max_holdout_ratio >= 1.0) {
            return bad("promotion.max_holdout_ratio", format!("must be ≥ 1, got {}", p.max_holdout_ratio));
        }
        if self.prediction.realtime_priority > 99 {
            return bad(
                "prediction.realtime_priority",
                format!(
                    "SCHED_FIFO priorities are 1..=99 (0: off), got {}",
                    self.prediction.realtime_priority
                ),
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) const MINIMAL: &str = r#"
state_dir = "/var/lib/ecoself"
cameras_file = "/etc/ecoself/cameras.json"
[can]
interface = "vcan0"
[[can.joints]]
protocol = "odrive"
node_id = 1
[[can.joints]]
protocol = "odrive"
node_id = 2
"#;

    fn parse(text: &str) -> Result<Config, ConfigError> {
        Config::parse(text, Path::new("test.toml"))
    }

    #[test]
    fn minimal_file_takes_defaults() {
        let c = parse(MINIMAL).unwrap();
        assert_eq!(c.can.joints.len(), 2);
        assert_eq!(c.buffer, BufferConfig::default());
        assert_eq!(c.ipc, IpcConfig::default());
        assert!(!c.alignment.estimate_latency, "latency estimation is opt-in");
        let c = parse(&format!(
            "{MINIMAL}\n[alignment]\nestimate_latency = true\nlatency_search_ns = 50000000\n"
        ))
        .unwrap();
        assert!(c.alignment.estimate_latency);
        assert_eq!(c.alignment.latency_search_ns, 50_000_000);
    }

    #[test]
    fn the_extended_model_is_off_unless_configured_and_its_masses_are_the_estimators() {
        let c = parse(MINIMAL).unwrap();
        assert!(!c.calibration.backlash && c.calibration.loads().is_none());
        let text = format!(
            "{MINIMAL}\n[calibration]\nbacklash = true\nlink_masses_kg = [0.3, 0.2]\ntool_mass_kg = 0.5\ngravity_down = [0.0, 9.81, 0.0]\n"
        );
        let c = parse(&text).unwrap();
        assert!(c.calibration.backlash);
        let loads = c.calibration.loads().expect("configured");
        assert_eq!((loads.link_masses, loads.tool_mass), (vec![0.3, 0.2], 0.5));
        assert_eq!(loads.down, Vector3::y(), "normalised");
        let e = parse(&format!(
            "{MINIMAL}\n[calibration]\nlink_masses_kg = [0.1, -0.2]\ngravity_down = [0.0, 1.0, 0.0]\n"
        ))
        .unwrap_err()
        .to_string();
        assert!(e.ends_with("calibration.link_masses_kg: [1] must be a finite mass ≥ 0 (kg)"), "{e}");
    }

    #[test]
    fn unknown_key_is_refused_with_its_name() {
        let e = parse(&format!("{MINIMAL}\n[drift]\nfalse_alarm_intervall = 5.0\n")).unwrap_err().to_string();
        assert!(e.contains("false_alarm_intervall"), "{e}");
        let e = parse(&format!("bogus = 1\n{MINIMAL}")).unwrap_err().to_string();
        assert!(e.contains("bogus"), "{e}");
        let e = parse(&format!("{MINIMAL}\n[alignment]\nestimate_latancy = true\n")).unwrap_err().to_string();
        assert!(e.contains("estimate_latancy"), "{e}");
    }

    #[test]
    fn out_of_range_values_name_the_key() {
        for (extra, key) in [
            ("[buffer]\ncapacity = 10", "buffer.capacity"),
            ("[alignment]\nmax_joint_speed_rad_s = -1.0", "alignment.max_joint_speed_rad_s"),
            ("[alignment]\nlatency_search_ns = 2000000000", "alignment.latency_search_ns"),
            ("[alignment]\nlatency_observations = 5", "alignment.latency_observations"),
            ("[calibration]\nhome_q = [0.0]", "calibration.home_q"),
            ("[calibration]\narc_samples = 2", "calibration.arc_samples"),
            ("[calibration]\narc_limits_rad = [[0.0, 1.0]]", "calibration.arc_limits_rad"),
            ("[calibration]\narc_limits_rad = [[0.0, 1.0], [2.0, -2.0]]", "calibration.arc_limits_rad"),
            ("[calibration]\ntarget_sigma_px = -0.1", "calibration.target_sigma_px"),
            ("[calibration]\ntarget_sigma_px = nan", "calibration.target_sigma_px"),
            ("[calibration]\ntarget_sigma_px = inf", "calibration.target_sigma_px"),
            ("[alignment]\nreversal_rad = 0.0", "alignment.reversal_rad"),
            ("[calibration]\nlink_masses_kg = [0.1, 0.2]", "calibration.gravity_down"),
            ("[calibration]\ngravity_down = [0.0, 1.0, 0.0]", "calibration.link_masses_kg"),
            ("[calibration]\ntool_mass_kg = 0.4", "calibration.link_masses_kg"),
            ("[calibration]\nlink_masses_kg = [0.1]\ngravity_down = [0.0, 1.0, 0.0]", "calibration.link_masses_kg"),
            ("[calibration]\nlink_masses_kg = [0.1, -0.2]\ngravity_down = [0.0, 1.0, 0.0]", "calibration.link_masses_kg"),
            ("[calibration]\nlink_masses_kg = [0.1, 0.2]\ngravity_down = [0.0, 0.0, 0.0]", "calibration.gravity_down"),
            ("[calibration]\nlink_masses_kg = [0.1, 0.2]\ngravity_down = [0.0, nan, 0.0]", "calibration.gravity_down"),
            (
                "[calibration]\nlink_masses_kg = [0.1, 0.2]\ngravity_down = [0.0, 1.0, 0.0]\ntool_mass_kg = -1.0",
                "calibration.tool_mass_kg",
            ),
            ("[drift]\nfalse_alarm_interval = 10.0", "drift.false_alarm_interval"),
            ("[promotion]\nmax_holdout_ratio = 0.5", "promotion.max_holdout_ratio"),
            ("[prediction]\nrealtime_priority = 100", "prediction.realtime_priority"),
            ("[prediction]\nrealtime_priority = -1", "prediction.realtime_priority"),
            ("[prediction]\ncpus = [-1]", "prediction.cpus"),
            ("[prediction]\ncpus = 1", "prediction.cpus"),
            ("[ipc]\nprefix = \"\"", "ipc.prefix"),
            ("[ipc]\nprefix = \"a/b\"", "ipc.prefix"),
            (
                "[ipc]\nprefix = \"ecoself_ecoself_ecoself_ecoself_ecoself_ecoself_ecoself_ecoself_ecoself_\"",
                "ipc.prefix",
            ),
        ] {
            let e = parse(&format!("{MINIMAL}\n{extra}\n")).unwrap_err().to_string();
            assert!(e.contains(&format!("test.toml: {key}:")), "{extra}: {e}");
        }
    }

    #[test]
    fn parse_errors_are_one_line_naming_the_key() {
        for (text, start) in [
            (
                format!("{MINIMAL}\n[drift]\nfalse_alarm_intervall = 5.0\n"),
                "test.toml: drift.false_alarm_intervall: unknown field",
            ),
            (
                format!("{MINIMAL}\n[buffer]\ncapacity = \"many\"\n"),
                "test.toml: buffer.capacity: invalid type",
            ),
            (format!("bogus = 1\n{MINIMAL}"), "test.toml: bogus: unknown field"),
            (MINIMAL.replace("state_dir", "#state_dir"), "test.toml: "),
            ("state_dir = [\n".to_string(), "test.toml: "),
        ] {
            let e = parse(&text).unwrap_err().to_string();
            assert!(e.starts_with(start) && !e.contains('\n') && e.contains("(line "), "{e}");
        }
        let e = parse(&MINIMAL.replace("state_dir", "#state_dir")).unwrap_err().to_string();
        assert!(e.contains("state_dir"), "{e}");
    }

    #[test]
    fn can_errors_are_reported_under_can() {
        let text = MINIMAL.replace("node_id = 2", "node_id = 64");
        let e = parse(&text).unwrap_err().to_string();
        assert!(e.starts_with("test.toml: can:") && e.contains("joints[1]"), "{e}");
    }
}
