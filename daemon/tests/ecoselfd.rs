//! The `ecoselfd` binary: `--check-config`, and a run over real iceoryx2 (an isolated
//! placement) from a nominal model: the model, status and predictions are served to another
//! process's ports, and SIGTERM drains, persists and leaves no shared memory behind. The CAN
//! interface does not exist on the host; the driver keeps retrying and the daemon runs on.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use calib::formats::json::{write_cameras, write_model};
use calib::model::Model;
use calib::pipeline::Calibration;
use drivers::ipc::{IpcNode, LatestSubscriber, ModelWatcher, PredictionClient};
use drivers::mock::{discard_isolated, isolated_ipc};
use shm_types::{service_names, DaemonState, DaemonStatus, PredictionRequest, PredictionStatus};

fn dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ecoself-bin-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn nominal() -> Calibration {
    let model = Model { chain: sim::robots::nico_arm().chain, cameras: sim::cameras::stereo_rig() };
    let dim = model.dim();
    Calibration { model, stages: vec![], covariance: None, pinned: vec![false; dim] }
}

/// A configuration in `d` with `ipc` placement and `extra` lines at the top.
fn write_config(d: &Path, ipc: &drivers::ipc::IpcConfig, extra: &str) -> PathBuf {
    std::fs::write(d.join("cameras.json"), write_cameras(&sim::cameras::stereo_rig())).unwrap();
    std::fs::write(d.join("nominal.json"), write_model(&nominal(), 4, 3)).unwrap();
    let joints: String =
        (1..=4).map(|n| format!("[[can.joints]]\nprotocol = \"odrive\"\nnode_id = {n}\n")).collect();
    let text = format!(
        "{extra}\nstate_dir = {:?}\ncameras_file = {:?}\nnominal_model = {:?}\n[ipc]\nroot_path = {:?}\nprefix = {:?}\n[can]\ninterface = \"ecoselfnone0\"\n{joints}",
        d.join("state"),
        d.join("cameras.json"),
        d.join("nominal.json"),
        ipc.root_path,
        ipc.prefix,
    );
    let path = d.join("ecoselfd.toml");
    std::fs::write(&path, text).unwrap();
    path
}

fn ecoselfd() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ecoselfd"))
}

