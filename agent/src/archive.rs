//! The run archive: every run's keyframes on disk — color JPEG, depth PNG-16, pose,
//! intrinsics — with an index, under the data directory. A baseline run's archive is the
//! reference later patrols of its site compare with; a patrol's own archive supplies the
//! "current" half of the evidence. It survives agent restarts.
//!
//! Layout: `<data_dir>/sites/<site>/<run>/run.json` (the [`RunManifest`], rewritten atomically
//! through a temporary file), `keyframes.jsonl` (one [`KeyframeRecord`] per line, appended
//! after the keyframe's image files are written, so a crash leaves at worst a torn last line,
//! which readers skip and count), `kf/<index>.jpg|.png`, for a baseline the
//! registration's vocabulary tree `vocabulary.bin` ([`vocabulary_path`]), and for an
//! unregistered patrol `registration.json` ([`write_registration`]): its keyframe poses stay
//! in the run's own odometry frame as the sensor gave them, and this file holds the
//! `baseline_from_run` alignment (state, inliers, residuals) that maps them into the
//! baseline's frame, as it stood when the run stopped.
//!
//! Writing happens on the archive's own thread behind a bounded queue
//! (`archive.queue_keyframes`): the mission never waits on the disk. Policy at the bounds:
//! - queue full → the keyframe is not archived (`archive_dropped_queue_full`, logged);
//! - disk budget (`archive.max_bytes`) reached → the oldest finished *patrol* runs are deleted
//!   first (`archive_runs_deleted`); baseline runs are never deleted automatically; when
//!   nothing can be freed the keyframe is refused (`archive_refused_disk_budget`).
//!
//! Reading: [`ArchivedRun::open`] loads a run's index; images are decoded on demand through
//! the bounded [`ImageCache`] (least recently used evicted first).

use std::collections::{HashMap, VecDeque};
use std::fs;
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

use ipc_types::RunKind;
use serde::{Deserialize, Serialize};
use thiserror::Error;
use tracing::{info, warn};

use crate::codec::{CodecError, decode_jpeg, decode_png16, encode_jpeg, encode_png16};
use crate::keyframe::SharedKeyframe;
use ipc_types::geometry::WorldFromCamera;
use ipc_types::geometry::{Intrinsics, PinholeCamera};

/// Archive format version written into manifests.
pub const ARCHIVE_VERSION: u32 = 1;

/// Archive configuration (`[archive]`).
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct ArchiveConfig {
    /// Root of the data directory (sites, runs, VLM queue).
    pub data_dir: PathBuf,
    /// Disk budget of the archive, bytes.
    pub max_bytes: u64,
    /// Keyframes waiting for the archive thread at most.
    pub queue_keyframes: usize,
    /// JPEG quality of archived color images.
    pub jpeg_quality: u8,
    /// Decoded keyframe images kept in memory, bytes.
    pub cache_bytes: u64,
}

impl Default for ArchiveConfig {
    fn default() -> Self {
        Self {
            data_dir: PathBuf::from("/var/lib/vigil"),
            max_bytes: 8 * 1024 * 1024 * 1024,
            queue_keyframes: 16,
            jpeg_quality: 90,
            cache_bytes: 256 * 1024 * 1024,
        }
    }
}

/// Errors of the archive.
#[derive(Debug, Error)]
pub enum ArchiveError {
    /// A file or directory operation failed.
    #[error("{path}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// A manifest or record could not be parsed or written.
    #[error("{path}: {detail}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        detail: String,
    },
    /// An image could not be encoded or decoded.
    #[error("{path}: {source}")]
    Codec {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: CodecError,
    },
    /// The run or keyframe is not in the archive.
    #[error("not in the archive: {0}")]
    NotFound(String),
    /// A name would leave the archive directory.
    #[error("invalid name {0:?}: 1..=128 characters of [A-Za-z0-9_.-], not starting with '.'")]
    BadName(String),
    /// A run folder of that name is already in the archive: a new run never writes into an
    /// old one.
    #[error("{0}: a run of that name is already archived")]
    Exists(PathBuf),
}

