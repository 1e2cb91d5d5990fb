//! Ingest: every field of a `FrameHeader` is checked against the payload before any byte of
//! the payload is touched; frame-id gaps per sensor stream count the frames lost on the way.
//!
//! A frame that fails gets a typed [`RejectReason`], a per-reason counter and a rate-limited
//! log line — never a panic. The checks are pure functions so property tests can throw
//! arbitrary headers at them.

use std::collections::HashMap;
use std::ops::Range;

use ipc_types::{COLOR_FORMAT_RGB8, DEPTH_FORMAT_U16, FrameHeader, LAYOUT_VERSION};
use serde::Deserialize;

use ipc_types::geometry::{Intrinsics, PinholeCamera, WorldFromCamera};

/// Frame validation limits.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IngestConfig {
    /// Largest accepted image width, pixels.
    pub max_width_px: u32,
    /// Largest accepted image height, pixels.
    pub max_height_px: u32,
    /// Accepted deviation of the pose quaternion's norm from 1.
    pub quaternion_tolerance: f64,
    /// Largest accepted |translation| component, metres (beyond: a corrupt pose).
    pub max_abs_translation_m: f64,
    /// Recompute the payload CRC-32 when the producer stamped one, and reject mismatches.
    pub verify_checksum: bool,
    /// At most one log line per rejection reason per this many seconds (the rest are counted).
    pub reject_log_interval_s: f64,
    /// Sensor streams whose frame-id sequence is tracked at once (oldest forgotten first).
    pub max_tracked_streams: usize,
    /// A run that received no frame for this many seconds says so in status (the sensor is
    /// frozen, dead or unplugged); 0 = never. Set it above the slowest source's frame period.
    pub sensor_silent_after_s: f64,
}

impl Default for IngestConfig {
    fn default() -> Self {
        Self {
            max_width_px: 4096,
            max_height_px: 4096,
            quaternion_tolerance: 1e-3,
            max_abs_translation_m: 100_000.0,
            verify_checksum: true,
            reject_log_interval_s: 5.0,
            max_tracked_streams: 8,
            sensor_silent_after_s: 5.0,
        }
    }
}

impl IngestConfig {
    /// Checks value ranges that serde cannot; the message names the key.
    pub fn validate(&self) -> Result<(), String> {
        if self.max_width_px == 0
            || self.max_height_px == 0
            || self.max_width_px > 16384
            || self.max_height_px > 16384
        {
            return Err(String::from("ingest.max_width_px / max_height_px must be in 1..=16384"));
        }
        if !(self.quaternion_tolerance > 0.0 && self.quaternion_tolerance < 0.5) {
            return Err(String::from("ingest.quaternion_tolerance must be in (0, 0.5)"));
        }
        if !(self.max_abs_translation_m > 0.0 && self.max_abs_translation_m.is_finite()) {
            return Err(String::from("ingest.max_abs_translation_m must be positive and finite"));
        }
        if !(self.reject_log_interval_s >= 0.0 && self.reject_log_interval_s.is_finite()) {
            return Err(String::from("ingest.reject_log_interval_s must be >= 0"));
        }
        if self.max_tracked_streams == 0 || self.max_tracked_streams > 1024 {
            return Err(String::from("ingest.max_tracked_streams must be in 1..=1024"));
        }
        if !(self.sensor_silent_after_s >= 0.0 && self.sensor_silent_after_s.is_finite()) {
            return Err(String::from("ingest.sensor_silent_after_s must be >= 0"));
        }
        Ok(())
    }
}

