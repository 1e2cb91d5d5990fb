//! The operator CLI against a real agent's HTTP API: status, run control with its refusals,
//! queries, a dead agent; and the README's demo command on a small image. The whole mission
//! through the CLI (token, clusters, evidence, log pull with a cut) is in `mission.rs`.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::process::Command;
use std::time::Duration;

use tests::{bin, free_port, start_agent, unique_prefix};

fn vigil(url: &str, args: &[&str]) -> (bool, String, String) {
    let out = Command::new(bin("vigil")).arg("--url").arg(url).args(args).output().unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

#[test]
fn status_runs_and_queries() {
    let prefix = unique_prefix("cli");
    let bind = format!("127.0.0.1:{}", free_port());
    let url = format!("http://{bind}");
    let (mut agent, client) = start_agent(&prefix, &["--api-bind", &bind]);

    let (ok, out, err) = vigil(&url, &["status", "--json"]);
    assert!(ok, "{err}");
    let s: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(s["service_prefix"], prefix.as_str());

    let (ok, _, err) = vigil(&url, &["run", "start", "--patrol", "--site", "lab"]);
    assert!(!ok, "a patrol without a baseline must be refused");
    assert!(err.contains("no baseline") && err.contains("409"), "{err}");
    let (ok, _, err) = vigil(&url, &["run", "start", "--site", "lab"]);
    assert!(!ok && err.contains("--baseline"), "a kind is required: {err}");
    assert!(vigil(&url, &["run", "start", "--baseline", "--site", "lab"]).0);
    assert!(!vigil(&url, &["run", "start", "--baseline", "--site", "lab"]).0, "one run at a time");
    assert!(vigil(&url, &["run", "stop"]).0);
    let (ok, out, _) = vigil(&url, &["run", "start", "--patrol", "--site", "lab"]);
    assert!(ok);
    assert!(out.contains("lab-patrol-"), "{out}");

    assert!(vigil(&url, &["queries", "small items", "trash"]).0);
    let (ok, _, err) = vigil(&url, &["queries", "trash", "trash"]);
    assert!(!ok && err.contains("400"), "duplicates are refused: {err}");
    let s = client.status(Duration::from_secs(1)).unwrap();
    assert_eq!(s.queries, (1, vec!["small items".to_owned(), "trash".to_owned()]));
    assert!(s.run.unwrap().active);

    agent.signal(libc::SIGTERM);
    assert!(agent.wait_exit(Duration::from_secs(3)).is_some());
    let (ok, _, err) = vigil(&url, &["status", "--timeout", "0.5"]);
    assert!(!ok);
    assert!(err.contains("cannot reach the agent"), "{err}");
}

/// Terminal control sequences in a query are refused (400, before the mission sees them), and
/// the CLI's error shows them escaped instead of writing them to the operator's terminal; a
/// site named `.` is refused with 400 and leaves no run behind.
#[test]
fn control_characters_are_refused_and_never_printed() {
    let prefix = unique_prefix("cli-escape");
    let bind = format!("127.0.0.1:{}", free_port());
    let url = format!("http://{bind}");
    let (_agent, client) = start_agent(&prefix, &["--api-bind", &bind]);

    let hostile = "\u{1b}]0;PWNED\u{7}\u{1b}[2J";
    let (ok, out, err) = vigil(&url, &["queries", "trash", hostile]);
    assert!(!ok, "a query with control characters was accepted: {out:?}");
    assert!(err.contains("400") && err.contains("\\u{1b}"), "{err:?}");
    assert!(!format!("{out}{err}").chars().any(|c| c.is_control() && c != '\n'), "{err:?}");
    let s = client.status(Duration::from_secs(1)).unwrap();
    assert_eq!(s.queries, (0, vec![]), "nothing was set");

    let (ok, _, err) = vigil(&url, &["run", "start", "--baseline", "--site", "."]);
    assert!(!ok && err.contains("400"), "{err}");
    assert!(client.status(Duration::from_secs(1)).unwrap().run.is_none(), "no run was started");
}

#[test]
fn api_without_token_refuses_a_public_address() {
    let prefix = unique_prefix("cli-public");
    let out = Command::new(bin("vigil-agent"))
        .args(["--prefix", &prefix, "--api-bind", "0.0.0.0:0", "--data-dir", "/nonexistent-vigil-test"])
        .env_remove("VIGIL_API_TOKEN_FILE")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "the agent must not start: {err}");
    assert!(err.contains("not a loopback address") && err.contains("api.token_file"), "{err}");
}

#[test]
fn demo_runs_end_to_end() {
    // A short baseline and patrol of the office through the real processes; the change filter
    // must decide about the patrol's clusters and write its table and evidence.
    let dir = std::env::temp_dir().join(format!("vigil-demo-test-{}", std::process::id()));
    let out = Command::new(bin("vigil"))
        .args(["demo", "--frames", "450", "--fps", "60", "--out"])
        .arg(&dir)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("demo ok"), "{stdout}");
    assert!(stdout.contains("clusters of the patrol"), "{stdout}");
    let table: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("clusters.json")).unwrap()).unwrap();
    let rows = table.as_array().unwrap();
    assert!(!rows.is_empty());
    assert!(rows.iter().all(|r| r["state"] != "candidate"), "every cluster has a verdict: {table}");
    let evidence = std::fs::read_dir(dir.join("data/sites/office"))
        .unwrap()
        .flatten()
        .filter_map(|run| std::fs::read_dir(run.path().join("evidence")).ok())
        .flatten()
        .count();
    assert!(evidence > 0, "no evidence image written");
    let _ = std::fs::remove_dir_all(&dir);
}
