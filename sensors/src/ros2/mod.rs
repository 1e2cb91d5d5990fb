//! ROS 2 bags (MCAP, CDR messages: what `ros2 bag record` writes since Iron) as a
//! [`FrameSource`](crate::source::FrameSource) ([`Ros2Source`], `vigil-sensor --source
//! ros2:BAG.mcap`), and any source written as such a bag ([`export()`], `vigil-sensor
//! export-ros2`), so a user can try Vigil on their own robot's recording.
//!
//! # Decoding
//! MCAP through the workspace's `mcap` crate (streamed with its linear reader: memory scales
//! with the largest chunk, not the bag), CDR through [`cdr-encoding`](cdr_encoding): a
//! maintained serde implementation of plain CDR by the RustDDS / `ros2-client` authors, with
//! borrowed byte sequences (an image's pixels are not copied or parsed element by element) and
//! a serializer for the export. Generated-binding crates (`ros2-interfaces`, `r2r`,
//! `roslibrust`) need a ROS installation or a code generator for six message types; the
//! [`msgs`] module declares them by hand with their `ros2msg` schema texts instead. Chunks
//! must be uncompressed or zstd (the `mcap` crate here is built without lz4).
//!
//! # What a bag must hold
//! - a colour topic: `sensor_msgs/msg/Image` (`rgb8`, `bgr8`, `rgba8`, `bgra8`, `mono8`) or
//!   `sensor_msgs/msg/CompressedImage` (JPEG, PNG);
//! - a depth topic: `Image` (`16UC1`/`mono16` millimetres, `32FC1` metres) or `CompressedImage`
//!   (16-bit PNG, plain or image_transport's `compressedDepth`);
//! - the colour camera's `sensor_msgs/msg/CameraInfo`. **Distortion is refused, not
//!   undistorted**: a non-zero `d` is an error unless the images are rectified
//!   ([`Ros2Options::rectified`], which uses the projection `p` instead of `k`). Undistorting
//!   would resample every frame on the edge for a case (raw fisheye/plumb-bob images) that a
//!   ROS pipeline already solves with `image_proc`;
//! - poses: `/tf` + `/tf_static` (`tf2_msgs/msg/TFMessage`) with a chain from the fixed frame
//!   ([`Ros2Options::fixed_frame`], default `map` if the tree has it, else `odom`) to the
//!   camera's optical frame, or a `geometry_msgs/msg/PoseStamped` / `nav_msgs/msg/Odometry`
//!   topic ([`Ros2Options::pose_topic`]) that then replaces `/tf` (`/tf_static` still supplies
//!   the rest of the chain).
//!
//! Defaults come from the bag ([`bag::scan`]): the first colour and the first depth image
//! topic in file order (the kind is told by the first message's encoding), and the
//! `CameraInfo` beside each (same namespace: `/camera/color/image_raw` →
//! `/camera/color/camera_info`).
//!
//! # Frames
//! - **Stamps** are the images' `header.stamp`; a frame's stamp is its colour image's.
//!   Images whose stamp is not after the previous one of their topic are out of order: skipped
//!   and counted ([`Ros2Counters::out_of_order`]).
//! - **Pairing**: each colour image takes the nearest unused depth image within
//!   [`Ros2Options::slop_s`] (approximate time); colour images without one are skipped and
//!   counted.
//! - **Registration**: depth whose `frame_id` is the colour image's and whose size is the same is
//!   registered and passes through. Otherwise it is **resampled**: reprojected into the colour
//!   camera with the depth `CameraInfo` and the static TF extrinsic between the two frames
//!   (nearest surface wins); without either, the bag is refused at open with a message saying
//!   what is missing.
//! - **Poses**: the TF chain is interpolated at the stamp (lerp + slerp) and never
//!   extrapolated; a frame whose chain is incomplete, or spans a gap longer than
//!   [`Ros2Options::max_tf_gap_s`], is skipped and counted ([`Ros2Counters::missing_tf`]).
//!   Vigil's `world_from_camera` is `fixed_from_camera_optical`.
//!
//! # Bounds
//! Images wait in bounded queues: for their depth partner, then for the TF samples after
//! their stamp (at most [`Ros2Options::tf_wait_s`] of colour stamps). Queued message bytes are
//! capped at [`Ros2Options::max_buffer_bytes`]; at the cap the oldest image is decided with
//! what has arrived (paired with the best depth so far, posed if its TF is there, otherwise
//! skipped and counted), so memory never grows with the bag. The TF buffer has its own bounds
//! ([`tf::TfLimits`]).
//!
//! # Damaged bags
//! A truncated or corrupt bag is read up to the damage (like the run-log recovery): the
//! complete chunks before it are replayed, then the source ends and says where it stopped
//! ([`Ros2Counters::truncated`]). Undecodable messages are skipped and counted; unsupported
//! encodings stop the source with an error naming the topic.
//!
//! # Simulation ground truth (a Vigil addition)
//! [`export()`] of a simulated source also writes each frame's object ids
//! (`/vigil/sim/object_ids`, `mono16`) and the object table (`/vigil/sim/objects`,
//! `std_msgs/msg/String`, JSON). When a bag has them, [`Ros2Source`] hands them to the
//! simulated detector like the synthetic world does, so a patrol replayed from a bag can be
//! compared with the direct source. Real bags have neither and need a real detector.

pub mod bag;
mod export;
pub mod images;
pub mod msgs;
mod source;
#[cfg(test)]
mod tests;
pub mod tf;

use std::path::PathBuf;

pub use export::{ExportOptions, ExportSummary, export};
pub use source::{Ros2Counters, Ros2Source};

use crate::source::SourceError;

