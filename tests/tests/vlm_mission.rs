//! A VLM behind the real processes (`vigil-sensor`, `vigil-sim-detector`, `vigil-agent`): the
//! loopback servers of `tests::vlm_server` speak the exact OpenAI and Ollama wire formats and
//! answer as a model would from the composed image they receive (is the inside of the blue box
//! on the right different from the same place on the left?). No model runs here, so this is
//! how the agent's VLM path is tried end to end.
//!
//! What a user cares about is checked, not that requests happened: every cluster of the
//! patrol ends decided or `unverified` with its reason; the clusters the VLM decided carry
//! exactly the votes the server gave for their evidence images (matched byte for byte through
//! the run log); the patrol runtime's change events, the run log's `vigil.Verdict`s and the
//! report agree with the agent's list; the exchanges are in the log. Then the faults: a server
//! that is not there when the patrol starts, answers 503/429 storms, a 500, garbage, answers
//! past the timeout, hangs a connection, is killed mid-queue and comes back — nothing is lost.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::time::Duration;

use agent::client::ControlClient;
use agent::report::{ReportOptions, State, read_run};
use iceoryx2::prelude::*;
use ipc_types::services::{self, Ipc};
use ipc_types::{
    AgentStatus, ChangeEvent, ChangeState, ClusterStatus, ControlRequest, RunKind, ServiceNames,
};
use tests::vlm_server::{Protocol, Recorded, Reply, Server, refused_port};
use tests::{Proc, Scratch, command, publish_and_join, start_agent, status_when, unique_prefix, wait_for};

const QUERIES: [&str; 2] = ["small items", "electronics"];
const FRAMES: u64 = 150;
const FPS: &str = "30";
const MODEL: &str = "vigil-test-vlm";
/// `vlm.timeout_s` of the test agents.
const TIMEOUT: Duration = Duration::from_secs(3);

fn start(client: &ControlClient, kind: RunKind) {
    tests::start_run(client, kind, "office");
}

/// The agent's configuration: the VLM at `port`, with timeouts and back-offs short enough for
/// a test (the defaults are for a real model: 120 s per request).
fn config(dir: &Path, provider: &str, port: u16) -> PathBuf {
    let path = dir.join("agent.toml");
    std::fs::write(
        &path,
        format!(
            "[vlm]\nprovider = \"{provider}\"\nurl = \"http://127.0.0.1:{port}\"\nmodel = \"{MODEL}\"\n\
             timeout_s = {}\nconnect_timeout_s = 1.0\nretries = 1\nbackoff_initial_s = 0.2\nbackoff_max_s = 1.0\n",
            TIMEOUT.as_secs_f64()
        ),
    )
    .unwrap();
    path
}

/// The patrol runtime's view: change events received on the `events` stream.
struct Events {
    _node: Node<Ipc>,
    sub: iceoryx2::port::subscriber::Subscriber<Ipc, ChangeEvent, ()>,
    /// Latest state per (run, query, cluster).
    latest: BTreeMap<(u64, String, u64), ChangeState>,
}

impl Events {
    fn subscribe(prefix: &str) -> Self {
        let node =
            NodeBuilder::new().signal_handling_mode(SignalHandlingMode::Disabled).create::<Ipc>().unwrap();
        let names = ServiceNames::new(prefix).unwrap();
        let sub = services::events_service(&node, &names).unwrap().subscriber_builder().create().unwrap();
        Self { _node: node, sub, latest: BTreeMap::new() }
    }

    fn drain(&mut self) {
        while let Some(s) = self.sub.receive().unwrap() {
            let e = *s.payload();
            let (Some(q), Some(state)) = (e.query_text(), e.change_state()) else { continue };
            self.latest.insert((e.run_id, q.to_owned(), e.cluster_id), state);
        }
    }
}

