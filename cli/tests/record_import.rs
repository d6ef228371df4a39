//! `ecoself record --from-candump` checked by parties other than ecoself: python-can's
//! `CanutilsLogWriter` writes the `candump -l` log of a simulated 6-joint arm (CiA 402,
//! ODrive and a 29-bit custom mapping, encoded by `FrameEncoder`) with a remote, an error
//! and a CAN FD frame; PyPI's `mcap` reader checks the recording (channels, schemas, counts,
//! every message against its JSON Schema, the frames and detections as written, and a copy
//! cut at 2/3 read by its streaming reader up to the cut: cli/tests/record_import.py); and
//! the daemon's own `FrameDecoder` reads the joint trajectory back out of it. The same log
//! printed by can-utils itself (`log2asc` there, `asc2log` back) imports to the same frames.
//! Bad input: counted skips with FILE:LINE, refusals that leave no file and an old one
//! untouched.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use drivers::can::{CanConfig, FieldMapping, FrameDecoder, FrameEncoder, JointSource};
use recording::{read_file, Record};
use serde_json::json;

fn ecoself(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ecoself")).args(args).output().expect("runs")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ecoself-record-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn ok(out: Output, what: &str) -> (String, String) {
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    );
    assert!(out.status.success(), "{what} failed:\n{stdout}\n{stderr}");
    (stdout, stderr)
}

/// The Python with python-can, mcap and jsonschema: $ECOSELF_PYTHON, or scripts/test.sh's venv.
fn python() -> PathBuf {
    let p = std::env::var_os("ECOSELF_PYTHON").map(PathBuf::from).unwrap_or_else(|| {
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).parent().unwrap().join("target/py-venv/bin/python")
    });
    let has = Command::new(&p)
        .args(["-c", "import can, mcap, jsonschema"])
        .output()
        .is_ok_and(|o| o.status.success());
    assert!(
        has,
        "{} cannot import python-can, mcap and jsonschema: run scripts/test.sh (it installs them into \
         target/py-venv) or set ECOSELF_PYTHON to a Python that has them",
        p.display()
    );
    p
}

fn script(args: &[&str]) -> String {
    let py = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/record_import.py");
    let out = Command::new(python()).arg(py).args(args).output().expect("python runs");
    ok(out, &format!("record_import.py {}", args[0])).0
}

/// CLOCK_REALTIME at the run's start (µs) and CLOCK_MONOTONIC then (ns): the offset the
/// import needs is their difference.
const REALTIME_START_US: u64 = 1_765_800_000_123_456;
const MONOTONIC_START_NS: u64 = 4_321_000_000_000;
const OFFSET_NS: i64 = (REALTIME_START_US * 1000 - MONOTONIC_START_NS) as i64;
const SECONDS: u64 = 8;
/// Skipped lines `ecoself record` names on stderr before it only counts them
/// (`record::Skipped::SHOWN`).
const SHOWN_SKIPPED: usize = 10;

fn config() -> CanConfig {
    let mut joints: Vec<JointSource> = (1..=4)
        .map(|node_id| JointSource::Cia402 {
            node_id,
            tpdo: 1,
            byte_offset: 0,
            counts_per_rev: 65536.0,
            offset_rad: 0.0,
        })
        .collect();
    joints.push(JointSource::Odrive { node_id: 5, offset_rad: 0.0 });
    joints.push(JointSource::Custom(FieldMapping {
        id: 0x1234_5678,
        extended: true,
        byte_offset: 2,
        width: 4,
        signed: true,
        byte_order: drivers::can::ByteOrder::Big,
        encoding: drivers::can::Encoding::Integer,
        scale: 1e-5,
        offset_rad: 0.0,
        unwrap_period: None,
    }));
    CanConfig::new("can0", joints)
}

/// The arm's motor readings at `t` s: each joint swings on its own frequency.
fn q(j: usize, t: f64) -> f64 {
    (0.4 + 0.1 * j as f64) * (std::f64::consts::TAU * (0.2 + 0.07 * j as f64) * t + j as f64).sin()
}

