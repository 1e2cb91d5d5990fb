//! The change worker: assesses clusters on its own thread so the mission loop never waits for
//! image decoding or comparisons.
//!
//! The mission sends [`Batch`]es (a run's clusters, snapshotted with their voxels and views)
//! through a bounded queue (`change.queue_batches`); [`ChangeWorker::submit`] returns the batch
//! when the queue is full, and the mission keeps it and retries on a later tick, so nothing is
//! lost. Outcomes come back through [`ChangeWorker::poll`]; the worker rings the mission's
//! [`Doorbell`] after each batch. The worker keeps the decoded images
//! in its own bounded [`ImageCache`] and the last baseline's camera index.
//!
//! Evidence (composed pairs, JPEG) is written under the current run's directory
//! (`evidence/<query>-<cluster>-<k>.jpg`, and `evidence/<query>-<cluster>.json` naming the
//! keyframes of each pair with both cameras in the baseline's frame) for clusters the mission
//! asks it for, at most `change.max_evidence_clusters` per run (counted beyond; past the
//! bound, clusters the prefilter cannot decide still get their evidence in memory for the VLM
//! and the run log).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::thread::JoinHandle;

use tracing::warn;

use super::matching::BaselineIndex;
use super::{Assessment, ChangeConfig, ClusterCase, Sources, assess, evidence};
use crate::archive::{ArchivedRun, ImageCache};
use crate::doorbell::Doorbell;
use crate::fusion::{ClusterSummary, View};

/// One cluster to assess.
#[derive(Debug, Clone)]
pub struct ClusterJob {
    /// Query.
    pub query: String,
    /// Summary at the time of the snapshot.
    pub summary: ClusterSummary,
    /// Voxel centroids (empty for retired clusters).
    pub voxels: Vec<[f64; 3]>,
    /// Views in the current run.
    pub views: Vec<View>,
    /// Write and return the composed evidence of its pairs.
    pub want_evidence: bool,
}

/// Clusters of one run to assess against one baseline.
#[derive(Debug, Clone)]
pub struct Batch {
    /// Data directory of the archive.
    pub data_dir: PathBuf,
    /// Run id.
    pub run_id: u64,
    /// Site.
    pub site: String,
    /// Current run name.
    pub run: String,
    /// Baseline run name.
    pub baseline: String,
    /// How the run's archived poses map into the baseline's frame (an unregistered patrol's
    /// alignment as it stood when the batch was made).
    pub frame: super::camera::RunFrame,
    /// The clusters.
    pub jobs: Vec<ClusterJob>,
}

/// The worker's answer about one cluster.
#[derive(Debug, Clone)]
pub struct Outcome {
    /// Run id.
    pub run_id: u64,
    /// Query.
    pub query: String,
    /// The summary assessed.
    pub summary: ClusterSummary,
    /// The assessment, or why there is none (baseline or run unreadable).
    pub assessment: Result<Assessment, String>,
    /// Composed evidence (JPEG) per pair, when asked for.
    pub evidence: Vec<Vec<u8>>,
    /// Where the evidence files were written.
    pub evidence_files: Vec<PathBuf>,
}

/// Counters shared with the worker thread.
#[derive(Debug, Default)]
pub struct WorkerCounters {
    /// Batches waiting or running.
    pub batches_pending: AtomicU64,
    /// Clusters assessed.
    pub assessed: AtomicU64,
    /// Clusters that could not be assessed (unreadable archive).
    pub failed: AtomicU64,
    /// Evidence images written.
    pub evidence_written: AtomicU64,
    /// Evidence not written: per-run bound reached or write error.
    pub evidence_skipped: AtomicU64,
    /// Views left out of assessments because a keyframe's images could not be read from the
    /// archive (missing, truncated or corrupt files; an index without the keyframe).
    pub images_unreadable: AtomicU64,
    /// Image cache: bytes held.
    pub cache_bytes: AtomicU64,
}