impl ArchiveError {
    /// Whether the disk (or the file system's quota) is full: the caller answers "insufficient
    /// storage", not an internal error.
    pub fn is_storage_full(&self) -> bool {
        match self {
            ArchiveError::Io { source, .. } => {
                matches!(source.kind(), std::io::ErrorKind::StorageFull | std::io::ErrorKind::QuotaExceeded)
                    || matches!(source.raw_os_error(), Some(libc::ENOSPC) | Some(libc::EDQUOT))
            }
            _ => false,
        }
    }
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> ArchiveError + '_ {
    move |source| ArchiveError::Io { path: path.to_owned(), source }
}

/// Checks a site or run name is one path component of safe characters (the one rule of
/// [`ipc_types::validate_name`], which the control service and the API apply too).
pub fn check_name(name: &str) -> Result<(), ArchiveError> {
    ipc_types::validate_name(name).map_err(|_| ArchiveError::BadName(name.to_owned()))
}

/// What a run's `run.json` says.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunManifest {
    /// Format version.
    pub version: u32,
    /// Run id.
    pub run_id: u64,
    /// Run name (the directory name).
    pub name: String,
    /// Site.
    pub site: String,
    /// Baseline or patrol.
    pub kind: RunKind,
    /// For a patrol: the baseline it is compared with.
    pub baseline: Option<String>,
    /// Start, milliseconds since the Unix epoch.
    pub started_ms: u64,
    /// Stop, when stopped cleanly.
    pub stopped_ms: Option<u64>,
    /// Keyframes archived.
    pub keyframes: u64,
    /// Keyframes not archived (queue full, disk budget, write errors).
    pub keyframes_lost: u64,
}

/// One archived keyframe (a line of `keyframes.jsonl`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KeyframeRecord {
    /// Keyframe index in its run.
    pub index: u32,
    /// Sensor stream.
    pub stream_id: u64,
    /// Frame id.
    pub frame_id: u64,
    /// Sensor stamp, nanoseconds.
    pub stamp_ns: u64,
    /// Width, pixels.
    pub width_px: u32,
    /// Height, pixels.
    pub height_px: u32,
    /// `fx, fy, cx, cy`, pixels.
    pub intrinsics: [f64; 4],
    /// `world_from_camera` translation, metres.
    pub translation_m: [f64; 3],
    /// `world_from_camera` rotation, unit quaternion `x, y, z, w`.
    pub quat_xyzw: [f64; 4],
    /// Metres per depth unit.
    pub depth_m_per_unit: f64,
    /// Bytes of the two image files.
    pub bytes: u64,
}

impl KeyframeRecord {
    /// The camera model.
    pub fn intrinsics(&self) -> Intrinsics {
        let [fx_px, fy_px, cx_px, cy_px] = self.intrinsics;
        Intrinsics { fx_px, fy_px, cx_px, cy_px }
    }

    /// The camera model and image size (the file keeps the fields flat, as it always has).
    pub fn camera(&self) -> PinholeCamera {
        PinholeCamera { intrinsics: self.intrinsics(), width_px: self.width_px, height_px: self.height_px }
    }

    /// `world_from_camera`.
    pub fn pose(&self) -> WorldFromCamera {
        WorldFromCamera::from_parts(self.translation_m, self.quat_xyzw)
    }
}

/// A decoded archived keyframe: the record and its images.
#[derive(Debug, Clone)]
pub struct KeyframeImages {
    /// The record.
    pub record: KeyframeRecord,
    /// RGB8, row-major.
    pub color: Vec<u8>,
    /// Depth units, row-major (0 = none).
    pub depth: Vec<u16>,
}

impl KeyframeImages {
    /// Bytes held in memory.
    pub fn bytes(&self) -> u64 {
        (self.color.len() + self.depth.len() * 2) as u64
    }
}

/// Where a baseline's vocabulary tree (registration) is saved: beside its keyframes,
/// `<data_dir>/sites/<site>/<run>/vocabulary.bin`.
pub fn vocabulary_path(data_dir: &Path, site: &str, run: &str) -> PathBuf {
    run_dir(data_dir, site, run).join("vocabulary.bin")
}

