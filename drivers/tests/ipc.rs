//! iceoryx2 round trips of every payload through the drivers' ports, each test in its own
//! isolated placement that must leave nothing behind in `/dev/shm` or its root directory.

use std::time::Duration;

use drivers::clock::monotonic_ns;
use drivers::ipc::{
    CommandClient, CommandOutcome, CommandServer, DetectionPublisher, DetectionRejection,
    DetectionSubscriber, DetectionValidator, ImageSize, IpcConfig, IpcNode, LatestPublisher,
    LatestSubscriber, ModelPublisher, ModelWatcher, PredictionClient, PredictionService, Predictor,
};
use drivers::mock::{discard_isolated, isolated_ipc};
use shm_types::*;

/// Runs `body` in an isolated placement, then checks that nothing was left behind.
fn isolated(tag: &str, body: impl FnOnce(&IpcConfig)) {
    let config = isolated_ipc(tag);
    body(&config);
    let left = discard_isolated(&config);
    assert!(left.is_empty(), "left behind: {left:?}");
}

fn model(version: u64) -> ModelSnapshot {
    let mut m = ModelSnapshot::empty(version);
    m.parent_version = version.saturating_sub(1);
    m.n_joints = 6;
    m.n_cameras = 2;
    for (i, j) in m.joints.iter_mut().take(6).enumerate() {
        j.d_mm = 100.0 + i as f64;
        j.alpha_rad = 0.5 * i as f64;
        j.gear = 1.0 + 0.01 * version as f64;
    }
    m.cameras[1] = CameraParams::pinhole(1280, 720, 900.0);
    m.cameras[1].translation_mm = [-120.0, 0.0, 0.0];
    m.tool_mm = [0.0, 0.0, 55.0];
    m.fit.rms_px = 0.3;
    m.flags = model_flags::FITTED;
    m
}

#[test]
fn a_late_subscriber_gets_the_last_model_and_change_events_wake_watchers() {
    isolated("model", |config| {
        let daemon = IpcNode::new(config, "daemon").unwrap();
        let publisher = ModelPublisher::new(&daemon).unwrap();
        publisher.publish(&model(1)).unwrap();
        publisher.publish(&model(2)).unwrap();

        // A controller that starts after both publications.
        let controller = IpcNode::new(config, "controller").unwrap();
        let watcher = ModelWatcher::new(&controller).unwrap();
        publisher.tick().unwrap();
        let got = watcher.latest().unwrap().expect("history delivers the newest model");
        assert_eq!(got.as_bytes(), model(2).as_bytes());
        assert_eq!(watcher.latest().unwrap(), None, "each model is delivered once");

        publisher.publish(&model(3)).unwrap();
        let got = watcher.wait_for_change(Duration::from_secs(5)).unwrap();
        assert_eq!(got.map(|m| m.model_version), Some(3));
    });
}

#[test]
fn status_round_trips_with_its_counters() {
    isolated("status", |config| {
        let node = IpcNode::new(config, "daemon").unwrap();
        let publisher = LatestPublisher::<DaemonStatus>::new(&node, service_names::STATUS).unwrap();
        let subscriber = LatestSubscriber::<DaemonStatus>::new(&node, service_names::STATUS).unwrap();
        let mut status = DaemonStatus::new(DaemonState::Monitoring, monotonic_ns());
        status.active_model_version = 9;
        status.inputs.can_unknown_id = 3;
        status.inputs.det_time_future = 2;
        status.last_residuals.rms_3d_mm = 0.7;
        publisher.publish(&status).unwrap();
        let got = subscriber.latest().unwrap().expect("status delivered");
        assert_eq!(DaemonState::from_code(got.state), Some(DaemonState::Monitoring));
        // Compare bytes: the NaNs of unknown statistics make PartialEq false by design.
        assert_eq!(got.as_bytes(), status.as_bytes());
    });
}

/// The daemon's detection subscriber (two 640×480 cameras, 50 ms into the future allowed)
/// and a camera's publisher on `config`, connected; the nodes must outlive both.
fn detection_link(config: &IpcConfig) -> ([IpcNode; 2], DetectionSubscriber, DetectionPublisher) {
    let node = IpcNode::new(config, "daemon").unwrap();
    let cameras = [ImageSize { width: 640, height: 480 }; 2];
    let subscriber = DetectionSubscriber::new(&node, DetectionValidator::new(&cameras, 50_000_000)).unwrap();
    let camera_node = IpcNode::new(config, "camera").unwrap();
    let publisher = DetectionPublisher::new(&camera_node).unwrap();
    publisher.tick().unwrap();
    ([node, camera_node], subscriber, publisher)
}

