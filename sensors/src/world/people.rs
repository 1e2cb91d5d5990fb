//! People in the office: boxy articulated figures that walk the corridor or sit at a desk,
//! moving a little every frame as a pure function of time.
//!
//! The paper's office "was still being used during data collection, some sampling images
//! include people within the scene, requiring the system to tolerate partial occlusions and
//! dynamic elements" (§4). People are [`crate::classes::ChangeKind::Transient`]: they occlude
//! and get detected, but are never a change to report. A walker steps aside when the camera
//! comes within [`CLEARANCE_M`], so the camera never ends up inside a person.

use super::geometry::{Part, V3};
use super::scene::{Model, ObjectSpec};
use super::texture::{Material, Pattern, palette};
use crate::classes::ObjectClass;
use crate::rng::SplitMix64;

/// Closest a walker's centre line comes to the camera, metres (horizontal).
pub const CLEARANCE_M: f32 = 0.5;
/// Walking speed, metres per second.
pub const WALK_SPEED_M_S: f32 = 0.9;
/// Distance of one full stride cycle (two steps), metres.
const STRIDE_M: f32 = 1.3;

/// What a person does during the run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Activity {
    /// Back and forth between two points.
    Walking {
        /// One end.
        a: [f32; 2],
        /// The other end.
        b: [f32; 2],
        /// Where on the walk the person is at time 0, metres.
        offset_m: f32,
    },
    /// Sitting on a seat whose top centre is `seat` (world), facing `yaw`'s front (−y local).
    Sitting {
        /// Seat top centre, metres.
        seat: V3,
        /// Yaw of the seat, radians.
        yaw: f32,
    },
}

/// One person.
#[derive(Debug, Clone, PartialEq)]
pub struct Person {
    /// Stable name (`person-1`).
    pub name: String,
    /// Walking or sitting.
    pub activity: Activity,
    shirt: Material,
    trousers: Material,
    skin: Material,
    hair: Material,
    /// Phase of the idle motions, radians.
    phase: f32,
}

impl Person {
    /// A person with clothes and colouring drawn from `r`.
    pub fn new(name: String, activity: Activity, r: &mut SplitMix64) -> Self {
        const SKIN: [[f32; 3]; 4] =
            [[0.85, 0.68, 0.56], [0.62, 0.45, 0.34], [0.42, 0.3, 0.22], [0.78, 0.6, 0.46]];
        let skin = SKIN[(r.next_u64() % SKIN.len() as u64) as usize];
        let shirt = palette(r.next_u64());
        let trousers = [[0.12, 0.14, 0.25], [0.2, 0.2, 0.2], [0.35, 0.3, 0.22]][(r.next_u64() % 3) as usize];
        Self {
            name,
            activity,
            shirt: Material::new(shirt, Pattern::Fabric).with_variant((r.next_u64() & 0xffff) as u16),
            trousers: Material::new(trousers, Pattern::Fabric),
            skin: Material::new(skin, Pattern::Plain),
            hair: Material::new([0.1, 0.07, 0.05], Pattern::Mottled),
            phase: (r.next_f64() * std::f64::consts::TAU) as f32,
        }
    }

    /// Position (feet centre or seat), yaw and stride phase at time `t_s`, before stepping
    /// aside for the camera.
    fn place(&self, t_s: f32) -> (V3, f32, f32) {
        match self.activity {
            Activity::Walking { a, b, offset_m } => {
                let d = [b[0] - a[0], b[1] - a[1]];
                let len = d[0].hypot(d[1]).max(1e-3);
                let s = (t_s * WALK_SPEED_M_S + offset_m).rem_euclid(2.0 * len);
                let (k, dir) = if s < len { (s / len, 1.0) } else { (2.0 - s / len, -1.0) };
                let p = V3::new(a[0] + k * d[0], a[1] + k * d[1], 0.0);
                // Facing the direction of travel: the front (−y local) points along it.
                let f = [dir * d[0] / len, dir * d[1] / len];
                let yaw = f[0].atan2(-f[1]);
                (p, yaw, std::f32::consts::TAU * (t_s * WALK_SPEED_M_S + offset_m) / STRIDE_M)
            }
            Activity::Sitting { seat, yaw } => (seat, yaw, 0.0),
        }
    }

    /// The person's parts at time `t_s` with the camera at `camera`, tagged `object`.
    pub fn parts(&self, t_s: f32, camera: V3, object: u16, out: &mut Vec<Part>) {
        let (mut p, yaw, stride) = self.place(t_s);
        let mut m = Model::new();
        match self.activity {
            Activity::Walking { a, b, .. } => {
                let v = [p.x - camera.x, p.y - camera.y];
                let dist = v[0].hypot(v[1]);
                if dist < CLEARANCE_M {
                    // Step aside, perpendicular to the walk if the camera is right on the line.
                    let dir = if dist > 1e-3 {
                        [v[0] / dist, v[1] / dist]
                    } else {
                        let d = [b[0] - a[0], b[1] - a[1]];
                        let l = d[0].hypot(d[1]).max(1e-3);
                        [-d[1] / l, d[0] / l]
                    };
                    p = V3::new(camera.x + dir[0] * CLEARANCE_M, camera.y + dir[1] * CLEARANCE_M, 0.0);
                }
                self.walker(&mut m, stride);
            }
            Activity::Sitting { seat, .. } => self.sitter(&mut m, t_s, seat.z),
        }
        let mut o: ObjectSpec = m.into_object(String::new(), ObjectClass::Person);
        o.origin = p;
        o.yaw = yaw;
        out.extend(o.world_parts(object));
    }

