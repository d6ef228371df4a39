//! `ecoself record --config ecoselfd.toml`: records what a running daemon sees and says, as
//! a process of its own beside it. It opens the daemon's CAN interface with the daemon's
//! kernel filters (a second raw socket gets every frame the daemon's gets, stamped by the same
//! kernel clock), taps the detection service as a second subscriber (frames unvalidated: the
//! replay validates them as the daemon did) and subscribes to the daemon's status, needs and
//! model. Nothing here is in the daemon's loop, so recording cannot slow the daemon down.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use drivers::can::{CanConfig, CanFrameReader, FrameDecoder};
use drivers::clock::monotonic_ns;
use drivers::ipc::{DetectionTap, IpcConfig, IpcNode, LatestSubscriber};
use recording::{Recorder, RecorderOptions, TopicCounts};
use shm_types::{service_names, CalibrationNeeds, DaemonStatus, ModelSnapshot};

/// A crash of the recorder loses at most this much: the open chunk is written this often.
const FLUSH_EVERY: Duration = Duration::from_secs(1);
/// The loop's period: everything that arrived is read every 2 ms. CAN frames wait in the
/// socket's queue with their kernel stamps and detections in the subscriber buffer, so a
/// batch loses nothing; the status service keeps one value and the daemon publishes one at
/// most every 5 ms (a tick), so none is missed. Waking per CAN frame instead took most of
/// the recorder's CPU.
const PERIOD: Duration = Duration::from_millis(2);

/// The parts of the daemon's configuration the recorder needs: its CAN interface and
/// joints (for the kernel filters) and its iceoryx2 placement. The rest of the file is the
/// daemon's to check (`ecoselfd --check-config`).
#[derive(serde::Deserialize)]
struct DaemonConfig {
    can: CanConfig,
    #[serde(default)]
    ipc: IpcConfig,
}

/// What a recording run wrote and what it could not see.
pub struct LiveSummary {
    pub files: Vec<PathBuf>,
    pub counts: TopicCounts,
    /// CAN frames the kernel dropped on the recorder's full socket queue.
    pub can_dropped: u64,
    /// Detections missing from the cameras' sequence numbers.
    pub detections_lost: u64,
    /// Wall-clock time recorded and the process's CPU time meanwhile (user + system), s.
    pub wall_s: f64,
    pub cpu_s: f64,
}

/// This process's CPU time so far (user + system), s.
fn cpu_seconds() -> f64 {
    // SAFETY: getrusage fills the zeroed struct it is given.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) };
    let secs = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    secs(u.ru_utime) + secs(u.ru_stime)
}

