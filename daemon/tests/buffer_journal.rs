//! The sample buffer on disk read and written by a second party: `tests/python/buffer_journal.py`,
//! made from docs/daemon.md's grammar of `buffer.json` and `buffer.journal` alone. Python
//! replays what the daemon wrote (a snapshot, two appends, a torn line) to the buffer the
//! daemon loads; then it rewrites both files in its own spelling with one change of each kind,
//! and the daemon loads the buffer Python says they hold.

mod common;

use calib::samples::{Sample, Tag};
use daemon::buffer::{Change, Entry};
use daemon::persist::StateDir;
use nalgebra::Point2;
use serde_json::{json, Value};
use std::path::Path;
use std::process::Command;

fn python(command: &str, dir: &Path) -> Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/python/buffer_journal.py");
    let out = Command::new("python3")
        .arg(&script)
        .arg(command)
        .arg(dir)
        .output()
        .expect("python3 (scripts/test.sh installs it)");
    assert!(out.status.success(), "{command}: {}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).expect("the script prints JSON")
}

/// An entry as docs/daemon.md spells it.
fn documented(e: &Entry) -> Value {
    let tag = match e.sample.tag {
        Tag::Home => "home".to_string(),
        Tag::Arc(j) => format!("arc{j}"),
        Tag::Random => "random".to_string(),
    };
    let pixels: Vec<Value> =
        e.sample.pixels.iter().map(|p| p.map_or(Value::Null, |p| json!([p.x, p.y]))).collect();
    let mut v = json!({ "seq": e.seq, "time_ns": e.time_ns, "tag": tag, "q": e.sample.q, "pixels": pixels });
    if !e.sample.approach.is_empty() {
        v["approach"] = json!(e.sample.approach);
    }
    if !e.sample.pixel_sigma.is_empty() {
        v["pixel_sigma"] = json!(e.sample.pixel_sigma);
    }
    v
}

fn loaded(state: &StateDir) -> (Value, usize) {
    let l = state.load();
    assert!(l.refused.is_empty(), "{:?}", l.refused);
    let (entries, next) = l.buffer.expect("a buffer");
    let entries: Vec<Value> = entries.iter().map(documented).collect();
    (json!({ "next_seq": next, "entries": entries }), l.journal_torn_bytes)
}

fn entry(seq: u64) -> Entry {
    let tag = [Tag::Home, Tag::Arc(seq as usize % 4), Tag::Random][seq as usize % 3];
    // Values whose shortest decimal spelling is long, so a reader that rounds is caught.
    let q = (0..4).map(|j| (seq as f64 + 1.0) / (j as f64 + 3.0) - 0.7).collect();
    let pixels = vec![
        Some(Point2::new(100.0 + seq as f64 / 7.0, 200.0 / 3.0)),
        seq.is_multiple_of(2).then(|| Point2::new(1e-3, 479.9)),
    ];
    Entry {
        seq,
        time_ns: 1_000_000_000 + seq * 16_666_667,
        // Sides known on most entries, none on every fifth (as a version 1 file's); σ on all
        // but every third (as a version 2 file's).
        sample: Sample {
            tag,
            q,
            point: None,
            pixels,
            approach: if seq.is_multiple_of(5) { Vec::new() } else { vec![1, -1, 0, 1] },
            pixel_sigma: if seq.is_multiple_of(3) { Vec::new() } else { vec![0.5, 0.5 + seq as f64 / 64.0] },
        },
    }
}

#[test]
fn python_replays_the_daemons_buffer_and_the_daemon_loads_pythons() {
    let dir = common::temp_state("buffer-journal");
    std::fs::create_dir_all(&dir).unwrap();
    let state = StateDir::open(&dir).unwrap();
    state.write_buffer(&(0..6).map(entry).collect::<Vec<_>>(), 6).unwrap();
    state.append_buffer(&[Change::Added(entry(6)), Change::Evicted(2), Change::Added(entry(7))]).unwrap();
    // Re-added (already in: no change), dropped before 1, and the eviction of an unknown seq.
    state.append_buffer(&[Change::Added(entry(4)), Change::ForgotBefore(1), Change::Evicted(40)]).unwrap();
    state.append_buffer(&[Change::Added(entry(8))]).unwrap();
    // A crash while appending: the last line torn.
    let journal = dir.join("buffer.journal");
    let text = std::fs::read_to_string(&journal).unwrap();
    std::fs::write(&journal, &text[..text.len() - 9]).unwrap();

    let written: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("buffer.json")).unwrap()).unwrap();
    let doc =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/daemon.md")).unwrap();
    let stated = format!(r#""format": "ecoself-buffer", "format_version": {}"#, written["format_version"]);
    assert!(doc.contains(&stated), "docs/daemon.md states the version written: {stated}");

    let (ours, torn) = loaded(&state);
    assert!(torn > 0, "the torn line is seen");
    let seqs: Vec<u64> =
        ours["entries"].as_array().unwrap().iter().map(|e| e["seq"].as_u64().unwrap()).collect();
    assert_eq!(seqs, [1, 3, 4, 5, 6, 7], "the daemon's replay");
    assert_eq!(python("read", &dir), ours, "Python's replay of what the daemon wrote");

    let theirs = python("write", &dir);
    let (ours, torn) = loaded(&state);
    assert!(torn > 0, "Python's torn line is seen");
    assert_eq!(ours, theirs, "the daemon's load of what Python wrote");
    let seqs: Vec<u64> =
        ours["entries"].as_array().unwrap().iter().map(|e| e["seq"].as_u64().unwrap()).collect();
    assert_eq!(seqs, [5, 6, 7, 11], "Python's changes: 1 and 3 evicted or forgotten, 11 added");
    assert_eq!(ours["next_seq"], 12);
    assert_eq!(ours["entries"][3]["approach"], json!([-1, 0, 1, 1]), "Python's sides read back");
    assert_eq!(ours["entries"][0].get("approach"), None, "entry 5 has none");
    assert_eq!(ours["entries"][3]["pixel_sigma"], json!([0.75, 0.75]), "Python's σ read back");
    assert_eq!(ours["entries"][1].get("pixel_sigma"), None, "entry 6 has none");
    assert_eq!(ours["entries"][2]["pixel_sigma"], json!([0.5, 0.5 + 7.0 / 64.0]), "entry 7's kept");
    let _ = std::fs::remove_dir_all(&dir);
}
