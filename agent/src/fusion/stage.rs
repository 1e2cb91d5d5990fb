//! The fusion stage as the mission runs it: keyframes wait in the [`Join`], detections are
//! checked and back-projected, each query's points go into its own [`VoxelMap`], and the
//! clusters that pass the filter (size, extent, mean likelihood) become object hypotheses.
//!
//! Memory: the configured byte budget is split evenly between the active queries' maps (each
//! map's voxel bound derives from it); the join holds at most `max_pending` keyframes (shared
//! with the archive and the recorder, not copied). Both fill levels are in status.
//!
//! Threads: a keyframe's queries are fused in parallel on `fusion.threads` threads (scoped, the
//! mission thread among them); each query's back-projection and map update touch only that
//! query's map, so the result is the same as fusing them one after the other.

use std::collections::HashMap;
use std::time::Instant;

use ipc_types::{ClusterStatus, CounterEntry, DetectionHeader, QueryFill, QuerySet, QueueFill};
use tracing::debug;

use super::FusionConfig;
use super::backproject::{BackprojectConfig, backproject_at};
use super::join::{Join, JoinConfig, JoinReject, Joined};
use super::views::{KeyframeStore, View};
use super::voxel::{ClusterSummary, VoxelConfig, VoxelMap};
use crate::cluster::DbscanParams;
use crate::keyframe::SharedKeyframe;

/// Most clusters listed in one status message (the control message is bounded); the rest are
/// counted in `clusters_total`.
pub const STATUS_MAX_CLUSTERS: usize = 200;

/// One query's share of a keyframe: its text, mask, map and back-projection buffer.
type Work<'a> = (&'a str, &'a [u8], &'a mut VoxelMap, &'a mut Vec<([f64; 3], f32)>);

/// The stage.
pub struct FusionStage {
    cfg: FusionConfig,
    join: Join,
    maps: HashMap<String, VoxelMap>,
    query_order: Vec<String>,
    /// Back-projection buffers, one per fusion thread.
    scratch: Vec<Vec<([f64; 3], f32)>>,
    store: KeyframeStore,
    /// Detections fused.
    pub detections_fused: u64,
}

impl FusionStage {
    /// A stage with no active query.
    pub fn new(cfg: FusionConfig) -> Self {
        let join = Join::new(JoinConfig {
            max_pending: cfg.join_max_pending,
            max_wait: std::time::Duration::from_secs_f64(cfg.join_max_wait_s),
            remember_joined: 256,
        });
        let store = KeyframeStore::new(cfg.views_max_keyframes, cfg.views_depth_decimation);
        Self {
            cfg,
            join,
            maps: HashMap::new(),
            query_order: Vec::new(),
            scratch: Vec::new(),
            store,
            detections_fused: 0,
        }
    }

    fn voxel_config(&self, queries: usize) -> VoxelConfig {
        let per_map = self.cfg.max_bytes / queries.max(1) as u64;
        VoxelConfig {
            voxel_m: self.cfg.voxel_m,
            max_voxels: (per_map / VoxelMap::bytes_per_voxel(8) as u64).max(1) as usize,
            dbscan: DbscanParams { eps_m: self.cfg.dbscan_eps_m, min_points: self.cfg.dbscan_min_points },
            max_observers: 8,
        }
    }

    /// Adopts a new query set: maps of queries still active are kept, others dropped.
    pub fn set_queries(&mut self, set: &QuerySet) {
        let texts = set.to_vec();
        let vc = self.voxel_config(texts.len());
        self.maps.retain(|k, _| texts.contains(k));
        for t in &texts {
            self.maps.entry(t.clone()).or_insert_with(|| VoxelMap::new(vc));
        }
        self.query_order = texts;
    }

    /// Starts a fresh run: every map is emptied.
    pub fn reset(&mut self) {
        let vc = self.voxel_config(self.query_order.len());
        for m in self.maps.values_mut() {
            *m = VoxelMap::new(vc);
        }
        self.store.clear();
    }

    /// A keyframe waits for its detection (only while queries are active: otherwise no
    /// detector answers).
    pub fn on_keyframe(&mut self, stream_id: u64, frame_id: u64, geometry: SharedKeyframe, now: Instant) {
        if !self.query_order.is_empty() {
            self.join.add_keyframe(stream_id, frame_id, geometry, now);
        }
    }

