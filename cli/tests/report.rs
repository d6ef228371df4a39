//! `ecoself report` on a simulated run (simulate, calibrate, adapt to a gripped tool): the
//! HTML is self-contained and has every plot, the tool's parameters are the ones flagged as
//! moved by many σ, bad inputs (samples without rows or of another joint or camera count, a
//! previous model of another robot) fail naming the file and write nothing; and in headless
//! Chromium (cli/tests/report_chromium.py over the DevTools protocol) the page loads
//! without console errors, every plot lies inside the page, no two labels of a plot
//! overlap, and a full-page screenshot is written.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn ecoself(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ecoself")).args(args).output().expect("runs")
}

fn ok(out: Output, what: &str) {
    assert!(
        out.status.success(),
        "{what} failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A simulated calibration and tool adaptation, made once for both tests.
fn simulated_run() -> &'static Path {
    static RUN: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    RUN.get_or_init(|| {
        let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("report-test");
        let _ = std::fs::remove_dir_all(&dir);
        simulate_into(&dir);
        dir
    })
}

fn simulate_into(dir: &Path) {
    let d = s(dir);
    ok(
        ecoself(&[
            "simulate",
            "--out-dir",
            d,
            "--tool-mm",
            "100",
            "--tool-samples",
            "30",
            "--random",
            "60",
            "--test",
            "60",
        ]),
        "simulate",
    );
    let at = |f: &str| dir.join(f).to_str().unwrap().to_string();
    ok(
        ecoself(&[
            "calibrate",
            "--samples",
            &at("train.csv"),
            "--cameras",
            &at("cameras.json"),
            "--camera-report",
            &at("camera-report.json"),
            "--out",
            &at("model.json"),
        ]),
        "calibrate",
    );
    ok(
        ecoself(&[
            "adapt",
            "--model",
            &at("model.json"),
            "--samples",
            &at("tool-train.csv"),
            "--out",
            &at("model-tool.json"),
        ]),
        "adapt",
    );
}

/// The rows of the parameter table highlighted as moved by many σ.
fn large_rows(html: &str) -> Vec<String> {
    html.split("<tr class=\"large\"><td>").skip(1).map(|r| r.split('<').next().unwrap().to_string()).collect()
}

#[test]
fn report_of_a_simulated_run_shows_every_plot_and_what_the_tool_moved() {
    let dir = simulated_run();
    let at = |f: &str| dir.join(f).to_str().unwrap().to_string();
    let html_path = dir.join("report.html");
    ok(
        ecoself(&[
            "report",
            "--model",
            &at("model-tool.json"),
            "--samples",
            &at("tool-test.csv"),
            "--previous",
            &at("model.json"),
            "--out",
            s(&html_path),
        ]),
        "report",
    );
    let html = std::fs::read_to_string(&html_path).unwrap();
    // Self-contained: nothing fetched, no script.
    for bad in ["<script", "src=", "href=", "https://", "<link"] {
        assert!(!html.contains(bad), "the report contains {bad:?}");
    }
    assert_eq!(html.matches("class=\"plot image-residuals\"").count(), 2, "one image plot per camera");
    assert_eq!(
        html.matches("class=\"plot joint-residuals\"").count(),
        4,
        "one plot per joint of the Nico arm"
    );
    assert!(
        html.contains("<th>Δ/σ</th>")
            && html.contains("gauge")
            && html.contains("all parameters (with prior)")
    );
    // The grip moved the end-effector point far beyond its σ; the cameras did not move.
    let large = large_rows(&html);
    assert!(large.iter().any(|r| r.starts_with("tool.")), "no tool parameter flagged as moved: {large:?}");
    assert!(!large.iter().any(|r| r.starts_with("camera")), "a camera flagged as moved: {large:?}");

    // Without --previous there is no change column.
    let plain = dir.join("plain.html");
    ok(
        ecoself(&["report", "--model", &at("model.json"), "--samples", &at("test.csv"), "--out", s(&plain)]),
        "report",
    );
    let plain_html = std::fs::read_to_string(&plain).unwrap();
    assert!(!plain_html.contains("Δ/σ") && large_rows(&plain_html).is_empty());

    in_chromium(&html_path, &dir.join("report.png"));
}

#[test]
fn bad_inputs_name_the_file_and_write_nothing() {
    let dir = simulated_run();
    let at = |f: &str| dir.join(f).to_str().unwrap().to_string();
    let test = std::fs::read_to_string(dir.join("test.csv")).unwrap();
    let header = test.lines().next().unwrap();
    let columns: Vec<&str> = header.split(',').collect();
    let keep = |drop: &[&str]| -> String {
        let idx: Vec<usize> = (0..columns.len()).filter(|&i| !drop.contains(&columns[i])).collect();
        test.lines()
            .map(|l| idx.iter().map(|&i| l.split(',').nth(i).unwrap()).collect::<Vec<_>>().join(",") + "\n")
            .collect()
    };
    let cases = [
        ("empty.csv", format!("{header}\n"), "no samples"),
        ("three-joints.csv", keep(&["q4", "approach4"]), "3 joint columns, the model"),
        ("one-camera.csv", keep(&["u2", "v2"]), "pixel columns for 1 cameras, the model"),
    ];
    let out = dir.join("bad.html");
    let _ = std::fs::remove_file(&out);
    for (name, text, reason) in cases {
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        let o = ecoself(&["report", "--model", &at("model.json"), "--samples", s(&path), "--out", s(&out)]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{name}: exit 0");
        assert!(err.contains(s(&path)) && err.contains(reason), "{name}: {err}");
        assert!(!out.exists(), "{name}: wrote {}", out.display());
    }

    // A previous model of another robot (3 joints) cannot be compared parameter by parameter.
    let other = dir.join("three-joint-robot");
    let o = s(&other);
    ok(
        ecoself(&[
            "simulate",
            "--robot",
            "random",
            "--joints",
            "3",
            "--exact",
            "--random",
            "40",
            "--out-dir",
            o,
        ]),
        "simulate",
    );
    let other_model = other.join("model.json");
    let cameras = other.join("cameras.json");
    let train = other.join("train.csv");
    ok(
        ecoself(&[
            "calibrate",
            "--samples",
            s(&train),
            "--cameras",
            s(&cameras),
            "--no-full-model",
            "--out",
            s(&other_model),
        ]),
        "calibrate",
    );
    let o = ecoself(&[
        "report",
        "--model",
        &at("model.json"),
        "--samples",
        &at("test.csv"),
        "--previous",
        s(&other_model),
        "--out",
        s(&out),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains(s(&other_model)) && err.contains("cannot be compared"),
        "{err}"
    );
    assert!(!out.exists());
}

/// Runs the Chromium check; fails without Chromium or the Python it needs (a check that
/// did not run is not a pass).
fn in_chromium(html: &Path, png: &Path) {
    let python = std::env::var_os("ECOSELF_PYTHON").map(PathBuf::from).unwrap_or_else(|| {
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).parent().unwrap().join("target/py-venv/bin/python")
    });
    let has_python =
        Command::new(&python).args(["-c", "import websocket"]).output().is_ok_and(|o| o.status.success());
    let has_chromium = Command::new("chromium").arg("--version").output().is_ok_and(|o| o.status.success());
    if !(has_python && has_chromium) {
        let why = format!(
            "the Chromium check needs `chromium` (found: {has_chromium}) and {} with websocket-client (found: {has_python}); \
             scripts/test.sh installs both",
            python.display()
        );
        panic!("{why}");
    }
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/report_chromium.py");
    let out = Command::new(&python).arg(&script).arg(html).arg(png).output().expect("runs python");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "Chromium check failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("\"plots\": 6") && stdout.contains("\"failures\": []"), "{stdout}");
    assert!(std::fs::metadata(png).unwrap().len() > 10_000, "screenshot too small to show the plots");
    eprintln!("{stdout}");
}
