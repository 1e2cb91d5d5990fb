//! The VLM schedule: which view is asked when, within the configured limits, and what happens
//! to the work while the server is away.
//!
//! [`Scheduler`] owns a thread (`vigil-vlm`) running a current-thread tokio runtime; the
//! mission loop talks to it only through calls that never wait on the network:
//! [`submit`](Scheduler::submit), [`release`](Scheduler::release),
//! [`poll`](Scheduler::poll), [`stats`](Scheduler::stats). They take a mutex that the worker
//! holds only to pick or record work (never across I/O).
//!
//! **Order and limits.** Released jobs are served by priority (higher first; ties in
//! submission order), one request per view; at most `max_concurrent` requests are in flight
//! and at most `requests_per_minute` are started per minute (retries included).
//!
//! **Modes.** `continuous`: jobs are released on submission. `interval`: every `interval_s`
//! the jobs queued so far are released. `end_of_run`: jobs wait for [`Scheduler::release`].
//! Jobs reloaded from disk are released at once whatever the mode: their run is over.
//!
//! **Bounds.** At most `queue_capacity` jobs are held (queued or in progress). Submitting to
//! a full queue evicts the lowest-priority job that has no request in flight, if it ranks
//! below the new one, and reports it (the [`Admission`] and an [`ClusterStatus::Evicted`]
//! result from `poll`); otherwise the new job is refused ([`SubmitError::QueueFull`]). Either
//! way the caller learns which cluster stays unverified: nothing is dropped silently. Results
//! wait for `poll()` in a buffer of the same capacity: a job is started only while a result
//! slot is free for it (held back, never lost, while the caller does not poll).
//!
//! **Server away.** A view whose request fails because the server is unreachable, or
//! answers 429/502/503/504, after the client's retries, stays pending: the schedule marks the
//! server unreachable (for connect/transport failures), pauses for a back-off that doubles up
//! to `backoff_max_s`, then probes with one request at a time until an answer comes back.
//! Other failures (timeouts, other statuses, bad bodies) and unparseable answers end the view
//! as unanswered (`None`), recorded in its [`Exchange`] and counted. With `persist_dir` set,
//! every held job is on disk (see [`super::persist`]) and comes back after a restart. A job
//! submitted in the instant before a crash, before the worker wrote it, can be lost.

use std::collections::{HashMap, HashSet, VecDeque};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;
use std::time::Instant;

use super::VlmError;
use super::client::VlmClient;
use super::config::{Mode, VlmConfig};
use super::job::{Admission, ClusterJob, ClusterResult, ClusterStatus, Exchange, JobKey, SubmitError, check};
use super::persist::{FORMAT_VERSION, PersistedJob, Store};
use super::rate::TokenBucket;
use crate::doorbell::Doorbell;
use crate::ratelog::RateLimiter;

mod worker;

use worker::run;

/// Latencies kept for the median in [`SchedulerStats`].
const LATENCY_WINDOW: usize = 101;

/// At most one warning line per kind per this interval (the counters count every case).
const LOG_INTERVAL: std::time::Duration = std::time::Duration::from_secs(10);

/// A snapshot of the schedule's counters.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SchedulerStats {
    /// Jobs held (queued or in progress).
    pub queue_depth: usize,
    /// Held jobs replaced by a newer assessment of their cluster.
    pub replaced: u64,
    /// Answers that came back for a replaced job's views (discarded).
    pub superseded_answers: u64,
    /// `queue_capacity`.
    pub queue_capacity: usize,
    /// Held jobs not yet released (`interval` / `end_of_run`).
    pub held_back: usize,
    /// Results waiting for `poll()`.
    pub results_waiting: usize,
    /// Requests in flight.
    pub in_flight: usize,
    /// HTTP requests sent, retries included.
    pub sent: u64,
    /// Views answered with a parsed boolean.
    pub answered: u64,
    /// Views whose answer text could not be parsed (unanswered).
    pub unparseable: u64,
    /// Views that ended with an error (unanswered).
    pub failed: u64,
    /// Retries made by the client.
    pub retries: u64,
    /// Requests that found the server away; their views stayed pending.
    pub unavailable: u64,
    /// Jobs evicted at the queue bound.
    pub evicted: u64,
    /// Jobs refused at the queue bound.
    pub refused: u64,
    /// Jobs reloaded from the persistence directory at start.
    pub reloaded: u64,
    /// Persistence failures (writes, removals, unreadable folders at load).
    pub persist_errors: u64,
    /// False after a connect/transport failure until the server answers again.
    pub server_reachable: bool,
    /// Latency of the last answered request, milliseconds.
    pub last_latency_ms: Option<u64>,
    /// Median latency of the last answered requests (up to 101), milliseconds.
    pub median_latency_ms: Option<u64>,
}

