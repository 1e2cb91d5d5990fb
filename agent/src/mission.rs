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

use std::sync::atomic::Ordering;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use iceoryx2::port::listener::Listener;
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
use crate::config::AgentConfig;
use crate::control::{RunRegistry, next_query_set};
use crate::fusion::{FusionStage, KeyframeGeometry};
use crate::ingest::{RejectReason, Sequence, StreamTracker, ValidFrame, payload_crc, validate_frame};
use crate::keyframe::{Decision, KeyframeSelector};
use crate::ratelog::RateLimiter;
use crate::record::{self, DetectionOutcome, DetectionRecord, KeyframeRecord, RecordItem, Recorder};
use crate::registration::online::OnlineRegistration;
use crate::status::{Counters, Extra, snapshot, status_line};
use crate::verdicts::{VerdictTable, change_event};

/// Verdicts remembered (all runs together).
const MAX_VERDICTS: usize = 20_000;
/// Batches kept for the change worker while its queue is full.
const MAX_PENDING_BATCHES: usize = 4;

/// The vocabulary training thread of a stopped baseline: the saved file and keyframes used.
type VocabularyJob = std::thread::JoinHandle<Result<(std::path::PathBuf, usize), String>>;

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
}

impl State {
    fn new(cfg: AgentConfig, names: ServiceNames) -> Self {
        let now_ms = SystemTime::now().duration_since(UNIX_EPOCH).map_or(1, |d| d.as_millis() as u64);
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
        let worker = match ChangeWorker::start(cfg.change.clone(), cfg.archive.cache_bytes) {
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
            match crate::vlm::Scheduler::new(&v) {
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
            detections_run: [0; 2],
            detection_last_refusal: None,
            baseline_warning: None,
            alignment_recorded: None,
            run_started_at: Instant::now(),
            last_frame_at: None,
            vlm_orphaned: 0,
            archive: None,
            archive_counters: None,
            worker,
            verdicts: VerdictTable::new(MAX_VERDICTS),
            pending_batches: std::collections::VecDeque::new(),
            batches_dropped: 0,
            last_assessment: Instant::now(),
            events_out: Vec::new(),
            events_published: 0,
            events_failed: 0,
            post_run_log_open: false,
            tracker: StreamTracker::new(cfg.ingest.max_tracked_streams),
            selector: KeyframeSelector::new(cfg.keyframes.clone()),
            reject_log: RateLimiter::new(Duration::from_secs_f64(cfg.ingest.reject_log_interval_s)),
            runs,
            queries,
            fusion,
            counters: Counters::default(),
            last_status_line: Instant::now(),
            recorder: start_recorder(&cfg),
            last_record_status: Instant::now(),
            last_record_points: Instant::now(),
            record_points_turn: 0,
            registration: None,
            vocabulary_job: None,
            vocabularies: [0; 3],
            registrations_archived: [0; 2],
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
        if let Some(suppressed) = self.reject_log.check(reason, Instant::now()) {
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
        self.last_frame_at = Some(Instant::now());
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
        let notice = self.select(&frame, payload);
        if let Some(n) = &notice {
            self.record_keyframe(header, &frame, payload, n.keyframe_index);
        }
        notice
    }

    fn select(&mut self, frame: &ValidFrame, payload: &[u8]) -> Option<KeyframeNotice> {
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
                if !self.queries.is_empty() || self.archive.is_some() {
                    // The frame's sample is released right after this call; the keyframe's
                    // depth waits for its detection as a copy (bounded by the join), and the
                    // archive encodes its own copy on its thread (bounded queue).
                    let depth = payload[frame.depth.clone()]
                        .chunks_exact(2)
                        .map(|b| u16::from_le_bytes([b[0], b[1]]))
                        .collect();
                    let geometry = KeyframeGeometry {
                        keyframe_index: u32::try_from(index).unwrap_or(u32::MAX),
                        width_px: frame.width_px,
                        height_px: frame.height_px,
                        intrinsics: frame.intrinsics,
                        world_from_camera: frame.world_from_camera,
                        depth_m_per_unit: frame.depth_m_per_unit,
                        depth,
                        color: payload[frame.color.clone()].to_vec(),
                    };
                    if let Some(r) = &mut self.registration {
                        r.offer(frame.world_from_camera, &geometry);
                    }
                    if let Some(archive) = &self.archive {
                        archive.offer(
                            std::sync::Arc::new(geometry.clone()),
                            frame.stream_id,
                            frame.frame_id,
                            frame.stamp_ns,
                        );
                    }
                    if !self.queries.is_empty() {
                        self.fusion.on_keyframe(frame.stream_id, frame.frame_id, geometry, Instant::now());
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

    fn status(&self) -> AgentStatus {
        let bounded = vec![
            QueueFill {
                name: "keyframe_index".into(),
                len: self.selector.len(),
                capacity: self.selector.capacity() as u64,
                dropped: self.selector.refused_at_bound,
            },
            QueueFill {
                name: "tracked_streams".into(),
                len: self.tracker.len() as u64,
                capacity: self.tracker.capacity() as u64,
                dropped: self.tracker.evicted,
            },
            QueueFill {
                name: "run_history".into(),
                len: self.runs.history_len() as u64,
                capacity: self.runs.capacity() as u64,
                dropped: self.runs.evicted,
            },
        ];
        let (join_len, join_cap) = self.fusion.join_fill();
        let mut bounded = bounded;
        bounded.push(QueueFill {
            name: "join_pending_keyframes".into(),
            len: join_len as u64,
            capacity: join_cap as u64,
            dropped: self
                .fusion
                .counters()
                .iter()
                .filter(|c| c.name == "join_evicted")
                .map(|c| c.count)
                .sum(),
        });
        let (store_len, store_cap, store_evicted) = self.fusion.store_fill();
        bounded.push(QueueFill {
            name: "view_keyframe_store".into(),
            len: store_len as u64,
            capacity: store_cap as u64,
            dropped: store_evicted,
        });
        if let Some(w) = &self.archive {
            let (len, cap) = w.fill();
            let c = w.counters();
            bounded.push(QueueFill {
                name: "archive_queue".into(),
                len,
                capacity: cap as u64,
                dropped: c.dropped_queue_full.load(Ordering::Relaxed),
            });
        }
        if let Some(c) = &self.archive_counters {
            bounded.push(QueueFill {
                name: "archive_disk_bytes".into(),
                len: c.bytes_used.load(Ordering::Relaxed),
                capacity: self.cfg.archive.max_bytes,
                dropped: c.refused_disk_budget.load(Ordering::Relaxed),
            });
        }
        if let Some(w) = &self.worker {
            let (len, cap) = w.fill();
            bounded.push(QueueFill {
                name: "change_queue_batches".into(),
                len: len + self.pending_batches.len() as u64,
                capacity: (cap + MAX_PENDING_BATCHES) as u64,
                dropped: self.batches_dropped,
            });
            bounded.push(QueueFill {
                name: "change_image_cache_bytes".into(),
                len: w.counters().cache_bytes.load(Ordering::Relaxed),
                capacity: self.cfg.archive.cache_bytes,
                dropped: 0,
            });
        }
        if let Some(vlm) = &self.vlm {
            let st = vlm.stats();
            bounded.push(QueueFill {
                name: "vlm_queue".into(),
                len: st.queue_depth as u64,
                capacity: st.queue_capacity as u64,
                dropped: st.evicted + st.refused + self.vlm_refused,
            });
        }
        bounded.push(QueueFill {
            name: "verdicts".into(),
            len: self.verdicts.len() as u64,
            capacity: self.verdicts.capacity() as u64,
            dropped: self.verdicts.evicted,
        });
        let run_id = self.runs.current_or_last().map_or(0, |r| r.run_id);
        let (mut clusters, clusters_total) = self.fusion.cluster_status(run_id);
        clusters.iter_mut().for_each(|c| self.verdicts.annotate(c));
        let mut counters = self.fusion.counters();
        counters.push(CounterEntry {
            name: "keyframe_notice_publish_failures".into(),
            count: self.counters.notice_publish_failures,
        });
        counters
            .push(CounterEntry { name: "frame_receive_errors".into(), count: self.counters.receive_errors });
        counters.push(CounterEntry {
            name: "frames_outside_run".into(),
            count: self.counters.frames_outside_run,
        });
        if let Some(c) = &self.archive_counters {
            for (name, v) in [
                ("archive_keyframes_written", &c.written),
                ("archive_dropped_queue_full", &c.dropped_queue_full),
                ("archive_refused_disk_budget", &c.refused_disk_budget),
                ("archive_write_errors", &c.write_errors),
                ("archive_runs_deleted", &c.runs_deleted),
            ] {
                counters.push(CounterEntry { name: name.into(), count: v.load(Ordering::Relaxed) });
            }
        }
        if let Some(w) = &self.worker {
            let c = w.counters();
            for (name, v) in [
                ("change_clusters_assessed", &c.assessed),
                ("change_clusters_failed", &c.failed),
                ("change_evidence_written", &c.evidence_written),
                ("change_evidence_skipped", &c.evidence_skipped),
                ("change_images_unreadable", &c.images_unreadable),
            ] {
                counters.push(CounterEntry { name: name.into(), count: v.load(Ordering::Relaxed) });
            }
        }
        if let Some(vlm) = &self.vlm {
            let st = vlm.stats();
            for (name, v) in [
                ("vlm_sent", st.sent),
                ("vlm_answered", st.answered),
                ("vlm_unparseable", st.unparseable),
                ("vlm_failed", st.failed),
                ("vlm_retries", st.retries),
                ("vlm_server_reachable", u64::from(st.server_reachable)),
                ("vlm_median_latency_ms", st.median_latency_ms.unwrap_or(0)),
                ("vlm_in_flight", st.in_flight as u64),
                ("vlm_jobs_replaced", st.replaced),
                ("vlm_answers_superseded", st.superseded_answers),
                ("vlm_answers_orphaned", self.vlm_orphaned),
                ("vlm_refused_decided_locally", self.vlm_refused),
                ("vlm_evicted_decided_locally", self.vlm_evicted_local),
                ("vlm_unanswered_decided_locally", self.vlm_unanswered_local),
                ("vlm_verdicts_after_restart", self.vlm_late),
                ("vlm_late_verdicts_not_written", self.vlm_late_not_written),
            ] {
                counters.push(CounterEntry { name: name.into(), count: v });
            }
        }
        counters.push(CounterEntry { name: "queries_save_failed".into(), count: self.queries_save_failed });
        counters.push(CounterEntry { name: "run_detections_fused".into(), count: self.detections_run[0] });
        counters.push(CounterEntry { name: "run_detections_refused".into(), count: self.detections_run[1] });
        counters.push(CounterEntry { name: "change_events_published".into(), count: self.events_published });
        counters.push(CounterEntry { name: "change_events_failed".into(), count: self.events_failed });
        let (record_fill, record_counters) = self.recorder.fill();
        bounded.push(record_fill);
        counters.extend(record_counters);
        self.registration_status(&mut bounded, &mut counters);
        let mut status = snapshot(
            &self.counters,
            Extra {
                service_prefix: self.names.prefix().to_owned(),
                frames_lost: self.tracker.lost,
                streams_seen: self.tracker.streams_seen,
                queries: (self.queries.version, self.queries.to_vec()),
                run: self.runs.current_or_last().cloned(),
                bounded,
                counters,
                fusion: self.fusion.query_fill(),
                clusters,
                clusters_total,
                warnings: self.warnings(),
            },
        );
        status.registration = self.registration.as_ref().map(OnlineRegistration::report);
        status
    }

    /// What the operator must know now (status, status line, CLI).
    fn warnings(&self) -> Vec<String> {
        let mut w = Vec::new();
        let [fused, refused] = self.detections_run;
        if let Some(run) = self.runs.current_or_last()
            && fused == 0
            && refused >= DETECTIONS_REFUSED_ALERT
        {
            let why = match self.detection_last_refusal {
                Some((crate::fusion::JoinReject::QueryVersion, v)) => format!(
                    ": the detector answers query set v{v}, the agent's is v{} (set the queries again)",
                    self.queries.version
                ),
                Some((r, _)) => format!(": {}", r.name()),
                None => String::new(),
            };
            w.push(format!("run {}: every detection refused ({refused} of {refused}){why}", run.name));
        }
        if let Some(note) = &self.baseline_warning {
            w.push(note.clone());
        }
        let silent_after = self.cfg.ingest.sensor_silent_after_s;
        if let Some(run) = self.runs.active()
            && silent_after > 0.0
        {
            // Since the last frame, or since the start when none came in this run.
            let since = match self.last_frame_at {
                Some(t) if t > self.run_started_at => t,
                _ => self.run_started_at,
            };
            let silent = since.elapsed().as_secs_f64();
            if silent >= silent_after {
                let last = self.last_frame_at.filter(|t| *t > self.run_started_at).map_or_else(
                    || " since the run started".to_owned(),
                    |_| format!(" (last: frame {:?})", self.counters.last_frame.map_or(0, |f| f.1)),
                );
                w.push(format!(
                    "run {}: no frame from the sensor for {silent:.0} s{last}: is it frozen, dead or unplugged?",
                    run.name
                ));
            }
        }
        if let Some(run) = self.runs.active()
            && let Some(c) = &self.archive_counters
        {
            let failed = c.write_errors.load(Ordering::Relaxed);
            if failed > 0 {
                w.push(format!(
                    "run {}: {failed} keyframes not archived: the disk refused the writes (full?)",
                    run.name
                ));
            }
        }
        let rec = self.recorder.stats();
        if let Some(paused) = rec.paused_s {
            w.push(format!(
                "recording paused for {paused:.0} s: the disk refused a write (full?); {} items held (images dropped first), resumes when there is room",
                rec.queue_len
            ));
        }
        w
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

    /// Handles one control request. Returns the response and, for a query change, the new set
    /// to publish.
    fn on_control(&mut self, request: ControlRequest) -> (ControlResponse, Option<QuerySet>) {
        let fail = |e: ControlError| (ControlResponse::Error(e), None);
        match request {
            ControlRequest::GetStatus => (ControlResponse::Status(Box::new(self.status())), None),
            ControlRequest::StartRun { kind: ipc_types::RunKind::Baseline, unregistered: true, .. } => {
                fail(ControlError::BadRequest(
                    "a baseline defines its site's frame: only a patrol can be unregistered".into(),
                ))
            }
            ControlRequest::StartRun { kind, site, baseline, unregistered } => {
                // A start that fails changes nothing: the last run stays the last one, with its
                // clusters, verdicts, evidence and registration.
                let run = match self.runs.start(kind, &site, baseline) {
                    Ok(run) => run,
                    Err(e) => return fail(e),
                };
                let registration = match self.new_registration(&run, unregistered) {
                    Ok(r) => r,
                    Err(e) => {
                        self.runs.abort();
                        warn!(run = %run.name, "run not started: {e}");
                        return fail(e);
                    }
                };
                if let Err(e) = self.start_archive(&run) {
                    // Without its archive a baseline is useless and a patrol cannot be
                    // compared: refuse the run.
                    self.runs.abort();
                    error!(run = %run.name, "run not started: {e}");
                    return fail(if e.is_storage_full() {
                        ControlError::InsufficientStorage(format!("run archive: {e}"))
                    } else {
                        ControlError::Internal(format!("run archive: {e}"))
                    });
                }
                self.registration = registration;
                self.alignment_recorded = None;
                self.detections_run = [0; 2];
                self.detection_last_refusal = None;
                self.run_started_at = Instant::now();
                self.baseline_warning = run.baseline.as_ref().and_then(|b| self.baseline_note(&run.site, b));
                if let Some(w) = &self.baseline_warning {
                    warn!(run = %run.name, "{w}");
                }
                // Keyframes and maps are per run: the new run keeps its own views.
                self.selector = KeyframeSelector::new(self.cfg.keyframes.clone());
                self.fusion.reset();
                info!(run = %run.name, run_id = run.run_id, ?kind, baseline = ?run.baseline, unregistered, "run started");
                self.post_run_log_open = false;
                self.recorder.start_run(self.run_info(&run));
                (ControlResponse::Ok { message: format!("started {}", run.name), run: Some(run) }, None)
            }
            ControlRequest::StopRun => match self.runs.stop() {
                Ok(run) => {
                    self.selector = KeyframeSelector::new(self.cfg.keyframes.clone());
                    let late = self.fusion.end_run();
                    if late > 0 {
                        debug!(run = %run.name, keyframes = late, "keyframes without their detection at the stop: dropped");
                    }
                    // The archive writes what is queued (bounded) before the change filter reads it.
                    let archived = self.archive.take().and_then(|w| w.finish(now_ms()));
                    let mut message = format!("stopped {}", run.name);
                    if let Some(m) = &archived {
                        message.push_str(&format!(
                            "; {} keyframes archived, {} lost",
                            m.keyframes, m.keyframes_lost
                        ));
                    }
                    message.push_str(&self.stop_registration(&run, archived.as_ref()));
                    if run.kind == ipc_types::RunKind::Patrol {
                        let n = self.queue_assessment(&run, true);
                        message.push_str(&format!("; {n} clusters queued for the change filter"));
                    }
                    info!(run = %run.name, keyframes = run.keyframes, "run stopped: {message}");
                    self.record_snapshot();
                    self.recorder.stop_run();
                    // A patrol's log stays open until its verdicts are in (change_tick); a
                    // baseline has nothing more to record.
                    if run.kind == ipc_types::RunKind::Patrol && self.worker.is_some() {
                        self.post_run_log_open = true;
                    } else {
                        self.recorder.finish_run();
                    }
                    (ControlResponse::Ok { message, run: Some(run) }, None)
                }
                Err(e) => fail(e),
            },
            ControlRequest::ListClusters { query, offset, limit } => {
                let run_id = self.runs.current_or_last().map_or(0, |r| r.run_id);
                let limit = limit.min(ipc_types::control::MAX_CLUSTERS_PER_PAGE) as usize;
                let (mut clusters, total) =
                    self.fusion.cluster_page(run_id, query.as_deref(), offset as usize, limit);
                clusters.iter_mut().for_each(|c| self.verdicts.annotate(c));
                (ControlResponse::Clusters { total, clusters }, None)
            }
            ControlRequest::SetQueries { texts } => match next_query_set(&self.queries, &texts) {
                Ok(set) => {
                    // Kept with the archive: a restarted agent restores and re-publishes it.
                    if let Err(e) = crate::archive::save_queries(&self.cfg.archive.data_dir, &set) {
                        self.queries_save_failed += 1;
                        warn!("query set not saved (a restarted agent would not restore it): {e}");
                    }
                    self.queries = set;
                    self.fusion.set_queries(&set);
                    info!(version = set.version, queries = ?set.to_vec(), "query set changed");
                    (
                        ControlResponse::Ok {
                            message: format!("query set version {}", set.version),
                            run: None,
                        },
                        Some(set),
                    )
                }
                Err(e) => fail(e),
            },
        }
    }

    /// A warning when the baseline a patrol is compared with was only partly archived
    /// (keyframes lost to the disk budget, a full queue or write errors): the comparison then
    /// has blind spots where the baseline saw the place but kept no keyframe.
    fn baseline_note(&self, site: &str, baseline: &str) -> Option<String> {
        let m = list_runs(&self.cfg.archive.data_dir)
            .into_iter()
            .find(|m| m.site == site && m.name == baseline)?;
        let seen = m.keyframes + m.keyframes_lost;
        // A damaged index (a torn or overwritten line): those keyframes cannot be used.
        let bad_lines = crate::archive::ArchivedRun::open(&self.cfg.archive.data_dir, site, baseline)
            .map_or(0, |r| r.bad_lines);
        let mut notes = Vec::new();
        if m.keyframes_lost > 0 {
            notes.push(format!(
                "baseline {baseline} is only partly archived: {} of {seen} keyframes kept ({} lost); places it saw without keeping a keyframe read as unseen",
                m.keyframes, m.keyframes_lost
            ));
        }
        if m.stopped_ms.is_none() {
            notes.push(format!(
                "baseline {baseline} was interrupted (the agent stopped before the run did): it covers only what it saw until then"
            ));
        }
        if bad_lines > 0 {
            notes.push(format!(
                "baseline {baseline}: {bad_lines} unreadable lines in its keyframe index, those keyframes are not used"
            ));
        }
        (!notes.is_empty()).then(|| notes.join("; "))
    }

    /// Opens the run's keyframe archive.
    fn start_archive(&mut self, run: &ipc_types::RunStatus) -> Result<(), crate::archive::ArchiveError> {
        if let Some(old) = self.archive.take() {
            old.finish(now_ms());
        }
        let w = ArchiveWriter::start(
            &self.cfg.archive,
            RunManifest {
                version: ARCHIVE_VERSION,
                run_id: run.run_id,
                name: run.name.clone(),
                site: run.site.clone(),
                kind: run.kind,
                baseline: run.baseline.clone(),
                started_ms: now_ms(),
                stopped_ms: None,
                keyframes: 0,
                keyframes_lost: 0,
            },
        )?;
        self.archive_counters = Some(w.counters().clone());
        self.archive = Some(w);
        Ok(())
    }

    /// Snapshots the run's hypotheses (all, or those new or grown since their last
    /// assessment) into a batch for the change worker; returns how many clusters it holds.
    fn queue_assessment(&mut self, run: &ipc_types::RunStatus, all: bool) -> usize {
        let Some(baseline) = run.baseline.clone() else { return 0 };
        // An unregistered patrol's archive keeps its own poses: the change filter puts them into
        // the baseline's frame with the newest alignment (refinements since fusion included).
        let frame = match &self.registration {
            None => RunFrame::default(),
            Some(r) => match r.transform() {
                Some(t) => RunFrame { baseline_from_run: Some(t.to_pose()) },
                None => {
                    debug!(run = %run.name, "unaligned run: nothing to compare with the baseline yet");
                    return 0;
                }
            },
        };
        let jobs: Vec<ClusterJob> = self
            .fusion
            .hypotheses()
            .into_iter()
            .filter(|(q, s, _)| all || self.verdicts.needs_assessment(run.run_id, q, s))
            .map(|(query, summary, _)| ClusterJob {
                voxels: self.fusion.cluster_voxels(&query, summary.cluster_id),
                views: self.fusion.views(&summary),
                query,
                summary,
                want_evidence: true,
            })
            .collect();
        let n = jobs.len();
        if n == 0 {
            return 0;
        }
        let batch = Batch {
            data_dir: self.cfg.archive.data_dir.clone(),
            run_id: run.run_id,
            site: run.site.clone(),
            run: run.name.clone(),
            baseline,
            frame,
            jobs,
        };
        if self.pending_batches.len() >= MAX_PENDING_BATCHES {
            // The oldest waiting batch goes; its clusters are snapshotted again later (they
            // have no verdict yet, so the next assessment round includes them).
            self.pending_batches.pop_front();
            self.batches_dropped += 1;
            warn!(
                dropped = self.batches_dropped,
                "change filter backlog full: oldest batch dropped, re-sent later"
            );
        }
        self.pending_batches.push_back(batch);
        self.submit_pending();
        n
    }

    fn submit_pending(&mut self) {
        let Some(worker) = &self.worker else { return };
        while let Some(b) = self.pending_batches.pop_front() {
            if let Err(b) = worker.submit(b) {
                self.pending_batches.push_front(*b);
                break;
            }
        }
    }

    /// Change-filter housekeeping on each tick: queued batches, periodic assessment of a
    /// running patrol, outcomes → verdicts → events.
    fn change_tick(&mut self, now: Instant) {
        self.submit_pending();
        let interval = self.cfg.change.interval_s;
        if interval > 0.0 && now.duration_since(self.last_assessment).as_secs_f64() >= interval {
            self.last_assessment = now;
            if let Some(run) = self.runs.active().cloned()
                && run.kind == ipc_types::RunKind::Patrol
                && self.pending_batches.is_empty()
                && self.worker.as_ref().is_some_and(ChangeWorker::idle)
            {
                self.queue_assessment(&run, false);
            }
        }
        let Some(worker) = &self.worker else { return };
        // Observed before polling: an idle worker has sent every outcome, so this poll drains
        // them all (the same for the VLM below).
        let change_idle = worker.idle() && self.pending_batches.is_empty();
        let vlm_idle = self.vlm.as_ref().is_none_or(|v| {
            let st = v.stats();
            st.queue_depth == 0 && st.in_flight == 0
        });
        let outcomes = worker.poll();
        let stamp = now_ns();
        // A query's index in the active set, as events carry it.
        let queries = self.queries.to_vec();
        let query_index = |q: &str| queries.iter().position(|x| x == q).unwrap_or(0) as u32;
        for o in outcomes {
            if let Err(e) = &o.assessment {
                debug!(cluster = o.summary.cluster_id, "cluster not assessed: {e}");
            }
            // Clusters the prefilter could not decide go to the VLM with their evidence. One the
            // VLM will not be asked about (no evidence composed, its queue refused it) is
            // decided by the local scorer, as without a VLM: never left undecided.
            let mut asked = false;
            if let (Some(vlm), Ok(a)) = (&self.vlm, &o.assessment)
                && !(a.prefilter_confident && self.cfg.change.prefilter_skips_vlm)
                && !o.evidence.is_empty()
            {
                let score = a.prefilter.score;
                let uncertainty =
                    if score.is_finite() { 1.0 - (2.0 * f64::from(score) - 1.0).abs() } else { 1.0 };
                let priority = (1.0 + o.summary.voxels as f64).ln()
                    * f64::from(o.summary.mean_likelihood)
                    * (0.5 + uncertainty);
                let finite = |x: f32| x.is_finite().then_some(x);
                let context = crate::vlm::JobContext {
                    run: self
                        .runs
                        .current_or_last()
                        .filter(|r| r.run_id == o.run_id)
                        .map(|r| r.name.clone())
                        .unwrap_or_default(),
                    query_index: query_index(&o.query),
                    centroid_m: o.summary.centroid_m,
                    min_m: o.summary.min_m,
                    max_m: o.summary.max_m,
                    voxels: o.summary.voxels as u64,
                    local_likelihood: finite(a.local_likelihood),
                    prefilter_score: finite(a.prefilter.score),
                    prefilter: crate::verdicts::prefilter_name(a.decision).to_owned(),
                };
                let job = crate::vlm::ClusterJob {
                    run_id: o.run_id,
                    cluster_id: o.summary.cluster_id,
                    query: o.query.clone(),
                    priority,
                    prompt: String::new(),
                    views: o.evidence.clone(),
                    context: Some(context),
                };
                match vlm.submit(job) {
                    Ok(_) => asked = true,
                    Err(e) => {
                        self.vlm_refused += 1;
                        debug!(
                            cluster = o.summary.cluster_id,
                            "VLM job not queued, the local scorer decides: {e}"
                        );
                    }
                }
            }
            // Every assessment is recorded with its evidence (the log shows the latest one, as
            // status does); an event goes out when the state changed.
            let (v, changed) = self.verdicts.apply(&o, &self.cfg.change, asked);
            self.recorder.try_record(RecordItem::Verdict(record::Verdict::of(
                o.summary.cluster_id,
                &o.query,
                &v,
                true,
            )));
            for jpeg in &o.evidence {
                self.recorder.try_record(RecordItem::EvidenceImage(Box::new(record::EvidenceImage {
                    cluster_id: o.summary.cluster_id,
                    query: o.query.clone(),
                    jpeg: jpeg.clone(),
                })));
            }
            if changed {
                self.events_out.push(change_event(
                    o.run_id,
                    &o.query,
                    query_index(&o.query),
                    &o.summary,
                    &v,
                    stamp,
                ));
                debug!(cluster = o.summary.cluster_id, query = %o.query, state = ?v.state, by = v.decided_by, "verdict");
            }
        }
        if let Some(vlm) = &self.vlm {
            if self.cfg.vlm.mode == crate::vlm::Mode::EndOfRun && self.runs.active().is_none() {
                vlm.release();
            }
            for r in vlm.poll() {
                let threshold = self.cfg.change.threshold;
                // Pushed out of the full VLM queue: the local scorer decides, as without a VLM.
                let evicted = r.status == crate::vlm::ClusterStatus::Evicted;
                if !evicted && r.status != crate::vlm::ClusterStatus::Completed {
                    debug!(cluster = r.cluster_id, status = ?r.status, "VLM job not completed: cluster stays unverified");
                    continue;
                }
                for x in &r.exchanges {
                    self.recorder.try_record(RecordItem::VlmExchange(Box::new(record::VlmExchange {
                        cluster_id: Some(r.cluster_id),
                        model: x.model.clone(),
                        url: x.url.clone(),
                        prompt: x.prompt.clone(),
                        answer: x.raw_answer.clone().unwrap_or_default(),
                        latency_s: x.latency_ms as f64 / 1000.0,
                        ok: x.answer.is_some(),
                        error: x.error.clone(),
                    })));
                }
                let decided = if evicted {
                    let d = self.verdicts.decide_locally(r.run_id, &r.query, r.cluster_id, threshold);
                    self.vlm_evicted_local += u64::from(d.is_some());
                    d
                } else {
                    let d = self.verdicts.apply_vlm(r.run_id, &r.query, r.cluster_id, &r.answers, threshold);
                    if let Some((v, _)) = &d
                        && v.vlm_votes[1] == 0
                    {
                        self.vlm_unanswered_local += 1;
                        let errors: Vec<&str> =
                            r.exchanges.iter().filter_map(|x| x.error.as_deref()).collect();
                        info!(cluster = r.cluster_id, query = %r.query, state = ?v.state, "the VLM answered none of the cluster's views, the local scorer decides: {errors:?}");
                    }
                    d
                };
                let Some((v, changed)) = decided else {
                    // Assessed by the agent process before a restart (its job came back from
                    // disk): decided from the job's context, announced and written down.
                    if !evicted && let Some(ctx) = &r.context {
                        self.late_verdict(&r, ctx, threshold, stamp);
                        continue;
                    }
                    // Its cluster is gone (verdict evicted), or it was decided meanwhile: the
                    // exchange is recorded above, the answer counted.
                    self.vlm_orphaned += u64::from(!evicted);
                    debug!(cluster = r.cluster_id, run = r.run_id, "VLM answer for a cluster no longer held");
                    continue;
                };
                self.recorder.try_record(RecordItem::Verdict(record::Verdict::of(
                    r.cluster_id,
                    &r.query,
                    &v,
                    false,
                )));
                if changed
                    && v.assessment.is_some()
                    && let Some(s) = self.fusion.hypothesis(&r.query, r.cluster_id)
                {
                    self.events_out.push(change_event(
                        r.run_id,
                        &r.query,
                        query_index(&r.query),
                        &s,
                        &v,
                        stamp,
                    ));
                }
            }
        }
        // Jobs queued in this tick keep the log open until they are answered.
        let vlm_still_idle = self.vlm.as_ref().is_none_or(|v| {
            let st = v.stats();
            st.queue_depth == 0 && st.in_flight == 0
        });
        if self.post_run_log_open && change_idle && vlm_idle && vlm_still_idle && self.runs.active().is_none()
        {
            // Every verdict of the stopped patrol has been handed to the recorder; a last
            // snapshot shows the clusters with their verdicts.
            self.post_run_log_open = false;
            self.record_snapshot();
            self.recorder.finish_run();
        }
    }

    /// A VLM result for a cluster this process does not hold — assessed before a restart, its
    /// job reloaded from disk: decided from the job's context (the votes, else the local
    /// likelihood), published as a change event and appended to
    /// `<record.dir>/<run>.late-verdicts.jsonl` (the run's log is closed), at most
    /// [`crate::verdicts::LATE_VERDICTS_MAX_BYTES`] per run (lines beyond are counted, not written).
    fn late_verdict(
        &mut self,
        r: &crate::vlm::ClusterResult,
        ctx: &crate::vlm::JobContext,
        threshold: f32,
        stamp: u64,
    ) {
        let (state, likelihood, by, votes) =
            crate::verdicts::decide_from_votes(&r.answers, ctx.local_likelihood, threshold);
        let mut e = ipc_types::ChangeEvent {
            state: state as u32,
            cluster_id: r.cluster_id,
            run_id: r.run_id,
            stamp_ns: stamp,
            centroid_world_m: ctx.centroid_m,
            extent_m: [ctx.max_m[0] - ctx.min_m[0], ctx.max_m[1] - ctx.min_m[1], ctx.max_m[2] - ctx.min_m[2]],
            likelihood,
            query_index: ctx.query_index,
            ..ipc_types::ChangeEvent::default()
        };
        e.set_query(&r.query);
        self.events_out.push(e);
        self.vlm_late += 1;
        let line = serde_json::json!({
            "run": ctx.run, "run_id": r.run_id, "query": r.query, "cluster_id": r.cluster_id,
            "state": crate::api::model::verdict_name(state), "decided_by": by,
            "likelihood": likelihood.is_finite().then_some(likelihood), "vlm_votes": votes,
            "local_likelihood": ctx.local_likelihood, "prefilter": ctx.prefilter,
            "prefilter_score": ctx.prefilter_score, "voxels": ctx.voxels, "centroid_m": ctx.centroid_m,
            "exchanges": r.exchanges.iter().map(|x| serde_json::json!({
                "answer": x.answer, "error": x.error, "latency_ms": x.latency_ms})).collect::<Vec<_>>(),
        });
        let name = if ctx.run.is_empty() { format!("run-{}", r.run_id) } else { ctx.run.clone() };
        let path = std::path::Path::new(&self.cfg.record.dir).join(format!("{name}.late-verdicts.jsonl"));
        let written = crate::verdicts::append_bounded(
            &path,
            &format!("{line}\n"),
            crate::verdicts::LATE_VERDICTS_MAX_BYTES,
        );
        if let Err(err) = &written {
            self.vlm_late_not_written += 1;
            warn!(file = %path.display(), "late verdict not written: {err}");
        }
        info!(run = %name, cluster = r.cluster_id, query = %r.query, ?state, by, "verdict after a restart (VLM job reloaded from disk)");
    }

    /// The relocalisation of an unregistered patrol against its baseline (`None` for a
    /// registered run). Refused for a patrol without a baseline.
    fn new_registration(
        &self,
        run: &ipc_types::RunStatus,
        unregistered: bool,
    ) -> Result<Option<OnlineRegistration>, ControlError> {
        if !unregistered {
            return Ok(None);
        }
        let Some(baseline) = run.baseline.clone() else {
            return Err(ControlError::Conflict(format!(
                "site {} has no baseline to register the run against",
                run.site
            )));
        };
        info!(run = %run.name, %baseline, "unregistered run: keyframes held until it is aligned to its baseline");
        Ok(Some(OnlineRegistration::start(
            self.cfg.archive.data_dir.clone(),
            run.site.clone(),
            baseline,
            self.cfg.registration.clone(),
        )))
    }

    /// At a run's end: fuses what an aligned run still holds (or drops it, unaligned), and
    /// starts training a stopped baseline's vocabulary. Returns a note for the stop message.
    fn stop_registration(&mut self, run: &ipc_types::RunStatus, archived: Option<&RunManifest>) -> String {
        let mut note = String::new();
        if self.registration.is_some() {
            self.registration_tick();
            if let Some(r) = &mut self.registration {
                let n = r.discard_held();
                let report = r.report();
                note = format!("; registration {}", report.state);
                // The archive keeps the run's own poses; the alignment goes beside them.
                if let Some(m) = archived.filter(|m| m.keyframes > 0) {
                    match crate::archive::write_registration(
                        &self.cfg.archive.data_dir,
                        &m.site,
                        &m.name,
                        &report,
                    ) {
                        Ok(path) => {
                            self.registrations_archived[0] += 1;
                            info!(path = %path.display(), state = %report.state, "registration saved with the patrol's archive");
                        }
                        Err(e) => {
                            self.registrations_archived[1] += 1;
                            warn!(run = %run.name, "registration not saved with the archive: {e}");
                        }
                    }
                }
                if n > 0 {
                    warn!(run = %run.name, held = n, "run ended unaligned: its held keyframes were not fused");
                    note.push_str(&format!(", {n} held keyframes not fused"));
                }
            }
        }
        if run.kind == ipc_types::RunKind::Baseline && archived.is_some_and(|m| m.keyframes > 0) {
            if self.vocabulary_job.as_ref().is_some_and(|j| !j.is_finished()) {
                self.vocabularies[2] += 1;
                warn!(run = %run.name, "vocabulary of the previous baseline still training: none trained for this one (an unregistered patrol trains its own)");
            } else {
                self.registration_tick();
                let (dir, site, name, cfg, budget) = (
                    self.cfg.archive.data_dir.clone(),
                    run.site.clone(),
                    run.name.clone(),
                    self.cfg.registration.clone(),
                    self.cfg.archive.max_bytes,
                );
                let job = std::thread::Builder::new().name("vigil-vocabulary".into()).spawn(move || {
                    crate::registration::online::train_and_save_vocabulary(&dir, &site, &name, &cfg, budget)
                        .map_err(|e| e.to_string())
                });
                match job {
                    Ok(j) => {
                        self.vocabulary_job = Some(j);
                        note.push_str("; vocabulary training started");
                    }
                    Err(e) => {
                        self.vocabularies[1] += 1;
                        warn!("vocabulary training thread not started: {e}");
                    }
                }
            }
        }
        note
    }

    /// Registration housekeeping on each tick: the vocabulary job, the worker's results, and
    /// the held keyframes fused once the run is aligned.
    fn registration_tick(&mut self) {
        if self.vocabulary_job.as_ref().is_some_and(|j| j.is_finished())
            && let Some(j) = self.vocabulary_job.take()
        {
            match j.join() {
                Ok(Ok((path, keyframes))) => {
                    self.vocabularies[0] += 1;
                    info!(path = %path.display(), keyframes, "registration vocabulary saved with the baseline");
                }
                Ok(Err(e)) => {
                    self.vocabularies[1] += 1;
                    warn!("registration vocabulary not saved: {e}");
                }
                Err(_) => {
                    self.vocabularies[1] += 1;
                    error!("registration vocabulary training panicked");
                }
            }
        }
        let Some(r) = &mut self.registration else { return };
        r.poll();
        // The analyst's view: `world → odom` whenever the alignment is found or refined.
        let now_t = r.transform().map(|t| t.to_pose());
        if now_t.is_some() && now_t != self.alignment_recorded {
            self.alignment_recorded = now_t;
            if let Some(t) = now_t {
                self.recorder.try_record(RecordItem::CameraPose(record::PoseRecord {
                    stamp_ns: now_ns(),
                    parent_frame: "world",
                    child_frame: record::RUN_FRAME,
                    translation_m: t.translation_m(),
                    quat_xyzw: t.quat_xyzw(),
                }));
            }
        }
        let released = r.release_held();
        if !released.is_empty() {
            info!(keyframes = released.len(), "registration: held keyframes fused with the alignment");
        }
        for (joined, header, masks) in released {
            self.fusion.fuse_joined(&joined, &header, &masks);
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
        match r.apply(&joined.keyframe.world_from_camera) {
            Some(p) => {
                joined.keyframe.world_from_camera = p;
                Ok(self.fusion.fuse_joined(&joined, header, payload))
            }
            None => {
                r.hold(joined, *header, payload);
                Ok(0)
            }
        }
    }

    /// Registration's counters and bound fills for status.
    fn registration_status(&self, bounded: &mut Vec<QueueFill>, counters: &mut Vec<CounterEntry>) {
        for (name, v) in [
            "registration_vocabularies_saved",
            "registration_vocabularies_failed",
            "registration_vocabularies_skipped",
        ]
        .iter()
        .zip(self.vocabularies)
        .chain(
            ["registration_archive_saved", "registration_archive_failed"]
                .iter()
                .zip(self.registrations_archived),
        ) {
            counters.push(CounterEntry { name: (*name).into(), count: v });
        }
        if let Some(r) = &self.registration {
            bounded.extend(r.fills());
            counters.extend(r.counters());
        }
    }

    fn maybe_status_line(&mut self, now: Instant) {
        let interval = self.cfg.status.interval_s;
        if interval > 0.0 && now.duration_since(self.last_status_line).as_secs_f64() >= interval {
            self.counters.update_rates(now, interval.min(1.0));
            self.last_status_line = now;
            info!("status: {}", status_line(&self.status()));
        } else {
            self.counters.update_rates(now, interval.clamp(1.0, 5.0));
        }
    }
}

/// The ports of one mission.
struct Ports {
    frames: Subscriber<Ipc, [u8], FrameHeader>,
    frames_ready: Listener<Ipc>,
    keyframes: Publisher<Ipc, KeyframeNotice, ()>,
    queries: Publisher<Ipc, QuerySet, ()>,
    detections: Subscriber<Ipc, [u8], DetectionHeader>,
    control: Server<Ipc, [u8], (), [u8], ()>,
    events: Publisher<Ipc, ipc_types::ChangeEvent, ()>,
}

fn cleanup_dead_nodes(node: &Node<Ipc>) {
    let (cleanups, failed_cleanups) = services::cleanup_dead_nodes(node);
    if cleanups > 0 || failed_cleanups > 0 {
        info!(cleanups, failed_cleanups, "removed stale iceoryx2 resources of dead nodes");
    }
}

fn open_ports(node: &Node<Ipc>, names: &ServiceNames) -> Result<Ports, MissionError> {
    let frames = services::frames_service(node, names)?
        .subscriber_builder()
        .buffer_size(FRAMES_SUBSCRIBER_BUFFER)
        .create()
        .map_err(iox("frames subscriber"))?;
    let frames_ready = services::frames_ready_service(node, names)?
        .listener_builder()
        .create()
        .map_err(iox("frames listener"))?;
    let keyframes = services::keyframes_service(node, names)?
        .publisher_builder()
        .create()
        .map_err(iox("keyframes publisher"))?;
    let queries = services::queries_service(node, names)?
        .publisher_builder()
        .create()
        .map_err(iox("queries publisher"))?;
    let detections = services::detections_service(node, names)?
        .subscriber_builder()
        .buffer_size(services::DETECTIONS_SUBSCRIBER_BUFFER)
        .create()
        .map_err(iox("detections subscriber"))?;
    let control = services::control_service(node, names)?
        .server_builder()
        .initial_max_slice_len(4096)
        .allocation_strategy(AllocationStrategy::PowerOfTwo)
        .create()
        .map_err(iox("control server"))?;
    let events = services::events_service(node, names)?
        .publisher_builder()
        .create()
        .map_err(iox("events publisher"))?;
    Ok(Ports { frames, frames_ready, keyframes, queries, detections, control, events })
}

impl Ports {
    /// Takes every waiting frame. Each sample is released before the next is taken.
    fn drain_frames(&self, state: &mut State) {
        loop {
            match self.frames.receive() {
                Ok(Some(sample)) => {
                    // Copy the header out of shared memory first: validation then works on
                    // values the producer can no longer change underneath us.
                    let header = *sample.user_header();
                    if let Some(notice) = state.on_frame(&header, sample.payload())
                        && let Err(e) = self.keyframes.send_copy(notice)
                    {
                        state.counters.notice_publish_failures += 1;
                        warn!("keyframe notice not published: {e:?}");
                    }
                }
                Ok(None) => return,
                Err(e) => {
                    state.counters.receive_errors += 1;
                    if state.counters.receive_errors.is_power_of_two() {
                        error!(count = state.counters.receive_errors, "frame receive failed: {e:?}");
                    }
                    return;
                }
            }
        }
    }

    /// Takes every waiting detection message and fuses the valid ones.
    fn drain_detections(&self, state: &mut State) {
        loop {
            match self.detections.receive() {
                Ok(Some(sample)) => {
                    let header = *sample.user_header();
                    let now = Instant::now();
                    let result = state.fuse_detection(&header, sample.payload(), now);
                    state.note_detection(&header, &result);
                    match result {
                        Ok(points) => debug!(frame_id = header.frame_id, points, "detection fused"),
                        Err(reason) => {
                            debug!(frame_id = header.frame_id, reason = reason.name(), "detection refused")
                        }
                    }
                    state.record_detection(&header, sample.payload(), result.map_err(|r| r.name()));
                }
                Ok(None) => return,
                Err(e) => {
                    warn!("detection receive failed: {e:?}");
                    return;
                }
            }
        }
    }

    /// Publishes the change events the tick produced.
    fn publish_events(&self, state: &mut State) {
        for e in state.events_out.drain(..) {
            match self.events.send_copy(e) {
                Ok(_) => state.events_published += 1,
                Err(err) => {
                    state.events_failed += 1;
                    if state.events_failed.is_power_of_two() {
                        warn!(failed = state.events_failed, "change event not published: {err:?}");
                    }
                }
            }
        }
    }

    fn serve_control(&self, state: &mut State) {
        loop {
            let request = match self.control.receive() {
                Ok(Some(r)) => r,
                Ok(None) => return,
                Err(e) => {
                    warn!("control receive failed: {e:?}");
                    return;
                }
            };
            let (response, new_queries) = match decode::<ControlRequest>(request.payload()) {
                Ok(req) => {
                    debug!(?req, "control request");
                    state.on_control(req)
                }
                Err(e) => (ControlResponse::Error(ControlError::BadRequest(e.to_string())), None),
            };
            if let Some(set) = new_queries
                && let Err(e) = self.queries.send_copy(set)
            {
                warn!("query set not published: {e:?}");
            }
            let bytes = match encode(&response) {
                Ok(b) => b,
                Err(e) => match encode(&ControlResponse::Error(ControlError::Internal(e.to_string()))) {
                    Ok(b) => b,
                    Err(_) => continue,
                },
            };
            match request.loan_slice_uninit(bytes.len()) {
                Ok(slot) => {
                    if let Err(e) = slot.write_from_slice(&bytes).send() {
                        warn!("control response not sent: {e:?}");
                    }
                }
                Err(e) => warn!("control response of {} bytes not loaned: {e:?}", bytes.len()),
            }
        }
    }
}

fn now_ms() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_millis() as u64)
}

fn now_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

/// Runs the agent until a signal or `shutdown`. `ready` is called once the services are up.
pub fn run(
    cfg: AgentConfig,
    shutdown: Shutdown,
    ready: impl FnOnce(&ServiceNames),
) -> Result<MissionSummary, MissionError> {
    let names = ServiceNames::new(&cfg.ipc.service_prefix)?;
    let node = NodeBuilder::new()
        .name(&"vigil-agent".try_into().map_err(iox("node name"))?)
        .create::<Ipc>()
        .map_err(iox("node"))?;
    cleanup_dead_nodes(&node);
    let ports = open_ports(&node, &names)?;
    let waitset = WaitSetBuilder::new().create::<Ipc>().map_err(iox("waitset"))?;
    let ready_guard = waitset.attach_notification(&ports.frames_ready).map_err(iox("waitset attach"))?;
    let tick = Duration::from_millis(cfg.ipc.tick_ms);
    let tick_guard = waitset.attach_interval(tick).map_err(iox("waitset interval"))?;

    let mut state = State::new(cfg, names.clone());
    // A restored query set goes out again at once (history 1): the detector and the agent
    // agree on the version the detector answers with.
    if !state.queries.is_empty()
        && let Err(e) = ports.queries.send_copy(state.queries)
    {
        warn!("restored query set not published: {e:?}");
    }
    let api = start_api(&state)?;
    info!(prefix = names.prefix(), version = crate::VERSION, "agent ready");
    ready(&names);
    // Under systemd (Type=notify): ready now; the loop's tick feeds the watchdog.
    let mut notifier = crate::notify::Notifier::from_env();
    notifier.ready(&format!("ready on {}", names.prefix()));

    let mut last_cleanup = Instant::now();
    let mut on_event = |id: WaitSetAttachmentId<Ipc>| {
        if id.has_event_from(&ready_guard) {
            // Consume the wake-ups, then the frames they announced.
            let _ = ports.frames_ready.try_wait(|_| {});
            ports.drain_frames(&mut state);
        }
        if id.has_event_from(&tick_guard) {
            ports.drain_frames(&mut state);
            ports.drain_detections(&mut state);
            // iceoryx2 hands a late subscriber the history (the current query set) only when the
            // publisher next updates its connections; a detector that starts after the last
            // SetQueries would otherwise never get the queries.
            if let Err(e) = ports.queries.update_connections() {
                debug!("query publisher connection update failed: {e:?}");
            }
            state.fusion.tick(Instant::now());
            state.registration_tick();
            state.change_tick(Instant::now());
            ports.publish_events(&mut state);
            ports.serve_control(&mut state);
            let now = Instant::now();
            state.maybe_status_line(now);
            state.record_tick(now);
            // Only a loop that gets here pings: a stuck stage stops the pings and systemd's
            // WatchdogSec restarts the agent.
            notifier.tick(now, || status_line(&state.status()));
            // A crashed peer (SIGKILLed sensor) leaves resources behind; clean them while
            // running so its slots are freed promptly.
            if now.duration_since(last_cleanup) >= Duration::from_secs(2) {
                cleanup_dead_nodes(&node);
                last_cleanup = now;
            }
        }
        if shutdown.requested() { CallbackProgression::Stop } else { CallbackProgression::Continue }
    };
    let reason = loop {
        match waitset.wait_and_process(&mut on_event) {
            // iceoryx2 reports every interrupted wait as `Interrupt`, whatever the signal
            // (SIGCONT after a SIGSTOP, SIGWINCH, ...). Waiting again lets iceoryx2 check whether
            // SIGINT/SIGTERM was the cause: then the next call returns `TerminationRequest`.
            Ok(WaitSetRunResult::Interrupt) => {
                debug!("wait interrupted by a signal; checking for termination");
                continue;
            }
            Ok(WaitSetRunResult::TerminationRequest) => break "SIGINT/SIGTERM",
            Ok(WaitSetRunResult::StopRequest) => break "shutdown requested",
            Ok(WaitSetRunResult::AllEventsHandled) => break "all events handled",
            Err(e) => {
                error!("waitset failed: {e:?}");
                break "waitset error";
            }
        }
    };
    // Final drain of control so a client waiting on a last request is not left hanging; then
    // the API stops taking requests (in-flight downloads are cut; clients resume them).
    ports.serve_control(&mut state);
    drop(api);
    let status = state.status();
    notifier.stopping(&format!("stopping ({reason})"));
    info!(reason, "agent stopping; final status: {}", status_line(&status));
    // Shutdown ladder, last rung: the run log is finished (summary written) before exit.
    state.record_snapshot();
    record::log_layer::uninstall();
    state.recorder.shutdown();
    Ok(MissionSummary { reason, status })
}

/// Starts the HTTP API. A misconfiguration stops the agent; an address that cannot be bound
/// (in use) is logged and the agent runs without the API, like without a recorder: the mission
/// matters more than the operator's door to it.
fn start_api(state: &State) -> Result<Option<crate::api::ApiHandle>, MissionError> {
    let cfg = &state.cfg;
    let ctx = crate::api::Context {
        service_prefix: state.names.prefix().to_owned(),
        data_dir: cfg.archive.data_dir.clone(),
        record_dir: std::path::PathBuf::from(&cfg.record.dir),
        record: state.recorder.enabled().then(|| state.recorder.watch()),
        record_budget_bytes: cfg.record.dir_budget_bytes,
        archive_budget_bytes: cfg.archive.max_bytes,
    };
    match crate::api::start(&cfg.api, ctx) {
        Ok(h) => Ok(h),
        Err(e @ crate::api::ApiError::Bind { .. }) => {
            error!("HTTP API not started, the agent runs without it: {e}");
            Ok(None)
        }
        Err(e) => {
            error!("{e}");
            Err(e.into())
        }
    }
}

// ---- Recording hooks (record module); kept apart so the pipeline code stays readable. ----

/// Starts the recorder; a recorder that cannot start is logged and the agent runs without.
fn start_recorder(cfg: &AgentConfig) -> Recorder {
    let recorder = Recorder::spawn(cfg.record.clone()).unwrap_or_else(|e| {
        error!("recording disabled: {e}");
        Recorder::disabled()
    });
    if cfg.record.record_logs
        && let Some(sender) = recorder.sender()
    {
        record::log_layer::install(sender);
    }
    recorder
}

impl State {
    fn run_info(&self, run: &ipc_types::RunStatus) -> record::RunInfo {
        record::RunInfo {
            run: run.clone(),
            version: crate::VERSION.to_owned(),
            config: format!("{:#?}", self.cfg),
            service_prefix: self.names.prefix().to_owned(),
        }
    }

    fn record_keyframe(&self, header: &FrameHeader, frame: &ValidFrame, payload: &[u8], index: u64) {
        if self.recorder.recording() {
            let mut kf = KeyframeRecord::from_frame(header, frame, payload, index);
            if self.registration.is_some() {
                // An unregistered run's own poses: below `odom`, which its alignment places.
                kf.parent_frame = record::RUN_FRAME;
            }
            self.recorder.try_record(RecordItem::Keyframe(Box::new(kf)));
        }
    }

    fn record_detection(&self, header: &DetectionHeader, payload: &[u8], result: Result<usize, &str>) {
        if !self.recorder.recording() {
            return;
        }
        let outcome = match result {
            Ok(points) => DetectionOutcome::Fused { points: points as u64 },
            Err(reason) => DetectionOutcome::Refused { reason: reason.to_owned() },
        };
        self.recorder.try_record(RecordItem::Detection(Box::new(DetectionRecord {
            header: *header,
            masks: payload.to_vec(),
            queries: self.queries.to_vec(),
            outcome,
        })));
    }

    /// Status and cluster snapshot now.
    fn record_snapshot(&self) {
        if !self.recorder.recording() {
            return;
        }
        let status = self.status();
        self.recorder.try_record(RecordItem::Clusters(status.clusters.clone()));
        self.recorder.try_record(RecordItem::Status(Box::new(status)));
    }

    /// Periodic status, clusters and map points.
    fn record_tick(&mut self, now: Instant) {
        if !self.recorder.recording() {
            return;
        }
        let rc = &self.cfg.record;
        if rc.status_interval_s > 0.0
            && now.duration_since(self.last_record_status).as_secs_f64() >= rc.status_interval_s
        {
            self.last_record_status = now;
            self.record_snapshot();
        }
        if rc.map_points_interval_s > 0.0
            && now.duration_since(self.last_record_points).as_secs_f64() >= rc.map_points_interval_s
        {
            self.last_record_points = now;
            // One query per interval, in turn: collecting a map's points is not free.
            let texts = self.queries.to_vec();
            self.record_points_turn = self.record_points_turn.wrapping_add(1);
            if let Some(query) = texts.get(self.record_points_turn % texts.len().max(1)).cloned() {
                let Some(map) = self.fusion.map(&query) else { return };
                let all = map.clustered_points();
                let truncated = all.len().saturating_sub(rc.map_points_max) as u64;
                let points = all
                    .into_iter()
                    .take(rc.map_points_max)
                    .map(|(p, c)| ([p[0] as f32, p[1] as f32, p[2] as f32], c))
                    .collect();
                self.recorder.try_record(RecordItem::MapPoints(Box::new(record::MapPointsRecord {
                    query,
                    points,
                    truncated,
                })));
            }
        }
    }
}
