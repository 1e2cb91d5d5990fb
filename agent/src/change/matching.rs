//! View matching (paper §3.4): for a view of a cluster in the current run, the baseline
//! keyframe most like it — maximising `S = exp(-d²/(2σT²)) + exp(-Δθ²/(2σA²))` with `d` the
//! distance between the camera centres and `Δθ` the angle between their optical axes — among
//! the baseline keyframes in which the cluster centroid lies in front of the camera and inside
//! the image.
//!
//! Candidates come from a kiddo k-d tree over the baseline camera centres: those within
//! `candidate_radius_m` of the current camera (both Gaussian terms are negligible beyond a
//! few σT), else the `fallback_candidates` nearest ones, so a sparse baseline still yields
//! its best view. kiddo's leaf buckets cannot hold more identical points than their size (a
//! robot turning in place keeps many keyframes at one position), so the tree holds each
//! distinct position once and a side table lists the keyframes there.

use kiddo::SquaredEuclidean;
use serde::{Deserialize, Serialize};

use super::camera::{self, Camera, angle_between, distance};
use crate::archive::KeyframeRecord;

/// Matching parameters (`[change]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MatchParams {
    /// σT, metres (paper: 1.0).
    pub sigma_t_m: f64,
    /// σA, radians (paper: 0.25).
    pub sigma_a_rad: f64,
    /// Radius of the candidate search around the current camera, metres.
    pub candidate_radius_m: f64,
    /// Nearest cameras tried when none lies within the radius.
    pub fallback_candidates: usize,
    /// The centroid must project at least this far inside the image, pixels.
    pub image_margin_px: f64,
}

impl Default for MatchParams {
    fn default() -> Self {
        Self {
            sigma_t_m: 1.0,
            sigma_a_rad: 0.25,
            candidate_radius_m: 3.0,
            fallback_candidates: 32,
            image_margin_px: 8.0,
        }
    }
}

impl MatchParams {
    /// The paper's similarity of two cameras.
    pub fn similarity(&self, a: &Camera, b: &Camera) -> f64 {
        let d = distance(&a.centre_m(), &b.centre_m());
        let dt = angle_between(&a.z_axis(), &b.z_axis());
        (-d * d / (2.0 * self.sigma_t_m * self.sigma_t_m)).exp()
            + (-dt * dt / (2.0 * self.sigma_a_rad * self.sigma_a_rad)).exp()
    }
}

/// The baseline's cameras, indexed for the search.
pub struct BaselineIndex {
    cameras: Vec<Camera>,
    indices: Vec<u32>,
    /// Per distinct camera position: the cameras there.
    sites: Vec<Vec<usize>>,
    tree: kiddo::KdTree<f64, 3>,
}

impl std::fmt::Debug for BaselineIndex {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BaselineIndex").field("keyframes", &self.cameras.len()).finish_non_exhaustive()
    }
}

/// A chosen baseline keyframe.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Match {
    /// Its keyframe index in the baseline run.
    pub keyframe_index: u32,
    /// Its camera.
    pub camera: Camera,
    /// The similarity `S` (0..=2).
    pub similarity: f64,
}

impl BaselineIndex {
    /// Indexes the baseline keyframes (records with non-finite poses are left out).
    pub fn new(records: &[KeyframeRecord]) -> Self {
        let mut tree = kiddo::KdTree::new();
        let mut cameras = Vec::with_capacity(records.len());
        let mut indices = Vec::with_capacity(records.len());
        let mut sites: Vec<Vec<usize>> = Vec::new();
        let mut site_of: std::collections::HashMap<[u64; 3], usize> = std::collections::HashMap::new();
        for r in records {
            if !r.translation_m.iter().chain(&r.quat_xyzw).all(|v| v.is_finite()) {
                continue;
            }
            let key = r.translation_m.map(f64::to_bits);
            let site = *site_of.entry(key).or_insert_with(|| {
                tree.add(&r.translation_m, sites.len() as u64);
                sites.push(Vec::new());
                sites.len() - 1
            });
            sites[site].push(cameras.len());
            cameras.push(camera::of_record(r));
            indices.push(r.index);
        }
        Self { cameras, indices, sites, tree }
    }

    /// Keyframes indexed.
    pub fn len(&self) -> usize {
        self.cameras.len()
    }

    /// Whether the baseline has no keyframe.
    pub fn is_empty(&self) -> bool {
        self.cameras.is_empty()
    }

    /// The camera of baseline keyframe `index`.
    pub fn camera(&self, index: u32) -> Option<Camera> {
        self.indices.iter().position(|&i| i == index).and_then(|p| self.cameras.get(p).copied())
    }

