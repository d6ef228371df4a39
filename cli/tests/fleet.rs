//! `ecoself bridge` (cargo feature `fleet`) on loopback with explicit endpoints, read by an
//! independent Zenoh client: the Python `eclipse-zenoh` package (`fleet_zenoh.py`, written
//! from docs/fleet.md). The daemon runs in this test (`daemon_harness`); the bridge is the
//! CLI binary in another process.

mod daemon_harness;
/// The CLI tests' JSON helpers (jq, the documented-keys check).
#[path = "support/mod.rs"]
mod json_support;
#[path = "../../tests/tests/support/mod.rs"]
mod support;

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Output, Stdio};

use daemon::persist::Slot;
use daemon_harness::{calibration, Daemon};
use json_support::{assert_documented, documented_keys, jq};
use serde_json::Value;

/// A loopback endpoint on a port that was free a moment ago.
fn free_endpoint() -> String {
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    format!("tcp/127.0.0.1:{port}")
}

/// A bridge for `d` as robot `robot`, listening on `listen`; commands from the fleet passed
/// on if `allow`.
fn bridge_config(dir: &Path, robot: &str, d: &Daemon, listen: &str, allow: bool) -> std::path::PathBuf {
    bridge_config_with(dir, robot, d, &format!("listen = [{listen:?}]"), allow)
}

/// A bridge for `d` as robot `robot` with `zenoh` as its `[zenoh]` table.
fn bridge_config_with(dir: &Path, robot: &str, d: &Daemon, zenoh: &str, allow: bool) -> std::path::PathBuf {
    let path = dir.join(format!("bridge-{robot}.toml"));
    let text = format!(
        "robot_id = {robot:?}\n[ipc]\nroot_path = {:?}\nprefix = {:?}\n[zenoh]\n{zenoh}\n[status]\nrate_hz = 10\n[commands]\nallow = {allow}\n",
        d.ipc.root_path, d.ipc.prefix
    );
    std::fs::write(&path, text).unwrap();
    path
}

/// A child process of the test, killed if the test ends without stopping it (a failed
/// assertion), so that no bridge outlives its test holding shared memory.
struct Running(Option<Child>);

impl Running {
    fn spawn(c: &mut Command) -> Running {
        Running(Some(c.spawn().unwrap()))
    }

    fn child(&mut self) -> &mut Child {
        self.0.as_mut().expect("running until stopped")
    }

    /// What it printed once it exited by itself; it must have exited 0.
    fn stop_exited(mut self) -> Output {
        let out = self.0.take().expect("running until stopped").wait_with_output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        out
    }

