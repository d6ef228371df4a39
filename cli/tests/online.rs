//! `ecoself status`, `model`, `predict --q`, `approve`, `rollback` and `tool` against a running
//! daemon: the service (`daemon::service::run`) in a thread of this test on an isolated
//! iceoryx2 placement; the CLI binary as another process.

mod daemon_harness;
mod support;

use calib::pipeline::Calibration;
use daemon::persist::Slot;
use daemon_harness::{calibration, Daemon};
use support::{assert_documented, documented_keys, jq};

/// The `predict --q` line the CLI prints for `cal` at `q`.
fn predicted(cal: &Calibration, version: u64, q: &[f64]) -> String {
    let p = cal.model.predict_point(q);
    format!("model {version}: x {:.3} y {:.3} z {:.3} mm", p.x, p.y, p.z)
}

#[test]
fn status_model_predict_approve_and_rollback_talk_to_the_running_daemon() {
    let (v1, v2, v3) = (calibration(0.0), calibration(40.0), calibration(100.0));
    // A daemon that stopped with model 2 active (previous 1) and candidate 3 held for approval.
    let d = Daemon::start("cmd", "[promotion]\nrequire_approval = true", |s| {
        s.write_model(Slot::Previous, &v1, 1, 0).unwrap();
        s.write_model(Slot::Active, &v2, 2, 1).unwrap();
        s.write_model(Slot::Candidate, &v3, 3, 2).unwrap();
    });
    let q = [0.1, -0.2, 0.3, 0.4];
    let (ok, text) = d.cli(&["status"]);
    assert!(ok && text.contains("state adapting  model 2  previous 1  candidate 3"), "{text}");
    assert!(text.contains("ecoself approve --version 3") && !text.contains("needs:"), "{text}");
    assert!(
        text.contains("faults: 0 state-directory writes failed, 0 estimations failed (0 panicked), 0 estimator restarts"),
        "{text}"
    );
    let (ok, json) = d.cli(&["status", "--json"]);
    let checks = r#".state == "adapting" and [.model_version, .previous_version, .candidate_version] == [2, 1, 3]
        and (has("needs") | not)"#;
    assert!(ok && jq(&json, checks) == "true", "{json}");
    let (ok, text) = d.cli(&["predict", "--q", "0.1,-0.2,0.3,0.4"]);
    assert!(ok && text.contains(&predicted(&v2, 2, &q)), "{text}");

    // An approval of a version that is not the candidate changes nothing.
    let (ok, text) = d.cli(&["approve", "--version", "2"]);
    assert!(!ok && text.contains("refused: --version 2 is not the candidate"), "{text}");
    let (ok, text) = d.cli(&["approve", "--version", "3"]);
    assert!(ok && text.contains("model 3 is active"), "{text}");
    let (ok, text) = d.cli(&["model"]);
    assert!(ok && text.contains("model 3 (from 2), 4 joints, 2 cameras"), "{text}");
    let (ok, text) = d.cli(&["predict", "--q", "0.1,-0.2,0.3,0.4"]);
    assert!(ok && text.contains(&predicted(&v3, 3, &q)), "{text}");
    // As a model file: jq reads it, and the parser of `--model` files gives model 3 back.
    let (ok, json) = d.cli(&["model", "--json"]);
    let checks = r#".format == "ecoself-model" and [.version, .parent_version] == [3, 2]
        and (.joints | length) == 4 and (.cameras | length) == 2 and .covariance == [] and .stages == []"#;
    assert!(ok && jq(&json, checks) == "true", "{json}");
    assert_eq!(jq(&json, ".joints[1].d").parse::<f64>().unwrap(), v3.model.chain.joints[1].d);
    let file = calib::formats::json::parse_model(&json).unwrap();
    let (ours, theirs) = (file.calibration.model.predict_point(&q), v3.model.predict_point(&q));
    assert!((ours - theirs).norm() < 1e-9, "{ours} vs {theirs}");
    let (ours, theirs) = (file.calibration.model.predict_pixels(&q), v3.model.predict_pixels(&q));
    let same = |(a, b): (&Option<nalgebra::Point2<f64>>, &Option<nalgebra::Point2<f64>>)| match (a, b) {
        (Some(a), Some(b)) => (a - b).norm() < 1e-9,
        (a, b) => a.is_none() && b.is_none(),
    };
    assert!(ours.iter().zip(&theirs).all(same), "{ours:?} vs {theirs:?}");
    let (ok, text) = d.cli(&["approve"]);
    assert!(!ok && text.contains("no candidate waits for approval (model 3 is active)"), "{text}");

    // Rollback restores model 2 as version 4.
    let (ok, text) = d.cli(&["rollback", "--version", "2"]);
    assert!(!ok && text.contains("is not the active model"), "{text}");
    let (ok, text) = d.cli(&["rollback"]);
    assert!(ok && text.contains("model 4 is active"), "{text}");
    let (ok, text) = d.cli(&["model"]);
    assert!(
        ok && text.contains("model 4 (from 2)") && text.contains(", 0.54 px"),
        "the restored fit: {text}"
    );
    let (ok, text) = d.cli(&["predict", "--q", "0.1,-0.2,0.3,0.4"]);
    assert!(ok && text.contains(&predicted(&v2, 4, &q)), "{text}");
    // The status is published every 100 ms: the one a new subscriber gets first may predate
    // the rollback.
    let fresh =
        (0..20).map(|_| d.cli(&["status"])).find(|(_, t)| t.contains("model 4  previous 3  candidate none"));
    assert!(fresh.is_some_and(|(ok, _)| ok), "{:?}", d.cli(&["status"]));
    let (ok, text) = d.cli(&["predict", "--q", "0.1,0.2"]);
    assert!(!ok && text.contains("WrongJointCount"), "{text}");

    // The commands were carried out on disk, not only in memory.
    let dir = d.stop();
    let active = dir.active.expect("active.json");
    assert_eq!((active.version, active.parent_version), (4, 2));
    // Model 2 came back from its file: its stages are kept, not dropped by the rewrite.
    let recorded: Vec<_> = v2.stages.iter().map(calib::formats::json::StageJson::of).collect();
    assert_eq!(active.stages, recorded);
    assert_eq!(dir.previous.map(|m| m.version), Some(3));
    assert!(dir.candidate.is_none());
}

