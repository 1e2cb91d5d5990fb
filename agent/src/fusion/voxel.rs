//! The per-query voxel map (paper §3.1: back-projected detections, voxel-downsampled) and its
//! incremental clustering, under a hard memory bound.
//!
//! Each voxel accumulates the points that fell into it: their sum (→ centroid), count,
//! likelihood sum and the keyframes that saw it. [`IncrementalDbscan`] clusters the voxels at
//! their cell centres, which never move: were it to follow the centroids, every update of a
//! voxel would become a DBSCAN deletion plus insertion, and a deletion inside a large cluster
//! costs a rebuild of that cluster. With cell centres a keyframe costs one insertion per *new*
//! voxel and nothing for the rest; the summaries (centroid, box) use the true centroids. The
//! batch comparison (tests, benchmark) clusters the same cell centres.
//!
//! Memory bound (`max_voxels`, derived from a byte budget by the caller). Policy when an
//! insertion would exceed it, in order:
//! 1. evict *noise* voxels (in no cluster), least recently updated first;
//! 2. evict whole *finished* clusters (least recently updated first), after persisting their
//!    summaries in `retired`, so a cluster once reported is never lost;
//! 3. if neither frees room, refuse the new voxel (counted).
//!
//! Eviction works in batches (a fraction of the bound) so its scan is amortised.
//!
//! Cost per keyframe: voxels live in a slab indexed by a hash map from cell to slot; a small
//! direct-mapped cache of recent cell → slot pairs answers most lookups (a voxel is hit by
//! several mask rows in a row, and again by the next keyframe) without touching the large
//! table, whose probes are cache misses once the map outgrows the CPU caches.

use crate::cluster::{
    CellMap, ClusterEvent, ClusterPoints, DbscanParams, FastMap, IncrementalDbscan, PointId, floor_to_i64,
};

/// Entries of the cell → slot cache (32 bytes each).
const CACHE_SLOTS: usize = 4096;
/// An empty cache entry (slot `u32::MAX` never exists: the bound is checked below it).
const CACHE_EMPTY: ([i64; 3], u32) = ([0; 3], u32::MAX);

/// Cell equality compared field by field: the array comparison compiles to 16-byte loads of
/// keys just written as 8-byte words, a store-forwarding stall per point.
#[inline]
fn same_cell(a: &[i64; 3], b: &[i64; 3]) -> bool {
    a[0] == b[0] && a[1] == b[1] && a[2] == b[2]
}

/// The points of `run` with finite coordinates (the others are skipped).
fn finite(run: &[([f64; 3], f32)]) -> impl Iterator<Item = &([f64; 3], f32)> {
    run.iter().filter(|(p, _)| p.iter().all(|v| v.is_finite()))
}

/// Runs resolved to a slot, waiting to be applied: a FIFO of at most `AHEAD`.
#[derive(Default)]
struct Pending {
    ring: [(u32, usize, usize); AHEAD],
    head: usize,
    len: usize,
}

/// How many runs a resolved run waits (its voxel being prefetched) before it is applied.
const AHEAD: usize = 8;

impl Pending {
    /// Queues a run; returns the oldest one when the queue was full.
    #[inline]
    fn push(&mut self, run: (u32, usize, usize)) -> Option<(u32, usize, usize)> {
        let out = if self.len == AHEAD { self.pop() } else { None };
        self.ring[(self.head + self.len) % AHEAD] = run;
        self.len += 1;
        out
    }

    #[inline]
    fn pop(&mut self) -> Option<(u32, usize, usize)> {
        if self.len == 0 {
            return None;
        }
        let run = self.ring[self.head];
        self.head = (self.head + 1) % AHEAD;
        self.len -= 1;
        Some(run)
    }
}

/// Asks the CPU to fetch the cache lines of `*p` (a hint: no effect on results, never faults).
#[inline]
fn prefetch<T>(p: *const T) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        let bytes = p.cast::<i8>();
        // SAFETY: SSE is part of the x86-64 baseline, and a prefetch only hints the cache:
        // it never faults, whatever the address, and changes no program state.
        unsafe {
            _mm_prefetch::<_MM_HINT_T0>(bytes);
            _mm_prefetch::<_MM_HINT_T0>(bytes.wrapping_add(64));
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = p;
}

