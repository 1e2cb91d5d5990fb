//! The [`FrameSource`] trait: one interface for every producer of RGB-D frames (the synthetic
//! world, TUM RGB-D sequences, ROS 2 bags, MCAP replay), so the publisher and the driver never care where
//! pixels come from.
//!
//! A source renders or decodes straight into the caller's buffers, which in `vigil-sensor` are
//! the loaned shared-memory slices: a frame is never copied between production and delivery.

use ipc_types::FrameLayout;

/// Pinhole intrinsics of the color and depth images (registered: they share one model).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    /// Focal length along x, pixels.
    pub fx_px: f64,
    /// Focal length along y, pixels.
    pub fy_px: f64,
    /// Principal point x, pixels from the left edge (pixel centres are at integer coordinates).
    pub cx_px: f64,
    /// Principal point y, pixels from the top edge.
    pub cy_px: f64,
}

/// A rigid transform `world_from_camera`: maps points in the camera's optical frame
/// (x right, y down, z forward) into the world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// The camera centre in the world frame, metres.
    pub translation_m: [f64; 3],
    /// Rotation as a unit quaternion `x, y, z, w`.
    pub quat_xyzw: [f64; 4],
}

impl Pose {
    /// The identity transform (camera frame = world frame).
    pub const IDENTITY: Pose = Pose { translation_m: [0.0; 3], quat_xyzw: [0.0, 0.0, 0.0, 1.0] };

    /// The rotation as a row-major 3×3 matrix; its columns are the camera axes in the world.
    ///
    /// The quaternion is normalised first, so a slightly denormalised input still yields a
    /// proper rotation.
    pub fn rotation_matrix(&self) -> [[f64; 3]; 3] {
        let [x, y, z, w] = self.quat_xyzw;
        let n = (x * x + y * y + z * z + w * w).sqrt();
        let (x, y, z, w) = if n > 0.0 { (x / n, y / n, z / n, w / n) } else { (0.0, 0.0, 0.0, 1.0) };
        [
            [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)],
            [2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)],
            [2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)],
        ]
    }

    /// Builds a pose from a rotation matrix (row-major, columns = camera axes in the world).
    ///
    /// Uses Shepperd's method (pivot on the largest diagonal term) for numerical stability,
    /// then normalises and picks the sign with `w >= 0`, so equal rotations give equal bytes.
    pub fn from_rotation_matrix(translation_m: [f64; 3], m: &[[f64; 3]; 3]) -> Pose {
        let trace = m[0][0] + m[1][1] + m[2][2];
        let q = if trace > 0.0 {
            let s = (trace + 1.0).sqrt() * 2.0;
            [(m[2][1] - m[1][2]) / s, (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s, 0.25 * s]
        } else if m[0][0] > m[1][1] && m[0][0] > m[2][2] {
            let s = (1.0 + m[0][0] - m[1][1] - m[2][2]).sqrt() * 2.0;
            [0.25 * s, (m[0][1] + m[1][0]) / s, (m[0][2] + m[2][0]) / s, (m[2][1] - m[1][2]) / s]
        } else if m[1][1] > m[2][2] {
            let s = (1.0 + m[1][1] - m[0][0] - m[2][2]).sqrt() * 2.0;
            [(m[0][1] + m[1][0]) / s, 0.25 * s, (m[1][2] + m[2][1]) / s, (m[0][2] - m[2][0]) / s]
        } else {
            let s = (1.0 + m[2][2] - m[0][0] - m[1][1]).sqrt() * 2.0;
            [(m[0][2] + m[2][0]) / s, (m[1][2] + m[2][1]) / s, 0.25 * s, (m[1][0] - m[0][1]) / s]
        };
        let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
        let sign = if q[3] < 0.0 { -1.0 } else { 1.0 };
        let k = sign / n;
        Pose { translation_m, quat_xyzw: [q[0] * k, q[1] * k, q[2] * k, q[3] * k] }
    }

    /// Maps a point from the camera frame into the world frame.
    pub fn transform_point(&self, p_camera: [f64; 3]) -> [f64; 3] {
        let r = self.rotation_matrix();
        let t = self.translation_m;
        [
            r[0][0] * p_camera[0] + r[0][1] * p_camera[1] + r[0][2] * p_camera[2] + t[0],
            r[1][0] * p_camera[0] + r[1][1] * p_camera[1] + r[1][2] * p_camera[2] + t[1],
            r[2][0] * p_camera[0] + r[2][1] * p_camera[1] + r[2][2] * p_camera[2] + t[2],
        ]
    }
}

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
    pub world_from_camera: Pose,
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
    pub world_from_camera: Pose,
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matrix_quaternion_round_trip() {
        // A few rotations hitting every branch of Shepperd's method.
        let quats = [
            [0.0, 0.0, 0.0, 1.0],
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
            [0.5, -0.5, 0.5, -0.5],
            [0.1, 0.7, -0.2, 0.3],
        ];
        for q in quats {
            let p = Pose { translation_m: [1.0, 2.0, 3.0], quat_xyzw: q };
            let back = Pose::from_rotation_matrix(p.translation_m, &p.rotation_matrix());
            let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
            let dot: f64 = q.iter().zip(back.quat_xyzw).map(|(a, b)| a / n * b).sum();
            assert!((dot.abs() - 1.0).abs() < 1e-12, "{q:?} -> {back:?}");
            assert!(back.quat_xyzw[3] >= 0.0);
        }
    }

    #[test]
    fn transform_point_applies_rotation_then_translation() {
        // 90° about z: camera x maps to world y.
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let p = Pose { translation_m: [1.0, 0.0, 0.0], quat_xyzw: [0.0, 0.0, h, h] };
        let w = p.transform_point([1.0, 0.0, 0.0]);
        assert!((w[0] - 1.0).abs() < 1e-12 && (w[1] - 1.0).abs() < 1e-12 && w[2].abs() < 1e-12);
    }
}
