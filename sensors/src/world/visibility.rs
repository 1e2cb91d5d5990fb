//! Can the patrol see it? A cheap check, by casting a few rays from sampled poses of the
//! robot's lap, that a thing a change run adds shows up in several views.
//!
//! A change that no frame ever shows is not a change anyone could find: counting it would
//! measure the placement dice, not the pipeline. The check uses the robot path (the paper's
//! robot data) at a fixed Kinect-like field of view, so what a run contains does not depend on
//! the configured image size or camera carrier.

use super::config::PathKind;
use glam::Mat3;

use super::geometry::{Part, Prepared, V3, mat3_from_rows, nudge};
use super::site::Site;
use super::trajectory::Trajectory;

/// Every how many frames of the lap a pose is sampled.
const STEP: u64 = 12;
/// Half field of view in normalised image coordinates (x/z, y/z) of a 640 × 480, f = 525 px
/// camera, shrunk a little so the thing is not just touching the border.
const HALF_FOV: [f32; 2] = [0.55, 0.4];
/// Depth range in which the sensor measures, metres.
const RANGE_M: (f32, f32) = (0.45, 5.5);

/// Sampled camera poses of a site's robot lap.
#[derive(Debug, Clone)]
pub struct Views {
    /// Camera centre and world_from_camera rotation per sampled frame.
    poses: Vec<(V3, Mat3)>,
}

impl Views {
    /// The robot lap of `site`, every 12th frame.
    pub fn robot(site: &Site) -> Self {
        let t = Trajectory::new(&site.patrol, PathKind::Robot, 0);
        let poses = (0..t.lap_len())
            .step_by(STEP as usize)
            .map(|i| {
                let p = t.pose(i);
                (V3::from(p.translation_m().map(|v| v as f32)), mat3_from_rows(p.rotation_rows()))
            })
            .collect();
        Self { poses }
    }

    /// In how many sampled views the point `target` lies in the image and in depth range, and
    /// the ray towards it first hits (among `parts`) a part of object `object`.
    pub fn count(&self, parts: &[Part], object: u16, target: V3) -> usize {
        self.poses
            .iter()
            .filter(|(o, r)| {
                let w = target - *o;
                // Camera coordinates: each camera axis (a column of `r`) dotted with w.
                let z = r.z_axis.dot(w);
                if !(RANGE_M.0..RANGE_M.1).contains(&z) {
                    return false;
                }
                let x = r.x_axis.dot(w) / z;
                let y = r.y_axis.dot(w) / z;
                if x.abs() > HALF_FOV[0] || y.abs() > HALF_FOV[1] {
                    return false;
                }
                let d = w.map(nudge);
                let inv = d.recip();
                let mut best = (f32::INFINITY, 0u16);
                for (i, p) in parts.iter().enumerate() {
                    let t = Prepared::new(i as u32, p, *o).hit(d, inv);
                    if t < best.0 {
                        best = (t, p.object);
                    }
                }
                best.1 == object
            })
            .count()
    }

    /// In how many sampled views any of a few points of the object (`object` id, its parts
    /// `own`) is visible past `parts`: its top centre and its box centre.
    pub fn object_views(&self, parts: &[Part], own: &[Part], object: u16) -> usize {
        let mut lo = V3::INFINITY;
        let mut hi = V3::NEG_INFINITY;
        for p in own {
            let (a, b) = p.aabb();
            for k in 0..3 {
                lo[k] = lo[k].min(a[k]);
                hi[k] = hi[k].max(b[k]);
            }
        }
        let c = (lo + hi) * 0.5;
        // Just inside the top, so the ray ends on the object rather than short of it.
        let top = V3::new(c.x, c.y, hi.z - 0.002);
        let all: Vec<Part> = parts.iter().chain(own).copied().collect();
        self.count(&all, object, top).max(self.count(&all, object, c))
    }
}
