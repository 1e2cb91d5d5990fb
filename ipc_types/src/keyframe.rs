//! `KeyframeNotice`: the agent announces each frame it keeps, so the detector runs only on
//! keyframes (the paper: about 75% less detector load).

use iceoryx2::prelude::ZeroCopySend;

use crate::LAYOUT_VERSION;

/// One kept keyframe. The detector looks the frame up by (`stream_id`, `frame_id`) among the
/// frames it has buffered from the `frames` service.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("vigil_KeyframeNotice")]
#[repr(C)]
pub struct KeyframeNotice {
    /// Must equal [`LAYOUT_VERSION`].
    pub layout_version: u32,
    /// CRC-32 of the frame payload as the agent received it (see `FrameHeader::payload_crc32`).
    pub payload_crc32: u32,
    /// Frame id of the kept frame.
    pub frame_id: u64,
    /// Stream id of the kept frame.
    pub stream_id: u64,
    /// Run id the agent assigned the frame to (0 when no run is active).
    pub run_id: u64,
    /// Capture time of the frame, nanoseconds since the Unix epoch.
    pub stamp_ns: u64,
    /// Index of this keyframe in its run, starting at 0.
    pub keyframe_index: u64,
    /// Camera centre in the world frame, metres (`world_from_camera` translation).
    pub world_from_camera_translation_m: [f64; 3],
    /// `world_from_camera` rotation, unit quaternion `x, y, z, w`.
    pub world_from_camera_quat_xyzw: [f64; 4],
}

const _: () = assert!(core::mem::size_of::<KeyframeNotice>() == 104);
const _: () = assert!(core::mem::align_of::<KeyframeNotice>() == 8);

impl Default for KeyframeNotice {
    fn default() -> Self {
        Self {
            layout_version: LAYOUT_VERSION,
            payload_crc32: 0,
            frame_id: 0,
            stream_id: 0,
            run_id: 0,
            stamp_ns: 0,
            keyframe_index: 0,
            world_from_camera_translation_m: [0.0; 3],
            world_from_camera_quat_xyzw: [0.0, 0.0, 0.0, 1.0],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip() {
        let n = KeyframeNotice {
            frame_id: 5,
            keyframe_index: 2,
            payload_crc32: 0xdead_beef,
            ..Default::default()
        };
        let m = n;
        assert_eq!(m, n);
        assert_eq!(m.layout_version, LAYOUT_VERSION);
        // SAFETY: returns a static string.
        assert_eq!(unsafe { <KeyframeNotice as ZeroCopySend>::type_name() }, "vigil_KeyframeNotice");
    }
}
