//! The ground truth of a run as one serialisable record: every object (removed ones too) with
//! its class, box and relation to the baseline, the camera model, the lighting, and on request
//! the true camera pose of every frame of the lap.
//!
//! This is what the evaluation scores against (which clusters are real changes) and what a
//! person reads to see what a run contains. Per-pixel ids come with every frame through
//! [`crate::FrameTruth`]; they are not repeated here.

use std::io::Write;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::config::{Environment, PathKind, RunSpec};
use super::lighting::Lighting;
use super::{DEPTH_M_PER_UNIT, World, WorldError};
use crate::classes::{ChangeKind, ObjectTable};

/// Camera model, serialisable.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CameraModel {
    /// Image width, pixels.
    pub width_px: u32,
    /// Image height, pixels.
    pub height_px: u32,
    /// Focal length x, pixels.
    pub fx_px: f64,
    /// Focal length y, pixels.
    pub fy_px: f64,
    /// Principal point x, pixels.
    pub cx_px: f64,
    /// Principal point y, pixels.
    pub cy_px: f64,
    /// Metres per depth unit.
    pub depth_m_per_unit: f64,
}

/// How many objects of each relation to the baseline the run has.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ChangeCounts {
    /// Not in the baseline: the changes to find.
    pub added: usize,
    /// In the baseline, gone now.
    pub removed: usize,
    /// Moved by a few centimetres.
    pub moved_slightly: usize,
    /// Furniture shifted by 1–3 cm.
    pub shifted: usize,
    /// People.
    pub transient: usize,
    /// Unchanged.
    pub unchanged: usize,
}

impl ChangeCounts {
    /// Counts over a table.
    pub fn of(table: &ObjectTable) -> Self {
        let mut c = Self::default();
        for o in &table.objects {
            match o.change {
                ChangeKind::Added => c.added += 1,
                ChangeKind::Removed => c.removed += 1,
                ChangeKind::MovedSlightly => c.moved_slightly += 1,
                ChangeKind::Shifted => c.shifted += 1,
                ChangeKind::Transient => c.transient += 1,
                ChangeKind::Unchanged => c.unchanged += 1,
            }
        }
        c
    }
}

/// The true pose of one frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseRecord {
    /// Frame index in the run.
    pub frame: u64,
    /// `world_from_camera` translation, metres.
    pub translation_m: [f64; 3],
    /// `world_from_camera` rotation, unit quaternion `x, y, z, w`.
    pub quat_xyzw: [f64; 4],
}

/// The ground truth of one run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GroundTruth {
    /// Site.
    pub environment: Environment,
    /// Run of the site.
    pub run: RunSpec,
    /// Seed.
    pub seed: u64,
    /// Room size x, y, z, metres; world origin in the south-west floor corner, x east,
    /// y north, z up.
    pub room_m: [f64; 3],
    /// Camera model.
    pub camera: CameraModel,
    /// Camera carrier.
    pub path: PathKind,
    /// Frames in one patrol lap.
    pub lap_frames: u64,
    /// Nominal frame rate.
    pub fps: f64,
    /// Whether header poses carry simulated odometry error.
    pub pose_noise: bool,
    /// The run's lights.
    pub lighting: Lighting,
    /// Object counts by relation to the baseline.
    pub counts: ChangeCounts,
    /// Every object, removed ones included (they have no pixels). Boxes: centre in the world,
    /// extent along the object's own axes, yaw about world z.
    pub objects: ObjectTable,
    /// True camera pose per frame of the lap, when requested.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub poses: Option<Vec<PoseRecord>>,
}

impl World {
    /// The run's ground truth without poses.
    pub fn ground_truth(&self) -> GroundTruth {
        let cfg = self.config();
        let k = self.intrinsics();
        GroundTruth {
            environment: cfg.env,
            run: cfg.run,
            seed: cfg.seed,
            room_m: self.room_m(),
            camera: CameraModel {
                width_px: cfg.width_px,
                height_px: cfg.height_px,
                fx_px: k.fx_px,
                fy_px: k.fy_px,
                cx_px: k.cx_px,
                cy_px: k.cy_px,
                depth_m_per_unit: DEPTH_M_PER_UNIT,
            },
            path: cfg.path,
            lap_frames: self.lap_len(),
            fps: cfg.fps,
            pose_noise: cfg.pose_noise,
            lighting: self.lighting().clone(),
            counts: ChangeCounts::of(self.objects()),
            objects: self.objects().clone(),
            poses: None,
        }
    }

    /// The ground truth with the true pose of every frame the source produces.
    pub fn ground_truth_with_poses(&self) -> GroundTruth {
        let poses = (0..self.frames())
            .map(|frame| {
                let p = self.true_pose(frame);
                PoseRecord { frame, translation_m: p.translation_m(), quat_xyzw: p.quat_xyzw() }
            })
            .collect();
        GroundTruth { poses: Some(poses), ..self.ground_truth() }
    }

    /// Writes the ground truth as pretty JSON to `path` (with poses when `with_poses`).
    pub fn write_truth_json(&self, path: &Path, with_poses: bool) -> Result<(), WorldError> {
        let truth = if with_poses { self.ground_truth_with_poses() } else { self.ground_truth() };
        let io = |source| WorldError::Io { path: path.to_owned(), source };
        let file = std::fs::File::create(path).map_err(io)?;
        let mut w = std::io::BufWriter::new(file);
        serde_json::to_writer_pretty(&mut w, &truth)
            .map_err(|source| WorldError::Json { path: path.to_owned(), source })?;
        w.write_all(b"\n").map_err(io)?;
        w.flush().map_err(io)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::WorldConfig;

    #[test]
    fn truth_round_trips_through_json() {
        let cfg = WorldConfig {
            env: Environment::Home,
            run: RunSpec::Change(2),
            width_px: 32,
            height_px: 24,
            frames: 5,
            ..WorldConfig::default()
        };
        let w = World::new(&cfg).unwrap();
        let t = w.ground_truth_with_poses();
        assert_eq!(t.poses.as_ref().map(Vec::len), Some(5));
        assert!(t.counts.added >= 3 && t.counts.removed >= 1);
        let dir = std::env::temp_dir().join(format!("vigil-truth-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("truth.json");
        w.write_truth_json(&path, true).unwrap();
        let back: GroundTruth = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
        // serde_json's default float parser may differ in the last bit: compare the rest exactly.
        assert_eq!(
            (back.environment, back.run, back.seed, back.counts),
            (t.environment, t.run, t.seed, t.counts)
        );
        assert_eq!(back.objects.objects.len(), t.objects.objects.len());
        for (a, b) in back.objects.objects.iter().zip(&t.objects.objects) {
            assert_eq!(
                (a.id, &a.name, a.class, a.depicts, a.change),
                (b.id, &b.name, b.class, b.depicts, b.change)
            );
            assert!((0..3).all(|k| (a.centre_world_m[k] - b.centre_world_m[k]).abs() < 1e-12));
        }
        let (pa, pb) = (back.poses.unwrap(), t.poses.clone().unwrap());
        assert!(pa.iter().zip(&pb).all(|(a, b)| a.frame == b.frame
            && (0..3).all(|k| (a.translation_m[k] - b.translation_m[k]).abs() < 1e-12)));
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.contains("\"run\": \"change2\"") && text.contains("\"environment\": \"home\""));
        assert!(w.write_truth_json(&dir.join("missing/truth.json"), false).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
