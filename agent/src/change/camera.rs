//! The change filter's cameras: an archived keyframe's model at its pose (geometry's
//! [`PosedCamera`]), and the one place where a patrol's archived pose enters its baseline's frame.

use ipc_types::geometry::{PosedCamera, WorldFromCamera};

use crate::archive::KeyframeRecord;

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
}
