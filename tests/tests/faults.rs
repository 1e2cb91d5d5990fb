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
//!   one says loudly, in status and in `vigil status`, that its run detects nothing;
//! - frozen peers (SIGSTOP of the detector, then of the sensor) and a sensor clock that steps
//!   back; an agent clock that stepped back below the runs on disk; a disk that fills mid-patrol
//!   (see each test's opening comment, and the README's reliability table).
#![allow(clippy::unwrap_used, clippy::expect_used)]

#[path = "faults/support.rs"]
mod support;

use std::time::Duration;

use agent::client::ControlClient;
use ipc_types::{AgentStatus, ChangeState, ControlRequest, RunKind};
use support::{
    FPS, FRAMES, QUERIES, all_decided, http, manifests, part_number, publish, record_baseline, run_folder,
    run_logs, set_queries, shut_down, start, view,
};
use tests::tmpfs::{Tmpfs, fill};
use tests::{
    Proc, Scratch, bin, free_port, publish_frames, spawn_sensor, start_agent, status_when, stop_run,
    unique_prefix, wait_for,
};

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
    let baseline = stop_run(&client, false);
    assert!(!baseline.is_empty(), "the baseline made no cluster");
    // The sensor keeps publishing: nothing of it may reach the stopped baseline.
    let s = publish(&prefix, &client, "world:office:change1");
    assert!(s.counter("frames_outside_run") >= FRAMES * 9 / 10, "{:?}", s.counters);
    let after = client.clusters(None, Duration::from_secs(2)).unwrap();
    assert_eq!(view(&after), view(&baseline), "frames outside a run changed the stopped baseline");

    start(&client, RunKind::Patrol);
    publish(&prefix, &client, "world:office:change1");
    let judged = stop_run(&client, true);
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
    stop_run(&client, false);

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
    stop_run(&client, false);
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
    let judged = stop_run(&client, true);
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
    let s = status_when(&client, Duration::from_secs(10), |s| {
        s.warnings.iter().any(|w| w.contains("every detection refused"))
    });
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
    stop_run(&client, false);

    shut_down(detector, agent);
}

#[test]
fn a_detector_killed_and_started_mid_stream_gets_the_object_table() {
    // The sensor publishes the simulation's object table once, at its start; a detector that
    // (re)starts while the sensor runs must still get it and answer the keyframes after that.
    // The first detector is SIGKILLed mid-baseline (the OOM killer): its iceoryx2 node is left
    // dead, and the next one must start and answer regardless.
    let prefix = unique_prefix("faults-detector");
    let (agent, client) = start_agent(&prefix, &[]);
    set_queries(&client);
    start(&client, RunKind::Baseline);
    let mut killed = Proc::spawn("vigil-sim-detector", &["--prefix", &prefix]);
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
    killed.signal(libc::SIGKILL);
    assert!(killed.wait_exit(Duration::from_secs(5)).is_some());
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
    stop_run(&client, false);
    shut_down(detector, agent);
}

