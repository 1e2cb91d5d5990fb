//! The registration index built from a baseline's keyframes, and [`RegistrationIndex::relocalise`].
//!
//! Per keyframe it keeps the ORB features whose pixel has a usable depth (not on a depth
//! edge), their 3D points in the baseline's world frame, their words, the keyframe's
//! bag-of-words vector and its direct index (features grouped by their tree node at
//! [`RegistrationConfig::direct_index_level`]). The inverted index maps each word to the
//! keyframes that contain it, with the word's weight there.

use std::sync::atomic::{AtomicU64, Ordering};

use serde::{Deserialize, Serialize};

use ipc_types::geometry::Intrinsics;
use ipc_types::geometry::WorldFromCamera;

use super::RegistrationConfig;
use super::features::{self, Descriptor, FeatureError, Features, Keypoint, Match};
use super::math::{self, Rigid, V3};
use super::pnp::{self, Correspondence, RansacParams};
use super::vocab::{self, BowVector, Vocabulary, VocabularyError};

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
    /// Width, pixels.
    pub width_px: u32,
    /// Height, pixels.
    pub height_px: u32,
    /// RGB8, row-major.
    pub color_rgb8: &'a [u8],
    /// u16 depth, little-endian, row-major (0 = no reading); `None` for a query without depth.
    pub depth_le: Option<&'a [u8]>,
    /// Metres per depth unit.
    pub depth_m_per_unit: f64,
    /// Camera model.
    pub intrinsics: Intrinsics,
}

/// A relocalised query.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    /// The query camera's pose in the baseline's frame.
    pub world_from_camera: WorldFromCamera,
    /// PnP inliers after refinement.
    pub inliers: usize,
    /// Correspondences given to PnP.
    pub correspondences: usize,
    /// RMS reprojection error of the inliers, pixels.
    pub rms_px: f64,
    /// RANSAC iterations run.
    pub iterations: u32,
    /// Fraction of inliers with query depth that agree with the baseline's 3D points
    /// (`None` without query depth).
    pub depth_agreement: Option<f64>,
    /// Baseline keyframes whose matches were used, best first.
    pub keyframes: Vec<usize>,
    /// Standard deviation of the camera centre from the PnP fit, metres.
    pub position_sigma_m: f64,
    /// Standard deviation of the orientation from the PnP fit, degrees.
    pub rotation_sigma_deg: f64,
    /// Difference between the 3D-3D fit of the inliers' query depth and the PnP pose
    /// (metres, degrees); `None` without query depth.
    pub disagreement_3d: Option<(f64, f64)>,
    /// The pose fitted to the inliers' query depth points alone (3D-3D, Horn); `None`
    /// without query depth.
    pub fit_3d: Option<WorldFromCamera>,
    /// Whether the pose came from the guided second pass.
    pub guided: bool,
}

/// Why a query was not relocalised.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FailureReason {
    /// The image could not be processed.
    #[error("bad query image: {0}")]
    BadInput(String),
    /// Too few features in the query.
    #[error("only {0} features in the query")]
    TooFewFeatures(usize),
    /// No keyframe shares words with the query.
    #[error("no candidate keyframe")]
    NoCandidates,
    /// Too few matches to try PnP.
    #[error("only {0} matches")]
    TooFewMatches(usize),
    /// RANSAC found no hypothesis.
    #[error("PnP found no pose")]
    PnpFailed,
    /// Sanity: too few inliers.
    #[error("{inliers} inliers < {min}")]
    TooFewInliers {
        /// Inliers found.
        inliers: usize,
        /// Required.
        min: usize,
    },
    /// Sanity: inlier ratio too low.
    #[error("inlier ratio {ratio:.2} < {min:.2}")]
    LowInlierRatio {
        /// Ratio found.
        ratio: f64,
        /// Required.
        min: f64,
    },
    /// Sanity: the pose is not finite.
    #[error("non-finite pose")]
    NonFinite,
    /// Sanity: the geometry leaves the pose poorly determined (e.g. all points far away or
    /// in a small part of the image).
    #[error(
        "pose uncertain: position sigma {position_sigma_m:.3} m, rotation sigma {rotation_sigma_deg:.2} deg"
    )]
    Uncertain {
        /// Camera-centre standard deviation.
        position_sigma_m: f64,
        /// Orientation standard deviation.
        rotation_sigma_deg: f64,
    },
    /// Sanity: the camera is outside the baseline's bounds.
    #[error("camera at {position:?} outside the baseline's bounds")]
    OutsideBounds {
        /// Camera centre found.
        position: [f64; 3],
    },
    /// Sanity: the query's depth disagrees with the baseline's points under the pose.
    #[error("depth agreement {agreement:.2} < {min:.2}")]
    DepthInconsistent {
        /// Fraction agreeing.
        agreement: f64,
        /// Required.
        min: f64,
    },
    /// Sanity: the query has depth, but too few inliers have a usable reading to check the
    /// pose against it.
    #[error("only {with_depth} inliers with depth, {needed} needed to check the pose")]
    DepthUnverifiable {
        /// Inliers with depth.
        with_depth: usize,
        /// Required.
        needed: usize,
    },
    /// Sanity: the 3D-3D fit disagrees with PnP.
    #[error("3D-3D fit differs from PnP by {trans_m:.3} m, {rot_deg:.2} deg")]
    Disagrees3d {
        /// Translation difference.
        trans_m: f64,
        /// Rotation difference.
        rot_deg: f64,
    },
}

