//! The agent's one image type: the `image` crate's [`ImageBuffer`], row-major and tightly
//! packed. A keyframe's colour is a [`ColorImage`] (RGB8) and its depth a [`DepthImage`]
//! (16-bit sensor units, 0 = no reading); the archive, the evidence composition, the recorder,
//! registration and the codecs all take and give these, so no stage keeps its own "pixels plus
//! width plus height" struct. A buffer of any `Deref<Target = [T]>` container is a borrowed
//! view ([`ColorView`], [`DepthView`]) of the same type family, and every buffer derefs to its
//! pixel slice for the per-pixel loops that index rows themselves.
//!
//! It exists apart from [`crate::codec`] because the types are used by stages that never
//! encode anything (fusion, the change filter's samplers).

use image::{ImageBuffer, Luma, Rgb};

/// RGB8 colour, `width × height × 3` bytes.
pub type ColorImage = image::RgbImage;

/// 8-bit luma (registration's feature extractor reads it).
pub type GrayImage = image::GrayImage;

/// 16-bit depth in sensor units (metres per unit travel beside it), `width × height` samples.
pub type DepthImage = ImageBuffer<Luma<u16>, Vec<u16>>;

/// A borrowed RGB8 image.
pub type ColorView<'a> = ImageBuffer<Rgb<u8>, &'a [u8]>;

/// A borrowed 16-bit depth image.
pub type DepthView<'a> = ImageBuffer<Luma<u16>, &'a [u16]>;

/// An image with no pixels (a keyframe kept without colour, a region that was not there).
pub fn empty<P: image::Pixel>() -> ImageBuffer<P, Vec<P::Subpixel>> {
    ImageBuffer::new(0, 0)
}

/// A depth image from little-endian 16-bit samples (the shared-memory frame's layout); `None`
/// when `bytes` is not exactly `width × height × 2` long.
pub fn depth_from_le_bytes(bytes: &[u8], width: u32, height: u32) -> Option<DepthImage> {
    if bytes.len() != width as usize * height as usize * 2 {
        return None;
    }
    let units = bytes.chunks_exact(2).map(|b| u16::from_le_bytes([b[0], b[1]])).collect();
    DepthImage::from_raw(width, height, units)
}

/// 8-bit luma of an RGB8 image (BT.601 weights in fixed point, the weights registration's
/// vocabulary was trained with; `image`'s own conversion uses Rec. 709 and would move every
/// feature).
pub fn to_gray<C: std::ops::Deref<Target = [u8]>>(rgb: &ImageBuffer<Rgb<u8>, C>) -> GrayImage {
    let gray = rgb
        .chunks_exact(3)
        .map(|c| ((u32::from(c[0]) * 77 + u32::from(c[1]) * 150 + u32::from(c[2]) * 29) >> 8) as u8)
        .collect();
    GrayImage::from_raw(rgb.width(), rgb.height(), gray).unwrap_or_else(empty)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_from_le_bytes_reads_the_frame_layout_and_refuses_a_wrong_length() {
        let d = depth_from_le_bytes(&[0x34, 0x12, 0xff, 0x00], 2, 1).unwrap();
        assert_eq!(d.as_raw(), &vec![0x1234, 0x00ff]);
        assert_eq!(d.get_pixel(1, 0).0, [0x00ff]);
        assert!(depth_from_le_bytes(&[0; 3], 2, 1).is_none());
        assert!(depth_from_le_bytes(&[0; 6], 2, 1).is_none());
    }

    #[test]
    fn gray_uses_bt601_weights_on_owned_and_borrowed_images() {
        let rgb = ColorImage::from_raw(2, 1, vec![255, 0, 0, 10, 200, 30]).unwrap();
        let g = to_gray(&rgb);
        assert_eq!(g.as_raw(), &vec![((255 * 77) >> 8) as u8, ((10 * 77 + 200 * 150 + 30 * 29) >> 8) as u8]);
        let v = ColorView::from_raw(2, 1, rgb.as_raw().as_slice()).unwrap();
        assert_eq!(to_gray(&v), g);
        assert_eq!(empty::<Rgb<u8>>().len(), 0);
    }
}