#[test]
fn check_config_accepts_a_good_file_and_names_the_bad_key() {
    let d = dir("check");
    let ipc = isolated_ipc("check");
    let good = write_config(&d, &ipc, "");
    let out = ecoselfd().arg("--config").arg(&good).arg("--check-config").output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout} {}", String::from_utf8_lossy(&out.stderr));
    assert!(
        stdout.contains("ok (4 joints on ecoselfnone0, 2 cameras") && stdout.contains("nominal"),
        "{stdout}"
    );
    assert!(!d.join("state").exists(), "--check-config must not create state");

    let bad = write_config(&d, &ipc, "[promotion]\nholdout_samples = 1\n[buffer]\ncapacity = 500");
    let text = std::fs::read_to_string(&bad).unwrap();
    // A TOML table cannot be reopened later, so move the top-level keys first.
    let (tables, rest) = text.split_at(text.find("state_dir").unwrap());
    let (top, can) = rest.split_at(rest.find("[ipc]").unwrap());
    std::fs::write(&bad, format!("{top}{tables}{can}")).unwrap();
    let out = ecoselfd().arg("--config").arg(&bad).arg("--check-config").output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("promotion.holdout_samples: must be ≥ 2, got 1"), "{stderr}");

    let good = write_config(&d, &ipc, "");
    std::fs::write(d.join("cameras.json"), "[{").unwrap();
    let out = ecoselfd().arg("--config").arg(&good).arg("--check-config").output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr.contains("cameras.json"), "{stderr}");
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn serves_model_status_and_predictions_then_drains_on_sigterm() {
    let d = dir("run");
    let ipc = isolated_ipc("run");
    let config = write_config(&d, &ipc, "");
    let mut child = ecoselfd().arg("--config").arg(&config).stderr(Stdio::piped()).spawn().unwrap();

    let node = IpcNode::new(&ipc, "ecoselfd-test").unwrap();
    let status = LatestSubscriber::<DaemonStatus>::new(&node, service_names::STATUS).unwrap();
    let watcher = ModelWatcher::new(&node).unwrap();
    let client = PredictionClient::new(&node).unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    let (mut st, mut model) = (None, None);
    while (st.is_none() || model.is_none()) && Instant::now() < deadline {
        st = st.or(status.latest().unwrap());
        model = model.or(watcher.latest().unwrap());
        std::thread::sleep(Duration::from_millis(20));
    }
    let st = st.expect("status published");
    assert_eq!(st.state, DaemonState::Monitoring as u32);
    assert_eq!(st.active_model_version, 4, "the nominal model's version");
    let model = model.expect("model published");
    assert_eq!((model.model_version, model.parent_version, model.n_joints, model.n_cameras), (4, 3, 4, 2));

    let q = [0.1, -0.2, 0.3, 0.4];
    let reply =
        client.request(&PredictionRequest::new(7, &q), Duration::from_secs(5)).unwrap().expect("a reply");
    assert_eq!(reply.status, PredictionStatus::Ok as u32);
    assert_eq!((reply.request_id, reply.model_version), (7, 4));
    assert_eq!(reply.xyz_mm, <[f64; 3]>::from(nominal().model.predict_point(&q)));

    // SAFETY: plain kill(2) on our own child.
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGTERM) }, 0);
    let code = child.wait().unwrap();
    let mut log = String::new();
    if let Some(stderr) = child.stderr.as_mut() {
        std::io::Read::read_to_string(stderr, &mut log).unwrap();
    }
    assert!(code.success(), "{log}");
    assert!(log.contains("draining") && log.contains("ecoselfd ready"), "{log}");
    // It was published twice at start, once before the first tick and once by it.
    assert_eq!(log.matches("model published").count(), 1, "the resumed model published once: {log}");
    assert!(!log.contains('\x1b'), "no terminal escape codes in a log that is not a terminal: {log:?}");
    assert!(d.join("state/buffer.json").exists(), "the buffer was persisted on SIGTERM");
    assert!(d.join("state/active.json").exists());
    drop((status, watcher, client, node));
    assert_eq!(discard_isolated(&ipc), Vec::<String>::new());
    std::fs::remove_dir_all(&d).unwrap();
}

/// Starts `ecoselfd` on `config` and waits for its first status on `ipc`.
fn start_and_wait(config: &Path, ipc: &drivers::ipc::IpcConfig) -> std::process::Child {
    wait_ready(ecoselfd().arg("--config").arg(config).stderr(Stdio::piped()).spawn().unwrap(), ipc)
}

/// Returns `child`, a daemon on `ipc`, once it has published its status.
fn wait_ready(mut child: std::process::Child, ipc: &drivers::ipc::IpcConfig) -> std::process::Child {
    let node = IpcNode::new(ipc, "ecoselfd-test").unwrap();
    let status = LatestSubscriber::<DaemonStatus>::new(&node, service_names::STATUS).unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    while status.latest().unwrap().is_none() {
        if let Some(code) = child.try_wait().unwrap() {
            let mut log = String::new();
            if let Some(stderr) = child.stderr.as_mut() {
                std::io::Read::read_to_string(stderr, &mut log).unwrap();
            }
            panic!("the daemon ended before publishing its status ({code}): {log}");
        }
        assert!(Instant::now() < deadline, "no status within 20 s");
        std::thread::sleep(Duration::from_millis(20));
    }
    child
}

/// Sends `signal` and returns the exit status and the log (empty when stderr was not piped).
fn stop_with(mut child: std::process::Child, signal: libc::c_int) -> (std::process::ExitStatus, String) {
    // SAFETY: plain kill(2) on our own child.
    assert_eq!(unsafe { libc::kill(child.id() as i32, signal) }, 0);
    let code = child.wait().unwrap();
    let mut log = String::new();
    if let Some(stderr) = child.stderr.as_mut() {
        std::io::Read::read_to_string(stderr, &mut log).unwrap();
    }
    (code, log)
}

