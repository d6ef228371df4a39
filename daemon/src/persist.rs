//! The state directory: `active.json`, `previous.json`, `candidate.json` (model files as
//! `docs/formats.md` defines them), `buffer.json` (a snapshot of the sample buffer) and
//! `buffer.journal` (the buffer's changes since, one JSON line each), guarded by an exclusive `flock` on
//! the directory that the daemon takes before it reads or writes anything there
//! ([`StateDir::lock`]), so a second daemon on the same directory refuses and touches
//! nothing. Every file is written to a temporary name, fsynced, renamed over the old one and
//! the directory fsynced, so a crash at any moment leaves either the old or the new file,
//! never a torn one; a change of several files stages every new file before the first rename
//! ([`StateDir::commit`]), so a full disk or a read-only file system changes nothing. A file
//! that does not parse, or does not fit the configured robot and cameras ([`Shape`]), is
//! refused with the reason and moved aside under a timestamped name ([`StateDir::set_aside`]),
//! never overwritten; the others are used.
//!
//! The buffer is the one file that grows with the data (up to `buffer.capacity` = 10⁶
//! samples, hundreds of MB as JSON), so it is not rewritten whole each time: its changes are
//! appended to the journal and fdatasynced ([`StateDir::append_buffer`], O(changes)), and
//! only when the journal has grown as long as a snapshot is the snapshot rewritten and the
//! journal emptied ([`StateDir::write_buffer`]). A crash while appending leaves at most a
//! torn last line, which loading ignores; a crash between the snapshot's rename and the
//! journal's leaves a journal the snapshot already holds, which replays to no change
//! (`buffer::Change::apply` is idempotent).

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

use crate::buffer::{Change, Entry};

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
const JOURNAL_FILE: &str = "buffer.journal";
const BUFFER_FORMAT: &str = "ecoself-buffer";
/// The version written; 2 added each entry's `approach`, 3 its `pixel_sigma`. Older files
/// are read (their samples' sides and pixel σ unknown).
const BUFFER_FORMAT_VERSION: u32 = 3;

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
    /// Bytes at the end of `buffer.journal` that were not a whole line (a crash while
    /// appending), ignored.
    pub journal_torn_bytes: usize,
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
    fn check_sample(&self, place: &str, s: &Sample) -> Result<(), String> {
        if s.q.len() != self.joints {
            return Err(format!("{place}.q: {} readings for {} joints", s.q.len(), self.joints));
        }
        if s.pixels.len() != self.images.len() {
            return Err(format!("{place}.pixels: {} for {} cameras", s.pixels.len(), self.images.len()));
        }
        if !s.approach.is_empty() && s.approach.len() != self.joints {
            return Err(format!("{place}.approach: {} sides for {} joints", s.approach.len(), self.joints));
        }
        if !s.pixel_sigma.is_empty() && s.pixel_sigma.len() != self.images.len() {
            let n = s.pixel_sigma.len();
            return Err(format!("{place}.pixel_sigma: {n} for {} cameras", self.images.len()));
        }
        match s.tag {
            Tag::Arc(j) if j >= self.joints => {
                Err(format!("{place}.tag: arc{j} names no joint of {} (0-based)", self.joints))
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
            format_version: BUFFER_FORMAT_VERSION,
            next_seq,
            entries: entries.iter().map(EntryJson::from).collect(),
        };
        let text = serde_json::to_string(&doc).expect("plain data serialises");
        for (name, bytes) in [(BUFFER_FILE, text.as_bytes()), (JOURNAL_FILE, &[][..])] {
            let tmp = self.stage(name, bytes)?;
            let path = self.dir.join(name);
            fs::rename(&tmp, &path).map_err(|source| {
                let _ = fs::remove_file(&tmp);
                PersistError::Io { path, source }
            })?;
        }
        self.sync_dir()
    }

    /// Appends the buffer's `changes` to the journal, one JSON line each, and fdatasyncs it.
    /// On failure the journal may end in a torn line: the caller must write a snapshot
    /// ([`StateDir::write_buffer`]) before appending again.
    pub fn append_buffer(&self, changes: &[Change]) -> Result<(), PersistError> {
        let mut text = String::new();
        for c in changes {
            text.push_str(&serde_json::to_string(&ChangeJson::from(c)).expect("plain data serialises"));
            text.push('\n');
        }
        let path = self.dir.join(JOURNAL_FILE);
        let existed = path.exists();
        fs::OpenOptions::new()
            .append(true)
            .create(true)
            .open(&path)
            .and_then(|mut f| {
                f.write_all(text.as_bytes())?;
                f.sync_data()
            })
            .map_err(|source| PersistError::Io { path, source })?;
        if existed {
            Ok(())
        } else {
            self.sync_dir()
        }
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
        let snapshot = match fs::read_to_string(&path) {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(Refused { path, reason: e.to_string(), version: None }),
            Ok(text) => {
                parse_buffer(&text, shape).map(Some).map_err(|reason| Refused { path, reason, version: None })
            }
        };
        let path = self.dir.join(JOURNAL_FILE);
        let journal = match fs::read_to_string(&path) {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(e.to_string()),
            Ok(text) => parse_journal(&text, shape).map(Some),
        };
        match (snapshot, journal) {
            (Err(refused), journal) => {
                loaded.refused.push(refused);
                if !matches!(journal, Ok(None)) {
                    let reason = "it continues a buffer.json that was refused".to_string();
                    loaded.refused.push(Refused { path, reason, version: None });
                }
            }
            (Ok(snapshot), Err(reason)) => {
                loaded.refused.push(Refused { path, reason, version: None });
                loaded.buffer = snapshot;
            }
            (Ok(snapshot), Ok(journal)) => {
                if let Some((changes, torn)) = journal {
                    let (mut entries, mut next) = snapshot.unwrap_or_default();
                    for c in &changes {
                        c.apply(&mut entries, &mut next);
                    }
                    loaded.buffer = Some((entries, next));
                    loaded.journal_torn_bytes = torn;
                } else {
                    loaded.buffer = snapshot;
                }
            }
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
    /// Per joint the side its reading was approached from (1, −1, 0 unknown); absent in
    /// version 1, and where no side is known.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    approach: Vec<i8>,
    /// Per camera the σ of its pixel (px, > 0); absent before version 3, and where not known.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pixel_sigma: Vec<f64>,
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
            approach: e.sample.approach.clone(),
            pixel_sigma: e.sample.pixel_sigma.clone(),
        }
    }
}

