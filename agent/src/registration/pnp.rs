//! Camera pose from 2D-3D correspondences: a minimal P3P solver (Grunert's elimination, the
//! quartic built by polynomial arithmetic and solved by Durand-Kerner), RANSAC whose
//! iteration count follows from a confidence level and the best inlier ratio so far, and
//! Levenberg-Marquardt refinement of the reprojection error over all inliers.
//!
//! Convention: the solvers return `camera_from_world` (`x_cam = r x_world + t`), pixels from
//! the pinhole model `u = fx x/z + cx`.

use ipc_types::rng;

use ipc_types::geometry::{
    Intrinsics, Matrix3, Rigid, Vector3, exp_so3, rigid, rigid_is_finite, transform_point,
};
use nalgebra::{Complex, SMatrix, SVector};

/// A 3-vector (metres, or a unit bearing).
type V3 = Vector3<f64>;

/// One 2D-3D correspondence.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Correspondence {
    /// Query pixel.
    pub pixel: [f64; 2],
    /// World point.
    pub world: V3,
    /// Expected pixel noise of this correspondence (the feature's pyramid scale), pixels;
    /// errors are measured in units of it.
    pub sigma_px: f64,
}

/// RANSAC settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RansacParams {
    /// Probability of drawing at least one all-inlier sample.
    pub confidence: f64,
    /// Reprojection error of an inlier, pixels.
    pub threshold_px: f64,
    /// Upper bound on iterations (the adaptive count is usually far lower).
    pub max_iterations: u32,
    /// Seed of the sampler (deterministic per query).
    pub seed: u64,
}

/// What RANSAC + refinement found.
#[derive(Debug, Clone, PartialEq)]
pub struct PnpResult {
    /// `camera_from_world`.
    pub camera_from_world: Rigid,
    /// Indices of the inliers (after refinement).
    pub inliers: Vec<usize>,
    /// Iterations run.
    pub iterations: u32,
    /// RMS reprojection error over the inliers, pixels.
    pub rms_px: f64,
    /// Standard deviation of the camera centre (root of the covariance trace, from the
    /// Gauss-Newton Hessian scaled by the residual variance), metres.
    pub position_sigma_m: f64,
    /// Standard deviation of the orientation, radians.
    pub rotation_sigma_rad: f64,
}

/// Real roots of `c[0] + c[1] x + … + c[4] x⁴` (Durand-Kerner on num-complex's `Complex`, then
/// Newton polishing).
fn quartic_real_roots(c: [f64; 5]) -> Vec<f64> {
    if c[4].abs() < 1e-14 * c.iter().fold(0.0f64, |m, v| m.max(v.abs())) {
        return Vec::new();
    }
    let a = [c[0] / c[4], c[1] / c[4], c[2] / c[4], c[3] / c[4]];
    let eval = |z: Complex<f64>| {
        let mut r = Complex::new(1.0, 0.0);
        for k in (0..4).rev() {
            r *= z;
            r.re += a[k];
        }
        r
    };
    let seed = Complex::new(0.4, 0.9);
    let mut z = [seed; 4];
    for k in 1..4 {
        z[k] = z[k - 1] * seed;
    }
    for _ in 0..200 {
        let mut change = 0.0f64;
        for i in 0..4 {
            let mut den = Complex::new(1.0, 0.0);
            for j in 0..4 {
                if j != i {
                    den *= z[i] - z[j];
                }
            }
            if den.norm() < 1e-300 {
                continue;
            }
            let step = eval(z[i]) / den;
            z[i] -= step;
            change = change.max(step.norm());
        }
        if change < 1e-14 {
            break;
        }
    }
    let p = |x: f64| (((x + a[3]) * x + a[2]) * x + a[1]) * x + a[0];
    let dp = |x: f64| ((4.0 * x + 3.0 * a[3]) * x + 2.0 * a[2]) * x + a[1];
    let mut out = Vec::with_capacity(4);
    for r in z {
        if r.im.abs() > 1e-6 * (1.0 + r.re.abs()) {
            continue;
        }
        let mut x = r.re;
        for _ in 0..4 {
            let d = dp(x);
            if d.abs() < 1e-300 {
                break;
            }
            x -= p(x) / d;
        }
        if x.is_finite() {
            out.push(x);
        }
    }
    out
}

