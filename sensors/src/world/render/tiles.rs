//! The per-frame acceleration grid of the ray caster: each part's bounding box projected into
//! the image (clipped by the near plane) and binned into the 8 × 8 pixel tiles it may cover,
//! each tile's list sorted by nearest depth (see the [parent module](super)).

use super::{Bins, Cam, NEAR_M, Renderer, TILE, View};
use crate::world::geometry::{Part, V3};

impl Renderer {
    /// Screen rectangle `[u0, v0, u1, v1]` (pixels, inclusive) and nearest camera depth of a
    /// part, or `None` when it lies behind the camera or outside the image.
    pub(super) fn project(view: &View, cam: &Cam, part: &Part) -> Option<([usize; 4], f32)> {
        let [fx, fy, cx, cy] = view.k;
        let r = &cam.r;
        let mut zmin = f32::INFINITY;
        let mut behind = 0;
        let mut camera = [V3::ZERO; 8];
        for (k, &c) in part.corners().iter().enumerate() {
            // camera_from_world = Rᵀ: each coordinate is an axis (a column of R) dotted with w.
            let p = r.mul_transpose_vec3(c - cam.o);
            zmin = zmin.min(p.z);
            behind += usize::from(p.z <= NEAR_M);
            camera[k] = p;
        }
        if behind == 8 {
            return None;
        }
        let mut box2 = [f32::INFINITY, f32::INFINITY, f32::NEG_INFINITY, f32::NEG_INFINITY];
        let mut include = |p: V3| {
            let (u, v) = (fx * p.x / p.z + cx, fy * p.y / p.z + cy);
            box2 = [box2[0].min(u), box2[1].min(v), box2[2].max(u), box2[3].max(v)];
        };
        for p in camera.iter().filter(|p| p.z > NEAR_M) {
            include(*p);
        }
        if behind > 0 {
            // The visible part is the box clipped by the near plane: its projection is bounded
            // by the corners in front and by where the 12 edges cross the plane.
            for a in 0..8usize {
                for bit in [1usize, 2, 4] {
                    let b = a | bit;
                    if b == a {
                        continue;
                    }
                    let (pa, pb) = (camera[a], camera[b]);
                    if (pa.z > NEAR_M) != (pb.z > NEAR_M) {
                        let t = (NEAR_M - pa.z) / (pb.z - pa.z);
                        include(V3::new(pa.x + t * (pb.x - pa.x), pa.y + t * (pb.y - pa.y), NEAR_M));
                    }
                }
            }
            zmin = zmin.max(0.0);
        }
        let (wmax, hmax) = (view.width as f32 - 1.0, view.height as f32 - 1.0);
        // One pixel of margin covers rounding between this projection and the rays.
        let b = [box2[0] - 1.0, box2[1] - 1.0, box2[2] + 1.0, box2[3] + 1.0];
        if !(b[2] >= 0.0 && b[3] >= 0.0 && b[0] <= wmax && b[1] <= hmax) {
            return None;
        }
        let clamp = |v: f32, hi: f32| v.clamp(0.0, hi) as usize;
        Some((
            [
                clamp(b[0].floor(), wmax),
                clamp(b[1].floor(), hmax),
                clamp(b[2].ceil(), wmax),
                clamp(b[3].ceil(), hmax),
            ],
            zmin,
        ))
    }

    pub(super) fn bin(view: &View, rects: &[([usize; 4], f32, u32)]) -> Bins {
        let tiles_x = view.width.div_ceil(TILE);
        let tiles_y = view.height.div_ceil(TILE);
        let mut count = vec![0u32; tiles_x * tiles_y + 1];
        let tile_range = |r: &[usize; 4]| (r[0] / TILE, r[1] / TILE, r[2] / TILE, r[3] / TILE);
        for (r, _, _) in rects {
            let (x0, y0, x1, y1) = tile_range(r);
            for ty in y0..=y1 {
                for tx in x0..=x1 {
                    count[ty * tiles_x + tx] += 1;
                }
            }
        }
        let mut start = vec![0u32; tiles_x * tiles_y + 1];
        for t in 0..tiles_x * tiles_y {
            start[t + 1] = start[t] + count[t];
        }
        let mut fill = start.clone();
        let mut entries = vec![(0.0f32, 0u32); start[tiles_x * tiles_y] as usize];
        for (r, zmin, idx) in rects {
            let (x0, y0, x1, y1) = tile_range(r);
            for ty in y0..=y1 {
                for tx in x0..=x1 {
                    let t = ty * tiles_x + tx;
                    entries[fill[t] as usize] = (*zmin, *idx);
                    fill[t] += 1;
                }
            }
        }
        for t in 0..tiles_x * tiles_y {
            entries[start[t] as usize..start[t + 1] as usize].sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
        }
        Bins { tiles_x, start, entries }
    }
}
