//! The photometric comparison of the local scorer: the cluster's pixels in a current view are
//! carried through the current depth into the matched baseline view, and their colours are
//! compared with what the baseline saw there.
//!
//! Lighting differs between runs, so colours are compared after a per-channel gain estimated
//! (median ratio) from the box's *background* samples (pixels whose 3D point lies outside the
//! cluster), which did not change. Registration and JPEG are imperfect, so each current pixel
//! is compared with the best of the 3 × 3 baseline pixels around its reprojection. Samples the
//! baseline could not see (outside its image, or behind a nearer baseline surface) are skipped.

use serde::{Deserialize, Serialize};

use super::camera::KeyframeView;
use super::prefilter::depth_sigma_m;

/// Photometric parameters (`[change.photometric]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PhotometricParams {
    /// Pixels sampled per box at most.
    pub max_samples: usize,
    /// Normalised colour residual above which a sample differs.
    pub residual_threshold: f32,
    /// Fewest cluster samples for a score.
    pub min_samples: u32,
    /// Slack of the "inside the cluster box" test, metres.
    pub box_margin_m: f64,
}

impl Default for PhotometricParams {
    fn default() -> Self {
        Self { max_samples: 1500, residual_threshold: 0.2, min_samples: 20, box_margin_m: 0.02 }
    }
}

/// The comparison of one view pair.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PhotometricResult {
    /// Cluster samples compared.
    pub samples: u32,
    /// Of those, samples whose colour differs.
    pub differing: u32,
    /// Background samples the gain came from.
    pub background: u32,
    /// Per-channel gain current ≈ gain × baseline.
    pub gain: [f32; 3],
    /// `differing / samples`; NaN below `min_samples`.
    pub score: f32,
}

fn median(v: &mut [f32]) -> Option<f32> {
    if v.is_empty() {
        return None;
    }
    let mid = v.len() / 2;
    v.select_nth_unstable_by(mid, f32::total_cmp);
    Some(v[mid])
}

