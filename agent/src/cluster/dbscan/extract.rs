//! Reading clusters out of [`IncrementalDbscan`]: a point's label (core, border or noise),
//! the live cluster ids, and each cluster's core and border points, one cluster at a time or
//! all in one pass.

use super::{ClusterPoints, IncrementalDbscan, PointId};
use crate::cluster::hash::{FastMap, FastSet};

impl IncrementalDbscan {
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
