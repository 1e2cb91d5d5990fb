//! Recording and replay as separate processes: a change run of the synthetic office is
//! recorded by the agent (sensor + simulated detector + agent with queries), the log checks
//! clean, and replaying it (`vigil-sensor --source mcap:FILE`, no detector) into a fresh agent
//! yields exactly the same clusters: the recording reproduces the decision. And the recorder on
//! a disk that is full before a run's first byte leaves no empty part behind.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::time::Duration;

use agent::client::ControlClient;
use agent::record::logs;
use agent::record::topics;
use ipc_types::{ClusterStatus, ControlRequest, ControlResponse, RunKind};
use tests::{Proc, sensor_summary, start_agent, status_when, unique_prefix};

const QUERIES: [&str; 3] = ["small items", "electronics", "general clutter"];
const FRAMES: &str = "240";

fn tmp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("vigil-test-record-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn ok(client: &ControlClient, request: ControlRequest) {
    match client.command(&request, Duration::from_secs(2)).unwrap() {
        ControlResponse::Ok { .. } => {}
        other => panic!("{other:?}"),
    }
}

fn begin(client: &ControlClient) {
    ok(client, ControlRequest::SetQueries { texts: QUERIES.iter().map(|q| q.to_string()).collect() });
    ok(
        client,
        ControlRequest::StartRun {
            kind: RunKind::Baseline,
            site: "office".into(),
            baseline: None,
            unregistered: false,
        },
    );
}

/// Stops the run and the agent; returns the clusters (sorted) and the run log.
fn finish(mut agent: Proc, client: &ControlClient, dir: &Path) -> (Vec<ClusterStatus>, u64, PathBuf) {
    let s = status_when(client, Duration::from_secs(20), |s| {
        s.keyframes > 0 && s.counter("join_joined") + s.counter("join_expired") >= s.keyframes
    });
    let mut clusters = client.clusters(None, Duration::from_secs(2)).unwrap();
    clusters.sort_by(|a, b| (&a.query, a.cluster_id).cmp(&(&b.query, b.cluster_id)));
    for c in &mut clusters {
        c.run_id = 0;
    }
    ok(client, ControlRequest::StopRun);
    agent.signal(libc::SIGTERM);
    assert!(agent.wait_exit(Duration::from_secs(5)).is_some_and(|e| e.success()));
    let files: Vec<_> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().path()).collect();
    assert_eq!(files.len(), 1, "one file per run: {files:?}");
    (clusters, s.counter("detections_fused"), files[0].clone())
}

#[test]
fn a_recorded_run_replays_into_the_same_clusters() {
    // The original run.
    let dir_a = tmp_dir("a");
    let prefix_a = unique_prefix("record-a");
    let (agent, client) = start_agent(&prefix_a, &["--record-dir", dir_a.to_str().unwrap()]);
    let mut detector = Proc::spawn("vigil-sim-detector", &["--prefix", &prefix_a]);
    begin(&client);
    let mut sensor = Proc::spawn(
        "vigil-sensor",
        &[
            "--prefix",
            &prefix_a,
            "--source",
            "world:office:change1",
            "--frames",
            FRAMES,
            "--fps",
            "30",
            "--width",
            "320",
            "--height",
            "240",
            "--wait-for-subscriber",
            "10",
        ],
    );
    assert!(sensor.wait_exit(Duration::from_secs(120)).expect("sensor did not finish").success());
    assert_eq!(sensor_summary(&sensor.stdout())["frames_published"].as_u64(), Some(240));
    let (clusters_a, fused_a, log_a) = finish(agent, &client, &dir_a);
    detector.signal(libc::SIGTERM);
    let _ = detector.wait_exit(Duration::from_secs(3));
    assert!(!clusters_a.is_empty(), "the change run must produce clusters");
    assert!(fused_a > 10);

    let r = logs::check(&log_a).unwrap();
    assert!(r.ok(), "{r:?}");
    let keyframes = r.topics[topics::KEYFRAME];
    assert!(keyframes > 10);
    assert_eq!(r.topics[topics::KEYFRAME_DEPTH], keyframes);
    assert_eq!(r.topics[topics::KEYFRAME_COLOR], keyframes);
    assert_eq!(r.topics[topics::DETECTION_MASKS], r.topics[topics::DETECTIONS]);
    assert!(r.topics[topics::CLUSTERS] >= 1 && r.topics[topics::STATUS] >= 1);
    assert!(r.topics.get(topics::LOG).copied().unwrap_or(0) >= 1, "log lines are recorded");

    // The replay: no sensor world, no detector.
    let dir_b = tmp_dir("b");
    let prefix_b = unique_prefix("record-b");
    let (agent, client) = start_agent(&prefix_b, &["--record-dir", dir_b.to_str().unwrap()]);
    begin(&client);
    let source = format!("mcap:{}", log_a.display());
    let mut replay = Proc::spawn(
        "vigil-sensor",
        &["--prefix", &prefix_b, "--source", &source, "--fps", "0", "--wait-for-subscriber", "10"],
    );
    assert!(replay.wait_exit(Duration::from_secs(120)).expect("replay did not finish").success());
    assert_eq!(sensor_summary(&replay.stdout())["frames_published"].as_u64(), Some(keyframes));
    let (clusters_b, fused_b, log_b) = finish(agent, &client, &dir_b);
    assert_eq!(fused_b, fused_a, "every fused detection is fused again");
    assert_eq!(clusters_b.len(), clusters_a.len());
    for (a, b) in clusters_a.iter().zip(&clusters_b) {
        // Field by field, exactly (Debug prints floats round-trip exact); unassessed verdict
        // fields are NaN, which `==` would never call equal.
        assert_eq!(format!("{a:?}"), format!("{b:?}"), "replayed cluster differs");
    }
    // The replay's own log records the same keyframes.
    assert_eq!(logs::check(&log_b).unwrap().topics[topics::KEYFRAME], keyframes);
    let _ = std::fs::remove_dir_all(&dir_a);
    let _ = std::fs::remove_dir_all(&dir_b);
}

