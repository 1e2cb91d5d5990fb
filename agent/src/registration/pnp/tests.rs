//! Unit tests of the PnP solver: quartic roots, P3P finding the true pose (a property test;
//! its regression seeds are in `agent/proptest-regressions/registration/pnp/tests.txt`), RANSAC
//! recovering a pose through outliers and noise, and the iterations the confidence asks for.

use super::*;
use ipc_types::geometry::rotation_angle;
use proptest::prelude::*;

fn kin() -> Intrinsics {
    Intrinsics { fx_px: 525.0, fy_px: 525.0, cx_px: 319.5, cy_px: 239.5 }
}

fn project(k: &Intrinsics, cfw: &Rigid, w: V3) -> [f64; 2] {
    let x = transform_point(cfw, &w);
    [k.fx_px * x[0] / x[2] + k.cx_px, k.fy_px * x[1] / x[2] + k.cy_px]
}

fn scene(seed: u64, n: usize) -> (Rigid, Vec<V3>) {
    let mut s = seed;
    let mut r = || (rng::step(&mut s) as f64 / u64::MAX as f64) * 2.0 - 1.0;
    let cfw = rigid(exp_so3(&Vector3::new(r() * 2.0, r() * 2.0, r() * 2.0)), Vector3::new(r(), r(), r()));
    let wfc = cfw.inverse();
    let pts = (0..n)
        .map(|_| transform_point(&wfc, &Vector3::new(r() * 1.5, r() * 1.0, 1.0 + 3.0 * (r() + 1.0))))
        .collect();
    (cfw, pts)
}

#[test]
fn quartic_roots() {
    // (x-1)(x-2)(x+3)(x-0.5) = x⁴ − 0.5x³ − 7x² + 9.5x − 3
    let mut r = quartic_real_roots([-3.0, 9.5, -7.0, -0.5, 1.0]);
    r.sort_by(f64::total_cmp);
    let want = [-3.0, 0.5, 1.0, 2.0];
    assert_eq!(r.len(), 4);
    for (a, b) in r.iter().zip(want) {
        assert!((a - b).abs() < 1e-9, "{r:?}");
    }
    // x⁴ + 1 has no real roots.
    assert!(quartic_real_roots([1.0, 0.0, 0.0, 0.0, 1.0]).is_empty());
}

proptest! {
    #[test]
    fn p3p_contains_the_true_pose(seed in any::<u64>()) {
        let k = kin();
        let (cfw, pts) = scene(seed, 3);
        let f = [0, 1, 2].map(|i| bearing(&k, project(&k, &cfw, pts[i])));
        let p = [pts[0], pts[1], pts[2]];
        let sols = p3p(&f, &p);
        let best = sols.iter().map(|s| {
            let e = s.inverse() * cfw;
            rotation_angle(e.rotation.matrix()) + e.translation.vector.norm()
        }).fold(f64::INFINITY, f64::min);
        // Exact in exact arithmetic; a random triangle near the danger cylinder amplifies
        // round-off (seen: 4e-5 for seed 14812933113983401955, kept in proptest-regressions).
        // 1e-4 is 0.1 mm / 0.006°, far below what the refinement after RANSAC corrects.
        prop_assert!(best < 1e-4, "{} solutions, best error {best}", sols.len());
    }
}

#[test]
fn ransac_recovers_pose_with_outliers_and_noise() {
    let k = kin();
    for seed in 0..20u64 {
        let (cfw, pts) = scene(seed, 200);
        let mut s = seed.wrapping_mul(77);
        let mut r = || (rng::step(&mut s) as f64 / u64::MAX as f64) * 2.0 - 1.0;
        let cs: Vec<Correspondence> = pts
            .iter()
            .enumerate()
            .map(|(i, w)| {
                let mut px = project(&k, &cfw, *w);
                if i % 2 == 0 {
                    px = [px[0] + 80.0 * r() + 40.0, px[1] + 80.0 * r() - 40.0];
                } else {
                    px = [px[0] + 0.5 * r(), px[1] + 0.5 * r()];
                }
                Correspondence { pixel: px, world: *w, sigma_px: 1.0 }
            })
            .collect();
        let params = RansacParams { confidence: 0.999, threshold_px: 3.0, max_iterations: 2000, seed };
        let res = solve_pnp_ransac(&k, &cs, &params).unwrap();
        let e = res.camera_from_world.inverse() * cfw;
        let metres = e.translation.vector.norm();
        assert!(metres < 0.01, "seed {seed}: {metres} m");
        assert!(rotation_angle(e.rotation.matrix()) < 0.005);
        assert!(res.inliers.len() >= 95 && res.inliers.len() <= 110, "{}", res.inliers.len());
        assert!(res.iterations < 2000, "adaptive: {}", res.iterations);
    }
}

#[test]
fn iterations_follow_confidence() {
    assert_eq!(ransac_iterations(0.99, 1.0, 4, 1000), 1);
    assert_eq!(ransac_iterations(0.99, 0.0, 4, 1000), 1000);
    let n = ransac_iterations(0.99, 0.5, 4, 1000);
    assert_eq!(n, 72); // ln(0.01)/ln(1-1/16) = 71.4
}

/// The hand-written Cholesky nalgebra's replaced, kept as the reference it must agree with.
fn old_solve_spd<const N: usize>(a: &[[f64; N]; N], b: &[f64; N]) -> Option<[f64; N]> {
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
        let s = (0..i).fold(b[i], |s, k| s - l[i][k] * y[k]);
        y[i] = s / l[i][i];
    }
    let mut x = [0.0; N];
    for i in (0..N).rev() {
        let s = (i + 1..N).fold(y[i], |s, k| s - l[k][i] * x[k]);
        x[i] = s / l[i][i];
    }
    Some(x)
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
    fn cholesky_agrees_with_the_hand_written_one(m in proptest::array::uniform6(proptest::array::uniform6(-1.0f64..1.0)),
                                                  b in proptest::array::uniform6(-10.0f64..10.0)) {
        // mᵀm + I is symmetric positive definite.
        let a: [[f64; 6]; 6] = std::array::from_fn(|i| std::array::from_fn(|j| {
            (0..6).map(|k| m[k][i] * m[k][j]).sum::<f64>() + if i == j { 1.0 } else { 0.0 }
        }));
        let (new, old) = (solve_spd(&a, &b).unwrap(), old_solve_spd(&a, &b).unwrap());
        prop_assert!(new.iter().zip(&old).all(|(x, y)| (x - y).abs() < 1e-9 * (1.0 + y.abs())), "{new:?} vs {old:?}");
    }
}
