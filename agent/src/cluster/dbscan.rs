//! Incremental DBSCAN over voxel positions, maintained as voxels are inserted and evicted
//! instead of being recomputed from scratch per keyframe.
//!
//! Definitions (those of batch DBSCAN and of Open3D's `cluster_dbscan`): the neighbourhood of
//! a point is every point within `eps` (inclusive), itself included; a point is *core* when its
//! neighbourhood has at least `min_points` points; core points within `eps` of each other are
//! connected, and a cluster is a connected component of core points plus the *border* points
//! (non-core points within `eps` of one of its cores). A border point near several clusters
//! joins the one with the smallest cluster id (batch DBSCAN's choice depends on visiting
//! order, so any bordering cluster is correct). Everything else is noise.
//!
//! Cost. A uniform hash grid with cell size `eps` answers neighbourhood queries from the 27
//! cells around a point. Inserting a point updates the counts of its neighbours; every point
//! that becomes core is joined to the components of its core neighbours (components merge
//! small-into-large, so relabelling is amortised O(log n) per point). Removing a point may
//! demote neighbours and split their component: only the affected components are rebuilt, by
//! a search over their own core points. The work is proportional to the neighbourhoods and
//! components touched, never to the whole map.
//!
//! Cluster ids are stable: a merge keeps the older (smaller) id and reports the merge; a split
//! keeps the id on the largest part and gives the others new ids. [`ClusterEvent`]s say what
//! happened since the caller last drained them.

use std::collections::VecDeque;

use super::hash::{CellMap, FastMap, FastSet};

/// `x.floor() as i64`, saturating, NaN → 0, without a libm call (x86-64's baseline has no
/// rounding instruction, and this runs once per coordinate of every fused point).
#[inline]
pub fn floor_to_i64(x: f64) -> i64 {
    let t = x as i64;
    if (t as f64) > x { t.saturating_sub(1) } else { t }
}

/// Index of a point in the structure (stable while the point exists).
pub type PointId = u32;

/// DBSCAN parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DbscanParams {
    /// Neighbourhood radius, metres.
    pub eps_m: f64,
    /// Points (the point itself included) a neighbourhood needs for its centre to be core.
    pub min_points: u32,
}

/// What happened to cluster ids.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClusterEvent {
    /// A new cluster appeared.
    Created(u64),
    /// Cluster `absorbed` merged into the older cluster `into`.
    Merged {
        /// The younger id, gone now.
        absorbed: u64,
        /// The surviving (older) id.
        into: u64,
    },
    /// Cluster `from` lost a part, which became the new cluster `new`.
    Split {
        /// The id kept by the largest part.
        from: u64,
        /// The id of the split-off part.
        new: u64,
    },
    /// Cluster lost all its core points.
    Dissolved(u64),
}

#[derive(Debug, Clone)]
struct Point {
    pos: [f64; 3],
    /// Points within eps, itself included.
    count: u32,
    /// Component, for core points.
    comp: Option<u32>,
}

#[derive(Debug, Clone)]
struct Component {
    cluster_id: u64,
    /// Core points (may hold stale entries of demoted or removed points until a rebuild).
    members: Vec<PointId>,
}

/// The incremental clustering.
#[derive(Debug)]
pub struct IncrementalDbscan {
    params: DbscanParams,
    eps2: f64,
    points: Vec<Option<Point>>,
    free_points: Vec<PointId>,
    /// Points per cell, with their positions so that a neighbourhood query reads contiguous
    /// memory and touches only the points actually within eps.
    grid: CellMap<Vec<(PointId, [f64; 3])>>,
    comps: Vec<Option<Component>>,
    free_comps: Vec<u32>,
    next_cluster_id: u64,
    live: usize,
    events: VecDeque<ClusterEvent>,
    max_events: usize,
    /// Events dropped because the caller did not drain them (bounded log).
    pub events_dropped: u64,
    dirty: FastSet<u64>,
    /// Reused buffers of `insert` and `make_core` (no allocation per insertion).
    scratch_nbrs: Vec<PointId>,
    scratch_cores: Vec<PointId>,
    scratch_core_nbrs: Vec<PointId>,
    scratch_comps: Vec<u32>,
}

/// A cluster as extracted: its id and its points (core first, then border).
#[derive(Debug, Clone, PartialEq)]
pub struct ClusterPoints {
    /// Stable cluster id.
    pub cluster_id: u64,
    /// Core points.
    pub core: Vec<PointId>,
    /// Border points assigned to this cluster.
    pub border: Vec<PointId>,
}

