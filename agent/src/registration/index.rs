//! The registration index built from a baseline's keyframes, and [`RegistrationIndex::relocalise`].
//!
//! Per keyframe it keeps the ORB features whose pixel has a usable depth (not on a depth
//! edge), their 3D points in the baseline's world frame, their words, the keyframe's
//! bag-of-words vector and its direct index (features grouped by their tree node at
//! [`RegistrationConfig::direct_index_level`]). The inverted index maps each word to the
//! keyframes that contain it, with the word's weight there.

use std::sync::atomic::{AtomicU64, Ordering};

use serde::{Deserialize, Serialize};

use ipc_types::geometry::PinholeCamera;
use ipc_types::geometry::WorldFromCamera;

use super::RegistrationConfig;
use super::features::{self, Descriptor, FeatureError, Features, Keypoint, Match};
use crate::images::{self, ColorImage, DepthImage};
use ipc_types::geometry::{Vector3, transform_point};

/// A 3-vector, metres.
type V3 = Vector3<f64>;
use super::vocab::{self, BowVector, Vocabulary, VocabularyError};

mod outcome;
mod solve;

pub use outcome::{Estimate, Failure, FailureReason};

/// How keyframes are chosen for matching (the thesis' two pipelines).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// The top keyframes by bag-of-words score.
    Shortlist,
    /// Every keyframe.
    Naive,
}

impl Mode {
    /// Stable lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Shortlist => "shortlist",
            Mode::Naive => "naive",
        }
    }
}

/// One RGB-D image with its camera (a baseline keyframe, or a query).
#[derive(Debug, Clone, Copy)]
pub struct FrameImage<'a> {
    /// Camera model and image size.
    pub camera: PinholeCamera,
    /// RGB8 colour, the camera's size.
    pub color: &'a ColorImage,
    /// Depth units, the camera's size (0 = no reading); `None` for a query without depth.
    pub depth: Option<&'a DepthImage>,
    /// Metres per depth unit.
    pub depth_m_per_unit: f64,
}

