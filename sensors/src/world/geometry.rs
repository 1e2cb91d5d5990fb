//! The world's only shapes: boxes and vertical cylinders, each turned about world z (yaw), and
//! their ray intersections.
//!
//! Every piece of furniture, every small thing and every person is a handful of these
//! [`Part`]s, so the caster needs exactly two intersection routines. Geometry is `f32`: the
//! rooms are a few metres across, where `f32` resolves ~0.5 µm, far below the depth noise.
//! Intersections work in the part's local frame (origin at the part's centre, axes turned by
//! the yaw), where a box is an axis-aligned slab test and a cylinder a 2-D quadratic.
//!
//! Vectors are glam's scalar [`glam::Vec3`] ([`V3`]; not the SIMD `Vec3A`, whose sums may
//! be reordered) and camera rotations [`glam::Mat3`]: `+`, `-` and `* k` work per component
//! and [`glam::Vec3::dot`] sums `x, y, z` left to right, exactly as the hand-written maths
//! they replaced, so every rendered frame is the same to the last bit. Of those helpers only
//! [`normalize`] stays, for its zero case.

use super::texture::Material;

/// A 3-vector of metres or a direction.
pub type V3 = glam::Vec3;

/// A row-major `f64` rotation (as [`crate::source::WorldFromCamera::rotation_rows`] gives it)
/// in `f32`: its columns are the rotated frame's axes.
pub fn mat3_from_rows(rows: [[f64; 3]; 3]) -> glam::Mat3 {
    glam::Mat3::from_cols_array_2d(&rows.map(|r| r.map(|v| v as f32))).transpose()
}

/// `a` scaled to unit length (zero stays zero, where glam's `normalize` would divide by it).
#[inline]
pub fn normalize(a: V3) -> V3 {
    let n = a.length();
    if n > 0.0 { a * (1.0 / n) } else { a }
}

/// Directions closer to zero than this are nudged, so slab tests never divide by zero.
pub const MIN_DIR: f32 = 1e-9;

/// `v` nudged away from zero (keeps the sign).
#[inline]
pub fn nudge(v: f32) -> f32 {
    if v < MIN_DIR && v > -MIN_DIR { if v < 0.0 { -MIN_DIR } else { MIN_DIR } } else { v }
}

/// Which of the two shapes a part is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Shape {
    /// A box with half extents `half` along its local axes.
    Box,
    /// A vertical cylinder of radius `half.x` (`half.y` equal) and half height `half.z`.
    Cylinder,
}

/// One primitive of the scene, in world coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Part {
    /// Box or cylinder.
    pub shape: Shape,
    /// Centre in the world, metres.
    pub centre: V3,
    /// Half extents along the local axes, metres.
    pub half: V3,
    /// Rotation about world z, radians.
    pub yaw: f32,
    /// What its surface looks like.
    pub material: Material,
    /// Object id written into the id image.
    pub object: u16,
}

impl Part {
    /// The world-space axis-aligned bounding box `(min, max)`.
    pub fn aabb(&self) -> (V3, V3) {
        let yaw = if self.shape == Shape::Cylinder { 0.0 } else { self.yaw };
        let (c, s) = (yaw.cos().abs(), yaw.sin().abs());
        let h = self.half;
        let hx = c * h.x + s * h.y;
        let hy = s * h.x + c * h.y;
        let e = V3::new(hx, hy, h.z);
        (self.centre - e, self.centre + e)
    }

    /// The eight corners of the part's local box (a cylinder's axis-aligned bounding box) in
    /// the world.
    pub fn corners(&self) -> [V3; 8] {
        let (s, c) = if self.shape == Shape::Cylinder { (0.0, 1.0) } else { self.yaw.sin_cos() };
        let h = self.half;
        let mut out = [V3::ZERO; 8];
        for (k, o) in out.iter_mut().enumerate() {
            let lx = if k & 1 == 0 { -h.x } else { h.x };
            let ly = if k & 2 == 0 { -h.y } else { h.y };
            let lz = if k & 4 == 0 { -h.z } else { h.z };
            let ctr = self.centre;
            *o = V3::new(ctr.x + c * lx - s * ly, ctr.y + s * lx + c * ly, ctr.z + lz);
        }
        out
    }
}

/// A part prepared for one camera position: the camera centre in the part's local frame.
#[derive(Debug, Clone, Copy)]
pub struct Prepared {
    /// Index of the part in the frame's part list.
    pub index: u32,
    /// Box or cylinder.
    pub shape: Shape,
    /// `cos(yaw)`, `sin(yaw)`.
    pub cs: [f32; 2],
    /// `yaw == 0`: the local axes are the world axes, no rotation per ray.
    pub axis_aligned: bool,
    /// Camera centre in the local frame.
    pub origin: V3,
    /// Half extents.
    pub half: V3,
}

