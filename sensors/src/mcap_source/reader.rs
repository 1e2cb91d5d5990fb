//! Reads a Vigil run log (MCAP) as a stream of [`ReplayEvent`]s: recorded keyframes (exact
//! pose, intrinsics and depth — a 16-bit PNG, or raw 16UC1 in earlier logs; colour decoded
//! from JPEG) and recorded detector answers, in
//! the order the agent saw them. Memory: one event at a time (the file is streamed).
//!
//! The topic names and message layouts are the agent recorder's (`agent::record::channels`);
//! they are repeated here because the sensor crate does not depend on the agent.

use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};

use foxglove::messages as fg;
use prost::Message as _;
use serde::Deserialize;

const KEYFRAME: &str = "/vigil/keyframe";
const TF: &str = "/tf";
const KEYFRAME_CALIBRATION: &str = "/vigil/keyframe/calibration";
const KEYFRAME_DEPTH: &str = "/vigil/keyframe/depth";
const KEYFRAME_COLOR: &str = "/vigil/keyframe/color";
const DETECTIONS: &str = "/vigil/detections";
const DETECTION_MASKS: &str = "/vigil/detections/masks";

/// Why a recording cannot be replayed.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The file cannot be opened.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// A message could not be decoded.
    #[error("{path}: {topic} message {sequence}: {detail}")]
    Decode {
        /// The file.
        path: PathBuf,
        /// Its topic.
        topic: String,
        /// Its sequence number.
        sequence: u32,
        /// What is wrong.
        detail: String,
    },
    /// The log holds no keyframe to replay.
    #[error("{0}: no complete keyframe (recorded without depth, or depth_decimation > 1?)")]
    Empty(PathBuf),
}

/// One recorded keyframe, ready to publish.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedKeyframe {
    /// Stream id in the original run.
    pub stream_id: u64,
    /// Frame id in the original run.
    pub frame_id: u64,
    /// Capture time, ns since the Unix epoch.
    pub stamp_ns: u64,
    /// Width, pixels.
    pub width_px: u32,
    /// Height, pixels.
    pub height_px: u32,
    /// Metres per depth unit.
    pub depth_m_per_unit: f64,
    /// fx, fy, cx, cy, pixels.
    pub intrinsics: [f64; 4],
    /// `world_from_camera` translation, metres.
    pub translation_m: [f64; 3],
    /// `world_from_camera` rotation, x, y, z, w.
    pub quat_xyzw: [f64; 4],
    /// Depth, u16 little-endian, `width × height × 2` bytes.
    pub depth_le: Vec<u8>,
    /// RGB8 colour (`None` when the recording has none: the replay sends grey).
    pub color: Option<Vec<u8>>,
}

/// One recorded detector answer.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedDetection {
    /// Stream id of its keyframe in the original run.
    pub stream_id: u64,
    /// Frame id of its keyframe in the original run.
    pub frame_id: u64,
    /// Mask width, pixels.
    pub mask_width_px: u32,
    /// Mask height, pixels.
    pub mask_height_px: u32,
    /// Masks in the payload.
    pub mask_count: u32,
    /// Mask format (the `DetectionHeader` value).
    pub mask_format: u32,
    /// The query texts the masks answer, in order.
    pub queries: Vec<String>,
    /// Whether the original agent fused it (refused ones are not replayed).
    pub fused: bool,
    /// The masks, back to back.
    pub masks: Vec<u8>,
}

/// What the log holds, in order.
#[derive(Debug, Clone, PartialEq)]
pub enum ReplayEvent {
    /// A keyframe.
    Keyframe(Box<RecordedKeyframe>),
    /// A detector answer.
    Detection(Box<RecordedDetection>),
}

#[derive(Deserialize)]
struct KeyframeMeta {
    stream_id: u64,
    frame_id: u64,
    stamp_ns: u64,
    width_px: u32,
    height_px: u32,
    depth_m_per_unit_bits: u64,
    depth_decimation: u32,
}

#[derive(Deserialize)]
struct Outcome {
    fused: bool,
}

