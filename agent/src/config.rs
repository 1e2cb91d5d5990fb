//! Agent configuration: TOML, unknown keys rejected, every default in code.
//!
//! `deploy/config/agent.toml` documents every key with its default; a test parses it and
//! checks that it equals [`AgentConfig::default`], so the file and the code cannot drift.

use std::path::Path;

use serde::Deserialize;

/// Why a configuration could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read config {path}: {source}")]
    Read {
        /// File path.
        path: String,
        /// I/O error.
        source: std::io::Error,
    },
    /// Not valid TOML, an unknown key, or a wrong type.
    #[error("invalid config {path}: {source}")]
    Parse {
        /// File path.
        path: String,
        /// Parser error.
        source: Box<toml::de::Error>,
    },
    /// Parsed but a value is out of range.
    #[error("invalid config value: {0}")]
    Invalid(String),
}

/// Whole agent configuration.
#[derive(Debug, Clone, PartialEq, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct AgentConfig {
    /// Shared-memory services.
    pub ipc: IpcConfig,
    /// Frame validation.
    pub ingest: IngestConfig,
    /// Keyframe selection.
    pub keyframes: KeyframeConfig,
    /// Fusion: join, back-projection, voxel maps, clustering, hypothesis filter.
    pub fusion: FusionConfig,
    /// Status reporting.
    pub status: StatusConfig,
    /// Run archive: keyframes on disk, disk budget, image cache.
    pub archive: crate::archive::ArchiveConfig,
    /// Change filter: view matching, prefilter, photometric check, verdicts.
    pub change: crate::change::ChangeConfig,
    /// VLM server and its schedule (`provider = "none"`: the local scorer decides).
    pub vlm: crate::vlm::VlmConfig,
    /// Run logs (MCAP).
    pub record: crate::record::RecordConfig,
    /// Operator HTTP API.
    pub api: crate::api::ApiConfig,
    /// Registration of unregistered runs into their baseline's frame.
    pub registration: crate::registration::RegistrationConfig,
}

/// Shared-memory services.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IpcConfig {
    /// Prefix of every service name, e.g. `vigil/truck7` → `vigil/truck7/frames`.
    pub service_prefix: String,
    /// How often the loop wakes without traffic to serve control requests, milliseconds.
    pub tick_ms: u64,
}

impl Default for IpcConfig {
    fn default() -> Self {
        Self { service_prefix: "vigil/default".into(), tick_ms: 20 }
    }
}

/// Frame validation limits.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IngestConfig {
    /// Largest accepted image width, pixels.
    pub max_width_px: u32,
    /// Largest accepted image height, pixels.
    pub max_height_px: u32,
    /// Accepted deviation of the pose quaternion's norm from 1.
    pub quaternion_tolerance: f64,
    /// Largest accepted |translation| component, metres (beyond: a corrupt pose).
    pub max_abs_translation_m: f64,
    /// Recompute the payload CRC-32 when the producer stamped one, and reject mismatches.
    pub verify_checksum: bool,
    /// At most one log line per rejection reason per this many seconds (the rest are counted).
    pub reject_log_interval_s: f64,
    /// Sensor streams whose frame-id sequence is tracked at once (oldest forgotten first).
    pub max_tracked_streams: usize,
    /// A run that received no frame for this many seconds says so in status (the sensor is
    /// frozen, dead or unplugged); 0 = never. Set it above the slowest source's frame period.
    pub sensor_silent_after_s: f64,
}

impl Default for IngestConfig {
    fn default() -> Self {
        Self {
            max_width_px: 4096,
            max_height_px: 4096,
            quaternion_tolerance: 1e-3,
            max_abs_translation_m: 100_000.0,
            verify_checksum: true,
            reject_log_interval_s: 5.0,
            max_tracked_streams: 8,
            sensor_silent_after_s: 5.0,
        }
    }
}

/// Keyframe selection (paper §3.1: 5 cm and 0.05 rad).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct KeyframeConfig {
    /// A frame is redundant when a kept keyframe is within this distance…
    pub min_translation_m: f64,
    /// …and within this rotation angle.
    pub min_rotation_rad: f64,
    /// Most keyframes indexed per run; beyond it new keyframes are refused and counted.
    pub max_per_run: usize,
}

impl Default for KeyframeConfig {
    fn default() -> Self {
        Self { min_translation_m: 0.05, min_rotation_rad: 0.05, max_per_run: 100_000 }
    }
}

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

/// Status reporting.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StatusConfig {
    /// Seconds between status lines on stderr (0 = never).
    pub interval_s: f64,
}

impl Default for StatusConfig {
    fn default() -> Self {
        Self { interval_s: 5.0 }
    }
}

