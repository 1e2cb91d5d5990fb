//! The recorder thread and its handle.
//!
//! The pipeline calls [`Recorder::try_record`], which never waits: it takes a mutex held only
//! for a queue push or pop (microseconds), checks the bounds and returns. Encoding (JPEG,
//! protobuf, JSON), compression and file I/O all happen on the recorder's own thread.
//!
//! **At the queue bound** (`queue_max_items` items or `queue_max_bytes` bytes) the oldest
//! queued item of a *lower* [`Priority`] than the newcomer is evicted, repeatedly, until the
//! newcomer fits; if none is lower, the newcomer is refused. Images go first, then map point
//! clouds, then detections/poses/cluster snapshots; verdicts, VLM exchanges, status and log
//! lines go last. Every drop is counted per kind.
//!
//! **Files**: one per run (opened by [`Recorder::start_run`], finished by
//! [`Recorder::stop_run`] or shutdown), rotated into numbered parts at `max_file_bytes`. The
//! open chunk is closed every `flush_interval_ms`, so a SIGKILL loses at most that much.
//! **Disk budget** over all `.mcap` files of the folder: at `dir_budget_bytes −
//! metadata_reserve_bytes` image and point-cloud messages are refused; at the budget every
//! message is (counted per channel). Items outside a run are counted, not written.
//!
//! **A disk that fills (or fails) mid-run**: the part being written ends at the failed write
//! (what it flushed stays readable; the unflushed chunk, at most `flush_interval_ms` of
//! messages, is lost) and recording is *paused*: items stay in the queue, where its bound
//! evicts images first and keeps verdicts. Every [`RESUME_EVERY`] the recorder checks the
//! free space and, once [`RESUME_FREE_BYTES`] plus a chunk are free, opens the run's next part
//! and writes what it held. A run finished, or the agent stopped, while paused drops what is
//! held (counted per kind as `dropped_unwritable`). A part the disk took not even the first
//! bytes of (it was full before the recorder, behind its queue, reached the part) is removed,
//! not left as an empty file every reader refuses, and counted (`parts_without_file`); the
//! next part takes the number after it, so a gap in the numbers is always such a part.

use std::collections::{BTreeMap, VecDeque};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use ipc_types::{CounterEntry, QueueFill};
use tracing::error;

use super::config::RecordConfig;
use super::item::{KINDS, Priority, RecordItem, RunInfo};

mod worker;

use worker::Worker;

/// How often a paused recorder (a write failed: disk full) checks whether it can go on.
pub const RESUME_EVERY: Duration = Duration::from_secs(1);
/// Free space a paused recorder needs, beyond one chunk, before it opens the next part.
pub const RESUME_FREE_BYTES: u64 = 4 * 1024 * 1024;

/// Why the recorder could not start.
#[derive(Debug, thiserror::Error)]
pub enum RecorderError {
    /// Bad configuration.
    #[error("invalid record config: {0}")]
    Config(String),
    /// The thread could not be spawned.
    #[error("cannot start the recorder thread: {0}")]
    Spawn(std::io::Error),
}

/// Counters of one item kind.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct KindStats {
    /// Items accepted into the queue.
    pub queued: u64,
    /// Items encoded and handed to a file.
    pub written: u64,
    /// Items dropped at the queue bound (refused or evicted).
    pub dropped_queue: u64,
    /// Items that arrived with no run file open.
    pub dropped_no_run: u64,
    /// Items that could not be encoded (bad sizes).
    pub encode_errors: u64,
    /// Items dropped because the disk refused writes (held while paused, then dropped when
    /// their run was finished, or the agent stopped, before the disk had room again).
    pub dropped_unwritable: u64,
}

/// Counters of one channel (topic).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ChannelStats {
    /// Messages written.
    pub messages: u64,
    /// Message bytes written (before compression).
    pub bytes: u64,
    /// Messages refused at the disk budget.
    pub dropped_budget: u64,
}

