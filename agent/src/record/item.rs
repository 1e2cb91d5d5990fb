//! What the pipeline hands the recorder: one [`RecordItem`] per fact worth keeping, owned
//! (the caller's buffers are released at once), with the [`Priority`] that decides what is
//! dropped first when the recorder falls behind or the disk budget runs out.

use ipc_types::{AgentStatus, ChangeState, ClusterStatus, DetectionHeader, FrameHeader, RunStatus};
use serde::Serialize;

use crate::ingest::ValidFrame;
use crate::keyframe::SharedKeyframe;

/// Drop order at a bound: lower values go first. Items of equal priority are never evicted
/// for one another; the newcomer is refused instead, so what was recorded stays a prefix.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Priority {
    /// Keyframe images and evidence images: large, dropped first.
    Image = 0,
    /// Map point clouds: large and periodic (the next one supersedes it).
    Bulk = 1,
    /// Detections, poses, cluster snapshots: small, needed for replay and analysis.
    Data = 2,
    /// Verdicts, VLM exchanges, status, log lines: dropped last.
    Metadata = 3,
}

/// One keyframe as selected: its geometry (pose, intrinsics, colour, depth) and identity.
#[derive(Debug, Clone)]
pub struct KeyframeRecord {
    /// Sensor stream id.
    pub stream_id: u64,
    /// Frame id within the stream.
    pub frame_id: u64,
    /// Capture time, ns since the Unix epoch.
    pub stamp_ns: u64,
    /// Geometry and pixels (`color` may be empty: then no colour image is written), shared
    /// with the stages that use the same keyframe.
    pub geometry: SharedKeyframe,
    /// The pose quaternion exactly as the frame header carried it (the geometry's is
    /// renormalised); recorded so that a replay feeds the agent bit-identical input.
    pub received_quat_xyzw: [f64; 4],
    /// The frame of the pose: `world` (the baseline's), or [`RUN_FRAME`] for an unregistered
    /// run (its poses as received; the alignment places `odom` in the world).
    pub parent_frame: &'static str,
}

impl KeyframeRecord {
    /// The record of a selected keyframe: its identity from the validated frame, the pose as
    /// the header carried it, and the keyframe's shared pixels (not copied).
    pub fn new(header: &FrameHeader, frame: &ValidFrame, geometry: SharedKeyframe) -> Self {
        Self {
            stream_id: frame.stream_id,
            frame_id: frame.frame_id,
            stamp_ns: frame.stamp_ns,
            received_quat_xyzw: header.world_from_camera_quat_xyzw,
            parent_frame: "world",
            geometry,
        }
    }
}

/// What the mission did with a detection message.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum DetectionOutcome {
    /// Fused into the maps, with this many back-projected points.
    Fused {
        /// Points back-projected over all masks.
        points: u64,
    },
    /// Refused by the join, for this reason (e.g. `unmatched`, `duplicate`).
    Refused {
        /// Stable reason name.
        reason: String,
    },
}

/// One detector answer as received: header, the raw masks (replay needs them), the query
/// texts the masks answer, and what fusion did with it.
#[derive(Debug, Clone)]
pub struct DetectionRecord {
    /// The header as received.
    pub header: DetectionHeader,
    /// `mask_count` masks of `mask_width_px × mask_height_px` bytes, back to back.
    pub masks: Vec<u8>,
    /// The active query texts, in mask order.
    pub queries: Vec<String>,
    /// Fused or refused.
    pub outcome: DetectionOutcome,
}

/// The frame an unregistered run's own odometry poses are in (`/tf`: `world → odom` is its
/// alignment, once found; its keyframes' cameras hang below `odom`).
pub const RUN_FRAME: &str = "odom";

/// A transform outside keyframes (keyframes carry their own): a camera pose, or an
/// unregistered run's alignment `world → odom`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseRecord {
    /// Capture time, ns since the Unix epoch.
    pub stamp_ns: u64,
    /// Parent frame (`world`, or [`RUN_FRAME`]).
    pub parent_frame: &'static str,
    /// Child frame (`camera`, or [`RUN_FRAME`] for an alignment).
    pub child_frame: &'static str,
    /// Camera centre, world metres.
    pub translation_m: [f64; 3],
    /// `world_from_camera` rotation, unit quaternion x, y, z, w.
    pub quat_xyzw: [f64; 4],
}

