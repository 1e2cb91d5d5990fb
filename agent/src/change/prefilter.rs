//! The geometric prefilter (ours, before any VLM call): project a cluster's voxels into the
//! baseline keyframes that see them and read the baseline depth there.
//!
//! - baseline depth ≈ the voxel's depth → the baseline saw a surface there: *present before*;
//! - baseline depth clearly beyond it → the baseline saw *through* the place the object now
//!   occupies: *new*;
//! - baseline depth clearly nearer (occluded), or no depth → *unknown* for that sample.
//!
//! "≈" allows the depth noise of the sensor (σ(z) = 1.2 mm + 1.9 mm·(z − 0.4 m)², Kinect-like,
//! times `noise_sigmas`) plus `margin_m`. The score is `through / (through + present)`.
//!
//! Geometry cannot tell a flat new thing (papers on a desk, a phone on a chair) from the
//! surface it lies on: its points are "present" within the margin either way. So a cluster
//! thinner than `min_thickness_m` along every axis never gets the *present* verdict here, and
//! the change filter trusts a *present* verdict only when the photometric check agrees
//! (`crate::change::assess`). Verdicts need `min_samples` decided samples and a score beyond
//! `confident_new` / below `confident_unchanged`.

use serde::{Deserialize, Serialize};

use super::camera::KeyframeView;

/// Prefilter parameters (`[change.prefilter]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PrefilterParams {
    /// Fixed slack of "same depth", metres.
    pub margin_m: f64,
    /// Multiples of the depth noise σ(z) added to the slack.
    pub noise_sigmas: f64,
    /// Baseline keyframes consulted per cluster at most.
    pub max_keyframes: usize,
    /// Voxels sampled per cluster at most.
    pub max_points: usize,
    /// Farthest baseline camera consulted, metres.
    pub max_range_m: f64,
    /// Decided samples needed for a confident verdict.
    pub min_samples: u32,
    /// Score at or above which the cluster is confidently new.
    pub confident_new: f32,
    /// Score at or below which the cluster is confidently unchanged.
    pub confident_unchanged: f32,
    /// Clusters whose smallest box edge is below this are never confidently unchanged, metres.
    pub min_thickness_m: f64,
    /// Half-size of the baseline neighbourhood searched for the surface, pixels.
    pub neighbourhood_px: u32,
}

impl Default for PrefilterParams {
    fn default() -> Self {
        Self {
            margin_m: 0.03,
            noise_sigmas: 3.0,
            max_keyframes: 8,
            max_points: 300,
            max_range_m: 5.0,
            min_samples: 40,
            confident_new: 0.8,
            confident_unchanged: 0.1,
            min_thickness_m: 0.10,
            neighbourhood_px: 2,
        }
    }
}

/// What the prefilter concluded about one cluster.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Prefilter {
    /// Confidently new since the baseline.
    New,
    /// Confidently present in the baseline.
    Present,
    /// Not decided: the VLM (or the photometric check) decides.
    Unknown,
}

/// Prefilter evidence of one cluster.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PrefilterResult {
    /// Samples where the baseline saw a surface at the voxel's depth.
    pub present: u32,
    /// Samples where the baseline saw through the voxel.
    pub through: u32,
    /// Samples hidden behind a nearer baseline surface.
    pub occluded: u32,
    /// Samples with no baseline depth.
    pub no_depth: u32,
    /// Baseline keyframes consulted.
    pub keyframes: u32,
    /// `through / (through + present)`; NaN when nothing was decided.
    pub score: f32,
    /// The verdict.
    pub verdict: Prefilter,
}

/// Depth-noise σ of the sensor model at range `z`, metres.
pub fn depth_sigma_m(z: f64) -> f64 {
    0.0012 + 0.0019 * (z - 0.4).max(0.0).powi(2)
}

