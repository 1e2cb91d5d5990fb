//! [`TumSource`]: a TUM RGB-D sequence directory as a [`FrameSource`].
//!
//! Everything textual (lists, trajectory, association, interpolation, the camera model) is
//! read and checked when the source is opened, so a malformed sequence fails at start-up
//! rather than minutes into a run; images are decoded lazily, one frame per
//! [`FrameSource::next_into`], straight into the caller's buffers (for RGB8 color and 16-bit
//! depth, the common case, without an intermediate copy).

use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};

use ipc_types::FrameLayout;
use png::{BitDepth, ColorType, Transformations};
use tracing::{debug, info};

use super::format::{self, ListEntry};
use super::{
    CAMERA, DEFAULT_MAX_DT_S, DEFAULT_MAX_POSE_GAP_S, DEPTH_LIST, DEPTH_UNITS_PER_M, GROUNDTRUTH, RGB_LIST,
    ROS_DEFAULT_INTRINSICS, TumError,
};
use crate::simple::MAX_PIXELS;
use crate::source::{FrameMeta, FrameSource, Intrinsics, SourceError, WorldFromCamera, check_buffers};

/// How a sequence is read; [`Default`] is TUM's conventions.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TumOptions {
    /// Largest rgb–depth timestamp difference that pairs two images (strictly less), seconds.
    pub max_dt_s: f64,
    /// Largest gap between ground-truth samples that a pose is interpolated across, seconds.
    pub max_pose_gap_s: f64,
    /// Depth units per metre ([`DEPTH_UNITS_PER_M`] for TUM; some datasets in this format use
    /// 1000).
    pub depth_units_per_m: f64,
    /// The camera model; `None` = `camera.txt` if the directory has one, else
    /// [`ROS_DEFAULT_INTRINSICS`].
    pub intrinsics: Option<Intrinsics>,
}

impl Default for TumOptions {
    fn default() -> Self {
        Self {
            max_dt_s: DEFAULT_MAX_DT_S,
            max_pose_gap_s: DEFAULT_MAX_POSE_GAP_S,
            depth_units_per_m: DEPTH_UNITS_PER_M,
            intrinsics: None,
        }
    }
}

impl TumOptions {
    fn validate(&self) -> Result<(), TumError> {
        let bad = |what: String| Err(TumError::InvalidOptions(what));
        if !(self.max_dt_s.is_finite() && self.max_dt_s > 0.0) {
            return bad(format!("max_dt_s {} must be positive", self.max_dt_s));
        }
        if !(self.max_pose_gap_s.is_finite() && self.max_pose_gap_s >= 0.0) {
            return bad(format!("max_pose_gap_s {} must be >= 0", self.max_pose_gap_s));
        }
        if !(self.depth_units_per_m.is_finite() && self.depth_units_per_m > 0.0) {
            return bad(format!("depth_units_per_m {} must be positive", self.depth_units_per_m));
        }
        if let Some(k) = self.intrinsics {
            let finite = [k.fx_px, k.fy_px, k.cx_px, k.cy_px].iter().all(|v| v.is_finite());
            if !(finite && k.fx_px > 0.0 && k.fy_px > 0.0) {
                return bad(format!("intrinsics {k:?} must be finite with positive focal lengths"));
            }
        }
        Ok(())
    }
}

/// One frame of a sequence: an associated rgb/depth pair with its interpolated pose.
#[derive(Debug, Clone, PartialEq)]
pub struct TumFrame {
    /// The rgb image's timestamp, nanoseconds since the Unix epoch.
    pub stamp_ns: u64,
    /// The depth image's timestamp (within the association window of `stamp_ns`).
    pub depth_stamp_ns: u64,
    /// The color image file.
    pub rgb_file: PathBuf,
    /// The depth image file.
    pub depth_file: PathBuf,
    /// The ground truth at `stamp_ns`.
    pub world_from_camera: WorldFromCamera,
}

/// A TUM RGB-D sequence directory as a frame source. See the [module](super) documentation.
pub struct TumSource {
    dir: PathBuf,
    frames: Vec<TumFrame>,
    next: usize,
    layout: FrameLayout,
    intrinsics: Intrinsics,
    depth_m_per_unit: f64,
    skipped_without_pose: usize,
    unpaired_rgb: usize,
    /// Decoded pixels of color images that are not RGB8 (gray, RGBA), before conversion.
    scratch: Vec<u8>,
}

impl std::fmt::Debug for TumSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TumSource")
            .field("dir", &self.dir)
            .field("frames", &self.frames.len())
            .field("next", &self.next)
            .field("layout", &self.layout)
            .field("intrinsics", &self.intrinsics)
            .finish_non_exhaustive()
    }
}

fn read_text(file: &Path) -> Result<String, TumError> {
    std::fs::read_to_string(file).map_err(|source| TumError::Io { file: file.to_owned(), source })
}

fn seconds_to_ns(s: f64) -> u64 {
    // Validated finite and >= 0 by `TumOptions::validate`; `as` saturates absurd values.
    (s * 1e9).round() as u64
}

