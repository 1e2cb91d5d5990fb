//! The HTTP API under abuse, against the real agent serving with a bearer token: a slowloris
//! (200 connections sending header bytes at 1 byte/s, 20 more reconnecting whenever they are
//! closed) must not delay an authenticated client's status beyond a second; request headers
//! over 64 KiB are refused; names and query texts with control characters are refused with 400
//! before they reach the mission, and a refused start changes nothing.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use tests::{Proc, Scratch, free_port, start_agent, unique_prefix, wait_for};

const TOKEN: &str = "api-abuse-test-token-0123456789";
/// Slowloris connections (1 header byte per second) ...
const SLOW_SENDERS: usize = 200;
/// ... and connections reconnecting as soon as they are closed.
const RECONNECTORS: usize = 20;

/// A real agent with its API on a known loopback port.
struct Agent {
    addr: SocketAddr,
    _proc: Proc,
    _dir: Scratch,
}

fn agent(tag: &str) -> Agent {
    let dir = Scratch::new(tag);
    let token = dir.join("token");
    std::fs::write(&token, TOKEN).unwrap();
    std::fs::set_permissions(&token, std::os::unix::fs::PermissionsExt::from_mode(0o600)).unwrap();
    let bind = format!("127.0.0.1:{}", free_port());
    let (proc, _control) =
        start_agent(&unique_prefix(tag), &["--api-bind", &bind, "--api-token-file", token.to_str().unwrap()]);
    let addr: SocketAddr = bind.parse().unwrap();
    let up = wait_for(Duration::from_secs(10), || {
        request(addr, &get("/v1/status"), Duration::from_secs(2)).ok().filter(|r| r.0 == 200)
    });
    assert!(up.is_some(), "the API on {addr} does not answer");
    Agent { addr, _proc: proc, _dir: dir }
}

fn get(path: &str) -> Vec<u8> {
    format!(
        "GET {path} HTTP/1.1\r\nHost: vigil\r\nAuthorization: Bearer {TOKEN}\r\nConnection: close\r\n\r\n"
    )
    .into_bytes()
}