#[test]
fn only_valid_detections_pass_and_each_rejection_is_counted() {
    isolated("det", |config| {
        let (_nodes, mut subscriber, publisher) = detection_link(config);

        let t = monotonic_ns();
        let frame = |camera, seq, time, markers: &[Marker]| {
            let mut d = CameraDetections::new(camera, seq, time);
            for m in markers {
                assert!(d.push(*m));
            }
            d
        };
        let good = Marker::new(7, 320.0, 240.0);
        let mut with_sigma = Marker::new(8, -0.5, 479.5);
        with_sigma.sigma_px = 0.2;
        let mut wrong_version = frame(1, 9, t + 9, &[good]);
        wrong_version.format_version = 99;
        let sent = [
            frame(0, 1, t, &[good, with_sigma]),                   // ok
            frame(0, 2, t - 1, &[good]),                           // backwards
            frame(0, 3, t + 10, &[Marker::new(1, f64::NAN, 1.0)]), // NaN
            frame(0, 4, t + 11, &[Marker::new(1, 640.0, 1.0)]),    // outside
            frame(2, 1, t, &[good]),                               // unknown camera
            frame(1, 1, t + 1_000_000_000, &[good]),               // 1 s in the future
            wrong_version,                                         // malformed
            frame(1, 2, t + 5, &[]),                               // ok (no markers)
            frame(0, 5, t + 12, &[good]),                          // ok
        ];
        for d in &sent {
            publisher.publish(d).unwrap();
        }
        let mut out = Vec::new();
        assert_eq!(subscriber.poll(&mut out).unwrap(), sent.len());
        let passed: Vec<(u32, u64)> = out.iter().map(|d| (d.camera_id, d.frame_seq)).collect();
        assert_eq!(passed, [(0, 1), (1, 2), (0, 5)]);
        assert_eq!(out[0].as_bytes(), sent[0].as_bytes());
        assert!(matches!(
            subscriber.last_rejection(),
            Some(DetectionRejection::Malformed { version: 99, .. })
        ));
        let c = subscriber.counters();
        assert_eq!(
            (
                c.det_accepted,
                c.det_time_backwards,
                c.det_non_finite,
                c.det_out_of_image,
                c.det_unknown_camera,
                c.det_time_future,
                c.det_malformed
            ),
            (3, 1, 1, 1, 1, 1, 1)
        );
        assert_eq!(
            c.det_seq_lost, 0,
            "every camera's run is unbroken (the malformed frame's number is not used)"
        );
    });
}

#[test]
fn frames_a_full_subscriber_buffer_lost_are_counted_from_the_sequence_numbers() {
    isolated("det-lost", |config| {
        let (_nodes, mut subscriber, publisher) = detection_link(config);
        let t = monotonic_ns();
        let frame = |camera, seq: u64| CameraDetections::new(camera, seq, t + seq);
        // Each camera's run begins with the first frame received.
        let mut out = Vec::new();
        publisher.publish(&frame(0, 0)).unwrap();
        publisher.publish(&frame(1, 0)).unwrap();
        assert_eq!(subscriber.poll(&mut out).unwrap(), 2);
        // A daemon that reads too late: half as many frames again as the subscriber buffer
        // holds of camera 0, and 3 of camera 1, arrive before it polls.
        let burst = shm_types::detection_service::SUBSCRIBER_BUFFER as u64 * 3 / 2;
        for seq in 1..=burst {
            publisher.publish(&frame(0, seq)).unwrap();
        }
        for seq in 1..=3 {
            publisher.publish(&frame(1, seq)).unwrap();
        }
        let received = subscriber.poll(&mut out).unwrap() as u64;
        assert!(received < burst + 3, "the buffer must have overflowed ({received} received)");
        let c = subscriber.counters();
        assert_eq!(c.det_seq_lost, burst + 3 - received, "every frame sent was received or counted lost");
        assert_eq!(c.det_accepted, 2 + received);
        // A camera pipeline that restarts numbers from 0 again: not a loss. Then it skips 3..=9.
        let lost_before = c.det_seq_lost;
        for seq in [0, 1, 2, 10] {
            publisher.publish(&CameraDetections::new(1, seq, t + 1000 + seq)).unwrap();
        }
        assert_eq!(subscriber.poll(&mut out).unwrap(), 4);
        assert_eq!(subscriber.counters().det_seq_lost - lost_before, 7);
    });
}

