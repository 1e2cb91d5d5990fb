//! [`export()`]: writes frames of any [`FrameSource`] as a ROS 2 bag (MCAP, `ros2` profile,
//! CDR messages with their `ros2msg` schemas), laid out like a RealSense driver's recording,
//! so the bag path can be tried without a robot and the reader has a generator to be tested
//! against.
//!
//! Topics (raw / `compressed`):
//! - `/camera/color/image_raw` (`rgb8`) or `/camera/color/image_raw/compressed` (JPEG);
//! - `/camera/aligned_depth_to_color/image_raw` (`16UC1`, millimetres) or
//!   `.../image_raw/compressedDepth` (`16UC1; compressedDepth png`, exact);
//! - `/camera/color/camera_info` and `/camera/aligned_depth_to_color/camera_info` (no
//!   distortion);
//! - `/tf_static`: `base_link → camera_link` (a fixed mount) and `camera_link →
//!   camera_color_optical_frame` (the optical rotation);
//! - `/tf` at every frame's stamp: `map → odom` (a fixed offset, [`MAP_FROM_ODOM`]) and
//!   `odom → base_link` (what makes `map → camera_color_optical_frame` the frame's header
//!   pose, to rounding);
//! - for simulated sources, Vigil's ground truth (`/vigil/sim/object_ids`, `/vigil/sim/objects`).
//!
//! The poses are the frames' **header** poses (what the robot believed), not a simulated
//! source's true poses: TF in a bag is the robot's own estimate.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use mcap::records::MessageHeader;
use mcap::{Compression, WriteOptions, Writer};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use tracing::{debug, info};

use super::msgs::{
    self, Bytes, CameraInfo, CompressedImage, Header, Image, RegionOfInterest, Time, TransformStamped,
};
use super::tf::to_transform;
use super::{Ros2Error, SIM_IDS_TOPIC, SIM_OBJECTS_TOPIC};
use crate::classes::ObjectTable;
use crate::source::{FrameSource, Intrinsics, WorldFromCamera};

/// The raw colour topic.
pub const COLOR_TOPIC: &str = "/camera/color/image_raw";
/// The raw depth topic.
pub const DEPTH_TOPIC: &str = "/camera/aligned_depth_to_color/image_raw";
/// The colour camera's optical frame.
pub const OPTICAL_FRAME: &str = "camera_color_optical_frame";
/// `map → odom` in the exported tree (x, y, z metres, yaw radians): not the identity, so a
/// reader that ignores part of the chain is caught.
pub const MAP_FROM_ODOM: ([f64; 3], f64) = ([0.5, -0.25, 0.0], 0.1);
/// `base_link → camera_link` (a camera mounted 10 cm ahead, 30 cm up).
pub const BASE_FROM_CAMERA_LINK: [f64; 3] = [0.1, 0.0, 0.3];

/// How [`export()`] writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ExportOptions {
    /// JPEG colour and `compressedDepth` PNG depth instead of raw images.
    pub compressed: bool,
    /// JPEG quality, 1..=100.
    pub jpeg_quality: u8,
}

impl Default for ExportOptions {
    fn default() -> Self {
        Self { compressed: false, jpeg_quality: 90 }
    }
}

/// What [`export()`] wrote.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ExportSummary {
    /// The bag.
    pub file: PathBuf,
    /// Frames written.
    pub frames_written: u64,
    /// Image width, pixels.
    pub width_px: u32,
    /// Image height, pixels.
    pub height_px: u32,
    /// Whether images are compressed.
    pub compressed: bool,
    /// Whether the simulation ground truth was written.
    pub sim_truth: bool,
    /// Stamp of the first frame, ns.
    pub first_stamp_ns: u64,
    /// Stamp of the last frame, ns.
    pub last_stamp_ns: u64,
}

impl ExportSummary {
    /// The one-line JSON summary `vigil-sensor export-ros2` prints.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).unwrap_or_default()
    }
}

fn iso(t: [f64; 3], yaw: f64) -> Isometry3<f64> {
    Isometry3::new(Vector3::new(t[0], t[1], t[2]), Vector3::new(0.0, 0.0, yaw))
}

