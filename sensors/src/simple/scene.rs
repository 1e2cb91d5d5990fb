//! The room of the simple source and its ray caster.
//!
//! A closed 6 m × 5 m × 2.7 m room (world x east, y north, z up, origin in the south-west floor
//! corner) with four axis-aligned boxes of furniture. Every face of the room and of the boxes
//! has its own texture covering its whole extent (checker tiles, stripes, bricks, posters,
//! value noise), generated once from the seed. Lighting (one point light, Lambert's cosine
//! law with a soft distance falloff, plus ambient) depends only on where a surface point is,
//! so it is baked into those textures: per pixel the caster only intersects a few planes and
//! boxes and reads one texel. One primary ray per pixel, no shadows, no noise: depth is exact,
//! so tests can check it against geometry.
//!
//! The inner loop stays deliberately plain (scalar `f32`, no operator traits, boxes culled per
//! frame and per row) so that unoptimised debug builds of this crate still render usably.

use crate::rng;
use crate::source::WorldFromCamera;

/// Room extent along world x (west → east wall), metres.
pub const ROOM_X_M: f32 = 6.0;
/// Room extent along world y (south → north wall), metres.
pub const ROOM_Y_M: f32 = 5.0;
/// Floor-to-ceiling height, metres.
pub const ROOM_Z_M: f32 = 2.7;
/// Surfaces farther than this along the optical axis read as "no measurement" (0).
pub const MAX_DEPTH_M: f32 = 8.0;

/// Texels per metre of every face (1.56 cm texels).
const TEXELS_PER_M: f32 = 64.0;
/// Side of the tileable noise lattices, texels (a power of two: wrapping is a mask).
const NOISE_SIZE: usize = 256;

/// Point light just under the ceiling in the middle of the room.
const LIGHT_M: [f32; 3] = [3.0, 2.5, 2.5];
const AMBIENT: f32 = 0.42;
const DIFFUSE: f32 = 0.85;
/// Distance falloff `FALLOFF / (FALLOFF + d²)`: soft, so far walls are dimmer but readable.
const FALLOFF_M2: f32 = 9.0;

/// Directions closer to zero than this are nudged, so slab tests never divide by zero.
const MIN_DIR: f32 = 1e-9;

/// What a surface is made of.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
enum Material {
    Floor = 0,
    Ceiling,
    WallWest,
    WallEast,
    WallSouth,
    WallNorth,
    Table,
    Shelf,
    Cabinet,
    Crate,
}

/// An axis-aligned box standing in the room.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Furniture {
    /// Minimum corner (x, y, z), metres.
    pub min_m: [f32; 3],
    /// Maximum corner, metres.
    pub max_m: [f32; 3],
    material: Material,
}

/// The furniture, placed clear of the patrol path (see `trajectory`).
pub const FURNITURE: [Furniture; 4] = [
    // A table in the middle of the loop, seen from the side and from the turn in place.
    Furniture { min_m: [2.4, 2.0, 0.0], max_m: [3.6, 3.0, 0.75], material: Material::Table },
    // A tall shelf against the north wall, in the north-west.
    Furniture { min_m: [0.3, 4.6, 0.0], max_m: [1.5, 5.0, 1.8], material: Material::Shelf },
    // A low cabinet against the east wall.
    Furniture { min_m: [5.5, 1.8, 0.0], max_m: [6.0, 3.2, 1.0], material: Material::Cabinet },
    // A crate in the south-west corner.
    Furniture { min_m: [0.2, 0.2, 0.0], max_m: [0.8, 0.8, 0.5], material: Material::Crate },
];

/// The two in-plane world axes of a face perpendicular to `axis` (walls: along, then up).
const fn plane_axes(axis: usize) -> (usize, usize) {
    match axis {
        0 => (1, 2),
        1 => (0, 2),
        _ => (0, 1),
    }
}

/// Room faces by id `2 * axis + side` (side 1 = the plane at the maximum coordinate).
const ROOM_MATERIALS: [Material; 6] = [
    Material::WallWest,
    Material::WallEast,
    Material::WallSouth,
    Material::WallNorth,
    Material::Floor,
    Material::Ceiling,
];

/// Id of the face of furniture `b` perpendicular to `axis`, on `side` (1 = maximum).
const fn furniture_face(b: usize, axis: usize, side: usize) -> usize {
    6 + 6 * b + 2 * axis + side
}

