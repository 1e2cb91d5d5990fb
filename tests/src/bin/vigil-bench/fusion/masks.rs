//! A simulated open-vocabulary detector for the `fusion` benchmark: per keyframe and query, a
//! full-resolution u8 likelihood mask with the failure modes real masks have, so the voxel
//! maps hold what they would hold in the field:
//! - each object of the query is missed in 8 % of keyframes and only partly covered in 25 %
//!   (a side of its image rectangle cut off, 15–50 %);
//! - likelihood per detection 0.62–0.95, with per-pixel jitter (±0.06);
//! - the mask bleeds 3 px past the object's silhouette at 0.52–0.62, so some points land on
//!   whatever is behind the object's edge (the main source of noise voxels);
//! - false-positive blobs (discs of 6–22 px radius, 0.52–0.75) at random places, none, one or
//!   two per query and keyframe.
//!
//! Everything derives from seeded hashes of (object, keyframe, pixel), so it is deterministic.

use super::scene::{HEIGHT_PX, Render, Scene, WIDTH_PX, hash3, unit};

/// Silhouette bleed, pixels.
const BLEED_PX: usize = 3;

/// How one object is detected in one keyframe.
#[derive(Debug, Clone, Copy)]
struct Detection {
    /// Likelihood of its pixels, before jitter.
    likelihood: f64,
    /// Pixels kept: `u < limit` (side 0), `u ≥ limit` (1), `v < limit` (2), `v ≥ limit` (3).
    cut: Option<(u8, usize)>,
}

/// Reusable buffers.
#[derive(Debug, Default)]
pub struct Detector {
    boxes_px: Vec<[usize; 4]>,
    detections: Vec<Option<Detection>>,
    support: Vec<u8>,
    tmp: Vec<u8>,
}

fn byte(l: f64) -> u8 {
    (l.clamp(0.0, 1.0) * 255.0).round() as u8
}