/// `camera_link → optical`: z forward, x right, y down from x forward, y left, z up.
fn link_from_optical() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_quaternion(Quaternion::new(0.5, -0.5, 0.5, -0.5)),
    )
}

fn pose_iso(p: &WorldFromCamera) -> Isometry3<f64> {
    let [x, y, z, w] = p.quat_xyzw();
    let t = p.translation_m();
    Isometry3::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)),
    )
}

struct Bag {
    path: PathBuf,
    writer: Writer<BufWriter<File>>,
    channels: BTreeMap<&'static str, u16>,
    schemas: BTreeMap<&'static str, u16>,
    sequence: u32,
}

impl Bag {
    fn err(&self) -> impl Fn(mcap::McapError) -> Ros2Error + '_ {
        |e| Ros2Error::Write { path: self.path.clone(), detail: e.to_string() }
    }

    fn channel(&mut self, topic: &'static str, schema: &'static str) -> Result<u16, Ros2Error> {
        if let Some(&id) = self.channels.get(topic) {
            return Ok(id);
        }
        let schema_id = match self.schemas.get(schema) {
            Some(&id) => id,
            None => {
                let def = msgs::definition(schema).unwrap_or_default();
                let id = self.writer.add_schema(schema, "ros2msg", def.as_bytes()).map_err(self.err())?;
                self.schemas.insert(schema, id);
                id
            }
        };
        let id = self.writer.add_channel(schema_id, topic, "cdr", &BTreeMap::new()).map_err(self.err())?;
        self.channels.insert(topic, id);
        Ok(id)
    }

    fn write<T: serde::Serialize>(
        &mut self,
        topic: &'static str,
        schema: &'static str,
        stamp_ns: u64,
        msg: &T,
        size_hint: usize,
    ) -> Result<(), Ros2Error> {
        let channel_id = self.channel(topic, schema)?;
        let data = msgs::encode(msg, size_hint)
            .map_err(|e| Ros2Error::Write { path: self.path.clone(), detail: e.to_string() })?;
        self.sequence = self.sequence.wrapping_add(1);
        let header =
            MessageHeader { channel_id, sequence: self.sequence, log_time: stamp_ns, publish_time: stamp_ns };
        self.writer.write_to_known_channel(&header, &data).map_err(self.err())
    }
}

fn camera_info(header: Header, w: u32, h: u32, k: &Intrinsics) -> CameraInfo {
    let (fx, fy, cx, cy) = (k.fx_px, k.fy_px, k.cx_px, k.cy_px);
    CameraInfo {
        header,
        height: h,
        width: w,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
        binning_x: 0,
        binning_y: 0,
        roi: RegionOfInterest::default(),
    }
}

fn stamped(parent: &str, child: &str, stamp: Time, t: &Isometry3<f64>) -> TransformStamped {
    TransformStamped {
        header: Header { stamp, frame_id: parent.into() },
        child_frame_id: child.into(),
        transform: to_transform(t),
    }
}

fn png(
    w: u32,
    h: u32,
    kind: (png::ColorType, png::BitDepth),
    data: &[u8],
    out: &mut Vec<u8>,
) -> Result<(), String> {
    out.clear();
    let mut e = png::Encoder::new(&mut *out, w, h);
    e.set_color(kind.0);
    e.set_depth(kind.1);
    e.set_compression(png::Compression::Fast);
    let mut wr = e.write_header().map_err(|e| e.to_string())?;
    wr.write_image_data(data).map_err(|e| e.to_string())?;
    wr.finish().map_err(|e| e.to_string())
}

