//! The `[record]` section of the agent configuration: where run logs go and every bound of
//! the recorder (queue, file size, directory budget, crash-safety interval).

use serde::Deserialize;

/// Recorder configuration.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecordConfig {
    /// Record runs at all. Off: nothing is queued, nothing is written.
    pub enabled: bool,
    /// Folder of the run logs (created when missing). One file per run, rotated at
    /// `max_file_bytes` into numbered parts.
    pub dir: String,
    /// Items waiting for the recorder thread, at most. At the bound the lowest-priority
    /// item is dropped and counted (see `record::Priority`).
    pub queue_max_items: usize,
    /// Bytes of payload waiting for the recorder thread, at most (same policy).
    pub queue_max_bytes: u64,
    /// A file is closed and the next part opened once it reaches this size, bytes.
    pub max_file_bytes: u64,
    /// Budget of all `.mcap` files in `dir` together, bytes. At `dir_budget_bytes −
    /// metadata_reserve_bytes` image and point-cloud channels stop; at the budget every
    /// channel stops (the file is finished). Every refused message is counted.
    pub dir_budget_bytes: u64,
    /// Room kept for metadata, verdicts, status and logs once images stop, bytes.
    pub metadata_reserve_bytes: u64,
    /// The open chunk is closed (and written to the OS) at least this often, milliseconds:
    /// after a crash (SIGKILL) everything older than this is readable.
    pub flush_interval_ms: u64,
    /// Uncompressed chunk size at which a chunk is closed early, bytes.
    pub chunk_bytes: u64,
    /// zstd level of the chunks (1 = fastest … 19).
    pub zstd_level: u32,
    /// JPEG quality of keyframe colour and evidence images (1..=100). Equal to
    /// `archive.jpeg_quality` (the default), keyframe colour is encoded once for both.
    pub jpeg_quality: u8,
    /// Depth is recorded every `depth_decimation`-th pixel in both directions (1 = full
    /// resolution: needed for an exact replay).
    pub depth_decimation: u32,
    /// Seconds between status and cluster snapshots in the log (0 = never). A snapshot costs
    /// the pipeline thread one `status()` (cluster summaries over every map).
    pub status_interval_s: f64,
    /// Seconds between map point clouds (0 = never); one query per interval, in turn, since
    /// collecting a map's points costs the pipeline thread time proportional to its voxels.
    pub map_points_interval_s: f64,
    /// Most points of one map point cloud (the rest is left out, counted).
    pub map_points_max: usize,
    /// Forward log lines (as filtered by `RUST_LOG`) into the log.
    pub record_logs: bool,
    /// Seconds a stopped run's file stays open for the verdicts, evidence and VLM exchanges
    /// its stop produces; the agent finishes it earlier once the change filter and the VLM
    /// queue are done with the run, and a new run finishes it at once.
    pub post_run_grace_s: f64,
    /// Nice value of the recorder thread (0..=19): encoding and compression yield the CPU to
    /// the pipeline; the queue absorbs the backlog.
    pub thread_nice: i32,
    /// Record the detector's masks exactly as received. Off (the default): likelihoods at or
    /// below `fusion.likelihood_threshold`, which fusion discards, are recorded as 0, so a
    /// replay still fuses exactly the same pixels, and the masks compress to a fraction (a
    /// detector's background noise is what makes them big). The detection message's
    /// `mask_floor` says which.
    pub raw_masks: bool,
    /// Mask bytes at or below this are recorded as 0 (set by the agent from
    /// `fusion.likelihood_threshold` unless `raw_masks`; 0 = as received).
    #[serde(skip)]
    pub mask_floor: u8,
}

impl Default for RecordConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            dir: "/var/lib/vigil/logs".into(),
            queue_max_items: 512,
            queue_max_bytes: 64 * 1024 * 1024,
            max_file_bytes: 2 * 1024 * 1024 * 1024,
            dir_budget_bytes: 32 * 1024 * 1024 * 1024,
            metadata_reserve_bytes: 256 * 1024 * 1024,
            flush_interval_ms: 1000,
            chunk_bytes: 4 * 1024 * 1024,
            zstd_level: 3,
            jpeg_quality: 90,
            depth_decimation: 1,
            status_interval_s: 5.0,
            map_points_interval_s: 10.0,
            map_points_max: 200_000,
            record_logs: true,
            post_run_grace_s: 300.0,
            thread_nice: 10,
            raw_masks: false,
            mask_floor: 0,
        }
    }
}

impl RecordConfig {
    /// Checks the ranges serde cannot.
    pub fn validate(&self) -> Result<(), String> {
        if self.dir.trim().is_empty() {
            return Err("record.dir must not be empty".into());
        }
        if self.queue_max_items == 0 || self.queue_max_bytes < 1024 * 1024 {
            return Err("record.queue_max_items must be > 0 and queue_max_bytes >= 1 MiB".into());
        }
        if self.max_file_bytes < 1024 * 1024 {
            return Err("record.max_file_bytes must be >= 1 MiB".into());
        }
        if self.metadata_reserve_bytes >= self.dir_budget_bytes {
            return Err("record.metadata_reserve_bytes must be below dir_budget_bytes".into());
        }
        if self.flush_interval_ms == 0 || self.flush_interval_ms > 60_000 {
            return Err("record.flush_interval_ms must be in 1..=60000".into());
        }
        if self.chunk_bytes < 64 * 1024 {
            return Err("record.chunk_bytes must be >= 64 KiB".into());
        }
        if !(1..=19).contains(&self.zstd_level) {
            return Err("record.zstd_level must be in 1..=19".into());
        }
        if !(1..=100).contains(&self.jpeg_quality) {
            return Err("record.jpeg_quality must be in 1..=100".into());
        }
        if self.depth_decimation == 0 || self.depth_decimation > 16 {
            return Err("record.depth_decimation must be in 1..=16".into());
        }
        if self.post_run_grace_s.is_nan() || self.post_run_grace_s < 0.0 {
            return Err("record.post_run_grace_s must be >= 0".into());
        }
        let intervals = [self.status_interval_s, self.map_points_interval_s];
        if intervals.iter().any(|s| !(s.is_finite() && *s >= 0.0)) {
            return Err("record.status_interval_s and map_points_interval_s must be >= 0".into());
        }
        if !(0..=19).contains(&self.thread_nice) {
            return Err("record.thread_nice must be in 0..=19".into());
        }
        if self.map_points_max == 0 {
            return Err("record.map_points_max must be > 0".into());
        }
        Ok(())
    }
}