fn poly_mul(a: &[f64], b: &[f64]) -> Vec<f64> {
    let mut r = vec![0.0; a.len() + b.len() - 1];
    for (i, x) in a.iter().enumerate() {
        for (j, y) in b.iter().enumerate() {
            r[i + j] += x * y;
        }
    }
    r
}

/// The rigid transform mapping three world points onto three camera points exactly (frames
/// built from the triangles).
fn triangle_alignment(world: &[V3; 3], cam: &[V3; 3]) -> Option<Rigid> {
    let frame = |p: &[V3; 3]| -> Option<Matrix3<f64>> {
        let e1 = p[1] - p[0];
        let n1 = e1.norm();
        let e3 = e1.cross(&(p[2] - p[0]));
        let n3 = e3.norm();
        if n1 < 1e-9 || n3 < 1e-12 {
            return None;
        }
        let e1 = e1 * (1.0 / n1);
        let e3 = e3 * (1.0 / n3);
        let e2 = e3.cross(&e1);
        Some(Matrix3::from_columns(&[e1, e2, e3]))
    };
    let fw = frame(world)?;
    let fc = frame(cam)?;
    let r = fc * fw.transpose();
    let t = cam[0] - r * world[0];
    Some(rigid(r, t))
}

/// Every `camera_from_world` consistent with three unit bearings `f` and world points `p`
/// (up to four).
pub fn p3p(f: &[V3; 3], p: &[V3; 3]) -> Vec<Rigid> {
    let a2 = (p[1] - p[2]).dot(&(p[1] - p[2]));
    let b2 = (p[0] - p[2]).dot(&(p[0] - p[2]));
    let c2 = (p[0] - p[1]).dot(&(p[0] - p[1]));
    if a2 < 1e-12 || b2 < 1e-12 || c2 < 1e-12 {
        return Vec::new();
    }
    let ca = f[1].dot(&f[2]);
    let cb = f[0].dot(&f[2]);
    let cg = f[0].dot(&f[1]);
    // Depths s1, s2 = u s1, s3 = v s1. The two law-of-cosines equations with s1 eliminated
    // are quadratic in u; their difference is linear in u: u = N(v) / D(v).
    let n = [c2 - a2 - b2, 2.0 * (a2 - c2) * cb, b2 - a2 + c2];
    let d = [-2.0 * b2 * cg, 2.0 * b2 * ca];
    // b² N² − 2 b² cosγ N D + (−c² v² + 2 c² cosβ v + b² − c²) D² = 0.
    let nn = poly_mul(&n, &n);
    let nd = poly_mul(&n, &d);
    let dd = poly_mul(&d, &d);
    let e2 = [b2 - c2, 2.0 * c2 * cb, -c2];
    let e2dd = poly_mul(&e2, &dd);
    let mut q = [0.0; 5];
    for (k, v) in q.iter_mut().enumerate() {
        *v = b2 * nn[k] + e2dd[k];
        if k < nd.len() {
            *v -= 2.0 * b2 * cg * nd[k];
        }
    }
    let mut out = Vec::with_capacity(4);
    for v in quartic_real_roots(q) {
        if v <= 0.0 {
            continue;
        }
        let den = d[0] + d[1] * v;
        if den.abs() < 1e-12 {
            continue;
        }
        let u = (n[0] + n[1] * v + n[2] * v * v) / den;
        if u <= 0.0 {
            continue;
        }
        let k = 1.0 + v * v - 2.0 * v * cb;
        if k <= 1e-12 {
            continue;
        }
        let s1 = (b2 / k).sqrt();
        let cam = [f[0] * s1, f[1] * (u * s1), f[2] * (v * s1)];
        if let Some(t) = triangle_alignment(p, &cam)
            && rigid_is_finite(&t)
        {
            out.push(t);
        }
    }
    out
}

