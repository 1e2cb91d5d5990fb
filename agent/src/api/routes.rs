//! The routes: [`ROUTES`] is the table of (method, path) the API serves, [`router`] the axum
//! router that serves exactly those (a test checks the two against each other both ways), and
//! `agent/openapi.yaml` documents them (a test checks that too).
//!
//! Every request: bearer token first (when configured, 401 otherwise, and the connection is
//! closed after the answer), then the path is split into percent-decoded segments — a segment
//! that decodes to `.`, `..` or holds `/`, `\` or NUL is refused with 400 — then routed (404
//! unknown path, 405 other method, with the `Allow` of the table). Bodies naming a site or run
//! follow [`ipc_types::validate_name`], query texts [`QuerySet::new`]'s rules: a request breaking
//! them is refused with 400 here, before anything reaches the mission (a start with queries sets
//! nothing when its site is refused).

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use std::time::Duration;

use axum::Router;
use axum::extract::{MatchedPath, Path, RawQuery, Request, State};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response as AxumResponse};
use axum::routing::{get, post, put};
use bytes::Bytes;
use http_body_util::combinators::BoxBody;
use http_body_util::{BodyExt, Full, LengthLimitError};
use hyper::header::{self, HeaderValue};
use hyper::{HeaderMap, Method, Response, StatusCode};
use ipc_types::control::MAX_CLUSTERS_PER_PAGE;
use ipc_types::{
    AgentStatus, ClusterStatus, ControlError, ControlRequest, ControlResponse, QuerySet, RunStatus,
};
use serde::Serialize;
use tower_http::limit::RequestBodyLimitLayer;
use tower_http::timeout::{RequestBodyTimeoutLayer, TimeoutError, TimeoutLayer};
use tracing::warn;

use super::bridge::{Bridge, BridgeError};
use super::files::{self, ShaCache};
use super::model::{self, ApiErrorBody, Cluster, ClusterList, CommandResult};
use super::{ApiConfig, Context};
use crate::client::ClientError;

mod evidence;
mod log_files;

use evidence::{evidence_image, evidence_list};
use log_files::{log_file, logs};

/// The router: (method, path pattern); `{x}` matches one path segment.
pub const ROUTES: &[(&str, &str)] = &[
    ("GET", "/v1/status"),
    ("POST", "/v1/runs"),
    ("POST", "/v1/runs/current/stop"),
    ("PUT", "/v1/queries"),
    ("GET", "/v1/clusters"),
    ("GET", "/v1/clusters/{id}"),
    ("GET", "/v1/clusters/{id}/evidence"),
    ("GET", "/v1/clusters/{id}/evidence/{name}"),
    ("GET", "/v1/logs"),
    ("GET", "/v1/logs/{name}"),
    ("HEAD", "/v1/logs/{name}"),
];

/// Most clusters one listing collects from the mission (pages of [`MAX_CLUSTERS_PER_PAGE`]).
const MAX_LISTED_CLUSTERS: usize = 20_000;
/// Largest evidence image served, bytes.
const MAX_EVIDENCE_BYTES: u64 = 32 * 1024 * 1024;

/// The API's counters (atomics: handlers run concurrently on the runtime).
#[derive(Debug, Default)]
pub struct Counters {
    /// Requests answered.
    pub requests: AtomicU64,
    /// 401s.
    pub unauthorized: AtomicU64,
    /// Bad paths refused.
    pub bad_paths: AtomicU64,
    /// 413s.
    pub too_large: AtomicU64,
    /// Requests over `api.request_timeout_s` (503 `timeout`).
    pub timeouts: AtomicU64,
    /// 503s at the control queue bound.
    pub busy: AtomicU64,
    /// File bytes handed to clients.
    pub file_bytes_served: Arc<AtomicU64>,
    /// Connections open.
    pub connections: AtomicU64,
    /// Connections sending a request's headers now (idle keep-alive included).
    pub reading_headers: AtomicU64,
    /// Connections closed unfinished at the bound on those sending headers.
    pub shed: AtomicU64,
    /// Connections closed for not completing a request's headers in time.
    pub header_timeouts: AtomicU64,
    /// Requests refused for headers over the limit (431).
    pub headers_too_large: AtomicU64,
}

