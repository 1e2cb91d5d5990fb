//! Reading a run's log for the report: the tolerant walk over its records that keeps the
//! metadata, verdicts, last status snapshot, evidence images and VLM exchanges within the
//! bounds of [`ReportOptions`], then the late verdicts written beside the log after a restart.

use std::collections::HashMap;
use std::path::Path;

use foxglove::messages as fg;
use mcap::records::Record;
use prost::Message as _;

use super::{Cluster, ReportError, ReportOptions, RunHeader, RunLog, State};
use crate::record::logs;
use crate::record::topics;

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
