//! Pixels of ROS 2 image messages into Vigil's frame buffers: colour (`rgb8`, `bgr8`, `rgba8`,
//! `bgra8`, `mono8`, JPEG, PNG) into RGB8, depth (`16UC1`/`mono16` in millimetres, `32FC1` in
//! metres, PNG and image_transport's `compressedDepth` PNG) into millimetres, and depth that is
//! not registered to the colour camera reprojected into it.
//!
//! Two kinds of failure are told apart: an encoding Vigil cannot convert is a property of the
//! topic ([`ImageError::Unsupported`]: the source stops with it); a single image whose bytes
//! are inconsistent or do not decode is a damaged message ([`ImageError::Corrupt`]: the frame
//! is skipped and counted).

use nalgebra::{Isometry3, Point3};

use super::msgs::{CompressedImage, Image};
use crate::source::Intrinsics;

/// Depth units of Vigil frames from a bag: millimetres.
pub const DEPTH_M_PER_UNIT: f64 = 0.001;

/// Why an image did not convert.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ImageError {
    /// The encoding or format cannot be converted (the whole topic is unusable).
    #[error("{0}")]
    Unsupported(String),
    /// This image is damaged (wrong data length, undecodable JPEG/PNG).
    #[error("{0}")]
    Corrupt(String),
    /// This image's size differs from the stream's.
    #[error("image is {got_w}x{got_h} px, the stream is {want_w}x{want_h} px")]
    Size {
        /// This image's width.
        got_w: u32,
        /// This image's height.
        got_h: u32,
        /// The stream's width.
        want_w: u32,
        /// The stream's height.
        want_h: u32,
    },
}

/// Raw colour encodings accepted.
pub const COLOR_ENCODINGS: [&str; 5] = ["rgb8", "bgr8", "rgba8", "bgra8", "mono8"];
/// Raw depth encodings accepted.
pub const DEPTH_ENCODINGS: [&str; 3] = ["16UC1", "mono16", "32FC1"];

/// Whether a raw encoding is a depth encoding (decides the kind of a topic).
pub fn is_depth_encoding(encoding: &str) -> bool {
    DEPTH_ENCODINGS.contains(&encoding)
}

/// Whether a compressed format is depth: image_transport's `compressedDepth`, or a `16UC1` /
/// `32FC1` source encoding.
pub fn is_depth_format(format: &str) -> bool {
    format.contains("compressedDepth") || format.starts_with("16UC1") || format.starts_with("32FC1")
}

fn bytes_per_pixel(encoding: &str) -> Option<usize> {
    Some(match encoding {
        "rgb8" | "bgr8" => 3,
        "rgba8" | "bgra8" => 4,
        "mono8" => 1,
        "16UC1" | "mono16" => 2,
        "32FC1" => 4,
        _ => return None,
    })
}

/// The rows of a raw image, checked against its step and data length.
fn rows<'a>(img: &Image<'a>) -> Result<impl Iterator<Item = &'a [u8]>, ImageError> {
    let bpp = bytes_per_pixel(&img.encoding).ok_or_else(|| {
        ImageError::Unsupported(format!(
            "encoding {:?} is not supported (colour: {}; depth: {})",
            img.encoding,
            COLOR_ENCODINGS.join(", "),
            DEPTH_ENCODINGS.join(", ")
        ))
    })?;
    let (w, h, step) = (img.width as usize, img.height as usize, img.step as usize);
    let row = w * bpp;
    if step < row || img.data.0.len() < step * h.saturating_sub(1) + row {
        return Err(ImageError::Corrupt(format!(
            "{}x{} {} image with step {} has {} bytes of data (needs {})",
            img.width,
            img.height,
            img.encoding,
            img.step,
            img.data.0.len(),
            (step * h).max(row * h)
        )));
    }
    let data = img.data.0;
    Ok((0..h).map(move |y| &data[y * step..y * step + row]))
}

fn check_size(w: u32, h: u32, want: (u32, u32)) -> Result<(), ImageError> {
    if (w, h) == want {
        Ok(())
    } else {
        Err(ImageError::Size { got_w: w, got_h: h, want_w: want.0, want_h: want.1 })
    }
}