/// The points of one query's map, for a `foxglove.PointCloud`.
#[derive(Debug, Clone, PartialEq)]
pub struct MapPointsRecord {
    /// The query.
    pub query: String,
    /// Voxel centres (world metres) and their cluster (None = noise).
    pub points: Vec<([f32; 3], Option<u64>)>,
    /// Points left out at `record.map_points_max`.
    pub truncated: u64,
}

/// One change-filter verdict on a cluster.
#[derive(Debug, Clone, PartialEq, Serialize, schemars::JsonSchema)]
pub struct Verdict {
    /// Cluster id (unique per query within the run).
    pub cluster_id: u64,
    /// The query the cluster answers.
    pub query: String,
    /// Change likelihood, 0..=1; `null` in the log when there is none (NaN: unverified).
    #[schemars(with = "Option<f32>")]
    pub likelihood: f32,
    /// The decided state.
    pub state: ChangeState,
    /// Score of the geometric prefilter, if it ran.
    pub prefilter_score: Option<f32>,
    /// The prefilter's decision: `new`, `present` or `unknown` (empty when it did not run).
    #[schemars(extend("enum" = ["", "new", "present", "unknown"]))]
    pub prefilter: String,
    /// Who decided: `prefilter`, `local` (the embedded scorer), `vlm` or `none`.
    #[schemars(extend("enum" = ["prefilter", "local", "vlm", "none"]))]
    pub decided_by: String,
    /// The local scorer's likelihood, if it could compare anything.
    pub local_likelihood: Option<f32>,
    /// VLM votes: views answered "new", views answered.
    pub vlm_votes: [u32; 2],
    /// Why the state is `Unverified`; empty otherwise.
    pub reason: String,
    /// This verdict is a new assessment of the cluster: the evidence images recorded after it
    /// replace the earlier ones. `false` for a decision on the same assessment (the VLM's
    /// answers, the local scorer after the VLM), whose evidence is the one recorded before.
    pub new_assessment: bool,
}

impl Verdict {
    /// The record of a verdict of the table; `new_assessment`: see [`Verdict::new_assessment`].
    pub fn of(cluster_id: u64, query: &str, v: &crate::verdicts::Verdict, new_assessment: bool) -> Self {
        let finite = |x: f32| x.is_finite().then_some(x);
        Self {
            cluster_id,
            query: query.to_owned(),
            likelihood: v.likelihood,
            state: v.state,
            prefilter_score: finite(v.prefilter_score),
            prefilter: if v.assessment.is_some() {
                crate::verdicts::prefilter_name(v.prefilter).to_owned()
            } else {
                String::new()
            },
            decided_by: v.decided_by.to_owned(),
            local_likelihood: finite(v.local_likelihood),
            vlm_votes: v.vlm_votes,
            reason: v.reason.clone(),
            new_assessment,
        }
    }
}

/// One request to the VLM and its answer.
#[derive(Debug, Clone, PartialEq, Serialize, schemars::JsonSchema)]
pub struct VlmExchange {
    /// Cluster asked about, if any.
    pub cluster_id: Option<u64>,
    /// Model name.
    pub model: String,
    /// Server URL.
    pub url: String,
    /// The prompt text.
    pub prompt: String,
    /// The raw answer (empty on error).
    pub answer: String,
    /// Seconds from request to answer.
    pub latency_s: f64,
    /// Whether a usable answer came back.
    pub ok: bool,
    /// Error text when not ok.
    pub error: Option<String>,
}

/// A composed evidence image (JPEG) shown to the VLM.
#[derive(Debug, Clone, PartialEq)]
pub struct EvidenceImage {
    /// The cluster it is about.
    pub cluster_id: u64,
    /// The query.
    pub query: String,
    /// JPEG bytes.
    pub jpeg: Vec<u8>,
}

/// Severity of a log line (as `foxglove.Log` levels).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogLevel {
    /// DEBUG and TRACE.
    Debug,
    /// INFO.
    Info,
    /// WARN.
    Warn,
    /// ERROR.
    Error,
}

