//! Reading a bag: a streaming message reader that stops at damage ([`BagReader`]), and the
//! scan of a bag's beginning that finds its topics and picks the ones a source uses
//! ([`scan`] → [`Catalog`], [`plan`] → [`Plan`]).
//!
//! The scan reads from the start until every stream has shown its first message (at most
//! [`SCAN_MAX_BYTES`] of messages, or [`SCAN_LOG_TIME_NS`] of log time past the first image
//! once the colour and depth topics and any named topics were seen), so it works on bags
//! without a summary (a truncated recording) and costs a fraction of a long bag. It keeps
//! only the first message's metadata of each image topic, the first `CameraInfo` of each
//! topic, the `/tf_static` transforms and the frame names of `/tf`.

use std::collections::{BTreeMap, BTreeSet};
use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};

use mcap::McapError;

use super::images::{self, is_depth_encoding, is_depth_format};
use super::msgs::{self, CameraInfo, CompressedImage, Header, Image};
use super::tf::{TfBuffer, TfLimits};
use super::{Ros2Error, Ros2Options, SIM_IDS_TOPIC, SIM_OBJECTS_TOPIC};
use crate::source::Intrinsics;

/// Largest record (or chunk) the reader accepts, bytes: a bound on what one read holds.
pub const RECORD_LIMIT: usize = 512 << 20;
/// Message bytes the scan reads at most.
pub const SCAN_MAX_BYTES: u64 = 256 << 20;
/// Log time the scan reads past the first image once the needed topics were seen.
pub const SCAN_LOG_TIME_NS: u64 = 3_000_000_000;

/// One message of a bag.
#[derive(Debug)]
pub struct BagMessage {
    /// Channel id.
    pub channel: u16,
    /// Topic.
    pub topic: String,
    /// Schema name, canonical (`pkg/msg/Type`); empty without a schema.
    pub schema: String,
    /// Message encoding (`cdr` for ROS 2).
    pub encoding: String,
    /// MCAP log time, ns.
    pub log_time: u64,
    /// The serialized message (CDR with its encapsulation header).
    pub data: Vec<u8>,
}

/// Messages of a bag in file order, ending at the end of the file or at the first damage.
pub struct BagReader {
    path: PathBuf,
    inner: mcap::io::MessageReader<BufReader<File>>,
    read: u64,
    /// Where and why reading stopped early (a truncated or corrupt file).
    pub damage: Option<String>,
    done: bool,
}

impl std::fmt::Debug for BagReader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BagReader")
            .field("path", &self.path)
            .field("read", &self.read)
            .finish_non_exhaustive()
    }
}

impl BagReader {
    /// Opens a bag at its start.
    pub fn open(path: &Path) -> Result<Self, Ros2Error> {
        let file = File::open(path).map_err(|source| Ros2Error::Io { path: path.to_owned(), source })?;
        let opts = mcap::sans_io::LinearReaderOptions::default()
            .with_validate_chunk_crcs(true)
            .with_record_length_limit(RECORD_LIMIT);
        Ok(Self {
            path: path.to_owned(),
            inner: mcap::io::MessageReader::new_with_options(BufReader::with_capacity(1 << 20, file), opts),
            read: 0,
            damage: None,
            done: false,
        })
    }

    /// Messages read so far.
    pub fn messages_read(&self) -> u64 {
        self.read
    }

