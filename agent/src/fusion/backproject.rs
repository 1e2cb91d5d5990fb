//! Back-projection (paper §3.1): pixels whose detection likelihood exceeds the threshold and
//! whose depth is valid become world points, using the keyframe's intrinsics and pose.
//!
//! Masks may be at a reduced resolution: each mask pixel is mapped to the frame pixel under
//! its centre, so a half-resolution mask costs a quarter of the work.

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
}

impl Default for BackprojectConfig {
    fn default() -> Self {
        Self { likelihood_threshold: 0.5, min_depth_m: 0.3, max_depth_m: 5.0 }
    }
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
    for mv in 0..mh {
        let v = (2 * mv + 1) * h / (2 * mh);
        let yn = (v as f64 - cy_px) / fy_px;
        let row = &mask[mv * mw..(mv + 1) * mw];
        let depth_row = &kf.depth.as_raw()[v * w..(v + 1) * w];
        for (b, block) in row.chunks(BLOCK).enumerate() {
            if block.iter().fold(0u8, |m, &x| m.max(x)) <= threshold {
                continue;
            }
            for (k, &l) in block.iter().enumerate() {
                if l <= threshold {
                    continue;
                }
                let Some(&(u, xn)) = cols.get(b * BLOCK + k) else { continue };
                let d = depth_row[u];
                if d == 0 {
                    continue;
                }
                let z = f64::from(d) * kf.depth_m_per_unit;
                if z < cfg.min_depth_m || z > cfg.max_depth_m {
                    continue;
                }
                let p = world_from_cam.transform_point3(DVec3::new(xn * z, yn * z, z));
                out.push((p.to_array(), f32::from(l) / 255.0));
            }
        }
    }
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

    /// The per-pixel definition: what `backproject` must reproduce bit for bit.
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
        let mut out = Vec::new();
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
        k.depth = crate::images::DepthImage::from_fn(64, 48, |_, _| {
            image::Luma([if next() % 7 == 0 { 0 } else { (next() % 6000) as u16 }])
        });
        let cfg = BackprojectConfig::default();
        for (mw, mh) in [(64u32, 48u32), (32, 24), (21, 13)] {
            // Sparse masks with blobs, and a dense one.
            for density in [3u64, 50, 100] {
                let mask: Vec<u8> = (0..mw * mh)
                    .map(|_| if next() % 100 < density { (next() % 256) as u8 } else { 0 })
                    .collect();
                let mut out = Vec::new();
                backproject(&k, &mask, mw, mh, &cfg, &mut out);
                let want = reference(&k, &mask, mw, mh, &cfg);
                assert_eq!(out.len(), want.len(), "{mw}×{mh} density {density}");
                for (a, b) in out.iter().zip(&want) {
                    assert_eq!(a.0.map(f64::to_bits), b.0.map(f64::to_bits));
                    assert_eq!(a.1.to_bits(), b.1.to_bits());
                }
            }
        }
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
