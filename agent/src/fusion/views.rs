//! Views of a cluster: the keyframes that observed it and its 2D box in each — the cluster's
//! box projected, clipped to the image, and checked for occlusion against that keyframe's
//! depth. These feed the change filter (which keyframe pairs to show the VLM, where to draw
//! the box).
//!
//! The store keeps, per keyframe of the run, its camera model and pose and a *decimated*
//! depth image (every `decimation`-th pixel, minimum over the block so thin foreground
//! objects still occlude). Bound: `max_keyframes`; at the bound the oldest keyframe is
//! forgotten (counted) — its views are then no longer offered.

use std::collections::{BTreeMap, VecDeque};

use ipc_types::geometry::{PosedCamera, WorldFromCamera};

use super::backproject::KeyframeGeometry;
use super::voxel::ClusterSummary;

/// One keyframe as the view search needs it.
#[derive(Debug, Clone)]
pub struct StoredKeyframe {
    /// Keyframe index in the run.
    pub index: u32,
    /// The keyframe's camera (full resolution) at its pose.
    pub camera: PosedCamera,
    /// Decimation factor of `depth_m`.
    pub decimation: u32,
    /// Block-minimum depth in metres (0 = none), `ceil(w/d) × ceil(h/d)`.
    pub depth_m: Vec<f32>,
}

impl StoredKeyframe {
    /// Builds the stored form of a keyframe whose camera is at `world_from_camera` (its own
    /// pose, or where the run's alignment puts it in the baseline's frame).
    pub fn from_geometry(g: &KeyframeGeometry, world_from_camera: &WorldFromCamera, decimation: u32) -> Self {
        let d = decimation.max(1) as usize;
        let (w, h) = (g.camera.width_px as usize, g.camera.height_px as usize);
        let (dw, dh) = (w.div_ceil(d), h.div_ceil(d));
        // Block minimum of the raw units (0 = none), converted once per cell (the conversion
        // is monotonic, so this equals the minimum of the converted depths). Shifting by one
        // (wrapping) turns "none" into the largest value, so a plain minimum skips it.
        let mut min_shifted = vec![u16::MAX; dw * dh];
        for (v, row) in g.depth.chunks(w.max(1)).take(h).enumerate() {
            let cells = &mut min_shifted[(v / d) * dw..(v / d + 1) * dw];
            for (cell, block) in cells.iter_mut().zip(row.chunks(d)) {
                *cell = block.iter().fold(*cell, |m, &raw| m.min(raw.wrapping_sub(1)));
            }
        }
        let depth_m: Vec<f32> = min_shifted
            .iter()
            .map(|&m| match m.wrapping_add(1) {
                0 => 0.0,
                raw => (f64::from(raw) * g.depth_m_per_unit) as f32,
            })
            .collect();
        Self {
            index: g.keyframe_index,
            camera: PosedCamera::new(g.camera, *world_from_camera),
            decimation: decimation.max(1),
            depth_m,
        }
    }

    fn stored_depth(&self, u: f64, v: f64) -> Option<f32> {
        let (w, h) = (self.camera.camera().width_px, self.camera.camera().height_px);
        if u < 0.0 || v < 0.0 || u >= f64::from(w) || v >= f64::from(h) {
            return None;
        }
        let d = self.decimation as usize;
        let dw = (w as usize).div_ceil(d);
        let z = *self.depth_m.get((v as usize / d) * dw + u as usize / d)?;
        (z > 0.0).then_some(z)
    }
}

/// A cluster seen from one keyframe.
#[derive(Debug, Clone, PartialEq)]
pub struct View {
    /// Keyframe index.
    pub keyframe_index: u32,
    /// Box in pixels: `u0, v0, u1, v1` (clipped, full resolution).
    pub box_px: [u32; 4],
    /// Distance from the camera to the cluster centroid, metres.
    pub range_m: f64,
    /// Share of the box's sample points not hidden behind nearer surfaces, 0..=1.
    pub visible_fraction: f32,
}

/// Bounded store of the run's keyframes.
#[derive(Debug)]
pub struct KeyframeStore {
    max_keyframes: usize,
    decimation: u32,
    order: VecDeque<u32>,
    keyframes: BTreeMap<u32, StoredKeyframe>,
    /// Keyframes forgotten at the bound.
    pub evicted: u64,
}

