//! The HTML report of a run (`vigil report RUN.mcap -o report.html`): what the analyst reads
//! after a mission, built from the run's MCAP log alone.
//!
//! [`read_run`] walks the log with the same tolerant reader as `vigil logs recover`
//! ([`crate::record::logs::for_each_record`]), so a log a crash left truncated reads up to
//! its damage. From it the report takes: the `vigil.run` / `vigil.config` metadata (header),
//! `/vigil/verdicts` (state and likelihood of each cluster as decided), the last
//! `/vigil/status` snapshot (prefilter verdict and score, local likelihood, VLM votes, who
//! decided, size and position; it is taken after the change filter finished), the
//! `/vigil/evidence` images (the composed baseline | current pairs shown to the VLM, named
//! `query/cluster_id`) and `/vigil/vlm` exchanges (counts and latency). Everything else is
//! skipped. [`truth`] adds ground-truth labels, [`roc`] the ROC curve, [`html`] renders one
//! self-contained page (images as base64 data URIs, inline CSS and SVG, no network).
//!
//! Bounds, all in [`ReportOptions`] and stated on the page when they bite: images held while
//! reading (bytes), images embedded (count, per cluster, bytes), unchanged and unverified
//! clusters listed, config text shown. A message that does not decode is counted per topic
//! and reported, never fatal; a missing channel is a note on the page.

pub mod html;
mod reader;
pub mod roc;
pub mod truth;

use std::collections::BTreeMap;
use std::path::Path;

use serde::Serialize;

use crate::record::logs::{CheckReport, LogsError};

pub use reader::read_run;
pub use truth::{Truth, TruthError};

/// Limits of one report.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportOptions {
    /// Evidence images embedded in the page, at most (changed clusters first).
    pub max_images: usize,
    /// Evidence images embedded per changed or unverified cluster, at most (one per sampled
    /// view).
    pub max_images_per_cluster: usize,
    /// Evidence images embedded per unchanged cluster, at most.
    pub max_images_per_unchanged: usize,
    /// Bytes of embedded images (before base64), at most.
    pub max_image_bytes: u64,
    /// Bytes of evidence images held while reading the log, at most (later ones are counted).
    pub max_read_image_bytes: u64,
    /// Unchanged clusters listed with their images (the most likely to have changed first).
    pub max_unchanged: usize,
    /// Unverified and undecided clusters listed.
    pub max_unverified: usize,
    /// Changed clusters listed.
    pub max_changed: usize,
    /// Characters of the configuration text shown.
    pub max_config_chars: usize,
    /// Clusters tracked while reading, at most (later new ones are counted, not reported).
    pub max_clusters: usize,
}

impl Default for ReportOptions {
    fn default() -> Self {
        Self {
            max_images: 200,
            max_images_per_cluster: 5,
            max_images_per_unchanged: 1,
            max_image_bytes: 24 * 1024 * 1024,
            max_read_image_bytes: 128 * 1024 * 1024,
            max_unchanged: 50,
            max_unverified: 200,
            max_changed: 1000,
            max_config_chars: 64 * 1024,
            max_clusters: 100_000,
        }
    }
}

/// Why no report could be made.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// The log could not be read at all (missing, not MCAP).
    #[error(transparent)]
    Log(#[from] LogsError),
    /// The ground-truth file is unusable.
    #[error(transparent)]
    Truth(#[from] TruthError),
    /// The page could not be written.
    #[error("{path}: {source}")]
    Write {
        /// The output file.
        path: String,
        /// The error.
        source: std::io::Error,
    },
}

/// A cluster's decision state as the report shows it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum State {
    /// Decided: changed since the baseline.
    Changed,
    /// Decided: present in the baseline.
    Unchanged,
    /// Could not be verified (no answer, no usable baseline view).
    Unverified,
    /// Not decided yet when the log ended.
    Candidate,
}

impl State {
    fn parse(s: &str) -> Option<Self> {
        match s.to_ascii_lowercase().as_str() {
            "changed" => Some(State::Changed),
            "unchanged" => Some(State::Unchanged),
            "unverified" => Some(State::Unverified),
            "candidate" => Some(State::Candidate),
            _ => None,
        }
    }

    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            State::Changed => "changed",
            State::Unchanged => "unchanged",
            State::Unverified => "unverified",
            State::Candidate => "candidate",
        }
    }
}