    /// SIGTERM, then what it printed; it must have exited 0.
    fn stop(mut self) -> Output {
        let child = self.0.take().expect("running until stopped");
        // SAFETY: plain kill(2) on our own child.
        assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGTERM) }, 0);
        let out = child.wait_with_output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        out
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn bridge(config: &Path) -> Running {
    Running::spawn(
        Command::new(env!("CARGO_BIN_EXE_ecoself"))
            .args(["bridge", "--config"])
            .arg(config)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped()),
    )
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
    let b = bridge(&bridge_config(&d.dir, "arm-1", &d, &endpoint, false));

    let mut py = Running::spawn(
        Command::new(support::python())
            .arg(support::workspace().join("cli/tests/fleet_zenoh.py"))
            .args([&endpoint, "arm-1", "3"])
            .stdout(Stdio::piped()),
    );
    let mut lines = BufReader::new(py.child().stdout.take().unwrap()).lines();
    assert_eq!(lines.next().unwrap().unwrap(), "ready", "the Python client read the model first");
    let approved_ms = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_millis();
    let (ok, said) = d.cli(&["approve", "--version", "3"]);
    assert!(ok, "{said}");
    let got: Value = serde_json::from_str(&lines.next().unwrap().unwrap()).unwrap();
    assert!(py.child().wait().unwrap().success());
    let out = b.stop();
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
    // Everything the bridge put is under its own robot's keys.
    let keys = got["keys"].as_array().unwrap();
    assert!(
        !keys.is_empty() && keys.iter().all(|k| k.as_str().unwrap().starts_with("ecoself/arm-1/")),
        "{keys:?}"
    );
    // A prediction, forwarded to the daemon: model 2's point at those readings.
    let p = &got["prediction"];
    assert_eq!(p[0], "ok", "{p}");
    let p: Value = serde_json::from_str(p[1].as_str().unwrap()).unwrap();
    let want = v2.model.predict_point(&[0.1, -0.2, 0.3, 0.4]);
    let xyz: Vec<f64> = p["xyz_mm"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    assert!(xyz.iter().zip(want.iter()).all(|(a, b)| (a - b).abs() < 1e-9), "{p} vs {want}");
    assert_eq!((p["model_version"].as_u64(), p["cameras"].as_array().unwrap().len()), (Some(2), 2), "{p}");
    refused("prediction_not_a_number", "q: `abc` is not a number");
    refused("prediction_two_joints", "ecoselfd refused the prediction: WrongJointCount");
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

/// `ecoself fleet …` against the given endpoints: (success, stdout, stderr).
fn fleet(endpoints: &[String], args: &[&str]) -> (bool, String, String) {
    let mut c = Command::new(env!("CARGO_BIN_EXE_ecoself"));
    c.arg("fleet");
    for e in endpoints {
        c.args(["--connect", e]);
    }
    let out = c.args(args).output().unwrap();
    let text = |b: &[u8]| String::from_utf8_lossy(b).into_owned();
    (out.status.success(), text(&out.stdout), text(&out.stderr))
}

/// A model with σ 0.1 on every parameter, so changes read in σ.
fn with_sigma(tool_mm: f64) -> calib::pipeline::Calibration {
    let mut c = calibration(tool_mm);
    let dim = c.model.dim();
    c.covariance = Some(nalgebra::DMatrix::identity(dim, dim) * 0.01);
    c
}

#[test]
fn three_robots_in_one_fleet_list_models_diffs_and_events_and_a_restarted_bridge_catches_up() {
    let robots = ["arm-a", "arm-b", "arm-c"];
    let daemons: Vec<Daemon> = robots
        .iter()
        .map(|r| {
            Daemon::start(&format!("fleet3-{r}"), "[promotion]\nrequire_approval = true", |s| {
                s.write_model(Slot::Previous, &with_sigma(0.0), 1, 0).unwrap();
                s.write_model(Slot::Active, &with_sigma(40.0), 2, 1).unwrap();
                s.write_model(Slot::Candidate, &with_sigma(100.0), 3, 2).unwrap();
            })
        })
        .collect();
    let endpoints: Vec<String> = robots.iter().map(|_| free_endpoint()).collect();
    // Only robot c's bridge passes commands from the fleet.
    let configs: Vec<_> = robots
        .iter()
        .zip(&daemons)
        .zip(&endpoints)
        .map(|((r, d), e)| bridge_config(&d.dir, r, d, e, *r == "arm-c"))
        .collect();
    let mut bridges: Vec<Option<Running>> = configs.iter().map(|c| Some(bridge(c))).collect();

    // The list: every robot, once each has put a status.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
    let (list, list_json) = loop {
        let (ok, stdout, stderr) = fleet(&endpoints, &["list", "--json"]);
        assert!(ok, "{stderr}");
        let rows: Value = serde_json::from_str(&stdout).unwrap();
        if rows.as_array().unwrap().len() == 3 || std::time::Instant::now() > deadline {
            break (rows, stdout);
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    };
    // Read by jq as well: the keys docs/fleet.md lists, and their values.
    let documented = documented_keys("fleet.md", "### `ecoself fleet list --json`");
    assert_documented(&[&list_json], &documented, "fleet list --json");
    let checks = r#"[.[].robot] == ["arm-a", "arm-b", "arm-c"]
        and all(.[]; .state == "adapting" and .model_version == 2 and .candidate_version == 3
            and .alarms == 0 and .recent_residual_px == null and .model_age_s >= 0 and .status_age_s < 5)"#;
    assert_eq!(jq(&list_json, checks), "true", "{list_json}");
    let names: Vec<&str> = list.as_array().unwrap().iter().map(|r| r["robot"].as_str().unwrap()).collect();
    assert_eq!(names, robots, "{list}");
    for r in list.as_array().unwrap() {
        assert_eq!((r["model_version"].as_u64(), r["candidate_version"].as_u64()), (Some(2), Some(3)), "{r}");
        assert_eq!(r["state"], "adapting", "a candidate waits: {r}");
        assert!(r["status_age_s"].as_f64().unwrap() < 5.0, "{r}");
        assert!(
            (0.0..60.0).contains(&r["model_age_s"].as_f64().unwrap()),
            "published at the daemon's start: {r}"
        );
    }

    // A robot's model: what its daemon publishes, to stdout and to a file.
    let (ok, published) = daemons[1].cli(&["model", "--json"]);
    assert!(ok, "{published}");
    let (ok, fetched, stderr) = fleet(&endpoints, &["model", "arm-b"]);
    assert!(ok, "{stderr}");
    assert_eq!(
        serde_json::from_str::<Value>(&fetched).unwrap(),
        serde_json::from_str::<Value>(&published).unwrap()
    );
    let file = daemons[1].dir.join("fetched.json");
    let (ok, _, stderr) = fleet(&endpoints, &["model", "arm-b", "--out", file.to_str().unwrap()]);
    assert!(ok && std::fs::read_to_string(&file).unwrap() == fetched, "{stderr}");

    // A promotion on one robot, watched by `ecoself fleet events`.
    let mut watch = Command::new(env!("CARGO_BIN_EXE_ecoself"));
    watch.arg("fleet");
    for e in &endpoints {
        watch.args(["--connect", e]);
    }
    let mut watch = Running::spawn(watch.args(["events", "--count", "1"]).stdout(Stdio::piped()));
    std::thread::sleep(std::time::Duration::from_millis(1000));
    let start = std::time::Instant::now();
    let (ok, said) = daemons[1].cli(&["approve", "--version", "3"]);
    assert!(ok, "{said}");
    let line = BufReader::new(watch.child().stdout.take().unwrap()).lines().next().unwrap().unwrap();
    let seen = start.elapsed();
    assert!(watch.child().wait().unwrap().success());
    let event: Value = serde_json::from_str(&line).unwrap();
    assert_eq!((event["robot"].as_str(), event["event"].as_str()), (Some("arm-b"), Some("model")), "{event}");
    assert_eq!(event["version"].as_u64(), Some(3), "{event}");
    println!(
        "model 3 of arm-b in `ecoself fleet events` {} ms after `ecoself approve` started",
        seen.as_millis()
    );
    assert!(seen < std::time::Duration::from_millis(500), "{} ms", seen.as_millis());

    // The change between its two models, in σ of 0.1 mm: the tool moved 60 mm, and only
    // the tool, largest component first.
    let (ok, diff, stderr) = fleet(&endpoints, &["diff", "arm-b", "2", "3", "--json"]);
    assert!(ok, "{stderr}");
    let documented = documented_keys("fleet.md", "### `ecoself fleet diff --json`");
    assert_documented(&[&diff], &documented, "fleet diff --json");
    let checks = r#".robot == "arm-b" and .from == 2 and .to == 3
        and ([.changes[:3][].parameter] | all(startswith("tool.")))
        and ([.changes[].delta_sigmas | select(. != null) | fabs] | . == (sort | reverse))"#;
    assert_eq!(jq(&diff, checks), "true", "{diff}");
    let diff: Value = serde_json::from_str(&diff).unwrap();
    let changes = diff["changes"].as_array().unwrap();
    let tool: Vec<&Value> = changes.iter().take(3).collect();
    assert!(tool.iter().all(|c| c["parameter"].as_str().unwrap().starts_with("tool.")), "{diff}");
    let moved = tool.iter().map(|c| c["delta"].as_f64().unwrap().powi(2)).sum::<f64>().sqrt();
    assert!((moved - 60.0).abs() < 1e-6, "{moved} mm: {diff}");
    for c in &tool {
        assert!(
            (c["delta_sigmas"].as_f64().unwrap() - c["delta"].as_f64().unwrap() / 0.1).abs() < 1e-6,
            "{c}"
        );
    }
    assert!(changes[3..].iter().all(|c| c["delta"].as_f64().unwrap() == 0.0), "{diff}");

    // Robot b's bridge restarts; meanwhile its daemon rolls back (model 4). The new bridge
    // serves the latest model.
    bridges[1].take().unwrap().stop();
    let (ok, said) = daemons[1].cli(&["rollback", "--version", "3"]);
    assert!(ok, "{said}");
    bridges[1] = Some(bridge(&configs[1]));
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
    let version = loop {
        let (_, text, _) = fleet(&endpoints, &["model", "arm-b"]);
        let v = serde_json::from_str::<Value>(&text).ok().and_then(|m| m["version"].as_u64());
        if v == Some(4) || std::time::Instant::now() > deadline {
            break v;
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    };
    assert_eq!(version, Some(4), "the restarted bridge serves the latest model");

    // Approve from the fleet: refused where the bridge does not allow it (robot a, nothing
    // changes), then on robot c only for the expected version.
    let (ok, _, stderr) = fleet(&endpoints, &["approve", "arm-a", "--version", "3"]);
    assert!(!ok && stderr.contains("robot arm-a's bridge does not pass commands from the fleet"), "{stderr}");
    let (ok, stdout, stderr) = fleet(&endpoints, &["approve", "arm-c", "--version", "7"]);
    assert!(
        !ok && stderr.contains("refused: --version 7 is not the candidate (active model 2, candidate 3)"),
        "{stdout}{stderr}"
    );
    let (ok, stdout, stderr) = fleet(&endpoints, &["approve", "arm-c", "--version", "3"]);
    assert!(ok && stdout.contains("robot arm-c: model 3 is active"), "{stdout}{stderr}");
    let (ok, stdout, stderr) = fleet(&endpoints, &["rollback", "arm-c", "--version", "3"]);
    assert!(ok && stdout.contains("robot arm-c: model 4 is active"), "{stdout}{stderr}");
    for (d, active) in [(&daemons[0], 2), (&daemons[2], 4)] {
        let (ok, text) = d.cli(&["model", "--json"]);
        assert!(ok, "{text}");
        assert_eq!(serde_json::from_str::<Value>(&text).unwrap()["version"].as_u64(), Some(active));
    }

    // Bad input: an id that could reach other keys, a robot nobody bridges.
    let (ok, _, stderr) = fleet(&endpoints, &["model", "a/b"]);
    assert!(!ok && stderr.contains("robot `a/b`: `a/b`: `/` is not allowed"), "{stderr}");
    let (ok, _, stderr) = fleet(&endpoints, &["--timeout-ms", "300", "model", "nobody"]);
    assert!(!ok && stderr.contains("no reply on ecoself/nobody/model within 300 ms"), "{stderr}");

    for b in bridges.into_iter().flatten() {
        b.stop();
    }
    for d in daemons {
        d.stop();
    }
}

/// The Python router on `endpoint`, once it listens.
fn router(endpoint: &str) -> Running {
    let mut r = Running::spawn(
        Command::new(support::python())
            .arg(support::workspace().join("cli/tests/zenoh_router.py"))
            .arg(endpoint)
            .stdout(Stdio::piped()),
    );
    let mut line = String::new();
    BufReader::new(r.child().stdout.as_mut().unwrap()).read_line(&mut line).unwrap();
    assert_eq!(line.trim(), "router up");
    r
}

#[test]
fn a_router_restarted_mid_run_loses_no_model_version() {
    let d = Daemon::start("fleet-router", "[promotion]\nrequire_approval = true", |s| {
        s.write_model(Slot::Previous, &with_sigma(0.0), 1, 0).unwrap();
        s.write_model(Slot::Active, &with_sigma(40.0), 2, 1).unwrap();
        s.write_model(Slot::Candidate, &with_sigma(100.0), 3, 2).unwrap();
    });
    let at = free_endpoint();
    let r = router(&at);
    let zenoh = format!("mode = \"client\"\nconnect = [{at:?}]");
    let b = bridge(&bridge_config_with(&d.dir, "arm-r", &d, &zenoh, false));
    let mut watch = Running::spawn(
        Command::new(env!("CARGO_BIN_EXE_ecoself"))
            .args(["fleet", "--connect", &at, "events"])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped()),
    );
    let (tx, lines) = std::sync::mpsc::channel::<Value>();
    let out = watch.child().stdout.take().unwrap();
    let reader = std::thread::spawn(move || {
        for line in BufReader::new(out).lines() {
            let _ = tx.send(serde_json::from_str(&line.unwrap()).unwrap());
        }
    });
    let wait_for = |want: u64| {
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
        while let Ok(e) = lines.recv_timeout(deadline.saturating_duration_since(std::time::Instant::now())) {
            println!("event: {e}");
            if e["event"] == "model" && e["version"].as_u64() == Some(want) {
                return e;
            }
        }
        panic!("no event for model {want}");
    };
    // Through the router: the watcher sees model 3 once it is approved.
    std::thread::sleep(std::time::Duration::from_millis(1500));
    let (ok, said) = d.cli(&["approve", "--version", "3"]);
    assert!(ok, "{said}");
    let live = wait_for(3);
    assert!(live.get("recovered").is_none(), "{live}");
    // The router goes; model 4 (a rollback) is made while nobody can hear it; the router
    // comes back on the same endpoint.
    r.stop();
    let (ok, said) = d.cli(&["rollback", "--version", "3"]);
    assert!(ok, "{said}");
    std::thread::sleep(std::time::Duration::from_millis(500));
    let r = router(&at);
    let recovered = wait_for(4);
    println!(
        "model 4, made while the router was down, in `ecoself fleet events` after its restart: {recovered}"
    );
    // The rollback restored model 2: its parent.
    assert_eq!(
        (recovered["robot"].as_str(), recovered["parent"].as_u64()),
        (Some("arm-r"), Some(2)),
        "{recovered}"
    );
    assert_eq!(recovered["recovered"], true, "lost with the router, and fetched from the bridge");
    watch.stop();
    reader.join().unwrap();
    b.stop();
    r.stop();
    d.stop();
}

#[test]
fn messages_that_are_not_a_bridges_are_named_and_skipped_by_the_fleet() {
    use zenoh::Wait;
    // A rogue peer on the endpoint the fleet client connects to.
    let at = free_endpoint();
    let mut c = zenoh::Config::default();
    c.insert_json5("listen/endpoints", &format!("[{at:?}]")).unwrap();
    c.insert_json5("scouting/multicast/enabled", "false").unwrap();
    let rogue = zenoh::open(c).wait().unwrap();
    let mut watch = Running::spawn(
        Command::new(env!("CARGO_BIN_EXE_ecoself"))
            .args(["fleet", "--connect", &at, "events", "--count", "1"])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped()),
    );
    let good = r#"{"robot":"arm-x","seq":1,"bridge_started_unix_ms":5,"time_unix_ms":6,"event":"state","from":null,"to":"monitoring"}"#;
    let foreign = r#"{"robot":"arm-y","seq":1,"bridge_started_unix_ms":5,"time_unix_ms":6,"event":"model","version":9,"parent":8}"#;
    let key = "ecoself/arm-x/events";
    // Until the watcher has subscribed: the two bad messages, then the good one it stops at.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
    while watch.child().try_wait().unwrap().is_none() && std::time::Instant::now() < deadline {
        for text in ["{ not json", foreign, r#"{"robot":"arm-x"}"#, good] {
            rogue.put(key, text).wait().unwrap();
        }
        std::thread::sleep(std::time::Duration::from_millis(200));
    }
    let out = watch.stop_exited();
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert_eq!(
        serde_json::from_str::<Value>(stdout.trim()).unwrap(),
        serde_json::from_str::<Value>(good).unwrap()
    );
    for needle in [
        "ecoself/arm-x/events: not JSON",
        "ecoself/arm-x/events: names robot \"arm-y\" under robot arm-x's key; skipped",
        "ecoself/arm-x/events: no seq or bridge_started_unix_ms: not a bridge's message; skipped",
    ] {
        assert!(stderr.contains(needle), "{needle}: {stderr}");
    }
    rogue.close().wait().unwrap();
}