/// Errors building an index.
#[derive(Debug, thiserror::Error)]
pub enum IndexError {
    /// No keyframes.
    #[error("no baseline keyframes")]
    Empty,
    /// More keyframes than configured.
    #[error("{given} keyframes exceed the bound of {max}")]
    TooMany {
        /// Given.
        given: usize,
        /// The bound.
        max: usize,
    },
    /// A keyframe's image is unusable.
    #[error("keyframe {index}: {source}")]
    Image {
        /// Which.
        index: usize,
        /// Why.
        #[source]
        source: FeatureError,
    },
    /// A keyframe lacks depth.
    #[error("keyframe {0} has no depth image of the right size")]
    NoDepth(usize),
    /// A keyframe's intrinsics or depth scale are not finite and positive.
    #[error("keyframe {0}: intrinsics or depth scale not finite and positive")]
    BadCamera(usize),
    /// A keyframe's pose is not finite or its quaternion not unit.
    #[error("keyframe {0}: pose not finite or quaternion not unit")]
    BadPose(usize),
    /// Training the vocabulary failed.
    #[error(transparent)]
    Vocabulary(#[from] VocabularyError),
}

/// Counters of relocalisation outcomes.
#[derive(Debug, Default)]
pub struct RegistrationStats {
    /// Queries relocalised.
    pub accepted: AtomicU64,
    /// Queries failed, any reason.
    pub failed: AtomicU64,
    /// Failures caught by the sanity checks (inliers, ratio, finiteness, bounds, depth).
    pub rejected_by_sanity: AtomicU64,
}

#[derive(Debug, Clone)]
struct IndexedKeyframe {
    keypoints: Vec<Keypoint>,
    descriptors: Vec<Descriptor>,
    points: Vec<[f32; 3]>,
    bow: BowVector,
    /// Direct index: features sorted by their node at the direct level…
    direct_features: Vec<u32>,
    /// …and where each node's run starts (`len` = nodes up to that level + 1).
    direct_offsets: Vec<u32>,
    /// Camera centre in the world frame.
    centre: V3,
    /// Optical axis in the world frame.
    axis: V3,
}

/// The baseline's keyframes, ready for relocalisation.
#[derive(Debug)]
pub struct RegistrationIndex {
    cfg: RegistrationConfig,
    vocabulary: Vocabulary,
    keyframes: Vec<IndexedKeyframe>,
    /// word → (keyframe, weight).
    inverted: Vec<Vec<(u32, f32)>>,
    bounds_min: V3,
    bounds_max: V3,
    stats: RegistrationStats,
}

/// The depth unit at pixel `x, y` (inside the image: the caller checked).
fn depth_at(depth: &DepthImage, x: usize, y: usize) -> u16 {
    depth.as_raw()[y * depth.width() as usize + x]
}

/// The camera-frame point of a keypoint from its depth, `None` on missing, out-of-range or
/// edge depth.
fn point_from_depth(
    img: &FrameImage<'_>,
    depth: &DepthImage,
    kp: &Keypoint,
    cfg: &RegistrationConfig,
) -> Option<V3> {
    // The depth image's own size bounds the reads (it is the camera's: `depth_ok`).
    let (w, h) = (depth.width() as usize, depth.height() as usize);
    let x = kp.x.round() as isize;
    let y = kp.y.round() as isize;
    if x < 1 || y < 1 || x as usize + 1 >= w || y as usize + 1 >= h {
        return None;
    }
    let (x, y) = (x as usize, y as usize);
    let centre = depth_at(depth, x, y);
    if centre == 0 {
        return None;
    }
    let z = f64::from(centre) * img.depth_m_per_unit;
    if !(cfg.min_depth_m..=cfg.max_depth_m).contains(&z) {
        return None;
    }
    let tol = f64::from(centre) * cfg.depth_edge_ratio;
    let mut sum = 0.0;
    for dy in 0..3 {
        for dx in 0..3 {
            let d = depth_at(depth, x + dx - 1, y + dy - 1);
            if d == 0 || (f64::from(d) - f64::from(centre)).abs() > tol {
                return None;
            }
            sum += f64::from(d);
        }
    }
    // The mean of the 3×3 window: the sensor noise is per pixel, and on a smooth surface
    // (the edge test above) the window's mean is its centre's depth.
    let z = sum / 9.0 * img.depth_m_per_unit;
    let k = &img.camera.intrinsics;
    Some(Vector3::new(
        (f64::from(kp.x) - k.cx_px) / k.fx_px * z,
        (f64::from(kp.y) - k.cy_px) / k.fy_px * z,
        z,
    ))
}

fn image_features(img: &FrameImage<'_>, cfg: &RegistrationConfig) -> Result<Features, FeatureError> {
    let (width, height) = (img.camera.width_px, img.camera.height_px);
    if img.color.dimensions() != (width, height) {
        let expected = width as usize * height as usize * 3;
        return Err(FeatureError::BufferSize { width, height, expected, actual: img.color.len() });
    }
    features::extract(images::to_gray(img.color), &cfg.orb)
}

/// The image's depth when it has the camera's size.
fn depth_ok<'a>(img: &FrameImage<'a>) -> Option<&'a DepthImage> {
    img.depth.filter(|d| d.dimensions() == (img.camera.width_px, img.camera.height_px))
}

/// One baseline keyframe's features with usable depth and their world points, ready to be
/// indexed (see [`RegistrationIndex::prepare_keyframe`]; lets a caller build an index
/// without holding every keyframe's images at once).
#[derive(Debug, Clone)]
pub struct PreparedKeyframe {
    features: Features,
    points: Vec<[f32; 3]>,
    pose: WorldFromCamera,
}

impl PreparedKeyframe {
    /// Features kept (those with a usable depth).
    pub fn len(&self) -> usize {
        self.features.len()
    }

    /// True when no feature had a usable depth.
    pub fn is_empty(&self) -> bool {
        self.features.is_empty()
    }
}

