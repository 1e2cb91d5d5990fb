//! The agent's counters and their snapshot as [`ipc_types::AgentStatus`] — what the status line,
//! the control service and (later) the HTTP API and the MCAP recorder report.

use std::time::Instant;

use ipc_types::{AgentStatus, CounterEntry, QueueFill, RunStatus};

use crate::ingest::RejectReason;

/// Counters of the ingest and keyframe stages, owned by the mission loop.
#[derive(Debug)]
pub struct Counters {
    started: Instant,
    /// Samples taken from the frames service.
    pub frames_received: u64,
    /// Frames that passed validation.
    pub frames_accepted: u64,
    /// Rejections by reason, indexed like [`RejectReason::ALL`].
    pub rejected: [u64; RejectReason::ALL.len()],
    /// Keyframes kept, all runs.
    pub keyframes: u64,
    /// Keyframe notices that could not be published (no memory to loan, etc.).
    pub notice_publish_failures: u64,
    /// Errors from the shared-memory receive call.
    pub receive_errors: u64,
    /// Valid frames that arrived while no run was active: they touch no run's map, archive
    /// or keyframes (a sensor under systemd keeps publishing between runs).
    pub frames_outside_run: u64,
    /// Last accepted (stream, frame).
    pub last_frame: Option<(u64, u64)>,
    rate_mark: (Instant, u64, u64),
    /// Accepted frames per second over the last rate window.
    pub frame_rate_hz: f64,
    /// Keyframes per second over the last rate window.
    pub keyframe_rate_hz: f64,
}

impl Default for Counters {
    fn default() -> Self {
        let now = Instant::now();
        Self {
            started: now,
            frames_received: 0,
            frames_accepted: 0,
            rejected: [0; RejectReason::ALL.len()],
            keyframes: 0,
            notice_publish_failures: 0,
            receive_errors: 0,
            frames_outside_run: 0,
            last_frame: None,
            rate_mark: (now, 0, 0),
            frame_rate_hz: 0.0,
            keyframe_rate_hz: 0.0,
        }
    }
}

impl Counters {
    /// Counts one rejection.
    pub fn reject(&mut self, reason: RejectReason) {
        self.rejected[reason.index()] += 1;
    }

    /// Total rejections.
    pub fn rejected_total(&self) -> u64 {
        self.rejected.iter().sum()
    }

    /// Updates the rates when at least `window_s` passed since the last update.
    pub fn update_rates(&mut self, now: Instant, window_s: f64) {
        let (t0, f0, k0) = self.rate_mark;
        let dt = now.duration_since(t0).as_secs_f64();
        if dt >= window_s && dt > 0.0 {
            self.frame_rate_hz = (self.frames_accepted - f0) as f64 / dt;
            self.keyframe_rate_hz = (self.keyframes - k0) as f64 / dt;
            self.rate_mark = (now, self.frames_accepted, self.keyframes);
        }
    }

    /// Seconds since start.
    pub fn uptime_s(&self) -> f64 {
        self.started.elapsed().as_secs_f64()
    }

    /// Rejections as named entries, every reason listed.
    pub fn rejected_entries(&self) -> Vec<CounterEntry> {
        RejectReason::ALL
            .iter()
            .map(|r| CounterEntry { name: r.name().to_owned(), count: self.rejected[r.index()] })
            .collect()
    }
}

/// Everything else a status snapshot needs from the mission.
pub struct Extra {
    /// Service prefix.
    pub service_prefix: String,
    /// Frames lost (gaps).
    pub frames_lost: u64,
    /// Streams seen.
    pub streams_seen: u64,
    /// Query set.
    pub queries: (u64, Vec<String>),
    /// Current or last run.
    pub run: Option<RunStatus>,
    /// Bounded structures.
    pub bounded: Vec<QueueFill>,
    /// Named counters of later stages.
    pub counters: Vec<CounterEntry>,
    /// Per-query voxel maps.
    pub fusion: Vec<ipc_types::QueryFill>,
    /// Object hypotheses (bounded list).
    pub clusters: Vec<ipc_types::ClusterStatus>,
    /// All hypotheses.
    pub clusters_total: u64,
    /// What the operator must know now.
    pub warnings: Vec<String>,
}

/// Builds the wire snapshot.
pub fn snapshot(c: &Counters, extra: Extra) -> AgentStatus {
    AgentStatus {
        version: crate::VERSION.to_owned(),
        service_prefix: extra.service_prefix,
        uptime_s: c.uptime_s(),
        frames_received: c.frames_received,
        frames_accepted: c.frames_accepted,
        frames_rejected: c.rejected_entries(),
        frames_lost: extra.frames_lost,
        streams_seen: extra.streams_seen,
        keyframes: c.keyframes,
        frame_rate_hz: c.frame_rate_hz,
        keyframe_rate_hz: c.keyframe_rate_hz,
        last_frame: c.last_frame,
        queries: extra.queries,
        run: extra.run,
        bounded: extra.bounded,
        counters: extra.counters,
        fusion: extra.fusion,
        clusters: extra.clusters,
        clusters_total: extra.clusters_total,
        registration: None,
        warnings: extra.warnings,
    }
}

/// One human-readable status line (non-zero rejection reasons only).
pub fn status_line(s: &AgentStatus) -> String {
    let reasons: Vec<String> =
        s.frames_rejected.iter().filter(|c| c.count > 0).map(|c| format!("{}={}", c.name, c.count)).collect();
    let run = s.run.as_ref().map_or_else(
        || "none".to_owned(),
        |r| format!("{}({:?},{})", r.name, r.kind, if r.active { "active" } else { "stopped" }),
    );
    format!(
        "received={} accepted={} rejected={}{} lost={} streams={} keyframes={} rate={:.1}Hz keyframe_rate={:.1}Hz detections={} clusters={} run={}",
        s.frames_received,
        s.frames_accepted,
        s.rejected_total(),
        if reasons.is_empty() { String::new() } else { format!(" [{}]", reasons.join(" ")) },
        s.frames_lost,
        s.streams_seen,
        s.keyframes,
        s.frame_rate_hz,
        s.keyframe_rate_hz,
        s.counter("join_joined"),
        s.clusters_total,
        run
    ) + &s.registration.as_ref().map_or_else(String::new, |r| {
        format!(
            " registration={} pairs={} inliers={} rms={:.3}m/{:.2}deg recent={:.3}m/{:.2}deg",
            r.state, r.pairs, r.inliers, r.rms_m, r.rms_deg, r.recent_m, r.recent_deg
        )
    }) + &s.warnings.iter().map(|w| format!(" WARNING: {w}")).collect::<String>()
}