impl TumSource {
    /// Opens a sequence with [`TumOptions::default`].
    pub fn open(dir: impl Into<PathBuf>) -> Result<Self, TumError> {
        Self::open_with(dir, TumOptions::default())
    }

    /// Opens a sequence: reads and checks the lists, the trajectory and the camera model,
    /// associates the images, interpolates the poses and reads the first color image's size.
    pub fn open_with(dir: impl Into<PathBuf>, opts: TumOptions) -> Result<Self, TumError> {
        opts.validate()?;
        let dir = dir.into();
        let (rgb_path, depth_path, gt_path) =
            (dir.join(RGB_LIST), dir.join(DEPTH_LIST), dir.join(GROUNDTRUTH));
        let rgb = format::parse_list(&read_text(&rgb_path)?, &rgb_path)?;
        let depth = format::parse_list(&read_text(&depth_path)?, &depth_path)?;
        let groundtruth = format::parse_groundtruth(&read_text(&gt_path)?, &gt_path)?;
        let intrinsics = match opts.intrinsics {
            Some(k) => k,
            None => {
                let camera_path = dir.join(CAMERA);
                match std::fs::read_to_string(&camera_path) {
                    Ok(text) => format::parse_camera(&text, &camera_path)?,
                    Err(e) if e.kind() == std::io::ErrorKind::NotFound => ROS_DEFAULT_INTRINSICS,
                    Err(source) => return Err(TumError::Io { file: camera_path, source }),
                }
            }
        };

        let no_frames = |detail: String| TumError::NoFrames { dir: dir.clone(), detail };
        if rgb.is_empty() {
            return Err(no_frames(format!("{RGB_LIST} lists no images")));
        }
        let stamps = |l: &[ListEntry]| l.iter().map(|e| e.stamp_ns).collect::<Vec<_>>();
        let pairs = format::associate(&stamps(&rgb), &stamps(&depth), seconds_to_ns(opts.max_dt_s));
        if pairs.is_empty() {
            return Err(no_frames(format!(
                "no depth image lies within {} s of an rgb image ({} rgb, {} depth)",
                opts.max_dt_s,
                rgb.len(),
                depth.len()
            )));
        }
        let max_gap_ns = seconds_to_ns(opts.max_pose_gap_s);
        let mut frames = Vec::with_capacity(pairs.len());
        let mut skipped_without_pose = 0;
        for &(i, j) in &pairs {
            let (r, d) = (&rgb[i], &depth[j]);
            match format::interpolate(&groundtruth, r.stamp_ns, max_gap_ns) {
                Some(world_from_camera) => frames.push(TumFrame {
                    stamp_ns: r.stamp_ns,
                    depth_stamp_ns: d.stamp_ns,
                    rgb_file: dir.join(&r.path),
                    depth_file: dir.join(&d.path),
                    world_from_camera,
                }),
                None => skipped_without_pose += 1,
            }
        }
        if frames.is_empty() {
            return Err(no_frames(format!(
                "none of the {} rgb/depth pairs has a ground-truth pose ({} samples; gaps over {} s \
                 are not interpolated)",
                pairs.len(),
                groundtruth.len(),
                opts.max_pose_gap_s
            )));
        }

        let first = &frames[0].rgb_file;
        let (width_px, height_px) = png_size(first)?;
        if u64::from(width_px) * u64::from(height_px) > MAX_PIXELS {
            return Err(TumError::UnsupportedImage {
                file: first.clone(),
                detail: format!("{width_px}x{height_px} px exceeds {MAX_PIXELS} pixels"),
            });
        }
        info!(
            dir = %dir.display(),
            frames = frames.len(),
            rgb = rgb.len(),
            depth = depth.len(),
            unpaired_rgb = rgb.len() - pairs.len(),
            skipped_without_pose,
            width_px,
            height_px,
            "opened TUM RGB-D sequence"
        );
        Ok(Self {
            dir,
            frames,
            next: 0,
            layout: FrameLayout { width_px, height_px },
            intrinsics,
            depth_m_per_unit: 1.0 / opts.depth_units_per_m,
            skipped_without_pose,
            unpaired_rgb: rgb.len() - pairs.len(),
            scratch: Vec::new(),
        })
    }

    /// The sequence directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The frames this source yields, in order.
    pub fn frames(&self) -> &[TumFrame] {
        &self.frames
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// Whether there are no frames (never, for an opened source).
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// Index of the frame the next [`FrameSource::next_into`] reads.
    pub fn next_index(&self) -> usize {
        self.next
    }

    /// The camera model of every frame.
    pub fn intrinsics(&self) -> Intrinsics {
        self.intrinsics
    }

    /// Metres per depth unit of every frame.
    pub fn depth_m_per_unit(&self) -> f64 {
        self.depth_m_per_unit
    }

    /// rgb/depth pairs dropped because the ground truth has no pose at their time.
    pub fn skipped_without_pose(&self) -> usize {
        self.skipped_without_pose
    }

    /// rgb images without a depth image in the association window.
    pub fn unpaired_rgb(&self) -> usize {
        self.unpaired_rgb
    }
}

impl FrameSource for TumSource {
    fn layout(&self) -> FrameLayout {
        self.layout
    }

