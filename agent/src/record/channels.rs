//! Items → MCAP messages: the topics of a run log, their schemas (Foxglove's well-known
//! protobuf schemas where one exists, JSON + jsonschema otherwise) and the encoding.
//!
//! | topic | schema | from |
//! |---|---|---|
//! | `/vigil/keyframe/color` | `foxglove.CompressedImage` (JPEG) | keyframe |
//! | `/vigil/keyframe/depth` | `foxglove.CompressedImage` (16-bit grayscale PNG: lossless depth units, scale in `/vigil/keyframe`; decimated by `depth_decimation`) | keyframe |
//! | `/vigil/keyframe/calibration` | `foxglove.CameraCalibration` | keyframe |
//! | `/vigil/keyframe` | JSON `vigil.Keyframe` (ids, intrinsics, depth scale, pose) | keyframe |
//! | `/tf` | `foxglove.FrameTransform` world → camera (odom → camera and world → odom for an unregistered run) | keyframe, camera pose, alignment |
//! | `/vigil/detections` | JSON `vigil.Detection` (header, queries, outcome, summary) | detection |
//! | `/vigil/detections/masks` | `foxglove.RawImage` (`mono8`, masks stacked vertically; likelihoods at or below the detection's `mask_floor` as 0) | detection |
//! | `/vigil/map_points/<query>` | `foxglove.PointCloud` (x, y, z, cluster) | map points |
//! | `/vigil/clusters` | `foxglove.SceneUpdate` (cubes + labels coloured by state) | clusters |
//! | `/vigil/verdicts` | JSON `vigil.Verdict` | verdict |
//! | `/vigil/vlm` | JSON `vigil.VlmExchange` | VLM exchange |
//! | `/vigil/evidence` | `foxglove.CompressedImage` (JPEG) | evidence image |
//! | `/vigil/status` | JSON `vigil.AgentStatus` | status |
//! | `/vigil/log` | `foxglove.Log` | log line |
//!
//! A keyframe's messages and a detection's two messages share their MCAP `sequence` (the
//! keyframe's frame id; a detection counter), so a reader can pair them.

use foxglove::messages as fg;
use ipc_types::{ChangeState, ClusterStatus};
use prost::Message as _;

use super::item::{
    DetectionOutcome, DetectionRecord, EvidenceImage, KeyframeRecord, LogLevel, LogRecord, MapPointsRecord,
    PoseRecord, RecordItem,
};

mod messages;
mod schemas;

use messages::{DetectionMessage, IntrinsicsMessage, KeyframeMessage, OutcomeMessage, PoseMessage};

pub use schemas::{JsonSchema, SchemaKind};

/// Topic names (the replay in `sensors` reads the keyframe and detection topics by name).
pub mod topics {
    /// Keyframe colour, JPEG.
    pub const KEYFRAME_COLOR: &str = "/vigil/keyframe/color";
    /// Keyframe depth, 16-bit grayscale PNG.
    pub const KEYFRAME_DEPTH: &str = "/vigil/keyframe/depth";
    /// Keyframe camera model.
    pub const KEYFRAME_CALIBRATION: &str = "/vigil/keyframe/calibration";
    /// Keyframe identity and exact geometry, JSON.
    pub const KEYFRAME: &str = "/vigil/keyframe";
    /// Camera poses.
    pub const TF: &str = "/tf";
    /// Detection headers and outcomes, JSON.
    pub const DETECTIONS: &str = "/vigil/detections";
    /// Detection masks, mono8.
    pub const DETECTION_MASKS: &str = "/vigil/detections/masks";
    /// Prefix of the per-query map point clouds.
    pub const MAP_POINTS_PREFIX: &str = "/vigil/map_points/";
    /// Object hypotheses as 3D boxes.
    pub const CLUSTERS: &str = "/vigil/clusters";
    /// Change verdicts, JSON.
    pub const VERDICTS: &str = "/vigil/verdicts";
    /// VLM requests and answers, JSON.
    pub const VLM: &str = "/vigil/vlm";
    /// Composed evidence images, JPEG.
    pub const EVIDENCE: &str = "/vigil/evidence";
    /// Agent status snapshots, JSON.
    pub const STATUS: &str = "/vigil/status";
    /// Log lines.
    pub const LOG: &str = "/vigil/log";
}

