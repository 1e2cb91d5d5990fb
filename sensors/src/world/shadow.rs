//! Cast shadows: one cube shadow map per lamp, of the run's static scene.
//!
//! When a run's light model is [`super::config::LightModel::Field`], the renderer draws the
//! depth of its static parts (furniture, clutter, the objects of this run) as seen from each
//! lamp, through the six 90° faces of a cube around it ([`SHADOW_MAP_PX`]² texels each), once
//! per run. Shading a point then asks each lamp's map whether something nearer the lamp lies
//! on the line between them: the lamp's contribution is scaled by the lit fraction of the four
//! nearest texels (bilinear percentage-closer filtering, so shadow edges are a texel soft,
//! like those of a real lamp's shade). The point is first moved off its surface towards its
//! normal by 1.5 texels (normal-offset bias), which keeps lit surfaces from shadowing
//! themselves at grazing angles.
//!
//! Not modelled: shadows of people (they move, the maps are per run), shadows of daylight
//! (the window's light stays unshadowed), light bouncing between surfaces.

use glam::Mat3;

use super::geometry::V3;

/// Side of one face of a lamp's cube map, texels.
pub const SHADOW_MAP_PX: usize = 256;
/// Constant depth bias, metres.
const BIAS_M: f32 = 0.004;

/// One cube face's camera: its axes in the world (x right, y down, z forward).
#[derive(Debug, Clone, Copy)]
pub struct Face {
    /// Camera x, y, z axes (world).
    pub axes: [V3; 3],
}

impl Face {
    /// Face `f` (0..6): looking along +x, −x, +y, −y, +z, −z.
    pub fn new(f: usize) -> Self {
        let a = f / 2;
        let s = if f.is_multiple_of(2) { 1.0 } else { -1.0 };
        let mut z = V3::ZERO;
        z[a] = s;
        let mut x = V3::ZERO;
        x[(a + 1) % 3] = 1.0;
        // y = z × x keeps the frame right-handed.
        let y = z.cross(x);
        Self { axes: [x, y, z] }
    }

    /// `world_from_camera` as the caster's rotation: column `j` is axis `j`.
    pub fn rotation(&self) -> Mat3 {
        let [x, y, z] = self.axes;
        Mat3::from_cols(x, y, z)
    }
}

/// The shadow map of one lamp: z-depths of the nearest surface, per face and texel.
#[derive(Debug, Clone)]
pub struct CubeMap {
    /// The lamp, world metres.
    pub origin: V3,
    /// Six faces of `SHADOW_MAP_PX²` depths (row-major), along each face's axis, metres.
    pub faces: Vec<Vec<f32>>,
}

impl CubeMap {
    /// Lit fraction (0 = in shadow, 1 = lit) of the point `p` with unit normal `n`.
    pub fn visibility(&self, p: V3, n: V3) -> f32 {
        let n_px = SHADOW_MAP_PX as f32;
        let w = p - self.origin;
        let (a, m) = dominant(w);
        if m <= 1e-4 {
            return 1.0;
        }
        // A texel's footprint at this distance: a 90° face spans 2 z over N texels.
        let texel = 2.0 * m / n_px;
        let q = w + n * (1.5 * texel);
        let f = 2 * a + usize::from(w[a] < 0.0);
        let face = Face::new(f);
        let z = q.dot(face.axes[2]);
        if z <= 1e-4 {
            return 1.0;
        }
        let half = n_px / 2.0;
        let u = half * q.dot(face.axes[0]) / z + half - 0.5;
        let v = half * q.dot(face.axes[1]) / z + half - 0.5;
        let (u0, v0) = (u.floor(), v.floor());
        let (fu, fv) = (u - u0, v - v0);
        let map = &self.faces[f];
        let max = SHADOW_MAP_PX as i64 - 1;
        let lit = |du: i64, dv: i64| {
            let x = (u0 as i64 + du).clamp(0, max) as usize;
            let y = (v0 as i64 + dv).clamp(0, max) as usize;
            if z <= map[y * SHADOW_MAP_PX + x] + BIAS_M + 0.5 * texel { 1.0 } else { 0.0 }
        };
        let top = lit(0, 0) * (1.0 - fu) + lit(1, 0) * fu;
        let bottom = lit(0, 1) * (1.0 - fu) + lit(1, 1) * fu;
        top * (1.0 - fv) + bottom * fv
    }
}

/// The axis of `w`'s largest component and its magnitude.
fn dominant(w: V3) -> (usize, f32) {
    let m = w.abs();
    if m.x >= m.y && m.x >= m.z {
        (0, m.x)
    } else if m.y >= m.z {
        (1, m.y)
    } else {
        (2, m.z)
    }
}

/// The shadow maps of a run's lamps, indexed like the shader's lights (`None`: a light that
/// casts no shadow, e.g. daylight).
#[derive(Debug, Clone, Default)]
pub struct ShadowMaps {
    /// Per light.
    pub lights: Vec<Option<CubeMap>>,
}

impl ShadowMaps {
    /// Lit fraction of `p` (normal `n`) for light `k`; 1 for lights without a map.
    #[inline]
    pub fn visibility(&self, k: usize, p: V3, n: V3) -> f32 {
        match self.lights.get(k) {
            Some(Some(cube)) => cube.visibility(p, n),
            _ => 1.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn faces_are_right_handed_and_look_along_their_axis() {
        for f in 0..6 {
            let [x, y, z] = Face::new(f).axes;
            assert_eq!(x.cross(y), z, "face {f}");
            assert_eq!(z[f / 2], if f.is_multiple_of(2) { 1.0 } else { -1.0 });
        }
    }

    #[test]
    fn a_point_behind_a_nearer_surface_is_in_shadow() {
        // A lamp at the origin; every texel of every face sees a surface 1 m away (z-depth).
        let n = SHADOW_MAP_PX * SHADOW_MAP_PX;
        let cube = CubeMap { origin: V3::ZERO, faces: vec![vec![1.0; n]; 6] };
        let up = V3::Z;
        // 2 m below the lamp, facing it: behind the 1 m surface.
        assert_eq!(cube.visibility(V3::new(0.1, 0.2, -2.0), up), 0.0);
        // 0.5 m below: in front of it, lit.
        assert_eq!(cube.visibility(V3::new(0.1, 0.2, -0.5), up), 1.0);
        // On the surface itself: lit (the bias keeps surfaces from shadowing themselves).
        assert_eq!(cube.visibility(V3::new(0.3, -0.2, -1.0), up), 1.0);
        let maps = ShadowMaps { lights: vec![None, Some(cube)] };
        let below = V3::new(0.0, 0.0, -2.0);
        assert_eq!(maps.visibility(0, below, up), 1.0, "no map: lit");
        assert_eq!(maps.visibility(1, below, up), 0.0);
        assert_eq!(maps.visibility(7, below, up), 1.0, "no such light: lit");
    }
}
