//! The rigid-transform maths checked against the hand-written forms it replaced (kept here as
//! the reference): bit for bit where the figures depend on it, and against Horn's quaternion
//! method for the absolute orientation.

use nalgebra::Point3;
use proptest::prelude::*;

use super::*;

/// The arrays-and-loops maths of registration's old `math.rs`, indices as it wrote them.
#[allow(clippy::needless_range_loop)]
mod old {
    pub type V3 = [f64; 3];
    pub type M3 = [[f64; 3]; 3];
    pub const I3: M3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

    pub fn add(a: V3, b: V3) -> V3 {
        [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
    }
    pub fn sub(a: V3, b: V3) -> V3 {
        [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
    }
    pub fn scale(a: V3, k: f64) -> V3 {
        [a[0] * k, a[1] * k, a[2] * k]
    }
    pub fn dot(a: V3, b: V3) -> f64 {
        a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
    }
    pub fn mul_mv(m: &M3, v: V3) -> V3 {
        [dot(m[0], v), dot(m[1], v), dot(m[2], v)]
    }
    pub fn mul_mm(a: &M3, b: &M3) -> M3 {
        let mut r = [[0.0; 3]; 3];
        for (i, row) in r.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
            }
        }
        r
    }
    pub fn transpose(m: &M3) -> M3 {
        [[m[0][0], m[1][0], m[2][0]], [m[0][1], m[1][1], m[2][1]], [m[0][2], m[1][2], m[2][2]]]
    }
    pub fn quat_to_mat(q: &[f64; 4]) -> M3 {
        let [x, y, z, w] = *q;
        [
            [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)],
            [2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)],
            [2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)],
        ]
    }
    pub fn exp_so3(w: V3) -> M3 {
        let th = dot(w, w).sqrt();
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

    #[derive(Debug, Clone, Copy)]
    pub struct Rigid {
        pub r: M3,
        pub t: V3,
    }

    impl Rigid {
        pub fn apply(&self, x: V3) -> V3 {
            add(mul_mv(&self.r, x), self.t)
        }
        pub fn inverse(&self) -> Rigid {
            let rt = transpose(&self.r);
            Rigid { r: rt, t: scale(mul_mv(&rt, self.t), -1.0) }
        }
        pub fn compose(&self, other: &Rigid) -> Rigid {
            Rigid { r: mul_mm(&self.r, &other.r), t: self.apply(other.t) }
        }
    }

    /// Largest eigenvector of a symmetric 4×4 matrix (cyclic Jacobi rotations).
    fn top_eigenvector4(mut a: [[f64; 4]; 4]) -> [f64; 4] {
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
                        let (akp, akq) = (a[k][p], a[k][q]);
                        a[k][p] = c * akp - s * akq;
                        a[k][q] = s * akp + c * akq;
                    }
                    for k in 0..4 {
                        let (apk, aqk) = (a[p][k], a[q][k]);
                        a[p][k] = c * apk - s * aqk;
                        a[q][k] = s * apk + c * aqk;
                    }
                    for row in v.iter_mut() {
                        let (vkp, vkq) = (row[p], row[q]);
                        row[p] = c * vkp - s * vkq;
                        row[q] = s * vkp + c * vkq;
                    }
                }
            }
        }
        let best = (1..4).fold(0, |b, i| if a[i][i] > a[b][b] { i } else { b });
        [v[0][best], v[1][best], v[2][best], v[3][best]]
    }

    /// Horn's closed form with unit quaternions.
    pub fn absolute_orientation(src: &[V3], dst: &[V3]) -> Option<Rigid> {
        let n = src.len() as f64;
        let cs = scale(src.iter().fold([0.0; 3], |c, p| add(c, *p)), 1.0 / n);
        let cd = scale(dst.iter().fold([0.0; 3], |c, p| add(c, *p)), 1.0 / n);
        let mut s = [[0.0; 3]; 3];
        for (p, q) in src.iter().zip(dst) {
            let (a, b) = (sub(*p, cs), sub(*q, cd));
            for (r, row) in s.iter_mut().enumerate() {
                for (c, v) in row.iter_mut().enumerate() {
                    *v += a[r] * b[c];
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
        let quat = [q[1], q[2], q[3], q[0]];
        let n = quat.iter().map(|v| v * v).sum::<f64>().sqrt();
        (n.is_finite() && n > 0.5).then(|| {
            let r = quat_to_mat(&quat.map(|v| v / n));
            Rigid { r, t: sub(cd, mul_mv(&r, cs)) }
        })
    }
}

fn bits(x: &[f64]) -> Vec<u64> {
    x.iter().map(|v| v.to_bits()).collect()
}

fn rows(m: &Matrix3<f64>) -> Vec<u64> {
    bits(&(0..9).map(|k| m[(k / 3, k % 3)]).collect::<Vec<_>>())
}

fn same(new: &Rigid, old: &old::Rigid) -> bool {
    rows(new.rotation.matrix()) == bits(old.r.as_flattened())
        && bits(new.translation.vector.as_slice()) == bits(&old.t)
}

fn old_of(new: &Rigid) -> old::Rigid {
    let m = new.rotation.matrix();
    old::Rigid {
        r: std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)])),
        t: new.translation.vector.into(),
    }
}

fn axis_angle() -> impl Strategy<Value = [f64; 3]> {
    prop::array::uniform3(-3.0f64..3.0)
}

fn point() -> impl Strategy<Value = [f64; 3]> {
    prop::array::uniform3(-20.0f64..20.0)
}