/// Tileable value noise: random values on a lattice of `cell_x` × `cell_y` texels, smoothly
/// interpolated. Cells divide [`NOISE_SIZE`], so the lattice wraps.
struct ValueNoise {
    cell_x: usize,
    cell_y: usize,
    nx: usize,
    ny: usize,
    values: Vec<f32>,
}

impl ValueNoise {
    fn new(seed: u64, cell_x: usize, cell_y: usize) -> Self {
        let (nx, ny) = (NOISE_SIZE / cell_x, NOISE_SIZE / cell_y);
        let mut r = rng::SplitMix64::new(rng::hash(&[seed, cell_x as u64, cell_y as u64]));
        let values = (0..nx * ny).map(|_| r.next_f64() as f32).collect();
        Self { cell_x, cell_y, nx, ny, values }
    }

    /// The noise at texel (`tx`, `ty`) (any value: it wraps), in `[0, 1]`.
    fn at(&self, tx: usize, ty: usize) -> f32 {
        let (tx, ty) = (tx % NOISE_SIZE, ty % NOISE_SIZE);
        let (ix, iy) = (tx / self.cell_x, ty / self.cell_y);
        let fx = smooth((tx % self.cell_x) as f32 / self.cell_x as f32);
        let fy = smooth((ty % self.cell_y) as f32 / self.cell_y as f32);
        let (ix1, iy1) = ((ix + 1) % self.nx, (iy + 1) % self.ny);
        let v = |i: usize, j: usize| self.values[j * self.nx + i];
        let top = v(ix, iy) + fx * (v(ix1, iy) - v(ix, iy));
        let bottom = v(ix, iy1) + fx * (v(ix1, iy1) - v(ix, iy1));
        top + fy * (bottom - top)
    }
}

fn smooth(t: f32) -> f32 {
    t * t * (3.0 - 2.0 * t)
}

/// Three octaves of isotropic value noise, in `[0, 1]`.
struct Fbm([ValueNoise; 3]);

impl Fbm {
    fn new(seed: u64, cell: usize) -> Self {
        Fbm([
            ValueNoise::new(seed, cell, cell),
            ValueNoise::new(seed ^ 1, (cell / 2).max(1), (cell / 2).max(1)),
            ValueNoise::new(seed ^ 2, (cell / 4).max(1), (cell / 4).max(1)),
        ])
    }

    fn at(&self, tx: usize, ty: usize) -> f32 {
        0.55 * self.0[0].at(tx, ty) + 0.3 * self.0[1].at(tx, ty) + 0.15 * self.0[2].at(tx, ty)
    }
}

fn scale(c: [f32; 3], k: f32) -> [f32; 3] {
    [c[0] * k, c[1] * k, c[2] * k]
}

/// Metres to texels, rounded: pattern sizes below are in texels.
fn tex(m: f32) -> usize {
    (m * TEXELS_PER_M).round() as usize
}

/// Baseboard along the bottom of every wall (texture v = height above the floor).
fn baseboard(ty: usize, n: f32) -> Option<[f32; 3]> {
    (ty < tex(0.1)).then(|| scale([78.0, 64.0, 54.0], 0.85 + 0.3 * n))
}

/// The seeded noise fields of one material.
struct Patterns {
    material: Material,
    seed: u64,
    fine: Fbm,
    coarse: Fbm,
    grain: ValueNoise,
    poster: [Fbm; 3],
}

impl Patterns {
    fn new(material: Material, seed: u64) -> Self {
        let s = rng::hash(&[seed, material as u64]);
        Self {
            material,
            seed: s,
            fine: Fbm::new(s, 16),
            coarse: Fbm::new(s ^ 0x100, 64),
            grain: ValueNoise::new(s ^ 0x200, 64, 2),
            poster: [Fbm::new(s ^ 0x300, 32), Fbm::new(s ^ 0x400, 32), Fbm::new(s ^ 0x500, 32)],
        }
    }

