//! TUM RGB-D sequence directories: the standard on-disk format of public RGB-D data, read as a
//! [`FrameSource`](crate::source::FrameSource) ([`TumSource`]) and written from any source ([`export()`]).
//!
//! Vigil's own runs are synthetic; this module is how they meet the rest of the world. A
//! public sequence (or anything converted to this format) can be fed through the whole
//! pipeline, and a synthetic run can be exported and inspected or evaluated with the usual
//! TUM tools (`associate.py`, `evaluate_ate.py`).
//!
//! # The format
//! A sequence directory holds
//! - `rgb.txt` and `depth.txt`: one `timestamp filename` line per image, `#` comments;
//!   timestamps in seconds (Unix time), filenames relative to the directory;
//! - `rgb/*.png`: 8-bit RGB (RGBA, gray and palette images are converted on reading);
//! - `depth/*.png`: 16-bit grayscale, [`DEPTH_UNITS_PER_M`] units per metre (0 = no
//!   measurement), registered to the color image (same camera model, same size);
//! - `groundtruth.txt`: `timestamp tx ty tz qx qy qz qw` lines, the pose of the color
//!   camera's optical centre in the world, at the motion-capture rate;
//! - optionally `camera.txt` (a Vigil addition): one line `fx fy cx cy`. Without it the
//!   camera is TUM's "ROS default" model, [`ROS_DEFAULT_INTRINSICS`], with which TUM
//!   registered its depth images.
//!
//! # Frames
//! Color and depth are captured independently; like `associate.py`, every rgb image is paired
//! with the closest depth image less than [`TumOptions::max_dt_s`] away, closest pairs first,
//! each image used at most once. The pose is the ground truth interpolated at the rgb
//! timestamp (linear translation, slerp rotation) between samples at most
//! [`TumOptions::max_pose_gap_s`] apart; frames outside the trajectory or in a gap are skipped
//! and counted ([`TumSource::skipped_without_pose`]). The frame's `stamp_ns` is the rgb
//! timestamp.
//!
//! # Frames of reference
//! TUM's ground truth is `world_from_camera` for the camera's optical frame (x right, y down,
//! z forward: the frame in which TUM's own tools back-project depth pixels), which is exactly
//! Vigil's [`WorldFromCamera`](crate::source::WorldFromCamera) convention; poses pass through unchanged. The world
//! frame is the motion-capture frame (z up in TUM's recordings), not Vigil's synthetic world.

mod exporter;
pub mod format;
mod source;
#[cfg(test)]
mod tests;

use std::path::PathBuf;

use crate::source::{Intrinsics, SourceError};

pub use exporter::{ExportSummary, export};
pub use source::{TumFrame, TumOptions, TumSource};

/// Depth units per metre in TUM depth images ("depth factor"): 1 unit = 0.2 mm.
pub const DEPTH_UNITS_PER_M: f64 = 5000.0;
/// Default association window: rgb and depth images further apart are not paired.
pub const DEFAULT_MAX_DT_S: f64 = 0.02;
/// Default largest gap between two ground-truth samples that a pose may be interpolated across.
pub const DEFAULT_MAX_POSE_GAP_S: f64 = 0.1;
/// TUM's "ROS default" camera model for 640×480 images, used when there is no `camera.txt`.
pub const ROS_DEFAULT_INTRINSICS: Intrinsics =
    Intrinsics { fx_px: 525.0, fy_px: 525.0, cx_px: 319.5, cy_px: 239.5 };

/// The color image list.
pub const RGB_LIST: &str = "rgb.txt";
/// The depth image list.
pub const DEPTH_LIST: &str = "depth.txt";
/// The trajectory.
pub const GROUNDTRUTH: &str = "groundtruth.txt";
/// The optional camera model.
pub const CAMERA: &str = "camera.txt";

/// Why a TUM sequence could not be read or written. Every variant about a file names it
/// (and the 1-based line, where there is one).
#[derive(thiserror::Error, Debug)]
#[non_exhaustive]
pub enum TumError {
    /// A file could not be opened, read or written (a missing `rgb.txt`, a missing image...).
    #[error("{}: {source}", file.display())]
    Io {
        /// The file.
        file: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// A line of a text file is malformed.
    #[error("{}:{line}: {detail}", file.display())]
    Line {
        /// The text file.
        file: PathBuf,
        /// 1-based line number (0: the file as a whole).
        line: usize,
        /// What is wrong.
        detail: String,
    },
    /// A number is NaN or infinite.
    #[error("{}:{line}: {field} is not a finite number", file.display())]
    NonFinite {
        /// The text file.
        file: PathBuf,
        /// 1-based line number.
        line: usize,
        /// Which field (`timestamp`, `tx`, ..., `fx`, ...).
        field: &'static str,
    },
    /// Two lines of one file carry the same timestamp.
    #[error("{}:{line}: timestamp {stamp_s} appears twice", file.display())]
    DuplicateStamp {
        /// The text file.
        file: PathBuf,
        /// 1-based line number of the later occurrence.
        line: usize,
        /// The timestamp, seconds with six decimals.
        stamp_s: String,
    },
    /// An image is not a decodable PNG (truncated, corrupt, not a PNG at all).
    #[error("{}: cannot decode PNG: {source}", file.display())]
    Png {
        /// The image.
        file: PathBuf,
        /// The decoder's error.
        #[source]
        source: png::DecodingError,
    },
    /// A PNG decodes but is not what the format allows (e.g. an 8-bit depth image).
    #[error("{}: {detail}", file.display())]
    UnsupportedImage {
        /// The image.
        file: PathBuf,
        /// What is wrong.
        detail: String,
    },
    /// An image's size differs from the sequence's (that of the first frame's color image).
    #[error(
        "{}: image is {}x{} px, the sequence is {}x{} px",
        file.display(), actual_px.0, actual_px.1, expected_px.0, expected_px.1
    )]
    SizeMismatch {
        /// The image.
        file: PathBuf,
        /// The sequence's `(width, height)`.
        expected_px: (u32, u32),
        /// This image's `(width, height)`.
        actual_px: (u32, u32),
    },
    /// The sequence yields no frame at all.
    #[error("{}: no frames: {detail}", dir.display())]
    NoFrames {
        /// The sequence directory.
        dir: PathBuf,
        /// Why (no images, no rgb/depth pairs, no poses).
        detail: String,
    },
    /// [`TumOptions`] are out of range.
    #[error("invalid TUM options: {0}")]
    InvalidOptions(String),
    /// Export: a PNG could not be encoded.
    #[error("{}: cannot encode PNG: {source}", file.display())]
    PngEncode {
        /// The image.
        file: PathBuf,
        /// The encoder's error.
        #[source]
        source: png::EncodingError,
    },
    /// Export: the source failed.
    #[error("the exported source failed: {0}")]
    Source(#[from] SourceError),
    /// Export: a frame cannot be represented in the format (stamps not increasing at
    /// microsecond resolution, intrinsics that change, an unusable depth unit, ...).
    #[error("frame {index}: {detail}")]
    Unrepresentable {
        /// 0-based index of the frame in the export.
        index: u64,
        /// What is wrong.
        detail: String,
    },
}

impl From<TumError> for SourceError {
    fn from(e: TumError) -> Self {
        SourceError::Dataset(Box::new(e))
    }
}
