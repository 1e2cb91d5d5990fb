//! [`WorldSource`]: the synthetic world as a [`FrameSource`] for `vigil-sensor`, with the
//! per-pixel ids and the true pose of every frame available through [`FrameSource::truth`].
//!
//! Frames are rendered straight into the caller's (shared-memory) buffers; the ids go into a
//! buffer the source owns, so the driver can publish them on the simulation side channel
//! right after the frame. Stamps are the wall clock at construction plus nominal frame
//! periods, so they are not part of what tests compare.

use std::time::{SystemTime, UNIX_EPOCH};

use ipc_types::FrameLayout;

use super::{World, WorldConfig};
use crate::source::{FrameMeta, FrameSource, FrameTruth, SourceError, WorldFromCamera};

/// The synthetic world as a frame source. See the module documentation.
#[derive(Debug)]
pub struct WorldSource {
    world: World,
    next_index: u64,
    start_ns: u64,
    ids: Vec<u16>,
    /// True pose of the frame last returned (`None` before the first).
    last_true_pose: Option<WorldFromCamera>,
}

impl WorldSource {
    /// Builds the world of `cfg`.
    pub fn new(cfg: WorldConfig) -> Result<Self, SourceError> {
        let world = World::new(&cfg)?;
        // A clock before 1970 only shifts the stamps; frames stay valid.
        let start_ns = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX));
        Ok(Self { ids: vec![0; cfg.pixels()], world, next_index: 0, start_ns, last_true_pose: None })
    }

    /// The world being rendered (objects, ground truth, direct rendering of any frame).
    pub fn world(&self) -> &World {
        &self.world
    }

    /// Mutable access, e.g. to set the render threads.
    pub fn world_mut(&mut self) -> &mut World {
        &mut self.world
    }

    /// The true `world_from_camera` of frame `i`.
    pub fn true_pose(&self, i: u64) -> WorldFromCamera {
        self.world.true_pose(i)
    }

    /// Index of the frame the next [`FrameSource::next_into`] produces.
    pub fn next_index(&self) -> u64 {
        self.next_index
    }

    /// The stamp of frame `i`: construction time plus `i` nominal frame periods.
    pub fn stamp_ns(&self, i: u64) -> u64 {
        self.start_ns.saturating_add((i as f64 * (1e9 / self.world.config().fps)).round() as u64)
    }
}

impl FrameSource for WorldSource {
    fn layout(&self) -> FrameLayout {
        self.world.layout()
    }

    fn next_into(&mut self, color: &mut [u8], depth: &mut [u8]) -> Result<Option<FrameMeta>, SourceError> {
        let i = self.next_index;
        if i >= self.world.frames() {
            return Ok(None);
        }
        let mut meta = self.world.render(i, color, depth, &mut self.ids)?;
        meta.stamp_ns = self.stamp_ns(i);
        self.last_true_pose = Some(self.world.true_pose(i));
        self.next_index += 1;
        Ok(Some(meta))
    }

    fn truth(&self) -> Option<FrameTruth<'_>> {
        Some(FrameTruth { object_ids: &self.ids, world_from_camera: self.last_true_pose? })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::{Environment, RunSpec};

    fn small(env: Environment) -> WorldConfig {
        WorldConfig { env, width_px: 40, height_px: 30, frames: 3, ..WorldConfig::default() }
    }

    #[test]
    fn source_produces_frames_and_truth_then_ends() {
        let mut src =
            WorldSource::new(WorldConfig { run: RunSpec::Change(1), ..small(Environment::Office) }).unwrap();
        assert!(src.truth().is_none());
        let l = src.layout();
        let (mut c, mut d) = (vec![0u8; l.color_len()], vec![0u8; l.depth_len()]);
        for i in 0..3 {
            let meta = src.next_into(&mut c, &mut d).unwrap().unwrap();
            let truth = src.truth().unwrap();
            assert_eq!(truth.object_ids.len(), 40 * 30);
            assert_eq!(truth.world_from_camera, src.true_pose(i));
            // WorldFromCamera noise off: the header carries the true pose.
            assert_eq!(meta.world_from_camera, truth.world_from_camera);
            assert_eq!(meta.depth_m_per_unit, 0.001);
            assert_eq!(meta.stamp_ns, src.stamp_ns(i));
            assert!(truth.object_ids.iter().all(|&id| src.world().objects().get(id).is_some()));
        }
        assert!(src.next_into(&mut c, &mut d).unwrap().is_none());
        assert!(matches!(src.next_into(&mut c[1..], &mut d), Ok(None)));
        let mut other = WorldSource::new(small(Environment::Home)).unwrap();
        assert!(matches!(
            other.next_into(&mut c[1..], &mut d),
            Err(SourceError::BufferSize { buffer: "color", .. })
        ));
        assert!(WorldSource::new(WorldConfig { width_px: 1, ..small(Environment::Home) }).is_err());
    }

    #[test]
    fn zero_frames_means_one_lap() {
        let src = WorldSource::new(WorldConfig { frames: 0, ..small(Environment::Presentation) }).unwrap();
        assert_eq!(src.world().frames(), src.world().lap_len());
        assert!(src.world().lap_len() > 300);
    }
}