    /// Unlit colour (0..255 per channel) at world texel (`tx`, `ty`) of the face's two
    /// in-plane axes: floor and ceiling (x, y); walls (along the wall, height).
    fn albedo(&self, tx: usize, ty: usize) -> [f32; 3] {
        let s = self.seed;
        let n = self.fine.at(tx, ty);
        match self.material {
            Material::Floor => {
                let tile = tex(0.5);
                if tx % tile < 2 || ty % tile < 2 {
                    return scale([72.0, 66.0, 60.0], 0.9 + 0.2 * n);
                }
                let dark = ((tx / tile) + (ty / tile)) % 2 == 1;
                let base = if dark { [112.0, 88.0, 70.0] } else { [160.0, 130.0, 98.0] };
                let per_tile = rng::unit_f64(rng::hash(&[s, (tx / tile) as u64, (ty / tile) as u64])) as f32;
                scale(base, (0.75 + 0.5 * n) * (0.9 + 0.2 * per_tile))
            }
            Material::Ceiling => {
                let panel = tex(0.5);
                if tx % panel < 2 || ty % panel < 2 {
                    return [165.0, 165.0, 165.0];
                }
                scale([224.0, 224.0, 216.0], 0.92 + 0.08 * n)
            }
            Material::WallWest => {
                if let Some(c) = baseboard(ty, n) {
                    return c;
                }
                // A poster of colourful blobs: the kind of picture that fools detectors.
                let (px, py) = (tx.wrapping_sub(tex(1.5)), ty.wrapping_sub(tex(1.0)));
                if px < tex(1.0) && py < tex(0.8) {
                    if px < 3 || py < 3 || px >= tex(1.0) - 3 || py >= tex(0.8) - 3 {
                        return [28.0, 28.0, 30.0];
                    }
                    let boost = |v: f32| ((v - 0.5) * 3.0 + 0.5).clamp(0.0, 1.0) * 255.0;
                    let p = &self.poster;
                    return [boost(p[0].at(tx, ty)), boost(p[1].at(tx, ty)), boost(p[2].at(tx, ty))];
                }
                let stripe = (tx / tex(0.25)) % 2 == 1;
                let base = if stripe { [150.0, 172.0, 204.0] } else { [136.0, 158.0, 190.0] };
                scale(base, 0.93 + 0.14 * n)
            }
            Material::WallEast => {
                if let Some(c) = baseboard(ty, n) {
                    return c;
                }
                scale([205.0, 188.0, 152.0], 0.7 + 0.45 * self.coarse.at(tx, ty) + 0.1 * n)
            }
            Material::WallSouth => {
                if let Some(c) = baseboard(ty, n) {
                    return c;
                }
                // A black-and-white checker chart: strong corners for feature matching.
                let (px, py) = (tx.wrapping_sub(tex(2.8)), ty.wrapping_sub(tex(1.1)));
                if px < tex(0.75) && py < tex(0.5) {
                    let sq = tex(0.125);
                    let white = ((px / sq) + (py / sq)).is_multiple_of(2);
                    return if white { [235.0, 235.0, 230.0] } else { [22.0, 22.0, 24.0] };
                }
                if ty % tex(0.3) < 2 {
                    return scale([120.0, 150.0, 112.0], 0.9 + 0.2 * n);
                }
                scale([160.0, 192.0, 150.0], 0.9 + 0.2 * n)
            }
            Material::WallNorth => {
                // Bricks 0.25 m × 0.125 m, every other row offset by half a brick.
                let (bw, bh) = (tex(0.25), tex(0.125));
                let row = ty / bh;
                let x = tx + (row % 2) * bw / 2;
                if ty % bh < 2 || x % bw < 2 {
                    return scale([196.0, 190.0, 180.0], 0.9 + 0.2 * n);
                }
                let per_brick = rng::unit_f64(rng::hash(&[s, row as u64, (x / bw) as u64])) as f32;
                scale([165.0, 85.0, 62.0], (0.75 + 0.4 * per_brick) * (0.9 + 0.2 * n))
            }
            Material::Table => scale([160.0, 112.0, 64.0], 0.7 + 0.45 * self.grain.at(tx, ty) + 0.1 * n),
            Material::Shelf => {
                let k = if ty % tex(0.4) < 3 { 0.5 } else { 1.0 };
                scale([96.0, 66.0, 44.0], k * (0.8 + 0.4 * self.grain.at(tx, ty)))
            }
            Material::Cabinet => {
                if ty % tex(0.25) < 2 || tx % tex(0.5) < 2 {
                    return [58.0, 60.0, 70.0];
                }
                scale([112.0, 122.0, 142.0], 0.9 + 0.2 * n)
            }
            Material::Crate => {
                let sq = tex(0.125);
                let dark = ((tx / sq) + (ty / sq)) % 2 == 1;
                let base = if dark { [150.0, 118.0, 40.0] } else { [205.0, 172.0, 64.0] };
                scale(base, 0.85 + 0.3 * n)
            }
        }
    }
}

