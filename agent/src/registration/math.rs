//! Small dense linear algebra for registration: 3×3 rotations, rigid transforms, quaternion
//! conversion, the exponential map, the symmetric solver of the 6×6 normal equations
//! (nalgebra's Cholesky) and the closed-form absolute orientation (nalgebra's SVD) used by the
//! 3D-3D check and the run aligner.

use ipc_types::geometry::WorldFromCamera;
use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

/// A 3-vector.
pub type V3 = [f64; 3];
/// A row-major 3×3 matrix.
pub type M3 = [[f64; 3]; 3];

/// The identity matrix.
pub const I3: M3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

/// `a + b`.
pub fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

/// `a − b`.
pub fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// `k a`.
pub fn scale(a: V3, k: f64) -> V3 {
    [a[0] * k, a[1] * k, a[2] * k]
}

/// Dot product.
pub fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Cross product.
pub fn cross(a: V3, b: V3) -> V3 {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

/// Euclidean norm.
pub fn norm(a: V3) -> f64 {
    dot(a, a).sqrt()
}

/// `m v`.
pub fn mul_mv(m: &M3, v: V3) -> V3 {
    [dot(m[0], v), dot(m[1], v), dot(m[2], v)]
}

/// `mᵀ v`.
pub fn mul_mtv(m: &M3, v: V3) -> V3 {
    [
        m[0][0] * v[0] + m[1][0] * v[1] + m[2][0] * v[2],
        m[0][1] * v[0] + m[1][1] * v[1] + m[2][1] * v[2],
        m[0][2] * v[0] + m[1][2] * v[1] + m[2][2] * v[2],
    ]
}

/// `a b`.
pub fn mul_mm(a: &M3, b: &M3) -> M3 {
    let mut r = [[0.0; 3]; 3];
    for (i, row) in r.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
        }
    }
    r
}

/// `mᵀ`.
pub fn transpose(m: &M3) -> M3 {
    [[m[0][0], m[1][0], m[2][0]], [m[0][1], m[1][1], m[2][1]], [m[0][2], m[1][2], m[2][2]]]
}

/// Rotation matrix of the unit quaternion `x, y, z, w`.
pub fn quat_to_mat(q: &[f64; 4]) -> M3 {
    let [x, y, z, w] = *q;
    [
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)],
        [2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)],
        [2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)],
    ]
}

/// Unit quaternion `x, y, z, w` (w ≥ 0) of a rotation matrix.
pub fn mat_to_quat(m: &M3) -> [f64; 4] {
    WorldFromCamera::from_rotation_rows([0.0; 3], m).quat_xyzw()
}

/// Rotation by the axis-angle vector `w` (Rodrigues).
pub fn exp_so3(w: V3) -> M3 {
    let th = norm(w);
    let k = [[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]];
    let (a, b) = if th < 1e-8 { (1.0, 0.5) } else { (th.sin() / th, (1.0 - th.cos()) / (th * th)) };
    let kk = mul_mm(&k, &k);
    let mut r = I3;
    for i in 0..3 {
        for j in 0..3 {
            r[i][j] += a * k[i][j] + b * kk[i][j];
        }
    }
    r
}

/// Rotation angle of a rotation matrix, radians.
pub fn rotation_angle(m: &M3) -> f64 {
    ((m[0][0] + m[1][1] + m[2][2] - 1.0) / 2.0).clamp(-1.0, 1.0).acos()
}

/// A rigid transform `y = r x + t`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rigid {
    /// Rotation.
    pub r: M3,
    /// Translation.
    pub t: V3,
}

impl Rigid {
    /// The identity.
    pub const IDENTITY: Rigid = Rigid { r: I3, t: [0.0; 3] };

    /// From a pose (`world_from_camera`).
    pub fn from_pose(p: &WorldFromCamera) -> Self {
        Self { r: quat_to_mat(&p.quat_xyzw()), t: p.translation_m() }
    }

    /// As a pose.
    pub fn to_pose(&self) -> WorldFromCamera {
        WorldFromCamera::from_parts(self.t, mat_to_quat(&self.r))
    }

    /// Applies the transform to a point.
    pub fn apply(&self, x: V3) -> V3 {
        add(mul_mv(&self.r, x), self.t)
    }

