//! The `ecoself` binary end to end: simulate → calibrate → predict → adapt round trips, and
//! every class of bad input failing with a message that names the place, a non-zero exit
//! and no output file.

mod support;

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use support::{assert_documented, documented_keys, jq};

fn ecoself(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ecoself")).args(args).output().expect("runs")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ecoself-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn ok(out: Output) -> String {
    assert!(out.status.success(), "failed: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap()
}

/// Fails, says `needle` on stderr, and leaves no `out` file.
fn fails(out: Output, needle: &str, output: &Path) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "should fail: {needle}");
    assert!(err.contains(needle), "stderr `{err}` should contain `{needle}`");
    assert!(!output.exists(), "no partial output on failure");
}

fn read_csv(p: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(p).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap().split(',').map(String::from).collect();
    (header, lines.map(|l| l.split(',').map(String::from).collect()).collect())
}

#[test]
fn exact_round_trip_predicts_the_test_set() {
    let d = tmp("exact");
    ok(ecoself(&["simulate", "--exact", "--out-dir", s(&d), "--tool-mm", "100", "--tool-samples", "8"]));
    let model = d.join("model.json");
    let report = ok(ecoself(&[
        "calibrate",
        "--samples",
        s(&d.join("train.csv")),
        "--cameras",
        s(&d.join("cameras.json")),
        "--out",
        s(&model),
    ]));
    assert!(report.contains("full-model refinement") && report.contains("joint4.gear"), "{report}");
    assert!(report.contains("camera prior: pixel σ"), "{report}");
    // The prior's decision as docs/formats.md states it, read by another JSON parser.
    let script = "import json,sys; s=json.load(open(sys.argv[1]))['stages'][-1]['camera_prior']; \
        assert [g['group'] for g in s['groups']] == ['focal','principal point','distortion','rotation','position'], s; \
        assert all(g['scale'] >= 0.5 and g['redundancy'] >= 0 and g['chi2'] >= 0 for g in s['groups']), s; \
        assert s['pixel_sigma'] > 0, s";
    let py = Command::new("python3").args(["-c", script, s(&model)]).output().expect("python3 runs");
    assert!(py.status.success(), "{}", String::from_utf8_lossy(&py.stderr));
    let pred = d.join("pred.csv");
    ok(ecoself(&["predict", "--model", s(&model), "--samples", s(&d.join("test.csv")), "--out", s(&pred)]));
    let (header, rows) = read_csv(&pred);
    assert_eq!(header, ["x", "y", "z", "u1", "v1", "u2", "v2"]);
    let (theader, trows) = read_csv(&d.join("test.csv"));
    assert_eq!(rows.len(), trows.len());
    let col = |name: &str| theader.iter().position(|h| h == name).unwrap();
    for (p, t) in rows.iter().zip(&trows) {
        for (k, name) in ["u1", "v1", "u2", "v2"].iter().enumerate() {
            let (a, b): (f64, f64) = (p[3 + k].parse().unwrap(), t[col(name)].parse().unwrap());
            assert!((a - b).abs() < 1e-4, "{name}: predicted {a}, observed {b}");
        }
    }
    let adapted = d.join("model2.json");
    let out = ok(ecoself(&[
        "adapt",
        "--model",
        s(&model),
        "--samples",
        s(&d.join("tool-train.csv")),
        "--out",
        s(&adapted),
    ]));
    assert!(out.contains("tool"), "{out}");
    let pred2 = d.join("pred2.csv");
    ok(ecoself(&[
        "predict",
        "--model",
        s(&adapted),
        "--samples",
        s(&d.join("tool-test.csv")),
        "--out",
        s(&pred2),
    ]));
    let (_, rows) = read_csv(&pred2);
    let (_, trows) = read_csv(&d.join("tool-test.csv"));
    for (p, t) in rows.iter().zip(&trows) {
        let (a, b): (f64, f64) = (p[3].parse().unwrap(), t[col("u1")].parse().unwrap());
        assert!((a - b).abs() < 1e-3, "after adaptation: predicted u1 {a}, observed {b}");
    }
    let model2 = std::fs::read_to_string(&adapted).unwrap();
    assert!(model2.contains("\"version\": 1") && model2.contains("\"parent_version\": 0"));
}

/// A fresh directory `name` with the files `simulate` writes for a random 5-joint robot seen
/// by a 3D tracker (x,y,z, no cameras).
fn tracker_run(name: &str) -> PathBuf {
    let d = tmp(name);
    ok(ecoself(&[
        "simulate",
        "--robot",
        "random",
        "--joints",
        "5",
        "--sensor",
        "tracker",
        "--out-dir",
        s(&d),
    ]));
    d
}

#[test]
fn tracker_data_calibrates_without_cameras() {
    let d = tracker_run("tracker");
    let report =
        ok(ecoself(&["calibrate", "--samples", s(&d.join("train.csv")), "--out", s(&d.join("m.json"))]));
    assert!(report.contains("3D refinement") && !report.contains("full-model"), "{report}");
}

