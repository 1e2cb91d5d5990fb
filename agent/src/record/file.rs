//! One run's MCAP file (and its rotated parts): opening with the metadata record, schemas
//! and channels registered on first use, the byte count that drives rotation and the disk
//! budget, the time-bound chunk flush, and finishing.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use mcap::records::{MessageHeader, Metadata};
use mcap::{Compression, WriteOptions, Writer};

use super::channels::{Encoded, SchemaKind};
use super::item::RunInfo;

/// Why a run file could not be opened or written.
#[derive(Debug, thiserror::Error)]
pub enum FileError {
    /// File system error.
    #[error("{path}: {source}")]
    Io {
        /// The file or folder.
        path: String,
        /// The error.
        source: std::io::Error,
    },
    /// The MCAP writer failed.
    #[error("{path}: mcap: {source}")]
    Mcap {
        /// The file.
        path: String,
        /// The error.
        source: mcap::McapError,
    },
}

/// Counts the bytes that reach the file (the highest position written).
struct Counting<W> {
    inner: W,
    pos: u64,
    size: Arc<AtomicU64>,
}

impl<W: Write> Write for Counting<W> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.pos += n as u64;
        self.size.fetch_max(self.pos, Ordering::Relaxed);
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

impl<W: Seek> Seek for Counting<W> {
    fn seek(&mut self, to: SeekFrom) -> std::io::Result<u64> {
        self.pos = self.inner.seek(to)?;
        Ok(self.pos)
    }
}

/// Settings a run file needs.
#[derive(Debug, Clone)]
pub struct FileOptions {
    /// Folder.
    pub dir: PathBuf,
    /// Uncompressed chunk size bound.
    pub chunk_bytes: u64,
    /// zstd level.
    pub zstd_level: u32,
}

/// An open MCAP file.
pub struct RunFile {
    writer: Writer<Counting<BufWriter<File>>>,
    path: PathBuf,
    size: Arc<AtomicU64>,
    channels: HashMap<String, u16>,
    schemas: HashMap<SchemaKind, u16>,
    /// Messages written since the last flush.
    pub dirty: bool,
}

/// Total size of the `.mcap` files in `dir`, bytes.
pub fn dir_usage(dir: &Path) -> u64 {
    let Ok(entries) = std::fs::read_dir(dir) else { return 0 };
    entries
        .filter_map(Result::ok)
        .filter(|e| e.path().extension().is_some_and(|x| x == "mcap"))
        .filter_map(|e| e.metadata().ok())
        .map(|m| m.len())
        .sum()
}

/// The highest run id of the run logs in `dir` (`<run>-<unix s>[.<part>].mcap`); 0 when none.
pub fn highest_run_id(dir: &Path) -> u64 {
    let Ok(entries) = std::fs::read_dir(dir) else { return 0 };
    entries
        .filter_map(Result::ok)
        .filter(|e| e.path().extension().is_some_and(|x| x == "mcap"))
        .filter_map(|e| crate::control::run_id_in(&e.file_name().to_string_lossy()))
        .max()
        .unwrap_or(0)
}

fn safe_name(name: &str) -> String {
    let s: String = name
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '_' { c } else { '_' })
        .collect();
    if s.is_empty() { "run".into() } else { s }
}

impl RunFile {
    /// Creates `<dir>/<run>-<unix s>[.<part>].mcap` (never overwriting) and writes the
    /// metadata records.
    pub fn create(
        opts: &FileOptions,
        info: &RunInfo,
        started_unix_s: u64,
        part: u32,
    ) -> Result<Self, FileError> {
        let io = |path: &Path| {
            let path = path.display().to_string();
            move |source| FileError::Io { path, source }
        };
        std::fs::create_dir_all(&opts.dir).map_err(io(&opts.dir))?;
        let path = Self::path_of(opts, info, started_unix_s, part);
        let file = File::options().write(true).create_new(true).open(&path).map_err(io(&path))?;
        // A file this call created but could not start is no log: it goes again.
        Self::start(file, path.clone(), opts, info, started_unix_s, part).inspect_err(|_| {
            let _ = std::fs::remove_file(&path);
        })
    }

    /// Where [`Self::create`] puts part `part` of the run.
    pub fn path_of(opts: &FileOptions, info: &RunInfo, started_unix_s: u64, part: u32) -> PathBuf {
        let stem = format!("{}-{started_unix_s}", safe_name(&info.run.name));
        let name = if part == 0 { format!("{stem}.mcap") } else { format!("{stem}.{part}.mcap") };
        opts.dir.join(name)
    }