impl SchedulerStats {
    /// Status: the job queue's fill, jobs evicted from or refused at its bound as its drops.
    pub fn queue_fill(&self) -> ipc_types::QueueFill {
        ipc_types::QueueFill::new(
            "vlm_queue",
            self.queue_depth as u64,
            self.queue_capacity as u64,
            self.evicted + self.refused,
        )
    }

    /// Status: the schedule's own counters.
    pub fn entries(&self) -> Vec<ipc_types::CounterEntry> {
        [
            ("vlm_sent", self.sent),
            ("vlm_answered", self.answered),
            ("vlm_unparseable", self.unparseable),
            ("vlm_failed", self.failed),
            ("vlm_retries", self.retries),
            ("vlm_server_reachable", u64::from(self.server_reachable)),
            ("vlm_median_latency_ms", self.median_latency_ms.unwrap_or(0)),
            ("vlm_in_flight", self.in_flight as u64),
            ("vlm_jobs_replaced", self.replaced),
            ("vlm_answers_superseded", self.superseded_answers),
        ]
        .into_iter()
        .map(|(name, count)| ipc_types::CounterEntry { name: name.into(), count })
        .collect()
    }
}

/// The VLM schedule. Dropping it stops the worker; pending jobs stay on disk when
/// `persist_dir` is set (a request in flight is asked again after the restart). Use
/// [`close`](Scheduler::close) to also get the jobs it still held.
#[derive(Debug)]
pub struct Scheduler {
    shared: Arc<Shared>,
    worker: Option<JoinHandle<()>>,
    mode: Mode,
    default_prompt: String,
}

#[derive(Debug)]
struct Shared {
    state: Mutex<State>,
    wake: tokio::sync::Notify,
    bucket: Mutex<TokenBucket>,
    /// Rung when a result is ready (see [`Scheduler::with_doorbell`]).
    doorbell: Doorbell,
}

#[derive(Debug)]
struct Job {
    key: JobKey,
    query: String,
    priority: f64,
    prompt: String,
    seq: u64,
    released: bool,
    views: Vec<Arc<Vec<u8>>>,
    outcomes: Vec<Option<Exchange>>,
    in_flight: Vec<bool>,
    views_on_disk: bool,
    /// Bumped when the job is replaced: answers to requests of an earlier generation are
    /// discarded.
    generation: u64,
    context: Option<super::job::JobContext>,
}

impl Job {
    fn busy(&self) -> bool {
        self.in_flight.iter().any(|&b| b)
    }

    fn started(&self) -> bool {
        self.busy() || self.outcomes.iter().any(Option::is_some)
    }

    fn done(&self) -> bool {
        self.outcomes.iter().all(Option::is_some)
    }

    fn next_view(&self) -> Option<usize> {
        (0..self.views.len()).find(|&i| self.outcomes[i].is_none() && !self.in_flight[i])
    }

    /// Higher priority first, then earlier submission.
    fn ranks_above(&self, other: &Job) -> bool {
        self.priority > other.priority || (self.priority == other.priority && self.seq < other.seq)
    }

    fn meta(&self) -> PersistedJob {
        PersistedJob {
            version: FORMAT_VERSION,
            key: self.key,
            query: self.query.clone(),
            priority: self.priority,
            prompt: self.prompt.clone(),
            seq: self.seq,
            view_count: self.views.len(),
            outcomes: self.outcomes.clone(),
            context: self.context.clone(),
        }
    }

    fn into_result(self, status: ClusterStatus) -> ClusterResult {
        let answers = self.outcomes.iter().map(|o| o.as_ref().and_then(|e| e.answer)).collect();
        ClusterResult {
            run_id: self.key.run_id,
            cluster_id: self.key.cluster_id,
            query: self.query,
            priority: self.priority,
            status,
            answers,
            exchanges: self.outcomes.into_iter().flatten().collect(),
            context: self.context,
        }
    }
}

