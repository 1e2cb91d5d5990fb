//! Surface appearance: materials and their procedural patterns (wood grain, floor tiles,
//! brick, book spines, screens, keyboards, paper, posters), evaluated per pixel.
//!
//! Texture matters twice: registration needs corners to match between runs (ORB features on
//! walls, floors and furniture), and the detector imitation needs things to look like things.
//! Everything is a cheap function of the face coordinates in metres and one shared tileable
//! value-noise table, so no large textures are baked and a world builds in milliseconds.
//! Posters are the exception: their pictures are small rasters ([`super::poster`]).

use super::poster::Picture;
use crate::rng;

/// Side of the tileable noise table, texels (a power of two: wrapping is a mask).
const NOISE_SIDE: usize = 256;

/// How a surface's colour varies across it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pattern {
    /// Nearly uniform (faint fine noise): painted or plastic surfaces.
    Plain,
    /// Mottled: plaster, stone, worn surfaces.
    Mottled,
    /// Wood grain along `u`.
    Wood,
    /// Woven fabric.
    Fabric,
    /// Square floor tiles with grout.
    Tiles,
    /// Wooden floor planks.
    Planks,
    /// Carpet.
    Carpet,
    /// Wallpaper with vertical stripes.
    Stripes,
    /// Brick wall.
    Brick,
    /// Suspended-ceiling panels.
    Panels,
    /// A monitor's screen (on the front face) in a dark bezel.
    Screen,
    /// A keyboard's keys (on the top face).
    Keys,
    /// Book or binder spines: stripes of random colours.
    Spines,
    /// Paper with lines of text.
    Text,
    /// Foliage.
    Leaves,
    /// A window: bright outside with mullions (front face).
    Window,
    /// A panelled door with a handle (front face).
    Door,
    /// A poster's picture (front face), index into the world's pictures.
    Picture(u16),
}

/// What a part is made of.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Material {
    /// Mean albedo, linear 0..1 per channel.
    pub base: [f32; 3],
    /// Variation across the surface.
    pub pattern: Pattern,
    /// Per-object pattern offset and colour seed, so equal materials do not look cloned.
    pub variant: u16,
}

impl Material {
    /// A plain material.
    pub const fn plain(base: [f32; 3]) -> Self {
        Self { base, pattern: Pattern::Plain, variant: 0 }
    }

    /// A material with a pattern.
    pub const fn new(base: [f32; 3], pattern: Pattern) -> Self {
        Self { base, pattern, variant: 0 }
    }

    /// The same material with another variant.
    pub const fn with_variant(mut self, variant: u16) -> Self {
        self.variant = variant;
        self
    }
}

/// Face code of the front (local −y) face of a box (see `Prepared::surface`).
pub const FACE_FRONT: u8 = 2;
/// Face code of the top (local +z) face.
pub const FACE_TOP: u8 = 5;

/// The shared texture resources of one world: the noise table and the poster pictures.
pub struct TextureBank {
    noise: Vec<f32>,
    pictures: Vec<Picture>,
    seed: u64,
}

impl std::fmt::Debug for TextureBank {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TextureBank").field("pictures", &self.pictures.len()).finish_non_exhaustive()
    }
}

fn smooth(t: f32) -> f32 {
    t * t * (3.0 - 2.0 * t)
}

/// Tileable value noise of lattice cell `cell` texels on the [`NOISE_SIDE`]² table.
fn value_noise(seed: u64, cell: usize, out: &mut [f32], weight: f32) {
    let n = NOISE_SIDE / cell;
    let mut r = rng::SplitMix64::new(rng::hash(&[seed, cell as u64]));
    let lattice: Vec<f32> = (0..n * n).map(|_| r.next_f64() as f32).collect();
    for y in 0..NOISE_SIDE {
        let (iy, fy) = (y / cell, smooth((y % cell) as f32 / cell as f32));
        let iy1 = (iy + 1) % n;
        for x in 0..NOISE_SIDE {
            let (ix, fx) = (x / cell, smooth((x % cell) as f32 / cell as f32));
            let ix1 = (ix + 1) % n;
            let a = lattice[iy * n + ix] + fx * (lattice[iy * n + ix1] - lattice[iy * n + ix]);
            let b = lattice[iy1 * n + ix] + fx * (lattice[iy1 * n + ix1] - lattice[iy1 * n + ix]);
            out[y * NOISE_SIDE + x] += weight * (a + fy * (b - a));
        }
    }
}