    /// The next message; `Ok(None)` at the end or where the file is damaged ([`Self::damage`]).
    /// Errors: a file that is not MCAP at all, or chunks in an unsupported compression.
    pub fn next_message(&mut self) -> Result<Option<BagMessage>, Ros2Error> {
        if self.done {
            return Ok(None);
        }
        match self.inner.next() {
            None => {
                self.done = true;
                Ok(None)
            }
            Some(Ok(m)) => {
                self.read += 1;
                let schema =
                    m.channel.schema.as_ref().map_or_else(String::new, |s| msgs::canonical_schema(&s.name));
                Ok(Some(BagMessage {
                    channel: m.channel.id,
                    topic: m.channel.topic.clone(),
                    schema,
                    encoding: m.channel.message_encoding.clone(),
                    log_time: m.log_time,
                    data: m.data.into_owned(),
                }))
            }
            Some(Err(e)) => {
                self.done = true;
                match e {
                    McapError::UnsupportedCompression(compression) => {
                        Err(Ros2Error::Compression { path: self.path.clone(), compression })
                    }
                    McapError::BadMagic if self.read == 0 => {
                        Err(Ros2Error::NotMcap { path: self.path.clone(), detail: e.to_string() })
                    }
                    e => {
                        let detail = match &e {
                            McapError::Io(io) => format!("{e}: {io}"),
                            _ => e.to_string(),
                        };
                        self.damage = Some(format!("after {} messages: {detail}", self.read));
                        Ok(None)
                    }
                }
            }
        }
    }
}

/// What an image topic's first message says.
#[derive(Debug, Clone, PartialEq)]
pub struct ImageTopic {
    /// The topic.
    pub topic: String,
    /// Whether it is a `CompressedImage`.
    pub compressed: bool,
    /// Depth (by encoding/format) rather than colour.
    pub depth: bool,
    /// `encoding` (raw) or `format` (compressed).
    pub encoding: String,
    /// `header.frame_id`.
    pub frame_id: String,
    /// Size; for compressed images, as decoded.
    pub size_px: (u32, u32),
    /// Index of the first message in the bag (file order).
    pub first_index: u64,
}

/// What the scan found.
#[derive(Debug, Default)]
pub struct Catalog {
    /// Every topic with its canonical schema and message encoding.
    pub topics: BTreeMap<String, (String, String)>,
    /// Image topics in order of their first message.
    pub images: Vec<ImageTopic>,
    /// First `CameraInfo` of each topic.
    pub camera_infos: BTreeMap<String, CameraInfo>,
    /// `/tf_static` transforms (and the frame names of `/tf`, in `tf_frames`).
    pub statics: TfBuffer,
    /// Every frame named by `/tf` or `/tf_static`.
    pub tf_frames: BTreeSet<String>,
    /// The first pose message's `frame_id` per pose topic.
    pub pose_frames: BTreeMap<String, String>,
    /// The simulation object table, if the bag has one.
    pub sim_objects: Option<String>,
    /// Messages scanned.
    pub messages: u64,
    /// Where a damaged bag stopped during the scan.
    pub damage: Option<String>,
}

impl Catalog {
    fn describe_images(&self) -> String {
        if self.images.is_empty() {
            return "none".into();
        }
        self.images
            .iter()
            .map(|i| {
                format!(
                    "{} ({}, {}, {}x{}, frame {:?})",
                    i.topic,
                    if i.compressed { "CompressedImage" } else { "Image" },
                    i.encoding,
                    i.size_px.0,
                    i.size_px.1,
                    i.frame_id
                )
            })
            .collect::<Vec<_>>()
            .join("; ")
    }

    fn describe_topics(&self) -> String {
        if self.topics.is_empty() {
            return "no messages".into();
        }
        self.topics.iter().map(|(t, (s, _))| format!("{t} [{s}]")).collect::<Vec<_>>().join(", ")
    }
}

/// Whether `topic` is a TF topic, and if so whether the static one.
pub fn tf_topic(topic: &str, schema: &str) -> Option<bool> {
    if schema != msgs::TF_MESSAGE {
        return None;
    }
    if topic == "/tf_static" || topic.ends_with("/tf_static") {
        Some(true)
    } else if topic == "/tf" || topic.ends_with("/tf") {
        Some(false)
    } else {
        None
    }
}

