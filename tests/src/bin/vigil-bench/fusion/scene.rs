//! The `fusion` benchmark's world: a long warehouse aisle (floor, ceiling, two walls) lined
//! with axis-aligned boxes — cardboard boxes, cabinets, pallets, posters (thin boxes on the
//! walls) and unqueried clutter — and a camera walking down it, swaying and looking left and
//! right, as a patrol robot's head camera would. Everything is analytic and deterministic
//! (seeded hashes, no global RNG), so two runs fuse the same bytes.
//!
//! World frame: x along the aisle, y to the left, z up; the floor is z = 0. The camera is the
//! usual optical frame (x right, y down, z forward), `world_from_camera` like the agent's.
//! Depth is the optical-axis distance in millimetres with a Kinect-like noise model
//! (σ = 1.2 mm + 1.9 mm·(z − 0.4 m)², Nguyen et al. 2012), 1 % dropouts and no return beyond
//! 8 m.

use ipc_types::geometry::Intrinsics;
use ipc_types::geometry::WorldFromCamera;
use ipc_types::rng::splitmix64;

/// Image width, pixels.
pub const WIDTH_PX: u32 = 640;
/// Image height, pixels.
pub const HEIGHT_PX: u32 = 480;
/// A Kinect-like VGA camera (the TUM RGB-D default intrinsics).
pub const INTRINSICS: Intrinsics = Intrinsics { fx_px: 525.0, fy_px: 525.0, cx_px: 319.5, cy_px: 239.5 };
/// The depth sensor returns nothing beyond this range.
const SENSOR_MAX_M: f64 = 8.0;

/// The queries, in query-set order; a box's `query` indexes this.
pub const QUERIES: [&str; 4] = ["cardboard box", "cabinet", "poster", "pallet"];

/// Hash of three words (order matters).
pub fn hash3(a: u64, b: u64, c: u64) -> u64 {
    splitmix64(a ^ splitmix64(b ^ splitmix64(c)))
}

/// The top 53 bits of `h` as a number in [0, 1).
pub fn unit(h: u64) -> f64 {
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// A small sequential generator for the layout.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(1);
        splitmix64(self.0)
    }

    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * unit(self.next())
    }
}

/// One axis-aligned box of the scene.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SceneBox {
    /// Lower corner, world metres.
    pub min_m: [f64; 3],
    /// Upper corner, world metres.
    pub max_m: [f64; 3],
    /// Index into [`QUERIES`] of what a detector calls it; `None` for clutter.
    pub query: Option<usize>,
}

/// The aisle.
#[derive(Debug, Clone)]
pub struct Scene {
    /// Length along x, metres.
    pub length_m: f64,
    /// Width along y (walls at ±width/2), metres.
    pub width_m: f64,
    /// Ceiling height, metres.
    pub height_m: f64,
    /// Everything standing in it.
    pub boxes: Vec<SceneBox>,
}

/// One rendered frame: depth and, per pixel, which box it sees (0 = floor, walls, ceiling;
/// `i + 1` = `boxes[i]`).
#[derive(Debug, Default)]
pub struct Render {
    /// Depth, millimetres, row-major (0 = no return).
    pub depth_mm: Vec<u16>,
    /// Box seen per pixel.
    pub object: Vec<u32>,
    /// Ray parameter of the nearest hit (scratch).
    t: Vec<f64>,
}

