//! Compiles `include/ecoself_shm.h` with the system C compiler and checks that every struct
//! has the same size, alignment and field offsets as its Rust twin, that the constants and
//! service names agree, and that each struct is labelled with its iceoryx2 type name.

use std::fmt::Write as _;
use std::mem::{align_of, offset_of, size_of};
use std::path::PathBuf;
use std::process::Command;

use iceoryx2::prelude::ZeroCopySend;
use shm_types::*;

/// One checked struct: C name, iceoryx2 type name, and `(line, expected)` pairs, where `line`
/// is the C expression printed and `expected` the Rust value.
struct Layout {
    c_name: &'static str,
    type_name: &'static str,
    checks: Vec<(String, usize)>,
    size: usize,
    /// `(name, offset, Rust type)` in declaration order (`docs/io.md` is checked against it).
    fields: Vec<(&'static str, usize, &'static str)>,
}

/// Size of the field `f` selects.
fn field_size<S, F>(_f: fn(&S) -> &F) -> usize {
    size_of::<F>()
}

/// Rust type name of the field `f` selects.
fn field_type<S, F>(_f: fn(&S) -> &F) -> &'static str {
    std::any::type_name::<F>()
}

/// The payload tables of `docs/io.md`, checked against `layouts()`.
mod io_doc;

macro_rules! layout {
    ($rust:ty, $c:literal, [$($field:ident),* $(,)?]) => {{
        let mut checks = vec![
            (format!("sizeof({})", $c), size_of::<$rust>()),
            (format!("_Alignof({})", $c), align_of::<$rust>()),
        ];
        $(checks.push((format!("offsetof({}, {})", $c, stringify!($field)), offset_of!($rust, $field)));)*
        // Each field's size too: a trailing `float` where Rust has an `f64` keeps every offset
        // and, padded, the struct's size.
        $(checks.push((
            format!("sizeof((({} *)0)->{})", $c, stringify!($field)),
            field_size(|s: &$rust| &s.$field),
        ));)*
        let field_bytes = 0 $(+ field_size(|s: &$rust| &s.$field))*;
        assert_eq!(field_bytes, size_of::<$rust>(), "{} has implicit padding", $c);
        let fields =
            vec![$((stringify!($field), offset_of!($rust, $field), field_type(|s: &$rust| &s.$field))),*];
        Layout {
            c_name: $c,
            // SAFETY: type_name only returns the derive's string literal.
            type_name: unsafe { <$rust as ZeroCopySend>::type_name() },
            checks,
            size: size_of::<$rust>(),
            fields,
        }
    }};
}