#[test]
fn a_damaged_baseline_archive_is_used_where_it_is_intact() {
    // A disk error or a hand edit damages the baseline's archive: a line of its keyframe index
    // overwritten, a colour image truncated, a depth image gone. The patrol uses the rest,
    // counts and says what it could not read, and still decides every cluster.
    let prefix = unique_prefix("faults-archive");
    let scratch = Scratch::new("faults-archive");
    let data = scratch.join("data");
    let detector = Proc::spawn("vigil-sim-detector", &["--prefix", &prefix]);
    let (agent, client) = start_agent(&prefix, &["--data-dir", data.to_str().unwrap()]);
    record_baseline(&prefix, &client);

    let base = run_folder(&data, "-baseline-");
    let index = base.join("keyframes.jsonl");
    let mut lines: Vec<String> =
        std::fs::read_to_string(&index).unwrap().lines().map(str::to_owned).collect();
    assert!(lines.len() > 12, "{} keyframes archived", lines.len());
    lines[3] = "{\"index\": 3, \"garbage".into();
    std::fs::write(&index, lines.join("\n") + "\n").unwrap();
    let mut damaged = 0;
    for i in [5u32, 8, 11] {
        let jpg = base.join(format!("kf/{i:06}.jpg"));
        let bytes = std::fs::read(&jpg).unwrap();
        std::fs::write(&jpg, &bytes[..bytes.len() / 3]).unwrap();
        std::fs::remove_file(base.join(format!("kf/{:06}.png", i + 1))).unwrap();
        damaged += 2;
    }

    start(&client, RunKind::Patrol);
    let s = client.status(Duration::from_secs(2)).unwrap();
    assert!(
        s.warnings.iter().any(|w| w.contains("1 unreadable lines in its keyframe index")),
        "the operator is not told of the damaged index: {:?}",
        s.warnings
    );
    // On the baseline's route, so the patrol's views meet the damaged keyframes (on its
    // default, offset route they may never be the closest baseline views).
    publish(&prefix, &client, "world:office:change1:route=baseline");
    let judged = stop_run(&client, true);
    all_decided(&judged);
    let s = client.status(Duration::from_secs(2)).unwrap();
    assert!(s.counter("change_images_unreadable") > 0, "{:?}", s.counters);
    // Compared where the baseline is intact: hardly any cluster is left with nothing to
    // compare (7 of the baseline's keyframes are damaged).
    let unverified = judged.iter().filter(|c| c.state == ChangeState::Unverified).count();
    assert!(
        unverified * 10 <= judged.len(),
        "{damaged} damaged files of {} keyframes left {unverified} of {} clusters unverified: {judged:?}",
        lines.len(),
        judged.len()
    );
    eprintln!(
        "faults-archive: {} clusters, {} changed, {unverified} unverified; {} views without readable images",
        judged.len(),
        judged.iter().filter(|c| c.state == ChangeState::Changed).count(),
        s.counter("change_images_unreadable")
    );
    shut_down(detector, agent);
}

