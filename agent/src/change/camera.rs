//! The change filter's cameras: an archived keyframe's model at its pose (geometry's
//! [`PosedCamera`]), the one place where a patrol's archived pose enters its baseline's frame,
//! and a keyframe's images at its camera as the prefilter and the photometric comparison read
//! them ([`KeyframeView`]).

use ipc_types::geometry::{PosedCamera, WorldFromCamera};

use crate::archive::{KeyframeImages, KeyframeRecord};
use crate::images::{ColorImage, DepthImage};

/// Camera model and `world_from_camera` of one keyframe: geometry's posed camera.
pub type Camera = PosedCamera;

/// The camera of an archived keyframe, at its archived pose.
pub fn of_record(r: &KeyframeRecord) -> Camera {
    posed(r, r.pose())
}

/// An archived keyframe's camera model at `pose`.
fn posed(r: &KeyframeRecord, pose: WorldFromCamera) -> Camera {
    PosedCamera::new(r.camera(), pose)
}

/// The frame a run's archived keyframe poses are in, relative to its baseline's.
///
/// A registered run's poses are in the baseline's frame already; an unregistered patrol's
/// archive keeps its own odometry poses (so the archive stays the run's record), and its
/// cameras reach the baseline's frame only through `baseline_from_run`, the run's alignment
/// as it stood when its clusters were handed to the change filter. This is the one place
/// where an archived patrol keyframe becomes a camera comparable with the baseline's.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RunFrame {
    /// `baseline_from_run`; `None` for a run registered to its baseline.
    pub baseline_from_run: Option<WorldFromCamera>,
}

impl RunFrame {
    /// The baseline-frame `world_from_camera` of one of the run's archived keyframes.
    pub fn pose(&self, r: &KeyframeRecord) -> WorldFromCamera {
        match &self.baseline_from_run {
            Some(t) => t.compose(&r.pose()),
            None => r.pose(),
        }
    }

    /// The baseline-frame camera of one of the run's archived keyframes.
    pub fn camera(&self, r: &KeyframeRecord) -> Camera {
        posed(r, self.pose(r))
    }
}

/// One keyframe's images at a camera: what the prefilter (depth) and the photometric
/// comparison (depth and colour) sample. Pixels outside the images read as "no depth" and
/// "no colour".
#[derive(Debug, Clone, Copy)]
pub struct KeyframeView<'a> {
    /// The camera the images are seen from.
    pub camera: Camera,
    /// RGB8 colour (may be empty where only depth is read).
    pub color: &'a ColorImage,
    /// Depth units (0 = none).
    pub depth: &'a DepthImage,
    /// Metres per depth unit.
    pub depth_m_per_unit: f64,
}

impl<'a> KeyframeView<'a> {
    /// An archived keyframe's images seen from `camera` (its own, or its baseline-frame one).
    pub fn of(img: &'a KeyframeImages, camera: Camera) -> Self {
        Self { camera, color: &img.color, depth: &img.depth, depth_m_per_unit: img.record.depth_m_per_unit }
    }

    /// Depth in metres at pixel `u, v` (0 = none, or outside the image).
    #[inline]
    pub fn depth_m(&self, u: i64, v: i64) -> f64 {
        match (u32::try_from(u), u32::try_from(v)) {
            (Ok(u), Ok(v)) => {
                self.depth.get_pixel_checked(u, v).map_or(0.0, |d| f64::from(d.0[0]) * self.depth_m_per_unit)
            }
            _ => 0.0,
        }
    }

    /// Depth in metres at the pixel holding the sub-pixel position `u, v` (0 = none, outside,
    /// or not a number).
    #[inline]
    pub fn depth_m_at(&self, u: f64, v: f64) -> f64 {
        if !(u >= 0.0 && v >= 0.0) {
            return 0.0;
        }
        self.depth_m(u as i64, v as i64)
    }

    /// Colour at pixel `u, v`; `None` outside the image.
    #[inline]
    pub fn rgb(&self, u: i64, v: i64) -> Option<[f32; 3]> {
        let px = self.color.get_pixel_checked(u32::try_from(u).ok()?, u32::try_from(v).ok()?)?;
        Some(px.0.map(f32::from))
    }
}

/// Angle between two unit vectors, radians.
pub fn angle_between(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    let dot = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    dot.clamp(-1.0, 1.0).acos()
}