fn layouts() -> Vec<Layout> {
    vec![
        layout!(Marker, "ecoself_marker", [u, v, sigma_px, id, reserved]),
        layout!(
            CameraDetections,
            "ecoself_camera_detections",
            [format_version, camera_id, frame_seq, capture_time_ns, n_markers, reserved, markers]
        ),
        layout!(JointParams, "ecoself_joint_params", [d_mm, r_mm, alpha_rad, offset_rad, gear, beta_rad]),
        layout!(BaseTransform, "ecoself_base_transform", [rotation, translation_mm]),
        layout!(
            CameraParams,
            "ecoself_camera_params",
            [
                width,
                height,
                fx,
                fy,
                skew,
                cx,
                cy,
                k1,
                k2,
                p1,
                p2,
                k3,
                rotation,
                translation_mm,
                intrinsics_sigma
            ]
        ),
        layout!(FitStats, "ecoself_fit_stats", [rms_3d_mm, rms_px, camera_rms_px]),
        layout!(
            ModelSnapshot,
            "ecoself_model_snapshot",
            [
                format_version,
                flags,
                model_version,
                parent_version,
                created_realtime_ns,
                samples_fitted,
                samples_first_ns,
                samples_last_ns,
                n_joints,
                n_cameras,
                joints,
                joints_sigma,
                base,
                base_sigma,
                tool_mm,
                tool_sigma_mm,
                cameras,
                fit
            ]
        ),
        layout!(PredictionRequest, "ecoself_prediction_request", [format_version, n_joints, request_id, q]),
        layout!(PixelPrediction, "ecoself_pixel_prediction", [u, v, sigma_u, sigma_v, visible, reserved]),
        layout!(
            PredictionReply,
            "ecoself_prediction_reply",
            [
                format_version,
                status,
                request_id,
                model_version,
                n_cameras,
                reserved,
                xyz_mm,
                xyz_cov_mm2,
                cameras
            ]
        ),
        layout!(
            InputCounters,
            "ecoself_input_counters",
            [
                can_decoded,
                can_malformed,
                can_unknown_id,
                can_error_frames,
                can_bus_off,
                can_interruptions,
                det_accepted,
                det_malformed,
                det_non_finite,
                det_out_of_image,
                det_unknown_camera,
                det_time_backwards,
                det_time_future,
                can_rx_overflow,
                det_seq_lost
            ]
        ),
        layout!(
            DaemonStatus,
            "ecoself_daemon_status",
            [
                format_version,
                state,
                time_ns,
                active_model_version,
                samples_total,
                samples_buffered,
                inputs,
                last_residuals,
                previous_model_version,
                candidate_model_version,
                alarms,
                last_alarm_seq,
                last_alarm_delay_samples,
                camera_latency_ns,
                camera_latency_sigma_ns,
                persist_failures,
                estimation_failures,
                estimation_panics,
                estimator_restarts,
                estimations_finished
            ]
        ),
        layout!(
            CommandRequest,
            "ecoself_command_request",
            [format_version, command, request_id, expected_version]
        ),
        layout!(
            CommandReply,
            "ecoself_command_reply",
            [format_version, status, request_id, active_model_version, candidate_model_version]
        ),
        layout!(
            CalibrationNeeds,
            "ecoself_calibration_needs",
            [
                format_version,
                n_joints,
                home_needed,
                random_needed,
                arc_needed,
                next_kind,
                next_joint,
                home_q,
                next_q
            ]
        ),
        layout!(
            ToolRequest,
            "ecoself_tool_request",
            [format_version, reserved, request_id, expected_version, tool_mass_kg]
        ),
        layout!(ToolReply, "ecoself_tool_reply", [format_version, status, request_id, active_model_version]),
    ]
}

