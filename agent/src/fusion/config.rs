//! The fusion stage's configuration (paper §3.1) and its memory bound: the `[fusion]` table of
//! the agent's TOML, owned by the stage that reads it.

use serde::Deserialize;

/// Fusion (paper §3.1) and its memory bound.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FusionConfig {
    /// Detection likelihood above which a pixel is back-projected (paper: 0.5).
    pub likelihood_threshold: f32,
    /// Nearest depth used, metres.
    pub min_depth_m: f64,
    /// Farthest depth used, metres (depth noise grows with range).
    pub max_depth_m: f64,
    /// Voxel edge, metres.
    pub voxel_m: f64,
    /// DBSCAN neighbourhood radius over voxel positions, metres.
    pub dbscan_eps_m: f64,
    /// DBSCAN minimum neighbourhood size (the voxel itself included).
    pub dbscan_min_points: u32,
    /// Memory budget of all voxel maps together, bytes (split evenly between queries).
    pub max_bytes: u64,
    /// Keyframes waiting for their detection at most (each holds a copy of its depth).
    pub join_max_pending: usize,
    /// Longest wait for a keyframe's detection, seconds.
    pub join_max_wait_s: f64,
    /// Hypothesis filter: fewest voxels.
    pub min_cluster_voxels: usize,
    /// Hypothesis filter: largest box edge, metres.
    pub max_cluster_extent_m: f64,
    /// Hypothesis filter: lowest mean likelihood.
    pub min_mean_likelihood: f32,
    /// Keyframes whose (decimated) depth is kept for the clusters' views.
    pub views_max_keyframes: usize,
    /// Depth decimation of stored keyframes (block minimum over d × d pixels).
    pub views_depth_decimation: u32,
    /// Slack of the occlusion check, metres.
    pub views_occlusion_margin_m: f64,
    /// Threads that fuse one keyframe's queries in parallel (each query's map is independent);
    /// 1 fuses on the mission thread alone.
    pub threads: usize,
}

impl Default for FusionConfig {
    fn default() -> Self {
        Self {
            likelihood_threshold: 0.5,
            min_depth_m: 0.3,
            max_depth_m: 5.0,
            voxel_m: 0.025,
            dbscan_eps_m: 0.06,
            dbscan_min_points: 5,
            max_bytes: 256 * 1024 * 1024,
            join_max_pending: 32,
            join_max_wait_s: 5.0,
            min_cluster_voxels: 10,
            max_cluster_extent_m: 1.5,
            min_mean_likelihood: 0.55,
            views_max_keyframes: 1000,
            views_depth_decimation: 8,
            views_occlusion_margin_m: 0.1,
            threads: 2,
        }
    }
}

impl FusionConfig {
    /// Checks value ranges that serde cannot; the message names the key.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.likelihood_threshold > 0.0 && self.likelihood_threshold < 1.0) {
            return Err(String::from("fusion.likelihood_threshold must be in (0, 1)"));
        }
        if !(self.min_depth_m >= 0.0 && self.max_depth_m > self.min_depth_m && self.max_depth_m.is_finite()) {
            return Err(String::from("fusion.min_depth_m must be >= 0 and below a finite max_depth_m"));
        }
        if !(self.voxel_m >= 0.001 && self.voxel_m <= 1.0) {
            return Err(String::from("fusion.voxel_m must be in [0.001, 1]"));
        }
        if !(self.dbscan_eps_m >= self.voxel_m && self.dbscan_eps_m <= 10.0 * self.voxel_m) {
            return Err(String::from("fusion.dbscan_eps_m must be between voxel_m and 10 × voxel_m"));
        }
        if self.dbscan_min_points == 0 || self.max_bytes < 1024 * 1024 || self.join_max_pending == 0 {
            return Err(String::from(
                "fusion.dbscan_min_points and join_max_pending must be > 0, max_bytes >= 1 MiB",
            ));
        }
        if !(self.join_max_wait_s > 0.0 && self.join_max_wait_s.is_finite()) {
            return Err(String::from("fusion.join_max_wait_s must be positive"));
        }
        if !(self.max_cluster_extent_m > 0.0 && (0.0..=1.0).contains(&self.min_mean_likelihood)) {
            return Err(String::from(
                "fusion.max_cluster_extent_m must be > 0 and min_mean_likelihood in [0, 1]",
            ));
        }
        if self.views_max_keyframes == 0
            || self.views_depth_decimation == 0
            || self.views_depth_decimation > 64
        {
            return Err(String::from(
                "fusion.views_max_keyframes must be > 0 and views_depth_decimation in 1..=64",
            ));
        }
        if self.threads == 0 || self.threads > 64 {
            return Err(String::from("fusion.threads must be in 1..=64"));
        }
        if !(self.views_occlusion_margin_m >= 0.0 && self.views_occlusion_margin_m.is_finite()) {
            return Err(String::from("fusion.views_occlusion_margin_m must be >= 0"));
        }
        Ok(())
    }
}