/// Topic of the simulated object ids (see the module documentation).
pub const SIM_IDS_TOPIC: &str = "/vigil/sim/object_ids";
/// Topic of the simulated object table.
pub const SIM_OBJECTS_TOPIC: &str = "/vigil/sim/objects";

/// How a bag is read; [`Default`] finds everything from the bag.
#[derive(Debug, Clone, PartialEq)]
pub struct Ros2Options {
    /// Colour image topic (`Image` or `CompressedImage`); `None` = the first colour topic.
    pub color_topic: Option<String>,
    /// Depth image topic; `None` = the first depth topic.
    pub depth_topic: Option<String>,
    /// `CameraInfo` of the colour camera; `None` = the one beside the colour topic.
    pub camera_info_topic: Option<String>,
    /// `CameraInfo` of the depth camera (needed only for depth that is not registered);
    /// `None` = the one beside the depth topic.
    pub depth_info_topic: Option<String>,
    /// The camera's optical frame; `None` = the colour images' `frame_id`.
    pub camera_frame: Option<String>,
    /// The fixed (world) frame; `None` = `map` if the TF tree has it, else `odom` (with a pose
    /// topic: the poses' `frame_id`).
    pub fixed_frame: Option<String>,
    /// A `PoseStamped` or `Odometry` topic that replaces `/tf`.
    pub pose_topic: Option<String>,
    /// With a `PoseStamped` topic: the frame whose pose it is; `None` = the camera frame.
    pub pose_child_frame: Option<String>,
    /// Largest colour–depth stamp difference that pairs two images, seconds.
    pub slop_s: f64,
    /// Largest gap between TF samples that a pose is interpolated across, seconds.
    pub max_tf_gap_s: f64,
    /// How far (in colour stamps) an image waits for the TF after its stamp, seconds.
    pub tf_wait_s: f64,
    /// The images are rectified: intrinsics from `CameraInfo.p`, distortion ignored.
    pub rectified: bool,
    /// Queued message bytes at most (see the module documentation).
    pub max_buffer_bytes: usize,
}

impl Default for Ros2Options {
    fn default() -> Self {
        Self {
            color_topic: None,
            depth_topic: None,
            camera_info_topic: None,
            depth_info_topic: None,
            camera_frame: None,
            fixed_frame: None,
            pose_topic: None,
            pose_child_frame: None,
            slop_s: 0.02,
            max_tf_gap_s: 1.0,
            tf_wait_s: 1.0,
            rectified: false,
            max_buffer_bytes: 256 << 20,
        }
    }
}

impl Ros2Options {
    fn validate(&self) -> Result<(), Ros2Error> {
        let bad = |what: String| Err(Ros2Error::InvalidOptions(what));
        for (name, v) in
            [("slop", self.slop_s), ("max TF gap", self.max_tf_gap_s), ("TF wait", self.tf_wait_s)]
        {
            if !(v.is_finite() && (0.0..=3600.0).contains(&v)) {
                return bad(format!("{name} {v} s must be between 0 and 3600 s"));
            }
        }
        if self.max_buffer_bytes < (1 << 20) {
            return bad(format!("buffer of {} bytes is below 1 MiB", self.max_buffer_bytes));
        }
        Ok(())
    }
}

/// Why a bag cannot be read (or written). Every variant names the file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Ros2Error {
    /// The file cannot be opened, read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The bag.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// Not an MCAP file, or damaged before its first message.
    #[error("{}: not a readable MCAP file: {detail}", path.display())]
    NotMcap {
        /// The bag.
        path: PathBuf,
        /// The reader's error.
        detail: String,
    },
    /// The bag's chunks use a compression this build cannot read.
    #[error(
        "{}: chunks are compressed with {compression}, which this build cannot read (zstd or none); \
         rewrite the bag, e.g. `mcap recover --compression zstd`", path.display()
    )]
    Compression {
        /// The bag.
        path: PathBuf,
        /// The compression named in the file.
        compression: String,
    },
    /// A topic Vigil needs is missing, ambiguous or of the wrong type.
    #[error("{}: {detail}", path.display())]
    Topic {
        /// The bag.
        path: PathBuf,
        /// What is wrong, with the topics the bag has.
        detail: String,
    },
    /// The camera cannot be used as recorded (distortion, unregistered depth without
    /// extrinsic, bad intrinsics, binning).
    #[error("{}: {detail}", path.display())]
    Camera {
        /// The bag.
        path: PathBuf,
        /// What is wrong.
        detail: String,
    },
    /// An image of a topic uses an encoding that cannot be converted.
    #[error("{}: topic {topic}: {detail}", path.display())]
    Encoding {
        /// The bag.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// The encoding and what is supported.
        detail: String,
    },
    /// No frame could be made.
    #[error("{}: no frames: {detail}", path.display())]
    NoFrames {
        /// The bag.
        path: PathBuf,
        /// Why, with the counters.
        detail: String,
    },
    /// [`Ros2Options`] out of range.
    #[error("invalid ROS 2 bag options: {0}")]
    InvalidOptions(String),
    /// Export: the source failed.
    #[error("the exported source failed: {0}")]
    Source(#[from] SourceError),
    /// Export: writing the MCAP failed.
    #[error("{}: writing the bag: {detail}", path.display())]
    Write {
        /// The bag.
        path: PathBuf,
        /// The writer's error.
        detail: String,
    },
    /// Export: a frame cannot be represented (stamps not increasing, a stamp past 2038, ...).
    #[error("frame {index}: {detail}")]
    Unrepresentable {
        /// 0-based index of the frame in the export.
        index: u64,
        /// What is wrong.
        detail: String,
    },
}

impl From<Ros2Error> for SourceError {
    fn from(e: Ros2Error) -> Self {
        SourceError::Dataset(Box::new(e))
    }
}
