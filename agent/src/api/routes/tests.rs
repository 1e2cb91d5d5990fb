//! Unit tests of the operator API's routing table: traversal, agreement with the OpenAPI
//! document, token comparison, query decoding, and a handler for every route.

use super::*;

#[test]
fn routing_and_traversal() {
    assert_eq!(route("GET", "/v1/status").unwrap().0, "/v1/status");
    assert_eq!(route("GET", "/v1/logs/a.mcap").unwrap(), ("/v1/logs/{name}", vec!["a.mcap".to_owned()]));
    assert_eq!(route("HEAD", "/v1/logs/a.mcap").unwrap().0, "/v1/logs/{name}");
    assert_eq!(
        route("GET", "/v1/clusters/trash-3/evidence/trash-3-0.jpg").unwrap().1,
        vec!["trash-3".to_owned(), "trash-3-0.jpg".to_owned()]
    );
    assert_eq!(route("GET", "/v1/nope"), Err(RouteError::NotFound));
    assert_eq!(route("GET", "/v1/logs/"), Err(RouteError::NotFound));
    assert_eq!(route("DELETE", "/v1/status"), Err(RouteError::Method(vec!["GET"])));
    for bad in [
        "/v1/logs/..%2F..%2Fetc%2Fpasswd",
        "/v1/logs/../../etc/passwd",
        "/v1/logs/%2e%2e",
        "/v1/logs/a%5Cb",
        "/v1/logs/a%00",
        "/v1/logs/%ZZ",
        "v1/status",
    ] {
        assert_eq!(route("GET", bad), Err(RouteError::BadPath), "{bad}");
    }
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
        // And the router really answers it.
        let concrete = p.replace("{id}", "trash-1").replace("{name}", "x.mcap");
        assert_eq!(route(m, &concrete).map(|r| r.0), Ok(p.as_str()));
    }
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
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    let dir = std::env::temp_dir().join(format!("vigil-api-routes-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let ctx = Context {
        service_prefix: format!("vigil/test-api-routes-{}", std::process::id()),
        data_dir: dir.clone(),
        record_dir: dir.clone(),
        record: None,
        record_budget_bytes: 1,
        archive_budget_bytes: 1,
    };
    let cfg = ApiConfig { control_timeout_s: 0.2, ..ApiConfig::default() };
    let bridge = Bridge::spawn(ctx.service_prefix.clone(), std::time::Duration::from_millis(200), 4).unwrap();
    let s = Shared::new(cfg, Some(b"0123456789abcdef".to_vec()), bridge, ctx);
    let req = |m: &str, p: &str, auth: bool, body: &str| {
        let mut b = Request::builder().method(m).uri(p);
        if auth {
            b = b.header("authorization", "Bearer 0123456789abcdef");
        }
        b.body(Full::new(Bytes::from(body.to_owned()))).unwrap()
    };
    rt.block_on(async {
        for &(m, pattern) in ROUTES {
            let path = pattern.replace("{id}", "trash-1").replace("{name}", "x.mcap");
            let r = handle(&s, req(m, &path, false, "")).await;
            assert_eq!(r.status(), StatusCode::UNAUTHORIZED, "{m} {path}");
            let body = if m == "POST" && path == "/v1/runs" {
                r#"{"kind":"baseline","site":"lab"}"#
            } else if m == "PUT" {
                r#"{"queries":["trash"]}"#
            } else {
                ""
            };
            let r = handle(&s, req(m, &path, true, body)).await;
            if path == "/v1/logs" {
                assert_eq!(r.status(), StatusCode::OK, "the listing needs no mission");
                continue;
            }
            let b = r.into_body().collect().await.unwrap().to_bytes();
            let e: ApiErrorBody = serde_json::from_slice(&b).unwrap();
            assert_ne!(e.error, "unrouted", "{m} {path}");
            // No agent serves this prefix: the mission routes say so, the files say not found.
            assert!(["mission_unavailable", "not_found"].contains(&e.error.as_str()), "{m} {path}: {e:?}");
        }
        let big = "x".repeat(70 * 1024);
        let r = handle(&s, req("POST", "/v1/runs", true, &big)).await;
        assert_eq!(r.status(), StatusCode::PAYLOAD_TOO_LARGE);
        let r = handle(&s, req("POST", "/v1/runs", true, r#"{"kind":"sideways","site":"x"}"#)).await;
        assert_eq!(r.status(), StatusCode::BAD_REQUEST);
        let r = handle(&s, req("GET", "/v1/logs/..%2F..%2Fetc%2Fpasswd", true, "")).await;
        assert_eq!(r.status(), StatusCode::BAD_REQUEST);
        let r = handle(&s, req("GET", "/v1/clusters?verdict=maybe", true, "")).await;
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
            let r = handle(&s, req(m, p, true, body)).await;
            assert_eq!(r.status(), StatusCode::BAD_REQUEST, "{body}");
            let b = r.into_body().collect().await.unwrap().to_bytes();
            let e: ApiErrorBody = serde_json::from_slice(&b).unwrap();
            assert!(e.message.contains(says), "{body}: {e:?}");
            assert!(!e.message.chars().any(char::is_control), "{body}: {e:?}");
        }
        let r = handle(&s, req("GET", "/v1/status", false, "")).await;
        assert_eq!(r.headers().get(header::CONNECTION).map(|v| v.as_bytes()), Some(&b"close"[..]));
    });
    std::fs::remove_dir_all(&dir).unwrap();
}
