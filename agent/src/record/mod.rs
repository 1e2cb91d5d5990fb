//! Recording: every run becomes one MCAP log that Foxglove opens, a crash cannot corrupt
//! (chunks close on a time bound), and `vigil-sensor --source mcap:FILE` replays.
//!
//! The pipeline hands owned [`RecordItem`]s to a [`Recorder`] with the non-blocking
//! [`Recorder::try_record`]; the recorder's own thread encodes them ([`channels`]: Foxglove
//! well-known protobuf schemas where one exists, JSON + jsonschema otherwise), compresses
//! (zstd, on that thread only) and writes ([`file`](mod@file)). Bounds and their policies: see
//! [`recorder`]. [`logs`] checks and recovers files; [`log_layer`] forwards log lines.
//!
//! `record` reads what the stages publish; no stage imports it.

pub mod channels;
pub mod config;
pub mod file;
pub mod item;
pub mod log_layer;
pub mod logs;
pub mod recorder;

pub use channels::topics;
pub use config::RecordConfig;
pub use item::{
    DetectionOutcome, DetectionRecord, EvidenceImage, KeyframeRecord, LogLevel, LogRecord, MapPointsRecord,
    PoseRecord, Priority, RUN_FRAME, RecordItem, RunInfo, Verdict, VlmExchange,
};
pub use log_layer::RecordLayer;
pub use recorder::{
    ChannelStats, KindStats, RecordStats, RecordWatch, Recorder, RecorderError, RecorderSender,
};

#[cfg(test)]
mod tests;