/// Lambert plus ambient at world point `p` on a face whose normal is `normal_sign` × axis `a`.
fn light(p: [f32; 3], axis: usize, normal_sign: f32) -> f32 {
    let l = [LIGHT_M[0] - p[0], LIGHT_M[1] - p[1], LIGHT_M[2] - p[2]];
    let dist2 = l[0] * l[0] + l[1] * l[1] + l[2] * l[2];
    let n_dot_l = normal_sign * l[axis];
    if n_dot_l > 0.0 {
        AMBIENT + DIFFUSE * (n_dot_l / dist2.sqrt()) * FALLOFF_M2 / (FALLOFF_M2 + dist2)
    } else {
        AMBIENT
    }
}

/// One lit texture covering one whole planar face.
struct Face {
    /// World coordinate of the face's first texel along its first and second in-plane axes.
    origin_m: [f32; 2],
    width: usize,
    height: usize,
    /// RGB packed little-endian into the low three bytes (one aligned load per pixel).
    texels: Vec<u32>,
}

impl Face {
    /// Bakes the face perpendicular to `axis` at `plane_m`, spanning `lo_m..hi_m` in its two
    /// in-plane axes, with outward normal `normal_sign` along `axis`.
    fn bake(
        patterns: &Patterns,
        axis: usize,
        plane_m: f32,
        lo_m: [f32; 2],
        hi_m: [f32; 2],
        normal_sign: f32,
    ) -> Self {
        let (a1, a2) = plane_axes(axis);
        // World texel index of the first texel, so patterns line up across faces.
        let first = [(lo_m[0] * TEXELS_PER_M).floor(), (lo_m[1] * TEXELS_PER_M).floor()];
        let width = ((hi_m[0] * TEXELS_PER_M).ceil() - first[0]).max(1.0) as usize;
        let height = ((hi_m[1] * TEXELS_PER_M).ceil() - first[1]).max(1.0) as usize;
        let mut texels = Vec::with_capacity(width * height);
        for j in 0..height {
            for i in 0..width {
                let (tx, ty) = (first[0] as usize + i, first[1] as usize + j);
                let mut p = [0.0f32; 3];
                p[axis] = plane_m;
                p[a1] = (tx as f32 + 0.5) / TEXELS_PER_M;
                p[a2] = (ty as f32 + 0.5) / TEXELS_PER_M;
                let c = scale(patterns.albedo(tx, ty), light(p, axis, normal_sign));
                // Float-to-int casts saturate: out-of-range colours clamp to 0..=255.
                texels.push(u32::from_le_bytes([c[0] as u8, c[1] as u8, c[2] as u8, 0]));
            }
        }
        Self { origin_m: [first[0] / TEXELS_PER_M, first[1] / TEXELS_PER_M], width, height, texels }
    }

    /// The texel at in-plane world coordinates (`u`, `v`), clamped to the face.
    fn sample(&self, u: f32, v: f32) -> u32 {
        let i = ((u - self.origin_m[0]) * TEXELS_PER_M) as i32;
        let j = ((v - self.origin_m[1]) * TEXELS_PER_M) as i32;
        let i = if i < 0 {
            0
        } else if i as usize >= self.width {
            self.width - 1
        } else {
            i as usize
        };
        let j = if j < 0 {
            0
        } else if j as usize >= self.height {
            self.height - 1
        } else {
            j as usize
        };
        self.texels[j * self.width + i]
    }
}

/// A piece of furniture as seen from one camera pose: slab offsets from the camera, and a
/// window in normalised image coordinates (`x/z` min, max, `y/z` min, max) outside of
/// which no ray can hit it.
struct Visible {
    index: usize,
    slabs: [f32; 6],
    window: [f32; 4],
}

