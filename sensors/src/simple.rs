//! The simple synthetic source: a ray-cast textured room seen from an endless patrol loop.
//!
//! It exists so the whole pipeline (sensor → shared memory → agent → keyframes) can run and be
//! tested without a camera or a dataset. Everything is a pure function of [`SimpleConfig`] and
//! the frame index: two sources with the same config produce byte-identical frames, and
//! [`SimpleSource::render`] re-renders any frame on demand, so tests can recompute CRCs and
//! poses independently of the process that published them. Only the stamps use the wall clock,
//! and they are not part of the payload.
//!
//! The scene ([`scene`]) is exact and noise-free: depth is the true z-depth in millimetres,
//! 0 beyond [`scene::MAX_DEPTH_M`]. The trajectory ([`trajectory`]) is documented there.
//! Sensor noise, changing rooms and ground truth belong to the full synthetic world.

pub mod scene;
pub mod trajectory;

use std::time::{SystemTime, UNIX_EPOCH};

use ipc_types::FrameLayout;

use crate::source::{FrameMeta, FrameSource, Intrinsics, SourceError, WorldFromCamera, check_buffers};

pub use trajectory::{Phase, lap_len as trajectory_len};

pub use crate::source::{MAX_PIXELS, MAX_SIDE_PX, MIN_SIDE_PX};
/// Depth unit of this source: millimetres.
pub const DEPTH_M_PER_UNIT: f64 = 0.001;

/// Settings of a [`SimpleSource`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimpleConfig {
    /// Image width, pixels.
    pub width_px: u32,
    /// Image height, pixels.
    pub height_px: u32,
    /// Frames to produce before the end of the source; 0 = endless.
    pub frames: u64,
    /// Seed of the procedural textures.
    pub seed: u64,
    /// Nominal frame rate, used for stamps only (pacing is the driver's job).
    pub fps: f64,
}

impl Default for SimpleConfig {
    fn default() -> Self {
        Self { width_px: 640, height_px: 480, frames: 0, seed: 1, fps: 30.0 }
    }
}

impl SimpleConfig {
    /// The camera model ([`crate::source::kinect_like_intrinsics`]).
    pub fn intrinsics(&self) -> Intrinsics {
        crate::source::kinect_like_intrinsics(self.width_px, self.height_px)
    }

    /// The payload layout of this resolution.
    pub fn layout(&self) -> FrameLayout {
        FrameLayout { width_px: self.width_px, height_px: self.height_px }
    }

    fn validate(&self) -> Result<(), SourceError> {
        crate::source::check_size_and_rate(self.width_px, self.height_px, self.fps)?;
        Ok(())
    }
}

/// The simple synthetic source. See the module documentation.
pub struct SimpleSource {
    cfg: SimpleConfig,
    intrinsics: Intrinsics,
    scene: scene::Scene,
    /// Per-pixel ray in the camera frame as `(x/z, y/z)`, computed once.
    rays: Vec<[f32; 2]>,
    next_index: u64,
    start_ns: u64,
}

impl std::fmt::Debug for SimpleSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimpleSource")
            .field("cfg", &self.cfg)
            .field("next_index", &self.next_index)
            .field("start_ns", &self.start_ns)
            .finish_non_exhaustive()
    }
}

impl SimpleSource {
    /// Validates the config, generates the textures and precomputes the pixel rays.
    pub fn new(cfg: SimpleConfig) -> Result<Self, SourceError> {
        cfg.validate()?;
        let intrinsics = cfg.intrinsics();
        let mut rays = Vec::with_capacity(cfg.width_px as usize * cfg.height_px as usize);
        for v in 0..cfg.height_px {
            let y = ((f64::from(v) - intrinsics.cy_px) / intrinsics.fy_px) as f32;
            for u in 0..cfg.width_px {
                rays.push([((f64::from(u) - intrinsics.cx_px) / intrinsics.fx_px) as f32, y]);
            }
        }
        // A clock before 1970 only shifts the stamps; frames stay valid.
        let start_ns = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX));
        Ok(Self { cfg, intrinsics, scene: scene::Scene::new(cfg.seed), rays, next_index: 0, start_ns })
    }

    /// The config this source was built with.
    pub fn config(&self) -> &SimpleConfig {
        &self.cfg
    }

    /// The camera model of every frame.
    pub fn intrinsics(&self) -> Intrinsics {
        self.intrinsics
    }

    /// `world_from_camera` of frame `i` (a pure function of the config and `i`).
    pub fn pose(&self, i: u64) -> WorldFromCamera {
        trajectory::pose(i)
    }

    /// Frames in one lap of the (periodic) trajectory.
    pub fn trajectory_len(&self) -> u64 {
        trajectory::lap_len()
    }

    /// Index of the frame the next [`FrameSource::next_into`] call produces.
    pub fn next_index(&self) -> u64 {
        self.next_index
    }

    /// The stamp of frame `i`: construction time plus `i` nominal frame periods.
    pub fn stamp_ns(&self, i: u64) -> u64 {
        self.start_ns.saturating_add((i as f64 * (1e9 / self.cfg.fps)).round() as u64)
    }

    /// Renders frame `i` into the given buffers, independent of the source's position.
    pub fn render(&self, i: u64, color: &mut [u8], depth: &mut [u8]) -> Result<FrameMeta, SourceError> {
        check_buffers(&self.cfg.layout(), color, depth)?;
        let world_from_camera = self.pose(i);
        self.scene.render(&world_from_camera, self.cfg.width_px as usize, &self.rays, color, depth);
        Ok(FrameMeta {
            stamp_ns: self.stamp_ns(i),
            intrinsics: self.intrinsics,
            depth_m_per_unit: DEPTH_M_PER_UNIT,
            world_from_camera,
        })
    }
}

