//! A whole mission driven through the `vigil` CLI only, against real `vigil-agent`,
//! `vigil-sim-detector` and `vigil-sensor` processes, with the API on a loopback port and a
//! bearer token: baseline, patrol (change run 1 of the office), status, changed clusters,
//! evidence, then the run logs pulled through a TCP proxy that cuts the connection mid-file,
//! resumed to a verified copy, and pulled once more without a transfer. Unauthenticated and
//! traversal requests are refused.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::{Read, Write};
use std::net::{Shutdown, TcpListener, TcpStream};
use std::path::Path;
use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use serde_json::Value;
use tests::{Proc, Scratch, bin, free_port, publish_frames, start_agent, unique_prefix, wait_for};

const QUERIES: [&str; 4] = ["electronics", "general clutter", "small items", "trash"];
const FRAMES: u64 = 450;
const FPS: &str = "45";

struct Cli {
    url: String,
    token: std::path::PathBuf,
}

struct Out {
    ok: bool,
    stdout: String,
    stderr: String,
}

impl Cli {
    fn run_at(&self, url: &str, token: bool, args: &[&str]) -> Out {
        let mut c = Command::new(bin("vigil"));
        c.arg("--url").arg(url).env_remove("VIGIL_TOKEN_FILE").env_remove("VIGIL_URL");
        if token {
            c.arg("--token-file").arg(&self.token);
        }
        let out = c.args(args).output().unwrap();
        Out {
            ok: out.status.success(),
            stdout: String::from_utf8_lossy(&out.stdout).into(),
            stderr: String::from_utf8_lossy(&out.stderr).into(),
        }
    }
    fn run(&self, args: &[&str]) -> Out {
        self.run_at(&self.url, true, args)
    }
    /// Runs and parses `--json` output, panicking with the stderr on failure.
    fn json(&self, args: &[&str]) -> Value {
        let mut a = vec!["--json"];
        a.extend_from_slice(args);
        let o = self.run(&a);
        assert!(o.ok, "vigil {args:?} failed: {}", o.stderr);
        serde_json::from_str(&o.stdout).unwrap_or_else(|e| panic!("vigil {args:?}: {e}: {}", o.stdout))
    }
}

/// A raw HTTP/1.1 request; returns the status code and the body.
fn raw_get(port: u16, path: &str, token: Option<&str>) -> (u16, String) {
    raw(port, path, token, "")
}

/// A raw HTTP/1.1 GET with extra header lines (each ending in CRLF). With extra headers the
/// whole answer, headers included, is returned (the range checks read them).
fn raw(port: u16, path: &str, token: Option<&str>, extra: &str) -> (u16, String) {
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    let auth = token.map_or(String::new(), |t| format!("Authorization: Bearer {t}\r\n"));
    write!(s, "GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\n{auth}{extra}Connection: close\r\n\r\n").unwrap();
    let mut resp = Vec::new();
    let _ = s.read_to_end(&mut resp);
    let text = String::from_utf8_lossy(&resp).into_owned();
    let code = text.split(' ').nth(1).and_then(|c| c.parse().ok()).unwrap_or(0);
    if !extra.is_empty() {
        return (code, text);
    }
    let body = text.split_once("\r\n\r\n").map_or(String::new(), |(_, b)| b.to_owned());
    (code, body)
}

/// A TCP proxy in front of the API that closes the first connection after `cut_after` bytes
/// from the server (later connections pass everything). Counts bytes sent to clients.
struct CutProxy {
    port: u16,
    cut: Arc<AtomicBool>,
    to_client: Arc<AtomicU64>,
}

impl CutProxy {
    fn start(upstream: u16, cut_after: u64) -> Self {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let port = listener.local_addr().unwrap().port();
        let cut = Arc::new(AtomicBool::new(false));
        let to_client = Arc::new(AtomicU64::new(0));
        let (c, t) = (cut.clone(), to_client.clone());
        std::thread::spawn(move || {
            for client in listener.incoming().flatten() {
                let Ok(server) = TcpStream::connect(("127.0.0.1", upstream)) else { continue };
                let (mut c_in, mut s_out) = (client.try_clone().unwrap(), server.try_clone().unwrap());
                std::thread::spawn(move || {
                    let _ = std::io::copy(&mut c_in, &mut s_out);
                    let _ = s_out.shutdown(Shutdown::Write);
                });
                let (cut, total) = (c.clone(), t.clone());
                std::thread::spawn(move || {
                    let (mut s_in, mut c_out) = (server, client);
                    let cutting = !cut.load(Ordering::SeqCst);
                    let mut sent = 0u64;
                    let mut buf = vec![0u8; 16 * 1024];
                    loop {
                        let n = match s_in.read(&mut buf) {
                            Ok(0) | Err(_) => break,
                            Ok(n) => n,
                        };
                        let n = if cutting { n.min((cut_after - sent) as usize) } else { n };
                        if c_out.write_all(&buf[..n]).is_err() {
                            break;
                        }
                        sent += n as u64;
                        total.fetch_add(n as u64, Ordering::SeqCst);
                        if cutting && sent >= cut_after {
                            cut.store(true, Ordering::SeqCst);
                            break;
                        }
                    }
                    let _ = c_out.shutdown(Shutdown::Both);
                    let _ = s_in.shutdown(Shutdown::Both);
                });
            }
        });
        Self { port, cut, to_client }
    }
}