proptest! {
    #[test]
    fn products_inverse_and_exp_are_bit_identical_with_the_old_maths(
        wa in axis_angle(), wb in axis_angle(), ta in point(), tb in point(), p in point(),
        tiny in prop::array::uniform3(-1e-9f64..1e-9),
    ) {
        for w in [wa, tiny] {
            prop_assert_eq!(rows(&exp_so3(&Vector3::from(w))), bits(old::exp_so3(w).as_flattened()));
        }
        let (a, b) = (rigid(exp_so3(&Vector3::from(wa)), Vector3::from(ta)), rigid(exp_so3(&Vector3::from(wb)), Vector3::from(tb)));
        let (oa, ob) = (old_of(&a), old_of(&b));
        prop_assert!(same(&(a * b), &oa.compose(&ob)));
        prop_assert!(same(&a.inverse(), &oa.inverse()));
        prop_assert_eq!(bits((a * Point3::from(p)).coords.as_slice()), bits(&oa.apply(p)));
        prop_assert_eq!(bits((a.rotation * Vector3::from(p)).as_slice()), bits(&old::mul_mv(&oa.r, p)));
        let rel = old::mul_mm(&old::transpose(&oa.r), &ob.r);
        let old_angle = ((rel[0][0] + rel[1][1] + rel[2][2] - 1.0) / 2.0).clamp(-1.0, 1.0).acos();
        prop_assert_eq!(angle_between(&a, &b).to_bits(), old_angle.to_bits());
    }

    #[test]
    fn pose_crossings_are_bit_identical_with_the_old_ones(q in prop::array::uniform4(-1.0f64..1.0), t in point()) {
        prop_assume!(q.iter().map(|v| v * v).sum::<f64>() > 0.01);
        let pose = WorldFromCamera::from_parts_normalized(t, q);
        let new = pose.to_rigid();
        let old = old::Rigid { r: old::quat_to_mat(&pose.quat_xyzw()), t: pose.translation_m() };
        prop_assert!(same(&new, &old));
        let back = WorldFromCamera::from_rigid(&new);
        let old_back = WorldFromCamera::from_rotation_rows(old.t, &old.r);
        prop_assert_eq!(bits(&back.quat_xyzw()), bits(&old_back.quat_xyzw()));
        prop_assert!(back.angle_to(&pose) < 1e-6);
    }

    #[test]
    fn absolute_orientation_recovers_a_rigid_and_agrees_with_horn(
        w in axis_angle(), t in prop::array::uniform3(-5.0f64..5.0),
        pts in prop::collection::vec(prop::array::uniform3(-2.0f64..2.0), 4..30),
    ) {
        let g = rigid(exp_so3(&Vector3::from(w)), Vector3::from(t));
        let src: Vec<Vector3<f64>> = pts.iter().map(|p| Vector3::from(*p)).collect();
        // Skip nearly collinear clouds (the rotation is then not determined).
        let c = src.iter().sum::<Vector3<f64>>() / src.len() as f64;
        let spread = src.iter().map(|p| (p - c).cross(&(src[0] - c)).norm()).fold(0.0, f64::max);
        prop_assume!(spread > 0.1);
        let dst: Vec<Vector3<f64>> = src.iter().map(|p| g.rotation * p + g.translation.vector).collect();
        let est = absolute_orientation(&src, &dst, None).ok_or_else(|| TestCaseError::fail("no fit"))?;
        let err = est.inverse() * g;
        prop_assert!(rotation_angle(err.rotation.matrix()) < 1e-6);
        prop_assert!(err.translation.vector.norm() < 1e-6);
        // Noisy pairs: the SVD and Horn's eigenvector agree entry by entry.
        let noisy: Vec<Vector3<f64>> =
            dst.iter().enumerate().map(|(i, p)| p + Vector3::new(0.01 * ((i * 7 % 5) as f64 - 2.0), 0.0, 0.005)).collect();
        let new = absolute_orientation(&src, &noisy, None).ok_or_else(|| TestCaseError::fail("no fit"))?;
        let as_arrays = |v: &[Vector3<f64>]| v.iter().map(|p| [p.x, p.y, p.z]).collect::<Vec<_>>();
        let old = old::absolute_orientation(&as_arrays(&src), &as_arrays(&noisy)).ok_or_else(|| TestCaseError::fail("no Horn fit"))?;
        let o = old_of(&new);
        let close = o.r.as_flattened().iter().chain(&o.t).zip(old.r.as_flattened().iter().chain(&old.t)).all(|(a, b)| (a - b).abs() < 1e-9);
        prop_assert!(close, "{new:?} vs {old:?}");
    }
}

#[test]
fn degenerate_input_gives_no_orientation_and_the_angle_never_nan() {
    let p = vec![Vector3::new(1.0, 0.0, 0.0); 5];
    assert!(absolute_orientation(&p[..2], &p[..2], None).is_none());
    assert!(absolute_orientation(&p, &p, Some(&[0.0; 5])).is_none());
    let nan = vec![Vector3::new(f64::NAN, 0.0, 0.0); 5];
    assert!(absolute_orientation(&nan, &nan, None).is_none());
    // A matrix whose trace rounds just above 3 is the identity, not NaN.
    let m = Matrix3::from_diagonal(&Vector3::new(1.0 + 1e-15, 1.0, 1.0));
    assert_eq!(rotation_angle(&m), 0.0);
    assert!(!rigid_is_finite(&rigid(m, Vector3::new(f64::INFINITY, 0.0, 0.0))));
}
