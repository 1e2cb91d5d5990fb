//! Keyframe selection (paper §3.1): a frame is redundant when some kept keyframe is within
//! `min_translation_m` **and** `min_rotation_rad` of it; only keyframes go on to detection.
//!
//! Kept camera centres are indexed in a kiddo k-d tree, so a decision costs a radius query
//! instead of a scan over all keyframes. kiddo v5 leaf buckets cannot hold more than their
//! size of *identical* points (a camera turning in place keeps many keyframes at one
//! position), so the tree stores each distinct position once and a side table lists the
//! orientations kept there.
//!
//! Bound: at most `max_per_run` keyframes per run. At the bound a frame that would have been a
//! keyframe is refused (counted in `refused_at_bound`, reported in status); kept keyframes are
//! never dropped, since later stages refer to them.
//!
//! A selected keyframe is copied out of its shared-memory sample exactly once, into a
//! [`SharedKeyframe`]: fusion's join, the view store, the archive, the recorder and
//! registration all hold the same pixels (about 1.5 MB at 640×480), never a copy of them.
//! The stages that store a keyframe (the archive, the run log) share its encodings too: colour
//! is JPEG-encoded and depth PNG-encoded once, by whichever of them comes first
//! ([`EncodedImages`]).

use std::collections::HashMap;

use kiddo::SquaredEuclidean;
use serde::Deserialize;

use std::sync::{Arc, Mutex, PoisonError};

use ipc_types::geometry::{PinholeCamera, UnitQuaternion, WorldFromCamera, quaternion_angle};

use crate::codec::{CodecError, encode_jpeg, encode_png16};
use crate::images::{self, ColorImage, DepthImage};
use crate::ingest::ValidFrame;

/// Keyframe selection (paper §3.1: 5 cm and 0.05 rad).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct KeyframeConfig {
    /// A frame is redundant when a kept keyframe is within this distance…
    pub min_translation_m: f64,
    /// …and within this rotation angle.
    pub min_rotation_rad: f64,
    /// Most keyframes indexed per run; beyond it new keyframes are refused and counted.
    pub max_per_run: usize,
}

impl Default for KeyframeConfig {
    fn default() -> Self {
        Self { min_translation_m: 0.05, min_rotation_rad: 0.05, max_per_run: 100_000 }
    }
}

impl KeyframeConfig {
    /// Checks value ranges that serde cannot; the message names the key.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.min_translation_m >= 0.0 && self.min_translation_m.is_finite()) {
            return Err(String::from("keyframes.min_translation_m must be >= 0"));
        }
        if !(self.min_rotation_rad >= 0.0 && self.min_rotation_rad <= std::f64::consts::PI) {
            return Err(String::from("keyframes.min_rotation_rad must be in [0, pi]"));
        }
        if self.max_per_run == 0 {
            return Err(String::from("keyframes.max_per_run must be > 0"));
        }
        Ok(())
    }
}

/// Outcome of offering a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decision {
    /// Kept, with its index in the run.
    Keyframe(u64),
    /// A kept keyframe is close in position and orientation.
    Redundant,
    /// Would be a keyframe, but the run's keyframe bound is reached.
    RefusedAtBound,
}

struct Site {
    /// Orientations kept at this exact position.
    quats: Vec<UnitQuaternion<f64>>,
}

/// Incremental keyframe selector for one run.
pub struct KeyframeSelector {
    cfg: KeyframeConfig,
    tree: kiddo::KdTree<f64, 3>,
    sites: Vec<Site>,
    site_of_position: HashMap<[u64; 3], usize>,
    kept: u64,
    /// Frames offered.
    pub offered: u64,
    /// Frames refused because the bound was reached.
    pub refused_at_bound: u64,
}

impl KeyframeSelector {
    /// An empty selector.
    pub fn new(cfg: KeyframeConfig) -> Self {
        Self {
            cfg,
            tree: kiddo::KdTree::new(),
            sites: Vec::new(),
            site_of_position: HashMap::new(),
            kept: 0,
            offered: 0,
            refused_at_bound: 0,
        }
    }

    /// Keyframes kept so far.
    pub fn len(&self) -> u64 {
        self.kept
    }

    /// True before the first keyframe.
    pub fn is_empty(&self) -> bool {
        self.kept == 0
    }

