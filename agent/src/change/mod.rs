//! The change filter (paper §3.4, ours in [`prefilter`]): decides, per cluster of a patrol run,
//! whether it is new since the site's baseline.
//!
//! For one cluster, [`assess`]:
//! 1. samples `views_per_cluster` of its views (seeded by the cluster id, reproducible);
//! 2. for each picks the most similar baseline keyframe that sees the cluster centroid
//!    ([`matching`], the paper's `S`);
//! 3. runs the geometric [`prefilter`] over the cluster's voxels against the baseline depth;
//! 4. compares colours of each pair ([`photometric`]);
//! 5. combines both into the *local* change likelihood — the embedded scorer used when no VLM
//!    is configured — and says whether the prefilter is confident enough to skip the VLM.
//!
//! Composition of the VLM evidence is in [`compose`]; the VLM itself and its schedule live in
//! `crate::vlm`. A cluster with no baseline view is `Unverified`, never dropped.

pub mod camera;
pub mod compose;
pub mod matching;
pub mod photometric;
pub mod prefilter;
pub mod worker;

use ipc_types::ChangeState;
use ipc_types::rng::splitmix64;
use serde::{Deserialize, Serialize};

use crate::archive::{ArchiveError, ArchivedRun, ImageCache};
use crate::fusion::{ClusterSummary, View};
use camera::{KeyframeView, RunFrame};
use matching::{BaselineIndex, MatchParams};
use photometric::{PhotometricParams, PhotometricResult};
use prefilter::{Prefilter, PrefilterParams, PrefilterResult};

/// Change-filter configuration (`[change]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ChangeConfig {
    /// Views sampled per cluster (paper: N; default 5).
    pub views_per_cluster: usize,
    /// Seed of the view sampling.
    pub seed: u64,
    /// Change likelihood at or above which a cluster is `Changed`.
    pub threshold: f32,
    /// Clusters the prefilter is confident about skip the VLM.
    pub prefilter_skips_vlm: bool,
    /// Weight of the geometric score in the local likelihood when the cluster is thick enough
    /// for geometry to decide (the photometric score has the rest).
    pub geometry_weight: f32,
    /// The same weight for thin clusters (flat things: geometry is weak).
    pub geometry_weight_thin: f32,
    /// A cluster counts as confidently unchanged only when the geometry says present *and*
    /// every view pair's photometric score is at most this: geometry alone cannot tell a flat
    /// new thing (a phone on a chair, papers on a desk) from the surface it lies on.
    pub photometric_unchanged_max: f32,
    /// JPEG quality of the evidence images.
    pub evidence_jpeg_quality: u8,
    /// Batches of clusters waiting for the change worker at most (a full queue makes the
    /// mission keep the batch and retry).
    pub queue_batches: usize,
    /// Clusters per run whose evidence images are written to disk at most.
    pub max_evidence_clusters: usize,
    /// While a patrol runs, clusters are (re)assessed every this many seconds (0 = only when
    /// the run stops).
    pub interval_s: f64,
    /// View matching.
    pub matching: MatchParams,
    /// Geometric prefilter.
    pub prefilter: PrefilterParams,
    /// Photometric comparison.
    pub photometric: PhotometricParams,
}

impl Default for ChangeConfig {
    fn default() -> Self {
        Self {
            views_per_cluster: 5,
            seed: 0x5EED,
            threshold: 0.5,
            prefilter_skips_vlm: true,
            geometry_weight: 0.6,
            geometry_weight_thin: 0.3,
            photometric_unchanged_max: 0.05,
            evidence_jpeg_quality: 85,
            queue_batches: 8,
            max_evidence_clusters: 200,
            interval_s: 0.0,
            matching: MatchParams::default(),
            prefilter: PrefilterParams::default(),
            photometric: PhotometricParams::default(),
        }
    }
}

impl ChangeConfig {
    /// Checks ranges; the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        let unit = |x: f32| (0.0..=1.0).contains(&x);
        if self.views_per_cluster == 0 || self.views_per_cluster > 64 {
            return Err("change.views_per_cluster must be in 1..=64".into());
        }
        if !unit(self.threshold) || !unit(self.geometry_weight) || !unit(self.geometry_weight_thin) {
            return Err("change.threshold and the geometry weights must be in [0, 1]".into());
        }
        let m = &self.matching;
        if !(m.sigma_t_m > 0.0 && m.sigma_a_rad > 0.0 && m.candidate_radius_m > 0.0) {
            return Err("change.matching sigmas and radius must be > 0".into());
        }
        let p = &self.prefilter;
        if !(p.margin_m >= 0.0 && p.noise_sigmas >= 0.0 && p.max_range_m > 0.0)
            || p.max_keyframes == 0
            || p.max_points == 0
            || !unit(p.confident_new)
            || !unit(p.confident_unchanged)
            || p.confident_unchanged >= p.confident_new
        {
            return Err(
                "change.prefilter: margins >= 0, counts > 0, 0 <= confident_unchanged < confident_new <= 1"
                    .into(),
            );
        }
        if self.queue_batches == 0 || !(self.interval_s >= 0.0 && self.interval_s.is_finite()) {
            return Err("change.queue_batches must be > 0 and interval_s >= 0".into());
        }
        if !unit(self.photometric.residual_threshold) || self.photometric.max_samples == 0 {
            return Err("change.photometric: residual_threshold in [0, 1], max_samples > 0".into());
        }
        Ok(())
    }
}

