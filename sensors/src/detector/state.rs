//! The detector's state machine without ports: a bounded ring of recent truths (run-length
//! encoded), a ring of frame sizes, a few object tables, the notices waiting for their truth,
//! the active query set, and the counters.
//!
//! Kept apart from [`crate::detector::process`] so the matching rules (a notice waits up to
//! `keyframe_wait_ms` for its truth, is given up at once when a newer truth of its stream is
//! already there, needs its object table and agreeing sizes) are tested with explicit times
//! and no shared memory.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use ipc_types::{DetectionHeader, FrameHeader, KeyframeNotice, LAYOUT_VERSION, QuerySet};
use serde::Serialize;
use tracing::{debug, info, warn};

use crate::classes::ObjectTable;
use crate::detector::config::{ConfigError, ProcessConfig};
use crate::detector::masks::{IdImage, MaskError, MaskGenerator, MaskSize};
use crate::detector::queries::QueryProfile;
use crate::truth_channel::ReceivedTruth;

/// Object tables remembered (a run's table, and the previous run's while its truths drain).
pub const TABLE_HISTORY: usize = 4;

/// Why the masks of a job could not be generated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FillError {
    /// The job's truth, object table or query set is no longer there (the state was changed
    /// between [`State::next_ready`] and [`State::fill`]).
    #[error("truth, object table or query set of frame {0} is gone")]
    Gone(u64),
    /// The truth image is unusable.
    #[error(transparent)]
    Mask(#[from] MaskError),
}

/// Everything the detector counts. Shown in status lines and in the exit summary.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct Counters {
    /// Frame headers seen on `frames`.
    pub frames_seen: u64,
    /// Truth messages received.
    pub truths_received: u64,
    /// Truth messages rejected (size or layout mismatch) or failed receives.
    pub truth_errors: u64,
    /// Truths pushed out of the ring by newer ones (normal for non-keyframes).
    pub truths_evicted: u64,
    /// Object tables received.
    pub object_tables_received: u64,
    /// Object tables that could not be decoded.
    pub object_table_errors: u64,
    /// Query sets received.
    pub query_sets_received: u64,
    /// Query sets ignored (wrong layout version).
    pub query_sets_invalid: u64,
    /// Keyframe notices received.
    pub keyframes_seen: u64,
    /// Notices ignored (wrong layout version).
    pub keyframes_invalid: u64,
    /// Detection messages published (one per answered keyframe).
    pub detections_published: u64,
    /// Keyframes skipped because no (or an empty) query set is active.
    pub keyframes_no_queries: u64,
    /// Keyframes whose truth did not arrive within `keyframe_wait_ms`.
    pub keyframes_no_truth: u64,
    /// Keyframes whose truth was evicted from the ring or never delivered (a newer truth of the
    /// same stream was already there). Many of them: raise `truth_ring_frames`.
    pub keyframes_truth_gone: u64,
    /// Keyframes whose truth names an object table that did not arrive in time.
    pub keyframes_no_table: u64,
    /// Keyframes whose frame header and truth disagree on the image size.
    pub keyframes_size_mismatch: u64,
    /// Notices dropped because `max_pending_keyframes` were already waiting.
    pub keyframes_pending_overflow: u64,
    /// Keyframes whose masks could not be generated (invalid truth image).
    pub mask_errors: u64,
    /// Detections that could not be loaned or sent.
    pub publish_failures: u64,
    /// Failed receives on `frames`, `keyframes` or `queries`.
    pub receive_errors: u64,
    /// Total time spent generating masks, microseconds.
    pub mask_time_us_total: u64,
    /// Longest mask generation of one keyframe, microseconds.
    pub mask_time_us_max: u64,
}

