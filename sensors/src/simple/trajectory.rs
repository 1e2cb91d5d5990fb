//! The endless patrol loop of the simple source, as a pure function of the frame index.
//!
//! The agent keeps a frame as a keyframe unless some kept keyframe is within 5 cm *and*
//! 0.05 rad of it. This loop is shaped so that rule has real work to do, and an integration
//! test can recompute keyframe selection from [`pose`] alone:
//!
//! - The camera rides at 1.2 m, pitched 0.1 rad down, heading along its path, around a
//!   rounded rectangle inset in the 6 m × 5 m room (corners (1.2, 1.0) – (4.8, 4.0), corner
//!   radius 0.8 m), counter-clockwise seen from above. World frame: x east, y north, z up.
//! - Straights move ≤ 1.5 cm per frame (every 4th frame is a keyframe); the quarter-circle
//!   corners move ~1.5 cm and turn ~0.0187 rad per frame (every 3rd is a keyframe).
//! - **Pause**: 20 frames standing still half-way up the east leg (all redundant).
//! - **Turn in place**: half-way along the north leg the camera turns +π/2 towards the room
//!   centre at ~0.02 rad per frame and back again (79 + 79 frames). Positions stay put while
//!   orientations separate: keyframes on the way out (every 3rd frame), none on the way back.
//! - The lap closes on its start and repeats exactly, so a second lap adds no keyframes.
//!
//! One lap is [`lap_len`] = 970 frames (32 s at 30 fps). Frame `i` uses lap position
//! `i % lap_len()`. Quaternions are computed from an orthonormal matrix, normalised, and
//! signed `w >= 0`.

use std::f64::consts::{FRAC_PI_2, PI};

use crate::source::WorldFromCamera;

/// Camera height above the floor, metres.
pub const CAMERA_HEIGHT_M: f64 = 1.2;
/// Downward pitch of the optical axis, radians (looks roughly horizontally, sees some floor).
pub const PITCH_DOWN_RAD: f64 = 0.1;
/// Largest distance moved per frame on straights and corners, metres.
pub const STEP_M: f64 = 0.015;
/// Largest heading change per frame while turning in place, radians.
pub const TURN_STEP_RAD: f64 = 0.02;
/// Frames of the stationary pause.
pub const PAUSE_FRAMES: u64 = 20;
/// Corner radius of the rounded-rectangle path, metres.
pub const CORNER_RADIUS_M: f64 = 0.8;

// The path rectangle before rounding (world x, y in metres).
const X0: f64 = 1.2;
const X1: f64 = 4.8;
const Y0: f64 = 1.0;
const Y1: f64 = 4.0;
const R: f64 = CORNER_RADIUS_M;

/// What the camera does during a part of the lap (handy for tests and logs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Moving straight ahead.
    Straight,
    /// Moving along a quarter circle, turning left.
    Corner,
    /// Standing still.
    Pause,
    /// Turning on the spot.
    TurnInPlace,
}

#[derive(Debug, Clone, Copy)]
enum Motion {
    Line {
        from: [f64; 2],
        to: [f64; 2],
        yaw: f64,
    },
    /// Counter-clockwise quarter circle around `centre`, starting at heading `yaw_from`.
    Arc {
        centre: [f64; 2],
        yaw_from: f64,
    },
    Still {
        at: [f64; 2],
        yaw: f64,
    },
    Turn {
        at: [f64; 2],
        yaw_from: f64,
        yaw_to: f64,
    },
}

#[derive(Debug, Clone, Copy)]
struct Segment {
    motion: Motion,
    frames: u64,
}

/// Frames needed to cover `amount` with steps of at most `step` (the tolerance keeps an
/// exact multiple from gaining a frame through rounding).
fn frames_for(amount: f64, step: f64) -> u64 {
    (amount / step - 1e-9).ceil().max(1.0) as u64
}

fn line(from: [f64; 2], to: [f64; 2], yaw: f64) -> Segment {
    let len = (to[0] - from[0]).hypot(to[1] - from[1]);
    Segment { motion: Motion::Line { from, to, yaw }, frames: frames_for(len, STEP_M) }
}

fn arc(centre: [f64; 2], yaw_from: f64) -> Segment {
    Segment { motion: Motion::Arc { centre, yaw_from }, frames: frames_for(R * FRAC_PI_2, STEP_M) }
}