    fn candidates(&self, at: &[f64; 3], p: &MatchParams) -> Vec<usize> {
        let r2 = p.candidate_radius_m * p.candidate_radius_m;
        let mut near = self.tree.within_unsorted::<SquaredEuclidean>(at, r2);
        if near.is_empty() {
            near = self.tree.nearest_n::<SquaredEuclidean>(at, p.fallback_candidates.max(1));
        }
        near.iter().filter_map(|n| self.sites.get(n.item as usize)).flatten().copied().collect()
    }

    /// The best baseline keyframe for a view from `current` of a cluster at `centroid`.
    pub fn best_match(&self, current: &Camera, centroid: &[f64; 3], p: &MatchParams) -> Option<Match> {
        let mut best: Option<Match> = None;
        for k in self.candidates(&current.centre_m(), p) {
            let Some(cam) = self.cameras.get(k) else { continue };
            if cam.sees(centroid, 0.1, p.image_margin_px).is_none() {
                continue;
            }
            let s = p.similarity(current, cam);
            if best.as_ref().is_none_or(|b| s > b.similarity) {
                best = Some(Match { keyframe_index: self.indices[k], camera: *cam, similarity: s });
            }
        }
        best
    }

    /// Up to `n` baseline keyframes that see `point` within `max_range_m`, nearest first.
    pub fn seeing(&self, point: &[f64; 3], max_range_m: f64, n: usize) -> Vec<(u32, Camera)> {
        let r2 = max_range_m * max_range_m;
        let mut near = self.tree.within_unsorted::<SquaredEuclidean>(point, r2);
        near.sort_by(|a, b| a.distance.total_cmp(&b.distance).then(a.item.cmp(&b.item)));
        near.iter()
            .filter_map(|nn| self.sites.get(nn.item as usize))
            .flatten()
            .filter_map(|&k| {
                let cam = self.cameras.get(k)?;
                cam.sees(point, 0.3, 4.0)?;
                Some((self.indices[k], *cam))
            })
            .take(n)
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(index: u32, t: [f64; 3], yaw: f64) -> KeyframeRecord {
        // Optical axis horizontal, turned by `yaw` about world z: camera x = right, y = down.
        // Rotation from the camera's (x right, y down, z forward) to a world with z up, facing
        // +x at yaw 0.
        let (s, c) = yaw.sin_cos();
        let r = [[s, 0.0, c], [-c, 0.0, s], [0.0, -1.0, 0.0]];
        let pose = ipc_types::geometry::WorldFromCamera::from_rotation_rows(t, &r);
        KeyframeRecord {
            index,
            stream_id: 1,
            frame_id: u64::from(index),
            stamp_ns: 0,
            width_px: 640,
            height_px: 480,
            intrinsics: [525.0, 525.0, 319.5, 239.5],
            translation_m: pose.translation_m(),
            quat_xyzw: pose.quat_xyzw(),
            depth_m_per_unit: 0.001,
            bytes: 0,
        }
    }

    #[test]
    fn picks_the_most_similar_camera_that_sees_the_centroid() {
        let records = vec![
            record(0, [0.0, 0.0, 1.0], 0.0),
            record(1, [0.3, 0.0, 1.0], 0.0),
            record(2, [0.1, 0.0, 1.0], std::f64::consts::PI), // looking away
            record(3, [0.1, 0.05, 1.0], 0.3),
        ];
        let index = BaselineIndex::new(&records);
        assert_eq!(index.len(), 4);
        let current = camera::of_record(&record(9, [0.1, 0.0, 1.0], 0.05));
        let p = MatchParams::default();
        let m = index.best_match(&current, &[3.0, 0.0, 1.0], &p).unwrap();
        // Keyframe 2 is nearest but looks away; 0 and 1 are 0.1 and 0.2 m off at 0.05 rad, 3 is
        // 0.05 m off at 0.25 rad: 0 wins.
        assert_eq!(m.keyframe_index, 0, "{m:?}");
        // Behind all but the camera looking away: that one is the only candidate.
        assert_eq!(index.best_match(&current, &[-5.0, 0.0, 1.0], &p).map(|m| m.keyframe_index), Some(2));
        // Above every camera's field of view: none.
        assert!(index.best_match(&current, &[0.1, 0.0, 9.0], &p).is_none());
        let seeing = index.seeing(&[3.0, 0.0, 1.0], 5.0, 10);
        assert!(seeing.iter().all(|(i, _)| *i != 2));
    }
}
