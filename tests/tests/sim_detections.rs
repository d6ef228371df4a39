//! The synthetic detection publisher through iceoryx2 into the daemon's validating
//! subscriber: every frame arrives valid, at the configured rate and latency, carrying
//! exactly the scenario's markers for its capture time.

use std::time::Duration;

use drivers::clock::monotonic_ns;
use drivers::ipc::{DetectionSubscriber, DetectionValidator, ImageSize, IpcNode};
use drivers::mock::{discard_isolated, isolated_ipc};
use shm_types::{CameraDetections, Payload};
use sim::publish::{DetectionStream, Scenario, Schedule, SineScenario};

#[test]
fn synthetic_detections_arrive_valid_at_rate_and_latency() {
    const TICKS: u64 = 30;
    const LATENCY_NS: u64 = 15_000_000;
    let config = isolated_ipc("simdet");
    let scenario = SineScenario::new(42, 6, 2);
    let cameras: Vec<ImageSize> =
        scenario.cameras().into_iter().map(|(width, height)| ImageSize { width, height }).collect();
    {
        let node = IpcNode::new(&config, "daemon").unwrap();
        let mut subscriber = DetectionSubscriber::new(&node, DetectionValidator::new(&cameras, 0)).unwrap();
        let publisher_config = config.clone();
        let publisher = std::thread::spawn(move || {
            let node = IpcNode::new(&publisher_config, "camera").unwrap();
            let mut stream = DetectionStream::new(&node, 2).unwrap();
            let scenario = SineScenario::new(42, 6, 2);
            stream.play(&scenario, Schedule::new(100.0, Some(TICKS)), LATENCY_NS).unwrap()
        });

        let mut got: Vec<(u64, CameraDetections)> = Vec::new();
        let mut batch = Vec::new();
        let deadline = monotonic_ns() + 10_000_000_000;
        while got.len() < 2 * TICKS as usize && monotonic_ns() < deadline {
            subscriber.poll(&mut batch).unwrap();
            let now = monotonic_ns();
            got.extend(batch.drain(..).map(|d| (now, d)));
            std::thread::sleep(Duration::from_micros(500));
        }
        assert_eq!(publisher.join().unwrap(), 2 * TICKS);
        assert_eq!(got.len(), 2 * TICKS as usize, "every frame valid and delivered");
        assert_eq!(subscriber.counters().det_accepted, 2 * TICKS);

        for camera in 0..2u32 {
            let frames: Vec<&(u64, CameraDetections)> =
                got.iter().filter(|(_, d)| d.camera_id == camera).collect();
            assert_eq!(
                frames.iter().map(|(_, d)| d.frame_seq).collect::<Vec<_>>(),
                (0..TICKS).collect::<Vec<_>>()
            );
            for w in frames.windows(2) {
                assert_eq!(w[1].1.capture_time_ns - w[0].1.capture_time_ns, 10_000_000, "100 Hz");
            }
            for (received, d) in frames {
                assert!(
                    received - d.capture_time_ns >= LATENCY_NS,
                    "published {LATENCY_NS} ns after capture"
                );
                let mut expected = CameraDetections::new(camera, d.frame_seq, d.capture_time_ns);
                scenario.detections_at(d.capture_time_ns, camera as usize, &mut expected);
                assert_eq!(d.as_bytes(), expected.as_bytes(), "deterministic markers");
            }
        }
    }
    let left = discard_isolated(&config);
    assert!(left.is_empty(), "left behind: {left:?}");
}
