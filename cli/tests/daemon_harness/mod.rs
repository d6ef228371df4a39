//! A running daemon for the CLI's tests of it (`online.rs`, `fleet.rs`): the service
//! (`daemon::service::run`) in a thread of the test, on an isolated iceoryx2 placement, its
//! state directory seeded by the test.

use std::path::PathBuf;
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;

use calib::formats::json::write_cameras;
use calib::model::Model;
use calib::pipeline::Calibration;
use daemon::persist::{Loaded, StateDir};
use daemon::service::{run, ServiceError, Startup};
use drivers::ipc::IpcConfig;
use drivers::mock::{discard_isolated, isolated_ipc};

/// A service running on an isolated placement, with its state directory in a temp dir.
pub struct Daemon {
    pub dir: PathBuf,
    pub ipc: IpcConfig,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<Result<(), ServiceError>>>,
}

impl Daemon {
    /// Writes a configuration (`extra` sections at the end) for 4 ODrive joints and a cameras file,
    /// lets `seed` fill the state directory, and starts the service.
    pub fn start(tag: &str, extra: &str, seed: impl FnOnce(&StateDir)) -> Daemon {
        let dir = std::env::temp_dir().join(format!("ecoself-cli-online-{}-{tag}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let ipc = isolated_ipc(tag);
        std::fs::write(dir.join("cameras.json"), write_cameras(&sim::cameras::stereo_rig())).unwrap();
        seed(&StateDir::open(&dir.join("state")).unwrap());
        let joints: String =
            (1..=4).map(|n| format!("[[can.joints]]\nprotocol = \"odrive\"\nnode_id = {n}\n")).collect();
        let config = format!(
            "state_dir = {:?}\ncameras_file = {:?}\n[ipc]\nroot_path = {:?}\nprefix = {:?}\n[can]\ninterface = \"ecoselfnone0\"\n{joints}{extra}\n",
            dir.join("state"), dir.join("cameras.json"), ipc.root_path, ipc.prefix
        );
        std::fs::write(dir.join("ecoselfd.toml"), config).unwrap();
        let startup = Startup::load(&dir.join("ecoselfd.toml")).unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread = Some(std::thread::spawn(move || run(startup, &flag)));
        Daemon { dir, ipc, stop, thread }
    }

    /// Runs the CLI against this daemon: (success, stdout + stderr).
    pub fn cli(&self, args: &[&str]) -> (bool, String) {
        let out = Command::new(env!("CARGO_BIN_EXE_ecoself"))
            .args(args)
            .args(["--ipc-root", self.ipc.root_path.to_str().unwrap(), "--ipc-prefix", &self.ipc.prefix])
            .args(["--timeout-ms", "10000"])
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
        (out.status.success(), text)
    }

    /// Stops the service (which must leave no shared memory behind); returns what it left
    /// in its state directory.
    pub fn stop(mut self) -> Loaded {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.take().unwrap().join().unwrap().unwrap();
        assert_eq!(discard_isolated(&self.ipc), Vec::<String>::new());
        StateDir::open(&self.dir.join("state")).unwrap().load()
    }
}

impl Drop for Daemon {
    /// Also after a failed assertion: the service stops and its shared memory goes, so one
    /// failing test does not leave files behind for the next run's leftover check.
    fn drop(&mut self) {
        if let Some(thread) = self.thread.take() {
            self.stop.store(true, Ordering::Relaxed);
            let _ = thread.join();
            discard_isolated(&self.ipc);
        }
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

pub fn calibration(tool_mm: f64) -> Calibration {
    let robot = sim::robots::nico_arm().with_tool(sim::robots::tool_offset(tool_mm));
    let model = Model { chain: robot.chain, cameras: sim::cameras::stereo_rig() };
    let dim = model.dim();
    let stage = calib::pipeline::StageReport {
        name: "full-model refinement",
        observations: 300,
        free_parameters: 40,
        initial_rms: 2.0,
        final_rms: 0.5 + tool_mm * 1e-3,
        iterations: 7,
        termination: calib::lm::Termination::CostConverged,
        held: vec![],
        prior: None,
        unsettled_bend: None,
    };
    Calibration { model, stages: vec![stage], covariance: None, pinned: vec![false; dim] }
}
