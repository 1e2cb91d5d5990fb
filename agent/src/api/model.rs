//! JSON bodies of the HTTP API, shared by the server and the `vigil` CLI (one definition, so
//! the two cannot drift). Documented in `agent/openapi.yaml`.
//!
//! Floats that are NaN inside the agent ("not assessed yet") are `null` here: JSON has no NaN.

use ipc_types::{AgentStatus, ChangeState, ClusterStatus, CounterEntry, QueryFill, RunKind, RunStatus};
use serde::{Deserialize, Serialize};

/// Error body of every non-2xx answer.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ApiErrorBody {
    /// Machine-readable kind: `unauthorized`, `not_found`, `bad_request`, `conflict`, ...
    pub error: String,
    /// For humans.
    pub message: String,
}

/// One bounded structure and how full it is.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BoundFill {
    /// Name of the queue, map or cache.
    pub name: String,
    /// Entries (or bytes) now.
    pub len: u64,
    /// Configured bound.
    pub capacity: u64,
    /// `len / capacity`, 0..=1.
    pub fill: f64,
    /// Entries refused or evicted at the bound so far.
    pub dropped: u64,
}

/// Where the alignment of an unregistered run into its baseline's frame stands (figures not
/// yet known are `null`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RegistrationInfo {
    /// `loading`, `load_failed`, `unaligned`, `aligned` or `stale` (the newest keyframes drift
    /// from the alignment).
    pub state: String,
    /// Relocalised keyframes held by the aligner.
    pub pairs: u64,
    /// Of those, the ones that agree with the alignment.
    pub inliers: u64,
    /// `baseline_from_run` translation, metres.
    pub baseline_from_run_translation_m: Option<[f64; 3]>,
    /// `baseline_from_run` rotation, unit quaternion `x, y, z, w`.
    pub baseline_from_run_quat_xyzw: Option<[f64; 4]>,
    /// RMS camera-centre residual of the inliers, metres.
    pub rms_m: Option<f64>,
    /// RMS orientation residual of the inliers, degrees.
    pub rms_deg: Option<f64>,
    /// Median residual of the newest keyframes, metres (above the stale limit: stale).
    pub recent_m: Option<f64>,
    /// Median residual of the newest keyframes, degrees.
    pub recent_deg: Option<f64>,
}

impl From<ipc_types::RegistrationStatus> for RegistrationInfo {
    fn from(r: ipc_types::RegistrationStatus) -> Self {
        let known = |v: f64| v.is_finite().then_some(v);
        Self {
            state: r.state,
            pairs: r.pairs,
            inliers: r.inliers,
            baseline_from_run_translation_m: r.baseline_from_run_translation_m,
            baseline_from_run_quat_xyzw: r.baseline_from_run_quat_xyzw,
            rms_m: known(r.rms_m),
            rms_deg: known(r.rms_deg),
            recent_m: known(r.recent_m),
            recent_deg: known(r.recent_deg),
        }
    }
}

/// The VLM link.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct VlmInfo {
    /// A VLM is configured (`vlm.provider` is not `none`).
    pub enabled: bool,
    /// Last request reached the server (`null` when disabled).
    pub reachable: Option<bool>,
    /// Jobs waiting.
    pub queue_depth: u64,
    /// Bound of the queue.
    pub queue_capacity: u64,
    /// Requests in flight.
    pub in_flight: u64,
    /// Median latency of answered requests, milliseconds (`null` before the first).
    pub median_latency_ms: Option<u64>,
    /// Requests sent, answered, failed.
    pub sent: u64,
    /// Requests answered.
    pub answered: u64,
    /// Requests failed.
    pub failed: u64,
}