#[test]
fn status_shows_what_a_first_calibration_needs_and_the_pose_to_drive_next() {
    let d = Daemon::start("needs", "[calibration]\nhome_q = [0.0, 0.5, -0.25, 1.0]", |_| {});
    let (ok, text) = d.cli(&["status"]);
    assert!(ok && text.contains("state uninitialised  model none"), "{text}");
    assert!(
        text.contains("needs: home yes, arcs [joint 1 ×15, joint 2 ×15, joint 3 ×15, joint 4 ×15], 100 samples elsewhere"),
        "{text}"
    );
    assert!(text.contains("next pose: home q 0.0000,0.5000,-0.2500,1.0000"), "{text}");

    // The same as JSON, read by jq; its keys are those docs/daemon.md lists.
    let (ok, json) = d.cli(&["status", "--json"]);
    assert!(ok, "{json}");
    let checks = r#".state == "uninitialised" and .model_version == 0 and .recent_residual_px == null
        and .needs.home and .needs.random == 100 and (.needs.arcs | length) == 4
        and .needs.arcs[3] == {"joint": 4, "samples": 15}
        and .needs.next == {"kind": "home", "joint": null, "q": [0.0, 0.5, -0.25, 1.0]}
        and .can.decoded == 0 and .faults.estimator_restarts == 0"#;
    assert_eq!(jq(&json, checks), "true", "{json}");
    // Without a model it prints every key of docs/daemon.md's table (with one, all but `needs`).
    let documented = documented_keys("daemon.md", "### `ecoself status --json`");
    assert_documented(&[&json], &documented, "status --json");

    let (ok, text) = d.cli(&["rollback"]);
    assert!(!ok && text.contains("no previous model"), "{text}");
    d.stop();
}

