//! What a buffer persist costs: a whole snapshot (`buffer.json`, what every persist wrote
//! before the journal) against appending one persist's changes (`buffer_persist_every` = 50
//! samples, a full buffer evicting one per sample) to `buffer.journal`, for buffers of 2000
//! (the default capacity) to 100,000 stereo samples of 6 joints, in the state directory
//! under the system's temp dir. Prints the medians; no figure is asserted.
//!
//!     cargo bench -p daemon --bench persist

use std::time::Instant;

use calib::samples::{Sample, Tag};
use daemon::buffer::SampleBuffer;
use daemon::persist::StateDir;
use nalgebra::Point2;

fn sample(i: u64) -> Sample {
    let x = i as f64;
    Sample {
        tag: Tag::Random,
        q: (0..6).map(|j| (x * 0.37 + j as f64).sin()).collect(),
        point: None,
        pixels: vec![Some(Point2::new(320.0 + x % 97.0, 240.0 - x % 89.0)); 2],
        approach: Vec::new(),
        pixel_sigma: vec![0.5; 2],
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let dir = std::env::temp_dir().join(format!("ecoself-bench-persist-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let store = StateDir::open(&dir).unwrap();
    println!("| samples buffered | snapshot (ms) | append of 50 samples' changes (ms) |");
    println!("| --- | --- | --- |");
    for capacity in [2_000usize, 20_000, 100_000] {
        let mut b = SampleBuffer::new(capacity);
        for i in 0..capacity as u64 {
            b.push(i, sample(i));
        }
        b.take_changes();
        let (mut snapshot, mut append) = (Vec::new(), Vec::new());
        for round in 0..7u64 {
            let t = Instant::now();
            store.write_buffer(b.entries(), b.next_seq()).unwrap();
            snapshot.push(t.elapsed().as_secs_f64() * 1e3);
            for i in 0..50 {
                let seq = b.next_seq();
                b.push(seq, sample(seq + round * 1000 + i));
            }
            let changes = b.take_changes();
            let t = Instant::now();
            store.append_buffer(&changes).unwrap();
            append.push(t.elapsed().as_secs_f64() * 1e3);
        }
        println!("| {capacity} | {:.2} | {:.3} |", median(snapshot), median(append));
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
