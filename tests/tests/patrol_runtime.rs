//! The example patrol runtime (`agent/examples/patrol_runtime.rs`) against real processes: it
//! sets the queries and runs a baseline and then a patrol of the office over the iceoryx2
//! `control` service, stopping each run when the sensor's frames stop, and consumes the
//! patrol's change events from the `events` stream until every cluster has a verdict.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::process::{Command, Stdio};
use std::time::Duration;

use serde_json::Value;
use tests::{Proc, example, publish_frames, start_agent, status_when, unique_prefix};

fn runtime(prefix: &str, kind: &str) -> std::process::Child {
    Command::new(example("patrol_runtime"))
        .args(["--prefix", prefix, "--site", "office", "--kind", kind, "--idle-stop-s", "2"])
        .args(["--query", "electronics", "--query", "trash"])
        .stdout(Stdio::piped())
        .spawn()
        .unwrap()
}

fn sensor(prefix: &str, run: &str) {
    publish_frames(prefix, &format!("world:office:{run}"), 300, "45", &[], Duration::from_secs(90));
}

#[test]
fn example_patrol_runtime_steers_runs_and_consumes_events() {
    let prefix = unique_prefix("runtime");
    let (mut agent, client) = start_agent(&prefix, &[]);
    let mut detector = Proc::spawn("vigil-sim-detector", &["--prefix", &prefix]);

    let mut lines = Vec::new();
    for (kind, run) in [("baseline", "baseline"), ("patrol", "change1")] {
        let rt = runtime(&prefix, kind);
        // The runtime starts the run; the vehicle drives once it is active.
        let s = status_when(&client, Duration::from_secs(10), |s| s.run.as_ref().is_some_and(|r| r.active));
        assert!(s.run.is_some_and(|r| r.active), "the runtime did not start a {kind} run");
        sensor(&prefix, run);
        let out = rt.wait_with_output().unwrap();
        let text = String::from_utf8_lossy(&out.stdout).into_owned();
        assert!(out.status.success(), "patrol_runtime --kind {kind} failed:\n{text}");
        lines = text.lines().map(|l| serde_json::from_str::<Value>(l).unwrap()).collect();
        let summary = lines.last().unwrap();
        assert_eq!(summary["event"], "summary");
        assert_eq!(summary["kind"], kind);
        assert_eq!(summary["settled"], true);
    }
    // The patrol's events: verdicts for its clusters, matching what the agent reports.
    let summary = lines.last().unwrap().clone();
    let events: Vec<&Value> = lines.iter().filter(|l| l["event"] == "change").collect();
    assert!(!events.is_empty(), "no change event: {summary}");
    assert!(events.iter().all(|e| e["run_id"] == summary["run_id"]));
    assert!(events.iter().any(|e| e["state"] == "changed" || e["state"] == "unchanged"), "{summary}");
    let s = client.status(Duration::from_secs(2)).unwrap();
    let run = s.run.clone().unwrap();
    assert_eq!(run.name, summary["run"].as_str().unwrap());
    assert!(!run.active, "the runtime stopped its run");
    assert_eq!(s.queries.1, ["electronics", "trash"]);
    assert!(s.counter("change_events_published") >= events.len() as u64);

    detector.signal(libc::SIGTERM);
    assert!(detector.wait_exit(Duration::from_secs(3)).is_some());
    agent.signal(libc::SIGTERM);
    assert!(agent.wait_exit(Duration::from_secs(3)).is_some());
}