impl Visible {
    /// `None` when the box lies entirely behind the camera.
    fn new(index: usize, f: &Furniture, world_from_camera: &WorldFromCamera) -> Option<Self> {
        let m = world_from_camera.rotation_rows();
        let o = world_from_camera.translation_m();
        let mut window = [f32::INFINITY, f32::NEG_INFINITY, f32::INFINITY, f32::NEG_INFINITY];
        let (mut in_front, mut behind, mut touching) = (0, 0, false);
        for corner in 0..8 {
            let p = [0, 1, 2].map(|a| {
                let v = if corner & (1 << a) == 0 { f.min_m[a] } else { f.max_m[a] };
                f64::from(v) - o[a]
            });
            // camera_from_world rotation = transpose of world_from_camera's.
            let c = [0, 1, 2].map(|k| m[0][k] * p[0] + m[1][k] * p[1] + m[2][k] * p[2]);
            if c[2] <= 1e-3 {
                behind += 1;
                touching |= c[2] > 0.0;
                continue;
            }
            in_front += 1;
            let (x, y) = ((c[0] / c[2]) as f32, (c[1] / c[2]) as f32);
            window = [window[0].min(x), window[1].max(x), window[2].min(y), window[3].max(y)];
        }
        if in_front == 0 && !touching {
            return None;
        }
        if behind > 0 {
            // Straddles the camera plane: the projection is unbounded, test every pixel.
            window = [f32::NEG_INFINITY, f32::INFINITY, f32::NEG_INFINITY, f32::INFINITY];
        } else {
            // All corners in front: the box projects inside its corners' bounding window.
            // The margin covers rounding between this f64 projection and the f32 rays.
            let margin = 1e-3;
            window = [window[0] - margin, window[1] + margin, window[2] - margin, window[3] + margin];
        }
        let mut slabs = [0.0f32; 6];
        for a in 0..3 {
            slabs[2 * a] = f.min_m[a] - o[a] as f32;
            slabs[2 * a + 1] = f.max_m[a] - o[a] as f32;
        }
        Some(Self { index, slabs, window })
    }
}

/// The room and its furniture with their baked textures.
pub struct Scene {
    /// Room faces (ids 0..6, see [`ROOM_MATERIALS`]) then furniture faces
    /// ([`furniture_face`]).
    faces: Vec<Face>,
}

impl Scene {
    /// Bakes every face's texture from `seed` (geometry does not depend on it).
    pub fn new(seed: u64) -> Self {
        let room_hi = [ROOM_X_M, ROOM_Y_M, ROOM_Z_M];
        let mut faces = Vec::with_capacity(6 + 6 * FURNITURE.len());
        for (id, &material) in ROOM_MATERIALS.iter().enumerate() {
            let (axis, side) = (id / 2, id % 2);
            let (a1, a2) = plane_axes(axis);
            let patterns = Patterns::new(material, seed);
            // Room faces look inwards: the maximum plane's normal points down its axis.
            let (plane, normal) = if side == 1 { (room_hi[axis], -1.0) } else { (0.0, 1.0) };
            faces.push(Face::bake(&patterns, axis, plane, [0.0, 0.0], [room_hi[a1], room_hi[a2]], normal));
        }
        for (b, f) in FURNITURE.iter().enumerate() {
            let patterns = Patterns::new(f.material, seed);
            for axis in 0..3 {
                let (a1, a2) = plane_axes(axis);
                for side in 0..2 {
                    debug_assert_eq!(faces.len(), furniture_face(b, axis, side));
                    let (plane, normal) =
                        if side == 1 { (f.max_m[axis], 1.0) } else { (f.min_m[axis], -1.0) };
                    let lo = [f.min_m[a1], f.min_m[a2]];
                    let hi = [f.max_m[a1], f.max_m[a2]];
                    faces.push(Face::bake(&patterns, axis, plane, lo, hi, normal));
                }
            }
        }
        Self { faces }
    }

    /// Renders one view. `rays` is the pixel grid, row-major with `width_px` pixels a row:
    /// pixel `i`'s ray in the camera frame as `(x/z, y/z)`, the same `y/z` along a row.
    /// `color` and `depth` are the full RGB8 and u16-LE (millimetre) images.
    pub fn render(
        &self,
        world_from_camera: &WorldFromCamera,
        width_px: usize,
        rays: &[[f32; 2]],
        color: &mut [u8],
        depth: &mut [u8],
    ) {
        let m = world_from_camera.rotation_rows();
        let cam = Camera {
            r: [0, 1, 2].map(|row| [m[row][0] as f32, m[row][1] as f32, m[row][2] as f32]),
            o: world_from_camera.translation_m().map(|v| v as f32),
        };
        // Per frame, not per pixel: which furniture can be hit, and where in the image.
        let visible: Vec<Visible> =
            FURNITURE.iter().enumerate().filter_map(|(b, f)| Visible::new(b, f, world_from_camera)).collect();

        let n = rays.len().min(color.len() / 3).min(depth.len() / 2);
        let mut active: Vec<&Visible> = Vec::with_capacity(visible.len());
        for (row, row_rays) in rays[..n].chunks_exact(width_px.max(1)).enumerate() {
            let row_y = row_rays[0][1];
            active.clear();
            active.extend(visible.iter().filter(|b| row_y >= b.window[2] && row_y <= b.window[3]));
            let first = row * width_px;
            for (u, &ray) in row_rays.iter().enumerate() {
                let (packed, units) = self.cast(&cam, ray, &active);
                let rgb = packed.to_le_bytes();
                let i = first + u;
                color[3 * i] = rgb[0];
                color[3 * i + 1] = rgb[1];
                color[3 * i + 2] = rgb[2];
                let le = units.to_le_bytes();
                depth[2 * i] = le[0];
                depth[2 * i + 1] = le[1];
            }
        }
    }

