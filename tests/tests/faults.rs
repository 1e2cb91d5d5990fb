//! Faults an operator meets in the field, through the real processes (`vigil-sensor`,
//! `vigil-sim-detector`, `vigil-agent`), each test with its own service prefix and folders:
//!
//! - a sensor that keeps publishing between runs (under systemd it always does): frames with no
//!   run active must touch no run — the stopped baseline's and patrol's clusters and verdicts
//!   stay exactly as their runs left them;
//! - a run start refused by a full disk (a small tmpfs the test mounts; root is needed, and CI
//!   runs as root, so there this part never skips): 507, and nothing changes — the last patrol
//!   stays the last run with its clusters, verdicts and archive, no phantom run folder;
//! - an agent restarted while the detector runs: it restores and re-publishes its query set, so
//!   the next patrol detects; an agent that has no query set while the detector answers an old
//!   one says loudly, in status and in `vigil status`, that its run detects nothing.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::Duration;

use agent::client::ControlClient;
use ipc_types::{AgentStatus, ChangeState, ClusterStatus, ControlRequest, ControlResponse, RunKind};
use tests::{
    Proc, Scratch, bin, free_port, publish_frames, start_agent, status_when, unique_prefix, wait_for,
};

const QUERIES: [&str; 2] = ["small items", "electronics"];
const FRAMES: u64 = 150;
const FPS: &str = "30";

fn command(client: &ControlClient, r: ControlRequest) -> ControlResponse {
    let resp = client.command(&r, Duration::from_secs(5)).unwrap();
    assert!(matches!(resp, ControlResponse::Ok { .. }), "{r:?} -> {resp:?}");
    resp
}

fn set_queries(client: &ControlClient) {
    command(client, ControlRequest::SetQueries { texts: QUERIES.iter().map(|q| q.to_string()).collect() });
}

fn start(client: &ControlClient, kind: RunKind) {
    command(
        client,
        ControlRequest::StartRun { kind, site: "office".into(), baseline: None, unregistered: false },
    );
}

/// Publishes `FRAMES` frames of `source`; waits until the agent has taken them and, in a run,
/// until (nearly) every keyframe's detection is joined or expired.
fn publish(prefix: &str, client: &ControlClient, source: &str) -> AgentStatus {
    tests::publish_and_join(prefix, client, source, FRAMES, FPS, &[])
}

/// Stops the active run; for a baseline waits until its vocabulary is trained (CPU the next
/// steps would otherwise share), for a patrol until every cluster has its verdict.
fn stop(client: &ControlClient, patrol: bool) -> Vec<ClusterStatus> {
    let vocabularies = |s: &AgentStatus| {
        s.counter("registration_vocabularies_saved") + s.counter("registration_vocabularies_failed")
    };
    let before = client.status(Duration::from_secs(2)).unwrap();
    let baseline = before.run.as_ref().is_some_and(|r| r.kind == RunKind::Baseline && r.keyframes > 0);
    command(client, ControlRequest::StopRun);
    if !patrol {
        if baseline {
            status_when(client, Duration::from_secs(60), |s| vocabularies(s) > vocabularies(&before));
        }
        return client.clusters(None, Duration::from_secs(2)).unwrap();
    }
    let mut last = Vec::new();
    let judged = wait_for(Duration::from_secs(90), || {
        let s = client.status(Duration::from_secs(2)).ok()?;
        let idle = s.bounded.iter().any(|b| b.name == "change_queue_batches" && b.len == 0);
        let c = client.clusters(None, Duration::from_secs(2)).ok()?;
        let done = idle && !c.is_empty() && c.iter().all(|k| k.state != ChangeState::Candidate);
        last = c.clone();
        done.then_some(c)
    });
    judged.unwrap_or_else(|| panic!("clusters still without a verdict: {last:?}"))
}

/// What the operator sees of clusters: id, query, size, verdict.
fn view(c: &[ClusterStatus]) -> Vec<(u64, String, u64, ChangeState, String)> {
    let mut v: Vec<_> =
        c.iter().map(|k| (k.cluster_id, k.query.clone(), k.voxels, k.state, k.prefilter.clone())).collect();
    v.sort_by(|a, b| (a.0, &a.1).cmp(&(b.0, &b.1)));
    v
}

/// Stops the detector and the agent (SIGTERM) and checks both exit.
fn shut_down(mut detector: Proc, mut agent: Proc) {
    detector.signal(libc::SIGTERM);
    assert!(detector.wait_exit(Duration::from_secs(3)).is_some(), "the detector did not stop");
    agent.signal(libc::SIGTERM);
    assert!(agent.wait_exit(Duration::from_secs(20)).is_some(), "the agent did not stop");
}