/// Where an unregistered patrol's alignment is saved: `<data_dir>/sites/<site>/<run>/registration.json`.
pub fn registration_path(data_dir: &Path, site: &str, run: &str) -> PathBuf {
    run_dir(data_dir, site, run).join("registration.json")
}

/// Saves an unregistered patrol's alignment beside its keyframes (atomically; unknown
/// figures are `null`). The run's folder must exist (it has archived keyframes).
pub fn write_registration(
    data_dir: &Path,
    site: &str,
    run: &str,
    status: &ipc_types::RegistrationStatus,
) -> Result<PathBuf, ArchiveError> {
    let path = registration_path(data_dir, site, run);
    let mut bytes = serde_json::to_vec_pretty(status)
        .map_err(|e| ArchiveError::Format { path: path.clone(), detail: e.to_string() })?;
    bytes.push(b'\n');
    write_atomic(&path, &bytes)?;
    Ok(path)
}

/// The active query set as the archive keeps it (`<data_dir>/queries.json`), so a restarted
/// agent asks the same questions as before: the detector still holds the set it last got.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SavedQueries {
    /// The set's version.
    pub version: u64,
    /// Its texts, in order.
    pub texts: Vec<String>,
}

/// Where the active query set is kept.
pub fn queries_path(data_dir: &Path) -> PathBuf {
    data_dir.join("queries.json")
}

/// Saves the active query set (atomically).
pub fn save_queries(data_dir: &Path, set: &ipc_types::QuerySet) -> Result<(), ArchiveError> {
    let path = queries_path(data_dir);
    fs::create_dir_all(data_dir).map_err(io(data_dir))?;
    let saved = SavedQueries { version: set.version, texts: set.to_vec() };
    let mut bytes = serde_json::to_vec_pretty(&saved)
        .map_err(|e| ArchiveError::Format { path: path.clone(), detail: e.to_string() })?;
    bytes.push(b'\n');
    write_atomic(&path, &bytes)
}

/// The query set saved by [`save_queries`]; `Ok(None)` when none was saved.
pub fn load_queries(data_dir: &Path) -> Result<Option<ipc_types::QuerySet>, ArchiveError> {
    let path = queries_path(data_dir);
    let bytes = match fs::read(&path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(ArchiveError::Io { path, source: e }),
    };
    let saved: SavedQueries = serde_json::from_slice(&bytes)
        .map_err(|e| ArchiveError::Format { path: path.clone(), detail: e.to_string() })?;
    ipc_types::QuerySet::new(saved.version, &saved.texts)
        .map(Some)
        .map_err(|e| ArchiveError::Format { path, detail: e.to_string() })
}

fn run_dir(data_dir: &Path, site: &str, run: &str) -> PathBuf {
    data_dir.join("sites").join(site).join(run)
}

/// Writes `bytes` to `path` atomically: a temporary file beside it, synced, then renamed.
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ArchiveError> {
    let tmp = path.with_extension("tmp");
    {
        let mut f = fs::File::create(&tmp).map_err(io(&tmp))?;
        f.write_all(bytes).map_err(io(&tmp))?;
        f.sync_all().map_err(io(&tmp))?;
    }
    fs::rename(&tmp, path).map_err(io(path))
}

fn write_manifest(dir: &Path, m: &RunManifest) -> Result<(), ArchiveError> {
    let path = dir.join("run.json");
    let text = serde_json::to_vec_pretty(m)
        .map_err(|e| ArchiveError::Format { path: path.clone(), detail: e.to_string() })?;
    write_atomic(&path, &text)
}

fn read_manifest(dir: &Path) -> Result<RunManifest, ArchiveError> {
    let path = dir.join("run.json");
    let text = fs::read(&path).map_err(io(&path))?;
    serde_json::from_slice(&text).map_err(|e| ArchiveError::Format { path, detail: e.to_string() })
}