#[test]
fn an_agent_killed_mid_run_restarts_clean_and_keeps_what_it_wrote() {
    // SIGKILL (the OOM killer, a power cut of the process) in the middle of a baseline and in
    // the middle of a patrol. Each time the restarted agent serves at once; the killed run's
    // log reads up to the kill and recovers into a finished file; a patrol never compares
    // with the interrupted baseline while a complete one exists, and says so when it must.
    let prefix = unique_prefix("faults-kill");
    let scratch = Scratch::new("faults-kill");
    let data = scratch.join("data");
    let logs = scratch.join("logs");
    let args = ["--data-dir", data.to_str().unwrap(), "--record-dir", logs.to_str().unwrap()];
    let detector = Proc::spawn("vigil-sim-detector", &["--prefix", &prefix]);
    let (agent, client) = start_agent(&prefix, &args);
    record_baseline(&prefix, &client);
    let complete = client.status(Duration::from_secs(2)).unwrap().run.unwrap().name;

    // A second baseline, killed half-way.
    let kill_mid_run = |agent: Proc, client: &ControlClient, kind: RunKind, source: &str| {
        let mut agent = agent;
        // The recorder closes its open chunk every `record.flush_interval_ms` (1 s): what it
        // flushed before the kill is what the log keeps. Killed once the run has 20
        // keyframes and the recorder has flushed this run's file twice. Under load its thread
        // can still be writing the last run's backlog when the run starts: wait for it to open
        // this run's file first.
        let opened = client.status(Duration::from_secs(2)).unwrap().counter("record_files_opened");
        start(client, kind);
        let mut s = spawn_sensor(&prefix, source, 300, FPS, &[]);
        let open =
            status_when(client, Duration::from_secs(30), |s| s.counter("record_files_opened") > opened);
        assert!(open.counter("record_files_opened") > opened, "the run's log was never opened");
        let flushes = open.counter("record_flushes");
        let due = |s: &AgentStatus| {
            s.run.as_ref().is_some_and(|r| r.keyframes >= 20) && s.counter("record_flushes") >= flushes + 2
        };
        let ok = status_when(client, Duration::from_secs(30), due);
        assert!(due(&ok), "{:?} {:?}", ok.run, ok.counters);
        agent.signal(libc::SIGKILL);
        assert!(agent.wait_exit(Duration::from_secs(5)).is_some());
        s.signal(libc::SIGKILL);
        let _ = s.wait_exit(Duration::from_secs(5));
        ok.run.unwrap().name
    };
    let interrupted = kill_mid_run(agent, &client, RunKind::Baseline, "world:office:baseline");
    drop(client);
    let (agent, client) = start_agent(&prefix, &args);
    let s = client.status(Duration::from_secs(2)).unwrap();
    assert_eq!(s.queries.1, QUERIES, "queries restored after the kill");
    // The next patrol compares with the complete baseline, not the interrupted one.
    start(&client, RunKind::Patrol);
    let run = client.status(Duration::from_secs(2)).unwrap().run.unwrap();
    assert_eq!(run.baseline.as_deref(), Some(complete.as_str()), "interrupted: {interrupted}");
    publish(&prefix, &client, "world:office:change1");
    all_decided(&stop_run(&client, true));

    // A patrol killed half-way: its log reads up to the kill and recovers.
    let killed = kill_mid_run(agent, &client, RunKind::Patrol, "world:office:change1");
    drop(client);
    let log = std::fs::read_dir(&logs)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.file_name().is_some_and(|n| n.to_string_lossy().starts_with(&format!("{killed}-"))))
        .unwrap_or_else(|| panic!("no log of {killed}"));
    let check = agent::record::logs::check(&log).unwrap();
    assert!(check.messages > 0 && !check.finished, "{check:?}");
    let fixed = scratch.join("recovered.mcap");
    agent::record::logs::recover(&log, &fixed).unwrap();
    let again = agent::record::logs::check(&fixed).unwrap();
    assert!(again.finished && again.messages >= check.messages * 9 / 10, "{again:?} from {check:?}");
    let (agent, client) = start_agent(&prefix, &args);
    start(&client, RunKind::Patrol);
    publish(&prefix, &client, "world:office:change1");
    all_decided(&stop_run(&client, true));
    eprintln!(
        "faults-kill: interrupted baseline {interrupted} skipped for {complete}; killed patrol's log: {} messages read, {} recovered",
        check.messages, again.messages
    );
    shut_down(detector, agent);
}