impl IncrementalDbscan {
    /// An empty structure. `max_events` bounds the undrained event log (oldest dropped first).
    pub fn new(params: DbscanParams, max_events: usize) -> Self {
        Self {
            params,
            eps2: params.eps_m * params.eps_m,
            points: Vec::new(),
            free_points: Vec::new(),
            grid: CellMap::default(),
            comps: Vec::new(),
            free_comps: Vec::new(),
            next_cluster_id: 1,
            live: 0,
            events: VecDeque::new(),
            max_events: max_events.max(1),
            events_dropped: 0,
            dirty: FastSet::default(),
            scratch_nbrs: Vec::new(),
            scratch_cores: Vec::new(),
            scratch_core_nbrs: Vec::new(),
            scratch_comps: Vec::new(),
        }
    }

    /// Parameters.
    pub fn params(&self) -> DbscanParams {
        self.params
    }

    /// Points held.
    pub fn len(&self) -> usize {
        self.live
    }

    /// True when no point is held.
    pub fn is_empty(&self) -> bool {
        self.live == 0
    }

    /// Position of a point.
    pub fn position(&self, id: PointId) -> Option<[f64; 3]> {
        self.point(id).map(|p| p.pos)
    }

    fn point(&self, id: PointId) -> Option<&Point> {
        self.points.get(id as usize).and_then(Option::as_ref)
    }

    fn point_mut(&mut self, id: PointId) -> Option<&mut Point> {
        self.points.get_mut(id as usize).and_then(Option::as_mut)
    }

    fn cell_of(&self, pos: &[f64; 3]) -> [i64; 3] {
        pos.map(|v| floor_to_i64(v / self.params.eps_m))
    }

    /// Points within eps of `pos` (inclusive), excluding `skip`. Cells are visited in a fixed
    /// order and each cell's points in insertion order, so the order of the result (which
    /// decides the order of merges and cluster ids) depends only on the operations so far.
    /// A neighbouring cell whose box lies beyond eps is skipped without a lookup; its distance
    /// is underestimated by a margin far above rounding error, so no point within eps is missed.
    fn neighbours(&self, pos: &[f64; 3], skip: Option<PointId>, out: &mut Vec<PointId>) {
        out.clear();
        let eps = self.params.eps_m;
        let c = self.cell_of(pos);
        // gap2[a][d + 1]: squared distance along axis `a` from `pos` to cell `c[a] + d`.
        let mut gap2 = [[0.0f64; 3]; 3];
        for (a, g) in gap2.iter_mut().enumerate() {
            let slack = 1e-9 * (pos[a].abs() + eps);
            let below = (pos[a] - c[a] as f64 * eps - slack).max(0.0);
            let above = ((c[a] + 1) as f64 * eps - pos[a] - slack).max(0.0);
            *g = [below * below, 0.0, above * above];
        }
        for dx in -1..=1i64 {
            let gx = gap2[0][(dx + 1) as usize];
            if gx > self.eps2 {
                continue;
            }
            for dy in -1..=1i64 {
                let gxy = gx + gap2[1][(dy + 1) as usize];
                if gxy > self.eps2 {
                    continue;
                }
                for dz in -1..=1i64 {
                    if gxy + gap2[2][(dz + 1) as usize] > self.eps2 {
                        continue;
                    }
                    let Some(entries) = self.grid.get(&[c[0] + dx, c[1] + dy, c[2] + dz]) else {
                        continue;
                    };
                    for &(id, q) in entries {
                        if Some(id) == skip {
                            continue;
                        }
                        let d = [q[0] - pos[0], q[1] - pos[1], q[2] - pos[2]];
                        if d[0] * d[0] + d[1] * d[1] + d[2] * d[2] <= self.eps2 {
                            out.push(id);
                        }
                    }
                }
            }
        }
    }

    fn is_core_count(&self, count: u32) -> bool {
        count >= self.params.min_points
    }

    fn push_event(&mut self, e: ClusterEvent) {
        if self.events.len() >= self.max_events {
            self.events.pop_front();
            self.events_dropped += 1;
        }
        self.events.push_back(e);
    }

    /// Takes the events since the last call.
    pub fn drain_events(&mut self) -> Vec<ClusterEvent> {
        self.events.drain(..).collect()
    }