/// `(C macro, Rust value)` pairs.
type IntConstants = Vec<(&'static str, u64)>;
type StrConstants = Vec<(&'static str, &'static str)>;

/// Integer and string constants the header must define as Rust does.
fn constants() -> (IntConstants, StrConstants) {
    let ints = vec![
        ("ECOSELF_FORMAT_VERSION", u64::from(FORMAT_VERSION)),
        ("ECOSELF_MAX_JOINTS", MAX_JOINTS as u64),
        ("ECOSELF_MAX_CAMERAS", MAX_CAMERAS as u64),
        ("ECOSELF_DETECTIONS_SUBSCRIBER_BUFFER", detection_service::SUBSCRIBER_BUFFER as u64),
        ("ECOSELF_DETECTIONS_MAX_SUBSCRIBERS", detection_service::MAX_SUBSCRIBERS as u64),
        ("ECOSELF_MAX_MARKERS", MAX_MARKERS as u64),
        ("ECOSELF_MODEL_FLAG_FITTED", u64::from(model_flags::FITTED)),
        ("ECOSELF_MODEL_FLAG_CAMERAS_REFINED", u64::from(model_flags::CAMERAS_REFINED)),
        ("ECOSELF_MODEL_FLAG_DRIFT_SUSPECTED", u64::from(model_flags::DRIFT_SUSPECTED)),
        ("ECOSELF_MODEL_FLAG_EXTENDED", u64::from(model_flags::EXTENDED)),
        ("ECOSELF_PREDICTION_OK", PredictionStatus::Ok as u64),
        ("ECOSELF_PREDICTION_NO_MODEL", PredictionStatus::NoModel as u64),
        ("ECOSELF_PREDICTION_WRONG_JOINT_COUNT", PredictionStatus::WrongJointCount as u64),
        ("ECOSELF_PREDICTION_NON_FINITE_INPUT", PredictionStatus::NonFiniteInput as u64),
        ("ECOSELF_PREDICTION_WRONG_FORMAT_VERSION", PredictionStatus::WrongFormatVersion as u64),
        ("ECOSELF_STATE_UNINITIALISED", DaemonState::Uninitialised as u64),
        ("ECOSELF_STATE_COLLECTING", DaemonState::Collecting as u64),
        ("ECOSELF_STATE_CALIBRATED", DaemonState::Calibrated as u64),
        ("ECOSELF_STATE_MONITORING", DaemonState::Monitoring as u64),
        ("ECOSELF_STATE_DRIFT", DaemonState::Drift as u64),
        ("ECOSELF_STATE_ADAPTING", DaemonState::Adapting as u64),
        ("ECOSELF_STATE_PROMOTED", DaemonState::Promoted as u64),
        ("ECOSELF_COMMAND_APPROVE", CommandKind::Approve as u64),
        ("ECOSELF_COMMAND_ROLLBACK", CommandKind::Rollback as u64),
        ("ECOSELF_COMMAND_OK", CommandStatus::Ok as u64),
        ("ECOSELF_COMMAND_NO_CANDIDATE", CommandStatus::NoCandidate as u64),
        ("ECOSELF_COMMAND_NO_PREVIOUS", CommandStatus::NoPrevious as u64),
        ("ECOSELF_COMMAND_VERSION_MISMATCH", CommandStatus::VersionMismatch as u64),
        ("ECOSELF_COMMAND_PERSIST_FAILED", CommandStatus::PersistFailed as u64),
        ("ECOSELF_COMMAND_UNKNOWN_COMMAND", CommandStatus::UnknownCommand as u64),
        ("ECOSELF_COMMAND_WRONG_FORMAT_VERSION", CommandStatus::WrongFormatVersion as u64),
        ("ECOSELF_NEXT_POSE_NONE", NextPose::None as u64),
        ("ECOSELF_NEXT_POSE_HOME", NextPose::Home as u64),
        ("ECOSELF_NEXT_POSE_ARC", NextPose::Arc as u64),
        ("ECOSELF_NEXT_POSE_ANYWHERE", NextPose::Anywhere as u64),
        ("ECOSELF_NEXT_POSE_PROPOSED", NextPose::Proposed as u64),
        ("ECOSELF_TOOL_OK", ToolStatus::Ok as u64),
        ("ECOSELF_TOOL_NO_MODEL", ToolStatus::NoModel as u64),
        ("ECOSELF_TOOL_NO_COMPLIANCE", ToolStatus::NoCompliance as u64),
        ("ECOSELF_TOOL_INVALID_MASS", ToolStatus::InvalidMass as u64),
        ("ECOSELF_TOOL_VERSION_MISMATCH", ToolStatus::VersionMismatch as u64),
        ("ECOSELF_TOOL_PERSIST_FAILED", ToolStatus::PersistFailed as u64),
        ("ECOSELF_TOOL_WRONG_FORMAT_VERSION", ToolStatus::WrongFormatVersion as u64),
    ];
    let strings = vec![
        ("ECOSELF_SERVICE_DETECTIONS", service_names::DETECTIONS),
        ("ECOSELF_SERVICE_MODEL", service_names::MODEL),
        ("ECOSELF_SERVICE_MODEL_CHANGED", service_names::MODEL_CHANGED),
        ("ECOSELF_SERVICE_PREDICT", service_names::PREDICT),
        ("ECOSELF_SERVICE_PREDICT_REQUESTED", service_names::PREDICT_REQUESTED),
        ("ECOSELF_SERVICE_PREDICT_ANSWERED", service_names::PREDICT_ANSWERED),
        ("ECOSELF_SERVICE_STATUS", service_names::STATUS),
        ("ECOSELF_SERVICE_COMMAND", service_names::COMMAND),
        ("ECOSELF_SERVICE_COMMAND_REQUESTED", service_names::COMMAND_REQUESTED),
        ("ECOSELF_SERVICE_COMMAND_ANSWERED", service_names::COMMAND_ANSWERED),
        ("ECOSELF_SERVICE_NEEDS", service_names::NEEDS),
        ("ECOSELF_SERVICE_TOOL", service_names::TOOL),
        ("ECOSELF_SERVICE_TOOL_REQUESTED", service_names::TOOL_REQUESTED),
        ("ECOSELF_SERVICE_TOOL_ANSWERED", service_names::TOOL_ANSWERED),
    ];
    (ints, strings)
}

fn header_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("include/ecoself_shm.h")
}

