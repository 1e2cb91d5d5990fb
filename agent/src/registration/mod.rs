//! Registration: relocalise a run's keyframes into its baseline's coordinate frame, and from
//! many of them estimate the rigid `baseline_from_run` that puts the whole run there.
//!
//! The pipeline follows the thesis' (`monocular-localization-bovw-thesis`, ch. III–IV),
//! done fast and checked: [`features`] (ORB, Hamming matching with ratio test and
//! orientation consistency) → [`vocab`] (a vocabulary tree trained on the baseline's
//! keyframes, TF-IDF, saved beside the baseline) → [`index`] (baseline keyframes with the 3D
//! points their depth gives, an inverted index for the bag-of-words shortlist and a direct
//! index that restricts matching; [`Mode::Shortlist`] or [`Mode::Naive`]) → [`pnp`] (P3P in
//! RANSAC with an iteration count from a confidence level, Levenberg-Marquardt on all
//! inliers) → sanity checks that turn every doubtful pose into a [`Failure`] with its
//! reason → [`align`] (RANSAC over per-frame estimates, least squares, staleness check).
//! The linear algebra is nalgebra's, through `ipc_types::geometry` (rigid transforms on rotation
//! matrices, the exponential map, the absolute orientation). [`online`] runs all this for the mission: the
//! vocabulary trained when a baseline ends, and an unregistered run relocalised on a worker
//! thread while its keyframes wait for the alignment.

// Small fixed-size linear algebra reads best with explicit indices (row, column, axis).
#![allow(clippy::needless_range_loop)]

pub mod align;
pub mod features;
pub mod index;
pub mod online;
pub mod pnp;
pub mod vocab;

use serde::{Deserialize, Serialize};

pub use align::{Alignment, AlignmentStatus, RunAligner, RunAlignerConfig};
pub use features::{MatchConfig, OrbConfig};
pub use index::{
    Estimate, Failure, FailureReason, FrameImage, Mode, PreparedKeyframe, RegistrationIndex,
    RegistrationStats,
};
pub use vocab::{Vocabulary, VocabularyConfig, VocabularyError};

/// Everything registration can be configured with (a section of the agent's config file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RegistrationConfig {
    /// Keyframe retrieval: the bag-of-words shortlist or every keyframe.
    pub mode: Mode,
    /// ORB extraction.
    pub orb: OrbConfig,
    /// Descriptor matching.
    pub matching: MatchConfig,
    /// Vocabulary tree training.
    pub vocabulary: VocabularyConfig,
    /// Run alignment.
    pub align: RunAlignerConfig,
    /// The guided second matching pass.
    pub guided: GuidedConfig,
    /// Online registration of an unregistered run in the mission.
    pub online: online::OnlineConfig,
    /// Tree level of the direct index (matching only compares features under the same node
    /// of this level; 0 = compare all).
    pub direct_index_level: u32,
    /// Keyframes taken from the bag-of-words ranking in shortlist mode.
    pub shortlist_size: usize,
    /// Keyframes (best by match count) whose matches feed PnP.
    pub pnp_keyframes: usize,
    /// Most keyframes an index holds; building from more is an error.
    pub max_keyframes: usize,
    /// RANSAC confidence of drawing one all-inlier sample.
    pub ransac_confidence: f64,
    /// Upper bound of RANSAC iterations.
    pub ransac_max_iterations: u32,
    /// Inlier reprojection error, pixels.
    pub inlier_threshold_px: f64,
    /// Sanity: fewest inliers of an accepted pose.
    pub min_inliers: usize,
    /// Sanity: lowest inlier ratio (inliers / correspondences) of an accepted pose.
    pub min_inlier_ratio: f64,
    /// Sanity: largest camera-centre standard deviation of an accepted pose, metres (from the
    /// refined pose's covariance; the default 2.5 cm keeps 2σ within the 5 cm a relocalised
    /// pose must meet — two map voxels — so a weakly constrained pose, e.g. every inlier on
    /// one far wall, is rejected as uncertain rather than accepted a few cm off).
    pub max_position_sigma_m: f64,
    /// Sanity: largest orientation standard deviation of an accepted pose, degrees (2σ within
    /// 5° by default).
    pub max_rotation_sigma_deg: f64,
    /// Sanity: how far outside the box of the baseline's camera centres a pose may lie, m.
    pub bounds_margin_m: f64,
    /// Nearest usable depth, metres.
    pub min_depth_m: f64,
    /// Farthest usable depth, metres.
    pub max_depth_m: f64,
    /// Depth edge test: a keypoint's 3×3 depth neighbourhood must agree within this
    /// fraction of its depth.
    pub depth_edge_ratio: f64,
    /// RGB-D refinement: σ of a depth point is `floor + at_1m × depth²` metres…
    pub depth_sigma_floor_m: f64,
    /// …with this quadratic part (Kinect-like sensors: ~1.5 mm at 1 m).
    pub depth_sigma_at_1m_m: f64,
    /// Depth consistency (query with depth): a point agrees when within
    /// `abs + rel × depth` metres of the baseline's point…
    pub depth_tolerance_abs_m: f64,
    /// …with this relative part.
    pub depth_tolerance_rel: f64,
    /// …and at least this fraction of the inliers with depth must agree.
    pub min_depth_agreement: f64,
    /// 3D-3D check: the pose fitted to the inliers' depth points must agree with PnP's
    /// within this distance, metres…
    pub max_3d_disagreement_m: f64,
    /// …and this angle, degrees.
    pub max_3d_disagreement_deg: f64,
}

