//! Control requests and responses (request-response service `control`), serde + postcard.
//!
//! Variable-size messages travel as a `[u8]` slice holding one postcard-encoded
//! [`Envelope`]; the envelope carries [`CONTROL_PROTOCOL_VERSION`] so old clients get a clear
//! error instead of garbage.

use serde::{Deserialize, Serialize};

/// Version of the control message encoding.
pub const CONTROL_PROTOCOL_VERSION: u16 = 4;

/// Kind of a mission run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub enum RunKind {
    /// A cleared patrol: its keyframes become the reference for later runs of the site.
    Baseline,
    /// A patrol compared with the site's baseline.
    Patrol,
}

/// A request to the agent.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum ControlRequest {
    /// Return [`AgentStatus`].
    GetStatus,
    /// Start a run of `site`. A patrol run compares with `baseline` (a run name) or, when
    /// `None`, with the site's latest baseline.
    StartRun {
        /// Baseline or patrol.
        kind: RunKind,
        /// Site (place) name.
        site: String,
        /// Baseline run to compare with (patrol only).
        baseline: Option<String>,
        /// The run's poses are not in the baseline's frame (patrol only): its keyframes are
        /// relocalised against the baseline and fused once the run is aligned.
        #[serde(default)]
        unregistered: bool,
    },
    /// Stop the active run.
    StopRun,
    /// Replace the active query set.
    SetQueries {
        /// Query texts, at most [`crate::MAX_QUERIES`].
        texts: Vec<String>,
    },
    /// List object hypotheses, largest first, one page at a time.
    ListClusters {
        /// Only clusters of this query.
        query: Option<String>,
        /// Entries to skip.
        offset: u32,
        /// Entries at most (capped at [`MAX_CLUSTERS_PER_PAGE`]).
        limit: u32,
    },
}

/// Most clusters in one [`ControlResponse::Clusters`] page (keeps a page well inside the
/// control service's message bound).
pub const MAX_CLUSTERS_PER_PAGE: u32 = 200;

/// A typed failure answer.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, thiserror::Error)]
pub enum ControlError {
    /// The request was malformed or carried a different protocol version.
    #[error("bad request: {0}")]
    BadRequest(String),
    /// The request conflicts with the agent's state (e.g. stop without an active run).
    #[error("conflict: {0}")]
    Conflict(String),
    /// The agent failed while carrying out the request.
    #[error("internal error: {0}")]
    Internal(String),
    /// The agent's disk is full (or its budget spent): nothing was changed.
    #[error("insufficient storage: {0}")]
    InsufficientStorage(String),
}

/// The agent's answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum ControlResponse {
    /// Answer to [`ControlRequest::GetStatus`].
    Status(Box<AgentStatus>),
    /// The request was carried out.
    Ok {
        /// What happened, for humans.
        message: String,
        /// The run affected, if any.
        run: Option<RunStatus>,
    },
    /// Answer to [`ControlRequest::ListClusters`].
    Clusters {
        /// Hypotheses matching the filter, in total.
        total: u64,
        /// This page.
        clusters: Vec<ClusterStatus>,
    },
    /// The request failed.
    Error(ControlError),
}

/// One named counter.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct CounterEntry {
    /// Stable machine name, e.g. `non_unit_quaternion`.
    pub name: String,
    /// Count since the agent started.
    pub count: u64,
}

/// How full one bounded queue, map or cache is.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct QueueFill {
    /// Name of the bounded structure.
    pub name: String,
    /// Entries now.
    pub len: u64,
    /// Configured bound.
    pub capacity: u64,
    /// Entries refused or evicted at the bound so far.
    pub dropped: u64,
}

impl CounterEntry {
    /// One entry per `(name, counter)`, each read now (relaxed: a status snapshot).
    pub fn of_atomics(counters: &[(&str, &std::sync::atomic::AtomicU64)]) -> Vec<Self> {
        counters
            .iter()
            .map(|(name, v)| Self {
                name: (*name).into(),
                count: v.load(std::sync::atomic::Ordering::Relaxed),
            })
            .collect()
    }
}

impl QueueFill {
    /// The fill of the structure `name`: `len` of `capacity`, `dropped` at the bound so far.
    pub fn new(name: &str, len: u64, capacity: u64, dropped: u64) -> Self {
        Self { name: name.into(), len, capacity, dropped }
    }
}

