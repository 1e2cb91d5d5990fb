//! What the schedule is given (a [`ClusterJob`]) and what it hands back (a [`ClusterResult`]
//! with one [`Exchange`] per view asked).

use serde::{Deserialize, Serialize};

/// Most views one job may carry.
pub const MAX_VIEWS_PER_JOB: usize = 64;
/// Largest composed JPEG accepted for one view.
pub const MAX_VIEW_BYTES: usize = 16 * 1024 * 1024;

/// Identifies a job: one cluster of one query's map in one run. Cluster ids are unique per
/// query only, so the query is part of the key (as its CRC-32: the key stays `Copy`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct JobKey {
    /// The run the cluster belongs to.
    pub run_id: u64,
    /// [`query_id`] of the query the cluster answers (0 in jobs persisted before it was
    /// part of the key: filled from the job's query when they are loaded).
    #[serde(default)]
    pub query_id: u32,
    /// The cluster within the run's map of that query.
    pub cluster_id: u64,
}

impl JobKey {
    /// The key of `cluster_id` of `query` in `run_id`.
    pub fn new(run_id: u64, query: &str, cluster_id: u64) -> Self {
        Self { run_id, query_id: query_id(query), cluster_id }
    }
}

/// A query's id in [`JobKey`]: CRC-32 of its text.
pub fn query_id(query: &str) -> u32 {
    crc32fast::hash(query.as_bytes())
}

/// One cluster to verify: the same prompt asked once per composed view.
#[derive(Debug, Clone, PartialEq)]
pub struct ClusterJob {
    /// The run the cluster belongs to.
    pub run_id: u64,
    /// The cluster within the run.
    pub cluster_id: u64,
    /// The detector query the cluster answers (recorded, not sent).
    pub query: String,
    /// Higher is sent first and kept longer at the queue bound; finite.
    pub priority: f64,
    /// The question; empty means the configured `vlm.prompt`.
    pub prompt: String,
    /// Composed JPEGs (baseline left, current right, box on the right), one request each.
    pub views: Vec<Vec<u8>>,
    /// What the caller needs to finish the cluster's decision from the result alone;
    /// persisted with the job and handed back in its [`ClusterResult`].
    pub context: Option<JobContext>,
}

/// The cluster as it was when its job was submitted: enough for the caller to decide it and
/// announce the decision from the job's result alone — after an agent restart, when nothing
/// else of the run is held. The schedule only stores and returns it.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct JobContext {
    /// The run's name.
    pub run: String,
    /// The query's index in the query set of the run.
    pub query_index: u32,
    /// Centroid, world metres.
    pub centroid_m: [f64; 3],
    /// Box minimum corner, world metres.
    pub min_m: [f64; 3],
    /// Box maximum corner, world metres.
    pub max_m: [f64; 3],
    /// Voxels.
    pub voxels: u64,
    /// The local scorer's likelihood (the decision when no view is answered).
    pub local_likelihood: Option<f32>,
    /// The geometric prefilter's score.
    pub prefilter_score: Option<f32>,
    /// The prefilter's verdict (`new`, `present`, `unknown`).
    pub prefilter: String,
}

impl ClusterJob {
    /// The job's key.
    pub fn key(&self) -> JobKey {
        JobKey::new(self.run_id, &self.query, self.cluster_id)
    }
}

/// The record of asking one view: what was sent, what came back, how long it took.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Exchange {
    /// Index of the view in [`ClusterJob::views`].
    pub view: usize,
    /// The prompt sent.
    pub prompt: String,
    /// The model's answer text, when one came back.
    pub raw_answer: Option<String>,
    /// The parsed answer; `None` when there was no answer or it could not be parsed.
    pub answer: Option<bool>,
    /// Duration of the last HTTP attempt, milliseconds.
    pub latency_ms: u64,
    /// HTTP attempts made for this view (1 + retries).
    pub attempts: u32,
    /// Model name sent.
    pub model: String,
    /// Endpoint URL.
    pub url: String,
    /// Why there is no answer: the transport/HTTP error or the parse error.
    pub error: Option<String>,
}