/// State shared by every request.
pub struct Shared {
    pub(super) cfg: ApiConfig,
    /// Refusal log lines: one per kind per 5 s (the rest only counted).
    refusals: std::sync::Mutex<crate::ratelog::RateLimiter<&'static str>>,
    token: Option<Vec<u8>>,
    bridge: Bridge,
    ctx: Context,
    sha: Arc<ShaCache>,
    /// Counters.
    pub counters: Counters,
}

impl Shared {
    /// State for the routes.
    pub fn new(cfg: ApiConfig, token: Option<Vec<u8>>, bridge: Bridge, ctx: Context) -> Self {
        let sha = Arc::new(ShaCache::new(cfg.sha256_cache_entries));
        let refusals =
            std::sync::Mutex::new(crate::ratelog::RateLimiter::new(std::time::Duration::from_secs(5)));
        Self { cfg, refusals, token, bridge, ctx, sha, counters: Counters::default() }
    }

    /// Logs a refused request, rate-limited per kind.
    pub(super) fn log_refusal(&self, kind: &'static str, path: &str) {
        let mut r = self.refusals.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(suppressed) = r.check(kind, std::time::Instant::now()) {
            warn!(kind, path, suppressed, "API request refused");
        }
    }

    fn snapshot(&self) -> model::ApiCounters {
        let c = &self.counters;
        model::ApiCounters {
            requests: c.requests.load(Ordering::Relaxed),
            unauthorized: c.unauthorized.load(Ordering::Relaxed),
            bad_paths: c.bad_paths.load(Ordering::Relaxed),
            too_large: c.too_large.load(Ordering::Relaxed),
            timeouts: c.timeouts.load(Ordering::Relaxed),
            busy: c.busy.load(Ordering::Relaxed),
            file_bytes_served: c.file_bytes_served.load(Ordering::Relaxed),
            connections: c.connections.load(Ordering::Relaxed),
            reading_headers: c.reading_headers.load(Ordering::Relaxed),
            shed: c.shed.load(Ordering::Relaxed),
            header_timeouts: c.header_timeouts.load(Ordering::Relaxed),
            headers_too_large: c.headers_too_large.load(Ordering::Relaxed),
        }
    }
}

/// Response body type of every route.
pub type Resp = Response<BoxBody<Bytes, std::io::Error>>;

fn full(status: StatusCode, content_type: &'static str, body: Vec<u8>) -> Resp {
    let mut r = Response::new(Full::new(Bytes::from(body)).map_err(|never| match never {}).boxed());
    *r.status_mut() = status;
    r.headers_mut().insert(header::CONTENT_TYPE, HeaderValue::from_static(content_type));
    r
}

fn json<T: Serialize>(status: StatusCode, body: &T) -> Resp {
    match serde_json::to_vec_pretty(body) {
        Ok(b) => full(status, "application/json", b),
        Err(e) => error(StatusCode::INTERNAL_SERVER_ERROR, "internal", &format!("encoding: {e}")),
    }
}

/// A JSON error answer.
pub(super) fn error(status: StatusCode, kind: &str, message: &str) -> Resp {
    let body = ApiErrorBody { error: kind.to_owned(), message: message.to_owned() };
    let b = serde_json::to_vec(&body).unwrap_or_default();
    full(status, "application/json", b)
}

/// Compares without an early exit, so the time taken does not reveal the matching prefix.
fn token_matches(given: &[u8], want: &[u8]) -> bool {
    let mut diff = given.len() ^ want.len();
    for (i, w) in want.iter().enumerate() {
        diff |= usize::from(given.get(i).copied().unwrap_or(0) ^ w);
    }
    diff == 0
}

/// Whether the request carries the bearer token (or none is configured).
pub(super) fn authorized(s: &Shared, headers: &hyper::HeaderMap) -> bool {
    let Some(want) = &s.token else { return true };
    let given = headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer "))
        .map(str::trim)
        .unwrap_or("");
    token_matches(given.as_bytes(), want)
}

/// Percent-decodes one path segment or query component (`+` is a space when `plus`).
fn percent_decode(s: &str, plus: bool) -> Option<String> {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        match b[i] {
            b'%' => {
                let h = std::str::from_utf8(b.get(i + 1..i + 3)?).ok()?;
                out.push(u8::from_str_radix(h, 16).ok()?);
                i += 3;
            }
            b'+' if plus => {
                out.push(b' ');
                i += 1;
            }
            c => {
                out.push(c);
                i += 1;
            }
        }
    }
    String::from_utf8(out).ok()
}