/// Records until `stop` is set or `duration` has passed.
pub fn record_live(
    config_path: &Path,
    out: &Path,
    options: RecorderOptions,
    duration: Option<Duration>,
    stop: &AtomicBool,
) -> Result<LiveSummary> {
    let text = std::fs::read_to_string(config_path).with_context(|| config_path.display().to_string())?;
    let table: toml::Table =
        toml::from_str(&text).with_context(|| format!("{}: not TOML", config_path.display()))?;
    let mut picked = toml::Table::new();
    for key in ["can", "ipc"] {
        if let Some(v) = table.get(key) {
            picked.insert(key.into(), v.clone());
        }
    }
    let config: DaemonConfig = picked
        .try_into()
        .with_context(|| format!("{}: the [can] and [ipc] tables", config_path.display()))?;
    let filters = FrameDecoder::from_config(&config.can)
        .with_context(|| format!("{}: [can]", config_path.display()))?
        .kernel_filters();
    let mut metadata = options.metadata.clone();
    metadata.insert("source".into(), "ecoself record (live)".into());
    metadata.insert("interface".into(), config.can.interface.clone());
    metadata.insert("config".into(), config_path.display().to_string());
    // The configuration and the files it names travel with the recording, so it replays as
    // the daemon ran (`ecoselfd replay` without --config).
    metadata.insert("config_toml".into(), text.clone());
    for (key, entry) in [("cameras_file", "cameras_json"), ("nominal_model", "nominal_model_json")] {
        if let Some(p) = table.get(key).and_then(|v| v.as_str()) {
            let content = std::fs::read_to_string(p)
                .with_context(|| format!("{}: {key} {p}", config_path.display()))?;
            metadata.insert(entry.into(), content);
        }
    }
    let mut can = CanFrameReader::new(config.can, filters);
    let node = IpcNode::new(&config.ipc, "ecoself-record").context("opening iceoryx2")?;
    let mut detections = DetectionTap::new(&node)?;
    let status = LatestSubscriber::<DaemonStatus>::new(&node, service_names::STATUS)?;
    let needs = LatestSubscriber::<CalibrationNeeds>::new(&node, service_names::NEEDS)?;
    let model = LatestSubscriber::<ModelSnapshot>::new(&node, service_names::MODEL)?;
    let mut rec = Recorder::create(out, RecorderOptions { metadata, ..options })?;
    // The socket is open (and its first frames recorded) before the recorder says it runs.
    let mut failed = None;
    can.poll(Duration::ZERO, |f| {
        if failed.is_none() {
            failed = rec.can(&f).err();
        }
    });
    eprintln!("ecoself: recording {} and the daemon's services to {}", can.interface(), out.display());
    let (started, cpu_start) = (Instant::now(), cpu_seconds());
    let mut flushed = Instant::now();
    while !stop.load(Ordering::Relaxed) && duration.is_none_or(|d| started.elapsed() < d) {
        let woke = Instant::now();
        can.poll(Duration::ZERO, |f| {
            if failed.is_none() {
                failed = rec.can(&f).err();
            }
        });
        detections.poll(|d| {
            if failed.is_none() {
                failed = rec.detections(monotonic_ns(), d).err();
            }
        })?;
        if let Some(s) = status.latest()? {
            rec.status(monotonic_ns(), &s)?;
        }
        if let Some(n) = needs.latest()? {
            rec.needs(monotonic_ns(), &n)?;
        }
        if let Some(m) = model.latest()? {
            rec.model(monotonic_ns(), &m)?;
        }
        if let Some(e) = failed.take() {
            return Err(e.into());
        }
        if flushed.elapsed() >= FLUSH_EVERY {
            flushed = Instant::now();
            rec.flush()?;
        }
        if let Some(rest) = PERIOD.checked_sub(woke.elapsed()) {
            std::thread::sleep(rest);
        }
    }
    let counts = rec.counts();
    let files = rec.finish()?;
    Ok(LiveSummary {
        files,
        counts,
        can_dropped: can.counters().can_rx_overflow,
        detections_lost: detections.lost(),
        wall_s: started.elapsed().as_secs_f64(),
        cpu_s: cpu_seconds() - cpu_start,
    })
}

/// Records until SIGINT/SIGTERM (or `duration_s`), then closes the file and prints what
/// was recorded.
pub fn run(config: &Path, out: &Path, split_mb: u64, duration_s: Option<f64>) -> Result<()> {
    let stop = crate::stop::on_sigint_or_sigterm();
    let duration = match duration_s {
        Some(s) if s.is_finite() && s > 0.0 => Some(Duration::from_secs_f64(s)),
        Some(s) => anyhow::bail!("--duration-s {s}: want a positive number of seconds"),
        None => None,
    };
    if split_mb == 0 {
        anyhow::bail!("--split-mb 0: want a size in MB");
    }
    let options = RecorderOptions { split_bytes: Some(split_mb << 20), ..Default::default() };
    let s = record_live(config, out, options, duration, stop)?;
    let c = s.counts;
    crate::stdout::outln!(
        "{}: can {}, detections {}, status {}, needs {}, model {}",
        s.files.iter().map(|f| f.display().to_string()).collect::<Vec<_>>().join(", "),
        c.can,
        c.detections,
        c.status,
        c.needs,
        c.model
    );
    crate::stdout::outln!(
        "not recorded: {} CAN frames dropped by the kernel, {} detections missing from the cameras' sequences",
        s.can_dropped,
        s.detections_lost
    );
    crate::stdout::outln!(
        "recorder CPU: {:.2} s in {:.1} s ({:.2} % of a core)",
        s.cpu_s,
        s.wall_s,
        100.0 * s.cpu_s / s.wall_s.max(1e-9)
    );
    Ok(())
}