/// Why a frame was rejected. Stable names (see [`RejectReason::name`]) appear in status.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, thiserror::Error)]
pub enum RejectReason {
    /// `layout_version` is not ours.
    #[error("layout version mismatch")]
    LayoutVersion,
    /// Unknown color pixel format.
    #[error("unknown color format")]
    ColorFormat,
    /// Unknown depth format.
    #[error("unknown depth format")]
    DepthFormat,
    /// Width or height zero or beyond the configured maximum.
    #[error("bad image dimensions")]
    Dimensions,
    /// Color or depth length does not match width × height × bytes per pixel.
    #[error("image length does not match dimensions")]
    LengthMismatch,
    /// Color or depth region extends beyond the payload (or overflows).
    #[error("image region outside the payload")]
    RegionOutOfBounds,
    /// Color and depth regions overlap.
    #[error("color and depth regions overlap")]
    RegionOverlap,
    /// Translation or quaternion has NaN/inf, or an absurd translation.
    #[error("non-finite or absurd pose")]
    NonFinitePose,
    /// Quaternion norm differs from 1 by more than the tolerance.
    #[error("pose quaternion is not unit")]
    NonUnitQuaternion,
    /// Focal lengths not finite positive, or principal point not finite / far outside the image.
    #[error("bad intrinsics")]
    Intrinsics,
    /// Depth scale not finite positive or implausible.
    #[error("bad depth scale")]
    DepthScale,
    /// Payload CRC differs from the header's.
    #[error("payload checksum mismatch")]
    Checksum,
    /// Frame id not newer than the last one of the same stream (duplicate or reordered).
    #[error("stale or duplicate frame id")]
    StaleFrameId,
}

impl RejectReason {
    /// Every reason, in status order.
    pub const ALL: [RejectReason; 13] = [
        Self::LayoutVersion,
        Self::ColorFormat,
        Self::DepthFormat,
        Self::Dimensions,
        Self::LengthMismatch,
        Self::RegionOutOfBounds,
        Self::RegionOverlap,
        Self::NonFinitePose,
        Self::NonUnitQuaternion,
        Self::Intrinsics,
        Self::DepthScale,
        Self::Checksum,
        Self::StaleFrameId,
    ];

    /// Stable machine name used in status and logs.
    pub fn name(self) -> &'static str {
        match self {
            Self::LayoutVersion => "layout_version",
            Self::ColorFormat => "color_format",
            Self::DepthFormat => "depth_format",
            Self::Dimensions => "dimensions",
            Self::LengthMismatch => "length_mismatch",
            Self::RegionOutOfBounds => "region_out_of_bounds",
            Self::RegionOverlap => "region_overlap",
            Self::NonFinitePose => "non_finite_pose",
            Self::NonUnitQuaternion => "non_unit_quaternion",
            Self::Intrinsics => "intrinsics",
            Self::DepthScale => "depth_scale",
            Self::Checksum => "checksum",
            Self::StaleFrameId => "stale_frame_id",
        }
    }

    /// Position in [`RejectReason::ALL`] (counter index).
    pub fn index(self) -> usize {
        Self::ALL.iter().position(|r| *r == self).unwrap_or(0)
    }
}

/// What validation established about a frame: where its images are and its camera model.
#[derive(Debug, Clone, PartialEq)]
pub struct ValidFrame {
    /// Stream (sensor session) id.
    pub stream_id: u64,
    /// Frame id within the stream.
    pub frame_id: u64,
    /// Capture time, ns since the Unix epoch.
    pub stamp_ns: u64,
    /// Camera model and image size (checked: projects, has pixels).
    pub camera: PinholeCamera,
    /// Byte range of the RGB8 color image in the payload.
    pub color: Range<usize>,
    /// Byte range of the u16 depth image in the payload.
    pub depth: Range<usize>,
    /// Metres per depth unit.
    pub depth_m_per_unit: f64,
    /// `world_from_camera` with the quaternion renormalised.
    pub world_from_camera: WorldFromCamera,
    /// Payload CRC-32 as stamped by the producer (0 = none).
    pub payload_crc32: u32,
}

fn region(offset: u64, len: u64, payload_len: usize) -> Result<Range<usize>, RejectReason> {
    let end = offset.checked_add(len).ok_or(RejectReason::RegionOutOfBounds)?;
    if end > payload_len as u64 {
        return Err(RejectReason::RegionOutOfBounds);
    }
    // Both fit in usize since they are <= payload_len.
    Ok(offset as usize..end as usize)
}