#[test]
fn json_reports_read_by_jq_hold_the_documented_keys() {
    let d = tmp("json");
    let p = |f: &str| d.join(f).to_str().unwrap().to_string();
    ok(ecoself(&["simulate", "--out-dir", s(&d), "--tool-mm", "100", "--tool-samples", "20"]));
    let fitted = ok(ecoself(&[
        "calibrate",
        "--samples",
        &p("train.csv"),
        "--cameras",
        &p("cameras.json"),
        "--out",
        &p("m.json"),
        "--json",
    ]));
    assert_eq!(fitted.lines().count(), 1, "one line: {fitted}");
    // The report's parameters are the model file's, value for value.
    let file = std::fs::read_to_string(d.join("m.json")).unwrap();
    let by_name = r#"[.parameters[] | {key: .name, value: .value}] | from_entries"#;
    let reported = jq(&fitted, by_name);
    let joint2 = jq(&file, ".joints[1] | [.d, .r, .alpha, .offset, .gear]");
    assert_eq!(
        jq(&reported, r#"[."joint2.d", ."joint2.r", ."joint2.alpha", ."joint2.offset", ."joint2.gear"]"#),
        joint2
    );
    let checks = r#"(.stages | map(.name) | index("full-model refinement (camera prior)")) != null
        and all(.parameters[]; (.pinned and .std == null) or (.pinned | not) and .std > 0)
        and .warnings == []"#;
    assert_eq!(jq(&fitted, checks), "true", "{fitted}");
    let adapted = ok(ecoself(&[
        "adapt",
        "--model",
        &p("m.json"),
        "--samples",
        &p("tool-train.csv"),
        "--out",
        &p("m2.json"),
        "--json",
    ]));
    assert_eq!(jq(&adapted, r#".stages[0].name"#), r#""tool""#, "{adapted}");
    let documented = documented_keys("formats.md", "### `ecoself calibrate --json`, `ecoself adapt --json`");
    assert_documented(&[&fitted, &adapted], &documented, "calibrate/adapt --json");

    // evaluate: pixels (no x,y,z: `point_mm` null), then a tracker's x,y,z (no cameras).
    let pixels =
        ok(ecoself(&["evaluate", "--model", &p("m2.json"), "--samples", &p("tool-test.csv"), "--json"]));
    let checks = r#".point_mm == null and (.cameras_px | length) == 2 and .pixels_px.count == ([.cameras_px[].count] | add)
        and .pixels_px.mean < 5 and .pixels_px.max >= .pixels_px.mean"#;
    assert_eq!(jq(&pixels, checks), "true", "{pixels}");
    let t = tracker_run("json-tracker");
    let model = t.join("m.json");
    ok(ecoself(&["calibrate", "--samples", s(&t.join("train.csv")), "--out", s(&model)]));
    let points =
        ok(ecoself(&["evaluate", "--model", s(&model), "--samples", s(&t.join("test.csv")), "--json"]));
    let checks =
        r#".point_mm.count == 100 and .point_mm.mean < 5 and .cameras_px == [] and .pixels_px == null"#;
    assert_eq!(jq(&points, checks), "true", "{points}");
    let documented = documented_keys("formats.md", "### `ecoself evaluate --json`");
    assert_documented(&[&pixels, &points], &documented, "evaluate --json");
    std::fs::remove_dir_all(&d).unwrap();
    std::fs::remove_dir_all(&t).unwrap();
}

#[test]
fn readings_in_degrees_calibrate_with_a_warning_naming_each_joint() {
    let d = tmp("degrees");
    ok(ecoself(&["simulate", "--out-dir", s(&d), "--cpa-per-joint", "6", "--random", "40", "--test", "5"]));
    let train = std::fs::read_to_string(d.join("train.csv")).unwrap();
    let (head, rows) = train.split_once('\n').unwrap();
    let q: Vec<usize> =
        head.split(',').enumerate().filter(|(_, c)| c.starts_with('q')).map(|(k, _)| k).collect();
    let degrees: String = rows
        .lines()
        .map(|l| {
            let cells = l.split(',').enumerate().map(|(k, c)| {
                if q.contains(&k) {
                    c.parse::<f64>().unwrap().to_degrees().to_string()
                } else {
                    c.to_string()
                }
            });
            cells.collect::<Vec<_>>().join(",") + "\n"
        })
        .collect();
    let p = d.join("degrees.csv");
    std::fs::write(&p, format!("{head}\n{degrees}")).unwrap();
    let out = d.join("model.json");
    let cams = d.join("cameras.json");
    let run = ecoself(&["calibrate", "--samples", s(&p), "--cameras", s(&cams), "--out", s(&out)]);
    let err = String::from_utf8_lossy(&run.stderr).into_owned();
    assert!(run.status.success(), "{err}");
    for j in 1..=q.len() {
        let line = err.lines().find(|l| l.starts_with(&format!("warning: joint {j}: gear ")));
        assert!(line.is_some_and(|l| l.contains("are the readings in degrees?")), "joint {j}: {err}");
    }
    // The same data in radians warns of nothing.
    let run = ecoself(&[
        "calibrate",
        "--samples",
        s(&d.join("train.csv")),
        "--cameras",
        s(&cams),
        "--out",
        s(&out),
    ]);
    assert!(!String::from_utf8_lossy(&run.stderr).contains("warning:"));
}

#[test]
fn bad_input_is_refused_with_its_place() {
    let d = tmp("bad");
    ok(ecoself(&["simulate", "--out-dir", s(&d), "--cpa-per-joint", "4", "--random", "10", "--test", "5"]));
    // The file as a tool without approach columns writes it: the places below count on
    // the pixel columns being last.
    let full = std::fs::read_to_string(d.join("train.csv")).unwrap();
    let keep: Vec<bool> =
        full.lines().next().unwrap().split(',').map(|h| !h.starts_with("approach")).collect();
    let train: String = full
        .lines()
        .map(|l| {
            l.split(',').zip(&keep).filter(|(_, k)| **k).map(|(c, _)| c).collect::<Vec<_>>().join(",") + "\n"
        })
        .collect();
    std::fs::write(d.join("train.csv"), &train).unwrap();
    let cams = s(&d.join("cameras.json")).to_string();
    let out = d.join("out.json");
    let write = |name: &str, text: &str| {
        let p = d.join(name);
        std::fs::write(&p, text).unwrap();
        p
    };
    let calib = |samples: &Path, cameras: &str, extra: &[&str]| {
        let mut a = vec!["calibrate", "--samples", s(samples), "--cameras", cameras, "--out", s(&out)];
        a.extend_from_slice(extra);
        ecoself(&a)
    };
    // Malformed row: a word where a reading belongs, on line 3.
    let mut lines: Vec<String> = train.lines().map(String::from).collect();
    let mut cells: Vec<String> = lines[2].split(',').map(String::from).collect();
    cells[2] = "abc".into();
    lines[2] = cells.join(",");
    let p = write("malformed.csv", &(lines.join("\n") + "\n"));
    fails(calib(&p, &cams, &[]), "malformed.csv: line 3, column `q2`: not a number", &out);
    // NaN pixel.
    let mut lines: Vec<String> = train.lines().map(String::from).collect();
    let mut cells: Vec<String> = lines[4].split(',').map(String::from).collect();
    let last = cells.len() - 1;
    cells[last] = "NaN".into();
    lines[4] = cells.join(",");
    let p = write("nan.csv", &(lines.join("\n") + "\n"));
    fails(calib(&p, &cams, &[]), "line 5, column `v2`: not a finite number", &out);
    // Config typo: an unknown pin.
    fails(calib(&d.join("train.csv"), &cams, &["--pin", "intrinsic"]), "unknown pin `intrinsic`", &out);
    // A distortion model ecoself cannot represent.
    let k4 = std::fs::read_to_string(&cams).unwrap().replace("\"k2\"", "\"k4\": 0.01, \"k2\"");
    let p4 = write("k4.json", &k4);
    fails(calib(&d.join("train.csv"), s(&p4), &[]), "unknown field `k4`", &out);
    // Data that cannot identify a parameter: joint 2 never moved on its arc.
    let still: String = train.lines().filter(|l| !l.starts_with("arc2,")).map(|l| format!("{l}\n")).collect();
    let p = write("still.csv", &still);
    fails(calib(&p, &cams, &[]), "joint 2: CPA needs at least 2 arc poses", &out);
    // A cameras file with fewer cameras than pixel columns.
    let one = std::fs::read_to_string(&cams).unwrap();
    let doc: Vec<&str> = one.split("},").collect();
    let p1 = write("one.json", &(doc[0].to_string() + "}]}\n"));
    fails(calib(&d.join("train.csv"), s(&p1), &[]), "pixel columns for 2 cameras", &out);
    // Pixels of another rig: every one outside the cameras' images.
    let shifted: Vec<String> = train
        .lines()
        .enumerate()
        .map(|(i, l)| {
            let cells: Vec<String> = l.split(',').map(String::from).collect();
            let moved = |(k, c): (usize, String)| {
                if i == 0 || k < 5 {
                    c
                } else {
                    (c.parse::<f64>().unwrap() + 5000.0).to_string()
                }
            };
            cells.into_iter().enumerate().map(moved).collect::<Vec<_>>().join(",")
        })
        .collect();
    let p = write("shifted.csv", &(shifted.join("\n") + "\n"));
    fails(calib(&p, &cams, &[]), "pixels lie outside their camera's image (sample 1: camera 1 at", &out);
    // A file missing its last reading column: the tags name the joint.
    let no_q4: String = train
        .lines()
        .map(|l| {
            l.split(',').enumerate().filter(|(k, _)| *k != 4).map(|(_, c)| c).collect::<Vec<_>>().join(",")
                + "\n"
        })
        .collect();
    let p = write("noq4.csv", &no_q4);
    fails(calib(&p, &cams, &[]), "column `tag`: `arc4` moves joint 4, but the header has readings for 3 joints (q1..q3): is a q4 column missing?", &out);
}

#[test]
fn from_nothing_board_calibration_then_arm_with_its_covariance() {
    let d = tmp("e2e");
    let corners = d.join("corners.csv");
    ok(ecoself(&["simulate-board", "--out", s(&corners), "--seed", "3"]));
    let (cams, report) = (d.join("cameras.json"), d.join("report.json"));
    ok(ecoself(&[
        "stereo-calibrate",
        "--corners",
        s(&corners),
        "--board",
        "7x9",
        "--square",
        "28",
        "--image-size",
        "640x480",
        "--out",
        s(&cams),
        "--report",
        s(&report),
    ]));
    ok(ecoself(&["simulate", "--out-dir", s(&d), "--seed", "3"]));
    let model = d.join("model.json");
    let out = ok(ecoself(&[
        "calibrate",
        "--samples",
        s(&d.join("train.csv")),
        "--cameras",
        s(&cams),
        "--camera-report",
        s(&report),
        "--out",
        s(&model),
    ]));
    assert!(out.contains("camera prior"), "{out}");
    let eval = ok(ecoself(&["evaluate", "--model", s(&model), "--samples", s(&d.join("test.csv"))]));
    let line = eval.lines().find(|l| l.starts_with("2D (all)")).expect("2D line");
    let mean: f64 = line.split_whitespace().nth(2).unwrap().parse().unwrap();
    assert!(mean < 1.5, "mean 2D error {mean} px: {eval}");
    // A report for another camera count is refused.
    let bad = d.join("bad.json");
    let text = std::fs::read_to_string(&report).unwrap();
    let doc: serde_json::Value = serde_json::from_str(&text).unwrap();
    let mut one = doc.clone();
    one["cameras"].as_array_mut().unwrap().truncate(1);
    std::fs::write(&bad, one.to_string()).unwrap();
    let out2 = d.join("m2.json");
    fails(
        ecoself(&[
            "calibrate",
            "--samples",
            s(&d.join("train.csv")),
            "--cameras",
            s(&cams),
            "--camera-report",
            s(&bad),
            "--out",
            s(&out2),
        ]),
        "a report for 1 cameras",
        &out2,
    );
}

#[test]
fn camera_files_round_trip_through_opencv_and_ros() {
    let d = tmp("camfiles");
    ok(ecoself(&["simulate", "--exact", "--out-dir", s(&d), "--random", "5", "--test", "5"]));
    let json = d.join("cameras-true.json");
    let prefix = d.join("cam");
    ok(ecoself(&["export-cameras", "--cameras", s(&json), "--opencv", s(&prefix), "--ros", s(&prefix)]));
    let back = d.join("back.json");
    let (c1, c2) = (d.join("cam1.yml"), d.join("cam2.yml"));
    ok(ecoself(&["import-cameras", "--opencv", s(&c1), "--opencv", s(&c2), "--out", s(&back)]));
    let parse = |p: &Path| calib::formats::json::parse_cameras(&std::fs::read_to_string(p).unwrap()).unwrap();
    assert_eq!(parse(&back), parse(&json), "OpenCV round trip is exact");
    let one = d.join("one.json");
    ok(ecoself(&["import-cameras", "--ros", s(&d.join("cam2.yaml")), "--out", s(&one)]));
    assert_eq!(parse(&one)[0].intrinsics, parse(&json)[1].intrinsics, "ROS keeps the intrinsics");
    // A distortion model ecoself cannot represent is refused, naming the file: k4 = 0.05,
    // the first term of OpenCV's rational model.
    let text = std::fs::read_to_string(&c1).unwrap();
    let k4 = text.replacen("cols: 5", "cols: 8", 1).replacen("0., 0., 0. ]", "0., 0., 0., 0.05, 0., 0. ]", 1);
    assert_ne!(k4, text);
    let bad = d.join("k4.yml");
    std::fs::write(&bad, k4).unwrap();
    let out = d.join("never.json");
    fails(
        ecoself(&["import-cameras", "--opencv", s(&bad), "--out", s(&out)]),
        "k4.yml: `distortion_coefficients`: distortion term k4 = 0.05 of OpenCV's rational model",
        &out,
    );
}

/// A fresh directory `name` with the training samples of a small 3-joint tracker robot.
fn small_samples(name: &str) -> (PathBuf, PathBuf) {
    let d = tmp(name);
    ok(ecoself(&[
        "simulate",
        "--robot",
        "random",
        "--joints",
        "3",
        "--sensor",
        "tracker",
        "--out-dir",
        s(&d),
    ]));
    let train = d.join("train.csv");
    (d, train)
}

/// Runs `ecoself` with its stdout going to `stdout`.
fn ecoself_to(args: &[&str], stdout: std::process::Stdio) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ecoself")).args(args).stdout(stdout).output().expect("runs")
}

#[test]
fn a_full_or_closed_stdout_is_an_error_exit_not_a_panic_and_the_model_is_written() {
    let (d, train) = small_samples("stdout");
    for (what, stdout) in [
        ("/dev/full", std::process::Stdio::from(std::fs::File::create("/dev/full").unwrap())),
        ("a closed pipe", {
            let (reader, writer) = std::io::pipe().unwrap();
            drop(reader);
            std::process::Stdio::from(writer)
        }),
    ] {
        let model = d.join("m.json");
        let _ = std::fs::remove_file(&model);
        let out = ecoself_to(&["calibrate", "--samples", s(&train), "--out", s(&model)], stdout);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(3), "{what}: {err}");
        assert!(
            err.contains("ecoself: error: standard output:") && !err.contains("panicked"),
            "{what}: {err}"
        );
        let text =
            std::fs::read_to_string(&model).unwrap_or_else(|e| panic!("{what}: model not written: {e}"));
        calib::formats::json::parse_model(&text).unwrap();
    }
}

#[test]
fn out_refuses_to_replace_what_is_not_a_regular_file_and_keeps_the_mode() {
    use std::os::unix::fs::PermissionsExt;
    let (d, train) = small_samples("out-kinds");
    let target = d.join("target.json");
    std::fs::write(&target, "keep me").unwrap();
    let link = d.join("link.json");
    std::os::unix::fs::symlink(&target, &link).unwrap();
    let fifo = d.join("fifo.json");
    assert!(Command::new("mkfifo").arg(&fifo).status().unwrap().success());
    let dir = d.join("dir.json");
    std::fs::create_dir(&dir).unwrap();
    for (path, kind) in [
        (&link, "a symbolic link"),
        (&fifo, "a FIFO"),
        (&dir, "a directory"),
        (&PathBuf::from("/dev/null"), "a character device"),
    ] {
        let out = ecoself(&["calibrate", "--samples", s(&train), "--out", s(path)]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{}: {err}", path.display());
        assert!(err.contains(&format!("is {kind}; refusing to replace it")), "{err}");
    }
    assert!(std::fs::symlink_metadata(&link).unwrap().file_type().is_symlink());
    assert_eq!(std::fs::read_to_string(&target).unwrap(), "keep me");
    use std::os::unix::fs::FileTypeExt;
    assert!(std::fs::symlink_metadata(&fifo).unwrap().file_type().is_fifo());
    assert!(std::fs::metadata("/dev/null").unwrap().file_type().is_char_device());
    // A regular file is replaced and keeps its mode.
    let model = d.join("m.json");
    std::fs::write(&model, "old").unwrap();
    std::fs::set_permissions(&model, std::fs::Permissions::from_mode(0o640)).unwrap();
    ok(ecoself(&["calibrate", "--samples", s(&train), "--out", s(&model)]));
    assert_eq!(std::fs::metadata(&model).unwrap().permissions().mode() & 0o777, 0o640);
    assert!(std::fs::read_to_string(&model).unwrap().contains("\"version\""));
}

#[test]
fn a_json_error_is_printed_once() {
    let (d, train) = small_samples("json-once");
    let model = d.join("m.json");
    std::fs::write(&model, r#"{"format": "ecoself-model", "version": "x"}"#).unwrap();
    let out =
        ecoself(&["predict", "--model", s(&model), "--samples", s(&train), "--out", s(&d.join("p.csv"))]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert_eq!(err.matches("invalid type: string \"x\", expected u64").count(), 1, "{err}");
    assert!(err.contains("m.json: "), "{err}");
}

#[test]
fn the_documented_exit_codes_are_the_ones_given() {
    let (d, train) = small_samples("codes");
    let model = d.join("m.json");
    let calibrate = ["calibrate", "--samples", s(&train), "--out", s(&model)];
    let code = |out: Output| out.status.code();
    let given = [
        (0, code(ecoself(&calibrate))),
        (1, code(ecoself(&["evaluate", "--model", s(&d.join("missing.json")), "--samples", s(&train)]))),
        (2, code(ecoself(&["calibrate", "--no-such-flag"]))),
        (
            3,
            code(ecoself_to(
                &calibrate,
                std::process::Stdio::from(std::fs::File::create("/dev/full").unwrap()),
            )),
        ),
    ];
    // The table in docs/formats.md: its codes, in order.
    let doc = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/formats.md")).unwrap();
    let table = doc.split("## Exit codes").nth(1).unwrap().split("\n#").next().unwrap();
    let documented: Vec<i32> =
        table.lines().filter_map(|l| l.strip_prefix("| ")?.split(' ').next()?.parse().ok()).collect();
    assert_eq!(documented, given.iter().map(|(c, _)| *c).collect::<Vec<_>>());
    for (documented, given) in given {
        assert_eq!(Some(documented), given, "exit code {documented}");
    }
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn completions_and_man_pages_come_from_the_command_line_definitions() {
    for (shell, marker) in
        [("bash", "complete -F _ecoself"), ("zsh", "#compdef ecoself"), ("fish", "complete -c ecoself")]
    {
        let script = ok(ecoself(&["completions", shell]));
        assert!(script.contains(marker), "{shell}: {script}");
        for sub in ["calibrate", "stereo-calibrate", "import-urdf", "completions", "man"] {
            assert!(script.contains(sub), "{shell} completion lacks {sub}");
        }
    }
    // A closed pipe is an error exit, as for every other command, not a panic.
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let out = ecoself_to(&["completions", "bash"], std::process::Stdio::from(writer));
    assert_eq!(out.status.code(), Some(3), "{}", String::from_utf8_lossy(&out.stderr));

    let d = tmp("man");
    ok(ecoself(&["man", s(&d)]));
    let top = std::fs::read_to_string(d.join("ecoself.1")).unwrap();
    assert!(top.starts_with(".ie") || top.contains(".TH ecoself 1"), "{top}");
    assert!(top.contains("ecoself\\-calibrate(1)"), "{top}");
    let page = std::fs::read_to_string(d.join("ecoself-calibrate.1")).unwrap();
    assert!(page.contains("\\-\\-samples"), "{page}");
    assert!(d.join("ecoself-completions.1").exists() && d.join("ecoself-man.1").exists());
    let fails = ecoself(&["man", s(&d.join("missing"))]);
    assert_eq!(fails.status.code(), Some(1));
}

#[test]
fn long_work_shows_its_stage_on_a_terminal_and_nothing_in_a_pipe() {
    let (d, train) = small_samples("progress");
    let model = d.join("m.json");
    // On a terminal (util-linux `script` gives the command a pseudo-terminal): the stage
    // line is drawn and redrawn in place, then cleared.
    let command =
        format!("{} calibrate --samples {} --out {}", env!("CARGO_BIN_EXE_ecoself"), s(&train), s(&model));
    let out =
        Command::new("script").args(["-qec", &command, "/dev/null"]).output().expect("script (util-linux)");
    let tty = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{tty}");
    for stage in ["reading the samples… ", "Circle Point Analysis… ", "3D refinement… "] {
        assert!(tty.contains(&format!("\r\x1b[K{stage}")), "no `{stage}` line on the terminal: {tty:?}");
    }
    // The note about the work is a line of its own, not glued to the status line.
    assert!(tty.contains("\r\x1b[Kcalibrating 3 joints from"), "{tty:?}");
    // In a pipe (a log): the plain lines only.
    let out = ecoself(&["calibrate", "--samples", s(&train), "--out", s(&model)]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success() && err.contains("calibrating 3 joints from"), "{err}");
    assert!(!err.contains('\r') && !err.contains('\x1b') && !err.contains("3D refinement"), "{err:?}");
    std::fs::remove_dir_all(&d).unwrap();
}

/// `simulate --backlash-deg` writes each reading's approach as an encoder stream knows it;
/// `calibrate --backlash` learns the deadbands from them, read back from the model file by
/// Python as docs/formats.md states them, and `evaluate` predicts the held-out poses as
/// approached, better than the geometric model can.
#[test]
fn backlash_is_learnt_from_a_simulated_arm_and_read_back_by_python() {
    let d = tmp("backlash");
    let p = |f: &str| d.join(f).to_str().unwrap().to_string();
    ok(ecoself(&["simulate", "--backlash-deg", "0.5", "--out-dir", s(&d)]));
    let (train, cameras) = (p("train.csv"), p("cameras.json"));
    for (model, flags) in [("geometric.json", &[][..]), ("backlash.json", &["--backlash"][..])] {
        let model = p(model);
        let mut args = vec!["calibrate", "--samples", &train, "--cameras", &cameras, "--out", &model];
        args.extend(flags);
        ok(ecoself(&args));
    }
    let script = r#"
import json, math, sys
m = json.load(open(sys.argv[1]))
names, std = m["parameters"], m["std"]
n = len(m["joints"])
at = names.index("tool.z") + 1
assert names[at:at + n] == [f"joint{k}.backlash" for k in range(1, n + 1)], names
for k, joint in enumerate(m["joints"]):
    sigma = math.degrees(std[at + k])
    got = math.degrees(joint["backlash"])
    assert abs(got - 0.5) < max(0.1, 4 * sigma), (k + 1, got, sigma)
assert "backlash" not in json.load(open(sys.argv[2]))["joints"][0]
header = open(sys.argv[3]).readline().strip().split(",")
assert header[-n:] == [f"approach{k}" for k in range(1, n + 1)], header
"#;
    let py = Command::new("python3")
        .args(["-c", script, &p("backlash.json"), &p("geometric.json"), &p("test.csv")])
        .output()
        .expect("python3 runs");
    assert!(py.status.success(), "{}", String::from_utf8_lossy(&py.stderr));
    let px = |model: &str| -> f64 {
        let out = ok(ecoself(&["evaluate", "--model", &p(model), "--samples", &p("test.csv"), "--json"]));
        jq(&out, ".pixels_px.mean").parse().unwrap()
    };
    let (geometric, backlash) = (px("geometric.json"), px("backlash.json"));
    assert!(backlash < 0.6 * geometric, "backlash model {backlash} px, geometric {geometric} px");
    std::fs::remove_dir_all(&d).unwrap();
}

/// Rewrites a samples CSV (argv 1) to argv 2 with Python's csv module: columns reversed,
/// an unknown `note` column first.
const SHUFFLE_CSV: &str = r#"
import csv, sys
with open(sys.argv[1], newline="") as f:
    rows = list(csv.DictReader(f))
columns = ["note"] + list(reversed(list(rows[0].keys())))
with open(sys.argv[2], "w", newline="") as f:
    w = csv.DictWriter(f, fieldnames=columns, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({"note": "from python", **r})
"#;

/// Every column name docs/formats.md's samples table spells out (`q1`, `qN`, `x`, `y`, …).
fn samples_columns_documented() -> Vec<String> {
    let text =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/formats.md")).unwrap();
    let table = text.split("## Samples CSV").nth(1).unwrap().split("\n#").next().unwrap();
    table
        .lines()
        .filter_map(|l| l.strip_prefix("| `"))
        .flat_map(|l| {
            let cell = l.split(" |").next().unwrap();
            cell.split('`')
                .step_by(2)
                .map(str::to_string)
                .filter(|w| !w.is_empty() && w.chars().all(|c| c.is_ascii_alphanumeric()))
                .collect::<Vec<_>>()
        })
        .collect()
}

/// The model file's joint model as docs/formats.md states it, computed by an independent
/// reader (cli/tests/model_forward.py, plain Python, none of ecoself's code): `predict`'s
/// end-effector at every held-out row equals it, for a model with backlash and compliance
/// learnt from a simulated arm that has both.
#[test]
fn a_model_with_backlash_and_compliance_predicts_as_its_documented_joint_model() {
    let d = tmp("extended");
    let p = |f: &str| d.join(f).to_str().unwrap().to_string();
    let sim = ecoself(&["simulate", "--backlash-deg", "0.33", "--compliance", "--out-dir", s(&d)]);
    assert!(sim.status.success(), "{}", String::from_utf8_lossy(&sim.stderr));
    let said = String::from_utf8(sim.stderr).unwrap();
    let masses: Vec<String> = said
        .lines()
        .find_map(|l| l.strip_prefix("simulated masses: "))
        .expect("simulate names the masses")
        .split(' ')
        .map(String::from)
        .collect();
    let (train, cameras, model) = (p("train.csv"), p("cameras.json"), p("m.json"));
    let mut args =
        vec!["calibrate", "--backlash", "--samples", &train, "--cameras", &cameras, "--out", &model];
    args.extend(masses.iter().map(String::as_str));
    let report = ok(ecoself(&args));
    assert!(report.contains("joint1.compliance"), "{report}");
    // Every key of the extended file is in docs/formats.md's table, and every key there is in it.
    let file = std::fs::read_to_string(&model).unwrap();
    assert_documented(&[&file], &documented_keys("formats.md", "## Model JSON"), "model JSON");
    ok(ecoself(&["predict", "--model", &model, "--samples", &p("test.csv"), "--out", &p("pred.csv")]));
    // The samples columns `simulate` writes, for the stereo pair here and for a tracker,
    // are those docs/formats.md's table names, and together every one of them (the name's
    // letters; `q1`..`qN` is `q`).
    let family = |c: &str| c.trim_end_matches(|ch: char| ch.is_ascii_digit() || ch == 'N').to_string();
    let documented: BTreeSet<String> = samples_columns_documented().iter().map(|c| family(c)).collect();
    let tracked = d.join("tracker");
    ok(ecoself(&["simulate", "--sensor", "tracker", "--backlash-deg", "0.33", "--out-dir", s(&tracked)]));
    let columns = |f: &Path| read_csv(f).0.iter().map(|c| family(c)).collect::<BTreeSet<String>>();
    let (stereo, tracker) = (columns(&d.join("train.csv")), columns(&tracked.join("train.csv")));
    assert!(
        stereo.is_subset(&documented) && tracker.is_subset(&documented),
        "{stereo:?} {tracker:?} {documented:?}"
    );
    assert_eq!(&stereo | &tracker, documented, "samples CSV columns written against docs/formats.md's");
    // Written by another program (Python's csv module), in another column order and with a
    // column ecoself does not know, the same rows predict the same: the order is free,
    // unknown columns are ignored, the approach columns are read by name.
    let shuffled = p("shuffled.csv");
    let out = Command::new("python3")
        .args(["-c", SHUFFLE_CSV, &p("test.csv"), &shuffled])
        .output()
        .expect("python3 runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    ok(ecoself(&["predict", "--model", &model, "--samples", &shuffled, "--out", &p("pred2.csv")]));
    assert_eq!(
        read_csv(&d.join("pred2.csv")),
        read_csv(&d.join("pred.csv")),
        "predictions of the reordered file"
    );
    let python = |model: &str| -> Vec<Vec<f64>> {
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/model_forward.py");
        let out = Command::new("python3")
            .arg(&script)
            .args([model, &p("test.csv")])
            .output()
            .expect("python3 runs");
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8(out.stdout)
            .unwrap()
            .lines()
            .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
            .collect()
    };
    let theirs = python(&model);
    let (_, ours) = read_csv(&d.join("pred.csv"));
    assert_eq!(theirs.len(), ours.len());
    let gap = |a: &[Vec<f64>], b: &dyn Fn(usize, usize) -> f64| {
        a.iter()
            .enumerate()
            .map(|(i, row)| (0..3).map(|k| (row[k] - b(i, k)).powi(2)).sum::<f64>().sqrt())
            .fold(0.0, f64::max)
    };
    let agreement = gap(&theirs, &|i, k| ours[i][k].parse().unwrap());
    assert!(agreement < 1e-6, "ecoself and the documented model differ by {agreement} mm");
    // The agreement is about the extension: without it, the same file predicts mm apart.
    let mut doc: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&model).unwrap()).unwrap();
    doc.as_object_mut().unwrap().remove("loads");
    doc["joints"]
        .as_array_mut()
        .unwrap()
        .iter_mut()
        .for_each(|j| drop(j.as_object_mut().unwrap().remove("backlash")));
    let stiff = p("stiff.json");
    std::fs::write(&stiff, doc.to_string()).unwrap();
    let moved = gap(&python(&stiff), &|i, k| theirs[i][k]);
    assert!(moved > 0.5, "backlash and compliance move the predictions by only {moved} mm");
    std::fs::remove_dir_all(&d).unwrap();
}

/// Inputs the data contradict are reported, not absorbed: gravity given upside down makes
/// the compliances negative together, approach sides of the wrong sign make the deadbands
/// negative, and `--json`'s `warnings` says which and why; the right inputs say nothing.
#[test]
fn masses_and_sides_the_data_contradict_are_reported() {
    let d = tmp("contradicted");
    let p = |f: &str| d.join(f).to_str().unwrap().to_string();
    ok(ecoself(&["simulate", "--backlash-deg", "0.33", "--compliance", "--out-dir", s(&d)]));
    let (train, cameras, model) = (p("train.csv"), p("cameras.json"), p("m.json"));
    let warnings = |samples: &str, down: &str| {
        let args =
            ["calibrate", "--json", "--backlash", "--link-masses", "0.05,0.2,0.05,0.15", "--down", down];
        let mut args = args.to_vec();
        args.extend(["--samples", samples, "--cameras", &cameras, "--out", &model]);
        jq(&ok(ecoself(&args)), ".warnings")
    };
    assert_eq!(warnings(&train, "0,1,0"), "[]");
    let upside_down = warnings(&train, "0,-1,0");
    assert!(
        upside_down.contains("compliance values are") && upside_down.contains("direction of gravity"),
        "{upside_down}"
    );
    // Every approach column negated: the sides as a reversed encoder would give them.
    let text = std::fs::read_to_string(&train).unwrap();
    let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    let flipped: String = text
        .lines()
        .enumerate()
        .map(|(n, l)| {
            let cells = l.split(',').zip(&header).map(|(c, h)| match (n, h.starts_with("approach")) {
                (1.., true) => (-c.parse::<i8>().unwrap()).to_string(),
                _ => c.to_string(),
            });
            cells.collect::<Vec<_>>().join(",") + "\n"
        })
        .collect();
    std::fs::write(d.join("flipped.csv"), flipped).unwrap();
    let reversed = warnings(&p("flipped.csv"), "0,1,0");
    assert!(reversed.contains("joint1.backlash = -") && reversed.contains("approach sides"), "{reversed}");
    std::fs::remove_dir_all(&d).unwrap();
}
