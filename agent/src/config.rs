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
    pub ingest: crate::ingest::IngestConfig,
    /// Keyframe selection.
    pub keyframes: crate::keyframe::KeyframeConfig,
    /// Fusion: join, back-projection, voxel maps, clustering, hypothesis filter.
    pub fusion: crate::fusion::FusionConfig,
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
        self.ingest.validate().map_err(ConfigError::Invalid)?;
        self.keyframes.validate().map_err(ConfigError::Invalid)?;
        self.fusion.validate().map_err(ConfigError::Invalid)?;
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
