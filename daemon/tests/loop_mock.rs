//! The daemon loop end to end on the in-process mock drivers: the simulated robot
//! (`sim::publish::RobotScenario`) is played as ODrive CAN frames at 1 kHz through the real
//! frame decoder and as stereo detections at 60 Hz through the real detection validator, in
//! virtual time. The loop must calibrate from scratch, publish, detect a tool grip, adapt and
//! publish again, while counting a flood of malformed input and surviving a camera outage.

mod common;

use common::{grip_scenario, temp_state, MS, START_NS};
use daemon::replay::{mock_loop, Pace, Player};
use daemon::state::State;
use daemon::supervisor::Event;
use drivers::can::RawFrame;
use shm_types::{CameraDetections, Marker};

#[test]
fn calibrates_detects_a_grip_and_adapts_through_the_driver_mocks_counting_bad_input() {
    let (scenario, cameras, grip) = grip_scenario(21, 80);
    let config = common::config_in(&temp_state("e2e"), "[calibration]\narc_samples = 10");
    let mut l = mock_loop(&config, cameras).unwrap();
    assert_eq!(l.supervisor().state(), State::Uninitialised);
    let mut p = Player::new(&config, START_NS, Pace::Virtual).unwrap();

    // Calibration phase, with a flood of malformed detections and CAN frames in the middle.
    let mid = scenario.arrival_ns(60);
    p.play(&mut l, &scenario, START_NS, mid, None, |_, _| {});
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
    p.play(&mut l, &scenario, mid, scenario.arrival_ns(grip) - 1, None, |_, _| {});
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
    p.play(&mut l, &scenario, scenario.arrival_ns(grip) - 1, scenario.end_ns(), Some(outage), |_, _| {});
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