/// Everything the recorder counts; [`Recorder::stats`] returns a copy.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RecordStats {
    /// Items waiting.
    pub queue_len: u64,
    /// Bytes waiting.
    pub queue_bytes: u64,
    /// Item bound of the queue.
    pub queue_capacity: u64,
    /// Per item kind ([`RecordItem::kind`]).
    pub kinds: BTreeMap<&'static str, KindStats>,
    /// Per topic.
    pub channels: BTreeMap<String, ChannelStats>,
    /// Files opened (parts included).
    pub files_opened: u64,
    /// Files finished (summary written and handed to the OS).
    pub files_finished: u64,
    /// Parts that got a number but no file: the disk took not even their first bytes (full
    /// before the recorder reached them), so the part was removed or could not be started.
    pub parts_without_file: u64,
    /// Rotations at `max_file_bytes`.
    pub rotations: u64,
    /// Open, write, flush or finish failures.
    pub file_errors: u64,
    /// The file being written, if any.
    pub current_file: Option<PathBuf>,
    /// Its size so far, bytes.
    pub current_file_bytes: u64,
    /// Size of all `.mcap` files of the folder, bytes.
    pub dir_bytes: u64,
    /// Images and point clouds are refused (budget − reserve reached).
    pub images_stopped: bool,
    /// Everything is refused (budget reached).
    pub all_stopped: bool,
    /// Chunk flushes on the time bound.
    pub flushes: u64,
    /// Recording is paused: a write failed (disk full) and the recorder holds its queue until
    /// the disk has room (seconds since, as of the last check).
    pub paused_s: Option<f64>,
    /// Times recording was paused by a failed write.
    pub pauses: u64,
    /// Times it went on in a new part after a pause.
    pub resumes: u64,
}

enum Control {
    StartRun(Box<RunInfo>),
    /// The run stopped: its file stays open for what the run's stop produces.
    StopRun,
    /// Everything about the stopped run is in: finish its file.
    FinishRun,
    Shutdown,
}

enum Entry {
    Item { stamp_ns: u64, bytes: u64, item: RecordItem },
    Control(Control),
}

#[derive(Default)]
struct Shared {
    queue: VecDeque<Entry>,
    queued_items: u64,
    queued_bytes: u64,
    stats: RecordStats,
}

pub(crate) struct Inner {
    shared: Mutex<Shared>,
    /// A run was started and not stopped (set by the handle, ahead of the thread).
    run_active: AtomicBool,
    wake: Condvar,
    max_items: u64,
    max_bytes: u64,
}

impl Inner {
    fn lock(&self) -> MutexGuard<'_, Shared> {
        self.shared.lock().unwrap_or_else(|e| e.into_inner())
    }
}

fn now_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

/// The handle the pipeline holds. Cheap to clone; the last [`Recorder::shutdown`] (or drop of
/// the owning handle) finishes the file and joins the thread.
pub struct Recorder {
    inner: Arc<Inner>,
    thread: Option<JoinHandle<()>>,
    enabled: bool,
}

impl std::fmt::Debug for Recorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder").field("enabled", &self.enabled).finish_non_exhaustive()
    }
}

/// A non-owning handle for other threads (the log layer): it can only enqueue.
#[derive(Clone)]
pub struct RecorderSender {
    inner: Arc<Inner>,
}

impl RecorderSender {
    /// Same as [`Recorder::try_record`].
    pub fn try_record(&self, item: RecordItem) -> bool {
        push(&self.inner, item)
    }

    /// Same as [`Recorder::recording`].
    pub fn recording(&self) -> bool {
        self.inner.run_active.load(Ordering::Relaxed)
    }
}

/// A read-only handle for other threads (the HTTP API): which file is being written now.
#[derive(Clone)]
pub struct RecordWatch {
    inner: Arc<Inner>,
}

impl RecordWatch {
    /// The file the recorder is writing (open or being finished), if any.
    pub fn current_file(&self) -> Option<PathBuf> {
        self.inner.lock().stats.current_file.clone()
    }
}