fn publish(prefix: &str, run: &str) -> u64 {
    publish_frames(prefix, &format!("world:office:{run}"), FRAMES, FPS, &[], Duration::from_secs(120))
}

/// Waits (through the CLI) until the agent took the published frames and most detections.
fn settle(cli: &Cli, frames: u64) -> Value {
    let mut last = Value::Null;
    let done = wait_for(Duration::from_secs(30), || {
        let s = cli.json(&["status"]);
        let counter = |n: &str| {
            s["counters"]
                .as_array()
                .unwrap()
                .iter()
                .find(|c| c["name"] == n)
                .map_or(0, |c| c["count"].as_u64().unwrap())
        };
        let keyframes = s["run"]["keyframes"].as_u64().unwrap_or(0);
        // A loaded machine may lose a few frames between sensor and agent (counted as lost).
        let ok = s["frames_received"].as_u64().unwrap() + s["frames_lost"].as_u64().unwrap() >= frames
            && counter("join_joined") + counter("join_expired") >= keyframes * 9 / 10;
        last = s;
        ok.then_some(())
    });
    assert!(done.is_some(), "the agent did not settle: {last}");
    last
}

fn sha256(path: &Path) -> String {
    agent::api::files::sha256_file(path).unwrap()
}

#[test]
fn whole_mission_through_the_cli() {
    let t0 = Instant::now();
    let prefix = unique_prefix("mission");
    let scratch = Scratch::new("mission");
    let token = "mission-test-token-0123456789";
    let token_file = scratch.join("token");
    std::fs::write(&token_file, format!("{token}\n")).unwrap();
    let record_dir = scratch.join("logs");
    let port = free_port();
    let bind = format!("127.0.0.1:{port}");
    let (mut agent, _) = start_agent(
        &prefix,
        &[
            "--api-bind",
            &bind,
            "--api-token-file",
            token_file.to_str().unwrap(),
            "--record-dir",
            record_dir.to_str().unwrap(),
        ],
    );
    let mut detector = Proc::spawn("vigil-sim-detector", &["--prefix", &prefix]);
    let cli = Cli { url: format!("http://{bind}"), token: token_file.clone() };

    // Without (or with a wrong) token: 401, through the CLI and on the wire.
    let o = cli.run_at(&cli.url, false, &["status"]);
    assert!(!o.ok && o.stderr.contains("401"), "{}", o.stderr);
    assert_eq!(raw_get(port, "/v1/status", None).0, 401);
    assert_eq!(raw_get(port, "/v1/logs", Some("wrong-token-0123456789")).0, 401);
    assert_eq!(raw_get(port, "/v1/status", Some(token)).0, 200);

    // Baseline.
    let mut start = vec!["run", "start", "--baseline", "--site", "office"];
    for q in QUERIES {
        start.extend(["--query", q]);
    }
    let r = cli.json(&start);
    let baseline = r["run"]["name"].as_str().unwrap().to_owned();
    let n = publish(&prefix, "baseline");
    settle(&cli, n);
    // Let the last keyframes' detections be fused before the stop (as the demo does).
    std::thread::sleep(Duration::from_millis(1000));
    assert!(cli.run(&["run", "stop"]).ok);

    // Patrol against it.
    let r = cli.json(&["run", "start", "--patrol", "--site", "office"]);
    assert_eq!(r["run"]["baseline"], baseline.as_str());
    let patrol = r["run"]["name"].as_str().unwrap().to_owned();
    let n2 = publish(&prefix, "change1");
    let s = settle(&cli, n + n2);
    assert_eq!(s["run"]["name"], patrol.as_str());
    assert!(s["bounds"].as_array().unwrap().iter().all(|b| b["fill"].as_f64().unwrap() <= 1.0));
    let screen = cli.run(&["status"]);
    assert!(screen.ok, "{}", screen.stderr);
    for part in ["run ", "rates", "link", "bounds", "keyframe_index", "disk", patrol.as_str()] {
        assert!(screen.stdout.contains(part), "status screen lacks {part:?}:\n{}", screen.stdout);
    }
    eprintln!("vigil status during the patrol:\n{}", screen.stdout);
    let watch = cli.run(&["status", "--watch", "0.3", "--count", "2"]);
    assert!(watch.ok && watch.stdout.matches("vigil-agent ").count() == 2, "{}", watch.stdout);
    std::thread::sleep(Duration::from_millis(1000));
    assert!(cli.run(&["run", "stop"]).ok);

    // Verdicts: every cluster decided, the changed ones listed.
    let all = wait_for(Duration::from_secs(60), || {
        let l = cli.json(&["clusters"]);
        let open = l["clusters"].as_array().unwrap().iter().any(|c| c["verdict"] == "candidate");
        (!open && l["total"].as_u64().unwrap() > 0).then_some(l)
    })
    .expect("the clusters of the patrol got no verdicts");
    let changed = cli.json(&["clusters", "--changed"]);
    let changed_list = changed["clusters"].as_array().unwrap();
    assert!(!changed_list.is_empty(), "no changed cluster: {all}");
    assert!(changed_list.iter().all(|c| c["verdict"] == "changed"));
    assert_eq!(changed["run"]["name"], patrol.as_str());
    let human = cli.run(&["clusters", "--changed"]);
    assert!(human.ok && human.stdout.contains(changed_list[0]["id"].as_str().unwrap()));
    eprintln!("{}", human.stdout);
    let o = cli.run(&["clusters", "--run", "no-such-run"]);
    assert!(!o.ok && o.stderr.contains("404"), "{}", o.stderr);

    // Evidence of a changed cluster that has some.
    let ev = scratch.join("ev");
    let with_evidence = changed_list
        .iter()
        .map(|c| c["id"].as_str().unwrap().to_owned())
        .find(|id| cli.run(&["evidence", id, "-o", ev.to_str().unwrap()]).ok);
    let id = with_evidence.expect("no changed cluster has evidence");
    let jpgs: Vec<_> = std::fs::read_dir(&ev).unwrap().flatten().collect();
    assert!(!jpgs.is_empty());
    for j in &jpgs {
        let b = std::fs::read(j.path()).unwrap();
        assert!(b.starts_with(&[0xFF, 0xD8]), "{} is not a JPEG", j.path().display());
    }
    eprintln!("evidence of {id}: {} images", jpgs.len());
    let o = cli.run(&["evidence", "nope-1", "-o", scratch.join("ev2").to_str().unwrap()]);
    assert!(!o.ok && o.stderr.contains("404"), "{}", o.stderr);

    // Run logs: wait until both are finished, then pull through a proxy that cuts the transfer.
    let logs = wait_for(Duration::from_secs(20), || {
        let l = cli.json(&["logs", "list"]);
        let v = l["logs"].as_array().unwrap().clone();
        (v.len() >= 2 && v.iter().all(|e| e["writing"] == false && e["finished"] == true)).then_some(v)
    })
    .expect("run logs not finished");
    let first = &logs[0];
    let first_name = first["name"].as_str().unwrap().to_owned();
    let first_bytes = first["bytes"].as_u64().unwrap();
    assert!(first_bytes > 200_000, "a run log of {first_bytes} bytes is too small to cut in the middle");
    let cut_after = first_bytes / 2;
    let proxy = CutProxy::start(port, cut_after);
    let via = format!("http://127.0.0.1:{}", proxy.port);
    let to = scratch.join("pulled");
    let to_s = to.to_str().unwrap();
    let pull_started = Instant::now();
    let o = cli.run_at(&via, true, &["logs", "pull", "--to", to_s, "--retries", "0"]);
    assert!(!o.ok, "the cut transfer must fail: {}", o.stdout);
    assert!(o.stderr.contains("connection lost") && o.stderr.contains("again to resume"), "{}", o.stderr);
    assert!(proxy.cut.load(Ordering::SeqCst));
    let part = to.join(format!("{first_name}.part"));
    let part_len = std::fs::metadata(&part).expect("the part file stays").len();
    assert!(part_len > 0 && part_len < first_bytes, "part {part_len} of {first_bytes}");
    assert!(!to.join(&first_name).exists());

    let before = proxy.to_client.load(Ordering::SeqCst);
    let pulled = {
        let mut a = vec!["--json", "logs", "pull", "--to", to_s];
        a.extend(["--retries", "0"]);
        let o = cli.run_at(&via, true, &a);
        assert!(o.ok, "resume failed: {}", o.stderr);
        serde_json::from_str::<Value>(&o.stdout).unwrap()
    };
    let moved = proxy.to_client.load(Ordering::SeqCst) - before;
    eprintln!(
        "logs pull: {} logs, {} bytes; cut at {part_len} of {first_bytes}; resumed with {moved} bytes; {:.2} s both pulls",
        logs.len(),
        logs.iter().map(|e| e["bytes"].as_u64().unwrap()).sum::<u64>(),
        pull_started.elapsed().as_secs_f64()
    );
    let entries = pulled["logs"].as_array().unwrap();
    assert_eq!(entries[0]["name"], first_name.as_str());
    assert_eq!(entries[0]["action"], "resumed");
    assert_eq!(entries[0]["transferred"].as_u64().unwrap(), first_bytes - part_len, "only the rest moved");
    let total: u64 = logs.iter().map(|e| e["bytes"].as_u64().unwrap()).sum();
    assert!(moved < total - part_len / 2 + 64 * 1024, "the resume re-sent what was there ({moved} bytes)");
    for e in &logs {
        let name = e["name"].as_str().unwrap();
        let local = to.join(name);
        assert_eq!(sha256(&local), sha256(&record_dir.join(name)), "{name} differs from the agent's file");
        assert!(!to.join(format!("{name}.part")).exists());
    }
    // Idempotent: nothing moves again.
    let again = cli.json(&["logs", "pull", "--to", to_s]);
    for e in again["logs"].as_array().unwrap() {
        assert_eq!(e["action"], "up_to_date", "{again}");
        assert_eq!(e["transferred"], 0);
    }

    // The report of the pulled patrol log: the changed clusters the agent lists are the page's.
    let patrol_log = logs
        .iter()
        .map(|e| e["name"].as_str().unwrap())
        .find(|n| n.starts_with(patrol.as_str()))
        .unwrap_or_else(|| panic!("no log of {patrol}: {logs:?}"));
    let page = scratch.join("report.html");
    let report = cli.json(&["report", to.join(patrol_log).to_str().unwrap(), "-o", page.to_str().unwrap()]);
    assert_eq!(report["log_ok"], true, "{report}");
    let counts = report["page"]["counts"].as_array().unwrap();
    let changed_in_report: u64 = counts.iter().map(|c| c[1][0].as_u64().unwrap()).sum();
    assert_eq!(changed_in_report, changed_list.len() as u64, "changed clusters in the report: {counts:?}");
    let html = std::fs::read_to_string(&page).unwrap();
    assert!(html.contains("data:image/jpeg;base64,"), "the report embeds the evidence images");

    // Ranges on the wire: a middle slice is 206 with its Content-Range, past the end is 416.
    let path = format!("/v1/logs/{first_name}");
    let (code, text) = raw(port, &path, Some(token), "Range: bytes=10-19\r\n");
    let lower = text.to_ascii_lowercase();
    assert_eq!(code, 206);
    assert!(
        lower.contains(&format!("content-range: bytes 10-19/{first_bytes}"))
            && lower.contains("content-length: 10")
    );
    assert!(lower.contains(&format!("x-vigil-sha256: {}", sha256(&record_dir.join(&first_name)))));
    let (code, text) = raw(port, &path, Some(token), &format!("Range: bytes={first_bytes}-\r\n"));
    assert_eq!(code, 416);
    assert!(text.to_ascii_lowercase().contains(&format!("content-range: bytes */{first_bytes}")));

    // Traversal and unknown names are refused; nothing outside the record folder is served.
    for path in [
        "/v1/logs/..%2F..%2Fetc%2Fpasswd",
        "/v1/logs/../../etc/passwd",
        "/v1/logs/%2e%2e%2f%2e%2e%2fetc%2fpasswd",
        "/v1/logs/passwd",
        "/v1/logs/%2Fetc%2Fpasswd",
        &format!("/v1/clusters/{id}/evidence/..%2F..%2F..%2Frun.json"),
        "/v1/clusters/..%2F..%2Fetc/evidence",
    ] {
        let (code, body) = raw_get(port, path, Some(token));
        assert!(code == 400 || code == 404, "{path}: {code}");
        assert!(!body.contains("root:"), "{path} leaked a file");
    }

    // Agent down: a clear failure.
    detector.signal(libc::SIGTERM);
    assert!(detector.wait_exit(Duration::from_secs(3)).is_some());
    agent.signal(libc::SIGTERM);
    assert!(agent.wait_exit(Duration::from_secs(5)).is_some());
    let o = cli.run(&["status", "--timeout", "1"]);
    assert!(!o.ok && o.stderr.contains("cannot reach the agent"), "{}", o.stderr);
    eprintln!("mission through the CLI: {:.1} s", t0.elapsed().as_secs_f64());
}
