//! One tick of the daemon loop, over the driver traits: the same code runs on real CAN and
//! iceoryx2 in `ecoselfd`, and on the in-process mocks in tests and the demo. The tick never
//! waits for estimation.

use std::time::{Duration, Instant};

use calib::latency::LatencyEstimate;
use drivers::can::JointReading;
use drivers::ipc::CommandOutcome;
use drivers::source::{DetectionSource, EncoderSource, ModelSink};
use shm_types::{
    CalibrationNeeds, CameraDetections, CommandKind, CommandStatus, DaemonStatus, FitStats, InputCounters,
    NextPose, ToolStatus, MAX_JOINTS,
};

use crate::aligner::{AlignCounters, Aligned, Aligner};
use crate::arcs::Pose;
use crate::config::AlignmentConfig;
use crate::latency::LatencyTracker;
use crate::persist::PersistError;
use crate::poses::PoseGrouper;
use crate::snapshot::snapshot;
use crate::supervisor::{CommandError, Event, Supervisor, ToolError};

/// The loop's I/O ports and state.
pub struct DaemonLoop<E, D, M> {
    supervisor: Supervisor,
    aligner: Aligner,
    /// With `alignment.estimate_latency`.
    latency: Option<LatencyTracker>,
    encoders: E,
    detections: D,
    sink: M,
    readings: Vec<JointReading>,
    frames: Vec<CameraDetections>,
    aligned: Vec<Aligned>,
    /// The aligned frames of one resting pose become one sample.
    poses: PoseGrouper,
    posed: Vec<Aligned>,
    last_tick: Option<Instant>,
    /// Events of operator commands, returned with the next tick's.
    carried: Vec<Event>,
    /// Failed detection polls and model publications (the loop goes on).
    pub io_errors: u64,
}

impl<E: EncoderSource, D: DetectionSource, M: ModelSink> DaemonLoop<E, D, M> {
    pub fn new(
        supervisor: Supervisor,
        alignment: AlignmentConfig,
        joints: usize,
        cameras: usize,
        encoders: E,
        detections: D,
        sink: M,
    ) -> Self {
        let latency = alignment
            .estimate_latency
            .then(|| LatencyTracker::new(&alignment, supervisor.config().calibration.pixel_sigma_px, joints))
            .and_then(|t| {
                t.inspect_err(
                    |e| tracing::error!(error = %e, "latency thread; the latency stays as configured"),
                )
                .ok()
            });
        // Without a tracker nobody takes the aligner's moving frames: it must not keep them.
        let alignment = AlignmentConfig { estimate_latency: latency.is_some(), ..alignment };
        let calibration = &supervisor.config().calibration;
        let poses = PoseGrouper::new(calibration.still_tolerance_rad, calibration.pixel_sigma_px);
        Self {
            supervisor,
            aligner: Aligner::new(alignment, joints, cameras),
            latency,
            encoders,
            detections,
            sink,
            readings: Vec::new(),
            frames: Vec::new(),
            aligned: Vec::new(),
            poses,
            posed: Vec::new(),
            last_tick: None,
            carried: Vec::new(),
            io_errors: 0,
        }
    }

    pub fn supervisor(&self) -> &Supervisor {
        &self.supervisor
    }

    pub fn supervisor_mut(&mut self) -> &mut Supervisor {
        &mut self.supervisor
    }

    pub fn encoders_mut(&mut self) -> &mut E {
        &mut self.encoders
    }

    pub fn detections_mut(&mut self) -> &mut D {
        &mut self.detections
    }

    pub fn sink(&self) -> &M {
        &self.sink
    }

    pub fn align_counters(&self) -> AlignCounters {
        AlignCounters { outlier_frames: self.poses.outlier_frames(), ..self.aligner.counters() }
    }

    /// The camera-to-encoder latency the aligner uses (ns): configured or estimated.
    pub fn camera_latency_ns(&self) -> i64 {
        self.aligner.latency_ns()
    }

    /// The latency estimate in use (`None`: the configured latency is used).
    pub fn latency_estimate(&self) -> Option<LatencyEstimate> {
        self.latency.as_ref().and_then(LatencyTracker::estimate)
    }

    /// The latency estimation, when configured.
    pub fn latency(&self) -> Option<&LatencyTracker> {
        self.latency.as_ref()
    }

    /// Waits up to `timeout` for a latency estimate in flight and applies it (replay tests,
    /// which model estimation faster than the sample rate).
    pub fn wait_latency(&mut self, timeout: Duration) {
        if let Some(l) = &mut self.latency {
            l.wait(&mut self.aligner, timeout);
        }
    }

    /// Encoder and detection counters in one record.
    pub fn input_counters(&self) -> InputCounters {
        let mut c = self.encoders.counters();
        let d = self.detections.counters();
        c.det_accepted = d.det_accepted;
        c.det_malformed = d.det_malformed;
        c.det_non_finite = d.det_non_finite;
        c.det_out_of_image = d.det_out_of_image;
        c.det_unknown_camera = d.det_unknown_camera;
        c.det_time_backwards = d.det_time_backwards;
        c.det_time_future = d.det_time_future;
        c.det_seq_lost = d.det_seq_lost;
        c
    }