    /// Cluster ids whose points changed since the last call (created, grown, merged, split).
    pub fn take_dirty(&mut self) -> Vec<u64> {
        let mut v: Vec<u64> = self.dirty.drain().collect();
        v.sort_unstable();
        v
    }

    fn new_comp(&mut self, members: Vec<PointId>, cluster_id: u64) -> u32 {
        let comp = Component { cluster_id, members };
        let idx = match self.free_comps.pop() {
            Some(i) => {
                self.comps[i as usize] = Some(comp);
                i
            }
            None => {
                self.comps.push(Some(comp));
                (self.comps.len() - 1) as u32
            }
        };
        let ids = self.comps[idx as usize].as_ref().map(|c| c.members.clone()).unwrap_or_default();
        for id in ids {
            if let Some(p) = self.point_mut(id) {
                p.comp = Some(idx);
            }
        }
        self.dirty.insert(cluster_id);
        idx
    }

    fn fresh_cluster_id(&mut self) -> u64 {
        let id = self.next_cluster_id;
        self.next_cluster_id += 1;
        id
    }

    /// Inserts a point; returns its id.
    pub fn insert(&mut self, pos: [f64; 3]) -> PointId {
        let mut nbrs = std::mem::take(&mut self.scratch_nbrs);
        self.neighbours(&pos, None, &mut nbrs);
        let cell = self.cell_of(&pos);
        let point = Point { pos, count: nbrs.len() as u32 + 1, comp: None };
        let id = match self.free_points.pop() {
            Some(i) => {
                self.points[i as usize] = Some(point);
                i
            }
            None => {
                self.points.push(Some(point));
                (self.points.len() - 1) as PointId
            }
        };
        self.grid.entry(cell).or_default().push((id, pos));
        self.live += 1;

        let min = self.params.min_points;
        let mut new_cores = std::mem::take(&mut self.scratch_cores);
        new_cores.clear();
        let mut last_dirty = None;
        for &q in &nbrs {
            if let Some(p) = self.points.get_mut(q as usize).and_then(Option::as_mut) {
                p.count += 1;
                if p.count == min {
                    new_cores.push(q);
                }
                // The new point borders this point's cluster (neighbours mostly share one).
                if let Some(comp) = p.comp.and_then(|c| self.comps[c as usize].as_ref())
                    && last_dirty != Some(comp.cluster_id)
                {
                    self.dirty.insert(comp.cluster_id);
                    last_dirty = Some(comp.cluster_id);
                }
            }
        }
        for &c in &new_cores {
            self.make_core(c);
        }
        self.scratch_cores = new_cores;
        // The new point last: its neighbourhood is `nbrs` (the grid has not changed since,
        // and the point itself is excluded), so it is not searched again.
        if self.is_core_count(nbrs.len() as u32 + 1) {
            self.join_core(id, &nbrs);
        }
        self.scratch_nbrs = nbrs;
        id
    }

    /// Joins a point that just became core to its core neighbours' components.
    fn make_core(&mut self, id: PointId) {
        let Some(pos) = self.point(id).map(|p| p.pos) else { return };
        let mut nbrs = std::mem::take(&mut self.scratch_core_nbrs);
        self.neighbours(&pos, Some(id), &mut nbrs);
        self.join_core(id, &nbrs);
        self.scratch_core_nbrs = nbrs;
    }

