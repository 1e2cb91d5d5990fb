//! Back-projection (paper §3.1): pixels whose detection likelihood exceeds the threshold and
//! whose depth is valid become world points, using the keyframe's intrinsics and pose.
//!
//! Masks may be at a reduced resolution: each mask pixel is mapped to the frame pixel under
//! its centre, so a half-resolution mask costs a quarter of the work.
//!
//! Real segmenters' masks spill over object outlines, and depth sensors put "flying pixels"
//! between a foreground edge and the background behind it. Two rules keep those pixels out of
//! the maps (issue 18, item 1):
//! - **depth edge**: a mask pixel is not fused when the valid depths of its frame pixel's 3×3
//!   neighbourhood span more than `depth_edge_rel` of its own depth (the mask is eroded along
//!   depth discontinuities; a flying pixel always lies on one);
//! - **behind the foreground**: the mask is cut into blocks of `foreground_block_px` mask
//!   pixels; a pixel whose depth is more than `behind_foreground_rel` beyond the nearest fused
//!   candidate of its block and the 8 around it is the background a spilled mask covers, and is
//!   not fused.
//!
//! Either rule is off at 0.

use glam::{DAffine3, DMat3, DVec3};
use ipc_types::geometry::{Intrinsics, WorldFromCamera};

pub use crate::keyframe::KeyframeGeometry;

/// Back-projection limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BackprojectConfig {
    /// Likelihood above which a pixel is a detection (paper: 0.5).
    pub likelihood_threshold: f32,
    /// Nearest valid depth, metres.
    pub min_depth_m: f64,
    /// Farthest valid depth, metres.
    pub max_depth_m: f64,
    /// Depth-edge rule: largest span of the valid depths around a pixel (3×3), as a fraction of
    /// its depth; 0 = off.
    pub depth_edge_rel: f64,
    /// Behind-the-foreground rule: block size in mask pixels; 0 = off.
    pub foreground_block_px: u32,
    /// Behind-the-foreground rule: how far beyond the local foreground a pixel may lie, as a
    /// fraction of the foreground's depth.
    pub behind_foreground_rel: f64,
}

impl Default for BackprojectConfig {
    fn default() -> Self {
        Self {
            likelihood_threshold: 0.5,
            min_depth_m: 0.3,
            max_depth_m: 5.0,
            depth_edge_rel: 0.05,
            foreground_block_px: 8,
            behind_foreground_rel: 0.1,
        }
    }
}

impl BackprojectConfig {
    /// The depth-unit range of a valid depth (`d` in it ⇔ `min_depth_m <= d·m_per_unit <=
    /// max_depth_m`), computed the same way as the per-pixel test.
    fn valid(&self, d: u16, m_per_unit: f64) -> Option<f64> {
        if d == 0 {
            return None;
        }
        let z = f64::from(d) * m_per_unit;
        (z >= self.min_depth_m && z <= self.max_depth_m).then_some(z)
    }
}

/// Whether the valid depths of the 3×3 neighbourhood of frame pixel `u, v` span more than
/// `rel` of `d` (a depth edge).
#[inline]
fn on_depth_edge(depth: &[u16], w: usize, h: usize, u: usize, v: usize, d: u16, rel: f64) -> bool {
    let (mut lo, mut hi) = (d, d);
    for y in v.saturating_sub(1)..=(v + 1).min(h - 1) {
        let row = &depth[y * w..(y + 1) * w];
        for &n in &row[u.saturating_sub(1)..=(u + 1).min(w - 1)] {
            if n != 0 {
                lo = lo.min(n);
                hi = hi.max(n);
            }
        }
    }
    f64::from(hi - lo) > rel * f64::from(d)
}

/// The mask byte a likelihood threshold means (byte b is b / 255): a pixel is fused when its
/// byte is above it. The recorder uses the same byte for the masks it logs.
pub fn threshold_byte(likelihood_threshold: f32) -> u8 {
    (likelihood_threshold.clamp(0.0, 1.0) * 255.0).floor() as u8
}