/// One line of `buffer.journal`: `{"added": ENTRY}`, `{"evicted": SEQ}` or
/// `{"forgot_before": SEQ}`, ENTRY as in `buffer.json`.
#[derive(Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
enum ChangeJson {
    Added(EntryJson),
    Evicted(u64),
    ForgotBefore(u64),
}

impl From<&Change> for ChangeJson {
    fn from(c: &Change) -> Self {
        match c {
            Change::Added(e) => ChangeJson::Added(EntryJson::from(e)),
            Change::Evicted(seq) => ChangeJson::Evicted(*seq),
            Change::ForgotBefore(seq) => ChangeJson::ForgotBefore(*seq),
        }
    }
}

fn parse_buffer(text: &str, shape: Option<&Shape>) -> Result<(Vec<Entry>, u64), String> {
    let doc: BufferJson = serde_json::from_str(text).map_err(|e| e.to_string())?;
    if doc.format != BUFFER_FORMAT || !(1..=BUFFER_FORMAT_VERSION).contains(&doc.format_version) {
        return Err(format!(
            "not an {BUFFER_FORMAT} file of version 1 to {BUFFER_FORMAT_VERSION} (format {:?}, version {})",
            doc.format, doc.format_version
        ));
    }
    let entries = doc
        .entries
        .into_iter()
        .enumerate()
        .map(|(i, e)| entry(e, shape, &format!("entries[{i}]")))
        .collect::<Result<Vec<_>, _>>()?;
    Ok((entries, doc.next_seq))
}

/// The journal's changes, and how many bytes after its last whole line were ignored.
fn parse_journal(text: &str, shape: Option<&Shape>) -> Result<(Vec<Change>, usize), String> {
    let whole = text.rfind('\n').map_or(0, |i| i + 1);
    let mut changes = Vec::new();
    for (i, line) in text[..whole].lines().enumerate() {
        let place = format!("line {}", i + 1);
        let c: ChangeJson = serde_json::from_str(line).map_err(|e| format!("{place}: {e}"))?;
        changes.push(match c {
            ChangeJson::Added(e) => Change::Added(entry(e, shape, &format!("{place}: added"))?),
            ChangeJson::Evicted(seq) => Change::Evicted(seq),
            ChangeJson::ForgotBefore(seq) => Change::ForgotBefore(seq),
        });
    }
    Ok((changes, text.len() - whole))
}