fn cache_index(key: &[i64; 3]) -> usize {
    let h = (key[0] as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (key[1] as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ (key[2] as u64).wrapping_mul(0x1656_67B1_9E37_79F9);
    (h >> 52) as usize % CACHE_SLOTS
}

/// Configuration of one voxel map.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VoxelConfig {
    /// Voxel edge, metres.
    pub voxel_m: f64,
    /// Most voxels held.
    pub max_voxels: usize,
    /// DBSCAN parameters.
    pub dbscan: DbscanParams,
    /// Observing keyframes remembered per voxel (first ones kept, later ones counted).
    pub max_observers: usize,
}

impl Default for VoxelConfig {
    fn default() -> Self {
        Self {
            voxel_m: 0.025,
            max_voxels: 200_000,
            dbscan: DbscanParams { eps_m: 0.06, min_points: 5 },
            max_observers: 8,
        }
    }
}

#[derive(Debug, Clone)]
struct Voxel {
    sum: [f64; 3],
    count: u32,
    likelihood_sum: f32,
    observers: Vec<u32>,
    /// `observers.last()` when `observers` is not empty: the per-point check reads this
    /// instead of the list (a cache miss per voxel and keyframe otherwise).
    last_observer: u32,
    point: PointId,
    last_update: u64,
}

impl Voxel {
    fn centroid(&self) -> [f64; 3] {
        let n = f64::from(self.count.max(1));
        [self.sum[0] / n, self.sum[1] / n, self.sum[2] / n]
    }
}

/// Summary of one cluster, what the later stages and status see.
#[derive(Debug, Clone, PartialEq)]
pub struct ClusterSummary {
    /// Stable cluster id.
    pub cluster_id: u64,
    /// Voxels in the cluster.
    pub voxels: usize,
    /// Points accumulated over those voxels.
    pub points: u64,
    /// Mean likelihood of the accumulated points, 0..=1.
    pub mean_likelihood: f32,
    /// Mean of the voxel centroids, world metres.
    pub centroid_m: [f64; 3],
    /// Axis-aligned box, world metres.
    pub min_m: [f64; 3],
    /// Axis-aligned box, world metres.
    pub max_m: [f64; 3],
    /// Keyframes that observed it (sorted, deduplicated).
    pub keyframes: Vec<u32>,
    /// Sequence number of the last update.
    pub last_update: u64,
}

/// Counters of one map.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct VoxelCounters {
    /// Points accumulated.
    pub points_added: u64,
    /// Voxels created.
    pub voxels_created: u64,
    /// Noise voxels evicted at the bound.
    pub evicted_noise: u64,
    /// Voxels evicted with their retired cluster.
    pub evicted_with_cluster: u64,
    /// Clusters retired (summary kept) at the bound.
    pub clusters_retired: u64,
    /// New voxels refused because nothing could be evicted.
    pub refused: u64,
}

/// One query's voxel map.
#[derive(Debug)]
pub struct VoxelMap {
    cfg: VoxelConfig,
    /// Cell → slot in `slots` (the live voxels).
    index: CellMap<u32>,
    slots: Vec<Voxel>,
    free_slots: Vec<u32>,
    /// Recent cell → slot pairs; valid until an eviction (which clears it).
    cache: Box<[([i64; 3], u32)]>,
    key_of_point: FastMap<PointId, [i64; 3]>,
    dbscan: IncrementalDbscan,
    /// Bumped by every change of the map (one per keyframe added).
    seq: u64,
    /// [`Self::summaries`] as of `seq`.
    summaries_cache: std::sync::Mutex<Option<(u64, Vec<ClusterSummary>)>>,
    /// Summaries of clusters evicted at the bound (kept; reported like live ones).
    pub retired: Vec<ClusterSummary>,
    /// Counters.
    pub counters: VoxelCounters,
}

impl VoxelMap {
    /// An empty map.
    pub fn new(cfg: VoxelConfig) -> Self {
        Self {
            dbscan: IncrementalDbscan::new(cfg.dbscan, 4096),
            cfg,
            index: CellMap::default(),
            slots: Vec::new(),
            free_slots: Vec::new(),
            cache: vec![CACHE_EMPTY; CACHE_SLOTS].into_boxed_slice(),
            key_of_point: FastMap::default(),
            seq: 0,
            summaries_cache: std::sync::Mutex::new(None),
            retired: Vec::new(),
            counters: VoxelCounters::default(),
        }
    }