fn image_meta(m: &BagMessage, index: u64) -> Option<ImageTopic> {
    if m.schema == msgs::IMAGE {
        let img: Image<'_> = msgs::decode(&m.data).ok()?;
        Some(ImageTopic {
            topic: m.topic.clone(),
            compressed: false,
            depth: is_depth_encoding(&img.encoding),
            encoding: img.encoding,
            frame_id: img.header.frame_id,
            size_px: (img.width, img.height),
            first_index: index,
        })
    } else {
        let img: CompressedImage<'_> = msgs::decode(&m.data).ok()?;
        let depth =
            is_depth_format(&img.format) || (m.topic.contains("depth") && !img.format.contains("jpeg"));
        let size_px = compressed_size(&img, depth).unwrap_or((0, 0));
        Some(ImageTopic {
            topic: m.topic.clone(),
            compressed: true,
            depth,
            encoding: img.format,
            frame_id: img.header.frame_id,
            size_px,
            first_index: index,
        })
    }
}

fn compressed_size(img: &CompressedImage<'_>, depth: bool) -> Option<(u32, u32)> {
    if depth {
        let mut v = Vec::new();
        return images::compressed_depth(img, &mut v).ok();
    }
    // The headers say the size; the pixels are decoded (and checked) per frame.
    let data = img.data.0;
    if data.starts_with(&[0xFF, 0xD8]) {
        let mut d = zune_jpeg::JpegDecoder::new(std::io::Cursor::new(data));
        d.decode_headers().ok()?;
        d.dimensions().map(|(w, h)| (w as u32, h as u32))
    } else {
        let r = png::Decoder::new(std::io::Cursor::new(data)).read_info().ok()?;
        Some(r.info().size())
    }
}

/// Scans the beginning of a bag (see the module documentation).
pub fn scan(path: &Path, opts: &Ros2Options) -> Result<Catalog, Ros2Error> {
    let mut r = BagReader::open(path)?;
    let mut c = Catalog { statics: TfBuffer::new(TfLimits::default()), ..Catalog::default() };
    let (mut bytes, mut first_image_log) = (0u64, None::<u64>);
    let named: Vec<&str> = [&opts.color_topic, &opts.depth_topic, &opts.camera_info_topic, &opts.pose_topic]
        .into_iter()
        .flatten()
        .map(String::as_str)
        .collect();
    while let Some(m) = r.next_message()? {
        let index = c.messages;
        c.messages += 1;
        bytes += m.data.len() as u64;
        c.topics.entry(m.topic.clone()).or_insert_with(|| (m.schema.clone(), m.encoding.clone()));
        if m.encoding == "cdr" {
            match m.schema.as_str() {
                msgs::IMAGE | msgs::COMPRESSED_IMAGE
                    if m.topic != SIM_IDS_TOPIC && !c.images.iter().any(|i| i.topic == m.topic) =>
                {
                    if let Some(meta) = image_meta(&m, index) {
                        first_image_log.get_or_insert(m.log_time);
                        c.images.push(meta);
                    }
                }
                msgs::CAMERA_INFO if !c.camera_infos.contains_key(&m.topic) => {
                    if let Ok(info) = msgs::decode::<CameraInfo>(&m.data) {
                        c.camera_infos.insert(m.topic.clone(), info);
                    }
                }
                msgs::TF_MESSAGE => {
                    if let (Some(is_static), Ok(tf)) =
                        (tf_topic(&m.topic, &m.schema), msgs::decode::<msgs::TfMessage>(&m.data))
                    {
                        for t in &tf.transforms {
                            if c.tf_frames.len() < 4096 {
                                c.tf_frames.insert(t.header.frame_id.clone());
                                c.tf_frames.insert(t.child_frame_id.clone());
                            }
                        }
                        if is_static {
                            c.statics.insert_message(&tf, true);
                        }
                    }
                }
                msgs::POSE_STAMPED | msgs::ODOMETRY if !c.pose_frames.contains_key(&m.topic) => {
                    if let Ok(h) = msgs::decode::<Header>(&m.data) {
                        c.pose_frames.insert(m.topic.clone(), h.frame_id);
                    }
                }
                msgs::STRING if m.topic == SIM_OBJECTS_TOPIC && c.sim_objects.is_none() => {
                    if let Ok(s) = msgs::decode::<msgs::StringMsg>(&m.data) {
                        c.sim_objects = Some(s.data);
                    }
                }
                _ => {}
            }
        }
        let seen_named = named.iter().all(|t| c.topics.contains_key(*t));
        let seen_kinds = c.images.iter().any(|i| i.depth) && c.images.iter().any(|i| !i.depth);
        let late = first_image_log.is_some_and(|t0| m.log_time > t0.saturating_add(SCAN_LOG_TIME_NS));
        if bytes > SCAN_MAX_BYTES || (late && seen_named && seen_kinds) {
            break;
        }
    }
    c.damage = r.damage.take();
    if c.messages == 0 {
        return Err(Ros2Error::NotMcap {
            path: path.to_owned(),
            detail: c.damage.unwrap_or_else(|| "the file holds no messages".into()),
        });
    }
    Ok(c)
}

