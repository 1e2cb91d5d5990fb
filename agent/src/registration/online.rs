//! Registration in the mission: the vocabulary saved with a baseline, and an unregistered
//! run relocalised into its baseline's frame while it runs.
//!
//! - [`train_and_save_vocabulary`] runs (on its own thread, started when a baseline run
//!   stops) over the baseline's archived keyframes and writes the vocabulary tree beside them
//!   ([`crate::archive::vocabulary_path`]).
//! - [`OnlineRegistration`] serves one unregistered patrol. A worker thread builds the
//!   [`RegistrationIndex`](super::RegistrationIndex) from the baseline's archive (with the saved vocabulary; trained
//!   anew, and said so, when none was saved), then relocalises the run's keyframes it is
//!   offered. Offers go through a bounded queue (`online.queue_keyframes`); when it is full
//!   the keyframe is not relocalised (`registration_queue_full`, it is still fused) — ingest
//!   never waits. Results feed a [`RunAligner`].
//! - Until the aligner has a confident `baseline_from_run`, the run's joined keyframes
//!   (keyframe + detection masks) are held in a bounded buffer (`online.hold_keyframes`);
//!   policy at the bound: the oldest held keyframe is dropped (`registration_held_evicted`,
//!   logged at powers of two). Once aligned, the held keyframes are fused with the transform
//!   applied and every later keyframe is transformed before fusion. The alignment keeps
//!   being re-estimated from new relocalisations; a change to stale (the newest keyframes no
//!   longer fit: drift) or back is logged and shown in status.

use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TryRecvError, TrySendError, sync_channel};
use std::thread::JoinHandle;
use std::time::Instant;

use ipc_types::{CounterEntry, DetectionHeader, QueueFill};
use serde::{Deserialize, Serialize};
use tracing::{debug, info, warn};

use super::align::{AlignmentStatus, RunAligner};
use super::index::FrameImage;
use super::{Estimate, Failure, RegistrationConfig};
use crate::doorbell::Doorbell;
use crate::fusion::Joined;
use crate::keyframe::SharedKeyframe;
use ipc_types::geometry::{Rigid, WorldFromCamera};

mod baseline;

pub use baseline::{load_index, train_and_save_vocabulary};

/// Settings of online registration.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OnlineConfig {
    /// Keyframes waiting for the relocalisation worker (full: not relocalised, counted).
    pub queue_keyframes: usize,
    /// Joined keyframes held until the alignment is found (full: oldest dropped, counted).
    /// Each holds its colour, depth and masks (~2 MB at 640×480).
    pub hold_keyframes: usize,
    /// Relocalise every n-th keyframe of the run (1 = all).
    pub relocalise_every: u32,
}

impl Default for OnlineConfig {
    fn default() -> Self {
        Self { queue_keyframes: 8, hold_keyframes: 96, relocalise_every: 1 }
    }
}