/// Frame `i` of a millisecond is sent `i · 37` µs into it.
fn frame_time_us(ms: u64, i: usize) -> u64 {
    REALTIME_START_US + ms * 1000 + i as u64 * 37
}

/// The frames python-can is to write: the arm's at 1 kHz, and at 0.5 s a remote request, an
/// error frame and a CAN FD frame with bit-rate switch.
fn frames() -> Vec<serde_json::Value> {
    let encoder = FrameEncoder::from_config(&config()).unwrap();
    let mut out = Vec::new();
    for ms in 0..SECONDS * 1000 {
        let qs: Vec<f64> = (0..6).map(|j| q(j, ms as f64 * 1e-3)).collect();
        for (i, f) in encoder.encode(&qs).iter().enumerate() {
            let hex: String = f.data.iter().map(|b| format!("{b:02X}")).collect();
            let extended = f.id_word & libc::CAN_EFF_FLAG != 0;
            out.push(json!({ "t_us": frame_time_us(ms, i), "id": f.id_word & libc::CAN_EFF_MASK,
                "ext": extended, "rtr": false, "err": false, "fd": false, "brs": false, "data": hex }));
        }
        if ms == 500 {
            let t = frame_time_us(ms, 7);
            let special = |id: u32, rtr: bool, err: bool, fd: bool, data: &str| json!({ "t_us": t, "id": id, "ext": false, "rtr": rtr, "err": err, "fd": fd, "brs": fd, "data": data });
            out.push(special(0x701, true, false, false, ""));
            out.push(special(0, false, true, false, "0000080000000000"));
            out.push(special(0x300, false, false, true, "000102030405060708090A0B"));
        }
    }
    out
}

/// Two cameras at 60 Hz over the run, received 4 ms after capture: two markers a frame (σ
/// known in one camera, unknown in the other), every tenth frame none.
fn detections_csv() -> (String, usize) {
    let mut csv = format!(
        "# detections of the simulated run\n# realtime_minus_monotonic_ns={OFFSET_NS}\n\
         received_ns,camera_id,frame_seq,capture_time_ns,marker_id,u,v,sigma_px\n"
    );
    let mut n = 0;
    for k in 0..SECONDS * 60 {
        for camera in 0..2u64 {
            let capture = MONOTONIC_START_NS + k * 16_666_667 + camera * 1_000_000;
            let received = capture + 4_000_000;
            if k % 10 == 3 {
                csv += &format!("{received},{camera},{k},{capture},,,,\n");
            } else {
                for id in [7u64, 11] {
                    let u = 320.0 + 100.0 * (k as f64 * 0.01 + id as f64).sin();
                    let v = 240.0 + 80.0 * (k as f64 * 0.013 + id as f64).cos() / 3.0;
                    let sigma = if camera == 0 { "0.25".to_string() } else { String::new() };
                    csv += &format!("{received},{camera},{k},{capture},{id},{u},{v},{sigma}\n");
                }
            }
            n += 1;
        }
    }
    (csv, n)
}

