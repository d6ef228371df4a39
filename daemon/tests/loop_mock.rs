//! The daemon loop end to end on the in-process mock drivers: the simulated robot
//! (`sim::publish::RobotScenario`) is played as ODrive CAN frames at 1 kHz through the real
//! frame decoder and as stereo detections at 60 Hz through the real detection validator, in
//! virtual time. The loop must calibrate from scratch, publish, detect a tool grip, adapt and
//! publish again, while counting a flood of malformed input and surviving a camera outage.

use std::time::Duration;

use daemon::config::Config;
use daemon::run::DaemonLoop;
use daemon::state::State;
use daemon::supervisor::{Event, Supervisor};
use drivers::can::{FrameEncoder, RawFrame};
use drivers::ipc::{DetectionValidator, ImageSize};
use drivers::mock::{MockDetectionSource, MockEncoderSource, RecordingModelSink};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use shm_types::{CameraDetections, Marker};
use sim::publish::{RobotScenario, Scenario, Timing};
use sim::robots::{nico_arm, tool_offset};
use sim::sampling::{Noise, Rig, Visibility};

const MS: u64 = 1_000_000;
const CAMERA_PERIOD_NS: u64 = 16_666_667;

type Loop = DaemonLoop<MockEncoderSource, MockDetectionSource, RecordingModelSink>;