/// Waits (draining events) until every cluster of the stopped patrol has left `Candidate`,
/// the change filter is idle, the VLM queue is empty and no cluster awaits the VLM.
fn settle(client: &ControlClient, events: &mut Events, secs: u64) -> (Vec<ClusterStatus>, AgentStatus) {
    let mut last = Vec::new();
    let got = wait_for(Duration::from_secs(secs), || {
        events.drain();
        let s = client.status(Duration::from_secs(2)).ok()?;
        let empty = |name: &str| s.bounded.iter().any(|b| b.name == name && b.len == 0);
        let c = client.clusters(None, Duration::from_secs(2)).ok()?;
        let done = empty("change_queue_batches")
            && empty("vlm_queue")
            && s.counter("vlm_in_flight") == 0
            && !c.is_empty()
            && c.iter()
                .all(|k| k.state != ChangeState::Candidate && k.reason != agent::verdicts::AWAITING_VLM);
        last = c.clone();
        done.then_some((c, s))
    });
    std::thread::sleep(Duration::from_millis(300));
    events.drain();
    got.unwrap_or_else(|| {
        let open: Vec<_> =
            last.iter().filter(|k| k.state == ChangeState::Candidate || !k.reason.is_empty()).collect();
        panic!("the patrol did not settle in {secs} s: {open:?}")
    })
}

/// Baseline of the office, then the patrol `change1` started; returns when the patrol's frames
/// are in (its clusters are assessed and their VLM jobs queued as it goes).
fn baseline_then_patrol(prefix: &str, client: &ControlClient) {
    command(client, ControlRequest::SetQueries { texts: QUERIES.iter().map(|q| q.to_string()).collect() });
    start(client, RunKind::Baseline);
    publish_and_join(prefix, client, "world:office:baseline", FRAMES, FPS, &[]);
    tests::stop_run(client, false);
    start(client, RunKind::Patrol);
    publish_and_join(prefix, client, "world:office:change1", FRAMES, FPS, &[]);
}

/// The patrol's run log in `dir`.
fn patrol_log(dir: &Path) -> PathBuf {
    let mut logs: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.file_name().is_some_and(|n| n.to_string_lossy().contains("-patrol-")))
        .collect();
    assert_eq!(logs.len(), 1, "one patrol log: {logs:?}");
    logs.pop().unwrap()
}

/// What every settled patrol must show, whatever the server did: each cluster decided or
/// `unverified` with a reason; events, the run log's verdicts and the report agreeing with
/// the agent's list. Returns the clusters decided by the VLM.
fn check_settled(clusters: &[ClusterStatus], events: &Events, log: &Path) -> Vec<ClusterStatus> {
    for c in clusters {
        match c.state {
            ChangeState::Changed | ChangeState::Unchanged => {
                assert!(c.reason.is_empty(), "a decided cluster with a reason: {c:?}");
                assert!(["prefilter", "local", "vlm"].contains(&c.decided_by.as_str()), "{c:?}");
            }
            ChangeState::Unverified => assert!(!c.reason.is_empty(), "unverified without a reason: {c:?}"),
            ChangeState::Candidate => panic!("undecided: {c:?}"),
        }
    }
    // The patrol runtime got the final state of every cluster whose verdict it was sent.
    let run = clusters[0].run_id;
    for c in clusters.iter().filter(|c| c.state != ChangeState::Unverified) {
        let ev = events.latest.get(&(run, c.query.clone(), c.cluster_id));
        assert_eq!(ev, Some(&c.state), "the event stream disagrees on {}/{}", c.query, c.cluster_id);
    }
    // The run log: its verdicts and the report say what the agent says.
    // The log is finished once the last verdict is in (the recorder's thread closes it).
    let opts = ReportOptions { max_images_per_cluster: 64, max_images: 100_000, ..ReportOptions::default() };
    let read = wait_for(Duration::from_secs(15), || read_run(log, &opts).ok().filter(|r| r.check.finished));
    let read = read.unwrap_or_else(|| panic!("the patrol's log {} was not finished", log.display()));
    for c in clusters.iter().filter(|c| c.state != ChangeState::Unverified || !c.decided_by.is_empty()) {
        let Some(r) = read.clusters.get(&(c.query.clone(), c.cluster_id)) else {
            panic!("{}/{} is not in the run log", c.query, c.cluster_id)
        };
        let want = match c.state {
            ChangeState::Changed => State::Changed,
            ChangeState::Unchanged => State::Unchanged,
            ChangeState::Unverified => State::Unverified,
            ChangeState::Candidate => State::Candidate,
        };
        assert_eq!(r.state, want, "the run log disagrees on {}/{}", c.query, c.cluster_id);
        assert_eq!(r.decided_by, c.decided_by, "{}/{}", c.query, c.cluster_id);
        if c.decided_by == "vlm" {
            assert_eq!(r.vlm_votes, Some(c.vlm_votes), "{}/{}", c.query, c.cluster_id);
        }
    }
    clusters.iter().filter(|c| c.decided_by == "vlm").cloned().collect()
}