#[test]
fn a_python_can_log_imports_and_reads_back_in_pythons_mcap_and_the_daemons_decoder() {
    let d = tmp("python");
    let (frames_json, log, csv, out) =
        (d.join("frames.json"), d.join("run.log"), d.join("detections.csv"), d.join("run.mcap"));
    let sent = frames();
    std::fs::write(&frames_json, serde_json::to_string(&sent).unwrap()).unwrap();
    script(&["write-log", s(&frames_json), s(&log)]);
    let (text, n_frames) = detections_csv();
    std::fs::write(&csv, text).unwrap();

    let (stdout, stderr) = ok(
        ecoself(&["record", "--from-candump", s(&log), "--detections", s(&csv), "--out", s(&out)]),
        "ecoself record",
    );
    assert!(stdout.contains(&format!("{} CAN frames", sent.len())), "{stdout}");
    assert!(stdout.contains(&format!("{n_frames} detection frames")), "{stdout}");
    assert!(!stderr.contains("warning"), "{stderr}");

    let expected = d.join("expected.json");
    let channels: Vec<_> =
        recording::topics::ALL.iter().map(|t| json!([t, recording::json::schema_name(t).unwrap()])).collect();
    let e = json!({ "offset_ns": OFFSET_NS, "channels": channels, "recording_version": recording::RECORDING_VERSION });
    std::fs::write(&expected, e.to_string()).unwrap();
    let report = script(&["check", s(&out), s(&frames_json), s(&csv), s(&expected)]);
    assert!(
        report.contains(&format!("checked {} CAN frames, {n_frames} detection frames", sent.len())),
        "{report}"
    );

    // The daemon's decoder reads the trajectory back: every joint at every millisecond, at
    // its frame's monotonic time, within half an encoder step.
    let mut decoder = FrameDecoder::from_config(&config()).unwrap();
    let (mut readings, mut rejected) = (Vec::new(), Vec::new());
    let stats = read_file(&out, |e| {
        if let Record::Can(f) = e.record {
            if let Err(r) = decoder.decode(&f, &mut readings) {
                rejected.push(r.to_string());
            }
        }
    })
    .unwrap();
    assert_eq!(stats.skipped(), 0, "{stats:?}");
    assert_eq!(rejected.len(), 3, "{rejected:?}");
    assert!(
        rejected[0].contains("remote")
            && rejected[1].contains("error frame")
            && rejected[2].contains("0x300")
    );
    assert_eq!(readings.len(), 6 * SECONDS as usize * 1000);
    let step = [std::f64::consts::TAU / 65536.0; 4].into_iter().chain([1e-6, 1e-5]).collect::<Vec<_>>();
    for r in &readings {
        let ms = (r.time_ns - MONOTONIC_START_NS) / 1_000_000;
        assert_eq!(r.time_ns, frame_time_us(ms, r.joint) * 1000 - OFFSET_NS as u64, "{r:?}");
        let want = q(r.joint, ms as f64 * 1e-3);
        assert!((r.q_rad - want).abs() <= step[r.joint] / 2.0 + 1e-12, "{r:?}: expected {want}");
    }
}

/// Runs a can-utils tool, which the tests need installed (scripts/test.sh installs them).
fn can_utils(tool: &str, args: &[&str]) {
    let out = Command::new(tool)
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("{tool} cannot run ({e}): install can-utils (scripts/test.sh does)"));
    ok(out, tool);
}

/// The CAN frames of a recording: id word, payload, time.
fn can_frames(path: &Path) -> Vec<(u32, Vec<u8>, u64)> {
    let mut frames = Vec::new();
    read_file(path, |e| {
        if let Record::Can(f) = e.record {
            frames.push((f.id_word, f.payload().to_vec(), f.time_ns));
        }
    })
    .unwrap();
    frames
}