#[derive(Debug, Default)]
struct Counters {
    sent: u64,
    answered: u64,
    unparseable: u64,
    failed: u64,
    retries: u64,
    unavailable: u64,
    evicted: u64,
    refused: u64,
    reloaded: u64,
    persist_errors: u64,
    replaced: u64,
    superseded_answers: u64,
}

#[derive(Debug)]
struct State {
    capacity: usize,
    persist: bool,
    jobs: HashMap<JobKey, Job>,
    next_seq: u64,
    results: VecDeque<ClusterResult>,
    counters: Counters,
    in_flight: usize,
    reachable: bool,
    unavailable_streak: u32,
    paused_until: Option<Instant>,
    latencies: VecDeque<u64>,
    last_latency_ms: Option<u64>,
    dirty: HashSet<JobKey>,
    removed: Vec<JobKey>,
    shutdown: bool,
    log: RateLimiter<&'static str>,
}

impl State {
    fn started_jobs(&self) -> usize {
        self.jobs.values().filter(|j| j.started()).count()
    }

    fn mark_dirty(&mut self, key: JobKey) {
        if self.persist {
            self.dirty.insert(key);
        }
    }

    fn mark_removed(&mut self, key: JobKey) {
        if self.persist {
            self.dirty.remove(&key);
            self.removed.push(key);
        }
    }

    fn release_all(&mut self) {
        for job in self.jobs.values_mut() {
            job.released = true;
        }
    }
}

/// A `job.json` to write, with the JPEGs when they are not on disk yet.
type Write = (PersistedJob, Option<Vec<Arc<Vec<u8>>>>);

/// One request handed from the picker to a task.
struct Dispatch {
    key: JobKey,
    generation: u64,
    view: usize,
    prompt: String,
    jpeg: Arc<Vec<u8>>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

impl Scheduler {
    /// Validates the configuration, builds the client, reloads persisted jobs and starts the
    /// worker thread.
    ///
    /// # Errors
    /// [`VlmError::Disabled`] for `provider = "none"`, [`VlmError::Config`],
    /// [`VlmError::ApiKey`], [`VlmError::Client`] (client or runtime), [`VlmError::Persist`]
    /// when the persistence directory cannot be created.
    pub fn new(config: &VlmConfig) -> Result<Self, VlmError> {
        Self::with_doorbell(config, Doorbell::default())
    }

    /// [`Self::new`], ringing `doorbell` whenever a result is ready for [`Self::poll`].
    ///
    /// # Errors
    /// As [`Self::new`].
    pub fn with_doorbell(config: &VlmConfig, doorbell: Doorbell) -> Result<Self, VlmError> {
        let client = VlmClient::new(config)?;
        let store = config.persist_dir.as_deref().map(Store::open).transpose()?;
        let mut state = State {
            capacity: config.queue_capacity,
            persist: store.is_some(),
            jobs: HashMap::new(),
            next_seq: 0,
            results: VecDeque::new(),
            counters: Counters::default(),
            in_flight: 0,
            reachable: true,
            unavailable_streak: 0,
            paused_until: None,
            latencies: VecDeque::with_capacity(LATENCY_WINDOW),
            last_latency_ms: None,
            dirty: HashSet::new(),
            removed: Vec::new(),
            shutdown: false,
            log: RateLimiter::new(LOG_INTERVAL),
        };
        if let Some(store) = &store {
            reload(store, &mut state);
        }
        let shared = Arc::new(Shared {
            state: Mutex::new(state),
            wake: tokio::sync::Notify::new(),
            bucket: Mutex::new(TokenBucket::new(config.requests_per_minute)),
            doorbell,
        });
        if !lock(&shared.state).results.is_empty() {
            // Finished jobs reloaded from disk wait for the first poll.
            shared.doorbell.ring();
        }
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_io()
            .enable_time()
            .build()
            .map_err(|e| VlmError::Client(format!("tokio runtime: {e}")))?;
        let worker = {
            let shared = shared.clone();
            let config = config.clone();
            std::thread::Builder::new()
                .name("vigil-vlm".into())
                .spawn(move || runtime.block_on(run(shared, client, store, config)))
                .map_err(|e| VlmError::Client(format!("cannot start the VLM thread: {e}")))?
        };
        tracing::info!(
            provider = ?config.provider, url = %config.url, model = %config.model, mode = ?config.mode,
            capacity = config.queue_capacity, "VLM schedule started"
        );
        Ok(Self { shared, worker: Some(worker), mode: config.mode, default_prompt: config.prompt.clone() })
    }