#[derive(Deserialize)]
struct DetectionMeta {
    frame_id: u64,
    stream_id: u64,
    mask_width_px: u32,
    mask_height_px: u32,
    mask_count: u32,
    mask_format: u32,
    queries: Vec<String>,
    outcome: Outcome,
}

struct PendingKeyframe {
    sequence: u32,
    meta: KeyframeMeta,
    pose: Option<([f64; 3], [f64; 4])>,
    intrinsics: Option<[f64; 4]>,
    depth: Option<Vec<u8>>,
    color: Option<Vec<u8>>,
}

enum Pending {
    None,
    Keyframe(Box<PendingKeyframe>),
    Detection(u32, Box<DetectionMeta>),
}

/// Counters of what the reader skipped.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ReaderCounters {
    /// Keyframes without depth, pose or calibration (dropped at the recorder's budget) or
    /// recorded with decimated depth.
    pub incomplete_keyframes: u64,
    /// Colour images that did not decode (the frame is sent grey).
    pub bad_color: u64,
    /// Detections without their masks.
    pub incomplete_detections: u64,
    /// The file ended early (a crash): the error, after which nothing more was read.
    pub truncated: Option<String>,
}

/// A streaming reader of a run log.
pub struct Recording {
    path: PathBuf,
    messages: mcap::io::MessageReader<BufReader<File>>,
    pending: Pending,
    done: bool,
    /// What was skipped.
    pub counters: ReaderCounters,
}

impl Recording {
    /// Opens a run log.
    pub fn open(path: &Path) -> Result<Self, ReplayError> {
        let file = File::open(path).map_err(|source| ReplayError::Io { path: path.to_owned(), source })?;
        Ok(Self {
            path: path.to_owned(),
            messages: mcap::io::MessageReader::new(BufReader::with_capacity(1 << 20, file)),
            pending: Pending::None,
            done: false,
            counters: ReaderCounters::default(),
        })
    }

    fn decode_err(&self, topic: &str, sequence: u32, detail: impl ToString) -> ReplayError {
        ReplayError::Decode {
            path: self.path.clone(),
            topic: topic.into(),
            sequence,
            detail: detail.to_string(),
        }
    }

    /// Completes the pending item, if it is complete.
    fn take_pending(&mut self) -> Option<ReplayEvent> {
        match std::mem::replace(&mut self.pending, Pending::None) {
            Pending::None => None,
            Pending::Detection(..) => {
                self.counters.incomplete_detections += 1;
                None
            }
            Pending::Keyframe(k) => {
                let m = &k.meta;
                let px = m.width_px as usize * m.height_px as usize;
                match (k.pose, k.intrinsics, k.depth) {
                    (Some((t, q)), Some(intr), Some(depth))
                        if m.depth_decimation == 1 && depth.len() == px * 2 =>
                    {
                        let color = match k.color {
                            Some(jpeg) => match decode_jpeg(&jpeg, m.width_px, m.height_px) {
                                Some(rgb) => Some(rgb),
                                None => {
                                    self.counters.bad_color += 1;
                                    None
                                }
                            },
                            None => None,
                        };
                        Some(ReplayEvent::Keyframe(Box::new(RecordedKeyframe {
                            stream_id: m.stream_id,
                            frame_id: m.frame_id,
                            stamp_ns: m.stamp_ns,
                            width_px: m.width_px,
                            height_px: m.height_px,
                            depth_m_per_unit: f64::from_bits(m.depth_m_per_unit_bits),
                            intrinsics: intr,
                            translation_m: t,
                            quat_xyzw: q,
                            depth_le: depth,
                            color,
                        })))
                    }
                    _ => {
                        self.counters.incomplete_keyframes += 1;
                        None
                    }
                }
            }
        }
    }