/// Whether a request path is well formed: it starts with `/` and no segment percent-decodes
/// to `.` or `..`, holds `/`, `\` or NUL, or is malformed percent-encoding.
pub fn path_is_safe(path: &str) -> bool {
    let Some(rest) = path.strip_prefix('/') else { return false };
    rest.split('/').all(|raw| {
        percent_decode(raw, false)
            .is_some_and(|seg| seg != "." && seg != ".." && !seg.contains(['/', '\\', '\0']))
    })
}

/// The methods [`ROUTES`] lists for a router path pattern.
fn methods_of(pattern: &str) -> Vec<&'static str> {
    ROUTES.iter().filter(|&&(_, p)| p == pattern).map(|&(m, _)| m).collect()
}

type St = State<Arc<Shared>>;

/// The router: every [`ROUTES`] entry and nothing else (a test checks both ways), behind the
/// `guard`, tower-http's body limit (`api.max_body_bytes`) and its timeouts
/// (`api.request_timeout_s` on reading the body and on the answer).
pub fn router(shared: Arc<Shared>) -> Router {
    let max_body = usize::try_from(shared.cfg.max_body_bytes).unwrap_or(usize::MAX);
    let timeout = Duration::from_secs_f64(shared.cfg.request_timeout_s);
    Router::new()
        .route("/v1/status", get(|State(s): St| async move { status(&s).await }))
        .route(
            "/v1/runs",
            post(|State(s): St, req: Request| async move {
                match body_json::<model::StartRun>(&s, req).await {
                    Ok(b) => start_run(&s, b).await,
                    Err(r) => r,
                }
            }),
        )
        .route(
            "/v1/runs/current/stop",
            post(|State(s): St| async move { command(&s, ControlRequest::StopRun, StatusCode::OK).await }),
        )
        .route(
            "/v1/queries",
            put(|State(s): St, req: Request| async move {
                let b = match body_json::<model::SetQueries>(&s, req).await {
                    Ok(b) => b,
                    Err(r) => return r,
                };
                match check_queries(&b.queries) {
                    Ok(()) => {
                        command(&s, ControlRequest::SetQueries { texts: b.queries }, StatusCode::OK).await
                    }
                    Err(r) => r,
                }
            }),
        )
        .route(
            "/v1/clusters",
            get(|State(s): St, RawQuery(q): RawQuery| async move {
                clusters(&s, q.as_deref().unwrap_or("")).await
            }),
        )
        .route(
            "/v1/clusters/{id}",
            get(|State(s): St, Path(id): Path<String>| async move { cluster(&s, &id).await }),
        )
        .route(
            "/v1/clusters/{id}/evidence",
            get(|State(s): St, Path(id): Path<String>| async move {
                match evidence_list(&s, &id).await {
                    Ok(list) => json(StatusCode::OK, &list),
                    Err(r) => r,
                }
            }),
        )
        .route(
            "/v1/clusters/{id}/evidence/{name}",
            get(|State(s): St, Path((id, name)): Path<(String, String)>| async move {
                evidence_image(&s, &id, &name).await
            }),
        )
        .route("/v1/logs", get(|State(s): St| async move { logs(&s).await }))
        .route(
            "/v1/logs/{name}",
            get(|State(s): St, Path(name): Path<String>, method: Method, headers: HeaderMap| async move {
                let range = headers.get(header::RANGE).and_then(|v| v.to_str().ok());
                log_file(&s, &name, range, method == Method::HEAD).await
            }),
        )
        .fallback(|| async { error(StatusCode::NOT_FOUND, "not_found", "no such route") })
        .method_not_allowed_fallback(|| async {
            error(StatusCode::METHOD_NOT_ALLOWED, "method_not_allowed", "method not allowed")
        })
        .layer(TimeoutLayer::with_status_code(StatusCode::SERVICE_UNAVAILABLE, timeout))
        .layer(RequestBodyTimeoutLayer::new(timeout))
        .layer(RequestBodyLimitLayer::new(max_body))
        .layer(middleware::from_fn_with_state(shared.clone(), guard))
        .with_state(shared)
}