impl AgentConfig {
    /// Parses TOML text and validates ranges.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let cfg: Self = toml::from_str(text)
            .map_err(|e| ConfigError::Parse { path: origin.to_owned(), source: Box::new(e) })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Reads and parses a file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| ConfigError::Read { path: path.display().to_string(), source })?;
        Self::from_toml(&text, &path.display().to_string())
    }

    /// Checks value ranges that serde cannot.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |m: &str| Err(ConfigError::Invalid(m.to_owned()));
        if ipc_types::ServiceNames::new(&self.ipc.service_prefix).is_err() {
            return bad("ipc.service_prefix must be '/'-separated segments of [A-Za-z0-9_.-]");
        }
        if self.ipc.tick_ms == 0 || self.ipc.tick_ms > 1000 {
            return bad("ipc.tick_ms must be in 1..=1000");
        }
        let i = &self.ingest;
        if i.max_width_px == 0 || i.max_height_px == 0 || i.max_width_px > 16384 || i.max_height_px > 16384 {
            return bad("ingest.max_width_px / max_height_px must be in 1..=16384");
        }
        if !(i.quaternion_tolerance > 0.0 && i.quaternion_tolerance < 0.5) {
            return bad("ingest.quaternion_tolerance must be in (0, 0.5)");
        }
        if !(i.max_abs_translation_m > 0.0 && i.max_abs_translation_m.is_finite()) {
            return bad("ingest.max_abs_translation_m must be positive and finite");
        }
        if !(i.reject_log_interval_s >= 0.0 && i.reject_log_interval_s.is_finite()) {
            return bad("ingest.reject_log_interval_s must be >= 0");
        }
        if i.max_tracked_streams == 0 || i.max_tracked_streams > 1024 {
            return bad("ingest.max_tracked_streams must be in 1..=1024");
        }
        if !(i.sensor_silent_after_s >= 0.0 && i.sensor_silent_after_s.is_finite()) {
            return bad("ingest.sensor_silent_after_s must be >= 0");
        }
        let k = &self.keyframes;
        if !(k.min_translation_m >= 0.0 && k.min_translation_m.is_finite()) {
            return bad("keyframes.min_translation_m must be >= 0");
        }
        if !(k.min_rotation_rad >= 0.0 && k.min_rotation_rad <= std::f64::consts::PI) {
            return bad("keyframes.min_rotation_rad must be in [0, pi]");
        }
        if k.max_per_run == 0 {
            return bad("keyframes.max_per_run must be > 0");
        }
        let a = &self.archive;
        if a.max_bytes < 16 * 1024 * 1024 || a.queue_keyframes == 0 || !(1..=100).contains(&a.jpeg_quality) {
            return bad("archive.max_bytes must be >= 16 MiB, queue_keyframes > 0, jpeg_quality in 1..=100");
        }
        if a.cache_bytes < 8 * 1024 * 1024 || a.data_dir.as_os_str().is_empty() {
            return bad("archive.cache_bytes must be >= 8 MiB and data_dir set");
        }
        if let Err(m) = self.change.validate() {
            return Err(ConfigError::Invalid(m));
        }
        if let Err(e) = self.vlm.validate() {
            return Err(ConfigError::Invalid(format!("vlm: {e}")));
        }
        let f = &self.fusion;
        if !(f.likelihood_threshold > 0.0 && f.likelihood_threshold < 1.0) {
            return bad("fusion.likelihood_threshold must be in (0, 1)");
        }
        if !(f.min_depth_m >= 0.0 && f.max_depth_m > f.min_depth_m && f.max_depth_m.is_finite()) {
            return bad("fusion.min_depth_m must be >= 0 and below a finite max_depth_m");
        }
        if !(f.voxel_m >= 0.001 && f.voxel_m <= 1.0) {
            return bad("fusion.voxel_m must be in [0.001, 1]");
        }
        if !(f.dbscan_eps_m >= f.voxel_m && f.dbscan_eps_m <= 10.0 * f.voxel_m) {
            return bad("fusion.dbscan_eps_m must be between voxel_m and 10 × voxel_m");
        }
        if f.dbscan_min_points == 0 || f.max_bytes < 1024 * 1024 || f.join_max_pending == 0 {
            return bad("fusion.dbscan_min_points and join_max_pending must be > 0, max_bytes >= 1 MiB");
        }
        if !(f.join_max_wait_s > 0.0 && f.join_max_wait_s.is_finite()) {
            return bad("fusion.join_max_wait_s must be positive");
        }
        if !(f.max_cluster_extent_m > 0.0 && (0.0..=1.0).contains(&f.min_mean_likelihood)) {
            return bad("fusion.max_cluster_extent_m must be > 0 and min_mean_likelihood in [0, 1]");
        }
        if f.views_max_keyframes == 0 || f.views_depth_decimation == 0 || f.views_depth_decimation > 64 {
            return bad("fusion.views_max_keyframes must be > 0 and views_depth_decimation in 1..=64");
        }
        if f.threads == 0 || f.threads > 64 {
            return bad("fusion.threads must be in 1..=64");
        }
        if !(f.views_occlusion_margin_m >= 0.0 && f.views_occlusion_margin_m.is_finite()) {
            return bad("fusion.views_occlusion_margin_m must be >= 0");
        }
        if !(self.status.interval_s >= 0.0 && self.status.interval_s.is_finite()) {
            return bad("status.interval_s must be >= 0");
        }
        self.record.validate().map_err(ConfigError::Invalid)?;
        self.api.validate().map_err(|e| ConfigError::Invalid(e.to_string()))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn documented_file_equals_defaults() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/config/agent.toml");
        let cfg = AgentConfig::load(Path::new(path)).unwrap();
        assert_eq!(cfg, AgentConfig::default());
    }

    #[test]
    fn unknown_keys_and_bad_values_are_rejected() {
        assert!(matches!(
            AgentConfig::from_toml("[ipc]\nprefix = \"x\"\n", "t"),
            Err(ConfigError::Parse { .. })
        ));
        assert!(matches!(AgentConfig::from_toml("bogus = 1\n", "t"), Err(ConfigError::Parse { .. })));
        assert!(matches!(
            AgentConfig::from_toml("[keyframes]\nmax_per_run = 0\n", "t"),
            Err(ConfigError::Invalid(_))
        ));
        assert!(matches!(
            AgentConfig::from_toml("[ipc]\nservice_prefix = \"a b\"\n", "t"),
            Err(ConfigError::Invalid(_))
        ));
        let partial = AgentConfig::from_toml("[keyframes]\nmin_translation_m = 0.1\n", "t").unwrap();
        assert_eq!(partial.keyframes.min_translation_m, 0.1);
        assert_eq!(partial.keyframes.min_rotation_rad, 0.05);
    }
}