    /// Voxels held.
    pub fn len(&self) -> usize {
        self.index.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.index.is_empty()
    }

    /// The bound.
    pub fn capacity(&self) -> usize {
        self.cfg.max_voxels
    }

    /// Approximate bytes per voxel including the clustering structure and hash overheads, used
    /// to turn a byte budget into `max_voxels`.
    pub fn bytes_per_voxel(max_observers: usize) -> usize {
        let voxel = std::mem::size_of::<Voxel>() + 4 * max_observers;
        // Slab voxel, index entry (key + slot), point → key map entry, DBSCAN point (40) + grid
        // slot (id and position, 32), ~1.5× for hash tables' spare capacity. (The slot cache is
        // a fixed 128 KiB per map.)
        (voxel + 32 + 8 + 24 + 40 + 32) * 3 / 2
    }

    fn centre(&self, key: &[i64; 3]) -> [f64; 3] {
        key.map(|k| (k as f64 + 0.5) * self.cfg.voxel_m)
    }

    /// Adds the points of one keyframe (world metres, likelihood 0..=1). Returns the ids of the
    /// clusters touched.
    ///
    /// Consecutive points (neighbouring pixels of a mask row) mostly fall into the same voxel,
    /// so each run of equal keys costs one lookup. A run whose voxel is found (or created)
    /// waits `AHEAD` runs before its points are added, its voxel prefetched meanwhile: the
    /// first touch of a voxel in a keyframe is a cache miss, and this overlaps them. Runs are
    /// still applied in order and their points one by one (and all pending runs before an
    /// eviction), so every sum, counter and eviction is exactly that of a per-point update.
    pub fn add_keyframe(&mut self, keyframe: u32, points: &[([f64; 3], f32)]) -> Vec<u64> {
        self.seq += 1;
        let seq = self.seq;
        let voxel_m = self.cfg.voxel_m;
        let key_of =
            |p: &[f64; 3]| p.iter().all(|v| v.is_finite()).then(|| p.map(|v| floor_to_i64(v / voxel_m)));
        let mut pending = Pending::default();
        let mut i = 0;
        // The key of `points[i]` when already computed (it ended the previous run).
        let mut next_key = None;
        while i < points.len() {
            let Some(key) = next_key.take().or_else(|| key_of(&points[i].0)) else {
                i += 1;
                continue;
            };
            // The run: the following points in the same voxel (non-finite ones, which are
            // skipped, do not end it).
            let start = i;
            let mut end = i + 1;
            while end < points.len() {
                match key_of(&points[end].0) {
                    Some(k) if !same_cell(&k, &key) => {
                        next_key = Some(k);
                        break;
                    }
                    _ => end += 1,
                }
            }
            i = end;
            let ci = cache_index(&key);
            let slot = match self.cache.get(ci) {
                Some(&(k, s)) if s != u32::MAX && same_cell(&k, &key) => s,
                _ => {
                    let s = match self.index.get(&key) {
                        Some(&s) => s,
                        None => {
                            if self.index.len() >= self.cfg.max_voxels {
                                // Eviction sees the map as a per-point update would.
                                while let Some((s, a, b)) = pending.pop() {
                                    self.apply(s, &points[a..b], keyframe, seq);
                                }
                                self.make_room();
                            }
                            if self.index.len() >= self.cfg.max_voxels {
                                self.counters.refused += finite(&points[start..end]).count() as u64;
                                continue;
                            }
                            let Some(s) = self.create(key, seq) else { continue };
                            s
                        }
                    };
                    if let Some(c) = self.cache.get_mut(ci) {
                        *c = (key, s);
                    }
                    s
                }
            };
            prefetch(self.slots.as_ptr().wrapping_add(slot as usize));
            if let Some((s, a, b)) = pending.push((slot, start, end)) {
                self.apply(s, &points[a..b], keyframe, seq);
            }
        }
        while let Some((s, a, b)) = pending.pop() {
            self.apply(s, &points[a..b], keyframe, seq);
        }
        self.dbscan.take_dirty()
    }