/// Every request, after routing and before the layers and the handler: counted, the bearer
/// token checked (401, and the connection closed), the path checked (400), and a method
/// [`ROUTES`] does not list refused (405: axum answers `HEAD` wherever there is a `GET`). The
/// answers of the layers (413 body limit, 503 timeout) get the API's JSON error body, and a
/// 405 the `Allow` of [`ROUTES`].
async fn guard(State(s): St, req: Request, next: Next) -> AxumResponse {
    s.counters.requests.fetch_add(1, Ordering::Relaxed);
    let path = req.uri().path().to_owned();
    if !authorized(&s, req.headers()) {
        s.counters.unauthorized.fetch_add(1, Ordering::Relaxed);
        s.log_refusal("unauthorized", &path);
        let mut r = error(StatusCode::UNAUTHORIZED, "unauthorized", "missing or wrong bearer token");
        r.headers_mut().insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
        // A client without the token does not get to keep a connection open.
        r.headers_mut().insert(header::CONNECTION, HeaderValue::from_static("close"));
        return r.into_response();
    }
    if !path_is_safe(&path) {
        s.counters.bad_paths.fetch_add(1, Ordering::Relaxed);
        s.log_refusal("malformed or traversing path", &path);
        return error(StatusCode::BAD_REQUEST, "bad_path", "malformed path").into_response();
    }
    let pattern = req.extensions().get::<MatchedPath>().map(|m| m.as_str().to_owned());
    let allowed = pattern.as_deref().map(methods_of).unwrap_or_default();
    let not_allowed = || {
        let mut r = error(StatusCode::METHOD_NOT_ALLOWED, "method_not_allowed", "method not allowed");
        if let Ok(v) = HeaderValue::from_str(&allowed.join(", ")) {
            r.headers_mut().insert(header::ALLOW, v);
        }
        r.into_response()
    };
    if pattern.is_some() && !allowed.contains(&req.method().as_str()) {
        return not_allowed();
    }
    let r = next.run(req).await;
    let ours = r.headers().get(header::CONTENT_TYPE).is_some();
    match r.status() {
        StatusCode::METHOD_NOT_ALLOWED => not_allowed(),
        StatusCode::PAYLOAD_TOO_LARGE if !ours => too_large(&s, &path).into_response(),
        StatusCode::SERVICE_UNAVAILABLE if !ours => timed_out(&s, &path).into_response(),
        _ => r,
    }
}

fn too_large(s: &Shared, path: &str) -> Resp {
    s.counters.too_large.fetch_add(1, Ordering::Relaxed);
    s.log_refusal("body too large", path);
    let max = s.cfg.max_body_bytes;
    error(StatusCode::PAYLOAD_TOO_LARGE, "too_large", &format!("request body over {max} bytes"))
}

fn timed_out(s: &Shared, path: &str) -> Resp {
    s.counters.timeouts.fetch_add(1, Ordering::Relaxed);
    s.log_refusal("request timed out", path);
    let t = s.cfg.request_timeout_s;
    error(StatusCode::SERVICE_UNAVAILABLE, "timeout", &format!("the request took over {t} s"))
}

/// Whether `e` or an error it wraps is one of type `T`.
fn caused_by<T: std::error::Error + 'static>(e: &(dyn std::error::Error + 'static)) -> bool {
    let mut cur = Some(e);
    while let Some(c) = cur {
        if c.is::<T>() {
            return true;
        }
        cur = c.source();
    }
    false
}

/// The request's JSON body; 413 over the body limit (tower-http's layer cuts it), 503 when it
/// comes slower than the request timeout, 400 when it is not the expected JSON.
async fn body_json<T>(s: &Shared, req: Request) -> Result<T, Resp>
where
    T: for<'de> serde::Deserialize<'de>,
{
    let path = req.uri().path().to_owned();
    let bytes = match req.into_body().collect().await {
        Ok(b) => b.to_bytes(),
        Err(e) if caused_by::<LengthLimitError>(&e) => return Err(too_large(s, &path)),
        Err(e) if caused_by::<TimeoutError>(&e) => return Err(timed_out(s, &path)),
        Err(e) => {
            return Err(error(StatusCode::BAD_REQUEST, "bad_request", &format!("reading the body: {e}")));
        }
    };
    serde_json::from_slice(&bytes)
        .map_err(|e| error(StatusCode::BAD_REQUEST, "bad_request", &format!("invalid JSON body: {e}")))
}