/// How poses are found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PoseSource {
    /// `/tf` (dynamic, the topics listed) and `/tf_static`.
    Tf,
    /// A pose topic; `/tf` ignored, `/tf_static` still used.
    Topic {
        /// The topic.
        topic: String,
        /// `nav_msgs/msg/Odometry` (else `PoseStamped`).
        odometry: bool,
        /// For `PoseStamped`: the frame whose pose it is.
        child_frame: String,
    },
}

/// The depth camera when depth is not registered to colour.
#[derive(Debug, Clone, PartialEq)]
pub struct Unregistered {
    /// The depth `CameraInfo` topic.
    pub info_topic: String,
    /// The depth image size.
    pub size_px: (u32, u32),
    /// Its intrinsics.
    pub intrinsics: Intrinsics,
    /// `color_from_depth` (static TF; identity for the same frame at another size).
    pub color_from_depth: nalgebra::Isometry3<f64>,
}

/// The topics and frames a source uses, decided from a [`Catalog`] and the options.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// Colour topic.
    pub color: ImageTopic,
    /// Depth topic.
    pub depth: ImageTopic,
    /// Colour `CameraInfo` topic.
    pub info_topic: String,
    /// Colour intrinsics.
    pub intrinsics: Intrinsics,
    /// The camera's optical frame.
    pub camera_frame: String,
    /// The fixed frame.
    pub fixed_frame: String,
    /// Where poses come from.
    pub poses: PoseSource,
    /// `None`: depth is registered (same frame, same size).
    pub unregistered: Option<Unregistered>,
    /// Whether the bag carries simulation object ids.
    pub sim_ids: bool,
}

/// Image transport suffixes removed before taking a topic's namespace.
const TRANSPORTS: [&str; 4] = ["/compressed", "/compressedDepth", "/theora", "/zstd"];

/// The namespace of an image topic (`/camera/color/image_raw/compressed` → `/camera/color`).
pub fn namespace(topic: &str) -> &str {
    let mut t = topic;
    for s in TRANSPORTS {
        if let Some(stripped) = t.strip_suffix(s) {
            t = stripped;
            break;
        }
    }
    t.rsplit_once('/').map_or("", |(ns, _)| ns)
}