    /// Adds the (finite) points of one run to the voxel in `slot`.
    #[inline]
    fn apply(&mut self, slot: u32, run: &[([f64; 3], f32)], keyframe: u32, seq: u64) {
        let Some(v) = self.slots.get_mut(slot as usize) else { return };
        for (p, l) in finite(run) {
            for (s, x) in v.sum.iter_mut().zip(p) {
                *s += x;
            }
            v.count += 1;
            v.likelihood_sum += l.clamp(0.0, 1.0);
            v.last_update = seq;
            let last_is_this = !v.observers.is_empty() && v.last_observer == keyframe;
            if !last_is_this && v.observers.len() < self.cfg.max_observers {
                v.observers.push(keyframe);
                v.last_observer = keyframe;
            }
            self.counters.points_added += 1;
        }
    }

    /// A new, empty voxel at `key` (clustered at the cell centre); its slot.
    fn create(&mut self, key: [i64; 3], seq: u64) -> Option<u32> {
        let point = self.dbscan.insert(self.centre(&key));
        self.key_of_point.insert(point, key);
        let voxel = Voxel {
            sum: [0.0; 3],
            count: 0,
            likelihood_sum: 0.0,
            observers: Vec::new(),
            last_observer: 0,
            point,
            last_update: seq,
        };
        let slot = match self.free_slots.pop() {
            Some(s) => {
                *self.slots.get_mut(s as usize)? = voxel;
                s
            }
            None => {
                self.slots.push(voxel);
                u32::try_from(self.slots.len() - 1).ok()?
            }
        };
        self.index.insert(key, slot);
        self.counters.voxels_created += 1;
        Some(slot)
    }

    fn voxel(&self, key: &[i64; 3]) -> Option<&Voxel> {
        self.index.get(key).and_then(|&s| self.slots.get(s as usize))
    }

    /// Evicts voxels; the clustering rebuilds each affected cluster once.
    fn evict(&mut self, keys: &[[i64; 3]]) {
        let mut points = Vec::with_capacity(keys.len());
        for key in keys {
            if let Some(slot) = self.index.remove(key)
                && let Some(v) = self.slots.get_mut(slot as usize)
            {
                self.key_of_point.remove(&v.point);
                points.push(v.point);
                v.observers = Vec::new();
                self.free_slots.push(slot);
            }
        }
        // Cached slots of evicted cells would point at reused slots.
        self.cache.fill(CACHE_EMPTY);
        self.dbscan.remove_many(&points);
    }

    /// Frees about 5% of the bound by the documented policy.
    fn make_room(&mut self) {
        let target = (self.cfg.max_voxels / 20).max(1);
        // 1. Noise voxels, least recently updated first.
        let mut noise: Vec<(u64, [i64; 3])> = self
            .index
            .iter()
            .filter_map(|(k, &s)| Some((k, self.slots.get(s as usize)?)))
            .filter(|(_, v)| self.dbscan.label(v.point).is_none())
            .map(|(k, v)| (v.last_update, *k))
            .collect();
        noise.sort_unstable();
        let keys: Vec<[i64; 3]> = noise.into_iter().take(target).map(|(_, k)| k).collect();
        self.evict(&keys);
        self.counters.evicted_noise += keys.len() as u64;
        let mut freed = keys.len();
        // 2. Whole finished clusters, least recently updated first, summaries retired.
        // The order comes from one pass over the map (least recently updated first, the
        // smaller id on ties); each cluster is re-read just before its eviction, since
        // evicting a neighbour's border voxels may have changed it.
        let current = self.seq;
        let mut order: Vec<(u64, u64)> = self
            .dbscan
            .all_clusters()
            .iter()
            .filter_map(|pts| self.summarize(pts))
            .filter(|s| s.last_update < current)
            .map(|s| (s.last_update, s.cluster_id))
            .collect();
        order.sort_unstable();
        let mut order = order.into_iter();
        while freed < target {
            let Some((_, id)) = order.next() else { break };
            let Some(points) = self.dbscan.cluster(id) else { continue };
            let Some(summary) = self.summarize(&points) else { continue };
            let keys: Vec<[i64; 3]> = points
                .core
                .iter()
                .chain(&points.border)
                .filter_map(|p| self.key_of_point.get(p).copied())
                .collect();
            self.evict(&keys);
            self.counters.evicted_with_cluster += keys.len() as u64;
            freed += keys.len();
            self.counters.clusters_retired += 1;
            self.retired.push(summary);
        }
    }