/// Object ids of one frame, compressed: a room is a few hundred runs per image.
/// (The state keeps `truth_ring_frames` of them: ~40 KB each instead of 600 KB at 640×480.)
#[derive(Debug, Clone, PartialEq)]
enum IdStore {
    /// `(id, run length)` pairs in row-major order.
    Runs(Vec<(u16, u16)>),
    /// Uncompressed, when runs would not be smaller (noise-like images).
    Raw(Vec<u16>),
}

impl IdStore {
    fn encode(ids: Vec<u16>) -> IdStore {
        let mut runs: Vec<(u16, u16)> = Vec::new();
        for &id in &ids {
            match runs.last_mut() {
                Some((last, n)) if *last == id && *n < u16::MAX => *n += 1,
                _ => {
                    // Stop early once runs cost as much as the raw image (4 vs 2 bytes each).
                    if runs.len() * 2 >= ids.len() {
                        return IdStore::Raw(ids);
                    }
                    runs.push((id, 1));
                }
            }
        }
        runs.shrink_to_fit();
        IdStore::Runs(runs)
    }

    fn decode_into(&self, out: &mut Vec<u16>) {
        out.clear();
        match self {
            IdStore::Runs(runs) => {
                for &(id, n) in runs {
                    out.extend(std::iter::repeat_n(id, usize::from(n)));
                }
            }
            IdStore::Raw(ids) => out.extend_from_slice(ids),
        }
    }
}

#[derive(Debug, Clone)]
struct StoredTruth {
    stream_id: u64,
    frame_id: u64,
    table_version: u64,
    width_px: u32,
    height_px: u32,
    ids: IdStore,
}

#[derive(Debug, Clone, Copy)]
struct FrameInfo {
    stream_id: u64,
    frame_id: u64,
    width_px: u32,
    height_px: u32,
}

#[derive(Debug, Clone, Copy)]
struct Pending {
    notice: KeyframeNotice,
    since: Instant,
}

/// A keyframe ready to be answered: its header (stamp still 0) and where its truth is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Job {
    /// The header to send, all fields but `stamp_ns` filled.
    pub header: DetectionHeader,
    /// Payload bytes (`header.expected_payload_len()`).
    pub payload_len: usize,
}

/// The detector's state without its ports: rings, pending notices, query set, counters.
#[derive(Debug)]
pub struct State {
    cfg: ProcessConfig,
    generator: MaskGenerator,
    truths: VecDeque<StoredTruth>,
    frames: VecDeque<FrameInfo>,
    tables: VecDeque<(u64, ObjectTable)>,
    pending: VecDeque<Pending>,
    queries: Option<(QuerySet, Vec<QueryProfile>)>,
    scratch_ids: Vec<u16>,
    /// The counters.
    pub counters: Counters,
}

impl State {
    /// A fresh state for a validated configuration.
    pub fn new(cfg: ProcessConfig) -> Result<Self, ConfigError> {
        cfg.validate()?;
        let generator = MaskGenerator::new(cfg.masks.clone())?;
        Ok(Self {
            truths: VecDeque::with_capacity(cfg.truth_ring_frames),
            frames: VecDeque::with_capacity(cfg.truth_ring_frames),
            tables: VecDeque::with_capacity(TABLE_HISTORY),
            pending: VecDeque::with_capacity(cfg.max_pending_keyframes),
            queries: None,
            scratch_ids: Vec::new(),
            counters: Counters::default(),
            generator,
            cfg,
        })
    }

    /// A new object table (version from `sim/objects`).
    pub fn on_table(&mut self, version: u64, table: ObjectTable) {
        self.counters.object_tables_received += 1;
        info!(version, objects = table.objects.len(), "object table received");
        self.tables.retain(|(v, _)| *v != version);
        if self.tables.len() == TABLE_HISTORY {
            self.tables.pop_front();
        }
        self.tables.push_back((version, table));
    }

