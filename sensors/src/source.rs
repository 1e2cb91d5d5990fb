//! The [`FrameSource`] trait: one interface for every producer of RGB-D frames (the synthetic
//! world, TUM RGB-D sequences, ROS 2 bags, MCAP replay), so the publisher and the driver never care where
//! pixels come from.
//!
//! A source renders or decodes straight into the caller's buffers, which in `vigil-sensor` are
//! the loaned shared-memory slices: a frame is never copied between production and delivery.

use ipc_types::FrameLayout;
pub use ipc_types::geometry::{Intrinsics, WorldFromCamera};

/// Everything about one frame except its pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameMeta {
    /// Capture time, nanoseconds since the Unix epoch.
    pub stamp_ns: u64,
    /// Camera model.
    pub intrinsics: Intrinsics,
    /// Metres per depth unit (0.001 = millimetres).
    pub depth_m_per_unit: f64,
    /// Camera pose at capture time.
    pub world_from_camera: WorldFromCamera,
}

/// Why a source could not produce a frame.
#[derive(thiserror::Error, Debug)]
#[non_exhaustive]
pub enum SourceError {
    /// The source's configuration is unusable (zero or absurd sizes, bad rates, ...).
    #[error("invalid source configuration: {0}")]
    InvalidConfig(String),
    /// The caller's buffer does not match the source's layout.
    #[error("{buffer} buffer holds {actual} bytes, the layout needs {expected}")]
    BufferSize {
        /// Which buffer (`color` or `depth`).
        buffer: &'static str,
        /// Bytes the layout needs.
        expected: usize,
        /// Bytes given.
        actual: usize,
    },
    /// A recorded dataset is missing, malformed or inconsistent. The inner error says which
    /// file (and line); for TUM RGB-D sequences it is a [`crate::tum::TumError`], which callers
    /// can get back with `downcast_ref`.
    #[error(transparent)]
    Dataset(Box<dyn std::error::Error + Send + Sync + 'static>),
}

/// A producer of RGB-D frames with a fixed resolution.
pub trait FrameSource: Send {
    /// The resolution (and so the payload layout) of every frame of this source.
    fn layout(&self) -> FrameLayout;

    /// Renders the next frame straight into the caller's buffers (they are the loaned
    /// shared-memory slices): `color` is `width*height*3` RGB8 bytes, `depth` is
    /// `width*height*2` bytes holding u16 little-endian depth units (0 = no measurement).
    /// Returns `Ok(None)` at the end of the source.
    fn next_into(&mut self, color: &mut [u8], depth: &mut [u8]) -> Result<Option<FrameMeta>, SourceError>;

    /// Ground truth of the frame last returned by [`FrameSource::next_into`], for simulated
    /// sources: the per-pixel object ids (row-major, `width*height`, 0 = nothing hit) and the
    /// **true** `world_from_camera` (the header carries the pose with simulated odometry
    /// noise). Real sources have none.
    fn truth(&self) -> Option<FrameTruth<'_>> {
        None
    }
}

/// Simulation ground truth of one frame (see [`FrameSource::truth`]).
#[derive(Debug, Clone, Copy)]
pub struct FrameTruth<'a> {
    /// Object id per pixel, row-major; ids index the source's [`crate::classes::ObjectTable`].
    pub object_ids: &'a [u16],
    /// The camera's true pose.
    pub world_from_camera: WorldFromCamera,
}

/// Checks the caller's buffers against a layout; shared by every source.
pub fn check_buffers(layout: &FrameLayout, color: &[u8], depth: &[u8]) -> Result<(), SourceError> {
    if color.len() != layout.color_len() {
        return Err(SourceError::BufferSize {
            buffer: "color",
            expected: layout.color_len(),
            actual: color.len(),
        });
    }
    if depth.len() != layout.depth_len() {
        return Err(SourceError::BufferSize {
            buffer: "depth",
            expected: layout.depth_len(),
            actual: depth.len(),
        });
    }
    Ok(())
}
