//! Pixel-level drawing of one mask: a planned detection's region with its edge error and
//! bleed, the smooth background field and the noise blobs, plus the chamfer distance transform
//! and bilinear upsampling they rely on. The decisions (what to draw) stay in the parent module.

use std::f64::consts::PI;

use crate::rng::{SplitMix64, hash, mix64, unit_f64};

use super::{MaskGenerator, MaskSize, ObjStat, Plan, T_BACKGROUND, T_BLOBS, normal};

/// Chamfer distance units per pixel step (3-4 chamfer: 3 orthogonal, 4 diagonal).
pub(super) const STEP: u16 = 3;
const DIAG: u16 = 4;
pub(super) const FAR: u16 = u16::MAX / 2;

/// Fraction of the score at a detection's outer boundary pixels (masks are soft at edges).
const EDGE_FACTOR: f64 = 0.9;
/// Most noise blobs per mask, whatever the Poisson draw says.
const MAX_BLOBS: u32 = 64;

pub(super) fn to_u8(v: f64) -> u8 {
    (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8
}

/// Poisson deviate with mean `lambda` (Knuth's method; `lambda` is small here).
fn poisson(rng: &mut SplitMix64, lambda: f64) -> u32 {
    if lambda <= 0.0 {
        return 0;
    }
    let limit = (-lambda).exp();
    let mut k = 0;
    let mut p = rng.next_f64();
    while p > limit && k < MAX_BLOBS {
        k += 1;
        p *= rng.next_f64();
    }
    k
}

/// Two-pass 3-4 chamfer distance transform in place: seeds hold 0, the rest [`FAR`].
pub(super) fn chamfer(d: &mut [u16], w: usize, h: usize) {
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let mut v = d[i];
            if v == 0 {
                continue;
            }
            if x > 0 {
                v = v.min(d[i - 1].saturating_add(STEP));
            }
            if y > 0 {
                v = v.min(d[i - w].saturating_add(STEP));
                if x > 0 {
                    v = v.min(d[i - w - 1].saturating_add(DIAG));
                }
                if x + 1 < w {
                    v = v.min(d[i - w + 1].saturating_add(DIAG));
                }
            }
            d[i] = v;
        }
    }
    for y in (0..h).rev() {
        for x in (0..w).rev() {
            let i = y * w + x;
            let mut v = d[i];
            if v == 0 {
                continue;
            }
            if x + 1 < w {
                v = v.min(d[i + 1].saturating_add(STEP));
            }
            if y + 1 < h {
                v = v.min(d[i + w].saturating_add(STEP));
                if x + 1 < w {
                    v = v.min(d[i + w + 1].saturating_add(DIAG));
                }
                if x > 0 {
                    v = v.min(d[i + w - 1].saturating_add(DIAG));
                }
            }
            d[i] = v;
        }
    }
}