/// Disk use of the agent's folders.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DiskInfo {
    /// Folder of the run logs.
    pub record_dir: String,
    /// Bytes of `.mcap` files there.
    pub record_bytes: u64,
    /// Their budget.
    pub record_budget_bytes: u64,
    /// Free bytes on that file system (`null` when unknown).
    pub record_fs_free_bytes: Option<u64>,
    /// Run archive folder.
    pub data_dir: String,
    /// Bytes of the run archive (`null` before the first run of this agent).
    pub archive_bytes: Option<u64>,
    /// Its budget.
    pub archive_budget_bytes: u64,
    /// Free bytes on that file system (`null` when unknown).
    pub data_fs_free_bytes: Option<u64>,
}

/// The API's own counters.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct ApiCounters {
    /// Requests answered.
    pub requests: u64,
    /// Refused for a missing or wrong token.
    pub unauthorized: u64,
    /// Refused for a malformed or traversing path.
    pub bad_paths: u64,
    /// Bodies over the limit.
    pub too_large: u64,
    /// Control requests refused at the queue bound.
    pub busy: u64,
    /// Bytes of files served.
    pub file_bytes_served: u64,
    /// Connections open now.
    pub connections: u64,
    /// Connections sending a request's headers now (idle keep-alive included).
    #[serde(default)]
    pub reading_headers: u64,
    /// Connections closed unfinished at the bound on those sending headers (the oldest of the
    /// busiest address first).
    #[serde(default)]
    pub shed: u64,
    /// Connections closed for not completing a request's headers within
    /// `api.header_read_timeout_s`.
    #[serde(default)]
    pub header_timeouts: u64,
    /// Requests refused for headers over 64 KiB (431).
    #[serde(default)]
    pub headers_too_large: u64,
    /// Requests over `api.request_timeout_s` (503 `timeout`).
    #[serde(default)]
    pub timeouts: u64,
}

/// `GET /v1/status`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Status {
    /// Agent software version.
    pub version: String,
    /// Service prefix.
    pub service_prefix: String,
    /// Seconds since the agent started.
    pub uptime_s: f64,
    /// Frames taken from shared memory.
    pub frames_received: u64,
    /// Frames that passed validation.
    pub frames_accepted: u64,
    /// Rejections by reason (every reason listed).
    pub frames_rejected: Vec<CounterEntry>,
    /// Frames lost between sensor and agent.
    pub frames_lost: u64,
    /// Sensor sessions seen.
    pub streams_seen: u64,
    /// Keyframes kept since start.
    pub keyframes: u64,
    /// Accepted frames per second (last status interval).
    pub frame_rate_hz: f64,
    /// Keyframes per second.
    pub keyframe_rate_hz: f64,
    /// Last accepted frame (stream id, frame id).
    pub last_frame: Option<(u64, u64)>,
    /// Active query set version.
    pub query_version: u64,
    /// Active query texts.
    pub queries: Vec<String>,
    /// Active or last run.
    pub run: Option<RunStatus>,
    /// What the operator must know now, one sentence each; empty when all is well.
    #[serde(default)]
    pub warnings: Vec<String>,
    /// Registration of the active or last unregistered run (`null` for registered runs).
    #[serde(default)]
    pub registration: Option<RegistrationInfo>,
    /// Every bounded structure with its fill.
    pub bounds: Vec<BoundFill>,
    /// Every named counter.
    pub counters: Vec<CounterEntry>,
    /// Per-query voxel maps.
    pub fusion: Vec<QueryFill>,
    /// Object hypotheses of the current or last run.
    pub clusters_total: u64,
    /// VLM queue, latency, reachability.
    pub vlm: VlmInfo,
    /// Disk use.
    pub disk: DiskInfo,
    /// The API's counters.
    pub api: ApiCounters,
}