    /// [`Self::make_core`] given the point's neighbours (itself excluded).
    fn join_core(&mut self, id: PointId, nbrs: &[PointId]) {
        let mut comps = std::mem::take(&mut self.scratch_comps);
        comps.clear();
        comps.extend(nbrs.iter().filter_map(|&q| self.point(q).and_then(|p| p.comp)));
        comps.sort_unstable();
        comps.dedup();
        match comps.len() {
            0 => {
                let cid = self.fresh_cluster_id();
                self.new_comp(vec![id], cid);
                self.push_event(ClusterEvent::Created(cid));
            }
            _ => {
                // Merge into the largest component; the surviving cluster id is the oldest.
                let target = comps
                    .iter()
                    .copied()
                    .max_by_key(|&c| self.comps[c as usize].as_ref().map_or(0, |k| k.members.len()))
                    .unwrap_or(comps[0]);
                let oldest = comps
                    .iter()
                    .filter_map(|&c| self.comps[c as usize].as_ref().map(|k| k.cluster_id))
                    .min()
                    .unwrap_or(0);
                for &c in &comps {
                    if c == target {
                        continue;
                    }
                    let Some(absorbed) = self.comps[c as usize].take() else { continue };
                    self.free_comps.push(c);
                    for &m in &absorbed.members {
                        if let Some(p) = self.point_mut(m)
                            && p.comp == Some(c)
                        {
                            p.comp = Some(target);
                        }
                    }
                    if let Some(t) = self.comps[target as usize].as_mut() {
                        t.members.extend(absorbed.members);
                    }
                    self.dirty.remove(&absorbed.cluster_id);
                    let into = oldest;
                    if absorbed.cluster_id != into {
                        self.push_event(ClusterEvent::Merged { absorbed: absorbed.cluster_id, into });
                    }
                }
                let mut renamed = None;
                if let Some(t) = self.comps[target as usize].as_mut() {
                    if t.cluster_id != oldest {
                        renamed = Some(t.cluster_id);
                        t.cluster_id = oldest;
                    }
                    t.members.push(id);
                }
                if let Some(absorbed) = renamed {
                    self.dirty.remove(&absorbed);
                    self.push_event(ClusterEvent::Merged { absorbed, into: oldest });
                }
                if let Some(p) = self.point_mut(id) {
                    p.comp = Some(target);
                }
                self.dirty.insert(oldest);
            }
        }
        self.scratch_comps = comps;
    }

    /// Removes a point. Neighbours may lose core status and clusters may split.
    pub fn remove(&mut self, id: PointId) -> bool {
        self.remove_many(&[id]) == 1
    }

    /// Removes several points, then rebuilds each affected component once (evicting a whole
    /// region costs one rebuild, not one per point). Returns how many were present.
    pub fn remove_many(&mut self, ids: &[PointId]) -> usize {
        let mut affected: Vec<u32> = Vec::new();
        let mut removed = 0;
        let mut nbrs = Vec::new();
        let min = self.params.min_points;
        for &id in ids {
            let Some(p) = self.points.get_mut(id as usize).and_then(Option::take) else { continue };
            removed += 1;
            self.free_points.push(id);
            self.live -= 1;
            let key = self.cell_of(&p.pos);
            if let Some(cell) = self.grid.get_mut(&key) {
                cell.retain(|&(q, _)| q != id);
                if cell.is_empty() {
                    self.grid.remove(&key);
                }
            }
            affected.extend(p.comp);
            self.neighbours(&p.pos, None, &mut nbrs);
            for &q in &nbrs {
                if let Some(qp) = self.point_mut(q) {
                    let was_core = qp.count >= min;
                    qp.count -= 1;
                    if was_core && qp.count < min {
                        // Demoted: leaves its component (the rebuild drops it from members).
                        if let Some(c) = qp.comp.take() {
                            affected.push(c);
                        }
                    } else if let Some(c) = qp.comp {
                        // Still core, but its component may have lost a border point.
                        if let Some(comp) = self.comps[c as usize].as_ref() {
                            let cid = comp.cluster_id;
                            self.dirty.insert(cid);
                        }
                    }
                }
            }
        }
        affected.sort_unstable();
        affected.dedup();
        for c in affected {
            self.rebuild(c);
        }
        removed
    }

    /// Recomputes one component after removals: its remaining core points may now form several
    /// connected parts.
    fn rebuild(&mut self, c: u32) {
        let Some(comp) = self.comps[c as usize].take() else { return };
        let min = self.params.min_points;
        let mut alive: Vec<PointId> = comp
            .members
            .iter()
            .copied()
            .filter(|&m| self.point(m).is_some_and(|p| p.count >= min && p.comp == Some(c)))
            .collect();
        alive.sort_unstable();
        alive.dedup();
        if alive.is_empty() {
            self.free_comps.push(c);
            self.push_event(ClusterEvent::Dissolved(comp.cluster_id));
            self.dirty.insert(comp.cluster_id);
            return;
        }
        // Connected parts by breadth-first search among this component's core points.
        let in_comp: FastSet<PointId> = alive.iter().copied().collect();
        let mut seen: FastSet<PointId> = FastSet::default();
        let mut parts: Vec<Vec<PointId>> = Vec::new();
        let mut nbrs = Vec::new();
        for &start in &alive {
            if !seen.insert(start) {
                continue;
            }
            let mut part = vec![start];
            let mut queue = VecDeque::from([start]);
            while let Some(u) = queue.pop_front() {
                let Some(pos) = self.point(u).map(|p| p.pos) else { continue };
                self.neighbours(&pos, Some(u), &mut nbrs);
                for &v in &nbrs {
                    if in_comp.contains(&v) && seen.insert(v) {
                        part.push(v);
                        queue.push_back(v);
                    }
                }
            }
            parts.push(part);
        }
        parts.sort_by_key(|p| std::cmp::Reverse(p.len()));
        let mut parts = parts.into_iter();
        if let Some(first) = parts.next() {
            // The largest part keeps the slot and the id.
            self.comps[c as usize] = Some(Component { cluster_id: comp.cluster_id, members: first });
            self.dirty.insert(comp.cluster_id);
        }
        for part in parts {
            let new = self.fresh_cluster_id();
            self.new_comp(part, new);
            self.push_event(ClusterEvent::Split { from: comp.cluster_id, new });
        }
    }