impl Scene {
    /// A deterministic aisle of `length_m`: along each wall a sequence of box stacks,
    /// cabinets, pallets, clutter and gaps; posters on both walls.
    pub fn aisle(length_m: f64, seed: u64) -> Self {
        let (width_m, height_m) = (3.2, 2.8);
        let mut rng = Rng(splitmix64(seed));
        let mut boxes = Vec::new();
        for side in [1.0f64, -1.0] {
            let wall = side * width_m / 2.0;
            // `inward(d0, d1)`: the y interval from d0 to d1 metres away from this wall.
            let inward = |d0: f64, d1: f64| {
                let (a, b) = (wall - side * d0, wall - side * d1);
                (a.min(b), a.max(b))
            };
            let mut x = rng.range(0.6, 1.2);
            while x < length_m - 1.0 {
                let kind = rng.range(0.0, 1.0);
                let used = if kind < 0.24 {
                    // A stack of 1–3 cardboard boxes.
                    let s = rng.range(0.3, 0.55);
                    let off = rng.range(0.02, 0.15);
                    let (y0, y1) = inward(off, off + s);
                    boxes.push(SceneBox { min_m: [x, y0, 0.0], max_m: [x + s, y1, s], query: Some(0) });
                    let mut top = s;
                    for _ in 0..(rng.next() % 3) {
                        let t = rng.range(0.25, s.max(0.3));
                        let dx = rng.range(0.0, (s - t).max(0.0));
                        let (y0, y1) = inward(off + 0.02, off + 0.02 + t);
                        boxes.push(SceneBox {
                            min_m: [x + dx, y0, top],
                            max_m: [x + dx + t, y1, top + t],
                            query: Some(0),
                        });
                        top += t;
                    }
                    s + rng.range(0.1, 0.4)
                } else if kind < 0.48 {
                    // A cabinet against the wall.
                    let w = rng.range(0.5, 1.0);
                    let (y0, y1) = inward(0.0, rng.range(0.4, 0.6));
                    let h = rng.range(1.1, 2.0);
                    boxes.push(SceneBox { min_m: [x, y0, 0.0], max_m: [x + w, y1, h], query: Some(1) });
                    w + rng.range(0.05, 0.3)
                } else if kind < 0.72 {
                    // A pallet, sometimes with an unqueried load on it.
                    let off = rng.range(0.03, 0.12);
                    let (y0, y1) = inward(off, off + 0.8);
                    boxes.push(SceneBox { min_m: [x, y0, 0.0], max_m: [x + 1.2, y1, 0.144], query: Some(3) });
                    if rng.range(0.0, 1.0) < 0.3 {
                        let (y0, y1) = inward(off + 0.1, off + 0.7);
                        let h = rng.range(0.4, 0.9);
                        boxes.push(SceneBox {
                            min_m: [x + 0.1, y0, 0.144],
                            max_m: [x + 1.1, y1, 0.144 + h],
                            query: None,
                        });
                    }
                    1.2 + rng.range(0.1, 0.4)
                } else if kind < 0.86 {
                    // Clutter no query names (a bin, a crate).
                    let s = rng.range(0.4, 0.7);
                    let (y0, y1) = inward(0.05, 0.05 + s);
                    let h = rng.range(0.4, 1.0);
                    boxes.push(SceneBox { min_m: [x, y0, 0.0], max_m: [x + s, y1, h], query: None });
                    s + rng.range(0.1, 0.3)
                } else {
                    rng.range(0.5, 1.5)
                };
                x += used;
            }
            // Posters: thin boxes 8 mm proud of the wall.
            let mut x = rng.range(0.5, 2.0);
            while x < length_m - 1.5 {
                let w = rng.range(0.8, 1.5);
                let h = rng.range(0.6, 1.0);
                let z = rng.range(0.8, 1.5);
                let (y0, y1) = inward(0.0, 0.008);
                boxes.push(SceneBox { min_m: [x, y0, z], max_m: [x + w, y1, z + h], query: Some(2) });
                x += w + rng.range(0.3, 1.4);
            }
        }
        Self { length_m, width_m, height_m, boxes }
    }

    /// Camera poses down the aisle, one every `spacing_m` along x (the agent's keyframe
    /// selection keeps frames ≥ 5 cm or 0.05 rad apart): a lateral sway of ±0.3 m, head height
    /// 1.35 m ± 5 cm, yaw ±0.55 rad (looking at either wall), pitched down 0.3 ± 0.08 rad.
    pub fn camera_path(&self, spacing_m: f64) -> Vec<WorldFromCamera> {
        let tau = std::f64::consts::TAU;
        let (x0, x1) = (0.8, self.length_m - 0.8);
        let n = ((x1 - x0) / spacing_m).floor() as usize + 1;
        (0..n)
            .map(|i| {
                let x = x0 + i as f64 * spacing_m;
                let y = 0.3 * (tau * x / 7.0).sin();
                let z = 1.35 + 0.05 * (tau * x / 3.1).sin();
                let yaw = 0.55 * (tau * x / 4.3).sin();
                let pitch = 0.3 + 0.08 * (tau * x / 2.3).sin();
                camera_pose([x, y, z], yaw, pitch)
            })
            .collect()
    }