/// Converts a raw colour image into RGB8 `out` (`want` = the stream's size).
pub fn raw_color(img: &Image<'_>, want: (u32, u32), out: &mut [u8]) -> Result<(), ImageError> {
    if is_depth_encoding(&img.encoding) {
        return Err(ImageError::Unsupported(format!(
            "encoding {:?} is depth, not colour (colour: {})",
            img.encoding,
            COLOR_ENCODINGS.join(", ")
        )));
    }
    let rows = rows(img)?;
    check_size(img.width, img.height, want)?;
    let w = img.width as usize;
    for (src, dst) in rows.zip(out.chunks_exact_mut(w * 3)) {
        let px = dst.chunks_exact_mut(3);
        match img.encoding.as_str() {
            "rgb8" => dst.copy_from_slice(src),
            "bgr8" => px.zip(src.chunks_exact(3)).for_each(|(o, p)| o.copy_from_slice(&[p[2], p[1], p[0]])),
            "rgba8" => px.zip(src.chunks_exact(4)).for_each(|(o, p)| o.copy_from_slice(&p[..3])),
            "bgra8" => px.zip(src.chunks_exact(4)).for_each(|(o, p)| o.copy_from_slice(&[p[2], p[1], p[0]])),
            _ => px.zip(src).for_each(|(o, &g)| o.fill(g)), // mono8
        }
    }
    Ok(())
}

/// Converts a raw depth image into millimetres, row-major (`out` is resized to its pixels).
/// `32FC1` metres are rounded to millimetres; NaN, infinite, non-positive and values past
/// 65.535 m become 0 (no measurement).
pub fn raw_depth(img: &Image<'_>, out: &mut Vec<u16>) -> Result<(), ImageError> {
    if !is_depth_encoding(&img.encoding) {
        return Err(ImageError::Unsupported(format!(
            "encoding {:?} is not a depth encoding (depth: {})",
            img.encoding,
            DEPTH_ENCODINGS.join(", ")
        )));
    }
    let rows = rows(img)?;
    out.clear();
    out.reserve(img.width as usize * img.height as usize);
    let be = img.is_bigendian != 0;
    for src in rows {
        if img.encoding == "32FC1" {
            out.extend(src.chunks_exact(4).map(|b| {
                let b = [b[0], b[1], b[2], b[3]];
                let m = if be { f32::from_be_bytes(b) } else { f32::from_le_bytes(b) };
                metres_to_mm(f64::from(m))
            }));
        } else {
            out.extend(src.chunks_exact(2).map(|b| {
                if be { u16::from_be_bytes([b[0], b[1]]) } else { u16::from_le_bytes([b[0], b[1]]) }
            }));
        }
    }
    Ok(())
}

fn metres_to_mm(m: f64) -> u16 {
    let mm = (m * 1000.0).round();
    if mm.is_finite() && mm > 0.0 && mm <= f64::from(u16::MAX) { mm as u16 } else { 0 }
}

/// A decoded PNG: size and 8- or 16-bit samples.
struct Png {
    width: u32,
    height: u32,
    color: png::ColorType,
    sixteen: bool,
    data: Vec<u8>,
}

fn decode_png(data: &[u8], strip16: bool) -> Result<Png, ImageError> {
    let corrupt = |e: png::DecodingError| ImageError::Corrupt(format!("PNG does not decode: {e}"));
    let mut d = png::Decoder::new(std::io::Cursor::new(data));
    let mut t = png::Transformations::EXPAND;
    if strip16 {
        t |= png::Transformations::STRIP_16;
    }
    d.set_transformations(t);
    let mut r = d.read_info().map_err(corrupt)?;
    let (width, height) = r.info().size();
    if u64::from(width) * u64::from(height) > crate::simple::MAX_PIXELS {
        return Err(ImageError::Corrupt(format!("PNG of {width}x{height} px is too large")));
    }
    let (color, bits) = r.output_color_type();
    let len = r.output_buffer_size().ok_or_else(|| ImageError::Corrupt("PNG too large".into()))?;
    let mut buf = vec![0u8; len];
    r.next_frame(&mut buf).map_err(corrupt)?;
    Ok(Png { width, height, color, sixteen: bits == png::BitDepth::Sixteen, data: buf })
}