/// What the agent can have read from a request: the answer's boolean when the server
/// answered 200 within the agent's timeout.
fn delivered(r: &Recorded) -> Option<bool> {
    (r.status == 200 && r.delayed < TIMEOUT).then_some(r.answer).flatten()
}

/// Each VLM-decided cluster's votes are the server's answers to its evidence images (the
/// run log's `/vigil/evidence` of its latest assessment, matched byte for byte with what the
/// server received; a view asked again after a failure counts with its last request).
/// Returns how many views were matched.
fn votes_match_the_server(vlm: &[ClusterStatus], log: &Path, requests: &[Recorded]) -> usize {
    let mut by_image: HashMap<Vec<u8>, Vec<Option<bool>>> = HashMap::new();
    for r in requests {
        if let Some(img) = r.try_images().and_then(|mut v| v.pop()) {
            by_image.entry(img).or_default().push(delivered(r));
        }
    }
    let opts = ReportOptions { max_images_per_cluster: 64, max_images: 100_000, ..ReportOptions::default() };
    let read = read_run(log, &opts).unwrap();
    let mut matched = 0;
    for c in vlm {
        let r = &read.clusters[&(c.query.clone(), c.cluster_id)];
        assert!(!r.images.is_empty(), "{}/{}: no evidence in the log", c.query, c.cluster_id);
        let (mut yes, mut answered) = (0, 0);
        for img in &r.images {
            // The last answer the server gave for this image (a view is asked once unless the
            // answer was lost to a fault and the view was asked again).
            let Some(a) = by_image.get(img).and_then(|v| v.last().copied()) else { continue };
            matched += 1;
            if let Some(b) = a {
                answered += 1;
                yes += u32::from(b);
            }
        }
        assert_eq!(
            c.vlm_votes,
            [yes, answered],
            "{}/{}: the agent's votes are not the server's answers to its evidence",
            c.query,
            c.cluster_id
        );
    }
    matched
}

/// Every request was well-formed for its protocol and named the configured model.
fn requests_well_formed(requests: &[Recorded], protocol: Protocol) {
    let path = match protocol {
        Protocol::OpenAi => "/v1/chat/completions",
        Protocol::Ollama => "/api/chat",
    };
    for r in requests {
        assert_eq!((r.method.as_str(), r.path.as_str()), ("POST", path));
        assert_eq!(r.body["model"], MODEL);
        assert_ne!(r.status, 400, "the server refused a request's shape: {}", r.body);
        assert_eq!(r.try_images().map(|v| v.len()), Some(1), "one composed view per request");
    }
}

fn shut_down(mut detector: Proc, mut agent: Proc) {
    detector.signal(libc::SIGTERM);
    assert!(detector.wait_exit(Duration::from_secs(3)).is_some(), "the detector did not stop");
    agent.signal(libc::SIGTERM);
    assert!(agent.wait_exit(Duration::from_secs(20)).is_some(), "the agent did not stop");
}

