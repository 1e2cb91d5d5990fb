//! Configuration of `vigil-sim-detector`: [`DetectorConfig`] holds every knob of the simulated
//! open-vocabulary detector, with defaults that imitate the paper's detector (SAM 3 on
//! generic queries); [`ProcessConfig`] adds the process around it (services, bounds, timing).
//!
//! The defaults are the documentation: each field says what it does and why its default is
//! what it is. `default.toml` next to this file spells all of them out and a test checks it
//! parses to exactly [`ProcessConfig::default`], so the file and the code cannot drift.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::classes::ObjectClass;
use crate::detector::queries::{RecallCategory, recall_category};

/// Largest size of an object a detection merges with, relative to the detected object's
/// (pixels in view): a mug merges with a plate or a book, not with the table.
pub const MERGE_MAX_AREA_RATIO: u32 = 4;

/// The documented default [`ProcessConfig`], as TOML (every key, with comments).
pub const DEFAULT_TOML: &str = include_str!("default.toml");

/// Largest accepted `downscale` (a 4096-pixel-wide frame still gives 256-pixel masks).
pub const MAX_DOWNSCALE: u32 = 16;
/// Largest accepted `segment_downscale`.
pub const MAX_SEGMENT_DOWNSCALE: u32 = 8;
/// Largest accepted `mask_edge_px`.
pub const MAX_MASK_EDGE_PX: u32 = 16;

/// Why a configuration is unusable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// A value is out of its range.
    #[error("detector config: {field} = {value} is out of range ({range})")]
    OutOfRange {
        /// The key.
        field: String,
        /// The value given.
        value: f64,
        /// The accepted range, in words.
        range: &'static str,
    },
    /// The TOML text could not be parsed (syntax, unknown key, wrong type).
    #[error("detector config: {0}")]
    Parse(String),
}

/// Per-category probability that a detector finds an object that answers the query, in one
/// frame where the object is well visible (tiny objects are found less often, see
/// [`DetectorConfig::min_object_px`]). Recall below one is what makes the paper fuse many
/// frames: an object missed in one keyframe is found in the next.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecallConfig {
    /// Hand-sized things (phones, chargers, cables, mugs, papers, gloves, bottles). Default 0.7.
    pub small_thing: f64,
    /// Bigger things (laptops, bags, backpacks, jackets, blankets). Default 0.85.
    pub large_thing: f64,
    /// Furniture, when a query names it ("chair"). Default 0.9.
    pub furniture: f64,
    /// Walls, floors, doors, when a query names them. Default 0.9.
    pub structure: f64,
    /// People ("person"). Default 0.85.
    pub person: f64,
    /// Posters, when a query names them ("poster"). Default 0.9.
    pub poster: f64,
    /// Overrides for single classes, e.g. `cable = 0.5`. Default: none.
    pub per_class: BTreeMap<ObjectClass, f64>,
}

impl Default for RecallConfig {
    fn default() -> Self {
        Self {
            small_thing: 0.7,
            large_thing: 0.85,
            furniture: 0.9,
            structure: 0.9,
            person: 0.85,
            poster: 0.9,
            per_class: BTreeMap::new(),
        }
    }
}

impl RecallConfig {
    /// The recall of `class`: its override, else its category's value.
    pub fn of(&self, class: ObjectClass) -> f64 {
        if let Some(r) = self.per_class.get(&class) {
            return *r;
        }
        match recall_category(class) {
            RecallCategory::SmallThing => self.small_thing,
            RecallCategory::LargeThing => self.large_thing,
            RecallCategory::Furniture => self.furniture,
            RecallCategory::Structure => self.structure,
            RecallCategory::Person => self.person,
            RecallCategory::Poster => self.poster,
        }
    }
}