    /// Status: the keyframe index's fill, keyframes refused at its bound as its drops.
    pub fn fill(&self) -> ipc_types::QueueFill {
        ipc_types::QueueFill::new("keyframe_index", self.len(), self.capacity() as u64, self.refused_at_bound)
    }

    /// The configured bound.
    pub fn capacity(&self) -> usize {
        self.cfg.max_per_run
    }

    fn is_redundant(&self, pose: &WorldFromCamera) -> bool {
        let r = self.cfg.min_translation_m;
        let r2 = r * r;
        // kiddo's `within` is inclusive on the squared radius; the rule is "within 5 cm", also
        // inclusive, so the two agree.
        let rotation = pose.0.rotation;
        self.tree.within_unsorted::<SquaredEuclidean>(&pose.translation_m(), r2).iter().any(|nn| {
            self.sites[nn.item as usize]
                .quats
                .iter()
                .any(|q| quaternion_angle(q, &rotation) <= self.cfg.min_rotation_rad)
        })
    }

    /// Offers one frame's pose; keeps it if it is not redundant.
    pub fn offer(&mut self, pose: &WorldFromCamera) -> Decision {
        self.offered += 1;
        if self.is_redundant(pose) {
            return Decision::Redundant;
        }
        if self.kept as usize >= self.cfg.max_per_run {
            self.refused_at_bound += 1;
            return Decision::RefusedAtBound;
        }
        let key = pose.translation_m().map(f64::to_bits);
        match self.site_of_position.get(&key) {
            Some(&i) => self.sites[i].quats.push(pose.0.rotation),
            None => {
                let i = self.sites.len();
                self.sites.push(Site { quats: vec![pose.0.rotation] });
                self.site_of_position.insert(key, i);
                self.tree.add(&pose.translation_m(), i as u64);
            }
        }
        let index = self.kept;
        self.kept += 1;
        Decision::Keyframe(index)
    }
}

/// A selected keyframe: camera, pose and pixels. Its depth and colour are owned (the frame's
/// shared-memory sample is released long before the detections arrive) and, once built, only
/// shared as a [`SharedKeyframe`].
#[derive(Debug, Clone)]
pub struct KeyframeGeometry {
    /// Index of the keyframe in its run.
    pub keyframe_index: u32,
    /// Camera model and image size.
    pub camera: PinholeCamera,
    /// `world_from_camera` as the frame carried it (an unregistered run's own frame).
    pub world_from_camera: WorldFromCamera,
    /// Metres per depth unit.
    pub depth_m_per_unit: f64,
    /// Depth units (0 = none), the camera's size; empty (0×0) when the frame's region was not
    /// there (validation prevents it).
    pub depth: DepthImage,
    /// RGB8 colour, the camera's size, or empty (0×0) when not kept. The change filter composes
    /// its evidence from it and the run archive stores it as JPEG.
    pub color: ColorImage,
    /// The colour's JPEG and the depth's PNG, encoded on first use and shared.
    pub encoded: EncodedImages,
}

/// A keyframe's images encoded once for every stage that stores them: the run archive and the
/// run log ask for the same JPEG (at one quality) and the same 16-bit PNG, and the second one
/// gets the first one's bytes. A caller that asks for another JPEG quality gets its own
/// encoding (not kept). The bytes live as long as the keyframe is queued somewhere.
///
/// A clone starts empty: a clone may have its pixels changed afterwards.
#[derive(Debug, Default)]
pub struct EncodedImages {
    jpeg: Mutex<Option<(u8, Arc<[u8]>)>>,
    png16: Mutex<Option<Arc<[u8]>>>,
}

impl Clone for EncodedImages {
    fn clone(&self) -> Self {
        Self::default()
    }
}

impl EncodedImages {
    /// `color` as JPEG at `quality`: encoded by the first caller (the next one waits for it).
    pub fn jpeg(&self, color: &ColorImage, quality: u8) -> Result<Arc<[u8]>, CodecError> {
        let mut slot = self.jpeg.lock().unwrap_or_else(PoisonError::into_inner);
        match &*slot {
            Some((q, bytes)) if *q == quality => Ok(Arc::clone(bytes)),
            Some(_) => Ok(encode_jpeg(color, quality)?.into()),
            None => {
                let bytes: Arc<[u8]> = encode_jpeg(color, quality)?.into();
                *slot = Some((quality, Arc::clone(&bytes)));
                Ok(bytes)
            }
        }
    }

