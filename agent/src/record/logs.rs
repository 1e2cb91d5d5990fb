//! Integrity check and recovery of run logs (`vigil logs check|recover`).
//!
//! Both walk the file record by record (opcode, length, body) from the start, decompress
//! every chunk and parse every record inside it, so they see exactly what a crash left: the
//! complete records before the first damaged or truncated one. `check` reports it;
//! `recover` rewrites the schemas, channels, metadata and messages of the readable part into
//! a new, finished file (summary, indexes, end magic).

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufReader, BufWriter, Read};
use std::path::Path;

use mcap::records::{MessageHeader, Record};
use mcap::{Compression, WriteOptions};
use serde::Serialize;

/// Records longer than this are taken as corruption (the recorder writes chunks of a few MiB).
const MAX_RECORD_BYTES: u64 = 1 << 30;

/// Why a log could not be checked or recovered at all.
#[derive(Debug, thiserror::Error)]
pub enum LogsError {
    /// File system error.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The error.
        source: std::io::Error,
    },
    /// Not an MCAP file (bad start magic).
    #[error("{0}: not an MCAP file (bad magic)")]
    NotMcap(String),
    /// Writing the recovered file failed.
    #[error("{path}: mcap: {source}")]
    Write {
        /// The output file.
        path: String,
        /// The error.
        source: mcap::McapError,
    },
}

/// What a check found.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct CheckReport {
    /// File size, bytes.
    pub file_bytes: u64,
    /// The file ends with a footer and the end magic (it was finished).
    pub finished: bool,
    /// The data end record was reached.
    pub data_end: bool,
    /// Complete, decodable chunks.
    pub chunks: u64,
    /// Messages in them (and outside chunks).
    pub messages: u64,
    /// Schemas, channels, metadata records seen.
    pub schemas: u64,
    /// Channels seen.
    pub channels: u64,
    /// Metadata records seen (names).
    pub metadata: Vec<String>,
    /// Messages per topic.
    pub topics: BTreeMap<String, u64>,
    /// Earliest and latest message log time, ns.
    pub log_time_ns: Option<(u64, u64)>,
    /// Bytes from the start that hold complete, valid records.
    pub valid_bytes: u64,
    /// The first problem, if any (truncation or corruption), with its offset.
    pub problem: Option<String>,
}

impl CheckReport {
    /// Finished and without problems.
    pub fn ok(&self) -> bool {
        self.finished && self.problem.is_none()
    }
}