/// Euclidean distance.
pub fn distance(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::geometry::Intrinsics;
    use ipc_types::geometry::PinholeCamera;

    #[test]
    fn an_unregistered_run_camera_is_put_into_the_baseline_frame() {
        let h = (90f64.to_radians() / 2.0).sin();
        let record = KeyframeRecord {
            index: 3,
            stream_id: 1,
            frame_id: 9,
            stamp_ns: 0,
            width_px: 640,
            height_px: 480,
            intrinsics: [525.0, 525.0, 319.5, 239.5],
            translation_m: [1.0, 0.0, 0.0],
            quat_xyzw: [0.0, 0.0, 0.0, 1.0],
            depth_m_per_unit: 0.001,
            bytes: 0,
        };
        // Registered: the archived pose is the baseline-frame pose.
        assert_eq!(RunFrame::default().camera(&record), of_record(&record));
        // baseline_from_run: 90° about z, then 2 m along y.
        let frame = RunFrame {
            baseline_from_run: Some(WorldFromCamera::from_parts(
                [0.0, 2.0, 0.0],
                [0.0, 0.0, h, (1.0 - h * h).sqrt()],
            )),
        };
        let cam = frame.camera(&record);
        assert!(
            (cam.centre_m()[0]).abs() < 1e-12 && (cam.centre_m()[1] - 3.0).abs() < 1e-12,
            "{:?}",
            cam.centre_m()
        );
        // The optical axis (camera z = world z here) is unchanged by a yaw; camera x turns to +y.
        assert!((cam.rotation_rows()[1][0] - 1.0).abs() < 1e-12, "{:?}", cam.rotation_rows());
    }

    #[test]
    fn project_and_unproject_agree() {
        let k = Intrinsics { fx_px: 525.0, fy_px: 525.0, cx_px: 319.5, cy_px: 239.5 };
        // Rotated 30° about world z, moved.
        let h = (30f64.to_radians() / 2.0).sin();
        let pose = WorldFromCamera::from_parts([1.0, 2.0, 0.9], [0.0, 0.0, h, (1.0 - h * h).sqrt()]);
        let cam = Camera::new(PinholeCamera { intrinsics: k, width_px: 640, height_px: 480 }, pose);
        let p = cam.unproject(100.0, 300.0, 2.5);
        let (px, z) = cam.sees(&p, 0.1, 0.0).unwrap();
        assert!((px[0] - 100.0).abs() < 1e-9 && (px[1] - 300.0).abs() < 1e-9 && (z - 2.5).abs() < 1e-9);
        assert!(cam.sees(&cam.unproject(100.0, 300.0, -1.0), 0.1, 0.0).is_none());
        assert!((angle_between(&cam.z_axis(), &cam.z_axis())).abs() < 1e-6);
    }

    #[test]
    fn a_view_reads_inside_its_images_and_nothing_outside() {
        let k = Intrinsics { fx_px: 10.0, fy_px: 10.0, cx_px: 1.5, cy_px: 0.5 };
        let cam = Camera::new(
            PinholeCamera { intrinsics: k, width_px: 4, height_px: 2 },
            WorldFromCamera::identity(),
        );
        let depth = DepthImage::from_fn(4, 2, |u, v| image::Luma([(1000 + 10 * u + 100 * v) as u16]));
        let color = ColorImage::from_fn(4, 2, |u, v| image::Rgb([u as u8, v as u8, 7]));
        let view = KeyframeView { camera: cam, color: &color, depth: &depth, depth_m_per_unit: 0.001 };
        assert!((view.depth_m(3, 1) - 1.13).abs() < 1e-12);
        assert!((view.depth_m_at(2.9, 1.99) - 1.12).abs() < 1e-12);
        assert_eq!(view.rgb(3, 1), Some([3.0, 1.0, 7.0]));
        for (u, v) in [(-1, 0), (0, -1), (4, 0), (0, 2), (i64::MAX, 0)] {
            assert_eq!((view.depth_m(u, v), view.rgb(u, v)), (0.0, None), "{u} {v}");
        }
        for (u, v) in [(-0.5, 0.0), (4.0, 0.0), (f64::NAN, 0.0), (0.0, f64::INFINITY)] {
            assert_eq!(view.depth_m_at(u, v), 0.0, "{u} {v}");
        }
    }
}