/// One log line.
#[derive(Debug, Clone, PartialEq)]
pub struct LogRecord {
    /// Severity.
    pub level: LogLevel,
    /// The tracing target (module path).
    pub target: String,
    /// Message and fields, formatted.
    pub message: String,
    /// Source file, if known.
    pub file: String,
    /// Source line, 0 if unknown.
    pub line: u32,
}

/// One thing to record. Add variants here for new kinds (and map them in
/// `record::channels`); the enum is the whole interface between pipeline and recorder.
#[derive(Debug, Clone)]
pub enum RecordItem {
    /// A keyframe: colour (JPEG), depth (16-bit PNG), calibration, pose and identity.
    Keyframe(Box<KeyframeRecord>),
    /// A detector answer with its raw masks.
    Detection(Box<DetectionRecord>),
    /// A camera pose.
    CameraPose(PoseRecord),
    /// A query's map points (periodic).
    MapPoints(Box<MapPointsRecord>),
    /// The current object hypotheses.
    Clusters(Vec<ClusterStatus>),
    /// A change verdict.
    Verdict(Verdict),
    /// A VLM request and answer.
    VlmExchange(Box<VlmExchange>),
    /// A composed evidence image.
    EvidenceImage(Box<EvidenceImage>),
    /// An agent status snapshot.
    Status(Box<AgentStatus>),
    /// A log line.
    Log(LogRecord),
}

impl RecordItem {
    /// The drop priority of this item.
    pub fn priority(&self) -> Priority {
        match self {
            RecordItem::Keyframe(_) | RecordItem::EvidenceImage(_) => Priority::Image,
            RecordItem::MapPoints(_) => Priority::Bulk,
            RecordItem::Detection(_) | RecordItem::CameraPose(_) | RecordItem::Clusters(_) => Priority::Data,
            RecordItem::Verdict(_)
            | RecordItem::VlmExchange(_)
            | RecordItem::Status(_)
            | RecordItem::Log(_) => Priority::Metadata,
        }
    }

    /// Stable name of the kind, the key of the per-kind counters.
    pub fn kind(&self) -> &'static str {
        match self {
            RecordItem::Keyframe(_) => "keyframe",
            RecordItem::Detection(_) => "detection",
            RecordItem::CameraPose(_) => "camera_pose",
            RecordItem::MapPoints(_) => "map_points",
            RecordItem::Clusters(_) => "clusters",
            RecordItem::Verdict(_) => "verdict",
            RecordItem::VlmExchange(_) => "vlm",
            RecordItem::EvidenceImage(_) => "evidence",
            RecordItem::Status(_) => "status",
            RecordItem::Log(_) => "log",
        }
    }

    /// Approximate heap bytes the item holds (the queue's byte bound counts this).
    pub fn approx_bytes(&self) -> u64 {
        let b = match self {
            RecordItem::Keyframe(k) => k.geometry.color.len() + k.geometry.depth.len() * 2,
            RecordItem::Detection(d) => d.masks.len() + d.queries.iter().map(String::len).sum::<usize>(),
            RecordItem::CameraPose(_) => 0,
            RecordItem::MapPoints(m) => m.points.len() * 24,
            RecordItem::Clusters(c) => c.len() * 160,
            RecordItem::Verdict(v) => v.query.len(),
            RecordItem::VlmExchange(v) => v.prompt.len() + v.answer.len(),
            RecordItem::EvidenceImage(e) => e.jpeg.len(),
            RecordItem::Status(_) => 4096,
            RecordItem::Log(l) => l.message.len() + l.target.len(),
        };
        b as u64 + 64
    }
}

/// Every item kind, in [`RecordItem::kind`] names (for counters that list zeros too).
pub const KINDS: [&str; 10] = [
    "keyframe",
    "detection",
    "camera_pose",
    "map_points",
    "clusters",
    "verdict",
    "vlm",
    "evidence",
    "status",
    "log",
];

/// What the recorder is told about a run when its file opens (the metadata record).
#[derive(Debug, Clone, PartialEq)]
pub struct RunInfo {
    /// The run as the registry has it.
    pub run: RunStatus,
    /// Agent software version.
    pub version: String,
    /// The configuration in force, human-readable.
    pub config: String,
    /// Service prefix of the agent.
    pub service_prefix: String,
}