fn jpeg_or_png(data: &[u8]) -> Option<&'static str> {
    if data.starts_with(&[0xFF, 0xD8]) {
        Some("jpeg")
    } else if data.starts_with(b"\x89PNG\r\n\x1a\n") {
        Some("png")
    } else {
        None
    }
}

/// Decodes a compressed colour image (JPEG or PNG, told by its magic bytes; the `format`
/// string only names it in errors) into RGB8 `out`.
pub fn compressed_color(
    img: &CompressedImage<'_>,
    want: (u32, u32),
    out: &mut [u8],
) -> Result<(), ImageError> {
    if is_depth_format(&img.format) {
        return Err(ImageError::Unsupported(format!(
            "compressed format {:?} is depth, not colour (colour: jpeg, png)",
            img.format
        )));
    }
    let data = img.data.0;
    match jpeg_or_png(data) {
        Some("jpeg") => {
            use zune_jpeg::zune_core::colorspace::ColorSpace;
            use zune_jpeg::zune_core::options::DecoderOptions;
            let opts = DecoderOptions::default().jpeg_set_out_colorspace(ColorSpace::RGB);
            let mut d = zune_jpeg::JpegDecoder::new_with_options(std::io::Cursor::new(data), opts);
            d.decode_headers().map_err(|e| ImageError::Corrupt(format!("JPEG does not decode: {e:?}")))?;
            let (w, h) = d.dimensions().map_or((0, 0), |(w, h)| (w as u32, h as u32));
            check_size(w, h, want)?;
            let rgb = d.decode().map_err(|e| ImageError::Corrupt(format!("JPEG does not decode: {e:?}")))?;
            if rgb.len() != out.len() {
                return Err(ImageError::Corrupt(format!("JPEG gave {} bytes for {w}x{h} RGB", rgb.len())));
            }
            out.copy_from_slice(&rgb);
            Ok(())
        }
        Some(_) => {
            let p = decode_png(data, true)?;
            check_size(p.width, p.height, want)?;
            let px = out.chunks_exact_mut(3);
            match p.color {
                png::ColorType::Rgb => out.copy_from_slice(&p.data),
                png::ColorType::Rgba => {
                    px.zip(p.data.chunks_exact(4)).for_each(|(o, s)| o.copy_from_slice(&s[..3]))
                }
                png::ColorType::Grayscale => px.zip(&p.data).for_each(|(o, &g)| o.fill(g)),
                png::ColorType::GrayscaleAlpha => {
                    px.zip(p.data.chunks_exact(2)).for_each(|(o, s)| o.fill(s[0]))
                }
                other => {
                    return Err(ImageError::Corrupt(format!("PNG colour type {other:?} after expansion")));
                }
            }
            Ok(())
        }
        None => Err(ImageError::Corrupt(format!(
            "compressed image (format {:?}) is neither JPEG nor PNG ({} bytes)",
            img.format,
            data.len()
        ))),
    }
}

/// image_transport's `compressedDepth` prefix: `int32 format` + `float32 depthParam[2]`.
const COMPRESSED_DEPTH_HEADER: usize = 12;

/// Decodes a compressed depth image into millimetres (`out` resized), returning its size:
/// a 16-bit grey PNG (plain, or after image_transport's 12-byte `compressedDepth` header) in
/// millimetres. `32FC1` `compressedDepth` (inverse-depth quantised) is refused.
pub fn compressed_depth(img: &CompressedImage<'_>, out: &mut Vec<u16>) -> Result<(u32, u32), ImageError> {
    if img.format.starts_with("32FC1") {
        return Err(ImageError::Unsupported(format!(
            "compressed depth format {:?} (inverse-depth quantised 32FC1) is not supported; record \
             16UC1 depth (millimetres), raw or with compressedDepth png",
            img.format
        )));
    }
    let mut data = img.data.0;
    if img.format.contains("compressedDepth") && jpeg_or_png(data).is_none() {
        data = data.get(COMPRESSED_DEPTH_HEADER..).unwrap_or_default();
    }
    if jpeg_or_png(data) != Some("png") {
        return Err(ImageError::Unsupported(format!(
            "compressed depth format {:?} is not a 16-bit PNG (only PNG keeps depth exact)",
            img.format
        )));
    }
    let p = decode_png(data, false)?;
    if !(p.color == png::ColorType::Grayscale && p.sixteen) {
        return Err(ImageError::Unsupported(format!(
            "compressed depth PNG is {:?} {}-bit; depth must be 16-bit grey (millimetres)",
            p.color,
            if p.sixteen { 16 } else { 8 }
        )));
    }
    out.clear();
    out.extend(p.data.chunks_exact(2).map(|b| u16::from_be_bytes([b[0], b[1]])));
    Ok((p.width, p.height))
}