impl MaskGenerator {
    /// Writes one detection into `mask` (by maximum), touching only the object's box plus
    /// the bleed margin.
    pub(super) fn paint(&mut self, mask: &mut [u8], id: u16, s: ObjStat, plan: &Plan, pixel_seed: u64) {
        let mw = self.mask.width_px as usize;
        let mh = self.mask.height_px as usize;
        let (bx0, by0) = (s.x0 as usize, s.y0 as usize);
        let (bw, bh) = ((s.x1 - s.x0 + 1) as f64, (s.y1 - s.y0 + 1) as f64);
        let (rx0, ry0, rx1, ry1) = match plan.rect {
            Some([a, b, c, d]) => {
                let x0 = bx0 + (a * bw).floor() as usize;
                let y0 = by0 + (b * bh).floor() as usize;
                let x1 = (bx0 + ((c * bw).ceil() as usize).max(1) - 1).max(x0).min(s.x1 as usize);
                let y1 = (by0 + ((d * bh).ceil() as usize).max(1) - 1).max(y0).min(s.y1 as usize);
                (x0.min(s.x1 as usize), y0.min(s.y1 as usize), x1, y1)
            }
            None => (bx0, by0, s.x1 as usize, s.y1 as usize),
        };
        // One pixel beyond growth and bleed so that the region's boundary is always inside the
        // patch.
        let margin = usize::from(plan.bleed) + usize::from(plan.grow.div_ceil(STEP)) + 1;
        let (px0, py0) = (rx0.saturating_sub(margin), ry0.saturating_sub(margin));
        let (px1, py1) = ((rx1 + margin).min(mw - 1), (ry1 + margin).min(mh - 1));
        let (pw, ph) = (px1 - px0 + 1, py1 - py0 + 1);
        self.patch_in.clear();
        self.patch_in.resize(pw * ph, 0);
        self.patch_out.clear();
        self.patch_out.resize(pw * ph, FAR);
        let mut any = false;
        // The region lies inside the kept rectangle: only its pixels can belong to it.
        for y in ry0..=ry1 {
            let row = &self.mask_ids[y * mw + rx0..=y * mw + rx1];
            let first = (y - py0) * pw + (rx0 - px0);
            for (k, _) in row.iter().enumerate().filter(|(_, v)| **v == id) {
                self.patch_in[first + k] = FAR;
                self.patch_out[first + k] = 0;
                any = true;
            }
        }
        if !any {
            return;
        }
        chamfer(&mut self.patch_in, pw, ph);
        if plan.bleed > 0 || plan.grow > 0 {
            chamfer(&mut self.patch_out, pw, ph);
        }
        let jitter = self.cfg.pixel_jitter;
        let eroded = STEP * plan.erode + plan.shrink;
        let rim = eroded + STEP;
        let grow = plan.grow;
        let reach = grow + STEP * plan.bleed;
        for y in 0..ph {
            let base = (y + py0) * mw + px0;
            for x in 0..pw {
                let i = y * pw + x;
                let (din, dout) = (self.patch_in[i], self.patch_out[i]);
                let j = || (2.0 * unit_f64(mix64(pixel_seed ^ (base + x) as u64)) - 1.0) * jitter;
                let v = if din > 0 {
                    if din <= eroded {
                        continue;
                    }
                    let edge = if grow == 0 && din <= rim { EDGE_FACTOR } else { 1.0 };
                    plan.score * edge + j()
                } else if grow > 0 && dout <= grow {
                    // Grown past the object: the new boundary ring is the soft one.
                    let edge = if dout + STEP > grow { EDGE_FACTOR } else { 1.0 };
                    plan.score * edge + j()
                } else if plan.bleed > 0 && dout <= reach {
                    let dist = f64::from(dout - grow) / f64::from(STEP);
                    plan.score * EDGE_FACTOR * (1.0 - dist / (f64::from(plan.bleed) + 1.0))
                } else {
                    continue;
                };
                let slot = &mut mask[base + x];
                *slot = (*slot).max(to_u8(v));
            }
        }
    }

    /// A smooth, low background field: random control points (mostly near 0, at most
    /// `background_max`) interpolated bilinearly. Overwrites the whole mask.
    pub(super) fn background(&mut self, fbase: u64, mask: &mut [u8]) {
        let mw = self.mask.width_px as usize;
        let mh = self.mask.height_px as usize;
        let cell = ((self.cfg.background_cell_px / self.factor()).max(1)) as usize;
        let (gw, gh) = (mw / cell + 2, mh / cell + 2);
        let max = self.cfg.background_max;
        self.grid.clear();
        self.grid.extend((0..gw * gh).map(|k| {
            let u = unit_f64(hash(&[fbase, T_BACKGROUND, k as u64]));
            max * u * u * u
        }));
        self.columns.clear();
        self.columns.extend((0..mw).map(|x| {
            let fx = (x as f64 + 0.5) / cell as f64;
            (fx as usize, fx.fract())
        }));
        self.grid_row.resize(gw, 0.0);
        for y in 0..mh {
            let fy = (y as f64 + 0.5) / cell as f64;
            let (iy, ty) = (fy as usize, fy.fract());
            for k in 0..gw {
                let (a, b) = (self.grid[iy * gw + k], self.grid[(iy + 1) * gw + k]);
                self.grid_row[k] = a + (b - a) * ty;
            }
            let row = &mut mask[y * mw..(y + 1) * mw];
            for (slot, &(ix, tx)) in row.iter_mut().zip(&self.columns) {
                let (a, b) = (self.grid_row[ix], self.grid_row[ix + 1]);
                *slot = to_u8(a + (b - a) * tx);
            }
        }
    }

