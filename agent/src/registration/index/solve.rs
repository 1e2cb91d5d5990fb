//! The pose from a query's matches: PnP with RANSAC on the best correspondence per query
//! feature, the guided second pass that projects the baseline's points under the first pose
//! and matches them near their projections, and the sanity checks that reject a wrong pose.

use super::{Estimate, Failure, FailureReason, FrameImage, RegistrationIndex, depth_ok, point_from_depth};
use crate::registration::features::{self, Features, Match};
use crate::registration::pnp::{self, Correspondence, RansacParams};
use ipc_types::geometry::transform_point;
use ipc_types::geometry::{
    Rigid, Vector3, WorldFromCamera, absolute_orientation, rigid_is_finite, rotation_angle,
};

impl RegistrationIndex {
    /// PnP, the guided pass and the sanity checks on the matches of `matched` keyframes.
    pub(super) fn solve(
        &self,
        query: &FrameImage<'_>,
        q: &Features,
        matched: &[(usize, Vec<Match>)],
    ) -> Result<Estimate, Failure> {
        let fail = |reason| Failure { reason, candidate: None };
        let reject = |reason: FailureReason, cfw: &Rigid| Failure {
            reason,
            candidate: Some(WorldFromCamera::from_rigid(&cfw.inverse())),
        };
        // One correspondence per query feature: its closest match over the chosen keyframes.
        let mut best: Vec<Option<(u32, usize, u32)>> = vec![None; q.len()];
        for (k, ms) in matched {
            for m in ms {
                let slot = &mut best[m.query as usize];
                if slot.is_none_or(|(d, _, _)| m.distance < d) {
                    *slot = Some((m.distance, *k, m.train));
                }
            }
        }
        let mut cs = Vec::new();
        let mut q_of = Vec::new();
        for (qi, b) in best.iter().enumerate() {
            if let Some((_, k, t)) = b {
                let p = self.keyframes[*k].points[*t as usize];
                let kp = q.keypoints[qi];
                let sigma_px = f64::from(self.cfg.orb.scale_factor).powi(i32::from(kp.octave));
                cs.push(Correspondence {
                    pixel: [f64::from(kp.x), f64::from(kp.y)],
                    world: Vector3::from(p.map(f64::from)),
                    sigma_px,
                });
                q_of.push(qi);
            }
        }
        // The first pass may seed the guided pass with fewer matches than an accepted pose needs.
        let min_first = if self.cfg.guided.enabled {
            self.cfg.guided.min_seed_matches.clamp(6, self.cfg.min_inliers.max(6))
        } else {
            self.cfg.min_inliers
        };
        if cs.len() < min_first {
            return Err(fail(FailureReason::TooFewMatches(cs.len())));
        }
        let seed = cs.len() as u64 ^ (u64::from(q.keypoints[0].x.to_bits()) << 32);
        let params = RansacParams {
            confidence: self.cfg.ransac_confidence,
            threshold_px: self.cfg.inlier_threshold_px,
            max_iterations: self.cfg.ransac_max_iterations,
            seed,
        };
        let mut res = pnp::solve_pnp_ransac(&query.camera.intrinsics, &cs, &params)
            .ok_or_else(|| fail(FailureReason::PnpFailed))?;
        // Guided second pass: the first pose projects the 3D points of the keyframes that see
        // the same place into the query, and each is matched only against query features near
        // its projection (so a looser ratio is safe). It recovers the weakly matched views and
        // adds correspondences from more keyframes; every check below applies to its result.
        let mut guided = false;
        if self.cfg.guided.enabled && res.inliers.len() >= self.cfg.guided.min_seed_inliers {
            let seed_w = res.camera_from_world.inverse();
            let m = self.cfg.bounds_margin_m;
            let inside = (0..3).all(|a| {
                seed_w.translation.vector[a] >= self.bounds_min[a] - m
                    && seed_w.translation.vector[a] <= self.bounds_max[a] + m
            });
            if inside && rigid_is_finite(&res.camera_from_world) {
                let prefer: Vec<usize> = matched.iter().map(|(k, _)| *k).collect();
                let (gcs, gq) = self.guided_correspondences(q, query, &res.camera_from_world, &prefer);
                if gcs.len() >= self.cfg.min_inliers {
                    let gp = RansacParams { seed: params.seed ^ 0x9e37_79b9, ..params };
                    if let Some(g) = pnp::solve_pnp_ransac(&query.camera.intrinsics, &gcs, &gp)
                        && g.inliers.len() > res.inliers.len()
                    {
                        cs = gcs;
                        q_of = gq;
                        res = g;
                        guided = true;
                    }
                }
            }
        }
        if cs.len() < self.cfg.min_inliers {
            return Err(fail(FailureReason::TooFewMatches(cs.len())));
        }
        // The query's own depth of each correspondence (camera frame), when it has depth.
        let query_depth = depth_ok(query);
        let depth_points: Option<Vec<pnp::DepthPoint>> = query_depth.map(|depth| {
            q_of.iter()
                .map(|&qi| {
                    point_from_depth(query, depth, &q.keypoints[qi], &self.cfg).map(|p| {
                        (p, self.cfg.depth_sigma_floor_m + self.cfg.depth_sigma_at_1m_m * p[2] * p[2])
                    })
                })
                .collect()
        });
        let pnp_only = res.camera_from_world;
        if let Some(dp) = &depth_points {
            // RGB-D refinement: reprojection and 3D residuals of all inliers together.
            let th2 = self.cfg.inlier_threshold_px * self.cfg.inlier_threshold_px;
            let k = &query.camera.intrinsics;
            let refined = pnp::refine_rgbd(k, &res.camera_from_world, &cs, Some(dp), &res.inliers, 10);
            let inliers: Vec<usize> =
                (0..cs.len()).filter(|&i| pnp::reprojection_error2(k, &refined, &cs[i]) <= th2).collect();
            if !inliers.is_empty() {
                let rms =
                    (inliers.iter().map(|&i| pnp::reprojection_error2(k, &refined, &cs[i])).sum::<f64>()
                        / inliers.len() as f64)
                        .sqrt();
                let (ps, rs) = pnp::uncertainty(k, &refined, &cs, &inliers, rms);
                res.camera_from_world = refined;
                res.inliers = inliers;
                res.rms_px = rms;
                res.position_sigma_m = ps;
                res.rotation_sigma_rad = rs;
            }
        }
        // Sanity checks.
        let cfw = res.camera_from_world;
        if !rigid_is_finite(&cfw) || !res.rms_px.is_finite() {
            return Err(fail(FailureReason::NonFinite));
        }
        if res.inliers.len() < self.cfg.min_inliers {
            return Err(reject(
                FailureReason::TooFewInliers { inliers: res.inliers.len(), min: self.cfg.min_inliers },
                &cfw,
            ));
        }
        let ratio = res.inliers.len() as f64 / cs.len() as f64;
        if ratio < self.cfg.min_inlier_ratio {
            return Err(reject(
                FailureReason::LowInlierRatio { ratio, min: self.cfg.min_inlier_ratio },
                &cfw,
            ));
        }
        let rotation_sigma_deg = res.rotation_sigma_rad.to_degrees();
        if res.position_sigma_m > self.cfg.max_position_sigma_m
            || rotation_sigma_deg > self.cfg.max_rotation_sigma_deg
        {
            return Err(reject(
                FailureReason::Uncertain { position_sigma_m: res.position_sigma_m, rotation_sigma_deg },
                &cfw,
            ));
        }
        let wfc = cfw.inverse();
        let m = self.cfg.bounds_margin_m;
        let centre = wfc.translation.vector;
        if (0..3).any(|a| centre[a] < self.bounds_min[a] - m || centre[a] > self.bounds_max[a] + m) {
            return Err(reject(FailureReason::OutsideBounds { position: centre.into() }, &cfw));
        }
        let mut depth_agreement = None;
        let mut disagreement_3d = None;
        let mut fit_3d = None;
        if let Some(dp) = &depth_points {
            let mut src = Vec::new();
            let mut dst = Vec::new();
            let mut agree = 0usize;
            for &i in &res.inliers {
                let Some((pc, _)) = dp[i] else { continue };
                let pw = transform_point(&wfc, &pc);
                let tol = self.cfg.depth_tolerance_abs_m + self.cfg.depth_tolerance_rel * pc[2];
                if (pw - cs[i].world).norm() <= tol {
                    agree += 1;
                }
                src.push(pc);
                dst.push(cs[i].world);
            }
            let needed = (self.cfg.min_inliers / 2).max(3);
            if src.len() < needed {
                return Err(reject(FailureReason::DepthUnverifiable { with_depth: src.len(), needed }, &cfw));
            }
            let a = agree as f64 / src.len() as f64;
            depth_agreement = Some(a);
            if a < self.cfg.min_depth_agreement {
                return Err(reject(
                    FailureReason::DepthInconsistent { agreement: a, min: self.cfg.min_depth_agreement },
                    &cfw,
                ));
            }
            // 3D-3D: the inliers' depth points alone against the reprojection-only PnP pose.
            let fit = absolute_orientation(&src, &dst, None).ok_or_else(|| fail(FailureReason::NonFinite))?;
            let pnp_w = pnp_only.inverse();
            let d = fit.inverse() * pnp_w;
            let trans_m = (fit.translation.vector - pnp_w.translation.vector).norm();
            let rot_deg = rotation_angle(d.rotation.matrix()).to_degrees();
            disagreement_3d = Some((trans_m, rot_deg));
            fit_3d = Some(WorldFromCamera::from_rigid(&fit));
            if trans_m > self.cfg.max_3d_disagreement_m || rot_deg > self.cfg.max_3d_disagreement_deg {
                return Err(reject(FailureReason::Disagrees3d { trans_m, rot_deg }, &cfw));
            }
        }
        Ok(Estimate {
            world_from_camera: WorldFromCamera::from_rigid(&wfc),
            inliers: res.inliers.len(),
            correspondences: cs.len(),
            rms_px: res.rms_px,
            iterations: res.iterations,
            depth_agreement,
            keyframes: matched.iter().map(|(k, _)| *k).collect(),
            position_sigma_m: res.position_sigma_m,
            rotation_sigma_deg,
            disagreement_3d,
            fit_3d,
            guided,
        })
    }