impl KeyframeStore {
    /// A store of at most `max_keyframes`, depth decimated by `decimation`.
    pub fn new(max_keyframes: usize, decimation: u32) -> Self {
        Self {
            max_keyframes: max_keyframes.max(1),
            decimation: decimation.max(1),
            order: VecDeque::new(),
            keyframes: BTreeMap::new(),
            evicted: 0,
        }
    }

    /// Keyframes held.
    pub fn len(&self) -> usize {
        self.keyframes.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.keyframes.is_empty()
    }

    /// The bound.
    pub fn capacity(&self) -> usize {
        self.max_keyframes
    }

    /// Adds a keyframe with its camera at `world_from_camera` (the oldest is forgotten at the
    /// bound).
    pub fn add(&mut self, g: &KeyframeGeometry, world_from_camera: &WorldFromCamera) {
        if self.keyframes.len() >= self.max_keyframes
            && let Some(old) = self.order.pop_front()
        {
            self.keyframes.remove(&old);
            self.evicted += 1;
        }
        self.order.push_back(g.keyframe_index);
        self.keyframes
            .insert(g.keyframe_index, StoredKeyframe::from_geometry(g, world_from_camera, self.decimation));
    }

    /// Forgets everything (new run).
    pub fn clear(&mut self) {
        self.order.clear();
        self.keyframes.clear();
    }