/// `ecoself tool --mass` over iceoryx2: a model that learnt compliance becomes a new version
/// bending under the tool's weight (the predictions follow at once, and the state directory
/// agrees); a model without compliance, a version that is not the active one and a mass
/// that is not one are refused with the reason.
#[test]
fn a_tools_mass_makes_the_running_daemon_predict_the_arm_bent_under_it() {
    let mut sagging = calibration(100.0);
    let chain = &mut sagging.model.chain;
    chain.compliance = vec![0.02; 4];
    chain.loads = Some(calib::kinematics::Loads {
        link_masses: vec![0.05, 0.2, 0.05, 0.15],
        tool_mass: 0.0,
        down: nalgebra::Vector3::y(),
    });
    sagging.pinned = vec![false; sagging.model.dim()];
    let d = Daemon::start("tool", "", |s| s.write_model(Slot::Active, &sagging, 5, 0).unwrap());
    let q = [0.1, -0.2, 0.3, 0.4];
    // The status first: it waits for the service to be up (a request sent before its server
    // exists is not delivered).
    let (ok, text) = d.cli(&["status"]);
    assert!(ok && text.contains("model 5"), "{text}");
    let (ok, text) = d.cli(&["predict", "--q", "0.1,-0.2,0.3,0.4"]);
    assert!(ok && text.contains(&predicted(&sagging, 5, &q)), "{text}");
    // The published snapshot carries the geometric model and says so; its model file is not
    // printed in part.
    let (ok, text) = d.cli(&["model"]);
    assert!(ok && text.contains("backlash or compliance, which the snapshot does not carry"), "{text}");
    let (ok, text) = d.cli(&["model", "--json"]);
    assert!(!ok && text.contains("model 5 has parameters the published snapshot does not carry"), "{text}");
    let (ok, text) = d.cli(&["tool", "--mass", "0.4", "--version", "4"]);
    assert!(!ok && text.contains("refused: --version 4 is not the active model 5"), "{text}");
    let (ok, text) = d.cli(&["tool", "--mass=-1"]);
    assert!(!ok && text.contains("--mass must be a finite mass ≥ 0 (kg), got -1"), "{text}");
    let (ok, text) = d.cli(&["tool", "--mass", "0.4", "--version", "5"]);
    assert!(ok && text.contains("model 6 is active, bending under 0.4 kg at the tool"), "{text}");
    let mut weighed = sagging.clone();
    weighed.model.chain.loads.as_mut().unwrap().tool_mass = 0.4;
    let sag = (weighed.model.predict_point(&q) - sagging.model.predict_point(&q)).norm();
    assert!(sag > 1.0, "a tool that bends the arm visibly: {sag} mm");
    let (ok, text) = d.cli(&["predict", "--q", "0.1,-0.2,0.3,0.4"]);
    assert!(ok && text.contains(&predicted(&weighed, 6, &q)), "{text}");
    let dir = d.stop();
    let active = dir.active.expect("active.json");
    assert_eq!((active.version, active.parent_version), (6, 5));
    assert_eq!(active.calibration.model.chain.loads.map(|l| l.tool_mass), Some(0.4));
    assert_eq!(dir.previous.map(|m| m.version), Some(5));

    let d =
        Daemon::start("tool-stiff", "", |s| s.write_model(Slot::Active, &calibration(0.0), 2, 0).unwrap());
    assert!(d.cli(&["status"]).0, "the service is up");
    let (ok, text) = d.cli(&["tool", "--mass", "0.4"]);
    assert!(!ok && text.contains("model 2 learnt no compliance"), "{text}");
    d.stop();
}