fn push(inner: &Inner, item: RecordItem) -> bool {
    let bytes = item.approx_bytes();
    let kind = item.kind();
    let prio = item.priority();
    let mut s = inner.lock();
    // Evict lower-priority items (oldest first) until the newcomer fits.
    while s.queued_items + 1 > inner.max_items || s.queued_bytes + bytes > inner.max_bytes {
        let victim = (0..=Priority::Metadata as u8).find_map(|p| {
            if p >= prio as u8 {
                return None;
            }
            s.queue.iter().position(|e| matches!(e, Entry::Item { item, .. } if item.priority() as u8 == p))
        });
        let Some(at) = victim else {
            s.stats.kinds.entry(kind).or_default().dropped_queue += 1;
            return false;
        };
        if let Some(Entry::Item { item: old, bytes: b, .. }) = s.queue.remove(at) {
            s.queued_items -= 1;
            s.queued_bytes -= b;
            s.stats.kinds.entry(old.kind()).or_default().dropped_queue += 1;
        }
    }
    s.queued_items += 1;
    s.queued_bytes += bytes;
    s.stats.kinds.entry(kind).or_default().queued += 1;
    s.queue.push_back(Entry::Item { stamp_ns: now_ns(), bytes, item });
    drop(s);
    inner.wake.notify_one();
    true
}

impl Recorder {
    /// Starts the recorder thread (or a disabled recorder that counts nothing, when
    /// `enabled` is false).
    pub fn spawn(cfg: RecordConfig) -> Result<Self, RecorderError> {
        cfg.validate().map_err(RecorderError::Config)?;
        let mut stats = RecordStats { queue_capacity: cfg.queue_max_items as u64, ..RecordStats::default() };
        for k in KINDS {
            stats.kinds.insert(k, KindStats::default());
        }
        let inner = Arc::new(Inner {
            shared: Mutex::new(Shared { stats, ..Shared::default() }),
            run_active: AtomicBool::new(false),
            wake: Condvar::new(),
            max_items: cfg.queue_max_items as u64,
            max_bytes: cfg.queue_max_bytes,
        });
        if !cfg.enabled {
            return Ok(Self { inner, thread: None, enabled: false });
        }
        let worker = Worker::new(cfg, inner.clone());
        let thread = std::thread::Builder::new()
            .name("vigil-recorder".into())
            .spawn(move || worker.run())
            .map_err(RecorderError::Spawn)?;
        Ok(Self { inner, thread: Some(thread), enabled: true })
    }

    /// A recorder that records nothing (tests, embedding).
    pub fn disabled() -> Self {
        let cfg = RecordConfig { enabled: false, ..RecordConfig::default() };
        Self::spawn(cfg).unwrap_or_else(|_| Self {
            inner: Arc::new(Inner {
                shared: Mutex::new(Shared::default()),
                run_active: AtomicBool::new(false),
                wake: Condvar::new(),
                max_items: 1,
                max_bytes: 1,
            }),
            thread: None,
            enabled: false,
        })
    }

    /// A handle that tells other threads which file is being written.
    pub fn watch(&self) -> RecordWatch {
        RecordWatch { inner: self.inner.clone() }
    }

    /// Whether recording is on.
    pub fn enabled(&self) -> bool {
        self.enabled
    }

    /// Whether a run is being recorded: items handed now will be written (unless the file
    /// could not be opened, which is counted).
    pub fn recording(&self) -> bool {
        self.enabled && self.inner.run_active.load(Ordering::Relaxed)
    }

    /// Hands over one item without waiting. `false`: refused at the queue bound (counted).
    pub fn try_record(&self, item: RecordItem) -> bool {
        self.enabled && push(&self.inner, item)
    }

    /// A handle for other threads.
    pub fn sender(&self) -> Option<RecorderSender> {
        self.enabled.then(|| RecorderSender { inner: self.inner.clone() })
    }

    fn control(&self, c: Control) {
        if self.enabled {
            self.inner.lock().queue.push_back(Entry::Control(c));
            self.inner.wake.notify_one();
        }
    }

    /// Opens the run's file (finishing any previous one).
    pub fn start_run(&self, info: RunInfo) {
        self.inner.run_active.store(self.enabled, Ordering::Relaxed);
        self.control(Control::StartRun(Box::new(info)));
    }