/// Bytes the archive holds (every site's runs), as the disk budget counts them.
pub fn archive_bytes(data_dir: &Path) -> u64 {
    dir_bytes(&data_dir.join("sites"))
}

/// Bytes under `dir` (files only, not following links).
fn dir_bytes(dir: &Path) -> u64 {
    let mut total = 0;
    let mut stack = vec![dir.to_owned()];
    while let Some(d) = stack.pop() {
        let Ok(entries) = fs::read_dir(&d) else { continue };
        for e in entries.flatten() {
            let Ok(meta) = e.metadata() else { continue };
            if meta.is_dir() {
                stack.push(e.path());
            } else if meta.is_file() {
                total += meta.len();
            }
        }
    }
    total
}

/// Every run of the archive (unreadable manifests are skipped with a warning), oldest (lowest
/// run id) first.
pub fn list_runs(data_dir: &Path) -> Vec<RunManifest> {
    let mut out = Vec::new();
    let Ok(sites) = fs::read_dir(data_dir.join("sites")) else { return out };
    for site in sites.flatten() {
        let Ok(runs) = fs::read_dir(site.path()) else { continue };
        for run in runs.flatten() {
            match read_manifest(&run.path()) {
                Ok(m) => out.push(m),
                Err(e) => warn!("archive: skipping run directory: {e}"),
            }
        }
    }
    // Run ids only grow (each agent continues above every run on disk, see
    // [`highest_run_id`]); start times follow the wall clock, which can step back.
    out.sort_by_key(|m| (m.run_id, m.started_ms));
    out
}

/// The highest run id of any run folder of the archive (by folder name, so a run whose
/// manifest cannot be read still counts); 0 for an empty archive.
pub fn highest_run_id(data_dir: &Path) -> u64 {
    let Ok(sites) = fs::read_dir(data_dir.join("sites")) else { return 0 };
    sites
        .flatten()
        .filter_map(|site| fs::read_dir(site.path()).ok())
        .flat_map(|runs| runs.flatten())
        .filter_map(|run| crate::control::run_id_in(&run.file_name().to_string_lossy()))
        .max()
        .unwrap_or(0)
}

/// The latest baseline run of `site` with at least one keyframe.
pub fn latest_baseline(data_dir: &Path, site: &str) -> Option<RunManifest> {
    list_runs(data_dir)
        .into_iter()
        .rev()
        .find(|m| m.kind == RunKind::Baseline && m.site == site && m.keyframes > 0)
}

/// Counters of the archive writer (shared with its thread).
#[derive(Debug, Default)]
pub struct ArchiveCounters {
    /// Keyframes written.
    pub written: AtomicU64,
    /// Keyframes dropped because the queue was full.
    pub dropped_queue_full: AtomicU64,
    /// Keyframes refused at the disk budget.
    pub refused_disk_budget: AtomicU64,
    /// Keyframes lost to write or encode errors.
    pub write_errors: AtomicU64,
    /// Patrol runs deleted to stay within the budget.
    pub runs_deleted: AtomicU64,
    /// Bytes the archive uses (estimate kept up to date by the writer).
    pub bytes_used: AtomicU64,
    /// Keyframes waiting in the queue.
    pub queued: AtomicU64,
}

struct Job {
    geometry: SharedKeyframe,
    stream_id: u64,
    frame_id: u64,
    stamp_ns: u64,
}

/// Writes one run's keyframes on its own thread.
pub struct ArchiveWriter {
    tx: Option<SyncSender<Job>>,
    thread: Option<JoinHandle<RunManifest>>,
    counters: Arc<ArchiveCounters>,
    capacity: usize,
    dir: PathBuf,
}

impl std::fmt::Debug for ArchiveWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ArchiveWriter").field("dir", &self.dir).finish_non_exhaustive()
    }
}

