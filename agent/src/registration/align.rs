//! Run alignment: from `(run pose, relocalised baseline pose)` pairs of many keyframes,
//! estimate the rigid `baseline_from_run` robustly, and keep checking it.
//!
//! Each pair is itself an estimate `B · R⁻¹`. RANSAC takes each pair's estimate as a
//! hypothesis and counts the pairs it explains (camera centre within `inlier_m`, orientation
//! within `inlier_deg`); the best hypothesis' inliers then get a least-squares fit (Horn's
//! closed form on each camera's centre and three points along its axes, so positions and
//! orientations both count). Pairs are kept in a bounded window (oldest dropped): with slow
//! odometry drift the recent window decides, and [`RunAligner::status`] reports the
//! alignment stale when the newest pairs no longer fit it.

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use ipc_types::geometry::{
    Rigid, Vector3, WorldFromCamera, absolute_orientation, angle_between, rigid_is_finite,
};

use ipc_types::geometry::transform_point;

/// Settings of the aligner.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunAlignerConfig {
    /// Pairs kept (oldest dropped beyond it).
    pub max_pairs: usize,
    /// Fewest pairs (and inliers) before an alignment is given.
    pub min_pairs: usize,
    /// A pair agrees with a hypothesis when its camera centre lands within this distance…
    pub inlier_m: f64,
    /// …and its orientation within this angle, degrees.
    pub inlier_deg: f64,
    /// Length of the arm along each camera axis in the least-squares fit, metres.
    pub axis_arm_m: f64,
    /// Newest pairs checked by [`RunAligner::status`].
    pub stale_window: usize,
    /// The alignment is stale when the median residual of the newest pairs exceeds this…
    pub stale_m: f64,
    /// …or this, degrees.
    pub stale_deg: f64,
}

impl Default for RunAlignerConfig {
    fn default() -> Self {
        Self {
            max_pairs: 2000,
            min_pairs: 5,
            inlier_m: 0.05,
            inlier_deg: 2.0,
            axis_arm_m: 0.5,
            stale_window: 15,
            stale_m: 0.03,
            stale_deg: 1.0,
        }
    }
}

/// An estimated alignment.
#[derive(Debug, Clone, PartialEq)]
pub struct Alignment {
    /// The transform taking run-frame poses into the baseline's frame.
    pub baseline_from_run: WorldFromCamera,
    /// Pairs that agreed with it.
    pub inliers: usize,
    /// Pairs considered.
    pub pairs: usize,
    /// RMS camera-centre residual of the inliers, metres.
    pub rms_m: f64,
    /// RMS orientation residual of the inliers, degrees.
    pub rms_deg: f64,
}

impl Alignment {
    /// `baseline_from_run · run_pose`: a run pose in the baseline's frame.
    pub fn apply(&self, run_pose: &WorldFromCamera) -> WorldFromCamera {
        run_pose.transformed_by(&self.baseline_from_run.to_rigid())
    }
}

/// What the aligner can say now.
#[derive(Debug, Clone, PartialEq)]
pub enum AlignmentStatus {
    /// Too few consistent pairs yet.
    Unaligned {
        /// Pairs held.
        pairs: usize,
    },
    /// The alignment fits the newest pairs.
    Aligned(Alignment),
    /// The newest pairs no longer fit the alignment (odometry drift, or a wrong alignment).
    Stale {
        /// The alignment over the whole window.
        alignment: Alignment,
        /// Median camera-centre residual of the newest pairs, metres.
        recent_m: f64,
        /// Median orientation residual of the newest pairs, degrees.
        recent_deg: f64,
    },
}

/// Collects pairs and estimates `baseline_from_run`.
#[derive(Debug, Clone)]
pub struct RunAligner {
    cfg: RunAlignerConfig,
    pairs: VecDeque<(Rigid, Rigid)>,
    /// Pairs dropped at the bound.
    pub dropped: u64,
}

