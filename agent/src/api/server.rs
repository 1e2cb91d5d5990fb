//! Accept loop and connections: every connection is accepted at once and handed to
//! [`Admission`], which bounds the connections still sending a request's headers (in total and
//! per address, shedding the oldest at a bound) and gives each `api.header_read_timeout_s` to
//! finish them; a separate bound of `api.max_connections` requests is served at once (further
//! authenticated requests wait for a turn, unauthenticated ones are answered 401 without one
//! and their connection closed). Request heads over [`MAX_HEAD_BYTES`] are refused with 431.
//! HTTP/1.1 via hyper, until the stop signal; each request let through goes to the axum router
//! ([`routes::router`]).

use std::convert::Infallible;
use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex, MutexGuard};
use std::task::{Context, Poll};
use std::time::{Duration, Instant};

use axum::body::Body;
use bytes::Bytes;
use hyper::body::{Body as HttpBody, Frame, Incoming, SizeHint};
use hyper::header::{self, HeaderValue};
use hyper::server::conn::http1;
use hyper::service::service_fn;
use hyper::{Request, Response, StatusCode};
use hyper_util::rt::TokioIo;
use tokio::sync::{Notify, OwnedSemaphorePermit, Semaphore};
use tower::ServiceExt;
use tracing::{debug, error, warn};

use super::admission::{Admission, Limits};
use super::routes::{self, Shared};

/// Largest request head (request line and headers) served, bytes; 431 beyond.
pub const MAX_HEAD_BYTES: usize = 64 * 1024;

type Conns = Mutex<Admission<Arc<Notify>>>;

/// What every connection task shares.
struct Server {
    shared: Arc<Shared>,
    /// The routes ([`routes::router`]): called for each request the server lets through.
    router: axum::Router,
    conns: Conns,
    /// Requests served at once (`api.max_connections`).
    serving: Arc<Semaphore>,
}

impl Server {
    fn conns(&self) -> MutexGuard<'_, Admission<Arc<Notify>>> {
        self.conns.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Changes the connections' phases with `f`, then closes the connections it shed (their
    /// tasks are woken and find themselves gone), counts them and updates the reading gauge.
    fn update<T>(&self, f: impl FnOnce(&mut Admission<Arc<Notify>>) -> (T, Vec<Arc<Notify>>)) -> T {
        let (out, shed, reading) = {
            let mut conns = self.conns();
            let (out, shed) = f(&mut conns);
            (out, shed, conns.reading())
        };
        let c = &self.shared.counters;
        c.reading_headers.store(reading as u64, Ordering::Relaxed);
        if !shed.is_empty() {
            c.shed.fetch_add(shed.len() as u64, Ordering::Relaxed);
            self.shared.log_refusal("connection shed at the bound on unfinished requests", "");
            for h in shed {
                h.notify_one();
            }
        }
        out
    }
}