#[inline]
fn mul(c: [f32; 3], k: f32) -> [f32; 3] {
    [c[0] * k, c[1] * k, c[2] * k]
}

#[inline]
fn mix(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]), a[2] + t * (b[2] - a[2])]
}

/// A float in `[0, 1)` from a few integers.
#[inline]
fn cell_rand(seed: u64, a: i32, b: i32) -> f32 {
    rng::unit_f64(rng::hash(&[seed, a as u64, b as u64])) as f32
}

/// A saturated colour from a hash (book spines, toys).
pub fn palette(h: u64) -> [f32; 3] {
    const COLOURS: [[f32; 3]; 10] = [
        [0.70, 0.12, 0.10],
        [0.12, 0.30, 0.62],
        [0.10, 0.45, 0.20],
        [0.85, 0.65, 0.10],
        [0.45, 0.15, 0.45],
        [0.85, 0.40, 0.10],
        [0.12, 0.12, 0.14],
        [0.80, 0.78, 0.72],
        [0.10, 0.50, 0.55],
        [0.55, 0.30, 0.15],
    ];
    COLOURS[(h % COLOURS.len() as u64) as usize]
}

impl TextureBank {
    /// The noise table for `seed` plus the given poster pictures.
    pub fn new(seed: u64, pictures: Vec<Picture>) -> Self {
        let mut noise = vec![0.0f32; NOISE_SIDE * NOISE_SIDE];
        value_noise(seed, 32, &mut noise, 0.5);
        value_noise(seed ^ 1, 8, &mut noise, 0.3);
        value_noise(seed ^ 2, 2, &mut noise, 0.2);
        Self { noise, pictures, seed }
    }

    /// The poster pictures.
    pub fn pictures(&self) -> &[Picture] {
        &self.pictures
    }

    /// Noise in `[0, 1]` at face coordinates `(u, v)` metres, `k` texels per metre.
    #[inline]
    fn noise(&self, u: f32, v: f32, k: f32, offset: u16) -> f32 {
        let x = (u * k) as i32 + i32::from(offset) * 37;
        let y = (v * k) as i32 + i32::from(offset) * 91;
        self.noise[(y as usize & (NOISE_SIDE - 1)) * NOISE_SIDE + (x as usize & (NOISE_SIDE - 1))]
    }

