//! `DetectionHeader`: the user header of one detector answer on the `detections` service.
//!
//! Payload: `mask_count` masks back to back, in the order of the query set named by
//! `query_set_version`, each `mask_width_px * mask_height_px` bytes, row-major,
//! u8 0..=255 meaning likelihood 0..=1. The mask may be at a reduced resolution of the frame;
//! the agent scales pixel coordinates by the ratio of sizes.

use iceoryx2::prelude::ZeroCopySend;

use crate::LAYOUT_VERSION;

/// `DetectionHeader::mask_format`: one u8 likelihood per pixel (0..=255 ↔ 0..=1).
pub const MASK_FORMAT_U8_LIKELIHOOD: u32 = 1;

/// Header of one detector answer (all query masks of one keyframe).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("vigil_DetectionHeader")]
#[repr(C)]
pub struct DetectionHeader {
    /// Must equal [`LAYOUT_VERSION`].
    pub layout_version: u32,
    /// Mask pixel format ([`MASK_FORMAT_U8_LIKELIHOOD`]).
    pub mask_format: u32,
    /// Frame id of the keyframe these masks belong to.
    pub frame_id: u64,
    /// Stream id of that keyframe (see `FrameHeader::stream_id`).
    pub stream_id: u64,
    /// Run id of that keyframe.
    pub run_id: u64,
    /// Version of the query set the masks answer; masks are in that set's order.
    pub query_set_version: u64,
    /// Time the detector finished, nanoseconds since the Unix epoch.
    pub stamp_ns: u64,
    /// Mask width, pixels.
    pub mask_width_px: u32,
    /// Mask height, pixels.
    pub mask_height_px: u32,
    /// Number of masks in the payload (one per active query).
    pub mask_count: u32,
    /// Reserved, zero.
    pub reserved: u32,
}

const _: () = assert!(core::mem::size_of::<DetectionHeader>() == 64);
const _: () = assert!(core::mem::align_of::<DetectionHeader>() == 8);

impl Default for DetectionHeader {
    fn default() -> Self {
        Self {
            layout_version: LAYOUT_VERSION,
            mask_format: MASK_FORMAT_U8_LIKELIHOOD,
            frame_id: 0,
            stream_id: 0,
            run_id: 0,
            query_set_version: 0,
            stamp_ns: 0,
            mask_width_px: 0,
            mask_height_px: 0,
            mask_count: 0,
            reserved: 0,
        }
    }
}

impl DetectionHeader {
    /// Payload bytes the header announces, `None` on overflow.
    pub fn expected_payload_len(&self) -> Option<usize> {
        (self.mask_width_px as usize)
            .checked_mul(self.mask_height_px as usize)?
            .checked_mul(self.mask_count as usize)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_len() {
        let h = DetectionHeader {
            frame_id: 9,
            query_set_version: 3,
            mask_width_px: 320,
            mask_height_px: 240,
            mask_count: 4,
            ..DetectionHeader::default()
        };
        let copy = h;
        assert_eq!(copy, h);
        assert_eq!(h.expected_payload_len(), Some(320 * 240 * 4));
        let huge =
            DetectionHeader { mask_width_px: u32::MAX, mask_height_px: u32::MAX, mask_count: u32::MAX, ..h };
        assert_eq!(huge.expected_payload_len(), None);
        // SAFETY: returns a static string.
        assert_eq!(
            unsafe { <DetectionHeader as iceoryx2::prelude::ZeroCopySend>::type_name() },
            "vigil_DetectionHeader"
        );
    }
}