impl RegistrationIndex {
    /// Builds the index from the baseline's keyframes `(image, world_from_camera)`, training
    /// a new vocabulary on them.
    pub fn build(
        keyframes: &[(FrameImage<'_>, WorldFromCamera)],
        cfg: &RegistrationConfig,
    ) -> Result<Self, IndexError> {
        Self::from_prepared(Self::prepare(keyframes, cfg)?, None, cfg)
    }

    /// Builds the index with a vocabulary saved earlier (e.g. loaded beside the baseline).
    pub fn build_with_vocabulary(
        keyframes: &[(FrameImage<'_>, WorldFromCamera)],
        vocabulary: Vocabulary,
        cfg: &RegistrationConfig,
    ) -> Result<Self, IndexError> {
        Self::from_prepared(Self::prepare(keyframes, cfg)?, Some(vocabulary), cfg)
    }

    /// Builds the index from prepared keyframes, with `vocabulary` or (when `None`) one
    /// trained on them.
    pub fn from_prepared(
        prepared: Vec<PreparedKeyframe>,
        vocabulary: Option<Vocabulary>,
        cfg: &RegistrationConfig,
    ) -> Result<Self, IndexError> {
        if prepared.is_empty() {
            return Err(IndexError::Empty);
        }
        if prepared.len() > cfg.max_keyframes {
            return Err(IndexError::TooMany { given: prepared.len(), max: cfg.max_keyframes });
        }
        let vocabulary = match vocabulary {
            Some(v) => v,
            None => Self::train_vocabulary(&prepared, cfg)?,
        };
        Ok(Self::assemble(prepared, vocabulary, cfg))
    }

    /// Trains a vocabulary on prepared keyframes (what is saved beside a baseline).
    pub fn train_vocabulary(
        prepared: &[PreparedKeyframe],
        cfg: &RegistrationConfig,
    ) -> Result<Vocabulary, IndexError> {
        let docs: Vec<&[Descriptor]> = prepared.iter().map(|p| p.features.descriptors.as_slice()).collect();
        Ok(Vocabulary::train(&docs, &cfg.vocabulary)?)
    }

    fn prepare(
        keyframes: &[(FrameImage<'_>, WorldFromCamera)],
        cfg: &RegistrationConfig,
    ) -> Result<Vec<PreparedKeyframe>, IndexError> {
        if keyframes.is_empty() {
            return Err(IndexError::Empty);
        }
        if keyframes.len() > cfg.max_keyframes {
            return Err(IndexError::TooMany { given: keyframes.len(), max: cfg.max_keyframes });
        }
        keyframes
            .iter()
            .enumerate()
            .map(|(i, (img, pose))| Self::prepare_keyframe(i, img, pose, cfg))
            .collect()
    }

    /// Extracts one baseline keyframe's features and their world points (`index` only
    /// names it in errors).
    pub fn prepare_keyframe(
        index: usize,
        img: &FrameImage<'_>,
        pose: &WorldFromCamera,
        cfg: &RegistrationConfig,
    ) -> Result<PreparedKeyframe, IndexError> {
        let depth = depth_ok(img).ok_or(IndexError::NoDepth(index))?;
        if img.camera.validate().is_err() || !(img.depth_m_per_unit.is_finite() && img.depth_m_per_unit > 0.0)
        {
            return Err(IndexError::BadCamera(index));
        }
        if !pose.is_unit() {
            return Err(IndexError::BadPose(index));
        }
        let f = image_features(img, cfg).map_err(|source| IndexError::Image { index, source })?;
        let wfc = pose.to_rigid();
        let mut kept = Features::default();
        let mut points = Vec::new();
        for (kp, d) in f.keypoints.iter().zip(&f.descriptors) {
            if let Some(p) = point_from_depth(img, depth, kp, cfg) {
                let w = transform_point(&wfc, &p);
                kept.keypoints.push(*kp);
                kept.descriptors.push(*d);
                points.push([w.x as f32, w.y as f32, w.z as f32]);
            }
        }
        Ok(PreparedKeyframe { features: kept, points, pose: *pose })
    }

    fn assemble(prepared: Vec<PreparedKeyframe>, vocabulary: Vocabulary, cfg: &RegistrationConfig) -> Self {
        let mut inverted: Vec<Vec<(u32, f32)>> = vec![Vec::new(); vocabulary.words()];
        let mut kfs = Vec::with_capacity(prepared.len());
        for (i, p) in prepared.into_iter().enumerate() {
            let mut words = Vec::with_capacity(p.features.len());
            let mut direct = Vec::with_capacity(p.features.len());
            for (j, d) in p.features.descriptors.iter().enumerate() {
                let (w, node) = vocabulary.word_and_node(d, cfg.direct_index_level);
                words.push(w);
                direct.push((node, j as u32));
            }
            direct.sort_unstable();
            let slots = vocabulary.nodes_up_to_level(cfg.direct_index_level);
            let mut direct_offsets = vec![0u32; slots + 1];
            for (node, _) in &direct {
                direct_offsets[(*node as usize).min(slots - 1) + 1] += 1;
            }
            for i in 1..direct_offsets.len() {
                direct_offsets[i] += direct_offsets[i - 1];
            }
            let direct_features = direct.iter().map(|(_, f)| *f).collect();
            let bow = vocabulary.bow(&words);
            for (w, x) in &bow {
                if let Some(list) = inverted.get_mut(*w as usize) {
                    list.push((i as u32, *x));
                }
            }
            let wfc = p.pose.to_rigid();
            kfs.push(IndexedKeyframe {
                centre: wfc.translation.vector,
                axis: wfc.rotation * Vector3::z(),
                keypoints: p.features.keypoints,
                descriptors: p.features.descriptors,
                points: p.points,
                bow,
                direct_features,
                direct_offsets,
            });
        }
        let mut lo = Vector3::repeat(f64::INFINITY);
        let mut hi = Vector3::repeat(f64::NEG_INFINITY);
        for kf in &kfs {
            for a in 0..3 {
                lo[a] = lo[a].min(kf.centre[a]);
                hi[a] = hi[a].max(kf.centre[a]);
            }
        }
        Self {
            cfg: cfg.clone(),
            vocabulary,
            keyframes: kfs,
            inverted,
            bounds_min: lo,
            bounds_max: hi,
            stats: RegistrationStats::default(),
        }
    }

    /// The vocabulary (to save it beside the baseline).
    pub fn vocabulary(&self) -> &Vocabulary {
        &self.vocabulary
    }

    /// Keyframes indexed.
    pub fn len(&self) -> usize {
        self.keyframes.len()
    }

    /// True without keyframes (never, once built).
    pub fn is_empty(&self) -> bool {
        self.keyframes.is_empty()
    }

    /// Outcome counters.
    pub fn stats(&self) -> &RegistrationStats {
        &self.stats
    }

    /// The configuration.
    pub fn config(&self) -> &RegistrationConfig {
        &self.cfg
    }

    /// Relocalises `query` with the configured mode.
    pub fn relocalise(&self, query: &FrameImage<'_>) -> Result<Estimate, Failure> {
        self.relocalise_with(query, self.cfg.mode)
    }

    /// Relocalises `query` in the baseline's frame with `mode`. Every failure — including the
    /// sanity checks that catch a wrong pose — is reported with its reason.
    pub fn relocalise_with(&self, query: &FrameImage<'_>, mode: Mode) -> Result<Estimate, Failure> {
        let r = self.run(query, mode);
        match &r {
            Ok(_) => {
                self.stats.accepted.fetch_add(1, Ordering::Relaxed);
            }
            Err(f) => {
                self.stats.failed.fetch_add(1, Ordering::Relaxed);
                if matches!(
                    f.reason,
                    FailureReason::TooFewInliers { .. }
                        | FailureReason::LowInlierRatio { .. }
                        | FailureReason::NonFinite
                        | FailureReason::Uncertain { .. }
                        | FailureReason::OutsideBounds { .. }
                        | FailureReason::DepthInconsistent { .. }
                        | FailureReason::DepthUnverifiable { .. }
                        | FailureReason::Disagrees3d { .. }
                ) {
                    self.stats.rejected_by_sanity.fetch_add(1, Ordering::Relaxed);
                }
                tracing::debug!(reason = %f.reason, mode = mode.name(), "relocalisation failed");
            }
        }
        r
    }

    /// Matches of query features (with their direct-index nodes) in keyframe `kf`.
    fn match_keyframe(&self, q: &Features, q_nodes: &[u32], kf: &IndexedKeyframe) -> Vec<Match> {
        let cfg = &self.cfg.matching;
        let mut out = Vec::new();
        for (i, d) in q.descriptors.iter().enumerate() {
            let node = q_nodes[i];
            let slot = node as usize;
            let (Some(&start), Some(&end)) = (kf.direct_offsets.get(slot), kf.direct_offsets.get(slot + 1))
            else {
                continue;
            };
            let cands = kf.direct_features[start as usize..end as usize].iter().copied();
            if let Some((t, dist)) = features::best_of(d, &kf.descriptors, cands, cfg) {
                out.push(Match { query: i as u32, train: t, distance: dist });
            }
        }
        features::orientation_filter(&mut out, &q.keypoints, &kf.keypoints, cfg.orientation_bins);
        out
    }

    fn run(&self, query: &FrameImage<'_>, mode: Mode) -> Result<Estimate, Failure> {
        let fail = |reason| Failure { reason, candidate: None };
        let k = &query.camera.intrinsics;
        if ![k.fx_px, k.fy_px, k.cx_px, k.cy_px].iter().all(|v| v.is_finite())
            || k.fx_px <= 0.0
            || k.fy_px <= 0.0
        {
            return Err(fail(FailureReason::BadInput(format!("intrinsics {k:?} must be finite, focal > 0"))));
        }
        if let Some(d) = query.depth {
            let expected = (query.camera.width_px, query.camera.height_px);
            if d.dimensions() != expected {
                return Err(fail(FailureReason::BadInput(format!(
                    "depth image is {:?}, the camera's {expected:?}",
                    d.dimensions()
                ))));
            }
            if !(query.depth_m_per_unit.is_finite() && query.depth_m_per_unit > 0.0) {
                return Err(fail(FailureReason::BadInput(format!(
                    "depth scale {} m/unit must be positive",
                    query.depth_m_per_unit
                ))));
            }
        }
        let q = image_features(query, &self.cfg).map_err(|e| fail(FailureReason::BadInput(e.to_string())))?;
        if q.len() < self.cfg.min_inliers {
            return Err(fail(FailureReason::TooFewFeatures(q.len())));
        }
        let mut q_words = Vec::with_capacity(q.len());
        let mut q_nodes = Vec::with_capacity(q.len());
        for d in &q.descriptors {
            let (w, n) = self.vocabulary.word_and_node(d, self.cfg.direct_index_level);
            q_words.push(w);
            q_nodes.push(n);
        }
        let candidates: Vec<usize> = match mode {
            Mode::Naive => (0..self.keyframes.len()).collect(),
            Mode::Shortlist => {
                let qb = self.vocabulary.bow(&q_words);
                let mut acc = vec![0.0f32; self.keyframes.len()];
                for (w, x) in &qb {
                    for (kf, y) in &self.inverted[*w as usize] {
                        acc[*kf as usize] += x + y - (x - y).abs();
                    }
                }
                let mut ranked: Vec<usize> = (0..acc.len()).filter(|&i| acc[i] > 0.0).collect();
                ranked.sort_by(|&a, &b| acc[b].total_cmp(&acc[a]));
                ranked.truncate(self.cfg.shortlist_size.max(1));
                debug_assert!(
                    ranked
                        .iter()
                        .all(|&i| (vocab::l1_score(&qb, &self.keyframes[i].bow) * 2.0 - acc[i]).abs() < 1e-3)
                );
                ranked
            }
        };
        if candidates.is_empty() {
            return Err(fail(FailureReason::NoCandidates));
        }
        let mut matched: Vec<(usize, Vec<Match>)> =
            candidates.iter().map(|&k| (k, self.match_keyframe(&q, &q_nodes, &self.keyframes[k]))).collect();
        matched.sort_by(|a, b| b.1.len().cmp(&a.1.len()).then(a.0.cmp(&b.0)));
        let joint = self.cfg.pnp_keyframes.max(1);
        matched.truncate(joint.max(self.cfg.guided.seed_keyframes));
        let fallback = matched.split_off(joint.min(matched.len()));
        // Matches of several keyframes together first; when no pose passes the checks, each
        // keyframe's matches alone seed another try (a keyframe of the wrong place can spoil
        // the joint seed). Every try faces the same checks; the joint try's failure is
        // reported when all fail.
        let first = self.solve(query, &q, &matched);
        if first.is_ok() || !self.cfg.guided.per_keyframe_seeds || matched.len() < 2 {
            return first;
        }
        let min_seed = self.cfg.guided.min_seed_matches;
        for m in matched.iter().chain(fallback.iter().filter(|m| m.1.len() >= min_seed)) {
            if let Ok(e) = self.solve(query, &q, std::slice::from_ref(m)) {
                return Ok(e);
            }
        }
        first
    }
}

#[cfg(test)]
mod tests;