#[test]
fn c_header_matches_rust_layout() {
    let layouts = layouts();
    let (ints, strings) = constants();

    let mut src = String::from(
        "#include <stdio.h>\n#include <stddef.h>\n#include \"ecoself_shm.h\"\nint main(void) {\n",
    );
    let mut expected = String::new();
    for l in &layouts {
        for (expr, value) in &l.checks {
            writeln!(src, "  printf(\"%s %zu\\n\", \"{expr}\", (size_t)({expr}));").unwrap();
            writeln!(expected, "{expr} {value}").unwrap();
        }
    }
    for (name, value) in &ints {
        writeln!(src, "  printf(\"%s %llu\\n\", \"{name}\", (unsigned long long)({name}));").unwrap();
        writeln!(expected, "{name} {value}").unwrap();
    }
    for (name, value) in &strings {
        writeln!(src, "  printf(\"%s %s\\n\", \"{name}\", {name});").unwrap();
        writeln!(expected, "{name} {value}").unwrap();
    }
    src.push_str("  return 0;\n}\n");

    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("c_header");
    std::fs::create_dir_all(&dir).unwrap();
    let c_file = dir.join("layout.c");
    let exe = dir.join("layout");
    std::fs::write(&c_file, &src).unwrap();
    let include = header_path().parent().unwrap().to_path_buf();
    let cc = Command::new("cc")
        .args(["-std=c11", "-Wall", "-Wextra", "-Werror", "-I"])
        .arg(&include)
        .arg(&c_file)
        .arg("-o")
        .arg(&exe)
        .output()
        .expect("running cc (install a C compiler)");
    assert!(cc.status.success(), "cc failed on the header:\n{}", String::from_utf8_lossy(&cc.stderr));
    let run = Command::new(&exe).output().unwrap();
    assert!(run.status.success());
    let actual = String::from_utf8(run.stdout).unwrap();
    for (a, e) in actual.lines().zip(expected.lines()) {
        assert_eq!(a, e, "C (left) and Rust (right) disagree");
    }
    assert_eq!(actual.lines().count(), expected.lines().count());
}

#[test]
fn c_header_labels_each_struct_with_its_iceoryx2_type_name() {
    let header = std::fs::read_to_string(header_path()).unwrap();
    for l in layouts() {
        let label = format!("/* type name \"{}\" */\ntypedef struct {} {{", l.type_name, l.c_name);
        assert!(header.contains(&label), "header lacks `{label}`");
    }
}