impl Detector {
    /// Writes the masks of every query (in query order, each `WIDTH_PX × HEIGHT_PX`) into `out`.
    pub fn detect(
        &mut self,
        scene: &Scene,
        render: &Render,
        keyframe: u32,
        queries: usize,
        out: &mut Vec<u8>,
    ) {
        let (w, h) = (WIDTH_PX as usize, HEIGHT_PX as usize);
        let n = w * h;
        out.clear();
        out.resize(queries * n, 0);
        // Image rectangle of every visible object.
        let objects = scene.boxes.len() + 1;
        self.boxes_px.clear();
        self.boxes_px.resize(objects, [usize::MAX, usize::MAX, 0, 0]);
        for (i, &o) in render.object.iter().enumerate() {
            if o != 0 {
                let (u, v) = (i % w, i / w);
                let b = &mut self.boxes_px[o as usize];
                b[0] = b[0].min(u);
                b[1] = b[1].min(v);
                b[2] = b[2].max(u + 1);
                b[3] = b[3].max(v + 1);
            }
        }
        let kf = u64::from(keyframe);
        self.detections.clear();
        self.detections.extend(self.boxes_px.iter().enumerate().map(|(o, b)| {
            if o == 0 || b[0] == usize::MAX {
                return None;
            }
            let hs = hash3(0xDE7, o as u64, kf);
            let roll = hs % 100;
            if roll < 8 {
                return None;
            }
            let likelihood = 0.62 + 0.33 * unit(hash3(hs, 1, 0));
            let cut = (roll < 33).then(|| {
                let side = (hash3(hs, 2, 0) % 4) as u8;
                let drop = 0.15 + 0.35 * unit(hash3(hs, 3, 0));
                let (lo, hi) = if side < 2 { (b[0], b[2]) } else { (b[1], b[3]) };
                let span = (hi - lo) as f64;
                let limit = if side.is_multiple_of(2) {
                    lo + (span * (1.0 - drop)).round() as usize
                } else {
                    lo + (span * drop).round() as usize
                };
                (side, limit)
            });
            Some(Detection { likelihood, cut })
        }));
        for q in 0..queries {
            let m = &mut out[q * n..(q + 1) * n];
            let qs = q as u64;
            for (i, &o) in render.object.iter().enumerate() {
                if o == 0 || scene.boxes[o as usize - 1].query != Some(q) {
                    continue;
                }
                let Some(d) = self.detections[o as usize] else { continue };
                let (u, v) = (i % w, i / w);
                let kept = match d.cut {
                    None => true,
                    Some((0, l)) => u < l,
                    Some((1, l)) => u >= l,
                    Some((2, l)) => v < l,
                    Some((_, l)) => v >= l,
                };
                if kept {
                    let jitter = 0.12 * (unit(hash3(kf, i as u64, qs)) - 0.5);
                    m[i] = byte(d.likelihood + jitter);
                }
            }
            // Bleed: pixels within BLEED_PX (square) of a detected pixel.
            self.support.clear();
            self.support.extend(m.iter().map(|&b| u8::from(b != 0)));
            dilate(&mut self.support, &mut self.tmp, w, h, BLEED_PX);
            for (i, (px, &s)) in m.iter_mut().zip(&self.support).enumerate() {
                if *px == 0 && s != 0 {
                    *px = byte(0.52 + 0.10 * unit(hash3(kf, i as u64, qs ^ 0xB1)));
                }
            }
            // False positives.
            let hb = hash3(0xB10B, qs, kf);
            let blobs = match hb % 20 {
                0..10 => 0,
                10..17 => 1,
                _ => 2,
            };
            for k in 0..blobs {
                let hk = hash3(hb, k, 0);
                let cu = unit(hash3(hk, 1, 0)) * w as f64;
                let cv = unit(hash3(hk, 2, 0)) * h as f64;
                let r = 6.0 + 16.0 * unit(hash3(hk, 3, 0));
                let l = byte(0.52 + 0.23 * unit(hash3(hk, 4, 0)));
                let (v0, v1) = ((cv - r).max(0.0) as usize, ((cv + r).ceil() as usize).min(h));
                let (u0, u1) = ((cu - r).max(0.0) as usize, ((cu + r).ceil() as usize).min(w));
                for v in v0..v1 {
                    for u in u0..u1 {
                        let (du, dv) = (u as f64 - cu, v as f64 - cv);
                        if du * du + dv * dv <= r * r && m[v * w + u] == 0 {
                            m[v * w + u] = l;
                        }
                    }
                }
            }
        }
    }
}

/// In-place square dilation of a 0/1 image by `r` pixels (separable running window).
fn dilate(img: &mut [u8], tmp: &mut Vec<u8>, w: usize, h: usize, r: usize) {
    tmp.clear();
    tmp.resize(w * h, 0);
    for v in 0..h {
        let row = &img[v * w..(v + 1) * w];
        let mut count: usize = row[..r.min(w)].iter().map(|&b| usize::from(b)).sum();
        for u in 0..w {
            if u + r < w {
                count += usize::from(row[u + r]);
            }
            if u > r {
                count -= usize::from(row[u - r - 1]);
            }
            tmp[v * w + u] = u8::from(count > 0);
        }
    }
    for u in 0..w {
        let mut count: usize = (0..r.min(h)).map(|v| usize::from(tmp[v * w + u])).sum();
        for v in 0..h {
            if v + r < h {
                count += usize::from(tmp[(v + r) * w + u]);
            }
            if v > r {
                count -= usize::from(tmp[(v - r - 1) * w + u]);
            }
            img[v * w + u] = u8::from(count > 0);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dilation_is_a_square_of_radius_r() {
        let (w, h) = (9, 7);
        let mut img = vec![0u8; w * h];
        img[3 * w + 4] = 1;
        let mut tmp = Vec::new();
        dilate(&mut img, &mut tmp, w, h, 2);
        for v in 0..h {
            for u in 0..w {
                let inside = u.abs_diff(4) <= 2 && v.abs_diff(3) <= 2;
                assert_eq!(img[v * w + u] == 1, inside, "({u}, {v})");
            }
        }
        // At the border too.
        let mut img = vec![0u8; w * h];
        img[0] = 1;
        dilate(&mut img, &mut tmp, w, h, 1);
        assert_eq!(img.iter().filter(|&&b| b == 1).count(), 4);
    }
}
