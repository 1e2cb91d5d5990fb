//! Small rigid-body helpers on `[f64; N]` (poses arrive as translation + unit quaternion).

/// A rigid pose `world_from_camera`: translation (metres) and unit quaternion `x, y, z, w`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Camera centre in the world frame, metres.
    pub translation_m: [f64; 3],
    /// Unit quaternion `x, y, z, w`.
    pub quat_xyzw: [f64; 4],
}

impl Pose {
    /// The pose with rotation matrix `r` (rows; proper rotation) and translation `t`.
    pub fn from_rotation(t: [f64; 3], r: &[[f64; 3]; 3]) -> Pose {
        Pose { translation_m: t, quat_xyzw: quat_from_rotation(r) }
    }
}

/// Unit quaternion `x, y, z, w` (sign chosen so that `w >= 0`) of a rotation matrix (rows;
/// proper rotation), by Shepperd's method: pivot on the largest of the trace and the diagonal.
pub fn quat_from_rotation(r: &[[f64; 3]; 3]) -> [f64; 4] {
    let tr = r[0][0] + r[1][1] + r[2][2];
    let q = if tr > 0.0 {
        let s = (tr + 1.0).sqrt() * 2.0;
        [(r[2][1] - r[1][2]) / s, (r[0][2] - r[2][0]) / s, (r[1][0] - r[0][1]) / s, 0.25 * s]
    } else if r[0][0] > r[1][1] && r[0][0] > r[2][2] {
        let s = (1.0 + r[0][0] - r[1][1] - r[2][2]).sqrt() * 2.0;
        [0.25 * s, (r[0][1] + r[1][0]) / s, (r[0][2] + r[2][0]) / s, (r[2][1] - r[1][2]) / s]
    } else if r[1][1] > r[2][2] {
        let s = (1.0 + r[1][1] - r[0][0] - r[2][2]).sqrt() * 2.0;
        [(r[0][1] + r[1][0]) / s, 0.25 * s, (r[1][2] + r[2][1]) / s, (r[0][2] - r[2][0]) / s]
    } else {
        let s = (1.0 + r[2][2] - r[0][0] - r[1][1]).sqrt() * 2.0;
        [(r[0][2] + r[2][0]) / s, (r[1][2] + r[2][1]) / s, 0.25 * s, (r[1][0] - r[0][1]) / s]
    };
    let q = quat_normalized(&q);
    if q[3] < 0.0 { [-q[0], -q[1], -q[2], -q[3]] } else { q }
}

/// Euclidean norm of a quaternion.
pub fn quat_norm(q: &[f64; 4]) -> f64 {
    (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt()
}

/// The quaternion scaled to unit norm (callers check the norm is near 1 first).
pub fn quat_normalized(q: &[f64; 4]) -> [f64; 4] {
    let n = quat_norm(q);
    [q[0] / n, q[1] / n, q[2] / n, q[3] / n]
}

/// Geodesic angle between two orientations, radians in `[0, pi]` (sign of `q` irrelevant).
pub fn rotation_angle_between(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    let dot = (a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]).abs().min(1.0);
    2.0 * dot.acos()
}

/// Squared distance between two points.
pub fn dist2(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    let d = [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn angle_between_rotations_about_z() {
        let yaw = |t: f64| [0.0, 0.0, (t / 2.0).sin(), (t / 2.0).cos()];
        assert!((rotation_angle_between(&yaw(0.1), &yaw(0.3)) - 0.2).abs() < 1e-12);
        let q = yaw(1.0);
        let neg = [-q[0], -q[1], -q[2], -q[3]];
        assert!(rotation_angle_between(&q, &neg) < 1e-6);
        assert!(
            (rotation_angle_between(&yaw(0.0), &yaw(std::f64::consts::PI)) - std::f64::consts::PI).abs()
                < 1e-9
        );
    }
}
