//! `ecoself bridge` (cargo feature `fleet`) on loopback with explicit endpoints, read by an
//! independent Zenoh client: the Python `eclipse-zenoh` package (`fleet_zenoh.py`, written
//! from docs/fleet.md). The daemon runs in this test (`daemon_harness`); the bridge is the
//! CLI binary in another process.

mod daemon_harness;
#[path = "../../tests/tests/support/mod.rs"]
mod support;

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Output, Stdio};

use daemon::persist::Slot;
use daemon_harness::{calibration, Daemon};
use serde_json::Value;

/// A loopback endpoint on a port that was free a moment ago.
fn free_endpoint() -> String {
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    format!("tcp/127.0.0.1:{port}")
}

fn bridge_config(dir: &Path, robot: &str, d: &Daemon, listen: &str) -> std::path::PathBuf {
    let path = dir.join(format!("bridge-{robot}.toml"));
    let text = format!(
        "robot_id = {robot:?}\n[ipc]\nroot_path = {:?}\nprefix = {:?}\n[zenoh]\nlisten = [{listen:?}]\n[status]\nrate_hz = 10\n",
        d.ipc.root_path, d.ipc.prefix
    );
    std::fs::write(&path, text).unwrap();
    path
}

fn bridge(config: &Path) -> Child {
    Command::new(env!("CARGO_BIN_EXE_ecoself"))
        .args(["bridge", "--config"])
        .arg(config)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// SIGTERM, then what the bridge printed; it must have exited 0.
fn stop(child: Child) -> Output {
    // SAFETY: plain kill(2) on our own child.
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGTERM) }, 0);
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "bridge: {}", String::from_utf8_lossy(&out.stderr));
    out
}

#[test]
fn pythons_zenoh_reads_the_models_status_and_events_the_bridge_puts() {
    let (v1, v2, v3) = (calibration(0.0), calibration(40.0), calibration(100.0));
    let d = Daemon::start("fleet", "[promotion]\nrequire_approval = true", |s| {
        s.write_model(Slot::Previous, &v1, 1, 0).unwrap();
        s.write_model(Slot::Active, &v2, 2, 1).unwrap();
        s.write_model(Slot::Candidate, &v3, 3, 2).unwrap();
    });
    let (ok, published) = d.cli(&["model", "--json"]);
    assert!(ok, "{published}");
    let endpoint = free_endpoint();
    let b = bridge(&bridge_config(&d.dir, "arm-1", &d, &endpoint));

    let mut py = Command::new(support::python())
        .arg(support::workspace().join("cli/tests/fleet_zenoh.py"))
        .args([&endpoint, "arm-1", "3"])
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(py.stdout.take().unwrap()).lines();
    assert_eq!(lines.next().unwrap().unwrap(), "ready", "the Python client read the model first");
    let approved_ms = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_millis();
    let (ok, said) = d.cli(&["approve", "--version", "3"]);
    assert!(ok, "{said}");
    let got: Value = serde_json::from_str(&lines.next().unwrap().unwrap()).unwrap();
    assert!(py.wait().unwrap().success());
    let out = stop(b);
    assert!(String::from_utf8_lossy(&out.stdout).contains("bridge stopped"));

    // The model as a query answers it: the model JSON `ecoself model --json` prints.
    let printed: Value = serde_json::from_str(&published).unwrap();
    assert_eq!(got["model"], printed, "the bridge's model JSON is the daemon's published model");
    assert_eq!(
        (got["model"]["version"].as_u64(), got["model"]["parent_version"].as_u64()),
        (Some(2), Some(1))
    );
    assert_eq!(got["models"]["versions"], serde_json::json!([2]));
    let refused = |what: &str, needle: &str| {
        let r = &got[what];
        assert!(r[0] == "err" && r[1].as_str().unwrap().contains(needle), "{what}: {r}");
    };
    refused("unknown_version", "model 999 is not held by the bridge; it holds 2");
    refused("bad_version", "version=`abc`: want a model version");
    // The status, by query and as put, with the robot and its number.
    let sq = &got["status_query"];
    assert_eq!((sq["robot"].as_str(), sq["status"]["model_version"].as_u64()), (Some("arm-1"), Some(2)));
    assert_eq!(sq["status"]["candidate_version"].as_u64(), Some(3));
    let puts = got["status"].as_array().unwrap();
    assert!(!puts.is_empty(), "status puts at 10 Hz");
    let seqs: Vec<u64> = puts.iter().map(|s| s["seq"].as_u64().unwrap()).collect();
    assert!(seqs.windows(2).all(|w| w[1] == w[0] + 1), "status numbered without gaps: {seqs:?}");
    // The promotion as events: the new model, and the state it put the daemon in.
    let events = got["events"].as_array().unwrap();
    let model = events.iter().find(|e| e["event"] == "model").expect("a model event");
    assert_eq!((model["version"].as_u64(), model["parent"].as_u64()), (Some(3), Some(2)), "{events:?}");
    let seqs: Vec<u64> = events.iter().map(|e| e["seq"].as_u64().unwrap()).collect();
    assert!(seqs.windows(2).all(|w| w[1] == w[0] + 1), "events numbered without gaps: {seqs:?}");
    let received = model["received_unix_ms"].as_f64().unwrap();
    println!(
        "model 3: `ecoself approve` started → event received by Python's zenoh in {:.0} ms (put by the bridge {:.0} ms before)",
        received - approved_ms as f64,
        received - model["time_unix_ms"].as_f64().unwrap()
    );
    assert_eq!(got["new_model"]["version"].as_u64(), Some(3), "the query now answers model 3");
    d.stop();
}

#[test]
fn a_robot_id_that_could_reach_other_keys_is_refused_before_anything_starts() {
    let dir = std::env::temp_dir().join(format!("ecoself-fleet-ids-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for (id, needle) in
        [("a/b", "`/` is not allowed"), ("*", "`*` is not allowed"), ("r?x", "`?` is not allowed")]
    {
        let path = dir.join("bridge.toml");
        std::fs::write(&path, format!("robot_id = {id:?}\n[zenoh]\nlisten = [\"tcp/127.0.0.1:1\"]\n"))
            .unwrap();
        let out = Command::new(env!("CARGO_BIN_EXE_ecoself"))
            .args(["bridge", "--config"])
            .arg(&path)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains(&format!("bridge.toml: robot_id: `{id}`: {needle}")),
            "{err}"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
