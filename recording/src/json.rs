//! The JSON view of each payload, as a recording stores it and `ecoself status --json` prints
//! the status: names for codes, `null` for what is unknown (NaN), and floats in their
//! shortest round-trip form, so a reader gets back the same bits. One view per payload, used
//! by every writer, so the CLI's output and a recording's messages cannot disagree.

use serde::{Deserialize, Serialize};
use serde_json::{json, Value};
use shm_types::{
    CalibrationNeeds, CameraDetections, CameraParams, DaemonState, DaemonStatus, JointParams, Marker,
    ModelSnapshot, NextPose, MAX_MARKERS,
};

/// A float, or `null` when it is not finite (JSON has no NaN).
fn known(v: f64) -> Value {
    if v.is_finite() {
        json!(v)
    } else {
        Value::Null
    }
}

/// The name of a `DaemonState` code ("unknown" for a code this build does not know).
pub fn state_name(code: u32) -> &'static str {
    const STATES: [(DaemonState, &str); 7] = [
        (DaemonState::Uninitialised, "uninitialised"),
        (DaemonState::Collecting, "collecting"),
        (DaemonState::Calibrated, "calibrated"),
        (DaemonState::Monitoring, "monitoring"),
        (DaemonState::Drift, "drift"),
        (DaemonState::Adapting, "adapting"),
        (DaemonState::Promoted, "promoted"),
    ];
    STATES.iter().find(|(s, _)| *s as u32 == code).map_or("unknown", |(_, n)| n)
}

/// The status as one object (keys in docs/daemon.md, "`ecoself status --json`"): 0 for no
/// model version; `needs` only when given.
pub fn status_json(s: &DaemonStatus, needs: Option<&CalibrationNeeds>) -> Value {
    let i = &s.inputs;
    let mut v = json!({
        "state": state_name(s.state),
        "model_version": s.active_model_version,
        "previous_version": s.previous_model_version,
        "candidate_version": s.candidate_model_version,
        "alarms": s.alarms,
        "last_alarm_delay_samples": s.last_alarm_delay_samples,
        "camera_latency_ms": s.camera_latency_ns as f64 * 1e-6,
        "camera_latency_sigma_ms": known(s.camera_latency_sigma_ns * 1e-6),
        "samples_total": s.samples_total,
        "samples_buffered": s.samples_buffered,
        "recent_residual_px": known(s.last_residuals.rms_px),
        "estimations_finished": s.estimations_finished,
        "can": {
            "decoded": i.can_decoded,
            "malformed": i.can_malformed,
            "unknown_id": i.can_unknown_id,
            "error_frames": i.can_error_frames,
            "bus_off": i.can_bus_off,
            "interruptions": i.can_interruptions,
            "rx_overflow": i.can_rx_overflow,
        },
        "detections": {
            "accepted": i.det_accepted,
            "malformed": i.det_malformed,
            "non_finite": i.det_non_finite,
            "out_of_image": i.det_out_of_image,
            "unknown_camera": i.det_unknown_camera,
            "time_backwards": i.det_time_backwards,
            "time_future": i.det_time_future,
            "seq_lost": i.det_seq_lost,
        },
        "faults": {
            "persist_failures": s.persist_failures,
            "estimation_failures": s.estimation_failures,
            "estimation_panics": s.estimation_panics,
            "estimator_restarts": s.estimator_restarts,
        },
    });
    if let Some(n) = needs {
        v["needs"] = needs_json(n);
    }
    v
}

/// What a first calibration still needs, and the pose to drive next (joints numbered from 1).
pub fn needs_json(n: &CalibrationNeeds) -> Value {
    let joints = (n.n_joints as usize).min(n.arc_needed.len());
    let arcs: Vec<_> = n.arc_needed[..joints]
        .iter()
        .enumerate()
        .filter(|(_, m)| **m > 0)
        .map(|(j, m)| json!({ "joint": j + 1, "samples": m }))
        .collect();
    let q = json!(&n.next_q[..joints]);
    let (kind, joint, q) = match NextPose::from_code(n.next_kind) {
        Some(NextPose::Home) => ("home", Value::Null, q),
        Some(NextPose::Arc) => ("arc", json!(n.next_joint + 1), q),
        Some(NextPose::Anywhere) => ("anywhere", Value::Null, Value::Null),
        Some(NextPose::Proposed) => ("proposed", Value::Null, q),
        Some(NextPose::None) | None => ("none", Value::Null, Value::Null),
    };
    json!({
        "home": n.home_needed == 1,
        "arcs": arcs,
        "random": n.random_needed,
        "next": { "kind": kind, "joint": joint, "q": q },
    })
}

