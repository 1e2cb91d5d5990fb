//! The ray caster: one primary ray per pixel through a room of boxes and cylinders, writing
//! colour (Lambert-shaded albedo), depth (Kinect-like sensor model) and the object id.
//!
//! Acceleration is a per-frame uniform grid in image space: every part's bounding box is
//! projected once per frame (clipped by the near plane, so furniture reaching behind the
//! camera does not cover the whole image), and each 8 × 8 pixel tile lists the parts that can
//! cover it, sorted by their nearest depth. A ray tests its tile's parts front to back and
//! stops at the first part that starts behind the hit so far. For primary rays from one
//! pinhole this is exact, costs a few hundred projections per frame to build, and leaves a
//! pixel testing one or two parts on average. The room itself (walls, floor, ceiling) is the inside of a box, hit
//! analytically. Tile rows are shared between threads through an atomic counter; every pixel
//! is a pure function of its coordinates, so the image does not depend on the thread count.
//!
//! Sensor model ([`DepthModel`], the default Kinect-like one): z-depth in millimetres with
//! Gaussian-like noise σ = 1.5 mm · (z / 1 m)², drawn from a hash of (frame, pixel); 0 below
//! 0.4 m, beyond 6 m and where the ray meets the surface at more than 75° from its normal.
//! With [`DepthSensor::Stereo`] the caster hands true depths and hole probabilities to
//! [`StereoModel::measure`] instead (flying pixels need a pixel's neighbours). Colour and ids
//! are exact.

use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use super::config::DepthSensor;
use glam::Mat3;

use super::geometry::{Part, Prepared, Shape, V3, mat3_from_rows, nudge};
use super::lighting::Shader;
use super::shadow::{CubeMap, Face, SHADOW_MAP_PX, ShadowMaps};
use super::stereo::{StereoModel, hole_probability};
use super::texture::{FACE_FRONT, Material, Pattern, TextureBank};
use crate::rng::mix64;
use crate::source::{Intrinsics, WorldFromCamera};

mod tiles;

/// Side of an image tile, pixels.
const TILE: usize = 8;
/// Corners closer to the camera plane than this make a part's projection unbounded.
const NEAR_M: f32 = 0.01;
/// Exposure applied to albedo × irradiance before quantising.
const EXPOSURE: f32 = 1.15;

/// The depth sensor's limits and noise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthModel {
    /// Closer than this reads 0, metres.
    pub min_m: f32,
    /// Farther than this reads 0, metres.
    pub max_m: f32,
    /// Noise σ at 1 m, metres (grows with the square of the depth).
    pub sigma_at_1m_m: f32,
    /// Incidence angles (ray vs. normal) above this read 0, radians.
    pub max_incidence_rad: f32,
}

impl Default for DepthModel {
    fn default() -> Self {
        Self { min_m: 0.4, max_m: 6.0, sigma_at_1m_m: 0.0015, max_incidence_rad: 75f32.to_radians() }
    }
}

/// Output buffers of one frame: RGB8, u16-LE depth (millimetres), u16 object ids.
pub struct Targets<'a> {
    /// `width*height*3` bytes.
    pub color: &'a mut [u8],
    /// `width*height*2` bytes.
    pub depth: &'a mut [u8],
    /// `width*height` ids.
    pub ids: &'a mut [u16],
}

/// Everything that stays fixed for a run: image size, camera model, room, textures, lights,
/// the static parts.
pub struct Renderer {
    width: usize,
    height: usize,
    /// fx, fy, cx, cy.
    k: [f32; 4],
    room: V3,
    room_materials: [Material; 6],
    bank: TextureBank,
    shader: Shader,
    parts: Vec<Part>,
    depth: DepthModel,
    sensor: DepthSensor,
    stereo: StereoModel,
    threads: usize,
}

impl std::fmt::Debug for Renderer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Renderer")
            .field("width", &self.width)
            .field("height", &self.height)
            .field("parts", &self.parts.len())
            .field("threads", &self.threads)
            .finish_non_exhaustive()
    }
}

/// An image to cast rays for: its size and pinhole model (the camera's, or a lamp's cube face).
#[derive(Debug, Clone, Copy)]
struct View {
    width: usize,
    height: usize,
    /// fx, fy, cx, cy.
    k: [f32; 4],
}

/// One frame's camera in `f32`: rotation (world_from_camera: its columns are the camera's x,
/// y, z axes in the world) and centre.
#[derive(Debug, Clone, Copy)]
struct Cam {
    r: Mat3,
    o: V3,
}