/// The active (or last) run.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct RunStatus {
    /// Numeric run id (stamped on keyframes and events).
    pub run_id: u64,
    /// Run name, unique per site.
    pub name: String,
    /// Site name.
    pub site: String,
    /// Baseline or patrol.
    pub kind: RunKind,
    /// Baseline run compared with (patrol only).
    pub baseline: Option<String>,
    /// Whether the run is still active.
    pub active: bool,
    /// Keyframes kept in this run.
    pub keyframes: u64,
}

/// Fusion fill of one query's voxel map.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct QueryFill {
    /// Query text.
    pub query: String,
    /// Voxels held.
    pub voxels: u64,
    /// Voxel bound of this map.
    pub voxel_capacity: u64,
    /// Live clusters (before the hypothesis filter).
    pub clusters: u64,
    /// Clusters retired at the bound (summary kept).
    pub retired_clusters: u64,
    /// Noise voxels evicted at the bound.
    pub evicted_noise_voxels: u64,
    /// Voxels refused at the bound.
    pub refused_voxels: u64,
    /// Estimated bytes used.
    pub bytes: u64,
}

/// One object hypothesis (a cluster that passed the filter). Its NaN fields are `null` in JSON
/// (serde_json writes a non-finite float so), and its JSON Schema says so.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct ClusterStatus {
    /// Stable cluster id (unique per query within a run).
    pub cluster_id: u64,
    /// Run id.
    pub run_id: u64,
    /// Query the cluster answers.
    pub query: String,
    /// Voxels.
    pub voxels: u64,
    /// Points accumulated.
    pub points: u64,
    /// Mean detection likelihood, 0..=1.
    pub mean_likelihood: f32,
    /// Centroid, world metres.
    pub centroid_m: [f64; 3],
    /// Box minimum corner, world metres.
    pub min_m: [f64; 3],
    /// Box maximum corner, world metres.
    pub max_m: [f64; 3],
    /// Keyframes that observed it.
    pub keyframes: u64,
    /// Verification state.
    pub state: crate::ChangeState,
    /// Evicted from the map at the memory bound; its summary is kept.
    pub retired: bool,
    /// Change likelihood behind `state` (VLM: true votes ÷ answered views; else the local
    /// scorer's); NaN until assessed.
    #[schemars(with = "Option<f32>")]
    pub likelihood: f32,
    /// The local scorer's likelihood (geometric prefilter + photometric); NaN until assessed.
    #[schemars(with = "Option<f32>")]
    pub local_likelihood: f32,
    /// The geometric prefilter's score (share of samples the baseline saw through); NaN until
    /// assessed or when nothing could be decided.
    #[schemars(with = "Option<f32>")]
    pub prefilter_score: f32,
    /// The prefilter's verdict: `new`, `present`, `unknown`, or empty until assessed.
    pub prefilter: String,
    /// Who decided `state`: `local`, `prefilter`, `vlm`, or empty.
    pub decided_by: String,
    /// VLM views answered "new" and views answered at all.
    pub vlm_votes: [u32; 2],
    /// Why `state` is `Unverified` (e.g. "awaiting the VLM", "nothing comparable with the
    /// baseline ..."); empty for every other state.
    pub reason: String,
}

/// Snapshot of the agent's counters and state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct AgentStatus {
    /// Agent software version.
    pub version: String,
    /// Service prefix the agent serves.
    pub service_prefix: String,
    /// Seconds since the agent started.
    pub uptime_s: f64,
    /// Frames taken from shared memory.
    pub frames_received: u64,
    /// Frames that passed validation.
    pub frames_accepted: u64,
    /// Frames rejected, by reason (every reason listed, zeros included).
    pub frames_rejected: Vec<CounterEntry>,
    /// Frames lost between sensor and agent (gaps in frame ids).
    pub frames_lost: u64,
    /// Sensor sessions (stream ids) seen.
    pub streams_seen: u64,
    /// Keyframes kept since start, all runs.
    pub keyframes: u64,
    /// Accepted frames per second over the last status interval.
    pub frame_rate_hz: f64,
    /// Keyframes per second over the last status interval.
    pub keyframe_rate_hz: f64,
    /// Last accepted frame (stream id, frame id).
    pub last_frame: Option<(u64, u64)>,
    /// Active query set version and texts.
    pub queries: (u64, Vec<String>),
    /// The active or last run.
    pub run: Option<RunStatus>,
    /// Fill levels of every bounded structure.
    pub bounded: Vec<QueueFill>,
    /// Further named counters (join, fusion).
    pub counters: Vec<CounterEntry>,
    /// Per-query voxel maps.
    pub fusion: Vec<QueryFill>,
    /// Object hypotheses, largest first (at most a bounded number; see `clusters_total`).
    pub clusters: Vec<ClusterStatus>,
    /// Number of hypotheses in total.
    pub clusters_total: u64,
    /// Registration of the active (or last) unregistered run; `None` for registered runs.
    #[serde(default)]
    pub registration: Option<RegistrationStatus>,
    /// What the operator must know now, one sentence each (e.g. every detection of the run
    /// refused, a baseline only partly archived); empty when all is well.
    #[serde(default)]
    pub warnings: Vec<String>,
}