/// Knobs of the simulated detector. Pixel sizes are in full-resolution frame pixels and are
/// divided by [`DetectorConfig::downscale`] for the masks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DetectorConfig {
    /// Seed of every random choice; masks are a pure function of (seed, frame id, query text,
    /// id image, object table). Default 1.
    pub seed: u64,
    /// Masks are this many times smaller than the frame in each direction (`width / downscale`,
    /// rounded down). 1 = full resolution. Default 2 (320×240 for 640×480): a quarter of the
    /// shared memory, and the agent scales coordinates by the ratio of sizes.
    pub downscale: u32,
    /// Recall per category of object (see [`RecallConfig`]).
    pub recall: RecallConfig,
    /// Probability per frame that a static look-alike (a monitor for "electronics", a bin for
    /// "trash") fires, times its strength. Default 0.5.
    pub lookalike_rate: f64,
    /// Probability per frame that a poster whose picture matches fires, times its strength.
    /// Default 0.6: pictures fool the detector most of the time (the paper's presentation
    /// space, Figure 4).
    pub poster_rate: f64,
    /// Probability per frame and query that an unrelated object gets a weak partial
    /// detection (the stray hits of a real detector). Default 0.01.
    pub spurious_rate: f64,
    /// Objects differ in how detectable they are, persistently: each object's detection
    /// probability is scaled by a factor in `1 ± per_object_variation` (fixed per object and
    /// query). Default 0.15.
    pub per_object_variation: f64,
    /// Objects covering fewer frame pixels than this are found with probability scaled by
    /// `sqrt(pixels / min_object_px)`. Default 60.
    pub min_object_px: u32,
    /// Mean likelihood of a true detection. Default 0.8.
    pub tp_likelihood_mean: f64,
    /// Standard deviation of a true detection's likelihood between frames. Default 0.08:
    /// true detections mostly lie in 0.6–0.95.
    pub tp_likelihood_spread: f64,
    /// Mean likelihood of a false positive on a poster or look-alike. Default 0.64.
    pub fp_likelihood_mean: f64,
    /// Standard deviation of a false positive's likelihood. Default 0.1: mostly 0.5–0.8, above
    /// the agent's 0.5 threshold about nine times in ten.
    pub fp_likelihood_spread: f64,
    /// Persistent per-object offset of the mean likelihood (standard deviation). Default 0.05.
    pub object_likelihood_spread: f64,
    /// Uniform per-pixel jitter of likelihoods inside a detection, ±. Default 0.04.
    pub pixel_jitter: f64,
    /// Probability that a detection covers only part of its object (a sub-rectangle or an
    /// eroded region). Default 0.3.
    pub partial_prob: f64,
    /// Smallest fraction of the object's box (per axis) a partial sub-rectangle keeps.
    /// Default 0.45.
    pub partial_min_fraction: f64,
    /// Largest bleed of a detection into its surroundings, frame pixels; each detection
    /// bleeds by 0..=this (divided by `downscale`, rounded). Default 3.
    pub bleed_px: u32,
    /// Largest edge error of a detection, frame pixels: per frame, each detection's mask is
    /// grown or shrunk by a whole number of pixels drawn uniformly from 0..=this (divided by
    /// the mask's downscale), as a real segmenter's boundary sits a few pixels off the
    /// object's (a grown mask covers its neighbours' edges). Default 0: off, today's masks.
    pub mask_edge_px: u32,
    /// Probability that a detection's edge error shrinks rather than grows its mask.
    /// Default 0.5.
    pub mask_edge_shrink_prob: f64,
    /// Probability per frame that a detection spills onto one adjacent object — a thing or
    /// piece of furniture whose pixels touch it and that is at most [`MERGE_MAX_AREA_RATIO`]
    /// times its size — and covers it too, as segmenters merge a mug with its plate or a bag
    /// with the chair it leans on. Default 0: off.
    pub merge_prob: f64,
    /// The segmenter works at 1/this of the mask resolution and its masks are upsampled
    /// bilinearly to the mask size (SAM-style low-resolution logits): edges come out blocky
    /// and soft, thin things thinner or gone. Default 1: masks are made at the mask
    /// resolution.
    pub segment_downscale: u32,
    /// Largest background likelihood; background values are mostly near 0. Default 0.2.
    pub background_max: f64,
    /// Spacing of the smooth background field's control points, frame pixels. Default 32.
    pub background_cell_px: u32,
    /// Mean number of random elliptical noise blobs per mask (Poisson). Default 2.
    pub noise_blobs: f64,
    /// Smallest blob semi-axis, frame pixels. Default 4.
    pub blob_min_radius_px: f64,
    /// Largest blob semi-axis, frame pixels. Default 20.
    pub blob_max_radius_px: f64,
    /// Mean peak likelihood of a blob. Default 0.5: about half the blobs cross the threshold
    /// in their centre, so single-frame noise reaches the 3D map and fusion must reject it.
    pub blob_peak_mean: f64,
    /// Standard deviation of a blob's peak. Default 0.12.
    pub blob_peak_spread: f64,
}

impl Default for DetectorConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            downscale: 2,
            recall: RecallConfig::default(),
            lookalike_rate: 0.5,
            poster_rate: 0.6,
            spurious_rate: 0.01,
            per_object_variation: 0.15,
            min_object_px: 60,
            tp_likelihood_mean: 0.8,
            tp_likelihood_spread: 0.08,
            fp_likelihood_mean: 0.64,
            fp_likelihood_spread: 0.1,
            object_likelihood_spread: 0.05,
            pixel_jitter: 0.04,
            partial_prob: 0.3,
            partial_min_fraction: 0.45,
            bleed_px: 3,
            mask_edge_px: 0,
            mask_edge_shrink_prob: 0.5,
            merge_prob: 0.0,
            segment_downscale: 1,
            background_max: 0.2,
            background_cell_px: 32,
            noise_blobs: 2.0,
            blob_min_radius_px: 4.0,
            blob_max_radius_px: 20.0,
            blob_peak_mean: 0.5,
            blob_peak_spread: 0.12,
        }
    }
}