fn intrinsics_of(
    path: &Path,
    topic: &str,
    info: &CameraInfo,
    size: (u32, u32),
    rectified: bool,
) -> Result<Intrinsics, Ros2Error> {
    let camera =
        |detail: String| Ros2Error::Camera { path: path.to_owned(), detail: format!("{topic}: {detail}") };
    if info.binning_x > 1 || info.binning_y > 1 {
        return Err(camera(format!("binning {}x{} is not supported", info.binning_x, info.binning_y)));
    }
    let roi = info.roi;
    if roi.width != 0 && roi.height != 0 && (roi.width, roi.height) != (info.width, info.height) {
        return Err(camera(format!(
            "a region of interest ({}x{} at {},{}) is not supported",
            roi.width, roi.height, roi.x_offset, roi.y_offset
        )));
    }
    if info.width != 0 && info.height != 0 && (info.width, info.height) != size {
        return Err(camera(format!(
            "calibrated for {}x{} px, the images are {}x{} px",
            info.width, info.height, size.0, size.1
        )));
    }
    let distorted = info.d.iter().any(|d| d.abs() > 1e-12);
    if distorted && !rectified {
        return Err(camera(format!(
            "distortion {:?} {:?} is not zero; Vigil does not undistort: record rectified images \
             (image_proc's image_rect) and pass --ros2-rectified to use the projection matrix P",
            info.distortion_model, info.d
        )));
    }
    let k = if rectified {
        Intrinsics { fx_px: info.p[0], fy_px: info.p[5], cx_px: info.p[2], cy_px: info.p[6] }
    } else {
        Intrinsics { fx_px: info.k[0], fy_px: info.k[4], cx_px: info.k[2], cy_px: info.k[5] }
    };
    let ok =
        [k.fx_px, k.fy_px, k.cx_px, k.cy_px].iter().all(|v| v.is_finite()) && k.fx_px > 0.0 && k.fy_px > 0.0;
    if !ok {
        return Err(camera(format!(
            "intrinsics fx {} fy {} cx {} cy {} (from {}) are not a usable camera",
            k.fx_px,
            k.fy_px,
            k.cx_px,
            k.cy_px,
            if rectified { "P" } else { "K" }
        )));
    }
    Ok(k)
}

fn pick_info<'a>(
    c: &'a Catalog,
    image: &ImageTopic,
    named: Option<&str>,
) -> Result<Option<(&'a str, &'a CameraInfo)>, String> {
    if let Some(t) = named {
        return match c.camera_infos.get_key_value(t) {
            Some((k, v)) => Ok(Some((k.as_str(), v))),
            None => Err(format!(
                "camera-info topic {t} has no sensor_msgs/msg/CameraInfo message (CameraInfo topics: {})",
                c.camera_infos.keys().cloned().collect::<Vec<_>>().join(", ")
            )),
        };
    }
    let ns = namespace(&image.topic);
    if let Some((k, v)) = c.camera_infos.iter().find(|(k, _)| namespace(k) == ns) {
        return Ok(Some((k.as_str(), v)));
    }
    let same_frame: Vec<_> =
        c.camera_infos.iter().filter(|(_, v)| v.header.frame_id == image.frame_id).collect();
    Ok(match same_frame.as_slice() {
        [(k, v)] => Some((k.as_str(), v)),
        _ => None,
    })
}

fn pick_image<'a>(
    c: &'a Catalog,
    named: Option<&str>,
    depth: bool,
    path: &Path,
) -> Result<&'a ImageTopic, Ros2Error> {
    let kind = if depth { "depth" } else { "colour" };
    let topic_err = |detail: String| Ros2Error::Topic { path: path.to_owned(), detail };
    match named {
        Some(t) => match c.images.iter().find(|i| i.topic == t) {
            Some(i) => Ok(i),
            None => Err(topic_err(match c.topics.get(t) {
                Some((schema, enc)) => format!(
                    "{kind} topic {t} is {schema} ({enc}), not sensor_msgs/msg/Image or CompressedImage in CDR"
                ),
                None => format!("{kind} topic {t} is not in the bag (image topics: {})", c.describe_images()),
            })),
        },
        None => c.images.iter().find(|i| i.depth == depth).ok_or_else(|| {
            topic_err(format!(
                "no {kind} image topic found (image topics: {}; all topics: {}); name one with --ros2-{}-topic",
                c.describe_images(),
                c.describe_topics(),
                if depth { "depth" } else { "color" }
            ))
        }),
    }
}

