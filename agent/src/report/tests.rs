//! Report tests on logs written with the recorder's own encoder and file writer: what is read,
//! what the page holds, a truncated log, bad messages, missing channels, the bounds.

use std::path::{Path, PathBuf};

use ipc_types::{ChangeState, RunKind, RunStatus};
use serde_json::json;

use super::*;
use crate::codec::encode_jpeg;
use crate::images::ColorImage;
use crate::record::channels::{ChannelEncoder, Encoded, JsonSchema, SchemaKind};
use crate::record::file::{FileOptions, RunFile};
use crate::record::topics;
use crate::record::{EvidenceImage, RecordItem, RunInfo, Verdict};

struct TmpDir(PathBuf);

impl TmpDir {
    fn new(tag: &str) -> Self {
        let d = std::env::temp_dir().join(format!("vigil-report-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        Self(d)
    }
}

impl Drop for TmpDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn info() -> RunInfo {
    RunInfo {
        run: RunStatus {
            run_id: 9,
            name: "office-patrol-9".into(),
            site: "office".into(),
            kind: RunKind::Patrol,
            baseline: Some("office-baseline-1".into()),
            active: true,
            keyframes: 0,
        },
        version: "test".into(),
        config: "[record]\nenabled = true\n".into(),
        service_prefix: "vigil/test".into(),
    }
}

fn jpeg(shade: u8) -> Vec<u8> {
    let (w, h) = (32u32, 16u32);
    let rgb: Vec<u8> = (0..w * h * 3).map(|i| shade.wrapping_add((i % 7) as u8)).collect();
    encode_jpeg(&ColorImage::from_raw(w, h, rgb).unwrap(), 80).unwrap()
}

fn status(clusters: serde_json::Value) -> Encoded {
    Encoded {
        topic: topics::STATUS.into(),
        schema: SchemaKind::Json(JsonSchema::AgentStatus),
        sequence: 0,
        data: serde_json::to_vec(&json!({
            "queries": [1, ["trash", "small items"]], "run": {"run_id": 9},
            "clusters": clusters, "clusters_total": 3,
            "counters": [{"name": "record_evidence_dropped_queue", "count": 4},
                         {"name": "record_keyframe_dropped_queue", "count": 9},
                         {"name": "record_verdict_dropped_no_run", "count": 0},
                         {"name": "record_topic_vigil_evidence_dropped_budget", "count": 2}]
        }))
        .unwrap(),
        bulky: false,
    }
}

fn status_cluster(
    query: &str,
    id: u64,
    state: &str,
    lik: f64,
    by: &str,
    votes: [u32; 2],
) -> serde_json::Value {
    json!({"cluster_id": id, "query": query, "voxels": 40 + id, "centroid_m": [1.0, 2.0, 0.5],
           "state": state, "likelihood": lik, "local_likelihood": 0.4, "prefilter_score": null,
           "prefilter": "unknown", "decided_by": by, "vlm_votes": votes})
}

/// A patrol log: three clusters with verdicts and evidence, one bad verdict message, a final
/// status snapshot that refines one decision (the VLM's).
fn write_log(dir: &Path) -> PathBuf {
    let opts = FileOptions { dir: dir.to_path_buf(), chunk_bytes: 64 * 1024, zstd_level: 3 };
    let mut f = RunFile::create(&opts, &info(), 1_800_000_000, 0).unwrap();
    let mut enc = ChannelEncoder::new(80, 1);
    let mut t = 1_800_000_000_000_000_000u64;
    let mut put = |f: &mut RunFile, items: Vec<Encoded>| {
        for m in items {
            t += 1_000_000;
            f.write(&m, t, t).unwrap();
        }
    };
    let verdict = |id, query: &str, likelihood, state| {
        RecordItem::Verdict(Verdict {
            cluster_id: id,
            query: query.into(),
            likelihood,
            state,
            prefilter_score: Some(0.7),
            prefilter: "unknown".into(),
            decided_by: "vlm".into(),
            local_likelihood: Some(0.4),
            vlm_votes: [3, 5],
            reason: String::new(),
            new_assessment: true,
        })
    };
    let evidence = |id, query: &str, shade| {
        RecordItem::EvidenceImage(Box::new(EvidenceImage {
            cluster_id: id,
            query: query.into(),
            jpeg: jpeg(shade),
        }))
    };
    for (id, query, lik, state) in [
        (1, "trash", 0.9, ChangeState::Changed),
        (2, "trash", 0.1, ChangeState::Unchanged),
        (1, "small items", 0.45, ChangeState::Unverified),
    ] {
        put(&mut f, enc.encode(&verdict(id, query, lik, state), 0).unwrap());
        for v in 0..3 {
            put(&mut f, enc.encode(&evidence(id, query, 40 * v as u8 + id as u8), 0).unwrap());
        }
    }
    // Re-assessed: the old evidence of trash #1 is replaced by these two images.
    put(&mut f, enc.encode(&verdict(1, "trash", 0.8, ChangeState::Changed), 0).unwrap());
    put(&mut f, enc.encode(&evidence(1, "trash", 200), 0).unwrap());
    put(&mut f, enc.encode(&evidence(1, "trash", 210), 0).unwrap());
    // The VLM decides trash #2 on the same assessment: its evidence stays.
    let mut decision = verdict(2, "trash", 0.2, ChangeState::Unchanged);
    if let RecordItem::Verdict(v) = &mut decision {
        v.new_assessment = false;
    }
    put(&mut f, enc.encode(&decision, 0).unwrap());
    let mut bad = enc.encode(&verdict(5, "trash", 0.5, ChangeState::Changed), 0).unwrap();
    bad[0].data = b"{not json".to_vec();
    put(&mut f, bad);
    f.flush().unwrap();
    put(
        &mut f,
        vec![status(json!([
            status_cluster("trash", 1, "Changed", 0.8, "local", [0, 0]),
            status_cluster("trash", 2, "Unchanged", 0.1, "prefilter", [0, 0]),
            // The VLM decided after the verdict message: the status, written later, wins.
            status_cluster("small items", 1, "Changed", 0.6, "vlm", [3, 5]),
        ]))],
    );
    f.finish().unwrap()
}

fn truth() -> Truth {
    Truth::from_json(&json!({"trash/1": true, "trash/2": false, "small items/1": false, "trash/77": true}))
        .unwrap()
}

#[test]
fn reads_verdicts_status_and_evidence() {
    let dir = TmpDir::new("read");
    let path = write_log(&dir.0);
    let log = read_run(&path, &ReportOptions::default()).unwrap();
    assert!(log.check.ok());
    let h = log.header.as_ref().unwrap();
    assert_eq!((h.get("site"), h.get("baseline")), ("office", "office-baseline-1"));
    assert_eq!(h.config_crc32.len(), 8);
    assert_eq!(log.queries, ["trash", "small items"]);
    assert_eq!(log.clusters.len(), 3);
    let t1 = &log.clusters[&("trash".to_owned(), 1)];
    assert_eq!((t1.state, t1.verdicts, t1.images.len(), t1.images_seen), (State::Changed, 2, 2, 2));
    assert_eq!(t1.likelihood, Some(0.8));
    assert_eq!(t1.voxels, Some(41));
    let t2 = &log.clusters[&("trash".to_owned(), 2)];
    assert_eq!((t2.verdicts, t2.images.len()), (2, 3), "a VLM decision dropped the evidence it decided on");
    let s1 = &log.clusters[&("small items".to_owned(), 1)];
    assert_eq!((s1.state, s1.decided_by.as_str(), s1.vlm_votes), (State::Changed, "vlm", Some([3, 5])));
    assert_eq!(s1.prefilter_score, None, "null (NaN) in the status");
    assert_eq!(log.undecodable.get(topics::VERDICTS), Some(&1));
    assert_eq!(log.clusters_total, Some(3));
    let drops: Vec<(&str, u64)> = log.recorder_drops.iter().map(|(k, v)| (k.as_str(), *v)).collect();
    assert_eq!(
        drops,
        [("record_evidence_dropped_queue", 4), ("record_topic_vigil_evidence_dropped_budget", 2)]
    );
}

#[test]
fn page_holds_counts_images_roc_and_bounds() {
    let dir = TmpDir::new("page");
    let path = write_log(&dir.0);
    let out = dir.0.join("report.html");
    let opts = ReportOptions { max_unchanged: 0, ..ReportOptions::default() };
    let (log, page) = build(&path, &out, Some(&truth()), &opts).unwrap();
    let html = std::fs::read_to_string(&out).unwrap();
    assert_eq!(html, page.html);
    assert!(!html.contains("src=\"http") && !html.contains("href="), "nothing is fetched");
    assert!(html.contains("office-baseline-1") && html.contains("crc32"));
    // Changed: trash #1 (2 images) and small items #1 (3); unchanged listed: none (bound 0).
    assert_eq!(page.images_embedded, 5);
    assert_eq!(html.matches("data:image/jpeg;base64,").count(), 5);
    assert_eq!(page.listed, [(2, 0), (0, 0), (0, 1)]);
    assert!(html.contains("1 more unchanged clusters are not listed"), "the omission is said");
    assert_eq!(
        page.counts,
        vec![("trash".to_owned(), [1, 1, 0, 0]), ("small items".to_owned(), [1, 0, 0, 0])]
    );
    let roc = page.roc.as_ref().unwrap();
    assert_eq!((roc.positives, roc.negatives), (1, 2));
    assert_eq!(page.truth, Some((3, 1)), "trash/77 names no cluster");
    assert!(html.contains("<svg") && html.contains("polyline"));
    assert!(html.contains("did not decode"), "the bad verdict is reported");
    // Changed cards come before the unchanged section.
    let changed_at = html.find("<h2>Changed").unwrap();
    assert!(changed_at < html.find("<h2>Unchanged").unwrap());
    assert!(html.find("id=\"c-trash-1\"").unwrap() > changed_at);
    assert_eq!(log.clusters.values().filter(|c| c.truth.is_some()).count(), 3);

    // The cluster bound: two tracked, the rest counted and said.
    let opts = ReportOptions { max_clusters: 2, ..ReportOptions::default() };
    let (log, page) = build(&path, &out, None, &opts).unwrap();
    assert_eq!(log.clusters.len(), 2);
    assert!(log.clusters_not_tracked > 0);
    assert!(page.html.contains("messages about further ones were not read"));

    // Image caps: two images in all, stated on the page.
    let opts = ReportOptions { max_images: 2, ..ReportOptions::default() };
    let (_, page) = build(&path, &out, None, &opts).unwrap();
    assert_eq!(page.images_embedded, 2);
    assert!(page.html.contains("images were left out"));
    assert!(page.html.contains("No ground truth given"));
    assert!(page.roc.is_none());
}

#[test]
fn a_truncated_log_reports_what_it_holds() {
    let dir = TmpDir::new("trunc");
    let path = write_log(&dir.0);
    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.0.join("cut.mcap");
    // Keep the first chunk (the verdicts and images before the flush) and part of the rest.
    std::fs::write(&cut, &bytes[..bytes.len() * 3 / 4]).unwrap();
    let out = dir.0.join("cut.html");
    let (log, page) = build(&cut, &out, None, &ReportOptions::default()).unwrap();
    assert!(!log.check.ok());
    assert!(!log.clusters.is_empty(), "the verdicts before the damage are read");
    assert!(page.html.contains("not a finished file"));
    assert!(page.images_embedded > 0);
}

#[test]
fn missing_channels_and_bad_files_are_clear() {
    let dir = TmpDir::new("bad");
    let opts = FileOptions { dir: dir.0.clone(), chunk_bytes: 64 * 1024, zstd_level: 3 };
    let f = RunFile::create(&opts, &info(), 1_800_000_001, 0).unwrap();
    let empty = f.finish().unwrap();
    let (log, page) =
        build(&empty, &dir.0.join("e.html"), Some(&truth()), &ReportOptions::default()).unwrap();
    assert!(log.clusters.is_empty());
    assert!(page.html.contains("/vigil/verdicts</code> is missing"));
    assert!(page.html.contains("an ROC needs"));
    let junk = dir.0.join("junk.mcap");
    std::fs::write(&junk, b"definitely not an mcap file").unwrap();
    let e = build(&junk, &dir.0.join("j.html"), None, &ReportOptions::default()).unwrap_err();
    assert!(e.to_string().contains("not an MCAP file"), "{e}");
    let e = build(&dir.0.join("absent.mcap"), &dir.0.join("a.html"), None, &ReportOptions::default())
        .unwrap_err();
    assert!(matches!(e, ReportError::Log(_)), "{e}");
}

#[test]
fn verdict_records_say_who_decided_without_a_status() {
    // A log cut before any status snapshot (agent killed): the verdict records alone must
    // say who decided and on what — the page showed "decided by –" before they carried it.
    let dir = TmpDir::new("who");
    let opts = FileOptions { dir: dir.0.clone(), chunk_bytes: 64 * 1024, zstd_level: 3 };
    let mut f = RunFile::create(&opts, &info(), 1_800_000_000, 0).unwrap();
    let mut enc = ChannelEncoder::new(80, 1);
    let v = RecordItem::Verdict(Verdict {
        cluster_id: 3,
        query: "trash".into(),
        likelihood: 0.8,
        state: ChangeState::Changed,
        prefilter_score: Some(0.55),
        prefilter: "unknown".into(),
        decided_by: "vlm".into(),
        local_likelihood: Some(0.35),
        vlm_votes: [4, 5],
        reason: String::new(),
        new_assessment: true,
    });
    let t = 1_800_000_000_000_000_000u64;
    for m in enc.encode(&v, 0).unwrap() {
        f.write(&m, t, t).unwrap();
    }
    let path = f.finish().unwrap();
    let log = read_run(&path, &ReportOptions::default()).unwrap();
    let c = &log.clusters[&("trash".to_owned(), 3)];
    assert_eq!(c.state, State::Changed);
    assert_eq!((c.decided_by.as_str(), c.prefilter.as_str()), ("vlm", "unknown"));
    assert_eq!((c.local_likelihood, c.vlm_votes), (Some(0.35), Some([4, 5])));
}