    /// The cluster id of a point: its component's for a core point, the smallest bordering
    /// cluster's for a border point, `None` for noise.
    pub fn label(&self, id: PointId) -> Option<u64> {
        let p = self.point(id)?;
        if let Some(c) = p.comp {
            return self.comps[c as usize].as_ref().map(|k| k.cluster_id);
        }
        let mut nbrs = Vec::new();
        self.neighbours(&p.pos, Some(id), &mut nbrs);
        nbrs.iter()
            .filter_map(|&q| self.point(q).and_then(|qp| qp.comp))
            .filter_map(|c| self.comps[c as usize].as_ref().map(|k| k.cluster_id))
            .min()
    }

    /// Whether a point is core.
    pub fn is_core(&self, id: PointId) -> bool {
        self.point(id).is_some_and(|p| p.comp.is_some())
    }

    /// Every live point id.
    pub fn point_ids(&self) -> impl Iterator<Item = PointId> + '_ {
        self.points.iter().enumerate().filter(|(_, p)| p.is_some()).map(|(i, _)| i as PointId)
    }

    /// Live cluster ids.
    pub fn cluster_ids(&self) -> Vec<u64> {
        let mut v: Vec<u64> = self.comps.iter().flatten().map(|c| c.cluster_id).collect();
        v.sort_unstable();
        v
    }

    /// Every cluster's points, by cluster id: the same as [`Self::cluster`] for each id of
    /// [`Self::cluster_ids`], in one pass over the points. Core points need no search; only
    /// non-core points (border and noise) search their neighbourhood, once each, where
    /// extracting cluster by cluster searches around every core point.
    pub fn all_clusters(&self) -> Vec<ClusterPoints> {
        let mut by_comp: Vec<Option<ClusterPoints>> = vec![None; self.comps.len()];
        let mut slot_of: FastMap<u64, usize> = FastMap::default();
        for (i, c) in self.comps.iter().enumerate() {
            if let Some(c) = c {
                by_comp[i] =
                    Some(ClusterPoints { cluster_id: c.cluster_id, core: Vec::new(), border: Vec::new() });
                slot_of.insert(c.cluster_id, i);
            }
        }
        let mut nbrs = Vec::new();
        for (i, p) in self.points.iter().enumerate() {
            let Some(p) = p else { continue };
            let id = i as PointId;
            if let Some(c) = p.comp {
                if let Some(Some(cp)) = by_comp.get_mut(c as usize) {
                    cp.core.push(id);
                }
                continue;
            }
            self.neighbours(&p.pos, Some(id), &mut nbrs);
            let label = nbrs
                .iter()
                .filter_map(|&q| self.point(q).and_then(|qp| qp.comp))
                .filter_map(|c| self.comps[c as usize].as_ref().map(|k| k.cluster_id))
                .min();
            if let Some(cp) = label.and_then(|l| slot_of.get(&l)).and_then(|&s| by_comp[s].as_mut()) {
                cp.border.push(id);
            }
        }
        // Points are visited in id order, so both lists are sorted already.
        let mut out: Vec<ClusterPoints> = by_comp.into_iter().flatten().collect();
        out.sort_unstable_by_key(|c| c.cluster_id);
        out
    }

    /// The points of one cluster: its core points and the border points assigned to it.
    /// Cost: the cluster's points and their neighbourhoods.
    pub fn cluster(&self, cluster_id: u64) -> Option<ClusterPoints> {
        let (ci, comp) =
            self.comps.iter().enumerate().find_map(|(i, c)| {
                c.as_ref().filter(|c| c.cluster_id == cluster_id).map(|c| (i as u32, c))
            })?;
        let mut core: Vec<PointId> = comp
            .members
            .iter()
            .copied()
            .filter(|&m| self.point(m).is_some_and(|p| p.comp == Some(ci)))
            .collect();
        core.sort_unstable();
        core.dedup();
        let mut border = Vec::new();
        let mut seen = FastSet::default();
        let mut nbrs = Vec::new();
        for &m in &core {
            let Some(pos) = self.point(m).map(|p| p.pos) else { continue };
            self.neighbours(&pos, Some(m), &mut nbrs);
            for &q in &nbrs {
                if self.point(q).is_some_and(|p| p.comp.is_none())
                    && seen.insert(q)
                    && self.label(q) == Some(cluster_id)
                {
                    border.push(q);
                }
            }
        }
        border.sort_unstable();
        Some(ClusterPoints { cluster_id, core, border })
    }
}

