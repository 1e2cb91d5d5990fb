//! The world's only shapes: boxes and vertical cylinders, each turned about world z (yaw), and
//! their ray intersections.
//!
//! Every piece of furniture, every small thing and every person is a handful of these
//! [`Part`]s, so the caster needs exactly two intersection routines. Geometry is `f32`: the
//! rooms are a few metres across, where `f32` resolves ~0.5 µm, far below the depth noise.
//! Intersections work in the part's local frame (origin at the part's centre, axes turned by
//! the yaw), where a box is an axis-aligned slab test and a cylinder a 2-D quadratic.

use super::texture::Material;

/// A 3-vector of metres or a direction.
pub type V3 = [f32; 3];

/// `a + b`.
#[inline]
pub fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

/// `a - b`.
#[inline]
pub fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// `a * k`.
#[inline]
pub fn scale(a: V3, k: f32) -> V3 {
    [a[0] * k, a[1] * k, a[2] * k]
}

/// Dot product.
#[inline]
pub fn dot(a: V3, b: V3) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// `a` scaled to unit length (zero stays zero).
#[inline]
pub fn normalize(a: V3) -> V3 {
    let n = dot(a, a).sqrt();
    if n > 0.0 { scale(a, 1.0 / n) } else { a }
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
    /// A vertical cylinder of radius `half[0]` (`half[1]` equal) and half height `half[2]`.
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
        let hx = c * h[0] + s * h[1];
        let hy = s * h[0] + c * h[1];
        let e = [hx, hy, h[2]];
        (sub(self.centre, e), add(self.centre, e))
    }

    /// The eight corners of the part's local box (a cylinder's axis-aligned bounding box) in
    /// the world.
    pub fn corners(&self) -> [V3; 8] {
        let (s, c) = if self.shape == Shape::Cylinder { (0.0, 1.0) } else { self.yaw.sin_cos() };
        let h = self.half;
        let mut out = [[0.0; 3]; 8];
        for (k, o) in out.iter_mut().enumerate() {
            let lx = if k & 1 == 0 { -h[0] } else { h[0] };
            let ly = if k & 2 == 0 { -h[1] } else { h[1] };
            let lz = if k & 4 == 0 { -h[2] } else { h[2] };
            *o = [self.centre[0] + c * lx - s * ly, self.centre[1] + s * lx + c * ly, self.centre[2] + lz];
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
        let w = sub(camera, part.centre);
        Self {
            index,
            shape: part.shape,
            cs: [c, s],
            axis_aligned,
            origin: [c * w[0] + s * w[1], -s * w[0] + c * w[1], w[2]],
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
            [c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2]]
        }
    }

    /// A local direction (a normal) in the world frame.
    #[inline]
    pub fn to_world(&self, n: V3) -> V3 {
        if self.axis_aligned {
            n
        } else {
            let [c, s] = self.cs;
            [c * n[0] - s * n[1], s * n[0] + c * n[1], n[2]]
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
                    [1.0 / nudge(dl[0]), 1.0 / nudge(dl[1]), inv[2]]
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
                let r =
                    [q[0].abs() / h[0].max(1e-6), q[1].abs() / h[1].max(1e-6), q[2].abs() / h[2].max(1e-6)];
                let a = if r[0] >= r[1] && r[0] >= r[2] {
                    0
                } else if r[1] >= r[2] {
                    1
                } else {
                    2
                };
                let sign = if q[a] < 0.0 { -1.0 } else { 1.0 };
                let mut n = [0.0; 3];
                n[a] = sign;
                let (u, v) = match a {
                    0 => (q[1] + h[1], q[2] + h[2]),
                    1 => (q[0] + h[0], q[2] + h[2]),
                    _ => (q[0] + h[0], q[1] + h[1]),
                };
                let face = (2 * a + usize::from(sign > 0.0)) as u8;
                (n, [u, v], face)
            }
            Shape::Cylinder => {
                if q[2].abs() >= h[2] * 0.9999 && (q[0] * q[0] + q[1] * q[1]) < h[0] * h[0] * 0.9999 {
                    let sign = if q[2] < 0.0 { -1.0 } else { 1.0 };
                    let face = if sign > 0.0 { 5 } else { 4 };
                    ([0.0, 0.0, sign], [q[0] + h[0], q[1] + h[1]], face)
                } else {
                    let n = normalize([q[0], q[1], 0.0]);
                    let angle = q[1].atan2(q[0]);
                    ([n[0], n[1], 0.0], [(angle + std::f32::consts::PI) * h[0], q[2] + h[2]], 0)
                }
            }
        }
    }
}