fn with_body(method: &str, path: &str, body: &str) -> Vec<u8> {
    format!(
        "{method} {path} HTTP/1.1\r\nHost: vigil\r\nAuthorization: Bearer {TOKEN}\r\nConnection: close\r\n\
         Content-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    )
    .into_bytes()
}

/// One request on a fresh connection: the status code and the body.
fn request(addr: SocketAddr, raw: &[u8], timeout: Duration) -> std::io::Result<(u16, String)> {
    let mut s = TcpStream::connect_timeout(&addr, timeout)?;
    s.set_read_timeout(Some(timeout))?;
    s.set_write_timeout(Some(timeout))?;
    s.write_all(raw)?;
    let mut answer = Vec::new();
    s.read_to_end(&mut answer)?;
    let text = String::from_utf8_lossy(&answer).into_owned();
    let code =
        text.strip_prefix("HTTP/1.1 ").and_then(|t| t.get(..3)).and_then(|c| c.parse().ok()).ok_or_else(
            || std::io::Error::new(ErrorKind::InvalidData, format!("no status line: {text:?}")),
        )?;
    let body = text.split_once("\r\n\r\n").map_or(String::new(), |(_, b)| b.to_owned());
    Ok((code, body))
}

fn json_request(a: &Agent, raw: &[u8]) -> (u16, serde_json::Value) {
    let (code, body) = request(a.addr, raw, Duration::from_secs(5)).unwrap();
    (code, serde_json::from_str(&body).unwrap_or(serde_json::Value::Null))
}

/// Sleeps `d` in short slices; false when `stop` was raised meanwhile.
fn nap(d: Duration, stop: &AtomicBool) -> bool {
    let end = Instant::now() + d;
    while Instant::now() < end {
        if stop.load(Ordering::Relaxed) {
            return false;
        }
        std::thread::sleep(Duration::from_millis(50).min(end - Instant::now()));
    }
    !stop.load(Ordering::Relaxed)
}

/// A slowloris connection: the start of a request, then one more header byte per second, never
/// finishing; reconnects when the agent closes it.
fn slow_sender(addr: SocketAddr, stop: &AtomicBool, opened: &AtomicU64) {
    const HEAD: &[u8] = b"GET /v1/status HTTP/1.1\r\nHost: vigil\r\nX-Slow: ";
    while !stop.load(Ordering::Relaxed) {
        let Ok(mut s) = TcpStream::connect_timeout(&addr, Duration::from_secs(1)) else {
            nap(Duration::from_millis(100), stop);
            continue;
        };
        opened.fetch_add(1, Ordering::Relaxed);
        let _ = s.set_write_timeout(Some(Duration::from_secs(1)));
        let mut sent = 0usize;
        loop {
            let byte = if sent < HEAD.len() { &HEAD[sent..=sent] } else { b"a" };
            if s.write_all(byte).is_err() || !nap(Duration::from_secs(1), stop) {
                break;
            }
            sent += 1;
        }
    }
}

/// A connection that sends part of a request and reconnects as soon as the agent closes it.
fn reconnector(addr: SocketAddr, stop: &AtomicBool, opened: &AtomicU64) {
    while !stop.load(Ordering::Relaxed) {
        let Ok(mut s) = TcpStream::connect_timeout(&addr, Duration::from_secs(1)) else {
            nap(Duration::from_millis(100), stop);
            continue;
        };
        opened.fetch_add(1, Ordering::Relaxed);
        let _ = s.set_read_timeout(Some(Duration::from_millis(100)));
        if s.write_all(b"GET /v1/status HTTP/1.1\r\nHost: vi").is_err() {
            continue;
        }
        let mut buf = [0u8; 256];
        loop {
            match s.read(&mut buf) {
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {
                    if stop.load(Ordering::Relaxed) {
                        return;
                    }
                }
                _ => break,
            }
        }
    }
}

fn median(sorted: &[Duration]) -> Duration {
    sorted.get(sorted.len() / 2).copied().unwrap_or_default()
}

/// 200 slow senders and 20 reconnectors on loopback for about 12 s; meanwhile an authenticated
/// client asks for the status every 200 ms on a fresh connection, each answer timed.
#[test]
fn slowloris_does_not_delay_an_authenticated_client() {
    let a = agent("api-slowloris");
    let stop = Arc::new(AtomicBool::new(false));
    let opened = Arc::new(AtomicU64::new(0));
    let mut attackers = Vec::new();
    for i in 0..SLOW_SENDERS + RECONNECTORS {
        let (stop, opened, addr) = (stop.clone(), opened.clone(), a.addr);
        let t = std::thread::Builder::new().name(format!("attacker-{i}")).stack_size(64 * 1024);
        attackers.push(
            t.spawn(move || {
                if i < SLOW_SENDERS {
                    slow_sender(addr, &stop, &opened)
                } else {
                    reconnector(addr, &stop, &opened)
                }
            })
            .unwrap(),
        );
    }
    // The attack is in place once every attacker has connected (the kernel's backlog counts).
    let all = (SLOW_SENDERS + RECONNECTORS) as u64;
    wait_for(Duration::from_secs(3), || (opened.load(Ordering::Relaxed) >= all).then_some(()));
    std::thread::sleep(Duration::from_millis(500));

    let mut latencies = Vec::new();
    let mut failures = Vec::new();
    let end = Instant::now() + Duration::from_secs(10);
    while Instant::now() < end {
        let t0 = Instant::now();
        let r = request(a.addr, &get("/v1/status"), Duration::from_secs(3));
        latencies.push(t0.elapsed());
        match r {
            Ok((200, _)) => {}
            other => failures.push(format!("{other:?}")),
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    stop.store(true, Ordering::Relaxed);
    for t in attackers {
        t.join().unwrap();
    }
    let connections = opened.load(Ordering::Relaxed);
    let mut sorted = latencies.clone();
    sorted.sort();
    let max = sorted.last().copied().unwrap_or_default();
    eprintln!(
        "slowloris: {} status requests, median {:?}, max {max:?}, {} failed; {connections} attacking \
         connections opened",
        latencies.len(),
        median(&sorted),
        failures.len()
    );
    assert!(failures.is_empty(), "status requests failed under the attack: {failures:?}");
    assert!(max < Duration::from_secs(1), "status took {max:?} under the attack: {latencies:?}");

    // The agent says what it did about it.
    let (code, s) = json_request(&a, &get("/v1/status"));
    assert_eq!(code, 200);
    let api = &s["api"];
    let cut = api["shed"].as_u64().unwrap_or(0) + api["header_timeouts"].as_u64().unwrap_or(0);
    assert!(cut > 0, "no attacking connection was counted as shed or timed out: {api}");
}

/// Headers of `size` bytes in one `X-Big` header on an authenticated status request: the status
/// code, or `None` when the agent closed the connection instead.
fn big_header(a: &Agent, size: usize) -> Option<u16> {
    let head = format!(
        "GET /v1/status HTTP/1.1\r\nHost: vigil\r\nAuthorization: Bearer {TOKEN}\r\nConnection: close\r\n"
    );
    let filler = size.saturating_sub(head.len() + "X-Big: \r\n\r\n".len());
    let raw = format!("{head}X-Big: {}\r\n\r\n", "b".repeat(filler));
    request(a.addr, raw.as_bytes(), Duration::from_secs(5)).ok().map(|r| r.0)
}

#[test]
fn request_headers_over_64_kib_are_refused() {
    let a = agent("api-headers");
    let sizes = [16 * 1024, 60 * 1024, 64 * 1024 + 1, 70 * 1024, 100_000, 114_000, 128 * 1024, 200 * 1024];
    let answers: Vec<(usize, Option<u16>)> = sizes.iter().map(|&n| (n, big_header(&a, n))).collect();
    eprintln!("request head size -> status (None: connection closed): {answers:?}");
    for (n, code) in answers {
        if n <= 60 * 1024 {
            assert_eq!(code, Some(200), "a {n}-byte request head is within the limit");
        } else {
            assert!(matches!(code, None | Some(431)), "a {n}-byte request head was answered {code:?}");
        }
    }
}

#[test]
fn control_characters_and_bad_names_are_refused() {
    let a = agent("api-refusals");
    let queries = |a: &Agent| json_request(a, &get("/v1/status")).1["queries"].clone();
    let (code, _) = json_request(&a, &with_body("PUT", "/v1/queries", r#"{"queries":["trash"]}"#));
    assert_eq!(code, 200);
    for (text, code_point) in [
        (r"\u001b]0;PWNED\u0007\u001b[2J", r"\u{1b}"),
        (r"bell\u0007", r"\u{7}"),
        (r"tr\u0000ash", r"\u{0}"),
        (r"del\u007f", r"\u{7f}"),
        (r"csi\u009b2J", r"\u{9b}"),
    ] {
        let body = format!(r#"{{"queries":["small items","{text}"]}}"#);
        let (code, e) = json_request(&a, &with_body("PUT", "/v1/queries", &body));
        assert_eq!(code, 400, "{text}: {e}");
        let message = e["message"].as_str().unwrap_or("");
        assert!(message.contains(code_point), "{text}: the message names the character: {message}");
        assert!(!message.chars().any(char::is_control), "{text}: {message:?}");
    }
    assert_eq!(queries(&a), serde_json::json!(["trash"]), "refused sets change nothing");

    let (code, _) = json_request(&a, &with_body("POST", "/v1/runs", r#"{"kind":"baseline","site":"lab"}"#));
    assert_eq!(code, 201);
    let (code, _) = json_request(&a, &with_body("POST", "/v1/runs/current/stop", ""));
    assert_eq!(code, 200);
    let run = |a: &Agent| json_request(a, &get("/v1/status")).1["run"]["name"].clone();
    let before = run(&a);
    for site in [".", "..", ".hidden", "a/b", "", r"lab\u001b[2J", "bad site", &"x".repeat(129)] {
        for extra in ["", r#","queries":["new"]"#] {
            let body = format!(r#"{{"kind":"baseline","site":"{site}"{extra}}}"#);
            let (code, e) = json_request(&a, &with_body("POST", "/v1/runs", &body));
            assert_eq!(code, 400, "site {site:?}: {e}");
            assert!(e["message"].as_str().unwrap_or("").contains("site"), "{e}");
        }
    }
    let body = r#"{"kind":"patrol","site":"lab","baseline":"../lab"}"#;
    let (code, e) = json_request(&a, &with_body("POST", "/v1/runs", body));
    assert_eq!(code, 400, "a baseline name follows the rule too: {e}");
    let body = r#"{"kind":"baseline","site":"lab","queries":["ok","x\u001b"]}"#;
    let (code, e) = json_request(&a, &with_body("POST", "/v1/runs", body));
    assert_eq!(code, 400, "{e}");
    assert_eq!(run(&a), before, "a refused start keeps the last run");
    assert_eq!(queries(&a), serde_json::json!(["trash"]), "a refused start keeps the queries");
}