/// Checks every header field against `payload_len`. Touches no payload byte.
pub fn validate_header(
    h: &FrameHeader,
    payload_len: usize,
    cfg: &IngestConfig,
) -> Result<ValidFrame, RejectReason> {
    if h.layout_version != LAYOUT_VERSION {
        return Err(RejectReason::LayoutVersion);
    }
    if h.color_format != COLOR_FORMAT_RGB8 {
        return Err(RejectReason::ColorFormat);
    }
    if h.depth_format != DEPTH_FORMAT_U16 {
        return Err(RejectReason::DepthFormat);
    }
    if h.width_px == 0 || h.height_px == 0 || h.width_px > cfg.max_width_px || h.height_px > cfg.max_height_px
    {
        return Err(RejectReason::Dimensions);
    }
    let pixels = u64::from(h.width_px) * u64::from(h.height_px);
    if h.color_len_bytes != pixels * 3 || h.depth_len_bytes != pixels * 2 {
        return Err(RejectReason::LengthMismatch);
    }
    let color = region(h.color_offset_bytes, h.color_len_bytes, payload_len)?;
    let depth = region(h.depth_offset_bytes, h.depth_len_bytes, payload_len)?;
    if color.start < depth.end && depth.start < color.end {
        return Err(RejectReason::RegionOverlap);
    }
    let t = h.world_from_camera_translation_m;
    let q = h.world_from_camera_quat_xyzw;
    if !t.iter().chain(q.iter()).all(|v| v.is_finite())
        || t.iter().any(|v| v.abs() > cfg.max_abs_translation_m)
    {
        return Err(RejectReason::NonFinitePose);
    }
    if (q.iter().map(|v| v * v).sum::<f64>().sqrt() - 1.0).abs() > cfg.quaternion_tolerance {
        return Err(RejectReason::NonUnitQuaternion);
    }
    let (w, hh) = (f64::from(h.width_px), f64::from(h.height_px));
    let focal_ok = |f: f64| f.is_finite() && f > 0.0 && f < 1e6;
    let centre_ok = |c: f64, size: f64| c.is_finite() && c > -size && c < 2.0 * size;
    if !focal_ok(h.fx_px) || !focal_ok(h.fy_px) || !centre_ok(h.cx_px, w) || !centre_ok(h.cy_px, hh) {
        return Err(RejectReason::Intrinsics);
    }
    if !(h.depth_m_per_unit.is_finite() && h.depth_m_per_unit > 1e-6 && h.depth_m_per_unit <= 1.0) {
        return Err(RejectReason::DepthScale);
    }
    Ok(ValidFrame {
        stream_id: h.stream_id,
        frame_id: h.frame_id,
        stamp_ns: h.stamp_ns,
        camera: PinholeCamera {
            intrinsics: Intrinsics { fx_px: h.fx_px, fy_px: h.fy_px, cx_px: h.cx_px, cy_px: h.cy_px },
            width_px: h.width_px,
            height_px: h.height_px,
        },
        color,
        depth,
        depth_m_per_unit: h.depth_m_per_unit,
        world_from_camera: WorldFromCamera::from_parts_normalized(t, q),
        payload_crc32: h.payload_crc32,
    })
}

/// CRC-32 over color then depth, the order the producer computed it in.
pub fn payload_crc(frame: &ValidFrame, payload: &[u8]) -> u32 {
    let mut hasher = crc32fast::Hasher::new();
    hasher.update(&payload[frame.color.clone()]);
    hasher.update(&payload[frame.depth.clone()]);
    hasher.finalize()
}

/// Full check: header, then (when stamped and enabled) the checksum.
pub fn validate_frame(
    h: &FrameHeader,
    payload: &[u8],
    cfg: &IngestConfig,
) -> Result<ValidFrame, RejectReason> {
    let frame = validate_header(h, payload.len(), cfg)?;
    if cfg.verify_checksum && frame.payload_crc32 != 0 && payload_crc(&frame, payload) != frame.payload_crc32
    {
        return Err(RejectReason::Checksum);
    }
    Ok(frame)
}

/// What the sequence tracker concluded about one frame id.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sequence {
    /// Next in order (possibly after a gap of `lost` frames).
    InOrder {
        /// Frames skipped since the previous one of this stream.
        lost: u64,
        /// First frame seen of this stream.
        new_stream: bool,
    },
    /// Not newer than the last seen: duplicate or reordered.
    Stale,
}