/// Squared reprojection error of `c` under `cfw` in units of its `sigma_px` (pixels² at
/// `sigma_px` = 1); infinite behind the camera.
pub fn reprojection_error2(k: &Intrinsics, cfw: &Rigid, c: &Correspondence) -> f64 {
    let x = transform_point(cfw, &c.world);
    if x[2] <= 1e-6 {
        return f64::INFINITY;
    }
    let u = k.fx_px * x[0] / x[2] + k.cx_px;
    let v = k.fy_px * x[1] / x[2] + k.cy_px;
    let du = u - c.pixel[0];
    let dv = v - c.pixel[1];
    (du * du + dv * dv) / (c.sigma_px * c.sigma_px)
}

/// Unit bearing of a pixel.
pub fn bearing(k: &Intrinsics, px: [f64; 2]) -> V3 {
    let b = Vector3::new((px[0] - k.cx_px) / k.fx_px, (px[1] - k.cy_px) / k.fy_px, 1.0);
    b * (1.0 / b.norm())
}

/// Solves the symmetric positive-definite system `a x = b` (nalgebra's Cholesky, which reads the
/// lower triangle); `None` when `a` is not positive definite or the solution is not finite.
pub fn solve_spd<const N: usize>(a: &[[f64; N]; N], b: &[f64; N]) -> Option<[f64; N]> {
    let m = SMatrix::<f64, N, N>::from_fn(|i, j| a[i][j]);
    let x = m.cholesky()?.solve(&SVector::<f64, N>::from_column_slice(b));
    x.iter().all(|v| v.is_finite()).then(|| std::array::from_fn(|i| x[i]))
}

/// Iterations needed to draw an all-inlier sample of `m` with probability `confidence` when
/// a fraction `w` of the data are inliers.
pub fn ransac_iterations(confidence: f64, w: f64, m: i32, max: u32) -> u32 {
    let wm = w.clamp(0.0, 1.0).powi(m);
    if wm >= 1.0 - 1e-12 {
        return 1;
    }
    if wm <= 1e-12 {
        return max;
    }
    let n = (1.0 - confidence).ln() / (1.0 - wm).ln();
    if n.is_finite() { (n.ceil() as u32).clamp(1, max) } else { max }
}

fn count_inliers(k: &Intrinsics, cfw: &Rigid, cs: &[Correspondence], th2: f64) -> usize {
    cs.iter().filter(|c| reprojection_error2(k, cfw, c) <= th2).count()
}

/// A query-camera point measured by depth for a correspondence, with its noise σ (metres).
pub type DepthPoint = Option<(V3, f64)>;

fn depth_error2(cfw: &Rigid, c: &Correspondence, d: &DepthPoint) -> f64 {
    match d {
        Some((p, sigma)) => {
            let r = transform_point(cfw, &c.world) - p;
            r.dot(&r) / (sigma * sigma)
        }
        None => 0.0,
    }
}

/// Levenberg-Marquardt on the reprojection error of `cs[idx]`, starting from `init`.
pub fn refine(k: &Intrinsics, init: &Rigid, cs: &[Correspondence], idx: &[usize], iterations: u32) -> Rigid {
    refine_rgbd(k, init, cs, None, idx, iterations)
}

