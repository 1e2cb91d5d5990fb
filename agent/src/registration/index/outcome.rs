//! What relocalisation answers: the [`Estimate`] of an accepted query, or the [`Failure`]
//! with its [`FailureReason`] (and the candidate pose the sanity checks refused, if any).

use ipc_types::geometry::WorldFromCamera;

/// A relocalised query.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    /// The query camera's pose in the baseline's frame.
    pub world_from_camera: WorldFromCamera,
    /// PnP inliers after refinement.
    pub inliers: usize,
    /// Correspondences given to PnP.
    pub correspondences: usize,
    /// RMS reprojection error of the inliers, pixels.
    pub rms_px: f64,
    /// RANSAC iterations run.
    pub iterations: u32,
    /// Fraction of inliers with query depth that agree with the baseline's 3D points
    /// (`None` without query depth).
    pub depth_agreement: Option<f64>,
    /// Baseline keyframes whose matches were used, best first.
    pub keyframes: Vec<usize>,
    /// Standard deviation of the camera centre from the PnP fit, metres.
    pub position_sigma_m: f64,
    /// Standard deviation of the orientation from the PnP fit, degrees.
    pub rotation_sigma_deg: f64,
    /// Difference between the 3D-3D fit of the inliers' query depth and the PnP pose
    /// (metres, degrees); `None` without query depth.
    pub disagreement_3d: Option<(f64, f64)>,
    /// The pose fitted to the inliers' query depth points alone (3D-3D, Horn); `None`
    /// without query depth.
    pub fit_3d: Option<WorldFromCamera>,
    /// Whether the pose came from the guided second pass.
    pub guided: bool,
}

/// Why a query was not relocalised.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FailureReason {
    /// The image could not be processed.
    #[error("bad query image: {0}")]
    BadInput(String),
    /// Too few features in the query.
    #[error("only {0} features in the query")]
    TooFewFeatures(usize),
    /// No keyframe shares words with the query.
    #[error("no candidate keyframe")]
    NoCandidates,
    /// Too few matches to try PnP.
    #[error("only {0} matches")]
    TooFewMatches(usize),
    /// RANSAC found no hypothesis.
    #[error("PnP found no pose")]
    PnpFailed,
    /// Sanity: too few inliers.
    #[error("{inliers} inliers < {min}")]
    TooFewInliers {
        /// Inliers found.
        inliers: usize,
        /// Required.
        min: usize,
    },
    /// Sanity: inlier ratio too low.
    #[error("inlier ratio {ratio:.2} < {min:.2}")]
    LowInlierRatio {
        /// Ratio found.
        ratio: f64,
        /// Required.
        min: f64,
    },
    /// Sanity: the pose is not finite.
    #[error("non-finite pose")]
    NonFinite,
    /// Sanity: the geometry leaves the pose poorly determined (e.g. all points far away or
    /// in a small part of the image).
    #[error(
        "pose uncertain: position sigma {position_sigma_m:.3} m, rotation sigma {rotation_sigma_deg:.2} deg"
    )]
    Uncertain {
        /// Camera-centre standard deviation.
        position_sigma_m: f64,
        /// Orientation standard deviation.
        rotation_sigma_deg: f64,
    },
    /// Sanity: the camera is outside the baseline's bounds.
    #[error("camera at {position:?} outside the baseline's bounds")]
    OutsideBounds {
        /// Camera centre found.
        position: [f64; 3],
    },
    /// Sanity: the query's depth disagrees with the baseline's points under the pose.
    #[error("depth agreement {agreement:.2} < {min:.2}")]
    DepthInconsistent {
        /// Fraction agreeing.
        agreement: f64,
        /// Required.
        min: f64,
    },
    /// Sanity: the query has depth, but too few inliers have a usable reading to check the
    /// pose against it.
    #[error("only {with_depth} inliers with depth, {needed} needed to check the pose")]
    DepthUnverifiable {
        /// Inliers with depth.
        with_depth: usize,
        /// Required.
        needed: usize,
    },
    /// Sanity: the 3D-3D fit disagrees with PnP.
    #[error("3D-3D fit differs from PnP by {trans_m:.3} m, {rot_deg:.2} deg")]
    Disagrees3d {
        /// Translation difference.
        trans_m: f64,
        /// Rotation difference.
        rot_deg: f64,
    },
}

impl FailureReason {
    /// Stable short name (for counters and JSON).
    pub fn name(&self) -> &'static str {
        match self {
            FailureReason::BadInput(_) => "bad_input",
            FailureReason::TooFewFeatures(_) => "too_few_features",
            FailureReason::NoCandidates => "no_candidates",
            FailureReason::TooFewMatches(_) => "too_few_matches",
            FailureReason::PnpFailed => "pnp_failed",
            FailureReason::TooFewInliers { .. } => "too_few_inliers",
            FailureReason::LowInlierRatio { .. } => "low_inlier_ratio",
            FailureReason::NonFinite => "non_finite",
            FailureReason::Uncertain { .. } => "uncertain",
            FailureReason::OutsideBounds { .. } => "outside_bounds",
            FailureReason::DepthInconsistent { .. } => "depth_inconsistent",
            FailureReason::DepthUnverifiable { .. } => "depth_unverifiable",
            FailureReason::Disagrees3d { .. } => "disagrees_3d",
        }
    }
}

/// A failed relocalisation.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("relocalisation failed: {reason}")]
pub struct Failure {
    /// Why.
    pub reason: FailureReason,
    /// The pose the sanity checks rejected, when one was computed (diagnostics: lets an
    /// evaluation tell a wrong pose caught from a right one refused).
    pub candidate: Option<WorldFromCamera>,
}
