//! The mission: wires ingest → keyframe selection for the active run, serves control
//! requests, reports status, and owns the loop and its shutdown.
//!
//! One thread: an iceoryx2 `WaitSet` wakes on the sensor's frame-ready events and on a short
//! interval tick (control requests, status line, and a drain of the frame subscriber in case
//! a producer does not notify). Frames are processed in place in shared memory and released
//! at once, so the subscriber never holds more than one sample.
//!
//! Shutdown ladder: SIGINT/SIGTERM (iceoryx2's handler wakes the WaitSet) or
//! [`Shutdown::request`] → stop taking frames → log the final status → drop the ports (their
//! shared memory is released) → return. Nothing here blocks for long, so it completes well
//! within 2 s.
//!
//! The state and the frame path (ingest, keyframes, detections into fusion) live here; the rest
//! of the state's work is split by concern: `requests` (control), `assess` (the change filter,
//! verdicts, VLM answers), `relocalise` (registration), `status`, `recording` (the run log's
//! hooks), `workers` (the stage workers' outcomes, collected as one event), `ports` (bytes in
//! and out of iceoryx2) and `main_loop` (the WaitSet and shutdown). Every time the state reads
//! comes from the [`Clock`] it is given: the system's in the agent, a manual one in the tests.

use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::server::Server;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use ipc_types::control::{decode, encode};
use ipc_types::geometry::WorldFromCamera;
use ipc_types::services::{self, FRAMES_SUBSCRIBER_BUFFER, Ipc, ServiceError};
use ipc_types::{
    AgentStatus, ControlError, ControlRequest, ControlResponse, CounterEntry, DetectionHeader, FrameHeader,
    KeyframeNotice, QuerySet, QueueFill, ServiceNames,
};
use tracing::{debug, error, info, warn};

use crate::archive::{ARCHIVE_VERSION, ArchiveWriter, RunManifest, list_runs};
use crate::change::camera::RunFrame;
use crate::change::worker::{Batch, ChangeWorker, ClusterJob};
use crate::clock::Clock;
use crate::config::AgentConfig;
use crate::control::{RunRegistry, next_query_set};
use crate::doorbell::Doorbell;
use crate::fusion::FusionStage;
use crate::ingest::{RejectReason, Sequence, StreamTracker, ValidFrame, payload_crc, validate_frame};
use crate::keyframe::{Decision, KeyframeGeometry, KeyframeSelector, SharedKeyframe};
use crate::ratelog::RateLimiter;
use crate::record::{self, DetectionOutcome, DetectionRecord, KeyframeRecord, RecordItem, Recorder};
use crate::registration::online::{OnlineRegistration, WorkerResults};
use crate::status::{Counters, Extra, snapshot, status_line};
use crate::verdicts::{VerdictTable, change_event};

mod assess;
mod event;
mod latency;
mod main_loop;
mod ports;
mod recording;
mod relocalise;
mod requests;
mod status;
mod workers;

use event::{Effects, Event};
pub use main_loop::run;
use ports::{cleanup_dead_nodes, open_ports};
use recording::start_recorder;
use workers::Outcomes;

/// Verdicts remembered (all runs together).
const MAX_VERDICTS: usize = 20_000;
/// Batches kept for the change worker while its queue is full.
const MAX_PENDING_BATCHES: usize = 4;

/// What the vocabulary training of a stopped baseline ends with: the saved file and the
/// keyframes used, why none was saved, or the thread's panic.
type VocabularyOutcome = std::thread::Result<Result<(std::path::PathBuf, usize), String>>;

/// The vocabulary training thread of a stopped baseline, and where its result comes.
struct VocabularyJob {
    thread: std::thread::JoinHandle<()>,
    done: std::sync::mpsc::Receiver<Result<(std::path::PathBuf, usize), String>>,
}

/// Finished runs remembered in memory.
const RUN_HISTORY: usize = 64;
/// Refused detections, none fused, after which a run is said to detect nothing.
const DETECTIONS_REFUSED_ALERT: u64 = 8;

