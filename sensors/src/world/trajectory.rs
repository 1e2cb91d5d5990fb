//! Camera trajectories: one patrol lap of a site as a pure function of the frame index, on a
//! robot or held by a walking person, with optional simulated odometry error.
//!
//! The lap drives from stop to stop of the site's route (1.5 cm a frame on the robot, 1.8 cm
//! handheld, i.e. 0.45–0.54 m/s at 30 fps), turns in place to look at furniture, holds the
//! look, turns back onto the route. It closes on itself: frame `lap_len()` equals frame 0.
//! The robot camera rides at 0.9 m pitched 0.15 rad down; the handheld one at ~1.5 m pitched
//! 0.35 rad down, bobbing and swaying with the steps. World frame: x east, y north, z up.
//!
//! WorldFromCamera noise (off by default): the header pose is the true pose moved by a slow drift
//! (two incommensurate sinusoids per axis, up to ~3 cm and ~6 mrad) plus per-frame jitter
//! (±2 mm, ±1.5 mrad). The true pose always goes into the frame's ground truth.

use std::f64::consts::{PI, TAU};

use super::config::PathKind;
use super::site::Stop;
use crate::rng;
use crate::source::WorldFromCamera;

/// Robot camera height, metres.
pub const ROBOT_HEIGHT_M: f64 = 0.9;
/// Robot camera pitch below the horizon, radians.
pub const ROBOT_PITCH_RAD: f64 = 0.15;
/// Handheld camera height, metres (before bobbing).
pub const HANDHELD_HEIGHT_M: f64 = 1.5;
/// Handheld camera pitch below the horizon, radians (before wobbling).
pub const HANDHELD_PITCH_RAD: f64 = 0.35;
/// Largest drift of the noisy header position from the true one, metres (per axis bound).
pub const MAX_DRIFT_M: f64 = 0.03;
/// Largest per-frame position jitter, metres (per axis).
pub const MAX_JITTER_M: f64 = 0.002;
/// Largest drift of the header heading, radians.
pub const MAX_DRIFT_RAD: f64 = 0.006;
/// Largest per-frame rotation jitter about each axis, radians.
pub const MAX_JITTER_RAD: f64 = 0.0015;

#[derive(Debug, Clone, Copy)]
enum Motion {
    Move { from: [f64; 2], to: [f64; 2], yaw: f64 },
    Turn { at: [f64; 2], from: f64, to: f64 },
    Hold { at: [f64; 2], yaw: f64 },
}

#[derive(Debug, Clone, Copy)]
struct Segment {
    motion: Motion,
    frames: u64,
    first: u64,
    /// Distance travelled before this segment, metres.
    travelled_m: f64,
}

/// Where the camera is and looks at one frame, before height and pitch are applied.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Ground {
    xy: [f64; 2],
    yaw: f64,
    travelled_m: f64,
    moving: bool,
}

/// The camera path of one run.
#[derive(Debug, Clone)]
pub struct Trajectory {
    segments: Vec<Segment>,
    lap: u64,
    kind: PathKind,
    seed: u64,
    phases: [f64; 8],
}

fn wrap(a: f64) -> f64 {
    let mut a = a.rem_euclid(TAU);
    if a > PI {
        a -= TAU;
    }
    a
}

fn heading(from: [f32; 2], to: [f32; 2]) -> f64 {
    f64::from(to[1] - from[1]).atan2(f64::from(to[0] - from[0]))
}

fn xy(p: [f32; 2]) -> [f64; 2] {
    [f64::from(p[0]), f64::from(p[1])]
}

impl Trajectory {
    /// The lap along `stops` (a closed route of at least two stops).
    pub fn new(stops: &[Stop], kind: PathKind, seed: u64) -> Self {
        Self::with_pace(stops, kind, seed, 1.0)
    }

