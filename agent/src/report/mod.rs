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
pub mod roc;
pub mod truth;

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use foxglove::messages as fg;
use mcap::records::Record;
use prost::Message as _;
use serde::Serialize;

use crate::record::logs::{self, CheckReport, LogsError};
use crate::record::topics;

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

fn finite(v: Option<f64>) -> Option<f32> {
    v.filter(|x| x.is_finite()).map(|x| x as f32)
}

fn expected_schema(topic: &str) -> Option<&'static str> {
    match topic {
        topics::VERDICTS => Some("vigil.Verdict"),
        topics::STATUS => Some("vigil.AgentStatus"),
        topics::VLM => Some("vigil.VlmExchange"),
        topics::EVIDENCE => Some("foxglove.CompressedImage"),
        _ => None,
    }
}

struct Reader<'o> {
    opts: &'o ReportOptions,
    log: RunLog,
    schemas: HashMap<u16, String>,
    /// Channel id → topic, for the topics the report reads.
    channels: HashMap<u16, &'static str>,
    held_bytes: u64,
    index: u64,
    /// Index of the last status snapshot of this run.
    last_status: Option<u64>,
}

impl Reader<'_> {
    fn bad(&mut self, topic: &str) {
        *self.log.undecodable.entry(topic.to_owned()).or_default() += 1;
    }

    /// The cluster's entry; None (counted) when a new one would pass `max_clusters`.
    fn cluster(&mut self, query: &str, id: u64) -> Option<&mut Cluster> {
        let key = (query.to_owned(), id);
        if !self.log.clusters.contains_key(&key) && self.log.clusters.len() >= self.opts.max_clusters {
            self.log.clusters_not_tracked += 1;
            return None;
        }
        Some(self.log.clusters.entry(key).or_insert_with(|| Cluster {
            query: query.to_owned(),
            cluster_id: id,
            state: State::Candidate,
            likelihood: None,
            prefilter: String::new(),
            prefilter_score: None,
            local_likelihood: None,
            vlm_votes: None,
            decided_by: String::new(),
            reason: String::new(),
            voxels: None,
            centroid_m: None,
            verdicts: 0,
            images: Vec::new(),
            images_seen: 0,
            truth: None,
            state_at: 0,
            listed_at: 0,
        }))
    }

    fn on_record(&mut self, rec: Record<'_>) {
        match rec {
            Record::Schema { header, .. } => {
                self.schemas.insert(header.id, header.name.clone());
            }
            Record::Channel(c) => {
                let Some(want) = expected_schema(&c.topic) else { return };
                let schema = self.schemas.get(&c.schema_id).cloned().unwrap_or_default();
                if schema != want {
                    self.log.wrong_schema.insert(c.topic.clone(), schema);
                    return;
                }
                let topic = [topics::VERDICTS, topics::STATUS, topics::VLM, topics::EVIDENCE]
                    .into_iter()
                    .find(|t| *t == c.topic);
                if let Some(t) = topic {
                    self.channels.insert(c.id, t);
                }
            }
            Record::Metadata(m) => {
                let h = self.log.header.get_or_insert_with(RunHeader::default);
                match m.name.as_str() {
                    "vigil.run" => h.fields = m.metadata.clone(),
                    "vigil.config" => {
                        h.config = m.metadata.get("config").cloned().unwrap_or_default();
                        h.config_crc32 = format!("{:08x}", crc32fast::hash(h.config.as_bytes()));
                    }
                    _ => {}
                }
            }
            Record::Message { header, data } => {
                self.index += 1;
                let Some(&topic) = self.channels.get(&header.channel_id) else { return };
                match topic {
                    topics::VERDICTS => self.verdict(&data),
                    topics::STATUS => self.status(&data),
                    topics::VLM => self.vlm(&data),
                    topics::EVIDENCE => self.evidence(&data),
                    _ => {}
                }
            }
            _ => {}
        }
    }

    fn verdict(&mut self, data: &[u8]) {
        let Ok(v) = serde_json::from_slice::<serde_json::Value>(data) else {
            return self.bad(topics::VERDICTS);
        };
        let (Some(id), Some(query), Some(state)) =
            (v["cluster_id"].as_u64(), v["query"].as_str(), v["state"].as_str().and_then(State::parse))
        else {
            return self.bad(topics::VERDICTS);
        };
        let at = self.index;
        let Some(c) = self.cluster(query, id) else { return };
        c.verdicts += 1;
        c.state = state;
        c.state_at = at;
        c.likelihood = finite(v["likelihood"].as_f64());
        c.prefilter_score = finite(v["prefilter_score"].as_f64());
        // Who decided and on what (logs written before these fields lack them: kept as read
        // from the status snapshots then).
        if let Some(p) = v["prefilter"].as_str().filter(|p| !p.is_empty()) {
            c.prefilter = p.to_owned();
        }
        if let Some(d) = v["decided_by"].as_str().filter(|d| !d.is_empty()) {
            c.decided_by = d.to_owned();
        }
        if let Some(l) = finite(v["local_likelihood"].as_f64()) {
            c.local_likelihood = Some(l);
        }
        if let (Some(a), Some(b)) = (v["vlm_votes"][0].as_u64(), v["vlm_votes"][1].as_u64()) {
            c.vlm_votes = Some([a as u32, b as u32]);
        }
        c.reason = v["reason"].as_str().unwrap_or_default().to_owned();
        // A decision on the same assessment (the VLM's votes) keeps its evidence; a new
        // assessment's images follow it and replace the previous ones (logs written before the
        // field: every verdict was an assessment).
        if !v["new_assessment"].as_bool().unwrap_or(true) {
            return;
        }
        let freed: u64 = c.images.iter().map(|i| i.len() as u64).sum();
        c.images.clear();
        c.images_seen = 0;
        self.held_bytes -= freed;
    }

    fn status(&mut self, data: &[u8]) {
        let Ok(v) = serde_json::from_slice::<serde_json::Value>(data) else {
            return self.bad(topics::STATUS);
        };
        let Some(list) = v["clusters"].as_array() else { return self.bad(topics::STATUS) };
        if let Some(q) = v["queries"][1].as_array() {
            let q: Vec<String> = q.iter().filter_map(|s| s.as_str().map(String::from)).collect();
            if !q.is_empty() {
                self.log.queries = q;
            }
        }
        self.log.clusters_total = v["clusters_total"].as_u64();
        if let Some(counters) = v["counters"].as_array() {
            self.log.recorder_drops = counters
                .iter()
                .filter_map(|c| Some((c["name"].as_str()?, c["count"].as_u64()?)))
                .filter(|(name, n)| *n > 0 && is_report_drop(name))
                .map(|(name, n)| (name.to_owned(), n))
                .collect();
        }
        // A snapshot of another run (the agent's current-or-last run changed) says nothing here.
        let run_id = self.log.header.as_ref().and_then(|h| h.get("run_id").parse::<u64>().ok());
        if let (Some(a), Some(b)) = (run_id, v["run"]["run_id"].as_u64())
            && a != b
        {
            return;
        }
        let at = self.index;
        self.last_status = Some(at);
        for c in list {
            let (Some(id), Some(query)) = (c["cluster_id"].as_u64(), c["query"].as_str()) else {
                self.bad(topics::STATUS);
                continue;
            };
            let state = c["state"].as_str().and_then(State::parse);
            let Some(e) = self.cluster(query, id) else { continue };
            e.listed_at = at;
            if let Some(s) = state
                && at >= e.state_at
            {
                e.state = s;
                e.state_at = at;
                e.likelihood = finite(c["likelihood"].as_f64());
                e.prefilter_score = finite(c["prefilter_score"].as_f64());
            }
            e.local_likelihood = finite(c["local_likelihood"].as_f64()).or(e.local_likelihood);
            if let Some(p) = c["prefilter"].as_str().filter(|p| !p.is_empty()) {
                e.prefilter = p.to_owned();
            }
            if let Some(d) = c["decided_by"].as_str().filter(|d| !d.is_empty()) {
                e.decided_by = d.to_owned();
            }
            if let (Some(a), Some(b)) = (c["vlm_votes"][0].as_u64(), c["vlm_votes"][1].as_u64()) {
                e.vlm_votes = Some([a as u32, b as u32]);
            }
            e.voxels = c["voxels"].as_u64().or(e.voxels);
            if let Some(p) = c["centroid_m"].as_array()
                && let [Some(x), Some(y), Some(z)] = [0, 1, 2].map(|i| p.get(i).and_then(|v| v.as_f64()))
            {
                e.centroid_m = Some([x, y, z]);
            }
        }
    }

    fn vlm(&mut self, data: &[u8]) {
        let Ok(v) = serde_json::from_slice::<serde_json::Value>(data) else { return self.bad(topics::VLM) };
        let t = &mut self.log.vlm;
        t.exchanges += 1;
        t.ok += u64::from(v["ok"].as_bool().unwrap_or(false));
        t.latency_s_sum += v["latency_s"].as_f64().filter(|x| x.is_finite() && *x >= 0.0).unwrap_or(0.0);
        if let Some(m) = v["model"].as_str()
            && !t.models.iter().any(|x| x == m)
            && t.models.len() < 8
        {
            t.models.push(m.to_owned());
        }
    }

    fn evidence(&mut self, data: &[u8]) {
        let Ok(img) = fg::CompressedImage::decode(data) else { return self.bad(topics::EVIDENCE) };
        let Some((query, id)) = img.frame_id.rsplit_once('/').and_then(|(q, id)| Some((q, id.parse().ok()?)))
        else {
            self.log.images_unnamed += 1;
            return;
        };
        let (per_cluster, budget) = (self.opts.max_images_per_cluster, self.opts.max_read_image_bytes);
        let jpeg = img.data;
        let held = self.held_bytes;
        let Some(c) = self.cluster(query, id) else { return };
        c.images_seen += 1;
        if c.images.len() >= per_cluster || held + jpeg.len() as u64 > budget || !is_jpeg(&jpeg) {
            self.log.images_not_held += 1;
            return;
        }
        c.images.push(jpeg.to_vec());
        self.held_bytes += jpeg.len() as u64;
    }
}