impl ArchiveWriter {
    /// Creates the run's directory and manifest and starts the writer thread.
    pub fn start(cfg: &ArchiveConfig, manifest: RunManifest) -> Result<Self, ArchiveError> {
        check_name(&manifest.site)?;
        check_name(&manifest.name)?;
        let dir = run_dir(&cfg.data_dir, &manifest.site, &manifest.name);
        let kf = dir.join("kf");
        // Never into an old run's folder (its manifest and index would be overwritten).
        if let Some(parent) = dir.parent() {
            fs::create_dir_all(parent).map_err(io(parent))?;
        }
        match fs::create_dir(&dir) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => return Err(ArchiveError::Exists(dir)),
            Err(e) => return Err(ArchiveError::Io { path: dir, source: e }),
        }
        // A start that fails leaves nothing behind: no folder a later listing would mistake
        // for a run (the folder is this start's own).
        let created = fs::create_dir(&kf).map_err(io(&kf)).and_then(|()| write_manifest(&dir, &manifest));
        if let Err(e) = created {
            let _ = fs::remove_dir_all(&dir);
            return Err(e);
        }
        let counters = Arc::new(ArchiveCounters::default());
        counters.bytes_used.store(dir_bytes(&cfg.data_dir.join("sites")), Ordering::Relaxed);
        let (tx, rx) = std::sync::mpsc::sync_channel(cfg.queue_keyframes.max(1));
        let worker = Worker {
            cfg: cfg.clone(),
            dir: dir.clone(),
            manifest,
            counters: counters.clone(),
            index_file: None,
        };
        let thread = std::thread::Builder::new()
            .name("vigil-archive".into())
            .spawn(move || worker.run(rx))
            .map_err(io(&dir))?;
        Ok(Self { tx: Some(tx), thread: Some(thread), counters, capacity: cfg.queue_keyframes.max(1), dir })
    }

    /// Queues a keyframe; `false` when the queue is full (counted, the keyframe is not archived).
    pub fn offer(&self, geometry: SharedKeyframe, stream_id: u64, frame_id: u64, stamp_ns: u64) -> bool {
        self.enqueue(Job { geometry, stream_id, frame_id, stamp_ns }, false)
    }

    /// Queues a keyframe, waiting while the queue is full (offline tools and benchmarks, which
    /// must archive every keyframe; the mission uses [`Self::offer`]). `false` if the writer
    /// thread is gone.
    pub fn write_blocking(
        &self,
        geometry: SharedKeyframe,
        stream_id: u64,
        frame_id: u64,
        stamp_ns: u64,
    ) -> bool {
        self.enqueue(Job { geometry, stream_id, frame_id, stamp_ns }, true)
    }

    /// The queue bookkeeping of both: `queued` is raised before the send (the writer lowers it
    /// when it takes the job, possibly before `send` returns) and restored when the send fails.
    fn enqueue(&self, job: Job, wait: bool) -> bool {
        let Some(tx) = &self.tx else { return false };
        self.counters.queued.fetch_add(1, Ordering::Relaxed);
        let sent = if wait {
            tx.send(job).map_err(|_| TrySendError::Disconnected(()))
        } else {
            tx.try_send(job).map_err(|e| match e {
                TrySendError::Full(_) => TrySendError::Full(()),
                TrySendError::Disconnected(_) => TrySendError::Disconnected(()),
            })
        };
        match sent {
            Ok(()) => true,
            Err(e) => {
                self.counters.queued.fetch_sub(1, Ordering::Relaxed);
                if matches!(e, TrySendError::Full(())) {
                    let n = self.counters.dropped_queue_full.fetch_add(1, Ordering::Relaxed) + 1;
                    if n.is_power_of_two() {
                        warn!(dropped = n, "archive queue full: keyframe not archived");
                    }
                } else {
                    let n = self.counters.write_errors.fetch_add(1, Ordering::Relaxed) + 1;
                    if n.is_power_of_two() {
                        warn!(errors = n, "archive writer thread gone: keyframe not archived");
                    }
                }
                false
            }
        }
    }

    /// The shared counters.
    pub fn counters(&self) -> &Arc<ArchiveCounters> {
        &self.counters
    }

    /// Queue fill: waiting, bound.
    pub fn fill(&self) -> (u64, usize) {
        (self.counters.queued.load(Ordering::Relaxed), self.capacity)
    }

    /// The run's directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Writes what is queued, marks the run stopped and returns the final manifest.
    pub fn finish(mut self, stopped_ms: u64) -> Option<RunManifest> {
        self.tx.take();
        let mut m = self.thread.take()?.join().ok()?;
        m.stopped_ms = Some(stopped_ms);
        if let Err(e) = write_manifest(&self.dir, &m) {
            warn!("archive: final manifest not written: {e}");
        }
        Some(m)
    }
}