    /// The truth of one frame.
    pub fn on_truth(&mut self, truth: ReceivedTruth) {
        self.counters.truths_received += 1;
        let h = truth.header;
        if self.truths.len() >= self.cfg.truth_ring_frames {
            self.truths.pop_front();
            self.counters.truths_evicted += 1;
        }
        self.truths.push_back(StoredTruth {
            stream_id: h.stream_id,
            frame_id: h.frame_id,
            table_version: h.object_table_version,
            width_px: h.width_px,
            height_px: h.height_px,
            ids: IdStore::encode(truth.object_ids),
        });
    }

    /// The header of one frame (the detector needs nothing else of it).
    pub fn on_frame(&mut self, header: &FrameHeader) {
        self.counters.frames_seen += 1;
        if self.frames.len() >= self.cfg.truth_ring_frames {
            self.frames.pop_front();
        }
        self.frames.push_back(FrameInfo {
            stream_id: header.stream_id,
            frame_id: header.frame_id,
            width_px: header.width_px,
            height_px: header.height_px,
        });
    }

    /// A new query set.
    pub fn on_queries(&mut self, set: QuerySet) {
        if set.layout_version != LAYOUT_VERSION {
            self.counters.query_sets_invalid += 1;
            warn!(layout_version = set.layout_version, "query set with unknown layout ignored");
            return;
        }
        self.counters.query_sets_received += 1;
        // Texts that are not valid UTF-8 still get a mask (of noise): masks follow the set's order.
        let profiles = (0..set.len()).map(|i| QueryProfile::for_text(set.get(i).unwrap_or(""))).collect();
        info!(version = set.version, queries = ?set.to_vec(), "query set active");
        self.queries = Some((set, profiles));
    }

    /// The active query set, if any.
    pub fn query_set(&self) -> Option<&QuerySet> {
        self.queries.as_ref().map(|(s, _)| s)
    }

    /// A keyframe notice, received at `now`.
    pub fn on_notice(&mut self, notice: KeyframeNotice, now: Instant) {
        if notice.layout_version != LAYOUT_VERSION {
            self.counters.keyframes_invalid += 1;
            return;
        }
        self.counters.keyframes_seen += 1;
        if self.pending.len() >= self.cfg.max_pending_keyframes {
            self.pending.pop_front();
            self.counters.keyframes_pending_overflow += 1;
        }
        self.pending.push_back(Pending { notice, since: now });
    }

    /// Notices waiting for their truth.
    pub fn pending_len(&self) -> usize {
        self.pending.len()
    }

    /// Truths in the ring.
    pub fn truths_len(&self) -> usize {
        self.truths.len()
    }

    fn find_truth(&self, stream_id: u64, frame_id: u64) -> Option<&StoredTruth> {
        self.truths.iter().rev().find(|t| t.stream_id == stream_id && t.frame_id == frame_id)
    }

    fn find_table(&self, version: u64) -> Option<&ObjectTable> {
        self.tables.iter().rev().find(|(v, _)| *v == version).map(|(_, t)| t)
    }

