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

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use ipc_types::RunKind;
use serde::{Deserialize, Serialize};
use thiserror::Error;
use tracing::warn;

use crate::codec::CodecError;
use crate::images::{ColorImage, DepthImage};
use ipc_types::geometry::WorldFromCamera;
use ipc_types::geometry::{Intrinsics, PinholeCamera};

mod reader;
mod writer;

pub use reader::{ArchivedRun, ImageCache, SharedCache};
pub use writer::{ArchiveCounters, ArchiveWriter};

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
    /// Decoded keyframe images the change filter keeps in memory, bytes (least recently used
    /// evicted first; the prefilter's baseline keyframes are held as depth only). The default
    /// (32 MiB: ~21 whole keyframes at 640×480, ~54 depth-only) keeps the agent's peak
    /// RSS near 150 MB; a larger cache only shortens the verdicts after a patrol.
    pub cache_bytes: u64,
}

impl Default for ArchiveConfig {
    fn default() -> Self {
        Self {
            data_dir: PathBuf::from("/var/lib/vigil"),
            max_bytes: 8 * 1024 * 1024 * 1024,
            queue_keyframes: 16,
            jpeg_quality: 90,
            cache_bytes: 32 * 1024 * 1024,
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
    /// RGB8, the record's size; empty (0×0) when only the depth was read
    /// ([`ArchivedRun::load_depth`]).
    pub color: ColorImage,
    /// Depth units (0 = none), the record's size.
    pub depth: DepthImage,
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

#[cfg(test)]
mod tests;