#[test]
fn frozen_peers_and_a_stepped_clock_cost_only_what_they_must() {
    // SIGSTOP of the detector (a hung GPU driver) for 3 s of a patrol, then SIGCONT: the
    // keyframes it did not answer in time expire (counted), the run goes on, and every
    // cluster is decided. Then SIGSTOP of the sensor (a hung camera driver) past the agent's
    // silence bound: the operator is told, in status, that no frame comes; SIGCONT, and the
    // warning goes. Its clock steps back an hour mid-run (NTP): no frame is refused or lost.
    let prefix = unique_prefix("faults-freeze");
    let detector = Proc::spawn("vigil-sim-detector", &["--prefix", &prefix]);
    let (agent, client) = start_agent(&prefix, &[]);
    record_baseline(&prefix, &client);
    start(&client, RunKind::Patrol);
    let before = client.status(Duration::from_secs(2)).unwrap();
    let mut s = spawn_sensor(&prefix, "world:office:change1", 300, FPS, &["--stamp-step", "100:-3600"]);
    status_when(&client, Duration::from_secs(30), |s| s.run.as_ref().is_some_and(|r| r.keyframes >= 10));
    detector.signal(libc::SIGSTOP);
    std::thread::sleep(Duration::from_secs(3));
    let frozen = client.status(Duration::from_secs(2)).unwrap();
    assert!(frozen.run.as_ref().is_some_and(|r| r.active), "the agent stalled with the detector");
    detector.signal(libc::SIGCONT);

    let silent = |s: &AgentStatus| s.warnings.iter().any(|w| w.contains("no frame from the sensor"));
    assert!(!silent(&frozen), "{:?}", frozen.warnings);
    s.signal(libc::SIGSTOP);
    let told = status_when(&client, Duration::from_secs(15), silent);
    s.signal(libc::SIGCONT);
    assert!(silent(&told), "a frozen sensor is not reported: {:?}", told.warnings);
    let taken = told.frames_received;
    let going = status_when(&client, Duration::from_secs(10), |s| s.frames_received > taken && !silent(s));
    assert!(!silent(&going), "the warning stays after the sensor is back: {:?}", going.warnings);

    assert!(s.wait_exit(Duration::from_secs(40)).is_some_and(|e| e.success()));
    let published = tests::sensor_summary(&s.stdout())["frames_published"].as_u64().unwrap();
    assert_eq!(published, 300);
    let after = status_when(&client, Duration::from_secs(20), |s| {
        s.counter("join_joined") + s.counter("join_expired") + s.counter("join_evicted")
            >= s.counter("join_keyframes")
    });
    // Neither the freeze nor the clock step cost a frame.
    assert_eq!(after.frames_accepted - before.frames_accepted, published, "{:?}", after.frames_rejected);
    assert_eq!(after.frames_lost, before.frames_lost);
    let judged = stop_run(&client, true);
    all_decided(&judged);
    assert!(after.counter("run_detections_fused") > 0, "{:?}", after.counters);
    eprintln!(
        "faults-freeze: keyframes {} joined {} expired {} evicted {}; sensor frozen: told {:?}",
        after.counter("join_keyframes"),
        after.counter("join_joined"),
        after.counter("join_expired"),
        after.counter("join_evicted"),
        told.warnings
    );
    shut_down(detector, agent);
}