impl FailureReason {
    /// Stable short name (for counters and JSON).
    pub fn name(&self) -> &'static str {
        match self {
            FailureReason::BadInput(_) => "bad_input",
            FailureReason::TooFewFeatures(_) => "too_few_features",
            FailureReason::NoCandidates => "no_candidates",
            FailureReason::TooFewMatches(_) => "too_few_matches",
            FailureReason::PnpFailed => "pnp_failed",
            FailureReason::TooFewInliers { .. } => "too_few_inliers",
            FailureReason::LowInlierRatio { .. } => "low_inlier_ratio",
            FailureReason::NonFinite => "non_finite",
            FailureReason::Uncertain { .. } => "uncertain",
            FailureReason::OutsideBounds { .. } => "outside_bounds",
            FailureReason::DepthInconsistent { .. } => "depth_inconsistent",
            FailureReason::DepthUnverifiable { .. } => "depth_unverifiable",
            FailureReason::Disagrees3d { .. } => "disagrees_3d",
        }
    }
}

/// A failed relocalisation.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("relocalisation failed: {reason}")]
pub struct Failure {
    /// Why.
    pub reason: FailureReason,
    /// The pose the sanity checks rejected, when one was computed (diagnostics: lets an
    /// evaluation tell a wrong pose caught from a right one refused).
    pub candidate: Option<WorldFromCamera>,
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

fn depth_at(depth: &[u8], w: usize, x: usize, y: usize) -> u16 {
    let i = 2 * (y * w + x);
    u16::from_le_bytes([depth[i], depth[i + 1]])
}

/// The camera-frame point of a keypoint from its depth, `None` on missing, out-of-range or
/// edge depth.
fn point_from_depth(
    img: &FrameImage<'_>,
    depth: &[u8],
    kp: &Keypoint,
    cfg: &RegistrationConfig,
) -> Option<V3> {
    let (w, h) = (img.width_px as usize, img.height_px as usize);
    let x = kp.x.round() as isize;
    let y = kp.y.round() as isize;
    if x < 1 || y < 1 || x as usize + 1 >= w || y as usize + 1 >= h {
        return None;
    }
    let (x, y) = (x as usize, y as usize);
    let centre = depth_at(depth, w, x, y);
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
            let d = depth_at(depth, w, x + dx - 1, y + dy - 1);
            if d == 0 || (f64::from(d) - f64::from(centre)).abs() > tol {
                return None;
            }
            sum += f64::from(d);
        }
    }
    // The mean of the 3×3 window: the sensor noise is per pixel, and on a smooth surface
    // (the edge test above) the window's mean is its centre's depth.
    let z = sum / 9.0 * img.depth_m_per_unit;
    let k = &img.intrinsics;
    Some([(f64::from(kp.x) - k.cx_px) / k.fx_px * z, (f64::from(kp.y) - k.cy_px) / k.fy_px * z, z])
}

fn image_features(img: &FrameImage<'_>, cfg: &RegistrationConfig) -> Result<Features, FeatureError> {
    let gray = features::rgb_to_gray(img.color_rgb8, img.width_px, img.height_px)?;
    features::extract(&gray, img.width_px, img.height_px, &cfg.orb)
}