/// How a job ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ClusterStatus {
    /// Every view was asked; each has an answer or an error.
    Completed,
    /// Pushed out of the full queue by a higher-priority job (or over the bound at reload);
    /// views not asked are `None`. The caller marks the cluster unverified.
    Evicted,
    /// Still pending when the schedule was closed ([`close`](super::Scheduler::close)); with
    /// `persist_dir` set the job is on disk and is asked again after the next start.
    Unfinished,
}

/// The outcome of one job, handed out once by `Scheduler::poll`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClusterResult {
    /// The run.
    pub run_id: u64,
    /// The cluster.
    pub cluster_id: u64,
    /// The query, as submitted.
    pub query: String,
    /// The priority, as submitted.
    pub priority: f64,
    /// How the job ended.
    pub status: ClusterStatus,
    /// Per view: `Some(true)` new object, `Some(false)` unchanged, `None` unanswered.
    pub answers: Vec<Option<bool>>,
    /// Per asked view, in view order.
    pub exchanges: Vec<Exchange>,
    /// The job's [`ClusterJob::context`].
    pub context: Option<JobContext>,
}

impl ClusterResult {
    /// Views with an answer.
    pub fn answered(&self) -> usize {
        self.answers.iter().filter(|a| a.is_some()).count()
    }

    /// Views answered "new object".
    pub fn true_votes(&self) -> usize {
        self.answers.iter().filter(|a| **a == Some(true)).count()
    }

    /// True votes ÷ answered views (the paper's likelihood); `None` when nothing was answered
    /// (the cluster is unverified).
    pub fn likelihood(&self) -> Option<f64> {
        let n = self.answered();
        (n > 0).then(|| self.true_votes() as f64 / n as f64)
    }
}

/// Why a job was not accepted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SubmitError {
    /// The queue is full of jobs of higher or equal priority (or busy ones): this job is
    /// refused; the caller marks the cluster unverified.
    #[error("VLM queue full ({capacity} jobs): cluster {cluster_id} of run {run_id} refused")]
    QueueFull {
        /// The run.
        run_id: u64,
        /// The cluster.
        cluster_id: u64,
        /// The configured capacity.
        capacity: usize,
    },
    /// The job itself is malformed (no views, too many, an empty or oversized JPEG, a
    /// non-finite priority).
    #[error("invalid VLM job: {0}")]
    Invalid(String),
    /// The schedule is shutting down.
    #[error("the VLM schedule has stopped")]
    Stopped,
}

/// A job accepted by `Scheduler::submit`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Admission {
    /// Queued with room to spare.
    Queued,
    /// Queued by evicting this lower-priority job; its [`ClusterResult`] with
    /// [`ClusterStatus::Evicted`] also comes out of `poll()`.
    QueuedEvicting(JobKey),
    /// The cluster's held job was replaced by this one (a newer assessment with new
    /// evidence): its views are asked afresh and the old job yields no result; answers to
    /// requests of the old job still in flight are discarded.
    Replaced,
}

/// Checks a job's shape.
pub(crate) fn check(job: &ClusterJob) -> Result<(), SubmitError> {
    if !job.priority.is_finite() {
        return Err(SubmitError::Invalid(format!("priority {} is not finite", job.priority)));
    }
    if job.views.is_empty() || job.views.len() > MAX_VIEWS_PER_JOB {
        return Err(SubmitError::Invalid(format!(
            "{} views; 1..={MAX_VIEWS_PER_JOB} allowed",
            job.views.len()
        )));
    }
    if let Some((i, v)) = job.views.iter().enumerate().find(|(_, v)| v.is_empty() || v.len() > MAX_VIEW_BYTES)
    {
        return Err(SubmitError::Invalid(format!(
            "view {i} is {} bytes; 1..={MAX_VIEW_BYTES} allowed",
            v.len()
        )));
    }
    Ok(())
}
