//! The `vigil-sim-detector` process: speaks Vigil's detector protocol over iceoryx2 and
//! answers every keyframe notice with one likelihood mask per active query.
//!
//! Inputs under the service prefix: `frames` (only the header is copied, and the sample is
//! released at once: the detector must never hold the sensor's shared memory), `sim/truth` and
//! `sim/objects` (the simulation's per-pixel object ids and object table), `keyframes` (the
//! agent's notices) and `queries` (history 1, so the current set arrives on start). Output:
//! `detections`, one [`DetectionHeader`] + masks back to back per keyframe.
//!
//! Everything held is bounded (see [`State`]): a notice may arrive before its frame's truth and
//! waits up to `keyframe_wait_ms` for it; every outcome is counted in [`Counters`].
//!
//! Loop: drain all inputs, answer the notices that are ready, then sleep in a WaitSet on the
//! `keyframes/ready` and `frames/ready` wake-ups (subscribers are not waitable in iceoryx2):
//! at most `poll_ms` while a notice waits for its frame's truth, else at most
//! [`services::IDLE_WAKE`]. Every answer is followed by a `detections/ready` wake-up for the
//! agent. Shutdown: SIGINT/SIGTERM or [`Shutdown::request`] → stop → log the summary → drop the
//! ports → return.
//!
//! The matching logic lives in [`crate::detector::state`], which holds no ports.

use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use iceoryx2::node::NodeCreationFailure;

use crate::driver::still_running;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use ipc_types::services::{self, DetectionsService, Ipc, KEYFRAMES_SUBSCRIBER_BUFFER, ServiceError};
use ipc_types::{DetectionHeader, FrameHeader, KeyframeNotice, QuerySet, ServiceNameError, ServiceNames};
use serde::Serialize;
use tracing::{debug, info, warn};

use crate::detector::config::{ConfigError, ProcessConfig};
pub use crate::detector::state::{Counters, FillError, Job, State, TABLE_HISTORY};
use crate::truth_channel::{TruthError, TruthSubscriber};

/// Name of the iceoryx2 node, as listed by `iox2 node list`.
pub const NODE_NAME: &str = "vigil-sim-detector";
/// Most messages taken from one input per loop turn, so no input starves the others.
const DRAIN_LIMIT: usize = 256;