impl WorkerCounters {
    /// Status: the change filter's counters.
    pub fn entries(&self) -> Vec<ipc_types::CounterEntry> {
        ipc_types::CounterEntry::of_atomics(&[
            ("change_clusters_assessed", &self.assessed),
            ("change_clusters_failed", &self.failed),
            ("change_evidence_written", &self.evidence_written),
            ("change_evidence_skipped", &self.evidence_skipped),
            ("change_images_unreadable", &self.images_unreadable),
        ])
    }

    /// Status: the image cache's bytes held of its `capacity_bytes` (it evicts, never drops).
    pub fn cache_fill(&self, capacity_bytes: u64) -> ipc_types::QueueFill {
        ipc_types::QueueFill::new(
            "change_image_cache_bytes",
            self.cache_bytes.load(Ordering::Relaxed),
            capacity_bytes,
            0,
        )
    }
}

/// Handle of the worker thread.
pub struct ChangeWorker {
    tx: Option<SyncSender<Batch>>,
    rx: Receiver<Outcome>,
    thread: Option<JoinHandle<()>>,
    counters: Arc<WorkerCounters>,
    capacity: usize,
}

impl std::fmt::Debug for ChangeWorker {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ChangeWorker").field("capacity", &self.capacity).finish_non_exhaustive()
    }
}

impl ChangeWorker {
    /// Starts the worker with `cache_bytes` of image cache; it rings `doorbell` after each
    /// batch (its outcomes are then ready and, when nothing else is queued, it is idle).
    pub fn start(cfg: ChangeConfig, cache_bytes: u64, doorbell: Doorbell) -> std::io::Result<Self> {
        let capacity = cfg.queue_batches.max(1);
        let (tx, jobs) = std::sync::mpsc::sync_channel::<Batch>(capacity);
        let (out, rx) = std::sync::mpsc::channel();
        let counters = Arc::new(WorkerCounters::default());
        let c = counters.clone();
        let thread = std::thread::Builder::new().name("vigil-change".into()).spawn(move || {
            let mut w = Worker {
                cfg,
                cache: ImageCache::new(cache_bytes),
                baseline: None,
                evidence_runs: Vec::new(),
                counters: c,
            };
            while let Ok(batch) = jobs.recv() {
                w.batch(batch, &out);
                w.counters.batches_pending.fetch_sub(1, Ordering::Relaxed);
                doorbell.ring();
            }
        })?;
        Ok(Self { tx: Some(tx), rx, thread: Some(thread), counters, capacity })
    }

    /// Queues a batch; gives it back when the queue is full.
    pub fn submit(&self, batch: Batch) -> Result<(), Box<Batch>> {
        let Some(tx) = &self.tx else { return Err(Box::new(batch)) };
        self.counters.batches_pending.fetch_add(1, Ordering::Relaxed);
        match tx.try_send(batch) {
            Ok(()) => Ok(()),
            Err(TrySendError::Full(b)) | Err(TrySendError::Disconnected(b)) => {
                self.counters.batches_pending.fetch_sub(1, Ordering::Relaxed);
                Err(Box::new(b))
            }
        }
    }

    /// Outcomes ready now.
    pub fn poll(&self) -> Vec<Outcome> {
        self.rx.try_iter().collect()
    }

    /// Shared counters.
    pub fn counters(&self) -> &Arc<WorkerCounters> {
        &self.counters
    }

    /// Batches pending and the queue bound.
    pub fn fill(&self) -> (u64, usize) {
        (self.counters.batches_pending.load(Ordering::Relaxed), self.capacity)
    }

    /// Whether nothing is queued or running.
    pub fn idle(&self) -> bool {
        self.counters.batches_pending.load(Ordering::Relaxed) == 0
    }
}

