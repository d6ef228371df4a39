//! A run recorded as `ecoself record` records a live daemon, replayed by `ecoselfd replay`'s
//! code: the simulated robot calibrates, is gripped a tool and adapts, with the estimator
//! running alongside and slower than the poses come, so each result lands several samples
//! after its job was handed over (as live; held a fixed number of ticks so that the run is
//! the same on a loaded machine, where the free-running estimator once beat the next pose).
//! The replay must publish the same model versions fitted on the same samples with the same
//! parameters, raise its events after the same samples, and two replays must leave
//! bit-identical state directories.

mod common;

use std::time::Duration;

use common::{config_in, dir_snapshot, grip_scenario, temp_state, START_NS};
use daemon::replay::{recording_files, replay, residual_svg, ReplayOptions};
use daemon::simulate::{lagging_loop, mock_loop, Pace, Player};
use daemon::supervisor::Event;
use recording::{Recorder, RecorderOptions};

const EXTRA: &str = "[calibration]\narc_samples = 10";

#[test]
fn a_recorded_run_replays_to_the_live_models_and_events_and_twice_to_the_same_bits() {
    replays_to_the_live_run("replay", EXTRA);
}

/// The same with provisional fits (`calibration.target_sigma_px`): the first model comes
/// when a fit's predicted σ meets the target, after however many provisional fits, each an
/// estimation whose result the replay must take after the sample the live run did.
#[test]
fn a_recorded_run_with_provisional_fits_replays_to_the_live_models_and_events() {
    replays_to_the_live_run("replay-provisional", &format!("{EXTRA}\ntarget_sigma_px = 0.3"));
}

/// Records the grip run with `extra` configuration, replays it twice and compares.
fn replays_to_the_live_run(tag: &str, extra: &str) {
    let (scenario, cameras, _grip) = grip_scenario(5, 80);
    let live_dir = temp_state(&format!("{tag}-live"));
    let config = config_in(&live_dir, extra);
    let mut l = lagging_loop(&config, cameras.clone(), 1_000).unwrap();
    let mut p = Player::new(&config, START_NS, Pace::Free).unwrap();
    let run = live_dir.with_extension("mcap");
    // Small chunks and files: the replay reads a split recording.
    let options =
        RecorderOptions { split_bytes: Some(256 << 10), chunk_bytes: 64 << 10, ..Default::default() };
    p.recorder = Some(Recorder::create(&run, options).unwrap());
    p.play(&mut l, &scenario, START_NS, scenario.end_ns(), None, |_, _| {});
    l.drain(Duration::from_secs(120)).unwrap();
    let files = p.recorder.take().expect("the recording ran to the end").finish().unwrap();
    assert!(files.len() >= 2, "{files:?}");
    assert_eq!(recording_files(&run), files);
    let live = l.sink().published.clone();
    assert!(live.iter().any(|m| m.model_version == 2), "the live run adapted: {:?}", p.events);
    let live_events: Vec<(u64, Event)> = p
        .events
        .iter()
        .filter(|(_, e)| matches!(e, Event::Activated { .. } | Event::Alarm { .. }))
        .cloned()
        .collect();
    // The estimator ran alongside: the first model came after more samples than it fitted.
    let first_at = live_events.iter().find(|(_, e)| *e == Event::Activated { version: 1 }).unwrap().0;
    assert!(
        first_at > live[0].samples_fitted,
        "model 1 fitted {} samples, active after {first_at}",
        live[0].samples_fitted
    );

    let replay_into = |which: &str| {
        let dir = temp_state(&format!("{tag}-{which}"));
        let c = config_in(&dir, extra);
        let r = replay(&c, cameras.clone(), None, &files, ReplayOptions::default()).unwrap();
        (dir, r)
    };
    let (dir_a, a) = replay_into("a");
    print!("{}", a.report());
    assert!(a.followed_recording && a.misplaced.is_empty(), "{:?}", a.misplaced);
    assert!(a.files.iter().all(|(_, s)| s.skipped() == 0 && s.truncated.is_none()), "{:?}", a.files);
    let versions = |ms: &[shm_types::ModelSnapshot]| {
        ms.iter().map(|m| (m.model_version, m.samples_fitted)).collect::<Vec<_>>()
    };
    assert_eq!(versions(&a.published), versions(&live));
    for (version, r) in a.compare_models(1e-9) {
        r.unwrap_or_else(|e| panic!("model {version}: {e}"));
    }
    assert_eq!(a.compare_models(1e-9).len(), live.len(), "every live model was recorded and compared");
    assert!(a.reproduced());
    let replayed_events: Vec<(u64, Event)> = a
        .events
        .iter()
        .filter(|e| matches!(e.event, Event::Activated { .. } | Event::Alarm { .. }))
        .map(|e| (e.samples, e.event.clone()))
        .collect();
    assert_eq!(replayed_events, live_events);
    assert_eq!(a.samples, l.supervisor().samples_total());

    let (dir_b, b) = replay_into("b");
    assert_eq!(versions(&b.published), versions(&a.published));
    let (sa, sb) = (dir_snapshot(&dir_a), dir_snapshot(&dir_b));
    assert!(sa.iter().any(|(n, _)| n == "active.json"), "{:?}", sa.iter().map(|f| &f.0).collect::<Vec<_>>());
    assert_eq!(sa, sb, "two replays of one recording wrote different state");

    // The residual plot marks the alarm and both models.
    let svg = residual_svg(&a);
    assert!(svg.starts_with("<svg") && svg.contains("class=\"residual\""));
    assert_eq!(svg.matches("class=\"event\"").count(), live_events.len(), "{svg}");
}