/// Why the detector could not start or had to stop.
#[derive(Debug, thiserror::Error)]
pub enum ProcessError {
    /// The configuration is unusable.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The service prefix is not a valid name.
    #[error(transparent)]
    Names(#[from] ServiceNameError),
    /// A service could not be opened or created.
    #[error(transparent)]
    Service(#[from] ServiceError),
    /// The truth channel could not be opened.
    #[error(transparent)]
    Truth(#[from] TruthError),
    /// The iceoryx2 node could not be created.
    #[error("cannot create iceoryx2 node {NODE_NAME:?}: {0}")]
    Node(#[source] NodeCreationFailure),
    /// A port could not be created.
    #[error("iceoryx2 {what}: {detail}")]
    Port {
        /// Which port.
        what: &'static str,
        /// The iceoryx2 error.
        detail: String,
    },
}

fn port_err<E: std::fmt::Debug>(what: &'static str) -> impl FnOnce(E) -> ProcessError {
    move |e| ProcessError::Port { what, detail: format!("{e:?}") }
}

/// A handle to stop [`run_with`] from another thread (tests, embedding). Signals work without.
pub use ipc_types::services::Shutdown;

/// What one run of the detector did.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DetectorSummary {
    /// Why it stopped: `signal` or `shutdown`.
    pub stop_reason: &'static str,
    /// Seconds it ran.
    pub elapsed_s: f64,
    /// The counters at the end.
    pub counters: Counters,
}

impl DetectorSummary {
    /// The one-line JSON summary `vigil-sim-detector` prints on stdout at exit.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).unwrap_or_else(|e| format!("{{\"error\":\"{e}\"}}"))
    }
}

/// The ports of the running detector.
struct Ports {
    frames: Subscriber<Ipc, [u8], FrameHeader>,
    keyframes: Subscriber<Ipc, KeyframeNotice, ()>,
    queries: Subscriber<Ipc, QuerySet, ()>,
    truth: TruthSubscriber,
    detections_service: DetectionsService,
    /// Created on the first answer, when the mask size is known.
    detections: Option<Publisher<Ipc, [u8], DetectionHeader>>,
    /// Wakes the agent after each answer.
    detections_ready: Notifier<Ipc>,
}

/// What the detector sleeps on: the agent's `keyframes/ready` and the sensor's `frames/ready`.
struct Wakeups {
    keyframes_ready: Listener<Ipc>,
    frames_ready: Listener<Ipc>,
}

fn open_ports(node: &Node<Ipc>, names: &ServiceNames) -> Result<(Ports, Wakeups), ProcessError> {
    let frames = services::frames_service(node, names)?
        .subscriber_builder()
        .create()
        .map_err(port_err("frames subscriber"))?;
    let keyframes = services::keyframes_service(node, names)?
        .subscriber_builder()
        .buffer_size(KEYFRAMES_SUBSCRIBER_BUFFER)
        .create()
        .map_err(port_err("keyframes subscriber"))?;
    let queries = services::queries_service(node, names)?
        .subscriber_builder()
        .create()
        .map_err(port_err("queries subscriber"))?;
    let truth = TruthSubscriber::new(node, names)?;
    let detections_service = services::detections_service(node, names)?;
    let detections_ready = services::detections_ready_service(node, names)?
        .notifier_builder()
        .create()
        .map_err(port_err("detections/ready notifier"))?;
    let keyframes_ready = services::keyframes_ready_service(node, names)?
        .listener_builder()
        .create()
        .map_err(port_err("keyframes/ready listener"))?;
    let frames_ready = services::frames_ready_service(node, names)?
        .listener_builder()
        .create()
        .map_err(port_err("frames/ready listener"))?;
    let ports =
        Ports { frames, keyframes, queries, truth, detections_service, detections: None, detections_ready };
    Ok((ports, Wakeups { keyframes_ready, frames_ready }))
}

fn now_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

impl Wakeups {
    /// Sleeps until a notice or a frame is announced, or `timeout`; consumes the wake-ups (the
    /// data is drained next). `false` when a termination request arrived.
    fn wait(&self, waitset: &WaitSet<Ipc>, timeout: Duration) -> bool {
        let result = waitset.wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, timeout);
        let _ = self.keyframes_ready.try_wait(|_| {});
        let _ = self.frames_ready.try_wait(|_| {});
        match result {
            Ok(WaitSetRunResult::TerminationRequest) => false,
            Ok(_) => true,
            Err(e) => {
                // A broken WaitSet must not turn into a spin: sleep the timeout instead.
                debug!("waitset wait failed: {e:?}");
                std::thread::sleep(timeout);
                true
            }
        }
    }
}

impl Ports {
    fn drain(&self, state: &mut State) {
        match self.truth.receive_objects() {
            Ok(Some((version, table))) => state.on_table(version, table),
            Ok(None) => {}
            Err(e) => {
                state.counters.object_table_errors += 1;
                warn!("object table not usable: {e}");
            }
        }
        for _ in 0..DRAIN_LIMIT {
            match self.truth.receive() {
                Ok(Some(t)) => state.on_truth(t),
                Ok(None) => break,
                Err(e) => {
                    state.counters.truth_errors += 1;
                    if state.counters.truth_errors.is_power_of_two() {
                        warn!(count = state.counters.truth_errors, "truth message rejected: {e}");
                    }
                    // A rejected message was consumed; a failing port would fail again.
                    if !matches!(e, TruthError::Size { .. }) {
                        break;
                    }
                }
            }
        }
        for _ in 0..DRAIN_LIMIT {
            match self.frames.receive() {
                // The header is copied and the sample released at the end of this arm.
                Ok(Some(sample)) => state.on_frame(sample.user_header()),
                Ok(None) => break,
                Err(e) => {
                    self.receive_failed(state, "frames", &e);
                    break;
                }
            }
        }
        // Only the newest query set matters.
        let mut newest = None;
        for _ in 0..DRAIN_LIMIT {
            match self.queries.receive() {
                Ok(Some(sample)) => newest = Some(*sample.payload()),
                Ok(None) => break,
                Err(e) => {
                    self.receive_failed(state, "queries", &e);
                    break;
                }
            }
        }
        if let Some(set) = newest {
            state.on_queries(set);
        }
        let now = Instant::now();
        for _ in 0..DRAIN_LIMIT {
            match self.keyframes.receive() {
                Ok(Some(sample)) => {
                    let notice = *sample.payload();
                    debug!(frame_id = notice.frame_id, stream_id = notice.stream_id, "keyframe notice");
                    state.on_notice(notice, now);
                }
                Ok(None) => break,
                Err(e) => {
                    self.receive_failed(state, "keyframes", &e);
                    break;
                }
            }
        }
    }

