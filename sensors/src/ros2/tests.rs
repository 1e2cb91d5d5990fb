//! Tests of the bag source on real MCAP files: bags written here message by message (every
//! encoding, the TF tree, and each kind of damage with the message it must give) and the
//! round trip of a synthetic run through [`export()`].

use std::collections::HashMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use mcap::records::MessageHeader;
use nalgebra::{Isometry3, Quaternion, UnitQuaternion, Vector3};

use super::msgs::{
    self, Bytes, CameraInfo, CompressedImage, Header, Image, RegionOfInterest, Time, TransformStamped,
};
use super::tf::to_transform;
use super::*;
use crate::source::{FrameMeta, FrameSource, SourceError};

/// A fresh directory under the system temp dir, removed on drop.
struct TempDir(PathBuf);

impl TempDir {
    fn new(name: &str) -> Self {
        static N: AtomicU64 = AtomicU64::new(0);
        let n = N.fetch_add(1, Ordering::Relaxed);
        let dir = std::env::temp_dir().join(format!("vigil-ros2-{name}-{}-{n}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Self(dir)
    }
    fn join(&self, p: &str) -> PathBuf {
        self.0.join(p)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Writes a bag message by message (small chunks, so truncation tests cut between chunks).
struct BagWriter {
    w: mcap::Writer<BufWriter<File>>,
    channels: HashMap<String, u16>,
    seq: u32,
}

impl BagWriter {
    fn new(path: &Path) -> Self {
        let w = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_threads(0)
            .chunk_size(Some(4096))
            .profile("ros2")
            .create(BufWriter::new(File::create(path).unwrap()))
            .unwrap();
        Self { w, channels: HashMap::new(), seq: 0 }
    }

    fn raw(&mut self, topic: &str, schema: &str, log_ns: u64, data: &[u8]) {
        let id = match self.channels.get(topic) {
            Some(&id) => id,
            None => {
                let def = msgs::definition(schema).unwrap_or_default();
                let s = self.w.add_schema(schema, "ros2msg", def.as_bytes()).unwrap();
                let id = self.w.add_channel(s, topic, "cdr", &Default::default()).unwrap();
                self.channels.insert(topic.into(), id);
                id
            }
        };
        self.seq += 1;
        let h = MessageHeader { channel_id: id, sequence: self.seq, log_time: log_ns, publish_time: log_ns };
        self.w.write_to_known_channel(&h, data).unwrap();
    }

    fn put<T: serde::Serialize>(&mut self, topic: &str, schema: &str, log_ns: u64, msg: &T) {
        self.raw(topic, schema, log_ns, &msgs::encode(msg, 1024).unwrap());
    }

    fn finish(mut self) {
        self.w.finish().unwrap();
    }
}

const W: u32 = 4;
const H: u32 = 3;
const T0: u64 = 1_000_000_000;
const DT: u64 = 33_000_000;
const CAM: &str = "cam_optical";

fn stamp(ns: u64) -> Time {
    Time::from_ns(ns).unwrap()
}

fn header(ns: u64, frame: &str) -> Header {
    Header { stamp: stamp(ns), frame_id: frame.into() }
}

fn info(ns: u64, frame: &str, size: (u32, u32), d: &[f64]) -> CameraInfo {
    CameraInfo {
        header: header(ns, frame),
        height: size.1,
        width: size.0,
        distortion_model: "plumb_bob".into(),
        d: d.to_vec(),
        k: [5.0, 0.0, 1.5, 0.0, 5.0, 1.0, 0.0, 0.0, 1.0],
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [6.0, 0.0, 1.5, 0.0, 0.0, 6.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0],
        binning_x: 0,
        binning_y: 0,
        roi: RegionOfInterest::default(),
    }
}

fn tf(parent: &str, child: &str, ns: u64, t: &Isometry3<f64>) -> TransformStamped {
    TransformStamped { header: header(ns, parent), child_frame_id: child.into(), transform: to_transform(t) }
}

fn optical() -> Isometry3<f64> {
    Isometry3::from_parts(
        nalgebra::Translation3::new(0.0, 0.0, 0.5),
        UnitQuaternion::from_quaternion(Quaternion::new(0.5, -0.5, 0.5, -0.5)),
    )
}

/// What a test bag holds; [`Spec::default`] is a clean registered RGB-D bag with TF.
#[derive(Clone)]
struct Spec {
    n: usize,
    color_encoding: &'static str,
    depth_encoding: &'static str,
    depth_frame: &'static str,
    depth_size: (u32, u32),
    depth_info: bool,
    camera_info: bool,
    distortion: Vec<f64>,
    /// Frames whose `/tf` message is left out.
    skip_tf: Vec<usize>,
    /// Frame whose colour image is written with the previous frame's stamp minus 1 ms.
    backwards: Option<usize>,
    /// Frame whose colour image has too few bytes.
    short_color: Option<usize>,
    /// Static TF between the depth and colour frames.
    depth_extrinsic: bool,
    /// Odometry poses (`/odom`) instead of `/tf`.
    odometry: bool,
}

impl Default for Spec {
    fn default() -> Self {
        Self {
            n: 10,
            color_encoding: "rgb8",
            depth_encoding: "16UC1",
            depth_frame: CAM,
            depth_size: (W, H),
            depth_info: true,
            camera_info: true,
            distortion: vec![0.0; 5],
            skip_tf: vec![],
            backwards: None,
            short_color: None,
            depth_extrinsic: false,
            odometry: false,
        }
    }
}

fn odom_from_base(i: usize) -> Isometry3<f64> {
    Isometry3::new(Vector3::new(0.1 * i as f64, 0.0, 0.0), Vector3::new(0.0, 0.0, 0.05 * i as f64))
}

fn map_from_odom() -> Isometry3<f64> {
    Isometry3::translation(1.0, 0.0, 0.0)
}

/// The pose the bag implies for frame `i` (`map → cam_optical`).
fn expected(i: usize) -> Isometry3<f64> {
    map_from_odom() * odom_from_base(i) * optical()
}

fn color_bytes(encoding: &str, i: usize) -> (Vec<u8>, u32) {
    let bpp = match encoding {
        "rgba8" | "bgra8" => 4,
        "mono8" => 1,
        _ => 3,
    };
    let px: Vec<u8> = (0..W * H * bpp).map(|k| (k as usize * 3 + i) as u8).collect();
    (px, W * bpp)
}

fn depth_bytes(encoding: &str, size: (u32, u32), i: usize) -> (Vec<u8>, u32) {
    let n = (size.0 * size.1) as usize;
    if encoding == "32FC1" {
        let d: Vec<u8> = (0..n).flat_map(|k| ((1000 + k + i) as f32 / 1000.0).to_le_bytes()).collect();
        (d, size.0 * 4)
    } else {
        let d: Vec<u8> = (0..n).flat_map(|k| ((1000 + k + i) as u16).to_le_bytes()).collect();
        (d, size.0 * 2)
    }
}

fn write_bag(path: &Path, s: &Spec) {
    let mut b = BagWriter::new(path);
    let statics = msgs::TfMessage {
        transforms: {
            let mut v = vec![tf("base_link", CAM, T0, &optical())];
            if s.depth_extrinsic {
                v.push(tf(CAM, s.depth_frame, T0, &Isometry3::translation(0.05, 0.0, 0.0)));
            }
            v
        },
    };
    b.put("/tf_static", msgs::TF_MESSAGE, T0, &statics);
    for i in 0..s.n {
        let ns = T0 + i as u64 * DT;
        if !s.skip_tf.contains(&i) {
            if s.odometry {
                #[derive(serde::Serialize)]
                struct Odom {
                    header: Header,
                    child_frame_id: String,
                    pose: msgs::Transform,
                    covariance: Vec<f64>,
                }
                let o = Odom {
                    header: header(ns, "odom"),
                    child_frame_id: "base_link".into(),
                    pose: to_transform(&odom_from_base(i)),
                    covariance: vec![0.0; 36],
                };
                b.put("/odom", msgs::ODOMETRY, ns, &o);
            } else {
                let m = msgs::TfMessage {
                    transforms: vec![
                        tf("map", "odom", ns, &map_from_odom()),
                        tf("odom", "base_link", ns, &odom_from_base(i)),
                    ],
                };
                b.put("/tf", msgs::TF_MESSAGE, ns, &m);
            }
        }
        let cns = match s.backwards {
            Some(k) if k == i => ns - DT - 1_000_000,
            _ => ns,
        };
        let (mut px, step) = color_bytes(s.color_encoding, i);
        if s.short_color == Some(i) {
            px.truncate(px.len() - 1);
        }
        let img = Image {
            header: header(cns, CAM),
            height: H,
            width: W,
            encoding: s.color_encoding.into(),
            is_bigendian: 0,
            step,
            data: Bytes(&px),
        };
        b.put("/cam/color/image_raw", msgs::IMAGE, ns, &img);
        if s.camera_info {
            b.put("/cam/color/camera_info", msgs::CAMERA_INFO, ns, &info(ns, CAM, (W, H), &s.distortion));
        }
        // Depth 2 ms after colour: within the default slop.
        let dns = ns + 2_000_000;
        let (d, step) = depth_bytes(s.depth_encoding, s.depth_size, i);
        let img = Image {
            header: header(dns, s.depth_frame),
            height: s.depth_size.1,
            width: s.depth_size.0,
            encoding: s.depth_encoding.into(),
            is_bigendian: 0,
            step,
            data: Bytes(&d),
        };
        b.put("/cam/depth/image_raw", msgs::IMAGE, dns, &img);
        if s.depth_info {
            b.put(
                "/cam/depth/camera_info",
                msgs::CAMERA_INFO,
                dns,
                &info(dns, s.depth_frame, s.depth_size, &[]),
            );
        }
    }
    b.finish();
}

/// Every frame of a source (with its metas and depth in mm), to the end.
fn drain(src: &mut Ros2Source) -> Vec<(FrameMeta, Vec<u8>, Vec<u16>)> {
    let l = src.layout();
    let mut out = Vec::new();
    loop {
        let (mut c, mut d) = (vec![0u8; l.color_len()], vec![0u8; l.depth_len()]);
        match src.next_into(&mut c, &mut d).unwrap() {
            Some(m) => {
                out.push((m, c, d.chunks_exact(2).map(|b| u16::from_le_bytes([b[0], b[1]])).collect()))
            }
            None => return out,
        }
    }
}

fn bag(name: &str, s: &Spec) -> (TempDir, PathBuf) {
    let dir = TempDir::new(name);
    let p = dir.join("bag.mcap");
    write_bag(&p, s);
    (dir, p)
}

fn open_err(p: &Path, opts: Ros2Options) -> String {
    Ros2Source::open(p, opts).unwrap_err().to_string()
}

fn close(m: &FrameMeta, want: &Isometry3<f64>) -> bool {
    let t = want.translation.vector;
    let q = want.rotation.into_inner();
    let got_q = m.world_from_camera.quat_xyzw();
    let dot = got_q[0] * q.i + got_q[1] * q.j + got_q[2] * q.k + got_q[3] * q.w;
    let dt = (Vector3::from(m.world_from_camera.translation_m()) - t).norm();
    dt < 1e-9 && (dot.abs() - 1.0).abs() < 1e-9
}

#[test]
fn a_clean_bag_gives_every_frame_with_its_tf_pose() {
    let (_d, p) = bag("clean", &Spec::default());
    let mut src = Ros2Source::open(&p, Ros2Options::default()).unwrap();
    let plan = src.plan().clone();
    assert_eq!(
        (plan.color.topic.as_str(), plan.depth.topic.as_str()),
        ("/cam/color/image_raw", "/cam/depth/image_raw")
    );
    assert_eq!(
        (plan.info_topic.as_str(), plan.fixed_frame.as_str(), plan.camera_frame.as_str()),
        ("/cam/color/camera_info", "map", CAM)
    );
    assert!(plan.unregistered.is_none());
    let frames = drain(&mut src);
    assert_eq!(frames.len(), 10);
    for (i, (m, c, d)) in frames.iter().enumerate() {
        assert_eq!(m.stamp_ns, T0 + i as u64 * DT);
        assert!(close(m, &expected(i)), "frame {i}: {:?}", m.world_from_camera);
        assert_eq!((m.intrinsics.fx_px, m.intrinsics.cx_px, m.depth_m_per_unit), (5.0, 1.5, 0.001));
        assert_eq!(c, &color_bytes("rgb8", i).0);
        assert_eq!(d[5], (1005 + i) as u16);
    }
    assert_eq!(src.counters().frames, 10);
    assert!(src.truth().is_none(), "no simulation topics, no truth");
}

#[test]
fn colour_and_depth_encodings() {
    // The first pixel's bytes are 0, 3, 6 (and 9).
    for (enc, want) in
        [("bgr8", [6u8, 3, 0]), ("rgba8", [0, 3, 6]), ("bgra8", [6, 3, 0]), ("mono8", [0, 0, 0])]
    {
        let (_d, p) =
            bag("enc", &Spec { color_encoding: enc, depth_encoding: "32FC1", n: 3, ..Spec::default() });
        let frames = drain(&mut Ros2Source::open(&p, Ros2Options::default()).unwrap());
        assert_eq!(frames.len(), 3, "{enc}");
        assert_eq!(frames[0].1[..3], want, "{enc}");
        // 32FC1 metres → millimetres.
        assert_eq!(frames[2].2[5], 1007, "{enc}");
    }
}

#[test]
fn unknown_encodings_are_refused_naming_the_topic() {
    let (_d, p) = bag("yuv", &Spec { color_encoding: "yuv422", ..Spec::default() });
    let e = open_err(&p, Ros2Options::default());
    assert!(
        e.ends_with(
            "bag.mcap: topic /cam/color/image_raw: encoding \"yuv422\" is not supported (colour: rgb8, bgr8, rgba8, bgra8, mono8)"
        ),
        "{e}"
    );
    // A depth topic named explicitly that is not depth.
    let (_d, p) = bag("notdepth", &Spec::default());
    let opts = Ros2Options { depth_topic: Some("/cam/color/image_raw".into()), ..Ros2Options::default() };
    let e = open_err(&p, opts);
    assert!(e.contains("topic /cam/color/image_raw: encoding \"rgb8\" is not depth"), "{e}");
}

#[test]
fn unknown_compressed_format_mid_bag_stops_with_the_topic() {
    let dir = TempDir::new("gif");
    let p = dir.join("bag.mcap");
    let mut b = BagWriter::new(&p);
    b.put(
        "/tf_static",
        msgs::TF_MESSAGE,
        T0,
        &msgs::TfMessage { transforms: vec![tf("map", CAM, T0, &optical())] },
    );
    let mut jpeg = Vec::new();
    jpeg_encoder::Encoder::new(&mut jpeg, 90).encode(&[9u8; 48], 4, 3, jpeg_encoder::ColorType::Rgb).unwrap();
    for i in 0..3u64 {
        let ns = T0 + i * DT;
        b.put("/cam/color/camera_info", msgs::CAMERA_INFO, ns, &info(ns, CAM, (W, H), &[]));
        let c = CompressedImage { header: header(ns, CAM), format: "jpeg".into(), data: Bytes(&jpeg) };
        b.put("/cam/color/image_raw/compressed", msgs::COMPRESSED_IMAGE, ns, &c);
        let (d, step) = depth_bytes("16UC1", (W, H), 0);
        let (enc, data) = if i == 2 { ("8UC3", vec![0u8; 36]) } else { ("16UC1", d) };
        let img = Image {
            header: header(ns, CAM),
            height: H,
            width: W,
            encoding: enc.into(),
            is_bigendian: 0,
            step,
            data: Bytes(&data),
        };
        b.put("/cam/depth/image_raw", msgs::IMAGE, ns, &img);
    }
    b.finish();
    let mut src = Ros2Source::open(&p, Ros2Options::default()).unwrap();
    let l = src.layout();
    let (mut c, mut d) = (vec![0u8; l.color_len()], vec![0u8; l.depth_len()]);
    assert!(src.next_into(&mut c, &mut d).unwrap().is_some());
    assert!(c.iter().all(|&v| v.abs_diff(9) < 8), "JPEG colour {c:?}");
    assert!(src.next_into(&mut c, &mut d).unwrap().is_some());
    let e = src.next_into(&mut c, &mut d).unwrap_err();
    assert!(matches!(e, SourceError::Dataset(_)));
    assert!(
        e.to_string().ends_with(
            "topic /cam/depth/image_raw: encoding \"8UC3\" is not a depth encoding (depth: 16UC1, mono16, 32FC1)"
        ),
        "{e}"
    );
}

#[test]
fn missing_tf_is_counted_and_the_frame_skipped() {
    // A gap in the middle (two frames without /tf) and no /tf for the last frame.
    let (_d, p) = bag("tfgap", &Spec { skip_tf: vec![4, 5, 9], ..Spec::default() });
    // Default: a 100 ms gap is interpolated across (tf2 would too); the end is not.
    let mut src = Ros2Source::open(&p, Ros2Options::default()).unwrap();
    let frames = drain(&mut src);
    assert_eq!(frames.len(), 9);
    assert!(close(&frames[4].0, &expected(4)) || frames[4].0.stamp_ns == T0 + 4 * DT);
    assert_eq!(src.counters().missing_tf, 1);
    let reason = src.counters().first_missing_tf.clone().unwrap();
    assert!(
        reason.starts_with(
            "TF odom -> base_link has no sample at or after 1297000000 ns yet (newest 1264000000 ns)"
        ),
        "{reason}"
    );
    // With a 50 ms gap limit the two frames in the gap are skipped too.
    let opts = Ros2Options { max_tf_gap_s: 0.05, ..Ros2Options::default() };
    let mut src = Ros2Source::open(&p, opts).unwrap();
    let frames = drain(&mut src);
    let stamps: Vec<u64> = frames.iter().map(|f| (f.0.stamp_ns - T0) / DT).collect();
    assert_eq!(stamps, [0, 1, 2, 3, 6, 7, 8]);
    assert_eq!(src.counters().missing_tf, 3);
    let reason = src.counters().first_missing_tf.clone().unwrap();
    assert_eq!(
        reason,
        "TF odom -> base_link has a gap of 0.099 s around 1132000000 ns (at most 0.050 s is interpolated)"
    );
    for (m, _, _) in &frames {
        let i = ((m.stamp_ns - T0) / DT) as usize;
        assert!(close(m, &expected(i)), "frame {i}");
    }
}

#[test]
fn a_bag_without_any_pose_fails_at_open_with_the_reason() {
    let (_d, p) = bag("notf", &Spec { skip_tf: (0..10).collect(), ..Spec::default() });
    let e = open_err(&p, Ros2Options { fixed_frame: Some("odom".into()), ..Ros2Options::default() });
    assert!(
        e.contains(
            "no frames: 0 frames from 41 messages; 10 frames without TF skipped (first: no TF chain from \"odom\" \
             to \"cam_optical\""
        ),
        "{e}"
    );
    // Without a fixed frame named and no map/odom in the tree, the open says so.
    let e = open_err(&p, Ros2Options::default());
    assert!(e.ends_with("the TF tree has neither map nor odom (frames: base_link, cam_optical); name the fixed frame with --ros2-fixed-frame"), "{e}");
}

#[test]
fn out_of_order_stamps_are_skipped_and_counted() {
    let (_d, p) = bag("order", &Spec { backwards: Some(5), ..Spec::default() });
    let mut src = Ros2Source::open(&p, Ros2Options::default()).unwrap();
    let frames = drain(&mut src);
    let stamps: Vec<u64> = frames.iter().map(|f| (f.0.stamp_ns - T0) / DT).collect();
    assert_eq!(stamps, [0, 1, 2, 3, 4, 6, 7, 8, 9]);
    let c = src.counters();
    assert_eq!((c.out_of_order, c.unpaired_depth), (1, 1));
    assert_eq!(
        c.summary(),
        "9 frames from 51 messages; 1 out-of-order images skipped (first: /cam/color/image_raw: stamp \
         1.131000000 s is not after the previous image's 1.132000000 s)"
    );
    assert!(frames.windows(2).all(|w| w[0].0.stamp_ns < w[1].0.stamp_ns));
}

#[test]
fn a_damaged_image_is_skipped_and_counted() {
    let (_d, p) = bag("short", &Spec { short_color: Some(3), ..Spec::default() });
    let mut src = Ros2Source::open(&p, Ros2Options::default()).unwrap();
    assert_eq!(drain(&mut src).len(), 9);
    assert_eq!(src.counters().bad_images, 1);
}

#[test]
fn a_truncated_bag_is_read_up_to_the_damage() {
    let (d, p) = bag("cut", &Spec { n: 40, ..Spec::default() });
    let whole = std::fs::read(&p).unwrap();
    let cut = d.join("cut.mcap");
    std::fs::write(&cut, &whole[..whole.len() * 6 / 10]).unwrap();
    let mut src = Ros2Source::open(&cut, Ros2Options::default()).unwrap();
    let frames = drain(&mut src);
    assert!(frames.len() > 5 && frames.len() < 40, "{} frames", frames.len());
    for (m, _, _) in &frames {
        let i = ((m.stamp_ns - T0) / DT) as usize;
        assert!(close(m, &expected(i)));
    }
    assert!(src.counters().summary().contains("; the bag is damaged, read up to it: after "));
    let t = src.counters().truncated.clone().unwrap();
    assert!(t.starts_with("after ") && t.contains("MCAP file ended in the middle of a record"), "{t}");
    // Cut inside the first chunk: nothing to read at all.
    std::fs::write(&cut, &whole[..200]).unwrap();
    let e = open_err(&cut, Ros2Options::default());
    assert!(
        e.ends_with(
            "cut.mcap: not a readable MCAP file: after 0 messages: MCAP file ended in the middle of a record"
        ),
        "{e}"
    );
    std::fs::write(&cut, b"not a bag at all").unwrap();
    let e = open_err(&cut, Ros2Options::default());
    assert!(e.ends_with("cut.mcap: not a readable MCAP file: Bad magic number"), "{e}");
}

#[test]
fn distortion_is_refused_unless_rectified() {
    let (_d, p) = bag("dist", &Spec { distortion: vec![0.1, -0.05, 0.0, 0.0, 0.0], ..Spec::default() });
    let e = open_err(&p, Ros2Options::default());
    assert!(
        e.ends_with(
            "/cam/color/camera_info: distortion \"plumb_bob\" [0.1, -0.05, 0.0, 0.0, 0.0] is not zero; Vigil does not \
             undistort: record rectified images (image_proc's image_rect) and pass --ros2-rectified to use the \
             projection matrix P"
        ),
        "{e}"
    );
    let mut src = Ros2Source::open(&p, Ros2Options { rectified: true, ..Ros2Options::default() }).unwrap();
    assert_eq!(src.plan().intrinsics.fx_px, 6.0, "P, not K");
    assert_eq!(drain(&mut src).len(), 10);
}

#[test]
fn missing_camera_info_is_refused() {
    let (_d, p) = bag("noinfo", &Spec { camera_info: false, depth_info: false, ..Spec::default() });
    let e = open_err(&p, Ros2Options::default());
    assert!(
        e.ends_with(
            "no sensor_msgs/msg/CameraInfo beside /cam/color/image_raw (looked for one in \"/cam/color\"; CameraInfo \
             topics: none); name it with --ros2-camera-info-topic"
        ),
        "{e}"
    );
}

#[test]
fn unregistered_depth_needs_an_extrinsic_and_is_then_reprojected() {
    let spec = Spec { depth_frame: "depth_optical", ..Spec::default() };
    let (_d, p) = bag("unreg", &spec);
    let e = open_err(&p, Ros2Options::default());
    assert!(
        e.contains(
            "depth /cam/depth/image_raw is in frame \"depth_optical\", colour /cam/color/image_raw in \"cam_optical\" \
             (not registered), and no extrinsic is available: /tf_static has no chain between the two frames"
        ),
        "{e}"
    );
    let (_d, p) = bag("unreg-ok", &Spec { depth_extrinsic: true, ..spec.clone() });
    let mut src = Ros2Source::open(&p, Ros2Options::default()).unwrap();
    let u = src.plan().unregistered.clone().unwrap();
    assert!((u.color_from_depth.translation.x - 0.05).abs() < 1e-12);
    let frames = drain(&mut src);
    assert_eq!(frames.len(), 10);
    assert!(frames[0].2.iter().any(|&v| v > 0));
    // Without the depth camera's CameraInfo there is nothing to reproject with.
    let (_d, p) = bag("unreg-noinfo", &Spec { depth_extrinsic: true, depth_info: false, ..spec });
    let e = open_err(&p, Ros2Options::default());
    assert!(e.contains("and there is no CameraInfo of the depth camera to resample it with"), "{e}");
}

#[test]
fn depth_of_another_size_is_resampled() {
    let (_d, p) = bag("size", &Spec { depth_size: (2, 2), ..Spec::default() });
    let mut src = Ros2Source::open(&p, Ros2Options::default()).unwrap();
    assert_eq!(src.plan().unregistered.as_ref().map(|u| u.size_px), Some((2, 2)));
    let frames = drain(&mut src);
    assert_eq!(frames.len(), 10);
    assert!(frames[0].2.iter().filter(|&&v| v > 0).count() >= 4);
}

#[test]
fn poses_from_an_odometry_topic() {
    let (_d, p) = bag("odom", &Spec { odometry: true, ..Spec::default() });
    let opts = Ros2Options { pose_topic: Some("/odom".into()), ..Ros2Options::default() };
    let mut src = Ros2Source::open(&p, opts).unwrap();
    assert_eq!(src.plan().fixed_frame, "odom");
    let frames = drain(&mut src);
    assert_eq!(frames.len(), 10);
    for (i, (m, _, _)) in frames.iter().enumerate() {
        assert!(close(m, &(odom_from_base(i) * optical())), "frame {i}");
    }
    let e = open_err(
        &p,
        Ros2Options { pose_topic: Some("/cam/color/camera_info".into()), ..Ros2Options::default() },
    );
    assert!(e.ends_with("pose topic /cam/color/camera_info is sensor_msgs/msg/CameraInfo, not geometry_msgs/msg/PoseStamped or nav_msgs/msg/Odometry"), "{e}");
}

#[test]
fn queues_stay_bounded_when_tf_never_comes() {
    // 200 frames of 640x480 without TF after the first: every image waits for TF until the
    // byte bound decides it; the source never holds more than the bound.
    let dir = TempDir::new("bound");
    let p = dir.join("bag.mcap");
    let mut b = BagWriter::new(&p);
    let (w, h) = (640u32, 480u32);
    let px = vec![7u8; (w * h * 3) as usize];
    let dp = vec![1u8; (w * h * 2) as usize];
    let statics = msgs::TfMessage { transforms: vec![tf("odom", "base_link", T0, &Isometry3::identity())] };
    b.put("/tf_static", msgs::TF_MESSAGE, T0, &statics);
    for i in 0..200u64 {
        let ns = T0 + i * DT;
        if i == 0 {
            b.put(
                "/tf",
                msgs::TF_MESSAGE,
                ns,
                &msgs::TfMessage { transforms: vec![tf("base_link", CAM, ns, &optical())] },
            );
        }
        let mut ci = info(ns, CAM, (w, h), &[]);
        ci.k = [500.0, 0.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 1.0];
        b.put("/cam/color/camera_info", msgs::CAMERA_INFO, ns, &ci);
        let c = Image {
            header: header(ns, CAM),
            height: h,
            width: w,
            encoding: "rgb8".into(),
            is_bigendian: 0,
            step: w * 3,
            data: Bytes(&px),
        };
        b.put("/cam/color/image_raw", msgs::IMAGE, ns, &c);
        let d = Image {
            header: header(ns, CAM),
            height: h,
            width: w,
            encoding: "16UC1".into(),
            is_bigendian: 0,
            step: w * 2,
            data: Bytes(&dp),
        };
        b.put("/cam/depth/image_raw", msgs::IMAGE, ns, &d);
    }
    b.finish();
    let opts = Ros2Options { max_buffer_bytes: 8 << 20, tf_wait_s: 3600.0, ..Ros2Options::default() };
    let mut src = Ros2Source::open(&p, opts).unwrap();
    let frames = drain(&mut src);
    assert_eq!(frames.len(), 1);
    let c = src.counters();
    assert_eq!(c.missing_tf, 199);
    assert!(c.forced_by_bound > 150, "{c:?}");
}

#[test]
fn synthetic_run_round_trips_with_its_ground_truth() {
    use crate::world::{Environment, RunSpec, WorldConfig, WorldSource};
    let cfg = WorldConfig {
        env: Environment::Office,
        run: RunSpec::Change(1),
        width_px: 48,
        height_px: 36,
        frames: 6,
        ..WorldConfig::default()
    };
    for compressed in [false, true] {
        let dir = TempDir::new("world");
        let p = dir.join("world.mcap");
        let mut world = WorldSource::new(cfg).unwrap();
        let table = world.world().objects().clone();
        let s =
            export(&mut world, Some(&table), &p, 0, &ExportOptions { compressed, jpeg_quality: 95 }).unwrap();
        assert_eq!((s.frames_written, s.sim_truth), (6, true));

        let mut direct = WorldSource::new(cfg).unwrap();
        let mut src = Ros2Source::open(&p, Ros2Options::default()).unwrap();
        // The table travels as JSON: the same objects (floats to the last digit or so).
        let got = src.objects().unwrap();
        assert_eq!(got.objects.len(), table.objects.len());
        for (a, b) in got.objects.iter().zip(&table.objects) {
            assert_eq!((a.id, &a.name, a.class, a.change), (b.id, &b.name, b.class, b.change));
            assert!(a.centre_world_m.iter().zip(b.centre_world_m).all(|(x, y)| (x - y).abs() < 1e-12));
        }
        assert_eq!(src.layout(), direct.layout());
        let l = src.layout();
        let (mut c0, mut d0, mut c1, mut d1) = (
            vec![0u8; l.color_len()],
            vec![0u8; l.depth_len()],
            vec![0u8; l.color_len()],
            vec![0u8; l.depth_len()],
        );
        for i in 0..6 {
            let a = direct.next_into(&mut c0, &mut d0).unwrap().unwrap();
            let b = src.next_into(&mut c1, &mut d1).unwrap().unwrap();
            let (pa, pb) = (a.world_from_camera, b.world_from_camera);
            let dt: f64 = pa.translation_m().iter().zip(pb.translation_m()).map(|(x, y)| (x - y).abs()).sum();
            let dq: f64 = pa.quat_xyzw().iter().zip(pb.quat_xyzw()).map(|(x, y)| x * y).sum();
            assert!(dt < 1e-9 && (dq.abs() - 1.0).abs() < 1e-12, "frame {i}: {pa:?} vs {pb:?}");
            assert_eq!(a.intrinsics, b.intrinsics);
            assert_eq!(d0, d1, "frame {i}: millimetre depth is exact");
            if compressed {
                let err =
                    c0.iter().zip(&c1).map(|(x, y)| f64::from(x.abs_diff(*y))).sum::<f64>() / c0.len() as f64;
                assert!(err < 6.0, "frame {i}: JPEG colour off by {err} on average");
            } else {
                assert_eq!(c0, c1, "frame {i}");
            }
            assert_eq!(direct.truth().unwrap().object_ids, src.truth().unwrap().object_ids, "frame {i}");
        }
        assert!(src.next_into(&mut c1, &mut d1).unwrap().is_none());
    }
}

#[test]
fn exported_bags_use_the_ros_tf_tree() {
    let dir = TempDir::new("tree");
    let p = dir.join("simple.mcap");
    let mut simple = crate::simple::SimpleSource::new(crate::simple::SimpleConfig {
        width_px: 16,
        height_px: 12,
        frames: 2,
        ..crate::simple::SimpleConfig::default()
    })
    .unwrap();
    export(&mut simple, None, &p, 0, &ExportOptions::default()).unwrap();
    let c = bag::scan(&p, &Ros2Options::default()).unwrap();
    let frames: Vec<&str> = c.tf_frames.iter().map(String::as_str).collect();
    assert_eq!(frames, ["base_link", "camera_color_optical_frame", "camera_link", "map", "odom"]);
    assert!(c.sim_objects.is_none());
    // The optical rotation maps the optical z axis (forward) onto camera_link's x.
    let link = c.statics.lookup("camera_link", "camera_color_optical_frame", 0).unwrap();
    let z = link.rotation * Vector3::z();
    assert!((z - Vector3::x()).norm() < 1e-12);
    // Opening a bag that lacks a topic names what it has.
    let opts = Ros2Options { color_topic: Some("/nope".into()), ..Ros2Options::default() };
    let e = open_err(&p, opts);
    assert!(e.contains("colour topic /nope is not in the bag (image topics: /camera/color/image_raw (Image, rgb8, 16x12, frame \"camera_color_optical_frame\"); /camera/aligned_depth_to_color/image_raw (Image, 16UC1, 16x12"), "{e}");
}

#[test]
fn options_are_checked() {
    let (_d, p) = bag("opts", &Spec { n: 2, ..Spec::default() });
    let e = open_err(&p, Ros2Options { slop_s: -1.0, ..Ros2Options::default() });
    assert_eq!(e, "invalid ROS 2 bag options: slop -1 s must be between 0 and 3600 s");
    let e = open_err(&p, Ros2Options { max_buffer_bytes: 10, ..Ros2Options::default() });
    assert_eq!(e, "invalid ROS 2 bag options: buffer of 10 bytes is below 1 MiB");
}