impl Default for RegistrationConfig {
    fn default() -> Self {
        Self {
            mode: Mode::Shortlist,
            orb: OrbConfig::default(),
            matching: MatchConfig::default(),
            vocabulary: VocabularyConfig::default(),
            align: RunAlignerConfig::default(),
            guided: GuidedConfig::default(),
            online: online::OnlineConfig::default(),
            direct_index_level: 2,
            shortlist_size: 8,
            pnp_keyframes: 3,
            max_keyframes: 20_000,
            ransac_confidence: 0.999,
            ransac_max_iterations: 1000,
            inlier_threshold_px: 3.0,
            min_inliers: 30,
            min_inlier_ratio: 0.25,
            max_position_sigma_m: 0.025,
            max_rotation_sigma_deg: 2.5,
            bounds_margin_m: 1.0,
            min_depth_m: 0.3,
            max_depth_m: 6.0,
            depth_edge_ratio: 0.03,
            depth_sigma_floor_m: 0.005,
            depth_sigma_at_1m_m: 0.0015,
            depth_tolerance_abs_m: 0.03,
            depth_tolerance_rel: 0.02,
            min_depth_agreement: 0.6,
            max_3d_disagreement_m: 0.10,
            max_3d_disagreement_deg: 3.0,
        }
    }
}

/// The guided second pass: the first pass' pose (even a weak one) projects the 3D points of
/// the keyframes around it into the query, and matching is restricted to features near each
/// projection. The result replaces the first pass' when it has more inliers; all sanity
/// checks apply to it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GuidedConfig {
    /// Run the guided pass.
    pub enabled: bool,
    /// Fewest first-pass matches to try PnP for a seed pose (an accepted pose still needs
    /// [`RegistrationConfig::min_inliers`]).
    pub min_seed_matches: usize,
    /// Fewest first-pass inliers of a seed pose.
    pub min_seed_inliers: usize,
    /// Keyframes whose points are projected (the first pass' best first, then the nearest).
    pub keyframes: usize,
    /// Nearest keyframes: camera centre within this distance of the seed pose, metres…
    pub max_distance_m: f64,
    /// …and optical axis within this angle of the seed's, degrees.
    pub max_angle_deg: f64,
    /// Search radius around a projection, pixels.
    pub radius_px: f64,
    /// Pyramid levels a query feature may differ from a point's predicted level.
    pub octave_slack: f64,
    /// Largest Hamming distance of a guided match.
    pub max_hamming: u32,
    /// Ratio test among the features within the radius.
    pub ratio: f32,
    /// When the joint seed of the best keyframes gives no accepted pose, seed from each
    /// keyframe's matches alone.
    pub per_keyframe_seeds: bool,
    /// How many keyframes, best-matched first, seed alone when the joint seed fails (at
    /// least [`RegistrationConfig::pnp_keyframes`]; each needs `min_seed_matches`).
    pub seed_keyframes: usize,
}

impl Default for GuidedConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            min_seed_matches: 12,
            min_seed_inliers: 10,
            keyframes: 8,
            max_distance_m: 2.0,
            max_angle_deg: 60.0,
            radius_px: 12.0,
            octave_slack: 2.0,
            max_hamming: 64,
            ratio: 0.9,
            per_keyframe_seeds: true,
            seed_keyframes: 24,
        }
    }
}