fn joint_json(j: &JointParams) -> Value {
    json!({
        "d_mm": known(j.d_mm), "r_mm": known(j.r_mm), "alpha_rad": known(j.alpha_rad),
        "offset_rad": known(j.offset_rad), "gear": known(j.gear), "beta_rad": known(j.beta_rad),
    })
}

fn floats(v: &[f64]) -> Value {
    Value::Array(v.iter().map(|x| known(*x)).collect())
}

fn camera_json(c: &CameraParams) -> Value {
    json!({
        "width": c.width, "height": c.height,
        "fx": known(c.fx), "fy": known(c.fy), "skew": known(c.skew), "cx": known(c.cx), "cy": known(c.cy),
        "k1": known(c.k1), "k2": known(c.k2), "p1": known(c.p1), "p2": known(c.p2), "k3": known(c.k3),
        "rotation": floats(&c.rotation), "translation_mm": floats(&c.translation_mm),
        "intrinsics_sigma": floats(&c.intrinsics_sigma),
    })
}

/// A published model: every field of the snapshot, the valid joints and cameras only.
pub fn model_json(m: &ModelSnapshot) -> Value {
    let joints = (m.n_joints as usize).min(m.joints.len());
    let cameras = (m.n_cameras as usize).min(m.cameras.len());
    json!({
        "model_version": m.model_version,
        "parent_version": m.parent_version,
        "flags": m.flags,
        "created_realtime_ns": m.created_realtime_ns,
        "samples_fitted": m.samples_fitted,
        "samples_first_ns": m.samples_first_ns,
        "samples_last_ns": m.samples_last_ns,
        "joints": m.joints[..joints].iter().map(joint_json).collect::<Vec<_>>(),
        "joints_sigma": m.joints_sigma[..joints].iter().map(joint_json).collect::<Vec<_>>(),
        "base": { "rotation": floats(&m.base.rotation), "translation_mm": floats(&m.base.translation_mm) },
        "base_sigma": floats(&m.base_sigma),
        "tool_mm": floats(&m.tool_mm),
        "tool_sigma_mm": floats(&m.tool_sigma_mm),
        "cameras": m.cameras[..cameras].iter().map(camera_json).collect::<Vec<_>>(),
        "fit": {
            "rms_3d_mm": known(m.fit.rms_3d_mm),
            "rms_px": known(m.fit.rms_px),
            "camera_rms_px": floats(&m.fit.camera_rms_px[..cameras]),
        },
    })
}