/// Recorder counters that mean material of this report was lost (see `record::recorder`).
fn is_report_drop(name: &str) -> bool {
    let kinds = ["evidence", "verdict", "status", "vlm"];
    let kind = kinds.iter().any(|k| {
        name.strip_prefix("record_")
            .and_then(|r| r.strip_prefix(k))
            .is_some_and(|r| r.starts_with("_dropped_") || r == "_encode_errors")
    });
    let topic = [topics::EVIDENCE, topics::VERDICTS, topics::STATUS, topics::VLM]
        .iter()
        .any(|t| name == format!("record_topic{}_dropped_budget", t.replace('/', "_")));
    kind || topic
}

/// A JPEG starts with SOI (`FF D8`); anything else would show as a broken image.
fn is_jpeg(b: &[u8]) -> bool {
    b.len() > 4 && b[0] == 0xFF && b[1] == 0xD8
}

/// Reads what the report needs from a run's log (tolerating truncation and bad messages).
pub fn read_run(path: &Path, opts: &ReportOptions) -> Result<RunLog, ReportError> {
    let mut r = Reader {
        opts,
        log: RunLog { file: path.display().to_string(), ..RunLog::default() },
        schemas: HashMap::new(),
        channels: HashMap::new(),
        held_bytes: 0,
        index: 0,
        last_status: None,
    };
    let check = logs::for_each_record(path, |rec| {
        r.on_record(rec);
        Ok(())
    })?;
    let mut log = r.log;
    log.check = check;
    if let Some(last) = r.last_status {
        let before = log.clusters.len();
        log.clusters.retain(|_, c| c.verdicts > 0 || c.listed_at == last);
        log.superseded = (before - log.clusters.len()) as u64;
    }
    apply_late_verdicts(path, &mut log);
    if log.queries.is_empty() {
        let mut q: Vec<String> = log.clusters.keys().map(|k| k.0.clone()).collect();
        q.dedup();
        log.queries = q;
    }
    Ok(log)
}