    /// The next event; `Ok(None)` at the end (or where a crashed file stops).
    pub fn next_event(&mut self) -> Result<Option<ReplayEvent>, ReplayError> {
        while !self.done {
            let msg = match self.messages.next() {
                Some(Ok(m)) => m,
                Some(Err(e)) => {
                    self.counters.truncated = Some(e.to_string());
                    self.done = true;
                    break;
                }
                None => {
                    self.done = true;
                    break;
                }
            };
            let topic = msg.channel.topic.as_str();
            let seq = msg.sequence;
            match topic {
                KEYFRAME => {
                    let meta: KeyframeMeta =
                        serde_json::from_slice(&msg.data).map_err(|e| self.decode_err(topic, seq, e))?;
                    let done = self.take_pending();
                    self.pending = Pending::Keyframe(Box::new(PendingKeyframe {
                        sequence: seq,
                        meta,
                        pose: None,
                        intrinsics: None,
                        depth: None,
                        color: None,
                    }));
                    if done.is_some() {
                        return Ok(done);
                    }
                }
                TF | KEYFRAME_CALIBRATION | KEYFRAME_DEPTH | KEYFRAME_COLOR => {
                    let Pending::Keyframe(k) = &mut self.pending else { continue };
                    if k.sequence != seq {
                        continue;
                    }
                    let data = msg.data.as_ref();
                    let bad = |e: prost::DecodeError| ReplayError::Decode {
                        path: self.path.clone(),
                        topic: topic.into(),
                        sequence: seq,
                        detail: e.to_string(),
                    };
                    match topic {
                        TF => {
                            let tf = fg::FrameTransform::decode(data).map_err(bad)?;
                            // The keyframe's own camera pose (`world → camera`, or `odom →
                            // camera` for an unregistered run); an alignment (`world → odom`)
                            // is the agent's estimate, not input.
                            if tf.child_frame_id != "camera" {
                                continue;
                            }
                            if let (Some(t), Some(r)) = (tf.translation, tf.rotation) {
                                k.pose = Some(([t.x, t.y, t.z], [r.x, r.y, r.z, r.w]));
                            }
                        }
                        KEYFRAME_CALIBRATION => {
                            let c = fg::CameraCalibration::decode(data).map_err(bad)?;
                            if c.k.len() == 9 {
                                k.intrinsics = Some([c.k[0], c.k[4], c.k[2], c.k[5]]);
                            }
                        }
                        KEYFRAME_DEPTH => {
                            let schema = msg.channel.schema.as_ref().map(|s| s.name.as_str());
                            if schema == Some("foxglove.CompressedImage") {
                                // Since the footprint work: 16-bit grayscale PNG, lossless.
                                let c = fg::CompressedImage::decode(data).map_err(bad)?;
                                if c.format == "png" {
                                    k.depth = decode_png16_le(&c.data, k.meta.width_px, k.meta.height_px);
                                }
                            } else {
                                // Earlier logs: raw 16UC1, little-endian.
                                let d = fg::RawImage::decode(data).map_err(bad)?;
                                if d.encoding == "16UC1" && d.step == d.width * 2 {
                                    k.depth = Some(d.data.to_vec());
                                }
                            }
                        }
                        _ => {
                            let c = fg::CompressedImage::decode(data).map_err(bad)?;
                            k.color = Some(c.data.to_vec());
                        }
                    }
                }
                DETECTIONS => {
                    let meta: DetectionMeta =
                        serde_json::from_slice(&msg.data).map_err(|e| self.decode_err(topic, seq, e))?;
                    let done = self.take_pending();
                    self.pending = Pending::Detection(seq, Box::new(meta));
                    if done.is_some() {
                        return Ok(done);
                    }
                }
                DETECTION_MASKS => {
                    let Pending::Detection(s, _) = &self.pending else { continue };
                    if *s != seq {
                        continue;
                    }
                    let img = fg::RawImage::decode(msg.data.as_ref())
                        .map_err(|e| self.decode_err(topic, seq, e))?;
                    let Pending::Detection(_, m) = std::mem::replace(&mut self.pending, Pending::None) else {
                        continue;
                    };
                    let expected =
                        m.mask_width_px as usize * m.mask_height_px as usize * m.mask_count as usize;
                    if img.data.len() != expected {
                        self.counters.incomplete_detections += 1;
                        continue;
                    }
                    return Ok(Some(ReplayEvent::Detection(Box::new(RecordedDetection {
                        stream_id: m.stream_id,
                        frame_id: m.frame_id,
                        mask_width_px: m.mask_width_px,
                        mask_height_px: m.mask_height_px,
                        mask_count: m.mask_count,
                        mask_format: m.mask_format,
                        queries: m.queries,
                        fused: m.outcome.fused,
                        masks: img.data.to_vec(),
                    }))));
                }
                _ => {
                    // Another item started: what was pending is complete (or never will be).
                    if let Some(ev) = self.take_pending() {
                        return Ok(Some(ev));
                    }
                }
            }
        }
        Ok(self.take_pending())
    }

