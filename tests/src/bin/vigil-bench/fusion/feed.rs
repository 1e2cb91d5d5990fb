//! What the `fusion` benchmark feeds the agent's fusion stage, keyframe by keyframe: the
//! rendered keyframe and the simulated detector's masks ([`Feed::simulate`], before the timed
//! update) and, after it, the raw back-projected cloud appended for the Open3D side
//! ([`Feed::append_raw`]). Everything runs on the fusion thread, in that order, so between two
//! updates the caches see several MB of other traffic — as in the field, where the agent
//! ingests (copies and checks) several frames between two keyframes. (A simulator thread on
//! the other core was tried: on this 2-CPU machine it slowed the timed updates down.)

use std::time::Instant;

use agent::fusion::{BackprojectConfig, KeyframeGeometry, backproject};
use agent::images::{self, DepthImage};
use anyhow::Result;
use ipc_types::geometry::{PinholeCamera, WorldFromCamera};

use super::masks::Detector;
use super::reference::RawWriters;
use super::scene::{HEIGHT_PX, INTRINSICS, QUERIES, Render, Scene, WIDTH_PX, hash3};

/// One simulated keyframe.
pub struct Frame {
    /// The keyframe's geometry (its depth included).
    pub geometry: KeyframeGeometry,
    /// The masks, query order, each `WIDTH_PX × HEIGHT_PX`.
    pub masks: Vec<u8>,
    /// Mask pixels above the threshold, per query.
    pub coverage_px: Vec<u64>,
}

/// The simulation and the raw cloud files.
pub struct Feed<'a> {
    scene: &'a Scene,
    backproject: BackprojectConfig,
    raw: RawWriters,
    seed: u64,
    render: Render,
    detector: Detector,
    scratch: Vec<([f64; 3], f32)>,
    /// Rendering and detection so far, seconds.
    pub world_s: f64,
}

impl<'a> Feed<'a> {
    /// A feed over `scene`, back-projecting with the fusion configuration's limits.
    pub fn new(scene: &'a Scene, backproject: BackprojectConfig, raw: RawWriters, seed: u64) -> Self {
        Self {
            scene,
            backproject,
            raw,
            seed,
            render: Render::default(),
            detector: Detector::default(),
            scratch: Vec::new(),
            world_s: 0.0,
        }
    }

    /// Renders keyframe `k` at `pose` and detects in it.
    pub fn simulate(&mut self, k: usize, pose: &WorldFromCamera) -> Frame {
        let t = Instant::now();
        self.scene.render(pose, hash3(self.seed, k as u64, 0xF4), &mut self.render);
        let mut masks = Vec::new();
        self.detector.detect(self.scene, &self.render, k as u32, QUERIES.len(), &mut masks);
        self.world_s += t.elapsed().as_secs_f64();
        let n_px = (WIDTH_PX * HEIGHT_PX) as usize;
        let threshold = (self.backproject.likelihood_threshold.clamp(0.0, 1.0) * 255.0).floor() as u8;
        let coverage_px =
            masks.chunks(n_px).map(|m| m.iter().filter(|&&b| b > threshold).count() as u64).collect();
        let geometry = KeyframeGeometry {
            keyframe_index: k as u32,
            camera: PinholeCamera { intrinsics: INTRINSICS, width_px: WIDTH_PX, height_px: HEIGHT_PX },
            world_from_camera: *pose,
            depth_m_per_unit: 0.001,
            depth: DepthImage::from_raw(WIDTH_PX, HEIGHT_PX, std::mem::take(&mut self.render.depth_mm))
                .unwrap_or_else(images::empty),
            color: images::empty(),
            encoded: Default::default(),
        };
        Frame { geometry, masks, coverage_px }
    }

    /// Back-projects the masks again (timed: back-projection's share of an update) and, when
    /// `write`, appends the points to the raw files. Returns the nanoseconds and the points
    /// appended per query.
    pub fn append_raw(
        &mut self,
        geometry: &KeyframeGeometry,
        masks: &[u8],
        write: bool,
    ) -> Result<(u64, Vec<u64>)> {
        let n_px = (WIDTH_PX * HEIGHT_PX) as usize;
        let mut ns = 0;
        let mut appended = vec![0; QUERIES.len()];
        for (q, mask) in masks.chunks(n_px).enumerate().take(QUERIES.len()) {
            self.scratch.clear();
            let t = Instant::now();
            backproject(geometry, mask, WIDTH_PX, HEIGHT_PX, &self.backproject, &mut self.scratch);
            ns += t.elapsed().as_nanos() as u64;
            if write {
                self.raw.append(q, &self.scratch)?;
                appended[q] = self.scratch.len() as u64;
            }
        }
        Ok((ns, appended))
    }

    /// Closes the raw files; their manifest entries.
    pub fn finish(self) -> Result<Vec<super::reference::RawFile>> {
        let entries = self.raw.entries.clone();
        self.raw.finish()?;
        Ok(entries)
    }
}