/// Where the alignment of an unregistered run into its baseline's frame stands. Its NaN fields
/// are `null` in JSON, as for [`ClusterStatus`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct RegistrationStatus {
    /// `loading` (baseline index being built), `load_failed`, `unaligned`, `aligned`, or
    /// `stale` (the newest keyframes no longer fit the alignment: drift).
    pub state: String,
    /// `baseline_from_run` translation, metres (once estimated).
    pub baseline_from_run_translation_m: Option<[f64; 3]>,
    /// `baseline_from_run` rotation, unit quaternion `x, y, z, w` (once estimated).
    pub baseline_from_run_quat_xyzw: Option<[f64; 4]>,
    /// Relocalised keyframes that agree with the alignment.
    pub inliers: u64,
    /// Relocalised keyframes held by the aligner.
    pub pairs: u64,
    /// RMS camera-centre residual of the inliers, metres (NaN before the alignment).
    #[schemars(with = "Option<f64>")]
    pub rms_m: f64,
    /// RMS orientation residual of the inliers, degrees (NaN before the alignment).
    #[schemars(with = "Option<f64>")]
    pub rms_deg: f64,
    /// Median residual of the newest keyframes against the alignment, metres (above the stale
    /// limit: stale; NaN before the run is aligned).
    #[schemars(with = "Option<f64>")]
    pub recent_m: f64,
    /// Median residual of the newest keyframes against the alignment, degrees (NaN before the
    /// run is aligned).
    #[schemars(with = "Option<f64>")]
    pub recent_deg: f64,
}

impl AgentStatus {
    /// The count of one rejection reason, 0 when unknown.
    pub fn rejected(&self, reason: &str) -> u64 {
        self.frames_rejected.iter().find(|c| c.name == reason).map_or(0, |c| c.count)
    }
    /// A named counter, 0 when unknown.
    pub fn counter(&self, name: &str) -> u64 {
        self.counters.iter().find(|c| c.name == name).map_or(0, |c| c.count)
    }
    /// Total rejected frames.
    pub fn rejected_total(&self) -> u64 {
        self.frames_rejected.iter().map(|c| c.count).sum()
    }
}

/// What travels on the wire: a version plus the body.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Envelope<T> {
    /// Must equal [`CONTROL_PROTOCOL_VERSION`].
    pub protocol_version: u16,
    /// The request or response.
    pub body: T,
}