/// Errors that stop the mission from starting or running.
#[derive(Debug, thiserror::Error)]
pub enum MissionError {
    /// Bad service prefix.
    #[error(transparent)]
    Name(#[from] ipc_types::ServiceNameError),
    /// A service could not be opened or created.
    #[error(transparent)]
    Service(#[from] ServiceError),
    /// An iceoryx2 port, node or waitset could not be created.
    #[error("iceoryx2 {what}: {detail}")]
    Iceoryx {
        /// Which object.
        what: &'static str,
        /// The iceoryx2 error.
        detail: String,
    },
    /// The HTTP API is misconfigured (e.g. a public address without a token).
    #[error("HTTP API: {0}")]
    Api(#[from] crate::api::ApiError),
}

fn iox<E: std::fmt::Debug>(what: &'static str) -> impl FnOnce(E) -> MissionError {
    move |e| MissionError::Iceoryx { what, detail: format!("{e:?}") }
}

/// A handle to stop [`run`] from another thread (tests, embedding). Signals work without it.
pub use ipc_types::services::Shutdown;

/// Why the mission loop ended, and the final status.
#[derive(Debug)]
pub struct MissionSummary {
    /// What ended it.
    pub reason: &'static str,
    /// Counters at the end.
    pub status: AgentStatus,
}

/// The state the loop mutates: stages and counters, no ports.
struct State {
    cfg: AgentConfig,
    names: ServiceNames,
    counters: Counters,
    tracker: StreamTracker,
    selector: KeyframeSelector,
    reject_log: RateLimiter<RejectReason>,
    runs: RunRegistry,
    queries: QuerySet,
    fusion: FusionStage,
    last_status_line: Instant,
    /// The active run's keyframe archive.
    archive: Option<ArchiveWriter>,
    /// Counters of the last archive writer (kept after the run stops, for status).
    archive_counters: Option<std::sync::Arc<crate::archive::ArchiveCounters>>,
    /// The change filter's worker thread (None if it could not start: clusters stay candidates).
    worker: Option<ChangeWorker>,
    verdicts: VerdictTable,
    /// Batches the worker's full queue refused, retried each tick (bounded).
    pending_batches: std::collections::VecDeque<Batch>,
    /// Batches dropped because `pending_batches` was full (their clusters are re-sent later).
    batches_dropped: u64,
    last_assessment: Instant,
    /// Change events waiting to be published.
    events_out: Vec<ipc_types::ChangeEvent>,
    events_published: u64,
    events_failed: u64,
    /// Per-stage latency of this thread (bounded windows).
    latency: latency::StageLatency,
    /// The VLM schedule, when a VLM is configured.
    vlm: Option<crate::vlm::Scheduler>,
    vlm_refused: u64,
    /// VLM answers whose cluster the verdict table no longer holds.
    vlm_orphaned: u64,
    /// Clusters pushed out of the VLM queue and decided by the local scorer instead.
    vlm_evicted_local: u64,
    /// Clusters the VLM answered none of the views of, decided by the local scorer.
    vlm_unanswered_local: u64,
    /// Clusters decided from a reloaded VLM job after a restart.
    vlm_late: u64,
    /// Of those, lines not written to the run's late-verdicts file (full, I/O error).
    vlm_late_not_written: u64,
    /// Run log (MCAP); see the recording hooks at the end of this file.
    recorder: Recorder,
    /// A stopped patrol's log is still open for the verdicts its stop produces.
    post_run_log_open: bool,
    last_record_status: Instant,
    last_record_points: Instant,
    record_points_turn: usize,
    /// Registration of the active (or last) unregistered run (see `registration::online`).
    registration: Option<OnlineRegistration>,
    /// Vocabulary training of the last stopped baseline (one at a time).
    vocabulary_job: Option<VocabularyJob>,
    /// Vocabularies saved / failed / not trained because one was still training.
    vocabularies: [u64; 3],
    /// Alignments saved with / not saved with an unregistered patrol's archive.
    registrations_archived: [u64; 2],
    /// Query sets that could not be saved with the archive.
    queries_save_failed: u64,
    /// Times the allocator's free memory was handed back to the kernel (a run's maps dropped,
    /// a run's log finished), and the microseconds that took in total.
    heap_trims: [u64; 2],
    /// Detections of the active run: fused, refused.
    detections_run: [u64; 2],
    /// The last refusal of the active run: why, and the query set version it carried.
    detection_last_refusal: Option<(crate::fusion::JoinReject, u64)>,
    /// Said while the active or last patrol's baseline is only partly archived.
    baseline_warning: Option<String>,
    /// The alignment last written to the run log (`world → odom`).
    alignment_recorded: Option<WorldFromCamera>,
    /// When the active run started, and when it last received a frame (a silent sensor).
    run_started_at: Instant,
    last_frame_at: Option<Instant>,
    /// Rung by the stage workers when they hand something over (see [`Outcomes`]).
    doorbell: Doorbell,
    /// Where every time the mission reads comes from (the system's, or a test's).
    clock: Clock,
}

impl State {
    fn new(cfg: AgentConfig, names: ServiceNames, clock: Clock) -> Self {
        let now_ms = clock.wall_ms().max(1);
        // Run ids start from the wall clock but never at or below a run on disk: a clock that
        // stepped back (an RTC wrong at boot, then corrected) must not hand a new run the
        // name, folder and log of an old one, nor rank a new baseline below an old one.
        let on_disk = crate::archive::highest_run_id(&cfg.archive.data_dir)
            .max(crate::record::file::highest_run_id(std::path::Path::new(&cfg.record.dir)));
        if on_disk >= now_ms {
            warn!(
                highest_run_id = on_disk,
                clock_ms = now_ms,
                "the wall clock is behind runs on disk (stepped back?): new run ids continue above them"
            );
        }
        let mut runs = RunRegistry::new(RUN_HISTORY, now_ms.max(on_disk.saturating_add(1)));
        // Baselines on disk survive restarts: the registry learns them back (newest last).
        let found = list_runs(&cfg.archive.data_dir);
        let mut baselines: Vec<_> =
            found.into_iter().filter(|m| m.kind == ipc_types::RunKind::Baseline && m.keyframes > 0).collect();
        // A baseline interrupted by a crash (never stopped: not cleared as the operator
        // recorded it) ranks below every stopped one; a patrol uses it only when it is the
        // site's only baseline, and then says so (`baseline_note`).
        // By run id, not start time: ids only grow, the wall clock can step back.
        baselines.sort_by_key(|m| (m.stopped_ms.is_some(), m.run_id));
        for m in baselines.iter().filter(|m| m.stopped_ms.is_none()) {
            warn!(run = %m.name, keyframes = m.keyframes, "baseline interrupted (the agent stopped before the run): a stopped baseline of its site is preferred");
        }
        for m in baselines.iter().skip(baselines.len().saturating_sub(RUN_HISTORY)) {
            runs.remember(ipc_types::RunStatus {
                run_id: m.run_id,
                name: m.name.clone(),
                site: m.site.clone(),
                kind: m.kind,
                baseline: None,
                active: false,
                keyframes: m.keyframes,
            });
        }
        if !baselines.is_empty() {
            info!(baselines = baselines.len(), data_dir = %cfg.archive.data_dir.display(), "baselines found in the archive");
        }
        let doorbell = Doorbell::default();
        let worker = match ChangeWorker::start(cfg.change.clone(), cfg.archive.cache_bytes, doorbell.clone())
        {
            Ok(w) => Some(w),
            Err(e) => {
                error!("change filter worker not started (clusters stay candidates): {e}");
                None
            }
        };
        let vlm = if cfg.vlm.provider == crate::vlm::Provider::None {
            None
        } else {
            let mut v = cfg.vlm.clone();
            if v.persist_dir.is_none() {
                v.persist_dir = Some(cfg.archive.data_dir.join("vlm-pending"));
            }
            match crate::vlm::Scheduler::with_doorbell(&v, doorbell.clone()) {
                Ok(s) => {
                    info!(url = %v.url, model = %v.model, mode = ?v.mode, "VLM schedule started");
                    Some(s)
                }
                Err(e) => {
                    error!("VLM not available, the local scorer decides: {e}");
                    None
                }
            }
        };
        // The query set of the agent that ran before (the detector still holds it).
        let queries = match crate::archive::load_queries(&cfg.archive.data_dir) {
            Ok(Some(set)) => {
                info!(version = set.version, queries = ?set.to_vec(), "query set restored from the archive");
                set
            }
            Ok(None) => QuerySet::default(),
            Err(e) => {
                error!("saved query set unreadable, none active until one is set: {e}");
                QuerySet::default()
            }
        };
        let mut fusion = FusionStage::new(cfg.fusion.clone());
        if !queries.is_empty() {
            fusion.set_queries(&queries);
        }
        Self {
            vlm,
            vlm_refused: 0,
            vlm_evicted_local: 0,
            vlm_unanswered_local: 0,
            vlm_late: 0,
            vlm_late_not_written: 0,
            queries_save_failed: 0,
            heap_trims: [0; 2],
            detections_run: [0; 2],
            detection_last_refusal: None,
            baseline_warning: None,
            alignment_recorded: None,
            run_started_at: clock.now(),
            last_frame_at: None,
            vlm_orphaned: 0,
            archive: None,
            archive_counters: None,
            worker,
            verdicts: VerdictTable::new(MAX_VERDICTS),
            pending_batches: std::collections::VecDeque::new(),
            batches_dropped: 0,
            last_assessment: clock.now(),
            events_out: Vec::new(),
            events_published: 0,
            events_failed: 0,
            latency: latency::StageLatency::default(),
            post_run_log_open: false,
            tracker: StreamTracker::new(cfg.ingest.max_tracked_streams),
            selector: KeyframeSelector::new(cfg.keyframes.clone()),
            reject_log: RateLimiter::new(Duration::from_secs_f64(cfg.ingest.reject_log_interval_s)),
            runs,
            queries,
            fusion,
            counters: Counters::default(),
            last_status_line: clock.now(),
            recorder: start_recorder(&cfg),
            last_record_status: clock.now(),
            last_record_points: clock.now(),
            record_points_turn: 0,
            registration: None,
            vocabulary_job: None,
            vocabularies: [0; 3],
            registrations_archived: [0; 2],
            doorbell,
            clock,
            cfg,
            names,
        }
    }

    fn reject(&mut self, reason: RejectReason, header: &FrameHeader) {
        self.counters.reject(reason);
        if reason != RejectReason::StaleFrameId {
            // It arrived: the stream's next gap must not count it as lost too.
            self.tracker.note_rejected(header.stream_id);
        }
        if let Some(suppressed) = self.reject_log.check(reason, self.clock.now()) {
            warn!(
                reason = reason.name(),
                stream_id = header.stream_id,
                frame_id = header.frame_id,
                suppressed_since_last = suppressed,
                "rejected frame: {reason}"
            );
        }
    }

    /// Validates one frame and offers it to keyframe selection. Returns the notice to publish
    /// when it became a keyframe.
    fn on_frame(&mut self, header: &FrameHeader, payload: &[u8]) -> Option<KeyframeNotice> {
        self.counters.frames_received += 1;
        self.last_frame_at = Some(self.clock.now());
        let frame = match validate_frame(header, payload, &self.cfg.ingest) {
            Ok(f) => f,
            Err(reason) => {
                self.reject(reason, header);
                return None;
            }
        };
        match self.tracker.observe(frame.stream_id, frame.frame_id) {
            Sequence::Stale => {
                self.reject(RejectReason::StaleFrameId, header);
                return None;
            }
            Sequence::InOrder { lost, new_stream } => {
                if new_stream {
                    info!(stream_id = frame.stream_id, first_frame_id = frame.frame_id, "new sensor stream");
                }
                if lost > 0 {
                    debug!(stream_id = frame.stream_id, lost, "frames lost before frame {}", frame.frame_id);
                }
            }
        }
        self.counters.frames_accepted += 1;
        self.counters.last_frame = Some((frame.stream_id, frame.frame_id));
        if self.runs.active().is_none() {
            // Between runs: no keyframe, no detection, no archive, no map. The stopped run's
            // clusters and verdicts stay exactly as the run left them.
            self.counters.frames_outside_run += 1;
            if self.counters.frames_outside_run.is_power_of_two() {
                debug!(count = self.counters.frames_outside_run, "frames while no run is active: not used");
            }
            return None;
        }
        self.select(header, &frame, payload)
    }

    /// Keyframe selection; a keyframe is copied out of the sample once, into the
    /// [`SharedKeyframe`] that registration, the archive, fusion and the recorder share.
    fn select(&mut self, header: &FrameHeader, frame: &ValidFrame, payload: &[u8]) -> Option<KeyframeNotice> {
        match self.selector.offer(&frame.world_from_camera) {
            Decision::Redundant => None,
            Decision::RefusedAtBound => {
                if self.selector.refused_at_bound == 1 || self.selector.refused_at_bound.is_power_of_two() {
                    warn!(
                        bound = self.selector.capacity(),
                        refused = self.selector.refused_at_bound,
                        "keyframe bound of the run reached; new keyframes refused"
                    );
                }
                None
            }
            Decision::Keyframe(index) => {
                self.counters.keyframes += 1;
                let run_id = match self.runs.active_mut() {
                    Some(run) => {
                        run.keyframes += 1;
                        run.run_id
                    }
                    None => 0,
                };
                // Verified already when the producer stamped a CRC; otherwise compute it now so
                // consumers of the notice can check what they read.
                let crc = if self.cfg.ingest.verify_checksum && frame.payload_crc32 != 0 {
                    frame.payload_crc32
                } else {
                    payload_crc(frame, payload)
                };
                debug!(frame_id = frame.frame_id, index, "keyframe");
                let used = !self.queries.is_empty() || self.archive.is_some();
                let recording = self.recorder.recording();
                if used || recording {
                    // The frame's sample is released right after this call; the keyframe's
                    // pixels wait for its detection in the join (bounded), the archive encodes
                    // them on its thread (bounded queue), the recorder writes them (bounded
                    // queue): all of them hold this one copy.
                    let keyframe = SharedKeyframe::new(KeyframeGeometry::from_frame(frame, payload, index));
                    if used {
                        if let Some(r) = &mut self.registration {
                            r.offer(frame.world_from_camera, &keyframe);
                        }
                        if let Some(archive) = &self.archive {
                            archive.offer(
                                SharedKeyframe::clone(&keyframe),
                                frame.stream_id,
                                frame.frame_id,
                                frame.stamp_ns,
                            );
                        }
                        if !self.queries.is_empty() {
                            let k = SharedKeyframe::clone(&keyframe);
                            self.fusion.on_keyframe(frame.stream_id, frame.frame_id, k, self.clock.now());
                        }
                    }
                    if recording {
                        self.record_keyframe(header, frame, keyframe);
                    }
                }
                Some(KeyframeNotice {
                    payload_crc32: crc,
                    frame_id: frame.frame_id,
                    stream_id: frame.stream_id,
                    run_id,
                    stamp_ns: frame.stamp_ns,
                    keyframe_index: index,
                    world_from_camera_translation_m: frame.world_from_camera.translation_m(),
                    world_from_camera_quat_xyzw: frame.world_from_camera.quat_xyzw(),
                    ..KeyframeNotice::default()
                })
            }
        }
    }

    /// Counts one detection of the active run and says it loudly when none is usable.
    fn note_detection(
        &mut self,
        header: &DetectionHeader,
        result: &Result<usize, crate::fusion::JoinReject>,
    ) {
        if self.runs.active().is_none() {
            return;
        }
        match result {
            Ok(_) => self.detections_run[0] += 1,
            Err(r) => {
                self.detections_run[1] += 1;
                self.detection_last_refusal = Some((*r, header.query_set_version));
                let [fused, refused] = self.detections_run;
                if fused == 0 && refused >= DETECTIONS_REFUSED_ALERT && refused.is_power_of_two() {
                    warn!(
                        refused,
                        reason = r.name(),
                        detector_query_version = header.query_set_version,
                        agent_query_version = self.queries.version,
                        "every detection of this run was refused: the run detects nothing"
                    );
                }
            }
        }
    }

    /// One detection: joined with its keyframe and fused; for an unregistered run the pose
    /// is put into the baseline's frame first, or the pair is held until the run is aligned.
    fn fuse_detection(
        &mut self,
        header: &DetectionHeader,
        payload: &[u8],
        now: Instant,
    ) -> Result<usize, crate::fusion::JoinReject> {
        let Some(r) = &mut self.registration else {
            return self.fusion.on_detection(header, payload, &self.queries, now);
        };
        let mut joined = self.fusion.join_detection(header, payload, &self.queries, now)?;
        match r.apply(&joined.world_from_camera) {
            Some(p) => {
                joined.world_from_camera = p;
                Ok(self.fusion.fuse_joined(&joined, header, payload))
            }
            None => {
                r.hold(joined, *header, payload);
                Ok(0)
            }
        }
    }
}

#[cfg(test)]
mod tests;
