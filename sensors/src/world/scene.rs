//! Objects as the world builds them: named, classed groups of parts in their own frame,
//! placed in the room with a position and a yaw, some offering surfaces to put things on.
//!
//! Runs of a site differ by what is done to these objects (added, removed, nudged), so they
//! are kept as placeable specs rather than as flat geometry: moving a mug 4 cm is changing one
//! origin, and the ground truth box comes from the same parts the renderer draws.

use super::geometry::{Part, Shape, V3};
use super::texture::Material;
use crate::classes::{ChangeKind, ObjectClass, ObjectInfo};

/// A part in its object's frame (origin at the object's base centre, z up, front = −y).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocalPart {
    /// Box or cylinder.
    pub shape: Shape,
    /// Centre in the object frame, metres.
    pub centre: V3,
    /// Half extents, metres.
    pub half: V3,
    /// Yaw relative to the object, radians.
    pub yaw: f32,
    /// Surface.
    pub material: Material,
}

/// What kind of surface a [`Support`] is, which decides what may be put on it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SupportKind {
    /// Open floor.
    Floor,
    /// A table, desk or cabinet top.
    Top,
    /// A shelf board (limited headroom).
    Shelf,
    /// A chair or sofa seat.
    Seat,
}

/// A horizontal rectangle things can stand on, in its object's frame (or the world, for
/// floor zones).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Support {
    /// Kind.
    pub kind: SupportKind,
    /// Height of the surface, metres.
    pub z: f32,
    /// Minimum corner (x, y), metres.
    pub min: [f32; 2],
    /// Maximum corner (x, y), metres.
    pub max: [f32; 2],
    /// Free height above the surface, metres.
    pub headroom: f32,
}

/// Which surface an object stands on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Resting {
    /// On the floor, not on a named zone (furniture).
    Floor,
    /// On floor zone `n` of the site.
    FloorZone(usize),
    /// On support `support` of object `object` (indices into the run's object list).
    On {
        /// Supporting object.
        object: usize,
        /// Its support.
        support: usize,
    },
    /// Fixed to a wall (posters, doors, windows).
    Wall,
}

/// One object of a site: what it is, where it is, what it is made of.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectSpec {
    /// Stable name across the runs of a site (`mug-3`).
    pub name: String,
    /// Class.
    pub class: ObjectClass,
    /// For posters: what the picture shows.
    pub depicts: Option<ObjectClass>,
    /// World position of the object frame's origin (its base centre), metres.
    pub origin: V3,
    /// Rotation about world z, radians.
    pub yaw: f32,
    /// Geometry in the object frame.
    pub parts: Vec<LocalPart>,
    /// Surfaces offered to other objects, object frame.
    pub supports: Vec<Support>,
    /// What it stands on.
    pub resting: Resting,
}

impl ObjectSpec {
    /// An object with geometry, at the origin.
    pub fn new(name: String, class: ObjectClass, parts: Vec<LocalPart>, supports: Vec<Support>) -> Self {
        Self {
            name,
            class,
            depicts: None,
            origin: V3::ZERO,
            yaw: 0.0,
            parts,
            supports,
            resting: Resting::Floor,
        }
    }

    /// Object frame → world.
    pub fn to_world(&self, p: V3) -> V3 {
        let (s, c) = self.yaw.sin_cos();
        let o = self.origin;
        V3::new(o.x + c * p.x - s * p.y, o.y + s * p.x + c * p.y, o.z + p.z)
    }

    /// The parts in world coordinates, tagged with `object` id.
    pub fn world_parts(&self, object: u16) -> impl Iterator<Item = Part> + '_ {
        self.parts.iter().map(move |p| Part {
            shape: p.shape,
            centre: self.to_world(p.centre),
            half: p.half,
            yaw: wrap_angle(self.yaw + p.yaw),
            material: p.material,
            object,
        })
    }

    /// Bounds `(min, max)` of all parts in the object frame.
    pub fn local_bounds(&self) -> (V3, V3) {
        let mut lo = V3::INFINITY;
        let mut hi = V3::NEG_INFINITY;
        for p in &self.parts {
            let (s, c) = p.yaw.sin_cos();
            let (s, c) = (s.abs(), c.abs());
            let h = p.half;
            let e = V3::new(c * h.x + s * h.y, s * h.x + c * h.y, h.z);
            for a in 0..3 {
                lo[a] = lo[a].min(p.centre[a] - e[a]);
                hi[a] = hi[a].max(p.centre[a] + e[a]);
            }
        }
        if self.parts.is_empty() {
            return (V3::ZERO, V3::ZERO);
        }
        (lo, hi)
    }

    /// World-space rectangle `(min, max)` in x, y covered by the object (its footprint).
    pub fn footprint(&self) -> ([f32; 2], [f32; 2]) {
        let (lo, hi) = self.local_bounds();
        rect_to_world(self, [lo.x, lo.y], [hi.x, hi.y])
    }

    /// Support `k` in world coordinates: `(z, min, max)`.
    pub fn world_support(&self, k: usize) -> Option<(f32, [f32; 2], [f32; 2])> {
        let s = self.supports.get(k)?;
        let (min, max) = rect_to_world(self, s.min, s.max);
        Some((self.origin.z + s.z, min, max))
    }

    /// The ground-truth record of this object with `id` and `change`: the box of its parts
    /// (centre in the world, extent along the object's own axes, its yaw).
    pub fn info(&self, id: u16, change: ChangeKind) -> ObjectInfo {
        let (lo, hi) = self.local_bounds();
        let c = self.to_world((lo + hi) * 0.5);
        ObjectInfo {
            id,
            name: self.name.clone(),
            class: self.class,
            depicts: self.depicts,
            centre_world_m: c.to_array().map(f64::from),
            extent_m: [0, 1, 2].map(|a| f64::from(hi[a] - lo[a])),
            yaw_rad: f64::from(self.yaw),
            change,
        }
    }
}