/// Applies the verdicts the agent wrote beside the log after a restart
/// (`<run>.late-verdicts.jsonl`, see `mission`): they are the final word on clusters the log
/// leaves unverified, awaiting the VLM. Read up to the agent's bound of that file.
fn apply_late_verdicts(path: &Path, log: &mut RunLog) {
    let Some(name) = log.header.as_ref().map(|h| h.get("name").to_owned()).filter(|n| !n.is_empty()) else {
        return;
    };
    let file = path.with_file_name(format!("{name}.late-verdicts.jsonl"));
    let Ok(f) = std::fs::File::open(&file) else { return };
    let text = {
        let mut s = String::new();
        let _ = std::io::Read::read_to_string(
            &mut std::io::Read::take(f, crate::verdicts::LATE_VERDICTS_MAX_BYTES),
            &mut s,
        );
        s
    };
    let mut n = 0;
    for v in text.lines().filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok()) {
        let (Some(query), Some(id), Some(state)) =
            (v["query"].as_str(), v["cluster_id"].as_u64(), v["state"].as_str().and_then(State::parse))
        else {
            continue;
        };
        let Some(c) = log.clusters.get_mut(&(query.to_owned(), id)) else { continue };
        c.state = state;
        c.likelihood = finite(v["likelihood"].as_f64());
        c.decided_by = v["decided_by"].as_str().unwrap_or_default().to_owned();
        if let (Some(a), Some(b)) = (v["vlm_votes"][0].as_u64(), v["vlm_votes"][1].as_u64()) {
            c.vlm_votes = Some([a as u32, b as u32]);
        }
        c.reason =
            if state == State::Unverified { "undecided after a restart".into() } else { String::new() };
        n += 1;
    }
    log.late_verdicts = (n, file.display().to_string());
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
