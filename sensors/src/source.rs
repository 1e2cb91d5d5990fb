//! The [`FrameSource`] trait: one interface for every producer of RGB-D frames (the synthetic
//! world, TUM RGB-D sequences, ROS 2 bags, MCAP replay), so the publisher and the driver never care where
//! pixels come from.
//!
//! A source renders or decodes straight into the caller's buffers, which in `vigil-sensor` are
//! the loaned shared-memory slices: a frame is never copied between production and delivery.

pub use ipc_types::geometry::{Intrinsics, WorldFromCamera};
use ipc_types::{COLOR_FORMAT_RGB8, DEPTH_FORMAT_U16, FrameHeader, FrameLayout, LAYOUT_VERSION};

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

impl FrameMeta {
    /// The header of the frame this meta describes: formats, camera, pose and size from the
    /// source, identity and checksum from the publisher.
    pub fn header(&self, layout: &FrameLayout, ids: FrameIds) -> FrameHeader {
        let mut header = FrameHeader {
            layout_version: LAYOUT_VERSION,
            color_format: COLOR_FORMAT_RGB8,
            depth_format: DEPTH_FORMAT_U16,
            frame_id: ids.frame_id,
            stream_id: ids.stream_id,
            run_id: ids.run_id,
            stamp_ns: self.stamp_ns,
            payload_crc32: ids.payload_crc32,
            depth_m_per_unit: self.depth_m_per_unit,
            fx_px: self.intrinsics.fx_px,
            fy_px: self.intrinsics.fy_px,
            cx_px: self.intrinsics.cx_px,
            cy_px: self.intrinsics.cy_px,
            world_from_camera_translation_m: self.world_from_camera.translation_m(),
            world_from_camera_quat_xyzw: self.world_from_camera.quat_xyzw(),
            ..FrameHeader::default()
        };
        layout.apply(&mut header);
        header
    }
}

/// What the publisher adds to a frame's header: who sent it and its checksum.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FrameIds {
    /// Frame id within the stream.
    pub frame_id: u64,
    /// Sensor session id.
    pub stream_id: u64,
    /// Run id stamped by the sensor.
    pub run_id: u64,
    /// CRC-32 of the payload (0 = none).
    pub payload_crc32: u32,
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

/// What a [`Rewritten`] source changes in each frame's meta (stamp, pose): frame `i`'s meta,
/// counted from the wrapper's first frame.
pub trait MetaRewrite: Send {
    /// Rewrites the meta of frame `i` in place.
    fn rewrite(&mut self, i: u64, meta: &mut FrameMeta);
}

/// A source wrapper that rewrites every frame's meta with `R` and passes the pixels and the
/// ground truth through untouched (the stepped clock, the pose offset).
pub struct Rewritten<R> {
    inner: Box<dyn FrameSource>,
    rewrite: R,
    frames: u64,
}

impl<R: MetaRewrite> Rewritten<R> {
    /// Wraps `inner`.
    pub fn new(inner: Box<dyn FrameSource>, rewrite: R) -> Self {
        Self { inner, rewrite, frames: 0 }
    }
}

impl<R: MetaRewrite> FrameSource for Rewritten<R> {
    fn layout(&self) -> FrameLayout {
        self.inner.layout()
    }

    fn next_into(&mut self, color: &mut [u8], depth: &mut [u8]) -> Result<Option<FrameMeta>, SourceError> {
        let Some(mut meta) = self.inner.next_into(color, depth)? else { return Ok(None) };
        self.rewrite.rewrite(self.frames, &mut meta);
        self.frames += 1;
        Ok(Some(meta))
    }

    fn truth(&self) -> Option<FrameTruth<'_>> {
        self.inner.truth()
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

/// Smallest accepted image side, pixels.
pub const MIN_SIDE_PX: u32 = 8;
/// Largest accepted image side, pixels.
pub const MAX_SIDE_PX: u32 = 4096;
/// Largest accepted image, pixels (4096 × 3072): bounds the shared-memory segment.
pub const MAX_PIXELS: u64 = 4096 * 3072;

/// The rendering sources' default camera model: a Kinect-like 525 px focal length at 640 px
/// width, scaled with the width; principal point in the image centre.
pub fn kinect_like_intrinsics(width_px: u32, height_px: u32) -> Intrinsics {
    let f = 525.0 * f64::from(width_px) / 640.0;
    Intrinsics {
        fx_px: f,
        fy_px: f,
        cx_px: (f64::from(width_px) - 1.0) / 2.0,
        cy_px: (f64::from(height_px) - 1.0) / 2.0,
    }
}

/// Checks a configured image size and nominal frame rate; shared by the rendering sources.
pub fn check_size_and_rate(width_px: u32, height_px: u32, fps: f64) -> Result<(), SourceError> {
    let side_ok = |v: u32| (MIN_SIDE_PX..=MAX_SIDE_PX).contains(&v);
    if !side_ok(width_px) || !side_ok(height_px) {
        return Err(SourceError::InvalidConfig(format!(
            "image size {width_px}x{height_px}: each side must be within {MIN_SIDE_PX}..={MAX_SIDE_PX} px"
        )));
    }
    if u64::from(width_px) * u64::from(height_px) > MAX_PIXELS {
        return Err(SourceError::InvalidConfig(format!(
            "image size {width_px}x{height_px} exceeds {MAX_PIXELS} pixels"
        )));
    }
    if !(fps.is_finite() && fps > 0.0) {
        return Err(SourceError::InvalidConfig(format!("nominal fps {fps} must be positive")));
    }
    Ok(())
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