/// Writes up to `frames` frames of `source` (0 = until it ends) to the bag `path` (replaced if
/// it exists); with `objects` and a source that has ground truth, Vigil's simulation topics
/// too. Fails on a source error, an I/O error, or a frame that a bag cannot hold (stamps not
/// increasing, past 2038, or a depth unit that is not a positive number).
pub fn export(
    source: &mut dyn FrameSource,
    objects: Option<&ObjectTable>,
    path: &Path,
    frames: u64,
    opts: &ExportOptions,
) -> Result<ExportSummary, Ros2Error> {
    let layout = source.layout();
    let (w, h) = (layout.width_px, layout.height_px);
    let file = File::create(path).map_err(|source| Ros2Error::Io { path: path.to_owned(), source })?;
    let writer = WriteOptions::new()
        .compression(Some(Compression::Zstd))
        .compression_threads(0)
        .profile("ros2")
        .library(format!("vigil-sensor/{}", env!("CARGO_PKG_VERSION")))
        .create(BufWriter::with_capacity(1 << 20, file))
        .map_err(|e| Ros2Error::Write { path: path.to_owned(), detail: e.to_string() })?;
    let mut bag = Bag {
        path: path.to_owned(),
        writer,
        channels: BTreeMap::new(),
        schemas: BTreeMap::new(),
        sequence: 0,
    };
    let (color_topic, depth_topic) = if opts.compressed {
        ("/camera/color/image_raw/compressed", "/camera/aligned_depth_to_color/image_raw/compressedDepth")
    } else {
        (COLOR_TOPIC, DEPTH_TOPIC)
    };

    let mut color = vec![0u8; layout.color_len()];
    let mut depth = vec![0u8; layout.depth_len()];
    let mut depth_mm = vec![0u8; layout.depth_len()];
    let mut ids_le = vec![0u8; layout.depth_len()];
    let (mut encoded, mut compressed_depth) = (Vec::new(), Vec::new());
    let base_from_optical = iso(BASE_FROM_CAMERA_LINK, 0.0) * link_from_optical();
    let optical_from_base = base_from_optical.inverse();
    let map_from_odom = iso(MAP_FROM_ODOM.0, MAP_FROM_ODOM.1);
    let odom_from_map = map_from_odom.inverse();
    let (mut index, mut first, mut last, mut truth_written) = (0u64, None::<u64>, None::<u64>, false);
    while frames == 0 || index < frames {
        let Some(meta) = source.next_into(&mut color, &mut depth)? else { break };
        let bad = |detail: String| Ros2Error::Unrepresentable { index, detail };
        if let Some(prev) = last.filter(|&p| meta.stamp_ns <= p) {
            return Err(bad(format!(
                "stamp {} ns is not after the previous frame's {prev} ns",
                meta.stamp_ns
            )));
        }
        let stamp = Time::from_ns(meta.stamp_ns).ok_or_else(|| {
            bad(format!("stamp {} ns does not fit a ROS 2 time (past 2038)", meta.stamp_ns))
        })?;
        let factor = meta.depth_m_per_unit * 1000.0;
        if !(factor.is_finite() && factor > 0.0) {
            return Err(bad(format!("depth unit {} m is not a positive number", meta.depth_m_per_unit)));
        }
        let ns = meta.stamp_ns;
        if index == 0 {
            let statics = msgs::TfMessage {
                transforms: vec![
                    stamped("base_link", "camera_link", stamp, &iso(BASE_FROM_CAMERA_LINK, 0.0)),
                    stamped("camera_link", OPTICAL_FRAME, stamp, &link_from_optical()),
                ],
            };
            bag.write("/tf_static", msgs::TF_MESSAGE, ns, &statics, 512)?;
            if let Some(table) = objects.filter(|_| source.truth().is_some()) {
                let json = serde_json::to_string(table)
                    .map_err(|e| Ros2Error::Write { path: path.to_owned(), detail: e.to_string() })?;
                bag.write(SIM_OBJECTS_TOPIC, msgs::STRING, ns, &msgs::StringMsg { data: json }, 1 << 16)?;
                truth_written = true;
            }
        }
        first.get_or_insert(ns);
        last = Some(ns);

        let map_from_optical = pose_iso(&meta.world_from_camera);
        let odom_from_base = odom_from_map * map_from_optical * optical_from_base;
        let tf = msgs::TfMessage {
            transforms: vec![
                stamped("map", "odom", stamp, &map_from_odom),
                stamped("odom", "base_link", stamp, &odom_from_base),
            ],
        };
        bag.write("/tf", msgs::TF_MESSAGE, ns, &tf, 512)?;

        let header = Header { stamp, frame_id: OPTICAL_FRAME.into() };
        let enc_err = |detail: String| Ros2Error::Write { path: path.to_owned(), detail };
        if opts.compressed {
            encoded.clear();
            jpeg_encoder::Encoder::new(&mut encoded, opts.jpeg_quality.clamp(1, 100))
                .encode(&color, w as u16, h as u16, jpeg_encoder::ColorType::Rgb)
                .map_err(|e| enc_err(format!("JPEG: {e}")))?;
            let msg = CompressedImage {
                header: header.clone(),
                format: "rgb8; jpeg compressed rgb8".into(),
                data: Bytes(&encoded),
            };
            bag.write(color_topic, msgs::COMPRESSED_IMAGE, ns, &msg, encoded.len() + 256)?;
        } else {
            let msg = Image {
                header: header.clone(),
                height: h,
                width: w,
                encoding: "rgb8".into(),
                is_bigendian: 0,
                step: w * 3,
                data: Bytes(&color),
            };
            bag.write(color_topic, msgs::IMAGE, ns, &msg, color.len() + 256)?;
        }
        bag.write(
            "/camera/color/camera_info",
            msgs::CAMERA_INFO,
            ns,
            &camera_info(header.clone(), w, h, &meta.intrinsics),
            512,
        )?;

        for (s, d) in depth.chunks_exact(2).zip(depth_mm.chunks_exact_mut(2)) {
            let units = u16::from_le_bytes([s[0], s[1]]);
            // A float-to-int `as` saturates; 0 stays "no measurement".
            let mm = if units == 0 { 0 } else { (f64::from(units) * factor).round() as u16 };
            d.copy_from_slice(&mm.to_le_bytes());
        }
        if opts.compressed {
            let be: Vec<u8> = depth_mm.chunks_exact(2).flat_map(|b| [b[1], b[0]]).collect();
            png(w, h, (png::ColorType::Grayscale, png::BitDepth::Sixteen), &be, &mut encoded)
                .map_err(enc_err)?;
            compressed_depth.clear();
            // image_transport's ConfigHeader: format 0 (INV_DEPTH unused for 16UC1), two floats.
            compressed_depth.extend_from_slice(&[0u8; 12]);
            compressed_depth.extend_from_slice(&encoded);
            let msg = CompressedImage {
                header: header.clone(),
                format: "16UC1; compressedDepth png".into(),
                data: Bytes(&compressed_depth),
            };
            bag.write(depth_topic, msgs::COMPRESSED_IMAGE, ns, &msg, compressed_depth.len() + 256)?;
        } else {
            let msg = Image {
                header: header.clone(),
                height: h,
                width: w,
                encoding: "16UC1".into(),
                is_bigendian: 0,
                step: w * 2,
                data: Bytes(&depth_mm),
            };
            bag.write(depth_topic, msgs::IMAGE, ns, &msg, depth_mm.len() + 256)?;
        }
        bag.write(
            "/camera/aligned_depth_to_color/camera_info",
            msgs::CAMERA_INFO,
            ns,
            &camera_info(header.clone(), w, h, &meta.intrinsics),
            512,
        )?;

        if truth_written && let Some(t) = source.truth() {
            for (o, id) in ids_le.chunks_exact_mut(2).zip(t.object_ids) {
                o.copy_from_slice(&id.to_le_bytes());
            }
            let msg = Image {
                header,
                height: h,
                width: w,
                encoding: "mono16".into(),
                is_bigendian: 0,
                step: w * 2,
                data: Bytes(&ids_le),
            };
            bag.write(SIM_IDS_TOPIC, msgs::IMAGE, ns, &msg, ids_le.len() + 256)?;
        }
        debug!(index, stamp_ns = ns, "exported frame");
        index += 1;
    }
    let Some(first_stamp_ns) = first else {
        return Err(Ros2Error::NoFrames {
            path: path.to_owned(),
            detail: "the source yielded no frame".into(),
        });
    };
    bag.writer.finish().map_err(bag.err())?;
    info!(file = %path.display(), frames = index, compressed = opts.compressed, sim_truth = truth_written, "exported ROS 2 bag");
    Ok(ExportSummary {
        file: path.to_owned(),
        frames_written: index,
        width_px: w,
        height_px: h,
        compressed: opts.compressed,
        sim_truth: truth_written,
        first_stamp_ns,
        last_stamp_ns: last.unwrap_or(first_stamp_ns),
    })
}