/// Walks `path`, calling `f` for every record (chunk contents flattened); returns the report.
fn walk(
    path: &Path,
    mut f: impl FnMut(Record<'_>) -> Result<(), LogsError>,
) -> Result<CheckReport, LogsError> {
    let io = |source| LogsError::Io { path: path.display().to_string(), source };
    let file = File::open(path).map_err(io)?;
    let file_bytes = file.metadata().map_err(io)?.len();
    let mut r = BufReader::with_capacity(1 << 20, file);
    let mut rep = CheckReport { file_bytes, ..CheckReport::default() };
    let mut magic = [0u8; 8];
    if r.read_exact(&mut magic).is_err() || magic != mcap::MAGIC {
        return Err(LogsError::NotMcap(path.display().to_string()));
    }
    let mut offset = 8u64;
    rep.valid_bytes = offset;
    let mut topics_by_id: HashMap<u16, String> = HashMap::new();
    let mut body = Vec::new();
    let mut on_record =
        |rec: Record<'_>, rep: &mut CheckReport, f: &mut dyn FnMut(Record<'_>) -> Result<(), LogsError>| {
            match &rec {
                Record::Schema { .. } => rep.schemas += 1,
                Record::Channel(c) => {
                    rep.channels += 1;
                    topics_by_id.insert(c.id, c.topic.clone());
                }
                Record::Message { header, .. } => {
                    rep.messages += 1;
                    let t = topics_by_id
                        .get(&header.channel_id)
                        .cloned()
                        .unwrap_or_else(|| format!("#{}", header.channel_id));
                    *rep.topics.entry(t).or_default() += 1;
                    rep.log_time_ns = Some(match rep.log_time_ns {
                        None => (header.log_time, header.log_time),
                        Some((a, b)) => (a.min(header.log_time), b.max(header.log_time)),
                    });
                }
                Record::Metadata(m) => rep.metadata.push(m.name.clone()),
                _ => {}
            }
            f(rec)
        };
    loop {
        let mut head = [0u8; 9];
        match read_full(&mut r, &mut head) {
            Ok(0) => {
                if !rep.finished {
                    rep.problem =
                        Some(format!("truncated at byte {offset}: no footer (the writer did not finish)"));
                }
                break;
            }
            Ok(9) => {}
            Ok(n) => {
                rep.problem = Some(format!("truncated record header at byte {offset} ({n} of 9 bytes)"));
                break;
            }
            Err(e) => return Err(io(e)),
        }
        if rep.finished {
            rep.finished = false;
            rep.problem = Some(format!("data after the footer at byte {offset}"));
            break;
        }
        let op = head[0];
        let len =
            u64::from_le_bytes([head[1], head[2], head[3], head[4], head[5], head[6], head[7], head[8]]);
        if len > MAX_RECORD_BYTES || offset + 9 + len > file_bytes {
            rep.problem = Some(format!(
                "truncated record (opcode 0x{op:02x}, {len} bytes) at byte {offset}; the file ends at {file_bytes}"
            ));
            break;
        }
        body.resize(len as usize, 0);
        r.read_exact(&mut body).map_err(io)?;
        let rec = match mcap::parse_record(op, &body) {
            Ok(rec) => rec,
            Err(e) => {
                rep.problem = Some(format!("bad record (opcode 0x{op:02x}) at byte {offset}: {e}"));
                break;
            }
        };
        match rec {
            Record::Chunk { header, data } => match chunk_records(&header, &data) {
                // The whole chunk is checked first: a damaged chunk contributes nothing.
                Ok(raw) => {
                    rep.chunks += 1;
                    let mut at = 0;
                    while at < raw.len() {
                        let (op, len) = (raw[at], u64_at(&raw, at + 1) as usize);
                        let rec = mcap::parse_record(op, &raw[at + 9..at + 9 + len]);
                        match rec {
                            Ok(rec) => on_record(rec, &mut rep, &mut f)?,
                            Err(e) => {
                                rep.problem = Some(format!("bad record in the chunk at byte {offset}: {e}"));
                                break;
                            }
                        }
                        at += 9 + len;
                    }
                    if rep.problem.is_some() {
                        break;
                    }
                }
                Err(e) => {
                    rep.problem = Some(format!("damaged chunk at byte {offset}: {e}"));
                    break;
                }
            },
            Record::DataEnd(_) => rep.data_end = true,
            Record::Footer(_) => {
                let mut end = [0u8; 8];
                let n = read_full(&mut r, &mut end).map_err(io)?;
                if n == 8 && end == mcap::MAGIC {
                    rep.finished = true;
                    offset += 9 + len + 8;
                    rep.valid_bytes = offset;
                    continue;
                }
                rep.problem = Some(format!("footer at byte {offset} is not followed by the end magic"));
                break;
            }
            // Summary-section records repeat what the data section holds: not visited again.
            rec @ (Record::Schema { .. }
            | Record::Channel(_)
            | Record::Message { .. }
            | Record::Metadata(_))
                if !rep.data_end =>
            {
                on_record(rec, &mut rep, &mut f)?
            }
            _ => {}
        }
        offset += 9 + len;
        rep.valid_bytes = offset;
    }
    Ok(rep)
}

fn u64_at(b: &[u8], at: usize) -> u64 {
    let mut v = [0u8; 8];
    v.copy_from_slice(&b[at..at + 8]);
    u64::from_le_bytes(v)
}

