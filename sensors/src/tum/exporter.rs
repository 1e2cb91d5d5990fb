//! [`export()`]: writes frames of any [`FrameSource`] as a TUM RGB-D sequence directory, so a
//! synthetic run can be looked at, shared and evaluated with the standard tools, and so the
//! reader has a generator to be tested against. The choices (which pose, what precision,
//! write order) are documented on the function.

use std::path::{Path, PathBuf};

use png::{BitDepth, ColorType, Compression};
use tracing::{debug, info};

use super::format::format_stamp;
use super::{CAMERA, DEPTH_LIST, DEPTH_UNITS_PER_M, GROUNDTRUTH, RGB_LIST, TumError};
use crate::source::{FrameSource, Intrinsics};

/// What [`export()`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct ExportSummary {
    /// The sequence directory.
    pub dir: PathBuf,
    /// Frames written.
    pub frames_written: u64,
    /// Image width, pixels.
    pub width_px: u32,
    /// Image height, pixels.
    pub height_px: u32,
    /// The camera model written to `camera.txt`.
    pub intrinsics: Intrinsics,
    /// Whether `groundtruth.txt` holds the source's true poses (simulated sources) rather
    /// than the header poses.
    pub true_poses: bool,
    /// Stamp of the first frame as written (microsecond resolution), nanoseconds.
    pub first_stamp_ns: u64,
    /// Stamp of the last frame as written, nanoseconds.
    pub last_stamp_ns: u64,
}

impl ExportSummary {
    /// The one-line JSON summary `vigil-sensor export-tum` prints on stdout.
    pub fn to_json(&self) -> String {
        serde_json::json!({
            "dir": self.dir.display().to_string(),
            "frames_written": self.frames_written,
            "width_px": self.width_px,
            "height_px": self.height_px,
            "fx_px": self.intrinsics.fx_px,
            "fy_px": self.intrinsics.fy_px,
            "cx_px": self.intrinsics.cx_px,
            "cy_px": self.intrinsics.cy_px,
            "true_poses": self.true_poses,
            "first_stamp_ns": self.first_stamp_ns,
            "last_stamp_ns": self.last_stamp_ns,
        })
        .to_string()
    }
}

fn header(what: &str, columns: &str) -> String {
    format!("# {what}\n# file: 'vigil tum export'\n# {columns}\n")
}

fn write_file(file: &Path, contents: &[u8]) -> Result<(), TumError> {
    std::fs::write(file, contents).map_err(|source| TumError::Io { file: file.to_owned(), source })
}

/// Encodes a PNG into `buf` (reused across frames) and writes it to `file`.
fn write_png(
    file: &Path,
    size_px: (u32, u32),
    kind: (ColorType, BitDepth),
    pixels: &[u8],
    buf: &mut Vec<u8>,
) -> Result<(), TumError> {
    let encode_error = |source| TumError::PngEncode { file: file.to_owned(), source };
    buf.clear();
    let mut encoder = png::Encoder::new(&mut *buf, size_px.0, size_px.1);
    encoder.set_color(kind.0);
    encoder.set_depth(kind.1);
    encoder.set_compression(Compression::Fast);
    let mut writer = encoder.write_header().map_err(encode_error)?;
    writer.write_image_data(pixels).map_err(encode_error)?;
    writer.finish().map_err(encode_error)?;
    write_file(file, buf)
}

/// Converts little-endian source depth units to big-endian TUM units (`depth_factor` TUM
/// units per source unit), rounding; 0 stays 0 (no measurement), values past the u16 range
/// saturate at 65535 (13.1 m).
fn convert_depth(src_le: &[u8], dst_be: &mut [u8], depth_factor: f64) {
    for (s, d) in src_le.chunks_exact(2).zip(dst_be.chunks_exact_mut(2)) {
        let units = u16::from_le_bytes([s[0], s[1]]);
        // A float-to-int `as` saturates, and the product is finite and >= 0.
        let tum = if units == 0 { 0 } else { (f64::from(units) * depth_factor).round() as u16 };
        d.copy_from_slice(&tum.to_be_bytes());
    }
}