#[test]
fn a_log_printed_by_can_utils_itself_imports_to_the_same_frames() {
    // python-can's log through can-utils' log2asc and back through asc2log, whose output is
    // printed by can-utils' own lib.c (remote, error and FD frames included). asc2log takes
    // the start time from the ASC header or the clock, so the offset is read off its first
    // stamp; the relative times must survive to the microsecond.
    let d = tmp("can-utils");
    let (frames_json, log, csv) = (d.join("frames.json"), d.join("run.log"), d.join("detections.csv"));
    std::fs::write(&frames_json, serde_json::to_string(&frames()).unwrap()).unwrap();
    script(&["write-log", s(&frames_json), s(&log)]);
    std::fs::write(&csv, detections_csv().0).unwrap();
    let (asc, printed) = (d.join("run.asc"), d.join("printed.log"));
    can_utils("log2asc", &["-I", s(&log), "-O", s(&asc), "can0"]);
    can_utils("asc2log", &["-I", s(&asc), "-O", s(&printed)]);
    let text = std::fs::read_to_string(&printed).unwrap();
    let first = text.lines().next().unwrap();
    let (secs, micros) = first[1..first.find(')').unwrap()].split_once('.').unwrap();
    let start_ns = secs.parse::<i64>().unwrap() * 1_000_000_000 + micros.parse::<i64>().unwrap() * 1000;
    let offset = start_ns - MONOTONIC_START_NS as i64;
    // asc2log dates the log by the clock when it cannot read the ASC header's date, and then
    // prints a stamp that falls on a whole second as `(S.1000000)`, seven digits, one second
    // short (seen in a CI run: 8 such lines of 48,003). That is no candump stamp: the
    // import must skip each such line, name it and count it, and keep every other frame.
    let misprinted: Vec<u64> = text
        .lines()
        .filter_map(|l| {
            l.strip_prefix('(')?.split_once(".1000000)").map(|(secs, _)| secs.parse::<u64>().unwrap())
        })
        .map(|secs| ((secs as i64 + 1) * 1_000_000_000 - offset) as u64)
        .collect();
    println!("{} lines misprinted by asc2log", misprinted.len());
    let (a, b) = (d.join("python-can.mcap"), d.join("can-utils.mcap"));
    ok(record(&log, &csv, &a, &[]), "record of python-can's log");
    let imported = record(&printed, &csv, &b, &["--realtime-minus-monotonic-ns", &offset.to_string()]);
    let warnings = String::from_utf8_lossy(&imported.stderr).matches("(skipped)").count();
    ok(imported, "record of asc2log's");
    assert_eq!(
        warnings,
        misprinted.len().min(SHOWN_SKIPPED),
        "each misprinted line named (at most {SHOWN_SKIPPED})"
    );
    let (a, b) = (can_frames(&a), can_frames(&b));
    let a: Vec<_> = a.into_iter().filter(|f| !misprinted.contains(&f.2)).collect();
    assert_eq!(a.len(), b.len(), "every frame but the {} misprinted", misprinted.len());
    for (x, y) in a.iter().zip(&b) {
        assert_eq!((x.0, x.2), (y.0, y.2), "{x:?} against {y:?}");
        // The ASC format keeps no error frame data: only its id survives.
        if x.0 & libc::CAN_ERR_FLAG == 0 {
            assert_eq!(x.1, y.1, "{x:?} against {y:?}");
        }
    }
    assert!(b.iter().any(|f| f.0 & libc::CAN_RTR_FLAG != 0) && b.iter().any(|f| f.1.len() == 12));
}

/// A small log and CSV of one run, 10 frames at 1 ms and 2 detections inside them.
fn small_run(d: &Path, log_extra: &str) -> (PathBuf, PathBuf) {
    let log = d.join("small.log");
    let mut text: String =
        (0..10).map(|i| format!("(1000.{:06}) can0 181#{:02X}00000000000000\n", i * 1000, i)).collect();
    text += log_extra;
    std::fs::write(&log, text).unwrap();
    let csv = d.join("small.csv");
    std::fs::write(
        &csv,
        "received_ns,camera_id,frame_seq,capture_time_ns,marker_id,u,v,sigma_px\n\
         10002000000,0,1,10001000000,3,100.5,200.5,0.5\n10005000000,0,2,10004000000,,,,\n",
    )
    .unwrap();
    (log, csv)
}

fn record(log: &Path, csv: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut args = vec!["record", "--from-candump", s(log), "--detections", s(csv), "--out", s(out)];
    args.extend_from_slice(extra);
    ecoself(&args)
}

