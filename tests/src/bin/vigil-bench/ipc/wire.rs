//! What the `ipc` benchmark sends, identically on both transports: a [`FrameHeader`] plus a
//! payload, and how the socket transport frames it as bytes.
//!
//! Socket message: `u64` little-endian length of what follows, then the header's exact
//! in-memory bytes (`repr(C)`, native endian, the bytes iceoryx2 carries as its user header),
//! then the payload. The header is encoded field by field at its `offset_of!` positions, which
//! reproduces the `repr(C)` image without `unsafe` (the layout has no padding; a test proves the
//! bytes equal).

use core::mem::{offset_of, size_of};

use ipc_types::{FrameHeader, FrameLayout};

/// Bytes of the header image.
pub const HEADER_BYTES: usize = size_of::<FrameHeader>();
/// Bytes of the socket length prefix.
pub const PREFIX_BYTES: usize = size_of::<u64>();
/// Offset of `frame_id` in a socket message (prefix included).
pub const FRAME_ID_AT: usize = PREFIX_BYTES + offset_of!(FrameHeader, frame_id);
/// Offset of `stamp_ns` in a socket message (prefix included).
pub const STAMP_AT: usize = PREFIX_BYTES + offset_of!(FrameHeader, stamp_ns);
/// Every how many messages a receiver spot-checks payload bytes (after its timestamp).
pub const CHECK_EVERY: usize = 100;
/// Stride of the payload spot check (prime, so it walks across cache lines and pages).
const CHECK_STRIDE: usize = 4093;

/// The header a message of `bytes` carries: a real 640×480 / 1280×960 frame layout where there
/// is one, else the whole payload announced as color bytes.
pub fn header_for(bytes: usize, layout: Option<FrameLayout>, stream_id: u64) -> FrameHeader {
    let mut h = FrameHeader { stream_id, ..FrameHeader::default() };
    match layout {
        Some(layout) => layout.apply(&mut h),
        None => h.color_len_bytes = bytes as u64,
    }
    h
}

/// Payload bytes the header announces.
pub fn announced_len(h: &FrameHeader) -> u64 {
    h.color_len_bytes.saturating_add(h.depth_len_bytes)
}

/// The payload pattern (byte `i` is `i mod 251`), so receivers can spot-check content.
pub fn payload(bytes: usize) -> Vec<u8> {
    (0..bytes).map(|i| (i % 251) as u8).collect()
}

/// Spot-checks `payload` against [`payload`]'s pattern at a stride and at the last byte.
pub fn spot_check(payload: &[u8]) -> bool {
    let ok = |i: usize| payload[i] == (i % 251) as u8;
    (0..payload.len()).step_by(CHECK_STRIDE).all(ok) && payload.len().checked_sub(1).is_none_or(ok)
}

/// The `repr(C)` byte image of `h` (what shared memory holds), without `unsafe`.
pub fn encode_header(h: &FrameHeader) -> [u8; HEADER_BYTES] {
    let mut out = [0u8; HEADER_BYTES];
    let mut put = |at: usize, bytes: &[u8]| out[at..at + bytes.len()].copy_from_slice(bytes);
    macro_rules! field {
        ($f:ident) => {
            put(offset_of!(FrameHeader, $f), &h.$f.to_ne_bytes())
        };
    }
    field!(layout_version);
    field!(color_format);
    field!(frame_id);
    field!(stream_id);
    field!(run_id);
    field!(stamp_ns);
    field!(width_px);
    field!(height_px);
    field!(depth_format);
    field!(payload_crc32);
    field!(depth_m_per_unit);
    field!(fx_px);
    field!(fy_px);
    field!(cx_px);
    field!(cy_px);
    for (i, v) in h.world_from_camera_translation_m.iter().enumerate() {
        put(offset_of!(FrameHeader, world_from_camera_translation_m) + 8 * i, &v.to_ne_bytes());
    }
    for (i, v) in h.world_from_camera_quat_xyzw.iter().enumerate() {
        put(offset_of!(FrameHeader, world_from_camera_quat_xyzw) + 8 * i, &v.to_ne_bytes());
    }
    field!(color_offset_bytes);
    field!(color_len_bytes);
    field!(depth_offset_bytes);
    field!(depth_len_bytes);
    out
}

/// Reads a native-endian `u64` at `at`; `None` when out of bounds.
pub fn u64_at(buf: &[u8], at: usize) -> Option<u64> {
    let bytes: [u8; 8] = buf.get(at..at + 8)?.try_into().ok()?;
    Some(u64::from_ne_bytes(bytes))
}

/// Writes a native-endian `u64` at `at` (panics out of bounds: offsets are constants).
pub fn put_u64(buf: &mut [u8], at: usize, v: u64) {
    buf[at..at + 8].copy_from_slice(&v.to_ne_bytes());
}

/// The fields a socket receiver needs from a header image.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HeaderView {
    /// `frame_id`.
    pub frame_id: u64,
    /// `stamp_ns`.
    pub stamp_ns: u64,
    /// `color_len_bytes + depth_len_bytes`.
    pub announced_len: u64,
}

/// Decodes the fields a receiver checks from a header image.
pub fn view_header(header: &[u8]) -> Option<HeaderView> {
    let color = u64_at(header, offset_of!(FrameHeader, color_len_bytes))?;
    let depth = u64_at(header, offset_of!(FrameHeader, depth_len_bytes))?;
    Some(HeaderView {
        frame_id: u64_at(header, offset_of!(FrameHeader, frame_id))?,
        stamp_ns: u64_at(header, offset_of!(FrameHeader, stamp_ns))?,
        announced_len: color.saturating_add(depth),
    })
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    #[test]
    fn encoded_header_is_the_repr_c_image() {
        let mut h = header_for(640 * 480 * 5, Some(FrameLayout { width_px: 640, height_px: 480 }), 77);
        h.frame_id = 0x0102_0304_0506_0708;
        h.stamp_ns = 123_456_789;
        h.fx_px = 525.0;
        h.world_from_camera_translation_m = [1.0, -2.0, 3.5];
        h.world_from_camera_quat_xyzw = [0.1, 0.2, 0.3, 0.9];
        h.payload_crc32 = 0xdead_beef;
        // SAFETY: FrameHeader is repr(C) plain old data without padding (184 bytes, asserted in
        // ipc_types); reading its bytes is exactly what shared memory exposes.
        let image =
            unsafe { core::slice::from_raw_parts((&h as *const FrameHeader).cast::<u8>(), HEADER_BYTES) };
        assert_eq!(&encode_header(&h)[..], image);
        let v = view_header(&encode_header(&h)).unwrap();
        assert_eq!(v, HeaderView { frame_id: h.frame_id, stamp_ns: 123_456_789, announced_len: 1_536_000 });
    }

    #[test]
    fn small_case_announces_its_length_and_pattern_checks() {
        let h = header_for(4096, None, 1);
        assert_eq!(announced_len(&h), 4096);
        let mut p = payload(10_000);
        assert!(spot_check(&p));
        assert!(spot_check(&[]));
        p[4093] ^= 1;
        assert!(!spot_check(&p));
    }
}
