//! The fixtures the field-fault tests share: the queries and frame counts, starting runs and
//! publishing frames through the real processes, raw HTTP requests, a tmpfs to fill, and reading
//! run folders, manifests and run logs back from disk. Kept apart so `faults.rs` reads as tests.

use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::Duration;

use agent::client::ControlClient;
use ipc_types::{AgentStatus, ChangeState, ClusterStatus, ControlRequest, RunKind};
use tests::{Proc, command, stop_run};

pub(crate) const QUERIES: [&str; 2] = ["small items", "electronics"];
pub(crate) const FRAMES: u64 = 150;
pub(crate) const FPS: &str = "30";

pub(crate) fn set_queries(client: &ControlClient) {
    command(client, ControlRequest::SetQueries { texts: QUERIES.iter().map(|q| q.to_string()).collect() });
}

pub(crate) fn start(client: &ControlClient, kind: RunKind) {
    tests::start_run(client, kind, "office");
}

/// Publishes `FRAMES` frames of `source`; waits until the agent has taken them and, in a run,
/// until (nearly) every keyframe's detection is joined or expired.
pub(crate) fn publish(prefix: &str, client: &ControlClient, source: &str) -> AgentStatus {
    tests::publish_and_join(prefix, client, source, FRAMES, FPS, &[])
}

/// Sets the queries and records a stopped baseline of the office (`FRAMES` frames).
pub(crate) fn record_baseline(prefix: &str, client: &ControlClient) {
    set_queries(client);
    start(client, RunKind::Baseline);
    publish(prefix, client, "world:office:baseline");
    stop_run(client, false);
}

/// What the operator sees of clusters: id, query, size, verdict.
pub(crate) fn view(c: &[ClusterStatus]) -> Vec<(u64, String, u64, ChangeState, String)> {
    let mut v: Vec<_> =
        c.iter().map(|k| (k.cluster_id, k.query.clone(), k.voxels, k.state, k.prefilter.clone())).collect();
    v.sort_by(|a, b| (a.0, &a.1).cmp(&(b.0, &b.1)));
    v
}

/// Stops the detector and the agent (SIGTERM) and checks both exit.
pub(crate) fn shut_down(mut detector: Proc, mut agent: Proc) {
    detector.signal(libc::SIGTERM);
    assert!(detector.wait_exit(Duration::from_secs(3)).is_some(), "the detector did not stop");
    agent.signal(libc::SIGTERM);
    assert!(agent.wait_exit(Duration::from_secs(20)).is_some(), "the agent did not stop");
}

/// A raw HTTP/1.1 request; returns the status code and the body.
pub(crate) fn http(port: u16, method: &str, path: &str, body: &str) -> (u16, String) {
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    write!(
        s,
        "{method} {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    )
    .unwrap();
    let mut resp = Vec::new();
    let _ = s.read_to_end(&mut resp);
    let text = String::from_utf8_lossy(&resp).into_owned();
    let code = text.split(' ').nth(1).and_then(|c| c.parse().ok()).unwrap_or(0);
    (code, text.split_once("\r\n\r\n").map_or(String::new(), |(_, b)| b.to_owned()))
}

/// Every cluster of a settled patrol is decided, or unverified with its reason.
pub(crate) fn all_decided(c: &[ClusterStatus]) {
    assert!(!c.is_empty(), "no clusters");
    for k in c {
        let ok = matches!(k.state, ChangeState::Changed | ChangeState::Unchanged)
            || (k.state == ChangeState::Unverified && !k.reason.is_empty());
        assert!(ok, "undecided, or unverified without a reason: {k:?}");
    }
}

/// The single run folder of `site` whose name contains `kind`.
pub(crate) fn run_folder(data: &std::path::Path, kind: &str) -> std::path::PathBuf {
    let mut dirs: Vec<_> = std::fs::read_dir(data.join("sites/office"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.file_name().is_some_and(|n| n.to_string_lossy().contains(kind)))
        .collect();
    assert_eq!(dirs.len(), 1, "{dirs:?}");
    dirs.pop().unwrap()
}

/// Every run folder of `office`: name → its `run.json`.
pub(crate) fn manifests(data: &std::path::Path) -> std::collections::BTreeMap<String, serde_json::Value> {
    std::fs::read_dir(data.join("sites/office"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .map(|p| {
            let m = serde_json::from_slice(&std::fs::read(p.join("run.json")).unwrap()).unwrap();
            (p.file_name().unwrap().to_string_lossy().into_owned(), m)
        })
        .collect()
}

/// The part number of a run log (`<run>-<unix s>[.<part>].mcap`; 0 without one).
pub(crate) fn part_number(p: &std::path::Path) -> u32 {
    let n = p.file_name().unwrap().to_string_lossy().into_owned();
    let stem = n.trim_end_matches(".mcap");
    stem.rsplit_once('.').map_or(0, |(_, k)| k.parse::<u32>().unwrap_or(0))
}

/// The parts of `run`'s log in `logs`, in part order.
pub(crate) fn run_logs(logs: &std::path::Path, run: &str) -> Vec<std::path::PathBuf> {
    let mut v: Vec<_> = std::fs::read_dir(logs)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            p.extension().is_some_and(|x| x == "mcap")
                && p.file_name().unwrap().to_string_lossy().starts_with(&format!("{run}-"))
        })
        .collect();
    v.sort_by_key(|p| part_number(p));
    v
}