    /// The first keyframe's resolution, scanning from the start (a separate pass).
    pub fn first_layout(path: &Path) -> Result<(u32, u32), ReplayError> {
        let mut r = Recording::open(path)?;
        while let Some(ev) = r.next_event()? {
            if let ReplayEvent::Keyframe(k) = ev {
                return Ok((k.width_px, k.height_px));
            }
        }
        Err(ReplayError::Empty(path.to_owned()))
    }
}

/// A 16-bit grayscale PNG of exactly `width`×`height` as little-endian depth units (the
/// frame layout); `None` for anything else. The size is checked before the pixels are
/// allocated.
fn decode_png16_le(data: &[u8], width: u32, height: u32) -> Option<Vec<u8>> {
    let mut r = png::Decoder::new(std::io::Cursor::new(data)).read_info().ok()?;
    let info = r.info();
    if info.size() != (width, height)
        || info.color_type != png::ColorType::Grayscale
        || info.bit_depth != png::BitDepth::Sixteen
    {
        return None;
    }
    let mut buf = vec![0u8; r.output_buffer_size()?];
    r.next_frame(&mut buf).ok()?;
    // PNG stores 16-bit samples big-endian.
    for px in buf.chunks_exact_mut(2) {
        px.swap(0, 1);
    }
    Some(buf)
}