/// Why a control message could not be decoded or encoded.
#[derive(Debug, thiserror::Error)]
pub enum CodecError {
    /// Not a postcard envelope of the expected type.
    #[error("undecodable control message: {0}")]
    Postcard(#[from] postcard::Error),
    /// Another protocol version.
    #[error("control protocol version {0}, expected {CONTROL_PROTOCOL_VERSION}")]
    Version(u16),
    /// Larger than the service carries.
    #[error("control message of {0} bytes exceeds {max} bytes", max = crate::services::CONTROL_MAX_MESSAGE_BYTES)]
    TooLarge(usize),
}

/// Encodes a request or response into its wire bytes.
pub fn encode<T: Serialize>(body: &T) -> Result<Vec<u8>, CodecError> {
    let bytes = postcard::to_stdvec(&Envelope { protocol_version: CONTROL_PROTOCOL_VERSION, body })?;
    if bytes.len() > crate::services::CONTROL_MAX_MESSAGE_BYTES {
        return Err(CodecError::TooLarge(bytes.len()));
    }
    Ok(bytes)
}

/// Decodes wire bytes, checking the protocol version.
pub fn decode<T: for<'de> Deserialize<'de>>(bytes: &[u8]) -> Result<T, CodecError> {
    #[derive(Deserialize)]
    struct VersionOnly {
        protocol_version: u16,
    }
    let v: VersionOnly = postcard::take_from_bytes(bytes).map(|(v, _)| v)?;
    if v.protocol_version != CONTROL_PROTOCOL_VERSION {
        return Err(CodecError::Version(v.protocol_version));
    }
    let env: Envelope<T> = postcard::from_bytes(bytes)?;
    Ok(env.body)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn status() -> AgentStatus {
        AgentStatus {
            version: "0.1.0".into(),
            service_prefix: "vigil/t".into(),
            uptime_s: 1.5,
            frames_received: 10,
            frames_accepted: 9,
            frames_rejected: vec![CounterEntry { name: "nan_pose".into(), count: 1 }],
            frames_lost: 2,
            streams_seen: 1,
            keyframes: 3,
            frame_rate_hz: 30.0,
            keyframe_rate_hz: 5.0,
            last_frame: Some((7, 9)),
            queries: (1, vec!["trash".into()]),
            run: Some(RunStatus {
                run_id: 1,
                name: "r1".into(),
                site: "office".into(),
                kind: RunKind::Patrol,
                baseline: None,
                active: true,
                keyframes: 3,
            }),
            bounded: vec![QueueFill { name: "keyframe_index".into(), len: 3, capacity: 100, dropped: 0 }],
            counters: vec![CounterEntry { name: "join_joined".into(), count: 2 }],
            fusion: vec![QueryFill {
                query: "trash".into(),
                voxels: 10,
                voxel_capacity: 100,
                clusters: 1,
                retired_clusters: 0,
                evicted_noise_voxels: 0,
                refused_voxels: 0,
                bytes: 2000,
            }],
            clusters: vec![ClusterStatus {
                cluster_id: 1,
                run_id: 1,
                query: "trash".into(),
                voxels: 10,
                points: 100,
                mean_likelihood: 0.7,
                centroid_m: [1.0, 2.0, 0.5],
                min_m: [0.9, 1.9, 0.4],
                max_m: [1.1, 2.1, 0.6],
                keyframes: 3,
                state: crate::ChangeState::Candidate,
                retired: false,
                likelihood: 0.8,
                local_likelihood: 0.7,
                prefilter_score: 0.9,
                prefilter: "new".into(),
                decided_by: "vlm".into(),
                vlm_votes: [4, 5],
                reason: String::new(),
            }],
            clusters_total: 1,
            registration: None,
            warnings: vec!["every detection of run r refused".into()],
        }
    }

    #[test]
    fn round_trip_every_variant() {
        let reqs = vec![
            ControlRequest::GetStatus,
            ControlRequest::StartRun {
                kind: RunKind::Baseline,
                site: "home".into(),
                baseline: None,
                unregistered: false,
            },
            ControlRequest::StartRun {
                kind: RunKind::Patrol,
                site: "home".into(),
                baseline: Some("b1".into()),
                unregistered: true,
            },
            ControlRequest::StopRun,
            ControlRequest::SetQueries { texts: vec!["trash".into(), "dishes".into()] },
            ControlRequest::ListClusters { query: Some("trash".into()), offset: 10, limit: 5 },
        ];
        for r in reqs {
            let back: ControlRequest = decode(&encode(&r).unwrap()).unwrap();
            assert_eq!(back, r);
        }
        let resps = vec![
            ControlResponse::Status(Box::new(status())),
            ControlResponse::Ok { message: "ok".into(), run: None },
            ControlResponse::Error(ControlError::Conflict("no run".into())),
            ControlResponse::Clusters { total: 0, clusters: vec![] },
        ];
        for r in resps {
            let back: ControlResponse = decode(&encode(&r).unwrap()).unwrap();
            assert_eq!(back, r);
        }
        assert_eq!(status().rejected("nan_pose"), 1);
        assert_eq!(status().rejected("other"), 0);
    }

    #[test]
    fn wrong_version_is_typed() {
        let bytes =
            postcard::to_stdvec(&Envelope { protocol_version: 99, body: ControlRequest::GetStatus }).unwrap();
        assert!(matches!(decode::<ControlRequest>(&bytes), Err(CodecError::Version(99))));
    }

    proptest! {
        #[test]
        fn garbage_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..256)) {
            let _ = decode::<ControlRequest>(&bytes);
            let _ = decode::<ControlResponse>(&bytes);
        }
    }
}