#[test]
fn version_names_the_binary() {
    let out = ecoselfd().arg("--version").output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert_eq!(text.trim(), format!("ecoselfd {}", env!("CARGO_PKG_VERSION")));
}

#[test]
fn sighup_and_sigquit_drain_and_persist_like_sigterm() {
    for (name, signal) in [("hup", libc::SIGHUP), ("quit", libc::SIGQUIT)] {
        let d = dir(name);
        let ipc = isolated_ipc(name);
        let config = write_config(&d, &ipc, "");
        let child = start_and_wait(&config, &ipc);
        let (code, log) = stop_with(child, signal);
        assert!(code.success(), "{name}: {code:?} {log}");
        assert!(log.contains("draining"), "{name}: {log}");
        assert!(d.join("state/buffer.json").exists(), "{name}: the buffer was persisted");
        assert_eq!(discard_isolated(&ipc), Vec::<String>::new());
        std::fs::remove_dir_all(&d).unwrap();
    }
}

#[test]
fn a_second_ecoselfd_on_the_state_dir_refuses_clearly_and_touches_nothing() {
    let d = dir("second");
    let (ipc, other) = (isolated_ipc("second-a"), isolated_ipc("second-b"));
    let config = write_config(&d, &ipc, "");
    let first = start_and_wait(&config, &ipc);
    let before = common::dir_snapshot(&d.join("state"));
    // The same state directory under another iceoryx2 placement, with require_approval
    // off and a nominal model: nothing stops it but the lock.
    let second_config = d.join("second.toml");
    let text = std::fs::read_to_string(&config).unwrap().replace(&ipc.prefix, &other.prefix);
    std::fs::write(&second_config, text).unwrap();
    let out = ecoselfd().arg("--config").arg(&second_config).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("state directory is in use by another process"), "{stderr}");
    assert_eq!(
        common::dir_snapshot(&d.join("state")),
        before,
        "the second daemon changed the state directory"
    );
    let (code, log) = stop_with(first, libc::SIGTERM);
    assert!(code.success(), "{log}");
    assert_eq!(discard_isolated(&ipc), Vec::<String>::new());
    assert_eq!(discard_isolated(&other), Vec::<String>::new());
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn a_state_dir_gone_read_only_is_reported_in_the_status_and_the_daemon_serves_on() {
    let fs = common::Tmpfs::mount("ro-daemon", "4m");
    let d = fs.path.clone();
    let ipc = isolated_ipc("ro");
    let config = write_config(&d, &ipc, "[promotion]\nrequire_approval = true\n");
    let text = std::fs::read_to_string(&config).unwrap();
    // A TOML table cannot be reopened later: the [promotion] table goes to the end.
    let (table, rest) = text.split_at(text.find("state_dir").unwrap());
    std::fs::write(&config, format!("{rest}{table}")).unwrap();
    let state = daemon::persist::StateDir::open(&d.join("state")).unwrap();
    state.write_model(daemon::persist::Slot::Active, &nominal(), 5, 4).unwrap();
    state.write_model(daemon::persist::Slot::Candidate, &nominal(), 6, 5).unwrap();
    // Refused at start while read-only: --check-config and the daemon run the same checks.
    fs.read_only(true);
    let out = ecoselfd().arg("--config").arg(&config).arg("--check-config").output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains(": state_dir: ") && stderr.contains("Read-only file system"), "{stderr}");
    fs.read_only(false);

    let child = start_and_wait(&config, &ipc);
    fs.read_only(true);
    let node = IpcNode::new(&ipc, "ecoselfd-test").unwrap();
    let commands = drivers::ipc::CommandClient::new(&node).unwrap();
    let request = shm_types::CommandRequest::new(1, shm_types::CommandKind::Approve, 6);
    let reply = commands.request(&request, Duration::from_secs(5)).unwrap().expect("a reply");
    assert_eq!(reply.status, shm_types::CommandStatus::PersistFailed as u32);
    assert_eq!((reply.active_model_version, reply.candidate_model_version), (5, 6), "nothing changed");
    let status = LatestSubscriber::<DaemonStatus>::new(&node, service_names::STATUS).unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    let st = loop {
        match status.latest().unwrap() {
            Some(st) if st.persist_failures > 0 => break st,
            _ if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(20)),
            _ => panic!("no status with the failure within 20 s"),
        }
    };
    assert_eq!((st.persist_failures, st.active_model_version, st.candidate_model_version), (1, 5, 6));
    let client = PredictionClient::new(&node).unwrap();
    let q = [0.1, -0.2, 0.3, 0.4];
    let reply =
        client.request(&PredictionRequest::new(1, &q), Duration::from_secs(5)).unwrap().expect("a reply");
    assert_eq!((reply.status, reply.model_version), (PredictionStatus::Ok as u32, 5), "it serves on");
    drop((status, client, commands, node));
    // The buffer cannot be persisted at the end: a failure exit that names the file.
    let (code, log) = stop_with(child, libc::SIGTERM);
    assert_eq!(code.code(), Some(1), "{log}");
    assert!(log.contains("buffer.json") && log.contains("Read-only file system"), "{log}");
    assert_eq!(discard_isolated(&ipc), Vec::<String>::new());
    fs.read_only(false);
}