    /// Renders depth (with noise seeded by `frame_seed`) and the object seen per pixel.
    pub fn render(&self, pose: &WorldFromCamera, frame_seed: u64, out: &mut Render) {
        let (w, h) = (WIDTH_PX as usize, HEIGHT_PX as usize);
        let r = pose.rotation_rows();
        let o = pose.translation_m();
        let Intrinsics { fx_px, fy_px, cx_px, cy_px } = INTRINSICS;
        let dir = |u: usize, v: usize| {
            let (x, y) = ((u as f64 - cx_px) / fx_px, (v as f64 - cy_px) / fy_px);
            [
                r[0][0] * x + r[0][1] * y + r[0][2],
                r[1][0] * x + r[1][1] * y + r[1][2],
                r[2][0] * x + r[2][1] * y + r[2][2],
            ]
        };
        out.t.clear();
        out.t.resize(w * h, f64::INFINITY);
        out.object.clear();
        out.object.resize(w * h, 0);
        // The aisle itself: the ray leaves the aisle's box through the nearest face.
        let lo = [0.0, -self.width_m / 2.0, 0.0];
        let hi = [self.length_m, self.width_m / 2.0, self.height_m];
        for v in 0..h {
            for u in 0..w {
                let d = dir(u, v);
                let mut t = f64::INFINITY;
                for a in 0..3 {
                    if d[a] > 0.0 {
                        t = t.min((hi[a] - o[a]) / d[a]);
                    } else if d[a] < 0.0 {
                        t = t.min((lo[a] - o[a]) / d[a]);
                    }
                }
                out.t[v * w + u] = t;
            }
        }
        // Boxes, each tested only over its projected bounding rectangle.
        for (bi, b) in self.boxes.iter().enumerate() {
            let mut zmin = f64::INFINITY;
            let mut zmax = f64::NEG_INFINITY;
            let (mut u0, mut u1, mut v0, mut v1) =
                (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
            for c in 0..8 {
                let p = [
                    if c & 1 == 0 { b.min_m[0] } else { b.max_m[0] },
                    if c & 2 == 0 { b.min_m[1] } else { b.max_m[1] },
                    if c & 4 == 0 { b.min_m[2] } else { b.max_m[2] },
                ];
                let q = [p[0] - o[0], p[1] - o[1], p[2] - o[2]];
                // camera = Rᵀ (p − o)
                let pc = [
                    r[0][0] * q[0] + r[1][0] * q[1] + r[2][0] * q[2],
                    r[0][1] * q[0] + r[1][1] * q[1] + r[2][1] * q[2],
                    r[0][2] * q[0] + r[1][2] * q[1] + r[2][2] * q[2],
                ];
                zmin = zmin.min(pc[2]);
                zmax = zmax.max(pc[2]);
                if pc[2] > 0.01 {
                    let (pu, pv) = (fx_px * pc[0] / pc[2] + cx_px, fy_px * pc[1] / pc[2] + cy_px);
                    u0 = u0.min(pu);
                    u1 = u1.max(pu);
                    v0 = v0.min(pv);
                    v1 = v1.max(pv);
                }
            }
            // Depth is linear over the box, so its range is the corners' range.
            if zmax <= 0.01 || zmin > SENSOR_MAX_M {
                continue;
            }
            let (ur, vr) = if zmin > 0.01 {
                let clamp_u = |x: f64| x.clamp(0.0, w as f64) as usize;
                let clamp_v = |x: f64| x.clamp(0.0, h as f64) as usize;
                (
                    (clamp_u(u0.floor()), clamp_u(u1.ceil() + 1.0)),
                    (clamp_v(v0.floor()), clamp_v(v1.ceil() + 1.0)),
                )
            } else {
                ((0, w), (0, h)) // straddles the camera plane: test every pixel
            };
            for v in vr.0..vr.1 {
                for u in ur.0..ur.1 {
                    let d = dir(u, v);
                    let (mut enter, mut exit) = (0.0f64, f64::INFINITY);
                    for a in 0..3 {
                        let inv = 1.0 / d[a];
                        let (t0, t1) = ((b.min_m[a] - o[a]) * inv, (b.max_m[a] - o[a]) * inv);
                        enter = enter.max(t0.min(t1));
                        exit = exit.min(t0.max(t1));
                    }
                    let i = v * w + u;
                    if enter <= exit && enter > 0.0 && enter < out.t[i] {
                        out.t[i] = enter;
                        out.object[i] = bi as u32 + 1;
                    }
                }
            }
        }
        // Depth: the ray parameter is the optical-axis depth (camera-frame direction z = 1).
        out.depth_mm.clear();
        out.depth_mm.extend(out.t.iter().enumerate().map(|(i, &z)| {
            let hsh = hash3(frame_seed, i as u64, 0xD3);
            if !z.is_finite() || z > SENSOR_MAX_M || hsh.is_multiple_of(100) {
                return 0;
            }
            // Four 16-bit uniforms summed: mean 2, variance 1/3 → a unit normal, nearly.
            let g =
                hsh.to_le_bytes().chunks(2).map(|c| f64::from(u16::from_le_bytes([c[0], c[1]]))).sum::<f64>()
                    / 65536.0;
            let g = (g - 2.0) * 3f64.sqrt();
            let sigma = 0.0012 + 0.0019 * (z - 0.4) * (z - 0.4);
            ((z + sigma * g) * 1000.0).round().clamp(1.0, f64::from(u16::MAX)) as u16
        }));
    }
}

/// `world_from_camera` of a camera at `p_world` with heading `yaw` (about z, 0 = along +x) and
/// `pitch` (positive = looking down).
pub fn camera_pose(p_world: [f64; 3], yaw: f64, pitch: f64) -> WorldFromCamera {
    let f = [yaw.cos() * pitch.cos(), yaw.sin() * pitch.cos(), -pitch.sin()];
    let r = [yaw.sin(), -yaw.cos(), 0.0];
    // down = forward × right
    let d = [f[1] * r[2] - f[2] * r[1], f[2] * r[0] - f[0] * r[2], f[0] * r[1] - f[1] * r[0]];
    // Columns: camera x (right), y (down), z (forward) in world coordinates.
    let m = [[r[0], d[0], f[0]], [r[1], d[1], f[1]], [r[2], d[2], f[2]]];
    WorldFromCamera::from_rotation_rows(p_world, &m)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    #[test]
    fn pose_round_trips_through_the_agents_rotation_matrix() {
        for (yaw, pitch) in [(0.0, 0.0), (0.5, 0.3), (-0.55, 0.22), (3.0, -0.4), (-2.5, 1.2)] {
            let pose = camera_pose([1.0, 2.0, 3.0], yaw, pitch);
            let r = pose.rotation_rows();
            // Optical axis (third column) is the heading.
            let f = [yaw.cos() * pitch.cos(), yaw.sin() * pitch.cos(), -f64::sin(pitch)];
            for a in 0..3 {
                assert!((r[a][2] - f[a]).abs() < 1e-12, "yaw {yaw} pitch {pitch}: {r:?}");
            }
            // Image x (right) stays horizontal, image y points down when level.
            assert!(r[2][0].abs() < 1e-12);
        }
        let level = camera_pose([0.0; 3], 0.0, 0.0).rotation_rows();
        assert!((level[2][1] + 1.0).abs() < 1e-12, "image down is world −z");
    }

    #[test]
    fn render_sees_the_floor_at_the_right_depth() {
        let scene = Scene { length_m: 20.0, width_m: 3.2, height_m: 2.8, boxes: Vec::new() };
        // Looking straight down from 1.5 m: the centre pixel sees the floor at 1.5 m.
        let pose = camera_pose([5.0, 0.0, 1.5], 0.0, std::f64::consts::FRAC_PI_2);
        let mut r = Render::default();
        scene.render(&pose, 1, &mut r);
        let (w, h) = (WIDTH_PX as usize, HEIGHT_PX as usize);
        let mut near: Vec<u16> = (0..200).map(|k| r.depth_mm[(h / 2) * w + w / 2 - 100 + k]).collect();
        near.retain(|&d| d != 0);
        near.sort_unstable();
        let median = near[near.len() / 2];
        assert!((i32::from(median) - 1500).abs() <= 3, "{median}");
        // A box under the camera is seen on top, at its height.
        let scene = Scene {
            boxes: vec![SceneBox { min_m: [4.5, -0.5, 0.0], max_m: [5.5, 0.5, 0.5], query: Some(0) }],
            ..scene
        };
        scene.render(&pose, 1, &mut r);
        let centre = (h / 2) * w + w / 2;
        assert_eq!(r.object[centre], 1);
        assert_eq!(r.object[0], 0, "the corner of the image sees the floor beyond the box");
    }

    #[test]
    fn aisle_is_deterministic_and_populated() {
        let a = Scene::aisle(30.0, 7);
        let b = Scene::aisle(30.0, 7);
        assert_eq!(a.boxes, b.boxes);
        for q in 0..QUERIES.len() {
            assert!(a.boxes.iter().filter(|b| b.query == Some(q)).count() >= 5, "query {q}");
        }
        assert!(a.boxes.iter().all(|b| b.min_m[1] >= -1.6 && b.max_m[1] <= 1.6));
        assert!(!a.camera_path(0.05).is_empty());
    }
}