/// Tracks the last frame id of each sensor stream, bounded to `capacity` streams
/// (the least recently seen stream is forgotten first; it would count as new if it came back).
#[derive(Debug)]
pub struct StreamTracker {
    capacity: usize,
    last: HashMap<u64, (u64, u64, u64)>, // stream -> (last frame id, last-seen tick, rejected since)
    tick: u64,
    /// Frames of tracked streams never received: gaps between frames we got, less the frames
    /// received there but rejected (counted by their reason, not lost). What a stream sent
    /// before its first frame we got is not counted: an agent (re)started while a sensor
    /// runs has missed nothing of its own.
    pub lost: u64,
    /// Distinct streams seen (including forgotten ones).
    pub streams_seen: u64,
    /// Streams forgotten at the bound.
    pub evicted: u64,
}

impl StreamTracker {
    /// A tracker for at most `capacity` concurrent streams.
    pub fn new(capacity: usize) -> Self {
        Self {
            capacity: capacity.max(1),
            last: HashMap::new(),
            tick: 0,
            lost: 0,
            streams_seen: 0,
            evicted: 0,
        }
    }

    /// Streams tracked now.
    pub fn len(&self) -> usize {
        self.last.len()
    }

    /// True when no stream is tracked.
    pub fn is_empty(&self) -> bool {
        self.last.is_empty()
    }

    /// Status: the streams tracked, those evicted at the bound as its drops.
    pub fn fill(&self) -> ipc_types::QueueFill {
        ipc_types::QueueFill::new("tracked_streams", self.len() as u64, self.capacity() as u64, self.evicted)
    }

    /// Bound on tracked streams.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// A frame of `stream_id` was received but rejected: the next gap of that stream is
    /// smaller by one (the frame arrived; its reason counts it). Its frame id is not trusted
    /// (a lying header must not move the stream's sequence).
    pub fn note_rejected(&mut self, stream_id: u64) {
        if let Some((_, _, rejected)) = self.last.get_mut(&stream_id) {
            *rejected += 1;
        }
    }