fn config(tag: &str) -> Config {
    let dir = std::env::temp_dir().join(format!("ecoself-loop-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let joints: String =
        (1..=4).map(|n| format!("[[can.joints]]\nprotocol = \"odrive\"\nnode_id = {n}\n")).collect();
    let text = format!(
        "state_dir = {dir:?}\ncameras_file = \"unused.json\"\n[calibration]\narc_samples = 10\n[can]\ninterface = \"vcan0\"\n{joints}"
    );
    Config::parse(&text, std::path::Path::new("loop.toml")).unwrap()
}

/// Plays `scenario` from `from` to `to` into the loop, one tick per millisecond, waiting for
/// each estimation as soon as it is submitted (replay mode). `camera_off` silences both
/// cameras over a time range. Returns the events with the sample count when they happened.
struct Player {
    encoder: FrameEncoder,
    seq: [u64; 2],
    next_frame_ns: u64,
    events: Vec<(u64, Event)>,
}

impl Player {
    fn play(&mut self, l: &mut Loop, s: &RobotScenario, from: u64, to: u64, camera_off: Option<(u64, u64)>) {
        let mut q = vec![0.0; s.joints()];
        for t in (from..to).step_by(MS as usize) {
            s.joints_at(t, &mut q);
            for f in self.encoder.encode(&q) {
                l.encoders_mut().push(RawFrame::new(f.id_word, &f.data, t));
            }
            if t >= self.next_frame_ns {
                self.next_frame_ns += CAMERA_PERIOD_NS;
                let silent = camera_off.is_some_and(|(a, b)| (a..b).contains(&t));
                for cam in 0..2 {
                    self.seq[cam] += 1;
                    let mut d = CameraDetections::new(cam as u32, self.seq[cam], t);
                    s.detections_at(t, cam, &mut d);
                    if !silent && d.n_markers > 0 {
                        l.detections_mut().push(d);
                    }
                }
            }
            let events = l.tick(Duration::ZERO).unwrap();
            let n = l.supervisor().samples_total();
            self.events.extend(events.into_iter().map(|e| (n, e)));
            if l.supervisor().estimating() {
                l.supervisor_mut().wait_estimator(Duration::from_secs(120)).unwrap();
                let events = l.tick(Duration::ZERO).unwrap();
                self.events.extend(events.into_iter().map(|e| (n, e)));
            }
        }
    }
}

#[test]
fn calibrates_detects_a_grip_and_adapts_through_the_driver_mocks_counting_bad_input() {
    let rig = Rig {
        robot: nico_arm(),
        cameras: sim::cameras::stereo_rig(),
        noise: Noise::realistic(),
        visibility: Visibility::AllCameras,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let mut poses: Vec<Vec<f64>> = rig.cpa(&mut rng, 15, false).samples.into_iter().map(|s| s.q).collect();
    poses.extend(rig.random(&mut rng, 120).samples.into_iter().map(|s| s.q));
    let grip = poses.len() + 40;
    poses.extend(rig.random(&mut rng, 80).samples.into_iter().map(|s| s.q));
    let start = 1_000 * MS;
    let scenario = RobotScenario::new(&rig, poses, Timing::BRISK, start, 3)
        .with_tool_from(grip, rig.robot.with_tool(tool_offset(100.0)));
    let cameras = sim::cameras::imperfect_calibration(&rig.cameras, &mut rng);

    let config = config("e2e");
    let sizes: Vec<ImageSize> =
        cameras.iter().map(|c| ImageSize { width: c.width, height: c.height }).collect();
    let sup = Supervisor::open(&config, cameras, None).unwrap();
    let mut l = DaemonLoop::new(
        sup,
        config.alignment,
        4,
        2,
        MockEncoderSource::new(&config.can).unwrap(),
        MockDetectionSource::new(DetectionValidator::new(&sizes, 50 * MS)),
        RecordingModelSink::default(),
    );
    assert_eq!(l.supervisor().state(), State::Uninitialised);
    let mut p = Player {
        encoder: FrameEncoder::from_config(&config.can).unwrap(),
        seq: [0; 2],
        next_frame_ns: start,
        events: vec![],
    };

    // Calibration phase, with a flood of malformed detections and CAN frames in the middle.
    let mid = scenario.arrival_ns(60);
    p.play(&mut l, &scenario, start, mid, None);
    for i in 0..1000u64 {
        let mut bad = CameraDetections::new((i % 3) as u32 * 5, 1, mid);
        bad.push(Marker::new(0, f64::NAN, 1.0));
        if i % 2 == 0 {
            bad.format_version = 99;
        }
        l.detections_mut().push(bad);
        l.encoders_mut().push(RawFrame::new(0x020 | 0x009, &[1, 2], mid));
    }
    let before = l.supervisor().samples_total();
    p.play(&mut l, &scenario, mid, scenario.arrival_ns(grip) - 1, None);
    let c = l.input_counters();
    assert_eq!(c.det_malformed + c.det_non_finite + c.det_unknown_camera, 1000, "{c:?}");
    assert_eq!(c.can_malformed, 1000, "{c:?}");
    assert!(l.supervisor().samples_total() > before, "the loop went on after the flood");
    assert!(l.align_counters().too_fast > 0, "samples during moves are refused: {:?}", l.align_counters());
    assert_eq!(l.supervisor().active().map(|a| a.version), Some(1), "{:?}", l.supervisor().needs());
    assert_eq!(l.sink().published.last().map(|s| s.model_version), Some(1));
    assert_eq!(l.supervisor().state(), State::Monitoring);
    assert!(!p.events.iter().any(|(_, e)| matches!(e, Event::Alarm { .. })), "false alarm");

    // The grip, with a camera outage of 1 s a little later.
    let grip_sample = l.supervisor().samples_total();
    let outage = (scenario.arrival_ns(grip + 20), scenario.arrival_ns(grip + 20) + 1000 * MS);
    p.play(&mut l, &scenario, scenario.arrival_ns(grip) - 1, scenario.end_ns(), Some(outage));
    let alarm = p.events.iter().find(|(_, e)| matches!(e, Event::Alarm { .. })).expect("drift detected").0;
    let promoted =
        p.events.iter().find(|(_, e)| matches!(e, Event::Activated { version: 2 })).expect("adapted").0;
    println!("alarm after {} samples, promoted after {}", alarm - grip_sample, promoted - grip_sample);
    assert!(alarm - grip_sample <= 10, "alarm {} samples after the grip", alarm - grip_sample);
    assert!(promoted - grip_sample <= 30, "promoted {} samples after the grip", promoted - grip_sample);
    let last = l.sink().published.last().unwrap();
    assert_eq!((last.model_version, last.parent_version), (2, 1));
    assert!(last
        .tool_mm
        .iter()
        .zip(&l.supervisor().previous().unwrap().calibration.model.chain.tool)
        .any(|(a, b)| (a - b).abs() > 50.0));
    assert_eq!(l.io_errors, 0);
    std::fs::remove_dir_all(&config.state_dir).unwrap();
}