    /// Decodes the next frame. A frame whose images fail to decode is an error, and the
    /// source moves past it: calling again reads the following frame.
    fn next_into(&mut self, color: &mut [u8], depth: &mut [u8]) -> Result<Option<FrameMeta>, SourceError> {
        check_buffers(&self.layout, color, depth)?;
        let Some(frame) = self.frames.get(self.next) else {
            return Ok(None);
        };
        self.next += 1;
        decode_color(&frame.rgb_file, self.layout, color, &mut self.scratch)?;
        decode_depth(&frame.depth_file, self.layout, depth)?;
        debug!(stamp_ns = frame.stamp_ns, file = %frame.rgb_file.display(), "read TUM frame");
        Ok(Some(FrameMeta {
            stamp_ns: frame.stamp_ns,
            intrinsics: self.intrinsics,
            depth_m_per_unit: self.depth_m_per_unit,
            world_from_camera: frame.world_from_camera,
        }))
    }
}

fn png_decoder(file: &Path) -> Result<png::Decoder<BufReader<File>>, TumError> {
    let f = File::open(file).map_err(|source| TumError::Io { file: file.to_owned(), source })?;
    Ok(png::Decoder::new(BufReader::new(f)))
}

fn png_error(file: &Path) -> impl FnOnce(png::DecodingError) -> TumError + '_ {
    move |source| TumError::Png { file: file.to_owned(), source }
}

/// Width and height from a PNG's header, without decoding pixels.
fn png_size(file: &Path) -> Result<(u32, u32), TumError> {
    let mut decoder = png_decoder(file)?;
    let info = decoder.read_header_info().map_err(png_error(file))?;
    Ok(info.size())
}

fn check_size(file: &Path, layout: FrameLayout, actual_px: (u32, u32)) -> Result<(), TumError> {
    let expected_px = (layout.width_px, layout.height_px);
    if actual_px == expected_px {
        Ok(())
    } else {
        Err(TumError::SizeMismatch { file: file.to_owned(), expected_px, actual_px })
    }
}

/// Decodes a color PNG into RGB8 `out`: straight into it for RGB images; gray, gray+alpha and
/// RGBA (alpha dropped, not composited) through `scratch`. Palettes and 16-bit samples are
/// expanded/stripped by the decoder.
fn decode_color(
    file: &Path,
    layout: FrameLayout,
    out: &mut [u8],
    scratch: &mut Vec<u8>,
) -> Result<(), TumError> {
    let mut decoder = png_decoder(file)?;
    decoder.set_transformations(Transformations::EXPAND | Transformations::STRIP_16);
    let mut reader = decoder.read_info().map_err(png_error(file))?;
    check_size(file, layout, reader.info().size())?;
    let (color_type, bits) = reader.output_color_type();
    let unsupported = || TumError::UnsupportedImage {
        file: file.to_owned(),
        detail: format!("cannot convert a {color_type:?} {}-bit image to RGB8", bits as u8),
    };
    if bits != BitDepth::Eight {
        return Err(unsupported());
    }
    if color_type == ColorType::Rgb {
        reader.next_frame(out).map_err(png_error(file))?;
        return Ok(());
    }
    let len = reader.output_buffer_size().ok_or_else(unsupported)?;
    scratch.resize(len, 0);
    reader.next_frame(scratch).map_err(png_error(file))?;
    let rgb = out.chunks_exact_mut(3);
    match color_type {
        ColorType::Grayscale => rgb.zip(scratch.iter()).for_each(|(o, &g)| o.fill(g)),
        ColorType::GrayscaleAlpha => rgb.zip(scratch.chunks_exact(2)).for_each(|(o, p)| o.fill(p[0])),
        ColorType::Rgba => rgb.zip(scratch.chunks_exact(4)).for_each(|(o, p)| o.copy_from_slice(&p[..3])),
        _ => return Err(unsupported()),
    }
    Ok(())
}

/// Decodes a 16-bit grayscale depth PNG straight into `out` as little-endian u16 (PNG stores
/// samples big-endian).
fn decode_depth(file: &Path, layout: FrameLayout, out: &mut [u8]) -> Result<(), TumError> {
    let mut reader = png_decoder(file)?.read_info().map_err(png_error(file))?;
    check_size(file, layout, reader.info().size())?;
    let (color_type, bits) = reader.output_color_type();
    if (color_type, bits) != (ColorType::Grayscale, BitDepth::Sixteen) {
        return Err(TumError::UnsupportedImage {
            file: file.to_owned(),
            detail: format!("depth must be 16-bit grayscale, found {color_type:?} {}-bit", bits as u8),
        });
    }
    reader.next_frame(out).map_err(png_error(file))?;
    for px in out.chunks_exact_mut(2) {
        px.swap(0, 1);
    }
    Ok(())
}