    /// Records `frame_id` of `stream_id`.
    pub fn observe(&mut self, stream_id: u64, frame_id: u64) -> Sequence {
        self.tick += 1;
        match self.last.get_mut(&stream_id) {
            Some((last, seen, rejected)) => {
                if frame_id <= *last {
                    return Sequence::Stale;
                }
                let lost = (frame_id - *last - 1).saturating_sub(*rejected);
                *last = frame_id;
                *seen = self.tick;
                *rejected = 0;
                self.lost += lost;
                Sequence::InOrder { lost, new_stream: false }
            }
            None => {
                if self.last.len() >= self.capacity
                    && let Some(oldest) =
                        self.last.iter().min_by_key(|(_, (_, seen, _))| *seen).map(|(k, _)| *k)
                {
                    self.last.remove(&oldest);
                    self.evicted += 1;
                }
                self.last.insert(stream_id, (frame_id, self.tick, 0));
                self.streams_seen += 1;
                Sequence::InOrder { lost: 0, new_stream: true }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::FrameLayout;
    use proptest::prelude::*;

    fn good() -> (FrameHeader, Vec<u8>) {
        let mut h =
            FrameHeader { fx_px: 50.0, fy_px: 50.0, cx_px: 31.5, cy_px: 23.5, ..FrameHeader::default() };
        FrameLayout { width_px: 64, height_px: 48 }.apply(&mut h);
        let payload: Vec<u8> = (0..64 * 48 * 5).map(|i| (i % 251) as u8).collect();
        let mut hasher = crc32fast::Hasher::new();
        hasher.update(&payload);
        h.payload_crc32 = hasher.finalize();
        (h, payload)
    }

    #[test]
    fn accepts_good_frame() {
        let (h, p) = good();
        let f = validate_frame(&h, &p, &IngestConfig::default()).unwrap();
        assert_eq!(f.color, 0..64 * 48 * 3);
        assert_eq!(f.depth, 64 * 48 * 3..64 * 48 * 5);
    }

    #[test]
    fn each_lie_has_its_reason() {
        let cfg = IngestConfig::default();
        let (g, p) = good();
        let cases: Vec<(FrameHeader, RejectReason)> = vec![
            (FrameHeader { layout_version: 99, ..g }, RejectReason::LayoutVersion),
            (FrameHeader { color_format: 7, ..g }, RejectReason::ColorFormat),
            (FrameHeader { depth_format: 7, ..g }, RejectReason::DepthFormat),
            (FrameHeader { width_px: 0, ..g }, RejectReason::Dimensions),
            (FrameHeader { width_px: 100_000, ..g }, RejectReason::Dimensions),
            (FrameHeader { color_len_bytes: 10, ..g }, RejectReason::LengthMismatch),
            (FrameHeader { depth_offset_bytes: u64::MAX - 1, ..g }, RejectReason::RegionOutOfBounds),
            (FrameHeader { depth_offset_bytes: 100, ..g }, RejectReason::RegionOverlap),
            (
                FrameHeader { world_from_camera_translation_m: [f64::NAN, 0.0, 0.0], ..g },
                RejectReason::NonFinitePose,
            ),
            (
                FrameHeader { world_from_camera_quat_xyzw: [0.0, 0.0, 0.0, 2.0], ..g },
                RejectReason::NonUnitQuaternion,
            ),
            (FrameHeader { fx_px: -1.0, ..g }, RejectReason::Intrinsics),
            (FrameHeader { cy_px: f64::INFINITY, ..g }, RejectReason::Intrinsics),
            (FrameHeader { depth_m_per_unit: 0.0, ..g }, RejectReason::DepthScale),
            (FrameHeader { payload_crc32: g.payload_crc32 ^ 1, ..g }, RejectReason::Checksum),
        ];
        for (h, want) in cases {
            assert_eq!(validate_frame(&h, &p, &cfg), Err(want), "{h:?}");
        }
        // Payload shorter than the header claims.
        assert_eq!(validate_frame(&g, &p[..p.len() - 1], &cfg), Err(RejectReason::RegionOutOfBounds));
    }

    #[test]
    fn tracker_counts_gaps_streams_and_stale() {
        let mut t = StreamTracker::new(2);
        assert_eq!(t.observe(1, 0), Sequence::InOrder { lost: 0, new_stream: true });
        assert_eq!(t.observe(1, 3), Sequence::InOrder { lost: 2, new_stream: false });
        assert_eq!(t.observe(1, 3), Sequence::Stale);
        // A stream first seen at frame 10 (the agent started late) has lost nothing.
        assert_eq!(t.observe(2, 10), Sequence::InOrder { lost: 0, new_stream: true });
        assert_eq!(t.observe(3, 0), Sequence::InOrder { lost: 0, new_stream: true });
        assert_eq!(t.len(), 2);
        assert_eq!(t.evicted, 1);
        assert_eq!(t.lost, 2);
        assert_eq!(t.streams_seen, 3);
    }

    #[test]
    fn rejected_frames_are_not_lost() {
        let mut t = StreamTracker::new(4);
        t.observe(1, 100);
        // Frames 101 and 102 arrive but are rejected; 103 is accepted: nothing was lost.
        t.note_rejected(1);
        t.note_rejected(1);
        assert_eq!(t.observe(1, 103), Sequence::InOrder { lost: 0, new_stream: false });
        // Frame 104 rejected, 105 never arrives, 106 accepted: one lost.
        t.note_rejected(1);
        assert_eq!(t.observe(1, 106), Sequence::InOrder { lost: 1, new_stream: false });
        // A rejection of an untracked stream changes nothing.
        t.note_rejected(9);
        assert_eq!(t.lost, 1);
    }

    proptest! {
        #[test]
        fn arbitrary_headers_never_panic(
            w in any::<u32>(), hgt in any::<u32>(), co in any::<u64>(), cl in any::<u64>(),
            d_off in any::<u64>(), dl in any::<u64>(), fx in any::<f64>(), q in any::<[f64; 4]>(),
            t in any::<[f64; 3]>(), scale in any::<f64>(), len in 0usize..20_000,
        ) {
            let h = FrameHeader {
                width_px: w, height_px: hgt, color_offset_bytes: co, color_len_bytes: cl,
                depth_offset_bytes: d_off, depth_len_bytes: dl, fx_px: fx, fy_px: fx, cx_px: 1.0, cy_px: 1.0,
                world_from_camera_quat_xyzw: q, world_from_camera_translation_m: t, depth_m_per_unit: scale,
                payload_crc32: 1, ..FrameHeader::default()
            };
            let payload = vec![0u8; len];
            if let Ok(f) = validate_frame(&h, &payload, &IngestConfig::default()) {
                prop_assert!(f.color.end <= len && f.depth.end <= len);
            }
        }
    }
}