impl Prepared {
    /// Prepares `part` (number `index`) for rays from `camera` (world).
    pub fn new(index: u32, part: &Part, camera: V3) -> Self {
        let (s, c) = part.yaw.sin_cos();
        let axis_aligned = part.yaw == 0.0;
        let (s, c) = if axis_aligned { (0.0, 1.0) } else { (s, c) };
        let w = camera - part.centre;
        Self {
            index,
            shape: part.shape,
            cs: [c, s],
            axis_aligned,
            origin: V3::new(c * w.x + s * w.y, -s * w.x + c * w.y, w.z),
            half: part.half,
        }
    }

    /// A world direction in the local frame.
    #[inline]
    pub fn to_local(&self, d: V3) -> V3 {
        if self.axis_aligned {
            d
        } else {
            let [c, s] = self.cs;
            V3::new(c * d.x + s * d.y, -s * d.x + c * d.y, d.z)
        }
    }

    /// A local direction (a normal) in the world frame.
    #[inline]
    pub fn to_world(&self, n: V3) -> V3 {
        if self.axis_aligned {
            n
        } else {
            let [c, s] = self.cs;
            V3::new(c * n.x - s * n.y, s * n.x + c * n.y, n.z)
        }
    }

    /// Ray parameter of the first entry into the part, `f32::INFINITY` when missed or when the
    /// camera is inside. `d` is the world direction, `inv` its reciprocal (used as is when the
    /// part is axis-aligned). The parameter is in units of `d`.
    #[inline]
    pub fn hit(&self, d: V3, inv: V3) -> f32 {
        match self.shape {
            Shape::Box => {
                let il = if self.axis_aligned {
                    inv
                } else {
                    let dl = self.to_local(d);
                    V3::new(1.0 / nudge(dl.x), 1.0 / nudge(dl.y), inv.z)
                };
                box_entry(self.origin, il, self.half)
            }
            Shape::Cylinder => cylinder_entry(self.origin, self.to_local(d), inv[2], self.half),
        }
    }

    /// Outward unit normal (local frame) and face coordinates `(u, v)` in metres of the local
    /// hit point `q` on the part's surface: boxes by the face whose slab `q` lies on, cylinder
    /// sides by the angle (arc length) and height.
    pub fn surface(&self, q: V3) -> (V3, [f32; 2], u8) {
        let h = self.half;
        match self.shape {
            Shape::Box => {
                let r = [q.x.abs() / h.x.max(1e-6), q.y.abs() / h.y.max(1e-6), q.z.abs() / h.z.max(1e-6)];
                let a = if r[0] >= r[1] && r[0] >= r[2] {
                    0
                } else if r[1] >= r[2] {
                    1
                } else {
                    2
                };
                let sign = if q[a] < 0.0 { -1.0 } else { 1.0 };
                let mut n = V3::ZERO;
                n[a] = sign;
                let (u, v) = match a {
                    0 => (q.y + h.y, q.z + h.z),
                    1 => (q.x + h.x, q.z + h.z),
                    _ => (q.x + h.x, q.y + h.y),
                };
                let face = (2 * a + usize::from(sign > 0.0)) as u8;
                (n, [u, v], face)
            }
            Shape::Cylinder => {
                if q.z.abs() >= h.z * 0.9999 && (q.x * q.x + q.y * q.y) < h.x * h.x * 0.9999 {
                    let sign = if q.z < 0.0 { -1.0 } else { 1.0 };
                    let face = if sign > 0.0 { 5 } else { 4 };
                    (V3::new(0.0, 0.0, sign), [q.x + h.x, q.y + h.y], face)
                } else {
                    let n = normalize(V3::new(q.x, q.y, 0.0));
                    let angle = q.y.atan2(q.x);
                    (V3::new(n.x, n.y, 0.0), [(angle + std::f32::consts::PI) * h.x, q.z + h.z], 0)
                }
            }
        }
    }
}

/// Slab test from outside: entry parameter of the ray `o + t d` (`inv = 1/d`) into the box
/// `|x| <= h`, or infinity.
#[inline]
fn box_entry(o: V3, inv: V3, h: V3) -> f32 {
    let tx0 = (-h.x - o.x) * inv.x;
    let tx1 = (h.x - o.x) * inv.x;
    let ty0 = (-h.y - o.y) * inv.y;
    let ty1 = (h.y - o.y) * inv.y;
    let tz0 = (-h.z - o.z) * inv.z;
    let tz1 = (h.z - o.z) * inv.z;
    let near = tx0.min(tx1).max(ty0.min(ty1)).max(tz0.min(tz1));
    let far = tx0.max(tx1).min(ty0.max(ty1)).min(tz0.max(tz1));
    if near <= far && near > 0.0 { near } else { f32::INFINITY }
}