#[test]
fn check_config_refuses_what_the_daemon_would_an_unknown_pin_and_a_bad_prefix_on_one_line() {
    let d = dir("check-parity");
    let ipc = isolated_ipc("parity");
    for (extra, needle) in [
        ("[calibration]\npins = [\"joint9\"]\n", ": calibration.pins: `joint9` names no parameter or group"),
        ("[calibration]\npins = [\"camera1.fx\", \"tool\"]\n", ""),
    ] {
        let config = write_config(&d, &ipc, extra);
        let text = std::fs::read_to_string(&config).unwrap();
        let (table, rest) = text.split_at(text.find("state_dir").unwrap());
        std::fs::write(&config, format!("{rest}{table}")).unwrap();
        let out = ecoselfd().arg("--config").arg(&config).arg("--check-config").output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        if needle.is_empty() {
            assert!(out.status.success(), "{extra}: {stderr}");
        } else {
            assert_eq!(out.status.code(), Some(2), "{stderr}");
            assert!(stderr.contains(needle) && stderr.trim().lines().count() == 1, "{stderr}");
        }
    }
    for prefix in ["", "a/b", &"p".repeat(300)] {
        let bad = drivers::ipc::IpcConfig { prefix: prefix.to_string(), ..ipc.clone() };
        let config = write_config(&d, &bad, "");
        let out = ecoselfd().arg("--config").arg(&config).arg("--check-config").output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{prefix:?}: {stderr}");
        assert!(stderr.contains(": ipc.prefix: must be") && stderr.trim().lines().count() == 1, "{stderr}");
    }
    // A TOML syntax error is one `FILE: key: reason` line too.
    let config = write_config(&d, &ipc, "");
    let text = std::fs::read_to_string(&config).unwrap().replace("node_id = 2", "node_id = \"two\"");
    std::fs::write(&config, text).unwrap();
    let out = ecoselfd().arg("--config").arg(&config).arg("--check-config").output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.trim().lines().count() == 1
            && stderr.contains("ecoselfd.toml: can.joints: invalid type: string \"two\""),
        "{stderr}"
    );
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn a_second_ecoselfd_on_the_ipc_prefix_is_refused_with_a_clear_message() {
    let (d1, d2) = (dir("prefix-a"), dir("prefix-b"));
    let ipc = isolated_ipc("prefix");
    let first = start_and_wait(&write_config(&d1, &ipc, ""), &ipc);
    let out = ecoselfd().arg("--config").arg(write_config(&d2, &ipc, "")).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains(&format!("ipc.prefix `{}`", ipc.prefix))
            && stderr.contains("is in use by another ecoselfd"),
        "{stderr}"
    );
    let (code, log) = stop_with(first, libc::SIGTERM);
    assert!(code.success(), "the first daemon ran on: {log}");
    assert_eq!(discard_isolated(&ipc), Vec::<String>::new());
    std::fs::remove_dir_all(&d1).unwrap();
    std::fs::remove_dir_all(&d2).unwrap();
}