impl Status {
    /// Builds the HTTP status from the control status and what the API measures itself.
    pub fn from_agent(s: AgentStatus, disk: DiskInfo, api: ApiCounters) -> Self {
        let counter = |name: &str| s.counters.iter().find(|c| c.name == name).map(|c| c.count);
        let vlm_queue = s.bounded.iter().find(|b| b.name == "vlm_queue");
        let vlm = VlmInfo {
            enabled: vlm_queue.is_some(),
            reachable: vlm_queue.map(|_| counter("vlm_server_reachable").unwrap_or(0) != 0),
            queue_depth: vlm_queue.map_or(0, |q| q.len),
            queue_capacity: vlm_queue.map_or(0, |q| q.capacity),
            in_flight: counter("vlm_in_flight").unwrap_or(0),
            median_latency_ms: counter("vlm_median_latency_ms").filter(|&ms| ms > 0),
            sent: counter("vlm_sent").unwrap_or(0),
            answered: counter("vlm_answered").unwrap_or(0),
            failed: counter("vlm_failed").unwrap_or(0),
        };
        let disk = DiskInfo {
            archive_bytes: s.bounded.iter().find(|b| b.name == "archive_disk_bytes").map(|b| b.len),
            record_bytes: counter("record_dir_bytes").unwrap_or(disk.record_bytes),
            ..disk
        };
        let bounds = s
            .bounded
            .iter()
            .map(|b| BoundFill {
                name: b.name.clone(),
                len: b.len,
                capacity: b.capacity,
                fill: if b.capacity == 0 { 0.0 } else { b.len as f64 / b.capacity as f64 },
                dropped: b.dropped,
            })
            .collect();
        Self {
            version: s.version,
            service_prefix: s.service_prefix,
            uptime_s: s.uptime_s,
            frames_received: s.frames_received,
            frames_accepted: s.frames_accepted,
            frames_rejected: s.frames_rejected,
            frames_lost: s.frames_lost,
            streams_seen: s.streams_seen,
            keyframes: s.keyframes,
            frame_rate_hz: s.frame_rate_hz,
            keyframe_rate_hz: s.keyframe_rate_hz,
            last_frame: s.last_frame,
            query_version: s.queries.0,
            queries: s.queries.1,
            run: s.run,
            warnings: s.warnings,
            registration: s.registration.map(RegistrationInfo::from),
            bounds,
            counters: s.counters,
            fusion: s.fusion,
            clusters_total: s.clusters_total,
            vlm,
            disk,
            api,
        }
    }

    /// A named counter, 0 when unknown.
    pub fn counter(&self, name: &str) -> u64 {
        self.counters.iter().find(|c| c.name == name).map_or(0, |c| c.count)
    }
}

/// Run kind in JSON.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Kind {
    /// A cleared patrol.
    Baseline,
    /// A patrol compared with a baseline.
    Patrol,
}

impl From<Kind> for RunKind {
    fn from(k: Kind) -> Self {
        match k {
            Kind::Baseline => RunKind::Baseline,
            Kind::Patrol => RunKind::Patrol,
        }
    }
}

/// `POST /v1/runs`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StartRun {
    /// `baseline` or `patrol`.
    pub kind: Kind,
    /// Site name.
    pub site: String,
    /// Text queries to set before the run starts (empty: keep the active set).
    #[serde(default)]
    pub queries: Vec<String>,
    /// Baseline run to compare with (patrol; default the site's latest).
    #[serde(default)]
    pub baseline: Option<String>,
    /// The patrol's poses are not in the baseline's frame: relocalise its keyframes against
    /// the baseline and align the run before fusing (patrol only).
    #[serde(default)]
    pub unregistered: bool,
}

/// `PUT /v1/queries`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SetQueries {
    /// The query texts.
    pub queries: Vec<String>,
}

/// Answer of the mission-control routes.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CommandResult {
    /// What happened.
    pub message: String,
    /// The run affected.
    pub run: Option<RunStatus>,
}

/// A verdict name in JSON.
pub fn verdict_name(s: ChangeState) -> &'static str {
    match s {
        ChangeState::Candidate => "candidate",
        ChangeState::Changed => "changed",
        ChangeState::Unchanged => "unchanged",
        ChangeState::Unverified => "unverified",
    }
}

/// The query's part of a cluster id and of its evidence file names (as the change worker
/// writes them).
pub fn query_slug(q: &str) -> String {
    q.chars().map(|c| if c.is_ascii_alphanumeric() { c.to_ascii_lowercase() } else { '-' }).collect()
}

