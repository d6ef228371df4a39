//! The state directory: `active.json`, `previous.json`, `candidate.json` (model files as
//! `docs/formats.md` defines them) and `buffer.json`. Every file is written to a temporary
//! name, fsynced, renamed over the old one and the directory fsynced, so a crash at any
//! moment leaves either the old or the new file, never a torn one. A file that does not
//! parse is refused with the reason and left in place for inspection; the others are used.

use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};

use calib::formats::json::{parse_model, write_model, ModelFile};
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
}

/// A file that was refused on load.
#[derive(Clone, Debug, PartialEq)]
pub struct Refused {
    pub path: PathBuf,
    pub reason: String,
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

/// The state directory.
#[derive(Clone, Debug)]
pub struct StateDir {
    dir: PathBuf,
}

impl StateDir {
    /// Opens (creating if needed) `dir`.
    pub fn open(dir: &Path) -> Result<Self, PersistError> {
        fs::create_dir_all(dir).map_err(|source| PersistError::Io { path: dir.into(), source })?;
        Ok(Self { dir: dir.into() })
    }

    pub fn path(&self, slot: Slot) -> PathBuf {
        self.dir.join(slot.file())
    }

    /// Writes `cal` as model `version` (derived from `parent`) into `slot`.
    pub fn write_model(
        &self,
        slot: Slot,
        cal: &Calibration,
        version: u64,
        parent: u64,
    ) -> Result<(), PersistError> {
        self.write_atomic(slot.file(), write_model(cal, version, parent).as_bytes())
    }

    /// Removes `slot`'s file (a candidate that was promoted or discarded).
    pub fn remove(&self, slot: Slot) -> Result<(), PersistError> {
        let path = self.path(slot);
        match fs::remove_file(&path) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(PersistError::Io { path, source: e }),
            _ => self.sync_dir(),
        }
    }

    /// Writes the buffer's entries and its next sequence number.
    pub fn write_buffer(&self, entries: &[Entry], next_seq: u64) -> Result<(), PersistError> {
        let doc = BufferJson {
            format: BUFFER_FORMAT.into(),
            format_version: 1,
            next_seq,
            entries: entries.iter().map(EntryJson::from).collect(),
        };
        self.write_atomic(BUFFER_FILE, serde_json::to_string(&doc).expect("plain data serialises").as_bytes())
    }

    /// Reads everything there is; refused files are listed with the reason.
    pub fn load(&self) -> Loaded {
        let mut loaded = Loaded::default();
        for slot in [Slot::Active, Slot::Previous, Slot::Candidate] {
            let path = self.path(slot);
            let model = match fs::read_to_string(&path) {
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
                Err(e) => {
                    loaded.refused.push(Refused { path, reason: e.to_string() });
                    None
                }
                Ok(text) => match parse_model(&text) {
                    Ok(m) => Some(m),
                    Err(e) => {
                        loaded.refused.push(Refused { path, reason: e.to_string() });
                        None
                    }
                },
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
            Err(e) => loaded.refused.push(Refused { path, reason: e.to_string() }),
            Ok(text) => match parse_buffer(&text) {
                Ok(b) => loaded.buffer = Some(b),
                Err(reason) => loaded.refused.push(Refused { path, reason }),
            },
        }
        loaded
    }

    fn write_atomic(&self, name: &str, bytes: &[u8]) -> Result<(), PersistError> {
        let path = self.dir.join(name);
        let tmp = self.dir.join(format!(".{name}.tmp"));
        let io = |p: &Path| {
            let p = p.to_path_buf();
            move |source| PersistError::Io { path: p, source }
        };
        let mut f = File::create(&tmp).map_err(io(&tmp))?;
        f.write_all(bytes).map_err(io(&tmp))?;
        f.sync_all().map_err(io(&tmp))?;
        drop(f);
        fs::rename(&tmp, &path).map_err(io(&path))?;
        self.sync_dir()
    }

    fn sync_dir(&self) -> Result<(), PersistError> {
        File::open(&self.dir)
            .and_then(|d| d.sync_all())
            .map_err(|source| PersistError::Io { path: self.dir.clone(), source })
    }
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

fn parse_buffer(text: &str) -> Result<(Vec<Entry>, u64), String> {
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
        entries.push(Entry {
            seq: e.seq,
            time_ns: e.time_ns,
            sample: Sample { tag, q: e.q, point: None, pixels },
        });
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