/// A buffered sample read back and checked; `place` names it in errors.
fn entry(e: EntryJson, shape: Option<&Shape>, place: &str) -> Result<Entry, String> {
    let tag = match e.tag.as_str() {
        "home" => Tag::Home,
        "random" => Tag::Random,
        t => match t.strip_prefix("arc").and_then(|j| j.parse().ok()) {
            Some(j) => Tag::Arc(j),
            None => return Err(format!("{place}.tag: unknown tag `{t}`")),
        },
    };
    if e.q.iter().chain(e.pixels.iter().flatten().flatten()).any(|v| !v.is_finite()) {
        return Err(format!("{place}: non-finite value"));
    }
    let pixels = e.pixels.iter().map(|p| p.map(|[u, v]| Point2::new(u, v))).collect();
    if let Some(k) = e.approach.iter().position(|s| !(-1..=1).contains(s)) {
        return Err(format!("{place}.approach[{k}]: a side is 1, -1 or 0, got {}", e.approach[k]));
    }
    if let Some(k) = e.pixel_sigma.iter().position(|s| !(s.is_finite() && *s > 0.0)) {
        return Err(format!("{place}.pixel_sigma[{k}]: a σ is finite and > 0, got {}", e.pixel_sigma[k]));
    }
    let sample =
        Sample { tag, q: e.q, point: None, pixels, approach: e.approach, pixel_sigma: e.pixel_sigma };
    if let Some(shape) = shape {
        shape.check_sample(place, &sample)?;
    }
    Ok(Entry { seq: e.seq, time_ns: e.time_ns, sample })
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
            chain: Chain {
                base: Pose::identity(),
                joints,
                tool: Vector3::new(1.0, 2.0, 3.0),
                backlash: Vec::new(),
                compliance: Vec::new(),
                loads: None,
            },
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
                    // Sides known, partly known, and not at all (a version 1 entry).
                    approach: [vec![1, -1], vec![0, 1], Vec::new()][i].clone(),
                    // σ known, and not (a version 2 entry).
                    pixel_sigma: [vec![0.5, 0.75], Vec::new(), vec![0.25, 0.5]][i].clone(),
                },
            })
            .collect();
        s.write_buffer(&entries, 13).unwrap();
        let (back, next) = s.load().buffer.unwrap();
        assert_eq!((back, next), (entries, 13));
        s.remove(Slot::Candidate).unwrap();
        fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn older_buffers_are_read_with_sides_and_sigma_unknown_and_a_bad_side_or_sigma_is_refused_by_place() {
        let shape = Shape { joints: 2, images: vec![(640, 480)] };
        let entry = |approach: &str| {
            format!(r#"{{"seq":4,"time_ns":9,"tag":"random","q":[0.1,0.2],"pixels":[[1.0,2.0]]{approach}}}"#)
        };
        let file = |version: u32, entry: &str| {
            format!(
                r#"{{"format":"ecoself-buffer","format_version":{version},"next_seq":5,"entries":[{entry}]}}"#
            )
        };
        let (v1, _) = parse_buffer(&file(1, &entry("")), Some(&shape)).unwrap();
        assert!(v1[0].sample.approach.is_empty());
        let (v2, _) = parse_buffer(&file(2, &entry(r#","approach":[-1,1]"#)), Some(&shape)).unwrap();
        assert_eq!(v2[0].sample.approach, [-1, 1]);
        assert!(v2[0].sample.pixel_sigma.is_empty());
        let (v3, _) = parse_buffer(&file(3, &entry(r#","pixel_sigma":[0.75]"#)), Some(&shape)).unwrap();
        assert_eq!(v3[0].sample.pixel_sigma, [0.75]);
        for (text, says) in [
            (file(2, &entry(r#","approach":[2,1]"#)), "entries[0].approach[0]: a side is 1, -1 or 0, got 2"),
            (file(2, &entry(r#","approach":[1]"#)), "entries[0].approach: 1 sides for 2 joints"),
            (
                file(3, &entry(r#","pixel_sigma":[0.0]"#)),
                "entries[0].pixel_sigma[0]: a σ is finite and > 0, got 0",
            ),
            (file(3, &entry(r#","pixel_sigma":[0.5,0.5]"#)), "entries[0].pixel_sigma: 2 for 1 cameras"),
            (file(4, &entry("")), "version 1 to 3"),
        ] {
            let e = parse_buffer(&text, Some(&shape)).expect_err(says);
            assert!(e.contains(says), "`{e}` should say `{says}`");
        }
    }

    /// A buffer of 6 that has evicted, dropped and added since its snapshot, its changes
    /// appended to the journal in two writes.
    fn journalled(dir: &Path) -> (StateDir, crate::buffer::SampleBuffer) {
        use crate::buffer::SampleBuffer;
        let s = StateDir::open(dir).unwrap();
        let mut b = SampleBuffer::new(6);
        let sample = |i: u64| Sample {
            tag: if i.is_multiple_of(5) { Tag::Home } else { Tag::Random },
            q: vec![(i % 4) as f64 * 0.1, 0.3],
            point: None,
            pixels: vec![Some(Point2::new(i as f64, 2.0)), None],
            approach: Vec::new(),
            pixel_sigma: Vec::new(),
        };
        for i in 0..4 {
            b.push(i, sample(i));
        }
        b.take_changes();
        s.write_buffer(b.entries(), b.next_seq()).unwrap();
        for i in 4..12 {
            b.push(i, sample(i));
        }
        s.append_buffer(&b.take_changes()).unwrap();
        b.forget_before(7);
        for i in 12..20 {
            b.push(i, sample(i));
        }
        s.append_buffer(&b.take_changes()).unwrap();
        (s, b)
    }

    #[test]
    fn the_journal_replayed_on_the_snapshot_is_the_buffer() {
        let dir = temp_dir("journal");
        let (s, b) = journalled(&dir);
        let journal = fs::read_to_string(dir.join(JOURNAL_FILE)).unwrap();
        assert!(journal.lines().any(|l| l.starts_with("{\"evicted\":")), "{journal}");
        assert!(journal.lines().any(|l| l.starts_with("{\"forgot_before\":7}")), "{journal}");
        let l = s.load();
        assert_eq!(l.buffer.unwrap(), (b.entries().to_vec(), b.next_seq()));
        assert_eq!(l.journal_torn_bytes, 0);
        // A snapshot empties the journal.
        s.write_buffer(b.entries(), b.next_seq()).unwrap();
        assert_eq!(fs::read_to_string(dir.join(JOURNAL_FILE)).unwrap(), "");
        assert_eq!(s.load().buffer.unwrap(), (b.entries().to_vec(), b.next_seq()));
        fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn a_torn_last_line_is_ignored_and_a_corrupt_one_refuses_the_journal_not_the_snapshot() {
        let dir = temp_dir("journal-torn");
        let (s, b) = journalled(&dir);
        let path = dir.join(JOURNAL_FILE);
        let whole = fs::read_to_string(&path).unwrap();
        // A crash while appending: half of one more line.
        let torn = "{\"added\": {\"seq\": 20, \"ti";
        fs::write(&path, format!("{whole}{torn}")).unwrap();
        let l = s.load();
        assert_eq!(l.buffer.unwrap(), (b.entries().to_vec(), b.next_seq()));
        assert_eq!(l.journal_torn_bytes, torn.len());
        assert!(l.refused.is_empty());
        // A line that does not parse inside the journal: refused by line, the snapshot used.
        let mut lines: Vec<&str> = whole.lines().collect();
        lines[2] = "{\"evicted\": \"three\"}";
        fs::write(&path, lines.join("\n") + "\n").unwrap();
        let l = s.load();
        assert_eq!(l.refused.len(), 1);
        assert!(
            l.refused[0].path.ends_with(JOURNAL_FILE) && l.refused[0].reason.starts_with("line 3: "),
            "{}",
            l.refused[0].reason
        );
        assert_eq!(l.buffer.unwrap().0.len(), 4, "the snapshot's entries");
        fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn a_crash_between_the_snapshot_and_the_emptied_journal_loads_the_same_buffer() {
        let dir = temp_dir("journal-crash");
        let (s, b) = journalled(&dir);
        let path = dir.join(JOURNAL_FILE);
        let old = fs::read_to_string(&path).unwrap();
        s.write_buffer(b.entries(), b.next_seq()).unwrap();
        // The new snapshot was renamed into place, the empty journal was not.
        fs::write(&path, old).unwrap();
        assert_eq!(s.load().buffer.unwrap(), (b.entries().to_vec(), b.next_seq()));
        fs::remove_dir_all(dir).unwrap();
    }
}
