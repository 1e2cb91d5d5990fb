//! Image codecs of the run archive, the recorder and the evidence, on the agent's one image
//! type ([`crate::images`]): RGB8 → JPEG (jpeg-encoder), JPEG → RGB8 and 16-bit depth ↔
//! grayscale PNG-16 through the `image` crate (zune-jpeg and png underneath). Decoders bound
//! the declared size before allocating, so a lying or corrupt file is a typed error, never a
//! huge allocation or a panic.
//!
//! JPEG is *encoded* by jpeg-encoder rather than `image`'s own encoder: `image`'s is a different
//! encoder (other quantisation and Huffman tables, no SIMD), so every archived keyframe and
//! every evidence image would change, and with them the figures that read them back.

use std::io::Cursor;
use std::ops::Deref;

use image::codecs::jpeg::JpegDecoder;
use image::codecs::png::{CompressionType, FilterType, PngDecoder, PngEncoder};
use image::{DynamicImage, ImageBuffer, ImageDecoder, Limits, Luma, Rgb};
use thiserror::Error;

/// Largest image side accepted by the decoders, pixels.
pub const MAX_SIDE_PX: u32 = 8192;

/// Why an image could not be encoded or decoded.
#[derive(Debug, Error)]
pub enum CodecError {
    /// The buffer does not match the stated size.
    #[error("{what}: buffer of {got} bytes, {want} expected for {width}×{height}")]
    Size {
        /// Which image.
        what: &'static str,
        /// Bytes given.
        got: usize,
        /// Bytes expected.
        want: usize,
        /// Width.
        width: u32,
        /// Height.
        height: u32,
    },
    /// JPEG encoding failed.
    #[error("jpeg encode: {0}")]
    JpegEncode(String),
    /// JPEG decoding failed.
    #[error("jpeg decode: {0}")]
    JpegDecode(String),
    /// PNG encoding failed.
    #[error("png encode: {0}")]
    PngEncode(String),
    /// PNG decoding failed (or is not 16-bit grayscale).
    #[error("png decode: {0}")]
    PngDecode(String),
}

use crate::images::{ColorImage, DepthImage};

fn check(what: &'static str, got: usize, width: u32, height: u32, bpp: usize) -> Result<(), CodecError> {
    let want = width as usize * height as usize * bpp;
    if width == 0 || height == 0 || width > MAX_SIDE_PX || height > MAX_SIDE_PX || got != want {
        return Err(CodecError::Size { what, got, want, width, height });
    }
    Ok(())
}

/// The decoders' bound: [`MAX_SIDE_PX`] a side, and the output image's bytes at that size.
fn limits(bytes_per_px: u64) -> Limits {
    let mut l = Limits::default();
    l.max_image_width = Some(MAX_SIDE_PX);
    l.max_image_height = Some(MAX_SIDE_PX);
    l.max_alloc = Some(u64::from(MAX_SIDE_PX).pow(2) * bytes_per_px);
    l
}

/// Encodes an RGB8 image (owned or borrowed) as a baseline JPEG of `quality` (1..=100).
pub fn encode_jpeg<C: Deref<Target = [u8]>>(
    rgb: &ImageBuffer<Rgb<u8>, C>,
    quality: u8,
) -> Result<Vec<u8>, CodecError> {
    let (width, height) = rgb.dimensions();
    check("jpeg source", rgb.len(), width, height, 3)?;
    let mut out = Vec::with_capacity(rgb.len() / 8);
    let enc = jpeg_encoder::Encoder::new(&mut out, quality.clamp(1, 100));
    enc.encode(rgb, width as u16, height as u16, jpeg_encoder::ColorType::Rgb)
        .map_err(|e| CodecError::JpegEncode(e.to_string()))?;
    Ok(out)
}

/// Decodes a JPEG into RGB8 (a grayscale JPEG is expanded to RGB).
pub fn decode_jpeg(data: &[u8]) -> Result<ColorImage, CodecError> {
    let fail = |e: image::ImageError| CodecError::JpegDecode(e.to_string());
    let mut dec = JpegDecoder::new(Cursor::new(data)).map_err(fail)?;
    dec.set_limits(limits(4)).map_err(fail)?;
    let img = DynamicImage::from_decoder(dec).map_err(fail)?.into_rgb8();
    check("decoded jpeg", img.len(), img.width(), img.height(), 3)?;
    Ok(img)
}