/// World points (with their likelihood) of one mask of `mask_w × mask_h` bytes, at the
/// keyframe's own pose. Returns nothing when the mask is larger than the frame or its length
/// is wrong.
pub fn backproject(
    kf: &KeyframeGeometry,
    mask: &[u8],
    mask_w: u32,
    mask_h: u32,
    cfg: &BackprojectConfig,
    out: &mut Vec<([f64; 3], f32)>,
) {
    backproject_at(kf, &kf.world_from_camera, mask, mask_w, mask_h, cfg, out);
}

/// [`backproject`] with the camera at `world_from_camera` instead of the keyframe's own pose:
/// an unregistered run's keyframe placed in the baseline's frame by its alignment, without
/// copying its pixels.
pub fn backproject_at(
    kf: &KeyframeGeometry,
    world_from_camera: &WorldFromCamera,
    mask: &[u8],
    mask_w: u32,
    mask_h: u32,
    cfg: &BackprojectConfig,
    out: &mut Vec<([f64; 3], f32)>,
) {
    let (w, h) = (kf.camera.width_px as usize, kf.camera.height_px as usize);
    let (mw, mh) = (mask_w as usize, mask_h as usize);
    if mw == 0 || mh == 0 || mw > w || mh > h || mask.len() != mw * mh || kf.depth.len() != w * h {
        return;
    }
    let threshold = threshold_byte(cfg.likelihood_threshold);
    // glam's affine transform sums `((c0·x + c1·y) + c2·z) + t` per component: the same
    // operations in the same order as the row-by-row formula (the tests check bit equality).
    let r = world_from_camera.rotation_rows();
    let world_from_cam = DAffine3::from_mat3_translation(
        DMat3::from_cols_array_2d(&r).transpose(),
        DVec3::from_array(world_from_camera.translation_m()),
    );
    let Intrinsics { fx_px, fy_px, cx_px, cy_px } = kf.camera.intrinsics;
    // Per mask column: the frame column under its centre and its normalised x (the same
    // division as per pixel, done once per column).
    let cols: Vec<(usize, f64)> = (0..mw)
        .map(|mu| {
            let u = (2 * mu + 1) * w / (2 * mw);
            (u, (u as f64 - cx_px) / fx_px)
        })
        .collect();
    // Masks are mostly empty: whole blocks at or below the threshold are skipped at once.
    const BLOCK: usize = 32;
    let depth = kf.depth.as_raw();
    // Calls `f(mu, mv, u, v, d, z, l)` for every mask pixel above the threshold with a valid
    // depth that is not on a depth edge.
    let candidates = |f: &mut dyn FnMut(usize, usize, usize, usize, u16, f64, u8)| {
        for mv in 0..mh {
            let v = (2 * mv + 1) * h / (2 * mh);
            let row = &mask[mv * mw..(mv + 1) * mw];
            let depth_row = &depth[v * w..(v + 1) * w];
            for (b, block) in row.chunks(BLOCK).enumerate() {
                if block.iter().fold(0u8, |m, &x| m.max(x)) <= threshold {
                    continue;
                }
                for (k, &l) in block.iter().enumerate() {
                    if l <= threshold {
                        continue;
                    }
                    let mu = b * BLOCK + k;
                    let Some(&(u, _)) = cols.get(mu) else { continue };
                    let d = depth_row[u];
                    let Some(z) = cfg.valid(d, kf.depth_m_per_unit) else { continue };
                    if cfg.depth_edge_rel > 0.0 && on_depth_edge(depth, w, h, u, v, d, cfg.depth_edge_rel) {
                        continue;
                    }
                    f(mu, mv, u, v, d, z, l);
                }
            }
        }
    };
    // The local foreground: per block of mask pixels, the nearest candidate depth, then the
    // minimum over each block and its 8 neighbours.
    let fb = cfg.foreground_block_px as usize;
    let (bw, bh) = if fb > 0 { (mw.div_ceil(fb), mh.div_ceil(fb)) } else { (0, 0) };
    let mut near = Vec::new();
    if fb > 0 {
        let mut block_min = vec![u16::MAX; bw * bh];
        candidates(&mut |mu, mv, _, _, d, _, _| {
            let i = (mv / fb) * bw + mu / fb;
            block_min[i] = block_min[i].min(d);
        });
        near = vec![u16::MAX; bw * bh];
        for by in 0..bh {
            for bx in 0..bw {
                let mut m = u16::MAX;
                for y in by.saturating_sub(1)..=(by + 1).min(bh - 1) {
                    for x in bx.saturating_sub(1)..=(bx + 1).min(bw - 1) {
                        m = m.min(block_min[y * bw + x]);
                    }
                }
                near[by * bw + bx] = m;
            }
        }
    }
    let behind = 1.0 + cfg.behind_foreground_rel;
    candidates(&mut |mu, mv, u, v, d, z, l| {
        if fb > 0 && f64::from(d) > behind * f64::from(near[(mv / fb) * bw + mu / fb]) {
            return;
        }
        let (xn, yn) = (cols[mu].1, (v as f64 - cy_px) / fy_px);
        debug_assert_eq!(cols[mu].0, u);
        let p = world_from_cam.transform_point3(DVec3::new(xn * z, yn * z, z));
        out.push((p.to_array(), f32::from(l) / 255.0));
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::geometry::PinholeCamera;

    fn kf(depth_mm: u16) -> KeyframeGeometry {
        KeyframeGeometry {
            keyframe_index: 0,
            camera: PinholeCamera {
                intrinsics: Intrinsics { fx_px: 50.0, fy_px: 50.0, cx_px: 31.5, cy_px: 23.5 },
                width_px: 64,
                height_px: 48,
            },
            // Camera at (1, 2, 1) looking along world +x: optical z → world x, x → -y, y → -z.
            world_from_camera: WorldFromCamera::from_parts([1.0, 2.0, 1.0], [-0.5, 0.5, -0.5, 0.5]),
            depth_m_per_unit: 0.001,
            depth: crate::images::DepthImage::from_pixel(64, 48, image::Luma([depth_mm])),
            color: crate::images::empty(),
            encoded: Default::default(),
        }
    }

    /// The per-pixel definition: what `backproject` must reproduce bit for bit. The two edge
    /// rules are written out by brute force: the 3×3 span per pixel, the foreground as the
    /// nearest candidate of the 3×3 blocks around.
    fn reference(
        kf: &KeyframeGeometry,
        mask: &[u8],
        mw: u32,
        mh: u32,
        cfg: &BackprojectConfig,
    ) -> Vec<([f64; 3], f32)> {
        let (w, h, mw, mh) =
            (kf.camera.width_px as usize, kf.camera.height_px as usize, mw as usize, mh as usize);
        let threshold = (cfg.likelihood_threshold.clamp(0.0, 1.0) * 255.0).floor() as u8;
        let r = kf.world_from_camera.rotation_rows();
        let t = kf.world_from_camera.translation_m();
        let Intrinsics { fx_px, fy_px, cx_px, cy_px } = kf.camera.intrinsics;
        let depth = |u: i64, v: i64| {
            if u < 0 || v < 0 || u >= w as i64 || v >= h as i64 {
                0
            } else {
                kf.depth.as_raw()[v as usize * w + u as usize]
            }
        };
        // (mu, mv, u, v, d, likelihood byte) of every candidate.
        let mut cand = Vec::new();
        for mv in 0..mh {
            for mu in 0..mw {
                let b = mask[mv * mw + mu];
                let (u, v) = ((2 * mu + 1) * w / (2 * mw), (2 * mv + 1) * h / (2 * mh));
                let d = kf.depth.as_raw()[v * w + u];
                if b <= threshold || d == 0 {
                    continue;
                }
                let z = f64::from(d) * kf.depth_m_per_unit;
                if z < cfg.min_depth_m || z > cfg.max_depth_m {
                    continue;
                }
                if cfg.depth_edge_rel > 0.0 {
                    let around: Vec<u16> = (-1..=1)
                        .flat_map(|dy| (-1..=1).map(move |dx| (dx, dy)))
                        .map(|(dx, dy)| depth(u as i64 + dx, v as i64 + dy))
                        .filter(|&n| n != 0)
                        .collect();
                    let span = around.iter().max().unwrap() - around.iter().min().unwrap();
                    if f64::from(span) > cfg.depth_edge_rel * f64::from(d) {
                        continue;
                    }
                }
                cand.push((mu, mv, u, v, d, b));
            }
        }
        let fb = cfg.foreground_block_px as usize;
        let mut out = Vec::new();
        for &(mu, mv, u, v, d, b) in &cand {
            if let (Some(bx), Some(by)) = (mu.checked_div(fb), mv.checked_div(fb)) {
                let near = cand
                    .iter()
                    .filter(|c| (c.0 / fb).abs_diff(bx) <= 1 && (c.1 / fb).abs_diff(by) <= 1)
                    .map(|c| c.4)
                    .min()
                    .unwrap();
                if f64::from(d) > (1.0 + cfg.behind_foreground_rel) * f64::from(near) {
                    continue;
                }
            }
            let z = f64::from(d) * kf.depth_m_per_unit;
            let x = (u as f64 - cx_px) / fx_px * z;
            let y = (v as f64 - cy_px) / fy_px * z;
            out.push((
                [
                    r[0][0] * x + r[0][1] * y + r[0][2] * z + t[0],
                    r[1][0] * x + r[1][1] * y + r[1][2] * z + t[1],
                    r[2][0] * x + r[2][1] * y + r[2][2] * z + t[2],
                ],
                f32::from(b) / 255.0,
            ));
        }
        out
    }

    /// An unregistered run's keyframe is fused at its aligned pose without a copy: the same
    /// points, bit for bit, as a copy of the keyframe moved to that pose.
    #[test]
    fn another_pose_equals_a_moved_copy() {
        let k = kf(1500);
        let pose = WorldFromCamera::from_parts_normalized([4.0, -1.0, 0.5], [0.2, 0.1, -0.4, 0.8]);
        let mask = vec![200u8; 32 * 24];
        let cfg = BackprojectConfig::default();
        let (mut at, mut moved) = (Vec::new(), Vec::new());
        backproject_at(&k, &pose, &mask, 32, 24, &cfg, &mut at);
        let copy = KeyframeGeometry { world_from_camera: pose, ..k.clone() };
        backproject(&copy, &mask, 32, 24, &cfg, &mut moved);
        assert_eq!(at.len(), 32 * 24);
        assert_eq!(at, moved);
        let mut own = Vec::new();
        backproject(&k, &mask, 32, 24, &cfg, &mut own);
        assert_ne!(own, at, "the pose must matter");
    }

    #[test]
    fn equals_the_per_pixel_definition() {
        let mut s = 99u64;
        let mut next = move || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            s >> 33
        };
        let mut k = kf(0);
        k.world_from_camera = WorldFromCamera::from_parts_normalized(
            k.world_from_camera.translation_m(),
            [0.1, -0.3, 0.2, 0.9],
        );
        // Random depth (every pixel an edge), and steps between a few planes with holes and
        // noise (edges, foregrounds and backgrounds).
        let random = crate::images::DepthImage::from_fn(64, 48, |_, _| {
            image::Luma([if next() % 7 == 0 { 0 } else { (next() % 6000) as u16 }])
        });
        let planes = crate::images::DepthImage::from_fn(64, 48, |x, y| {
            let base = [900u16, 1500, 2600, 4200][((x / 11 + y / 9) % 4) as usize];
            image::Luma([if next() % 23 == 0 { 0 } else { base + (next() % 30) as u16 }])
        });
        let off =
            BackprojectConfig { depth_edge_rel: 0.0, foreground_block_px: 0, ..BackprojectConfig::default() };
        let edge_only = BackprojectConfig { foreground_block_px: 0, ..BackprojectConfig::default() };
        let coarse = BackprojectConfig { foreground_block_px: 3, ..BackprojectConfig::default() };
        let mut kept = [0usize; 4];
        for depth in [random, planes] {
            k.depth = depth;
            for (c, cfg) in [off, edge_only, BackprojectConfig::default(), coarse].iter().enumerate() {
                for (mw, mh) in [(64u32, 48u32), (32, 24), (21, 13)] {
                    // Sparse masks with blobs, and a dense one.
                    for density in [3u64, 50, 100] {
                        let mask: Vec<u8> = (0..mw * mh)
                            .map(|_| if next() % 100 < density { (next() % 256) as u8 } else { 0 })
                            .collect();
                        let mut out = Vec::new();
                        backproject(&k, &mask, mw, mh, cfg, &mut out);
                        let want = reference(&k, &mask, mw, mh, cfg);
                        assert_eq!(out.len(), want.len(), "{mw}×{mh} density {density} {cfg:?}");
                        for (a, b) in out.iter().zip(&want) {
                            assert_eq!(a.0.map(f64::to_bits), b.0.map(f64::to_bits));
                            assert_eq!(a.1.to_bits(), b.1.to_bits());
                        }
                        kept[c] += out.len();
                    }
                }
            }
        }
        // Each rule removes some pixels and keeps others: the comparison is not vacuous.
        assert!(kept[0] > kept[1] && kept[1] > kept[2] && kept[2] > 0, "{kept:?}");
    }

    /// A box 1.5 m away in front of a wall at 3 m; its mask spills 3 pixels onto the wall, and
    /// the sensor put a flying pixel halfway between the two on the box's edge.
    #[test]
    fn a_mask_spilled_onto_the_wall_behind_and_a_flying_pixel_are_not_fused() {
        let mut k = kf(3000);
        for y in 14..34 {
            for x in 20..44 {
                k.depth.put_pixel(x, y, image::Luma([1500]));
            }
        }
        k.depth.put_pixel(44, 24, image::Luma([2250]));
        let inside = |x: u32, y: u32| (20..44).contains(&x) && (14..34).contains(&y);
        let mask: Vec<u8> = (0..48u32)
            .flat_map(|y| (0..64u32).map(move |x| (x, y)))
            .map(|(x, y)| if (17..47).contains(&x) && (11..37).contains(&y) { 255 } else { 0 })
            .collect();
        let mut out = Vec::new();
        backproject(&k, &mask, 64, 48, &BackprojectConfig::default(), &mut out);
        // Camera optical z is world +x from x = 1: the box's points are at x = 2.5.
        assert!(out.iter().all(|(p, _)| (p[0] - 2.5).abs() < 1e-9), "only the box is fused");
        // The box's interior, less a pixel along its outline (the depth edge).
        let interior = (0..48).flat_map(|y| (0..64).map(move |x| (x, y))).filter(|&(x, y)| {
            inside(x, y) && inside(x + 1, y) && inside(x - 1, y) && inside(x, y + 1) && inside(x, y - 1)
        });
        assert_eq!(out.len(), interior.count());
        // With both rules off the spill and the flying pixel are fused as before.
        let off =
            BackprojectConfig { depth_edge_rel: 0.0, foreground_block_px: 0, ..BackprojectConfig::default() };
        out.clear();
        backproject(&k, &mask, 64, 48, &off, &mut out);
        assert_eq!(out.len(), 30 * 26);
    }

    #[test]
    fn centre_pixel_lands_on_the_optical_axis() {
        let k = kf(2000);
        let mut mask = vec![0u8; 64 * 48];
        mask[23 * 64 + 31] = 200;
        let mut out = Vec::new();
        backproject(&k, &mask, 64, 48, &BackprojectConfig::default(), &mut out);
        assert_eq!(out.len(), 1);
        let (p, l) = out[0];
        assert!((p[0] - 3.0).abs() < 1e-9, "{p:?}");
        assert!((p[1] - 2.02).abs() < 1e-9, "{p:?}");
        assert!((p[2] - 1.02).abs() < 1e-9, "{p:?}");
        assert!((l - 200.0 / 255.0).abs() < 1e-6);
    }

    #[test]
    fn threshold_depth_range_and_reduced_masks() {
        let cfg = BackprojectConfig::default();
        let mut out = Vec::new();
        // 127 is below 0.5, 128 above.
        let mask = vec![127u8; 32 * 24];
        backproject(&kf(2000), &mask, 32, 24, &cfg, &mut out);
        assert!(out.is_empty());
        let mask = vec![128u8; 32 * 24];
        backproject(&kf(2000), &mask, 32, 24, &cfg, &mut out);
        assert_eq!(out.len(), 32 * 24);
        out.clear();
        backproject(&kf(0), &mask, 32, 24, &cfg, &mut out);
        backproject(&kf(9000), &mask, 32, 24, &cfg, &mut out);
        assert!(out.is_empty(), "no depth and beyond range give nothing");
        // Wrong sizes give nothing rather than a panic.
        backproject(&kf(2000), &mask, 33, 24, &cfg, &mut out);
        backproject(&kf(2000), &mask, 128, 96, &cfg, &mut out);
        assert!(out.is_empty());
    }
}