/// Why a vocabulary or an index could not be made from an archived baseline.
#[derive(Debug, thiserror::Error)]
pub enum OnlineError {
    /// The archive could not be read.
    #[error(transparent)]
    Archive(#[from] crate::archive::ArchiveError),
    /// No keyframe of the baseline could be used.
    #[error("the baseline has no usable keyframes")]
    Empty,
    /// Building the index or the vocabulary failed.
    #[error(transparent)]
    Index(#[from] super::index::IndexError),
    /// The vocabulary file would take the archive past its disk budget: not written.
    #[error("vocabulary of {need} bytes not saved: the archive holds {used} of its {budget} byte budget")]
    Budget {
        /// Bytes of the file.
        need: u64,
        /// Bytes the archive holds.
        used: u64,
        /// The budget.
        budget: u64,
    },
    /// Saving or loading the vocabulary failed.
    #[error(transparent)]
    Vocabulary(#[from] super::vocab::VocabularyError),
}

/// A keyframe of the run for the worker.
struct Job {
    run_pose: WorldFromCamera,
    geometry: SharedKeyframe,
}

/// What the worker reports.
#[derive(Debug)]
enum Event {
    Ready { keyframes: usize, vocabulary_loaded: bool, build_s: f64 },
    LoadFailed(String),
    Result { run_pose: WorldFromCamera, result: Box<Result<Estimate, Failure>>, ms: f64 },
}

/// What the worker handed over since it was last asked ([`OnlineRegistration::take_results`]),
/// for [`OnlineRegistration::absorb`]: the mission receives it as one of its events.
#[derive(Debug, Default)]
pub struct WorkerResults {
    events: Vec<Event>,
    /// The worker's channel closed (it ended or never started).
    gone: bool,
}

/// A joined keyframe waiting for the alignment.
struct Held {
    joined: Joined,
    header: DetectionHeader,
    masks: Vec<u8>,
}

/// Where the alignment stands (for status).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    Loading,
    LoadFailed,
    Unaligned,
    Aligned,
    Stale,
}

impl Phase {
    fn name(self) -> &'static str {
        match self {
            Phase::Loading => "loading",
            Phase::LoadFailed => "load_failed",
            Phase::Unaligned => "unaligned",
            Phase::Aligned => "aligned",
            Phase::Stale => "stale",
        }
    }
}

/// Relocalisation of one unregistered run (see the module docs).
pub struct OnlineRegistration {
    cfg: OnlineConfig,
    tx: Option<SyncSender<Job>>,
    rx: Receiver<Event>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    aligner: RunAligner,
    phase: Phase,
    transform: Option<Rigid>,
    alignment: Option<super::Alignment>,
    recent: Option<(f64, f64)>,
    held: VecDeque<Held>,
    queued: usize,
    offers: u64,
    // Counters.
    queue_full: u64,
    relocalised: u64,
    failed: u64,
    failures: Vec<(&'static str, u64)>,
    held_evicted: u64,
    held_fused: u64,
    held_discarded: u64,
    transformed: u64,
    stale_events: u64,
    worker_ms_total: f64,
}

impl OnlineRegistration {
    /// Starts the worker for a run compared with `baseline` of `site`; it rings `doorbell`
    /// after each result it hands over.
    pub fn start(
        data_dir: PathBuf,
        site: String,
        baseline: String,
        cfg: RegistrationConfig,
        doorbell: Doorbell,
    ) -> Self {
        let online = cfg.online;
        let (tx, jobs) = sync_channel::<Job>(online.queue_keyframes.max(1));
        // Every job yields one event; the queue bound plus one loading event bounds this too.
        let (events, rx) = sync_channel::<Event>(online.queue_keyframes.max(1) + 2);
        let stop = Arc::new(AtomicBool::new(false));
        let stop2 = stop.clone();
        let aligner = RunAligner::new(cfg.align);
        let thread = std::thread::Builder::new()
            .name("vigil-registration".into())
            .spawn(move || worker(data_dir, site, baseline, cfg, jobs, events, stop2, doorbell))
            .map_err(|e| warn!("registration worker not started: {e}"))
            .ok();
        Self {
            cfg: online,
            tx: Some(tx),
            rx,
            stop,
            phase: if thread.is_some() { Phase::Loading } else { Phase::LoadFailed },
            thread,
            aligner,
            transform: None,
            alignment: None,
            recent: None,
            held: VecDeque::new(),
            queued: 0,
            offers: 0,
            queue_full: 0,
            relocalised: 0,
            failed: 0,
            failures: Vec::new(),
            held_evicted: 0,
            held_fused: 0,
            held_discarded: 0,
            transformed: 0,
            stale_events: 0,
            worker_ms_total: 0.0,
        }
    }

    /// Offers one keyframe of the run (its header pose in the run's frame) for
    /// relocalisation; never waits (full queue: skipped and counted).
    pub fn offer(&mut self, run_pose: WorldFromCamera, geometry: &SharedKeyframe) {
        self.offers += 1;
        if self.phase == Phase::LoadFailed
            || !(self.offers - 1).is_multiple_of(u64::from(self.cfg.relocalise_every.max(1)))
        {
            return;
        }
        let Some(tx) = &self.tx else { return };
        if self.queued >= self.cfg.queue_keyframes.max(1) {
            self.queue_full += 1;
            return;
        }
        match tx.try_send(Job { run_pose, geometry: SharedKeyframe::clone(geometry) }) {
            Ok(()) => self.queued += 1,
            Err(TrySendError::Full(_)) => self.queue_full += 1,
            Err(TrySendError::Disconnected(_)) => self.phase = Phase::LoadFailed,
        }
    }

    /// `baseline_from_run` once the alignment is confident (also while stale: the newest
    /// estimate, reported stale).
    pub fn transform(&self) -> Option<Rigid> {
        self.transform
    }

    /// Applies the alignment to a run pose (`None` before it is found).
    pub fn apply(&mut self, run_pose: &WorldFromCamera) -> Option<WorldFromCamera> {
        let t = self.transform?;
        self.transformed += 1;
        Some(run_pose.transformed_by(&t))
    }

    /// Holds a joined keyframe until the alignment is found (bounded; oldest dropped).
    pub fn hold(&mut self, joined: Joined, header: DetectionHeader, masks: &[u8]) {
        if self.held.len() >= self.cfg.hold_keyframes.max(1) {
            self.held.pop_front();
            self.held_evicted += 1;
            if self.held_evicted.is_power_of_two() {
                warn!(
                    bound = self.cfg.hold_keyframes,
                    evicted = self.held_evicted,
                    "registration: hold buffer full while unaligned; oldest keyframe dropped"
                );
            }
        }
        self.held.push_back(Held { joined, header, masks: masks.to_vec() });
    }

