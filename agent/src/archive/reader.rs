//! Reading the archive back: a run's index opened from disk and its keyframes decoded on
//! demand, through a bounded least-recently-used cache of decoded images.

use std::collections::{HashMap, VecDeque};
use std::fs;
use std::io::BufRead;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use tracing::warn;

use super::{
    ArchiveError, KeyframeImages, KeyframeRecord, RunManifest, check_name, io, read_manifest, run_dir,
};
use crate::codec::{decode_jpeg, decode_png16};

/// A run read back from the archive.
#[derive(Debug, Clone)]
pub struct ArchivedRun {
    /// The manifest.
    pub manifest: RunManifest,
    /// Its keyframes, by index order of the file.
    pub records: Vec<KeyframeRecord>,
    /// Index lines that could not be parsed (a torn last line after a crash).
    pub bad_lines: u64,
    dir: PathBuf,
    by_index: HashMap<u32, usize>,
}

impl ArchivedRun {
    /// Opens a run's manifest and index.
    pub fn open(data_dir: &Path, site: &str, run: &str) -> Result<Self, ArchiveError> {
        check_name(site)?;
        check_name(run)?;
        let dir = run_dir(data_dir, site, run);
        if !dir.is_dir() {
            return Err(ArchiveError::NotFound(format!("run {run} of site {site}")));
        }
        let manifest = read_manifest(&dir)?;
        let mut records = Vec::new();
        let mut bad_lines = 0;
        let path = dir.join("keyframes.jsonl");
        match fs::File::open(&path) {
            Ok(f) => {
                for line in std::io::BufReader::new(f).split(b'\n') {
                    let line = line.map_err(io(&path))?;
                    if line.is_empty() {
                        continue;
                    }
                    match serde_json::from_slice::<KeyframeRecord>(&line) {
                        Ok(r) => records.push(r),
                        Err(_) => bad_lines += 1,
                    }
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(ArchiveError::Io { path, source: e }),
        }
        if bad_lines > 0 {
            warn!(run, bad_lines, "archive: unreadable index lines skipped");
        }
        let by_index = records.iter().enumerate().map(|(i, r)| (r.index, i)).collect();
        Ok(Self { manifest, records, bad_lines, dir, by_index })
    }

    /// The record of keyframe `index`.
    pub fn record(&self, index: u32) -> Option<&KeyframeRecord> {
        self.by_index.get(&index).and_then(|&i| self.records.get(i))
    }

    /// Decodes keyframe `index` from disk (use an [`ImageCache`] to avoid doing it twice).
    pub fn load(&self, index: u32) -> Result<KeyframeImages, ArchiveError> {
        let record =
            self.record(index).cloned().ok_or_else(|| ArchiveError::NotFound(format!("keyframe {index}")))?;
        let name = format!("{:06}", index);
        let jpg_path = self.dir.join("kf").join(format!("{name}.jpg"));
        let png_path = self.dir.join("kf").join(format!("{name}.png"));
        let jpg = fs::read(&jpg_path).map_err(io(&jpg_path))?;
        let png = fs::read(&png_path).map_err(io(&png_path))?;
        let color =
            decode_jpeg(&jpg).map_err(|source| ArchiveError::Codec { path: jpg_path.clone(), source })?;
        let depth =
            decode_png16(&png).map_err(|source| ArchiveError::Codec { path: png_path.clone(), source })?;
        let ((w, h), (dw, dh)) = (color.dimensions(), depth.dimensions());
        if (w, h) != (record.width_px, record.height_px) || (dw, dh) != (w, h) {
            return Err(ArchiveError::Format {
                path: jpg_path,
                detail: format!(
                    "images are {w}×{h} and {dw}×{dh}, the index says {}×{}",
                    record.width_px, record.height_px
                ),
            });
        }
        Ok(KeyframeImages { record, color, depth })
    }

    /// The run's directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }
}

/// Decoded keyframes kept in memory, bounded in bytes; the least recently used goes first.
#[derive(Debug)]
pub struct ImageCache {
    capacity_bytes: u64,
    used: u64,
    map: HashMap<(u64, u32), Arc<KeyframeImages>>,
    order: VecDeque<(u64, u32)>,
    /// Lookups answered from memory.
    pub hits: u64,
    /// Lookups that decoded from disk.
    pub misses: u64,
    /// Entries evicted at the bound.
    pub evicted: u64,
}

impl ImageCache {
    /// A cache of at most `capacity_bytes` of decoded images (at least one image is kept).
    pub fn new(capacity_bytes: u64) -> Self {
        Self {
            capacity_bytes,
            used: 0,
            map: HashMap::new(),
            order: VecDeque::new(),
            hits: 0,
            misses: 0,
            evicted: 0,
        }
    }

    /// Keyframe `index` of `run`, decoded once and then served from memory.
    pub fn get(&mut self, run: &ArchivedRun, index: u32) -> Result<Arc<KeyframeImages>, ArchiveError> {
        let key = (run.manifest.run_id, index);
        if let Some(img) = self.map.get(&key).cloned() {
            self.hits += 1;
            if let Some(pos) = self.order.iter().position(|k| *k == key) {
                self.order.remove(pos);
            }
            self.order.push_back(key);
            return Ok(img);
        }
        self.misses += 1;
        let img = Arc::new(run.load(index)?);
        let bytes = img.bytes();
        while self.used + bytes > self.capacity_bytes && !self.order.is_empty() {
            if let Some(old) = self.order.pop_front()
                && let Some(o) = self.map.remove(&old)
            {
                self.used = self.used.saturating_sub(o.bytes());
                self.evicted += 1;
            }
        }
        self.used += bytes;
        self.map.insert(key, img.clone());
        self.order.push_back(key);
        Ok(img)
    }

    /// Bytes held and the bound.
    pub fn fill(&self) -> (u64, u64) {
        (self.used, self.capacity_bytes)
    }
}

/// A shared cache (the mission and the change worker read through the same one).
pub type SharedCache = Arc<Mutex<ImageCache>>;