    /// Albedo (linear 0..1) of material `m` at face coordinates `uv` (metres from the face's
    /// corner) on face `face` of size `size` metres.
    pub fn albedo(&self, m: &Material, face: u8, uv: [f32; 2], size: [f32; 2]) -> [f32; 3] {
        let [u, v] = uv;
        let var = m.variant;
        let base = m.base;
        match m.pattern {
            Pattern::Plain => mul(base, 0.94 + 0.12 * self.noise(u, v, 60.0, var)),
            Pattern::Mottled => mul(base, 0.72 + 0.5 * self.noise(u, v, 14.0, var)),
            Pattern::Wood => {
                let g = self.noise(u * 0.08, v, 90.0, var);
                let ring = ((g * 9.0).fract() - 0.5).abs();
                mul(base, 0.72 + 0.3 * g + 0.25 * ring)
            }
            Pattern::Fabric => {
                let weave = (((u * 250.0) as i32 + (v * 250.0) as i32) & 1) as f32;
                mul(base, 0.8 + 0.06 * weave + 0.3 * self.noise(u, v, 25.0, var))
            }
            Pattern::Tiles => {
                let tile = 0.4;
                let (tu, tv) = ((u / tile).floor(), (v / tile).floor());
                let (fu, fv) = (u - tu * tile, v - tv * tile);
                if fu < 0.008 || fv < 0.008 {
                    return mul(base, 0.55);
                }
                let r = cell_rand(self.seed ^ u64::from(var), tu as i32, tv as i32);
                mul(base, (0.85 + 0.25 * r) * (0.9 + 0.15 * self.noise(u, v, 40.0, var)))
            }
            Pattern::Planks => {
                let w = 0.16;
                let row = (v / w).floor();
                let shift = cell_rand(self.seed, row as i32, 7) * 1.2;
                let col = ((u + shift) / 1.2).floor();
                let fu = u + shift - col * 1.2;
                let fv = v - row * w;
                if fv < 0.004 || fu < 0.006 {
                    return mul(base, 0.45);
                }
                let r = cell_rand(self.seed ^ 0x51, row as i32, col as i32);
                let g = self.noise(u * 0.1, v, 120.0, var.wrapping_add(row as u16));
                mul(base, (0.75 + 0.35 * r) * (0.8 + 0.3 * g))
            }
            Pattern::Carpet => {
                mul(base, 0.7 + 0.35 * self.noise(u, v, 180.0, var) + 0.15 * self.noise(u, v, 9.0, var))
            }
            Pattern::Stripes => {
                let s = ((u / 0.12).floor() as i32) & 1;
                let k = if s == 0 { 1.0 } else { 0.86 };
                mul(base, k * (0.92 + 0.14 * self.noise(u, v, 30.0, var)))
            }
            Pattern::Brick => {
                let (bw, bh) = (0.25, 0.075);
                let row = (v / bh).floor();
                let x = u + if (row as i32) & 1 == 1 { bw * 0.5 } else { 0.0 };
                let col = (x / bw).floor();
                if v - row * bh < 0.01 || x - col * bw < 0.01 {
                    return [0.72, 0.70, 0.66];
                }
                let r = cell_rand(self.seed ^ 0xb1, row as i32, col as i32);
                mul(base, (0.75 + 0.4 * r) * (0.85 + 0.25 * self.noise(u, v, 50.0, var)))
            }
            Pattern::Panels => {
                let p = 0.6;
                if (u % p) < 0.02 || (v % p) < 0.02 {
                    return mul(base, 0.7);
                }
                mul(base, 0.95 + 0.08 * self.noise(u, v, 80.0, var))
            }
            Pattern::Screen => {
                if face != FACE_FRONT {
                    return base;
                }
                let bezel = 0.015;
                if u < bezel || v < bezel || u > size[0] - bezel || v > size[1] - bezel {
                    return [0.03, 0.03, 0.035];
                }
                // Two application windows with lines of text on a desktop background.
                let (x, y) = ((u - bezel) / (size[0] - 2.0 * bezel), (v - bezel) / (size[1] - 2.0 * bezel));
                let h = rng::hash(&[self.seed, u64::from(var)]);
                let split = 0.35 + 0.3 * rng::unit_f64(h) as f32;
                let bg = [0.10, 0.22 + 0.2 * rng::unit_f64(h >> 7) as f32, 0.45];
                if y > 0.9 {
                    return [0.15, 0.15, 0.18];
                }
                if (0.05..split - 0.02).contains(&x) && (0.15..0.85).contains(&y) {
                    let line = (y * 40.0) as i32;
                    let len = cell_rand(h, line, 1);
                    if line % 2 == 0 && x < 0.05 + (split - 0.07) * len {
                        return [0.2, 0.2, 0.22];
                    }
                    return [0.92, 0.92, 0.9];
                }
                if (split + 0.02..0.95).contains(&x) && (0.25..0.8).contains(&y) {
                    let c = palette(h >> 13);
                    return mix(c, [0.9, 0.9, 0.9], 0.3 * (((x * 20.0) as i32 & 1) as f32));
                }
                bg
            }
            Pattern::Keys => {
                if face != FACE_TOP {
                    return base;
                }
                let k = 0.019;
                let (fu, fv) = (u % k, v % k);
                if fu < 0.003 || fv < 0.003 || u < 0.01 || v < 0.01 {
                    return mul(base, 0.35);
                }
                let key = cell_rand(self.seed, (u / k) as i32, (v / k) as i32);
                mul(base, 1.5 + 0.3 * key)
            }
            Pattern::Spines => {
                let w = 0.03 + 0.02 * cell_rand(self.seed, var as i32, 0);
                let s = (u / w).floor() as i32;
                let c = palette(rng::hash(&[self.seed, u64::from(var), s as u64]));
                let band = (v / size[1].max(0.01) - 0.75).abs() < 0.05;
                mul(c, if band { 1.35 } else { 0.85 + 0.2 * self.noise(u, v, 60.0, var) })
            }
            Pattern::Text => {
                if face != FACE_TOP {
                    return mul(base, 0.9);
                }
                let line = (v / 0.008) as i32;
                let margin = 0.02;
                if line % 2 == 0 && u > margin && v > margin && v < size[1] - margin {
                    let len = cell_rand(self.seed ^ u64::from(var), line, 3);
                    let word = ((u * 90.0) as i32 + line * 3) % 7 != 0;
                    if u < margin + (size[0] - 2.0 * margin) * (0.4 + 0.6 * len) && word {
                        return [0.25, 0.25, 0.28];
                    }
                }
                mul(base, 0.96 + 0.08 * self.noise(u, v, 120.0, var))
            }
            Pattern::Leaves => {
                let n = self.noise(u, v, 35.0, var);
                let spot = self.noise(u, v, 110.0, var.wrapping_add(3));
                mul(base, 0.5 + 0.7 * n + if spot > 0.7 { 0.3 } else { 0.0 })
            }
            Pattern::Window => {
                if face != FACE_FRONT {
                    return base;
                }
                let f = 0.05;
                let (cx, cy) = (size[0] * 0.5, size[1] * 0.55);
                if u < f || v < f || u > size[0] - f || v > size[1] - f || (u - cx).abs() < 0.02 {
                    return [0.9, 0.9, 0.88];
                }
                if (v - cy).abs() < 0.02 {
                    return [0.9, 0.9, 0.88];
                }
                // Sky over a strip of trees.
                let t = v / size[1];
                if t < 0.3 {
                    return mul([0.25, 0.45, 0.22], 0.7 + 0.6 * self.noise(u, v, 20.0, var));
                }
                mix([0.75, 0.85, 0.95], [0.45, 0.62, 0.9], t)
            }
            Pattern::Door => {
                if face != FACE_FRONT {
                    return base;
                }
                let (w, h) = (size[0], size[1]);
                if (u - 0.85 * w).abs() < 0.05 && (v - 0.45 * h).abs() < 0.012 {
                    return [0.75, 0.72, 0.6];
                }
                let inset = |a: f32, lo: f32, hi: f32| a > lo && a < hi;
                let panel = inset(u, 0.1 * w, 0.9 * w)
                    && (inset(v, 0.08 * h, 0.45 * h) || inset(v, 0.52 * h, 0.92 * h));
                mul(base, if panel { 0.88 } else { 1.0 } * (0.95 + 0.1 * self.noise(u, v, 50.0, var)))
            }
            Pattern::Picture(i) => {
                let Some(p) = self.pictures.get(usize::from(i)) else {
                    return base;
                };
                if face != FACE_FRONT {
                    return [0.1, 0.1, 0.1];
                }
                p.sample(u / size[0].max(1e-3), v / size[1].max(1e-3))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn patterns_stay_in_range_and_vary() {
        let bank = TextureBank::new(5, Vec::new());
        let pats = [
            Pattern::Plain,
            Pattern::Mottled,
            Pattern::Wood,
            Pattern::Fabric,
            Pattern::Tiles,
            Pattern::Planks,
            Pattern::Carpet,
            Pattern::Stripes,
            Pattern::Brick,
            Pattern::Panels,
            Pattern::Screen,
            Pattern::Keys,
            Pattern::Spines,
            Pattern::Text,
            Pattern::Leaves,
            Pattern::Window,
            Pattern::Door,
            Pattern::Picture(3),
        ];
        for p in pats {
            let m = Material::new([0.5, 0.4, 0.3], p);
            let mut seen = std::collections::BTreeSet::new();
            for i in 0..200 {
                let uv = [i as f32 * 0.0137, (i * 7 % 50) as f32 * 0.011];
                let face = if matches!(p, Pattern::Keys | Pattern::Text) { FACE_TOP } else { FACE_FRONT };
                let c = bank.albedo(&m, face, uv, [0.6, 0.5]);
                assert!(c.iter().all(|v| (0.0..=2.0).contains(v)), "{p:?} {c:?}");
                seen.insert(c.map(|v| (v * 255.0) as u8));
            }
            let min = if matches!(p, Pattern::Picture(_)) { 1 } else { 3 };
            assert!(seen.len() >= min, "{p:?}: {} colours", seen.len());
        }
    }
}
