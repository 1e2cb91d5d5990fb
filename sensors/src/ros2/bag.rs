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

mod pick;

pub use pick::{Plan, PoseSource, Unregistered, namespace, plan};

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