/// A stand-in model: the end-effector at (Σq, 2·Σq, 3) mm seen by one camera at (q0, q1).
struct SumPredictor {
    version: u64,
}

impl Predictor for SumPredictor {
    fn model_version(&self) -> u64 {
        self.version
    }
    fn joints(&self) -> usize {
        if self.version == 0 {
            0
        } else {
            3
        }
    }
    fn predict(&mut self, q: &[f64]) -> PredictionReply {
        let mut r = PredictionReply::status_only(0, self.version, PredictionStatus::Ok);
        let s: f64 = q.iter().sum();
        r.xyz_mm = [s, 2.0 * s, 3.0];
        r.xyz_cov_mm2 = [4.0, 0.0, 0.0, 0.0, 9.0, 0.0, 0.0, 0.0, 16.0];
        r.n_cameras = 1;
        r.cameras[0] =
            PixelPrediction { u: q[0], v: q[1], sigma_u: 0.5, sigma_v: 0.5, visible: 1, reserved: 0 };
        r
    }
}

#[test]
fn prediction_queries_are_answered_and_bad_ones_refused_with_a_status() {
    isolated("predict", |config| {
        let service = PredictionService::spawn(
            config,
            "daemon",
            Box::new(SumPredictor { version: 0 }),
            Default::default(),
        )
        .unwrap();
        let node = IpcNode::new(config, "controller").unwrap();
        let client = PredictionClient::new(&node).unwrap();
        let ask = |req: PredictionRequest| {
            client.request(&req, Duration::from_secs(5)).unwrap().expect("reply within 5 s")
        };
        let status = |r: &PredictionReply| PredictionStatus::from_code(r.status);

        let r = ask(PredictionRequest::new(1, &[0.1, 0.2, 0.3]));
        assert_eq!((r.request_id, status(&r), r.model_version), (1, Some(PredictionStatus::NoModel), 0));

        // A model is promoted: the next request is answered by it.
        service.set_predictor(Box::new(SumPredictor { version: 4 }));
        let r = ask(PredictionRequest::new(2, &[1.0, 2.0, 3.0]));
        assert_eq!((r.request_id, status(&r), r.model_version), (2, Some(PredictionStatus::Ok), 4));
        assert_eq!(r.xyz_mm, [6.0, 12.0, 3.0]);
        assert_eq!(r.xyz_sigma_mm(), [2.0, 3.0, 4.0]);
        assert_eq!((r.cameras[0].u, r.cameras[0].v, r.cameras[0].visible), (1.0, 2.0, 1));

        let r = ask(PredictionRequest::new(3, &[1.0, 2.0]));
        assert_eq!((r.request_id, status(&r)), (3, Some(PredictionStatus::WrongJointCount)));
        let r = ask(PredictionRequest::new(4, &[1.0, f64::INFINITY, 3.0]));
        assert_eq!(status(&r), Some(PredictionStatus::NonFiniteInput));
        let mut old = PredictionRequest::new(5, &[1.0, 2.0, 3.0]);
        old.format_version = 0;
        assert_eq!(status(&ask(old)), Some(PredictionStatus::WrongFormatVersion));
        let mut lying = PredictionRequest::new(6, &[1.0, 2.0, 3.0]);
        lying.n_joints = 17;
        assert_eq!(status(&ask(lying)), Some(PredictionStatus::WrongJointCount));

        drop(client);
        drop(node);
        drop(service);
    });
}

#[test]
fn a_plain_iceoryx2_client_that_signals_nothing_is_answered_too() {
    use iceoryx2::prelude::*;
    isolated("predict-plain", |config| {
        let service = PredictionService::spawn(
            config,
            "daemon",
            Box::new(SumPredictor { version: 7 }),
            Default::default(),
        )
        .unwrap();
        // What a C or Python client does with iceoryx2 alone: no "requested" event.
        let node = NodeBuilder::new()
            .config(&config.iceoryx2().unwrap())
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .unwrap();
        let rr = node
            .service_builder(&service_names::PREDICT.try_into().unwrap())
            .request_response::<PredictionRequest, PredictionReply>()
            .max_clients(16)
            .max_servers(1)
            .open()
            .unwrap();
        let client = rr.client_builder().create().unwrap();
        let pending = client.send_copy(PredictionRequest::new(9, &[1.0, 1.0, 1.0])).unwrap();
        let deadline = std::time::Instant::now() + Duration::from_secs(5);
        let reply = loop {
            if let Some(r) = pending.receive().unwrap() {
                break *r.payload();
            }
            assert!(std::time::Instant::now() < deadline, "no reply within 5 s");
            std::thread::sleep(Duration::from_micros(100));
        };
        assert_eq!((reply.request_id, reply.model_version, reply.xyz_mm), (9, 7, [3.0, 6.0, 3.0]));
        drop(pending);
        drop(client);
        drop(rr);
        drop(node);
        drop(service);
    });
}