impl Drop for ChangeWorker {
    fn drop(&mut self) {
        self.tx.take();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

struct Worker {
    cfg: ChangeConfig,
    cache: ImageCache,
    baseline: Option<(String, ArchivedRun, BaselineIndex)>,
    /// Evidence clusters written per run (bounded by the recent runs kept).
    evidence_runs: Vec<(u64, usize)>,
    counters: Arc<WorkerCounters>,
}

fn slug(s: &str) -> String {
    s.chars().map(|c| if c.is_ascii_alphanumeric() { c.to_ascii_lowercase() } else { '-' }).collect()
}

/// One evidence image's pair, as `evidence/<query>-<cluster>.json` lists it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EvidencePair {
    /// The composed image's file name (beside the JSON file).
    pub image: Option<String>,
    /// Current run's keyframe index.
    pub current_keyframe: u32,
    /// Baseline keyframe index.
    pub baseline_keyframe: u32,
    /// The paper's camera similarity `S` of the two.
    pub similarity: f64,
    /// The cluster's box in the current image, pixels `u0, v0, u1, v1`.
    pub box_px: [u32; 4],
    /// The current keyframe's camera centre in the baseline's frame, metres.
    pub current_translation_m: [f64; 3],
    /// Its orientation in the baseline's frame, `x, y, z, w`.
    pub current_quat_xyzw: [f64; 4],
    /// The baseline keyframe's camera centre, metres.
    pub baseline_translation_m: [f64; 3],
    /// Its orientation, `x, y, z, w`.
    pub baseline_quat_xyzw: [f64; 4],
    /// The pair's photometric score (NaN written as `null`).
    pub photometric: Option<f32>,
}

fn describe(pair: &super::Pair, src: &Sources<'_>, image: Option<&Path>) -> EvidencePair {
    let cur = src.current.record(pair.current_keyframe).map(|r| src.current_frame.pose(r));
    let base = src.baseline.record(pair.baseline_keyframe).map(|r| r.pose());
    let nan3 = [f64::NAN; 3];
    let nan4 = [f64::NAN; 4];
    EvidencePair {
        image: image.and_then(|p| p.file_name()).map(|n| n.to_string_lossy().into_owned()),
        current_keyframe: pair.current_keyframe,
        baseline_keyframe: pair.baseline_keyframe,
        similarity: pair.similarity,
        box_px: pair.box_px,
        current_translation_m: cur.map_or(nan3, |p| p.translation_m()),
        current_quat_xyzw: cur.map_or(nan4, |p| p.quat_xyzw()),
        baseline_translation_m: base.map_or(nan3, |p| p.translation_m()),
        baseline_quat_xyzw: base.map_or(nan4, |p| p.quat_xyzw()),
        photometric: pair.photometric.score.is_finite().then_some(pair.photometric.score),
    }
}

/// Writes the pairs of one cluster's evidence (atomically, as the archive writes its files).
fn write_pairs(path: &Path, pairs: &[EvidencePair]) -> Result<(), crate::archive::ArchiveError> {
    let mut bytes = serde_json::to_vec_pretty(pairs)
        .map_err(|e| crate::archive::ArchiveError::Format { path: path.to_owned(), detail: e.to_string() })?;
    bytes.push(b'\n');
    crate::archive::write_atomic(path, &bytes)
}

impl Worker {
    fn baseline(&mut self, data_dir: &Path, site: &str, name: &str) -> Result<(), String> {
        let key = format!("{site}/{name}");
        if self.baseline.as_ref().is_some_and(|(k, _, _)| *k == key) {
            return Ok(());
        }
        let run = ArchivedRun::open(data_dir, site, name).map_err(|e| format!("baseline {name}: {e}"))?;
        let index = BaselineIndex::new(&run.records);
        self.baseline = Some((key, run, index));
        Ok(())
    }