    fn receive_failed(&self, state: &mut State, what: &str, e: &dyn std::fmt::Debug) {
        state.counters.receive_errors += 1;
        if state.counters.receive_errors.is_power_of_two() {
            warn!(count = state.counters.receive_errors, "{what} receive failed: {e:?}");
        }
    }

    /// Answers one job. Only a publisher that cannot be created is fatal.
    fn publish(&mut self, state: &mut State, job: &Job) -> Result<(), ProcessError> {
        if self.detections.is_none() {
            // Sized for the first answer; PowerOfTwo grows the segment if a later query set
            // is larger, instead of reserving MAX_QUERIES masks per sample up front.
            let publisher = self
                .detections_service
                .publisher_builder()
                .initial_max_slice_len(job.payload_len.max(1))
                .allocation_strategy(AllocationStrategy::PowerOfTwo)
                .max_loaned_samples(1)
                .create()
                .map_err(port_err("detections publisher"))?;
            info!(bytes_per_answer = job.payload_len, "detections publisher created");
            self.detections = Some(publisher);
        }
        let Some(publisher) = self.detections.as_ref() else { return Ok(()) };
        let mut sample = match publisher.loan_slice(job.payload_len) {
            Ok(s) => s,
            Err(e) => {
                state.counters.publish_failures += 1;
                warn!(frame_id = job.header.frame_id, "detection not loaned: {e:?}");
                return Ok(());
            }
        };
        if let Err(e) = state.fill(job, sample.payload_mut()) {
            warn!(frame_id = job.header.frame_id, "masks not generated: {e}");
            return Ok(());
        }
        *sample.user_header_mut() = DetectionHeader { stamp_ns: now_ns(), ..job.header };
        match sample.send() {
            Ok(_) => {
                state.counters.detections_published += 1;
                if let Err(e) = self.detections_ready.notify() {
                    debug!("detections/ready not notified: {e:?}");
                }
                debug!(
                    frame_id = job.header.frame_id,
                    masks = job.header.mask_count,
                    query_set_version = job.header.query_set_version,
                    "detection published"
                );
            }
            Err(e) => {
                state.counters.publish_failures += 1;
                warn!(frame_id = job.header.frame_id, "detection not sent: {e:?}");
            }
        }
        Ok(())
    }
}

/// Runs the detector until SIGINT/SIGTERM.
pub fn run(cfg: ProcessConfig) -> Result<DetectorSummary, ProcessError> {
    run_with(cfg, Shutdown::default(), |_| {})
}

/// Runs the detector until SIGINT/SIGTERM or `shutdown`; `ready` is called once every port
/// is open (tests publish after it).
pub fn run_with(
    cfg: ProcessConfig,
    shutdown: Shutdown,
    ready: impl FnOnce(&ServiceNames),
) -> Result<DetectorSummary, ProcessError> {
    let names = ServiceNames::new(&cfg.service_prefix)?;
    let mut state = State::new(cfg.clone())?;
    let mut builder = NodeBuilder::new().signal_handling_mode(SignalHandlingMode::HandleTerminationRequests);
    if let Ok(name) = NodeName::new(NODE_NAME) {
        builder = builder.name(&name);
    }
    let node = builder.create::<Ipc>().map_err(ProcessError::Node)?;
    // iceoryx2 captures SIGINT/SIGTERM lazily, on the first check: check now, so a signal during
    // start-up is seen rather than killing the process mid-setup.
    let stop_early = !still_running(&node, Duration::ZERO);
    let (cleaned, failed) = ipc_types::services::cleanup_dead_nodes(&node);
    if cleaned > 0 || failed > 0 {
        info!(cleaned, failed, "cleaned up dead iceoryx2 nodes");
    }
    let (mut ports, wakeups) = open_ports(&node, &names)?;
    info!(
        prefix = names.prefix(),
        seed = cfg.masks.seed,
        downscale = cfg.masks.downscale,
        truth_ring_frames = cfg.truth_ring_frames,
        keyframe_wait_ms = cfg.keyframe_wait_ms,
        "simulated detector ready"
    );
    ready(&names);

    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
        .create::<Ipc>()
        .map_err(port_err("waitset"))?;
    let _keyframes_guard =
        waitset.attach_notification(&wakeups.keyframes_ready).map_err(port_err("waitset attach"))?;
    let _frames_guard =
        waitset.attach_notification(&wakeups.frames_ready).map_err(port_err("waitset attach"))?;
    let start = Instant::now();
    let poll = Duration::from_millis(cfg.poll_ms);
    let status_every = Duration::from_secs_f64(cfg.status_interval_s);
    let mut last_status = start;
    let stop_reason = if stop_early {
        "signal"
    } else {
        loop {
            if shutdown.requested() {
                break "shutdown";
            }
            ports.drain(&mut state);
            while let Some(job) = state.next_ready(Instant::now()) {
                ports.publish(&mut state, &job)?;
            }
            if !status_every.is_zero() && last_status.elapsed() >= status_every {
                state.status_line();
                last_status = Instant::now();
            }
            let wait = if state.pending_len() > 0 { poll } else { services::IDLE_WAKE };
            if !wakeups.wait(&waitset, wait) {
                break "signal";
            }
        }
    };
    let summary = DetectorSummary {
        stop_reason,
        elapsed_s: start.elapsed().as_secs_f64(),
        counters: state.counters.clone(),
    };
    info!(reason = stop_reason, "detector stopping");
    state.status_line();
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use std::sync::atomic::AtomicU64;
    use std::thread;

    use iceoryx2::port::subscriber::Subscriber;
    use ipc_types::{FrameLayout, LAYOUT_VERSION};

    use super::*;
    use crate::detector::state::tests::{H, W, ids, is_laptop, sure_cfg, table};
    use crate::publish::FramePublisher;
    use crate::source::{FrameTruth, WorldFromCamera};
    use crate::truth_channel::TruthPublisher;

    fn unique_prefix() -> String {
        static N: AtomicU64 = AtomicU64::new(0);
        format!(
            "vigil/test-det-{}-{}",
            std::process::id(),
            N.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
        )
    }

    fn receive_detection(sub: &Subscriber<Ipc, [u8], DetectionHeader>) -> Option<(DetectionHeader, Vec<u8>)> {
        let deadline = Instant::now() + Duration::from_secs(10);
        while Instant::now() < deadline {
            if let Some(s) = sub.receive().unwrap() {
                return Some((*s.user_header(), s.payload().to_vec()));
            }
            thread::sleep(Duration::from_millis(2));
        }
        None
    }

    #[test]
    fn protocol_in_process() {
        let prefix = unique_prefix();
        let cfg = sure_cfg(prefix.clone());
        let shutdown = Shutdown::default();
        let (tx, rx) = std::sync::mpsc::channel();
        let detector = {
            let shutdown = shutdown.clone();
            thread::spawn(move || run_with(cfg, shutdown, move |_| tx.send(()).unwrap()))
        };
        rx.recv_timeout(Duration::from_secs(10)).unwrap();

        let node =
            NodeBuilder::new().signal_handling_mode(SignalHandlingMode::Disabled).create::<Ipc>().unwrap();
        let names = ServiceNames::new(&prefix).unwrap();
        let detections =
            services::detections_service(&node, &names).unwrap().subscriber_builder().create().unwrap();
        let queries = services::queries_service(&node, &names).unwrap().publisher_builder().create().unwrap();
        let keyframes =
            services::keyframes_service(&node, &names).unwrap().publisher_builder().create().unwrap();
        let layout = FrameLayout { width_px: W, height_px: H };
        let mut frames = FramePublisher::new(&node, &names, layout, 77, 1).unwrap();
        let mut truths = TruthPublisher::new(&node, &names, layout).unwrap();

        queries.send_copy(QuerySet::new(4, &["electronics"]).unwrap()).unwrap();
        assert_eq!(truths.publish_objects(&table()).unwrap(), 1);
        let pose = WorldFromCamera::identity();
        let room = ids();
        let send_frame = |frames: &mut FramePublisher, truths: &mut TruthPublisher, frame_id: u64| {
            let mut header = FrameHeader { frame_id, stream_id: 77, run_id: 1, ..FrameHeader::default() };
            layout.apply(&mut header);
            frames.publish_raw(header, &vec![0u8; layout.payload_len()]).unwrap();
            truths.publish(frame_id, 77, &FrameTruth { object_ids: &room, world_from_camera: pose }).unwrap();
        };
        send_frame(&mut frames, &mut truths, 3);
        keyframes
            .send_copy(KeyframeNotice { frame_id: 3, stream_id: 77, run_id: 12, ..Default::default() })
            .unwrap();

        let (h, masks) = receive_detection(&detections).expect("a detection");
        assert_eq!((h.frame_id, h.stream_id, h.run_id, h.query_set_version), (3, 77, 12, 4));
        assert_eq!((h.mask_width_px, h.mask_height_px, h.mask_count), (W, H, 1));
        assert_eq!(h.layout_version, LAYOUT_VERSION);
        assert!(h.stamp_ns > 0);
        assert_eq!(h.expected_payload_len(), Some(masks.len()));
        let lit: Vec<bool> = masks.iter().map(|v| *v > 127).collect();
        assert!((0..masks.len()).all(|i| lit[i] == is_laptop(i)), "laptop pixels and only they are high");

        // A larger query set: the publisher's segment grows (PowerOfTwo); the notice arrives
        // before its frame's truth and waits for it.
        queries.send_copy(QuerySet::new(5, &["electronics", "trash", "laptops"]).unwrap()).unwrap();
        keyframes
            .send_copy(KeyframeNotice { frame_id: 4, stream_id: 77, run_id: 12, ..Default::default() })
            .unwrap();
        thread::sleep(Duration::from_millis(20));
        send_frame(&mut frames, &mut truths, 4);
        let (h, masks) = receive_detection(&detections).expect("a second detection");
        assert_eq!((h.frame_id, h.query_set_version, h.mask_count), (4, 5, 3));
        assert_eq!(masks.len(), (W * H * 3) as usize);
        let (e, rest) = masks.split_at((W * H) as usize);
        let (t, l) = rest.split_at((W * H) as usize);
        for i in 0..e.len() {
            assert_eq!(e[i] > 127, is_laptop(i));
            assert!(t[i] <= 52, "a laptop is not trash");
            assert_eq!(l[i] > 127, is_laptop(i), "'laptops' names the class");
        }

        // A keyframe whose truth never comes is counted, not answered.
        keyframes.send_copy(KeyframeNotice { frame_id: 99, stream_id: 1, ..Default::default() }).unwrap();
        thread::sleep(Duration::from_millis(300));
        shutdown.request();
        let summary = detector.join().unwrap().unwrap();
        assert_eq!(summary.stop_reason, "shutdown");
        let c = &summary.counters;
        assert_eq!((c.detections_published, c.keyframes_seen, c.keyframes_no_truth), (2, 3, 1));
        assert_eq!((c.frames_seen, c.truths_received, c.object_tables_received), (2, 2, 1));
        assert_eq!(c.query_sets_received, 2);
        assert!(summary.to_json().contains("\"detections_published\":2"));
        assert!(detections.receive().unwrap().is_none());
    }

    #[test]
    fn bad_prefix_and_config_are_typed_errors() {
        let bad = ProcessConfig { service_prefix: "a b".into(), ..ProcessConfig::default() };
        assert!(matches!(run(bad), Err(ProcessError::Names(_))));
        let bad = ProcessConfig { poll_ms: 0, ..ProcessConfig::default() };
        assert!(matches!(run_with(bad, Shutdown::default(), |_| {}), Err(ProcessError::Config(_))));
    }
}
