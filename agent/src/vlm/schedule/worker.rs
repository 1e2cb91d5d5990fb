//! The worker's side of the schedule, run on the `vigil-vlm` thread's runtime: the loop that
//! releases, picks, persists and dispatches; the pick of requests that may start now within
//! the limits; job folders written and removed outside the lock; and one view asked with the
//! outcome recorded (back-off and probing while the server is away).

use std::sync::{Arc, Mutex};
use std::time::Instant;

use super::{Dispatch, Job, LATENCY_WINDOW, LOG_INTERVAL, Shared, State, Write, lock};
use crate::ratelog::RateLimiter;
use crate::vlm::VlmError;
use crate::vlm::client::{VlmClient, backoff_delay, jitter};
use crate::vlm::config::{Mode, VlmConfig};
use crate::vlm::job::{ClusterStatus, Exchange, JobKey};
use crate::vlm::parse::parse_answer;
use crate::vlm::persist::Store;
use crate::vlm::rate::TokenBucket;

/// The worker: release, pick, persist, dispatch, sleep until woken or the next deadline.
pub(super) async fn run(shared: Arc<Shared>, client: VlmClient, store: Option<Store>, config: VlmConfig) {
    let interval = config.interval();
    let mut next_release = Instant::now() + interval;
    let mut log = RateLimiter::new(LOG_INTERVAL);
    loop {
        let now = Instant::now();
        let mut deadline: Option<Instant> = None;
        let (removals, writes, dispatch, stop) = {
            let mut st = lock(&shared.state);
            if config.mode == Mode::Interval {
                if now >= next_release {
                    st.release_all();
                    while next_release <= now {
                        next_release += interval;
                    }
                }
                deadline = Some(next_release);
            }
            let dispatch = if st.shutdown {
                Vec::new()
            } else {
                pick(&mut st, &shared.bucket, &config, now, &mut deadline)
            };
            let removals = std::mem::take(&mut st.removed);
            let dirty = std::mem::take(&mut st.dirty);
            let mut writes: Vec<Write> = Vec::with_capacity(dirty.len());
            for key in dirty {
                if let Some(j) = st.jobs.get_mut(&key) {
                    let views = (!j.views_on_disk).then(|| j.views.clone());
                    j.views_on_disk = true;
                    writes.push((j.meta(), views));
                }
            }
            (removals, writes, dispatch, st.shutdown)
        };
        if let Some(store) = &store {
            persist(store, &shared, removals, writes, &mut log);
        }
        if stop {
            break;
        }
        for d in dispatch {
            tokio::spawn(ask_view(shared.clone(), client.clone(), config.clone(), d));
        }
        match deadline {
            Some(t) => {
                let _ = tokio::time::timeout_at(t.into(), shared.wake.notified()).await;
            }
            None => shared.wake.notified().await,
        }
    }
    tracing::debug!("VLM schedule stopped");
}

/// Picks the requests to start now; sets `deadline` when a rate token or the pause is what
/// holds the next one back.
fn pick(
    st: &mut State,
    bucket: &Mutex<TokenBucket>,
    config: &VlmConfig,
    now: Instant,
    deadline: &mut Option<Instant>,
) -> Vec<Dispatch> {
    let mut out = Vec::new();
    let soonest = |d: &mut Option<Instant>, t: Instant| *d = Some(d.map_or(t, |d| d.min(t)));
    // While the server is unreachable, one request at a time probes it.
    let limit = if st.reachable { config.max_concurrent } else { 1 };
    loop {
        if st.in_flight >= limit {
            break;
        }
        if let Some(p) = st.paused_until {
            if p > now {
                soonest(deadline, p);
                break;
            }
            st.paused_until = None;
        }
        let may_start = st.results.len() + st.started_jobs() < st.capacity;
        let best = st
            .jobs
            .values()
            .filter(|j| j.released && j.next_view().is_some() && (may_start || j.started()))
            .fold(None::<&Job>, |best, j| match best {
                Some(b) if !j.ranks_above(b) => Some(b),
                _ => Some(j),
            })
            .map(|j| j.key);
        let Some(key) = best else { break };
        if let Err(wait) = lock(bucket).try_take(now) {
            soonest(deadline, now + wait);
            break;
        }
        let Some(job) = st.jobs.get_mut(&key) else { break };
        let Some(view) = job.next_view() else { break };
        job.in_flight[view] = true;
        out.push(Dispatch {
            key,
            generation: job.generation,
            view,
            prompt: job.prompt.clone(),
            jpeg: job.views[view].clone(),
        });
        st.in_flight += 1;
    }
    out
}