    /// Queues a job (never waits on the network); a job for a cluster already held replaces
    /// it ([`Admission::Replaced`]).
    ///
    /// # Errors
    /// [`SubmitError::QueueFull`] when the job is refused at the bound (mark the cluster
    /// unverified), [`SubmitError::Invalid`],
    /// [`SubmitError::Stopped`].
    pub fn submit(&self, job: ClusterJob) -> Result<Admission, SubmitError> {
        check(&job)?;
        let key = job.key();
        let mut st = lock(&self.shared.state);
        if st.shutdown {
            return Err(SubmitError::Stopped);
        }
        let seq = st.next_seq;
        st.next_seq += 1;
        let n = job.views.len();
        let new = Job {
            key,
            query: job.query,
            priority: job.priority,
            prompt: if job.prompt.is_empty() { self.default_prompt.clone() } else { job.prompt },
            seq,
            released: self.mode == Mode::Continuous,
            views: job.views.into_iter().map(Arc::new).collect(),
            outcomes: vec![None; n],
            in_flight: vec![false; n],
            views_on_disk: false,
            generation: 0,
            context: job.context,
        };
        if let Some(held) = st.jobs.get_mut(&key) {
            // A newer assessment of the same cluster: its evidence replaces the held job's
            // (answers about the old views would decide on evidence no one records any more).
            let generation = held.generation + 1;
            let released = held.released || new.released;
            *held = Job { generation, released, seq: held.seq, ..new };
            st.counters.replaced += 1;
            st.mark_dirty(key);
            drop(st);
            self.shared.wake.notify_one();
            return Ok(Admission::Replaced);
        }
        let mut admission = Admission::Queued;
        if st.jobs.len() >= st.capacity {
            let victim =
                st.jobs
                    .values()
                    .filter(|j| !j.busy())
                    .min_by(|a, b| {
                        if a.ranks_above(b) { std::cmp::Ordering::Greater } else { std::cmp::Ordering::Less }
                    })
                    .map(|j| j.key);
            let result_slot = st.results.len() + st.started_jobs() < st.capacity;
            let victim = victim.filter(|v| result_slot && st.jobs.get(v).is_some_and(|j| new.ranks_above(j)));
            let Some(victim) = victim else {
                st.counters.refused += 1;
                if let Some(suppressed) = st.log.check("refused", Instant::now()) {
                    tracing::warn!(
                        run_id = key.run_id,
                        cluster_id = key.cluster_id,
                        priority = new.priority,
                        suppressed,
                        "VLM queue full: job refused, the cluster stays unverified"
                    );
                }
                return Err(SubmitError::QueueFull {
                    run_id: key.run_id,
                    cluster_id: key.cluster_id,
                    capacity: st.capacity,
                });
            };
            if let Some(old) = st.jobs.remove(&victim) {
                if let Some(suppressed) = st.log.check("evicted", Instant::now()) {
                    tracing::warn!(
                        run_id = victim.run_id,
                        cluster_id = victim.cluster_id,
                        priority = old.priority,
                        suppressed,
                        "VLM queue full: lower-priority job evicted, the cluster stays unverified"
                    );
                }
                st.results.push_back(old.into_result(ClusterStatus::Evicted));
                st.counters.evicted += 1;
                st.mark_removed(victim);
            }
            admission = Admission::QueuedEvicting(victim);
        }
        st.jobs.insert(key, new);
        st.mark_dirty(key);
        drop(st);
        self.shared.wake.notify_one();
        if matches!(admission, Admission::QueuedEvicting(_)) {
            // The evicted job's result is ready.
            self.shared.doorbell.ring();
        }
        Ok(admission)
    }

    /// Releases every job held so far (`end_of_run` at the end of a run; `interval` early).
    /// A no-op in `continuous` mode, where jobs are released on submission.
    pub fn release(&self) {
        lock(&self.shared.state).release_all();
        self.shared.wake.notify_one();
    }

    /// Hands out the results finished since the last call, each job exactly once.
    pub fn poll(&self) -> Vec<ClusterResult> {
        let results: Vec<ClusterResult> = lock(&self.shared.state).results.drain(..).collect();
        if !results.is_empty() {
            // Result slots were freed: held-back jobs may start.
            self.shared.wake.notify_one();
        }
        results
    }