    /// `depth` as a 16-bit grayscale PNG: encoded by the first caller.
    pub fn png16(&self, depth: &DepthImage) -> Result<Arc<[u8]>, CodecError> {
        let mut slot = self.png16.lock().unwrap_or_else(PoisonError::into_inner);
        if let Some(bytes) = &*slot {
            return Ok(Arc::clone(bytes));
        }
        let bytes: Arc<[u8]> = encode_png16(depth)?.into();
        *slot = Some(Arc::clone(&bytes));
        Ok(bytes)
    }
}

/// The one copy of a keyframe that every stage shares.
pub type SharedKeyframe = Arc<KeyframeGeometry>;

impl KeyframeGeometry {
    /// A test fixture: a 160×120 camera at the origin (identity pose) whose every pixel sees
    /// `depth_mm` millimetres, without colour.
    #[cfg(test)]
    pub fn flat_wall(keyframe_index: u32, depth_mm: u16) -> Self {
        Self {
            keyframe_index,
            camera: PinholeCamera {
                intrinsics: ipc_types::geometry::Intrinsics {
                    fx_px: 131.25,
                    fy_px: 131.25,
                    cx_px: 79.5,
                    cy_px: 59.5,
                },
                width_px: 160,
                height_px: 120,
            },
            world_from_camera: WorldFromCamera::identity(),
            depth_m_per_unit: 0.001,
            depth: DepthImage::from_pixel(160, 120, image::Luma([depth_mm])),
            color: images::empty(),
            encoded: EncodedImages::default(),
        }
    }