/// Decides the topics and frames (see the module documentation); every refusal says why.
pub fn plan(path: &Path, c: &Catalog, opts: &Ros2Options) -> Result<Plan, Ros2Error> {
    let topic_err = |detail: String| Ros2Error::Topic { path: path.to_owned(), detail };
    let camera_err = |detail: String| Ros2Error::Camera { path: path.to_owned(), detail };
    for t in [&opts.color_topic, &opts.depth_topic].into_iter().flatten() {
        if let Some((_, enc)) = c.topics.get(t)
            && enc != "cdr"
        {
            return Err(topic_err(format!("topic {t} is encoded as {enc:?}, not ROS 2 CDR (a ROS 1 bag?)")));
        }
    }
    let color = pick_image(c, opts.color_topic.as_deref(), false, path)?.clone();
    let depth = pick_image(c, opts.depth_topic.as_deref(), true, path)?.clone();
    if color.depth {
        return Err(Ros2Error::Encoding {
            path: path.to_owned(),
            topic: color.topic,
            detail: format!("encoding {:?} is depth; a colour topic must be colour", color.encoding),
        });
    }
    if !depth.depth {
        return Err(Ros2Error::Encoding {
            path: path.to_owned(),
            topic: depth.topic,
            detail: format!(
                "encoding {:?} is not depth (depth: {}, or 16-bit PNG)",
                depth.encoding,
                images::DEPTH_ENCODINGS.join(", ")
            ),
        });
    }
    if !color.compressed && !images::COLOR_ENCODINGS.contains(&color.encoding.as_str()) {
        return Err(Ros2Error::Encoding {
            path: path.to_owned(),
            topic: color.topic,
            detail: format!(
                "encoding {:?} is not supported (colour: {})",
                color.encoding,
                images::COLOR_ENCODINGS.join(", ")
            ),
        });
    }
    if color.size_px.0 == 0 || color.size_px.1 == 0 {
        return Err(Ros2Error::Encoding {
            path: path.to_owned(),
            topic: color.topic,
            detail: format!("the first image ({:?}) does not decode", color.encoding),
        });
    }
    if u64::from(color.size_px.0) * u64::from(color.size_px.1) > crate::simple::MAX_PIXELS {
        return Err(camera_err(format!(
            "{}: {}x{} px exceeds {} pixels",
            color.topic,
            color.size_px.0,
            color.size_px.1,
            crate::simple::MAX_PIXELS
        )));
    }
    let (info_topic, info) = pick_info(c, &color, opts.camera_info_topic.as_deref())
        .map_err(&topic_err)?
        .ok_or_else(|| {
            topic_err(format!(
                "no sensor_msgs/msg/CameraInfo beside {} (looked for one in {:?}; CameraInfo topics: {}); name it \
                 with --ros2-camera-info-topic",
                color.topic,
                namespace(&color.topic),
                if c.camera_infos.is_empty() {
                    "none".to_owned()
                } else {
                    c.camera_infos.keys().cloned().collect::<Vec<_>>().join(", ")
                }
            ))
        })?;
    let intrinsics = intrinsics_of(path, info_topic, info, color.size_px, opts.rectified)?;
    let camera_frame = match (&opts.camera_frame, color.frame_id.as_str()) {
        (Some(f), _) => f.clone(),
        (None, "") => {
            return Err(camera_err(format!(
                "the colour images of {} have an empty frame_id; name the camera's optical frame with \
                 --ros2-camera-frame",
                color.topic
            )));
        }
        (None, f) => f.to_owned(),
    };

    let registered_frame = depth.frame_id == color.frame_id || depth.frame_id.is_empty();
    let unregistered = if registered_frame && depth.size_px == color.size_px {
        None
    } else {
        let why = if registered_frame {
            format!(
                "depth {} is {}x{} px, colour {} is {}x{} px",
                depth.topic, depth.size_px.0, depth.size_px.1, color.topic, color.size_px.0, color.size_px.1
            )
        } else {
            format!(
                "depth {} is in frame {:?}, colour {} in {:?} (not registered)",
                depth.topic, depth.frame_id, color.topic, color.frame_id
            )
        };
        let (dinfo_topic, dinfo) = match pick_info(c, &depth, opts.depth_info_topic.as_deref())
            .map_err(&topic_err)?
        {
            Some((t, i)) if t != info_topic || registered_frame => (t, i),
            _ => {
                return Err(camera_err(format!(
                    "{why}, and there is no CameraInfo of the depth camera to resample it with; record the \
                     registered depth (e.g. aligned_depth_to_color) or name it with --ros2-depth-info-topic"
                )));
            }
        };
        let dk = intrinsics_of(path, dinfo_topic, dinfo, depth.size_px, opts.rectified)?;
        let color_from_depth = if registered_frame {
            nalgebra::Isometry3::identity()
        } else {
            c.statics.lookup(&color.frame_id, &depth.frame_id, 0).map_err(|e| {
                camera_err(format!(
                    "{why}, and no extrinsic is available: /tf_static has no chain between the two frames ({e}); \
                     record the registered depth (e.g. aligned_depth_to_color) or the camera's static TF"
                ))
            })?
        };
        Some(Unregistered {
            info_topic: dinfo_topic.to_owned(),
            size_px: depth.size_px,
            intrinsics: dk,
            color_from_depth,
        })
    };

    let poses = match &opts.pose_topic {
        Some(t) => {
            let schema = c.topics.get(t).map(|(s, _)| s.as_str());
            let odometry = match schema {
                Some(msgs::ODOMETRY) => true,
                Some(msgs::POSE_STAMPED) => false,
                Some(other) => {
                    return Err(topic_err(format!(
                        "pose topic {t} is {other}, not geometry_msgs/msg/PoseStamped or nav_msgs/msg/Odometry"
                    )));
                }
                None => {
                    return Err(topic_err(format!(
                        "pose topic {t} is not in the bag (topics: {})",
                        c.describe_topics()
                    )));
                }
            };
            PoseSource::Topic {
                topic: t.clone(),
                odometry,
                child_frame: opts.pose_child_frame.clone().unwrap_or_else(|| camera_frame.clone()),
            }
        }
        None => {
            if !c.topics.iter().any(|(t, (s, _))| tf_topic(t, s).is_some()) {
                return Err(topic_err(format!(
                    "no /tf or /tf_static (tf2_msgs/msg/TFMessage) to take poses from, and no --ros2-pose-topic \
                     (topics: {})",
                    c.describe_topics()
                )));
            }
            PoseSource::Tf
        }
    };
    let fixed_frame = match (&opts.fixed_frame, &poses) {
        (Some(f), _) => f.clone(),
        (None, PoseSource::Topic { topic, .. }) => match c.pose_frames.get(topic).filter(|f| !f.is_empty()) {
            Some(f) => f.clone(),
            None => {
                return Err(topic_err(format!(
                    "the poses of {topic} name no frame; pass --ros2-fixed-frame"
                )));
            }
        },
        (None, PoseSource::Tf) => {
            if c.tf_frames.contains("map") {
                "map".to_owned()
            } else if c.tf_frames.contains("odom") {
                "odom".to_owned()
            } else {
                return Err(topic_err(format!(
                    "the TF tree has neither map nor odom (frames: {}); name the fixed frame with --ros2-fixed-frame",
                    c.tf_frames.iter().cloned().collect::<Vec<_>>().join(", ")
                )));
            }
        }
    };
    Ok(Plan {
        color,
        depth,
        info_topic: info_topic.to_owned(),
        intrinsics,
        camera_frame,
        fixed_frame,
        poses,
        unregistered,
        sim_ids: c.topics.contains_key(SIM_IDS_TOPIC),
    })
}
