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

use super::hash::{CellMap, FastSet};

mod extract;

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
mod tests;