/// Entry parameter into the vertical cylinder `x² + y² <= r², |z| <= hz`, or infinity.
#[inline]
fn cylinder_entry(o: V3, d: V3, inv_dz: f32, h: V3) -> f32 {
    let r = h.x;
    let mut best = f32::INFINITY;
    // Side.
    let a = d.x * d.x + d.y * d.y;
    if a > 1e-12 {
        let b = o.x * d.x + o.y * d.y;
        let c = o.x * o.x + o.y * o.y - r * r;
        let disc = b * b - a * c;
        if disc >= 0.0 && c > 0.0 {
            let t = (-b - disc.sqrt()) / a;
            if t > 0.0 && (o.z + t * d.z).abs() <= h.z {
                best = t;
            }
        }
    }
    // Caps: the one facing the ray.
    let zc = if o.z > h.z {
        h.z
    } else if o.z < -h.z {
        -h.z
    } else {
        return best;
    };
    let t = (zc - o.z) * inv_dz;
    if t > 0.0 && t < best {
        let x = o.x + t * d.x;
        let y = o.y + t * d.y;
        if x * x + y * y <= r * r {
            best = t;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::texture::Material;

    fn part(shape: Shape, centre: [f32; 3], half: [f32; 3], yaw: f32) -> Part {
        let (centre, half) = (V3::from(centre), V3::from(half));
        Part { shape, centre, half, yaw, material: Material::plain([1.0, 1.0, 1.0]), object: 1 }
    }

    fn cast(p: &Part, o: [f32; 3], d: [f32; 3]) -> f32 {
        let d = V3::from(d).map(nudge);
        Prepared::new(0, p, V3::from(o)).hit(d, d.recip())
    }

    #[test]
    fn box_hits_front_face() {
        let b = part(Shape::Box, [3.0, 0.0, 0.0], [0.5, 0.5, 0.5], 0.0);
        assert!((cast(&b, [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]) - 2.5).abs() < 1e-6);
        assert!(cast(&b, [0.0, 0.0, 0.0], [-1.0, 0.0, 0.0]).is_infinite());
        assert!(cast(&b, [0.0, 2.0, 0.0], [1.0, 0.0, 0.0]).is_infinite());
        // From inside: invisible.
        assert!(cast(&b, [3.0, 0.0, 0.0], [1.0, 0.0, 0.0]).is_infinite());
    }

    #[test]
    fn yawed_box_and_normals() {
        // A unit cube turned 45°: its corner points at the camera, 0.5·√2 from the centre.
        let b = part(Shape::Box, [3.0, 0.0, 0.0], [0.5, 0.5, 0.5], std::f32::consts::FRAC_PI_4);
        let t = cast(&b, [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]);
        assert!((t - (3.0 - 0.5 * 2f32.sqrt())).abs() < 1e-5, "{t}");
        let p = Prepared::new(0, &b, V3::new(0.0, 0.1, 0.0));
        let d = V3::X;
        let t = cast(&b, [0.0, 0.1, 0.0], d.to_array());
        let q = p.origin + p.to_local(d) * t;
        let (n, _, _) = p.surface(q);
        let nw = p.to_world(n);
        assert!(nw.x < -0.7 && nw.y > 0.7, "{nw:?}");
        let (lo, hi) = b.aabb();
        assert!((hi.x - lo.x - 2f32.sqrt()).abs() < 1e-5);
    }

    #[test]
    fn cylinder_side_and_cap() {
        let c = part(Shape::Cylinder, [2.0, 0.0, 0.5], [0.25, 0.25, 0.5], 0.0);
        assert!((cast(&c, [0.0, 0.0, 0.5], [1.0, 0.0, 0.0]) - 1.75).abs() < 1e-6);
        // From above, straight down onto the cap at z = 1.
        assert!((cast(&c, [2.0, 0.1, 3.0], [0.0, 0.0, -1.0]) - 2.0).abs() < 1e-6);
        assert!(cast(&c, [0.0, 0.3, 0.5], [1.0, 0.0, 0.0]).is_infinite());
        // Over the top.
        assert!(cast(&c, [0.0, 0.0, 1.2], [1.0, 0.0, 0.0]).is_infinite());
    }
}
