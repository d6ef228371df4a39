//! The example, run as the program a user builds, publishes frames the daemon's own
//! detection input (`drivers::ipc::DetectionSubscriber`, validating as ecoselfd does)
//! receives intact, in order.

use std::process::Command;
use std::time::{Duration, Instant};

use drivers::clock::monotonic_ns;
use drivers::ipc::{DetectionSubscriber, DetectionValidator, ImageSize, IpcNode};
use drivers::mock::{discard_isolated, isolated_ipc};
use shm_types::{CameraDetections, Payload, FORMAT_VERSION};

#[test]
fn the_daemons_input_receives_the_published_frame_intact() {
    let ipc = isolated_ipc("pubrs");
    {
        let node = IpcNode::new(&ipc, "daemon").unwrap();
        let size = ImageSize { width: 640, height: 480 };
        let mut input = DetectionSubscriber::new(&node, DetectionValidator::new(&[size, size], 0)).unwrap();
        let before = monotonic_ns();
        let mut child = Command::new(env!("CARGO_BIN_EXE_ecoself-publisher-example"))
            .args([ipc.root_path.to_str().unwrap(), &ipc.prefix, "1", "7", "320.25", "-0.5", "20"])
            .spawn()
            .unwrap();
        let mut got: Vec<CameraDetections> = Vec::new();
        let deadline = Instant::now() + Duration::from_secs(20);
        while child.try_wait().unwrap().is_none() {
            assert!(Instant::now() < deadline, "the example hung");
            input.poll(&mut got).unwrap();
            std::thread::sleep(Duration::from_millis(2));
        }
        assert!(child.wait().unwrap().success());
        input.poll(&mut got).unwrap();
        // Only the first frames may be missed (sent before the subscriber connected).
        assert!(got.len() >= 15, "{} of 20 frames received: {:?}", got.len(), input.last_rejection());
        let first = 20 - got.len() as u64;
        let mut last_ns = before;
        for (d, seq) in got.iter().zip(first..) {
            assert!(
                d.capture_time_ns > last_ns && d.capture_time_ns <= monotonic_ns(),
                "CLOCK_MONOTONIC, rising"
            );
            last_ns = d.capture_time_ns;
            let mut want = CameraDetections::new(1, seq, d.capture_time_ns);
            want.push(shm_types::Marker::new(7, 320.25, -0.5));
            assert_eq!(d.format_version, FORMAT_VERSION);
            assert_eq!(d.as_bytes(), want.as_bytes(), "frame {seq}: every byte as the example meant it");
        }
    }
    assert_eq!(discard_isolated(&ipc), Vec::<String>::new());
}