/// Slab test from outside: entry parameter of the ray `o + t d` (`inv = 1/d`) into the box
/// `|x| <= h`, or infinity.
#[inline]
fn box_entry(o: V3, inv: V3, h: V3) -> f32 {
    let tx0 = (-h[0] - o[0]) * inv[0];
    let tx1 = (h[0] - o[0]) * inv[0];
    let ty0 = (-h[1] - o[1]) * inv[1];
    let ty1 = (h[1] - o[1]) * inv[1];
    let tz0 = (-h[2] - o[2]) * inv[2];
    let tz1 = (h[2] - o[2]) * inv[2];
    let near = tx0.min(tx1).max(ty0.min(ty1)).max(tz0.min(tz1));
    let far = tx0.max(tx1).min(ty0.max(ty1)).min(tz0.max(tz1));
    if near <= far && near > 0.0 { near } else { f32::INFINITY }
}

/// Entry parameter into the vertical cylinder `x² + y² <= r², |z| <= hz`, or infinity.
#[inline]
fn cylinder_entry(o: V3, d: V3, inv_dz: f32, h: V3) -> f32 {
    let r = h[0];
    let mut best = f32::INFINITY;
    // Side.
    let a = d[0] * d[0] + d[1] * d[1];
    if a > 1e-12 {
        let b = o[0] * d[0] + o[1] * d[1];
        let c = o[0] * o[0] + o[1] * o[1] - r * r;
        let disc = b * b - a * c;
        if disc >= 0.0 && c > 0.0 {
            let t = (-b - disc.sqrt()) / a;
            if t > 0.0 && (o[2] + t * d[2]).abs() <= h[2] {
                best = t;
            }
        }
    }
    // Caps: the one facing the ray.
    let zc = if o[2] > h[2] {
        h[2]
    } else if o[2] < -h[2] {
        -h[2]
    } else {
        return best;
    };
    let t = (zc - o[2]) * inv_dz;
    if t > 0.0 && t < best {
        let x = o[0] + t * d[0];
        let y = o[1] + t * d[1];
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

    fn part(shape: Shape, centre: V3, half: V3, yaw: f32) -> Part {
        Part { shape, centre, half, yaw, material: Material::plain([1.0, 1.0, 1.0]), object: 1 }
    }

    fn cast(p: &Part, o: V3, d: V3) -> f32 {
        let d = [nudge(d[0]), nudge(d[1]), nudge(d[2])];
        let inv = [1.0 / d[0], 1.0 / d[1], 1.0 / d[2]];
        Prepared::new(0, p, o).hit(d, inv)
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
        let p = Prepared::new(0, &b, [0.0, 0.1, 0.0]);
        let d = [1.0, 0.0, 0.0];
        let t = cast(&b, [0.0, 0.1, 0.0], d);
        let q = add(p.origin, scale(p.to_local(d), t));
        let (n, _, _) = p.surface(q);
        let nw = p.to_world(n);
        assert!(nw[0] < -0.7 && nw[1] > 0.7, "{nw:?}");
        let (lo, hi) = b.aabb();
        assert!((hi[0] - lo[0] - 2f32.sqrt()).abs() < 1e-5);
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
