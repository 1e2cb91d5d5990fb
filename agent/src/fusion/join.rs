//! Join: pairs each keyframe with the detector's answer for it, by (stream id, frame id),
//! with a bounded wait and a bounded buffer.
//!
//! The keyframe (pose, intrinsics, its shared depth and colour) waits here until its
//! detection arrives. Policy at the bounds: a keyframe older than `max_wait` is dropped as
//! `expired`; when `max_pending` keyframes wait, the oldest is dropped (`evicted`). A detection
//! is fused only if it names a waiting keyframe, answers the active query set version with one
//! mask per query, and has a sane mask size; everything else is counted by kind and dropped —
//! never fused against the wrong frame.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use ipc_types::geometry::WorldFromCamera;
use ipc_types::{DetectionHeader, LAYOUT_VERSION, MASK_FORMAT_U8_LIKELIHOOD};

use crate::keyframe::SharedKeyframe;

/// Join bounds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JoinConfig {
    /// Keyframes waiting for detections at most.
    pub max_pending: usize,
    /// Longest wait for a keyframe's detection.
    pub max_wait: Duration,
    /// Recently joined keyframes remembered to recognise duplicates.
    pub remember_joined: usize,
}

impl Default for JoinConfig {
    fn default() -> Self {
        Self { max_pending: 32, max_wait: Duration::from_secs(5), remember_joined: 256 }
    }
}

/// Why a detection message was not fused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum JoinReject {
    /// Header version or mask format unknown.
    Format,
    /// Mask size zero, larger than the frame, or payload length differs from the header.
    Size,
    /// Answers another query set version than the active one.
    QueryVersion,
    /// Mask count differs from the number of active queries.
    MaskCount,
    /// Names a keyframe that was already joined.
    Duplicate,
    /// Names no waiting keyframe (unknown, expired or evicted).
    Unmatched,
}

impl JoinReject {
    /// Every kind, in status order.
    pub const ALL: [JoinReject; 6] =
        [Self::Format, Self::Size, Self::QueryVersion, Self::MaskCount, Self::Duplicate, Self::Unmatched];

    /// Stable name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Format => "format",
            Self::Size => "size",
            Self::QueryVersion => "query_version",
            Self::MaskCount => "mask_count",
            Self::Duplicate => "duplicate",
            Self::Unmatched => "unmatched",
        }
    }
}

/// Counters of the join.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct JoinCounters {
    /// Keyframes offered.
    pub keyframes: u64,
    /// Keyframes joined with their detection.
    pub joined: u64,
    /// Keyframes dropped after `max_wait`.
    pub expired: u64,
    /// Keyframes dropped at `max_pending`.
    pub evicted: u64,
    /// Keyframes still waiting when their run stopped (dropped).
    pub dropped_run_ended: u64,
    /// Detections refused, by [`JoinReject::ALL`] index.
    pub rejected: [u64; 6],
}

struct Pending {
    key: (u64, u64),
    since: Instant,
    geometry: SharedKeyframe,
}

/// The join buffer.
pub struct Join {
    cfg: JoinConfig,
    pending: VecDeque<Pending>,
    joined: VecDeque<(u64, u64)>,
    /// Counters.
    pub counters: JoinCounters,
}

/// A detection that passed the checks, with its keyframe.
pub struct Joined {
    /// The keyframe (shared, never copied).
    pub keyframe: SharedKeyframe,
    /// Where the keyframe's camera is fused: its own pose, or for an unregistered run the
    /// pose its alignment puts into the baseline's frame.
    pub world_from_camera: WorldFromCamera,
    /// (stream id, frame id).
    pub key: (u64, u64),
}

impl Join {
    /// An empty join.
    pub fn new(cfg: JoinConfig) -> Self {
        Self { cfg, pending: VecDeque::new(), joined: VecDeque::new(), counters: JoinCounters::default() }
    }

    /// Keyframes waiting.
    pub fn len(&self) -> usize {
        self.pending.len()
    }

    /// True when none waits.
    pub fn is_empty(&self) -> bool {
        self.pending.is_empty()
    }

    /// The bound.
    pub fn capacity(&self) -> usize {
        self.cfg.max_pending
    }

    /// A keyframe starts waiting for its detection.
    pub fn add_keyframe(&mut self, stream_id: u64, frame_id: u64, geometry: SharedKeyframe, now: Instant) {
        self.expire(now);
        self.counters.keyframes += 1;
        if self.pending.len() >= self.cfg.max_pending {
            self.pending.pop_front();
            self.counters.evicted += 1;
        }
        self.pending.push_back(Pending { key: (stream_id, frame_id), since: now, geometry });
    }

    /// Drops every waiting keyframe (its run ended: a detection arriving later must not
    /// reach the stopped run's maps); returns how many.
    pub fn clear(&mut self) -> usize {
        let n = self.pending.len();
        self.pending.clear();
        self.counters.dropped_run_ended += n as u64;
        n
    }

    /// Drops keyframes that waited too long.
    pub fn expire(&mut self, now: Instant) {
        while let Some(front) = self.pending.front() {
            if now.duration_since(front.since) <= self.cfg.max_wait {
                break;
            }
            self.pending.pop_front();
            self.counters.expired += 1;
        }
    }