    /// Random elliptical blobs of moderate likelihood, peaking in their centre.
    pub(super) fn blobs(&self, fbase: u64, mask: &mut [u8]) {
        let c = &self.cfg;
        let f = f64::from(self.factor());
        let mw = self.mask.width_px as usize;
        let mh = self.mask.height_px as usize;
        let mut rng = SplitMix64::new(hash(&[fbase, T_BLOBS]));
        for _ in 0..poisson(&mut rng, c.noise_blobs) {
            let cx = rng.next_f64() * mw as f64;
            let cy = rng.next_f64() * mh as f64;
            let span = c.blob_max_radius_px - c.blob_min_radius_px;
            let a = ((c.blob_min_radius_px + span * rng.next_f64()) / f).max(0.75);
            let b = ((c.blob_min_radius_px + span * rng.next_f64()) / f).max(0.75);
            let (sin, cos) = (PI * rng.next_f64()).sin_cos();
            let peak = (c.blob_peak_mean + c.blob_peak_spread * normal(rng.next_u64())).clamp(0.05, 0.95);
            let r = a.max(b);
            let x0 = (cx - r).floor().max(0.0) as usize;
            let y0 = (cy - r).floor().max(0.0) as usize;
            let x1 = ((cx + r).ceil() as usize).min(mw - 1);
            let y1 = ((cy + r).ceil() as usize).min(mh - 1);
            for y in y0..=y1 {
                let dy = y as f64 + 0.5 - cy;
                for x in x0..=x1 {
                    let dx = x as f64 + 0.5 - cx;
                    let u = (dx * cos + dy * sin) / a;
                    let v = (dy * cos - dx * sin) / b;
                    let r2 = u * u + v * v;
                    if r2 < 1.0 {
                        let slot = &mut mask[y * mw + x];
                        *slot = (*slot).max(to_u8(peak * (1.0 - r2).sqrt()));
                    }
                }
            }
        }
    }
}

/// Bilinear upsampling of one mask from `s` to `d` (pixel centres aligned, edges clamped).
pub(super) fn upsample(src: &[u8], s: MaskSize, dst: &mut [u8], d: MaskSize) {
    let (sw, sh) = (s.width_px as usize, s.height_px as usize);
    let (dw, dh) = (d.width_px as usize, d.height_px as usize);
    if sw == 0 || sh == 0 {
        return;
    }
    let axis = |i: usize, from: usize, to: usize| {
        let f = ((i as f64 + 0.5) * from as f64 / to as f64 - 0.5).clamp(0.0, (from - 1) as f64);
        let i0 = f as usize;
        (i0, (i0 + 1).min(from - 1), f - i0 as f64)
    };
    for y in 0..dh {
        let (y0, y1, ty) = axis(y, sh, dh);
        for x in 0..dw {
            let (x0, x1, tx) = axis(x, sw, dw);
            let at = |yy: usize, xx: usize| f64::from(src[yy * sw + xx]);
            let top = at(y0, x0) + (at(y0, x1) - at(y0, x0)) * tx;
            let bottom = at(y1, x0) + (at(y1, x1) - at(y1, x0)) * tx;
            dst[y * dw + x] = (top + (bottom - top) * ty).round().clamp(0.0, 255.0) as u8;
        }
    }
}
