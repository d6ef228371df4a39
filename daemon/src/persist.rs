//! The state directory: `active.json`, `previous.json`, `candidate.json` (model files as
//! `docs/formats.md` defines them) and `buffer.json`, guarded by an exclusive `flock` on
//! the directory that the daemon takes before it reads or writes anything there
//! ([`StateDir::lock`]), so a second daemon on the same directory refuses and touches
//! nothing. Every file is written to a temporary name, fsynced, renamed over the old one and
//! the directory fsynced, so a crash at any moment leaves either the old or the new file,
//! never a torn one; a change of several files stages every new file before the first rename
//! ([`StateDir::commit`]), so a full disk or a read-only file system changes nothing. A file
//! that does not parse, or does not fit the configured robot and cameras ([`Shape`]), is
//! refused with the reason and moved aside under a timestamped name ([`StateDir::set_aside`]),
//! never overwritten; the others are used.

use std::fs::{self, File};
use std::io::Write;
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use calib::formats::json::{parse_model, write_model_with_stages, ModelFile, StageJson};
use calib::model::Model;
use calib::pipeline::Calibration;
use calib::samples::{Sample, Tag};
use nalgebra::Point2;
use serde::{Deserialize, Serialize};

use crate::buffer::Entry;

/// Which model file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Slot {
    Active,
    Previous,
    Candidate,
}

impl Slot {
    fn file(self) -> &'static str {
        match self {
            Slot::Active => "active.json",
            Slot::Previous => "previous.json",
            Slot::Candidate => "candidate.json",
        }
    }
}

const BUFFER_FILE: &str = "buffer.json";
const BUFFER_FORMAT: &str = "ecoself-buffer";

/// A persistence failure, naming the file.
#[derive(Debug, thiserror::Error)]
pub enum PersistError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: the state directory is in use by another process (it holds the flock); refusing to start, nothing was read or written")]
    Locked { path: PathBuf },
}

/// A file that was refused on load.
#[derive(Clone, Debug, PartialEq)]
pub struct Refused {
    pub path: PathBuf,
    pub reason: String,
    /// The model version the file claims, when it can be read at all: the version history
    /// must not go back below it.
    pub version: Option<u64>,
}

/// What a state directory held.
#[derive(Default)]
pub struct Loaded {
    pub active: Option<ModelFile>,
    pub previous: Option<ModelFile>,
    pub candidate: Option<ModelFile>,
    pub buffer: Option<(Vec<Entry>, u64)>,
    pub refused: Vec<Refused>,
}

/// The robot and cameras the daemon is configured for: what every loaded model and buffered
/// sample must fit.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Shape {
    pub joints: usize,
    /// Image size (width, height) of each camera, in camera-id order.
    pub images: Vec<(u32, u32)>,
}

impl Shape {
    /// Why `model` does not fit, if it does not.
    pub fn check_model(&self, model: &Model) -> Result<(), String> {
        let joints = model.chain.joints.len();
        if joints != self.joints {
            return Err(format!(
                "{joints} joints, but the daemon is configured for {} (can.joints)",
                self.joints
            ));
        }
        if model.cameras.len() != self.images.len() {
            return Err(format!(
                "{} cameras, but cameras_file has {}",
                model.cameras.len(),
                self.images.len()
            ));
        }
        for (i, (c, &(w, h))) in model.cameras.iter().zip(&self.images).enumerate() {
            if (c.width, c.height) != (w, h) {
                return Err(format!(
                    "camera {}: image {}x{}, but cameras_file says {w}x{h}",
                    i + 1,
                    c.width,
                    c.height
                ));
            }
        }
        Ok(())
    }