    /// The guided pass' correspondences under the first pose `cfw` (`camera_from_world`):
    /// the 3D points of the keyframes in `prefer` and of the nearest keyframes looking the same
    /// way are projected into the query; each is matched against the query features within
    /// [`GuidedConfig::radius_px`] of its projection whose pyramid level fits the predicted
    /// scale, with a ratio test among those. One correspondence per query feature (the
    /// closest descriptor).
    fn guided_correspondences(
        &self,
        q: &Features,
        query: &FrameImage<'_>,
        cfw: &Rigid,
        prefer: &[usize],
    ) -> (Vec<Correspondence>, Vec<usize>) {
        let g = &self.cfg.guided;
        let wfc = cfw.inverse();
        let axis = wfc.rotation * Vector3::z();
        let cos_max = g.max_angle_deg.to_radians().cos();
        let mut near: Vec<(f64, usize)> = self
            .keyframes
            .iter()
            .enumerate()
            .filter_map(|(i, kf)| {
                let d = (kf.centre - wfc.translation.vector).norm();
                (d <= g.max_distance_m && kf.axis.dot(&axis) >= cos_max).then_some((d, i))
            })
            .collect();
        near.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let mut chosen: Vec<usize> = prefer.iter().copied().take(g.keyframes).collect();
        for (_, i) in near {
            if chosen.len() >= g.keyframes {
                break;
            }
            if !chosen.contains(&i) {
                chosen.push(i);
            }
        }
        const CELL: f64 = 16.0;
        let (w, h) = (f64::from(query.camera.width_px), f64::from(query.camera.height_px));
        let gw = ((w / CELL).ceil() as usize).max(1);
        let gh = ((h / CELL).ceil() as usize).max(1);
        let mut grid: Vec<Vec<u32>> = vec![Vec::new(); gw * gh];
        for (i, kp) in q.keypoints.iter().enumerate() {
            let cx = ((f64::from(kp.x) / CELL).max(0.0) as usize).min(gw - 1);
            let cy = ((f64::from(kp.y) / CELL).max(0.0) as usize).min(gh - 1);
            grid[cy * gw + cx].push(i as u32);
        }
        let k = &query.camera.intrinsics;
        let r = g.radius_px.max(1.0);
        let ln_scale = f64::from(self.cfg.orb.scale_factor).ln().max(1e-3);
        // Per query feature: (distance, world point).
        let mut best: Vec<Option<(u32, Vector3<f64>)>> = vec![None; q.len()];
        for &ki in &chosen {
            let kf = &self.keyframes[ki];
            for (j, p) in kf.points.iter().enumerate() {
                let pw = Vector3::from(p.map(f64::from));
                let pc = transform_point(cfw, &pw);
                if pc[2] < self.cfg.min_depth_m {
                    continue;
                }
                let u = k.fx_px * pc[0] / pc[2] + k.cx_px;
                let v = k.fy_px * pc[1] / pc[2] + k.cy_px;
                if !(u >= 0.0 && v >= 0.0 && u < w && v < h) {
                    continue;
                }
                let d_kf = (pw - kf.centre).norm();
                let pred = f64::from(kf.keypoints[j].octave) + (d_kf / pc.norm()).ln() / ln_scale;
                let desc = &kf.descriptors[j];
                let (mut b, mut b2) = ((u32::MAX, 0u32), u32::MAX);
                let x0 = ((u - r) / CELL).floor().max(0.0) as usize;
                let x1 = (((u + r) / CELL).floor() as usize).min(gw - 1);
                let y0 = ((v - r) / CELL).floor().max(0.0) as usize;
                let y1 = (((v + r) / CELL).floor() as usize).min(gh - 1);
                for cy in y0..=y1 {
                    for cx in x0..=x1 {
                        for &qi in &grid[cy * gw + cx] {
                            let kp = &q.keypoints[qi as usize];
                            let (dx, dy) = (f64::from(kp.x) - u, f64::from(kp.y) - v);
                            if dx * dx + dy * dy > r * r
                                || (f64::from(kp.octave) - pred).abs() > g.octave_slack
                            {
                                continue;
                            }
                            let d = features::hamming(&q.descriptors[qi as usize], desc);
                            if d < b.0 {
                                b2 = b.0;
                                b = (d, qi);
                            } else if d < b2 {
                                b2 = d;
                            }
                        }
                    }
                }
                if b.0 <= g.max_hamming && (b2 == u32::MAX || (b.0 as f32) < g.ratio * b2 as f32) {
                    let slot = &mut best[b.1 as usize];
                    if slot.is_none_or(|(d, _)| b.0 < d) {
                        *slot = Some((b.0, pw));
                    }
                }
            }
        }
        let mut cs = Vec::new();
        let mut q_of = Vec::new();
        for (qi, b) in best.iter().enumerate() {
            if let Some((_, pw)) = b {
                let kp = q.keypoints[qi];
                cs.push(Correspondence {
                    pixel: [f64::from(kp.x), f64::from(kp.y)],
                    world: *pw,
                    sigma_px: f64::from(self.cfg.orb.scale_factor).powi(i32::from(kp.octave)),
                });
                q_of.push(qi);
            }
        }
        (cs, q_of)
    }
}