fn bridge_error(s: &Shared, e: BridgeError) -> Resp {
    match e {
        BridgeError::Busy => {
            s.counters.busy.fetch_add(1, Ordering::Relaxed);
            s.log_refusal("control queue full", "");
            error(StatusCode::SERVICE_UNAVAILABLE, "busy", &e.to_string())
        }
        BridgeError::Gone => error(StatusCode::SERVICE_UNAVAILABLE, "shutting_down", &e.to_string()),
        BridgeError::Client(ClientError::Codec(c)) => {
            error(StatusCode::BAD_GATEWAY, "control_protocol", &format!("mission answer: {c}"))
        }
        BridgeError::Client(c) => {
            error(StatusCode::SERVICE_UNAVAILABLE, "mission_unavailable", &c.to_string())
        }
    }
}

fn refused(e: &ControlError) -> Resp {
    match e {
        ControlError::BadRequest(m) => error(StatusCode::BAD_REQUEST, "bad_request", m),
        ControlError::Conflict(m) => error(StatusCode::CONFLICT, "conflict", m),
        ControlError::Internal(m) => error(StatusCode::INTERNAL_SERVER_ERROR, "internal", m),
        ControlError::InsufficientStorage(m) => {
            error(StatusCode::INSUFFICIENT_STORAGE, "insufficient_storage", m)
        }
    }
}

fn unexpected() -> Resp {
    error(StatusCode::BAD_GATEWAY, "control_protocol", "unexpected answer from the mission")
}

async fn agent_status(s: &Shared) -> Result<AgentStatus, Resp> {
    match s.bridge.call(ControlRequest::GetStatus).await {
        Ok(ControlResponse::Status(st)) => Ok(*st),
        Ok(ControlResponse::Error(e)) => Err(refused(&e)),
        Ok(_) => Err(unexpected()),
        Err(e) => Err(bridge_error(s, e)),
    }
}

async fn status(s: &Shared) -> Resp {
    let st = match agent_status(s).await {
        Ok(st) => st,
        Err(r) => return r,
    };
    let ctx = &s.ctx;
    let disk = model::DiskInfo {
        record_dir: ctx.record_dir.display().to_string(),
        record_bytes: 0,
        record_budget_bytes: ctx.record_budget_bytes,
        record_fs_free_bytes: files::fs_free_bytes(&ctx.record_dir),
        data_dir: ctx.data_dir.display().to_string(),
        archive_bytes: None,
        archive_budget_bytes: ctx.archive_budget_bytes,
        data_fs_free_bytes: files::fs_free_bytes(&ctx.data_dir),
    };
    json(StatusCode::OK, &model::Status::from_agent(st, disk, s.snapshot()))
}

async fn command(s: &Shared, request: ControlRequest, ok: StatusCode) -> Resp {
    match s.bridge.call(request).await {
        Ok(ControlResponse::Ok { message, run }) => json(ok, &CommandResult { message, run }),
        Ok(ControlResponse::Error(e)) => refused(&e),
        Ok(_) => unexpected(),
        Err(e) => bridge_error(s, e),
    }
}

/// 400 for a site or run name that breaks the name rule, saying which field and why.
fn check_name(field: &str, name: &str) -> Result<(), Resp> {
    ipc_types::validate_name(name)
        .map_err(|e| error(StatusCode::BAD_REQUEST, "bad_request", &format!("{field} {name:?}: {e}")))
}

/// 400 for query texts the mission would refuse (control characters, duplicates, too many).
fn check_queries(texts: &[String]) -> Result<(), Resp> {
    QuerySet::new(0, texts)
        .map(|_| ())
        .map_err(|e| error(StatusCode::BAD_REQUEST, "bad_request", &e.to_string()))
}

async fn start_run(s: &Shared, b: model::StartRun) -> Resp {
    // Everything is checked before anything is sent: a refused start changes nothing.
    let checked = check_name("site", &b.site)
        .and_then(|()| b.baseline.as_deref().map_or(Ok(()), |n| check_name("baseline", n)))
        .and_then(|()| check_queries(&b.queries));
    if let Err(r) = checked {
        return r;
    }
    if !b.queries.is_empty() {
        let set = command(s, ControlRequest::SetQueries { texts: b.queries }, StatusCode::OK).await;
        if !set.status().is_success() {
            return set;
        }
    }
    let req = ControlRequest::StartRun {
        kind: b.kind.into(),
        site: b.site,
        baseline: b.baseline,
        unregistered: b.unregistered,
    };
    command(s, req, StatusCode::CREATED).await
}