fn depth_ok<'a>(img: &FrameImage<'a>) -> Option<&'a [u8]> {
    img.depth_le.filter(|d| d.len() == 2 * img.width_px as usize * img.height_px as usize)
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
        let k = &img.intrinsics;
        let finite = [k.fx_px, k.fy_px, k.cx_px, k.cy_px, img.depth_m_per_unit].iter().all(|v| v.is_finite());
        if !finite || k.fx_px <= 0.0 || k.fy_px <= 0.0 || img.depth_m_per_unit <= 0.0 {
            return Err(IndexError::BadCamera(index));
        }
        if !pose.is_unit() {
            return Err(IndexError::BadPose(index));
        }
        let f = image_features(img, cfg).map_err(|source| IndexError::Image { index, source })?;
        let wfc = Rigid::from_pose(pose);
        let mut kept = Features::default();
        let mut points = Vec::new();
        for (kp, d) in f.keypoints.iter().zip(&f.descriptors) {
            if let Some(p) = point_from_depth(img, depth, kp, cfg) {
                let w = wfc.apply(p);
                kept.keypoints.push(*kp);
                kept.descriptors.push(*d);
                points.push(w.map(|v| v as f32));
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
            let wfc = Rigid::from_pose(&p.pose);
            kfs.push(IndexedKeyframe {
                centre: wfc.t,
                axis: math::mul_mv(&wfc.r, [0.0, 0.0, 1.0]),
                keypoints: p.features.keypoints,
                descriptors: p.features.descriptors,
                points: p.points,
                bow,
                direct_features,
                direct_offsets,
            });
        }
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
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
        let k = &query.intrinsics;
        if ![k.fx_px, k.fy_px, k.cx_px, k.cy_px].iter().all(|v| v.is_finite())
            || k.fx_px <= 0.0
            || k.fy_px <= 0.0
        {
            return Err(fail(FailureReason::BadInput(format!("intrinsics {k:?} must be finite, focal > 0"))));
        }
        if let Some(d) = query.depth_le {
            let expected = 2 * query.width_px as usize * query.height_px as usize;
            if d.len() != expected {
                return Err(fail(FailureReason::BadInput(format!(
                    "depth buffer holds {} bytes, expected {expected}",
                    d.len()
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

    /// PnP, the guided pass and the sanity checks on the matches of `matched` keyframes.
    fn solve(
        &self,
        query: &FrameImage<'_>,
        q: &Features,
        matched: &[(usize, Vec<Match>)],
    ) -> Result<Estimate, Failure> {
        let fail = |reason| Failure { reason, candidate: None };
        let reject =
            |reason: FailureReason, cfw: &Rigid| Failure { reason, candidate: Some(cfw.inverse().to_pose()) };
        // One correspondence per query feature: its closest match over the chosen keyframes.
        let mut best: Vec<Option<(u32, usize, u32)>> = vec![None; q.len()];
        for (k, ms) in matched {
            for m in ms {
                let slot = &mut best[m.query as usize];
                if slot.is_none_or(|(d, _, _)| m.distance < d) {
                    *slot = Some((m.distance, *k, m.train));
                }
            }
        }
        let mut cs = Vec::new();
        let mut q_of = Vec::new();
        for (qi, b) in best.iter().enumerate() {
            if let Some((_, k, t)) = b {
                let p = self.keyframes[*k].points[*t as usize];
                let kp = q.keypoints[qi];
                let sigma_px = f64::from(self.cfg.orb.scale_factor).powi(i32::from(kp.octave));
                cs.push(Correspondence {
                    pixel: [f64::from(kp.x), f64::from(kp.y)],
                    world: p.map(f64::from),
                    sigma_px,
                });
                q_of.push(qi);
            }
        }
        // The first pass may seed the guided pass with fewer matches than an accepted pose needs.
        let min_first = if self.cfg.guided.enabled {
            self.cfg.guided.min_seed_matches.clamp(6, self.cfg.min_inliers.max(6))
        } else {
            self.cfg.min_inliers
        };
        if cs.len() < min_first {
            return Err(fail(FailureReason::TooFewMatches(cs.len())));
        }
        let seed = cs.len() as u64 ^ (u64::from(q.keypoints[0].x.to_bits()) << 32);
        let params = RansacParams {
            confidence: self.cfg.ransac_confidence,
            threshold_px: self.cfg.inlier_threshold_px,
            max_iterations: self.cfg.ransac_max_iterations,
            seed,
        };
        let mut res = pnp::solve_pnp_ransac(&query.intrinsics, &cs, &params)
            .ok_or_else(|| fail(FailureReason::PnpFailed))?;
        // Guided second pass: the first pose projects the 3D points of the keyframes that see
        // the same place into the query, and each is matched only against query features near
        // its projection (so a looser ratio is safe). It recovers the weakly matched views and
        // adds correspondences from more keyframes; every check below applies to its result.
        let mut guided = false;
        if self.cfg.guided.enabled && res.inliers.len() >= self.cfg.guided.min_seed_inliers {
            let seed_w = res.camera_from_world.inverse();
            let m = self.cfg.bounds_margin_m;
            let inside = (0..3)
                .all(|a| seed_w.t[a] >= self.bounds_min[a] - m && seed_w.t[a] <= self.bounds_max[a] + m);
            if inside && res.camera_from_world.is_finite() {
                let prefer: Vec<usize> = matched.iter().map(|(k, _)| *k).collect();
                let (gcs, gq) = self.guided_correspondences(q, query, &res.camera_from_world, &prefer);
                if gcs.len() >= self.cfg.min_inliers {
                    let gp = RansacParams { seed: params.seed ^ 0x9e37_79b9, ..params };
                    if let Some(g) = pnp::solve_pnp_ransac(&query.intrinsics, &gcs, &gp)
                        && g.inliers.len() > res.inliers.len()
                    {
                        cs = gcs;
                        q_of = gq;
                        res = g;
                        guided = true;
                    }
                }
            }
        }
        if cs.len() < self.cfg.min_inliers {
            return Err(fail(FailureReason::TooFewMatches(cs.len())));
        }
        // The query's own depth of each correspondence (camera frame), when it has depth.
        let query_depth = depth_ok(query);
        let depth_points: Option<Vec<pnp::DepthPoint>> = query_depth.map(|depth| {
            q_of.iter()
                .map(|&qi| {
                    point_from_depth(query, depth, &q.keypoints[qi], &self.cfg).map(|p| {
                        (p, self.cfg.depth_sigma_floor_m + self.cfg.depth_sigma_at_1m_m * p[2] * p[2])
                    })
                })
                .collect()
        });
        let pnp_only = res.camera_from_world;
        if let Some(dp) = &depth_points {
            // RGB-D refinement: reprojection and 3D residuals of all inliers together.
            let th2 = self.cfg.inlier_threshold_px * self.cfg.inlier_threshold_px;
            let k = &query.intrinsics;
            let refined = pnp::refine_rgbd(k, &res.camera_from_world, &cs, Some(dp), &res.inliers, 10);
            let inliers: Vec<usize> =
                (0..cs.len()).filter(|&i| pnp::reprojection_error2(k, &refined, &cs[i]) <= th2).collect();
            if !inliers.is_empty() {
                let rms =
                    (inliers.iter().map(|&i| pnp::reprojection_error2(k, &refined, &cs[i])).sum::<f64>()
                        / inliers.len() as f64)
                        .sqrt();
                let (ps, rs) = pnp::uncertainty(k, &refined, &cs, &inliers, rms);
                res.camera_from_world = refined;
                res.inliers = inliers;
                res.rms_px = rms;
                res.position_sigma_m = ps;
                res.rotation_sigma_rad = rs;
            }
        }
        // Sanity checks.
        let cfw = res.camera_from_world;
        if !cfw.is_finite() || !res.rms_px.is_finite() {
            return Err(fail(FailureReason::NonFinite));
        }
        if res.inliers.len() < self.cfg.min_inliers {
            return Err(reject(
                FailureReason::TooFewInliers { inliers: res.inliers.len(), min: self.cfg.min_inliers },
                &cfw,
            ));
        }
        let ratio = res.inliers.len() as f64 / cs.len() as f64;
        if ratio < self.cfg.min_inlier_ratio {
            return Err(reject(
                FailureReason::LowInlierRatio { ratio, min: self.cfg.min_inlier_ratio },
                &cfw,
            ));
        }
        let rotation_sigma_deg = res.rotation_sigma_rad.to_degrees();
        if res.position_sigma_m > self.cfg.max_position_sigma_m
            || rotation_sigma_deg > self.cfg.max_rotation_sigma_deg
        {
            return Err(reject(
                FailureReason::Uncertain { position_sigma_m: res.position_sigma_m, rotation_sigma_deg },
                &cfw,
            ));
        }
        let wfc = cfw.inverse();
        let m = self.cfg.bounds_margin_m;
        if (0..3).any(|a| wfc.t[a] < self.bounds_min[a] - m || wfc.t[a] > self.bounds_max[a] + m) {
            return Err(reject(FailureReason::OutsideBounds { position: wfc.t }, &cfw));
        }
        let mut depth_agreement = None;
        let mut disagreement_3d = None;
        let mut fit_3d = None;
        if let Some(dp) = &depth_points {
            let mut src = Vec::new();
            let mut dst = Vec::new();
            let mut agree = 0usize;
            for &i in &res.inliers {
                let Some((pc, _)) = dp[i] else { continue };
                let pw = wfc.apply(pc);
                let tol = self.cfg.depth_tolerance_abs_m + self.cfg.depth_tolerance_rel * pc[2];
                if math::norm(math::sub(pw, cs[i].world)) <= tol {
                    agree += 1;
                }
                src.push(pc);
                dst.push(cs[i].world);
            }
            let needed = (self.cfg.min_inliers / 2).max(3);
            if src.len() < needed {
                return Err(reject(FailureReason::DepthUnverifiable { with_depth: src.len(), needed }, &cfw));
            }
            let a = agree as f64 / src.len() as f64;
            depth_agreement = Some(a);
            if a < self.cfg.min_depth_agreement {
                return Err(reject(
                    FailureReason::DepthInconsistent { agreement: a, min: self.cfg.min_depth_agreement },
                    &cfw,
                ));
            }
            // 3D-3D: the inliers' depth points alone against the reprojection-only PnP pose.
            let fit =
                math::absolute_orientation(&src, &dst, None).ok_or_else(|| fail(FailureReason::NonFinite))?;
            let pnp_w = pnp_only.inverse();
            let d = fit.inverse().compose(&pnp_w);
            let trans_m = math::norm(math::sub(fit.t, pnp_w.t));
            let rot_deg = math::rotation_angle(&d.r).to_degrees();
            disagreement_3d = Some((trans_m, rot_deg));
            fit_3d = Some(fit.to_pose());
            if trans_m > self.cfg.max_3d_disagreement_m || rot_deg > self.cfg.max_3d_disagreement_deg {
                return Err(reject(FailureReason::Disagrees3d { trans_m, rot_deg }, &cfw));
            }
        }
        Ok(Estimate {
            world_from_camera: wfc.to_pose(),
            inliers: res.inliers.len(),
            correspondences: cs.len(),
            rms_px: res.rms_px,
            iterations: res.iterations,
            depth_agreement,
            keyframes: matched.iter().map(|(k, _)| *k).collect(),
            position_sigma_m: res.position_sigma_m,
            rotation_sigma_deg,
            disagreement_3d,
            fit_3d,
            guided,
        })
    }

    /// The guided pass' correspondences under the first pose `cfw` (`camera_from_world`):
    /// the 3D points of the keyframes in `prefer` and of the nearest keyframes looking the same
    /// way are projected into the query; each is matched against the query features within
    /// [`GuidedConfig::radius_px`] of its projection whose pyramid level fits the predicted
    /// scale, with a ratio test among those. One correspondence per query feature (the
    /// closest descriptor).
    fn guided_correspondences(
        &self,
        q: &Features,
        query: &FrameImage<'_>,
        cfw: &Rigid,
        prefer: &[usize],
    ) -> (Vec<Correspondence>, Vec<usize>) {
        let g = &self.cfg.guided;
        let wfc = cfw.inverse();
        let axis = math::mul_mv(&wfc.r, [0.0, 0.0, 1.0]);
        let cos_max = g.max_angle_deg.to_radians().cos();
        let mut near: Vec<(f64, usize)> = self
            .keyframes
            .iter()
            .enumerate()
            .filter_map(|(i, kf)| {
                let d = math::norm(math::sub(kf.centre, wfc.t));
                (d <= g.max_distance_m && math::dot(kf.axis, axis) >= cos_max).then_some((d, i))
            })
            .collect();
        near.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let mut chosen: Vec<usize> = prefer.iter().copied().take(g.keyframes).collect();
        for (_, i) in near {
            if chosen.len() >= g.keyframes {
                break;
            }
            if !chosen.contains(&i) {
                chosen.push(i);
            }
        }
        const CELL: f64 = 16.0;
        let (w, h) = (f64::from(query.width_px), f64::from(query.height_px));
        let gw = ((w / CELL).ceil() as usize).max(1);
        let gh = ((h / CELL).ceil() as usize).max(1);
        let mut grid: Vec<Vec<u32>> = vec![Vec::new(); gw * gh];
        for (i, kp) in q.keypoints.iter().enumerate() {
            let cx = ((f64::from(kp.x) / CELL).max(0.0) as usize).min(gw - 1);
            let cy = ((f64::from(kp.y) / CELL).max(0.0) as usize).min(gh - 1);
            grid[cy * gw + cx].push(i as u32);
        }
        let k = &query.intrinsics;
        let r = g.radius_px.max(1.0);
        let ln_scale = f64::from(self.cfg.orb.scale_factor).ln().max(1e-3);
        // Per query feature: (distance, world point).
        let mut best: Vec<Option<(u32, V3)>> = vec![None; q.len()];
        for &ki in &chosen {
            let kf = &self.keyframes[ki];
            for (j, p) in kf.points.iter().enumerate() {
                let pw = p.map(f64::from);
                let pc = cfw.apply(pw);
                if pc[2] < self.cfg.min_depth_m {
                    continue;
                }
                let u = k.fx_px * pc[0] / pc[2] + k.cx_px;
                let v = k.fy_px * pc[1] / pc[2] + k.cy_px;
                if !(u >= 0.0 && v >= 0.0 && u < w && v < h) {
                    continue;
                }
                let d_kf = math::norm(math::sub(pw, kf.centre));
                let pred = f64::from(kf.keypoints[j].octave) + (d_kf / math::norm(pc)).ln() / ln_scale;
                let desc = &kf.descriptors[j];
                let (mut b, mut b2) = ((u32::MAX, 0u32), u32::MAX);
                let x0 = ((u - r) / CELL).floor().max(0.0) as usize;
                let x1 = (((u + r) / CELL).floor() as usize).min(gw - 1);
                let y0 = ((v - r) / CELL).floor().max(0.0) as usize;
                let y1 = (((v + r) / CELL).floor() as usize).min(gh - 1);
                for cy in y0..=y1 {
                    for cx in x0..=x1 {
                        for &qi in &grid[cy * gw + cx] {
                            let kp = &q.keypoints[qi as usize];
                            let (dx, dy) = (f64::from(kp.x) - u, f64::from(kp.y) - v);
                            if dx * dx + dy * dy > r * r
                                || (f64::from(kp.octave) - pred).abs() > g.octave_slack
                            {
                                continue;
                            }
                            let d = features::hamming(&q.descriptors[qi as usize], desc);
                            if d < b.0 {
                                b2 = b.0;
                                b = (d, qi);
                            } else if d < b2 {
                                b2 = d;
                            }
                        }
                    }
                }
                if b.0 <= g.max_hamming && (b2 == u32::MAX || (b.0 as f32) < g.ratio * b2 as f32) {
                    let slot = &mut best[b.1 as usize];
                    if slot.is_none_or(|(d, _)| b.0 < d) {
                        *slot = Some((b.0, pw));
                    }
                }
            }
        }
        let mut cs = Vec::new();
        let mut q_of = Vec::new();
        for (qi, b) in best.iter().enumerate() {
            if let Some((_, pw)) = b {
                let kp = q.keypoints[qi];
                cs.push(Correspondence {
                    pixel: [f64::from(kp.x), f64::from(kp.y)],
                    world: *pw,
                    sigma_px: f64::from(self.cfg.orb.scale_factor).powi(i32::from(kp.octave)),
                });
                q_of.push(qi);
            }
        }
        (cs, q_of)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::rng;

    const W: u32 = 320;
    const H: u32 = 240;

    fn k() -> Intrinsics {
        Intrinsics { fx_px: 262.5, fy_px: 262.5, cx_px: 159.5, cy_px: 119.5 }
    }

    /// Gray value of the textured wall `z = 2` at world `(x, y)`: 4 cm cells of hashed gray.
    fn wall(x: f64, y: f64, seed: u64) -> f64 {
        let (cx, cy) = ((x / 0.04).floor() as i64, (y / 0.04).floor() as i64);
        let mut s = seed ^ (cx as u64).wrapping_mul(0x9e37_79b9) ^ (cy as u64).wrapping_mul(0x85eb_ca6b);
        let v = (rng::step(&mut s) % 200) as f64 + 30.0;
        v + 20.0 * (x * 7.0).sin() * (y * 5.0).cos()
    }

    /// RGB + depth of the wall seen from `pose` (2×2 supersampled colour, z-depth in mm).
    fn view(pose: &WorldFromCamera, seed: u64) -> (Vec<u8>, Vec<u8>) {
        let wfc = Rigid::from_pose(pose);
        let k = k();
        let mut rgb = Vec::with_capacity((W * H * 3) as usize);
        let mut depth = Vec::with_capacity((W * H * 2) as usize);
        for v in 0..H {
            for u in 0..W {
                let mut acc = 0.0;
                let mut z_px = 0.0;
                for (du, dv) in [(-0.25, -0.25), (0.25, -0.25), (-0.25, 0.25), (0.25, 0.25), (0.0, 0.0)] {
                    let d = [
                        (f64::from(u) + du - k.cx_px) / k.fx_px,
                        (f64::from(v) + dv - k.cy_px) / k.fy_px,
                        1.0,
                    ];
                    let dw = math::mul_mv(&wfc.r, d);
                    let t = (2.0 - wfc.t[2]) / dw[2];
                    let p = math::add(wfc.t, math::scale(dw, t));
                    if (du, dv) == (0.0, 0.0) {
                        z_px = t;
                    } else {
                        acc += wall(p[0], p[1], seed) / 4.0;
                    }
                }
                let g = acc.clamp(0.0, 255.0) as u8;
                rgb.extend_from_slice(&[g, g, g]);
                depth.extend_from_slice(&((z_px * 1000.0).round() as u16).to_le_bytes());
            }
        }
        (rgb, depth)
    }

    fn pose_at(x: f64, y: f64, yaw: f64) -> WorldFromCamera {
        Rigid { r: math::exp_so3([0.0, yaw, 0.0]), t: [x, y, 0.0] }.to_pose()
    }

    fn frame<'a>(img: &'a (Vec<u8>, Vec<u8>), depth: bool) -> FrameImage<'a> {
        FrameImage {
            width_px: W,
            height_px: H,
            color_rgb8: &img.0,
            depth_le: depth.then_some(img.1.as_slice()),
            depth_m_per_unit: 0.001,
            intrinsics: k(),
        }
    }

    fn small_cfg(mode: Mode) -> RegistrationConfig {
        RegistrationConfig {
            mode,
            orb: features::OrbConfig { max_features: 500, ..features::OrbConfig::default() },
            vocabulary: vocab::VocabularyConfig { levels: 3, ..vocab::VocabularyConfig::default() },
            ..RegistrationConfig::default()
        }
    }

    /// An RGB8 image and its little-endian u16 depth.
    type Rgbd = (Vec<u8>, Vec<u8>);

    /// Six keyframes of the wall along x, 12 cm apart: images and poses.
    fn wall_keyframes() -> (Vec<Rgbd>, Vec<WorldFromCamera>) {
        let poses: Vec<WorldFromCamera> =
            (0..6).map(|i| pose_at(-0.3 + 0.12 * f64::from(i), 0.0, 0.0)).collect();
        (poses.iter().map(|p| view(p, 5)).collect(), poses)
    }

    #[test]
    fn relocalises_a_known_view_of_a_textured_wall() {
        let (imgs, poses) = wall_keyframes();
        let kfs: Vec<(FrameImage<'_>, WorldFromCamera)> =
            imgs.iter().zip(&poses).map(|(i, p)| (frame(i, true), *p)).collect();
        for mode in [Mode::Shortlist, Mode::Naive] {
            let index = RegistrationIndex::build(&kfs, &small_cfg(mode)).unwrap();
            assert_eq!(index.len(), 6);
            let truth = pose_at(0.05, 0.04, 0.05);
            let q = view(&truth, 5);
            for with_depth in [true, false] {
                let e = index.relocalise(&frame(&q, with_depth)).unwrap();
                let est = Rigid::from_pose(&e.world_from_camera);
                let tr = Rigid::from_pose(&truth);
                let d = math::norm(math::sub(est.t, tr.t));
                let a = math::rotation_angle(&math::mul_mm(&math::transpose(&est.r), &tr.r)).to_degrees();
                assert!(d < 0.01 && a < 0.5, "{mode:?} depth {with_depth}: {d} m, {a} deg");
                assert!(e.inliers >= 30);
                assert_eq!(e.depth_agreement.is_some(), with_depth);
            }
            // A different wall: no pose, a reason.
            let other = view(&truth, 77);
            let f = index.relocalise(&frame(&other, true)).unwrap_err();
            assert!(!matches!(f.reason, FailureReason::BadInput(_)), "{f}");
            assert_eq!(index.stats().accepted.load(Ordering::Relaxed), 2);
            assert_eq!(index.stats().failed.load(Ordering::Relaxed), 1);
        }
    }

    #[test]
    fn an_uncertain_pose_is_rejected_with_its_candidate() {
        let (imgs, poses) = wall_keyframes();
        let kfs: Vec<(FrameImage<'_>, WorldFromCamera)> =
            imgs.iter().zip(&poses).map(|(i, p)| (frame(i, true), *p)).collect();
        let truth = pose_at(0.05, 0.04, 0.05);
        let q = view(&truth, 5);
        let ok = RegistrationIndex::build(&kfs, &small_cfg(Mode::Shortlist)).unwrap();
        let e = ok.relocalise(&frame(&q, true)).unwrap();
        assert!(e.position_sigma_m > 0.0 && e.position_sigma_m <= 0.025, "{}", e.position_sigma_m);
        // The same pose faces limits below its own uncertainty: rejected, the candidate kept.
        let strict = RegistrationConfig {
            max_position_sigma_m: e.position_sigma_m / 2.0,
            ..small_cfg(Mode::Shortlist)
        };
        let index = RegistrationIndex::build(&kfs, &strict).unwrap();
        let f = index.relocalise(&frame(&q, true)).unwrap_err();
        assert!(matches!(f.reason, FailureReason::Uncertain { .. }), "{f}");
        assert!(f.candidate.is_some());
        assert_eq!(index.stats().rejected_by_sanity.load(Ordering::Relaxed), 1);
    }

    #[test]
    fn bad_input_is_a_typed_error() {
        let p = pose_at(0.0, 0.0, 0.0);
        let img = view(&p, 5);
        let cfg = small_cfg(Mode::Shortlist);
        assert!(matches!(RegistrationIndex::build(&[], &cfg), Err(IndexError::Empty)));
        assert!(matches!(
            RegistrationIndex::build(&[(frame(&img, false), p)], &cfg),
            Err(IndexError::NoDepth(0))
        ));
        let bad_pose = WorldFromCamera::from_parts([0.0; 3], [0.0, 0.0, 0.0, 2.0]);
        assert!(matches!(
            RegistrationIndex::build(&[(frame(&img, true), bad_pose)], &cfg),
            Err(IndexError::BadPose(0))
        ));
        let too_many = RegistrationConfig { max_keyframes: 1, ..cfg.clone() };
        let two = [(frame(&img, true), p), (frame(&img, true), p)];
        assert!(matches!(
            RegistrationIndex::build(&two, &too_many),
            Err(IndexError::TooMany { given: 2, max: 1 })
        ));
        let index = RegistrationIndex::build(&[(frame(&img, true), p)], &cfg).unwrap();
        let mut q = frame(&img, true);
        q.color_rgb8 = &img.0[..100];
        assert!(matches!(index.relocalise(&q).unwrap_err().reason, FailureReason::BadInput(_)));
        let mut q = frame(&img, true);
        q.depth_le = Some(&img.1[..10]);
        assert!(matches!(index.relocalise(&q).unwrap_err().reason, FailureReason::BadInput(_)));
        let mut q = frame(&img, true);
        q.intrinsics.fx_px = 0.0;
        assert!(matches!(index.relocalise(&q).unwrap_err().reason, FailureReason::BadInput(_)));
    }
}