/// The axis-aligned world rectangle covering an object-frame rectangle.
fn rect_to_world(o: &ObjectSpec, min: [f32; 2], max: [f32; 2]) -> ([f32; 2], [f32; 2]) {
    let mut lo = [f32::INFINITY; 2];
    let mut hi = [f32::NEG_INFINITY; 2];
    for (x, y) in [(min[0], min[1]), (max[0], min[1]), (min[0], max[1]), (max[0], max[1])] {
        let p = o.to_world(V3::new(x, y, 0.0));
        lo = [lo[0].min(p[0]), lo[1].min(p[1])];
        hi = [hi[0].max(p[0]), hi[1].max(p[1])];
    }
    (lo, hi)
}

/// `a` wrapped into `(-π, π]`.
pub fn wrap_angle(a: f32) -> f32 {
    use std::f32::consts::{PI, TAU};
    let mut a = a % TAU;
    if a > PI {
        a -= TAU;
    } else if a <= -PI {
        a += TAU;
    }
    a
}

/// Do two rectangles overlap, with `gap` of clearance?
pub fn overlaps(a: ([f32; 2], [f32; 2]), b: ([f32; 2], [f32; 2]), gap: f32) -> bool {
    a.0[0] < b.1[0] + gap && b.0[0] < a.1[0] + gap && a.0[1] < b.1[1] + gap && b.0[1] < a.1[1] + gap
}

/// A builder of object geometry in the object frame.
#[derive(Debug, Default)]
pub struct Model {
    /// Parts so far.
    pub parts: Vec<LocalPart>,
    /// Supports so far.
    pub supports: Vec<Support>,
}

impl Model {
    /// An empty model.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a box from its minimum to its maximum corner.
    pub fn bx(&mut self, min: impl Into<V3>, max: impl Into<V3>, material: Material) -> &mut Self {
        let (min, max) = (min.into(), max.into());
        self.parts.push(LocalPart {
            shape: Shape::Box,
            centre: (min + max) * 0.5,
            half: (max - min).abs() * 0.5,
            yaw: 0.0,
            material,
        });
        self
    }

    /// Adds a box by centre, size and relative yaw.
    pub fn bx_at(
        &mut self,
        centre: impl Into<V3>,
        size: impl Into<V3>,
        yaw: f32,
        material: Material,
    ) -> &mut Self {
        let (centre, half) = (centre.into(), size.into() * 0.5);
        self.parts.push(LocalPart { shape: Shape::Box, centre, half, yaw, material });
        self
    }

    /// Adds a vertical cylinder standing at `(x, y)` from `z0` to `z1`.
    pub fn cyl(&mut self, x: f32, y: f32, z0: f32, z1: f32, radius: f32, material: Material) -> &mut Self {
        self.parts.push(LocalPart {
            shape: Shape::Cylinder,
            centre: V3::new(x, y, 0.5 * (z0 + z1)),
            half: V3::new(radius, radius, 0.5 * (z1 - z0)),
            yaw: 0.0,
            material,
        });
        self
    }

    /// Adds a support surface.
    pub fn support(
        &mut self,
        kind: SupportKind,
        z: f32,
        min: [f32; 2],
        max: [f32; 2],
        headroom: f32,
    ) -> &mut Self {
        self.supports.push(Support { kind, z, min, max, headroom });
        self
    }

    /// The finished object, named and classed, at the origin.
    pub fn into_object(self, name: String, class: ObjectClass) -> ObjectSpec {
        ObjectSpec::new(name, class, self.parts, self.supports)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn placement_and_bounds() {
        let mut m = Model::new();
        m.bx([-0.5, -0.25, 0.7], [0.5, 0.25, 0.75], Material::plain([0.5; 3]));
        m.support(SupportKind::Top, 0.75, [-0.45, -0.2], [0.45, 0.2], 1.0);
        let mut o = m.into_object("table-1".into(), ObjectClass::Table);
        o.origin = V3::new(2.0, 1.0, 0.0);
        o.yaw = std::f32::consts::FRAC_PI_2;
        let (lo, hi) = o.footprint();
        assert!((lo[0] - 1.75).abs() < 1e-5 && (hi[1] - 1.5).abs() < 1e-5, "{lo:?} {hi:?}");
        let (z, smin, smax) = o.world_support(0).unwrap();
        assert!((z - 0.75).abs() < 1e-6 && smin[0] > 1.79 && smax[1] < 1.46);
        let info = o.info(7, ChangeKind::Unchanged);
        assert_eq!(info.id, 7);
        assert!((info.centre_world_m[2] - 0.725).abs() < 1e-6);
        assert!((info.extent_m[0] - 1.0).abs() < 1e-6);
        let parts: Vec<Part> = o.world_parts(7).collect();
        assert_eq!(parts[0].object, 7);
        assert!((wrap_angle(3.5 * std::f32::consts::PI) + 0.5 * std::f32::consts::PI).abs() < 1e-5);
        assert!(overlaps(([0.0, 0.0], [1.0, 1.0]), ([1.005, 0.0], [2.0, 1.0]), 0.01));
        assert!(!overlaps(([0.0, 0.0], [1.0, 1.0]), ([1.02, 0.0], [2.0, 1.0]), 0.01));
    }
}