    /// Stops the worker (requests in flight are abandoned) and hands out every job it still
    /// held: the results not yet polled, then each pending job as
    /// [`ClusterStatus::Unfinished`] with the views answered so far. With `persist_dir` set,
    /// unfinished jobs stay on disk and are asked again by the next `Scheduler` on that
    /// directory; without it they are gone, and this is the caller's last word on them.
    pub fn close(mut self) -> Vec<ClusterResult> {
        self.stop();
        let mut st = lock(&self.shared.state);
        let mut out: Vec<ClusterResult> = st.results.drain(..).collect();
        let mut pending: Vec<Job> = st.jobs.drain().map(|(_, j)| j).collect();
        pending.sort_by(|a, b| b.priority.total_cmp(&a.priority).then(a.seq.cmp(&b.seq)));
        out.extend(pending.into_iter().map(|j| j.into_result(ClusterStatus::Unfinished)));
        out
    }

    fn stop(&mut self) {
        lock(&self.shared.state).shutdown = true;
        self.shared.wake.notify_one();
        if let Some(worker) = self.worker.take()
            && worker.join().is_err()
        {
            tracing::error!("the VLM schedule thread panicked");
        }
    }

    /// The counters now.
    pub fn stats(&self) -> SchedulerStats {
        let st = lock(&self.shared.state);
        let mut sorted: Vec<u64> = st.latencies.iter().copied().collect();
        sorted.sort_unstable();
        let c = &st.counters;
        SchedulerStats {
            queue_depth: st.jobs.len(),
            queue_capacity: st.capacity,
            held_back: st.jobs.values().filter(|j| !j.released).count(),
            results_waiting: st.results.len(),
            in_flight: st.in_flight,
            sent: c.sent,
            answered: c.answered,
            unparseable: c.unparseable,
            failed: c.failed,
            retries: c.retries,
            unavailable: c.unavailable,
            evicted: c.evicted,
            refused: c.refused,
            reloaded: c.reloaded,
            persist_errors: c.persist_errors,
            replaced: c.replaced,
            superseded_answers: c.superseded_answers,
            server_reachable: st.reachable,
            last_latency_ms: st.last_latency_ms,
            median_latency_ms: sorted.get(sorted.len() / 2).copied(),
        }
    }
}

impl Drop for Scheduler {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Puts persisted jobs back: the best `capacity` by priority are held (released), the rest
/// become evicted results while result slots last; beyond that they are deleted and logged.
fn reload(store: &Store, st: &mut State) {
    let (mut loaded, errors) = store.load_all();
    st.counters.persist_errors += errors;
    loaded.sort_by(|a, b| b.meta.priority.total_cmp(&a.meta.priority).then(a.meta.seq.cmp(&b.meta.seq)));
    for l in loaded {
        let n = l.meta.view_count;
        let job = Job {
            key: l.meta.key,
            query: l.meta.query,
            priority: l.meta.priority,
            prompt: l.meta.prompt,
            seq: l.meta.seq,
            released: true,
            views: l.views.into_iter().map(Arc::new).collect(),
            outcomes: l.meta.outcomes,
            in_flight: vec![false; n],
            views_on_disk: true,
            generation: 0,
            context: l.meta.context,
        };
        st.next_seq = st.next_seq.max(job.seq + 1);
        st.counters.reloaded += 1;
        let key = job.key;
        if job.done() && st.results.len() < st.capacity {
            st.results.push_back(job.into_result(ClusterStatus::Completed));
            st.mark_removed(key);
        } else if st.jobs.len() < st.capacity && !job.done() {
            st.jobs.insert(key, job);
        } else if st.results.len() < st.capacity {
            st.counters.evicted += 1;
            st.results.push_back(job.into_result(ClusterStatus::Evicted));
            st.mark_removed(key);
        } else {
            st.counters.persist_errors += 1;
            tracing::error!(
                run_id = key.run_id,
                cluster_id = key.cluster_id,
                "more persisted VLM jobs than queue_capacity allows twice over: job deleted unverified"
            );
            st.mark_removed(key);
        }
    }
    if st.counters.reloaded > 0 {
        tracing::info!(jobs = st.jobs.len(), results = st.results.len(), dir = %store.dir().display(),
            "reloaded pending VLM jobs");
    }
}
