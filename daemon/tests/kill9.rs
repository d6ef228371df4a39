//! `kill -9` at random moments, 50 times: a child process (this test, re-executed with
//! `ECOSELF_KILL9_STATE` set) runs the daemon loop on the mock drivers over the grip scenario, persisting
//! the buffer every 5 samples, and prints each model it activates (after it is on disk) and
//! each adaptation it starts. Every other kill lands at a random moment after an adaptation
//! started (during the fit, the gate or the promotion's writes), the others at a random
//! tick of the run (the child prints its progress); waiting for the adaptation or a tick,
//! not a fixed time, keeps the test the same on a loaded machine and on a fast one.
//! After each kill the state directory must load without a refused file, and its active model
//! must be the last one the child reported (or the one it was writing when killed); the next
//! child must resume with exactly that version.

mod common;

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use common::{grip_scenario, START_NS};
use daemon::persist::StateDir;
use daemon::simulate::{mock_loop, Pace, Player};
use daemon::state::State;
use daemon::supervisor::Event;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const CHILD_ENV: &str = "ECOSELF_KILL9_STATE";
const TRIALS: usize = 50;

fn settings() -> &'static str {
    "[buffer]\ncapacity = 200\npersist_every = 5\n[calibration]\narc_samples = 10\nrandom_samples = 40"
}

/// Child mode: run until killed (or the scenario ends).
fn child(dir: &str) {
    let config = common::config_in(std::path::Path::new(&dir), settings());
    let (scenario, cameras, _) = grip_scenario(31, 60);
    let mut l = mock_loop(&config, cameras).unwrap();
    println!("RESUMED {}", l.supervisor().active().map_or(0, |a| a.version));
    let mut p = Player::new(&config, START_NS, Pace::Virtual).unwrap();
    // The run's length and progress in ticks (1 ms of scenario each), so the parent can
    // kill at a random moment of the run whatever this machine's speed.
    println!("TICKS {}", (scenario.end_ns() - START_NS) / 1_000_000);
    let mut ticks = 0u64;
    p.play(&mut l, &scenario, START_NS, scenario.end_ns(), None, |l, events| {
        ticks += 1;
        if ticks.is_multiple_of(10) {
            println!("AT {ticks}");
        }
        for e in events {
            match e {
                Event::Activated { version } => {
                    assert_eq!(l.supervisor().active().unwrap().version, *version);
                    println!("ACTIVE {version}");
                }
                Event::Transition { to: State::Adapting, .. } => println!("ADAPTING"),
                _ => {}
            }
        }
    });
    println!("END");
}

#[test]
fn kill_9_never_corrupts_state_and_restart_resumes_the_last_model() {
    if let Ok(dir) = std::env::var(CHILD_ENV) {
        return child(&dir);
    }
    let dir = common::temp_state("kill9");
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let mut on_disk = 0;
    let mut kills_mid_run = 0;
    // Kills at a random tick, and those of them that came before the run's end.
    let (mut at_tick, mut at_tick_mid_run) = (0, 0);
    let mut kills_adapting = 0;
    for trial in 0..TRIALS {
        let mut child = Command::new(std::env::current_exe().unwrap())
            .args([
                "--exact",
                "kill_9_never_corrupts_state_and_restart_resumes_the_last_model",
                "--nocapture",
            ])
            .env(CHILD_ENV, &dir)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let (tx, rx) = mpsc::channel();
        let stdout = child.stdout.take().unwrap();
        let reader = std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                let _ = tx.send(line);
            }
        });
        // Wait for the child to start, then kill it at a random moment.
        // (The test harness prints its own lines first.)
        let first = loop {
            let line = rx.recv_timeout(Duration::from_secs(60)).expect("child starts");
            if line.starts_with("RESUMED") {
                break line;
            }
        };
        assert_eq!(first, format!("RESUMED {on_disk}"), "trial {trial}: restart resumes the model on disk");
        let mut seen = Vec::new();
        // The first child runs until its first calibration is on disk: every child replays
        // the protocol from its start, and killed before that on a loaded machine they fill
        // the buffer with home and arc samples until the random ones a calibration needs no
        // longer fit (reported with issue 11; not what this test is about).
        let wait_for = match trial {
            0 => Some("ACTIVE 1"),
            t if t % 2 == 1 => Some("ADAPTING"),
            _ => None,
        };
        let ticks: u64 = loop {
            let line = rx.recv_timeout(Duration::from_secs(60)).expect("child prints its length");
            if let Some(n) = line.strip_prefix("TICKS ") {
                break n.parse().unwrap();
            }
        };
        if let Some(wanted) = wait_for {
            while let Ok(line) = rx.recv_timeout(Duration::from_secs(300)) {
                let (hit, end) = (line == wanted, line == "END");
                seen.push(line);
                if hit {
                    kills_adapting += usize::from(wanted == "ADAPTING");
                    std::thread::sleep(Duration::from_millis(rng.gen_range(0..300)));
                    break;
                }
                if end {
                    break;
                }
            }
        } else {
            // A random tick of the run: speed-independent, where a random wall-clock delay
            // missed the run on a fast machine (the whole scenario takes under a second).
            let at = rng.gen_range(0..ticks);
            while let Ok(line) = rx.recv_timeout(Duration::from_secs(300)) {
                let reached =
                    line.strip_prefix("AT ").and_then(|t| t.parse::<u64>().ok()).is_some_and(|t| t >= at);
                let end = line == "END";
                seen.push(line);
                if reached || end {
                    break;
                }
            }
        }
        child.kill().unwrap();
        child.wait().unwrap();
        reader.join().unwrap();
        let lines: Vec<String> = seen.into_iter().chain(rx.try_iter()).collect();
        let mid_run = !lines.iter().any(|l| l == "END");
        kills_mid_run += usize::from(mid_run);
        if wait_for.is_none() {
            at_tick += 1;
            at_tick_mid_run += usize::from(mid_run);
        }
        let reported = lines
            .iter()
            .filter_map(|l| l.strip_prefix("ACTIVE "))
            .filter_map(|v| v.parse::<u64>().ok())
            .max();

        let loaded = StateDir::open(&dir).unwrap().load();
        assert!(loaded.refused.is_empty(), "trial {trial}: {:?}", loaded.refused);
        let active = loaded.active.as_ref().map_or(0, |a| a.version);
        let last = reported.unwrap_or(on_disk);
        assert!(
            active == last || active == last + 1,
            "trial {trial}: active {active} on disk, last reported {last}"
        );
        // A kill between writing previous.json and active.json during a promotion leaves
        // both holding the old model (see Supervisor::promote): never a newer previous.
        if let Some(p) = &loaded.previous {
            assert!(p.version <= active, "trial {trial}: previous {} > active {active}", p.version);
        }
        on_disk = active;
    }
    println!(
        "{TRIALS} kills ({kills_mid_run} mid-run, {kills_adapting} after an adaptation started), final model version {on_disk}"
    );
    // A random tick is before the end unless it falls in the last 10 ms of the run.
    assert!(at_tick_mid_run + 1 >= at_tick, "kills at a random tick: {at_tick_mid_run} of {at_tick} mid-run");
    assert!(kills_mid_run >= TRIALS * 2 / 5, "kills must land while the daemon works: {kills_mid_run}");
    assert!(kills_adapting >= TRIALS / 3, "kills during adaptation: {kills_adapting}");
    assert!(on_disk >= 1, "the children calibrated");
    std::fs::remove_dir_all(&dir).unwrap();
}