    fn reject(&mut self, r: JoinReject) -> Result<Joined, JoinReject> {
        let i = JoinReject::ALL.iter().position(|x| *x == r).unwrap_or(0);
        self.counters.rejected[i] += 1;
        Err(r)
    }

    /// Checks a detection against the active query set and the waiting keyframes; on success
    /// the keyframe leaves the buffer and is returned for fusion.
    pub fn on_detection(
        &mut self,
        h: &DetectionHeader,
        payload_len: usize,
        query_version: u64,
        query_count: usize,
        now: Instant,
    ) -> Result<Joined, JoinReject> {
        self.expire(now);
        if h.layout_version != LAYOUT_VERSION || h.mask_format != MASK_FORMAT_U8_LIKELIHOOD {
            return self.reject(JoinReject::Format);
        }
        if h.query_set_version != query_version {
            return self.reject(JoinReject::QueryVersion);
        }
        if h.mask_count as usize != query_count {
            return self.reject(JoinReject::MaskCount);
        }
        if h.mask_width_px == 0 || h.mask_height_px == 0 || h.expected_payload_len() != Some(payload_len) {
            return self.reject(JoinReject::Size);
        }
        let key = (h.stream_id, h.frame_id);
        if self.joined.contains(&key) {
            return self.reject(JoinReject::Duplicate);
        }
        let Some(i) = self.pending.iter().position(|p| p.key == key) else {
            return self.reject(JoinReject::Unmatched);
        };
        let g = &self.pending[i].geometry;
        if h.mask_width_px > g.camera.width_px || h.mask_height_px > g.camera.height_px {
            return self.reject(JoinReject::Size);
        }
        let Some(p) = self.pending.remove(i) else { return self.reject(JoinReject::Unmatched) };
        if self.joined.len() >= self.cfg.remember_joined {
            self.joined.pop_front();
        }
        self.joined.push_back(key);
        self.counters.joined += 1;
        let world_from_camera = p.geometry.world_from_camera;
        Ok(Joined { keyframe: p.geometry, world_from_camera, key })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::keyframe::KeyframeGeometry;
    use ipc_types::geometry::{Intrinsics, PinholeCamera};

    fn geom() -> SharedKeyframe {
        SharedKeyframe::new(KeyframeGeometry {
            keyframe_index: 0,
            camera: PinholeCamera {
                intrinsics: Intrinsics { fx_px: 50.0, fy_px: 50.0, cx_px: 31.5, cy_px: 23.5 },
                width_px: 64,
                height_px: 48,
            },
            world_from_camera: WorldFromCamera::from_parts([0.0; 3], [0.0, 0.0, 0.0, 1.0]),
            depth_m_per_unit: 0.001,
            depth: crate::images::DepthImage::from_pixel(64, 48, image::Luma([1000])),
            color: crate::images::empty(),
            encoded: Default::default(),
        })
    }

    fn det(frame_id: u64) -> DetectionHeader {
        DetectionHeader {
            frame_id,
            stream_id: 1,
            query_set_version: 2,
            mask_width_px: 32,
            mask_height_px: 24,
            mask_count: 3,
            ..DetectionHeader::default()
        }
    }

    #[test]
    fn joins_once_and_counts_every_kind_of_mismatch() {
        let t0 = Instant::now();
        let mut j = Join::new(JoinConfig { max_pending: 2, ..JoinConfig::default() });
        j.add_keyframe(1, 10, geom(), t0);
        j.add_keyframe(1, 11, geom(), t0);
        let len = 32 * 24 * 3;
        assert!(j.on_detection(&det(10), len, 2, 3, t0).is_ok());
        assert_eq!(j.on_detection(&det(10), len, 2, 3, t0).err(), Some(JoinReject::Duplicate));
        assert_eq!(j.on_detection(&det(11), len, 3, 3, t0).err(), Some(JoinReject::QueryVersion));
        assert_eq!(j.on_detection(&det(11), len, 2, 4, t0).err(), Some(JoinReject::MaskCount));
        assert_eq!(j.on_detection(&det(11), len - 1, 2, 3, t0).err(), Some(JoinReject::Size));
        let big = DetectionHeader { mask_width_px: 128, mask_height_px: 96, ..det(11) };
        assert_eq!(j.on_detection(&big, 128 * 96 * 3, 2, 3, t0).err(), Some(JoinReject::Size));
        assert_eq!(j.on_detection(&det(99), len, 2, 3, t0).err(), Some(JoinReject::Unmatched));
        let bad = DetectionHeader { layout_version: 9, ..det(11) };
        assert_eq!(j.on_detection(&bad, len, 2, 3, t0).err(), Some(JoinReject::Format));
        // Bounds: a third keyframe evicts the oldest; a late one expires.
        j.add_keyframe(1, 12, geom(), t0);
        j.add_keyframe(1, 13, geom(), t0);
        assert_eq!(j.counters.evicted, 1);
        assert_eq!(j.on_detection(&det(11), len, 2, 3, t0).err(), Some(JoinReject::Unmatched));
        j.expire(t0 + Duration::from_secs(6));
        assert_eq!(j.counters.expired, 2);
        assert!(j.is_empty());
        assert_eq!(j.counters.joined, 1);
        assert_eq!(j.counters.rejected.iter().sum::<u64>(), 8);
    }
}