    /// Why buffered sample `i` does not fit, if it does not.
    fn check_sample(&self, i: usize, s: &Sample) -> Result<(), String> {
        if s.q.len() != self.joints {
            return Err(format!("entries[{i}].q: {} readings for {} joints", s.q.len(), self.joints));
        }
        if s.pixels.len() != self.images.len() {
            return Err(format!("entries[{i}].pixels: {} for {} cameras", s.pixels.len(), self.images.len()));
        }
        match s.tag {
            Tag::Arc(j) if j >= self.joints => {
                Err(format!("entries[{i}].tag: arc{j} names no joint of {} (0-based)", self.joints))
            }
            _ => Ok(()),
        }
    }
}

/// The state directory.
#[derive(Clone, Debug)]
pub struct StateDir {
    dir: PathBuf,
    /// The exclusive lock, when taken ([`StateDir::lock`]); released when the last clone goes.
    _lock: Option<Arc<File>>,
}

impl StateDir {
    /// Opens (creating if needed) `dir` without the lock: for reading what a daemon left
    /// (tests, tools). The daemon itself uses [`StateDir::lock`].
    pub fn open(dir: &Path) -> Result<Self, PersistError> {
        fs::create_dir_all(dir).map_err(|source| PersistError::Io { path: dir.into(), source })?;
        Ok(Self { dir: dir.into(), _lock: None })
    }

