//! The JSON messages of the `/vigil/keyframe` and `/vigil/detections` channels, as structs:
//! what the writer serialises is what their derived JSON Schema (`schemas`) describes, so a
//! field added here is in the schema the log carries too.
//!
//! The replay in `sensors` reads a subset of these fields by name; its structs are deliberately
//! tolerant of fields it does not need.

use serde::Serialize;

/// A keyframe's identity and geometry (`vigil.Keyframe`); its images and pose are on their own
/// channels with the same MCAP sequence.
#[derive(Debug, Serialize, schemars::JsonSchema)]
pub(super) struct KeyframeMessage {
    /// Sensor stream id.
    pub stream_id: u64,
    /// Frame id within the stream (also the MCAP sequence of the keyframe's messages).
    pub frame_id: u64,
    /// Capture time, ns since the Unix epoch.
    pub stamp_ns: u64,
    /// Index of the keyframe in its run.
    pub keyframe_index: u32,
    /// Image width, pixels.
    pub width_px: u32,
    /// Image height, pixels.
    pub height_px: u32,
    /// Metres per depth unit.
    pub depth_m_per_unit: f64,
    /// Depth image on `/vigil/keyframe/depth` keeps every n-th pixel in each direction.
    pub depth_decimation: u32,
    /// `depth_m_per_unit`'s IEEE-754 bits, exact for replay (JSON readers may round a decimal
    /// differently).
    pub depth_m_per_unit_bits: u64,
    /// Pinhole intrinsics, pixels.
    pub intrinsics: IntrinsicsMessage,
    /// The camera's pose in the run's world frame.
    pub world_from_camera: PoseMessage,
    /// Whether a colour image was recorded.
    pub has_color: bool,
}

/// Pinhole intrinsics, pixels.
#[derive(Debug, Serialize, schemars::JsonSchema)]
pub(super) struct IntrinsicsMessage {
    /// Focal length along x.
    pub fx_px: f64,
    /// Focal length along y.
    pub fy_px: f64,
    /// Principal point x.
    pub cx_px: f64,
    /// Principal point y.
    pub cy_px: f64,
}

/// A rigid pose.
#[derive(Debug, Serialize, schemars::JsonSchema)]
pub(super) struct PoseMessage {
    /// Translation, metres.
    pub translation_m: [f64; 3],
    /// Rotation as a unit quaternion, `[x, y, z, w]`.
    pub quat_xyzw: [f64; 4],
}

/// A detector answer as received and what fusion did with it (`vigil.Detection`); its masks
/// are on `/vigil/detections/masks` with the same MCAP sequence.
#[derive(Debug, Serialize, schemars::JsonSchema)]
pub(super) struct DetectionMessage<'a> {
    /// The recorder's detection counter (the MCAP sequence).
    pub seq: u32,
    /// The keyframe it answers.
    pub frame_id: u64,
    /// Its sensor stream.
    pub stream_id: u64,
    /// The run the detector meant.
    pub run_id: u64,
    /// The query-set version the masks answer.
    pub query_set_version: u64,
    /// The keyframe's capture time, ns since the Unix epoch.
    pub stamp_ns: u64,
    /// The header's layout version.
    pub layout_version: u32,
    /// The header's mask format.
    pub mask_format: u32,
    /// Mask width, pixels.
    pub mask_width_px: u32,
    /// Mask height, pixels.
    pub mask_height_px: u32,
    /// Masks in the payload, one per query.
    pub mask_count: u32,
    /// Payload bytes.
    pub masks_bytes: usize,
    /// Mask likelihood bytes at or below this were recorded as 0 (fusion discards them); 0 =
    /// the masks as the detector sent them.
    pub mask_floor: u8,
    /// The active query texts, in mask order.
    pub queries: &'a [String],
    /// Per mask, the pixels above likelihood 0.5.
    pub pixels_above_half: Vec<u64>,
    /// Fused or refused.
    pub outcome: OutcomeMessage<'a>,
}

/// What fusion did with a detection: `points` when fused, `reason` when refused.
#[derive(Debug, Serialize, schemars::JsonSchema)]
pub(super) struct OutcomeMessage<'a> {
    /// Fused into the maps.
    pub fused: bool,
    /// Points back-projected over all masks (fused only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub points: Option<u64>,
    /// Why it was refused, a stable name such as `unmatched` or `duplicate` (refused only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reason: Option<&'a str>,
}
