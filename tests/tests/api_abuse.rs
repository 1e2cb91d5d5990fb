//! The HTTP API under abuse, against the real agent serving with a bearer token: names and
//! query texts with control characters are refused with 400 before they reach the mission, and
//! a refused start changes nothing.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::Duration;

use tests::{Proc, Scratch, free_port, start_agent, unique_prefix, wait_for};

const TOKEN: &str = "api-abuse-test-token-0123456789";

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