/// Decompresses a chunk (bounded by [`MAX_RECORD_BYTES`]), checks its CRC and that its records
/// tile it exactly; returns the uncompressed records.
fn chunk_records(h: &mcap::records::ChunkHeader, data: &[u8]) -> Result<Vec<u8>, String> {
    if h.uncompressed_size > MAX_RECORD_BYTES {
        return Err(format!("uncompressed size {} is implausible", h.uncompressed_size));
    }
    let size = h.uncompressed_size as usize;
    let raw = match h.compression.as_str() {
        "zstd" => zstd::bulk::decompress(data, size).map_err(|e| format!("zstd: {e}"))?,
        "" => data.to_vec(),
        other => return Err(format!("unsupported compression {other:?}")),
    };
    if raw.len() != size {
        return Err(format!("{} bytes uncompressed, the header says {size}", raw.len()));
    }
    if h.uncompressed_crc != 0 && crc32fast::hash(&raw) != h.uncompressed_crc {
        return Err("CRC mismatch".into());
    }
    let mut at = 0usize;
    while at < raw.len() {
        if raw.len() - at < 9 {
            return Err(format!("record header cut at chunk offset {at}"));
        }
        let len = u64_at(&raw, at + 1);
        if len > (raw.len() - at - 9) as u64 {
            return Err(format!("record of {len} bytes overruns the chunk at offset {at}"));
        }
        at += 9 + len as usize;
    }
    Ok(raw)
}

fn read_full(r: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match r.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}

/// Visits every readable record of `path` in file order — chunk contents flattened, the
/// summary section skipped — as far as the file is intact (a truncated or damaged file yields
/// the records before the damage). Returns the check report; its `problem` says where and why
/// reading stopped. Readers of run logs (`vigil report`) use this instead of the indexed
/// reader so that a crashed agent's log reads too.
pub fn for_each_record(
    path: &Path,
    f: impl FnMut(Record<'_>) -> Result<(), LogsError>,
) -> Result<CheckReport, LogsError> {
    walk(path, f)
}

/// Checks a run log's integrity.
pub fn check(path: &Path) -> Result<CheckReport, LogsError> {
    walk(path, |_| Ok(()))
}

/// Rewrites the readable part of `input` into `output` (created; never overwritten), finished
/// with a summary. Returns the check report of the input.
pub fn recover(input: &Path, output: &Path) -> Result<CheckReport, LogsError> {
    let out_s = output.display().to_string();
    let file = File::options()
        .write(true)
        .create_new(true)
        .open(output)
        .map_err(|source| LogsError::Io { path: out_s.clone(), source })?;
    let werr = |source| LogsError::Write { path: out_s.clone(), source };
    let mut w = WriteOptions::new()
        .compression(Some(Compression::Zstd))
        .compression_threads(0)
        .profile("")
        .library(format!("vigil logs recover/{}", crate::VERSION))
        .create(BufWriter::new(file))
        .map_err(werr)?;
    let mut schemas: HashMap<u16, u16> = HashMap::new();
    let mut channels: HashMap<u16, u16> = HashMap::new();
    let rep = walk(input, |rec| {
        match rec {
            Record::Schema { header, data } => {
                let id = w.add_schema(&header.name, &header.encoding, &data).map_err(werr)?;
                schemas.insert(header.id, id);
            }
            Record::Channel(c) => {
                let schema_id =
                    if c.schema_id == 0 { 0 } else { schemas.get(&c.schema_id).copied().unwrap_or(0) };
                let id =
                    w.add_channel(schema_id, &c.topic, &c.message_encoding, &c.metadata).map_err(werr)?;
                channels.insert(c.id, id);
            }
            Record::Message { header, data } => {
                if let Some(&channel_id) = channels.get(&header.channel_id) {
                    w.write_to_known_channel(&MessageHeader { channel_id, ..header }, &data).map_err(werr)?;
                }
            }
            Record::Metadata(m) => w.write_metadata(&m).map_err(werr)?,
            _ => {}
        }
        Ok(())
    })?;
    w.finish().map_err(werr)?;
    Ok(rep)
}