    /// The next notice that can be answered now, giving up (and counting) those that cannot
    /// be answered any more. Call [`Self::fill`] with it before ingesting anything else.
    pub fn next_ready(&mut self, now: Instant) -> Option<Job> {
        let wait = Duration::from_millis(self.cfg.keyframe_wait_ms);
        let mut i = 0;
        while i < self.pending.len() {
            let p = self.pending[i];
            let n = p.notice;
            let (set_version, count) = match &self.queries {
                Some((set, _)) if !set.is_empty() => (set.version, set.len()),
                _ => {
                    self.counters.keyframes_no_queries += 1;
                    debug!(frame_id = n.frame_id, "keyframe skipped: no query set");
                    self.pending.remove(i);
                    continue;
                }
            };
            let expired = now.saturating_duration_since(p.since) >= wait;
            let Some(truth) = self.find_truth(n.stream_id, n.frame_id) else {
                let newer = self.truths.iter().any(|t| t.stream_id == n.stream_id && t.frame_id > n.frame_id);
                if newer || expired {
                    if newer {
                        self.counters.keyframes_truth_gone += 1;
                    } else {
                        self.counters.keyframes_no_truth += 1;
                    }
                    debug!(frame_id = n.frame_id, stream_id = n.stream_id, newer, "keyframe without truth");
                    self.pending.remove(i);
                } else {
                    i += 1;
                }
                continue;
            };
            let (tw, th, tv) = (truth.width_px, truth.height_px, truth.table_version);
            if self.find_table(tv).is_none() {
                if expired {
                    self.counters.keyframes_no_table += 1;
                    debug!(frame_id = n.frame_id, table_version = tv, "keyframe without object table");
                    self.pending.remove(i);
                } else {
                    i += 1;
                }
                continue;
            }
            let frame =
                self.frames.iter().rev().find(|f| f.stream_id == n.stream_id && f.frame_id == n.frame_id);
            if let Some(f) = frame
                && (f.width_px, f.height_px) != (tw, th)
            {
                self.counters.keyframes_size_mismatch += 1;
                warn!(
                    frame_id = n.frame_id,
                    frame = ?(f.width_px, f.height_px),
                    truth = ?(tw, th),
                    "frame and truth sizes differ; keyframe skipped"
                );
                self.pending.remove(i);
                continue;
            }
            self.pending.remove(i);
            let size = self.generator.mask_size(tw, th);
            let header = DetectionHeader {
                frame_id: n.frame_id,
                stream_id: n.stream_id,
                run_id: n.run_id,
                query_set_version: set_version,
                mask_width_px: size.width_px,
                mask_height_px: size.height_px,
                mask_count: count as u32,
                ..DetectionHeader::default()
            };
            return Some(Job { header, payload_len: size.pixels() * count });
        }
        None
    }

    /// Generates the masks of `job` into `payload` (`job.payload_len` bytes).
    pub fn fill(&mut self, job: &Job, payload: &mut [u8]) -> Result<MaskSize, FillError> {
        let h = &job.header;
        let start = Instant::now();
        let Self { truths, tables, queries, generator, scratch_ids, counters, .. } = self;
        let truth = truths.iter().rev().find(|t| t.stream_id == h.stream_id && t.frame_id == h.frame_id);
        let table = truth.and_then(|t| tables.iter().rev().find(|(v, _)| *v == t.table_version));
        let (Some(truth), Some((_, table)), Some((_, profiles))) = (truth, table, queries.as_ref()) else {
            // next_ready just checked all three; only a misuse of the API gets here.
            counters.mask_errors += 1;
            return Err(FillError::Gone(h.frame_id));
        };
        truth.ids.decode_into(scratch_ids);
        let image = IdImage { ids: scratch_ids, width_px: truth.width_px, height_px: truth.height_px };
        let result = generator.generate_into(image, table, profiles, h.frame_id, payload);
        let us = start.elapsed().as_micros() as u64;
        counters.mask_time_us_total += us;
        counters.mask_time_us_max = counters.mask_time_us_max.max(us);
        if result.is_err() {
            counters.mask_errors += 1;
        }
        Ok(result?)
    }

