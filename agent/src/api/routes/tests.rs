//! Unit tests of the operator API's routing table: traversal, agreement with the OpenAPI
//! document, token comparison, query decoding, and a handler for every route.

use super::*;

#[test]
fn traversal_is_refused() {
    for ok in
        ["/v1/status", "/v1/logs/a.mcap", "/v1/clusters/trash-3/evidence/trash-3-0.jpg", "/v1/logs/a%20b"]
    {
        assert!(path_is_safe(ok), "{ok}");
    }
    for bad in [
        "/v1/logs/..%2F..%2Fetc%2Fpasswd",
        "/v1/logs/../../etc/passwd",
        "/v1/logs/%2e%2e",
        "/v1/logs/a%5Cb",
        "/v1/logs/a%00",
        "/v1/logs/%ZZ",
        "v1/status",
    ] {
        assert!(!path_is_safe(bad), "{bad}");
    }
}

/// A router over an agent that is not there (no mission serves the prefix), with a token.
fn test_router(tag: &str) -> (Router, Arc<Shared>, std::path::PathBuf) {
    test_router_with(tag, ApiConfig { control_timeout_s: 0.2, ..ApiConfig::default() })
}

fn test_router_with(tag: &str, cfg: ApiConfig) -> (Router, Arc<Shared>, std::path::PathBuf) {
    let dir = std::env::temp_dir().join(format!("vigil-api-routes-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let ctx = Context {
        service_prefix: format!("vigil/test-api-routes-{tag}-{}", std::process::id()),
        data_dir: dir.clone(),
        record_dir: dir.clone(),
        record: None,
        record_budget_bytes: 1,
        archive_budget_bytes: 1,
    };
    let bridge = Bridge::spawn(ctx.service_prefix.clone(), std::time::Duration::from_millis(200), 4).unwrap();
    let s = Arc::new(Shared::new(cfg, Some(b"0123456789abcdef".to_vec()), bridge, ctx));
    (router(s.clone()), s, dir)
}

fn req(m: &str, p: &str, auth: bool, body: &str) -> hyper::Request<Full<Bytes>> {
    let mut b = hyper::Request::builder().method(m).uri(p);
    if auth {
        b = b.header("authorization", "Bearer 0123456789abcdef");
    }
    b.body(Full::new(Bytes::from(body.to_owned()))).unwrap()
}

async fn call<B>(r: &Router, q: hyper::Request<B>) -> AxumResponse
where
    B: hyper::body::Body<Data = Bytes> + Send + 'static,
    B::Error: Into<axum::BoxError>,
{
    use tower::ServiceExt;
    match r.clone().oneshot(q).await {
        Ok(r) => r,
        Err(never) => match never {},
    }
}

async fn error_of(r: AxumResponse) -> ApiErrorBody {
    let b = r.into_body().collect().await.unwrap().to_bytes();
    serde_json::from_slice(&b).unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&b)))
}

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap()
}

/// The (method, path) operations of `agent/openapi.yaml`: under `paths:`, a path is a key
/// indented by two spaces, an operation a key indented by four. Block style only (the file
/// is written that way; anything else makes this test fail, not pass).
fn openapi_operations() -> Vec<(String, String)> {
    let text = include_str!("../../../openapi.yaml");
    let mut ops = Vec::new();
    let (mut in_paths, mut path) = (false, None::<String>);
    for line in text.lines() {
        if !line.starts_with(' ') && !line.is_empty() {
            in_paths = line == "paths:";
            continue;
        }
        if !in_paths {
            continue;
        }
        if let Some(p) = line.strip_prefix("  /") {
            path = Some(format!("/{}", p.strip_suffix(':').expect("path key ends with ':'")));
        } else if let Some(m) = line.strip_prefix("    ").and_then(|m| m.strip_suffix(':'))
            && ["get", "put", "post", "delete", "patch", "head", "options"].contains(&m)
        {
            ops.push((m.to_uppercase(), path.clone().expect("operation under a path")));
        }
    }
    ops
}