    /// Casts one ray: its colour and its depth in millimetres (0 = nothing within range).
    fn cast(&self, cam: &Camera, ray: [f32; 2], active: &[&Visible]) -> (u32, u16) {
        let (r, o) = (&cam.r, &cam.o);
        // World direction with unit optical-axis component: the hit parameter t is z-depth.
        let mut d = [
            r[0][0] * ray[0] + r[0][1] * ray[1] + r[0][2],
            r[1][0] * ray[0] + r[1][1] * ray[1] + r[1][2],
            r[2][0] * ray[0] + r[2][1] * ray[1] + r[2][2],
        ];
        // Spelled out per axis (no loops or closures): unoptimised builds pay for each call.
        if d[0] < MIN_DIR && d[0] > -MIN_DIR {
            d[0] = MIN_DIR;
        }
        if d[1] < MIN_DIR && d[1] > -MIN_DIR {
            d[1] = MIN_DIR;
        }
        if d[2] < MIN_DIR && d[2] > -MIN_DIR {
            d[2] = MIN_DIR;
        }
        // Inside the room the ray leaves through the nearest of three walls. The distance
        // along each axis is gap / |d|; compare them cross-multiplied and divide once.
        let (gx, ax) = if d[0] > 0.0 { (ROOM_X_M - o[0], d[0]) } else { (o[0], -d[0]) };
        let (gy, ay) = if d[1] > 0.0 { (ROOM_Y_M - o[1], d[1]) } else { (o[1], -d[1]) };
        let (gz, az) = if d[2] > 0.0 { (ROOM_Z_M - o[2], d[2]) } else { (o[2], -d[2]) };
        let (mut axis, mut gap, mut ad) = (0usize, gx, ax);
        if gy * ad < gap * ay {
            (axis, gap, ad) = (1, gy, ay);
        }
        if gz * ad < gap * az {
            (axis, gap, ad) = (2, gz, az);
        }
        let mut t = gap / ad;
        let mut face = 2 * axis + usize::from(d[axis] > 0.0);

        // Furniture: slab test from outside (the camera never stands inside a box). Most
        // pixels miss every box's window and never need the reciprocals.
        let mut inv = [0.0f32; 3];
        let mut have_inv = false;
        for b in active {
            if ray[0] < b.window[0] || ray[0] > b.window[1] {
                continue;
            }
            if !have_inv {
                inv = [1.0 / d[0], 1.0 / d[1], 1.0 / d[2]];
                have_inv = true;
            }
            let s = &b.slabs;
            let mut near = f32::NEG_INFINITY;
            let mut far = f32::INFINITY;
            let mut near_axis = 0usize;
            for a in 0..3 {
                let t0 = s[2 * a] * inv[a];
                let t1 = s[2 * a + 1] * inv[a];
                let (lo, hi) = if t0 < t1 { (t0, t1) } else { (t1, t0) };
                if lo > near {
                    near = lo;
                    near_axis = a;
                }
                if hi < far {
                    far = hi;
                }
            }
            if near <= far && near > 0.0 && near < t {
                t = near;
                axis = near_axis;
                // A ray travelling up an axis enters through the box's minimum face.
                face = furniture_face(b.index, near_axis, if d[near_axis] > 0.0 { 0 } else { 1 });
            }
        }

        // Written as two comparisons: `is_finite` compiles to a full classification here.
        if !(t > 0.0 && t < f32::INFINITY) {
            return (0, 0);
        }
        let p = [o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]];
        let (a1, a2) = plane_axes(axis);
        let rgb = self.faces[face].sample(p[a1], p[a2]);
        let units = if t <= MAX_DEPTH_M { (t * 1000.0 + 0.5) as u16 } else { 0 };
        (rgb, units)
    }
}

/// The camera of one frame in `f32`: rotation `world_from_camera` (row-major) and centre.
struct Camera {
    r: [[f32; 3]; 3],
    o: [f32; 3],
}

#[cfg(test)]
mod tests;
