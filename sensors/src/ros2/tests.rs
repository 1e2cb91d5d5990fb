//! Tests of the bag source on real MCAP files: bags written here message by message (every
//! encoding, the TF tree, and each kind of damage with the message it must give) and the
//! round trip of a synthetic run through [`export()`]. This file holds the bag writer and the
//! fixtures with the round trip; the tests of bags written here are split by topic into
//! `decoding` (well-formed bags) and `faults` (refusals, skips, damage, bounds).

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

mod decoding;
mod faults;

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
