//! A camera pipeline's published detections, recorded on one machine to be played on another
//! (the reference pipeline runs in Python on the host; the daemon's end-to-end test, which
//! needs a kernel CAN stack, runs in the test VM, which has no Python). The file keeps the
//! payloads byte for byte with the grip scenario they show, so the player can drive the
//! arm's encoders through the same scenario.
//!
//! Format: the line `ecoself-detections 1 <frames>`, a line of the scenario's arguments
//! ([`NicoGrip::to_args`]), then `frames` × `size_of::<CameraDetections>()` bytes, the
//! payloads as published, in order.

use std::path::Path;

use clap::Parser;
use drivers::ipc::{DetectionPublisher, IpcError};
use shm_types::{CameraDetections, Payload};

use super::NicoGrip;

const MAGIC: &str = "ecoself-detections 1";

/// Why a recording could not be read.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    #[error("{path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("{path}: {reason}")]
    Format { path: String, reason: String },
}

/// The scenario a recording shows, and its frames.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    pub grip: NicoGrip,
    pub frames: Vec<CameraDetections>,
}

#[derive(Parser)]
struct GripArgs {
    #[command(flatten)]
    grip: NicoGrip,
}

impl Recording {
    /// The file's bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out =
            format!("{MAGIC} {}\n{}\n", self.frames.len(), self.grip.to_args().join(" ")).into_bytes();
        for f in &self.frames {
            out.extend_from_slice(f.as_bytes());
        }
        out
    }

    /// Reads a recording, naming the file and what is wrong with it.
    pub fn read(path: &Path) -> Result<Recording, RecordingError> {
        let name = path.display().to_string();
        let bytes =
            std::fs::read(path).map_err(|source| RecordingError::Io { path: name.clone(), source })?;
        Self::from_bytes(&bytes).map_err(|reason| RecordingError::Format { path: name, reason })
    }

    fn from_bytes(bytes: &[u8]) -> Result<Recording, String> {
        let mut lines = bytes.splitn(3, |&b| b == b'\n');
        let (head, args) = (lines.next().unwrap_or_default(), lines.next().unwrap_or_default());
        let body = lines.next().ok_or("truncated header")?;
        let head = std::str::from_utf8(head).map_err(|_| "header is not text")?;
        let count: usize = head
            .strip_prefix(MAGIC)
            .and_then(|n| n.trim().parse().ok())
            .ok_or_else(|| format!("header {head:?} is not `{MAGIC} <frames>`"))?;
        let args = std::str::from_utf8(args).map_err(|_| "scenario line is not text")?;
        let grip = GripArgs::try_parse_from(std::iter::once("recording").chain(args.split_whitespace()))
            .map_err(|e| format!("scenario line {args:?}: {e}"))?
            .grip;
        let size = std::mem::size_of::<CameraDetections>();
        if body.len() != count * size {
            return Err(format!(
                "{count} frames need {} bytes after the header, found {}",
                count * size,
                body.len()
            ));
        }
        let frames = body
            .chunks(size)
            .map(|c| CameraDetections::from_bytes(c).expect("chunk of the payload size"))
            .collect();
        Ok(Recording { grip, frames })
    }

    /// The same recording with its scenario starting at `start_ns`: every capture time moves
    /// by the same amount, nothing else changes.
    pub fn shifted_to(&self, start_ns: u64) -> Recording {
        let shift = |t: u64| (t as i128 + start_ns as i128 - self.grip.start_ns as i128) as u64;
        let frames = self
            .frames
            .iter()
            .map(|f| CameraDetections { capture_time_ns: shift(f.capture_time_ns), ..*f })
            .collect();
        Recording { grip: NicoGrip { start_ns, ..self.grip }, frames }
    }

    /// Publishes each frame at its capture time (as a camera with no processing delay would),
    /// in order, until the frames end or `go` returns false. Returns the number published.
    pub fn play(&self, publisher: &DetectionPublisher, go: impl Fn() -> bool) -> Result<u64, IpcError> {
        let mut published = 0;
        for f in &self.frames {
            if !go() {
                break;
            }
            let now = drivers::clock::monotonic_ns();
            if f.capture_time_ns > now {
                std::thread::sleep(std::time::Duration::from_nanos(f.capture_time_ns - now));
            }
            publisher.tick()?;
            publisher.publish(f)?;
            published += 1;
        }
        Ok(published)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn recording() -> Recording {
        let grip = NicoGrip {
            seed: 3,
            per_joint: 4,
            random: 5,
            tool_poses: 0,
            tool_mm: 100.0,
            knock_deg: 0.0,
            tool_kg: 0.0,
            rest_ms: 100,
            move_ms: 40,
            start_ns: 1_000_000,
        };
        let frames = (0..3u64)
            .map(|k| {
                let mut d = CameraDetections::new((k % 2) as u32, k, 1_000_000 + k * 16_666_667);
                d.push(shm_types::Marker::new(7, 100.5 + k as f64, f64::MIN_POSITIVE));
                d
            })
            .collect();
        Recording { grip, frames }
    }

    #[test]
    fn a_recording_reads_back_byte_for_byte() {
        let r = recording();
        let back = Recording::from_bytes(&r.to_bytes()).unwrap();
        assert_eq!(back.grip, r.grip);
        assert_eq!(
            back.frames.iter().map(|f| f.as_bytes().to_vec()).collect::<Vec<_>>(),
            r.frames.iter().map(|f| f.as_bytes().to_vec()).collect::<Vec<_>>()
        );
    }

    #[test]
    fn shifting_moves_every_capture_time_and_the_scenario_together() {
        let r = recording();
        let s = r.shifted_to(5_000_000);
        assert_eq!(s.grip.start_ns, 5_000_000);
        for (a, b) in r.frames.iter().zip(&s.frames) {
            assert_eq!(b.capture_time_ns - a.capture_time_ns, 4_000_000);
            // Nothing else changes (compared as bytes: the pixel sigma is NaN).
            assert_eq!(
                CameraDetections { capture_time_ns: a.capture_time_ns, ..*b }.as_bytes(),
                a.as_bytes()
            );
        }
        assert_eq!(s.shifted_to(1_000_000).to_bytes(), r.to_bytes());
    }

    #[test]
    fn bad_files_are_refused_with_the_reason() {
        let bytes = recording().to_bytes();
        let err = |b: &[u8]| Recording::from_bytes(b).unwrap_err();
        assert!(
            err(&bytes[..bytes.len() - 1]).contains("3 frames need 6240 bytes after the header, found 6239"),
            "{}",
            err(&bytes[..bytes.len() - 1])
        );
        assert!(err(b"ecoself-detections 2 3\n--seed 1\n").contains("is not `ecoself-detections 1 <frames>`"));
        assert!(err(b"ecoself-detections 1 0\n--seed x\n").contains("scenario line"));
        assert!(err(b"ecoself-detections 1 0").contains("truncated header"));
    }
}