    pub(crate) fn status_line(&self) {
        let c = &self.counters;
        let mean_ms = if c.detections_published > 0 {
            c.mask_time_us_total as f64 / c.detections_published as f64 / 1e3
        } else {
            0.0
        };
        info!(
            keyframes = c.keyframes_seen,
            detections = c.detections_published,
            no_truth = c.keyframes_no_truth,
            truth_gone = c.keyframes_truth_gone,
            no_table = c.keyframes_no_table,
            no_queries = c.keyframes_no_queries,
            pending = self.pending.len(),
            truths = self.truths.len(),
            truths_evicted = c.truths_evicted,
            frames = c.frames_seen,
            publish_failures = c.publish_failures,
            mask_ms_mean = mean_ms,
            query_set = ?self.query_set().map(|s| s.version),
            "detector status"
        );
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::classes::{ChangeKind, ObjectClass, ObjectInfo};
    use crate::detector::config::DetectorConfig;
    use crate::truth_channel::{SIM_TRUTH_LAYOUT_VERSION, SimTruthHeader};

    pub(crate) const W: u32 = 32;
    pub(crate) const H: u32 = 24;

    pub(crate) fn table() -> ObjectTable {
        let o = |id: u16, class: ObjectClass| ObjectInfo {
            id,
            name: format!("{}-{id}", class.name()),
            class,
            depicts: None,
            centre_world_m: [0.0; 3],
            extent_m: [0.1; 3],
            yaw_rad: 0.0,
            change: ChangeKind::Added,
        };
        ObjectTable { objects: vec![o(1, ObjectClass::Wall), o(2, ObjectClass::Laptop)] }
    }

    /// Wall everywhere, a laptop in `[8, 24) x [6, 18)`.
    pub(crate) fn ids() -> Vec<u16> {
        (0..W * H)
            .map(|i| if (8..24).contains(&(i % W)) && (6..18).contains(&(i / W)) { 2 } else { 1 })
            .collect()
    }

    pub(crate) fn is_laptop(i: usize) -> bool {
        (8..24).contains(&(i as u32 % W)) && (6..18).contains(&(i as u32 / W))
    }

    /// Detects the laptop in every frame, without noise: results are exact.
    pub(crate) fn sure_cfg(prefix: String) -> ProcessConfig {
        let mut masks = DetectorConfig {
            downscale: 1,
            noise_blobs: 0.0,
            spurious_rate: 0.0,
            partial_prob: 0.0,
            bleed_px: 0,
            tp_likelihood_spread: 0.0,
            object_likelihood_spread: 0.0,
            ..DetectorConfig::default()
        };
        masks.recall.per_class.insert(ObjectClass::Laptop, 1.0);
        ProcessConfig {
            service_prefix: prefix,
            truth_ring_frames: 4,
            max_pending_keyframes: 3,
            keyframe_wait_ms: 100,
            poll_ms: 1,
            status_interval_s: 0.0,
            masks,
        }
    }

    fn truth(stream_id: u64, frame_id: u64) -> ReceivedTruth {
        ReceivedTruth {
            header: SimTruthHeader {
                layout_version: SIM_TRUTH_LAYOUT_VERSION,
                frame_id,
                stream_id,
                object_table_version: 1,
                width_px: W,
                height_px: H,
                ..SimTruthHeader::default()
            },
            object_ids: ids(),
        }
    }

    fn notice(stream_id: u64, frame_id: u64) -> KeyframeNotice {
        KeyframeNotice { frame_id, stream_id, run_id: 9, ..KeyframeNotice::default() }
    }

    #[test]
    fn id_store_round_trips_and_compresses() {
        let mut out = Vec::new();
        let room = ids();
        let store = IdStore::encode(room.clone());
        assert!(matches!(&store, IdStore::Runs(r) if r.len() < 40));
        store.decode_into(&mut out);
        assert_eq!(out, room);
        let noise: Vec<u16> = (0..1000u32).map(|i| (crate::rng::mix64(u64::from(i)) % 7) as u16).collect();
        let store = IdStore::encode(noise.clone());
        assert!(matches!(store, IdStore::Raw(_)));
        store.decode_into(&mut out);
        assert_eq!(out, noise);
        let long = vec![3u16; 70_000 + 5];
        IdStore::encode(long.clone()).decode_into(&mut out);
        assert_eq!(out, long);
    }

    #[test]
    fn state_matches_notices_with_truths_and_counts_the_rest() {
        let t0 = Instant::now();
        let ms = |n: u64| t0 + Duration::from_millis(n);
        let mut s = State::new(sure_cfg("vigil/unused".into())).unwrap();
        // No query set yet: the keyframe is skipped and counted.
        s.on_notice(notice(5, 0), t0);
        assert_eq!(s.next_ready(t0), None);
        assert_eq!((s.counters.keyframes_no_queries, s.pending_len()), (1, 0));

        s.on_queries(QuerySet::new(3, &["electronics", "unicorn"]).unwrap());
        s.on_table(1, table());
        // The notice arrives before its truth: it waits, then is answered.
        s.on_notice(notice(5, 1), t0);
        assert_eq!(s.next_ready(ms(10)), None);
        s.on_truth(truth(5, 1));
        let job = s.next_ready(ms(20)).unwrap();
        assert_eq!(
            (job.header.frame_id, job.header.stream_id, job.header.run_id, job.header.query_set_version),
            (1, 5, 9, 3)
        );
        assert_eq!((job.header.mask_width_px, job.header.mask_height_px, job.header.mask_count), (W, H, 2));
        assert_eq!(job.payload_len, (W * H * 2) as usize);
        let mut payload = vec![0u8; job.payload_len];
        s.fill(&job, &mut payload).unwrap();
        let (electronics, unicorn) = payload.split_at((W * H) as usize);
        for (i, (e, u)) in electronics.iter().zip(unicorn).enumerate() {
            if is_laptop(i) {
                assert!(*e > 150, "laptop pixel {i}: {e}");
            } else {
                assert!(*e <= 52, "wall pixel {i}: {e}");
            }
            assert!(*u <= 52, "unknown query pixel {i}: {u}");
        }

        // A notice whose truth never comes times out.
        s.on_notice(notice(5, 7), ms(30));
        assert_eq!(s.next_ready(ms(100)), None);
        assert_eq!(s.next_ready(ms(130)), None);
        assert_eq!((s.counters.keyframes_no_truth, s.pending_len()), (1, 0));

        // A notice for a frame older than truths already held is given up at once.
        s.on_truth(truth(5, 10));
        s.on_notice(notice(5, 8), ms(140));
        assert_eq!(s.next_ready(ms(140)), None);
        assert_eq!(s.counters.keyframes_truth_gone, 1);

        // The ring is bounded: the oldest truths go.
        for f in 11..20 {
            s.on_truth(truth(5, f));
        }
        assert_eq!(s.truths_len(), 4);
        assert_eq!(s.counters.truths_evicted, 11 - 4);

        // Truth naming an unknown object table: waits, then counted.
        let mut t = truth(6, 1);
        t.header.object_table_version = 42;
        s.on_truth(t);
        s.on_notice(notice(6, 1), ms(200));
        assert_eq!(s.next_ready(ms(250)), None);
        assert_eq!(s.next_ready(ms(300)), None);
        assert_eq!(s.counters.keyframes_no_table, 1);

        // The frame header disagrees with the truth on the size.
        s.on_truth(truth(7, 1));
        s.on_frame(&FrameHeader {
            stream_id: 7,
            frame_id: 1,
            width_px: W * 2,
            height_px: H,
            ..FrameHeader::default()
        });
        s.on_notice(notice(7, 1), ms(300));
        assert_eq!(s.next_ready(ms(300)), None);
        assert_eq!(s.counters.keyframes_size_mismatch, 1);

        // Bounded pending list: the oldest notice is dropped.
        for f in 100..104 {
            s.on_notice(notice(8, f), ms(400));
        }
        assert_eq!((s.pending_len(), s.counters.keyframes_pending_overflow), (3, 1));

        // Invalid layouts are ignored and counted.
        s.on_notice(KeyframeNotice { layout_version: 99, ..notice(8, 1) }, ms(400));
        s.on_queries(QuerySet { layout_version: 99, ..QuerySet::default() });
        assert_eq!((s.counters.keyframes_invalid, s.counters.query_sets_invalid), (1, 1));
        assert_eq!(s.query_set().map(|q| q.version), Some(3));
    }
}