    /// The views of a cluster from the keyframes that observed it: box corners projected in
    /// front of the camera, clipped; visibility from a 5×5 grid of samples of the box's
    /// front face compared with the stored depth (`occlusion_margin_m` of slack).
    pub fn views(&self, cluster: &ClusterSummary, occlusion_margin_m: f64, min_visible: f32) -> Vec<View> {
        let mut out = Vec::new();
        for &k in &cluster.keyframes {
            let Some(kf) = self.keyframes.get(&k) else { continue };
            let c = kf.camera.to_camera(&cluster.centroid_m);
            if c[2] <= 0.05 {
                continue;
            }
            let corners: Vec<[f64; 3]> = (0..8)
                .map(|i| {
                    let pick =
                        |bit: usize, a: usize| if i & bit == 0 { cluster.min_m[a] } else { cluster.max_m[a] };
                    kf.camera.to_camera(&[pick(1, 0), pick(2, 1), pick(4, 2)])
                })
                .collect();
            if corners.iter().any(|p| p[2] <= 0.05) {
                continue; // The box straddles the camera plane: no usable view.
            }
            let px: Vec<[f64; 2]> = corners.iter().map(|p| kf.camera.project(p)).collect();
            let (w, h) = (f64::from(kf.camera.camera().width_px), f64::from(kf.camera.camera().height_px));
            let u0 = px.iter().map(|p| p[0]).fold(f64::INFINITY, f64::min).max(0.0);
            let v0 = px.iter().map(|p| p[1]).fold(f64::INFINITY, f64::min).max(0.0);
            let u1 = px.iter().map(|p| p[0]).fold(f64::NEG_INFINITY, f64::max).min(w - 1.0);
            let v1 = px.iter().map(|p| p[1]).fold(f64::NEG_INFINITY, f64::max).min(h - 1.0);
            if u1 <= u0 || v1 <= v0 {
                continue; // Entirely outside the image.
            }
            // Visibility: the nearest box depth along each sample ray must not lie behind a
            // stored surface by more than the margin.
            let near = corners.iter().map(|p| p[2]).fold(f64::INFINITY, f64::min);
            let (mut seen, mut samples) = (0u32, 0u32);
            for i in 0..5 {
                for j in 0..5 {
                    let u = u0 + (u1 - u0) * (f64::from(i) + 0.5) / 5.0;
                    let v = v0 + (v1 - v0) * (f64::from(j) + 0.5) / 5.0;
                    let Some(z) = kf.stored_depth(u, v) else { continue };
                    samples += 1;
                    if f64::from(z) + occlusion_margin_m >= near {
                        seen += 1;
                    }
                }
            }
            let visible_fraction = if samples == 0 { 0.0 } else { seen as f32 / samples as f32 };
            if visible_fraction < min_visible {
                continue;
            }
            out.push(View {
                keyframe_index: k,
                box_px: [u0 as u32, v0 as u32, u1 as u32, v1 as u32],
                range_m: (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt(),
                visible_fraction,
            });
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::geometry::PinholeCamera;

    fn kf(index: u32, depth_mm: u16) -> KeyframeGeometry {
        KeyframeGeometry::flat_wall(index, depth_mm)
    }

    #[test]
    fn decimation_is_the_block_minimum_of_valid_depths() {
        let (w, h, d) = (61usize, 37usize, 8u32);
        let mut s = 12345u64;
        let depth: Vec<u16> = (0..w * h)
            .map(|_| {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                match (s >> 33) % 5 {
                    0 => 0,
                    1 => u16::MAX,
                    _ => (s >> 40) as u16,
                }
            })
            .collect();
        let base = kf(0, 0);
        let camera = PinholeCamera { width_px: w as u32, height_px: h as u32, ..base.camera };
        let depth = crate::images::DepthImage::from_raw(w as u32, h as u32, depth).unwrap();
        let g = KeyframeGeometry { camera, depth, ..base };
        let stored = StoredKeyframe::from_geometry(&g, &g.world_from_camera, d);
        let (dw, dh) = (w.div_ceil(8), h.div_ceil(8));
        assert_eq!(stored.depth_m.len(), dw * dh);
        for cv in 0..dh {
            for cu in 0..dw {
                // Reference: the per-pixel minimum of the converted depths, 0 = none.
                let mut want = 0f32;
                for v in cv * 8..(cv * 8 + 8).min(h) {
                    for u in cu * 8..(cu * 8 + 8).min(w) {
                        let raw = g.depth.as_raw()[v * w + u];
                        let z = (f64::from(raw) * g.depth_m_per_unit) as f32;
                        if raw != 0 && (want == 0.0 || z < want) {
                            want = z;
                        }
                    }
                }
                assert_eq!(stored.depth_m[cv * dw + cu].to_bits(), want.to_bits(), "cell ({cu}, {cv})");
            }
        }
        // Every depth missing: nothing stored.
        let empty = KeyframeGeometry { depth: crate::images::DepthImage::new(w as u32, h as u32), ..g };
        assert!(
            StoredKeyframe::from_geometry(&empty, &empty.world_from_camera, d)
                .depth_m
                .iter()
                .all(|&z| z == 0.0)
        );
    }

    fn cluster(keyframes: Vec<u32>) -> ClusterSummary {
        ClusterSummary {
            cluster_id: 1,
            voxels: 20,
            points: 200,
            mean_likelihood: 0.8,
            centroid_m: [0.0, 0.0, 2.0],
            min_m: [-0.1, -0.1, 1.95],
            max_m: [0.1, 0.1, 2.05],
            keyframes,
            last_update: 1,
        }
    }

    #[test]
    fn box_projection_and_occlusion() {
        let mut store = KeyframeStore::new(2, 4);
        let k = kf(0, 2000);
        store.add(&k, &k.world_from_camera); // sees the object's surface
        let k = kf(1, 1000);
        store.add(&k, &k.world_from_camera); // a wall in front of it
        let views = store.views(&cluster(vec![0, 1]), 0.1, 0.5);
        assert_eq!(views.len(), 1, "{views:?}");
        let v = &views[0];
        assert_eq!(v.keyframe_index, 0);
        // ±0.1 m at ~1.95 m with f = 131.25 → about ±6.7 px around the centre.
        assert!(v.box_px[0] >= 71 && v.box_px[0] <= 74 && v.box_px[2] >= 85 && v.box_px[2] <= 88, "{v:?}");
        assert!((v.range_m - 2.0).abs() < 1e-9);
        // Bound: a third keyframe evicts the first.
        let k = kf(2, 2000);
        store.add(&k, &k.world_from_camera);
        assert_eq!(store.evicted, 1);
        assert_eq!(store.views(&cluster(vec![0]), 0.1, 0.5).len(), 0);
        // Behind the camera: no view.
        let mut behind = cluster(vec![2]);
        behind.centroid_m = [0.0, 0.0, -2.0];
        behind.min_m = [-0.1, -0.1, -2.05];
        behind.max_m = [0.1, 0.1, -1.95];
        assert!(store.views(&behind, 0.1, 0.5).is_empty());
    }
}