/// Writes and removes job folders outside the lock; failures are counted and logged.
fn persist(
    store: &Store,
    shared: &Shared,
    removals: Vec<JobKey>,
    writes: Vec<Write>,
    log: &mut RateLimiter<&'static str>,
) {
    let mut failed_views = Vec::new();
    let mut errors = 0;
    for key in removals {
        if let Err(e) = store.remove(key) {
            errors += 1;
            if let Some(suppressed) = log.check("remove", Instant::now()) {
                tracing::warn!(error = %e, suppressed, "cannot remove a finished VLM job from disk");
            }
        }
    }
    for (meta, views) in writes {
        if let Err(e) = store.write(&meta, views.as_deref()) {
            errors += 1;
            if let Some(suppressed) = log.check("write", Instant::now()) {
                tracing::warn!(error = %e, suppressed, "cannot persist a pending VLM job; it is held in memory only");
            }
            if views.is_some() {
                failed_views.push(meta.key);
            }
        }
    }
    if errors > 0 {
        let mut st = lock(&shared.state);
        st.counters.persist_errors += errors;
        for key in failed_views {
            if let Some(j) = st.jobs.get_mut(&key) {
                j.views_on_disk = false;
            }
        }
    }
}

/// Asks one view (with the client's retries) and records the outcome.
async fn ask_view(shared: Arc<Shared>, client: VlmClient, config: VlmConfig, d: Dispatch) {
    let reply = client.ask(&d.prompt, &d.jpeg, Some(&shared.bucket)).await;
    let now = Instant::now();
    let mut st = lock(&shared.state);
    let st = &mut *st;
    st.in_flight = st.in_flight.saturating_sub(1);
    st.counters.sent += u64::from(reply.attempts);
    st.counters.retries += u64::from(reply.attempts.saturating_sub(1));
    let mut exchange = Exchange {
        view: d.view,
        prompt: d.prompt,
        raw_answer: None,
        answer: None,
        latency_ms: reply.latency_ms,
        attempts: reply.attempts,
        model: client.model().to_string(),
        url: client.endpoint().to_string(),
        error: None,
    };
    match reply.result {
        Ok(text) => {
            if !st.reachable {
                tracing::info!(url = %client.endpoint(), "VLM server reachable again");
            }
            st.reachable = true;
            st.unavailable_streak = 0;
            st.paused_until = None;
            st.last_latency_ms = Some(reply.latency_ms);
            if st.latencies.len() == LATENCY_WINDOW {
                st.latencies.pop_front();
            }
            st.latencies.push_back(reply.latency_ms);
            match parse_answer(&text) {
                Ok(b) => {
                    st.counters.answered += 1;
                    exchange.answer = Some(b);
                }
                Err(e) => {
                    st.counters.unparseable += 1;
                    tracing::debug!(run_id = d.key.run_id, cluster_id = d.key.cluster_id, view = d.view,
                        error = %e, "unparseable VLM answer: view unanswered");
                    exchange.error = Some(format!("unparseable answer: {e}"));
                }
            }
            exchange.raw_answer = Some(text);
        }
        Err(e) if e.is_unavailable() => {
            st.counters.unavailable += 1;
            st.unavailable_streak = st.unavailable_streak.saturating_add(1);
            let pause = backoff_delay(
                config.backoff_initial(),
                config.backoff_max(),
                st.unavailable_streak - 1,
                jitter(),
            );
            st.paused_until = Some(now + pause);
            if e.is_unreachable() && st.reachable {
                tracing::warn!(url = %client.endpoint(), error = %e, ?pause,
                    "VLM server unreachable: jobs kept, backing off");
            } else {
                tracing::debug!(url = %client.endpoint(), error = %e, ?pause, "VLM server away: backing off");
            }
            st.reachable = !e.is_unreachable();
            if let Some(job) = st.jobs.get_mut(&d.key).filter(|j| j.generation == d.generation) {
                job.in_flight[d.view] = false;
            }
            shared.wake.notify_one();
            return;
        }
        Err(e) => {
            if matches!(e, VlmError::Status { .. }) {
                st.reachable = true;
                st.unavailable_streak = 0;
            }
            st.counters.failed += 1;
            tracing::debug!(run_id = d.key.run_id, cluster_id = d.key.cluster_id, view = d.view,
                error = %e, "VLM request failed: view unanswered");
            exchange.error = Some(e.to_string());
        }
    }
    let Some(job) = st.jobs.get_mut(&d.key) else {
        shared.wake.notify_one();
        return;
    };
    if job.generation != d.generation {
        // The job was replaced while this view was asked: the answer is about old evidence.
        st.counters.superseded_answers += 1;
        shared.wake.notify_one();
        return;
    }
    job.in_flight[d.view] = false;
    job.outcomes[d.view] = Some(exchange);
    let key = job.key;
    if job.done() {
        if let Some(job) = st.jobs.remove(&key) {
            st.results.push_back(job.into_result(ClusterStatus::Completed));
            shared.doorbell.ring();
        }
        st.mark_removed(key);
    } else {
        st.mark_dirty(key);
    }
    shared.wake.notify_one();
}