#[test]
fn a_clock_stepped_back_reuses_no_run_and_outranks_no_baseline() {
    // The archive's runs were made while the wall clock was a day ahead (an RTC wrong at
    // boot; here: the runs' ids, names, times and logs moved a day ahead), then the clock was
    // corrected. A new run must not take an old run's name, folder or log, and the baseline the
    // operator clears now is the one the next patrol compares with, after a restart too.
    const DAY_MS: u64 = 86_400_000;
    let prefix = unique_prefix("faults-clock");
    let scratch = Scratch::new("faults-clock");
    let (data, logs) = (scratch.join("data"), scratch.join("logs"));
    let args = ["--data-dir", data.to_str().unwrap(), "--record-dir", logs.to_str().unwrap()];
    let publish = |frames| {
        tests::publish_frames(&prefix, "world:office:baseline", frames, FPS, &[], Duration::from_secs(60))
    };
    let taken = |client: &ControlClient, n: u64| {
        status_when(client, Duration::from_secs(10), |s| s.frames_received >= n);
    };
    let (mut agent, client) = start_agent(&prefix, &args);
    start(&client, RunKind::Baseline);
    publish(60);
    taken(&client, 60);
    stop_run(&client, false);
    start(&client, RunKind::Patrol);
    publish(30);
    taken(&client, 90);
    stop_run(&client, false);
    agent.signal(libc::SIGTERM);
    assert!(agent.wait_exit(Duration::from_secs(20)).is_some());

    // A day ahead: ids, names (folders, logs, a patrol's baseline) and times.
    let ahead = |name: &str| {
        let (stem, id) = name.rsplit_once('-').unwrap();
        format!("{stem}-{}", id.parse::<u64>().unwrap() + DAY_MS)
    };
    let mut renamed = std::collections::BTreeMap::new();
    for (name, mut m) in manifests(&data) {
        let new = ahead(&name);
        for key in ["run_id", "started_ms", "stopped_ms"] {
            m[key] = (m[key].as_u64().unwrap() + DAY_MS).into();
        }
        m["name"] = new.clone().into();
        if let Some(b) = m["baseline"].as_str() {
            m["baseline"] = ahead(b).into();
        }
        let dir = data.join("sites/office").join(&new);
        std::fs::rename(data.join("sites/office").join(&name), &dir).unwrap();
        std::fs::write(dir.join("run.json"), serde_json::to_vec(&m).unwrap()).unwrap();
        for log in std::fs::read_dir(&logs).unwrap().map(|e| e.unwrap().path()) {
            let file = log.file_name().unwrap().to_string_lossy().into_owned();
            if let Some(rest) = file.strip_prefix(&format!("{name}-")) {
                std::fs::rename(&log, logs.join(format!("{new}-{rest}"))).unwrap();
            }
        }
        renamed.insert(m["kind"].as_str().unwrap().to_lowercase(), (new, m));
    }
    let (old_baseline, old_patrol) = (&renamed["baseline"].0, &renamed["patrol"]);
    // A patrol whose archive the disk budget deleted: only its log is left, ids ahead of all.
    let log_only = format!("office-patrol-{}", old_patrol.1["run_id"].as_u64().unwrap() + 5);
    std::fs::write(logs.join(format!("{log_only}-1.mcap")), b"").unwrap();

    let (mut agent, client) = start_agent(&prefix, &args);
    start(&client, RunKind::Patrol);
    let patrol = client.status(Duration::from_secs(2)).unwrap().run.unwrap();
    assert_eq!(patrol.baseline.as_ref(), Some(old_baseline));
    let above = agent::control::run_id_in(&log_only).unwrap();
    assert!(patrol.run_id > above, "{} reuses an id at or below {log_only}", patrol.name);
    publish(30);
    taken(&client, 30);
    stop_run(&client, false);
    let now = manifests(&data);
    assert_eq!(now[&old_patrol.0], old_patrol.1, "the old patrol's archive was written to");
    assert!(now.contains_key(&patrol.name), "{:?}", now.keys());
    start(&client, RunKind::Baseline);
    publish(60);
    taken(&client, 90);
    stop_run(&client, false);
    let cleared = client.status(Duration::from_secs(2)).unwrap().run.unwrap().name;
    agent.signal(libc::SIGTERM);
    assert!(agent.wait_exit(Duration::from_secs(20)).is_some());

    // After a restart the baseline cleared last is still the site's latest.
    let (agent, client) = start_agent(&prefix, &args);
    start(&client, RunKind::Patrol);
    let next = client.status(Duration::from_secs(2)).unwrap().run.unwrap();
    assert_eq!(next.baseline.as_ref(), Some(&cleared), "an older baseline (started 'later') won");
    let mut agent = agent;
    agent.signal(libc::SIGTERM);
    assert!(agent.wait_exit(Duration::from_secs(20)).is_some());
    eprintln!(
        "faults-clock: {} then {} after runs up to {log_only}; next patrol uses {cleared}",
        patrol.name, cleared
    );
}