#[test]
fn commands_reach_the_handler_with_the_expected_version_and_bad_ones_are_refused() {
    isolated("command", |config| {
        let server_config = config.clone();
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let (stop_tx, stop_rx) = std::sync::mpsc::channel::<()>();
        let server = std::thread::spawn(move || {
            let node = IpcNode::new(&server_config, "daemon").unwrap();
            let server = CommandServer::new(&node).unwrap();
            ready_tx.send(()).unwrap();
            // A daemon with model 5 active and candidate 6 waiting.
            let (mut active, mut candidate) = (5, 6);
            let mut seen = Vec::new();
            while stop_rx.try_recv().is_err() {
                server
                    .serve_pending(|kind, expected| {
                        seen.push((kind, expected));
                        let status = match kind {
                            _ if expected != 0 && expected != candidate => CommandStatus::VersionMismatch,
                            CommandKind::Approve if candidate == 0 => CommandStatus::NoCandidate,
                            CommandKind::Approve => {
                                (active, candidate) = (candidate, 0);
                                CommandStatus::Ok
                            }
                            CommandKind::Rollback => CommandStatus::NoPrevious,
                        };
                        CommandOutcome { status, active_version: active, candidate_version: candidate }
                    })
                    .unwrap();
                std::thread::sleep(Duration::from_micros(200));
            }
            seen
        });
        ready_rx.recv().unwrap();
        let node = IpcNode::new(config, "operator").unwrap();
        let client = CommandClient::new(&node).unwrap();
        let ask = |req: CommandRequest| client.request(&req, Duration::from_secs(5)).unwrap().expect("reply");
        let status = |r: &CommandReply| CommandStatus::from_code(r.status);

        let r = ask(CommandRequest::new(1, CommandKind::Approve, 7));
        assert_eq!(
            (r.request_id, status(&r), r.active_model_version),
            (1, Some(CommandStatus::VersionMismatch), 5)
        );
        let r = ask(CommandRequest::new(2, CommandKind::Approve, 6));
        assert_eq!(
            (r.request_id, status(&r), r.active_model_version, r.candidate_model_version),
            (2, Some(CommandStatus::Ok), 6, 0)
        );
        let r = ask(CommandRequest::new(3, CommandKind::Approve, 0));
        assert_eq!(status(&r), Some(CommandStatus::NoCandidate));
        let mut unknown = CommandRequest::new(4, CommandKind::Rollback, 0);
        unknown.command = 99;
        assert_eq!(status(&ask(unknown)), Some(CommandStatus::UnknownCommand));
        let mut old = CommandRequest::new(5, CommandKind::Rollback, 0);
        old.format_version = 1;
        assert_eq!(status(&ask(old)), Some(CommandStatus::WrongFormatVersion));

        drop(client);
        drop(node);
        stop_tx.send(()).unwrap();
        let seen = server.join().unwrap();
        // The refused requests never reached the handler.
        assert_eq!(
            seen,
            vec![(CommandKind::Approve, 7), (CommandKind::Approve, 6), (CommandKind::Approve, 0)]
        );
    });
}

#[test]
fn the_default_placement_is_under_run_and_is_configurable() {
    let d = IpcConfig::default();
    assert!(d.root_path.starts_with("/run"), "{:?}", d.root_path);
    let c: IpcConfig = toml::from_str("root_path = \"/run/robot7/iox\"\nprefix = \"r7_\"").unwrap();
    let iox = c.iceoryx2().unwrap();
    assert_eq!(iox.global.root_path().to_string(), "/run/robot7/iox/");
    assert_eq!(iox.global.prefix.to_string(), "r7_");
    assert!(toml::from_str::<IpcConfig>("root = \"/x\"").is_err());
    let bad = IpcConfig { prefix: "has/slash".into(), ..IpcConfig::default() };
    assert!(bad.iceoryx2().unwrap_err().to_string().contains("prefix"));
}