/// Compiles and runs `main_body` (C, with `ecoself_shm.h` included and `buf` holding the
/// bytes of `input`), returning its stdout.
fn run_c(name: &str, input: &[u8], main_body: &str) -> String {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("c_header");
    std::fs::create_dir_all(&dir).unwrap();
    let data = dir.join(format!("{name}.bin"));
    std::fs::write(&data, input).unwrap();
    let src = format!(
        "#include <stdio.h>\n#include <string.h>\n#include \"ecoself_shm.h\"\n\
         int main(int argc, char **argv) {{\n  static unsigned char buf[1 << 16];\n\
         FILE *f = fopen(argv[1], \"rb\");\n  if (!f) return 2;\n  size_t n = fread(buf, 1, sizeof buf, f);\n\
         fclose(f);\n  (void)argc;\n  (void)n;\n{main_body}\n  return 0;\n}}\n"
    );
    let c_file = dir.join(format!("{name}.c"));
    let exe = dir.join(name);
    std::fs::write(&c_file, src).unwrap();
    let cc = Command::new("cc")
        .args(["-std=c11", "-Wall", "-Wextra", "-Werror", "-I"])
        .arg(header_path().parent().unwrap())
        .arg(&c_file)
        .arg("-o")
        .arg(&exe)
        .output()
        .expect("running cc");
    assert!(cc.status.success(), "cc: {}", String::from_utf8_lossy(&cc.stderr));
    let run = Command::new(&exe).arg(&data).output().unwrap();
    assert!(run.status.success());
    String::from_utf8(run.stdout).unwrap()
}

#[test]
fn c_reads_the_values_rust_writes() {
    let mut m = ModelSnapshot::empty(0x0102_0304_0506_0708);
    m.n_joints = 3;
    m.joints[2].alpha_rad = -1.25e-3;
    m.joints_sigma[2].gear = 0.0625;
    m.cameras[3].height = 2160;
    m.cameras[3].k2 = 3.5e-7;
    m.cameras[3].k3 = -0.03125;
    m.cameras[3].intrinsics_sigma[9] = 0.5;
    m.cameras[3].rotation[5] = -0.5;
    m.fit.camera_rms_px[3] = 0.75;
    let out = run_c(
        "read_model",
        m.as_bytes(),
        "  ecoself_model_snapshot m;\n  memcpy(&m, buf, sizeof m);\n\
         printf(\"%llu %u %.17g %.17g %u %.17g %.17g %.17g %.17g %.17g %d\\n\", (unsigned long long)m.model_version,\n\
         m.n_joints, m.joints[2].alpha_rad, m.joints_sigma[2].gear, m.cameras[3].height, m.cameras[3].k2,\n\
         m.cameras[3].k3, m.cameras[3].intrinsics_sigma[9],\n\
         m.cameras[3].rotation[5], m.fit.camera_rms_px[3], m.tool_sigma_mm[1] != m.tool_sigma_mm[1]);",
    );
    assert_eq!(
        out.trim(),
        "72623859790382856 3 -0.00125 0.0625 2160 3.4999999999999998e-07 -0.03125 0.5 -0.5 0.75 1"
    );

    let mut d = CameraDetections::new(2, 99, 123_456_789_012);
    d.push(Marker { u: 10.5, v: -0.25, sigma_px: 0.3, id: 41, reserved: 0 });
    d.push(Marker::new(42, 639.5, 479.5));
    let out = run_c(
        "read_detections",
        d.as_bytes(),
        "  ecoself_camera_detections d;\n  memcpy(&d, buf, sizeof d);\n\
         printf(\"%u %llu %llu %u\", d.camera_id, (unsigned long long)d.frame_seq,\n\
         (unsigned long long)d.capture_time_ns, d.n_markers);\n\
         for (unsigned i = 0; i < d.n_markers; i++) printf(\" %u:%.17g,%.17g,%.17g\", d.markers[i].id,\n\
         d.markers[i].u, d.markers[i].v, d.markers[i].sigma_px);\n  printf(\"\\n\");",
    );
    assert_eq!(out.trim(), "2 99 123456789012 2 41:10.5,-0.25,0.29999999999999999 42:639.5,479.5,nan");

    let t = ToolRequest::new(0x0A0B_0C0D_0E0F_1011, 0x0102_0304_0506_0708, 0.4);
    let out = run_c(
        "read_tool",
        t.as_bytes(),
        "  ecoself_tool_request t;\n  memcpy(&t, buf, sizeof t);\n\
         printf(\"%u %u %llu %llu %.17g\\n\", t.format_version, t.reserved, (unsigned long long)t.request_id,\n\
         (unsigned long long)t.expected_version, t.tool_mass_kg);",
    );
    assert_eq!(
        out.trim(),
        format!("{FORMAT_VERSION} 0 723685415333072913 72623859790382856 0.40000000000000002")
    );

    let r = ToolReply::new(99, ToolStatus::NoCompliance, 0x1122_3344_5566_7788);
    let out = run_c(
        "read_tool_reply",
        r.as_bytes(),
        "  ecoself_tool_reply r;\n  memcpy(&r, buf, sizeof r);\n\
         printf(\"%u %d %llu %llu\\n\", r.format_version, r.status == ECOSELF_TOOL_NO_COMPLIANCE,\n\
         (unsigned long long)r.request_id, (unsigned long long)r.active_model_version);",
    );
    assert_eq!(out.trim(), format!("{FORMAT_VERSION} 1 99 1234605616436508552"));
}

