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
use crate::images::ColorImage;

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
        self.load_parts(index, true)
    }

    /// Decodes only the depth of keyframe `index`: the colour stays empty (0×0). The
    /// geometric prefilter reads nothing else, and the JPEG is the larger cost of a keyframe.
    pub fn load_depth(&self, index: u32) -> Result<KeyframeImages, ArchiveError> {
        self.load_parts(index, false)
    }

    fn load_parts(&self, index: u32, with_color: bool) -> Result<KeyframeImages, ArchiveError> {
        let record =
            self.record(index).cloned().ok_or_else(|| ArchiveError::NotFound(format!("keyframe {index}")))?;
        let name = format!("{:06}", index);
        let png_path = self.dir.join("kf").join(format!("{name}.png"));
        let png = fs::read(&png_path).map_err(io(&png_path))?;
        let depth =
            decode_png16(&png).map_err(|source| ArchiveError::Codec { path: png_path.clone(), source })?;
        let (dw, dh) = depth.dimensions();
        let color = if with_color {
            let jpg_path = self.dir.join("kf").join(format!("{name}.jpg"));
            let jpg = fs::read(&jpg_path).map_err(io(&jpg_path))?;
            let color =
                decode_jpeg(&jpg).map_err(|source| ArchiveError::Codec { path: jpg_path.clone(), source })?;
            let (w, h) = color.dimensions();
            if (w, h) != (record.width_px, record.height_px) {
                return Err(ArchiveError::Format {
                    path: jpg_path,
                    detail: format!(
                        "colour is {w}×{h}, the index says {}×{}",
                        record.width_px, record.height_px
                    ),
                });
            }
            color
        } else {
            ColorImage::new(0, 0)
        };
        if (dw, dh) != (record.width_px, record.height_px) {
            return Err(ArchiveError::Format {
                path: png_path,
                detail: format!(
                    "depth is {dw}×{dh}, the index says {}×{}",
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
/// A keyframe is held either whole ([`ImageCache::get`]) or as its depth alone
/// ([`ImageCache::get_depth`]), never both: asking for the whole of a depth-only entry replaces it.
#[derive(Debug)]
pub struct ImageCache {
    capacity_bytes: u64,
    used: u64,
    /// By (run id, keyframe index): the images, and whether the colour was decoded.
    map: HashMap<(u64, u32), (Arc<KeyframeImages>, bool)>,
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

    /// Keyframe `index` of `run`, colour and depth, decoded once and then served from memory.
    pub fn get(&mut self, run: &ArchivedRun, index: u32) -> Result<Arc<KeyframeImages>, ArchiveError> {
        self.lookup(run, index, true)
    }

    /// The depth of keyframe `index` of `run` (the colour may be empty): served from a whole
    /// entry when one is held, else decoded without the colour.
    pub fn get_depth(&mut self, run: &ArchivedRun, index: u32) -> Result<Arc<KeyframeImages>, ArchiveError> {
        self.lookup(run, index, false)
    }

    fn lookup(
        &mut self,
        run: &ArchivedRun,
        index: u32,
        need_color: bool,
    ) -> Result<Arc<KeyframeImages>, ArchiveError> {
        let key = (run.manifest.run_id, index);
        if let Some((img, whole)) = self.map.get(&key).cloned() {
            if let Some(pos) = self.order.iter().position(|k| *k == key) {
                self.order.remove(pos);
            }
            if whole || !need_color {
                self.hits += 1;
                self.order.push_back(key);
                return Ok(img);
            }
            // Held as depth only: replaced by the whole keyframe.
            self.map.remove(&key);
            self.used = self.used.saturating_sub(img.bytes());
        }
        self.misses += 1;
        let img = Arc::new(if need_color { run.load(index)? } else { run.load_depth(index)? });
        let bytes = img.bytes();
        while self.used + bytes > self.capacity_bytes && !self.order.is_empty() {
            if let Some(old) = self.order.pop_front()
                && let Some((o, _)) = self.map.remove(&old)
            {
                self.used = self.used.saturating_sub(o.bytes());
                self.evicted += 1;
            }
        }
        self.used += bytes;
        self.map.insert(key, (img.clone(), need_color));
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