impl FrameSource for SimpleSource {
    fn layout(&self) -> FrameLayout {
        self.cfg.layout()
    }

    fn next_into(&mut self, color: &mut [u8], depth: &mut [u8]) -> Result<Option<FrameMeta>, SourceError> {
        if self.cfg.frames != 0 && self.next_index >= self.cfg.frames {
            return Ok(None);
        }
        let meta = self.render(self.next_index, color, depth)?;
        self.next_index += 1;
        Ok(Some(meta))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small() -> SimpleConfig {
        SimpleConfig { width_px: 160, height_px: 120, frames: 0, seed: 7, fps: 30.0 }
    }

    fn frame(src: &mut SimpleSource) -> (Vec<u8>, Vec<u8>, FrameMeta) {
        let l = src.layout();
        let (mut c, mut d) = (vec![0u8; l.color_len()], vec![0u8; l.depth_len()]);
        let meta = src.next_into(&mut c, &mut d).unwrap().unwrap();
        (c, d, meta)
    }

    fn depth_at(depth: &[u8], width: u32, u: u32, v: u32) -> u16 {
        let i = 2 * (v as usize * width as usize + u as usize);
        u16::from_le_bytes([depth[i], depth[i + 1]])
    }

    #[test]
    fn rejects_bad_configs() {
        for cfg in [
            SimpleConfig { width_px: 0, ..small() },
            SimpleConfig { height_px: 0, ..small() },
            SimpleConfig { width_px: 100_000, ..small() },
            SimpleConfig { width_px: 4096, height_px: 4096, ..small() },
            SimpleConfig { fps: 0.0, ..small() },
            SimpleConfig { fps: f64::NAN, ..small() },
        ] {
            assert!(matches!(SimpleSource::new(cfg), Err(SourceError::InvalidConfig(_))), "{cfg:?}");
        }
    }

    #[test]
    fn default_intrinsics() {
        let i = SimpleConfig::default().intrinsics();
        assert_eq!(i, Intrinsics { fx_px: 525.0, fy_px: 525.0, cx_px: 319.5, cy_px: 239.5 });
        let half = SimpleConfig { width_px: 320, height_px: 240, ..SimpleConfig::default() };
        assert_eq!(half.intrinsics().fx_px, 262.5);
    }

    #[test]
    fn deterministic_across_sources() {
        let mut a = SimpleSource::new(small()).unwrap();
        let mut b = SimpleSource::new(small()).unwrap();
        let mut crcs = Vec::new();
        for _ in 0..4 {
            let (ca, da, ma) = frame(&mut a);
            let (cb, db, mb) = frame(&mut b);
            assert!(ca == cb && da == db);
            assert_eq!(ma.world_from_camera, mb.world_from_camera);
            crcs.push(crc32fast::hash(&[ca, da].concat()));
        }
        // Frames differ from one another (the camera moves), and from another seed's.
        crcs.dedup();
        assert_eq!(crcs.len(), 4);
        let mut other = SimpleSource::new(SimpleConfig { seed: 8, ..small() }).unwrap();
        let (c8, _, _) = frame(&mut other);
        let mut a2 = SimpleSource::new(small()).unwrap();
        assert_ne!(frame(&mut a2).0, c8);
        // Random access agrees with sequential rendering.
        let l = a.layout();
        let (mut c, mut d) = (vec![0u8; l.color_len()], vec![0u8; l.depth_len()]);
        a.render(2, &mut c, &mut d).unwrap();
        let mut s = SimpleSource::new(small()).unwrap();
        frame(&mut s);
        frame(&mut s);
        let (c2, d2, _) = frame(&mut s);
        assert!(c == c2 && d == d2);
    }

    #[test]
    fn depth_matches_geometry() {
        let cfg = SimpleConfig { width_px: 640, height_px: 480, ..small() };
        let mut src = SimpleSource::new(cfg).unwrap();
        let (color, depth, meta) = frame(&mut src);
        let pose = meta.world_from_camera;
        // Frame 0 starts on the south leg at (2.0, 1.0), heading east towards the x = 6 wall.
        assert_eq!(pose.translation_m(), [2.0, 1.0, trajectory::CAMERA_HEIGHT_M]);
        let k = meta.intrinsics;
        let ray = |u: u32, v: u32| {
            let p =
                pose.to_world(&[(f64::from(u) - k.cx_px) / k.fx_px, (f64::from(v) - k.cy_px) / k.fy_px, 1.0]);
            let o = pose.translation_m();
            [p[0] - o[0], p[1] - o[1], p[2] - o[2]]
        };
        // Centre pixel: the east wall. With the ray's z-component 1, t is the z-depth.
        let d = ray(320, 240);
        let t_wall = (f64::from(scene::ROOM_X_M) - pose.translation_m()[0]) / d[0];
        let got = f64::from(depth_at(&depth, 640, 320, 240)) * DEPTH_M_PER_UNIT;
        assert!((got - t_wall).abs() <= 0.001, "centre: {got} vs {t_wall}");
        assert!((4.0..4.1).contains(&t_wall));
        // Bottom row: the floor.
        let d = ray(320, 479);
        let t_floor = -pose.translation_m()[2] / d[2];
        let got = f64::from(depth_at(&depth, 640, 320, 479)) * DEPTH_M_PER_UNIT;
        assert!((got - t_floor).abs() <= 0.001, "floor: {got} vs {t_floor}");
        // Every pixel sees something within range in this room, and the image is not flat.
        assert!((0..480).all(|v| (0..640).all(|u| depth_at(&depth, 640, u, v) > 0)));
        let distinct: std::collections::BTreeSet<&[u8]> = color.chunks_exact(3).collect();
        assert!(distinct.len() > 500, "{} colours", distinct.len());
    }

    #[test]
    fn table_is_seen_from_the_turn() {
        // At the end of the turn out the camera stands at (3, 4) looking south over the table.
        let mut src = SimpleSource::new(small()).unwrap();
        let i = (0..src.trajectory_len()).find(|&i| trajectory::phase(i) == Phase::TurnInPlace).unwrap() + 78;
        let l = src.layout();
        let (mut c, mut d) = (vec![0u8; l.color_len()], vec![0u8; l.depth_len()]);
        let meta = src.render(i, &mut c, &mut d).unwrap();
        let pose = meta.world_from_camera;
        assert!((pose.translation_m()[1] - 4.0).abs() < 1e-9);
        // A pixel below the centre looks down onto the table top (z = 0.75 m).
        let k = meta.intrinsics;
        let p = pose.to_world(&[(80.0 - k.cx_px) / k.fx_px, (90.0 - k.cy_px) / k.fy_px, 1.0]);
        let t_top = (0.75 - pose.translation_m()[2]) / (p[2] - pose.translation_m()[2]);
        let hit = [0, 1].map(|a| pose.translation_m()[a] + t_top * (p[a] - pose.translation_m()[a]));
        assert!((2.4..3.6).contains(&hit[0]) && (2.0..3.0).contains(&hit[1]), "{hit:?}");
        let got = f64::from(depth_at(&d, 160, 80, 90)) * DEPTH_M_PER_UNIT;
        assert!((got - t_top).abs() <= 0.001, "{got} vs {t_top}");
        src.next_into(&mut c, &mut d).unwrap();
        assert_eq!(src.next_index(), 1);
    }

    #[test]
    fn finite_source_ends() {
        let mut src =
            SimpleSource::new(SimpleConfig { frames: 2, width_px: 16, height_px: 16, ..small() }).unwrap();
        let (mut c, mut d) = (vec![0u8; 16 * 16 * 3], vec![0u8; 16 * 16 * 2]);
        assert!(src.next_into(&mut c, &mut d).unwrap().is_some());
        let m1 = src.next_into(&mut c, &mut d).unwrap().unwrap();
        assert!(src.next_into(&mut c, &mut d).unwrap().is_none());
        assert_eq!(m1.stamp_ns - src.stamp_ns(0), 33_333_333);
        assert!(matches!(
            src.render(0, &mut c[1..], &mut d),
            Err(SourceError::BufferSize { buffer: "color", .. })
        ));
    }
}