    /// The lap along `stops`, driven and turned `pace` times the carrier's usual speed
    /// (clamped to 0.25..=4).
    pub fn with_pace(stops: &[Stop], kind: PathKind, seed: u64, pace: f64) -> Self {
        let pace = if pace.is_finite() { pace.clamp(0.25, 4.0) } else { 1.0 };
        let (step, turn_step) = match kind {
            PathKind::Robot => (0.015 * pace, 0.025 * pace),
            PathKind::Handheld => (0.018 * pace, 0.03 * pace),
        };
        let n = stops.len();
        let mut segments = Vec::new();
        let push = |segments: &mut Vec<Segment>, motion: Motion, frames: u64| {
            if frames == 0 {
                return;
            }
            let (first, travelled_m) = segments.last().map_or((0, 0.0), |s: &Segment| {
                let d = match s.motion {
                    Motion::Move { from, to, .. } => (to[0] - from[0]).hypot(to[1] - from[1]),
                    _ => 0.0,
                };
                (s.first + s.frames, s.travelled_m + d)
            });
            segments.push(Segment { motion, frames, first, travelled_m });
        };
        if n >= 2 {
            let out = |i: usize| heading(stops[i].at, stops[(i + 1) % n].at);
            let mut yaw = out(n - 1);
            for (i, stop) in stops.iter().enumerate() {
                let at = xy(stop.at);
                let turn_to = |segments: &mut Vec<Segment>, yaw: &mut f64, to: f64| {
                    let d = wrap(to - *yaw);
                    let frames = (d.abs() / turn_step - 1e-9).ceil().max(0.0) as u64;
                    push(segments, Motion::Turn { at, from: *yaw, to: *yaw + d }, frames);
                    *yaw = wrap(*yaw + d);
                };
                if let Some(look) = stop.look {
                    turn_to(&mut segments, &mut yaw, heading(stop.at, look));
                    push(&mut segments, Motion::Hold { at, yaw }, u64::from(stop.hold));
                }
                turn_to(&mut segments, &mut yaw, out(i));
                let to = xy(stops[(i + 1) % n].at);
                let dist = (to[0] - at[0]).hypot(to[1] - at[1]);
                let frames = (dist / step - 1e-9).ceil().max(1.0) as u64;
                push(&mut segments, Motion::Move { from: at, to, yaw }, frames);
            }
        } else {
            let at = stops.first().map_or([1.0, 1.0], |s| xy(s.at));
            push(&mut segments, Motion::Hold { at, yaw: 0.0 }, 1);
        }
        let lap = segments.last().map_or(1, |s| s.first + s.frames);
        let mut r = rng::SplitMix64::new(rng::hash(&[seed, 0x7ea1]));
        let phases = std::array::from_fn(|_| r.next_f64() * TAU);
        Self { segments, lap, kind, seed, phases }
    }

    /// Frames in one lap.
    pub fn lap_len(&self) -> u64 {
        self.lap
    }

    fn ground(&self, i: u64) -> Ground {
        let i = i % self.lap;
        let k = self.segments.partition_point(|s| s.first <= i).saturating_sub(1);
        let Some(s) = self.segments.get(k) else {
            return Ground { xy: [0.0; 2], yaw: 0.0, travelled_m: 0.0, moving: false };
        };
        let f = (i - s.first) as f64 / s.frames as f64;
        match s.motion {
            Motion::Move { from, to, yaw } => {
                let d = (to[0] - from[0]).hypot(to[1] - from[1]);
                Ground {
                    xy: [from[0] + f * (to[0] - from[0]), from[1] + f * (to[1] - from[1])],
                    yaw,
                    travelled_m: s.travelled_m + f * d,
                    moving: true,
                }
            }
            Motion::Turn { at, from, to } => Ground {
                xy: at,
                yaw: wrap(from + f * (to - from)),
                travelled_m: s.travelled_m,
                moving: false,
            },
            Motion::Hold { at, yaw } => Ground { xy: at, yaw, travelled_m: s.travelled_m, moving: false },
        }
    }