/// A detection frame as recorded: every field, the markers up to `n_markers` (at most the
/// capacity), non-finite coordinates as `null`.
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct DetectionsJson {
    format_version: u32,
    camera_id: u32,
    frame_seq: u64,
    capture_time_ns: u64,
    n_markers: u32,
    markers: Vec<MarkerJson>,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct MarkerJson {
    id: u32,
    u: Option<f64>,
    v: Option<f64>,
    sigma_px: Option<f64>,
}

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

/// The JSON of a detection frame. A frame whose `n_markers` exceeds the capacity (malformed:
/// the daemon rejects it) keeps its count and the markers the payload holds.
pub fn detections_json(d: &CameraDetections) -> String {
    let n = (d.n_markers as usize).min(MAX_MARKERS);
    let j = DetectionsJson {
        format_version: d.format_version,
        camera_id: d.camera_id,
        frame_seq: d.frame_seq,
        capture_time_ns: d.capture_time_ns,
        n_markers: d.n_markers,
        markers: d.markers[..n]
            .iter()
            .map(|m| MarkerJson { id: m.id, u: finite(m.u), v: finite(m.v), sigma_px: finite(m.sigma_px) })
            .collect(),
    };
    serde_json::to_string(&j).expect("plain numbers serialise")
}

/// Reads a detection frame back (`null` coordinates become NaN, which the daemon's validator
/// rejects as it rejects any non-finite one).
pub fn detections_from_json(bytes: &[u8]) -> Result<CameraDetections, String> {
    let j: DetectionsJson = serde_json::from_slice(bytes).map_err(|e| e.to_string())?;
    if j.markers.len() > MAX_MARKERS {
        return Err(format!("{} markers, at most {MAX_MARKERS}", j.markers.len()));
    }
    let mut d = CameraDetections::new(j.camera_id, j.frame_seq, j.capture_time_ns);
    d.format_version = j.format_version;
    for (slot, m) in d.markers.iter_mut().zip(&j.markers) {
        let nan = f64::NAN;
        *slot = Marker {
            u: m.u.unwrap_or(nan),
            v: m.v.unwrap_or(nan),
            sigma_px: m.sigma_px.unwrap_or(nan),
            id: m.id,
            reserved: 0,
        };
    }
    d.n_markers = j.n_markers;
    Ok(d)
}

/// The JSON Schema (draft 2020-12) of a topic's messages: enough for a viewer to type every
/// field it plots.
pub fn schema(topic: &str) -> Option<Value> {
    use crate::topics;
    let u = json!({ "type": "integer", "minimum": 0 });
    let num = json!({ "type": ["number", "null"] });
    let nums = json!({ "type": "array", "items": num });
    let counters = |names: &[&str]| {
        let props: serde_json::Map<String, Value> =
            names.iter().map(|n| (n.to_string(), u.clone())).collect();
        json!({ "type": "object", "properties": props })
    };
    let object = |title: &str, props: Value| {
        json!({ "$schema": "https://json-schema.org/draft/2020-12/schema", "title": title,
                "type": "object", "properties": props })
    };
    let joint = json!({ "type": "object", "properties": {
        "d_mm": num, "r_mm": num, "alpha_rad": num, "offset_rad": num, "gear": num, "beta_rad": num } });
    Some(match topic {
        topics::CAN => object(
            schema_name(topic)?,
            json!({
                "id": { "type": "integer", "minimum": 0, "description": "kernel id word with CAN_EFF/RTR/ERR flags" },
                "data": { "type": "string", "pattern": "^([0-9a-f]{2}){0,64}$", "description": "payload, hex" },
            }),
        ),
        topics::DETECTIONS => object(
            schema_name(topic)?,
            json!({
                "format_version": u, "camera_id": u, "frame_seq": u, "capture_time_ns": u, "n_markers": u,
                "markers": { "type": "array", "items": { "type": "object", "properties": {
                    "id": u, "u": num, "v": num, "sigma_px": num } } },
            }),
        ),
        topics::STATUS => object(
            schema_name(topic)?,
            json!({
                "state": { "type": "string" }, "model_version": u, "previous_version": u,
                "candidate_version": u, "alarms": u, "last_alarm_delay_samples": u,
                "camera_latency_ms": { "type": "number" }, "camera_latency_sigma_ms": num,
                "samples_total": u, "samples_buffered": u, "recent_residual_px": num,
                "estimations_finished": u,
                "can": counters(&["decoded", "malformed", "unknown_id", "error_frames", "bus_off",
                    "interruptions", "rx_overflow"]),
                "detections": counters(&["accepted", "malformed", "non_finite", "out_of_image",
                    "unknown_camera", "time_backwards", "time_future", "seq_lost"]),
                "faults": counters(&["persist_failures", "estimation_failures", "estimation_panics",
                    "estimator_restarts"]),
            }),
        ),
        topics::NEEDS => object(
            schema_name(topic)?,
            json!({
                "home": { "type": "boolean" },
                "arcs": { "type": "array", "items": counters(&["joint", "samples"]) },
                "random": u,
                "next": { "type": "object", "properties": {
                    "kind": { "type": "string", "enum": ["home", "arc", "anywhere", "proposed", "none"] },
                    "joint": { "type": ["integer", "null"] }, "q": { "type": ["array", "null"], "items": num } } },
            }),
        ),
        topics::MODEL => object(
            schema_name(topic)?,
            json!({
                "model_version": u, "parent_version": u, "flags": u, "created_realtime_ns": u,
                "samples_fitted": u, "samples_first_ns": u, "samples_last_ns": u,
                "joints": { "type": "array", "items": joint }, "joints_sigma": { "type": "array", "items": joint },
                "base": { "type": "object", "properties": { "rotation": nums, "translation_mm": nums } },
                "base_sigma": nums, "tool_mm": nums, "tool_sigma_mm": nums,
                "cameras": { "type": "array", "items": { "type": "object" } },
                "fit": { "type": "object", "properties": { "rms_3d_mm": num, "rms_px": num, "camera_rms_px": nums } },
            }),
        ),
        _ => return None,
    })
}

/// The schema name a topic's channel must carry (its schema's `title`).
pub fn schema_name(topic: &str) -> Option<&'static str> {
    use crate::topics;
    Some(match topic {
        topics::CAN => "ecoself.CanFrame",
        topics::DETECTIONS => "ecoself.CameraDetections",
        topics::STATUS => "ecoself.DaemonStatus",
        topics::NEEDS => "ecoself.CalibrationNeeds",
        topics::MODEL => "ecoself.ModelSnapshot",
        _ => return None,
    })
}