pub(super) async fn serve(
    listener: std::net::TcpListener,
    shared: Arc<Shared>,
    mut stop: tokio::sync::oneshot::Receiver<()>,
) {
    let listener = match tokio::net::TcpListener::from_std(listener) {
        Ok(l) => l,
        Err(e) => {
            error!("HTTP API: cannot register the listener: {e}");
            return;
        }
    };
    let cfg = &shared.cfg;
    let limits = Limits {
        header_timeout: Duration::from_secs_f64(cfg.header_read_timeout_s),
        max_reading: cfg.max_pending_connections,
        max_reading_per_peer: cfg.max_pending_per_address,
    };
    let server = Arc::new(Server {
        serving: Arc::new(Semaphore::new(cfg.max_connections)),
        conns: Mutex::new(Admission::new(limits)),
        router: routes::router(shared.clone()),
        shared,
    });
    loop {
        let (stream, peer) = tokio::select! {
            _ = &mut stop => break,
            r = listener.accept() => match r {
                Ok(s) => s,
                Err(e) => {
                    // EMFILE and friends: free a descriptor held by an unfinished request, and
                    // back off instead of spinning.
                    debug!("HTTP API accept failed: {e}");
                    server.update(|c| ((), c.shed_oldest().into_iter().collect()));
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            },
        };
        let wake = Arc::new(Notify::new());
        let id = server.update(|c| c.admit(peer.ip(), Instant::now(), wake.clone()));
        tokio::spawn(connection(server.clone(), stream, peer, id, wake));
        // Let the new connection read what it already received before the next accept may shed
        // it: a client that sends its headers at once is through before a flood catches up.
        tokio::task::yield_now().await;
    }
}

/// How a connection ended.
enum End {
    Done(Result<(), hyper::Error>),
    Shed,
    TimedOut,
}

async fn connection(
    server: Arc<Server>,
    stream: tokio::net::TcpStream,
    peer: SocketAddr,
    id: u64,
    wake: Arc<Notify>,
) {
    let counters = &server.shared.counters;
    counters.connections.fetch_add(1, Ordering::Relaxed);
    let (svc_server, svc_wake) = (server.clone(), wake.clone());
    let service = service_fn(move |req| {
        let (s, w) = (svc_server.clone(), svc_wake.clone());
        async move { Ok::<_, Infallible>(answer(s, id, w, req).await) }
    });
    let conn = http1::Builder::new()
        // The deadline is ours (below): it also covers keep-alive and is counted.
        .header_read_timeout(None)
        .max_buf_size(MAX_HEAD_BYTES)
        .serve_connection(TokioIo::new(stream), service);
    // Boxed, so that it can be dropped (closing the socket) before the bookkeeping below.
    let mut conn = Box::pin(conn);
    let end = loop {
        let deadline = server.conns().deadline(id);
        let timer = async {
            match deadline {
                Some(d) => tokio::time::sleep_until(d.into()).await,
                None => std::future::pending().await,
            }
        };
        tokio::select! {
            r = conn.as_mut() => break End::Done(r),
            () = wake.notified() => {
                // Woken: shed (no longer held), or its phase changed (look at the deadline again).
                if !server.conns().holds(id) {
                    break End::Shed;
                }
            }
            () = timer => {
                if server.conns().deadline(id).is_some_and(|d| d <= Instant::now()) {
                    break End::TimedOut;
                }
            }
        }
    };
    drop(conn);
    server.update(|c| (c.close(id), Vec::new()));
    counters.connections.fetch_sub(1, Ordering::Relaxed);
    match end {
        End::Done(Ok(())) | End::Shed => {}
        End::TimedOut => {
            counters.header_timeouts.fetch_add(1, Ordering::Relaxed);
            server.shared.log_refusal("request headers not sent in time", "");
        }
        End::Done(Err(e)) if e.is_parse_too_large() => {
            counters.headers_too_large.fetch_add(1, Ordering::Relaxed);
            server.shared.log_refusal("request headers too large", "");
        }
        End::Done(Err(e)) => debug!(%peer, "HTTP API connection ended: {e}"),
    }
}

/// Bytes of a request head as sent (near enough: hyper parsed it already).
fn head_bytes<B>(req: &Request<B>) -> usize {
    let target = req.uri().path_and_query().map_or(1, |p| p.as_str().len());
    let line = req.method().as_str().len() + target + " HTTP/1.1\r\n".len() + 1;
    let fields: usize = req.headers().iter().map(|(k, v)| k.as_str().len() + v.len() + ": \r\n".len()).sum();
    line + fields + "\r\n".len()
}

/// One request: the head is complete (the connection is serving now); refused when too large,
/// answered 401 without a turn when unauthenticated, else served in turn.
async fn answer(server: Arc<Server>, id: u64, wake: Arc<Notify>, req: Request<Incoming>) -> Response<Served> {
    server.update(|c| (c.head_done(id), Vec::new()));
    let s = &server.shared;
    let mut guard = Guard { server: server.clone(), id, wake, turn: None };
    let resp = if head_bytes(&req) > MAX_HEAD_BYTES {
        s.counters.headers_too_large.fetch_add(1, Ordering::Relaxed);
        s.log_refusal("request headers too large", req.uri().path());
        let mut r = routes::error(
            StatusCode::REQUEST_HEADER_FIELDS_TOO_LARGE,
            "headers_too_large",
            &format!("request headers over {MAX_HEAD_BYTES} bytes"),
        );
        r.headers_mut().insert(header::CONNECTION, HeaderValue::from_static("close"));
        r.map(Body::new)
    } else if !routes::authorized(s, req.headers()) {
        route(&server, req).await
    } else {
        match server.serving.clone().acquire_owned().await {
            Ok(turn) => {
                guard.turn = Some(turn);
                route(&server, req).await
            }
            Err(_) => {
                warn!("HTTP API: the request bound is gone");
                routes::error(StatusCode::SERVICE_UNAVAILABLE, "shutting_down", "the API is stopping")
                    .map(Body::new)
            }
        }
    };
    resp.map(|body| Served { body, _guard: guard })
}

/// The router's answer (it cannot fail: its error type is `Infallible`).
async fn route(server: &Server, req: Request<Incoming>) -> Response<Body> {
    match server.router.clone().oneshot(req).await {
        Ok(r) => r,
        Err(never) => match never {},
    }
}

/// Held while an answer is handed over: the request's turn, and on drop the connection goes
/// back to reading (the next request's headers, with a fresh deadline).
struct Guard {
    server: Arc<Server>,
    id: u64,
    /// The connection task's wake-up: it starts the new deadline.
    wake: Arc<Notify>,
    turn: Option<OwnedSemaphorePermit>,
}

impl Drop for Guard {
    fn drop(&mut self) {
        drop(self.turn.take());
        self.server.update(|c| ((), c.answer_done(self.id, Instant::now())));
        self.wake.notify_one();
    }
}

/// A response body that holds its [`Guard`] until hyper is done with it.
struct Served {
    body: Body,
    _guard: Guard,
}

impl HttpBody for Served {
    type Data = Bytes;
    type Error = axum::Error;

    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Bytes>, Self::Error>>> {
        Pin::new(&mut self.body).poll_frame(cx)
    }

    fn is_end_stream(&self) -> bool {
        self.body.is_end_stream()
    }

    fn size_hint(&self) -> SizeHint {
        self.body.size_hint()
    }
}