/// One cluster (object hypothesis) of the run, merged from its verdicts and the last status.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Cluster {
    /// The query it answers.
    pub query: String,
    /// Cluster id (unique per query within the run).
    pub cluster_id: u64,
    /// Decision state.
    pub state: State,
    /// Change likelihood behind the state (None: not assessed).
    pub likelihood: Option<f32>,
    /// Geometric prefilter verdict (`new`, `present`, `unknown`; empty if unknown here).
    pub prefilter: String,
    /// Geometric prefilter score.
    pub prefilter_score: Option<f32>,
    /// The local scorer's likelihood.
    pub local_likelihood: Option<f32>,
    /// VLM views answered "new", views answered.
    pub vlm_votes: Option<[u32; 2]>,
    /// Who decided (`prefilter`, `local`, `vlm`; empty if unknown here).
    pub decided_by: String,
    /// Why it is unverified (from its last verdict; empty otherwise or in older logs).
    pub reason: String,
    /// Voxels.
    pub voxels: Option<u64>,
    /// Centroid, world metres.
    pub centroid_m: Option<[f64; 3]>,
    /// Verdict messages seen for it.
    pub verdicts: u32,
    /// Evidence images of its latest assessment (JPEG), as held (bounded).
    #[serde(skip)]
    pub images: Vec<Vec<u8>>,
    /// Evidence images seen in the log for its latest assessment.
    pub images_seen: u32,
    /// Ground truth: changed since the baseline (None: no label).
    pub truth: Option<bool>,
    /// Index of the message that last set `state`, for merging verdicts and status.
    #[serde(skip)]
    state_at: u64,
    /// Index of the last status snapshot that listed it (0: none).
    #[serde(skip)]
    listed_at: u64,
}

/// The `vigil.run` metadata record.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct RunHeader {
    /// Every key of the record.
    pub fields: BTreeMap<String, String>,
    /// The configuration text in force (from `vigil.config`).
    pub config: String,
    /// CRC-32 of the configuration text, hex: tells two runs' configurations apart.
    pub config_crc32: String,
}

impl RunHeader {
    /// A field, or "" when absent.
    pub fn get(&self, key: &str) -> &str {
        self.fields.get(key).map_or("", String::as_str)
    }
}

/// VLM request totals.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct VlmTotals {
    /// Exchanges recorded.
    pub exchanges: u64,
    /// With a usable answer.
    pub ok: u64,
    /// Sum of latencies, seconds.
    pub latency_s_sum: f64,
    /// Models named.
    pub models: Vec<String>,
}

/// What a run's log says, ready to render.
#[derive(Debug, Clone, Default)]
pub struct RunLog {
    /// The file read.
    pub file: String,
    /// Its integrity (a truncated file reads up to its damage; `problem` says where).
    pub check: CheckReport,
    /// The run metadata, when the log has it.
    pub header: Option<RunHeader>,
    /// Clusters by (query, id).
    pub clusters: BTreeMap<(String, u64), Cluster>,
    /// Queries of the run (from the status snapshots, else from the clusters).
    pub queries: Vec<String>,
    /// Hypotheses in total per the last status (its list is bounded).
    pub clusters_total: Option<u64>,
    /// VLM totals.
    pub vlm: VlmTotals,
    /// Messages that did not decode, per topic.
    pub undecodable: BTreeMap<String, u64>,
    /// Channels of expected topics with an unexpected schema (ignored), with the schema.
    pub wrong_schema: BTreeMap<String, String>,
    /// Evidence images not held at `max_read_image_bytes` or `max_images_per_cluster`.
    pub images_not_held: u64,
    /// Evidence images whose name (`query/cluster_id`) matched no parse.
    pub images_unnamed: u64,
    /// Hypotheses an earlier status listed that later ones did not (merged into others as
    /// the map grew) and that never got a verdict: left out.
    pub superseded: u64,
    /// Non-zero recorder drop counters of the report's channels, from the last status.
    pub recorder_drops: BTreeMap<String, u64>,
    /// Messages about clusters beyond `max_clusters`, not reported.
    pub clusters_not_tracked: u64,
    /// Verdicts taken from `<run>.late-verdicts.jsonl` beside the log (decided after an agent
    /// restart from VLM jobs left pending), and that file.
    pub late_verdicts: (u64, String),
}

impl RunLog {
    /// Whether a topic was in the readable part of the log.
    pub fn has_topic(&self, topic: &str) -> bool {
        self.check.topics.get(topic).is_some_and(|&n| n > 0)
    }

    /// Applies ground-truth labels; returns (clusters labelled, labels naming no cluster).
    pub fn apply_truth(&mut self, truth: &Truth) -> (usize, usize) {
        let mut labelled = 0;
        for (key, c) in &mut self.clusters {
            c.truth = truth.label(&key.0, key.1, c.centroid_m);
            labelled += usize::from(c.truth.is_some());
        }
        let orphans = truth.keys().filter(|k| !self.clusters.contains_key(*k)).count();
        (labelled, orphans)
    }
}

/// Reads the log, applies the truth, renders and writes the page. Returns what was read.
pub fn build(
    input: &Path,
    output: &Path,
    truth: Option<&Truth>,
    opts: &ReportOptions,
) -> Result<(RunLog, html::Rendered), ReportError> {
    let mut log = read_run(input, opts)?;
    let truth_counts = truth.map(|t| log.apply_truth(t));
    let page = html::render(&log, truth_counts, opts);
    std::fs::write(output, &page.html)
        .map_err(|source| ReportError::Write { path: output.display().to_string(), source })?;
    Ok((log, page))
}

#[cfg(test)]
mod tests;
