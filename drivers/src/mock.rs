//! In-process stand-ins for the drivers (feature `mock`): they run the real decoder and
//! validator on scripted input, so daemon-loop tests exercise the same rejection paths as the
//! real drivers without CAN or shared memory. Also the isolation helpers the iceoryx2 tests
//! share.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use shm_types::{CameraDetections, InputCounters, ModelSnapshot};

use crate::can::{CanConfig, ConfigError, FrameDecoder, JointReading, RawFrame};
use crate::clock::monotonic_ns;
use crate::ipc::{DetectionValidator, IpcConfig, IpcError};
use crate::source::{DetectionSource, EncoderSource, ModelSink};

/// Scripted CAN frames decoded by the real [`FrameDecoder`].
pub struct MockEncoderSource {
    decoder: FrameDecoder,
    frames: VecDeque<RawFrame>,
    counters: InputCounters,
}

impl MockEncoderSource {
    /// A source decoding with `config`'s mappings.
    pub fn new(config: &CanConfig) -> Result<Self, ConfigError> {
        Ok(Self {
            decoder: FrameDecoder::from_config(config)?,
            frames: VecDeque::new(),
            counters: InputCounters::default(),
        })
    }

    /// Queues a frame for the next poll.
    pub fn push(&mut self, frame: RawFrame) {
        self.frames.push_back(frame);
    }
}

impl EncoderSource for MockEncoderSource {
    /// Processes every queued frame (never waits).
    fn poll(&mut self, _timeout: Duration, out: &mut Vec<JointReading>) -> usize {
        let n = self.frames.len();
        for frame in self.frames.drain(..) {
            match self.decoder.decode(&frame, out) {
                Ok(()) => self.counters.can_decoded += 1,
                Err(r) => r.count(&mut self.counters),
            }
        }
        n
    }
    fn counters(&self) -> InputCounters {
        self.counters
    }
}

/// Scripted detection frames checked by the real [`DetectionValidator`] at the current time.
pub struct MockDetectionSource {
    validator: DetectionValidator,
    frames: VecDeque<CameraDetections>,
}

impl MockDetectionSource {
    /// A source validating with `validator`.
    pub fn new(validator: DetectionValidator) -> Self {
        Self { validator, frames: VecDeque::new() }
    }

    /// Queues a frame for the next poll.
    pub fn push(&mut self, frame: CameraDetections) {
        self.frames.push_back(frame);
    }
}

impl DetectionSource for MockDetectionSource {
    fn poll(&mut self, out: &mut Vec<CameraDetections>) -> Result<usize, IpcError> {
        let n = self.frames.len();
        for d in self.frames.drain(..) {
            if self.validator.check(&d, monotonic_ns()).is_ok() {
                out.push(d);
            }
        }
        Ok(n)
    }
    fn counters(&self) -> InputCounters {
        self.validator.counters()
    }
}

/// Records published models.
#[derive(Debug, Default)]
pub struct RecordingModelSink {
    /// Every model published, in order.
    pub published: Vec<ModelSnapshot>,
}

impl ModelSink for RecordingModelSink {
    fn publish(&mut self, model: &ModelSnapshot) -> Result<(), IpcError> {
        self.published.push(*model);
        Ok(())
    }
}

/// An iceoryx2 placement no other test or process shares: a unique prefix and a fresh root
/// directory under the system temp dir. Check [`shm_leftovers`] after dropping every port.
pub fn isolated_ipc(tag: &str) -> IpcConfig {
    static N: AtomicU64 = AtomicU64::new(0);
    let n = N.fetch_add(1, Ordering::Relaxed);
    let prefix = format!("ecoself_t{}_{n}_{tag}_", std::process::id());
    IpcConfig { root_path: std::env::temp_dir().join(format!("{prefix}root")), prefix }
}

/// Discards an [`isolated_ipc`] placement once every node and port in it is dropped, and
/// returns the files its services and nodes left behind (none, if they cleaned up).
///
/// iceoryx2 keeps one persistent segment per placement on purpose (`…node.global_mgmt`, the
/// node counter, which outlives every node); it is removed here first because the placement
/// is thrown away, so what remains is a genuine leak.
pub fn discard_isolated(config: &IpcConfig) -> Vec<String> {
    if let Ok(iox) = config.iceoryx2() {
        // SAFETY: the placement is unique to the caller (isolated_ipc) and all its nodes are
        // dropped, so no process uses the segment.
        let _ =
            unsafe { iceoryx2::testing::remove_global_mgmt_segment::<iceoryx2::prelude::ipc::Service>(&iox) };
    }
    let left = shm_leftovers(config);
    let _ = std::fs::remove_dir_all(&config.root_path);
    left
}

/// Files of `config`'s placement in `/dev/shm` and in its root directory.
pub fn shm_leftovers(config: &IpcConfig) -> Vec<String> {
    let mut left: Vec<String> = std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with(&config.prefix))
                .map(|n| format!("/dev/shm/{n}"))
                .collect()
        })
        .unwrap_or_default();
    left.extend(files_under(&config.root_path));
    left.sort();
    left
}

fn files_under(dir: &std::path::Path) -> Vec<String> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    entries
        .filter_map(|e| e.ok())
        .flat_map(|e| {
            let p = e.path();
            if p.is_dir() {
                files_under(&p)
            } else {
                vec![p.display().to_string()]
            }
        })
        .collect()
}