    /// Opens (creating if needed) `dir` and takes its exclusive lock, before anything in it
    /// is read or written; [`PersistError::Locked`] when another process holds it.
    pub fn lock(dir: &Path) -> Result<Self, PersistError> {
        let s = Self::open(dir)?;
        // The directory itself is locked, not a lock file in it: nothing has to be created,
        // so a read-only state directory is locked too (and served from), and the read-only
        // descriptor does not keep the file system from being remounted read-only.
        let path = dir.to_path_buf();
        let file = File::open(&path).map_err(|source| PersistError::Io { path: path.clone(), source })?;
        // SAFETY: flock on a descriptor this function owns.
        if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
            let source = std::io::Error::last_os_error();
            return Err(match source.raw_os_error() {
                Some(libc::EWOULDBLOCK) => PersistError::Locked { path },
                _ => PersistError::Io { path, source },
            });
        }
        Ok(Self { _lock: Some(Arc::new(file)), ..s })
    }

    pub fn path(&self, slot: Slot) -> PathBuf {
        self.dir.join(slot.file())
    }

    /// Writes `cal` (with its stages) as model `version` (derived from `parent`) into `slot`.
    pub fn write_model(
        &self,
        slot: Slot,
        cal: &Calibration,
        version: u64,
        parent: u64,
    ) -> Result<(), PersistError> {
        let stages: Vec<StageJson> = cal.stages.iter().map(StageJson::of).collect();
        self.commit(&[(slot, Some(ModelWrite { cal, stages: &stages, version, parent }))])
    }

    /// Changes several model files as one step: each `(slot, Some(model))` is written,
    /// each `(slot, None)` removed, in the order given. Every new file is written and
    /// fsynced under a temporary name first; only then are they renamed into place (and the
    /// removals done). A failure before the first rename (a full disk, a read-only file
    /// system) changes nothing and leaves no temporary file; a crash between the renames
    /// leaves a prefix of the steps done, so the order is the caller's crash contract.
    pub fn commit(&self, changes: &[(Slot, Option<ModelWrite<'_>>)]) -> Result<(), PersistError> {
        let mut staged: Vec<(PathBuf, PathBuf)> = Vec::new();
        for (slot, model) in changes {
            if let Some(m) = model {
                let text = write_model_with_stages(m.cal, m.stages, m.version, m.parent);
                match self.stage(slot.file(), text.as_bytes()) {
                    Ok(tmp) => staged.push((tmp, self.path(*slot))),
                    Err(e) => {
                        for (tmp, _) in &staged {
                            let _ = fs::remove_file(tmp);
                        }
                        return Err(e);
                    }
                }
            }
        }
        let mut staged = staged.into_iter();
        for (slot, model) in changes {
            let path = self.path(*slot);
            let done = if model.is_some() {
                let (tmp, _) = staged.next().expect("one staged file per written slot");
                fs::rename(&tmp, &path).inspect_err(|_| {
                    let _ = fs::remove_file(&tmp);
                })
            } else {
                fs::remove_file(&path).or_else(|e| match e.kind() {
                    std::io::ErrorKind::NotFound => Ok(()),
                    _ => Err(e),
                })
            };
            if let Err(source) = done {
                for (tmp, _) in staged.by_ref() {
                    let _ = fs::remove_file(tmp);
                }
                return Err(PersistError::Io { path, source });
            }
        }
        self.sync_dir()
    }

    /// Removes `slot`'s file (a candidate that was promoted or discarded).
    pub fn remove(&self, slot: Slot) -> Result<(), PersistError> {
        self.commit(&[(slot, None)])
    }

    /// Writes the buffer's entries and its next sequence number.
    pub fn write_buffer(&self, entries: &[Entry], next_seq: u64) -> Result<(), PersistError> {
        let doc = BufferJson {
            format: BUFFER_FORMAT.into(),
            format_version: 1,
            next_seq,
            entries: entries.iter().map(EntryJson::from).collect(),
        };
        let text = serde_json::to_string(&doc).expect("plain data serialises");
        let tmp = self.stage(BUFFER_FILE, text.as_bytes())?;
        let path = self.dir.join(BUFFER_FILE);
        fs::rename(&tmp, &path).map_err(|source| {
            let _ = fs::remove_file(&tmp);
            PersistError::Io { path, source }
        })?;
        self.sync_dir()
    }

    /// Reads everything there is; refused files are listed with the reason. Without a
    /// `shape` only the syntax is checked (tools reading what a daemon left).
    pub fn load(&self) -> Loaded {
        self.load_checked(None)
    }

    /// [`StateDir::load`], also refusing models and buffered samples that do not fit `shape`.
    pub fn load_checked(&self, shape: Option<&Shape>) -> Loaded {
        let mut loaded = Loaded::default();
        for slot in [Slot::Active, Slot::Previous, Slot::Candidate] {
            let path = self.path(slot);
            let model = match fs::read_to_string(&path) {
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
                Err(e) => {
                    loaded.refused.push(Refused { path, reason: e.to_string(), version: None });
                    None
                }
                Ok(text) => {
                    let checked = parse_model(&text).map_err(|e| e.to_string()).and_then(|m| {
                        match shape.map(|s| s.check_model(&m.calibration.model)) {
                            Some(Err(reason)) => Err(reason),
                            _ => Ok(m),
                        }
                    });
                    match checked {
                        Ok(m) => Some(m),
                        Err(reason) => {
                            loaded.refused.push(Refused { path, reason, version: claimed_version(&text) });
                            None
                        }
                    }
                }
            };
            match slot {
                Slot::Active => loaded.active = model,
                Slot::Previous => loaded.previous = model,
                Slot::Candidate => loaded.candidate = model,
            }
        }
        let path = self.dir.join(BUFFER_FILE);
        match fs::read_to_string(&path) {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => loaded.refused.push(Refused { path, reason: e.to_string(), version: None }),
            Ok(text) => match parse_buffer(&text, shape) {
                Ok(b) => loaded.buffer = Some(b),
                Err(reason) => loaded.refused.push(Refused { path, reason, version: None }),
            },
        }
        loaded
    }

    /// Moves a refused file aside as `NAME.refused-YYYYMMDDTHHMMSSZ` (with `-2`, `-3`, …
    /// when that exists), so that what replaces it never overwrites it; returns the new path.
    pub fn set_aside(&self, path: &Path, unix_s: u64) -> Result<PathBuf, PersistError> {
        let name = path.file_name().map_or_else(String::new, |n| n.to_string_lossy().into_owned());
        let stamp = utc_stamp(unix_s);
        let aside = (1..)
            .map(|k| match k {
                1 => self.dir.join(format!("{name}.refused-{stamp}")),
                k => self.dir.join(format!("{name}.refused-{stamp}-{k}")),
            })
            .find(|p| fs::symlink_metadata(p).is_err())
            .expect("some suffix is free");
        fs::rename(path, &aside).map_err(|source| PersistError::Io { path: path.into(), source })?;
        self.sync_dir()?;
        Ok(aside)
    }

    /// Writes `bytes` to a fsynced temporary file for `name`; removed again on failure.
    fn stage(&self, name: &str, bytes: &[u8]) -> Result<PathBuf, PersistError> {
        let tmp = self.dir.join(format!(".{name}.tmp"));
        let written = File::create(&tmp).and_then(|mut f| {
            f.write_all(bytes)?;
            f.sync_all()
        });
        match written {
            Ok(()) => Ok(tmp),
            Err(source) => {
                let _ = fs::remove_file(&tmp);
                Err(PersistError::Io { path: tmp, source })
            }
        }
    }

    fn sync_dir(&self) -> Result<(), PersistError> {
        File::open(&self.dir)
            .and_then(|d| d.sync_all())
            .map_err(|source| PersistError::Io { path: self.dir.clone(), source })
    }
}

/// A model to write: the calibration with its place in the version history.
#[derive(Clone, Copy)]
pub struct ModelWrite<'a> {
    pub cal: &'a Calibration,
    /// The stages to record (those of `cal`, or those its file had).
    pub stages: &'a [StageJson],
    pub version: u64,
    pub parent: u64,
}