#[test]
fn an_openai_server_decides_the_uncertain_clusters() {
    let prefix = unique_prefix("vlm-openai");
    let scratch = Scratch::new("vlm-openai");
    let server = Server::start(Protocol::OpenAi, Vec::new(), Reply::Compare);
    let cfg = config(&scratch.0, "openai", server.addr.port());
    let logs = scratch.join("logs");
    let detector = Proc::spawn("vigil-sim-detector", &["--prefix", &prefix]);
    let (agent, client) =
        start_agent(&prefix, &["--config", cfg.to_str().unwrap(), "--record-dir", logs.to_str().unwrap()]);
    let mut events = Events::subscribe(&prefix);
    baseline_then_patrol(&prefix, &client);
    command(&client, ControlRequest::StopRun);
    let (clusters, status) = settle(&client, &mut events, 120);

    let requests = server.requests();
    requests_well_formed(&requests, Protocol::OpenAi);
    let log = patrol_log(&logs);
    let vlm = check_settled(&clusters, &events, &log);
    assert!(vlm.len() >= 3, "the VLM decided {} clusters: {clusters:?}", vlm.len());
    // A healthy server: every view asked once, nothing refused, evicted or unanswered.
    let asked: u32 = vlm.iter().map(|c| c.vlm_votes[1]).sum();
    let answered_by_server = requests.iter().filter(|r| r.answer.is_some()).count() as u32;
    assert_eq!(asked, answered_by_server, "answered views ≠ the server's answers");
    for c in
        ["vlm_failed", "vlm_refused_decided_locally", "vlm_evicted_decided_locally", "vlm_answers_orphaned"]
    {
        assert_eq!(status.counter(c), 0, "{c}: {:?}", status.counters);
    }
    let matched = votes_match_the_server(&vlm, &log, &requests);
    assert!(matched >= vlm.len(), "{matched} views matched for {} clusters", vlm.len());
    // The exchanges are in the log, one per request.
    let read = read_run(&log, &ReportOptions::default()).unwrap();
    assert_eq!(read.vlm.exchanges, requests.len() as u64, "{:?}", read.vlm);
    assert_eq!(read.vlm.models, [MODEL]);
    eprintln!(
        "vlm-openai: {} clusters, {} decided by the VLM ({} changed), {} requests",
        clusters.len(),
        vlm.len(),
        vlm.iter().filter(|c| c.state == ChangeState::Changed).count(),
        requests.len()
    );
    shut_down(detector, agent);
}