/// Runs the prefilter on a cluster's voxel centroids (`points`, already subsampled or not)
/// against the baseline depth views; `extent_m` is the cluster box's size.
pub fn prefilter(
    points: &[[f64; 3]],
    extent_m: [f64; 3],
    views: &[KeyframeView<'_>],
    p: &PrefilterParams,
) -> PrefilterResult {
    let mut r = PrefilterResult {
        present: 0,
        through: 0,
        occluded: 0,
        no_depth: 0,
        keyframes: views.len() as u32,
        score: f32::NAN,
        verdict: Prefilter::Unknown,
    };
    let step = points.len().div_ceil(p.max_points.max(1)).max(1);
    for view in views {
        for point in points.iter().step_by(step) {
            let Some((px, z)) = view.camera.sees(point, 0.2, 0.0) else { continue };
            let zb = view.depth_m_at(px[0], px[1]);
            if zb <= 0.0 {
                r.no_depth += 1;
                continue;
            }
            let tol = p.margin_m + p.noise_sigmas * (depth_sigma_m(z) + depth_sigma_m(zb));
            // "Present" when any baseline pixel near the projection saw a surface at this depth
            // (the voxel may sit on a silhouette edge, and two cameras never agree to the
            // pixel); "through" only when the pixel itself saw clearly beyond it and no
            // neighbour saw the surface.
            let rad = f64::from(p.neighbourhood_px);
            let mut surface = false;
            let mut dv = -rad;
            while dv <= rad && !surface {
                let mut du = -rad;
                while du <= rad {
                    let zn = view.depth_m_at(px[0] + du, px[1] + dv);
                    if zn > 0.0 && (zn - z).abs() <= tol {
                        surface = true;
                        break;
                    }
                    du += 1.0;
                }
                dv += 1.0;
            }
            if surface {
                r.present += 1;
            } else if zb > z + tol {
                r.through += 1;
            } else if zb < z - tol {
                r.occluded += 1;
            } else {
                r.present += 1;
            }
        }
    }
    let decided = r.present + r.through;
    if decided > 0 {
        r.score = r.through as f32 / decided as f32;
    }
    let thin = extent_m.iter().copied().fold(f64::INFINITY, f64::min) < p.min_thickness_m;
    r.verdict = if decided < p.min_samples {
        Prefilter::Unknown
    } else if r.score >= p.confident_new {
        Prefilter::New
    } else if r.score <= p.confident_unchanged && !thin {
        Prefilter::Present
    } else {
        Prefilter::Unknown
    };
    r
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::change::camera::Camera;
    use crate::images::{ColorImage, DepthImage};
    use ipc_types::geometry::WorldFromCamera;
    use ipc_types::geometry::{Intrinsics, PinholeCamera};

    fn camera() -> Camera {
        // Looking along world +z from the origin (identity rotation).
        let k = Intrinsics { fx_px: 100.0, fy_px: 100.0, cx_px: 49.5, cy_px: 39.5 };
        Camera::new(
            PinholeCamera { intrinsics: k, width_px: 100, height_px: 80 },
            WorldFromCamera::from_parts([0.0; 3], [0.0, 0.0, 0.0, 1.0]),
        )
    }

    fn cube(centre: [f64; 3], size: f64) -> Vec<[f64; 3]> {
        let n = 8;
        let mut out = Vec::new();
        for i in 0..n {
            for j in 0..n {
                for k in 0..n {
                    let f = |a: usize| (a as f64 / (n - 1) as f64 - 0.5) * size;
                    out.push([centre[0] + f(i), centre[1] + f(j), centre[2] + f(k)]);
                }
            }
        }
        out
    }

    #[test]
    fn seen_through_is_new_same_depth_is_present_flat_is_unknown() {
        let cam = camera();
        let p = PrefilterParams::default();
        // Baseline: a wall at 3 m everywhere.
        let no_color = ColorImage::new(0, 0);
        let view = |depth| KeyframeView { camera: cam, color: &no_color, depth, depth_m_per_unit: 0.001 };
        let wall = DepthImage::from_pixel(100, 80, image::Luma([3000]));
        let views = [view(&wall)];
        // A 20 cm box at 1.5 m: the baseline saw the wall far behind it.
        let r = prefilter(&cube([0.0, 0.0, 1.5], 0.2), [0.2; 3], &views, &p);
        assert_eq!(r.verdict, Prefilter::New, "{r:?}");
        // Baseline: the same box was there (depth 1.4 m in front of it, 1.5 at its centre).
        let mut boxed = wall.clone();
        for v in 0..80usize {
            for u in 0..100usize {
                let (x, y) = ((u as f64 - 49.5) / 100.0, (v as f64 - 39.5) / 100.0);
                if x.abs() < 0.12 / 1.4 && y.abs() < 0.12 / 1.4 {
                    boxed.put_pixel(u as u32, v as u32, image::Luma([1400]));
                }
            }
        }
        let views = [view(&boxed)];
        let surface: Vec<[f64; 3]> = cube([0.0, 0.0, 1.5], 0.2).into_iter().filter(|q| q[2] < 1.41).collect();
        let r = prefilter(&surface, [0.2; 3], &views, &p);
        assert_eq!(r.verdict, Prefilter::Present, "{r:?}");
        // The same evidence from a flat cluster is not enough to call it unchanged.
        let r = prefilter(&surface, [0.2, 0.2, 0.04], &views, &p);
        assert_eq!(r.verdict, Prefilter::Unknown, "{r:?}");
        // No baseline depth at all: unknown, never a verdict.
        let empty = DepthImage::new(100, 80);
        let views = [view(&empty)];
        let r = prefilter(&surface, [0.2; 3], &views, &p);
        assert!(r.score.is_nan() && r.verdict == Prefilter::Unknown && r.no_depth > 0);
    }
}