/// A depth camera as seen by the colour camera, for [`reproject`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthCamera {
    /// The depth image's size.
    pub size_px: (u32, u32),
    /// Its intrinsics.
    pub intrinsics: Intrinsics,
    /// `color_from_depth`.
    pub color_from_depth: Isometry3<f64>,
}

/// Reprojects a depth image (millimetres) into the colour camera (`out` = little-endian u16
/// millimetres, the colour image's size): each depth pixel is back-projected, moved into the
/// colour frame, and splatted over the colour pixels its footprint covers, the nearest surface
/// winning. Colour pixels no depth pixel reaches stay 0 (no measurement).
pub fn reproject(
    depth_mm: &[u16],
    cam: &DepthCamera,
    color_k: &Intrinsics,
    color_size: (u32, u32),
    zbuf: &mut Vec<u16>,
    out: &mut [u8],
) {
    let (cw, ch) = (color_size.0 as usize, color_size.1 as usize);
    zbuf.clear();
    zbuf.resize(cw * ch, u16::MAX);
    let (dw, k) = (cam.size_px.0 as usize, cam.intrinsics);
    // Footprint of one depth pixel in colour pixels at equal range (half-widths).
    let (sx, sy) = (0.5 * color_k.fx_px / k.fx_px, 0.5 * color_k.fy_px / k.fy_px);
    for (i, &mm) in depth_mm.iter().enumerate() {
        if mm == 0 {
            continue;
        }
        let (u, v) = ((i % dw) as f64, (i / dw) as f64);
        let z = f64::from(mm) * DEPTH_M_PER_UNIT;
        let p_depth = Point3::new((u - k.cx_px) / k.fx_px * z, (v - k.cy_px) / k.fy_px * z, z);
        let p = cam.color_from_depth * p_depth;
        if p.z <= 0.0 {
            continue;
        }
        let zc = metres_to_mm(p.z);
        if zc == 0 {
            continue;
        }
        let (uc, vc) = (color_k.fx_px * p.x / p.z + color_k.cx_px, color_k.fy_px * p.y / p.z + color_k.cy_px);
        let scale = z / p.z;
        let (hx, hy) = ((sx * scale).max(0.5), (sy * scale).max(0.5));
        let (x0, x1) = ((uc - hx).round().max(0.0), (uc + hx).round().min(cw as f64 - 1.0));
        let (y0, y1) = ((vc - hy).round().max(0.0), (vc + hy).round().min(ch as f64 - 1.0));
        if x0 > x1 || y0 > y1 {
            continue;
        }
        for y in y0 as usize..=y1 as usize {
            for x in x0 as usize..=x1 as usize {
                let z = &mut zbuf[y * cw + x];
                *z = (*z).min(zc);
            }
        }
    }
    for (o, &z) in out.chunks_exact_mut(2).zip(zbuf.iter()) {
        o.copy_from_slice(&(if z == u16::MAX { 0 } else { z }).to_le_bytes());
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ros2::msgs::{Bytes, Header};

    fn image<'a>(encoding: &str, w: u32, h: u32, step: u32, data: &'a [u8]) -> Image<'a> {
        Image {
            header: Header::default(),
            height: h,
            width: w,
            encoding: encoding.into(),
            is_bigendian: 0,
            step,
            data: Bytes(data),
        }
    }

    #[test]
    fn colour_encodings_become_rgb8_with_padded_rows() {
        let mut out = vec![0u8; 6];
        // bgr8, one row of 2 pixels padded to 8 bytes.
        raw_color(&image("bgr8", 2, 1, 8, &[1, 2, 3, 4, 5, 6, 0, 0]), (2, 1), &mut out).unwrap();
        assert_eq!(out, [3, 2, 1, 6, 5, 4]);
        raw_color(&image("rgba8", 2, 1, 8, &[1, 2, 3, 9, 4, 5, 6, 9]), (2, 1), &mut out).unwrap();
        assert_eq!(out, [1, 2, 3, 4, 5, 6]);
        raw_color(&image("bgra8", 2, 1, 8, &[1, 2, 3, 9, 4, 5, 6, 9]), (2, 1), &mut out).unwrap();
        assert_eq!(out, [3, 2, 1, 6, 5, 4]);
        raw_color(&image("mono8", 2, 1, 2, &[7, 8]), (2, 1), &mut out).unwrap();
        assert_eq!(out, [7, 7, 7, 8, 8, 8]);
        raw_color(&image("rgb8", 2, 1, 6, &[1, 2, 3, 4, 5, 6]), (2, 1), &mut out).unwrap();
        assert_eq!(out, [1, 2, 3, 4, 5, 6]);
    }

    #[test]
    fn unknown_encodings_and_short_data_have_clear_errors() {
        let mut out = vec![0u8; 6];
        let e = raw_color(&image("yuv422", 2, 1, 4, &[0; 4]), (2, 1), &mut out).unwrap_err();
        assert_eq!(
            e.to_string(),
            "encoding \"yuv422\" is not supported (colour: rgb8, bgr8, rgba8, bgra8, mono8; depth: 16UC1, mono16, 32FC1)"
        );
        assert!(matches!(e, ImageError::Unsupported(_)));
        let e = raw_color(&image("rgb8", 2, 1, 6, &[0; 5]), (2, 1), &mut out).unwrap_err();
        assert_eq!(e.to_string(), "2x1 rgb8 image with step 6 has 5 bytes of data (needs 6)");
        assert!(matches!(e, ImageError::Corrupt(_)));
        let e = raw_color(&image("rgb8", 1, 2, 3, &[0; 6]), (2, 1), &mut out).unwrap_err();
        assert_eq!(e.to_string(), "image is 1x2 px, the stream is 2x1 px");
        let e = raw_color(&image("16UC1", 1, 1, 2, &[0; 2]), (1, 1), &mut out).unwrap_err();
        assert!(e.to_string().contains("is depth, not colour"), "{e}");
        let mut d = Vec::new();
        let e = raw_depth(&image("rgb8", 1, 1, 3, &[0; 3]), &mut d).unwrap_err();
        assert!(e.to_string().contains("not a depth encoding"), "{e}");
    }

    #[test]
    fn depth_encodings_become_millimetres() {
        let mut d = Vec::new();
        raw_depth(&image("16UC1", 2, 1, 4, &[0xe8, 0x03, 0, 0]), &mut d).unwrap();
        assert_eq!(d, [1000, 0]);
        let mut be = image("16UC1", 2, 1, 4, &[0x03, 0xe8, 0, 1]);
        be.is_bigendian = 1;
        raw_depth(&be, &mut d).unwrap();
        assert_eq!(d, [1000, 1]);
        let metres: Vec<u8> =
            [1.2344f32, f32::NAN, -1.0, 70.0, 0.0004].iter().flat_map(|m| m.to_le_bytes()).collect();
        raw_depth(&image("32FC1", 5, 1, 20, &metres), &mut d).unwrap();
        assert_eq!(d, [1234, 0, 0, 0, 0]);
    }

    fn png16(w: u32, h: u32, mm: &[u16]) -> Vec<u8> {
        let mut buf = Vec::new();
        let mut e = png::Encoder::new(&mut buf, w, h);
        e.set_color(png::ColorType::Grayscale);
        e.set_depth(png::BitDepth::Sixteen);
        let mut wr = e.write_header().unwrap();
        let be: Vec<u8> = mm.iter().flat_map(|v| v.to_be_bytes()).collect();
        wr.write_image_data(&be).unwrap();
        wr.finish().unwrap();
        buf
    }

    #[test]
    fn compressed_depth_with_and_without_the_image_transport_header() {
        let png = png16(2, 1, &[1500, 7]);
        let mut d = Vec::new();
        let plain = CompressedImage { header: Header::default(), format: "png".into(), data: Bytes(&png) };
        assert_eq!(compressed_depth(&plain, &mut d).unwrap(), (2, 1));
        assert_eq!(d, [1500, 7]);
        let mut prefixed = vec![0u8; 12];
        prefixed.extend_from_slice(&png);
        let cd = CompressedImage {
            header: Header::default(),
            format: "16UC1; compressedDepth png".into(),
            data: Bytes(&prefixed),
        };
        assert_eq!(compressed_depth(&cd, &mut d).unwrap(), (2, 1));
        let f32d = CompressedImage { format: "32FC1; compressedDepth png".into(), ..cd.clone() };
        let e = compressed_depth(&f32d, &mut d).unwrap_err();
        assert!(matches!(e, ImageError::Unsupported(_)) && e.to_string().contains("inverse-depth"), "{e}");
        let jpeg = CompressedImage { format: "jpeg".into(), data: Bytes(&[0xFF, 0xD8, 0, 0]), ..cd.clone() };
        assert!(compressed_depth(&jpeg, &mut d).unwrap_err().to_string().contains("not a 16-bit PNG"));
        // A damaged PNG is a corrupt image, not an unsupported topic.
        let cut = CompressedImage { format: "png".into(), data: Bytes(&png[..png.len() - 20]), ..cd };
        assert!(matches!(compressed_depth(&cut, &mut d), Err(ImageError::Corrupt(_))));
    }

    #[test]
    fn compressed_colour_jpeg_and_png() {
        let rgb: Vec<u8> = (0..8 * 8 * 3).map(|i| (i * 7 % 256) as u8).collect();
        let mut jpeg = Vec::new();
        jpeg_encoder::Encoder::new(&mut jpeg, 95).encode(&rgb, 8, 8, jpeg_encoder::ColorType::Rgb).unwrap();
        let mut out = vec![0u8; rgb.len()];
        let img = CompressedImage { header: Header::default(), format: "jpeg".into(), data: Bytes(&jpeg) };
        compressed_color(&img, (8, 8), &mut out).unwrap();
        let err = out.iter().zip(&rgb).map(|(a, b)| (i32::from(*a) - i32::from(*b)).abs()).max().unwrap();
        assert!(err < 60, "{err}");
        assert!(matches!(compressed_color(&img, (4, 4), &mut out), Err(ImageError::Size { .. })));
        let bad = CompressedImage { data: Bytes(b"GIF89a"), ..img.clone() };
        assert!(
            compressed_color(&bad, (8, 8), &mut out)
                .unwrap_err()
                .to_string()
                .contains("neither JPEG nor PNG")
        );
        let depthy = CompressedImage { format: "16UC1; compressedDepth png".into(), ..img };
        assert!(matches!(compressed_color(&depthy, (8, 8), &mut out), Err(ImageError::Unsupported(_))));
    }

    #[test]
    fn reprojection_moves_and_resamples_depth() {
        let k = Intrinsics { fx_px: 10.0, fy_px: 10.0, cx_px: 1.5, cy_px: 1.5 };
        // Identity extrinsic, same model: depth copies through.
        let depth = vec![1000u16; 16];
        let cam = DepthCamera { size_px: (4, 4), intrinsics: k, color_from_depth: Isometry3::identity() };
        let (mut zbuf, mut out) = (Vec::new(), vec![0u8; 32]);
        reproject(&depth, &cam, &k, (4, 4), &mut zbuf, &mut out);
        assert!(out.chunks_exact(2).all(|b| u16::from_le_bytes([b[0], b[1]]) == 1000));
        // A depth camera of half the resolution covers the whole colour image (no holes).
        let half = Intrinsics { fx_px: 5.0, fy_px: 5.0, cx_px: 0.5, cy_px: 0.5 };
        let cam = DepthCamera { size_px: (2, 2), intrinsics: half, color_from_depth: Isometry3::identity() };
        reproject(&[2000; 4], &cam, &k, (4, 4), &mut zbuf, &mut out);
        assert!(out.chunks_exact(2).all(|b| u16::from_le_bytes([b[0], b[1]]) == 2000), "{out:?}");
        // Moved 1 m back along z: everything is 1 m further.
        let cam = DepthCamera {
            size_px: (4, 4),
            intrinsics: k,
            color_from_depth: Isometry3::translation(0.0, 0.0, 1.0),
        };
        reproject(&depth, &cam, &k, (4, 4), &mut zbuf, &mut out);
        let centre = u16::from_le_bytes([out[2 * 5], out[2 * 5 + 1]]);
        assert_eq!(centre, 2000);
    }
}