/// The journal for the tests below: the running systemd-journald, or one started for them
/// (the CI machine runs no systemd), stopped when dropped.
struct Journal(Option<std::process::Child>);

impl Journal {
    fn open() -> Journal {
        // systemd-cat's stream socket: it answers only while a journald runs (a stopped one
        // leaves its socket files behind).
        let listening = || std::os::unix::net::UnixStream::connect("/run/systemd/journal/stdout").is_ok();
        if listening() {
            return Journal(None);
        }
        let child = Command::new("/lib/systemd/systemd-journald")
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("systemd-journald (Debian's systemd; the test runs as root)");
        let deadline = Instant::now() + Duration::from_secs(10);
        while !listening() {
            assert!(Instant::now() < deadline, "systemd-journald made no socket in 10 s");
            std::thread::sleep(Duration::from_millis(20));
        }
        Journal(Some(child))
    }

    /// The entries of process `pid`, as journalctl reads them back.
    fn entries(&self, pid: u32) -> Vec<serde_json::Value> {
        let out = Command::new("journalctl")
            .args(["--no-pager", "-o", "json", &format!("_PID={pid}")])
            .output()
            .expect("journalctl");
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8(out.stdout).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect()
    }
}

impl Drop for Journal {
    fn drop(&mut self) {
        if let Some(c) = &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

#[test]
fn under_systemd_the_log_goes_to_the_journal_with_its_fields() {
    let journal = Journal::open();
    let d = dir("journal");
    let ipc = isolated_ipc("journal");
    let config = write_config(&d, &ipc, "");
    // Run as systemd runs it: stderr a stream into the journal (systemd-cat's), and
    // JOURNAL_STREAM naming that stream; `stream` is what the variable says.
    let run = |stream: &str| {
        let script = format!(r#"JOURNAL_STREAM={stream} exec "$0" --config "$1""#);
        let child = Command::new("systemd-cat")
            .args(["-t", "ecoselfd-stream", "sh", "-c", &script])
            .arg(env!("CARGO_BIN_EXE_ecoselfd"))
            .arg(&config)
            .spawn()
            .expect("systemd-cat");
        let node = IpcNode::new(&ipc, "journal-test").unwrap();
        let status = LatestSubscriber::<DaemonStatus>::new(&node, service_names::STATUS).unwrap();
        let deadline = Instant::now() + Duration::from_secs(20);
        while status.latest().unwrap().is_none() {
            assert!(Instant::now() < deadline, "no status within 20 s");
            std::thread::sleep(Duration::from_millis(20));
        }
        drop((status, node));
        let pid = child.id();
        let (code, _) = stop_with(child, libc::SIGTERM);
        assert!(code.success(), "{code:?}");
        journal.entries(pid)
    };
    let field = |e: &serde_json::Value, k: &str| e[k].as_str().map(String::from);
    // The first entry whose field `k` is `v`.
    let entry = |entries: &[serde_json::Value], k: &str, v: &str| {
        entries
            .iter()
            .find(|e| field(e, k).as_deref() == Some(v))
            .unwrap_or_else(|| panic!("no entry with {k}={v}: {entries:?}"))
            .clone()
    };

    let entries = run(r#"$(stat -L -c %d:%i /proc/self/fd/2)"#);
    let ready = &entry(&entries, "MESSAGE", "ecoselfd ready");
    assert_eq!(field(ready, "SYSLOG_IDENTIFIER").as_deref(), Some("ecoselfd"), "{ready}");
    assert_eq!(field(ready, "PRIORITY").as_deref(), Some("5"), "info is the journal's notice: {ready}");
    assert_eq!(field(ready, "F_STATE").as_deref(), Some("Monitoring"), "{ready}");
    let resumed = &entry(&entries, "F_TO", "Monitoring");
    assert_eq!(field(resumed, "F_FROM").as_deref(), Some("Uninitialised"), "{resumed}");
    assert_eq!(field(resumed, "F_REASON").as_deref(), Some("resumed model 4"), "{resumed}");
    assert!(
        entries.iter().all(|e| field(e, "SYSLOG_IDENTIFIER").as_deref() == Some("ecoselfd")),
        "nothing came as text through the stream: {entries:?}"
    );

    // Redirected elsewhere than the stream JOURNAL_STREAM names, stderr gets text (here the
    // stream after all: one line per event, no fields, no colour).
    let entries = run("1:1");
    let text = entries
        .iter()
        .find(|e| field(e, "MESSAGE").is_some_and(|m| m.contains("ecoselfd ready")))
        .unwrap_or_else(|| panic!("no text line: {entries:?}"));
    assert_eq!(field(text, "SYSLOG_IDENTIFIER").as_deref(), Some("ecoselfd-stream"), "{text}");
    assert!(text.get("F_STATE").is_none() && !field(text, "MESSAGE").unwrap().contains('\x1b'), "{text}");
    assert_eq!(discard_isolated(&ipc), Vec::<String>::new());
    std::fs::remove_dir_all(&d).unwrap();
}

/// The scheduling policy and priority util-linux's `chrt` reads for thread `tid`.
fn chrt(tid: &str) -> (String, String) {
    let out = Command::new("chrt").args(["-p", tid]).output().expect("chrt (util-linux)");
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    let field = |what: &str| {
        text.lines()
            .find(|l| l.contains(what))
            .and_then(|l| l.rsplit(": ").next())
            .unwrap_or_else(|| panic!("chrt -p {tid}: no {what}: {text}"))
            .trim()
            .to_string()
    };
    (field("policy"), field("priority"))
}

/// The threads of process `pid`, as `name tid` (the name first, so they sort by it).
fn threads(pid: u32) -> Vec<(String, String)> {
    std::fs::read_dir(format!("/proc/{pid}/task"))
        .unwrap()
        .map(|t| {
            let tid = t.unwrap().file_name().into_string().unwrap();
            let name = std::fs::read_to_string(format!("/proc/{pid}/task/{tid}/comm")).unwrap();
            (name.trim().to_string(), tid)
        })
        .collect()
}

/// `out`, what `ecoselfd` printed for `what`, is a refusal saying `refusal`, made before the
/// state directory under `d` was.
fn assert_refused(out: &std::process::Output, what: &str, refusal: &str, d: &Path) {
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{what}: {stderr}");
    assert!(stderr.contains(refusal), "{what}: {stderr}");
    assert!(!d.join("state").exists(), "{what}: refused before the state directory was made");
}

/// `prediction.realtime_priority`: the prediction thread alone runs under SCHED_FIFO at that
/// priority (as util-linux's `chrt` reads it; the loop and the estimator stay under the normal
/// scheduler), and where the process may not use real-time scheduling (no CAP_SYS_NICE and
/// RLIMIT_RTPRIO 0, as under the shipped unit without its drop-in) `--check-config` and the
/// start refuse, naming the key, before the state directory exists.
#[test]
fn a_realtime_prediction_thread_runs_under_sched_fifo_or_the_daemon_refuses_naming_the_key() {
    // SAFETY: getuid(2) has no preconditions.
    assert_eq!(unsafe { libc::getuid() }, 0, "this test sets real-time priorities: run it as root (CI does)");
    let d = dir("rt");
    let ipc = isolated_ipc("rt");
    let config = write_config(&d, &ipc, "[prediction]\nrealtime_priority = 23");
    let text = std::fs::read_to_string(&config).unwrap();
    // A table opened first would swallow the top-level keys: move it to the end.
    let (table, rest) = text.split_at(text.find("state_dir").unwrap());
    std::fs::write(&config, format!("{rest}\n{table}")).unwrap();

    // Without CAP_SYS_NICE (dropped from the bounding set, so the exec'd root process has
    // none) and with RLIMIT_RTPRIO 0.
    let unprivileged = |args: &[&str]| {
        Command::new("prlimit")
            .args(["--rtprio=0:0", "setpriv", "--bounding-set=-sys_nice", "--"])
            .arg(env!("CARGO_BIN_EXE_ecoselfd"))
            .arg("--config")
            .arg(&config)
            .args(args)
            .output()
            .unwrap()
    };
    for args in [&["--check-config"][..], &[][..]] {
        assert_refused(
            &unprivileged(args),
            &format!("{args:?}"),
            "prediction.realtime_priority = 23: run the prediction thread under SCHED_FIFO at priority 23: Operation not permitted",
            &d,
        );
    }

    let child = start_and_wait(&config, &ipc);
    let policies: std::collections::BTreeMap<String, (String, String)> =
        threads(child.id()).into_iter().map(|(name, tid)| (format!("{name} {tid}"), chrt(&tid))).collect();
    let (status, log) = stop_with(child, libc::SIGTERM);
    assert!(status.success(), "{log}");
    let fifo: Vec<_> = policies.iter().filter(|(_, (p, _))| p != "SCHED_OTHER").collect();
    assert_eq!(fifo.len(), 1, "only the prediction thread is real-time: {policies:?}");
    let (thread, (policy, priority)) = fifo[0];
    assert!(thread.starts_with("predictions "), "{policies:?}");
    assert_eq!((policy.as_str(), priority.as_str()), ("SCHED_FIFO", "23"), "{policies:?}");
    assert_eq!(discard_isolated(&ipc), Vec::<String>::new());
    std::fs::remove_dir_all(&d).unwrap();
}

/// The CPUs util-linux's `taskset` reads for one thread, e.g. `0,1` or `0-1`.
fn taskset(tid: &str) -> String {
    let out = Command::new("taskset").args(["-pc", tid]).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(out.status.success(), "taskset -pc {tid}: {}", String::from_utf8_lossy(&out.stderr));
    text.rsplit(": ").next().unwrap_or_else(|| panic!("taskset -pc {tid}: {text}")).trim().to_string()
}

/// `prediction.cpus`: the prediction thread alone runs on the configured CPUs (as `taskset`
/// reads it; every other thread keeps the process's set), and a CPU the process may not use
/// (outside a `taskset`, as under a unit's `CPUAffinity=`) is refused by `--check-config` and
/// the start, naming the key and the CPU, before the state directory exists.
#[test]
fn a_pinned_prediction_thread_runs_on_its_cpus_or_the_daemon_refuses_naming_the_cpu() {
    let cpus = std::thread::available_parallelism().unwrap().get();
    assert!(cpus >= 2, "this test pins a thread to CPU 1: it needs two CPUs, this machine has {cpus}");
    let d = dir("cpus");
    let ipc = isolated_ipc("cpus");
    let config = write_config(&d, &ipc, "");
    let text = std::fs::read_to_string(&config).unwrap();
    std::fs::write(&config, format!("{text}\n[prediction]\ncpus = [1]\n")).unwrap();

    for args in [&["--check-config"][..], &[][..]] {
        let out = Command::new("taskset")
            .args(["-c", "0", env!("CARGO_BIN_EXE_ecoselfd"), "--config"])
            .arg(&config)
            .args(args)
            .output()
            .unwrap();
        assert_refused(
            &out,
            &format!("{args:?}"),
            "prediction.cpus = [1]: pin the prediction thread to them: CPU 1 is not one this process may run on (allowed: 0)",
            &d,
        );
    }

    let child = start_and_wait(&config, &ipc);
    let affinities: std::collections::BTreeMap<String, String> =
        threads(child.id()).into_iter().map(|(name, tid)| (format!("{name} {tid}"), taskset(&tid))).collect();
    let process = taskset(&child.id().to_string());
    let (status, log) = stop_with(child, libc::SIGTERM);
    assert!(status.success(), "{log}");
    assert_ne!(process, "1", "the process itself keeps its set");
    for (thread, cpus) in &affinities {
        let expected = if thread.starts_with("predictions ") { "1" } else { process.as_str() };
        assert_eq!(cpus, expected, "{thread}: {affinities:?}");
    }
    assert!(affinities.keys().any(|t| t.starts_with("predictions ")), "{affinities:?}");
    assert_eq!(discard_isolated(&ipc), Vec::<String>::new());
    std::fs::remove_dir_all(&d).unwrap();
}

/// The system calls of a systemd group, as `systemd-analyze syscall-filter` lists them.
fn syscall_group(group: &str) -> Vec<String> {
    let out = Command::new("systemd-analyze").args(["syscall-filter", group]).output().unwrap();
    assert!(
        out.status.success(),
        "systemd-analyze syscall-filter {group}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let calls: Vec<String> = text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#') && !l.starts_with('@'))
        .map(str::to_owned)
        .collect();
    assert!(calls.iter().any(|c| c == "sched_setscheduler"), "{group}: {text}");
    calls
}

/// The shipped unit forbids `@resources` with `SystemCallErrorNumber=EPERM`, and docs/daemon.md's
/// drop-in ("Real-time predictions") allows some of it back. Under a libseccomp filter that
/// does the same (systemd's group as `systemd-analyze` resolves it, the drop-in's calls read
/// from the doc), the daemon without the drop-in refuses `prediction.realtime_priority` and
/// `prediction.cpus` by name instead of dying of SIGSYS, and with it starts with its
/// prediction thread real-time and pinned.
#[test]
fn the_units_system_call_filter_refuses_real_time_by_name_and_the_documented_drop_in_allows_it() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let unit = std::fs::read_to_string(root.join("systemd/ecoselfd.service")).unwrap();
    for line in ["SystemCallFilter=~@privileged @resources", "SystemCallErrorNumber=EPERM"] {
        assert!(unit.lines().any(|l| l == line), "the unit has no `{line}`");
    }
    let doc = std::fs::read_to_string(root.join("docs/daemon.md")).unwrap();
    let section = doc.split("### Real-time predictions").nth(1).unwrap();
    let drop_in = section.split("```ini").nth(1).unwrap().split("```").next().unwrap();
    let allowed: Vec<&str> = drop_in
        .lines()
        .filter_map(|l| l.strip_prefix("SystemCallFilter="))
        .flat_map(str::split_whitespace)
        .collect();
    assert!(!allowed.is_empty(), "the drop-in allows no system call back: {drop_in}");
    let resources = syscall_group("@resources");
    let under = |denied: &[String], config: &Path, args: &[&str]| {
        let mut c = Command::new("/usr/bin/python3");
        c.arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/seccomp_exec.py"))
            .arg(denied.join(","))
            .args(["--", env!("CARGO_BIN_EXE_ecoselfd"), "--config"])
            .arg(config)
            .args(args);
        c
    };

    let d = dir("seccomp");
    let ipc = isolated_ipc("seccomp");
    let base = write_config(&d, &ipc, "");
    let with = |table: &str| {
        let path = d.join(format!("{}.toml", table.len()));
        std::fs::write(
            &path,
            format!("{}\n[prediction]\n{table}\n", std::fs::read_to_string(&base).unwrap()),
        )
        .unwrap();
        path
    };
    // Without the drop-in: each key refused by name, the process alive to say so.
    for (table, refusal) in [
        ("realtime_priority = 23", "prediction.realtime_priority = 23: run the prediction thread under SCHED_FIFO at priority 23: Operation not permitted"),
        ("cpus = [0]", "prediction.cpus = [0]: pin the prediction thread to them: Operation not permitted"),
    ] {
        assert_refused(&under(&resources, &with(table), &["--check-config"]).output().unwrap(), table, refusal, &d);
    }
    // With the drop-in: the daemon starts, its prediction thread real-time and pinned.
    let rest: Vec<String> = resources.iter().filter(|c| !allowed.contains(&c.as_str())).cloned().collect();
    let config = with("realtime_priority = 23\ncpus = [0]");
    let child = under(&rest, &config, &[]).stderr(Stdio::piped()).spawn().unwrap();
    let child = wait_ready(child, &ipc);
    let (_, tid) = threads(child.id())
        .into_iter()
        .find(|(name, _)| name == "predictions")
        .expect("a predictions thread");
    let (sched, cpus) = (chrt(&tid), taskset(&tid));
    let (status, log) = stop_with(child, libc::SIGTERM);
    assert!(status.success(), "{log}");
    assert_eq!((sched.0.as_str(), sched.1.as_str(), cpus.as_str()), ("SCHED_FIFO", "23", "0"), "{log}");
    assert_eq!(discard_isolated(&ipc), Vec::<String>::new());
    std::fs::remove_dir_all(&d).unwrap();
}