/// Runs `script` in Python with the mirror importable and `args` as `sys.argv[1:]`; its stdout.
fn python_mirror(script: &str, args: &[&std::path::Path]) -> String {
    let out = Command::new("python3")
        .arg("-c")
        .arg(script)
        .args(args)
        .current_dir(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("python"))
        .output()
        .expect("running python3");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap()
}

/// The Python mirror, imported by Python itself, defines every constant of the header under
/// its name without `ECOSELF_`, with Rust's value.
#[test]
fn python_mirror_defines_the_constants_as_rust_does() {
    let (ints, strings) = constants();
    let names: Vec<(&str, String)> = ints
        .iter()
        .map(|(n, v)| (n.strip_prefix("ECOSELF_").unwrap(), v.to_string()))
        .chain(strings.iter().map(|(n, v)| (n.strip_prefix("ECOSELF_").unwrap(), v.to_string())))
        .collect();
    let script = format!(
        "import ecoself_shm as m\nfor n in {:?}:\n    v = getattr(m, n, None)\n    print(n, 'undefined' if v is None else v)\n",
        names.iter().map(|(n, _)| *n).collect::<Vec<_>>()
    );
    let stdout = python_mirror(&script, &[]);
    let mut defined = 0;
    for ((name, value), line) in names.iter().zip(stdout.lines()) {
        match line.strip_prefix(&format!("{name} ")) {
            Some("undefined") => panic!("the Python mirror lacks {name}"),
            Some(v) => {
                assert_eq!(v, value, "{name}: Python (left) and Rust (right) disagree");
                defined += 1;
            }
            None => panic!("unexpected line {line:?} for {name}"),
        }
    }
    assert_eq!(stdout.lines().count(), names.len());
    assert_eq!(defined, names.len());
}

/// A calibration-needs payload asking for a proposed pose, read from Rust's bytes by the
/// Python mirror: the code's name found among the mirror's constants, the pose as written.
#[test]
fn python_reads_the_proposed_pose_rust_writes() {
    let mut n = CalibrationNeeds::none(6);
    n.random_needed = 17;
    n.next_kind = NextPose::Proposed as u32;
    for (j, q) in n.next_q.iter_mut().take(6).enumerate() {
        *q = -1.5 + 0.6 * j as f64 + 1e-3 / 3.0;
    }
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("python_needs");
    std::fs::create_dir_all(&dir).unwrap();
    let data = dir.join("needs.bin");
    std::fs::write(&data, n.as_bytes()).unwrap();
    let script = "import sys, ecoself_shm as m\n\
                  n = m.CalibrationNeeds.from_buffer_copy(open(sys.argv[1], 'rb').read())\n\
                  kinds = [k for k in dir(m) if k.startswith('NEXT_POSE_') and getattr(m, k) == n.next_kind]\n\
                  print(n.format_version, n.n_joints, n.random_needed, *kinds, *(repr(q) for q in n.next_q[:n.n_joints]))\n";
    let q: Vec<String> = n.next_q[..6].iter().map(|q| format!("{q:?}")).collect();
    let expected = format!("{FORMAT_VERSION} 6 17 NEXT_POSE_PROPOSED {}", q.join(" "));
    assert_eq!(python_mirror(script, &[&data]).trim(), expected);
}