    /// Summary of one live cluster.
    pub fn summary(&self, cluster_id: u64) -> Option<ClusterSummary> {
        let pts = self.dbscan.cluster(cluster_id)?;
        self.summarize(&pts)
    }

    /// The summary of a cluster's points.
    fn summarize(&self, pts: &ClusterPoints) -> Option<ClusterSummary> {
        let cluster_id = pts.cluster_id;
        let mut s = ClusterSummary {
            cluster_id,
            voxels: 0,
            points: 0,
            mean_likelihood: 0.0,
            centroid_m: [0.0; 3],
            min_m: [f64::INFINITY; 3],
            max_m: [f64::NEG_INFINITY; 3],
            keyframes: Vec::new(),
            last_update: 0,
        };
        let mut lsum = 0.0f64;
        for p in pts.core.iter().chain(&pts.border) {
            let Some(v) = self.key_of_point.get(p).and_then(|k| self.voxel(k)) else { continue };
            let c = v.centroid();
            s.voxels += 1;
            s.points += u64::from(v.count);
            lsum += f64::from(v.likelihood_sum);
            for (i, ci) in c.iter().enumerate() {
                s.centroid_m[i] += ci;
                s.min_m[i] = s.min_m[i].min(*ci);
                s.max_m[i] = s.max_m[i].max(*ci);
            }
            s.keyframes.extend(&v.observers);
            s.last_update = s.last_update.max(v.last_update);
        }
        if s.voxels == 0 {
            return None;
        }
        for c in &mut s.centroid_m {
            *c /= s.voxels as f64;
        }
        s.mean_likelihood = (lsum / s.points.max(1) as f64) as f32;
        // The box spans voxel centroids; widen by half a voxel so it covers the surfaces.
        let h = self.cfg.voxel_m / 2.0;
        s.min_m.iter_mut().for_each(|v| *v -= h);
        s.max_m.iter_mut().for_each(|v| *v += h);
        s.keyframes.sort_unstable();
        s.keyframes.dedup();
        Some(s)
    }

    /// Voxel centroids of a live cluster (empty when it is not live).
    pub fn cluster_voxels(&self, cluster_id: u64) -> Vec<[f64; 3]> {
        let Some(pts) = self.dbscan.cluster(cluster_id) else { return Vec::new() };
        pts.core
            .iter()
            .chain(&pts.border)
            .filter_map(|p| self.key_of_point.get(p).and_then(|k| self.voxel(k)).map(|v| v.centroid()))
            .collect()
    }

    /// Every live cluster's summary, by id.
    ///
    /// Computed in one pass over the map and cached until the map next changes: status,
    /// recording and the change filter ask for it several times between keyframes, and one
    /// pass costs about a millisecond per ten thousand voxels.
    pub fn summaries(&self) -> Vec<ClusterSummary> {
        let mut cache = self.summaries_cache.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        if let Some((seq, s)) = cache.as_ref()
            && *seq == self.seq
        {
            return s.clone();
        }
        let s: Vec<ClusterSummary> =
            self.dbscan.all_clusters().iter().filter_map(|pts| self.summarize(pts)).collect();
        *cache = Some((self.seq, s.clone()));
        s
    }

    /// Live clusters (cached like [`Self::summaries`]).
    pub fn cluster_count(&self) -> usize {
        self.summaries_cache
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .as_ref()
            .filter(|(seq, _)| *seq == self.seq)
            .map(|(_, s)| s.len())
            .unwrap_or_else(|| self.summaries().len())
    }

    /// Cluster events since the last call.
    pub fn drain_events(&mut self) -> Vec<ClusterEvent> {
        self.dbscan.drain_events()
    }

    /// Clustering positions (cell centres) and labels of every voxel (checks, benchmarks).
    pub fn clustered_points(&self) -> Vec<([f64; 3], Option<u64>)> {
        self.index
            .iter()
            .filter_map(|(k, &s)| {
                Some((self.centre(k), self.dbscan.label(self.slots.get(s as usize)?.point)))
            })
            .collect()
    }
}

#[cfg(test)]
mod tests;
