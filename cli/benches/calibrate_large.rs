//! `ecoself calibrate` at scale: simulated stereo samples of the Nico arm (60 CPA poses, the
//! rest random, realistic noise, cameras from a simulated chessboard calibration) written
//! through the samples CSV format, then the release `ecoself calibrate` run on them pinned to
//! one core (`taskset -c 0`), with the CLI's defaults. Prints the wall and CPU time and the peak
//! resident set of the calibrating process (`getrusage(RUSAGE_CHILDREN).ru_maxrss`, which
//! covers only the child: the generator's own memory does not count).
//!
//! `cargo bench -p ecoself-cli --bench calibrate_large [-- SIZE…]` (default 10⁴ 10⁵ 10⁶
//! samples). `ECOSELF_BIN=path` times another build of `ecoself` on the same files (the
//! before/after figures in `docs/benchmarks.md`).

use calib::formats::{json, samples_csv};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

/// Writes `count` samples and the cameras into `dir`.
fn generate(dir: &Path, count: usize) {
    let rig = sim::sampling::Rig::nico_stereo(sim::sampling::Noise::realistic());
    let mut rng = ChaCha8Rng::seed_from_u64(count as u64);
    let mut data = rig.cpa(&mut rng, 15, false);
    data.extend(rig.random(&mut rng, count - data.len()));
    let cameras = sim::cameras::chessboard_calibration(&rig.cameras, &mut rng).cameras;
    let joints = rig.robot.chain.joint_count();
    std::fs::write(dir.join("samples.csv"), samples_csv::write(&data.samples, joints, rig.cameras.len()))
        .expect("write samples");
    std::fs::write(dir.join("cameras.json"), json::write_cameras(&cameras)).expect("write cameras");
}

/// Peak resident set (MiB) of the largest child waited for so far, and the children's CPU
/// time (s, user + system): on a shared machine the wall time also counts waiting for the core.
fn children_usage() -> (f64, f64) {
    // SAFETY: getrusage only writes the struct it is given.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    assert_eq!(unsafe { libc::getrusage(libc::RUSAGE_CHILDREN, &mut usage) }, 0, "getrusage");
    let seconds = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    (usage.ru_maxrss as f64 / 1024.0, seconds(usage.ru_utime) + seconds(usage.ru_stime))
}

fn main() {
    let sizes: Vec<usize> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with('-'))
        .map(|a| a.parse().expect("sizes are sample counts"))
        .collect();
    let sizes = if sizes.is_empty() { vec![10_000, 100_000, 1_000_000] } else { sizes };
    let bin = std::env::var_os("ECOSELF_BIN")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_BIN_EXE_ecoself")));
    let root = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("calibrate_large");
    for count in sizes {
        let dir = root.join(count.to_string());
        std::fs::create_dir_all(&dir).expect("bench directory");
        if !dir.join("samples.csv").exists() {
            generate(&dir, count);
        }
        // Each size in a process of its own, so ru_maxrss is that run's peak alone.
        if std::env::var_os("CALIBRATE_LARGE_CHILD").is_none() {
            let status = Command::new(std::env::current_exe().expect("own path"))
                .arg(count.to_string())
                .env("CALIBRATE_LARGE_CHILD", "1")
                .status()
                .expect("re-run for one size");
            assert!(status.success(), "{count} samples: run failed");
            continue;
        }
        let t0 = Instant::now();
        let out = Command::new("taskset")
            .args(["-c", "0"])
            .arg(&bin)
            .arg("calibrate")
            .arg("--samples")
            .arg(dir.join("samples.csv"))
            .arg("--cameras")
            .arg(dir.join("cameras.json"))
            .arg("--out")
            .arg(dir.join("model.json"))
            .output()
            .expect("run ecoself calibrate");
        let wall = t0.elapsed().as_secs_f64();
        assert!(out.status.success(), "ecoself calibrate failed: {}", String::from_utf8_lossy(&out.stderr));
        let stages: Vec<String> = String::from_utf8_lossy(&out.stdout)
            .lines()
            .filter(|l| l.contains("refinement"))
            .map(str::trim)
            .map(String::from)
            .collect();
        let (rss, cpu) = children_usage();
        println!(
            "calibrate, {count} samples ({}): wall {wall:.2} s, CPU {cpu:.2} s, peak RSS {rss:.0} MiB",
            bin.display()
        );
        for s in stages {
            println!("    {s}");
        }
    }
}