/// A short recorded run (first calibration only) with its config and cameras files.
fn recorded_run(tag: &str) -> (std::path::PathBuf, std::path::PathBuf, Vec<shm_types::ModelSnapshot>) {
    let (scenario, cameras, grip) = grip_scenario(9, 10);
    let d = temp_state(tag);
    std::fs::create_dir_all(&d).unwrap();
    let config = config_in(&d.join("live-state"), EXTRA);
    let mut l = mock_loop(&config, cameras.clone()).unwrap();
    let mut p = Player::new(&config, START_NS, Pace::Free).unwrap();
    let run = d.join("run.mcap");
    p.recorder = Some(Recorder::create(&run, RecorderOptions::default()).unwrap());
    p.play(&mut l, &scenario, START_NS, scenario.arrival_ns(grip), None, |_, _| {});
    l.drain(Duration::from_secs(120)).unwrap();
    p.recorder.take().unwrap().finish().unwrap();
    std::fs::write(d.join("cameras.json"), calib::formats::json::write_cameras(&cameras)).unwrap();
    let joints: String =
        (1..=4).map(|n| format!("[[can.joints]]\nprotocol = \"odrive\"\nnode_id = {n}\n")).collect();
    let text = format!(
        "state_dir = {:?}\ncameras_file = {:?}\n{EXTRA}\n[can]\ninterface = \"vcan0\"\n{joints}",
        d.join("live-state"),
        d.join("cameras.json")
    );
    std::fs::write(d.join("ecoselfd.toml"), text).unwrap();
    (d, run, l.sink().published.clone())
}

