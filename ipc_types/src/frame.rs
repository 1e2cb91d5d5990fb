//! `FrameHeader`: the iceoryx2 user header of one RGB-D frame on the `frames` service.
//!
//! The payload is a `[u8]` slice: color (RGB8, row-major, tightly packed, `width*height*3`
//! bytes) followed by depth (u16 little-endian, row-major, `width*height*2` bytes, 0 = no
//! measurement). Offsets and lengths are carried explicitly so a producer may pad or reorder;
//! receivers must validate every field against the actual payload length before use.

use iceoryx2::prelude::ZeroCopySend;

use crate::LAYOUT_VERSION;

/// `FrameHeader::color_format`: 8-bit RGB, 3 bytes per pixel.
pub const COLOR_FORMAT_RGB8: u32 = 1;
/// `FrameHeader::depth_format`: unsigned 16-bit depth, `depth_m_per_unit` metres per unit.
pub const DEPTH_FORMAT_U16: u32 = 1;

/// Header of one RGB-D frame with its camera model and pose.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("vigil_FrameHeader")]
#[repr(C)]
pub struct FrameHeader {
    /// Must equal [`LAYOUT_VERSION`].
    pub layout_version: u32,
    /// Pixel format of the color image ([`COLOR_FORMAT_RGB8`]).
    pub color_format: u32,
    /// Per-stream frame counter, +1 per published frame; gaps mean lost frames.
    pub frame_id: u64,
    /// Random id of one sensor session (a restart gives a new one); frame ids restart with it.
    pub stream_id: u64,
    /// Mission run this frame belongs to, 0 when the producer does not know.
    pub run_id: u64,
    /// Capture time, nanoseconds since the Unix epoch (sensor clock).
    pub stamp_ns: u64,
    /// Image width in pixels (color and depth share it).
    pub width_px: u32,
    /// Image height in pixels.
    pub height_px: u32,
    /// Pixel format of the depth image ([`DEPTH_FORMAT_U16`]).
    pub depth_format: u32,
    /// CRC-32 (IEEE) over the color bytes followed by the depth bytes; 0 = not computed.
    pub payload_crc32: u32,
    /// Metres per depth unit (e.g. 0.001 for millimetres).
    pub depth_m_per_unit: f64,
    /// Focal length along x, pixels.
    pub fx_px: f64,
    /// Focal length along y, pixels.
    pub fy_px: f64,
    /// Principal point x, pixels from the left edge of the image.
    pub cx_px: f64,
    /// Principal point y, pixels from the top edge of the image.
    pub cy_px: f64,
    /// Translation of `world_from_camera`: the camera centre in the world frame, metres.
    pub world_from_camera_translation_m: [f64; 3],
    /// Rotation of `world_from_camera` as a unit quaternion `x, y, z, w`.
    pub world_from_camera_quat_xyzw: [f64; 4],
    /// Byte offset of the color image in the payload.
    pub color_offset_bytes: u64,
    /// Byte length of the color image.
    pub color_len_bytes: u64,
    /// Byte offset of the depth image in the payload.
    pub depth_offset_bytes: u64,
    /// Byte length of the depth image.
    pub depth_len_bytes: u64,
}

const _: () = assert!(core::mem::size_of::<FrameHeader>() == 184);
const _: () = assert!(core::mem::align_of::<FrameHeader>() == 8);

impl Default for FrameHeader {
    fn default() -> Self {
        Self {
            layout_version: LAYOUT_VERSION,
            color_format: COLOR_FORMAT_RGB8,
            frame_id: 0,
            stream_id: 0,
            run_id: 0,
            stamp_ns: 0,
            width_px: 0,
            height_px: 0,
            depth_format: DEPTH_FORMAT_U16,
            payload_crc32: 0,
            depth_m_per_unit: 0.001,
            fx_px: 0.0,
            fy_px: 0.0,
            cx_px: 0.0,
            cy_px: 0.0,
            world_from_camera_translation_m: [0.0; 3],
            world_from_camera_quat_xyzw: [0.0, 0.0, 0.0, 1.0],
            color_offset_bytes: 0,
            color_len_bytes: 0,
            depth_offset_bytes: 0,
            depth_len_bytes: 0,
        }
    }
}

/// The standard payload layout (color then depth, tightly packed) for a resolution.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameLayout {
    /// Image width, pixels.
    pub width_px: u32,
    /// Image height, pixels.
    pub height_px: u32,
}

impl FrameLayout {
    /// Bytes of the RGB8 color image.
    pub fn color_len(&self) -> usize {
        self.width_px as usize * self.height_px as usize * 3
    }
    /// Bytes of the u16 depth image.
    pub fn depth_len(&self) -> usize {
        self.width_px as usize * self.height_px as usize * 2
    }
    /// Bytes of the whole payload.
    pub fn payload_len(&self) -> usize {
        self.color_len() + self.depth_len()
    }
    /// Writes the offset/length fields of `header` for this layout.
    pub fn apply(&self, header: &mut FrameHeader) {
        header.width_px = self.width_px;
        header.height_px = self.height_px;
        header.color_offset_bytes = 0;
        header.color_len_bytes = self.color_len() as u64;
        header.depth_offset_bytes = self.color_len() as u64;
        header.depth_len_bytes = self.depth_len() as u64;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn as_bytes(h: &FrameHeader) -> &[u8] {
        // SAFETY: FrameHeader is repr(C) plain data; reading its bytes is what shared memory does.
        unsafe {
            core::slice::from_raw_parts(
                (h as *const FrameHeader).cast::<u8>(),
                core::mem::size_of::<FrameHeader>(),
            )
        }
    }

    #[test]
    fn round_trip_through_bytes() {
        let mut h = FrameHeader {
            frame_id: 42,
            stream_id: 7,
            stamp_ns: 123_456_789,
            fx_px: 525.0,
            fy_px: 525.0,
            cx_px: 319.5,
            cy_px: 239.5,
            world_from_camera_translation_m: [1.0, -2.0, 1.2],
            ..FrameHeader::default()
        };
        FrameLayout { width_px: 640, height_px: 480 }.apply(&mut h);
        let bytes = as_bytes(&h).to_vec();
        let mut back = FrameHeader::default();
        // SAFETY: same size, repr(C), every bit pattern of the source came from a valid header.
        unsafe {
            core::ptr::copy_nonoverlapping(
                bytes.as_ptr(),
                (&mut back as *mut FrameHeader).cast::<u8>(),
                bytes.len(),
            );
        }
        assert_eq!(back, h);
        assert_eq!(back.depth_offset_bytes, 640 * 480 * 3);
        assert_eq!(back.color_len_bytes + back.depth_len_bytes, 640 * 480 * 5);
    }

    #[test]
    fn type_name_is_explicit() {
        use iceoryx2::prelude::ZeroCopySend;
        // SAFETY: type_name only returns a static string.
        assert_eq!(unsafe { FrameHeader::type_name() }, "vigil_FrameHeader");
    }
}