    /// The run stopped: keyframes still waiting for their detection are dropped (counted),
    /// so late detections cannot grow the stopped run's maps after its clusters were judged.
    pub fn end_run(&mut self) -> usize {
        self.join.clear()
    }

    /// Drops keyframes that waited too long.
    pub fn tick(&mut self, now: Instant) {
        self.join.expire(now);
    }

    /// Fuses one detection message; returns why it was refused.
    pub fn on_detection(
        &mut self,
        header: &DetectionHeader,
        payload: &[u8],
        queries: &QuerySet,
        now: Instant,
    ) -> Result<usize, JoinReject> {
        let joined = self.join_detection(header, payload, queries, now)?;
        Ok(self.fuse_joined(&joined, header, payload))
    }

    /// The join half of [`FusionStage::on_detection`]: the keyframe this detection belongs
    /// to, checked against the query set, without fusing it (a run waiting for its
    /// registration holds the pair and fuses it later with [`FusionStage::fuse_joined`]).
    pub fn join_detection(
        &mut self,
        header: &DetectionHeader,
        payload: &[u8],
        queries: &QuerySet,
        now: Instant,
    ) -> Result<Joined, JoinReject> {
        self.join.on_detection(header, payload.len(), queries.version, queries.len(), now)
    }

    /// The fusion half of [`FusionStage::on_detection`]: back-projects a joined keyframe's
    /// masks into the maps at `joined.world_from_camera`; returns the points fused.
    pub fn fuse_joined(&mut self, joined: &Joined, header: &DetectionHeader, payload: &[u8]) -> usize {
        let (mw, mh) = (header.mask_width_px, header.mask_height_px);
        let mask_len = mw as usize * mh as usize;
        let bp = BackprojectConfig {
            likelihood_threshold: self.cfg.likelihood_threshold,
            min_depth_m: self.cfg.min_depth_m,
            max_depth_m: self.cfg.max_depth_m,
        };
        let kf = joined.keyframe.keyframe_index;
        // Each query's map is independent: split the queries over the worker threads (the
        // mission thread is one of them), each with its own scratch buffer.
        let mut work: Vec<Work<'_>> = Vec::new();
        let threads = self.cfg.threads.clamp(1, self.query_order.len().max(1));
        if self.scratch.len() < self.query_order.len() {
            self.scratch.resize_with(self.query_order.len(), Vec::new);
        }
        let mut maps: Vec<(&String, &mut VoxelMap)> = self.maps.iter_mut().collect();
        let mut scratch = self.scratch.iter_mut();
        for (i, text) in self.query_order.iter().enumerate() {
            let Some(mask) = payload.get(i * mask_len..(i + 1) * mask_len) else { break };
            let Some(pos) = maps.iter().position(|(q, _)| *q == text) else { continue };
            let (q, map) = maps.swap_remove(pos);
            let Some(buf) = scratch.next() else { break };
            work.push((q.as_str(), mask, map, buf));
        }
        let (geometry, pose) = (&*joined.keyframe, &joined.world_from_camera);
        let fuse_one = |(text, mask, map, buf): Work<'_>| {
            buf.clear();
            backproject_at(geometry, pose, mask, mw, mh, &bp, buf);
            let touched = map.add_keyframe(kf, buf);
            debug!(query = %text, points = buf.len(), clusters_touched = touched.len(), "fused");
            buf.len()
        };
        let points: usize = if threads <= 1 || work.len() <= 1 {
            work.into_iter().map(fuse_one).sum()
        } else {
            // Round-robin the queries over the threads; the mission thread takes share 0.
            let mut shares: Vec<Vec<_>> = (0..threads).map(|_| Vec::new()).collect();
            for (k, w) in work.into_iter().enumerate() {
                shares[k % threads].push(w);
            }
            std::thread::scope(|s| {
                let mut shares = shares.into_iter();
                let mine = shares.next().unwrap_or_default();
                let handles: Vec<_> = shares
                    .map(|share| s.spawn(move || share.into_iter().map(fuse_one).sum::<usize>()))
                    .collect();
                let own: usize = mine.into_iter().map(fuse_one).sum();
                own + handles.into_iter().map(|h| h.join().unwrap_or(0)).sum::<usize>()
            })
        };
        // The keyframe observed something: keep what its views need.
        self.store.add(&joined.keyframe, &joined.world_from_camera);
        self.detections_fused += 1;
        points
    }

    /// Whether a cluster passes the hypothesis filter.
    pub fn passes_filter(&self, s: &ClusterSummary) -> bool {
        let extent = (0..3).map(|i| s.max_m[i] - s.min_m[i]).fold(0.0, f64::max);
        s.voxels >= self.cfg.min_cluster_voxels
            && extent <= self.cfg.max_cluster_extent_m
            && s.mean_likelihood >= self.cfg.min_mean_likelihood
    }

    /// The object hypotheses: live and retired clusters of every query that pass the filter.
    pub fn hypotheses(&self) -> Vec<(String, ClusterSummary, bool)> {
        let mut out = Vec::new();
        for q in &self.query_order {
            let Some(m) = self.maps.get(q) else { continue };
            for s in m.summaries() {
                if self.passes_filter(&s) {
                    out.push((q.clone(), s, false));
                }
            }
            for s in &m.retired {
                if self.passes_filter(s) {
                    out.push((q.clone(), s.clone(), true));
                }
            }
        }
        out
    }

    /// One object hypothesis of `query`, live or retired, when it passes the filter: what
    /// [`Self::hypotheses`] holds for it, without summarising every other cluster.
    pub fn hypothesis(&self, query: &str, cluster_id: u64) -> Option<ClusterSummary> {
        let m = self.maps.get(query)?;
        m.summary(cluster_id)
            .or_else(|| m.retired.iter().find(|s| s.cluster_id == cluster_id).cloned())
            .filter(|s| self.passes_filter(s))
    }

    /// Voxel centroids of a live cluster of `query` (empty for retired or unknown clusters).
    pub fn cluster_voxels(&self, query: &str, cluster_id: u64) -> Vec<[f64; 3]> {
        self.maps.get(query).map_or_else(Vec::new, |m| m.cluster_voxels(cluster_id))
    }

    /// The voxel map of an active query (benchmarks and checks read its clustering).
    pub fn map(&self, query: &str) -> Option<&VoxelMap> {
        self.maps.get(query)
    }

    /// Join counters as named entries.
    pub fn counters(&self) -> Vec<CounterEntry> {
        let c = &self.join.counters;
        let mut v = vec![
            CounterEntry { name: "join_keyframes".into(), count: c.keyframes },
            CounterEntry { name: "join_joined".into(), count: c.joined },
            CounterEntry { name: "join_expired".into(), count: c.expired },
            CounterEntry { name: "join_evicted".into(), count: c.evicted },
            CounterEntry { name: "join_dropped_run_ended".into(), count: c.dropped_run_ended },
            CounterEntry { name: "detections_fused".into(), count: self.detections_fused },
        ];
        for (k, r) in JoinReject::ALL.iter().enumerate() {
            v.push(CounterEntry { name: format!("detection_rejected_{}", r.name()), count: c.rejected[k] });
        }
        v
    }

    /// The views of one hypothesis (keyframes still in the store that observed it, with its
    /// occlusion-checked box in each).
    pub fn views(&self, summary: &ClusterSummary) -> Vec<View> {
        self.store.views(summary, self.cfg.views_occlusion_margin_m, 0.5)
    }

    /// Fill of the keyframe store: held, bound, evicted.
    pub fn store_fill(&self) -> QueueFill {
        QueueFill::new(
            "view_keyframe_store",
            self.store.len() as u64,
            self.store.capacity() as u64,
            self.store.evicted,
        )
    }

    /// Fill of the join buffer (keyframes waiting for their detection), evictions at its bound
    /// as its drops.
    pub fn join_fill(&self) -> QueueFill {
        QueueFill::new(
            "join_pending_keyframes",
            self.join.len() as u64,
            self.join.capacity() as u64,
            self.join.counters.evicted,
        )
    }

    /// Per-query fill levels.
    pub fn query_fill(&self) -> Vec<QueryFill> {
        self.query_order
            .iter()
            .filter_map(|q| {
                let m = self.maps.get(q)?;
                Some(QueryFill {
                    query: q.clone(),
                    voxels: m.len() as u64,
                    voxel_capacity: m.capacity() as u64,
                    clusters: m.cluster_count() as u64,
                    retired_clusters: m.retired.len() as u64,
                    evicted_noise_voxels: m.counters.evicted_noise,
                    refused_voxels: m.counters.refused,
                    bytes: (m.len() * VoxelMap::bytes_per_voxel(8)) as u64,
                })
            })
            .collect()
    }

    /// Hypotheses as status entries (largest first, at most [`STATUS_MAX_CLUSTERS`]) and the
    /// total count.
    pub fn cluster_status(&self, run_id: u64) -> (Vec<ClusterStatus>, u64) {
        self.cluster_page(run_id, None, 0, STATUS_MAX_CLUSTERS)
    }

    /// One page of hypotheses (largest first), optionally of one query, and the total.
    pub fn cluster_page(
        &self,
        run_id: u64,
        query: Option<&str>,
        offset: usize,
        limit: usize,
    ) -> (Vec<ClusterStatus>, u64) {
        let mut all: Vec<ClusterStatus> = self
            .hypotheses()
            .into_iter()
            .filter(|(q, _, _)| query.is_none_or(|want| want == q))
            .map(|(query, s, retired)| ClusterStatus {
                cluster_id: s.cluster_id,
                run_id,
                query,
                voxels: s.voxels as u64,
                points: s.points,
                mean_likelihood: s.mean_likelihood,
                centroid_m: s.centroid_m,
                min_m: s.min_m,
                max_m: s.max_m,
                keyframes: s.keyframes.len() as u64,
                state: ipc_types::ChangeState::Candidate,
                retired,
                likelihood: f32::NAN,
                local_likelihood: f32::NAN,
                prefilter_score: f32::NAN,
                prefilter: String::new(),
                decided_by: String::new(),
                vlm_votes: [0, 0],
                reason: String::new(),
            })
            .collect();
        let total = all.len() as u64;
        all.sort_by(|a, b| b.voxels.cmp(&a.voxels).then(a.cluster_id.cmp(&b.cluster_id)));
        let page = all.into_iter().skip(offset).take(limit).collect();
        (page, total)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::keyframe::KeyframeGeometry;

    fn keyframe(index: u32) -> SharedKeyframe {
        SharedKeyframe::new(KeyframeGeometry::flat_wall(index, 1500))
    }

    #[test]
    fn a_detected_patch_becomes_a_hypothesis_and_garbage_is_refused() {
        let mut stage = FusionStage::new(FusionConfig::default());
        let queries = QuerySet::new(1, &["trash", "dishes"]).unwrap();
        stage.set_queries(&queries);
        let t0 = Instant::now();
        stage.on_keyframe(7, 1, keyframe(0), t0);
        // Query 0: a 20×20 px patch at 0.9 likelihood; query 1: nothing above threshold.
        let (mw, mh) = (80u32, 60u32);
        let mut payload = vec![0u8; (mw * mh * 2) as usize];
        for v in 20..30 {
            for u in 30..40 {
                payload[(v * mw + u) as usize] = 230;
            }
        }
        let header = DetectionHeader {
            frame_id: 1,
            stream_id: 7,
            query_set_version: 1,
            mask_width_px: mw,
            mask_height_px: mh,
            mask_count: 2,
            ..DetectionHeader::default()
        };
        let points = stage.on_detection(&header, &payload, &queries, t0).unwrap();
        assert_eq!(points, 100);
        let hyps = stage.hypotheses();
        assert_eq!(hyps.len(), 1, "{hyps:?}");
        let (q, s, retired) = &hyps[0];
        assert_eq!(q, "trash");
        assert!(!retired);
        assert!((s.centroid_m[2] - 1.5).abs() < 0.03, "{s:?}");
        assert!((s.mean_likelihood - 230.0 / 255.0).abs() < 1e-3);
        assert_eq!(stage.hypothesis("trash", s.cluster_id).as_ref(), Some(s));
        assert_eq!(stage.hypothesis("trash", s.cluster_id + 1000), None);
        // The same detection again is a duplicate; one for an unknown frame is unmatched.
        assert_eq!(stage.on_detection(&header, &payload, &queries, t0), Err(JoinReject::Duplicate));
        let other = DetectionHeader { frame_id: 99, ..header };
        assert_eq!(stage.on_detection(&other, &payload, &queries, t0), Err(JoinReject::Unmatched));
        let views = stage.views(s);
        assert_eq!(views.len(), 1, "{views:?}");
        assert_eq!(views[0].keyframe_index, 0);
        let (status, total) = stage.cluster_status(5);
        assert_eq!(total, 1);
        assert_eq!(status[0].run_id, 5);
        assert_eq!(stage.query_fill().len(), 2);
    }
}