    /// The held keyframes with the alignment applied, to be fused now (empty while
    /// unaligned).
    pub fn release_held(&mut self) -> Vec<(Joined, DetectionHeader, Vec<u8>)> {
        let Some(t) = self.transform else { return Vec::new() };
        let out: Vec<_> = self
            .held
            .drain(..)
            .map(|mut h| {
                h.joined.world_from_camera = h.joined.world_from_camera.transformed_by(&t);
                (h.joined, h.header, h.masks)
            })
            .collect();
        self.held_fused += out.len() as u64;
        self.transformed += out.len() as u64;
        out
    }

    /// Drops what is still held (the run ended unaligned); returns how many.
    pub fn discard_held(&mut self) -> usize {
        let n = self.held.len();
        self.held.clear();
        self.held_discarded += n as u64;
        n
    }

    /// The worker's results waiting now (never waits).
    pub fn take_results(&mut self) -> WorkerResults {
        let mut out = WorkerResults::default();
        loop {
            match self.rx.try_recv() {
                Ok(e) => out.events.push(e),
                Err(TryRecvError::Empty) => break,
                Err(TryRecvError::Disconnected) => {
                    out.gone = true;
                    break;
                }
            }
        }
        out
    }

    /// Absorbs the worker's results; re-estimates the alignment when new ones came. Returns
    /// true when the alignment became available in this call.
    pub fn absorb(&mut self, results: WorkerResults) -> bool {
        let mut changed = false;
        for event in results.events {
            match event {
                Event::Ready { keyframes, vocabulary_loaded, build_s } => {
                    info!(keyframes, vocabulary_loaded, build_s, "registration: baseline index ready");
                    if self.phase == Phase::Loading {
                        self.phase = Phase::Unaligned;
                    }
                }
                Event::LoadFailed(e) => {
                    warn!("registration: baseline index not built, the run stays unaligned: {e}");
                    self.phase = Phase::LoadFailed;
                }
                Event::Result { run_pose, result, ms } => {
                    self.queued = self.queued.saturating_sub(1);
                    self.worker_ms_total += ms;
                    match *result {
                        Ok(e) => {
                            self.relocalised += 1;
                            self.aligner.add(&run_pose, &e.world_from_camera);
                            changed = true;
                        }
                        Err(f) => {
                            self.failed += 1;
                            let name = f.reason.name();
                            match self.failures.iter_mut().find(|(n, _)| *n == name) {
                                Some(c) => c.1 += 1,
                                None => self.failures.push((name, 1)),
                            }
                            debug!(reason = %f.reason, "registration: keyframe not relocalised");
                        }
                    }
                }
            }
        }
        if results.gone && matches!(self.phase, Phase::Loading) {
            self.phase = Phase::LoadFailed;
        }
        if !changed {
            return false;
        }
        let was = self.transform.is_some();
        let before = self.phase;
        match self.aligner.status() {
            AlignmentStatus::Unaligned { .. } => {}
            AlignmentStatus::Aligned(a) => {
                self.transform = Some(a.baseline_from_run.to_rigid());
                self.recent = Some(self.aligner.recent_residual(&a));
                self.alignment = Some(a);
                self.phase = Phase::Aligned;
            }
            AlignmentStatus::Stale { alignment, recent_m, recent_deg } => {
                self.transform = Some(alignment.baseline_from_run.to_rigid());
                self.alignment = Some(alignment);
                self.recent = Some((recent_m, recent_deg));
                self.phase = Phase::Stale;
            }
        }
        if self.phase != before {
            let a = self.alignment.as_ref();
            match self.phase {
                Phase::Aligned => info!(
                    inliers = a.map(|a| a.inliers),
                    pairs = a.map(|a| a.pairs),
                    rms_m = a.map(|a| a.rms_m),
                    rms_deg = a.map(|a| a.rms_deg),
                    baseline_from_run = ?a.map(|a| a.baseline_from_run),
                    "registration: run aligned to its baseline"
                ),
                Phase::Stale => {
                    self.stale_events += 1;
                    warn!(
                        recent_m = self.recent.map(|r| r.0),
                        recent_deg = self.recent.map(|r| r.1),
                        "registration: alignment stale (the newest keyframes drift from it)"
                    );
                }
                _ => {}
            }
        }
        !was && self.transform.is_some()
    }