/// The `version` a model file that was refused claims, if its JSON gets that far.
fn claimed_version(text: &str) -> Option<u64> {
    serde_json::from_str::<serde_json::Value>(text).ok()?.get("version")?.as_u64()
}

/// `YYYYMMDDTHHMMSSZ` of a UNIX time (UTC; civil-from-days, H. Hinnant's algorithm).
fn utc_stamp(unix_s: u64) -> String {
    let (days, rem) = ((unix_s / 86_400) as i64, unix_s % 86_400);
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1_460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!("{year:04}{month:02}{day:02}T{:02}{:02}{:02}Z", rem / 3600, rem / 60 % 60, rem % 60)
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct BufferJson {
    format: String,
    format_version: u32,
    next_seq: u64,
    entries: Vec<EntryJson>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct EntryJson {
    seq: u64,
    time_ns: u64,
    /// `home`, `arcN` (0-based joint) or `random`.
    tag: String,
    q: Vec<f64>,
    pixels: Vec<Option<[f64; 2]>>,
}

impl From<&Entry> for EntryJson {
    fn from(e: &Entry) -> Self {
        let tag = match e.sample.tag {
            Tag::Home => "home".into(),
            Tag::Arc(j) => format!("arc{j}"),
            Tag::Random => "random".into(),
        };
        EntryJson {
            seq: e.seq,
            time_ns: e.time_ns,
            tag,
            q: e.sample.q.clone(),
            pixels: e.sample.pixels.iter().map(|p| p.map(|p| [p.x, p.y])).collect(),
        }
    }
}

fn parse_buffer(text: &str, shape: Option<&Shape>) -> Result<(Vec<Entry>, u64), String> {
    let doc: BufferJson = serde_json::from_str(text).map_err(|e| e.to_string())?;
    if doc.format != BUFFER_FORMAT || doc.format_version != 1 {
        return Err(format!("not an {BUFFER_FORMAT} version 1 file"));
    }
    let mut entries = Vec::with_capacity(doc.entries.len());
    for (i, e) in doc.entries.into_iter().enumerate() {
        let tag = match e.tag.as_str() {
            "home" => Tag::Home,
            "random" => Tag::Random,
            t => match t.strip_prefix("arc").and_then(|j| j.parse().ok()) {
                Some(j) => Tag::Arc(j),
                None => return Err(format!("entries[{i}].tag: unknown tag `{t}`")),
            },
        };
        if e.q.iter().chain(e.pixels.iter().flatten().flatten()).any(|v| !v.is_finite()) {
            return Err(format!("entries[{i}]: non-finite value"));
        }
        let pixels = e.pixels.iter().map(|p| p.map(|[u, v]| Point2::new(u, v))).collect();
        let sample = Sample { tag, q: e.q, point: None, pixels };
        if let Some(shape) = shape {
            shape.check_sample(i, &sample)?;
        }
        entries.push(Entry { seq: e.seq, time_ns: e.time_ns, sample });
    }
    Ok((entries, doc.next_seq))
}

#[cfg(test)]
mod tests {
    use super::*;
    use calib::kinematics::{Chain, Joint, Pose};
    use calib::model::Model;
    use nalgebra::Vector3;

    pub(crate) fn temp_dir(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("ecoself-persist-{}-{tag}", std::process::id()));
        let _ = fs::remove_dir_all(&d);
        d
    }

    fn calibration() -> Calibration {
        let joints = vec![Joint { d: 1.0, r: 2.0, alpha: 0.5, beta: 0.01, offset: 0.1, gear: 2.0 }; 2];
        let model = Model {
            chain: Chain { base: Pose::identity(), joints, tool: Vector3::new(1.0, 2.0, 3.0) },
            cameras: vec![],
        };
        let dim = model.dim();
        Calibration { model, stages: vec![], covariance: None, pinned: vec![false; dim] }
    }

    #[test]
    fn models_round_trip_with_versions_and_beta() {
        let dir = temp_dir("roundtrip");
        let s = StateDir::open(&dir).unwrap();
        s.write_model(Slot::Active, &calibration(), 7, 6).unwrap();
        s.write_model(Slot::Previous, &calibration(), 6, 5).unwrap();
        let l = s.load();
        assert!(l.refused.is_empty());
        let a = l.active.unwrap();
        assert_eq!((a.version, a.parent_version), (7, 6));
        assert_eq!(a.calibration.model.chain, calibration().model.chain);
        assert_eq!(l.previous.unwrap().version, 6);
        assert!(l.candidate.is_none());
        assert!(fs::read_dir(&dir).unwrap().all(|e| !e
            .unwrap()
            .file_name()
            .to_string_lossy()
            .ends_with(".tmp")));
        fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn a_corrupt_file_is_refused_and_the_good_ones_kept() {
        let dir = temp_dir("corrupt");
        let s = StateDir::open(&dir).unwrap();
        s.write_model(Slot::Active, &calibration(), 3, 2).unwrap();
        s.write_model(Slot::Previous, &calibration(), 2, 1).unwrap();
        let text = fs::read_to_string(s.path(Slot::Active)).unwrap();
        fs::write(s.path(Slot::Active), &text[..text.len() / 2]).unwrap();
        fs::write(dir.join(BUFFER_FILE), "{\"format\": 3}").unwrap();
        let l = s.load();
        assert!(l.active.is_none() && l.buffer.is_none());
        assert_eq!(l.previous.unwrap().version, 2);
        assert_eq!(l.refused.len(), 2);
        assert!(l.refused[0].path.ends_with("active.json") && !l.refused[0].reason.is_empty());
        // The refused file stays for inspection.
        assert_eq!(fs::read_to_string(s.path(Slot::Active)).unwrap().len(), text.len() / 2);
        fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn buffer_round_trips() {
        let dir = temp_dir("buffer");
        let s = StateDir::open(&dir).unwrap();
        let entries: Vec<Entry> = [Tag::Home, Tag::Arc(3), Tag::Random]
            .into_iter()
            .enumerate()
            .map(|(i, tag)| Entry {
                seq: i as u64 + 10,
                time_ns: 1000 * i as u64,
                sample: Sample {
                    tag,
                    q: vec![0.1 * i as f64, 0.3],
                    point: None,
                    pixels: vec![Some(Point2::new(1.5, 2.25)), None],
                },
            })
            .collect();
        s.write_buffer(&entries, 13).unwrap();
        let (back, next) = s.load().buffer.unwrap();
        assert_eq!((back, next), (entries, 13));
        s.remove(Slot::Candidate).unwrap();
        fs::remove_dir_all(dir).unwrap();
    }
}