    /// Reads what arrived (waiting up to `timeout` for encoder input), forms and handles
    /// samples, collects a finished estimation and publishes a newly active model. Returns
    /// what happened. A failure to persist state is one of the events (and counted): the
    /// supervisor changes no model unless it is on disk, so the daemon serves on.
    pub fn tick(&mut self, timeout: Duration) -> Vec<Event> {
        self.tick_collecting(timeout, |s, end| {
            if end {
                s.poll_estimator();
            }
        })
    }

    /// [`tick`](Self::tick), with the supervisor handed to `collect` before each new sample
    /// (`false`) and once after the last (`true`), to take a finished estimation there. The
    /// live loop takes one at the end of the tick without waiting; the replay of a recording
    /// waits for it and takes it after the very sample the live daemon did.
    pub fn tick_collecting(
        &mut self,
        timeout: Duration,
        mut collect: impl FnMut(&mut Supervisor, bool),
    ) -> Vec<Event> {
        self.readings.clear();
        self.encoders.poll(timeout, &mut self.readings);
        for r in &self.readings {
            self.aligner.add_reading(r);
        }
        self.frames.clear();
        if let Err(e) = self.detections.poll(&mut self.frames) {
            self.io_errors += 1;
            tracing::warn!(error = %e, "detection input");
        }
        for f in &self.frames {
            self.aligner.add_detection(f);
        }
        self.aligner.drain(&mut self.aligned);
        for a in self.aligned.drain(..) {
            self.poses.add(a, &mut self.posed);
        }
        self.poses.close_stale(self.aligner.decided_until_ns(), &mut self.posed);
        self.take_poses(&mut collect);
        collect(&mut self.supervisor, true);
        if let Some(l) = &mut self.latency {
            l.update(&mut self.aligner, self.supervisor.active());
        }
        let mut events = std::mem::take(&mut self.carried);
        events.extend(self.publish_events());
        events
    }

    /// Hands the poses formed to the supervisor, `collect` before each.
    fn take_poses(&mut self, collect: &mut impl FnMut(&mut Supervisor, bool)) {
        for a in self.posed.drain(..) {
            collect(&mut self.supervisor, false);
            self.supervisor.on_sample(a);
        }
    }

    /// Ends the pose being seen and hands it to the supervisor (at shutdown, or at the end
    /// of a replayed recording, so the last rest is not lost).
    pub fn close_pose(&mut self) {
        self.poses.close(&mut self.posed);
        self.take_poses(&mut |_, _| {});
    }

    /// The supervisor's new events, the active model published if one of them activated it.
    fn publish_events(&mut self) -> Vec<Event> {
        let events = self.supervisor.take_events();
        if events.iter().any(|e| matches!(e, Event::Activated { .. })) {
            self.publish_active();
        }
        events
    }

    /// One tick at most every `period`: sleeps out the rest of the period since the last
    /// one, then handles everything that arrived. At 1 kHz CAN input, waking per frame costs
    /// more CPU in context switches than the work itself; the aligner waits for the encoder
    /// frames after each capture anyway (half the speed window, 10 ms by default), so a
    /// period well below that adds no latency that matters.
    pub fn paced_tick(&mut self, period: Duration) -> Vec<Event> {
        if let Some(last) = self.last_tick {
            if let Some(rest) = period.checked_sub(last.elapsed()) {
                std::thread::sleep(rest);
            }
        }
        self.last_tick = Some(Instant::now());
        self.tick(Duration::ZERO)
    }

    /// Publishes the active model (also at start, for a resumed one).
    pub fn publish_active(&mut self) {
        let Some(active) = self.supervisor.active() else { return };
        let result = snapshot(active, realtime_ns())
            .map_err(|e| e.to_string())
            .and_then(|s| self.sink.publish(&s).map_err(|e| e.to_string()));
        match result {
            Ok(()) => tracing::info!(version = active.version, "model published"),
            Err(e) => {
                self.io_errors += 1;
                tracing::error!(error = %e, "publishing the model");
            }
        }
    }

    /// The status record at monotonic time `now_ns`.
    pub fn status(&self, now_ns: u64) -> DaemonStatus {
        let s = &self.supervisor;
        let mut st = DaemonStatus::new(s.state().code(), now_ns);
        st.active_model_version = s.active().map_or(0, |a| a.version);
        st.samples_total = s.samples_total();
        st.samples_buffered = s.buffer().len() as u64;
        st.inputs = self.input_counters();
        st.last_residuals = FitStats { rms_px: s.recent_rms_px(), ..FitStats::UNKNOWN };
        st.previous_model_version = s.previous().map_or(0, |m| m.version);
        st.candidate_model_version = s.candidate().map_or(0, |m| m.version);
        let alarms = s.alarms();
        (st.alarms, st.last_alarm_seq, st.last_alarm_delay_samples) =
            (alarms.count, alarms.last_seq, alarms.last_delay);
        st.camera_latency_ns = self.aligner.latency_ns();
        st.camera_latency_sigma_ns = self.latency_estimate().map_or(f64::NAN, |e| e.sigma_ns);
        let f = s.faults();
        (st.persist_failures, st.estimation_failures, st.estimation_panics, st.estimator_restarts) =
            (f.persist_failures, f.estimation_failures, f.estimation_panics, f.estimator_restarts);
        st.estimations_finished = f.estimations_finished;
        st
    }