    /// Status of the alignment.
    pub fn report(&self) -> ipc_types::RegistrationStatus {
        let a = self.alignment.as_ref();
        ipc_types::RegistrationStatus {
            state: self.phase.name().to_owned(),
            baseline_from_run_translation_m: a.map(|a| a.baseline_from_run.translation_m()),
            baseline_from_run_quat_xyzw: a.map(|a| a.baseline_from_run.quat_xyzw()),
            inliers: a.map_or(0, |a| a.inliers as u64),
            pairs: self.aligner.len() as u64,
            rms_m: a.map_or(f64::NAN, |a| a.rms_m),
            rms_deg: a.map_or(f64::NAN, |a| a.rms_deg),
            recent_m: self.recent.map_or(f64::NAN, |r| r.0),
            recent_deg: self.recent.map_or(f64::NAN, |r| r.1),
        }
    }

    /// Counters for status.
    pub fn counters(&self) -> Vec<CounterEntry> {
        let mut v: Vec<CounterEntry> = [
            ("registration_offered", self.offers),
            ("registration_queue_full", self.queue_full),
            ("registration_relocalised", self.relocalised),
            ("registration_failed", self.failed),
            ("registration_held_evicted", self.held_evicted),
            ("registration_held_fused", self.held_fused),
            ("registration_held_discarded", self.held_discarded),
            ("registration_poses_transformed", self.transformed),
            ("registration_stale_events", self.stale_events),
            ("registration_aligner_dropped", self.aligner.dropped),
            (
                "registration_mean_ms",
                if self.relocalised + self.failed > 0 {
                    (self.worker_ms_total / (self.relocalised + self.failed) as f64).round() as u64
                } else {
                    0
                },
            ),
        ]
        .into_iter()
        .map(|(n, c)| CounterEntry { name: n.into(), count: c })
        .collect();
        v.extend(
            self.failures
                .iter()
                .map(|(n, c)| CounterEntry { name: format!("registration_failed_{n}"), count: *c }),
        );
        v
    }

    /// Bound fills for status.
    pub fn fills(&self) -> Vec<QueueFill> {
        vec![
            QueueFill {
                name: "registration_queue".into(),
                len: self.queued as u64,
                capacity: self.cfg.queue_keyframes.max(1) as u64,
                dropped: self.queue_full,
            },
            QueueFill {
                name: "registration_held_keyframes".into(),
                len: self.held.len() as u64,
                capacity: self.cfg.hold_keyframes.max(1) as u64,
                dropped: self.held_evicted,
            },
        ]
    }
}

impl Drop for OnlineRegistration {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        self.tx.take();
        // Unblock a worker waiting to report.
        while self.rx.try_recv().is_ok() {}
        if let Some(t) = self.thread.take() {
            // A worker between keyframes ends at once (its queue is closed); one still building
            // the index (seconds) is not waited for: it ends when it finds nobody listening.
            if t.is_finished() || self.phase != Phase::Loading {
                let _ = t.join();
            }
        }
    }
}

#[allow(clippy::too_many_arguments)] // the thread's whole context, moved in once
fn worker(
    data_dir: PathBuf,
    site: String,
    baseline: String,
    cfg: RegistrationConfig,
    jobs: Receiver<Job>,
    events: SyncSender<Event>,
    stop: Arc<AtomicBool>,
    doorbell: Doorbell,
) {
    let t0 = Instant::now();
    let send = |e: Event| -> bool {
        let mut e = e;
        loop {
            match events.try_send(e) {
                Ok(()) => {
                    doorbell.ring();
                    return true;
                }
                Err(TrySendError::Disconnected(_)) => return false,
                Err(TrySendError::Full(back)) => {
                    if stop.load(Ordering::Relaxed) {
                        return false;
                    }
                    e = back;
                    std::thread::sleep(std::time::Duration::from_millis(2));
                }
            }
        }
    };
    let index = match load_index(&data_dir, &site, &baseline, &cfg) {
        Ok((index, vocabulary_loaded)) => {
            if !send(Event::Ready {
                keyframes: index.len(),
                vocabulary_loaded,
                build_s: t0.elapsed().as_secs_f64(),
            }) {
                return;
            }
            index
        }
        Err(e) => {
            send(Event::LoadFailed(e.to_string()));
            return;
        }
    };
    while let Ok(job) = jobs.recv() {
        if stop.load(Ordering::Relaxed) {
            return;
        }
        let g = &job.geometry;
        let img = FrameImage {
            camera: g.camera,
            color: &g.color,
            depth: Some(&g.depth),
            depth_m_per_unit: g.depth_m_per_unit,
        };
        let t = Instant::now();
        let result = index.relocalise(&img);
        let ms = t.elapsed().as_secs_f64() * 1e3;
        if !send(Event::Result { run_pose: job.run_pose, result: Box::new(result), ms }) {
            return;
        }
    }
}