fn fmt_f64(values: &[f64]) -> String {
    values.iter().map(|v| v.to_string()).collect::<Vec<_>>().join(" ")
}

/// Writes up to `frames` frames of `source` (0 = until the source ends: never for an endless
/// source) into `dir` as a TUM RGB-D sequence: `rgb/<stamp>.png` (RGB8), `depth/<stamp>.png`
/// (16-bit, the source's depth converted to 5000 units per metre), `rgb.txt`, `depth.txt`,
/// `groundtruth.txt` and `camera.txt`. `dir` is created if needed; files already there are
/// overwritten.
///
/// `groundtruth.txt` holds the **true** pose when the source has one ([`FrameSource::truth`],
/// simulated sources), otherwise the pose in the frame's header: for a simulated run the
/// header pose carries odometry noise, and the ground truth must be the truth an estimate is
/// evaluated against. Timestamps are written with six decimals (TUM's resolution), so stamps
/// are rounded to the microsecond; poses and intrinsics are written with the shortest decimal
/// that reads back to the same `f64`, so they survive the trip exactly. The lists and
/// `camera.txt` are written last: an export that fails half-way leaves no `rgb.txt`, and so
/// nothing a [`TumSource`](super::TumSource) would mistake for a sequence.
///
/// Fails on a source error, on an I/O error, or when a frame cannot be represented: stamps
/// that do not increase at microsecond resolution, intrinsics that differ from the first
/// frame's, a depth unit that is not a positive number, or a source that yields no frame.
pub fn export(source: &mut dyn FrameSource, dir: &Path, frames: u64) -> Result<ExportSummary, TumError> {
    let layout = source.layout();
    let size_px = (layout.width_px, layout.height_px);
    for sub in ["rgb", "depth"] {
        let d = dir.join(sub);
        std::fs::create_dir_all(&d).map_err(|source| TumError::Io { file: d, source })?;
    }
    let mut color = vec![0u8; layout.color_len()];
    let mut depth = vec![0u8; layout.depth_len()];
    let mut depth_be = vec![0u8; layout.depth_len()];
    let mut png_buf = Vec::new();
    let mut rgb_txt = header("color images", "timestamp filename");
    let mut depth_txt = header("depth maps", "timestamp filename");
    let mut gt_txt = header("ground truth trajectory", "timestamp tx ty tz qx qy qz qw");

    // (intrinsics, true poses?, first stamp) of frame 0; the last stamp written, microseconds.
    let mut first: Option<(Intrinsics, bool, u64)> = None;
    let mut last_us: Option<u64> = None;
    let mut index = 0u64;
    while frames == 0 || index < frames {
        let Some(meta) = source.next_into(&mut color, &mut depth)? else {
            break;
        };
        let true_pose = source.truth().map(|t| t.world_from_camera);
        let bad = |detail: String| TumError::Unrepresentable { index, detail };

        let us = meta.stamp_ns / 1000 + u64::from(meta.stamp_ns % 1000 >= 500);
        if let Some(prev) = last_us.filter(|&p| us <= p) {
            return Err(bad(format!(
                "stamp {} s is not after the previous frame's {} s at microsecond resolution",
                format_stamp(us * 1000),
                format_stamp(prev * 1000)
            )));
        }
        last_us = Some(us);
        let (intrinsics, truth, _) = *first.get_or_insert((meta.intrinsics, true_pose.is_some(), us * 1000));
        if meta.intrinsics != intrinsics {
            return Err(bad(format!(
                "intrinsics {:?} differ from the first frame's {intrinsics:?}; a TUM sequence has one camera model",
                meta.intrinsics
            )));
        }
        if true_pose.is_some() != truth {
            return Err(bad("the source's ground truth appeared or vanished mid-run".into()));
        }
        let depth_factor = meta.depth_m_per_unit * DEPTH_UNITS_PER_M;
        if !(depth_factor.is_finite() && depth_factor > 0.0) {
            return Err(bad(format!("depth unit {} m is not a positive number", meta.depth_m_per_unit)));
        }

        let name = format_stamp(us * 1000);
        let (rgb_rel, depth_rel) = (format!("rgb/{name}.png"), format!("depth/{name}.png"));
        write_png(&dir.join(&rgb_rel), size_px, (ColorType::Rgb, BitDepth::Eight), &color, &mut png_buf)?;
        convert_depth(&depth, &mut depth_be, depth_factor);
        write_png(
            &dir.join(&depth_rel),
            size_px,
            (ColorType::Grayscale, BitDepth::Sixteen),
            &depth_be,
            &mut png_buf,
        )?;
        let pose = true_pose.unwrap_or(meta.world_from_camera);
        rgb_txt.push_str(&format!("{name} {rgb_rel}\n"));
        depth_txt.push_str(&format!("{name} {depth_rel}\n"));
        gt_txt.push_str(&format!(
            "{name} {} {}\n",
            fmt_f64(&pose.translation_m()),
            fmt_f64(&pose.quat_xyzw())
        ));
        debug!(index, stamp = %name, "exported frame");
        index += 1;
    }

    let Some((intrinsics, true_poses, first_stamp_ns)) = first else {
        return Err(TumError::NoFrames { dir: dir.to_owned(), detail: "the source yielded no frame".into() });
    };
    let k = intrinsics;
    let camera_txt = format!(
        "# camera model (vigil): pinhole, pixels, registered color and depth\n# fx fy cx cy\n{}\n",
        fmt_f64(&[k.fx_px, k.fy_px, k.cx_px, k.cy_px])
    );
    write_file(&dir.join(CAMERA), camera_txt.as_bytes())?;
    write_file(&dir.join(GROUNDTRUTH), gt_txt.as_bytes())?;
    write_file(&dir.join(DEPTH_LIST), depth_txt.as_bytes())?;
    write_file(&dir.join(RGB_LIST), rgb_txt.as_bytes())?;
    let summary = ExportSummary {
        dir: dir.to_owned(),
        frames_written: index,
        width_px: size_px.0,
        height_px: size_px.1,
        intrinsics,
        true_poses,
        first_stamp_ns,
        last_stamp_ns: last_us.map_or(first_stamp_ns, |us| us * 1000),
    };
    info!(dir = %dir.display(), frames = index, true_poses, "exported TUM RGB-D sequence");
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_conversion_rounds_and_saturates() {
        let src: Vec<u8> =
            [0u16, 1, 1000, 13_107, 13_108, 65_535].iter().flat_map(|v| v.to_le_bytes()).collect();
        let mut dst = vec![0u8; src.len()];
        // Millimetres: 5 TUM units per mm.
        convert_depth(&src, &mut dst, 0.001 * DEPTH_UNITS_PER_M);
        let got: Vec<u16> = dst.chunks_exact(2).map(|c| u16::from_be_bytes([c[0], c[1]])).collect();
        assert_eq!(got, [0, 5, 5000, 65_535, 65_535, 65_535]);
        convert_depth(&src, &mut dst, 0.33);
        let got: Vec<u16> = dst.chunks_exact(2).map(|c| u16::from_be_bytes([c[0], c[1]])).collect();
        assert_eq!(got, [0, 0, 330, 4325, 4326, 21_627]);
    }

    #[test]
    fn poses_print_exactly() {
        let v = [0.1, -2.5e-7, 1.0 / 3.0];
        let back: Vec<f64> = fmt_f64(&v).split(' ').map(|s| s.parse().unwrap()).collect();
        assert_eq!(back, v);
        assert!(!fmt_f64(&v).contains('e'));
    }
}