/// One cluster to assess.
#[derive(Debug, Clone, Copy)]
pub struct ClusterCase<'a> {
    /// Its summary (box, centroid, keyframes).
    pub summary: &'a ClusterSummary,
    /// Its voxel centroids (empty for a retired cluster: the box is sampled instead).
    pub voxels: &'a [[f64; 3]],
    /// Its views in the current run.
    pub views: &'a [View],
}

/// Where the images come from.
pub struct Sources<'a> {
    /// The current run's archive (its keyframes as written so far).
    pub current: &'a ArchivedRun,
    /// How the current run's archived poses map into the baseline's frame.
    pub current_frame: RunFrame,
    /// The baseline run's archive.
    pub baseline: &'a ArchivedRun,
    /// The baseline's cameras.
    pub index: &'a BaselineIndex,
    /// Decoded images.
    pub cache: &'a mut ImageCache,
}

/// One current view and its matched baseline view.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Pair {
    /// Current keyframe index.
    pub current_keyframe: u32,
    /// Baseline keyframe index.
    pub baseline_keyframe: u32,
    /// The cluster's box in the current keyframe, pixels.
    pub box_px: [u32; 4],
    /// The paper's similarity `S` of the two cameras.
    pub similarity: f64,
    /// Colour comparison of the pair.
    pub photometric: PhotometricResult,
}

/// What the change filter concluded about one cluster (before any VLM answer).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Assessment {
    /// The view pairs (the VLM is shown these).
    pub pairs: Vec<Pair>,
    /// Geometric prefilter.
    pub prefilter: PrefilterResult,
    /// Mean photometric score of the pairs; NaN when none had enough samples.
    pub photometric: f32,
    /// Local change likelihood (prefilter + photometric); NaN when nothing could be compared.
    pub local_likelihood: f32,
    /// State from the local likelihood alone.
    pub local_state: ChangeState,
    /// The prefilter's decision: `New` when geometry is confident the baseline saw through the
    /// cluster; `Present` when geometry saw its surface before *and* every view pair is
    /// photometrically unchanged; else `Unknown` (the VLM, or the local likelihood, decides).
    pub decision: Prefilter,
    /// Whether the prefilter decided (the VLM may be skipped).
    pub prefilter_confident: bool,
    /// Images that could not be read.
    pub image_errors: u32,
}

/// `n` of the views, chosen by a seeded shuffle (all of them when there are fewer).
pub fn sample_views(views: &[View], n: usize, seed: u64, cluster_id: u64) -> Vec<View> {
    let mut order: Vec<(u64, usize)> = views
        .iter()
        .enumerate()
        .map(|(i, v)| {
            (splitmix64(seed ^ splitmix64(cluster_id ^ splitmix64(u64::from(v.keyframe_index)))), i)
        })
        .collect();
    order.sort_unstable();
    order.into_iter().take(n).filter_map(|(_, i)| views.get(i).cloned()).collect()
}

/// Points of a box on a grid (for retired clusters, whose voxels are gone).
fn box_samples(s: &ClusterSummary) -> Vec<[f64; 3]> {
    let n = 6;
    let mut out = Vec::with_capacity(n * n * n);
    for i in 0..n {
        for j in 0..n {
            for k in 0..n {
                let f =
                    |a: usize, d: usize| s.min_m[d] + (s.max_m[d] - s.min_m[d]) * (a as f64 + 0.5) / n as f64;
                out.push([f(i, 0), f(j, 1), f(k, 2)]);
            }
        }
    }
    out
}

