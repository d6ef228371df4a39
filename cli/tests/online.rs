//! `ecoself status`, `model` and `query` against a running daemon: the service
//! (`daemon::service::run`) in a thread of this test on an isolated iceoryx2 placement,
//! started from a nominal model; the CLI binary as another process.

use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use calib::formats::json::{write_cameras, write_model};
use calib::model::Model;
use calib::pipeline::Calibration;
use daemon::service::{run, Startup};
use drivers::mock::{discard_isolated, isolated_ipc};

#[test]
fn status_model_and_query_talk_to_the_running_daemon() {
    let d = std::env::temp_dir().join(format!("ecoself-cli-online-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    let ipc = isolated_ipc("cli");
    let model = Model { chain: sim::robots::nico_arm().chain, cameras: sim::cameras::stereo_rig() };
    let dim = model.dim();
    let cal =
        Calibration { model: model.clone(), stages: vec![], covariance: None, pinned: vec![false; dim] };
    std::fs::write(d.join("cameras.json"), write_cameras(&model.cameras)).unwrap();
    std::fs::write(d.join("nominal.json"), write_model(&cal, 9, 8)).unwrap();
    let joints: String =
        (1..=4).map(|n| format!("[[can.joints]]\nprotocol = \"odrive\"\nnode_id = {n}\n")).collect();
    let config = format!(
        "state_dir = {:?}\ncameras_file = {:?}\nnominal_model = {:?}\n[ipc]\nroot_path = {:?}\nprefix = {:?}\n[can]\ninterface = \"ecoselfnone0\"\n{joints}",
        d.join("state"), d.join("cameras.json"), d.join("nominal.json"), ipc.root_path, ipc.prefix
    );
    std::fs::write(d.join("ecoselfd.toml"), config).unwrap();
    let startup = Startup::load(&d.join("ecoselfd.toml")).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    let service = std::thread::spawn(move || run(startup, &flag));

    let cli = |args: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_ecoself"))
            .args(args)
            .args([
                "--ipc-root",
                ipc.root_path.to_str().unwrap(),
                "--ipc-prefix",
                &ipc.prefix,
                "--timeout-ms",
                "10000",
            ])
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
        (out.status.success(), text)
    };
    let (ok, text) = cli(&["status"]);
    assert!(ok && text.contains("state monitoring  model 9"), "{text}");
    let (ok, text) = cli(&["model"]);
    assert!(ok && text.contains("model 9 (from 8), 4 joints, 2 cameras"), "{text}");
    let q = [0.1, -0.2, 0.3, 0.4];
    let p = model.predict_point(&q);
    let (ok, text) = cli(&["query", "--q", "0.1,-0.2,0.3,0.4"]);
    assert!(ok && text.contains(&format!("model 9: x {:.3} y {:.3} z {:.3} mm", p.x, p.y, p.z)), "{text}");
    let (ok, text) = cli(&["query", "--q", "0.1,0.2"]);
    assert!(!ok && text.contains("WrongJointCount"), "{text}");

    stop.store(true, Ordering::Relaxed);
    service.join().unwrap().unwrap();
    assert_eq!(discard_isolated(&ipc), Vec::<String>::new());
    std::fs::remove_dir_all(&d).unwrap();
}