#[test]
fn an_ollama_server_that_fails_in_every_way_loses_nothing() {
    let prefix = unique_prefix("vlm-ollama");
    let scratch = Scratch::new("vlm-ollama");
    // Nothing listens on the port when the agent starts and through the patrol.
    let port = refused_port();
    let cfg = config(&scratch.0, "ollama", port);
    let logs = scratch.join("logs");
    let detector = Proc::spawn("vigil-sim-detector", &["--prefix", &prefix]);
    let (agent, client) =
        start_agent(&prefix, &["--config", cfg.to_str().unwrap(), "--record-dir", logs.to_str().unwrap()]);
    let mut events = Events::subscribe(&prefix);
    baseline_then_patrol(&prefix, &client);
    command(&client, ControlRequest::StopRun);

    // The server is away: the work waits, the operator is told which clusters wait and why.
    let s = status_when(&client, Duration::from_secs(30), |s| {
        s.counter("vlm_server_reachable") == 0 && s.bounded.iter().any(|b| b.name == "vlm_queue" && b.len > 0)
    });
    let queued = s.bounded.iter().find(|b| b.name == "vlm_queue").unwrap().len;
    assert!(queued > 0 && s.counter("vlm_server_reachable") == 0, "{:?}", s.counters);
    let waiting = client.clusters(None, Duration::from_secs(2)).unwrap();
    assert!(
        waiting
            .iter()
            .any(|c| c.state == ChangeState::Unverified && c.reason == agent::verdicts::AWAITING_VLM),
        "no cluster says it awaits the VLM: {waiting:?}"
    );

    // The server comes up misbehaving: storms of 503 and 429 (retried: the view stays pending),
    // a 500, garbage, a prose answer, an answer past the timeout, a hung connection, a dropped
    // one; then it answers properly.
    let storm = |code: u16| Reply::Status(code, "{\"error\":\"busy\"}".into());
    let mut script = Vec::new();
    script.extend((0..4).map(|_| storm(503)));
    script.extend((0..3).map(|_| storm(429)));
    script.push(Reply::Status(500, "{\"error\":\"model crashed\"}".into()));
    script.push(Reply::RawBody("<html>proxy error</html>".into()));
    script.push(Reply::Answer("I am not sure what changed here.".into()));
    script.push(Reply::Slow(Duration::from_secs(5), Box::new(Reply::Compare)));
    script.push(Reply::Hang);
    script.push(Reply::Close);
    let mut server = Server::start_on(Protocol::Ollama, port, script, Reply::Compare);
    // Killed once it is answering properly, while views are still queued; back a moment later.
    wait_for(Duration::from_secs(90), || {
        events.drain();
        (server.requests().iter().filter(|r| r.answer.is_some()).count() >= 3).then_some(())
    })
    .expect("the server was never asked again");
    let left = client.status(Duration::from_secs(2)).unwrap();
    server.stop();
    let down = status_when(&client, Duration::from_secs(20), |s| s.counter("vlm_server_reachable") == 0);
    std::thread::sleep(Duration::from_secs(1));
    server.restart();
    let (clusters, status) = settle(&client, &mut events, 180);

    let requests = server.requests();
    requests_well_formed(&requests, Protocol::Ollama);
    let log = patrol_log(&logs);
    let vlm = check_settled(&clusters, &events, &log);
    assert!(!vlm.is_empty(), "the VLM decided nothing: {clusters:?}");
    votes_match_the_server(&vlm, &log, &requests);
    // Nothing was lost: no job refused or evicted, no answer for a cluster no longer held;
    // views that ended unanswered (500, garbage, prose, timeouts) are counted and recorded.
    for c in ["vlm_refused_decided_locally", "vlm_evicted_decided_locally", "vlm_answers_orphaned"] {
        assert_eq!(status.counter(c), 0, "{c}: {:?}", status.counters);
    }
    assert!(status.counter("vlm_retries") >= 7, "the storms were not retried: {:?}", status.counters);
    assert!(status.counter("vlm_failed") + status.counter("vlm_unparseable") >= 3, "{:?}", status.counters);
    let read = read_run(&log, &ReportOptions::default()).unwrap();
    assert!(read.vlm.exchanges > read.vlm.ok, "no failed exchange recorded: {:?}", read.vlm);
    eprintln!(
        "vlm-ollama: {queued} jobs waited for the server; {} clusters, {} decided by the VLM, {} by the \
         local scorer after unanswered views; {} requests; queue {} when killed, reachable {} while down",
        clusters.len(),
        vlm.len(),
        status.counter("vlm_unanswered_decided_locally"),
        requests.len(),
        left.bounded.iter().find(|b| b.name == "vlm_queue").map_or(0, |b| b.len),
        down.counter("vlm_server_reachable"),
    );
    shut_down(detector, agent);
}

