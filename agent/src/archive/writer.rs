//! The archive's writer: one run's keyframes encoded and written on the archive's own thread
//! behind a bounded queue, with the disk budget enforced by deleting old patrol runs.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::thread::JoinHandle;

use ipc_types::{CounterEntry, QueueFill, RunKind};
use tracing::{info, warn};

use super::{
    ArchiveConfig, ArchiveError, KeyframeRecord, RunManifest, check_name, dir_bytes, io, list_runs, run_dir,
    write_manifest,
};
use crate::keyframe::SharedKeyframe;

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

impl ArchiveCounters {
    /// Status: the archive's counters.
    pub fn entries(&self) -> Vec<CounterEntry> {
        CounterEntry::of_atomics(&[
            ("archive_keyframes_written", &self.written),
            ("archive_dropped_queue_full", &self.dropped_queue_full),
            ("archive_refused_disk_budget", &self.refused_disk_budget),
            ("archive_write_errors", &self.write_errors),
            ("archive_runs_deleted", &self.runs_deleted),
        ])
    }

    /// Status: bytes used of the disk budget, keyframes refused at it as its drops.
    pub fn disk_fill(&self, budget_bytes: u64) -> QueueFill {
        QueueFill::new(
            "archive_disk_bytes",
            self.bytes_used.load(Ordering::Relaxed),
            budget_bytes,
            self.refused_disk_budget.load(Ordering::Relaxed),
        )
    }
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

    /// Status: keyframes waiting to be written, those dropped at the bound as its drops.
    pub fn fill(&self) -> QueueFill {
        QueueFill::new(
            "archive_queue",
            self.counters.queued.load(Ordering::Relaxed),
            self.capacity as u64,
            self.counters.dropped_queue_full.load(Ordering::Relaxed),
        )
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
        // Shared with the run log, which records the same bytes.
        let jpg = (g.encoded.jpeg(&g.color, self.cfg.jpeg_quality))
            .map_err(|source| ArchiveError::Codec { path: jpg_path.clone(), source })?;
        let png = (g.encoded.png16(&g.depth))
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
