//! Tests of the TUM reader and exporter on real files: a synthetic run round-trips through a
//! sequence directory, hand-written sequences check association and interpolation, and every
//! kind of broken input gives its typed error.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use ipc_types::FrameLayout;
use png::{BitDepth, ColorType};

use super::*;
use crate::driver::{SourceSpec, open_source};
use crate::simple::{SimpleConfig, SimpleSource};
use crate::source::{FrameMeta, FrameSource, FrameTruth, Intrinsics, SourceError, WorldFromCamera};

/// A fresh directory under the system temp dir, removed on drop.
struct TempDir(PathBuf);

impl TempDir {
    fn new(name: &str) -> Self {
        static N: AtomicU64 = AtomicU64::new(0);
        let n = N.fetch_add(1, Ordering::Relaxed);
        let dir = std::env::temp_dir().join(format!("vigil-tum-{name}-{}-{n}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Self(dir)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn png_bytes(w: u32, h: u32, kind: (ColorType, BitDepth), data: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    let mut enc = png::Encoder::new(&mut out, w, h);
    enc.set_color(kind.0);
    enc.set_depth(kind.1);
    let mut wr = enc.write_header().unwrap();
    wr.write_image_data(data).unwrap();
    wr.finish().unwrap();
    out
}

const W: u32 = 8;
const H: u32 = 6;
const N: usize = (W * H) as usize;
const RGB8: (ColorType, BitDepth) = (ColorType::Rgb, BitDepth::Eight);
const GRAY16: (ColorType, BitDepth) = (ColorType::Grayscale, BitDepth::Sixteen);

fn write(path: &Path, bytes: &[u8]) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    std::fs::write(path, bytes).unwrap();
}

/// An RGB8 image whose every byte is `v`.
fn rgb_png(v: u8) -> Vec<u8> {
    png_bytes(W, H, RGB8, &[v; N * 3])
}

/// A depth image whose every pixel is `units` (big-endian in the file).
fn depth_png(units: u16) -> Vec<u8> {
    png_bytes(W, H, GRAY16, &units.to_be_bytes().repeat(N))
}

/// A hand-made sequence: rgb images `i` at `rgb_s[i]` filled with byte `i`, depth images `j`
/// at `depth_s[j]` filled with `100 + j` units, and the given ground-truth lines.
fn sequence(dir: &Path, rgb_s: &[&str], depth_s: &[&str], groundtruth: &str) {
    let mut rgb_txt = String::from("# color images\n# timestamp filename\n");
    for (i, s) in rgb_s.iter().enumerate() {
        write(&dir.join(format!("rgb/{s}.png")), &rgb_png(i as u8));
        rgb_txt += &format!("{s} rgb/{s}.png\n");
    }
    let mut depth_txt = String::from("# depth maps\n# timestamp filename\n");
    for (j, s) in depth_s.iter().enumerate() {
        write(&dir.join(format!("depth/{s}.png")), &depth_png(100 + j as u16));
        depth_txt += &format!("{s} depth/{s}.png\n");
    }
    write(&dir.join(RGB_LIST), rgb_txt.as_bytes());
    write(&dir.join(DEPTH_LIST), depth_txt.as_bytes());
    write(&dir.join(GROUNDTRUTH), format!("# ground truth trajectory\n{groundtruth}").as_bytes());
}

/// Ground truth at 100 Hz from `t0` for `n` samples, moving 1 m/s along x.
fn gt_100hz(t0: f64, n: usize) -> String {
    (0..n).map(|k| format!("{:.4} {:.4} 0 0 0 0 0 1\n", t0 + k as f64 * 0.01, k as f64 * 0.01)).collect()
}

fn buffers(layout: FrameLayout) -> (Vec<u8>, Vec<u8>) {
    (vec![0; layout.color_len()], vec![0; layout.depth_len()])
}

fn read_all(src: &mut TumSource) -> Vec<(Vec<u8>, Vec<u8>, FrameMeta)> {
    let (mut c, mut d) = buffers(src.layout());
    let mut out = Vec::new();
    while let Some(meta) = src.next_into(&mut c, &mut d).unwrap() {
        out.push((c.clone(), d.clone(), meta));
    }
    out
}

fn depth_units(d: &[u8]) -> Vec<u16> {
    d.chunks_exact(2).map(|c| u16::from_le_bytes([c[0], c[1]])).collect()
}

/// The [`TumError`] inside a [`SourceError`].
fn tum_error(e: &SourceError) -> &TumError {
    match e {
        SourceError::Dataset(inner) => inner.downcast_ref::<TumError>().unwrap(),
        other => panic!("not a dataset error: {other}"),
    }
}

fn round_us(ns: u64) -> u64 {
    (ns + 500) / 1000 * 1000
}

#[test]
fn simple_source_round_trips_through_a_tum_directory() {
    let tmp = TempDir::new("roundtrip");
    let cfg = SimpleConfig { width_px: 64, height_px: 48, frames: 0, seed: 3, fps: 30.0 };
    let mut simple = SimpleSource::new(cfg).unwrap();
    let summary = export(&mut simple, &tmp.0, 20).unwrap();
    assert_eq!((summary.frames_written, summary.width_px, summary.height_px), (20, 64, 48));
    assert_eq!(summary.intrinsics, cfg.intrinsics());
    assert!(!summary.true_poses);
    assert_eq!(summary.first_stamp_ns, round_us(simple.stamp_ns(0)));
    assert_eq!(summary.last_stamp_ns, round_us(simple.stamp_ns(19)));
    assert!(summary.to_json().contains("\"frames_written\":20"));
    assert_eq!(simple.next_index(), 20, "export reads exactly the requested frames");

    let mut tum = TumSource::open(&tmp.0).unwrap();
    assert_eq!((tum.len(), tum.skipped_without_pose(), tum.unpaired_rgb()), (20, 0, 0));
    assert_eq!(tum.layout(), FrameLayout { width_px: 64, height_px: 48 });
    assert_eq!(tum.intrinsics(), cfg.intrinsics(), "camera.txt carries the model exactly");
    let frames = read_all(&mut tum);
    assert_eq!(frames.len(), 20);
    let (mut c, mut d) = buffers(simple.layout());
    for (i, (color, depth, meta)) in frames.iter().enumerate() {
        let want = simple.render(i as u64, &mut c, &mut d).unwrap();
        assert!(color == &c, "frame {i}: color differs");
        let mm = depth_units(&d);
        assert!(mm.iter().any(|&v| v > 0));
        let tum_units: Vec<u16> = mm.iter().map(|&v| v * 5).collect();
        assert_eq!(depth_units(depth), tum_units, "frame {i}: depth");
        assert_eq!(meta.depth_m_per_unit, 0.0002);
        assert_eq!(meta.intrinsics, want.intrinsics);
        // Six decimals: stamps come back rounded to the microsecond.
        assert_eq!(meta.stamp_ns, round_us(want.stamp_ns));
        // The ground truth is sampled at the frame stamps, so no interpolation happens.
        let (a, b) = (meta.world_from_camera, want.world_from_camera);
        for k in 0..3 {
            assert!((a.translation_m()[k] - b.translation_m()[k]).abs() < 1e-9, "frame {i}: {a:?} vs {b:?}");
        }
        for k in 0..4 {
            assert!((a.quat_xyzw()[k] - b.quat_xyzw()[k]).abs() < 1e-9, "frame {i}: {a:?} vs {b:?}");
        }
    }

    // A TUM source exports too, and the copy reads back the same.
    let copy = TempDir::new("roundtrip-copy");
    let mut tum = TumSource::open(&tmp.0).unwrap();
    assert_eq!(export(&mut tum, &copy.0, 5).unwrap().frames_written, 5);
    let again = read_all(&mut TumSource::open(&copy.0).unwrap());
    assert_eq!(again.len(), 5);
    for (x, y) in again.iter().zip(&frames) {
        assert!(x.0 == y.0 && x.1 == y.1);
        assert_eq!(
            (x.2.stamp_ns, x.2.intrinsics, x.2.depth_m_per_unit),
            (y.2.stamp_ns, y.2.intrinsics, y.2.depth_m_per_unit)
        );
        let (a, b) = (x.2.world_from_camera, y.2.world_from_camera);
        assert!(a.quat_xyzw().iter().zip(b.quat_xyzw()).all(|(p, q)| (p - q).abs() < 1e-12));
        assert_eq!(a.translation_m(), b.translation_m());
    }
}

#[test]
fn exporter_writes_tum_text_files() {
    let tmp = TempDir::new("text");
    let mut simple =
        SimpleSource::new(SimpleConfig { width_px: 16, height_px: 12, frames: 2, ..Default::default() })
            .unwrap();
    // frames = 0: until the source ends.
    assert_eq!(export(&mut simple, &tmp.0, 0).unwrap().frames_written, 2);
    let rgb = std::fs::read_to_string(tmp.0.join(RGB_LIST)).unwrap();
    let lines: Vec<&str> = rgb.lines().collect();
    assert_eq!(lines[..3], ["# color images", "# file: 'vigil tum export'", "# timestamp filename"]);
    let name = format::format_stamp(simple.stamp_ns(0));
    assert_eq!(lines[3], format!("{name} rgb/{name}.png"));
    assert!(tmp.0.join(format!("depth/{name}.png")).is_file());
    let gt = std::fs::read_to_string(tmp.0.join(GROUNDTRUTH)).unwrap();
    assert!(gt.lines().nth(2).unwrap().ends_with("timestamp tx ty tz qx qy qz qw"));
    assert_eq!(gt.lines().nth(3).unwrap().split(' ').count(), 8);
    let stamp = lines[3].split(' ').next().unwrap();
    assert_eq!(stamp.split('.').nth(1).unwrap().len(), 6);
}

#[test]
fn association_pairs_jittered_depth_and_skips_missing() {
    let tmp = TempDir::new("assoc");
    let rgb = ["10.000000", "10.033000", "10.066000", "10.100000", "10.133000"];
    // Depth jittered by a few ms; none near 10.066; an extra one at the end.
    let depth = ["10.004000", "10.029000", "10.104000", "10.139000", "10.180000"];
    sequence(&tmp.0, &rgb, &depth, &gt_100hz(9.99, 30));
    let mut src = TumSource::open(&tmp.0).unwrap();
    assert_eq!((src.len(), src.unpaired_rgb(), src.skipped_without_pose()), (4, 1, 0));
    let pairs: Vec<(u64, u64)> = src.frames().iter().map(|f| (f.stamp_ns, f.depth_stamp_ns)).collect();
    let ns = |s: f64| (s * 1e9).round() as u64;
    assert_eq!(
        pairs,
        [(ns(10.0), ns(10.004)), (ns(10.033), ns(10.029)), (ns(10.1), ns(10.104)), (ns(10.133), ns(10.139))]
    );
    let frames = read_all(&mut src);
    // Each frame decoded the right files: rgb i is filled with i, depth j with 100 + j.
    let got: Vec<(u8, u16, u64)> =
        frames.iter().map(|(c, d, m)| (c[0], depth_units(d)[0], m.stamp_ns)).collect();
    assert_eq!(got, [(0, 100, ns(10.0)), (1, 101, ns(10.033)), (3, 102, ns(10.1)), (4, 103, ns(10.133))]);
    assert!(
        frames.iter().all(|(c, d, _)| c.iter().all(|&v| v == c[0])
            && depth_units(d).iter().all(|&v| v == depth_units(d)[0]))
    );

    // A tighter window pairs fewer.
    let opts = TumOptions { max_dt_s: 0.005, ..TumOptions::default() };
    assert_eq!(TumSource::open_with(&tmp.0, opts).unwrap().len(), 3);
}

#[test]
fn poses_are_interpolated_at_rgb_stamps_and_gaps_skip_frames() {
    let tmp = TempDir::new("interp");
    let h = std::f64::consts::FRAC_1_SQRT_2;
    // 40 ms apart: 0 → (1, 2, -4) and 90° about z. A 200 ms gap later on.
    let gt = format!("100.00 0 0 0 0 0 0 1\n100.04 1 2 -4 0 0 {h} {h}\n100.24 1 2 -4 0 0 {h} {h}\n");
    sequence(&tmp.0, &["100.010", "100.100", "100.300"], &["100.010", "100.100", "100.300"], &gt);
    let src = TumSource::open(&tmp.0).unwrap();
    // 100.100 lies in the 200 ms gap, 100.300 after the trajectory.
    assert_eq!((src.len(), src.skipped_without_pose()), (1, 2));
    let p = src.frames()[0].world_from_camera;
    for (got, want) in p.translation_m().iter().zip([0.25, 0.5, -1.0]) {
        assert!((got - want).abs() < 1e-12, "{p:?}");
    }
    let (s, c) = (std::f64::consts::PI / 16.0).sin_cos();
    for (got, want) in p.quat_xyzw().iter().zip([0.0, 0.0, s, c]) {
        assert!((got - want).abs() < 1e-12, "{p:?}");
    }
    // A wider allowed gap takes the middle frame too.
    let opts = TumOptions { max_pose_gap_s: 0.25, ..TumOptions::default() };
    assert_eq!(TumSource::open_with(&tmp.0, opts).unwrap().len(), 2);
}

#[test]
fn intrinsics_default_file_and_override() {
    let tmp = TempDir::new("intrinsics");
    sequence(&tmp.0, &["1.0"], &["1.0"], "1.0 0 0 0 0 0 0 1\n");
    assert_eq!(TumSource::open(&tmp.0).unwrap().intrinsics(), ROS_DEFAULT_INTRINSICS);
    write(&tmp.0.join(CAMERA), b"# fx fy cx cy\n517.3 516.5 318.6 255.3\n");
    let k = Intrinsics { fx_px: 517.3, fy_px: 516.5, cx_px: 318.6, cy_px: 255.3 };
    assert_eq!(TumSource::open(&tmp.0).unwrap().intrinsics(), k);
    let over = Intrinsics { fx_px: 1.0, ..k };
    let opts = TumOptions { intrinsics: Some(over), ..TumOptions::default() };
    assert_eq!(TumSource::open_with(&tmp.0, opts).unwrap().intrinsics(), over);
    write(&tmp.0.join(CAMERA), b"517.3 516.5\n");
    let e = TumSource::open(&tmp.0).unwrap_err();
    assert!(matches!(&e, TumError::Line { file, line: 1, .. } if file.ends_with(CAMERA)), "{e}");
    let bad = TumOptions { intrinsics: Some(Intrinsics { fx_px: f64::NAN, ..k }), ..TumOptions::default() };
    assert!(matches!(TumSource::open_with(&tmp.0, bad), Err(TumError::InvalidOptions(_))));
    let bad = TumOptions { max_dt_s: 0.0, ..TumOptions::default() };
    assert!(matches!(TumSource::open_with(&tmp.0, bad), Err(TumError::InvalidOptions(_))));
}

#[test]
fn color_images_in_other_formats_are_converted() {
    let tmp = TempDir::new("formats");
    sequence(&tmp.0, &["1.0", "2.0", "3.0", "4.0"], &["1.0", "2.0", "3.0", "4.0"], &gt_100hz(0.5, 400));
    let gray: Vec<u8> = (0..N as u8).collect();
    write(&tmp.0.join("rgb/1.0.png"), &png_bytes(W, H, (ColorType::Grayscale, BitDepth::Eight), &gray));
    let rgba: Vec<u8> = (0..N).flat_map(|i| [i as u8, 1, 2, 255]).collect();
    write(&tmp.0.join("rgb/2.0.png"), &png_bytes(W, H, (ColorType::Rgba, BitDepth::Eight), &rgba));
    let rgb16: Vec<u8> = (0..N * 3).flat_map(|i| [i as u8, 0x80]).collect();
    write(&tmp.0.join("rgb/3.0.png"), &png_bytes(W, H, (ColorType::Rgb, BitDepth::Sixteen), &rgb16));
    let ga: Vec<u8> = (0..N).flat_map(|i| [i as u8, 7]).collect();
    write(&tmp.0.join("rgb/4.0.png"), &png_bytes(W, H, (ColorType::GrayscaleAlpha, BitDepth::Eight), &ga));
    let frames = read_all(&mut TumSource::open(&tmp.0).unwrap());
    let want_gray: Vec<u8> = (0..N as u8).flat_map(|i| [i; 3]).collect();
    assert_eq!(frames[0].0, want_gray);
    assert_eq!(frames[1].0, (0..N).flat_map(|i| [i as u8, 1, 2]).collect::<Vec<_>>());
    // 16-bit samples keep their high byte.
    assert_eq!(frames[2].0, (0..N * 3).map(|i| i as u8).collect::<Vec<_>>());
    assert_eq!(frames[3].0, want_gray);
}

#[test]
fn missing_files_are_io_errors_naming_the_file() {
    let tmp = TempDir::new("missing");
    let e = TumSource::open(&tmp.0).unwrap_err();
    assert!(
        matches!(&e, TumError::Io { file, source } if file.ends_with(RGB_LIST) && source.kind() == std::io::ErrorKind::NotFound),
        "{e}"
    );
    assert!(e.to_string().contains("rgb.txt"), "{e}");
    sequence(&tmp.0, &["1.0", "2.0"], &["1.0", "2.0"], &gt_100hz(0.5, 400));
    std::fs::remove_file(tmp.0.join(GROUNDTRUTH)).unwrap();
    assert!(matches!(TumSource::open(&tmp.0), Err(TumError::Io { file, .. }) if file.ends_with(GROUNDTRUTH)));
    // A missing image shows when its frame is read; the source moves on past it.
    write(&tmp.0.join(GROUNDTRUTH), gt_100hz(0.5, 400).as_bytes());
    std::fs::remove_file(tmp.0.join("depth/1.0.png")).unwrap();
    let mut src = TumSource::open(&tmp.0).unwrap();
    let (mut c, mut d) = buffers(src.layout());
    let e = src.next_into(&mut c, &mut d).unwrap_err();
    assert!(matches!(tum_error(&e), TumError::Io { file, .. } if file.ends_with("depth/1.0.png")), "{e}");
    assert!(src.next_into(&mut c, &mut d).unwrap().is_some());
    assert!(src.next_into(&mut c, &mut d).unwrap().is_none());
    // Through the driver's builder, the same errors arrive as SourceError::Dataset.
    let spec: SourceSpec = format!("tum:{}", tmp.0.join("nope").display()).parse().unwrap();
    let e = open_source(&spec, 64, 48, 1, 0, 30.0).err().unwrap();
    assert!(matches!(tum_error(&e), TumError::Io { .. }), "{e}");
    assert!(open_source(&SourceSpec::Tum(tmp.0.clone()), 64, 48, 1, 0, 30.0).is_ok());
}

#[test]
fn malformed_lines_give_file_and_line() {
    let tmp = TempDir::new("lines");
    sequence(&tmp.0, &["1.0", "2.0"], &["1.0", "2.0"], &gt_100hz(0.5, 400));
    write(&tmp.0.join(DEPTH_LIST), b"# depth maps\n1.0 depth/1.0.png\n2.0\n");
    let e = TumSource::open(&tmp.0).unwrap_err();
    assert!(matches!(&e, TumError::Line { file, line: 3, .. } if file.ends_with(DEPTH_LIST)), "{e}");
    assert!(e.to_string().contains("depth.txt:3:"), "{e}");
    write(&tmp.0.join(DEPTH_LIST), b"1.0 depth/1.0.png\nabc depth/2.0.png\n");
    assert!(matches!(TumSource::open(&tmp.0), Err(TumError::Line { line: 2, .. })));

    sequence(&tmp.0, &["1.0", "2.0"], &["1.0", "2.0"], "1.0 0 0 0 0 0 0 1\n2.0 0 0 NaN 0 0 0 1\n");
    let e = TumSource::open(&tmp.0).unwrap_err();
    assert!(
        matches!(&e, TumError::NonFinite { file, line: 3, field: "tz" } if file.ends_with(GROUNDTRUTH)),
        "{e}"
    );
    sequence(&tmp.0, &["1.0", "2.0"], &["1.0", "2.0"], "1.0 0 0 0 0 0 0 1\n2.0 0 0 0 0 0 1\n");
    assert!(matches!(TumSource::open(&tmp.0), Err(TumError::Line { line: 3, .. })));
    write(&tmp.0.join(RGB_LIST), b"inf rgb/1.0.png\n");
    assert!(matches!(TumSource::open(&tmp.0), Err(TumError::NonFinite { line: 1, field: "timestamp", .. })));
    write(&tmp.0.join(RGB_LIST), b"1.0 rgb/1.0.png\n1.0 rgb/2.0.png\n");
    assert!(matches!(TumSource::open(&tmp.0), Err(TumError::DuplicateStamp { line: 2, .. })));
}

#[test]
fn sequences_without_frames_are_refused() {
    let tmp = TempDir::new("noframes");
    sequence(&tmp.0, &[], &["1.0"], "1.0 0 0 0 0 0 0 1\n");
    assert!(matches!(TumSource::open(&tmp.0), Err(TumError::NoFrames { .. })));
    // Nothing within 20 ms.
    sequence(&tmp.0, &["1.0"], &["1.5"], "1.0 0 0 0 0 0 0 1\n");
    let e = TumSource::open(&tmp.0).unwrap_err();
    assert!(matches!(&e, TumError::NoFrames { detail, .. } if detail.contains("no depth image")), "{e}");
    // Pairs, but all outside the ground truth.
    sequence(&tmp.0, &["1.0"], &["1.0"], "5.0 0 0 0 0 0 0 1\n");
    let e = TumSource::open(&tmp.0).unwrap_err();
    assert!(matches!(&e, TumError::NoFrames { detail, .. } if detail.contains("ground-truth")), "{e}");
}

#[test]
fn size_mismatches_name_the_file() {
    let tmp = TempDir::new("size");
    sequence(&tmp.0, &["1.0", "2.0", "3.0"], &["1.0", "2.0", "3.0"], &gt_100hz(0.5, 400));
    write(&tmp.0.join("rgb/2.0.png"), &png_bytes(W + 2, H, RGB8, &[0; (W as usize + 2) * H as usize * 3]));
    write(&tmp.0.join("depth/3.0.png"), &png_bytes(W, H - 1, GRAY16, &[0; N * 2 - W as usize * 2]));
    let mut src = TumSource::open(&tmp.0).unwrap();
    let (mut c, mut d) = buffers(src.layout());
    assert!(src.next_into(&mut c, &mut d).unwrap().is_some());
    let e = src.next_into(&mut c, &mut d).unwrap_err();
    assert!(
        matches!(tum_error(&e), TumError::SizeMismatch { file, expected_px: (8, 6), actual_px: (10, 6) } if file.ends_with("rgb/2.0.png")),
        "{e}"
    );
    assert!(e.to_string().contains("rgb/2.0.png: image is 10x6 px, the sequence is 8x6 px"), "{e}");
    let e = src.next_into(&mut c, &mut d).unwrap_err();
    assert!(
        matches!(tum_error(&e), TumError::SizeMismatch { file, .. } if file.ends_with("depth/3.0.png")),
        "{e}"
    );
    // The caller's buffers must match the layout.
    let mut src = TumSource::open(&tmp.0).unwrap();
    assert!(matches!(
        src.next_into(&mut c[1..], &mut d),
        Err(SourceError::BufferSize { buffer: "color", .. })
    ));
}

#[test]
fn broken_pngs_are_decode_errors() {
    let tmp = TempDir::new("png");
    sequence(&tmp.0, &["1.0", "2.0", "3.0", "4.0"], &["1.0", "2.0", "3.0", "4.0"], &gt_100hz(0.5, 400));
    let good = rgb_png(9);
    write(&tmp.0.join("rgb/2.0.png"), &good[..good.len() / 2]);
    write(&tmp.0.join("rgb/3.0.png"), b"not a png at all");
    let depth8 = png_bytes(W, H, (ColorType::Grayscale, BitDepth::Eight), &[1; N]);
    write(&tmp.0.join("depth/4.0.png"), &depth8);
    let mut src = TumSource::open(&tmp.0).unwrap();
    let (mut c, mut d) = buffers(src.layout());
    assert!(src.next_into(&mut c, &mut d).unwrap().is_some());
    let e = src.next_into(&mut c, &mut d).unwrap_err();
    assert!(matches!(tum_error(&e), TumError::Png { file, .. } if file.ends_with("rgb/2.0.png")), "{e}");
    let e = src.next_into(&mut c, &mut d).unwrap_err();
    assert!(matches!(tum_error(&e), TumError::Png { file, .. } if file.ends_with("rgb/3.0.png")), "{e}");
    let e = src.next_into(&mut c, &mut d).unwrap_err();
    assert!(
        matches!(tum_error(&e), TumError::UnsupportedImage { file, .. } if file.ends_with("depth/4.0.png")),
        "{e}"
    );
    // Truncated within the header: the first frame's size cannot be read when opening.
    write(&tmp.0.join("rgb/1.0.png"), &good[..12]);
    let e = TumSource::open(&tmp.0).unwrap_err();
    assert!(matches!(&e, TumError::Png { file, .. } if file.ends_with("rgb/1.0.png")), "{e}");
    // Every prefix of a valid image fails cleanly (no panic). Only the last chunk, IEND (12
    // bytes), may be missing: every pixel is there, and the decoder does not wait for it.
    for cut in (0..good.len() - 12).step_by(3) {
        write(&tmp.0.join("rgb/1.0.png"), &good[..cut]);
        if let Ok(mut src) = TumSource::open(&tmp.0) {
            assert!(src.next_into(&mut c, &mut d).is_err(), "cut at {cut}");
        }
    }
}

/// A source with scripted stamps, intrinsics and (optionally) true poses.
struct Scripted {
    metas: Vec<FrameMeta>,
    truth: Option<WorldFromCamera>,
    ids: Vec<u16>,
    next: usize,
}

impl Scripted {
    fn new(stamps_ns: &[u64], truth: Option<WorldFromCamera>) -> Self {
        let k = Intrinsics { fx_px: 5.0, fy_px: 5.0, cx_px: 3.5, cy_px: 2.5 };
        let metas = stamps_ns
            .iter()
            .enumerate()
            .map(|(i, &stamp_ns)| FrameMeta {
                stamp_ns,
                intrinsics: k,
                depth_m_per_unit: 0.001,
                world_from_camera: WorldFromCamera::from_parts([i as f64, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]),
            })
            .collect();
        Self { metas, truth, ids: vec![0; N], next: 0 }
    }
}

impl FrameSource for Scripted {
    fn layout(&self) -> FrameLayout {
        FrameLayout { width_px: W, height_px: H }
    }

    fn next_into(&mut self, color: &mut [u8], depth: &mut [u8]) -> Result<Option<FrameMeta>, SourceError> {
        let Some(meta) = self.metas.get(self.next) else { return Ok(None) };
        color.fill(self.next as u8);
        depth.fill(1);
        self.next += 1;
        Ok(Some(*meta))
    }

    fn truth(&self) -> Option<FrameTruth<'_>> {
        self.truth.map(|world_from_camera| FrameTruth { object_ids: &self.ids, world_from_camera })
    }
}

#[test]
fn export_writes_true_poses_when_the_source_has_them() {
    let tmp = TempDir::new("truth");
    let true_pose = WorldFromCamera::from_parts([7.0, 8.0, 9.0], [0.0, 1.0, 0.0, 0.0]);
    let s = export(&mut Scripted::new(&[1_000_000_000, 1_033_000_000], Some(true_pose)), &tmp.0, 10).unwrap();
    assert!(s.true_poses);
    let src = TumSource::open(&tmp.0).unwrap();
    assert!(src.frames().iter().all(|f| f.world_from_camera == true_pose));
    let s = export(&mut Scripted::new(&[1_000_000_000, 1_033_000_000], None), &tmp.0, 10).unwrap();
    assert!(!s.true_poses);
    let src = TumSource::open(&tmp.0).unwrap();
    assert_eq!(src.frames()[1].world_from_camera.translation_m(), [1.0, 0.0, 0.0]);
}

#[test]
fn export_refuses_what_the_format_cannot_hold() {
    let tmp = TempDir::new("refuse");
    // Two stamps within the same microsecond.
    let e = export(&mut Scripted::new(&[1_000_000_000, 1_000_000_400], None), &tmp.0, 0).unwrap_err();
    assert!(matches!(e, TumError::Unrepresentable { index: 1, .. }), "{e}");
    // Going back in time.
    let e = export(&mut Scripted::new(&[2_000_000_000, 1_000_000_000], None), &tmp.0, 0).unwrap_err();
    assert!(matches!(e, TumError::Unrepresentable { index: 1, .. }), "{e}");
    // Intrinsics that change.
    let mut s = Scripted::new(&[1_000_000_000, 2_000_000_000], None);
    s.metas[1].intrinsics.fx_px = 6.0;
    assert!(matches!(export(&mut s, &tmp.0, 0), Err(TumError::Unrepresentable { index: 1, .. })));
    // A depth unit that is no number.
    let mut s = Scripted::new(&[1_000_000_000], None);
    s.metas[0].depth_m_per_unit = f64::NAN;
    assert!(matches!(export(&mut s, &tmp.0, 0), Err(TumError::Unrepresentable { index: 0, .. })));
    // Nothing to write.
    assert!(matches!(export(&mut Scripted::new(&[], None), &tmp.0, 0), Err(TumError::NoFrames { .. })));
    // None of the failed exports left a sequence behind.
    assert!(!tmp.0.join(RGB_LIST).exists());
}