#[test]
fn after_sigkill_the_closed_chunks_are_readable_and_recover() {
    let dir = tmp_dir("kill");
    let prefix = unique_prefix("record-kill");
    let (mut agent, client) = start_agent(&prefix, &["--record-dir", dir.to_str().unwrap()]);
    begin(&client);
    let mut sensor = Proc::spawn(
        "vigil-sensor",
        &[
            "--prefix",
            &prefix,
            "--source",
            "world:office:change1",
            "--frames",
            "0",
            "--fps",
            "30",
            "--width",
            "160",
            "--height",
            "120",
            "--wait-for-subscriber",
            "10",
        ],
    );
    // Recording for a while (several time-bound flushes), then the agent dies hard.
    let s = status_when(&client, Duration::from_secs(30), |s| {
        s.keyframes >= 20 && s.counter("record_flushes") >= 2
    });
    assert!(s.keyframes >= 20, "{s:?}");
    std::thread::sleep(Duration::from_millis(1500));
    agent.signal(libc::SIGKILL);
    assert!(agent.wait_exit(Duration::from_secs(5)).is_some());
    sensor.signal(libc::SIGTERM);
    let _ = sensor.wait_exit(Duration::from_secs(5));

    let files: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().path()).collect();
    assert_eq!(files.len(), 1, "{files:?}");
    let r = logs::check(&files[0]).unwrap();
    assert!(!r.finished && r.problem.is_some(), "a killed agent cannot finish its file: {r:?}");
    let kept = r.topics.get(topics::KEYFRAME).copied().unwrap_or(0);
    assert!(kept >= 10, "closed chunks hold the keyframes recorded before the kill: {r:?}");
    let out = dir.join("recovered.mcap");
    let rr = logs::recover(&files[0], &out).unwrap();
    let ro = logs::check(&out).unwrap();
    assert!(ro.ok(), "{ro:?}");
    assert_eq!(ro.messages, rr.messages);
    assert_eq!(ro.topics.get(topics::KEYFRAME).copied(), Some(kept));
    // The CLI says the same: check fails on the killed file, passes on the recovered one.
    let vigil = tests::bin("vigil");
    let st = std::process::Command::new(&vigil).args(["logs", "check"]).arg(&files[0]).output().unwrap();
    assert!(!st.status.success());
    let st = std::process::Command::new(&vigil).args(["logs", "check"]).arg(&out).output().unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stdout));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_part_the_full_disk_took_nothing_of_is_removed_and_the_next_part_reads_back() {
    use agent::record::{LogLevel, LogRecord, RecordConfig, RecordItem, Recorder, RunInfo};
    use tests::tmpfs::{Tmpfs, fill};
    let dir = tmp_dir("full-from-start");
    let Some(_tmpfs) = Tmpfs::mount(&dir, 16) else {
        eprintln!("SKIP: no tmpfs (not root)");
        return;
    };
    let line = |n: u32| {
        RecordItem::Log(LogRecord {
            level: LogLevel::Info,
            target: "test".into(),
            message: format!("line {n}"),
            file: String::new(),
            line: n,
        })
    };
    let mcaps = || -> Vec<PathBuf> {
        let mut v: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
            .collect();
        v.sort();
        v
    };
    let wait = |what: &str, f: &dyn Fn() -> bool| {
        let deadline = std::time::Instant::now() + Duration::from_secs(10);
        while !f() {
            assert!(std::time::Instant::now() < deadline, "timed out waiting for {what}");
            std::thread::sleep(Duration::from_millis(10));
        }
    };
    // Full before the run's first part is written (the recorder was behind when it filled).
    let filler = fill(&dir);
    let cfg =
        RecordConfig { dir: dir.display().to_string(), flush_interval_ms: 50, ..RecordConfig::default() };
    let mut rec = Recorder::spawn(cfg).unwrap();
    rec.start_run(RunInfo {
        run: ipc_types::RunStatus {
            run_id: 3,
            name: "office-patrol-3".into(),
            site: "office".into(),
            kind: RunKind::Patrol,
            baseline: None,
            active: true,
            keyframes: 0,
        },
        version: "test".into(),
        config: "cfg".into(),
        service_prefix: "vigil/test".into(),
    });
    assert!(rec.try_record(line(1)));
    wait("the pause", &|| rec.stats().pauses >= 1);
    let st = rec.stats();
    assert_eq!(st.parts_without_file, 1, "{st:?}");
    assert_eq!(st.files_finished, 0, "a part the disk refused was counted as finished: {st:?}");
    assert!(mcaps().is_empty(), "an empty part was left for readers to refuse: {:?}", mcaps());
    // Room again: the run goes on in part 1, which holds what was queued meanwhile.
    std::fs::remove_file(&filler).unwrap();
    assert!(rec.try_record(line(2)));
    wait("the resume", &|| rec.stats().resumes >= 1);
    rec.stop_run();
    rec.shutdown();
    let files = mcaps();
    assert_eq!(files.len(), 1, "{files:?}");
    assert!(files[0].to_string_lossy().ends_with(".1.mcap"), "{files:?}");
    let r = logs::check(&files[0]).unwrap();
    assert!(r.ok(), "{r:?}");
    assert_eq!(r.topics.get(topics::LOG).copied(), Some(2), "{r:?}");
    assert_eq!(rec.stats().files_finished, 1);
}