    /// What a first calibration still needs, and the pose to drive next, counting the pose
    /// the arm holds now (`PoseGrouper::seeing`): a controller asking before it moves on is
    /// sent on from there, not back to it.
    pub fn needs(&self) -> CalibrationNeeds {
        let s = self.supervisor();
        let seeing = self.poses.seeing();
        let n = s.needs_seeing(seeing);
        let mut out = CalibrationNeeds::none(self.aligner.joints());
        out.home_needed = u32::from(n.home);
        out.random_needed = n.random as u32;
        for &(j, missing) in n.arcs.iter().filter(|(j, _)| *j < MAX_JOINTS) {
            out.arc_needed[j] = missing as u32;
        }
        let put = |dst: &mut [f64; MAX_JOINTS], q: &[f64]| {
            for (d, v) in dst.iter_mut().zip(q) {
                *d = *v;
            }
        };
        if let Some(h) = s.home() {
            put(&mut out.home_q, h);
        }
        match s.next_pose_seeing(seeing) {
            Pose::Nothing => {}
            Pose::Home(q) => {
                out.next_kind = NextPose::Home as u32;
                if let Some(q) = q {
                    put(&mut out.next_q, &q);
                }
            }
            Pose::Arc { joint, q } => {
                out.next_kind = NextPose::Arc as u32;
                out.next_joint = joint as u32;
                put(&mut out.next_q, &q);
            }
            Pose::Anywhere => out.next_kind = NextPose::Anywhere as u32,
            Pose::Proposed { q } => {
                out.next_kind = NextPose::Proposed as u32;
                put(&mut out.next_q, &q);
            }
        }
        out
    }

    /// Carries out an operator command. A promoted or restored model is published before
    /// this returns, so whoever reads the model after the reply sees it; the command's
    /// events come with the next tick's.
    pub fn execute(&mut self, kind: CommandKind, expected: u64) -> CommandOutcome {
        let s = &mut self.supervisor;
        let result = match kind {
            CommandKind::Approve => s.approve(expected),
            CommandKind::Rollback => s.rollback(expected),
        };
        let status = match &result {
            Ok(version) => {
                tracing::info!(?kind, version, "operator command done");
                CommandStatus::Ok
            }
            Err(e) => {
                tracing::warn!(?kind, expected, error = %e, "operator command refused");
                match e {
                    CommandError::NoCandidate => CommandStatus::NoCandidate,
                    CommandError::NoPrevious => CommandStatus::NoPrevious,
                    CommandError::VersionMismatch { .. } => CommandStatus::VersionMismatch,
                    CommandError::Persist(_) => CommandStatus::PersistFailed,
                }
            }
        };
        let outcome = CommandOutcome {
            status,
            active_version: s.active().map_or(0, |m| m.version),
            candidate_version: s.candidate().map_or(0, |m| m.version),
        };
        let events = self.publish_events();
        self.carried.extend(events);
        outcome
    }

    /// Takes the mass of the tool the robot holds from `now_ns` on (CLOCK_MONOTONIC, the
    /// encoders' clock; [`Supervisor::set_tool_mass`]); returns the reply's status and the
    /// active version after it. A new model is published before this returns, as by
    /// [`DaemonLoop::execute`].
    pub fn tool(&mut self, expected: u64, mass_kg: f64, now_ns: u64) -> (ToolStatus, u64) {
        let result = self.supervisor.set_tool_mass(expected, mass_kg, now_ns);
        let status = match &result {
            Ok(version) => {
                tracing::info!(mass_kg, version, "tool mass taken");
                ToolStatus::Ok
            }
            Err(e) => {
                tracing::warn!(mass_kg, expected, error = %e, "tool mass refused");
                match e {
                    ToolError::NoModel => ToolStatus::NoModel,
                    ToolError::NoCompliance => ToolStatus::NoCompliance,
                    ToolError::VersionMismatch { .. } => ToolStatus::VersionMismatch,
                    ToolError::Persist(_) => ToolStatus::PersistFailed,
                }
            }
        };
        let active = self.supervisor.active().map_or(0, |m| m.version);
        let events = self.publish_events();
        self.carried.extend(events);
        (status, active)
    }

    /// Shutdown: ends the pose being seen, waits up to `grace` for an estimation in flight,
    /// then persists the buffer.
    pub fn drain(&mut self, grace: Duration) -> Result<(), PersistError> {
        self.close_pose();
        if self.supervisor.estimating() {
            self.supervisor.wait_estimator(grace);
            self.publish_events();
        }
        self.supervisor.persist_buffer()
    }
}

fn realtime_ns() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}