fn check(field: &str, value: f64, lo: f64, hi: f64, range: &'static str) -> Result<(), ConfigError> {
    if value.is_finite() && (lo..=hi).contains(&value) {
        Ok(())
    } else {
        Err(ConfigError::OutOfRange { field: field.to_owned(), value, range })
    }
}

impl DetectorConfig {
    /// Parses the TOML of the detector's knobs alone (the `[masks]` table of a process file,
    /// without the header); unknown keys are errors, omitted keys keep their defaults.
    pub fn from_toml_str(text: &str) -> Result<Self, ConfigError> {
        let cfg: Self = toml::from_str(text).map_err(|e| ConfigError::Parse(e.to_string()))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Checks every value against its range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        const P: &str = "0..=1";
        check("downscale", f64::from(self.downscale), 1.0, f64::from(MAX_DOWNSCALE), "1..=16")?;
        let r = &self.recall;
        for (name, v) in [
            ("recall.small_thing", r.small_thing),
            ("recall.large_thing", r.large_thing),
            ("recall.furniture", r.furniture),
            ("recall.structure", r.structure),
            ("recall.person", r.person),
            ("recall.poster", r.poster),
        ] {
            check(name, v, 0.0, 1.0, P)?;
        }
        for (class, v) in &r.per_class {
            check(&format!("recall.per_class.{}", class.name()), *v, 0.0, 1.0, P)?;
        }
        for (name, v) in [
            ("lookalike_rate", self.lookalike_rate),
            ("poster_rate", self.poster_rate),
            ("spurious_rate", self.spurious_rate),
            ("per_object_variation", self.per_object_variation),
            ("tp_likelihood_mean", self.tp_likelihood_mean),
            ("fp_likelihood_mean", self.fp_likelihood_mean),
            ("partial_prob", self.partial_prob),
            ("partial_min_fraction", self.partial_min_fraction),
            ("background_max", self.background_max),
            ("blob_peak_mean", self.blob_peak_mean),
            ("mask_edge_shrink_prob", self.mask_edge_shrink_prob),
            ("merge_prob", self.merge_prob),
        ] {
            check(name, v, 0.0, 1.0, P)?;
        }
        for (name, v) in [
            ("tp_likelihood_spread", self.tp_likelihood_spread),
            ("fp_likelihood_spread", self.fp_likelihood_spread),
            ("object_likelihood_spread", self.object_likelihood_spread),
            ("pixel_jitter", self.pixel_jitter),
            ("blob_peak_spread", self.blob_peak_spread),
        ] {
            check(name, v, 0.0, 0.5, "0..=0.5")?;
        }
        check("partial_min_fraction", self.partial_min_fraction, 0.05, 1.0, "0.05..=1")?;
        check("min_object_px", f64::from(self.min_object_px), 0.0, 1e6, "0..=1000000")?;
        check("bleed_px", f64::from(self.bleed_px), 0.0, 64.0, "0..=64")?;
        check("mask_edge_px", f64::from(self.mask_edge_px), 0.0, f64::from(MAX_MASK_EDGE_PX), "0..=16")?;
        check(
            "segment_downscale",
            f64::from(self.segment_downscale),
            1.0,
            f64::from(MAX_SEGMENT_DOWNSCALE),
            "1..=8",
        )?;
        check("background_cell_px", f64::from(self.background_cell_px), 1.0, 4096.0, "1..=4096")?;
        check("noise_blobs", self.noise_blobs, 0.0, 64.0, "0..=64")?;
        check("blob_min_radius_px", self.blob_min_radius_px, 0.5, 1024.0, "0.5..=1024")?;
        check(
            "blob_max_radius_px",
            self.blob_max_radius_px,
            self.blob_min_radius_px,
            1024.0,
            ">= blob_min_radius_px, <= 1024",
        )?;
        Ok(())
    }
}

/// Settings of the `vigil-sim-detector` process.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProcessConfig {
    /// Prefix of the shared-memory services (the sensor's and the agent's). Default
    /// `vigil/default`.
    pub service_prefix: String,
    /// Ground-truth id images kept, newest first, to answer keyframe notices. Stored
    /// run-length encoded (a 640×480 room is ~40 KB instead of 600 KB). Default 64: two
    /// seconds at 30 fps, far more than the agent's delay between a frame and its notice.
    pub truth_ring_frames: usize,
    /// Keyframe notices waiting for their truth at once; at the bound the oldest is dropped
    /// (counted). Default 64.
    pub max_pending_keyframes: usize,
    /// How long a notice waits for the truth of its frame (it may arrive just after the
    /// notice), milliseconds. Default 500.
    pub keyframe_wait_ms: u64,
    /// Sleep between polls of the input services, milliseconds (iceoryx2 subscribers are not
    /// waitable). Default 2.
    pub poll_ms: u64,
    /// Seconds between INFO status lines; 0 = none. Default 5.
    pub status_interval_s: f64,
    /// The detector's knobs.
    pub masks: DetectorConfig,
}