/// The per-frame tile grid: for tile `t`, `entries[start[t]..start[t + 1]]` are
/// `(nearest depth, prepared part)` sorted by depth.
struct Bins {
    tiles_x: usize,
    start: Vec<u32>,
    entries: Vec<(f32, u32)>,
}

/// The stereo model's inputs of one tile row: true z-depths and hole probabilities.
type StereoRows<'a> = (&'a mut [f32], &'a mut [u8]);

/// One tile row of the output: its index, its colour, depth and id rows, and for the stereo
/// sensor its true depths and hole probabilities (then the depth row is left alone).
type Band<'a> = (usize, &'a mut [u8], &'a mut [u8], &'a mut [u16], Option<StereoRows<'a>>);

/// What a ray hit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// Ray parameter (z-depth for camera rays), metres.
    pub t: f32,
    /// Object id.
    pub id: u16,
}

/// Default worker threads: the machine's parallelism, at most 4.
pub fn default_threads() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get()).clamp(1, 4)
}

impl Renderer {
    /// A renderer of `width × height` images.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        width: usize,
        height: usize,
        k: Intrinsics,
        room: V3,
        room_materials: [Material; 6],
        bank: TextureBank,
        shader: Shader,
        parts: Vec<Part>,
    ) -> Self {
        Self {
            width,
            height,
            k: [k.fx_px as f32, k.fy_px as f32, k.cx_px as f32, k.cy_px as f32],
            room,
            room_materials,
            bank,
            shader,
            parts,
            depth: DepthModel::default(),
            sensor: DepthSensor::Kinect,
            stereo: StereoModel::default(),
            threads: default_threads(),
        }
    }

    /// Worker threads per frame (1 = render on the calling thread only).
    pub fn set_threads(&mut self, threads: usize) {
        self.threads = threads.max(1);
    }

    /// Worker threads per frame.
    pub fn threads(&self) -> usize {
        self.threads
    }

    /// The static parts.
    pub fn parts(&self) -> &[Part] {
        &self.parts
    }

    /// The Kinect-like sensor model.
    pub fn depth_model(&self) -> DepthModel {
        self.depth
    }

    /// Which depth sensor renders depth.
    pub fn set_depth_sensor(&mut self, sensor: DepthSensor) {
        self.sensor = sensor;
    }

    /// Which depth sensor renders depth.
    pub fn depth_sensor(&self) -> DepthSensor {
        self.sensor
    }

    /// The stereo sensor model.
    pub fn stereo_model(&self) -> StereoModel {
        self.stereo
    }

    /// The valid range `(min, max)` of the selected sensor, metres.
    pub fn depth_range_m(&self) -> (f32, f32) {
        match self.sensor {
            DepthSensor::Kinect => (self.depth.min_m, self.depth.max_m),
            DepthSensor::Stereo => (self.stereo.min_m, self.stereo.max_m),
        }
    }

    fn view(&self) -> View {
        View { width: self.width, height: self.height, k: self.k }
    }

    /// The parts `view` from `cam` can see, prepared for its rays, and its tile grid.
    fn prepare(&self, view: &View, cam: &Cam, dynamic: &[Part]) -> (Vec<Prepared>, Bins) {
        let total = self.parts.len() + dynamic.len();
        let mut prepared = Vec::with_capacity(total);
        let mut rects = Vec::with_capacity(total);
        for i in 0..total as u32 {
            let part = part_at(&self.parts, dynamic, i);
            if let Some((rect, zmin)) = Self::project(view, cam, part) {
                rects.push((rect, zmin, prepared.len() as u32));
                prepared.push(Prepared::new(i, part, cam.o));
            }
        }
        (prepared, Self::bin(view, &rects))
    }

    /// Casts shadows from every lamp that is on ([`super::shadow`]): draws the static scene's
    /// depth into a cube map around each, once (six faces of [`SHADOW_MAP_PX`]² rays per lamp,
    /// faces shared between the worker threads). `false` turns shadows off again.
    pub fn set_shadows(&mut self, on: bool) {
        if !on {
            self.shader.set_shadows(None);
            return;
        }
        let n = SHADOW_MAP_PX;
        let view = View {
            width: n,
            height: n,
            k: [n as f32 / 2.0, n as f32 / 2.0, (n as f32 - 1.0) / 2.0, (n as f32 - 1.0) / 2.0],
        };
        let lamps = self.shader.point_lights();
        let jobs: Vec<(usize, usize, V3)> =
            lamps.iter().flat_map(|&(k, o)| (0..6).map(move |f| (k, f, o))).collect();
        let results: Vec<Mutex<Vec<f32>>> = jobs.iter().map(|_| Mutex::new(Vec::new())).collect();
        let next = AtomicUsize::new(0);
        let work = || {
            loop {
                let j = next.fetch_add(1, Ordering::Relaxed);
                let Some(&(_, f, o)) = jobs.get(j) else { break };
                let cam = Cam { r: Face::new(f).rotation(), o };
                let depths = self.depth_view(&view, &cam);
                if let Ok(mut slot) = results[j].lock() {
                    *slot = depths;
                }
            }
        };
        let helpers = self.threads.min(jobs.len()).saturating_sub(1);
        std::thread::scope(|s| {
            for _ in 0..helpers {
                // A thread that cannot start only leaves more faces for the others.
                let _ = std::thread::Builder::new().name("vigil-shadow".into()).spawn_scoped(s, work);
            }
            work();
        });
        let mut maps = ShadowMaps { lights: vec![None; self.shader.light_count()] };
        let mut results = results.into_iter().map(|m| m.into_inner().unwrap_or_default());
        for &(k, o) in &lamps {
            let faces: Vec<Vec<f32>> = results.by_ref().take(6).collect();
            maps.lights[k] = Some(CubeMap { origin: o, faces });
        }
        self.shader.set_shadows(Some(maps));
    }

    /// Whether shadows are cast.
    pub fn has_shadows(&self) -> bool {
        self.shader.has_shadows()
    }

    /// Each lamp that is on with the lit fraction its shadow map gives the point `p` of unit
    /// normal `n` (1 everywhere without shadows): how the shading sees the shadows, for checks
    /// against rays cast by brute force.
    pub fn lamp_visibility(&self, p: V3, n: V3) -> Vec<(V3, f32)> {
        self.shader.point_lights().into_iter().map(|(k, o)| (o, self.shader.visibility(k, p, n))).collect()
    }

    /// The z-depth of the nearest static surface (parts or room) through every pixel of `view`
    /// from `cam`, metres, row-major.
    fn depth_view(&self, view: &View, cam: &Cam) -> Vec<f32> {
        let (prepared, bins) = self.prepare(view, cam, &[]);
        let [fx, fy, cx, cy] = view.k;
        let r = &cam.r;
        let mut out = vec![0f32; view.width * view.height];
        for v in 0..view.height {
            let base = row_base(r, (v as f32 - cy) / fy);
            for u in 0..view.width {
                let (d, inv) = ray(r, base, (u as f32 - cx) / fx);
                let t = (v / TILE) * bins.tiles_x + u / TILE;
                let list = &bins.entries[bins.start[t] as usize..bins.start[t + 1] as usize];
                out[v * view.width + u] = nearest(list, &prepared, d, inv, self.room_exit(cam.o, d).0).0;
            }
        }
        out
    }

    fn cam(pose: &WorldFromCamera) -> Cam {
        Cam { r: mat3_from_rows(pose.rotation_rows()), o: V3::from(pose.translation_m().map(|v| v as f32)) }
    }

    /// Renders the view from `pose` with the static parts plus `dynamic` ones (people);
    /// `noise_key` seeds the depth noise of this frame. Buffers must match the image size.
    pub fn render(&self, pose: &WorldFromCamera, dynamic: &[Part], noise_key: u64, out: Targets<'_>) {
        let cam = Self::cam(pose);
        let (prepared, bins) = self.prepare(&self.view(), &cam, dynamic);

        let (w, h) = (self.width, self.height);
        let n = (w * h).min(out.color.len() / 3).min(out.depth.len() / 2).min(out.ids.len());
        let rows = n / w.max(1);
        let stereo = self.sensor == DepthSensor::Stereo && rows > 0;
        let (mut z, mut holes) =
            if stereo { (vec![0f32; rows * w], vec![0u8; rows * w]) } else { Default::default() };
        let mut stereo_rows: Vec<Option<StereoRows<'_>>> = if stereo {
            z.chunks_mut(TILE * w).zip(holes.chunks_mut(TILE * w)).map(Some).collect()
        } else {
            Vec::new()
        };
        let bands: Vec<Mutex<Option<Band<'_>>>> = out.color[..rows * w * 3]
            .chunks_mut(TILE * w * 3)
            .zip(out.depth[..rows * w * 2].chunks_mut(TILE * w * 2))
            .zip(out.ids[..rows * w].chunks_mut(TILE * w))
            .enumerate()
            .map(|(ty, ((c, d), i))| {
                Mutex::new(Some((ty, c, d, i, stereo_rows.get_mut(ty).and_then(Option::take))))
            })
            .collect();
        let next = AtomicUsize::new(0);
        let work = || {
            loop {
                let k = next.fetch_add(1, Ordering::Relaxed);
                let Some(slot) = bands.get(k) else { break };
                let job = slot.lock().ok().and_then(|mut g| g.take());
                if let Some((ty, c, d, i, st)) = job {
                    self.band(ty, &cam, &prepared, dynamic, &bins, noise_key, c, d, i, st);
                }
            }
        };
        let helpers = self.threads.min(bands.len()).saturating_sub(1);
        std::thread::scope(|s| {
            for _ in 0..helpers {
                // A thread that cannot start only leaves more bands for the others.
                let _ = std::thread::Builder::new().name("vigil-render".into()).spawn_scoped(s, work);
            }
            work();
        });
        drop(bands);
        if stereo {
            self.stereo.measure(self.k[0], w, &z, &holes, noise_key, &mut out.depth[..rows * w * 2]);
        }
    }

    /// The room's exit point along `d` from inside: `(t, face)`, faces 0..6 = west, east,
    /// south, north walls, floor, ceiling.
    #[inline]
    fn room_exit(&self, o: V3, d: V3) -> (f32, usize) {
        let room = self.room;
        let (gx, ax) = if d.x > 0.0 { (room.x - o.x, d.x) } else { (o.x, -d.x) };
        let (gy, ay) = if d.y > 0.0 { (room.y - o.y, d.y) } else { (o.y, -d.y) };
        let (gz, az) = if d.z > 0.0 { (room.z - o.z, d.z) } else { (o.z, -d.z) };
        // Distances along each axis are gap / |d|: compare cross-multiplied, divide once.
        let (mut face, mut gap, mut ad) = (usize::from(d.x > 0.0), gx, ax);
        if gy * ad < gap * ay {
            (face, gap, ad) = (2 + usize::from(d.y > 0.0), gy, ay);
        }
        if gz * ad < gap * az {
            (face, gap, ad) = (4 + usize::from(d.z > 0.0), gz, az);
        }
        (gap / ad, face)
    }

    #[allow(clippy::too_many_arguments)]
    fn band(
        &self,
        ty: usize,
        cam: &Cam,
        prepared: &[Prepared],
        dynamic: &[Part],
        bins: &Bins,
        noise_key: u64,
        color: &mut [u8],
        depth: &mut [u8],
        ids: &mut [u16],
        mut stereo: Option<StereoRows<'_>>,
    ) {
        let (w, [fx, fy, cx, cy]) = (self.width, self.k);
        let r = &cam.r;
        let rows = ids.len() / w.max(1);
        let max_incidence =
            if stereo.is_some() { self.stereo.max_incidence_rad } else { self.depth.max_incidence_rad };
        let cos2_max = max_incidence.cos().powi(2);
        for row in 0..rows {
            let v = ty * TILE + row;
            let base = row_base(r, (v as f32 - cy) / fy);
            for tx in 0..bins.tiles_x {
                let t = ty * bins.tiles_x + tx;
                let list = &bins.entries[bins.start[t] as usize..bins.start[t + 1] as usize];
                for u in tx * TILE..((tx + 1) * TILE).min(w) {
                    let (d, inv) = ray(r, base, (u as f32 - cx) / fx);
                    let (room_t, face) = self.room_exit(cam.o, d);
                    let (best_t, best) = nearest(list, prepared, d, inv, room_t);
                    let p = cam.o + d * best_t;
                    let (n, albedo, id, shiny) = if best == u32::MAX {
                        let (n, albedo, id) = self.room_surface(face, p);
                        (n, albedo, id, false)
                    } else {
                        let pr = &prepared[best as usize];
                        let part = part_at(&self.parts, dynamic, pr.index);
                        let q = pr.origin + pr.to_local(d) * best_t;
                        let (nl, uv, f) = pr.surface(q);
                        let size = face_size(part, f);
                        let shiny = matches!(part.material.pattern, Pattern::Screen | Pattern::Window);
                        (pr.to_world(nl), self.bank.albedo(&part.material, f, uv, size), part.object, shiny)
                    };
                    let e = self.shader.irradiance(p, n);
                    let i = row * w + u;
                    color[3 * i] = (albedo[0] * e.x * EXPOSURE * 255.0) as u8;
                    color[3 * i + 1] = (albedo[1] * e.y * EXPOSURE * 255.0) as u8;
                    color[3 * i + 2] = (albedo[2] * e.z * EXPOSURE * 255.0) as u8;
                    ids[i] = id;
                    let dn = d.dot(n);
                    let grazing = dn * dn < cos2_max * d.dot(d);
                    if let Some((zs, hs)) = stereo.as_mut() {
                        zs[i] = if grazing { 0.0 } else { best_t };
                        hs[i] = hole_probability(albedo, shiny);
                        continue;
                    }
                    let units = if grazing || best_t < self.depth.min_m || best_t > self.depth.max_m {
                        0
                    } else {
                        let h = mix64(noise_key ^ ((v * w + u) as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15));
                        // Irwin-Hall of four 16-bit uniforms, scaled to unit variance.
                        let s =
                            ((h & 0xffff) + ((h >> 16) & 0xffff) + ((h >> 32) & 0xffff) + (h >> 48)) as f32;
                        let g = (s / 65536.0 - 2.0) * 1.732_050_8;
                        let z = best_t + self.depth.sigma_at_1m_m * best_t * best_t * g;
                        (z * 1000.0).round().clamp(1.0, 65535.0) as u16
                    };
                    let le = units.to_le_bytes();
                    depth[2 * i] = le[0];
                    depth[2 * i + 1] = le[1];
                }
            }
        }
    }

    /// Normal, albedo and id of room face `face` at `p`.
    #[inline]
    fn room_surface(&self, face: usize, p: V3) -> (V3, [f32; 3], u16) {
        let axis = face / 2;
        let mut n = V3::ZERO;
        n[axis] = if face % 2 == 1 { -1.0 } else { 1.0 };
        let room = self.room;
        let (uv, size) = match axis {
            0 => ([p.y, p.z], [room.y, room.z]),
            1 => ([p.x, p.z], [room.x, room.z]),
            _ => ([p.x, p.y], [room.x, room.y]),
        };
        let albedo = self.bank.albedo(&self.room_materials[face], FACE_FRONT, uv, size);
        (n, albedo, face as u16 + 1)
    }

    /// The first hit along `o + t d` by testing every part (no acceleration): the reference
    /// the binned caster is tested against.
    pub fn cast_brute(&self, o: V3, d: V3, dynamic: &[Part]) -> Hit {
        let d = d.map(nudge);
        let inv = d.recip();
        let (mut t, face) = self.room_exit(o, d);
        let mut id = face as u16 + 1;
        for (i, p) in self.parts.iter().chain(dynamic).enumerate() {
            let th = Prepared::new(i as u32, p, o).hit(d, inv);
            if th < t {
                t = th;
                id = p.object;
            }
        }
        Hit { t, id }
    }
}