    /// Copies a validated frame's images out of its (shared-memory) payload: the one copy a
    /// keyframe gets. A region outside the payload or of the wrong size (validation prevents
    /// both) yields an empty image, never a panic.
    pub fn from_frame(frame: &ValidFrame, payload: &[u8], keyframe_index: u64) -> Self {
        let (w, h) = (frame.camera.width_px, frame.camera.height_px);
        let depth = payload
            .get(frame.depth.clone())
            .and_then(|b| images::depth_from_le_bytes(b, w, h))
            .unwrap_or_else(images::empty);
        let color = payload
            .get(frame.color.clone())
            .and_then(|b| ColorImage::from_raw(w, h, b.to_vec()))
            .unwrap_or_else(images::empty);
        Self {
            keyframe_index: u32::try_from(keyframe_index).unwrap_or(u32::MAX),
            camera: frame.camera,
            world_from_camera: frame.world_from_camera,
            depth_m_per_unit: frame.depth_m_per_unit,
            depth,
            color,
            encoded: EncodedImages::default(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::geometry::Intrinsics;
    use proptest::prelude::*;

    #[test]
    fn each_image_is_encoded_once_and_shared() {
        let mut g = KeyframeGeometry::flat_wall(0, 1234);
        g.color = ColorImage::from_fn(160, 120, |x, y| image::Rgb([x as u8, y as u8, 7]));
        let a = g.encoded.jpeg(&g.color, 90).unwrap();
        let b = g.encoded.jpeg(&g.color, 90).unwrap();
        assert!(Arc::ptr_eq(&a, &b), "the second caller gets the first one's bytes");
        // Another quality: its own encoding, and the shared one stays.
        let c = g.encoded.jpeg(&g.color, 50).unwrap();
        assert!(c.len() < a.len());
        assert!(Arc::ptr_eq(&a, &g.encoded.jpeg(&g.color, 90).unwrap()));
        let p = g.encoded.png16(&g.depth).unwrap();
        assert!(Arc::ptr_eq(&p, &g.encoded.png16(&g.depth).unwrap()));
        assert_eq!(crate::codec::decode_png16(&p).unwrap(), g.depth, "lossless");
        // A clone may get other pixels: it starts without encodings.
        let mut copy = g.clone();
        copy.depth = DepthImage::from_pixel(160, 120, image::Luma([99]));
        assert_eq!(
            crate::codec::decode_png16(&copy.encoded.png16(&copy.depth).unwrap()).unwrap(),
            copy.depth
        );
    }

    fn yaw(t: f64) -> [f64; 4] {
        [0.0, 0.0, (t / 2.0).sin(), (t / 2.0).cos()]
    }

    fn naive(poses: &[WorldFromCamera], cfg: &KeyframeConfig) -> Vec<usize> {
        let mut kept: Vec<usize> = Vec::new();
        for (i, p) in poses.iter().enumerate() {
            let redundant = kept.iter().any(|&k| {
                poses[k].distance2_to(p) <= cfg.min_translation_m.powi(2)
                    && poses[k].angle_to(p) <= cfg.min_rotation_rad
            });
            if !redundant {
                kept.push(i);
            }
        }
        kept
    }

    /// The one copy out of the sample: little-endian depth, colour as is, the frame's camera.
    #[test]
    fn from_frame_copies_the_images_of_the_payload() {
        let (w, h) = (4u32, 2u32);
        let color: Vec<u8> = (0..w * h * 3).map(|i| i as u8).collect();
        let depth: Vec<u16> = (0..w * h).map(|i| 1000 + 257 * i as u16).collect();
        let mut payload = color.clone();
        payload.extend(depth.iter().flat_map(|d| d.to_le_bytes()));
        let frame = ValidFrame {
            stream_id: 3,
            frame_id: 9,
            stamp_ns: 5,
            camera: PinholeCamera {
                intrinsics: Intrinsics { fx_px: 2.0, fy_px: 2.0, cx_px: 1.5, cy_px: 0.5 },
                width_px: w,
                height_px: h,
            },
            color: 0..color.len(),
            depth: color.len()..payload.len(),
            depth_m_per_unit: 0.001,
            world_from_camera: WorldFromCamera::from_parts([1.0, 2.0, 3.0], [0.0, 0.0, 0.0, 1.0]),
            payload_crc32: 0,
        };
        let k = KeyframeGeometry::from_frame(&frame, &payload, 7);
        assert_eq!((k.keyframe_index, k.camera.width_px, k.camera.height_px), (7, w, h));
        assert_eq!(k.depth.as_raw(), &depth);
        assert_eq!(k.color.as_raw(), &color);
        assert_eq!((k.depth.dimensions(), k.color.dimensions()), ((w, h), (w, h)));
        assert_eq!(k.world_from_camera.translation_m(), [1.0, 2.0, 3.0]);
        // A region past the payload (validation prevents it) gives an empty image, no panic.
        let short = KeyframeGeometry::from_frame(&frame, &payload[..10], u64::MAX);
        assert!(short.depth.is_empty());
        assert_eq!(short.keyframe_index, u32::MAX);
    }

    #[test]
    fn turning_in_place_keeps_many_keyframes_at_one_position() {
        // More identical positions than a kiddo bucket (32) holds; 100 × 0.06 rad stays below 2π.
        let mut s = KeyframeSelector::new(KeyframeConfig::default());
        let n = (0..100).filter(|i| {
            let p = WorldFromCamera::from_parts([1.0, 2.0, 1.2], yaw(*i as f64 * 0.06));
            matches!(s.offer(&p), Decision::Keyframe(_))
        });
        assert_eq!(n.count(), 100);
    }

    #[test]
    fn bound_refuses_and_counts() {
        let cfg = KeyframeConfig { max_per_run: 3, ..KeyframeConfig::default() };
        let mut s = KeyframeSelector::new(cfg);
        for i in 0..5 {
            s.offer(&WorldFromCamera::from_parts([i as f64, 0.0, 0.0], yaw(0.0)));
        }
        assert_eq!(s.len(), 3);
        assert_eq!(s.refused_at_bound, 2);
    }

    proptest! {
        #[test]
        fn agrees_with_naive_scan(steps in proptest::collection::vec((-0.04f64..0.04, -0.04f64..0.04, -0.05f64..0.05), 1..300)) {
            let cfg = KeyframeConfig::default();
            let mut poses = Vec::new();
            let (mut x, mut y, mut th) = (0.0, 0.0, 0.0);
            for (dx, dy, dth) in steps {
                x += dx; y += dy; th += dth;
                poses.push(WorldFromCamera::from_parts([x, y, 1.2], yaw(th)));
            }
            let mut s = KeyframeSelector::new(cfg.clone());
            let ours: Vec<usize> = poses.iter().enumerate()
                .filter_map(|(i, p)| matches!(s.offer(p), Decision::Keyframe(_)).then_some(i)).collect();
            prop_assert_eq!(ours, naive(&poses, &cfg));
        }
    }
}
