//! The simulated open-vocabulary detector (`vigil-sim-detector`): turns the synthetic world's
//! per-pixel object ids into the likelihood masks a real OVOD (SAM 3 or similar) would send,
//! failures included, so the agent can be developed and evaluated without a GPU model.
//!
//! - [`queries`]: what a text query means to the detector (classes, look-alikes, posters).
//! - [`masks`]: the masks of one frame, a pure function of the seed and the inputs.
//! - [`config`]: the knobs, with documented defaults (`default.toml`).
//! - [`state`]: matching keyframe notices with truths, bounded and counted (no ports).
//! - [`process`]: the process speaking Vigil's detector protocol over iceoryx2.

pub mod config;
pub mod masks;
pub mod process;
pub mod queries;
pub mod state;

pub use config::{ConfigError, DetectorConfig, ProcessConfig, RecallConfig};
pub use masks::{IdImage, MaskError, MaskGenerator, MaskSize, mask_size, render_masks};
pub use queries::{Match, PaperQuery, QueryProfile};