    /// The true `world_from_camera` of frame `i`.
    pub fn pose(&self, i: u64) -> WorldFromCamera {
        let g = self.ground(i);
        let ph = &self.phases;
        // Periodic with the lap, like the path: frame `lap_len()` equals frame 0.
        let t = (i % self.lap) as f64;
        let (mut x, mut y) = (g.xy[0], g.xy[1]);
        let (z, pitch, roll, yaw) = match self.kind {
            PathKind::Robot => (ROBOT_HEIGHT_M, ROBOT_PITCH_RAD, 0.0, g.yaw),
            PathKind::Handheld => {
                // Steps every 0.65 m: the hand bobs twice per stride and sways once.
                let step = TAU * g.travelled_m / 0.65;
                let walk = if g.moving { 1.0 } else { 0.25 };
                let sway = 0.01 * walk * (0.5 * step + ph[0]).sin();
                x += -g.yaw.sin() * sway;
                y += g.yaw.cos() * sway;
                (
                    HANDHELD_HEIGHT_M + 0.012 * walk * step.sin() + 0.002 * (0.9 * t + ph[1]).sin(),
                    HANDHELD_PITCH_RAD
                        + 0.015 * walk * (step + ph[2]).sin()
                        + 0.004 * (0.37 * t + ph[3]).sin(),
                    0.02 * walk * (0.5 * step + ph[4]).sin(),
                    g.yaw + 0.01 * (0.21 * t + ph[5]).sin(),
                )
            }
        };
        camera_pose([x, y, z], yaw, pitch, roll)
    }

    /// The pose the header reports for frame `i`: the true pose with drift and jitter when
    /// `noisy`, else the true pose.
    pub fn header_pose(&self, i: u64, noisy: bool) -> WorldFromCamera {
        let truth = self.pose(i);
        if !noisy {
            return truth;
        }
        let t = i as f64;
        let ph = &self.phases;
        let h = rng::hash(&[self.seed, 0x0d0, i]);
        let jitter = |k: u32| rng::unit_f64(rng::mix64(h ^ u64::from(k))) * 2.0 - 1.0;
        let drift = |a: usize| {
            0.5 * MAX_DRIFT_M
                * ((TAU * t / 900.0 + ph[a]).sin() + (TAU * t / 2300.0 + ph[(a + 3) % 8]).sin())
                * if a == 2 { 0.3 } else { 1.0 }
        };
        let p = truth.translation_m();
        let translation_m = [0, 1, 2].map(|a| p[a] + drift(a) + MAX_JITTER_M * jitter(a as u32));
        let dyaw = MAX_DRIFT_RAD * (TAU * t / 1500.0 + ph[6]).sin() + MAX_JITTER_RAD * jitter(3);
        let (droll, dpitch) = (MAX_JITTER_RAD * jitter(4), MAX_JITTER_RAD * jitter(5));
        let small = rot_z(dyaw);
        let small = mat_mul(&small, &mat_mul(&rot_x(droll), &rot_y(dpitch)));
        let r = mat_mul(&small, &truth.rotation_rows());
        WorldFromCamera::from_rotation_rows(translation_m, &r)
    }
}