    fn batch(&mut self, batch: Batch, out: &std::sync::mpsc::Sender<Outcome>) {
        let fail = |why: String, b: &Batch, counters: &WorkerCounters| {
            for j in &b.jobs {
                counters.failed.fetch_add(1, Ordering::Relaxed);
                let _ = out.send(Outcome {
                    run_id: b.run_id,
                    query: j.query.clone(),
                    summary: j.summary.clone(),
                    assessment: Err(why.clone()),
                    evidence: Vec::new(),
                    evidence_files: Vec::new(),
                });
            }
        };
        if let Err(e) = self.baseline(&batch.data_dir, &batch.site, &batch.baseline) {
            warn!("change filter: {e}");
            fail(e, &batch, &self.counters);
            return;
        }
        let current = match ArchivedRun::open(&batch.data_dir, &batch.site, &batch.run) {
            Ok(r) => r,
            Err(e) => {
                let e = format!("run {}: {e}", batch.run);
                warn!("change filter: {e}");
                fail(e, &batch, &self.counters);
                return;
            }
        };
        let Some((_, baseline, index)) = self.baseline.as_ref() else { return };
        for job in batch.jobs {
            let mut src = Sources {
                current: &current,
                current_frame: batch.frame,
                baseline,
                index,
                cache: &mut self.cache,
            };
            let case = ClusterCase { summary: &job.summary, voxels: &job.voxels, views: &job.views };
            let a = assess(case, &mut src, &self.cfg);
            let (mut evidence_jpegs, mut files) = (Vec::new(), Vec::new());
            if job.want_evidence && !a.pairs.is_empty() {
                let written = match self.evidence_runs.iter_mut().find(|(r, _)| *r == batch.run_id) {
                    Some(e) => e,
                    None => {
                        if self.evidence_runs.len() >= 8 {
                            self.evidence_runs.remove(0);
                        }
                        self.evidence_runs.push((batch.run_id, 0));
                        let last = self.evidence_runs.len() - 1;
                        &mut self.evidence_runs[last]
                    }
                };
                // Past the per-run bound of files on disk, a cluster the prefilter cannot decide
                // or finds new still gets its evidence in memory: the VLM and the run log need
                // it (a cluster the VLM is never shown would wait for ever; a change reported
                // without an image is no use to the analyst).
                let vlm_needs = !(a.prefilter_confident && self.cfg.prefilter_skips_vlm)
                    || a.decision == super::prefilter::Prefilter::New;
                if written.1 >= self.cfg.max_evidence_clusters {
                    self.counters.evidence_skipped.fetch_add(a.pairs.len() as u64, Ordering::Relaxed);
                    if vlm_needs {
                        for pair in &a.pairs {
                            match evidence(pair, &mut src, self.cfg.evidence_jpeg_quality) {
                                Ok(jpg) => evidence_jpegs.push(jpg),
                                Err(e) => warn!("evidence not composed: {e}"),
                            }
                        }
                    }
                } else {
                    written.1 += 1;
                    let dir = current.dir().join("evidence");
                    let _ = std::fs::create_dir_all(&dir);
                    let stem = format!("{}-{}", slug(&job.query), job.summary.cluster_id);
                    let mut described = Vec::with_capacity(a.pairs.len());
                    for (k, pair) in a.pairs.iter().enumerate() {
                        match evidence(pair, &mut src, self.cfg.evidence_jpeg_quality) {
                            Ok(jpg) => {
                                let path = dir.join(format!("{stem}-{k}.jpg"));
                                match std::fs::write(&path, &jpg) {
                                    Ok(()) => {
                                        self.counters.evidence_written.fetch_add(1, Ordering::Relaxed);
                                        described.push(describe(pair, &src, Some(&path)));
                                        files.push(path);
                                    }
                                    Err(e) => {
                                        self.counters.evidence_skipped.fetch_add(1, Ordering::Relaxed);
                                        warn!("evidence not written: {}: {e}", path.display());
                                    }
                                }
                                evidence_jpegs.push(jpg);
                            }
                            Err(e) => {
                                self.counters.evidence_skipped.fetch_add(1, Ordering::Relaxed);
                                warn!("evidence not composed: {e}");
                            }
                        }
                    }
                    // Which keyframes each image pairs, with both cameras in the baseline's
                    // frame: the analyst (and the tests) can check the views really match.
                    let path = dir.join(format!("{stem}.json"));
                    if let Err(e) = write_pairs(&path, &described) {
                        warn!("evidence pairs not written: {}: {e}", path.display());
                    }
                }
            }
            self.counters.assessed.fetch_add(1, Ordering::Relaxed);
            self.counters.images_unreadable.fetch_add(u64::from(a.image_errors), Ordering::Relaxed);
            self.counters.cache_bytes.store(self.cache.fill().0, Ordering::Relaxed);
            let _ = out.send(Outcome {
                run_id: batch.run_id,
                query: job.query,
                summary: job.summary,
                assessment: Ok(a),
                evidence: evidence_jpegs,
                evidence_files: files,
            });
        }
    }
}