fn turn(at: [f64; 2], yaw_from: f64, yaw_to: f64) -> Segment {
    Segment {
        motion: Motion::Turn { at, yaw_from, yaw_to },
        frames: frames_for((yaw_to - yaw_from).abs(), TURN_STEP_RAD),
    }
}

fn segments() -> [Segment; 13] {
    let east_mid = [X1, 0.5 * (Y0 + Y1)];
    let north_mid = [0.5 * (X0 + X1), Y1];
    [
        line([X0 + R, Y0], [X1 - R, Y0], 0.0),
        arc([X1 - R, Y0 + R], 0.0),
        line([X1, Y0 + R], east_mid, FRAC_PI_2),
        Segment { motion: Motion::Still { at: east_mid, yaw: FRAC_PI_2 }, frames: PAUSE_FRAMES },
        line(east_mid, [X1, Y1 - R], FRAC_PI_2),
        arc([X1 - R, Y1 - R], FRAC_PI_2),
        line([X1 - R, Y1], north_mid, PI),
        turn(north_mid, PI, PI + FRAC_PI_2),
        turn(north_mid, PI + FRAC_PI_2, PI),
        line(north_mid, [X0 + R, Y1], PI),
        arc([X0 + R, Y1 - R], PI),
        line([X0, Y1 - R], [X0, Y0 + R], PI + FRAC_PI_2),
        arc([X0 + R, Y0 + R], PI + FRAC_PI_2),
    ]
}

/// Frames in one lap of the loop.
pub fn lap_len() -> u64 {
    segments().iter().map(|s| s.frames).sum()
}

/// Where in the lap frame `i` falls: the segment and the fraction `t` in `[0, 1)` through it.
fn locate(i: u64) -> (Segment, f64) {
    let segs = segments();
    let mut k = i % lap_len();
    for s in segs {
        if k < s.frames {
            return (s, k as f64 / s.frames as f64);
        }
        k -= s.frames;
    }
    // Unreachable: k < lap_len() = sum of frames. Fall back to the lap start.
    (segs[0], 0.0)
}

/// The phase of frame `i`.
pub fn phase(i: u64) -> Phase {
    match locate(i).0.motion {
        Motion::Line { .. } => Phase::Straight,
        Motion::Arc { .. } => Phase::Corner,
        Motion::Still { .. } => Phase::Pause,
        Motion::Turn { .. } => Phase::TurnInPlace,
    }
}

/// Camera position (x, y) and heading (radians, 0 = +x, counter-clockwise) of frame `i`.
fn planar(i: u64) -> ([f64; 2], f64) {
    let (seg, t) = locate(i);
    match seg.motion {
        Motion::Line { from, to, yaw } => {
            ([from[0] + t * (to[0] - from[0]), from[1] + t * (to[1] - from[1])], yaw)
        }
        Motion::Arc { centre, yaw_from } => {
            let yaw = yaw_from + t * FRAC_PI_2;
            // Turning left around `centre`, the centre lies to the left of the heading.
            ([centre[0] + R * yaw.sin(), centre[1] - R * yaw.cos()], yaw)
        }
        Motion::Still { at, yaw } => (at, yaw),
        Motion::Turn { at, yaw_from, yaw_to } => (at, yaw_from + t * (yaw_to - yaw_from)),
    }
}

/// `world_from_camera` of a camera at `xy` (height [`CAMERA_HEIGHT_M`]) with heading `yaw`,
/// pitched down by [`PITCH_DOWN_RAD`], no roll.
pub fn camera_pose(xy: [f64; 2], yaw: f64) -> WorldFromCamera {
    let (sp, cp) = PITCH_DOWN_RAD.sin_cos();
    let (sy, cy) = yaw.sin_cos();
    // Camera axes in the world: z forward, x right, y = z × x (down, tilted back).
    let f = [cp * cy, cp * sy, -sp];
    let r = [sy, -cy, 0.0];
    let d = [f[1] * r[2] - f[2] * r[1], f[2] * r[0] - f[0] * r[2], f[0] * r[1] - f[1] * r[0]];
    let m = [[r[0], d[0], f[0]], [r[1], d[1], f[1]], [r[2], d[2], f[2]]];
    WorldFromCamera::from_rotation_rows([xy[0], xy[1], CAMERA_HEIGHT_M], &m)
}