/// Direction = R · (xn, yn, 1): the part not depending on xn (`R_y · yn + R_z`, columns of
/// `R`), once per image row.
#[inline]
fn row_base(r: &Mat3, yn: f32) -> V3 {
    r.y_axis * yn + r.z_axis
}

/// The ray through normalised column `xn` of a row with [`row_base`] `base` (`R_x · xn +
/// base`), and its inverse.
#[inline]
fn ray(r: &Mat3, base: V3, xn: f32) -> (V3, V3) {
    let d = (r.x_axis * xn + base).map(nudge);
    (d, d.recip())
}

/// The nearest hit along `d` of a tile's parts (sorted by nearest depth), starting from the
/// room's `t`: `(t, prepared index)`, `u32::MAX` when the room is nearest.
#[inline]
fn nearest(list: &[(f32, u32)], prepared: &[Prepared], d: V3, inv: V3, room_t: f32) -> (f32, u32) {
    let (mut best_t, mut best) = (room_t, u32::MAX);
    for &(zmin, k) in list {
        if zmin >= best_t {
            break;
        }
        let t = prepared[k as usize].hit(d, inv);
        if t < best_t {
            best_t = t;
            best = k;
        }
    }
    (best_t, best)
}

/// Part `i` of the frame: the static parts, then the dynamic ones.
#[inline]
fn part_at<'a>(statics: &'a [Part], dynamic: &'a [Part], i: u32) -> &'a Part {
    let i = i as usize;
    if i < statics.len() { &statics[i] } else { &dynamic[i - statics.len()] }
}

/// Size `(width, height)` of face `f` of `part`, metres, matching `Prepared::surface`'s uv.
fn face_size(part: &Part, f: u8) -> [f32; 2] {
    let h = part.half;
    match (part.shape, f / 2) {
        (Shape::Box, 0) => [2.0 * h[1], 2.0 * h[2]],
        (Shape::Box, 1) => [2.0 * h[0], 2.0 * h[2]],
        (Shape::Box, _) => [2.0 * h[0], 2.0 * h[1]],
        (Shape::Cylinder, 2) => [2.0 * h[0], 2.0 * h[1]],
        (Shape::Cylinder, _) => [std::f32::consts::TAU * h[0], 2.0 * h[2]],
    }
}