fn rot_z(a: f64) -> [[f64; 3]; 3] {
    let (s, c) = a.sin_cos();
    [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
}

fn rot_x(a: f64) -> [[f64; 3]; 3] {
    let (s, c) = a.sin_cos();
    [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]
}

fn rot_y(a: f64) -> [[f64; 3]; 3] {
    let (s, c) = a.sin_cos();
    [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
}

fn mat_mul(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    std::array::from_fn(|i| std::array::from_fn(|j| (0..3).map(|k| a[i][k] * b[k][j]).sum()))
}

/// `world_from_camera` of a camera at `p` heading `yaw` (about world z, 0 = looking along
/// +x), pitched `pitch` below the horizon and rolled `roll` about its optical axis.
pub fn camera_pose(p: [f64; 3], yaw: f64, pitch: f64, roll: f64) -> WorldFromCamera {
    let (sy, cy) = yaw.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    let f = [cp * cy, cp * sy, -sp];
    let r = [sy, -cy, 0.0];
    // down = forward × right.
    let d = [f[1] * r[2] - f[2] * r[1], f[2] * r[0] - f[0] * r[2], f[0] * r[1] - f[1] * r[0]];
    let (sr, cr) = roll.sin_cos();
    let r2 = [0, 1, 2].map(|k| r[k] * cr + d[k] * sr);
    let d2 = [0, 1, 2].map(|k| d[k] * cr - r[k] * sr);
    let m = [[r2[0], d2[0], f[0]], [r2[1], d2[1], f[1]], [r2[2], d2[2], f[2]]];
    WorldFromCamera::from_rotation_rows(p, &m)
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;

    /// Four stops on a 2 m square, two of them looking somewhere and holding (also used by
    /// the route tests).
    pub(in crate::world) fn square() -> Vec<Stop> {
        vec![
            Stop { at: [1.0, 1.0], look: Some([0.0, 0.0]), hold: 10 },
            Stop { at: [3.0, 1.0], look: None, hold: 0 },
            Stop { at: [3.0, 3.0], look: Some([4.0, 4.0]), hold: 5 },
            Stop { at: [1.0, 3.0], look: None, hold: 0 },
        ]
    }

    fn angle_between(a: &WorldFromCamera, b: &WorldFromCamera) -> f64 {
        let dot: f64 = a.quat_xyzw().iter().zip(b.quat_xyzw()).map(|(x, y)| x * y).sum();
        2.0 * dot.abs().min(1.0).acos()
    }

    #[test]
    fn lap_closes_and_steps_are_small() {
        for kind in [PathKind::Robot, PathKind::Handheld] {
            let t = Trajectory::new(&square(), kind, 3);
            let lap = t.lap_len();
            assert!(lap > 400, "{lap}");
            let a = t.pose(0);
            let b = t.pose(lap);
            assert_eq!(a, b);
            let mut prev = t.pose(0);
            for i in 1..=lap {
                let p = t.pose(i);
                let d: f64 = (0..3)
                    .map(|k| (p.translation_m()[k] - prev.translation_m()[k]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                assert!(d <= 0.03, "{kind:?} frame {i}: moved {d}");
                assert!(angle_between(&p, &prev) <= 0.05, "{kind:?} frame {i}");
                prev = p;
            }
        }
    }

    #[test]
    fn camera_looks_along_yaw_and_down() {
        let p = camera_pose([0.0; 3], std::f64::consts::FRAC_PI_2, 0.2, 0.0);
        let fwd = p.to_world(&[0.0, 0.0, 1.0]);
        assert!(
            fwd[0].abs() < 1e-9
                && (fwd[1] - 0.2f64.cos()).abs() < 1e-9
                && (fwd[2] + 0.2f64.sin()).abs() < 1e-9
        );
        let right = p.to_world(&[1.0, 0.0, 0.0]);
        assert!((right[0] - 1.0).abs() < 1e-9, "{right:?}");
        let robot = Trajectory::new(&square(), PathKind::Robot, 3).pose(17);
        assert!((robot.translation_m()[2] - ROBOT_HEIGHT_M).abs() < 1e-12);
    }

    #[test]
    fn header_noise_is_bounded_and_off_by_default() {
        let t = Trajectory::new(&square(), PathKind::Robot, 5);
        let mut max_d = 0.0f64;
        let mut max_a = 0.0f64;
        for i in (0..t.lap_len()).step_by(7) {
            assert_eq!(t.header_pose(i, false), t.pose(i));
            let (h, p) = (t.header_pose(i, true), t.pose(i));
            let d = (0..3).map(|k| (h.translation_m()[k] - p.translation_m()[k]).powi(2)).sum::<f64>().sqrt();
            max_d = max_d.max(d);
            max_a = max_a.max(angle_between(&h, &p));
        }
        assert!(max_d > 0.005 && max_d < 0.06, "{max_d}");
        assert!(max_a > 0.0005 && max_a < 0.012, "{max_a}");
    }
}