#[test]
fn garbage_lines_are_skipped_and_backward_stamps_held_each_named_and_counted() {
    let d = tmp("garbage");
    let extra = "(1000.020000) can0 181#0G\n(1000.000500) can0 181#01\nthis is no frame\n\
                 (1000.030000) can0 181##0"
        .to_owned()
        + &"00".repeat(65)
        + "\n(1000.040000) can0 181#FF\n";
    let (log, csv) = small_run(&d, &extra);
    let out = d.join("s.mcap");
    let (stdout, stderr) =
        ok(record(&log, &csv, &out, &["--realtime-minus-monotonic-ns", "990000000000"]), "record");
    for (line, reason) in [
        (11, "`G` is no hex digit"),
        (12, "before the previous frame"),
        (13, "timestamp `this`"),
        (14, "CAN FD frame with 65 data bytes; at most 64"),
    ] {
        assert!(
            stderr.contains(&format!("{}:{line}: ", log.display())) && stderr.contains(reason),
            "{stderr}"
        );
    }
    assert!(
        stdout.contains("15 lines, 12 frames of can0")
            && stdout.contains("1 stamps held (the clock went back), skipped: malformed: 3;"),
        "{stdout}"
    );
    let mut times = Vec::new();
    read_file(&out, |e| times.push((e.time_ns, matches!(e.record, Record::Can(_))))).unwrap();
    assert_eq!(times.len(), 14);
    // Line 12's frame keeps its place, at line 10's stamp (1000.009 s).
    assert_eq!(times.iter().filter(|&&t| t == (10_009_000_000, true)).count(), 2, "{times:?}");
    assert!(times.windows(2).all(|w| w[0].0 <= w[1].0), "{times:?}");
    assert_eq!(times[2], (10_002_000_000, true), "a tie puts the CAN frame first");
    assert_eq!(times[3], (10_002_000_000, false));
    // The same inputs make the same bytes (nothing of the import's own time goes in).
    let again = d.join("again.mcap");
    ok(record(&log, &csv, &again, &["--realtime-minus-monotonic-ns", "990000000000"]), "record again");
    assert!(std::fs::read(&out).unwrap() == std::fs::read(&again).unwrap(), "two imports differ");
}

#[test]
fn an_import_that_is_not_usable_fails_and_leaves_the_old_output_alone() {
    let d = tmp("refused");
    let (log, csv) = small_run(&d, "");
    let out = d.join("s.mcap");
    std::fs::write(&out, b"the previous recording").unwrap();
    let unchanged = |out: &Path| {
        assert_eq!(std::fs::read(out).unwrap(), b"the previous recording");
        let left: Vec<_> = std::fs::read_dir(out.parent().unwrap())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|name| name.contains(".tmp"))
            .collect();
        assert!(left.is_empty(), "a temporary file was left: {left:?}");
    };
    let fails = |o: Output, needle: &str| {
        let err = String::from_utf8_lossy(&o.stderr).into_owned();
        assert!(!o.status.success() && err.contains(needle), "should fail with `{needle}`: {err}");
    };
    // The offset of another boot: the streams miss each other.
    fails(
        record(&log, &csv, &out, &["--realtime-minus-monotonic-ns", "-5"]),
        "the streams do not overlap in time",
    );
    unchanged(&out);
    fails(record(&log, &csv, &out, &[]), "no clock offset");
    unchanged(&out);
    // A file of another format: every line skipped.
    let asc = d.join("other.log");
    std::fs::write(
        &asc,
        "date Mon Dec 15 12:00:00 2026\nbase hex timestamps absolute\n   0.001 1 181 Rx d 1 00\n",
    )
    .unwrap();
    fails(record(&asc, &csv, &out, &["--realtime-minus-monotonic-ns", "0"]), "not a usable candump -l log");
    unchanged(&out);
    fails(
        record(&log, &csv, &out, &["--realtime-minus-monotonic-ns", "0", "--interface", "can1"]),
        "0 frames of can1, 10 of other interfaces",
    );
    unchanged(&out);
    let bad_header = d.join("bad.csv");
    std::fs::write(&bad_header, "t,camera,u,v\n").unwrap();
    fails(
        record(&log, &bad_header, &out, &["--realtime-minus-monotonic-ns", "0"]),
        "bad.csv:1: the header is `t,camera,u,v`",
    );
}