/// `world_from_camera` of frame `i` (periodic with [`lap_len`]).
pub fn pose(i: u64) -> WorldFromCamera {
    let (xy, yaw) = planar(i);
    camera_pose(xy, yaw)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dist(a: &WorldFromCamera, b: &WorldFromCamera) -> f64 {
        let t = (0..3).map(|k| (a.translation_m()[k] - b.translation_m()[k]).powi(2)).sum::<f64>();
        t.sqrt()
    }

    fn angle(a: &WorldFromCamera, b: &WorldFromCamera) -> f64 {
        let dot: f64 = (0..4).map(|k| a.quat_xyzw()[k] * b.quat_xyzw()[k]).sum();
        2.0 * dot.abs().min(1.0).acos()
    }

    /// The agent's rule, by brute force.
    fn keyframes(poses: &[WorldFromCamera]) -> Vec<usize> {
        let mut kept: Vec<usize> = Vec::new();
        for (i, p) in poses.iter().enumerate() {
            if !kept.iter().any(|&k| dist(&poses[k], p) <= 0.05 && angle(&poses[k], p) <= 0.05) {
                kept.push(i);
            }
        }
        kept
    }

    #[test]
    fn lap_is_as_documented() {
        assert_eq!(lap_len(), 970);
        assert_eq!(pose(0), pose(lap_len()));
        assert_eq!(pose(123), pose(123 + 5 * lap_len()));
    }

    #[test]
    fn unit_quaternions_and_small_steps() {
        let n = lap_len() + 1;
        for i in 0..n {
            let p = pose(i);
            let q = p.quat_xyzw();
            let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
            assert!((norm - 1.0).abs() < 1e-12, "frame {i}: |q| = {norm}");
            assert!((p.translation_m()[2] - CAMERA_HEIGHT_M).abs() < 1e-12);
            if i > 0 {
                let prev = pose(i - 1);
                assert!(dist(&prev, &p) <= STEP_M + 1e-9, "frame {i} moved {}", dist(&prev, &p));
                assert!(angle(&prev, &p) <= TURN_STEP_RAD + 1e-9, "frame {i} turned {}", angle(&prev, &p));
            }
        }
    }

    #[test]
    fn pause_and_turn_behave() {
        let phases: Vec<Phase> = (0..lap_len()).map(phase).collect();
        let pause: Vec<u64> = (0..lap_len()).filter(|&i| phases[i as usize] == Phase::Pause).collect();
        assert_eq!(pause.len() as u64, PAUSE_FRAMES);
        assert!(pause.windows(2).all(|w| pose(w[0]) == pose(w[1])));
        let turn: Vec<u64> = (0..lap_len()).filter(|&i| phases[i as usize] == Phase::TurnInPlace).collect();
        assert_eq!(turn.len(), 158);
        let first = pose(turn[0]);
        let widest = turn.iter().map(|&i| angle(&first, &pose(i))).fold(0.0, f64::max);
        assert!((widest - FRAC_PI_2).abs() < 0.03, "{widest}");
        assert!(turn.iter().all(|&i| pose(i).translation_m() == first.translation_m()));
    }

    #[test]
    fn keyframe_rule_is_exercised() {
        let lap = lap_len() as usize;
        let poses: Vec<WorldFromCamera> = (0..2 * lap as u64).map(pose).collect();
        let one = keyframes(&poses[..lap]);
        let two = keyframes(&poses);
        // Roughly every 3rd to 5th frame is kept on lap one; lap two adds nothing new.
        assert!(one.len() * 3 <= lap && one.len() * 6 >= lap, "{} keyframes in {lap}", one.len());
        assert_eq!(two.len(), one.len());
        // The turn out adds keyframes although the position does not change.
        let turn_kf = one.iter().filter(|&&i| phase(i as u64) == Phase::TurnInPlace).count();
        assert!((20..=30).contains(&turn_kf), "{turn_kf}");
        // Standing still: at most the first pause frame is new.
        let pause_kf = one.iter().filter(|&&i| phase(i as u64) == Phase::Pause).count();
        assert!(pause_kf <= 1, "{pause_kf}");
    }
}