/// One encoded message, ready for the writer.
#[derive(Debug, Clone, PartialEq)]
pub struct Encoded {
    /// Topic.
    pub topic: String,
    /// Schema of the topic.
    pub schema: SchemaKind,
    /// MCAP sequence number.
    pub sequence: u32,
    /// Message bytes.
    pub data: Vec<u8>,
    /// Whether this is an image or point-cloud message (stopped first at the disk budget).
    pub bulky: bool,
}

/// Why an item could not be encoded (the item is dropped and counted).
#[derive(Debug, thiserror::Error)]
pub enum EncodeError {
    /// Pixel buffers do not match the stated size.
    #[error("{what}: {len} bytes do not match {width}×{height}")]
    Size {
        /// Which image.
        what: &'static str,
        /// Bytes given.
        len: usize,
        /// Width, pixels.
        width: u32,
        /// Height, pixels.
        height: u32,
    },
    /// The JPEG encoder refused the image.
    #[error(transparent)]
    Jpeg(#[from] crate::codec::CodecError),
    /// JSON serialisation failed.
    #[error("json: {0}")]
    Json(#[from] serde_json::Error),
}

/// Stateful encoder (the recorder thread owns one).
#[derive(Debug)]
pub struct ChannelEncoder {
    jpeg_quality: u8,
    depth_decimation: u32,
    mask_floor: u8,
    detection_seq: u32,
}

fn timestamp(ns: u64) -> Option<fg::Timestamp> {
    let sec = u32::try_from(ns / 1_000_000_000).ok()?;
    fg::Timestamp::new_checked(sec, (ns % 1_000_000_000) as u32)
}

fn vec3(v: [f64; 3]) -> fg::Vector3 {
    fg::Vector3 { x: v[0], y: v[1], z: v[2] }
}

fn quat(q: [f64; 4]) -> fg::Quaternion {
    fg::Quaternion { x: q[0], y: q[1], z: q[2], w: q[3] }
}

/// RGBA colour of a cluster box by state.
pub fn state_color(state: ChangeState, retired: bool) -> fg::Color {
    let (r, g, b) = match state {
        ChangeState::Candidate => (1.0, 0.8, 0.0),
        ChangeState::Changed => (0.9, 0.1, 0.1),
        ChangeState::Unchanged => (0.1, 0.8, 0.2),
        ChangeState::Unverified => (0.6, 0.6, 0.6),
    };
    fg::Color { r, g, b, a: if retired { 0.25 } else { 0.45 } }
}

/// A topic-safe form of a query text (`small items` → `small_items`).
pub fn topic_safe(query: &str) -> String {
    query.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' { c } else { '_' }).collect()
}

impl ChannelEncoder {
    /// An encoder with the configured JPEG quality and depth decimation.
    pub fn new(jpeg_quality: u8, depth_decimation: u32) -> Self {
        Self { jpeg_quality, depth_decimation: depth_decimation.max(1), mask_floor: 0, detection_seq: 0 }
    }

    /// Mask likelihood bytes at or below `floor` are recorded as 0 (0: masks as received).
    pub fn with_mask_floor(self, floor: u8) -> Self {
        Self { mask_floor: floor, ..self }
    }

    /// Encodes one item into its messages (`stamp_ns`: when it was handed over).
    pub fn encode(&mut self, item: &RecordItem, stamp_ns: u64) -> Result<Vec<Encoded>, EncodeError> {
        match item {
            RecordItem::Keyframe(k) => self.keyframe(k),
            RecordItem::Detection(d) => self.detection(d),
            RecordItem::CameraPose(p) => Ok(vec![pose(p, 0)]),
            RecordItem::MapPoints(m) => Ok(vec![map_points(m, stamp_ns)]),
            RecordItem::Clusters(c) => Ok(vec![clusters(c, stamp_ns)]),
            RecordItem::Verdict(v) => Ok(vec![json_msg(topics::VERDICTS, JsonSchema::Verdict, 0, v)?]),
            RecordItem::VlmExchange(v) => Ok(vec![json_msg(topics::VLM, JsonSchema::VlmExchange, 0, v)?]),
            RecordItem::EvidenceImage(e) => Ok(vec![evidence(e, stamp_ns)]),
            RecordItem::Status(s) => Ok(vec![json_msg(topics::STATUS, JsonSchema::AgentStatus, 0, s)?]),
            RecordItem::Log(l) => Ok(vec![log(l, stamp_ns)]),
        }
    }

    fn keyframe(&mut self, k: &KeyframeRecord) -> Result<Vec<Encoded>, EncodeError> {
        let g = &k.geometry;
        let seq = k.frame_id as u32;
        let ts = timestamp(k.stamp_ns);
        let (w, h) = (g.camera.width_px, g.camera.height_px);
        let mut out = Vec::with_capacity(5);
        let meta = KeyframeMessage {
            stream_id: k.stream_id,
            frame_id: k.frame_id,
            stamp_ns: k.stamp_ns,
            keyframe_index: g.keyframe_index,
            width_px: w,
            height_px: h,
            depth_m_per_unit: g.depth_m_per_unit,
            depth_decimation: self.depth_decimation,
            depth_m_per_unit_bits: g.depth_m_per_unit.to_bits(),
            intrinsics: IntrinsicsMessage {
                fx_px: g.camera.intrinsics.fx_px,
                fy_px: g.camera.intrinsics.fy_px,
                cx_px: g.camera.intrinsics.cx_px,
                cy_px: g.camera.intrinsics.cy_px,
            },
            world_from_camera: PoseMessage {
                translation_m: g.world_from_camera.translation_m(),
                quat_xyzw: g.world_from_camera.quat_xyzw(),
            },
            has_color: !g.color.is_empty(),
        };
        out.push(Encoded {
            topic: topics::KEYFRAME.into(),
            schema: SchemaKind::Json(JsonSchema::Keyframe),
            sequence: seq,
            data: serde_json::to_vec(&meta)?,
            bulky: false,
        });
        // As received (not renormalised): a replay then feeds the agent identical bits.
        out.push(pose(
            &PoseRecord {
                stamp_ns: k.stamp_ns,
                parent_frame: k.parent_frame,
                child_frame: "camera",
                translation_m: g.world_from_camera.translation_m(),
                quat_xyzw: k.received_quat_xyzw,
            },
            seq,
        ));
        let i = &g.camera.intrinsics;
        let cal = fg::CameraCalibration {
            timestamp: ts,
            frame_id: "camera".into(),
            width: w,
            height: h,
            distortion_model: "plumb_bob".into(),
            d: vec![0.0; 5],
            k: vec![i.fx_px, 0.0, i.cx_px, 0.0, i.fy_px, i.cy_px, 0.0, 0.0, 1.0],
            r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: vec![i.fx_px, 0.0, i.cx_px, 0.0, 0.0, i.fy_px, i.cy_px, 0.0, 0.0, 0.0, 1.0, 0.0],
        };
        out.push(Encoded {
            topic: topics::KEYFRAME_CALIBRATION.into(),
            schema: SchemaKind::CameraCalibration,
            sequence: seq,
            data: cal.encode_to_vec(),
            bulky: false,
        });
        if g.depth.dimensions() != (w, h) {
            return Err(EncodeError::Size { what: "depth", len: g.depth.len() * 2, width: w, height: h });
        }
        let d = self.depth_decimation;
        // 16-bit grayscale PNG (lossless): at full resolution the very bytes the archive
        // writes, encoded once for both.
        let png = if d == 1 {
            g.encoded.png16(&g.depth)?
        } else {
            let (dw, dh) = (w.div_ceil(d), h.div_ceil(d));
            let small = crate::images::DepthImage::from_fn(dw, dh, |x, y| *g.depth.get_pixel(x * d, y * d));
            crate::codec::encode_png16(&small)?.into()
        };
        let img = fg::CompressedImage {
            timestamp: ts,
            frame_id: "camera".into(),
            data: bytes::Bytes::from_owner(png),
            format: "png".into(),
        };
        out.push(Encoded {
            topic: topics::KEYFRAME_DEPTH.into(),
            schema: SchemaKind::CompressedImage,
            sequence: seq,
            data: img.encode_to_vec(),
            bulky: true,
        });
        if !g.color.is_empty() {
            if g.color.dimensions() != (w, h) {
                return Err(EncodeError::Size { what: "color", len: g.color.len(), width: w, height: h });
            }
            // The archive's JPEG when the qualities agree (the default): colour encoded once.
            let jpeg = g.encoded.jpeg(&g.color, self.jpeg_quality)?;
            let img = fg::CompressedImage {
                timestamp: ts,
                frame_id: "camera".into(),
                data: bytes::Bytes::from_owner(jpeg),
                format: "jpeg".into(),
            };
            out.push(Encoded {
                topic: topics::KEYFRAME_COLOR.into(),
                schema: SchemaKind::CompressedImage,
                sequence: seq,
                data: img.encode_to_vec(),
                bulky: true,
            });
        }
        Ok(out)
    }

    fn detection(&mut self, d: &DetectionRecord) -> Result<Vec<Encoded>, EncodeError> {
        self.detection_seq = self.detection_seq.wrapping_add(1);
        let seq = self.detection_seq;
        let h = &d.header;
        let mask_len = h.mask_width_px as usize * h.mask_height_px as usize;
        let above: Vec<u64> = if mask_len > 0 {
            d.masks.chunks(mask_len).map(|m| m.iter().filter(|&&v| v > 127).count() as u64).collect()
        } else {
            Vec::new()
        };
        let outcome = match &d.outcome {
            DetectionOutcome::Fused { points } => {
                OutcomeMessage { fused: true, points: Some(*points), reason: None }
            }
            DetectionOutcome::Refused { reason } => {
                OutcomeMessage { fused: false, points: None, reason: Some(reason) }
            }
        };
        let meta = DetectionMessage {
            seq,
            frame_id: h.frame_id,
            stream_id: h.stream_id,
            run_id: h.run_id,
            query_set_version: h.query_set_version,
            stamp_ns: h.stamp_ns,
            layout_version: h.layout_version,
            mask_format: h.mask_format,
            mask_width_px: h.mask_width_px,
            mask_height_px: h.mask_height_px,
            mask_count: h.mask_count,
            masks_bytes: d.masks.len(),
            mask_floor: self.mask_floor,
            queries: &d.queries,
            pixels_above_half: above,
            outcome,
        };
        let rows = if h.mask_width_px > 0 { d.masks.len() / h.mask_width_px as usize } else { 0 };
        let masks = fg::RawImage {
            timestamp: timestamp(h.stamp_ns),
            frame_id: "camera".into(),
            width: h.mask_width_px,
            height: rows as u32,
            encoding: "mono8".into(),
            step: h.mask_width_px,
            data: if self.mask_floor == 0 {
                d.masks.clone()
            } else {
                d.masks.iter().map(|&v| if v <= self.mask_floor { 0 } else { v }).collect()
            }
            .into(),
        };
        Ok(vec![
            Encoded {
                topic: topics::DETECTIONS.into(),
                schema: SchemaKind::Json(JsonSchema::Detection),
                sequence: seq,
                data: serde_json::to_vec(&meta)?,
                bulky: false,
            },
            // Needed for replay: not stopped with the images at the budget.
            Encoded {
                topic: topics::DETECTION_MASKS.into(),
                schema: SchemaKind::RawImage,
                sequence: seq,
                data: masks.encode_to_vec(),
                bulky: false,
            },
        ])
    }
}

fn json_msg<T: serde::Serialize>(
    topic: &str,
    schema: JsonSchema,
    sequence: u32,
    value: &T,
) -> Result<Encoded, EncodeError> {
    Ok(Encoded {
        topic: topic.into(),
        schema: SchemaKind::Json(schema),
        sequence,
        data: serde_json::to_vec(value)?,
        bulky: false,
    })
}

fn pose(p: &PoseRecord, sequence: u32) -> Encoded {
    let tf = fg::FrameTransform {
        timestamp: timestamp(p.stamp_ns),
        parent_frame_id: p.parent_frame.into(),
        child_frame_id: p.child_frame.into(),
        translation: Some(vec3(p.translation_m)),
        rotation: Some(quat(p.quat_xyzw)),
    };
    Encoded {
        topic: topics::TF.into(),
        schema: SchemaKind::FrameTransform,
        sequence,
        data: tf.encode_to_vec(),
        bulky: false,
    }
}

fn map_points(m: &MapPointsRecord, stamp_ns: u64) -> Encoded {
    use fg::packed_element_field::NumericType;
    let mut data = Vec::with_capacity(m.points.len() * 16);
    for (p, cluster) in &m.points {
        for v in p {
            data.extend_from_slice(&v.to_le_bytes());
        }
        let c = cluster.map_or(-1.0f32, |c| c as f32);
        data.extend_from_slice(&c.to_le_bytes());
    }
    let field = |name: &str, offset| fg::PackedElementField {
        name: name.into(),
        offset,
        r#type: NumericType::Float32 as i32,
    };
    let cloud = fg::PointCloud {
        timestamp: timestamp(stamp_ns),
        frame_id: "world".into(),
        pose: Some(fg::Pose {
            position: Some(vec3([0.0; 3])),
            orientation: Some(quat([0.0, 0.0, 0.0, 1.0])),
        }),
        point_stride: 16,
        fields: vec![field("x", 0), field("y", 4), field("z", 8), field("cluster", 12)],
        data: data.into(),
    };
    Encoded {
        topic: format!("{}{}", topics::MAP_POINTS_PREFIX, topic_safe(&m.query)),
        schema: SchemaKind::PointCloud,
        sequence: 0,
        data: cloud.encode_to_vec(),
        bulky: true,
    }
}

fn clusters(list: &[ClusterStatus], stamp_ns: u64) -> Encoded {
    use fg::scene_entity_deletion::Type;
    let ts = timestamp(stamp_ns);
    let identity = quat([0.0, 0.0, 0.0, 1.0]);
    let entities = list
        .iter()
        .map(|c| {
            let centre = [0, 1, 2].map(|i| 0.5 * (c.min_m[i] + c.max_m[i]));
            let size = [0, 1, 2].map(|i| (c.max_m[i] - c.min_m[i]).max(0.01));
            let color = state_color(c.state, c.retired);
            let label_at = [centre[0], centre[1], c.max_m[2] + 0.05];
            fg::SceneEntity {
                timestamp: ts,
                frame_id: "world".into(),
                id: format!("{}/{}", c.query, c.cluster_id),
                lifetime: None,
                frame_locked: false,
                metadata: vec![
                    fg::KeyValuePair { key: "query".into(), value: c.query.clone() },
                    fg::KeyValuePair { key: "state".into(), value: format!("{:?}", c.state) },
                    fg::KeyValuePair { key: "voxels".into(), value: c.voxels.to_string() },
                ],
                cubes: vec![fg::CubePrimitive {
                    pose: Some(fg::Pose { position: Some(vec3(centre)), orientation: Some(identity) }),
                    size: Some(vec3(size)),
                    color: Some(color),
                }],
                texts: vec![fg::TextPrimitive {
                    pose: Some(fg::Pose { position: Some(vec3(label_at)), orientation: Some(identity) }),
                    billboard: true,
                    font_size: 14.0,
                    scale_invariant: true,
                    color: Some(fg::Color { a: 1.0, ..color }),
                    text: format!("{} #{} {:?} {:.2}", c.query, c.cluster_id, c.state, c.mean_likelihood),
                }],
                ..fg::SceneEntity::default()
            }
        })
        .collect();
    let update = fg::SceneUpdate {
        // Each snapshot replaces the previous one.
        deletions: vec![fg::SceneEntityDeletion {
            timestamp: ts,
            r#type: Type::All as i32,
            id: String::new(),
        }],
        entities,
    };
    Encoded {
        topic: topics::CLUSTERS.into(),
        schema: SchemaKind::SceneUpdate,
        sequence: 0,
        data: update.encode_to_vec(),
        bulky: false,
    }
}

fn evidence(e: &EvidenceImage, stamp_ns: u64) -> Encoded {
    let img = fg::CompressedImage {
        timestamp: timestamp(stamp_ns),
        frame_id: format!("{}/{}", e.query, e.cluster_id),
        data: e.jpeg.clone().into(),
        format: "jpeg".into(),
    };
    Encoded {
        topic: topics::EVIDENCE.into(),
        schema: SchemaKind::CompressedImage,
        sequence: e.cluster_id as u32,
        data: img.encode_to_vec(),
        bulky: true,
    }
}

fn log(l: &LogRecord, stamp_ns: u64) -> Encoded {
    use fg::log::Level;
    let level = match l.level {
        LogLevel::Debug => Level::Debug,
        LogLevel::Info => Level::Info,
        LogLevel::Warn => Level::Warning,
        LogLevel::Error => Level::Error,
    };
    let msg = fg::Log {
        timestamp: timestamp(stamp_ns),
        level: level as i32,
        message: l.message.clone(),
        name: l.target.clone(),
        file: l.file.clone(),
        line: l.line,
    };
    Encoded {
        topic: topics::LOG.into(),
        schema: SchemaKind::Log,
        sequence: 0,
        data: msg.encode_to_vec(),
        bulky: false,
    }
}