/// Every cluster the mission holds (current or last run), optionally of one query.
async fn all_clusters(s: &Shared, query: Option<&str>) -> Result<Vec<ClusterStatus>, Resp> {
    let mut out: Vec<ClusterStatus> = Vec::new();
    loop {
        let req = ControlRequest::ListClusters {
            query: query.map(str::to_owned),
            offset: u32::try_from(out.len()).unwrap_or(u32::MAX),
            limit: MAX_CLUSTERS_PER_PAGE,
        };
        match s.bridge.call(req).await {
            Ok(ControlResponse::Clusters { total, clusters }) => {
                let done = clusters.is_empty() || out.len() + clusters.len() >= total as usize;
                out.extend(clusters);
                if done || out.len() >= MAX_LISTED_CLUSTERS {
                    out.truncate(MAX_LISTED_CLUSTERS);
                    return Ok(out);
                }
            }
            Ok(ControlResponse::Error(e)) => return Err(refused(&e)),
            Ok(_) => return Err(unexpected()),
            Err(e) => return Err(bridge_error(s, e)),
        }
    }
}

fn params(query: &str) -> Vec<(String, String)> {
    query
        .split('&')
        .filter(|p| !p.is_empty())
        .filter_map(|p| {
            let (k, v) = p.split_once('=').unwrap_or((p, ""));
            Some((percent_decode(k, true)?, percent_decode(v, true)?))
        })
        .collect()
}

fn run_matches(run: &RunStatus, want: &str) -> bool {
    run.name == want || run.run_id.to_string() == want
}

async fn clusters(s: &Shared, query: &str) -> Resp {
    let (mut verdict, mut text, mut run) = (None, None, None);
    for (k, v) in params(query) {
        match k.as_str() {
            "verdict" => verdict = Some(v),
            "query" => text = Some(v),
            "run" => run = Some(v),
            other => {
                return error(
                    StatusCode::BAD_REQUEST,
                    "bad_request",
                    &format!("unknown parameter {other:?} (verdict, query, run)"),
                );
            }
        }
    }
    if let Some(v) = &verdict
        && !["candidate", "changed", "unchanged", "unverified"].contains(&v.as_str())
    {
        return error(
            StatusCode::BAD_REQUEST,
            "bad_request",
            "verdict must be candidate, changed, unchanged or unverified",
        );
    }
    let st = match agent_status(s).await {
        Ok(st) => st,
        Err(r) => return r,
    };
    if let Some(want) = &run
        && !st.run.as_ref().is_some_and(|r| run_matches(r, want))
    {
        let held = st.run.as_ref().map_or("none".to_owned(), |r| r.name.clone());
        return error(
            StatusCode::NOT_FOUND,
            "not_found",
            &format!("run {want:?}: the agent holds the clusters of the current or last run only ({held})"),
        );
    }
    let all = match all_clusters(s, text.as_deref()).await {
        Ok(c) => c,
        Err(r) => return r,
    };
    let clusters: Vec<Cluster> =
        all.iter().map(Cluster::from).filter(|c| verdict.as_deref().is_none_or(|v| c.verdict == v)).collect();
    json(StatusCode::OK, &ClusterList { run: st.run, total: clusters.len() as u64, clusters })
}

/// The cluster with this API id, and the run it belongs to.
async fn find_cluster(s: &Shared, id: &str) -> Result<(Cluster, Option<RunStatus>), Resp> {
    let st = agent_status(s).await?;
    let all = all_clusters(s, None).await?;
    match all.iter().map(Cluster::from).find(|c| c.id == id) {
        Some(c) => Ok((c, st.run)),
        None => {
            Err(error(StatusCode::NOT_FOUND, "not_found", &format!("no cluster {id:?} in the current run")))
        }
    }
}

async fn cluster(s: &Shared, id: &str) -> Resp {
    let (mut c, _) = match find_cluster(s, id).await {
        Ok(c) => c,
        Err(r) => return r,
    };
    match evidence_list(s, id).await {
        Ok(e) => c.evidence = Some(e),
        Err(r) => return r,
    }
    json(StatusCode::OK, &c)
}

#[cfg(test)]
mod tests;