fn decode_jpeg(jpeg: &[u8], width: u32, height: u32) -> Option<Vec<u8>> {
    use zune_jpeg::zune_core::colorspace::ColorSpace;
    use zune_jpeg::zune_core::options::DecoderOptions;
    let opts = DecoderOptions::default().jpeg_set_out_colorspace(ColorSpace::RGB);
    let mut d = zune_jpeg::JpegDecoder::new_with_options(std::io::Cursor::new(jpeg), opts);
    let rgb = d.decode().ok()?;
    (rgb.len() == width as usize * height as usize * 3).then_some(rgb)
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use foxglove::Encode;

    use super::*;

    const W: u32 = 8;
    const H: u32 = 6;

    /// Depth units of the test keyframe, noisy enough that no encoding can hide a mistake.
    fn depth_units() -> Vec<u16> {
        (0..W * H).map(|i| (1000 + i * 37 % 251) as u16).collect()
    }

    fn png16(w: u32, h: u32, units: &[u16]) -> Vec<u8> {
        let mut out = Vec::new();
        let mut enc = png::Encoder::new(&mut out, w, h);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(png::BitDepth::Sixteen);
        let be: Vec<u8> = units.iter().flat_map(|v| v.to_be_bytes()).collect();
        enc.write_header().unwrap().write_image_data(&be).unwrap();
        out
    }

    /// A log of one keyframe whose depth message is `depth` under `schema`.
    fn log(path: &Path, schema: &str, depth: Vec<u8>) {
        let mut w =
            mcap::WriteOptions::new().create(std::io::BufWriter::new(File::create(path).unwrap())).unwrap();
        let proto = |s: Option<foxglove::Schema>| s.map(|s| (s.name, s.data.into_owned())).unwrap();
        let json = w.add_schema("vigil.Keyframe", "jsonschema", b"{}").unwrap();
        let channel = |w: &mut mcap::Writer<_>, topic: &str, (name, data): (String, Vec<u8>)| {
            let enc = if name.is_empty() { "json" } else { "protobuf" };
            let id = if name.is_empty() { json } else { w.add_schema(&name, "protobuf", &data).unwrap() };
            w.add_channel(id, topic, enc, &BTreeMap::new()).unwrap()
        };
        let meta = serde_json::json!({
            "stream_id": 1, "frame_id": 7, "stamp_ns": 5, "width_px": W, "height_px": H,
            "depth_m_per_unit_bits": 0.001f64.to_bits(), "depth_decimation": 1,
        });
        let depth_schema = match schema {
            "foxglove.CompressedImage" => proto(fg::CompressedImage::get_schema()),
            _ => proto(fg::RawImage::get_schema()),
        };
        let tf = fg::FrameTransform {
            child_frame_id: "camera".into(),
            translation: Some(fg::Vector3 { x: 1.0, y: 2.0, z: 3.0 }),
            rotation: Some(fg::Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 }),
            ..Default::default()
        };
        let cal = fg::CameraCalibration {
            k: vec![5.0, 0.0, 4.0, 0.0, 5.0, 3.0, 0.0, 0.0, 1.0],
            ..Default::default()
        };
        let msgs = [
            (channel(&mut w, KEYFRAME, (String::new(), Vec::new())), serde_json::to_vec(&meta).unwrap()),
            (channel(&mut w, TF, proto(fg::FrameTransform::get_schema())), tf.encode_to_vec()),
            (
                channel(&mut w, KEYFRAME_CALIBRATION, proto(fg::CameraCalibration::get_schema())),
                cal.encode_to_vec(),
            ),
            (channel(&mut w, KEYFRAME_DEPTH, depth_schema), depth),
        ];
        for (i, (channel_id, data)) in msgs.into_iter().enumerate() {
            let header =
                mcap::records::MessageHeader { channel_id, sequence: 7, log_time: i as u64, publish_time: 0 };
            w.write_to_known_channel(&header, &data).unwrap();
        }
        w.finish().unwrap();
    }

    fn replay(path: &Path) -> (Option<ReplayEvent>, ReaderCounters) {
        let mut r = Recording::open(path).unwrap();
        let ev = r.next_event().unwrap();
        (ev, r.counters.clone())
    }

    #[test]
    fn depth_replays_exactly_from_png_logs_and_from_earlier_raw_16uc1_logs() {
        let dir = std::env::temp_dir().join(format!("vigil-replay-depth-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let units = depth_units();
        let le: Vec<u8> = units.iter().flat_map(|v| v.to_le_bytes()).collect();

        let png = fg::CompressedImage {
            data: png16(W, H, &units).into(),
            format: "png".into(),
            ..Default::default()
        };
        let new = dir.join("png.mcap");
        log(&new, "foxglove.CompressedImage", png.encode_to_vec());
        let raw = fg::RawImage {
            width: W,
            height: H,
            encoding: "16UC1".into(),
            step: W * 2,
            data: le.clone().into(),
            ..Default::default()
        };
        let old = dir.join("raw.mcap");
        log(&old, "foxglove.RawImage", raw.encode_to_vec());
        for path in [&new, &old] {
            let (ev, _) = replay(path);
            let Some(ReplayEvent::Keyframe(k)) = ev else {
                panic!("{}: no keyframe: {ev:?}", path.display())
            };
            assert_eq!(k.depth_le, le, "{}", path.display());
            assert_eq!((k.frame_id, k.translation_m), (7, [1.0, 2.0, 3.0]));
        }

        // A PNG of another size (or an 8-bit one) is not this keyframe's depth: counted, not replayed.
        for bad in [png16(W + 1, H, &[7; ((W + 1) * H) as usize]), {
            let mut out = Vec::new();
            let mut enc = png::Encoder::new(&mut out, W, H);
            enc.set_color(png::ColorType::Grayscale);
            enc.set_depth(png::BitDepth::Eight);
            enc.write_header().unwrap().write_image_data(&[9; (W * H) as usize]).unwrap();
            out
        }] {
            let img = fg::CompressedImage { data: bad.into(), format: "png".into(), ..Default::default() };
            let p = dir.join("bad.mcap");
            log(&p, "foxglove.CompressedImage", img.encode_to_vec());
            let (ev, counters) = replay(&p);
            assert!(ev.is_none(), "{ev:?}");
            assert_eq!(counters.incomplete_keyframes, 1);
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