impl Default for ProcessConfig {
    fn default() -> Self {
        Self {
            service_prefix: "vigil/default".into(),
            truth_ring_frames: 64,
            max_pending_keyframes: 64,
            keyframe_wait_ms: 500,
            poll_ms: 2,
            status_interval_s: 5.0,
            masks: DetectorConfig::default(),
        }
    }
}

impl ProcessConfig {
    /// Parses a process file (unknown keys are errors; omitted keys keep their defaults) and
    /// validates it.
    pub fn from_toml_str(text: &str) -> Result<Self, ConfigError> {
        let cfg: Self = toml::from_str(text).map_err(|e| ConfigError::Parse(e.to_string()))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Checks every value against its range (the service prefix is checked on use).
    pub fn validate(&self) -> Result<(), ConfigError> {
        check("truth_ring_frames", self.truth_ring_frames as f64, 1.0, 4096.0, "1..=4096")?;
        check("max_pending_keyframes", self.max_pending_keyframes as f64, 1.0, 4096.0, "1..=4096")?;
        check("keyframe_wait_ms", self.keyframe_wait_ms as f64, 0.0, 60_000.0, "0..=60000")?;
        check("poll_ms", self.poll_ms as f64, 1.0, 100.0, "1..=100")?;
        check("status_interval_s", self.status_interval_s, 0.0, 86_400.0, "0..=86400")?;
        self.masks.validate()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn documented_defaults_equal_code() {
        assert_eq!(ProcessConfig::from_toml_str(DEFAULT_TOML).unwrap(), ProcessConfig::default());
        DetectorConfig::default().validate().unwrap();
        let p = ProcessConfig::from_toml_str("keyframe_wait_ms = 20\n[masks]\nseed = 3\n").unwrap();
        assert_eq!((p.keyframe_wait_ms, p.masks.seed, p.poll_ms), (20, 3, 2));
        assert!(ProcessConfig::from_toml_str("poll_ms = 0").is_err());
        assert!(ProcessConfig::from_toml_str("[detector]\nseed = 3").is_err());
    }

    #[test]
    fn partial_files_overrides_and_errors() {
        let cfg = DetectorConfig::from_toml_str(
            "seed = 7\ndownscale = 1\n[recall]\nsmall_thing = 0.5\n[recall.per_class]\ncable = 0.25\n",
        )
        .unwrap();
        assert_eq!((cfg.seed, cfg.downscale), (7, 1));
        assert_eq!(cfg.recall.of(ObjectClass::Cable), 0.25);
        assert_eq!(cfg.recall.of(ObjectClass::Phone), 0.5);
        assert_eq!(cfg.recall.of(ObjectClass::Laptop), 0.85);
        assert_eq!(cfg.poster_rate, DetectorConfig::default().poster_rate);
        assert!(matches!(DetectorConfig::from_toml_str("sede = 1"), Err(ConfigError::Parse(_))));
        assert!(matches!(
            DetectorConfig::from_toml_str("[recall.per_class]\nunicorn = 0.5"),
            Err(ConfigError::Parse(_))
        ));
        assert!(matches!(
            DetectorConfig::from_toml_str("downscale = 0"),
            Err(ConfigError::OutOfRange { .. })
        ));
        assert!(matches!(
            DetectorConfig::from_toml_str("[recall]\nlarge_thing = 1.5"),
            Err(ConfigError::OutOfRange { .. })
        ));
        assert!(matches!(
            DetectorConfig::from_toml_str("blob_min_radius_px = 30.0"),
            Err(ConfigError::OutOfRange { .. })
        ));
        let field =
            DetectorConfig::from_toml_str("mask_edge_px = 3\nmerge_prob = 0.2\nsegment_downscale = 4")
                .unwrap();
        assert_eq!((field.mask_edge_px, field.merge_prob, field.segment_downscale), (3, 0.2, 4));
        for bad in
            ["mask_edge_px = 17", "merge_prob = 1.5", "segment_downscale = 0", "mask_edge_shrink_prob = -0.1"]
        {
            assert!(
                matches!(DetectorConfig::from_toml_str(bad), Err(ConfigError::OutOfRange { .. })),
                "{bad}"
            );
        }
    }
}