    fn walker(&self, m: &mut Model, stride: f32) {
        let swing = stride.sin();
        let bob = 0.015 * (2.0 * stride).cos();
        for side in [-1.0f32, 1.0] {
            let y = -0.13 * swing * side;
            m.bx_at([0.09 * side, y, 0.41], [0.13, 0.15, 0.82], 0.0, self.trousers);
            m.bx_at([0.09 * side, y - 0.04, 0.04], [0.11, 0.25, 0.08], 0.0, self.hair);
            m.bx_at([0.235 * side, 0.08 * swing * side, 1.12 + bob], [0.08, 0.09, 0.58], 0.0, self.shirt);
        }
        m.bx_at([0.0, 0.0, 1.12 + bob], [0.38, 0.22, 0.6], 0.0, self.shirt);
        m.cyl(0.0, 0.0, 1.42 + bob, 1.48 + bob, 0.05, self.skin);
        m.cyl(0.0, 0.0, 1.48 + bob, 1.68 + bob, 0.095, self.skin);
        m.cyl(0.0, 0.01, 1.66 + bob, 1.72 + bob, 0.1, self.hair);
    }

    fn sitter(&self, m: &mut Model, t: f32, seat_h: f32) {
        let ph = self.phase;
        let sway = [0.02 * (0.5 * t + ph).sin(), 0.03 * (0.8 * t + ph).sin()];
        for side in [-1.0f32, 1.0] {
            // Thighs forward along −y, shins down to the floor (the seat is at z = 0 here).
            m.bx([0.09 * side - 0.07, -0.32, 0.0], [0.09 * side + 0.07, 0.14, 0.14], self.trousers);
            m.bx([0.09 * side - 0.06, -0.38, -seat_h], [0.09 * side + 0.06, -0.26, 0.0], self.trousers);
            let typing = 0.02 * (6.0 * t + ph + side).sin();
            m.bx_at([0.235 * side + sway[0], 0.06 + sway[1], 0.55], [0.08, 0.09, 0.3], 0.0, self.shirt);
            m.bx_at(
                [0.235 * side + sway[0], -0.1 + typing + sway[1], 0.4],
                [0.08, 0.34, 0.08],
                0.0,
                self.shirt,
            );
        }
        m.bx_at([sway[0], 0.08 + sway[1], 0.41], [0.38, 0.22, 0.58], 0.0, self.shirt);
        let head_turn = 0.3 * (0.3 * t + ph).sin();
        m.cyl(sway[0], 0.06 + sway[1], 0.7, 0.76, 0.05, self.skin);
        m.bx_at([sway[0], 0.06 + sway[1], 0.86], [0.17, 0.2, 0.2], head_turn, self.skin);
        m.bx_at([sway[0], 0.08 + sway[1], 0.97], [0.18, 0.2, 0.04], head_turn, self.hair);
    }

    /// World box `(centre, extent)` covering everywhere the person goes during the run.
    pub fn bounds(&self) -> (V3, V3) {
        match self.activity {
            Activity::Walking { a, b, .. } => {
                let lo = [a[0].min(b[0]) - 0.35, a[1].min(b[1]) - 0.35];
                let hi = [a[0].max(b[0]) + 0.35, a[1].max(b[1]) + 0.35];
                let centre = V3::new((lo[0] + hi[0]) * 0.5, (lo[1] + hi[1]) * 0.5, 0.86);
                (centre, V3::new(hi[0] - lo[0], hi[1] - lo[1], 1.72))
            }
            Activity::Sitting { seat, .. } => {
                let top = seat.z + 1.0;
                (V3::new(seat.x, seat.y, top * 0.5), V3::new(0.8, 0.8, top))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn walkers_move_and_keep_clear_of_the_camera() {
        let mut r = SplitMix64::new(1);
        let w = Person::new(
            "person-1".into(),
            Activity::Walking { a: [0.0, 1.0], b: [4.0, 1.0], offset_m: 0.0 },
            &mut r,
        );
        let far = V3::new(10.0, 10.0, 1.0);
        let (mut a, mut b) = (Vec::new(), Vec::new());
        w.parts(0.0, far, 9, &mut a);
        w.parts(1.0 / 30.0, far, 9, &mut b);
        assert_eq!(a.len(), b.len());
        assert!(a.iter().all(|p| p.object == 9));
        assert_ne!(a, b);
        // Half-way along the walk at t = 2.0/0.9 s: the camera stands right there.
        let t = 2.0 / WALK_SPEED_M_S;
        let cam = V3::new(2.0, 1.0, 0.9);
        let mut c = Vec::new();
        w.parts(t, cam, 9, &mut c);
        let torso = c.iter().find(|p| (p.half.x - 0.19).abs() < 1e-4).unwrap();
        let d = (torso.centre.x - cam.x).hypot(torso.centre.y - cam.y);
        assert!(d >= CLEARANCE_M - 0.05, "{d}");
        let (centre, extent) = w.bounds();
        assert!((centre.x - 2.0).abs() < 1e-5 && extent.x > 4.0);
    }

    #[test]
    fn sitters_fidget() {
        let mut r = SplitMix64::new(2);
        let seat = V3::new(1.0, 1.5, 0.5);
        let s = Person::new("person-2".into(), Activity::Sitting { seat, yaw: 0.0 }, &mut r);
        let (mut a, mut b) = (Vec::new(), Vec::new());
        s.parts(0.0, V3::ZERO, 3, &mut a);
        s.parts(0.5, V3::ZERO, 3, &mut b);
        assert_ne!(a, b);
        assert!(a.iter().all(|p| p.centre.z - p.half.z >= -1e-4), "no part below the floor");
    }
}