#[test]
fn a_disk_that_fills_mid_patrol_loses_no_verdict() {
    // The disk holding the archive and the logs fills in the middle of a patrol (a small
    // tmpfs the test mounts and fills), then space comes back. The operator is told (status
    // warnings), the run goes on, and once there is room the recorder writes what it held in a
    // new part: every verdict the agent reports is in the run's log.
    let prefix = unique_prefix("faults-fill");
    let scratch = Scratch::new("faults-fill");
    let disk = scratch.join("disk");
    let Some(tmpfs) = Tmpfs::mount(&disk, 512) else {
        eprintln!("SKIP: no tmpfs (not root)");
        return;
    };
    let (data, logs) = (disk.join("data"), disk.join("logs"));
    let args = ["--data-dir", data.to_str().unwrap(), "--record-dir", logs.to_str().unwrap()];
    let detector = Proc::spawn("vigil-sim-detector", &["--prefix", &prefix]);
    let (agent, client) = start_agent(&prefix, &args);
    record_baseline(&prefix, &client);
    start(&client, RunKind::Patrol);
    let run = client.status(Duration::from_secs(2)).unwrap().run.unwrap().name;
    // 450 frames (15 s): keyframes must keep coming after the disk fills, or no archive write
    // fails and nothing is reported (300 left too few under load: a flaky test).
    let mut s = spawn_sensor(&prefix, "world:office:change1", 450, FPS, &[]);
    status_when(&client, Duration::from_secs(30), |s| s.run.as_ref().is_some_and(|r| r.keyframes >= 8));
    let filler = fill(&tmpfs.0);
    let warned = |s: &AgentStatus, what: &str| s.warnings.iter().any(|w| w.contains(what));
    let full = status_when(&client, Duration::from_secs(15), |s| {
        warned(s, "recording paused") && warned(s, "keyframes not archived")
    });
    assert!(
        warned(&full, "recording paused") && warned(&full, "keyframes not archived"),
        "a full disk is not reported: {:?}",
        full.warnings
    );
    std::thread::sleep(Duration::from_secs(1));
    std::fs::remove_file(filler).unwrap();
    let back = status_when(&client, Duration::from_secs(10), |s| s.counter("record_resumes") >= 1);
    assert!(!warned(&back, "recording paused"), "{:?} {:?}", back.warnings, back.counters);
    assert!(s.wait_exit(Duration::from_secs(40)).is_some_and(|e| e.success()));
    let after = status_when(&client, Duration::from_secs(20), |s| {
        s.counter("join_joined") + s.counter("join_expired") + s.counter("join_evicted")
            >= s.counter("join_keyframes")
    });
    assert!(after.counter("archive_write_errors") > 0, "{:?}", after.counters);
    let judged = stop_run(&client, true);
    all_decided(&judged);
    let st = client.status(Duration::from_secs(2)).unwrap();
    assert_eq!(st.counter("record_verdict_dropped_unwritable"), 0, "{:?}", st.counters);
    shut_down(detector, agent);

    // The log: the part cut by the full disk, then the part after it; later verdicts win.
    let parts = run_logs(&logs, &run);
    let numbers: Vec<u32> = parts.iter().map(|p| part_number(p)).collect();
    let last = *numbers.last().expect("no log of the patrol");
    assert!(last >= 1, "no new part after the disk had room: {parts:?}");
    // The part the disk cut stays unless the disk took not even its first bytes (the recorder
    // was behind when it filled): then it is removed, and counted, never left for a reader to
    // refuse.
    assert_eq!(
        numbers.len() as u64 + st.counter("record_parts_without_file"),
        u64::from(last) + 1,
        "a part is missing and not counted as removed: {parts:?} {:?}",
        st.counters
    );
    let mut logged = std::collections::BTreeMap::new();
    for p in &parts {
        let read = agent::report::read_run(p, &agent::report::ReportOptions::default()).unwrap();
        for (k, c) in read.clusters {
            if c.verdicts > 0 {
                logged.insert(k, c.state);
            }
        }
    }
    let mut decided = 0;
    for c in judged.iter().filter(|c| c.state != ChangeState::Unverified) {
        let want = match c.state {
            ChangeState::Changed => agent::report::State::Changed,
            _ => agent::report::State::Unchanged,
        };
        assert_eq!(logged.get(&(c.query.clone(), c.cluster_id)), Some(&want), "{}/{}", c.query, c.cluster_id);
        decided += 1;
    }
    assert!(decided > 0, "{judged:?}");
    eprintln!(
        "faults-fill: {} parts ({} removed empty), {decided} verdicts all logged; archive write errors {}, recorder pauses {} resumes {}",
        parts.len(),
        st.counter("record_parts_without_file"),
        after.counter("archive_write_errors"),
        st.counter("record_pauses"),
        st.counter("record_resumes")
    );
}