/// Batch DBSCAN by brute force: the reference the incremental structure must equal. Returns,
/// per point, `Some(label)` (labels 0.. in order of discovery) or `None` for noise, and whether
/// each point is core.
pub fn batch_dbscan(points: &[[f64; 3]], params: DbscanParams) -> (Vec<Option<usize>>, Vec<bool>) {
    let eps2 = params.eps_m * params.eps_m;
    let n = points.len();
    let near = |i: usize, j: usize| {
        let d = [points[i][0] - points[j][0], points[i][1] - points[j][1], points[i][2] - points[j][2]];
        d[0] * d[0] + d[1] * d[1] + d[2] * d[2] <= eps2
    };
    let nbrs: Vec<Vec<usize>> = (0..n).map(|i| (0..n).filter(|&j| near(i, j)).collect()).collect();
    let core: Vec<bool> = nbrs.iter().map(|v| v.len() as u32 >= params.min_points).collect();
    let mut label: Vec<Option<usize>> = vec![None; n];
    let mut next = 0;
    for s in 0..n {
        if !core[s] || label[s].is_some() {
            continue;
        }
        let mut queue = VecDeque::from([s]);
        label[s] = Some(next);
        while let Some(u) = queue.pop_front() {
            for &v in &nbrs[u] {
                if label[v].is_none() {
                    label[v] = Some(next);
                    if core[v] {
                        queue.push_back(v);
                    }
                }
            }
        }
        next += 1;
    }
    (label, core)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::collections::{BTreeSet, HashMap};

    const P: DbscanParams = DbscanParams { eps_m: 0.1, min_points: 4 };

    /// Checks `inc` against batch DBSCAN on its live points: same core points, same partition
    /// of the core points, border points in a cluster they border, same noise.
    fn assert_matches_batch(inc: &IncrementalDbscan) {
        let ids: Vec<PointId> = inc.point_ids().collect();
        let pts: Vec<[f64; 3]> = ids.iter().map(|&i| inc.position(i).unwrap()).collect();
        let (labels, core) = batch_dbscan(&pts, inc.params());
        for (k, &id) in ids.iter().enumerate() {
            assert_eq!(inc.is_core(id), core[k], "core status of point {id}");
        }
        // Partition of core points.
        let mut ours: HashMap<u64, BTreeSet<PointId>> = HashMap::new();
        let mut theirs: HashMap<usize, BTreeSet<PointId>> = HashMap::new();
        for (k, &id) in ids.iter().enumerate() {
            if core[k] {
                ours.entry(inc.label(id).unwrap()).or_default().insert(id);
                theirs.entry(labels[k].unwrap()).or_default().insert(id);
            }
        }
        let a: BTreeSet<BTreeSet<PointId>> = ours.values().cloned().collect();
        let b: BTreeSet<BTreeSet<PointId>> = theirs.values().cloned().collect();
        assert_eq!(a, b, "partition of core points");
        // Border and noise points.
        let cluster_of_core: HashMap<PointId, u64> =
            ours.iter().flat_map(|(l, s)| s.iter().map(move |&i| (i, *l))).collect();
        for (k, &id) in ids.iter().enumerate() {
            if core[k] {
                continue;
            }
            let bordering: BTreeSet<u64> = ids
                .iter()
                .enumerate()
                .filter(|(j, _)| core[*j])
                .filter(|(j, _)| {
                    let (p, q) = (pts[k], pts[*j]);
                    let d = [p[0] - q[0], p[1] - q[1], p[2] - q[2]];
                    d[0] * d[0] + d[1] * d[1] + d[2] * d[2] <= P.eps_m * P.eps_m
                })
                .map(|(_, c)| cluster_of_core[c])
                .collect();
            match inc.label(id) {
                None => assert!(bordering.is_empty() && labels[k].is_none(), "noise point {id}"),
                Some(l) => assert!(bordering.contains(&l), "border point {id} in a cluster it borders"),
            }
        }
        // Extraction agrees with labels, and the one-pass extraction with the per-id one.
        let mut one_by_one = Vec::new();
        for cid in inc.cluster_ids() {
            let c = inc.cluster(cid).unwrap();
            for &i in c.core.iter().chain(&c.border) {
                assert_eq!(inc.label(i), Some(cid));
            }
            one_by_one.push(c);
        }
        assert_eq!(inc.all_clusters(), one_by_one, "all_clusters equals cluster() per id");
    }

    #[test]
    fn floor_to_i64_equals_floor_as_i64() {
        let xs = [
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.0,
            -1.0,
            2.999_999,
            -2.000_001,
            1e15 + 0.5,
            -1e15 - 0.5,
            9.3e18,
            -9.3e18,
            9_223_372_036_854_775_296.0,
            -9_223_372_036_854_775_808.0,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
            f64::MIN_POSITIVE,
            -f64::MIN_POSITIVE,
            1e300,
            -1e300,
        ];
        for x in xs {
            assert_eq!(floor_to_i64(x), x.floor() as i64, "{x}");
        }
        for i in -2000..2000 {
            let x = f64::from(i) * 0.0137;
            assert_eq!(floor_to_i64(x / 0.025), (x / 0.025).floor() as i64, "{x}");
        }
    }

    #[test]
    fn chain_merges_keep_the_older_id_and_removal_splits() {
        let mut inc = IncrementalDbscan::new(P, 100);
        // Two blobs far apart, then a bridge.
        let blob = |x: f64| (0..6).map(move |i| [x + 0.01 * i as f64, 0.0, 0.0]);
        for p in blob(0.0) {
            inc.insert(p);
        }
        for p in blob(1.0) {
            inc.insert(p);
        }
        assert_eq!(inc.cluster_ids(), vec![1, 2]);
        // Spacing 0.04 m: every bridge point has two neighbours on each side within eps
        // (0.05 spacing would put the second neighbour a rounding error beyond 0.1 m).
        let mut bridge = Vec::new();
        for i in 1..24 {
            bridge.push(inc.insert([0.05 + 0.04 * i as f64, 0.0, 0.0]));
        }
        assert_matches_batch(&inc);
        assert_eq!(inc.cluster_ids(), vec![1], "merged into the oldest id");
        assert!(inc.drain_events().contains(&ClusterEvent::Merged { absorbed: 2, into: 1 }));
        // Cut the bridge in the middle: a split.
        for &b in &bridge[10..14] {
            inc.remove(b);
        }
        assert_matches_batch(&inc);
        assert_eq!(inc.cluster_ids().len(), 2);
        assert!(inc.drain_events().iter().any(|e| matches!(e, ClusterEvent::Split { from: 1, .. })));
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 96, ..ProptestConfig::default() })]
        #[test]
        fn equals_batch_after_any_insertions_and_evictions(
            ops in proptest::collection::vec((any::<bool>(), 0.0f64..0.6, 0.0f64..0.6, 0.0f64..0.15, any::<u16>()), 1..220)
        ) {
            let mut inc = IncrementalDbscan::new(P, 1000);
            let mut live: Vec<PointId> = Vec::new();
            for (i, (remove, x, y, z, pick)) in ops.into_iter().enumerate() {
                if remove && !live.is_empty() {
                    let k = pick as usize % live.len();
                    let id = live.swap_remove(k);
                    prop_assert!(inc.remove(id));
                } else {
                    // Snap some coordinates to a grid so that exact-eps distances occur.
                    let snap = |v: f64| if i % 3 == 0 { (v * 20.0).round() / 20.0 } else { v };
                    live.push(inc.insert([snap(x), snap(y), snap(z)]));
                }
            }
            prop_assert_eq!(inc.len(), live.len());
            assert_matches_batch(&inc);
        }
    }
}