#[test]
fn a_restarted_agent_finishes_the_vlm_work_it_left() {
    let prefix = unique_prefix("vlm-restart");
    let scratch = Scratch::new("vlm-restart");
    let port = refused_port();
    let cfg = config(&scratch.0, "openai", port);
    let logs = scratch.join("logs");
    let data = scratch.join("data");
    let args = [
        "--config",
        cfg.to_str().unwrap(),
        "--record-dir",
        logs.to_str().unwrap(),
        "--data-dir",
        data.to_str().unwrap(),
    ];
    let detector = Proc::spawn("vigil-sim-detector", &["--prefix", &prefix]);
    let (mut agent, client) = start_agent(&prefix, &args);
    // The patrol runtime stays subscribed across the agent's restart.
    let mut events = Events::subscribe(&prefix);
    baseline_then_patrol(&prefix, &client);
    command(&client, ControlRequest::StopRun);
    // The server is away: the patrol's uncertain clusters wait for it.
    let waiting = wait_for(Duration::from_secs(60), || {
        events.drain();
        let s = client.status(Duration::from_secs(2)).ok()?;
        let idle = s.bounded.iter().any(|b| b.name == "change_queue_batches" && b.len == 0);
        let c = client.clusters(None, Duration::from_secs(2)).ok()?;
        let settled = idle && !c.is_empty() && c.iter().all(|k| k.state != ChangeState::Candidate);
        let w: Vec<_> = c.into_iter().filter(|k| k.reason == agent::verdicts::AWAITING_VLM).collect();
        (settled && !w.is_empty()).then_some(w)
    })
    .expect("no cluster waits for the VLM");
    let run = waiting[0].run_id;
    agent.signal(libc::SIGTERM);
    assert!(agent.wait_exit(Duration::from_secs(20)).is_some(), "the agent did not stop");
    drop(client);
    // What the log says of them until then: unverified, awaiting the VLM.
    let log = patrol_log(&logs);
    let read = read_run(&log, &ReportOptions::default()).unwrap();
    for c in &waiting {
        let r = &read.clusters[&(c.query.clone(), c.cluster_id)];
        assert_eq!((r.state, r.reason.as_str()), (State::Unverified, agent::verdicts::AWAITING_VLM));
    }

    // The server is back, the agent restarts on the same data: it asks the jobs it left and
    // decides their clusters from what the jobs kept.
    let server = Server::start_on(Protocol::OpenAi, port, Vec::new(), Reply::Compare);
    let (agent, client) = start_agent(&prefix, &args);
    let n = waiting.len() as u64;
    let s = wait_for(Duration::from_secs(60), || {
        events.drain();
        let s = client.status(Duration::from_secs(2)).ok()?;
        (s.counter("vlm_verdicts_after_restart") >= n).then_some(s)
    })
    .unwrap_or_else(|| {
        panic!("the reloaded jobs were not decided: {:?}", client.status(Duration::from_secs(2)))
    });
    assert_eq!(s.counter("vlm_verdicts_after_restart"), n, "{:?}", s.counters);
    for c in ["vlm_answers_orphaned", "vlm_late_verdicts_not_written"] {
        assert_eq!(s.counter(c), 0, "{c}: {:?}", s.counters);
    }
    std::thread::sleep(Duration::from_millis(300));
    events.drain();
    // Beside the run's log, one line per cluster; the patrol runtime got the same decisions.
    let late: Vec<PathBuf> = std::fs::read_dir(&logs)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.to_string_lossy().ends_with(".late-verdicts.jsonl"))
        .collect();
    assert_eq!(late.len(), 1, "{late:?}");
    assert!(late[0].file_name().unwrap().to_string_lossy().starts_with("office-patrol-"), "{late:?}");
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(&late[0])
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), waiting.len());
    let answers = server.requests().iter().filter(|r| r.answer.is_some()).count() as u64;
    let mut votes = 0;
    for c in &waiting {
        let line = lines
            .iter()
            .find(|l| l["query"] == c.query.as_str() && l["cluster_id"] == c.cluster_id)
            .unwrap_or_else(|| panic!("no late verdict for {}/{}", c.query, c.cluster_id));
        assert_eq!(line["run_id"], run);
        assert_eq!(line["decided_by"], "vlm", "{line}");
        votes += line["vlm_votes"][1].as_u64().unwrap();
        let state = match line["state"].as_str().unwrap() {
            "changed" => ChangeState::Changed,
            "unchanged" => ChangeState::Unchanged,
            other => panic!("late verdict {other}: {line}"),
        };
        assert_eq!(events.latest.get(&(run, c.query.clone(), c.cluster_id)), Some(&state), "{line}");
    }
    assert_eq!(votes, answers, "the late verdicts' votes are the server's answers");
    // The report reads them as the last word on those clusters.
    let read = read_run(&log, &ReportOptions::default()).unwrap();
    assert_eq!(read.late_verdicts.0, n);
    for c in &waiting {
        let r = &read.clusters[&(c.query.clone(), c.cluster_id)];
        assert!(matches!(r.state, State::Changed | State::Unchanged) && r.decided_by == "vlm", "{r:?}");
    }
    eprintln!("vlm-restart: {n} clusters decided after the restart, {answers} views answered");
    shut_down(detector, agent);
}