    /// The run stopped. Its file stays open, for at most `record.post_run_grace_s`, for what
    /// the stop still produces (the change filter's verdicts and evidence, VLM exchanges,
    /// status and cluster snapshots, log lines); frames, detections, poses and maps are no longer
    /// written into it (counted as `dropped_no_run`). [`Self::finish_run`] or the next
    /// [`Self::start_run`] finishes the file earlier.
    pub fn stop_run(&self) {
        self.inner.run_active.store(false, Ordering::Relaxed);
        self.control(Control::StopRun);
    }

    /// Finishes the stopped run's file (after [`Self::stop_run`]): everything handed before
    /// this call is written first.
    pub fn finish_run(&self) {
        self.control(Control::FinishRun);
    }

    /// A copy of the counters.
    pub fn stats(&self) -> RecordStats {
        let s = self.inner.lock();
        let mut st = s.stats.clone();
        st.queue_len = s.queued_items;
        st.queue_bytes = s.queued_bytes;
        st
    }

    /// The queue's fill and the counters as status entries (names prefixed `record_`).
    pub fn fill(&self) -> (QueueFill, Vec<CounterEntry>) {
        let st = self.stats();
        let dropped: u64 = st.kinds.values().map(|k| k.dropped_queue).sum();
        let fill = QueueFill {
            name: "record_queue".into(),
            len: st.queue_len,
            capacity: st.queue_capacity,
            dropped,
        };
        let mut c = Vec::new();
        let mut add = |name: String, count| c.push(CounterEntry { name, count });
        for (k, v) in &st.kinds {
            add(format!("record_{k}_written"), v.written);
            add(format!("record_{k}_dropped_queue"), v.dropped_queue);
            add(format!("record_{k}_dropped_no_run"), v.dropped_no_run);
            add(format!("record_{k}_encode_errors"), v.encode_errors);
            add(format!("record_{k}_dropped_unwritable"), v.dropped_unwritable);
        }
        for (topic, v) in &st.channels {
            add(format!("record_topic{}_messages", topic.replace('/', "_")), v.messages);
            add(format!("record_topic{}_bytes", topic.replace('/', "_")), v.bytes);
            add(format!("record_topic{}_dropped_budget", topic.replace('/', "_")), v.dropped_budget);
        }
        add("record_flushes".into(), st.flushes);
        add("record_files_opened".into(), st.files_opened);
        add("record_parts_without_file".into(), st.parts_without_file);
        add("record_rotations".into(), st.rotations);
        add("record_file_errors".into(), st.file_errors);
        add("record_current_file_bytes".into(), st.current_file_bytes);
        add("record_dir_bytes".into(), st.dir_bytes);
        add("record_images_stopped".into(), u64::from(st.images_stopped));
        add("record_all_stopped".into(), u64::from(st.all_stopped));
        add("record_paused".into(), u64::from(st.paused_s.is_some()));
        add("record_pauses".into(), st.pauses);
        add("record_resumes".into(), st.resumes);
        (fill, c)
    }

    /// Finishes the file and joins the thread (what is queued is written first).
    pub fn shutdown(&mut self) {
        if let Some(t) = self.thread.take() {
            self.control(Control::Shutdown);
            if t.join().is_err() {
                error!("recorder thread panicked");
            }
        }
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        self.shutdown();
    }
}

#[cfg(test)]
pub(crate) mod tests_support {
    //! Access to the queue without a draining thread.
    use super::*;

    pub fn inner(max_items: u64) -> Inner {
        let mut stats = RecordStats::default();
        for k in KINDS {
            stats.kinds.insert(k, KindStats::default());
        }
        Inner {
            shared: Mutex::new(Shared { stats, ..Shared::default() }),
            run_active: AtomicBool::new(true),
            wake: Condvar::new(),
            max_items,
            max_bytes: u64::MAX,
        }
    }

    pub fn push(inner: &Inner, item: RecordItem) -> bool {
        super::push(inner, item)
    }

    pub fn kinds(inner: &Inner) -> Vec<&'static str> {
        inner
            .lock()
            .queue
            .iter()
            .filter_map(|e| match e {
                Entry::Item { item, .. } => Some(item.kind()),
                Entry::Control(_) => None,
            })
            .collect()
    }

    pub fn stats(inner: &Inner) -> RecordStats {
        inner.lock().stats.clone()
    }
}
