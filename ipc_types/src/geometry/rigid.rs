//! Rigid transforms on rotation matrices, for the solvers that compose, invert and
//! differentiate rotations as matrices: registration's PnP and its refinement, the 3D-3D check
//! and the run aligner. They are nalgebra's `IsometryMatrix3<f64>`; [`WorldFromCamera`]
//! (quaternion) stays the form of poses on the wire and everywhere else, and
//! [`WorldFromCamera::to_rigid`] / [`WorldFromCamera::from_rigid`] are the only crossings.
//!
//! nalgebra's products of 3×3 matrices and vectors sum in the same order as the hand-written
//! ones they replaced (checked bit for bit below), so registration's figures did not move.
//! The conversions, the exponential map and the rotation angle are written out where
//! nalgebra's own differ in the last bit (and, for the angle, give NaN just above 1).

use nalgebra::{IsometryMatrix3, Matrix3, Point3, Rotation3, Translation3, Vector3};

use super::WorldFromCamera;

/// A rigid transform `y = r x + t` with its rotation as a matrix.
pub type Rigid = IsometryMatrix3<f64>;

/// The rigid transform with rotation matrix `r` (taken as it is) and translation `t`.
pub fn rigid(r: Matrix3<f64>, t: Vector3<f64>) -> Rigid {
    Rigid::from_parts(Translation3::from(t), Rotation3::from_matrix_unchecked(r))
}

/// `x · p`: point `p` mapped by `x` (a world point into the camera, a run's point into its
/// baseline's frame). Inlined: the solvers call it per point, inside their loops.
#[inline]
pub fn transform_point(x: &Rigid, p: &Vector3<f64>) -> Vector3<f64> {
    (x * Point3::from(*p)).coords
}

/// True when every entry of `x` is finite.
pub fn rigid_is_finite(x: &Rigid) -> bool {
    x.translation.vector.iter().chain(x.rotation.matrix().iter()).all(|v| v.is_finite())
}

/// Rotation by the axis-angle vector `w` (Rodrigues: `I + a K + b K²`).
pub fn exp_so3(w: &Vector3<f64>) -> Matrix3<f64> {
    let th = w.norm();
    let k = w.cross_matrix();
    let (a, b) = if th < 1e-8 { (1.0, 0.5) } else { (th.sin() / th, (1.0 - th.cos()) / (th * th)) };
    let kk = k * k;
    Matrix3::from_fn(|i, j| {
        let one = if i == j { 1.0 } else { 0.0 };
        one + (a * k[(i, j)] + b * kk[(i, j)])
    })
}

/// Rotation angle of a rotation matrix, radians in `[0, pi]` (the trace's cosine clamped,
/// so a matrix a rounding away from the identity gives 0, not NaN).
pub fn rotation_angle(m: &Matrix3<f64>) -> f64 {
    ((m[(0, 0)] + m[(1, 1)] + m[(2, 2)] - 1.0) / 2.0).clamp(-1.0, 1.0).acos()
}

/// Angle between the rotations of `a` and `b`, radians.
pub fn angle_between(a: &Rigid, b: &Rigid) -> f64 {
    rotation_angle(&(a.rotation.matrix().transpose() * b.rotation.matrix()))
}

impl WorldFromCamera {
    /// As a rigid transform on a rotation matrix: the quaternion's matrix as it is (not
    /// renormalised, unlike [`Self::rotation_rows`]).
    pub fn to_rigid(&self) -> Rigid {
        let rows = super::quaternion_rows(self.quat_xyzw());
        rigid(Matrix3::from_fn(|i, j| rows[i][j]), Vector3::from(self.translation_m()))
    }

    /// From a rigid transform (the quaternion by [`Self::from_rotation_rows`], `w >= 0`).
    pub fn from_rigid(x: &Rigid) -> Self {
        let m = x.rotation.matrix();
        let rows: [[f64; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)]));
        Self::from_rotation_rows(x.translation.vector.into(), &rows)
    }

    /// `t ∘ self` through the rotation-matrix form (e.g. `baseline_from_run ∘ run_from_camera`
    /// for an aligned run).
    pub fn transformed_by(&self, t: &Rigid) -> Self {
        Self::from_rigid(&(t * self.to_rigid()))
    }
}

/// The rigid transform `dst ≈ r src + t` minimising the (weighted) squared distances: the
/// closed form of Kabsch and Umeyama (without scale) by nalgebra's SVD of the cross-covariance,
/// with the reflection case turned into the nearest proper rotation. `None` for fewer than 3
/// pairs or degenerate input.
pub fn absolute_orientation(
    src: &[Vector3<f64>],
    dst: &[Vector3<f64>],
    weights: Option<&[f64]>,
) -> Option<Rigid> {
    let n = src.len();
    if n < 3 || dst.len() != n || weights.is_some_and(|w| w.len() != n) {
        return None;
    }
    let w = |i: usize| weights.map_or(1.0, |w| w[i]);
    let ws: f64 = (0..n).map(w).sum();
    if ws <= 0.0 || !ws.is_finite() {
        return None;
    }
    let cs = (0..n).fold(Vector3::zeros(), |c, i| c + src[i] * w(i)) / ws;
    let cd = (0..n).fold(Vector3::zeros(), |c, i| c + dst[i] * w(i)) / ws;
    let h = (0..n).fold(Matrix3::zeros(), |h, i| h + (src[i] - cs) * (dst[i] - cd).transpose() * w(i));
    if !h.iter().all(|v| v.is_finite()) {
        return None;
    }
    let svd = h.svd(true, true);
    let (u, v) = (svd.u?, svd.v_t?.transpose());
    let d = (v * u.transpose()).determinant().signum();
    let r = v * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * u.transpose();
    let t = cd - r * cs;
    let out = rigid(r, t);
    rigid_is_finite(&out).then_some(out)
}

#[cfg(test)]
mod tests;