fn ecoselfd_replay(d: &std::path::Path, run: &std::path::Path, args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_ecoselfd"))
        .arg("replay")
        .arg(run)
        .arg("--config")
        .arg(d.join("ecoselfd.toml"))
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn ecoselfd_replay_prints_the_timeline_checks_the_models_and_refuses_the_live_state_dir() {
    let (d, run, live) = recorded_run("replay-cli");
    assert_eq!(live.len(), 1, "{live:?}");
    let state = d.join("replayed");
    let plot = d.join("residuals.svg");
    let out = ecoselfd_replay(
        &d,
        &run,
        &["--state-dir", state.to_str().unwrap(), "--check", "--plot", plot.to_str().unwrap()],
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    assert!(stdout.contains("placed where the live daemon took them"), "{stdout}");
    // In a pipe (a log), no status line.
    assert!(!stderr.contains('\r') && !stderr.contains("replaying:"), "{stderr:?}");
    assert!(stdout.contains("model 1 active") && stdout.contains("model 1: as recorded"), "{stdout}");
    assert!(std::fs::read_to_string(&plot).unwrap().contains("model 1"));
    assert!(state.join("active.json").is_file());

    // On a terminal (util-linux `script` gives it a pseudo-terminal) the replay shows how
    // far it has got and what it waits for, then clears the line for the report.
    let command = format!(
        "{} replay {} --config {} --state-dir {}",
        env!("CARGO_BIN_EXE_ecoselfd"),
        run.display(),
        d.join("ecoselfd.toml").display(),
        d.join("replayed-tty").display()
    );
    let out = std::process::Command::new("script")
        .args(["-qec", &command, "/dev/null"])
        .output()
        .expect("script (util-linux)");
    let tty = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{tty}");
    assert!(tty.contains("\r\x1b[Kreplaying: 0 s recorded, 0 samples… "), "{tty:?}");
    assert!(tty.contains("\r\x1b[Kwaiting for the estimation (calibrate on "), "{tty:?}");
    assert!(tty.contains("model 1: as recorded"), "{tty:?}");

    // Results taken as computed: the same job, so the same model 1.
    let now = d.join("replayed-when-computed");
    let out =
        ecoselfd_replay(&d, &run, &["--state-dir", now.to_str().unwrap(), "--when-computed", "--check"]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(
        stdout.contains("taken as soon as computed") && stdout.contains("model 1: as recorded"),
        "{stdout}"
    );

    // Another configuration fits another model: --check says the run was not reproduced.
    let toml = d.join("ecoselfd.toml");
    let text = std::fs::read_to_string(&toml).unwrap();
    std::fs::write(&toml, text.replace("arc_samples = 10", "arc_samples = 10\ncamera_prior = false"))
        .unwrap();
    let other = d.join("replayed-other");
    let out = ecoselfd_replay(&d, &run, &["--state-dir", other.to_str().unwrap(), "--check"]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(3), "{stdout}");
    assert!(stdout.contains("model 1: differs from the recording"), "{stdout}");
    std::fs::write(&toml, text).unwrap();

    // The live daemon's state directory is never a replay's.
    let out = ecoselfd_replay(&d, &run, &["--state-dir", d.join("live-state").to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("must not touch the live daemon's state"));

    // Without --config the recording must carry the daemon's (a live recorder's does).
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_ecoselfd"))
        .args(["replay", run.to_str().unwrap(), "--state-dir", d.join("replayed-bare").to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("holds no daemon configuration"), "{out:?}");

    // A recording cut short (the recorder killed) replays up to the cut, and says so.
    let bytes = std::fs::read(&run).unwrap();
    let cut = d.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let out = ecoselfd_replay(&d, &cut, &["--state-dir", d.join("replayed-cut").to_str().unwrap()]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("truncated:") && stdout.contains("replayed up to there"), "{stdout}");

    // Not a recording: refused by name.
    std::fs::write(d.join("junk.mcap"), b"not mcap").unwrap();
    let out = ecoselfd_replay(
        &d,
        &d.join("junk.mcap"),
        &["--state-dir", d.join("replayed-junk").to_str().unwrap()],
    );
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("junk.mcap: not an MCAP file"));
}

#[test]
fn an_estimation_in_flight_when_the_recording_ends_is_left_unfinished_not_published() {
    // The operator stops the recorder while the first calibration runs: the recording shows
    // the job submitted (the samples that met the needs) but not where its result landed.
    let (scenario, cameras, grip) = grip_scenario(9, 10);
    let d = temp_state("replay-in-flight");
    let config = config_in(&d.join("live"), EXTRA);
    // Held a second: a fit faster than the tick that handed it over still shows in flight.
    let mut l = lagging_loop(&config, cameras.clone(), 1_000).unwrap();
    let mut p = Player::new(&config, START_NS, Pace::Free).unwrap();
    let run = d.with_extension("mcap");
    p.recorder = Some(Recorder::create(&run, RecorderOptions::default()).unwrap());
    let mut t = START_NS;
    while !l.supervisor().estimating() {
        assert!(t < scenario.arrival_ns(grip), "no calibration was started before the grip");
        p.play(&mut l, &scenario, t, t + 1_000_000, None, |_, _| {});
        t += 1_000_000;
    }
    let files = p.recorder.take().unwrap().finish().unwrap();
    // The live daemon goes on to publish model 1, after the recording.
    l.drain(Duration::from_secs(120)).unwrap();
    assert_eq!(l.sink().published.len(), 1);
    let live_samples = l.supervisor().samples_total();

    let r = replay(
        &config_in(&temp_state("replay-in-flight-r"), EXTRA),
        cameras,
        None,
        &files,
        ReplayOptions::default(),
    )
    .unwrap();
    let report = r.report();
    print!("{report}");
    assert!(r.followed_recording && r.recorded_models.is_empty() && r.misplaced.is_empty());
    assert!(r.published.is_empty(), "published what the recording cannot confirm: {:?}", r.published);
    let job = r.unfinished.as_deref().expect("the job in flight is named");
    assert!(job.starts_with("calibrate on "), "{job}");
    assert!(
        report.contains(&format!("left unfinished: {job}, in flight when the recording ended")),
        "{report}"
    );
    assert!(r.reproduced());
    assert_eq!(r.samples, live_samples, "the last rest is a sample, as when the live daemon stopped");
}
