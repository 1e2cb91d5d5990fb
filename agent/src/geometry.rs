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

    /// `self ∘ other`: with `self = a_from_b` and `other = b_from_c`, the pose `a_from_c`
    /// (e.g. `baseline_from_run ∘ run_from_camera = baseline_from_camera`).
    pub fn compose(&self, other: &Pose) -> Pose {
        let [x1, y1, z1, w1] = self.quat_xyzw;
        let [x2, y2, z2, w2] = other.quat_xyzw;
        let q = [
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        ];
        let r = self.rotate(&other.translation_m);
        let t = &self.translation_m;
        Pose { translation_m: [r[0] + t[0], r[1] + t[1], r[2] + t[2]], quat_xyzw: quat_normalized(&q) }
    }

    /// The vector `v` rotated by this pose's rotation (no translation).
    pub fn rotate(&self, v: &[f64; 3]) -> [f64; 3] {
        let [x, y, z, w] = self.quat_xyzw;
        // v + 2w (u × v) + 2 u × (u × v), u = (x, y, z).
        let c = [y * v[2] - z * v[1], z * v[0] - x * v[2], x * v[1] - y * v[0]];
        let cc = [y * c[2] - z * c[1], z * c[0] - x * c[2], x * c[1] - y * c[0]];
        [v[0] + 2.0 * (w * c[0] + cc[0]), v[1] + 2.0 * (w * c[1] + cc[1]), v[2] + 2.0 * (w * c[2] + cc[2])]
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
    fn compose_chains_frames() {
        let yaw = |t: f64| [0.0, 0.0, (t / 2.0).sin(), (t / 2.0).cos()];
        // a_from_b: 90° about z, then shifted by (1, 0, 0); b_from_c: shifted by (1, 0, 0).
        let a_from_b = Pose { translation_m: [1.0, 0.0, 0.0], quat_xyzw: yaw(std::f64::consts::FRAC_PI_2) };
        let b_from_c = Pose { translation_m: [1.0, 0.0, 0.0], quat_xyzw: yaw(0.3) };
        let a_from_c = a_from_b.compose(&b_from_c);
        let t = a_from_c.translation_m;
        assert!((t[0] - 1.0).abs() < 1e-12 && (t[1] - 1.0).abs() < 1e-12 && t[2].abs() < 1e-12, "{t:?}");
        assert!(rotation_angle_between(&a_from_c.quat_xyzw, &yaw(std::f64::consts::FRAC_PI_2 + 0.3)) < 1e-9);
        let identity = Pose { translation_m: [0.0; 3], quat_xyzw: [0.0, 0.0, 0.0, 1.0] };
        let same = identity.compose(&b_from_c);
        assert!(dist2(&same.translation_m, &b_from_c.translation_m) < 1e-24);
        assert!(rotation_angle_between(&same.quat_xyzw, &b_from_c.quat_xyzw) < 1e-7);
    }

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