/// Assesses one cluster against the baseline.
pub fn assess(case: ClusterCase<'_>, src: &mut Sources<'_>, cfg: &ChangeConfig) -> Assessment {
    let s = case.summary;
    let mut image_errors = 0;
    let mut pairs = Vec::new();
    let mut used_baseline: Vec<u32> = Vec::new();
    let mut photo_scores = Vec::new();
    // The paper pairs a view with baseline keyframes that see the cluster's centroid; a view
    // that does not see it itself (the cluster cut by the image border) would be paired with a
    // baseline keyframe from elsewhere. Views that see the centroid are sampled; the others
    // only when none does.
    let sees_centroid = |v: &View| {
        src.current.record(v.keyframe_index).is_some_and(|r| {
            src.current_frame.camera(r).sees(&s.centroid_m, 0.1, cfg.matching.image_margin_px).is_some()
        })
    };
    let centred: Vec<View> = case.views.iter().filter(|v| sees_centroid(v)).cloned().collect();
    let candidates = if centred.is_empty() { case.views } else { &centred[..] };
    for view in sample_views(candidates, cfg.views_per_cluster, cfg.seed, s.cluster_id) {
        let Some(rec) = src.current.record(view.keyframe_index) else {
            image_errors += 1;
            continue;
        };
        let cam = src.current_frame.camera(rec);
        let Some(m) = src.index.best_match(&cam, &s.centroid_m, &cfg.matching) else { continue };
        let (cur, base) = match (
            src.cache.get(src.current, view.keyframe_index),
            src.cache.get(src.baseline, m.keyframe_index),
        ) {
            (Ok(c), Ok(b)) => (c, b),
            _ => {
                image_errors += 1;
                continue;
            }
        };
        let photometric = photometric::compare(
            &KeyframeView::of(&cur, src.current_frame.camera(&cur.record)),
            view.box_px,
            &s.min_m,
            &s.max_m,
            &KeyframeView::of(&base, camera::of_record(&base.record)),
            &cfg.photometric,
        );
        if photometric.score.is_finite() {
            photo_scores.push(photometric.score);
        }
        if !used_baseline.contains(&m.keyframe_index) {
            used_baseline.push(m.keyframe_index);
        }
        pairs.push(Pair {
            current_keyframe: view.keyframe_index,
            baseline_keyframe: m.keyframe_index,
            box_px: view.box_px,
            similarity: m.similarity,
            photometric,
        });
    }
    // Prefilter: the matched baseline keyframes first, then the nearest that see the centroid.
    let p = &cfg.prefilter;
    for (k, _) in src.index.seeing(&s.centroid_m, p.max_range_m, p.max_keyframes) {
        if used_baseline.len() >= p.max_keyframes {
            break;
        }
        if !used_baseline.contains(&k) {
            used_baseline.push(k);
        }
    }
    used_baseline.truncate(p.max_keyframes);
    let mut depth_images = Vec::new();
    for &k in &used_baseline {
        // The prefilter reads depth only: the colour is not decoded for it.
        match src.cache.get_depth(src.baseline, k) {
            Ok(img) => depth_images.push(img),
            Err(_) => image_errors += 1,
        }
    }
    let depth_views: Vec<KeyframeView<'_>> =
        depth_images.iter().map(|img| KeyframeView::of(img, camera::of_record(&img.record))).collect();
    let boxed;
    let points = if case.voxels.is_empty() {
        boxed = box_samples(s);
        &boxed[..]
    } else {
        case.voxels
    };
    let extent = [s.max_m[0] - s.min_m[0], s.max_m[1] - s.min_m[1], s.max_m[2] - s.min_m[2]];
    let pre = prefilter::prefilter(points, extent, &depth_views, p);
    let photo = if photo_scores.is_empty() {
        f32::NAN
    } else {
        photo_scores.iter().sum::<f32>() / photo_scores.len() as f32
    };
    let thin = extent.iter().copied().fold(f64::INFINITY, f64::min) < p.min_thickness_m;
    // Every compared pair must agree for a cluster to be confidently unchanged.
    let pairs_ok = !pairs.is_empty()
        && pairs.iter().all(|q: &Pair| {
            q.photometric.score.is_finite() && q.photometric.score <= cfg.photometric_unchanged_max
        });
    let geometric_present = pre.present + pre.through >= p.min_samples
        && pre.score.is_finite()
        && pre.score <= p.confident_unchanged;
    let decision = if pre.verdict == Prefilter::New {
        Prefilter::New
    } else if geometric_present && pairs_ok {
        Prefilter::Present
    } else {
        Prefilter::Unknown
    };
    let geo_ok = pre.score.is_finite() && pre.present + pre.through >= p.min_samples / 4;
    let local = match (geo_ok, photo.is_finite()) {
        (true, true) => {
            let w = if thin { cfg.geometry_weight_thin } else { cfg.geometry_weight };
            w * pre.score + (1.0 - w) * photo
        }
        (true, false) => pre.score,
        (false, true) => photo,
        (false, false) => f32::NAN,
    };
    let local_state = if !local.is_finite() {
        ChangeState::Unverified
    } else if local >= cfg.threshold {
        ChangeState::Changed
    } else {
        ChangeState::Unchanged
    };
    Assessment {
        pairs,
        prefilter: pre,
        photometric: photo,
        local_likelihood: local,
        local_state,
        decision,
        prefilter_confident: decision != Prefilter::Unknown,
        image_errors,
    }
}

/// The composed evidence image (JPEG) of one pair.
pub fn evidence(pair: &Pair, src: &mut Sources<'_>, quality: u8) -> Result<Vec<u8>, ArchiveError> {
    let cur = src.cache.get(src.current, pair.current_keyframe)?;
    let base = src.cache.get(src.baseline, pair.baseline_keyframe)?;
    compose::compose_jpeg(&base.color, &cur.color, pair.box_px, quality)
        .map_err(|source| ArchiveError::Codec { path: src.current.dir().to_owned(), source })
}