/// Compares two JSON trees: same shape, equal integers, strings and nulls, floats within
/// `rel` relative (of the larger magnitude, and absolute below 1); keys in `skip` are not
/// compared. The error names the first difference's path.
pub fn compare(a: &Value, b: &Value, rel: f64, skip: &[&str]) -> Result<(), String> {
    fn walk(a: &Value, b: &Value, rel: f64, skip: &[&str], path: &mut String) -> Result<(), String> {
        let differ =
            |path: &str| Err(format!("{}: {a} against {b}", if path.is_empty() { "." } else { path }));
        match (a, b) {
            (Value::Object(x), Value::Object(y)) => {
                let keys: std::collections::BTreeSet<&String> = x.keys().chain(y.keys()).collect();
                for k in keys.into_iter().filter(|k| !skip.contains(&k.as_str())) {
                    let len = path.len();
                    path.push('.');
                    path.push_str(k);
                    walk(
                        x.get(k).unwrap_or(&Value::Null),
                        y.get(k).unwrap_or(&Value::Null),
                        rel,
                        skip,
                        path,
                    )?;
                    path.truncate(len);
                }
                Ok(())
            }
            (Value::Array(x), Value::Array(y)) if x.len() == y.len() => {
                for (i, (p, q)) in x.iter().zip(y).enumerate() {
                    let len = path.len();
                    path.push_str(&format!("[{i}]"));
                    walk(p, q, rel, skip, path)?;
                    path.truncate(len);
                }
                Ok(())
            }
            (Value::Number(x), Value::Number(y)) if x.is_f64() || y.is_f64() => {
                let (p, q) = (x.as_f64().unwrap_or(f64::NAN), y.as_f64().unwrap_or(f64::NAN));
                if (p - q).abs() <= rel * p.abs().max(q.abs()).max(1.0) {
                    Ok(())
                } else {
                    differ(path)
                }
            }
            _ if a == b => Ok(()),
            _ => differ(path),
        }
    }
    walk(a, b, rel, skip, &mut String::new())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_detection_frame_reads_back_bit_for_bit_with_non_finite_values_as_nan() {
        let mut d = CameraDetections::new(1, 42, 1_234_567_890_123);
        d.n_markers = 2;
        d.markers[0] = Marker { u: 0.1 + 0.2, v: 1e-300, sigma_px: f64::NAN, id: 7, reserved: 0 };
        d.markers[1] = Marker { u: f64::INFINITY, v: 479.25, sigma_px: 0.3, id: 8, reserved: 0 };
        let back = detections_from_json(detections_json(&d).as_bytes()).unwrap();
        assert_eq!(back.markers[0].u.to_bits(), (0.1f64 + 0.2).to_bits());
        assert_eq!(back.markers[0].v.to_bits(), 1e-300f64.to_bits());
        assert!(back.markers[0].sigma_px.is_nan() && back.markers[1].u.is_nan());
        assert_eq!(
            (back.camera_id, back.frame_seq, back.capture_time_ns, back.n_markers),
            (1, 42, 1_234_567_890_123, 2)
        );
        assert_eq!(back.markers[1].id, 8);
    }

    #[test]
    fn a_malformed_frame_keeps_its_marker_count_so_the_daemon_rejects_it_again() {
        let mut d = CameraDetections::new(0, 1, 5);
        d.n_markers = 200;
        let back = detections_from_json(detections_json(&d).as_bytes()).unwrap();
        assert_eq!(back.n_markers, 200);
        assert!(back.markers().is_none());
        assert!(detections_from_json(br#"{"format_version":5}"#).unwrap_err().contains("missing field"));
    }

    #[test]
    fn compare_names_the_first_difference_and_honours_the_tolerance() {
        let a = json!({ "v": 3, "joints": [{ "gear": 1.0 }, { "gear": 2.0 }], "t": 9 });
        let b = json!({ "v": 3, "joints": [{ "gear": 1.0 }, { "gear": 2.0 + 1e-12 }], "t": 10 });
        assert!(compare(&a, &b, 1e-9, &["t"]).is_ok());
        assert_eq!(compare(&a, &b, 1e-9, &[]).unwrap_err(), ".t: 9 against 10");
        let err = compare(&a, &b, 1e-15, &["t"]).unwrap_err();
        assert!(err.starts_with(".joints[1].gear: 2.0 against 2.0000000000"), "{err}");
        assert!(compare(&json!([1, 2]), &json!([1]), 1.0, &[]).is_err());
    }

    #[test]
    fn every_topic_has_a_schema_titled_with_its_payload() {
        for t in crate::topics::ALL {
            let s = schema(t).unwrap();
            assert!(schema_name(t).unwrap().starts_with("ecoself."), "{t}");
            assert_eq!(s["type"], "object");
        }
        assert!(schema("/other").is_none());
    }
}