fn finite(x: f32) -> Option<f32> {
    x.is_finite().then_some(x)
}

/// One evidence image.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EvidenceEntry {
    /// File name (`<cluster id>-<k>.jpg`).
    pub name: String,
    /// Size, bytes.
    pub bytes: u64,
    /// Path of the image on this API.
    pub url: String,
}

/// One object hypothesis.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Cluster {
    /// API id: `<query slug>-<cluster id>`, unique within the run.
    pub id: String,
    /// Cluster id within its query's map.
    pub cluster_id: u64,
    /// Run id.
    pub run_id: u64,
    /// Query text.
    pub query: String,
    /// `candidate`, `changed`, `unchanged`, `unverified`.
    pub verdict: String,
    /// Who decided: `local`, `prefilter`, `vlm` or empty.
    pub decided_by: String,
    /// Change likelihood (`null` until assessed).
    pub likelihood: Option<f32>,
    /// The local scorer's likelihood.
    pub local_likelihood: Option<f32>,
    /// Prefilter verdict: `new`, `present`, `unknown` or empty.
    pub prefilter: String,
    /// Prefilter score.
    pub prefilter_score: Option<f32>,
    /// VLM views answered "new", views answered.
    pub vlm_votes: [u32; 2],
    /// Why the verdict is `unverified`; empty otherwise.
    pub reason: String,
    /// Voxels.
    pub voxels: u64,
    /// Points.
    pub points: u64,
    /// Mean detection likelihood.
    pub mean_likelihood: f32,
    /// Centroid, world metres.
    pub centroid_m: [f64; 3],
    /// Box minimum corner.
    pub min_m: [f64; 3],
    /// Box maximum corner.
    pub max_m: [f64; 3],
    /// Keyframes that observed it.
    pub keyframes: u64,
    /// Evicted from the map at the memory bound (summary kept).
    pub retired: bool,
    /// Evidence images (detail route only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub evidence: Option<Vec<EvidenceEntry>>,
}

impl From<&ClusterStatus> for Cluster {
    fn from(c: &ClusterStatus) -> Self {
        Self {
            id: format!("{}-{}", query_slug(&c.query), c.cluster_id),
            cluster_id: c.cluster_id,
            run_id: c.run_id,
            query: c.query.clone(),
            verdict: verdict_name(c.state).to_owned(),
            decided_by: c.decided_by.clone(),
            likelihood: finite(c.likelihood),
            local_likelihood: finite(c.local_likelihood),
            prefilter: c.prefilter.clone(),
            prefilter_score: finite(c.prefilter_score),
            vlm_votes: c.vlm_votes,
            reason: c.reason.clone(),
            voxels: c.voxels,
            points: c.points,
            mean_likelihood: c.mean_likelihood,
            centroid_m: c.centroid_m,
            min_m: c.min_m,
            max_m: c.max_m,
            keyframes: c.keyframes,
            retired: c.retired,
            evidence: None,
        }
    }
}

/// `GET /v1/clusters`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ClusterList {
    /// The run the clusters belong to (the agent holds the current or last run's).
    pub run: Option<RunStatus>,
    /// Clusters matching the filter.
    pub total: u64,
    /// The clusters, largest first.
    pub clusters: Vec<Cluster>,
}

/// One run log.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LogEntry {
    /// File name.
    pub name: String,
    /// Size now, bytes.
    pub bytes: u64,
    /// Modification time, seconds since the Unix epoch.
    pub modified_unix_s: u64,
    /// The recorder is writing it (download refused until finished).
    pub writing: bool,
    /// It ends with the MCAP end magic (a crash leaves unfinished files; they are served).
    pub finished: bool,
}

/// `GET /v1/logs`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LogList {
    /// Logs, by name.
    pub logs: Vec<LogEntry>,
}

/// Header carrying the SHA-256 (hex) of the whole log file.
pub const SHA256_HEADER: &str = "x-vigil-sha256";