fn residual(t: &Rigid, run: &Rigid, base: &Rigid) -> (f64, f64) {
    let p = t * run;
    let d = (p.translation.vector - base.translation.vector).norm();
    let a = angle_between(&p, base).to_degrees();
    (d, a)
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

impl RunAligner {
    /// An empty aligner.
    pub fn new(cfg: RunAlignerConfig) -> Self {
        Self { cfg, pairs: VecDeque::new(), dropped: 0 }
    }

    /// Pairs held.
    pub fn len(&self) -> usize {
        self.pairs.len()
    }

    /// True before the first pair.
    pub fn is_empty(&self) -> bool {
        self.pairs.is_empty()
    }

    /// Adds one keyframe: its pose in the run's frame and its relocalised pose in the
    /// baseline's. Non-finite poses are ignored (returns false).
    pub fn add(&mut self, run_pose: &WorldFromCamera, baseline_pose: &WorldFromCamera) -> bool {
        let r = run_pose.to_rigid();
        let b = baseline_pose.to_rigid();
        if !rigid_is_finite(&r) || !rigid_is_finite(&b) {
            return false;
        }
        if self.pairs.len() >= self.cfg.max_pairs.max(1) {
            self.pairs.pop_front();
            self.dropped += 1;
        }
        self.pairs.push_back((r, b));
        true
    }

    /// The robust estimate over the pairs held, `None` with too few consistent pairs.
    pub fn estimate(&self) -> Option<Alignment> {
        let n = self.pairs.len();
        if n < self.cfg.min_pairs.max(1) {
            return None;
        }
        let agrees = |t: &Rigid, (r, b): &(Rigid, Rigid)| {
            let (d, a) = residual(t, r, b);
            d <= self.cfg.inlier_m && a <= self.cfg.inlier_deg
        };
        // Every pair is a hypothesis (at most 200, evenly spread, to bound the work).
        let step = n.div_ceil(200).max(1);
        let mut best: Option<(usize, Rigid)> = None;
        for (r, b) in self.pairs.iter().step_by(step) {
            let h = b * r.inverse();
            let c = self.pairs.iter().filter(|p| agrees(&h, p)).count();
            if best.as_ref().is_none_or(|(bc, _)| c > *bc) {
                best = Some((c, h));
            }
        }
        let (_, h) = best?;
        let mut t = h;
        for _ in 0..3 {
            let inl: Vec<&(Rigid, Rigid)> = self.pairs.iter().filter(|p| agrees(&t, p)).collect();
            if inl.len() < self.cfg.min_pairs.max(1) {
                return None;
            }
            t = self.fit(&inl)?;
        }
        let inl: Vec<&(Rigid, Rigid)> = self.pairs.iter().filter(|p| agrees(&t, p)).collect();
        if inl.len() < self.cfg.min_pairs.max(1) {
            return None;
        }
        let (mut sd, mut sa) = (0.0, 0.0);
        for (r, b) in &inl {
            let (d, a) = residual(&t, r, b);
            sd += d * d;
            sa += a * a;
        }
        let k = inl.len() as f64;
        Some(Alignment {
            baseline_from_run: WorldFromCamera::from_rigid(&t),
            inliers: inl.len(),
            pairs: n,
            rms_m: (sd / k).sqrt(),
            rms_deg: (sa / k).sqrt(),
        })
    }

    /// Least squares over the inliers: each camera contributes its centre and the points at
    /// `axis_arm_m` along its three axes.
    fn fit(&self, inl: &[&(Rigid, Rigid)]) -> Option<Rigid> {
        let arm = self.cfg.axis_arm_m;
        let mut src: Vec<Vector3<f64>> = Vec::with_capacity(inl.len() * 4);
        let mut dst: Vec<Vector3<f64>> = Vec::with_capacity(inl.len() * 4);
        for (r, b) in inl {
            src.push(r.translation.vector);
            dst.push(b.translation.vector);
            for axis in 0..3 {
                let mut e = Vector3::zeros();
                e[axis] = arm;
                src.push(transform_point(r, &e));
                dst.push(transform_point(b, &e));
            }
        }
        absolute_orientation(&src, &dst, None)
    }

    /// Median residual (metres, degrees) of the newest `stale_window` pairs under
    /// `alignment`: what the stale check compares with its limits.
    pub fn recent_residual(&self, alignment: &Alignment) -> (f64, f64) {
        let t = alignment.baseline_from_run.to_rigid();
        let w = self.cfg.stale_window.max(1).min(self.pairs.len());
        let (mut ds, mut as_): (Vec<f64>, Vec<f64>) =
            self.pairs.iter().rev().take(w).map(|(r, b)| residual(&t, r, b)).unzip();
        (median(&mut ds), median(&mut as_))
    }

    /// The estimate, checked against the newest pairs.
    pub fn status(&self) -> AlignmentStatus {
        let Some(alignment) = self.estimate() else {
            return AlignmentStatus::Unaligned { pairs: self.pairs.len() };
        };
        let (recent_m, recent_deg) = self.recent_residual(&alignment);
        if recent_m > self.cfg.stale_m || recent_deg > self.cfg.stale_deg {
            AlignmentStatus::Stale { alignment, recent_m, recent_deg }
        } else {
            AlignmentStatus::Aligned(alignment)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::rng;
    use proptest::prelude::*;

    fn rigid(w: [f64; 3], t: [f64; 3]) -> Rigid {
        ipc_types::geometry::rigid(ipc_types::geometry::exp_so3(&Vector3::from(w)), Vector3::from(t))
    }

    fn path(i: usize) -> Rigid {
        let a = i as f64 * 0.05;
        rigid([0.0, 0.0, a], [2.0 + 1.5 * a.cos(), 2.0 + 1.5 * a.sin(), 0.9])
    }

    proptest! {
        #[test]
        fn recovers_a_random_rigid_transform_despite_outliers(
            w in proptest::array::uniform3(-3.0f64..3.0),
            t in proptest::array::uniform3(-10.0f64..10.0),
            seed in any::<u64>(),
        ) {
            let truth = rigid(w, t);
            let mut al = RunAligner::new(RunAlignerConfig::default());
            let mut s = seed;
            let mut r = || (rng::step(&mut s) as f64 / u64::MAX as f64) * 2.0 - 1.0;
            for i in 0..60 {
                let base = path(i);
                let mut run = truth.inverse() * base;
                if i % 4 == 0 {
                    // A wrong relocalisation: metres off.
                    run.translation.vector += Vector3::new(2.0 * r(), 2.0 * r(), r());
                } else {
                    run.translation.vector += Vector3::new(0.005 * r(), 0.005 * r(), 0.005 * r());
                }
                prop_assert!(al.add(&WorldFromCamera::from_rigid(&run), &WorldFromCamera::from_rigid(&base)));
            }
            let a = al.estimate().unwrap();
            let est = a.baseline_from_run.to_rigid();
            // Errors where the cameras are (not at the run frame's origin, metres away).
            for i in 0..60 {
                let base = path(i);
                let got = est * truth.inverse() * base;
                let (d, deg) = residual(&Rigid::identity(), &got, &base);
                prop_assert!(d < 0.01, "{d} m");
                prop_assert!(deg < 0.3, "{deg} deg");
            }
            prop_assert!(a.inliers >= 40 && a.inliers <= 46, "{}", a.inliers);
            prop_assert!(matches!(al.status(), AlignmentStatus::Aligned(_)));
        }
    }

    #[test]
    fn drift_is_reported_stale_and_bounds_hold() {
        let truth = rigid([0.1, -0.2, 1.0], [1.0, 2.0, 0.5]);
        let cfg = RunAlignerConfig { max_pairs: 100, ..RunAlignerConfig::default() };
        let mut al = RunAligner::new(cfg);
        assert!(matches!(al.status(), AlignmentStatus::Unaligned { pairs: 0 }));
        for i in 0..150 {
            let base = path(i);
            // Drift: after keyframe 100 the run frame slides 2 mm per keyframe.
            let drift = if i > 100 { (i - 100) as f64 * 0.002 } else { 0.0 };
            let mut run = truth.inverse() * base;
            run.translation.vector.x += drift;
            al.add(&WorldFromCamera::from_rigid(&run), &WorldFromCamera::from_rigid(&base));
        }
        assert_eq!(al.len(), 100);
        assert_eq!(al.dropped, 50);
        assert!(matches!(al.status(), AlignmentStatus::Stale { .. }), "{:?}", al.status());
        let nan = WorldFromCamera::from_parts([f64::NAN, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]);
        assert!(!al.add(&nan, &nan));
    }
}