    /// The inverse transform.
    pub fn inverse(&self) -> Rigid {
        let rt = transpose(&self.r);
        Rigid { r: rt, t: scale(mul_mv(&rt, self.t), -1.0) }
    }

    /// `self ∘ other` (apply `other` first).
    pub fn compose(&self, other: &Rigid) -> Rigid {
        Rigid { r: mul_mm(&self.r, &other.r), t: self.apply(other.t) }
    }

    /// True when every entry is finite.
    pub fn is_finite(&self) -> bool {
        self.t.iter().chain(self.r.iter().flatten()).all(|v| v.is_finite())
    }
}

/// Solves the symmetric positive-definite system `a x = b` (nalgebra's Cholesky, which reads the
/// lower triangle); `None` when `a` is not positive definite or the solution is not finite.
pub fn solve_spd<const N: usize>(a: &[[f64; N]; N], b: &[f64; N]) -> Option<[f64; N]> {
    let m = SMatrix::<f64, N, N>::from_fn(|i, j| a[i][j]);
    let x = m.cholesky()?.solve(&SVector::<f64, N>::from_column_slice(b));
    x.iter().all(|v| v.is_finite()).then(|| std::array::from_fn(|i| x[i]))
}

/// The rigid transform `dst ≈ r src + t` minimising the (weighted) squared distances: the
/// closed form of Kabsch and Umeyama (without scale) by nalgebra's SVD of the cross-covariance,
/// with the reflection case turned into the nearest proper rotation. `None` for fewer than 3
/// pairs or degenerate input.
pub fn absolute_orientation(src: &[V3], dst: &[V3], weights: Option<&[f64]>) -> Option<Rigid> {
    let n = src.len();
    if n < 3 || dst.len() != n || weights.is_some_and(|w| w.len() != n) {
        return None;
    }
    let w = |i: usize| weights.map_or(1.0, |w| w[i]);
    let ws: f64 = (0..n).map(w).sum();
    if ws <= 0.0 || !ws.is_finite() {
        return None;
    }
    let cs = (0..n).fold(Vector3::zeros(), |c, i| c + Vector3::from(src[i]) * w(i)) / ws;
    let cd = (0..n).fold(Vector3::zeros(), |c, i| c + Vector3::from(dst[i]) * w(i)) / ws;
    let h = (0..n).fold(Matrix3::zeros(), |h, i| {
        h + (Vector3::from(src[i]) - cs) * (Vector3::from(dst[i]) - cd).transpose() * w(i)
    });
    if !h.iter().all(|v| v.is_finite()) {
        return None;
    }
    let svd = h.svd(true, true);
    let (u, v) = (svd.u?, svd.v_t?.transpose());
    let d = (v * u.transpose()).determinant().signum();
    let r = v * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * u.transpose();
    let t = cd - r * cs;
    let out = Rigid { r: std::array::from_fn(|i| std::array::from_fn(|j| r[(i, j)])), t: t.into() };
    out.is_finite().then_some(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The hand-written solvers nalgebra replaced, kept as the reference the new ones must agree
    /// with: Cholesky by hand, and Horn's quaternion method with cyclic Jacobi rotations.
    mod old {
        use super::super::{Rigid, V3, add, mul_mv, quat_to_mat, scale, sub};

        /// Solves the symmetric positive-definite system `a x = b` (Cholesky); `None` when `a` is not
        /// positive definite.
        pub fn solve_spd<const N: usize>(a: &[[f64; N]; N], b: &[f64; N]) -> Option<[f64; N]> {
            let mut l = [[0.0; N]; N];
            for i in 0..N {
                for j in 0..=i {
                    let mut s = a[i][j];
                    for k in 0..j {
                        s -= l[i][k] * l[j][k];
                    }
                    if i == j {
                        if s <= 0.0 || !s.is_finite() {
                            return None;
                        }
                        l[i][i] = s.sqrt();
                    } else {
                        l[i][j] = s / l[j][j];
                    }
                }
            }
            let mut y = [0.0; N];
            for i in 0..N {
                let mut s = b[i];
                for k in 0..i {
                    s -= l[i][k] * y[k];
                }
                y[i] = s / l[i][i];
            }
            let mut x = [0.0; N];
            for i in (0..N).rev() {
                let mut s = y[i];
                for k in i + 1..N {
                    s -= l[k][i] * x[k];
                }
                x[i] = s / l[i][i];
            }
            Some(x)
        }

        /// Largest eigenvector of a symmetric 4×4 matrix (cyclic Jacobi rotations).
        pub fn top_eigenvector4(mut a: [[f64; 4]; 4]) -> [f64; 4] {
            let mut v = [[0.0; 4]; 4];
            for (i, row) in v.iter_mut().enumerate() {
                row[i] = 1.0;
            }
            for _sweep in 0..30 {
                let off: f64 = (0..4)
                    .flat_map(|i| (0..4).filter(move |&j| j != i).map(move |j| (i, j)))
                    .map(|(i, j)| a[i][j] * a[i][j])
                    .sum();
                if off < 1e-30 {
                    break;
                }
                for p in 0..4 {
                    for q in p + 1..4 {
                        if a[p][q].abs() < 1e-300 {
                            continue;
                        }
                        let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                        let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                        let t = if theta == 0.0 { 1.0 } else { t };
                        let c = 1.0 / (t * t + 1.0).sqrt();
                        let s = t * c;
                        for k in 0..4 {
                            let akp = a[k][p];
                            let akq = a[k][q];
                            a[k][p] = c * akp - s * akq;
                            a[k][q] = s * akp + c * akq;
                        }
                        for k in 0..4 {
                            let apk = a[p][k];
                            let aqk = a[q][k];
                            a[p][k] = c * apk - s * aqk;
                            a[q][k] = s * apk + c * aqk;
                        }
                        for row in v.iter_mut() {
                            let vkp = row[p];
                            let vkq = row[q];
                            row[p] = c * vkp - s * vkq;
                            row[q] = s * vkp + c * vkq;
                        }
                    }
                }
            }
            let mut best = 0;
            for i in 1..4 {
                if a[i][i] > a[best][best] {
                    best = i;
                }
            }
            [v[0][best], v[1][best], v[2][best], v[3][best]]
        }

        /// The rigid transform `dst ≈ r src + t` minimising the (weighted) squared distances (Horn's
        /// closed form with unit quaternions). `None` for fewer than 3 pairs or degenerate input.
        pub fn absolute_orientation(src: &[V3], dst: &[V3], weights: Option<&[f64]>) -> Option<Rigid> {
            let n = src.len();
            if n < 3 || dst.len() != n || weights.is_some_and(|w| w.len() != n) {
                return None;
            }
            let w = |i: usize| weights.map_or(1.0, |w| w[i]);
            let mut ws = 0.0;
            let mut cs = [0.0; 3];
            let mut cd = [0.0; 3];
            for i in 0..n {
                ws += w(i);
                cs = add(cs, scale(src[i], w(i)));
                cd = add(cd, scale(dst[i], w(i)));
            }
            if ws <= 0.0 || !ws.is_finite() {
                return None;
            }
            cs = scale(cs, 1.0 / ws);
            cd = scale(cd, 1.0 / ws);
            let mut s = [[0.0; 3]; 3];
            for i in 0..n {
                let a = sub(src[i], cs);
                let b = sub(dst[i], cd);
                for (r, row) in s.iter_mut().enumerate() {
                    for (c, v) in row.iter_mut().enumerate() {
                        *v += w(i) * a[r] * b[c];
                    }
                }
            }
            let [[sxx, sxy, sxz], [syx, syy, syz], [szx, szy, szz]] = s;
            let k = [
                [sxx + syy + szz, syz - szy, szx - sxz, sxy - syx],
                [syz - szy, sxx - syy - szz, sxy + syx, szx + sxz],
                [szx - sxz, sxy + syx, -sxx + syy - szz, syz + szy],
                [sxy - syx, szx + sxz, syz + szy, -sxx - syy + szz],
            ];
            let q = top_eigenvector4(k);
            // Horn's quaternion is (w, x, y, z).
            let quat = [q[1], q[2], q[3], q[0]];
            let n = (quat.iter().map(|v| v * v).sum::<f64>()).sqrt();
            if !(n.is_finite() && n > 0.5) {
                return None;
            }
            let r = quat_to_mat(&[quat[0] / n, quat[1] / n, quat[2] / n, quat[3] / n]);
            let t = sub(cd, mul_mv(&r, cs));
            let out = Rigid { r, t };
            out.is_finite().then_some(out)
        }
    }

    fn rigid_from(w: V3, t: V3) -> Rigid {
        Rigid { r: exp_so3(w), t }
    }

    #[test]
    fn quaternion_round_trip_and_inverse() {
        let r = rigid_from([0.3, -1.2, 2.0], [1.0, 2.0, -3.0]);
        let q = mat_to_quat(&r.r);
        let back = quat_to_mat(&q);
        for i in 0..3 {
            for j in 0..3 {
                assert!((back[i][j] - r.r[i][j]).abs() < 1e-12);
            }
        }
        let id = r.compose(&r.inverse());
        assert!(rotation_angle(&id.r) < 1e-6 && norm(id.t) < 1e-12);
        assert!((rotation_angle(&exp_so3([0.0, 0.0, 0.7])) - 0.7).abs() < 1e-12);
    }

    #[test]
    fn spd_solver() {
        let a = [[4.0, 1.0, 0.0], [1.0, 3.0, 0.5], [0.0, 0.5, 2.0]];
        let x = solve_spd(&a, &[1.0, 2.0, 3.0]).unwrap();
        for i in 0..3 {
            let r: f64 = (0..3).map(|j| a[i][j] * x[j]).sum();
            assert!((r - [1.0, 2.0, 3.0][i]).abs() < 1e-12);
        }
        assert!(solve_spd(&[[1.0, 2.0], [2.0, 1.0]], &[1.0, 1.0]).is_none());
    }

    proptest! {
        #[test]
        fn horn_recovers_random_rigid(w in proptest::array::uniform3(-3.0f64..3.0),
                                      t in proptest::array::uniform3(-5.0f64..5.0),
                                      pts in proptest::collection::vec(proptest::array::uniform3(-2.0f64..2.0), 4..30)) {
            let g = rigid_from(w, t);
            let dst: Vec<V3> = pts.iter().map(|p| g.apply(*p)).collect();
            // Skip nearly collinear clouds (the rotation is then not determined).
            let c = pts.iter().fold([0.0; 3], |a, p| add(a, *p));
            let c = scale(c, 1.0 / pts.len() as f64);
            let spread = pts.iter().map(|p| norm(cross(sub(p[..].try_into().unwrap(), c), sub(pts[0], c)))).fold(0.0, f64::max);
            prop_assume!(spread > 0.1);
            let est = absolute_orientation(&pts, &dst, None).unwrap();
            let err = est.inverse().compose(&g);
            prop_assert!(rotation_angle(&err.r) < 1e-6, "rot {}", rotation_angle(&err.r));
            prop_assert!(norm(err.t) < 1e-6);
            // And it agrees with Horn's method, on noisy pairs too.
            let noisy: Vec<V3> = dst.iter().enumerate().map(|(i, p)| add(*p, [0.01 * ((i * 7 % 5) as f64 - 2.0), 0.0, 0.005])).collect();
            let (new, old) = (absolute_orientation(&pts, &noisy, None).unwrap(), old::absolute_orientation(&pts, &noisy, None).unwrap());
            // Entry by entry (an angle from acos near 1 cannot resolve 1e-9).
            let close = new.r.as_flattened().iter().chain(&new.t).zip(old.r.as_flattened().iter().chain(&old.t)).all(|(a, b)| (a - b).abs() < 1e-9);
            prop_assert!(close, "{new:?} vs {old:?}");
        }

        #[test]
        fn cholesky_agrees_with_the_hand_written_one(m in proptest::array::uniform6(proptest::array::uniform6(-1.0f64..1.0)),
                                                      b in proptest::array::uniform6(-10.0f64..10.0)) {
            // mᵀm + I is symmetric positive definite.
            let a: [[f64; 6]; 6] = std::array::from_fn(|i| std::array::from_fn(|j| {
                (0..6).map(|k| m[k][i] * m[k][j]).sum::<f64>() + if i == j { 1.0 } else { 0.0 }
            }));
            let (new, old) = (solve_spd(&a, &b).unwrap(), old::solve_spd(&a, &b).unwrap());
            prop_assert!(new.iter().zip(&old).all(|(x, y)| (x - y).abs() < 1e-9 * (1.0 + y.abs())), "{new:?} vs {old:?}");
        }
    }
}