/// Encodes 16-bit depth units (owned or borrowed) as a grayscale PNG-16: fast deflate, adaptive
/// filters (the settings the archive has always written).
pub fn encode_png16<C: Deref<Target = [u16]>>(
    depth: &ImageBuffer<Luma<u16>, C>,
) -> Result<Vec<u8>, CodecError> {
    let (width, height) = depth.dimensions();
    check("png source", depth.len(), width, height, 1)?;
    let mut out = Vec::with_capacity(depth.len());
    let enc = PngEncoder::new_with_quality(&mut out, CompressionType::Fast, FilterType::Adaptive);
    depth.write_with_encoder(enc).map_err(|e| CodecError::PngEncode(e.to_string()))?;
    Ok(out)
}

/// Decodes a grayscale PNG-16 into depth units; any other colour type or bit depth is refused.
pub fn decode_png16(data: &[u8]) -> Result<DepthImage, CodecError> {
    let fail = |e: image::ImageError| CodecError::PngDecode(e.to_string());
    let mut dec = PngDecoder::new(Cursor::new(data)).map_err(fail)?;
    dec.set_limits(limits(2)).map_err(fail)?;
    if dec.color_type() != image::ColorType::L16 {
        return Err(CodecError::PngDecode(format!("{:?}, 16-bit grayscale expected", dec.color_type())));
    }
    match DynamicImage::from_decoder(dec).map_err(fail)? {
        DynamicImage::ImageLuma16(img) => {
            check("png header", img.len(), img.width(), img.height(), 1)?;
            Ok(img)
        }
        other => Err(CodecError::PngDecode(format!("{:?}, 16-bit grayscale expected", other.color()))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::images::DepthView;

    #[test]
    fn jpeg_and_png_round_trip_and_garbage_is_an_error() {
        let (w, h) = (64u32, 48u32);
        let rgb = ColorImage::from_fn(w, h, |u, v| Rgb([(u * 4) as u8, (v * 5) as u8, 128]));
        let jpg = encode_jpeg(&rgb, 90).unwrap();
        let back = decode_jpeg(&jpg).unwrap();
        assert_eq!(back.dimensions(), (w, h));
        let err: f64 =
            rgb.iter().zip(back.iter()).map(|(a, b)| (f64::from(*a) - f64::from(*b)).abs()).sum::<f64>()
                / 9216.0;
        assert!(err < 4.0, "mean abs error {err}");
        let depth = DepthImage::from_fn(w, h, |u, v| Luma([((v * w + u) * 13 % 65535) as u16]));
        let png = encode_png16(&depth).unwrap();
        assert_eq!(decode_png16(&png).unwrap(), depth);
        // A borrowed buffer encodes the same bytes.
        let view = DepthView::from_raw(w, h, depth.as_raw().as_slice()).unwrap();
        assert_eq!(encode_png16(&view).unwrap(), png);
        assert!(decode_jpeg(b"not a jpeg").is_err());
        assert!(decode_png16(&jpg).is_err());
        // A truncated file decodes to something or fails; it must not panic.
        let _ = decode_jpeg(&jpg[..jpg.len() / 3]);
        let _ = decode_png16(&png[..png.len() / 3]);
        assert!(matches!(encode_jpeg(&ColorImage::new(0, 0), 90), Err(CodecError::Size { .. })));
    }

    #[test]
    fn png_of_another_colour_type_is_refused_and_a_lying_size_is_bounded() {
        let mut rgb_png = Vec::new();
        ColorImage::new(4, 4).write_with_encoder(PngEncoder::new(&mut rgb_png)).unwrap();
        assert!(matches!(decode_png16(&rgb_png), Err(CodecError::PngDecode(m)) if m.contains("16-bit")));
        // An IHDR that claims 60000×60000 is refused before anything is allocated.
        let mut huge = encode_png16(&DepthImage::new(2, 2)).unwrap();
        huge[16..20].copy_from_slice(&60000u32.to_be_bytes());
        huge[20..24].copy_from_slice(&60000u32.to_be_bytes());
        assert!(decode_png16(&huge).is_err());
    }

    /// The archive's PNG bytes are those the png crate wrote before the archive moved onto
    /// `image` (same deflate and filter settings), so archived runs and their sizes stay the same.
    #[test]
    fn png16_bytes_are_those_of_the_png_crate_with_fast_compression() {
        let (w, h) = (40u32, 30u32);
        let depth = DepthImage::from_fn(w, h, |u, v| Luma([(1000 + u * 7 + v * 131) as u16]));
        let mut direct = Vec::new();
        {
            let mut enc = png::Encoder::new(&mut direct, w, h);
            enc.set_color(png::ColorType::Grayscale);
            enc.set_depth(png::BitDepth::Sixteen);
            enc.set_compression(png::Compression::Fast);
            let mut writer = enc.write_header().unwrap();
            let bytes: Vec<u8> = depth.iter().flat_map(|d| d.to_be_bytes()).collect();
            writer.write_image_data(&bytes).unwrap();
        }
        assert_eq!(encode_png16(&depth).unwrap(), direct);
    }
}