    /// Writes the header and the metadata records into a file just created at `path` (the MCAP
    /// writer asks for the stream position, which flushes: on a full disk this fails).
    fn start(
        file: File,
        path: PathBuf,
        opts: &FileOptions,
        info: &RunInfo,
        started_unix_s: u64,
        part: u32,
    ) -> Result<Self, FileError> {
        let size = Arc::new(AtomicU64::new(0));
        let sink = Counting { inner: BufWriter::with_capacity(256 * 1024, file), pos: 0, size: size.clone() };
        let mcap_err = |path: &Path| {
            let path = path.display().to_string();
            move |source| FileError::Mcap { path, source }
        };
        let options = WriteOptions::new()
            .compression(Some(Compression::Zstd))
            .compression_level(opts.zstd_level)
            // Compress on this (the recorder's) thread only: the edge computer has 2 cores.
            .compression_threads(0)
            .chunk_size(Some(opts.chunk_bytes))
            .profile("")
            .library(format!("vigil-agent/{}", info.version));
        let mut writer = options.create(sink).map_err(mcap_err(&path))?;
        let r = &info.run;
        let mut run = BTreeMap::new();
        run.insert("run_id".to_owned(), r.run_id.to_string());
        run.insert("name".to_owned(), r.name.clone());
        run.insert("site".to_owned(), r.site.clone());
        run.insert("kind".to_owned(), format!("{:?}", r.kind));
        run.insert("baseline".to_owned(), r.baseline.clone().unwrap_or_default());
        run.insert("version".to_owned(), info.version.clone());
        run.insert("service_prefix".to_owned(), info.service_prefix.clone());
        run.insert("started_unix_s".to_owned(), started_unix_s.to_string());
        run.insert("part".to_owned(), part.to_string());
        writer
            .write_metadata(&Metadata { name: "vigil.run".into(), metadata: run })
            .map_err(mcap_err(&path))?;
        let mut config = BTreeMap::new();
        config.insert("config".to_owned(), info.config.clone());
        writer
            .write_metadata(&Metadata { name: "vigil.config".into(), metadata: config })
            .map_err(mcap_err(&path))?;
        Ok(Self { writer, path, size, channels: HashMap::new(), schemas: HashMap::new(), dirty: false })
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Bytes handed to the file so far.
    pub fn bytes(&self) -> u64 {
        self.size.load(Ordering::Relaxed)
    }

    fn err(&self) -> impl FnOnce(mcap::McapError) -> FileError + use<> {
        let path = self.path.display().to_string();
        move |source| FileError::Mcap { path, source }
    }

    fn channel(&mut self, topic: &str, kind: SchemaKind) -> Result<u16, FileError> {
        if let Some(&id) = self.channels.get(topic) {
            return Ok(id);
        }
        let (name, encoding, data, message_encoding) = kind.schema();
        let schema_id = match self.schemas.get(&kind) {
            Some(&id) => id,
            None => {
                let id = self
                    .writer
                    .add_schema(&name, encoding, &data)
                    .map_err(|source| FileError::Mcap { path: self.path.display().to_string(), source })?;
                self.schemas.insert(kind, id);
                id
            }
        };
        let id = self
            .writer
            .add_channel(schema_id, topic, message_encoding, &BTreeMap::new())
            .map_err(|source| FileError::Mcap { path: self.path.display().to_string(), source })?;
        self.channels.insert(topic.to_owned(), id);
        Ok(id)
    }

    /// Writes one message.
    pub fn write(&mut self, msg: &Encoded, log_time_ns: u64, publish_time_ns: u64) -> Result<(), FileError> {
        let channel_id = self.channel(&msg.topic, msg.schema)?;
        let header = MessageHeader {
            channel_id,
            sequence: msg.sequence,
            log_time: log_time_ns,
            publish_time: publish_time_ns,
        };
        let path = self.path.display().to_string();
        self.writer
            .write_to_known_channel(&header, &msg.data)
            .map_err(|source| FileError::Mcap { path, source })?;
        self.dirty = true;
        Ok(())
    }

    /// Closes the open chunk and hands everything to the OS: a crash after this loses
    /// nothing written before it.
    pub fn flush(&mut self) -> Result<(), FileError> {
        self.dirty = false;
        let e = self.err();
        let r = self.writer.flush();
        r.map_err(e)
    }

    /// Writes the summary and the end magic, and hands the file's last bytes to the OS.
    ///
    /// The MCAP writer's `finish` leaves its last records in our buffer; the buffer is flushed
    /// here, where a refusal (a full disk) is an error, and not in its drop, which would swallow
    /// the error and leave a file cut short (or empty) that was counted as finished.
    pub fn finish(mut self) -> Result<PathBuf, FileError> {
        let e = self.err();
        self.writer.finish().map_err(e)?;
        let Self { writer, path, .. } = self;
        let io = |source| FileError::Io { path: path.display().to_string(), source };
        writer.into_inner().inner.into_inner().map_err(|e| io(e.into_error()))?;
        Ok(path)
    }
}