/// A raw HTTP/1.1 request; returns the status code and the body.
fn http(port: u16, method: &str, path: &str, body: &str) -> (u16, String) {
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

/// A tmpfs of `mib` MiB mounted on `dir` (unmounted on drop); `None` where mounting is not
/// allowed (not root). CI runs as root: there it must work.
struct Tmpfs(std::path::PathBuf);

impl Tmpfs {
    fn mount(dir: &std::path::Path, mib: u32) -> Option<Self> {
        std::fs::create_dir_all(dir).unwrap();
        let ok = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={mib}m"), "tmpfs"])
            .arg(dir)
            .status()
            .is_ok_and(|s| s.success());
        if !ok {
            assert!(std::env::var_os("CI").is_none(), "CI runs as root: mounting a tmpfs must work");
            return None;
        }
        Some(Self(dir.to_owned()))
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount").arg("-l").arg(&self.0).status();
    }
}

/// Fills the file system holding `dir` until it refuses a byte more.
fn fill(dir: &std::path::Path) -> std::path::PathBuf {
    let path = dir.join("filler");
    let mut f = std::fs::File::create(&path).unwrap();
    let block = vec![0u8; 64 * 1024];
    while f.write_all(&block).is_ok() {}
    let small = [0u8; 512];
    while f.write_all(&small).is_ok() {}
    while f.write_all(&small[..1]).is_ok() {}
    let _ = f.sync_all();
    path
}

#[test]
fn frames_between_runs_and_a_refused_start_change_no_run() {
    let prefix = unique_prefix("faults-between");
    let scratch = Scratch::new("faults-between");
    let data = scratch.join("data");
    let tmpfs = Tmpfs::mount(&data, 160);
    let data_arg = data.to_string_lossy().into_owned();
    let port = free_port();
    let bind = format!("127.0.0.1:{port}");
    let (agent, client) = start_agent(&prefix, &["--data-dir", &data_arg, "--api-bind", &bind]);
    let detector = Proc::spawn("vigil-sim-detector", &["--prefix", &prefix]);
    set_queries(&client);

    start(&client, RunKind::Baseline);
    publish(&prefix, &client, "world:office:baseline");
    let baseline = stop(&client, false);
    assert!(!baseline.is_empty(), "the baseline made no cluster");
    // The sensor keeps publishing: nothing of it may reach the stopped baseline.
    let s = publish(&prefix, &client, "world:office:change1");
    assert!(s.counter("frames_outside_run") >= FRAMES * 9 / 10, "{:?}", s.counters);
    let after = client.clusters(None, Duration::from_secs(2)).unwrap();
    assert_eq!(view(&after), view(&baseline), "frames outside a run changed the stopped baseline");

    start(&client, RunKind::Patrol);
    publish(&prefix, &client, "world:office:change1");
    let judged = stop(&client, true);
    let changed = judged.iter().filter(|c| c.state == ChangeState::Changed).count();
    eprintln!("patrol: {} clusters, {changed} changed", judged.len());
    let outside0 = client.status(Duration::from_secs(2)).unwrap().counter("frames_outside_run");
    let s = publish(&prefix, &client, "world:office:baseline");
    assert!(s.counter("frames_outside_run") >= outside0 + FRAMES * 9 / 10, "{:?}", s.counters);
    // Let any late work show (the change filter ticks, the join expires).
    std::thread::sleep(Duration::from_secs(2));
    let after = client.clusters(None, Duration::from_secs(2)).unwrap();
    assert_eq!(view(&after), view(&judged), "frames outside a run changed the stopped patrol's verdicts");
    assert!(after.iter().all(|c| c.state != ChangeState::Candidate));

    // A start refused by a full disk changes nothing.
    let patrol = s.run.clone().expect("the last run");
    assert_eq!(patrol.kind, RunKind::Patrol);
    let Some(tmpfs) = tmpfs else {
        eprintln!("SKIP full-disk part: no tmpfs (not root)");
        return;
    };
    let filler = fill(&tmpfs.0);
    let runs_before: Vec<_> =
        std::fs::read_dir(data.join("sites/office")).unwrap().flatten().map(|e| e.file_name()).collect();
    let (code, body) = http(port, "POST", "/v1/runs", r#"{"kind":"patrol","site":"office"}"#);
    assert_eq!(code, 507, "a start on a full disk: {body}");
    let r = client.command(
        &ControlRequest::StartRun {
            kind: RunKind::Baseline,
            site: "office".into(),
            baseline: None,
            unregistered: false,
        },
        Duration::from_secs(5),
    );
    assert!(
        matches!(
            r,
            Err(agent::client::ClientError::Refused(ipc_types::ControlError::InsufficientStorage(_)))
        ),
        "{r:?}"
    );
    let s = client.status(Duration::from_secs(2)).unwrap();
    assert_eq!(s.run.as_ref(), Some(&patrol), "a refused start replaced the last run");
    let after = client.clusters(None, Duration::from_secs(2)).unwrap();
    assert_eq!(view(&after), view(&judged), "a refused start changed the last run's clusters");
    let runs_after: Vec<_> =
        std::fs::read_dir(data.join("sites/office")).unwrap().flatten().map(|e| e.file_name()).collect();
    assert_eq!(runs_after, runs_before, "a refused start left a run folder behind");
    // Room again: the next start works.
    std::fs::remove_file(filler).unwrap();
    start(&client, RunKind::Patrol);
    stop(&client, false);

    shut_down(detector, agent);
}

#[test]
fn a_restarted_agent_keeps_its_queries_and_a_deaf_run_is_loud() {
    let prefix = unique_prefix("faults-restart");
    let scratch = Scratch::new("faults-restart");
    let data = scratch.join("data").to_string_lossy().into_owned();
    let detector = Proc::spawn("vigil-sim-detector", &["--prefix", &prefix]);

    let (mut agent, client) = start_agent(&prefix, &["--data-dir", &data]);
    set_queries(&client);
    start(&client, RunKind::Baseline);
    let s = publish(&prefix, &client, "world:office:baseline");
    assert!(s.counter("run_detections_fused") > 0, "{:?}", s.counters);
    stop(&client, false);
    agent.signal(libc::SIGTERM);
    assert!(agent.wait_exit(Duration::from_secs(20)).is_some());
    drop(client);

    // Restarted on the same archive while the detector still holds query set v1.
    let (mut agent, client) = start_agent(&prefix, &["--data-dir", &data]);
    let s = client.status(Duration::from_secs(2)).unwrap();
    assert_eq!(s.queries, (1, QUERIES.iter().map(|q| q.to_string()).collect()), "queries not restored");
    start(&client, RunKind::Patrol);
    let s = publish(&prefix, &client, "world:office:change1");
    assert!(
        s.counter("run_detections_fused") > 0,
        "the restarted agent's patrol detects nothing: {:?}",
        s.counters
    );
    assert!(s.warnings.is_empty(), "{:?}", s.warnings);
    let judged = stop(&client, true);
    assert!(!judged.is_empty());
    agent.signal(libc::SIGTERM);
    assert!(agent.wait_exit(Duration::from_secs(20)).is_some());
    drop(client);

    // An agent with no saved query set (a new archive) while the detector answers v1: every
    // detection is refused, and the operator is told so.
    let fresh = scratch.join("fresh").to_string_lossy().into_owned();
    let port = free_port();
    let bind = format!("127.0.0.1:{port}");
    let (agent, client) = start_agent(&prefix, &["--data-dir", &fresh, "--api-bind", &bind]);
    assert_eq!(client.status(Duration::from_secs(2)).unwrap().queries.0, 0);
    start(&client, RunKind::Baseline);
    publish_frames(&prefix, "world:office:baseline", FRAMES, FPS, &[], Duration::from_secs(60));
    let s = status_when(&client, Duration::from_secs(10), |s| !s.warnings.is_empty());
    assert!(
        s.warnings.iter().any(|w| w.contains("every detection refused") && w.contains("v1")),
        "no warning of a run that detects nothing: {:?} {:?}",
        s.warnings,
        s.counters
    );
    let out = std::process::Command::new(bin("vigil"))
        .args(["--url", &format!("http://{bind}"), "status"])
        .output()
        .unwrap();
    let screen = String::from_utf8_lossy(&out.stdout);
    assert!(
        screen.lines().any(|l| l.starts_with("WARNING") && l.contains("every detection refused")),
        "{screen}"
    );
    stop(&client, false);

    shut_down(detector, agent);
}

#[test]
fn a_detector_started_mid_stream_gets_the_object_table() {
    // The sensor publishes the simulation's object table once, at its start; a detector that
    // (re)starts while the sensor runs must still get it and answer the keyframes after that.
    let prefix = unique_prefix("faults-detector");
    let (agent, client) = start_agent(&prefix, &[]);
    set_queries(&client);
    start(&client, RunKind::Baseline);
    let frames = "240";
    let mut sensor = Proc::spawn(
        "vigil-sensor",
        &[
            "--prefix",
            &prefix,
            "--source",
            "world:office:baseline",
            "--frames",
            frames,
            "--fps",
            "30",
            "--wait-for-subscriber",
            "10",
        ],
    );
    let started = wait_for(Duration::from_secs(15), || {
        let s = client.status(Duration::from_secs(1)).ok()?;
        (s.frames_received >= 60).then_some(s)
    });
    let before = started.expect("the sensor publishes").counter("run_detections_fused");
    let detector = Proc::spawn("vigil-sim-detector", &["--prefix", &prefix]);
    assert!(sensor.wait_exit(Duration::from_secs(40)).is_some_and(|e| e.success()));
    let s = status_when(&client, Duration::from_secs(10), |s| s.counter("run_detections_fused") > before + 5);
    assert!(
        s.counter("run_detections_fused") > before + 5,
        "a detector started mid-stream answered {} keyframes: {:?}",
        s.counter("run_detections_fused") - before,
        s.counters
    );
    stop(&client, false);
    shut_down(detector, agent);
}