#[test]
fn openapi_matches_the_router() {
    let doc = openapi_operations();
    assert!(doc.len() >= 10, "the scan found too few operations: {doc:?}");
    for &(m, p) in ROUTES {
        assert!(doc.contains(&(m.to_owned(), p.to_owned())), "{m} {p} is routed but not documented");
    }
    for (m, p) in &doc {
        assert!(ROUTES.iter().any(|&(rm, rp)| rm == m && rp == p), "{m} {p} is documented but not routed");
    }
    // And the axum router serves exactly the table: every listed method of every path is
    // answered (not 404/405), every other method is 405 with the table's Allow, and a path not
    // in the table is 404.
    let (router, _, dir) = test_router("openapi");
    runtime().block_on(async {
        let paths: std::collections::BTreeSet<&str> = ROUTES.iter().map(|&(_, p)| p).collect();
        for p in paths {
            let concrete = p.replace("{id}", "trash-1").replace("{name}", "x.mcap");
            let allow = methods_of(p).join(", ");
            for m in ["GET", "HEAD", "POST", "PUT", "DELETE", "PATCH", "OPTIONS"] {
                let r = call(&router, req(m, &concrete, true, "{}")).await;
                if ROUTES.contains(&(m, p)) {
                    assert_ne!(
                        r.status(),
                        StatusCode::METHOD_NOT_ALLOWED,
                        "{m} {concrete} is listed but not routed"
                    );
                    // A HEAD answer has no body to tell the router's 404 from the handler's.
                    if m != "HEAD" && r.status() == StatusCode::NOT_FOUND {
                        let e = error_of(r).await;
                        assert_ne!(e.message, "no such route", "{m} {concrete} is listed but not routed");
                    }
                } else {
                    assert_eq!(
                        r.status(),
                        StatusCode::METHOD_NOT_ALLOWED,
                        "{m} {concrete} is routed but not listed"
                    );
                    assert_eq!(
                        r.headers().get(header::ALLOW).map(|v| v.to_str().unwrap()),
                        Some(allow.as_str())
                    );
                    if m != "HEAD" {
                        assert_eq!(error_of(r).await.error, "method_not_allowed");
                    }
                }
            }
        }
        for unknown in ["/v1/nope", "/v1/logs/", "/v1/status/x", "/"] {
            let r = call(&router, req("GET", unknown, true, "")).await;
            assert_eq!(r.status(), StatusCode::NOT_FOUND, "{unknown}");
            assert_eq!(error_of(r).await.error, "not_found");
        }
    });
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The OpenAPI `Name` pattern is the rule's own ([`ipc_types::NAME_PATTERN`]).
#[test]
fn openapi_states_the_name_rule() {
    let text = include_str!("../../../openapi.yaml");
    let pattern = format!("pattern: \"{}\"", ipc_types::NAME_PATTERN);
    assert!(text.contains(&pattern), "agent/openapi.yaml lacks {pattern}");
    assert!(!text.contains("{1,128}"), "an older copy of the rule is left in agent/openapi.yaml");
}

#[test]
fn tokens_compare_whole() {
    assert!(token_matches(b"0123456789abcdef", b"0123456789abcdef"));
    assert!(!token_matches(b"0123456789abcde", b"0123456789abcdef"));
    assert!(!token_matches(b"0123456789abcdefX", b"0123456789abcdef"));
    assert!(!token_matches(b"", b"0123456789abcdef"));
}

#[test]
fn query_parameters_decode() {
    assert_eq!(
        params("verdict=changed&query=small+items&run=a%2Db"),
        vec![
            ("verdict".to_owned(), "changed".to_owned()),
            ("query".to_owned(), "small items".to_owned()),
            ("run".to_owned(), "a-b".to_owned())
        ]
    );
}

/// Routes answered without a mission: every table entry has a handler, auth comes first.
#[test]
fn every_route_has_a_handler() {
    let (router, shared, dir) = test_router("handlers");
    runtime().block_on(async {
        for &(m, pattern) in ROUTES {
            let path = pattern.replace("{id}", "trash-1").replace("{name}", "x.mcap");
            let r = call(&router, req(m, &path, false, "")).await;
            assert_eq!(r.status(), StatusCode::UNAUTHORIZED, "{m} {path}");
            let body = if m == "POST" && path == "/v1/runs" {
                r#"{"kind":"baseline","site":"lab"}"#
            } else if m == "PUT" {
                r#"{"queries":["trash"]}"#
            } else {
                ""
            };
            let r = call(&router, req(m, &path, true, body)).await;
            if path == "/v1/logs" {
                assert_eq!(r.status(), StatusCode::OK, "the listing needs no mission");
                continue;
            }
            if m == "HEAD" {
                assert_eq!(r.status(), StatusCode::NOT_FOUND, "{m} {path}");
                continue;
            }
            let e = error_of(r).await;
            // No agent serves this prefix: the mission routes say so, the files say not found.
            assert!(["mission_unavailable", "not_found"].contains(&e.error.as_str()), "{m} {path}: {e:?}");
        }
        let big = "x".repeat(70 * 1024);
        let r = call(&router, req("POST", "/v1/runs", true, &big)).await;
        assert_eq!(r.status(), StatusCode::PAYLOAD_TOO_LARGE);
        assert_eq!(error_of(r).await.error, "too_large", "the body limit answers in the API's JSON");
        // Without a declared length the limit cuts the body while it is read.
        let chunked = Upload { parts: vec![vec![b'x'; 40 * 1024]; 2].into(), stalls: false };
        let r = call(&router, start_with(chunked)).await;
        assert_eq!(r.status(), StatusCode::PAYLOAD_TOO_LARGE);
        assert_eq!(error_of(r).await.error, "too_large");
        assert_eq!(shared.counters.too_large.load(Ordering::Relaxed), 2);
        let r = call(&router, req("POST", "/v1/runs", true, r#"{"kind":"sideways","site":"x"}"#)).await;
        assert_eq!(r.status(), StatusCode::BAD_REQUEST);
        let r = call(&router, req("GET", "/v1/logs/..%2F..%2Fetc%2Fpasswd", true, "")).await;
        assert_eq!(r.status(), StatusCode::BAD_REQUEST);
        assert_eq!(error_of(r).await.error, "bad_path");
        let r = call(&router, req("GET", "/v1/clusters?verdict=maybe", true, "")).await;
        assert_eq!(r.status(), StatusCode::BAD_REQUEST);
        // Names and query texts are checked here, without asking the mission.
        for (m, p, body, says) in [
            ("POST", "/v1/runs", r#"{"kind":"baseline","site":"."}"#, "must not start with '.'"),
            ("POST", "/v1/runs", r#"{"kind":"baseline","site":"a\u001bb"}"#, r"\u{1b}"),
            ("POST", "/v1/runs", r#"{"kind":"patrol","site":"lab","baseline":"../x"}"#, "baseline"),
            ("POST", "/v1/runs", r#"{"kind":"baseline","site":"lab","queries":["a\u0007"]}"#, r"\u{7}"),
            ("PUT", "/v1/queries", r#"{"queries":["\u001b]0;PWNED\u0007\u001b[2J"]}"#, r"\u{1b}"),
            ("PUT", "/v1/queries", r#"{"queries":["tr\u0000ash"]}"#, r"\u{0}"),
        ] {
            let r = call(&router, req(m, p, true, body)).await;
            assert_eq!(r.status(), StatusCode::BAD_REQUEST, "{body}");
            let e = error_of(r).await;
            assert!(e.message.contains(says), "{body}: {e:?}");
            assert!(!e.message.chars().any(char::is_control), "{body}: {e:?}");
        }
        let r = call(&router, req("GET", "/v1/status", false, "")).await;
        assert_eq!(r.headers().get(header::CONNECTION).map(|v| v.as_bytes()), Some(&b"close"[..]));
    });
    std::fs::remove_dir_all(&dir).unwrap();
}

/// An upload without a declared length (as a chunked one is): its parts, then the end, or
/// nothing more when it `stalls` (a slow or stuck client).
struct Upload {
    parts: std::collections::VecDeque<Vec<u8>>,
    stalls: bool,
}

impl hyper::body::Body for Upload {
    type Data = Bytes;
    type Error = std::io::Error;

    fn poll_frame(
        mut self: std::pin::Pin<&mut Self>,
        _: &mut std::task::Context<'_>,
    ) -> std::task::Poll<Option<Result<hyper::body::Frame<Bytes>, Self::Error>>> {
        match self.parts.pop_front() {
            Some(p) => std::task::Poll::Ready(Some(Ok(hyper::body::Frame::data(Bytes::from(p))))),
            None if self.stalls => std::task::Poll::Pending,
            None => std::task::Poll::Ready(None),
        }
    }
}

/// `POST /v1/runs` with the token and `body`.
fn start_with(body: Upload) -> hyper::Request<Upload> {
    hyper::Request::builder()
        .method("POST")
        .uri("/v1/runs")
        .header("authorization", "Bearer 0123456789abcdef")
        .body(body)
        .unwrap()
}

/// A request that takes longer than `api.request_timeout_s` (its body stalls) is answered 503
/// `timeout` and counted, and the handler is not left waiting.
#[test]
fn a_request_over_its_time_is_answered_503_timeout() {
    let cfg = ApiConfig { control_timeout_s: 2.0, request_timeout_s: 0.1, ..ApiConfig::default() };
    let (router, shared, dir) = test_router_with("timeout", cfg);
    runtime().block_on(async {
        let t0 = std::time::Instant::now();
        let stalled = Upload { parts: vec![b"{\"kind\":".to_vec()].into(), stalls: true };
        let r = call(&router, start_with(stalled)).await;
        assert_eq!(r.status(), StatusCode::SERVICE_UNAVAILABLE);
        assert!(
            t0.elapsed() < std::time::Duration::from_secs(2),
            "{:?}: the timeout did not cut it",
            t0.elapsed()
        );
        let e = error_of(r).await;
        assert_eq!(e.error, "timeout", "{e:?}");
        assert_eq!(shared.counters.timeouts.load(Ordering::Relaxed), 1);
    });
    std::fs::remove_dir_all(&dir).unwrap();
}