/// Compares the cluster (world box `min_m..max_m`) inside `box_px` of `current` with `baseline`.
pub fn compare(
    current: &KeyframeView<'_>,
    box_px: [u32; 4],
    min_m: &[f64; 3],
    max_m: &[f64; 3],
    baseline: &KeyframeView<'_>,
    p: &PhotometricParams,
) -> PhotometricResult {
    let [u0, v0, u1, v1] = box_px.map(i64::from);
    let area = ((u1 - u0 + 1).max(1) * (v1 - v0 + 1).max(1)) as f64;
    let step = ((area / p.max_samples.max(1) as f64).sqrt().ceil() as i64).max(1);
    let m = p.box_margin_m;
    let inside = |q: &[f64; 3]| (0..3).all(|i| q[i] >= min_m[i] - m && q[i] <= max_m[i] + m);
    // (current colour, baseline 3×3 neighbourhood) per cluster sample; ratios per background one.
    let mut cluster: Vec<([f32; 3], [[f32; 3]; 9])> = Vec::new();
    let mut ratios: [Vec<f32>; 3] = [Vec::new(), Vec::new(), Vec::new()];
    let mut v = v0;
    while v <= v1 {
        let mut u = u0;
        while u <= u1 {
            let (uu, vv) = (u, v);
            u += step;
            let zc = current.depth_m(uu, vv);
            let Some(cc) = current.rgb(uu, vv) else { continue };
            if zc <= 0.0 {
                continue;
            }
            let q = current.camera.unproject(uu as f64, vv as f64, zc);
            let Some((pb, zq)) = baseline.camera.sees(&q, 0.2, 1.0) else { continue };
            let (ub, vb) = (pb[0].round() as i64, pb[1].round() as i64);
            let zb = baseline.depth_m(ub, vb);
            if zb > 0.0 && zb < zq - (0.05 + 3.0 * depth_sigma_m(zq)) {
                continue; // Something nearer hid this point from the baseline camera.
            }
            if inside(&q) {
                let mut nb = [[0f32; 3]; 9];
                let mut k = 0;
                for dv in -1..=1 {
                    for du in -1..=1 {
                        nb[k] = baseline.rgb(ub + du, vb + dv).unwrap_or([f32::NAN; 3]);
                        k += 1;
                    }
                }
                cluster.push((cc, nb));
            } else if let Some(cb) = baseline.rgb(ub, vb) {
                for c in 0..3 {
                    ratios[c].push((cc[c] + 8.0) / (cb[c] + 8.0));
                }
            }
        }
        v += step;
    }
    let background = ratios[0].len() as u32;
    let gain = if background >= 20 {
        let mut g = [1f32; 3];
        for c in 0..3 {
            g[c] = median(&mut ratios[c]).unwrap_or(1.0).clamp(0.25, 4.0);
        }
        g
    } else {
        // Too little background: estimate from the cluster samples themselves (robust for an
        // unchanged object; a changed one differs in more than brightness anyway).
        let mut g = [1f32; 3];
        for c in 0..3 {
            let mut r: Vec<f32> = cluster
                .iter()
                .map(|(cc, nb)| (cc[c] + 8.0) / (nb[4][c] + 8.0))
                .filter(|x| x.is_finite())
                .collect();
            g[c] = median(&mut r).unwrap_or(1.0).clamp(0.25, 4.0);
        }
        g
    };
    let mut differing = 0;
    for (cc, nb) in &cluster {
        let best = nb
            .iter()
            .filter(|b| b[0].is_finite())
            .map(|b| {
                let d: f32 = (0..3).map(|c| (cc[c] - gain[c] * b[c]).abs()).sum();
                let s: f32 = (0..3).map(|c| cc[c] + gain[c] * b[c]).sum();
                d / (s + 60.0)
            })
            .fold(f32::INFINITY, f32::min);
        if best > p.residual_threshold {
            differing += 1;
        }
    }
    let samples = cluster.len() as u32;
    let score = if samples >= p.min_samples { differing as f32 / samples as f32 } else { f32::NAN };
    PhotometricResult { samples, differing, background, gain, score }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::change::camera::Camera;
    use crate::images::{ColorImage, DepthImage};
    use ipc_types::geometry::WorldFromCamera;
    use ipc_types::geometry::{Intrinsics, PinholeCamera};

    fn cam() -> Camera {
        let k = Intrinsics { fx_px: 100.0, fy_px: 100.0, cx_px: 49.5, cy_px: 39.5 };
        Camera::new(
            PinholeCamera { intrinsics: k, width_px: 100, height_px: 80 },
            WorldFromCamera::from_parts([0.0; 3], [0.0, 0.0, 0.0, 1.0]),
        )
    }

    /// A wall at 2 m with a horizontal colour ramp, and optionally a red square object at
    /// 1.5 m in the middle.
    fn scene(object: bool, light: f32) -> (ColorImage, DepthImage) {
        let (mut color, mut depth) = (Vec::new(), Vec::new());
        for v in 0..80 {
            for u in 0..100 {
                let on = object && (40..60).contains(&u) && (30..50).contains(&v);
                let c = if on { [200.0, 30.0, 30.0] } else { [u as f32 * 2.0, 100.0, 150.0 - v as f32] };
                color.extend(c.map(|x| (x * light).clamp(0.0, 255.0) as u8));
                depth.push(if on { 1500 } else { 2000 });
            }
        }
        (ColorImage::from_raw(100, 80, color).unwrap(), DepthImage::from_raw(100, 80, depth).unwrap())
    }

    #[test]
    fn a_new_object_differs_an_unchanged_one_does_not_even_under_other_light() {
        let p = PhotometricParams::default();
        let (cc, cd) = scene(true, 1.0);
        let current = KeyframeView { camera: cam(), color: &cc, depth: &cd, depth_m_per_unit: 0.001 };
        // The object's world box.
        let (min_m, max_m) = ([-0.1, -0.1, 1.45], [0.1, 0.1, 1.55]);
        let box_px = [35, 25, 65, 55];
        let (bc, bd) = scene(false, 0.7);
        let empty = KeyframeView { camera: cam(), color: &bc, depth: &bd, depth_m_per_unit: 0.001 };
        let r = compare(&current, box_px, &min_m, &max_m, &empty, &p);
        assert!(r.score > 0.8, "{r:?}");
        let (bc, bd) = scene(true, 0.7);
        let same = KeyframeView { camera: cam(), color: &bc, depth: &bd, depth_m_per_unit: 0.001 };
        let r = compare(&current, box_px, &min_m, &max_m, &same, &p);
        assert!(r.score < 0.1, "{r:?}");
        assert!((r.gain[1] - 1.0 / 0.7).abs() < 0.1, "{r:?}");
    }
}
