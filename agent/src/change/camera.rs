//! A pinhole camera with its pose, as the change filter uses it: world ↔ camera ↔ pixel.

use crate::archive::KeyframeRecord;
use ipc_types::geometry::Intrinsics;
use ipc_types::geometry::WorldFromCamera;

/// Camera model and `world_from_camera` of one keyframe.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Intrinsics, pixels.
    pub intrinsics: Intrinsics,
    /// `world_from_camera` rotation.
    pub rotation: [[f64; 3]; 3],
    /// Camera centre, world metres.
    pub centre_m: [f64; 3],
    /// Image width, pixels.
    pub width_px: u32,
    /// Image height, pixels.
    pub height_px: u32,
}

impl Camera {
    /// From intrinsics, pose and image size.
    pub fn new(intrinsics: Intrinsics, pose: &WorldFromCamera, width_px: u32, height_px: u32) -> Self {
        Self {
            intrinsics,
            rotation: pose.rotation_rows(),
            centre_m: pose.translation_m(),
            width_px,
            height_px,
        }
    }

    /// The camera of an archived keyframe.
    pub fn of_record(r: &KeyframeRecord) -> Self {
        Self::new(r.intrinsics(), &r.pose(), r.width_px, r.height_px)
    }

    /// The optical (z) axis in the world frame.
    pub fn z_axis(&self) -> [f64; 3] {
        [self.rotation[0][2], self.rotation[1][2], self.rotation[2][2]]
    }

    /// Camera-frame coordinates of a world point.
    #[inline]
    pub fn to_camera(&self, p: &[f64; 3]) -> [f64; 3] {
        let d = [p[0] - self.centre_m[0], p[1] - self.centre_m[1], p[2] - self.centre_m[2]];
        let r = &self.rotation;
        [
            r[0][0] * d[0] + r[1][0] * d[1] + r[2][0] * d[2],
            r[0][1] * d[0] + r[1][1] * d[1] + r[2][1] * d[2],
            r[0][2] * d[0] + r[1][2] * d[1] + r[2][2] * d[2],
        ]
    }

    /// World coordinates of a camera-frame point.
    #[inline]
    pub fn to_world(&self, c: &[f64; 3]) -> [f64; 3] {
        let r = &self.rotation;
        let t = &self.centre_m;
        [
            r[0][0] * c[0] + r[0][1] * c[1] + r[0][2] * c[2] + t[0],
            r[1][0] * c[0] + r[1][1] * c[1] + r[1][2] * c[2] + t[1],
            r[2][0] * c[0] + r[2][1] * c[1] + r[2][2] * c[2] + t[2],
        ]
    }

    /// Pixel of a camera-frame point in front of the camera (`z > 0`).
    #[inline]
    pub fn project(&self, c: &[f64; 3]) -> [f64; 2] {
        let k = &self.intrinsics;
        [k.fx_px * c[0] / c[2] + k.cx_px, k.fy_px * c[1] / c[2] + k.cy_px]
    }

    /// Pixel of a world point when it is at least `min_z` in front and inside the image with
    /// `margin_px` to spare, with its depth.
    #[inline]
    pub fn sees(&self, p: &[f64; 3], min_z: f64, margin_px: f64) -> Option<([f64; 2], f64)> {
        let c = self.to_camera(p);
        if c[2].is_nan() || c[2] <= min_z {
            return None;
        }
        let px = self.project(&c);
        let inside = px[0] >= margin_px
            && px[1] >= margin_px
            && px[0] < f64::from(self.width_px) - margin_px
            && px[1] < f64::from(self.height_px) - margin_px;
        inside.then_some((px, c[2]))
    }

    /// World point of pixel `(u, v)` at depth `z` (metres along the optical axis).
    #[inline]
    pub fn unproject(&self, u: f64, v: f64, z: f64) -> [f64; 3] {
        let k = &self.intrinsics;
        self.to_world(&[(u - k.cx_px) / k.fx_px * z, (v - k.cy_px) / k.fy_px * z, z])
    }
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
        Camera::new(r.intrinsics(), &self.pose(r), r.width_px, r.height_px)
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
        assert_eq!(RunFrame::default().camera(&record), Camera::of_record(&record));
        // baseline_from_run: 90° about z, then 2 m along y.
        let frame = RunFrame {
            baseline_from_run: Some(WorldFromCamera::from_parts(
                [0.0, 2.0, 0.0],
                [0.0, 0.0, h, (1.0 - h * h).sqrt()],
            )),
        };
        let cam = frame.camera(&record);
        assert!(
            (cam.centre_m[0]).abs() < 1e-12 && (cam.centre_m[1] - 3.0).abs() < 1e-12,
            "{:?}",
            cam.centre_m
        );
        // The optical axis (camera z = world z here) is unchanged by a yaw; camera x turns to +y.
        assert!((cam.rotation[1][0] - 1.0).abs() < 1e-12, "{:?}", cam.rotation);
    }

    #[test]
    fn project_and_unproject_agree() {
        let k = Intrinsics { fx_px: 525.0, fy_px: 525.0, cx_px: 319.5, cy_px: 239.5 };
        // Rotated 30° about world z, moved.
        let h = (30f64.to_radians() / 2.0).sin();
        let pose = WorldFromCamera::from_parts([1.0, 2.0, 0.9], [0.0, 0.0, h, (1.0 - h * h).sqrt()]);
        let cam = Camera::new(k, &pose, 640, 480);
        let p = cam.unproject(100.0, 300.0, 2.5);
        let (px, z) = cam.sees(&p, 0.1, 0.0).unwrap();
        assert!((px[0] - 100.0).abs() < 1e-9 && (px[1] - 300.0).abs() < 1e-9 && (z - 2.5).abs() < 1e-9);
        assert!(cam.sees(&cam.unproject(100.0, 300.0, -1.0), 0.1, 0.0).is_none());
        assert!((angle_between(&cam.z_axis(), &cam.z_axis())).abs() < 1e-6);
    }
}
