//! Evidence composition (paper §3.4, Figure 4): the baseline view on the left, the current view
//! on the right, a blue box around the cluster on the right; encoded as JPEG for the VLM, the
//! recorder and the operator.

use std::ops::Deref;

use image::{ImageBuffer, Rgb};

use crate::codec::{CodecError, encode_jpeg};
use crate::images::ColorImage;

/// Box colour (pure blue, as the paper's prompt says).
pub const BOX_RGB: [u8; 3] = [0, 0, 255];

/// Side by side, `baseline | current` (owned or borrowed images), with the box `u0, v0, u1, v1`
/// (current-image pixels) drawn `thickness` pixels wide on the right half. The shorter image
/// leaves black below it.
pub fn compose<A, B>(
    baseline: &ImageBuffer<Rgb<u8>, A>,
    current: &ImageBuffer<Rgb<u8>, B>,
    box_px: [u32; 4],
    thickness: u32,
) -> ColorImage
where
    A: Deref<Target = [u8]>,
    B: Deref<Target = [u8]>,
{
    let (bw, bh) = baseline.dimensions();
    let (cw, ch) = current.dimensions();
    let mut out = ColorImage::new(bw + cw, bh.max(ch));
    image::imageops::replace(&mut out, baseline, 0, 0);
    image::imageops::replace(&mut out, current, i64::from(bw), 0);
    if cw == 0 || ch == 0 {
        return out;
    }
    let [u0, v0, u1, v1] = box_px;
    let (u0, u1) = (u0.min(cw - 1), u1.min(cw - 1));
    let (v0, v1) = (v0.min(ch - 1), v1.min(ch - 1));
    let mut put = |u: u32, v: u32| {
        if let Some(px) = out.get_pixel_mut_checked(bw + u, v) {
            *px = Rgb(BOX_RGB);
        }
    };
    for t in 0..thickness.max(1) {
        for u in u0..=u1 {
            put(u, (v0 + t).min(v1));
            put(u, v1.saturating_sub(t).max(v0));
        }
        for v in v0..=v1 {
            put((u0 + t).min(u1), v);
            put(u1.saturating_sub(t).max(u0), v);
        }
    }
    out
}

/// [`compose`] encoded as JPEG.
pub fn compose_jpeg<A, B>(
    baseline: &ImageBuffer<Rgb<u8>, A>,
    current: &ImageBuffer<Rgb<u8>, B>,
    box_px: [u32; 4],
    quality: u8,
) -> Result<Vec<u8>, CodecError>
where
    A: Deref<Target = [u8]>,
    B: Deref<Target = [u8]>,
{
    encode_jpeg(&compose(baseline, current, box_px, 3), quality)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn baseline_left_current_right_blue_box_on_the_right() {
        let a = ColorImage::from_pixel(8, 6, Rgb([10; 3]));
        let b = ColorImage::from_pixel(8, 6, Rgb([200; 3]));
        let out = compose(&a, &b, [2, 1, 5, 4], 1);
        assert_eq!(out.dimensions(), (16, 6));
        let px = |u: u32, v: u32| out.get_pixel(u, v).0;
        assert_eq!(px(0, 0), [10, 10, 10]);
        assert_eq!(px(8, 0), [200, 200, 200]);
        assert_eq!(px(8 + 2, 1), BOX_RGB);
        assert_eq!(px(8 + 5, 4), BOX_RGB);
        assert_eq!(px(8 + 3, 2), [200, 200, 200]); // inside the box: untouched
        assert_eq!(px(2, 1), [10, 10, 10]); // no box on the baseline half
    }

    /// A taller baseline leaves black under the current image; a box past the image is clipped
    /// to its edge, never drawn on the baseline half or out of bounds.
    #[test]
    fn images_of_different_sizes_and_a_box_past_the_edge() {
        let a = ColorImage::from_pixel(4, 6, Rgb([10; 3]));
        let b = ColorImage::from_pixel(5, 3, Rgb([200; 3]));
        let out = compose(&a, &b, [3, 1, 99, 99], 1);
        assert_eq!(out.dimensions(), (9, 6));
        assert_eq!(out.get_pixel(4, 5).0, [0, 0, 0]);
        assert_eq!(out.get_pixel(3, 5).0, [10, 10, 10]);
        assert_eq!(out.get_pixel(4 + 4, 2).0, BOX_RGB);
        assert_eq!(out.get_pixel(4 + 3, 1).0, BOX_RGB);
        assert_eq!(out.get_pixel(4 + 2, 1).0, [200, 200, 200]);
        let empty = compose(&a, &ColorImage::new(0, 0), [0, 0, 1, 1], 3);
        assert_eq!(empty.dimensions(), (4, 6));
    }
}