impl Drop for ArchiveWriter {
    fn drop(&mut self) {
        self.tx.take();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

struct Worker {
    cfg: ArchiveConfig,
    dir: PathBuf,
    manifest: RunManifest,
    counters: Arc<ArchiveCounters>,
    index_file: Option<fs::File>,
}

impl Worker {
    fn run(mut self, rx: Receiver<Job>) -> RunManifest {
        while let Ok(job) = rx.recv() {
            self.counters.queued.fetch_sub(1, Ordering::Relaxed);
            match self.write(&job) {
                Ok(true) => {
                    self.manifest.keyframes += 1;
                    self.counters.written.fetch_add(1, Ordering::Relaxed);
                    // The manifest's count is refreshed now and then so a crash loses little.
                    if self.manifest.keyframes.is_power_of_two() || self.manifest.keyframes.is_multiple_of(32)
                    {
                        let _ = write_manifest(&self.dir, &self.manifest);
                    }
                }
                Ok(false) => self.manifest.keyframes_lost += 1,
                Err(e) => {
                    self.manifest.keyframes_lost += 1;
                    let n = self.counters.write_errors.fetch_add(1, Ordering::Relaxed) + 1;
                    if n.is_power_of_two() {
                        warn!(errors = n, "archive: keyframe not written: {e}");
                    }
                }
            }
        }
        let _ = write_manifest(&self.dir, &self.manifest);
        self.manifest
    }

    /// Frees space by deleting the oldest finished patrol runs; whether `need` bytes fit.
    fn make_room(&mut self, need: u64) -> bool {
        let used = self.counters.bytes_used.load(Ordering::Relaxed);
        if used + need <= self.cfg.max_bytes {
            return true;
        }
        for m in list_runs(&self.cfg.data_dir) {
            if m.kind != RunKind::Patrol || m.stopped_ms.is_none() || m.name == self.manifest.name {
                continue;
            }
            let dir = run_dir(&self.cfg.data_dir, &m.site, &m.name);
            let freed = dir_bytes(&dir);
            if fs::remove_dir_all(&dir).is_ok() {
                self.counters.runs_deleted.fetch_add(1, Ordering::Relaxed);
                let left = self.counters.bytes_used.load(Ordering::Relaxed).saturating_sub(freed);
                self.counters.bytes_used.store(left, Ordering::Relaxed);
                info!(run = %m.name, freed, "archive: deleted an old patrol run to stay within the disk budget");
                if left + need <= self.cfg.max_bytes {
                    return true;
                }
            }
        }
        false
    }

    fn write(&mut self, job: &Job) -> Result<bool, ArchiveError> {
        let g = &job.geometry;
        let name = format!("{:06}", g.keyframe_index);
        let jpg_path = self.dir.join("kf").join(format!("{name}.jpg"));
        let png_path = self.dir.join("kf").join(format!("{name}.png"));
        let jpg = encode_jpeg(&g.color, g.camera.width_px, g.camera.height_px, self.cfg.jpeg_quality)
            .map_err(|source| ArchiveError::Codec { path: jpg_path.clone(), source })?;
        let png = encode_png16(&g.depth, g.camera.width_px, g.camera.height_px)
            .map_err(|source| ArchiveError::Codec { path: png_path.clone(), source })?;
        let bytes = (jpg.len() + png.len()) as u64;
        if !self.make_room(bytes + 512) {
            let n = self.counters.refused_disk_budget.fetch_add(1, Ordering::Relaxed) + 1;
            if n.is_power_of_two() {
                warn!(
                    refused = n,
                    budget = self.cfg.max_bytes,
                    "archive disk budget reached: keyframe refused"
                );
            }
            return Ok(false);
        }
        fs::write(&jpg_path, &jpg).map_err(io(&jpg_path))?;
        fs::write(&png_path, &png).map_err(io(&png_path))?;
        let record = KeyframeRecord {
            index: g.keyframe_index,
            stream_id: job.stream_id,
            frame_id: job.frame_id,
            stamp_ns: job.stamp_ns,
            width_px: g.camera.width_px,
            height_px: g.camera.height_px,
            intrinsics: {
                let k = g.camera.intrinsics;
                [k.fx_px, k.fy_px, k.cx_px, k.cy_px]
            },
            translation_m: g.world_from_camera.translation_m(),
            quat_xyzw: g.world_from_camera.quat_xyzw(),
            depth_m_per_unit: g.depth_m_per_unit,
            bytes,
        };
        let index_path = self.dir.join("keyframes.jsonl");
        if self.index_file.is_none() {
            let f = fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(&index_path)
                .map_err(io(&index_path))?;
            self.index_file = Some(f);
        }
        let mut line = serde_json::to_vec(&record)
            .map_err(|e| ArchiveError::Format { path: index_path.clone(), detail: e.to_string() })?;
        line.push(b'\n');
        if let Some(f) = self.index_file.as_mut() {
            f.write_all(&line).map_err(io(&index_path))?;
        }
        self.counters.bytes_used.fetch_add(bytes + line.len() as u64, Ordering::Relaxed);
        Ok(true)
    }
}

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
        let (color, w, h) =
            decode_jpeg(&jpg).map_err(|source| ArchiveError::Codec { path: jpg_path.clone(), source })?;
        let (depth, dw, dh) =
            decode_png16(&png).map_err(|source| ArchiveError::Codec { path: png_path.clone(), source })?;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::keyframe::KeyframeGeometry;

    fn geometry(index: u32) -> KeyframeGeometry {
        let (w, h) = (32u32, 24u32);
        KeyframeGeometry {
            keyframe_index: index,
            camera: PinholeCamera {
                intrinsics: Intrinsics { fx_px: 30.0, fy_px: 30.0, cx_px: 15.5, cy_px: 11.5 },
                width_px: w,
                height_px: h,
            },
            world_from_camera: WorldFromCamera::from_parts([index as f64, 0.0, 1.0], [0.0, 0.0, 0.0, 1.0]),
            depth_m_per_unit: 0.001,
            depth: (0..w * h).map(|i| 1000 + i as u16).collect(),
            color: (0..w * h * 3).map(|i| (i % 251) as u8).collect(),
        }
    }

    fn manifest(name: &str, kind: RunKind, started_ms: u64) -> RunManifest {
        RunManifest {
            version: ARCHIVE_VERSION,
            run_id: started_ms,
            name: name.into(),
            site: "lab".into(),
            kind,
            baseline: None,
            started_ms,
            stopped_ms: None,
            keyframes: 0,
            keyframes_lost: 0,
        }
    }

    #[test]
    fn a_run_is_written_read_back_and_survives_a_torn_index_line() {
        let tmp = tempdir();
        let cfg = ArchiveConfig { data_dir: tmp.clone(), ..ArchiveConfig::default() };
        let w = ArchiveWriter::start(&cfg, manifest("lab-baseline-1", RunKind::Baseline, 1)).unwrap();
        for i in 0..5 {
            assert!(w.offer(Arc::new(geometry(i)), 7, 100 + u64::from(i), 0));
        }
        let m = w.finish(99).unwrap();
        assert_eq!(m.keyframes, 5);
        assert_eq!(m.stopped_ms, Some(99));
        // A crash mid-append leaves a torn line: it is skipped and counted.
        let idx = tmp.join("sites/lab/lab-baseline-1/keyframes.jsonl");
        let mut f = fs::OpenOptions::new().append(true).open(&idx).unwrap();
        f.write_all(b"{\"index\": 5, \"stre").unwrap();
        let run = ArchivedRun::open(&tmp, "lab", "lab-baseline-1").unwrap();
        assert_eq!(run.records.len(), 5);
        assert_eq!(run.bad_lines, 1);
        let img = run.load(3).unwrap();
        assert_eq!(img.depth, geometry(3).depth);
        assert_eq!(img.record.translation_m, [3.0, 0.0, 1.0]);
        assert_eq!(img.color.len(), 32 * 24 * 3);
        let mut cache = ImageCache::new(img.bytes() * 2);
        for i in [0, 1, 0, 2, 3] {
            cache.get(&run, i).unwrap();
        }
        assert_eq!((cache.hits, cache.misses), (1, 4));
        assert!(cache.fill().0 <= cache.fill().1);
        assert!(cache.evicted >= 2);
        assert_eq!(latest_baseline(&tmp, "lab").map(|m| m.name), Some("lab-baseline-1".to_owned()));
        assert!(latest_baseline(&tmp, "elsewhere").is_none());
        assert!(matches!(ArchivedRun::open(&tmp, "lab", "../etc"), Err(ArchiveError::BadName(_))));
        assert!(matches!(ArchivedRun::open(&tmp, "lab", "nope"), Err(ArchiveError::NotFound(_))));
        let _ = fs::remove_dir_all(&tmp);
    }

    #[test]
    fn the_disk_budget_deletes_old_patrols_never_baselines() {
        let tmp = tempdir();
        let one = {
            let cfg = ArchiveConfig { data_dir: tmp.clone(), ..ArchiveConfig::default() };
            let w = ArchiveWriter::start(&cfg, manifest("lab-baseline-1", RunKind::Baseline, 1)).unwrap();
            w.offer(Arc::new(geometry(0)), 1, 1, 0);
            w.finish(2).unwrap();
            let w = ArchiveWriter::start(&cfg, manifest("lab-patrol-2", RunKind::Patrol, 3)).unwrap();
            w.offer(Arc::new(geometry(0)), 1, 1, 0);
            w.finish(4).unwrap();
            dir_bytes(&tmp.join("sites/lab/lab-patrol-2"))
        };
        // Room for what exists plus about one more keyframe: the old patrol must go.
        let used = dir_bytes(&tmp.join("sites"));
        let cfg =
            ArchiveConfig { data_dir: tmp.clone(), max_bytes: used + one / 2, ..ArchiveConfig::default() };
        let w = ArchiveWriter::start(&cfg, manifest("lab-patrol-3", RunKind::Patrol, 5)).unwrap();
        w.offer(Arc::new(geometry(0)), 1, 1, 0);
        let counters = w.counters().clone();
        w.finish(6).unwrap();
        assert_eq!(counters.runs_deleted.load(Ordering::Relaxed), 1);
        assert!(!tmp.join("sites/lab/lab-patrol-2").exists());
        assert!(tmp.join("sites/lab/lab-baseline-1").exists());
        // A budget smaller than the baseline alone: the finished patrol goes, the baseline stays,
        // and the keyframe is refused (counted), not written.
        let cfg = ArchiveConfig { max_bytes: 1, ..cfg };
        let w = ArchiveWriter::start(&cfg, manifest("lab-patrol-4", RunKind::Patrol, 7)).unwrap();
        w.offer(Arc::new(geometry(0)), 1, 1, 0);
        let counters = w.counters().clone();
        let m = w.finish(8).unwrap();
        assert_eq!(m.keyframes, 0);
        assert_eq!(m.keyframes_lost, 1);
        assert_eq!(counters.refused_disk_budget.load(Ordering::Relaxed), 1);
        assert!(!tmp.join("sites/lab/lab-patrol-3").exists());
        assert!(tmp.join("sites/lab/lab-baseline-1").exists());
        let _ = fs::remove_dir_all(&tmp);
    }

    fn tempdir() -> PathBuf {
        static N: AtomicU64 = AtomicU64::new(0);
        let p = std::env::temp_dir().join(format!(
            "vigil-archive-test-{}-{}",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        ));
        let _ = fs::remove_dir_all(&p);
        fs::create_dir_all(&p).unwrap();
        p
    }
}