/// Levenberg-Marquardt on the reprojection error of `cs[idx]` and, where `depth[i]` holds
/// the query's own depth point of correspondence `i`, its 3D residual `r x_world + t − p`
/// (each in units of its σ).
pub fn refine_rgbd(
    k: &Intrinsics,
    init: &Rigid,
    cs: &[Correspondence],
    depth: Option<&[DepthPoint]>,
    idx: &[usize],
    iterations: u32,
) -> Rigid {
    let mut cur = *init;
    let dp = |i: usize| -> DepthPoint { depth.and_then(|d| d.get(i).copied().flatten()) };
    let cost = |t: &Rigid| -> f64 {
        idx.iter()
            .map(|&i| reprojection_error2(k, t, &cs[i]).min(1e6) + depth_error2(t, &cs[i], &dp(i)).min(1e6))
            .sum()
    };
    let mut cur_cost = cost(&cur);
    let mut lambda = 1e-3;
    for _ in 0..iterations {
        let mut h = [[0.0; 6]; 6];
        let mut g = [0.0; 6];
        for &i in idx {
            let c = &cs[i];
            let x = transform_point(&cur, &c.world);
            if x[2] <= 1e-6 {
                continue;
            }
            let iz = 1.0 / x[2];
            let u = k.fx_px * x[0] * iz + k.cx_px;
            let v = k.fy_px * x[1] * iz + k.cy_px;
            let s = 1.0 / c.sigma_px;
            let r = [(u - c.pixel[0]) * s, (v - c.pixel[1]) * s];
            // d(u,v)/dx_cam, in units of sigma.
            let du = [k.fx_px * iz * s, 0.0, -k.fx_px * x[0] * iz * iz * s];
            let dv = [0.0, k.fy_px * iz * s, -k.fy_px * x[1] * iz * iz * s];
            // x_cam' = exp(δθ) x_cam + δt: dx/dδθ = −[x]×, dx/dδt = I.
            let jac = |d: [f64; 3]| -> [f64; 6] {
                let rot = x.cross(&Vector3::from(d));
                [rot[0], rot[1], rot[2], d[0], d[1], d[2]]
            };
            let mut rows = vec![(jac(du), r[0]), (jac(dv), r[1])];
            if let Some((p, sigma)) = dp(i) {
                let w = 1.0 / sigma;
                let res = (x - p) * w;
                for axis in 0..3 {
                    let mut e = [0.0; 3];
                    e[axis] = w;
                    rows.push((jac(e), res[axis]));
                }
            }
            for (row, res) in rows {
                for a in 0..6 {
                    g[a] += row[a] * res;
                    for b in 0..6 {
                        h[a][b] += row[a] * row[b];
                    }
                }
            }
        }
        let mut improved = false;
        for _ in 0..6 {
            let mut hd = h;
            for (a, row) in hd.iter_mut().enumerate() {
                row[a] += lambda * (h[a][a] + 1e-9);
            }
            let Some(step) = solve_spd(&hd, &g.map(|v| -v)) else {
                lambda *= 10.0;
                continue;
            };
            let dr = exp_so3(&Vector3::new(step[0], step[1], step[2]));
            let cand = rigid(
                dr * cur.rotation.matrix(),
                dr * cur.translation.vector + Vector3::new(step[3], step[4], step[5]),
            );
            let c = cost(&cand);
            if c < cur_cost {
                let small = step.iter().map(|v| v * v).sum::<f64>() < 1e-16;
                cur = cand;
                cur_cost = c;
                lambda = (lambda * 0.3).max(1e-9);
                improved = !small;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    cur
}

/// The Gauss-Newton Hessian `JᵀJ` of the reprojection error at `pose` over `cs[idx]`.
fn hessian(k: &Intrinsics, pose: &Rigid, cs: &[Correspondence], idx: &[usize]) -> [[f64; 6]; 6] {
    let mut h = [[0.0; 6]; 6];
    for &i in idx {
        let x = transform_point(pose, &cs[i].world);
        if x[2] <= 1e-6 {
            continue;
        }
        let iz = 1.0 / x[2];
        let s = 1.0 / cs[i].sigma_px;
        let du = [k.fx_px * iz * s, 0.0, -k.fx_px * x[0] * iz * iz * s];
        let dv = [0.0, k.fy_px * iz * s, -k.fy_px * x[1] * iz * iz * s];
        for d in [du, dv] {
            let rot = x.cross(&Vector3::from(d));
            let row = [rot[0], rot[1], rot[2], d[0], d[1], d[2]];
            for a in 0..6 {
                for b in 0..6 {
                    h[a][b] += row[a] * row[b];
                }
            }
        }
    }
    h
}

/// `(position σ m, rotation σ rad)` of `pose` (reprojection terms only) from the inverse Hessian × residual variance
/// (2 residuals per inlier, 6 parameters). Infinite when the Hessian is singular.
pub fn uncertainty(
    k: &Intrinsics,
    pose: &Rigid,
    cs: &[Correspondence],
    idx: &[usize],
    rms_px: f64,
) -> (f64, f64) {
    let dof = (2 * idx.len()).saturating_sub(6).max(1) as f64;
    let var = rms_px * rms_px * (2 * idx.len()) as f64 / dof;
    let h = hessian(k, pose, cs, idx);
    let mut tr_rot = 0.0;
    let mut tr_pos = 0.0;
    for a in 0..6 {
        let mut e = [0.0; 6];
        e[a] = 1.0;
        let Some(col) = solve_spd(&h, &e) else { return (f64::INFINITY, f64::INFINITY) };
        if a < 3 {
            tr_rot += col[a];
        } else {
            tr_pos += col[a];
        }
    }
    ((var * tr_pos).max(0.0).sqrt(), (var * tr_rot).max(0.0).sqrt())
}

/// PnP in RANSAC (P3P hypotheses, adaptive iteration count, one extra correspondence to
/// pick among P3P's solutions), then LM refinement on all inliers and a re-collection of
/// inliers under the refined pose. `None` when no hypothesis is found.
pub fn solve_pnp_ransac(k: &Intrinsics, cs: &[Correspondence], params: &RansacParams) -> Option<PnpResult> {
    let n = cs.len();
    if n < 4 {
        return None;
    }
    let th2 = params.threshold_px * params.threshold_px;
    let bearings: Vec<V3> = cs.iter().map(|c| bearing(k, c.pixel)).collect();
    let mut rng = params.seed ^ 0x5eed;
    let mut best: Option<(Rigid, usize)> = None;
    let mut needed = params.max_iterations;
    let mut it = 0;
    while it < needed {
        it += 1;
        let mut s = [0usize; 4];
        let mut k_drawn = 0;
        let mut guard = 0;
        while k_drawn < 4 && guard < 64 {
            guard += 1;
            let cand = (rng::step(&mut rng) % n as u64) as usize;
            if !s[..k_drawn].contains(&cand) {
                s[k_drawn] = cand;
                k_drawn += 1;
            }
        }
        if k_drawn < 4 {
            continue;
        }
        let f = [bearings[s[0]], bearings[s[1]], bearings[s[2]]];
        let p = [cs[s[0]].world, cs[s[1]].world, cs[s[2]].world];
        for h in p3p(&f, &p) {
            if reprojection_error2(k, &h, &cs[s[3]]) > th2 {
                continue;
            }
            let inl = count_inliers(k, &h, cs, th2);
            if best.as_ref().is_none_or(|b| inl > b.1) {
                best = Some((h, inl));
                let w = inl as f64 / n as f64;
                // m = 4: three to solve and one to verify.
                needed = ransac_iterations(params.confidence, w, 4, params.max_iterations).max(it);
            }
        }
    }
    let (h, _) = best?;
    let inliers: Vec<usize> = (0..n).filter(|&i| reprojection_error2(k, &h, &cs[i]) <= th2).collect();
    let mut pose = refine(k, &h, cs, &inliers, 10);
    let mut inliers: Vec<usize> = (0..n).filter(|&i| reprojection_error2(k, &pose, &cs[i]) <= th2).collect();
    if inliers.len() >= 6 {
        pose = refine(k, &pose, cs, &inliers, 10);
        inliers = (0..n).filter(|&i| reprojection_error2(k, &pose, &cs[i]) <= th2).collect();
    }
    let rms_px = if inliers.is_empty() {
        f64::INFINITY
    } else {
        (inliers.iter().map(|&i| reprojection_error2(k, &pose, &cs[i])).sum::<f64>() / inliers.len() as f64)
            .sqrt()
    };
    let (position_sigma_m, rotation_sigma_rad) = if inliers.len() >= 4 {
        uncertainty(k, &pose, cs, &inliers, rms_px)
    } else {
        (f64::INFINITY, f64::INFINITY)
    };
    Some(PnpResult {
        camera_from_world: pose,
        inliers,
        iterations: it,
        rms_px,
        position_sigma_m,
        rotation_sigma_rad,
    })
}

#[cfg(test)]
mod tests;
